"""The scripted operator's corrections of a prior, recorded as demonstrations (issue 10).

A prior trained on the expert's demonstrations fails from states the expert never visits:
the plug prior arrives at the socket still descending and turned, where every demonstration
paused and turned first (docs/prior.md, session 22). Those states are the prior's own, so
only a demonstrator that acts *from them* can show what to do there. The task's scripted
corrective operator (R30's, privileged, the online runs' stand-in for the human) is such a
demonstrator: it takes over from the prior on its takeover criteria, lifts, centres, turns
and descends, and hands back once the object is inside.

``collect_corrections`` runs the prior with that operator behind the HumanArbiter on
``runs`` seeds, and appends every takeover segment as one more episode to a copy of the
expert's demonstrations: human-gated DAgger (Kelly et al., HG-DAgger, 2019), with the
aggregate trained by ``forcerft train-prior`` with R7's recipe unchanged. A segment's frames
are labelled as a demonstration's are (demos.py: the action of frame k is the command seen
at frame k + 1), and only frames whose own and next command both come from the operator are
kept: the prior's commands never become labels. The operator's corrections are R24's human
corrections; using them for the prior is a deviation from the paper (its prior sees only
the 50 demonstrations, R7), labelled so in docs/prior.md.

Resumable like collect-demos: each run's segments are saved and the dataset finalized
before the next run, and ``forcerft_corrections.json`` records the progress atomically.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from forcerft_drake.demos import (
    CAMERAS,
    DEMO_SUMMARY,
    IMITABLE,
    DemoFrameSink,
    saved_episodes,
    signals_held,
)
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.hardware import realtime
from forcerft_drake.outputs import write_atomic

CORRECTIONS_SUMMARY = "forcerft_corrections.json"
MIN_SEGMENT_FRAMES = 15  # 0.5 s: shorter takeovers show no correction worth a chunk
DEFAULT_RUNS = 30
DEFAULT_FIRST_SEED = 100  # outside the demonstrations' (0+) and the evaluations' (1000+)


class CorrectionFrameSink(DemoFrameSink):
    """A DemoFrameSink that also samples the HumanArbiter's ``arbiter`` output (mode,
    segment): which frames the operator commands."""

    def __init__(self, width: int, height: int):
        super().__init__(width, height)
        self._arbiter = self.DeclareVectorInputPort("arbiter", 2)

    def _sample(self, context):
        super()._sample(context)
        mode, segment = self._arbiter.Eval(context)
        self.frames[-1]["human"] = bool(mode > 0.5)
        self.frames[-1]["segment"] = int(round(segment))


def correction_segments(frames: list[dict], min_frames: int = MIN_SEGMENT_FRAMES
                        ) -> list[list[dict]]:
    """The operator's takeover segments of ``frames`` as labelled episodes: frame k is kept
    with the action seen at k + 1 when the operator commands both, within one arbiter
    segment; segments shorter than ``min_frames`` are dropped."""
    segments: dict[int, list[dict]] = {}
    for frame, later in zip(frames[:-1], frames[1:], strict=True):
        if not (frame["human"] and later["human"] and frame["segment"] == later["segment"]):
            continue
        item = {k: v for k, v in frame.items()
                if k not in ("command_seen", "imitable_seen", "time", "human", "segment")}
        item["action"] = later["command_seen"]
        item[IMITABLE] = np.ones(1, np.float32)  # an operator's command is a label
        segments.setdefault(frame["segment"], []).append(item)
    return [seg for _, seg in sorted(segments.items()) if len(seg) >= min_frames]


def record_corrections(scenario, seed: int, task=None):
    """One episode of ``scenario``'s prior with the task's scripted operator; returns
    (result, the operator's labelled segments)."""
    from forcerft_drake.episode import run_episode

    scenario = dataclasses.replace(
        scenario, operator=dataclasses.replace(scenario.operator, kind="scripted"))
    config = scenario.station
    sinks = []

    def attach(builder, station, controller):
        sink = builder.AddNamedSystem("correction_frame_sink", CorrectionFrameSink(
            config.camera_width, config.camera_height))
        for name in CAMERAS:
            builder.Connect(station.GetOutputPort(name), sink.GetInputPort(name))
        builder.Connect(station.GetOutputPort("tcp_state"), sink.GetInputPort("tcp_state"))
        # R1's filtered wrench, the one the prior and a demonstration see.
        builder.Connect(controller.GetOutputPort("filtered_wrench"),
                        sink.GetInputPort("wrench"))
        for name in ("tcp_target", "gripper_target", "arbiter"):
            builder.Connect(controller.GetOutputPort(name), sink.GetInputPort(name))
        sinks.append(sink)

    result, _ = run_episode(scenario, seed, task=task, add_systems=attach)
    return result, correction_segments(sinks[0].frames)


@dataclass
class CorrectionCollection:
    """A collection's progress, as ``forcerft_corrections.json`` records it after every run."""

    task: str
    prior: str
    prior_sha256: str
    demos: str
    demo_episodes: int
    runs_wanted: int
    first_seed: int
    segments: dict = field(default_factory=dict)  # seed run -> segments kept
    frames: int = 0
    assisted_successes: int = 0  # runs that ended a success, takeovers included
    wall_time: float = 0.0

    @property
    def runs(self) -> int:
        return len(self.segments)

    @property
    def next_seed(self) -> int:
        return self.first_seed + self.runs

    @property
    def complete(self) -> bool:
        return self.runs >= self.runs_wanted

    @property
    def episodes(self) -> int:
        return self.demo_episodes + sum(self.segments.values())

    def save(self, out: Path) -> None:
        record = {**dataclasses.asdict(self), "runs": self.runs, "next_seed": self.next_seed,
                  "complete": self.complete, "episodes": self.episodes}
        write_atomic(Path(out) / CORRECTIONS_SUMMARY, json.dumps(record, indent=2))


def _check_scenario(scenario, task) -> None:
    from forcerft_drake.scenario import PRIOR_CONTROLLERS

    if scenario.controller not in PRIOR_CONTROLLERS:
        raise ForceRFTError(f"collect-corrections: the corrected controller must be a prior "
                            f"({' | '.join(PRIOR_CONTROLLERS)}), not {scenario.controller}")
    if scenario.station.kind != "sim" or scenario.station.loopback:
        raise ForceRFTError("collect-corrections: the scripted operator sees the simulated "
                            "plant's privileged state: station.kind must be sim")
    if task.make_operator(task.sample_initial_state(0)) is None:
        raise ForceRFTError(f"collect-corrections: task {task.name} has no scripted operator")


def _check_demos(demos: Path, task, scenario) -> int:
    """The number of episodes of the expert's dataset ``demos``, after checking it is one
    of ``task`` at the scenario's camera size."""
    summary = demos / DEMO_SUMMARY
    if not summary.is_file():
        raise ForceRFTError(f"--demos: {demos} is not a collect-demos dataset (no "
                            f"{DEMO_SUMMARY})")
    try:
        recorded = json.loads(summary.read_text())
        info = json.loads((demos / "meta" / "info.json").read_text())
        shape = info["features"]["observation.images.ext"]["shape"]
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise ForceRFTError(f"--demos: {demos} is not a readable dataset ({error})") from None
    if recorded.get("task") != task.name:
        raise ForceRFTError(f"--demos: {demos} demonstrates {recorded.get('task')}, not "
                            f"{task.name}")
    config = scenario.station
    if list(shape[:2]) != [config.camera_height, config.camera_width]:
        raise ForceRFTError(f"--demos: {demos} has {shape[1]}x{shape[0]} px images, the "
                            f"station {config.camera_width}x{config.camera_height}")
    episodes = saved_episodes(demos)
    if episodes < 1:
        raise ForceRFTError(f"--demos: {demos} holds no episode")
    return episodes


def collect_corrections(scenario, demos: Path | None, out: Path, runs: int | None = None,
                        first_seed: int | None = None, resume: bool = False,
                        progress=None) -> CorrectionCollection:
    """Run ``scenario``'s prior with the task's scripted operator on ``runs`` seeds (default
    30 from seed 100) and write, at ``out``, the expert's demonstrations ``demos`` followed
    by every takeover segment as an episode (module doc). ``resume`` continues an
    interrupted collection at ``out``; ``runs`` may then raise its target."""
    from forcerft_drake.episode import load_checked_prior
    from forcerft_drake.outputs import content_hash
    from forcerft_drake.scenario import scenario_task

    task = scenario_task(scenario)
    _check_scenario(scenario, task)
    if runs is not None and runs < 1:
        raise ForceRFTError("--runs must be at least 1")
    out = Path(out)
    if demos is None and not resume:
        raise ForceRFTError("collect-corrections: --demos (the expert's demonstrations) is "
                            "needed to start a collection")
    prior = load_checked_prior(task, scenario.controller, scenario.station,
                               scenario.prior.checkpoint, scenario.prior.server,
                               scenario.prior.noise_scale)
    prior_sha = content_hash(prior.checkpoint)
    if resume:
        summary = _resumable(out, prior_sha, runs, first_seed)
    else:
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            hint = (" (use --resume to continue an interrupted collection)"
                    if (out / CORRECTIONS_SUMMARY).is_file() else "")
            raise ForceRFTError(f"output directory {out} already exists and is not empty{hint}")
        demos = Path(demos)
        episodes = _check_demos(demos, task, scenario)
        summary = CorrectionCollection(
            task.name, str(prior.checkpoint), prior_sha, str(demos.resolve()), episodes,
            runs or DEFAULT_RUNS, DEFAULT_FIRST_SEED if first_seed is None else first_seed)
        _copy_demos(demos, out)
        summary.save(out)
    return _collect(scenario, task, summary, out, progress)


def _copy_demos(demos: Path, out: Path) -> None:
    """``demos`` copied to ``out`` through a sibling, so that ``out`` appears whole."""
    staging = out.with_name(f".{out.name}.copying")
    shutil.rmtree(staging, ignore_errors=True)
    shutil.copytree(demos, staging, ignore=shutil.ignore_patterns("images"))
    if out.exists():
        out.rmdir()  # empty, checked by the caller
    staging.rename(out)


def _resumable(out: Path, prior_sha: str, runs: int | None,
               first_seed: int | None) -> CorrectionCollection:
    path = out / CORRECTIONS_SUMMARY
    if not path.is_file():
        raise ForceRFTError(f"{out}: nothing to resume (no {CORRECTIONS_SUMMARY})")
    try:
        saved = json.loads(path.read_text())
        names = {f.name for f in dataclasses.fields(CorrectionCollection)}
        summary = CorrectionCollection(**{k: v for k, v in saved.items() if k in names})
    except (OSError, ValueError, TypeError) as error:
        raise ForceRFTError(f"{path}: not a collect-corrections progress file "
                            f"({error})") from None
    if summary.prior_sha256 != prior_sha:
        raise ForceRFTError(f"--resume: {out} corrects another prior ({summary.prior}); "
                            "nothing changed")
    if first_seed is not None and first_seed != summary.first_seed:
        raise ForceRFTError(f"--resume: {out} was collected from first seed "
                            f"{summary.first_seed}, not {first_seed}; nothing changed")
    if saved_episodes(out) != summary.episodes:
        raise ForceRFTError(f"--resume: {out} holds {saved_episodes(out)} episodes but "
                            f"{CORRECTIONS_SUMMARY} records {summary.episodes}; nothing "
                            "changed")
    if runs is not None:
        summary.runs_wanted = runs
    return summary


def _collect(scenario, task, summary: CorrectionCollection, out: Path, progress):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    repo_id = f"forcerft/{task.name}_corrections"
    shutil.rmtree(out / "images", ignore_errors=True)  # staged frames of a save never run
    start, previous_wall = time.perf_counter(), summary.wall_time
    while not summary.complete:
        seed = summary.next_seed
        result, segments = record_corrections(scenario, seed, task)
        with signals_held():
            if segments:
                scheduling = realtime.current()
                dataset = LeRobotDataset.resume(repo_id, root=out, video_backend="pyav")
                try:
                    for segment in segments:
                        for frame in segment:
                            if IMITABLE not in dataset.features:  # older demonstrations
                                frame = {k: v for k, v in frame.items() if k != IMITABLE}
                            dataset.add_frame({**frame, "task": task.instruction})
                        dataset.save_episode(parallel_encoding=False)
                finally:
                    dataset.finalize()
                    # The AV1 encoder raises its caller to SCHED_FIFO 99 (demos.py).
                    realtime.restore(scheduling)
            summary.segments[str(seed)] = len(segments)
            summary.frames += sum(len(segment) for segment in segments)
            summary.assisted_successes += int(result.success)
            summary.wall_time = previous_wall + time.perf_counter() - start
            summary.save(out)
        if progress is not None:
            progress(summary, result)
    return summary

