"""Discretisation: RK4 vs solve_ivp, exact RK4 Jacobians vs finite differences, ZOH vs expm,
the affine term and the dF augmentation (SPEC §1.5, §1.6, D4)."""

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.integrate import solve_ivp

from pmpc_edu.discretize import affine_term, augment, euler, rk4_linearise, rk4_step, zoh
from pmpc_edu.model import dynamics, jacobians
from pmpc_edu.params import USVParams

P = USVParams(25.0, 3.75, 10.0, 40.0, 5.0, 1.2, 0.6)
TS = 0.1


def test_rk4_matches_solve_ivp():
    x0 = np.array([0.0, 0.0, np.pi / 4, 0.5, 0.1, 0.05])
    F = np.array([8.0, 6.0, -2.0, 1.0])
    d = -7.5 * np.ones(4)
    ref = solve_ivp(lambda t, x: dynamics(x, F, d, P), (0, TS), x0, rtol=1e-12, atol=1e-12)
    x1 = rk4_step(x0, F, d, P, TS)
    err1 = np.max(np.abs(x1 - ref.y[:, -1]))
    assert err1 < 1e-6  # local truncation error O(Ts^5)
    x1_fine = rk4_step(x0, F, d, P, TS, substeps=4)
    err4 = np.max(np.abs(x1_fine - ref.y[:, -1]))
    assert err4 < err1 / 100  # four sub-steps: about 4^4 = 256 times smaller


def test_rk4_fourth_order():
    x0 = np.array([0.0, 0.0, 0.3, 1.0, 0.3, 0.4])
    F = np.array([10.0, 2.0, 3.0, -4.0])
    T_end = 2.0
    ref = solve_ivp(lambda t, x: dynamics(x, F, None, P), (0, T_end), x0, rtol=1e-12,
                    atol=1e-12).y[:, -1]
    errs = []
    for n in (20, 40):
        x = x0
        for _ in range(n):
            x = rk4_step(x, F, None, P, T_end / n)
        errs.append(np.max(np.abs(x - ref)))
    order = np.log2(errs[0] / errs[1])
    assert 3.6 < order < 4.4


def _fd_rk4(x, F, h=1e-6):
    A = np.column_stack([(rk4_step(x + h * e, F, None, P, TS) - rk4_step(x - h * e, F, None, P,
                          TS)) / (2 * h) for e in np.eye(6)])
    B = np.column_stack([(rk4_step(x, F + h * e, None, P, TS) - rk4_step(x, F - h * e, None, P,
                          TS)) / (2 * h) for e in np.eye(4)])
    return A, B


@settings(max_examples=100, deadline=None)
@given(arrays(float, 6, elements=st.floats(-3, 3)), arrays(float, 4, elements=st.floats(-40, 40)))
def test_rk4_jacobians_match_finite_differences(x, F):
    x_next, A, B = rk4_linearise(x[None], F[None], P, TS)
    A_fd, B_fd = _fd_rk4(x, F)
    np.testing.assert_allclose(x_next[0], rk4_step(x, F, None, P, TS), atol=1e-14)
    np.testing.assert_allclose(A[0], A_fd, atol=1e-7)
    np.testing.assert_allclose(B[0], B_fd, atol=1e-7)


def test_zoh_matches_expm_block():
    rng = np.random.default_rng(1)
    x = rng.normal(size=6)
    A, B = jacobians(x, None, P)
    Ad, Bd = zoh(A, B, TS)
    M = np.zeros((10, 10))
    M[:6, :6], M[:6, 6:] = A, B
    E = scipy.linalg.expm(TS * M)
    np.testing.assert_allclose(Ad, E[:6, :6], atol=1e-13)
    np.testing.assert_allclose(Bd, E[:6, 6:], atol=1e-13)
    # and, independently, B_d = int_0^Ts expm(A s) ds B by quadrature
    s = np.linspace(0.0, TS, 2001)
    vals = np.array([scipy.linalg.expm(A * si) @ B for si in s])
    np.testing.assert_allclose(Bd, np.trapezoid(vals, s, axis=0), atol=1e-8)


def test_zoh_batched_and_euler():
    rng = np.random.default_rng(2)
    X = rng.normal(size=(5, 6))
    A, B = jacobians(X, None, P)
    Ad, Bd = zoh(A, B, TS)
    Ad2, Bd2 = zoh(A[2], B[2], TS)
    np.testing.assert_allclose(Ad[2], Ad2, atol=1e-14)
    np.testing.assert_allclose(Bd[2], Bd2, atol=1e-14)
    Ae, Be = euler(A[2], B[2], TS)
    np.testing.assert_allclose(Ae, np.eye(6) + TS * A[2])
    # Euler is first order: its error to ZOH is about Ts^2 ||A||^2 / 2
    bound = TS**2 * np.linalg.norm(A[2], 2) ** 2
    assert np.max(np.abs(Ae - Ad2)) < bound
    Ae_half, _ = euler(A[2], B[2], TS / 2)
    Ad_half, _ = zoh(A[2], B[2], TS / 2)
    ratio = np.max(np.abs(Ae - Ad2)) / np.max(np.abs(Ae_half - Ad_half))
    assert 3.5 < ratio < 4.5


def test_affine_term_makes_prediction_exact_at_linearisation_point():
    rng = np.random.default_rng(4)
    Xb = rng.normal(size=(6, 6))
    Fb = rng.normal(size=(6, 4)) * 10
    x_next, A, B = rk4_linearise(Xb, Fb, P, TS)
    c = affine_term(x_next, A, B, Xb, Fb)
    lin = np.einsum("kij,kj->ki", A, Xb) + np.einsum("kij,kj->ki", B, Fb) + c
    np.testing.assert_allclose(lin, rk4_step(Xb, Fb, None, P, TS), atol=1e-12)
    # away from the point, the error is second order in the perturbation
    dx = 1e-3 * rng.normal(size=(6, 6))
    err1 = np.abs(np.einsum("kij,kj->ki", A, Xb + dx) + np.einsum("kij,kj->ki", B, Fb) + c
                  - rk4_step(Xb + dx, Fb, None, P, TS)).max()
    err2 = np.abs(np.einsum("kij,kj->ki", A, Xb + 2 * dx) + np.einsum("kij,kj->ki", B, Fb) + c
                  - rk4_step(Xb + 2 * dx, Fb, None, P, TS)).max()
    assert 3.0 < err2 / err1 < 5.0


def test_augment_structure():
    rng = np.random.default_rng(5)
    Ad, Bd = rng.normal(size=(3, 6, 6)), rng.normal(size=(3, 6, 4))
    Aa, Ba = augment(Ad, Bd)
    assert Aa.shape == (3, 10, 10) and Ba.shape == (3, 10, 4)
    xi, dF = rng.normal(size=10), rng.normal(size=4)
    nxt = Aa[1] @ xi + Ba[1] @ dF
    F = xi[6:] + dF
    np.testing.assert_allclose(nxt[:6], Ad[1] @ xi[:6] + Bd[1] @ F)
    np.testing.assert_allclose(nxt[6:], F)


def test_bad_step_length():
    with pytest.raises(ValueError, match="Ts"):
        rk4_step(np.zeros(6), np.zeros(4), None, P, 0.0)
    with pytest.raises(ValueError, match="Ts"):
        zoh(np.zeros((6, 6)), np.zeros((6, 4)), -1.0)
    with pytest.raises(ValueError, match="substeps"):
        rk4_step(np.zeros(6), np.zeros(4), None, P, 0.1, substeps=0)
