"""Property tests of the coordinate maths (R3 relative actions, R12 re-anchoring, R16 bound,
R17 composition)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forcerft_drake import actions
from forcerft_drake.actions import ActionNormalizer

finite = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
angle = st.floats(-np.pi, np.pi, allow_nan=False, exclude_max=True)
width = st.floats(0.0, 0.085, allow_nan=False)


@st.composite
def states(draw):
    return np.array([draw(finite), draw(finite), draw(finite),
                     draw(angle), draw(angle), draw(angle), draw(width)])


@st.composite
def normalizers(draw):
    mean = np.array([draw(st.floats(-0.05, 0.05)) for _ in range(6)]
                    + [draw(st.floats(0.0, 0.085))])
    std = np.array([draw(st.floats(1e-3, 0.05)) for _ in range(3)]
                   + [draw(st.floats(1e-3, 0.3)) for _ in range(3)]
                   + [draw(st.floats(1e-3, 0.05))])
    return ActionNormalizer(mean, std)


def same_angles(a, b, atol=1e-9):
    return np.all(np.abs(actions.wrap_angle(np.asarray(a) - np.asarray(b))) < atol)


def test_wrap_is_half_open_at_pi():
    assert actions.wrap_angle(np.pi) == pytest.approx(-np.pi)
    assert actions.wrap_angle(-np.pi) == pytest.approx(-np.pi)
    assert actions.wrap_angle(3 * np.pi / 2) == pytest.approx(-np.pi / 2)


@settings(max_examples=300)
@given(st.floats(-50, 50, allow_nan=False))
def test_wrap_range_and_equivalence(x):
    w = actions.wrap_angle(x)
    assert -np.pi <= w < np.pi
    assert same_angles(w, x, atol=1e-9)


@settings(max_examples=300)
@given(states(), states(), normalizers())
def test_r3_inverse_recovers_the_absolute_target(target, state, normalizer):
    back = actions.from_model(actions.to_model(target, state, normalizer), state, normalizer)
    np.testing.assert_allclose(back[:3], target[:3], atol=1e-9)
    assert same_angles(back[3:6], target[3:6])
    assert back[6] == pytest.approx(target[6], abs=1e-12)  # gripper stays absolute


@settings(max_examples=300)
@given(states(), states())
def test_r3_relative_rpy_is_wrapped_and_gripper_absolute(target, state):
    delta = actions.relative(target, state)
    assert np.all(delta[3:6] >= -np.pi) and np.all(delta[3:6] < np.pi)
    assert delta[6] == target[6]
    np.testing.assert_allclose(delta[:3], target[:3] - state[:3])


def test_r3_rpy_difference_across_the_seam_is_small():
    a = np.array([0, 0, 0, np.pi - 0.01, 0, 0, 0.02])
    s = np.array([0, 0, 0, -np.pi + 0.01, 0, 0, 0.02])
    assert actions.relative(a, s)[3] == pytest.approx(-0.02)


@settings(max_examples=300)
@given(st.lists(finite, min_size=7, max_size=7), states(), normalizers())
def test_r3_forward_of_inverse_is_identity_inside_the_wrap(action, state, normalizer):
    action = np.asarray(action)
    delta = normalizer.denormalize(action)
    if np.any(np.abs(delta[3:6]) >= np.pi - 1e-6):
        return  # outside the wrap interval A is not injective; nothing to check
    again = actions.to_model(actions.from_model(action, state, normalizer), state, normalizer)
    np.testing.assert_allclose(again, action, atol=1e-6)


@settings(max_examples=300)
@given(st.lists(finite, min_size=7, max_size=7), states(), states(), normalizers())
def test_r12_reanchoring_keeps_the_absolute_target(action, s_req, s_n, normalizer):
    action = np.asarray(action)
    b_n, gripper = actions.reanchor(action, s_req, s_n, normalizer)
    assert b_n.shape == (6,)
    target = actions.from_model(action, s_req, normalizer)
    via_decision = actions.compose_proposal(b_n, np.zeros(6), s_n, gripper, normalizer)
    np.testing.assert_allclose(via_decision[:3], target[:3], atol=1e-8)
    assert same_angles(via_decision[3:6], target[3:6], atol=1e-8)
    assert gripper == pytest.approx(target[6])


@settings(max_examples=200)
@given(st.lists(finite, min_size=7, max_size=7), states(), normalizers())
def test_r12_at_the_request_state_reanchoring_is_the_identity(action, s_req, normalizer):
    action = np.asarray(action)
    if np.any(np.abs(normalizer.denormalize(action)[3:6]) >= np.pi - 1e-6):
        return
    b_n, _ = actions.reanchor(action, s_req, s_req, normalizer)
    np.testing.assert_allclose(b_n, action[:6], atol=1e-6)


def test_r16_bound_from_sigma_and_limits():
    sigma = np.array([0.02, 0.02, 0.005, 0.05, 0.05, 0.2, 0.01])
    # 1 mm / 5 mm = 0.2 and 0.5 deg / 0.2 rad = 0.0436: the rotation axis binds.
    assert actions.residual_bound(sigma) == pytest.approx(np.deg2rad(0.5) / 0.2)
    loose = np.array([0.001] * 3 + [0.001] * 3 + [0.01])
    assert actions.residual_bound(loose) == actions.C_NORM
    with pytest.raises(ValueError):
        actions.residual_bound(np.zeros(7))


@settings(max_examples=200)
@given(states(), normalizers(), st.lists(st.floats(-1, 1), min_size=6, max_size=6))
def test_r17_bounded_residual_moves_at_most_d_max_per_axis(state, normalizer, unit):
    c_res = actions.residual_bound(normalizer.std)
    residual = c_res * np.tanh(np.asarray(unit))
    b_n = np.zeros(6)
    base = actions.compose_proposal(b_n, np.zeros(6), state, 0.04, normalizer)
    moved = actions.compose_proposal(b_n, residual, state, 0.04, normalizer)
    step = actions.relative(moved, base)
    assert np.all(np.abs(step[:3]) <= actions.D_MAX_TRANSLATION + 1e-12)
    assert np.all(np.abs(step[3:6]) <= actions.D_MAX_ROTATION + 1e-12)
    assert moved[6] == pytest.approx(0.04)


def test_normalizer_validation_and_round_trip():
    with pytest.raises(ValueError, match="7 entries"):
        ActionNormalizer(np.zeros(6), np.ones(6))
    with pytest.raises(ValueError, match="positive std"):
        ActionNormalizer(np.zeros(7), np.r_[np.ones(6), 0.0])
    n = ActionNormalizer(np.arange(7) * 0.1, np.arange(1, 8) * 0.01)
    again = ActionNormalizer.from_dict(n.to_dict())
    np.testing.assert_array_equal(again.mean, n.mean)
    np.testing.assert_array_equal(again.std, n.std)


def test_r17_batched_composition_equals_row_by_row():
    rng = np.random.default_rng(3)
    normalizer = ActionNormalizer(rng.normal(0, 0.01, 7), rng.uniform(0.005, 0.05, 7))
    b, res = rng.normal(0, 1, (16, 6)), rng.normal(0, 0.05, (16, 6))
    s = np.c_[rng.uniform(0.3, 0.7, (16, 3)), rng.uniform(-np.pi, np.pi, (16, 3)),
              rng.uniform(0, 0.08, 16)]
    g = rng.uniform(0, 0.08, 16)
    batched = actions.compose_proposal(b, res, s, g, normalizer)
    rows = np.stack([actions.compose_proposal(b[i], res[i], s[i], g[i], normalizer)
                     for i in range(16)])
    assert np.array_equal(batched, rows)


def test_rotation_helpers_round_trip():
    rng = np.random.default_rng(4)
    rpy = np.c_[rng.uniform(-np.pi, np.pi, 64), rng.uniform(-1.5, 1.5, 64),
                rng.uniform(-np.pi, np.pi, 64)]
    assert np.allclose(actions.matrix_to_rpy(actions.rpy_to_matrix(rpy)), rpy, atol=1e-9)
    axis = np.array([0.0, 0.6, 0.8])
    R = actions.axis_angle_matrix(axis, 0.7)
    assert actions.rotation_angle(R) == pytest.approx(0.7)
    assert np.allclose(R @ axis, axis)


# -- the wrap-safe state input (R2, R13, R19) ---------------------------------------------------
@st.composite
def tool_down_states(draw):
    """States near tool-down: roll on either side of the +-pi seam, as the tasks produce."""
    roll = np.pi + draw(st.floats(-0.5, 0.5))
    return np.array([draw(finite), draw(finite), draw(finite), actions.wrap_angle(roll),
                     draw(st.floats(-0.5, 0.5)), draw(angle), draw(width)])


@settings(max_examples=300)
@given(st.floats(1e-9, 0.3), st.floats(-0.5, 0.5), st.floats(-3.0, 3.0))
def test_state_input_is_continuous_across_the_roll_seam(eps, pitch, yaw):
    above = actions.state_input([0.5, 0.0, 0.2, np.pi - eps, pitch, yaw, 0.02])
    below = actions.state_input([0.5, 0.0, 0.2, -np.pi + eps, pitch, yaw, 0.02])
    np.testing.assert_allclose(above[3], -eps, atol=1e-12)
    np.testing.assert_allclose(below[3], eps, atol=1e-12)
    np.testing.assert_allclose(above[[0, 1, 2, 4, 5, 6]], below[[0, 1, 2, 4, 5, 6]])


@settings(max_examples=300)
@given(tool_down_states())
def test_state_input_round_trip(state):
    back = actions.state_from_input(actions.state_input(state))
    np.testing.assert_allclose(back[[0, 1, 2, 6]], state[[0, 1, 2, 6]], atol=1e-12)
    assert same_angles(back[3:6], state[3:6])


@settings(max_examples=200)
@given(tool_down_states(), tool_down_states(), st.lists(finite, min_size=7, max_size=7),
       normalizers())
def test_r3_and_r12_round_trip_with_wrap_safe_states(s_req, s_n, raw_action, normalizer):
    """The prior's inputs are wrap-safe but its actions stay R3's: a chunk action decoded at
    the request state and re-anchored at a decision state lands on the same absolute
    target, whichever side of the seam either state's roll is."""
    action = np.clip(raw_action, -3.0, 3.0) * 0.1
    target = actions.from_model(action, s_req, normalizer)
    b_n, gripper = actions.reanchor(action, s_req, s_n, normalizer)
    full = np.r_[b_n, (gripper - normalizer.mean[6]) / normalizer.std[6]]
    again = actions.from_model(full, s_n, normalizer)
    np.testing.assert_allclose(again[:3], target[:3], atol=1e-9)
    assert same_angles(again[3:6], target[3:6], atol=1e-9)
    # The same decision state seen through the input map: reanchoring at its inverse is
    # unchanged, so the input representation never leaks into the action coordinates.
    s_n_back = actions.state_from_input(actions.state_input(s_n))
    b_back, _ = actions.reanchor(action, s_req, s_n_back, normalizer)
    np.testing.assert_allclose(b_back, b_n, atol=1e-9)
