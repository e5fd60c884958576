"""The residual actor's input features, in one place: z_n (R13), the wrench increment dw_n
(R14) and the input masks of the R30 ablations.

The ResidualActor forms z_n at each decision, the replay forms it again from the decision
records, and the controller benchmark times it; all three call :func:`actor_input`, so what
the actor saw while acting is what it learns from. The normalization statistics are an
argument (the prior's frozen ``PriorStats``, or anything with ``normalize_state``,
``normalize_wrench`` and ``wrench_std``), so this module needs nothing above it.
"""

from __future__ import annotations

import numpy as np

STATE_DIM, WRENCH_DIM, BASE_DIM = 7, 6, 6
ACTOR_INPUT_DIM = STATE_DIM + 2 * WRENCH_DIM + BASE_DIM  # z_n = [s, w, dw, b] (R13)
DT_REF = 0.1  # s (R14)
INPUT_MASKS = {
    "full": np.ones(ACTOR_INPUT_DIM),
    # R30 ablations: without dw; without residual wrist feedback (neither w nor dw).
    "no_dw": np.r_[np.ones(13), np.zeros(6), np.ones(6)],
    "no_wrist": np.r_[np.ones(7), np.zeros(12), np.ones(6)],
}


def wrench_increment(w, t, previous_w, previous_t, has_previous: bool) -> np.ndarray:
    """R14: dw_n = (dt_ref / (t_n - t_n-)) (w_n - w_n-); zero at a segment's first decision."""
    if not has_previous or t <= previous_t:
        return np.zeros(6)
    return (DT_REF / (t - previous_t)) * (np.asarray(w, float) - np.asarray(previous_w, float))


def actor_input(stats, s, w, dw, b, mask: str = "full") -> np.ndarray:
    """z_n of R13: state and wrench normalized with the frozen demonstration statistics (R2),
    the increment scaled by the wrench std, the base command as it is (already normalized),
    then the input mask ``mask`` (a key of INPUT_MASKS) applied."""
    z = np.concatenate([stats.normalize_state(s), stats.normalize_wrench(w),
                        np.asarray(dw, float) / stats.wrench_std, np.asarray(b, float)])
    return z * INPUT_MASKS[mask]
