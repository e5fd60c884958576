"""Demonstrations: LeRobotDataset v3 write -> read round trip, action labelling, the frozen
statistics of SFT (R2, R3, R5) and the checks of a damaged dataset."""

import json
import shutil

import numpy as np
import pytest
import torch

from forcerft_drake.actions import relative, to_model
from forcerft_drake.demos import collect_demos, label_actions
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.prior.demo_data import (
    IMAGE_KEYS,
    DemoChunks,
    PriorStats,
    open_demos,
)
from forcerft_drake.scenario import Scenario
from forcerft_drake.systems.chunk_schedule import HORIZON


@pytest.fixture
def demo_dir(plug_demos):
    return plug_demos


def test_action_label_is_the_response_one_frame_later():
    frames = [{"time": k / 30, "command_seen": np.full(7, float(k)), "observation.state": k,
               "imitable_seen": np.array([float(k != 2)])} for k in range(4)]
    labelled = label_actions(frames)
    assert len(labelled) == 3
    assert [f["action"][0] for f in labelled] == [1.0, 2.0, 3.0]
    # Whether a label is noise travels with the label (the command decided at frame k + 1).
    assert [f["imitable"][0] for f in labelled] == [1.0, 0.0, 1.0]
    assert all("command_seen" not in f and "time" not in f and "imitable_seen" not in f
               for f in labelled)


def test_round_trip_through_lerobot(demo_dir):
    """Written with LeRobotDataset.create, read back with LeRobotDataset and
    delta_timestamps for 50-step chunks (R5): features, shapes, values and statistics."""
    dataset = open_demos(demo_dir)
    info = json.loads((demo_dir / "meta" / "info.json").read_text())
    assert info["fps"] == 30 and info["total_episodes"] == 1
    assert info["features"]["observation.images.ext"]["dtype"] == "video"
    item = dataset[5]
    assert item["action"].shape == (HORIZON, 7) and item["action_is_pad"].shape == (HORIZON,)
    assert item["observation.state"].shape == (7,) and item["observation.wrench"].shape == (6,)
    assert item["observation.images.wrist"].shape == (3, 128, 128)
    assert item["task"] == "insert the plug into the socket"

    chunks = DemoChunks(dataset)
    target, pad = chunks.chunk(5)
    assert np.allclose(item["action"].numpy(), target, atol=1e-6)
    assert np.array_equal(item["action_is_pad"].numpy(), pad)
    last = chunks.size - 1
    _, pad_end = chunks.chunk(last - 3)
    assert pad_end.sum() == HORIZON - 4  # slots past the episode end are padding
    # The one-pass decoder gives lerobot's own frames.
    for key in IMAGE_KEYS:
        lerobot_frame = (item[key] * 255).round().to(torch.uint8)
        assert torch.equal(lerobot_frame, chunks.images[key][5])

    stats = json.loads((demo_dir / "meta" / "stats.json").read_text())
    assert np.allclose(stats["observation.state"]["mean"], chunks.states.mean(0), atol=1e-5)


def test_statistics_and_batches(demo_dir):
    """R3/R5: chunk actions relative to the frame's measured state, normalized by frozen
    statistics of exactly those relative actions; padding marked."""
    chunks = DemoChunks(open_demos(demo_dir))
    stats = chunks.statistics("plug_insertion")
    delta = chunks.relative_chunks()
    assert np.allclose(stats.action.mean, delta.mean(0))
    batch = chunks.batch([0, chunks.size - 2], stats)
    assert batch["action"].shape == (2, HORIZON, 7)
    target, _ = chunks.chunk(0)
    assert np.allclose(batch["action"][0].numpy(),
                       to_model(target, chunks.states[0], stats.action), atol=1e-5)
    assert np.allclose(relative(target, chunks.states[0])[:, 6], target[:, 6])  # absolute
    assert batch["action_is_pad"][1].sum() == HORIZON - 2
    assert batch[IMAGE_KEYS[0]].dtype == torch.float32 and batch[IMAGE_KEYS[0]].max() <= 1
    assert np.allclose(batch["observation.state"].numpy().mean(), 0, atol=5)


def test_state_statistics_are_wrap_safe(demo_dir, tmp_path):
    """R2 on the wrap-safe input: the demonstrations' roll sits at the +-pi seam, yet every
    state axis has a small, meaningful std, and two states on either side of the seam
    normalize to nearly the same input."""
    chunks = DemoChunks(open_demos(demo_dir), decode_images=False)
    assert np.all(np.abs(np.abs(chunks.states[:, 3]) - np.pi) < 0.2)  # the seam is there
    stats = chunks.statistics("plug_insertion")
    assert stats.orientation == "tool_down"
    assert np.all(stats.state_std[3:6] < 0.5)  # roll's raw std would be ~pi
    s = chunks.states[0].copy()
    above, below = s.copy(), s.copy()
    above[3], below[3] = np.pi - 1e-4, -np.pi + 1e-4
    gap = np.abs(stats.normalize_state(above) - stats.normalize_state(below))
    assert gap.max() < 2e-4 / stats.state_std[3] + 1e-9
    stats.save(tmp_path)
    assert PriorStats.load(tmp_path).orientation == "tool_down"
    # A prior saved before the wrap-safe input keeps the raw RPY it was trained on.
    legacy = json.loads((tmp_path / "forcerft_prior.json").read_text())
    del legacy["state_orientation"]
    (tmp_path / "forcerft_prior.json").write_text(json.dumps(legacy))
    old = PriorStats.load(tmp_path)
    assert old.orientation == "absolute_rpy"
    np.testing.assert_allclose(old.normalize_state(s), (s - old.state_mean) / old.state_std)


def test_damaged_datasets_are_refused(demo_dir, tmp_path):
    with pytest.raises(ForceRFTError, match="not a LeRobotDataset"):
        open_demos(tmp_path)
    broken = tmp_path / "broken"
    shutil.copytree(demo_dir, broken)
    info_path = broken / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    del info["features"]["observation.wrench"]
    info_path.write_text(json.dumps(info))
    with pytest.raises(ForceRFTError, match="lacks feature.*observation.wrench"):
        open_demos(broken)


def test_collect_refuses_a_non_empty_directory(tmp_path):
    (tmp_path / "keep.txt").write_text("mine")
    with pytest.raises(ForceRFTError, match="not empty"):
        collect_demos(Scenario(task="plug_insertion"), 1, tmp_path)
    assert (tmp_path / "keep.txt").read_text() == "mine"
