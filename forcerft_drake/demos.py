"""Demonstrations recorded as a LeRobotDataset v3 (R1, R5, R30): the task's scripted expert
on the simulated station, or a human with a SpaceMouse or the keyboard (controller
``teleop``) on any station; a hardware station has only the human.

Every frame is sampled at the model timebase f_m = 30 Hz: both RGB cameras, the measured TCP
state ``observation.state`` (7), the 8 Hz low-pass wrench ``observation.wrench`` (6, R1; the
same filter the prior sees at run time) and ``action`` = the absolute TCP target + gripper
opening that the expert commands in response to that frame. Only successful episodes are
kept (R30: demonstrations show the task done). A human's demonstration is judged by the
human: their success annotation (y, button 2) ends it and keeps it, a failure annotation
(n, button 3) ends and discards it (R20's keys; episode.DemonstrationReferee); where a
simulated plant has the task's success predicate (sim, loopback) that also ends it a
success, and its verdict is recorded beside the annotation (``plant_success``). The human's
accepted command is the action, labelled as the expert's is (the teleop controller decides
at the same 10 Hz ticks).

Timing, because it decides what "the action of frame k" is: Drake publishes a periodic event
at time t before the discrete and unrestricted updates of time t are applied. The sink
therefore sees the observation at t_k together with the command of the last decision
*before* t_k; the expert's response to the observation at t_k first appears at frame k + 1.
So the action label of frame k is the command seen at frame k + 1, and the last frame of an
episode, which has no response, is dropped.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgb8U

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.systems.chunk_schedule import F_MODEL
from forcerft_drake.systems.wrench_filter import WrenchFilter

CAMERAS = {"camera_ext": "observation.images.ext", "camera_wrist": "observation.images.wrist"}
STATE_NAMES = ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]
WRENCH_NAMES = ["fx", "fy", "fz", "tx", "ty", "tz"]
DEMO_SUMMARY = "forcerft_demos.json"
ROBOT_TYPE = "fr3_sim"
ROBOT_TYPES = {"sim": ROBOT_TYPE, "loopback": "fr3_loopback", "hardware": "fr3"}
EXPERT = "expert"


def dataset_features(width: int, height: int) -> dict:
    """The LeRobotDataset feature specification of a demonstration."""
    features = {key: {"dtype": "video", "shape": (height, width, 3),
                      "names": ["height", "width", "channels"]} for key in CAMERAS.values()}
    features["observation.state"] = {"dtype": "float32", "shape": (7,), "names": STATE_NAMES}
    features["observation.wrench"] = {"dtype": "float32", "shape": (6,),
                                      "names": WRENCH_NAMES}
    features["action"] = {"dtype": "float32", "shape": (7,), "names": STATE_NAMES}
    return features


class DemoFrameSink(LeafSystem):
    """Samples the policy's observation and the expert's command at f_m (publish only).

    The frames are a sink's product, not simulation state: they live on the system, like
    Drake's own log sinks, so that megabytes of images are not copied with every context.
    """

    def __init__(self, width: int, height: int, period: float = 1.0 / F_MODEL):
        super().__init__()
        self.frames: list[dict] = []
        self._cameras = {name: self.DeclareAbstractInputPort(
            name, AbstractValue.Make(ImageRgb8U(width, height))) for name in CAMERAS}
        self._tcp_state = self.DeclareVectorInputPort("tcp_state", 7)
        self._wrench = self.DeclareVectorInputPort("wrench", 6)
        self._target = self.DeclareVectorInputPort("tcp_target", 6)
        self._gripper = self.DeclareVectorInputPort("gripper_target", 1)
        self.DeclarePeriodicPublishEvent(period, 0.0, self._sample)

    def _sample(self, context):
        frame = {key: np.array(self._cameras[name].Eval(context).data, dtype=np.uint8)
                 for name, key in CAMERAS.items()}
        frame["time"] = context.get_time()
        frame["observation.state"] = np.array(self._tcp_state.Eval(context), np.float32)
        frame["observation.wrench"] = np.array(self._wrench.Eval(context), np.float32)
        frame["command_seen"] = np.r_[self._target.Eval(context),
                                      self._gripper.Eval(context)].astype(np.float32)
        self.frames.append(frame)


def label_actions(frames: list[dict]) -> list[dict]:
    """Frames with their ``action`` (the command seen one frame later; see module doc)."""
    labelled = []
    for frame, later in zip(frames[:-1], frames[1:], strict=True):
        item = {k: v for k, v in frame.items() if k not in ("command_seen", "time")}
        item["action"] = later["command_seen"]
        labelled.append(item)
    return labelled


def demonstrator(scenario) -> str:
    """Who demonstrates in ``scenario``: ``expert`` (the task's scripted expert), or the
    human's device (``spacemouse`` | ``keyboard``) driving the teleop controller: with
    ``controller: teleop`` (``--operator``), and always on a hardware station, which has
    no scripted expert (its privileged view of the scene is the simulation's)."""
    from forcerft_drake.scenario import HUMAN_OPERATORS, TELEOP_CONTROLLER

    human = scenario.operator.kind in HUMAN_OPERATORS
    if scenario.controller == TELEOP_CONTROLLER or (human and
                                                    scenario.station.kind == "hardware"):
        return scenario.operator.kind
    if scenario.station.kind == "hardware":
        raise ForceRFTError("collect-demos: a hardware station has no scripted expert; a "
                            "human demonstrates there: --operator spacemouse or keyboard "
                            "(key operator.kind)")
    return EXPERT


def record_episode(scenario, seed: int, task=None, device=None):
    """Run one demonstration of ``scenario``'s task with the sink attached: the scripted
    expert, or the human of the teleop controller with the opened ``device``; returns
    (result, frames)."""
    from forcerft_drake.episode import run_episode
    from forcerft_drake.scenario import TELEOP_CONTROLLER, OperatorSection

    if demonstrator(scenario) == EXPERT:
        scenario = dataclasses.replace(scenario, controller=EXPERT, operator=OperatorSection())
    else:
        scenario = dataclasses.replace(scenario, controller=TELEOP_CONTROLLER)
    config = scenario.station
    sinks = []

    def attach(builder, station, controller):
        if controller.HasOutputPort("filtered_wrench"):  # the teleop controller's R1 filter
            wrench_port = controller.GetOutputPort("filtered_wrench")
        else:
            wrench = builder.AddSystem(WrenchFilter(config.time_step))
            wrench.set_name("wrench_filter")
            builder.Connect(station.GetOutputPort("wrench"), wrench.get_input_port())
            wrench_port = wrench.get_output_port()
        sink = builder.AddSystem(DemoFrameSink(config.camera_width, config.camera_height))
        sink.set_name("demo_frame_sink")
        for name in CAMERAS:
            builder.Connect(station.GetOutputPort(name), sink.GetInputPort(name))
        builder.Connect(station.GetOutputPort("tcp_state"), sink.GetInputPort("tcp_state"))
        builder.Connect(wrench_port, sink.GetInputPort("wrench"))
        for name in ("tcp_target", "gripper_target"):
            builder.Connect(controller.GetOutputPort(name), sink.GetInputPort(name))
        sinks.append(sink)

    result, _ = run_episode(scenario, seed, task=task, add_systems=attach,
                            operator_device=device)
    return result, label_actions(sinks[0].frames)


def plant_verdict(task, result) -> bool | None:
    """The task's success predicate on the episode's final privileged state (sim,
    loopback); None on a real cell, which has none."""
    if not result.final_task_state:
        return None
    try:
        return bool(task.is_success(result.final_task_state))
    except (KeyError, TypeError, ValueError):
        return None


@dataclass
class DemoCollection:
    task: str
    instruction: str
    episodes_wanted: int
    seeds_kept: list[int] = field(default_factory=list)
    seeds_failed: list[int] = field(default_factory=list)
    demonstrator: str = EXPERT
    plant_success: dict = field(default_factory=dict)  # seed kept -> predicate (human demos)
    frames: int = 0
    wall_time: float = 0.0

    @property
    def attempts(self) -> int:
        return len(self.seeds_kept) + len(self.seeds_failed)


def collect_demos(scenario, episodes: int, out: Path, first_seed: int = 0,
                  max_attempts: int | None = None, progress=None,
                  fixture_error: float | None = None) -> DemoCollection:
    """Record ``episodes`` successful demonstrations of ``scenario``'s task on its station
    (seeds first_seed, first_seed + 1, ...) into a new LeRobotDataset at ``out``: the
    scripted expert's, or a human's (``demonstrator``), whose device is opened once, before
    anything is written, for all the episodes.

    ``fixture_error`` (m, 1 sigma per axis) replaces the insertion expert's fixture
    perception error (issue 2: 2.5 mm) for the demonstrator only: the scenes of each seed
    stay the same, and evaluations keep the task's own error (docs/prior.md)."""
    from forcerft_drake.tasks import make_task

    task = make_task(scenario.task)
    who = demonstrator(scenario)
    if fixture_error is not None and who != EXPERT:
        raise ForceRFTError("--fixture-error: only the scripted expert perceives a fixture, "
                            f"not a human ({who})")
    if fixture_error is not None:
        if not hasattr(task, "fixture_error"):
            raise ForceRFTError(f"--fixture-error: {task.name}'s expert perceives no fixture")
        if not 0 <= fixture_error <= 0.006:
            raise ForceRFTError(f"--fixture-error: must be in [0, 0.006] m, got {fixture_error}")
        task.fixture_error = float(fixture_error)
    config = scenario.station
    if not config.cameras:
        raise ForceRFTError("demonstrations need the cameras (station.cameras: true)")
    if episodes < 1:
        raise ForceRFTError("--episodes must be at least 1")
    max_attempts = max_attempts or 3 * episodes
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ForceRFTError(f"output directory {out} already exists and is not empty")
    device = None
    if who != EXPERT:
        from forcerft_drake.episode import check_station_devices, open_operator_device

        check_station_devices(scenario)  # a wrong address: one line, nothing written
        device = open_operator_device(scenario.operator)
    try:
        return _collect(scenario, task, who, device, episodes, out, first_seed, max_attempts,
                        progress)
    finally:
        if device is not None and hasattr(device, "close"):
            device.close()


def _collect(scenario, task, who, device, episodes, out, first_seed, max_attempts, progress):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    config = scenario.station
    if out.exists():
        out.rmdir()  # lerobot creates the root itself and refuses an existing one
    summary = DemoCollection(task.name, task.instruction, episodes, demonstrator=who)
    start = time.perf_counter()
    station = "loopback" if config.loopback else config.kind
    dataset = LeRobotDataset.create(
        f"forcerft/{task.name}_demos", fps=round(F_MODEL), root=out,
        robot_type=ROBOT_TYPES[station],
        features=dataset_features(config.camera_width, config.camera_height),
        use_videos=True, video_backend="pyav")
    try:
        seed = first_seed
        while len(summary.seeds_kept) < episodes:
            if summary.attempts >= max_attempts:
                raise ForceRFTError(
                    f"only {len(summary.seeds_kept)} of {episodes} demonstrations succeeded "
                    f"in {max_attempts} attempts")
            result, frames = record_episode(scenario, seed, task, device)
            if result.success and frames:
                for frame in frames:
                    dataset.add_frame({**frame, "task": task.instruction})
                # A process pool forked from this multi-threaded process can deadlock.
                dataset.save_episode(parallel_encoding=False)
                summary.seeds_kept.append(seed)
                summary.frames += len(frames)
                if who != EXPERT:
                    summary.plant_success[str(seed)] = plant_verdict(task, result)
            else:
                summary.seeds_failed.append(seed)
            if progress is not None:
                progress(summary, result)
            seed += 1
    except BaseException:
        dataset.finalize()
        shutil.rmtree(out, ignore_errors=True)  # a partial dataset must not look complete
        raise
    dataset.finalize()
    summary.wall_time = time.perf_counter() - start
    record = {**summary.__dict__, "attempts": summary.attempts,
              "fixture_error": getattr(task, "fixture_error", None) if who == EXPERT else None,
              "station": {"kind": station, "time_step": config.time_step,
                          "camera_width": config.camera_width,
                          "camera_height": config.camera_height}}
    (out / DEMO_SUMMARY).write_text(json.dumps(record, indent=2))
    return summary
