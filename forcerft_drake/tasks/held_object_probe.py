"""HeldObjectProbe: the privileged world pose of the held object (simulation only), for the
scripted operator's takeover criteria and corrections. Never given to a policy."""

from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from forcerft_drake.stations.kinematics import pose_to_vector


class HeldObjectProbe(LeafSystem):
    """Input ``body_poses`` (the plant's); output ``held_object_pose`` (6: x y z r p y)."""

    def __init__(self, plant, body: str):
        super().__init__()
        self._index = int(plant.GetBodyByName(body).index())
        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareVectorOutputPort("held_object_pose", 6, self._calc)

    def _calc(self, context, output):
        output.SetFromVector(pose_to_vector(self.get_input_port(0).Eval(context)[self._index]))
