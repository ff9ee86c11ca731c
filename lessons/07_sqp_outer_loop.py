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
# # Lesson 07 — The SQP outer loop
#
# Lesson 06 solved one convex subproblem: the MPC problem with the dynamics linearised about a
# nominal plan. Its plan is optimal for the *linear* model only. Sequential quadratic
# programming (SQP) repeats the step — roll the nonlinear model along the new plan, linearise
# there, solve again — until the plan stops changing ({ref}`choice-discretisation`, {eq}`eq-ocp`;
# the paper solves its NMPC with
# MATLAB's SQP). Because the controller linearises the RK4 map *exactly*, a converged SQP point is
# a KKT point of the discrete nonlinear program
#
# $$\begin{aligned}
# \min_{\Delta F}\ & \sum_{k=1}^{N-1}\|x_k - x^{ref}_k\|_Q^2 + \sum_{k=0}^{N-1}\|\Delta F_k\|_R^2
# + \|\xi_N - \xi^{ref}_N\|_{P_f}^2\\
# \text{s.t.}\ & x_{k+1} = f_d(x_k, F_k + \hat d),\quad F_k = F_{k-1} + \Delta F_k,
# \quad |F_{k,j}| \le F_{max},
# \end{aligned}$$
#
# which CasADi + IPOPT can solve directly as a cross-check (`pmpc_edu.nlp`). You will
#
# 1. write the re-linearisation loop by hand on the library's compiled subproblem,
# 2. watch the step norm fall, iteration by iteration, and see what the trust region does,
# 3. compare the converged plan and its cost with IPOPT's solution of the NLP,
# 4. measure what one iteration (the real-time iteration) leaves on the table.
#
# Set `PMPC_FAST=1` for a shorter closed loop at the end.

# %%
import dataclasses

import cvxpy as cp
import numpy as np

from pmpc_edu import plots, scenarios
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.exercises import by_mode, check
from pmpc_edu.mpc import stages
from pmpc_edu.simulate import simulate
from pmpc_edu.tightening import NoTightening

try:  # the NLP cross-check needs casadi (the `lessons` extra installs it)
    from pmpc_edu.nlp import CasadiNMPC, discrete_cost

    HAVE_CASADI = True
except ImportError as exc:
    HAVE_CASADI = False
    print(f"casadi is not installed ({exc}); the IPOPT comparison below is skipped.")
    print('Install it with: pip install -e ".[lessons]"')

paper = scenarios.load("paper")
# no obstacles (lesson 08); a tight SQP tolerance so that "converged" means converged
sc = paper.replace(obstacles=(), mpc=dataclasses.replace(paper.mpc, tol=1e-7))
p, Ts, cfg = sc.usv, sc.mpc.Ts, sc.mpc
N = cfg.N

# The situation: the paper's start. At rest at the origin, heading 45 deg, thrust 0, and the
# observer already knows the current (d_hat = -7.5 N per thruster, lesson 09).
x_hat, F_prev, d_hat, t = sc.x0.copy(), np.zeros(4), sc.noise.d_mean.copy(), 0.0
P_hat = np.zeros((6, 6))  # with NoTightening the covariance only enters constant terms


def controller(trust_region=cfg.trust_region, max_iter=50):
    """The library's SQP with nominal bounds (NoTightening) and the given settings."""
    mpc = dataclasses.replace(cfg, trust_region=trust_region)
    return ProbabilisticNMPC(sc.replace(mpc=mpc), NoTightening(), max_iter=max_iter)


# %% [markdown]
# ## 1. The loop by hand
#
# Iteration $i$ with nominal plan $\bar U^{(i)}$ (the previous thrust held, at $i = 0$):
#
# 1. roll out $\bar x_{k+1} = f_d(\bar x_k, \bar F_k + \hat d)$;
# 2. linearise: $A_k, B_k$ = exact Jacobians of the RK4 map, $c_k = \bar x_{k+1} - A_k\bar x_k
#    - B_k\bar F_k$ (paper Eqs. (24)–(26));
# 3. solve the QP of lesson 06 → $U^{(i+1)}$;
# 4. the step norm $s_i = \max_{k,j}|U^{(i+1)}_{kj} - \bar U^{(i)}_{kj}|$; stop when
#    $s_i <$ `tol`. (The library also stops when the steps contract fast, $q = s_i/s_{i-1}
#    \le 0.1$, and the estimate $\tfrac{q}{1-q}s_i$ of the distance left is below `tol`:
#    `pmpc_edu.mpc.sqp.within_tol`. That rule is for the second-order SQP
#    (`second_order=True`), which converges fast; the Gauss–Newton loop here converges only
#    linearly and keeps the plain test.)
#
# We write the numbers into the library's compiled problem `ctrl.sub` (the same QP as lesson 06)
# with its typed writers (`write_initial`, `write_reference`, `write_dynamics`, ...) and take
# every full step — no safeguard yet.

# %%
ctrl = controller(trust_region=1e3)  # a trust region so wide it never binds: full steps
sub = ctrl.sub
reference = stages.preview_reference(sc, t, x_hat[2], d_hat)  # x_ref and xi_ref (lesson 06)
sub.write_initial(x_hat, F_prev)
sub.write_reference(reference)
# the nominal box |F| <= F_max: no covariance, no tightening (lesson 04)
sub.write_bounds(stages.tighten(stages.no_uncertainty(N), NoTightening(), cfg.eps, cfg.F_max))

U_bar = np.tile(F_prev, (N, 1))
steps_hand = []
for i in range(8):
    X_bar = stages.rollout(x_hat, U_bar, d_hat, p, Ts)  # 1. rollout (lesson 06)
    lin = stages.linearise_plan(X_bar, U_bar, d_hat, p, Ts)  # 2. linearise: A, B, c
    sub.write_dynamics(lin)
    sub.write_trust_region(U_bar, 1e3)
    sub.problem.solve(solver=cp.CLARABEL)  # 3. the QP
    assert sub.problem.status == "optimal"
    steps_hand.append(np.max(np.abs(sub.U.value - U_bar)))  # 4. step norm
    U_bar = np.array(sub.U.value)
    print(f"iteration {i + 1}: step norm {steps_hand[-1]:.2e} N")

# %% [markdown]
# The library's `step` runs the same loop (plus the safeguards of the next section) and reports
# the step norms in `StepResult.step_norms`. With the wide trust region every step is accepted,
# so the sequences agree:

# %%
res_full = controller(trust_region=1e3).step(x_hat, P_hat, d_hat, t)
print(res_full.status, "after", res_full.iterations, "iterations")
np.testing.assert_allclose(res_full.step_norms[:5], steps_hand[:5], rtol=1e-3, atol=1e-6)
print("first five step norms match the hand loop")

# %% [markdown]
# The step norm falls by a roughly constant factor per iteration: **linear convergence**. The QP
# uses the Hessian of the cost only; the curvature of the dynamics (the second derivatives of
# $f_d$) never enters it. This "constrained Gauss–Newton" SQP converges fast when the problem is
# nearly linear along the solution and more slowly when it is not, but each iteration is a
# cheap convex QP.
#
# ## 2. The trust region: a safeguard
#
# Far from the solution a full step can make things worse: the linear model is only good near
# its linearisation point. The library therefore limits each step to a box
# $|F_k - \bar F_k| \le \Delta$ (written into the QP's parameters; as it bounds the same
# thrusts as the tightened box, the QP carries their intersection, per thrust the tighter
# bound on each side) and accepts a step only if it lowers the
# *true* cost of the plan, evaluated along the nonlinear rollout. After a full accepted step
# ($s_i \approx \Delta$) $\Delta$ doubles (up to 8 times its initial value); after a rejected
# step it halves (the docstring of `ProbabilisticNMPC.step`). The scenario's default is
# $\Delta$ = `cfg.trust_region`.

# %%
radii = [1.0, 3.0, cfg.trust_region, 1e3]
runs = {}
for radius in radii:
    runs[radius] = controller(trust_region=radius).step(x_hat, P_hat, d_hat, t)
    r = runs[radius]
    print(
        f"Delta = {radius:6g} N: {r.status}, {r.iterations:2d} iterations, first steps",
        np.round(r.step_norms[:5], 3),
    )
    assert r.status == "converged"
    np.testing.assert_allclose(r.U, res_full.U, atol=1e-4)  # the same solution every time
print("every trust region converges to the same plan")

fig, ax = plots.new_figure()
plots.plot_step_norms(ax, {f"Delta = {r:g} N": runs[r].step_norms for r in radii}, tol=cfg.tol)
ax.set_title("SQP step norm (paper start)")
plots.show()

# %% [markdown]
# A small $\Delta$ spends its first iterations growing ($1, 2, 4, 8$ N): it is cautious where
# it does not need to be. Near the solution the trust region no longer binds and every curve
# shows the same linear rate.
#
# ## 3. Against a full NLP solve (CasADi + IPOPT)
#
# `CasadiNMPC(ctrl)` builds the NLP above with the same RK4 model, weights, terminal weight and
# reference, and IPOPT solves it as one nonlinear program. `discrete_cost` evaluates that NLP's
# cost for any plan. A converged SQP point is a KKT point of the same NLP, so — unless the
# problem has several local minima — the two must agree to the solvers' tolerances.

# %%
ctrl_sqp = controller()
res_conv = ctrl_sqp.step(x_hat, P_hat, d_hat, t)
res_rti = controller(max_iter=1).step(x_hat, P_hat, d_hat, t)  # one iteration only
if HAVE_CASADI:
    nlp = CasadiNMPC(ctrl_sqp)
    U_ipopt, X_ipopt, info = nlp.solve(x_hat, F_prev, d_hat, t)
    assert info["success"], info
    J = {
        "SQP, 1 iteration": discrete_cost(ctrl_sqp, x_hat, F_prev, d_hat, t, res_rti.U),
        "SQP, converged": discrete_cost(ctrl_sqp, x_hat, F_prev, d_hat, t, res_conv.U),
        "IPOPT": discrete_cost(ctrl_sqp, x_hat, F_prev, d_hat, t, U_ipopt),
    }
    for name, value in J.items():
        print(f"{name:17s} cost {value:12.6f}")
    print(
        f"IPOPT: {info['iter_count']} iterations; max |U_SQP - U_IPOPT| = "
        f"{np.abs(res_conv.U - U_ipopt).max():.1e} N"
    )
    np.testing.assert_allclose(J["SQP, converged"], J["IPOPT"], rtol=1e-6)
    np.testing.assert_allclose(res_conv.U, U_ipopt, atol=1e-3)
    assert J["SQP, 1 iteration"] > J["SQP, converged"]
else:
    print("skipped: casadi is not installed")

# %%
fig, ax = plots.new_figure()
plots.plot_thrust_plan(ax, res_conv.U, Ts, bound=cfg.F_max, label="SQP converged")
if HAVE_CASADI:
    plots.plot_thrust_plan(ax, U_ipopt, Ts, label="IPOPT", ls="--", lw=2, alpha=0.6)
plots.plot_thrust_plan(ax, res_rti.U, Ts, label="1 iteration", ls=":", alpha=0.8)
ax.set_title("thrust plans at the paper start")
plots.show()

# %% [markdown]
# ## 4. One iteration per step in closed loop
#
# At the start the nominal plan (zero thrust held) is far from the optimum, so one iteration
# leaves a visible gap. In closed loop, though, each step starts from the *shifted previous
# plan*: the iterations continue across the control steps while the problem moves on. The
# scenario caps the SQP at `cfg.max_iter` iterations per step, and one iteration per step (the
# real-time iteration, RTI) is common in practice. Two closed loops with the same noise
# (common random numbers) tell how much the extra iterations buy:

# %%
T_run = by_mode(full=4.0, fast=1.5)
loops = {n_it: simulate(sc, controller(max_iter=n_it), seed=0, T_sim=T_run) for n_it in (1, 20)}
for n_it, loop in loops.items():
    print(f"max_iter = {n_it:2d}: {loop.iterations.mean():.1f} SQP iterations per step on average")
dx = np.abs(loops[1].x[:, :2] - loops[20].x[:, :2]).max()
dF = np.abs(loops[1].F - loops[20].F).max()
print(f"RTI vs converged: positions differ by at most {dx:.1e} m, thrusts by {dF:.2f} N")
assert dx < 0.05 and dF < 1.0

fig, ax = plots.new_figure()
plots.plot_signals(
    ax,
    loops[1].t[:-1],
    {f"F{j + 1}": loops[1].F[:, j] - loops[20].F[:, j] for j in range(4)},
    ylabel="F(max_iter = 1) - F(max_iter = 20) [N]",
)
ax.set_title("closed loop: one iteration vs converged")
plots.show()

# %% [markdown]
# ## Exercise
#
# **Exercise 07.1 (code).** Package steps 1 and 2 of the loop of §1 as a function:
# `linearise_plan(x0, U_bar, d_hat, p, Ts)` rolls the nominal plan `U_bar` (N, 4) out from
# `x0` with the disturbance estimate `d_hat` (4,) added to the thrust, and returns
# `(A, B, c)` of shapes (N, 6, 6), (N, 6, 4), (N, 6) such that
# $x_{k+1} \approx A_kx_k + B_kF_k + c_k$ is exact along the rollout, where $F_k$ is the
# commanded thrust (the QP's variable, without $\hat d$). You may call `discretize.rk4_step`
# and `discretize.rk4_linearise`.
# The check calls your function on edge cases and on random cases and compares every
# result with the library; a wrong result gets the hint of the mistake that reproduces it.

# %%
def linearise_plan(x0, U_bar, d_hat, p, Ts):
    """(A, B, c) of the linearisation of the RK4 map along the rollout of U_bar."""
    raise NotImplementedError  # your code


answer_1 = None  # your answer: the function, answer_1 = linearise_plan

# %%
check("07.1", answer_1, p=p)
