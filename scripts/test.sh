#!/usr/bin/env bash
# Install everything the tests need into .venv, then run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_venv.sh "test,train,docs,rllib"
# two pytest-xdist workers (the Ray tests share one, --dist loadgroup); -n 0 runs serially
exec .venv/bin/python -m pytest -q -n 2 --dist loadgroup "$@"
