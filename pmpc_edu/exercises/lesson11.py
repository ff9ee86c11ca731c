"""Exercise graders of lesson 11 (swap a formulation): ``11.1``.

The grader re-runs the small Monte Carlo campaign the question names
(:func:`pmpc_edu.montecarlo.run_montecarlo` on the ``channel`` scenario with the lesson's vehicle)
and recomputes the answer from its JSON summary.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from . import _exercise, _flags, _require_vehicle

#: Exercise 11.1: formulations, eps, runs, root seed and duration [s] of the campaign.
CAMPAIGN_11_1 = {
    "tightenings": ("none", "gaussian", "cantelli"),
    "eps": 0.1,
    "runs": 2,
    "seed": 2,
    "T_sim": 3.0,
}


@lru_cache(maxsize=4)
def _campaign_11_1(p) -> dict:
    """The Monte Carlo summary of exercise 11.1 for vehicle ``p`` (cached)."""
    from ..montecarlo import make_combinations, run_montecarlo
    from ..scenarios import load

    c = CAMPAIGN_11_1
    sc = load("channel").replace(usv=p)
    combos = make_combinations(c["tightenings"], [c["eps"]], scenario=sc)
    return run_montecarlo(sc, combos, c["runs"], seed=c["seed"], jobs=1, T_sim=c["T_sim"],
                          progress=False)  # fmt: skip


def _answer_flags(key: str, answer, names: tuple[str, ...]) -> np.ndarray:
    """Like ``_flags``, and an empty collection means "no formulation"."""
    if isinstance(answer, (list, tuple, set, frozenset)) and len(answer) == 0:
        return np.zeros(len(names), bool)
    return _flags(key, answer, names)


@_exercise(
    "11.1",
    "Exercise campaign on channel: which of (none, gaussian, cantelli) has a state row whose "
    "measured violation rate exceeds eps?",
    ("p",),
)
def _grade_11_1(answer, p):
    names = CAMPAIGN_11_1["tightenings"]
    got = _answer_flags("11.1", answer, names)  # parse first: the campaign takes a few seconds
    states = [c["violation"]["state"] for c in _campaign_11_1(_require_vehicle(p))["combinations"]]
    eps = CAMPAIGN_11_1["eps"]
    expected = np.array([max(r["rate"] for r in s["rows"].values()) > eps for s in states])
    pooled = np.array([s["rate"] > eps for s in states])
    significant = np.array([max(r["ci95"][0] for r in s["rows"].values()) > eps for s in states])
    if np.array_equal(got, expected):
        return
    if np.array_equal(got, pooled) and not np.array_equal(pooled, expected):
        raise AssertionError(
            "11.1: not right. Hint: the pooled rate violation['state']['rate'] counts the trials "
            "of both rows, and the port row never binds; compare each row's rate with eps "
            "(violation['state']['rows'])."
        )
    if np.array_equal(got, significant) and not np.array_equal(significant, expected):
        raise AssertionError(
            "11.1: not right. Hint: those are the rows whose whole 95% interval lies above eps; "
            "the question asks about the measured rate itself."
        )
    wrong = [n for n, g, e in zip(names, got, expected, strict=True) if g != e]
    raise AssertionError(
        f"11.1: look again at {wrong}. Hint: for each combination take the largest "
        "violation['state']['rows'][row]['rate'] and compare it with eps = 0.1."
    )
