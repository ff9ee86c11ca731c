# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Lesson 12 — Inside the solver
#
# Lesson 06 wrote one SQP iteration's subproblem in cvxpy and handed it to Clarabel. This lesson
# opens the black box, at one control step of the probabilistic NMPC on the `speedbox` scenario
# ({ref}`choice-speedbox`), where the tightened surge-speed row ({eq}`eq-tightened-state`) binds:
#
# 1. the **cone program** cvxpy builds from the subproblem — its sizes, its cones, its sparsity —
#    and why nothing is recompiled from one step to the next (DPP);
# 2. **Clarabel's iterations**: its log, its residuals per iteration, and what one
#    interior-point iteration does;
# 3. the same QP with an **active-set** solver (DAQP), an **ADMM** solver (OSQP) and a second
#    interior point (PIQP), through the controller's own backends;
# 4. **warm starts** from one control step to the next;
# 5. the **multipliers of the tightened rows** along the horizon — the price of safety — checked
#    against a finite difference of the optimal cost.
#
# **You will be able to:** read the sizes and cones of the cone program behind a cvxpy problem;
# explain how DPP turns a new control step into one sparse matrix-vector product; read an
# interior-point log (primal and dual residuals, gap, $\mu$, step length) and say what an
# iteration computes; compare solvers on the same QP by objective, plan, iterations and measured
# time; measure what a warm start saves; read a multiplier as the marginal cost of a back-off and
# check it by a finite difference; compute the residuals and the duality gap of a QP solution.
#
# *Needs:* lesson 06 (the subproblem, DPP), 04 and 11 (the tightened rows), KKT conditions of a
# convex QP. *Read:* Boyd & Vandenberghe (2004), ch. 5 and 11; Nocedal & Wright (2006),
# ch. 16; Goulart & Chen (2024) (Clarabel); Stellato et al. (2020) (OSQP); Arnström, Bemporad &
# Axehill (2022) (DAQP); Agrawal et al. (2019) (DPP).
#
# Timings in this lesson are measured on the machine that runs it, as medians of a few repeats;
# they vary between machines and runs, so nothing is asserted about them. Set `PMPC_FAST=1` for
# fewer repeats.

# %%
import re
import time

import clarabel
import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from pmpc_edu import plots, scenarios
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.exercises import by_mode, check
from pmpc_edu.exercises.lesson12 import SOLVER_STEP, solver_step
from pmpc_edu.mpc import stages
from pmpc_edu.mpc.backends import BACKENDS, MISSING, make_backend
from pmpc_edu.mpc.fastpath import DataMap

repeats = by_mode(full=7, fast=3)
ctrl, step = solver_step()  # the step this lesson dissects (pmpc_edu.exercises.lesson12)
sc, sub = ctrl.scenario, ctrl.sub  # sub: the compiled QP of that step, parameters written
N = sc.mpc.N
print(f"scenario {sc.name!r}, t = {SOLVER_STEP['t']} s, N = {N}, status {step.status!r}")
for j, row in enumerate(sc.state_constraints):
    print(f"  row {row.name:15s} h^T x <= {row.upper}; back-off at stages 1, {N}: "
          f"{step.margins_x[0, j]:.4f}, {step.margins_x[-1, j]:.4f}")
print("planned surge speed u_1..u_N:", step.X[1:, 3].round(3))

# %% [markdown]
# The vehicle is 2 m behind its reference point, which moves at 1.41 m/s; the surge row allows
# $u \le 1.2$ m/s less the back-off $\kappa\sqrt{h^T\Sigma_k h}$ ({eq}`eq-cantelli`), so the plan
# rides the tightened bound at several stages of the horizon (§5 shows which).
#
# ## 1. The cone program
#
# cvxpy does not hand the solver "a QP with dynamics and a thrust box". It *canonicalises* the
# problem into one standard form, Clarabel's
#
# $$\min_x\ \tfrac12 x^TPx + q^Tx \quad\text{s.t.}\quad Ax + s = b,\quad s \in K,$$
#
# where $K$ is a product of cones: the **zero cone** $\{0\}^{m_0}$ (its rows are equalities,
# $A_ix = b_i$), the **nonnegative cone** $\mathbb{R}_+^{m_1}$ (inequalities, $A_ix \le b_i$),
# and second-order cones (here none; the terminal set of lesson 05 would add one).
# `problem.get_problem_data(cp.CLARABEL)` returns exactly the data cvxpy passes to Clarabel.

# %%
data, chain, inverse_data = sub.problem.get_problem_data(cp.CLARABEL)
P_cone, q_cone, A_cone, b_cone, dims = data["P"], data["c"], data["A"], data["b"], data["dims"]
n, m = A_cone.shape[1], A_cone.shape[0]
print(f"n = {n} variables, m = {m} constraint rows; P {P_cone.shape} with {P_cone.nnz} entries,"
      f" q ({q_cone.size},), A {A_cone.shape} with {A_cone.nnz} entries, b ({b_cone.size},)")
print(f"cones: zero {dims.zero} rows, nonnegative {dims.nonneg} rows, second-order {dims.soc}")
print(f"density of A: {A_cone.nnz / (n * m):.2%}")

# %% [markdown]
# **Counting by hand.** The subproblem's own variables are the steps of the states
# $\delta X$ $(N{+}1)\times 6$, of the thrusts $\delta F$ and of the increments $\delta\Delta F$
# ($N\times 4$ each), and the slacks of the three state rows ($N\times 3$, the exact penalty of
# lesson 11). Its inequalities are the thrust rows, the state rows and the slacks' signs. The
# trust region and the tightened thrust box both bound each thrust, so the subproblem writes only
# their intersection — per thrust the tighter of the two upper bounds and of the two lower ones,
# $N\times 4$ rows each side (the intersection of two boxes is a box); `Subproblem.duals` gives
# each row's multiplier to whichever bound is the tighter. Its equalities are the initial state,
# the increments and the dynamics. cvxpy adds a few variables of its own (copies for the stacked
# and vectorised expressions in the cost), each defined by one more equality row.

# %%
n_own = sum(v.size for v in sub.problem.variables())
n_ineq = 2 * N * 4 + N * 3 + N * 3  # thrust rows (box and trust region), state rows, slack >= 0
n_eq = 6 + N * 4 + N * 6  # initial state, increments, dynamics
assert n_own == (N + 1) * 6 + N * 4 + N * 4 + N * 3  # X, U, dU, slacks
assert dims.nonneg == n_ineq
assert dims.zero == n_eq + (n - n_own)  # one equality per variable cvxpy adds
assert dims.soc == []  # no terminal set: a QP
print(f"{n_own} variables of our own + {n - n_own} of cvxpy's; {n_eq} equalities of our own "
      f"+ {n - n_own}; {n_ineq} inequalities")

fig, axs = plots.new_figure(1, 2, figsize=(10, 4.4))
plots.plot_cone_program(axs, sp.triu(P_cone), A_cone, dims.zero)
fig.suptitle("the cone program of one SQP iteration (speedbox, N = 15)")
plots.show()

# %% [markdown]
# Both matrices are very sparse: $P$ is (nearly) diagonal — the weights $Q$, $R$ on single
# variables — plus the dense $10\times10$ block of the terminal weight $P_f$; $A$ has the
# banded staircase of the dynamics $x_{k+1} = A_kx_k + B_kF_k + c_k$ (each stage couples only
# to the next) above the line, and the bound rows (one or two entries each) below it.
#
# **DPP: one compiled map.** Every number that changes between control steps is a `Parameter`
# (lesson 06), and the problem is DPP, so the data are **affine** in the parameters: with $p$ all
# parameter values stacked (and a trailing 1),
#
# $$\big(\mathrm{vals}(P),\ q,\ \mathrm{vals}(A),\ b\big) = R\,p$$
#
# for one fixed sparse matrix $R$ and a fixed sparsity pattern. cvxpy computes $R$ once, at the
# first compilation (`data["param_prob"]`, a `ParamConeProg`); a new step only forms $p$ and one
# sparse matrix-vector product. The library's fast path (`pmpc_edu.mpc.fastpath.DataMap`) stacks
# these maps into $R$; we apply it by hand and compare with cvxpy's data.

# %%
data_map = DataMap(data[cp.settings.PARAM_PROB])
fast = ctrl.backend.fast  # the controller's persistent Clarabel solver (ClarabelFastPath)
p_vec = fast.parameter_vector()
tic = time.perf_counter()
P_vals, q_map, q0, A_vals, b_map = data_map.apply(p_vec)
t_map = time.perf_counter() - tic
P_map, A_map = data_map.matrices(P_vals, A_vals)
print(f"R: {data_map.R.shape[0]} x {data_map.R.shape[1]} ({data_map.R.nnz} entries) maps "
      f"{p_vec.size} parameter numbers to the data, in {1e6 * t_map:.0f} us")
np.testing.assert_allclose(P_map.toarray(), sp.triu(P_cone).toarray(), atol=1e-12)
np.testing.assert_allclose(A_map.toarray(), A_cone.toarray(), atol=1e-12)
np.testing.assert_allclose(q_map, q_cone, atol=1e-12)
np.testing.assert_allclose(b_map, b_cone, atol=1e-12)
print(f"R p equals cvxpy's P, q, A, b; the objective's constant q0 = {q0:.3f}")

# %% [markdown]
# That is how the controller avoids cvxpy's per-solve work. `ClarabelFastPath` keeps **one**
# Clarabel solver for the whole run and, at every solve, computes $R\,p$ and overwrites the
# solver's data in place (`solver.update(P=, q=, A=, b=)`); the QP backends
# (`pmpc_edu.mpc.qpsolvers`: OSQP, DAQP, PIQP) share the same map through `PersistentPath`.
# The first solve checked the map's data against cvxpy's own (`verify`), and `n_rebuilds`
# counts recompilations (none in a normal loop).
#
# **The solver gets a smaller QP.** Many of the "auxiliary" variables above are cvxpy's
# rewriting of a cost $\|Lz - c\|^2$: a new variable $t$, an equality row $t = Lz - c$ and the
# cost $t^Tt$. Such a $t$ is *defined* by its row, so the persistent solver substitutes it back
# ($t = m_0 - Mz$ adds $M^TWM$ to the Hessian of the other variables,
# `pmpc_edu.mpc.elimination`), solves the smaller QP and recovers $t$ and every multiplier of
# the full program afterwards (`fast.x`, `fast.z`): fewer variables and rows for every
# factorisation of the KKT matrix in section 2.

# %%
print(f"controller's fast path: {fast.n_solves} solve(s), {fast.n_rebuilds} rebuilds")
elim = fast.elimination
print(f"cvxpy's program: {data_map.n} variables, {data_map.m} rows; the solver's: {elim.n} "
      f"variables, {elim.m} rows ({elim.k} row-defined auxiliaries eliminated)")

# %% [markdown]
# For comparison, cvxpy's own path (`backend="cvxpy"`) compiles at the first solve and only
# re-applies the parameters later:

# %%
ctrl_cvxpy, _ = solver_step(backend="cvxpy")
t_first = ctrl_cvxpy.sub.problem.compilation_time
ctrl_cvxpy.step(step.X[1], sc.noise.R_v, sc.noise.d_mean, SOLVER_STEP["t"] + sc.mpc.Ts)
t_next = ctrl_cvxpy.sub.problem.compilation_time
print(f"cvxpy path: compilation {1e3 * t_first:.0f} ms at the first solve, "
      f"{1e3 * t_next:.1f} ms at the next step (parameters applied to the compiled program)")

# %% [markdown]
# ## 2. Clarabel's iterations
#
# We now solve the cone program with `clarabel` itself, with the log on. Clarabel's Python API
# can print into a buffer (`solver.print_to_buffer()`, read back with `get_print_buffer()`),
# and it calls a *termination callback* with its `DefaultInfo` at every iteration, which we use
# to record the residuals (the callback returns `False`: do not stop).

# %%
cones = [clarabel.ZeroConeT(dims.zero), clarabel.NonnegativeConeT(dims.nonneg)]
settings = clarabel.DefaultSettings()
settings.verbose = True
solver = clarabel.DefaultSolver(sp.triu(P_cone).tocsc(), q_cone, sp.csc_matrix(A_cone),
                                b_cone, cones, settings)
solver.print_to_buffer()
FIELDS = ("iterations", "cost_primal", "cost_dual", "gap_rel", "res_primal", "res_dual",
          "ktratio", "mu", "step_length", "sigma")
records = []


def record(info):
    records.append({key: getattr(info, key) for key in FIELDS})
    return False  # keep iterating


solver.set_termination_callback(record)
solution = solver.solve()
log = solver.get_print_buffer()
print(log[log.index("problem:"):])  # the banner above it is the version and licence

# %% [markdown]
# Each row is one iteration: primal and dual cost, the relative gap, the primal residual
# (`pres`), the dual residual (`dres`), $\kappa/\tau$ (of the homogeneous embedding), the barrier
# parameter $\mu$ and the step length. We read the table back from the log by hand and check it
# against the values the callback recorded (the log shows three figures).

# %%
rows = [line.split() for line in log.splitlines() if re.match(r"^\s*\d+\s+[-+]\d", line)]
table = np.array([[float(v) for v in r[1:8]] for r in rows])  # pcost ... mu
history = {key: np.array([r[key] for r in records]) for key in FIELDS}
history["iteration"] = history.pop("iterations")
assert len(rows) == len(records) == solution.iterations + 1  # iteration 0 is the start point
for col, key in enumerate(("cost_primal", "cost_dual", "gap_rel", "res_primal", "res_dual",
                           "ktratio", "mu")):
    np.testing.assert_allclose(table[:, col], history[key], rtol=6e-3)
print(f"status {solution.status}, {solution.iterations} iterations; the log's table equals the "
      "callback's records")

fig, ax = plots.new_figure(figsize=(6.4, 4))
plots.plot_ipm_history(ax, history)
ax.set_title(f"Clarabel on the subproblem: {solution.iterations} iterations")
plots.show()

# %% [markdown]
# **What one iteration does.** Write the KKT conditions of the cone program ($z$ the
# multipliers of the rows, in the dual cone $K^*$):
#
# $$Px + q + A^Tz = 0,\qquad Ax + s = b,\qquad s \in K,\ z \in K^*,\qquad s_iz_i = 0 .$$
#
# The last condition (complementarity) is what makes the problem combinatorial: which rows are
# active? An interior-point method never guesses. It keeps $s > 0$, $z > 0$ on the nonnegative
# cone and asks instead for $s_iz_i = \sigma\mu$ for all $i$, with $\mu = s^Tz/m_1$ the current
# average complementarity and a *centring* parameter $\sigma \in [0, 1]$: a perturbed KKT system
# whose solutions, as $\sigma\mu \to 0$, trace the *central path* to the optimum. Each
# iteration takes one **Newton step** on this system — a linear system in
# $(\Delta x, \Delta z, \Delta s)$ with the *KKT matrix*
# $\begin{bmatrix} P & A^T \\ A & -W \end{bmatrix}$, with $W$ diagonal: $s_i/z_i$ on the
# inequality rows, zero on the equalities (plus a small regularisation) — then a **step
# length** $\alpha \le 0.99$ of the largest step that keeps $s, z$ inside
# their cones. Clarabel uses Mehrotra's predictor-corrector: an affine step ($\sigma = 0$) shows
# how far the iteration could go; $\sigma$ is chosen from it; the corrected step reuses the same
# factorisation. $W$ changes at every iteration, so **every iteration factorises the KKT matrix
# anew** (here sparse $LDL^T$, QDLDL); a QP like ours takes 10–20 iterations almost regardless of
# its data, which makes interior points predictable but hard to warm-start. Clarabel embeds
# the problem homogeneously (the extra $\tau$, $\kappa$ of the log), so that infeasibility is
# detected by the same iteration. See Boyd & Vandenberghe (2004), §11.7; Nocedal & Wright
# (2006), §16.6; Goulart & Chen (2024).
#
# **Checking the stopping test by hand.** Clarabel stops when the residuals and the gap fall
# below $10^{-8}$, each normalised: the primal residual
# $\|Ax + s - b\|_\infty / \max(1, \|b\|_\infty + \|x\|_\infty + \|s\|_\infty)$, the dual
# $\|Px + q + A^Tz\|_\infty / \max(1, \|q\|_\infty + \|x\|_\infty + \|z\|_\infty)$, and the gap
# between the primal cost $\tfrac12x^TPx + q^Tx$ and the dual cost $-\tfrac12x^TPx - b^Tz$,
# relative to $\max(1, \min(|\text{primal}|, |\text{dual}|))$.

# %%
x_s, z_s, s_s = (np.asarray(v, float) for v in (solution.x, solution.z, solution.s))
P_full = P_cone.toarray()


def inf_norm(v):
    return float(np.max(np.abs(v)))


r_prim = inf_norm(A_cone @ x_s + s_s - b_cone) / max(
    1.0, inf_norm(b_cone) + inf_norm(x_s) + inf_norm(s_s))
r_dual = inf_norm(P_full @ x_s + q_cone + A_cone.T @ z_s) / max(
    1.0, inf_norm(q_cone) + inf_norm(x_s) + inf_norm(z_s))
primal, dual = 0.5 * x_s @ P_full @ x_s + q_cone @ x_s, -0.5 * x_s @ P_full @ x_s - b_cone @ z_s
gap_rel = abs(primal - dual) / max(1.0, min(abs(primal), abs(dual)))
print(f"by hand: primal residual {r_prim:.1e}, dual residual {r_dual:.1e}, gap {gap_rel:.2e};"
      f" Clarabel: {solution.r_prim:.1e}, {solution.r_dual:.1e}, {history['gap_rel'][-1]:.2e}")
assert max(r_prim, r_dual, solution.r_prim, solution.r_dual) < 1e-8
np.testing.assert_allclose([primal, dual], [solution.obj_val, solution.obj_val_dual], rtol=1e-9)
# the gap is a difference of two nearly equal costs: equal to the rounding of the costs
assert abs(gap_rel - history["gap_rel"][-1]) < 1e-12 * max(1.0, abs(primal))
assert np.all(s_s[dims.zero:] >= 0) and np.all(z_s[dims.zero:] >= 0)  # inside the cones

# %% [markdown]
# The raw solve is the controller's solve: the same objective (plus the constant $q_0$ that
# cvxpy moved out of the cone program) as the controller's backend on the same subproblem, and
# the same primal vector as its persistent solver's (`fast.x`: the smaller QP's solution with
# the eliminated auxiliaries put back).

# %%
lib = make_backend("clarabel").solve(sub)
np.testing.assert_allclose(solution.obj_val + q0, lib.value, rtol=1e-9)
np.testing.assert_allclose(x_s, fast.x, atol=1e-6)
print(f"optimal cost {lib.value:.4f} = {solution.obj_val:.4f} + q0; library: {lib.iterations} "
      f"iterations, status {lib.status}")

# %% [markdown]
# ## 3. The same QP with other solvers
#
# The controller's backends (`pmpc_edu.mpc.backends`) solve exactly the problem cvxpy compiled,
# through the same map $R$, with any of the installed solvers:
#
# * **Clarabel** and **PIQP** (a proximal interior point): 10–20 Newton steps, each a sparse
#   factorisation;
# * **DAQP**, a dual **active-set** method: it guesses the set of active rows, solves the
#   equality-constrained QP for that guess, and adds or drops one row per iteration (a rank-one
#   update of a factorisation, not a new one). It is *dense*: its set-up factorises an
#   $n\times n$ matrix, and the backend refuses QPs of more than 400 variables unless told
#   otherwise (ours has 271 after the elimination of section 1, 415 in cvxpy's program);
# * **OSQP**, an **ADMM** (operator-splitting) method: it factorises one quasi-definite matrix
#   $\begin{bmatrix} P + \sigma I & A^T \\ A & -\rho^{-1}I \end{bmatrix}$ once and then iterates
#   cheap solves with that factorisation plus projections onto $[l, u]$ — many iterations, each
#   cheap, converging linearly (Stellato et al. 2020).
#
# "Cold" below means a new solver object for every solve (set-up and solve both timed); a solve
# is compared with Clarabel's by objective and planned thrusts.

# %%
SOLVERS = ("clarabel", "piqp", "daqp", "osqp")
SOLVER_SETTINGS = {"daqp": {"max_variables": 1000}}  # dense: allow larger QPs than 400 variables


def cold_solves(sub, reference):
    """Each installed solver, cold, `repeats` times: a summary dict by solver name."""
    out = {}
    for name in SOLVERS:
        if name not in BACKENDS:
            print(f"{name}: skipped, {MISSING.get(name, 'not installed')}")
            continue
        runs = [make_backend(name, SOLVER_SETTINGS.get(name)).solve(sub) for _ in range(repeats)]
        last = runs[-1]
        ok = last.ok
        out[name] = {
            "status": last.status, "iterations": last.iterations,
            "ms": 1e3 * np.median([r.solve_time for r in runs]),
            "d_value": abs(last.value - reference.value) if ok else np.nan,
            "d_U": float(np.abs(last.U - reference.U).max()) if ok else np.nan,
        }
    for name, r in out.items():
        print(f"  {name:9s} {r['status']:12s} {r['iterations']:6d} iterations  "
              f"{r['ms']:8.2f} ms   |dJ| = {r['d_value']:.1e}   max|dF| = {r['d_U']:.1e} N")
    return out


print(f"speedbox step ({repeats} cold solves each, median solve time):")
speedbox_table = cold_solves(sub, lib)

# %% [markdown]
# Read the table as measured here. The interior points agree with each other to
# $\sim10^{-7}$ N and take about as many iterations. DAQP reaches the same plan, but its dense
# set-up on 271 variables dominates its time. **OSQP does not converge on this QP within its
# 40 000 iterations** (status `user_limit`, no plan). The reason is the exact-penalty slacks of
# the state rows: they enter the cost only linearly ($w = 10^4$ per unit, lesson 11), so along
# those directions the problem is a linear program, the part of a problem where ADMM's linear
# convergence is slowest, and a slack priced $10^4$ against multipliers of a few hundred is
# badly scaled for one fixed $\rho$. The controller would take its fallback; the closed loop on
# `speedbox` therefore runs on Clarabel.
#
# The paper's scenario has no state rows and no slacks. There, with the vehicle pushed 3 m off
# the path so that the trust region binds, the same comparison reads differently:

# %%
paper = scenarios.load("paper")
ctrl_paper = ProbabilisticNMPC(paper)
t_p = 6.0
x_p = paper.reference.preview(t_p, 1, paper.mpc.Ts)[0] + np.array([-3.0, 3.0, 0.3, 0, 0, 0])
x_p[3] = 0.8
d_p = np.asarray(paper.noise.d_mean, float)
ctrl_paper.reset(F_prev=-d_p)
step_p = ctrl_paper.step(x_p, paper.noise.R_v, d_p, t_p)
lib_p = make_backend("clarabel").solve(ctrl_paper.sub)
print(f"paper step ({repeats} cold solves each, median solve time):")
paper_table = cold_solves(ctrl_paper.sub, lib_p)
for r in paper_table.values():
    if r["status"] == "optimal":
        assert r["d_U"] < 1e-4 and r["d_value"] < 1e-6 * abs(lib_p.value)  # the same QP
print("every solver that converged found Clarabel's plan to 1e-4 N and its cost to 1e-6; "
      f"fastest cold solve here: {min(paper_table, key=lambda k: paper_table[k]['ms'])}")

# %% [markdown]
# Here OSQP converges to the same plan (its tolerance is $10^{-5}$, with solution polishing) in
# some hundred cheap iterations. Why can an active-set or ADMM solver be faster on MPC problems
# at all? An interior point pays for 10–20 factorisations of the full KKT matrix per QP,
# whatever the data. ADMM pays for one factorisation and then only triangular solves and
# projections, and it can start from the previous solution; an active-set method pays per change
# of the active set, and from the previous step's active set there are few changes. The first
# advantage depends on the problem's conditioning (the slacks above), the second on the problem
# being small or condensed: DAQP is built for dense problems with tens of variables, while ours,
# in the sparse full-space form with the states as variables, has hundreds. Which solver wins is
# therefore a measurement on the problem at hand, and it changes with warm starts:
#
# ## 4. Warm starts
#
# A receding horizon solves a sequence of similar QPs: the next step's problem is this step's,
# shifted by one stage and with a new estimate. A persistent solver can start from the previous
# solution: OSQP from the previous primal and dual vectors, DAQP from the previous active set.
# We follow the paper step for a few more steps (noise-free: the next estimate is the plan's
# predicted state) and solve each step's QP twice per solver: *warm* (the persistent backend
# that solved the previous steps) and *cold* (a new one).

# %%
n_steps = by_mode(full=10, fast=4)
warm = {name: make_backend(name, SOLVER_SETTINGS.get(name))
        for name in ("clarabel", "osqp", "daqp") if name in BACKENDS}
for name in ("osqp", "daqp"):
    if name not in BACKENDS:
        print(f"{name}: skipped, {MISSING.get(name, 'not installed')}")
for backend in warm.values():
    backend.solve(ctrl_paper.sub)  # the first step: every solver starts cold
log_warm = {name: {"warm": [], "cold": []} for name in warm}
x_k, t_k = step_p.X[1], t_p
for _ in range(n_steps):
    t_k += paper.mpc.Ts
    step_k = ctrl_paper.step(x_k, paper.noise.R_v, d_p, t_k)
    x_k = step_k.X[1]
    for name, backend in warm.items():
        log_warm[name]["warm"].append(backend.solve(ctrl_paper.sub))
        log_warm[name]["cold"].append(
            make_backend(name, SOLVER_SETTINGS.get(name)).solve(ctrl_paper.sub))
print(f"{n_steps} consecutive steps, medians:")
for name, runs in log_warm.items():
    for kind in ("cold", "warm"):
        sols = runs[kind]
        assert all(s.ok for s in sols), name
        print(f"  {name:9s} {kind}: {np.median([s.iterations for s in sols]):7.0f} iterations, "
              f"{1e3 * np.median([s.solve_time for s in sols]):7.2f} ms")
    same = max(np.abs(w.U - c.U).max() for w, c in zip(runs["warm"], runs["cold"], strict=True))
    assert same < 1e-4  # a warm start changes the path, not the answer
print("warm and cold solves give the same plans to 1e-4 N")

# %% [markdown]
# Read the medians as measured here. The interior point's iteration count is the same warm or
# cold: it starts from a point of its own, well inside the cones, whatever the previous solution
# was, so being persistent saves only its set-up. OSQP and DAQP start from the previous step's
# solution *as it is*: a step about the previous nominal plan, with the multipliers of stage
# $k$ where the new problem has the row of stage $k-1$. The new QP is posed about the shifted
# plan, so the cold start $x = 0$ already is the shifted previous plan; the warm start adds the
# previous multipliers and active set, unshifted. OSQP saves part of its iterations; DAQP's
# active set is mostly still right, so its iterations drop to a handful, but each step rewrites
# the dynamics rows, and the dense backend refactorises on every change of $A$ (its documented
# cost), which is what its time is made of at this size. (Shifting the previous primal-dual
# solution by one stage before warm-starting is a natural experiment to try.)
#
# ## 5. The price of safety
#
# Back to the speedbox step. The tightened surge row at stage $k$ reads
# $h^Tx_k \le b - m_k + s_k$, with the back-off $m_k = \kappa\sqrt{h^T\Sigma_kh}$ and the
# exact-penalty slack $s_k \ge 0$ ({eq}`eq-tightened-state`). Its multiplier $\mu_k \ge 0$ is
# the **sensitivity of the optimal cost to the row's bound**: loosening the bound by $\delta$
# lowers the optimal cost by $\mu_k\delta$ to first order (Boyd & Vandenberghe 2004, §5.6). So
# $\mu_k$ is what one unit of back-off at stage $k$ costs — the price of safety — and
# $\sum_k \mu_km_k$ predicts what the whole tightening costs. A row that does not bind has
# $\mu_k = 0$; a multiplier at the penalty $w = 10^4$ would mean the slack is in use (the row is
# violated at that price). The controller's backends return the multipliers by constraint group
# (`QPSolution.duals`, mapped from the solver's $z$ by `Subproblem.duals` with cvxpy's sign
# convention; the SQP reads them only when it iterates, so we ask for them).

# %%
sub.want_duals = True  # the real-time iteration does not read multipliers; we do
clarabel_backend = make_backend("clarabel")
sol = clarabel_backend.solve(sub)
mu_rows = sol.duals["state_rows"]  # (N, 3): surge, sway starboard, sway port
print("surge-row multipliers mu_1..mu_N:", mu_rows[:, 0].round(1))
mu_box = max(sol.duals["box_hi"].max(), sol.duals["box_lo"].max())
mu_trust = max(sol.duals["trust_hi"].max(), sol.duals["trust_lo"].max())
print(f"largest multiplier of the thrust box {mu_box:.1e}, of the trust region {mu_trust:.1e}")
assert np.all(mu_rows >= -1e-7) and np.all(mu_rows < sub.slack_weight)  # priced, not violated

fig, axs = plots.new_figure(1, 2, figsize=(10, 3.8))
plots.plot_multipliers(axs[0], mu_rows, [r.name for r in sc.state_constraints])
axs[0].set_title("multipliers of the tightened state rows")
plots.plot_multipliers(axs[1], step.margins_x[:, :1], ["surge back-off $m_k$ [m/s]"])
axs[1].set_ylabel("back-off [m/s]")
axs[1].set_title("the surge back-offs these multipliers price")
plots.show()

# %% [markdown]
# **An independent check.** If $\mu_k$ is the cost's sensitivity, a central finite difference
# of the optimal cost with respect to that row's bound must reproduce it. We move one bound by
# $\pm\delta$ through the subproblem's own writer (`write_bounds`, the same call the controller
# makes), re-solve, and compare. $\delta$ must be small enough that no other row changes
# activity.

# %%
k = int(np.argmax(mu_rows[:-1, 0]))  # the most expensive binding stage before the last
b_rows = np.array([r.upper for r in sc.state_constraints])
u_bound = sc.mpc.F_max - step.margins_u
x_bound = b_rows[None, :] - step.margins_x


def optimal_cost(x_bound):
    sub.write_bounds(stages.Bounds(step.margins_u, b_rows[None, :] - x_bound, u_bound, x_bound,
                                   False))
    out = clarabel_backend.solve(sub)
    assert out.ok
    return out.value


delta = 1e-4  # m/s
bump = np.zeros_like(x_bound)
bump[k, 0] = delta
fd = -(optimal_cost(x_bound + bump) - optimal_cost(x_bound - bump)) / (2 * delta)
print(f"stage {k + 1}: multiplier {mu_rows[k, 0]:.4f}, finite difference {fd:.4f} "
      f"(cost per m/s of bound)")
np.testing.assert_allclose(fd, mu_rows[k, 0], rtol=1e-4)

first_order = float(mu_rows[:, 0] @ step.margins_x[:, 0])
no_surge_backoff = x_bound.copy()
no_surge_backoff[:, 0] = b_rows[0]
exact = optimal_cost(x_bound) - optimal_cost(no_surge_backoff)
optimal_cost(x_bound)  # leave the subproblem as the step wrote it
print(f"the surge back-offs cost {first_order:.2f} (first order, sum mu_k m_k); re-solved "
      f"without them the optimal cost falls by {exact:.2f} (of {sol.value:.1f})")
assert 0 < exact <= first_order  # the optimal cost is convex in the bound

# %% [markdown]
# The finite difference matches the multiplier (the assertion asks for four figures). The
# first-order prediction overestimates the exact saving: the optimal cost is a convex function of
# the bounds, so its tangent lies below it, and the multipliers themselves fall as the bounds are
# loosened. The multipliers also say *where* the safety is paid for: only at the stages where the
# plan rides the tightened bound, and here most at the last stage, whose state the terminal
# weight $P_f$ prices ({eq}`eq-terminal-dare`).
#
# ## Exercises
#
# **Exercise 12.1 (code).** Write `qp_residuals(P, q, A, l, u, x, y)` for a QP in OSQP's form
# $\min \tfrac12x^TPx + q^Tx$ s.t. $l \le Ax \le u$ (equality rows have $l_i = u_i$, missing
# bounds are $\pm\infty$), with multipliers $y$ ($y_i > 0$ where the upper bound is active,
# $y_i < 0$ where the lower one is). Return three numbers, all with infinity norms:
#
# * the primal residual: how far $Ax$ lies outside $[l, u]$;
# * the dual residual: $\|Px + q + A^Ty\|_\infty$;
# * the duality gap: $|\,$primal objective $-$ dual objective$\,|$, where the dual objective is
#   $-\tfrac12x^TPx - u^Ty_+ - l^Ty_-$ with $y_+ = \max(y, 0)$, $y_- = \min(y, 0)$.
#
# The check calls it on edge cases (a solved box QP, an equality row, infinite bounds, a
# violated lower bound) and on random QPs, and compares the results with the library's; a
# wrong result gets the hint of the mistake that reproduces it.


# %%
def qp_residuals(P, q, A, l, u, x, y):
    """(primal residual, dual residual, duality gap) of (x, y) for l <= Ax <= u."""
    raise NotImplementedError  # your code


answer_1 = None  # your answer: the function, answer_1 = qp_residuals

# %%
check("12.1", answer_1)

# %% [markdown]
# **Exercise 12.2.** Tighten the chance constraint: with $\epsilon = 0.05$ instead of 0.1, the
# same step (`solver_step(eps=0.05)`) has larger back-offs. Predict, to first order from the
# surge rows' multipliers, by how much the optimal QP cost of that step would fall if every
# surge back-off were removed (in the cost's units; give at least 3 significant figures).

# %%
answer_2 = None  # your answer: a number

# %%
check("12.2", answer_2)

# %% [markdown]
# ## References
#
# * Agrawal, A., Amos, B., Barratt, S., Boyd, S., Diamond, S., Kolter, J. Z. (2019).
#   Differentiable convex optimization layers. NeurIPS 32 (disciplined parametrized programming).
# * Arnström, D., Bemporad, A., Axehill, D. (2022). A dual active-set solver for embedded
#   quadratic programming using recursive LDL^T updates. *IEEE Trans. Automatic Control*
#   67(8), 4362–4369. DOI 10.1109/TAC.2022.3176430.
# * Boyd, S., Vandenberghe, L. (2004). *Convex Optimization*. Cambridge University Press
#   (§5.6 sensitivity, §11.7 primal-dual interior-point methods).
# * Goulart, P. J., Chen, Y. (2024). Clarabel: an interior-point solver for conic programs with
#   quadratic objectives. arXiv:2405.12762.
# * Nocedal, J., Wright, S. J. (2006). *Numerical Optimization*, 2nd ed. Springer, ch. 16.
#   DOI 10.1007/978-0-387-40065-5.
# * Stellato, B., Banjac, G., Goulart, P., Bemporad, A., Boyd, S. (2020). OSQP: an operator
#   splitting solver for quadratic programs. *Mathematical Programming Computation* 12(4),
#   637–672. DOI 10.1007/s12532-020-00179-2.
