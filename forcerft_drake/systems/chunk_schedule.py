"""The chunk-scheduling rules R9-R11, as a plain state machine.

The ChunkScheduler LeafSystem keeps one ``ChunkSchedule`` in its abstract state and calls it
at each decision; keeping the rules free of Drake lets tests drive them on a scripted clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

F_MODEL = 30.0  # Hz, model timebase f_m (R5, R9)
HORIZON = 50  # H actions per chunk (R5)
DISPATCH_BUDGET = 8  # M controller-accepted dispatches per chunk (R10)
REQUEST_WHEN_REMAINING = 7  # L (R10)
# ceil() of a product of floats: 30 * 0.1 is 3.0000000000000004, which must be slot 3.
_SLOT_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Chunk:
    """A prior result: H normalized actions relative to the request state (R5)."""

    request_id: int
    t_ref: float  # observation time of the request (s)
    request_state: np.ndarray  # s_req (7)
    actions: np.ndarray  # (H, 7)


@dataclass(frozen=True)
class Selection:
    chunk: Chunk
    slot: int


@dataclass(frozen=True)
class ChunkSchedule:
    """Immutable; every rule returns the next schedule (and what it decided)."""

    active: Chunk | None = None
    dispatched: int = 0
    pending: int | None = None  # id of the outstanding request
    next_request_id: int = 0
    requests: tuple = field(default_factory=tuple)  # (id, t) of requests issued, newest last

    def _request(self, t: float) -> ChunkSchedule:
        """Issue an asynchronous request unless one is pending (R10)."""
        if self.pending is not None:
            return self
        rid = self.next_request_id
        return replace(self, pending=rid, next_request_id=rid + 1,
                       requests=self.requests + ((rid, t),))

    def select(self, t_sel: float) -> tuple[ChunkSchedule, Selection | None]:
        """Slot j(n) = ceil(f_m (t_sel - t_ref)) of the active chunk (R9). An expired chunk
        (j >= H) or a spent budget (M accepted dispatches, R10) is dropped and replanning is
        requested; ``None`` means there is no action to dispatch now."""
        schedule = self
        if schedule.active is not None:
            slot = math.ceil(F_MODEL * (t_sel - schedule.active.t_ref) - _SLOT_TOLERANCE)
            slot = max(slot, 0)
            if slot < HORIZON and schedule.dispatched < DISPATCH_BUDGET:
                return schedule, Selection(schedule.active, slot)
            schedule = replace(schedule, active=None, dispatched=0)
        return schedule._request(t_sel), None

    def record_dispatch(self, accepted: bool, t: float) -> ChunkSchedule:
        """Count a controller-accepted dispatch (R10); request asynchronously when at most L
        remain and none is pending."""
        if self.active is None or not accepted:
            return self
        schedule = replace(self, dispatched=self.dispatched + 1)
        if DISPATCH_BUDGET - schedule.dispatched <= REQUEST_WHEN_REMAINING:
            schedule = schedule._request(t)
        return schedule

    def receive(self, chunk: Chunk) -> ChunkSchedule:
        """A fresh result for the pending request replaces the active chunk, even before its
        budget is spent (R10); results of invalidated requests are dropped (R11)."""
        if chunk.request_id != self.pending:
            return self
        return replace(self, active=chunk, dispatched=0, pending=None)

    def takeover(self) -> ChunkSchedule:
        """Invalidate the active chunk and any outstanding request (R11)."""
        return replace(self, active=None, dispatched=0, pending=None)

    def release(self, t: float) -> ChunkSchedule:
        """Start inference from a fresh observation (R11)."""
        return replace(self, active=None, dispatched=0, pending=None)._request(t)
