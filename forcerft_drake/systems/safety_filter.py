"""SafetyFilter: the controller processing of R4, between the command source and the station.

Every proposed command (absolute TCP pose + gripper opening) goes through the same checks,
which are plain batched functions so that the learner can re-apply them to target-policy
commands (R22) and to current actor proposals (R25):

- finiteness (NaN or inf anywhere): **reject**, hold the last accepted command. No nearby
  safe command can be derived from a non-number.
- jump (translation > ``reject_translation`` or rotation > ``reject_rotation`` from the last
  accepted target): **reject**, hold. A jump that size is an upstream fault (a wrapped
  angle, a stale anchor), not a motion to follow slowly.
- continuity (step above ``max_translation_step`` / ``max_rotation_step``): **clamp** the
  step, same direction. Rate-limits a fast but plausible command instead of dropping it.
- workspace box: **clamp** the position into the box. The nearest point inside is a
  meaningful target (pressing on a surface at the boundary).
- orientation cone (tool axis more than ``cone_angle`` from straight down): **clamp** onto
  the cone by the smallest rotation. Keeps the wrist from flipping, keeps the yaw.
- gripper limits: **clamp** the opening. The fingers stop at their limits anyway. An
  opening at most ``gripper_saturation`` outside the stroke is clamped without a flag: a
  regressed "closed" command comes out at -1 mm as often as at +1 mm, and counting that
  saturation as a modification would fail R22/R25's checks on half of all decisions for
  something the residual cannot change (it never moves the gripper, R17).

``passes`` (every check satisfied with no modification) is the test of R22 and R25. The
filter outputs what it accepted and a status ``[outcome, flags]`` (outcome 0 accepted as
proposed, 1 clamped, 2 rejected and held; flags: the bits of the checks that fired).

Timing: the accepted command is an output computed from the current proposal and the stored
last accepted command, and the periodic update stores the same result at the next decision,
when the source still outputs the proposal it decided one period earlier. So the filter adds
no decision of delay, and a source whose outputs are state (the ResidualActor) forms no loop.
"""


from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from forcerft_drake.actions import (
    axis_angle_matrix,
    matrix_to_rpy,
    rotation_angle,
    rpy_to_matrix,
)

ACCEPTED, CLAMPED, REJECTED = 0, 1, 2
NONFINITE, JUMP, WORKSPACE, CONE, GRIPPER, TRANSLATION_STEP, ROTATION_STEP = (
    1, 2, 4, 8, 16, 32, 64)
FLAG_NAMES = {NONFINITE: "nonfinite", JUMP: "jump", WORKSPACE: "workspace", CONE: "cone",
              GRIPPER: "gripper", TRANSLATION_STEP: "translation_step",
              ROTATION_STEP: "rotation_step"}
DOWN = np.array([0.0, 0.0, -1.0])


@dataclass
class SafetyLimits:
    """The filter's limits: a scenario's ``limits`` section (scenario.py), recorded with
    every episode so that R22/R25's checks use what the filter used. Not frozen, as Drake's
    typed YAML loader fills fields in place; nothing mutates a shared instance."""

    # Inside the station's protective-stop box ([0.2, -0.45, -0.02] - [0.85, 0.45, 0.7]) so
    # that a filtered command never trips the workspace stop.
    workspace_lower: list[float] = field(default_factory=lambda: [0.25, -0.40, 0.0])
    workspace_upper: list[float] = field(default_factory=lambda: [0.80, 0.40, 0.60])
    cone_angle: float = 0.45  # rad between the tool z axis and straight down
    gripper_min: float = 0.0  # m
    gripper_max: float = 0.085  # m (2F-85 stroke)
    gripper_saturation: float = 0.002  # m outside the stroke clamped without a flag
    max_translation_step: float = 0.03  # m per decision (0.3 m/s at 10 Hz)
    max_rotation_step: float = 0.2  # rad per decision
    reject_translation: float = 0.15  # m from the last accepted target
    reject_rotation: float = 1.0  # rad


DEFAULT_LIMITS = SafetyLimits()


def _unit(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, n, out=np.zeros_like(v), where=n > 1e-12)


def _tilt(R):
    return np.arccos(np.clip(R[..., :, 2] @ DOWN, -1.0, 1.0))


def _rotation_ok(R_prev, R, limits: SafetyLimits):
    turn = rotation_angle(np.swapaxes(R_prev, -1, -2) @ R)
    return (turn <= limits.max_rotation_step + 1e-9) & (_tilt(R) <= limits.cone_angle + 1e-9)


def _keep_rotation_step(R_prev, R, limits: SafetyLimits, iterations: int = 12):
    """The cone projection can push a step-limited rotation past the step limit. Where it
    does, move back along the geodesic from the (safe) last accepted rotation to the largest
    fraction that satisfies both; the fraction 0 (holding the rotation) always does."""
    bad = ~_rotation_ok(R_prev, R, limits)
    if not np.any(bad):
        return R
    relative = np.swapaxes(R_prev, -1, -2) @ R
    angle = rotation_angle(relative)
    axis = _unit(np.stack([relative[..., 2, 1] - relative[..., 1, 2],
                           relative[..., 0, 2] - relative[..., 2, 0],
                           relative[..., 1, 0] - relative[..., 0, 1]], axis=-1))
    low = np.zeros(angle.shape)
    high = np.ones(angle.shape)
    for _ in range(iterations):
        middle = (low + high) / 2
        ok = _rotation_ok(R_prev, R_prev @ axis_angle_matrix(axis, middle * angle), limits)
        low, high = np.where(ok, middle, low), np.where(ok, high, middle)
    fallback = R_prev @ axis_angle_matrix(axis, low * angle)
    return np.where(bad[..., None, None], fallback, R)


def filter_commands(target, gripper, previous, limits: SafetyLimits = DEFAULT_LIMITS):
    """Batched checks of R4. ``target`` (..., 6) absolute TCP poses, ``gripper`` (...,)
    openings, ``previous`` (..., 7) last accepted commands (finite). Returns
    ``(accepted (..., 7), outcome (...,), flags (...,))``."""
    with np.errstate(over="ignore", invalid="ignore"):  # huge inputs are rejected below
        return _assemble(_check(target, gripper, previous, limits), limits)


def passes(target, gripper, previous, limits: SafetyLimits = DEFAULT_LIMITS) -> np.ndarray:
    """Whether commands pass every check unmodified (R22, R25). Every flag is decided in
    :func:`_check`, so the cone projection and the output assembly are skipped: the result
    is ``filter_commands(...)[2] == 0`` by construction."""
    with np.errstate(over="ignore", invalid="ignore"):
        return _check(target, gripper, previous, limits).flags == 0


class _Checked(NamedTuple):
    """What :func:`_check` decided, and the intermediates :func:`_assemble` continues from."""

    command: np.ndarray
    previous: np.ndarray
    safe: np.ndarray
    flags: np.ndarray
    rejected: np.ndarray
    position: np.ndarray
    R_prev: np.ndarray
    R: np.ndarray
    tool_axis: np.ndarray
    tilt: np.ndarray
    tilted: np.ndarray


def _check(target, gripper, previous, limits: SafetyLimits) -> _Checked:
    """All the checks and their flags, in order. A later check sees the earlier clamps (the
    box the step-limited position, the cone the step-limited rotation), so those clamps are
    made here; the cone projection changes no flag and is left to :func:`_assemble`."""
    target = np.asarray(target, dtype=float)
    gripper = np.asarray(gripper, dtype=float)
    previous = np.asarray(previous, dtype=float)
    shape = target.shape[:-1]
    flags = np.zeros(shape, dtype=np.int64)
    command = np.concatenate([target, gripper[..., None]], axis=-1)

    finite = np.all(np.isfinite(command), axis=-1)
    flags |= np.where(finite, 0, NONFINITE)
    safe = np.where(finite[..., None], command, previous)  # finite stand-in for the maths
    R_prev = rpy_to_matrix(previous[..., 3:6])
    R = rpy_to_matrix(safe[..., 3:6])
    step = safe[..., :3] - previous[..., :3]
    distance = np.linalg.norm(step, axis=-1)
    turn = rotation_angle(np.swapaxes(R_prev, -1, -2) @ R)
    jump = finite & ((distance > limits.reject_translation) | (turn > limits.reject_rotation))
    flags |= np.where(jump, JUMP, 0)
    rejected = ~finite | jump

    # Continuity: clamp the step from the last accepted target.
    too_far = distance > limits.max_translation_step
    flags |= np.where(too_far & ~rejected, TRANSLATION_STEP, 0)
    scale = np.where(too_far, limits.max_translation_step / np.maximum(distance, 1e-12), 1.0)
    position = previous[..., :3] + step * scale[..., None]
    too_fast = turn > limits.max_rotation_step
    flags |= np.where(too_fast & ~rejected, ROTATION_STEP, 0)
    relative = np.swapaxes(R_prev, -1, -2) @ R
    axis = _unit(np.stack([relative[..., 2, 1] - relative[..., 1, 2],
                           relative[..., 0, 2] - relative[..., 2, 0],
                           relative[..., 1, 0] - relative[..., 0, 1]], axis=-1))
    limited = R_prev @ axis_angle_matrix(axis, np.minimum(turn, limits.max_rotation_step))
    R = np.where(too_fast[..., None, None], limited, R)

    # Workspace box.
    lower, upper = np.asarray(limits.workspace_lower), np.asarray(limits.workspace_upper)
    outside = np.any((position < lower) | (position > upper), axis=-1)
    flags |= np.where(outside & ~rejected, WORKSPACE, 0)
    position = np.clip(position, lower, upper)

    # Orientation cone about straight down (the flag; the projection is in _assemble).
    tool_axis = R[..., :, 2]
    tilt = np.arccos(np.clip(tool_axis @ DOWN, -1.0, 1.0))
    tilted = tilt > limits.cone_angle
    flags |= np.where(tilted & ~rejected, CONE, 0)

    # Gripper limits (the flag; the clamp is in _assemble).
    beyond = ((safe[..., 6] < limits.gripper_min - limits.gripper_saturation)
              | (safe[..., 6] > limits.gripper_max + limits.gripper_saturation))
    flags |= np.where(beyond & ~rejected, GRIPPER, 0)
    return _Checked(command, previous, safe, flags, rejected, position, R_prev, R, tool_axis,
                    tilt, tilted)


def _assemble(c: _Checked, limits: SafetyLimits):
    """The cone projection, the rotation-step repair, the gripper clamp and the output."""
    hinge = np.cross(c.tool_axis, DOWN)
    hinge = np.where(np.linalg.norm(hinge, axis=-1, keepdims=True) > 1e-9, _unit(hinge),
                     np.array([1.0, 0.0, 0.0]))  # pointing straight up: any horizontal hinge
    back = axis_angle_matrix(hinge, np.maximum(c.tilt - limits.cone_angle, 0.0))
    R = np.where(c.tilted[..., None, None], back @ c.R, c.R)
    R = _keep_rotation_step(c.R_prev, R, limits)

    width = np.clip(c.safe[..., 6], limits.gripper_min, limits.gripper_max)
    accepted = np.concatenate([c.position, matrix_to_rpy(R), width[..., None]], axis=-1)
    accepted = np.where(c.rejected[..., None], c.previous, accepted)
    # Unmodified commands pass through bit for bit (no re-wrapping of roll = pi).
    unmodified = np.concatenate([c.command[..., :6], width[..., None]], axis=-1)
    accepted = np.where((c.flags == 0)[..., None], unmodified, accepted)
    outcome = np.where(c.rejected, REJECTED, np.where(c.flags > 0, CLAMPED, ACCEPTED))
    return accepted, outcome, c.flags


def is_safe(command, previous, limits: SafetyLimits = DEFAULT_LIMITS, tol=1e-9) -> np.ndarray:
    """Whether accepted commands satisfy every limit (finite, box, cone, gripper, steps);
    the property the filter guarantees for what it outputs."""
    command = np.asarray(command, dtype=float)
    previous = np.asarray(previous, dtype=float)
    finite = np.all(np.isfinite(command), axis=-1)
    c = np.where(finite[..., None], command, previous)
    lower, upper = np.asarray(limits.workspace_lower), np.asarray(limits.workspace_upper)
    inside = np.all((c[..., :3] >= lower - tol) & (c[..., :3] <= upper + tol), axis=-1)
    R = rpy_to_matrix(c[..., 3:6])
    in_cone = np.arccos(np.clip(R[..., :, 2] @ DOWN, -1, 1)) <= limits.cone_angle + 1e-6
    width_ok = (c[..., 6] >= limits.gripper_min - tol) & (c[..., 6] <= limits.gripper_max + tol)
    step_ok = np.linalg.norm(c[..., :3] - previous[..., :3], axis=-1) <= (
        limits.max_translation_step + 1e-9)
    turn = rotation_angle(np.swapaxes(rpy_to_matrix(previous[..., 3:6]), -1, -2) @ R)
    turn_ok = turn <= limits.max_rotation_step + 1e-6
    return finite & inside & in_cone & width_ok & step_ok & turn_ok


class SafetyFilter(LeafSystem):
    """Inputs ``proposed_tcp_target`` (6) and ``proposed_gripper_target`` (1); outputs
    ``tcp_target`` (6) and ``gripper_target`` (1), the accepted command, ``status`` (2:
    outcome, flags), ``accepted`` (1) and ``reference`` (7), the command accepted at the
    previous decision that this one is checked against (recorded with each decision so that
    R25 re-checks a proposal against the same reference). ``initial_command`` (7) is the
    command accepted before the first decision (the station's hold pose)."""

    def __init__(self, initial_command, limits: SafetyLimits = DEFAULT_LIMITS,
                 period: float = 0.1):
        super().__init__()
        self._limits = limits
        self._target_in = self.DeclareVectorInputPort("proposed_tcp_target", 6)
        self._gripper_in = self.DeclareVectorInputPort("proposed_gripper_target", 1)
        self._previous = self.DeclareDiscreteState(np.asarray(initial_command, dtype=float))
        # One cached filter result per context; the vector outputs read it. The outputs
        # depend on the state and the inputs only, not on time (Drake's default): the
        # station reads tcp_target at every 2 ms plant step, and with time as a
        # prerequisite the filter ran 50 times per decision instead of once.
        depends = {self.xd_ticket(), self.all_input_ports_ticket()}
        self._result = self.DeclareAbstractOutputPort(
            "filtered", lambda: AbstractValue.Make((np.zeros(7), 0, 0)),
            lambda context, output: output.set_value(self._filter(context)), depends)
        self.DeclareVectorOutputPort("tcp_target", 6, lambda c, o: o.SetFromVector(
            self._result.Eval(c)[0][:6]), depends)
        self.DeclareVectorOutputPort("gripper_target", 1, lambda c, o: o.SetFromVector(
            self._result.Eval(c)[0][6:]), depends)
        self.DeclareVectorOutputPort("status", 2, lambda c, o: o.SetFromVector(
            self._result.Eval(c)[1:]), depends)
        # 1 unless the proposal was rejected: what counts as a controller-accepted dispatch
        # for the chunk budget (R4, R10).
        self.DeclareVectorOutputPort("accepted", 1, lambda c, o: o.SetFromVector(
            [float(self._result.Eval(c)[1] != REJECTED)]), depends)
        self.DeclareStateOutputPort("reference", self._previous)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._store)

    def _filter(self, context):
        accepted, outcome, flags = filter_commands(
            self._target_in.Eval(context), self._gripper_in.Eval(context)[0],
            context.get_discrete_state(self._previous).value(), self._limits)
        return accepted, int(outcome), int(flags)

    def _store(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._previous).SetFromVector(
            self._result.Eval(context)[0])
