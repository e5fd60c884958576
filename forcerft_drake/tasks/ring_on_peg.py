"""Ring-on-peg assembly (R28): seat the held ring on the peg, then release it."""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser

from forcerft_drake.model_files import (
    PEG_HEIGHT,
    RING_GRIP_PATCH,
    RING_HEIGHT,
    RING_OUTER,
    object_path,
)
from forcerft_drake.tasks.base import (
    IdleController,
    InitialState,
    Task,
    measured_width,
    pose_in_fixture,
)
from forcerft_drake.tasks.insertion import (
    FIXTURE_ERROR,
    LIFT,
    MISS_RADIUS,
    InsertionController,
    add_held_object_probe,
    held_object_pose,
    make_insertion_operator,
    perceive_fixture,
    perceive_grasp,
    sample_grasp,
    sample_miss,
)

RING_GRASP_DEPTH = 0.018  # m from the TCP down to the ring bottom
PEG_BASE_TOP = 0.01  # m: the base plate stands on the table
SEATED_TOLERANCE = 0.003  # m: ring bottom at most this far above the peg's base plate
GRIP_WIDTH = 2 * (RING_OUTER + RING_GRIP_PATCH)
RELEASED_WIDTH = GRIP_WIDTH + 0.008


class RingOnPeg(Task):
    name = "ring_on_peg"
    instruction = "put the ring on the peg"
    time_limit = 60.0
    # 1 sigma per axis of the scripted controllers' fixture estimate (perceive_fixture);
    # collect-demos --fixture-error sets it for the demonstrator only.
    fixture_error = FIXTURE_ERROR
    held_object = "ring"
    # Probability per episode that the expert misses the peg on purpose, by at most how far,
    # and at what height above the touch it moves back over the axis (insertion.MISS_RADII).
    miss = 0.0
    miss_radius = MISS_RADIUS
    recover_height = LIFT

    def sample_initial_state(self, seed: int) -> InitialState:
        rng = np.random.default_rng(seed)
        peg = [float(rng.uniform(0.45, 0.6)), float(rng.uniform(-0.12, 0.12)), PEG_BASE_TOP]
        # The pads hold the ring's outer faces near their tips; the ring stands 1-5 mm proud
        # of the pads so the fingers never touch the base plate.
        grasp = sample_grasp(rng, RING_GRASP_DEPTH, dz=0.002)
        tcp = [peg[0] + float(rng.uniform(-0.08, 0.08)), peg[1] + float(rng.uniform(-0.08, 0.08)),
               float(rng.uniform(0.15, 0.22)), np.pi, 0.0, float(rng.uniform(-0.6, 0.6))]
        entry = [peg[0], peg[1], PEG_BASE_TOP + PEG_HEIGHT, 0.0]
        return InitialState(
            seed=seed, tcp_pose=tcp, gripper_width=GRIP_WIDTH - 0.0004, gripper_command=0.0,
            objects={"ring": held_object_pose(tcp, grasp, RING_HEIGHT / 2)},
            params={"peg": peg, "grasp": grasp, "entry_z": PEG_BASE_TOP + PEG_HEIGHT,
                    "goal_depth_z": PEG_BASE_TOP,
                    "perceived": {"fixture": perceive_fixture(rng, entry, self.fixture_error),
                                  "grasp": perceive_grasp(rng, grasp)}})

    def view_target(self, init: InitialState) -> list[float]:
        x, y, _ = init.params["peg"]
        return [x, y, init.params["entry_z"]]  # the peg's top

    def add_scene(self, plant, init: InitialState) -> None:
        parser = Parser(plant)
        peg = parser.AddModels(str(object_path("peg")))[0]
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("peg", peg),
                         RigidTransform(init.params["peg"]))
        parser.AddModels(str(object_path("ring")))

    def task_state(self, station, context) -> dict:
        X_rel = pose_in_fixture(station, context, "ring", "peg")
        axis_tilt = float(np.arccos(np.clip(abs(X_rel.rotation().matrix()[2, 2]), -1, 1)))
        return {"ring_bottom_height": float(X_rel.translation()[2] - RING_HEIGHT / 2),
                "ring_offset_xy": [float(X_rel.translation()[0]),
                                   float(X_rel.translation()[1])],
                "ring_tilt": axis_tilt, "gripper_width": measured_width(station, context)}

    def is_success(self, state: dict) -> bool:
        around = np.hypot(*state["ring_offset_xy"]) < 0.004  # the peg is through the ring
        seated = around and state["ring_bottom_height"] < SEATED_TOLERANCE
        return bool(seated and state["gripper_width"] > RELEASED_WIDTH)

    def add_systems(self, builder, parts):
        return add_held_object_probe(builder, parts, "ring")

    def make_operator(self, init: InitialState):
        x, y, _ = init.params["peg"]
        return make_insertion_operator(init, (x, y, 0.0), symmetry=0,
                                       tip_below_origin=RING_HEIGHT / 2)

    def make_detector(self, init: InitialState, image_size=(128, 128)):
        from forcerft_drake.tasks.insertion_detector import InsertionDetector

        return InsertionDetector(init, RELEASED_WIDTH)

    def make_controller(self, kind: str, init: InitialState):
        if kind == "idle":
            return IdleController(init)
        miss = sample_miss(init.seed, self.miss, self.miss_radius) if kind == "expert" else None
        return InsertionController(init, use_force=(kind == "expert"), symmetry=0,
                                   release_width=0.085, recover_height=self.recover_height,
                                   miss=miss)
