"""MotionPrior and ChunkScheduler together in a tiny diagram with a fake policy (R9-R12)."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from forcerft_drake.actions import ActionNormalizer
from forcerft_drake.systems.chunk_schedule import HORIZON
from forcerft_drake.systems.chunk_scheduler import ChunkScheduler
from forcerft_drake.systems.motion_prior import MotionPrior

STATE = np.array([0.5, 0.0, 0.2, np.pi - 0.1, 0.0, 0.3, 0.04])


def fake_policy(observations):
    def policy(observation):
        observations.append(observation)
        actions = np.zeros((HORIZON, 7))
        actions[:, 0] = 0.001 * np.arange(HORIZON)  # slot j moves 1 mm per slot in x
        actions[:, 6] = 0.05  # absolute gripper opening
        return actions
    return policy


def wire(builder, policy, latency, wrench, accepted, takeover_times=None, overlap=True):
    """MotionPrior and ChunkScheduler on constant TCP state, wrench and dispatch acceptance,
    with the takeover on from ``takeover_times[0]`` to ``[1]`` s; returns (prior, scheduler).
    tests/test_motion_prior_worker wires its paced diagram with it too."""
    prior = builder.AddSystem(MotionPrior(policy, latency=latency, overlap=overlap))
    scheduler = builder.AddSystem(ChunkScheduler(ActionNormalizer.identity()))
    state = builder.AddSystem(ConstantVectorSource(STATE))
    wrench = builder.AddSystem(ConstantVectorSource(wrench))
    ok = builder.AddSystem(ConstantVectorSource([accepted]))
    if takeover_times is None:
        takeover = builder.AddSystem(ConstantVectorSource([0.0]))
    else:
        start, end = takeover_times
        times = [0.0, start, end, end + 100]
        values = np.array([[0.0, 1.0, 0.0, 0.0]])
        takeover = builder.AddSystem(TrajectorySource(
            PiecewisePolynomial.ZeroOrderHold(times, values)))
    builder.Connect(scheduler.GetOutputPort("request"), prior.GetInputPort("request"))
    builder.Connect(prior.GetOutputPort("chunk"), scheduler.GetInputPort("chunk"))
    for system in (prior, scheduler):
        builder.Connect(state.get_output_port(), system.GetInputPort("tcp_state"))
    builder.Connect(wrench.get_output_port(), prior.GetInputPort("wrench"))
    builder.Connect(takeover.get_output_port(), scheduler.GetInputPort("takeover"))
    builder.Connect(ok.get_output_port(), scheduler.GetInputPort("dispatch_accepted"))
    return prior, scheduler


def build(takeover_times=None, accepted=1.0, latency=0.05):
    builder = DiagramBuilder()
    observations = []
    _, scheduler = wire(builder, fake_policy(observations), latency,
                        np.array([0, 0, 2.0, 0, 0, 0]), accepted, takeover_times)
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    return simulator, scheduler, observations


def decision(simulator, scheduler, t):
    """Outputs exactly as a consumer sees them at the decision tick t."""
    simulator.AdvanceTo(t - 1e-6)
    context = scheduler.GetMyContextFromRoot(simulator.get_context())
    base = scheduler.GetOutputPort("base_command").Eval(context)
    selection = scheduler.GetOutputPort("selection").Eval(context)
    gripper = scheduler.GetOutputPort("base_gripper").Eval(context)[0]
    return base, selection, gripper


def test_first_chunk_arrives_after_latency_and_slot_follows_r9():
    simulator, scheduler, observations = build()
    base, selection, _ = decision(simulator, scheduler, 0.0 + 1e-6)
    assert selection[0] == 0 and np.all(np.isnan(base))  # nothing to dispatch yet
    base, selection, gripper = decision(simulator, scheduler, 0.2)
    # Requested at t = 0, observed by the prior at 1/30 s, ready at 1/30 + 0.05 s.
    assert len(observations) == 1 and observations[0]["time"] == pytest.approx(1 / 30)
    np.testing.assert_array_equal(observations[0]["wrench"], [0, 0, 2.0, 0, 0, 0])
    # Published at the prior's first poll after that (0.1 s), so the 0.1 s decision still saw
    # none; the 0.2 s decision takes slot ceil(30 (0.2 - 1/30)) = 5.
    assert selection[0] == 1 and selection[2] == 5
    np.testing.assert_allclose(base, [0.005, 0, 0, 0, 0, 0], atol=1e-12)
    assert gripper == pytest.approx(0.05)


def test_budget_and_replanning_request_fresh_chunks():
    simulator, scheduler, observations = build()
    decision(simulator, scheduler, 1.5)
    # One request at start, then one whenever at most L = 7 of M = 8 remain: every chunk
    # is replaced after one accepted dispatch, by the result of the asynchronous request.
    assert len(observations) > 5
    times = [o["time"] for o in observations]
    assert all(b > a for a, b in zip(times, times[1:], strict=False))


def test_rejected_dispatches_spend_no_budget_and_trigger_no_request():
    simulator, scheduler, observations = build(accepted=0.0)
    _, selection, _ = decision(simulator, scheduler, 1.0)
    assert len(observations) == 1  # only the start-up request
    assert selection[0] == 1 and selection[1] == 0  # still the first chunk


def test_takeover_invalidates_and_release_requests_a_fresh_chunk():
    simulator, scheduler, observations = build(takeover_times=(0.45, 0.95))
    _, selection, _ = decision(simulator, scheduler, 0.6)
    assert selection[0] == 0  # no autonomous dispatch during takeover (R11)
    count = len(observations)
    _, selection, _ = decision(simulator, scheduler, 1.2)
    assert len(observations) == count + 1
    assert observations[-1]["time"] > 0.95  # fresh observation after release (t = 1.0333)
    context = scheduler.GetMyContextFromRoot(simulator.get_context())
    newest = context.get_abstract_state(0).get_value()["schedule"].next_request_id - 1
    assert selection[0] == 1 and selection[1] == newest
    assert selection[2] == 5  # ceil(30 (1.2 - 1.0333))
