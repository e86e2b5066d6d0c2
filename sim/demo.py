"""``uanoa-demo``: sail one episode in a scenario and write a PNG of the run.

The boat is steered by a simple hand-written controller (head for the goal, turn away from the nearer
side of the laser fan), not by a trained policy, and without MAVLink: a look at a scenario's maps and
the boat in a second. For the trained policies use ``uanoa-eval``; for the MAVLink loop ``scripts/demo.sh``
or ``uanoa-sitl``."""

from __future__ import annotations

import argparse
import logging

import numpy as np

from sim.cli_paths import output_file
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
    ap = argparse.ArgumentParser(prog="uanoa-demo", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="primary",
                    help=f"name ({', '.join(available_scenarios())}) or .toml path (default: primary)")
    ap.add_argument("--seed", type=int, default=0, help="episode seed, 0 or more: map layout and noise (default: 0)")
    ap.add_argument("--png", type=output_file(".png"), default="out/demo.png",
                    help="where to write the picture (default: out/demo.png, under the current folder)")
    args = ap.parse_args(argv)
    if args.seed < 0:
        ap.error("--seed must be 0 or more")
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
