#!/usr/bin/env bash
# Install everything the tests need into .venv, then run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_venv.sh "test,train,docs,rllib"
# compile the numba kernels once, into numba's on-disk cache, so the two workers load
# them instead of both compiling them at the same time
.venv/bin/python -m alliance_marl.compile
# two pytest-xdist workers (the Ray tests share one, --dist loadgroup); -n 0 runs serially
exec .venv/bin/python -m pytest -q -n 2 --dist loadgroup "$@"
