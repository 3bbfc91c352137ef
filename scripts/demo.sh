#!/usr/bin/env bash
# Set up, then run the main job on the embedded synthetic benchmark and print its table.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup-venv.sh
.venv/bin/nocvl run --dataset synthetic --retrieval vlad --features sift --matcher mnn "$@"
