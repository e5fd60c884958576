"""Capture radius of the insertion fixtures: success against the size of the lateral
perception error (issue 10, deliverable 5: task geometry, decided by measurement).

    .venv/bin/python scripts/capture_radius.py --task plug_insertion --controller nominal \
        --radii 0,0.5,1.0,1.5,2.5 --seeds 1000-1019 --out results.json

For every seed the task samples its initial state as usual; then the perceived fixture
position (``init.params["perceived"]["fixture"][:2]``) is replaced by the true opening moved
by exactly ``r`` mm in a random direction (one direction per seed, the same for every r, so
the radii are compared on the same initial states). The perceived yaw (0.5 deg error) and
the perceived grasp (``perceive_grasp``: 0.5 mm along the pads and the fingers, 0.3 deg tilt)
keep the task's sampled errors unless ``--exact-yaw`` / ``--exact-grasp``; the controllers
use both. The radius token ``task`` keeps the task's own Gaussian perception (2.5 mm per
axis) untouched: the reference row of the README. The tasks themselves are not changed.

An episode runs like ``forcerft_drake.episode.run_episode`` (success, protective stop, lost
object, time limit), except that it ends early once the scripted controller has released the
object, retreated for 1 s, and the object has been at rest (< 1 mm/s) for 1 s: nothing moves
it after that, so the rest of the time limit would only add wall time (``settled`` in the
results; its outcome is a timeout, as the full run gives). ``--full`` simulates to the limit.

Besides the outcome, each episode records the *landing error*: where the true object
reference point (plug bottom, ring centre) is when the controller believes it centred over
the opening, relative to the fixture axis, in the fixture frame. It combines the fixture
error r with the grasp-perception error; ``max|xy|`` of it (the square plug's per-side
measure) is what the 0.5 mm clearance must absorb.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_RADII = "0,0.5,1.0,1.5,2.5"
DEFAULT_SEEDS = "1000-1019"
SETTLE_AFTER_RETREAT = 1.0  # s the controller has been retreating before a stop may be called
SETTLE_SPEED = 0.001  # m/s: object at rest
SETTLE_TIME = 1.0  # s at rest


# ---------------------------------------------------------------------------------------------
# Perception override (pure functions: the test checks them without simulating)
def true_opening(task_name: str, init) -> list[float]:
    """x y z yaw of the fixture opening, as ``sample_initial_state`` passes it to
    ``perceive_fixture`` (the truth the perception errs from)."""
    p = init.params
    if task_name == "plug_insertion":
        x, y, _, yaw = p["socket"]
        return [x, y, p["entry_z"], yaw]
    if task_name == "ring_on_peg":
        x, y, _ = p["peg"]
        return [x, y, p["entry_z"], 0.0]
    raise ValueError(f"no insertion fixture in task {task_name!r}")


def error_direction(seed: int) -> float:
    """The direction (rad, world frame) of a seed's fixed-size perception error; drawn from
    its own stream, so it is the same for every radius and leaves the task's draws alone."""
    return float(np.random.default_rng([int(seed), 0xCA9]).uniform(0.0, 2 * np.pi))


def with_fixed_error(task_name: str, init, radius: float, direction: float,
                     exact_grasp: bool = False, exact_yaw: bool = False):
    """A copy of ``init`` whose perceived fixture lies exactly ``radius`` (m) from the true
    opening along ``direction``; perceived height, yaw and grasp stay as sampled unless
    ``exact_yaw`` / ``exact_grasp``. ``init`` itself is not modified."""
    out = copy.deepcopy(init)
    truth = true_opening(task_name, init)
    perceived = out.params["perceived"]
    fixture = list(perceived["fixture"])
    fixture[0] = truth[0] + radius * float(np.cos(direction))
    fixture[1] = truth[1] + radius * float(np.sin(direction))
    if exact_yaw:
        fixture[3] = truth[3]
    perceived["fixture"] = fixture
    if exact_grasp:
        perceived["grasp"] = dict(out.params["grasp"])
    return out


def landing_error(task_name: str, init) -> list[float]:
    """Fixture-frame x y (m) of the true object reference point when the controller puts its
    perceived one on the perceived opening axis: fixture error plus grasp-perception error."""
    from pydrake.math import RigidTransform, RotationMatrix

    from forcerft_drake.tasks.insertion import grasp_transform

    controller = make_task(task_name).make_controller("nominal", init)
    perceived = init.params["perceived"]["fixture"]
    X_tcp = controller.tcp_for([perceived[0], perceived[1], perceived[2]])
    p_obj = (X_tcp @ grasp_transform(init.params["grasp"])).translation()
    truth = true_opening(task_name, init)
    X_fixture = RigidTransform(RotationMatrix.MakeZRotation(truth[3]),
                               [truth[0], truth[1], perceived[2]])
    local = X_fixture.inverse() @ p_obj
    return [float(local[0]), float(local[1])]


def make_task(name: str):
    from forcerft_drake.tasks import make_task as _make_task

    return _make_task(name)


# ---------------------------------------------------------------------------------------------
# Episodes
def final_class(task_name: str, state: dict, success: bool) -> str:
    """Where the object ended: success, or which way it failed."""
    if success:
        return "inserted"
    if task_name == "plug_insertion":
        from forcerft_drake.model_files import SOCKET_DEPTH, SOCKET_HOLE, SOCKET_OUTER

        off = np.abs(state["plug_offset_xy"])
        h = state["plug_bottom_height"]
        if max(off) < SOCKET_HOLE / 2 and h < SOCKET_DEPTH - 0.001:
            return "jammed part-way"
        if max(off) < SOCKET_OUTER / 2 and h > SOCKET_DEPTH - 0.001:
            return "on the rim"
        return "off the socket"
    from forcerft_drake.model_files import PEG_HEIGHT

    around = np.hypot(*state["ring_offset_xy"]) < 0.004
    if around:
        return "jammed part-way"
    if state["ring_bottom_height"] > PEG_HEIGHT - 0.002:
        return "on the peg top"
    return "off the peg"


def reference_point(task_name: str):
    """(held body, fixture body, reference point in the held body's frame): the point the
    controller drives onto the opening's axis (plug bottom centre, ring bottom centre)."""
    if task_name == "plug_insertion":
        from forcerft_drake.model_files import PLUG

        return "plug", "socket", np.array([0.0, 0.0, PLUG[2] / 2])
    from forcerft_drake.model_files import RING_HEIGHT

    return "ring", "peg", np.array([0.0, 0.0, RING_HEIGHT / 2])


class ContactProbe:
    """Measures, in the simulation, where the object actually arrives: its reference point
    in the fixture frame just before it reaches the opening's height, and how far it has
    moved in the grasp (TCP frame, against the grasp model) when the descent starts."""

    def __init__(self, task, init, station):
        from forcerft_drake.tasks.insertion import grasp_transform

        self.station = station
        self.body, self.fixture, self.point = reference_point(task.name)
        self.entry_z = init.params["entry_z"]
        self.fixture_z = 0.0 if task.name == "plug_insertion" else init.params["peg"][2]
        self.model = grasp_transform(init.params["grasp"]).translation()
        self.arrival = self.in_hand_at_descent = self.in_hand_at_arrival = None
        self.tracking_at_arrival = self.tracking_at_descent = None

    def _in_hand(self, context):
        from forcerft_drake.stations.kinematics import vector_to_pose
        from forcerft_drake.tasks.base import body_pose

        plant = self.station.plant
        plant_context = plant.GetMyContextFromRoot(context)
        X_tcp = vector_to_pose(self.station.GetOutputPort("tcp_state").Eval(
            self.station.GetMyContextFromRoot(context))[:6])
        p = X_tcp.inverse() @ (body_pose(plant, plant_context, self.body) @ self.point)
        return [float(v) for v in p - self.model]

    def update(self, context, phase: str | None) -> None:
        from forcerft_drake.tasks.base import pose_in_fixture

        if phase == "descend" and self.in_hand_at_descent is None:
            self.in_hand_at_descent = self._in_hand(context)
            self.tracking_at_descent = self._tracking(context)
        if self.arrival is None and phase in ("descend", "search", "insert"):
            p = pose_in_fixture(self.station, context, self.body, self.fixture) @ self.point
            # Fixture frames: socket origin at the hole bottom, peg origin at the base top.
            if p[2] + self.fixture_z < self.entry_z + 0.002:
                self.arrival = [float(p[0]), float(p[1])]
                self.in_hand_at_arrival = self._in_hand(context)
                self.tracking_at_arrival = self._tracking(context)

    def _tracking(self, context):
        """Measured TCP against the accepted target: position (m, world) and rotation
        vector (rad, world) of R_measured R_target^T."""
        from pydrake.common.eigen_geometry import AngleAxis

        from forcerft_drake.stations.kinematics import vector_to_pose

        station_context = self.station.GetMyContextFromRoot(context)
        s = self.station.GetOutputPort("tcp_state").Eval(station_context)
        target = self.station.GetOutputPort("command_status").Eval(station_context)[:6]
        X_m, X_t = vector_to_pose(s[:6]), vector_to_pose(target)
        aa = AngleAxis((X_m.rotation() @ X_t.rotation().inverse()).matrix())
        return {"position": [float(v) for v in X_m.translation() - X_t.translation()],
                "rotation": [float(v) for v in aa.angle() * aa.axis()]}


def final_offset(task_name: str, state: dict) -> float:
    key = "plug_offset_xy" if task_name == "plug_insertion" else "ring_offset_xy"
    return float(np.hypot(*state[key]))


def run_one(task, init, controller_kind: str, scenario, full: bool) -> dict:
    """One episode, as ``run_episode`` runs it, on a given initial state (plus the settled
    early stop unless ``full``)."""
    from pydrake.systems.analysis import Simulator

    from forcerft_drake.episode import advance_until_done, build_episode
    from forcerft_drake.stations.impedance import (
        STATUS_STOP_CAUSE,
        StopCause,
    )

    build_start = time.perf_counter()
    bundle = build_episode(dataclasses.replace(scenario, controller=controller_kind),
                           init.seed, task=task, init=init)
    diagram, station, controller = bundle.diagram, bundle.station, bundle.controller
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station.set_initial_state(context)
    wall_start = time.perf_counter()
    simulator.Initialize()
    station_context = station.GetMyContextFromRoot(context)
    controller_context = controller.GetMyContextFromRoot(context)
    status_port = station.GetOutputPort("command_status")
    probe = ContactProbe(task, init, station)
    still_since = None

    def check(t, speed) -> bool:
        """The contact probe, and the settled early stop: released, retreating, at rest."""
        nonlocal still_since
        memory = controller_context.get_abstract_state(0).get_value()
        probe.update(context, memory.get("phase"))
        if full:
            return False
        retreating = (memory.get("phase") == "retreat"
                      and t - memory["t_phase"] >= SETTLE_AFTER_RETREAT - 1e-9)
        if not (retreating and speed < SETTLE_SPEED):
            still_since = None
            return False
        still_since = t if still_since is None else still_since
        return t - still_since >= SETTLE_TIME - 1e-9

    success, stopped, lost, settled = advance_until_done(simulator, task, station, init,
                                                         check)
    wall = time.perf_counter() - wall_start
    status = status_port.Eval(station_context)
    state = task.task_state(station, context)
    memory = controller_context.get_abstract_state(0).get_value()
    if success:
        outcome = "success"
    elif stopped:
        outcome = f"protective stop ({StopCause.NAMES[int(status[STATUS_STOP_CAUSE])]})"
    elif lost:
        outcome = "reset needed"
    else:
        outcome = "timeout"
    return {"success": success, "outcome": outcome, "settled": settled,
            "final": final_class(task.name, state, success),
            "final_offset": final_offset(task.name, state),
            "duration": float(context.get_time()), "wall_time": wall,
            "wall_time_with_build": time.perf_counter() - build_start,
            "last_phase": memory.get("phase"), "final_task_state": state,
            "arrival_offset_xy": probe.arrival,
            "in_hand_shift_at_descent": probe.in_hand_at_descent,
            "in_hand_shift_at_arrival": probe.in_hand_at_arrival,
            "tcp_tracking_at_descent": probe.tracking_at_descent,
            "tcp_tracking_at_arrival": probe.tracking_at_arrival}


# ---------------------------------------------------------------------------------------------
def parse_seeds(text: str) -> list[int]:
    seeds: list[int] = []
    for part in text.split(","):
        if "-" in part.strip()[1:]:
            a, b = part.split("-", 1)
            seeds.extend(range(int(a), int(b) + 1))
        elif part.strip():
            seeds.append(int(part))
    return seeds


def parse_radii(text: str) -> list[float | None]:
    """mm, comma-separated; ``task`` is the task's own Gaussian perception (None)."""
    return [None if p.strip() == "task" else float(p) for p in text.split(",") if p.strip()]


def radius_label(r_mm: float | None) -> str:
    return "task" if r_mm is None else f"{r_mm:g}"


def error_size(task_name: str, xy) -> float:
    """mm; the square plug's measure is the larger fixture-frame component (each side has
    its own 0.5 mm clearance), the round peg's the distance from the axis."""
    if xy is None:
        return float("nan")
    xy = np.asarray(xy) * 1000
    return float(np.max(np.abs(xy)) if task_name == "plug_insertion" else np.hypot(*xy))


def summarize(task_name: str, episodes: list[dict], radii: list[float | None]) -> list[dict]:
    rows = []
    for r in radii:
        group = [e for e in episodes if e["radius_mm"] == r]
        if not group:
            continue
        outcomes: dict[str, int] = {}
        finals: dict[str, int] = {}
        for e in group:
            outcomes[e["outcome"]] = outcomes.get(e["outcome"], 0) + 1
            finals[e["final"]] = finals.get(e["final"], 0) + 1
        rows.append({
            "radius_mm": r, "episodes": len(group),
            "successes": sum(e["success"] for e in group),
            "outcomes": outcomes, "final": finals,
            "median_final_offset_mm": 1000 * float(np.median([e["final_offset"]
                                                              for e in group])),
            "median_landing_error_mm": float(np.median(
                [error_size(task_name, e["landing_error"]) for e in group])),
            "median_arrival_offset_mm": float(np.nanmedian(
                [error_size(task_name, e["arrival_offset_xy"]) for e in group])),
            "median_wall_time_s": float(np.median([e["wall_time"] for e in group])),
        })
    return rows


BIN_EDGES = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 3.0)


def error_bins(task_name: str, episodes: list[dict], key: str, edges=BIN_EDGES) -> list[dict]:
    """Successes against the size (``error_size``) of ``episode[key]``, in bins (mm)."""
    edges = list(edges) + [float("inf")]
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        group = [e for e in episodes if lo <= error_size(task_name, e[key]) < hi]
        if group:
            out.append({"from_mm": lo, "to_mm": None if hi == float("inf") else hi,
                        "episodes": len(group),
                        "successes": sum(e["success"] for e in group)})
    return out


def format_table(meta: dict) -> str:
    task_name = meta["task"]
    measure = "max axis" if task_name == "plug_insertion" else "radial"
    lines = [f"# {task_name} / {meta['controller']}: fixed-size lateral fixture-perception "
             f"error r in a random direction per seed; seeds {meta['seeds_text']} "
             f"({len(meta['seeds'])}); grasp perception "
             f"{'exact' if meta['exact_grasp'] else 'task default (0.5 mm, 0.3 deg)'}; yaw "
             f"{'exact' if meta['exact_yaw'] else 'task default (0.5 deg)'}",
             f"# {meta['command']}",
             "| r (mm) | successes / N | outcomes | final state | median final lateral "
             f"offset (mm) | median landing error, {measure} (mm) | median measured "
             f"arrival offset, {measure} (mm) |",
             "|---|---|---|---|---|---|---|"]
    for row in meta["summary"]:
        outcomes = ", ".join(f"{k} {v}" for k, v in sorted(row["outcomes"].items(),
                                                          key=lambda kv: -kv[1]))
        finals = ", ".join(f"{k} {v}" for k, v in sorted(row["final"].items(),
                                                        key=lambda kv: -kv[1]))
        lines.append(f"| {radius_label(row['radius_mm'])} | {row['successes']}/"
                     f"{row['episodes']} | {outcomes} | {finals} | "
                     f"{row['median_final_offset_mm']:.2f} | "
                     f"{row['median_landing_error_mm']:.2f} | "
                     f"{row['median_arrival_offset_mm']:.2f} |")
    for key, title in (
            ("landing_bins", "the predicted landing error (fixture error + grasp-perception "
                             "error, from the perception alone)"),
            ("arrival_bins", "the measured arrival offset (reference point 2 mm above the "
                             "opening, in the simulation)")):
        lines += ["", f"Successes against {title}, {measure}:",
                  "| size (mm) | successes / N |", "|---|---|"]
        for b in meta[key]:
            hi = "inf" if b["to_mm"] is None else f"{b['to_mm']:g}"
            lines.append(f"| [{b['from_mm']:g}, {hi}) | {b['successes']}/{b['episodes']} |")
    walls = [e["wall_time"] for e in meta["episodes"]]
    if walls:
        lines.append("")
        lines.append(f"wall time per episode: median {np.median(walls):.1f} s, max "
                     f"{max(walls):.1f} s ({len(walls)} episodes, "
                     f"{'full time limit' if meta['full'] else 'settled early stop'})")
    return "\n".join(lines) + "\n"


def write_atomic(path: Path, text: str) -> None:
    from forcerft_drake.outputs import write_atomic as write

    path.parent.mkdir(parents=True, exist_ok=True)
    write(path, text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=["plug_insertion", "ring_on_peg"],
                        default="plug_insertion")
    parser.add_argument("--controller", choices=["nominal", "expert"], default="nominal")
    parser.add_argument("--radii", default=DEFAULT_RADII,
                        help=f"mm, comma-separated; 'task' = the task's own Gaussian "
                             f"perception (default {DEFAULT_RADII})")
    parser.add_argument("--seeds", default=DEFAULT_SEEDS,
                        help=f"e.g. 1000-1019 or 1000,1003 (default {DEFAULT_SEEDS})")
    parser.add_argument("--exact-grasp", action="store_true",
                        help="the controller knows the in-hand pose exactly")
    parser.add_argument("--exact-yaw", action="store_true",
                        help="the perceived fixture yaw is exact")
    parser.add_argument("--full", action="store_true",
                        help="simulate failures to the time limit (no settled early stop)")
    parser.add_argument("--out", type=Path, default=None, help="results JSON (atomic)")
    parser.add_argument("--table", type=Path, default=None,
                        help="table text file (default: --out with .txt)")
    args = parser.parse_args()

    from forcerft_drake.scenario import load_scenario

    radii = parse_radii(args.radii)
    seeds = parse_seeds(args.seeds)
    scenario = load_scenario(ROOT / "diagrams" / f"{args.task}.yaml")
    task = make_task(args.task)
    table_path = args.table or (args.out.with_suffix(".txt") if args.out else None)
    meta = {"task": args.task, "controller": args.controller, "radii_mm": radii,
            "seeds": seeds, "seeds_text": args.seeds, "exact_grasp": args.exact_grasp,
            "exact_yaw": args.exact_yaw, "full": args.full,
            "settle": {"after_retreat_s": SETTLE_AFTER_RETREAT, "speed_m_s": SETTLE_SPEED,
                       "time_s": SETTLE_TIME},
            "command": " ".join(["scripts/capture_radius.py", *sys.argv[1:]]),
            "host": platform.node(), "episodes": []}
    # Initial states and their perception, built before simulating (cheap).
    work = []
    for r_mm in radii:
        for seed in seeds:
            base = task.sample_initial_state(seed)
            if r_mm is None:
                init = copy.deepcopy(base)
                if args.exact_grasp:
                    init.params["perceived"]["grasp"] = dict(init.params["grasp"])
                if args.exact_yaw:
                    init.params["perceived"]["fixture"][3] = true_opening(args.task, init)[3]
            else:
                init = with_fixed_error(args.task, base, r_mm / 1000, error_direction(seed),
                                        args.exact_grasp, args.exact_yaw)
            work.append((r_mm, seed, init))

    bar = tqdm(work, unit="episode")
    for r_mm, seed, init in bar:
        bar.set_postfix_str(f"r={radius_label(r_mm)} mm seed={seed}")
        result = run_one(task, init, args.controller, scenario, args.full)
        truth = true_opening(args.task, init)
        fixture = init.params["perceived"]["fixture"]
        result.update({
            "radius_mm": r_mm, "seed": seed,
            "direction": None if r_mm is None else error_direction(seed),
            "fixture_error_xy": [fixture[0] - truth[0], fixture[1] - truth[1]],
            "landing_error": landing_error(args.task, init)})
        meta["episodes"].append(result)
        meta["summary"] = summarize(args.task, meta["episodes"], radii)
        meta["landing_bins"] = error_bins(args.task, meta["episodes"], "landing_error")
        meta["arrival_bins"] = error_bins(args.task, meta["episodes"], "arrival_offset_xy")
        if args.out is not None:
            write_atomic(args.out, json.dumps(meta, indent=1) + "\n")
    bar.close()
    text = format_table(meta)
    print(text, end="")
    if table_path is not None:
        write_atomic(table_path, text)


if __name__ == "__main__":
    main()
