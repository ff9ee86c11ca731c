"""Configuration dataclasses: vehicle, noise, estimator and controller settings.

All are frozen and validated in ``__post_init__``; derive variations with
:func:`dataclasses.replace`. Vectors and matrices are stored as read-only numpy arrays.
Which numbers are the paper's and which are placeholders is recorded in the scenario files
(``pmpc_edu/scenarios/*.toml``), not here: these classes hold values, whatever their source.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .validation import (
    as_array,
    check_eps,
    check_finite,
    check_limited,
    check_nonnegative,
    check_positive,
    check_psd,
    frozen_array,
)

__all__ = ["USVParams", "NoiseParams", "EstimatorParams", "MPCConfig", "ObstacleNoise", "NX",
           "NF"]

# : Number of states x = (x, y, psi, u, v, r) and of thrusters F = (F1, F2, F3, F4)
# (:ref:`choice-names`).
NX, NF = 6, 4


@dataclass(frozen=True)
class USVParams:
    """Rigid-body parameters of the 3-DOF, four-thruster USV (:eq:`eq-kinetics`,
    :eq:`eq-thruster-map`, :ref:`choice-calibration`).

    Attributes
    ----------
    m : float
        Mass [kg] (> 0).
    Izz : float
        Yaw moment of inertia [kg m^2] (> 0).
    d_u, d_v, d_r : float
        Linear damping, positive coefficients d_u = -X_u [N s/m], d_v = -Y_v [N s/m],
        d_r = -N_r [N m s] (> 0).
    L_hull, W_hull : float
        Hull length and width [m] (> 0); the lever arms of the thrusters (:ref:`choice-names`).
    d_vr, d_rv : float
        Optional off-diagonal damping -Y_r and -N_v (default 0, :eq:`eq-kinetics`).
    """

    m: float
    Izz: float
    d_u: float
    d_v: float
    d_r: float
    L_hull: float
    W_hull: float
    d_vr: float = 0.0
    d_rv: float = 0.0

    def __post_init__(self):
        for name in ("m", "Izz", "d_u", "d_v", "d_r", "L_hull", "W_hull"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        for name in ("d_vr", "d_rv"):
            object.__setattr__(self, name, check_finite(name, getattr(self, name)))

    @property
    def M(self) -> np.ndarray:
        """Rigid-body inertia matrix diag(m, m, Izz) (x_g = y_g = 0, no added mass)."""
        return np.diag([self.m, self.m, self.Izz])

    @property
    def D(self) -> np.ndarray:
        """Linear damping matrix (positive definite diagonal plus optional coupling)."""
        return np.array(
            [[self.d_u, 0.0, 0.0], [0.0, self.d_v, self.d_vr], [0.0, self.d_rv, self.d_r]]
        )

    @property
    def r_A(self) -> float:
        """Ego radius 1/2 sqrt(L^2 + W^2) [m], the circle that covers the hull
        (:ref:`choice-paper-obstacles`)."""
        return 0.5 * float(np.hypot(self.L_hull, self.W_hull))


@dataclass(frozen=True)
class NoiseParams:
    """Thruster-channel disturbance and measurement noise (:ref:`choice-ekf-settings`,
    :ref:`choice-noise`).

    Attributes
    ----------
    d_mean : (4,) array
        Mean of the thruster-channel disturbance d [N] (paper: -7.5 on every thruster).
    W_d : (4, 4) array
        Covariance of d [N^2] (paper: variance 0.1 on every thruster), symmetric PSD.
    R_v : (6, 6) array
        Measurement-noise covariance of y = x + v, symmetric PSD.
    """

    d_mean: np.ndarray
    W_d: np.ndarray
    R_v: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "d_mean", frozen_array(as_array("d_mean", self.d_mean, (NF,))))
        object.__setattr__(self, "W_d", frozen_array(check_psd("W_d", self.W_d, NF)))
        object.__setattr__(self, "R_v", frozen_array(check_psd("R_v", self.R_v, NX)))


@dataclass(frozen=True)
class EstimatorParams:
    """EKF and disturbance-observer settings (:ref:`choice-observer`, :ref:`choice-ekf-settings`).

    Attributes
    ----------
    tau_dob : float
        Time constant of the disturbance observer [s] (> 0); gain L_dob = (1/tau) pinv(B^d_c).
    q_floor : float
        Small diagonal added to the EKF process noise Q_w = B^d W_d B^dT + q_floor I (>= 0).
    model : {"dob", "joint"}
        Estimator structure of the probabilistic loop: ``"dob"`` the paper's EKF beside the
        disturbance observer (:ref:`choice-observer`); ``"joint"`` one EKF on (x, d)
        (:class:`pmpc_edu.estimation.JointEKF`), whose joint covariance the controller
        propagates with the estimator in the loop (:ref:`choice-consistent-covariance`).
    q_d : float
        ``"joint"``: random-walk variance of the disturbance mean per step [N^2] (>= 0); 0
        (default) models the mean as constant, as the plant has it (:ref:`choice-noise`), so the
        filter's covariance is that of the error realised (:ref:`choice-consistent-covariance`).
    P_d0 : float
        ``"joint"``: initial variance of the disturbance estimate [N^2] (> 0).
    """

    tau_dob: float = 0.5
    q_floor: float = 1e-6
    model: str = "dob"
    q_d: float = 0.0
    P_d0: float = 100.0

    def __post_init__(self):
        object.__setattr__(self, "tau_dob", check_positive("tau_dob", self.tau_dob))
        object.__setattr__(self, "q_floor", check_nonnegative("q_floor", self.q_floor))
        if self.model not in ("dob", "joint"):
            raise ValueError(f"model must be 'dob' or 'joint', got {self.model!r}")
        object.__setattr__(self, "q_d", check_nonnegative("q_d", self.q_d))
        object.__setattr__(self, "P_d0", check_positive("P_d0", self.P_d0))


@dataclass(frozen=True)
class MPCConfig:
    """Settings of the SQP-MPC (:ref:`choice-calibration`, :ref:`choice-du-augmentation`).

    Attributes
    ----------
    N : int
        Prediction horizon in steps (>= 1).
    Ts : float
        Sampling time [s] (> 0; paper 0.1 s).
    Q : (6,) array
        Diagonal stage weight on the state error (>= 0).
    R : (4,) array
        Diagonal weight on the thrust increments dF (> 0).
    F_max : float
        Nominal thrust bound ``|F_i| <= F_max`` [N] (> 0).
    eps : float
        Violation probability of each chance constraint, 0 < eps < 1 (paper 0.1).
    max_iter : int
        Maximum SQP iterations per control step (>= 1).
    tol : float
        SQP stops when ``max |U - U_bar| < tol`` [N] (> 0).
    trust_region : float
        Half-width of the box ``|U - U_bar| <= trust_region`` [N] (> 0).
    terminal_eps : float
        Young coefficient of the scaled Riccati terminal weight (:eq:`eq-terminal-dare`, (59a)); 0
        gives the plain DARE, which leaves the unweighted null(T) thrust mode marginal (>= 0;
        default 0.05).
    vo_horizon : float
        Time horizon tau of the velocity-obstacle test [s] (> 0): an encounter whose time to
        collision exceeds it is inactive in every obstacle form that uses the test. Default
        5 s, a placeholder of about three horizons N Ts (the hinge can act only within N Ts of
        contact, so any tau >= N Ts leaves it unchanged, while a distant or overtaking obstacle
        with t_c of minutes no longer counts).
    """

    N: int = 15
    Ts: float = 0.1
    Q: np.ndarray = field(default_factory=lambda: np.array([10.0, 10.0, 5.0, 10.0, 30.0, 0.1]))
    R: np.ndarray = field(default_factory=lambda: np.full(NF, 6.0))
    F_max: float = 30.0
    eps: float = 0.1
    max_iter: int = 3
    tol: float = 1e-3
    trust_region: float = 10.0
    terminal_eps: float = 0.05
    vo_horizon: float = 5.0

    def __post_init__(self):
        object.__setattr__(self, "N", check_limited("N", self.N, "N"))
        object.__setattr__(self, "max_iter", check_limited("max_iter", self.max_iter, "max_iter"))
        object.__setattr__(self, "Ts", check_positive("Ts", self.Ts))
        Q = as_array("Q", self.Q, (NX,))
        if np.any(Q < 0):
            raise ValueError("Q must be >= 0 element-wise")
        R = as_array("R", self.R, (NF,))
        if np.any(R <= 0):
            raise ValueError("R must be > 0 element-wise")
        object.__setattr__(self, "Q", frozen_array(Q))
        object.__setattr__(self, "R", frozen_array(R))
        object.__setattr__(self, "F_max", check_positive("F_max", self.F_max))
        object.__setattr__(self, "eps", check_eps("eps", self.eps))
        object.__setattr__(self, "tol", check_positive("tol", self.tol))
        object.__setattr__(self, "trust_region", check_positive("trust_region", self.trust_region))
        terminal_eps = check_nonnegative("terminal_eps", self.terminal_eps)
        object.__setattr__(self, "terminal_eps", terminal_eps)
        object.__setattr__(self, "vo_horizon", check_positive("vo_horizon", self.vo_horizon))


@dataclass(frozen=True)
class ObstacleNoise:
    """Noisy obstacle measurements and the tracker that filters them (:eq:`eq-cv-tracker`).

    With this set, the closed loop measures every obstacle's position with noise once per
    sample and the controller sees the constant-velocity Kalman tracker's estimates (mean and
    covariance) instead of the true obstacles.

    Attributes
    ----------
    position_sd : float
        Standard deviation of the measured position on each axis [m] (> 0); the tracker uses
        the same value.
    accel_psd : float
        White-noise acceleration PSD q of the tracker's model [m^2/s^3] (>= 0).
    initial_velocity_sd : float
        Prior standard deviation of the velocity at the first measurement [m/s] (> 0).
    """

    position_sd: float = 0.1
    accel_psd: float = 1e-3
    initial_velocity_sd: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "position_sd", check_positive("position_sd", self.position_sd))
        object.__setattr__(self, "accel_psd", check_nonnegative("accel_psd", self.accel_psd))
        object.__setattr__(self, "initial_velocity_sd",
                           check_positive("initial_velocity_sd", self.initial_velocity_sd))
