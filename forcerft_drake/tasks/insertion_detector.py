"""InsertionDetector: the frozen reward detector of the insertion tasks (R20).

It sees only what a real robot has. From perception: the camera-grade estimate of the
opening and of the object's pose in the grasp (``InitialState.params['perceived']``). From
the robot: the measured TCP state. It never sees the simulator's object pose.

While the fingers still hold the object (opening below the grasp width + 2 mm) it keeps the
latest estimate of the object's tip from the TCP pose and the perceived grasp. Its verdict,
read at any time, is success if the fingers are now open past ``release_width`` and that last
held estimate was within ``depth_tolerance`` of the goal depth and within
``lateral_tolerance`` of the perceived axis. The operator's annotation, the task's privileged
success predicate, is recorded beside it, and R_pol admits an episode only when the two
agree.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from forcerft_drake.stations.kinematics import vector_to_pose


class InsertionDetector(LeafSystem):
    """Input ``tcp_state`` (7); output ``success`` (1: 1 success, 0 not (yet))."""

    def __init__(self, init, release_width: float, depth_tolerance: float = 0.004,
                 lateral_tolerance: float = 0.006, period: float = 0.1):
        super().__init__()
        from forcerft_drake.tasks.insertion import grasp_transform

        perceived = init.params["perceived"]
        fixture = np.asarray(perceived["fixture"])  # x y z(entry) yaw
        self._X_tcp_obj = grasp_transform(perceived["grasp"])
        self._axis = fixture[:2]
        self._goal_z = init.params["goal_depth_z"] + fixture[2] - init.params["entry_z"]
        self._release_width = release_width
        self._depth_tol, self._lateral_tol = depth_tolerance, lateral_tolerance
        self._held_width = init.gripper_width + 0.002
        self._tcp_state = self.DeclareVectorInputPort("tcp_state", 7)
        self._tip = self.DeclareDiscreteState(np.full(3, np.nan))  # last held tip estimate
        self.DeclareVectorOutputPort("success", 1, self._calc_success)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def _calc_success(self, context, output):
        tip = context.get_discrete_state(self._tip).value()
        released = self._tcp_state.Eval(context)[6] >= self._release_width
        ok = (released and np.all(np.isfinite(tip))
              and tip[2] <= self._goal_z + self._depth_tol
              and np.linalg.norm(tip[:2] - self._axis) <= self._lateral_tol)
        output.SetFromVector([float(ok)])

    def _update(self, context, discrete_state):
        s = np.asarray(self._tcp_state.Eval(context))
        if s[6] < self._held_width:
            tip = (vector_to_pose(s[:6]) @ self._X_tcp_obj).translation()
            discrete_state.get_mutable_vector(self._tip).SetFromVector(tip)
