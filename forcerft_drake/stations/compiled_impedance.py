"""One step of the Cartesian impedance law as a single compiled call (issue 14).

The same law as ``CartesianImpedanceController._update`` (stations/impedance.py): the
reference moves towards the accepted target at bounded speed, the reference-to-measured
error is clipped, F = K e - D J v, tau = J^T F + g(q) + N (posture), clipped to the effort
limits; the protective stop on the workspace, the joint limits and the wrench; the
rate-limited gripper. Here the arm's kinematics come from ``compiled_kinematics`` and the
rotations are unit quaternions, so the torques agree with the Drake formulation to
round-off, not bit for bit (tests/test_impedance.py). Chosen by
``station.impedance.compiled: true``.
"""

from __future__ import annotations

import numba
import numpy as np

from forcerft_drake.stations.compiled_kinematics import (
    forward,
    gravity_torque,
    mass_matrix,
    point_jacobian,
)

# Layout of the params vector (``params_vector``).
(P_KT, P_KR, P_ZETA, P_MAX_TE, P_MAX_RE, P_STEP, P_ANGLE, P_K0, P_GRIP_STEP, P_MAX_FORCE,
 P_MAX_TORQUE, P_WIDTH) = range(12)
P_LOWER, P_UPPER = slice(12, 15), slice(15, 18)
# Stop causes (impedance.StopCause).
_NONE, _FORCE, _TORQUE, _WORKSPACE, _JOINT_LIMIT = 0, 1, 2, 3, 4


def params_vector(p, time_step: float, max_width: float) -> np.ndarray:
    """ImpedanceParams as the kernel's float vector (read at every step: the loopback cell
    changes the gains while it runs)."""
    return np.array([
        p.translational_stiffness, p.rotational_stiffness, p.damping_ratio,
        p.max_translation_error, p.max_rotation_error, p.max_reference_speed * time_step,
        p.max_reference_angular_speed * time_step, p.nullspace_stiffness,
        p.max_gripper_speed * time_step, p.max_force, p.max_torque, max_width,
        *p.workspace_lower, *p.workspace_upper], dtype=float)


@numba.njit(cache=True)
def _quaternion_to_matrix(w, x, y, z):
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


@numba.njit(cache=True)
def _matrix_to_quaternion(R):
    """Shepperd's method, as Eigen's; unit length."""
    trace = R[0, 0] + R[1, 1] + R[2, 2]
    if trace > 0:
        s = 2 * np.sqrt(trace + 1)
        q = np.array([s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s,
                      (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2 * np.sqrt(1 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, s / 4, (R[0, 1] + R[1, 0]) / s,
                      (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2 * np.sqrt(1 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, s / 4,
                      (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2 * np.sqrt(1 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s,
                      (R[1, 2] + R[2, 1]) / s, s / 4])
    return q / np.sqrt(q @ q)


@numba.njit(cache=True)
def _rotation_vector(R):
    """Axis times angle in [0, pi] (Eigen's AngleAxis of the matrix's quaternion)."""
    q = _matrix_to_quaternion(R)
    n = np.sqrt(q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if n == 0.0:
        return np.zeros(3)
    scale = 2 * np.arctan2(n, abs(q[0])) / n
    if q[0] < 0:
        scale = -scale
    return q[1:] * scale


@numba.njit(cache=True)
def _rpy_to_matrix(roll, pitch, yaw):
    """Drake's RollPitchYaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    c1, s1 = np.cos(roll), np.sin(roll)
    c2, s2 = np.cos(pitch), np.sin(pitch)
    c3, s3 = np.cos(yaw), np.sin(yaw)
    return np.array([[c2 * c3, c3 * s1 * s2 - c1 * s3, c1 * c3 * s2 + s1 * s3],
                     [c2 * s3, c1 * c3 + s1 * s2 * s3, c1 * s2 * s3 - c3 * s1],
                     [-s2, c2 * s1, c1 * c2]])


@numba.njit(cache=True)
def _clip_norm(x, limit):
    n = np.sqrt(x @ x)
    return x if n <= limit else x * (limit / n)


@numba.njit(cache=True)
def _damping_and_nullspace(J, M, kr, kt, zeta):
    """impedance.CartesianImpedanceController._damping_and_nullspace, the same formulas."""
    Lambda = np.linalg.inv(J @ np.linalg.solve(M, J.T) + 1e-6 * np.eye(6))
    D = np.zeros((6, 6))
    for start, k in ((0, kr), (3, kt)):
        block = np.ascontiguousarray(Lambda[start:start + 3, start:start + 3])
        evals, evecs = np.linalg.eigh(block)
        root = np.diag(np.sqrt(np.maximum(evals, 0.0)))
        D[start:start + 3, start:start + 3] = (2 * zeta * np.sqrt(k)) * (evecs @ root @ evecs.T)
    JT = np.ascontiguousarray(J.T)
    N = np.eye(7) - JT @ np.linalg.pinv(JT, rcond=1e-3)
    return D, N


@numba.njit(cache=True)
def _clip(x, lower, upper):
    """impedance._clip: np.clip of a float, the same comparisons in the same order."""
    x = x if x > lower else lower
    return x if x < upper else upper


@numba.njit(cache=True)
def step(q, v, fingers, status, reference, dynamics, previous_width, target, gripper_target,
         wrench, check_wrench, update_dynamics, params, q_lower, q_upper, q_home, effort,
         parent, kind, coordinate, X_PF, X_FM0, X_MB, axis, ancestor, mass, com, inertia,
         reflected, gravity, tcp_body, X_GT):
    """One loop step. Returns (torque, finger desired state, status, reference, dynamics),
    the new values of the controller's discrete state groups."""
    status = status.copy()
    q_all = np.zeros(parent.shape[0])
    q_all[:7] = q
    q_all[7:9] = fingers[:2]
    X, axes, origins = forward(q_all, parent, kind, coordinate, X_PF, X_FM0, X_MB, axis)
    X_tcp = X[tcp_body] @ X_GT
    p_measured = X_tcp[:3, 3].copy()
    R_measured = np.ascontiguousarray(X_tcp[:3, :3])
    p_reference = reference[:3].copy()
    q_reference = reference[3:7].copy()
    counter = reference[7] + 1
    stopped = status[8] > 0.5

    if not stopped:
        cause = _NONE
        for i in range(3):
            if p_measured[i] < params[P_LOWER][i] or p_measured[i] > params[P_UPPER][i]:
                cause = _WORKSPACE
        if cause == _NONE:
            for i in range(7):
                if q[i] < q_lower[i] or q[i] > q_upper[i]:
                    cause = _JOINT_LIMIT
        if cause == _NONE and check_wrench:
            if np.sqrt(wrench[:3] @ wrench[:3]) > params[P_MAX_FORCE]:
                cause = _FORCE
            elif np.sqrt(wrench[3:] @ wrench[3:]) > params[P_MAX_TORQUE]:
                cause = _TORQUE
        if cause != _NONE:
            stopped = True
            status[8] = 1.0
            status[9] = cause
            p_reference = p_measured.copy()  # brake where the reflex fired
            q_reference = _matrix_to_quaternion(R_measured)

    if not stopped:
        if np.isfinite(target).all():
            status[:6] = target
            status[7] = 0.0
        else:
            status[7] = 1.0  # hold the previous accepted target (R4)
        R_target = _rpy_to_matrix(status[3], status[4], status[5])
        dp = _clip_norm(status[:3] - p_reference, params[P_STEP])
        R_from = _quaternion_to_matrix(q_reference[0], q_reference[1], q_reference[2],
                                       q_reference[3])
        dw = _clip_norm(_rotation_vector(R_target @ R_from.T), params[P_ANGLE])
        p_reference = p_reference + dp
        angle = np.sqrt(dw @ dw)
        if angle > 1e-12:
            c, s = np.cos(angle / 2), np.sin(angle / 2) / angle
            a = np.array([c, dw[0] * s, dw[1] * s, dw[2] * s])
            b = q_reference
            product = np.array([
                a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
                a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
                a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
                a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]])
            q_reference = product / np.sqrt(product @ product)

    width = previous_width
    if not stopped and np.isfinite(gripper_target):
        commanded = _clip(gripper_target, 0.0, params[P_WIDTH])
        width = previous_width + _clip(commanded - previous_width, -params[P_GRIP_STEP],
                                       params[P_GRIP_STEP])
    status[6] = width

    translation = _clip_norm(p_reference - p_measured, params[P_MAX_TE])
    R_reference = _quaternion_to_matrix(q_reference[0], q_reference[1], q_reference[2],
                                        q_reference[3])
    rotation = _clip_norm(_rotation_vector(R_reference @ R_measured.T), params[P_MAX_RE])
    J = point_jacobian(X, axes, origins, kind, coordinate, ancestor, tcp_body, p_measured, 7)
    twist = J @ v
    kr, kt = params[P_KR], params[P_KT]
    if update_dynamics:
        M = mass_matrix(X, axes, origins, kind, coordinate, ancestor, mass, com, inertia,
                        reflected, 7)
        D, N = _damping_and_nullspace(J, M, kr, kt, params[P_ZETA])
        dynamics = np.concatenate((D.ravel(), N.ravel()))
    else:
        D = dynamics[:36].copy().reshape(6, 6)
        N = dynamics[36:].copy().reshape(7, 7)
    e = np.concatenate((kr * rotation, kt * translation))
    F = e - D @ twist
    tau = J.T @ F + gravity_torque(X, axes, origins, kind, coordinate, ancestor, mass, com,
                                   gravity, 7)
    # Posture in the null space keeps the redundant elbow from drifting.
    k0 = params[P_K0]
    tau = tau + N @ (k0 * (q_home - q) - 2 * np.sqrt(k0) * v)
    for i in range(7):
        tau[i] = _clip(tau[i], -effort[i], effort[i])
    reference_out = np.empty(8)
    reference_out[:3] = p_reference
    reference_out[3:7] = q_reference
    reference_out[7] = counter
    fingers_out = np.array([width / 2, width / 2, 0.0, 0.0])
    return tau, fingers_out, status, reference_out, dynamics

