#!/usr/bin/env python
"""Simulator throughput: boat-steps per second of ``sim.vector_env.USVNavBatch``.

Two modes, each for 1 and 64 boats, on the given scenarios:

* ``autoreset``: random rudder commands with automatic episode restarts, so the figure includes map
  generation (procedural draw plus the solvability check) at the rate random play ends episodes.
* ``step``: pure stepping. A finished boat is put back at the start of the same map
  (``set_world``), so no map is generated inside the timed loop.

One boat-step is one decision period (``DECISION_PERIOD_S`` = 0.5 s of simulated time, 5 physics
sub-steps, 13 ray casts, collision and reward). ``--route-hint`` adds the route hint of
``sim.route`` (A* on the grid of the fan's returns) to every boat's observation, as training with
``uanoa-train --route-hint`` does. Each figure is the median over ``--repeats`` timed
runs after a warm-up that also compiles the numba kernels.

    .venv/bin/python scripts/bench_sim.py [--scenarios primary train] [--repeats 5] [--route-hint]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from sim.memory import MemoryConfig
from sim.vector_env import DECISION_PERIOD_S, RUDDER_ACTIONS_DEG, USVNavBatch


def run_once(batch: USVNavBatch, rng: np.random.Generator, steps: int, restart_same_map: bool) -> tuple[float, int]:
    """Seconds for ``steps`` batched steps, and the number of episodes that ended."""
    ended = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        actions = rng.integers(0, len(RUDDER_ACTIONS_DEG), batch.n)
        _, _, terminated, truncated, _ = batch.step(actions)
        done = terminated | truncated
        if done.any():
            ended += int(done.sum())
            if restart_same_map:
                for i in np.flatnonzero(done):
                    batch.set_world(int(i), batch.worlds.worlds[i])
    return time.perf_counter() - t0, ended


def bench(scenario: str, n: int, mode: str, boat_steps: int, repeats: int, warmup_steps: int = 20,
          route_hint: bool = False) -> dict:
    batch = USVNavBatch(scenario, n, seeds=list(range(n)), autoreset=(mode == "autoreset"),
                        memory=MemoryConfig(route=route_hint))
    batch.reset()
    rng = np.random.default_rng(0)
    steps = max(1, boat_steps // n)
    run_once(batch, rng, warmup_steps, mode == "step")
    rates, ended_total = [], 0
    for _ in range(repeats):
        seconds, ended = run_once(batch, rng, steps, mode == "step")
        rates.append(n * steps / seconds)
        ended_total += ended
    total = n * steps * repeats
    return {"scenario": scenario, "boats": n, "mode": mode, "boat_steps_per_s": statistics.median(rates),
            "min": min(rates), "max": max(rates),
            "mean_episode_steps": total / ended_total if ended_total else float("inf")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["primary", "train"])
    ap.add_argument("--boats", nargs="+", type=int, default=[1, 64])
    ap.add_argument("--boat-steps", type=int, default=3200, help="boat-steps per timed repeat")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--route-hint", action="store_true", help="also build the route hint (sim.route)")
    args = ap.parse_args(argv)

    rows = [bench(s, n, mode, args.boat_steps, args.repeats, route_hint=args.route_hint)
            for s in args.scenarios for mode in ("autoreset", "step") for n in args.boats]
    sim_s = DECISION_PERIOD_S
    print(f"{'scenario':<10} {'mode':<10} {'boats':>5} {'boat-steps/s':>13} {'(min-max)':>17} "
          f"{'x real time':>11} {'ep. steps':>9}")
    for r in rows:
        print(f"{r['scenario']:<10} {r['mode']:<10} {r['boats']:>5} {r['boat_steps_per_s']:>13,.0f} "
              f"{r['min']:>8,.0f}-{r['max']:<8,.0f} {r['boat_steps_per_s'] * sim_s:>11,.0f} "
              f"{r['mean_episode_steps']:>9.1f}")
    print(f"(random rudder; one boat-step = {sim_s} s simulated; median of {args.repeats} repeats of "
          f"{args.boat_steps} boat-steps after warm-up; 'ep. steps' = mean episode length under random play"
          f"{'; with the route hint' if args.route_hint else ''})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
