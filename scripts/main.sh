#!/usr/bin/env bash
# Install what the main job needs into .venv, then run it: the thesis's experiments
# with their comparison tables (see README). Extra arguments go to the command.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_venv.sh "eval"
exec .venv/bin/alliance-marl experiment thesis --out results "$@"
