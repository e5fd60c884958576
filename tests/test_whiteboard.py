"""Whiteboard ink: removed by pressing and sliding, not by touching or hovering (R28)."""

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from forcerft_drake.tasks.whiteboard import (
    CLEAN_DISTANCE,
    MIN_WIPE_FORCE,
    REFERENCE_FORCE,
    wipe_cells,
)

CELLS = np.array([[0.5, 0.0], [0.51, 0.0], [0.6, 0.0]])
X = RigidTransform(RollPitchYaw(np.pi, 0, 0), [0.505, 0.0, 0.03])


def test_press_and_slide_removes_ink_under_the_felt_only():
    ink = wipe_cells(np.ones(3), CELLS, X, [0.05, 0, 0], MIN_WIPE_FORCE + REFERENCE_FORCE, 0.1)
    np.testing.assert_allclose(ink[:2], 1 - 0.05 * 0.1 / CLEAN_DISTANCE)
    assert ink[2] == 1.0  # 9.5 cm away: not under the felt


def test_light_touch_or_no_sliding_leaves_the_ink():
    light = wipe_cells(np.ones(3), CELLS, X, [0.05, 0, 0], MIN_WIPE_FORCE, 0.1)
    still = wipe_cells(np.ones(3), CELLS, X, [0, 0, 0.02], 20.0, 0.1)
    np.testing.assert_array_equal(light, np.ones(3))
    np.testing.assert_array_equal(still, np.ones(3))


def test_ink_never_goes_negative_and_repeated_passes_finish_it():
    ink = np.ones(3)
    for _ in range(100):
        ink = wipe_cells(ink, CELLS, X, [0.05, 0, 0], 15.0, 0.1)
    np.testing.assert_array_equal(ink[:2], [0.0, 0.0])


def test_footprint_follows_eraser_yaw():
    turned = RigidTransform(RollPitchYaw(np.pi, 0, np.pi / 2), [0.5, 0.025, 0.03])
    ink = wipe_cells(np.ones(3), CELLS, turned, [0.05, 0, 0], 15.0, 0.1)
    # Turned 90 deg, the 60 mm side lies along y: the cell 25 mm away in y is under it.
    assert ink[0] < 1.0
