#!/usr/bin/env bash
# Reproduces the shipped priors (models/priors/<task>/{force_prior,smolvla_sft}): 50 scripted
# demonstrations per task (seeds from 0), then SFT of the force prior and of the SmolVLA-SFT
# baseline (R7: 10,000 updates each), then copies the final checkpoints into models/priors.
# Resumable: finished datasets and checkpoints are kept, an interrupted SFT run resumes.
# Usage: bash scripts/train_priors.sh [WORKDIR=runs] [TASK...]
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-runs}
shift $(( $# > 0 ? 1 : 0 ))
tasks=${*:-plug_insertion ring_on_peg wiping}
export OMP_NUM_THREADS=1
for task in $tasks; do
  demos="$work/demos/$task"
  if [ ! -f "$demos/forcerft_demos.json" ]; then
    if [ -e "$demos" ]; then
      echo "train_priors: $demos is an unfinished collection; remove it to record again" >&2
      exit 1
    fi
    .venv/bin/forcerft collect-demos --task "$task" --episodes 50 --out "$demos" --quiet
  fi
  for kind in force_prior smolvla_sft; do
    ckpt="$work/priors/$task/$kind"
    flag=""; [ "$kind" = smolvla_sft ] && flag="--no-force"
    if [ ! -f "$ckpt/model.safetensors" ]; then
      resume=""; [ -f "$ckpt/training/latest" ] && resume="--resume"
      .venv/bin/forcerft train-prior --dataset "$demos" --out "$ckpt" $flag $resume --quiet
    fi
    mkdir -p "models/priors/$task/$kind"
    cp "$ckpt/config.json" "$ckpt/model.safetensors" "$ckpt/forcerft_prior.json" \
       "models/priors/$task/$kind/"
  done
done
