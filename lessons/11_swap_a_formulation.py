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
# # Lesson 11 — Swap a formulation
#
# Every modelling choice the paper leaves open is **one argument** of the controller:
#
# * the chance-constraint back-off ({eq}`eq-cantelli`, {ref}`choice-vp-large-eps`):
#   `tightening=Cantelli()` (the paper's,
#   distribution-free), `Gaussian()`, `VysochanskijPetunin()` or `NoTightening()`, and its
#   violation probability `eps=`;
# * the obstacle formulation ({ref}`choice-obstacle-per-stage`), `obstacles=` one of
#   `pmpc_edu.mpc.formulation.OBSTACLE_FORMS`:
#   * `"penalty"` (the default): a squared hinge at every stage against the obstacle's
#     predicted position at that stage, armed by the velocity-obstacle test
#     ({eq}`eq-obstacle-hinge`);
#   * `"vo_point"`: the same hinge against the single avoided point $p_o + t_cv_o$ per step
#     ({ref}`choice-obstacle-point`), kept as the instructive failure (a dead-centre crossing
#     gives it no side to prefer, and the vessel can loop behind the obstacle);
#   * `"halfplane"`: a hard linearised half-plane per stage with an exact-penalty slack
#     ({eq}`eq-obstacle-halfplane`);
#   * `"chance"`: that half-plane backed off by $\kappa\sigma$ of the vessel's and the
#     obstacle's position covariance ({eq}`eq-obstacle-chance`);
#   * `"vo_cone"`: the textbook velocity obstacle, the relative velocity kept outside one
#     linearised edge of the cone, its side chosen once per encounter ({eq}`eq-vo-cone`).
#
#   `penalty`, `vo_point` and `vo_cone` are armed only while the velocity-obstacle test says
#   a collision is possible (`pmpc_edu.mpc.stages.VO_FORMS`); `halfplane` and `chance` are
#   always on.
#
# This lesson makes those one-line changes and compares the results over several seeds with
# `pmpc_edu.montecarlo`. Two scenarios with state chance constraints serve two lessons:
#
# * `speedbox` ({ref}`choice-speedbox`): speed limits $u \le 1.2$ m/s, $|v| \le 0.2$ m/s on the
#   paper's ramp, whose rows one step of thrust can move, so the stage-1 row binds in a large
#   share of the steps: here the measured rates **calibrate** the tightenings;
# * `channel` (cross-track bounds): the same statistics show why the per-step frequencies there
#   sit far below eps.
#
# You will
#
# 1. swap the tightening and check the back-off it adds by hand, $\kappa(\epsilon)\sqrt{h^T
#    \Sigma h}$, and look at the covariance tube along the horizon,
# 2. run a campaign on `speedbox` and read the number eps bounds: the violation rate
#    **conditional on the stage-1 row binding**, with its n and a between-runs interval
#    ({ref}`choice-violation-statistic`),
# 3. run a campaign on `channel` and see why its closed-loop frequencies are not that number,
# 4. swap the obstacle formulation on the paper scenario.
#
# Set `PMPC_FAST=1` for few, short runs (the rates are then rough: read the intervals).

# %%
import numpy as np
from scipy import stats

from pmpc_edu import metrics, montecarlo, plots, scenarios
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.exercises import by_mode, check
from pmpc_edu.simulate import simulate
from pmpc_edu.tightening import Cantelli, Gaussian, NoTightening, VysochanskijPetunin

sc = scenarios.load("channel")
p, Ts, eps = sc.usv, sc.mpc.Ts, sc.mpc.eps
print(f"scenario {sc.name!r}: eps = {eps}, N = {sc.mpc.N}, Ts = {Ts} s")
for row in sc.state_constraints:
    print(f"  state row {row.name:22s} h = {row.h[:2].round(3)} (on x, y), h^T x <= {row.upper}")

# %% [markdown]
# ## 1. The one-line swap ({ref}`choice-vp-large-eps`)
#
# Each state row $h^T x \le b$ is imposed on the nominal prediction with a back-off,
# $h^T\bar x_j \le b - \kappa(\epsilon)\sqrt{h^T\Sigma_j h}$, where $\Sigma_j$ is the predicted
# state covariance (lesson 03) and $\kappa$ the factor of the tightening (lesson 04): Cantelli
# $\sqrt{(1-\epsilon)/\epsilon}$, Gaussian $\Phi^{-1}(1-\epsilon)$, Vysochanskij–Petunin
# $\sqrt{4/(9\epsilon) - 1}$, none 0. The controllers below differ in one argument each; one
# step from the start shows the back-off each one adds.

# %%
controllers = {
    "cantelli (default)": ProbabilisticNMPC(sc),
    "cantelli, eps = 0.05": ProbabilisticNMPC(sc, eps=0.05),
    "vp": ProbabilisticNMPC(sc, tightening=VysochanskijPetunin()),
    "gaussian": ProbabilisticNMPC(sc, tightening=Gaussian()),
    "none": ProbabilisticNMPC(sc, tightening=NoTightening()),
}
P0 = sc.noise.R_v  # a first estimate: as uncertain as one measurement
h = sc.state_constraints[0].h  # the starboard row, the one that binds
steps, margins = {}, {}
for name, ctrl in controllers.items():
    res = ctrl.step(sc.x0, P0, sc.noise.d_mean, 0.0)
    kappa = ctrl.tightening.kappa(ctrl.eps)
    by_hand = kappa * np.sqrt(np.einsum("i,kij,j->k", h, res.Sigma_x[1:], h))  # stages 1..N
    np.testing.assert_allclose(res.margins_x[:, 0], by_hand, rtol=1e-9, atol=1e-12)
    steps[name], margins[name] = res, res.margins_x[:, 0]
    print(f"{name:21s} {ctrl.tightening.name:9s} eps = {ctrl.eps:<5g} kappa = {kappa:5.3f}  "
          f"stage-1 back-off {100 * by_hand[0]:.2f} cm, stage N {100 * by_hand[-1]:.2f} cm")
assert np.all(margins["none"] == 0.0)
assert np.all(margins["cantelli (default)"] > margins["gaussian"])
assert isinstance(controllers["cantelli (default)"].tightening, Cantelli)
print("back-offs by hand = the controller's margins_x")

fig, ax = plots.new_figure()
plots.plot_curves(ax, np.arange(1, sc.mpc.N + 1), {k: 100 * m for k, m in margins.items()},
                  xlabel="prediction stage j", ylabel="back-off of the starboard row [cm]",
                  marker=".")  # fmt: skip
plots.show()

# %% [markdown]
# Here the back-off **falls** along the horizon: the first estimate is as uncertain as one
# measurement ($P_0 = R_v$, 5 cm in position), and the ancillary feedback contracts that spread
# faster than the disturbance adds to it. Once the estimate has converged (millimetres) the
# opposite happens: the back-off starts small and grows towards its stationary value. The
# covariance tube of one step shows both: the planned mean, the tube mean ± back-off and the
# tightened bound the plan had to meet.

# %%
cantelli = controllers["cantelli (default)"]
fig, axes = plots.new_figure(2, 2, figsize=(11.0, 7.0))
for row_axes, scale in zip(axes, (1.0, 1e-3), strict=True):
    cantelli.reset()
    step = cantelli.step(sc.x0, scale * P0, sc.noise.d_mean, 0.0)
    plots.plot_covariance_tube(row_axes, step, sc, row=0)
    m = step.margins_x[:, 0]
    trend = "falls" if m[-1] < m[0] else "grows"
    print(f"P0 = {scale:g} R_v: back-off {trend} from {100 * m[0]:.2f} cm to {100 * m[-1]:.2f} cm")
    assert (m[-1] < m[0]) == (scale == 1.0)
cantelli.reset()
plots.show()

# %% [markdown]
# ## 2. Calibration on `speedbox` ({ref}`choice-speedbox`, {ref}`choice-violation-statistic`)
#
# eps bounds the probability that the realised $x_{k+1}$ crosses a row *given the plan's
# stage-1 mean sits on the tightened bound*. At steps where the row does not bind the mean is
# further inside and the probability is lower, so a per-step frequency over all steps says little
# about eps. What to read instead, per formulation (`violation["state"]` of each combination):
#
# * `conditional`: `rate`, `n` (binding trials) and `ci95`, the violation rate among the steps
#   whose stage-1 row binds (|slack| below `binding_tol`), after a 6 s start-up;
# * `binding_share`: how often a row binds at all;
# * `zscore`: the one-step errors $(h^Tx_{k+1} - h^T\bar X_1)/\sigma_1$ — sd ≈ 1 when the
#   predicted covariance is the realised one ({ref}`choice-consistent-covariance`);
# * `observed_vs_predicted`: violations against the Gaussian model's expected count;
# * `startup`: the first 6 s (the estimator converges from $\hat d = 0$), reported apart;
# * `closed_loop_frequency`: the unconditional per-step rate — *not* a number to compare with
#   eps.
#
# The interval is a **between-runs** interval: runs are independent, the steps of one run are not
# (the one-step errors are strongly autocorrelated), so the run is the unit
# (`metrics.ratio_interval`). `speedbox` estimates the current jointly with the state (one EKF on
# $(x, d)$) and propagates that joint covariance with the estimator in the loop, so the tube is
# the one the realised errors have.

# %%
box = scenarios.load("speedbox")
runs_b = by_mode(full=6, fast=2)
T_b = by_mode(full=30.0, fast=10.0)
combos_b = montecarlo.make_combinations(["none", "gaussian", "vp", "cantelli"], [eps],
                                        scenario=box)  # fmt: skip
mc_b = montecarlo.run_montecarlo(box, combos_b, runs_b, seed=0, jobs=1, T_sim=T_b,
                                 progress=False)  # fmt: skip
print(f"{len(combos_b)} combinations x {runs_b} runs x {T_b:g} s")
print(montecarlo.conditional_table(mc_b))
cond = {c["tightening"]: c["violation"]["state"] for c in mc_b["combinations"]}
for name, st in cond.items():
    cd = st["conditional"]
    print(f"{name:9s} given binding {cd['rate']:.3f} (n = {cd['n']}), eps = {eps};"
          f" binding share {st['binding_share']:.2f}; z sd {st['zscore']['sd']:.2f}")
assert cond["none"]["conditional"]["rate"] > cond["cantelli"]["conditional"]["rate"]

# %% [markdown]
# **By hand.** Replay run 0 of the Gaussian combination, mark the binding steps from its
# recorded stage-1 plan (`metrics.stage1_records`), and recount; then recompute the between-runs
# interval from the per-run counts: with $k_i$ violations among $n_i$ binding trials in run $i$
# and $\hat r = \sum k_i/\sum n_i$, the variance is
# $\frac{R}{R-1}\sum_i (k_i - \hat r n_i)^2/(\sum_i n_i)^2$ and the interval
# $\hat r \pm t_{R-1}\,\mathrm{sd}$.

# %%
g_combo = next(c for c in combos_b if c.tightening.name == "gaussian")
g_sum = next(c for c in mc_b["combinations"] if c["tightening"] == "gaussian")
row0, res0 = montecarlo.replay(box, g_combo, 0, 0, T_sim=T_b)
rec = metrics.stage1_records(res0, box)
late = rec["t"] >= metrics.BURN_IN
k0 = int((rec["violated"] & rec["binding"])[late].sum())
n0 = int(rec["binding"][late].sum())
assert (k0, n0) == (row0["stage1"]["all"]["binding_violations"], row0["stage1"]["all"]["binding"])
print(f"run 0: {k0} violations in {n0} binding trials (by hand = summary)")
k = np.array([r["stage1"]["all"]["binding_violations"] for r in g_sum["per_run"]], float)
n = np.array([r["stage1"]["all"]["binding"] for r in g_sum["per_run"]], float)
r_hat, R = k.sum() / n.sum(), len(k)
sd = np.sqrt(R / (R - 1) * np.sum((k - r_hat * n) ** 2)) / n.sum()
half = stats.t.ppf(0.975, R - 1) * sd
lo, hi = metrics.ratio_interval(k, n)
np.testing.assert_allclose([max(0.0, r_hat - half), min(1.0, r_hat + half)], [lo, hi])
print(f"gaussian: {r_hat:.3f}, between-runs 95% CI [{lo:.3f}, {hi:.3f}] on {R} runs")

# %% [markdown]
# The picture: the conditional rate against eps with the diagonal. Measured over 100 runs of
# 16 s (docs/montecarlo.md): no tightening 0.50, Gaussian 0.100 [0.088, 0.113] (z sd 1.00),
# Vysochanskij–Petunin 0.034 and Cantelli 0.001: the classic ordering, which needs
# both the right statistic and a consistent covariance. When the filter modelled the
# current's constant mean as a random walk, its covariance was about 5 % too wide in sd. The
# Gaussian rate was then 0.086 [0.076, 0.096], and its interval missed eps.

# %%
fig, ax = plots.new_figure(figsize=(6.0, 4.5))
plots.plot_conditional_rates(ax, mc_b)
plots.show()

# %% [markdown]
# ## 3. Why the channel's rates sit far below eps
#
# The same campaign on `channel` (cross-track rows). The position has relative degree 2: one step
# of thrust moves $x_{k+1}$'s position by millimetres, so the plan can almost never put its
# stage-1 mean *on* the tightened bound — the row binds at the last stages instead. Most
# violations then happen at steps where the stage-1 row does not bind, and the per-step
# frequency measures the closed loop's distribution near the bank, not the tightening. (`jobs=1`
# runs in this process; more jobs start worker processes, for scripts, not notebooks.)

# %%
runs = by_mode(full=6, fast=2)
T_mc = by_mode(full=15.0, fast=3.0)
seed = 0
combos = montecarlo.make_combinations(["none", "gaussian", "vp", "cantelli"], [eps], scenario=sc)
combos += montecarlo.make_combinations(["gaussian", "cantelli"], [0.05, 0.2], scenario=sc)
mc = montecarlo.run_montecarlo(sc, combos, runs, seed=seed, jobs=1, T_sim=T_mc, progress=False)
print(f"{len(combos)} combinations x {runs} runs x {T_mc:g} s in {mc['meta']['wall_time_s']:.1f} s")
print(montecarlo.table(mc))  # "rate" here is the closed-loop frequency over all steps
if T_mc > metrics.BURN_IN:
    print(montecarlo.conditional_table(mc))

# %% [markdown]
# ### Reading the summary
#
# The result is a JSON-ready dict: `mc["meta"]` (seed, scenario and its hash, runs, T_sim,
# package versions) and one entry per combination in `mc["combinations"]`, with
# `violation["input"]` (a correctness count, must be 0), `violation["state"]` (the closed-loop
# counts pooled over rows and runs; per row in `rows`; "some row in a step" in `any_row`; per run
# in `per_run`; and the conditional statistics of section 2), the per-run IAE, the mean margins,
# solve times and a `per_run` list of raw counts.

# %%
by_name = {(c["tightening"], c["eps"]): c for c in mc["combinations"]}
none_c = by_name[("none", eps)]
print("keys of a combination:", sorted(none_c))
star = none_c["violation"]["state"]["rows"]["cross_track_starboard"]
print("none, starboard row, closed-loop counts:", star)
for c in mc["combinations"]:
    assert c["violation"]["input"]["violations"] == 0  # thrusts always inside their boxes

# %% [markdown]
# **By hand.** The closed-loop frequency is events / trials. Its Clopper–Pearson interval
# $[B^{-1}(0.025; k, n-k+1),\ B^{-1}(0.975; k+1, n-k)]$ (`metrics.clopper_pearson`) assumes
# *independent* trials; consecutive steps are not (their one-step errors are correlated about
# 0.96 from one step to the next), so it is far too narrow — the between-runs interval of
# section 2 is the one to quote. The pooled state rate adds the counts of both rows — the port
# row never binds, so pooling halves the rate of the row that matters.

# %%
k, n = star["violations"], star["trials"]
lo = stats.beta.ppf(0.025, k, n - k + 1) if k > 0 else 0.0
hi = stats.beta.ppf(0.975, k + 1, n - k) if k < n else 1.0
np.testing.assert_allclose([k / n, lo, hi], [star["rate"], *star["ci95"]], rtol=1e-12)
k_runs = [r["state"]["rows"]["cross_track_starboard"]["violations"] for r in none_c["per_run"]]
n_runs = [r["state"]["rows"]["cross_track_starboard"]["trials"] for r in none_c["per_run"]]
lo_b, hi_b = metrics.ratio_interval(k_runs, n_runs)
rows = none_c["violation"]["state"]["rows"].values()
pooled = sum(r["violations"] for r in rows) / sum(r["trials"] for r in rows)
assert pooled == none_c["violation"]["state"]["rate"]
print(f"none: starboard frequency {k}/{n} = {k / n:.3f}; independent-trial CI [{lo:.3f}, "
      f"{hi:.3f}], between-runs CI [{lo_b:.3f}, {hi_b:.3f}]; pooled {pooled:.3f}")
if T_mc > metrics.BURN_IN:
    st = none_c["violation"]["state"]
    print(f"none: the stage-1 row binds in {100 * st['binding_share']:.1f} % of the (step, row)"
          f" trials; given binding {st['conditional']['rate']} (n = {st['conditional']['n']})")

# %% [markdown]
# Any run can be replayed alone (`montecarlo.replay`), which returns its row of the summary and
# the full `SimResult`. Count the starboard events of run 0 by hand from the states:

# %%
combo_none = combos[0]
row0, res0 = montecarlo.replay(sc, combo_none, seed, 0, T_sim=T_mc)
assert row0 == none_c["per_run"][0]
for r in sc.state_constraints:
    events = int(np.sum(res0.x[1:] @ r.h > r.upper))  # realised x_{k+1} outside the bound
    assert events == row0["state"]["rows"][r.name]["violations"]
    print(f"run 0, {r.name:22s}: {events} events in {len(res0.F)} steps (by hand = summary)")

# %% [markdown]
# ### The pictures
#
# Left: the starboard row's closed-loop frequency against eps — far below the diagonal for every
# formulation, which is the dilution above, not a calibration. Middle: the per-run IAE of $y$
# (east; the bound holds the vehicle off the reference, which lies outside it). Right: the
# conservatism trade-off — a larger mean back-off buys fewer violations with more tracking error.

# %%
fig, axes = plots.new_figure(1, 3, figsize=(15.0, 4.2))
plots.plot_violation_rates(axes[0], mc, "state", key="cross_track_starboard")
axes[0].set_title("closed-loop frequency (not what eps bounds)")
plots.plot_iae_distributions(axes[1], mc, axis="y")
plots.plot_conservatism_tradeoff(axes[2], mc, margin="x")
plots.show()

star_rate = {key: c["violation"]["state"]["rows"]["cross_track_starboard"]["rate"]
             for key, c in by_name.items()}  # fmt: skip
margin = {key: c["margin_mean"]["x"] for key, c in by_name.items()}
print("starboard frequencies:", {f"{t} {e:g}": round(r, 3) for (t, e), r in star_rate.items()})
assert star_rate[("none", eps)] >= star_rate[("cantelli", eps)]
assert margin[("cantelli", eps)] > margin[("vp", eps)] > margin[("gaussian", eps)] > 0.0
assert margin[("cantelli", 0.05)] > margin[("cantelli", eps)] > margin[("cantelli", 0.2)]

# %% [markdown]
# Two more things sit below the channel's frequencies: the start-up (the estimator converges from
# $\hat d = 0$ against a −7.5 N current while the vehicle starts inside the bound and the
# reference lies outside it; most Cantelli violations happen in the first seconds) and the
# estimation error the channel's paper-style estimator leaves out of the covariance
# ({ref}`choice-consistent-covariance`). On `speedbox`, where the row binds and the covariance
# is consistent, the tightenings calibrate as their assumptions say.
#
# ## 4. Swap the obstacle formulation ({ref}`choice-obstacle-point`)
#
# The channel has no obstacles, so this swap runs on the paper scenario (lesson 08 looks at the
# three forms in detail): the paper's soft penalty against the hard linearised half-plane, one
# seed, up to and past the moving obstacle.

# %%
paper = scenarios.load("paper")
T_obs = by_mode(full=40.0, fast=14.0)
forms = {}
for form in ("penalty", "halfplane"):
    ctrl = ProbabilisticNMPC(paper, obstacles=form)
    forms[form] = simulate(paper, ctrl, seed=0, T_sim=T_obs, progress=False)
for form, res in forms.items():
    sep, collisions = metrics.min_separation(res, paper)
    iae_xy = metrics.iae(res)
    print(f"{form:9s} min separation {sep['moving']:.2f} m (moving), {collisions} collisions, "
          f"IAE x {iae_xy['iae_x']:.1f}, y {iae_xy['iae_y']:.1f} m s")
    assert collisions == 0

fig, ax = plots.new_figure(figsize=(7.0, 6.0))
plots.plot_trajectories(ax, forms, paper)
ax.set_title(f"penalty vs half-plane, first {T_obs:g} s")
plots.show()

# %% [markdown]
# ## Exercise
#
# **Exercise 11.1 (code).** Add a formulation. The two-sided Chebyshev inequality
# $\Pr\{|y - \bar y| \ge a\} \le \sigma^2/a^2$ holds for every law with a finite variance,
# so it also bounds one side. Write `class Chebyshev(Tightening)` with the class attribute
# `name = "chebyshev"` and a method `kappa(self, eps)` from that inequality, raising
# `ValueError` unless $0 < \varepsilon < 1$ (`pmpc_edu.validation.check_eps` does it). Do not
# override `margin`: the base class builds $\kappa\sqrt{h^T\Sigma h}$ from your `kappa`. Once
# it passes, it swaps in like the others: `ProbabilisticNMPC(sc, tightening=Chebyshev())`.
# Before you run it: will its back-off be larger or smaller than Cantelli's at the same eps?
# The check calls your function on edge cases and on random cases and compares every
# result with the library; a wrong result gets the hint of the mistake that reproduces it.

# %%
from pmpc_edu.tightening import Tightening  # noqa: E402


class Chebyshev(Tightening):
    name = "chebyshev"

    def kappa(self, eps):
        raise NotImplementedError  # your code


answer_1 = None  # your answer: the class, answer_1 = Chebyshev

# %%
check("11.1", answer_1)
