"""``uanoa-demo``: sail one episode in a scenario and write a PNG of the run."""

from __future__ import annotations

import argparse
import logging

import numpy as np

from sim.env import USVNavEnv
from sim.render import save_trajectory_png
from sim.scenario import ScenarioError, available_scenarios

log = logging.getLogger("uanoa.demo")


def goal_seeking_action(obs: np.ndarray) -> int:
    """Steer at the goal, away from the nearer side of the laser fan (a simple demo controller)."""
    n_rays = obs.shape[0] - 3
    bearing_deg = np.rad2deg(np.arctan2(obs[n_rays + 1], obs[n_rays + 2]))
    side = np.sign(np.linspace(-1.0, 1.0, n_rays))
    avoid_deg = -60.0 * float((obs[:n_rays] ** 2 * side).sum())
    cmd = float(np.clip(bearing_deg + avoid_deg, -30.0, 30.0))
    return int(round((cmd + 30.0) / 5.0))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenario", default="primary", help=f"name ({', '.join(available_scenarios())}) or .toml path")
    ap.add_argument("--seed", type=int, default=0, help="episode seed (map layout and noise)")
    ap.add_argument("--png", default="out/demo.png", help="where to write the picture")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        env = USVNavEnv(args.scenario, with_shortest_path=True)
    except ScenarioError as exc:
        ap.error(str(exc))
    obs, info = env.reset(seed=args.seed)
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(goal_seeking_action(obs))
        total += reward
        done = terminated or truncated
    title = (f"{args.scenario} seed {args.seed}: {info['outcome']}, {info['distance_sailed_m']:.0f} m sailed "
             f"(shortest {env.world.shortest_path_m:.0f} m)")
    path = save_trajectory_png(args.png, env.world, [np.array(env.trajectory)], title=title)
    log.info("%s; return %.2f; wrote %s", title, total, path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
