"""How well the training's privileged MPC teacher sails: the ceiling the imitation term aims at.

The teacher (``policies.teacher.MPCTeacher``) sees the whole chart and the true state, so its success
rate says what the boat's dynamics allow on a scenario's maps, apart from what the sensors show. It
sails ``--episodes`` seeded episodes per scenario from ``--seed`` (the maps ``uanoa-eval`` uses with
the same seed) and prints success / collision / timeout and the milliseconds per decision::

    python scripts/teacher_ceiling.py --episodes 300 --seed 5000

With ``--seen-only`` the teacher plans on the obstacles that the boat's fan has shown so far
(``policies.seen_chart.SeenChart``), with the true pose and dynamics still: what a boat that remembered
everything its sensors showed, and planned on it, could sail.

With ``--onboard`` it plans on nothing the boat could not know: against the points where the fan's
rays hit over the last 40 decisions (1 m circles each), scoring plan ends by their route to the goal on
the grid of every return of the episode (``sim.route.SeenRoute.route_cost_m``), with the true pose
and dynamics still: what a planner on the boat's own map, not on whole obstacles, could sail.

``--json-dir DIR`` also writes ``DIR/<scenario>.json`` per scenario, shaped like ``uanoa-eval --json``
(rates, ``collision_rate_by_obstacle`` and one record per episode: seed, outcome, obstacle touched), so
``scripts/paired_outcomes.py`` can set the teacher's maps beside a policy's.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from policies.evaluate import contact_fields, outcome_rates
from policies.seen_chart import SeenChart
from policies.teacher import MPCTeacher
from sim.geometry import PAD_CIRCLE, PAD_SEGMENT
from sim.memory import MemoryConfig, ObstacleMemory
from sim.route import SeenRoute
from sim.vector_env import USVNavBatch

SCENARIOS = ("primary", "medium", "advanced", "train")


class OnboardChart:
    """What a boat's own fan has shown, in the shape ``MPCTeacher.actions`` plans on (as ``SeenChart``):
    the returns of the last ``memory_steps`` decisions as circles, and route costs on the grid of all."""

    def __init__(self, env: USVNavBatch, memory_steps: int = 40, point_radius_m: float = 1.0) -> None:
        self.points = ObstacleMemory(env.n, MemoryConfig(sectors=1, steps=memory_steps), env.ray_offsets_rad,
                                     env.max_range_m)
        self.route = SeenRoute(env.n, env.ray_offsets_rad, env.max_range_m)
        self.point_radius_m = point_radius_m

    def update(self, env: USVNavBatch, boats: np.ndarray) -> None:
        eta = env.state.eta[boats]
        self.points.update(boats, env.ranges_m[boats], eta[:, :2], eta[:, 2])
        self.route.update(boats, env.ranges_m[boats], eta[:, :2], eta[:, 2], env.worlds.goal_ne_m[boats])

    def obstacles(self, env: USVNavBatch, boats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        seen = self.points.points_ne_m[boats].reshape(len(boats), -1, 2)
        circles = np.tile(PAD_CIRCLE, (len(boats), seen.shape[1], 1))
        hit = ~np.isnan(seen[..., 0])
        circles[hit, :2], circles[hit, 2] = seen[hit], self.point_radius_m
        return circles, np.tile(PAD_SEGMENT, (len(boats), 1, 1))

    def goal_field(self, env: USVNavBatch, i: int) -> "OnboardChart._Field":
        return OnboardChart._Field(self.route, int(i))

    class _Field:
        def __init__(self, route: SeenRoute, i: int) -> None:
            self.route, self.i = route, i

        def at(self, points_ne_m: np.ndarray) -> np.ndarray:
            return self.route.route_cost_m(self.i, points_ne_m)


def sail(scenario: str, seeds: list[int], teacher: MPCTeacher,
         seen_only: bool = False, onboard: bool = False) -> tuple[list[dict], float]:
    """One record per seed (seed, outcome, and the obstacle touched in a collision, as ``uanoa-eval``) of the
    teacher's episodes, and its milliseconds per decision."""
    env = USVNavBatch(scenario, len(seeds), seeds=seeds, autoreset=False)
    env.reset(seeds=seeds)
    chart = OnboardChart(env) if onboard else SeenChart(len(seeds)) if seen_only else None
    done = np.zeros(len(seeds), dtype=bool)
    records: list[dict | None] = [None] * len(seeds)
    decisions, t0 = 0, time.perf_counter()
    while not done.all():
        boats = np.flatnonzero(~done)
        actions = np.zeros(len(seeds), dtype=int)
        if chart is not None:
            chart.update(env, boats)
        actions[boats] = teacher.actions(env, boats, chart)
        decisions += len(boats)
        _, _, term, trunc, info = env.step(actions)
        for i in np.flatnonzero((term | trunc) & ~done):
            records[i] = {"seed": int(seeds[i]), "outcome": str(info["outcome"][i])}
            if records[i]["outcome"] == "collision":
                records[i].update(contact_fields(env, i))
        done |= term | trunc
    ms = 1e3 * (time.perf_counter() - t0) / decisions
    return records, ms


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=300, help="episodes per scenario (default 300)")
    ap.add_argument("--seed", type=int, default=5000, help="seed of the first episode (default 5000)")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated (default: all four)")
    ap.add_argument("--seen-only", action="store_true",
                    help="plan on the obstacles the fan has shown so far, not the whole chart")
    ap.add_argument("--onboard", action="store_true",
                    help="plan on the fan's remembered returns and a route on their grid, not on whole obstacles")
    ap.add_argument("--first-hold", type=int, default=2,
                    help="decisions each plan holds its first command (default 2)")
    ap.add_argument("--then-hold", type=int, default=6,
                    help="decisions it then holds one of -30, 0, +30° (default 6)")
    ap.add_argument("--json-dir", type=Path,
                    help="also write DIR/<scenario>.json (rates and per-episode records, as uanoa-eval --json)")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    if args.seen_only and args.onboard:
        ap.error("choose one chart: --seen-only (whole obstacles once seen) or --onboard (the returns themselves)")
    if args.first_hold < 1 or args.then_hold < 0:
        ap.error("--first-hold must be at least 1 and --then-hold 0 or more")
    teacher = MPCTeacher(args.first_hold, args.then_hold)
    print("| scenario | success | collision | timeout | ms per decision |\n|---|---|---|---|---|")
    for scenario in args.scenarios.split(","):
        records, ms = sail(scenario, list(range(args.seed, args.seed + args.episodes)), teacher,
                           args.seen_only, args.onboard)
        summary = outcome_rates(records)
        print(f"| {scenario} | {summary['success_rate']:.1%} | {summary['collision_rate']:.1%} | "
              f"{summary['timeout_rate']:.1%} | {ms:.2f} |", flush=True)
        if args.json_dir:
            args.json_dir.mkdir(parents=True, exist_ok=True)
            (args.json_dir / f"{scenario}.json").write_text(json.dumps({**summary, "episodes": records}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
