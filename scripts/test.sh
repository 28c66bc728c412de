#!/usr/bin/env bash
# Install everything the tests need into .venv, then run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_venv.sh "test,train,docs,rllib"
exec .venv/bin/python -m pytest -q "$@"
