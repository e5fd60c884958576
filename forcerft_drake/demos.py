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

A collection is resumable and loses nothing it saved: each kept episode is saved and the
dataset finalized before the next begins (lerobot's ``LeRobotDataset.resume`` reopens it),
and ``forcerft_demos.json`` records the progress atomically after every episode, because a
human's demonstrations on a real cell cannot be recorded again for free.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import shutil
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgb8U

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.hardware import realtime
from forcerft_drake.outputs import write_atomic
from forcerft_drake.systems.chunk_schedule import F_MODEL
from forcerft_drake.systems.wrench_filter import WrenchFilter
from forcerft_drake.tasks.wiping import INK_REGION

CAMERAS = {"camera_ext": "observation.images.ext", "camera_wrist": "observation.images.wrist"}
STATE_NAMES = ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]
WRENCH_NAMES = ["fx", "fy", "fz", "tx", "ty", "tz"]
DEMO_SUMMARY = "forcerft_demos.json"
# Per frame: 1.0, or 0.0 where the demonstrator injected noise on purpose (its command then
# is no label: ScriptedController.imitable); SFT starts no chunk there (prior.demo_data).
# Not an observation.* or action* key, so lerobot's own policies do not take it as an input.
IMITABLE = "imitable"
ROBOT_TYPE = "fr3_sim"
ROBOT_TYPES = {"sim": ROBOT_TYPE, "loopback": "fr3_loopback", "hardware": "fr3"}
EXPERT = "expert"
DEFAULT_EPISODES = 50


def dataset_features(width: int, height: int) -> dict:
    """The LeRobotDataset feature specification of a demonstration."""
    features = {key: {"dtype": "video", "shape": (height, width, 3),
                      "names": ["height", "width", "channels"]} for key in CAMERAS.values()}
    features["observation.state"] = {"dtype": "float32", "shape": (7,), "names": STATE_NAMES}
    features["observation.wrench"] = {"dtype": "float32", "shape": (6,),
                                      "names": WRENCH_NAMES}
    features["action"] = {"dtype": "float32", "shape": (7,), "names": STATE_NAMES}
    features[IMITABLE] = {"dtype": "float32", "shape": (1,), "names": [IMITABLE]}
    return features


class DemoFrameSink(LeafSystem):
    """Samples the policy's observation and the expert's command at f_m (publish only).

    The frames are a sink's product, not simulation state: they live on the system, like
    Drake's own log sinks, so that megabytes of images are not copied with every context.
    """

    def __init__(self, width: int, height: int, period: float = 1.0 / F_MODEL,
                 imitable: bool = False):
        super().__init__()
        self.frames: list[dict] = []
        self._cameras = {name: self.DeclareAbstractInputPort(
            name, AbstractValue.Make(ImageRgb8U(width, height))) for name in CAMERAS}
        self._tcp_state = self.DeclareVectorInputPort("tcp_state", 7)
        self._wrench = self.DeclareVectorInputPort("wrench", 6)
        self._target = self.DeclareVectorInputPort("tcp_target", 6)
        self._gripper = self.DeclareVectorInputPort("gripper_target", 1)
        # The demonstrator's ``imitable`` output, where it has one (a human's has not:
        # every command of theirs is a label).
        self._imitable = self.DeclareVectorInputPort(IMITABLE, 1) if imitable else None
        self.DeclarePeriodicPublishEvent(period, 0.0, self._sample)

    def _sample(self, context):
        frame = {key: np.array(self._cameras[name].Eval(context).data, dtype=np.uint8)
                 for name, key in CAMERAS.items()}
        frame["time"] = context.get_time()
        frame["observation.state"] = np.array(self._tcp_state.Eval(context), np.float32)
        frame["observation.wrench"] = np.array(self._wrench.Eval(context), np.float32)
        frame["command_seen"] = np.r_[self._target.Eval(context),
                                      self._gripper.Eval(context)].astype(np.float32)
        frame["imitable_seen"] = np.array(
            self._imitable.Eval(context) if self._imitable is not None else [1.0], np.float32)
        self.frames.append(frame)


def label_actions(frames: list[dict]) -> list[dict]:
    """Frames with their ``action`` (the command seen one frame later; see module doc) and
    whether that command is ``imitable``."""
    labelled = []
    for frame, later in zip(frames[:-1], frames[1:], strict=True):
        item = {k: v for k, v in frame.items()
                if k not in ("command_seen", "imitable_seen", "time")}
        item["action"] = later["command_seen"]
        item[IMITABLE] = later["imitable_seen"]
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
        imitable = controller.HasOutputPort(IMITABLE)
        sink = builder.AddSystem(DemoFrameSink(config.camera_width, config.camera_height,
                                               imitable=imitable))
        sink.set_name("demo_frame_sink")
        if imitable:
            builder.Connect(controller.GetOutputPort(IMITABLE), sink.GetInputPort(IMITABLE))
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
    """A collection's progress, as ``forcerft_demos.json`` records it after every episode."""

    task: str
    instruction: str
    episodes_wanted: int
    seeds_kept: list[int] = field(default_factory=list)
    seeds_failed: list[int] = field(default_factory=list)
    demonstrator: str = EXPERT
    plant_success: dict = field(default_factory=dict)  # seed kept -> predicate (human demos)
    frames: int = 0
    wall_time: float = 0.0
    first_seed: int = 0
    fixture_error: float | None = None
    station: dict = field(default_factory=dict)
    # Where the plug expert turns (scenario key expert.turn_at); None for a human or a task
    # whose expert does not turn.
    turn_at: str | None = None
    skip_turn: float | None = None  # expert.skip_turn, likewise
    frames_not_imitable: int = 0  # of ``frames``, labelled 0 in the ``imitable`` column
    stroke_order: str | None = None  # expert.stroke_order: the wiping expert's, likewise
    recover_height: float | None = None  # expert.recover_height: the insertion experts'
    miss: float | None = None  # expert.miss, likewise
    miss_radius: float | None = None  # expert.miss_radius, likewise
    # scene.ink_region: the wiping scenes' (any demonstrator's); None for the other tasks.
    ink_region: list[float] | None = None
    between_strokes: str | None = None  # expert.between_strokes: the wiping expert's
    finish: str | None = None  # expert.finish: the wiping expert's, likewise
    wipe: str | None = None  # expert.wipe, likewise
    sweep_start: str | None = None  # expert.sweep_start, likewise
    already_complete: bool = False  # a --resume that found nothing to do (not recorded)

    @property
    def attempts(self) -> int:
        return len(self.seeds_kept) + len(self.seeds_failed)

    @property
    def next_seed(self) -> int:
        return self.first_seed + self.attempts

    @property
    def complete(self) -> bool:
        return len(self.seeds_kept) >= self.episodes_wanted

    def record(self) -> dict:
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                  if f.name != "already_complete"}
        return {**fields, "attempts": self.attempts, "next_seed": self.next_seed,
                "complete": self.complete}

    def save(self, out: Path) -> None:
        # Atomic: a collection killed at any instant leaves the previous or the new progress.
        write_atomic(Path(out) / DEMO_SUMMARY, json.dumps(self.record(), indent=2))


def _ink_region(task) -> list[float] | None:
    region = getattr(task, "ink_region", None)
    return None if region is None else [float(v) for v in region]


def _station_record(config) -> dict:
    station = "loopback" if config.loopback else config.kind
    return {"kind": station, "time_step": config.time_step,
            "camera_width": config.camera_width, "camera_height": config.camera_height}


def collect_demos(scenario, episodes: int | None, out: Path, first_seed: int | None = None,
                  max_attempts: int | None = None, progress=None,
                  fixture_error: float | None = None, resume: bool = False,
                  jobs: int = 1) -> DemoCollection:
    """Record ``episodes`` successful demonstrations of ``scenario``'s task on its station
    (seeds first_seed, first_seed + 1, ...; default 50 from seed 0) into a new
    LeRobotDataset at ``out``: the scripted expert's, or a human's (``demonstrator``), whose
    device is opened once, before anything is written, for all the episodes.

    Every kept episode is saved and the dataset finalized before the next one starts, and
    ``forcerft_demos.json`` records the progress after every episode, so an interrupted
    collection leaves a consistent dataset of the episodes completed so far. ``resume``
    continues such a collection from its next seed: same task, station, demonstrator and
    fixture error; ``episodes`` (default the recorded number) may raise the target.

    ``fixture_error`` (m, 1 sigma per axis) replaces the insertion expert's fixture
    perception error (issue 2: 2.5 mm) for the demonstrator only: the scenes of each seed
    stay the same, and evaluations keep the task's own error (docs/prior.md).

    ``jobs`` > 1 runs the scripted expert's episodes in that many worker processes, on the
    seeds in order; they are kept, saved and recorded in seed order, so the dataset and its
    progress are those of one process (a simulated episode does not depend on the process
    that runs it). A human demonstrates one episode at a time."""
    from forcerft_drake.scenario import scenario_task

    task = scenario_task(scenario)
    who = demonstrator(scenario)
    task_fixture_error = getattr(task, "fixture_error", None) if who == EXPERT else None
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
    if episodes is not None and episodes < 1:
        raise ForceRFTError("--episodes must be at least 1")
    if jobs < 1:
        raise ForceRFTError("--jobs must be at least 1")
    if jobs > 1 and who != EXPERT:
        raise ForceRFTError(f"--jobs: a human ({who}) demonstrates one episode at a time")
    out = Path(out)
    wanted = DemoCollection(
        task.name, task.instruction, episodes or DEFAULT_EPISODES, demonstrator=who,
        first_seed=0 if first_seed is None else first_seed,
        fixture_error=getattr(task, "fixture_error", None) if who == EXPERT else None,
        station=_station_record(config),
        turn_at=getattr(task, "turn_at", None) if who == EXPERT else None,
        skip_turn=getattr(task, "skip_turn", None) if who == EXPERT else None,
        stroke_order=getattr(task, "stroke_order", None) if who == EXPERT else None,
        between_strokes=getattr(task, "between_strokes", None) if who == EXPERT else None,
        finish=getattr(task, "finish", None) if who == EXPERT else None,
        wipe=getattr(task, "wipe", None) if who == EXPERT else None,
        sweep_start=getattr(task, "sweep_start", None) if who == EXPERT else None,
        recover_height=getattr(task, "recover_height", None) if who == EXPERT else None,
        miss=getattr(task, "miss", None) if who == EXPERT else None,
        miss_radius=getattr(task, "miss_radius", None) if who == EXPERT else None,
        ink_region=_ink_region(task))
    if resume:
        summary = _resumable(out, wanted, episodes, first_seed, task_fixture_error)
        if summary.already_complete:
            return summary
    else:
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            hint = (" (use --resume to continue an interrupted collection)"
                    if (out / DEMO_SUMMARY).is_file() else "")
            raise ForceRFTError(f"output directory {out} already exists and is not empty{hint}")
        summary = wanted
    max_attempts = max_attempts or 3 * summary.episodes_wanted
    device = None
    if who != EXPERT:
        from forcerft_drake.episode import check_station_devices, open_operator_device

        check_station_devices(scenario)  # a wrong address: one line, nothing written
        device = open_operator_device(scenario.operator)
    try:
        episodes = (_episodes_here(scenario, task, summary, device) if jobs == 1 else
                    _episodes_in_workers(scenario, task, summary, max_attempts, jobs))
        return _collect(task, summary, episodes, out, max_attempts, progress)
    finally:
        if device is not None and hasattr(device, "close"):
            device.close()


def _resumable(out: Path, wanted: DemoCollection, episodes: int | None,
               first_seed: int | None, task_fixture_error: float | None) -> DemoCollection:
    """The recorded progress of ``out``, after the checks that make continuing it give the
    dataset one uninterrupted collection would have given; each failure is one line and
    changes nothing. A complete one comes back ``already_complete``, unchecked: nothing
    will be added to it."""
    path = out / DEMO_SUMMARY
    if not path.is_file():
        raise ForceRFTError(f"{out}: nothing to resume (no {DEMO_SUMMARY})")
    try:
        saved = json.loads(path.read_text())
        kept, failed = list(saved["seeds_kept"]), list(saved["seeds_failed"])
        # Older files, written only at the end of a whole run, lack the keys that were
        # then always the same: seeds from first_seed, the simulated station, the expert
        # with the task's own fixture error.
        recorded_first = saved.get("first_seed", min(kept + failed, default=0))
        summary = DemoCollection(
            saved["task"], saved["instruction"], int(saved["episodes_wanted"]), kept, failed,
            saved.get("demonstrator", EXPERT), dict(saved.get("plant_success", {})),
            int(saved.get("frames", 0)), float(saved.get("wall_time", 0.0)), recorded_first,
            saved.get("fixture_error", task_fixture_error),
            {"kind": "sim", **saved["station"]},
            # Before the key existed, every plug expert turned over the socket.
            saved.get("turn_at", wanted.turn_at and "hover"),
            saved.get("skip_turn", None if wanted.skip_turn is None else 0.0),
            int(saved.get("frames_not_imitable", 0)),
            # Before the key existed, the wiping expert took the strokes as listed.
            saved.get("stroke_order", wanted.stroke_order and "listed"),
            # Before the key existed, the plug expert lifted 3 mm (insertion.LIFT); before
            # the ring expert could miss, its recover_height was recorded as null.
            saved.get("recover_height") if wanted.recover_height is None
            or saved.get("recover_height") is not None else 0.003,
            # Before the keys existed, no expert missed on purpose.
            miss=saved.get("miss", None if wanted.miss is None else 0.0),
            miss_radius=saved.get("miss_radius", wanted.miss_radius),
            # Before the key existed, every wiping scene had the default region.
            ink_region=saved.get("ink_region", None if wanted.ink_region is None
                                 else list(INK_REGION)),
            # Before the key existed, the wiping expert lifted between strokes.
            between_strokes=saved.get("between_strokes", wanted.between_strokes and "lift"),
            # Before the key existed, the wiping expert lifted where its last pass ended.
            finish=saved.get("finish", wanted.finish and "in_place"),
            # Before the key existed, the wiping expert wiped stroke by stroke.
            wipe=saved.get("wipe", wanted.wipe and "strokes"),
            # Before the key existed, the sweeping expert started from the nearer corner.
            sweep_start=saved.get("sweep_start", wanted.sweep_start and "nearest"))
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise ForceRFTError(f"{path}: not a collect-demos progress file ({error})") from None
    if episodes is not None:
        summary.episodes_wanted = episodes
    if summary.complete:
        summary.already_complete = True
        return summary
    for name, attribute in (("task", "task"), ("demonstrator", "demonstrator"),
                            ("fixture error", "fixture_error"),
                            ("expert.turn_at", "turn_at"),
                            ("expert.skip_turn", "skip_turn"),
                            ("expert.stroke_order", "stroke_order"),
                            ("expert.between_strokes", "between_strokes"),
                            ("expert.finish", "finish"), ("expert.wipe", "wipe"),
                            ("expert.sweep_start", "sweep_start"),
                            ("expert.recover_height", "recover_height"),
                            ("expert.miss", "miss"), ("expert.miss_radius", "miss_radius"),
                            ("scene.ink_region", "ink_region")):
        then, now = getattr(summary, attribute), getattr(wanted, attribute)
        if then != now:
            raise ForceRFTError(f"--resume: {out} was collected with {name} {then}, "
                                f"not {now}; nothing changed")
    for key, now in wanted.station.items():
        if summary.station.get(key) != now:
            raise ForceRFTError(f"--resume: {out} was collected with station {key} "
                                f"{summary.station.get(key)}, not {now}; nothing changed")
    if first_seed is not None and first_seed != summary.first_seed:
        raise ForceRFTError(f"--resume: {out} was collected from first seed "
                            f"{summary.first_seed}, not {first_seed}; nothing changed")
    total = saved_episodes(out)
    if total != len(summary.seeds_kept):
        # Only a kill during the second of a save gets here (signals wait for it).
        raise ForceRFTError(f"--resume: {out} holds {total} episodes but {DEMO_SUMMARY} "
                            f"records {len(summary.seeds_kept)}; nothing changed")
    return summary


def saved_episodes(out: Path) -> int:
    try:
        return int(json.loads((out / "meta" / "info.json").read_text())["total_episodes"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0


@contextlib.contextmanager
def signals_held():
    """Ctrl-C, a closed terminal (SIGHUP) or a kill (SIGTERM) during a save take effect
    after it: lerobot's save is not atomic, and half of one would break the dataset."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {}
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        number = getattr(signal, name, None)
        if number is not None and signal.getsignal(number) is not None:
            previous[number] = signal.signal(number, lambda sig, frame: caught.append(sig))
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
        if caught:
            signal.raise_signal(caught[0])


def _clear_empty_collection(out: Path) -> None:
    """Remove ``out``, empty or a collection without a kept episode; lerobot creates the
    root itself and refuses an existing one."""
    ours = {"meta", "data", "videos", "images", DEMO_SUMMARY}
    strangers = [p.name for p in out.iterdir()
                 if p.name not in ours and not p.name.startswith(f".{DEMO_SUMMARY}.")]
    if strangers:
        raise ForceRFTError(f"{out} holds {strangers[0]}, which collect-demos did not write; "
                            "nothing changed")
    shutil.rmtree(out)


def _episodes_here(scenario, task, summary, device):
    """(seed, result, frames) of the collection's next seeds, run in this process."""
    while True:
        seed = summary.next_seed
        yield (seed, *record_episode(scenario, seed, task, device))


def expert_episode(scenario, seed: int, fixture_error: float | None):
    """A worker process's scripted demonstration: (result, frames) of ``seed``."""
    from forcerft_drake.scenario import scenario_task

    task = scenario_task(scenario)
    if fixture_error is not None:
        task.fixture_error = fixture_error
    return record_episode(scenario, seed, task)


def worker_pool(jobs: int):
    """The demonstrations' worker processes. Spawned, not forked: this process has
    lerobot's and torch's threads by now, and a fork copies their locks held."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"))


def _episodes_in_workers(scenario, task, summary, max_attempts, jobs):
    """(seed, result, frames) of the collection's next seeds in seed order, up to ``jobs``
    of them running at once: never more than the demonstrations still wanted, so a
    collection whose expert succeeds runs no episode it then throws away."""
    from collections import deque

    fixture_error = getattr(task, "fixture_error", None)
    pool, pending, seed = worker_pool(jobs), deque(), summary.next_seed
    finished = False
    try:
        while True:
            wanted = summary.episodes_wanted - len(summary.seeds_kept)
            while (len(pending) < min(jobs, wanted)
                   and seed - summary.first_seed < max_attempts):
                pending.append((seed, pool.submit(expert_episode, scenario, seed,
                                                  fixture_error)))
                seed += 1
            if not pending:
                finished = True
                return
            next_seed, future = pending.popleft()
            yield (next_seed, *future.result())
    finally:
        end_pool(pool, wait=finished)


def end_pool(pool, wait: bool) -> None:
    """Shuts the demonstrations' pool down. Not ``wait``: interrupted, or the consumer
    done (the generator closed at its yield, also after the last wanted episode) with
    episodes perhaps still running, whose results are not wanted, so their processes are
    ended, not awaited."""
    # Taken before the shutdown: ProcessPoolExecutor.shutdown sets _processes to None.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=wait, cancel_futures=True)
    if not wait:
        for process in processes:
            process.terminate()


def _collect(task, summary, episodes, out, max_attempts, progress):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    repo_id = f"forcerft/{task.name}_demos"
    start = time.perf_counter()
    dataset = None  # lerobot's writer: open from create to the first save, and during a save
    if not summary.seeds_kept:
        if out.exists():
            _clear_empty_collection(out)  # one begun by an interrupted run: nothing to keep
        dataset = LeRobotDataset.create(
            repo_id, fps=round(F_MODEL), root=out,
            robot_type=ROBOT_TYPES[summary.station["kind"]],
            features=dataset_features(summary.station["camera_width"],
                                      summary.station["camera_height"]),
            use_videos=True, video_backend="pyav")
    else:
        # Staged frames of an episode whose save never ran would be encoded into the next.
        shutil.rmtree(out / "images", ignore_errors=True)
    previous_wall = summary.wall_time
    summary.save(out)
    try:
        while not summary.complete:
            if summary.attempts >= max_attempts:
                raise ForceRFTError(
                    f"only {len(summary.seeds_kept)} of {summary.episodes_wanted} "
                    f"demonstrations succeeded in {max_attempts} attempts (kept in {out}; "
                    "--resume with a larger --max-attempts continues)")
            seed, result, frames = next(episodes)
            if result.success and frames:
                with signals_held():
                    if dataset is None:
                        dataset = LeRobotDataset.resume(repo_id, root=out,
                                                        video_backend="pyav")
                    for frame in frames:
                        if IMITABLE not in dataset.features:  # resumed, begun before it
                            frame = {k: v for k, v in frame.items() if k != IMITABLE}
                        dataset.add_frame({**frame, "task": task.instruction})
                    # libsvtav1 (lerobot's AV1 encoder, through pyav) raises the calling
                    # thread to SCHED_FIFO 99 where it may (root): every later episode would
                    # run real-time and hold a core, so the policy is restored.
                    scheduling = realtime.current()
                    try:
                        # A process pool forked from this multi-threaded process can deadlock.
                        dataset.save_episode(parallel_encoding=False)
                        # Finalized after every episode, the dataset on disk is whole
                        # between episodes, whatever ends the process.
                        dataset.finalize()
                    finally:
                        realtime.restore(scheduling)
                    dataset = None
                    summary.seeds_kept.append(seed)
                    summary.frames += len(frames)
                    summary.frames_not_imitable += sum(
                        1 for frame in frames if frame[IMITABLE][0] < 0.5)
                    if summary.demonstrator != EXPERT:
                        summary.plant_success[str(seed)] = plant_verdict(task, result)
                    summary.wall_time = previous_wall + time.perf_counter() - start
                    summary.save(out)
            else:
                summary.seeds_failed.append(seed)
                summary.wall_time = previous_wall + time.perf_counter() - start
                summary.save(out)
            if progress is not None:
                progress(summary, result)
    finally:
        episodes.close()
        if dataset is not None:
            dataset.finalize()
    return summary
