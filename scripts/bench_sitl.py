#!/usr/bin/env python3
"""Real-time factor the MAVLink boat simulator holds at given speed-ups.

For each speed-up the simulator runs as a subprocess (``python -m sim.mavlink.cli``) with a pymavlink
ground station attached that asks for every stream at 4 Hz (as MAVProxy does) on top of the
defaults (OBSTACLE_DISTANCE at 10 Hz), and a companion-like client that sends RC overrides at
10 Hz of simulation time. The real-time factor is simulation time (``time_boot_ms`` of ATTITUDE)
over wall time at the receiver, measured after a warm-up.

    .venv/bin/python scripts/bench_sitl.py --speedups 1 10 20 --seconds 8
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl_helpers import SitlProcess, command  # noqa: E402


def measure(speedup: float, seconds: float, scenario: str, tmp: str) -> tuple[float, float]:
    """(real-time factor, messages per wall second) at ``speedup``."""
    proc = SitlProcess(Path(tmp), scenario=scenario, speedup=speedup, name=f"bench{speedup:g}").start()
    try:
        conn = proc.gcs()
        conn.mav.request_data_stream_send(1, 1, 0, 4, 1)
        command(conn, 511, 30, 100_000)  # ATTITUDE at 10 Hz: the clock we read
        command(conn, 176, 1, 0)
        command(conn, 400, 1, 2989)  # force-arm in MANUAL so that the boat really moves
        first = last = None
        n_msgs = 0
        next_override = 0.0
        t_end_warm = time.monotonic() + 1.0
        t_end = t_end_warm + seconds
        while time.monotonic() < t_end:
            now = time.monotonic()
            if now >= next_override:
                conn.mav.rc_channels_override_send(1, 1, 1600, 65535, 1660, 65535, 65535, 65535, 65535, 65535)
                next_override = now + 0.1 / speedup
            m = conn.recv_match(blocking=True, timeout=0.01)
            if m is None or now < t_end_warm:
                continue
            n_msgs += 1
            if m.get_type() == "ATTITUDE":
                if first is None:
                    first = (now, m.time_boot_ms * 1e-3)
                last = (now, m.time_boot_ms * 1e-3)
        conn.close()
        if first is None or last is None or last[0] <= first[0]:
            return float("nan"), 0.0
        return (last[1] - first[1]) / (last[0] - first[0]), n_msgs / seconds
    finally:
        proc.stop()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--speedups", type=float, nargs="+", default=[1.0, 10.0, 20.0])
    p.add_argument("--seconds", type=float, default=8.0, help="measurement window per speed-up (wall s)")
    p.add_argument("--scenario", default="primary")
    args = p.parse_args(argv)
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")
    print(f"{'speed-up':>9} {'real-time factor':>17} {'held':>7} {'msgs/s':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for k in args.speedups:
            rtf, rate = measure(k, args.seconds, args.scenario, tmp)
            print(f"{k:9g} {rtf:17.2f} {100 * rtf / k:6.1f}% {rate:8.0f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
