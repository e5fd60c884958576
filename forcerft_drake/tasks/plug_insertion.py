"""Plug insertion (R28): insert the held plug fully into the socket, then release it."""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser

from forcerft_drake.model_files import (
    PLUG,
    PLUG_GRIP_PROUD,
    SOCKET_DEPTH,
    SOCKET_HOLE,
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

GRASP_DEPTH = 0.012  # m the plug top stands above the TCP: the pads hold its rubber grip
INSERTED_TOLERANCE = 0.002  # m: plug bottom at most this far above the socket floor
RELEASED_WIDTH = PLUG[1] + 0.008  # m: fingers opened clear of the plug


class PlugInsertion(Task):
    name = "plug_insertion"
    instruction = "insert the plug into the socket"
    time_limit = 60.0
    # 1 sigma per axis of the scripted controllers' fixture estimate (perceive_fixture);
    # collect-demos --fixture-error sets it for the demonstrator only.
    fixture_error = FIXTURE_ERROR
    held_object = "plug"
    # Where the expert turns the plug to the opening's yaw (insertion.TURN_AT).
    turn_at = "hover"
    # Probability per episode that the expert skips the hover turn (insertion.LIFT).
    skip_turn = 0.0
    # Where the skipped turn is made, m above the touch (insertion.RECOVER_HEIGHTS), and
    # the recovery from a missed approach.
    recover_height = LIFT
    # Probability per episode that the expert misses the opening on purpose, and by at most
    # how far (insertion.MISS_RADII).
    miss = 0.0
    miss_radius = MISS_RADIUS

    def sample_initial_state(self, seed: int) -> InitialState:
        rng = np.random.default_rng(seed)
        socket = [float(rng.uniform(0.45, 0.6)), float(rng.uniform(-0.12, 0.12)), 0.0,
                  float(rng.uniform(-0.5, 0.5))]
        grasp = sample_grasp(rng, PLUG[2] - GRASP_DEPTH)
        tcp = [socket[0] + float(rng.uniform(-0.08, 0.08)),
               socket[1] + float(rng.uniform(-0.08, 0.08)), float(rng.uniform(0.17, 0.24)),
               np.pi, 0.0, float(rng.uniform(-0.4, 0.4))]
        entry = [socket[0], socket[1], SOCKET_DEPTH, socket[3]]
        return InitialState(
            seed=seed, tcp_pose=tcp,
            gripper_width=PLUG[1] + 2 * PLUG_GRIP_PROUD - 0.0004, gripper_command=0.0,
            objects={"plug": held_object_pose(tcp, grasp, PLUG[2] / 2)},
            params={"socket": socket, "grasp": grasp, "entry_z": SOCKET_DEPTH,
                    "goal_depth_z": 0.0,
                    "perceived": {"fixture": perceive_fixture(rng, entry, self.fixture_error),
                                  "grasp": perceive_grasp(rng, grasp)}})

    def view_target(self, init: InitialState) -> list[float]:
        x, y, _, _ = init.params["socket"]
        return [x, y, init.params["entry_z"]]  # the hole's mouth

    def add_scene(self, plant, init: InitialState) -> None:
        parser = Parser(plant)
        socket = parser.AddModels(str(object_path("socket")))[0]
        x, y, z, yaw = init.params["socket"]
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("socket", socket),
                         RigidTransform(RollPitchYaw(0, 0, yaw), [x, y, z]))
        parser.AddModels(str(object_path("plug")))

    def task_state(self, station, context) -> dict:
        X_rel = pose_in_fixture(station, context, "plug", "socket")  # hole bottom at origin
        bottom = X_rel @ np.array([0, 0, PLUG[2] / 2])
        # The square plug enters only within ~3 deg of the opening's yaw (modulo its
        # 4-fold symmetry): kept in results so a failure's cause can be read off.
        yaw = RollPitchYaw(X_rel.rotation()).yaw_angle()
        yaw_error = (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4
        return {"plug_bottom_height": float(bottom[2]),
                "plug_offset_xy": [float(X_rel.translation()[0]),
                                   float(X_rel.translation()[1])],
                "plug_yaw_error_deg": float(np.rad2deg(yaw_error)),
                "gripper_width": measured_width(station, context)}

    def is_success(self, state: dict) -> bool:
        inside = max(abs(v) for v in state["plug_offset_xy"]) < SOCKET_HOLE / 2
        inserted = inside and state["plug_bottom_height"] < INSERTED_TOLERANCE
        return bool(inserted and state["gripper_width"] > RELEASED_WIDTH)

    def add_systems(self, builder, parts):
        return add_held_object_probe(builder, parts, "plug")

    def make_operator(self, init: InitialState):
        x, y, _, yaw = init.params["socket"]
        return make_insertion_operator(init, (x, y, yaw), symmetry=4,
                                       tip_below_origin=PLUG[2] / 2)

    def make_detector(self, init: InitialState, image_size=(128, 128)):
        from forcerft_drake.tasks.insertion_detector import InsertionDetector

        return InsertionDetector(init, RELEASED_WIDTH)

    def make_controller(self, kind: str, init: InitialState):
        if kind == "idle":
            return IdleController(init)
        # The draw depends on the seed alone, so a collection's episodes are reproducible.
        skip = bool(np.random.default_rng([init.seed, 24]).random() < self.skip_turn)
        miss = sample_miss(init.seed, self.miss, self.miss_radius) if kind == "expert" else None
        return InsertionController(init, use_force=(kind == "expert"), symmetry=4,
                                   turn_at=self.turn_at, skip_turn=skip,
                                   recover_height=self.recover_height, miss=miss)
