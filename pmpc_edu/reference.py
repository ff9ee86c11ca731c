r"""Reference trajectory: a point on a straight line moving at constant speed
(:ref:`choice-reference`, :ref:`choice-calibration-targets`).

The paper's reference is the 45° "ramp" from (0, 0) to (50, 50) m (FOUND-text); its timing is a
project placeholder (:ref:`choice-reference`): 1 m/s per axis, so the point arrives at 50 s and
holds there,

.. math::

    \mathbf x_{ref}(t) = (s, s, \pi/4, 0, 0, 0), \qquad
    s = \min(t \cdot 1\,\mathrm{m/s},\ 50\,\mathrm{m}).

The velocity references are zero on purpose: the lag this leaves in the tracking error is what makes
the paper's IAE about 124 m s (:ref:`choice-reference`, :ref:`choice-calibration`). Heading errors
are wrapped with :func:`wrap_angle`.

Frames (:ref:`choice-frames-signs`): NED, x north, y east, psi from north and clockwise positive, so
the path heading is ``atan2(dy, dx)`` and the unit normal to **starboard** of the path is
:math:`n_s = (\cos(\psi + \pi/2), \sin(\psi + \pi/2)) = (-\sin\psi, \cos\psi)`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import NX
from .validation import as_array, check_int, check_positive

__all__ = ["RampReference", "wrap_angle"]


def wrap_angle(a):
    r"""Wrap angles to the half-open interval (-pi, pi] (:ref:`choice-reference`).

    Parameters
    ----------
    a : float or array_like
        Angles [rad], any shape.

    Returns
    -------
    float or ndarray
        ``a - 2 pi k`` with the integer ``k`` that puts the result in (-pi, pi]; a float for a
        scalar input, otherwise an array of the input's shape.
    """
    arr = np.asarray(a, dtype=float)
    out = np.pi - np.mod(np.pi - arr, 2.0 * np.pi)
    # np.mod can round up to exactly 2 pi for tiny negative arguments; map -pi back to +pi.
    out = np.where(out <= -np.pi, out + 2.0 * np.pi, out)
    # Angles already in range are returned bit for bit (the formula above rounds them).
    out = np.where((arr > -np.pi) & (arr <= np.pi), arr, out)
    return float(out) if out.ndim == 0 else out


def _point(name: str, value) -> tuple[float, float]:
    arr = as_array(name, value, (2,))
    return (float(arr[0]), float(arr[1]))


@dataclass(frozen=True)
class RampReference:
    r"""A point moving at ``speed`` along the segment ``start -> end``, then holding at ``end``.

    Implements the reference of :ref:`choice-reference` (path FOUND-text, timing INFERRED
    placeholder).

    Attributes
    ----------
    start, end : (2,) tuple of float
        End points (north, east) [m] of the path; they must differ.
    speed : float
        Speed of the reference point along the path [m/s] (> 0). The paper's ramp uses
        sqrt(2), i.e. 1 m/s per axis on the 45° line.
    """

    start: tuple = (0.0, 0.0)
    end: tuple = (50.0, 50.0)
    speed: float = math.sqrt(2.0)

    def __post_init__(self):
        object.__setattr__(self, "start", _point("start", self.start))
        object.__setattr__(self, "end", _point("end", self.end))
        object.__setattr__(self, "speed", check_positive("speed", self.speed))
        if self.start == self.end:
            raise ValueError(f"end must differ from start, got start = end = {self.start}")

    @property
    def length(self) -> float:
        """Length of the path [m]."""
        return float(math.hypot(self.end[0] - self.start[0], self.end[1] - self.start[1]))

    @property
    def duration(self) -> float:
        """Time at which the reference point reaches ``end`` [s]."""
        return self.length / self.speed

    @property
    def heading(self) -> float:
        """Path heading psi_ref = atan2(dy, dx) [rad] (NED: atan2(east, north)), in (-pi, pi]."""
        return float(math.atan2(self.end[1] - self.start[1], self.end[0] - self.start[0]))

    @property
    def direction(self) -> np.ndarray:
        """Unit vector (2,) along the path, (cos psi_ref, sin psi_ref)."""
        return np.array([math.cos(self.heading), math.sin(self.heading)])

    @property
    def starboard(self) -> np.ndarray:
        """Unit normal (2,) to the right of the path, (cos(psi + pi/2), sin(psi + pi/2))."""
        psi = self.heading
        return np.array([-math.sin(psi), math.cos(psi)])

    def along_track(self, p) -> np.ndarray | float:
        """Distance (...,) of positions ``p`` (..., 2) along the path from ``start`` [m]."""
        d = as_array("p", p, None)[..., :2] - np.asarray(self.start)
        out = d @ self.direction
        return float(out) if np.ndim(out) == 0 else out

    def cross_track(self, p) -> np.ndarray | float:
        """Signed distance (...,) of positions ``p`` (..., 2) to the line, > 0 to starboard [m]."""
        d = as_array("p", p, None)[..., :2] - np.asarray(self.start)
        out = d @ self.starboard
        return float(out) if np.ndim(out) == 0 else out

    def __call__(self, t) -> np.ndarray:
        """Reference state (..., 6) = (x, y, psi_ref, 0, 0, 0) at times ``t`` (...,) [s].

        Before ``t = 0`` the point holds at ``start``; after :attr:`duration` it holds at ``end``.
        """
        t = as_array("t", t, None)
        s = np.clip(self.speed * t, 0.0, self.length)
        out = np.zeros(t.shape + (NX,))
        direction = self.direction
        out[..., 0] = self.start[0] + s * direction[0]
        out[..., 1] = self.start[1] + s * direction[1]
        out[..., 2] = self.heading
        # Exactly the end point once the point has arrived (no rounding drift).
        out[..., :2] = np.where((s >= self.length)[..., None], np.asarray(self.end), out[..., :2])
        return out

    def preview(self, t: float, N: int, Ts: float) -> np.ndarray:
        """Reference over a horizon: (N+1, 6) array, row i at time ``t + i Ts``
        (:ref:`choice-reference`)."""
        N = check_int("N", N, 0)
        Ts = check_positive("Ts", Ts)
        t = as_array("t", t, ())
        return self(float(t) + Ts * np.arange(N + 1))
