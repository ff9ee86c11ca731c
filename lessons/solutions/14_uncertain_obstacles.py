"""Solutions to the exercises of lesson 14 (uncertain obstacles).

Each is written by hand from the equations of the lesson ({eq}`eq-cv-tracker`,
{eq}`eq-obstacle-chance`), so ``pmpc_edu.exercises.check`` -- which calls the library -- is an
independent check.
"""

import numpy as np


def exercise_1(p=None):
    """The constant-velocity prediction: F = [[I, dt I], [0, I]] and the white-noise
    acceleration integrated over dt, W = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]]."""

    def cv_predict(z, P, dt, q):
        I2, Z2 = np.eye(2), np.zeros((2, 2))
        F = np.block([[I2, dt * I2], [Z2, I2]])
        W = q * np.block([[dt**3 / 3 * I2, dt**2 / 2 * I2], [dt**2 / 2 * I2, dt * I2]])
        return F @ np.asarray(z, float), F @ np.asarray(P, float) @ F.T + W

    return cv_predict


def exercise_2(p=None):
    """The chance back-off: the relative position p - c has the covariance Sigma_vessel +
    Sigma_obstacle (independent errors), and only its spread along the normal matters."""

    def chance_backoff(n, Sigma_vessel, Sigma_obstacle, kappa):
        n = np.asarray(n, float)
        S = np.asarray(Sigma_vessel, float) + np.asarray(Sigma_obstacle, float)
        return kappa * np.sqrt(np.einsum("ni,nij,nj->n", n, S, n))

    return chance_backoff


def exercise_3(p=None):
    """sigma_x(s)^2 = sigma_p^2 + s^2 sigma_v^2 + q s^3 / 3 with sigma_p = 0.1 m,
    sigma_v = 0.2 m/s, q = 0.01 m^2/s^3, s = 2 s (no cross-covariance)."""
    sigma_p, sigma_v, q, s = 0.1, 0.2, 0.01, 2.0
    return float(np.sqrt(sigma_p**2 + s**2 * sigma_v**2 + q * s**3 / 3.0))
