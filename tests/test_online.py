"""The online loop (R20-R27, R30) with a synthetic episode runner that writes real MCAP
records: imitation before the critics, the warm-up and allowance, checkpoints, determinism,
and resuming after a crash from the last checkpoint."""

from dataclasses import dataclass

import numpy as np
import pytest
import torch
from test_replay_rules import LIMITS, decision
from test_residual_actor import STATS

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.online import METRICS, OnlineConfig, OnlineRun
from forcerft_drake.records import write_record
from forcerft_drake.rl.checkpoints import load_actor
from forcerft_drake.rl.learner import WARMUP_UPDATES


@dataclass
class Result:
    success: bool
    duration: float
    takeovers: int


class SyntheticRunner:
    """90 autonomous decisions, a takeover of 10 human decisions, 20 more autonomous."""

    def __init__(self, crash_at=None):
        self.crash_at, self.calls = crash_at, 0

    def __call__(self, seed, weights, record_path, mask):
        self.calls += 1
        if self.crash_at is not None and self.calls == self.crash_at:
            raise RuntimeError("killed")
        assert set(weights) == {"body.0.weight", "body.0.bias", "body.2.weight",
                                "body.2.bias", "body.4.weight", "body.4.bias"}
        rng = np.random.default_rng(seed)
        segments = [0] * 90 + [1] * 10 + [2] * 20
        decisions = []
        for i, seg in enumerate(segments):
            d = decision(i, seg, "human" if seg == 1 else "autonomous", dx=0.001 * i)
            d["w"] = list(rng.normal(0, 1, 6))
            decisions.append(d)
        success = bool(seed % 2)
        causes = ["takeover", "release", "success" if success else "timeout"]
        segs = [{"t": 0.0, "ended": k, "started": k + 1, "cause": c, "last_decision": -1}
                for k, c in enumerate(causes)]
        write_record(record_path, decisions, segs, {
            "t": 12.0, "detector_success": success, "operator_success": success,
            "terminal": causes[-1], "details": {}}, metadata={"limits": LIMITS})
        return Result(success, 12.0, 1)


def _config(**kw):
    return OnlineConfig(task="plug_insertion", budget_minutes=12 * 14 / 60,
                        imitation_updates=5, checkpoint_every=40, **kw)


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """One uninterrupted run, shared by the module's tests: each of them compares against
    it, and a run costs seconds (issue 14: the default suite's slowest tests)."""
    run = OnlineRun(_config(), tmp_path_factory.mktemp("online") / "straight", STATS,
                    SyntheticRunner())
    run.run()
    return run


def test_r27_schedule_in_the_loop(straight):
    run = straight
    schedule = run.learner.schedule
    assert run.counters["episodes"] == 14 and run.replay.n_td == 14 * 110  # 90 + 20
    # Episodes 1-9 (< 1000 TD transitions): imitation only; then warm-up and cycles.
    assert run.counters["imitation_updates"] == 9 * 5
    assert schedule.warmup_done == WARMUP_UPDATES
    assert schedule.cycles_done == schedule.allowance(run.replay.n_td)
    assert (run.out / METRICS).read_text().count("\n") == 14
    assert (run.out / "checkpoints" / "latest").is_file()
    weights, mask = load_actor(run.out)  # what `forcerft evaluate --actor` runs
    assert mask == "full"
    for key, value in run.learner.actor.state_dict().items():
        assert torch.equal(value, weights[key])


def test_an_exported_actor_is_the_checkpoint_s_actor_alone(tmp_path, straight):
    """R30's trained actor as it ships (models/actors/) and as a kept reproduction holds it:
    the actor's weights and the checkpoint's config, nothing of the learner."""
    from forcerft_drake import cli
    from forcerft_drake.rl.checkpoints import export_actor

    dest = export_actor(straight.out, tmp_path / "actor")
    assert set(torch.load(dest / "state.pt", weights_only=False)) == {"actor"}
    weights, mask = load_actor(dest)
    assert mask == "full"
    for key, value in straight.learner.actor.state_dict().items():
        assert torch.equal(value, weights[key])
    latest = (straight.out / "checkpoints" / "latest").read_text().strip()
    assert (dest / "config.json").read_text() == (
        straight.out / "checkpoints" / latest / "config.json").read_text()
    assert (dest / "state.pt").stat().st_size < (
        straight.out / "checkpoints" / latest / "state.pt").stat().st_size / 3
    with pytest.raises(ForceRFTError, match="exists; not overwritten"):
        export_actor(straight.out, dest)
    with pytest.raises(ForceRFTError, match="not an online checkpoint"):
        export_actor(tmp_path, tmp_path / "other")
    assert not (tmp_path / "other").exists()
    assert cli.main(["export-actor", str(straight.out), "--out", str(dest)]) == 2


def test_same_seed_same_weights_and_resume_after_a_crash(tmp_path, straight):
    again = OnlineRun(_config(), tmp_path / "b", STATS, SyntheticRunner())
    again.run()
    for key, value in straight.learner.actor.state_dict().items():
        assert torch.equal(value, again.learner.actor.state_dict()[key])

    crashed = OnlineRun(_config(), tmp_path / "c", STATS, SyntheticRunner(crash_at=14))
    with pytest.raises(RuntimeError, match="killed"):
        crashed.run()
    with pytest.raises(ForceRFTError, match="not empty"):
        OnlineRun(_config(), tmp_path / "c", STATS, SyntheticRunner())
    resumed = OnlineRun(_config(), tmp_path / "c", STATS, SyntheticRunner(), resume=True)
    assert resumed.counters["episodes"] < 14  # from the last checkpoint
    resumed.run()
    assert resumed.counters["episodes"] == 14
    assert resumed.learner.schedule.cycles_done == straight.learner.schedule.cycles_done
    for key, value in straight.learner.actor.state_dict().items():
        assert torch.equal(value, resumed.learner.actor.state_dict()[key])


def test_kill_9_then_resume_continues_from_the_last_checkpoint(tmp_path, straight):
    """Fault test (issue 5): SIGKILL a running process after its first checkpoint; --resume
    restores the checkpoint's counters and replay (the records it had, nothing written
    later) and ends with the weights of an uninterrupted run."""
    import json
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    worker = Path(__file__).with_name("online_worker.py")
    out = tmp_path / "killed"
    process = subprocess.Popen([sys.executable, str(worker), str(out)])
    latest = out / "checkpoints" / "latest"
    deadline = time.monotonic() + 120
    while not latest.is_file() or (out / METRICS).read_text().count("\n") < 7:
        assert process.poll() is None and time.monotonic() < deadline
        time.sleep(0.02)
    process.send_signal(signal.SIGKILL)
    process.wait()
    metrics = [json.loads(line) for line in (out / METRICS).read_text().splitlines()]
    assert len(metrics) < 14  # killed mid-run

    resumed = OnlineRun(_config(), out, STATS, SyntheticRunner(), resume=True)
    saved = torch.load(out / "checkpoints" / latest.read_text().strip() / "state.pt",
                       weights_only=False)
    assert resumed.counters == saved["counters"]
    episodes = resumed.counters["episodes"]
    replay = resumed._load_replay()  # only the records the checkpoint had
    assert replay.n_td == metrics[episodes - 1]["n_td"] == episodes * 110
    assert len(list((out / "records").glob("*.mcap"))) == episodes
    # A checkpoint interrupted while written stays a hidden .tmp that latest never names.
    assert not latest.read_text().startswith(".")
    resumed.run()

    assert resumed.counters["episodes"] == 14
    logged = [json.loads(line)["episode"] for line in (out / METRICS).read_text().splitlines()]
    assert logged == list(range(14))  # each episode once, those after the checkpoint redone
    assert resumed.learner.schedule.state_dict() == straight.learner.schedule.state_dict()
    for key, value in straight.learner.actor.state_dict().items():
        assert torch.equal(value, resumed.learner.actor.state_dict()[key])


def test_one_process_per_run_directory(tmp_path):
    """A --resume while the run still goes on would interleave two writers' records and
    checkpoints: it is refused; the lock goes when the run ends."""
    # A one-episode budget: the lock, not the learning, is under test.
    config = OnlineConfig(task="plug_insertion", budget_minutes=12 / 60, imitation_updates=5,
                          checkpoint_every=40)
    first = OnlineRun(config, tmp_path / "run", STATS, SyntheticRunner())
    with pytest.raises(ForceRFTError, match="in use by another online run"):
        OnlineRun(config, tmp_path / "run", STATS, SyntheticRunner(), resume=True)
    first.run()
    assert first.counters["episodes"] == 1
    OnlineRun(config, tmp_path / "run", STATS, SyntheticRunner(), resume=True)


def _add_frames(record_path):
    """Rewrite a synthetic record with a wrist-camera frame and a TCP pose beside each
    decision, as the EpisodeRecorder writes them."""
    import json

    from mcap.writer import Writer

    from forcerft_drake.records import TOPICS, read_episode

    record = read_episode(record_path)
    record_path.unlink()
    with open(record_path, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="forcerft", library="test")
        channels = {}
        for topic, (name, schema) in TOPICS.items():
            schema_id = writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
            channels[topic] = writer.register_channel(topic, "json", schema_id)
        for name, group in record.metadata.items():
            writer.add_metadata(name, group)
        for d in record.decisions:
            ns = int(d["t_selection"] * 1e9)
            writer.add_message(channels["/camera_wrist"], ns, b'{"data": "AAAA"}', ns)
            writer.add_message(channels["/tcp_pose"], ns, b'{"pose": {}}', ns)
            writer.add_message(channels["/decision"], ns, json.dumps(d).encode(), ns)
        for topic, messages in (("/segment", record.segments), ("/outcome", [record.outcome])):
            for m in messages:
                writer.add_message(channels[topic], 0, json.dumps(m).encode(), 0)
        writer.finish()


def test_a_run_copied_for_resume_ends_as_the_uninterrupted_run(tmp_path, straight):
    """How a reproduction keeps a run that outlasts a session (reproduce --archive): the
    newest checkpoint whole, the records before it without camera frames, and resumed from
    the copy it ends with the uninterrupted run's weights (R30)."""
    from forcerft_drake.online import copy_for_resume
    from forcerft_drake.records import read_episode

    crashed = OnlineRun(_config(), tmp_path / "crashed", STATS, SyntheticRunner(crash_at=13))
    with pytest.raises(RuntimeError, match="killed"):
        crashed.run()
    records = sorted((crashed.out / "records").glob("*.mcap"))
    assert len(records) == 12  # the checkpoint is at 10 episodes: two records after it
    for record in records:
        _add_frames(record)
    copy = tmp_path / "kept" / "run"
    counters = copy_for_resume(crashed.out, copy)
    assert counters["episodes"] == 10
    assert sorted(p.name for p in (copy / "records").iterdir()) == [p.name for p in records[:10]]
    for name in ("episode_00000.mcap", "episode_00009.mcap"):
        original, kept = read_episode(crashed.out / "records" / name), read_episode(
            copy / "records" / name)
        assert original.images == {"/camera_wrist": 120} and kept.images == {}
        assert (kept.decisions, kept.segments, kept.outcome, kept.metadata) == (
            original.decisions, original.segments, original.outcome, original.metadata)
        assert kept.path.stat().st_size < original.path.stat().st_size
    assert (copy / METRICS).read_text().count("\n") == 10
    assert copy_for_resume(tmp_path / "nothing", tmp_path / "x") is None
    assert not (tmp_path / "x").exists()

    resumed = OnlineRun(_config(), copy, STATS, SyntheticRunner(), resume=True)
    resumed.run()
    assert resumed.counters == straight.counters
    assert resumed.learner.schedule.state_dict() == straight.learner.schedule.state_dict()
    for key, value in straight.learner.actor.state_dict().items():
        assert torch.equal(value, resumed.learner.actor.state_dict()[key])
    # A copy is never replaced by a less advanced run.
    assert copy_for_resume(crashed.out, copy)["episodes"] == 14
    assert len(list((copy / "records").glob("*.mcap"))) == 14
