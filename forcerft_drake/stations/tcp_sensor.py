"""Measured TCP state s_t (R1): position, roll-pitch-yaw (base frame) and gripper width."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import LeafSystem

from forcerft_drake.stations.kinematics import pose_to_vector


class TcpStateSensor(LeafSystem):
    """``tcp_state`` (7) = [x y z (m), roll pitch yaw (rad), width (m)].

    Inputs: ``body_poses`` of the plant and ``finger_state`` (q, v of both fingers); the width
    is the distance between the pads, i.e. the sum of the two finger positions.
    """

    def __init__(self, plant: MultibodyPlant, tcp_body: str, X_body_tcp: RigidTransform):
        super().__init__()
        self._body_index = int(plant.GetBodyByName(tcp_body).index())
        self._X_body_tcp = X_body_tcp
        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareVectorInputPort("finger_state", 4)
        self.DeclareVectorOutputPort("tcp_state", 7, self._calc)

    def _calc(self, context, output):
        X = self.get_input_port(0).Eval(context)[self._body_index] @ self._X_body_tcp
        fingers = self.get_input_port(1).Eval(context)
        output.SetFromVector(np.concatenate([pose_to_vector(X), [fingers[0] + fingers[1]]]))
