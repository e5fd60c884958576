"""Speed of this tree against a baseline tree, as interleaved A/B runs (issue 14).

    .venv/bin/python scripts/benchmark_speed.py [--baseline REV | --baseline-dir DIR]
        [--case station main] [--seed 0] [--horizon S] [--pairs 5] [--set KEY=VALUE ...]

Each case is one episode from the same initial state, run in a fresh process per trial,
alternately on the baseline (``git archive REV``, default HEAD, or a source tree DIR) and on
this working tree (ABBA order, so that a drifting load on a shared machine falls on both).
It prints per case the median wall time of each side (diagram construction excluded), their
ratio (baseline / this tree: > 1 means this tree is faster), the same for the process's CPU
time (steadier than wall time where other jobs share the cores) and whether the two ended in
bit-identical states: every discrete state of the whole diagram hashed at the end, with the
outcome and the simulated time. ``--set KEY=VALUE`` applies a scenario setting to this
tree's runs only (a faster option against the default, e.g.
``station.impedance.compiled=true``). A change that is not meant to be physical must print
``identical: yes``.

Cases:
- ``station``: plug insertion, scripted expert (the station's own loop; no renders);
- ``main``: the README's main command: force prior, both cameras, MCAP recorder, no replay;
- ``ring``: ring-on-peg with the expert.

``--horizon`` ends each episode there at the latest (simulated s; default: each task's
R29 limit), so the main scenario can be compared in minutes instead of an hour.
Speed goals belong here, not in timed tests: the suite runs on machines of any speed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASES = {  # name: (scenario file, controller, record)
    "station": ("diagrams/plug_insertion.yaml", "expert", False),
    "main": ("diagrams/plug_insertion.yaml", "force_prior", True),
    "ring": ("diagrams/ring_on_peg.yaml", "expert", False),
}


def child(case: str, seed: int, horizon: float | None, settings: dict | None = None) -> dict:
    """One episode of ``case`` with whatever ``forcerft_drake`` is first on sys.path; the
    same loop as ``run_episode`` (the outcome checks of ``advance_until_done``), cut at
    ``horizon``."""
    import torch

    torch.set_num_threads(1)
    from pydrake.systems.analysis import Simulator

    import forcerft_drake
    from forcerft_drake.episode import advance_until_done, build_episode
    from forcerft_drake.scenario import load_scenario
    from forcerft_drake.tasks import make_task

    path, controller, record = CASES[case]
    scenario = load_scenario(str(Path.cwd() / path), {"controller": controller,
                                                       "seed": seed, **(settings or {})})
    task = make_task(scenario.task)
    if horizon is not None:
        task.time_limit = min(task.time_limit, horizon)
    with tempfile.TemporaryDirectory() as scratch:
        bundle = build_episode(scenario, seed, task=task,
                               record_path=Path(scratch) / "e.mcap" if record else None)
        if bundle.prior is not None:
            bundle.prior.reset(seed)
        simulator = Simulator(bundle.diagram)
        context = simulator.get_mutable_context()
        bundle.station.set_initial_state(context)
        start, cpu = time.perf_counter(), time.process_time()
        simulator.Initialize()
        outcome = advance_until_done(simulator, task, bundle.station, bundle.init)
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    digest = hashlib.sha256()
    state = context.get_discrete_state()
    for group in range(state.num_groups()):
        digest.update(state.get_vector(group).value().tobytes())
    station_context = bundle.station.GetMyContextFromRoot(context)
    tcp = bundle.station.GetOutputPort("tcp_state").Eval(station_context)
    digest.update(tcp.tobytes())
    digest.update(repr((context.get_time(), outcome)).encode())
    return {"wall_s": wall, "cpu_s": cpu, "sim_s": context.get_time(), "outcome": list(outcome),
            "tcp_state": tcp.tolist(), "state_sha256": digest.hexdigest(),
            "package": str(Path(forcerft_drake.__file__).parent.parent)}


def run_child(tree: Path, case: str, seed: int, horizon: float | None,
              settings: list[str] = ()) -> dict:
    command = [sys.executable, str(Path(__file__).resolve()), "--child", case,
               "--seed", str(seed)]
    for setting in settings:
        command += ["--set", setting]
    if horizon is not None:
        command += ["--horizon", str(horizon)]
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1")
    out = subprocess.run(command, cwd=tree, env=env, check=True, capture_output=True,
                         text=True).stdout
    result = json.loads(out.strip().splitlines()[-1])
    if Path(result["package"]).resolve() != tree.resolve():
        raise RuntimeError(f"{tree}: imported forcerft_drake from {result['package']}")
    return result


def cpu_name() -> str:
    try:
        return next(line.split(":", 1)[1].strip() for line in
                    Path("/proc/cpuinfo").read_text().splitlines()
                    if line.startswith("model name"))
    except (OSError, StopIteration):
        return "unknown CPU"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="HEAD", help="git revision (default HEAD)")
    parser.add_argument("--baseline-dir", type=Path, help="a source tree instead of REV")
    parser.add_argument("--this-dir", type=Path, default=ROOT,
                        help="the tree to compare (default: this working tree)")
    parser.add_argument("--case", nargs="+", default=["station"], choices=sorted(CASES))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--horizon", type=float, help="simulated s at most per episode")
    parser.add_argument("--pairs", type=int, default=5, help="A/B pairs per case")
    parser.add_argument("--json", type=Path, help="also write the results as JSON")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a scenario setting for this tree's runs only (repeatable), "
                        "e.g. station.impedance.compiled=true")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        import yaml

        settings = {}
        for setting in args.set:
            key, _, value = setting.partition("=")
            settings[key] = yaml.safe_load(value)
        print(json.dumps(child(args.child, args.seed, args.horizon, settings)))
        return 0

    with tempfile.TemporaryDirectory() as scratch:
        if args.baseline_dir is not None:
            base, label = args.baseline_dir.resolve(), str(args.baseline_dir)
        else:
            base = Path(scratch) / "baseline"
            base.mkdir()
            archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.baseline],
                                     check=True, capture_output=True).stdout
            subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
            label = args.baseline
        this = args.this_dir.resolve()
        print(f"baseline {label} against this tree ({this}"
              f"{', ' + ' '.join(args.set) if args.set else ''}); CPU {cpu_name()}, "
              f"{os.cpu_count()} cores; seed {args.seed}, horizon {args.horizon}", flush=True)
        report = {}
        for case in args.case:
            runs = {"baseline": [], "this": []}
            for pair in range(args.pairs):
                order = ("baseline", "this") if pair % 2 == 0 else ("this", "baseline")
                for side in order:
                    tree = base if side == "baseline" else this
                    runs[side].append(run_child(tree, case, args.seed, args.horizon,
                                                args.set if side == "this" else ()))
                    last = runs[side][-1]
                    print(f"  {case} {side:8s} wall {last['wall_s']:7.2f} s, "
                          f"CPU {last['cpu_s']:7.2f} s", flush=True)
            medians = {side: statistics.median(r["wall_s"] for r in rs)
                       for side, rs in runs.items()}
            cpu = {side: statistics.median(r["cpu_s"] for r in rs) for side, rs in runs.items()}
            hashes = {r["state_sha256"] for rs in runs.values() for r in rs}
            final = runs["this"][-1]
            report[case] = {"median_wall_s": medians, "ratio": medians["baseline"] /
                            medians["this"], "median_cpu_s": cpu,
                            "cpu_ratio": cpu["baseline"] / cpu["this"],
                            "identical": len(hashes) == 1,
                            "sim_s": final["sim_s"], "outcome": final["outcome"],
                            "runs": runs}
            print(f"{case}: baseline {medians['baseline']:.2f} s, this tree "
                  f"{medians['this']:.2f} s (medians of {args.pairs}, {final['sim_s']:.1f} s "
                  f"simulated): ratio {report[case]['ratio']:.2f}x; CPU time "
                  f"{cpu['baseline']:.2f} s against {cpu['this']:.2f} s, ratio "
                  f"{report[case]['cpu_ratio']:.2f}x; identical: "
                  f"{'yes' if report[case]['identical'] else 'NO'}", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"baseline": label, "cpu": cpu_name(),
                                         "seed": args.seed, "horizon": args.horizon,
                                         "cases": report}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
