"""Solutions to the exercises of lesson 08 (velocity obstacles).

``exercise_1(p)`` uses the closed form of SPEC §4.2 by hand, so ``pmpc_edu.exercises.check`` --
which calls ``obstacles.time_to_collision`` -- is an independent check.
"""

import numpy as np


def exercise_1(p):
    """Head-on: ego at the origin, v_A = (1.5, 0); obstacle of radius 1 m at (20, 0), v_B =
    (-0.5, 0). With dp = (20, 0), dv = v_A - v_B = (2, 0) and R = r_A + 1 the closed form gives
    t_c = (|dp| - R) / |dv|."""
    dp, dv, R = np.array([20.0, 0.0]), np.array([2.0, 0.0]), p.r_A + 1.0
    b, a, c = dp @ dv, dv @ dv, dp @ dp - R**2
    return (b - np.sqrt(b**2 - a * c)) / a
