"""WrenchFilter: the 8 Hz low-pass of the wrist wrench that every policy input sees (R1).

A first-order discrete low-pass updated at the station's step, the cheapest filter that
matches "low-pass filtered at 8 Hz" without adding phase lag beyond one pole. The state starts
at zero like the sensor (DESIGN.md: the sample at t = 0 is zero), so demonstrations, the
prior, the residual actor and the records all see the same filtered signal.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

CUTOFF_HZ = 8.0  # R1


def smoothing_factor(period: float, cutoff_hz: float = CUTOFF_HZ) -> float:
    """The exact discretization of y' = 2 pi f_c (u - y) held over one period."""
    if period <= 0 or cutoff_hz <= 0:
        raise ValueError("period and cutoff must be positive")
    return float(1.0 - np.exp(-2.0 * np.pi * cutoff_hz * period))


class WrenchFilter(LeafSystem):
    """Input ``wrench`` (6, raw), output ``filtered_wrench`` (6) updated every ``period``."""

    def __init__(self, period: float, cutoff_hz: float = CUTOFF_HZ):
        super().__init__()
        self._alpha = smoothing_factor(period, cutoff_hz)
        self._input = self.DeclareVectorInputPort("wrench", 6)
        self._state = self.DeclareDiscreteState(6)
        self.DeclareStateOutputPort("filtered_wrench", self._state)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def _update(self, context, discrete_state):
        y = context.get_discrete_state(self._state).value()
        u = self._input.Eval(context)
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            y + self._alpha * (u - y))

