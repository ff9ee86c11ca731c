r"""Terminal ingredients of the dual-mode scheme (:eq:`eq-terminal-dare`, :eq:`eq-terminal-set`;
paper (59) and Appendix A).

* :func:`terminal_weight` — terminal weight :math:`P_f` and LQ gain :math:`K_{LQG}` from the scaled
  Riccati equation of (59a) (reconstructed), solved by python-control.
* :func:`steady_state_covariance` — :math:`\bar\Sigma`, the stationary covariance of (31) under
  :math:`K_{LQG}`.
* :func:`terminal_set_level` — the level :math:`\alpha` of the terminal set
  :math:`\{e^TP_fe \le \alpha,\ \Sigma \preceq \bar\Sigma\}` inside which the tightened thrust
  constraints hold under :math:`K_{LQG}` (:eq:`eq-terminal-set`, reconstructed).

Sign convention (:ref:`choice-thrust-covariance`): :math:`\Delta F = K\xi`, so :math:`K = -G` where
python-control returns
:math:`G` for :math:`u = -Gx`.

A caveat found on the USV (:ref:`choice-du-augmentation`): with :math:`Q_\xi = \mathrm{blkdiag}(Q,
0)` the thrust combination in null(T) is unobservable from the cost and has eigenvalue 1 in
:math:`A^{aug}` (it never moves the vehicle and costs nothing to keep). With ``terminal_eps = 0``
the plain DARE then keeps it at eigenvalue 1: :math:`A + BK` is only marginally stable and
:math:`P_f` is singular along it (:func:`terminal_weight` warns). Any ``terminal_eps > 0`` makes
the scaled mode unstable, so the stabilising solution steers it too and :math:`P_f \succ 0`.
"""

from __future__ import annotations

import warnings

import control
import numpy as np
import scipy.linalg

from .covariance import disturbance_input_aug
from .discretize import augment, rk4_linearise
from .params import NF, NX
from .validation import as_array, check_finite, check_nonnegative, check_psd

__all__ = [
    "reference_linearisation",
    "terminal_weight",
    "steady_state_covariance",
    "terminal_set_level",
]

#: Closed-loop spectral radius above 1 - this counts as marginal (warned about).
_MARGINAL = 1e-6
#: Relative tolerance of the numerical rank tests (PBH, reachable subspace, null space of P_f).
_RANK_TOL = 1e-9


def reference_linearisation(scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""The augmented model linearised at rest on the reference heading, where the terminal
    ingredients are computed (:eq:`eq-du-augmentation`, :eq:`eq-terminal-dare`).

    The RK4 map of :eq:`eq-rk4` is linearised exactly (:eq:`eq-rk4-jacobian`) at
    :math:`x = (0, 0, \psi_{ref}, 0, 0, 0)`, :math:`F = 0`, then augmented with the previous
    thrust.

    Returns
    -------
    A_aug : (10, 10) array
    B_aug : (10, 4) array
    Bd_aug : (10, 4) array
        Disturbance input of the augmented state
        (:func:`~pmpc_edu.covariance.disturbance_input_aug`).
    """
    x_ref = np.zeros(NX)
    x_ref[2] = scenario.reference.heading
    _, A_d, B_d = rk4_linearise(x_ref[None], np.zeros((1, NF)), scenario.usv, scenario.mpc.Ts)
    A_aug, B_aug = augment(A_d[0], B_d[0])
    return A_aug, B_aug, disturbance_input_aug(B_d[0])


def _square(name: str, value) -> np.ndarray:
    M = as_array(name, value, (None, None))
    if M.shape[0] != M.shape[1] or M.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty square matrix, got shape {M.shape}")
    return M


def _check_pd(name: str, value, n: int) -> np.ndarray:
    M = check_psd(name, value, n)
    if np.linalg.eigvalsh(M).min() <= 0.0:
        raise ValueError(f"{name} must be positive definite (smallest eigenvalue <= 0)")
    return M


def _check_stabilisable(A: np.ndarray, B: np.ndarray) -> None:
    """PBH test: rank [A - lambda I, B] = n for every eigenvalue with |lambda| >= 1."""
    n = A.shape[0]
    scale = max(1.0, np.linalg.norm(np.hstack([A, B]), 2))
    for lam in np.linalg.eigvals(A):
        if abs(lam) < 1.0 - _RANK_TOL:
            continue
        smin = np.linalg.svd(np.hstack([A - lam * np.eye(n), B]), compute_uv=False)[-1]
        if smin <= 1e-8 * scale:
            raise ValueError(
                "(A, B) must be stabilisable: the mode at eigenvalue "
                f"{complex(lam):.6g} (|lambda| >= 1) is not controllable"
            )


def terminal_weight(A, B, Q, R, terminal_eps=0.0):
    r"""Terminal weight and LQ gain from the scaled Riccati equation (:eq:`eq-terminal-dare`, (59a)
    reconst.).

    Solves the DARE of the pair :math:`(\sqrt{1+\varepsilon}A,\ \sqrt{1+\varepsilon}B)` with
    weights :math:`Q, R` (python-control ``dare``), so that with :math:`\Phi = A + BK`

    .. math::

        (1+\varepsilon)\,\Phi^TP_f\Phi - P_f + Q + K^TRK &= 0 \preceq 0 \quad\text{(59a)},\\
        K &= -(R + \tilde B^TP_f\tilde B)^{-1}\tilde B^TP_f\tilde A.

    ``terminal_eps = 0`` is the plain DARE. The closed loop satisfies
    :math:`\rho(A + BK) < 1/\sqrt{1+\varepsilon}`.

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array
    Q : (n, n) array
        Symmetric PSD (for the controller: blkdiag(diag(Q), 0), :ref:`choice-du-augmentation`).
    R : (m, m) array
        Symmetric positive definite.
    terminal_eps : float
        Young coefficient :math:`\varepsilon \ge 0` of (59a).

    Returns
    -------
    P_f : (n, n) array
        Symmetric PSD terminal weight.
    K_lqg : (m, n) array
        Gain with :math:`\Delta F = K\xi` (K = -G).

    Raises
    ------
    ValueError
        For wrong shapes, non-PSD ``Q``, non-PD ``R``, negative ``terminal_eps``, a
        non-stabilisable (scaled) pair, or when the Riccati solver finds no solution.

    Warns
    -----
    RuntimeWarning
        When :math:`\rho(\sqrt{1+\varepsilon}(A + BK)) > 1 - 10^{-6}`: (A, Q) has an
        unobservable mode on the unit circle (see the module note), so the loop is only
        marginally stable and ``P_f`` is singular along that mode.
    """
    A = _square("A", A)
    n = A.shape[0]
    B = as_array("B", B, (n, None))
    m = B.shape[1]
    Q = check_psd("Q", Q, n)
    R = _check_pd("R", R, m)
    s = np.sqrt(1.0 + check_nonnegative("terminal_eps", terminal_eps))
    As, Bs = s * A, s * B
    _check_stabilisable(As, Bs)
    try:
        X, L, G = control.dare(As, Bs, Q, R)
    except (ValueError, ArithmeticError, TypeError, np.linalg.LinAlgError) as exc:
        raise ValueError(f"the Riccati equation of (A, B, Q, R) has no solution: {exc}") from exc
    rho = float(np.max(np.abs(L)))
    if rho >= 1.0 + _MARGINAL:
        raise ValueError(f"no stabilising Riccati solution: closed-loop spectral radius {rho:.6g}")
    if rho > 1.0 - _MARGINAL:
        warnings.warn(
            f"closed loop only marginally stable (spectral radius {rho:.10f} of the scaled pair): "
            "(A, Q) has an unobservable mode on the unit circle, so P_f is singular along it; "
            "use terminal_eps > 0 or weight that mode",
            RuntimeWarning,
            stacklevel=2,
        )
    P_f = np.asarray(X, dtype=float)
    return 0.5 * (P_f + P_f.T), -np.asarray(G, dtype=float)


def _reachable_basis(Phi: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Orthonormal basis (n, r) of the smallest Phi-invariant subspace containing range(G)."""
    U, sv, _ = np.linalg.svd(G)
    if sv.size == 0 or sv[0] == 0.0:
        return np.zeros((G.shape[0], 0))
    V = U[:, sv > _RANK_TOL * sv[0]]
    while True:
        U, sv, _ = np.linalg.svd(np.hstack([V, Phi @ V]), full_matrices=False)
        r = int(np.sum(sv > _RANK_TOL * sv[0]))
        if r == V.shape[1]:
            return V
        V = U[:, :r]


def steady_state_covariance(A, B, K, Bd, W_d) -> np.ndarray:
    r"""Stationary covariance :math:`\bar\Sigma` of (31) under a fixed gain (:eq:`eq-terminal-set`).

    Solves :math:`\bar\Sigma = \Phi\bar\Sigma\Phi^T + B_dW_dB_d^T`, :math:`\Phi = A + BK`, with
    ``scipy.linalg.solve_discrete_lyapunov``. The equation is solved on the smallest
    :math:`\Phi`-invariant subspace that the noise reaches (the limit of (31) from
    :math:`\Sigma_0 = 0`); a mode the noise never excites — the null(T) thrust combination of the
    USV under an isotropic R — has zero variance and need not be stable.

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array
    K : (m, n) array
        Gain, dF = K xi.
    Bd : (n, q) array
    W_d : (q, q) array
        Symmetric PSD.

    Returns
    -------
    Sigma_bar : (n, n) array
        Symmetric PSD.

    Raises
    ------
    ValueError
        For wrong shapes, a non-PSD ``W_d``, or when :math:`\Phi` is not Schur on the subspace the
        noise reaches (then no stationary covariance exists).
    """
    A = _square("A", A)
    n = A.shape[0]
    B = as_array("B", B, (n, None))
    K = as_array("K", K, (B.shape[1], n))
    Bd = as_array("Bd", Bd, (n, None))
    W_d = check_psd("W_d", W_d, Bd.shape[1])
    Phi = A + B @ K
    G = Bd @ W_d @ Bd.T
    G = 0.5 * (G + G.T)
    V = _reachable_basis(Phi, G)
    if V.shape[1] == 0:
        return np.zeros((n, n))
    Phi_r = V.T @ Phi @ V
    rho = float(np.max(np.abs(np.linalg.eigvals(Phi_r))))
    if rho >= 1.0:
        raise ValueError(
            "A + B K must be Schur (spectral radius < 1) on the modes the noise excites, "
            f"got {rho:.6g}"
        )
    S_r = scipy.linalg.solve_discrete_lyapunov(Phi_r, V.T @ G @ V)
    S = V @ S_r @ V.T
    return 0.5 * (S + S.T)


def _inverse_form(P_f: np.ndarray, g: np.ndarray) -> np.ndarray:
    r"""Row-wise :math:`g_j^TP_f^{-1}g_j` (r,); ``inf`` where :math:`g_j` has a component in the
    (numerical) null space of ``P_f`` (the ellipsoid is unbounded along it)."""
    lam, U = np.linalg.eigh(P_f)
    big = lam > _RANK_TOL * max(lam[-1], 0.0)
    coef = g @ U
    out = np.sum(coef[:, big] ** 2 / lam[big], axis=1)
    norm_g = np.linalg.norm(g, axis=1)
    leak = np.linalg.norm(coef[:, ~big], axis=1) > 1e-6 * np.maximum(norm_g, 1e-300)
    out[leak] = np.inf
    return out


def terminal_set_level(
    P_f, K, F_max, F_ss, Sigma_bar, kappa, rows=None, *, delta_u: bool = True
) -> float:
    r"""Level :math:`\alpha` of the terminal set :math:`\{e: e^TP_fe \le \alpha\}`
    (:eq:`eq-terminal-set`).

    Reading implemented (reconstructed Appendix A, Δu form of :ref:`choice-du-augmentation`/D6). In
    the terminal set the LQ law acts on the error :math:`e = \xi - \xi_{ref}`; the thrust it applies
    is
    :math:`F = F_{ss} + (E_F + K)e` with :math:`E_F = [0_{m\times n_x}\ I_m]`, so each bounded
    quantity :math:`c_j^TF` has the row :math:`g_j = (E_F + K)^Tc_j` (``delta_u=False``: the
    plain form :math:`g_j = K^Tc_j` of :eq:`eq-terminal-set`). Since
    :math:`\max_{e^TP_fe\le\alpha} g_j^Te = \sqrt{\alpha\,g_j^TP_f^{-1}g_j}`, the tightened bound
    :math:`|c_j^TF| \le F_{max} - \kappa\sqrt{g_j^T\bar\Sigma g_j}` holds in the set iff

    .. math::

        \alpha \le \alpha_j = \frac{\big(F_{max,j} - |c_j^TF_{ss}|
            - \kappa\sqrt{g_j^T\bar\Sigma g_j}\big)^2}{g_j^TP_f^{-1}g_j},
        \qquad \alpha = \min_j \alpha_j.

    **Empty set**: when a margin :math:`F_{max,j} - |c_j^TF_{ss}| - \kappa\sqrt{\cdot}` is
    :math:`\le 0`, the constraint cannot hold even at :math:`e = 0`; the function then returns
    ``0.0`` (never the square of a negative margin) and warns. It also returns 0 with a warning
    when :math:`g_j` has a component along a null direction of a singular ``P_f`` (the ellipsoid
    is unbounded in that thrust). A row with :math:`g_j = 0` does not restrict
    :math:`\alpha` (``inf`` if no row does).

    Parameters
    ----------
    P_f : (n, n) array
        Terminal weight, symmetric PSD.
    K : (m, n) array
        LQ gain :math:`K_{LQG}` (dF = K xi).
    F_max : float or (r,) array
        Nominal bound(s) on :math:`|c_j^TF|` (> 0).
    F_ss : (m,) array
        Steady-state commanded thrust at the reference, including the compensation :math:`-\hat d`
        (the :math:`F_{ref}` of :ref:`choice-du-augmentation`; :eq:`eq-terminal-set` writes
        :math:`F^{ss} - \hat d`).
    Sigma_bar : (n, n) array
        Stationary covariance (:func:`steady_state_covariance`), symmetric PSD.
    kappa : float
        Back-off factor :math:`\kappa(\varepsilon)` of the tightening (3 for Cantelli, eps = 0.1).
    rows : (r, m) array, optional
        Constraint vectors :math:`c_j` on the thrust; default :math:`I_m` (the box, "c_j = 1").
    delta_u : bool
        True (default): augmented Δu state, rows of :math:`E_F + K`; False: rows of :math:`K`.

    Returns
    -------
    alpha : float
        :math:`\ge 0`.
    """
    K = as_array("K", K, (None, None))
    m, n = K.shape
    P_f = check_psd("P_f", P_f, n)
    Sigma_bar = check_psd("Sigma_bar", Sigma_bar, n)
    kappa = check_finite("kappa", kappa)
    C = np.eye(m) if rows is None else as_array("rows", rows, (None, m))
    F_max = np.broadcast_to(as_array("F_max", F_max), C.shape[:1]) if C.size else np.zeros(0)
    if np.any(F_max <= 0):
        raise ValueError("F_max must be > 0 (a scalar or one value per row)")
    F_ss = as_array("F_ss", F_ss, (m,))
    G = K.copy()
    if delta_u:
        if n <= m:
            raise ValueError(f"delta_u=True needs K of shape (m, nx + m), got {K.shape}")
        G[:, n - m :] += np.eye(m)
    g = C @ G
    std = np.sqrt(np.clip(np.einsum("ri,ij,rj->r", g, Sigma_bar, g), 0.0, None))
    margin = F_max - np.abs(C @ F_ss) - kappa * std
    if np.any(margin <= 0.0):
        j = int(np.argmin(margin))
        warnings.warn(
            f"terminal set is empty: margin of row {j} is {margin[j]:.4g} <= 0; "
            "returning alpha = 0",
            RuntimeWarning,
            stacklevel=2,
        )
        return 0.0
    denom = _inverse_form(P_f, g)
    if np.any(np.isinf(denom)):
        warnings.warn(
            "P_f is singular along a direction that moves a bounded thrust: the ellipsoid is "
            "unbounded in it; returning alpha = 0",
            RuntimeWarning,
            stacklevel=2,
        )
        return 0.0
    with np.errstate(divide="ignore"):
        alpha = np.where(denom > 0.0, margin**2 / np.where(denom > 0.0, denom, 1.0), np.inf)
    return float(np.min(alpha)) if alpha.size else float("inf")
