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
# # Lesson 08 — Velocity obstacles
#
# The paper avoids obstacles with **velocity obstacles** (VO, Fiorini & Shiller 1998; paper
# Section 4, Eqs. (22)–(23); {eq}`eq-vo-cone` and {ref}`choice-obstacle-point`,
# {ref}`choice-paper-obstacles`). Its equations are lost, so the
# course follows the reconstruction of {eq}`eq-vo-cone` (INFERRED) as settled by
# {ref}`choice-obstacle-point`:
#
# 1. the collision cone and the VO test: is the ego vehicle on a collision course?
# 2. the time to collision $t_c$, in closed form and by a brute-force sweep,
# 3. the position to avoid, for a static and a moving obstacle,
# 4. the linearised obstacle terms, and why a half-plane is conservative,
# 5. a short closed loop: the paper's soft penalty against the hard half-plane and its chance
#    version,
# 6. why an obstacle centred on the path holds a linearised half-plane back (a near-deadlock,
#    {ref}`choice-paper-obstacles`),
# 7. why one avoided point per obstacle makes the vessel brake and loop behind a crossing
#    obstacle, measured ({ref}`choice-obstacle-per-stage`).
#
# Set `PMPC_FAST=1` for shorter closed loops.

# %%
import dataclasses

import numpy as np

from pmpc_edu import metrics, plots, scenarios, widgets
from pmpc_edu import obstacles as obs
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.exercises import by_mode, check
from pmpc_edu.reference import RampReference
from pmpc_edu.simulate import simulate

paper = scenarios.load("paper")
p, Ts = paper.usv, paper.mpc.Ts
r_A = p.r_A  # ego radius 0.5 sqrt(L^2 + W^2) ({ref}`choice-paper-obstacles`)
# the paper scenario's two obstacles ({ref}`choice-paper-obstacles`)
moving, stationary = paper.obstacles
print(f"ego radius r_A = {r_A:.3f} m")
for ob in paper.obstacles:
    print(
        f"{ob.name:10s} p(0) = {ob.position}, v = {ob.velocity}, r = {ob.radius} m, "
        f"gain K = {ob.gain}, margin rho = {ob.rho} m"
    )
rng = np.random.default_rng(8)

# %% [markdown]
# ## 1. The collision cone and the VO test ({eq}`eq-vo-cone`)
#
# Shrink the ego vehicle A to its centre and grow the obstacle B by $r_A$: a disc of radius
# $R = r_A + r_B$ around $p_B$. With $\Delta p = p_B - p_A$, A hits B if the ray of the
# *relative* velocity $v_A - v_B$ from $p_A$ meets that disc, i.e. if $v_A - v_B$ lies in the
# **collision cone**: the cone around the direction of $\Delta p$ with half-angle
# $\arcsin(R/\|\Delta p\|)$ — and points toward B, not away. Shifting the cone by $v_B$ gives
# the **velocity obstacle** $VO = CC \oplus v_B$: A is on a collision course iff $v_A \in VO$.
#
# By hand, for random ego velocities against the paper's moving obstacle, seen from the start:

# %%
p_A = np.zeros(2)
p_B, v_B, R = moving.position, moving.velocity, r_A + moving.radius
dp = p_B - p_A
half_angle = np.arcsin(R / np.linalg.norm(dp))
v_samples = rng.uniform(-2.0, 2.0, size=(200, 2))
inside_hand = []
for v_A in v_samples:
    dv = v_A - v_B
    angle = np.arccos(dp @ dv / (np.linalg.norm(dp) * np.linalg.norm(dv)))
    inside_hand.append(angle <= half_angle)  # the angle test also rejects dv pointing away
inside_lib = [obs.in_velocity_obstacle(p_A, v_A, r_A, [moving])[0] for v_A in v_samples]
assert inside_hand == inside_lib
axis_lib, half_lib = obs.cone_geometry(p_A, r_A, p_B[None], [moving.radius])
np.testing.assert_allclose([axis_lib[0], half_lib[0]], [np.arctan2(dp[1], dp[0]), half_angle])
print(
    f"{sum(inside_hand)} of {len(v_samples)} random velocities are in the VO;"
    " the library agrees on every one"
)

# %% [markdown]
# The paper's ramp asks for $v_A = (1, 1)$ m/s from the start. Against the moving obstacle that
# is a collision course (the relative velocity $(1.5, 0.5)$ points straight at $p_B = (18, 6)$:
# the obstacle crosses the path at about 12 s, {ref}`choice-paper-obstacles`). Against the
# stationary one, too —
# it sits 0.7 m off the line, closer than $R$.

# %%
v_ramp = np.array([1.0, 1.0])
fig, axes = plots.new_figure(1, 2)
for ax, ob in zip(axes, paper.obstacles, strict=True):
    plots.plot_velocity_obstacle(ax, p_A, v_ramp, r_A, ob, length=2.5)
    ax.set_title(f"VO of the {ob.name} obstacle at t = 0")
plots.show()
print("in the VO:", obs.in_velocity_obstacle(p_A, v_ramp, r_A, paper.obstacles))

# %% [markdown]
# ## 2. Time to collision ({eq}`eq-time-to-collision`)
#
# On a collision course the first contact is the smallest $t \ge 0$ with
# $\|\Delta p - \Delta v\, t\| = R$, $\Delta v = v_A - v_B$. Squaring gives a quadratic in $t$:
#
# $$t_c=\frac{\Delta p\cdot\Delta v-\sqrt{(\Delta p\cdot\Delta v)^2
# -\|\Delta v\|^2(\|\Delta p\|^2-R^2)}}{\|\Delta v\|^2}.$$
#
# By hand, against a brute-force sweep of the distance on a fine time grid, and against the
# library:

# %%
dv = v_ramp - v_B
b, a, c0 = dp @ dv, dv @ dv, dp @ dp - R**2
t_c_hand = (b - np.sqrt(b**2 - a * c0)) / a
t_grid = np.arange(0.0, 40.0, 1e-3)
distance = np.linalg.norm(dp[None] - t_grid[:, None] * dv[None], axis=1)
t_c_sweep = t_grid[np.argmax(distance <= R)]  # the first time within R
t_c_lib = obs.time_to_collision(p_A, v_ramp, r_A, [moving])[0]
print(f"t_c: closed form {t_c_hand:.4f} s, sweep {t_c_sweep:.3f} s, library {t_c_lib:.4f} s")
assert abs(t_c_hand - t_c_sweep) < 2e-3
np.testing.assert_allclose(t_c_lib, t_c_hand, rtol=1e-12)

# %% [markdown]
# Edge cases ({ref}`choice-obstacle-point`): overlapping discs give $t_c = 0$; a relative velocity
# pointing away
# ($\Delta p\cdot\Delta v \le 0$), a ray that misses (negative discriminant) or no relative
# motion give "no collision possible", $t_c = \infty$:

# %%
cases = {
    "overlap": (np.array([17.5, 6.0]), v_ramp),
    "moving apart": (p_A, -v_ramp),
    "ray misses": (p_A, np.array([0.0, 1.0])),
    "same velocity": (p_A, v_B),
}
for name, (pos, vel) in cases.items():
    print(f"{name:14s} t_c = {obs.time_to_collision(pos, vel, r_A, [moving])[0]}")

# %% [markdown]
# ## 3. The position to avoid: static vs moving ({ref}`choice-obstacle-point`)
#
# The paper computes the position to avoid from $t_c$ with a product it calls "⊙"; the
# reconstruction reads it as the obstacle's predicted centre at the anticipated collision,
# $p_{A,o} = p_B + t_c v_B$. A static obstacle is avoided where it is; a moving one where it
# will be.

# %%
p_avoid_hand = p_B + t_c_hand * v_B
p_avoid, active = obs.avoided_position(p_A, v_ramp, r_A, paper.obstacles)
np.testing.assert_allclose(p_avoid[0], p_avoid_hand)
np.testing.assert_allclose(p_avoid[1], stationary.position)  # static: its own centre
for ob, pa, act in zip(paper.obstacles, p_avoid, active, strict=True):
    print(f"{ob.name:10s} active = {act}, avoid p_A = {pa.round(2)}")

fig, ax = plots.new_figure()
plots.plot_obstacles(ax, paper.obstacles, 0.0, r_A=r_A)
plots.plot_obstacles(ax, [moving], t_c_hand)  # the moving one at t_c
ax.plot(*p_avoid.T, "kx", ms=10, label="positions to avoid")
ax.plot([0, 50], [0, 50], "k:", lw=1, label="path")
ax.legend(fontsize="small")
ax.set_title("obstacles at t = 0 and at t_c")
plots.show()

# %% [markdown]
# ## 4. Linearised obstacle terms; why a half-plane is conservative ({ref}`choice-obstacle-point`)
#
# "Stay outside the disc", $\|p - c\| \ge R$, is not a convex constraint, so a convex
# subproblem cannot hold it. The distance $\|p - c\|$ itself is convex, and a convex function
# lies above its tangents. About the nominal point $\bar p$ the tangent is the *linearised
# distance*
#
# $$n^T(p - c) \le \|p - c\|,\qquad n = \frac{\bar p - c}{\|\bar p - c\|}
# \quad\text{(Cauchy–Schwarz)},$$
#
# exact along the ray through $\bar p$. So the half-plane $n^T(p - c) \ge R$ lies entirely
# outside the disc: it is **conservative** (it also forbids some free space). The paper's soft
# **penalty** uses the same linearisation inside a squared hinge,
# $K\sum_i \max(0, R_o - n_i^T(p_i - p_{A,o}))^2$ with $R_o = r_A + r_o + \rho_o$; the hard
# `halfplane` imposes $n_i^T p_i \ge g_i$, and `chance` adds $\kappa(\varepsilon)\sqrt{n^T
# \Sigma_{pos} n}$ to its offset. By hand on a grid:

# %%
c_ob, R_o = stationary.position, obs.safety_radius(stationary, r_A)
p_bar = np.array([24.0, 23.0])
n_hand = (p_bar - c_ob) / np.linalg.norm(p_bar - c_ob)
grid = np.stack(np.meshgrid(np.linspace(20, 35, 61), np.linspace(20, 35, 61)), -1).reshape(-1, 2)
lin_hand = (grid - c_ob) @ n_hand
lin_lib, grad = obs.linearised_distance(grid, p_bar, c_ob)
np.testing.assert_allclose(lin_lib, lin_hand, atol=1e-12)
assert np.all(lin_hand <= np.linalg.norm(grid - c_ob, axis=1) + 1e-12)  # never overestimates
print("the linearised distance never exceeds the true distance on the grid")

# the hinge penalty for a short plan, by hand and by the library
plan = p_bar + np.outer(np.linspace(0, 3, 6), [1.0, 1.0])  # a straight plan (6, 2) toward c
n_i, g_i = obs.penalty_terms(plan, c_ob, R_o)
hinge_hand = np.maximum(0.0, R_o - np.sum(n_i * (plan - c_ob), axis=1))
value = obs.penalty_value(plan, plan, c_ob, R_o, stationary.gain, True)
np.testing.assert_allclose(value, stationary.gain * np.sum(hinge_hand**2))
print(f"penalty of the straight plan: {value:.2f} (intrusions {hinge_hand.round(2)} m)")

# %%
fig, axes = plots.new_figure(1, 2)
plots.plot_halfplane(axes[0], p_bar, c_ob, R_o, extent=4.0)
axes[0].set_title("tangent half-plane about a nominal point")
plots.plot_halfplane(axes[1], np.array([31.0, 24.5]), c_ob, R_o, extent=4.0)
axes[1].set_title("another nominal point, another half-plane")
plots.show()

# %% [markdown]
# ## 5. A short closed loop: penalty, half-plane, chance
#
# A small static obstacle 0.57 m to port of the path, met after about 3.6 s (the test fixture's
# obstacle, rebuilt here from the paper scenario). The paper's soft penalty with a small gain
# ($K = 20$, the test fixture's) and with the paper scenario's stationary gain, then the hard
# half-plane and its chance version ({ref}`choice-obstacle-point`). The score is the minimum
# separation
# $\|p - p_o\| - (r_A + r_o)$ (negative = collision; `metrics.min_separation`).

# %%
small = obs.Obstacle("static", (4.0, 3.2), radius=0.5, gain=20.0, rho=0.5)
short = paper.replace(
    obstacles=(small,), mpc=dataclasses.replace(paper.mpc, N=10), T_sim=6.0
)  # 6 s in both modes: the encounter is at 3.6 s
variants = {
    "penalty, K = 20": (short, "penalty"),
    f"penalty, K = {stationary.gain:g}": (
        short.replace(obstacles=(dataclasses.replace(small, gain=stationary.gain),)),
        "penalty",
    ),
    "halfplane": (short, "halfplane"),
    "chance": (short, "chance"),
}
results, separation = {}, {}
for name, (scen, form) in variants.items():
    results[name] = simulate(scen, ProbabilisticNMPC(scen, obstacles=form), seed=1)
    separation[name] = metrics.min_separation(results[name], scen)[0]["static"]
    print(f"{name:20s} min separation {separation[name]:+.3f} m")
assert separation["halfplane"] > 0 and separation["chance"] > 0
assert separation[f"penalty, K = {stationary.gain:g}"] > separation["penalty, K = 20"]

fig, ax = plots.new_figure()
for name, res in results.items():
    plots.plot_trajectory(ax, res.x, arrows=0, label=name)
plots.plot_obstacles(ax, [small], r_A=r_A)
plots.show()

# %% [markdown]
# The penalty is *soft*: it trades intrusion against tracking, and its activation comes from
# the VO test at the current estimate. With a small gain it is too weak for this vehicle and
# tracking weight and the vehicle clips the obstacle (look at the separations above); a larger
# gain keeps it away, at the price of harder manoeuvres (the gains are placeholders,
# {ref}`choice-paper-obstacles`). The half-plane is a hard constraint (with an exact-penalty
# slack only for feasibility) and keeps its distance; `chance` adds a margin for the predicted
# position uncertainty.
#
# ## 6. An obstacle centred on the path ({ref}`choice-paper-obstacles`)
#
# Place the stationary obstacle **on** the line, at (27, 27), and approach it head-on. Every
# nominal point ahead of it lies on the line, so every normal $n_i$ points straight back along
# the path and every half-plane is a wall *perpendicular* to it. A small sideways move does not
# relax such a wall to first order, so the QP plans to stop in front of it — and the next
# linearisation, about that plan, gives the same walls: in exact arithmetic the linearised
# half-plane would **deadlock**. In practice an asymmetry (noise, the current, rounding) tilts
# the normals, and the vehicle slows down before it slides round. Off the line, at
# (27.5, 26.5) as in the paper scenario, the normals are tilted from the start.

# %%
fig, axes = plots.new_figure(1, 2)
R_big = obs.safety_radius(stationary, r_A)
for ax, centre in zip(axes, [(27.0, 27.0), (27.5, 26.5)], strict=True):
    plots.plot_halfplane(ax, np.array([24.0, 24.0]), np.array(centre), R_big, extent=3.0)
    ax.plot([20, 34], [20, 34], "k:", lw=1)
    ax.set_title(f"obstacle at {centre}, nominal point on the path")
plots.show()

# %% [markdown]
# A closed loop with the half-plane shows it: the reference starts at (22, 22), 5 m before the
# obstacle, and we follow the progress along the path.

# %%
approach = RampReference(start=(22.0, 22.0), end=(50.0, 50.0))
x_start = np.array([22.0, 22.0, np.pi / 4, 0.0, 0.0, 0.0])
T_d12 = by_mode(full=12.0, fast=7.5)
progress, slowest = {}, {}
for centre in [(27.0, 27.0), (27.5, 26.5)]:
    ob = dataclasses.replace(stationary, position=np.array(centre))
    scen = paper.replace(obstacles=(ob,), reference=approach, x0=x_start)
    res = simulate(scen, ProbabilisticNMPC(scen, obstacles="halfplane"), seed=1, T_sim=T_d12)
    name = f"obstacle at {centre}"
    progress[name] = approach.along_track(res.x[:, :2])
    along_speed = np.diff(progress[name])[20:] / Ts  # after the 2 s start from rest
    slowest[name] = along_speed.min()
    sep = metrics.min_separation(res, scen)[0]["stationary"]
    print(
        f"{name}: min separation {sep:.2f} m, progress after 7 s {progress[name][70]:.2f} m, "
        f"slowest speed along the path {slowest[name]:.2f} m/s at "
        f"t = {(np.argmin(along_speed) + 21) * Ts:.1f} s"
    )
centred, offset = progress.values()
assert centred[70] < offset[70]  # after 7 s the centred obstacle has held the vehicle back
assert 0.0 < slowest["obstacle at (27.0, 27.0)"] < slowest["obstacle at (27.5, 26.5)"]

fig, ax = plots.new_figure()
plots.plot_signals(ax, res.t, progress, ylabel="progress along the path [m]")
ax.set_title("half-plane: a centred obstacle slows the approach")
plots.show()

# %% [markdown]
# With the centred obstacle the vehicle slows down in front of the wall — its speed along the
# path drops to about half the offset case's (printed above) — before a side wins (compare the
# progress around 5–7 s); off the line it steers round sooner. It does not stop: the near-
# deadlock costs about a metre of progress, and is one reason why the paper scenario puts the
# stationary obstacle just off the line ({ref}`choice-paper-obstacles`).
#
# ## 7. One avoided point or one position per stage: the loop
#
# Section 3's single avoided point $p_B + t_c v_B$ is also available as a controller form,
# `obstacles="vo_point"`; the default `penalty` applies the same squared hinge at *every* stage
# against the obstacle's predicted position *at that stage*, $p_B + v_B(t + iT_s)$
# ({ref}`choice-obstacle-per-stage`). On the paper scenario the single point fails in an
# instructive way. The reference meets the moving obstacle dead-centre — at 12 s both are at
# (12, 12) — so the hinge has no side preference and brakes; once the safety discs overlap,
# $t_c = 0$ and the point is the obstacle's *current* centre, frozen over the horizon, and the
# vehicle is pushed sideways, ahead of the obstacle, until it slides round its bow: a loop
# instead of a pass astern of it. First the dead-centre meeting, by hand:

# %%
t_meet = 12.0
miss = np.linalg.norm(paper.reference(t_meet)[:2] - moving.position_at(t_meet))
print(f"at t = {t_meet:g} s: reference {paper.reference(t_meet)[:2]}, obstacle "
      f"{moving.position_at(t_meet)}, miss distance {miss:.3f} m")
assert miss < 1e-9

# %% [markdown]
# Both forms in closed loop on the paper scenario, same seed, up to just past the crossing in
# fast mode (20 s: the loop is over by then) and to past the stationary obstacle in full mode.
# The **backtracking** is the largest drop of $x$ or $y$ below its running maximum after the
# first 3 s (the path runs north-east, so on a loop-free pass neither coordinate ever falls
# back); above 0.5 m it is a loop. By hand, then against `metrics.path_metrics`:

# %%
T_loop = by_mode(full=30.0, fast=20.0)
loop_runs, backtrack = {}, {}
for form in ("penalty", "vo_point"):
    res = simulate(paper, ProbabilisticNMPC(paper, obstacles=form), seed=0, T_sim=T_loop)
    late = res.t >= 3.0
    drops = [np.max((np.maximum.accumulate(res.x[:, c]) - res.x[:, c])[late]) for c in (0, 1)]
    pm = metrics.path_metrics(res, paper)
    np.testing.assert_allclose(max(drops), pm["backtrack"], rtol=1e-12)
    loop_runs[form], backtrack[form] = res, pm["backtrack"]
    print(f"{form:9s} backtracking: x {drops[0]:.2f} m, y {drops[1]:.2f} m; min separation "
          f"from the moving obstacle {pm['obstacles']['moving']['min_sep']:+.2f} m (at "
          f"{pm['obstacles']['moving']['t_closest']:.1f} s); max heading deviation "
          f"{pm['max_heading_dev']:.0f} deg")
assert backtrack["vo_point"] > 0.5 > backtrack["penalty"]

fig, axes = plots.new_figure(1, 2, figsize=(11.0, 4.6))
plots.plot_trajectories(axes[0], loop_runs, paper.replace(obstacles=(moving,)))
axes[0].set_title(f"penalty (per stage) vs vo_point (one point), first {T_loop:g} s")
plots.plot_backtracking(axes[1], loop_runs, axis=0)
axes[1].set_title("x and its running maximum: the drop is the backtracking")
plots.show()

# %% [markdown]
# The per-stage hinge passes astern of the crossing obstacle without falling back (its normals,
# taken from the obstacle's *future* positions, point astern of it from 12 s on). The single
# point brakes in front of the obstacle, is carried sideways with it and falls back in $x$
# (the shaded drop) before it gets round — and in this run the hinge, soft and frozen on the
# obstacle's current centre, even lets the hulls overlap (negative separation above). That is
# why the default form is the per-stage one ({ref}`choice-obstacle-per-stage`). The whole
# 70 s runs:
#
#     pmpc-edu reproduce --out per_stage      # the default, per-stage form (both controllers)
#     pmpc-edu simulate --scenario paper --obstacles vo_point --json vo_point.json --save vo_point
#
# `obstacles="vo_cone"` keeps the relative *velocity* outside one edge of the cone instead,
# the side chosen once per encounter. `docs/encounters.md` compares every form over a battery
# of encounters.

# %% [markdown]
# ## 8. Explore: the obstacle's speed and heading
#
# `widgets.explore_vo(speed, heading_deg)` puts an obstacle of radius 1 m at (12, 3) m, moving
# at `speed` on `heading_deg` (from north, clockwise), in front of the ego vehicle going north
# at 1.5 m/s, and draws the plane (with the position to avoid, $p_B + t_cv_B$, when the VO test
# fires) and the velocity obstacle. Called once here; the sliders below run the same function
# (in Jupyter, with ipywidgets installed).

# %%
crossing = widgets.explore_vo(speed=0.5, heading_deg=225.0)
same = obs.time_to_collision(crossing["p_A"], crossing["v_A"], crossing["r_A"],
                             [crossing["obstacle"]])[0]  # fmt: skip
np.testing.assert_allclose(crossing["t_c"], same)
print(f"in VO: {crossing['active']}, t_c = {crossing['t_c']:.2f} s, avoid "
      f"{crossing['p_avoid'].round(2)} m")
assert crossing["active"] and not widgets.vo_setting(0.5, 45.0)["active"]  # away: no collision

# %% tags=["remove-output"]
widgets.vo_widget()

# %% [markdown]
# ## Exercises
#
# **Exercise 08.1.** A head-on encounter: the ego vehicle (radius $r_A$ of this lesson's
# vehicle) is at the origin moving north at 1.5 m/s; an obstacle of radius 1 m is 20 m due
# north, moving south at 0.5 m/s. What is the time to collision $t_c$ in seconds?

# %%
answer_1 = None  # your answer: a number in s

# %%
check("08.1", answer_1, p=p)

# %% [markdown]
# **Exercise 08.2 (code).** Write the VO test of §1 for one obstacle:
# `in_vo(p_A, v_A, p_B, v_B, R)` returns `True` when the ego velocity `v_A` lies in the velocity
# obstacle of a disc of radius `R` (the sum of both radii) at `p_B` moving with `v_B`, i.e. when
# the discs will touch if both keep their velocities. Mind the edge cases: discs that already
# overlap, no relative motion, moving apart.
# The check calls your function on edge cases and on random cases and compares every
# result with the library; a wrong result gets the hint of the mistake that reproduces it.

# %%
def in_vo(p_A, v_A, p_B, v_B, R):
    """True if v_A is in the velocity obstacle of the disc (p_B, v_B, R)."""
    raise NotImplementedError  # your code


answer_2 = None  # your answer: the function, answer_2 = in_vo

# %%
check("08.2", answer_2)
