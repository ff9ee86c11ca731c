"""Exercise graders of lesson 10 (the full loop): ``10.1``.

The grader re-runs the closed loop the question names (the traditional NMPC on the paper
scenario with the lesson's vehicle, seed 0, the first 10 s) and reads the answer off it with
:func:`pmpc_edu.metrics.steady_state_error`. The noise of a run is drawn step by step from fixed
streams (:func:`pmpc_edu.simulate.noise_realisation`), so the first 10 s of the lesson's longer
run are the same samples.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from . import _compare, _exercise, _number, _require_vehicle

#: Exercise 10.1: the run (controller, seed, duration [s]) and the window [s] at its end.
MODE_10_1, SEED_10_1, T_10_1, WINDOW_10_1 = "traditional", 0, 10.0, 5.0


@lru_cache(maxsize=4)
def _run_10_1(p):
    """The SimResult of exercise 10.1 for vehicle ``p`` (cached: a grader may be re-asked)."""
    from ..controller import ProbabilisticNMPC
    from ..scenarios import load
    from ..simulate import simulate

    sc = load("paper").replace(usv=p)
    ctrl = ProbabilisticNMPC(sc, mode=MODE_10_1)
    return simulate(sc, ctrl, seed=SEED_10_1, T_sim=T_10_1, progress=False)


@_exercise(
    "10.1",
    "Traditional NMPC, paper scenario, seed 0: mean |x - x_ref| [m] over 5 s < t <= 10 s.",
    ("p",),
)
def _grade_10_1(answer, p):
    from ..metrics import steady_state_error

    value = _number("10.1", answer)  # parse first: the closed loop below takes a few seconds
    res = _run_10_1(_require_vehicle(p))
    sse = steady_state_error(res, window=WINDOW_10_1)
    Ts = res.t[1] - res.t[0]
    e = res.x[:, 0] - res.ref[:, 0]
    k0 = int(round((T_10_1 - WINDOW_10_1) / Ts))  # the sample at t = 5 s, outside the window
    inside = e[k0 + 1 :]
    _compare(
        "10.1",
        value,
        sse["sse_x"],
        rtol=1e-6,
        hint="take the x error e = x[:, 0] - ref[:, 0] of the traditional run, keep the samples "
        "with 5 s < t <= 10 s (indices 51 to 100) and average |e|.",
        mistakes=[
            (sse["sse_signed_x"], "that is the signed mean; average the absolute error |e|."),
            (sse["sse_y"], "that is the y (east) error; the question asks for x (north)."),
            (np.abs(e[k0:]).mean(), "that window has 51 samples: t = 5 s itself is not in it."),
            (
                Ts * np.abs(inside).sum(),
                "that is the IAE over the window (Ts sum |e|) [m s]; "
                "the question asks for the mean [m].",
            ),
            (np.sqrt(np.mean(inside**2)), "that is the RMS error; average |e| instead."),
        ],
    )
