"""Companion latency: from a rangefinder frame (OBSTACLE_DISTANCE) received to the RC override sent.

Runs the MAVLink simulator and the companion (``--arm``, ``--stats-json``) as two processes over TCP on
an open-water scenario for ``--duration`` wall seconds, then reads the companion's own measurement:
for every decision, the time from handling the OBSTACLE_DISTANCE frame that triggered it (after
pymavlink parsed it) to the RC_CHANNELS_OVERRIDE leaving through the socket — EKF prediction,
observation encoding, the policy's forward pass and the PWM mapping. Also times the policy's forward
pass alone, in this process.

    .venv/bin/python scripts/bench_companion_latency.py --policy uanoa --duration 60
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from companion import sitl  # noqa: E402

OPEN_WATER = """
name = "bench"
description = "Open water: the companion decides all the time and nothing ends the episode soon."
step_limit = 100000
[bounds]
north_m = [0.0, 600.0]
east_m = [0.0, 600.0]
[start]
north_m = 300.0
east_m = 300.0
heading_deg = 45.0
[goal]
north_m = 560.0
east_m = 560.0
"""


def untrained_checkpoint(path: Path) -> Path:
    import torch

    from policies.agents import NetConfig, QPolicy, build_net

    torch.manual_seed(0)
    QPolicy("uanoa", build_net("uanoa", NetConfig()), NetConfig()).save(path)
    return path


def forward_pass_ms(checkpoint: Path, n: int = 2000) -> dict:
    import torch

    from policies.ensemble import load_q_policy

    torch.set_num_threads(1)
    policy = load_q_policy(checkpoint)
    obs = np.random.default_rng(0).random((1, 16), dtype=np.float32)
    h = policy.initial_state(1)
    for _ in range(50):
        policy.act(obs, h)
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        _, h = policy.act(obs, h)
        times.append((time.perf_counter() - t0) * 1e3)
    return {"p50": float(np.percentile(times, 50)), "p99": float(np.percentile(times, 99)), "n": n}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default="uanoa")
    ap.add_argument("--checkpoint", help="default: the shipped one, else an untrained UANOA net (same cost)")
    ap.add_argument("--duration", type=float, default=60.0, help="wall seconds of steering")
    ap.add_argument("--speedup", type=float, default=1.0, help="simulator speed-up (1 = real time, as on a boat)")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args()
    from policies.agents import pretrained_path

    with tempfile.TemporaryDirectory(prefix="uanoa-bench-") as tmp:
        tmp = Path(tmp)
        checkpoint = args.checkpoint
        if args.policy in ("uanoa", "dqn") and checkpoint is None:
            checkpoint = pretrained_path(args.policy) if pretrained_path(args.policy).exists() else \
                untrained_checkpoint(tmp / "untrained.pt")
        scenario = tmp / "bench.toml"
        scenario.write_text(OPEN_WATER)
        port = sitl.free_port()
        stats_path = tmp / "stats.json"
        params = tmp / "params.parm"
        params.write_text("SIM_START_SPD,5\n")
        sim = sitl._start(sitl.sim_command(str(scenario), 0, port, args.speedup, tmp / "result.json",
                                           ("--params", str(params))), tmp / "sim.log")
        comp = None
        try:
            sitl.wait_ready(sim, tmp / "sim.log")
            comp = sitl._start(sitl.companion_command(port, args.policy, checkpoint and str(checkpoint),
                                                      ("--stats-json", str(stats_path)), args.speedup),
                               tmp / "companion.log")
            deadline = time.monotonic() + 60.0
            while "engaged" not in sitl._read(tmp / "companion.log"):
                if time.monotonic() > deadline or comp.poll() is not None:
                    print(sitl._read(tmp / "companion.log")[-3000:], file=sys.stderr)
                    return 1
                time.sleep(0.1)
            time.sleep(args.duration)
        finally:
            sitl._stop(comp)
            sitl._stop(sim)
        stats = json.loads(stats_path.read_text())
        fwd = forward_pass_ms(Path(checkpoint)) if checkpoint else None
    lat = stats["latency_ms"]
    out = {"policy": args.policy, "speedup": args.speedup, "duration_s": args.duration,
           "decisions": stats["decisions"], "failsafes": stats["failsafes"],
           "sensor_to_override_ms": lat, "policy_forward_ms": fwd}
    print(f"{args.policy}: {lat['n']} decisions, sensor frame in -> override out: p50 {lat['p50']:.2f} ms, "
          f"p99 {lat['p99']:.2f} ms, max {lat['max']:.2f} ms"
          + (f"; policy forward alone p50 {fwd['p50']:.3f} ms, p99 {fwd['p99']:.3f} ms" if fwd else ""))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
