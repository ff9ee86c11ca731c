"""The persistent QP backends (OSQP, DAQP, PIQP) against the persistent Clarabel backend: same
closed loops, same QP solutions to a stated tolerance, cvxpy's status names, QPs only."""

from pathlib import Path

import numpy as np
import pytest

from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.mpc import qpsolvers
from pmpc_edu.mpc.backends import (
    BACKENDS,
    MISSING,
    ClarabelBackend,
    PairedBackend,
    QPSolverBackend,
    make_backend,
)
from pmpc_edu.scenarios import load
from pmpc_edu.simulate import simulate

DATA = Path(__file__).parent / "data" / "scenarios"
P_HAT = np.diag([0.05**2, 0.05**2, np.deg2rad(0.5) ** 2, 0.01**2, 0.01**2, np.deg2rad(0.2) ** 2])
D_HAT = -7.5 * np.ones(4)
SOLVERS = sorted(qpsolvers.PATHS)

# Tolerances. The objective is compared tightly (relative 1e-6; measured <= 2e-8). Plans are
# compared at 1e-3 N (measured <= 5e-5 N, median ~1e-7 N): Clarabel itself stops at a relative gap
# of 1e-8 on objective values of |J| ~ 1e4, i.e. up to 1e-4 absolute suboptimality, which along
# the flattest direction of the cost (curvature R = 6 on dF) allows sqrt(2e-4 / 6) ~ 6e-3 N; so
# 1e-3 N is stricter than what the reference's own tolerance guarantees.
OBJ_RTOL, PLAN_TOL, PLAN_MEDIAN_TOL = 1e-6, 1e-3, 1e-5


def _need(solver):
    if solver not in qpsolvers.AVAILABLE:
        pytest.skip(f"backend {solver!r} skipped: {MISSING[solver]}")


def _primed(solver, obstacles="halfplane", **kw):
    sc = load(DATA / "short.toml")
    ctrl = ProbabilisticNMPC(sc, obstacles=obstacles, backend=solver, **kw)
    ctrl.step(np.asarray(sc.x0, float), P_HAT, D_HAT, 0.0)
    return sc, ctrl


#: A known limitation, measured: in the subproblem's deviation coordinates OSQP stalls on the
#: state-row fixture (10 of 73 QPs end at its iteration limit; 400000 iterations, other rho,
#: sigma and termination settings do not help), while Clarabel, PIQP and DAQP solve them all.
_OSQP_STALLS = pytest.mark.xfail(
    strict=True, reason="OSQP stalls on short_channel in deviation coordinates (documented)")


def _loop_cases():
    for solver in SOLVERS:
        for name, obstacles in (("short", "penalty"), ("short", "halfplane"),
                                ("short_channel", "penalty")):
            marks = [_OSQP_STALLS] if (solver, name) == ("osqp", "short_channel") else []
            yield pytest.param(solver, name, obstacles, marks=marks,
                               id=f"{name}-{obstacles}-{solver}")


@pytest.mark.parametrize("solver, name, obstacles", list(_loop_cases()))
def test_every_qp_of_a_closed_loop_matches_clarabel(solver, name, obstacles):
    """The backend's own closed loop (30 noisy steps); every QP it meets is also solved by the
    Clarabel backend on the same parameter values: all optimal, same objective, same plan."""
    _need(solver)
    sc = load(DATA / f"{name}.toml")
    pair = PairedBackend(QPSolverBackend(solver), ClarabelBackend())
    ctrl = ProbabilisticNMPC(sc, obstacles=obstacles, backend=pair)
    simulate(sc, ctrl, seed=7, T_sim=3.0, progress=False)
    assert len(pair.log) >= 30
    diffs = []
    for ref, got in pair.log:
        assert ref.status == got.status == "optimal", (ref.status, got.status)
        assert abs(got.value - ref.value) <= OBJ_RTOL * max(1.0, abs(ref.value))
        diffs.append(float(np.max(np.abs(got.U - ref.U))))
        assert got.iterations is not None and got.iterations >= 0 and got.solve_time > 0
    assert max(diffs) <= PLAN_TOL and np.median(diffs) <= PLAN_MEDIAN_TOL, max(diffs)
    assert pair.primary.fast.n_rebuilds == 0 and pair.primary.fast.n_solves == len(pair.log)


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("obstacles", ["penalty", "halfplane"])
def test_closed_loop_matches_clarabels(solver, obstacles):
    """Two separate closed loops (same noise): the thrusts applied agree to 1e-4 N and the
    SQP takes the same path (same statuses). (With state rows, short_channel, a QP difference of
    1e-5 N can flip the SQP's stopping test at tol = 1e-3 and the loops part by ~1e-2 N; that
    case is compared QP by QP above.)"""
    _need(solver)
    sc = load(DATA / "short.toml")
    ref = simulate(sc, ProbabilisticNMPC(sc, obstacles=obstacles), seed=7, T_sim=3.0,
                   progress=False)
    got = simulate(sc, ProbabilisticNMPC(sc, obstacles=obstacles, backend=solver), seed=7,
                   T_sim=3.0, progress=False)
    assert np.max(np.abs(got.F - ref.F)) <= 1e-4
    assert np.max(np.abs(got.x - ref.x)) <= 1e-5
    assert list(got.status) == list(ref.status)


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_and_limit_statuses(solver):
    """An empty thrust box -> "infeasible" (plan cleared, value +inf), the same solver recovers;
    an iteration limit -> "user_limit" (not ok, the controller falls back)."""
    _need(solver)
    _, ctrl = _primed(solver)
    backend, sub = QPSolverBackend(solver), ctrl.sub
    first = backend.solve(sub)
    assert first.ok and first.status == "optimal" and first.solver_status
    # the thrust rows (box and trust region) in deviations
    bound = {k: sub.par[k].value.copy() for k in ("u_hi", "u_lo")}
    for k in bound:
        sub.par[k].value = -np.ones_like(bound[k])
    out = backend.solve(sub)
    assert out.status == "infeasible" and not out.ok and out.U is None
    assert sub.U.value is None and sub.problem.value == np.inf
    for k, v in bound.items():
        sub.par[k].value = v
    again = backend.solve(sub)
    assert again.ok and np.max(np.abs(again.U - first.U)) <= 1e-6
    assert backend.fast.n_rebuilds == 0
    limit = {"osqp": {"max_iter": 2}, "piqp": {"max_iter": 2}, "daqp": {"iter_limit": 1}}[solver]
    out = QPSolverBackend(solver, limit).solve(sub)
    assert out.status == "user_limit" and not out.ok and out.iterations <= 2


@pytest.mark.parametrize("solver", SOLVERS)
def test_second_order_cone_is_refused(solver):
    """The terminal set is a second-order cone, not a QP: refused with a ValueError naming the
    cones and the backends that take them."""
    _need(solver)
    sc = load(DATA / "short.toml")
    ctrl = ProbabilisticNMPC(sc, terminal_set=True, backend=solver)
    with pytest.raises(ValueError, match="QPs only.*second-order.*'clarabel'"):
        ctrl.step(np.asarray(sc.x0, float), P_HAT, D_HAT, 0.0)


def test_daqp_refuses_large_dense_problems():
    _need("daqp")
    _, ctrl = _primed("clarabel")
    with pytest.raises(ValueError, match="max_variables"):
        QPSolverBackend("daqp", {"max_variables": 10}).solve(ctrl.sub)


@pytest.mark.parametrize("solver", SOLVERS)
def test_unknown_setting_is_refused(solver):
    """A setting the solver does not know is bad input (ValueError), not a silent fallback."""
    _need(solver)
    _, ctrl = _primed("clarabel")
    with pytest.raises(ValueError, match="no_such_setting"):
        QPSolverBackend(solver, {"no_such_setting": 1.0}).solve(ctrl.sub)


def test_piqp_kkt_solver_by_name():
    """PIQP's KKT solver is set by its name (default the condensed one); another name is
    taken, an unknown one refused, and both give the same QP solution."""
    _need("piqp")
    _, ctrl = _primed("clarabel")
    assert qpsolvers.PIQPPath.DEFAULTS["kkt_solver"] == "sparse_ldlt_cond"
    cond = QPSolverBackend("piqp").solve(ctrl.sub)
    plain = QPSolverBackend("piqp", {"kkt_solver": "sparse_ldlt"}).solve(ctrl.sub)
    assert cond.ok and plain.ok and np.max(np.abs(cond.U - plain.U)) <= 1e-7
    with pytest.raises(ValueError, match="kkt_solver must be one of"):
        QPSolverBackend("piqp", {"kkt_solver": "sparse_qr"}).solve(ctrl.sub)


def test_registry_and_bad_names():
    assert list(BACKENDS)[:2] == ["clarabel", "cvxpy"]  # Clarabel stays the default
    for name in qpsolvers.AVAILABLE:
        assert isinstance(make_backend(name), QPSolverBackend)
        assert make_backend(name, {"max_iter": 5}).settings == {"max_iter": 5}
    with pytest.raises(ValueError, match="solver must be one of"):
        QPSolverBackend("gurobi")
    with pytest.raises(ValueError, match="backend must be one of"):
        make_backend("gurobi")
    for name, why in MISSING.items():  # known but not installed here: a clear message
        with pytest.raises(ValueError, match="not available"):
            make_backend(name)
        assert "pmpc-edu[qp]" in why


def test_backend_option_on_the_commands(tmp_path):
    """--backend on simulate, reproduce, montecarlo and bench; montecarlo records it."""
    import json

    from pmpc_edu import cli

    _need("piqp")
    parser = cli.build_parser()
    for cmd in (["simulate", "--json", "x"], ["reproduce", "--out", "x"],
                ["montecarlo", "--scenario", "s", "--runs", "1", "--json", "x"], ["bench"]):
        args = parser.parse_args([*cmd, "--backend", "piqp"])
        dest = {"bench": "backends", "montecarlo": "qp_backend"}.get(cmd[0], "backend")
        assert getattr(args, dest) == "piqp"
    out = tmp_path / "mc.json"
    assert cli.main(["montecarlo", "--scenario", str(DATA / "short.toml"), "--runs", "1",
                     "--tightening", "cantelli", "--jobs", "1", "--T-sim", "0.5", "--json",
                     str(out), "--no-progress", "--backend", "piqp"]) == 0
    mc = json.loads(out.read_text())
    assert mc["meta"]["qp_backend"] == "piqp" and mc["combinations"][0]["failures"] == []
    assert mc["combinations"][0]["completed"] == 1
