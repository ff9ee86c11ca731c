"""The fast path (persistent Clarabel through cvxpy's parameter-to-data map) against the cvxpy
path: same data, same solutions on closed loops, fixed pattern, same statuses (issue 8)."""

from pathlib import Path
from types import SimpleNamespace

import cvxpy as cp
import numpy as np
import pytest
import scipy.sparse as sp
from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import CLARABEL
from cvxpy.reductions.solvers.solver_inverse_data import SolverInverseData

from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.mpc.backends import ClarabelBackend, CvxpyBackend, QPBackend
from pmpc_edu.mpc.fastpath import ClarabelFastPath
from pmpc_edu.scenarios import load
from pmpc_edu.simulate import simulate

DATA = Path(__file__).parent / "data" / "scenarios"
P_HAT = np.diag([0.05**2, 0.05**2, np.deg2rad(0.5) ** 2, 0.01**2, 0.01**2, np.deg2rad(0.2) ** 2])
D_HAT = -7.5 * np.ones(4)
TOL = 1e-6


def _controller(name, obstacles="penalty", **kw):
    sc = load(DATA / f"{name}.toml")
    # fast=False: the controller's backend is then the plain cvxpy path to compare against
    return sc, ProbabilisticNMPC(sc, obstacles=obstacles, fast=False, **kw)


def _fast(ctrl, verify=1):
    """A fast path over the controller's subproblem with its solver options."""
    return ClarabelFastPath(ctrl.sub.problem, ctrl.sub.variables(), ctrl.solver_options,
                            verify=verify)


def _cvxpy(ctrl):
    """The cvxpy-path solve of the controller's subproblem: (ok, status)."""
    out = CvxpyBackend(ctrl.solver_options).solve(ctrl.sub)
    return out.ok, out.status


class _Both(QPBackend):
    """Solve every QP with the cvxpy backend, then with the persistent Clarabel backend (both
    with ``ctrl``'s solver options), and log both answers (plans, slacks, values)."""

    def __init__(self, ctrl, verify):
        super().__init__()
        self.cvxpy = CvxpyBackend(ctrl.solver_options)
        self.clarabel = ClarabelBackend(ctrl.solver_options, verify=verify)
        self.log = []

    def solve(self, subproblem):
        watched = subproblem.variables()
        ref_out = self.cvxpy.solve(subproblem)
        ref = [np.array(v.value) for v in watched] + [subproblem.problem.value]
        out = self.clarabel.solve(subproblem)
        got = [np.array(v.value) for v in watched] + [subproblem.problem.value]
        self.log.append((ref_out.ok, ref_out.status, out.ok, out.status, ref, got))
        return out


def _primed(name="short", obstacles="halfplane", **kw):
    """A controller whose parameters hold the values of one real step."""
    sc, ctrl = _controller(name, obstacles, **kw)
    ctrl.step(np.asarray(sc.x0, float), P_HAT, D_HAT, 0.0)
    return sc, ctrl


def _close(a, b, tol=TOL):
    return np.max(np.abs(a - b)) <= tol * max(1.0, np.max(np.abs(b)))


@pytest.mark.parametrize(
    "name, obstacles, kw",
    [("short", "penalty", {}), ("short", "halfplane", {}), ("short_channel", "penalty", {}),
     ("short", "chance", {}), ("short", "penalty", {"terminal_set": True})],
)
def test_closed_loop_matches_cvxpy_path(name, obstacles, kw):
    """Every SQP iteration of a 50-step noisy closed loop is solved by both paths on the same
    parameter values; plans, states, slacks and optimal values agree to solver tolerance and
    the persistent solver is never rebuilt (fixed sparsity pattern). The QPs are solved with
    cvxpy's auxiliary variables eliminated (the default); a program with cones as cvxpy
    compiled it."""
    sc, ref_ctrl = _controller(name, obstacles, **kw)
    both = _Both(ref_ctrl, verify=3)
    ctrl = ProbabilisticNMPC(sc, obstacles=obstacles, backend=both, **kw)
    sub, log = ctrl.sub, both.log
    res = simulate(sc, ctrl, seed=7, T_sim=5.0)
    assert len(res.t) == 51 and len(log) >= 50
    # On the QP cases both paths agree on every solve. With second-order cones (the chance
    # margin's geometry, the terminal set) Clarabel's "inaccurate" verdict can differ between
    # the persistent solver (no presolve, explicit zeros kept, retried from scratch once) and
    # cvxpy's fresh solver; such a pair is allowed only as {optimal, optimal_inaccurate}, in at
    # most 5 % of the solves, and wherever both are optimal the solutions must agree.
    hard = bool(kw) or obstacles == "chance"
    mismatched = 0
    for ok_ref, st_ref, ok, st, ref, got in log:
        if (ok, st) != (ok_ref, st_ref):
            assert hard and {st, st_ref} == {"optimal", "optimal_inaccurate"}, (st, st_ref)
            mismatched += 1
            continue
        for a, b in zip(got, ref, strict=True):
            assert _close(a, b), (a, b)
    assert mismatched <= 0.05 * len(log)
    fast = both.clarabel.fast
    assert fast.n_rebuilds == 0 and fast.n_solves == len(log)
    if name == "short" and obstacles == "halfplane":
        assert sub.slack is not None
    if name == "short_channel":
        assert sub.state_slack is not None


def test_data_equal_cvxpy_problem_data():
    """The map's (P, q, A, b) equal cvxpy's own Clarabel data (get_problem_data) after the
    parameters change, with a fixed pattern that keeps explicit zeros."""
    sc, ctrl = _primed()
    fast = _fast(ctrl)
    first = fast.data()
    rng = np.random.default_rng(3)
    ctrl.step(np.asarray(sc.x0, float) + rng.normal(0, 0.3, 6), P_HAT, D_HAT, 1.0)
    ctrl.sub.par["n_x"].value = np.zeros_like(ctrl.sub.par["n_x"].value)  # zeros stay entries
    mine = fast.data()
    ref, _, _ = ctrl.sub.problem.get_problem_data(cp.CLARABEL)
    P_ref = sp.triu(ref["P"]).toarray()
    np.testing.assert_allclose(mine["P"].toarray(), P_ref, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(mine["A"].toarray(), ref["A"].toarray(), rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(mine["q"], ref["c"], rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(mine["b"], ref["b"], rtol=1e-13, atol=1e-12)
    for key in ("P", "A"):
        np.testing.assert_array_equal(mine[key].indices, first[key].indices)
        np.testing.assert_array_equal(mine[key].indptr, first[key].indptr)
    assert np.sum(mine["A"].data == 0.0) > 0  # explicit zeros kept in the pattern
    assert not np.allclose(mine["A"].data, first["A"].data)  # the values did change
    fast.check_data()  # and cvxpy's apply_parameters(keep_zeros=True) agrees


def test_objective_value_and_variables_written():
    _, ctrl = _primed()
    sub = ctrl.sub
    sub.problem.solve(solver=cp.CLARABEL)
    U_ref, value_ref = np.array(sub.U.value), sub.problem.value
    sub.U_dev.value = None  # the variable (sub.U is the nominal plus it)
    fast = ClarabelFastPath(sub.problem, [sub.U_dev])
    status, t = fast.solve()
    assert status == "optimal" and sub.problem.status == "optimal" and t > 0
    assert _close(sub.U.value, U_ref)
    assert abs(sub.problem.value - value_ref) <= 1e-7 * max(1.0, abs(value_ref))
    assert fast.value == sub.problem.value
    assert set(fast.timings) == {"data", "update", "solve", "unpack", "solver", "solve_cpu"}


def test_infeasible_maps_like_cvxpy():
    """An empty thrust box (u_bound < 0): both paths say "infeasible" and clear the plan."""
    _, ctrl = _primed()
    fast = _fast(ctrl)
    for name in ("u_hi", "u_lo"):  # the thrust rows (box and trust region) in deviations
        ctrl.sub.par[name].value = -np.ones_like(ctrl.sub.par[name].value)
    ok_ref, st_ref = _cvxpy(ctrl)
    status, _ = fast.solve()
    assert st_ref == "infeasible" and status == st_ref and not ok_ref
    assert ctrl.sub.U.value is None and ctrl.sub.problem.status == "infeasible"
    assert ctrl.sub.problem.value == np.inf
    for name in ("u_hi", "u_lo"):
        ctrl.sub.par[name].value = 30.0 * np.ones_like(ctrl.sub.par[name].value)
    assert fast.solve()[0] == "optimal" and fast.n_rebuilds == 0  # the same solver recovers


@pytest.mark.filterwarnings("ignore:Solution may be inaccurate")
def test_iteration_limit_maps_like_cvxpy():
    _, ctrl = _primed(solver_options={"max_iter": 2})
    fast = _fast(ctrl)
    ok_ref, st_ref = _cvxpy(ctrl)
    U_ref = np.array(ctrl.sub.U.value)
    status, _ = fast.solve()
    assert st_ref == "user_limit" and status == st_ref and not ok_ref
    assert fast.result.iterations == 2
    assert _close(ctrl.sub.U.value, U_ref)  # user_limit still carries the iterate


@pytest.mark.parametrize("accept_unknown", [False, True])
def test_status_table_is_cvxpys(accept_unknown):
    """Every Clarabel status maps to what cvxpy's CLARABEL.invert reports (also with cvxpy's
    ``accept_unknown`` option, which turns InsufficientProgress into optimal_inaccurate)."""
    _, ctrl = _primed()
    opts = {"accept_unknown": True} if accept_unknown else {}
    fast = ClarabelFastPath(ctrl.sub.problem, [ctrl.sub.U_dev], opts)
    inv = {CLARABEL.VAR_ID: 0, CLARABEL.DIMS: SimpleNamespace(zero=0), CLARABEL.EQ_CONSTR: [],
           CLARABEL.NEQ_CONSTR: [], "offset": 0.0}
    inv = SolverInverseData(inv, CLARABEL(), opts)
    for name in sorted(CLARABEL.STATUS_MAP) + ["SomethingNew"]:
        res = SimpleNamespace(status=name, x=[0.0], z=[], s=[], obj_val=0.0, solve_time=0.0,
                              iterations=0)
        assert fast._status(res) == CLARABEL().invert(res, inv).status, name
    assert (fast._status(SimpleNamespace(status="InsufficientProgress", x=[0.0], z=[]))
            == ("optimal_inaccurate" if accept_unknown else "solver_error"))


def test_solver_error_is_reported_as_the_controller_does():
    _, ctrl = _primed()
    backend = ClarabelBackend(ctrl.solver_options)
    fast = backend.bind(ctrl.sub)
    fast.solve()
    U_before = np.array(ctrl.sub.U.value)
    bad = SimpleNamespace(status="NumericalError", x=None, z=None, obj_val=np.nan,
                          solve_time=0.0, iterations=0)
    broken = SimpleNamespace(update=lambda **data: None, solve=lambda: bad)
    fast._solver = broken

    def new_broken_solver(*args):  # the retry from scratch fails the same way
        fast._solver = broken

    fast._new_solver = new_broken_solver
    out = backend.solve(ctrl.sub)
    assert not out.ok and out.status.startswith("SolverError: Solver 'CLARABEL' failed")
    assert out.solve_time == 0.0 and out.solver_status == "NumericalError"
    assert fast.n_retries == 1
    np.testing.assert_array_equal(ctrl.sub.U.value, U_before)  # left as it was, as cvxpy does


def test_any_solver_exception_becomes_a_failed_solution():
    """An exception other than cvxpy's SolverError is recorded in the status, not raised."""
    _, ctrl = _primed()
    backend = ClarabelBackend(ctrl.solver_options)
    fast = backend.bind(ctrl.sub)

    def boom():
        raise MemoryError("out of memory in the factorisation")

    fast.solve = boom
    out = backend.solve(ctrl.sub)
    assert not out.ok and out.status == "MemoryError: out of memory in the factorisation"
    assert out.U is None and np.isnan(out.value)


def test_inaccurate_update_is_retried_from_scratch():
    """A persistent solver that ends 'inaccurate' is rebuilt once and re-solved (counted)."""
    _, ctrl = _primed()
    fast = _fast(ctrl)
    fast.solve()
    U_ref = np.array(ctrl.sub.U.value)
    bad = SimpleNamespace(status="AlmostSolved", x=None, z=None, obj_val=np.nan,
                          solve_time=0.0, iterations=0)
    fast._solver = SimpleNamespace(update=lambda **data: None, solve=lambda: bad)
    assert fast.solve()[0] == "optimal" and fast.n_retries == 1
    assert _close(ctrl.sub.U.value, U_ref)


def test_recompilation_rebuilds_once():
    _, ctrl = _primed()
    fast = _fast(ctrl)
    fast.solve()
    U_ref = np.array(ctrl.sub.U.value)
    ctrl.sub.problem.get_problem_data(cp.CLARABEL, ignore_dpp=True)  # drops cvxpy's cache
    assert fast.solve()[0] == "optimal" and fast.n_rebuilds == 1
    assert _close(ctrl.sub.U.value, U_ref)
    fast.solve()
    assert fast.n_rebuilds == 1


def test_lazy_compile_before_parameters_have_values():
    sc, _ = _controller("short")
    ctrl = ProbabilisticNMPC(sc, fast=True)  # parameters still empty: compile deferred
    assert ctrl.backend.fast is None
    r = ctrl.step(np.asarray(sc.x0, float), P_HAT, D_HAT, 0.0)
    _, ref_ctrl = _controller("short")
    r_ref = ref_ctrl.step(np.asarray(sc.x0, float), P_HAT, D_HAT, 0.0)
    assert r.status == r_ref.status and r.iterations == r_ref.iterations
    assert _close(r.U, r_ref.U) and abs(r.cost - r_ref.cost) <= 1e-7 * max(1, abs(r_ref.cost))


def test_bad_input_raises():
    _, ctrl = _primed()
    sub = ctrl.sub
    with pytest.raises(ValueError, match="problem"):
        ClarabelFastPath("not a problem", None)
    with pytest.raises(ValueError, match="variables"):
        ClarabelFastPath(sub.problem, [cp.Variable(3)])
    with pytest.raises(ValueError, match="presolve_enable"):
        ClarabelFastPath(sub.problem, [sub.U_dev], {"presolve_enable": True}).solve()
    with pytest.raises(ValueError, match="verify"):
        ClarabelFastPath(sub.problem, [sub.U_dev], verify=-1)
    with pytest.raises(ValueError, match="constraints"):
        ClarabelFastPath(sub.problem, [sub.U_dev], constraints=[sub.U_dev >= 0])
    a = cp.Parameter(nonneg=True)
    x = cp.Variable()
    with pytest.raises(ValueError, match="DPP"):
        ClarabelFastPath(cp.Problem(cp.Minimize(a * a * x), [x >= 0]), [x])


# ---------------------------------------------------------------- pmpc-edu bench
def test_bench_layout_and_cli(tmp_path, capsys):
    import argparse
    import json

    from pmpc_edu import bench

    out = tmp_path / "bench.json"
    res = bench.run_bench("3", steps=2, json_out=out, scenario=str(DATA / "short.toml"),
                          casadi=False)
    assert json.loads(out.read_text()) == json.loads(json.dumps(res))
    assert res["reproduce_wall_s"] is None and set(res) == {"horizons", "reproduce_wall_s", "meta"}
    r = res["horizons"]["3"]
    for key in ("fast_iter_ms", "fast_step_ms", "cvxpy_iter_ms", "clarabel_floor_ms"):
        assert set(r[key]) >= {"median", "p90"} and r[key]["median"] > 0
    assert r["clarabel_floor_ms"]["median"] <= r["fast_iter_ms"]["median"]
    assert r["casadi_ipopt_ms"] is None and r["casadi_fatrop_ms"] is None and r["skipped"]
    assert r["status_agree"] and r["n_rebuilds"] == 0 and r["max_abs_dU_fast_vs_cvxpy"] <= 1e-6
    assert r["sqp_iterations"]["converged"]["max"] >= 1
    assert r["gap_to_ipopt"]["rti"]["median"] is None  # no IPOPT, no gap (never faked)
    assert "| N = 3 |" in bench.format_table(res)
    from pmpc_edu.mpc.backends import MISSING

    assert set(r["backends"]) == set(bench.default_backends()) and "clarabel" in r["backends"]
    for name, entry in r["backends"].items():  # no CasADi: no gap, no ratios (never faked)
        assert set(entry) == {"qp_ms", "rti_step_ms", "converged_step_ms", "iterations",
                              "qp_cpu_ms", "rti_step_cpu_ms", "converged_step_cpu_ms"}, name
        assert 0 < entry["qp_ms"] < entry["rti_step_ms"] and entry["iterations"] >= 1
        assert f"| {name}: qp_ms |" in bench.format_table(res)
    for name in MISSING:
        assert f"backend {name}" in r["skipped"]

    steps = bench.time_steps(3, steps=2, scenario=str(DATA / "short.toml"))
    assert set(steps) == {"wall_ms", "cpu_ms"} and steps["wall_ms"]["median"] > 0

    parser = argparse.ArgumentParser()
    bench.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["bench", "--horizons", "3", "--steps", "2", "--no-casadi",
                              "--no-reproduce", "--scenario", str(DATA / "short.toml"),
                              "--json", str(out)])
    assert args.func(args) == 0
    assert "| N = 3 |" in capsys.readouterr().out
    assert json.loads(out.read_text())["meta"]["steps"] == 2
    assert res["meta"]["kernels"] == "numpy"


def test_bench_with_the_compiled_kernels_records_them():
    pytest.importorskip("numba")
    from pmpc_edu import bench

    res = bench.run_bench("3", steps=2, scenario=str(DATA / "short.toml"), casadi=False,
                          backends="clarabel", kernels="numba")
    assert res["meta"]["kernels"] == "numba"
    entry = res["horizons"]["3"]["backends"]["clarabel"]
    assert 0 < entry["qp_ms"] < entry["rti_step_ms"]


def test_bench_backend_ratios_with_casadi():
    """With CasADi: per backend the gap to IPOPT (cost and max |dU|) and the two ratios, each
    the quotient of the medians it names."""
    pytest.importorskip("casadi")
    from pmpc_edu import bench

    res = bench.run_bench("3", steps=2, scenario=str(DATA / "short.toml"),
                          backends="clarabel")
    r = res["horizons"]["3"]
    entry = r["backends"]["clarabel"]
    if r["casadi_fatrop_ms"] is not None:
        assert entry["fatrop_ratio"] == entry["rti_step_ms"] / r["casadi_fatrop_ms"]["median"]
        assert entry["fatrop_ratio_cpu"] == (entry["rti_step_cpu_ms"]
                                             / r["casadi_fatrop_cpu_ms"]["median"])
    else:
        assert "fatrop_ratio" not in entry and "fatrop_ratio_cpu" not in entry
    assert r["casadi_ipopt_ms"] is not None
    assert entry["ipopt_ratio"] == entry["converged_step_ms"] / r["casadi_ipopt_ms"]["median"]
    gap = entry["gap_to_ipopt"]
    assert abs(gap["cost"]["median"]) <= 1e-6 and gap["max_abs_dU"]["max"] <= 1e-3
    assert res["meta"]["backends"] == ["clarabel"]
    with pytest.raises(ValueError, match="backends"):
        bench.parse_backends("clarabel,gurobi")


@pytest.mark.parametrize("bad", ["", "20,x", "1", [20, 0]])
def test_bench_rejects_bad_horizons(bad):
    from pmpc_edu import bench

    with pytest.raises(ValueError, match="horizons"):
        bench.parse_horizons(bad)
    with pytest.raises(ValueError, match="steps"):
        bench.run_bench((3,), steps=1)
