"""Solutions to the exercises of lesson 07 (the SQP outer loop).

``exercise_1(p)`` follows the lesson: the library's SQP at the paper start with one iteration and
converged, both plans scored by the NLP cost ``pmpc_edu.nlp.discrete_cost`` (needs casadi).
"""

import dataclasses

import numpy as np

from pmpc_edu import scenarios
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.nlp import discrete_cost
from pmpc_edu.tightening import NoTightening


def exercise_1(p):
    """J(1 SQP iteration) - J(converged) at x0, F_prev = 0, d_hat = -7.5 N, t = 0."""
    paper = scenarios.load("paper")
    sc = paper.replace(usv=p, obstacles=(), mpc=dataclasses.replace(paper.mpc, tol=1e-7))
    x_hat, F_prev, d_hat = sc.x0.copy(), np.zeros(4), sc.noise.d_mean.copy()
    cost = {}
    for max_iter in (1, 50):
        ctrl = ProbabilisticNMPC(sc, NoTightening(), max_iter=max_iter)
        U = ctrl.step(x_hat, np.zeros((6, 6)), d_hat, 0.0).U
        cost[max_iter] = discrete_cost(ctrl, x_hat, F_prev, d_hat, 0.0, U)
    return cost[1] - cost[50]
