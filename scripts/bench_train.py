#!/usr/bin/env python
"""Training throughput: boat-steps and gradient updates per second of ``uanoa-train``, with the boats
stepped in the learner's process and with ``--actor-process``, compared in one run.

Each repeat trains the shipped recipe's network and batch from scratch for ``--boat-steps`` boat-steps
in a temporary folder, with a short warm-up so that most of the time is spent learning; the figures
are medians over ``--repeats``. ``--updates-per-step`` is the replay ratio of both modes (default 1 here:
one update per step of the 64 boats; the shipped recipe takes 2).

    OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_train.py [--boat-steps 64000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from policies.train import TrainConfig, Trainer


def timed_run(cfg: TrainConfig) -> tuple[float, float, float]:
    """(seconds, boat-steps per second, updates per second) of one training run of ``cfg``."""
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, Path(tmp))
        t0 = time.perf_counter()
        trainer.run()
        wall_s = time.perf_counter() - t0
    return wall_s, trainer.env_steps / wall_s, trainer.updates / wall_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--boat-steps", type=int, default=64_000, help="boat-steps per timed run")
    ap.add_argument("--warmup-steps", type=int, default=4096, help="boat-steps before learning starts")
    ap.add_argument("--updates-per-step", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    base = TrainConfig(env_steps=args.boat_steps, warmup_steps=args.warmup_steps,
                       updates_per_step=args.updates_per_step, checkpoint_every_s=1e9, ema_decay=0.999)
    print(f"{args.boat_steps} boat-steps per run, {base.lanes} boats, batch {base.batch}, "
          f"{args.updates_per_step:g} updates per batched step; median of {args.repeats}")
    rows = {}
    for actor in (False, True):
        runs = [timed_run(replace(base, actor_process=actor)) for _ in range(args.repeats)]
        wall, steps, updates = np.median(np.array(runs), axis=0)
        rows[actor] = wall
        name = "actor process" if actor else "in-process"
        print(f"{name:14s}: {wall:6.1f} s, {steps:7.0f} boat-steps/s, {updates:5.1f} updates/s, "
              f"{1e3 / updates:5.1f} ms per update")
    print(f"speed-up of the actor process: {rows[False] / rows[True]:.2f}x")


if __name__ == "__main__":
    main()
