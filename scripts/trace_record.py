"""Where the held object was at each decision of a recorded insertion episode, in the
fixture's frame: the diagnosis behind docs/prior.md's "Task geometry" (issue 10).

    .venv/bin/python scripts/trace_record.py runs/X/episode.mcap [--every 5]

For each printed decision: the simulated time, the object's reference point (plug or ring
bottom centre) relative to the fixture axis in mm (socket frame; the peg's is the world's
orientation), its height above the fixture origin (socket: hole bottom; peg: base top), the
plug's yaw error to the opening in degrees (mod 90), the measured wrist force along z, the
arbiter's mode and the chunk slot. The object pose comes from the measured TCP state and the
*true* grasp of the episode's initial state (read from the record), so it is exact as long as
the object has not slipped in the fingers.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from forcerft_drake.records import read_episode
from forcerft_drake.stations.kinematics import vector_to_pose
from forcerft_drake.tasks import make_task
from forcerft_drake.tasks.insertion import grasp_transform


def fixture_frame(task_name: str, params: dict) -> RigidTransform:
    if task_name == "plug_insertion":
        x, y, z, yaw = params["socket"]
        return RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, z])
    if task_name == "ring_on_peg":
        return RigidTransform(list(params["peg"]))
    raise SystemExit(f"error: {task_name} has no insertion fixture")


def trace(path: str, every: int) -> list[str]:
    record = read_episode(path)
    episode = {k: json.loads(v) for k, v in record.metadata["episode"].items()}
    task_name, init = episode["task"], episode["initial_state"]
    make_task(task_name)  # an unknown task name fails here, with the task registry's message
    X_fixture = fixture_frame(task_name, init["params"])
    X_grasp = grasp_transform(init["params"]["grasp"])
    lines = [f"{task_name}, {episode['controller']}, seed {episode['seed']}"]
    perceived = init["params"]["perceived"]["fixture"]
    p = X_fixture.inverse() @ np.array(perceived[:3])
    lines.append(f"perceived fixture (scripted controllers' estimate): "
                 f"({p[0] * 1e3:.1f}, {p[1] * 1e3:.1f}) mm")
    for d in record.decisions[::every]:
        X = X_fixture.inverse() @ vector_to_pose(np.asarray(d["s"][:6])) @ X_grasp
        off = X.translation()
        R = X.rotation().matrix()
        yaw = np.rad2deg(np.arctan2(R[1, 0], R[0, 0]))
        lines.append(f"t={d['t_selection']:5.1f} s  offset=({off[0] * 1e3:6.1f},"
                     f"{off[1] * 1e3:6.1f}) mm  height={off[2] * 1e3:6.1f} mm  "
                     f"yaw={(yaw + 45) % 90 - 45:5.1f} deg  fz={d['w'][2]:5.1f} N  "
                     f"{d['mode']}  slot={d['slot']}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("record", help="episode.mcap of a plug or ring episode")
    parser.add_argument("--every", type=int, default=5, help="print every N-th decision")
    args = parser.parse_args()
    print("\n".join(trace(args.record, max(1, args.every))))


if __name__ == "__main__":
    main()
