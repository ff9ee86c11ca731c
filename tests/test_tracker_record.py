"""The in-loop obstacle tracker, recorded per step (``SimResult.obs_track``, ``obs_track_cov``):
equal to a constant-velocity Kalman filter written out here on the same measurements, saved
and loaded, checked on load, absent without obstacle noise, and its NEES
(``metrics.tracking_nees``) against a direct computation."""

from __future__ import annotations

import numpy as np
import pytest

from pmpc_edu import metrics
from pmpc_edu.mpc.formulation import Formulation
from pmpc_edu.mpc.sqp import SQPController
from pmpc_edu.params import ObstacleNoise
from pmpc_edu.scenarios import load
from pmpc_edu.simulate import SimResult, obstacle_measurement_noise, simulate

NOISE = ObstacleNoise(position_sd=0.3, accel_psd=2e-3, initial_velocity_sd=1.5)


@pytest.fixture(scope="module")
def tracked():
    sc = load("encounters", "head_on").replace(obstacle_noise=NOISE)
    ctrl = SQPController(sc, Formulation.paper(obstacles="chance"))
    return sc, simulate(sc, ctrl, seed=4, T_sim=3.0, progress=False)


def _kalman_by_hand(sc, z_meas, Ts):
    """One textbook CV filter per obstacle: x+ = F x, P+ = F P F' + Q, then a position update."""
    q, sd, sv = NOISE.accel_psd, NOISE.position_sd, NOISE.initial_velocity_sd
    n, n_o = z_meas.shape[:2]
    F = np.eye(4)
    F[0, 2] = F[1, 3] = Ts
    Q = q * np.array([[Ts**3 / 3, 0, Ts**2 / 2, 0], [0, Ts**3 / 3, 0, Ts**2 / 2],
                      [Ts**2 / 2, 0, Ts, 0], [0, Ts**2 / 2, 0, Ts]])
    H = np.hstack([np.eye(2), np.zeros((2, 2))])
    means, covs = np.zeros((n, n_o, 4)), np.zeros((n, n_o, 4, 4))
    for o in range(n_o):
        x = np.array([*z_meas[0, o], 0.0, 0.0])
        P = np.diag([sd**2, sd**2, sv**2, sv**2])
        means[0, o], covs[0, o] = x, P
        for k in range(1, n):
            x, P = F @ x, F @ P @ F.T + Q
            S = H @ P @ H.T + sd**2 * np.eye(2)
            K = np.linalg.solve(S, H @ P).T
            x = x + K @ (z_meas[k, o] - H @ x)
            P = (np.eye(4) - K @ H) @ P
            means[k, o], covs[k, o] = x, P
    return means, covs


def test_the_recorded_track_is_the_kalman_filter_of_the_measurements(tracked):
    sc, res = tracked
    n, n_o = res.F.shape[0], len(sc.obstacles)
    assert res.obs_track.shape == (n, n_o, 4) and res.obs_track_cov.shape == (n, n_o, 4, 4)
    t = res.t[:n]
    e = obstacle_measurement_noise(sc, res.meta["seed"], n)[:n]
    z = np.stack([ob.position_at(t) for ob in sc.obstacles], axis=1) + e
    means, covs = _kalman_by_hand(sc, z, sc.mpc.Ts)
    np.testing.assert_allclose(res.obs_track, means, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(res.obs_track_cov, covs, rtol=1e-7, atol=1e-12)
    # the estimate moves with the measurements, and its velocity approaches the truth
    v_true = np.array([ob.velocity for ob in sc.obstacles])
    assert np.all(np.abs(res.obs_track[-1, :, 2:] - v_true) < 3 * np.sqrt(
        np.diagonal(res.obs_track_cov[-1], axis1=1, axis2=2)[:, 2:]))


def test_tracking_nees_is_the_quadratic_form_of_the_error(tracked):
    sc, res = tracked
    nees = metrics.tracking_nees(res, sc)
    n = res.F.shape[0]
    assert nees.shape == (n, len(sc.obstacles)) and np.all(np.isnan(nees[0]))
    k, o = n // 2, 0
    ob = sc.obstacles[o]
    err = res.obs_track[k, o] - np.array([*ob.position_at(res.t[k]), *ob.velocity])
    want = float(err @ np.linalg.inv(res.obs_track_cov[k, o]) @ err)
    assert nees[k, o] == pytest.approx(want, rel=1e-9)
    assert np.all(nees[1:] >= 0) and np.isfinite(nees[1:]).all()


def test_the_track_is_saved_loaded_and_checked(tracked, tmp_path):
    sc, res = tracked
    res.save(tmp_path / "run")
    back = SimResult.load(tmp_path / "run")
    np.testing.assert_array_equal(back.obs_track, res.obs_track)
    np.testing.assert_array_equal(back.obs_track_cov, res.obs_track_cov)
    arrays = dict(np.load(tmp_path / "run.npz"))
    bad = dict(arrays)
    bad.pop("obs_track_cov")
    np.savez(tmp_path / "half.npz", **bad)
    (tmp_path / "half.json").write_text((tmp_path / "run.json").read_text())
    with pytest.raises(ValueError, match="has 'obs_track' but not 'obs_track_cov'"):
        SimResult.load(tmp_path / "half")
    bad = dict(arrays)
    cov = bad["obs_track_cov"].copy()
    cov[2, 0] = -np.eye(4)
    bad["obs_track_cov"] = cov
    np.savez(tmp_path / "neg.npz", **bad)
    (tmp_path / "neg.json").write_text((tmp_path / "run.json").read_text())
    with pytest.raises(ValueError, match=r"obs_track_cov\[2\]\[0\] must be positive semidefinite"):
        SimResult.load(tmp_path / "neg")
    bad["obs_track_cov"] = arrays["obs_track_cov"][:, :, :3, :3]
    np.savez(tmp_path / "shape.npz", **bad)
    (tmp_path / "shape.json").write_text((tmp_path / "run.json").read_text())
    with pytest.raises(ValueError, match="'obs_track_cov' must have shape"):
        SimResult.load(tmp_path / "shape")


def test_no_track_without_obstacle_noise():
    sc = load("encounters", "head_on")
    res = simulate(sc, SQPController(sc), seed=0, T_sim=0.3, progress=False)
    assert res.obs_track is None and res.obs_track_cov is None
    with pytest.raises(ValueError, match="records no tracker estimates"):
        metrics.tracking_nees(res, sc)
