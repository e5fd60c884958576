"""A stand-in for ``franky`` (franky-control 2.0) at the API surface the FR3 driver uses
(issue 12, item 4), driven by a plant instead of libfranka's network protocol.

Why not a libfranka-protocol fake: ``franky-sim`` (PyPI) serves libfranka's protocol, but
its robots are torque-controlled and franky's Cartesian impedance motion is a client-side
torque loop, so the fake's plant would have to take joint torques and step at 1 kHz in real
time. The project's Drake plant runs at about 0.7x real time at a 1 ms step (DESIGN.md), on a
Python server, on two shared cores: the 1 kHz loop would miss its deadlines. Here the
station's own impedance controller (stations/impedance.py, the simulated counterpart of
franky's) closes the loop inside the plant, and this module reproduces franky's calls and
exceptions around it.

Names and signatures follow franky-control 2.0.0's pybind bindings (python/bind_*.cpp of
TimSchneider42/franky, v2.0.0; the wheel's ``franky/_franky.pyi`` is generated from them):
``Affine(translation, quaternion xyzw)`` or ``Affine(4x4)``, ``RobotPose.end_effector_pose``,
``CartesianReference(target=Affine)``, ``CartesianImpedanceTrackingMotion(
translational_stiffness=..., rotational_stiffness=..., translational_error_clip=...,
rotational_error_clip=...).set_reference`` (validated as franky does: an orthonormal
rotation, else ValueError), ``TorqueStopMotion``, ``Robot(fci_hostname)`` with
``set_collision_behavior(torque_thresholds, force_thresholds)``, ``move(motion,
asynchronous=True)``, ``poll_motion``, ``join_motion``, ``stop``, ``recover_from_errors``,
``has_errors``, ``is_in_control``, ``current_pose``, ``current_joint_positions``;
``ControlException`` (reflexes, and a torque motion preempted by ``stop``),
``NetworkException`` (a lost connection) and ``CommandException``, all of franky's
``Exception`` (``FrankaException`` here, so as not to shadow Python's). Where franky's
docstring and its code differ, the fake follows the code: ``poll_motion`` is
``joinMotion(0 ms)`` (include/franky/robot.hpp), True once the motion has ended, not while
it runs as its docstring says. The start pose's point-to-point
motion: ``CartesianMotion(target, ReferenceType.Absolute, relative_dynamics_factor=...)``
moved synchronously (franky's ``python/bind_motion_cartesian_pos.cpp``); its trajectory is
interpolated here and fed to the plant as references, within franky's Cartesian limits
scaled by the motion's and the robot's factors, and it ends where franky's position
controller would: at the target.

A plant is registered under a host name (``register_plant``); ``Robot`` of an unknown name
fails as libfranka does when nothing answers. A plant provides ``state()`` -> (alive
counter, end-effector pose as 4x4, q (7), reflex message or ""), ``send_reference(4x4)``,
``configure(gains: dict)``, ``set_collision(force, torque)`` and ``recover()``.
``KinematicPlant`` is a small plant for tests; the loopback cell's plant is a SimStation
(``hardware.loopback_link.LinkPlant``).
"""

from __future__ import annotations

import enum
import threading
import time

import numpy as np


class FrankaException(Exception):  # noqa: N818 - franky's ``Exception`` (franka::Exception)
    pass


class ControlException(FrankaException):  # noqa: N818 - franky's name
    pass


class NetworkException(FrankaException):  # noqa: N818 - franky's name
    pass


class CommandException(FrankaException):  # noqa: N818 - franky's name
    pass


class MotionReuseException(Exception):  # noqa: N818 - franky's name, not a franka one
    pass


PREEMPTED = "libfranka: Move command preempted!"


def _quat_to_matrix(q, normalize: bool = True) -> np.ndarray:
    """xyzw; with ``normalize=False`` as Eigen's toRotationMatrix, which franky's Affine uses:
    a quaternion not of unit norm gives a rotation block that is not orthonormal."""
    q = np.asarray(q, dtype=float)
    x, y, z, w = q / np.linalg.norm(q) if normalize else q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _slerp(q0, q1, s: float) -> np.ndarray:
    q0, q1 = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
    dot = float(np.dot(q0, q1))
    if dot < 0:  # the short way round
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    angle = np.arccos(dot)
    return (np.sin((1 - s) * angle) * q0 + np.sin(s * angle) * q1) / np.sin(angle)


def _matrix_to_quat(R) -> np.ndarray:
    """xyzw (franky's order), w >= 0."""
    R = np.asarray(R, dtype=float)
    t = np.trace(R)
    if t > 0:
        s = 2 * np.sqrt(t + 1)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * np.sqrt(1 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0] * 4
        q[i] = s / 4
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
        q[3] = (R[k, j] - R[j, k]) / s
    q = np.asarray(q)
    return q if q[3] >= 0 else -q


class Affine:
    def __init__(self, translation=None, quaternion=None, *, transformation_matrix=None):
        matrix = np.eye(4)
        if transformation_matrix is not None:
            matrix = np.array(transformation_matrix, dtype=float)
        elif translation is not None and np.shape(translation) == (4, 4):
            matrix = np.array(translation, dtype=float)
        elif isinstance(translation, Affine):
            matrix = translation.matrix.copy()
        else:
            if translation is not None:
                matrix[:3, 3] = np.asarray(translation, dtype=float)
            if quaternion is not None:  # franky's Affine does not normalize it
                matrix[:3, :3] = _quat_to_matrix(quaternion, normalize=False)
        self._matrix = matrix

    @property
    def matrix(self) -> np.ndarray:
        return self._matrix.copy()

    @property
    def translation(self) -> np.ndarray:
        return self._matrix[:3, 3].copy()

    @property
    def quaternion(self) -> np.ndarray:
        return _matrix_to_quat(self._matrix[:3, :3])

    @property
    def inverse(self) -> Affine:
        return Affine(np.linalg.inv(self._matrix))

    def __mul__(self, other: Affine) -> Affine:
        return Affine(self._matrix @ other._matrix)

    def __repr__(self) -> str:
        return f"Affine(t={self.translation.tolist()}, q={self.quaternion.tolist()})"


class RobotPose:
    def __init__(self, end_effector_pose: Affine, elbow_state=None):
        self.end_effector_pose = Affine(end_effector_pose)
        self.elbow_state = elbow_state


def _validate_isometry(matrix: np.ndarray, name: str, tolerance: float = 1e-6) -> None:
    """franky's validateIsometry (include/franky/motion/torque_control_utils.hpp)."""
    if not np.all(np.isfinite(matrix)):
        raise ValueError(f"{name} must contain only finite values")
    R = matrix[:3, :3]
    gram = R.T @ R  # Eigen's isApprox: Frobenius norms, relative to the smaller one
    if np.linalg.norm(gram - np.eye(3)) > tolerance * min(np.linalg.norm(gram), np.sqrt(3)):
        raise ValueError(f"{name} must have an orthonormal rotation block")
    if abs(np.linalg.det(R) - 1.0) > tolerance:
        raise ValueError(f"{name} must have a right-handed rotation block (det == +1)")
    if np.any(np.abs(matrix[3, :3]) > tolerance) or abs(matrix[3, 3] - 1.0) > tolerance:
        raise ValueError(f"{name} must have a homogeneous last row of (0, 0, 0, 1)")


class CartesianReference:
    def __init__(self, target: Affine | None = None, target_twist=None,
                 target_acceleration=None):
        if target is not None and not isinstance(target, Affine):  # pybind converts no array
            raise TypeError("CartesianReference: target must be an Affine")
        self.target = Affine() if target is None else Affine(target)
        self.target_twist, self.target_acceleration = target_twist, target_acceleration


class _Motion:
    """franky runs a motion object once (MotionReuseException, include/franky/robot.hpp)."""

    _started = False


class CartesianImpedanceTrackingMotion(_Motion):
    def __init__(self, translational_stiffness: float = 500, rotational_stiffness: float = 50,
                 translational_error_clip=(0.10, 0.10, 0.10),
                 rotational_error_clip=(0.25, 0.25, 0.25), gains_time_constant: float = 0.1,
                 **kwargs):
        self.gains = {"translational_stiffness": float(translational_stiffness),
                      "rotational_stiffness": float(rotational_stiffness),
                      "translational_error_clip":
                          np.asarray(translational_error_clip, dtype=float).tolist(),
                      "rotational_error_clip":
                          np.asarray(rotational_error_clip, dtype=float).tolist()}
        self.gains_time_constant = float(gains_time_constant)
        self._reference: CartesianReference | None = None
        self._robot: Robot | None = None

    def set_reference(self, reference: CartesianReference) -> None:
        matrix = reference.target.matrix
        _validate_isometry(matrix, "target")
        self._reference = reference
        robot = self._robot
        if robot is not None and robot.is_in_control and robot._motion is self:
            robot._plant.send_reference(matrix)

    def get_reference(self) -> CartesianReference | None:
        if self._reference is None:
            return None
        r = self._reference
        return CartesianReference(r.target, r.target_twist, r.target_acceleration)


class TorqueStopMotion(_Motion):
    """franky's graceful end of a torque motion: it damps the arm to rest where it is, then
    finishes (python/bind_motion_torque.cpp); the plant here holds the pose it has."""

    def __init__(self, damping=None, ramp_duration: float = 0.2, velocity_epsilon: float = 0.02,
                 max_duration: float = 2.0, compensate_coriolis: bool = True,
                 max_delta_tau: float = 1.0):
        self.ramp_duration, self.max_duration = float(ramp_duration), float(max_duration)


class ReferenceType(enum.Enum):
    Relative = 0
    Absolute = 1


# franky's Cartesian limits (src/robot.cpp, the values of a libfranka >= 0.10 build, as
# the FR3 needs): m/s, m/s^2, rad/s, rad/s^2; a relative dynamics factor scales them.
TRANSLATION_VELOCITY, TRANSLATION_ACCELERATION = 1.7, 13.0
ROTATION_VELOCITY, ROTATION_ACCELERATION = 2.5, 25.0
# A position-controlled FR3 ends its trajectory at the target; the cell's impedance-
# controlled plant lags it, so the motion ends once the plant has come to rest (moved less
# than REST_TRANSLATION / REST_ROTATION in REST_WINDOW), or after SETTLE_TIME (a robot
# that cannot get there: the station judges the miss).
REST_TRANSLATION, REST_ROTATION, REST_WINDOW, SETTLE_TIME = 1e-5, 5e-5, 0.04, 2.0
MOTION_STEP = 0.004  # s between the interpolated references (the loopback cell's chunk)


def _distance(X0: np.ndarray, X1: np.ndarray) -> tuple[float, float]:
    """(m, rad) between two poses."""
    cos = np.clip((np.trace(X0[:3, :3].T @ X1[:3, :3]) - 1) / 2, -1.0, 1.0)
    return float(np.linalg.norm(X1[:3, 3] - X0[:3, 3])), float(np.arccos(cos))


def _factor(value) -> float:
    return float(getattr(value, "velocity", value))  # RelativeDynamicsFactor or a number


class CartesianMotion(_Motion):
    def __init__(self, target, reference_type: ReferenceType = ReferenceType.Absolute,
                 relative_dynamics_factor=1.0, return_when_finished: bool = True,
                 ee_frame=None):
        pose = target.end_effector_pose if isinstance(target, RobotPose) else target
        if not isinstance(pose, Affine):  # franky: a CartesianState, RobotPose or Affine
            raise TypeError("CartesianMotion: target must be an Affine or a RobotPose")
        self.target = Affine(pose)
        self.reference_type = reference_type
        self.relative_dynamics_factor = relative_dynamics_factor
        self.return_when_finished = return_when_finished
        if ee_frame is not None:
            raise CommandException("the stand-in moves the end effector frame only")

    def duration(self, X0: np.ndarray, X1: np.ndarray, factor: float) -> float:
        """The quintic blend's length that keeps its peak speed (1.875 d/T) and
        acceleration (5.77 d/T^2) within the scaled limits, translation and rotation."""
        distance, angle = _distance(X0, X1)
        return max(1.875 * distance / (factor * TRANSLATION_VELOCITY),
                   np.sqrt(5.7735 * distance / (factor * TRANSLATION_ACCELERATION)),
                   1.875 * angle / (factor * ROTATION_VELOCITY),
                   np.sqrt(5.7735 * angle / (factor * ROTATION_ACCELERATION)))

    def waypoint(self, X0: np.ndarray, X1: np.ndarray, tau: float) -> np.ndarray:
        s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)  # rest to rest, smooth acceleration
        X = np.eye(4)
        X[:3, 3] = X0[:3, 3] + s * (X1[:3, 3] - X0[:3, 3])
        X[:3, :3] = _quat_to_matrix(_slerp(_matrix_to_quat(X0[:3, :3]),
                                           _matrix_to_quat(X1[:3, :3]), s))
        return X


_PLANTS: dict[str, object] = {}
_PLANTS_LOCK = threading.Lock()


def register_plant(hostname: str, plant) -> None:
    with _PLANTS_LOCK:
        _PLANTS[hostname] = plant


def unregister_plant(hostname: str) -> None:
    with _PLANTS_LOCK:
        _PLANTS.pop(hostname, None)


class Robot:
    control_rate = 0.001
    degrees_of_freedom = 7
    # s without a state: the connection is lost. libfranka gives up after a few missed
    # 1 kHz packets; the rehearsal's plant publishes after each chunk it advances, and
    # on a loaded 2-core machine 50 ms gaps happen (stops before any fault was injected).
    # Not a constructor argument: franky's Robot has none of the kind.
    state_timeout = 0.1
    # s recover_from_errors waits for the plant to clear its reflex: franky's blocks until
    # libfranka's automatic recovery has ended, and the loopback cell clears it a chunk later
    recover_timeout = 1.0

    def __init__(self, fci_hostname: str, relative_dynamics_factor: float = 1.0,
                 default_torque_threshold: float = 20.0, default_force_threshold: float = 30.0,
                 **kwargs):
        with _PLANTS_LOCK:
            plant = _PLANTS.get(fci_hostname)
        if plant is None:
            raise NetworkException(f"libfranka: Connection to FCI at {fci_hostname} timed "
                                   "out")
        self.fci_hostname = fci_hostname
        self.relative_dynamics_factor = relative_dynamics_factor
        self._plant = plant
        self._motion: CartesianImpedanceTrackingMotion | CartesianMotion | None = None
        self._error: Exception | None = None
        self._preempted = False  # the stored error is stop()'s preemption, not a fault
        self._failed = False  # a reflex or a lost connection ended a motion
        self._last_alive, self._alive_at = None, time.perf_counter()
        self._state = None
        plant.set_collision(default_force_threshold, default_torque_threshold)
        self._read()

    def _read(self):
        alive, pose, q, reflex = self._plant.state()
        now = time.perf_counter()
        if alive != self._last_alive:
            self._last_alive, self._alive_at = alive, now
        self._state = (pose, q)
        if self._motion is not None and self._error is None:
            if reflex:
                self._error = ControlException(
                    f"libfranka: Move command aborted: motion aborted by reflex! [{reflex}]")
            elif now - self._alive_at > self.state_timeout:
                self._error = NetworkException("libfranka: UDP receive: Timeout")
        return self._state

    def set_collision_behavior(self, torque_thresholds, force_thresholds) -> None:
        self._plant.set_collision(float(np.max(force_thresholds)),
                                  float(np.max(torque_thresholds)))

    def move(self, motion, asynchronous: bool = False) -> None:
        if not isinstance(motion, CartesianMotion | CartesianImpedanceTrackingMotion
                          | TorqueStopMotion):
            raise CommandException("the stand-in runs CartesianImpedanceTrackingMotion, "
                                   "TorqueStopMotion and CartesianMotion only")
        if motion._started:
            raise MotionReuseException("the motion has already been started")
        if self._error is not None or self.has_errors:
            raise ControlException("libfranka: Move command rejected: robot has errors")
        motion._started = True
        if isinstance(motion, CartesianMotion):
            self._move_cartesian(motion, asynchronous)
            return
        if isinstance(motion, TorqueStopMotion):
            # takes over the running torque motion and ends at rest, where the arm is
            if isinstance(self._motion, CartesianImpedanceTrackingMotion):
                pose, _ = self._read()
                self._plant.send_reference(np.array(pose, dtype=float))
                self._motion = None
            return
        self._plant.configure(motion.gains)
        motion._robot = self
        self._motion = motion
        # franky's tracking motion starts from the measured pose until a reference is set
        # (initImpl, src/motion/cartesian_impedance_tracking_motion.cpp)
        reference = (motion._reference.target.matrix if motion._reference is not None
                     else np.array(self._read()[0], dtype=float))
        self._plant.send_reference(reference)
        if not asynchronous:
            self.join_motion()

    def _move_cartesian(self, motion: CartesianMotion, asynchronous: bool) -> None:
        if asynchronous or not motion.return_when_finished:
            raise CommandException("the stand-in runs a CartesianMotion synchronously only")
        if self._motion is not None:
            raise CommandException("the stand-in does not switch control modes mid-motion")
        X0, _ = self._read()
        X0 = np.array(X0, dtype=float)
        X1 = motion.target.matrix
        if motion.reference_type is ReferenceType.Relative:
            X1 = X0 @ X1
        factor = _factor(motion.relative_dynamics_factor) * _factor(
            self.relative_dynamics_factor)
        length = motion.duration(X0, X1, factor)
        self._motion = motion
        start = time.perf_counter()
        window = max(1, round(REST_WINDOW / MOTION_STEP))
        poses = []
        while True:
            elapsed = time.perf_counter() - start
            tau = 1.0 if length <= 0 else min(1.0, elapsed / length)
            self._plant.send_reference(motion.waypoint(X0, X1, tau))
            time.sleep(MOTION_STEP)
            self._read()
            self._raise_error()
            if tau < 1.0:
                continue
            poses.append(np.array(self._state[0], dtype=float))
            if len(poses) > window:
                moved, turned = _distance(poses[-1 - window], poses[-1])
                if moved <= REST_TRANSLATION and turned <= REST_ROTATION:
                    break
            if elapsed > length + SETTLE_TIME:
                break
        self._motion = None

    def _raise_error(self) -> None:
        """A reflex or a lost connection ends the motion and leaves the robot in error
        until recover_from_errors, as libfranka's do; a preemption by ``stop`` ends it
        without an error. Raised once, as franky rethrows its stored exception once."""
        if self._error is not None:
            error, self._error, self._motion = self._error, None, None
            self._failed, self._preempted = not self._preempted, False
            raise error

    def poll_motion(self) -> bool:
        """franky's joinMotion(0 ms): True once the motion has ended (or none runs)."""
        self._read()
        self._raise_error()
        return self._motion is None

    def join_motion(self, timeout: float | None = None) -> bool:
        deadline = None if timeout is None else time.monotonic() + timeout
        while deadline is None or time.monotonic() < deadline:
            if self.poll_motion():
                return True
            time.sleep(0.01)
        return False

    def stop(self) -> None:
        """libfranka's stop: a running control loop is preempted with a ControlException,
        which the next poll_motion or join_motion raises."""
        if self._motion is not None and self._error is None:
            self._error, self._preempted = ControlException(PREEMPTED), True

    def recover_from_errors(self) -> bool:
        self._plant.recover()
        deadline = time.monotonic() + self.recover_timeout
        while self._plant.state()[3] and time.monotonic() < deadline:
            time.sleep(0.005)
        self._error, self._failed, self._preempted = None, False, False
        return not self.has_errors  # franky's: whether the recovery succeeded

    @property
    def has_errors(self) -> bool:
        self._read()
        return bool(self._failed or self._plant.state()[3])

    @property
    def is_in_control(self) -> bool:
        self._read()
        return self._motion is not None and self._error is None

    @property
    def current_pose(self) -> RobotPose:
        pose, _ = self._read()
        return RobotPose(Affine(pose))

    @property
    def current_joint_positions(self) -> np.ndarray:
        _, q = self._read()
        return np.array(q, dtype=float)


class KinematicPlant:
    """A plant for tests: the end effector moves to the reference at ``speed`` (m/s, and
    rad/s of the rotation), computed when read; ``reflex`` (a message) aborts motions;
    ``frozen`` stops its state from updating (a lost connection)."""

    def __init__(self, pose=None, speed: float = 0.1):
        self.pose = np.eye(4) if pose is None else np.array(pose, dtype=float)
        self.reference = self.pose.copy()
        self.speed = speed
        self.gains: dict = {}
        self.collision = (None, None)
        self.reflex = ""
        self.frozen = False
        self._alive = 0
        self._at = time.perf_counter()

    def state(self):
        now = time.perf_counter()
        if not self.frozen:
            step = self.speed * (now - self._at)
            delta = self.reference[:3, 3] - self.pose[:3, 3]
            distance = np.linalg.norm(delta)
            if distance > 0:
                self.pose[:3, 3] += delta * min(1.0, step / distance)
            self.pose[:3, :3] = self.reference[:3, :3]
            self._alive += 1
        self._at = now
        return self._alive, self.pose.copy(), np.zeros(7), self.reflex

    def send_reference(self, matrix) -> None:
        self.reference = np.array(matrix, dtype=float)

    def configure(self, gains: dict) -> None:
        self.gains = dict(gains)

    def set_collision(self, force: float, torque: float) -> None:
        self.collision = (force, torque)

    def recover(self) -> None:
        self.reflex = ""
