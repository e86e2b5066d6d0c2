"""The fault and bad-input suite with its figures: runs tests/test_faults.py and lists what it measured.

Every test there prints its figures on ``FIGURE name: value`` lines (frames fed, crashes, overrides out
of range, the GNSS-jump estimate error, reconnect and recovery times, ...); this runs the file with
``pytest -s`` and prints those lines, the verdict and how long each test took.

    .venv/bin/python scripts/fault_suite.py              # everything (about a minute and a half)
    .venv/bin/python scripts/fault_suite.py -k "fuzz or malformed or gnss"   # in-process parts only
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("-k", default=None, help="pytest -k expression to run part of the suite")
    args = p.parse_args(argv)
    cmd = [sys.executable, "-m", "pytest", "-s", "-q", "-p", "no:cacheprovider", "--durations=0",
           str(REPO / "tests" / "test_faults.py")]
    if args.k:
        cmd += ["-k", args.k]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    wall = time.monotonic() - t0
    out = proc.stdout + proc.stderr
    figures = [m.group(1) for m in re.finditer(r"^.*?FIGURE (.*)$", out, re.M)]
    print("Fault suite figures")
    print("===================")
    for line in figures:
        name, _, value = line.partition(": ")
        print(f"- {name}: {value}")
    durations = [line.strip() for line in out.splitlines() if re.match(r"^\s*\d+\.\d+s (call|setup)\s", line)]
    if durations:
        print("\nSlowest parts")
        for line in durations[:12]:
            print(f"  {line}")
    verdict = next((line for line in reversed(out.splitlines()) if re.search(r"\d+ (passed|failed)", line)), "")
    print(f"\n{verdict.strip('= ')}  ({wall:.0f} s wall)")
    if proc.returncode != 0:
        print("\n--- pytest output (tail) ---")
        print(out[-6000:])
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
