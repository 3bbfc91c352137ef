#!/usr/bin/env bash
# Set up, fetch the offline weight files once (verified, cached in the torch hub folder),
# then run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup-venv.sh
.venv/bin/nocvl weights fetch || echo "weights could not be fetched: tests that need them will skip"
.venv/bin/python -m pytest -q "$@"
