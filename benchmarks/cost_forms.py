"""Which way of writing the MPC cost gives cvxpy the smallest problem (issue: controller).

The same QP (N-stage linearised USV, dF formulation, thrust box) is written two ways:

* ``quad_form``: quadratic forms of whole variables with *constant* weights plus a
  parameterised linear term for the reference (what ``pmpc_edu.subproblem`` does);
* ``sum_squares``: ``sum_squares`` of the residuals ``sqrt(Q) (x_k - x_ref,k)`` with the
  reference a Parameter inside the residual (the textbook way).

For each it prints the size of the cone program cvxpy hands to Clarabel (variables, rows, nonzeros
of P and A) and the median time of a re-parameterised ``problem.solve`` (a ratio, not a test).

    python benchmarks/cost_forms.py [--N 15] [--repeats 30]
"""

from __future__ import annotations

import argparse
import time

import cvxpy as cp
import numpy as np
import scipy.sparse as sp


def build(N: int, form: str):
    rng = np.random.default_rng(0)
    X, U, dU = cp.Variable((N + 1, 6)), cp.Variable((N, 4)), cp.Variable((N, 4))
    x0, Fp = cp.Parameter(6), cp.Parameter(4)
    A = [cp.Parameter((6, 6)) for _ in range(N)]
    B = [cp.Parameter((6, 4)) for _ in range(N)]
    c, ub = cp.Parameter((N, 6)), cp.Parameter((N, 4))
    q = np.array([10, 10, 5, 10, 30, 0.1])
    cons = [X[0] == x0, U[0] == Fp + dU[0], U[1:] == U[:-1] + dU[1:], U <= ub, -U <= ub]
    cons += [X[k + 1] == A[k] @ X[k] + B[k] @ U[k] + c[k] for k in range(N)]
    if form == "quad_form":
        q_ref = cp.Parameter((N, 6))
        cost = cp.quad_form(cp.vec(X[1:], order="C"), sp.diags(np.tile(q, N)))
        cost -= 2 * cp.sum(cp.multiply(q_ref, X[1:]))
        ref_par = q_ref
    else:
        x_ref = cp.Parameter((N, 6))
        cost = cp.sum_squares(cp.multiply(np.sqrt(q), X[1:] - x_ref))
        ref_par = x_ref
    cost += cp.quad_form(cp.vec(dU, order="C"), sp.diags(np.full(4 * N, 6.0)))
    prob = cp.Problem(cp.Minimize(cost), cons)
    for p in [x0, Fp, c, ref_par, *A, *B]:
        p.value = 0.1 * rng.normal(size=p.shape)
    ub.value = np.full((N, 4), 30.0)
    return prob, [c, ref_par, x0]


def measure(N: int, form: str, repeats: int) -> dict:
    prob, moving = build(N, form)
    assert prob.is_dcp(dpp=True)
    data, _, _ = prob.get_problem_data(cp.CLARABEL)
    rng = np.random.default_rng(1)
    times = []
    for _ in range(repeats):
        for p in moving:
            p.value = 0.1 * rng.normal(size=p.shape)
        t0 = time.perf_counter()
        prob.solve(solver=cp.CLARABEL)
        times.append(time.perf_counter() - t0)
    return {
        "variables": data["A"].shape[1],
        "rows": data["A"].shape[0],
        "nnz_P": data["P"].nnz,
        "nnz_A": data["A"].nnz,
        "solve_ms": 1e3 * float(np.median(times[2:])),
        "value": float(prob.value),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", type=int, default=15)
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args(argv)
    res = {f: measure(args.N, f, args.repeats) for f in ("quad_form", "sum_squares")}
    print(f"N = {args.N}: size of the cone program and median re-parameterised solve")
    print(f"{'form':>12} {'variables':>10} {'rows':>6} {'nnz P':>7} {'nnz A':>7} {'solve ms':>9}")
    for f, r in res.items():
        print(f"{f:>12} {r['variables']:>10} {r['rows']:>6} {r['nnz_P']:>7} {r['nnz_A']:>7} "
              f"{r['solve_ms']:>9.2f}")
    q, s = res["quad_form"], res["sum_squares"]
    print(f"sum_squares / quad_form: solve time x{s['solve_ms'] / q['solve_ms']:.2f}, "
          f"variables x{s['variables'] / q['variables']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
