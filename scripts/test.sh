#!/usr/bin/env bash
# Set up, fetch the offline weight files once (cached), then run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup-venv.sh
.venv/bin/python -m pytest -q "$@"
