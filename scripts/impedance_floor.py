"""How fast the station could run with its 2 ms impedance loop compiled (issue 14): the
expert's plug-insertion episode with the loop in Python (``station.impedance.compiled:
false``), against the same episode with the loop cut down to what any Python LeafSystem at
the plant's rate must still do.

    .venv/bin/python scripts/impedance_floor.py [--pairs 6] [--horizon 9.4] [--seed 0]

The cut-down loop evaluates the controller's inputs (the arm and finger states, the TCP and
gripper targets, the wrench at every stop check), reads its discrete state and writes the
values the full loop wrote at the same step of a first, recording run: the episode is the
same, step for step, and only the loop's own arithmetic (its pose algebra, the arm model's
kinematics and dynamics from Drake, the damping and null-space update) is gone. Each trial
runs in a fresh process, the variants in turn (ABC, then CBA); the medians of their wall
times and the ratios are printed. The cut-down loop bounds what compiling the loop's
arithmetic into one call could give the station; the third variant is that compiled call
(``station.impedance.compiled``).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def child(mode: str, recording: Path, seed: int, horizon: float) -> dict:
    import time

    import torch

    from forcerft_drake.episode import run_episode
    from forcerft_drake.scenario import load_scenario, scenario_task
    from forcerft_drake.stations.impedance import CartesianImpedanceController

    torch.set_num_threads(1)
    full = CartesianImpedanceController._update
    writes = []
    if mode == "record":
        def update(self, context, discrete_state):
            full(self, context, discrete_state)
            writes.append([discrete_state.get_vector(i).CopyToVector()
                           for i in range(discrete_state.num_groups())])
        CartesianImpedanceController._update = update
    elif mode == "floor":
        writes = pickle.loads(recording.read_bytes())
        step = iter(writes)

        def update(self, context, discrete_state):
            self._arm_state.Eval(context)
            self._finger_state.Eval(context)
            self._tcp_target.Eval(context)
            self._gripper_target.Eval(context)
            for index in (self._status_index, self._reference_index, self._dynamics_index,
                          self._finger_index):
                context.get_discrete_state(index).value()
            counter = int(context.get_discrete_state(self._reference_index).value()[7]) + 1
            if counter % self._stop_check_every == 0:
                self._wrench.Eval(context)
            for i, value in enumerate(next(step)):
                discrete_state.set_value(i, value)
        CartesianImpedanceController._update = update
    scenario = load_scenario(ROOT / "diagrams" / "plug_insertion.yaml",
                             {"seed": seed, "controller": "expert",
                              "station.impedance.compiled": mode == "compiled"})
    task = scenario_task(scenario)
    task.time_limit = horizon
    start = time.process_time()
    result, _ = run_episode(scenario, seed, task=task)
    cpu = time.process_time() - start
    if mode == "record":
        recording.write_bytes(pickle.dumps(writes))
    # The task's end state, to show that the cut-down loop drove the same episode.
    return {"wall": result.wall_time, "cpu": cpu, "steps": len(writes),
            "final": result.final_task_state}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=6, help="rounds of the three")
    parser.add_argument("--horizon", type=float, default=9.4,
                        help="simulated s (the expert inserts at 9.5 s on seed 0)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--in-process", action="store_true",
                        help="the Python loop and the compiled one only, alternating in this one "
                        "process (no per-process cost of loading the compiled code)")
    parser.add_argument("--child", nargs=2, metavar=("MODE", "RECORDING"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.child[0], Path(args.child[1]), args.seed, args.horizon)))
        return 0
    if args.in_process:
        walls = {"full": [], "compiled": []}
        for k in range(args.pairs):
            for mode in ("full", "compiled") if k % 2 == 0 else ("compiled", "full"):
                walls[mode].append(child(mode, Path(), args.seed, args.horizon)["wall"])
                print(f"  {mode:8s} wall {walls[mode][-1]:6.2f} s", flush=True)
        full, compiled = (statistics.median(walls[m]) for m in ("full", "compiled"))
        print(f"station, plug insertion, expert, seed {args.seed}, {args.horizon} s "
              f"simulated, in one process, medians of {args.pairs}: the Python loop "
              f"{full:.2f} s, compiled {compiled:.2f} s ({full / compiled:.2f}x)")
        return 0

    def run(mode: str, recording: Path) -> dict:
        out = subprocess.run(
            [sys.executable, __file__, "--child", mode, str(recording), "--seed",
             str(args.seed), "--horizon", str(args.horizon)],
            check=True, capture_output=True, text=True, cwd=ROOT,
            env={**os.environ, "OMP_NUM_THREADS": "1"}).stdout
        return json.loads(out.strip().splitlines()[-1])

    with tempfile.TemporaryDirectory() as scratch:
        recording = Path(scratch) / "writes.pkl"
        reference = run("record", recording)
        walls = {"full": [], "floor": [], "compiled": []}
        modes = ("full", "floor", "compiled")
        for k in range(args.pairs):
            for mode in modes if k % 2 == 0 else modes[::-1]:
                trial = run(mode, recording)
                # The compiled loop agrees to round-off only: its task state is compared
                # to a micrometre, the cut-down loop's exactly.
                same = (trial["final"] == reference["final"] if mode != "compiled" else
                        all(abs(a - b) < 1e-6 for a, b in zip(
                            trial["final"]["plug_offset_xy"],
                            reference["final"]["plug_offset_xy"], strict=True)))
                if not same:
                    raise SystemExit(f"{mode}: the episode ended elsewhere than the recording")
                walls[mode].append(trial["wall"])
                print(f"  {mode:8s} wall {trial['wall']:6.2f} s, CPU {trial['cpu']:6.2f} s",
                      flush=True)
    full, floor, compiled = (statistics.median(walls[m]) for m in modes)
    print(f"station, plug insertion, expert, seed {args.seed}, {args.horizon} s simulated, "
          f"{reference['steps']} loop steps, medians of {args.pairs}: the Python loop "
          f"{full:.2f} s; cut down to its inputs and state {floor:.2f} s ({full / floor:.2f}x); "
          f"compiled (station.impedance.compiled) {compiled:.2f} s ({full / compiled:.2f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
