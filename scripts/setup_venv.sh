#!/usr/bin/env bash
# Create .venv (if missing) and install alliance_marl with the given extras.
# Usage: scripts/setup_venv.sh EXTRAS   (e.g. "test" or "eval,render")
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:-}"
py="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    "$py" -m venv .venv
fi
pip=".venv/bin/pip"
"$pip" install --quiet --disable-pip-version-check --upgrade pip >/dev/null
if [[ ",$extras," == *",train,"* ]]; then
    # CPU build of torch first: a bare 'torch' requirement can pull a multi-GB CUDA build.
    "$pip" install --quiet --disable-pip-version-check "torch==2.13.0"
fi
if [ -n "$extras" ]; then
    "$pip" install --quiet --disable-pip-version-check -e ".[${extras}]"
else
    "$pip" install --quiet --disable-pip-version-check -e .
fi
