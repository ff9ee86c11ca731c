"""Solutions to the exercises of lesson 09 (estimation).

``exercise_1(p)`` uses the eigenvalue 1 - Ts/tau of the observer error matrix on the observable
subspace (SPEC D7) by hand; ``pmpc_edu.exercises.check`` computes it from the library's matrix.
"""

import math


def exercise_1(p):
    """First k with (1 - Ts/tau)^k < 0.05 for tau = 0.5 s, Ts = 0.1 s (the vehicle drops out:
    L B^d_c is (1/tau) times the projector onto row(T))."""
    rate = 1.0 - 0.1 / 0.5
    return math.floor(math.log(0.05) / math.log(rate)) + 1
