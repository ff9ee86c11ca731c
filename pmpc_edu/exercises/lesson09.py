"""Exercise graders of lesson 09 (estimation): ``09.1``."""

from __future__ import annotations

import numpy as np

from . import _compare, _exercise, _number, _require_vehicle


@_exercise(
    "09.1",
    "Observer steps until the DOB error falls below 5% (tau = 0.5 s, Ts = 0.1 s).",
    ("p",),
)
def _grade_09_1(answer, p):
    from ..estimation import observable_subspace, observer_error_matrix

    p = _require_vehicle(p)
    Ts, tau = 0.1, 0.5
    U = observable_subspace(p)
    Lam_U = U.T @ observer_error_matrix(p, Ts, tau) @ U  # the error dynamics on row(T)
    rate = float(np.max(np.abs(np.linalg.eigvals(Lam_U))))
    steps = 0
    while rate**steps >= 0.05:
        steps += 1
    _compare(
        "09.1",
        _number("09.1", answer),
        steps,
        rtol=0.0,
        atol=1e-9,
        hint="on the observable subspace the error shrinks by the eigenvalue 1 - Ts/tau per "
        "step: find the first k with (1 - Ts/tau)^k < 0.05.",
        mistakes=[
            (steps - 1, "at that step the error is still above 5%: take the first k below it."),
            (
                np.ceil(np.log(20.0) * tau / Ts),
                "that is the continuous-time decay exp(-k Ts/tau) (or 3 tau); the discrete "
                "observer contracts by 1 - Ts/tau per step.",
            ),
            (tau / Ts, "tau/Ts steps is one time constant, not 5%."),
            (0.0, "the eigenvalue 1 belongs to null(T), where there is no error to remove."),
        ],
    )
