"""The scripted corrective operator of the insertion tasks (R11, R24, R30).

It stands in for the human with the SpaceMouse in simulation. It sees privileged state (the
held object's true pose and the fixture's true pose) and has explicit takeover and release
criteria. These are the same for every online variant (R30).

It takes over, after a grace period, a cool-down since the last release and at most
``max_takeovers`` times, when one of these holds:
- **excessive force:** the filtered force exceeds ``force_limit`` for ``force_time`` s;
- **stuck on the rim:** the object's tip is within ``rim_band`` above the entry but more
  than ``rim_offset`` off the axis, for ``rim_time`` s;
- **going down beside the fixture:** the tip is lower than ``low_band`` above the entry
  while more than ``wide_offset`` off the axis. The object is about to be put down next to
  the fixture, so it takes over at once;
- **no progress:** the distance to the goal (lateral offset plus height above the goal
  depth) has not shrunk by ``progress_step`` for ``stall_time`` s.

While in control it corrects like a person would. If the object is off the axis or turned,
it lifts the object to ``clearance`` above the entry, centres it (at most ``max_step`` per
decision) and turns it (``max_turn``). Once aligned, it descends ``descent_step`` per
decision.

It releases once the tip is ``release_depth`` inside and centred, or after ``max_duration``
s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcerft_drake.actions import wrap_angle
from forcerft_drake.systems.operator_base import Operator

# Memory slots.
BEST, T_PROGRESS, FORCE_SINCE, RIM_SINCE, T_TAKEOVER, T_RELEASE, TAKEOVERS, CAUSE = range(8)
CAUSES = {0: "none", 1: "force", 2: "rim", 3: "stall", 4: "beside"}


@dataclass(frozen=True)
class InsertionOperatorParams:
    grace: float = 2.0  # s before the first takeover
    cooldown: float = 3.0  # s after a release
    max_takeovers: int = 3
    force_limit: float = 25.0  # N
    force_time: float = 0.5  # s
    rim_band: float = 0.006  # m above the entry
    rim_offset: float = 0.002  # m off the axis
    rim_time: float = 1.5  # s
    low_band: float = 0.015  # m above the entry
    wide_offset: float = 0.01  # m off the axis
    stall_time: float = 6.0  # s
    progress_step: float = 0.002  # m
    clearance: float = 0.008  # m above the entry while aligning
    max_step: float = 0.002  # m per decision
    max_turn: float = 0.05  # rad per decision
    descent_step: float = 0.002  # m per decision
    aligned_offset: float = 0.0008  # m
    aligned_yaw: float = 0.03  # rad
    release_depth: float = 0.004  # m below the entry
    max_duration: float = 8.0  # s


class InsertionOperator(Operator):
    """Extra input ``held_object_pose`` (6, privileged: HeldObjectProbe)."""

    def __init__(self, initial_command, goal_xy, entry_z: float, goal_z: float,
                 fixture_yaw: float, symmetry: int, tip_below_origin: float,
                 params: InsertionOperatorParams = InsertionOperatorParams()):
        super().__init__(initial_command, memory_size=8)
        self._object = self.DeclareVectorInputPort("held_object_pose", 6)
        self.goal_xy = np.asarray(goal_xy, dtype=float)
        self.entry_z, self.goal_z = entry_z, goal_z
        self.fixture_yaw, self.symmetry = fixture_yaw, symmetry
        self.tip_below = tip_below_origin
        self.params = params

    def geometry(self, context) -> tuple[np.ndarray, float, float]:
        """(lateral offset of the tip from the axis, tip height above the entry, yaw
        error modulo the object's symmetry)."""
        pose = np.asarray(self._object.Eval(context))
        tip = pose[:3] - [0.0, 0.0, self.tip_below]
        yaw_error = 0.0
        if self.symmetry:
            period = 2 * np.pi / self.symmetry
            yaw_error = float((pose[5] - self.fixture_yaw + period / 2) % period - period / 2)
        return tip[:2] - self.goal_xy, float(tip[2] - self.entry_z), yaw_error

    def decide(self, context, t, s, w, in_control, target, memory):
        p = self.params
        lateral, height, yaw_error = self.geometry(context)
        offset = float(np.linalg.norm(lateral))
        if t == 0.0:
            memory[:] = [np.inf, 0.0, -1.0, -1.0, -1.0, -np.inf, 0.0, 0.0]
        progress = offset + max(height + self.entry_z - self.goal_z, 0.0)
        if progress < memory[BEST] - p.progress_step:
            memory[BEST], memory[T_PROGRESS] = progress, t
        if not in_control:
            force = np.linalg.norm(w[:3]) > p.force_limit
            memory[FORCE_SINCE] = (memory[FORCE_SINCE] if memory[FORCE_SINCE] >= 0 else t) \
                if force else -1.0
            rim = 0.0 <= height <= p.rim_band and offset > p.rim_offset
            memory[RIM_SINCE] = (memory[RIM_SINCE] if memory[RIM_SINCE] >= 0 else t) \
                if rim else -1.0
            allowed = (t >= p.grace and t - memory[T_RELEASE] >= p.cooldown
                       and memory[TAKEOVERS] < p.max_takeovers)
            cause = 0
            if memory[FORCE_SINCE] >= 0 and t - memory[FORCE_SINCE] >= p.force_time:
                cause = 1
            elif memory[RIM_SINCE] >= 0 and t - memory[RIM_SINCE] >= p.rim_time:
                cause = 2
            elif height <= p.low_band and offset > p.wide_offset:
                cause = 4
            elif t - memory[T_PROGRESS] >= p.stall_time:
                cause = 3
            if not (allowed and cause):
                return False, target
            memory[CAUSE], memory[T_TAKEOVER] = cause, t
            memory[TAKEOVERS] += 1
            target = np.r_[s[:6], target[6]]
        inside = height < -p.release_depth and offset < 2 * p.aligned_offset
        if inside or t - memory[T_TAKEOVER] >= p.max_duration:
            memory[T_RELEASE] = t
            memory[BEST], memory[T_PROGRESS] = progress, t  # progress is judged afresh
            return False, target
        command = np.r_[s[:6], target[6]]
        aligned = offset <= p.aligned_offset and abs(yaw_error) <= p.aligned_yaw
        step = np.clip(lateral, -p.max_step, p.max_step)
        command[:2] = s[:2] - step
        if aligned:
            command[2] = s[2] - p.descent_step
        else:
            rise = p.clearance - height if height < p.clearance else 0.0
            command[2] = s[2] + np.clip(rise, -p.max_step, 1.5 * p.max_step)
            command[5] = wrap_angle(s[5] - np.clip(yaw_error, -p.max_turn, p.max_turn))
        return True, command

    def _memory(self, context) -> np.ndarray:
        return context.get_discrete_state(0).value()[-8:]

    def takeovers(self, context) -> int:
        """How many times it has taken over so far (context: the operator's)."""
        return int(self._memory(context)[TAKEOVERS])

    def takeover_cause(self, context) -> str:
        """Why it took over last."""
        return CAUSES[int(self._memory(context)[CAUSE])]
