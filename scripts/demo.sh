#!/usr/bin/env bash
# The main job: the MAVLink simulator and the companion as two processes, the shipped UANOA policy
# sailing one episode of the primary scenario over MAVLink (SITL). Writes out/demo.json and a PNG of
# the track in out/demo/. A ground station may watch on UDP 14550 (QGroundControl, or
# `.venv/bin/mavproxy.py --master udpin:0.0.0.0:14550`; the companion's own lines: scripts/watch_companion.py).
# Extra arguments go to uanoa-sitl (see --help).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
exec .venv/bin/uanoa-sitl --scenario primary --episodes 1 --seed 0 --speedup 2 --gcs udp:127.0.0.1:14550 \
  --json out/demo.json --png-dir out/demo "$@"
