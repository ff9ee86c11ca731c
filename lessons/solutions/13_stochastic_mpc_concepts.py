"""Solutions to the exercises of lesson 13 (stochastic-MPC concepts).

``exercise_1(p)`` returns the Bonferroni-split Gaussian back-offs as a function;
``exercise_2(p)`` the probability of leaving the box, computed the way the lesson teaches it.
"""

import numpy as np
from scipy.stats import norm


def exercise_1(p=None):
    """r rows share eps: each gets eps / r, kappa_i = Phi^-1(1 - eps / r)."""

    def joint_gaussian_margins(H, Sigma, eps):
        H = np.atleast_2d(np.asarray(H, float))
        kappa = norm.ppf(1.0 - eps / H.shape[0])
        var = np.einsum("ri,ij,rj->r", H, np.asarray(Sigma, float), H)
        return kappa * np.sqrt(np.clip(var, 0.0, None))

    return joint_gaussian_margins


def exercise_2(p=None):
    """The two tails are disjoint: Pr{v > 0.2} = eps, plus Pr{v < -0.2}."""
    sigma, v_max, eps = 0.15, 0.2, 0.1
    v_bar = v_max - norm.ppf(1.0 - eps) * sigma
    return float(eps + norm.cdf((-v_max - v_bar) / sigma))
