"""scripts/capture_radius.py: the fixed-size perception override (no simulation)."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from forcerft_drake.tasks import make_task

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def capture(script_module):
    return script_module("capture_radius")


@pytest.mark.parametrize("task_name", ["plug_insertion", "ring_on_peg"])
@pytest.mark.parametrize("radius", [0.0, 0.0005, 0.0025])
def test_perceived_fixture_exactly_r_from_truth(capture, task_name, radius):
    task = make_task(task_name)
    for seed in (1000, 1001, 1017):
        init = task.sample_initial_state(seed)
        before = copy.deepcopy(init.to_dict())
        out = capture.with_fixed_error(task_name, init, radius, capture.error_direction(seed))
        assert init.to_dict() == before  # the sampled state is left alone
        truth = capture.true_opening(task_name, init)
        fixture = out.params["perceived"]["fixture"]
        assert np.hypot(fixture[0] - truth[0], fixture[1] - truth[1]) == pytest.approx(
            radius, abs=1e-12)
        # Height, yaw and grasp perception keep the task's sampled values.
        assert fixture[2:] == init.params["perceived"]["fixture"][2:]
        assert out.params["perceived"]["grasp"] == init.params["perceived"]["grasp"]
        assert out.params["grasp"] == init.params["grasp"]


def test_direction_is_per_seed_and_exact_flags(capture):
    task = make_task("plug_insertion")
    assert capture.error_direction(1000) == capture.error_direction(1000)
    assert capture.error_direction(1000) != capture.error_direction(1001)
    init = task.sample_initial_state(1003)
    out = capture.with_fixed_error("plug_insertion", init, 0.0, 0.0, exact_grasp=True,
                                   exact_yaw=True)
    assert out.params["perceived"]["grasp"] == init.params["grasp"]
    assert out.params["perceived"]["fixture"][3] == init.params["socket"][3]
    # Exact perception lands the object's reference point on the axis.
    assert np.allclose(capture.landing_error("plug_insertion", out), 0.0, atol=1e-12)


def test_task_perception_unchanged(capture):
    """The default initial states (and their Gaussian perception) do not depend on the
    script: sampling twice gives the same numbers, the override works on a copy."""
    task = make_task("plug_insertion")
    a = task.sample_initial_state(1005).to_dict()
    capture.with_fixed_error("plug_insertion", task.sample_initial_state(1005), 0.001, 1.0)
    assert task.sample_initial_state(1005).to_dict() == a


def test_parse(capture):
    assert capture.parse_seeds("1000-1002,1005") == [1000, 1001, 1002, 1005]
    assert capture.parse_radii("task,0,0.5") == [None, 0.0, 0.5]


@pytest.mark.parametrize("seed", [1004, 1006])
def test_the_chamfer_captures_a_plug_arriving_beyond_the_straight_clearance(capture, seed):
    """Issue 10, deliverable 5: the socket's 1 mm x 45 deg entry chamfer guides a plug that
    the nominal controller (no force feedback) lands 1.8 mm off the axis, where the
    chamfer-free socket's capture half-width was ~0.85 mm (docs/prior.md)."""
    from forcerft_drake.scenario import load_scenario

    task = make_task("plug_insertion")
    init = capture.with_fixed_error("plug_insertion", task.sample_initial_state(seed), 0.0018,
                                    capture.error_direction(seed), exact_grasp=True,
                                    exact_yaw=True)
    scenario = load_scenario(ROOT / "diagrams" / "plug_insertion.yaml")
    result = capture.run_one(task, init, "nominal", scenario, full=False)
    assert max(abs(v) for v in result["arrival_offset_xy"]) > 0.0012
    assert result["success"], result["outcome"]
