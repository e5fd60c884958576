"""RGB cameras rendered by RenderEngineVtk (R1: I_ext, I_wrist)."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    RenderCameraCore,
)
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageRgb8U, ImageRgba8U, RgbdSensor

RENDERER = "vtk"


def make_rgbd_sensor(parent_frame_id, X_parent_camera: RigidTransform, width: int,
                     height: int, fov_y: float) -> RgbdSensor:
    core = RenderCameraCore(RENDERER, CameraInfo(width, height, fov_y),
                            ClippingRange(0.01, 3.0), RigidTransform())
    return RgbdSensor(parent_frame_id, X_parent_camera, ColorRenderCamera(core, False),
                      DepthRenderCamera(core, DepthRange(0.02, 2.5)))


class RgbaToRgb(LeafSystem):
    """Drops the alpha channel: ``rgba`` (ImageRgba8U) in, ``rgb`` (ImageRgb8U) out."""

    def __init__(self, width: int, height: int):
        super().__init__()
        self.DeclareAbstractInputPort("rgba", AbstractValue.Make(ImageRgba8U(width, height)))
        self.DeclareAbstractOutputPort(
            "rgb", lambda: AbstractValue.Make(ImageRgb8U(width, height)), self._calc)

    def _calc(self, context, output):
        rgba = self.get_input_port(0).Eval(context)
        image = output.get_mutable_value()
        image.mutable_data[:] = np.asarray(rgba.data)[:, :, :3]


def project(X_world_camera: RigidTransform, fov_y: float, width: int, height: int,
            points) -> np.ndarray:
    """Pixel coordinates (column, row) of world points (n, 3) in a camera with Drake's
    CameraInfo(width, height, fov_y) intrinsics; NaN behind the camera."""
    p = (X_world_camera.inverse() @ np.asarray(points, float).T).T
    focal = height / 2 / np.tan(fov_y / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([focal * p[:, 0] / p[:, 2] + width / 2 - 0.5,
                       focal * p[:, 1] / p[:, 2] + height / 2 - 0.5], axis=-1)
    uv[p[:, 2] <= 0] = np.nan
    return uv
