"""Solutions to the exercises of lesson 06 (one convex subproblem).

``exercise_1`` counts the variables of the lesson's hand-written QP, so
``pmpc_edu.exercises.check`` -- which counts the library's compiled ``Subproblem`` -- is an
independent check.
"""


def exercise_1(p=None):
    """Scalar decision variables for N = 15: states x_0..x_N (N+1, 6), thrusts F_0..F_{N-1}
    (N, 4) and increments dF_0..dF_{N-1} (N, 4). The vehicle ``p`` does not matter."""
    N = 15
    return (N + 1) * 6 + N * 4 + N * 4
