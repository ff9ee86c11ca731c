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

__all__ = ["rk4_step", "rk4_rollout", "rk4_linearise", "rk4_hessian", "euler", "zoh",
           "affine_term", "augment"]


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


def rk4_linearise(x, F, p: USVParams, Ts: float):
    r"""One RK4 step and its exact Jacobians, batched (:ref:`choice-discretisation`).

    With :math:`k_1 = f(x, F)`, :math:`k_2 = f(x + \tfrac h2 k_1, F)`,
    :math:`k_3 = f(x + \tfrac h2 k_2, F)`, :math:`k_4 = f(x + h k_3, F)` and
    :math:`x^+ = x + \tfrac h6(k_1 + 2k_2 + 2k_3 + k_4)`, the chain rule gives
    :math:`\partial k_{j}/\partial x = A(x_j)(I + c_j h\,\partial k_{j-1}/\partial x)` and
    :math:`\partial k_{j}/\partial F = A(x_j)\,c_j h\,\partial k_{j-1}/\partial F + B`.

    Parameters
    ----------
    x : (N, 6) array
        Linearisation states.
    F : (N, 4) array
        Total thrust input at each state (commanded thrust plus the disturbance estimate).
    p : USVParams
    Ts : float

    Returns
    -------
    x_next : (N, 6) array
        RK4 map f_d(x, F).
    A_d : (N, 6, 6) array
        df_d/dx.
    B_d : (N, 6, 4) array
        df_d/dF.
    """
    check_positive("Ts", Ts)
    x = np.asarray(x, dtype=float)
    F = np.asarray(F, dtype=float)
    h = Ts
    eye = np.eye(NX)
    tau = F @ thruster_matrix(p).T  # F is held over the step: one map for the four stages
    B_c = np.broadcast_to(disturbance_matrix(p), x.shape[:-1] + (NX, NF))
    k, dk_dx = slopes_and_jacobian(x, tau, p)  # stage 1: dk/dx = A(x), dk/dF = B
    dk_dF = B_c
    sum_k, sum_x, sum_F = k, dk_dx, dk_dF  # k1 + 2 k2 + 2 k3 + k4 and its derivatives
    for cj, wj in ((0.5, 2.0), (0.5, 2.0), (1.0, 1.0)):  # stages 2-4: x_j = x + c_j h k_{j-1}
        k, Aj = slopes_and_jacobian(x + cj * h * k, tau, p)
        dk_dx = Aj @ (eye + cj * h * dk_dx)
        dk_dF = Aj @ (cj * h * dk_dF) + B_c
        sum_k, sum_x, sum_F = sum_k + wj * k, sum_x + wj * dk_dx, sum_F + wj * dk_dF
    return x + (h / 6.0) * sum_k, eye + (h / 6.0) * sum_x, (h / 6.0) * sum_F


def _weighted_hessian(mu, y) -> np.ndarray:
    """Hessian (..., 6, 6) in the state of mu' f_c(y, F) (the model is affine in F, so this
    is the whole second derivative): only the heading in the kinematics and the Coriolis
    products v r, u r are nonlinear."""
    psi, u, v = y[..., 2], y[..., 3], y[..., 4]
    c, s = np.cos(psi), np.sin(psi)
    M = np.zeros(y.shape[:-1] + (NX, NX))
    M[..., 2, 2] = mu[..., 0] * (-u * c + v * s) + mu[..., 1] * (-u * s - v * c)
    M[..., 2, 3] = M[..., 3, 2] = -mu[..., 0] * s + mu[..., 1] * c
    M[..., 2, 4] = M[..., 4, 2] = -mu[..., 0] * c - mu[..., 1] * s
    M[..., 4, 5] = M[..., 5, 4] = mu[..., 3]
    M[..., 3, 5] = M[..., 5, 3] = -mu[..., 4]
    return M


def rk4_hessian(x, F, lam, p: USVParams, Ts: float) -> np.ndarray:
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

    Returns
    -------
    (N, 10, 10) array, symmetric.
    """
    check_positive("Ts", Ts)
    x, F, lam = (np.asarray(a, dtype=float) for a in (x, F, lam))
    h = Ts
    batch = x.shape[:-1]
    eye = np.zeros(batch + (NX, NX + NF))
    eye[..., :, :NX] = np.eye(NX)
    tau = F @ thruster_matrix(p).T  # held over the step, as in rk4_linearise
    B_c = disturbance_matrix(p)
    Y, Aj = [], []
    y, Yj, k, dk = x, eye, None, None
    for cj in (0.0, 0.5, 0.5, 1.0):
        if k is not None:
            y = x + cj * h * k
            Yj = eye + cj * h * dk
        k, A = slopes_and_jacobian(y, tau, p)  # one pass: f_c(y_j) and A(y_j)
        dk = A @ Yj
        dk[..., :, NX:] += B_c
        Y.append(Yj)
        Aj.append((A, y))
    mu = [None] * 4
    mu[3] = (h / 6.0) * lam
    mu[2] = (2 * h / 6.0) * lam + h * np.einsum("...ji,...j->...i", Aj[3][0], mu[3])
    mu[1] = (2 * h / 6.0) * lam + 0.5 * h * np.einsum("...ji,...j->...i", Aj[2][0], mu[2])
    mu[0] = (h / 6.0) * lam + 0.5 * h * np.einsum("...ji,...j->...i", Aj[1][0], mu[1])
    H = np.zeros(batch + (NX + NF, NX + NF))
    for j in range(4):
        M = _weighted_hessian(mu[j], Aj[j][1])
        H += np.swapaxes(Y[j], -1, -2) @ M @ Y[j]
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
