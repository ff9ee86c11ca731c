"""Exercise checks (pmpc_edu.exercises) against the solutions in lessons/solutions/.

Every solution must pass its check, a deliberately wrong answer must fail it (so the checks can
fail), and ``None`` must print "not attempted". The solutions are run for two different vehicles,
so a check that hard-coded the answer for one of them would fail for the other.
"""

from __future__ import annotations

import re
from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import load_file

from pmpc_edu import USVParams, discretize, exercises, model
from pmpc_edu.exercises import EXERCISES, check, course_manoeuvre

SOLUTIONS = Path(__file__).resolve().parents[1] / "lessons" / "solutions"

#: The D17 course vehicle and a deliberately different one (fixtures, SPEC D15).
VEHICLES = {
    "d17": USVParams(25.0, 3.75, 10.0, 40.0, 5.0, 1.2, 0.6),
    "other": USVParams(40.0, 8.0, 15.0, 30.0, 7.0, 1.6, 0.9),
}


def _load_solutions() -> dict[str, object]:
    """key "NN.k" -> the function exercise_k of lessons/solutions/NN_*.py."""
    found = {}
    for path in sorted(SOLUTIONS.glob("[0-9][0-9]_*.py")):
        module = load_file(path, f"solutions_{path.stem}")
        for name in dir(module):
            match = re.fullmatch(r"exercise_(\d+)", name)
            if match:
                found[f"{path.name[:2]}.{match.group(1)}"] = getattr(module, name)
    return found


SOLUTION_FUNCS = _load_solutions()
KEYS = sorted(SOLUTION_FUNCS)


def _perturb(value):
    a = np.asarray(value, dtype=float)
    return float(1.5 * a + 1.0) if a.ndim == 0 else 1.5 * a + np.arange(1.0, a.size + 1).reshape(
        a.shape
    )


def _wrong(answer):
    """A wrong answer of the same kind: scaled and shifted (fails any sensible check).

    A class (a tightening) gets a perturbed kappa, a function perturbed numeric outputs, and a
    function returning a cvxpy expression an extra linear term.
    """
    if isinstance(answer, type):
        return type("Wrong", (answer,), {"kappa": lambda self, eps: _perturb(answer().kappa(eps))})
    if callable(answer):

        def wrong(*args):
            out = answer(*args)
            if isinstance(out, tuple):
                return tuple(_perturb(o) for o in out)
            if isinstance(out, cp.Expression):
                return out + cp.sum(args[0])
            return _perturb(out)

        return wrong
    return _perturb(answer)


def _context(key, p):
    return {name: p for name in EXERCISES[key].needs}  # lessons 01-02 need only p


def test_every_exercise_has_a_solution_and_vice_versa():
    assert set(SOLUTION_FUNCS) == set(EXERCISES)
    assert {"01.1", "01.2", "02.1", "02.2"} <= set(KEYS)


@pytest.mark.parametrize("vehicle", sorted(VEHICLES))
@pytest.mark.parametrize("key", KEYS)
def test_solution_passes_its_check(key, vehicle, capsys):
    p = VEHICLES[vehicle]
    assert check(key, SOLUTION_FUNCS[key](p), **_context(key, p)) is True
    assert capsys.readouterr().out.strip() == f"{key}: correct."


@pytest.mark.parametrize("key", KEYS)
def test_wrong_answer_fails_with_a_hint(key):
    p = VEHICLES["d17"]
    with pytest.raises(AssertionError, match=rf"^{re.escape(key)}: .*"):
        check(key, _wrong(SOLUTION_FUNCS[key](p)), **_context(key, p))


@pytest.mark.parametrize("key", KEYS)
def test_none_is_not_attempted(key, capsys):
    assert check(key, None, **_context(key, VEHICLES["d17"])) is None
    assert "not attempted yet" in capsys.readouterr().out


@pytest.mark.parametrize("key", KEYS)
@pytest.mark.parametrize("bad", ["one", [1.0, 2.0, 3.0], [[1.0]] * 5, float("nan")])
def test_malformed_answer_is_an_assertion_not_a_crash(key, bad):
    with pytest.raises(AssertionError, match="expected"):
        check(key, bad, **_context(key, VEHICLES["d17"]))


def test_the_solution_vehicle_matters():
    """The answers differ between the two vehicles, so the checks compute, not remember."""
    a, b = VEHICLES["d17"], VEHICLES["other"]
    for key in ("01.1", "02.2"):
        assert not np.isclose(SOLUTION_FUNCS[key](a), SOLUTION_FUNCS[key](b))
        with pytest.raises(AssertionError):
            check(key, SOLUTION_FUNCS[key](a), p=b)


def test_check_rejects_unknown_key_and_bad_context():
    p = VEHICLES["d17"]
    with pytest.raises(ValueError, match="key must be one of"):
        check("99.9", 1.0, p=p)
    with pytest.raises(ValueError, match="missing \\['p'\\]"):
        check("01.1", 1.0)
    with pytest.raises(ValueError, match="unexpected \\['q'\\]"):
        check("01.1", 1.0, p=p, q=2)
    with pytest.raises(ValueError, match="p must be a USVParams"):
        check("01.1", 1.0, p="vehicle")


# ------------------------------------------------------------ the graders, independently


def test_01_1_grader_agrees_with_a_long_simulation(capsys):
    p = VEHICLES["other"]
    x = np.zeros(6)
    F = np.array([5.0, 5.0, 0.0, 0.0])
    for _ in range(600):  # 60 s, many surge time constants m/d_u
        x = discretize.rk4_step(x, F, None, p, 0.1)
    assert check("01.1", x[3], p=p)
    with pytest.raises(AssertionError, match="acceleration"):
        check("01.1", 10.0 / p.m, p=p)


@settings(max_examples=25, deadline=None)
@given(scale=st.floats(-1e3, 1e3).filter(lambda s: abs(s) > 1e-3))
def test_01_2_accepts_any_scaling_of_the_null_direction(scale):
    p = VEHICLES["other"]
    ratio = p.W_hull / p.L_hull
    assert check("01.2", scale * np.array([1.0, -1.0, -ratio, ratio]), p=p)


@settings(max_examples=25, deadline=None)
@given(F=st.lists(st.floats(-10, 10), min_size=4, max_size=4))
def test_01_2_rejects_any_pattern_with_a_force(F):
    p = VEHICLES["d17"]
    F = np.array(F)
    tau = model.thruster_matrix(p) @ F
    if np.linalg.norm(tau) > 1e-3 * max(np.linalg.norm(F), 1e-9) and np.linalg.norm(F) > 1e-6:
        with pytest.raises(AssertionError):
            check("01.2", F, p=p)


def test_01_2_rejects_zero():
    with pytest.raises(AssertionError, match="zero vector"):
        check("01.2", np.zeros(4), p=VEHICLES["d17"])


def test_02_1_hints_for_typical_mistakes():
    p = VEHICLES["d17"]
    with pytest.raises(AssertionError, match="local"):
        check("02.1", 5.0, p=p)
    with pytest.raises(AssertionError, match="Euler"):
        check("02.1", 1.0, p=p)
    answer = SOLUTION_FUNCS["02.1"](p)
    assert 3.8 < answer < 4.5  # RK4 is fourth order
    with pytest.raises(AssertionError, match="log"):
        check("02.1", 2.0**answer, p=p)  # the error ratio instead of its log


def test_02_2_grader_is_the_closed_form_and_flags_euler():
    p = VEHICLES["other"]
    Ts = 0.1
    closed_form = (1.0 - np.exp(-p.d_u / p.m * Ts)) / p.d_u
    assert check("02.2", closed_form, p=p)
    with pytest.raises(AssertionError, match="Euler"):
        check("02.2", Ts / p.m, p=p)


def test_manoeuvre_inputs_and_validation():
    man = course_manoeuvre()
    assert man.T_end == pytest.approx(6.0)
    U = man.inputs(0.4)
    assert U.shape == (15, 4)
    np.testing.assert_array_equal(U[:5], np.tile(man.F_segments[0], (5, 1)))
    np.testing.assert_array_equal(man.inputs(0.1)[20:40], np.tile(man.F_segments[1], (20, 1)))
    with pytest.raises(ValueError, match="Ts must divide"):
        man.inputs(0.3)
    with pytest.raises(ValueError, match="Ts"):
        man.inputs(-0.1)
    with pytest.raises(ValueError, match="durations"):
        exercises.Manoeuvre(np.zeros(6), np.array([1.0, -1.0]), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="F_segments"):
        exercises.Manoeuvre(np.zeros(6), np.array([1.0]), np.zeros((2, 4)))


# ------------------------------------------------------------ rounded answers


#: The correctly rounded answers a reviewer typed for the course vehicle, with the answer the
#: grader computes (first six figures); each must pass.
ROUNDED = [
    ("02.1", 4.0),  # the textbook order (the measurement gives 4.21)
    ("02.2", 0.00392),
    ("03.1", 2.35e-05),
    ("04.1", 4.36),
    ("04.1", 4.359),
    ("05.1", 0.952),
    ("05.2", 596.57),
    ("08.1", 9.16),
    ("10.1", 2.76),
]


@pytest.mark.parametrize(("key", "answer"), ROUNDED)
def test_correctly_rounded_answers_pass(key, answer):
    p = VEHICLES["d17"]
    assert check(key, answer, **_context(key, p)) is True


NUMERIC = ["01.1", "02.2", "03.1", "04.1", "05.1", "05.2", "08.1", "10.1"]


def _round_sig(x: float, digits: int) -> float:
    return float(f"{x:.{digits - 1}e}")


@pytest.mark.parametrize("vehicle", sorted(VEHICLES))
@pytest.mark.parametrize("key", NUMERIC)
def test_rounding_to_three_or_more_figures_passes_and_to_two_asks_for_more(key, vehicle):
    p = VEHICLES[vehicle]
    exact = float(SOLUTION_FUNCS[key](p))
    for digits in (3, 4, 6):
        assert check(key, _round_sig(exact, digits), **_context(key, p)) is True
    two = _round_sig(exact, 2)
    if not np.isclose(two, exact, rtol=1e-6) and abs(two) < 100:  # 690 reads as 3 figures
        # told to give more figures -- or, when the two-figure number is exactly a typical
        # mistake (0.0025 = Ts/m, Euler, for the other vehicle in 02.2), that mistake's hint
        with pytest.raises(AssertionError, match="at least 3 significant figures|Hint: "):
            check(key, two, **_context(key, p))
    off = _round_sig(exact * 1.004, 4)  # 4 figures, off by 0.4 %: wrong, not rounding
    with pytest.raises(AssertionError, match="not right"):
        check(key, off, **_context(key, p))


# ------------------------------------------------------------ code exercises

CODE = ["01.3", "02.3", "03.2", "04.3", "05.3", "06.2", "07.1", "08.2", "09.2", "10.2", "11.1"]


def _as_tightening(kappa):
    from pmpc_edu.tightening import Tightening
    from pmpc_edu.validation import check_eps

    return type("Attempt", (Tightening,), {"name": "chebyshev",
                                           "kappa": lambda self, eps: kappa(check_eps("eps", eps))})


def _typical_mistakes():
    """(key, wrong answer, a phrase of its hint) for every typical mistake a code grader lists."""
    from pmpc_edu.exercises import (
        lesson01,
        lesson02,
        lesson03,
        lesson04,
        lesson05,
        lesson07,
        lesson08,
        lesson09,
        lesson10,
        lesson11,
    )

    tables = {
        "01.3": lesson01._kinetics_mistakes(),
        "02.3": lesson02._A_mistakes(),
        "03.2": lesson03._covariance_mistakes(),
        "04.3": lesson04._kappa_mistakes(),
        "05.3": lesson05._riccati_mistakes(),
        "07.1": lesson07._linearise_mistakes(),
        "08.2": lesson08._vo_mistakes(),
        "09.2": lesson09._ekf_mistakes(),
        "10.2": lesson10._separation_mistakes(),
        "11.1": [(_as_tightening(f), hint) for f, hint in lesson11._kappa_mistakes()],
    }
    out = []
    for key, table in tables.items():
        for i, (wrong, hint) in enumerate(table):
            out.append(pytest.param(key, wrong, hint, id=f"{key}-mistake{i}"))
    return out


def test_code_exercises_are_the_ones_listed():
    assert set(CODE) <= set(EXERCISES)
    assert {k[:2] for k in CODE} == {f"{i:02d}" for i in range(1, 12)}  # one per lesson
    for key in CODE:
        assert callable(SOLUTION_FUNCS[key](VEHICLES["d17"]))


@pytest.mark.parametrize(("key", "wrong", "hint"), _typical_mistakes())
def test_each_typical_mistake_fails_with_its_own_hint(key, wrong, hint):
    p = VEHICLES["d17"]
    with pytest.raises(AssertionError) as info:
        check(key, wrong, **_context(key, p))
    assert info.value.args[0].startswith(f"{key}: ")
    assert info.value.args[0].endswith(f"Hint: {hint}")


def _cost(form):
    return {
        "solution": lambda x, r, q: cp.quad_form(x, np.diag(q)) - 2 * cp.multiply(q, r) @ x,
        "quad_form(x - r)": lambda x, r, q: cp.quad_form(x - r, np.diag(q)),
        "sign": lambda x, r, q: cp.quad_form(x, np.diag(q)) + 2 * cp.multiply(q, r) @ x,
        "factor 2": lambda x, r, q: cp.quad_form(x, np.diag(q)) - cp.multiply(q, r) @ x,
        "half": lambda x, r, q: 0.5 * cp.quad_form(x, np.diag(q)) - cp.multiply(q, r) @ x,
        "sum of squares": lambda x, r, q: cp.sum(cp.multiply(q, cp.square(x)))
        - 2 * cp.multiply(q, r) @ x,
    }[form]


@pytest.mark.parametrize(
    ("form", "match"),
    [
        ("quad_form(x - r)", "recompiles the problem at every solve"),
        ("sign", "the sign of the linear term"),
        ("factor 2", "has a factor 2"),
        ("half", "not q/2"),
    ],
)
def test_06_2_catches_the_recompile_and_the_algebra(form, match):
    with pytest.raises(AssertionError, match=match):
        check("06.2", _cost(form))


def test_06_2_accepts_any_dpp_form_of_the_cost():
    assert check("06.2", _cost("sum of squares")) is True


def test_reuses_compilation_tells_the_two_forms_apart():
    """The check lesson 06 teaches: is_dcp(dpp=True) is True for both, the solves differ."""
    from pmpc_edu.exercises import reuses_compilation

    rng = np.random.default_rng(6)
    verdicts = {}
    for form in ("solution", "quad_form(x - r)"):
        x, r = cp.Variable(4), cp.Parameter(4)
        problem = cp.Problem(cp.Minimize(_cost(form)(x, r, np.arange(1.0, 5.0))), [x <= 1])
        assert problem.is_dcp(dpp=True)
        verdicts[form] = reuses_compilation(problem, r, [rng.normal(size=4) for _ in range(2)])
    assert verdicts == {"solution": True, "quad_form(x - r)": False}


def test_04_3_and_11_1_demand_a_value_error_for_bad_eps():
    def no_check(eps):
        return np.sqrt((1.0 - eps) / eps)

    with pytest.raises(AssertionError, match="raise ValueError"):
        check("04.3", no_check)
    unchecked = type("C", (SOLUTION_FUNCS["11.1"](None),), {"kappa": lambda s, e: e**-0.5})
    with pytest.raises(AssertionError, match="raise ValueError"):
        check("11.1", unchecked)


def test_11_1_wants_a_tightening_class_with_its_name_and_the_base_margin():
    good = SOLUTION_FUNCS["11.1"](None)
    with pytest.raises(AssertionError, match="not an instance"):
        check("11.1", good())
    with pytest.raises(AssertionError, match="name = 'chebyshev'"):
        check("11.1", type("C", (good,), {"name": "cheb"}))
    broken = type("C", (good,), {"margin": lambda self, h, Sigma, eps: self.kappa(eps) * h.sum()})
    with pytest.raises(AssertionError, match="do not override margin"):
        check("11.1", broken)


def test_code_grader_reports_a_crash_and_a_wrong_shape():
    p = VEHICLES["d17"]

    def crashes(nu, F, p):
        raise ZeroDivisionError("oops")

    with pytest.raises(AssertionError, match="raised ZeroDivisionError: oops"):
        check("01.3", crashes, p=p)
    with pytest.raises(AssertionError, match=r"shapes \[\(4,\)\], expected \[\(3,\)\]"):
        check("01.3", lambda nu, F, p: np.zeros(4), p=p)
    with pytest.raises(AssertionError, match="forget the return statement"):
        check("03.2", lambda Sigma, A, B, K, B_d, W_d: None)
    def in_place(x_pred, P_pred, y, H, R_v):  # writes into its inputs, then answers right
        x_hat, P_hat = SOLUTION_FUNCS["09.2"](None)(x_pred, P_pred, y, H, R_v)
        x_pred[:], P_pred[:] = 0.0, 0.0
        return x_hat, P_hat

    assert check("09.2", in_place)  # graded on copies: the reference sees the original inputs

    def skeleton(p_A, v_A, p_B, v_B, R):  # the lesson's cell before the student fills it in
        raise NotImplementedError

    with pytest.raises(AssertionError, match="raised NotImplementedError"):
        check("08.2", skeleton)
