"""The MotionPrior's worker mode (paced stations, issue 12): the policy runs off the diagram's
thread, so a slow chunk stalls no other event; the chunk keeps its observation time as t_ref
and the scheduler's slot selection skips the inference time (R5, R9); the frame check holds
the query on stale frames (R4, R20: no new decision)."""

import threading
import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from test_scheduler_systems import wire

from forcerft_drake.systems.chunk_schedule import HORIZON

INFERENCE = 0.12  # s: longer than a decision period, as the force prior is on a busy CPU


class SlowPolicy:
    """Sleeps (releasing the GIL, as torch's kernels do) and records its calls' threads."""

    def __init__(self, seconds=INFERENCE, fail=False):
        self.seconds, self.fail = seconds, fail
        self.observations, self.threads = [], []

    def __call__(self, observation):
        self.observations.append(observation)
        self.threads.append(threading.current_thread().name)
        time.sleep(self.seconds)
        if self.fail:
            raise RuntimeError("the prior failed")
        actions = np.zeros((HORIZON, 7))
        actions[:, 0] = 0.001 * np.arange(HORIZON)
        actions[:, 6] = 0.05
        return actions


class Ticks(LeafSystem):
    """The station's stand-in: the wall-clock time of a 4 ms tick."""

    def __init__(self):
        super().__init__()
        self.wall = []
        self.DeclarePeriodicPublishEvent(0.004, 0.0, lambda c: self.wall.append(
            time.perf_counter()))


def build(policy, latency=None, takeover_times=None):
    builder = DiagramBuilder()
    prior, scheduler = wire(builder, policy, latency, np.zeros(6), 1.0, takeover_times)
    ticks = builder.AddSystem(Ticks())
    simulator = Simulator(builder.Build())
    simulator.set_target_realtime_rate(1.0)  # paced, as the hardware station runs
    simulator.Initialize()
    return simulator, prior, scheduler, ticks


def selection_at(simulator, scheduler, t=None):
    """What a consumer sees at the decision tick ``t`` (as tests/test_scheduler_systems)."""
    if t is not None:
        simulator.AdvanceTo(t - 1e-6)
    context = scheduler.GetMyContextFromRoot(simulator.get_context())
    return scheduler.GetOutputPort("selection").Eval(context)


def test_a_slow_chunk_stalls_no_tick_and_its_slot_skips_the_inference_time():
    policy = SlowPolicy(seconds=0.2)
    simulator, prior, scheduler, ticks = build(policy)
    assert prior.in_worker
    simulator.AdvanceTo(1.0)
    prior.finish()
    # Every inference ran off the diagram's thread, one at a time.
    assert policy.threads and set(policy.threads) == {"forcerft-motion-prior"}
    # The 4 ms ticks kept going while chunks were computed: in the diagram's thread each
    # chunk would leave a 200 ms gap (a loaded machine alone can leave some tens of ms).
    gaps = np.diff(ticks.wall)
    assert gaps.max() < 0.15, gaps.max()
    # R9: the chunk of the request observed at t_ref is dispatched at slot
    # ceil(30 (t_sel - t_ref)), so the first decision after a 120 ms inference skips it.
    context = scheduler.GetMyContextFromRoot(simulator.get_context())
    schedule = context.get_abstract_state(0).get_value()["schedule"]
    chunk = schedule.active
    assert chunk is not None
    assert chunk.t_ref == pytest.approx(policy.observations[chunk.request_id]["time"])
    first = policy.observations[0]["time"]
    assert first == pytest.approx(0.01)  # seen at the worker's first poll after t = 0
    assert prior.timing()["chunks"] >= 2
    assert min(prior.chunk_seconds) >= 0.2


def test_the_first_dispatch_waits_for_the_real_inference():
    policy = SlowPolicy()
    simulator, prior, scheduler, _ = build(policy)
    assert selection_at(simulator, scheduler, 0.1)[0] == 0  # done near 0.13 s: not yet
    selection = selection_at(simulator, scheduler, 0.2)
    prior.finish()
    # Observed at 0.01, done near 0.13, published at the next poll, dispatched at 0.2:
    # slot ceil(30 (0.2 - 0.01)) = 6.
    assert selection[0] == 1 and selection[1] == 0 and selection[2] == 6


def test_a_chunk_finished_after_a_takeover_is_never_dispatched():
    """R11: the takeover at 0.05 s invalidates the request being computed; its result,
    published at about 0.13 s, is dropped, and the release at 0.35 s is served by a fresh
    observation taken after it."""
    policy = SlowPolicy()
    simulator, prior, scheduler, _ = build(policy, takeover_times=(0.05, 0.35))
    assert selection_at(simulator, scheduler, 0.3)[0] == 0  # in takeover
    selection = selection_at(simulator, scheduler, 0.6)
    prior.finish()
    assert policy.observations[0]["time"] < 0.05  # the invalidated request's
    # One inference at a time, one per request in order: observation k is request k's.
    assert selection[0] == 1 and selection[1] >= 1
    assert policy.observations[int(selection[1])]["time"] > 0.35


def test_stale_frames_hold_the_query_until_they_are_fresh():
    policy = SlowPolicy(seconds=0.01)
    simulator, prior, scheduler, _ = build(policy)
    fresh = {"now": False}
    prior.set_frame_check(lambda: fresh["now"])
    simulator.AdvanceTo(0.3)
    assert policy.observations == []  # never queried on a stale frame
    assert prior.stale_holds > 0
    assert selection_at(simulator, scheduler)[0] == 0  # the decision holds
    fresh["now"] = True
    simulator.AdvanceTo(0.6)
    prior.finish()
    assert policy.observations and policy.observations[0]["time"] >= 0.3
    assert selection_at(simulator, scheduler)[0] == 1


def test_a_failing_policy_raises_in_the_diagram_thread():
    simulator, prior, _, _ = build(SlowPolicy(seconds=0.0, fail=True))
    with pytest.raises(RuntimeError, match="the prior failed"):
        simulator.AdvanceTo(0.2)


def test_the_simulated_latency_path_is_untouched():
    """Without worker mode the policy runs in the poll and the latency is simulated."""
    policy = SlowPolicy(seconds=0.0)
    simulator, prior, scheduler, _ = build(policy, latency=0.05)
    simulator.set_target_realtime_rate(0.0)
    selection = selection_at(simulator, scheduler, 0.2)
    assert not prior.in_worker
    assert policy.threads[0] == threading.main_thread().name
    assert policy.observations[0]["time"] == pytest.approx(1 / 30)
    assert selection[2] == 5  # as in tests/test_scheduler_systems.py
