"""Lesson 12's graders, both ways: the solution passes, each typical mistake fails with its own
hint, a correctly rounded number passes; and the graders' references checked independently
(the residuals of a QP that cvxpy solves, the multipliers against a finite difference)."""

from __future__ import annotations

from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
from support import load_file

from pmpc_edu.exercises import EXERCISES, check, lesson12

SOLUTION = Path(__file__).resolve().parents[1] / "lessons" / "solutions" / "12_inside_the_solver.py"


@pytest.fixture(scope="module")
def solution():
    return load_file(SOLUTION, "solutions_12")


@pytest.fixture(scope="module")
def answer_2(solution):
    return solution.exercise_2()


def test_both_exercises_registered_without_context():
    assert {"12.1", "12.2"} <= set(EXERCISES)
    assert EXERCISES["12.1"].needs == () and EXERCISES["12.2"].needs == ()


def test_12_1_solution_passes(solution, capsys):
    assert check("12.1", solution.exercise_1()) is True
    assert capsys.readouterr().out.strip() == "12.1: correct."


@pytest.mark.parametrize("index", range(len(lesson12._residual_mistakes())))
def test_12_1_each_mistake_fails_with_its_own_hint(index):
    wrong, hint = lesson12._residual_mistakes()[index]
    with pytest.raises(AssertionError) as info:
        check("12.1", wrong)
    assert info.value.args[0].startswith("12.1: ")
    assert info.value.args[0].endswith(f"Hint: {hint}")


def test_12_1_zero_times_infinity_gets_its_hint():
    def naive(P, q, A, l, u, x, y):  # u'max(y, 0) with u = inf and y = 0 gives nan
        r_prim, r_dual, _ = lesson12.qp_residuals(P, q, A, l, u, x, y)
        gap = abs(x @ P @ x + q @ x + u @ np.maximum(y, 0) + l @ np.minimum(y, 0))
        return r_prim, r_dual, gap

    with pytest.raises(AssertionError, match=r"nan for infinite bounds.*Hint: 0 \* inf is nan"):
        check("12.1", naive)


def test_12_1_wrong_shape_and_not_a_function():
    with pytest.raises(AssertionError, match="expected a function"):
        check("12.1", 3.0)
    with pytest.raises(AssertionError, match="12.1: wrong result"):
        check("12.1", lambda *args: lesson12.qp_residuals(*args)[:2])


def test_12_1_reference_on_a_qp_that_cvxpy_solves():
    """At the solution of a random feasible QP the reference gives residuals and a gap at the
    solver's tolerance, and away from it a positive primal residual (independent of the
    grader's algebra: cvxpy's own multipliers, with its sign convention)."""
    rng = np.random.default_rng(12)
    n, m = 5, 7
    L = rng.normal(size=(n, n))
    P, q, A = L @ L.T + 0.1 * np.eye(n), rng.normal(size=n), rng.normal(size=(m, n))
    l, u = -rng.uniform(0.1, 1.0, m), rng.uniform(0.1, 1.0, m)
    l[:2] = -np.inf
    x = cp.Variable(n)
    upper, lower = A @ x <= u, A[2:] @ x >= l[2:]
    cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, P) + q @ x), [upper, lower]).solve(
        solver=cp.CLARABEL)
    y = upper.dual_value.copy()
    y[2:] -= lower.dual_value  # OSQP's y: + at the upper bound, - at the lower one
    assert np.any(np.abs(y) > 1e-3)  # some rows bind, so the gap terms are exercised
    r_prim, r_dual, gap = lesson12.qp_residuals(P, q, A, l, u, x.value, y)
    assert max(r_prim, r_dual, gap) < 1e-6
    r_prim, _, _ = lesson12.qp_residuals(P, q, A, l, u, x.value + 10.0, y)
    assert r_prim > 1.0


def test_12_2_solution_passes_and_rounded_answers_pass(answer_2, capsys):
    assert answer_2 > 0
    assert check("12.2", answer_2) is True
    for digits in (3, 4, 6):
        assert check("12.2", float(f"{answer_2:.{digits - 1}e}")) is True
    with pytest.raises(AssertionError, match="at least 3 significant figures|Hint: "):
        check("12.2", float(f"{answer_2:.1e}"))
    with pytest.raises(AssertionError, match="not right"):
        check("12.2", float(f"{answer_2 * 1.004:.4e}"))


def test_12_2_each_mistake_fails_with_its_own_hint(answer_2):
    mu, margins, saving = lesson12._surge_prices(lesson12.EPS_12_2)
    mu_01, margins_01, _ = lesson12._surge_prices(None)
    np.testing.assert_allclose(mu @ margins, answer_2, rtol=1e-9)
    for wrong, phrase in [(mu_01 @ margins_01, "lesson's eps = 0.1"),
                          (np.sum(mu), "price per unit of bound"),
                          (saving, "saving from re-solving"),
                          (-answer_2, "prediction is positive")]:
        with pytest.raises(AssertionError, match=phrase):
            check("12.2", float(wrong))


def test_12_2_multipliers_are_the_cost_sensitivity():
    """The grader's multipliers equal a central finite difference of the optimal QP cost with
    respect to the bound of the most expensive binding surge row (independent of the duals)."""
    from pmpc_edu.mpc import stages
    from pmpc_edu.mpc.backends import make_backend

    ctrl, step = lesson12.solver_step(lesson12.EPS_12_2)
    sub, backend = ctrl.sub, make_backend("clarabel")
    sub.want_duals = True
    mu = backend.solve(sub).duals["state_rows"][:, 0]
    k = int(np.argmax(mu[:-1]))
    assert mu[k] > 1.0  # it binds
    b = np.array([r.upper for r in ctrl.scenario.state_constraints])
    x_bound = b[None, :] - step.margins_x
    values = []
    for sign in (1.0, -1.0):
        bound = x_bound.copy()
        bound[k, 0] += sign * 1e-4
        sub.write_bounds(stages.Bounds(step.margins_u, b[None, :] - bound,
                                       ctrl.scenario.mpc.F_max - step.margins_u, bound, False))
        values.append(backend.solve(sub).value)
    np.testing.assert_allclose(-(values[0] - values[1]) / 2e-4, mu[k], rtol=1e-4)


def test_solver_step_is_the_documented_step():
    ctrl, step = lesson12.solver_step()
    assert ctrl.scenario.name == lesson12.SOLVER_STEP["scenario"]
    assert step.status == "max_iter" and not step.fallback
    # the plan meets the tightened surge row, and rides it somewhere
    limit = ctrl.scenario.state_constraints[0].upper - step.margins_x[:, 0]
    u_plan = step.X[1:, 3]
    assert np.all(u_plan <= limit + 1e-3)
    assert np.any(np.isclose(u_plan, limit, atol=2e-3))
