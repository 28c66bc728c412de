#!/usr/bin/env bash
# Install what the main job needs into .venv, then run it (see README): the main
# comparison (every policy under no faults, 30 % loss and one robot failing, held-out
# seeds) into results/compare, then the thesis's experiments with their published
# numbers beside ours into results/thesis. Extra arguments go to both commands; a run
# replaces earlier results unless --resume is given (then it finishes an interrupted
# run from the folders' episode journals).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_venv.sh "eval"
mode=(--overwrite)
for a in "$@"; do
    if [[ "$a" == "--resume" || "$a" == "--overwrite" ]]; then mode=(); fi
done
.venv/bin/alliance-marl compare --out results/compare "${mode[@]}" "$@"
exec .venv/bin/alliance-marl experiment thesis --out results/thesis "${mode[@]}" "$@"
