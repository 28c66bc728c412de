#!/usr/bin/env bash
# Install what the main job needs into .venv, then run it.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_venv.sh "eval"
exec .venv/bin/alliance-marl run --env orchard_v0 --preset default --policy alliance --seed 0 "$@"
