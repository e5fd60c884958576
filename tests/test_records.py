"""EpisodeRecorder and the MCAP reader (R18, R20): every decision field survives the
write -> read round trip; unfinished, truncated or corrupt files are reported with the file
and the byte offset and skipped without losing the others."""

import shutil

import numpy as np
import pytest
from test_prior_controller import NORMALIZER, closed_loop

from forcerft_drake.actions import reanchor
from forcerft_drake.records import RecordError, read_episode, read_episodes
from forcerft_drake.systems.residual_actor import split_decision


def _record(path, seconds=1.0):
    simulator, _, controller, prior, recorder, _ = closed_loop(2001, [0.0, 0.0, 0.03],
                                                               record=path)
    decisions = []
    actor = controller.GetSubsystemByName("residual_actor")
    for k in range(int(round(seconds / 0.1))):
        simulator.AdvanceTo(0.1 * k + 0.06)  # just after the recorder's publish
        decisions.append(split_decision(actor.GetOutputPort("decision").Eval(
            actor.GetMyContextFromRoot(simulator.get_context()))))
    recorder.finish(simulator.get_context().get_time(),
                    {"detector_success": None, "operator_success": False,
                     "terminal": "timeout", "details": {"note": "test"}})
    return decisions, prior


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("records") / "episode.mcap"
    decisions, prior = _record(path)
    return path, decisions, prior


def test_r18_round_trip_reproduces_every_decision_field(recorded):
    path, decisions, prior = recorded
    record = read_episode(path)
    written = [d for d in decisions if d["count"][0] > 0]
    assert len(record.decisions) == len(written) >= 8
    for message, truth in zip(record.decisions, written, strict=True):
        for name in ("s", "w", "dw", "b", "residual"):
            assert np.array_equal(message[name], truth[name])
        assert message["t_selection"] == truth["t"][0]
        assert np.array_equal(message["proposed"], truth["command"])
        assert message["chunk_id"] == truth["selection"][1]
        assert message["slot"] == truth["selection"][2]
        assert message["mode"] == "autonomous" and message["segment"] == 0
        assert message["filter_outcome"] in (0, 1)
    first = record.decisions[0]
    chunk = prior.observations[0]
    b, _ = reanchor(np.asarray(prior(chunk))[0], chunk["tcp_state"], first["s"], NORMALIZER)
    assert np.allclose(first["b"], b)  # R12 at the decision state
    assert record.outcome["terminal"] == "timeout"
    assert record.segments[-1]["cause"] == "timeout"
    assert record.images["/camera_ext"] >= 2
    assert record.metadata["episode"]["seed"] == "2001"


def test_unfinished_and_damaged_files_are_reported_and_skipped(recorded, tmp_path):
    path, _, _ = recorded
    good = tmp_path / "a_good.mcap"
    shutil.copy(path, good)
    data = path.read_bytes()
    truncated = tmp_path / "b_truncated.mcap"
    truncated.write_bytes(data[: len(data) // 2])
    corrupt = tmp_path / "c_corrupt.mcap"
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0xFF
    corrupt.write_bytes(bytes(flipped))
    with pytest.raises(RecordError, match="b_truncated.mcap: offset [0-9]+"):
        read_episode(truncated)
    records, problems = read_episodes([good, truncated, corrupt])
    assert [r.path for r in records] == [good]
    assert len(problems) == 2 and "b_truncated" in problems[0] and "c_corrupt" in problems[1]
    assert all("offset" in p for p in problems)


def test_a_record_is_never_overwritten_and_stays_part_until_finished(recorded, tmp_path):
    from forcerft_drake.systems.episode_recorder import EpisodeRecorder

    path, _, _ = recorded
    with pytest.raises(FileExistsError):
        EpisodeRecorder(path)
    unfinished = EpisodeRecorder(tmp_path / "x.mcap")
    assert (tmp_path / "x.mcap.part").exists() and not (tmp_path / "x.mcap").exists()
    del unfinished
