"""Exercise graders of lesson 07 (the SQP outer loop): ``07.1``."""

from __future__ import annotations

import numpy as np

from ..params import NF, NX, USVParams
from . import _compare, _exercise, _number, _require_vehicle


def _sqp_start_plans(p: USVParams):
    """(controller, 1-iteration plan, converged plan) at the paper start of lesson 07."""
    import dataclasses

    from ..controller import ProbabilisticNMPC
    from ..scenarios import load
    from ..tightening import NoTightening

    paper = load("paper")
    sc = paper.replace(usv=p, obstacles=(), mpc=dataclasses.replace(paper.mpc, tol=1e-7))
    plans = []
    for max_iter in (1, 50):
        ctrl = ProbabilisticNMPC(sc, NoTightening(), max_iter=max_iter)
        plans.append(ctrl.step(sc.x0, np.zeros((NX, NX)), sc.noise.d_mean, 0.0).U)
    return ctrl, sc, plans


@_exercise(
    "07.1",
    "NLP cost gap J(1 SQP iteration) - J(converged) at the paper start (lesson 07 settings).",
    ("p",),
)
def _grade_07_1(answer, p):
    try:
        from ..nlp import discrete_cost
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("check('07.1') needs casadi: pip install -e '.[lessons]'") from exc

    value = _number("07.1", answer)  # parse first: the SQP below takes a moment
    ctrl, sc, (U_1, U_conv) = _sqp_start_plans(_require_vehicle(p))
    J_1, J_conv = (discrete_cost(ctrl, sc.x0, np.zeros(NF), sc.noise.d_mean, 0.0, U)
                   for U in (U_1, U_conv))  # fmt: skip
    gap = J_1 - J_conv
    _compare(
        "07.1",
        value,
        gap,
        rtol=1e-4,
        hint="evaluate discrete_cost for the plan after one iteration (max_iter=1) and for the "
        "converged plan, and subtract.",
        mistakes=[
            (-gap, "the sign: one iteration costs more than the converged plan."),
            (J_1 / J_conv, "that is the ratio of the costs; the question asks for the difference."),
            (gap / J_conv, "that is the relative gap; the question asks for the difference."),
        ],
    )
