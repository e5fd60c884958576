"""Where wiping records first touch the board, against where the sweeping expert touches
(issue 10's diagnosis, docs/prior.md "Session 37").

    .venv/bin/python scripts/wiping_touchdown.py RECORDS_DIR [--ink-region 0.08 0.12]

RECORDS_DIR holds ``episode_NNNNN.mcap`` files (``forcerft evaluate --records DIR``). For
each: the felt's start and its position at the first decision pressing with f_z > 3 N (the
expert's touch threshold), in mm from the first waypoint of ``expert.sweep_start: corner``
(the ink region's -x end of its -y line, which every corner demonstration touches), and
their median. The felt's position comes from the measured TCP and the episode's true grasp.
Then, over the record's last ``--tail`` seconds (docs/prior.md "Session 43"): how far the felt
moved, the median wrist force along the tool and how far the accepted command led the TCP
sideways, the figures of a stall in stiction (the press against the spring's lead), and
where the felt ended, in mm from the corner (the sweep lines run from x = 0 to the region's
length plus twice the overrun).
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np

from forcerft_drake.records import read_episode
from forcerft_drake.tasks import make_task
from forcerft_drake.tasks.wiping import EraserGrasp
from forcerft_drake.tasks.wiping_sweeps import sweep_lines

TOUCH_FORCE = 3.0  # N, SweepingController's touch threshold


def tail(decisions, seconds: float, grasp, corner) -> str:
    """The stall figures of the record's last ``seconds``."""
    end = decisions[-1]["t_feedback"]
    last = [d for d in decisions if d["t_feedback"] >= end - seconds]
    s = np.array([d["s"][:3] for d in last])
    lead = np.array([d["accepted"][:2] for d in last]) - s[:, :2]
    moved = 1000 * np.linalg.norm(s[-1, :2] - s[0, :2])
    fz = np.median([d["w"][2] for d in last])
    end_xy = 1000 * (grasp.felt_from_tcp(np.asarray(last[-1]["s"]))[:2] - corner)
    return (f"last {seconds:.0f} s: moved {moved:5.1f} mm, f_z {fz:4.1f} N, lead "
            f"{1000 * np.median(np.linalg.norm(lead, axis=1)):4.1f} mm; ends at x "
            f"{end_xy[0]:+4.0f} y {end_xy[1]:+4.0f} mm")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("records", type=Path)
    parser.add_argument("--ink-region", type=float, nargs=2, default=[0.08, 0.12],
                        metavar=("X", "Y"), help="scene.ink_region of the episodes (m)")
    parser.add_argument("--tail", type=float, default=60.0,
                        help="seconds at the record's end for the stall figures")
    args = parser.parse_args()
    task = make_task("wiping")
    task.ink_region = tuple(args.ink_region)
    paths = sorted(args.records.glob("episode_*.mcap"))
    if not paths:
        parser.error(f"{args.records}: no episode_*.mcap records")
    distances = []
    for path in paths:
        seed = int(path.stem.split("_")[1])
        init = task.sample_initial_state(seed)
        grasp = EraserGrasp(init.params["grasp"])
        lines = sweep_lines(init.params["board"][:2], np.asarray(args.ink_region) / 2)
        corner = lines[0][0]
        if path == paths[0]:  # the same for every seed, relative to the corner
            ys = ", ".join(f"{1000 * (a[1] - corner[1]):.0f}" for a, _ in lines)
            print(f"sweep lines, mm from the corner: x 0 to "
                  f"{1000 * (lines[0][1][0] - corner[0]):.0f}, y {ys}")
        decisions = read_episode(path).decisions
        start = grasp.felt_from_tcp(np.asarray(decisions[0]["s"]))[:2]
        touch = next((d for d in decisions if d["w"][2] > TOUCH_FORCE), None)
        to_corner = 1000 * (corner - start)
        line = f"{seed}: start {np.hypot(*to_corner):4.0f} mm from the corner"
        if touch is None:
            print(line + ", never touches")
            continue
        off = 1000 * (grasp.felt_from_tcp(np.asarray(touch["s"]))[:2] - corner)
        distances.append(float(np.hypot(*off)))
        print(f"{line}; touches at {touch['t_feedback']:5.1f} s, x {off[0]:+5.0f} y "
              f"{off[1]:+5.0f} mm from it ({distances[-1]:3.0f} mm); "
              f"{tail(decisions, args.tail, grasp, corner)}")
    if distances:
        print(f"touch-down from the corner: median {statistics.median(distances):.0f} mm "
              f"({min(distances):.0f}-{max(distances):.0f}) over {len(distances)} records")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
