"""The scripted corrective operator (R11, R30): explicit takeover criteria (force, rim,
stall) after the grace period, corrections toward the true axis, release when inside."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from forcerft_drake.tasks.insertion_operator import InsertionOperator

TCP = np.array([0.5, 0.0, 0.1, np.pi, 0.0, 0.0, 0.0])
GOAL = (0.5, 0.0)
ENTRY, TIP = 0.025, 0.03  # entry height; tip 3 cm below the object's origin


def _run(object_xyz, t, wrench=(0.0,) * 6):
    builder = DiagramBuilder()
    operator = builder.AddSystem(InsertionOperator(TCP, GOAL, ENTRY, 0.0, 0.0, 4, TIP))
    for name, value in (("tcp_state", TCP), ("wrench", wrench),
                        ("held_object_pose", np.r_[object_xyz, np.pi, 0.0, 0.0])):
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(),
                        operator.GetInputPort(name))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(t)
    context = operator.GetMyContextFromRoot(simulator.get_context())
    return (operator.GetOutputPort("takeover").Eval(context)[0],
            np.array(operator.GetOutputPort("target").Eval(context)),
            operator.takeover_cause(context), operator.takeovers(context))


def test_stuck_on_the_rim_triggers_a_takeover_that_lifts_and_centres():
    rim = [0.5 + 0.004, 0.0, ENTRY + TIP + 0.002]  # 4 mm off, 2 mm above the entry
    assert _run(rim, 1.95)[0] == 0  # the grace period
    takeover, target, cause, count = _run(rim, 2.05)
    assert takeover == 1 and cause == "rim" and count == 1
    assert target[0] == pytest.approx(TCP[0] - 0.002)  # at most 2 mm toward the axis
    assert target[2] > TCP[2]  # lifted to the clearance height


def test_excessive_force_and_release_when_inside():
    centred_above = [0.5, 0.0, ENTRY + TIP + 0.02]
    takeover, _, cause, _ = _run(centred_above, 2.55, wrench=np.r_[0, 0, 30.0, 0, 0, 0])
    assert takeover == 1 and cause == "force"
    inside = [0.5, 0.0, ENTRY + TIP - 0.006]
    takeover, _, _, count = _run(inside, 2.55, wrench=np.r_[0, 0, 30.0, 0, 0, 0])
    assert takeover == 0 and count == 1  # took over, found it inside, released at once


def test_no_progress_for_the_stall_time():
    far = [0.55, 0.0, 0.2]
    assert _run(far, 5.95)[0] == 0
    takeover, _, cause, _ = _run(far, 6.05)
    assert takeover == 1 and cause == "stall"


def test_going_down_beside_the_fixture_triggers_at_once():
    beside = [0.5 + 0.03, 0.0, ENTRY + TIP - 0.005]  # 3 cm off, below the entry
    assert _run(beside, 1.95)[0] == 0  # the grace period
    takeover, target, cause, _ = _run(beside, 2.05)
    assert takeover == 1 and cause == "beside"
    assert target[2] > TCP[2] and target[0] == pytest.approx(TCP[0] - 0.002)
