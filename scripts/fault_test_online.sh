#!/usr/bin/env bash
# Determinism and kill -9 fault test of `forcerft online` on the real simulated loop (issue 5).
#
#   bash scripts/fault_test_online.sh [WORKDIR] [BUDGET_MINUTES]
#
# Runs the same short online run twice (A, B), and a third time (K) that is SIGKILLed a few
# seconds after its first checkpoint and then continued with --resume. Passes when A and B,
# and A and K, end with bit-identical actor, critics and optimizer state, equal counters and
# identical metrics. About 5 minutes with the default 1.5-minute budget.
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-runs/fault_test_online}
budget=${2:-1.5}
if [ -e "$work" ]; then
  echo "fault_test_online: $work exists; give a new directory" >&2
  exit 2
fi
mkdir -p "$work"
run() { OMP_NUM_THREADS=1 .venv/bin/forcerft online --task plug_insertion --budget-minutes "$budget" --quiet "$@"; }

run --out "$work/A"
run --out "$work/B"
# exec: $! must be the forcerft process itself, not a subshell that kill -9 would leave
# its child running behind.
(exec env OMP_NUM_THREADS=1 .venv/bin/forcerft online --task plug_insertion \
  --budget-minutes "$budget" --quiet --out "$work/K") &
pid=$!
until [ -f "$work/K/checkpoints/latest" ]; do
  kill -0 "$pid" 2>/dev/null || { echo "fault_test_online: K ended before its first checkpoint" >&2; exit 1; }
  sleep 1
done
sleep 5
kill -9 "$pid" && echo "killed K (pid $pid) after checkpoint $(cat "$work/K/checkpoints/latest")"
wait "$pid" 2>/dev/null || true
run --out "$work/K" --resume

.venv/bin/python - "$work" <<'EOF'
import sys
from pathlib import Path

import torch

work = Path(sys.argv[1])


def final(run):
    latest = (run / "checkpoints" / "latest").read_text().strip()
    return latest, torch.load(run / "checkpoints" / latest / "state.pt", weights_only=False)


def tensors(obj):
    if torch.is_tensor(obj):
        yield obj
    elif isinstance(obj, dict):
        for key in sorted(obj, key=str):
            yield from tensors(obj[key])
    elif isinstance(obj, list | tuple):
        for item in obj:
            yield from tensors(item)


name_a, a = final(work / "A")
ok = True
for other in ("B", "K"):
    name, b = final(work / other)
    same = {key: all(torch.equal(x, y) for x, y in zip(tensors(a[key]), tensors(b[key]),
                                                       strict=True))
            for key in ("actor", "critics", "actor_optimizer", "critic_optimizer")}
    same["counters"] = a["counters"] == b["counters"]
    same["metrics"] = (work / "A" / "metrics.jsonl").read_text() == (
        work / other / "metrics.jsonl").read_text()
    same["checkpoint"] = name == name_a
    print(f"A vs {other}: " + ", ".join(f"{k} {'identical' if v else 'DIFFERENT'}"
                                        for k, v in same.items()))
    ok &= all(same.values())
print("PASS" if ok else "FAIL")
sys.exit(0 if ok else 1)
EOF
