r"""Compiled versions of the step's three hot recursions (optional: ``pip install
pmpc-edu[fast]``, which installs numba).

The numpy implementations are the reference and the ones the lessons read:
:func:`pmpc_edu.discretize.rk4_rollout` (:eq:`eq-rk4`), :func:`pmpc_edu.discretize.rk4_linearise`
(:eq:`eq-rk4-jacobian`) and :func:`pmpc_edu.covariance.augmented_propagation`
(:eq:`eq-ancillary-riccati`, :eq:`eq-covariance-recursion`, :eq:`eq-thrust-covariance`). Each
function here computes the same numbers by the same formulas (equal to rounding; the tests
compare them), written as loops over the horizon and the small matrices, which numba compiles
to machine code. A control step spends most of its time outside the QP solver in these three
(a few hundred small numpy calls per step, each a microsecond of call overhead on a 10 x 10
matrix); compiled, they cost a few microseconds each (``benchmarks/outside_solver.py
--kernels numba``).

They are selected per controller, ``SQPController(..., kernels="numba")``
(:func:`kernel_set`). numba compiles them on their first use and keeps the machine code in its
cache (``cache=True``): the first use after installing takes a few seconds, later processes
load it (a few tenths of a second, with numba's own import).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import covariance, discretize
from .model import disturbance_matrix, thruster_matrix
from .params import USVParams
from .validation import check_positive

try:
    import numba
except ImportError:  # the optional extra is not installed
    numba = None

__all__ = ["KERNELS", "Kernels", "NUMPY", "kernel_set", "available", "rollout", "linearise",
           "augmented_propagation"]

#: The kernel sets a controller can use (:func:`kernel_set`).
KERNELS = ("numpy", "numba")


def available() -> bool:
    """Whether numba is installed (the ``fast`` extra)."""
    return numba is not None


@dataclass(frozen=True)
class Kernels:
    """The three hot recursions of a control step, as one set.

    Attributes
    ----------
    name : str
        ``"numpy"`` or ``"numba"``.
    rollout : callable
        ``(x0, F, p, Ts) -> X (N+1, 6)``, as :func:`pmpc_edu.discretize.rk4_rollout`.
    linearise : callable
        ``(x, F, p, Ts) -> (x_next, A_d, B_d)``, as :func:`pmpc_edu.discretize.rk4_linearise`.
    augmented_propagation : callable
        As :func:`pmpc_edu.covariance.augmented_propagation`.
    """

    name: str
    rollout: Callable
    linearise: Callable
    augmented_propagation: Callable


def kernel_set(name: str = "numpy") -> Kernels:
    """The kernels named ``name`` (one of :data:`KERNELS`): ``"numpy"``, the reference
    implementations, or ``"numba"``, this module's compiled ones (needs numba: ``pip install
    pmpc-edu[fast]``)."""
    if name == "numpy":
        return NUMPY
    if name == "numba":
        if numba is None:
            raise ValueError("kernels='numba' needs numba (pip install 'pmpc-edu[fast]'); "
                             "kernels='numpy' needs nothing more")
        return Kernels("numba", rollout, linearise, augmented_propagation)
    raise ValueError(f"kernels must be one of {KERNELS}, got {name!r}")


def _jit(fn):
    return numba.njit(cache=True, nogil=True)(fn) if numba is not None else fn


@functools.lru_cache(maxsize=64)
def _constants(p: USVParams):
    """The model's constants as the kernels take them: (m, Izz, d_u, d_v, d_vr, d_rv, d_r),
    the thruster map T (3, 4) and B_c (6, 4), read-only."""
    c = np.array([p.m, p.Izz, p.d_u, p.d_v, p.d_vr, p.d_rv, p.d_r], float)
    T = np.ascontiguousarray(thruster_matrix(p))
    B_c = np.ascontiguousarray(disturbance_matrix(p))
    for a in (c, T, B_c):
        a.setflags(write=False)
    return c, T, B_c


# ---------------------------------------------------------------------- the model
@_jit
def _slopes(y, tau, c, k):
    """f_c(y, tau) into k (6,) (:eq:`eq-kinetics`, the numbers of
    :func:`pmpc_edu.model.slopes_and_jacobian`)."""
    m, Izz, d_u, d_v, d_vr, d_rv, d_r = c[0], c[1], c[2], c[3], c[4], c[5], c[6]
    psi, u, v, r = y[2], y[3], y[4], y[5]
    cs, sn = np.cos(psi), np.sin(psi)
    us, vc = u * sn, v * cs
    k[0] = u * cs - v * sn
    k[1] = us + vc
    k[2] = r
    k[3] = (tau[0] + m * v * r - d_u * u) / m
    k[4] = (tau[1] - m * u * r - d_v * v - d_vr * r) / m
    k[5] = (tau[2] - d_rv * v - d_r * r) / Izz


@_jit
def _jacobian(y, k, c, A):
    """A = df_c/dx (6, 6) at y (k = f_c(y): its first row is A[1, 2])."""
    m, Izz, d_u, d_v, d_vr, d_rv, d_r = c[0], c[1], c[2], c[3], c[4], c[5], c[6]
    psi, u, v, r = y[2], y[3], y[4], y[5]
    cs, sn = np.cos(psi), np.sin(psi)
    A[:, :] = 0.0
    A[0, 2] = -u * sn - v * cs
    A[0, 3] = cs
    A[0, 4] = -sn
    A[1, 2] = k[0]
    A[1, 3] = sn
    A[1, 4] = cs
    A[2, 5] = 1.0
    A[3, 3] = -d_u / m
    A[3, 4] = r
    A[3, 5] = v
    A[4, 3] = -r
    A[4, 4] = -d_v / m
    A[4, 5] = -u - d_vr / m
    A[5, 4] = -d_rv / Izz
    A[5, 5] = -d_r / Izz


# ---------------------------------------------------------------------- RK4
@_jit
def _rollout(x0, tau, c, h):
    N = tau.shape[0]
    X = np.empty((N + 1, 6))
    X[0] = x0
    k1, k2, k3, k4, y = np.empty(6), np.empty(6), np.empty(6), np.empty(6), np.empty(6)
    for i in range(N):
        x = X[i]
        t = tau[i]
        _slopes(x, t, c, k1)
        for j in range(6):
            y[j] = x[j] + 0.5 * h * k1[j]
        _slopes(y, t, c, k2)
        for j in range(6):
            y[j] = x[j] + 0.5 * h * k2[j]
        _slopes(y, t, c, k3)
        for j in range(6):
            y[j] = x[j] + h * k3[j]
        _slopes(y, t, c, k4)
        for j in range(6):
            X[i + 1, j] = x[j] + (h / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    return X


@_jit
def _linearise(x, tau, B_c, c, h):
    N = x.shape[0]
    nz = 10
    x_next = np.empty((N, 6))
    Ad = np.empty((N, 6, 6))
    Bd = np.empty((N, 6, 4))
    nodes = (0.0, 0.5, 0.5, 1.0)
    weights = (1.0, 2.0, 2.0, 1.0)
    y, k = np.empty(6), np.empty(6)
    A = np.empty((6, 6))
    Y, dk = np.empty((6, nz)), np.empty((6, nz))
    sk, sdk = np.empty(6), np.empty((6, nz))
    for i in range(N):
        sk[:] = 0.0
        sdk[:, :] = 0.0
        for s in range(4):
            cj, wj = nodes[s], weights[s]
            # y_j = x + c_j h k_{j-1}, Y_j = [I 0] + c_j h dk_{j-1}
            for a in range(6):
                y[a] = x[i, a] + cj * h * k[a] if s > 0 else x[i, a]
                for b in range(nz):
                    e = 1.0 if a == b else 0.0
                    Y[a, b] = e + cj * h * dk[a, b] if s > 0 else e
            _slopes(y, tau[i], c, k)
            _jacobian(y, k, c, A)
            for a in range(6):  # dk_j = A(y_j) Y_j + [0 B_c]
                for b in range(nz):
                    acc = B_c[a, b - 6] if b >= 6 else 0.0
                    for q in range(6):
                        acc += A[a, q] * Y[q, b]
                    dk[a, b] = acc
            for a in range(6):
                sk[a] += wj * k[a]
                for b in range(nz):
                    sdk[a, b] += wj * dk[a, b]
        h6 = h / 6.0
        for a in range(6):
            x_next[i, a] = x[i, a] + h6 * sk[a]
            for b in range(6):
                Ad[i, a, b] = h6 * sdk[a, b] + (1.0 if a == b else 0.0)
            for b in range(4):
                Bd[i, a, b] = h6 * sdk[a, 6 + b]
    return x_next, Ad, Bd


def rollout(x0, F, p: USVParams, Ts: float) -> np.ndarray:
    """:func:`pmpc_edu.discretize.rk4_rollout`, compiled: states (N+1, 6) of N RK4 steps from
    x0 (6,) with the total thrust F (N, 4) held over each."""
    Ts = check_positive("Ts", Ts)
    c, T, _ = _constants(p)
    tau = np.asarray(F, float) @ T.T
    return _rollout(np.asarray(x0, float), tau, c, Ts)


def linearise(x, F, p: USVParams, Ts: float):
    """:func:`pmpc_edu.discretize.rk4_linearise` (``stages=False``), compiled: the RK4 map
    x_next (N, 6) and its Jacobians A_d (N, 6, 6), B_d (N, 6, 4) at x (N, 6), F (N, 4) (a
    batch: one leading axis, where numpy's takes any)."""
    Ts = check_positive("Ts", Ts)
    c, T, B_c = _constants(p)
    x = np.ascontiguousarray(x, dtype=float)
    tau = np.asarray(F, float) @ T.T
    return _linearise(x, tau, B_c, c, Ts)


# ---------------------------------------------------------------------- covariance
@_jit
def _cholesky_solve(G, b, out):
    """out = G^{-1} b for a small symmetric positive definite G (m, m), b (m, n)."""
    m = G.shape[0]
    L = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1):
            acc = G[i, j]
            for q in range(j):
                acc -= L[i, q] * L[j, q]
            if i == j:
                if acc <= 0.0:
                    raise np.linalg.LinAlgError("R + B'PB is not positive definite")
                L[i, i] = np.sqrt(acc)
            else:
                L[i, j] = acc / L[j, j]
    n = b.shape[1]
    for col in range(n):
        for i in range(m):  # L z = b
            acc = b[i, col]
            for q in range(i):
                acc -= L[i, q] * out[q, col]
            out[i, col] = acc / L[i, i]
        for i in range(m - 1, -1, -1):  # L' x = z
            acc = out[i, col]
            for q in range(i + 1, m):
                acc -= L[q, i] * out[q, col]
            out[i, col] = acc / L[i, i]


@_jit
def _mm(X, Y, out, trans_x=False, trans_y=False, accumulate=False):
    """out (+)= op(X) @ op(Y) for small matrices (op: transpose when asked), row by row with
    the contiguous axis innermost."""
    n = X.shape[1] if trans_x else X.shape[0]
    inner = X.shape[0] if trans_x else X.shape[1]
    cols = Y.shape[0] if trans_y else Y.shape[1]
    if not accumulate:
        out[:, :] = 0.0
    for i in range(n):
        for q in range(inner):
            a = X[q, i] if trans_x else X[i, q]
            if trans_y:
                for j in range(cols):
                    out[i, j] += a * Y[j, q]
            else:
                for j in range(cols):
                    out[i, j] += a * Y[q, j]


@_jit
def _symmetrise(S):
    n = S.shape[0]
    for i in range(n):
        for j in range(i):
            s = 0.5 * (S[i, j] + S[j, i])
            S[i, j] = s
            S[j, i] = s


@_jit
def _augmented_propagation(A_d, B_d, P_hat, Q_xi, R, P_f, W_d):
    N, nx, m = B_d.shape
    n = nx + m
    # Backward Riccati recursion (eq-ancillary-riccati) on the augmented model
    # A = [[A_d, B_d], [0, I]], B = [B_d; I] (eq-du-augmentation), by blocks of P:
    # [A B]' P [A B] = [[S, S[:, F]], [S[F, :], S_FF]] with S = A' P A (10 x 10),
    # S_xx = A_d' P11 A_d, S_xF = A_d' M, S_FF = B_d' M + P21 B_d + P22, M = P11 B_d + P12.
    K = np.empty((N, m, n))
    P = np.ascontiguousarray(P_f).copy()
    PA, M, N2 = np.empty((nx, nx)), np.empty((nx, m)), np.empty((m, m))
    S = np.empty((n, n))
    G_uu, X = np.empty((m, m)), np.empty((m, n))
    for k in range(N - 1, -1, -1):
        A, B = A_d[k], B_d[k]
        P11, P12, P22 = P[:nx, :nx], P[:nx, nx:], P[nx:, nx:]
        _mm(P11, A, PA)
        _mm(P11, B, M)
        M += P12
        _mm(P12, B, N2, trans_x=True)
        N2 += P22
        _mm(A, PA, S[:nx, :nx], trans_x=True)
        _mm(A, M, S[:nx, nx:], trans_x=True)
        S[nx:, :nx] = S[:nx, nx:].T
        _mm(B, M, S[nx:, nx:], trans_x=True)
        S[nx:, nx:] += N2
        G_uu[:, :] = S[nx:, nx:] + R
        _cholesky_solve(G_uu, S[nx:, :], X)  # -K_k = G_uu^{-1} G_ux, G_ux = S[F, :]
        K[k] = -X
        # P_k = S + Q_xi - G_xu G_uu^{-1} G_ux
        P[:, :] = S + Q_xi
        for i in range(n):
            for q in range(m):
                a = S[nx + q, i]
                for j in range(n):
                    P[i, j] -= a * X[q, j]
        _symmetrise(P)
    # Covariance recursion (eq-covariance-recursion) from blkdiag(P_hat, 0), B^d = [B_d; 0];
    # thrust covariance (eq-thrust-covariance) with C = E_F + K; J_v (eq-ocp).
    Sigma = np.zeros((N + 1, n, n))
    Sigma[0, :nx, :nx] = P_hat
    Sigma_u = np.empty((N, m, m))
    Phi, PS, BW = np.empty((n, n)), np.empty((n, n)), np.empty((nx, m))
    C, CS, KSK = np.empty((m, n)), np.empty((m, n)), np.empty((m, m))
    J_v = 0.0
    for k in range(N):
        Sk = Sigma[k]
        # the thrust's map C = E_F + K_k; Phi = A + B K = [[A_d, 0], [0, 0]] + [B_d; I] C
        C[:, :] = K[k]
        for i in range(m):
            C[i, nx + i] += 1.0
        Phi[:nx, :nx] = A_d[k]
        Phi[:nx, nx:] = 0.0
        _mm(B_d[k], C, Phi[:nx, :], accumulate=True)
        Phi[nx:, :] = C
        _mm(Phi, Sk, PS)
        _mm(PS, Phi, Sigma[k + 1], trans_y=True)
        _mm(B_d[k], W_d, BW)
        _mm(BW, B_d[k], Sigma[k + 1, :nx, :nx], trans_y=True, accumulate=True)
        _symmetrise(Sigma[k + 1])
        _mm(C, Sk, CS)
        _mm(CS, C, Sigma_u[k], trans_y=True)
        _symmetrise(Sigma_u[k])
        _mm(K[k], Sk, CS)
        _mm(CS, K[k], KSK, trans_y=True)
        for i in range(n):  # tr(Q_xi Sigma_k) + tr(R K Sigma_k K')
            for j in range(n):
                J_v += Q_xi[j, i] * Sk[i, j]
        for i in range(m):
            for j in range(m):
                J_v += R[j, i] * KSK[i, j]
    for i in range(n):
        for j in range(n):
            J_v += P_f[j, i] * Sigma[N, i, j]
    return K, Sigma, Sigma_u, J_v


def augmented_propagation(A_d, B_d, P_hat, Q_xi, R, P_f, W_d):
    """:func:`pmpc_edu.covariance.augmented_propagation`, compiled (inputs not validated):
    ``K_anc (N, 4, 10), Sigma (N+1, 10, 10), Sigma_u (N, 4, 4), J_v``.

    The weights must be symmetric (as the controller's are, checked at its construction): the
    block form of the Riccati stage reads :math:`P_{21}` as :math:`P_{12}^T`, and the 4 x 4
    system :math:`S_{FF} + R` is solved by Cholesky (``LinAlgError`` unless positive definite,
    which it is for R > 0)."""
    K, Sigma, Sigma_u, J_v = _augmented_propagation(
        *(np.ascontiguousarray(a, dtype=float) for a in (A_d, B_d, P_hat, Q_xi, R, P_f, W_d)))
    return K, Sigma, Sigma_u, float(J_v)



#: numpy's kernels, the reference implementations (``kernel_set("numpy")``).
NUMPY = Kernels("numpy", discretize.rk4_rollout, discretize.rk4_linearise,
                covariance.augmented_propagation)
