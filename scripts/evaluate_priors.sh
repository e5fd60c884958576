#!/usr/bin/env bash
# Reproduces the prior success counts of the README: SmolVLA-SFT and the force prior (R8),
# shipped checkpoints, 30 seeded initial states (seeds 1000-1029, disjoint from the
# demonstration seeds 0-99). Usage: bash scripts/evaluate_priors.sh [OUTDIR] [JOBS] [TASK...]
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/eval_priors}
jobs=${2:-2}
shift $(( $# > 2 ? 2 : $# ))
tasks=${*:-plug_insertion ring_on_peg wiping}
mkdir -p "$out"
for task in $tasks; do
  for controller in force_prior smolvla_sft; do
    file="$out/${task}_${controller}.json"
    [ -f "$file" ] && { echo "skip $file (exists)"; continue; }
    .venv/bin/forcerft evaluate "diagrams/$task.yaml" --controller "$controller" \
      --episodes 30 --first-seed 1000 --jobs "$jobs" --quiet --out "$file"
  done
done
.venv/bin/python scripts/summarize_eval.py "$out"
