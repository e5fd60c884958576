"""Markdown table of evaluation results: the files written by scripts/evaluate_scripted.sh or
scripts/evaluate_priors.sh (whichever controllers have result files in the folder), or any
``forcerft evaluate --out`` files named on the command line.

    .venv/bin/python scripts/summarize_eval.py [runs/eval_scripted]
    .venv/bin/python scripts/summarize_eval.py A.json B.json ...

For plug insertion and ring-on-peg the last column is the median lateral offset of the held
object from the fixture's axis at the end of the failed trials (issue 10's figure).
"""

import collections
import json
import math
import statistics
import sys
from pathlib import Path

TASKS = ["plug_insertion", "ring_on_peg", "wiping"]
CONTROLLERS = ["expert", "nominal", "idle", "smolvla_sft", "force_prior"]
OFFSET_KEYS = ("plug_offset_xy", "ring_offset_xy")


def outcome(result: dict) -> str:
    if result["success"]:
        return "success"
    if result["protective_stop"]:
        return f"stop ({result['stop_cause']})"
    return "lost object (reset)" if result.get("reset_needed") else "timeout"


def failed_offset_mm(results: list[dict]) -> str:
    offsets = []
    for result in results:
        state = result.get("final_task_state") or {}
        key = next((k for k in OFFSET_KEYS if k in state), None)
        if key is not None and not result["success"]:
            offsets.append(1000 * math.hypot(*state[key]))
    return f"{statistics.median(offsets):.2f}" if offsets else "–"


def row(path: Path, label: str) -> str:
    report = json.loads(path.read_text())
    results = report["results"]
    counts = collections.Counter(outcome(r) for r in results)
    times = [r["duration"] for r in results if r["success"]]
    median = f"{statistics.median(times):.1f}" if times else "–"
    modes = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
    return (f"| {label} | {report['successes']}/{report['episodes']} | {modes} | {median} | "
            f"{failed_offset_mm(results)} |")


def main() -> None:
    arguments = sys.argv[1:] or ["runs/eval_scripted"]
    print("| result | successes | outcomes | median time to success (s) | "
          "failures' median final offset (mm) |")
    print("|---|---|---|---|---|")
    for argument in arguments:
        path = Path(argument)
        if path.is_file():
            print(row(path, path.stem))
            continue
        for task in TASKS:
            for controller in CONTROLLERS:
                file = path / f"{task}_{controller}.json"
                if file.exists():
                    print(row(file, f"{task} / {controller}"))


if __name__ == "__main__":
    main()
