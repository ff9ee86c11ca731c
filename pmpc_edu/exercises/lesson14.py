r"""Exercise graders of lesson 14 (uncertain obstacles): ``14.1`` (code), ``14.2`` (code),
``14.3``.

``14.1`` asks for the prediction step of the constant-velocity tracker (:eq:`eq-cv-tracker`) and
compares it with :func:`pmpc_edu.estimation.cv_predict`; ``14.2`` for the back-off of the
``chance`` obstacle form (:eq:`eq-obstacle-chance`), compared with
:func:`pmpc_edu.obstacles.chance_margin` on the summed covariances; ``14.3`` for the standard
deviation of a predicted obstacle position, computed with
:meth:`pmpc_edu.obstacles.Obstacle.covariance_at`.
"""

from __future__ import annotations

import numpy as np

from . import compare_answer, grade_function, grader, make_cases, read_function, read_number


# ---------------------------------------------------------------------- 14.1 the CV prediction
def _cv_predict(z, P, dt, q):
    from ..estimation import cv_predict

    return cv_predict(z, P, dt, q)


def _cv_matrices(dt):
    I2, Z2 = np.eye(2), np.zeros((2, 2))
    return np.block([[I2, dt * I2], [Z2, I2]]), I2, Z2


def _cv_mistakes():
    def no_noise(z, P, dt, q):
        F, _, _ = _cv_matrices(dt)
        return F @ z, F @ P @ F.T

    def piecewise_constant(z, P, dt, q):
        F, I2, _ = _cv_matrices(dt)
        Q = q * np.block([[dt**4 / 4 * I2, dt**3 / 2 * I2], [dt**3 / 2 * I2, dt**2 * I2]])
        return F @ z, F @ P @ F.T + Q

    def velocity_only(z, P, dt, q):
        F, I2, Z2 = _cv_matrices(dt)
        return F @ z, F @ P @ F.T + np.block([[Z2, Z2], [Z2, q * dt * I2]])

    def one_sided(z, P, dt, q):
        F, I2, _ = _cv_matrices(dt)
        Q = q * np.block([[dt**3 / 3 * I2, dt**2 / 2 * I2], [dt**2 / 2 * I2, dt * I2]])
        return F @ z, F @ P + Q

    def transposed(z, P, dt, q):
        F, I2, _ = _cv_matrices(dt)
        Q = q * np.block([[dt**3 / 3 * I2, dt**2 / 2 * I2], [dt**2 / 2 * I2, dt * I2]])
        return F.T @ z, F.T @ P @ F + Q

    return [
        (no_noise, "the white-noise acceleration adds the process noise W = q [[dt^3/3 I, "
         "dt^2/2 I], [dt^2/2 I, dt I]] to F P F^T: without it the track grows overconfident."),
        (piecewise_constant, "that W = q G G^T with G = (dt^2/2, dt) is the piecewise-constant "
         "(discrete) white-noise acceleration model; the continuous white-noise acceleration of "
         "PSD q integrates to W = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]]."),
        (velocity_only, "the acceleration noise also reaches the position while it is "
         "integrated: W has the blocks q dt^3/3 (position) and q dt^2/2 (cross), not only "
         "q dt on the velocity."),
        (one_sided, "a covariance is propagated on both sides: P^- = F P F^T + W, not F P + W."),
        (transposed, "the transition is F = [[I, dt I], [0, I]] (the position gains dt times "
         "the velocity); you used its transpose."),
    ]


@grader(
    "14.1",
    "Write cv_predict(z, P, dt, q) -> (z_pred, P_pred): the constant-velocity Kalman prediction "
    "with white-noise acceleration of PSD q.",
    (),
)
def _grade_14_1(answer):
    func = read_function("14.1", answer,
                         "cv_predict(z, P, dt, q) returning (z_pred (4,), P_pred (4, 4))")
    z0 = np.array([18.0, 6.0, -0.5, 0.5])
    P0 = np.diag([0.09, 0.09, 1.0, 1.0])
    edge = [
        ("the paper's moving obstacle, first track, dt = 0.1 s", (z0, P0, 0.1, 1e-3)),
        ("a known obstacle (P = 0), dt = 1 s", (z0, np.zeros((4, 4)), 1.0, 0.05)),
        ("no process noise (q = 0)", (z0, P0, 0.5, 0.0)),
        ("a long prediction, dt = 5 s", (z0, P0, 5.0, 0.01)),
    ]

    def draw(rng):
        L = rng.normal(size=(4, 4))
        return (rng.normal(0.0, 5.0, 4), L @ L.T, float(rng.uniform(0.05, 3.0)),
                float(rng.uniform(0.0, 0.5)))  # fmt: skip

    grade_function(
        "14.1",
        func,
        make_cases(np.random.default_rng(1401), edge, draw),
        _cv_predict,
        hint="z_pred = F z and P_pred = F P F^T + W with F = [[I, dt I], [0, I]] and "
        "W = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]] (2x2 blocks, z = (p, v)).",
        mistakes=_cv_mistakes(),
        rtol=1e-9,
        atol=1e-12,
    )


# ---------------------------------------------------------------------- 14.2 the chance back-off
def _backoff(n, Sigma_vessel, Sigma_obstacle, kappa):
    from ..obstacles import chance_margin

    return chance_margin(n, np.asarray(Sigma_vessel) + np.asarray(Sigma_obstacle), kappa)


def _backoff_mistakes():
    def quad(n, S):
        return np.einsum("ni,nij,nj->n", n, S, n)

    return [
        (lambda n, Sv, So, k: k * np.sqrt(quad(n, Sv)), "that is the vessel's spread only: the "
         "obstacle's predicted position is uncertain too, add its covariance, "
         "n^T (Sigma_vessel + Sigma_obstacle) n."),
        (lambda n, Sv, So, k: k * np.sqrt(quad(n, So)), "that is the obstacle's spread only: "
         "the relative position p - c is uncertain through both, add the vessel's covariance."),
        (lambda n, Sv, So, k: k * (np.sqrt(quad(n, Sv)) + np.sqrt(quad(n, So))), "standard "
         "deviations do not add: for independent errors the variances add, sigma = sqrt(n^T "
         "Sigma_vessel n + n^T Sigma_obstacle n)."),
        (lambda n, Sv, So, k: k * quad(n, Sv + So), "that is kappa times the variance: take "
         "the square root, kappa sqrt(n^T Sigma n)."),
        (lambda n, Sv, So, k: k * np.sqrt(np.trace(Sv + So, axis1=1, axis2=2)), "the trace "
         "is the spread in every direction at once; the constraint only cares about the spread "
         "along its normal, n^T Sigma n."),
    ]


@grader(
    "14.2",
    "Write chance_backoff(n, Sigma_vessel, Sigma_obstacle, kappa) -> (N,): the back-off of the "
    "chance obstacle form at every stage.",
    (),
)
def _grade_14_2(answer):
    func = read_function("14.2", answer,
                         "chance_backoff(n, Sigma_vessel, Sigma_obstacle, kappa) returning (N,)")
    Z = np.zeros((3, 2, 2))
    Sv = np.array([np.diag([0.01, 0.04])] * 3)
    So = np.array([[[0.09, 0.03], [0.03, 0.05]]] * 3)
    axes = np.array([[1.0, 0.0], [0.0, 1.0], [np.sqrt(0.5), np.sqrt(0.5)]])
    edge = [
        ("a known obstacle (Sigma_obstacle = 0)", (axes, Sv, Z, 3.0)),
        ("an exactly known vessel (Sigma_vessel = 0)", (axes, Z, So, 3.0)),
        ("both uncertain, normals along x, y and the diagonal", (axes, Sv, So, 3.0)),
        ("kappa = 0 (no tightening)", (axes, Sv, So, 0.0)),
        ("one stage", (axes[2:], Sv[:1], So[:1], 1.2816)),
    ]

    def draw(rng):
        N = int(rng.integers(2, 8))
        ang = rng.uniform(0.0, 2.0 * np.pi, N)
        Lv, Lo = rng.normal(0.0, 0.2, (N, 2, 2)), rng.normal(0.0, 0.5, (N, 2, 2))
        return (np.stack([np.cos(ang), np.sin(ang)], axis=1), Lv @ Lv.transpose(0, 2, 1),
                Lo @ Lo.transpose(0, 2, 1), float(rng.uniform(0.5, 4.0)))  # fmt: skip

    grade_function(
        "14.2",
        func,
        make_cases(np.random.default_rng(1402), edge, draw),
        _backoff,
        hint="at stage i: kappa sqrt(n_i^T (Sigma_vessel,i + Sigma_obstacle,i) n_i), one value per "
        "stage (einsum('ni,nij,nj->n', ...) does all stages at once).",
        mistakes=_backoff_mistakes(),
        rtol=1e-9,
        atol=1e-12,
    )


# ---------------------------------------------------------------------- 14.3 a predicted spread
#: The track of exercise 14.3: position sd, velocity sd (uncorrelated), PSD q, look-ahead s.
TRACK_14_3 = {"position_sd": 0.1, "velocity_sd": 0.2, "accel_psd": 0.01, "ahead": 2.0}


@grader(
    "14.3",
    "Standard deviation [m] of the predicted x position of the exercise's track 2 s ahead.",
    (),
)
def _grade_14_3(answer):
    from ..obstacles import Obstacle

    c = TRACK_14_3
    sp, sv, q, s = c["position_sd"], c["velocity_sd"], c["accel_psd"], c["ahead"]
    ob = Obstacle("track", (0.0, 0.0), position_cov=sp**2 * np.eye(2),
                  velocity_cov=sv**2 * np.eye(2), accel_psd=q)  # fmt: skip
    var = float(ob.covariance_at(s)[0, 0])
    compare_answer(
        "14.3",
        read_number("14.3", answer),
        np.sqrt(var),
        rtol=1e-6,
        hint="the position variance grows as sigma_p^2 + s^2 sigma_v^2 + q s^3 / 3; the answer "
        "is its square root.",
        mistakes=[
            (np.sqrt(sp**2 + s**2 * sv**2), "the white-noise acceleration adds q s^3 / 3 to the "
             "position variance over s seconds."),
            (np.sqrt(sp**2 + s**2 * sv**2 + q * s**4 / 4), "q s^4 / 4 is the piecewise-constant "
             "acceleration held over one step of length s; white-noise acceleration of PSD q "
             "integrates to q s^3 / 3."),
            (np.sqrt(sp**2 + s * sv**2 + q * s**3 / 3), "the velocity error grows the position "
             "error linearly in s, so its variance by s^2 sigma_v^2, not s sigma_v^2."),
            (var, "that is the variance; the question asks for the standard deviation."),
            (sp + s * sv + np.sqrt(q * s**3 / 3), "standard deviations of independent errors "
             "do not add; their variances do."),
        ],
    )
