"""Eliminating the variables one equality row defines (cvxpy's auxiliary variables of
``sum_squares``) before the solver sees the program: same solution, same multipliers, a KKT
point of the full program, and nothing eliminated that must stay (issue 12)."""

from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
import scipy.sparse as sp

from pmpc_edu.mpc import qpsolvers
from pmpc_edu.mpc.elimination import Elimination
from pmpc_edu.mpc.fastpath import ClarabelFastPath

DATA = Path(__file__).parent / "data" / "scenarios"

PATHS = {"clarabel": ClarabelFastPath, **qpsolvers.AVAILABLE}
TIGHT = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11, "tol_ktratio": 1e-9,
         "max_iter": 500}


def _problem(soc=False):
    """A small DPP problem with every kind of variable: two sum_squares costs (their cvxpy
    auxiliaries are row-defined: 4 + 3), a variable with a linear cost and one whose row
    coefficient is a parameter (neither may be eliminated), boxes, equalities and (optionally)
    a second-order cone."""
    x, u = cp.Variable(6, name="x"), cp.Variable(3, name="u")
    s, r = cp.Variable(2, name="s"), cp.Variable(name="r")
    par = {"L": cp.Parameter((4, 6)), "c": cp.Parameter(4), "w": cp.Parameter(3, nonneg=True),
           "G": cp.Parameter((2, 6)), "h": cp.Parameter(2), "a": cp.Parameter(2),
           "g": cp.Parameter(6)}
    cost = (cp.sum_squares(par["L"] @ x - par["c"]) + cp.sum_squares(cp.multiply(par["w"], u))
            + r + 0.1 * cp.sum_squares(s))
    cons = [x <= 2.0, x >= -2.0, par["G"] @ x + u[:2] == par["h"], cp.sum(u) <= 1.5,
            cp.multiply(par["a"], s) == x[:2] - x[2:4], r == par["g"] @ x]
    if soc:
        cons.append(cp.norm(x[:3]) <= 1.0)
    prob = cp.Problem(cp.Minimize(cost), cons)
    assert prob.is_dcp(dpp=True)
    return prob, (x, u, s, r), par


def _draw(par, rng):
    for name, p in par.items():
        val = rng.normal(size=p.shape)
        if name == "w":
            val = np.abs(val) + 0.5
        if name == "a":
            val = np.abs(val) + 1.0
        p.value = val


def test_which_variables_are_eliminated():
    prob, (x, u, s, r), par = _problem()
    _draw(par, np.random.default_rng(0))
    fast = ClarabelFastPath(prob, [x, u, s, r])
    elim = fast._map
    assert isinstance(elim, Elimination)
    assert elim.k == 7  # the auxiliaries of the two sum_squares terms
    data = fast._data_map
    A = data.A
    for j, row in zip(elim.eliminated, elim.rows, strict=True):
        col = A.indices[A.indptr[j]:A.indptr[j + 1]]
        assert col.tolist() == [row] and row < data.n_eq  # one equality row each
    mine = np.concatenate([idx.ravel() for _, idx, _ in fast._index])
    assert not set(mine) & set(elim.eliminated.tolist())  # x, u, s, r all stay
    assert (elim.n, elim.m, elim.n_eq) == (data.n - 7, data.m - 7, data.n_eq - 7)


def test_nothing_to_eliminate_keeps_cvxpys_program():
    x = cp.Variable(3)
    c = cp.Parameter(3, value=np.array([1.0, -1.0, 0.5]))  # optimum inside the box
    prob = cp.Problem(cp.Minimize(c @ x + cp.sum(cp.square(x))), [x <= 1, x >= -1])
    fast = ClarabelFastPath(prob)
    fast.solve()
    ref = cp.Problem(prob.objective, prob.constraints)
    ref.solve(solver=cp.CLARABEL)
    assert fast.elimination is None  # cvxpy's square(x) of a variable: no auxiliary
    np.testing.assert_allclose(x.value, np.clip(-c.value / 2, -1, 1), atol=1e-7)


@pytest.mark.parametrize("name", sorted(PATHS))
def test_same_solution_and_multipliers_as_cvxpy(name):
    """Three parameter draws re-solved by one persistent solver on the eliminated program:
    variables, value and every constraint's multiplier equal a tight cvxpy solve of the
    original program."""
    prob, variables, par = _problem()
    rng = np.random.default_rng(1)
    _draw(par, rng)
    fast = PATHS[name](prob, list(variables), constraints=prob.constraints)
    tol = 1e-4 if name == "osqp" else 1e-6
    for _ in range(3):
        _draw(par, rng)
        status, _ = fast.solve()
        assert status == "optimal"
        got = [np.array(v.value) for v in variables]
        got_duals = [np.array(c.dual_value) for c in prob.constraints]
        got_value = prob.value
        prob.solve(solver=cp.CLARABEL, **TIGHT)
        assert prob.status == "optimal"
        for a, v in zip(got, variables, strict=True):
            np.testing.assert_allclose(a, v.value, atol=tol, err_msg=v.name())
        for a, c in zip(got_duals, prob.constraints, strict=True):
            np.testing.assert_allclose(a, c.dual_value, atol=tol * 10, err_msg=str(c))
        assert abs(got_value - prob.value) <= tol * max(1.0, abs(prob.value))
    assert isinstance(fast._map, Elimination) and fast.n_rebuilds == 0


def test_cone_programs_are_not_eliminated():
    """A program with a second-order cone goes to Clarabel as cvxpy compiled it (its stopping
    rules are relative to the data's norms): the solution is then cvxpy's path's."""
    prob, variables, par = _problem(soc=True)
    _draw(par, np.random.default_rng(4))
    fast = ClarabelFastPath(prob, list(variables))
    assert fast.solve()[0] == "optimal"
    assert fast._map is fast._data_map
    got = np.concatenate([np.ravel(v.value) for v in variables])
    prob.solve(solver=cp.CLARABEL)
    np.testing.assert_allclose(got, np.concatenate([np.ravel(v.value) for v in variables]),
                               atol=1e-9)


@pytest.mark.parametrize("name", sorted(PATHS))
def test_expanded_solution_is_a_kkt_point_of_cvxpys_program(name):
    """The full x and z written back satisfy the KKT conditions of the program cvxpy compiled
    (its data from cvxpy's own get_problem_data, no code of the elimination):
    P x + q + A^T z = 0, A x = b on the equality rows, A x <= b and z >= 0 on the others, and
    complementarity."""
    prob, variables, par = _problem()
    _draw(par, np.random.default_rng(2))
    fast = PATHS[name](prob, list(variables), constraints=prob.constraints)
    assert fast.solve()[0] == "optimal"
    data, _, _ = prob.get_problem_data(cp.CLARABEL)
    P = sp.csc_array(data["P"])
    P = sp.triu(P) + sp.triu(P, 1).T if (sp.tril(P, -1).nnz == 0) else P
    A, b, q = sp.csc_array(data["A"]), data["b"], data["c"]
    z_rows = data["dims"].zero
    x, z = fast.x, fast.z
    tol = 1e-4 if name == "osqp" else 1e-6
    scale = max(1.0, float(np.abs(q).max()), float(np.abs(b).max()))
    assert np.abs(P @ x + q + A.T @ z).max() <= tol * scale
    slack = b - A @ x
    assert np.abs(slack[:z_rows]).max() <= tol * scale
    assert slack[z_rows:].min() >= -tol * scale and z[z_rows:].min() >= -tol * scale
    assert np.abs(slack[z_rows:] * z[z_rows:]).max() <= tol * scale


def test_expand_needs_a_reduce_and_bad_option():
    prob, variables, par = _problem()
    _draw(par, np.random.default_rng(3))
    fast = ClarabelFastPath(prob, list(variables))
    elim = Elimination(fast._data_map)
    with pytest.raises(RuntimeError, match="reduce"):
        elim.expand(np.zeros(elim.n))
    with pytest.raises(ValueError, match="eliminate"):
        ClarabelFastPath(prob, eliminate="yes")
