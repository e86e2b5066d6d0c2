#!/usr/bin/env python
"""Cost of the seen chart per step of a batch of boats: ``SeenChart.update`` (what the fans show now),
``obstacles`` (the known charts as padded arrays, what the seen-only teacher plans on) and ``depth``
(the all-round ring of ``uanoa-train --aux-seen-rays``). Boats sail random commands on a scenario's
maps; medians over ``--steps`` steps.

    OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_seen_chart.py [--boats 64] [--rays 24]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from policies.seen_chart import SeenChart
from sim.vector_env import USVNavBatch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="train")
    ap.add_argument("--boats", type=int, default=64)
    ap.add_argument("--rays", type=int, default=24, help="rays of the depth ring")
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args()
    env = USVNavBatch(args.scenario, args.boats, seeds=list(range(args.boats)))
    env.reset()
    chart = SeenChart(args.boats)
    everyone = np.arange(args.boats)
    rng = np.random.default_rng(0)
    times = {"update": [], "obstacles": [], "depth": []}
    for step in range(args.steps + 10):
        t0 = time.perf_counter()
        chart.update(env, everyone)
        t1 = time.perf_counter()
        chart.obstacles(env, everyone)
        t2 = time.perf_counter()
        chart.depth(env, everyone, args.rays, env.max_range_m)
        t3 = time.perf_counter()
        if step >= 10:  # the first steps compile the kernels
            for name, dt in zip(times, (t1 - t0, t2 - t1, t3 - t2)):
                times[name].append(dt)
        _, _, term, trunc, _ = env.step(rng.integers(0, 13, args.boats))
        chart.reset(np.flatnonzero(term | trunc))
    print(f"{args.boats} boats of {args.scenario}, median of {args.steps} steps:")
    for name, values in times.items():
        print(f"  {name:9s} {1e3 * np.median(values):6.2f} ms per step of all boats")


if __name__ == "__main__":
    main()
