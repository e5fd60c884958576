"""One episode: station + controller in a Diagram, simulated until success, protective stop
or the time limit (R29)."""

from __future__ import annotations

import dataclasses
import functools
import sys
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
    stop_detail: str = ""  # what tripped a hardware station's protective stop
    timing: dict = field(default_factory=dict)  # a paced (hardware) run's decision loop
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


def make_station(scenario, task: Task, init: InitialState, meshcat=None):
    """The scenario's station: SimStation, or the HardwareStation of ``station.kind:
    hardware`` (issue 12: the same ports, so the same controller diagram runs on both)."""
    config = scenario.station
    if getattr(config, "kind", "sim") == "hardware":
        from forcerft_drake.stations.hardware_station import HardwareStation

        return HardwareStation(task, init, config, config.hardware, config.loopback,
                               meshcat)
    return SimStation(task, init, config, meshcat)


class SimReferee:
    """The episode's privileged outcome reads (R28, R29) on a SimStation's plant; a
    HardwareStation brings its own (``station.referee``)."""

    def __init__(self, task: Task, station):
        self.task, self.station = task, station

    def after_advance(self, context) -> None:
        self.task.after_advance(self.station, context)

    def task_state(self, context) -> dict:
        return self.task.task_state(self.station, context)

    def is_success(self, state: dict) -> bool:
        return self.task.is_success(state)

    def grasp_offset(self, context):
        return self.task.grasp_offset(self.station, context)


class DemonstrationReferee:
    """A human demonstration's outcome (controller ``teleop``; R20, R30): the demonstrator
    judges the demonstration they give, on every station. Their success annotation (y,
    button 2) ends it a success and their failure annotation (n, button 3) ends it for a
    reset; a simulated plant's success predicate (sim, loopback) still ends it a success,
    and a real cell's unannotated end still asks (``final_success``). Without the
    demonstrator's device nobody drives the robot, so that ends it too."""

    def __init__(self, referee, demonstrator):
        self._referee, self._demonstrator = referee, demonstrator

    def after_advance(self, context) -> None:
        self._referee.after_advance(context)

    def task_state(self, context) -> dict:
        return self._referee.task_state(context)

    def is_success(self, state: dict) -> bool:
        return self._demonstrator.annotation() is True or self._referee.is_success(state)

    def called_off(self) -> bool:
        return (self._demonstrator.annotation() is False
                or not self._demonstrator.device_alive()
                or getattr(self._referee, "called_off", bool)())

    def final_success(self, success: bool, stopped: bool) -> bool:
        if hasattr(self._referee, "final_success"):
            return self._referee.final_success(success, stopped)
        return success

    def grasp_offset(self, context):
        return self._referee.grasp_offset(context)


def referee_of(task: Task, station, demonstrator=None):
    referee = (station.referee(task) if hasattr(station, "referee")
               else SimReferee(task, station))
    return referee if demonstrator is None else DemonstrationReferee(referee, demonstrator)


def load_checked_prior(task: Task, kind: str, config: StationConfig, prior_path=None,
                       server: str | None = None, noise_scale: float = 1.0):
    """The prior checkpoint of a ``kind`` controller, checked against the task and station
    (ForceRFTError otherwise; the loaded prior is cached per process). With ``server``
    (HOST:PORT, scenario key prior.server) the chunks come from that policy server."""
    from forcerft_drake.controller import resolve_prior
    from forcerft_drake.prior.remote import connect_prior
    from forcerft_drake.prior.runtime import load_prior

    if not config.cameras:
        raise ForceRFTError(f"the {kind} controller needs the cameras (station.cameras: true)")
    checkpoint = resolve_prior(task.name, kind, prior_path)
    prior = (connect_prior(str(checkpoint), server, noise_scale) if server
             else load_prior(str(checkpoint), noise_scale))
    if prior.uses_force != (kind == "force_prior"):
        kind_found = "force_smolvla" if prior.uses_force else "smolvla"
        raise ForceRFTError(f"{checkpoint} is a {kind_found} checkpoint, not a {kind} prior")
    if prior.image_size != (config.camera_height, config.camera_width):
        raise ForceRFTError(f"{checkpoint} expects {prior.image_size} images, the station "
                            f"renders {(config.camera_height, config.camera_width)}")
    if prior.stats.task != task.name:
        raise ForceRFTError(f"{checkpoint} was trained on {prior.stats.task}, not {task.name}")
    return prior


def open_operator_device(section):
    """The human device of an ``operator`` section (spacemouse | keyboard); one that is not
    there, or a keyboard without a terminal, is a ForceRFTError."""
    from forcerft_drake.hardware.teleop_devices import Keyboard, SpaceMouse

    if section.kind == "spacemouse":
        return SpaceMouse()
    if not sys.stdin.isatty():
        raise ForceRFTError("the keyboard operator needs a terminal (stdin is not a TTY)")
    return Keyboard()


def check_station_devices(scenario) -> None:
    """A real cell's devices, opened and closed before any output exists: a wrong address
    or an absent device is one line and nothing is written (issue 12). The loopback's
    fakes are the package's own and start with the episode."""
    config = scenario.station
    if getattr(config, "kind", "sim") != "hardware" or config.loopback:
        return
    from forcerft_drake.scenario import scenario_task

    task = scenario_task(scenario)
    station = make_station(scenario, task, task.sample_initial_state(scenario.seed))
    try:
        station.connect()
    finally:
        station.close()


def check_operator_device(section) -> None:
    """Fail now, before any output exists, if the operator's device cannot be opened."""
    if section.kind in ("spacemouse", "keyboard"):
        device = open_operator_device(section)
        device.close()


def make_operator(section, task: Task, init: InitialState, devices: bool = True,
                  direct: bool = False, device=None):
    """The operator system of a scenario's ``operator`` section, or None for ``none``.
    ``devices=False`` gives a human operator a device at rest (drawing the diagram);
    ``device`` is an opened one to use instead of opening the section's; ``direct``: the
    teleop controller's demonstrator (systems/teleop_operator.py)."""
    if section.kind == "none":
        return None
    if section.kind == "scripted":
        operator = task.make_operator(init)
        if operator is None:
            raise ForceRFTError(f"task {task.name} has no scripted operator yet")
        return operator
    from forcerft_drake.hardware.teleop_devices import RecordedReports
    from forcerft_drake.systems.teleop_operator import TeleopOperator

    if device is None:
        device = (open_operator_device(section) if devices
                  else RecordedReports([(np.zeros(6), (0, 0))]))
    return TeleopOperator(np.r_[init.tcp_pose, init.gripper_command], device,
                          max_speed=section.max_speed,
                          max_angular_speed=section.max_angular_speed,
                          deadzone=section.deadzone, direct=direct)


@dataclass
class Actor:
    """A residual actor for ForceRFT: its weights and the input mask of its variant."""

    weights: dict
    input_mask: str = "full"


def load_scenario_actor(scenario) -> Actor | None:
    if scenario.actor.checkpoint is None:
        return None
    from forcerft_drake.rl.checkpoints import load_actor

    return Actor(*load_actor(scenario.actor.checkpoint))


@dataclass
class EpisodeBundle:
    """What ``build_episode`` wired, typed: the systems that episode, evaluation and the
    online loop read after simulating (nothing is attached to the Drake Diagrams)."""

    diagram: object  # the root Diagram
    station: SimStation
    controller: object  # ForceRFTController, or the task's scripted controller
    task: Task
    init: InitialState
    scenario: object
    prior: object = None  # prior.runtime.PriorPolicy of a prior controller
    operator: object = None  # behind the HumanArbiter, or the teleop controller's
    demonstrator: object = None  # the human driving a teleop controller (its outcome)
    detector: object = None  # the frozen reward detector (records only)
    recorder: object = None  # EpisodeRecorder (records only)

    @property
    def residual_actor(self):
        return self.controller.GetSubsystemByName("residual_actor")


def weights_hash(weights: dict) -> str:
    """SHA-256 of a state dict's names and float32 bytes: the actor's identity whether it
    came from a checkpoint or is the online loop's current one."""
    import hashlib

    import torch

    digest = hashlib.sha256()
    for name in sorted(weights):
        digest.update(name.encode() + b"\0")
        digest.update(weights[name].detach().to(torch.float32).contiguous().numpy().tobytes())
    return digest.hexdigest()


def _record_metadata(scenario, task: Task, init: InitialState, prior, actor) -> dict:
    """What an MCAP record carries about how it was made (issue 11): the scenario as loaded,
    the SafetyFilter's limits (R22/R25 re-check with them), the prior's and the actor's
    content hashes and the package version."""
    from forcerft_drake.outputs import package_version

    return {"task": task.name, "controller": scenario.controller, "seed": init.seed,
            "initial_state": init.to_dict(), "scenario": scenario.to_dict(),
            "limits": dataclasses.asdict(scenario.limits),
            "prior": {"path": str(prior.checkpoint), "sha256": prior_hash(prior.checkpoint)},
            "actor": None if actor is None else {
                "checkpoint": scenario.actor.checkpoint, "sha256": weights_hash(actor.weights),
                "input_mask": actor.input_mask},
            "package_version": package_version()}


@functools.cache
def prior_hash(checkpoint) -> str:
    """The prior checkpoint's content hash, once per process (episodes share the prior)."""
    from forcerft_drake.outputs import content_hash

    return content_hash(checkpoint)


def add_recorder(builder, station, controller, path, metadata: dict, config: StationConfig):
    """An EpisodeRecorder on the ForceRFT controller's decisions (MCAP at ``path``)."""
    from forcerft_drake.systems.episode_recorder import EpisodeRecorder

    recorder = builder.AddNamedSystem("episode_recorder", EpisodeRecorder(
        path, metadata, image_size=(config.camera_width, config.camera_height)))
    for source, sink in (("decision", "decision"), ("tcp_target", "accepted_tcp_target"),
                         ("gripper_target", "accepted_gripper_target"),
                         ("filter_status", "filter_status"),
                         ("filter_reference", "previous_accepted"), ("arbiter", "arbiter"),
                         ("operator_target", "operator_target"),
                         ("operator_decision", "operator_decision"),
                         ("human_base", "human_base")):
        builder.Connect(controller.GetOutputPort(source), recorder.GetInputPort(sink))
    for name in ("camera_ext", "camera_wrist"):
        builder.Connect(station.GetOutputPort(name), recorder.GetInputPort(name))
    return recorder


def build_episode(scenario, seed: int, *, task: Task | None = None,
                  init: InitialState | None = None, meshcat=None,
                  record_path=None, actor: Actor | None = None,
                  add_systems=None, devices: bool = True,
                  operator_device=None) -> EpisodeBundle:
    """The station and the scenario's controller in one Diagram, for initial state ``seed``.

    ``task`` replaces the scenario's (tests use variants of a task), ``init`` the initial
    state of ``seed`` (perturbation studies); ``actor`` replaces the
    scenario's actor checkpoint (the online loop's current weights); ``record_path`` adds
    the MCAP recorder and the reward detector (prior controllers);
    ``add_systems(builder, station, controller)`` may add taps before the diagram is built;
    ``devices=False`` builds a human operator without opening its device;
    ``operator_device`` is an opened one to use (collect-demos keeps one for all its
    episodes)."""
    from forcerft_drake.controller import (
        PRIOR_CONTROLLERS,
        TELEOP_CONTROLLER,
        ForceRFTController,
        TeleopController,
    )
    from forcerft_drake.scenario import scenario_task

    task = task or scenario_task(scenario)
    init = init or task.sample_initial_state(seed)
    config = scenario.station
    kind = scenario.controller
    builder = DiagramBuilder()
    station = builder.AddSystem(make_station(scenario, task, init, meshcat))
    bundle = EpisodeBundle(None, station, None, task, init, scenario)
    if kind in PRIOR_CONTROLLERS:
        bundle.prior = load_checked_prior(task, kind, config, scenario.prior.checkpoint,
                                          scenario.prior.server, scenario.prior.noise_scale)
        actor = actor or load_scenario_actor(scenario)
        bundle.operator = make_operator(scenario.operator, task, init, devices,
                                        device=operator_device)
        _attach_human(station, bundle.operator)
        network = None
        if actor is not None:  # ForceRFT: the residual actor on the prior (R13-R17)
            from forcerft_drake.actions import residual_bound
            from forcerft_drake.residual_policy import ResidualPolicyNet

            network = ResidualPolicyNet(residual_bound(bundle.prior.stats.action.std))
        # A paced station runs the prior in a worker thread for its real latency (None).
        latency = None if getattr(station, "realtime", False) else scenario.prior.latency
        controller = builder.AddSystem(ForceRFTController(
            bundle.prior, init, config.time_step, latency, network=network,
            input_mask=actor.input_mask if actor else "full",
            image_size=(config.camera_width, config.camera_height), limits=scenario.limits,
            operator=bundle.operator))
        if actor is not None:
            controller.GetSubsystemByName("residual_actor").set_actor_weights(actor.weights)
        if hasattr(station, "attach_prior"):  # stale frames are never queried (issue 12)
            station.attach_prior(controller.GetSubsystemByName("motion_prior"))
        for name in ("camera_ext", "camera_wrist"):
            builder.Connect(station.GetOutputPort(name), controller.GetInputPort(name))
        for name in ("held_object_pose", "ink"):  # the scripted operator's view
            if controller.HasInputPort(name):
                builder.Connect(station.GetOutputPort(name), controller.GetInputPort(name))
    elif kind == TELEOP_CONTROLLER:
        bundle.operator = bundle.demonstrator = make_operator(
            scenario.operator, task, init, devices, direct=True, device=operator_device)
        _attach_human(station, bundle.operator)
        controller = builder.AddSystem(TeleopController(
            bundle.operator, init, config.time_step, limits=scenario.limits))
    else:
        controller = builder.AddSystem(task.make_controller(kind, init))
    controller.set_name(f"{kind}_controller")
    bundle.controller = controller
    for name in ("tcp_state", "wrench"):
        builder.Connect(station.GetOutputPort(name), controller.GetInputPort(name))
    for name in ("tcp_target", "gripper_target"):
        builder.Connect(controller.GetOutputPort(name), station.GetInputPort(name))
    task.connect_controller(builder, station, controller)
    if record_path is not None:
        if kind not in PRIOR_CONTROLLERS:
            raise ForceRFTError("episode records need a ForceRFT controller (a prior)")
        bundle.recorder = add_recorder(
            builder, station, controller, record_path,
            _record_metadata(scenario, task, init, bundle.prior, actor), config)
        bundle.detector = task.make_detector(init, (config.camera_width,
                                                    config.camera_height))
        if bundle.detector is not None:
            builder.AddNamedSystem("reward_detector", bundle.detector)
            for index in range(bundle.detector.num_input_ports()):
                port = bundle.detector.get_input_port(index)
                builder.Connect(station.GetOutputPort(port.get_name()), port)
    if add_systems is not None:
        add_systems(builder, station, controller)
    bundle.diagram = builder.Build()
    bundle.diagram.set_name(f"{task.name}_{kind}")
    return bundle


def _attach_human(station, operator) -> None:
    if hasattr(station, "watch") and hasattr(operator, "device_alive"):
        # Without the human's device nobody can take over or drive: the cell stops (issue 12).
        station.watch("the operator's device", operator.device_alive)
        station.attach_operator(operator)  # annotation, reset prompt (R20, R29)


def advance_until_done(simulator, task: Task, station, init: InitialState, on_check=None,
                       demonstrator=None) -> tuple[bool, bool, bool, bool]:
    """Advance in CHECK_PERIOD steps until success, a protective stop, a lost object (moved
    > LOST_OFFSET in the grasp and at rest for LOST_TIME: R29's within-trial reset) or the
    time limit. ``on_check(t, speed)`` runs after every check that did not end the episode
    (``speed``: the held object's); returning True ends it there. With a ``demonstrator``
    (the teleop controller's human) their annotation decides (DemonstrationReferee).
    Returns (success, stopped, lost, ended by ``on_check``)."""
    context = simulator.get_mutable_context()
    station_context = station.GetMyContextFromRoot(context)
    status_port = station.GetOutputPort("command_status")
    referee = referee_of(task, station, demonstrator)
    offset0 = task.initial_grasp_offset(init)
    at_rest_since = None
    t = 0.0
    while t < task.time_limit - 1e-9:
        t = min(t + CHECK_PERIOD, task.time_limit)
        simulator.AdvanceTo(t)
        referee.after_advance(context)
        status = status_port.Eval(station_context)
        if status[STATUS_PROTECTIVE_STOP] > 0.5:
            return False, True, False, False
        if referee.is_success(referee.task_state(context)):
            return True, False, False, False
        if getattr(referee, "called_off", bool)():  # the operator annotated a failure
            return False, False, True, False
        offset, speed = referee.grasp_offset(context)
        if offset is None:  # a real cell cannot see its grasp
            speed = np.inf
            offset = offset0
        if np.linalg.norm(offset - offset0) > LOST_OFFSET and speed < LOST_SPEED:
            at_rest_since = t if at_rest_since is None else at_rest_since
            if t - at_rest_since >= LOST_TIME - 1e-9:
                return False, False, True, False
        else:
            at_rest_since = None
        if on_check is not None and on_check(t, speed):
            return False, False, False, True
    return False, False, False, False


def run_paced(scenario, task: Task, inject=None, at: float = 0.0):
    """A paced episode of ``scenario`` from initial state 0, unrecorded, in which
    ``inject(station)`` runs once, at the first outcome check at or after ``at`` s: the
    loopback cell's fault trials (issue 12), shared by its tests and benchmark so that both
    measure the same run. Returns the (closed) station, its last command status, the stop
    time and ``{"t", "wall"}`` of the injection (empty when none ran)."""
    bundle = build_episode(scenario, 0, task=task)
    station = bundle.station
    simulator = Simulator(bundle.diagram)
    context = simulator.get_mutable_context()
    injected = {}
    try:
        station.set_initial_state(context)
        simulator.set_target_realtime_rate(1.0)
        simulator.Initialize()

        def on_check(t, speed):
            if inject is not None and not injected and t >= at - 1e-9:
                injected.update(t=t, wall=time.perf_counter())
                inject(station)
            return False

        advance_until_done(simulator, task, station, bundle.init, on_check)
        status = station.GetOutputPort("command_status").Eval(
            station.GetMyContextFromRoot(context))
        return station, status, context.get_time(), injected
    finally:
        station.close()


def run_episode(scenario, seed: int, *, task: Task | None = None, meshcat=None,
                progress=None, add_systems=None, record_path=None,
                actor: Actor | None = None, operator_device=None
                ) -> tuple[EpisodeResult, EpisodeBundle]:
    """Simulate one episode of ``scenario`` from initial state ``seed`` (R29); returns the
    result and what was built. With ``record_path`` the ForceRFT controller's decisions go
    to an MCAP episode record. ``progress(t)`` is called at every outcome check.
    ``operator_device``: an opened human device, left open (else the scenario's is opened
    and closed with the episode)."""
    bundle = build_episode(scenario, seed, task=task, meshcat=meshcat,
                           record_path=record_path, actor=actor, add_systems=add_systems,
                           operator_device=operator_device)
    station = bundle.station
    if bundle.prior is not None:
        bundle.prior.reset(seed)
    simulator = Simulator(bundle.diagram)
    context = simulator.get_mutable_context()
    try:
        return _run(simulator, context, bundle, scenario, seed, progress)
    except BaseException as error:
        # A hardware station's drivers turn faults into protective stops; anything else
        # still leaves the record readable up to here, closed with its cause (issue 12).
        if bundle.recorder is not None and not getattr(bundle.recorder, "_finished", True):
            bundle.recorder.finish(float(context.get_time()), {
                "detector_success": None, "operator_success": False, "terminal": "error",
                "details": {"error": f"{type(error).__name__}: {error}"}, "detector": {}})
        raise
    finally:
        if bundle.prior is not None:  # no decoding outlives its episode (MotionPrior.finish)
            bundle.controller.GetSubsystemByName("motion_prior").finish()
        if hasattr(station, "close"):
            station.close()
        if operator_device is None and hasattr(bundle.operator, "close_device"):
            bundle.operator.close_device()  # a keyboard's terminal back to its mode


def _run(simulator, context, bundle: EpisodeBundle, scenario, seed: int, progress):
    task, station, init = bundle.task, bundle.station, bundle.init
    station.set_initial_state(context)
    paced = getattr(station, "realtime", False)
    if paced or bundle.demonstrator is not None:
        # The real cell runs in wall-clock time (issue 12), and so does a simulation that
        # a human drives.
        simulator.set_target_realtime_rate(1.0)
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
                                                   None if progress is None else report,
                                                   bundle.demonstrator)
    wall = time.perf_counter() - wall_start
    if station.visualizer is not None:
        station.visualizer.StopRecording()
        station.visualizer.PublishRecording()
    status = status_port.Eval(station_context)
    referee = referee_of(task, station, bundle.demonstrator)
    if hasattr(referee, "final_success"):  # a real cell asks its operator (R20)
        success = referee.final_success(success, stopped)
    if bundle.recorder is not None:
        terminal = ("success" if success else "protective_stop" if stopped
                    else "reset" if lost else "timeout")
        # The operator's annotation is the task's privileged success predicate; the frozen
        # detector sees only robot observations (R20). None: the task has no detector yet.
        detector, seen = None, {}
        if bundle.detector is not None:
            detector_context = bundle.detector.GetMyContextFromRoot(context)
            detector = bool(bundle.detector.get_output_port().Eval(
                detector_context)[0] > 0.5)
            if hasattr(bundle.detector, "state"):  # what it based its verdict on
                seen = bundle.detector.state(detector_context)
        outcome = {"detector_success": detector, "operator_success": bool(success),
                   "terminal": terminal, "details": referee.task_state(context),
                   "detector": seen}
        if stopped:
            outcome["stop_cause"] = StopCause.NAMES[int(status[STATUS_STOP_CAUSE])]
        if paced:
            outcome["timing"] = timing = station.timing()
            if hasattr(bundle.recorder, "add_metadata"):
                bundle.recorder.add_metadata("timing", timing)
        bundle.recorder.finish(float(context.get_time()), outcome)
    takeovers = 0
    if bundle.operator is not None:
        takeovers = bundle.operator.takeovers(bundle.operator.GetMyContextFromRoot(context))
    result = EpisodeResult(
        task=task.name, controller=scenario.controller, seed=seed, success=success,
        duration=float(context.get_time()), protective_stop=stopped,
        stop_cause=StopCause.NAMES[int(status[STATUS_STOP_CAUSE])],
        timed_out=not (success or stopped or lost), wall_time=wall, reset_needed=lost,
        takeovers=takeovers, final_task_state=referee.task_state(context),
        initial_state=init.to_dict(),
        stop_detail=station.stop_detail() if hasattr(station, "stop_detail") else "",
        timing=station.timing() if paced else {})
    return result, bundle
