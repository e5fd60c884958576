"""TeleopOperator: a human with a SpaceMouse (or the keyboard fallback) as an operator
source for the HumanArbiter (R11, R24).

At each 10 Hz tick it reads the newest device report. Button 0 toggles takeover on its
rising edge, and button 1 toggles the gripper between open and closed. While in control,
the axes (deadzone applied) move the target:
- translations at up to ``max_speed`` in the base frame;
- rotations at up to ``max_angular_speed``, applied in the base frame.

A takeover starts from the measured TCP pose and gripper opening, so taking control never
makes the robot jump.

Buttons 2 and 3 (the keyboard's y and n) annotate the episode a success or a failure, in
control or not; the latest press counts, so a slip can be corrected. That is R20's operator
annotation on a real cell, which has no privileged success predicate: the HardwareStation's
referee ends the episode on it (``annotation``), and between episodes the same device
answers the reset and annotation prompts (``prompt_reset``, ``prompt_annotation``).

``direct=True`` is the teleop controller's demonstrator (controller.TeleopController): the
human is in control from the first decision and for the whole episode, since there is no
policy to hand back to; button 0 does nothing, and the target starts at the initial command
(the SafetyFilter's first reference, so the first human command is no jump, R4). A button
already down at the first report is not a press: a success key still held from the last
demonstration must not end the next one at once (R20, R30).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from forcerft_drake.actions import axis_angle_matrix, matrix_to_rpy, rpy_to_matrix
from forcerft_drake.hardware import teleop_devices
from forcerft_drake.hardware.teleop_devices import FAILURE, SUCCESS
from forcerft_drake.systems.operator_base import Operator

GRIPPER_OPEN, GRIPPER_CLOSED = 0.085, 0.0  # m


def apply_axes(target, axes, period: float, max_speed: float, max_angular_speed: float,
               deadzone: float) -> np.ndarray:
    """The target moved by one period of device deflection ``axes`` (6, in [-1, 1])."""
    axes = np.clip(np.asarray(axes, dtype=float), -1.0, 1.0)
    axes = np.where(np.abs(axes) < deadzone, 0.0, axes)
    out = np.array(target, dtype=float, copy=True)
    out[:3] += axes[:3] * max_speed * period
    rotation = axes[3:] * max_angular_speed * period
    angle = np.linalg.norm(rotation)
    if angle > 0:
        R = axis_angle_matrix(rotation / angle, angle) @ rpy_to_matrix(out[3:6])
        out[3:6] = matrix_to_rpy(R)
    return out


class TeleopOperator(Operator):
    def __init__(self, initial_command, device: Callable, max_speed: float = 0.05,
                 max_angular_speed: float = 0.5, deadzone: float = 0.05,
                 direct: bool = False):
        super().__init__(initial_command)
        self.direct = direct
        self._device = device
        self._max_speed, self._max_angular_speed = max_speed, max_angular_speed
        self._deadzone = deadzone
        # Edge detection of the buttons needs the previous report; device input is outside
        # the simulation state by nature (it cannot be replayed from a context).
        self._buttons = None if direct else (0, 0, 0, 0)
        self._lost = False
        self._annotation: bool | None = None
        self._takeovers = 0

    def close_device(self) -> None:
        """Release the device (a keyboard's terminal mode, a SpaceMouse's handle)."""
        close = getattr(self._device, "close", None)
        if close is not None:
            close()

    def device_alive(self) -> bool:
        """False once the device failed to report (unplugged): a hardware station stops,
        since no takeover is possible any more (issue 12)."""
        return not self._lost

    def takeovers(self, context=None) -> int:
        """Takeovers so far, as the scripted operators report theirs (the episode's
        result); counted outside the context, as the buttons' edges are."""
        return self._takeovers

    def annotation(self) -> bool | None:
        """The operator's latest verdict on this episode (R20): True success, False
        failure, None not given."""
        return self._annotation

    def prompt_reset(self, out=None, timeout: float | None = None) -> bool:
        """Block until the operator confirms the scene is reset (R29)."""
        return teleop_devices.prompt_reset(self._device, out, timeout=timeout)

    def prompt_annotation(self, out=None, timeout: float | None = None) -> bool | None:
        """Block for the verdict on the episode (R20); it becomes ``annotation()``."""
        verdict = teleop_devices.prompt_annotation(self._device, out, timeout=timeout)
        if verdict is not None:
            self._annotation = verdict
        return verdict

    def decide(self, context, t, s, w, in_control, target, memory):
        if self._lost:
            return False, target
        try:
            axes, buttons = self._device()
        except Exception:  # noqa: BLE001 - a vanished device must not crash the episode
            self._lost = True
            return False, target
        buttons = tuple(buttons) + (0,) * max(0, 4 - len(buttons))
        if self._buttons is None:
            self._buttons = buttons[:4]
        pressed = [b and not p for b, p in zip(buttons[:4], self._buttons, strict=True)]
        self._buttons = buttons[:4]
        if pressed[SUCCESS] or pressed[FAILURE]:
            self._annotation = bool(pressed[SUCCESS] and not pressed[FAILURE])
        control = True if self.direct else in_control != bool(pressed[0])
        if control and not in_control and not self.direct:
            self._takeovers += 1
            target = np.asarray(s, dtype=float).copy()  # take over where the robot is
        if not control:
            return False, target
        if pressed[1]:
            target[6] = GRIPPER_CLOSED if target[6] > GRIPPER_OPEN / 2 else GRIPPER_OPEN
        return True, apply_axes(target, axes, self.period, self._max_speed,
                                self._max_angular_speed, self._deadzone)
