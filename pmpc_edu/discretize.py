r"""Discretisation of the USV model (:eq:`eq-rk4-jacobian`, :eq:`eq-du-augmentation`,
:ref:`choice-discretisation`).

* :func:`rk4_step` — one classical Runge-Kutta step of the nonlinear model with the input held,
  the prediction model :math:`f_d` of the controller (:ref:`choice-discretisation`) and the plant
  integrator.
* :func:`rk4_linearise` — the exact Jacobians of that RK4 map (chain rule through its four
  stages), batched over a horizon, and the affine term that makes the linear model exact at the
  linearisation point.
* :func:`euler` and :func:`zoh` — forward-Euler and exact zero-order-hold discretisations of a
  continuous linearisation (for lessons and estimators).
* :func:`augment` — the input-increment (dF) augmentation with state xi = (x, F_prev).

Arrays are batched over leading axes: ``x`` (N, 6), ``F`` (N, 4) give ``A_d`` (N, 6, 6).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .model import (
    disturbance_matrix,
    dynamics,
    slopes_and_jacobian,
    thruster_matrix,
)
from .params import NF, NX, USVParams
from .validation import check_positive

__all__ = ["rk4_step", "rk4_rollout", "rk4_linearise", "rk4_stages", "RK4Stages",
           "rk4_hessian", "euler", "zoh", "affine_term", "augment"]


def rk4_step(x, F, d, p: USVParams, Ts: float, substeps: int = 1) -> np.ndarray:
    r"""Integrate :math:`\dot x = f_c(x, F + d)` over ``Ts`` with ``substeps`` RK4 steps,
    F and d held (:ref:`choice-discretisation`, :ref:`choice-noise`).

    Parameters
    ----------
    x : (..., 6) array
    F, d : (..., 4) arrays (``d`` may be ``None``)
    p : USVParams
    Ts : float
        Step length [s].
    substeps : int
        Number of equal RK4 sub-steps (the plant may use more than one).
    """
    check_positive("Ts", Ts)
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps!r}")
    Fin = np.asarray(F, dtype=float) if d is None else np.asarray(F, float) + np.asarray(d, float)
    h = Ts / substeps
    x = np.asarray(x, dtype=float)
    for _ in range(substeps):
        k1 = dynamics(x, Fin, None, p)
        k2 = dynamics(x + 0.5 * h * k1, Fin, None, p)
        k3 = dynamics(x + 0.5 * h * k2, Fin, None, p)
        k4 = dynamics(x + h * k3, Fin, None, p)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def rk4_rollout(x0, F, p: USVParams, Ts: float) -> np.ndarray:
    """States (N+1, 6) of N consecutive RK4 steps (:func:`rk4_step`, one sub-step) from x0 (6,)
    with the inputs F (N, 4) (the total thrust, disturbance included) held over each step.

    The recursion cannot be vectorised over the horizon; this is the same arithmetic as
    :func:`rk4_step` in scalar floats, without its per-call array handling (the controller
    rolls out its plan at every SQP iteration).
    """
    check_positive("Ts", Ts)
    F = np.asarray(F, dtype=float)
    W, L, m, Izz = p.W_hull, p.L_hull, p.m, p.Izz
    d_u, d_v, d_vr, d_rv, d_r = p.d_u, p.d_v, p.d_vr, p.d_rv, p.d_r
    h, h2, h6 = Ts, 0.5 * Ts, Ts / 6.0
    cos, sin = math.cos, math.sin

    def f(psi, u, v, r, X, Y, Nz):  # the slopes depend on (psi, u, v, r) only
        c, sn = cos(psi), sin(psi)
        return (u * c - v * sn, u * sn + v * c, r, (X + m * v * r - d_u * u) / m,
                (Y - m * u * r - d_v * v - d_vr * r) / m, (Nz - d_rv * v - d_r * r) / Izz)

    px, py, psi, u, v, r = (float(a) for a in np.asarray(x0, dtype=float))
    rows = [(px, py, psi, u, v, r)]
    for F1, F2, F3, F4 in F.tolist():
        tau = (F1 + F2, -(F3 + F4), 0.5 * (W * (F2 - F1) + L * (F4 - F3)))
        a1, b1, c1, d1, e1, g1 = f(psi, u, v, r, *tau)
        a2, b2, c2, d2, e2, g2 = f(psi + h2 * c1, u + h2 * d1, v + h2 * e1, r + h2 * g1, *tau)
        a3, b3, c3, d3, e3, g3 = f(psi + h2 * c2, u + h2 * d2, v + h2 * e2, r + h2 * g2, *tau)
        a4, b4, c4, d4, e4, g4 = f(psi + h * c3, u + h * d3, v + h * e3, r + h * g3, *tau)
        px += h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        py += h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        psi += h6 * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
        u += h6 * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
        v += h6 * (e1 + 2.0 * e2 + 2.0 * e3 + e4)
        r += h6 * (g1 + 2.0 * g2 + 2.0 * g3 + g4)
        rows.append((px, py, psi, u, v, r))
    return np.array(rows)


@dataclass(frozen=True)
class RK4Stages:
    r"""The four stages of RK4 steps, batched (what :func:`rk4_linearise` computes and
    :func:`rk4_hessian` reuses at the same points).

    With :math:`z = (x, F)`, stage j (j = 1..4, :math:`c = (0, \tfrac12, \tfrac12, 1)`) is
    evaluated at :math:`y_j = x + c_jh\,k_{j-1}` (:math:`y_1 = x`).

    Attributes
    ----------
    y : (4, ..., 6) array
        Stage points :math:`y_j`.
    k : (4, ..., 6) array
        Slopes :math:`k_j = f_c(y_j, F)`.
    A : (4, ..., 6, 6) array
        State Jacobians :math:`A(y_j) = \partial f_c/\partial x` at the stage points.
    Y : (4, ..., 6, 10) array
        :math:`Y_j = \partial y_j/\partial z`.
    dk : (4, ..., 6, 10) array
        :math:`\partial k_j/\partial z = A(y_j)Y_j + [0\ B_c]`.
    F : (..., 4) array
        The total thrust held over the steps (with ``y[0]``, the points the stages are of).
    """

    y: np.ndarray
    k: np.ndarray
    A: np.ndarray
    Y: np.ndarray
    dk: np.ndarray
    F: np.ndarray


#: The RK4 nodes c_j and weights w_j (of k1 + 2 k2 + 2 k3 + k4).
_NODES, _WEIGHTS = (0.0, 0.5, 0.5, 1.0), (1.0, 2.0, 2.0, 1.0)


def _stage_pass(x, F, p: USVParams, Ts: float, keep: bool):
    """The four RK4 stages (:func:`rk4_stages`): the weighted sums of the slopes and of their
    z-derivatives, and the stages themselves when ``keep``."""
    check_positive("Ts", Ts)
    x = np.asarray(x, dtype=float)
    F = np.asarray(F, dtype=float)
    h = Ts
    E = np.zeros(x.shape[:-1] + (NX, NX + NF))
    E[..., :, :NX] = np.eye(NX)
    tau = F @ thruster_matrix(p).T  # F is held over the step: one map for the four stages
    B_c = disturbance_matrix(p)
    stages = None
    if keep:
        nz = NX + NF
        stages = RK4Stages(*(np.empty((4,) + x.shape[:-1] + tail) for tail in
                             ((NX,), (NX,), (NX, NX), (NX, nz), (NX, nz))), F.copy())
    y, Y, k, dk = x, E, None, None
    for j, (cj, wj) in enumerate(zip(_NODES, _WEIGHTS, strict=True)):
        if k is not None:  # y_j = x + c_j h k_{j-1}
            y = x + cj * h * k
            Y = E + cj * h * dk
        k, A = slopes_and_jacobian(y, tau, p)  # one pass: f_c(y_j) and A(y_j)
        dk = A @ Y
        dk[..., :, NX:] += B_c
        if stages is not None:
            stages.y[j], stages.k[j], stages.A[j], stages.Y[j], stages.dk[j] = y, k, A, Y, dk
        if j == 0:
            sum_k, sum_dk = k, dk
        else:
            sum_k, sum_dk = sum_k + wj * k, sum_dk + wj * dk
    return x, sum_k, sum_dk, stages


def rk4_stages(x, F, p: USVParams, Ts: float) -> RK4Stages:
    r"""The stages of the RK4 steps from x (..., 6) with the total thrust F (..., 4) held, and
    their derivatives in z = (x, F) by the chain rule (:func:`rk4_linearise`).

    :math:`Y_1 = [I\ 0]`, :math:`Y_j = [I\ 0] + c_jh\,\partial k_{j-1}/\partial z`,
    :math:`\partial k_j/\partial z = A(y_j)Y_j + [0\ B_c]` (the model is affine in F with
    :math:`B_c` = :func:`~pmpc_edu.model.disturbance_matrix`).
    """
    return _stage_pass(x, F, p, Ts, keep=True)[3]


def rk4_linearise(x, F, p: USVParams, Ts: float, *, stages: bool = False):
    r"""One RK4 step and its exact Jacobians, batched (:ref:`choice-discretisation`).

    With :math:`k_1 = f(x, F)`, :math:`k_2 = f(x + \tfrac h2 k_1, F)`,
    :math:`k_3 = f(x + \tfrac h2 k_2, F)`, :math:`k_4 = f(x + h k_3, F)` and
    :math:`x^+ = x + \tfrac h6(k_1 + 2k_2 + 2k_3 + k_4)`, the chain rule gives
    :math:`\partial k_{j}/\partial x = A(x_j)(I + c_j h\,\partial k_{j-1}/\partial x)` and
    :math:`\partial k_{j}/\partial F = A(x_j)\,c_j h\,\partial k_{j-1}/\partial F + B`
    (:func:`rk4_stages`).

    Parameters
    ----------
    x : (N, 6) array
        Linearisation states.
    F : (N, 4) array
        Total thrust input at each state (commanded thrust plus the disturbance estimate).
    p : USVParams
    Ts : float
    stages : bool
        Also return the :class:`RK4Stages` (for :func:`rk4_hessian` at the same points).

    Returns
    -------
    x_next : (N, 6) array
        RK4 map f_d(x, F).
    A_d : (N, 6, 6) array
        df_d/dx.
    B_d : (N, 6, 4) array
        df_d/dF.
    rk4 : RK4Stages
        Only with ``stages=True``.
    """
    x, sum_k, sum_dk, st = _stage_pass(x, F, p, Ts, keep=stages)
    h6 = Ts / 6.0
    J = h6 * sum_dk  # d x+/dz - [I 0]
    J[..., :, :NX] += np.eye(NX)
    out = (x + h6 * sum_k, J[..., :, :NX], J[..., :, NX:])
    return (*out, st) if stages else out


def _weighted_hessian(mu, y) -> np.ndarray:
    """Hessian (..., 4, 4) in (psi, u, v, r), the only states f_c is nonlinear in, of
    mu' f_c(y, F) (the model is affine in F, so this is the whole second derivative): only
    the heading in the kinematics and the Coriolis products v r, u r are nonlinear."""
    psi, u, v = y[..., 2], y[..., 3], y[..., 4]
    c, s = np.cos(psi), np.sin(psi)
    M = np.zeros(y.shape[:-1] + (4, 4))  # rows and columns: psi, u, v, r
    M[..., 0, 0] = mu[..., 0] * (-u * c + v * s) + mu[..., 1] * (-u * s - v * c)
    M[..., 0, 1] = M[..., 1, 0] = -mu[..., 0] * s + mu[..., 1] * c
    M[..., 0, 2] = M[..., 2, 0] = -mu[..., 0] * c - mu[..., 1] * s
    M[..., 2, 3] = M[..., 3, 2] = mu[..., 3]
    M[..., 1, 3] = M[..., 3, 1] = -mu[..., 4]
    return M


def rk4_hessian(x, F, lam, p: USVParams, Ts: float, stages: RK4Stages | None = None):
    r"""Second derivative of :math:`\lambda^T f_d(x, F)` in :math:`z = (x, F)`, batched
    (the curvature term of the Lagrangian of the dynamics constraints).

    With the RK4 stages of :func:`rk4_linearise`, :math:`y_j` the stage points and
    :math:`Y_j = \partial y_j/\partial z`, the adjoints of the stage slopes
    :math:`\mu_4 = \tfrac h6\lambda`, :math:`\mu_3 = \tfrac{2h}6\lambda + hA_4^T\mu_4`,
    :math:`\mu_2 = \tfrac{2h}6\lambda + \tfrac h2A_3^T\mu_3`,
    :math:`\mu_1 = \tfrac h6\lambda + \tfrac h2A_2^T\mu_2` give
    :math:`\nabla^2_z(\lambda^Tf_d) = \sum_j Y_j^T\,\nabla^2_y(\mu_j^Tf_c)(y_j)\,Y_j`
    (the stages are affine in the slopes, and :math:`f_c` is affine in F).

    Parameters
    ----------
    x : (N, 6) array
    F : (N, 4) array
        Total thrust input (commanded plus the disturbance estimate).
    lam : (N, 6) array
        Weights of the N maps.
    p : USVParams
    Ts : float
    stages : RK4Stages or None
        The stages at (x, F) when already computed (``rk4_linearise(x, F, p, Ts,
        stages=True)``); None computes them. Stages of other points are a ValueError.

    Returns
    -------
    (N, 10, 10) array, symmetric.
    """
    check_positive("Ts", Ts)
    lam = np.asarray(lam, dtype=float)
    if stages is None:
        st = rk4_stages(x, F, p, Ts)
    elif np.array_equal(stages.y[0], x) and np.array_equal(stages.F, F):
        st = stages
    else:
        raise ValueError("stages: computed at other points than (x, F)")
    h = Ts
    mu = np.empty(st.y.shape)
    mu[3] = (h / 6.0) * lam
    mu[2] = (2 * h / 6.0) * lam + h * np.einsum("...ji,...j->...i", st.A[3], mu[3])
    mu[1] = (2 * h / 6.0) * lam + 0.5 * h * np.einsum("...ji,...j->...i", st.A[2], mu[2])
    mu[0] = (h / 6.0) * lam + 0.5 * h * np.einsum("...ji,...j->...i", st.A[1], mu[1])
    M = _weighted_hessian(mu, st.y)  # (4, ..., 4, 4), all stages at once
    Ys = st.Y[..., 2:, :]  # the rows of (psi, u, v, r)
    H = np.sum(np.swapaxes(Ys, -1, -2) @ M @ Ys, axis=0)
    return 0.5 * (H + np.swapaxes(H, -1, -2))


def affine_term(x_next, A_d, B_d, x_bar, F_bar) -> np.ndarray:
    r"""Affine term :math:`c = f_d(\bar x, \bar F) - A_d\bar x - B_d\bar F` (..., 6), so that
    :math:`x_{k+1} \approx A_d x_k + B_d F_k + c_k` is exact at the linearisation point."""
    x_bar, F_bar = np.asarray(x_bar, float), np.asarray(F_bar, float)
    return (np.asarray(x_next) - (A_d @ x_bar[..., None])[..., 0]
            - (B_d @ F_bar[..., None])[..., 0])


def euler(A, B, Ts: float):
    r"""Forward Euler: :math:`A_d = I + T_s A`, :math:`B_d = T_s B` (:eq:`eq-rk4-jacobian`)."""
    check_positive("Ts", Ts)
    A = np.asarray(A, dtype=float)
    return np.eye(A.shape[-1]) + Ts * A, Ts * np.asarray(B, dtype=float)


def zoh(A, B, Ts: float):
    r"""Exact zero-order hold via the matrix exponential of the augmented matrix:

    .. math::

        \exp\left(T_s\begin{bmatrix}A & B\\ 0 & 0\end{bmatrix}\right)
        = \begin{bmatrix}A_d & B_d\\ 0 & I\end{bmatrix}.

    Batched over leading axes of ``A`` (..., n, n) and ``B`` (..., n, m).
    """
    check_positive("Ts", Ts)
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, mm = A.shape[-1], B.shape[-1]
    batch = np.broadcast_shapes(A.shape[:-2], B.shape[:-2])
    M = np.zeros(batch + (n + mm, n + mm))
    M[..., :n, :n] = A
    M[..., :n, n:] = B
    E = scipy.linalg.expm(Ts * M)
    return E[..., :n, :n], E[..., :n, n:]


def augment(A_d, B_d):
    r"""Input-increment augmentation (:eq:`eq-du-augmentation`, :ref:`choice-du-augmentation`): xi =
    (x, F_prev), input dF,

    .. math::

        A^{aug} = \begin{bmatrix}A_d & B_d\\ 0 & I\end{bmatrix},\qquad
        B^{aug} = \begin{bmatrix}B_d\\ I\end{bmatrix}.

    Returns arrays of shape (..., 10, 10) and (..., 10, 4).
    """
    A_d = np.asarray(A_d, dtype=float)
    B_d = np.asarray(B_d, dtype=float)
    n, mm = A_d.shape[-1], B_d.shape[-1]
    batch = A_d.shape[:-2]
    A_aug = np.zeros(batch + (n + mm, n + mm))
    A_aug[..., :n, :n] = A_d
    A_aug[..., :n, n:] = B_d
    A_aug[..., n:, n:] = np.eye(mm)
    B_aug = np.zeros(batch + (n + mm, mm))
    B_aug[..., :n, :] = B_d
    B_aug[..., n:, :] = np.eye(mm)
    return A_aug, B_aug
