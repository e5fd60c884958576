"""The coordinate maths of ForceRFT, in one place: relative actions (R3), the action
normalizer N_a and its inverse, re-anchoring of chunk actions (R12), the residual bound
c_res (R16), the composition of a residual proposal (R17) and the wrap-safe state input
of the prior, the actor and the critics (R2, R13, R19).

Vectors are numpy arrays with the last axis of size 7 = (x, y, z, roll, pitch, yaw, gripper)
for states and absolute targets; arrays with leading batch axes work everywhere. Angles are
radians; relative RPY differences live in [-pi, pi).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

POSITION = slice(0, 3)
ROTATION = slice(3, 6)
POSE = slice(0, 6)
GRIPPER = 6
ACTION_SIZE = 7

C_NORM = 0.1  # R16
D_MAX_TRANSLATION = 1e-3  # m per translation axis (R16)
D_MAX_ROTATION = float(np.deg2rad(0.5))  # rad per RPY axis (R16)


# Every task holds its tool pointing down: roll pi, pitch 0, yaw 0. The measured roll therefore
# sits at the +-pi seam, where a raw RPY input flips sign (its demonstration std is ~pi).
TOOL_DOWN = np.array([0.0, 0.0, 0.0, np.pi, 0.0, 0.0, 0.0])


def wrap_angle(angle):
    """Wrap to [-pi, pi) (R3): pi maps to -pi."""
    return (np.asarray(angle, dtype=float) + np.pi) % (2 * np.pi) - np.pi


def relative(target, state) -> np.ndarray:
    """``target ⊖ state`` (R3): base-frame position difference, component-wise RPY difference
    wrapped to [-pi, pi), gripper entry absolute."""
    target = np.asarray(target, dtype=float)
    state = np.asarray(state, dtype=float)
    out = np.array(target, dtype=float, copy=True)
    out[..., POSITION] = target[..., POSITION] - state[..., POSITION]
    out[..., ROTATION] = wrap_angle(target[..., ROTATION] - state[..., ROTATION])
    return out


def absolute(delta, state) -> np.ndarray:
    """Inverse of :func:`relative`: the absolute target whose difference from ``state`` is
    ``delta``, RPY wrapped to [-pi, pi)."""
    delta = np.asarray(delta, dtype=float)
    state = np.asarray(state, dtype=float)
    out = np.array(delta, dtype=float, copy=True)
    out[..., POSITION] = state[..., POSITION] + delta[..., POSITION]
    out[..., ROTATION] = wrap_angle(state[..., ROTATION] + delta[..., ROTATION])
    return out


def state_input(state) -> np.ndarray:
    """The wrap-safe state input (R2, R13, R19): ``state ⊖ TOOL_DOWN`` with R3's operator.

    Position and gripper pass unchanged; RPY becomes the wrapped component-wise difference
    from the tool-down orientation, so roll pi - eps and -pi + eps map to -eps and +eps
    instead of to opposite signs. Near tool-down (pitch far from +-pi/2) it is smooth and
    :func:`state_from_input` inverts it exactly."""
    return relative(state, TOOL_DOWN)


def state_from_input(features) -> np.ndarray:
    """Inverse of :func:`state_input`."""
    return absolute(features, TOOL_DOWN)


@dataclass(frozen=True, eq=False)
class ActionNormalizer:
    """N_a (R3): per-axis (x - mean) / std, frozen after SFT."""

    mean: np.ndarray
    std: np.ndarray

    def __post_init__(self):
        mean = np.asarray(self.mean, dtype=float).reshape(-1)
        std = np.asarray(self.std, dtype=float).reshape(-1)
        if mean.shape != (ACTION_SIZE,) or std.shape != (ACTION_SIZE,):
            raise ValueError(f"action statistics must have {ACTION_SIZE} entries, got "
                             f"mean {mean.shape} and std {std.shape}")
        if not np.all(np.isfinite(mean)) or not np.all(np.isfinite(std)) or np.any(std <= 0):
            raise ValueError("action statistics must be finite with positive std")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "std", std)

    def normalize(self, delta) -> np.ndarray:
        return (np.asarray(delta, dtype=float) - self.mean) / self.std

    def denormalize(self, action) -> np.ndarray:
        return np.asarray(action, dtype=float) * self.std + self.mean

    def to_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> ActionNormalizer:
        return cls(np.asarray(data["mean"]), np.asarray(data["std"]))

    @classmethod
    def identity(cls) -> ActionNormalizer:
        return cls(np.zeros(ACTION_SIZE), np.ones(ACTION_SIZE))


def to_model(target, state, normalizer: ActionNormalizer) -> np.ndarray:
    """A_s(ā) = N_a(ā ⊖ s) (R3)."""
    return normalizer.normalize(relative(target, state))


def from_model(action, state, normalizer: ActionNormalizer) -> np.ndarray:
    """A_s⁻¹(a): the absolute target of a normalized relative action (R3)."""
    return absolute(normalizer.denormalize(action), state)


def reanchor(chunk_action, request_state, decision_state,
             normalizer: ActionNormalizer) -> tuple[np.ndarray, float]:
    """R12: ``b_n = P_TCP · A_{s_n}[A_{s_req}⁻¹(a_ij)]`` and the base gripper command.

    Recovers the absolute target from the request state, re-expresses it relative to the
    state measured at decision n and keeps the six pose coordinates (normalized); the base
    gripper command is the chunk action's absolute gripper opening (m)."""
    target = from_model(chunk_action, request_state, normalizer)
    return to_model(target, decision_state, normalizer)[..., POSE], target[..., GRIPPER]


def residual_bound(action_std, c_norm: float = C_NORM,
                   d_max_translation: float = D_MAX_TRANSLATION,
                   d_max_rotation: float = D_MAX_ROTATION) -> float:
    """R16: c_res = min(c_norm, min_j d_j^max / sigma_j) over the six pose axes."""
    sigma = np.asarray(action_std, dtype=float).reshape(-1)[:6]
    if sigma.shape != (6,) or np.any(sigma <= 0):
        raise ValueError("need six positive pose-axis action stds")
    d_max = np.array([d_max_translation] * 3 + [d_max_rotation] * 3)
    return float(min(c_norm, np.min(d_max / sigma)))


def compose_proposal(b_n, residual, decision_state, gripper,
                     normalizer: ActionNormalizer) -> np.ndarray:
    """R17: a_n = b_n + π(z_n) in decision-relative normalized coordinates, converted to an
    absolute TCP target with the same measured state; the gripper follows ``gripper``
    (the base command during autonomous execution)."""
    pose = np.asarray(b_n, dtype=float) + np.asarray(residual, dtype=float)
    gripper = np.asarray(gripper, dtype=float)
    action = np.empty((*np.broadcast_shapes(pose.shape[:-1], gripper.shape), ACTION_SIZE))
    action[..., POSE] = pose
    action[..., GRIPPER] = (gripper - normalizer.mean[GRIPPER]) / normalizer.std[GRIPPER]
    return from_model(action, decision_state, normalizer)


# -- rotations (batched numpy; the safety checks run on whole replay batches) -----------------
def rpy_to_matrix(rpy) -> np.ndarray:
    """Rotation matrices R = Rz(yaw) Ry(pitch) Rx(roll) (Drake's RollPitchYaw convention)."""
    rpy = np.asarray(rpy, dtype=float)
    cr, sr = np.cos(rpy[..., 0]), np.sin(rpy[..., 0])
    cp, sp = np.cos(rpy[..., 1]), np.sin(rpy[..., 1])
    cy, sy = np.cos(rpy[..., 2]), np.sin(rpy[..., 2])
    R = np.empty((*rpy.shape[:-1], 3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = -sp, cp * sr, cp * cr
    return R


def matrix_to_rpy(R) -> np.ndarray:
    """Inverse of :func:`rpy_to_matrix` with pitch in [-pi/2, pi/2] and angles wrapped."""
    R = np.asarray(R, dtype=float)
    pitch = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return wrap_angle(np.stack([roll, pitch, yaw], axis=-1))


def axis_angle_matrix(axis, angle) -> np.ndarray:
    """Rodrigues: rotation by ``angle`` about the unit ``axis`` (batched)."""
    axis = np.asarray(axis, dtype=float)
    angle = np.asarray(angle, dtype=float)[..., None, None]
    K = np.zeros((*axis.shape[:-1], 3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def rotation_angle(R) -> np.ndarray:
    """Angle of rotation matrices in [0, pi]."""
    trace = np.trace(np.asarray(R, dtype=float), axis1=-2, axis2=-1)
    return np.arccos(np.clip((trace - 1) / 2, -1.0, 1.0))
