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
# # Lesson 14 — Uncertain, tracked obstacles
#
# Up to lesson 11 the obstacles were known exactly: their positions and velocities entered the
# controller as numbers. The paper names the alternative as its future work — measure the
# obstacles and update the velocity obstacles at every sample. Here the obstacles are
# **measured with noise** and **tracked** by a Kalman filter, and the chance-constrained
# obstacle form backs off by the spread of *both* the vessel's and the obstacle's predicted
# position ({eq}`eq-cv-tracker`, {eq}`eq-obstacle-chance`, {ref}`choice-obstacle-per-stage`).
#
# **You will be able to**
#
# 1. describe an uncertain obstacle by a mean and the covariances of its position and
#    velocity, and predict its position covariance $t$ seconds ahead;
# 2. write one predict/update step of the constant-velocity tracker, derive its process noise
#    from white-noise acceleration, and test the tracker's consistency with NEES;
# 3. compute the `chance` form's back-off
#    $\kappa\sqrt{n_i^T(\Sigma_{vessel,i} + \Sigma_{obstacle,i})n_i}$ at every stage and check it
#    against the library's stage function;
# 4. verify by sampling that the probability of an intrusion at that back-off is $\varepsilon$
#    (Gaussian $\kappa$) or at most $\varepsilon$ (Cantelli);
# 5. run the closed loop with noisy obstacle measurements and compare `penalty` with `chance`;
# 6. say what the VO time horizon $\tau$ does.
#
# **Needs:** lesson 04 (chance constraints, $\kappa(\varepsilon)$), lesson 08 (velocity
# obstacles, the obstacle forms), lesson 09 (Kalman filter, NEES).
#
# **Read:** Bar-Shalom, Li & Kirubarajan (2001), *Estimation with Applications to Tracking and
# Navigation*, Wiley, doi:10.1002/0471221279, ch. 6 (the white-noise acceleration model) and
# ch. 5 (consistency, NEES); Zhu & Alonso-Mora (2019), Chance-constrained collision avoidance
# for MAVs in dynamic environments, *IEEE Robotics and Automation Letters* 4(2), 776–783,
# doi:10.1109/LRA.2019.2893494 (the linearised collision chance constraint with the sum of the
# robot's and the obstacle's covariances).
#
# Set `PMPC_FAST=1` for shorter closed loops and fewer Monte Carlo samples.

# %%
import numpy as np
import scipy.linalg
from scipy import stats

from pmpc_edu import estimation, metrics, plots, scenarios
from pmpc_edu import obstacles as obs
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.exercises import by_mode, check
from pmpc_edu.mpc import stages
from pmpc_edu.params import ObstacleNoise
from pmpc_edu.simulate import obstacle_measurement_noise, simulate
from pmpc_edu.tightening import Gaussian

paper = scenarios.load("paper")
p, Ts, N, eps = paper.usv, paper.mpc.Ts, paper.mpc.N, paper.mpc.eps
moving = paper.obstacles[0]
print(f"moving obstacle: p(0) = {moving.position} m, v = {moving.velocity} m/s, "
      f"r = {moving.radius} m, rho = {moving.rho} m; known exactly: {not moving.is_uncertain}")
rng = np.random.default_rng(14)

# %% [markdown]
# ## 1. An uncertain obstacle ({eq}`eq-cv-tracker`)
#
# An `Obstacle` carries, besides its mean position $\hat p$ (at the time `epoch`) and velocity
# $\hat v$, the covariances of its position $\Sigma_p$, of its velocity $\Sigma_v$, their
# cross-covariance $\Sigma_{pv}$, and the power spectral density $q$ of a white-noise
# acceleration that makes it drift off its straight line. Its predicted position
# $\hat p + \hat v s$, $s = t - t_{epoch}$, then has the covariance
#
# $$\Sigma_o(s) = \Sigma_p + s(\Sigma_{pv} + \Sigma_{pv}^T) + s^2\Sigma_v
#   + \tfrac{q s^3}{3} I .$$
#
# The first three terms are the covariance of $p + s v$; the last is the position the random
# acceleration adds, $\int_0^s (s - \sigma)^2 q\, d\sigma = q s^3/3$ per axis. By hand, for a
# made-up track, against `Obstacle.covariance_at`:

# %%
track = obs.Obstacle(
    "track", (10.0, 5.0), velocity=(-0.5, 0.5), radius=1.0, rho=1.0,
    position_cov=[[0.04, 0.01], [0.01, 0.02]], velocity_cov=[[0.02, 0.0], [0.0, 0.01]],
    cross_cov=[[0.01, 0.0], [0.002, 0.005]], epoch=2.0, accel_psd=0.05,
)  # fmt: skip
s = 1.5
C = track.cross_cov
Sigma_hand = (track.position_cov + s * (C + C.T) + s**2 * track.velocity_cov
              + track.accel_psd * s**3 / 3 * np.eye(2))  # fmt: skip
np.testing.assert_allclose(track.covariance_at(track.epoch + s), Sigma_hand, rtol=1e-12)
np.testing.assert_allclose(track.position_at(track.epoch + s),
                           track.position + s * track.velocity)  # fmt: skip
print(f"uncertain: {track.is_uncertain}; position sd now "
      f"{np.sqrt(np.diag(track.position_cov)).round(3)} m, {s} s ahead "
      f"{np.sqrt(np.diag(Sigma_hand)).round(3)} m")

# %% [markdown]
# ## 2. The constant-velocity tracker ({eq}`eq-cv-tracker`)
#
# The tracker's state is $z = (p, v) \in \mathbb R^4$. Between samples the velocity is driven by
# continuous white noise of PSD $q$: $\dot z = Az + Gw$, $A = \begin{bmatrix}0 & I\\0 &
# 0\end{bmatrix}$, $G = \begin{bmatrix}0\\I\end{bmatrix}$. Over one step $T_s$ the exact
# discretisation is $\Phi = e^{AT_s} = \begin{bmatrix}I & T_sI\\0 & I\end{bmatrix}$ and
#
# $$W = \int_0^{T_s} e^{A\sigma}Gq G^Te^{A^T\sigma}\,d\sigma
#   = q\begin{bmatrix}\tfrac{T_s^3}{3}I & \tfrac{T_s^2}{2}I\\[0.5ex]
#     \tfrac{T_s^2}{2}I & T_sI\end{bmatrix} .$$
#
# (A common alternative, the *piecewise-constant* acceleration held over a step, gives
# $q\,\Gamma\Gamma^T$ with $\Gamma = (T_s^2/2, T_s)$ — a different model, not a discretisation
# of this one.) First $W$ by hand, checked by Van Loan's matrix exponential, which computes the
# integral without doing it on paper; then one prediction and one update (Joseph form) by hand
# against `estimation.cv_predict` / `cv_update`:

# %%
q, sigma_p = 1e-3, 0.3
I2, Z2 = np.eye(2), np.zeros((2, 2))
A = np.block([[Z2, I2], [Z2, Z2]])
G = np.vstack([Z2, I2])
Phi = np.block([[I2, Ts * I2], [Z2, I2]])
W = q * np.block([[Ts**3 / 3 * I2, Ts**2 / 2 * I2], [Ts**2 / 2 * I2, Ts * I2]])
VL = scipy.linalg.expm(np.block([[-A, q * G @ G.T], [np.zeros((4, 4)), A.T]]) * Ts)
np.testing.assert_allclose(scipy.linalg.expm(A * Ts), Phi, atol=1e-15)
np.testing.assert_allclose(VL[4:, 4:].T @ VL[:4, 4:], W, rtol=1e-10, atol=1e-18)  # Van Loan
Phi_lib, W_lib = estimation.cv_transition(Ts, q)
np.testing.assert_allclose(Phi_lib, Phi)
np.testing.assert_allclose(W_lib, W)

z = np.array([18.2, 5.9, 0.0, 0.0])  # a track started at a first measurement, v = 0
P = np.diag([sigma_p**2] * 2 + [1.0] * 2)  # its prior: sigma_p on p, 1 m/s on v
y = moving.position_at(Ts) + sigma_p * rng.standard_normal(2)  # the next measurement
z_pred, P_pred = Phi @ z, Phi @ P @ Phi.T + W  # predict
H = np.hstack([I2, Z2])
R = sigma_p**2 * I2
K = P_pred @ H.T @ np.linalg.inv(H @ P_pred @ H.T + R)  # gain
z_new = z_pred + K @ (y - H @ z_pred)  # update
IKH = np.eye(4) - K @ H
P_new = IKH @ P_pred @ IKH.T + K @ R @ K.T  # Joseph form
for a, b in zip(estimation.cv_predict(z, P, Ts, q), (z_pred, P_pred), strict=True):
    np.testing.assert_allclose(a, b, rtol=1e-12)
for a, b in zip(estimation.cv_update(z_pred, P_pred, y, sigma_p), (z_new, P_new), strict=True):
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
print("predict and update by hand = estimation.cv_predict / cv_update")
print(f"gain: position rows {np.diag(K[:2]).round(3)}, velocity rows {np.diag(K[2:]).round(3)} 1/s"
      " (one measurement already moves the velocity estimate)")

# %% [markdown]
# `estimation.ObstacleTracker` runs one such filter per obstacle: it starts a track at the first
# measurement ($v = 0$, covariance blkdiag$(\sigma_p^2I, \sigma_{v,0}^2I)$) and hands each
# estimate to the controller as an `Obstacle` whose `epoch` is the time of the update, so the
# controller predicts mean and covariance at every stage with §1's formula. Its second update is
# the step just computed:

# %%
tracker = estimation.ObstacleTracker([moving], position_sd=sigma_p, accel_psd=q,
                                     initial_velocity_sd=1.0)  # fmt: skip
tracker.update(0.0, z[None, :2])
(est,) = tracker.update(Ts, y[None])
np.testing.assert_allclose(np.r_[est.position, est.velocity], z_new, rtol=1e-12)
np.testing.assert_allclose(np.block([[est.position_cov, est.cross_cov],
                                     [est.cross_cov.T, est.velocity_cov]]), P_new,
                           rtol=1e-12, atol=1e-15)  # fmt: skip
print(f"tracker estimate at t = {est.epoch} s: p = {est.position.round(3)}, "
      f"v = {est.velocity.round(3)}, epoch and q carried: {est.accel_psd == q}")

# %% [markdown]
# ### Is the tracker's covariance honest? NEES
#
# As for the vessel's EKF (lesson 09): if the filter is consistent, the normalised estimation
# error squared $e^TP^{-1}e$, $e = z - \hat z$, is $\chi^2_4$ (mean 4), and its average over $M$
# independent runs is $\chi^2_{4M}/M$ — a 95% band. The truths are drawn from the very model the
# filter assumes: a start velocity from the filter's prior $\mathcal N(0, I)$ (the track starts
# with $v = 0$), then $z_{k+1} = \Phi z_k + w_k$, $w_k \sim \mathcal N(0, W)$, measured with
# $\sigma_p$. A second set of truths moves *exactly* at constant velocity, like the paper's
# obstacles: the filter assumes more randomness than there is.

# %%
M = by_mode(full=600, fast=200)
K_steps = 60  # 6 s of tracking
L_W = np.linalg.cholesky(W)


def track_runs(q_true, rng):
    """NEES (M, K) of M tracks, and each run's last estimate and truth."""
    nees = np.zeros((M, K_steps))
    last = []
    for m in range(M):
        truth = np.r_[moving.position, rng.standard_normal(2)]
        zh = Ph = None
        for k in range(K_steps):
            y_k = truth[:2] + sigma_p * rng.standard_normal(2)
            if zh is None:  # the tracker's start
                zh, Ph = np.r_[y_k, 0.0, 0.0], np.diag([sigma_p**2] * 2 + [1.0] * 2)
            else:
                zh, Ph = estimation.cv_update(*estimation.cv_predict(zh, Ph, Ts, q), y_k, sigma_p)
            e = truth - zh
            nees[m, k] = e @ np.linalg.solve(Ph, e)
            if k < K_steps - 1:
                truth = Phi @ truth + np.sqrt(q_true / q) * L_W @ rng.standard_normal(4)
        last.append((zh, Ph, truth))
    return nees, last


nees_matched, ensemble = track_runs(q, rng)
nees_cv, _ = track_runs(0.0, rng)
lo, hi = stats.chi2.ppf([0.025, 0.975], 4 * M) / M
avg = {"truth with the model's q": nees_matched.mean(axis=0),
       "truth at constant velocity (q = 0)": nees_cv.mean(axis=0)}  # fmt: skip
for name, a in avg.items():
    print(f"{name:35s} mean NEES {a.mean():.2f}, {100 * np.mean((a > lo) & (a < hi)):.0f}% of "
          f"the steps in the 95% band [{lo:.2f}, {hi:.2f}]")
matched, cv = avg.values()
assert abs(matched.mean() - 4.0) < 0.3 and np.mean((matched > lo) & (matched < hi)) > 0.8
assert cv[20:].mean() < lo  # after 2 s the constant-velocity truth is below the band

fig, ax = plots.new_figure()
plots.plot_signals(ax, Ts * np.arange(K_steps), avg, ylabel=f"NEES averaged over {M} runs",
                   hlines={"4 (dof)": 4.0, "95% band": lo, "95% band ": hi})  # fmt: skip
plots.show()

# %% [markdown]
# With the matched truth the tracker is consistent (NEES ≈ 4). Against a truth that never
# accelerates it is **conservative**: it keeps a little velocity doubt ($q > 0$) that the truth
# does not have, NEES sits below 4 — the safe side for a chance constraint, whose back-off grows
# with the covariance. $q$ is a design choice: the doubt you admit about how the obstacle
# manoeuvres (here the default of `ObstacleNoise`, $10^{-3}$ m²/s³).
#
# ## 3. The predicted covariance along the horizon
#
# The controller predicts the obstacle over its horizon, $N$ stages of $T_s$ (1.5 s here), and
# the VO test looks up to $\tau$ ahead. Track the paper's moving obstacle (constant velocity,
# noisy measurements) for 1 s and for 10 s, and draw each estimate's predicted centres with
# their 3σ ellipses, over the horizon and over 5 s (stages of 0.5 s):

# %%
truth_tracker = estimation.ObstacleTracker([moving], sigma_p, q, 1.0)
snapshots = {}
for k in range(101):
    t_k = k * Ts
    (est,) = truth_tracker.update(t_k, moving.position_at(t_k)[None]
                                  + sigma_p * rng.standard_normal((1, 2)))  # fmt: skip
    if k in (10, 100):
        snapshots[t_k] = est
fig, axes = plots.new_figure(1, 2, figsize=(11.0, 4.8))
for ax, (t_k, est) in zip(axes, snapshots.items(), strict=True):
    plots.plot_obstacle_prediction(ax, est, t_k, 10, 0.5, color="C1",
                                   label="3-sigma, every 0.5 s up to 5 s")  # fmt: skip
    plots.plot_obstacle_prediction(ax, est, t_k, N, Ts, label=f"3-sigma, the horizon (N = {N})",
                                   disc=False)  # fmt: skip
    ax.plot(*moving.position_at(t_k + 0.5 * np.arange(11)).T, "k.", ms=4, label="truth")
    ax.legend(fontsize="x-small")
    ax.set_title(f"tracked for {t_k:g} s", fontsize="small")
plots.show()
for t_k, est in snapshots.items():
    sd = np.sqrt([np.linalg.eigvalsh(S).max() for S in obs.predicted_covariances(est, t_k, N, Ts)])
    sd5 = np.sqrt(np.linalg.eigvalsh(est.covariance_at(t_k + 5.0)).max())
    print(f"tracked {t_k:4.1f} s: largest position sd {100 * sd[0]:.1f} cm at stage 1, "
          f"{100 * sd[-1]:.1f} cm at stage N, {100 * sd5:.1f} cm 5 s ahead; velocity sd "
          f"{np.sqrt(np.diag(est.velocity_cov)).round(3)} m/s")
    assert np.all(np.diff(sd) > 0)  # the spread grows along the horizon

# %% [markdown]
# After 1 s the velocity is known to a few tenths of a m/s and the ellipses grow fast with the
# look-ahead ($s^2\Sigma_v$); after 10 s the track is tight and the growth over the horizon is
# small. The obstacle's spread, not the vessel's (millimetres to centimetres, lesson 03), is the
# larger part of the uncertainty of the *relative* position.
#
# ## 4. The chance back-off per stage ({eq}`eq-obstacle-chance`)
#
# The `chance` form imposes, at every stage $i$, the half-plane of lesson 08 against the
# obstacle's predicted centre $c_i$, backed off by the spread of the relative position along its
# normal $n_i$. The vessel's and the obstacle's errors are independent, so their covariances
# add:
#
# $$n_i^Tp_i \ge R_o + n_i^Tc_i + \kappa(\varepsilon)\sqrt{n_i^T(\Sigma_{vessel,i}
#   + \Sigma_{obstacle,i})n_i}, \qquad n_i = \frac{\bar p_i - c_i}{\|\bar p_i - c_i\|}.$$
#
# One controller step, 2 s before the crossing: the vessel on its reference, the obstacle as
# the tracker sees it after 10 s. By hand from the step's plan (its nominal positions
# $\bar p_i$ and covariances $\Sigma_{x,i}$), against the library's stage function
# `stages.obstacle_terms`:

# %%
noise = ObstacleNoise(position_sd=sigma_p, accel_psd=q, initial_velocity_sd=1.0)
noisy = paper.replace(obstacle_noise=noise)
t_step = 10.0
seen = snapshots[t_step]  # the tracker's estimate at 10 s
x_now = np.r_[paper.reference(t_step)[:2], np.pi / 4, np.sqrt(2.0), 0.0, 0.0]
P_now = noisy.noise.R_v  # a first estimate: as uncertain as one measurement (lesson 11)
ctrl = ProbabilisticNMPC(noisy, obstacles="chance")
ctrl.set_obstacles((seen, paper.obstacles[1]))
step = ctrl.step(x_now, P_now, noisy.noise.d_mean, t_step)
kappa = ctrl.tightening.kappa(ctrl.eps)

p_bar = step.X[1:, :2]  # the plan's stages 1..N
c = seen.position_at(t_step + Ts * np.arange(1, N + 1))
n = (p_bar - c) / np.linalg.norm(p_bar - c, axis=1, keepdims=True)
S_vessel = step.Sigma_x[1:, :2, :2]
S_obstacle = np.array([seen.covariance_at(t_step + i * Ts) for i in range(1, N + 1)])
backoff_hand = kappa * np.sqrt(np.einsum("ni,nij,nj->n", n, S_vessel + S_obstacle, n))

act = stages.activate_obstacles(x_now, ctrl.obstacles, p.r_A, t_step, "chance")
terms = stages.obstacle_terms(step.X, ctrl.obstacles, act, "chance", step.Sigma_x, kappa,
                              t_step, Ts, p.r_A, len(ctrl.obstacles))  # fmt: skip
np.testing.assert_allclose(terms.margins[0], backoff_hand, rtol=1e-10)
np.testing.assert_allclose(terms.centres[0], c, rtol=1e-12)
R_o = obs.safety_radius(seen, p.r_A)
np.testing.assert_allclose(terms.g[0], R_o + np.sum(n * c, axis=1) + backoff_hand, rtol=1e-10)
print(f"kappa = {kappa:.3f} ({ctrl.tightening.name}, eps = {ctrl.eps}); back-off by hand = "
      "stages.obstacle_terms at every stage")

parts = {
    "vessel only": kappa * np.sqrt(np.einsum("ni,nij,nj->n", n, S_vessel, n)),
    "obstacle only": kappa * np.sqrt(np.einsum("ni,nij,nj->n", n, S_obstacle, n)),
    "both (the chance form)": backoff_hand,
}
fig, ax = plots.new_figure()
plots.plot_curves(ax, np.arange(1, N + 1), {k: 100 * v for k, v in parts.items()},
                  xlabel="prediction stage i", ylabel="back-off [cm]", marker=".")  # fmt: skip
ax.set_title(f"chance back-off at t = {t_step:g} s, kappa = {kappa:.0f}")
plots.show()
for name, v in parts.items():
    print(f"{name:23s} stage 1 {100 * v[0]:5.1f} cm, stage N {100 * v[-1]:5.1f} cm")
assert np.all(backoff_hand > parts["obstacle only"]) and np.all(backoff_hand > parts["vessel only"])
assert np.all(backoff_hand < parts["vessel only"] + parts["obstacle only"])  # sd's do not add

# %% [markdown]
# The obstacle's part dominates and grows along the horizon with its predicted covariance; the
# vessel's part (with $P_0 = R_v$, a fresh estimate) is smaller. The sum is less than the two
# parts added: standard deviations of independent errors add in quadrature.
#
# ## 5. Does the back-off hold? A one-step Monte Carlo
#
# At a stage whose nominal position sits **on** the tightened constraint, the probability that
# the realised relative position crosses the untightened half-plane — an intrusion into the
# safety disc as the linearisation sees it — is what $\varepsilon$ bounds. Take stage 1 of the
# step above, put the nominal exactly on the boundary, and sample the vessel's and the obstacle's
# positions independently from their predicted Gaussians:
#
# * with the scenario's Cantelli $\kappa = 3$ the rate is far below $\varepsilon$ (Cantelli holds
#   for *every* law, so for a Gaussian it is conservative: $\Phi(-3) = 0.13\%$);
# * with the Gaussian $\kappa = \Phi^{-1}(1 - \varepsilon)$ it is $\varepsilon$;
# * with the Gaussian $\kappa$ on the vessel's covariance only — forgetting the obstacle's — it
#   is far above.
#
# The true disc $\|p - c\| < R_o$ is inside the half-plane's intrusion region (the tangent never
# overestimates the distance, lesson 08), so every disc intrusion is also a half-plane one.

# %%
n_mc = by_mode(full=400_000, fast=100_000)
i = 0  # stage 1
n1, c1, Sv1, So1 = n[i], c[i], S_vessel[i], S_obstacle[i]
k_gauss = Gaussian().kappa(eps)
sd_both, sd_vessel = np.sqrt(n1 @ (Sv1 + So1) @ n1), np.sqrt(n1 @ Sv1 @ n1)
backoffs = {f"Cantelli kappa = {kappa:.2f}": kappa * sd_both,
            f"Gaussian kappa = {k_gauss:.2f}": k_gauss * sd_both,
            "Gaussian, vessel only": k_gauss * sd_vessel}  # fmt: skip
p_samples = rng.multivariate_normal(np.zeros(2), Sv1, n_mc)  # vessel errors
c_samples = c1 + rng.multivariate_normal(np.zeros(2), So1, n_mc)  # obstacle positions
rates = {}
for name, m in backoffs.items():
    p_nom = c1 + (R_o + m) * n1  # the nominal on the tightened boundary
    pos = p_nom + p_samples
    half = (pos - c_samples) @ n1 < R_o
    disc = np.linalg.norm(pos - c_samples, axis=1) < R_o
    assert np.all(half[disc])  # every disc intrusion is a half-plane intrusion
    rates[name] = (half.sum(), disc.sum())
    lo_h, hi_h = metrics.clopper_pearson(int(half.sum()), n_mc)
    print(f"{name:24s} back-off {100 * m:5.1f} cm: half-plane {half.mean():.4f} "
          f"[{lo_h:.4f}, {hi_h:.4f}], disc {disc.mean():.4f}  (eps = {eps})")
k_c, k_g, k_v = (rates[name][0] for name in backoffs)
assert k_c / n_mc < eps
lo_g, hi_g = metrics.clopper_pearson(int(k_g), n_mc)
assert lo_g <= eps <= hi_g  # the Gaussian back-off gives eps, within the sampling interval
assert metrics.clopper_pearson(int(k_v), n_mc)[0] > eps  # forgetting the obstacle: above eps
np.testing.assert_allclose(k_c / n_mc, stats.norm.cdf(-kappa), atol=5e-4)

# %% [markdown]
# That sampled the Gaussians the tracker *claims*. A more independent check uses the tracked
# ensemble of §2 (the truths drawn from the model): each run's own estimate and covariance set
# the constraint, and the run's **true** obstacle one step later decides whether the vessel
# (sampled around its nominal) intrudes. If the tracker's covariance is honest, the rate is
# again $\varepsilon$ with the Gaussian $\kappa$ — now with the interval of $M$ runs.

# %%
hits = {"Gaussian, both": 0, "Gaussian, vessel only": 0}
for zh, Ph, truth in ensemble:
    z1, P1 = estimation.cv_predict(zh, Ph, Ts, q)  # the run's prediction one step ahead
    true_next = Phi @ truth + L_W @ rng.standard_normal(4)  # the truth one step later
    pos_err = rng.multivariate_normal(np.zeros(2), Sv1)
    for name, sd in (("Gaussian, both", np.sqrt(n1 @ (Sv1 + P1[:2, :2]) @ n1)),
                     ("Gaussian, vessel only", sd_vessel)):
        p_nom = z1[:2] + (R_o + k_gauss * sd) * n1
        hits[name] += int((p_nom + pos_err - true_next[:2]) @ n1 < R_o)
ens = {name: (k, *metrics.clopper_pearson(k, M)) for name, k in hits.items()}
for name, (k, lo_e, hi_e) in ens.items():
    print(f"tracked ensemble, {name:22s}: {k}/{M} = {k / M:.3f} [{lo_e:.3f}, {hi_e:.3f}]")
assert ens["Gaussian, both"][1] <= eps <= ens["Gaussian, both"][2]
assert ens["Gaussian, vessel only"][1] > eps

fig, ax = plots.new_figure(figsize=(7.0, 4.0))
rate = np.array([[k_g / n_mc, k_v / n_mc], [hits["Gaussian, both"] / M,
                                             hits["Gaussian, vessel only"] / M]])
cis = [metrics.clopper_pearson(int(k_g), n_mc), metrics.clopper_pearson(int(k_v), n_mc),
       ens["Gaussian, both"][1:], ens["Gaussian, vessel only"][1:]]
plots.plot_rate_intervals(ax, rate, np.array([ci[0] for ci in cis]).reshape(2, 2),
                          np.array([ci[1] for ci in cis]).reshape(2, 2),
                          groups=["sampled Gaussians", f"tracked ensemble ({M} runs)"],
                          series=["Gaussian kappa, both covariances", "vessel's only"],
                          eps=eps)  # fmt: skip
ax.set_title("intrusion rate at the back-off, stage 1")
ax.set_ylabel("intrusion rate")
plots.show()

# %% [markdown]
# ## 6. The closed loop with noisy obstacle measurements
#
# A scenario measures its obstacles with noise when it has an `[obstacle_noise]` section; its
# keys are `position_sd` (the measurement's standard deviation per axis, which the tracker also
# uses), `accel_psd` ($q$ of the tracker's model) and `initial_velocity_sd` (the velocity prior
# of a new track), each with a value, a source and a note like every scenario entry:
#
#     [obstacle_noise]
#     position_sd = { value = 0.3, source = "placeholder", note = "..." }
#     accel_psd = { value = 1.0e-3, source = "placeholder", note = "..." }
#     initial_velocity_sd = { value = 1.0, source = "placeholder", note = "..." }
#
# In Python, `scenario.replace(obstacle_noise=ObstacleNoise(...))` does the same. The
# simulation then measures every obstacle once per sample (the noise comes from its own child of
# the run's seed, so the vessel's noise is the same with and without it), runs an
# `ObstacleTracker` and hands the estimates to the controller. The paper scenario, one seed,
# through the crossing (and, in full mode, past the stationary obstacle): the soft per-stage
# `penalty`, `chance`, and the velocity-space `vo_cone` of lesson 08 — and, for comparison,
# `chance` with the obstacles known exactly — with the minimum separation at every plant
# sub-step and lesson 08's backtracking (the largest drop of $x$ or $y$ below its running
# maximum after 3 s; above 0.5 m is a loop).

# %%
T_cl = by_mode(full=35.0, fast=22.0)
cases = {"penalty": (noisy, "penalty"), "chance": (noisy, "chance"),
         "vo_cone": (noisy, "vo_cone"), "chance, exact obstacles": (paper, "chance")}
runs, sep, back = {}, {}, {}
for name, (scen, form) in cases.items():
    res = simulate(scen, ProbabilisticNMPC(scen, obstacles=form), seed=0, T_sim=T_cl)
    assert res.meta["obstacle_tracking"] == (scen is noisy)
    pm = metrics.path_metrics(res, scen)
    runs[name], back[name] = res, pm["backtrack"]
    sep[name] = {ob: v["min_sep"] for ob, v in pm["obstacles"].items()}
    print(f"{name:23s} min separation: moving {sep[name]['moving']:+.2f} m, stationary "
          f"{sep[name]['stationary']:+.2f} m (rho = {moving.rho} m); backtracking "
          f"{back[name]:.2f} m, max course deviation {pm['max_course_dev']:.0f} deg")
assert sep["chance"]["moving"] > sep["penalty"]["moving"] > 0.0
assert back["chance"] > 0.5 > max(back["penalty"], back["vo_cone"], back["chance, exact obstacles"])

fig, ax = plots.new_figure(figsize=(7.0, 6.0))
plots.plot_trajectories(ax, runs, paper.replace(obstacles=(moving,)), insets=False)
ax.set_title(f"obstacles measured with sd {sigma_p} m, first {T_cl:g} s")
plots.show()

# %% [markdown]
# The soft `penalty` trades intrusion against tracking and passes inside the safety margin;
# `chance` keeps the margin plus its back-off and passes further off — but look at *how*. With
# the tracked obstacle's back-off, 30–45 cm and growing along the horizon (§4), its per-stage
# half-planes push the vessel ahead of the obstacle, sideways, until it gets round: a loop like
# the single avoided point's in lesson 08, which the same form with exact obstacles (a back-off
# of the vessel's spread only) does not make in this run. `vo_cone`, which keeps the relative
# *velocity* out of one side of the cone, passes astern without one. A larger back-off is not
# simply the same pass further off: at a dead-centre crossing it can change which way round
# the vessel goes.
#
# **The tracker inside the loop.** `SimResult` records the tracker's estimate and covariance at
# every step (`res.obs_track`, `res.obs_track_cov`: $(p_N, p_E, v_N, v_E)$ per obstacle). To
# see that nothing is hidden, rebuild them from the run's recorded seed (`res.meta["seed"]`)
# with `simulate.obstacle_measurement_noise`, the same draws the loop used, and a tracker of
# your own — they must agree with the record. Then the error against the true obstacle,
# normalised by the covariance (NEES, 4 degrees of freedom; `metrics.tracking_nees` computes it
# from the record), and the position error against ±3σ:

# %%
res = runs["chance"]
n_k = len(res.F)
e_obs = obstacle_measurement_noise(noisy, res.meta["seed"], n_k)
replay = estimation.ObstacleTracker(noisy.obstacles, sigma_p, q, 1.0)
nees_loop, err_x, sd_x = np.zeros(n_k), np.zeros(n_k), np.zeros(n_k)
for k in range(n_k):
    t_k = k * Ts
    truth_pos = np.array([ob.position_at(t_k) for ob in noisy.obstacles])
    est = replay.update(t_k, truth_pos + e_obs[k])[0]  # the moving obstacle
    e = np.r_[est.position - moving.position_at(t_k), est.velocity - moving.velocity]
    P_k = np.block([[est.position_cov, est.cross_cov], [est.cross_cov.T, est.velocity_cov]])
    nees_loop[k], err_x[k], sd_x[k] = e @ np.linalg.solve(P_k, e), e[0], np.sqrt(P_k[0, 0])
    np.testing.assert_allclose(res.obs_track[k, 0], np.r_[est.position, est.velocity],
                               atol=1e-9)  # the replay is the record
np.testing.assert_allclose(metrics.tracking_nees(res, noisy)[1:, 0], nees_loop[1:], rtol=1e-6)
chi2_99 = stats.chi2.ppf(0.99, 4)
inside = np.mean(nees_loop < chi2_99)
print(f"closed loop: mean NEES {nees_loop.mean():.2f} (4 if consistent), {100 * inside:.1f}% of "
      f"the steps below the 99% point {chi2_99:.1f}; |x error| <= 3 sigma in "
      f"{100 * np.mean(np.abs(err_x) <= 3 * sd_x):.1f}% of the steps")
assert inside > 0.95 and nees_loop.mean() < 4.0

fig, ax = plots.new_figure()
t_loop = Ts * np.arange(n_k)
plots.plot_signals(ax, t_loop, {"x error of the track": err_x, "+3 sigma": 3 * sd_x,
                                "-3 sigma": -3 * sd_x}, ylabel="[m]")  # fmt: skip
ax.set_title("tracked obstacle: x error and 3 sigma")
plots.show()

# %% [markdown]
# One run's steps are strongly correlated (the track's error changes slowly), so this is a
# plausibility check, not a test with a known false-alarm rate — §2's ensemble is the test. The
# mean NEES below 4 is the conservatism of §2: the true obstacle never accelerates.
#
# ## 7. The VO time horizon τ
#
# The forms armed by the velocity-obstacle test (`penalty`, `vo_point`, `vo_cone`) count an
# encounter only when its time to collision is at most $\tau$ (`mpc.vo_horizon`, a placeholder
# of 5 s, about three horizons $NT_s$; {ref}`choice-obstacle-per-stage`). A collision minutes
# ahead — an obstacle far behind a slow vessel — is left to later steps. At the start of the
# paper scenario, on the ramp's velocity, the crossing is about 10 s away (lesson 08; here with
# the safety radius $r_A + r_o + \rho_o$), so neither obstacle is armed yet; the hard forms are
# always on:

# %%
tau = paper.mpc.vo_horizon
x_start = np.r_[0.0, 0.0, np.pi / 4, np.sqrt(2.0), 0.0, 0.0]
armed = {}
for horizon in (tau, np.inf):
    a = stages.activate_obstacles(x_start, paper.obstacles, p.r_A, 0.0, "penalty", tau=horizon)
    armed[horizon] = a.active
    print(f"tau = {horizon:g} s: t_c = {a.t_c.round(2)} s, armed {a.active}")
t_c0 = obs.collision_time(x_start[:2], x_start[3] * np.array([np.cos(np.pi / 4),
                                                               np.sin(np.pi / 4)]),
                          p.r_A + moving.rho, moving.position[None], moving.velocity[None],
                          [moving.radius])[0]  # fmt: skip
assert armed[np.inf][0] and not armed[tau][0] and t_c0 > tau  # by hand: t_c > tau, not armed
print("chance, always on:", stages.activate_obstacles(x_start, paper.obstacles, p.r_A, 0.0,
                                                      "chance", tau=tau).active)  # fmt: skip

# %% [markdown]
# ## Exercises
#
# **Exercise 14.1 (code).** Write the tracker's prediction step
# `cv_predict(z, P, dt, q)` for the state $z = (p_x, p_y, v_x, v_y)$: return the predicted mean
# (4,) and covariance (4, 4) after `dt` seconds of constant velocity driven by white-noise
# acceleration of PSD `q` (§2). The check calls your function on edge cases (a known obstacle,
# $q = 0$, a long step) and on random cases and compares with the library; a wrong result gets
# the hint of the mistake that reproduces it.

# %%
def cv_predict(z, P, dt, q):
    """Constant-velocity Kalman prediction: (z_pred (4,), P_pred (4, 4))."""
    raise NotImplementedError  # your code


answer_1 = None  # your answer: the function, answer_1 = cv_predict

# %%
check("14.1", answer_1)

# %% [markdown]
# **Exercise 14.2 (code).** Write the `chance` form's back-off
# `chance_backoff(n, Sigma_vessel, Sigma_obstacle, kappa)`: `n` (N, 2) holds the unit normals of
# the N stages, `Sigma_vessel` and `Sigma_obstacle` (N, 2, 2) the position covariances of the
# vessel and of the obstacle at each stage; return the back-off (N,) of §4.

# %%
def chance_backoff(n, Sigma_vessel, Sigma_obstacle, kappa):
    """Back-off (N,) of the chance obstacle constraint at every stage."""
    raise NotImplementedError  # your code


answer_2 = None  # your answer: the function, answer_2 = chance_backoff

# %%
check("14.2", answer_2)

# %% [markdown]
# **Exercise 14.3.** A track has position standard deviation 0.1 m and velocity standard
# deviation 0.2 m/s on each axis, uncorrelated, and the model's white-noise acceleration has
# PSD $q = 0.01$ m²/s³. What is the standard deviation of its predicted $x$ position 2 s ahead,
# in m? (Give at least 3 significant figures.)

# %%
answer_3 = None  # your answer: a number in m

# %%
check("14.3", answer_3)
