"""Solutions to the exercises of lesson 12 (inside the solver).

``exercise_1(p)`` returns the residual function of 12.1; ``exercise_2(p)`` computes the number of
12.2 the way the lesson teaches it (the vehicle ``p`` is not needed: both are about the solver).
"""

import numpy as np

from pmpc_edu.exercises.lesson12 import solver_step
from pmpc_edu.mpc.backends import make_backend


def exercise_1(p=None):
    """(primal residual, dual residual, duality gap) of (x, y) for l <= Ax <= u."""

    def qp_residuals(P, q, A, l, u, x, y):
        P, A = np.asarray(P, float), np.asarray(A, float)
        q, l, u, x, y = (np.asarray(v, float) for v in (q, l, u, x, y))
        Ax = A @ x
        r_prim = np.max(np.abs(Ax - np.clip(Ax, l, u)), initial=0.0)
        r_dual = np.max(np.abs(P @ x + q + A.T @ y), initial=0.0)
        y_pos, y_neg = np.maximum(y, 0.0), np.minimum(y, 0.0)
        # a bound with a zero multiplier contributes nothing (an infinite one included)
        bounds = (np.sum(u[y_pos > 0] * y_pos[y_pos > 0])
                  + np.sum(l[y_neg < 0] * y_neg[y_neg < 0]))
        gap = abs(x @ P @ x + q @ x + bounds)
        return float(r_prim), float(r_dual), float(gap)

    return qp_residuals


def exercise_2(p=None):
    """First-order saving sum_k mu_k m_k of the surge back-offs at the lesson's step, eps = 0.05."""
    ctrl, step = solver_step(eps=0.05)
    ctrl.sub.want_duals = True
    sol = make_backend("clarabel").solve(ctrl.sub)
    return float(sol.duals["state_rows"][:, 0] @ step.margins_x[:, 0])
