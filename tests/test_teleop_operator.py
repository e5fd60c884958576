"""TeleopOperator with recorded SpaceMouse and keyboard reports (no device here): takeover
and gripper toggles, axis scaling to TCP target increments at 10 Hz (R11, R24)."""

import json
import os

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from forcerft_drake.hardware.teleop_devices import Keyboard, RecordedReports, keys_to_report
from forcerft_drake.systems.teleop_operator import GRIPPER_OPEN, TeleopOperator, apply_axes

STATE = np.array([0.5, 0.0, 0.2, np.pi, 0.0, 0.0, 0.02])
IDLE = ([0.0] * 6, [0, 0])


def _operator(reports, t):
    builder = DiagramBuilder()
    operator = builder.AddSystem(TeleopOperator(STATE, RecordedReports(reports)))
    builder.Connect(builder.AddSystem(ConstantVectorSource(STATE)).get_output_port(),
                    operator.GetInputPort("tcp_state"))
    builder.Connect(builder.AddSystem(ConstantVectorSource(np.zeros(6))).get_output_port(),
                    operator.GetInputPort("wrench"))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(t)
    return operator, operator.GetMyContextFromRoot(simulator.get_context())


def _run(reports, t):
    operator, context = _operator(reports, t)
    return (operator.GetOutputPort("takeover").Eval(context)[0],
            np.array(operator.GetOutputPort("target").Eval(context)),
            np.array(operator.GetOutputPort("decision").Eval(context)))


def test_button_toggles_and_axis_increments(tmp_path):
    push = ([1.0, 0.0, -0.5, 0.0, 0.0, 0.0], [1, 0])  # takeover + move
    move = ([1.0, 0.0, -0.5, 0.0, 0.0, 0.0], [1, 0])  # button held: no second toggle
    grip = ([0.0] * 6, [0, 1])
    recording = tmp_path / "reports.jsonl"
    recording.write_text("\n".join(json.dumps({"axes": a, "buttons": b})
                                   for a, b in [IDLE, push, move, grip, IDLE]))
    reports = RecordedReports.from_file(recording)._reports
    takeover, target, decision = _run(reports, 0.05)  # tick 0: idle
    assert takeover == 0 and decision[0] == 0
    takeover, target, decision = _run(reports, 0.25)  # ticks 0.1 and 0.2 moved
    assert takeover == 1 and decision[0] == 2
    assert target[0] == pytest.approx(STATE[0] + 2 * 0.05 * 0.1)  # 5 cm/s full deflection
    assert target[2] == pytest.approx(STATE[2] - 2 * 0.025 * 0.1)
    _, target, _ = _run(reports, 0.35)
    assert target[6] == GRIPPER_OPEN  # the gripper button toggled closed -> open
    release = reports[:2] + [IDLE, ([0.0] * 6, [1, 0])]
    takeover, _, _ = _run(release, 0.35)
    assert takeover == 0
    operator, _ = _operator(release + [IDLE, ([0.0] * 6, [1, 0])], 0.55)
    assert operator.takeovers() == 2  # the episode's result counts them


def test_rotation_axes_turn_the_target_in_the_base_frame():
    out = apply_axes(STATE, [0, 0, 0, 0, 0, 1.0], 0.1, 0.05, 0.5, 0.05)
    assert out[5] == pytest.approx(0.05)  # yaw about base z
    assert np.all(apply_axes(STATE, [0.01] * 6, 0.1, 0.05, 0.5, 0.05) == STATE)  # deadzone


def test_keyboard_fallback_reports():
    axes, buttons = keys_to_report("dr g")
    assert list(axes) == [1, 0, 1, 0, 0, 0] and buttons == (1, 1, 0, 0)
    assert keys_to_report("y")[1] == (0, 0, 1, 0) and keys_to_report("n")[1] == (0, 0, 0, 1)
    read_end, write_end = os.pipe()
    os.write(write_end, b"w g")
    keyboard = Keyboard(os.fdopen(read_end))
    axes, buttons = keyboard()
    assert axes[1] == 1 and buttons == (1, 1, 0, 0)
    axes, buttons = keyboard()  # nothing pressed since
    assert not axes.any() and buttons == (0, 0, 0, 0)
    os.close(write_end)


# -- R20's annotation and the prompts between real episodes (issue 12) ----------------------
def test_annotation_buttons_give_the_operators_verdict_latest_wins():
    """R20: buttons 2 and 3 (keys y and n) annotate success and failure, in control or
    not, without taking over; a later press corrects an earlier one."""
    success = ([0.0] * 6, [0, 0, 1, 0])
    failure = ([0.0] * 6, [0, 0, 0, 1])
    operator, context = _operator([IDLE, IDLE], 0.25)
    assert operator.annotation() is None
    operator, context = _operator([IDLE, success, success], 0.25)
    assert operator.annotation() is True  # held: one press
    assert operator.GetOutputPort("takeover").Eval(context)[0] == 0
    operator, _ = _operator([IDLE, success, IDLE, failure], 0.35)
    assert operator.annotation() is False
    two_button = ([0.0] * 6, [0, 1])  # a two-button SpaceMouse annotates at the prompt only
    operator, _ = _operator([IDLE, two_button], 0.25)
    assert operator.annotation() is None


def test_prompts_wait_for_a_press_after_the_prompt():
    """R29's reset and R20's verdict between real episodes: one prompt line each, and
    only a press after it counts (a key typed or a button held before is no answer)."""
    import io

    from forcerft_drake.hardware.teleop_devices import prompt_annotation, prompt_reset

    out = io.StringIO()
    space = ([0.0] * 6, [1, 0, 0, 0])
    held = RecordedReports([space, space, IDLE, IDLE, space])
    assert prompt_reset(held, out, poll=0.0) is True
    assert held._next == 5 and out.getvalue().count("\n") == 1
    assert "initial state" in out.getvalue()
    yes = ([0.0] * 6, [0, 0, 1, 0])
    no = ([0.0] * 6, [0, 0, 0, 1])
    idle4 = ([0.0] * 6, [0, 0, 0, 0])
    assert prompt_annotation(RecordedReports([yes, yes, idle4, no]), out, poll=0.0) is False
    assert prompt_annotation(RecordedReports([idle4, idle4, yes]), out, poll=0.0) is True
    # The keyboard's space at the verdict prompt is no answer; a two-button SpaceMouse
    # answers with its buttons 0 (success) and 1 (failure).
    assert prompt_annotation(RecordedReports([idle4, idle4, space]), out, poll=0.0,
                             timeout=0.05) is None
    assert prompt_annotation(RecordedReports([IDLE, IDLE, ([0.0] * 6, [0, 1])]), out,
                             poll=0.0) is False
    operator = TeleopOperator(STATE, RecordedReports([idle4, idle4, yes]))
    assert operator.prompt_annotation(out) is True and operator.annotation() is True
