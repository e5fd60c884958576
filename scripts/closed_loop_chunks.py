"""What the prior plans in closed loop, chunk by chunk, against what the task needs: the
diagnosis behind docs/prior.md's "Session 24" (issue 10).

    .venv/bin/python scripts/closed_loop_chunks.py diagrams/plug_insertion.yaml \
        --seeds 1000 1002 [--prior DIR] [--controller force_prior|smolvla_sft] [--every 2] \
        [--out F.json]

Runs each seed's episode with the scenario's prior and, at every chunk the prior computes,
prints the held object's state in the fixture's frame at the request (height above the
fixture origin, lateral offset, yaw error mod 90 deg for the plug) beside the chunk's own
plan: the yaw turn and the lateral move it commands by slots 3, 15 and 49 (R5: relative to
the request state, denormalized with the prior's frozen statistics, R3). A prior that turns
toward the opening plans a turn of the opposite sign to the yaw error; the ratio
``planned / needed`` is the closed-loop counterpart of scripts/teacher_forced.py's slope.
The plug's pose comes from the measured TCP and the episode's true grasp, as in
scripts/trace_record.py. On ring-on-peg the fixture is the peg's base and the yaw columns
read 0 (the ring is round).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from forcerft_drake.actions import from_model
from forcerft_drake.episode import run_episode
from forcerft_drake.prior.runtime import PriorPolicy
from forcerft_drake.scenario import load_scenario
from forcerft_drake.stations.kinematics import vector_to_pose
from forcerft_drake.tasks import make_task
from forcerft_drake.tasks.insertion import grasp_transform

SLOTS = (3, 15, 49)


def wrap90(deg):
    return (np.asarray(deg) + 45.0) % 90.0 - 45.0


def object_in_fixture(X_fixture, X_grasp, tcp6) -> tuple[np.ndarray, float]:
    X = X_fixture.inverse() @ vector_to_pose(np.asarray(tcp6)) @ X_grasp
    R = X.rotation().matrix()
    return X.translation(), float(np.rad2deg(np.arctan2(R[1, 0], R[0, 0])))


def fixture_pose(task: str, params: dict) -> tuple[float, float, float, float]:
    """The fixture's frame: the socket's origin and yaw, or the peg's base (no yaw: the ring
    is round, so its yaw error reads 0)."""
    if task == "plug_insertion":
        return tuple(params["socket"])
    return (*params["peg"], 0.0)


def run_seed(scenario, seed: int) -> tuple[list[dict], dict]:
    task = make_task(scenario.task)
    init = task.sample_initial_state(seed)
    x, y, z, yaw = fixture_pose(scenario.task, init.params)
    X_fixture = RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, z])
    X_grasp = grasp_transform(init.params["grasp"])
    chunks: list[dict] = []
    original = PriorPolicy.__call__

    def logged(self, observation):
        actions = original(self, observation)
        state = np.asarray(observation["tcp_state"], dtype=float)
        offset, obj_yaw = object_in_fixture(X_fixture, X_grasp, state[:6])
        if scenario.task != "plug_insertion":
            obj_yaw = 0.0
        entry = {"height_mm": offset[2] * 1e3, "offset_mm": (offset[:2] * 1e3).tolist(),
                 "yaw_error_deg": float(wrap90(obj_yaw)), "fz": float(observation["wrench"][2]),
                 "plan": {}}
        for slot in SLOTS:
            target = from_model(actions[slot], state, self.stats.action)
            planned, planned_yaw = object_in_fixture(X_fixture, X_grasp, target[:6])
            if scenario.task != "plug_insertion":
                planned_yaw = 0.0
            entry["plan"][slot] = {
                "turn_deg": float(wrap90(planned_yaw - obj_yaw)),
                "move_mm": ((planned[:2] - offset[:2]) * 1e3).tolist(),
                "descend_mm": float((offset[2] - planned[2]) * 1e3)}
        chunks.append(entry)
        return actions

    PriorPolicy.__call__ = logged
    try:
        result, _ = run_episode(scenario, seed)
    finally:
        PriorPolicy.__call__ = original
    start = wrap90(np.rad2deg(init.tcp_pose[5] - yaw)) if scenario.task == "plug_insertion" else 0.0
    summary = {"seed": seed, "success": bool(result.success),
               "start_yaw_error_deg": float(start),
               "final": result.final_task_state, "chunks": len(chunks)}
    return chunks, summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", help="a plug-insertion or ring-on-peg scenario YAML")
    parser.add_argument("--seeds", type=int, nargs="+", required=True)
    parser.add_argument("--prior", help="prior checkpoint (default: the scenario's)")
    parser.add_argument("--controller", choices=("force_prior", "smolvla_sft"),
                        help="which prior (default: the scenario's controller)")
    parser.add_argument("--every", type=int, default=2, help="print every N-th chunk")
    parser.add_argument("--out", help="write every chunk's numbers to this JSON file")
    args = parser.parse_args()
    overrides = {"prior.checkpoint": args.prior} if args.prior else {}
    if args.controller:
        overrides["controller"] = args.controller
    scenario = load_scenario(args.scenario, overrides)
    if scenario.task not in ("plug_insertion", "ring_on_peg"):
        raise SystemExit(f"error: {args.scenario} is a {scenario.task} scenario; this "
                         f"diagnosis reads a held object against its fixture")
    everything = []
    for seed in args.seeds:
        chunks, summary = run_seed(scenario, seed)
        everything.append({**summary, "per_chunk": chunks})
        print(f"seed {seed}: start yaw error {summary['start_yaw_error_deg']:+.1f} deg, "
              f"{'success' if summary['success'] else 'failure'}, {len(chunks)} chunks")
        print("  height  offset(x,y) mm   yaw err | turn@3 @15 @49 deg | move@49 mm  "
              "descend@49 | fz")
        for c in chunks[::max(1, args.every)]:
            p = c["plan"]
            print(f"  {c['height_mm']:6.1f}  ({c['offset_mm'][0]:5.1f},{c['offset_mm'][1]:5.1f})"
                  f"  {c['yaw_error_deg']:+6.1f} | {p[3]['turn_deg']:+5.1f} "
                  f"{p[15]['turn_deg']:+5.1f} {p[49]['turn_deg']:+5.1f} | "
                  f"({p[49]['move_mm'][0]:+5.1f},{p[49]['move_mm'][1]:+5.1f})  "
                  f"{p[49]['descend_mm']:+6.1f} | {c['fz']:+5.1f}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(everything, f, indent=1)


if __name__ == "__main__":
    main()
