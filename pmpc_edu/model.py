r"""The 3-DOF, four-thruster USV model (:eq:`eq-kinetics`; paper Eqs. (1)-(4), (24)).

State :math:`\mathbf x = (x, y, \psi, u, v, r)` in NED (x north, y east, :math:`\psi` from north,
clockwise positive; body x forward, y starboard), thrusts :math:`F = (F_1, F_2, F_3, F_4)` of the
right, left, front and back thrusters, and a thruster-channel (matched) disturbance :math:`d`:

.. math::

    \dot\eta = J(\psi)\nu, \qquad M\dot\nu + C(\nu)\nu + D\nu = T(F + d).

Every function accepts a single point (``x`` of shape (6,)) or a batch (shape (..., 6), with ``F``
and ``d`` of shape (..., 4)) and broadcasts over the leading axes, so the controller linearises
a whole horizon in one call.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from .params import NF, NX, USVParams

__all__ = [
    "thruster_matrix", "rotation", "inertial_velocity", "dynamics", "jacobians",
    "disturbance_matrix", "slopes_and_jacobian",
]


def thruster_matrix(p: USVParams) -> np.ndarray:
    r"""Map T (3, 4) from thrusts (F1..F4) to body forces and moment (X, Y, N)
    (:ref:`choice-frames-signs`).

    F1 (right) and F2 (left) push forward when positive; F3 (front) and F4
    (back) push to **port** when positive:

    .. math::

        T = \begin{bmatrix} 1 & 1 & 0 & 0\\ 0 & 0 & -1 & -1\\
            -W/2 & W/2 & -L/2 & L/2 \end{bmatrix}.

    With this sign, :math:`T(-7.5\cdot\mathbf 1) = (-15, 15, 0)` N: a push astern and to starboard
    with no yaw moment (:ref:`choice-frames-signs`). T has rank 3; its null space is spanned by (1,
    -1, -W/L, W/L).
    """
    W, L = p.W_hull, p.L_hull
    return np.array(
        [
            [1.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, -1.0],
            [-W / 2.0, W / 2.0, -L / 2.0, L / 2.0],
        ]
    )


def rotation(psi) -> np.ndarray:
    r"""Rotation J(psi) (..., 3, 3) from body velocities to NED rates (paper Eq. (1))."""
    psi = np.asarray(psi, dtype=float)
    c, s = np.cos(psi), np.sin(psi)
    J = np.zeros(psi.shape + (3, 3))
    J[..., 0, 0], J[..., 0, 1] = c, -s
    J[..., 1, 0], J[..., 1, 1] = s, c
    J[..., 2, 2] = 1.0
    return J


def inertial_velocity(x) -> np.ndarray:
    r"""NED velocity (..., 2) of states x (..., 6): the first two rows of :math:`J(\psi)\nu`
    (:eq:`eq-kinematics`)."""
    x = np.asarray(x, dtype=float)
    psi, u, v = x[..., 2], x[..., 3], x[..., 4]
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([u * c - v * s, u * s + v * c], axis=-1)


def disturbance_matrix(p: USVParams) -> np.ndarray:
    r"""Continuous input (and matched disturbance) matrix :math:`B_c = [0_{3\times4};\ M^{-1}T]`
    (6, 4) (:eq:`eq-rk4-jacobian`, :ref:`choice-observer`)."""
    return _disturbance_matrix(p).copy()


@functools.lru_cache(maxsize=64)
def _disturbance_matrix(p: USVParams) -> np.ndarray:
    """:func:`disturbance_matrix`, computed once per (frozen, hashable) parameter set: the
    Jacobians need it four times per RK4 linearisation."""
    B = np.zeros((NX, NF))
    B[3:, :] = np.linalg.solve(p.M, thruster_matrix(p))
    B.setflags(write=False)
    return B


def dynamics(x, F, d=None, p: USVParams | None = None) -> np.ndarray:
    r"""Continuous-time right-hand side dx/dt (..., 6) of paper Eq. (4) (:eq:`eq-kinetics`).

    .. math::

        \dot u &= (X + m v r - d_u u)/m,\\
        \dot v &= (Y - m u r - d_v v - d_{vr} r)/m,\\
        \dot r &= (N - d_{rv} v - d_r r)/I_{zz},

    with :math:`(X, Y, N) = T(F + d)` and :math:`C(\nu)\nu = (-m v r,\ m u r,\ 0)`.

    Parameters
    ----------
    x : (..., 6) array
        State (x, y, psi, u, v, r).
    F : (..., 4) array
        Thrusts [N].
    d : (..., 4) array or None
        Thruster-channel disturbance [N]; ``None`` means zero.
    p : USVParams
        Vehicle parameters.
    """
    if p is None:
        raise ValueError("p (USVParams) is required")
    x = np.asarray(x, dtype=float)
    F = np.asarray(F, dtype=float)
    if x.shape[-1] != NX:
        raise ValueError(f"x must have last dimension {NX}, got shape {x.shape}")
    if F.shape[-1] != NF:
        raise ValueError(f"F must have last dimension {NF}, got shape {F.shape}")
    Fin = F if d is None else F + np.asarray(d, dtype=float)
    if x.ndim == 1 and Fin.ndim == 1:
        return _dynamics_point(x, Fin, p)
    tau = Fin @ thruster_matrix(p).T
    psi, u, v, r = x[..., 2], x[..., 3], x[..., 4], x[..., 5]
    c, s = np.cos(psi), np.sin(psi)
    m, Izz = p.m, p.Izz
    shape = np.broadcast_shapes(x.shape, tau.shape[:-1] + (NX,))
    dx = np.empty(shape)
    dx[..., 0] = u * c - v * s
    dx[..., 1] = u * s + v * c
    dx[..., 2] = r
    dx[..., 3] = (tau[..., 0] + m * v * r - p.d_u * u) / m
    dx[..., 4] = (tau[..., 1] - m * u * r - p.d_v * v - p.d_vr * r) / m
    dx[..., 5] = (tau[..., 2] - p.d_rv * v - p.d_r * r) / Izz
    return dx


def _dynamics_point(x: np.ndarray, F: np.ndarray, p: USVParams) -> np.ndarray:
    """The same right-hand side for one point, in scalar arithmetic (the controller's rollouts
    call it ~10^5 times per run; numpy's per-call overhead dominates at this size)."""
    _, _, psi, u, v, r = x.tolist()
    F1, F2, F3, F4 = F.tolist()
    W, L, m = p.W_hull, p.L_hull, p.m
    X, Y = F1 + F2, -(F3 + F4)
    N = 0.5 * (W * (F2 - F1) + L * (F4 - F3))
    c, s = math.cos(psi), math.sin(psi)
    return np.array([
        u * c - v * s,
        u * s + v * c,
        r,
        (X + m * v * r - p.d_u * u) / m,
        (Y - m * u * r - p.d_v * v - p.d_vr * r) / m,
        (N - p.d_rv * v - p.d_r * r) / p.Izz,
    ])


def jacobians(x, F=None, p: USVParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    r"""Analytic continuous-time Jacobians A = df/dx (..., 6, 6), B = df/dF (..., 6, 4)
    (paper Eq. (24), :eq:`eq-rk4-jacobian`).

    The model is affine in F, so A does not depend on F and B is the constant
    :func:`disturbance_matrix`; ``F`` is accepted for symmetry with :func:`dynamics` and to
    fix the batch shape. Batched: ``x`` of shape (N, 6) gives A of shape (N, 6, 6).
    """
    if p is None:
        raise ValueError("p (USVParams) is required")
    x = np.asarray(x, dtype=float)
    if x.shape[-1] != NX:
        raise ValueError(f"x must have last dimension {NX}, got shape {x.shape}")
    batch = x.shape[:-1]
    if F is not None:
        F = np.asarray(F, dtype=float)
        if F.shape[-1] != NF:
            raise ValueError(f"F must have last dimension {NF}, got shape {F.shape}")
        batch = np.broadcast_shapes(batch, F.shape[:-1])
        x = np.broadcast_to(x, batch + (NX,))
    psi, u, v, r = x[..., 2], x[..., 3], x[..., 4], x[..., 5]
    c, s = np.cos(psi), np.sin(psi)
    m, Izz = p.m, p.Izz
    A = np.zeros(batch + (NX, NX))
    A[..., 0, 2] = -u * s - v * c
    A[..., 0, 3] = c
    A[..., 0, 4] = -s
    A[..., 1, 2] = u * c - v * s
    A[..., 1, 3] = s
    A[..., 1, 4] = c
    A[..., 2, 5] = 1.0
    A[..., 3, 3] = -p.d_u / m
    A[..., 3, 4] = r
    A[..., 3, 5] = v
    A[..., 4, 3] = -r
    A[..., 4, 4] = -p.d_v / m
    A[..., 4, 5] = -u - p.d_vr / m
    A[..., 5, 4] = -p.d_rv / Izz
    A[..., 5, 5] = -p.d_r / Izz
    B = np.broadcast_to(_disturbance_matrix(p), batch + (NX, NF)).copy()
    return A, B


@functools.lru_cache(maxsize=64)
def _constant_jacobian(p: USVParams) -> np.ndarray:
    """The entries of A = df/dx (6, 6) that do not depend on the state (damping, r in the
    heading rate), zeros elsewhere; computed once per parameter set."""
    m, Izz = p.m, p.Izz
    A = np.zeros((NX, NX))
    A[2, 5] = 1.0
    A[3, 3] = -p.d_u / m
    A[4, 4] = -p.d_v / m
    A[5, 4] = -p.d_rv / Izz
    A[5, 5] = -p.d_r / Izz
    A.setflags(write=False)
    return A


def slopes_and_jacobian(x, tau, p: USVParams) -> tuple[np.ndarray, np.ndarray]:
    r"""The right-hand side :math:`f_c` (..., 6) and its state Jacobian A (..., 6, 6) in one
    pass, **inputs not validated** (the RK4 linearisation's four stages call it with
    checked arrays; the checked forms are :func:`dynamics` and :func:`jacobians`, whose numbers
    these are, :eq:`eq-kinetics`, :eq:`eq-rk4-jacobian`).

    Parameters
    ----------
    x : (..., 6) array
    tau : (..., 3) array
        Body forces and moment :math:`T(F + d)` (the thrust is held over an RK4 step, so its
        map is evaluated once per step, not once per stage).
    p : USVParams
    """
    psi, u, v, r = x[..., 2], x[..., 3], x[..., 4], x[..., 5]
    c, s = np.cos(psi), np.sin(psi)
    m, Izz = p.m, p.Izz
    us, vc = u * s, v * c
    dx = np.empty(x.shape)
    dx[..., 0] = u * c - v * s
    dx[..., 1] = us + vc
    dx[..., 2] = r
    dx[..., 3] = (tau[..., 0] + m * v * r - p.d_u * u) / m
    dx[..., 4] = (tau[..., 1] - m * u * r - p.d_v * v - p.d_vr * r) / m
    dx[..., 5] = (tau[..., 2] - p.d_rv * v - p.d_r * r) / Izz
    A = np.empty(x.shape[:-1] + (NX, NX))
    A[...] = _constant_jacobian(p)
    A[..., 0, 2] = -us - vc
    A[..., 0, 3] = c
    A[..., 0, 4] = -s
    A[..., 1, 2] = dx[..., 0]
    A[..., 1, 3] = s
    A[..., 1, 4] = c
    A[..., 3, 4] = r
    A[..., 3, 5] = v
    A[..., 4, 3] = -r
    A[..., 4, 5] = -u - p.d_vr / m
    return dx, A
