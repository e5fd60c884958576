"""WrenchFilter (R1) and ResidualActor (R13-R17), each alone in a tiny diagram."""

import numpy as np
import pytest
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Sine

from forcerft_drake.actions import ActionNormalizer, compose_proposal, residual_bound
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.prior.demo_data import PriorStats
from forcerft_drake.residual_features import (
    ACTOR_INPUT_DIM,
    DT_REF,
    INPUT_MASKS,
    wrench_increment,
)
from forcerft_drake.residual_policy import ResidualPolicyNet
from forcerft_drake.systems.residual_actor import ResidualActor, split_decision
from forcerft_drake.systems.wrench_filter import WrenchFilter, smoothing_factor

STATS = PriorStats(
    state_mean=np.array([0.5, 0.0, 0.2, 0.0, 0.0, 0.0, 0.02]), state_std=np.full(7, 0.1),
    wrench_mean=np.zeros(6), wrench_std=np.array([2.0, 2.0, 5.0, 0.2, 0.2, 0.1]),
    action=ActionNormalizer(np.r_[np.zeros(6), 0.02], np.r_[[0.01] * 3, [0.05] * 3, 0.01]),
    instruction="test", task="test")
STATE = np.array([0.52, 0.01, 0.21, 3.1, 0.02, -0.01, 0.021])


def test_wrench_filter_is_an_8hz_first_order_low_pass():
    """R1: a unit step reaches 1 - 1/e after one time constant 1/(2 pi 8 Hz); starts at 0."""
    builder = DiagramBuilder()
    step = builder.AddSystem(ConstantVectorSource(np.ones(6)))
    lowpass = builder.AddSystem(WrenchFilter(0.002))
    builder.Connect(step.get_output_port(), lowpass.get_input_port())
    simulator = Simulator(builder.Build())
    context = lowpass.GetMyContextFromRoot(simulator.get_context())
    assert np.all(lowpass.get_output_port().Eval(context) == 0)
    simulator.AdvanceTo(1 / (2 * np.pi * 8))
    y = lowpass.get_output_port().Eval(context)
    assert y == pytest.approx(np.full(6, 1 - np.exp(-1)), abs=0.02)
    assert smoothing_factor(0.002) == pytest.approx(1 - np.exp(-2 * np.pi * 8 * 0.002))


def test_wrench_increment_rule():
    """R14: scaled by dt_ref over the real interval; zero at a segment's first decision."""
    w0, w1 = np.zeros(6), np.arange(6.0)
    assert np.all(wrench_increment(w1, 1.0, w0, 0.0, has_previous=False) == 0)
    assert np.allclose(wrench_increment(w1, 0.2, w0, 0.1, True), w1)
    assert np.allclose(wrench_increment(w1, 0.3, w0, 0.1, True), w1 * DT_REF / 0.2)


def _actor_diagram(network=None, base=(0.0,) * 6, gripper=0.03, takeover=0.0,
                   input_mask="full"):
    builder = DiagramBuilder()
    actor = builder.AddSystem(ResidualActor(STATS, np.r_[STATE[:6], 0.02], network,
                                            input_mask))
    sources = {"tcp_state": STATE, "base_command": base, "base_gripper": [gripper],
               "takeover": [takeover], "selection": [1.0, 3.0, 4.0]}
    for name, value in sources.items():
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(),
                        actor.GetInputPort(name))
    # A wrench that changes between decisions, so dw is non-zero.
    sine = builder.AddSystem(Sine(np.full(6, 3.0), np.full(6, 2.0), np.zeros(6)))
    builder.Connect(sine.get_output_port(0), actor.GetInputPort("wrench"))
    return builder.Build(), actor


def _outputs(diagram, actor, t):
    simulator = Simulator(diagram)
    simulator.AdvanceTo(t)
    context = actor.GetMyContextFromRoot(simulator.get_context())
    return {name: np.array(actor.GetOutputPort(name).Eval(context))
            for name in ("tcp_target", "gripper_target", "residual", "wrench_increment",
                         "decision")}


def test_zero_initialized_actor_executes_the_prior():
    """R15/R17: the zero output layer gives proposals equal to the prior's base command."""
    base = np.array([0.3, -0.2, 0.1, 0.5, -0.4, 0.2])
    net = ResidualPolicyNet(residual_bound(STATS.action.std))
    plain = _outputs(*_actor_diagram(None, base), 0.35)
    with_net = _outputs(*_actor_diagram(net, base), 0.35)
    expected = compose_proposal(base, np.zeros(6), STATE, 0.03, STATS.action)
    assert np.allclose(plain["tcp_target"], expected[:6])
    assert np.array_equal(plain["tcp_target"], with_net["tcp_target"])
    assert with_net["gripper_target"][0] == pytest.approx(0.03)  # follows the base (R17)
    assert np.any(with_net["wrench_increment"] != 0)
    record = split_decision(with_net["decision"])
    assert record["count"][0] == 4 and record["t"][0] == pytest.approx(0.3)  # 0, .1, .2, .3
    assert np.array_equal(record["b"], base) and np.array_equal(record["s"], STATE)
    assert np.array_equal(record["command"][:6], with_net["tcp_target"])
    assert np.array_equal(record["selection"], [1, 3, 4])


def test_residual_is_bounded_and_applied_in_normalized_coordinates():
    """R15/R16: |pi| <= c_res; the proposal is b + pi converted with the same state."""
    c_res = residual_bound(STATS.action.std)
    net = ResidualPolicyNet(c_res)
    torch.nn.init.constant_(net.body[-1].bias, 50.0)  # saturate tanh
    out = _outputs(*_actor_diagram(net), 0.15)
    assert np.allclose(out["residual"], c_res, atol=1e-6)
    expected = compose_proposal(np.zeros(6), out["residual"], STATE, 0.03, STATS.action)
    assert np.allclose(out["tcp_target"], expected[:6])


def test_no_base_command_holds_and_takeover_holds():
    """R20: NaN base (no chunk) is no decision; the initial command is held."""
    for kwargs in ({"base": np.full(6, np.nan)}, {"takeover": 1.0}):
        out = _outputs(*_actor_diagram(**kwargs), 0.35)
        assert np.allclose(out["tcp_target"], STATE[:6])
        assert np.all(out["residual"] == 0)


def test_input_masks_remove_wrist_feedback():
    """R30 ablations: no_dw zeroes dw; no_wrist zeroes w and dw in z_n."""
    _, actor = _actor_diagram(input_mask="no_wrist")
    z = actor.actor_input(STATE, np.ones(6), np.ones(6), np.ones(6))
    assert z.shape == (ACTOR_INPUT_DIM,) and np.all(z[7:19] == 0) and np.all(z[19:] == 1)
    assert np.all(INPUT_MASKS["no_dw"][13:19] == 0) and INPUT_MASKS["no_dw"][:13].all()


def test_weights_swap_and_wrong_shapes_are_refused():
    net = ResidualPolicyNet(0.05)
    _, actor = _actor_diagram(net)
    other = ResidualPolicyNet(0.05)
    torch.nn.init.constant_(other.body[-1].bias, 1.0)
    actor.set_actor_weights(other.state_dict())
    assert np.all(actor.residual(np.zeros(ACTOR_INPUT_DIM)) > 0)
    wrong = ResidualPolicyNet(0.05, input_dim=ACTOR_INPUT_DIM - 1).state_dict()
    with pytest.raises(ForceRFTError, match="do not fit"):
        actor.set_actor_weights(wrong)
