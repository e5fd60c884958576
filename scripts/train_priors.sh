#!/usr/bin/env bash
# Reproduces the shipped priors from nothing (issue 10):
#   1. the rendered corpus (20,000 scenes per task, seeds from 200000),
#   2. the station backbone pretrained on it, copied to models/smolvlm2_station,
#   3. 50 scripted demonstrations per task (seeds from 0; the ring-on-peg expert misses the
#      peg on purpose in about half of them and recovers, as for the shipped ring prior:
#      docs/prior.md, "Session 26"; the plug expert skips the hover turn in about half of
#      them and makes it pressed on the socket top, as for the shipped plug force prior:
#      "Session 28"),
#   4. SFT of the force prior and of the SmolVLA-SFT baseline from that backbone (R7:
#      10,000 updates each; the ring and plug priors with --recovery-weight 4), copied to
#      models/priors/<task>/{force_prior,smolvla_sft}.
# Resumable: every step keeps what it finished; an interrupted corpus, pretraining or SFT
# continues where it stopped. Progress bars show on the terminal.
# Usage: bash scripts/train_priors.sh [WORKDIR=runs] [TASK...]
# Environment: SFT_FLAGS (e.g. "--freeze-vision") are passed to every train-prior.
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-runs}
shift $(( $# > 0 ? 1 : 0 ))
tasks=${*:-plug_insertion ring_on_peg wiping}
export OMP_NUM_THREADS=1
forcerft=.venv/bin/forcerft
backbone=models/smolvlm2_station

$forcerft render-corpus --out "$work/corpus" --samples-per-task 20000
if [ ! -f "$work/backbone/model.safetensors" ]; then
  resume=""; [ -f "$work/backbone/training/latest" ] && resume="--resume"
  $forcerft pretrain-backbone --corpus "$work/corpus" --out "$work/backbone" --updates 4000 $resume
fi
mkdir -p "$backbone"
for f in config.json model.safetensors pretrain.json processor_config.json tokenizer.json \
         tokenizer_config.json; do
  cp "$work/backbone/$f" "$backbone/"
done

for task in $tasks; do
  demos="$work/demos/$task"
  if [ ! -f "$demos/forcerft_demos.json" ]; then
    if [ -e "$demos" ]; then
      echo "train_priors: $demos is an unfinished collection; remove it to record again" >&2
      exit 1
    fi
    expert=()
    if [ "$task" = ring_on_peg ]; then
      expert=(--set expert.miss=0.5 --set expert.miss_radius=0.025 \
              --set expert.recover_height=-0.003)
    elif [ "$task" = plug_insertion ]; then
      expert=(--set expert.skip_turn=0.5 --set expert.recover_height=-0.004)
    fi
    $forcerft collect-demos --task "$task" --episodes 50 --out "$demos" "${expert[@]}"
  fi
  for kind in force_prior smolvla_sft; do
    ckpt="$work/priors/$task/$kind"
    flag=""; [ "$kind" = smolvla_sft ] && flag="--no-force"
    # The shipped ring and plug priors draw the recovery after the expert's injected noise
    # (the ring's recentring, the plug's pressed turn) 4x as often: a deviation from R7's
    # uniform draw, the same for both kinds (docs/prior.md, "Session 27", "Session 28").
    [ "$task" != wiping ] && flag="$flag --recovery-weight 4"
    if [ ! -f "$ckpt/model.safetensors" ]; then
      resume=""; [ -f "$ckpt/training/latest" ] && resume="--resume"
      # shellcheck disable=SC2086
      $forcerft train-prior --dataset "$demos" --out "$ckpt" --backbone "$backbone" $flag \
        ${SFT_FLAGS:-} $resume
    fi
    mkdir -p "models/priors/$task/$kind"
    cp "$ckpt/config.json" "$ckpt/model.safetensors" "$ckpt/forcerft_prior.json" "$ckpt"/policy_* \
       "models/priors/$task/$kind/"
  done
done
