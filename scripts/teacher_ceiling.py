"""How well the training's privileged MPC teacher sails: the ceiling the imitation term aims at.

The teacher (``policies.teacher.MPCTeacher``) sees the whole chart and the true state, so its success
rate says what the boat's dynamics allow on a scenario's maps, apart from what the sensors show. It
sails ``--episodes`` seeded episodes per scenario from ``--seed`` (the maps ``uanoa-eval`` uses with
the same seed) and prints success / collision / timeout and the milliseconds per decision::

    python scripts/teacher_ceiling.py --episodes 300 --seed 5000

With ``--seen-only`` the teacher plans on the obstacles that the boat's fan has shown so far
(``policies.teacher.SeenChart``), with the true pose and dynamics still: what a boat that remembered
everything its sensors showed, and planned on it, could sail.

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
from policies.teacher import MPCTeacher, SeenChart
from sim.vector_env import USVNavBatch

SCENARIOS = ("primary", "medium", "advanced", "train")


def sail(scenario: str, seeds: list[int], teacher: MPCTeacher,
         seen_only: bool = False) -> tuple[list[dict], float]:
    """One record per seed (seed, outcome, and the obstacle touched in a collision, as ``uanoa-eval``) of the
    teacher's episodes, and its milliseconds per decision."""
    env = USVNavBatch(scenario, len(seeds), seeds=seeds, autoreset=False)
    env.reset(seeds=seeds)
    chart = SeenChart(len(seeds)) if seen_only else None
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
    ap.add_argument("--first-hold", type=int, default=2,
                    help="decisions each plan holds its first command (default 2)")
    ap.add_argument("--then-hold", type=int, default=6,
                    help="decisions it then holds one of -30, 0, +30° (default 6)")
    ap.add_argument("--json-dir", type=Path,
                    help="also write DIR/<scenario>.json (rates and per-episode records, as uanoa-eval --json)")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    if args.first_hold < 1 or args.then_hold < 0:
        ap.error("--first-hold must be at least 1 and --then-hold 0 or more")
    teacher = MPCTeacher(args.first_hold, args.then_hold)
    print("| scenario | success | collision | timeout | ms per decision |\n|---|---|---|---|---|")
    for scenario in args.scenarios.split(","):
        records, ms = sail(scenario, list(range(args.seed, args.seed + args.episodes)), teacher,
                           args.seen_only)
        summary = outcome_rates(records)
        print(f"| {scenario} | {summary['success_rate']:.1%} | {summary['collision_rate']:.1%} | "
              f"{summary['timeout_rate']:.1%} | {ms:.2f} |", flush=True)
        if args.json_dir:
            args.json_dir.mkdir(parents=True, exist_ok=True)
            (args.json_dir / f"{scenario}.json").write_text(json.dumps({**summary, "episodes": records}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
