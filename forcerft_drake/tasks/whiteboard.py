"""Whiteboard marks that eraser contact wipes off (R28 wiping).

The marked text is a set of 1 cm cells on the board. A cell under the eraser's felt loses ink
in proportion to the pressing force above a threshold and to the sliding distance, taken from
the plant's hydroelastic contact results; a cell is clean once its accumulated wipe reaches one.
With the default constants one pass at 12 N leaves a cell about 70 % clean, so a single stroke
rarely suffices, as on a real board.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Role
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.plant import ContactResults
from pydrake.systems.framework import LeafSystem

CELL = 0.01  # m, side of one ink cell
MIN_WIPE_FORCE = 3.0  # N: lighter contact only smears
REFERENCE_FORCE = 10.0  # N
CLEAN_DISTANCE = 0.05  # m of sliding at (MIN + REFERENCE) N that removes a cell's ink
FELT_HALF = (0.030, 0.020)  # m, half extents of the felt face in the eraser frame
UPDATE_PERIOD = 0.02  # s


class WhiteboardMarks(LeafSystem):
    """Discrete state: remaining ink of each cell in [0, 1]. Output ``ink`` (n cells).

    Inputs: ``contact_results``, ``body_poses``, ``body_spatial_velocities`` of the plant.
    ``cells`` are cell centres (x, y) in the world; the board surface is horizontal.
    """

    def __init__(self, plant, cells: np.ndarray, felt_geometry, board_geometry):
        super().__init__()
        self.cells = np.asarray(cells, float).reshape(-1, 2)
        self._felt, self._board = felt_geometry, board_geometry
        self._eraser_index = int(plant.GetBodyByName("eraser").index())
        self._ink = self.DeclareDiscreteState(np.ones(len(self.cells)))
        self.DeclareAbstractInputPort("contact_results", AbstractValue.Make(ContactResults()))
        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareAbstractInputPort("body_spatial_velocities",
                                      AbstractValue.Make([SpatialVelocity()]))
        self.DeclareStateOutputPort("ink", self._ink)
        self.DeclarePeriodicDiscreteUpdateEvent(UPDATE_PERIOD, 0.0, self._update)

    def normal_force(self, contact_results: ContactResults) -> float:
        """Felt-on-board normal force (N) from the hydroelastic contact results."""
        total = 0.0
        for i in range(contact_results.num_hydroelastic_contacts()):
            info = contact_results.hydroelastic_contact_info(i)
            surface = info.contact_surface()
            if {surface.id_M(), surface.id_N()} == {self._felt, self._board}:
                total += abs(info.F_Ac_W().translational()[2])
        return total

    def _update(self, context, discrete_state):
        ink = context.get_discrete_state(self._ink).value().copy()
        if not np.any(ink > 0):
            return
        force = self.normal_force(self.get_input_port(0).Eval(context))
        if force <= MIN_WIPE_FORCE:
            return
        X = self.get_input_port(1).Eval(context)[self._eraser_index]
        V = self.get_input_port(2).Eval(context)[self._eraser_index]
        ink = wipe_cells(ink, self.cells, X, V.translational(), force, UPDATE_PERIOD)
        discrete_state.set_value(self._ink, ink)


def wipe_cells(ink: np.ndarray, cells: np.ndarray, X_W_eraser: RigidTransform,
               velocity: np.ndarray, force: float, dt: float) -> np.ndarray:
    """Ink left after ``dt`` s of the felt pressing with ``force`` N while sliding at
    ``velocity`` (world, m/s): cells under the felt footprint lose
    (force - MIN) / REFERENCE * |v_xy| * dt / CLEAN_DISTANCE of their ink."""
    ink = np.array(ink, dtype=float)
    if force <= MIN_WIPE_FORCE:
        return ink
    speed = float(np.linalg.norm(np.asarray(velocity)[:2]))
    R = X_W_eraser.rotation().matrix()
    local = (np.asarray(cells) - X_W_eraser.translation()[:2]) @ R[:2, :2]
    under = (np.abs(local[:, 0]) <= FELT_HALF[0]) & (np.abs(local[:, 1]) <= FELT_HALF[1])
    wipe = (force - MIN_WIPE_FORCE) / REFERENCE_FORCE * speed * dt
    ink[under] = np.maximum(0.0, ink[under] - wipe / CLEAN_DISTANCE)
    return ink


def remove_wiped_geometry(scene_graph, sg_context, source_id, geometry_ids, ink,
                          removed: set[int]) -> None:
    """Take cleaned cells out of the rendered and visualized scene (root-level change)."""
    for i in np.flatnonzero(np.asarray(ink) <= 0.0):
        if int(i) in removed:
            continue
        for role in (Role.kPerception, Role.kIllustration):
            scene_graph.RemoveRole(sg_context, source_id, geometry_ids[i], role)
        removed.add(int(i))
