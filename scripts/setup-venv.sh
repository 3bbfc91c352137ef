#!/usr/bin/env bash
# Create .venv once and install nocvl into it with a CPU build of torch 2.13.0.
# Safe to rerun: what is installed already is kept.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$python" -m venv .venv
# shellcheck disable=SC1091
. .venv/bin/activate
if ! python -c "import torch" 2>/dev/null; then
    # The CPU wheel: PyPI's default Linux torch is a multi-GB CUDA build.
    python -m pip install -q --retries 1 --timeout 20 "torch==2.13.0" \
        --index-url https://download.pytorch.org/whl/cpu
fi
python -m pip install -q -e ".[test]"
