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
# # Lesson 01 — The USV
#
# This lesson is about the vehicle that every later lesson controls: a small uncrewed surface
# vehicle (USV) with four thrusters, modelled in 3 degrees of freedom (Çerçi & Yalçın 2026,
# Section 2; {eq}`eq-kinematics`, {eq}`eq-kinetics` and {ref}`choice-frames-signs`,
# {ref}`choice-calibration`).
#
# You will
#
# 1. fix the frames and the state (NED, body axes),
# 2. build the thruster matrix $T$ by hand from the lever arms and compare it with the library,
# 3. find what $T$ cannot do (its null space),
# 4. run the nonlinear model with constant thrusts,
# 5. see what a constant water current does: its steady drift by hand and in simulation.
#
# Every section follows the same arc: the equation → a few lines by hand → an `assert` that the
# library agrees → from then on the library → a plot. Two exercises close the lesson.
# Set `PMPC_FAST=1` in the environment to shorten the simulations.

# %%
import numpy as np
import scipy.linalg

from pmpc_edu import discretize, model, plots, scenarios
from pmpc_edu.exercises import by_mode, check

sc = scenarios.load("paper")  # the paper's example, with the provenance of every value
p, Ts = sc.usv, sc.mpc.Ts  # the vehicle (USVParams) and the sampling time [s]
print(p)
# Table 1 of the paper is lost: the vehicle values are placeholders ({ref}`choice-calibration`), Ts
# is the paper's.
for key in ("usv.m", "usv.d_u", "usv.d_v", "mpc.Ts", "noise.d_mean"):
    print(f"{key:13s}", *sc.provenance[key], sep="  ")

# %% [markdown]
# ## 1. States and frames
#
# The position and heading $\eta = (x, y, \psi)$ live in the NED frame: $x$ points **north**,
# $y$ points **east**, and the heading $\psi$ is measured from north, **clockwise** positive.
# The velocities $\nu = (u, v, r)$ live in the body frame: surge $u$ forward, sway $v$ to
# **starboard**, yaw rate $r$. The state is $\mathbf x = (x, y, \psi, u, v, r) \in \mathbb R^6$.
#
# The kinematics (paper Eq. (1), {eq}`eq-kinematics`) rotate body velocities into NED rates:
#
# $$\dot\eta = J(\psi)\,\nu, \qquad
# J(\psi)=\begin{bmatrix}\cos\psi & -\sin\psi & 0\\ \sin\psi & \cos\psi & 0\\ 0&0&1\end{bmatrix}.$$
#
# By hand: a vessel heading east ($\psi = \pi/2$) that moves forward at 1 m/s moves east; one that
# slides to starboard at 1 m/s moves south.

# %%
psi = np.pi / 2
J_hand = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
np.testing.assert_allclose(J_hand @ [1, 0, 0], [0, 1, 0], atol=1e-12)  # surge -> east
np.testing.assert_allclose(J_hand @ [0, 1, 0], [-1, 0, 0], atol=1e-12)  # sway -> south
np.testing.assert_allclose(model.rotation(psi), J_hand)
print("J(pi/2) from the library matches the hand version")

# %% [markdown]
# **Plot convention ({ref}`choice-frames-signs`).** Every plane plot of this course puts $x$ (north)
# on the
# **horizontal** axis and $y$ (east) on the vertical axis, as in the paper's figures. Seen from
# above, that view is mirrored: a vessel travelling along the plot sees its starboard side on the
# *left* of its path.
#
# ## 2. The four thrusters and the matrix $T$
#
# F1 (right) and F2 (left) sit at $\pm W/2$ across the hull and push **forward** when positive;
# F3 (front) and F4 (back) sit at $\pm L/2$ along it and push to **port** (negative body $y$)
# when positive ({ref}`choice-frames-signs`). A thrust $F_i$ at lever arm $(x_i, y_i)$ with unit
# direction
# $(e_{x,i}, e_{y,i})$ adds a force $F_i e_i$ and a yaw moment $N = x_i F_{y} - y_i F_{x}$
# (positive clockwise, seen from above). Stacking the columns gives $\tau = T F$:
#
# $$\tau=\begin{bmatrix}X\\Y\\N\end{bmatrix}=T F,\qquad
# T=\begin{bmatrix}1&1&0&0\\0&0&-1&-1\\-\tfrac W2&\tfrac W2&-\tfrac L2&\tfrac L2\end{bmatrix}.$$
#
# By hand, from the lever arms:

# %%
L, W = p.L_hull, p.W_hull
arms = np.array([[0, W / 2], [0, -W / 2], [L / 2, 0], [-L / 2, 0]])  # (x_i, y_i): F1..F4
dirs = np.array([[1, 0], [1, 0], [0, -1], [0, -1]])  # positive thrust direction e_i
T_hand = np.vstack([dirs[:, 0], dirs[:, 1], arms[:, 0] * dirs[:, 1] - arms[:, 1] * dirs[:, 0]])
T = model.thruster_matrix(p)
np.testing.assert_allclose(T_hand, T)
print("T =\n", T)

# %% [markdown]
# The water current of the paper acts as a mean disturbance of $-7.5$ N on every thruster
# channel (Section 7; {eq}`eq-kinetics`). Through $T$ that is a push astern and to starboard, with
# no
# yaw moment ({ref}`choice-frames-signs`):

# %%
d_mean = sc.noise.d_mean  # (-7.5, -7.5, -7.5, -7.5) N
tau_current = T @ d_mean
np.testing.assert_allclose(tau_current, [-15.0, 15.0, 0.0])
print("T @ (-7.5 * 1) =", tau_current, "(X [N], Y [N], N [N m])")

# %%
fig, axes = plots.new_figure(1, 2)
plots.plot_thruster_layout(axes[0], p)
axes[0].set_title("positive directions")
plots.plot_thruster_layout(axes[1], p, F=d_mean)
axes[1].set_title("the current: " + axes[1].get_title())
plots.show()

# %% [markdown]
# ## 3. What the thrusters cannot do: rank and null space
#
# $T$ maps four thrusts to three generalised forces, so it has (at most) rank 3 and a
# one-dimensional **null space**: a thrust pattern that costs energy and produces nothing.
# {ref}`choice-frames-signs` gives it as $(1, -1, -W/L, W/L)/\|\cdot\|$. The equal-channel current
# $-7.5\cdot\mathbf 1$ is orthogonal to it, which is why the disturbance observer of a later lesson
# can recover all four channel estimates even though it only sees $T d$.

# %%
null_hand = np.array([1.0, -1.0, -W / L, W / L])
null_hand /= np.linalg.norm(null_hand)
null_lib = scipy.linalg.null_space(T)[:, 0]
assert np.linalg.matrix_rank(T) == 3
np.testing.assert_allclose(abs(null_hand @ null_lib), 1.0, atol=1e-12)  # same line, any sign
np.testing.assert_allclose(T @ null_hand, 0.0, atol=1e-12)
print("null direction:", null_hand.round(4), " current . null =", d_mean @ null_hand)

# %% [markdown]
# ## 4. Kinetics and a free run
#
# The kinetics (paper Eq. (2), {eq}`eq-kinetics`) with no added mass and $x_g = y_g = 0$ are
#
# $$\begin{aligned}
# &M\dot\nu + C(\nu)\nu + D\nu = T(F + d),\qquad M = \mathrm{diag}(m, m, I_{zz}),\\
# &C(\nu)\nu = (-m v r,\ m u r,\ 0),\qquad D = \mathrm{diag}(d_u, d_v, d_r),
# \end{aligned}$$
#
# which, with the kinematics, is the perturbation model $\dot{\mathbf x} = f_c(\mathbf x, F + d)$
# of Eq. (4) ({eq}`eq-kinetics`). By hand at one state:

# %%
x_test = np.array([1.0, -2.0, 0.3, 0.8, -0.2, 0.1])
F_test = np.array([6.0, 4.0, 1.0, -1.0])
X_f, Y_f, N_f = T @ F_test
_, _, psi_t, u, v, r = x_test
xdot_hand = np.array(
    [
        u * np.cos(psi_t) - v * np.sin(psi_t),
        u * np.sin(psi_t) + v * np.cos(psi_t),
        r,
        (X_f + p.m * v * r - p.d_u * u) / p.m,
        (Y_f - p.m * u * r - p.d_v * v) / p.m,
        (N_f - p.d_r * r) / p.Izz,
    ]
)
np.testing.assert_allclose(model.dynamics(x_test, F_test, None, p), xdot_hand, rtol=1e-12)
print("dynamics() matches the hand version:", xdot_hand.round(4))

# %% [markdown]
# From now on we use the library. `discretize.rk4_step` integrates the model over one sampling
# period with the thrust held (one classical Runge–Kutta step, {ref}`choice-discretisation`). A
# constant thrust with
# F1 > F2 gives a surge force and a yaw moment: the vehicle settles on a circle, and the Coriolis
# terms $\mp m u r$ make it slip sideways while it turns.


# %%
def simulate(x0, F, d, duration):
    """States (K+1, 6) and times (K+1,) of a run with constant thrust F and disturbance d."""
    K = int(round(duration / Ts))
    X = np.empty((K + 1, 6))
    X[0] = x0
    for k in range(K):
        X[k + 1] = discretize.rk4_step(X[k], F, d, p, Ts)
    return np.arange(K + 1) * Ts, X


F_turn = np.array([8.0, 4.0, 0.0, 0.0])
t_free, X_free = simulate(np.zeros(6), F_turn, None, by_mode(full=40.0, fast=15.0))
fig, axes = plots.new_figure(1, 2)
plots.plot_trajectory(axes[0], X_free, arrows=12, label="F = (8, 4, 0, 0) N")
plots.plot_velocities(axes[1], t_free, X_free)
plots.show()

# %% [markdown]
# ## 5. A constant current: the steady drift
#
# Apply no thrust, only the current $d = -7.5\cdot\mathbf 1$ N, to a vehicle at rest heading
# north-east ($\psi = \pi/4$). The yaw moment of $T d$ is zero, so $r$ stays 0 and the Coriolis
# term $C(\nu)\nu = (-m v r, m u r, 0)$ vanishes. The steady body velocity then solves
# $D\nu = T(F + d)$:
#
# $$\nu_{ss} = D^{-1} T d = \left(\frac{-15}{d_u},\ \frac{15}{d_v},\ 0\right).$$
#
# The inertial force is $J(\psi)\,T d$; at $\psi = \pi/4$ it is $(-21.2, 0)$ N, due south
# ({ref}`choice-frames-signs`). The drift velocity $J(\psi)\nu_{ss}$ is *not* parallel to it: sway
# is damped harder than
# surge ($d_v > d_u$), so the vehicle drifts mostly astern (south-west).

# %%
psi0 = np.pi / 4
nu_ss_hand = np.linalg.solve(p.D, T @ d_mean)
force_ned = model.rotation(psi0)[:2, :2] @ (T @ d_mean)[:2]
np.testing.assert_allclose(force_ned, [-15 * np.sqrt(2), 0.0], atol=1e-12)
print("steady nu by hand:", nu_ss_hand, " inertial force [N]:", force_ned.round(2))

t_cur, X_cur = simulate(np.array([0, 0, psi0, 0, 0, 0]), np.zeros(4), d_mean, 30.0)
np.testing.assert_allclose(X_cur[-1, 3:], nu_ss_hand, atol=1e-4)  # settled after 30 s
print("simulated nu after 30 s:", X_cur[-1, 3:].round(5))
print("drift velocity in NED [m/s]:", (model.rotation(psi0) @ nu_ss_hand)[:2].round(3))

# %%
fig, axes = plots.new_figure(1, 2)
plots.plot_trajectory(axes[0], X_cur, arrows=8, label="current only, psi = pi/4")
plots.plot_velocities(axes[1], t_cur, X_cur)
plots.show()

# %% [markdown]
# ## Exercises
#
# **Exercise 01.1.** With no current, what steady surge speed $u$ [m/s] does the thrust
# $F = (5, 5, 0, 0)$ N give? (Work it out from $D\nu = TF$; you may check it with `simulate`.)

# %%
answer_1 = None  # your answer: a number in m/s

# %%
check("01.1", answer_1, p=p)

# %% [markdown]
# **Exercise 01.2.** Give a nonzero thrust pattern $F \in \mathbb R^4$ that produces no force and
# no moment at all, $TF = 0$ (any scaling is accepted).

# %%
answer_2 = None  # your answer: four numbers, e.g. np.array([F1, F2, F3, F4])

# %%
check("01.2", answer_2, p=p)

# %% [markdown]
# **Exercise 01.3 (code).** Write the kinetics of §4 as a function: `kinetics(nu, F, p)`
# returns $\dot\nu = M^{-1}(TF - C(\nu)\nu - D\nu)$ (shape (3,)) for body velocities
# $\nu = (u, v, r)$, thrusts $F$ (4,) and a vehicle `p` (use its fields `m`, `Izz`, `d_u`,
# `d_v`, `d_r`, `d_vr`, `d_rv`, `L_hull`, `W_hull`; no current).
# The check calls your function on edge cases and on random cases and compares every
# result with the library; a wrong result gets the hint of the mistake that reproduces it.

# %%
def kinetics(nu, F, p):
    """d(nu)/dt (3,) of the 3-DOF model for nu = (u, v, r) and thrusts F (4,)."""
    raise NotImplementedError  # your code


answer_3 = None  # your answer: the function, answer_3 = kinetics

# %%
check("01.3", answer_3, p=p)
