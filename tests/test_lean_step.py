"""The vectorised and fused kernels of the control step against straightforward per-stage loops.

Every reference here is written out in the test, one stage (one obstacle, one row) at a time,
and shares no code with the package: the Riccati recursion and the covariance recursion in
their textbook form, the USV's right-hand side and an RK4 step, the time to collision from the
quadratic, the margins row by row. Inputs are random (seeded generators). The rollout, the
linearisation and the covariance stage are checked in both kernel sets
(:func:`pmpc_edu.compiled.kernel_set`: numpy's and, where numba is installed, the compiled one).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pmpc_edu import compiled
from pmpc_edu.covariance import riccati_recursion
from pmpc_edu.model import slopes_and_jacobian, thruster_matrix
from pmpc_edu.mpc import stages
from pmpc_edu.obstacles import Obstacle
from pmpc_edu.params import USVParams
from pmpc_edu.tightening import Cantelli, Gaussian

P_USV = USVParams(25, 3.75, 10, 40, 5, 1.2, 0.6)


def _psd(rng, n, shift=0.0):
    L = rng.normal(size=(n, n))
    return L @ L.T + shift * np.eye(n)


@pytest.fixture(params=compiled.KERNELS)
def kernels(request):
    """Each kernel set; the compiled one skips without numba (the ``fast`` extra)."""
    if request.param == "numba" and not compiled.available():
        pytest.skip("numba is not installed (pip install 'pmpc-edu[fast]')")
    return compiled.kernel_set(request.param)


def _close(a, b, rtol):
    """Equal to ``rtol`` relative to the largest entry of the reference."""
    np.testing.assert_allclose(a, b, rtol=0.0, atol=rtol * max(1.0, float(np.abs(b).max())))


# --------------------------------------------------------------------------- covariance stage
def _reference_covariance_stage(A_d, B_d, P_hat, Q_xi, R, P_f, W_d):
    """Augment, Riccati backwards, covariance forwards, thrust covariance and J_v, one stage at
    a time with explicit block matrices."""
    N, nx, m = B_d.shape
    n = nx + m
    A_aug = [np.block([[A_d[k], B_d[k]], [np.zeros((m, nx)), np.eye(m)]]) for k in range(N)]
    B_aug = [np.vstack([B_d[k], np.eye(m)]) for k in range(N)]
    P = P_f
    K = [None] * N
    for k in reversed(range(N)):
        A, B = A_aug[k], B_aug[k]
        K[k] = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q_xi + A.T @ P @ (A + B @ K[k])
        P = 0.5 * (P + P.T)
    Sigma = [np.zeros((n, n))]
    Sigma[0][:nx, :nx] = P_hat
    for k in range(N):
        Phi = A_aug[k] + B_aug[k] @ K[k]
        Bd = np.vstack([B_d[k], np.zeros((m, m))])
        S = Phi @ Sigma[k] @ Phi.T + Bd @ W_d @ Bd.T
        Sigma.append(0.5 * (S + S.T))
    E_F = np.hstack([np.zeros((m, nx)), np.eye(m)])
    Sigma_u = [(E_F + K[k]) @ Sigma[k] @ (E_F + K[k]).T for k in range(N)]
    J_v = sum(np.trace(Q_xi @ Sigma[k]) + np.trace(R @ K[k] @ Sigma[k] @ K[k].T)
              for k in range(N)) + np.trace(P_f @ Sigma[N])
    return np.array(K), np.array(Sigma), np.array(Sigma_u), J_v


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("N", [1, 7, 20])
def test_augmented_propagation_equals_the_per_stage_recursions(seed, N, kernels):
    rng = np.random.default_rng(seed)
    A_d = np.eye(6) + 0.1 * rng.normal(size=(N, 6, 6))
    B_d = 0.1 * rng.normal(size=(N, 6, 4))
    P_hat = 1e-2 * _psd(rng, 6)
    Q_xi = np.zeros((10, 10))
    Q_xi[:6, :6] = _psd(rng, 6)
    R = _psd(rng, 4, shift=1.0)
    P_f = _psd(rng, 10)
    W_d = 0.1 * _psd(rng, 4)
    K, Sigma, Sigma_u, J_v = kernels.augmented_propagation(A_d, B_d, P_hat, Q_xi, R, P_f, W_d)
    K_ref, Sigma_ref, Sigma_u_ref, J_ref = _reference_covariance_stage(A_d, B_d, P_hat, Q_xi, R,
                                                                       P_f, W_d)
    assert K.shape == (N, 4, 10) and Sigma.shape == (N + 1, 10, 10)
    assert Sigma_u.shape == (N, 4, 4)
    _close(K, K_ref, 1e-10)
    _close(Sigma, Sigma_ref, 1e-10)
    _close(Sigma_u, Sigma_u_ref, 1e-10)
    assert J_v == pytest.approx(J_ref, rel=1e-10)
    np.testing.assert_array_equal(Sigma, np.swapaxes(Sigma, 1, 2))  # symmetrised per stage
    np.testing.assert_array_equal(Sigma_u, np.swapaxes(Sigma_u, 1, 2))


def test_riccati_recursion_returns_the_cost_to_go_of_each_stage():
    rng = np.random.default_rng(3)
    N, n, m = 9, 5, 2
    A = rng.normal(size=(N, n, n)) * 0.5
    B = rng.normal(size=(N, n, m))
    Q, R, P_f = _psd(rng, n), _psd(rng, m, shift=0.5), _psd(rng, n)
    K, P = riccati_recursion(A, B, Q, R, P_f)
    Pk = P_f
    for k in reversed(range(N)):
        G = np.linalg.solve(R + B[k].T @ Pk @ B[k], B[k].T @ Pk @ A[k])
        _close(K[k], -G, 1e-10)
        Pk = Q + A[k].T @ Pk @ A[k] - A[k].T @ Pk @ B[k] @ G
        _close(P[k], 0.5 * (Pk + Pk.T), 1e-10)
    np.testing.assert_array_equal(P[N], P_f)


def test_riccati_recursion_raises_on_a_singular_stage():
    N, n, m = 2, 3, 1
    A = np.tile(np.eye(n), (N, 1, 1))
    B = np.zeros((N, n, m))
    with pytest.raises(np.linalg.LinAlgError):
        riccati_recursion(A, B, np.eye(n), np.zeros((m, m)), np.eye(n))


# --------------------------------------------------------------------------- model and RK4
def _f_point(x, F, p):
    """The USV's right-hand side at one point, written out."""
    _, _, psi, u, v, r = x
    W, L = p.W_hull, p.L_hull
    X, Y, Nz = F[0] + F[1], -(F[2] + F[3]), 0.5 * (W * (F[1] - F[0]) + L * (F[3] - F[2]))
    return np.array([u * math.cos(psi) - v * math.sin(psi), u * math.sin(psi) + v * math.cos(psi),
                     r, (X + p.m * v * r - p.d_u * u) / p.m,
                     (Y - p.m * u * r - p.d_v * v - p.d_vr * r) / p.m,
                     (Nz - p.d_rv * v - p.d_r * r) / p.Izz])


def _rk4_point(x, F, p, h):
    k1 = _f_point(x, F, p)
    k2 = _f_point(x + 0.5 * h * k1, F, p)
    k3 = _f_point(x + 0.5 * h * k2, F, p)
    k4 = _f_point(x + h * k3, F, p)
    return x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _random_states(rng, N):
    x = rng.normal(size=(N, 6)) * np.array([20.0, 20.0, 3.0, 1.0, 0.5, 0.3])
    F = rng.normal(size=(N, 4)) * 10.0
    return x, F


def _central_difference(fun, z, eps=1e-6):
    cols = [(fun(z + eps * e) - fun(z - eps * e)) / (2 * eps) for e in np.eye(len(z))]
    return np.array(cols).T


def test_slopes_and_jacobian_equal_the_model_point_by_point():
    rng = np.random.default_rng(4)
    x, F = _random_states(rng, 12)
    tau = F @ thruster_matrix(P_USV).T
    dx, A = slopes_and_jacobian(x, tau, P_USV)
    for k in range(len(x)):
        _close(dx[k], _f_point(x[k], F[k], P_USV), 1e-14)
        _close(A[k], _central_difference(lambda z, k=k: _f_point(z, F[k], P_USV), x[k]), 1e-7)
    # batched over any leading axes
    dx2, A2 = slopes_and_jacobian(x.reshape(3, 4, 6), tau.reshape(3, 4, 3), P_USV)
    np.testing.assert_array_equal(dx2.reshape(12, 6), dx)
    np.testing.assert_array_equal(A2.reshape(12, 6, 6), A)


def test_rk4_linearise_equals_the_per_stage_step_and_its_derivatives(kernels):
    rng = np.random.default_rng(5)
    x, F = _random_states(rng, 10)
    h = 0.1
    x_next, A_d, B_d = kernels.linearise(x, F, P_USV, h)
    for k in range(len(x)):
        _close(x_next[k], _rk4_point(x[k], F[k], P_USV, h), 1e-13)
        _close(A_d[k], _central_difference(lambda z, k=k: _rk4_point(z, F[k], P_USV, h), x[k]),
               1e-7)
        _close(B_d[k], _central_difference(lambda G, k=k: _rk4_point(x[k], G, P_USV, h), F[k]),
               1e-7)


def test_rk4_rollout_equals_the_step_by_step_loop(kernels):
    rng = np.random.default_rng(6)
    x0 = _random_states(rng, 1)[0][0]
    F = rng.normal(size=(15, 4)) * 10.0
    X = kernels.rollout(x0, F, P_USV, 0.1)
    ref = [x0]
    for k in range(len(F)):
        ref.append(_rk4_point(ref[-1], F[k], P_USV, 0.1))
    assert X.shape == (16, 6)
    _close(X, np.array(ref), 1e-13)
    assert kernels.rollout(x0, np.zeros((0, 4)), P_USV, 0.1).shape == (1, 6)


# --------------------------------------------------------------------------- margins
@pytest.mark.parametrize("tightening", [Cantelli(), Gaussian()])
def test_margins_equal_the_row_by_row_loop(tightening):
    rng = np.random.default_rng(7)
    N, n, r = 8, 6, 3
    Sigma = np.array([_psd(rng, n) for _ in range(N)])
    H = rng.normal(size=(r, n))
    got = tightening.margin(H, Sigma, 0.1)
    kappa = tightening.kappa(0.1)
    ref = np.array([[kappa * math.sqrt(H[i] @ Sigma[k] @ H[i]) for i in range(r)]
                    for k in range(N)])
    _close(got, ref, 1e-13)
    _close(tightening.margin(H[0], Sigma, 0.1), ref[:, 0], 1e-13)
    _close(tightening.margin(H, Sigma[0], 0.1), ref[0], 1e-13)


# --------------------------------------------------------------------------- obstacle activation
def _reference_t_c(p_A, v_A, p_o, v_o, R):
    """Smallest t >= 0 with |p_o + v_o t - p_A - v_A t| = R (0 if overlapping, inf if none)."""
    dp, dv = p_o - p_A, v_A - v_o
    if dp @ dp <= R * R:
        return 0.0
    a, b, c = dv @ dv, -2.0 * dp @ dv, dp @ dp - R * R
    disc = b * b - 4 * a * c
    if a < 1e-18 or disc < 0 or dp @ dv <= 0:
        return math.inf
    return (-b - math.sqrt(disc)) / (2 * a)


def test_activate_obstacles_equals_the_per_obstacle_loop():
    rng = np.random.default_rng(8)
    x_hat = np.array([1.0, 2.0, 0.7, 1.5, 0.2, 0.05])
    psi, u, v = x_hat[2:5]
    v_A = np.array([u * math.cos(psi) - v * math.sin(psi), u * math.sin(psi) + v * math.cos(psi)])
    unit = v_A / np.linalg.norm(v_A)
    obstacles = [Obstacle("overlap", x_hat[:2] + 0.5 * unit, radius=1.0)]
    for i, dist in enumerate((5.0, 15.0, 25.0, 40.0)):  # ahead, closing: hit sooner or later
        lateral = rng.normal() * np.array([-unit[1], unit[0]])
        obstacles.append(Obstacle(f"ahead{i}", x_hat[:2] + dist * unit + lateral,
                                  -rng.uniform(0.0, 1.0) * unit, radius=rng.uniform(0.5, 2.0),
                                  rho=rng.uniform(0.0, 1.0), epoch=3.0))
    for i in range(8):  # anywhere, anyhow: mostly misses
        obstacles.append(Obstacle(f"o{i}", rng.normal(size=2) * 20.0, rng.normal(size=2),
                                  radius=rng.uniform(0.5, 3.0), rho=rng.uniform(0.0, 1.0),
                                  epoch=rng.uniform(-2.0, 2.0)))
    r_A, t, tau = 1.2, 3.0, 12.0
    act = stages.activate_obstacles(x_hat, obstacles, r_A, t, "penalty", tau=tau)
    for o, ob in enumerate(obstacles):
        p_o = np.asarray(ob.position) + (t - ob.epoch) * np.asarray(ob.velocity)
        t_ref = _reference_t_c(x_hat[:2], v_A, p_o, np.asarray(ob.velocity),
                               r_A + ob.rho + ob.radius)
        if math.isinf(t_ref):
            assert math.isinf(act.t_c[o])
            _close(act.p_avoid[o], p_o, 1e-14)
        else:
            assert act.t_c[o] == pytest.approx(t_ref, rel=1e-9, abs=1e-12)
            _close(act.p_avoid[o], p_o + t_ref * np.asarray(ob.velocity), 1e-9)
        assert act.active[o] == (t_ref <= tau)
    assert 0 < act.active.sum() < len(obstacles)  # the draw exercises both outcomes
    assert np.isinf(act.t_c).any() and (act.t_c == 0.0).any()


# --------------------------------------------------------------------------- deferred writes
def _parameter_values(sub) -> dict:
    out = {}
    for name, par in sub.par.items():
        pars = par if isinstance(par, list) else [par]
        out[name] = [None if q.value is None else np.array(q.value, float) for q in pars]
    return out


def test_deferred_writes_give_the_same_parameters_as_immediate_ones():
    from pmpc_edu.mpc.subproblem import Subproblem

    rng = np.random.default_rng(9)
    N = 4
    Q, R, P_f = rng.uniform(1.0, 2.0, 6), rng.uniform(1.0, 2.0, 4), _psd(rng, 10)
    H = np.array([[0.0, 1.0, 0.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0, 0.0, 0.0]])
    subs = [Subproblem.build(N, Q, R, P_f, H_state=H, n_obs=2) for _ in range(2)]
    for _ in range(2):  # the second round moves the nominal of the first
        X_bar, U_bar = rng.normal(size=(N + 1, 6)), rng.normal(size=(N, 4))
        lin = stages.Linearisation(X_bar, U_bar, rng.normal(size=(N, 6, 6)),
                                   rng.normal(size=(N, 6, 4)), rng.normal(size=(N, 6)))
        ref = stages.Reference(rng.normal(size=(N + 1, 6)), rng.normal(size=10))
        bounds = stages.Bounds(np.zeros((N, 4)), np.zeros((N, 2)), rng.uniform(5, 9, (N, 4)),
                               rng.uniform(1, 2, (N, 2)), False)
        terms = stages.ObstacleTerms(*rng.normal(size=(3, 2, N)), (), ())
        x0, F_prev, centre = rng.normal(size=6), rng.normal(size=4), rng.normal(size=(N, 4))
        immediate, deferred = subs
        immediate.write_initial(x0, F_prev)
        immediate.write_reference(ref)
        immediate.write_dynamics(lin)
        immediate.write_bounds(bounds)
        immediate.write_obstacles(terms)
        with deferred.deferred():
            deferred.write_initial(x0, F_prev)
            deferred.write_reference(ref)
        with deferred.deferred():
            deferred.write_dynamics(lin)
            with deferred.deferred():  # nested: refreshed once, at the outer end
                deferred.write_bounds(bounds)
            deferred.write_obstacles(terms)
        for sub in subs:
            sub.write_trust_region(centre, 0.5)
        a, b = (_parameter_values(s) for s in subs)
        assert a.keys() == b.keys()
        for name in a:
            for va, vb in zip(a[name], b[name], strict=True):
                assert (va is None) == (vb is None), name
                if va is not None:
                    np.testing.assert_array_equal(va, vb, err_msg=name)


# --------------------------------------------------------------------------- parameter vector
def test_parameter_vector_equals_cvxpys_flattening():
    import cvxpy as cp
    from cvxpy.cvxcore.python import canonInterface

    from pmpc_edu.mpc.fastpath import ClarabelFastPath

    rng = np.random.default_rng(10)
    x = cp.Variable(3)
    M, b, w = cp.Parameter((2, 3)), cp.Parameter(2), cp.Parameter(nonneg=True)
    S = cp.Parameter((3, 3))
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x) + cp.sum(S @ x) + w * cp.sum(x)),
                      [M @ x <= b])
    for _ in range(3):  # the values change between calls: nothing stale, nothing shared
        M.value, b.value, w.value = rng.normal(size=(2, 3)), rng.normal(size=2), rng.uniform()
        S.value = rng.normal(size=(3, 3))
        fast = getattr(prob, "_fast", None) or ClarabelFastPath(prob)
        prob._fast = fast
        got = fast.parameter_vector()
        pp = prob._cache.param_prog
        want = canonInterface.get_parameter_vector(
            pp.total_param_size, pp.param_id_to_col, pp.param_id_to_size,
            lambda i, pp=pp: np.asarray(pp.id_to_param[i].value, float))
        np.testing.assert_array_equal(got, want)
        got[:] = -1.0  # a copy: the next call is unaffected
    b.value = None
    with pytest.raises(ValueError, match="has no value"):
        fast.parameter_vector()


def _block_tridiagonal(D, E):
    n, b = D.shape[0], D.shape[1]
    M = np.zeros((n * b, n * b))
    for k in range(n):
        M[k * b:(k + 1) * b, k * b:(k + 1) * b] = D[k]
        if k < n - 1:
            M[(k + 1) * b:(k + 2) * b, k * b:(k + 1) * b] = E[k]
            M[k * b:(k + 1) * b, (k + 1) * b:(k + 2) * b] = E[k].T
    return M


@pytest.mark.parametrize("seed", [0, 1])
def test_block_cholesky_factors_the_assembled_matrix(seed):
    from pmpc_edu.mpc.stages import _block_cholesky

    rng = np.random.default_rng(seed)
    n, b = 9, 10
    G = rng.normal(size=(n * b, n * b))
    band = np.abs(np.subtract.outer(np.arange(n * b) // b, np.arange(n * b) // b)) <= 1
    M = np.where(band, G @ G.T / (n * b), 0.0)  # block tridiagonal, symmetric
    M += (abs(np.linalg.eigvalsh(M).min()) + 0.1) * np.eye(n * b)  # and positive definite
    D = np.array([M[k * b:(k + 1) * b, k * b:(k + 1) * b] for k in range(n)])
    E = np.array([M[(k + 1) * b:(k + 2) * b, k * b:(k + 1) * b] for k in range(n - 1)])
    L_d, L_o = _block_cholesky(D, E)
    L = np.tril(_block_tridiagonal(L_d, L_o))  # lower block-bidiagonal factor
    np.testing.assert_allclose(L @ L.T, M, atol=1e-12 * np.abs(M).max())
    np.testing.assert_allclose(L, np.linalg.cholesky(M), atol=1e-10)
    D_bad = D.copy()
    D_bad[n // 2] -= 50.0 * np.eye(b)  # not positive definite any more
    assert _block_cholesky(D_bad, E) == (None, None)
