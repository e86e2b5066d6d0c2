"""Benchmark: one policy decision at batch 1 (the companion's case), median and p99 over many calls.

A decision is the encoding of the observation (with the memory of returns, ``sim.memory``, and the
route hint, ``sim.route``, for a policy trained with them) and the net's forward pass, both as the
companion's ``PolicyRuntime`` runs them. The boat wanders near the origin among random returns with
its goal 170 m away, so the route hint searches a cluttered grid. An ensemble is timed twice in the
same run: with its one-boat vote traced (``policies.stacked.traced_vote``, what the companion runs) and
eager. ``--busy N`` keeps N CPU-bound processes spinning beside the timing, as on a companion computer
whose other work (logging, a video link) takes the cores; they run at nice 0, so starting the benchmark
with ``nice -n -10`` (root) shows what the companion's service priority buys.

Usage: .venv/bin/python scripts/bench_policy.py [--checkpoint PATH] [--calls N] [--busy N]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time

import numpy as np
import torch

from companion.policy_runtime import PolicyRuntime
from policies.agents import NetConfig, QPolicy, build_net, pretrained_path
from policies.ensemble import load_q_policy


def _spin() -> None:
    """Burn a core at the default priority (nice 0) where allowed (lowering one's nice takes root), else at
    the benchmark's own."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, 0)
    except PermissionError:
        pass
    while True:
        pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=None, help="default: the shipped uanoa and dqn checkpoints")
    ap.add_argument("--calls", type=int, default=5000)
    ap.add_argument("--busy", type=int, default=0, metavar="N",
                    help="CPU-bound processes kept spinning while timing (default 0: an idle host)")
    args = ap.parse_args()
    if args.calls < 1 or args.busy < 0:
        ap.error("--calls must be at least 1 and --busy at least 0")
    torch.set_num_threads(1)
    spinners = [mp.Process(target=_spin, daemon=True) for _ in range(args.busy)]
    for proc in spinners:
        proc.start()
    time.sleep(0.2)
    if not all(proc.is_alive() for proc in spinners):
        ap.error("a --busy process did not start")
    try:
        _bench(args)
    finally:
        for proc in spinners:
            proc.terminate()


def _bench(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(0)
    ranges_m = np.where(rng.random((args.calls, 13)) < 0.3, rng.uniform(1.0, 30.0, (args.calls, 13)), np.inf)
    position_ne_m = np.cumsum(rng.normal(0.0, 2.5, (args.calls, 2)), axis=0)
    heading_rad = rng.uniform(-np.pi, np.pi, args.calls)
    goal_ne_m = np.array([120.0, 120.0])
    rows = []
    runs = []
    for algo in ("uanoa", "dqn"):
        path = args.checkpoint or pretrained_path(algo)
        try:
            policy = load_q_policy(path)
        except Exception:  # no shipped checkpoint: time an untrained net of the same shape
            policy = QPolicy(algo, build_net(algo, NetConfig()), NetConfig())
        if args.checkpoint and policy.algo != algo:
            continue
        runs.append((policy.algo, policy))
        if getattr(policy, "stacked", None) is not None:
            eager = load_q_policy(path)
            eager.trace_one_boat = False
            runs.append((f"{policy.algo} eager", eager))
    for label, policy in runs:
        t_start = time.perf_counter()
        runtime = PolicyRuntime(policy)  # traces an ensemble's one-boat vote, compiles the memory's encoder
        start_s = time.perf_counter() - t_start
        for i in range(min(200, args.calls)):  # warm-up (and the memory's compiled encoder)
            runtime.decide(runtime.observe(ranges_m[i], position_ne_m[i], heading_rad[i], goal_ne_m))
        runtime.reset()
        encode, act = np.empty(args.calls), np.empty(args.calls)
        for i in range(args.calls):
            t0 = time.perf_counter()
            obs = runtime.observe(ranges_m[i], position_ne_m[i], heading_rad[i], goal_ne_m)
            t1 = time.perf_counter()
            runtime.decide(obs)
            encode[i], act[i] = t1 - t0, time.perf_counter() - t1
        total = encode + act
        rows.append((label, policy.memory.sectors, "yes" if policy.memory.route else "no",
                     np.median(encode) * 1e3, np.median(act) * 1e3, np.median(total) * 1e3,
                     np.percentile(total, 99) * 1e3, start_s))
    print(f"{'policy':12s} {'memory':>6s} {'route':>5s} {'encode ms':>10s} {'net ms':>8s} {'median ms':>10s} "
          f"{'p99 ms':>8s} {'start s':>8s}   (batch 1, 1 torch thread, {args.calls} calls, CPU capability "
          f"{torch.backends.cpu.get_cpu_capability()}, {args.busy} busy processes on {mp.cpu_count()} cores)")
    for name, sectors, route, enc, net, med, p99, start_s in rows:
        print(f"{name:12s} {sectors:6d} {route:>5s} {enc:10.3f} {net:8.3f} {med:10.3f} {p99:8.3f} {start_s:8.2f}")


if __name__ == "__main__":
    main()
