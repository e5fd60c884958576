"""The wiping expert that sweeps the whole ink region (R28 wiping; scenario key
``expert.wipe: sweeps``).

The stroke-by-stroke expert goes where its privileged view says ink is left, so at every
moment its next move depends on ink that a camera may not see (under the eraser) and on a
choice between strokes; a prior trained on it plans the mean of those moves and stalls
pressed between them (docs/prior.md, session 36). A person wiping a board sweeps it in
overlapping lines instead. This expert does that: pressed, in boustrophedon lines along the
felt's long side over the region where the text is written, so its path is a function of the
board's pose and its own start only. The ink decides one thing: at the end of a cycle of
lines, whether to sweep them again (in reverse) or lift off, where the cycle ended.
"""

from __future__ import annotations

import math

import numpy as np

from forcerft_drake.tasks.base import InitialState, ScriptedController
from forcerft_drake.tasks.wiping_passes import slide_toward, sweep_route

BAND = 0.035  # m between lines: the felt's 40 mm short side, less an overlap for the yaw
OVERRUN = 0.03  # m past the region's ends: a cell at the edge slides the felt's full length
MAX_CYCLES = 4  # sweeps of the region before it gives up and lifts (ink left: a failure)
# Where it starts (scenario key expert.sweep_start): "nearest", the line and end nearer the
# eraser's start, or "corner", always the region's -x end of its -y line. The nearer corner
# is a discrete function of the start, and a prior averages the corners to a touch-down
# outside every demonstration (docs/prior.md, session 36); from one corner the first target
# is a function of the board's pose only.
SWEEP_STARTS = ("nearest", "corner")


def sweep_lines(centre, half_extents) -> list[tuple[np.ndarray, np.ndarray]]:
    """The lines of one cycle over the region ``centre`` +- ``half_extents`` (x, y in m):
    along x, from the region's -x end (with OVERRUN) to its +x end, spaced at most BAND in y
    with the outer ones a half band inside the region's edges."""
    cx, cy = centre
    hx, hy = half_extents
    count = max(1, math.ceil(2 * hy / BAND))
    ys = [cy] if count == 1 else np.linspace(cy - hy + BAND / 2, cy + hy - BAND / 2, count)
    return [(np.array([cx - hx - OVERRUN, y]), np.array([cx + hx + OVERRUN, y])) for y in ys]


class SweepingController(ScriptedController):
    """Finds the board by touch, then sweeps the region's lines pressed at ``target_force``
    (integral regulation on the press depth from the wrist force), going from the end of a
    line to the start of the next without lifting, boustrophedon. The first line is the one
    nearer its start, from the nearer end (``start="nearest"``), or the -y line from its -x
    end (``start="corner"``; SWEEP_STARTS). After a cycle it reads the (privileged) ink: any
    left, it sweeps the lines again in reverse order, at most MAX_CYCLES; none, it lifts to
    ``hover`` where it is and holds still. ``grasp`` maps felt positions to TCP poses
    (wiping.EraserGrasp)."""

    def __init__(self, init: InitialState, grasp, region, hover: float,
                 target_force: float = 12.0, start: str = "nearest"):
        if start not in SWEEP_STARTS:
            raise ValueError(f"start {start!r}: nearest or corner")
        super().__init__(init)
        self._ink = self.DeclareVectorInputPort(
            "ink", sum(len(s) for s in init.params["strokes"]))
        self.grasp = grasp
        self.lines = sweep_lines(init.params["board"][:2], np.asarray(region, float) / 2)
        self.hover = hover
        self.target_force = target_force
        self.yaw = init.tcp_pose[5]
        self.start = start

    def tcp_for(self, felt_xyz) -> np.ndarray:
        return self.grasp.tcp_for(felt_xyz, self.yaw)

    def felt_from_tcp(self, s) -> np.ndarray:
        return self.grasp.felt_from_tcp(s)

    def _route(self, felt_xy) -> list[np.ndarray]:
        """The waypoints of one cycle, boustrophedon, from the line and end nearer
        ``felt_xy``, or from the first line's start (corner)."""
        return sweep_route(self.lines, self.lines[0][0] if self.start == "corner" else felt_xy)

    def decide(self, t, s, w, memory, context):
        felt = self.felt_from_tcp(s)
        phase = memory.setdefault("phase", "approach")
        if phase == "approach":
            if "route" not in memory:
                memory.update(route=[list(p) for p in self._route(felt[:2])], leg=0,
                              cycles=0)
            goal = np.array([*memory["route"][0], self.hover])
            step = goal - felt
            if np.linalg.norm(step) < 0.003:
                memory.update(phase="touch", z=float(self.hover))
            step = step * min(1.0, 0.015 / max(np.linalg.norm(step), 1e-9))
            return self.tcp_for(felt + step), 0.0
        if phase == "touch":
            memory["z"] -= 0.0015
            if w[2] > 3.0:
                memory.update(phase="sweep", z=float(felt[2]) - 0.008,
                              xy=list(memory["route"][0]), leg=1)
            return self.tcp_for([*memory["route"][0], memory["z"]]), 0.0
        if phase == "sweep":
            memory["z"] += 2.0e-4 * float(np.clip(w[2] - self.target_force, -10, 10))
            route = memory["route"]
            xy, arrived = slide_toward(memory["xy"], route[memory["leg"]], felt[:2])
            memory["xy"] = list(xy)
            if arrived:
                memory["leg"] += 1
                if memory["leg"] == len(route):  # a cycle done
                    memory["cycles"] += 1
                    ink = np.asarray(self._ink.Eval(context))
                    if np.any(ink > 0) and memory["cycles"] < MAX_CYCLES:
                        memory.update(route=route[::-1], leg=1)
                    else:
                        memory.update(phase="lift", z=float(felt[2]) + 0.02)
            return self.tcp_for([*xy, memory["z"]]), 0.0
        if phase == "lift":
            memory["z"] = min(memory["z"] + 0.01, self.hover)
            if memory["z"] >= self.hover - 1e-9 or felt[2] > self.hover - 0.005:
                memory.update(phase="stop", hold=[*felt[:2], self.hover])
            return self.tcp_for([*felt[:2], memory["z"]]), 0.0
        return self.tcp_for(memory["hold"]), 0.0  # stop: hold still above the board
