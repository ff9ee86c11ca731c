"""Exercise graders of lesson 05 (the Riccati terminal cost): ``05.1``, ``05.2``."""

from __future__ import annotations

import numpy as np

from ..params import NF, NX, USVParams
from . import _compare, _exercise, _number, _require_vehicle

#: The D17 weights (SPEC D17) used by the lesson-05 exercises: Q on x, R on dF.
_Q_D17 = np.array([10.0, 10.0, 5.0, 10.0, 30.0, 0.1])
_R_D17 = np.full(NF, 6.0)


def _terminal_setting(p: USVParams, terminal_eps: float):
    """(A_aug, B_aug, P_f, K_lqg) at rest on the paper heading pi/4, Ts = 0.1, D17 weights."""
    from ..discretize import augment, rk4_linearise
    from ..terminal import terminal_weight

    x = np.zeros(NX)
    x[2] = np.pi / 4
    _, A_d, B_d = rk4_linearise(x, np.zeros(NF), p, 0.1)
    A, B = augment(A_d, B_d)
    Q_xi = np.diag(np.concatenate([_Q_D17, np.zeros(NF)]))
    P_f, K = terminal_weight(A, B, Q_xi, np.diag(_R_D17), terminal_eps)
    return A, B, P_f, K


def _rho(M) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(M))))


@_exercise(
    "05.1",
    "Spectral radius of A + B K_lqg (augmented, at rest on heading pi/4) for terminal_eps = 0.05.",
    ("p",),
)
def _grade_05_1(answer, p):
    p = _require_vehicle(p)
    eps = 0.05
    A, B, _, K = _terminal_setting(p, eps)
    rho = _rho(A + B @ K)
    _compare(
        "05.1",
        _number("05.1", answer),
        rho,
        rtol=1e-6,
        hint="take K_lqg from terminal.terminal_weight(A_aug, B_aug, blkdiag(Q, 0), R, 0.05) and "
        "the largest |eigenvalue| of A_aug + B_aug @ K_lqg.",
        mistakes=[
            (np.sqrt(1 + eps) * rho, "that is the scaled loop sqrt(1 + eps)(A + BK); the "
             "question asks for the real closed loop A + BK."),
            (1.0, "1 is the plain DARE (terminal_eps = 0) or the open loop: the null(T) thrust "
             "mode stays marginal."),
            (_rho(A - B @ K), "sign convention: dF = K xi with K = -G, so the loop is A + BK."),
        ],
    )


@_exercise(
    "05.2",
    "Terminal cost-to-go xi^T P_f xi of a 1 m north error (terminal_eps = 0.05, as in 05.1).",
    ("p",),
)
def _grade_05_2(answer, p):
    import warnings

    p = _require_vehicle(p)
    _, _, P_f, _ = _terminal_setting(p, 0.05)
    mistakes = [(_Q_D17[0], "that is the stage weight Q[0, 0] of one step only; P_f adds up the "
                 "whole LQ tail.")]  # fmt: skip
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            plain = _terminal_setting(p, 0.0)[2][0, 0]
        mistakes.append((plain, "that is the plain DARE (terminal_eps = 0); scale the pair by "
                         "sqrt(1.05) first."))  # fmt: skip
    except ValueError:  # the plain DARE may have no numerical solution for this vehicle
        pass
    _compare(
        "05.2",
        _number("05.2", answer),
        P_f[0, 0],
        rtol=1e-6,
        hint="with xi = (1, 0, ..., 0) the cost-to-go xi^T P_f xi is the entry P_f[0, 0].",
        mistakes=mistakes,
    )
