"""What every operator source (scripted operator, SpaceMouse, keyboard) provides to the
HumanArbiter: a takeover request, an absolute target and the record of its latest decision.

Operators decide at the decision ticks like the ResidualActor, with a *discrete* update: a
decision at t_n uses the state measured at t_n and is visible right after t_n, to everyone at
the next tick. (An unrestricted update would run before the actor's discrete update at the
same tick and hand it the new takeover one tick before the scheduler sees it.) Outputs are
discrete state, so the arbiter can forward them without an algebraic loop. What a scripted
operator remembers (timers, progress marks) is a numeric ``memory`` vector in the same
state.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

# Discrete state: takeover (1), target (7), decision record: count, t, s (7), w (6).
TAKEOVER, TARGET, COUNT, T, S, W = 0, slice(1, 8), 8, 9, slice(10, 17), slice(17, 23)
OPERATOR_STATE_SIZE = 23
OPERATOR_DECISION_SIZE = 15  # count, t, s, w


class Operator(LeafSystem):
    """Inputs ``tcp_state`` (7) and ``wrench`` (6, filtered); outputs ``takeover`` (1),
    ``target`` (7: TCP pose + gripper opening) and ``decision`` (count, t_n, s_n, w_n of the
    latest human decision). Subclasses implement ``decide``."""

    period = 0.1

    def __init__(self, initial_command, memory_size: int = 0):
        super().__init__()
        self._tcp_state = self.DeclareVectorInputPort("tcp_state", 7)
        self._wrench = self.DeclareVectorInputPort("wrench", 6)
        initial = np.zeros(OPERATOR_STATE_SIZE + memory_size)
        initial[TARGET] = np.asarray(initial_command, dtype=float)
        self._state = self.DeclareDiscreteState(initial)
        ticket = {self.discrete_state_ticket(self._state)}
        self.DeclareVectorOutputPort("takeover", 1, lambda c, o: o.SetFromVector(
            [c.get_discrete_state(self._state).value()[TAKEOVER]]), ticket)
        self.DeclareVectorOutputPort("target", 7, lambda c, o: o.SetFromVector(
            c.get_discrete_state(self._state).value()[TARGET]), ticket)
        self.DeclareVectorOutputPort("decision", OPERATOR_DECISION_SIZE, lambda c, o: (
            o.SetFromVector(c.get_discrete_state(self._state).value()[
                COUNT:OPERATOR_STATE_SIZE])), ticket)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)

    def decide(self, context, t: float, s: np.ndarray, w: np.ndarray, in_control: bool,
               target: np.ndarray, memory: np.ndarray) -> tuple[bool, np.ndarray]:
        """Return (take or keep control?, absolute target (7)); ``target`` is the current
        one and ``memory`` the operator's memory vector, changed in place. Called at every
        tick, whether or not the operator has control."""
        raise NotImplementedError

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._state).value().copy()
        t = context.get_time()
        s = np.asarray(self._tcp_state.Eval(context))
        w = np.asarray(self._wrench.Eval(context))
        memory = x[OPERATOR_STATE_SIZE:]  # a view: decide() updates it in place
        control, target = self.decide(context, t, s, w, x[TAKEOVER] > 0.5, x[TARGET].copy(),
                                      memory)
        x[TAKEOVER] = float(control)
        x[TARGET] = np.asarray(target, dtype=float)
        if control:
            x[COUNT] += 1
            x[T], x[S], x[W] = t, s, w
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)
