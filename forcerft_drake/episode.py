"""One episode: station + controller in a Diagram, simulated until success, protective stop
or the time limit (R29)."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.stations.impedance import (
    STATUS_PROTECTIVE_STOP,
    STATUS_STOP_CAUSE,
    StopCause,
)
from forcerft_drake.stations.sim_station import SimStation, StationConfig
from forcerft_drake.tasks.base import InitialState, Task

CHECK_PERIOD = 0.1  # s between outcome checks (the decision period)
# An object that has left the grasp (moved this far relative to the TCP) and lies at rest
# outside its goal would have to be put back by hand: a within-trial reset, which R29 counts
# as failure. Ending the episode there saves simulating the rest of the time limit.
LOST_OFFSET = 0.03  # m
LOST_SPEED = 0.01  # m/s
LOST_TIME = 1.0  # s at rest before the trial is called


@dataclass
class EpisodeResult:
    task: str
    controller: str
    seed: int
    success: bool
    duration: float  # simulated s
    protective_stop: bool
    stop_cause: str
    timed_out: bool
    wall_time: float
    reset_needed: bool = False  # object lost outside its goal (see LOST_OFFSET)
    takeovers: int = 0  # by the scripted operator; success by R29 needs none
    final_task_state: dict = field(default_factory=dict)
    initial_state: dict = field(default_factory=dict)

    @property
    def real_time_factor(self) -> float:
        return self.duration / self.wall_time if self.wall_time > 0 else float("inf")

    def to_dict(self) -> dict:
        data = asdict(self)
        data["real_time_factor"] = self.real_time_factor
        return data


def load_checked_prior(task: Task, kind: str, config: StationConfig, prior_path=None):
    """The prior checkpoint of a ``kind`` controller, checked against the task and station
    (ForceRFTError otherwise; the loaded prior is cached per process)."""
    from forcerft_drake.controller import resolve_prior
    from forcerft_drake.prior.runtime import load_prior

    if not config.cameras:
        raise ForceRFTError(f"the {kind} controller needs the cameras (station.cameras: true)")
    checkpoint = resolve_prior(task.name, kind, prior_path)
    prior = load_prior(str(checkpoint))
    if prior.uses_force != (kind == "force_prior"):
        raise ForceRFTError(f"{checkpoint} is a {prior.policy.config.type} checkpoint, not a "
                            f"{kind} prior")
    if prior.image_size != (config.camera_height, config.camera_width):
        raise ForceRFTError(f"{checkpoint} expects {prior.image_size} images, the station "
                            f"renders {(config.camera_height, config.camera_width)}")
    if prior.stats.task != task.name:
        raise ForceRFTError(f"{checkpoint} was trained on {prior.stats.task}, not {task.name}")
    return prior


def make_prior_controller(task: Task, init: InitialState, kind: str, config: StationConfig,
                          prior_path=None, latency: float | None = None,
                          operator: str | None = None, actor_weights: dict | None = None,
                          input_mask: str = "full"):
    """The ForceRFT controller diagram running a trained prior (R8); ``operator="scripted"``
    puts the task's scripted corrective operator behind a HumanArbiter (R11, R30)."""
    from forcerft_drake.controller import DEFAULT_LATENCY, ForceRFTController

    prior = load_checked_prior(task, kind, config, prior_path)
    operator_system = None
    if operator == "scripted":
        operator_system = task.make_operator(init)
        if operator_system is None:
            raise ForceRFTError(f"task {task.name} has no scripted operator yet")
    elif operator not in (None, "none"):
        raise ForceRFTError(f"unknown operator {operator!r} (none or scripted)")
    network = None
    if actor_weights is not None:  # ForceRFT: the residual actor on the prior (R13-R17)
        from forcerft_drake.actions import residual_bound
        from forcerft_drake.rl.networks import ResidualPolicyNet

        network = ResidualPolicyNet(residual_bound(prior.stats.action.std))
    controller = ForceRFTController(
        prior, init, config.time_step, DEFAULT_LATENCY if latency is None else latency,
        network=network, input_mask=input_mask,
        image_size=(config.camera_width, config.camera_height), operator=operator_system)
    if actor_weights is not None:
        controller.actor.set_actor_weights(actor_weights)
    controller.operator = operator_system
    controller.prior = prior
    return controller


def add_recorder(builder, station, controller, path, metadata: dict, config: StationConfig):
    """An EpisodeRecorder on the ForceRFT controller's decisions (MCAP at ``path``)."""
    from forcerft_drake.systems.episode_recorder import EpisodeRecorder

    recorder = builder.AddNamedSystem("episode_recorder", EpisodeRecorder(
        path, metadata, image_size=(config.camera_width, config.camera_height)))
    for source, sink in (("decision", "decision"), ("tcp_target", "accepted_tcp_target"),
                         ("gripper_target", "accepted_gripper_target"),
                         ("filter_status", "filter_status"), ("arbiter", "arbiter"),
                         ("operator_target", "operator_target"),
                         ("operator_decision", "operator_decision"),
                         ("human_base", "human_base")):
        builder.Connect(controller.GetOutputPort(source), recorder.GetInputPort(sink))
    for name in ("camera_ext", "camera_wrist"):
        builder.Connect(station.GetOutputPort(name), recorder.GetInputPort(name))
    return recorder


def build_episode(task: Task, init: InitialState, controller_kind: str,
                  config: StationConfig | None = None, meshcat=None, add_systems=None,
                  prior_path=None, prior_latency: float | None = None, record_path=None,
                  operator: str | None = None, actor_weights: dict | None = None,
                  input_mask: str = "full"):
    """Station + controller; ``add_systems(builder, station, controller)`` may add taps
    (recorders) before the diagram is built."""
    from forcerft_drake.controller import PRIOR_CONTROLLERS

    config = config or StationConfig()
    builder = DiagramBuilder()
    station = builder.AddSystem(SimStation(task, init, config, meshcat))
    if controller_kind in PRIOR_CONTROLLERS:
        controller = builder.AddSystem(make_prior_controller(
            task, init, controller_kind, config, prior_path, prior_latency, operator,
            actor_weights, input_mask))
        for name in ("camera_ext", "camera_wrist"):
            builder.Connect(station.GetOutputPort(name), controller.GetInputPort(name))
        for name in ("held_object_pose", "ink"):  # the scripted operator's view
            if controller.HasInputPort(name):
                builder.Connect(station.GetOutputPort(name), controller.GetInputPort(name))
    else:
        controller = builder.AddSystem(task.make_controller(controller_kind, init))
    controller.set_name(f"{controller_kind}_controller")
    for name in ("tcp_state", "wrench"):
        builder.Connect(station.GetOutputPort(name), controller.GetInputPort(name))
    for name in ("tcp_target", "gripper_target"):
        builder.Connect(controller.GetOutputPort(name), station.GetInputPort(name))
    task.connect_controller(builder, station, controller)
    if record_path is not None:
        if controller_kind not in PRIOR_CONTROLLERS:
            raise ForceRFTError("episode records need a ForceRFT controller (a prior)")
        controller.recorder = add_recorder(
            builder, station, controller, record_path,
            {"task": task.name, "controller": controller_kind, "seed": init.seed,
             "initial_state": init.to_dict()}, config)
        controller.detector = task.make_detector(init, (config.camera_width,
                                                        config.camera_height))
        if controller.detector is not None:
            builder.AddNamedSystem("reward_detector", controller.detector)
            for index in range(controller.detector.num_input_ports()):
                port = controller.detector.get_input_port(index)
                builder.Connect(station.GetOutputPort(port.get_name()), port)
    if add_systems is not None:
        add_systems(builder, station, controller)
    diagram = builder.Build()
    diagram.set_name(f"{task.name}_{controller_kind}")
    return diagram, station, controller


def advance_until_done(simulator, task: Task, station, init: InitialState, on_check=None
                       ) -> tuple[bool, bool, bool, bool]:
    """Advance in CHECK_PERIOD steps until success, a protective stop, a lost object (moved
    > LOST_OFFSET in the grasp and at rest for LOST_TIME: R29's within-trial reset) or the
    time limit. ``on_check(t, speed)`` runs after every check that did not end the episode
    (``speed``: the held object's); returning True ends it there. Returns (success, stopped,
    lost, ended by ``on_check``)."""
    context = simulator.get_mutable_context()
    station_context = station.GetMyContextFromRoot(context)
    status_port = station.GetOutputPort("command_status")
    offset0 = task.initial_grasp_offset(init)
    at_rest_since = None
    t = 0.0
    while t < task.time_limit - 1e-9:
        t = min(t + CHECK_PERIOD, task.time_limit)
        simulator.AdvanceTo(t)
        task.after_advance(station, context)
        status = status_port.Eval(station_context)
        if status[STATUS_PROTECTIVE_STOP] > 0.5:
            return False, True, False, False
        if task.is_success(task.task_state(station, context)):
            return True, False, False, False
        offset, speed = task.grasp_offset(station, context)
        if np.linalg.norm(offset - offset0) > LOST_OFFSET and speed < LOST_SPEED:
            at_rest_since = t if at_rest_since is None else at_rest_since
            if t - at_rest_since >= LOST_TIME - 1e-9:
                return False, False, True, False
        else:
            at_rest_since = None
        if on_check is not None and on_check(t, speed):
            return False, False, False, True
    return False, False, False, False


def run_episode(task: Task, seed: int, controller_kind: str = "expert",
                config: StationConfig | None = None, meshcat=None,
                progress=None, add_systems=None, prior_path=None,
                prior_latency: float | None = None,
                record_path=None, operator: str | None = None, actor_weights: dict | None = None,
                input_mask: str = "full") -> tuple[EpisodeResult, object]:
    """Simulate one episode; returns the result and the built diagram. With ``record_path``
    the ForceRFT controller's decisions go to an MCAP episode record."""
    init = task.sample_initial_state(seed)
    diagram, station, controller = build_episode(task, init, controller_kind, config, meshcat,
                                                 add_systems, prior_path, prior_latency,
                                                 record_path, operator, actor_weights,
                                                 input_mask)
    if hasattr(controller, "prior"):
        controller.prior.reset(seed)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station.set_initial_state(context)
    if station.visualizer is not None:
        station.visualizer.StartRecording()
    wall_start = time.perf_counter()
    simulator.Initialize()
    station_context = station.GetMyContextFromRoot(context)
    status_port = station.GetOutputPort("command_status")
    def report(t, speed) -> bool:
        progress(t)
        return False  # progress only watches

    success, stopped, lost, _ = advance_until_done(simulator, task, station, init,
                                                   None if progress is None else report)
    wall = time.perf_counter() - wall_start
    if station.visualizer is not None:
        station.visualizer.StopRecording()
        station.visualizer.PublishRecording()
    status = status_port.Eval(station_context)
    if getattr(controller, "recorder", None) is not None:
        terminal = ("success" if success else "protective_stop" if stopped
                    else "reset" if lost else "timeout")
        # The operator's annotation is the task's privileged success predicate; the frozen
        # detector sees only robot observations (R20). None: the task has no detector yet.
        detector, seen = None, {}
        if controller.detector is not None:
            detector_context = controller.detector.GetMyContextFromRoot(context)
            detector = bool(controller.detector.get_output_port().Eval(
                detector_context)[0] > 0.5)
            if hasattr(controller.detector, "state"):  # what it based its verdict on
                seen = controller.detector.state(detector_context)
        controller.recorder.finish(float(context.get_time()), {
            "detector_success": detector, "operator_success": bool(success),
            "terminal": terminal, "details": task.task_state(station, context),
            "detector": seen})
    takeovers = 0
    if getattr(controller, "operator", None) is not None:
        takeovers = controller.operator.takeovers(controller.operator.GetMyContextFromRoot(
            context))
    result = EpisodeResult(
        task=task.name, controller=controller_kind, seed=seed, success=success,
        duration=float(context.get_time()), protective_stop=stopped,
        stop_cause=StopCause.NAMES[int(status[STATUS_STOP_CAUSE])],
        timed_out=not (success or stopped or lost), wall_time=wall, reset_needed=lost,
        takeovers=takeovers,
        final_task_state=task.task_state(station, context), initial_state=init.to_dict())
    return result, diagram
