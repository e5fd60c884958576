"""Real-time factor of the SimStation with the scripted expert, per task (issue 2).

    .venv/bin/python scripts/benchmark_station.py [--seeds 1000 1001 1002] [--repeats 3]

Each (task, seed) episode is simulated ``--repeats`` times; the script prints the median
real-time factor (simulated s / wall s, excluding diagram construction) per task, and a
split of one episode's wall time into the plant's contact step and the Python systems.
Run it on an otherwise idle machine: timings on two shared cores are noisy.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import statistics

from forcerft_drake.episode import run_episode
from forcerft_drake.scenario import Scenario
from forcerft_drake.tasks import TASKS, make_task


def expert(task) -> Scenario:
    """The scripted expert on the default station."""
    return Scenario(task=task.name, controller="expert")


CALLBACKS = ("impedance.py", "_update"), ("base.py", "_tick"), ("whiteboard.py", "_update")


def python_share(task, seed) -> float:
    """Fraction of wall time inside the project's per-step Python callbacks (impedance loop
    with its F/T and workspace checks, the 10 Hz scripted controller, the whiteboard ink),
    the rest being the plant's contact step and the framework. Measured under cProfile, which
    inflates Python time, so this is an upper bound."""
    profile = cProfile.Profile()
    profile.enable()
    run_episode(expert(task), seed, task=task)
    profile.disable()
    stats = pstats.Stats(profile)
    total = own = 0.0
    for (filename, _, function), (_, _, _, cumtime, _) in stats.stats.items():
        total = max(total, cumtime)
        if any(filename.endswith(f) and function == name for f, name in CALLBACKS):
            own += cumtime
    return own / total if total else 0.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001, 1002])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tasks", nargs="+", default=sorted(TASKS))
    args = parser.parse_args()
    report = {}
    for name in args.tasks:
        task = make_task(name)
        factors = []
        for seed in args.seeds:
            for _ in range(args.repeats):
                result, _ = run_episode(expert(task), seed, task=task)
                factors.append(result.real_time_factor)
        report[name] = {"median_real_time_factor": statistics.median(factors),
                        "min": min(factors), "max": max(factors), "runs": len(factors),
                        "python_systems_share": python_share(task, args.seeds[0])}
        print(f"{name:15s} median RTF {report[name]['median_real_time_factor']:.2f} "
              f"(min {min(factors):.2f}, max {max(factors):.2f}, {len(factors)} runs); "
              f"Python systems {100 * report[name]['python_systems_share']:.0f}% of wall time",
              flush=True)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
