"""Consistent uncertainty (choice-consistent-covariance): the covariance that tightens the
constraints must be the one the realised one-step errors have."""

from pathlib import Path

import numpy as np
import pytest

from pmpc_edu import scenarios
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.covariance import ancillary_gains, propagate_with_estimator
from pmpc_edu.discretize import augment, rk4_linearise
from pmpc_edu.estimation import JointEKF, observable_subspace
from pmpc_edu.mpc.formulation import Formulation
from pmpc_edu.simulate import simulate
from pmpc_edu.tightening import Cantelli

FIXTURE = Path(__file__).parent / "data" / "scenarios" / "station_joint.toml"
BURN_IN = 6.0


def _z(result):
    late = result.t[:-1] >= BURN_IN
    z_x = ((result.x[1:] - result.X1) / result.sigma_x1)[late]
    z_u = ((result.F[1:] - result.U1[:-1]) / result.sigma_u1[:-1])[late[:-1]]
    return z_x, z_u


@pytest.mark.slow
def test_one_step_z_scores_of_state_and_thrust_have_unit_sd():
    sc = scenarios.load(FIXTURE)
    zx, zu = [], []
    for seed in range(4):
        res = simulate(sc, ProbabilisticNMPC(sc, Cantelli()), seed=seed, progress=False)
        a, b = _z(res)
        zx.append(a)
        zu.append(b)
    sd_x = np.concatenate(zx).std(axis=0)
    sd_u = np.concatenate(zu).std(axis=0)
    assert np.all((sd_x >= 0.85) & (sd_x <= 1.15)), sd_x
    assert np.all((sd_u >= 0.85) & (sd_u <= 1.15)), sd_u


@pytest.mark.slow
def test_paper_estimators_thrust_spread_is_not_modelled():
    """The same loop with the paper's EKF + disturbance observer and the D6 covariance: observer
    noise reaches the thrust through F_ref = -d_hat and x_hat, unmodelled (z sd well above 1)."""
    sc = scenarios.load(FIXTURE)
    sc = sc.replace(estimator=type(sc.estimator)(tau_dob=0.5, q_floor=1e-6, model="dob"))
    res = simulate(sc, ProbabilisticNMPC(sc, Cantelli()), seed=0, T_sim=20.0, progress=False)
    _, zu = _z(res)
    assert np.all(zu.std(axis=0) > 2.0), zu.std(axis=0)


def _linearisation(sc, N=6):
    ctrl = ProbabilisticNMPC(sc, Cantelli(), fast=False)
    x = np.array([0.0, 0.0, np.pi / 4, 0.3, 0.05, 0.01])
    X = np.tile(x, (N, 1))
    U = np.full((N, 4), 7.5)
    _, A, B = rk4_linearise(X, U - 7.5, sc.usv, sc.mpc.Ts)
    A_aug, B_aug = augment(A, B)
    K, _ = ancillary_gains(A_aug, B_aug, ctrl.Q_xi, ctrl.R, ctrl.P_f)
    return A, B, K


def test_propagate_with_estimator_stage_one_is_the_filter_prediction():
    sc = scenarios.load(FIXTURE)
    A, B, K = _linearisation(sc)
    rng = np.random.default_rng(0)
    G = rng.standard_normal((10, 10)) * 0.01
    U = observable_subspace(sc.usv)
    Pd = np.zeros((10, 10))
    Pd[6:, 6:] = U @ np.diag([0.3, 0.2, 0.1]) @ U.T
    P = G @ G.T + Pd
    W, R_v = sc.noise.W_d, sc.noise.R_v
    Q_d = 1e-4 * U @ U.T
    Sx, Su, Sxi = propagate_with_estimator(A, B, K, P, W, R_v, Q_d, q_floor=1e-8)
    AB = np.hstack([A[0], B[0]])
    expected = AB @ P @ AB.T + B[0] @ W @ B[0].T + 1e-8 * np.eye(6)
    np.testing.assert_allclose(Sx[1], expected, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(Sx[0], P[:6, :6])
    np.testing.assert_array_equal(Su[0], 0.0)  # the thrust commanded now is known
    assert np.all(np.linalg.eigvalsh(Su[1:]) > -1e-12)
    assert np.all(np.diag(Su[1]) > 0)
    np.testing.assert_allclose(Sxi[:, :6, :6], Sx)
    with pytest.raises(ValueError, match="P_joint"):
        propagate_with_estimator(A, B, K, np.eye(6), W, R_v, Q_d)
    with pytest.raises(ValueError, match="q_floor"):
        propagate_with_estimator(A, B, K, P, W, R_v, Q_d, q_floor=-1.0)


def test_joint_ekf_learns_the_current_and_keeps_d_in_row_T():
    sc = scenarios.load(FIXTURE)
    p, Ts = sc.usv, sc.mpc.Ts
    rng = np.random.default_rng(4)
    f = JointEKF(p, Ts, sc.noise.W_d, sc.noise.R_v, q_d=1e-4, P_d0=100.0, q_floor=1e-8)
    from pmpc_edu.discretize import rk4_step

    x = np.array(sc.x0, float)
    F = np.full(4, 7.5)  # cancels the -7.5 N current
    d_mean = np.full(4, -7.5)
    x_hat, P, d_hat = f.step(x + rng.multivariate_normal(np.zeros(6), sc.noise.R_v))
    np.testing.assert_array_equal(d_hat, 0.0)
    assert P.shape == (10, 10)
    for _ in range(300):
        d = rng.multivariate_normal(d_mean, sc.noise.W_d)
        x = rk4_step(x, F, d, p, Ts, substeps=4)
        x_hat, P, d_hat = f.step(x + rng.multivariate_normal(np.zeros(6), sc.noise.R_v), F)
    U = observable_subspace(p)
    np.testing.assert_allclose(U @ U.T @ d_hat, d_hat, atol=1e-12)
    np.testing.assert_allclose(d_hat, d_mean, atol=0.2)  # d_mean lies in row(T)
    sd = np.sqrt(np.diag(P)[6:])
    assert np.all(sd < 0.2) and np.all(sd > 0.005)
    with pytest.raises(ValueError, match="F_prev"):
        f.step(x)
    with pytest.raises(ValueError, match="P_d0"):
        JointEKF(p, Ts, sc.noise.W_d, sc.noise.R_v, P_d0=0.0)


def test_thrust_margin_reading_adds_the_disturbance_variance():
    sc = scenarios.load(FIXTURE)
    x0 = np.array(sc.x0, float)
    P = np.zeros((10, 10))
    P[:6, :6] = sc.noise.R_v
    d = np.full(4, -7.5)
    plain = ProbabilisticNMPC(sc, Cantelli(), fast=False).step(x0, P, d, 0.0)
    reading = Formulation.paper(thrust_margin="with_disturbance")
    read = ProbabilisticNMPC(sc, formulation=reading, fast=False).step(x0, P, d, 0.0)
    np.testing.assert_array_equal(plain.margins_u[0], 0.0)
    np.testing.assert_allclose(read.margins_u[0], 3.0 * np.sqrt(0.1))  # kappa(0.1) = 3
    assert np.all(read.margins_u[1:] > plain.margins_u[1:])
    with pytest.raises(ValueError, match="thrust_margin"):
        Formulation.paper(thrust_margin="both")
    with pytest.raises(ValueError, match="P_hat"):
        ProbabilisticNMPC(sc, Cantelli(), fast=False).step(x0, np.eye(8), d, 0.0)


def test_speedbox_rows_and_provenance():
    sc = scenarios.load("speedbox")
    names = [r.name for r in sc.state_constraints]
    assert names == ["surge", "sway_starboard", "sway_port"]
    assert [r.upper for r in sc.state_constraints] == [1.2, 0.2, 0.2]
    assert sc.estimator.model == "joint"
    for key in ("speed_limits.surge_max", "speed_limits.sway_max", "estimator.model",
                "estimator.q_d", "estimator.P_d0"):
        src, note = sc.provenance[key]
        assert src == "placeholder" and note
    assert "speed_limits.surge_max" in scenarios.table(sc)


def _filter_on_plant(sc, seed, n_steps, q_d=None):
    """The scenario's joint filter on the plant alone (constant thrust, ~1.2 m/s surge, a little
    sway): per step after the first, the stage-1 rows' predicted variance from the filter's
    covariance, the same from the covariance of the error the plant realises with the filter's
    gains (Joseph form, the plant's noise: a constant mean, no floor), and the realised
    one-step row error."""
    from pmpc_edu.discretize import rk4_linearise, rk4_step
    from pmpc_edu.estimation import joint_predict

    p, Ts, nz, est = sc.usv, sc.mpc.Ts, sc.noise, sc.estimator
    q_d = est.q_d if q_d is None else q_d
    W, d_mean, R_v = np.asarray(nz.W_d), np.asarray(nz.d_mean), np.asarray(nz.R_v)
    H = np.array([r.h for r in sc.state_constraints])
    F = -d_mean + np.array([6.0, 6.0, 1.0, 1.0])
    rng = np.random.default_rng(seed)
    d = rng.multivariate_normal(d_mean, W, size=n_steps)
    v = rng.multivariate_normal(np.zeros(6), R_v, size=n_steps + 1)
    f = JointEKF(p, Ts, W, R_v, q_d=q_d, P_d0=est.P_d0, q_floor=est.q_floor)
    x = np.array([0.0, 0.0, 0.0, 1.2, -0.05, 0.0])
    f.step(x + v[0])
    U = f.U
    H_f = np.hstack([np.eye(6), np.zeros((6, U.shape[1]))])
    P_act = f.P.copy()  # the start is the filter's prior (x from y, c ~ (0, P_d0 I))
    out = {"filter": [], "actual": [], "err": []}
    for k in range(n_steps):
        X1, A, B = rk4_linearise(f.x_hat, F + f.d_hat, p, Ts)
        AB = np.hstack([A, B @ U])
        BWB = B @ W @ B.T
        S_f = AB @ f.P @ AB.T + BWB + est.q_floor * np.eye(6)
        S_a = AB @ P_act @ AB.T + BWB
        x = rk4_step(x, F, d[k], p, Ts, substeps=sc.plant_substeps)
        out["filter"].append(np.einsum("ri,ij,rj->r", H, S_f, H))
        out["actual"].append(np.einsum("ri,ij,rj->r", H, S_a, H))
        out["err"].append(H @ (x - X1))
        _, _, P_pred = joint_predict(f.x_hat, f.c_hat, f.P, F, U, p, Ts, W, q_d, est.q_floor)
        G = np.linalg.solve(H_f @ P_pred @ H_f.T + R_v, H_f @ P_pred).T  # the filter's gain
        Phi = np.eye(len(P_act))
        Phi[:6, :6], Phi[:6, 6:] = A, B @ U
        Q_act = np.zeros_like(Phi)
        Q_act[:6, :6] = BWB
        I_GH = np.eye(len(P_act)) - G @ H_f
        P_act = I_GH @ (Phi @ P_act @ Phi.T + Q_act) @ I_GH.T + G @ R_v @ G.T
        f.step(x + v[k + 1], F)
    return {key: np.array(val) for key, val in out.items()}


@pytest.mark.parametrize("q_d, consistent", [(None, True), (1e-4, False)])
def test_joint_filter_covariance_is_the_error_covariance_the_plant_realises(q_d, consistent):
    """The covariance the stage-1 rows are tightened with, [A B] P [A B]' + B W B', from the
    filter's P and from the covariance of the error the filter realises on the plant (its own
    gains, the plant's noise) agree after the start-up. A random walk on the current's mean,
    which the plant holds constant, makes the filter's covariance too large (0.90-0.92 in
    variance: the Gaussian tightening conservative by ~5 % in sd)."""
    sc = scenarios.load("speedbox")
    r = _filter_on_plant(sc, seed=0, n_steps=150, q_d=q_d)
    late = slice(int(BURN_IN / sc.mpc.Ts), None)
    ratio = r["actual"][late].mean(axis=0) / r["filter"][late].mean(axis=0)
    if consistent:
        assert sc.estimator.q_d == 0.0
        assert np.all(np.abs(ratio - 1.0) < 0.01), ratio
    else:
        assert np.all(ratio < 0.93), ratio


@pytest.mark.slow
def test_joint_filter_one_step_row_errors_have_the_predicted_variance():
    """Monte Carlo of the same: over 100 seeded runs of the plant with the scenario's filter,
    the realised one-step surge and sway errors after 6 s have the variance the filter's
    covariance predicts, within 5 % (measured 1.014 and 0.966; the sampling error of these
    ratios is about 3 %, their serial correlation included). With q_d = 1e-4 on the same
    noise: 0.938 and 0.870."""
    sc = scenarios.load("speedbox")
    late = slice(int(BURN_IN / sc.mpc.Ts), None)
    err2, pred = [], []
    for seed in range(100):
        r = _filter_on_plant(sc, seed=seed, n_steps=150)
        err2.append(r["err"][late] ** 2)
        pred.append(r["filter"][late])
    ratio = np.concatenate(err2).mean(axis=0) / np.concatenate(pred).mean(axis=0)
    assert np.all(np.abs(ratio[:2] - 1.0) < 0.05), ratio
