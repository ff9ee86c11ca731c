"""Graders of lesson 13 (stochastic-MPC concepts), both ways: the solution passes, each typical
mistake fails with its own hint, a correctly rounded number passes, and the expected values are
recomputed here independently (sampling, closed forms) rather than read from the grader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.stats import norm
from support import load_file

from pmpc_edu.exercises import EXERCISES, check
from pmpc_edu.exercises import lesson13 as l13

SOLUTION = (Path(__file__).resolve().parents[1] / "lessons" / "solutions"
            / "13_stochastic_mpc_concepts.py")


@pytest.fixture(scope="module")
def solution():
    return load_file(SOLUTION, "solutions_13")


def test_lesson_13_registers_a_code_and_a_numeric_exercise():
    assert {k for k in EXERCISES if k.startswith("13.")} == {"13.1", "13.2"}
    assert all(EXERCISES[k].needs == () for k in ("13.1", "13.2"))


def test_13_1_solution_passes(solution, capsys):
    assert check("13.1", solution.exercise_1()) is True
    assert capsys.readouterr().out.strip() == "13.1: correct."


def test_13_1_reference_is_the_bonferroni_split_by_hand():
    rng = np.random.default_rng(0)
    for r in (1, 2, 3, 5):
        H = rng.normal(size=(r, 4))
        L = rng.normal(size=(4, 4))
        S = L @ L.T
        by_hand = norm.ppf(1 - 0.1 / r) * np.sqrt(np.diag(H @ S @ H.T))
        np.testing.assert_allclose(l13._joint_margins(H, S, 0.1), by_hand, rtol=1e-12)


@pytest.mark.parametrize(("index", "mistake"), list(enumerate(l13._margin_mistakes())))
def test_13_1_each_typical_mistake_fails_with_its_own_hint(index, mistake):
    wrong, hint = mistake
    with pytest.raises(AssertionError) as info:
        check("13.1", wrong)
    assert info.value.args[0].startswith("13.1: wrong result for ")
    assert info.value.args[0].endswith(f"Hint: {hint}")


def test_13_1_rejects_a_non_function_a_crash_and_a_scalar(solution):
    with pytest.raises(AssertionError, match="expected a function"):
        check("13.1", 0.5)

    def crashes(H, Sigma, eps):
        raise RuntimeError("boom")

    with pytest.raises(AssertionError, match="raised RuntimeError: boom"):
        check("13.1", crashes)

    def first_row_only(H, Sigma, eps):  # a scalar instead of an (r,) array
        return solution.exercise_1()(H, Sigma, eps)[0]

    with pytest.raises(AssertionError, match="wrong result"):
        check("13.1", first_row_only)


def test_13_2_expected_value_by_sampling():
    """The closed form against 2e6 draws of the Gaussian the question describes."""
    s, v_max, eps = l13.SIGMA_13_2, l13.V_MAX_13_2, l13.EPS_13_2
    v_bar = v_max - norm.ppf(1 - eps) * s
    v = v_bar + s * np.random.default_rng(1302).standard_normal(2_000_000)
    rate = np.mean(np.abs(v) > v_max)
    expected = l13.box_exit_probability(s, v_max, eps)
    assert abs(rate - expected) < 4 * np.sqrt(expected * (1 - expected) / v.size)
    assert 0.18 < expected < 0.19  # between eps and 2 eps: both sides are within reach


def test_13_2_solution_and_rounded_answers_pass(solution):
    exact = solution.exercise_2()
    assert check("13.2", exact) is True
    for digits in (3, 4, 6):
        assert check("13.2", float(f"{exact:.{digits - 1}e}")) is True
    assert check("13.2", 0.183) is True


def test_13_2_two_figures_ask_for_more_and_wrong_numbers_get_their_hints():
    with pytest.raises(AssertionError, match="at least 3 significant figures"):
        check("13.2", 0.18)
    for wrong, phrase in [(0.1, "only the upper side"), (0.2, "worst case"),
                          (0.08301, "only the lower side"), (0.182, "centre of the box"),
                          (0.1838, "add the two disjoint tails")]:  # fmt: skip
        with pytest.raises(AssertionError, match=phrase):
            check("13.2", wrong)


def test_13_2_malformed_answers_are_assertions():
    for bad in ("one", [0.1, 0.2], float("nan")):
        with pytest.raises(AssertionError, match="expected"):
            check("13.2", bad)
