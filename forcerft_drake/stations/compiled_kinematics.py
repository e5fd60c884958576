"""The arm and tool's kinematics and dynamics as compiled functions (issue 14).

The impedance loop runs at every 2 ms plant step. Timed in place, its arithmetic (the pose
algebra in Python, and Drake's FK, Jacobian, gravity and mass matrix of the arm model, each
behind a pybind11 call) was 32-45 % of the station's wall time (scripts/impedance_floor.py).
This module holds the same quantities as ``kinematics.ArmModel`` computes through Drake, for
a tree of revolute, prismatic and weld joints read from that model's own MultibodyPlant, as
numba functions on arrays: what the compiled impedance loop (``compiled_impedance``) calls.
They agree with Drake to round-off, not bit for bit (tests/test_compiled_kinematics.py).

``Tree`` reads the plant once; the functions take its arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from pydrake.multibody.tree import BodyIndex, JointIndex

WELD, REVOLUTE, PRISMATIC = 0, 1, 2


@dataclass
class Tree:
    """A MultibodyPlant's tree as arrays, bodies in topological order (world first).

    For body b > 0: ``parent[b]`` (an index in this order), ``kind[b]`` (WELD, REVOLUTE or
    PRISMATIC), ``coordinate[b]`` (its joint's position index, -1 for a weld), ``X_PF[b]``
    (the joint's parent frame in the parent body, 4x4), ``X_FM0[b]`` (a weld's fixed X_FM,
    else identity), ``X_MB[b]`` (the body in the joint's child frame), ``axis[b]`` (in F),
    ``mass[b]``, ``com[b]`` (in the body), ``inertia[b]`` (about the centre of mass, in the
    body). ``ancestor[b, j]`` is 1 where arm coordinate j moves body b. ``reflected`` is each
    arm coordinate's reflected rotor inertia (rotor inertia times gear ratio squared)."""

    parent: np.ndarray
    kind: np.ndarray
    coordinate: np.ndarray
    X_PF: np.ndarray
    X_FM0: np.ndarray
    X_MB: np.ndarray
    axis: np.ndarray
    mass: np.ndarray
    com: np.ndarray
    inertia: np.ndarray
    ancestor: np.ndarray
    reflected: np.ndarray
    gravity: np.ndarray
    names: list[str]

    @classmethod
    def from_plant(cls, plant, arm_coordinates: int = 7) -> Tree:
        joints = {}  # child body index -> joint
        for i in range(plant.num_joints()):
            joint = plant.get_joint(JointIndex(i))
            joints[int(joint.child_body().index())] = joint
        order = [0]  # world; breadth first over the joints
        while len(order) < plant.num_bodies():
            for child, joint in joints.items():
                if child not in order and int(joint.parent_body().index()) in order:
                    order.append(child)
        position = {body: k for k, body in enumerate(order)}
        n = len(order)
        tree = cls(
            parent=np.full(n, -1, dtype=np.int64), kind=np.zeros(n, dtype=np.int64),
            coordinate=np.full(n, -1, dtype=np.int64), X_PF=np.tile(np.eye(4), (n, 1, 1)),
            X_FM0=np.tile(np.eye(4), (n, 1, 1)), X_MB=np.tile(np.eye(4), (n, 1, 1)),
            axis=np.zeros((n, 3)), mass=np.zeros(n), com=np.zeros((n, 3)),
            inertia=np.zeros((n, 3, 3)), ancestor=np.zeros((n, arm_coordinates)),
            reflected=np.zeros(arm_coordinates), gravity=np.array(
                plant.gravity_field().gravity_vector(), dtype=float),
            names=[plant.get_body(BodyIndex(b)).name() for b in order])
        for k, body_index in enumerate(order[1:], start=1):
            joint = joints[body_index]
            tree.parent[k] = position[int(joint.parent_body().index())]
            tree.X_PF[k] = joint.frame_on_parent().GetFixedPoseInBodyFrame().GetAsMatrix4()
            tree.X_MB[k] = joint.frame_on_child().GetFixedPoseInBodyFrame().inverse(
                ).GetAsMatrix4()
            kind = joint.type_name()
            if kind == "revolute":
                tree.kind[k], tree.axis[k] = REVOLUTE, joint.revolute_axis()
            elif kind == "prismatic":
                tree.kind[k], tree.axis[k] = PRISMATIC, joint.translation_axis()
            elif kind == "weld":
                tree.X_FM0[k] = joint.X_FM().GetAsMatrix4()
            else:
                raise ValueError(f"joint {joint.name()}: {kind} joints are not supported")
            if kind != "weld":
                tree.coordinate[k] = joint.position_start()
            body = plant.get_body(BodyIndex(body_index))
            spatial = body.default_spatial_inertia()
            tree.mass[k] = spatial.get_mass()
            tree.com[k] = spatial.get_com()
            tree.inertia[k] = spatial.Shift(spatial.get_com()).CalcRotationalInertia(
                ).CopyToFullMatrix3() if tree.mass[k] > 0 else np.zeros((3, 3))
            parent_ancestors = tree.ancestor[tree.parent[k]]
            tree.ancestor[k] = parent_ancestors
            if kind == "revolute" and tree.coordinate[k] < arm_coordinates:
                tree.ancestor[k, tree.coordinate[k]] = 1.0
        for i in plant.GetJointActuatorIndices():
            actuator = plant.get_joint_actuator(i)
            start = actuator.joint().position_start()
            if start < arm_coordinates:
                tree.reflected[start] = (actuator.default_rotor_inertia()
                                         * actuator.default_gear_ratio() ** 2)
        return tree

    def body(self, name: str) -> int:
        return self.names.index(name)

    def arrays(self) -> tuple:
        """The arrays the compiled functions take, in their order."""
        return (self.parent, self.kind, self.coordinate, self.X_PF, self.X_FM0, self.X_MB,
                self.axis)


@numba.njit(cache=True)
def _mul4(A, B):
    C = np.empty((4, 4))
    for i in range(4):
        for j in range(4):
            C[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j] + A[i, 3] * B[3, j]
    return C


@numba.njit(cache=True)
def _rotate(X, v):
    """The rotation part of the 4x4 X applied to the 3-vector v."""
    return np.array([X[0, 0] * v[0] + X[0, 1] * v[1] + X[0, 2] * v[2],
                     X[1, 0] * v[0] + X[1, 1] * v[1] + X[1, 2] * v[2],
                     X[2, 0] * v[0] + X[2, 1] * v[1] + X[2, 2] * v[2]])


@numba.njit(cache=True)
def forward(q, parent, kind, coordinate, X_PF, X_FM0, X_MB, axis):
    """World poses of every body (n, 4, 4) and, per body, its joint's world axis and origin
    (n, 3 each; the origin of frame F)."""
    n = parent.shape[0]
    X = np.empty((n, 4, 4))
    X[0] = np.eye(4)
    axes = np.zeros((n, 3))
    origins = np.zeros((n, 3))
    for b in range(1, n):
        X_WF = _mul4(X[parent[b]], X_PF[b])
        X_FM = X_FM0[b].copy()
        if kind[b] == REVOLUTE:
            x, y, z = axis[b, 0], axis[b, 1], axis[b, 2]
            c, s = np.cos(q[coordinate[b]]), np.sin(q[coordinate[b]])
            t = 1.0 - c
            X_FM[0, 0], X_FM[0, 1], X_FM[0, 2] = t * x * x + c, t * x * y - s * z, t * x * z + s * y
            X_FM[1, 0], X_FM[1, 1], X_FM[1, 2] = t * x * y + s * z, t * y * y + c, t * y * z - s * x
            X_FM[2, 0], X_FM[2, 1], X_FM[2, 2] = t * x * z - s * y, t * y * z + s * x, t * z * z + c
        elif kind[b] == PRISMATIC:
            X_FM[:3, 3] = axis[b] * q[coordinate[b]]
        X[b] = _mul4(_mul4(X_WF, X_FM), X_MB[b])
        axes[b] = _rotate(X_WF, axis[b])
        origins[b] = X_WF[:3, 3]
    return X, axes, origins


@numba.njit(cache=True)
def point_jacobian(X, axes, origins, kind, coordinate, ancestor, body, p_W, arm):
    """6 x arm Jacobian [w; v] of the point p_W (world) fixed to ``body``, with respect to
    the arm's revolute coordinates 0..arm-1."""
    J = np.zeros((6, arm))
    for b in range(1, X.shape[0]):
        j = coordinate[b]
        if kind[b] == REVOLUTE and 0 <= j < arm and ancestor[body, j] > 0:
            a = axes[b]
            r = p_W - origins[b]
            J[0:3, j] = a
            J[3, j] = a[1] * r[2] - a[2] * r[1]
            J[4, j] = a[2] * r[0] - a[0] * r[2]
            J[5, j] = a[0] * r[1] - a[1] * r[0]
    return J


@numba.njit(cache=True)
def gravity_torque(X, axes, origins, kind, coordinate, ancestor, mass, com, gravity, arm):
    """The arm torques that hold the tree against gravity (minus Drake's
    CalcGravityGeneralizedForces, arm coordinates)."""
    tau = np.zeros(arm)
    for b in range(1, X.shape[0]):
        if mass[b] == 0.0:
            continue
        c = _rotate(X[b], com[b]) + X[b, :3, 3]
        f = mass[b] * gravity
        for k in range(1, X.shape[0]):
            j = coordinate[k]
            if kind[k] == REVOLUTE and 0 <= j < arm and ancestor[b, j] > 0:
                r = c - origins[k]
                a = axes[k]
                # a . (r x f): the moment of the body's weight about the joint's axis
                tau[j] -= (a[0] * (r[1] * f[2] - r[2] * f[1]) + a[1] * (r[2] * f[0] - r[0] * f[2])
                           + a[2] * (r[0] * f[1] - r[1] * f[0]))
    return tau


@numba.njit(cache=True)
def mass_matrix(X, axes, origins, kind, coordinate, ancestor, mass, com, inertia, reflected,
                arm):
    """The arm block of M(q), reflected rotor inertia included; the other coordinates (the
    fingers) held, as in Drake's arm block."""
    M = np.zeros((arm, arm))
    for b in range(1, X.shape[0]):
        if mass[b] == 0.0:
            continue
        R = np.ascontiguousarray(X[b, :3, :3])
        c = _rotate(X[b], com[b]) + X[b, :3, 3]
        J = point_jacobian(X, axes, origins, kind, coordinate, ancestor, b, c, arm)
        I_W = R @ np.ascontiguousarray(inertia[b]) @ R.T
        Jv, Jw = np.ascontiguousarray(J[3:]), np.ascontiguousarray(J[:3])
        M += mass[b] * (Jv.T @ Jv) + Jw.T @ I_W @ Jw
    for j in range(arm):
        M[j, j] += reflected[j]
    return M
