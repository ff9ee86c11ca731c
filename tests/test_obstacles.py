"""Tests of pmpc_edu.obstacles: velocity-obstacle geometry and the linearised obstacle terms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.stats import norm

from pmpc_edu.obstacles import (
    Obstacle,
    avoided_position,
    chance_margin,
    collision_cone,
    collision_time,
    cone_edge_normals,
    cone_geometry,
    cone_side,
    halfplane_terms,
    in_velocity_obstacle,
    linearised_distance,
    penalty_terms,
    penalty_value,
    predicted_centres,
    predicted_covariances,
    safety_radius,
    separation,
    time_to_collision,
    unit_normals,
    vo_cone_terms,
)

ORIGIN = np.zeros(2)
EAST_X = np.array([1.0, 0.0])  # ego velocity +x (north) at 1 m/s


def spec_t_c(dp, dv, R):
    """SPEC §4.2 formula written out literally (independent of the module's stable form)."""
    dot, dv2 = dp @ dv, dv @ dv
    return (dot - np.sqrt(dot**2 - dv2 * (dp @ dp - R**2))) / dv2


# ---------------------------------------------------------------- Obstacle


def test_obstacle_fields_are_read_only_arrays_and_prediction():
    o = Obstacle("moving", [18, 6], [-0.5, 0.5], radius=1.0, gain=2.0, rho=0.3)
    assert o.position.dtype == float and o.position.shape == (2,)
    with pytest.raises(ValueError):
        o.position[0] = 1.0
    np.testing.assert_allclose(o.position_at(2.0), [17.0, 7.0])
    np.testing.assert_allclose(o.position_at([0.0, 4.0]), [[18, 6], [16, 8]])
    assert o.position_at(np.zeros((3, 5))).shape == (3, 5, 2)
    assert not o.is_static
    s = Obstacle("stationary", (27.5, 26.5), radius=2.0)
    assert s.is_static
    np.testing.assert_allclose(s.position_at(100.0), [27.5, 26.5])


def test_obstacle_equality_and_hash():
    a = Obstacle("a", [1, 2], [0, 1])
    b = Obstacle("a", np.array([1.0, 2.0]), (0.0, 1.0))
    assert a == b and hash(a) == hash(b)
    assert a != Obstacle("a", [1, 2], [0, 1], radius=2.0)
    assert len({a, b}) == 1


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(name="o", position=[0, 0], radius=-1.0), "radius"),
        (dict(name="o", position=[0, 0], radius=0.0), "radius"),
        (dict(name="o", position=[np.nan, 0]), "position"),
        (dict(name="o", position=[0, 0, 0]), "position"),
        (dict(name="o", position=[0, 0], velocity=[1.0]), "velocity"),
        (dict(name="o", position=[0, 0], velocity=[np.inf, 0]), "velocity"),
        (dict(name="", position=[0, 0]), "name"),
        (dict(name="  ", position=[0, 0]), "name"),
        (dict(name=3, position=[0, 0]), "name"),
        (dict(name="o", position=[0, 0], gain=-0.1), "gain"),
        (dict(name="o", position=[0, 0], rho=-0.1), "rho"),
    ],
)
def test_obstacle_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        Obstacle(**kwargs)


# ---------------------------------------------------------------- hand-computed encounters


def test_head_on():
    o = Obstacle("b", [10, 0], [-1, 0], radius=1.0)
    t_c = time_to_collision(ORIGIN, EAST_X, 1.0, [o])
    assert t_c.shape == (1,)
    assert t_c[0] == pytest.approx((10 - 2) / 2)  # closing speed 2, gap 10 - R
    assert t_c[0] == pytest.approx(spec_t_c(np.array([10.0, 0]), np.array([2.0, 0]), 2.0))
    p_avoid, active = avoided_position(ORIGIN, EAST_X, 1.0, [o])
    assert active.tolist() == [True]
    np.testing.assert_allclose(p_avoid, [[6.0, 0.0]])  # (10, 0) + 4 (-1, 0)
    assert in_velocity_obstacle(ORIGIN, EAST_X, 1.0, o).tolist() == [True]


def test_crossing():
    # ego at (t, 0); obstacle at (10, -8 + t); |(10 - t, t - 8)| = 2 -> t^2 - 18 t + 80 = 0 -> 8, 10
    o = Obstacle("b", [10, -8], [0, 1], radius=1.0)
    t_c = time_to_collision(ORIGIN, EAST_X, 1.0, [o])
    assert t_c[0] == pytest.approx(8.0)
    p_avoid, active = avoided_position(ORIGIN, EAST_X, 1.0, [o])
    assert active[0]
    np.testing.assert_allclose(p_avoid[0], [10.0, 0.0])
    # at t_c the centres are exactly R apart
    assert np.linalg.norm(EAST_X * 8.0 - o.position_at(8.0)) == pytest.approx(2.0)


def test_diverging_is_inactive():
    o = Obstacle("b", [-10, 0], [0, 0], radius=1.0)  # behind the ego, which moves away
    assert np.isinf(time_to_collision(ORIGIN, EAST_X, 1.0, [o])[0])
    p_avoid, active = avoided_position(ORIGIN, EAST_X, 1.0, [o])
    assert not active[0]
    np.testing.assert_allclose(p_avoid[0], o.position)
    # also when the obstacle is ahead but faster in the same direction
    o2 = Obstacle("c", [10, 0], [2, 0])
    assert np.isinf(time_to_collision(ORIGIN, EAST_X, 1.0, [o2])[0])


def test_stationary_on_and_off_path():
    on = Obstacle("on", [10, 0], radius=1.0)
    off = Obstacle("off", [10, 3], radius=0.5)  # miss distance 3 > R = 1.5
    t_c = time_to_collision(ORIGIN, EAST_X, 1.0, [on, off])
    assert t_c[0] == pytest.approx(8.0)
    assert np.isinf(t_c[1])
    p_avoid, active = avoided_position(ORIGIN, EAST_X, 1.0, [on, off])
    assert active.tolist() == [True, False]
    np.testing.assert_allclose(p_avoid, [on.position, off.position])  # static: its own position
    # a miss by exactly less than R is a hit: (10, 1.4) with R = 1.5
    near = Obstacle("near", [10, 1.4], radius=0.5)
    assert in_velocity_obstacle(ORIGIN, EAST_X, 1.0, [near])[0]


@pytest.mark.parametrize("v_o", [(0.0, 0.0), (-1.0, 0.0), (1.0, 0.0), (5.0, 5.0)])
def test_overlap_gives_zero_and_active(v_o):
    o = Obstacle("b", [1.0, 0.5], v_o, radius=1.0)  # |dp| = 1.118 < R = 2
    with np.errstate(all="raise"):
        t_c = time_to_collision(ORIGIN, EAST_X, 1.0, [o])
        p_avoid, active = avoided_position(ORIGIN, EAST_X, 1.0, [o])
    assert t_c[0] == 0.0
    assert active[0]
    np.testing.assert_allclose(p_avoid[0], o.position)
    assert np.all(np.isfinite(p_avoid))


def test_zero_relative_velocity_is_inactive():
    o = Obstacle("b", [10, 0], [1, 0], radius=1.0)  # same velocity as the ego
    assert np.isinf(time_to_collision(ORIGIN, EAST_X, 1.0, [o])[0])
    assert not in_velocity_obstacle(ORIGIN, EAST_X, 1.0, [o])[0]
    # below the 1e-9 threshold too
    o2 = Obstacle("c", [10, 0], [1 - 1e-11, 0])
    assert np.isinf(time_to_collision(ORIGIN, EAST_X, 1.0, [o2])[0])


def test_time_argument_uses_predicted_obstacle_position():
    o = Obstacle("b", [10, 0], [-1, 0], radius=1.0)
    # at t = 2 the obstacle is at (8, 0): t_c = (8 - 2)/2 = 3 from an ego at the origin
    assert time_to_collision(ORIGIN, EAST_X, 1.0, [o], t=2.0)[0] == pytest.approx(3.0)
    p_avoid, _ = avoided_position(ORIGIN, EAST_X, 1.0, [o], t=2.0)
    np.testing.assert_allclose(p_avoid[0], [5.0, 0.0])


def test_vectorised_matches_single_and_array_forms():
    obs = [
        Obstacle("a", [10, 0], [-1, 0]),
        Obstacle("b", [10, -8], [0, 1]),
        Obstacle("c", [-10, 0]),
        Obstacle("d", [1, 0.5], radius=2.0),
    ]
    t_all = time_to_collision(ORIGIN, EAST_X, 1.0, obs)
    for k, o in enumerate(obs):
        assert t_all[k] == time_to_collision(ORIGIN, EAST_X, 1.0, o)[0]
    P = np.array([o.position for o in obs])
    V = np.array([o.velocity for o in obs])
    r = np.array([o.radius for o in obs])
    np.testing.assert_array_equal(collision_time(ORIGIN, EAST_X, 1.0, P, V, r), t_all)
    np.testing.assert_array_equal(
        collision_cone(ORIGIN, EAST_X, 1.0, P, V, r), in_velocity_obstacle(ORIGIN, EAST_X, 1.0, obs)
    )
    assert time_to_collision(ORIGIN, EAST_X, 1.0, []).shape == (0,)
    p_avoid, active = avoided_position(ORIGIN, EAST_X, 1.0, [])
    assert p_avoid.shape == (0, 2) and active.shape == (0,)


def test_bad_obstacle_arguments():
    with pytest.raises(ValueError, match="obstacles"):
        time_to_collision(ORIGIN, EAST_X, 1.0, [(10, 0)])
    with pytest.raises(ValueError, match="p_A"):
        time_to_collision([0, 0, 0], EAST_X, 1.0, [])
    with pytest.raises(ValueError, match="r_A"):
        time_to_collision(ORIGIN, EAST_X, -1.0, [])
    with pytest.raises(ValueError, match="r_B"):
        collision_cone(ORIGIN, EAST_X, 1.0, [[1, 0]], [[0, 0]], [-1.0])


# ---------------------------------------------------------------- brute force and cone geometry


def _random_configs(rng, n):
    dp = rng.uniform(-10, 10, (n, 2))
    R = rng.uniform(0.4, 3.5, n)
    speed = rng.uniform(0.1, 3.0, n)
    aim = rng.random(n) < 0.5  # half of them roughly aimed at the obstacle
    ang = np.where(aim, np.arctan2(dp[:, 1], dp[:, 0]) + rng.uniform(-0.6, 0.6, n),
                   rng.uniform(-np.pi, np.pi, n))  # fmt: skip
    dv = speed[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return dp, dv, R


def test_t_c_against_brute_force_sweep():
    rng = np.random.default_rng(20260101)
    dp, dv, R = _random_configs(rng, 400)
    v_B = rng.uniform(-1, 1, dp.shape)
    p_A = rng.uniform(-5, 5, 2)
    # split R between ego and obstacle, and express everything in absolute terms
    r_A = 0.3 * R
    t_c = np.array([collision_time(p_A, dv[k] + v_B[k], r_A[k], p_A + dp[k], v_B[k], R[k] - r_A[k])
                    for k in range(len(R))])  # fmt: skip
    in_vo = np.array([collision_cone(p_A, dv[k] + v_B[k], r_A[k], p_A + dp[k], v_B[k],
                                     R[k] - r_A[k]) for k in range(len(R))])  # fmt: skip
    np.testing.assert_array_equal(in_vo, np.isfinite(t_c))
    tested = skipped = 0
    for k in range(len(R)):
        n_dv = np.linalg.norm(dv[k])
        T = (np.linalg.norm(dp[k]) + R[k]) / n_dv + 1.0
        grid = np.linspace(0.0, T, 40001)
        dt = grid[1]
        dist = np.linalg.norm(dp[k] - grid[:, None] * dv[k], axis=1)
        hits = np.flatnonzero(dist <= R[k])
        if np.isinf(t_c[k]):
            assert hits.size == 0, k
            continue
        cross = dp[k, 0] * dv[k, 1] - dp[k, 1] * dv[k, 0]
        chord = 2 * np.sqrt(max(n_dv**2 * R[k] ** 2 - cross**2, 0)) / n_dv**2  # time inside
        if t_c[k] > 0 and chord < 2 * dt:  # grazing: the grid may step over the contact
            skipped += 1
            continue
        assert hits.size > 0, k
        assert t_c[k] <= grid[hits[0]] + 1e-9 and grid[hits[0]] - t_c[k] <= dt + 1e-9, k
        if t_c[k] > 0:
            assert t_c[k] == pytest.approx(spec_t_c(dp[k], dv[k], R[k]), rel=1e-9, abs=1e-12)
        tested += 1
    n_finite = int(np.isfinite(t_c).sum())
    assert n_finite >= 100 and len(R) - n_finite >= 100  # both outcomes well represented
    assert skipped <= 0.05 * n_finite and tested >= 100
    assert np.any(t_c == 0.0)  # some overlapping configurations were exercised


def test_cone_geometry_hand_values():
    axis, half = cone_geometry(ORIGIN, 1.0, [[10, 0], [0, 5], [1, 1]], [1.0, 1.5, 1.0])
    np.testing.assert_allclose(axis, [0.0, np.pi / 2, np.pi / 4])
    np.testing.assert_allclose(half[:2], [np.arcsin(0.2), np.arcsin(0.5)])
    assert half[2] == np.pi / 2  # overlapping: the whole plane collides


@settings(max_examples=300, deadline=None)
@given(
    dp=st.tuples(st.floats(-20, 20), st.floats(-20, 20)),
    dv=st.tuples(st.floats(-3, 3), st.floats(-3, 3)),
    v_B=st.tuples(st.floats(-2, 2), st.floats(-2, 2)),
    r_A=st.floats(0.05, 2.0),
    r_B=st.floats(0.05, 3.0),
)
def test_vo_membership_matches_cone_angles(dp, dv, v_B, r_A, r_B):
    dp, dv, v_B = np.array(dp), np.array(dv), np.array(v_B)
    R = r_A + r_B
    assume(np.linalg.norm(dp) > R + 1e-6 and np.linalg.norm(dv) > 1e-3)
    axis, half = cone_geometry(ORIGIN, r_A, dp, r_B)
    ang = np.arctan2(dv[1], dv[0]) - axis
    ang = abs(np.arctan2(np.sin(ang), np.cos(ang)))  # angle between v_A - v_B and the cone axis
    assume(abs(ang - half) > 1e-7)
    in_vo = collision_cone(ORIGIN, dv + v_B, r_A, dp, v_B, r_B)
    assert bool(in_vo) == bool(ang <= half)
    assert bool(in_vo) == bool(np.isfinite(collision_time(ORIGIN, dv + v_B, r_A, dp, v_B, r_B)))


# ---------------------------------------------------------------- normals and linearisation


def test_unit_normals_direction_and_degenerate_fallback():
    p_bar = np.array([[3.0, 4.0], [1.0, 1.0], [1.0, 2.0]])
    n = unit_normals(p_bar, [0.0, 0.0])
    np.testing.assert_allclose(n, p_bar / np.linalg.norm(p_bar, axis=1)[:, None])
    # a nominal point on the centre: left (port) normal of the path direction (d_y, -d_x)
    p_bar = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])
    n = unit_normals(p_bar, [0.0, 0.0])
    np.testing.assert_allclose(n[0], np.array([1.0, -1.0]) / np.sqrt(2))
    n = unit_normals(p_bar, p_bar)  # every point degenerate; last uses the last segment
    np.testing.assert_allclose(n, np.tile([1.0, -1.0], (3, 1)) / np.sqrt(2))
    n = unit_normals(p_bar, p_bar, path_dir=[0.0, 3.0])
    np.testing.assert_allclose(n, np.tile([1.0, 0.0], (3, 1)))
    n = unit_normals([[5.0, 5.0]], [5.0, 5.0])  # one point: path direction falls back to (0, 1)
    np.testing.assert_allclose(n, [[1.0, 0.0]])
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    with pytest.raises(ValueError, match="centres"):
        unit_normals(p_bar, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="p_bar"):
        unit_normals(np.zeros((3, 3)), ORIGIN)


def test_linearised_distance_value_gradient_and_conservatism():
    rng = np.random.default_rng(7)
    c = np.array([2.0, -1.0])
    for _ in range(20):
        p_bar = c + rng.uniform(-6, 6, 2)
        value, grad = linearised_distance(p_bar, p_bar, c)
        assert value == pytest.approx(np.linalg.norm(p_bar - c), rel=1e-12)
        h = 1e-6
        fd = [(np.linalg.norm(p_bar + h * e - c) - np.linalg.norm(p_bar - h * e - c)) / (2 * h)
              for e in np.eye(2)]  # fmt: skip
        np.testing.assert_allclose(grad, fd, atol=1e-8)
        p = c + rng.uniform(-15, 15, (500, 2))
        value, grad = linearised_distance(p, p_bar, c)
        assert value.shape == (500,) and grad.shape == (500, 2)
        assert np.all(value <= np.linalg.norm(p - c, axis=1) + 1e-12)
        np.testing.assert_allclose(value, (p - c) @ (p_bar - c) / np.linalg.norm(p_bar - c))


def test_safety_radius():
    o = Obstacle("o", [0, 0], radius=2.0, rho=0.5)
    assert safety_radius(o, 0.7) == pytest.approx(3.2)
    np.testing.assert_allclose(safety_radius([o, Obstacle("p", [0, 0])], 0.7), [3.2, 2.2])


# ---------------------------------------------------------------- penalty


def test_penalty_terms_define_the_hinge():
    rng = np.random.default_rng(3)
    p_avoid, R_o = np.array([4.0, 1.0]), 2.5
    p_bar = p_avoid + rng.uniform(-5, 5, (15, 2))
    n, g = penalty_terms(p_bar, p_avoid, R_o)
    np.testing.assert_allclose(n, unit_normals(p_bar, p_avoid))
    np.testing.assert_allclose(g, R_o + n @ p_avoid)
    p = p_bar + rng.normal(0, 1, p_bar.shape)
    np.testing.assert_allclose(
        np.maximum(0, g - np.sum(n * p, 1)), np.maximum(0, R_o - np.sum(n * (p - p_avoid), 1))
    )


def test_penalty_value_hand_computation_and_zeros():
    p_avoid, R_o, gain = np.zeros(2), 2.0, 3.0
    p_bar = np.array([[1.0, 0.0], [0.0, 3.0]])  # normals (1, 0) and (0, 1)
    p = np.array([[1.5, 0.2], [0.0, 3.0]])  # hinge: 2 - 1.5 = 0.5, and max(0, 2 - 3) = 0
    assert penalty_value(p, p_bar, p_avoid, R_o, gain, True) == pytest.approx(3.0 * 0.25)
    assert penalty_value(p, p_bar, p_avoid, R_o, gain, False) == 0.0
    assert penalty_value(p, p_bar, p_avoid, R_o, gain, np.False_) == 0.0
    outside = np.array([[2.5, 0.0], [0.0, 2.0]])  # on or outside every tangent half-plane
    assert penalty_value(outside, outside, p_avoid, R_o, gain, True) == 0.0
    # deeper intrusion costs more (monotone, unlike the reciprocal cost of SPEC §4.4)
    deeper = np.array([[0.5, 0.0], [0.0, 3.0]])
    assert penalty_value(deeper, p_bar, p_avoid, R_o, gain, True) == pytest.approx(3.0 * 1.5**2)
    with pytest.raises(ValueError, match="active"):
        penalty_value(p, p_bar, p_avoid, R_o, gain, 0.5)
    with pytest.raises(ValueError, match="gain"):
        penalty_value(p, p_bar, p_avoid, R_o, -1.0, True)
    with pytest.raises(ValueError, match="p must"):
        penalty_value(p[:1], p_bar, p_avoid, R_o, gain, True)


# ---------------------------------------------------------------- half-planes and chance margin


def test_halfplane_terms_are_tangent_and_conservative():
    rng = np.random.default_rng(11)
    o = Obstacle("o", [5, 5], [0.5, -0.5], radius=1.0, rho=0.5)
    centres = predicted_centres(o, 2.0, 10, 0.1)
    R_o = safety_radius(o, 0.5)
    p_bar = centres + rng.uniform(-4, 4, centres.shape)
    n, g = halfplane_terms(p_bar, centres, R_o)
    np.testing.assert_allclose(g, R_o + np.sum(n * centres, 1))
    touch = centres + R_o * n  # the boundary touches the disc here
    np.testing.assert_allclose(np.sum(n * touch, 1), g)
    for i in range(len(g)):
        p = centres[i] + rng.uniform(-8, 8, (2000, 2))
        ok = p @ n[i] >= g[i]
        assert ok.any()
        assert np.all(np.linalg.norm(p[ok] - centres[i], axis=1) >= R_o - 1e-12)
    n2, g2 = halfplane_terms(p_bar, centres, R_o, margin=np.full(10, 0.3))
    np.testing.assert_allclose(n2, n)
    np.testing.assert_allclose(g2, g + 0.3)
    with pytest.raises(ValueError, match="margin"):
        halfplane_terms(p_bar, centres, R_o, margin=-0.1)


def test_chance_margin_matches_direct_computation():
    rng = np.random.default_rng(5)
    n = unit_normals(rng.normal(size=(6, 2)), [0.1, 0.2])
    Ls = rng.normal(size=(6, 2, 2))
    S = Ls @ np.swapaxes(Ls, 1, 2)
    kappa = 1.7
    expect = [kappa * np.sqrt(n[i] @ S[i] @ n[i]) for i in range(6)]
    np.testing.assert_allclose(chance_margin(n, S, kappa), expect, rtol=1e-12)
    np.testing.assert_allclose(chance_margin(n, S[0], kappa), [kappa * np.sqrt(v @ S[0] @ v)
                                                               for v in n])  # fmt: skip
    assert np.all(chance_margin(n, np.zeros((2, 2)), kappa) == 0.0)
    with pytest.raises(ValueError, match="Sigma_pos"):
        chance_margin(n, np.tile(np.diag([1.0, -1.0]), (6, 1, 1)), kappa)
    with pytest.raises(ValueError, match="Sigma_pos"):
        chance_margin(n, np.eye(3), kappa)
    bad = S.copy()
    bad[4] = np.diag([1.0, -1e-3])  # one indefinite stage: named by its index
    with pytest.raises(ValueError, match=r"Sigma_pos\[4\] must be positive semidefinite"):
        chance_margin(n, bad, kappa)
    bad[4] = S[4] + np.array([[0.0, 1e-3], [0.0, 0.0]])
    with pytest.raises(ValueError, match=r"Sigma_pos\[4\] must be symmetric"):
        chance_margin(n, bad, kappa)
    with pytest.raises(ValueError, match="kappa"):
        chance_margin(n, S, -1.0)


def test_chance_margin_monte_carlo():
    rng = np.random.default_rng(2026)
    eps, M = 0.1, 200_000
    S = np.array([[0.30, 0.12], [0.12, 0.20]])
    c, R_o = np.array([3.0, -2.0]), 2.0
    p_bar = c + np.array([[3.0, 1.0]])
    n, g = halfplane_terms(p_bar, c[None], R_o)
    noise = rng.multivariate_normal(np.zeros(2), S, M)
    sigma_mc = np.sqrt(eps * (1 - eps) / M)
    # nominal on the un-tightened boundary: violated half the time
    p_mean = c + R_o * n[0]
    rate = np.mean((p_mean + noise) @ n[0] < g[0])
    assert abs(rate - 0.5) < 4 * np.sqrt(0.25 / M)
    # nominal on the tightened boundary with the Gaussian kappa: violated with probability eps
    margin = chance_margin(n, S[None], norm.ppf(1 - eps))
    _, g_t = halfplane_terms(p_bar, c[None], R_o, margin=margin)
    p_mean = p_mean + margin[0] * n[0]
    assert np.sum(p_mean * n[0]) == pytest.approx(g_t[0])
    rate = np.mean((p_mean + noise) @ n[0] < g[0])
    assert rate <= eps + 4 * sigma_mc
    assert rate >= eps - 4 * sigma_mc  # the Gaussian margin is exact, not just safe
    # the Cantelli kappa is distribution-free, hence conservative for a Gaussian
    p_mean = c + (R_o + chance_margin(n, S[None], np.sqrt((1 - eps) / eps))[0]) * n[0]
    assert np.mean((p_mean + noise) @ n[0] < g[0]) < eps / 2


# ---------------------------------------------------------------- predictions and separation


def test_predicted_centres():
    o = Obstacle("m", [18, 6], [-0.5, 0.5])
    C = predicted_centres(o, 1.0, 3, 0.1)
    np.testing.assert_allclose(C, [[17.45, 6.55], [17.4, 6.6], [17.35, 6.65]])
    assert predicted_centres(Obstacle("s", [1, 2]), 5.0, 4, 0.1).tolist() == [[1, 2]] * 4
    for N in (0, 2.0, True):
        with pytest.raises(ValueError, match="N"):
            predicted_centres(o, 0.0, N, 0.1)
    with pytest.raises(ValueError, match="Ts"):
        predicted_centres(o, 0.0, 3, 0.0)


def test_separation():
    o = Obstacle("m", [10, 0], [-1, 0], radius=1.0)
    assert separation([0, 0], o, 0.0, 0.5) == pytest.approx(10 - 1.5)
    traj = np.array([[0.0, 0.0], [1.0, 0.0], [4.0, 0.0]])
    t = np.array([0.0, 1.0, 4.0])
    np.testing.assert_allclose(separation(traj, o, t, 0.5), [8.5, 6.5, 0.5])
    assert separation([[5.0, 0.0]], o, 5.0, 0.5)[0] == pytest.approx(-1.5)  # a collision
    with pytest.raises(ValueError, match="p must"):
        separation([1.0, 2.0, 3.0], o, 0.0, 0.5)


# ---------------------------------------------------------------- uncertain obstacles


def test_uncertain_obstacle_covariance_prediction():
    Sp, Sv, C = np.diag([0.04, 0.09]), np.diag([0.01, 0.02]), np.diag([0.005, 0.01])
    o = Obstacle("u", [1, 2], [0.5, 0], position_cov=Sp, velocity_cov=Sv, cross_cov=C,
                 epoch=2.0, accel_psd=0.03)
    assert o.is_uncertain and not Obstacle("k", [0, 0]).is_uncertain
    np.testing.assert_allclose(o.position_at(2.0), [1, 2])  # position holds at the epoch
    np.testing.assert_allclose(o.position_at(4.0), [2, 2])
    s = 1.5  # by hand: Sp + s (C + C') + s^2 Sv + q s^3 / 3
    want = Sp + s * 2 * C + s**2 * Sv + 0.03 * s**3 / 3 * np.eye(2)
    np.testing.assert_allclose(o.covariance_at(3.5), want)
    S = predicted_covariances(o, 2.0, 3, 0.5)
    assert S.shape == (3, 2, 2)
    np.testing.assert_allclose(S[2], want)
    assert o != Obstacle("u", [1, 2], [0.5, 0], epoch=2.0)  # covariances are part of equality


def test_uncertain_obstacle_rejects_bad_covariances():
    with pytest.raises(ValueError, match="position_cov"):
        Obstacle("u", [0, 0], position_cov=[[1, 0], [0, -1]])
    with pytest.raises(ValueError, match="joint covariance"):
        Obstacle("u", [0, 0], position_cov=np.eye(2), velocity_cov=np.eye(2),
                 cross_cov=2 * np.eye(2))
    with pytest.raises(ValueError, match="accel_psd"):
        Obstacle("u", [0, 0], accel_psd=-1.0)


# ---------------------------------------------------------------- the VO-cone edge


def test_cone_side_rules():
    # obstacle dead ahead (north); relative velocity slightly east of the line of sight
    assert cone_side(ORIGIN, [1.0, 0.1], [10.0, 0.0], ORIGIN, "ray") == 1
    assert cone_side(ORIGIN, [1.0, -0.1], [10.0, 0.0], ORIGIN, "ray") == -1
    assert cone_side(ORIGIN, [1.0, 0.0], [10.0, 0.0], ORIGIN, "ray") == 1  # tie: starboard
    assert cone_side(ORIGIN, [1.0, -0.1], [10.0, 0.0], ORIGIN, "starboard") == 1
    with pytest.raises(ValueError, match="rule"):
        cone_side(ORIGIN, EAST_X, [10.0, 0.0], ORIGIN, "port")


@pytest.mark.parametrize("side", [1, -1])
def test_cone_edge_normals_separate_the_cone(side):
    R, c = 2.0, np.array([[10.0, 0.0]])
    m, overlap = cone_edge_normals(ORIGIN[None], c, R, side)
    assert not overlap[0]
    alpha = np.arcsin(R / 10.0)
    edge = np.array([np.cos(side * alpha), np.sin(side * alpha)])
    assert m[0] @ edge == pytest.approx(0.0, abs=1e-12)  # the edge itself is on the boundary
    assert m[0] @ EAST_X < 0  # straight at the obstacle: inside, violated
    beyond = np.array([np.cos(side * 2 * alpha), np.sin(side * 2 * alpha)])
    assert m[0] @ beyond > 0  # turned past the edge on this side: satisfied
    other = np.array([np.cos(-side * 2 * alpha), np.sin(-side * 2 * alpha)])
    assert m[0] @ other < 0  # past the other edge counts as the wrong side
    # and the geometry agrees with the VO test: on the edge's outside the ray misses
    assert not collision_cone(ORIGIN, 1.01 * beyond, 0.0, c, ORIGIN[None], R)[0]
    m_in, ov = cone_edge_normals(np.array([[9.0, 0.0]]), c, R, side)
    assert ov[0] and np.allclose(m_in[0], [-1.0, 0.0])  # overlapping: do not close in


def test_vo_cone_terms_linearise_the_inertial_velocity():
    rng = np.random.default_rng(4)
    X = np.zeros((5, 6))
    X[:, :2] = rng.uniform(-1, 1, (5, 2))
    X[:, 2] = rng.uniform(0, 1.5, 5)
    X[:, 3:5] = rng.uniform(0.2, 1.0, (5, 2))
    centres = np.tile([8.0, 6.0], (5, 1))
    v_o = np.array([-0.3, 0.1])
    a, g, m = vo_cone_terms(X, centres, v_o, 2.0, 1)
    assert np.any(m != 0)

    def vA(x):
        psi, u, v = x[2], x[3], x[4]
        return np.array([u * np.cos(psi) - v * np.sin(psi), u * np.sin(psi) + v * np.cos(psi)])

    for i in range(5):  # exact at the nominal, first order nearby
        lhs = a[i] @ X[i, 2:5] - g[i]
        assert lhs == pytest.approx(m[i] @ (vA(X[i]) - v_o), abs=1e-12)
        dx = np.zeros(6)
        dx[2:5] = 1e-5 * rng.standard_normal(3)
        lin = a[i] @ (X[i, 2:5] + dx[2:5]) - g[i]
        assert lin == pytest.approx(m[i] @ (vA(X[i] + dx) - v_o), abs=1e-9)
    # a stage already moving away from the obstacle is released (zero row)
    X[:, 3:5] = [-1.0, 0.0]
    X[:, 2] = np.arctan2(6.0, 8.0)
    a, g, m = vo_cone_terms(X, centres, np.zeros(2), 2.0, 1)
    assert np.all(a == 0) and np.all(g == 0) and np.all(m == 0)
