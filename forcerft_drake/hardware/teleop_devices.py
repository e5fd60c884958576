"""Operator input devices as report sources: the SpaceMouse (pyspacemouse), a keyboard
fallback, and recorded reports for tests and replays.

A report is ``(axes, buttons)``: six axes x y z roll pitch yaw in [-1, 1] and a tuple of
button states. Each source is a callable returning the newest report.
"""

from __future__ import annotations

import json
import os
import select
import sys
from collections.abc import Iterable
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
TAKEOVER_KEY, GRIPPER_KEY = " ", "g"


def keys_to_report(pressed: str) -> Report:
    """The report of the keys pressed since the last call: each movement key is a full
    deflection of one axis; space is button 0 (takeover), g button 1 (gripper)."""
    axes = np.zeros(6)
    for key in pressed:
        if key in KEYS:
            axis, sign = KEYS[key]
            axes[axis] = sign
    return axes, (int(TAKEOVER_KEY in pressed), int(GRIPPER_KEY in pressed))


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
