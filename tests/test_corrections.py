"""collect-corrections (issue 10): the scripted operator's takeovers of a prior (R11, R24,
R30's operator) as demonstration episodes appended to the expert's; only the operator's
commands become labels; bad input is one line and writes nothing; a run resumes."""

import json
import shutil

import numpy as np
import pytest

from forcerft_drake.cli import main
from forcerft_drake.corrections import (
    CORRECTIONS_SUMMARY,
    collect_corrections,
    correction_segments,
)
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.scenario import Scenario


def _frames(modes, segments):
    pairs = enumerate(zip(modes, segments, strict=True))
    return [{"time": k / 30, "command_seen": np.full(7, float(k)), "observation.state": k,
             "human": bool(m), "segment": s} for k, (m, s) in pairs]


def test_only_the_operators_commands_become_labels():
    # prior 0-2, operator 3-8 (segment 1), prior 9-10, operator 11-13 (segment 3)
    modes = [0, 0, 0, 1, 1, 1, 1, 1, 1, 0, 0, 1, 1, 1]
    segs = [0, 0, 0, 1, 1, 1, 1, 1, 1, 2, 2, 3, 3, 3]
    out = correction_segments(_frames(modes, segs), min_frames=1)
    # Frame 8's response is the prior's (frame 9): frame 8 is no label; likewise 13 (last).
    assert [[f["observation.state"] for f in s] for s in out] == [[3, 4, 5, 6, 7], [11, 12]]
    assert [[f["action"][0] for f in s] for s in out] == [[4, 5, 6, 7, 8], [12, 13]]
    assert all(set(f) == {"observation.state", "action", "imitable"} for s in out for f in s)
    assert all(f["imitable"][0] == 1.0 for s in out for f in s)  # an operator's is a label


def test_a_new_segment_without_a_prior_frame_between_is_split():
    out = correction_segments(_frames([1, 1, 1, 1, 1], [1, 1, 3, 3, 3]), min_frames=1)
    assert [[f["observation.state"] for f in s] for s in out] == [[0], [2, 3]]


def test_short_segments_are_dropped():
    modes = [1] * 5 + [0] + [1] * 20
    segs = [1] * 5 + [2] + [3] * 20
    out = correction_segments(_frames(modes, segs), min_frames=15)
    assert [len(s) for s in out] == [19]


def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "corr"
    assert main(["collect-corrections", "--task", "plug_insertion", "--out", str(out)]) == 2
    assert "--demos" in capsys.readouterr().err and not out.exists()
    not_demos = tmp_path / "empty"
    not_demos.mkdir()
    assert main(["collect-corrections", "--task", "plug_insertion", "--demos",
                 str(not_demos), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not a collect-demos dataset" in err
    assert not out.exists()
    assert main(["collect-corrections", "--task", "plug_insertion", "--out", str(out),
                 "--resume"]) == 2
    assert "nothing to resume" in capsys.readouterr().err and not out.exists()


def test_the_corrected_controller_is_a_prior(tmp_path):
    with pytest.raises(ForceRFTError, match="must be a prior"):
        collect_corrections(Scenario(task="plug_insertion", controller="expert"), tmp_path,
                            tmp_path / "x")


def test_demos_of_another_task_are_refused(plug_demos, tmp_path):
    other = tmp_path / "ring"
    shutil.copytree(plug_demos, other)
    summary = json.loads((other / "forcerft_demos.json").read_text())
    (other / "forcerft_demos.json").write_text(json.dumps({**summary, "task": "ring_on_peg"}))
    with pytest.raises(ForceRFTError, match="demonstrates ring_on_peg, not plug_insertion"):
        collect_corrections(Scenario(task="plug_insertion", controller="force_prior"), other,
                            tmp_path / "x")
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_a_run_appends_its_takeovers_and_resumes(plug_demos, tmp_path):
    """Seed 1002: the shipped plug prior rests on the socket turned (docs/prior.md), the
    operator takes over; the dataset is the demonstration and then its segments."""
    from forcerft_drake.prior.demo_data import DemoChunks, open_demos

    out = tmp_path / "corr"
    scenario = Scenario(task="plug_insertion", controller="force_prior")
    summary = collect_corrections(scenario, plug_demos, out, runs=1, first_seed=1002)
    assert summary.runs == 1 and summary.segments["1002"] >= 1
    chunks = DemoChunks(open_demos(out), decode_images=False)
    assert len(np.unique(chunks.episode)) == 1 + summary.segments["1002"]
    assert chunks.size == DemoChunks(open_demos(plug_demos), decode_images=False).size \
        + summary.frames
    again = collect_corrections(scenario, None, out, runs=2, resume=True)
    assert again.runs == 2 and set(again.segments) == {"1002", "1003"}
    saved = json.loads((out / CORRECTIONS_SUMMARY).read_text())
    assert saved["episodes"] == len(np.unique(
        DemoChunks(open_demos(out), decode_images=False).episode))
    with pytest.raises(ForceRFTError, match="corrects another prior"):
        collect_corrections(Scenario(task="plug_insertion", controller="smolvla_sft"), None,
                            out, resume=True)
