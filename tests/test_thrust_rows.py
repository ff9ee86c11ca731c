"""The thrust box and the trust region as one pair of rows (their intersection).

The subproblem bounds each thrust by the tighter of the tightened box and the trust region;
checked against a QP written here from scratch with both pairs of rows: the same plan, the
same multipliers (split by which bound is the tighter), at thrusts where the box binds, where
the trust region binds, and where the two bounds coincide.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from pmpc_edu.mpc import stages
from pmpc_edu.mpc.backends import make_backend
from pmpc_edu.mpc.subproblem import Subproblem

N = 5


def _data(rng, tie: bool, outside: bool = False):
    Q, R = rng.uniform(1.0, 3.0, 6), rng.uniform(0.1, 0.5, 4)
    M = rng.normal(size=(10, 10))
    P_f = M @ M.T + np.eye(10)
    A = np.eye(6) + 0.05 * rng.normal(size=(N, 6, 6))
    B = 0.2 * rng.normal(size=(N, 6, 4))
    c = 0.1 * rng.normal(size=(N, 6))
    X_bar, U_bar = rng.normal(size=(N + 1, 6)), rng.uniform(-2, 2, (N, 4))
    x0, F_prev = rng.normal(size=6), rng.uniform(-2, 2, 4)
    x_ref = 20.0 * rng.normal(size=(N + 1, 6))  # far: the thrusts want to saturate
    xi_ref = np.concatenate([x_ref[N], 20.0 * rng.normal(size=4)])
    b = rng.uniform(3.0, 6.0, (N, 4))  # tightened box |F| <= b
    radius = 2.5
    centre = np.clip(U_bar, -b, b)
    if outside:  # a centre half a radius outside the box (the rows' public API allows it)
        centre = np.where(rng.uniform(size=(N, 4)) < 0.5, b, -b) * 1.0
        centre += np.sign(centre) * 0.5 * radius
    if tie:  # the trust region's edges on the box's at every thrust, but for 1e-12 b
        centre = (1 - 1e-12) * np.where(rng.uniform(size=(N, 4)) < 0.5, b, -b)
        centre -= np.sign(centre) * radius
    return dict(Q=Q, R=R, P_f=P_f, A=A, B=B, c=c, X_bar=X_bar, U_bar=U_bar, x0=x0,
                F_prev=F_prev, x_ref=x_ref, xi_ref=xi_ref, b=b, radius=radius, centre=centre)


def _independent(d):
    """The QP in absolute variables with the box and the trust region as separate rows."""
    X, F = cp.Variable((N + 1, 6)), cp.Variable((N, 4))
    dF = F - cp.vstack([d["F_prev"][None, :], F[:-1]])
    xi = cp.hstack([X[N], F[N - 1]]) - d["xi_ref"]
    cost = (sum(cp.sum(cp.multiply(d["Q"], cp.square(X[k] - d["x_ref"][k])))
                for k in range(1, N))
            + cp.sum(cp.multiply(np.tile(d["R"], (N, 1)), cp.square(dF)))
            + cp.quad_form(xi, d["P_f"]))
    dyn = [X[k + 1] == d["A"][k] @ X[k] + d["B"][k] @ F[k] + d["c"][k] for k in range(N)]
    box = [F <= d["b"], -F <= d["b"]]
    trust = [F - d["centre"] <= d["radius"], d["centre"] - F <= d["radius"]]
    prob = cp.Problem(cp.Minimize(cost), [X[0] == d["x0"], *dyn, *box, *trust])
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
    assert prob.status == "optimal"
    return F.value, [con.dual_value for con in box], [con.dual_value for con in trust]


def _ours(d, backend):
    sub = Subproblem.build(N, d["Q"], d["R"], d["P_f"])
    sub.write_initial(d["x0"], d["F_prev"])
    sub.write_reference(stages.Reference(d["x_ref"], d["xi_ref"]))
    sub.write_dynamics(stages.Linearisation(d["X_bar"], d["U_bar"], d["A"], d["B"], d["c"]))
    sub.write_bounds(stages.Bounds(np.zeros((N, 4)), np.zeros((N, 0)), d["b"],
                                   np.zeros((N, 0)), False))
    sub.write_trust_region(d["centre"], d["radius"])
    out = make_backend(backend, {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11,
                                 "tol_feas": 1e-11}).solve(sub)
    assert out.ok
    return sub, out


@pytest.mark.parametrize("backend", ["clarabel", "cvxpy"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_one_pair_of_rows_solves_the_problem_with_both(seed, backend):
    d = _data(np.random.default_rng(seed), tie=False)
    F_ref, (box_hi, box_lo), (tr_hi, tr_lo) = _independent(d)
    # the cases this is about: some thrusts held by the box, others by the trust region
    assert (np.maximum(box_hi, box_lo) > 1e-3).any()
    assert (np.maximum(tr_hi, tr_lo) > 1e-3).any()
    sub, out = _ours(d, backend)
    np.testing.assert_allclose(out.U, F_ref, atol=1e-6)
    for name, want in (("box_hi", box_hi), ("box_lo", box_lo), ("trust_hi", tr_hi),
                       ("trust_lo", tr_lo)):
        np.testing.assert_allclose(out.duals[name], want, atol=1e-5 * max(1.0, want.max()),
                                   err_msg=name)
    # the solver is given one pair of rows per thrust: 8N inequalities in all
    data, _, _ = sub.problem.get_problem_data(cp.CLARABEL)
    assert data["dims"].nonneg == 2 * N * 4


@pytest.mark.parametrize("seed", [5, 6])
def test_a_centre_outside_the_box(seed):
    """The trust region half outside the box: the rows are the overlap, the same plan and
    the same multipliers as with both pairs of rows."""
    d = _data(np.random.default_rng(seed), tie=False, outside=True)
    F_ref, (box_hi, box_lo), (tr_hi, tr_lo) = _independent(d)
    _, out = _ours(d, "clarabel")
    np.testing.assert_allclose(out.U, F_ref, atol=1e-6)
    for name, want in (("box_hi", box_hi), ("box_lo", box_lo), ("trust_hi", tr_hi),
                       ("trust_lo", tr_lo)):
        np.testing.assert_allclose(out.duals[name], want, atol=1e-5 * max(1.0, want.max()),
                                   err_msg=name)


def test_coinciding_bounds_give_the_multiplier_to_the_box():
    """Where the trust region's edge is the box's, only the sum of the two rows' multipliers
    is determined: it is given to the box (the constraint of the nonlinear program)."""
    d = _data(np.random.default_rng(3), tie=True)
    F_ref, (box_hi, box_lo), (tr_hi, tr_lo) = _independent(d)
    tie_hi, tie_lo = d["centre"] > 0, d["centre"] < 0  # at b - radius or at radius - b
    assert (box_hi + tr_hi)[tie_hi].max() > 1e-3 and (box_lo + tr_lo)[tie_lo].max() > 1e-3
    _, out = _ours(d, "clarabel")
    np.testing.assert_allclose(out.U, F_ref, atol=1e-6)
    du = out.duals
    for ours, want in ((du["box_hi"] + du["trust_hi"], box_hi + tr_hi),
                       (du["box_lo"] + du["trust_lo"], box_lo + tr_lo)):
        np.testing.assert_allclose(ours, want, atol=1e-5 * max(1.0, want.max()))
    assert not du["trust_hi"][tie_hi].any() and not du["trust_lo"][tie_lo].any()


def test_without_a_box_the_rows_are_the_trust_region():
    d = _data(np.random.default_rng(4), tie=False)
    sub = Subproblem.build(N, d["Q"], d["R"], d["P_f"], input_bounds=False)
    sub.write_dynamics(stages.Linearisation(d["X_bar"], d["U_bar"], d["A"], d["B"], d["c"]))
    sub.write_trust_region(d["centre"], d["radius"])
    np.testing.assert_array_equal(sub.par["u_hi"].value, d["centre"] - d["U_bar"] + 2.5)
    np.testing.assert_array_equal(sub.par["u_lo"].value, 2.5 - d["centre"] + d["U_bar"])


@pytest.mark.parametrize("radius", [-1.0, np.nan, np.inf])
def test_a_bad_trust_radius_is_refused(radius):
    sub = Subproblem.build(N, np.ones(6), np.ones(4), np.eye(10))
    with pytest.raises(ValueError, match="trust radius"):
        sub.write_trust_region(np.zeros((N, 4)), radius)
