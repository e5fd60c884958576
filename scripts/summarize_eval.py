"""Markdown table of the success counts written by scripts/evaluate_scripted.sh or
scripts/evaluate_priors.sh (whichever controllers have result files in the folder).

    .venv/bin/python scripts/summarize_eval.py [runs/eval_scripted]
"""

import collections
import json
import statistics
import sys
from pathlib import Path

TASKS = ["plug_insertion", "ring_on_peg", "wiping"]
CONTROLLERS = ["expert", "nominal", "idle", "smolvla_sft", "force_prior"]


def outcome(result: dict) -> str:
    if result["success"]:
        return "success"
    if result["protective_stop"]:
        return f"stop ({result['stop_cause']})"
    return "lost object (reset)" if result.get("reset_needed") else "timeout"


def main() -> None:
    folder = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/eval_scripted")
    print("| task | controller | successes / 30 | outcomes | median time to success (s) |")
    print("|---|---|---|---|---|")
    for task in TASKS:
        for controller in CONTROLLERS:
            path = folder / f"{task}_{controller}.json"
            if not path.exists():
                continue
            report = json.loads(path.read_text())
            results = report["results"]
            counts = collections.Counter(outcome(r) for r in results)
            times = [r["duration"] for r in results if r["success"]]
            median = f"{statistics.median(times):.1f}" if times else "–"
            modes = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
            print(f"| {task} | {controller} | {report['successes']}/{report['episodes']} | "
                  f"{modes} | {median} |")


if __name__ == "__main__":
    main()
