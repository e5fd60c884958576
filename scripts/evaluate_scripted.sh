#!/usr/bin/env bash
# Reproduces the scripted-controller success counts of the README (30 seeded initial states,
# seeds 1000-1029, per task and controller). Usage: bash scripts/evaluate_scripted.sh [OUTDIR] [JOBS]
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/eval_scripted}
jobs=${2:-2}
mkdir -p "$out"
for pair in plug_insertion:expert ring_on_peg:expert wiping:expert \
            plug_insertion:nominal ring_on_peg:nominal \
            plug_insertion:idle ring_on_peg:idle wiping:idle wiping:nominal; do
  task=${pair%%:*}; controller=${pair##*:}
  file="$out/${task}_${controller}.json"
  [ -f "$file" ] && { echo "skip $file (exists)"; continue; }
  .venv/bin/forcerft evaluate "diagrams/$task.yaml" --controller "$controller" \
    --episodes 30 --first-seed 1000 --jobs "$jobs" --quiet --out "$file"
done
.venv/bin/python scripts/summarize_eval.py "$out"
