"""Exercise graders of lesson 02 (linearise and discretise): ``02.1``, ``02.2``."""

from __future__ import annotations

import numpy as np
import scipy.integrate

from ..discretize import rk4_step, zoh
from ..model import dynamics, jacobians
from ..params import NF, NX, USVParams
from . import Manoeuvre, _compare, _exercise, _number, _require_vehicle, course_manoeuvre


def _exact_final_state(man: Manoeuvre, p: USVParams) -> np.ndarray:
    """Final state of ``man`` by solve_ivp (DOP853, tolerances 1e-12), segment by segment."""
    x = man.x0
    for duration, F in zip(man.durations, man.F_segments, strict=True):
        sol = scipy.integrate.solve_ivp(
            lambda _t, z, F=F: dynamics(z, F, None, p),
            (0.0, duration),
            x,
            method="DOP853",
            rtol=1e-12,
            atol=1e-12,
        )
        x = sol.y[:, -1]
    return x


def _rk4_final_error(man: Manoeuvre, p: USVParams, Ts: float, exact: np.ndarray) -> float:
    x = man.x0
    for F in man.inputs(Ts):
        x = rk4_step(x, F, None, p, Ts)
    return float(np.linalg.norm(x - exact))


@_exercise(
    "02.1",
    "Order of RK4 from the final-state error of course_manoeuvre() at Ts = 0.2 and 0.1 s.",
    ("p",),
)
def _grade_02_1(answer, p):
    p = _require_vehicle(p)
    man = course_manoeuvre()
    exact = _exact_final_state(man, p)
    e_coarse, e_fine = (_rk4_final_error(man, p, Ts, exact) for Ts in (0.2, 0.1))
    _compare(
        "02.1",
        _number("02.1", answer),
        np.log2(e_coarse / e_fine),
        rtol=0.0,
        atol=0.05,
        hint="the order is log(e(0.2)/e(0.1)) / log(0.2/0.1), with e the norm of the error of the "
        "final state after all the RK4 steps.",
        mistakes=[
            (e_coarse / e_fine, "that is the error ratio; take its log base 2 (the Ts ratio)."),
            (1.0, "order 1 is forward Euler; did you step with RK4 (rk4_step)?"),
            (5.0, "order 5 is the local (one-step) error; use the error after the whole run."),
        ],
    )


@_exercise(
    "02.2",
    "ZOH B_d entry from F1 to surge u, linearised at rest (x = 0, F = 0), Ts = 0.1 s.",
    ("p",),
)
def _grade_02_2(answer, p):
    p = _require_vehicle(p)
    Ts = 0.1
    A, B = jacobians(np.zeros(NX), np.zeros(NF), p)
    _, B_d = zoh(A, B, Ts)
    _compare(
        "02.2",
        _number("02.2", answer),
        B_d[3, 0],
        rtol=1e-5,
        hint="at rest the surge row decouples: du/dt = -(d_u/m) u + F1/m + F2/m; integrate "
        "exp(-(d_u/m) s)/m over one held step.",
        mistakes=[(Ts / p.m, "Ts/m is forward Euler; ZOH integrates the decay of u over a step.")],
    )
