"""Tests of pmpc_edu.estimation: EKF (SPEC §5.1, D8) and disturbance observer (SPEC §6, D7)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

import pmpc_edu.estimation as est
from pmpc_edu.discretize import rk4_step
from pmpc_edu.estimation import (
    EKF,
    DisturbanceObserver,
    dob_estimate,
    dob_gain,
    dob_update,
    ekf_predict,
    ekf_update,
    observable_subspace,
    observer_error_matrix,
    process_noise,
)
from pmpc_edu.model import disturbance_matrix, dynamics, thruster_matrix
from pmpc_edu.params import USVParams

P_USV = USVParams(25, 3.75, 10, 40, 5, 1.2, 0.6)
TS = 0.1
TAU = 0.5
RHO = 1.0 - TS / TAU  # per-step contraction of the observer error on U
W_D = 0.1 * np.eye(4)
D_BAR = np.full(4, -7.5)
R_V = np.diag([0.05**2, 0.05**2, np.deg2rad(0.5) ** 2, 0.01**2, 0.01**2, np.deg2rad(0.2) ** 2])
# null(T) direction (1, -1, -W/L, W/L), normalised (SPEC D1)
N_T = np.array([1.0, -1.0, -0.5, 0.5]) / np.linalg.norm([1.0, -1.0, -0.5, 0.5])


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def random_psd(rng, n, cond=10.0):
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return Q @ np.diag(np.geomspace(1.0, 1.0 / cond, n)) @ Q.T


# --------------------------------------------------------------------------------------- EKF


def test_process_noise_formula_and_rank():
    rng = np.random.default_rng(0)
    B = rng.standard_normal((6, 4))
    W = random_psd(rng, 4)
    Q = process_noise(B, W, q_floor=1e-3)
    expected = sum(W[i, j] * np.outer(B[:, i], B[:, j]) for i in range(4) for j in range(4))
    np.testing.assert_allclose(Q, expected + 1e-3 * np.eye(6), atol=1e-12)
    assert np.linalg.matrix_rank(process_noise(B, W, q_floor=0.0), tol=1e-10) == 4
    assert np.linalg.eigvalsh(Q).min() >= 1e-3 - 1e-12


@pytest.mark.parametrize("m", [6, 3])
def test_linear_system_matches_handwritten_kalman_filter(monkeypatch, m):
    """On a linear toy model (rk4_linearise replaced by x -> A x + B F, a thin adapter), the EKF
    functions and class reproduce a hand-written linear KF (standard form, explicit inverse)."""
    rng = np.random.default_rng(1)
    A = 0.9 * np.linalg.qr(rng.standard_normal((6, 6)))[0] + 0.05 * rng.standard_normal((6, 6))
    B = 0.1 * rng.standard_normal((6, 4))
    H = np.eye(6) if m == 6 else rng.standard_normal((3, 6))
    R = 0.01 * random_psd(rng, m)
    W, q = random_psd(rng, 4), 1e-4

    def linear_map(x, F, p, Ts):
        return A @ x + B @ F, A, B

    monkeypatch.setattr(est, "rk4_linearise", linear_map)
    x_true, x0, P0 = rng.standard_normal(6) * 0.1, np.zeros(6), 0.05 * np.eye(6)
    x_ref, P_ref = x0.copy(), P0.copy()
    x_f, P_f = x0.copy(), P0.copy()
    ekf = EKF(P_USV, TS, W, R, H=None if m == 6 else H, q_floor=q)
    ekf.reset(x0, P0)
    y = H @ x_true + rng.multivariate_normal(np.zeros(m), R)
    ekf.step(y)  # prior from reset: correction only
    for k in range(50):
        if k > 0:
            F = rng.standard_normal(4)
            d_hat = rng.standard_normal(4)
            x_true = A @ x_true + B @ (F + d_hat + rng.multivariate_normal(np.zeros(4), W))
            y = H @ x_true + rng.multivariate_normal(np.zeros(m), R)
            x_ref = A @ x_ref + B @ (F + d_hat)  # hand-written linear KF
            P_ref = A @ P_ref @ A.T + B @ W @ B.T + q * np.eye(6)
            x_f, P_f = ekf_predict(x_f, P_f, F, d_hat, P_USV, TS, W, q)
            ekf.step(y, F, d_hat)
        K_ref = P_ref @ H.T @ np.linalg.inv(H @ P_ref @ H.T + R)
        x_ref = x_ref + K_ref @ (y - H @ x_ref)
        P_ref = (np.eye(6) - K_ref @ H) @ P_ref
        x_f, P_f, K_f, _, _ = ekf_update(x_f, P_f, y, None if m == 6 else H, R)
        for x_, P_ in ((x_f, P_f), (ekf.x_hat, ekf.P_hat)):
            np.testing.assert_allclose(x_, x_ref, atol=1e-10, rtol=0)
            np.testing.assert_allclose(P_, P_ref, atol=1e-10, rtol=0)
        np.testing.assert_allclose(K_f, K_ref, atol=1e-10)


def _fd_jacobians(x, F, h=1e-6):
    A = np.empty((6, 6))
    B = np.empty((6, 4))
    for i in range(6):
        dx = np.zeros(6)
        dx[i] = h
        A[:, i] = (rk4_step(x + dx, F, None, P_USV, TS) - rk4_step(x - dx, F, None, P_USV, TS)) / (
            2 * h
        )
    for j in range(4):
        dF = np.zeros(4)
        dF[j] = h
        B[:, j] = (rk4_step(x, F + dF, None, P_USV, TS) - rk4_step(x, F - dF, None, P_USV, TS)) / (
            2 * h
        )
    return A, B


def test_usv_prediction_matches_finite_differences_and_monte_carlo():
    """Near a nearly linear point (slow motion, small P) the EKF prediction equals the
    finite-difference linearisation of the RK4 map, and the covariance of a Monte Carlo cloud
    pushed through the nonlinear model (state and disturbance drawn) matches P_pred."""
    rng = np.random.default_rng(2)
    x = np.array([1.0, -2.0, 0.3, 0.2, -0.05, 0.02])
    F, d_hat = np.array([9.0, 8.0, 7.0, 8.5]), D_BAR
    P = 1e-4 * random_psd(rng, 6)
    x_pred, P_pred = ekf_predict(x, P, F, d_hat, P_USV, TS, W_D, q_floor=0.0)
    np.testing.assert_allclose(x_pred, rk4_step(x, F + d_hat, None, P_USV, TS), atol=1e-14)
    A_fd, B_fd = _fd_jacobians(x, F + d_hat)
    P_fd = A_fd @ P @ A_fd.T + B_fd @ W_D @ B_fd.T
    np.testing.assert_allclose(P_pred, P_fd, rtol=0, atol=1e-6 * np.abs(P_fd).max())
    # Monte Carlo: x ~ N(x, P), d ~ N(d_hat, W_d) held over the step
    n = 40_000
    X0 = rng.multivariate_normal(x, P, size=n)
    D = rng.multivariate_normal(d_hat, W_D, size=n)
    X1 = rk4_step(X0, F, D, P_USV, TS)
    C = np.linalg.cholesky(P_pred)
    white = np.linalg.solve(C, (X1 - x_pred).T)
    np.testing.assert_allclose(white.mean(axis=1), 0.0, atol=5 / np.sqrt(n))
    np.testing.assert_allclose(np.cov(white), np.eye(6), atol=6 * np.sqrt(2 / n))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), m=st.integers(1, 6), log_cond=st.floats(0.0, 6.0))
def test_joseph_form_equals_standard_form_and_is_psd(seed, m, log_cond):
    rng = np.random.default_rng(seed)
    P = random_psd(rng, 6, cond=10.0**log_cond)
    H = rng.standard_normal((m, 6))
    R = 0.1 * random_psd(rng, m)
    x = rng.standard_normal(6)
    y = rng.standard_normal(m)
    x_hat, P_hat, K, nu, S = ekf_update(x, P, y, H, R)
    K_std = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    np.testing.assert_allclose(K, K_std, atol=1e-8 * max(1.0, np.abs(K_std).max()))
    np.testing.assert_allclose(P_hat, (np.eye(6) - K_std @ H) @ P, atol=1e-9)
    np.testing.assert_allclose(S, H @ P @ H.T + R, atol=1e-12)
    np.testing.assert_allclose(x_hat, x + K_std @ (y - H @ x), atol=1e-8)
    assert np.array_equal(P_hat, P_hat.T)
    assert np.linalg.eigvalsh(P_hat).min() >= -1e-12


def test_joseph_form_stays_psd_when_standard_form_is_fragile():
    """Huge prior, tiny measurement noise: the Joseph update is exactly symmetric and PSD."""
    rng = np.random.default_rng(3)
    P = 1e8 * random_psd(rng, 6, cond=1e4)
    R = 1e-8 * np.eye(6)
    _, P_hat, K, _, _ = ekf_update(np.zeros(6), P, np.ones(6), None, R)
    assert np.array_equal(P_hat, P_hat.T)
    assert np.linalg.eigvalsh(P_hat).min() > 0.0
    np.testing.assert_allclose(np.diag(P_hat), 1e-8, rtol=1e-3)  # posterior ~ R


def test_heading_innovation_is_wrapped():
    P, R = 0.01 * np.eye(6), 0.01 * np.eye(6)
    x = np.array([0.0, 0.0, np.pi - 0.01, 0.0, 0.0, 0.0])
    y = x.copy()
    y[2] = -np.pi + 0.01  # the same heading 0.02 rad further on, wrapped
    x_hat, _, _, nu, _ = ekf_update(x, P, y, None, R)
    assert nu[2] == pytest.approx(0.02, abs=1e-12)
    assert x_hat[2] == pytest.approx(np.pi - 0.01 + 0.5 * 0.02, abs=1e-12)  # continuous psi
    H_psi = np.zeros((2, 6))
    H_psi[0, 2], H_psi[1, 3] = 1.0, 1.0  # first row picks psi directly
    _, _, _, nu2, _ = ekf_update(x, P, y[[2, 3]], H_psi, 0.01 * np.eye(2))
    assert nu2[0] == pytest.approx(0.02, abs=1e-12)
    H_scaled = 2.0 * H_psi[:1]  # does not pick psi directly: no wrapping
    _, _, _, nu3, _ = ekf_update(x, P, [2 * y[2]], H_scaled, [[0.01]])
    assert nu3[0] == pytest.approx(2 * y[2] - 2 * x[2], abs=1e-12)
    x[2], y[2] = 0.0, -np.pi  # innovation exactly -pi maps to +pi: interval (-pi, pi]
    _, _, _, nu4, _ = ekf_update(x, P, y, None, R)
    assert nu4[2] == pytest.approx(np.pi, abs=1e-12)


def test_ekf_class_initialisation_reset_and_nees():
    ekf = EKF(P_USV, TS, W_D, R_V)
    y0 = np.array([1.0, 2.0, 0.5, 0.1, 0.0, 0.0])
    x0, P0 = ekf.step(y0, F_prev=np.ones(4))  # first call: F_prev ignored, SPEC D8
    np.testing.assert_array_equal(x0, y0)
    np.testing.assert_allclose(P0, R_V)
    assert np.isnan(ekf.nis)
    x0[0] = 99.0  # step returns copies
    assert ekf.x_hat[0] == 1.0
    with pytest.raises(ValueError, match="F_prev"):
        ekf.step(y0)
    F, d_hat = np.full(4, 8.0), D_BAR
    y1 = y0 + 0.01
    x1, P1 = ekf.step(y1, F, d_hat)
    x_p, P_p = ekf_predict(y0, R_V, F, d_hat, P_USV, TS, W_D)
    x_u, P_u, _, nu, S = ekf_update(x_p, P_p, y1, None, R_V)
    np.testing.assert_allclose(x1, x_u, atol=1e-14)
    np.testing.assert_allclose(P1, P_u, atol=1e-14)
    assert ekf.nis == pytest.approx(nu @ np.linalg.solve(S, nu))
    x_true = x1 + np.array([0.01, 0.0, 2 * np.pi + 0.001, 0.0, 0.0, 0.0])
    e = np.array([0.01, 0.0, 0.001, 0.0, 0.0, 0.0])
    assert ekf.nees(x_true) == pytest.approx(e @ np.linalg.inv(P1) @ e, rel=1e-9)
    prior_x, prior_P = np.zeros(6), 0.1 * np.eye(6)
    ekf.reset(prior_x, prior_P)
    x2, P2 = ekf.step(y1)
    np.testing.assert_allclose(x2, ekf_update(prior_x, prior_P, y1, None, R_V)[0])
    ekf.reset()
    np.testing.assert_array_equal(ekf.step(y1)[0], y1)


def _nees_nis_runs(q_floor, runs=100, steps=25, seed=20260101):
    """Open-loop USV runs, true d ~ N(-7.5, 0.1 I) held per step, y = x + v, heading measured
    wrapped and crossing -pi; the EKF knows d_bar. Returns NEES at the last step of each
    (independent) run and the NIS of every update."""
    chol_v, chol_d = np.linalg.cholesky(R_V), np.linalg.cholesky(W_D)
    nees, nis = [], []
    for child in np.random.SeedSequence(seed).spawn(runs):
        rng_d, rng_v = (np.random.default_rng(s) for s in child.spawn(2))
        V = rng_v.standard_normal((steps + 1, 6)) @ chol_v.T
        D = D_BAR + rng_d.standard_normal((steps, 4)) @ chol_d.T
        x = np.array([0.0, 0.0, -2.9, 0.0, 0.0, 0.0])
        ekf = EKF(P_USV, TS, W_D, R_V, q_floor=q_floor)
        F_prev = None
        for k in range(steps + 1):
            y = x + V[k]
            y[2] = wrap(y[2])
            ekf.step(y, F_prev, D_BAR)
            if k > 0:
                nis.append(ekf.nis)
            if k < steps:
                F_prev = 7.5 + np.array([4 + np.sin(k / 5), 3.0, 2.0, -2.0 + np.cos(k / 7)])
                x = rk4_step(x, F_prev, D[k], P_USV, TS, substeps=4)
        assert x[2] < -np.pi  # the heading did cross the wrap point
        nees.append(ekf.nees(x))
    return np.array(nees), np.array(nis)


def test_ekf_nees_and_nis_inside_chi2_band():
    """Consistency on the USV with the true disturbance mean known (SPEC D8): the mean NEES of
    M independent runs (at their last step) lies in the two-sided 99% band chi2(6M)/M; the mean
    NIS over all updates (white innovations) lies in its band too. Independent runs are used
    because NEES samples along one run are strongly correlated in time (the band would be too
    narrow). q_floor = 0 here: the floor is not in the true system and inflates P (next test)."""
    nees, nis = _nees_nis_runs(q_floor=0.0)
    lo, hi = chi2.ppf([0.005, 0.995], 6 * nees.size) / nees.size
    assert lo < nees.mean() < hi
    lo, hi = chi2.ppf([0.005, 0.995], 6 * nis.size) / nis.size
    assert lo < nis.mean() < hi


def test_ekf_default_floor_is_conservative_not_overconfident():
    nees, _ = _nees_nis_runs(q_floor=1e-6, runs=40)
    hi = chi2.ppf(0.995, 6 * nees.size) / nees.size
    assert nees.mean() < hi


# ---------------------------------------------------------------------- disturbance observer


def test_dob_gain_structure():
    L = dob_gain(P_USV, TAU)
    T, M = thruster_matrix(P_USV), P_USV.M
    np.testing.assert_allclose(L[:, :3], 0.0, atol=1e-14)
    np.testing.assert_allclose(L[:, 3:], np.linalg.pinv(T) @ M / TAU, atol=1e-12)
    Pi_row = np.linalg.pinv(T) @ T
    np.testing.assert_allclose(L @ disturbance_matrix(P_USV), Pi_row / TAU, atol=1e-12)
    assert np.linalg.norm(L, 2) == pytest.approx(2 * 25 / np.sqrt(2))  # 35 N per m/s (SPEC D7)


def test_observable_subspace_is_orthonormal_row_space():
    U = observable_subspace(P_USV)
    T = thruster_matrix(P_USV)
    assert U.shape == (4, 3)
    np.testing.assert_allclose(U.T @ U, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(U @ U.T, np.linalg.pinv(T) @ T, atol=1e-12)
    np.testing.assert_allclose(T @ N_T, 0.0, atol=1e-14)
    np.testing.assert_allclose(U.T @ N_T, 0.0, atol=1e-12)


@pytest.mark.parametrize("Ts, tau", [(0.1, 0.5), (0.05, 2.0), (0.3, 0.2)])
def test_error_matrix_eigenvalues(Ts, tau):
    Lam = observer_error_matrix(P_USV, Ts, tau)
    eig = np.sort(np.linalg.eigvals(Lam).real)
    np.testing.assert_allclose(np.sort([1 - Ts / tau] * 3 + [1.0]), eig, atol=1e-12)
    np.testing.assert_allclose(Lam @ N_T, N_T, atol=1e-12)  # eigenvalue 1 on null(T)
    U = observable_subspace(P_USV)
    np.testing.assert_allclose(Lam @ U, (1 - Ts / tau) * U, atol=1e-12)


def _simulate_dob(D, V, x0, thrust):
    """Plant: rk4_step (4 sub-steps) with d_k held; R runs in parallel, one observer per run.
    D (K, R, 4), V (K+1, R, 6). Returns d_hat (K+1, R, 4), states (K+1, R, 6), thrusts (K, 4)."""
    K, R = D.shape[:2]
    obs = [DisturbanceObserver(P_USV, TS, TAU) for _ in range(R)]
    x = np.broadcast_to(x0, (R, 6)).copy()
    d_hat, X, Fs = [], [x], []
    F_prev = None
    for k in range(K + 1):
        d_hat.append([o.update(x[r] + V[k, r], F_prev) for r, o in enumerate(obs)])
        if k < K:
            F_prev = thrust(k)
            x = rk4_step(x, F_prev, D[k], P_USV, TS, substeps=4)
            X.append(x)
            Fs.append(F_prev)
    return np.array(d_hat), np.array(X), np.array(Fs)


def _thrust(k):
    """Fixed open-loop pattern: 7.5 N cancels the mean current, plus slow manoeuvres."""
    t = k * TS
    return 7.5 + np.array(
        [
            2 + 3 * np.sin(0.3 * t),
            2 + 3 * np.cos(0.2 * t),
            2 * np.sin(0.5 * t),
            -2 * np.cos(0.4 * t),
        ]
    )


def test_dob_exact_rate_from_equilibrium():
    """Constant d = -7.5 and the vehicle at its equilibrium velocity: the Euler observer makes no
    discretisation error, so |U^T e_k| = (1 - Ts/tau)^k |U^T e_0| exactly (SPEC D7)."""
    F = np.array([12.5, 12.5, 7.5, 7.5])  # F + d = (5, 5, 0, 0): X = 10 N, Y = N = 0
    x0 = np.array([0.0, 0.0, 0.7, 10.0 / P_USV.d_u, 0.0, 0.0])
    np.testing.assert_allclose(dynamics(x0, F, D_BAR, P_USV)[3:], 0.0, atol=1e-14)
    K = 40
    d_hat, _, _ = _simulate_dob(np.full((K, 1, 4), -7.5), np.zeros((K + 1, 1, 6)), x0, lambda k: F)
    e = d_hat[:, 0] - D_BAR
    U = observable_subspace(P_USV)
    np.testing.assert_allclose(np.linalg.norm(e @ U, axis=1), 15.0 * RHO ** np.arange(K + 1))
    np.testing.assert_allclose(d_hat[0, 0], 0.0, atol=1e-12)  # d_hat_0 = 0 (SPEC D8)
    k_promised = int(np.ceil(np.log(0.01 / 15.0) / np.log(RHO)))  # 33 steps = 3.3 s
    assert np.linalg.norm(e[k_promised]) < 0.01 < np.linalg.norm(e[k_promised - 1])


def test_dob_error_recursion_and_discretisation_error():
    """Along a manoeuvring run with random d_k, the estimation error obeys exactly
    e_{k+1} = Lambda e_k + Ts L B_c (d_k - d_bar) + L delta_k, with delta_k the Euler-vs-RK4
    one-step error; quantify L delta for the test manoeuvre: < 0.05 N (0.2 N in the first
    steps of the start from rest would be typical of a stronger manoeuvre)."""
    rng = np.random.default_rng(5)
    K = 150
    D = rng.multivariate_normal(D_BAR, W_D, size=(K, 1))
    d_hat, X, Fs = _simulate_dob(D, np.zeros((K + 1, 1, 6)), np.zeros(6), _thrust)
    L, B_c = dob_gain(P_USV, TAU), disturbance_matrix(P_USV)
    Lam = observer_error_matrix(P_USV, TS, TAU)
    X, d_hat, D = X[:, 0], d_hat[:, 0], D[:, 0]
    delta = X[1:] - X[:-1] - TS * (dynamics(X[:-1], Fs, None, P_USV) + D @ B_c.T)
    L_delta = delta @ L.T
    e = d_hat - D_BAR
    predicted = e[:-1] @ Lam.T + TS * (D - D_BAR) @ (L @ B_c).T + L_delta
    np.testing.assert_allclose(e[1:], predicted, atol=1e-10)
    assert np.linalg.norm(L_delta, axis=1).max() < 0.05
    assert np.linalg.norm(L_delta, axis=1).max() > 1e-3  # the test manoeuvre is not trivial


@pytest.mark.parametrize("noisy", [False, True])
def test_dob_converges_to_mean_current(noisy):
    """Fig. 9 analogue: open loop, d ~ N(-7.5, 0.1 I) on every thruster, y = x (+ v ~ R_v).

    * |U^T e_k| <= (1 - Ts/tau)^k |U^T e_0| + A for every k, with A stated a priori: the
      Euler-vs-RK4 term sum rho^j |L delta| <= 0.05 / (1 - rho) = 0.25 N, plus 5 standard
      deviations of the stationary noise in d_hat (disturbance: (Ts/tau)^2 tr(W_d Pi) /
      (1 - rho^2); measurement: tr(L R_v L^T) (1 + (Ts/tau)^2 / (1 - rho^2)));
    * the null(T) component of d_hat stays 0;
    * each run's mean over the last 5 s is within 0.1 N (noisy y: 0.2 N) of the realised
      disturbance mean over that window (projected on row(T)). With noisy y, velocity noise
      also enters through the damping term of f_c(y) with DC gain T^+ D, std ~0.04 N for a
      5-s mean, hence the wider tolerance;
    * the average over the runs is within 0.1 N of -7.5 on every channel (the 5-s sample mean
      of d itself has std ~0.04 N per channel, ~0.013 N over the 10 runs).
    """
    R, K = 10, 300
    ss_d, ss_v = np.random.SeedSequence(7 + noisy).spawn(2)
    D = np.random.default_rng(ss_d).multivariate_normal(D_BAR, W_D, size=(K, R))
    V = np.random.default_rng(ss_v).multivariate_normal(np.zeros(6), R_V, size=(K + 1, R))
    V = V if noisy else 0.0 * V
    d_hat, _, _ = _simulate_dob(D, V, np.zeros(6), _thrust)
    U, L = observable_subspace(P_USV), dob_gain(P_USV, TAU)
    a = TS / TAU
    var = a**2 * np.trace(W_D @ U @ U.T) / (1 - RHO**2)
    if noisy:
        var += np.trace(L @ R_V @ L.T) * (1 + a**2 / (1 - RHO**2))
    allowance = 0.05 / (1 - RHO) + 5 * np.sqrt(var)
    err = np.linalg.norm((d_hat - D_BAR) @ U, axis=2)  # (K+1, R)
    bound = RHO ** np.arange(K + 1)[:, None] * err[0] + allowance
    assert np.all(err <= bound)
    assert np.abs(d_hat @ N_T).max() < 1e-9
    window = d_hat[-50:].mean(axis=0)  # (R, 4)
    realised = D[-50:].mean(axis=0) @ (U @ U.T)
    assert np.abs(window - realised).max() < (0.2 if noisy else 0.1)
    assert np.abs(window.mean(axis=0) - D_BAR).max() < 0.1


def test_dob_pure_functions_and_class_agree():
    rng = np.random.default_rng(9)
    L = dob_gain(P_USV, TAU)
    Y = rng.standard_normal((5, 6))
    Fs = rng.standard_normal((5, 4))
    obs = DisturbanceObserver(P_USV, TS, TAU)
    assert np.array_equal(obs.d_hat, np.zeros(4))
    z = -L @ Y[0]
    np.testing.assert_allclose(obs.update(Y[0], Fs[0]), 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="F_prev"):
        obs.update(Y[1])
    for k in range(1, 5):
        z = dob_update(z, Y[k - 1], Fs[k - 1], L, P_USV, TS)
        np.testing.assert_allclose(obs.update(Y[k], Fs[k - 1]), dob_estimate(z, Y[k], L))
        np.testing.assert_allclose(obs.z, z)
    # one step against the formula written out: z - Ts L (B_c (z + L y) + f_c(y, F))
    B_c = disturbance_matrix(P_USV)
    f_c = dynamics(Y[0], Fs[0], None, P_USV)
    z1 = dob_update(np.ones(4), Y[0], Fs[0], L, P_USV, TS)
    np.testing.assert_allclose(z1, np.ones(4) - TS * L @ (B_c @ (np.ones(4) + L @ Y[0]) + f_c))
    obs.reset()
    np.testing.assert_allclose(obs.update(Y[3]), 0.0, atol=1e-12)


# ------------------------------------------------------------------------------ bad inputs

_x, _P, _F = np.zeros(6), np.eye(6), np.zeros(4)
_not_psd = np.diag([1.0, 1.0, 1.0, -1.0])
_bad_y = np.array([0.0, 0.0, np.nan, 0.0, 0.0, 0.0])
_L = dob_gain(P_USV, TAU)


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: process_noise(np.zeros((6, 3)), W_D), "B_d"),
        (lambda: process_noise(np.zeros((6, 4)), _not_psd), "W_d"),
        (lambda: process_noise(np.zeros((6, 4)), W_D, q_floor=-1.0), "q_floor"),
        (lambda: ekf_predict(np.zeros(5), _P, _F, None, P_USV, TS, W_D), "x_hat"),
        (lambda: ekf_predict(_x, np.ones((6, 5)), _F, None, P_USV, TS, W_D), "P_hat"),
        (lambda: ekf_predict(_x, -_P, _F, None, P_USV, TS, W_D), "P_hat"),
        (lambda: ekf_predict(_x, _P, np.zeros(3), None, P_USV, TS, W_D), "F"),
        (lambda: ekf_predict(_x, _P, _F, np.zeros(3), P_USV, TS, W_D), "d_hat"),
        (lambda: ekf_predict(_x, _P, _F, None, P_USV, 0.0, W_D), "Ts"),
        (lambda: ekf_predict(_x, _P, _F, None, P_USV, TS, _not_psd), "W_d"),
        (lambda: ekf_predict(_x, _P, _F, None, "p", TS, W_D), "p"),
        (lambda: ekf_update(_x, _P, _bad_y, None, R_V), "y"),
        (lambda: ekf_update(_x, _P, np.zeros(5), None, R_V), "y"),
        (lambda: ekf_update(_x, _P, np.zeros(3), np.ones((3, 5)), np.eye(3)), "H"),
        (lambda: ekf_update(_x, _P, _x, None, -R_V), "R_v"),
        (lambda: ekf_update(_x, _P, _x, None, np.eye(5)), "R_v"),
        (lambda: ekf_update(_x, 0 * _P, _x, None, 0 * R_V), "R_v"),
        (lambda: EKF(P_USV, -0.1, W_D, R_V), "Ts"),
        (lambda: EKF(P_USV, TS, _not_psd, R_V), "W_d"),
        (lambda: EKF(P_USV, TS, W_D, -R_V), "R_v"),
        (lambda: EKF(P_USV, TS, W_D, R_V).step(_bad_y), "y"),
        (lambda: EKF(P_USV, TS, W_D, np.eye(3), H=np.ones((3, 6))).step(np.zeros(3)), "H"),
        (lambda: EKF(P_USV, TS, W_D, R_V).reset(_x), "P0"),
        (lambda: EKF(P_USV, TS, W_D, R_V).nees(_x), "nees"),
        (lambda: dob_gain(P_USV, 0.0), "tau"),
        (lambda: dob_gain(P_USV, -1.0), "tau"),
        (lambda: observer_error_matrix(P_USV, 0.0, TAU), "Ts"),
        (lambda: dob_update(np.zeros(4), _bad_y, _F, _L, P_USV, TS), "y"),
        (lambda: dob_update(np.zeros(3), _x, _F, _L, P_USV, TS), "z"),
        (lambda: dob_update(np.zeros(4), _x, _F, _L.T, P_USV, TS), "L_dob"),
        (lambda: dob_update(np.zeros(4), _x, _F, _L, P_USV, -TS), "Ts"),
        (lambda: dob_estimate(np.zeros(4), np.zeros(4), _L), "y"),
        (lambda: DisturbanceObserver(P_USV, TS, tau=0.0), "tau"),
        (lambda: DisturbanceObserver(P_USV, 0.0), "Ts"),
        (lambda: DisturbanceObserver(P_USV, TS).update(_bad_y), "y_k"),
    ],
)
def test_bad_inputs_raise_value_error_naming_the_argument(call, name):
    with pytest.raises(ValueError, match=name):
        call()
