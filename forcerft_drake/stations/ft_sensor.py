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
        # The tool's weight is constant: summed once, in the order the loop below used to.
        total_mass = 0.0
        for _, mass, _ in self._tool:
            total_mass += mass
        self._tool_mass, self._tool_weight = total_mass, total_mass * self._gravity

        self.DeclareAbstractInputPort("reaction_forces",
                                      AbstractValue.Make([SpatialForce()]))
        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareVectorOutputPort("wrench", 6, self._calc_wrench)

    def _calc_wrench(self, context, output):
        # Evaluated at every 2 ms step once the controller's WrenchFilter reads it, so each
        # numpy call counts; the arithmetic and its order are unchanged (bit-identical).
        reactions = self.get_input_port(0).Eval(context)
        poses = self.get_input_port(1).Eval(context)
        F_jc = reactions[self._joint_index]
        f_local, m_local = F_jc.translational(), F_jc.rotational()
        if not f_local.any() and not m_local.any():
            output.SetFromVector(np.zeros(6))
            return
        X_W_jc = poses[self._child_index] @ self._X_child_jc
        p_tcp = (poses[self._tcp_index] @ self._X_body_tcp).translation()
        R = X_W_jc.rotation().matrix()
        # Joint force on the tool, moved to the TCP point.
        f_joint = R @ f_local
        m_joint = R @ m_local + _cross(X_W_jc.translation() - p_tcp, f_joint)
        # Gravity on the tool bodies (the configured tool load): the moment of all tool
        # weights is that of the total weight at the tool's centre of mass.
        mass_moment = np.zeros(3)  # sum of m_i p_com_i
        for index, mass, com in self._tool:
            mass_moment += mass * (poses[index] @ com)
        m_grav = _cross(mass_moment - self._tool_mass * p_tcp, self._gravity)
        output.SetFromVector(np.concatenate([-f_joint - self._tool_weight, -m_joint - m_grav]))


def _cross(a, b) -> np.ndarray:
    """3-vector cross product; np.cross costs ~40 us a call, and this runs every plant step.
    On Python floats (the same IEEE products and differences as numpy's scalars)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
