"""WipingDetector: the frozen reward detector of whiteboard wiping (R20).

It sees only what a real robot has: the calibrated external camera's image, the measured TCP
state and the wrist wrench, plus the board's registered pose (``params['board']``, what a
cell measures once when the board is mounted). It never reads the simulator's ink state.

- **Ink left:** pixels inside the board's projected outline that are dark blue (the marker
  colour, darker than the light blue eraser and the bluish-white board), outside the
  projected eraser with a margin. The eraser itself is blue, so it is masked by its pose
  from the TCP. Ink hidden behind the arm counts as clean: an occlusion is a detector error
  that R20's agreement with the operator annotation exists to catch.
- **Lifted:** the TCP is more than ``lift_height`` above where it last pressed on the board
  (wrist force above ``contact_force``). The eraser hangs rigidly below the TCP, so this
  needs no grasp estimate.
- **Stopped:** the TCP's mean speed since the last sample (0.1 s period) is below
  ``stopped_speed``. It is computed when the verdict is read, from the current TCP state,
  so the verdict is not a sample behind the robot.

Verdict: success when no ink pixel is left, the eraser is lifted and the robot stopped.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgb8U

from forcerft_drake.model_files import BOARD, ERASER
from forcerft_drake.stations.cameras import project
from forcerft_drake.stations.cell import EXTERNAL_CAMERA_FOV, EXTERNAL_CAMERA_POSE
from forcerft_drake.stations.kinematics import vector_to_pose

# Discrete state: last TCP position (3) and its time, TCP height at the last contact, ink
# pixels.
LAST_XYZ, T_LAST, CONTACT_Z, INK_PIXELS = slice(0, 3), 3, 4, 5


def ink_mask(image: np.ndarray) -> np.ndarray:
    """Dark-blue marker pixels. Measured in this renderer: the board is (204, 229, 255), the
    eraser (17-19, 78-83, 148-156), ink cells blended with the board (26-68, 34-74,
    107-126)."""
    r, g, b = (image[..., k].astype(np.int16) for k in range(3))
    return (b < 140) & (b > 95) & (b - r > 40) & (b - g > 40)


class WipingDetector(LeafSystem):
    """Inputs ``tcp_state`` (7), ``wrench`` (6) and ``camera_ext`` (RGB image); output
    ``success`` (1)."""

    def __init__(self, init, image_size: tuple[int, int], lift_height: float = 0.015,
                 stopped_speed: float = 0.005, contact_force: float = 3.0,
                 margin_px: int = 2, period: float = 0.1):
        super().__init__()
        width, height = image_size
        self._size = (width, height)
        bx, by, bz = init.params["board"]
        corners = np.array([[bx + sx * BOARD[0] / 2, by + sy * BOARD[1] / 2, bz]
                            for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
        self._board = self._inside_polygon(
            project(EXTERNAL_CAMERA_POSE, EXTERNAL_CAMERA_FOV, width, height, corners))
        self._lift, self._stopped = lift_height, stopped_speed
        self._contact_force, self._margin, self._period = contact_force, margin_px, period
        # The eraser below the TCP (nominal grasp), as a box to mask in the image.
        ex, ey, ez = ERASER
        self._eraser_corners = np.array([[sx * ex / 2, sy * ey / 2, z] for sx in (-1, 1)
                                         for sy in (-1, 1) for z in (-0.02, ez)])
        self._tcp_state = self.DeclareVectorInputPort("tcp_state", 7)
        self._wrench = self.DeclareVectorInputPort("wrench", 6)
        self._image = self.DeclareAbstractInputPort(
            "camera_ext", AbstractValue.Make(ImageRgb8U(width, height)))
        initial = np.r_[np.full(3, np.nan), -np.inf, np.nan, np.inf]
        self._state = self.DeclareDiscreteState(initial)
        self.DeclareVectorOutputPort("success", 1, self._calc_success)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def _inside_polygon(self, uv: np.ndarray) -> np.ndarray:
        """Pixels whose centres lie inside the convex polygon ``uv`` (image coordinates)."""
        width, height = self._size
        cols, rows = np.meshgrid(np.arange(width), np.arange(height))
        inside = np.ones((height, width), bool)
        sign = None
        for k in range(len(uv)):
            (u0, v0), (u1, v1) = uv[k], uv[(k + 1) % len(uv)]
            cross = (u1 - u0) * (rows - v0) - (v1 - v0) * (cols - u0)
            sign = np.sign(np.nanmean(cross)) if sign is None else sign
            inside &= cross * sign >= 0
        return inside

    def ink_pixels(self, image: np.ndarray, tcp_pose) -> int:
        """Marker pixels on the board, outside the eraser's projection."""
        width, height = self._size
        X = vector_to_pose(tcp_pose)
        uv = project(EXTERNAL_CAMERA_POSE, EXTERNAL_CAMERA_FOV, width, height,
                     (X.rotation().matrix() @ self._eraser_corners.T).T + X.translation())
        mask = ink_mask(image) & self._board
        if np.all(np.isfinite(uv)):
            lo = np.floor(uv.min(axis=0)).astype(int) - self._margin
            hi = np.ceil(uv.max(axis=0)).astype(int) + self._margin
            mask[max(lo[1], 0):max(hi[1] + 1, 0), max(lo[0], 0):max(hi[0] + 1, 0)] = False
        return int(np.count_nonzero(mask))

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._state).value().copy()
        s = np.asarray(self._tcp_state.Eval(context))
        w = np.asarray(self._wrench.Eval(context))
        x[LAST_XYZ], x[T_LAST] = s[:3], context.get_time()
        if w[2] > self._contact_force:  # pressing on the board: its height, felt by touch
            x[CONTACT_Z] = s[2]
        image = np.asarray(self._image.Eval(context).data)[..., :3]
        x[INK_PIXELS] = self.ink_pixels(image, s[:6])
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)

    def speed(self, context) -> float:
        """Mean TCP speed since the last sample; inf before two samples exist."""
        x = context.get_discrete_state(self._state).value()
        elapsed = context.get_time() - x[T_LAST]
        if not np.isfinite(elapsed) or elapsed <= 0:
            return np.inf
        return float(np.linalg.norm(self._tcp_state.Eval(context)[:3] - x[LAST_XYZ]) / elapsed)

    def _calc_success(self, context, output):
        x = context.get_discrete_state(self._state).value()
        s = self._tcp_state.Eval(context)
        lifted = np.isfinite(x[CONTACT_Z]) and s[2] - x[CONTACT_Z] > self._lift
        output.SetFromVector([float(x[INK_PIXELS] == 0 and lifted
                                    and self.speed(context) < self._stopped)])

    def state(self, context) -> dict:
        """What it currently believes (context: the detector's), for tests and records."""
        x = context.get_discrete_state(self._state).value()
        return {"ink_pixels": int(x[INK_PIXELS]) if np.isfinite(x[INK_PIXELS]) else -1,
                "speed": self.speed(context), "contact_z": float(x[CONTACT_Z])}
