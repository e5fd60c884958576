"""Tasks: success predicates of R28 on hand-built states, seeded initial states (R29)."""

import json

import numpy as np
import pytest

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.tasks import TASKS, make_task

PLUG_IN = {"plug_bottom_height": 0.0003, "plug_offset_xy": [0.0002, -0.0003],
           "gripper_width": 0.06}
RING_ON = {"ring_bottom_height": 0.001, "ring_offset_xy": [0.0005, 0.0], "ring_tilt": 0.01,
           "gripper_width": 0.07}
WIPED = {"cells_remaining": 0, "cells_total": 9, "ink_left": 0.0, "felt_clearance": 0.04,
         "tcp_speed": 0.001}


@pytest.mark.parametrize("task, state", [
    ("plug_insertion", PLUG_IN), ("ring_on_peg", RING_ON), ("wiping", WIPED)])
def test_completed_states_are_successes(task, state):
    assert make_task(task).is_success(state)


@pytest.mark.parametrize("change", [
    {"plug_bottom_height": 0.01},  # half inserted
    {"gripper_width": 0.0196},  # still holding it
    {"plug_offset_xy": [0.02, 0.0]},  # on the table beside the socket
])
def test_plug_not_inserted_or_not_released_fails(change):
    assert not make_task("plug_insertion").is_success({**PLUG_IN, **change})


@pytest.mark.parametrize("change", [
    {"ring_bottom_height": 0.02},  # stuck on the peg
    {"gripper_width": 0.044},  # still holding it
    {"ring_offset_xy": [0.03, 0.0]},  # dropped beside the peg
])
def test_ring_not_seated_or_not_released_fails(change):
    assert not make_task("ring_on_peg").is_success({**RING_ON, **change})


@pytest.mark.parametrize("change", [
    {"cells_remaining": 1},  # a mark left
    {"felt_clearance": 0.002},  # eraser still on the board
    {"tcp_speed": 0.05},  # robot still moving
])
def test_wiping_incomplete_or_not_lifted_or_moving_fails(change):
    assert not make_task("wiping").is_success({**WIPED, **change})


@pytest.mark.parametrize("name", sorted(TASKS))
def test_initial_states_are_seeded_and_varied(name):
    task = make_task(name)
    a, b = task.sample_initial_state(7), task.sample_initial_state(7)
    assert json.dumps(a.to_dict()) == json.dumps(b.to_dict())
    poses = np.array([task.sample_initial_state(s).tcp_pose for s in range(30)])
    assert np.all(poses[:, :3].std(axis=0) > 0.01)  # several cm of spread
    assert poses[:, 5].std() > 0.1  # and yaw


@pytest.mark.parametrize("name", ["plug_insertion", "ring_on_peg"])
def test_perception_error_exceeds_clearance_often(name):
    """The distribution needs contact-dependent recovery: most first descents miss."""
    task = make_task(name)
    errors = []
    for seed in range(100):
        params = task.sample_initial_state(seed).params
        true = params.get("socket", params.get("peg"))
        seen = params["perceived"]["fixture"]
        errors.append(max(abs(true[0] - seen[0]), abs(true[1] - seen[1])))
    assert np.mean(np.array(errors) > 0.001) > 0.5


@pytest.mark.parametrize("name", ["plug_insertion", "ring_on_peg"])
def test_a_more_precise_demonstrator_sees_the_same_scene(name):
    """collect-demos --fixture-error: only the expert's estimate changes, by the ratio of
    the errors (the clip at 6 mm aside); the scene and every other draw stay the seed's."""
    plain, precise = make_task(name), make_task(name)
    precise.fixture_error = 0.0005
    for seed in range(20):
        a, b = plain.sample_initial_state(seed), precise.sample_initial_state(seed)
        seen_a, seen_b = a.params["perceived"].pop("fixture"), b.params["perceived"].pop("fixture")
        assert json.dumps(a.to_dict()) == json.dumps(b.to_dict())
        true = a.params.get("socket", a.params.get("peg"))
        err_a, err_b = np.subtract(seen_a[:2], true[:2]), np.subtract(seen_b[:2], true[:2])
        if np.all(np.abs(err_a) < 0.006 - 1e-9):
            np.testing.assert_allclose(err_b, err_a * 0.2, atol=1e-12)
        assert seen_a[3] == seen_b[3]


def test_unknown_task_is_a_one_line_error():
    with pytest.raises(ForceRFTError, match="unknown task 'peg_in_hole'"):
        make_task("peg_in_hole")


def test_instructions_and_time_limits_follow_r29():
    assert {n: make_task(n).time_limit for n in TASKS} == {
        "plug_insertion": 60.0, "ring_on_peg": 60.0, "wiping": 180.0}
    assert all(make_task(n).instruction for n in TASKS)


def test_wiping_ink_lies_in_its_region_and_the_seed_draws_the_rest_alike():
    """scene.ink_region (R28's marked text): every cell within the region around the board's
    centre; the default region draws the scenes it always drew (seed 5's first cell, from the
    code before the key), and another region changes the ink only."""
    from forcerft_drake.tasks.wiping import INK_REGION

    task = make_task("wiping")
    assert task.ink_region == INK_REGION
    assert task.sample_initial_state(5).params["strokes"][0][0] == [0.49768922558785955,
                                                                    -0.0028227751950809024]
    small = make_task("wiping")
    small.ink_region = (0.08, 0.12)
    for seed in range(40):
        wide, text = task.sample_initial_state(seed), small.sample_initial_state(seed)
        assert text.tcp_pose == wide.tcp_pose and text.params["grasp"] == wide.params["grasp"]
        assert text.params["board"] == wide.params["board"]
        assert [len(s) for s in text.params["strokes"]] == [len(s) for s in
                                                            wide.params["strokes"]]
        for init, (sx, sy) in ((wide, INK_REGION), (text, small.ink_region)):
            cells = np.array([c for s in init.params["strokes"] for c in s])
            offset = np.abs(cells - init.params["board"][:2])
            assert np.all(offset[:, 0] <= sx / 2) and np.all(offset[:, 1] <= sy / 2)
