"""An interrupted collect-demos keeps every episode it saved and --resume continues it: the
dataset stays one lerobot loads and check-dataset accepts, with the progress in
forcerft_demos.json; the resumed dataset has the frames of an uninterrupted collection;
a half-recorded episode is not in it; a resume that does not match is one line and
changes nothing. Human demonstrations on the simulated station with recorded device
reports: a few decisions an episode."""

import json
import shutil
import signal
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from forcerft_drake import episode
from forcerft_drake.cli import main
from forcerft_drake.demos import collect_demos
from forcerft_drake.hardware.teleop_devices import RecordedReports
from forcerft_drake.prior.demo_data import DemoChunks, open_demos
from forcerft_drake.scenario import default_scenario, load_scenario

IDLE = (np.zeros(6), (0, 0, 0, 0))
RIGHT = (np.r_[1.0, 0, 0, 0, 0, 0], (0, 0, 0, 0))
SUCCESS = (np.zeros(6), (0, 0, 1, 0))  # y / button 2
FAILURE = (np.zeros(6), (0, 0, 0, 1))  # n / button 3
KEEP = [IDLE, RIGHT, RIGHT, IDLE, SUCCESS]
# Seeds 0 kept, 1 discarded, 2 and 3 kept: 3 demonstrations from 4 attempts.
SCRIPT = KEEP + [IDLE, FAILURE] + KEEP + KEEP + KEEP
CLI = ["collect-demos", "--task", "plug_insertion", "--operator", "keyboard", "--quiet"]
NUMERIC = ["observation.state", "observation.wrench", "action", "timestamp", "frame_index",
           "episode_index", "index", "task_index"]


class Human:
    """One demonstrator's reports over a whole collection, whichever process opens the
    device: an interrupted run and its resume read on where the other stopped."""

    def __init__(self, reports, interrupt_at=None):
        self.reports, self.calls, self.interrupt_at = RecordedReports(reports), 0, interrupt_at

    def __call__(self):
        self.calls += 1
        if self.calls == self.interrupt_at:
            raise KeyboardInterrupt  # Ctrl-C in the middle of an episode
        return self.reports()


def _scenario():
    # What `forcerft collect-demos --task plug_insertion --operator keyboard` runs.
    return load_scenario(default_scenario("plug_insertion"),
                         {"operator.kind": "keyboard", "controller": "teleop"})


def _frames(dataset: Path) -> pd.DataFrame:
    files = sorted((dataset / "data").rglob("*.parquet"))
    return pd.concat([pd.read_parquet(path) for path in files], ignore_index=True)


def _progress(dataset: Path) -> dict:
    return json.loads((dataset / "forcerft_demos.json").read_text())


def _snapshot(dataset: Path) -> dict:
    return {str(p.relative_to(dataset)): p.read_bytes()
            for p in sorted(dataset.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def collections(tmp_path_factory):
    """An uninterrupted collection of 3 demonstrations, and the same collection stopped
    after its 2nd kept episode (the progress callback raises, as Ctrl-C would); the device
    of the interrupted one, for its resume."""
    root = tmp_path_factory.mktemp("resume")
    monkeypatch = pytest.MonkeyPatch()
    try:
        whole = root / "whole"
        monkeypatch.setattr(episode, "open_operator_device", lambda section: Human(SCRIPT))
        assert collect_demos(_scenario(), 3, whole).seeds_kept == [0, 2, 3]

        human = Human(SCRIPT)
        monkeypatch.setattr(episode, "open_operator_device", lambda section: human)

        def stop_after_two(summary, result):
            if len(summary.seeds_kept) == 2:
                raise KeyboardInterrupt

        stopped = root / "stopped"
        with pytest.raises(KeyboardInterrupt):
            collect_demos(_scenario(), 3, stopped, progress=stop_after_two)
    finally:
        monkeypatch.undo()
    return whole, stopped, human


def test_an_interrupted_collection_keeps_its_episodes_and_resume_completes_it(
        collections, tmp_path, monkeypatch, capsys):
    whole, stopped, human = collections
    out = tmp_path / "demos"
    shutil.copytree(stopped, out)
    progress = _progress(out)
    assert progress["seeds_kept"] == [0, 2] and progress["seeds_failed"] == [1]
    assert progress["next_seed"] == 3 and progress["complete"] is False
    assert progress["episodes_wanted"] == 3
    dataset = open_demos(out)  # lerobot's own LeRobotDataset
    assert dataset.meta.total_episodes == 2
    assert len(dataset) == progress["frames"] == len(_frames(out))
    assert DemoChunks(dataset).size == len(dataset)  # every frame's videos decode
    assert not [p for p in out.glob("images/**/*") if p.is_file()]  # no staged frames
    assert main(["check-dataset", str(out)]) == 0
    assert "ok for the force prior: 2 episode(s)" in capsys.readouterr().out

    # The same command with --resume; the demonstrator goes on where they stopped.
    monkeypatch.setattr(episode, "open_operator_device", lambda section: human)
    assert main([*CLI, "--out", str(out), "--resume"]) == 0
    assert "3 demonstrations (keyboard) from 4 attempts" in capsys.readouterr().out
    progress = _progress(out)
    assert progress["seeds_kept"] == [0, 2, 3] and progress["complete"] is True
    assert progress["next_seed"] == 4 and progress["attempts"] == 4
    assert {k: v for k, v in progress.items() if k != "wall_time"} == {
        k: v for k, v in _progress(whole).items() if k != "wall_time"}
    resumed, reference = _frames(out), _frames(whole)
    assert len(resumed) == len(reference) == open_demos(out).meta.total_frames
    for key in NUMERIC:
        np.testing.assert_array_equal(np.stack(resumed[key].to_numpy()),
                                      np.stack(reference[key].to_numpy()), err_msg=key)
    stats = json.loads((out / "meta" / "stats.json").read_text())
    expected = json.loads((whole / "meta" / "stats.json").read_text())
    for key in ("observation.state", "observation.wrench", "action"):
        np.testing.assert_allclose(stats[key]["mean"], expected[key]["mean"], rtol=1e-6)
    assert DemoChunks(open_demos(out)).size == len(reference)
    assert main(["check-dataset", str(out)]) == 0
    assert "ok for the force prior: 3 episode(s)" in capsys.readouterr().out

    # Complete: one line, nothing changed.
    before = _snapshot(out)
    assert main([*CLI, "--out", str(out), "--resume"]) == 0
    said = capsys.readouterr().out
    assert said.count("\n") == 1 and "already complete (3 demonstrations, 3 wanted)" in said
    assert _snapshot(out) == before


def test_a_half_recorded_episode_is_not_in_the_dataset(tmp_path, monkeypatch, capsys):
    """Ctrl-C during the second demonstration: the first stays saved and the dataset
    whole; the resume records seed 1 again from its start."""
    human = Human(KEEP * 3, interrupt_at=len(KEEP) + 3)
    monkeypatch.setattr(episode, "open_operator_device", lambda section: human)
    out = tmp_path / "demos"
    assert main([*CLI, "--episodes", "2", "--out", str(out)]) == 130
    # The datasets library's own progress bar shares stderr during a save.
    said = [line for line in capsys.readouterr().err.splitlines() if "forcerft" in line]
    assert len(said) == 1 and "interrupted: 1 demonstrations kept" in said[0], said
    assert "the same command with --resume continues" in said[0]
    assert _progress(out)["seeds_kept"] == [0] and _progress(out)["next_seed"] == 1
    assert open_demos(out).meta.total_episodes == 1
    first = _frames(out)
    assert main([*CLI, "--out", str(out), "--resume"]) == 0
    assert _progress(out)["seeds_kept"] == [0, 1] and _progress(out)["complete"] is True
    frames = _frames(out)
    assert open_demos(out).meta.total_episodes == 2 and sorted(set(frames.episode_index)) == [0, 1]
    kept = frames[frames.episode_index == 0].reset_index(drop=True)
    np.testing.assert_array_equal(np.stack(kept["action"]), np.stack(first["action"]))


def test_a_resume_that_does_not_match_is_one_line_and_changes_nothing(
        collections, tmp_path, monkeypatch, capsys):
    _, stopped, _ = collections
    out = tmp_path / "demos"
    shutil.copytree(stopped, out)
    monkeypatch.setattr(episode, "open_operator_device", lambda section: Human(SCRIPT))
    base = ["collect-demos", "--out", str(out), "--resume", "--quiet"]
    cases = [
        (["--task", "ring_on_peg", "--operator", "keyboard"],
         "collected with task plug_insertion, not ring_on_peg"),
        (["--task", "plug_insertion"], "collected with demonstrator keyboard, not expert"),
        (["--task", "plug_insertion", "--operator", "spacemouse"],
         "collected with demonstrator keyboard, not spacemouse"),
        ([*CLI[1:], "--set", "station.camera_width=64"],
         "collected with station camera_width 128, not 64"),
        ([*CLI[1:], "--set", "station.time_step=0.001"],
         "collected with station time_step 0.002, not 0.001"),
        ([*CLI[1:], "--first-seed", "5"], "collected from first seed 0, not 5"),
    ]
    before = _snapshot(out)
    for argv, message in cases:
        assert main([*base, *argv]) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err and "nothing changed" in err, err
        assert _snapshot(out) == before, argv

    def refused(saved: dict, argv: list[str], message: str) -> None:
        """A resume of the collection whose progress file says ``saved``: one line with
        ``message``, nothing changed."""
        (out / "forcerft_demos.json").write_text(json.dumps(saved))
        before = _snapshot(out)
        assert main([*base, *argv]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
        assert _snapshot(out) == before

    # The scripted expert's fixture error is part of what is resumed.
    progress = _progress(out)
    progress.update(demonstrator="expert", fixture_error=0.001)
    refused(progress, ["--task", "plug_insertion"], "fixture error 0.001, not 0.0025")
    # So is where the plug expert turns; a file from before the key turned over the socket.
    progress.update(fixture_error=0.0025)
    progress.pop("turn_at", None)
    refused(progress, ["--task", "plug_insertion", "--set", "expert.turn_at=start"],
            "expert.turn_at hover, not start")
    # And where it makes a skipped turn; a file from before the key lifted 3 mm.
    plug = {**progress, "skip_turn": 0.5}
    plug.pop("recover_height")
    refused(plug, ["--task", "plug_insertion", "--set", "expert.skip_turn=0.5", "--set",
                   "expert.recover_height=-0.004"], "expert.recover_height 0.003, not -0.004")
    # And how often the insertion experts miss; a file from before the key never missed.
    ring = {**progress, "task": "ring_on_peg", "instruction": "put the ring on the peg",
            "turn_at": None, "skip_turn": None}
    ring.pop("miss", None)
    refused(ring, ["--task", "ring_on_peg", "--set", "expert.miss=0.5"],
            "expert.miss 0.0, not 0.5")
    # And the wiping expert's stroke order; a file from before the key took them as listed.
    wiping = {**progress, "task": "wiping", "instruction": "wipe the whiteboard clean",
              "fixture_error": None, "turn_at": None, "skip_turn": None}
    wiping.pop("stroke_order")
    wiping.pop("between_strokes", None)  # a file from before that key, too
    wiping.pop("finish", None)  # and this one
    wiping.pop("wipe", None)
    wiping.pop("sweep_start", None)
    refused(wiping, ["--task", "wiping", "--set", "expert.stroke_order=nearest"],
            "expert.stroke_order listed, not nearest")
    # And the region its ink is written in; a file from before the key had the default.
    wiping.pop("ink_region", None)
    refused(wiping, ["--task", "wiping", "--set", "scene.ink_region=[0.08, 0.12]"],
            "scene.ink_region [0.2, 0.3], not [0.08, 0.12]")
    # And how it goes between strokes; a file from before the key lifted.
    refused(wiping, ["--task", "wiping", "--set", "expert.between_strokes=slide"],
            "expert.between_strokes lift, not slide")
    # And where it lifts off at the end; a file from before that key lifted in place.
    refused(wiping, ["--task", "wiping", "--set", "expert.finish=centre"],
            "expert.finish in_place, not centre")
    # And how it covers the ink; a file from before that key wiped stroke by stroke.
    refused(wiping, ["--task", "wiping", "--set", "expert.wipe=sweeps"],
            "expert.wipe strokes, not sweeps")
    # And where the sweeps start; a file from before that key started at the nearer corner.
    refused({**wiping, "wipe": "sweeps"}, ["--task", "wiping", "--set", "expert.wipe=sweeps",
                                           "--set", "expert.sweep_start=corner"],
            "expert.sweep_start nearest, not corner")
    (out / "forcerft_demos.json").write_text(json.dumps(progress))
    before = _snapshot(out)

    # Without --resume an existing collection stays an error; --resume needs one.
    assert main([*CLI, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not empty (use --resume" in err
    assert _snapshot(out) == before
    assert main([*CLI, "--out", str(tmp_path / "new"), "--resume"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nothing to resume" in err
    assert not (tmp_path / "new").exists()

    # A progress file from before --resume existed (written only when complete).
    old = tmp_path / "old"
    old.mkdir()
    (old / "forcerft_demos.json").write_text(json.dumps({
        "task": "plug_insertion", "instruction": "insert the plug into the socket",
        "episodes_wanted": 2, "seeds_kept": [0, 2], "seeds_failed": [1], "frames": 30,
        "wall_time": 1.0, "attempts": 3,
        "station": {"time_step": 0.002, "camera_width": 128, "camera_height": 128}}))
    assert main(["collect-demos", "--task", "plug_insertion", "--out", str(old),
                 "--resume"]) == 0
    said = capsys.readouterr().out
    assert said.count("\n") == 1 and "already complete (2 demonstrations, 2 wanted)" in said


def test_ctrl_c_during_a_save_takes_effect_after_it():
    """lerobot's save of an episode is not atomic: a signal that arrives during one is
    delivered when it is done, and the previous handlers are back."""
    from forcerft_drake.demos import signals_held

    # Python's own Ctrl-C handler, whatever this process inherited or an earlier test left
    # (a process started with SIGINT ignored never raises KeyboardInterrupt).
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        saved = []
        with pytest.raises(KeyboardInterrupt), signals_held():
            signal.raise_signal(signal.SIGINT)
            saved.append("episode")
        assert saved == ["episode"]
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, inherited)


def test_frames_marked_not_imitable_start_no_chunk_and_an_old_dataset_resumes(
        tmp_path, monkeypatch):
    """R7's labels: frames whose command is a demonstrator's deliberate noise are kept in
    the dataset (the state they lead to is the point) with ``imitable`` 0, counted in the
    progress file, and no SFT chunk starts at them; the frozen statistics describe the
    chunks that do. A collection begun before the column existed resumes without it, every
    frame a start."""
    from forcerft_drake import demos
    from forcerft_drake.prior.demo_data import IMITABLE_KEY

    assert demos.IMITABLE == IMITABLE_KEY
    label = demos.label_actions

    def noisy_frames_2_to_4(frames):
        labelled = label(frames)
        for frame in labelled[2:5]:
            frame[demos.IMITABLE] = np.zeros(1, np.float32)
        return labelled

    from forcerft_drake.hardware import realtime

    monkeypatch.setattr(demos, "label_actions", noisy_frames_2_to_4)
    monkeypatch.setattr(episode, "open_operator_device", lambda section: Human(KEEP + KEEP))
    out = tmp_path / "noisy"
    scheduling = realtime.current()
    collect_demos(_scenario(), 2, out)
    # The AV1 encoder raises its caller to SCHED_FIFO 99 where it may; collect-demos gives
    # the thread its policy back, or every later episode would run real-time.
    assert realtime.current() == scheduling
    frames = _frames(out)
    flags = np.asarray(frames[IMITABLE_KEY].tolist(), dtype=float).reshape(-1)
    assert _progress(out)["frames_not_imitable"] == 6 == np.sum(flags == 0)
    chunks = DemoChunks(open_demos(out), decode_images=False)
    starts = set(chunks.starts.tolist())
    noisy = {i for i in range(chunks.size) if flags[i] == 0}
    assert starts == set(range(chunks.size)) - noisy
    for ep in (0, 1):
        rows = np.flatnonzero(chunks.episode == ep)
        assert noisy & set(rows.tolist()) == set(rows[2:5].tolist())
    stats = chunks.statistics("plug_insertion")
    from forcerft_drake.actions import state_input

    kept = np.array(sorted(starts))
    np.testing.assert_allclose(stats.state_mean, state_input(chunks.states[kept]).mean(0))
    # The recovery after the noise (frames 5, 6, ... of each episode, at 30 fps) can be
    # drawn more often (train-prior --recovery-weight; a deviation from R7's uniform draw).
    from forcerft_drake.prior.sft import SFTConfig, start_weights

    recovering = chunks.starts[chunks.recovering(0.05)]
    assert set(recovering.tolist()) == {np.flatnonzero(chunks.episode == ep)[5] for ep in (0, 1)}
    assert start_weights(chunks, SFTConfig()) is None
    p = start_weights(chunks, SFTConfig(recovery_weight=4.0, recovery_seconds=0.05))
    assert p.sum() == pytest.approx(1.0)
    assert set(np.flatnonzero(p == p.max())) == set(np.flatnonzero(chunks.recovering(0.05)))
    assert p.max() == pytest.approx(4 * p.min())
    # The finish (train-prior --final-weight, likewise a deviation), combined with it.
    q = start_weights(chunks, SFTConfig(final_weight=3.0, final_seconds=0.05))
    assert set(np.flatnonzero(q == q.max())) == set(np.flatnonzero(chunks.finishing(0.05)))
    assert q.max() == pytest.approx(3 * q.min()) and q.sum() == pytest.approx(1.0)
    both = start_weights(chunks, SFTConfig(recovery_weight=4.0, recovery_seconds=0.05,
                                           final_weight=3.0, final_seconds=0.05))
    np.testing.assert_allclose(both / both.min(), (p / p.min()) * (q / q.min()))

    # Begun without the column (a dataset of an older version), then resumed with it.
    monkeypatch.setattr(demos, "label_actions", label)
    old_features = demos.dataset_features

    def without_imitable(width, height):
        features = old_features(width, height)
        features.pop(demos.IMITABLE)
        return features

    human = Human(KEEP + KEEP)
    monkeypatch.setattr(episode, "open_operator_device", lambda section: human)
    monkeypatch.setattr(demos, "dataset_features", without_imitable)
    old = tmp_path / "old"

    def stop_after_one(summary, result):
        if len(summary.seeds_kept) == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        collect_demos(_scenario(), 2, old, progress=stop_after_one)
    monkeypatch.setattr(demos, "dataset_features", old_features)
    collect_demos(_scenario(), 2, old, resume=True)
    assert IMITABLE_KEY not in _frames(old).columns
    chunks = DemoChunks(open_demos(old), decode_images=False)
    np.testing.assert_array_equal(chunks.starts, np.arange(chunks.size))
    from forcerft_drake.errors import ForceRFTError

    with pytest.raises(ForceRFTError, match="mark no injected noise"):
        start_weights(chunks, SFTConfig(recovery_weight=4.0))
