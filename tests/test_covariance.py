"""Tests of pmpc_edu.covariance (SPEC D6, §5.2): Riccati gains, Eq. (31), thrust covariance."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from pmpc_edu.covariance import (
    ancillary_gains,
    covariance_cost,
    disturbance_input_aug,
    increment_covariance,
    initial_covariance,
    propagate_covariance,
    thrust_covariance,
)
from pmpc_edu.discretize import augment, rk4_linearise, rk4_step
from pmpc_edu.params import USVParams

P_USV = USVParams(25, 3.75, 10, 40, 5, 1.2, 0.6)
Q_X = np.diag([10.0, 10.0, 5.0, 10.0, 30.0, 0.1])
Q_XI = scipy.linalg.block_diag(Q_X, np.zeros((4, 4)))
R_DF = 6.0 * np.eye(4)
W_D = 0.1 * np.eye(4)


def _random_psd(rng, n, rank=None, scale=1.0):
    L = rng.normal(size=(n, n if rank is None else rank))
    return scale * L @ L.T


def _usv_horizon(N=8, Ts=0.1):
    """Augmented linearisation of the USV along a short RK4 rollout (SPEC D4, D5)."""
    x = np.array([0.0, 0.0, np.pi / 4, 0.4, -0.1, 0.05])
    F = np.array([5.0, 3.0, -2.0, 1.0])
    xs = [x]
    for _ in range(N - 1):
        xs.append(rk4_step(xs[-1], F, None, P_USV, Ts))
    X = np.array(xs)
    _, A_d, B_d = rk4_linearise(X, np.broadcast_to(F, (N, 4)), P_USV, Ts)
    A_aug, B_aug = augment(A_d, B_d)
    return A_aug, B_aug, disturbance_input_aug(B_d)


# --------------------------------------------------------------------------- ancillary gains
def test_gains_equal_stationary_lq_gain_when_P_f_is_the_dare_solution():
    rng = np.random.default_rng(0)
    n, m, N = 5, 2, 12
    A = rng.normal(size=(n, n)) * 0.6
    B = rng.normal(size=(n, m))
    Q = _random_psd(rng, n) + 0.1 * np.eye(n)
    R = _random_psd(rng, m) + 0.5 * np.eye(m)
    P_are = scipy.linalg.solve_discrete_are(A, B, Q, R)
    G = np.linalg.solve(R + B.T @ P_are @ B, B.T @ P_are @ A)  # u = -G x
    K, P = ancillary_gains(np.tile(A, (N, 1, 1)), np.tile(B, (N, 1, 1)), Q, R, P_are)
    assert K.shape == (N, m, n) and P.shape == (N + 1, n, n)
    for k in range(N):
        np.testing.assert_allclose(K[k], -G, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(P[k], P_are, rtol=1e-8, atol=1e-10)
        np.testing.assert_array_equal(P[k], P[k].T)


def test_gains_converge_to_lq_gain_from_zero_terminal_weight():
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    Q, R = np.diag([1.0, 0.1]), np.array([[0.2]])
    P_are = scipy.linalg.solve_discrete_are(A, B, Q, R)
    G = np.linalg.solve(R + B.T @ P_are @ B, B.T @ P_are @ A)
    N = 400
    K, _ = ancillary_gains(np.tile(A, (N, 1, 1)), np.tile(B, (N, 1, 1)), Q, R, np.zeros((2, 2)))
    np.testing.assert_allclose(K[0], -G, rtol=1e-8)
    assert not np.allclose(K[-1], -G, rtol=1e-2)  # the last stage sees only P_f = 0


def _closed_loop_cost(A, B, K, Q, R, P_f, x0):
    x, cost = x0, 0.0
    for k in range(A.shape[0]):
        u = K[k] @ x
        cost += x @ Q @ x + u @ R @ u
        x = A[k] @ x + B[k] @ u
    return cost + x @ P_f @ x


def test_gains_are_the_finite_horizon_optimum_on_the_usv():
    """x^T P_0 x equals the simulated closed-loop cost, and perturbing K only increases it."""
    rng = np.random.default_rng(2)
    A, B, _ = _usv_horizon()
    P_f = scipy.linalg.block_diag(Q_X, np.eye(4))
    K, P = ancillary_gains(A, B, Q_XI, R_DF, P_f)
    for _ in range(5):
        x0 = rng.normal(size=10)
        c0 = _closed_loop_cost(A, B, K, Q_XI, R_DF, P_f, x0)
        assert c0 == pytest.approx(x0 @ P[0] @ x0, rel=1e-9)
        dK = 1e-2 * rng.normal(size=K.shape)
        assert _closed_loop_cost(A, B, K + dK, Q_XI, R_DF, P_f, x0) > c0


def test_gains_sign_convention_is_df_equals_K_xi():
    """Scalar integrator x+ = x + u, Q = R = 1: the LQ law pulls x back, so K < 0."""
    K, _ = ancillary_gains(np.ones((3, 1, 1)), np.ones((3, 1, 1)), [[1.0]], [[1.0]], [[1.0]])
    assert np.all(K < 0)
    assert K[-1, 0, 0] == pytest.approx(-0.5)  # -(1 + 1)^-1 * 1 * 1


# --------------------------------------------------------------------------- Eq. (31)
@st.composite
def horizon_case(draw):
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    N, n, m, q = draw(st.integers(1, 12)), draw(st.integers(1, 6)), draw(st.integers(1, 3)), 2
    growth = draw(st.floats(0.2, 1.6))  # spectral radii up to ~1.6: unstable horizons too
    A = rng.normal(size=(N, n, n))
    A *= growth / np.max(np.abs(np.linalg.eigvals(A)), axis=-1)[:, None, None].clip(1e-9)
    B = rng.normal(size=(N, n, m))
    K = 0.3 * rng.normal(size=(N, m, n))
    Sigma0 = _random_psd(rng, n, rank=draw(st.integers(1, n)))
    Bd = rng.normal(size=(N, n, q))
    W = _random_psd(rng, q, rank=draw(st.integers(1, q)))
    return A, B, K, Sigma0, Bd, W


@settings(max_examples=60, deadline=None)
@given(case=horizon_case())
def test_sigma_stays_symmetric_psd(case):
    A, B, K, Sigma0, Bd, W = case
    Sigma = propagate_covariance(A, B, K, Sigma0, Bd, W)
    assert Sigma.shape == (A.shape[0] + 1,) + Sigma0.shape
    np.testing.assert_array_equal(Sigma, np.swapaxes(Sigma, -1, -2))
    for S in Sigma:
        assert np.linalg.eigvalsh(S).min() >= -1e-10 * max(1.0, np.abs(S).max())
    # one step by hand
    Phi = A[0] + B[0] @ K[0]
    np.testing.assert_allclose(
        Sigma[1], Phi @ Sigma0 @ Phi.T + Bd[0] @ W @ Bd[0].T, rtol=1e-12, atol=1e-12
    )


def test_zero_gain_stable_A_converges_to_lyapunov():
    rng = np.random.default_rng(3)
    n, N = 4, 400
    A = rng.normal(size=(n, n))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))
    Bd = rng.normal(size=(n, 2))
    W = np.array([[0.3, 0.1], [0.1, 0.2]])
    Sigma = propagate_covariance(
        np.tile(A, (N, 1, 1)), np.zeros((N, n, 1)), np.zeros((N, 1, n)), np.eye(n), Bd, W
    )
    expected = scipy.linalg.solve_discrete_lyapunov(A, Bd @ W @ Bd.T)
    np.testing.assert_allclose(Sigma[-1], expected, rtol=1e-8, atol=1e-12)
    assert not np.allclose(Sigma[1], expected, rtol=1e-2)


def test_bd_two_dimensional_is_broadcast():
    A, B, Bd = _usv_horizon()
    K, _ = ancillary_gains(A, B, Q_XI, R_DF, Q_XI + np.eye(10))
    S0 = initial_covariance(np.diag([0.05**2] * 2 + [1e-4] * 4))
    S3 = propagate_covariance(A, B, K, S0, np.broadcast_to(Bd[0], Bd.shape), W_D)
    S2 = propagate_covariance(A, B, K, S0, Bd[0], W_D)
    np.testing.assert_array_equal(S2, S3)


# --------------------------------------------------------------------------- thrust covariance
def test_thrust_covariance_matches_monte_carlo():
    """Closed-loop augmented linear system, xi_0 ~ N(0, Sigma0), dF = K xi: empirical covariances
    of F_k = F_prev + dF, of dF and of xi_k agree with Sigma_u, K Sigma K^T and Sigma."""
    rng = np.random.default_rng(4)
    A, B, Bd = _usv_horizon()
    N, n, m = B.shape
    K, _ = ancillary_gains(A, B, Q_XI, R_DF, scipy.linalg.block_diag(Q_X, np.eye(4)))
    Sigma0 = _random_psd(rng, n, scale=0.05)  # nonzero F_prev block and cross terms
    Sigma = propagate_covariance(A, B, K, Sigma0, Bd, W_D)
    Sigma_u = thrust_covariance(Sigma, K)
    Sigma_dF = increment_covariance(Sigma, K)
    ns = 40_000
    xi = rng.multivariate_normal(np.zeros(n), Sigma0, size=ns)
    worst, worst_naive = 0.0, 0.0
    for k in range(N):
        dF = xi @ K[k].T
        F = xi[:, 6:] + dF
        for emp, ref in ((np.cov(F.T), Sigma_u[k]), (np.cov(dF.T), Sigma_dF[k])):
            worst = max(worst, _z_score(emp, ref, ns))
        worst = max(worst, _z_score(np.cov(xi.T), Sigma[k], ns))
        worst_naive = max(worst_naive, _z_score(np.cov(F.T), Sigma_dF[k], ns))
        w = rng.multivariate_normal(np.zeros(4), W_D, size=ns)
        xi = xi @ A[k].T + dF @ B[k].T + w @ Bd[k].T
    worst = max(worst, _z_score(np.cov(xi.T), Sigma[N], ns))
    assert worst < 5.0  # every entry within 5 standard errors
    assert worst_naive > 50.0  # K Sigma K^T is not the covariance of F


def _z_score(emp, ref, ns):
    """Largest |S - Sigma| / se over entries, se^2 = (S_ii S_jj + S_ij^2) / ns (Gaussian)."""
    d = np.sqrt(np.diag(ref))
    se = np.sqrt((np.outer(d, d) ** 2 + ref**2) / ns)
    return float(np.max(np.abs(emp - ref) / np.maximum(se, 1e-300)))


def test_thrust_covariance_includes_the_E_F_term():
    rng = np.random.default_rng(5)
    N, n, m = 3, 10, 4
    Sigma = np.stack([_random_psd(rng, n) for _ in range(N + 1)])
    K = rng.normal(size=(N, m, n))
    Su = thrust_covariance(Sigma, K)
    E_F = np.hstack([np.zeros((m, 6)), np.eye(m)])
    for k in range(N):
        KSK = K[k] @ Sigma[k] @ K[k].T
        extra = E_F @ Sigma[k] @ E_F.T + E_F @ Sigma[k] @ K[k].T + K[k] @ Sigma[k] @ E_F.T
        np.testing.assert_allclose(Su[k], KSK + extra, rtol=1e-10, atol=1e-10)
        assert np.abs(Su[k] - KSK).max() > 0.1 * np.abs(KSK).max()
    np.testing.assert_allclose(increment_covariance(Sigma, K)[0], K[0] @ Sigma[0] @ K[0].T)
    # Sigma of length N is accepted too and gives the same result
    np.testing.assert_array_equal(thrust_covariance(Sigma[:N], K), Su)


def test_thrust_covariance_equals_increment_covariance_at_stage_zero_from_blkdiag():
    """With Sigma_0 = blkdiag(P_hat, 0) the F_prev block vanishes, so Sigma_u_0 = K Sigma_0 K^T."""
    rng = np.random.default_rng(6)
    S0 = initial_covariance(_random_psd(rng, 6))
    K = rng.normal(size=(1, 4, 10))
    np.testing.assert_allclose(
        thrust_covariance(S0[None], K)[0], increment_covariance(S0[None], K)[0], atol=1e-12
    )


# --------------------------------------------------------------------------- small helpers
def test_initial_covariance_blkdiag():
    rng = np.random.default_rng(7)
    P_hat = _random_psd(rng, 6)
    S0 = initial_covariance(P_hat)
    assert S0.shape == (10, 10)
    np.testing.assert_allclose(S0, scipy.linalg.block_diag(P_hat, np.zeros((4, 4))))
    assert initial_covariance(np.eye(2), nF=3).shape == (5, 5)
    with pytest.raises(ValueError, match="P_hat"):
        initial_covariance(-np.eye(6))
    with pytest.raises(ValueError, match="nF"):
        initial_covariance(np.eye(6), nF=0)


def test_covariance_cost_against_loop():
    rng = np.random.default_rng(8)
    A, B, Bd = _usv_horizon(N=5)
    P_f = scipy.linalg.block_diag(Q_X, np.eye(4))
    K, _ = ancillary_gains(A, B, Q_XI, R_DF, P_f)
    Sigma = propagate_covariance(A, B, K, _random_psd(rng, 10, scale=0.01), Bd, W_D)
    expected = sum(
        np.trace(Q_XI @ Sigma[k]) + np.trace(R_DF @ K[k] @ Sigma[k] @ K[k].T) for k in range(5)
    ) + np.trace(P_f @ Sigma[5])
    assert covariance_cost(Sigma, K, Q_XI, R_DF, P_f) == pytest.approx(expected, rel=1e-12)
    with pytest.raises(ValueError, match="Sigma"):
        covariance_cost(Sigma[:5], K, Q_XI, R_DF, P_f)


def test_disturbance_input_aug():
    _, _, B_d = rk4_linearise(np.zeros((3, 6)), np.zeros((3, 4)), P_USV, 0.1)
    Bd = disturbance_input_aug(B_d)
    assert Bd.shape == (3, 10, 4)
    np.testing.assert_array_equal(Bd[:, :6], B_d)
    np.testing.assert_array_equal(Bd[:, 6:], 0.0)
    assert disturbance_input_aug(B_d[0]).shape == (10, 4)
    with pytest.raises(ValueError, match="B_d"):
        disturbance_input_aug(np.ones(4))


# --------------------------------------------------------------------------- validation
def test_bad_inputs_raise():
    A, B, Bd = _usv_horizon(N=3)
    K, _ = ancillary_gains(A, B, Q_XI, R_DF, Q_XI)
    S0 = np.eye(10)
    bad_psd = np.diag([1.0] * 9 + [-1.0])
    with pytest.raises(ValueError, match="Sigma0"):
        propagate_covariance(A, B, K, bad_psd, Bd, W_D)
    with pytest.raises(ValueError, match="W_d"):
        propagate_covariance(A, B, K, S0, Bd, -W_D)
    with pytest.raises(ValueError, match="Bd_aug"):
        propagate_covariance(A, B, K, S0, Bd[:2], W_D)
    with pytest.raises(ValueError, match="K_anc"):
        propagate_covariance(A, B, K[:2], S0, Bd, W_D)
    with pytest.raises(ValueError, match="B_aug"):
        propagate_covariance(A, B[:, :6], K, S0, Bd, W_D)
    with pytest.raises(ValueError, match="A_aug"):
        ancillary_gains(A[:, :, :6], B, Q_XI, R_DF, Q_XI)
    with pytest.raises(ValueError, match="R"):
        ancillary_gains(A, B, Q_XI, np.zeros((4, 4)), Q_XI)
    with pytest.raises(ValueError, match="Q_xi"):
        ancillary_gains(A, B, bad_psd, R_DF, Q_XI)
    with pytest.raises(ValueError, match="P_f"):
        ancillary_gains(A, B, Q_XI, R_DF, bad_psd)
    Sigma = propagate_covariance(A, B, K, S0, Bd, W_D)
    with pytest.raises(ValueError, match="Sigma"):
        thrust_covariance(Sigma[:2], K)
    with pytest.raises(ValueError, match="nx"):
        thrust_covariance(Sigma, K, nx=5)
