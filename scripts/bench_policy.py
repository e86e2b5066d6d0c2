"""Benchmark: one policy decision at batch 1 (the companion's case), median and p99 over many calls.

Usage: .venv/bin/python scripts/bench_policy.py [--checkpoint PATH] [--calls N]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from policies.agents import NetConfig, QPolicy, build_net, pretrained_path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--checkpoint", default=None, help="default: the shipped uanoa and dqn checkpoints")
    ap.add_argument("--calls", type=int, default=5000)
    args = ap.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    obs = rng.random((args.calls, 16)).astype(np.float32)
    rows = []
    for algo in ("uanoa", "dqn"):
        path = args.checkpoint or pretrained_path(algo)
        try:
            policy = QPolicy.load(path)
        except Exception:  # no shipped checkpoint: time an untrained net of the same shape
            policy = QPolicy(algo, build_net(algo, NetConfig()), NetConfig())
        if args.checkpoint and policy.algo != algo:
            continue
        state = policy.initial_state(1)
        for i in range(200):  # warm-up
            _, state = policy.act(obs[i:i + 1], state)
        times = np.empty(args.calls)
        for i in range(args.calls):
            t0 = time.perf_counter()
            _, state = policy.act(obs[i:i + 1], state)
            times[i] = time.perf_counter() - t0
        rows.append((policy.algo, np.median(times) * 1e3, np.percentile(times, 99) * 1e3))
    print(f"{'policy':8s} {'median ms':>10s} {'p99 ms':>8s}   (batch 1, 1 torch thread, {args.calls} calls)")
    for name, med, p99 in rows:
        print(f"{name:8s} {med:10.3f} {p99:8.3f}")


if __name__ == "__main__":
    main()
