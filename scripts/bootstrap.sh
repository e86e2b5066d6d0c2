#!/usr/bin/env bash
# Create .venv (if needed) and install the project with its dev extra. Idempotent and quick when
# nothing changed. torch is pinned to 2.13.0 (a CPU build; other versions pull a multi-GB CUDA build).
# Where the package index offers only CUDA builds of it (stock PyPI on Linux x86_64), take the CPU one
# from PyTorch's index: TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu bash scripts/bootstrap.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "[bootstrap] creating .venv"
  "$PY" -m venv .venv
fi
stamp=.venv/.uanoa-installed
want=$(cat setup.cfg pyproject.toml scripts/bootstrap.sh | sha256sum | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "[bootstrap] installing the project into .venv (first run takes a few minutes)"
  .venv/bin/python -m pip install -q --upgrade pip 2>&1 | grep -v "^WARNING: Location" || true
  .venv/bin/python -m pip install -q ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"} "torch==2.13.0" 2>&1 \
    | grep -v "^WARNING: Location" || true
  .venv/bin/python -m pip install -q -e ".[dev]" 2>&1 | grep -v "^WARNING: Location" || true
  # MAVProxy for the ground-station tests: --no-deps avoids ~1 GB of GUI dependencies; the headless
  # ones come from the dev extra.
  .venv/bin/python -m pip install -q --no-deps "MAVProxy>=1.8" 2>&1 | grep -v "^WARNING: Location" || true
  .venv/bin/python -c "import sim, torch, pymavlink, mavsdk, filterpy"
  if .venv/bin/python -c "import sys, torch; sys.exit(torch.version.cuda is None)"; then
    echo "[bootstrap] note: torch is a CUDA build (several GB, not needed here); for the CPU build run" \
         "TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu bash scripts/bootstrap.sh after rm -rf .venv"
  fi
  echo "$want" > "$stamp"
fi
