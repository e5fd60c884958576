"""HumanArbiter: hands control between the ResidualActor and an operator (R11, R21, R24).

Forwarding is immediate: the ``takeover``, the forwarded command and the ``arbiter`` mode and
segment outputs are computed from the operator's and the actor's state outputs. So everything
downstream switches right after the operator's decision, and the scheduler and actor see the
takeover at the next tick (R11: the chunk and any request are invalidated there).

Consequences:
- **The last autonomous decision before a takeover is never executed.** The actor made it at
  the operator's takeover tick, and the arbiter overrode it at once. It is no decision (R20),
  and the EpisodeRecorder drops it. The segment's last executed autonomous decision is one
  earlier: that is the boundary, with beta = 0 (R21).
- **The pre-takeover absolute base target stays fixed (R24).** It is the absolute target
  ``A^-1_{s_n}(b_n)`` of that last executed decision, stored at every tick during autonomous
  execution and frozen by the takeover. During the takeover, ``human_base`` re-expresses it
  at each human decision's pose: ``b_n = P_TCP A_{s_n}(target)``. The human residual target
  ``delta^H = A_{s_n}(accepted human target) - b_n`` follows from the record (R24).
- **After a release the last human command is held until the actor decides again.** The
  release starts a new segment, and the scheduler requests a fresh chunk (R11). Without this
  hold, the actor's stale pre-takeover command would be forwarded for a period.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from forcerft_drake.actions import POSE, ActionNormalizer, from_model, to_model
from forcerft_drake.systems.operator_base import OPERATOR_DECISION_SIZE
from forcerft_drake.systems.residual_actor import DECISION_SIZE, split_decision

# Discrete state layout.
MODE, SEGMENT, BASE, HAS_BASE, COUNT_IN_TAKEOVER, LAST_HUMAN = (
    0, 1, slice(2, 9), 9, 10, slice(11, 18))
ARBITER_STATE_SIZE = 18


class HumanArbiter(LeafSystem):
    """Inputs ``operator_takeover`` (1), ``operator_target`` (7), ``operator_decision``
    (count, t, s, w), ``actor_tcp_target`` (6), ``actor_gripper_target`` (1),
    ``actor_decision``. Outputs ``takeover`` (1), the forwarded ``tcp_target`` (6) and
    ``gripper_target`` (1), ``arbiter`` (2: mode 0 autonomous / 1 human, segment id),
    ``human_base`` (6: b_n of the latest human decision, R24) and ``base_target`` (7: the
    fixed absolute base target)."""

    def __init__(self, normalizer: ActionNormalizer, initial_command, period: float = 0.1):
        super().__init__()
        self._normalizer = normalizer
        self._op_takeover = self.DeclareVectorInputPort("operator_takeover", 1)
        self._op_target = self.DeclareVectorInputPort("operator_target", 7)
        self._op_decision = self.DeclareVectorInputPort("operator_decision",
                                                        OPERATOR_DECISION_SIZE)
        self._actor_target = self.DeclareVectorInputPort("actor_tcp_target", 6)
        self._actor_gripper = self.DeclareVectorInputPort("actor_gripper_target", 1)
        self._actor_decision = self.DeclareVectorInputPort("actor_decision", DECISION_SIZE)
        initial = np.zeros(ARBITER_STATE_SIZE)
        initial[BASE] = initial[LAST_HUMAN] = np.asarray(initial_command, dtype=float)
        self._state = self.DeclareDiscreteState(initial)
        # State and inputs only, not time (Drake's default), so the station's read at every
        # plant step hits the cache between decisions.
        depends = {self.xd_ticket(), self.all_input_ports_ticket()}
        self.DeclareVectorOutputPort("takeover", 1, lambda c, o: o.SetFromVector(
            [float(self._in_takeover(c))]), depends)
        self.DeclareVectorOutputPort("tcp_target", 6, lambda c, o: o.SetFromVector(
            self._command(c)[:6]), depends)
        self.DeclareVectorOutputPort("gripper_target", 1, lambda c, o: o.SetFromVector(
            self._command(c)[6:]), depends)
        self.DeclareVectorOutputPort("arbiter", 2, self._calc_arbiter, depends)
        self.DeclareVectorOutputPort("human_base", 6, self._calc_human_base, depends)
        self.DeclareVectorOutputPort("base_target", 7, lambda c, o: o.SetFromVector(
            c.get_discrete_state(self._state).value()[BASE]), depends)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def _in_takeover(self, context) -> bool:
        return self._op_takeover.Eval(context)[0] > 0.5

    def _command(self, context) -> np.ndarray:
        x = context.get_discrete_state(self._state).value()
        if self._in_takeover(context):
            return np.asarray(self._op_target.Eval(context))
        actor_count = self._actor_decision.Eval(context)[0]
        if actor_count > x[COUNT_IN_TAKEOVER]:
            return np.r_[self._actor_target.Eval(context), self._actor_gripper.Eval(context)]
        return x[LAST_HUMAN]  # after a release, until the actor decides again

    def _calc_arbiter(self, context, output):
        x = context.get_discrete_state(self._state).value()
        mode = float(self._in_takeover(context))
        output.SetFromVector([mode, x[SEGMENT] + float(mode != x[MODE])])

    def _calc_human_base(self, context, output):
        x = context.get_discrete_state(self._state).value()
        s = np.asarray(self._op_decision.Eval(context)[2:9])
        output.SetFromVector(to_model(x[BASE], s, self._normalizer)[POSE])

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._state).value().copy()
        takeover = self._in_takeover(context)
        if takeover != (x[MODE] > 0.5):
            x[MODE], x[SEGMENT] = float(takeover), x[SEGMENT] + 1
        decision = split_decision(self._actor_decision.Eval(context))
        if takeover:
            x[COUNT_IN_TAKEOVER] = decision["count"][0]
            x[LAST_HUMAN] = self._op_target.Eval(context)
        elif decision["count"][0] > x[COUNT_IN_TAKEOVER]:
            # The actor's latest decision was executed: its absolute base target is the one
            # a takeover would freeze (R24).
            pose = from_model(np.r_[decision["b"], 0.0], decision["s"], self._normalizer)
            x[BASE] = np.r_[pose[POSE], decision["b_g"]]
            x[HAS_BASE] = 1.0
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)
