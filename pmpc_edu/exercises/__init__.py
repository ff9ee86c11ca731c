r"""Course helpers and exercise checks for the lessons (``lessons/NN_topic.ipynb``).

* :func:`fast_mode`, :func:`by_mode` -- the ``PMPC_FAST`` switch that shortens anything long,
  so the test suite can run every lesson top to bottom in seconds.
* :func:`check` -- grades the answer a student wrote into an exercise cell. It prints
  ``not attempted yet`` for ``None``, raises :class:`AssertionError` with a hint for a wrong
  answer and prints ``correct`` otherwise. Every grader **computes the right answer itself from
  the library** (never a number copied from ``lessons/solutions/``), from the objects the lesson
  passes in as keyword context (e.g. ``p=p``, the vehicle of the lesson).
* :func:`course_manoeuvre` -- the thrust schedule that lesson 02 and its check share.

This package holds the machinery (the registry, :func:`check` and the answer parsers
``_number``, ``_vector``, ``_flags``, ``_compare``); the graders live in one module per lesson,
``exercises/lessonNN.py``, all imported at the end of this file so that ``import
pmpc_edu.exercises`` registers every exercise.

Adding an exercise ``NN.k`` (see ``lessons/README.md``): in ``exercises/lessonNN.py`` (a new
lesson: a new module, added to the import list at the end of this file) write
``_grade_NN_k(answer, **context)`` that raises ``AssertionError`` (via :func:`_compare`) and
register it with ``@_exercise("NN.k", "question", needs=("p", ...))``.
"""

from __future__ import annotations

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


def _exercise(key: str, question: str, needs: tuple[str, ...] = ()):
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


def _number(key: str, answer) -> float:
    try:
        value = np.asarray(answer, dtype=float)
    except (TypeError, ValueError):
        raise AssertionError(f"{key}: expected a single number, got {answer!r}") from None
    if value.size != 1 or not np.isfinite(value).all():
        raise AssertionError(f"{key}: expected a single finite number, got {answer!r}")
    return float(value.reshape(()))


def _vector(key: str, answer, n: int) -> np.ndarray:
    try:
        value = np.asarray(answer, dtype=float)
    except (TypeError, ValueError):
        raise AssertionError(f"{key}: expected {n} numbers, got {answer!r}") from None
    if value.shape != (n,) or not np.isfinite(value).all():
        raise AssertionError(f"{key}: expected {n} finite numbers (shape ({n},)), got {answer!r}")
    return value


def _compare(key, value, expected, *, rtol, atol=0.0, hint, mistakes=()):
    """Pass if ``value`` is close to ``expected``; otherwise raise with the matching hint.

    ``mistakes`` is a sequence of (value of a typical wrong answer, hint for that mistake).
    """
    if np.isclose(value, expected, rtol=rtol, atol=atol):
        return
    for wrong, why in mistakes:
        if np.isclose(value, wrong, rtol=rtol, atol=atol):
            raise AssertionError(f"{key}: {value:.6g} is not right. Hint: {why}")
    raise AssertionError(f"{key}: {value:.6g} is not right. Hint: {hint}")


def _require_vehicle(p) -> USVParams:
    if not isinstance(p, USVParams):
        raise ValueError(f"p must be a USVParams, got {type(p).__name__}")
    return p


def _flags(key: str, answer, names: tuple[str, ...]) -> np.ndarray:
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
    flags = _vector(key, answer, len(names))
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
)
