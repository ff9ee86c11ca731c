"""Exercise graders of lesson 03 (uncertainty propagation): ``03.1``."""

from __future__ import annotations

import numpy as np

from ..model import jacobians
from ..params import NF, NX, USVParams
from . import _compare, _exercise, _number, _require_vehicle


def _open_loop_variance(p: USVParams, N: int, Ts: float, W_d, method: str = "rk4") -> np.ndarray:
    """Variances (N+1,) of x from rest (x = 0, F = 0), Sigma0 = 0, K = 0 (paper Eq. (31))."""
    from ..covariance import propagate_covariance
    from ..discretize import euler, rk4_linearise

    if method == "rk4":
        _, A, B = rk4_linearise(np.zeros((N, NX)), np.zeros((N, NF)), p, Ts)
    else:
        A_c, B_c = jacobians(np.zeros(NX), np.zeros(NF), p)
        A, B = (np.broadcast_to(M, (N,) + M.shape) for M in euler(A_c, B_c, Ts))
    K = np.zeros((N, NF, NX))
    return propagate_covariance(A, B, K, np.zeros((NX, NX)), B, W_d)[:, 0, 0]


@_exercise(
    "03.1",
    "Open-loop variance of x [m^2] after 15 RK4 steps from rest: Sigma0 = 0, K = 0, W_d = 0.1 I.",
    ("p",),
)
def _grade_03_1(answer, p):
    p = _require_vehicle(p)
    W_d = 0.1 * np.eye(NF)
    var = _open_loop_variance(p, 16, 0.1, W_d)  # (17,): steps 0..16
    value = _number("03.1", answer)
    _compare(
        "03.1",
        value,
        var[15],
        rtol=1e-4,
        hint="iterate Sigma <- A Sigma A^T + B_d W_d B_d^T fifteen times from Sigma = 0, with "
        "(A, B_d) the RK4 Jacobians at rest (discretize.rk4_linearise), and read Sigma[0, 0].",
        mistakes=[
            (var[14], "that is the variance after 14 steps; apply the recursion 15 times."),
            (var[16], "that is the variance after 16 steps; apply the recursion 15 times."),
            (var[15] / 0.1, "the disturbance covariance is W_d = 0.1 I, not the identity."),
            (np.sqrt(var[15]), "that is the standard deviation [m]; the question asks for the "
             "variance [m^2]."),
            (_open_loop_variance(p, 15, 0.1, W_d, "euler")[15], "that is forward Euler; "
             "linearise the RK4 map (its B_d already moves the position within one step)."),
        ],
    )
