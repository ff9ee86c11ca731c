"""Solutions to the exercises of lesson 01 (the USV).

Each ``exercise_k(p)`` returns the answer to exercise ``01.k`` for the vehicle ``p``, computed the
way the lesson teaches it (by hand, from the parameters), so ``pmpc_edu.exercises.check`` --
which computes its own answer from the library -- is an independent check.
"""

import numpy as np


def exercise_1(p):
    """Steady surge speed [m/s] with F = (5, 5, 0, 0) N and no current.

    At rest with r = 0 the Coriolis term vanishes and the surge row of D nu = T F reads
    d_u u = F1 + F2.
    """
    return (5.0 + 5.0) / p.d_u


def exercise_2(p):
    """A thrust pattern with T F = 0: F1 = -F2 cancels X, F3 = -F4 cancels Y, and
    F3 = -(W/L) F1 makes the moments -W/2 F1 + W/2 F2 - L/2 F3 + L/2 F4 cancel."""
    ratio = p.W_hull / p.L_hull
    return np.array([1.0, -1.0, -ratio, ratio])
