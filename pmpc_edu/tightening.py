r"""Chance-constraint tightening: deterministic margins for chance constraints (:eq:`eq-cantelli`,
:ref:`choice-vp-large-eps`).

A scalar chance constraint on a random vector :math:`z` with mean :math:`\bar z` and covariance
:math:`\Sigma`,

.. math::

    \Pr\{h^T z \ge b\} \le \varepsilon,

is replaced by the deterministic constraint on the mean (paper Eqs. (20)-(21), reconstructed)

.. math::

    h^T \bar z \le b - \kappa(\varepsilon)\sqrt{h^T\Sigma h},

where the factor :math:`\kappa(\varepsilon)` depends on what is assumed about the distribution of
:math:`h^T z`. Every formulation here is a small frozen dataclass with a :meth:`Tightening.kappa`
and a vectorised :meth:`Tightening.margin`; swapping the formulation only changes numbers, never the
structure of the optimisation problem: it stays a QP
(:doc:`/theory/chance-constraints`).

* ``none`` (:class:`NoTightening`): :math:`\kappa = 0`, no assumption and no guarantee;
* ``cantelli`` (:class:`Cantelli`): :math:`\kappa = \sqrt{(1-\varepsilon)/\varepsilon}`, any
  distribution with finite variance (the paper's choice);
* ``vp`` (:class:`VysochanskijPetunin`): unimodal distributions;
* ``gaussian`` (:class:`Gaussian`): :math:`\kappa = \Phi^{-1}(1-\varepsilon)`, exact for Gaussians.

For every :math:`\varepsilon \in (0, 1)`: Cantelli >= Vysochanskij-Petunin >= Gaussian (each bound
is valid for a smaller family of distributions than the one before it).

**Individual or joint.** Each row above is its own chance constraint: with r rows at a stage the
probability that *some* row is violated can approach :math:`r\varepsilon`. ``joint=True`` in
:meth:`Tightening.margin` makes the rows passed together one joint chance constraint,
:math:`\Pr\{\exists i: h_i^Tz \ge b_i\} \le \varepsilon`, by Bonferroni's (union) bound: each
row gets :math:`\varepsilon/r` (:func:`bonferroni_eps`, :eq:`eq-bonferroni`), since
:math:`\Pr\{\cup_i A_i\} \le \sum_i \Pr\{A_i\}`. The bound is exact for disjoint events (the two
sides of a two-sided box cannot both be violated) and conservative when the rows' violations
overlap. The alternative is a single ellipsoidal back-off: for a Gaussian z, require the
:math:`1-\varepsilon` confidence ellipsoid :math:`\{z: (z - \bar z)^T\Sigma^{-1}(z - \bar z) \le
\chi^2_{n}(1-\varepsilon)\}` to lie inside the polytope, i.e. every row backed off by
:math:`\sqrt{\chi^2_{n}(1-\varepsilon)}\sqrt{h_i^T\Sigma h_i}`; one set for all rows, but with
n the dimension of z it is far more conservative than Bonferroni for a few rows.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy.stats import norm

from .validation import as_array, check_eps, check_int

__all__ = [
    "Tightening",
    "NoTightening",
    "Cantelli",
    "Gaussian",
    "VysochanskijPetunin",
    "TIGHTENINGS",
    "get_tightening",
    "bonferroni_eps",
]

#: Relative round-off allowed in h^T Sigma h before a negative value is called non-PSD.
_ROUNDOFF = 1e-12


@dataclass(frozen=True)
class Tightening(ABC):
    r"""Base class of the chance-constraint formulations (:eq:`eq-cantelli`).

    Subclasses set the class attribute ``name`` and implement :meth:`kappa`.
    """

    name: ClassVar[str] = "abstract"

    @abstractmethod
    def kappa(self, eps) -> float:
        r"""Back-off factor :math:`\kappa(\varepsilon)` for a violation probability ``eps``.

        Raises
        ------
        ValueError
            If ``eps`` is not a finite number in the open interval (0, 1).
        """

    def margin(self, h, Sigma, eps, joint: bool = False) -> np.ndarray:
        r"""Constraint margins :math:`\kappa(\varepsilon)\sqrt{h^T\Sigma h}` (paper Eqs. (20)-(21)).

        Parameters
        ----------
        h : (n,) or (r, n) array
            One constraint vector, or ``r`` of them as rows.
        Sigma : (n, n) or (..., n, n) array
            Covariance, or a stack of covariances (e.g. a horizon (N, n, n)); symmetric PSD.
        eps : float
            Violation probability, 0 < eps < 1.
        joint : bool
            False (default): every row is its own chance constraint with ``eps``. True: the r
            rows form one joint chance constraint, each row tightened with ``eps / r``
            (Bonferroni, :func:`bonferroni_eps`).

        Returns
        -------
        margin : (...,) or (..., r) array
            ``(...,)`` for a single row ``h`` of shape (n,), ``(..., r)`` for rows (r, n).
            For ``Sigma`` of shape (n, n) the leading ``...`` is empty (a scalar array or (r,)).

        Raises
        ------
        ValueError
            For a bad ``eps``, mismatched shapes, or :math:`h^T\Sigma h < 0` beyond round-off
            (more negative than ``-1e-12`` times :math:`|h|^T|\Sigma||h|`), i.e. a non-PSD
            ``Sigma``. Tiny negative values from round-off are clipped to 0.
        """
        if not isinstance(joint, (bool, np.bool_)):
            raise ValueError(f"joint must be True or False, got {joint!r}")
        h = as_array("h", h)
        if h.ndim not in (1, 2):
            raise ValueError(f"h must have shape (n,) or (r, n), got {h.shape}")
        r = 1 if h.ndim == 1 else h.shape[0]
        kappa = self.kappa(bonferroni_eps(eps, r) if joint else eps)
        n = h.shape[-1]
        Sigma = as_array("Sigma", Sigma)
        if Sigma.ndim < 2 or Sigma.shape[-2:] != (n, n):
            raise ValueError(
                f"Sigma must have shape ({n}, {n}) or (..., {n}, {n}) to match h, got {Sigma.shape}"
            )
        rows = h.reshape(-1, n)
        var = _quadratic_forms(rows, Sigma)
        scale = _quadratic_forms(np.abs(rows), np.abs(Sigma))
        if (var < -_ROUNDOFF * scale).any():
            raise ValueError(
                "Sigma must be positive semidefinite: h^T Sigma h < 0 beyond round-off "
                f"(min {var.min():.3e})"
            )
        out = kappa * np.sqrt(np.clip(var, 0.0, None))
        return out[..., 0] if h.ndim == 1 else out


def _quadratic_forms(rows, Sigma) -> np.ndarray:
    r""":math:`h_r^T\Sigma h_r` (..., r) for the rows (r, n) and every covariance (..., n, n), as
    one batched product and a row-wise sum."""
    return ((rows @ Sigma) * rows).sum(axis=-1)


@dataclass(frozen=True)
class NoTightening(Tightening):
    r"""The nominal constraint, :math:`\kappa = 0`: the mean is constrained, the spread ignored.

    No guarantee: for a symmetric distribution an active constraint is violated with
    probability 1/2.
    """

    name: ClassVar[str] = "none"

    def kappa(self, eps) -> float:
        check_eps("eps", eps)
        return 0.0


@dataclass(frozen=True)
class Cantelli(Tightening):
    r"""Distribution-free tightening by Cantelli's inequality (the paper's choice,
    :eq:`eq-cantelli`).

    **Inequality** (paper Eq. (16), reconstructed). For any scalar random variable :math:`y`
    with mean :math:`\bar y` and finite variance :math:`\sigma^2`, and any :math:`a \ge 0`,

    .. math::

        \Pr\{y - \bar y \ge a\} \le \frac{\sigma^2}{\sigma^2 + a^2}.

    **Assumption**: only a finite variance; no shape of the distribution is assumed.

    **Derivation** (paper Eqs. (17)-(20), reconstructed). With :math:`y = h^T z`,
    :math:`\sigma^2 = h^T\Sigma h` and :math:`a = b - h^T\bar z \ge 0` (Eq. (17)),

    .. math::

        \Pr\{h^T z \ge b\} \le \frac{h^T\Sigma h}{h^T\Sigma h + (b - h^T\bar z)^2}
        \quad\text{(18)}.

    The right-hand side is at most :math:`\varepsilon` iff
    :math:`(b - h^T\bar z)^2 \ge \tfrac{1-\varepsilon}{\varepsilon}\,h^T\Sigma h` (19); with (17)
    this is :math:`h^T\bar z \le b - \sqrt{(1-\varepsilon)/\varepsilon}\,\sqrt{h^T\Sigma h}` (20),
    so :math:`\kappa(\varepsilon) = \sqrt{(1-\varepsilon)/\varepsilon}`; :math:`\kappa(0.1) = 3`.
    The bound is attained by a two-point distribution, so no smaller distribution-free
    :math:`\kappa` exists.
    """

    name: ClassVar[str] = "cantelli"

    def kappa(self, eps) -> float:
        eps = check_eps("eps", eps)
        return float(np.sqrt((1.0 - eps) / eps))


@dataclass(frozen=True)
class Gaussian(Tightening):
    r"""Tightening by the Gaussian quantile, :math:`\kappa = \Phi^{-1}(1 - \varepsilon)`.

    **Inequality**: if :math:`h^T z \sim \mathcal N(h^T\bar z, h^T\Sigma h)` then
    :math:`\Pr\{h^T z \ge h^T\bar z + \kappa\sigma\} = 1 - \Phi(\kappa) = \varepsilon` exactly.

    **Assumption**: :math:`h^T z` is Gaussian (e.g. a linear system driven by Gaussian noise from a
    Gaussian initial state). For other distributions the violation rate can exceed ``eps``.
    Note :math:`\kappa < 0` for :math:`\varepsilon > 1/2` (the constraint is loosened).
    """

    name: ClassVar[str] = "gaussian"

    def kappa(self, eps) -> float:
        eps = check_eps("eps", eps)
        return float(norm.ppf(1.0 - eps))


@dataclass(frozen=True)
class VysochanskijPetunin(Tightening):
    r"""Tightening by the one-sided Vysochanskij-Petunin inequality (:ref:`choice-vp-large-eps`).

    **Inequality**: for a *unimodal* scalar :math:`y` with mean :math:`\bar y` and variance
    :math:`\sigma^2`,

    .. math::

        \Pr\{y - \bar y \ge \lambda\sigma\} \le
        \begin{cases} \dfrac{4}{9(1+\lambda^2)}, & \lambda^2 \ge 5/3,\\[1ex]
        \dfrac{3-\lambda^2}{3(1+\lambda^2)}, & \lambda^2 < 5/3. \end{cases}

    Setting the bound equal to :math:`\varepsilon` and solving for :math:`\lambda`:

    .. math::

        \kappa(\varepsilon) = \begin{cases} \sqrt{4/(9\varepsilon) - 1}, & \varepsilon \le 1/6,\\
        \sqrt{(3 - 3\varepsilon)/(1 + 3\varepsilon)}, & 1/6 < \varepsilon < 1, \end{cases}

    continuous at :math:`\varepsilon = 1/6` with :math:`\kappa = \sqrt{5/3}`.

    **Assumption**: :math:`h^T z` has a unimodal distribution with finite variance (Gaussian,
    uniform, exponential, ...).
    """

    name: ClassVar[str] = "vp"

    def kappa(self, eps) -> float:
        eps = check_eps("eps", eps)
        if eps <= 1.0 / 6.0:
            return float(np.sqrt(4.0 / (9.0 * eps) - 1.0))
        return float(np.sqrt((3.0 - 3.0 * eps) / (1.0 + 3.0 * eps)))


def bonferroni_eps(eps, rows: int) -> float:
    r"""Per-row violation probability :math:`\varepsilon / r` that makes r rows one joint chance
    constraint with probability ``eps`` by the union bound (:eq:`eq-bonferroni`).

    ``eps`` in (0, 1); ``rows`` an integer >= 1.
    """
    return check_eps("eps", eps) / check_int("rows", rows, 1)


#: Formulation name -> class.
TIGHTENINGS: dict[str, type[Tightening]] = {
    cls.name: cls for cls in (NoTightening, Cantelli, Gaussian, VysochanskijPetunin)
}

_ALIASES = {"vysochanskij-petunin": "vp"}


def get_tightening(name: str) -> Tightening:
    """Return an instance of the formulation called ``name`` (case-insensitive).

    Accepted names: the keys of :data:`TIGHTENINGS` (``none``, ``cantelli``, ``gaussian``,
    ``vp``) and the alias ``vysochanskij-petunin`` for ``vp``.

    Raises
    ------
    ValueError
        For an unknown name, listing the accepted ones.
    """
    accepted = ", ".join(sorted(TIGHTENINGS) + sorted(_ALIASES))
    key = name.strip().lower() if isinstance(name, str) else None
    key = _ALIASES.get(key, key)
    if key not in TIGHTENINGS:
        raise ValueError(f"name must be one of {accepted}; got {name!r}")
    return TIGHTENINGS[key]()
