"""Argument checks shared by every module.

Each check raises a :class:`ValueError` that names the offending argument and the accepted range,
so a wrong input is reported where it enters the toolkit, never silently clipped.
"""

from __future__ import annotations

import numbers

import numpy as np

__all__ = [
    "LIMITS",
    "ScenarioWarning",
    "as_array",
    "check_int",
    "int_arg",
    "float_arg",
    "check_limited",
    "check_seed",
    "check_steps",
    "frozen_array",
    "check_eps",
    "check_finite",
    "check_positive",
    "check_psd",
    "check_psd_stack",
    "check_nonnegative",
    "number_of_steps",
]


class ScenarioWarning(UserWarning):
    """A scenario that runs but is physically inconsistent (an obstacle overlapping the vessel
    at t = 0, a reference outside the state bounds, time going backwards in ``step``)."""


#: Magnitude limits checked before any work starts, with what they cost at the limit (measured
#: on this 2-core machine with the ``paper`` scenario: a control step takes ~6.5 ms of CPU at
#: N = 15 and ~60 ms at N = 200). Each entry: ``(maximum, what it costs there)``.
LIMITS = {
    "N": (200, "prediction horizon [steps]: the QP has ~28 N variables; a control step takes "
               "~60 ms of CPU at N = 200 (6.5 ms at N = 15), a 70 s paper run ~45 s"),
    "steps": (200_000, "closed-loop samples T_sim / Ts: a SimResult stores ~60 numbers per "
                       "sample (~100 MB at the limit) and the run takes ~22 min at N = 15"),
    "plant_substeps": (1000, "plant RK4 sub-steps per Ts: ~19 ms of CPU per sample at the "
                             "limit, three times the controller's step at N = 15"),
    "runs": (10_000, "Monte Carlo runs per combination"),
    "tasks": (20_000, "Monte Carlo runs in all (runs x combinations): each run keeps ~16 KB "
                      "(its row and 700 solve times) in OUT.runs.jsonl and ~25 KB in memory, "
                      "~320 MB / 500 MB at the limit"),
    "jobs": (256, "worker processes (~200 MB of memory each)"),
    "max_iter": (1000, "SQP iterations per control step"),
    "bench_steps": (10_000, "timed control steps per bench measurement"),
}


def limit(key: str) -> int:
    """The maximum of :data:`LIMITS` ``key``."""
    return LIMITS[key][0]


def check_int(name: str, value, minimum: int | None = 0, maximum: int | None = None) -> int:
    """Return ``value`` as an ``int``; raise unless it is an integer in [minimum, maximum]
    (``None``: unbounded on that side).

    Booleans, floats (even ``2.0``), strings and ``None`` are refused rather than coerced, so
    ``run_index=2.7`` can never silently become run 2.
    """
    if minimum is None:
        want = "an integer" if maximum is None else f"an integer <= {maximum}"
    else:
        want = (f"an integer >= {minimum}" if maximum is None
                else f"an integer in [{minimum}, {maximum}]")
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be {want}, got {value!r}")
    value = int(value)
    if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
        raise ValueError(f"{name} must be {want}, got {value!r}")
    return value


def check_limited(name: str, value, key: str, minimum: int = 1) -> int:
    """:func:`check_int` up to the limit ``LIMITS[key]``; the message says what the limit
    protects against."""
    top, why = LIMITS[key]
    try:
        return check_int(name, value, minimum, top)
    except ValueError as exc:
        if isinstance(value, numbers.Integral) and value > top:
            raise ValueError(f"{exc} (limit: {why})") from None
        raise


def check_seed(name: str, value) -> int:
    """A seed or run index: an integer >= 0 (numpy's SeedSequence accepts up to any size)."""
    return check_int(name, value, 0)


def check_steps(name: str, n_steps: int) -> int:
    """Number of closed-loop samples, at most ``LIMITS["steps"]``."""
    top = limit("steps")
    if n_steps > top:
        raise ValueError(
            f"{name} gives {n_steps} samples; at most {top} are allowed ({LIMITS['steps'][1]})"
        )
    return n_steps


def check_finite(name: str, value) -> float:
    """Return ``value`` as a float; raise if it is not a finite real number."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a finite real number, got {value!r}")
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be a finite real number, got {value!r}")
    return value


def check_positive(name: str, value) -> float:
    """Return ``value`` as a float; raise unless it is finite and > 0."""
    value = check_finite(name, value)
    if value <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return value


def check_nonnegative(name: str, value) -> float:
    """Return ``value`` as a float; raise unless it is finite and >= 0."""
    value = check_finite(name, value)
    if value < 0.0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return value


def check_eps(name: str, eps) -> float:
    """Return a violation probability; raise unless 0 < eps < 1."""
    eps = check_finite(name, eps)
    if not 0.0 < eps < 1.0:
        raise ValueError(f"{name} must lie in the open interval (0, 1), got {eps!r}")
    return eps


def as_array(name: str, value, shape: tuple | None = None, *, finite: bool = True) -> np.ndarray:
    """Convert ``value`` to a float array of the given ``shape`` (``None`` entries are free).

    Raises
    ------
    ValueError
        If the value is not numeric, has the wrong shape, or holds non-finite numbers.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array, got {value!r}") from exc
    if shape is not None:
        ok = arr.ndim == len(shape) and all(
            s is None or s == a for s, a in zip(shape, arr.shape, strict=True)
        )
        if not ok:
            want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
            raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if finite and not np.isfinite(arr).all():
        raise ValueError(f"{name} must hold finite numbers only")
    return arr


def check_psd(name: str, value, n: int | None = None, *, tol: float = 1e-9) -> np.ndarray:
    """Return a symmetric positive semidefinite matrix; raise if it is not one.

    Symmetry is checked to a relative tolerance ``tol`` and the smallest eigenvalue must be
    >= ``-tol`` times the largest magnitude.
    """
    mat = as_array(name, value, (n, n) if n is not None else (None, None))
    if mat.shape[0] != mat.shape[1]:
        raise ValueError(f"{name} must be a square matrix, got shape {mat.shape}")
    return _psd_rule(mat[None], tol, lambda i: name)[0]


def check_psd_stack(name: str, value, n: int | None = None, *,
                    tol: float = 1e-9) -> np.ndarray:
    """:func:`check_psd` for a stack (k, n, n) of matrices at once (one batched eigenvalue
    call); the error names the first offending matrix, ``name[i]``."""
    mats = as_array(name, value, (None, n, n) if n is not None else (None, None, None))
    if mats.shape[1] != mats.shape[2]:
        raise ValueError(f"{name} must be a stack of square matrices, got shape {mats.shape}")
    return _psd_rule(mats, tol, lambda i: f"{name}[{i}]")


def _psd_rule(mats: np.ndarray, tol: float, name_of) -> np.ndarray:
    """The symmetric parts of a stack (k, n, n); raise naming ``name_of(i)`` for the first
    matrix that is not symmetric to ``tol`` relative, or has an eigenvalue below ``-tol``
    times its largest magnitude."""
    sym = 0.5 * (mats + mats.transpose(0, 2, 1))
    if not mats.size:
        return sym
    scale = np.maximum(1.0, np.abs(mats).max(axis=(1, 2)))
    asym = ~(np.abs(mats - mats.transpose(0, 2, 1)).max(axis=(1, 2)) <= tol * scale)
    if asym.any():
        raise ValueError(f"{name_of(int(np.argmax(asym)))} must be symmetric")
    negative = np.linalg.eigvalsh(sym).min(axis=1) < -tol * scale
    if negative.any():
        raise ValueError(f"{name_of(int(np.argmax(negative)))} must be positive semidefinite "
                         "(smallest eigenvalue < 0)")
    return sym


def frozen_array(value) -> np.ndarray:
    """A read-only float copy of ``value`` (the array fields of the frozen dataclasses)."""
    arr = np.array(value, dtype=float)
    arr.setflags(write=False)
    return arr


def number_of_steps(T_sim, Ts: float, name: str = "T_sim") -> int:
    """Number of samples of a run of length ``T_sim``; raises unless T_sim is a finite,
    positive multiple of Ts to 1e-9 relative (a run is never silently shortened or lengthened).
    The one rule for scenario files, ``simulate`` and Monte Carlo."""
    if isinstance(T_sim, bool) or not isinstance(T_sim, numbers.Real):
        raise ValueError(f"{name} must be a number, got {T_sim!r}")
    T = float(T_sim)
    n = int(round(T / Ts)) if np.isfinite(T) else 0
    if n < 1 or abs(n * Ts - T) > 1e-9 * max(1.0, T):
        raise ValueError(f"{name} must be a positive multiple of Ts = {Ts} s, got {T_sim!r}")
    return check_steps(name, n)


def raw_number(text: str):
    """An argparse ``type`` that keeps what was typed: an int, else a float, else the string
    (the command then checks it with :func:`check_int` and names the option and range)."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def int_arg(minimum: int | None = 0, maximum: int | None = None):
    """An argparse ``type`` for an integer option in [minimum, maximum] (message names the
    range; argparse adds the option's name)."""
    import argparse

    def parse(text: str) -> int:
        try:
            value = int(text.strip())
        except ValueError:
            value = text
        try:
            return check_int("value", value, minimum, maximum)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc).replace("value must", "must")) from None

    parse.__name__ = "integer"
    return parse


def float_arg(positive: bool = True):
    """An argparse ``type`` for a finite (by default > 0) real option."""
    import argparse

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be a finite {'positive ' if positive else ''}number, got {text!r}"
            ) from None
        try:
            return (check_positive if positive else check_finite)("value", value)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc).replace("value must", "must")) from None

    parse.__name__ = "number"
    return parse
