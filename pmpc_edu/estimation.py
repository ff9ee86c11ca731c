r"""State and disturbance estimation: EKF and disturbance observer (:eq:`eq-ekf-predict`,
:eq:`eq-dob`, :ref:`choice-observer`, :ref:`choice-ekf-settings`).

Pure ``predict``/``update`` functions that follow the equations line for line, beside two thin
classes that hold the state between control steps (filterpy style):

* EKF, paper Eqs. (27)-(30) (reconstructed, :eq:`eq-ekf-predict`, :ref:`choice-ekf-settings`;
  numbering INFERRED):

  .. math::

      \hat x^-_k &= f_d(\hat x_{k-1}, F_{k-1} + \hat d_{k-1}),\qquad
      P^-_k = A_d P_{k-1} A_d^T + Q_w,\\
      Q_w &= B_d W_d B_d^T + q_{floor} I_6,\qquad
      S_k = H P^-_k H^T + R_v,\qquad K_{kf} = P^-_k H^T S_k^{-1},\\
      \hat x_k &= \hat x^-_k + K_{kf}(y_k - H\hat x^-_k),\\
      P_k &= (I - K_{kf}H) P^-_k (I - K_{kf}H)^T + K_{kf} R_v K_{kf}^T \quad\text{(Joseph form)},

  with :math:`f_d` one RK4 step and :math:`A_d, B_d` its exact Jacobians
  (:ref:`choice-discretisation`).
* Chen-type linear disturbance observer, paper Eqs. (32)-(33) (reconstructed, :eq:`eq-dob`,
  :ref:`choice-observer`):

  .. math::

      z_{k+1} = z_k - T_s L\big(B^d_c(z_k + L y_k) + f_c(y_k, F_k)\big),\qquad
      \hat d_k = z_k + L y_k,\qquad L = \tfrac1\tau (B^d_c)^+ .

Heading: the filter keeps :math:`\hat\psi` continuous (unwrapped). Innovations (and NEES errors)
of measurement rows that pick :math:`\psi` directly (for ``H = I_6`` the third component of
:math:`y - H\hat x`) are wrapped to :math:`(-\pi, \pi]`, so a wrapped heading measurement works.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from .discretize import rk4_linearise
from .model import disturbance_matrix, dynamics, thruster_matrix
from .params import NF, NX, USVParams
from .reference import wrap_angle
from .validation import as_array, check_nonnegative, check_positive, check_psd

__all__ = [
    "process_noise",
    "ekf_predict",
    "ekf_update",
    "EKF",
    "dob_gain",
    "dob_update",
    "dob_estimate",
    "observer_error_matrix",
    "observable_subspace",
    "DisturbanceObserver",
    "joint_process_noise",
    "joint_predict",
    "JointEKF",
    "ESTIMATORS",
]

#: Estimator structures of the probabilistic loop: ``"dob"`` (the paper's EKF beside the
#: disturbance observer, :ref:`choice-observer`) and ``"joint"`` (one EKF on (x, d),
#: :class:`JointEKF`).
ESTIMATORS = ("dob", "joint")

_PSI = 2  # index of the heading in x = (x, y, psi, u, v, r)


def _check_params(p) -> USVParams:
    if not isinstance(p, USVParams):
        raise ValueError(f"p must be a USVParams instance, got {type(p).__name__}")
    return p


def _heading_rows(H: np.ndarray) -> np.ndarray:
    """Boolean mask (m,) of the rows of H (m, 6) equal to the unit vector on psi."""
    e_psi = np.zeros(NX)
    e_psi[_PSI] = 1.0
    return np.all(H == e_psi, axis=1)


def process_noise(B_d, W_d, q_floor: float = 1e-6) -> np.ndarray:
    r"""Process-noise covariance :math:`Q_w = B_d W_d B_d^T + q_{floor} I_6` (6, 6)
    (:ref:`choice-ekf-settings`).

    Parameters
    ----------
    B_d : (6, 4) array
        Discrete input (= matched disturbance) matrix of the RK4 map,
        :math:`B_d = \partial f_d/\partial F`.
    W_d : (4, 4) array
        Covariance of the thruster-channel disturbance [N^2], symmetric PSD.
    q_floor : float
        Diagonal floor (>= 0) that keeps :math:`Q_w` full rank (T has rank 3).
    """
    B_d = as_array("B_d", B_d, (NX, NF))
    W_d = check_psd("W_d", W_d, NF)
    q_floor = check_nonnegative("q_floor", q_floor)
    Q_w = B_d @ W_d @ B_d.T + q_floor * np.eye(NX)  # :ref:`choice-ekf-settings`
    return 0.5 * (Q_w + Q_w.T)


def ekf_predict(x_hat, P_hat, F, d_hat, p: USVParams, Ts: float, W_d, q_floor: float = 1e-6):
    r"""EKF prediction, paper Eqs. (27)-(28) (reconstructed, :eq:`eq-ekf-predict`,
    :ref:`choice-discretisation`, :ref:`choice-ekf-settings`).

    Parameters
    ----------
    x_hat : (6,) array
        Posterior mean :math:`\hat x_{k-1}`.
    P_hat : (6, 6) array
        Posterior covariance :math:`P_{k-1}`, symmetric PSD.
    F : (4,) array
        Thrust commanded at step k-1 [N].
    d_hat : (4,) array or None
        Disturbance estimate :math:`\hat d_{k-1}` [N] added to F (``None`` means zero).
    p : USVParams
    Ts : float
        Sampling time [s] (> 0).
    W_d : (4, 4) array
        Disturbance covariance [N^2], symmetric PSD.
    q_floor : float
        See :func:`process_noise`.

    Returns
    -------
    x_pred : (6,) array
        :math:`\hat x^-_k = f_d(\hat x_{k-1}, F + \hat d)`, one RK4 step.
    P_pred : (6, 6) array
        :math:`P^-_k = A_d P_{k-1} A_d^T + Q_w`, with :math:`A_d, B_d` the exact Jacobians of
        the RK4 map at :math:`(\hat x_{k-1}, F + \hat d)`.
    """
    p = _check_params(p)
    x_hat = as_array("x_hat", x_hat, (NX,))
    P_hat = check_psd("P_hat", P_hat, NX)
    F = as_array("F", F, (NF,))
    d_hat = np.zeros(NF) if d_hat is None else as_array("d_hat", d_hat, (NF,))
    Ts = check_positive("Ts", Ts)
    W_d = check_psd("W_d", W_d, NF)
    q_floor = check_nonnegative("q_floor", q_floor)
    return _predict(x_hat, P_hat, F + d_hat, p, Ts, W_d, q_floor)


def _predict(x_hat, P_hat, F_total, p, Ts, W_d, q_floor):
    """Eqs. (27)-(28) on validated arguments (shared by :func:`ekf_predict` and :class:`EKF`)."""
    x_pred, A_d, B_d = rk4_linearise(x_hat, F_total, p, Ts)  # Eq. (27), Jacobians Eq. (24)
    Q_w = B_d @ W_d @ B_d.T + q_floor * np.eye(NX)  # :ref:`choice-ekf-settings` (process_noise)
    P_pred = A_d @ P_hat @ A_d.T + Q_w  # Eq. (28)
    return x_pred, 0.5 * (P_pred + P_pred.T)


def ekf_update(x_pred, P_pred, y, H, R_v):
    r"""EKF correction, paper Eqs. (29)-(30) (reconstructed, :eq:`eq-ekf-update`), Joseph form.

    Parameters
    ----------
    x_pred : (6,) array
        Predicted mean :math:`\hat x^-_k`.
    P_pred : (6, 6) array
        Predicted covariance :math:`P^-_k`, symmetric PSD.
    y : (m,) array
        Measurement :math:`y_k = H x_k + v_k`.
    H : (m, 6) array or None
        Measurement matrix; ``None`` means full-state measurement :math:`I_6`
        (:ref:`choice-ekf-settings`). The innovation of every row equal to the unit vector on psi is
        wrapped to (-pi, pi].
    R_v : (m, m) array
        Measurement-noise covariance, symmetric PSD with :math:`S` positive definite.

    Returns
    -------
    x_hat : (6,) array
        :math:`\hat x_k = \hat x^-_k + K_{kf}\,\nu_k`.
    P_hat : (6, 6) array
        Joseph form :math:`(I - K_{kf}H)P^-_k(I - K_{kf}H)^T + K_{kf}R_vK_{kf}^T`; equal to
        :math:`(I - K_{kf}H)P^-_k` for the optimal gain, but symmetric PSD by construction.
    K_kf : (6, m) array
        Kalman gain :math:`P^-_k H^T S^{-1}` (from a Cholesky solve, no inverse).
    innovation : (m,) array
        :math:`\nu_k = y_k - H\hat x^-_k` (heading rows wrapped).
    S : (m, m) array
        Innovation covariance :math:`H P^-_k H^T + R_v`.
    """
    x_pred = as_array("x_pred", x_pred, (NX,))
    P_pred = check_psd("P_pred", P_pred, NX)
    H = np.eye(NX) if H is None else as_array("H", H, (None, NX))
    m = H.shape[0]
    y = as_array("y", y, (m,))
    R_v = check_psd("R_v", R_v, m)
    return _update(x_pred, P_pred, y, H, R_v, _heading_rows(H))


def _update(x_pred, P_pred, y, H, R_v, rows):
    """Eqs. (29)-(30) on validated arguments; ``rows`` (m,) marks the heading rows of H."""
    innovation = y - H @ x_pred  # nu_k = y_k - H x^-_k
    innovation[rows] = wrap_angle(innovation[rows])  # heading innovation in (-pi, pi]
    S = H @ P_pred @ H.T + R_v  # S_k = H P^- H^T + R_v
    S = 0.5 * (S + S.T)
    try:
        chol = scipy.linalg.cho_factor(S)
    except np.linalg.LinAlgError as exc:
        raise ValueError(
            "R_v must make S = H P_pred H^T + R_v positive definite (S is singular)"
        ) from exc
    K_kf = scipy.linalg.cho_solve(chol, H @ P_pred).T  # Eq. (29): K = P^- H^T S^-1
    x_hat = x_pred + K_kf @ innovation  # Eq. (30), mean
    I_KH = np.eye(x_pred.shape[0]) - K_kf @ H
    P_hat = I_KH @ P_pred @ I_KH.T + K_kf @ R_v @ K_kf.T  # Eq. (30), Joseph form
    return x_hat, 0.5 * (P_hat + P_hat.T), K_kf, innovation, S


class EKF:
    r"""Thin stateful EKF around :func:`ekf_predict` and :func:`ekf_update` (:eq:`eq-ekf-update`,
    :ref:`choice-ekf-settings`).

    Parameters
    ----------
    p : USVParams
    Ts : float
        Sampling time [s] (> 0).
    W_d : (4, 4) array
        Disturbance covariance [N^2] used in :math:`Q_w`.
    R_v : (m, m) array
        Measurement-noise covariance.
    H : (m, 6) array or None
        Measurement matrix (``None``: :math:`I_6`).
    q_floor : float
        See :func:`process_noise`.

    Attributes
    ----------
    x_hat : (6,) array or None
        Current posterior mean (``None`` before the first measurement).
    P_hat : (6, 6) array or None
        Current posterior covariance.
    nis : float
        Normalised innovation squared :math:`\nu^T S^{-1}\nu` of the last update (NaN when the
        last step was the measurement initialisation).
    K_kf, innovation, S :
        Gain, innovation and innovation covariance of the last update.

    Notes
    -----
    Call :meth:`step` once per sample with the measurement :math:`y_k`, the thrust
    :math:`F_{k-1}` commanded at the previous step and the estimate :math:`\hat d_{k-1}` used with
    it. The first call after construction or :meth:`reset` does no prediction: without a prior it
    initialises :math:`\hat x_0 = H^{-1}y_0`, :math:`P_0 = H^{-1}R_vH^{-T}` (for :math:`H = I_6`:
    :math:`\hat x_0 = y_0`, :math:`P_0 = R_v`, :ref:`choice-ekf-settings`); with a prior from
    ``reset(x0, P0)`` (the belief about :math:`x_0` before :math:`y_0`) it performs only the
    correction with :math:`y_0`.
    """

    def __init__(self, p: USVParams, Ts: float, W_d, R_v, H=None, q_floor: float = 1e-6):
        self.p = _check_params(p)
        self.Ts = check_positive("Ts", Ts)
        self.W_d = check_psd("W_d", W_d, NF)
        self.H = np.eye(NX) if H is None else as_array("H", H, (None, NX))
        self.R_v = check_psd("R_v", R_v, self.H.shape[0])
        self._rows = _heading_rows(self.H)
        self.q_floor = check_nonnegative("q_floor", q_floor)
        self.reset()

    def reset(self, x0=None, P0=None) -> None:
        """Forget the estimate; optionally set a prior (x0 (6,), P0 (6, 6)) for the first step."""
        if (x0 is None) != (P0 is None):
            raise ValueError("x0 and P0 must be given together (or neither)")
        self.x_hat = None if x0 is None else as_array("x0", x0, (NX,)).copy()
        self.P_hat = None if P0 is None else check_psd("P0", P0, NX)
        self._first = True
        self.nis = float("nan")
        self.K_kf = self.innovation = self.S = None

    def _initialise(self, y: np.ndarray) -> None:
        m = self.H.shape[0]
        if m != NX or np.linalg.matrix_rank(self.H) < NX:
            raise ValueError(
                "H must be square and invertible (6, 6) to initialise from y; call reset(x0, P0)"
            )
        H_inv = np.linalg.inv(self.H)
        self.x_hat = H_inv @ y  # :ref:`choice-ekf-settings`: x_hat_0 = y_0 for H = I
        P0 = H_inv @ self.R_v @ H_inv.T  # :ref:`choice-ekf-settings`: P_0 = R_v for H = I
        self.P_hat = 0.5 * (P0 + P0.T)

    def step(self, y, F_prev=None, d_hat_prev=None):
        """Process the measurement ``y`` (m,); return copies of (x_hat (6,), P_hat (6, 6)).

        ``F_prev`` (4,) is required from the second call on; ``d_hat_prev`` (4,) defaults to 0.
        """
        y = as_array("y", y, (self.H.shape[0],))
        if self._first and self.x_hat is None:
            self._initialise(y)
            self._first = False
            self.nis = float("nan")
            return self.x_hat.copy(), self.P_hat.copy()
        if self._first:
            x_pred, P_pred = self.x_hat, self.P_hat  # prior given to reset()
        else:
            if F_prev is None:
                raise ValueError("F_prev (4,) is required once the filter has an estimate")
            F_total = as_array("F_prev", F_prev, (NF,))
            if d_hat_prev is not None:
                F_total = F_total + as_array("d_hat_prev", d_hat_prev, (NF,))
            x_pred, P_pred = _predict(
                self.x_hat, self.P_hat, F_total, self.p, self.Ts, self.W_d, self.q_floor
            )
        self._first = False
        self.x_hat, self.P_hat, self.K_kf, self.innovation, self.S = _update(
            x_pred, P_pred, y, self.H, self.R_v, self._rows
        )
        self.nis = float(self.innovation @ np.linalg.solve(self.S, self.innovation))
        return self.x_hat.copy(), self.P_hat.copy()

    def nees(self, x_true) -> float:
        r"""Normalised estimation error squared :math:`e^TP^{-1}e`, :math:`e = x - \hat x`
        (heading error wrapped to (-pi, pi])."""
        if self.x_hat is None:
            raise ValueError("nees needs an estimate: call step(y) first")
        e = as_array("x_true", x_true, (NX,)) - self.x_hat
        e[_PSI] = wrap_angle(e[_PSI])
        return float(e @ np.linalg.solve(self.P_hat, e))


def dob_gain(p: USVParams, tau: float) -> np.ndarray:
    r"""Observer gain :math:`L_{dob} = \tfrac1\tau (B^d_c)^+` (4, 6) (:ref:`choice-observer`).

    :math:`B^d_c = [0; M^{-1}T]` has full column rank 3 on its rows 4-6, so
    :math:`(B^d_c)^+ = [0_{4\times3},\ T^+M]` and :math:`L B^d_c = \tfrac1\tau\Pi_{row(T)}`.
    ``tau`` is the time constant [s] (> 0).
    """
    p = _check_params(p)
    tau = check_positive("tau", tau)
    # :ref:`choice-observer`: L = (1/tau) pinv(B^d_c)
    return np.linalg.pinv(disturbance_matrix(p)) / tau


def observable_subspace(p: USVParams) -> np.ndarray:
    r"""Orthonormal basis U (4, 3) of row(T) = orth(T^T), the subspace :math:`\hat d` lives in
    (:ref:`choice-observer`); its complement null(T) is spanned by (1, -1, -W/L, W/L)."""
    return scipy.linalg.orth(thruster_matrix(_check_params(p)).T)


def observer_error_matrix(p: USVParams, Ts: float, tau: float) -> np.ndarray:
    r"""Error-dynamics matrix :math:`\Lambda = I_4 - T_s L_{dob} B^d_c` (4, 4)
    (:ref:`choice-observer`).

    :math:`\Lambda = I - \tfrac{T_s}{\tau}\Pi_{row(T)}`: eigenvalue 1 on null(T) (once) and
    :math:`1 - T_s/\tau` on U = row(T) (three times); stable on U for :math:`T_s < 2\tau`.
    """
    Ts = check_positive("Ts", Ts)
    return np.eye(NF) - Ts * dob_gain(p, tau) @ disturbance_matrix(p)


def dob_update(z, y, F, L_dob, p: USVParams, Ts: float) -> np.ndarray:
    r"""One Euler step of the observer state, paper Eq. (32) (reconstructed,
    :ref:`choice-observer`):

    .. math::

        z_{k+1} = z_k - T_s L\big(B^d_c(z_k + L y_k) + f_c(y_k, F_k)\big),

    with :math:`f_c` = :func:`~pmpc_edu.model.dynamics` without disturbance.

    Parameters
    ----------
    z : (4,) array
        Observer state :math:`z_k`.
    y : (6,) array
        Measurement :math:`y_k` (only the velocities enter: the first three columns of L are 0).
    F : (4,) array
        Thrust :math:`F_k` commanded at step k [N].
    L_dob : (4, 6) array
        Gain from :func:`dob_gain`.
    p : USVParams
    Ts : float
        Sampling time [s] (> 0).

    Returns
    -------
    z_next : (4,) array

    Notes
    -----
    For a constant disturbance d, with :math:`\tilde d_k = \hat d_k - d` and
    :math:`\delta_k = y_{k+1} - y_k - T_s(f_c(y_k, F_k) + B^d_c d)` the one-step error of Euler
    against the plant, the error obeys exactly

    .. math::

        \tilde d_{k+1} = \Lambda\tilde d_k + L\delta_k,\qquad
        \Lambda = I - T_s L B^d_c = I - \tfrac{T_s}{\tau}\Pi_{row(T)} .

    On U = orth(T^T) the error contracts by :math:`1 - T_s/\tau` per step: noise-free and
    :math:`\delta = 0`, :math:`|U^T\tilde d_k| \le (1 - T_s/\tau)^k|U^T\tilde d_0|`; otherwise add
    :math:`\sum_j (1 - T_s/\tau)^{k-1-j}|L\delta_j|` (the Euler-vs-RK4 discretisation error, small
    in steady motion). On null(T) the eigenvalue is 1: that component of d is unobservable and
    :math:`\hat d` never acquires one (it starts at 0 and every increment lies in range(L) =
    row(T)). Velocity noise enters :math:`\hat d` with gain up to :math:`\|L\|` (35 N per m/s for
    the :ref:`choice-calibration` vehicle): keep :math:`\sigma_{vel} \le 0.01` m/s
    (:ref:`choice-observer`).
    """
    p = _check_params(p)
    z = as_array("z", z, (NF,))
    y = as_array("y", y, (NX,))
    F = as_array("F", F, (NF,))
    L_dob = as_array("L_dob", L_dob, (NF, NX))
    Ts = check_positive("Ts", Ts)
    B_c = disturbance_matrix(p)  # B^d_c = [0; M^-1 T]
    return z - Ts * L_dob @ (B_c @ (z + L_dob @ y) + dynamics(y, F, None, p))  # Eq. (32)


def dob_estimate(z, y, L_dob) -> np.ndarray:
    r"""Disturbance estimate :math:`\hat d_k = z_k + L y_k` (4,), paper Eq. (33) (reconstructed,
    :ref:`choice-observer`). ``z`` (4,), ``y`` (6,), ``L_dob`` (4, 6)."""
    z = as_array("z", z, (NF,))
    y = as_array("y", y, (NX,))
    L_dob = as_array("L_dob", L_dob, (NF, NX))
    return z + L_dob @ y  # Eq. (33)


class DisturbanceObserver:
    r"""Thin stateful disturbance observer around :func:`dob_update` (:eq:`eq-dob`,
    :ref:`choice-observer`, :ref:`choice-ekf-settings`).

    Parameters
    ----------
    p : USVParams
    Ts : float
        Sampling time [s] (> 0).
    tau : float
        Time constant [s] (> 0); the error on U contracts by 1 - Ts/tau per step.

    Attributes
    ----------
    L_dob : (4, 6) array
        Gain (1/tau) pinv(B^d_c).
    z : (4,) array or None
        Observer state :math:`z_k` (``None`` before the first measurement).
    d_hat : (4,) array
        Current estimate :math:`\hat d_k` [N] (0 before and at the first measurement).

    Notes
    -----
    Initialisation (:ref:`choice-ekf-settings`, :math:`\hat d_0 = 0`): on the first measurement
    :math:`z_0 = -L y_0`, so :math:`\hat d_0 = z_0 + L y_0 = 0`. Each later call first advances
    :math:`z_{k-1} \to z_k` with the *previous* measurement :math:`y_{k-1}` and the thrust
    :math:`F_{k-1}` commanded at the previous step, then returns :math:`\hat d_k = z_k + L y_k`,
    so the estimate is available before the controller computes :math:`F_k`.
    """

    def __init__(self, p: USVParams, Ts: float, tau: float = 0.5):
        self.p = _check_params(p)
        self.Ts = check_positive("Ts", Ts)
        self.tau = check_positive("tau", tau)
        self.L_dob = dob_gain(p, self.tau)
        self.reset()

    def reset(self) -> None:
        """Forget the observer state; the next :meth:`update` initialises it."""
        self.z = None
        self.d_hat = np.zeros(NF)
        self._y_prev = None

    def update(self, y_k, F_prev=None) -> np.ndarray:
        """Process ``y_k`` (6,) with ``F_prev`` (4,) (required from the second call on); return
        a copy of d_hat (4,)."""
        y_k = as_array("y_k", y_k, (NX,))
        if self._y_prev is None:
            self.z = -self.L_dob @ y_k  # d_hat_0 = 0 (:ref:`choice-ekf-settings`)
        else:
            if F_prev is None:
                raise ValueError("F_prev (4,) is required after the first measurement")
            self.z = dob_update(self.z, self._y_prev, F_prev, self.L_dob, self.p, self.Ts)
        self._y_prev = y_k.copy()
        self.d_hat = dob_estimate(self.z, y_k, self.L_dob)  # Eq. (33)
        return self.d_hat.copy()


# ---------------------------------------------------------------------- obstacle tracking


def cv_transition(dt: float, q: float) -> tuple:
    """Transition matrix F (4, 4) and process noise Q (4, 4) of the constant-velocity model
    over ``dt`` with white-noise acceleration PSD ``q`` (:eq:`eq-cv-tracker`)."""
    dt, q = check_positive("dt", dt), check_nonnegative("q", q)
    I2 = np.eye(2)
    F = np.block([[I2, dt * I2], [np.zeros((2, 2)), I2]])
    Q = q * np.block([[dt**3 / 3 * I2, dt**2 / 2 * I2], [dt**2 / 2 * I2, dt * I2]])
    return F, Q


def cv_predict(z, P, dt: float, q: float) -> tuple:
    """Kalman prediction of a constant-velocity track over ``dt``: (z (4,), P (4, 4))."""
    F, Q = cv_transition(dt, q)
    return F @ z, F @ P @ F.T + Q


def cv_update(z, P, y, sigma_p: float) -> tuple:
    """Kalman correction with a position measurement y (2,) of standard deviation sigma_p
    (Joseph form)."""
    H = np.hstack([np.eye(2), np.zeros((2, 2))])
    S = H @ P @ H.T + sigma_p**2 * np.eye(2)
    K = np.linalg.solve(S, H @ P).T
    IKH = np.eye(4) - K @ H
    P_new = IKH @ P @ IKH.T + sigma_p**2 * K @ K.T
    return z + K @ (np.asarray(y, float) - H @ z), 0.5 * (P_new + P_new.T)


class ObstacleTracker:
    r"""Constant-velocity Kalman filters for a list of obstacles (:eq:`eq-cv-tracker`).

    The state of an obstacle is :math:`z = (p, v) \in \mathbb R^4` (NED position and velocity);
    its motion is constant velocity driven by continuous white-noise acceleration of power spectral
    density q [m^2/s^3] on each axis, and only the position is measured:

    .. math::

        z_{k+1} &= \begin{bmatrix} I & \Delta t I\\ 0 & I\end{bmatrix} z_k + w_k,\quad
        w_k \sim \mathcal N\Big(0,\ q\begin{bmatrix}\Delta t^3/3\, I & \Delta t^2/2\, I\\
        \Delta t^2/2\, I & \Delta t\, I\end{bmatrix}\Big),\\
        y_k &= p_k + e_k,\quad e_k \sim \mathcal N(0, \sigma_p^2 I).

    The filter starts at the first measurement with zero velocity and covariance
    blkdiag(:math:`\sigma_p^2 I, \sigma_{v,0}^2 I`). Its estimate is handed to the controller as an
    :class:`~pmpc_edu.obstacles.Obstacle` whose ``epoch`` is the time of the update, so the
    controller predicts the mean :math:`\hat p + \hat v (t_i - t)` and the covariance
    (:meth:`~pmpc_edu.obstacles.Obstacle.covariance_at`, with the process noise) at every
    stage.

    Parameters
    ----------
    obstacles : sequence of Obstacle
        The obstacles to track (name, radius, gain and margin are copied to the estimates;
        their true positions and velocities are *not* used).
    position_sd : float
        Standard deviation of a position measurement [m] (> 0).
    accel_psd : float
        Power spectral density q of the white-noise acceleration of the model [m^2/s^3] (>= 0).
    initial_velocity_sd : float
        Prior standard deviation of the velocity at the first measurement [m/s] (> 0).
    """

    def __init__(self, obstacles, position_sd: float, accel_psd: float,
                 initial_velocity_sd: float):
        from .obstacles import Obstacle

        self.templates = tuple(obstacles)
        if not all(isinstance(o, Obstacle) for o in self.templates):
            raise ValueError("obstacles must be a sequence of Obstacle")
        self.position_sd = check_positive("position_sd", position_sd)
        self.accel_psd = check_nonnegative("accel_psd", accel_psd)
        self.initial_velocity_sd = check_positive("initial_velocity_sd", initial_velocity_sd)
        self.reset()

    def reset(self) -> None:
        """Forget every track."""
        self.z = [None] * len(self.templates)
        self.P = [None] * len(self.templates)
        self.t = None

    def update(self, t: float, measurements) -> tuple:
        """Predict every track to time t, correct it with its position measurement and return
        the estimates as Obstacles (epoch t, covariances set).

        Parameters
        ----------
        t : float
            Time of the measurements [s] (not before the previous update).
        measurements : (n_o, 2) array
            Measured positions, in the order of the tracked obstacles.
        """
        t = float(t)
        y = as_array("measurements", measurements, (len(self.templates), 2))
        if self.t is not None and t < self.t:
            raise ValueError(f"t must be >= the previous update time {self.t}, got {t}")
        for o in range(len(self.templates)):
            if self.z[o] is None:
                self.z[o] = np.concatenate([y[o], np.zeros(2)])
                self.P[o] = np.diag([self.position_sd**2] * 2 + [self.initial_velocity_sd**2] * 2)
                continue
            if t > self.t:
                self.z[o], self.P[o] = cv_predict(self.z[o], self.P[o], t - self.t,
                                                  self.accel_psd)
            self.z[o], self.P[o] = cv_update(self.z[o], self.P[o], y[o], self.position_sd)
        self.t = t
        return self.estimates()

    def estimates(self) -> tuple:
        """The current estimates as Obstacles (empty before the first update)."""
        import dataclasses

        if self.t is None:
            return ()
        return tuple(
            dataclasses.replace(ob, position=z[:2], velocity=z[2:], position_cov=P[:2, :2],
                                velocity_cov=P[2:, 2:], cross_cov=P[:2, 2:], epoch=self.t,
                                accel_psd=self.accel_psd)
            for ob, z, P in zip(self.templates, self.z, self.P, strict=True)
        )


__all__ += ["cv_transition", "cv_predict", "cv_update", "ObstacleTracker"]


# ----------------------------------------------------------------------------- joint (x, d) EKF
def joint_process_noise(B_d, W_d, U, q_d: float, q_floor: float = 1e-6) -> np.ndarray:
    r"""Process noise of the joint filter on :math:`(x, c)`, :math:`d = Uc` (9, 9):
    :math:`\mathrm{blkdiag}(B_dW_dB_d^T + q_{floor}I_6,\ q_d I_3)`.

    ``B_d`` (6, 4), ``W_d`` (4, 4) [N^2], ``U`` (4, 3) orthonormal basis of row(T), ``q_d``
    (>= 0) the random-walk variance of each coordinate of c per step [N^2], ``q_floor`` (>= 0).
    """
    B_d = as_array("B_d", B_d, (NX, NF))
    W_d = check_psd("W_d", W_d, NF)
    U = as_array("U", U, (NF, None))
    q_d = check_nonnegative("q_d", q_d)
    q_floor = check_nonnegative("q_floor", q_floor)
    nc = U.shape[1]
    Q = np.zeros((NX + nc, NX + nc))
    Q[:NX, :NX] = B_d @ W_d @ B_d.T + q_floor * np.eye(NX)
    Q[NX:, NX:] = q_d * np.eye(nc)
    return 0.5 * (Q + Q.T)


def joint_predict(x_hat, c_hat, P, F, U, p: USVParams, Ts: float, W_d, q_d: float,
                  q_floor: float = 1e-6):
    r"""Prediction of the joint EKF on :math:`(x, c)` with :math:`d = Uc` a random walk
    (:ref:`choice-consistent-covariance`):

    .. math::

        \hat x^- = f_d(\hat x, F + U\hat c),\quad \hat c^- = \hat c,\quad
        P^- = \Phi P \Phi^T + Q,\quad
        \Phi = \begin{bmatrix} A_d & B_dU \\ 0 & I \end{bmatrix},

    :math:`A_d, B_d` the exact RK4 Jacobians at :math:`(\hat x, F + U\hat c)` and Q from
    :func:`joint_process_noise`. Returns ``(x_pred (6,), c_pred (3,), P_pred (9, 9))``.
    """
    p = _check_params(p)
    x_hat = as_array("x_hat", x_hat, (NX,))
    U = as_array("U", U, (NF, None))
    c_hat = as_array("c_hat", c_hat, (U.shape[1],))
    P = check_psd("P", P, NX + U.shape[1])
    F = as_array("F", F, (NF,))
    return _joint_predict(x_hat, c_hat, P, F, U, p, check_positive("Ts", Ts),
                          check_psd("W_d", W_d, NF), check_nonnegative("q_d", q_d),
                          check_nonnegative("q_floor", q_floor))


def _joint_predict(x_hat, c_hat, P, F, U, p, Ts, W_d, q_d, q_floor):
    x_pred, A_d, B_d = rk4_linearise(x_hat, F + U @ c_hat, p, Ts)
    nc = U.shape[1]
    Phi = np.eye(NX + nc)
    Phi[:NX, :NX] = A_d
    Phi[:NX, NX:] = B_d @ U
    Q = np.zeros_like(Phi)
    Q[:NX, :NX] = B_d @ W_d @ B_d.T + q_floor * np.eye(NX)
    Q[NX:, NX:] = q_d * np.eye(nc)
    P_pred = Phi @ P @ Phi.T + Q
    return x_pred, c_hat.copy(), 0.5 * (P_pred + P_pred.T)


class JointEKF:
    r"""One EKF that estimates the state and the disturbance mean jointly
    (:ref:`choice-consistent-covariance`).

    The filter state is :math:`(x, c) \in \mathbb R^{9}` with :math:`\hat d = U\hat c`, U (4, 3)
    an orthonormal basis of row(T) (:func:`observable_subspace`): only :math:`T d` acts on the
    hull, so the null(T) component of d is unobservable and is not carried (the disturbance
    observer's estimate lives in the same subspace, :ref:`choice-observer`). c is a random walk
    with variance ``q_d`` per step and coordinate; the per-step fluctuation
    :math:`w_k \sim (0, W_d)` enters x through :math:`B_d` as in the EKF. The measurement is
    :math:`y = Hx + v` (H acts on x only).

    Why a joint filter rather than the observer's error covariance propagated: the covariance
    that tightens the constraints needs the *joint* error covariance of :math:`(\hat x, \hat d)`
    (the estimate errors are correlated: both are driven by the same velocity measurements). The
    EKF and the observer are separate recursions and neither tracks that cross-covariance; one
    filter on the augmented state gives it by construction, and its :math:`\hat d` is the
    minimum-variance estimate, so far less measurement noise reaches the thrust through
    :math:`F_{ref} = -\hat d` than with the observer's gain :math:`\|L_{dob}\|`.

    Parameters
    ----------
    p : USVParams
    Ts : float
        Sampling time [s] (> 0).
    W_d : (4, 4) array
        Covariance of the per-step disturbance [N^2].
    R_v : (m, m) array
        Measurement-noise covariance.
    q_d : float
        Random-walk variance of the disturbance mean per step [N^2] (>= 0). 0, the default, is
        the plant's model (a constant mean, :ref:`choice-noise`), and only then is ``P`` the
        covariance of the error the plant realises: with q_d > 0 on a constant mean it is the
        error covariance of the filter's own model, larger (on ``speedbox``, q_d = 1e-4 made
        the one-step velocity variance 8-10 % too large; :ref:`choice-consistent-covariance`).
    P_d0 : float
        Initial variance of each coordinate of c [N^2] (> 0): how little is known of the current
        before the first measurement (:math:`\hat d_0 = 0`).
    H : (m, 6) array or None
        Measurement matrix (``None``: :math:`I_6`).
    q_floor : float
        See :func:`process_noise`.

    Attributes
    ----------
    x_hat (6,), c_hat (3,), P (9, 9) : the estimate in filter coordinates.
    U : (4, 3) array
        Basis of row(T), :math:`\hat d = U\hat c`.
    """

    def __init__(self, p: USVParams, Ts: float, W_d, R_v, q_d: float = 0.0,
                 P_d0: float = 100.0, H=None, q_floor: float = 1e-6):
        self.p = _check_params(p)
        self.Ts = check_positive("Ts", Ts)
        self.W_d = check_psd("W_d", W_d, NF)
        self.H = np.eye(NX) if H is None else as_array("H", H, (None, NX))
        self.R_v = check_psd("R_v", R_v, self.H.shape[0])
        self.q_d = check_nonnegative("q_d", q_d)
        self.P_d0 = check_positive("P_d0", P_d0)
        self.q_floor = check_nonnegative("q_floor", q_floor)
        self.U = observable_subspace(p)
        nc = self.U.shape[1]
        self._H_aug = np.hstack([self.H, np.zeros((self.H.shape[0], nc))])
        self._rows = _heading_rows(self.H)
        self._E = np.zeros((NX + NF, NX + nc))  # (x, c) -> (x, d)
        self._E[:NX, :NX] = np.eye(NX)
        self._E[NX:, NX:] = self.U
        self.reset()

    def reset(self) -> None:
        """Forget the estimate; the next :meth:`step` initialises from its measurement."""
        self.x_hat = self.c_hat = self.P = None
        self.nis = float("nan")

    @property
    def d_hat(self) -> np.ndarray:
        """Disturbance-mean estimate :math:`U\\hat c` (4,) [N] (0 before the first step)."""
        return np.zeros(NF) if self.c_hat is None else self.U @ self.c_hat

    @property
    def P_joint(self) -> np.ndarray:
        r"""Error covariance of :math:`(\hat x, \hat d)` (10, 10) in (x, d) coordinates (its d
        block has rank 3, on row(T)); what the controller's ``step`` takes as ``P_hat``."""
        P = self._E @ self.P @ self._E.T
        return 0.5 * (P + P.T)

    def step(self, y, F_prev=None):
        """Process ``y`` (m,) with the thrust ``F_prev`` (4,) commanded at the previous step
        (required from the second call on). Returns ``(x_hat (6,), P_joint (10, 10),
        d_hat (4,))``."""
        y = as_array("y", y, (self.H.shape[0],))
        nc = self.U.shape[1]
        if self.x_hat is None:
            if self.H.shape[0] != NX or np.linalg.matrix_rank(self.H) < NX:
                raise ValueError("H must be square and invertible (6, 6) to initialise from y")
            H_inv = np.linalg.inv(self.H)
            self.x_hat = H_inv @ y
            self.c_hat = np.zeros(nc)  # d_hat_0 = 0 (choice-ekf-settings)
            self.P = np.zeros((NX + nc, NX + nc))
            self.P[:NX, :NX] = H_inv @ self.R_v @ H_inv.T
            self.P[NX:, NX:] = self.P_d0 * np.eye(nc)
            return self.x_hat.copy(), self.P_joint, self.d_hat
        if F_prev is None:
            raise ValueError("F_prev (4,) is required once the filter has an estimate")
        F_prev = as_array("F_prev", F_prev, (NF,))
        x_pred, c_pred, P_pred = _joint_predict(self.x_hat, self.c_hat, self.P, F_prev, self.U,
                                                self.p, self.Ts, self.W_d, self.q_d,
                                                self.q_floor)
        z_pred = np.concatenate([x_pred, c_pred])
        z, self.P, _, innov, S = _update(z_pred, P_pred, y, self._H_aug, self.R_v, self._rows)
        self.x_hat, self.c_hat = z[:NX], z[NX:]
        self.nis = float(innov @ np.linalg.solve(S, innov))
        return self.x_hat.copy(), self.P_joint, self.d_hat
