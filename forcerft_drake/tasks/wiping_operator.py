"""The scripted corrective operator of whiteboard wiping (R11, R24, R30).

It stands in for the person with the SpaceMouse. It sees privileged state: the ink left on
every cell (``ink``) and the true grasp of the eraser. Its criteria are explicit and the
same for every online variant (R30).

It takes over, after a grace period and a cool-down since the last release, when one of
these holds:
- **fast approach:** the eraser is less than ``approach_band`` above the board and going
  down faster than ``approach_speed``. The priors' typical failure is bringing the eraser
  down at 5-10 cm/s: the impact trips the 60 N protective stop within one decision, long
  before the filtered force shows it, so a person intervenes on the motion;
- **excessive force:** the wrist force along the tool presses harder than ``force_limit``
  for ``force_time`` s;
- **no progress:** the ink left has not dropped by ``progress_step`` (a fraction of a cell)
  for ``stall_time`` s;
- **not finishing:** all ink is gone but the robot has not lifted the eraser and stopped
  within ``finish_time`` s.
The first two count against ``max_takeovers``; finishing is always allowed.

While in control it wipes like a person would: lift off the board, move above the stroke
with the most ink left, touch down, wipe back and forth along it pressing
``target_force`` (regulated from the wrist force), and lift again when it is clean. It
releases then, if ink is left elsewhere, or after ``max_duration`` s. When no ink is left
it lifts the eraser ``hover`` above the board and holds still until the episode ends.

Given the ink region's sweep lines (``lines``; the scenario's expert sweeps them, ``expert.wipe:
sweeps``), it corrects the way those demonstrations wipe instead: it comes down on the line
and end nearest the felt and sweeps the lines boustrophedon from there, pressed, reversing
at the end of a cycle while ink is left. A prior trained on sweeps and corrected by stroke
wiping sees two policies for the same states (docs/prior.md, "Session 44").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcerft_drake.systems.operator_base import Operator
from forcerft_drake.tasks.wiping_passes import slide_toward, stroke_span, sweep_route

# Memory slots. Sweeping, LEG is the index of the route's next waypoint, PASSES the cycles
# done and ROUTE_X, ROUTE_Y where the felt was at the takeover (the route is a function of it).
(BEST, T_PROGRESS, FORCE_SINCE, CLEAN_SINCE, T_TAKEOVER, T_RELEASE, TAKEOVERS, CORRECTIONS,
 CAUSE, STROKE, PHASE, Z, LEG, PASSES, X, Y, LAST_Z, ROUTE_X, ROUTE_Y) = range(19)
MEMORY_SIZE = 19
CAUSES = {0: "none", 1: "force", 2: "stall", 3: "finish", 4: "approach"}
LIFT, TOUCH, WIPE, RISE, HOLD = range(5)


@dataclass(frozen=True)
class WipingOperatorParams:
    grace: float = 2.0  # s before the first takeover
    cooldown: float = 3.0  # s after a release
    max_takeovers: int = 4  # for force and stall (finishing is always allowed)
    approach_band: float = 0.04  # m of the eraser above the board
    approach_speed: float = 0.03  # m/s down
    force_limit: float = 30.0  # N pressing along the tool
    force_time: float = 0.3  # s
    stall_time: float = 10.0  # s
    progress_step: float = 0.2  # cells of ink
    finish_time: float = 3.0  # s
    hover: float = 0.03  # m of the eraser above the board while moving
    max_step: float = 0.015  # m per decision
    touch_step: float = 0.0015  # m per decision
    contact_force: float = 3.0  # N
    target_force: float = 12.0  # N
    press_gain: float = 2.0e-4  # m per N per decision
    wipe_step: float = 0.005  # m per decision along the stroke
    max_lead: float = 0.015  # m the command leads the eraser while wiping
    stroke_margin: float = 0.03  # m beyond the stroke's end cells
    max_passes: int = 10
    max_duration: float = 40.0  # s


class WipingOperator(Operator):
    """Extra input ``ink`` (privileged: the remaining ink of every cell)."""

    def __init__(self, initial_command, grasp, strokes, board_z: float, yaw: float,
                 params: WipingOperatorParams = WipingOperatorParams(), lines=None):
        """``grasp`` an EraserGrasp; ``board_z`` the height of the eraser's centre when it
        rests on the board; heights below are of the centre relative to that. ``lines``: the
        sweep lines (wiping_sweeps.sweep_lines) to correct along, or None for strokes."""
        super().__init__(initial_command, memory_size=MEMORY_SIZE)
        self.strokes = [np.asarray(stroke, float) for stroke in strokes]
        self._ink = self.DeclareVectorInputPort("ink", sum(len(s) for s in self.strokes))
        self._offsets = np.cumsum([0] + [len(s) for s in self.strokes])
        self.grasp, self.board_z, self.yaw, self.params = grasp, board_z, yaw, params
        self.lines = None if lines is None else [(np.asarray(a, float), np.asarray(b, float))
                                                 for a, b in lines]

    def _span(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        return stroke_span(self.strokes[k], self.params.stroke_margin)

    def _route(self, memory) -> list[np.ndarray]:
        """The sweep's waypoints this cycle: reversed after every cycle, as the expert's."""
        route = sweep_route(self.lines, memory[[ROUTE_X, ROUTE_Y]])
        return route[::-1] if int(memory[PASSES]) % 2 else route

    def _start(self, memory) -> np.ndarray:
        """Where the correction comes down: the sweep's first waypoint or the stroke's."""
        if self.lines is not None:
            return self._route(memory)[0]
        return self._span(int(memory[STROKE]))[0]

    def _stroke_ink(self, ink, k: int) -> np.ndarray:
        return ink[self._offsets[k]:self._offsets[k + 1]]

    def decide(self, context, t, s, w, in_control, target, memory):
        p = self.params
        ink = np.asarray(self._ink.Eval(context))
        left = float(ink.sum())
        if t == 0.0:
            memory[:] = 0.0
            memory[[BEST, T_RELEASE]] = np.inf, -np.inf
            memory[[FORCE_SINCE, CLEAN_SINCE, T_TAKEOVER]] = -1.0
        if left < memory[BEST] - p.progress_step:
            memory[BEST], memory[T_PROGRESS] = left, t
        felt = self.grasp.felt_from_tcp(s)
        descent = (memory[LAST_Z] - felt[2]) / self.period if t > 0 else 0.0
        memory[LAST_Z] = felt[2]
        clean = not np.any(ink > 0)
        if not in_control:
            pressing = w[2] > p.force_limit
            memory[FORCE_SINCE] = (memory[FORCE_SINCE] if memory[FORCE_SINCE] >= 0 else t) \
                if pressing else -1.0
            memory[CLEAN_SINCE] = (memory[CLEAN_SINCE] if memory[CLEAN_SINCE] >= 0 else t) \
                if clean else -1.0
            cooled = t >= p.grace and t - memory[T_RELEASE] >= p.cooldown
            budget = memory[CORRECTIONS] < p.max_takeovers
            cause = 0
            if clean and t - memory[CLEAN_SINCE] >= p.finish_time:
                cause = 3
            elif budget and felt[2] - self.board_z < p.approach_band and \
                    descent > p.approach_speed:
                cause = 4
            elif budget and memory[FORCE_SINCE] >= 0 and t - memory[FORCE_SINCE] >= p.force_time:
                cause = 1
            elif budget and t - memory[T_PROGRESS] >= p.stall_time:
                cause = 2
            if not (cooled and cause):
                return False, target
            memory[CAUSE], memory[T_TAKEOVER] = cause, t
            memory[TAKEOVERS] += 1
            memory[CORRECTIONS] += cause != 3
            memory[[PHASE, LEG, PASSES]] = LIFT, 1, 0
            memory[[X, Y]] = felt[:2]
            memory[[ROUTE_X, ROUTE_Y]] = felt[:2]
            if not clean:
                memory[STROKE] = int(np.argmax([self._stroke_ink(ink, k).sum()
                                                for k in range(len(self.strokes))]))
        if memory[PHASE] != HOLD and clean:
            memory[PHASE] = RISE
        if memory[PHASE] != HOLD and t - memory[T_TAKEOVER] >= p.max_duration:
            return self._release(t, memory, target)
        hover_z = self.board_z + p.hover
        phase = int(memory[PHASE])
        if phase == LIFT:  # off the board first (no dragging), then above the stroke start
            start = self._start(memory)
            if felt[2] < self.board_z + 0.5 * p.hover:
                goal = np.r_[felt[:2], felt[2] + p.max_step]
            else:
                goal = self._toward(felt, np.r_[start, hover_z])
                if np.linalg.norm(np.r_[start, hover_z] - felt) < 0.003:
                    memory[PHASE], memory[Z] = TOUCH, felt[2]
        elif phase == TOUCH:
            memory[Z] -= p.touch_step
            if w[2] > p.contact_force:
                memory[PHASE], memory[Z] = WIPE, felt[2] - 0.008
                memory[[X, Y]] = felt[:2]
            goal = np.r_[self._start(memory), memory[Z]]
        elif phase == WIPE:
            goal = (self._wipe if self.lines is None else self._sweep)(w, felt, ink, memory)
        elif phase == RISE:
            goal = np.r_[felt[:2], min(felt[2] + 0.01, hover_z)]
            if felt[2] > hover_z - 0.005:
                if not clean:
                    return self._release(t, memory, target)
                memory[PHASE] = HOLD
                memory[[X, Y]] = felt[:2]
        else:  # HOLD: lifted and still until the episode ends
            goal = np.r_[memory[X], memory[Y], hover_z]
        return True, np.r_[self.grasp.tcp_for(goal, self.yaw), target[6]]

    def _toward(self, felt, goal) -> np.ndarray:
        step = goal - felt
        return felt + step * min(1.0, self.params.max_step / max(np.linalg.norm(step), 1e-9))

    def _wipe(self, w, felt, ink, memory) -> np.ndarray:
        """Back and forth along the stroke, the press depth regulated on the wrist force."""
        p = self.params
        k = int(memory[STROKE])
        memory[Z] += p.press_gain * float(np.clip(w[2] - p.target_force, -10, 10))
        a, b = self._span(k)
        goal = b if memory[LEG] > 0 else a
        xy, arrived = slide_toward(memory[[X, Y]], goal, felt[:2], p.wipe_step, p.max_lead)
        memory[[X, Y]] = xy
        if arrived:
            memory[LEG] *= -1
            memory[PASSES] += 1
            if not np.any(self._stroke_ink(ink, k) > 0) or memory[PASSES] >= p.max_passes:
                memory[PHASE] = RISE
        return np.r_[xy, memory[Z]]

    def _sweep(self, w, felt, ink, memory) -> np.ndarray:
        """Along the route's lines, pressed like ``_wipe``; a cycle done, the lines again in
        reverse while ink is left (the clean board rises in ``decide``), at most
        ``max_passes`` cycles."""
        p = self.params
        memory[Z] += p.press_gain * float(np.clip(w[2] - p.target_force, -10, 10))
        route = self._route(memory)
        leg = min(int(memory[LEG]), len(route) - 1)
        xy, arrived = slide_toward(memory[[X, Y]], route[leg], felt[:2], p.wipe_step, p.max_lead)
        memory[[X, Y]] = xy
        if arrived:
            memory[LEG] = leg + 1
            if leg + 1 == len(route):
                memory[PASSES] += 1
                memory[LEG] = 1  # the reversed route starts where this one ended
                if memory[PASSES] >= p.max_passes:
                    memory[PHASE] = RISE
        return np.r_[xy, memory[Z]]

    def _release(self, t, memory, target):
        memory[T_RELEASE] = t
        memory[T_PROGRESS] = t  # progress is judged afresh
        return False, target

    def _memory(self, context) -> np.ndarray:
        return context.get_discrete_state(0).value()[-MEMORY_SIZE:]

    def takeovers(self, context) -> int:
        """Takeovers so far, finishing included (context: the operator's)."""
        return int(self._memory(context)[TAKEOVERS])

    def takeover_cause(self, context) -> str:
        return CAUSES[int(self._memory(context)[CAUSE])]
