"""R9-R11 on a scripted clock with a fake prior."""

import numpy as np
import pytest

from forcerft_drake.systems.chunk_schedule import (
    DISPATCH_BUDGET,
    HORIZON,
    REQUEST_WHEN_REMAINING,
    Chunk,
    ChunkSchedule,
)


def fake_chunk(request_id, t_ref):
    return Chunk(request_id, t_ref, np.zeros(7), np.arange(HORIZON * 7.0).reshape(HORIZON, 7))


def started(t_ref=0.0):
    schedule, selection = ChunkSchedule().select(t_ref)
    assert selection is None and schedule.pending == 0  # first decision requests
    return schedule.receive(fake_chunk(0, t_ref))


@pytest.mark.parametrize("dt, slot", [(0.0, 0), (0.001, 1), (0.1, 3), (1 / 30, 1),
                                      (0.2, 6), (0.25, 8)])
def test_r9_slot_is_ceil_of_model_time_since_the_observation(dt, slot):
    schedule = started(t_ref=12.3)
    _, selection = schedule.select(12.3 + dt)
    assert selection.slot == slot


def test_r9_expired_chunk_is_replaced_through_replanning():
    schedule = started()
    _, selection = schedule.select((HORIZON - 1) / 30)
    assert selection.slot == HORIZON - 1
    schedule, selection = schedule.select(HORIZON / 30 + 1e-6)
    assert selection is None and schedule.active is None and schedule.pending == 1


def test_r10_budget_of_m_accepted_dispatches_and_request_at_l_remaining():
    schedule = started()
    t = 0.0
    for k in range(DISPATCH_BUDGET):
        schedule, selection = schedule.select(t)
        assert selection is not None
        schedule = schedule.record_dispatch(True, t)
        remaining = DISPATCH_BUDGET - (k + 1)
        # Requested exactly once, when at most L remained.
        assert (schedule.pending is not None) == (remaining <= REQUEST_WHEN_REMAINING)
        t += 0.1
    assert len(schedule.requests) == 2  # the start-up request and one asynchronous request
    schedule, selection = schedule.select(t)
    assert selection is None  # budget spent, result not back yet: no dispatch


def test_r10_rejected_dispatches_do_not_spend_the_budget():
    schedule = started()
    for _ in range(20):
        schedule = schedule.record_dispatch(False, 0.0)
    assert schedule.dispatched == 0 and schedule.pending is None


def test_r10_fresh_result_replaces_the_active_chunk_before_its_budget_is_spent():
    schedule = started()
    schedule = schedule.record_dispatch(True, 0.1)
    assert schedule.pending == 1
    schedule = schedule.receive(fake_chunk(1, 0.1))
    assert schedule.active.request_id == 1 and schedule.dispatched == 0
    assert schedule.pending is None


def test_r11_takeover_invalidates_chunk_and_request_release_requests_fresh():
    schedule = started().record_dispatch(True, 0.1)
    assert schedule.pending == 1
    schedule = schedule.takeover()
    assert schedule.active is None and schedule.pending is None
    stale = schedule.receive(fake_chunk(1, 0.1))  # the invalidated request answers late
    assert stale.active is None
    schedule = schedule.release(3.0)
    assert schedule.pending == 2 and schedule.requests[-1] == (2, 3.0)
    schedule = schedule.receive(fake_chunk(2, 3.0))
    _, selection = schedule.select(3.1)
    assert selection.chunk.request_id == 2 and selection.slot == 3
