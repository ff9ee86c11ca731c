"""Tests of pmpc_edu.simulate: reproducibility, common random numbers, noise statistics,
save/load, and the paper's qualitative claim (the observer removes the traditional offset)."""

import math
from pathlib import Path

import numpy as np
import pytest

from pmpc_edu import scenarios
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.metrics import steady_state_error
from pmpc_edu.model import rotation, thruster_matrix
from pmpc_edu.reference import RampReference
from pmpc_edu.simulate import SimResult, noise_realisation, simulate

SHORT = Path(__file__).parent / "data" / "scenarios" / "short.toml"
MODES = ("probabilistic", "traditional")


@pytest.fixture(scope="module")
def sc():
    return scenarios.load(SHORT)


def _run(sc, mode, seed=0, T_sim=1.0):
    return simulate(sc, ProbabilisticNMPC(sc, mode=mode), seed=seed, T_sim=T_sim, progress=False)


def _assert_same(a: SimResult, b: SimResult):
    for name in SimResult._ARRAYS:
        if name in ("solve_time", "wall_time"):
            continue  # timings differ from run to run
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.status == b.status


@pytest.mark.parametrize("mode", MODES)
def test_same_seed_gives_identical_results(sc, mode):
    _assert_same(_run(sc, mode, seed=3), _run(sc, mode, seed=3))


def test_a_reused_controller_gives_the_same_result_to_solver_accuracy(sc):
    """``simulate`` resets the controller; a second run differs only at round-off level
    (observed ~1e-11 relative: the solver's internal state is not bit-for-bit reset)."""
    ctrl = ProbabilisticNMPC(sc, mode="probabilistic")
    a = simulate(sc, ctrl, seed=1, T_sim=0.5, progress=False)
    b = simulate(sc, ctrl, seed=1, T_sim=0.5, progress=False)
    np.testing.assert_allclose(b.x, a.x, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(b.F, a.F, rtol=1e-8, atol=1e-8)
    np.testing.assert_array_equal(b.d, a.d)


def test_different_seeds_give_different_noise(sc):
    d0, v0, e0 = noise_realisation(sc, 0, 20)
    d1, v1, e1 = noise_realisation(sc, 1, 20)
    assert (e0, e1) == (0, 1)
    assert d0.shape == (20, 4) and v0.shape == (21, 6)
    assert not np.allclose(d0, d1) and not np.allclose(v0, v1)
    a, b = _run(sc, "traditional", seed=0, T_sim=0.5), _run(sc, "traditional", seed=1, T_sim=0.5)
    assert not np.allclose(a.d, b.d)
    assert not np.allclose(a.y - a.x, b.y - b.x)
    assert not np.allclose(a.x[1:], b.x[1:])


def test_both_controllers_see_the_same_noise(sc):
    """Common random numbers (SPEC D9): same d and the same measurement noise v = y - x."""
    p, t = _run(sc, "probabilistic", seed=7), _run(sc, "traditional", seed=7)
    np.testing.assert_array_equal(p.d, t.d)
    np.testing.assert_allclose(p.y - p.x, t.y - t.x, rtol=0, atol=1e-12)
    d, v, _ = noise_realisation(sc, 7, p.d.shape[0])
    np.testing.assert_array_equal(p.d, d)
    np.testing.assert_allclose(p.y - p.x, v, rtol=0, atol=1e-12)
    assert not np.allclose(p.F, t.F)  # the controllers themselves differ


def test_noise_statistics_match_the_scenario(sc):
    """Monte Carlo: sample mean and covariance of d and v (SPEC D9), 4-sigma bounds."""
    n = 20000
    d, v, _ = noise_realisation(sc, 11, n)
    W_d, R_v = sc.noise.W_d, sc.noise.R_v
    se = np.sqrt(np.diag(W_d) / n)
    assert np.all(np.abs(d.mean(axis=0) - sc.noise.d_mean) < 4 * se)
    assert np.all(np.abs(v.mean(axis=0)) < 4 * np.sqrt(np.diag(R_v) / (n + 1)))
    # variance of a sample variance ~ 2 s^4 / n for Gaussian data
    np.testing.assert_allclose(np.cov(d.T), W_d, atol=4 * np.sqrt(2 / n) * W_d.max())
    np.testing.assert_allclose(np.diag(np.cov(v.T)), np.diag(R_v), rtol=4 * np.sqrt(2 / n))


def test_save_load_round_trip(sc, tmp_path):
    r = _run(sc, "probabilistic", seed=2, T_sim=0.5)
    npz, js = r.save(tmp_path / "run")
    assert npz.exists() and js.exists()
    back = SimResult.load(tmp_path / "run.npz")
    for name in SimResult._ARRAYS:
        np.testing.assert_array_equal(getattr(back, name), getattr(r, name), err_msg=name)
        assert getattr(back, name).dtype == getattr(r, name).dtype, name
    assert back.status == r.status
    assert back.meta["scenario"] == "short" and back.meta["seed"] == 2
    assert back.meta["scenario_sha256"] == sc.sha256
    assert back.meta["config"]["mpc"]["N"] == sc.mpc.N


def test_result_shapes(sc):
    r = _run(sc, "probabilistic", T_sim=0.5)
    n = 5
    assert r.t.shape == (n + 1,) and r.x.shape == (n + 1, 6) and r.F.shape == (n, 4)
    assert r.d_hat.shape == (n, 4) and r.margins_u.shape == (n, 4)
    np.testing.assert_allclose(r.t, 0.1 * np.arange(n + 1))
    np.testing.assert_allclose(r.x[0], sc.x0)
    np.testing.assert_allclose(r.ref, sc.reference(r.t))


@pytest.fixture(scope="module")
def settled(sc):
    """Both controllers on the fixture without its obstacle and with a ramp that ends at
    (3, 3) after 3 s, run 8 s: the last 2 s are a steady state."""
    short = sc.replace(
        obstacles=(), reference=RampReference((0.0, 0.0), (3.0, 3.0), math.sqrt(2.0))
    )
    runs = {
        m: simulate(short, ProbabilisticNMPC(short, mode=m), seed=0, T_sim=8.0, progress=False)
        for m in MODES
    }
    return short, runs


def test_observer_removes_the_offset_the_traditional_controller_keeps(settled):
    _, runs = settled
    sse = {m: steady_state_error(r, window=2.0) for m, r in runs.items()}
    trad, prob = sse["traditional"], sse["probabilistic"]
    assert trad["offset_norm"] > 0.5
    assert prob["offset_norm"] < 0.1 * trad["offset_norm"]
    assert prob["offset_norm"] < 0.3  # SPEC D3 target for the probabilistic offset


def test_traditional_offset_has_the_sign_of_spec_d1(settled):
    """SPEC D1: T d_mean = (-15, +15, 0) N in the body; at psi = 45 deg the inertial push is
    (-21.2, 0) N, so the traditional vehicle settles behind in x (negative x error) and the
    x offset dominates the y offset."""
    short, runs = settled
    T = thruster_matrix(short.usv)
    push = rotation(math.pi / 4) @ (T @ short.noise.d_mean)
    np.testing.assert_allclose(push[:2], [-15 * math.sqrt(2), 0.0], atol=1e-9)
    sse = steady_state_error(runs["traditional"], window=2.0)
    assert sse["sse_signed_x"] < -0.5
    assert abs(sse["sse_signed_x"]) > 2 * abs(sse["sse_signed_y"])
    # the probabilistic estimate of the disturbance converges to the mean
    d_hat = runs["probabilistic"].d_hat[-20:]
    T_d_hat = d_hat.mean(axis=0) @ T.T
    np.testing.assert_allclose(T_d_hat, T @ short.noise.d_mean, atol=0.5)


def test_simulate_rejects_mismatched_inputs():
    sc = scenarios.load(SHORT)
    ctrl = ProbabilisticNMPC(sc)
    with pytest.raises(ValueError, match="T_sim"):
        simulate(sc, ctrl, seed=0, T_sim=0.04, progress=False)
    with pytest.raises(ValueError, match="T_sim"):
        simulate(sc, ctrl, seed=0, T_sim=1.05, progress=False)
    with pytest.raises(ValueError, match="different scenario"):
        simulate(sc.replace(obstacles=()), ctrl, seed=0, T_sim=1.0, progress=False)


def test_estimators_run_in_the_documented_order():
    """Replaying the EKF and the observer offline from the recorded measurements and thrusts
    (EKF predicts with F_{k-1} + d_hat_{k-1}; observer advances with F_{k-1}) reproduces the
    estimates the controller used (SPEC §9)."""
    from pmpc_edu.estimation import EKF, DisturbanceObserver

    sc = scenarios.load(SHORT)
    res = simulate(sc, ProbabilisticNMPC(sc), seed=4, T_sim=2.0, progress=False)
    ekf = EKF(sc.usv, sc.mpc.Ts, sc.noise.W_d, sc.noise.R_v, q_floor=sc.estimator.q_floor)
    dob = DisturbanceObserver(sc.usv, sc.mpc.Ts, sc.estimator.tau_dob)
    d_hat = np.zeros(4)
    for k in range(len(res.F)):
        F_prev = res.F[k - 1] if k else None
        x_hat, _ = ekf.step(res.y[k], F_prev, d_hat if k else None)
        d_hat = dob.update(res.y[k], F_prev)
        np.testing.assert_allclose(x_hat, res.x_hat[k], atol=1e-12)
        np.testing.assert_allclose(d_hat, res.d_hat[k], atol=1e-12)
