"""fatrop on the deterministic NLP, in the stage-wise form fatrop needs (a proposal for nlp.py).

    /tmp/venv/bin/python benchmarks/fatrop_stagewise.py [--steps K] [--horizons 20,40,60]

``pmpc_edu.nlp.CasadiNMPC(ctrl, "fatrop")`` fails at its first solve ("Structure mismatch:
gap-closing constraints must be like this: x_{k+1}-F(xk,uk)"): its gaps are written
``f(x_k, F_k) - x_{k+1}``, x_0 is a parameter, and the cost couples F_k with F_{k-1} across
stages. Writing the gaps as ``x_{k+1} - f`` and fixing x_0 by bounds is not enough (fatrop then
runs into its iteration limit): the cross-stage term (F_k - F_{k-1})' R (F_k - F_{k-1}) is not
stage-wise. The SPEC D5 augmentation makes it so: state xi_k = (x_k, F_{k-1}) (10), control
dF_k (4), xi_{k+1} = (f_d(x_k, F_{k-1} + dF_k + d_hat), F_{k-1} + dF_k), an equality
xi_0 = (x_hat, F_prev), and the thrust box as bounds on the F part of xi_1..xi_N.

This script builds that NLP, solves it with IPOPT and fatrop along the states of a short
closed loop (warm-started from the previous solution), and checks the cost against
``CasadiNMPC(ctrl, "ipopt")``. Writes ``benchmarks/results/fatrop_stagewise.json``.
"""

import argparse
import dataclasses
import json
import time
from pathlib import Path

import casadi as ca
import numpy as np

from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.fastpath import ClarabelFastPath
from pmpc_edu.metrics import timing_summary
from pmpc_edu.nlp import CasadiNMPC, _rk4_casadi, discrete_cost
from pmpc_edu.scenarios import load
from pmpc_edu.simulate import simulate
from pmpc_edu.tightening import NoTightening

NX, NF = 6, 4


def stagewise_nlp(ctrl, solver, tol=1e-8):
    """Stage-wise NLP on xi = (x, F_prev) with control dF; returns (nlpsol, lbx, ubx)."""
    N, cfg = ctrl.N, ctrl.scenario.mpc
    f_d = _rk4_casadi(ctrl.p, ctrl.Ts)
    par = ca.SX.sym("par", NX + NF + NF + (N + 1) * NX + NX + NF)
    d_hat = par[NX + NF:NX + 2 * NF]
    o = NX + 2 * NF
    ref = ca.reshape(par[o:o + (N + 1) * NX], NX, N + 1)
    xi_ref = par[o + (N + 1) * NX:]
    XI = [ca.SX.sym(f"xi{k}", NX + NF) for k in range(N + 1)]
    DF = [ca.SX.sym(f"dF{k}", NF) for k in range(N)]
    Q, R = ca.DM(np.diag(cfg.Q)), ca.DM(np.diag(cfg.R))
    w, g, J = [], [XI[0] - par[:NX + NF]], 0
    for k in range(N):
        w += [XI[k], DF[k]]
        x, F = XI[k][:NX], XI[k][NX:] + DF[k]
        g.append(XI[k + 1] - ca.vertcat(f_d(x, F + d_hat), F))  # x_{k+1} - f(x_k, u_k)
        J += ca.mtimes([DF[k].T, R, DF[k]])
        if k >= 1:
            e = x - ref[:, k]
            J += ca.mtimes([e.T, Q, e])
    w.append(XI[N])
    e_N = XI[N] - xi_ref
    J += ca.mtimes([e_N.T, ca.DM(ctrl.P_f), e_N])
    nlp = {"x": ca.vertcat(*w), "f": J, "g": ca.vertcat(*g), "p": par}
    if solver == "ipopt":
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10, "ipopt.sb": "yes"}
    else:
        opts = {"print_time": False, "structure_detection": "auto", "fatrop.print_level": 0,
                "fatrop.tol": tol, "debug": False, "equality": [True] * ((N + 1) * (NX + NF))}
    lbx, ubx = [], []
    for k in range(N + 1):
        box = cfg.F_max if k else np.inf
        lbx += [-np.inf] * NX + [-box] * NF
        ubx += [np.inf] * NX + [box] * NF
        if k < N:
            lbx += [-np.inf] * NF
            ubx += [np.inf] * NF
    return ca.nlpsol("nmpc_stagewise", solver, nlp, opts), lbx, ubx


def plan(w, N):
    """Thrust plan F_0..F_{N-1} (N, 4) from the stage-wise solution vector."""
    return np.array([w[(k + 1) * (NX + 2 * NF) + NX:(k + 1) * (NX + 2 * NF) + NX + NF]
                     for k in range(N)])


def states(sc, steps):
    """(x_hat, F_prev, d_hat, t) along a closed loop of the RTI controller (fast path)."""
    ctrl = ProbabilisticNMPC(sc, NoTightening(), max_iter=1)
    ctrl._solve = ClarabelFastPath.for_controller(ctrl).solve_as_controller
    res = simulate(sc, ctrl, 0, T_sim=steps * sc.mpc.Ts, progress=False)
    F_prev = np.vstack([sc.F0, res.F[:-1]])
    return [(res.x_hat[k], F_prev[k], res.d_hat[k], res.t[k]) for k in range(steps)]


def one_horizon(N, steps):
    sc = load("paper")
    sc = sc.replace(obstacles=(), mpc=dataclasses.replace(sc.mpc, N=N))
    ctrl = ProbabilisticNMPC(sc, NoTightening())
    ref_ipopt = CasadiNMPC(ctrl, "ipopt")
    solvers = {name: stagewise_nlp(ctrl, name) for name in ("ipopt", "fatrop")}
    times = {"casadinmpc_ipopt": [], "stagewise_ipopt": [], "stagewise_fatrop": []}
    gaps, fails, w0 = {"stagewise_ipopt": [], "stagewise_fatrop": []}, [], {}
    for x, F_prev, d, t in states(sc, steps):
        t0 = time.perf_counter()
        U_ref, _, st = ref_ipopt.solve(x, F_prev, d, t)
        times["casadinmpc_ipopt"].append(time.perf_counter() - t0)
        ref_ipopt.shift()
        J_ref = discrete_cost(ctrl, x, F_prev, d, t, U_ref)
        r, xi_ref = ctrl._reference(t, x[2], d)
        par = np.concatenate([x, F_prev, d, r.ravel(), xi_ref])
        for name, (s, lbx, ubx) in solvers.items():
            guess = w0.get(name, np.tile(np.r_[x, F_prev, np.zeros(NF)], N + 1)[:-NF])
            t0 = time.perf_counter()
            sol = s(x0=guess, p=par, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
            times[f"stagewise_{name}"].append(time.perf_counter() - t0)
            w = np.array(sol["x"]).ravel()
            blk = NX + 2 * NF
            tail = NX + NF  # shift one stage: (xi_1..xi_N, dF_{N-1}, xi_N)
            w0[name] = np.r_[w[blk:], w[-tail - NF:-tail], w[-tail:]]
            if not s.stats()["success"]:
                fails.append((name, float(t), s.stats()["return_status"]))
            J = discrete_cost(ctrl, x, F_prev, d, t, plan(w, N))
            gaps[f"stagewise_{name}"].append((J - J_ref) / max(1.0, abs(J_ref)))
    return {
        "ms": {k: timing_summary(v[1:]) for k, v in times.items()},
        "gap_to_casadinmpc_ipopt": {k: float(np.max(np.abs(v))) for k, v in gaps.items()},
        "failures": fails,
    }


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--horizons", default="20,40,60")
    a = ap.parse_args()
    out = {N: one_horizon(int(N), a.steps) for N in a.horizons.split(",")}
    path = Path(__file__).parent / "results" / "fatrop_stagewise.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print("| N | CasadiNMPC ipopt ms | stage-wise ipopt ms | stage-wise fatrop ms | "
          "max gap ipopt / fatrop | failures |")
    print("|---|---|---|---|---|---|")
    for N, r in out.items():
        ms = r["ms"]
        cells = [f"{ms[k]['median']:.1f} ({ms[k]['p90']:.1f})"
                 for k in ("casadinmpc_ipopt", "stagewise_ipopt", "stagewise_fatrop")]
        g = r["gap_to_casadinmpc_ipopt"]
        print(f"| {N} | " + " | ".join(cells)
              + f" | {g['stagewise_ipopt']:.1e} / {g['stagewise_fatrop']:.1e} "
              f"| {len(r['failures'])} |")
