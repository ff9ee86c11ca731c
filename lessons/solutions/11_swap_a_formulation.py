"""Solutions to the exercises of lesson 11 (swap a formulation).

``exercise_1(p)`` follows the lesson: run the exercise campaign with ``pmpc_edu.montecarlo`` and
read the per-row rates off its JSON summary; ``pmpc_edu.exercises.check`` re-runs the campaign
and recomputes them.
"""

import numpy as np

from pmpc_edu import montecarlo, scenarios


def exercise_1(p):
    """Flags (none, gaussian, cantelli): does some state row's measured rate exceed eps?"""
    sc = scenarios.load("channel").replace(usv=p)
    combos = montecarlo.make_combinations(["none", "gaussian", "cantelli"], [0.1], scenario=sc)
    mc = montecarlo.run_montecarlo(sc, combos, runs=2, seed=2, jobs=1, T_sim=3.0, progress=False)
    flags = []
    for c in mc["combinations"]:
        rows = c["violation"]["state"]["rows"]
        flags.append(max(row["rate"] for row in rows.values()) > c["eps"])
    return np.array(flags)
