"""Simulated HEX-E wrist force/torque sensor from a weld joint's reaction force (R1)."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import LeafSystem


class WristForceTorqueSensor(LeafSystem):
    """Compensated wrist wrench ``[f; m]`` (N, N m): moments about the TCP, base frame (R1).

    Sign: the wrench the *environment* exerts on the tool, so pressing the tool down onto a
    surface reads +f_z. The measuring weld's reaction force contains the tool's weight; it is
    removed as a real HEX-E set-up does with its configured tool load (mass and centre of mass
    of everything distal to the sensor, here evaluated at the current finger positions), so the
    unloaded sensor at rest reads zero. Inertial forces of the accelerating tool remain, as on
    the real sensor. Before the plant's first step the reaction forces are not yet computed
    (all zero); the sensor then reports zero rather than minus the tool weight.

    Inputs: ``reaction_forces`` and ``body_poses`` of ``plant``. Output: ``wrench`` (6).
    """

    def __init__(self, plant: MultibodyPlant, measurement_joint: str, tcp_body: str,
                 X_body_tcp: RigidTransform, tool_bodies: list[str]):
        super().__init__()
        joint = plant.GetJointByName(measurement_joint)
        self._joint_index = int(joint.index())
        self._child_index = int(joint.child_body().index())
        self._X_child_jc = joint.frame_on_child().GetFixedPoseInBodyFrame()
        self._tcp_index = int(plant.GetBodyByName(tcp_body).index())
        self._X_body_tcp = X_body_tcp
        self._tool = []
        for name in tool_bodies:
            body = plant.GetBodyByName(name)
            self._tool.append((int(body.index()), body.default_mass(),
                               body.default_com()))
        self._gravity = plant.gravity_field().gravity_vector()

        self.DeclareAbstractInputPort("reaction_forces",
                                      AbstractValue.Make([SpatialForce()]))
        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareVectorOutputPort("wrench", 6, self._calc_wrench)

    def _calc_wrench(self, context, output):
        reactions = self.get_input_port(0).Eval(context)
        poses = self.get_input_port(1).Eval(context)
        F_jc = reactions[self._joint_index]
        f_local = F_jc.translational()
        if not np.any(f_local) and not np.any(F_jc.rotational()):
            output.SetFromVector(np.zeros(6))
            return
        X_W_jc = poses[self._child_index] @ self._X_child_jc
        p_tcp = (poses[self._tcp_index] @ self._X_body_tcp).translation()
        R = X_W_jc.rotation().matrix()
        # Joint force on the tool, moved to the TCP point.
        f_joint = R @ f_local
        m_joint = R @ F_jc.rotational() + _cross(X_W_jc.translation() - p_tcp, f_joint)
        # Gravity on the tool bodies (the configured tool load): the moment of all tool
        # weights is that of the total weight at the tool's centre of mass.
        mass_moment = np.zeros(3)  # sum of m_i p_com_i
        total_mass = 0.0
        for index, mass, com in self._tool:
            mass_moment += mass * (poses[index] @ com)
            total_mass += mass
        f_grav = total_mass * self._gravity
        m_grav = _cross(mass_moment - total_mass * p_tcp, self._gravity)
        output.SetFromVector(np.concatenate([-f_joint - f_grav, -m_joint - m_grav]))


def _cross(a, b) -> np.ndarray:
    """3-vector cross product; np.cross costs ~40 us a call, this runs every plant step."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])
