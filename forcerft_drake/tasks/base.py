"""What every task provides: scene, seeded initial states, success predicate (R28, R29),
language instruction, and the scripted controllers that drive the station's ports."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from forcerft_drake.stations.kinematics import pose_to_vector, vector_to_pose


@dataclass
class InitialState:
    """One draw of a task's initial-state distribution; plain numbers so it can go to JSON."""

    seed: int
    tcp_pose: list[float]  # x y z r p y of the TCP at t = 0
    gripper_width: float  # finger opening at t = 0 (closed on the held object)
    gripper_command: float  # commanded opening at t = 0
    objects: dict[str, list[float]] = field(default_factory=dict)  # name -> x y z r p y
    params: dict[str, Any] = field(default_factory=dict)  # task-specific (grasp, noise, marks)

    def to_dict(self) -> dict:
        return asdict(self)


class Task(ABC):
    """A task builds its scene into the station's plant and judges its outcome. The calls
    a station makes on it are its ``stations.task_protocol.StationTask``."""

    name: str
    instruction: str
    time_limit: float  # s (R29)
    held_object: str  # the body in the gripper at t = 0
    # "lagged": at a 2 ms step SAP's regularized friction lets a pinch grasp creep (a held
    # ring tips over within seconds); lagged holds it and keeps sliding contact smooth.
    contact_approximation: str = "lagged"

    @abstractmethod
    def sample_initial_state(self, seed: int) -> InitialState:
        """Deterministic in ``seed``."""

    @abstractmethod
    def add_scene(self, plant, init: InitialState) -> dict | None:
        """Add and weld the fixtures, add the free objects (before Finalize). May return
        per-episode handles (geometry ids...) that the station keeps as ``task_extras``."""

    def add_systems(self, builder, station_parts) -> dict[str, Any]:
        """Task-specific systems inside the station (e.g. whiteboard marks); returns ports
        to export by name."""
        return {}

    def set_initial_state(self, station, context, init: InitialState) -> None:
        """Free objects to their initial poses (the station sets the robot)."""
        plant = station.plant
        plant_context = plant.GetMyMutableContextFromRoot(context)
        for name, pose in init.objects.items():
            body = plant.GetBodyByName(name)
            if body.is_floating_base_body():
                plant.SetFreeBodyPose(plant_context, body, vector_to_pose(pose))

    @abstractmethod
    def task_state(self, station, context) -> dict[str, Any]:
        """Privileged task state (numbers only) read from the simulation."""

    @abstractmethod
    def is_success(self, state: dict[str, Any]) -> bool:
        """The completion predicate of R28 on a task state (time limit and protective stop
        are judged by the episode runner, R29)."""

    @abstractmethod
    def make_controller(self, kind: str, init: InitialState) -> LeafSystem:
        """'expert' (force feedback), 'nominal' (no force feedback) or 'idle'."""

    def grasp_offset(self, station, context) -> tuple[np.ndarray, float]:
        """Position of the held object in the TCP frame and the object's speed (m/s)."""
        plant = station.plant
        plant_context = plant.GetMyContextFromRoot(context)
        X_tcp = vector_to_pose(station.GetOutputPort("tcp_state").Eval(
            station.GetMyContextFromRoot(context))[:6])
        body = plant.GetBodyByName(self.held_object)
        p = X_tcp.inverse() @ body_pose(plant, plant_context, self.held_object).translation()
        speed = np.linalg.norm(plant.EvalBodySpatialVelocityInWorld(
            plant_context, body).translational())
        return p, float(speed)

    def initial_grasp_offset(self, init: InitialState) -> np.ndarray:
        return vector_to_pose(init.tcp_pose).inverse() @ np.asarray(
            init.objects[self.held_object][:3])

    def view_target(self, init: InitialState) -> list[float]:
        """Where a viewer looks (the replay's camera): the task's fixture; by default the
        table below the TCP's start, which every task places within cm of its fixture."""
        return [float(init.tcp_pose[0]), float(init.tcp_pose[1]), 0.0]

    def after_advance(self, station, context) -> None:
        """Called by the episode loop between simulator advances (root context): the place
        for changes a system may not make itself, such as removing wiped-off geometry."""
        return None

    def make_detector(self, init: InitialState, image_size=(128, 128)):
        """The frozen reward detector (R20): a system whose inputs are station outputs of
        the same names (``tcp_state``, ``wrench``, ``camera_ext``: what a real robot has,
        images of ``image_size``) and whose output is ``success``; None if the task has
        none."""
        return None

    def make_operator(self, init: InitialState):
        """The scripted corrective operator of this task (R30), or None if it has none."""
        return None

    def connect_controller(self, builder, station, controller) -> None:
        """Wire privileged inputs of a scripted controller, if it has any."""
        return None


def body_pose(plant, plant_context, name: str) -> RigidTransform:
    return plant.EvalBodyPoseInWorld(plant_context, plant.GetBodyByName(name))


def pose_in_fixture(station, context, body: str, fixture: str) -> RigidTransform:
    """Privileged pose of ``body`` in the frame of the (welded) ``fixture`` body."""
    plant = station.plant
    plant_context = plant.GetMyContextFromRoot(context)
    return body_pose(plant, plant_context, fixture).inverse() @ body_pose(
        plant, plant_context, body)


def measured_width(station, context) -> float:
    """The gripper opening as the station measures it (tcp_state[6])."""
    return float(station.GetOutputPort("tcp_state").Eval(
        station.GetMyContextFromRoot(context))[6])


# ---------------------------------------------------------------------------------------------
class ScriptedController(LeafSystem):
    """Base of the scripted task controllers: decides at 10 Hz through the policy's ports.

    Inputs ``tcp_state`` (7) and ``wrench`` (6); outputs ``tcp_target`` (6),
    ``gripper_target`` (1) and ``imitable`` (1: 1.0, or 0.0 while the command is noise a
    demonstration injects on purpose, which a prior should not learn; ``imitable``). The
    command is discrete state; the controller's memory (phase, search progress) is an
    abstract state, so a Simulator context holds everything. Subclasses implement
    ``decide(t, s, w, memory) -> (pose6, width)``; ``memory`` is a dict they may mutate.
    """

    period = 0.1

    def __init__(self, init: InitialState):
        super().__init__()
        self.init = init
        self._tcp_state = self.DeclareVectorInputPort("tcp_state", 7)
        self._wrench = self.DeclareVectorInputPort("wrench", 6)
        command = np.concatenate([init.tcp_pose, [init.gripper_command]])
        self._command = self.DeclareDiscreteState(command)
        self._memory = self.DeclareAbstractState(AbstractValue.Make({}))
        self._imitable = self.DeclareDiscreteState([1.0])  # of the command in _command
        self.DeclareVectorOutputPort("tcp_target", 6, self._calc_target,
                                     {self.discrete_state_ticket(self._command)})
        self.DeclareVectorOutputPort("gripper_target", 1, self._calc_gripper,
                                     {self.discrete_state_ticket(self._command)})
        self.DeclareVectorOutputPort(
            "imitable", 1,
            lambda context, output: output.SetFromVector(
                context.get_discrete_state(self._imitable).value()),
            {self.discrete_state_ticket(self._imitable)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._tick)

    def _calc_target(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._command).value()[:6])

    def _calc_gripper(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._command).value()[6:])

    def _tick(self, context, state):
        memory = dict(context.get_abstract_state(self._memory).get_value())
        s = self._tcp_state.Eval(context)
        w = self._wrench.Eval(context)
        # Judged in the memory the command is decided in: a tick that ends a noisy phase
        # still issues that phase's command.
        imitable = self.imitable(memory)
        pose, width = self.decide(context.get_time(), s, w, memory, context)
        if isinstance(pose, RigidTransform):
            pose = pose_to_vector(pose)
        state.get_mutable_discrete_state(self._command).set_value(
            np.concatenate([pose, [width]]))
        state.get_mutable_discrete_state(self._imitable).set_value([float(imitable)])
        state.get_mutable_abstract_state(self._memory).set_value(memory)

    def decide(self, t, s, w, memory, context):  # pragma: no cover - abstract
        raise NotImplementedError

    def imitable(self, memory: dict) -> bool:
        """Whether the command decided in ``memory`` is one to imitate (R7's labels). A
        demonstrator that injects noise (DART-style) says False while it does: its state
        is recorded, and a prior learns what it does next from there, not the noise."""
        return True


class IdleController(ScriptedController):
    """The do-nothing baseline: holds the initial pose and grasp."""

    def decide(self, t, s, w, memory, context):
        return np.asarray(self.init.tcp_pose), self.init.gripper_command
