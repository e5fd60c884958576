"""One episode: station + controller in a Diagram, simulated until success, protective stop
or the time limit (R29)."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from forcerft_drake.stations.impedance import (
    STATUS_PROTECTIVE_STOP,
    STATUS_STOP_CAUSE,
    StopCause,
)
from forcerft_drake.stations.sim_station import SimStation, StationConfig
from forcerft_drake.tasks.base import InitialState, Task

CHECK_PERIOD = 0.1  # s between outcome checks (the decision period)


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
    final_task_state: dict = field(default_factory=dict)
    initial_state: dict = field(default_factory=dict)

    @property
    def real_time_factor(self) -> float:
        return self.duration / self.wall_time if self.wall_time > 0 else float("inf")

    def to_dict(self) -> dict:
        data = asdict(self)
        data["real_time_factor"] = self.real_time_factor
        return data


def build_episode(task: Task, init: InitialState, controller_kind: str,
                  config: StationConfig | None = None, meshcat=None):
    builder = DiagramBuilder()
    station = builder.AddSystem(SimStation(task, init, config, meshcat))
    controller = builder.AddSystem(task.make_controller(controller_kind, init))
    controller.set_name(f"{controller_kind}_controller")
    for name in ("tcp_state", "wrench"):
        builder.Connect(station.GetOutputPort(name), controller.GetInputPort(name))
    for name in ("tcp_target", "gripper_target"):
        builder.Connect(controller.GetOutputPort(name), station.GetInputPort(name))
    task.connect_controller(builder, station, controller)
    diagram = builder.Build()
    diagram.set_name(f"{task.name}_{controller_kind}")
    return diagram, station, controller


def run_episode(task: Task, seed: int, controller_kind: str = "expert",
                config: StationConfig | None = None, meshcat=None,
                progress=None) -> tuple[EpisodeResult, object]:
    """Simulate one episode; returns the result and the built diagram."""
    init = task.sample_initial_state(seed)
    diagram, station, _ = build_episode(task, init, controller_kind, config, meshcat)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station.set_initial_state(context)
    if station.visualizer is not None:
        station.visualizer.StartRecording()
    wall_start = time.perf_counter()
    simulator.Initialize()
    station_context = station.GetMyContextFromRoot(context)
    status_port = station.GetOutputPort("command_status")
    success = stopped = False
    t = 0.0
    while t < task.time_limit - 1e-9:
        t = min(t + CHECK_PERIOD, task.time_limit)
        simulator.AdvanceTo(t)
        task.after_advance(station, context)
        status = status_port.Eval(station_context)
        if status[STATUS_PROTECTIVE_STOP] > 0.5:
            stopped = True
            break
        if task.is_success(task.task_state(station, context)):
            success = True
            break
        if progress is not None:
            progress(t)
    wall = time.perf_counter() - wall_start
    if station.visualizer is not None:
        station.visualizer.StopRecording()
        station.visualizer.PublishRecording()
    status = status_port.Eval(station_context)
    result = EpisodeResult(
        task=task.name, controller=controller_kind, seed=seed, success=success,
        duration=float(context.get_time()), protective_stop=stopped,
        stop_cause=StopCause.NAMES[int(status[STATUS_STOP_CAUSE])],
        timed_out=not (success or stopped), wall_time=wall,
        final_task_state=task.task_state(station, context), initial_state=init.to_dict())
    return result, diagram
