"""Operator input devices as report sources: the SpaceMouse (pyspacemouse), a keyboard
fallback, and recorded reports for tests and replays.

A report is ``(axes, buttons)``: six axes x y z roll pitch yaw in [-1, 1] and a tuple of
button states. Each source is a callable returning the newest report. Buttons: 0 takes over
and releases (R11), 1 toggles the gripper, 2 and 3 annotate the episode a success or a
failure (R20's operator annotation; the keyboard's y and n, a SpaceMouse's third and
fourth buttons where it has them).

Between episodes on a real cell the operator answers two prompts with the same device
(``prompt_reset``, ``prompt_annotation``): that the scene is back in the task's initial
state (R29), and, when no annotation came during the episode, whether it succeeded. At a
prompt the first two buttons also annotate, so a two-button SpaceMouse can answer.
"""

from __future__ import annotations

import json
import os
import select
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from forcerft_drake.errors import ForceRFTError

Report = tuple[np.ndarray, tuple[int, ...]]


class SpaceMouse:
    """A 3Dconnexion SpaceMouse through ``pyspacemouse`` (hardware extra). pyspacemouse
    reports axes in about [-1, 1] and the buttons as a list of 0/1."""

    def __init__(self):
        try:
            import pyspacemouse
        except ImportError:
            raise ForceRFTError("the SpaceMouse needs pyspacemouse: pip install "
                                "'forcerft_drake[hardware]'") from None
        if not pyspacemouse.open():
            raise ForceRFTError("no SpaceMouse found (pyspacemouse.open() failed)")
        self._device = pyspacemouse

    def close(self) -> None:
        close = getattr(self._device, "close", None)
        if close is not None:
            close()

    def __call__(self) -> Report:
        state = self._device.read()
        axes = np.array([state.x, state.y, state.z, state.roll, state.pitch, state.yaw])
        return np.clip(axes, -1.0, 1.0), tuple(int(b) for b in state.buttons)


KEYS = {"d": (0, 1), "a": (0, -1), "w": (1, 1), "s": (1, -1), "r": (2, 1), "f": (2, -1),
        "l": (3, 1), "j": (3, -1), "i": (4, 1), "k": (4, -1), "o": (5, 1), "u": (5, -1)}
TAKEOVER_KEY, GRIPPER_KEY, SUCCESS_KEY, FAILURE_KEY = " ", "g", "y", "n"
TAKEOVER, GRIPPER, SUCCESS, FAILURE = range(4)  # button indices of a report


def keys_to_report(pressed: str) -> Report:
    """The report of the keys pressed since the last call: each movement key is a full
    deflection of one axis; space is button 0 (takeover), g button 1 (gripper), y and n
    buttons 2 and 3 (success, failure: R20's annotation)."""
    axes = np.zeros(6)
    for key in pressed:
        if key in KEYS:
            axis, sign = KEYS[key]
            axes[axis] = sign
    return axes, tuple(int(key in pressed) for key in (TAKEOVER_KEY, GRIPPER_KEY,
                                                          SUCCESS_KEY, FAILURE_KEY))


def wait_for_press(device: Callable[[], Report], answers: dict[int, object], prompt: str,
                   out=None, poll: float = 0.02, timeout: float | None = None):
    """Print ``prompt`` (one line) and read ``device`` until one of ``answers``' buttons
    goes down; returns its answer (None at ``timeout``). Only a press after the prompt
    counts: a button held, or a key typed, before it is not taken for the answer."""
    out = sys.stderr if out is None else out
    print(prompt, file=out, flush=True)
    deadline = None if timeout is None else time.monotonic() + timeout
    _, buttons = device()
    held = set(i for i, b in enumerate(buttons) if b)
    while deadline is None or time.monotonic() < deadline:
        time.sleep(poll)
        _, buttons = device()
        down = set(i for i, b in enumerate(buttons) if b)
        for index in sorted(down - held):
            if index in answers:
                return answers[index]
        held = down
    return None


def prompt_reset(device: Callable[[], Report], out=None, poll: float = 0.02,
                 timeout: float | None = None) -> bool:
    """Wait for "the scene is reset" (R29) before the next episode on a real cell: space
    or button 0. False at ``timeout``."""
    return wait_for_press(device, {TAKEOVER: True}, "forcerft: put the scene back to the "
                          "task's initial state, then press space (SpaceMouse: button 0)",
                          out, poll, timeout) is True


def prompt_annotation(device: Callable[[], Report], out=None, poll: float = 0.02,
                      timeout: float | None = None) -> bool | None:
    """The operator's verdict on the episode just ended (R20): True for success (y, or
    button 2), False for failure (n, or button 3); a device with fewer than four buttons
    (a two-button SpaceMouse) answers with button 0 (success) and 1 (failure). None at
    ``timeout``."""
    _, buttons = device()
    answers = {SUCCESS: True, FAILURE: False}
    if len(buttons) < 4:
        answers = {TAKEOVER: True, GRIPPER: False}
    return wait_for_press(device, answers, "forcerft: did the episode succeed? y = "
                          "success, n = failure (a two-button SpaceMouse: button 0 = "
                          "success, button 1 = failure)", out, poll, timeout)


class Keyboard:
    """Keyboard fallback on a terminal: non-blocking reads of stdin in cbreak mode."""

    def __init__(self, stream=None):
        self._stream = stream or sys.stdin
        if self._stream is sys.stdin and sys.stdin.isatty():
            import termios
            import tty

            self._saved = termios.tcgetattr(sys.stdin)
            tty.setcbreak(sys.stdin.fileno())

    def close(self) -> None:
        if getattr(self, "_saved", None) is not None:
            import termios

            termios.tcsetattr(sys.stdin, termios.TCSADRAIN, self._saved)
            self._saved = None

    def __call__(self) -> Report:
        # Raw reads on the descriptor: a buffered read(1) would leave the rest of the keys
        # in Python's buffer, where select no longer sees them.
        fd = self._stream.fileno()
        pressed = ""
        while select.select([fd], [], [], 0)[0]:
            chunk = os.read(fd, 4096)
            if not chunk:
                break
            pressed += chunk.decode(errors="ignore")
        return keys_to_report(pressed)


class RecordedReports:
    """Plays back reports, one per call; the last one repeats (a released device)."""

    def __init__(self, reports: Iterable[Report]):
        self._reports = [(np.asarray(a, dtype=float), tuple(b)) for a, b in reports]
        if not self._reports:
            raise ValueError("no reports")
        self._next = 0

    @classmethod
    def from_file(cls, path: str | Path) -> RecordedReports:
        """JSON lines ``{"axes": [6 numbers], "buttons": [...]}``."""
        lines = Path(path).read_text().splitlines()
        try:
            return cls((json.loads(line)["axes"], json.loads(line)["buttons"])
                       for line in lines if line.strip())
        except (KeyError, ValueError) as error:
            raise ForceRFTError(f"{path}: not a report recording ({error})") from None

    def __call__(self) -> Report:
        report = self._reports[min(self._next, len(self._reports) - 1)]
        self._next += 1
        return report
