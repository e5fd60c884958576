"""A private kinematic/dynamic model of arm + tool, for the systems that need FK and Jacobians.

Each system that needs one owns its own instance: a pydrake Context is not safe to share
between systems whose computations may interleave, so the model is a hidden cache (not Drake
state) by design.
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from forcerft_drake.model_files import FR3_URDF, TCP_OFFSET, TOOL_URDF

ARM_JOINTS = [f"fr3_joint{i}" for i in range(1, 8)]
FINGER_JOINTS = ["left_finger_joint", "right_finger_joint"]
# TCP midway between the fingertip pads (R1), in the gripper_base frame.
X_GRIPPER_TCP = RigidTransform([0.0, 0.0, TCP_OFFSET])
# Elbow-up, tool-down posture used as the null-space reference.
Q_HOME = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, np.pi / 4])


def add_arm_and_tool(plant: MultibodyPlant):
    """Parse FR3 and tool into ``plant``; weld base to world and sensor to flange."""
    parser = Parser(plant)
    arm = parser.AddModels(str(FR3_URDF))[0]
    tool = parser.AddModels(str(TOOL_URDF))[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("fr3_link0", arm))
    plant.WeldFrames(
        plant.GetFrameByName("fr3_link8", arm),
        plant.GetFrameByName("hexe_sensor", tool),
        RigidTransform(RotationMatrix.MakeZRotation(-np.pi / 4), [0, 0, 0]),
    )
    return arm, tool


class ArmModel:
    """FK, TCP Jacobian and gravity torques of the arm + tool (no task objects)."""

    def __init__(self):
        self.plant = MultibodyPlant(0.0)
        self.arm, self.tool = add_arm_and_tool(self.plant)
        self.plant.Finalize()
        self.context = self.plant.CreateDefaultContext()
        self.gripper_frame = self.plant.GetFrameByName("gripper_base")
        self.world = self.plant.world_frame()
        lower = self.plant.GetPositionLowerLimits()
        upper = self.plant.GetPositionUpperLimits()
        self.arm_q_lower, self.arm_q_upper = lower[:7], upper[:7]
        self.arm_effort = np.array(
            [self.plant.get_joint_actuator(i).effort_limit()
             for i in self.plant.GetJointActuatorIndices(self.arm)]
        )

    def set(self, q_arm: np.ndarray, q_fingers: np.ndarray | None = None) -> None:
        self.plant.SetPositions(self.context, self.arm, q_arm)
        if q_fingers is not None:
            self.plant.SetPositions(self.context, self.tool, q_fingers)

    def tcp_pose(self) -> RigidTransform:
        return self.gripper_frame.CalcPoseInWorld(self.context) @ X_GRIPPER_TCP

    def tcp_jacobian(self) -> np.ndarray:
        """6x7 spatial-velocity Jacobian [w; v] of the TCP point, in world, w.r.t. arm v."""
        J = self.plant.CalcJacobianSpatialVelocity(
            self.context, JacobianWrtVariable.kV, self.gripper_frame,
            X_GRIPPER_TCP.translation(), self.world, self.world)
        return J[:, :7]

    def mass_matrix(self) -> np.ndarray:
        """Arm block of M(q), reflected rotor inertia included."""
        return self.plant.CalcMassMatrix(self.context)[:7, :7]

    def gravity_torque(self) -> np.ndarray:
        return -self.plant.CalcGravityGeneralizedForces(self.context)[:7]

    def solve_ik(self, X_target: RigidTransform, q_seed: np.ndarray = Q_HOME,
                 iterations: int = 200) -> np.ndarray:
        """Damped least-squares IK for the TCP; raises if the pose is not reached."""
        q = np.array(q_seed, dtype=float)
        for _ in range(iterations):
            self.set(q)
            err = pose_error(X_target, self.tcp_pose())
            if np.linalg.norm(err[:3]) < 1e-6 and np.linalg.norm(err[3:]) < 1e-6:
                return q
            J = self.tcp_jacobian()
            Jr = np.vstack([J[3:], J[:3]])  # rows ordered [v; w] like err
            dq = Jr.T @ np.linalg.solve(Jr @ Jr.T + 1e-6 * np.eye(6), err)
            dq += 0.05 * (np.eye(7) - np.linalg.pinv(Jr) @ Jr) @ (Q_HOME - q)
            q = np.clip(q + dq, self.arm_q_lower + 1e-3, self.arm_q_upper - 1e-3)
        raise ValueError(f"IK did not converge for TCP target {pose_to_vector(X_target)}")


def pose_error(X_target: RigidTransform, X_current: RigidTransform) -> np.ndarray:
    """[translation error; rotation-vector error] of target w.r.t. current, world frame."""
    dp = X_target.translation() - X_current.translation()
    R_err = X_target.rotation() @ X_current.rotation().inverse()
    aa = R_err.ToAngleAxis()
    return np.concatenate([dp, aa.axis() * aa.angle()])


def pose_to_vector(X: RigidTransform) -> np.ndarray:
    """(x, y, z, roll, pitch, yaw); RPY as Drake's extrinsic X-Y-Z convention."""
    return np.concatenate([X.translation(), RollPitchYaw(X.rotation()).vector()])


def vector_to_pose(v: np.ndarray) -> RigidTransform:
    return RigidTransform(RollPitchYaw(v[3:6]), v[:3])
