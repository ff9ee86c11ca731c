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
# # Lesson 09 — Estimation: the EKF and the disturbance observer
#
# The probabilistic controller never sees the true state. An **extended Kalman filter** (EKF)
# turns noisy measurements into a mean $\hat x$ and a covariance $\hat P$ (paper Eqs. (27)–(30),
# reconstructed; {eq}`eq-ekf-predict`, {ref}`choice-ekf-settings`), and a **disturbance observer**
# (DOB) estimates the water
# current $\hat d$ (paper Eqs. (32)–(33), reconstructed; {eq}`eq-dob`, {ref}`choice-observer`). You
# will
#
# 1. do one EKF prediction and correction by hand and compare with `pmpc_edu.estimation`,
# 2. check that the filter's covariance is honest (NEES over short Monte Carlo runs),
# 3. watch the DOB recover the $-7.5$ N current, and read its error dynamics off the
#    eigenvalues of the observer error matrix (1 on the null space of $T$),
# 4. see why the traditional NMPC, which has no $\hat d$, keeps a steady offset.
#
# Set `PMPC_FAST=1` for fewer Monte Carlo runs and shorter closed loops.

# %%
import numpy as np
import scipy.linalg
from scipy import stats

from pmpc_edu import discretize, estimation, model, plots, scenarios
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.exercises import by_mode, check
from pmpc_edu.reference import RampReference
from pmpc_edu.simulate import simulate

sc = scenarios.load("paper")
p, Ts, nz = sc.usv, sc.mpc.Ts, sc.noise
q_floor, tau = sc.estimator.q_floor, sc.estimator.tau_dob
print("R_v diagonal (measurement noise variances):", np.diag(nz.R_v))
print("W_d diagonal (disturbance variances) [N^2]:", np.diag(nz.W_d), " mean d:", nz.d_mean)
print(f"q_floor = {q_floor:g}, DOB time constant tau = {tau} s")
rng = np.random.default_rng(9)


def thrust(t):
    """A smooth thrust schedule (4,) [N] that keeps the vehicle moving and turning."""
    return np.array([12.0 + 3.0 * np.sin(0.3 * t), 10.0, np.cos(0.5 * t), -1.0])


# %% [markdown]
# ## 1. One EKF step by hand ({eq}`eq-ekf-predict`, {ref}`choice-ekf-settings`)
#
# Prediction with the commanded thrust plus the disturbance estimate, through one RK4 step and
# its exact Jacobians $A_d, B_d$ ({ref}`choice-discretisation`):
#
# $$\hat x^- = f_d(\hat x, F + \hat d),\qquad P^- = A_d \hat P A_d^T + Q_w,\qquad
# Q_w = B_d W_d B_d^T + q_{floor} I_6 .$$
#
# Correction with $y = Hx + v$, $H = I_6$, $v \sim \mathcal N(0, R_v)$:
#
# $$\begin{aligned}
# S &= HP^-H^T + R_v,\quad K_{kf} = P^-H^TS^{-1},\quad \hat x = \hat x^- + K_{kf}(y - H\hat
# x^-),\\
# \hat P &= (I - K_{kf}H)P^-(I - K_{kf}H)^T + K_{kf}R_vK_{kf}^T
# \end{aligned}$$
#
# (the Joseph form: symmetric and PSD by construction).

# %%
x_prev = np.array([1.0, 0.5, 0.8, 1.0, 0.1, 0.05])
P_prev = np.diag([0.01, 0.01, 1e-3, 1e-3, 1e-3, 1e-4])
F, d_hat = thrust(0.0), nz.d_mean
y = x_prev + np.array([0.1, 0.0, 0.01, 0.02, -0.01, 0.0])  # a measurement one step later
H = np.eye(6)

x_pred, A_d, B_d = discretize.rk4_linearise(x_prev, F + d_hat, p, Ts)
Q_w = B_d @ nz.W_d @ B_d.T + q_floor * np.eye(6)
P_pred = A_d @ P_prev @ A_d.T + Q_w
S = H @ P_pred @ H.T + nz.R_v
K_kf = P_pred @ H.T @ np.linalg.inv(S)
x_new = x_pred + K_kf @ (y - H @ x_pred)
I_KH = np.eye(6) - K_kf @ H
P_new = I_KH @ P_pred @ I_KH.T + K_kf @ nz.R_v @ K_kf.T

x_pred_lib, P_pred_lib = estimation.ekf_predict(
    x_prev, P_prev, F, d_hat, p, Ts, nz.W_d, q_floor=q_floor
)
x_lib, P_lib, K_lib, innovation, S_lib = estimation.ekf_update(x_pred_lib, P_pred_lib, y, H, nz.R_v)
np.testing.assert_allclose(x_pred_lib, x_pred, atol=1e-12)
np.testing.assert_allclose(P_pred_lib, P_pred, atol=1e-12)
np.testing.assert_allclose(K_lib, K_kf, atol=1e-10)
np.testing.assert_allclose(x_lib, x_new, atol=1e-12)
np.testing.assert_allclose(P_lib, P_new, atol=1e-12)
print("EKF prediction and correction match the library")
print("Kalman gain diagonal:", np.diag(K_kf).round(3), "(near 1: trust y; near 0: trust f_d)")

# %% [markdown]
# ## 2. Is the covariance honest? NEES ({ref}`choice-ekf-settings`)
#
# If the filter is *consistent*, the normalised estimation error squared
# $\epsilon_k = (x_k - \hat x_k)^T\hat P_k^{-1}(x_k - \hat x_k)$ is $\chi^2$ with 6 degrees of
# freedom: mean 6. Averaged over $M$ independent runs, $M\bar\epsilon_k \sim \chi^2_{6M}$, which
# gives a 95% band. The test runs with the true disturbance mean known ($\hat d = \bar d$), the
# plant with its four RK4 sub-steps and the drawn disturbance $d_k \sim \mathcal N(\bar d, W_d)$.
# From here on, the library's `EKF` class does the work.


# %%
def nees_runs(M, K, q_floor, rng):
    """NEES (M, K) of M runs of K steps with the thrust schedule above."""
    out = np.zeros((M, K))
    for m in range(M):
        ekf = estimation.EKF(p, Ts, nz.W_d, nz.R_v, q_floor=q_floor)
        x, F_prev = sc.x0.copy(), None
        for k in range(K):
            y = x + rng.multivariate_normal(np.zeros(6), nz.R_v)
            ekf.step(y, F_prev, nz.d_mean if k else None)
            out[m, k] = ekf.nees(x)
            F_prev = thrust(k * Ts)
            d = rng.multivariate_normal(nz.d_mean, nz.W_d)
            x = discretize.rk4_step(x, F_prev, d, p, Ts, substeps=sc.plant_substeps)
    return out


M, K = by_mode(full=50, fast=20), 100
lo, hi = stats.chi2.ppf([0.025, 0.975], 6 * M) / M
avg = {}
for qf in (q_floor, 1e-9):
    avg[f"q_floor = {qf:g}"] = nees_runs(M, K, qf, rng).mean(axis=0)
for name, a in avg.items():
    inside = np.mean((a > lo) & (a < hi))
    print(f"{name:16s} mean NEES {a.mean():.2f}, {100 * inside:.0f}% of steps in the 95% band")
consistent = avg["q_floor = 1e-09"]
assert abs(consistent.mean() - 6) < 0.6 and np.mean((consistent > lo) & (consistent < hi)) > 0.8
assert avg[f"q_floor = {q_floor:g}"].mean() < consistent.mean()  # the floor adds doubt

fig, ax = plots.new_figure()
plots.plot_signals(
    ax, Ts * np.arange(K), avg, ylabel=f"NEES averaged over {M} runs",
    hlines={"6 (dof)": 6.0, "95% band": lo, "95% band ": hi},
)  # fmt: skip
plots.show()

# %% [markdown]
# With the tiny floor the filter is consistent. The scenario's floor $q_{floor} = 10^{-6}$ adds
# process noise on states the disturbance barely reaches (positions, heading), so the filter
# believes it knows less than it does: NEES below 6, a *conservative* filter — the safe side for
# a chance-constrained controller, whose margins grow with $\hat P$. The floor keeps $Q_w$ full
# rank ($T$ has rank 3).
#
# ## 3. The disturbance observer ({ref}`choice-observer`, paper Eqs. (32)–(33))
#
# The current enters through the thrusters: $\dot x = f_c(x, F) + B^d_c d$ with
# $B^d_c = [0; M^{-1}T]$. A Chen-type observer with gain $L = \frac1\tau (B^d_c)^+$ runs
#
# $$z_{k+1} = z_k - T_s L\big(B^d_c(z_k + L y_k) + f_c(y_k, F_k)\big),\qquad
# \hat d_k = z_k + L y_k .$$
#
# By hand, the gain and one update:

# %%
B_c = model.disturbance_matrix(p)
L_hand = np.linalg.pinv(B_c) / tau
L_dob = estimation.dob_gain(p, tau)
np.testing.assert_allclose(L_dob, L_hand, atol=1e-12)
z = -L_dob @ y  # the initialisation that makes d_hat_0 = 0 ({ref}`choice-ekf-settings`)
z_next_hand = z - Ts * L_hand @ (B_c @ (z + L_hand @ y) + model.dynamics(y, F, None, p))
np.testing.assert_allclose(estimation.dob_update(z, y, F, L_dob, p, Ts), z_next_hand, atol=1e-12)
print("L_dob (velocity columns) =\n", L_dob[:, 3:].round(2))

# %% [markdown]
# Now the observer in a run with the paper's current and the measurement noise of the scenario:

# %%
K_dob = by_mode(full=150, fast=80)
dob = estimation.DisturbanceObserver(p, Ts, tau)
x, F_prev, d_hat_hist = sc.x0.copy(), None, []
for k in range(K_dob):
    y = x + rng.multivariate_normal(np.zeros(6), nz.R_v)
    d_hat_hist.append(dob.update(y, F_prev))
    F_prev = thrust(k * Ts)
    d = rng.multivariate_normal(nz.d_mean, nz.W_d)
    x = discretize.rk4_step(x, F_prev, d, p, Ts, substeps=sc.plant_substeps)
d_hat_hist = np.array(d_hat_hist)
settled = d_hat_hist[-30:]  # the last 3 s
print(
    "d_hat over the last 3 s: mean",
    settled.mean(axis=0).round(2),
    " std",
    settled.std(axis=0).round(2),
)
np.testing.assert_allclose(settled.mean(axis=0), nz.d_mean, atol=0.3)

fig, ax = plots.new_figure()
t_dob = Ts * np.arange(K_dob)
plots.plot_signals(
    ax, t_dob, {f"d_hat_{j + 1}": d_hat_hist[:, j] for j in range(4)},
    ylabel="disturbance estimate [N]", hlines={"true mean -7.5 N": nz.d_mean[0]}, lw=1,
)  # fmt: skip
plots.show()

# %% [markdown]
# The noise on $\hat d$ comes from the velocity measurement noise, amplified by $\|L\|$
# ({ref}`choice-observer`
# keeps $\sigma_{vel} \le 0.01$ m/s for that reason).
#
# ### The error dynamics
#
# For a constant $d$ the error $\tilde d = \hat d - d$ obeys
# $\tilde d_{k+1} = \Lambda\tilde d_k + (\text{small discretisation terms})$ with
# $\Lambda = I - T_s L B^d_c = I - \frac{T_s}{\tau}\Pi_{row(T)}$: eigenvalue $1 - T_s/\tau$
# (three times) on the observable subspace $U = \mathrm{row}(T)$ and **1** on
# $\mathrm{null}(T)$. A disturbance pattern in the null space of $T$ produces no force at all
# (lesson 01), so nothing can observe it — and nothing needs to: it does not move the vehicle.

# %%
Lam = estimation.observer_error_matrix(p, Ts, tau)
eigval, eigvec = np.linalg.eig(Lam)
order = np.argsort(eigval.real)
eigval, eigvec = eigval.real[order], eigvec.real[:, order]
np.testing.assert_allclose(eigval, [1 - Ts / tau] * 3 + [1.0], atol=1e-12)
null_T = scipy.linalg.null_space(model.thruster_matrix(p))[:, 0]
np.testing.assert_allclose(abs(eigvec[:, -1] @ null_T), 1.0, atol=1e-10)
print("eigenvalues of Lambda:", eigval.round(6), "; eigenvector of 1:", eigvec[:, -1].round(3))

U_obs = estimation.observable_subspace(p)
error = np.linalg.norm((d_hat_hist - nz.d_mean) @ U_obs, axis=1)
print("observable error |U^T (d_hat - d)| over the first 8 steps:", error[:8].round(2))

# %% [markdown]
# ## 4. Why the traditional NMPC keeps an offset
#
# The traditional controller ({ref}`choice-calibration-targets`, {ref}`choice-traditional`) uses the
# raw measurement and a model **without**
# $d$: it plans as if zero thrust held the vehicle still. Under the current it must push
# $F \approx +7.5$ N per thruster just to stay put, and its model predicts that this push
# accelerates the vehicle; the optimum of its QP balances that (wrong) prediction against the
# position error, and settles with an offset ({ref}`choice-calibration-targets`). The probabilistic
# controller predicts
# with $F + \hat d$ and takes $F_{ref} = -\hat d$ ({ref}`choice-du-augmentation`), so its
# equilibrium is on the
# reference. A reference that stops after 2 s at (2, 2) isolates the effect from the ramp's lag:

# %%
hold = sc.replace(obstacles=(), reference=RampReference(end=(2.0, 2.0)))
T_hold = by_mode(full=20.0, fast=8.0)
loops = {mode: simulate(hold, ProbabilisticNMPC(hold, mode=mode), seed=0, T_sim=T_hold)
         for mode in ("traditional", "probabilistic")}  # fmt: skip
final = {}
for mode, res in loops.items():
    e = res.x[-20:, :2] - res.ref[-20:, :2]  # the last 2 s
    final[mode] = e.mean(axis=0)
    print(
        f"{mode:13s} final error (x, y) = {final[mode].round(3)} m, "
        f"norm {np.linalg.norm(final[mode]):.3f} m"
    )
assert np.linalg.norm(final["traditional"]) > 0.5
assert np.linalg.norm(final["probabilistic"]) < 0.2

fig, ax = plots.new_figure()
err = {m: np.linalg.norm(r.x[:, :2] - r.ref[:, :2], axis=1) for m, r in loops.items()}
plots.plot_signals(ax, loops["traditional"].t, err, ylabel="position error |p - p_ref| [m]")
plots.show()

# %% [markdown]
# The traditional offset lands mostly in $x$ (north, "behind"), as in the paper
# ({ref}`choice-frames-signs`, {ref}`choice-calibration-targets`);
# the probabilistic controller, whose $\hat d$ has converged within a second (section 3), brings
# its error to zero once the reference has stopped.
#
# ## Exercises
#
# **Exercise 09.1.** With $\tau = 0.5$ s and $T_s = 0.1$ s, after how many observer steps has
# the error $\|U^T(\hat d_k - d)\|$ of a constant disturbance first fallen below 5% of its
# initial value (ignoring noise and discretisation terms)? Use the eigenvalues of
# `estimation.observer_error_matrix`.

# %%
answer_1 = None  # your answer: an integer number of steps

# %%
check("09.1", answer_1, p=p)

# %% [markdown]
# **Exercise 09.2 (code).** Write the EKF correction of §1 for any measurement matrix:
# `ekf_update(x_pred, P_pred, y, H, R_v)` returns `(x_hat, P_hat)` (Joseph form) for `H` of
# shape (m, 6). A row of `H` that measures the heading needs its innovation wrapped into
# $(-\pi, \pi]$.
# The check calls your function on edge cases and on random cases and compares every
# result with the library; a wrong result gets the hint of the mistake that reproduces it.

# %%
def ekf_update(x_pred, P_pred, y, H, R_v):
    """(x_hat, P_hat) after the measurement y = H x + v, v ~ (0, R_v)."""
    raise NotImplementedError  # your code


answer_2 = None  # your answer: the function, answer_2 = ekf_update

# %%
check("09.2", answer_2)
