"""Fallback thrust plans, used when no SQP iterate of a control step could be accepted.

The documented chain: the previous plan shifted by one stage while it lasts (at most N - 1
consecutive fallbacks), then the LQ law about the current reference,
:math:`F = F_{prev} + K_{LQG}(\\xi - \\xi^{ref}_0)` (:eq:`eq-terminal-dare`); both clipped to the
stage's tightened thrust box when the formulation has one (the traditional controller's are
unclipped, :ref:`choice-traditional`). Every fallback is counted in the step's result.
"""

from __future__ import annotations

import numpy as np

from ..params import NX
from ..reference import wrap_angle

__all__ = ["shifted_plan", "lq_law", "clip_to_box"]


def shifted_plan(U_prev) -> np.ndarray:
    """The previous plan (N, 4) shifted by one stage, its last thrust held."""
    return np.vstack([U_prev[1:], U_prev[-1:]])


def shifted_duals(duals):
    """The previous plan's QP multipliers of the dynamics and thrust-box rows shifted by one
    stage like the plan (:func:`shifted_plan`), the last stage's held: the multiplier estimate
    for the curvature of a sample's first second-order QP (None stays None)."""
    if duals is None:
        return None
    return {k: np.concatenate([duals[k][1:], duals[k][-1:]])
            for k in ("dynamics", "box_hi", "box_lo") if k in duals}


def lq_law(x_hat, F_prev, reference, K_lqg, N: int) -> np.ndarray:
    """The constant plan (N, 4) of the LQ law about the stage-0 reference.

    The error :math:`\\xi - (x^{ref}_0, F^{ref})` has its heading wrapped; the increment is
    :math:`\\Delta F = K_{LQG}\\,(\\xi - \\xi^{ref})` (sign convention :math:`\\Delta F = K\\xi`).
    """
    xi = np.concatenate([x_hat, F_prev])
    err = xi - np.concatenate([reference.x[0], reference.xi_N[NX:]])
    err[2] = wrap_angle(err[2])
    return np.tile(F_prev + K_lqg @ err, (N, 1))


def clip_to_box(U, u_bound) -> np.ndarray:
    """U clipped element-wise to [-u_bound, u_bound] (u_bound (N, 4), may be inf)."""
    return np.clip(U, -u_bound, u_bound)
