"""Tests of pmpc_edu.terminal (SPEC §7.2, §7.3): scaled DARE, (59a), Sigma_bar, terminal level."""

from __future__ import annotations

import warnings
from functools import lru_cache

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from pmpc_edu.covariance import disturbance_input_aug, propagate_covariance
from pmpc_edu.discretize import augment, rk4_linearise
from pmpc_edu.params import USVParams
from pmpc_edu.terminal import steady_state_covariance, terminal_set_level, terminal_weight

Q_XI = scipy.linalg.block_diag(np.diag([10.0, 10.0, 5.0, 10.0, 30.0, 0.1]), np.zeros((4, 4)))
R_DF = 6.0 * np.eye(4)
W_D = 0.1 * np.eye(4)
NULL_T = np.array([1.0, -1.0, -0.5, 0.5]) / np.sqrt(2.5)  # null(T) for L = 1.2, W = 0.6


@lru_cache(maxsize=1)
def _usv():
    """Augmented RK4 linearisation at x = (0, 0, pi/4, 0, 0, 0), F = 0 (SPEC D4, D5)."""
    p = USVParams(25, 3.75, 10, 40, 5, 1.2, 0.6)
    x = np.array([0.0, 0.0, np.pi / 4, 0.0, 0.0, 0.0])
    _, A_d, B_d = rk4_linearise(x, np.zeros(4), p, 0.1)
    A, B = augment(A_d, B_d)
    return A, B, disturbance_input_aug(B_d)


def _weight(eps):
    A, B, _ = _usv()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return terminal_weight(A, B, Q_XI, R_DF, eps)


def _rho(M):
    return float(np.max(np.abs(np.linalg.eigvals(M))))


# --------------------------------------------------------------------------- terminal_weight
def test_usv_has_integrators_and_is_stabilised():
    A, B, _ = _usv()
    assert np.sum(np.isclose(np.linalg.eigvals(A), 1.0, atol=1e-9)) == 7  # x, y, psi, F_prev
    P, K = _weight(0.05)
    assert _rho(A + B @ K) < 1 / np.sqrt(1.05)  # rho(A + BK) < 1/sqrt(1 + eps)
    assert np.linalg.eigvalsh(P).min() > 1e-3  # P_f > 0 once eps > 0


@pytest.mark.parametrize("eps", [0.0, 0.05, 0.3])
def test_P_f_matches_scipy_dare(eps):
    A, B, _ = _usv()
    s = np.sqrt(1 + eps)
    P_ref = scipy.linalg.solve_discrete_are(s * A, s * B, Q_XI, R_DF)
    P, K = _weight(eps)
    np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-7 * np.abs(P_ref).max())
    np.testing.assert_array_equal(P, P.T)
    G = np.linalg.solve(R_DF + s * s * B.T @ P_ref @ B, s * s * B.T @ P_ref @ A)
    np.testing.assert_allclose(K, -G, rtol=0, atol=1e-7 * np.abs(G).max())


def test_random_system_matches_scipy_and_dlqr_sign():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(4, 4))
    B = rng.normal(size=(4, 2))
    Q = np.diag([1.0, 2.0, 0.5, 1.0])
    R = np.array([[1.0, 0.2], [0.2, 0.5]])
    P, K = terminal_weight(A, B, Q, R)
    np.testing.assert_allclose(P, scipy.linalg.solve_discrete_are(A, B, Q, R), rtol=1e-8)
    G, _, _ = control.dlqr(A, B, Q, R)
    np.testing.assert_allclose(K, -G, rtol=1e-8)
    assert _rho(A + B @ K) < 1.0


@pytest.mark.parametrize("eps", [0.0, 0.05, 0.3])
def test_riccati_inequality_59a(eps):
    A, B, _ = _usv()
    P, K = _weight(eps)
    Phi = A + B @ K
    M = (1 + eps) * Phi.T @ P @ Phi - P + Q_XI + K.T @ R_DF @ K
    tol = 1e-8 * np.abs(P).max()
    assert np.linalg.eigvalsh(0.5 * (M + M.T)).max() <= tol
    # the unscaled decrease condition used for the covariance part follows from it
    M0 = Phi.T @ P @ Phi - P + Q_XI + K.T @ R_DF @ K
    assert np.linalg.eigvalsh(0.5 * (M0 + M0.T)).max() <= tol
    if eps > 0:  # strictly negative along every direction that P_f sees
        assert np.linalg.eigvalsh(0.5 * (M0 + M0.T)).min() < -1e-3


def test_plain_dare_on_usv_leaves_the_null_T_thrust_marginal():
    """With Q_xi = blkdiag(Q, 0) the null(T) thrust mode is unobservable at eigenvalue 1."""
    A, B, _ = _usv()
    with pytest.warns(RuntimeWarning, match="marginally stable"):
        P, K = terminal_weight(A, B, Q_XI, R_DF, 0.0)
    Phi = A + B @ K
    v = np.concatenate([np.zeros(6), NULL_T])
    np.testing.assert_allclose(Phi @ v, v, atol=1e-7)  # the marginal mode
    assert v @ P @ v < 1e-6 * np.abs(P).max()  # P_f singular along it
    lam = np.sort(np.abs(np.linalg.eigvals(Phi)))
    assert lam[-2] < 0.95  # every other mode, integrators included, is stabilised


def test_terminal_weight_bad_inputs():
    A, B, _ = _usv()
    with pytest.raises(ValueError, match="A"):
        terminal_weight(A[:, :9], B, Q_XI, R_DF)
    with pytest.raises(ValueError, match="B"):
        terminal_weight(A, B[:9], Q_XI, R_DF)
    with pytest.raises(ValueError, match="Q"):
        terminal_weight(A, B, -Q_XI, R_DF)
    with pytest.raises(ValueError, match="R"):
        terminal_weight(A, B, Q_XI, np.zeros((4, 4)))
    with pytest.raises(ValueError, match="R"):
        terminal_weight(A, B, Q_XI, np.eye(3))
    with pytest.raises(ValueError, match="terminal_eps"):
        terminal_weight(A, B, Q_XI, R_DF, -0.1)
    with pytest.raises(ValueError, match="terminal_eps"):
        terminal_weight(A, B, Q_XI, R_DF, np.nan)


@pytest.mark.parametrize(
    ("A", "eps"),
    [(np.diag([2.0, 0.5]), 0.0), (np.diag([1.0, 0.5]), 0.0), (np.diag([0.98, 0.5]), 0.1)],
)
def test_non_stabilisable_pair_raises(A, eps):
    """The first state is not actuated: unstable (2), marginal (1), or unstable once scaled."""
    B = np.array([[0.0], [1.0]])
    with pytest.raises(ValueError, match="stabilisable"):
        terminal_weight(A, B, np.eye(2), np.eye(1), eps)


def test_stable_uncontrollable_mode_is_fine():
    A, B = np.diag([0.5, 2.0]), np.array([[0.0], [1.0]])
    P, K = terminal_weight(A, B, np.eye(2), np.eye(1))
    assert _rho(A + B @ K) < 1.0
    np.testing.assert_allclose(P, scipy.linalg.solve_discrete_are(A, B, np.eye(2), np.eye(1)))


# --------------------------------------------------------------------------- Sigma_bar
@pytest.mark.parametrize("eps", [0.0, 0.05])
def test_steady_state_covariance_solves_lyapunov(eps):
    A, B, Bd = _usv()
    _, K = _weight(eps)
    S = steady_state_covariance(A, B, K, Bd, W_D)
    Phi = A + B @ K
    G = Bd @ W_D @ Bd.T
    np.testing.assert_allclose(Phi @ S @ Phi.T + G, S, rtol=0, atol=1e-10 * np.abs(S).max())
    np.testing.assert_array_equal(S, S.T)
    assert np.linalg.eigvalsh(S).min() >= -1e-12 * np.abs(S).max()
    # the limit of Eq. (31) from Sigma_0 = 0
    N = 600
    Sig = propagate_covariance(
        np.tile(A, (N, 1, 1)),
        np.tile(B, (N, 1, 1)),
        np.tile(K, (N, 1, 1)),
        np.zeros((10, 10)),
        Bd,
        W_D,
    )
    np.testing.assert_allclose(Sig[-1], S, rtol=0, atol=1e-8 * np.abs(S).max())


def test_steady_state_covariance_matches_scipy_when_schur():
    A, B, Bd = _usv()
    _, K = _weight(0.05)
    Phi = A + B @ K
    ref = scipy.linalg.solve_discrete_lyapunov(Phi, Bd @ W_D @ Bd.T)
    S = steady_state_covariance(A, B, K, Bd, W_D)
    np.testing.assert_allclose(S, ref, rtol=0, atol=1e-10 * np.abs(ref).max())


def test_steady_state_covariance_not_schur_raises():
    A, B = 1.2 * np.eye(2), np.zeros((2, 1))
    with pytest.raises(ValueError, match="Schur"):
        steady_state_covariance(A, B, np.zeros((1, 2)), np.eye(2), np.eye(2))
    # an unstable mode the noise never reaches has zero variance and is allowed
    A = np.diag([1.5, 0.5])
    S = steady_state_covariance(A, B, np.zeros((1, 2)), np.array([[0.0], [1.0]]), [[1.0]])
    np.testing.assert_allclose(S, np.diag([0.0, 1 / 0.75]), atol=1e-12)
    with pytest.raises(ValueError, match="W_d"):
        steady_state_covariance(A, B, np.zeros((1, 2)), np.eye(2), -np.eye(2))
    with pytest.raises(ValueError, match="K"):
        steady_state_covariance(A, B, np.zeros((2, 2)), np.eye(2), np.eye(2))


# --------------------------------------------------------------------------- terminal level
def _level_inputs(eps=0.05):
    A, B, Bd = _usv()
    P, K = _weight(eps)
    S = steady_state_covariance(A, B, K, Bd, W_D)
    return P, K, S


def test_terminal_level_is_the_largest_safe_ellipsoid():
    """Independent check with SLSQP: max over e^T P e <= alpha of c_j^T (F_ss + (E_F + K) e)."""
    P, K, S = _level_inputs()
    F_max, F_ss, kappa = 30.0, np.array([7.5, 7.5, -2.0, 1.0]), 3.0
    alpha = terminal_set_level(P, K, F_max, F_ss, S, kappa)
    assert 0 < alpha < np.inf
    G = K.copy()
    G[:, 6:] += np.eye(4)
    slack = []
    for j in range(4):
        std = np.sqrt(G[j] @ S @ G[j])
        for sign in (1.0, -1.0):
            res = scipy.optimize.minimize(
                lambda e, j=j, sign=sign: -sign * (F_ss[j] + G[j] @ e),
                np.zeros(10),
                jac=lambda e, j=j, sign=sign: -sign * G[j],
                constraints=[
                    {
                        "type": "ineq",
                        "fun": lambda e: alpha - e @ P @ e,
                        "jac": lambda e: -2 * P @ e,
                    }
                ],
                method="SLSQP",
                options={"ftol": 1e-12, "maxiter": 500},
            )
            slack.append(F_max - kappa * std - (-res.fun))
    slack = np.array(slack)
    assert slack.min() > -1e-5  # the tightened bound holds everywhere in the set
    assert slack.min() < 1e-4  # and is reached: alpha is the largest such level


def test_terminal_level_delta_u_false_is_the_plain_formula():
    P, K, S = _level_inputs()
    F_ss = np.array([1.0, -2.0, 0.5, 0.0])
    alpha = terminal_set_level(P, K, 25.0, F_ss, S, 2.0, delta_u=False)
    Pinv = np.linalg.inv(P)
    by_hand = min(
        (25.0 - abs(F_ss[j]) - 2.0 * np.sqrt(K[j] @ S @ K[j])) ** 2 / (K[j] @ Pinv @ K[j])
        for j in range(4)
    )
    assert alpha == pytest.approx(by_hand, rel=1e-8)
    assert terminal_set_level(P, K, 25.0, F_ss, S, 2.0) != pytest.approx(alpha, rel=1e-3)


def test_terminal_level_rows_and_vector_bounds():
    P, K, S = _level_inputs()
    F_ss = np.zeros(4)
    a_box = terminal_set_level(P, K, 30.0, F_ss, S, 3.0)
    rows = np.vstack([np.eye(4), -np.eye(4)])
    assert terminal_set_level(P, K, np.full(8, 30.0), F_ss, S, 3.0, rows=rows) == pytest.approx(
        a_box, rel=1e-12
    )
    # a tighter bound on one row can only shrink the set
    F_max = np.array([30.0, 30.0, 5.0, 30.0])
    assert terminal_set_level(P, K, F_max, F_ss, S, 3.0) < a_box


def test_terminal_level_empty_set_returns_zero():
    P, K, S = _level_inputs()
    with pytest.warns(RuntimeWarning, match="empty"):
        assert terminal_set_level(P, K, 7.0, np.full(4, 7.5), S, 3.0) == 0.0


def test_terminal_level_singular_P_f_returns_zero():
    """Plain DARE on the USV: P_f is singular along the null(T) thrust, which is unbounded."""
    P, K, S = _level_inputs(eps=0.0)
    with pytest.warns(RuntimeWarning, match="singular"):
        assert terminal_set_level(P, K, 30.0, np.zeros(4), S, 3.0) == 0.0


def test_terminal_level_bad_inputs():
    P, K, S = _level_inputs()
    with pytest.raises(ValueError, match="F_max"):
        terminal_set_level(P, K, 0.0, np.zeros(4), S, 3.0)
    with pytest.raises(ValueError, match="F_ss"):
        terminal_set_level(P, K, 30.0, np.zeros(3), S, 3.0)
    with pytest.raises(ValueError, match="Sigma_bar"):
        terminal_set_level(P, K, 30.0, np.zeros(4), -S - np.eye(10), 3.0)
    with pytest.raises(ValueError, match="P_f"):
        terminal_set_level(P[:9, :9], K, 30.0, np.zeros(4), S, 3.0)
    with pytest.raises(ValueError, match="kappa"):
        terminal_set_level(P, K, 30.0, np.zeros(4), S, np.inf)
    with pytest.raises(ValueError, match="rows"):
        terminal_set_level(P, K, 30.0, np.zeros(4), S, 3.0, rows=np.eye(3))
