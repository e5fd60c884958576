"""Markdown table of evaluation results: the files written by scripts/evaluate_scripted.sh or
scripts/evaluate_priors.sh (whichever controllers have result files in the folder), or any
``forcerft evaluate --out`` files named on the command line.

    .venv/bin/python scripts/summarize_eval.py [runs/eval_scripted]
    .venv/bin/python scripts/summarize_eval.py A.json B.json ...

For plug insertion and ring-on-peg the last column is the median lateral offset of the held
object from the fixture's axis at the end of the failed trials (issue 10's figure). For plug
insertion a second table counts the successes by how far the start's tool yaw is from the
opening's (mod 90 deg): a square plug enters only within a few degrees of it, so this shows
whether a prior turns the tool or succeeds only from starts that are already aligned; with
results that carry it (``plug_yaw_error_deg``), also the failures' median final yaw error.
For wiping a second table counts the ink cells removed, the boards left clean and the trials
that ended with the eraser lifted off the board (R28's success needs all three: no ink,
lifted, still), which tells a prior that never reaches the ink from one that never lifts.
"""

import collections
import itertools
import json
import math
import statistics
import sys
from pathlib import Path

TASKS = ["plug_insertion", "ring_on_peg", "wiping"]
CONTROLLERS = ["expert", "nominal", "idle", "smolvla_sft", "force_prior"]
OFFSET_KEYS = ("plug_offset_xy", "ring_offset_xy")
YAW_BINS = (7.0, 15.0)  # deg: edges of the start-yaw bins of the plug table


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


def start_yaw_offset_deg(seed: int) -> float:
    """The start's tool yaw from the socket opening's, wrapped to [-45, 45) deg."""
    from forcerft_drake.tasks.plug_insertion import PlugInsertion

    init = PlugInsertion().sample_initial_state(seed)
    offset = math.degrees(init.tcp_pose[5] - init.params["socket"][3])
    return (offset + 45.0) % 90.0 - 45.0


def yaw_row(path: Path, label: str) -> str:
    results = json.loads(path.read_text())["results"]
    edges = (0.0, *YAW_BINS, 45.0)
    cells = []
    for low, high in itertools.pairwise(edges):
        trials = [r for r in results if low <= abs(start_yaw_offset_deg(r["seed"])) < high]
        cells.append(f"{sum(r['success'] for r in trials)}/{len(trials)}")
    final = [abs(r["final_task_state"]["plug_yaw_error_deg"]) for r in results
             if not r["success"] and "plug_yaw_error_deg" in (r.get("final_task_state") or {})]
    median = f"{statistics.median(final):.1f}" if final else "–"
    return f"| {label} | {' | '.join(cells)} | {median} |"


def wiping_row(path: Path, label: str) -> str:
    from forcerft_drake.tasks.wiping import LIFTED_CLEARANCE

    states = [r["final_task_state"] for r in json.loads(path.read_text())["results"]]
    total = sum(s["cells_total"] for s in states)
    removed = total - sum(s["cells_remaining"] for s in states)
    clean = sum(s["cells_remaining"] == 0 for s in states)
    lifted = sum(s["felt_clearance"] > LIFTED_CLEARANCE for s in states)
    return f"| {label} | {removed}/{total} | {clean}/{len(states)} | {lifted}/{len(states)} |"


def result_files(arguments: list[str]):
    for argument in arguments:
        path = Path(argument)
        if path.is_file():
            yield path, path.stem
            continue
        for task in TASKS:
            for controller in CONTROLLERS:
                file = path / f"{task}_{controller}.json"
                if file.exists():
                    yield file, f"{task} / {controller}"


def main() -> None:
    files = list(result_files(sys.argv[1:] or ["runs/eval_scripted"]))
    print("| result | successes | outcomes | median time to success (s) | "
          "failures' median final offset (mm) |")
    print("|---|---|---|---|---|")
    for path, label in files:
        print(row(path, label))
    plug = [(p, label) for p, label in files
            if json.loads(p.read_text()).get("task") == "plug_insertion"]
    if plug:
        edges = (0, *(int(e) for e in YAW_BINS), 45)
        bins = " | ".join(f"start yaw {a}-{b} deg" for a, b in itertools.pairwise(edges))
        print(f"\n| plug result | {bins} | failures' median final yaw error (deg) |")
        print("|---|" + "---|" * (len(edges) - 1) + "---|")
        for path, label in plug:
            print(yaw_row(path, label))
    wiping = [(p, label) for p, label in files if json.loads(p.read_text()).get("task") == "wiping"]
    if wiping:
        print("\n| wiping result | ink cells removed | boards clean | ended lifted |")
        print("|---|---|---|---|")
        for path, label in wiping:
            print(wiping_row(path, label))


if __name__ == "__main__":
    main()
