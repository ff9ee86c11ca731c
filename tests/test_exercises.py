"""Exercise checks (pmpc_edu.exercises) against the solutions in lessons/solutions/.

Every solution must pass its check, a deliberately wrong answer must fail it (so the checks can
fail), and ``None`` must print "not attempted". The solutions are run for two different vehicles,
so a check that hard-coded the answer for one of them would fail for the other.
"""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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
        spec = importlib.util.spec_from_file_location(f"solutions_{path.stem}", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        for name in dir(module):
            match = re.fullmatch(r"exercise_(\d+)", name)
            if match:
                found[f"{path.name[:2]}.{match.group(1)}"] = getattr(module, name)
    return found


SOLUTION_FUNCS = _load_solutions()
KEYS = sorted(SOLUTION_FUNCS)


def _wrong(answer):
    """A wrong answer of the same kind: scaled and shifted (fails any sensible check)."""
    a = np.asarray(answer, dtype=float)
    return float(1.5 * a + 1.0) if a.ndim == 0 else 1.5 * a + np.arange(1.0, a.size + 1)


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
