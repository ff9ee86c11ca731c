r"""Exercise graders of lesson 12 (inside the solver): ``12.1`` (code), ``12.2``.

``12.1`` asks for the residuals of a primal-dual point of a QP in OSQP's form

.. math:: \min_x \tfrac12 x^TPx + q^Tx \quad\text{s.t.}\quad l \le Ax \le u,

with multipliers :math:`y` (:math:`y_i > 0` where the upper bound is active, :math:`y_i < 0`
where the lower one is): the primal residual :math:`\|Ax - \Pi_{[l,u]}(Ax)\|_\infty`, the dual
residual :math:`\|Px + q + A^Ty\|_\infty` and the duality gap
:math:`|x^TPx + q^Tx + u^Ty_+ + l^Ty_-|` (primal minus dual objective, a bound with a zero
multiplier left out, so an infinite bound costs nothing). It is graded on edge cases (a solved
box QP, equality rows, infinite bounds, a violated lower bound) and random cases against
:func:`qp_residuals`.

``12.2`` asks for a first-order prediction from the multipliers of the tightened surge rows at
the lesson's control step (:func:`solver_step`), for another eps; the grader re-runs that step.

:func:`solver_step` is the control step lesson 12 dissects (and 12.2 asks about).
"""

from __future__ import annotations

import numpy as np

from . import (
    call_student,
    compare_answer,
    grade_function,
    grader,
    make_cases,
    read_function,
    read_number,
)

__all__ = ["qp_residuals", "solver_step", "SOLVER_STEP"]

#: The lesson-12 control step: scenario, time [s], how far the vehicle lags the reference along
#: the path [m] and its surge speed [m/s] (at rest in sway and yaw rate, on the path heading).
SOLVER_STEP = {"scenario": "speedbox", "t": 10.0, "lag": 2.0, "surge": 1.17}


def solver_step(eps=None, backend="clarabel"):
    """The control step of lesson 12: ``(controller, step result)``.

    The ``speedbox`` scenario (:ref:`choice-speedbox`) at t = 10 s: the vehicle on the path
    heading, 2 m behind the reference point, at surge 1.17 m/s (the ramp asks for 1.41 m/s, the
    row allows 1.2 m/s less its back-off), no sway or yaw rate; covariance one measurement's
    (``noise.R_v``), the disturbance estimate the true mean, the previous thrust its
    compensation. One real-time iteration (``max_iter = 1``); afterwards ``controller.sub``
    holds the QP of that iteration with its parameters written.

    Parameters
    ----------
    eps : float or None
        Violation probability of the tightening (default: the scenario's, 0.1).
    backend : str or QPBackend
        The controller's QP backend.
    """
    from .. import scenarios
    from ..controller import ProbabilisticNMPC

    sc = scenarios.load(SOLVER_STEP["scenario"])
    ctrl = ProbabilisticNMPC(sc, eps=eps, backend=backend)
    t = SOLVER_STEP["t"]
    x_hat = sc.reference.preview(t, 1, sc.mpc.Ts)[0].copy()
    x_hat[:2] -= SOLVER_STEP["lag"] * np.array([np.cos(x_hat[2]), np.sin(x_hat[2])])
    x_hat[3:] = (SOLVER_STEP["surge"], 0.0, 0.0)
    d_hat = np.asarray(sc.noise.d_mean, float)
    ctrl.reset(F_prev=-d_hat)
    step = ctrl.step(x_hat, np.asarray(sc.noise.R_v, float), d_hat, t)
    return ctrl, step


# --------------------------------------------------------------------------- 12.1


def _inf_norm(v) -> float:
    v = np.asarray(v, float)
    return float(np.max(np.abs(v), initial=0.0))


def _bound_terms(l, u, y):
    """u'y_+ + l'y_- with a bound whose multiplier is zero left out (0 * inf = 0)."""
    y_pos, y_neg = np.maximum(y, 0.0), np.minimum(y, 0.0)
    with np.errstate(invalid="ignore"):
        upper = np.where(y_pos > 0.0, u * y_pos, 0.0)
        lower = np.where(y_neg < 0.0, l * y_neg, 0.0)
    return float(np.sum(upper) + np.sum(lower))


def qp_residuals(P, q, A, l, u, x, y):
    """(primal residual, dual residual, duality gap) of (x, y) for the QP
    min 0.5 x'Px + q'x s.t. l <= Ax <= u (OSQP's form; y > 0 at an active upper bound)."""
    P, A = np.asarray(P, float), np.asarray(A, float)
    q, l, u, x, y = (np.asarray(v, float) for v in (q, l, u, x, y))
    Ax = A @ x
    r_prim = _inf_norm(Ax - np.clip(Ax, l, u))
    r_dual = _inf_norm(P @ x + q + A.T @ y)
    gap = abs(float(x @ P @ x + q @ x) + _bound_terms(l, u, y))
    return r_prim, r_dual, gap


def _residual_mistakes():
    """(wrong function, hint) for the typical mistakes of 12.1."""

    def upper_only(P, q, A, l, u, x, y):
        r_prim, r_dual, gap = qp_residuals(P, q, A, l, u, x, y)
        Ax = np.asarray(A, float) @ np.asarray(x, float)
        return _inf_norm(np.maximum(Ax - np.asarray(u, float), 0.0)), r_dual, gap

    def distance_to_upper(P, q, A, l, u, x, y):
        _, r_dual, gap = qp_residuals(P, q, A, l, u, x, y)
        Ax = np.asarray(A, float) @ np.asarray(x, float)
        finite = np.isfinite(np.asarray(u, float))
        return _inf_norm((Ax - np.asarray(u, float))[finite]), r_dual, gap

    def sign(P, q, A, l, u, x, y):
        r_prim, _, gap = qp_residuals(P, q, A, l, u, x, y)
        P, A = np.asarray(P, float), np.asarray(A, float)
        return r_prim, _inf_norm(P @ x + q - A.T @ y), gap

    def half(P, q, A, l, u, x, y):
        r_prim, r_dual, _ = qp_residuals(P, q, A, l, u, x, y)
        x = np.asarray(x, float)
        primal = 0.5 * x @ np.asarray(P, float) @ x + np.asarray(q, float) @ x
        return r_prim, r_dual, abs(float(primal) + _bound_terms(l, u, y))

    def two_norm(P, q, A, l, u, x, y):
        P, A = np.asarray(P, float), np.asarray(A, float)
        Ax = A @ x
        gap = qp_residuals(P, q, A, l, u, x, y)[2]
        return (float(np.linalg.norm(Ax - np.clip(Ax, l, u))),
                float(np.linalg.norm(P @ x + q + A.T @ y)), gap)

    def signed_gap(P, q, A, l, u, x, y):
        r_prim, r_dual, _ = qp_residuals(P, q, A, l, u, x, y)
        x = np.asarray(x, float)
        return r_prim, r_dual, float(x @ np.asarray(P, float) @ x + np.asarray(q, float) @ x
                                     + _bound_terms(l, u, y))

    return [
        (upper_only, "a row can also fall below its lower bound: the primal residual is the "
         "distance from Ax to the interval [l, u], Ax - clip(Ax, l, u)."),
        (distance_to_upper, "a satisfied inequality has no residual: measure how far Ax lies "
         "outside [l, u] (zero inside), not its distance to the upper bound."),
        (sign, "the sign of the multipliers: with y > 0 at an active upper bound the Lagrangian "
         "adds + y'Ax, so the dual residual is P x + q + A^T y."),
        (half, "the gap is primal minus dual objective, (0.5 x'Px + q'x) - (-0.5 x'Px - u'y_+ - "
         "l'y_-): the two halves add up to x'Px."),
        (two_norm, "use the largest absolute entry (the infinity norm, as OSQP and Clarabel "
         "report their residuals), not the Euclidean norm."),
        (signed_gap, "report the size of the gap, |primal - dual objective| (away from the "
         "solution it can have either sign)."),
    ]


#: Hint for an infinite bound times a zero multiplier (nan), checked before the comparison.
_NAN_HINT = ("0 * inf is nan in floating point: a row with an infinite bound and a zero "
             "multiplier contributes nothing to the gap, so leave that bound out "
             "(e.g. np.where(y > 0, u * y, 0)).")


def _box_qp():
    """A solved box QP: min 0.5|x|^2 - 2 x_1 + 0.5 x_2 s.t. -1 <= x <= 1, x* = (1, -0.5),
    y* = (1, 0): all three residuals are zero."""
    P, q, A = np.eye(2), np.array([-2.0, 0.5]), np.eye(2)
    return (P, q, A, -np.ones(2), np.ones(2), np.array([1.0, -0.5]), np.array([1.0, 0.0]))


def _equality_qp():
    """Equality rows (l = u) with a negative multiplier: min 0.5|x|^2 s.t. x_1 + x_2 = -2,
    x* = (-1, -1), y* = 1 ... given here with a perturbed x and y."""
    P, q, A = np.eye(2), np.zeros(2), np.array([[1.0, 1.0]])
    return (P, q, A, np.array([-2.0]), np.array([-2.0]), np.array([-0.9, -1.2]),
            np.array([-0.8]))


def _infinite_bounds_qp():
    """The cone program's OSQP form: equality rows first, then inequalities with l = -inf;
    inactive inequalities (zero multipliers) and a free row (both bounds infinite)."""
    P = np.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.0], [0.0, 0.0, 0.5]])
    q = np.array([1.0, -1.0, 0.3])
    A = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, -1.0], [1.0, 1.0, 0.0], [1.0, -2.0, 0.5]])
    l = np.array([0.5, -np.inf, -np.inf, -np.inf])
    u = np.array([0.5, 2.0, 0.1, np.inf])
    x = np.array([0.2, 0.3, 0.4])
    y = np.array([-0.7, 0.0, 1.3, 0.0])
    return (P, q, A, l, u, x, y)


def _violated_lower_qp():
    """x below its lower bound (a primal residual from the lower side only) and a negative
    gap (x is not optimal)."""
    P, q, A = np.diag([1.0, 3.0]), np.array([0.5, -3.0]), np.array([[1.0, 0.0], [1.0, 1.0]])
    return (P, q, A, np.array([0.0, -1.0]), np.array([2.0, 1.0]), np.array([-0.4, 0.2]),
            np.array([-0.3, 0.2]))


def _random_qp(rng):
    n, m = int(rng.integers(2, 7)), int(rng.integers(2, 9))
    L = rng.normal(size=(n, n))
    P = L @ L.T
    A = rng.normal(size=(m, n))
    centre, width = rng.normal(size=m), rng.uniform(0.1, 2.0, m)
    l, u = centre - width, centre + width
    eq = rng.random(m) < 0.25
    u[eq] = l[eq]
    l[(~eq) & (rng.random(m) < 0.4)] = -np.inf
    x = rng.normal(size=n)
    y = rng.normal(size=m)
    y[np.isinf(l) & (y < 0)] = 0.0  # no multiplier on an infinite bound
    return (P, rng.normal(size=n), A, l, u, x, y)


@grader(
    "12.1",
    "Write qp_residuals(P, q, A, l, u, x, y): (primal residual, dual residual, duality gap) of "
    "a QP min 0.5 x'Px + q'x s.t. l <= Ax <= u, infinity norms.",
    (),
)
def _grade_12_1(answer):
    func = read_function("12.1", answer, "qp_residuals(P, q, A, l, u, x, y) returning 3 numbers")
    edge = [("a solved box QP (all residuals zero)", _box_qp()),
            ("an equality row with a negative multiplier", _equality_qp()),
            ("infinite bounds with zero multipliers", _infinite_bounds_qp()),
            ("a violated lower bound", _violated_lower_qp())]  # fmt: skip
    label, args = edge[2]
    out = call_student("12.1", func, label, args)
    try:
        values = np.asarray(out, dtype=float)
    except (TypeError, ValueError):
        values = None
    if values is not None and values.shape == (3,) and np.any(np.isnan(values)):
        raise AssertionError(f"12.1: your function returned nan for {label}. Hint: {_NAN_HINT}")
    grade_function(
        "12.1",
        func,
        make_cases(np.random.default_rng(1201), edge, _random_qp),
        qp_residuals,
        hint="primal: the infinity norm of Ax - clip(Ax, l, u); dual: of P x + q + A^T y; gap: "
        "|x'Px + q'x + u'y_+ + l'y_-| with y_+ = max(y, 0), y_- = min(y, 0).",
        mistakes=_residual_mistakes(),
        rtol=1e-9,
        atol=1e-12,
    )


# --------------------------------------------------------------------------- 12.2

#: eps of exercise 12.2 (the lesson's step uses the scenario's 0.1)
EPS_12_2 = 0.05


def _surge_prices(eps):
    """(multipliers (N,), back-offs (N,), the re-solved saving) of the surge row at the
    lesson's step for ``eps``."""
    from ..mpc import stages
    from ..mpc.backends import ClarabelBackend

    ctrl, step = solver_step(eps)
    sub = ctrl.sub
    sub.want_duals = True
    backend = ClarabelBackend()
    sol = backend.solve(sub)
    if not sol.ok:  # pragma: no cover - the step is fixed and solves
        raise RuntimeError(f"the lesson-12 step did not solve: {sol.status}")
    b = np.array([row.upper for row in ctrl.scenario.state_constraints])
    margins_x = np.array(step.margins_x, float)
    untightened = margins_x.copy()
    untightened[:, 0] = 0.0
    sub.write_bounds(stages.Bounds(step.margins_u, untightened,
                                   ctrl.scenario.mpc.F_max - step.margins_u,
                                   b[None, :] - untightened, False))
    loose = backend.solve(sub)
    return sol.duals["state_rows"][:, 0], margins_x[:, 0], sol.value - loose.value


@grader(
    "12.2",
    "At the lesson's step with eps = 0.05: the first-order prediction, from the surge rows' "
    "multipliers, of the QP cost saved by removing every surge back-off.",
    (),
)
def _grade_12_2(answer):
    value = read_number("12.2", answer)
    mu, margins, saving = _surge_prices(EPS_12_2)
    mu_lesson, margins_lesson, _ = _surge_prices(None)
    compare_answer(
        "12.2",
        value,
        float(mu @ margins),
        # the multipliers are the interior-point solver's, accurate to about 1e-6 relative
        rtol=1e-5,
        hint="build the step with solver_step(eps=0.05), read the surge rows' multipliers "
        "(duals['state_rows'][:, 0]) and sum multiplier times back-off (step.margins_x[:, 0]) "
        "over the stages.",
        mistakes=[
            (float(mu_lesson @ margins_lesson), "that is the lesson's eps = 0.1; the question "
             "asks for eps = 0.05 (ProbabilisticNMPC(..., eps=0.05), or solver_step(0.05))."),
            (float(np.sum(mu)), "a multiplier is a price per unit of bound: multiply each by "
             "its back-off before summing."),
            (float(saving), "that is the saving from re-solving without the back-offs; the "
             "question asks for the first-order prediction, sum of multiplier x back-off."),
            (float(-(mu @ margins)), "the cost falls when a back-off is removed: the "
             "prediction is positive."),
        ],
    )
