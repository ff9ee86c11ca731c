"""Exercise graders of lesson 01 (the USV): ``01.1``, ``01.2``."""

from __future__ import annotations

import numpy as np

from ..model import thruster_matrix
from ..params import NF
from . import _compare, _exercise, _number, _require_vehicle, _vector


@_exercise("01.1", "Steady surge speed [m/s] with F = (5, 5, 0, 0) N and no current.", ("p",))
def _grade_01_1(answer, p):
    p = _require_vehicle(p)
    F = np.array([5.0, 5.0, 0.0, 0.0])
    tau = thruster_matrix(p) @ F  # at rest with r = 0, C(nu) nu = 0: D nu = T F (SPEC §1.4)
    nu = np.linalg.solve(p.D, tau)
    _compare(
        "01.1",
        _number("01.1", answer),
        nu[0],
        rtol=1e-3,
        hint="at steady state the surge thrust X = F1 + F2 balances the damping d_u u.",
        mistakes=[
            (tau[0] / p.m, "that is the initial acceleration du/dt [m/s^2], not a speed."),
            (F[0] / p.d_u, "both F1 and F2 push forward: use the total surge force X."),
        ],
    )


@_exercise("01.2", "A nonzero thrust pattern F (4,) that produces no force and no moment.", ("p",))
def _grade_01_2(answer, p):
    T = thruster_matrix(_require_vehicle(p))
    F = _vector("01.2", answer, NF)
    norm = np.linalg.norm(F)
    if norm < 1e-9:
        raise AssertionError("01.2: the zero vector is trivially force-free; find a nonzero F.")
    tau = T @ (F / norm)
    if np.linalg.norm(tau) > 1e-6:
        raise AssertionError(
            f"01.2: F/|F| produces tau = (X, Y, N) = {np.round(tau, 4)}, not zero. Hint: F1 "
            "and F2 must cancel in X, F3 and F4 in Y, and the two moments must cancel in N."
        )
