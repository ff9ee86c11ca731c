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
# # Lesson 13 — Stochastic-MPC concepts
#
# Lessons 03–11 built the controller piece by piece. This lesson steps back and asks five
# questions a control engineer asks of any stochastic MPC, and answers each one by measuring
# the controller of this course:
#
# 1. **Why is the tightened problem still a QP?** The back-offs $\kappa\sqrt{h^T\Sigma h}$ look
#    nonlinear, yet the subproblem stays a convex QP — because the ancillary gains are fixed.
# 2. **Individual or joint?** Each row has its own $\varepsilon$; a two-sided box can then be
#    left with probability up to $2\varepsilon$. Bonferroni splits $\varepsilon$
#    ({eq}`eq-bonferroni`); a seeded Monte Carlo measures both ways.
# 3. **Recursive feasibility.** The noise is unbounded, so a hard tightened problem can become
#    infeasible; what the soft constraints do about it, and what they give up.
# 4. **The ancillary gain models re-planning.** It is never applied; the closed loop applies
#    re-solved plans. Is the covariance it predicts the one re-planning realises?
# 5. **One SQP iteration per step.** Why `max_iter = 1` is the default, and what converging
#    the SQP at every step buys, measured.
#
# **You will be able to:** show that a formulation change only moves the bound vector of the
# compiled QP; explain why optimising the feedback gain would make the problem nonconvex;
# compute Bonferroni-split back-offs and predict the joint violation probability of a box;
# tell a tightening that is infeasible from a QP that is infeasible; relate the ancillary gain
# to the first move of the re-solved plan; read the RTI-vs-converged trade-off in IAE and time.
#
# **Prerequisites:** lessons 03 (covariance propagation, the ancillary gain), 04 (chance
# constraints), 06 (the DPP subproblem), 07 (the SQP loop) and 11 (the conditional violation
# statistic, `speedbox`).
#
# Set `PMPC_FAST=1` for few, short runs: the Monte Carlo rates are then rough (read the
# intervals and the counts n).

# %%
import dataclasses

import cvxpy as cp
import numpy as np
from scipy import stats

from pmpc_edu import covariance, discretize, metrics, plots, scenarios
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.exercises import by_mode, check
from pmpc_edu.montecarlo import run_seed
from pmpc_edu.mpc import stages
from pmpc_edu.mpc.formulation import Formulation
from pmpc_edu.simulate import simulate
from pmpc_edu.tightening import Gaussian, bonferroni_eps

rng = np.random.default_rng(13)  # every random draw of the lesson comes from this generator
box = scenarios.load("speedbox")  # u <= 1.2 m/s, |v| <= 0.2 m/s on the paper's ramp
eps = box.mpc.eps
print(f"scenario {box.name!r}: eps = {eps}, N = {box.mpc.N}, Ts = {box.mpc.Ts} s")
for row in box.state_constraints:
    print(f"  state row {row.name:15s} h = {row.h}, h^T x <= {row.upper}")

# %% [markdown]
# ## 1. Why the tightened problem is still a QP
#
# Inside one SQP iteration the controller first computes, from the *nominal* plan, the
# ancillary gains $K_k$ by a backward Riccati recursion ({eq}`eq-ancillary-riccati`), then the
# covariances $\Sigma_{k+1} = (A_k + B_kK_k)\Sigma_k(A_k + B_kK_k)^T + B^d_kW_dB_k^{dT}$
# ({eq}`eq-covariance-recursion`), and only then solves the QP. So when the solver runs,
# $\kappa(\varepsilon)\sqrt{h^T\Sigma_kh}$ is a **number**: the tightened rows
# ({eq}`eq-tightened-state`, {eq}`eq-tightened-input`)
#
# $$h^Tx_k \le b - \kappa(\varepsilon)\sqrt{h^T\Sigma_kh}$$
#
# are linear inequalities with a shifted right-hand side, written into `cvxpy.Parameter`s.
# Three checks on the compiled subproblem of `speedbox`: it is DPP (compiled once), it is a
# QP, and its cone data — Clarabel's $\min \tfrac12 z^TPz + c^Tz$ s.t. $Az + s = b$,
# $s \in \mathcal K$ — change only in $b$ when $\varepsilon$ changes.

# %%
ctrl = ProbabilisticNMPC(box, formulation=Formulation.paper(tightening=Gaussian()))
problem = ctrl.sub.problem
assert problem.is_dcp(dpp=True) and problem.is_qp()
P0 = np.asarray(box.noise.R_v)  # a first estimate: as uncertain as one measurement
data, steps = {}, {}
for e in (eps, 0.02):
    ctrl.set_formulation(dataclasses.replace(ctrl.formulation, eps=e))  # data only
    ctrl.reset()
    steps[e] = ctrl.step(box.x0, P0, box.noise.d_mean, 0.0)
    data[e] = problem.get_problem_data(cp.CLARABEL)[0]
a, b = data[eps], data[0.02]
print(f"cones: {a['dims']}".replace("\n", " "))
print(f"{a['P'].shape[0]} variables, {a['A'].shape[0]} rows")
for key in ("P", "A", "c"):
    change = abs(a[key] - b[key]).max()
    print(f"  eps {eps} -> 0.02: max change of {key} = {change:.1e}")
    assert change == 0.0
db = b["b"] - a["b"]
changed = db[db != 0.0]
print(f"  b: {changed.size} of {db.size} entries change")

# %% [markdown]
# By hand: the entries of $b$ that moved are exactly the back-offs' changes, with a minus sign
# (a larger back-off, a smaller bound) — the state rows', and the thrust box's where the box is
# the tighter bound of a thrust row. (The subproblem bounds each thrust once, by the tighter of
# the box and the SQP's trust region, lesson 07; `sub.box_tighter` says which one it is. At this
# first step the trust region, 10 N about the initial thrust, is the tighter everywhere.)

# %%
r1, r2 = steps[eps], steps[0.02]
upper, lower = ctrl.sub.box_tighter
du = r2.margins_u - r1.margins_u
d_margin = np.concatenate([(r2.margins_x - r1.margins_x).ravel(), du[upper], du[lower]])
d_margin = d_margin[d_margin != 0.0]
np.testing.assert_allclose(np.sort(-changed), np.sort(d_margin), rtol=1e-9, atol=1e-12)
kap = Gaussian().kappa
np.testing.assert_allclose(r2.margins_x, kap(0.02) / kap(eps) * r1.margins_x, rtol=1e-9)
print(f"the {changed.size} changes of b = minus the changes of the back-offs (by hand)")

# %% [markdown]
# **Were the gain a decision variable** the picture would change. With $K_k$ optimised in the
# QP, $\Sigma_1 = (A_0 + B_0K_0)\Sigma_0(A_0 + B_0K_0)^T + W$ is quadratic in $K_0$,
# $\Sigma_2$ multiplies a quadratic in $K_1$ by one in $K_0$, and the back-off
# $\sqrt{h^T\Sigma_kh}$ is a product of decision variables: a bilinear, nonconvex program.
# A scalar example, $x_{k+1} = (1 + k_i)x_k$ with $\sigma_0 = 1$ and no noise: $\sigma_2^2 =
# (1 + k_0)^2(1 + k_1)^2$ is 0 at $(k_0, k_1) = (-1, 1)$ and at $(1, -1)$ but 1 at their
# midpoint — not convex:

# %%
def var2(k0, k1):
    return (1 + k0) ** 2 * (1 + k1) ** 2  # sigma_2^2 of x_{k+1} = (1 + k_i) x_k, sigma_0 = 1


ends, mid = (var2(-1.0, 1.0), var2(1.0, -1.0)), var2(0.0, 0.0)
assert mid > max(ends)  # above the chord: a convex function never is
print(f"sigma_2^2 at the ends {ends}, at the midpoint {mid}")

# %% [markdown]
# Stochastic MPC therefore either **fixes** the feedback offline or outside the QP (this
# controller, and the tube/indirect-feedback schemes reviewed by Mesbah 2016 and by Farina,
# Giulioni and Scattolini 2016), or changes the parametrisation: a feedback on the *past
# disturbances* (affine disturbance feedback, Goulart, Kerrigan and Maciejowski 2006) makes the
# predicted states affine in the decision variables, and the Gaussian or Cantelli back-offs
# become second-order cones — convex, but a larger SOCP instead of a QP of the nominal size.
#
# ## 2. Individual against joint chance constraints ({eq}`eq-bonferroni`)
#
# Each row of a box is its own chance constraint with $\varepsilon$. The two sides of
# $|v| \le v_{max}$ are disjoint events, so the probability of leaving the box is the *sum*
# of the two: up to $2\varepsilon$ when both sides bind. `Formulation(joint=True)` makes the
# $r$ state rows of a stage one joint chance constraint by Boole's inequality: each row gets
# $\varepsilon/r$ (`tightening.bonferroni_eps`).
#
# **The worst case, by sampling.** A Gaussian scalar in a box exactly as wide as its
# back-offs: the mean, at the centre, sits on both tightened bounds at once.

# %%
n_draw = by_mode(full=400_000, fast=100_000)
z = rng.standard_normal(n_draw)  # sigma = 1
H_box, S_box = np.array([[1.0], [-1.0]]), np.eye(1)
narrow = {}
for joint in (False, True):
    half = Gaussian().margin(H_box, S_box, eps, joint=joint)[0]  # box half-width = back-off
    k = int(np.sum(np.abs(z) > half))
    narrow[joint] = (k / n_draw, *metrics.clopper_pearson(k, n_draw))
    print(f"joint={joint!s:5s}: half-width {half:.4f} sigma, Pr(|z| > half) = {k / n_draw:.4f} "
          f"[{narrow[joint][1]:.4f}, {narrow[joint][2]:.4f}]")
np.testing.assert_allclose(Gaussian().margin(H_box, S_box, eps, joint=True)[0],
                           stats.norm.ppf(1 - eps / 2))  # fmt: skip
assert narrow[False][1] < 2 * eps < narrow[False][2]  # individual rows: 2 eps
assert narrow[True][1] < eps < narrow[True][2]  # Bonferroni: eps (exact for disjoint sides)

# %% [markdown]
# The alternative is **one ellipsoidal back-off**: require the $1 - \varepsilon$ confidence
# ellipsoid of the state, $\{(z - \bar z)^T\Sigma^{-1}(z - \bar z) \le \chi^2_n(1 -
# \varepsilon)\}$, to lie inside the polytope, i.e. back every row off by
# $\sqrt{\chi^2_n(1-\varepsilon)}\sqrt{h^T\Sigma h}$. One set for all rows, and no split to
# choose — but $n$ is the state's dimension, not the number of rows:

# %%
n_state = 6
kappas = {"individual, Phi^-1(1 - eps)": Gaussian().kappa(eps),
          "Bonferroni, r = 3 rows": Gaussian().kappa(bonferroni_eps(eps, 3)),
          "ellipsoid, n = 6": float(np.sqrt(stats.chi2.ppf(1 - eps, n_state)))}  # fmt: skip
for name, k in kappas.items():
    print(f"  kappa {name:28s} {k:.3f}")
assert kappas["ellipsoid, n = 6"] > kappas["Bonferroni, r = 3 rows"]

# %% [markdown]
# **On `speedbox`**, in closed loop. Its three rows at a stage (surge, and the two sides of the
# sway box) form the joint group, so `joint=True` tightens each with $\varepsilon/3$. Before
# the loop, one step from the start checks the split by hand:

# %%
forms = {joint: Formulation.paper(tightening=Gaussian(), joint=joint) for joint in (False, True)}
first = {}
for joint, form in forms.items():
    c = ProbabilisticNMPC(box, formulation=form)
    first[joint] = c.step(box.x0, P0, box.noise.d_mean, 0.0)
ratio = Gaussian().kappa(eps / 3) / Gaussian().kappa(eps)
np.testing.assert_allclose(first[True].margins_x, ratio * first[False].margins_x, rtol=1e-9)
print(f"joint=True: every state back-off x {ratio:.3f} = kappa(eps/3) / kappa(eps)")

# %% [markdown]
# Now a small seeded campaign, the same noise both ways (run $i$ uses
# `montecarlo.run_seed(0, i)`). The statistic is the project's
# ({ref}`choice-violation-statistic`): per step after the 6 s start-up (`metrics.BURN_IN`), the
# pair $|v| \le 0.2$ is a **trial** when either sway row binds at stage 1 in the plan
# (`metrics.stage1_records`), and an **event** when the realised $x_{k+1}$ leaves the box; the
# rate is pooled over runs with a between-runs interval (`metrics.conditional_rate`).
#
# Beside it, an **independent check of the margin**: at the same binding steps, draw $v$ from
# the Gaussian the plan predicted, $\mathcal N(\bar v_1, \sigma_1^2)$ (`X1`, `sigma_rows1`),
# and count the draws outside the box — the rate the model promises.

# %%
runs, T_mc = by_mode(full=8, fast=2), by_mode(full=30.0, fast=12.0)
names = [r.name for r in box.state_constraints]
pair = [names.index("sway_starboard"), names.index("sway_port")]
n_model = 2000  # draws per binding step
camp = {}
for joint, form in forms.items():
    c = ProbabilisticNMPC(box, formulation=form)
    k_run, n_run, z_bind, sd_bind, k_mod, n_mod = [], [], [], [], 0, 0
    for i in range(runs):
        res = simulate(box, c, run_seed(0, i), T_sim=T_mc, progress=False)
        rec = metrics.stage1_records(res, box)
        late = rec["t"] >= metrics.BURN_IN
        bind = rec["binding"][late][:, pair].any(axis=1)
        out = rec["violated"][late][:, pair].any(axis=1)  # |v_{k+1}| > 0.2
        k_run.append(int(np.sum(bind & out)))
        n_run.append(int(np.sum(bind)))
        counts = metrics.stage1_counts(res, box)["rows"]  # the library's per-row counts
        for j in pair:
            b_j, o_j = rec["binding"][late][:, j], rec["violated"][late][:, j]
            assert counts[names[j]]["binding"] == int(b_j.sum())
            assert counts[names[j]]["binding_violations"] == int((b_j & o_j).sum())
        z_bind.append(rec["z"][late][:, pair[0]][bind])
        v_bar = res.X1[late][bind, 4]  # the plan's stage-1 sway velocity
        sig = res.sigma_rows1[late][bind, pair[0]]
        sd_bind.append(sig)
        v = v_bar[:, None] + sig[:, None] * rng.standard_normal((v_bar.size, n_model))
        k_mod += int(np.sum(np.abs(v) > box.state_constraints[pair[0]].upper))
        n_mod += v.size
    camp[joint] = {"loop": metrics.conditional_rate(k_run, n_run), "k": k_run, "n": n_run,
                   "model": (k_mod / n_mod, *metrics.clopper_pearson(k_mod, n_mod)),
                   "z": np.concatenate(z_bind), "sd": np.median(np.concatenate(sd_bind))}
print(f"{runs} runs x {T_mc:g} s each way, Gaussian, eps = {eps}")
for joint, cm in camp.items():
    lp = cm["loop"]
    ci = ["n/a" if v is None else f"{v:.3f}" for v in lp["ci95"]]
    print(f"joint={joint!s:5s} closed loop {lp['rate']:.3f} [{ci[0]}, {ci[1]}] "
          f"(n = {lp['n']}, events per run {cm['k']}); model {cm['model'][0]:.4f}; "
          f"one-step z of the sway row at binding: mean {cm['z'].mean():+.2f}, "
          f"sd {cm['z'].std(ddof=1):.2f}; predicted sd (median) {100 * cm['sd']:.2f} cm/s")
assert abs(camp[False]["model"][0] - eps) < 0.01  # the mean on its tightened bound: eps
assert abs(camp[True]["model"][0] - eps / 3) < 0.01  # joint=True: eps / 3 for this row

# %%
groups = ["narrow box (both sides bind)", "speedbox: model, one step", "speedbox: closed loop"]
series = ["individual rows", "joint=True (Bonferroni)"]
rate, lo, hi = (np.zeros((3, 2)) for _ in range(3))
for j, joint in enumerate((False, True)):
    lp = camp[joint]["loop"]
    loop = (lp["rate"], *[lp["rate"] if v is None else v for v in lp["ci95"]])
    for g, entry in enumerate((narrow[joint], camp[joint]["model"], loop)):
        rate[g, j], lo[g, j], hi[g, j] = entry
fig, ax = plots.new_figure(figsize=(9.0, 4.5))
plots.plot_rate_intervals(ax, rate, lo, hi, groups=groups, series=series, eps=eps)
ax.set_ylabel("rate of leaving the box |v| <= v_max")
ax.set_title("individual vs joint chance constraints")
plots.show()

# %% [markdown]
# How to read it:
#
# * **The narrow box** shows the $2\varepsilon$: individual rows leave the box with
#   probability $2\varepsilon$; Bonferroni with $r = 2$ brings it to $\varepsilon$, exactly
#   (the two sides cannot both be violated, so Boole's bound is an equality).
# * **On `speedbox` only one side binds** (the current pushes the hull to starboard, and the
#   box is 40 cm/s wide against a predicted spread under 1 cm/s), so in the model individual
#   rows leave the box with about $\varepsilon$, and `joint=True` with about
#   $\varepsilon/3$ — more than the pair needs: the split also pays for the surge row, which
#   belongs to the same stage.
# * **The closed loop** is measured on few binding trials (the counts n above: a few dozen in
#   fast mode, a few hundred in full mode), so read the interval, not the point: the events
#   cluster in a few runs. Where it sits below the model, the one-step errors at the binding
#   steps say why: a z mean below 0 or an sd below 1 means the realised errors are smaller, or
#   pushed inwards, compared with the predicted Gaussian, and the same back-off then covers
#   more than $1 - \varepsilon$. The project's larger measurements (docs/montecarlo.md): the
#   starboard sway row with individual rows, 0.102 [0.082, 0.122] given binding over 100 runs
#   (z sd 1.00 over all rows); the pair over 20 runs, 0.062 [0.026, 0.099] with individual rows
#   against 0.019 [0.004, 0.033] with `joint=True` (the model: 0.1 and 0.033).
#
# ## 3. Recursive feasibility and soft constraints
#
# A hard tightened problem is **recursively feasible** if feasibility now implies feasibility
# at the next step whatever the noise does. With an unbounded (Gaussian) disturbance that
# cannot hold: some realisation pushes the state where no input meets the tightened row at
# stage 1. Take a state from the closed loop above and push its sway velocity outwards; solve
# the controller's QP, and the same QP with its state-row slacks forced to zero (the hard
# problem), on the same parameters:

# %%
kk = int(np.searchsorted(res.t, 9.0))  # a step of the last run of the campaign
x_k, F_k, d_k, t_k = res.x_hat[kk].copy(), res.F[kk - 1].copy(), res.d_hat[kk], res.t[kk]
c3 = ProbabilisticNMPC(box, formulation=forms[False])
sub = c3.sub
soft_hard = {}
for v in (x_k[4], 0.25, 0.3):
    x = x_k.copy()
    x[4] = v
    c3.reset(F_prev=F_k)
    step = c3.step(x, np.zeros((6, 6)), d_k, t_k)  # a known state: P_hat = 0
    slack = np.array(sub.state_slack.value)
    hard = cp.Problem(sub.problem.objective, sub.problem.constraints + [sub.state_slack == 0])
    hard.solve(solver=cp.CLARABEL)
    gap = np.abs(np.asarray(sub.U.value) - step.U).max() if hard.status == "optimal" else None
    soft_hard[v] = (hard.status, slack, gap)
    print(f"v = {v:.3f} m/s: soft QP {step.status}, largest slack {slack.max():.4f} m/s, planned"
          f" v_1 = {step.X[1, 4]:.4f}; hard QP {hard.status}"
          + ("" if gap is None else f", plans differ by {gap:.1e} N"))
status0, slack0, gap0 = soft_hard[x_k[4]]
assert status0 == "optimal" and gap0 < 1e-4 and slack0.max() < 1e-8  # soft = hard if feasible
status3, slack3, _ = soft_hard[0.3]
assert status3.startswith("infeasible") and slack3[0].max() > 1e-3
print(f"price of the planned violation: slack_weight x slack = "
      f"{sub.slack_weight:g} x {slack3.sum():.4f} = {sub.slack_weight * slack3.sum():.1f}")

# %% [markdown]
# At $v = 0.25$ m/s (already outside the box) one step of thrust still brings $v_1$ inside the
# tightened bound; at $0.3$ m/s it cannot, and the hard QP is infeasible. The controller's
# rows are **soft** — $h^Tx_k \le b - \text{margin} + s_k$, $s_k \ge 0$, with
# `slack_weight` $\cdot\sum s$ in the cost (an exact $L_1$ penalty, {eq}`eq-sqp-merit`): when
# the hard problem is feasible the soft one has the same solution (the first line above), and
# when it is not, the controller still returns a plan, the one that leaves the row by the least
# priced amount.
#
# What that gives up: the guarantee. A violation is **priced, not forbidden** — the plan above
# *plans* to be outside the box at stage 1, and no statement "the constraints hold with
# probability $1-\varepsilon$ at every future step" survives. A second kind of failure comes
# from the margins themselves: when the predicted spread is so large that the two tightened
# sides of the box cross, no mean satisfies both, whatever the state (`Bounds.infeasible`, the
# step's status `tightening_infeasible`). An estimate 100 times as uncertain as a measurement:

# %%
c3.reset()
wide = c3.step(box.x0, 100.0 * P0, box.noise.d_mean, 0.0)
star, port = (box.state_constraints[j] for j in pair)
upper = star.upper - wide.margins_x[:, pair[0]]  # tightened bounds on v at stages 1..N
lower = -(port.upper - wide.margins_x[:, pair[1]])
empty = upper < lower
print(f"status {wide.status!r}; the tightened interval for v is empty at stages "
      f"{(np.nonzero(empty)[0] + 1).tolist()}")
assert wide.status == "tightening_infeasible" and empty.any() == wide.tightening_infeasible

fig, ax = plots.new_figure()
j = np.arange(1, box.mpc.N + 1)
plots.plot_curves(ax, j, {"upper tightened bound": upper, "lower tightened bound": lower},
                  xlabel="prediction stage j", ylabel="sway velocity v [m/s]", marker=".")
plots.plot_curves(ax, j, {"plan": wide.X[1:, 4]}, color="k", ls=":")
ax.set_title("P_hat = 100 R_v: the tightened bounds cross")
plots.show()

# %% [markdown]
# **What would restore recursive feasibility.** For *bounded* disturbances, tighten the
# constraints with the disturbance's support and end the horizon in a robust positively
# invariant terminal set, so that the shifted previous plan (with the ancillary feedback)
# is always feasible: Lorenzen, Dabbene, Tempo and Allgöwer (2017) do this for chance
# constraints with a first-step constraint that keeps the next problem feasible. For
# *unbounded* noise, keep the problem feasible by construction: predict from the previous
# plan's nominal state instead of the measurement (indirect feedback, Hewing, Wabersich and
# Zeilinger 2020) or choose the initial state of the prediction as a decision variable
# (the schemes reviewed by Farina, Giulioni and Scattolini 2016). This course's controller
# does neither: its terminal set ({eq}`eq-terminal-set`) is optional and soft too, its state
# rows are soft, and it counts what happens (slacks, `tightening_infeasible`, fallbacks).
#
# ## 4. The ancillary gain as a model of re-planning
#
# The gains $K_k$ of {eq}`eq-ancillary-riccati` are **never applied**: the closed loop applies
# the first thrust of a plan re-solved from the new state at every step. They are the
# controller's *model* of that re-planning: if the plan is re-made from wherever the state
# turns out to be, its error $\tilde x$ is corrected roughly like $\Delta F = K_k\tilde\xi$,
# and the covariance propagated with $K$ ({eq}`eq-covariance-recursion`) is the spread of
# the re-planned loop. Open loop ($K = 0$) it is the spread of a plan that is *not* re-made.
#
# The test: the paper's vehicle on its ramp (no obstacles), $M$ closed loops of one horizon
# ($N$ steps) from the same estimate, with a true start drawn from $\mathcal N(\hat x, \hat P)$,
# $\hat P = R_v$, the true state fed back, and fresh disturbances: the realised spread against
# both propagations.

# %%
paper = scenarios.load("paper")
sc = paper.replace(obstacles=())
p, Ts, N = sc.usv, sc.mpc.Ts, sc.mpc.N
d_mean, W_d = np.asarray(sc.noise.d_mean), np.asarray(sc.noise.W_d)
warm = simulate(sc, ProbabilisticNMPC(sc), seed=1, T_sim=20.0, progress=False)
k0 = len(warm.F)  # the last sample: on the ramp, at 20 s
x_start, F_start, t_start = warm.x[k0], warm.F[k0 - 1], warm.t[k0]
P0 = np.asarray(sc.noise.R_v)
c4 = ProbabilisticNMPC(sc)
c4.reset(F_prev=F_start)
plan = c4.step(x_start, P0, d_mean, t_start)

# by hand: the gains and both propagations along the same linearisation (the first nominal
# holds F_prev, lesson 07)
U_bar = np.tile(F_start, (N, 1))
lin = stages.linearise_plan(stages.rollout(x_start, U_bar, d_mean, p, Ts), U_bar, d_mean, p, Ts)
A_aug, B_aug = discretize.augment(lin.A, lin.B)
K_anc, _ = covariance.riccati_recursion(A_aug, B_aug, c4.Q_xi, c4.R, c4.P_f)
Bd_aug = covariance.disturbance_input_aug(lin.B)


def propagate(K, Sigma0_x):
    """State covariances (N+1, 6, 6) from Sigma0_x under the gains K (N, 4, 10)."""
    S = covariance.propagate(A_aug, B_aug, K, covariance.initial_covariance(Sigma0_x), Bd_aug,
                             W_d)  # fmt: skip
    return S[:, :6, :6]


np.testing.assert_allclose(propagate(K_anc, P0), plan.Sigma_x, rtol=1e-9, atol=1e-15)
print("propagated with K_anc by hand = the controller's Sigma_x")

# %% [markdown]
# First, is $K_0$ what re-planning does to the *first* move? Re-solve the step from shifted
# true states $x_0 = \hat x + \tilde x_0$: the change of the first thrust against
# $K_0\tilde\xi_0$, $\tilde\xi_0 = (\tilde x_0, 0)$. (Without active constraints the QP is a
# finite-horizon LQ problem with the same weights, whose first move's sensitivity *is* $K_0$;
# the rest is the nonlinearity of the model.)

# %%
M = by_mode(full=100, fast=24)
X_mc = np.empty((N + 1, M, 6))
dF_mpc, dF_K = [], []
for m in range(M):
    c4.reset(F_prev=F_start)
    x = rng.multivariate_normal(x_start, P0)
    X_mc[0, m] = x
    for k in range(N):
        res4 = c4.step(x, P0, d_mean, t_start + k * Ts)  # re-plan from the true state
        if k == 0:
            dF_mpc.append(res4.F - plan.F)
            dF_K.append(K_anc[0] @ np.concatenate([x - x_start, np.zeros(4)]))
        d = rng.multivariate_normal(d_mean, W_d)
        x = discretize.rk4_step(x, res4.F, d, p, Ts, substeps=sc.plant_substeps)
        X_mc[k + 1, m] = x
dF_mpc, dF_K = np.array(dF_mpc), np.array(dF_K)
rel = np.linalg.norm(dF_mpc - dF_K) / np.linalg.norm(dF_K)
print(f"first move: |F(x_0) - F(x_hat) - K_0 xi_0| / |K_0 xi_0| = {rel:.3f} over {M} starts")
assert rel < 0.15

# %% [markdown]
# Then the spread along the horizon. Both propagations start from the Monte Carlo's own
# initial sample covariance, so the comparison is about the horizon, not about sampling the
# start (a sample covariance carries small chance correlations between position and velocity
# errors, so its open-loop tube can dip before it grows; from $\hat P$ itself it only grows):

# %%
E0 = X_mc[0] - X_mc[0].mean(axis=0)
S0 = E0.T @ E0 / (M - 1)
S_K, S_ol = propagate(K_anc, S0), propagate(np.zeros_like(K_anc), S0)


def pos_sd(S):
    return np.sqrt(S[:, 0, 0] + S[:, 1, 1])


real = np.sqrt(X_mc[:, :, :2].var(axis=1, ddof=1).sum(axis=1))
for name, model in (("with K (re-planning)", pos_sd(S_K)), ("open loop (K = 0)", pos_sd(S_ol))):
    print(f"{name:21s} position sd at stage N {100 * model[-1]:.2f} cm; realised "
          f"{100 * real[-1]:.2f} cm (log ratio {np.log(real[-1] / model[-1]):+.3f})")
assert np.all(np.diff(pos_sd(propagate(np.zeros_like(K_anc), P0))) > 0)  # from P_hat: grows
assert pos_sd(S_K)[-1] < pos_sd(S_K)[0] and pos_sd(S_K)[-1] < pos_sd(S_ol)[-1]
assert abs(np.log(real[-1] / pos_sd(S_K)[-1])) < abs(np.log(real[-1] / pos_sd(S_ol)[-1]))

fig, ax = plots.new_figure()
t_h = np.arange(N + 1) * Ts
plots.plot_curves(ax, t_h, {"propagated with K": 100 * pos_sd(S_K),
                            "propagated open loop (K = 0)": 100 * pos_sd(S_ol)},
                  xlabel="time along the horizon [s]", ylabel="position sd [cm]")  # fmt: skip
plots.plot_curves(ax, t_h, {f"re-planned closed loop, {M} runs": 100 * real}, ls="none",
                  marker="o", color="k")  # fmt: skip
ax.set_title("the ancillary gain models re-planning")
plots.show()

# %% [markdown]
# The re-planned loop contracts its initial spread as the $K$-propagation predicts, while the
# open-loop tube keeps growing: the back-offs of the tightened rows are sized for a
# controller that *will* re-plan. That is also why the first-stage thrust covariance
# $\Sigma^u_k$ (lesson 03) contains $K_k$: the thrust of stage $k$ is random *because* it will
# be re-planned from a random state.
#
# ## 5. One SQP iteration per step (RTI) against a converged SQP
#
# The paper scenario caps the SQP at `max_iter = 1`: the **real-time iteration** (RTI, Diehl,
# Bock and Schlöder 2005). Each step linearises about the previous plan shifted by one stage,
# solves one QP, applies its first thrust. The SQP's iterations are spread over the control
# steps: because the problem changes little from one sample to the next, the shifted plan is
# already close to the new optimum, and one contraction per sample keeps up with it. The
# status `"max_iter"` is therefore the normal outcome, not a failure. The alternative is to
# iterate every step until the KKT residual ({eq}`eq-kkt-residual`) is below `kkt_tol`
# (status `"converged"`), at several QPs per step. Both on the paper scenario, with the same
# noise:

# %%
T_run = by_mode(full=paper.T_sim, fast=15.0)
loops = {n_it: simulate(paper, ProbabilisticNMPC(paper, max_iter=n_it), seed=0, T_sim=T_run,
                        progress=False) for n_it in (1, 20)}  # fmt: skip
iae = {n_it: metrics.iae(loop) for n_it, loop in loops.items()}
print(f"paper scenario, seed 0, {T_run:g} s")
for n_it, loop in loops.items():
    st, counts = np.unique(loop.status, return_counts=True)
    wall = 1e3 * np.asarray(loop.wall_time)
    print(f"max_iter = {n_it:2d}: IAE x {iae[n_it]['iae_x']:7.3f}, y {iae[n_it]['iae_y']:7.3f} m s;"
          f" {loop.iterations.mean():.2f} QPs per step; time per step median "
          f"{np.median(wall):.1f} ms, p90 {np.percentile(wall, 90):.1f} ms; "
          f"{dict(zip(st.tolist(), counts.tolist(), strict=True))}")
gap = {ax_: (iae[1][f"iae_{ax_}"] - iae[20][f"iae_{ax_}"]) / iae[20][f"iae_{ax_}"]
       for ax_ in ("x", "y")}  # fmt: skip
print(f"RTI against converged: IAE x {100 * gap['x']:+.2f} %, y {100 * gap['y']:+.2f} %")
assert np.mean(np.asarray(loops[20].status) == "converged") > 0.9
assert np.all(np.asarray(loops[1].iterations) == 1)
assert max(abs(g) for g in gap.values()) < 0.03
assert np.median(loops[20].wall_time) > np.median(loops[1].wall_time)

# %% [markdown]
# The extra iterations buy a fraction of a per cent of IAE at several times the computing time
# per step. Measured in full mode (70 s, seed 0, on a shared 2-core machine): IAE x 84.00
# against 83.78 m s, y 71.30 against 71.12 m s (RTI 0.27 % and 0.26 % above converged), with
# 4.2 QPs per step and a median time per step of 19 ms against 4.4 ms on the idle machine
# (load average 1; under a load of 9–10 the same runs took 157 against 26 ms); 13 of the 700
# converged steps ended `stalled` (the trust region collapsed) instead of `converged`. The RTI
# loop is the one `pmpc-edu reproduce` runs (the same IAE, `figures/results.md`). The sign of the
# difference can go either way: a plan optimal for the prediction model is not optimal for
# the noisy plant. What RTI gives up is a guarantee that *each* step's plan is a KKT point;
# what it buys is a short, predictable time per sample and a feedback delay of one QP — the
# reason it is the default. Where the problem changes abruptly (an obstacle that appears, a
# reference step) a few more iterations at those steps can matter; `max_iter`
# allows them.
#
# ## Exercises
#
# **Exercise 13.1 (code).** Write the Bonferroni-split Gaussian back-offs of a group of rows:
# `joint_gaussian_margins(H, Sigma, eps)` for rows `H` (r, n) forming **one** joint chance
# constraint with violation probability `eps`, and a covariance `Sigma` (n, n), returns the
# (r,) back-offs $\kappa_i\sqrt{h_i^T\Sigma h_i}$ with the Gaussian factor of each row's share
# of eps (use `scipy.stats.norm.ppf`). The check calls your function on edge cases (one row,
# the two sides of a box, a zero covariance, a small eps) and on random cases, and compares
# every result with the library (`Gaussian().margin(H, Sigma, eps, joint=True)`).

# %%
def joint_gaussian_margins(H, Sigma, eps):
    """(r,) Bonferroni-split Gaussian back-offs of the rows H (r, n) for Sigma (n, n)."""
    raise NotImplementedError  # your code


answer_1 = None  # your answer: the function, answer_1 = joint_gaussian_margins

# %%
check("13.1", answer_1)

# %% [markdown]
# **Exercise 13.2.** A wide tube in a narrow box: the one-step prediction of the sway velocity
# is Gaussian with $\sigma = 0.15$ m/s, the box is $|v| \le 0.2$ m/s, and each side is an
# **individual** Gaussian chance constraint with $\varepsilon = 0.1$. The plan puts the mean on
# the upper tightened bound, $\bar v = 0.2 - \Phi^{-1}(0.9)\,\sigma$. What is the probability
# that the realised $v$ leaves the box, $\Pr\{|v| > 0.2\}$? (At least 3 significant figures.)

# %%
answer_2 = None  # your answer: a probability

# %%
check("13.2", answer_2)

# %% [markdown]
# ## References
#
# * Diehl, M., Bock, H. G., Schlöder, J. P. (2005). A real-time iteration scheme for nonlinear
#   optimization in optimal feedback control. *SIAM J. Control and Optimization* 43(5),
#   1714–1736. DOI 10.1137/S0363012902400713.
# * Farina, M., Giulioni, L., Scattolini, R. (2016). Stochastic linear model predictive control
#   with chance constraints – a review. *Journal of Process Control* 44, 53–67.
#   DOI 10.1016/j.jprocont.2016.03.005.
# * Goulart, P. J., Kerrigan, E. C., Maciejowski, J. M. (2006). Optimization over state feedback
#   policies for robust control with constraints. *Automatica* 42(4), 523–533.
# * Hewing, L., Wabersich, K. P., Zeilinger, M. N. (2020). Recursively feasible stochastic
#   model predictive control using indirect feedback. *Automatica* 119, 109095.
#   DOI 10.1016/j.automatica.2020.109095.
# * Lorenzen, M., Dabbene, F., Tempo, R., Allgöwer, F. (2017). Constraint-tightening and
#   stability in stochastic model predictive control. *IEEE Trans. Automatic Control* 62(7),
#   3165–3177. DOI 10.1109/TAC.2016.2625048.
# * Mesbah, A. (2016). Stochastic model predictive control: an overview and perspectives for
#   future research. *IEEE Control Systems Magazine* 36(6), 30–44.
#   DOI 10.1109/MCS.2016.2602087.
