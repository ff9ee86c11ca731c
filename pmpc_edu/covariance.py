r"""Covariance propagation along a linearised horizon (:ref:`choice-thrust-covariance`,
:eq:`eq-covariance-recursion`; paper Eq. (31) reconstructed).

The controller works on the dF-augmented state :math:`\xi = (x, F_{prev}) \in \mathbb R^{10}` with
input :math:`\Delta F \in \mathbb R^4` (:ref:`choice-du-augmentation`). Around the nominal plan the
error
:math:`\tilde\xi_k = \xi_k - \bar\xi_k` is fed back by an ancillary gain,
:math:`\Delta F_k = \bar{\Delta F}_k + K_k\tilde\xi_k` (sign convention of
:ref:`choice-thrust-covariance`:
:math:`\Delta F = K\xi`, so :math:`K = -G` for python-control's :math:`u = -Gx`), and obeys

.. math::

    \tilde\xi_{k+1} = (A_k + B_k K_k)\,\tilde\xi_k + B^d_k\, w_k,\qquad w_k \sim (0, W_d),

whence the covariance recursion (paper Eq. (31), reconstructed)

.. math::

    \Sigma_{k+1} = (A_k + B_kK_k)\,\Sigma_k\,(A_k + B_kK_k)^T + B^d_k W_d B^{dT}_k.

The bounded input is the thrust
:math:`F_k = F_{k-1} + \Delta F_k = \bar F_k + (E_F + K_k)\tilde\xi_k`
with :math:`E_F = [0_{4\times6}\ I_4]`, so its covariance is :math:`\Sigma^u_k = (E_F +
K_k)\Sigma_k(E_F + K_k)^T` (:ref:`choice-thrust-covariance`), not :math:`K_k\Sigma_kK_k^T`.

Shapes: ``A_aug`` (N, n, n), ``B_aug`` (N, n, m), ``K_anc`` (N, m, n), ``Sigma`` (N+1, n, n).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dgesv as _gesv

from .discretize import augment
from .params import NF, NX
from .validation import as_array, check_int, check_psd

__all__ = [
    "ancillary_gains",
    "riccati_recursion",
    "propagate",
    "propagate_covariance",
    "augmented_propagation",
    "initial_covariance",
    "thrust_covariance",
    "increment_covariance",
    "covariance_cost",
    "disturbance_input_aug",
    "propagate_with_estimator",
    "estimator_recursion",
]


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + np.swapaxes(M, -1, -2))


def _horizon(A_aug, B_aug):
    A = as_array("A_aug", A_aug, (None, None, None))
    N, n = A.shape[0], A.shape[1]
    if A.shape[2] != n or N < 1:
        raise ValueError(f"A_aug must have shape (N, n, n) with N >= 1, got {A.shape}")
    B = as_array("B_aug", B_aug, (N, n, None))
    return A, B


def _gains(K_anc, N: int, m: int, n: int) -> np.ndarray:
    return as_array("K_anc", K_anc, (N, m, n))


def _check_pd(name: str, value, n: int) -> np.ndarray:
    M = check_psd(name, value, n)
    if np.linalg.eigvalsh(M).min() <= 0.0:
        raise ValueError(f"{name} must be positive definite (smallest eigenvalue <= 0)")
    return M


def ancillary_gains(A_aug, B_aug, Q_xi, R, P_f):
    r"""Time-varying LQ ancillary gains by a backward Riccati recursion
    (:ref:`choice-thrust-covariance`).

    .. math::

        P_N &= P_f,\\
        K_k &= -(R + B_k^TP_{k+1}B_k)^{-1}B_k^TP_{k+1}A_k,\\
        P_k &= Q_\xi + A_k^TP_{k+1}(A_k + B_kK_k).

    Sign convention: :math:`\Delta F = K\tilde\xi` (python-control's ``dlqr`` returns :math:`G`
    for :math:`u = -Gx`, so :math:`K = -G`).

    Parameters
    ----------
    A_aug : (N, n, n) array
    B_aug : (N, n, m) array
    Q_xi : (n, n) array
        Stage weight on the augmented state, symmetric PSD (:ref:`choice-du-augmentation`,
        :ref:`choice-thrust-covariance`: blkdiag(Q, 0)).
    R : (m, m) array
        Weight on dF, symmetric positive definite.
    P_f : (n, n) array
        Terminal weight, symmetric PSD (e.g. from :func:`pmpc_edu.terminal.terminal_weight`).

    Returns
    -------
    K_anc : (N, m, n) array
    P : (N+1, n, n) array
        Cost-to-go matrices, ``P[N] = P_f``, each symmetric.
    """
    A, B = _horizon(A_aug, B_aug)
    N, n, m = B.shape
    return riccati_recursion(A, B, check_psd("Q_xi", Q_xi, n), _check_pd("R", R, m),
                    check_psd("P_f", P_f, n))


def riccati_recursion(A, B, Q_xi, R, P_f):
    r"""The recursion of :func:`ancillary_gains`, **inputs not validated** (the controller's hot
    path checks its constant weights once, at construction; the checked form is
    :func:`ancillary_gains`). Returns ``K (N, m, n), P (N+1, n, n)``.

    One stage is one product of the stacked model :math:`[A_k\ B_k]` with :math:`P_{k+1}`
    (:eq:`eq-ancillary-riccati`):

    .. math::

        G_k = [A_k\ B_k]^TP_{k+1}[A_k\ B_k] + \mathrm{blkdiag}(Q_\xi, R)
            = \begin{bmatrix} Q_\xi + A_k^TP_{k+1}A_k & A_k^TP_{k+1}B_k\\
              B_k^TP_{k+1}A_k & R + B_k^TP_{k+1}B_k\end{bmatrix},

    :math:`K_k = -G_{uu}^{-1}G_{ux}`, :math:`P_k = G_{xx} + G_{xu}K_k` (the same
    :math:`Q_\xi + A_k^TP_{k+1}(A_k + B_kK_k)`), symmetrised. The recursion is sequential;
    the stacking (once for the horizon) leaves a handful of small products per stage.
    """
    N, n, m = B.shape
    AB = np.concatenate([A, B], axis=2)  # (N, n, n + m)
    ABt = np.ascontiguousarray(np.swapaxes(AB, 1, 2))
    W = np.zeros((n + m, n + m))
    W[:n, :n], W[n:, n:] = Q_xi, R
    P = np.empty((N + 1, n, n))
    P[N] = P_f
    K = np.empty((N, m, n))
    for k in range(N - 1, -1, -1):
        G = ABt[k] @ (P[k + 1] @ AB[k]) + W
        K[k] = _solve(G[n:, n:], G[n:, :n])  # -K_k
        Pk = G[:n, :n] - G[:n, n:] @ K[k]
        P[k] = 0.5 * (Pk + Pk.T)
    return -K, P


def _solve(a, b):
    """``a^{-1} b`` for one small square system: LAPACK's gesv (LU with partial pivoting, what
    ``numpy.linalg.solve`` calls) without numpy's per-call wrapping, which costs 4x the solve
    at 4 x 4 (the Riccati recursion calls it once per stage)."""
    _, _, x, info = _gesv(a, b)
    if info != 0:
        raise np.linalg.LinAlgError("Singular matrix" if info > 0 else f"gesv: info = {info}")
    return x


def propagate_covariance(A_aug, B_aug, K_anc, Sigma0, Bd_aug, W_d) -> np.ndarray:
    r"""Closed-loop covariance along the horizon (paper Eq. (31) reconstructed,
    :ref:`choice-thrust-covariance`).

    .. math::

        \Sigma_{k+1} = (A_k + B_kK_k)\Sigma_k(A_k + B_kK_k)^T + B^d_kW_dB^{dT}_k,
        \qquad \Sigma_0 = \texttt{Sigma0},

    symmetrised after each step.

    Parameters
    ----------
    A_aug : (N, n, n) array
    B_aug : (N, n, m) array
    K_anc : (N, m, n) array
        Ancillary gains (dF = K xi).
    Sigma0 : (n, n) array
        Initial covariance, symmetric PSD (e.g. :func:`initial_covariance`).
    Bd_aug : (N, n, q) or (n, q) array
        Disturbance input matrix per stage, or one for all stages.
    W_d : (q, q) array
        Disturbance covariance, symmetric PSD.

    Returns
    -------
    Sigma : (N+1, n, n) array
    """
    A, B = _horizon(A_aug, B_aug)
    N, n, m = B.shape
    K = _gains(K_anc, N, m, n)
    Sigma0 = check_psd("Sigma0", Sigma0, n)
    Bd = as_array("Bd_aug", Bd_aug)
    if Bd.ndim == 2:
        Bd = np.broadcast_to(Bd, (N,) + Bd.shape)
    if Bd.ndim != 3 or Bd.shape[:2] != (N, n):
        raise ValueError(f"Bd_aug must have shape ({N}, {n}, q) or ({n}, q), got {Bd.shape}")
    W_d = check_psd("W_d", W_d, Bd.shape[2])
    return propagate(A, B, K, Sigma0, Bd, W_d)


def propagate(A, B, K, Sigma0, Bd, W_d):
    """The recursion of :func:`propagate_covariance`, **inputs not validated**; ``Bd`` of shape
    (N, n, q) (the checked form is :func:`propagate_covariance`).

    The closed-loop matrices :math:`A_k + B_kK_k` and the noise terms
    :math:`B^d_kW_dB^{dT}_k` are formed for the whole horizon at once (batched products); only
    the recursion itself runs stage by stage."""
    N, n, _ = B.shape
    Phi = A + B @ K
    PhiT = np.ascontiguousarray(np.swapaxes(Phi, 1, 2))
    G = _sym(Bd @ W_d @ np.swapaxes(Bd, 1, 2))
    Sigma = np.empty((N + 1, n, n))
    Sigma[0] = Sigma0
    for k in range(N):
        S = Phi[k] @ Sigma[k] @ PhiT[k] + G[k]
        Sigma[k + 1] = 0.5 * (S + S.T)
    return Sigma


def augmented_propagation(A_d, B_d, P_hat, Q_xi, R, P_f, W_d):
    r"""The covariance stage of the dF-augmented model in one call, **inputs not validated**
    (the controller's hot path): :func:`~pmpc_edu.discretize.augment`, the ancillary gains
    (:func:`riccati_recursion`, :eq:`eq-ancillary-riccati`), the covariance recursion from
    :math:`\Sigma_0 = \mathrm{blkdiag}(\hat P, 0)` with :math:`B^d = [B_d; 0]`
    (:func:`propagate`, :eq:`eq-covariance-recursion`), the thrust covariance
    (:eq:`eq-thrust-covariance`) and :math:`J_v` (:eq:`eq-ocp`).

    The same numbers as :func:`ancillary_gains`, :func:`propagate_covariance` (with
    :func:`initial_covariance` and :func:`disturbance_input_aug`), :func:`thrust_covariance`
    and :func:`covariance_cost` composed, without re-checking the constants at every call and
    with the per-stage products of the last two batched over the horizon.

    Parameters
    ----------
    A_d : (N, nx, nx) array
    B_d : (N, nx, m) array
        Jacobians of the discrete model along the nominal.
    P_hat : (nx, nx) array
        Covariance of the state estimate (symmetric PSD).
    Q_xi, P_f : (nx + m, nx + m) arrays
    R : (m, m) array
    W_d : (m, m) array

    Returns
    -------
    K_anc : (N, m, nx + m) array
    Sigma : (N+1, nx + m, nx + m) array
    Sigma_u : (N, m, m) array
    J_v : float
    """
    N, nx, m = B_d.shape
    A_aug, B_aug = augment(A_d, B_d)
    K, _ = riccati_recursion(A_aug, B_aug, Q_xi, R, P_f)
    Sigma0 = np.zeros((nx + m, nx + m))
    Sigma0[:nx, :nx] = P_hat
    Bd = np.zeros((N, nx + m, m))
    Bd[:, :nx] = B_d
    Sigma = propagate(A_aug, B_aug, K, Sigma0, Bd, W_d)
    Sigma_u = _thrust_covariance(Sigma[:N], K, nx)
    return K, Sigma, Sigma_u, _covariance_cost(Sigma, K, Q_xi, R, P_f)


def initial_covariance(P_hat, nF: int = NF) -> np.ndarray:
    r"""Initial augmented covariance :math:`\Sigma^\xi_0 = \mathrm{blkdiag}(\hat P, 0_{nF})`
    (:ref:`choice-thrust-covariance`).

    The previous thrust is known exactly, so its block is zero.

    Parameters
    ----------
    P_hat : (nx, nx) array
        EKF posterior covariance, symmetric PSD.
    nF : int
        Number of thrusters (>= 1).

    Returns
    -------
    Sigma0 : (nx + nF, nx + nF) array
    """
    nF = check_int("nF", nF, 1)
    P_hat = check_psd("P_hat", P_hat)
    nx = P_hat.shape[0]
    Sigma0 = np.zeros((nx + nF, nx + nF))
    Sigma0[:nx, :nx] = P_hat
    return Sigma0


def _stages(Sigma, K_anc):
    K = as_array("K_anc", K_anc, (None, None, None))
    N, m, n = K.shape
    S = as_array("Sigma", Sigma, (None, n, n))
    if S.shape[0] not in (N, N + 1):
        raise ValueError(
            f"Sigma must have shape ({N + 1}, {n}, {n}) or ({N}, {n}, {n}), got {S.shape}"
        )
    return S[:N], K


def thrust_covariance(Sigma, K_anc, nx: int = NX) -> np.ndarray:
    r"""Covariance of the thrust :math:`F_k = F_{k-1} + \Delta F_k`
    (:ref:`choice-thrust-covariance`).

    .. math::

        \Sigma^u_k = (E_F + K_k)\,\Sigma_k\,(E_F + K_k)^T,\qquad E_F = [0_{m\times n_x}\ I_m].

    Parameters
    ----------
    Sigma : (N+1, n, n) or (N, n, n) array
        Augmented covariances; only ``Sigma[:N]`` is used.
    K_anc : (N, m, n) array
        Ancillary gains, n = nx + m.
    nx : int
        Size of the plant state (6).

    Returns
    -------
    Sigma_u : (N, m, m) array
    """
    S, K = _stages(Sigma, K_anc)
    m, n = K.shape[1:]
    if nx + m != n:
        raise ValueError(f"nx must equal n - m = {n - m} for K_anc of shape {K.shape}, got {nx!r}")
    return _thrust_covariance(S, K, nx)


def _thrust_covariance(S, K, nx: int) -> np.ndarray:
    """:func:`thrust_covariance` on checked arrays (S: the N stages used), batched products."""
    C = K.copy()
    C[:, :, nx:] += np.eye(K.shape[1])
    return _sym(C @ S @ np.swapaxes(C, 1, 2))


def increment_covariance(Sigma, K_anc) -> np.ndarray:
    r"""Covariance of the increment :math:`\Delta F_k`: :math:`K_k\Sigma_kK_k^T` (N, m, m).

    Enters the :math:`\mathrm{tr}(R K\Sigma K^T)` term of :math:`J_v` (:eq:`eq-ocp`). ``Sigma`` is
    (N+1, n, n) or (N, n, n); ``Sigma[:N]`` is used.
    """
    S, K = _stages(Sigma, K_anc)
    return _sym(np.einsum("kij,kjl,kml->kim", K, S, K))


def covariance_cost(Sigma, K_anc, Q_xi, R, P_f) -> float:
    r"""Covariance cost :math:`J_v` (:eq:`eq-ocp`, :ref:`choice-thrust-covariance`):

    .. math::

        J_v = \sum_{k=0}^{N-1}\Big(\mathrm{tr}(Q_\xi\Sigma_k)
              + \mathrm{tr}(R\,K_k\Sigma_kK_k^T)\Big) + \mathrm{tr}(P_f\Sigma_N).

    It is constant in the decision variables of the convex subproblem (reported, not optimised).

    Parameters
    ----------
    Sigma : (N+1, n, n) array
    K_anc : (N, m, n) array
    Q_xi : (n, n) array
    R : (m, m) array
    P_f : (n, n) array
    """
    K = as_array("K_anc", K_anc, (None, None, None))
    N, m, n = K.shape
    S = as_array("Sigma", Sigma, (N + 1, n, n))
    Q_xi = as_array("Q_xi", Q_xi, (n, n))
    R = as_array("R", R, (m, m))
    P_f = as_array("P_f", P_f, (n, n))
    return _covariance_cost(S, K, Q_xi, R, P_f)


def _covariance_cost(S, K, Q_xi, R, P_f) -> float:
    r""":func:`covariance_cost` on checked arrays: the traces as sums of elementwise products,
    :math:`\mathrm{tr}(M\Sigma) = \sum_{ij}M_{ji}\Sigma_{ij}`, with :math:`K\Sigma K^T`
    batched over the horizon."""
    N = K.shape[0]
    KSK = K @ S[:N] @ np.swapaxes(K, 1, 2)
    stage = (Q_xi.T * S[:N]).sum()
    incr = (R.T * KSK).sum()
    return float(stage + incr + (P_f.T * S[N]).sum())


def disturbance_input_aug(B_d, nF: int = NF) -> np.ndarray:
    r"""Augmented disturbance input :math:`B^d_{aug} = [B_d;\ 0_{nF\times q}]`
    (:eq:`eq-covariance-recursion`).

    The disturbance is matched, so :math:`B_d` is the discrete input matrix of the RK4 map; it does
    not act on the stored previous thrust.

    Parameters
    ----------
    B_d : (..., nx, q) array
    nF : int
        Number of zero rows appended (the F_prev block, 4).

    Returns
    -------
    Bd_aug : (..., nx + nF, q) array
    """
    nF = check_int("nF", nF, 1)
    B_d = as_array("B_d", B_d)
    if B_d.ndim < 2:
        raise ValueError(f"B_d must have shape (..., nx, q), got {B_d.shape}")
    pad = np.zeros(B_d.shape[:-2] + (nF, B_d.shape[-1]))
    return np.concatenate([B_d, pad], axis=-2)



def propagate_with_estimator(A_d, B_d, K_anc, P_joint, W_d, R_v, Q_d, H=None,
                             q_floor: float = 1e-6):
    r"""Covariances along the horizon with the estimator in the loop
    (:ref:`choice-consistent-covariance`).

    The controller acts on its *estimate* :math:`(\hat x, \hat d)`, not on the true state, so
    the error of a future state splits into two orthogonal parts (Kalman filter orthogonality):
    the deviation :math:`\hat s_k` of the future estimate from the nominal plan, and the
    estimation error :math:`e_k = x_k - \hat x_k` with the filter's covariance :math:`P_k`.

    * Filter covariance along the horizon, on (x, d) with d a random walk (as
      :class:`~pmpc_edu.estimation.JointEKF`): :math:`P^-_{k+1} = \Phi_kP_k\Phi_k^T + Q_k`,
      :math:`\Phi_k = [[A_k, B_k], [0, I]]`, :math:`Q_k = \mathrm{blkdiag}(B_kW_dB_k^T +
      q_{floor}I, Q_d)`, then the Joseph update with :math:`[H\ 0]` and :math:`R_v`;
      :math:`P_0 = ` ``P_joint``. The estimate moves by the Kalman correction, whose covariance
      is :math:`M_{k+1} = P^-_{k+1} - P_{k+1}`.
    * Estimate deviation :math:`\hat s = (\hat s^x, \hat s^F, \hat s^d)` (14,),
      :math:`\hat s_0 = 0` (the current estimate is known). The first move of the LQ law
      responds to :math:`\hat d` through the F_prev block of the gain: with
      :math:`F_{ref} = -\hat d` and :math:`F + \hat d` in the prediction, a change
      :math:`\delta` of :math:`\hat d` is a change :math:`\delta` of the previous *total* force,
      so :math:`\Delta F_k = K^x_k\hat s^x_k + K^F_k(\hat s^F_k + \hat s^d_k)`, and

      .. math::

          \hat s_{k+1} &= \Psi_k\hat s_k + E M_{k+1}E^T\text{-noise},\\
          \Psi_k &= \begin{bmatrix} A_k + B_kK^x_k & B_k(I + K^F_k) & B_k(I + K^F_k)\\
          K^x_k & I + K^F_k & K^F_k\\ 0 & 0 & I\end{bmatrix}.

    * Thrust: :math:`F_k - \bar F_k = C_k\hat s_k`, :math:`C_k = [K^x_k,\ I + K^F_k,\ K^F_k]`,
      so :math:`\Sigma^u_k = C_k\hat\Sigma_kC_k^T`; :math:`\Sigma^u_0 = 0` (the thrust commanded
      now is known). State: :math:`\Sigma^x_k = \hat\Sigma^x_k + P^x_k`; at stage 1 this is the
      filter's predicted :math:`P^{-x}_1 = [A\ B]P_0[A\ B]^T + BW_dB^T + q_{floor}I`, the
      covariance of the realised one-step error :math:`x_{t+1} - \bar X_1`.

    Parameters
    ----------
    A_d : (N, 6, 6) array
    B_d : (N, 6, 4) array
        RK4 Jacobians along the nominal.
    K_anc : (N, 4, 10) array
        Ancillary gains on :math:`\xi = (x, F_{prev})` (:func:`ancillary_gains`).
    P_joint : (10, 10) array
        Current joint error covariance of :math:`(\hat x, \hat d)` (e.g.
        :attr:`pmpc_edu.estimation.JointEKF.P_joint`), symmetric PSD.
    W_d : (4, 4) array
        Per-step disturbance covariance [N^2].
    R_v : (m, m) array
        Measurement-noise covariance.
    Q_d : (4, 4) array
        Random-walk covariance of d per step [N^2] (e.g. :math:`q_dUU^T`).
    H : (m, 6) array or None
        Measurement matrix (``None``: :math:`I_6`).
    q_floor : float
        Diagonal floor of the filter's process noise.

    Returns
    -------
    Sigma_x : (N+1, 6, 6) array
    Sigma_u : (N, 4, 4) array
    Sigma_xi : (N+1, 10, 10) array
        Covariance of the augmented state :math:`\xi = (x, F_{prev})` (for :math:`J_v`).
    """
    A = as_array("A_d", A_d, (None, NX, NX))
    N = A.shape[0]
    B = as_array("B_d", B_d, (N, NX, NF))
    K = as_array("K_anc", K_anc, (N, NF, NX + NF))
    P = check_psd("P_joint", P_joint, NX + NF)
    W_d = check_psd("W_d", W_d, NF)
    Q_d = check_psd("Q_d", Q_d, NF)
    H = np.eye(NX) if H is None else as_array("H", H, (None, NX))
    R_v = check_psd("R_v", R_v, H.shape[0])
    if not np.isfinite(q_floor) or q_floor < 0:
        raise ValueError(f"q_floor must be a finite number >= 0, got {q_floor!r}")
    return estimator_recursion(A, B, K, P, W_d, R_v, Q_d, H, float(q_floor))


def estimator_recursion(A, B, K, P, W_d, R_v, Q_d, H, q_floor):
    """The recursion of :func:`propagate_with_estimator` on checked arrays (the controller's
    hot path checks its constants once, at construction)."""
    N = A.shape[0]
    nz, ns = NX + NF, NX + 2 * NF  # filter state (x, d); deviation (x, F, d)
    m = H.shape[0]
    H_f = np.hstack([H, np.zeros((m, NF))])
    I_F, I_z = np.eye(NF), np.eye(nz)
    E = np.zeros((ns, nz))  # (x, d) -> (x, F, d)
    E[:NX, :NX] = np.eye(NX)
    E[NX + NF:, NX:] = I_F
    Sig = np.zeros((ns, ns))
    Sigma_x = np.empty((N + 1, NX, NX))
    Sigma_u = np.empty((N, NF, NF))
    Sigma_xi = np.zeros((N + 1, NX + NF, NX + NF))
    Sigma_x[0] = P[:NX, :NX]
    Sigma_xi[0, :NX, :NX] = P[:NX, :NX]
    Phi_f = np.eye(nz)
    Q_f = np.zeros((nz, nz))
    Q_f[NX:, NX:] = Q_d
    for k in range(N):
        Kx, KF = K[k][:, :NX], K[k][:, NX:]
        C = np.hstack([Kx, I_F + KF, KF])
        Sigma_u[k] = _sym(C @ Sig @ C.T)
        BF = B[k] @ (I_F + KF)
        Psi = np.zeros((ns, ns))
        Psi[:NX] = np.hstack([A[k] + B[k] @ Kx, BF, BF])
        Psi[NX:NX + NF] = C
        Psi[NX + NF:, NX + NF:] = I_F
        Phi_f[:NX, :NX], Phi_f[:NX, NX:] = A[k], B[k]
        Q_f[:NX, :NX] = B[k] @ W_d @ B[k].T + q_floor * np.eye(NX)
        P_pred = _sym(Phi_f @ P @ Phi_f.T + Q_f)
        S = _sym(H_f @ P_pred @ H_f.T + R_v)
        G = np.linalg.solve(S, H_f @ P_pred).T
        I_GH = I_z - G @ H_f
        P = _sym(I_GH @ P_pred @ I_GH.T + G @ R_v @ G.T)
        M = _sym(P_pred - P)
        Sig = _sym(Psi @ Sig @ Psi.T + E @ M @ E.T)
        Sigma_x[k + 1] = _sym(Sig[:NX, :NX] + P[:NX, :NX])
        Sigma_xi[k + 1] = Sig[:NX + NF, :NX + NF]
        Sigma_xi[k + 1, :NX, :NX] = Sigma_x[k + 1]
    return Sigma_x, Sigma_u, Sigma_xi
