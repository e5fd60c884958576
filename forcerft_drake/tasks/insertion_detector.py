"""InsertionDetector: the frozen reward detector of the insertion tasks (R20).

It sees only what a real robot has. From perception: the camera-grade estimate of the
opening and of the object's pose in the grasp (``InitialState.params['perceived']``). From
the robot: the measured TCP state. It never sees the simulator's object pose.

When the fingers open past ``release_width`` it freezes its verdict: success if, at that
moment, the estimated object tip was within ``depth_tolerance`` of the goal depth and within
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
        self._tcp_state = self.DeclareVectorInputPort("tcp_state", 7)
        self._state = self.DeclareDiscreteState(2)  # decided, verdict
        self.DeclareVectorOutputPort("success", 1, lambda c, o: o.SetFromVector(
            [c.get_discrete_state(self._state).value()[1]]),
            {self.discrete_state_ticket(self._state)})
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def _update(self, context, discrete_state):
        decided, _ = context.get_discrete_state(self._state).value()
        s = np.asarray(self._tcp_state.Eval(context))
        if decided or s[6] < self._release_width:
            return
        tip = (vector_to_pose(s[:6]) @ self._X_tcp_obj).translation()
        ok = (tip[2] <= self._goal_z + self._depth_tol
              and np.linalg.norm(tip[:2] - self._axis) <= self._lateral_tol)
        discrete_state.get_mutable_vector(self._state).SetFromVector([1.0, float(ok)])
