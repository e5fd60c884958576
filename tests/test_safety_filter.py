"""SafetyFilter (R4, R22, R25): for arbitrary proposals - NaN, inf, huge jumps, targets out
of the workspace or the cone - no accepted command is non-finite, outside the box or cone,
or discontinuous; the decisions (accept / clamp / reject) are the documented ones."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from forcerft_drake.actions import matrix_to_rpy, rpy_to_matrix
from forcerft_drake.systems.safety_filter import (
    ACCEPTED,
    CLAMPED,
    CONE,
    GRIPPER,
    JUMP,
    NONFINITE,
    REJECTED,
    TRANSLATION_STEP,
    WORKSPACE,
    SafetyFilter,
    SafetyLimits,
    filter_commands,
    is_safe,
    passes,
)

LIMITS = SafetyLimits()
HOME = np.array([0.5, 0.0, 0.2, np.pi, 0.0, 0.3, 0.02])

any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
wild = st.one_of(any_float, st.floats(-10, 10), st.floats(-1e9, 1e9))


@st.composite
def safe_previous(draw):
    """A last accepted command: inside every limit (the filter's invariant)."""
    p = [draw(st.floats(lo, hi)) for lo, hi in zip(LIMITS.workspace_lower,
                                                    LIMITS.workspace_upper, strict=True)]
    tilt = draw(st.floats(0, LIMITS.cone_angle * 0.99))
    heading = draw(st.floats(-np.pi, np.pi))
    yaw = draw(st.floats(-np.pi, np.pi))
    Rz = rpy_to_matrix(np.array([0.0, 0.0, yaw]))
    down = rpy_to_matrix(np.array([np.pi, 0.0, 0.0]))
    tilt_R = rpy_to_matrix(np.array([tilt * np.cos(heading), tilt * np.sin(heading), 0.0]))
    rpy = matrix_to_rpy(tilt_R @ down @ Rz)
    width = draw(st.floats(LIMITS.gripper_min, LIMITS.gripper_max))
    return np.r_[p, rpy, width]


@st.composite
def proposal(draw, previous):
    """Near the previous command, far from it, or garbage."""
    kind = draw(st.sampled_from(["near", "far", "wild"]))
    if kind == "wild":
        return np.array([draw(wild) for _ in range(7)])
    scale = 0.02 if kind == "near" else 0.5
    delta = np.array([draw(st.floats(-scale, scale)) for _ in range(3)]
                     + [draw(st.floats(-10 * scale, 10 * scale)) for _ in range(3)]
                     + [draw(st.floats(-0.1, 0.1))])
    return previous + delta


def _no_unsafe_command(data):
    previous = data.draw(safe_previous())
    target = data.draw(proposal(previous))
    accepted, outcome, flags = filter_commands(target[:6], target[6], previous)
    assert is_safe(accepted, previous)
    if outcome == REJECTED:
        assert np.array_equal(accepted, previous)
        assert flags & (NONFINITE | JUMP)
    if outcome == ACCEPTED:
        # Pose bit for bit; the opening at most saturated onto the stroke.
        assert flags == 0 and np.array_equal(accepted[:6], target[:6])
        assert accepted[6] == np.clip(target[6], LIMITS.gripper_min, LIMITS.gripper_max)
    assert passes(target[:6], target[6], previous) == (flags == 0)


# The same property twice: 500 examples in the default suite, 3000 under -m slow (issue 14;
# scripts/benchmark_controller.py runs 10^6 adversarial proposals).
@settings(max_examples=500, deadline=None)
@given(st.data())
def test_r4_no_unsafe_command_is_ever_accepted(data):
    _no_unsafe_command(data)


@pytest.mark.slow
@settings(max_examples=3000, deadline=None)
@given(st.data())
def test_r4_no_unsafe_command_is_ever_accepted_3000_examples(data):
    _no_unsafe_command(data)


def test_r4_each_violation_gets_its_documented_action():
    nan = HOME.copy()
    nan[2] = np.nan
    acc, out, flags = filter_commands(nan[:6], nan[6], HOME)
    assert out == REJECTED and flags == NONFINITE and np.array_equal(acc, HOME)
    jump = HOME + [0.3, 0, 0, 0, 0, 0, 0]
    assert filter_commands(jump[:6], jump[6], HOME)[1:] == (REJECTED, JUMP)
    fast = HOME + [0.06, 0, 0, 0, 0, 0, 0]
    acc, out, flags = filter_commands(fast[:6], fast[6], HOME)
    assert out == CLAMPED and flags == TRANSLATION_STEP
    assert acc[0] == pytest.approx(HOME[0] + LIMITS.max_translation_step)
    edge = HOME.copy()
    edge[2] = LIMITS.workspace_lower[2] + 0.01
    low = edge - [0, 0, 0.02, 0, 0, 0, 0]
    acc, out, flags = filter_commands(low[:6], low[6], edge)
    assert out == CLAMPED and flags == WORKSPACE and acc[2] == LIMITS.workspace_lower[2]
    tilted = HOME.copy()
    tilted[4] = LIMITS.cone_angle + 0.1
    prev = HOME.copy()
    prev[4] = LIMITS.cone_angle - 0.05
    acc, out, flags = filter_commands(tilted[:6], tilted[6], prev)
    assert out == CLAMPED and flags == CONE and is_safe(acc, prev)
    fine = HOME + [0.01, 0, 0, 0, 0, 0.05, 0]
    acc, out, flags = filter_commands(fine[:6], fine[6], HOME)
    assert out == ACCEPTED and flags == 0 and np.allclose(acc, fine)


def test_filter_system_outputs_accepted_and_status_without_delay():
    builder = DiagramBuilder()
    proposal = HOME + [0.06, 0, 0, 0, 0, 0, 0]
    target = builder.AddSystem(ConstantVectorSource(proposal[:6]))
    grip = builder.AddSystem(ConstantVectorSource([1.0]))  # beyond the stroke
    filt = builder.AddSystem(SafetyFilter(HOME))
    builder.Connect(target.get_output_port(), filt.GetInputPort("proposed_tcp_target"))
    builder.Connect(grip.get_output_port(), filt.GetInputPort("proposed_gripper_target"))
    simulator = Simulator(builder.Build())
    context = filt.GetMyContextFromRoot(simulator.get_context())
    x0 = filt.GetOutputPort("tcp_target").Eval(context)[0]
    assert x0 == pytest.approx(HOME[0] + 0.03)  # clamped step, visible at once
    assert filt.GetOutputPort("gripper_target").Eval(context)[0] == LIMITS.gripper_max
    assert filt.GetOutputPort("status").Eval(context)[0] == CLAMPED
    simulator.AdvanceTo(0.15)  # stored at 0.0 and 0.1: two rate-limited steps
    assert filt.GetOutputPort("tcp_target").Eval(context)[0] == pytest.approx(HOME[0] + 0.06)
    # Position reached: only the gripper opening is still clamped.
    assert list(filt.GetOutputPort("status").Eval(context)) == [CLAMPED, GRIPPER]


def test_gripper_saturation_is_clamped_without_a_flag():
    """R4 / R22: a "closed" command regressed to -1 mm is saturated silently, so it passes
    the checks; one beyond the saturation band is a flagged clamp and fails them."""
    slightly = HOME.copy()
    slightly[6] = LIMITS.gripper_min - 0.5 * LIMITS.gripper_saturation
    acc, out, flags = filter_commands(slightly[:6], slightly[6], HOME)
    assert out == ACCEPTED and flags == 0 and acc[6] == LIMITS.gripper_min
    assert np.array_equal(acc[:6], slightly[:6]) and is_safe(acc, HOME)
    assert passes(slightly[:6], slightly[6], HOME)
    far = HOME.copy()
    far[6] = LIMITS.gripper_min - 2 * LIMITS.gripper_saturation
    acc, out, flags = filter_commands(far[:6], far[6], HOME)
    assert out == CLAMPED and flags == GRIPPER and acc[6] == LIMITS.gripper_min
    assert not passes(far[:6], far[6], HOME)


def test_filter_runs_once_per_decision_not_at_every_plant_step():
    """R4 filter, once per decision: the station reads the accepted command at every 2 ms
    step; between decisions the filter's result must come from the cache (its outputs do not
    depend on time)."""
    from pydrake.systems.framework import LeafSystem

    class Counting(SafetyFilter):
        calls = 0

        def _filter(self, context):
            Counting.calls += 1
            return super()._filter(context)

    class PlantRateReader(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareVectorInputPort("command", 6)
            self.DeclarePeriodicPublishEvent(0.002, 0.0, self._read)

        def _read(self, context):
            self.get_input_port().Eval(context)

    class DecisionState(LeafSystem):
        """A command source like the ResidualActor: outputs that are discrete state.
        (ConstantVectorSource's output depends on time, which defeats any cache.)"""

        def __init__(self, value):
            super().__init__()
            self.DeclareStateOutputPort("y", self.DeclareDiscreteState(value))

    builder = DiagramBuilder()
    target = builder.AddSystem(DecisionState(HOME[:6]))
    grip = builder.AddSystem(DecisionState(HOME[6:]))
    filt = builder.AddSystem(Counting(HOME))
    reader = builder.AddSystem(PlantRateReader())
    builder.Connect(target.get_output_port(), filt.GetInputPort("proposed_tcp_target"))
    builder.Connect(grip.get_output_port(), filt.GetInputPort("proposed_gripper_target"))
    builder.Connect(filt.GetOutputPort("tcp_target"), reader.get_input_port())
    Simulator(builder.Build()).AdvanceTo(1.0)  # 500 reads, 10 decisions
    assert Counting.calls <= 2 * 11
