"""What a station asks of a task: the station's side of the contract, so that stations/
never imports tasks/ (tasks import the station's kinematics and layout, not the reverse).
``tasks.base.Task`` and ``tasks.base.InitialState`` satisfy these protocols."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol


class StationInitialState(Protocol):
    """The part of a task's initial state (R28) that the station itself sets."""

    @property
    def tcp_pose(self) -> Sequence[float]:
        """x y z r p y of the TCP at t = 0 (the station solves IK for it)."""

    @property
    def gripper_width(self) -> float:
        """Finger opening at t = 0 (closed on the held object)."""


class StationTask(Protocol):
    """The calls SimStation makes on its task while it builds and initializes the diagram.
    ``init`` is the initial state the station was built with, passed through unchanged."""

    @property
    def contact_approximation(self) -> str:
        """The plant's discrete contact approximation unless the StationConfig names one."""

    def add_scene(self, plant, init) -> dict | None:
        """Add the fixtures and free objects (before Finalize); the returned handles become
        the station's ``task_extras``."""

    def add_systems(self, builder, station_parts) -> dict[str, Any]:
        """Task systems inside the station; ``station_parts`` has ``plant``,
        ``scene_graph``, ``builder`` and ``init``. Returns output ports to export by name."""

    def set_initial_state(self, station, context, init) -> None:
        """Set the task's objects in the root ``context`` (the station sets the robot)."""

    def view_target(self, init) -> Sequence[float]:
        """The point of the task's fixture (world frame, m) a viewer's camera looks at."""
