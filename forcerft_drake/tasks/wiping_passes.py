"""How a wiping pass moves the eraser (R28 wiping): the ends of a pass over a stroke, the
route of a sweep over the ink region's lines and the felt-following step along them. Shared
by the scripted experts (``wiping``, ``wiping_sweeps``) and the scripted operator
(``wiping_operator``), which therefore need not import each other."""

from __future__ import annotations

import numpy as np


def stroke_span(cells, margin: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """The two ends of a wiping pass over a stroke: its end cells extended by ``margin``."""
    cells = np.asarray(cells, float)
    start, end = cells[0], cells[-1]
    direction = end - start
    n = np.linalg.norm(direction)
    direction = direction / n if n > 0 else np.array([1.0, 0.0])
    return start - margin * direction, end + margin * direction


def slide_toward(xy, goal, felt_xy, step: float = 0.005,
                 max_lead: float = 0.015) -> tuple[np.ndarray, bool]:
    """One decision of a wiping pass: the commanded felt position moves ``step`` toward
    ``goal`` but leads the felt by at most ``max_lead`` (15 mm: enough impedance force to
    keep the eraser sliding against ~4 N of friction, not so much that it lurches). Returns
    the new command and whether the pass reached its goal."""
    xy, goal, felt_xy = (np.asarray(v, float) for v in (xy, goal, felt_xy))
    d = goal - xy
    xy = xy + d * min(1.0, step / max(np.linalg.norm(d), 1e-9))
    lead = xy - felt_xy
    if np.linalg.norm(lead) > max_lead:
        xy = felt_xy + lead * (max_lead / np.linalg.norm(lead))
    arrived = np.linalg.norm(goal - xy) < 1e-6 and np.linalg.norm(goal - felt_xy) < 0.01
    return xy, bool(arrived)


def sweep_route(lines, felt_xy) -> list[np.ndarray]:
    """The waypoints of one boustrophedon cycle over ``lines`` (pairs of ends, in order
    across the region, wiping_sweeps.sweep_lines), from the outer line and the end nearer
    ``felt_xy``."""
    if abs(felt_xy[1] - lines[-1][0][1]) < abs(felt_xy[1] - lines[0][0][1]):
        lines = lines[::-1]
    forward = abs(felt_xy[0] - lines[0][0][0]) <= abs(felt_xy[0] - lines[0][1][0])
    points = []
    for a, b in lines:
        points += [a, b] if forward else [b, a]
        forward = not forward
    return points
