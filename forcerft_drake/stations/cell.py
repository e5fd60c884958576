"""The cell's fixed layout that the station, the tasks and the corpus share: the camera
mounts. A leaf (pydrake and numpy only), so a task or a renderer can read the calibrated
extrinsics without building or importing a station."""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> RigidTransform:
    """Camera pose (Drake camera frame: +z forward, +y down) looking from eye at target."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return RigidTransform(RotationMatrix(np.column_stack([x, y, z])), eye)


# D435i-like, in front of and above the workspace, looking back at it. Calibrated
# extrinsics a real cell has too: the wiping detector projects the board with them.
EXTERNAL_CAMERA_POSE = look_at([1.05, 0.0, 0.55], [0.5, 0.0, 0.0])
EXTERNAL_CAMERA_FOV = 1.0  # rad, vertical
# D405-like, on the gripper body (pose in gripper_base), looking along the fingers.
WRIST_CAMERA_POSE = RigidTransform(RotationMatrix.MakeXRotation(-0.45), [0.0, -0.07, 0.095])
WRIST_CAMERA_FOV = 1.4  # rad, vertical
