r"""Velocity obstacles and the linearised obstacle terms (:eq:`eq-vo-cone`,
:ref:`choice-obstacle-point`, :ref:`choice-paper-obstacles`; paper Eqs. (22)-(23)).

The paper's equations are lost; this module follows the reconstruction of :eq:`eq-vo-cone`
(INFERRED, after Fiorini & Shiller 1998) as settled by :ref:`choice-obstacle-point`. Positions are
NED 2-vectors (x north, y east); velocities are inertial.

**The cone.** Grow obstacle B by the ego radius, giving a disc :math:`\hat B` of radius
:math:`R = r_A + r_B` around :math:`p_B`, and shrink A to its centre. The *collision cone*
:math:`CC_{AB}` is the set of relative velocities :math:`v_A - v_B` whose ray
:math:`p_A + (v_A - v_B)s,\ s \ge 0` hits :math:`\hat B`: a cone with its apex at the origin,
its axis along :math:`\Delta p = p_B - p_A` and half-angle :math:`\arcsin(R/\|\Delta p\|)`.
Shifting it by :math:`v_B` gives the velocity obstacle :math:`VO_{AB} = CC_{AB} \oplus v_B`;
A is on a collision course exactly when :math:`v_A \in VO_{AB}` (:eq:`eq-vo-cone`).

**The time and place of the collision.** On a collision course the first contact is at :math:`t_c`
(:eq:`eq-time-to-collision`) and the position to avoid is the obstacle's predicted centre
:math:`p_B + t_c v_B` (:ref:`choice-obstacle-point`, the paper's "⊙").

**The half-plane.** The outside of a disc, :math:`\|p - c\| \ge R`, is not convex, so an MPC
that solves convex subproblems cannot use it directly. The distance :math:`\|p - c\|` is convex;
its tangent at the nominal point :math:`\bar p` is :math:`n^T(p - c)` with
:math:`n = (\bar p - c)/\|\bar p - c\|`, and a convex function lies above its tangents:
:math:`n^T(p - c) \le \|p - c\|` (Cauchy-Schwarz). The half-plane :math:`n^T(p - c) \ge R` touches
the disc at :math:`c + Rn` and lies entirely outside it: a conservative inner approximation of the
free space, exact in the direction of :math:`n`. Penalties and constraints built on it therefore
never under-count an intrusion.

**Why not the reciprocal cost of :eq:`eq-obstacle-hinge`.** :math:`K/((\|p - p_A\| - r)^2 +
\epsilon)` is not convex in p, and it peaks on the boundary: once inside the disc, going *deeper*
lowers the cost, so it rewards penetration. :ref:`choice-obstacle-point` uses the squared hinge
:math:`K\max(0, R_o - n^T(p - p_{A,o}))^2` instead: zero outside, convex, growing with intrusion.

**One point or a set of positions** (:ref:`choice-obstacle-per-stage`). The controller's default
applies that hinge at every stage i against the obstacle's predicted centre at that stage,
:math:`p_o + v_o(t + iT_s)` (:func:`predicted_centres`, :func:`halfplane_terms`); the single
avoided point :func:`avoided_position` is kept as the form ``vo_point``
(:ref:`choice-obstacle-point`), which loops at a dead-centre crossing.

**The VO-cone edge** (:eq:`eq-vo-cone`). The textbook velocity obstacle constrains the velocity,
not the position: :func:`cone_side` picks the side of the cone once per encounter,
:func:`cone_edge_normals` gives that edge's outward normal m and :func:`vo_cone_terms`
linearises :math:`m^T(v_A(\psi, u, v) - v_o) \ge 0` on the vessel's heading and body
velocities.

**Uncertain obstacles.** An :class:`Obstacle` may carry position and velocity covariances (e.g.
from the constant-velocity tracker of :mod:`pmpc_edu.estimation`, :eq:`eq-cv-tracker`);
:func:`predicted_covariances` propagates them over the horizon and the ``chance`` form tightens
by :math:`\kappa\sqrt{n^T(\Sigma_{vessel} + \Sigma_{obstacle})n}` (:func:`chance_margin`).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np

from .validation import (
    as_array,
    check_finite,
    check_int,
    check_nonnegative,
    check_positive,
    check_psd,
    check_psd_stack,
    frozen_array,
)

__all__ = [
    "Obstacle",
    "collision_cone",
    "collision_time",
    "in_velocity_obstacle",
    "cone_geometry",
    "time_to_collision",
    "avoided_position",
    "unit_normals",
    "linearised_distance",
    "safety_radius",
    "penalty_terms",
    "penalty_value",
    "halfplane_terms",
    "chance_margin",
    "predicted_centres",
    "predicted_covariances",
    "SIDE_RULES",
    "cone_side",
    "cone_edge_normals",
    "vo_cone_terms",
    "separation",
]

#: Relative speeds below this mean "no collision possible" (:ref:`choice-obstacle-point`) [m/s].
DV_TOL = 1e-9
# : Nominal points closer than this to the centre use the path's left normal
# (:ref:`choice-obstacle-point`) [m].
DIST_TOL = 1e-6
#: Rules that pick the side of the velocity-obstacle cone once per encounter (:func:`cone_side`).
SIDE_RULES = ("ray", "starboard")
#: ``|sin|`` of the angle between the relative velocity and the line of sight below which the
#: encounter counts as dead-centre (the ``ray`` rule then falls back to starboard).
TIE_SIN = 1e-3


@dataclass(frozen=True)
class Obstacle:
    """A circular obstacle moving at constant velocity, possibly uncertain
    (:ref:`choice-paper-obstacles`, :eq:`eq-cv-tracker`).

    Attributes
    ----------
    name : str
        Non-empty label (e.g. ``"moving"``, ``"stationary"``).
    position : (2,) array
        Position p_o at ``epoch`` [m] (NED; the mean when the obstacle is uncertain).
    velocity : (2,) array
        Constant velocity v_o [m/s] (default at rest).
    radius : float
        Radius r_o [m] (> 0).
    gain : float
        Collision gain K_o of the penalty (>= 0; the paper: small moving, larger stationary).
    rho : float
        Safety margin rho_o [m] (>= 0), "how close we can reach the outer limit"
        (:eq:`eq-obstacle-hinge`).
    position_cov, velocity_cov : (2, 2) arrays
        Covariances of the position at ``epoch`` [m^2] and of the velocity [m^2/s^2]
        (symmetric PSD; default 0: a known obstacle).
    cross_cov : (2, 2) array
        Cross-covariance E[(p - p_o)(v - v_o)^T] at ``epoch`` [m^2/s] (default 0). The joint
        4x4 covariance must be PSD.
    epoch : float
        Time [s] at which ``position`` and the covariances hold (default 0; a tracker sets the
        time of its last update).
    accel_psd : float
        Power spectral density q [m^2/s^3] of the white-noise acceleration with which the
        position covariance grows beyond ``epoch`` (default 0; a tracker sets its own).
    """

    name: str
    position: np.ndarray
    velocity: np.ndarray = (0.0, 0.0)
    radius: float = 1.0
    gain: float = 1.0
    rho: float = 0.5
    position_cov: np.ndarray = ((0.0, 0.0), (0.0, 0.0))
    velocity_cov: np.ndarray = ((0.0, 0.0), (0.0, 0.0))
    cross_cov: np.ndarray = ((0.0, 0.0), (0.0, 0.0))
    epoch: float = 0.0
    accel_psd: float = 0.0

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        object.__setattr__(
            self, "position", frozen_array(as_array("position", self.position, (2,)))
        )
        object.__setattr__(
            self, "velocity", frozen_array(as_array("velocity", self.velocity, (2,)))
        )
        object.__setattr__(self, "radius", check_positive("radius", self.radius))
        object.__setattr__(self, "gain", check_nonnegative("gain", self.gain))
        object.__setattr__(self, "rho", check_nonnegative("rho", self.rho))
        for key in ("position_cov", "velocity_cov"):
            object.__setattr__(self, key, frozen_array(check_psd(key, getattr(self, key), 2)))
        C = as_array("cross_cov", self.cross_cov, (2, 2))
        object.__setattr__(self, "cross_cov", frozen_array(C))
        check_psd("joint covariance [[position_cov, cross_cov], [cross_cov', velocity_cov]]",
                  np.block([[self.position_cov, C], [C.T, self.velocity_cov]]), 4)
        object.__setattr__(self, "epoch", check_finite("epoch", self.epoch))
        object.__setattr__(self, "accel_psd", check_nonnegative("accel_psd", self.accel_psd))

    def __eq__(self, other):
        if not isinstance(other, Obstacle):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self):
        return hash(self._key())

    def _key(self):
        return (self.name, *self.position, *self.velocity, self.radius, self.gain, self.rho,
                *self.position_cov.ravel(), *self.velocity_cov.ravel(),
                *self.cross_cov.ravel(), self.epoch, self.accel_psd)

    @property
    def is_static(self) -> bool:
        """True when the velocity is exactly zero."""
        return bool(np.all(self.velocity == 0.0))

    @property
    def is_uncertain(self) -> bool:
        """True when some covariance entry is non-zero."""
        return bool(np.any(self.position_cov) or np.any(self.velocity_cov)
                    or np.any(self.cross_cov) or self.accel_psd > 0)

    def position_at(self, t) -> np.ndarray:
        """Constant-velocity prediction p_o(t) = p_o + v_o (t - epoch), (..., 2) for t (...)."""
        t = as_array("t", t)
        return self.position + (t - self.epoch)[..., None] * self.velocity

    def covariance_at(self, t) -> np.ndarray:
        r"""Covariance of the predicted position (..., 2, 2) for t (...) (:eq:`eq-cv-tracker`):

        .. math:: \Sigma_o(t) = \Sigma_p + s(\Sigma_{pv} + \Sigma_{pv}^T) + s^2\Sigma_v
                  + \tfrac{q s^3}{3} I,\quad s = t - t_{epoch} \ge 0

        (the constant-velocity model driven by white-noise acceleration of PSD q =
        ``accel_psd``; before the epoch, s < 0, the q term is left out).
        """
        s = (as_array("t", t) - self.epoch)[..., None, None]
        C = self.cross_cov + self.cross_cov.T
        grow = self.accel_psd * np.maximum(s, 0.0) ** 3 / 3.0 * np.eye(2)
        return self.position_cov + s * C + s**2 * self.velocity_cov + grow


def _obstacle_list(obstacles) -> list:
    obs = [obstacles] if isinstance(obstacles, Obstacle) else list(obstacles)
    if not all(isinstance(o, Obstacle) for o in obs):
        raise ValueError("obstacles must be an Obstacle or a sequence of Obstacle")
    return obs


def _stack(obstacles, t) -> tuple:
    """Positions at t (n_o, 2), velocities (n_o, 2) and radii (n_o,) of a list of obstacles."""
    obs = _obstacle_list(obstacles)
    t = check_finite("t", t)
    P = np.array([o.position_at(t) for o in obs]).reshape(-1, 2)
    V = np.array([o.velocity for o in obs]).reshape(-1, 2)
    r = np.array([o.radius for o in obs], dtype=float)
    return P, V, r


def _ego(p_A, v_A, r_A) -> tuple:
    return as_array("p_A", p_A, (2,)), as_array("v_A", v_A, (2,)), check_nonnegative("r_A", r_A)


def _relative(p_A, v_A, r_A, p_B, v_B, r_B) -> tuple:
    p_A, v_A, r_A = _ego(p_A, v_A, r_A)
    p_B = as_array("p_B", p_B, (None,) * (np.ndim(p_B) - 1) + (2,))
    v_B = as_array("v_B", v_B, (None,) * (np.ndim(v_B) - 1) + (2,))
    r_B = as_array("r_B", r_B)
    if np.any(r_B < 0):
        raise ValueError("r_B must be >= 0")
    return p_B - p_A, v_A - v_B, r_A + r_B


def _t_c(dp: np.ndarray, dv: np.ndarray, R: np.ndarray) -> np.ndarray:
    r"""Time to collision (...) from Delta p (..., 2), Delta v (..., 2), R (...)
    (:eq:`eq-time-to-collision`, :ref:`choice-obstacle-point`).

    The roots of :math:`\|\Delta p - \Delta v t\|^2 = R^2` are
    :math:`t = (\Delta p\cdot\Delta v \mp \sqrt{\Delta})/\|\Delta v\|^2` with discriminant
    :math:`\Delta = (\Delta p\cdot\Delta v)^2 - \|\Delta v\|^2(\|\Delta p\|^2 - R^2)
    = \|\Delta v\|^2 R^2 - (\Delta p\times\Delta v)^2` (Lagrange's identity; the second form has
    no cancellation). The smaller root is evaluated as
    :math:`(\|\Delta p\|^2 - R^2)/(\Delta p\cdot\Delta v + \sqrt{\Delta})`, algebraically equal.
    """
    dp, dv, R = np.broadcast_arrays(dp, dv, np.asarray(R, float)[..., None])
    R = R[..., 0]
    dot = np.sum(dp * dv, axis=-1)
    dv2 = np.sum(dv * dv, axis=-1)
    c = np.sum(dp * dp, axis=-1) - R**2
    cross = dp[..., 0] * dv[..., 1] - dp[..., 1] * dv[..., 0]
    disc = dv2 * R**2 - cross**2
    hit = (np.sqrt(dv2) >= DV_TOL) & (disc >= 0.0) & (dot > 0.0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # masked lanes
        t_c = np.where(hit, c / (dot + np.sqrt(np.maximum(disc, 0.0))), np.inf)
    # overlap: already in contact (:ref:`choice-obstacle-point`)
    return np.where(c <= 0.0, 0.0, t_c)


def collision_time(p_A, v_A, r_A, p_B, v_B, r_B) -> np.ndarray:
    """Array form of :func:`time_to_collision`: p_B, v_B (n_o, 2), r_B (n_o,) -> t_c (n_o,).

    ``t_c = 0`` when the discs overlap, ``+inf`` when no collision is possible
    (:ref:`choice-obstacle-point`).
    """
    return _t_c(*_relative(p_A, v_A, r_A, p_B, v_B, r_B))


def collision_cone(p_A, v_A, r_A, p_B, v_B, r_B) -> np.ndarray:
    r"""Is :math:`v_A \in VO_{AB} = CC_{AB} \oplus v_B`? bool (n_o,) (:eq:`eq-vo-cone`, paper Eq.
    (22)).

    True when the ray :math:`p_A + (v_A - v_B)s,\ s \ge 0` meets the closed disc of radius
    :math:`R = r_A + r_B` around :math:`p_B` (Fiorini & Shiller 1998; INFERRED): always when the
    discs already overlap; never when :math:`\|v_A - v_B\| < 10^{-9}` otherwise
    (:ref:`choice-obstacle-point`). Equivalent to a finite :func:`collision_time`.

    Parameters
    ----------
    p_A, v_A : (2,) arrays
        Ego position [m] and inertial velocity [m/s].
    r_A : float
        Ego radius [m] (>= 0).
    p_B, v_B : (n_o, 2) or (2,) arrays
        Obstacle positions and velocities.
    r_B : (n_o,) array or float
        Obstacle radii (>= 0).
    """
    return np.isfinite(collision_time(p_A, v_A, r_A, p_B, v_B, r_B))


def in_velocity_obstacle(p_A, v_A, r_A, obstacles, t: float = 0.0) -> np.ndarray:
    """VO test of :func:`collision_cone` against the obstacles at time t, bool (n_o,)."""
    P, V, r = _stack(obstacles, t)
    return collision_cone(p_A, v_A, r_A, P, V, r)


def cone_geometry(p_A, r_A, p_B, r_B) -> tuple:
    r"""Axis angle and half-angle [rad] of the collision cone, each (n_o,) (:eq:`eq-vo-cone`).

    The axis points from A to B, at angle ``atan2(dy, dx)`` measured from north (x) toward east
    (y), like the heading. The half-angle is :math:`\arcsin(R/\|\Delta p\|)`; when the discs
    overlap every direction collides (the cone is the whole plane) and ``pi/2`` is returned, as
    a plotting value. Draw the VO as this cone with its apex moved to :math:`v_B`.
    """
    p_A = as_array("p_A", p_A, (2,))
    r_A = check_nonnegative("r_A", r_A)
    p_B = as_array("p_B", p_B, (None,) * (np.ndim(p_B) - 1) + (2,))
    R = r_A + as_array("r_B", r_B)
    dp = p_B - p_A
    dist = np.hypot(dp[..., 0], dp[..., 1])
    axis_angle = np.arctan2(dp[..., 1], dp[..., 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        half = np.where(dist > R, np.arcsin(np.minimum(R / dist, 1.0)), np.pi / 2)
    return axis_angle, half


def time_to_collision(p_A, v_A, r_A, obstacles, t: float = 0.0) -> np.ndarray:
    r"""Time to collision t_c (n_o,) [s] with each obstacle, from time t
    (:eq:`eq-time-to-collision`, :ref:`choice-obstacle-point`).

    .. math::

        t_c = \frac{\Delta p\cdot\Delta v - \sqrt{(\Delta p\cdot\Delta v)^2
              - \|\Delta v\|^2(\|\Delta p\|^2 - R^2)}}{\|\Delta v\|^2},

    with :math:`\Delta p = p_o(t) - p_A`, :math:`\Delta v = v_A - v_o`, :math:`R = r_A + r_o`:
    the first time the centres are R apart. Overlap gives 0; a relative speed below
    :math:`10^{-9}`, a negative discriminant (the ray misses) or :math:`\Delta p\cdot\Delta v \le 0`
    (moving apart) give ``+inf``.
    """
    P, V, r = _stack(obstacles, t)
    return collision_time(p_A, v_A, r_A, P, V, r)


def avoided_position(p_A, v_A, r_A, obstacles, t: float = 0.0) -> tuple:
    r"""Positions to avoid :math:`p_{A,o} = p_o(t) + t_c v_o` (n_o, 2) and ``active`` (n_o,) bool.

    The obstacle's predicted centre at the anticipated collision (:ref:`choice-obstacle-point`, the
    paper's
    :math:`p_B \oplus t_c \odot v_B`; INFERRED). ``active`` is the VO test; an inactive
    obstacle returns its current position p_o(t).
    """
    P, V, r = _stack(obstacles, t)
    t_c = collision_time(p_A, v_A, r_A, P, V, r)
    active = np.isfinite(t_c)
    p_avoid = P + np.where(active, t_c, 0.0)[:, None] * V
    return p_avoid, active


def _path_directions(p_bar: np.ndarray) -> np.ndarray:
    """Forward differences of a path (N, 2), the last one repeated (zeros for N = 1)."""
    d = np.zeros_like(p_bar)
    if p_bar.shape[0] > 1:
        d[:-1] = p_bar[1:] - p_bar[:-1]
        d[-1] = d[-2]
    return d


def _normals(diff: np.ndarray, path_dir: np.ndarray) -> np.ndarray:
    """Unit vectors along diff (..., 2); the left (port) normal of path_dir where |diff| < tol."""
    dist = np.linalg.norm(diff, axis=-1, keepdims=True)
    dlen = np.linalg.norm(path_dir, axis=-1, keepdims=True)
    path_dir = np.where(dlen > 1e-12, path_dir / np.where(dlen > 1e-12, dlen, 1.0), [0.0, 1.0])
    left = np.stack([path_dir[..., 1], -path_dir[..., 0]], axis=-1)
    return np.where(dist >= DIST_TOL, diff / np.maximum(dist, DIST_TOL), left)


def unit_normals(p_bar, centres, path_dir=None) -> np.ndarray:
    r"""Unit normals :math:`n_i = (\bar p_i - c_i)/\|\bar p_i - c_i\|` (N, 2)
    (:ref:`choice-obstacle-point`).

    Parameters
    ----------
    p_bar : (N, 2) array
        Nominal positions (the linearisation points of the SQP iteration).
    centres : (N, 2) or (2,) array
        Disc centres (the avoided position, or per-stage predicted obstacle centres).
    path_dir : (N, 2) or (2,) array, optional
        Path direction used where :math:`\|\bar p_i - c_i\| < 10^{-6}`; there n is its left
        normal as seen by the vehicle (port side in NED: :math:`(d_y, -d_x)`). Default the
        forward differences of ``p_bar`` (last one repeated); a zero direction falls back to
        (0, 1).
    """
    p_bar = as_array("p_bar", p_bar, (None, 2))
    centres = as_array("centres", centres, (None, 2) if np.ndim(centres) == 2 else (2,))
    if centres.ndim == 2 and centres.shape[0] != p_bar.shape[0]:
        raise ValueError(f"centres must have shape ({p_bar.shape[0]}, 2) or (2,)")
    if path_dir is None:
        path_dir = _path_directions(p_bar)
    path_dir = np.broadcast_to(as_array("path_dir", path_dir), p_bar.shape)
    return _normals(p_bar - centres, path_dir)


def linearised_distance(p, p_bar, centre, path_dir=(0.0, 1.0)) -> tuple:
    r"""First-order distance :math:`n^T(p - c)` to a centre about :math:`\bar p`
    (:ref:`choice-obstacle-point`).

    Equals :math:`\|\bar p - c\|` at :math:`p = \bar p`, has gradient n there, and never exceeds
    the true distance :math:`\|p - c\|` (tangent of a convex function), so constraints on it are
    conservative. Inputs broadcast: p (..., 2), p_bar (..., 2), centre (..., 2) or (2,).

    Returns
    -------
    value : (...) array
    gradient : (..., 2) array
        The unit normal n (computed from p_bar; the left normal of ``path_dir`` at the centre).
    """
    p, p_bar, centre = (as_array(k, v) for k, v in (("p", p), ("p_bar", p_bar), ("centre", centre)))
    for name, arr in (("p", p), ("p_bar", p_bar), ("centre", centre)):
        if arr.ndim < 1 or arr.shape[-1] != 2:
            raise ValueError(f"{name} must have shape (..., 2), got {arr.shape}")
    diff = p_bar - centre
    n = _normals(diff, np.broadcast_to(as_array("path_dir", path_dir), diff.shape))
    n = np.broadcast_to(n, np.broadcast_shapes(n.shape, p.shape))
    return np.sum(n * (p - centre), axis=-1), n


def safety_radius(obstacle, r_A) -> float | np.ndarray:
    """Safety radius R_o = r_A + r_o + rho_o [m] (:ref:`choice-obstacle-point`); an array (n_o,)
    for a sequence."""
    r_A = check_nonnegative("r_A", r_A)
    if isinstance(obstacle, Obstacle):
        return r_A + obstacle.radius + obstacle.rho
    return np.array([r_A + o.radius + o.rho for o in _obstacle_list(obstacle)])


def penalty_terms(p_bar, p_avoid, R_o, path_dir=None) -> tuple:
    r"""Normals n (N, 2) and offsets g (N,) of the linearised hinge (:ref:`choice-obstacle-point`,
    Eq. (23) recon.).

    With :math:`n_i` from the avoided position :math:`p_{A,o}` (2,) to :math:`\bar p_i` and
    :math:`g_i = R_o + n_i^T p_{A,o}`, the stage-i intrusion is
    :math:`\max(0,\ g_i - n_i^T p_i) = \max(0,\ R_o - n_i^T(p_i - p_{A,o}))`, affine inside the
    hinge, so :math:`K_o\sum_i \max(0, \cdot)^2` is convex in the predicted positions
    :math:`p_i` (i = 1..N, the rows given).
    """
    p_avoid = as_array("p_avoid", p_avoid, (2,))
    R_o = check_nonnegative("R_o", R_o)
    n = unit_normals(p_bar, p_avoid, path_dir)
    return n, R_o + n @ p_avoid


def penalty_value(p, p_bar, p_avoid, R_o, gain, active, path_dir=None) -> float:
    r"""Obstacle cost :math:`a_o K_o\sum_i \max(0, R_o - n_i^T(p_i - p_{A,o}))^2`
    (:ref:`choice-obstacle-point`).

    ``p`` and ``p_bar`` are (N, 2) (predicted and nominal positions); the value is exactly 0.0 when
    ``active`` is False (no collision possible, :eq:`eq-obstacle-hinge`) or when every point is
    outside the tangent half-planes.
    """
    gain = check_nonnegative("gain", gain)
    if not isinstance(active, (bool, np.bool_, numbers.Integral)) or active not in (0, 1):
        raise ValueError(f"active must be a bool (0 or 1), got {active!r}")
    p = as_array("p", p, (None, 2))
    n, g = penalty_terms(p_bar, p_avoid, R_o, path_dir)
    if p.shape != n.shape:
        raise ValueError(f"p must have the shape of p_bar {n.shape}, got {p.shape}")
    if not active:
        return 0.0
    hinge = np.maximum(0.0, g - np.sum(n * p, axis=1))
    return float(gain * np.sum(hinge**2))


def halfplane_terms(p_bar, centres, R_o, margin=None, path_dir=None) -> tuple:
    r"""Half-plane constraints :math:`n_i^T p_i \ge g_i`, n (N, 2), g (N,)
    (:ref:`choice-obstacle-point`).

    :math:`g_i = R_o + n_i^T c_i` (+ ``margin_i``, e.g. :func:`chance_margin` for the ``chance``
    variant), with :math:`c_i` the predicted obstacle centres (N, 2) (:func:`predicted_centres`)
    and :math:`n_i` from :math:`c_i` to :math:`\bar p_i`. The half-plane is tangent to the disc of
    radius :math:`R_o` (+ margin) and lies outside it: conservative.

    Parameters
    ----------
    margin : (N,) array or float, optional
        Extra offset [m] (>= 0); default 0.
    """
    R_o = check_nonnegative("R_o", R_o)
    n = unit_normals(p_bar, centres, path_dir)
    c = np.broadcast_to(np.asarray(centres, float), n.shape)
    g = R_o + np.sum(n * c, axis=1)
    if margin is not None:
        margin = as_array("margin", margin)
        if np.any(margin < 0) or margin.ndim > 1 or margin.size not in (1, n.shape[0]):
            raise ValueError(f"margin must be >= 0, a float or shape ({n.shape[0]},)")
        g = g + margin
    return n, g


def chance_margin(n, Sigma_pos, kappa) -> np.ndarray:
    r"""Chance margin :math:`\kappa\sqrt{n_i^T\Sigma_{pos,i} n_i}` (N,) [m]
    (:ref:`choice-obstacle-point`).

    Parameters
    ----------
    n : (N, 2) array
        Constraint normals (from :func:`halfplane_terms`).
    Sigma_pos : (N, 2, 2) or (2, 2) array
        Position block of the predicted state covariance at stages 1..N (PSD).
    kappa : float
        Tightening factor kappa(eps) >= 0 (Gaussian, Cantelli, ...; see ``tightening``).
    """
    n = as_array("n", n, (None, 2))
    kappa = check_nonnegative("kappa", kappa)
    S = as_array("Sigma_pos", Sigma_pos)
    S = np.broadcast_to(S, (n.shape[0], 2, 2)) if S.shape == (2, 2) else S
    if S.shape != (n.shape[0], 2, 2):
        raise ValueError(f"Sigma_pos must have shape ({n.shape[0]}, 2, 2) or (2, 2)")
    check_psd_stack("Sigma_pos", S, 2)
    var = np.einsum("ni,nij,nj->n", n, S, n)
    return kappa * np.sqrt(np.maximum(var, 0.0))


def predicted_centres(obstacle: Obstacle, t, N: int, Ts) -> np.ndarray:
    """Obstacle centres p_o + v_o (t + i Ts), i = 1..N, shape (N, 2)
    (:ref:`choice-obstacle-point`)."""
    if not isinstance(obstacle, Obstacle):
        raise ValueError("obstacle must be an Obstacle")
    N = check_int("N", N, 1)
    t, Ts = check_finite("t", t), check_positive("Ts", Ts)
    return obstacle.position_at(t + Ts * np.arange(1, N + 1))


def predicted_covariances(obstacle: Obstacle, t, N: int, Ts) -> np.ndarray:
    """Covariances of the obstacle's predicted positions at t + i Ts, i = 1..N, (N, 2, 2)."""
    if not isinstance(obstacle, Obstacle):
        raise ValueError("obstacle must be an Obstacle")
    N = check_int("N", N, 1)
    t, Ts = check_finite("t", t), check_positive("Ts", Ts)
    return obstacle.covariance_at(t + Ts * np.arange(1, N + 1))


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def cone_side(p_A, v_A, p_B, v_B, rule: str = "ray") -> int:
    r"""Side of the velocity-obstacle cone to pass on, chosen once per encounter: +1 or -1.

    +1 is the edge clockwise of the line of sight :math:`\Delta p = p_B - p_A` (angles from
    north toward east, like the heading): the relative velocity is turned to **starboard** and
    the obstacle passes on the vessel's port side; -1 the other edge.

    Rules
    -----
    ``"ray"``
        The side on which the relative velocity :math:`v_A - v_B` already lies: the sign of
        :math:`\Delta p \times (v_A - v_B)`, i.e. the nearer edge, the smallest change of
        course. A dead-centre encounter (:math:`|\sin| <` :data:`TIE_SIN`, or no relative
        motion) has no nearer edge and takes starboard.
    ``"starboard"``
        Always +1: a COLREGs-like preference (rules 14 and 15: alter course to starboard in a
        head-on encounter; give way to a vessel on the starboard side by passing astern of it).
        It can cost a larger turn than ``"ray"``.
    """
    if rule not in SIDE_RULES:
        raise ValueError(f"rule must be one of {SIDE_RULES}, got {rule!r}")
    if rule == "starboard":
        return 1
    dp = as_array("p_B", p_B, (2,)) - as_array("p_A", p_A, (2,))
    dv = as_array("v_A", v_A, (2,)) - as_array("v_B", v_B, (2,))
    scale = np.linalg.norm(dp) * np.linalg.norm(dv)
    cross = float(_cross(dp, dv))
    if scale < DV_TOL or abs(cross) < TIE_SIN * scale:
        return 1
    return 1 if cross > 0 else -1


def cone_edge_normals(p, centres, R_o, side: int) -> tuple:
    r"""Outward normals m (N, 2) of the chosen edge of each stage's collision cone.

    For the relative position :math:`d = c - p` (axis angle :math:`\theta`) and half-angle
    :math:`\alpha = \arcsin(R_o/\|d\|)`, the edge is at :math:`\beta = \theta + s\alpha`
    and :math:`m = s(-\sin\beta, \cos\beta)`: a relative velocity :math:`\Delta v` is
    outside the cone on side s exactly when :math:`m^T\Delta v \ge 0` (:eq:`eq-vo-cone`).
    Where the discs overlap (:math:`\|d\| \le R_o`) the cone is the whole plane; there m is
    :math:`-d/\|d\|` (do not close in).

    Returns
    -------
    m : (N, 2) array
    overlap : (N,) bool array
    """
    if side not in (1, -1):
        raise ValueError(f"side must be +1 or -1, got {side!r}")
    p = as_array("p", p, (None, 2))
    c = np.broadcast_to(as_array("centres", centres), p.shape)
    R_o = check_nonnegative("R_o", R_o)
    d = c - p
    dist = np.linalg.norm(d, axis=1)
    overlap = dist <= R_o
    theta = np.arctan2(d[:, 1], d[:, 0])
    alpha = np.arcsin(np.minimum(R_o / np.maximum(dist, DIST_TOL), 1.0))
    beta = theta + side * alpha
    m = side * np.stack([-np.sin(beta), np.cos(beta)], axis=1)
    radial = -d / np.maximum(dist, DIST_TOL)[:, None]
    return np.where(overlap[:, None], radial, m), overlap


def vo_cone_terms(X_bar, centres, v_o, R_o, side: int) -> tuple:
    r"""Rows :math:`a_\psi\psi_i + a_u u_i + a_v v_i \ge g_i` of the linearised VO-cone edge.

    The constraint is :math:`m_i^T(v_A(\psi_i, u_i, v_i) - v_o) \ge 0` at stages i = 1..N,
    with :math:`m_i` from :func:`cone_edge_normals` at the nominal relative position and the
    inertial velocity :math:`v_A = R(\psi)(u, v)` (:eq:`eq-kinematics`) linearised about the
    nominal :math:`(\bar\psi_i, \bar u_i, \bar v_i)`:
    :math:`a_\psi = m^T(-\bar v_{A,y}, \bar v_{A,x})`, :math:`(a_u, a_v) = m^TR(\bar\psi)`
    and :math:`g = m^Tv_o + a_\psi\bar\psi` (the terms in :math:`\bar u, \bar v` cancel: v_A
    is linear in them). A stage whose nominal relative motion is already opening
    (:math:`d_i^T\Delta\bar v_i \le 0`, the closest approach is behind it) gets a zero row.

    Parameters
    ----------
    X_bar : (N, 6) array
        Nominal states at stages 1..N.
    centres : (N, 2) array
        Predicted obstacle centres.
    v_o : (2,) array
        Obstacle velocity.
    R_o : float
        Safety radius.
    side : {+1, -1}

    Returns
    -------
    a : (N, 3) array
        Coefficients on (psi, u, v).
    g : (N,) array
    m : (N, 2) array
        Edge normals (zero rows where the stage is released).
    """
    X_bar = as_array("X_bar", X_bar, (None, 6))
    v_o = as_array("v_o", v_o, (2,))
    psi, u, v = X_bar[:, 2], X_bar[:, 3], X_bar[:, 4]
    c, s = np.cos(psi), np.sin(psi)
    vA = np.stack([u * c - v * s, u * s + v * c], axis=1)
    m, _ = cone_edge_normals(X_bar[:, :2], centres, R_o, side)
    d = np.broadcast_to(as_array("centres", centres), vA.shape) - X_bar[:, :2]
    closing = np.sum(d * (vA - v_o), axis=1) > 0.0
    m = np.where(closing[:, None], m, 0.0)
    a_psi = -m[:, 0] * vA[:, 1] + m[:, 1] * vA[:, 0]
    a_u = m[:, 0] * c + m[:, 1] * s
    a_v = -m[:, 0] * s + m[:, 1] * c
    g = m @ v_o + a_psi * psi
    return np.stack([a_psi, a_u, a_v], axis=1), g, m


def separation(p, obstacle: Obstacle, t, r_A) -> np.ndarray:
    """Clearance ||p - p_o(t)|| - (r_A + r_o) [m], shape (...) (:mod:`pmpc_edu.metrics`).

    ``p`` is (..., 2); ``t`` a float or an array broadcasting with ``p[..., 0]`` (one time per
    sample of a trajectory). Negative means the discs overlap (a collision).
    """
    if not isinstance(obstacle, Obstacle):
        raise ValueError("obstacle must be an Obstacle")
    p = as_array("p", p)
    if p.ndim < 1 or p.shape[-1] != 2:
        raise ValueError(f"p must have shape (..., 2), got {p.shape}")
    r_A = check_nonnegative("r_A", r_A)
    return np.linalg.norm(p - obstacle.position_at(t), axis=-1) - (r_A + obstacle.radius)
