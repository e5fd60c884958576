"""Cartesian impedance control of the simulated FR3, with the robot's own protective stop.

This is the simulated counterpart of franky's Cartesian impedance motion on the real robot:
the 10 Hz TCP target is accepted (R4), approached by a reference that moves at bounded speed
(interpolation), and the reference-to-measured error is clipped before the stiffness acts
(error clipping as in SERL), so a distant target can never command a large force.
"""


import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis, Quaternion
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.framework import LeafSystem

from forcerft_drake.model_files import MAX_HALF_WIDTH
from forcerft_drake.stations.kinematics import Q_HOME, ArmModel, pose_error, pose_to_vector

# Layout of the `command_status` vector (DESIGN.md port contract).
STATUS_ACCEPTED = slice(0, 7)  # accepted absolute TCP target (x y z r p y) + gripper width
STATUS_REJECTED = 7  # 1 if the latest target was rejected (the previous one is held)
STATUS_PROTECTIVE_STOP = 8  # 1 once a protective stop has latched
STATUS_STOP_CAUSE = 9  # StopCause code
STATUS_SIZE = 10


class StopCause:
    NONE, FORCE, TORQUE, WORKSPACE, JOINT_LIMIT = 0, 1, 2, 3, 4
    # The hardware station's device faults (issue 12; stations/hardware_station.py).
    FT_TIMEOUT, FT_ORDER, FT_STATUS, FT_RANGE = 5, 6, 7, 8
    REFLEX, CONNECTION, GRIPPER, CAMERA, OPERATOR, DRIVER = 9, 10, 11, 12, 13, 14
    START_POSE = 15  # the move to R29's start pose ended out of tolerance
    NAMES = {0: "none", 1: "force", 2: "torque", 3: "workspace", 4: "joint_limit",
             5: "ft_timeout", 6: "ft_out_of_order", 7: "ft_status", 8: "ft_out_of_range",
             9: "robot_reflex", 10: "robot_connection", 11: "gripper", 12: "camera_stale",
             13: "operator_device", 14: "driver_error", 15: "start_pose"}


@dataclass
class ImpedanceParams:
    translational_stiffness: float = 1000.0  # N/m
    rotational_stiffness: float = 40.0  # N m/rad
    damping_ratio: float = 1.0
    max_translation_error: float = 0.02  # m; the most the stiffness ever sees (SERL clip)
    max_rotation_error: float = 0.25  # rad
    max_reference_speed: float = 0.25  # m/s of the interpolated reference
    max_reference_angular_speed: float = 1.5  # rad/s
    nullspace_stiffness: float = 5.0
    max_gripper_speed: float = 0.15  # m/s of the commanded opening
    # Protective stop, as the real robot's reflexes (R29: a protective stop fails the trial).
    max_force: float = 60.0  # N, magnitude of the compensated wrist force
    max_torque: float = 8.0  # N m about the TCP
    workspace_lower: list[float] = field(default_factory=lambda: [0.2, -0.45, -0.02])
    workspace_upper: list[float] = field(default_factory=lambda: [0.85, 0.45, 0.7])
    stop_check_period: float = 0.01  # s between wrench checks
    # s between updates of the configuration-dependent damping and null-space projector: they
    # change slowly with q, and recomputing them every 2 ms step costs a third of the loop.
    dynamics_period: float = 0.01
    # The loop as one compiled call (stations/compiled_impedance.py, numba): the same law
    # with its own kinematics, equal to round-off, not bit for bit; the station 1.3-1.5x
    # faster in one process (README, "Simulation speed"). The default since session 39,
    # once issue 2's table came out the same with it seed by seed and the shipped priors'
    # counts within one seed of the Python loop's; false runs the loop in Python on Drake's
    # kinematics.
    compiled: bool = True


class CartesianImpedanceController(LeafSystem):
    """Torque command for the arm and desired finger state for the gripper.

    Inputs: ``arm_state`` (q, v of the 7 joints), ``finger_state`` (q, v of 2 fingers),
    ``tcp_target`` (6, absolute pose x y z roll pitch yaw in the base frame), ``gripper_target``
    (1, opening width in m), ``wrench`` (6, compensated wrist wrench at the TCP, base frame).
    Outputs: ``arm_torque`` (7), ``finger_desired_state`` (4), ``command_status``
    (STATUS_SIZE). All outputs are discrete state: the controller runs at the plant step, as a
    real 1 kHz loop does, so nothing here feeds through.
    """

    def __init__(self, time_step: float, params: ImpedanceParams | None = None):
        super().__init__()
        self.params = params or ImpedanceParams()
        self.time_step = time_step
        self._model = ArmModel()
        self._stop_check_every = max(1, round(self.params.stop_check_period / time_step))
        self._dynamics_every = max(1, round(self.params.dynamics_period / time_step))

        self._arm_state = self.DeclareVectorInputPort("arm_state", 14)
        self._finger_state = self.DeclareVectorInputPort("finger_state", 4)
        self._tcp_target = self.DeclareVectorInputPort("tcp_target", 6)
        self._gripper_target = self.DeclareVectorInputPort("gripper_target", 1)
        self._wrench = self.DeclareVectorInputPort("wrench", 6)

        self._torque_index = self.DeclareDiscreteState(7)
        self._finger_index = self.DeclareDiscreteState(4)
        self._status_index = self.DeclareDiscreteState(STATUS_SIZE)
        # Reference pose (x y z, quaternion w x y z) and the step counter for wrench checks.
        self._reference_index = self.DeclareDiscreteState(8)
        # Operational-space damping D (6x6) and null-space projector N (7x7), row-major.
        self._dynamics_index = self.DeclareDiscreteState(36 + 49)

        self._groups = (self._torque_index, self._finger_index, self._status_index,
                        self._reference_index, self._dynamics_index)
        self.DeclareStateOutputPort("arm_torque", self._torque_index)
        self.DeclareStateOutputPort("finger_desired_state", self._finger_index)
        self.DeclareStateOutputPort("command_status", self._status_index)

        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self._kernel = None
        if self.params.compiled:
            self._kernel = _CompiledLoop(self._model, time_step)
            self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._compiled_update)
        else:
            self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)

    # -- helpers ----------------------------------------------------------------------------
    # This loop runs at every 2 ms plant step, so it avoids numpy's per-call overhead on
    # 3- to 7-vectors (np.any, np.clip and np.linalg.norm wrappers, list-to-array
    # conversions) with operations that give the same bits: the station stays
    # bit-identical (issue 14). Parameters are read at each step because the loopback cell
    # changes the gains while it runs.
    def _measure(self, context):
        x = self._arm_state.Eval(context)
        fingers = self._finger_state.Eval(context)
        self._model.set(x[:7], fingers[:2])
        return x[:7], x[7:], fingers

    def _gripper_command(self, context, previous_width: float, stopped: bool) -> float:
        target = float(self._gripper_target.Eval(context)[0])
        if stopped or not math.isfinite(target):
            return previous_width
        target = _clip(target, 0.0, 2 * MAX_HALF_WIDTH)
        step = self.params.max_gripper_speed * self.time_step
        return previous_width + _clip(target - previous_width, -step, step)

    def _initialize(self, context, discrete_state):
        q, _, fingers = self._measure(context)
        X = self._model.tcp_pose()
        quat = X.rotation().ToQuaternion().wxyz()
        width = float(np.clip(self._gripper_target.Eval(context)[0], 0, 2 * MAX_HALF_WIDTH))
        status = np.zeros(STATUS_SIZE)
        status[STATUS_ACCEPTED] = np.concatenate([pose_to_vector(X), [width]])
        discrete_state.set_value(self._torque_index, self._model.gravity_torque())
        discrete_state.set_value(self._finger_index, [width / 2, width / 2, 0, 0])
        discrete_state.set_value(self._status_index, status)
        discrete_state.set_value(
            self._reference_index, np.concatenate([X.translation(), quat, [0.0]]))
        D, N = self._damping_and_nullspace(self._model.tcp_jacobian())
        discrete_state.set_value(self._dynamics_index, np.concatenate([D.ravel(), N.ravel()]))

    def _damping_and_nullspace(self, J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Damping on the operational-space inertia, per block (rotation, translation):
        D = 2 zeta sqrt(k) Lambda_block^1/2, near critical anywhere in the workspace. Cross
        terms between the blocks are left out: at a 2 ms explicit step they push the light
        wrist joints past the stability limit. N projects posture torques into the null
        space of J^T."""
        p = self.params
        M = self._model.mass_matrix()
        Lambda = np.linalg.inv(J @ np.linalg.solve(M, J.T) + 1e-6 * np.eye(6))
        D = np.zeros((6, 6))
        for block, k in ((slice(0, 3), p.rotational_stiffness),
                         (slice(3, 6), p.translational_stiffness)):
            evals, evecs = np.linalg.eigh(Lambda[block, block])
            D[block, block] = (2 * p.damping_ratio * np.sqrt(k)) * (
                evecs @ np.diag(np.sqrt(np.maximum(evals, 0.0))) @ evecs.T)
        N = np.eye(7) - J.T @ np.linalg.pinv(J.T, rcond=1e-3)
        return D, N

    def _check_protective_stop(self, context, q, p_tcp, counter) -> int:
        p = self.params
        position = p_tcp.tolist()
        if (any(x < lo for x, lo in zip(position, p.workspace_lower, strict=True))
                or any(x > hi for x, hi in zip(position, p.workspace_upper, strict=True))):
            return StopCause.WORKSPACE
        if (q < self._model.arm_q_lower).any() or (q > self._model.arm_q_upper).any():
            return StopCause.JOINT_LIMIT
        if counter % self._stop_check_every == 0:
            w = self._wrench.Eval(context)
            if _norm(w[:3]) > p.max_force:
                return StopCause.FORCE
            if _norm(w[3:]) > p.max_torque:
                return StopCause.TORQUE
        return StopCause.NONE

    # -- the 1 kHz-style loop ---------------------------------------------------------------
    def _update(self, context, discrete_state):
        p = self.params
        q, v, _ = self._measure(context)
        status = context.get_discrete_state(self._status_index).value().copy()
        reference = context.get_discrete_state(self._reference_index).value().copy()
        counter = int(reference[7]) + 1
        X_measured = self._model.tcp_pose()
        X_reference = RigidTransform(_quat(reference[3:7]), reference[:3])
        stopped = status[STATUS_PROTECTIVE_STOP] > 0.5

        if not stopped:
            cause = self._check_protective_stop(context, q, X_measured.translation(), counter)
            if cause != StopCause.NONE:
                stopped = True
                status[STATUS_PROTECTIVE_STOP] = 1.0
                status[STATUS_STOP_CAUSE] = cause
                X_reference = X_measured  # brake where the reflex fired

        if not stopped:
            target = self._tcp_target.Eval(context)
            if np.isfinite(target).all():
                status[STATUS_ACCEPTED.start:STATUS_ACCEPTED.start + 6] = target
                status[STATUS_REJECTED] = 0.0
            else:
                status[STATUS_REJECTED] = 1.0  # hold the previous accepted target (R4)
            X_target = RigidTransform(RollPitchYaw(status[3:6]), status[:3])
            X_reference = _step_towards(
                X_reference, X_target,
                p.max_reference_speed * self.time_step,
                p.max_reference_angular_speed * self.time_step)

        width = self._gripper_command(context, 2 * context.get_discrete_state(
            self._finger_index).value()[0], stopped)
        status[6] = width

        error = pose_error(X_reference, X_measured)
        error[:3] = _clip_norm(error[:3], p.max_translation_error)
        error[3:] = _clip_norm(error[3:], p.max_rotation_error)
        J = self._model.tcp_jacobian()  # rows [w; v]
        twist = J @ v
        dynamics = context.get_discrete_state(self._dynamics_index).value()
        if counter % self._dynamics_every == 0:
            D, N = self._damping_and_nullspace(J)
            dynamics = np.concatenate([D.ravel(), N.ravel()])
        D, N = dynamics[:36].reshape(6, 6), dynamics[36:].reshape(7, 7)
        kr, kt = p.rotational_stiffness, p.translational_stiffness
        stiffness = np.array([kr, kr, kr, kt, kt, kt], dtype=float)
        e = np.concatenate([error[3:], error[:3]])
        F = stiffness * e - D @ twist
        tau = J.T @ F + self._model.gravity_torque()
        # Posture in the null space keeps the redundant elbow from drifting.
        k0 = p.nullspace_stiffness
        tau += N @ (k0 * (Q_HOME - q) - 2 * math.sqrt(k0) * v)
        effort = self._model.arm_effort
        tau = tau.clip(-effort, effort)

        quat = X_reference.rotation().ToQuaternion().wxyz()
        discrete_state.set_value(self._torque_index, tau)
        discrete_state.set_value(self._finger_index, [width / 2, width / 2, 0.0, 0.0])
        discrete_state.set_value(self._status_index, status)
        discrete_state.set_value(
            self._reference_index, np.concatenate([X_reference.translation(), quat, [counter]]))
        discrete_state.set_value(self._dynamics_index, dynamics)

    def _compiled_update(self, context, discrete_state):
        """``_update`` as one compiled call (``params.compiled``); its inputs are evaluated
        here, the wrench only where the stop check reads it."""
        kernel = self._kernel
        x = self._arm_state.Eval(context)
        status = context.get_discrete_state(self._status_index).value()
        reference = context.get_discrete_state(self._reference_index).value()
        counter = int(reference[7]) + 1
        # Python bools, so the compiled step has one signature.
        check_wrench = bool(counter % self._stop_check_every == 0
                            and status[STATUS_PROTECTIVE_STOP] <= 0.5)
        outputs = kernel.step(
            x[:7], x[7:], self._finger_state.Eval(context), status, reference,
            context.get_discrete_state(self._dynamics_index).value(),
            2 * context.get_discrete_state(self._finger_index).value()[0],
            self._tcp_target.Eval(context), float(self._gripper_target.Eval(context)[0]),
            self._wrench.Eval(context) if check_wrench else kernel.no_wrench, check_wrench,
            bool(counter % self._dynamics_every == 0), kernel.params(self.params),
            *kernel.arrays)
        for index, value in zip(self._groups, outputs, strict=True):
            discrete_state.set_value(index, value)


class _CompiledLoop:
    """What the compiled step takes besides the controller's state: the arm model's tree,
    its limits and the posture (stations/compiled_impedance.py)."""

    def __init__(self, model: ArmModel, time_step: float):
        from forcerft_drake.stations import compiled_impedance
        from forcerft_drake.stations.compiled_kinematics import Tree
        from forcerft_drake.stations.kinematics import X_GRIPPER_TCP

        tree = Tree.from_plant(model.plant)
        self.step = compiled_impedance.step
        self.time_step = time_step
        self._params_vector = compiled_impedance.params_vector
        self.no_wrench = np.zeros(6)
        self.arrays = (
            model.arm_q_lower.copy(), model.arm_q_upper.copy(), Q_HOME.copy(),
            model.arm_effort.astype(float), tree.parent, tree.kind, tree.coordinate,
            tree.X_PF, tree.X_FM0, tree.X_MB, tree.axis, tree.ancestor, tree.mass, tree.com,
            tree.inertia, tree.reflected, tree.gravity, tree.body("gripper_base"),
            X_GRIPPER_TCP.GetAsMatrix4())
        # numba loads the compiled code at the first call (0.4-0.9 s from its cache, half a
        # minute to compile without one): here, so that a paced station's first 2 ms step
        # does not stall its real-time loop, and a simulation's timing starts clean.
        self.load(ImpedanceParams())

    def params(self, p: ImpedanceParams) -> np.ndarray:
        return self._params_vector(p, self.time_step, 2 * MAX_HALF_WIDTH)

    def load(self, params: ImpedanceParams) -> None:
        """One step on a made-up state at home, with and without the wrench check and the
        dynamics update: the argument types of every call the controller makes."""
        reference = np.array([0.5, 0.0, 0.3, 0.0, 1.0, 0.0, 0.0, 0.0])
        target = np.array([0.5, 0.0, 0.3, np.pi, 0.0, 0.0])
        for flag in (False, True):
            self.step(Q_HOME.copy(), np.zeros(7), np.array([0.02, 0.02, 0.0, 0.0]),
                      np.zeros(STATUS_SIZE), reference, np.zeros(36 + 49), 0.04, target, 0.04,
                      np.zeros(6), flag, flag, self.params(params), *self.arrays)


def _norm(x: np.ndarray) -> float:
    """np.linalg.norm of a real vector is sqrt(x . x) (the same bits) at a tenth of its cost."""
    return math.sqrt(x.dot(x))


def _clip(x: float, lower: float, upper: float) -> float:
    """np.clip of a float, the same comparisons in the same order (signed zeros included)."""
    x = x if x > lower else lower
    return x if x < upper else upper


def _quat(wxyz):
    q = np.asarray(wxyz, dtype=float)
    return Quaternion(q / _norm(q))


def _clip_norm(x: np.ndarray, limit: float) -> np.ndarray:
    n = _norm(x)
    return x if n <= limit else x * (limit / n)


def _step_towards(X_from: RigidTransform, X_to: RigidTransform, max_step: float,
                  max_angle: float) -> RigidTransform:
    err = pose_error(X_to, X_from)
    dp = _clip_norm(err[:3], max_step)
    dw = _clip_norm(err[3:], max_angle)
    angle = _norm(dw)
    R = X_from.rotation()
    if angle > 1e-12:
        R = RotationMatrix(AngleAxis(angle, dw / angle)) @ R
    return RigidTransform(R, X_from.translation() + dp)


def warm_up_compiled() -> None:
    """Compile (or load from numba's cache, beside the modules) every function of the
    compiled loop (``params.compiled``) and of its tests, with the types they are called
    with: the first compilation takes about half a minute, a cached load a second or two
    (scripts/setup.sh runs this after each installation)."""
    from forcerft_drake.stations import compiled_kinematics as ck

    controller = CartesianImpedanceController(0.002, ImpedanceParams(compiled=True))
    tree = ck.Tree.from_plant(controller._model.plant)
    X, axes, origins = ck.forward(np.zeros(9), *tree.arrays())
    ck.point_jacobian(X, axes, origins, tree.kind, tree.coordinate, tree.ancestor, 1,
                      np.zeros(3), 7)
    ck.gravity_torque(X, axes, origins, tree.kind, tree.coordinate, tree.ancestor, tree.mass,
                      tree.com, tree.gravity, 7)
    ck.mass_matrix(X, axes, origins, tree.kind, tree.coordinate, tree.ancestor, tree.mass,
                   tree.com, tree.inertia, tree.reflected, 7)


if __name__ == "__main__":
    warm_up_compiled()
