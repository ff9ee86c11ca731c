"""The SQP's "converged" is a stationary point of the NLP (issue 12, items 0 and 3): the KKT
residual from the QP's multipliers, deviation coordinates (the solver's tolerances relative to
the step, not to the positions), and the second-order subproblem that converges fast where the
thrust box binds."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pmpc_edu.discretize import rk4_hessian, rk4_linearise
from pmpc_edu.mpc import Formulation, SQPController, fallback, sqp, stages
from pmpc_edu.scenarios import load

D_HAT = -7.5 * np.ones(4)
F_SS = 7.5 * np.ones(4)  # the steady thrust against the current
DATA = Path(__file__).parent / "data" / "scenarios"


@pytest.fixture(scope="module")
def scenario():
    """The paper's deterministic problem (no obstacles; no tightening below), N = 15."""
    sc = load("paper")
    return sc.replace(obstacles=(), mpc=dataclasses.replace(sc.mpc, tol=1e-6))


def _off_path(sc, t, off):
    """On the reference at time t, moving with it, pushed ``off`` metres to its left."""
    x = np.array(sc.reference(t), float)
    x[0] -= np.sin(x[2]) * off
    x[1] += np.cos(x[2]) * off
    return x


def _controller(sc, **kw):
    return SQPController(sc, Formulation.paper(tightening="none"), **kw)


def test_converged_plan_is_the_nlp_solution_where_the_box_binds(scenario):
    """7-11 m off the path the thrust box binds at many stages; from the held thrust the
    second-order SQP converges, and its plan is IPOPT's to 1e-4 N (the same NLP, tol 1e-12).
    The Gauss-Newton SQP may take longer, but whenever it says "converged" it is there too."""
    nlp = pytest.importorskip("pmpc_edu.nlp")
    exact = _controller(scenario, max_iter=40, second_order=True)
    gauss_newton = _controller(scenario, max_iter=40)
    ipopt = nlp.CasadiNMPC(exact, "ipopt", tol=1e-12)
    for t, off in ((10.0, 7.0), (10.0, 9.0), (35.0, 11.0)):
        x = _off_path(scenario, t, off)
        ipopt._w0 = None  # a cold start each time
        U_ip, _, stats = ipopt.solve(x, F_SS, D_HAT, t)
        assert stats["success"]
        assert np.sum(np.abs(U_ip) >= scenario.mpc.F_max - 1e-6) >= 10  # the box binds
        exact.reset(F_prev=F_SS)
        r = exact.step(x, np.zeros((6, 6)), D_HAT, t)
        assert r.status == "converged", (r.status, r.step_norms)
        assert r.kkt_residual <= exact.kkt_tol
        assert np.max(np.abs(r.U - U_ip)) <= 1e-4
        assert r.iterations <= 15
        gauss_newton.reset(F_prev=F_SS)
        g = gauss_newton.step(x, np.zeros((6, 6)), D_HAT, t)
        if g.status == "converged":
            assert np.max(np.abs(g.U - U_ip)) <= 1e-4


def test_plan_does_not_depend_on_the_distance_from_the_origin(scenario):
    """The same situation 14 m and 50 m from the origin gives the same plan: the subproblem is
    posed about the nominal, so the solver never sees the positions' magnitude."""
    plans = []
    for t in (10.0, 35.0):
        ctrl = _controller(scenario, max_iter=40, second_order=True)
        ctrl.reset(F_prev=F_SS)
        plans.append(ctrl.step(_off_path(scenario, t, 9.0), np.zeros((6, 6)), D_HAT, t).U)
    assert np.max(np.abs(plans[0] - plans[1])) <= 1e-7


def test_a_short_step_held_by_the_trust_region_is_not_converged(scenario):
    """A trust region far below the distance to the solution makes every step short; the step
    test alone would call the first one "converged", the KKT residual does not."""
    sc = scenario.replace(mpc=dataclasses.replace(scenario.mpc, trust_region=1e-7))
    ctrl = _controller(sc, max_iter=4)
    ctrl.reset(F_prev=F_SS)
    r = ctrl.step(_off_path(sc, 10.0, 7.0), np.zeros((6, 6)), D_HAT, 10.0)
    assert max(r.step_norms) < sc.mpc.tol  # every step is short ...
    assert r.status == "max_iter"  # ... but none is stationary
    assert r.kkt_residual > ctrl.kkt_tol


def test_second_order_converges_in_fewer_iterations(scenario):
    """Iterations to tol = 1e-6 along a short closed loop of the deterministic problem: the
    reduced Hessian of the Lagrangian against Gauss-Newton, from the same states."""
    its = {}
    for so in (False, True):
        ctrl = _controller(scenario, max_iter=40, second_order=so)
        x, counts = _off_path(scenario, 5.0, 2.0), []
        ctrl.reset(F_prev=F_SS)
        for k in range(6):
            r = ctrl.step(x, np.zeros((6, 6)), D_HAT, 5.0 + 0.1 * k)
            assert r.status == "converged", (so, k, r.step_norms)
            counts.append(r.iterations)
            x = r.X[1]
        its[so] = counts
    assert sum(its[True]) < sum(its[False])
    assert max(its[True][1:]) <= 4  # warm-started steps (the first starts from a held thrust)


def test_shifted_multipliers_start_the_second_order_step(scenario):
    """A sample's first second-order QP carries the curvature at the previous plan's QP
    multipliers shifted by one stage (as the plan is): along a closed loop of the
    deterministic problem the same converged plans (to 1e-6 N) come with a first step that
    leaves less to do (the second step 10x shorter than after a Gauss-Newton first QP) and in
    no more iterations; reset() clears the multipliers or takes them, checked."""
    runs = {}
    for warm in (False, True):
        ctrl = _controller(scenario, max_iter=40, second_order=True)
        x, plans, its = _off_path(scenario, 5.0, 2.0), [], []
        ctrl.reset(F_prev=F_SS)
        for k in range(8):
            if not warm:
                ctrl.reset(F_prev=ctrl.F_prev, plan=ctrl.U_prev)  # drops the multipliers
            r = ctrl.step(x, np.zeros((6, 6)), D_HAT, 5.0 + 0.1 * k)
            assert r.status == "converged", (warm, k, r.step_norms)
            assert (ctrl.duals_prev is not None) and ctrl.duals_prev["dynamics"].shape == (15, 6)
            plans.append(r.U)
            its.append((r.iterations, r.step_norms[1]))
            x = r.X[1]
        runs[warm] = (plans, np.array(its[1:]))  # the first sample has no multipliers
    for a, b in zip(runs[False][0], runs[True][0], strict=True):
        assert np.max(np.abs(a - b)) <= 1e-6
    cold, warm = runs[False][1], runs[True][1]
    assert np.median(warm[:, 1]) < 0.1 * np.median(cold[:, 1])
    assert warm[:, 0].sum() <= cold[:, 0].sum()
    duals = {"dynamics": np.arange(90.0).reshape(15, 6), "box_hi": np.ones((15, 4)),
             "box_lo": np.zeros((15, 4)), "trust_hi": np.ones((15, 4))}
    shifted = fallback.shifted_duals(duals)
    assert set(shifted) == {"dynamics", "box_hi", "box_lo"}  # the trust region's are not used
    np.testing.assert_array_equal(shifted["dynamics"][:14], duals["dynamics"][1:])
    np.testing.assert_array_equal(shifted["dynamics"][14], duals["dynamics"][14])
    assert fallback.shifted_duals(None) is None
    ctrl.reset(F_prev=F_SS, plan=ctrl.U_prev, duals=duals)
    np.testing.assert_array_equal(ctrl.duals_prev["dynamics"], duals["dynamics"])
    ctrl.reset()
    assert ctrl.duals_prev is None
    for bad in ({"box_hi": np.ones((15, 4))}, {"dynamics": np.ones((14, 6))}, [1.0],
                {"dynamics": np.ones((15, 6)), "box_hi": np.ones((15, 4))}):
        with pytest.raises(ValueError, match="duals"):
            ctrl.reset(duals=bad)


def test_within_tol_rules():
    """The stopping test on the accepted steps (length, held by the trust region)."""
    tol = 1e-6
    assert not sqp.within_tol([], tol)
    assert sqp.within_tol([(5e-7, False)], tol)  # a short step
    assert sqp.within_tol([(3e-2, False), (6e-5, False)], tol)  # q = 2e-3: 1.2e-7 left
    assert not sqp.within_tol([(3e-2, False), (6e-4, False)], tol)  # q = 0.02: 1.2e-5 left
    assert not sqp.within_tol([(3e-4, False), (5e-5, False)], 1e-3 * 5e-5)  # Gauss-Newton rate
    assert not sqp.within_tol([(3e-2, False), (6e-5, False)], tol, estimate=False)  # G-N
    assert not sqp.within_tol([(3e-2, True), (6e-5, False)], tol)  # held: no contraction known
    assert not sqp.within_tol([(3e-2, False), (6e-5, True)], tol)


def test_the_contraction_estimate_stops_within_tol(scenario):
    """Along a closed loop of the deterministic problem the second-order SQP stops on the
    a-posteriori estimate (a last step longer than tol) at most samples, and every plan is
    within tol = 1e-6 N of IPOPT's at 1e-12 on the same state: the estimate did not stop
    early."""
    nlp = pytest.importorskip("pmpc_edu.nlp")
    ctrl = _controller(scenario, max_iter=40, second_order=True)
    ipopt = nlp.CasadiNMPC(ctrl, "ipopt", tol=1e-12)
    x, by_estimate = _off_path(scenario, 5.0, 2.0), 0
    kick = np.array([0.5, -0.5, 0.1, 0.2, -0.2, 0.05])
    ctrl.reset(F_prev=F_SS)
    for k in range(8):
        t, F_prev = 5.0 + 0.1 * k, ctrl.F_prev.copy()
        r = ctrl.step(x, np.zeros((6, 6)), D_HAT, t)
        assert r.status == "converged", (k, r.step_norms)
        by_estimate += r.step_norms[-1] >= scenario.mpc.tol
        U_ip, _, stats = ipopt.solve(x, F_prev, D_HAT, t)
        assert stats["success"]
        assert np.max(np.abs(r.U - U_ip)) <= scenario.mpc.tol, (k, r.step_norms)
        x = r.X[1] + (-1) ** k * kick  # the plant is not the model: a new state to plan from
    assert by_estimate >= 4


@pytest.mark.parametrize("name, group", [("short_channel", "state_rows"),
                                         ("short", "obstacles")])
def test_both_backends_give_the_same_multipliers(name, group):
    """The persistent Clarabel path writes the duals back as cvxpy's problem.solve does."""
    data = load(DATA / f"{name}.toml")
    x0 = np.asarray(data.x0, float)
    P = 1e-4 * np.eye(6)
    duals = {}
    for backend in ("clarabel", "cvxpy"):
        ctrl = SQPController(data, Formulation.paper(obstacles="halfplane"), max_iter=2,
                             backend=backend)  # an iterating SQP reads the multipliers
        r = ctrl.step(x0, P, D_HAT, 0.0)
        assert not r.fallback
        duals[backend] = ctrl.sub.duals()
    assert SQPController(data, max_iter=1).sub.want_duals is False  # RTI: never read
    assert {"dynamics", "box_hi", "box_lo", "trust_hi", group} <= set(duals["cvxpy"])
    for name, ref in duals["cvxpy"].items():
        scale = max(1.0, float(np.max(np.abs(ref))))
        np.testing.assert_allclose(duals["clarabel"][name], ref, atol=1e-6 * scale, err_msg=name)


def test_rk4_hessian_is_the_derivative_of_the_jacobians():
    """rk4_hessian = d/dz of J(z)' lam by central differences of the exact Jacobians."""
    p = load("paper").usv
    rng = np.random.default_rng(0)
    x, F, lam = rng.normal(size=(3, 6)), 10 * rng.normal(size=(3, 4)), rng.normal(size=(3, 6))
    H = rk4_hessian(x, F, lam, p, 0.1)

    def grad(z):
        _, A, B = rk4_linearise(z[:, :6], z[:, 6:], p, 0.1)
        return np.concatenate([np.einsum("kij,ki->kj", A, lam),
                               np.einsum("kij,ki->kj", B, lam)], axis=1)

    z, e = np.hstack([x, F]), 1e-6
    H_fd = np.zeros_like(H)
    for i in range(10):
        dz = np.zeros_like(z)
        dz[:, i] = e
        H_fd[:, :, i] = (grad(z + dz) - grad(z - dz)) / (2 * e)
    np.testing.assert_allclose(H, H_fd, atol=1e-8 * max(1.0, np.abs(H).max()))
    np.testing.assert_allclose(H, np.swapaxes(H, 1, 2), atol=1e-14)


def test_the_linearisations_stages_give_the_same_curvature():
    """The RK4 stages kept by the linearisation give the Hessian and the curvature factor
    that recomputing them gives (the SQP reuses them instead of a second pass)."""
    p = load("paper").usv
    rng = np.random.default_rng(3)
    X, U, lam = rng.normal(size=(6, 6)), 10 * rng.normal(size=(5, 4)), rng.normal(size=(5, 6))
    d = rng.normal(size=4)
    x_next, A, B, st = rk4_linearise(X[:-1], U + d, p, 0.1, stages=True)
    assert np.array_equal(st.y[0], X[:-1]) and st.Y.shape == (4, 5, 6, 10)
    np.testing.assert_array_equal(rk4_hessian(X[:-1], U + d, lam, p, 0.1, st),
                                  rk4_hessian(X[:-1], U + d, lam, p, 0.1))
    with pytest.raises(ValueError, match="stages"):  # stages of other points are refused
        rk4_hessian(X[:-1], U, lam, p, 0.1, st)
    kept = stages.linearise_plan(X, U, d, p, 0.1, stages=True)
    plain = stages.linearise_plan(X, U, d, p, 0.1)
    assert plain.rk4 is None and kept.rk4 is not None
    np.testing.assert_array_equal(kept.A, plain.A)
    cfg = load("paper").mpc
    P_f = np.eye(10)
    for a, b in zip(stages.lagrangian_factor(kept, lam, cfg.Q, cfg.R, P_f, d, p, 0.1),
                    stages.lagrangian_factor(plain, lam, cfg.Q, cfg.R, P_f, d, p, 0.1),
                    strict=True):
        np.testing.assert_array_equal(a, b)


def test_reduced_gauss_newton_hessian_is_the_subproblems(scenario):
    """Without multipliers the second-order subproblem is the Gauss-Newton one written in the
    thrusts: both give the same first step."""
    x = _off_path(scenario, 10.0, 3.0)
    plans = []
    for so in (False, True):
        ctrl = _controller(scenario, max_iter=1, second_order=so)
        ctrl.reset(F_prev=F_SS)
        plans.append(ctrl.step(x, np.zeros((6, 6)), D_HAT, 10.0).U)
    assert np.max(np.abs(plans[0] - plans[1])) <= 1e-5
    lin = stages.linearise_plan(stages.rollout(x, plans[0], D_HAT, scenario.usv, 0.1),
                                plans[0], D_HAT, scenario.usv, 0.1)
    *_, beta, rho = stages.lagrangian_factor(lin, None, scenario.mpc.Q, scenario.mpc.R,
                                             ctrl.P_f, D_HAT, scenario.usv, 0.1)
    assert beta == 0.0 and rho == 0.0  # Gauss-Newton: positive definite as it is


@pytest.mark.parametrize("name, form, terminal_set", [("short", "halfplane", False),
                                                      ("short_channel", "chance", False),
                                                      ("short", "penalty", True)])
def test_second_order_with_obstacles_rows_and_terminal_set(name, form, terminal_set):
    """The second-order subproblem keeps every other term (obstacle slots, soft state rows, the
    terminal cone): a noisy closed loop runs without fallbacks, in no more SQP iterations."""
    from pmpc_edu.simulate import simulate

    sc = load(DATA / f"{name}.toml")
    f = Formulation.paper(obstacles=form, terminal_set=terminal_set)
    its = {}
    for so in (False, True):
        ctrl = SQPController(sc, f, max_iter=10, second_order=so)
        res = simulate(sc, ctrl, 0, T_sim=1.0, progress=False)
        assert not np.any(res.fallback)
        its[so] = int(np.sum(res.iterations))
    assert its[True] <= its[False]


def test_bounds_without_covariance_are_computed_once_and_read_only(scenario):
    """Without covariance terms the tightened bounds do not depend on the nominal: every
    linearisation of a step (and of later steps) shares one read-only copy, equal to what
    tightening them again gives; a new formulation gets its own."""
    ctrl = SQPController(scenario, Formulation.traditional(), max_iter=4)
    seen = []
    orig = ctrl._linearise

    def spy(*a, **k):
        at = orig(*a, **k)
        seen.append(at)
        return at

    ctrl._linearise = spy
    x = _off_path(scenario, 10.0, 3.0)
    ctrl.reset(F_prev=F_SS)
    ctrl.step(x, None, None, 10.0)
    ctrl.step(x, None, None, 10.1)
    assert len(seen) >= 3
    assert all(at.bounds is seen[0].bounds and at.unc is seen[0].unc for at in seen)
    fresh = ctrl._tighten(stages.no_uncertainty(ctrl.N))
    np.testing.assert_array_equal(seen[0].bounds.u_bound, fresh.u_bound)
    with pytest.raises(ValueError, match="read-only"):
        seen[0].bounds.margins_u[0, 0] = 1.0
    r = ctrl.step(x, None, None, 10.15)  # a step's result holds copies: the user's to change
    r.margins_u[0, 0] = r.Sigma_x[0, 0, 0] = 1.0
    assert seen[0].bounds.margins_u[0, 0] == 0.0 and seen[0].unc.Sigma_x[0, 0, 0] == 0.0
    ctrl.set_formulation(dataclasses.replace(ctrl.formulation, eps=0.2))
    ctrl.step(x, None, None, 10.2)
    assert seen[-1].bounds is not seen[0].bounds


def test_merit_is_recomputed_only_where_the_nominal_moves_it(scenario):
    """The merit of a plan judged about two nominals: equal without active obstacles or
    moving margins (so the SQP keeps it); with a chance-constrained obstacle, whose margins
    follow the covariance along the nominal, different (so the SQP recomputes it)."""
    from pmpc_edu.obstacles import Obstacle

    x = _off_path(scenario, 10.0, 3.0)
    x[3] = 1.0  # surging at 1 m/s
    ahead = x[:2] + 2.0 * np.array([np.cos(x[2]), np.sin(x[2])])  # on the vessel's course
    buoy = Obstacle("buoy", ahead, np.zeros(2), 0.5, 1e3, 0.5)
    for obstacles, form, moves in (((), "penalty", False), ((buoy,), "chance", True)):
        sc = scenario.replace(obstacles=obstacles)
        ctrl = SQPController(sc, Formulation.paper(obstacles=form), max_iter=1)
        ctrl.reset(F_prev=F_SS)
        ctx = ctrl._context(x, 0.05 * np.eye(6), D_HAT, 10.0)
        assert ctrl._merit_moves(ctx) is moves
        U1 = np.tile(F_SS, (ctrl.N, 1))
        U2 = U1 + 5.0
        X1, X2 = (stages.rollout(x, U, D_HAT, sc.usv, sc.mpc.Ts) for U in (U1, U2))
        at1, at2 = (ctrl._linearise(ctx, U, sqp._Clock(), X) for U, X in ((U1, X1), (U2, X2)))
        same = ctrl._merit(U2, X2, ctx, at1) == ctrl._merit(U2, X2, ctx, at2)
        assert same is (not moves)
