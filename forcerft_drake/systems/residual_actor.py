"""ResidualActor: corrects each base command from the wrist wrench at 10 Hz (R13-R17).

At each decision it forms ``z_n = [s_n, w_n, dw_n, b_n]`` (R13; state and wrench normalized
with the frozen demonstration statistics, R2; the increment scaled by the wrench std),
proposes ``a_n = b_n + pi(z_n)`` in decision-relative normalized coordinates and converts it
to an absolute TCP target with the same measured state (R17). The gripper follows the base
command. With no network the residual is zero: the bare prior (SmolVLA-SFT or force prior,
R8) executes through the same code path.

No base command (NaN: waiting for the prior, or a human in control) is no decision (R20):
the command is held and the previous decision stays the reference for the next increment
(R14). A takeover ends the control segment, so the first decision after release has
``dw = 0``.

The network is a parameter, not state: the learner swaps weights between decisions
(``set_actor_weights``) without touching the simulation state.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from forcerft_drake import residual_features
from forcerft_drake.actions import ActionNormalizer, compose_proposal
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.residual_features import DT_REF, INPUT_MASKS, wrench_increment
from forcerft_drake.residual_policy import ResidualPolicyNet, infer_residual

# Discrete state layout: the command, the segment's previous decision (R14) and the record
# of the latest decision (what the EpisodeRecorder logs and the learner learns from).
CMD, PREV_W, PREV_T, HAS_PREV, RES, DW = (slice(0, 7), slice(7, 13), 13, 14, slice(15, 21),
                                          slice(21, 27))
COUNT, S, B, BG, SEL = 27, slice(28, 35), slice(35, 41), 41, slice(42, 45)
STATE_SIZE = 45
# The ``decision`` output: count, t_n, s_n, w_n, dw_n, b_n, b_g, residual, command, selection.
DECISION_FIELDS = {"count": 1, "t": 1, "s": 7, "w": 6, "dw": 6, "b": 6, "b_g": 1,
                   "residual": 6, "command": 7, "selection": 3}
DECISION_SIZE = sum(DECISION_FIELDS.values())


def split_decision(vector) -> dict[str, np.ndarray]:
    """The named fields of a ``decision`` output vector."""
    out, start = {}, 0
    for name, size in DECISION_FIELDS.items():
        out[name] = np.asarray(vector[start:start + size])
        start += size
    return out


class ResidualActor(LeafSystem):
    """Inputs ``tcp_state`` (7), ``wrench`` (6, filtered), ``base_command`` (6, b_n),
    ``base_gripper`` (1), ``takeover`` (1), ``selection`` (3: valid, chunk id, slot).
    Outputs ``tcp_target`` (6), ``gripper_target`` (1), ``residual`` (6: the proposal
    delta_prop, R18), ``wrench_increment`` (6) and ``decision`` (the latest decision's
    record, see DECISION_FIELDS)."""

    def __init__(self, stats, initial_command, network: ResidualPolicyNet | None = None,
                 input_mask: str = "full",
                 period: float = DT_REF):
        super().__init__()
        if input_mask not in INPUT_MASKS:
            raise ForceRFTError(f"unknown actor input mask {input_mask!r} "
                                f"(choose from {', '.join(INPUT_MASKS)})")
        self._stats = stats
        self._normalizer: ActionNormalizer = stats.action
        self._input_mask = input_mask
        self._network = network
        self._tcp_state = self.DeclareVectorInputPort("tcp_state", 7)
        self._wrench = self.DeclareVectorInputPort("wrench", 6)
        self._base = self.DeclareVectorInputPort("base_command", 6)
        self._base_gripper = self.DeclareVectorInputPort("base_gripper", 1)
        self._takeover = self.DeclareVectorInputPort("takeover", 1)
        self._selection = self.DeclareVectorInputPort("selection", 3)
        initial = np.zeros(STATE_SIZE)
        initial[CMD] = np.asarray(initial_command, dtype=float)
        self._state = self.DeclareDiscreteState(initial)
        ticket = {self.discrete_state_ticket(self._state)}
        for name, size, part in (("tcp_target", 6, slice(0, 6)),
                                 ("gripper_target", 1, slice(6, 7)),
                                 ("residual", 6, RES), ("wrench_increment", 6, DW)):
            self.DeclareVectorOutputPort(
                name, size, lambda context, output, part=part: output.SetFromVector(
                    context.get_discrete_state(self._state).value()[part]), ticket)
        self.DeclareVectorOutputPort("decision", DECISION_SIZE, self._calc_decision, ticket)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._decide)

    def _calc_decision(self, context, output):
        x = context.get_discrete_state(self._state).value()
        output.SetFromVector(np.concatenate([
            [x[COUNT], x[PREV_T]], x[S], x[PREV_W], x[DW], x[B], [x[BG]], x[RES], x[CMD],
            x[SEL]]))

    # -- weights ----------------------------------------------------------------------------
    def set_actor_weights(self, state_dict: dict) -> None:
        """Swap the actor's weights (the learner publishes them while the diagram runs)."""
        if self._network is None:
            raise ForceRFTError("this ResidualActor runs the bare prior; it has no network")
        own = self._network.state_dict()
        bad = [k for k in own if k not in state_dict
               or tuple(state_dict[k].shape) != tuple(own[k].shape)]
        if bad or set(state_dict) != set(own):
            raise ForceRFTError(f"actor weights do not fit the network (mismatch in "
                                f"{', '.join(bad or sorted(set(state_dict) ^ set(own)))})")
        self._network.load_state_dict(state_dict)

    # -- decisions --------------------------------------------------------------------------
    def actor_input(self, s, w, dw, b) -> np.ndarray:
        """z_n of R13, normalized and masked."""
        return residual_features.actor_input(self._stats, s, w, dw, b, self._input_mask)

    def residual(self, z: np.ndarray) -> np.ndarray:
        if self._network is None:
            return np.zeros(6)
        return infer_residual(self._network, z)

    def _decide(self, context, discrete_state):
        x = context.get_discrete_state(self._state).value().copy()
        if self._takeover.Eval(context)[0] > 0.5:
            x[HAS_PREV] = 0.0  # the segment ends; release starts a new one (R14, R21)
            discrete_state.get_mutable_vector(self._state).SetFromVector(x)
            return
        b = np.asarray(self._base.Eval(context))
        gripper = float(self._base_gripper.Eval(context)[0])
        if not (np.all(np.isfinite(b)) and np.isfinite(gripper)):
            return  # no base command: hold, no new decision (R20)
        t = context.get_time()
        s = np.asarray(self._tcp_state.Eval(context))
        w = np.asarray(self._wrench.Eval(context))
        dw = wrench_increment(w, t, x[PREV_W], x[PREV_T], x[HAS_PREV] > 0.5)
        residual = self.residual(self.actor_input(s, w, dw, b))
        x[CMD] = compose_proposal(b, residual, s, gripper, self._normalizer)
        x[PREV_W], x[PREV_T], x[HAS_PREV] = w, t, 1.0
        x[RES], x[DW] = residual, dw
        x[COUNT] += 1
        x[S], x[B], x[BG], x[SEL] = s, b, gripper, self._selection.Eval(context)
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)
