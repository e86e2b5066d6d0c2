#!/usr/bin/env bash
# The main job: one episode in the primary scenario, written as a PNG (see README).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
exec .venv/bin/uanoa-demo "$@"
