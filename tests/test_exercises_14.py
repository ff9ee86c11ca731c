"""Lesson 14's exercise graders both ways: the solution passes, each typical mistake fails with
its own hint, correctly rounded numbers pass, a wrong number does not."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from support import load_file

from pmpc_edu import estimation
from pmpc_edu import obstacles as obs
from pmpc_edu.exercises import EXERCISES, check, lesson14

SOLUTION = (Path(__file__).resolve().parents[1] / "lessons" / "solutions"
            / "14_uncertain_obstacles.py")


@pytest.fixture(scope="module")
def solution():
    return load_file(SOLUTION, "solutions_14")


def test_lesson_14_registers_three_exercises():
    assert {k for k in EXERCISES if k.startswith("14.")} == {"14.1", "14.2", "14.3"}
    assert all(EXERCISES[k].needs == () for k in ("14.1", "14.2", "14.3"))


@pytest.mark.parametrize("k", [1, 2, 3])
def test_the_solution_passes(solution, k, capsys):
    assert check(f"14.{k}", getattr(solution, f"exercise_{k}")()) is True
    assert capsys.readouterr().out.strip() == f"14.{k}: correct."


def test_the_solutions_agree_with_the_library_independently(solution):
    """The by-hand solution against the library on draws the grader does not use."""
    rng = np.random.default_rng(14)
    predict, backoff = solution.exercise_1(), solution.exercise_2()
    for _ in range(5):
        L = rng.normal(size=(4, 4))
        z, P, dt, q = rng.normal(size=4), L @ L.T, rng.uniform(0.01, 2.0), rng.uniform(0, 1)
        for a, b in zip(predict(z, P, dt, q), estimation.cv_predict(z, P, dt, q), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)
        n = rng.normal(size=(6, 2))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        A, B = rng.normal(size=(2, 6, 2, 2))
        Sv, So = A @ A.transpose(0, 2, 1), B @ B.transpose(0, 2, 1)
        np.testing.assert_allclose(backoff(n, Sv, So, 3.0), obs.chance_margin(n, Sv + So, 3.0),
                                   rtol=1e-12)  # fmt: skip


def test_the_predicted_covariance_is_the_sum_of_the_steps():
    """Obstacle.covariance_at (the 14.3 grader) equals F P F^T + W iterated over 20 steps."""
    c = lesson14.TRACK_14_3
    P = np.diag([c["position_sd"] ** 2] * 2 + [c["velocity_sd"] ** 2] * 2)
    z = np.zeros(4)
    for _ in range(20):
        z, P = estimation.cv_predict(z, P, c["ahead"] / 20, c["accel_psd"])
    ob = obs.Obstacle("t", (0.0, 0.0), position_cov=c["position_sd"] ** 2 * np.eye(2),
                      velocity_cov=c["velocity_sd"] ** 2 * np.eye(2), accel_psd=c["accel_psd"])
    np.testing.assert_allclose(ob.covariance_at(c["ahead"]), P[:2, :2], rtol=1e-12)
    assert check("14.3", float(np.sqrt(P[0, 0]))) is True


def _mistakes():
    out = []
    for key, table in (("14.1", lesson14._cv_mistakes()), ("14.2", lesson14._backoff_mistakes())):
        for i, (wrong, hint) in enumerate(table):
            out.append(pytest.param(key, wrong, hint, id=f"{key}-mistake{i}"))
    return out


@pytest.mark.parametrize(("key", "wrong", "hint"), _mistakes())
def test_each_typical_mistake_fails_with_its_own_hint(key, wrong, hint):
    with pytest.raises(AssertionError) as info:
        check(key, wrong)
    assert info.value.args[0].startswith(f"{key}: ")
    assert info.value.args[0].endswith(f"Hint: {hint}")


def test_14_3_mistakes_get_their_hints(solution):
    c = lesson14.TRACK_14_3
    sp, sv, q, s = c["position_sd"], c["velocity_sd"], c["accel_psd"], c["ahead"]
    for wrong, phrase in [
        (np.sqrt(sp**2 + s**2 * sv**2), "adds q s\\^3 / 3"),
        (np.sqrt(sp**2 + s**2 * sv**2 + q * s**4 / 4), "piecewise-constant"),
        (sp**2 + s**2 * sv**2 + q * s**3 / 3, "variance"),
        (sp + s * sv + np.sqrt(q * s**3 / 3), "do not add"),
    ]:
        with pytest.raises(AssertionError, match=phrase):
            check("14.3", float(wrong))


@pytest.mark.parametrize("typed", [0.443, 0.4435, 0.44347, 0.443471])
def test_14_3_accepts_correct_rounding(typed):
    assert check("14.3", typed) is True


def test_14_3_rejects_too_few_figures_and_a_wrong_fourth(solution):
    with pytest.raises(AssertionError, match="at least 3 significant figures"):
        check("14.3", 0.44)
    with pytest.raises(AssertionError, match="not right"):
        check("14.3", round(solution.exercise_3() * 1.004, 4))


def test_code_graders_report_a_crash_and_a_missing_return():
    def crashes(*args):
        raise RuntimeError("boom")

    def forgets(*args):
        return None

    for key in ("14.1", "14.2"):
        with pytest.raises(AssertionError, match="raised RuntimeError: boom"):
            check(key, crashes)
        with pytest.raises(AssertionError, match="returned None"):
            check(key, forgets)
        with pytest.raises(AssertionError, match="expected a function"):
            check(key, 3.0)
