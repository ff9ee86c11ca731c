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
# # Lesson 10 — The full loop: both controllers on the paper scenario
#
# Lessons 01–09 built the pieces one at a time: the model, the RK4 discretisation, the
# covariance propagation, the chance-constraint back-offs, the terminal cost, the convex
# subproblem, the SQP loop, the velocity obstacles and the estimators. This lesson closes the
# loop on the paper's example (Cerci & Yalcin, Section 7; {ref}`choice-calibration-targets`,
# {eq}`eq-ocp`, {ref}`choice-noise`, {ref}`choice-traditional`):
#
# 1. run the probabilistic and the traditional NMPC with the **same noise** (common random
#    numbers, {ref}`choice-noise`) and check by hand what a result holds,
# 2. read the result object: its arrays, its `meta`, saving and loading it,
# 3. reproduce **Figure 4** (the trajectories past the two obstacles),
# 4. compute the IAE by hand, $\mathrm{IAE} = T_s\sum_k |e_k|$, and put it next to the paper's
#    numbers,
# 5. watch the receding horizon: the plan, its covariance and the velocity obstacles at every
#    step.
#
# Set `PMPC_FAST=1` for the short version: 15 s of the 70 s, just past the moving obstacle
# (met at 11–12 s).

# %%
import tempfile

import numpy as np

from pmpc_edu import metrics, plots, scenarios
from pmpc_edu.animate import record_encounter
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.discretize import rk4_step
from pmpc_edu.exercises import by_mode, check
from pmpc_edu.reproduce import paper_numbers
from pmpc_edu.simulate import SimResult, noise_realisation, simulate

sc = scenarios.load("paper")
p, Ts = sc.usv, sc.mpc.Ts
T_sim = by_mode(full=sc.T_sim, fast=15.0)
seed = 0
print(f"scenario {sc.name!r} (sha256 {sc.sha256[:12]}...), Ts = {Ts} s, N = {sc.mpc.N}")
print(f"simulating {T_sim:g} s of the paper's {sc.T_sim:g} s with seed {seed}")
for ob in sc.obstacles:
    print(f"  obstacle {ob.name:10s} at {ob.position} m, velocity {ob.velocity} m/s")

# %% [markdown]
# ## 1. One closed loop per controller ({ref}`choice-noise`, {ref}`choice-traditional`)
#
# `pmpc_edu.simulate.simulate` runs, at every sample $t_k = kT_s$:
#
# 1. measure $y_k = x_k + v_k$, $v_k \sim \mathcal N(0, R_v)$;
# 2. estimate: the probabilistic controller runs the EKF and the disturbance observer
#    (lesson 09) to get $\hat x_k, \hat P_k, \hat d_k$; the traditional one takes
#    $\hat x_k = y_k$ and has no $\hat d$ ({ref}`choice-traditional`);
# 3. control: one `controller.step` (the SQP of lessons 06–08) gives $F_k$;
# 4. plant: RK4 with `plant_substeps` sub-steps over $T_s$ with $F_k + d_k$ held,
#    $d_k \sim \mathcal N(\bar d, W_d)$ drawn once per sample.
#
# Both runs use the same seed, so both controllers meet exactly the same disturbance and the
# same measurement noise: any difference between them is the controller's.

# %%
results = {}
for mode in ("probabilistic", "traditional"):
    ctrl = ProbabilisticNMPC(sc, mode=mode)
    results[mode] = simulate(sc, ctrl, seed=seed, T_sim=T_sim, progress=False)
prob, trad = results["probabilistic"], results["traditional"]
n = len(prob.F)
for mode, res in results.items():
    print(
        f"{mode:13s} {len(res.F)} steps in {res.meta['wall_time_s']:.1f} s, "
        f"{int(res.fallback.sum())} fallbacks, mean SQP iterations {res.iterations.mean():.2f}"
    )

# %% [markdown]
# **By hand: what a result holds.** The realised noise is the one
# `simulate.noise_realisation(scenario, seed, n)` draws, the same for both controllers; the
# measurement is the true state plus that noise; each recorded state is one plant step (RK4 with
# sub-steps) from the previous one; and the traditional controller's estimate is the raw
# measurement.

# %%
d, v, _ = noise_realisation(sc, seed, n)
for res in (prob, trad):
    np.testing.assert_allclose(res.d, d, atol=0.0)
    np.testing.assert_allclose(res.y - res.x, v, atol=1e-12)
k = n // 2
x_next = rk4_step(prob.x[k], prob.F[k], prob.d[k], p, Ts, substeps=sc.plant_substeps)
np.testing.assert_allclose(prob.x[k + 1], x_next, atol=1e-12)
np.testing.assert_array_equal(trad.x_hat, trad.y[:-1])
assert not trad.d_hat.any() and not trad.P_hat_diag.any()
d_hat_late = prob.d_hat[-30:].mean(axis=0)  # the last 3 s
np.testing.assert_allclose(d_hat_late, sc.noise.d_mean, atol=0.5)
print("common noise, y = x + v, the plant step and the traditional estimate: all as described")
print("probabilistic d_hat over the last 3 s:", d_hat_late.round(2), "N (true mean -7.5 N)")

# %% [markdown]
# ## 2. Reading the result object
#
# A `SimResult` is time-major: row $k$ belongs to $t_k$. States, measurements and the reference
# have $n + 1$ rows ($x_0 \dots x_n$); everything the controller produced at a sample has $n$
# rows. `meta` records what is needed to reproduce the run: controller, tightening, eps, obstacle
# form, the seed's entropy, the scenario (name, hash and the whole configuration) and the package
# versions.

# %%
fields = ("t", "x", "y", "x_hat", "P_hat_diag", "d_hat", "d", "F", "ref", "margins_u",
          "margins_x", "solve_time", "iterations", "fallback")  # fmt: skip
print(", ".join(f"{name} {getattr(prob, name).shape}" for name in fields))
assert prob.x.shape == (n + 1, 6) and prob.F.shape == (n, 4) and prob.t.shape == (n + 1,)
for key in ("controller", "tightening", "eps", "obstacles", "seed", "scenario", "T_sim"):
    print(f"meta[{key!r}]: probabilistic {prob.meta[key]!r}, traditional {trad.meta[key]!r}")
# the traditional NMPC has no back-offs ({ref}`choice-traditional`)
assert trad.meta["tightening"] == "none"
print("package versions:", prob.meta["package_versions"])

# %% [markdown]
# `save` writes the arrays to an `.npz` file and `meta` with the solver statuses to a `.json`
# file beside it; `SimResult.load` reads them back. Lessons never write into the working
# directory, so the round trip goes through a temporary directory that disappears afterwards.

# %%
with tempfile.TemporaryDirectory() as tmp:
    npz_file, json_file = prob.save(f"{tmp}/probabilistic")
    print("wrote", npz_file.name, "and", json_file.name)
    back = SimResult.load(f"{tmp}/probabilistic")
for name in fields:
    np.testing.assert_array_equal(getattr(back, name), getattr(prob, name))
assert back.status == prob.status and back.meta["seed"] == prob.meta["seed"]
assert back.meta["scenario_sha256"] == sc.sha256
print("loaded back: the same arrays, statuses and metadata")

# %% [markdown]
# ## 3. Figure 4: the trajectories
#
# `plots.plot_trajectories` draws the paths of both controllers, the reference ramp and the
# obstacles — the moving one at the time the probabilistic vehicle meets it
# ({ref}`choice-frames-signs`: north on
# the horizontal axis). The separation $\|p - p_o\| - (r_A + r_o)$ must stay positive
# (`metrics.min_separation`).

# %%
fig, ax = plots.new_figure(figsize=(7.0, 6.0))
plots.plot_trajectories(ax, results, sc)
plots.show()
for mode, res in results.items():
    sep, collisions = metrics.min_separation(res, sc)
    print(f"{mode:13s} min separation", {k: round(s, 2) for k, s in sep.items()}, "m,",
          f"{collisions} samples in collision")  # fmt: skip
assert metrics.min_separation(prob, sc)[1] == 0

# %% [markdown]
# ## 4. The integral of the absolute error (IAE)
#
# The paper scores tracking by the IAE of each position coordinate. On the sample grid
# (`pmpc_edu.metrics`), over the $n$ applied samples,
#
# $$\mathrm{IAE}_x = T_s \sum_{k=0}^{n-1} |x_k - x_{ref,k}| \quad [\mathrm{m\,s}],$$
#
# and the same for $y$. By hand from the arrays, then the library:

# %%
iae = {}
for mode, res in results.items():
    e = np.abs(res.x[:-1, :2] - res.ref[:-1, :2])  # (n, 2): |x error|, |y error|
    iae[mode] = Ts * e.sum(axis=0)
    lib = metrics.iae(res)
    np.testing.assert_allclose(iae[mode], [lib["iae_x"], lib["iae_y"]], rtol=1e-12)
    np.testing.assert_allclose(plots.cumulative_abs_error(res, 0)[-1], lib["iae_x"], rtol=1e-12)
print("IAE by hand = metrics.iae = the end of the cumulative curve (Fig. 7)")
assert np.all(iae["traditional"] > iae["probabilistic"])  # the offset costs tracking

fig, axes = plots.new_figure(1, 2)
plots.plot_cumulative_error(axes, results, sc)
plots.show()

# %% [markdown]
# Next to the paper's numbers (`pmpc_edu.reproduce.PAPER`, via `paper_numbers()`;
# {ref}`choice-calibration-targets`). The paper's IAE are over its 70 s run, so only a full-mode
# run (70 s) is compared with them. In fast mode the run covers only the first 15 s (the start
# and the first encounter, a different mix of transients than the whole ramp), so its ratios
# are *not* comparable with the paper's and are printed alone. For comparison, the
# full 70 s run of `pmpc-edu reproduce` (seed 0, `figures/results.md`) gives the ratios
# 2.15 (x), 1.36 (y) and 1.79 (pooled) against the paper's 2.00, 1.42 and 1.73 — remember that
# the vehicle's parameters are placeholders calibrated to those ratios
# ({ref}`choice-calibration-targets`, {ref}`choice-calibration`; `docs/calibration.md`).

# %%
paper = paper_numbers()
ratio = iae["traditional"] / iae["probabilistic"]
if T_sim == sc.T_sim:  # the paper's 70 s: comparable
    print(f"IAE [m s] over {T_sim:g} s   {'x ours':>8s} {'x paper':>8s} {'y ours':>8s} "
          f"{'y paper':>8s}")  # fmt: skip
    for mode in ("probabilistic", "traditional"):
        ref = paper[mode]
        print(f"{mode:22s} {iae[mode][0]:8.2f} {ref['iae_x']:8.2f} {iae[mode][1]:8.2f} "
              f"{ref['iae_y']:8.2f}")  # fmt: skip
    print(f"{'ratio trad / prob':22s} {ratio[0]:8.2f} {paper['ratios']['x']:8.2f} "
          f"{ratio[1]:8.2f} {paper['ratios']['y']:8.2f}")  # fmt: skip
else:  # fast mode: a short run, not comparable with the paper's 70 s
    print(f"fast mode: IAE over the first {T_sim:g} s only (the paper's are over {sc.T_sim:g} s)")
    for mode in ("probabilistic", "traditional"):
        print(f"{mode:22s} x {iae[mode][0]:8.2f}  y {iae[mode][1]:8.2f} m s")
    print(f"{'ratio trad / prob':22s} x {ratio[0]:8.2f}  y {ratio[1]:8.2f}  (first {T_sim:g} s; "
          "not comparable with the paper's ratios)")  # fmt: skip

# %% [markdown]
# The paper also reports the traditional controller's **steady-state error** at the target,
# about (2, 1.25) m: the offset of lesson 09. `metrics.steady_state_error(result, window)` is the
# mean $|e|$ over the samples of the last `window` seconds, $t > t_n - \text{window}$. By hand
# for the default 10 s (in fast mode this is 5–15 s, still on the ramp, so not a steady state):

# %%
for mode, res in results.items():
    sel = res.t > res.t[-1] - 10.0 + 1e-9
    by_hand = np.abs(res.x[sel, :2] - res.ref[sel, :2]).mean(axis=0)
    sse = metrics.steady_state_error(res)
    np.testing.assert_allclose(by_hand, [sse["sse_x"], sse["sse_y"]], rtol=1e-12)
    print(f"{mode:13s} mean |e| over the last 10 s: x {by_hand[0]:.2f} m, y {by_hand[1]:.2f} m")
print("paper, traditional at the target:", paper["traditional"]["sse_x"], "m,",
      paper["traditional"]["sse_y"], "m")  # fmt: skip

# %% [markdown]
# `metrics.summarise(result, scenario)` collects every metric of a run in one JSON-ready dict —
# the controller blocks of `results.json` that `pmpc-edu reproduce` writes:

# %%
summary = metrics.summarise(trad, sc)
print(sorted(summary))
assert summary["iae_x"] == metrics.iae(trad)["iae_x"]

# %% [markdown]
# ## 5. The receding horizon, step by step
#
# Every sample the controller plans $N$ steps ahead — a nominal trajectory with its predicted
# covariance — applies only the first thrust, and plans again from the next estimate.
# `record_encounter` (`pmpc_edu.animate`) reruns the probabilistic loop (same scenario, same
# seed) and keeps the plan of every step; `plots.draw_encounter_frame` draws one step: the whole
# run, a close-up of the plan with its $3\sigma$ ellipses (to scale) and the obstacles' predicted
# centres, and the velocity obstacles with $v_A$ (red while the VO test is active, lesson 08).
# With the same seed the realised path is the one of §1 (common random numbers).
# `pmpc-edu animate --scenario paper --out encounter.gif` writes the whole animation to a file.

# %%
T_anim = by_mode(full=25.0, fast=13.0)
enc = record_encounter(sc, seed=seed, T_sim=T_anim)
np.testing.assert_allclose(enc.x, prob.x[: len(enc.x)], atol=1e-9)  # the run of section 1
moving = [i for i, ob in enumerate(sc.obstacles) if not ob.is_static][0]
gap = np.linalg.norm(enc.x[:-1, :2] - sc.obstacles[moving].position_at(enc.t[:-1]), axis=1)
k_close = int(np.argmin(gap))  # the step closest to the moving obstacle
print(f"{enc.n_steps} plans of {enc.horizon} steps; closest to the moving obstacle at "
      f"t = {enc.t[k_close]:.1f} s, where the VO test is {bool(enc.active[k_close, moving])}")
largest = 3 * np.sqrt(np.linalg.eigvalsh(enc.plan_cov[:, 1:]).max(axis=(1, 2)))  # per step
print(f"largest 3-sigma semi-axis along a plan: {100 * largest[0]:.1f} cm at t = 0 "
      f"(the first estimate), {100 * np.median(largest):.1f} cm typically")

fig, axes = plots.encounter_axes()
plots.draw_encounter_frame(axes, enc, k_close)
plots.show()

# %% [markdown]
# The animation (every few steps; in fast mode only a short stretch):

# %%
anim = plots.animate_encounter(enc, stride=by_mode(full=10, fast=13))
plots.show_animation(anim)

# %% [markdown]
# ## Exercises
#
# **Exercise 10.1.** For the **traditional** controller on the paper scenario (seed 0), compute
# from the arrays of `results["traditional"]` the mean absolute $x$ error $|x - x_{ref}|$ [m]
# over the samples with $5\ \mathrm{s} < t \le 10\ \mathrm{s}$ (the 50 samples $k = 51,
# \dots, 100$). The check recomputes it with `metrics.steady_state_error` on a 10 s run with the
# same seed — the first 10 s of your run are exactly those samples, whatever `T_sim` you used.

# %%
answer_1 = None  # your answer: a number in m

# %%
check("10.1", answer_1, p=p)

# %% [markdown]
# **Exercise 10.2 (code).** Write the clearance metric of a run: `separation(t, X, obstacle,
# r_A)` returns, for every sample $k$, $\|p_k - p_o(t_k)\| - (r_A + r_o)$ [m] (shape (n,)),
# with $p_k$ the position in `X[k]` and $p_o(t_k)$ the obstacle's centre at that time (an
# `obstacles.Obstacle`: `position`, `velocity`, `radius`). Negative means a collision. Then try
# it on `results["probabilistic"]` and the paper's obstacles.
# The check calls your function on edge cases and on random cases and compares every
# result with the library; a wrong result gets the hint of the mistake that reproduces it.

# %%
def separation(t, X, obstacle, r_A):
    """Clearance (n,) [m] of the samples X (n, 6) at times t (n,) from the obstacle."""
    raise NotImplementedError  # your code


answer_2 = None  # your answer: the function, answer_2 = separation

# %%
check("10.2", answer_2)
