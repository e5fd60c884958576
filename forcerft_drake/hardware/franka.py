"""The FR3 through franky-control (issue 12, item 2): Cartesian impedance tracking of the
station's reference, franky's collision thresholds from the scenario, and reflexes and
connection losses reported, never raised, once the motion runs.

franky's ``CartesianImpedanceTrackingMotion`` keeps one impedance controller alive in
franky's 1 kHz C++ loop and reads the newest reference every cycle (a wait-free buffer,
src/motion/cartesian_impedance_tracking_motion.cpp of franky 2.0.0); the station updates
it from its own loop (the interpolated 10 Hz target, as the simulated impedance controller
does), so no motion is re-issued per decision. franky clips the error per axis
(src/motion/cartesian_impedance_base.cpp, cwiseMin/cwiseMax); the simulated controller
clips its norm: the same clip value bounds the force by at most sqrt(3) more here.

The TCP is ``ee_to_tcp`` in franky's end-effector frame (``current_pose`` is libfranka's
O_T_EE, include/franky/robot.hpp: the frame Desk's end-effector configuration defines);
identity when Desk's end effector is already the TCP.

Before the tracking starts, ``move_to`` brings the TCP to an episode's start pose (R29)
with franky's own point-to-point motion, ``CartesianMotion(Affine, ReferenceType.Absolute,
relative_dynamics_factor=...)`` (python/bind_motion_cartesian_pos.cpp of franky): a
jerk-limited trajectory of the robot's own position controller, which ends at its target,
where the impedance motion would leave the stiffness's static error. The factor scales
franky's Cartesian velocity, acceleration and jerk limits.

``franky`` is the module to use: the real one (``import franky``), or
``forcerft_drake.hardware.fake_franky`` in loopback.
"""

from __future__ import annotations

import numpy as np

from forcerft_drake.errors import ForceRFTError

REFLEX, CONNECTION = "reflex", "connection"
# s to wait for franky's TorqueStopMotion, which gives up by itself after its max_duration
# (2 s by default, python/bind_motion_torque.cpp of franky)
STOP_TIMEOUT = 3.0


class FrankaArm:
    def __init__(self, host: str, *, franky=None, translational_stiffness: float = 1000.0,
                 rotational_stiffness: float = 40.0, max_translation_error: float = 0.02,
                 max_rotation_error: float = 0.25, collision_force: float = 80.0,
                 collision_torque: float = 30.0, X_ee_tcp: np.ndarray | None = None):
        self.host = host
        self._franky = franky
        self.gains = dict(translational_stiffness=translational_stiffness,
                          rotational_stiffness=rotational_stiffness,
                          translational_error_clip=np.full(3, max_translation_error),
                          rotational_error_clip=np.full(3, max_rotation_error))
        self.collision_force, self.collision_torque = collision_force, collision_torque
        self.X_ee_tcp = np.eye(4) if X_ee_tcp is None else np.asarray(X_ee_tcp, float)
        self._X_tcp_ee = np.linalg.inv(self.X_ee_tcp)
        self._identity = bool(np.allclose(self.X_ee_tcp, np.eye(4)))
        self.robot = self.motion = None
        self.recovered = False

    def connect(self) -> np.ndarray:
        """``open`` and ``start_tracking``: the impedance motion holds the current pose;
        returns X_base_tcp (4x4)."""
        self.open()
        return self.start_tracking()

    def open(self) -> None:
        """Connect, recover from a previous episode's errors and set the collision
        thresholds; nothing moves. A robot that does not answer is one ForceRFTError
        line."""
        franky = self._franky
        if franky is None:
            try:
                import franky
            except ImportError:
                raise ForceRFTError("the FR3 needs franky-control: pip install "
                                    "'forcerft_drake[hardware]'") from None
            self._franky = franky
        try:
            robot = franky.Robot(self.host)
        except Exception as error:  # noqa: BLE001 - libfranka's exceptions, one line
            raise ForceRFTError(f"FR3 at {self.host}: {str(error).splitlines()[0]}") from None
        self.robot = robot
        try:
            if robot.has_errors:  # a reflex of the previous episode (R29: a new trial)
                self.recovered = bool(robot.recover_from_errors())
            robot.set_collision_behavior([self.collision_torque] * 7,
                                         [self.collision_force] * 6)
        except Exception as error:  # noqa: BLE001
            raise ForceRFTError(f"FR3 at {self.host}: {str(error).splitlines()[0]}") from None

    def move_to(self, X_base_tcp: np.ndarray, speed_factor: float) -> tuple[str, str] | None:
        """Move the TCP to ``X_base_tcp`` and return when the motion has ended (R29's start
        pose); None, or (reflex | connection, libfranka's message) as ``poll`` reports
        them: a fault during the move is the same protective stop as during tracking.
        Only before ``start_tracking``: franky runs one motion, of one control mode, at a
        time."""
        if self.motion is not None:
            raise RuntimeError("move_to runs before the impedance tracking starts")
        franky = self._franky
        X_ee = np.asarray(X_base_tcp, dtype=float) @ self._X_tcp_ee
        try:
            motion = franky.CartesianMotion(self._affine(X_ee), franky.ReferenceType.Absolute,
                                            relative_dynamics_factor=float(speed_factor))
            self.robot.move(motion)  # synchronous: its reflex is raised here, not polled
        except Exception as error:  # noqa: BLE001 - classified as the tracking's faults
            return self._fault(error)
        return None

    def start_tracking(self) -> np.ndarray:
        """Start the impedance motion at the current pose; returns X_base_tcp (4x4)."""
        franky = self._franky
        try:
            self.motion = franky.CartesianImpedanceTrackingMotion(**self.gains)
            # seeded where the robot is, as franky's CartesianImpedanceTracker does
            # (franky/tracker.py), so that the first cycle pulls nowhere
            X_ee = self.robot.current_pose.end_effector_pose
            self.motion.set_reference(franky.CartesianReference(target=X_ee))
            self.robot.move(self.motion, asynchronous=True)
        except Exception as error:  # noqa: BLE001
            self.motion = None
            raise ForceRFTError(f"FR3 at {self.host}: cannot start the impedance motion: "
                                f"{str(error).splitlines()[0]}") from None
        return self.tcp_pose()

    def tcp_pose(self) -> np.ndarray:
        X_ee = np.asarray(self.robot.current_pose.end_effector_pose.matrix, dtype=float)
        return X_ee if self._identity else X_ee @ self.X_ee_tcp

    def joint_positions(self) -> np.ndarray:
        return np.asarray(self.robot.current_joint_positions, dtype=float)

    def send(self, X_base_tcp: np.ndarray) -> None:
        """The new reference of the impedance motion (the TCP pose in the base frame)."""
        X_ee = np.asarray(X_base_tcp, dtype=float) @ self._X_tcp_ee
        self.motion.set_reference(self._franky.CartesianReference(target=self._affine(X_ee)))

    def _affine(self, X: np.ndarray):
        from pydrake.math import RotationMatrix

        # franky's Affine(translation, quaternion xyzw) takes the quaternion as given
        # (python/bind_state_repr.cpp), and set_reference rejects a rotation that is not
        # orthonormal to 1e-6 (validateIsometry, include/franky/motion/
        # torque_control_utils.hpp) with a ValueError: a unit quaternion of the nearest
        # rotation re-orthonormalizes what the 4x4 products accumulated.
        R = RotationMatrix.ProjectToRotationMatrix(np.asarray(X[:3, :3], dtype=float))
        q = R.ToQuaternion()  # Drake's is unit, wxyz
        return self._franky.Affine(X[:3, 3], np.array([q.x(), q.y(), q.z(), q.w()]))

    def poll(self) -> tuple[str, str] | None:
        """None while the motion runs; otherwise (reflex | connection, libfranka's message)."""
        # poll_motion is franky's joinMotion(0 ms) (include/franky/robot.hpp): True once
        # the motion has ended, though its docstring and stub say "still in motion".
        # Whether it runs is read from is_in_control, before the poll, so that a motion
        # ending between the two is reported by the poll's exception, with its cause.
        try:
            running = self.robot.is_in_control
            self.robot.poll_motion()  # raises what ended the motion, once
        except Exception as error:  # noqa: BLE001 - anything stops the robot
            return self._fault(error)
        return None if running else (REFLEX, "the impedance motion ended")

    def _fault(self, error: Exception) -> tuple[str, str]:
        franky = self._franky
        if isinstance(error, franky.NetworkException):
            return CONNECTION, str(error).splitlines()[0]
        if isinstance(error, franky.ControlException):
            message = str(error).splitlines()[0]
            lost = "communication_constraints_violation" in message
            return (CONNECTION if lost else REFLEX), message
        return REFLEX, f"{type(error).__name__}: {error}"

    def stop(self) -> None:
        """End the impedance motion with franky's TorqueStopMotion: Robot.stop preempts a
        torque loop without ramping the torque down (doc/guide/impedance-control.md of
        franky, "Ending a Torque Motion"); it is the fallback when the ramp does not end."""
        robot = self.robot
        if robot is None:
            return
        try:
            if self.motion is not None and robot.is_in_control:
                robot.move(self._franky.TorqueStopMotion(), asynchronous=True)
                if robot.join_motion(timeout=STOP_TIMEOUT):
                    return
            robot.stop()
        except Exception:  # noqa: BLE001 - stopping a robot that is gone, or already stopped
            pass

    def close(self) -> None:
        self.stop()
        self.robot = self.motion = None
