#!/usr/bin/env bash
# Run the whole test suite in the project's own virtual environment (created on first use).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
exec .venv/bin/python -m pytest -q "$@"
