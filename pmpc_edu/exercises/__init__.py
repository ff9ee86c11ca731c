r"""Course helpers and exercise checks for the lessons (``lessons/NN_topic.ipynb``).

* :func:`fast_mode`, :func:`by_mode` -- the ``PMPC_FAST`` switch that shortens anything long,
  so the test suite can run every lesson top to bottom in seconds.
* :func:`check` -- grades the answer a student wrote into an exercise cell. It prints
  ``not attempted yet`` for ``None``, raises :class:`AssertionError` with a hint for a wrong
  answer and prints ``correct`` otherwise. Every grader **computes the right answer itself from
  the library** (never a number copied from ``lessons/solutions/``), from the objects the lesson
  passes in as keyword context (e.g. ``p=p``, the vehicle of the lesson).
* :func:`course_manoeuvre` -- the thrust schedule that lesson 02 and its check share.
* :func:`reuses_compilation` -- does a cvxpy problem compile once (lesson 06 and its check)?

Two kinds of exercise: a **number** (or flags), accepted when it is right or correctly rounded
to at least :data:`MIN_DIGITS` significant figures, and **code**: the student writes a function
(or a class) and the grader calls it on edge cases and random cases drawn from a seeded
``numpy.random.Generator``, compares each result with the library's, and, for a wrong result,
looks for the typical mistake that reproduces it to give that mistake's hint.

This package holds the machinery (the registry, :func:`check` and the answer parsers
``read_number``, ``read_vector``, ``read_flags``, ``compare_answer``); the graders live in
one module per lesson,
``exercises/lessonNN.py``, all imported at the end of this file so that ``import
pmpc_edu.exercises`` registers every exercise.

Adding an exercise ``NN.k`` (see ``lessons/README.md``): in ``exercises/lessonNN.py`` (a new
lesson: a new module, added to the import list at the end of this file) write
``_grade_NN_k(answer, **context)`` that raises ``AssertionError`` (via :func:`compare_answer`) and
register it with ``@grader("NN.k", "question", needs=("p", ...))``.
"""

from __future__ import annotations

import copy
import decimal
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from ..params import NF, NX, USVParams
from ..validation import as_array, check_positive

__all__ = [
    "EXERCISES",
    "Exercise",
    "Manoeuvre",
    "by_mode",
    "check",
    "course_manoeuvre",
    "fast_mode",
    "reuses_compilation",
]

_TRUE, _FALSE = ("1", "true", "yes", "on"), ("", "0", "false", "no", "off")


def fast_mode() -> bool:
    """True when the environment variable ``PMPC_FAST`` asks for the short version of a lesson.

    Accepted values (case-insensitive): ``1, true, yes, on`` (fast) and ``0, false, no, off`` or
    unset/empty (full). Anything else raises ``ValueError``.
    """
    value = os.environ.get("PMPC_FAST", "").strip().lower()
    if value in _TRUE:
        return True
    if value in _FALSE:
        return False
    raise ValueError(
        f"PMPC_FAST must be one of {_TRUE + _FALSE[1:]} or unset, got {os.environ['PMPC_FAST']!r}"
    )


def by_mode(full, fast):
    """Return ``fast`` in fast mode (``PMPC_FAST=1``) and ``full`` otherwise."""
    return fast if fast_mode() else full


# --------------------------------------------------------------------------- the manoeuvre


@dataclass(frozen=True)
class Manoeuvre:
    """A piecewise-constant thrust schedule from an initial state (lesson 02).

    Attributes
    ----------
    x0 : (6,) array
        Initial state (x, y, psi, u, v, r).
    durations : (K,) array
        Length of each segment [s] (> 0).
    F_segments : (K, 4) array
        Thrust held during each segment [N].
    """

    x0: np.ndarray
    durations: np.ndarray
    F_segments: np.ndarray = field(repr=False)

    def __post_init__(self):
        d = as_array("durations", self.durations, (None,))
        if d.size == 0 or np.any(d <= 0):
            raise ValueError("durations must be a non-empty array of values > 0")
        object.__setattr__(self, "x0", as_array("x0", self.x0, (NX,)))
        object.__setattr__(self, "durations", d)
        F_seg = as_array("F_segments", self.F_segments, (d.size, NF))
        object.__setattr__(self, "F_segments", F_seg)

    @property
    def T_end(self) -> float:
        """Total duration [s]."""
        return float(np.sum(self.durations))

    def inputs(self, Ts: float) -> np.ndarray:
        """Thrusts (K, 4) held over the K = T_end/Ts steps of length ``Ts``.

        ``Ts`` must divide every segment, so the held inputs equal the schedule exactly.
        """
        Ts = check_positive("Ts", Ts)
        per_segment = self.durations / Ts
        if not np.allclose(per_segment, np.round(per_segment), rtol=0.0, atol=1e-9):
            raise ValueError(f"Ts must divide every segment duration {self.durations}, got {Ts}")
        return np.repeat(self.F_segments, np.round(per_segment).astype(int), axis=0)


def course_manoeuvre() -> Manoeuvre:
    """The lesson-02 manoeuvre: 6 s from surge 1 m/s -- accelerate, turn, push sideways.

    Segments of 2 s: F = (10, 10, 0, 0), (8, 2, 3, -3), (0, 0, -5, -5) N, from
    x0 = (0, 0, 0, 1, 0, 0). Every Ts in {0.4, 0.2, 0.1, 0.05, 0.025, ...} divides the segments.
    """
    return Manoeuvre(
        x0=np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0]),
        durations=np.array([2.0, 2.0, 2.0]),
        F_segments=np.array(
            [[10.0, 10.0, 0.0, 0.0], [8.0, 2.0, 3.0, -3.0], [0.0, 0.0, -5.0, -5.0]]
        ),
    )


# --------------------------------------------------------------------------- the registry


@dataclass(frozen=True)
class Exercise:
    """One registered exercise: its key ``"NN.k"``, the question, the context it needs."""

    key: str
    question: str
    grade: Callable[..., None] = field(repr=False)
    needs: tuple[str, ...] = ()


_REGISTRY: dict[str, Exercise] = {}
#: Read-only view of every registered exercise, by key ("01.1", ...).
EXERCISES = MappingProxyType(_REGISTRY)


def grader(key: str, question: str, needs: tuple[str, ...] = ()):
    def register(grade):
        _REGISTRY[key] = Exercise(key, question, grade, tuple(needs))
        return grade

    return register


def check(key: str, answer, **context) -> bool | None:
    """Grade ``answer`` to exercise ``key``; the lesson passes its objects as ``context``.

    Returns ``None`` (and prints ``not attempted yet``) when ``answer`` is ``None``, ``True``
    (and prints ``correct``) for a right answer; raises ``AssertionError`` with a hint for a
    wrong one, and ``ValueError`` for an unknown key or missing context (e.g. ``p=p``).
    """
    if key not in _REGISTRY:
        raise ValueError(f"key must be one of {sorted(_REGISTRY)}, got {key!r}")
    ex = _REGISTRY[key]
    missing = [name for name in ex.needs if name not in context]
    extra = [name for name in context if name not in ex.needs]
    if missing or extra:
        raise ValueError(
            f"check({key!r}) takes context {list(ex.needs)} as keywords, "
            f"missing {missing}, unexpected {extra}"
        )
    if answer is None:
        print(f"{key}: not attempted yet -- replace None with your answer and run again.")
        return None
    ex.grade(answer, **context)
    print(f"{key}: correct.")
    return True


def read_number(key: str, answer) -> float:
    try:
        value = np.asarray(answer, dtype=float)
    except (TypeError, ValueError):
        raise AssertionError(f"{key}: expected a single number, got {answer!r}") from None
    if value.size != 1 or not np.isfinite(value).all():
        raise AssertionError(f"{key}: expected a single finite number, got {answer!r}")
    return float(value.reshape(()))


def read_vector(key: str, answer, n: int) -> np.ndarray:
    try:
        value = np.asarray(answer, dtype=float)
    except (TypeError, ValueError):
        raise AssertionError(f"{key}: expected {n} numbers, got {answer!r}") from None
    if value.shape != (n,) or not np.isfinite(value).all():
        raise AssertionError(f"{key}: expected {n} finite numbers (shape ({n},)), got {answer!r}")
    return value


#: Fewest significant figures a rounded answer must give to be accepted as rounded.
MIN_DIGITS = 3


def _given_precision(value: float) -> tuple[int, float]:
    """(significant figures, half a unit in the last figure) of ``value`` as written.

    A float typed as ``4.36`` keeps that shortest representation (``repr``), so the digits the
    student gave are recoverable: ``4.36`` -> (3, 0.005), ``2.35e-05`` -> (3, 5e-08),
    ``596.57`` -> (5, 0.005). A whole number counts all its digits (``690`` -> (3, 0.5)). A
    computed value carries ~16 figures and a negligible half-unit.
    """
    if value == 0.0:
        return 1, 0.5
    d = decimal.Decimal(repr(float(value)))
    if d == d.to_integral_value() and abs(d) < 10**15:  # 690 counts as three figures
        return len(str(abs(int(d)))), 0.5
    digits = d.normalize().as_tuple()  # 4.360 -> 4.36
    return len(digits.digits), 0.5 * 10.0 ** digits.exponent


def _close(value, expected, rtol, atol, half_unit) -> bool:
    tol = max(atol + rtol * abs(expected), half_unit * (1.0 + 1e-9))
    return bool(abs(value - expected) <= tol)


def compare_answer(key, value, expected, *, rtol, atol=0.0, hint, mistakes=(), rounding=True):
    """Pass if ``value`` is close to ``expected``; otherwise raise with the matching hint.

    ``mistakes`` is a sequence of (value of a typical wrong answer, hint for that mistake).
    With ``rounding`` (the default) an answer rounded correctly to the figures it gives passes
    if it gives at least :data:`MIN_DIGITS` of them (``4.36`` or ``4.359`` for 4.35890); one
    rounded to fewer is told to give more figures instead of being sent to a method hint
    (unless it is exactly a listed typical mistake, whose hint comes first).
    """
    n_digits, half = _given_precision(value) if rounding else (0, 0.0)
    enough = n_digits >= MIN_DIGITS
    if _close(value, expected, rtol, atol, half if enough else 0.0):
        return
    for wrong, why in mistakes:  # first: a typical mistake that gives this very number
        if _close(value, wrong, rtol, atol, half if enough else 0.0):
            raise AssertionError(f"{key}: {value:.6g} is not right. Hint: {why}")
    if rounding and not enough and _close(value, expected, rtol, atol, half):
        raise AssertionError(
            f"{key}: {value:.6g} agrees with the answer to the {n_digits} figure(s) you gave; "
            f"give at least {MIN_DIGITS} significant figures."
        )
    raise AssertionError(f"{key}: {value:.6g} is not right. Hint: {hint}")


# --------------------------------------------------------------------------- code graders


def read_function(key: str, answer, what: str):
    """The student's function (or class), or an AssertionError saying one is expected."""
    if not callable(answer):
        raise AssertionError(
            f"{key}: expected a function ({what}), got {answer!r}. Write the def in the cell "
            "above, then set the answer to its name (no parentheses)."
        )
    return answer


def _outputs(result) -> tuple[np.ndarray, ...]:
    items = result if isinstance(result, tuple) else (result,)
    return tuple(np.asarray(item, dtype=float) for item in items)


def _same(got, want, rtol, atol) -> bool:
    if got is None or want is None:
        return False
    return len(got) == len(want) and all(
        g.shape == w.shape and np.allclose(g, w, rtol=rtol, atol=atol, equal_nan=False)
        for g, w in zip(got, want, strict=True)
    )


def call_student(key: str, func, label: str, args: tuple, *, copy_args: bool = True):
    """``func(*args)``, on copies of the args unless ``copy_args`` is False (the student's code
    may write into its inputs; cvxpy expressions must be built on the caller's objects)."""
    try:
        with np.errstate(all="ignore"):  # a 1/0 in the student's code is judged by its result
            return func(*(copy.deepcopy(args) if copy_args else args))
    except Exception as exc:  # the student's code: any error is feedback, not a crash
        raise AssertionError(
            f"{key}: your function raised {type(exc).__name__}: {exc} for {label}."
        ) from exc


def grade_function(key, func, cases, reference, *, hint, mistakes=(), rtol=1e-7, atol=1e-9):
    """Test ``func`` on every case against ``reference``; raise with the best-matching hint.

    ``cases`` is a sequence of (label, args) -- edge cases first, then random ones; ``reference``
    and every typical mistake in ``mistakes`` (a sequence of (wrong function, hint)) take the
    same args. A mistake that reproduces the student's outputs on every case gives its hint;
    failing that, one that reproduces the first failing case; failing that, ``hint``.
    """
    got, want = [], []
    failed = None
    for label, args in cases:
        result = call_student(key, func, label, args)
        if result is None:
            raise AssertionError(f"{key}: your function returned None for {label}: did you "
                                 "forget the return statement?")  # fmt: skip
        try:
            out = _outputs(result)
        except (TypeError, ValueError) as exc:
            raise AssertionError(
                f"{key}: for {label} your function returned something that is not numbers "
                f"({exc}); return what the question asks for."
            ) from None
        expected = _outputs(reference(*args))
        got.append(out)
        want.append(expected)
        if failed is None and not _same(out, expected, rtol, atol):
            failed = len(got) - 1
    if failed is None:
        return
    label = cases[failed][0]
    wrong_outputs = []
    for wrong, why in mistakes:
        try:
            with np.errstate(all="ignore"):
                outs = [_outputs(wrong(*args)) for _, args in cases]
        except (ArithmeticError, ValueError, np.linalg.LinAlgError):
            outs = [None] * len(cases)  # this mistake is undefined here: it cannot match
        wrong_outputs.append(outs)
        if all(_same(g, w, rtol, atol) for g, w in zip(got, outs, strict=True)):
            raise AssertionError(f"{key}: wrong result for {label}. Hint: {why}")
    for (_, why), outs in zip(mistakes, wrong_outputs, strict=True):
        if _same(got[failed], outs[failed], rtol, atol):
            raise AssertionError(f"{key}: wrong result for {label}. Hint: {why}")
    shapes = [g.shape for g in got[failed]], [w.shape for w in want[failed]]
    detail = f" (shapes {shapes[0]}, expected {shapes[1]})" if shapes[0] != shapes[1] else ""
    raise AssertionError(f"{key}: wrong result for {label}{detail}. Hint: {hint}")


def rejects_bad_eps(key: str, func, call: str) -> None:
    """Raise unless ``func(eps)`` raises ValueError for every eps outside (0, 1)."""
    for bad in (0.0, 1.0, -0.1, 1.5, float("nan")):
        try:
            call_student(key, func, f"eps = {bad}", (bad,))
        except AssertionError as exc:
            if isinstance(exc.__cause__, ValueError):
                continue
            raise AssertionError(
                f"{key}: for eps = {bad} raise ValueError (not {type(exc.__cause__).__name__}), "
                "naming eps and the range 0 < eps < 1."
            ) from None
        raise AssertionError(
            f"{key}: {call}({bad}) returned a value; a probability outside 0 < eps < 1 has no "
            "back-off: raise ValueError naming eps and the accepted range."
        )


def make_cases(rng: np.random.Generator, edge, draw, n_random: int = 5) -> list:
    """Edge cases (a list of (label, args)) followed by ``n_random`` draws ``draw(rng)``."""
    return list(edge) + [(f"random case {i + 1}", draw(rng)) for i in range(n_random)]


def require_vehicle(p) -> USVParams:
    if not isinstance(p, USVParams):
        raise ValueError(f"p must be a USVParams, got {type(p).__name__}")
    return p


def read_flags(key: str, answer, names: tuple[str, ...]) -> np.ndarray:
    """Answer as booleans over ``names``: a collection of names or one 0/1 flag per name."""
    if isinstance(answer, str):
        answer = [answer]
    items = list(answer) if isinstance(answer, (list, tuple, set, frozenset)) else None
    if items and all(isinstance(a, str) for a in items):
        picked = {a.strip().lower() for a in items}
        unknown = picked - set(names)
        if unknown:
            raise AssertionError(f"{key}: expected names from {list(names)}, got {sorted(unknown)}")
        return np.array([n in picked for n in names])
    flags = read_vector(key, answer, len(names))
    if not np.all((flags == 0) | (flags == 1)):
        raise AssertionError(f"{key}: expected one 0/1 (False/True) flag per formulation {names}")
    return flags.astype(bool)


# --------------------------------------------------------------------------- the graders
# Imported last: each module registers its exercises with the machinery defined above.
from . import (  # noqa: E402, F401
    lesson01,
    lesson02,
    lesson03,
    lesson04,
    lesson05,
    lesson06,
    lesson07,
    lesson08,
    lesson09,
    lesson10,
    lesson11,
    lesson12,
    lesson13,
    lesson14,
)
from .lesson06 import reuses_compilation  # noqa: E402
