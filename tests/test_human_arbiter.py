"""HumanArbiter (R11, R21, R24) with the ResidualActor and a scripted fake operator, alone in
a tiny diagram: immediate hand-over, the fixed pre-takeover base target re-expressed at the
human decision pose, segments and the hold after a release."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Sine
from test_residual_actor import STATE, STATS

from forcerft_drake.actions import POSE, compose_proposal, from_model, to_model
from forcerft_drake.systems.human_arbiter import HumanArbiter
from forcerft_drake.systems.operator_base import Operator
from forcerft_drake.systems.residual_actor import ResidualActor, split_decision

HUMAN_TARGET = np.r_[STATE[:3] + [0.01, 0.0, -0.01], STATE[3:6], 0.03]
BASE = np.array([0.3, -0.2, 0.1, 0.05, -0.04, 0.02])


class WindowOperator(Operator):
    """Takes over at decisions in [start, stop) and commands a fixed target."""

    def __init__(self, initial, start, stop):
        super().__init__(initial)
        self.start, self.stop = start, stop

    def decide(self, context, t, s, w, in_control, target, memory):
        control = self.start - 1e-9 <= t < self.stop - 1e-9
        return control, (HUMAN_TARGET if control else target)


@pytest.fixture(scope="module")
def loop():
    builder = DiagramBuilder()
    initial = np.r_[STATE[:6], 0.02]
    actor = builder.AddSystem(ResidualActor(STATS, initial))
    arbiter = builder.AddSystem(HumanArbiter(STATS.action, initial))
    operator = builder.AddSystem(WindowOperator(initial, 0.3, 0.6))
    state = builder.AddSystem(ConstantVectorSource(STATE))
    sine = builder.AddSystem(Sine(np.full(6, 3.0), np.full(6, 2.0), np.zeros(6)))
    for system in (actor, operator):
        builder.Connect(state.get_output_port(), system.GetInputPort("tcp_state"))
        builder.Connect(sine.get_output_port(0), system.GetInputPort("wrench"))
    for name, value in (("base_command", BASE), ("base_gripper", [0.03]),
                        ("selection", [1.0, 0.0, 1.0])):
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(),
                        actor.GetInputPort(name))
    builder.Connect(arbiter.GetOutputPort("takeover"), actor.GetInputPort("takeover"))
    for name in ("takeover", "target", "decision"):
        builder.Connect(operator.GetOutputPort(name),
                        arbiter.GetInputPort(f"operator_{name}"))
    for name in ("tcp_target", "gripper_target", "decision"):
        builder.Connect(actor.GetOutputPort(name), arbiter.GetInputPort(f"actor_{name}"))
    simulator = Simulator(builder.Build())
    return simulator, actor, arbiter


def _at(loop, t):
    simulator, actor, arbiter = loop
    simulator.AdvanceTo(t)
    root = simulator.get_context()
    a, b = actor.GetMyContextFromRoot(root), arbiter.GetMyContextFromRoot(root)
    return {"forwarded": np.r_[arbiter.GetOutputPort("tcp_target").Eval(b),
                               arbiter.GetOutputPort("gripper_target").Eval(b)],
            "arbiter": list(arbiter.GetOutputPort("arbiter").Eval(b)),
            "takeover": arbiter.GetOutputPort("takeover").Eval(b)[0],
            "human_base": np.array(arbiter.GetOutputPort("human_base").Eval(b)),
            "base_target": np.array(arbiter.GetOutputPort("base_target").Eval(b)),
            "decision": split_decision(actor.GetOutputPort("decision").Eval(a))}


def test_r11_r21_r24_takeover_and_release(loop):
    autonomous = compose_proposal(BASE, np.zeros(6), STATE, 0.03, STATS.action)
    before = _at(loop, 0.25)
    assert before["arbiter"] == [0, 0] and before["takeover"] == 0
    assert np.allclose(before["forwarded"], autonomous)

    during = _at(loop, 0.35)  # the operator took over at 0.3: forwarded at once
    assert during["arbiter"] == [1, 1] and during["takeover"] == 1
    assert np.array_equal(during["forwarded"], HUMAN_TARGET)
    # The actor decided at 0.3 (it saw the takeover only at 0.4); that decision was never
    # executed, so the frozen base target is that of its decision at 0.2.
    assert during["decision"]["count"][0] == 4
    expected = from_model(np.r_[BASE, 0.0], STATE, STATS.action)
    assert np.allclose(during["base_target"][:6], expected[POSE])
    assert during["base_target"][6] == pytest.approx(0.03)
    # R24: the fixed base target re-expressed at the human decision pose.
    assert np.allclose(during["human_base"],
                       to_model(during["base_target"], STATE, STATS.action)[POSE])

    still = _at(loop, 0.55)  # the actor holds during the takeover: no new decisions
    assert still["decision"]["count"][0] == 4 and still["arbiter"] == [1, 1]

    released = _at(loop, 0.65)  # released at 0.6: new segment, last human command held
    assert released["arbiter"] == [0, 2] and released["takeover"] == 0
    assert np.array_equal(released["forwarded"], HUMAN_TARGET)

    resumed = _at(loop, 0.75)  # the actor decided again at 0.7
    assert resumed["decision"]["count"][0] == 5
    assert np.allclose(resumed["forwarded"], autonomous)
    assert np.all(resumed["decision"]["dw"] == 0)  # R14: first decision of the segment
