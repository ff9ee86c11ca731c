"""``pmpc-edu bench``: timing of the SQP-MPC per SQP iteration and per control step (issue 8).

For each horizon N (the ``paper`` scenario with ``mpc.N = N``) three measurements are made
(like for like, each mode labelled):

1. **paired iterations** - a noisy closed loop of the controller as configured (the paper's
   SQP setting, ``max_iter`` and ``tol`` of the scenario, obstacles ``penalty``): every SQP
   iteration is solved by the cvxpy path *and* by the fast path on identical parameter values
   (alternating which goes first), giving ``cvxpy_iter_ms``, ``fast_iter_ms`` (wall time of the
   solve call: parameters -> data -> Clarabel -> variables) and ``clarabel_floor_ms`` (the
   persistent solver's ``solve()`` alone), and the largest difference of the two plans;
2. **control steps** - the same loop with one path only: ``fast_step_ms``, ``cvxpy_step_ms``
   (wall time of ``ProbabilisticNMPC.step``: linearisation, covariance, margins and solves);
3. **deterministic NLP** - obstacle-free, no tightening (the NLP of :mod:`pmpc_edu.nlp`), and
   so no covariance propagated either (:data:`DETERMINISTIC`: CasADi's NLP has none to
   compute; the estimator and the disturbance observer stay): along
   a closed loop of the converged SQP (``tol=1e-6``), the same (x_hat, F_prev, d_hat, t) are
   given to an RTI controller (one SQP iteration), to CasADi+IPOPT and to CasADi+fatrop
   (warm-started from their shifted previous solution; wall time around ``solve``). The gaps
   are ``(J_sqp - J_ipopt) / max(1, |J_ipopt|)`` of the discrete NLP cost.

4. **per backend** (``"backends"``: Clarabel and each installed QP solver) - at the states of
   the two loops above, a controller per backend is given the same (x_hat, P_hat, d_hat, t),
   warm-started from its own previous plan: ``qp_ms`` (wall time of the backend's solve call)
   and ``rti_step_ms`` on the full probabilistic paper problem with one SQP iteration a step;
   ``converged_step_ms``, ``iterations`` (SQP iterations per step, median) and
   ``gap_to_ipopt`` (cost gap and the plan's ``max |dU|`` against IPOPT's) on the deterministic
   NLP; ``fatrop_ratio`` = rti_step_ms / casadi_fatrop_ms and ``ipopt_ratio`` =
   converged_step_ms / casadi_ipopt_ms (medians), and each in process CPU time as well
   (``*_cpu_ms``, ``*_ratio_cpu``: robust to other load on the machine). A backend that is
   not installed, or refuses the problem, has no entry (the reason is in ``skipped``); a ratio
   whose CasADi solver is missing is absent.

The first control step (compilation, first factorisation) is left out of every statistic.
Times are wall-clock on this machine; see ``benchmarks/README.md``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time

import numpy as np

from .compiled import KERNELS, kernel_set
from .controller import ProbabilisticNMPC
from .metrics import timing_summary
from .mpc.backends import (
    BACKENDS,
    MISSING,
    ClarabelBackend,
    CvxpyBackend,
    QPBackend,
    QPSolution,
    make_backend,
)
from .mpc.formulation import Formulation
from .outputs import check_output_file, write_text_atomic
from .scenarios import load
from .simulate import package_versions, simulate
from .tightening import NoTightening
from .validation import check_int, check_limited, check_seed, limit

#: The deterministic NLP's formulation (item 3): no tightening and no covariance terms (nothing
#: would use them), with the estimate and the disturbance observer of the probabilistic one.
DETERMINISTIC = Formulation(tightening=NoTightening(), covariance=False)

__all__ = ["run_bench", "time_steps", "RecordingController", "TimedBackend", "add_parser",
           "run_cli", "format_table", "parse_horizons", "parse_backends", "default_backends"]

_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
LABELS = {
    "fast_iter_ms": "per SQP iteration, fast path (persistent Clarabel), paper SQP setting",
    "cvxpy_iter_ms": "per SQP iteration, cvxpy problem.solve(CLARABEL), same data",
    "clarabel_floor_ms": "per SQP iteration, Clarabel solve() alone on the same data (floor)",
    "*_cpu_ms": "the same measurement in process CPU time (robust to other load)",
    "fast_step_ms": "per control step, fast path, paper SQP setting (max_iter, tol of scenario)",
    "cvxpy_step_ms": "per control step, cvxpy path, paper SQP setting",
    "rti_step_ms": "per control step, RTI (1 SQP iteration), fast path, deterministic NLP",
    "converged_step_ms": "per control step, converged SQP (tol 1e-6), fast path, deterministic",
    "casadi_ipopt_ms": "per control step, CasADi+IPOPT converged (tol 1e-10), deterministic",
    "casadi_fatrop_ms": "per control step, CasADi+fatrop converged, deterministic",
    "sqp_iterations": "SQP iterations per step {mean, max}: paper setting and converged",
    "gap_to_ipopt": "(J - J_ipopt)/max(1,|J_ipopt|) {median, max}: converged SQP and RTI; "
                    "max_abs_dU: the plan's max |U - U_ipopt| [N] {median, max}",
    "backends.*.qp_ms": "median wall time of one QP solve call, RTI loop of the paper problem",
    "backends.*.rti_step_ms": "median control step, RTI (1 SQP iteration), full probabilistic "
                              "paper problem",
    "backends.*.converged_step_ms": "median control step, converged SQP (tol 1e-6), "
                                    "deterministic NLP (same states as IPOPT)",
    "backends.*.iterations": "median SQP iterations per converged step",
    "backends.*.gap_to_ipopt": "{cost: (J - J_ipopt)/max(1,|J_ipopt|), max_abs_dU: max |U - "
                               "U_ipopt| [N]} each {median, max} over the states",
    "backends.*.fatrop_ratio": "rti_step_ms / casadi_fatrop_ms (medians)",
    "backends.*.ipopt_ratio": "converged_step_ms / casadi_ipopt_ms (medians)",
    "backends.*.*_cpu_ms / *_ratio_cpu": "the same in process CPU time (robust to other load)",
}


def parse_horizons(text) -> tuple[int, ...]:
    """``"20,40,60"`` (or a sequence of ints) -> (20, 40, 60); each N an integer in
    [2, ``LIMITS["N"]``]."""
    top = limit("N")
    msg = f"horizons must be integers in [2, {top}], e.g. 20,40,60; got {text!r}"
    items = text.split(",") if isinstance(text, str) else list(text)
    try:
        out = tuple(check_int("horizons", int(s.strip()) if isinstance(s, str) else s, 2, top)
                    for s in items if str(s).strip())
    except ValueError:
        raise ValueError(msg) from None
    if not out:
        raise ValueError(msg)
    return out


def _scenario(name, N, **mpc):
    sc = load(name)
    return sc.replace(mpc=dataclasses.replace(sc.mpc, N=N, **mpc))


def _median_ms(seconds) -> float:
    return timing_summary(seconds)["median"]


def default_backends() -> tuple[str, ...]:
    """Clarabel and every installed persistent QP solver (not the plain cvxpy path)."""
    return tuple(b for b in BACKENDS if b != "cvxpy")


def parse_backends(text) -> tuple[str, ...]:
    """``"clarabel,osqp"`` (or a sequence) -> names; each must be a known backend."""
    items = text.split(",") if isinstance(text, str) else list(text)
    out = tuple(str(s).strip() for s in items if str(s).strip())
    known = set(BACKENDS) | set(MISSING)
    bad = [b for b in out if b not in known]
    if not out or bad:
        raise ValueError(f"backends must be names from {sorted(known)}, got {text!r}")
    return out


class TimedBackend(QPBackend):
    """Delegates to ``inner`` and records the wall and process-CPU time [s] of every call."""

    def __init__(self, inner: QPBackend):
        super().__init__(None)
        self.inner, self.name, self.wall, self.cpu = inner, inner.name, [], []

    def solve(self, subproblem) -> QPSolution:
        tic, cpu = time.perf_counter(), time.process_time()
        out = self.inner.solve(subproblem)
        self.wall.append(time.perf_counter() - tic)
        self.cpu.append(time.process_time() - cpu)
        return out


class _Followers:
    """One controller per backend, each stepped at the states a driving closed loop meets
    (same estimate, same F_prev, its own previous plan as warm start); a backend that refuses
    the problem (ValueError) is dropped with its message in ``skipped``."""

    def __init__(self, make, names):
        self.ctrls, self.skipped = {}, {}
        for name in names:
            if name in MISSING:
                self.skipped[name] = MISSING[name]
                continue
            self.ctrls[name] = make(TimedBackend(make_backend(name)))
        self.rec = {n: {"wall": [], "cpu": [], "it": [], "U": []} for n in self.ctrls}

    def step(self, F_prev, x_hat, P_hat, d_hat, t) -> None:
        for name, ctrl in list(self.ctrls.items()):
            ctrl.reset(F_prev=F_prev, plan=ctrl.U_prev, duals=ctrl.duals_prev)
            cpu = time.process_time()
            try:
                r = ctrl.step(x_hat, P_hat, d_hat, t)
            except ValueError as exc:  # the backend refuses this problem: no numbers for it
                self.skipped[name] = str(exc)
                del self.ctrls[name], self.rec[name]
                continue
            rec = self.rec[name]
            rec["cpu"].append(time.process_time() - cpu)
            rec["wall"].append(r.wall_time)
            rec["it"].append(r.iterations)
            rec["U"].append(r.U)

    def qp_wall(self, name) -> list:
        return self.ctrls[name].backend.wall

    def qp_cpu(self, name) -> list:
        return self.ctrls[name].backend.cpu


class _RTIDriver(ProbabilisticNMPC):
    """The paper problem with one SQP iteration a step (Clarabel), driving the followers."""

    def __init__(self, sc, names, kernels="numpy"):
        super().__init__(sc, max_iter=1, kernels=kernels)
        self.followers = _Followers(
            lambda backend: ProbabilisticNMPC(sc, max_iter=1, backend=backend, kernels=kernels),
            names)
        self.qp_marks: list[dict] = []

    def step(self, x_hat, P_hat=None, d_hat=None, t=0.0):
        self.qp_marks.append({n: len(self.followers.qp_wall(n)) for n in self.followers.ctrls})
        self.followers.step(self.F_prev.copy(), x_hat, P_hat, d_hat, t)
        return super().step(x_hat, P_hat, d_hat, t)


def _rti_backends(sc, steps, seed, names, kernels="numpy") -> tuple[dict, dict]:
    """Per backend: qp_ms and rti_step_ms on the full probabilistic problem (item 4)."""
    drv = _RTIDriver(sc, names, kernels)
    simulate(sc, drv, seed, T_sim=(steps + 1) * sc.mpc.Ts, progress=False)
    out = {}
    for name in drv.followers.ctrls:
        first = drv.qp_marks[1][name] if len(drv.qp_marks) > 1 else 0  # first step excluded
        rec = drv.followers.rec[name]
        out[name] = {"qp_ms": _median_ms(drv.followers.qp_wall(name)[first:]),
                     "rti_step_ms": _median_ms(rec["wall"][1:]),
                     "qp_cpu_ms": _median_ms(drv.followers.qp_cpu(name)[first:]),
                     "rti_step_cpu_ms": _median_ms(rec["cpu"][1:])}
    return out, drv.followers.skipped


class _AlternatingPair(QPBackend):
    """Solve every QP with the cvxpy backend and the persistent Clarabel backend on the same
    parameter values, alternating which goes first; record wall and CPU times."""

    name = "alternating"

    def __init__(self):
        super().__init__(None)
        self.cvxpy, self.fast = CvxpyBackend(), ClarabelBackend()
        self.rec = {k: [] for k in ("cvxpy", "fast", "cvxpy_cpu", "fast_cpu", "floor",
                                    "floor_cpu", "diff", "agree")}

    def solve(self, subproblem) -> QPSolution:
        rec = self.rec
        self.fast.bind(subproblem).measure_cpu = True
        order = [("cvxpy", self.cvxpy), ("fast", self.fast)]
        order = order if len(rec["fast"]) % 2 else order[::-1]
        out = {}
        for key, backend in order:
            t0, c0 = time.perf_counter(), time.process_time()
            out[key] = backend.solve(subproblem)
            rec[key].append(time.perf_counter() - t0)
            rec[key + "_cpu"].append(time.process_time() - c0)
        rec["floor"].append(self.fast.fast.timings["solve"])
        rec["floor_cpu"].append(self.fast.fast.timings["solve_cpu"])
        U_fast, U_cvx = out["fast"].U, out["cvxpy"].U
        both_ok = U_fast is not None and U_cvx is not None
        rec["diff"].append(float(np.max(np.abs(U_fast - U_cvx))) if both_ok else 0.0)
        rec["agree"].append((out["cvxpy"].ok, out["cvxpy"].status)
                            == (out["fast"].ok, out["fast"].status))
        return out[order[-1][0]]


def _paired_iterations(sc, steps, seed, kernels="numpy") -> dict:
    """Closed loop in which every SQP iteration is solved by both backends (item 1)."""
    pair = _AlternatingPair()
    ctrl = ProbabilisticNMPC(sc, backend=pair, kernels=kernels)
    res = simulate(sc, ctrl, seed, T_sim=(steps + 1) * sc.mpc.Ts, progress=False)
    skip = int(res.iterations[0])  # the first step compiles and verifies
    rec = pair.rec
    return {
        "fast_iter_ms": timing_summary(rec["fast"][skip:]),
        "cvxpy_iter_ms": timing_summary(rec["cvxpy"][skip:]),
        "clarabel_floor_ms": timing_summary(rec["floor"][skip:]),
        "fast_iter_cpu_ms": timing_summary(rec["fast_cpu"][skip:]),
        "cvxpy_iter_cpu_ms": timing_summary(rec["cvxpy_cpu"][skip:]),
        "clarabel_floor_cpu_ms": timing_summary(rec["floor_cpu"][skip:]),
        "max_abs_dU_fast_vs_cvxpy": float(max(rec["diff"], default=0.0)),
        "status_agree": bool(all(rec["agree"])),
        "n_rebuilds": pair.fast.fast.n_rebuilds,
        "paper_iterations": res.iterations[1:],
    }


class RecordingController(ProbabilisticNMPC):
    """The controller, keeping every :class:`StepResult` (``results``) and the process CPU
    time of every step (``cpu``, seconds): how benchmarks observe a closed loop."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.results: list = []
        self.cpu: list[float] = []

    def step(self, *args, **kwargs):
        c0 = time.process_time()
        out = super().step(*args, **kwargs)
        self.cpu.append(time.process_time() - c0)
        self.results.append(out)
        return out


def _step_times(sc, steps, seed, fast: bool, kernels="numpy") -> tuple[dict, dict]:
    """Wall and process-CPU time of ProbabilisticNMPC.step along a closed loop with one
    backend (item 2)."""
    ctrl = RecordingController(sc, fast=fast, kernels=kernels)
    res = simulate(sc, ctrl, seed, T_sim=(steps + 1) * sc.mpc.Ts, progress=False)
    return timing_summary(res.wall_time[1:]), timing_summary(ctrl.cpu[1:])


def time_steps(N: int, steps: int = 30, *, scenario="paper", seed: int = 0,
               fast: bool = True) -> dict:
    """Control-step times of the paper SQP setting with horizon N along a noisy closed loop
    (first step excluded): ``{"wall_ms": {median, p90, max, mean}, "cpu_ms": {...}}`` (process
    CPU time); used for the BLAS-threads study."""
    N, steps = parse_horizons([N])[0], int(steps)
    if steps < 2:
        raise ValueError(f"steps must be an integer >= 2, got {steps!r}")
    wall, cpu = _step_times(_scenario(scenario, N), steps, seed, fast)
    return {"wall_ms": wall, "cpu_ms": cpu}


def _casadi_solvers(ctrl) -> tuple[dict, dict]:
    """IPOPT and fatrop NMPCs of ``ctrl``'s NLP; missing ones as messages."""
    try:
        from . import nlp
    except ImportError as exc:
        return {}, {"casadi": str(exc)}
    solvers, skipped = {}, {}
    for name in ("ipopt", "fatrop"):
        try:
            solvers[name] = nlp.CasadiNMPC(ctrl, name)
        except Exception as exc:  # a plugin missing from this casadi build
            skipped[name] = f"{type(exc).__name__}: {exc}"
    return solvers, skipped


class _Compared(ProbabilisticNMPC):
    """The converged SQP; at every state it meets, the RTI controller and the CasADi solvers
    are given the same (x_hat, F_prev, d_hat, t) and timed."""

    def __init__(self, sc, rti, casadi: bool, backends=(), kernels="numpy"):
        # both on the fast path; converged with the second-order subproblem
        super().__init__(sc, formulation=DETERMINISTIC, max_iter=50, second_order=True,
                         kernels=kernels)
        self.rti = rti
        self.solvers, self.skipped = (_casadi_solvers(self) if casadi
                                      else ({}, {"casadi": "not requested"}))
        self.rec = {k: [] for k in ("conv", "rti", "conv_cpu", "rti_cpu", "it", "gap",
                                    "gap_rti", "dU", "dU_rti", "states", "U_ipopt",
                                    *self.solvers,
                                    *[f"{n}_cpu" for n in self.solvers])}
        self.followers = _Followers(
            lambda backend: ProbabilisticNMPC(sc, formulation=DETERMINISTIC, max_iter=50,
                                              backend=backend, second_order=True,
                                              kernels=kernels),
            backends)

    def step(self, x_hat, P_hat=None, d_hat=None, t=0.0):
        rec, F_prev = self.rec, self.F_prev.copy()
        self.rti.reset(F_prev=F_prev, plan=self.rti.U_prev, duals=self.rti.duals_prev)
        c0 = time.process_time()
        r_rti = self.rti.step(x_hat, P_hat, d_hat, t)
        c1 = time.process_time()
        r = super().step(x_hat, P_hat, d_hat, t)
        rec["conv_cpu"].append(time.process_time() - c1)
        rec["rti_cpu"].append(c1 - c0)
        rec["conv"].append(r.wall_time)
        rec["rti"].append(r_rti.wall_time)
        rec["it"].append(r.iterations)
        self.followers.step(F_prev, x_hat, P_hat, d_hat, t)
        rec["states"].append((x_hat, F_prev, d_hat, t))
        rec["U_ipopt"].append(None)
        _compare_nlp(self.solvers, self.skipped, rec, (x_hat, F_prev, d_hat, t), r.U,
                     r_rti.U, self)
        return r


def _deterministic(sc, steps, seed, casadi: bool, backends=(), kernels="numpy") -> dict:
    """Converged SQP, RTI, IPOPT and fatrop at the same states (item 3), and the converged SQP
    of every backend there (item 4)."""
    sc = sc.replace(obstacles=(), mpc=dataclasses.replace(sc.mpc, tol=1e-6))
    rti = ProbabilisticNMPC(sc, formulation=DETERMINISTIC, max_iter=1, kernels=kernels)
    conv = _Compared(sc, rti, casadi, backends, kernels)
    simulate(sc, conv, seed, T_sim=(steps + 1) * sc.mpc.Ts, progress=False)
    out_backends = {}
    for name in conv.followers.ctrls:
        out_backends[name] = _converged_entry(conv, conv.followers.rec[name])
    rec, solvers, skipped = conv.rec, conv.solvers, conv.skipped
    out = {"converged_step_ms": timing_summary(rec["conv"][1:]),
           "rti_step_ms": timing_summary(rec["rti"][1:]),
           "converged_step_cpu_ms": timing_summary(rec["conv_cpu"][1:]),
           "rti_step_cpu_ms": timing_summary(rec["rti_cpu"][1:]),
           "converged_iterations": np.asarray(rec["it"][1:])}
    for name in ("ipopt", "fatrop"):
        ok = name in solvers and name not in skipped and rec[name]
        out[f"casadi_{name}_ms"] = timing_summary(rec[name][1:]) if ok else None
        out[f"casadi_{name}_cpu_ms"] = timing_summary(rec[f"{name}_cpu"][1:]) if ok else None
    out["gaps"] = (np.asarray(rec["gap"][1:]), np.asarray(rec["gap_rti"][1:]),
                   np.asarray(rec["dU"][1:]), np.asarray(rec["dU_rti"][1:]))
    out["skipped"] = skipped
    out["backends"] = out_backends
    out["backends_skipped"] = conv.followers.skipped
    return out


def _converged_entry(conv, rec) -> dict:
    """converged_step_ms, iterations and (with IPOPT) gap_to_ipopt of one backend."""
    entry = {"converged_step_ms": _median_ms(rec["wall"][1:]),
             "converged_step_cpu_ms": _median_ms(rec["cpu"][1:]),
             "iterations": float(np.median(rec["it"][1:])) if len(rec["it"]) > 1 else None}
    costs, dUs = [], []
    for state, U, U_ip in list(zip(conv.rec["states"], rec["U"], conv.rec["U_ipopt"],
                                   strict=True))[1:]:
        if U_ip is None:
            continue
        from .nlp import discrete_cost

        J_ip = discrete_cost(conv, *state, U_ip)
        costs.append((discrete_cost(conv, *state, U) - J_ip) / max(1.0, abs(J_ip)))
        dUs.append(float(np.max(np.abs(U - U_ip))))
    if costs:
        entry["gap_to_ipopt"] = {"cost": _stats(costs), "max_abs_dU": _stats(dUs)}
    return entry


def _compare_nlp(solvers, skipped, rec, state, U_conv, U_rti, ctrl) -> None:
    """Solve the NLP at ``state`` with each CasADi solver; record times and the gaps."""
    x_hat, F_prev, d_hat, t = state
    for name, s in solvers.items():
        if name in skipped:
            continue
        try:
            t0, c0 = time.perf_counter(), time.process_time()
            U, _, stats = s.solve(x_hat, F_prev, d_hat, t)
            rec[name].append(time.perf_counter() - t0)
            rec[f"{name}_cpu"].append(time.process_time() - c0)
            s.shift()
        except RuntimeError as exc:
            skipped[name] = f"solve failed: {' '.join(str(exc).split())[:300]}"
            continue
        if name == "ipopt" and stats["success"]:
            from .nlp import discrete_cost

            rec["U_ipopt"][-1] = np.array(U)

            J_ip = discrete_cost(ctrl, x_hat, F_prev, d_hat, t, U)
            scale = max(1.0, abs(J_ip))
            rec["gap"].append((discrete_cost(ctrl, x_hat, F_prev, d_hat, t, U_conv) - J_ip) / scale)
            rec["gap_rti"].append((discrete_cost(ctrl, x_hat, F_prev, d_hat, t, U_rti) - J_ip)
                                  / scale)
            rec["dU"].append(float(np.max(np.abs(U_conv - U))))  # a cost gap hides a plan gap
            rec["dU_rti"].append(float(np.max(np.abs(U_rti - U))))


def _stats(a) -> dict:
    a = np.asarray(a, float)
    if a.size == 0:
        return {"median": None, "max": None}
    return {"median": float(np.median(a)), "max": float(np.max(a))}


def _meta(scenario, horizons, steps, seed, wall) -> dict:
    sc = load(scenario)
    return {
        "scenario": sc.name, "scenario_sha256": sc.sha256, "horizons": list(horizons),
        "steps": steps, "seed": seed, "wall_time_s": wall,
        "package_versions": package_versions(), "python": platform.python_version(),
        "machine": platform.platform(), "cpu_count": os.cpu_count(),
        "threads_env": {k: os.environ.get(k) for k in _THREAD_VARS},
        "load_average_end": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "labels": LABELS,
        "notes": "first control step excluded; times are wall-clock [ms]; RTI = 1 SQP "
                 "iteration per step, converged = SQP to tol 1e-6 (max 50 iterations)",
    }


def _one_horizon(scenario, N, steps, seed, casadi, backends=(), kernels="numpy") -> dict:
    sc = _scenario(scenario, N)
    out = _paired_iterations(sc, steps, seed, kernels)
    paper_it = out.pop("paper_iterations")
    out["fast_step_ms"], out["fast_step_cpu_ms"] = _step_times(sc, steps, seed, True, kernels)
    out["cvxpy_step_ms"], out["cvxpy_step_cpu_ms"] = _step_times(sc, steps, seed, False,
                                                                 kernels)
    rti, rti_skipped = _rti_backends(sc, steps, seed, backends, kernels)
    det = _deterministic(sc, steps, seed, casadi, backends, kernels)
    gaps, gaps_rti, dU, dU_rti = det.pop("gaps")
    conv_it = det.pop("converged_iterations")
    conv, conv_skipped = det.pop("backends"), det.pop("backends_skipped")
    out.update(det)
    out["backends"] = _backend_entries(rti, conv, out)
    for name, why in {**conv_skipped, **rti_skipped}.items():
        out["skipped"][f"backend {name}"] = why
    out["sqp_iterations"] = {
        "paper_setting": {"mean": float(np.mean(paper_it)), "max": int(np.max(paper_it))},
        "converged": {"mean": float(np.mean(conv_it)), "max": int(np.max(conv_it))},
    }
    out["gap_to_ipopt"] = {"converged": _stats(gaps), "rti": _stats(gaps_rti),
                           "max_abs_dU": {"converged": _stats(dU), "rti": _stats(dU_rti)}}
    return out


def _backend_entries(rti, conv, horizon) -> dict:
    """The per-backend dicts: only backends measured in both loops; ratios only when the
    CasADi solver ran."""
    out = {}
    for name in rti:
        if name not in conv:
            continue
        entry = {**rti[name], **conv[name]}
        fatrop, ipopt = horizon.get("casadi_fatrop_ms"), horizon.get("casadi_ipopt_ms")
        if fatrop is not None:
            entry["fatrop_ratio"] = entry["rti_step_ms"] / fatrop["median"]
            cpu = horizon["casadi_fatrop_cpu_ms"]["median"]
            entry["fatrop_ratio_cpu"] = entry["rti_step_cpu_ms"] / cpu
        if ipopt is not None:
            entry["ipopt_ratio"] = entry["converged_step_ms"] / ipopt["median"]
            cpu = horizon["casadi_ipopt_cpu_ms"]["median"]
            entry["ipopt_ratio_cpu"] = entry["converged_step_cpu_ms"] / cpu
        out[name] = entry
    return out


def reproduce_wall_time(seed: int = 0) -> float:
    """Wall time [s] of the full ``pmpc-edu reproduce`` job (both controllers, 70 s each,
    figures and result files) into a temporary directory; measured, never estimated."""
    import tempfile

    from .reproduce import reproduce

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        reproduce(tmp, seed=seed, progress=False)
        return time.perf_counter() - t0


def run_bench(horizons=(20, 40, 60), steps: int = 30, json_out=None, *, scenario="paper",
              seed: int = 0, casadi: bool = True, progress=None,
              time_reproduce: bool = False, backends=None, kernels: str = "numpy") -> dict:
    """Run the benchmark for each horizon; return (and optionally write) the issue-8 JSON.

    Parameters
    ----------
    horizons : sequence of int or str
        Horizons N (each >= 2), or ``"20,40,60"``.
    steps : int
        Timed control steps per measurement (>= 2; one more, untimed, is run first).
    json_out : path or None
        Write the result there as JSON.
    scenario : str
        Packaged scenario name or path (default ``"paper"``).
    seed : int
        Noise seed of the closed loops.
    casadi : bool
        Also time CasADi+IPOPT / fatrop (skipped, with the reason in ``skipped``, if absent).
    progress : callable or None
        Called with a one-line message before each horizon.
    backends : sequence of str, str or None
        Backends measured per horizon (``"clarabel,osqp"``; default :func:`default_backends`).
    kernels : {"numpy", "numba"}
        The controllers' kernels (:func:`pmpc_edu.compiled.kernel_set`; recorded in
        ``meta["kernels"]``).

    Returns
    -------
    dict
        ``{"horizons": {"20": {...}, ...}, "reproduce_wall_s": ..., "meta": {...}}``;
        ``reproduce_wall_s`` is the measured wall time of the full reproduce job when
        ``time_reproduce`` is set, else null (never estimated).
    """
    horizons = parse_horizons(horizons)
    backends = default_backends() if backends is None else parse_backends(backends)
    kernel_set(kernels)  # an unknown name, or numba missing, is named before any timing
    steps = check_limited("steps", steps, "bench_steps", minimum=2)
    seed = check_seed("seed", seed)
    if isinstance(scenario, str):
        load(scenario)  # an unknown scenario or a bad file is named before any timing
    if json_out is not None:
        json_out = check_output_file("json_out", json_out)
    t0 = time.perf_counter()
    load0 = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    result = {"horizons": {}, "reproduce_wall_s": None}
    for N in horizons:
        if progress is not None:
            progress(f"bench: N = {N}, {steps} steps")
        result["horizons"][str(N)] = _one_horizon(scenario, N, int(steps), seed, casadi,
                                                  backends, kernels)
    if time_reproduce:
        if progress is not None:
            progress("bench: timing the full reproduce job")
        result["reproduce_wall_s"] = reproduce_wall_time(seed)
    result["meta"] = _meta(scenario, horizons, int(steps), seed, time.perf_counter() - t0)
    result["meta"]["load_average_start"] = load0
    result["meta"]["backends"] = list(backends)
    result["meta"]["kernels"] = kernels
    if json_out is not None:
        write_text_atomic(json_out, json.dumps(result, indent=1))
    return result


def _fmt(d, key="median") -> str:
    return "-" if d is None or d.get(key) is None else f"{d[key]:.2f}"


_ROWS = ("fast_iter_ms", "cvxpy_iter_ms", "clarabel_floor_ms", "fast_iter_cpu_ms",
         "cvxpy_iter_cpu_ms", "clarabel_floor_cpu_ms", "fast_step_ms", "cvxpy_step_ms",
         "fast_step_cpu_ms", "cvxpy_step_cpu_ms", "rti_step_ms", "rti_step_cpu_ms",
         "converged_step_ms", "converged_step_cpu_ms", "casadi_ipopt_ms", "casadi_ipopt_cpu_ms",
         "casadi_fatrop_ms")


def format_table(result) -> str:
    """Markdown table, one column per horizon: ``median (p90)`` of each timing [ms], then the
    SQP iterations (mean) and the gaps to IPOPT (median)."""
    hz = result["horizons"]
    lines = ["| measurement | " + " | ".join(f"N = {N}" for N in hz) + " |",
             "|---|" + "---|" * len(hz)]
    for key in _ROWS:
        cells = [f"{_fmt(r.get(key))} ({_fmt(r.get(key), 'p90')})" for r in hz.values()]
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    for mode in ("paper_setting", "converged"):
        cells = [f"{r['sqp_iterations'][mode]['mean']:.2f} (max {r['sqp_iterations'][mode]['max']})"
                 for r in hz.values()]
        lines.append(f"| SQP iterations, {mode} | " + " | ".join(cells) + " |")
    for mode in ("converged", "rti"):
        g = [r["gap_to_ipopt"][mode] for r in hz.values()]
        cells = ["-" if x["median"] is None else f"{x['median']:.1e} (max {x['max']:.1e})"
                 for x in g]
        lines.append(f"| gap to IPOPT, {mode} | " + " | ".join(cells) + " |")
    names = list(dict.fromkeys(b for r in hz.values() for b in r.get("backends", {})))
    for name in names:
        for key, fmt in _BACKEND_ROWS:
            cells = []
            for r in hz.values():
                v = r.get("backends", {}).get(name, {}).get(key)
                if isinstance(v, dict):  # gap_to_ipopt: cost and max |dU| medians
                    v = f"{v['cost']['median']:.1e} / {v['max_abs_dU']['median']:.1e} N"
                cells.append("-" if v is None else (v if isinstance(v, str) else fmt.format(v)))
            lines.append(f"| {name}: {key} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


_BACKEND_ROWS = (("qp_ms", "{:.2f}"), ("qp_cpu_ms", "{:.2f}"), ("rti_step_ms", "{:.2f}"),
                 ("rti_step_cpu_ms", "{:.2f}"), ("converged_step_ms", "{:.2f}"),
                 ("converged_step_cpu_ms", "{:.2f}"), ("iterations", "{:.1f}"),
                 ("gap_to_ipopt", "{}"), ("fatrop_ratio", "{:.2f}"),
                 ("fatrop_ratio_cpu", "{:.2f}"), ("ipopt_ratio", "{:.2f}"),
                 ("ipopt_ratio_cpu", "{:.2f}"))


def add_parser(subparsers) -> None:
    """Register ``pmpc-edu bench [--horizons 20,40,60] [--steps K] [--json OUT]``."""
    from .validation import int_arg

    p = subparsers.add_parser("bench", help="time the fast path, cvxpy, Clarabel and CasADi")
    p.add_argument("--horizons", default="20,40,60", help="comma-separated N (default 20,40,60)")
    p.add_argument("--steps", type=int_arg(2, limit("bench_steps")), default=30,
                   help="timed control steps (default 30)")
    p.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write JSON")
    p.add_argument("--seed", type=int_arg(0), default=0, help="noise seed (default 0)")
    p.add_argument("--scenario", default="paper", help="scenario name or path (default paper)")
    p.add_argument("--no-casadi", dest="casadi", action="store_false", help="skip CasADi")
    p.add_argument("--backends", default=None, metavar="LIST",
                   help="comma-separated QP backends to time (default: clarabel and every "
                        "installed QP solver)")
    p.add_argument("--backend", dest="backends", metavar="NAME",
                   help="one backend only (same as --backends NAME)")
    p.add_argument("--no-reproduce", dest="time_reproduce", action="store_false",
                   help="do not time the full reproduce job")
    p.add_argument("--kernels", default="numpy", choices=KERNELS,
                   help="the controllers' rollout, linearisation and covariance kernels "
                        "(default numpy; numba: pip install 'pmpc-edu[fast]')")
    p.set_defaults(func=run_cli)


def run_cli(args) -> int:
    """Run the bench from parsed arguments, print the table; return 0."""
    import sys

    try:
        horizons = parse_horizons(args.horizons)
    except ValueError as exc:
        raise ValueError(f"--horizons: {exc}") from None
    if args.json_out is not None:
        check_output_file("--json", args.json_out)
    result = run_bench(horizons, args.steps, args.json_out, scenario=args.scenario,
                       seed=args.seed, casadi=args.casadi,
                       progress=lambda m: print(m, file=sys.stderr),
                       time_reproduce=args.time_reproduce, backends=args.backends,
                       kernels=args.kernels)
    print(format_table(result))
    if result["reproduce_wall_s"] is not None:
        print(f"\nfull reproduce wall time: {result['reproduce_wall_s']:.1f} s")
    for N, r in result["horizons"].items():
        for name, why in r.get("skipped", {}).items():
            print(f"N = {N}: {name} skipped: {why}", file=sys.stderr)
    return 0
