"""The Meshcat replay opens on the work (issue 15, item 5): the station points Meshcat's default
camera at the task's fixture, and replay.html (``Meshcat.StaticHtml``) keeps that view."""

import base64
import re
import struct

import numpy as np
import pytest
from pydrake.geometry import Meshcat

from forcerft_drake.stations.sim_station import SimStation, StationConfig
from forcerft_drake.tasks import make_task

FIXTURE = {"plug_insertion": lambda p: [*p["socket"][:2], p["entry_z"]],
           "ring_on_peg": lambda p: [*p["peg"][:2], p["entry_z"]],
           "wiping": lambda p: p["board"]}


def html_camera_target(html: str) -> np.ndarray:
    """The last ``set_target`` command of a static Meshcat page (msgpack: a 3-array of
    float64), in Drake's z-up world frame (the page holds three.js's y-up one)."""
    targets = []
    for payload in re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html):
        data = base64.b64decode(payload)
        if b"set_target" in data:
            start = data.index(b"value") + len(b"value") + 1  # the fixarray(3) marker
            targets.append([struct.unpack(">d", data[start + 1 + 9 * k: start + 9 + 9 * k])[0]
                            for k in range(3)])
    assert targets, "no camera target in the page"
    x, y_up, minus_y = targets[-1]
    return np.array([x, -minus_y, y_up])


@pytest.mark.parametrize("name", sorted(FIXTURE))
def test_replay_camera_looks_at_the_fixture(name):
    task = make_task(name)
    init = task.sample_initial_state(1000)
    meshcat = Meshcat()
    SimStation(task, init, StationConfig(cameras=False), meshcat)
    target = html_camera_target(meshcat.StaticHtml())
    np.testing.assert_allclose(target, FIXTURE[name](init.params), atol=1e-12)
    tcp = np.asarray(init.tcp_pose[:3])
    assert np.linalg.norm(target[:2] - tcp[:2]) < 0.15  # the work: fixture and gripper
