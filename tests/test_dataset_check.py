"""`forcerft check-dataset` (issue 15, item 3): what a user's LeRobotDataset must hold for the
force prior (R1's observation, R3's absolute action, R5's 30 Hz), one line per problem, exit
code 2, nothing written."""

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from forcerft_drake import demos
from forcerft_drake.cli import main
from forcerft_drake.prior import dataset_check
from forcerft_drake.prior.demo_data import STATE_KEY, WRENCH_KEY


def test_names_are_the_ones_collect_demos_writes():
    assert list(dataset_check.STATE_NAMES) == demos.STATE_NAMES
    assert list(dataset_check.WRENCH_NAMES) == demos.WRENCH_NAMES
    features = demos.dataset_features(128, 128)
    assert dataset_check._feature_problems(features) == []


def test_the_projects_demonstrations_pass(plug_demos, capsys):
    assert main(["check-dataset", str(plug_demos)]) == 0
    out = capsys.readouterr().out
    assert "ok for the force prior: 1 episode(s)" in out and "ext 128x128" in out


def _snapshot(directory):
    return {p.relative_to(directory): p.read_bytes() for p in sorted(directory.rglob("*"))
            if p.is_file()}


def _edit_info(directory, edit):
    info_file = directory / "meta" / "info.json"
    info = json.loads(info_file.read_text())
    edit(info)
    info_file.write_text(json.dumps(info))


def _scale_column(directory, key, axis, factor):
    """Rewrite one axis of a numeric column in every data file (a recording in other units)."""
    for file in (directory / "data").glob("*/*.parquet"):
        table = pq.read_table(file)
        values = np.asarray(table.column(key).to_pylist(), dtype=np.float32)
        values[:, axis] *= factor
        column = pa.array(list(values), type=table.schema.field(key).type)
        pq.write_table(table.set_column(table.schema.get_field_index(key), key, column), file)


def _broken_info(info):
    del info["features"][WRENCH_KEY]
    del info["features"]["observation.images.wrist"]
    info["features"][STATE_KEY]["names"] = [f"joint_{i}" for i in range(7)]
    info["features"]["action"]["shape"] = [8]
    info["fps"] = 15


@pytest.mark.parametrize("case", ["features", "units"])
def test_each_problem_is_one_line_and_nothing_is_written(plug_demos, tmp_path, capsys, case):
    """Missing cameras and wrench, joint names instead of the TCP pose, a wrong action size,
    the wrong rate: one line each, naming the feature and what it must be. A gripper recorded
    in mm and a roll in degrees: the plausibility checks name the unit."""
    directory = tmp_path / "dataset"
    shutil.copytree(plug_demos, directory)
    if case == "features":
        _edit_info(directory, _broken_info)
        expected = [
            "fps: 15, expected 30",
            "observation.images.wrist: missing",
            "observation.state: names ['joint_0'",
            "observation.wrench: missing (6: force (N) and moment about the TCP",
            "action: shape (8,), expected (7,)",
        ]
    else:
        _scale_column(directory, STATE_KEY, 6, 1000.0)  # gripper in mm
        _scale_column(directory, "action", 3, 180.0 / np.pi)  # roll in degrees
        expected = ["observation.state[gripper]: up to", "is it in mm?",
                    "action[roll]: up to", "is it in degrees?"]
    before = _snapshot(directory)
    assert main(["check-dataset", str(directory)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().split("\n")
    assert captured.out == "" and all(line.startswith(f"forcerft: error: {directory}: ")
                                      for line in lines)
    for text in expected:
        assert sum(text in line for line in lines) == 1, (text, lines)
    if case == "features":
        assert len(lines) == len(expected)
    assert _snapshot(directory) == before


def test_not_a_dataset_is_one_line(tmp_path, capsys):
    assert main(["check-dataset", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "meta/info.json: missing" in err
