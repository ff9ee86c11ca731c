r"""Exercise graders of lesson 13 (stochastic-MPC concepts): ``13.1`` (code), ``13.2``.

``13.1`` asks for the Bonferroni-split Gaussian back-offs of a group of rows that form one joint
chance constraint (:eq:`eq-bonferroni`) and compares them with
:meth:`pmpc_edu.tightening.Tightening.margin` (``joint=True``) on edge and random cases; ``13.2``
asks for the probability of leaving a two-sided box whose rows are individual chance constraints
when the predicted spread is wide, computed from the library's Gaussian factor.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import norm

from . import compare_answer, grade_function, grader, make_cases, read_function, read_number


def _joint_margins(H, Sigma, eps):
    from ..tightening import Gaussian

    return Gaussian().margin(np.atleast_2d(H), Sigma, eps, joint=True)


def _sd(H, Sigma):
    H = np.atleast_2d(np.asarray(H, float))
    return np.sqrt(np.clip(np.einsum("ri,ij,rj->r", H, Sigma, H), 0.0, None))


def _margin_mistakes():
    def rows(H):
        return np.atleast_2d(H).shape[0]

    return [
        (lambda H, Sigma, eps: norm.ppf(1 - eps) * _sd(H, Sigma),
         "you did not split eps: rows that form one joint chance constraint share it, each row "
         "gets eps / r (r = the number of rows), kappa = Phi^-1(1 - eps / r)."),
        (lambda H, Sigma, eps: norm.ppf(1 - eps / 2) * _sd(H, Sigma),
         "you split eps by 2 whatever the number of rows: Bonferroni gives each of the r rows "
         "eps / r (a single row keeps eps; three rows get eps / 3)."),
        (lambda H, Sigma, eps: norm.ppf(1 - eps / (2 * rows(H))) * _sd(H, Sigma),
         "each row is one-sided: its share eps / r is one tail, Phi^-1(1 - eps / r), not "
         "eps / (2 r)."),
        (lambda H, Sigma, eps: norm.ppf(1 - eps) * _sd(H, Sigma) / rows(H),
         "split the probability, not the back-off: kappa(eps / r) sqrt(h' Sigma h), not "
         "kappa(eps) sqrt(h' Sigma h) / r."),
        (lambda H, Sigma, eps: norm.ppf(1 - eps / np.shape(Sigma)[0]) * _sd(H, Sigma),
         "you divided eps by the dimension n of the state; Bonferroni divides it by the number "
         "of rows r in the group."),
        (lambda H, Sigma, eps: norm.ppf(1 - eps / rows(H)) * _sd(H, Sigma) ** 2,
         "the back-off is kappa times the standard deviation sqrt(h' Sigma h), not the variance "
         "h' Sigma h."),
        (lambda H, Sigma, eps: norm.ppf(1 - eps / rows(H))
         * np.sqrt(np.atleast_2d(H) ** 2 @ np.diag(Sigma)),
         "you used only the diagonal of Sigma: the variance of h' z is h' Sigma h, with the "
         "covariances between the components."),
    ]


@grader(
    "13.1",
    "Write joint_gaussian_margins(H, Sigma, eps): the (r,) Bonferroni-split Gaussian back-offs "
    "of the rows H (r, n) for the covariance Sigma (n, n).",
    (),
)
def _grade_13_1(answer):
    func = read_function("13.1", answer, "joint_gaussian_margins(H, Sigma, eps)")
    S3 = np.array([[4.0, 1.0, 0.0], [1.0, 2.0, 0.5], [0.0, 0.5, 1.0]])
    edge = [
        ("one row (nothing to split)", (np.array([[1.0, 0.0, 0.0]]), S3, 0.1)),
        ("the two sides of a box", (np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]), S3, 0.1)),
        ("three rows, correlated Sigma", (np.array([[1.0, 1.0, 0.0], [0.0, -1.0, 0.0],
                                                   [0.0, 0.0, 1.0]]), S3, 0.05)),
        ("a zero covariance", (np.array([[1.0, 0.0], [0.0, 1.0]]), np.zeros((2, 2)), 0.1)),
        ("eps = 1e-4, four rows", (np.eye(4), np.diag([1.0, 2.0, 3.0, 4.0]), 1e-4)),
    ]

    def draw(rng):
        n, r = int(rng.integers(2, 6)), int(rng.integers(1, 5))
        L = rng.normal(size=(n, n))
        return (rng.normal(size=(r, n)), L @ L.T, float(rng.uniform(0.01, 0.3)))

    grade_function(
        "13.1",
        func,
        make_cases(np.random.default_rng(1301), edge, draw),
        _joint_margins,
        hint="each of the r rows gets eps / r: margin_i = Phi^-1(1 - eps / r) sqrt(h_i' Sigma "
             "h_i), returned as an (r,) array.",
        mistakes=_margin_mistakes(),
        rtol=1e-9,
        atol=1e-12,
    )


#: The numbers of exercise 13.2: sd of the one-step sway prediction, half-width of the box [m/s]
#: and the violation probability of each (individual) row.
SIGMA_13_2, V_MAX_13_2, EPS_13_2 = 0.15, 0.2, 0.1


def box_exit_probability(sigma: float, v_max: float, eps: float) -> float:
    r"""Pr{|v| > v_max} for v ~ N(v_bar, sigma^2) with v_bar on the upper individually tightened
    bound, :math:`\bar v = v_{max} - \Phi^{-1}(1 - \varepsilon)\sigma` (exercise 13.2)."""
    from ..tightening import Gaussian

    v_bar = v_max - Gaussian().kappa(eps) * sigma
    return float(norm.sf((v_max - v_bar) / sigma) + norm.cdf((-v_max - v_bar) / sigma))


@grader(
    "13.2",
    "Pr{|v| > 0.2} for v ~ N(v_bar, 0.15^2) with v_bar on the upper tightened bound "
    "(individual Gaussian rows, eps = 0.1).",
    (),
)
def _grade_13_2(answer):
    value = read_number("13.2", answer)
    s, v_max, eps = SIGMA_13_2, V_MAX_13_2, EPS_13_2
    expected = box_exit_probability(s, v_max, eps)
    v_bar = v_max - norm.ppf(1 - eps) * s
    lower_tail = float(norm.cdf((-v_max - v_bar) / s))
    compare_answer(
        "13.2",
        value,
        expected,
        rtol=1e-6,
        hint="add the two disjoint tails: Pr{v > 0.2} = eps (the mean is on the tightened upper "
             "bound) plus Pr{v < -0.2} = Phi((-0.2 - v_bar) / sigma).",
        mistakes=[
            (eps, "that is only the upper side; with sigma = 0.15 the lower side -0.2 is within "
                  "reach too: add Pr{v < -0.2} = Phi((-0.2 - v_bar) / sigma)."),
            (2 * eps, "2 eps is the worst case, when the mean sits on both tightened bounds at "
                      "once; here it is on the upper one: eps + Pr{v < -0.2}."),
            (lower_tail, "that is only the lower side; add the upper tail, which is eps."),
            (float(2 * norm.sf(v_max / s)), "that puts the mean at the centre of the box; the "
             "plan puts it on the upper tightened bound, v_bar = 0.2 - Phi^-1(0.9) sigma."),
        ],
    )
