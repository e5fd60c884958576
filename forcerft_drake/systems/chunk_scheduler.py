"""ChunkScheduler: dispatches prior chunks at the 10 Hz decisions (R9-R12).

Event order matters here. At one tick Drake applies all unrestricted updates (this
scheduler's, the MotionPrior's) on the pre-update state, and *then* the discrete updates
(the ResidualActor's, the SafetyFilter's), which see the post-unrestricted state. The update
therefore stores the tick's decision (its time and selection), and ``base_command`` returns
that stored decision when it is read at the same tick. So the actor executes exactly the
chunk and slot the scheduler counted, with no decision of delay. A result the MotionPrior
publishes at this tick is received at the next one. Read at any other time, the output is
the decision the inputs would give then. The acceptance of the previous dispatch must come
from a state-derived output (the SafetyFilter's ``accepted``), so no algebraic loop forms.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from forcerft_drake.actions import ActionNormalizer, reanchor
from forcerft_drake.systems.chunk_schedule import ChunkSchedule, Selection
from forcerft_drake.systems.motion_prior import Message

DECISION_PERIOD = 0.1  # s, nominal 10 Hz (R17)


class ChunkScheduler(LeafSystem):
    """Inputs ``tcp_state`` (7), ``chunk`` (Message from the MotionPrior), ``takeover`` (1:
    1 while a human has control), ``dispatch_accepted`` (1: whether the controller accepted
    the previous dispatch, R4/R10). Outputs ``base_command`` (6: b_n, R12), ``base_gripper``
    (1: m), ``selection`` (3: valid, chunk request id, slot) and ``request`` (Message). With
    no chunk to dispatch (waiting for the prior, or during a takeover) base command and
    gripper are NaN: downstream holds the existing command, which is no new decision (R20)."""

    def __init__(self, normalizer: ActionNormalizer, period: float = DECISION_PERIOD):
        super().__init__()
        self._normalizer = normalizer
        self._tcp_state = self.DeclareVectorInputPort("tcp_state", 7)
        self._chunk = self.DeclareAbstractInputPort("chunk", AbstractValue.Make(Message()))
        self._takeover = self.DeclareVectorInputPort("takeover", 1)
        self._accepted = self.DeclareVectorInputPort("dispatch_accepted", 1)
        self._state = self.DeclareAbstractState(AbstractValue.Make(
            {"schedule": ChunkSchedule(), "in_takeover": False, "awaiting": False}))
        # One cached decision per context; the three vector outputs read it.
        self._decision = self.DeclareAbstractOutputPort(
            "decision", lambda: AbstractValue.Make((None, None)), self._calc_decision)
        self.DeclareVectorOutputPort("base_command", 6, self._calc_base)
        self.DeclareVectorOutputPort("base_gripper", 1, self._calc_gripper)
        self.DeclareVectorOutputPort("selection", 3, self._calc_selection)
        self.DeclareAbstractOutputPort("request", lambda: AbstractValue.Make(Message()),
                                       self._calc_request,
                                       {self.abstract_state_ticket(self._state)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    def _decide(self, context) -> tuple[dict, Selection | None]:
        """The decision at the current time from the stored state and the inputs (pure)."""
        memory = context.get_abstract_state(self._state).get_value()
        t = context.get_time()
        schedule: ChunkSchedule = memory["schedule"]
        if memory["awaiting"]:
            schedule = schedule.record_dispatch(self._accepted.Eval(context)[0] > 0.5, t)
        takeover = self._takeover.Eval(context)[0] > 0.5
        if takeover and not memory["in_takeover"]:
            schedule = schedule.takeover()
        elif not takeover and memory["in_takeover"]:
            schedule = schedule.release(t)
        chunk = self._chunk.Eval(context).chunk
        if chunk is not None:
            schedule = schedule.receive(chunk)
        selection = None
        if not takeover:
            schedule, selection = schedule.select(t)
        return ({"schedule": schedule, "in_takeover": takeover,
                 "awaiting": selection is not None}, selection)

    def _calc_decision(self, context, output):
        """(selection, b_n, base gripper) of the decision at the current time."""
        memory = context.get_abstract_state(self._state).get_value()
        if abs(memory.get("decided_at", -1.0) - context.get_time()) < 1e-9:
            selection = memory["selection"]  # this tick's stored decision (module doc)
        else:
            _, selection = self._decide(context)
        base = None
        if selection is not None:
            chunk = selection.chunk
            base = reanchor(chunk.actions[selection.slot], chunk.request_state,
                            self._tcp_state.Eval(context), self._normalizer)
        output.set_value((selection, base))

    def _calc_base(self, context, output):
        _, base = self._decision.Eval(context)
        output.SetFromVector(np.full(6, np.nan) if base is None else base[0])

    def _calc_gripper(self, context, output):
        _, base = self._decision.Eval(context)
        output.SetFromVector([np.nan if base is None else float(base[1])])

    def _calc_selection(self, context, output):
        selection, _ = self._decision.Eval(context)
        if selection is None:
            output.SetFromVector([0.0, -1.0, -1.0])
        else:
            output.SetFromVector([1.0, selection.chunk.request_id, selection.slot])

    def _calc_request(self, context, output):
        schedule = context.get_abstract_state(self._state).get_value()["schedule"]
        request = None
        if schedule.pending is not None:
            request = next(r for r in schedule.requests if r[0] == schedule.pending)
        output.set_value(Message(request=request))

    def _update(self, context, state):
        memory, selection = self._decide(context)
        memory.update(decided_at=context.get_time(), selection=selection)
        state.get_mutable_abstract_state(self._state).set_value(memory)
