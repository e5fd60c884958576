"""Whiteboard wiping (R28): remove all marked text, lift the eraser off the board, stop."""

from __future__ import annotations

import numpy as np
from pydrake.geometry import Box, Role
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser

from forcerft_drake.model_files import ERASER, object_path
from forcerft_drake.stations.kinematics import pose_to_vector, vector_to_pose
from forcerft_drake.tasks.base import (
    IdleController,
    InitialState,
    ScriptedController,
    Task,
    body_pose,
)
from forcerft_drake.tasks.insertion import grasp_transform, held_object_pose
from forcerft_drake.tasks.whiteboard import CELL, WhiteboardMarks, remove_wiped_geometry
from forcerft_drake.tasks.wiping_detector import WipingDetector
from forcerft_drake.tasks.wiping_operator import WipingOperator
from forcerft_drake.tasks.wiping_passes import slide_toward, stroke_span
from forcerft_drake.tasks.wiping_sweeps import SweepingController, sweep_lines

GRASP_DEPTH = 0.015  # m the eraser top stands above the TCP
NOMINAL_BOARD_HEIGHT = 0.0125  # m, centre of the board-height distribution
LIFTED_CLEARANCE = 0.01  # m of felt above the board that counts as lifted
STOPPED_SPEED = 0.005  # m/s of the TCP that counts as stopped
INK_COLOR = np.array([0.05, 0.1, 0.55, 1.0])
# Which stroke the expert wipes next (scenario key expert.stroke_order): "listed", in the
# order the scene sampled them, or "nearest": the stroke with ink whose nearer end is
# closest to the eraser, from that end. The listed order is random with respect to anything
# a camera sees, so from one initial view the demonstrations (R7) head for any of two or
# three strokes; the nearest one is a function of the observation (docs/prior.md).
STROKE_ORDERS = ("listed", "nearest")
# How the expert goes from a clean stroke to the next (scenario key expert.between_strokes):
# "lift", up to the hover height and down again by touch, or "slide", pressed, across the
# board to the next stroke's start. The expert lifts where its privileged view says a stroke
# is clean, which a camera hardly sees under the eraser, so priors trained on lifts plan a
# lift anywhere in contact (docs/prior.md, session 33); sliding, the demonstrations lift
# once, when the board is clean.
BETWEEN_STROKES = ("lift", "slide")
# Where the expert lifts off once every stroke is clean (scenario key expert.finish):
# "in_place", at the end of its last pass, or "centre", after sliding pressed to the ink
# region's centre. The end of the last pass is wherever the last ink happened to be, and a
# prior decoded deterministically averages where the ink could be next to the region's
# middle and dithers there (docs/prior.md, session 35); finishing at the centre puts the
# demonstrations' lift where that path ends (measured in session 36).
FINISHES = ("in_place", "centre")
# How the expert covers the ink (scenario key expert.wipe): "strokes", stroke by stroke where
# its privileged view says ink is left (WipingController, with the three keys above), or
# "sweeps", in overlapping pressed lines over the whole ink region, whatever is written there
# (tasks/wiping_sweeps.py: its path is a function of the board's pose and its start).
WIPES = ("strokes", "sweeps")
# The board region (x, y extents in m, centred on the board) in which the strokes are
# written (scenario key scene.ink_region). The default spreads two or three strokes over
# 20 x 30 cm of the 40 x 50 cm board, anywhere; the paper's board carries one written text
# (R28), which a smaller region stands for (docs/prior.md, session 33).
INK_REGION = (0.2, 0.3)
LONGEST_STROKE = 6  # cells


class Wiping(Task):
    name = "wiping"
    instruction = "wipe the whiteboard clean"
    time_limit = 180.0
    held_object = "eraser"
    stroke_order = "listed"  # the expert's (STROKE_ORDERS; scenario.scenario_task sets it)
    between_strokes = "lift"  # the expert's (BETWEEN_STROKES; likewise)
    finish = "in_place"  # the expert's (FINISHES; likewise)
    wipe = "strokes"  # the expert's (WIPES; likewise)
    sweep_start = "nearest"  # the sweeping expert's (wiping_sweeps.SWEEP_STARTS; likewise)
    ink_region = INK_REGION  # the scene's (scenario.scenario_task sets it)

    def sample_initial_state(self, seed: int) -> InitialState:
        rng = np.random.default_rng(seed)
        board = [float(rng.uniform(0.48, 0.55)), float(rng.uniform(-0.04, 0.04)),
                 float(rng.uniform(0.005, 0.02))]
        # Halving is exact in binary, so the default region draws the same scenes as the
        # literal +-0.1 and +-0.15 it replaced.
        hx, hy = self.ink_region[0] / 2, self.ink_region[1] / 2
        strokes = []
        for _ in range(int(rng.integers(2, 4))):
            n = int(rng.integers(3, LONGEST_STROKE + 1))
            horizontal = bool(rng.integers(0, 2))
            x0 = board[0] + float(rng.uniform(-hx, hx - (n * CELL if horizontal else 0)))
            y0 = board[1] + float(rng.uniform(-hy, hy - (0 if horizontal else n * CELL)))
            strokes.append([[x0 + (k * CELL if horizontal else 0),
                             y0 + (0 if horizontal else k * CELL)] for k in range(n)])
        grasp = {"dx": float(rng.uniform(-0.005, 0.005)),
                 "dz": float(rng.uniform(-0.003, 0.003)),
                 "tilt": float(np.deg2rad(rng.uniform(-2, 2))),
                 "depth": ERASER[2] - GRASP_DEPTH}
        tcp = [board[0] + float(rng.uniform(-0.06, 0.06)),
               board[1] + float(rng.uniform(-0.1, 0.1)), float(rng.uniform(0.16, 0.22)),
               np.pi, 0.0, float(rng.uniform(-0.3, 0.3))]
        return InitialState(
            seed=seed, tcp_pose=tcp, gripper_width=ERASER[1] - 0.0004, gripper_command=0.0,
            objects={"eraser": held_object_pose(tcp, grasp, ERASER[2] / 2)},
            params={"board": board, "strokes": strokes, "grasp": grasp})

    def view_target(self, init: InitialState) -> list[float]:
        return [float(v) for v in init.params["board"]]  # the board's centre

    def add_scene(self, plant, init: InitialState) -> dict:
        parser = Parser(plant)
        board = parser.AddModels(str(object_path("whiteboard")))[0]
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("whiteboard", board),
                         RigidTransform(init.params["board"]))
        parser.AddModels(str(object_path("eraser")))
        body = plant.GetBodyByName("whiteboard")
        bx, by, bz = init.params["board"]
        ink_geometry = []
        for k, (x, y) in enumerate(cell for stroke in init.params["strokes"]
                                   for cell in stroke):
            X = RigidTransform([x - bx, y - by, 0.0003])
            gid = plant.RegisterVisualGeometry(body, X, Box(CELL * 0.95, CELL * 0.95, 0.0006),
                                               f"ink{k}", INK_COLOR)
            ink_geometry.append(gid)
        return {"ink_geometry": ink_geometry, "removed_ink": set()}

    def add_systems(self, builder, parts):
        plant, scene_graph = parts.plant, parts.scene_graph
        inspector = scene_graph.model_inspector()
        felt = inspector.GetGeometryIdByName(
            plant.GetBodyFrameIdOrThrow(plant.GetBodyByName("eraser").index()),
            Role.kProximity, "eraser::felt")
        board = inspector.GetGeometryIdByName(
            plant.GetBodyFrameIdOrThrow(plant.GetBodyByName("whiteboard").index()),
            Role.kProximity, "whiteboard::board")
        cells = [c for stroke in parts.init.params["strokes"] for c in stroke]
        marks = builder.AddSystem(WhiteboardMarks(plant, np.array(cells), felt, board))
        marks.set_name("whiteboard_marks")
        builder.Connect(plant.get_contact_results_output_port(), marks.get_input_port(0))
        builder.Connect(plant.get_body_poses_output_port(), marks.get_input_port(1))
        builder.Connect(plant.get_body_spatial_velocities_output_port(),
                        marks.get_input_port(2))
        return {"ink": marks.get_output_port()}

    def after_advance(self, station, context) -> None:
        ink = station.GetOutputPort("ink").Eval(station.GetMyContextFromRoot(context))
        sg_context = station.scene_graph.GetMyMutableContextFromRoot(context)
        remove_wiped_geometry(station.scene_graph, sg_context, station.plant.get_source_id(),
                              station.task_extras["ink_geometry"], ink,
                              station.task_extras["removed_ink"])

    def task_state(self, station, context) -> dict:
        plant = station.plant
        pc = plant.GetMyContextFromRoot(context)
        ink = station.GetOutputPort("ink").Eval(station.GetMyContextFromRoot(context))
        X_e = body_pose(plant, pc, "eraser")
        felt_bottom = min((X_e @ np.array([sx * ERASER[0] / 2, sy * ERASER[1] / 2,
                                           ERASER[2] / 2]))[2]
                          for sx in (-1, 1) for sy in (-1, 1))
        V = plant.EvalBodySpatialVelocityInWorld(pc, plant.GetBodyByName("gripper_base"))
        return {"cells_remaining": int(np.count_nonzero(np.asarray(ink) > 0)),
                "cells_total": len(ink), "ink_left": float(np.sum(ink)),
                "felt_clearance": float(felt_bottom - station.init.params["board"][2]),
                "tcp_speed": float(np.linalg.norm(V.translational()))}

    def is_success(self, state: dict) -> bool:
        return bool(state["cells_remaining"] == 0
                    and state["felt_clearance"] > LIFTED_CLEARANCE
                    and state["tcp_speed"] < STOPPED_SPEED)

    def make_operator(self, init: InitialState):
        # Corrections of a prior trained on sweeps sweep too (wiping_operator's doc).
        lines = (sweep_lines(init.params["board"][:2], np.asarray(self.ink_region) / 2)
                 if self.wipe == "sweeps" else None)
        return WipingOperator(np.r_[init.tcp_pose, init.gripper_command],
                              EraserGrasp(init.params["grasp"]), init.params["strokes"],
                              init.params["board"][2] + ERASER[2] / 2, init.tcp_pose[5],
                              lines=lines)

    def make_detector(self, init: InitialState, image_size=(128, 128)):
        return WipingDetector(init, image_size)

    def make_controller(self, kind: str, init: InitialState):
        if kind == "idle":
            return IdleController(init)
        expert = kind == "expert"
        if expert and self.wipe == "sweeps":
            return SweepingController(init, EraserGrasp(init.params["grasp"]), self.ink_region,
                                      NOMINAL_BOARD_HEIGHT + 0.05, start=self.sweep_start)
        return WipingController(init, use_force=expert,
                                stroke_order=self.stroke_order if expert else "listed",
                                between_strokes=self.between_strokes if expert else "lift",
                                finish=self.finish if expert else "in_place")

    def connect_controller(self, builder, station, controller) -> None:
        if isinstance(controller, (WipingController, SweepingController)):
            builder.Connect(station.GetOutputPort("ink"), controller.GetInputPort("ink"))


class EraserGrasp:
    """The eraser in the gripper: where its centre is for a TCP state, and the TCP pose that
    puts the centre at a point with the eraser upright (the felt face is ERASER[2] / 2
    below it)."""

    def __init__(self, grasp: dict):
        self.X_tcp_eraser = grasp_transform(grasp)

    def tcp_for(self, felt_xyz, yaw: float) -> np.ndarray:
        X = RigidTransform(RollPitchYaw(np.pi, 0, yaw), felt_xyz) @ self.X_tcp_eraser.inverse()
        return pose_to_vector(X)

    def felt_from_tcp(self, s) -> np.ndarray:
        return (vector_to_pose(s[:6]) @ self.X_tcp_eraser).translation()


class WipingController(ScriptedController):
    """Wipes stroke by stroke. The expert finds the board by touch, regulates the press force
    from the wrist wrench and repeats passes until its (privileged) view of the ink says the
    stroke is clean; the nominal controller presses to the nominal board height and makes a
    fixed two passes per stroke. ``between_strokes``: BETWEEN_STROKES, ``finish``: FINISHES
    ("slide" and "centre" need the force regulation, so they are the expert's only)."""

    def __init__(self, init: InitialState, use_force: bool, stroke_order: str = "listed",
                 between_strokes: str = "lift", finish: str = "in_place"):
        super().__init__(init)
        if stroke_order not in STROKE_ORDERS:
            raise ValueError(f"stroke_order {stroke_order!r} is not one of "
                             f"{', '.join(STROKE_ORDERS)}")
        if between_strokes not in BETWEEN_STROKES or (between_strokes == "slide"
                                                      and not use_force):
            raise ValueError(f"between_strokes {between_strokes!r}: one of "
                             f"{', '.join(BETWEEN_STROKES)}, and slide with force only")
        if finish not in FINISHES or (finish == "centre" and not use_force):
            raise ValueError(f"finish {finish!r}: one of {', '.join(FINISHES)}, and centre "
                             "with force only")
        self.use_force = use_force
        self.stroke_order = stroke_order
        self.between_strokes = between_strokes
        self.finish = finish
        self.centre = np.asarray(init.params["board"][:2], float)  # the ink region's
        self._ink = self.DeclareVectorInputPort(
            "ink", sum(len(s) for s in init.params["strokes"]))
        self.grasp = EraserGrasp(init.params["grasp"])
        self.strokes = [np.asarray(s) for s in init.params["strokes"]]
        self.yaw = init.tcp_pose[5]
        self.target_force = 12.0

    def tcp_for(self, felt_xyz) -> np.ndarray:
        return self.grasp.tcp_for(felt_xyz, self.yaw)

    def felt_from_tcp(self, s) -> np.ndarray:
        return self.grasp.felt_from_tcp(s)

    def _stroke_span(self, k, reverse: bool = False):
        a, b = stroke_span(self.strokes[k])
        return (b, a) if reverse else (a, b)

    def _nearest(self, felt_xy, candidates) -> tuple[int, bool] | None:
        """The candidate stroke whose nearer pass end is closest to ``felt_xy``, and
        whether its pass starts at the far end of the listed cells."""
        best = None
        for k in candidates:
            for reverse, end in zip((False, True), stroke_span(self.strokes[k]),
                                    strict=True):
                distance = float(np.linalg.norm(end - felt_xy))
                if best is None or distance < best[0]:
                    best = (distance, k, reverse)
        return None if best is None else best[1:]

    def _following(self, memory, k, felt_xy, ink, offsets) -> tuple[int, bool] | None:
        """The stroke to wipe after stroke ``k`` and whether its pass starts at the far end
        of its listed cells, or None when none is left."""
        if self.stroke_order == "nearest":
            visited = [*memory["visited"], k]
            memory["visited"] = visited
            left = [j for j in range(len(self.strokes)) if j not in visited and (
                not self.use_force or np.any(ink[offsets[j]:offsets[j + 1]] > 0))]
            return self._nearest(felt_xy, left)
        nxt = k + 1
        if self.use_force:
            while nxt < len(self.strokes) and not np.any(ink[offsets[nxt]:offsets[nxt + 1]] > 0):
                nxt += 1
        return (nxt, False) if nxt < len(self.strokes) else None

    def decide(self, t, s, w, memory, context):
        ink = self._ink.Eval(context)
        offsets = np.cumsum([0] + [len(x) for x in self.strokes])
        felt = self.felt_from_tcp(s)
        if "phase" not in memory and self.stroke_order == "nearest":
            k, reverse = self._nearest(felt[:2], range(len(self.strokes)))
            memory.update(stroke=k, reverse=reverse, visited=[])
        phase = memory.setdefault("phase", "approach")
        k = memory.setdefault("stroke", 0)
        hover = NOMINAL_BOARD_HEIGHT + 0.05
        if phase in ("approach", "touch", "wipe", "traverse"):
            a, b = self._stroke_span(k, memory.get("reverse", False))
        if phase == "approach":
            goal = np.array([*a, hover])
            step = goal - felt
            if np.linalg.norm(step) < 0.003:
                memory.update(phase="touch", z=float(hover), passes=0, leg=1)
            step = step * min(1.0, 0.015 / max(np.linalg.norm(step), 1e-9))
            return self.tcp_for(felt + step), 0.0
        if phase == "touch":
            if self.use_force:
                memory["z"] -= 0.0015
                if w[2] > 3.0:
                    memory.update(phase="wipe", z=float(felt[2]) - 0.008)
            else:
                memory["z"] = max(memory["z"] - 0.003, NOMINAL_BOARD_HEIGHT - 0.012)
                if memory["z"] <= NOMINAL_BOARD_HEIGHT - 0.012 + 1e-9:
                    memory["phase"] = "wipe"
            return self.tcp_for([*a, memory["z"]]), 0.0
        if phase in ("wipe", "traverse", "finish"):
            if self.use_force:  # integral force regulation on the press depth
                memory["z"] += 2.0e-4 * float(np.clip(w[2] - self.target_force, -10, 10))
        if phase == "traverse":  # pressed, to the next stroke's start
            xy, arrived = slide_toward(memory["xy"], a, felt[:2])
            memory["xy"] = list(xy)
            if arrived:
                memory.update(phase="wipe", passes=0, leg=1)
            return self.tcp_for([*xy, memory["z"]]), 0.0
        if phase == "finish":  # pressed, to the ink region's centre, then lift
            xy, arrived = slide_toward(memory["xy"], self.centre, felt[:2])
            memory["xy"] = list(xy)
            if arrived:
                memory.pop("xy")
                memory.update(phase="next", z=float(felt[2]) + 0.02)
            return self.tcp_for([*xy, memory["z"]]), 0.0
        if phase == "wipe":
            goal = b if memory["leg"] == 1 else a
            xy, arrived = slide_toward(memory.get("xy", felt[:2]), goal, felt[:2])
            memory["xy"] = list(xy)
            if arrived:
                memory["leg"] *= -1
                memory["passes"] += 1
                stroke_ink = ink[offsets[k]:offsets[k + 1]]
                done = (not np.any(stroke_ink > 0)) if self.use_force \
                    else memory["passes"] >= 2
                if done or memory["passes"] >= 12:
                    following = None
                    if self.between_strokes == "slide":
                        following = self._following(memory, k, felt[:2], ink, offsets)
                    if following is not None:
                        memory.update(phase="traverse", stroke=following[0],
                                      reverse=following[1])
                    elif self.finish == "centre" and not np.any(ink > 0):
                        memory["phase"] = "finish"
                    else:
                        memory.pop("xy")
                        memory.update(phase="next", z=float(felt[2]) + 0.02)
            return self.tcp_for([*xy, memory["z"]]), 0.0
        if phase == "next":
            memory["z"] += 0.01
            if memory["z"] >= hover - 1e-9 or felt[2] > hover - 0.005:
                following = self._following(memory, k, felt[:2], ink, offsets)
                if following is not None:
                    memory.update(phase="approach", stroke=following[0],
                                  reverse=following[1])
                else:
                    memory.update(phase="stop", hold=[*felt[:2], hover])
            return self.tcp_for([*felt[:2], min(memory["z"], hover)]), 0.0
        # stop: hold still above the board
        return self.tcp_for(memory["hold"]), 0.0
