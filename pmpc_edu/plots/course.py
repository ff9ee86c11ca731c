r"""Pictures for the lessons (model, discretisation, uncertainty, constraints, obstacles).

One ``plot_*(ax, ...) -> ax`` function per picture; a lesson creates its axes with
:func:`new_figure` and adds at most a few lines of styling. Plane plots follow SPEC D1 / issue 5:
**x (north) on the horizontal axis, y (east) on the vertical axis**, equal scales. Seen from above,
this view mirrors starboard to the left of the direction of travel.
"""

from __future__ import annotations

from collections.abc import Mapping

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Rectangle
from matplotlib.ticker import NullFormatter

from ..model import thruster_matrix
from ..params import NF, NX, USVParams
from ..validation import as_array

__all__ = [
    "new_figure",
    "show",
    "plot_thruster_layout",
    "plot_trajectory",
    "plot_velocities",
    "plot_error_orders",
]


def new_figure(nrows: int = 1, ncols: int = 1, *, figsize=None, **kwargs):
    """Create a figure and its axes (``plt.subplots`` with constrained layout).

    Returns
    -------
    fig : matplotlib Figure
    axes : Axes or (nrows, ncols) array of Axes (squeezed as in ``plt.subplots``)
    """
    if figsize is None:
        figsize = (4.8 * ncols, 3.6 * nrows)
    return plt.subplots(nrows, ncols, figsize=figsize, layout="constrained", **kwargs)


def show() -> None:
    """Display the open figures (``plt.show()``); ends a lesson's plotting cell."""
    plt.show()


def _label_plane(ax):
    ax.set_xlabel("x (north) [m]")
    ax.set_ylabel("y (east) [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)


def plot_thruster_layout(ax, p: USVParams, F=None):
    """The hull seen from above with its four thrusters and their positive directions (SPEC D1).

    Drawn in body axes with body x (forward) horizontal and body y (starboard) vertical, the same
    orientation as :func:`plot_trajectory` at psi = 0. Thruster positions and directions are read
    off :func:`pmpc_edu.model.thruster_matrix`: F1 right and F2 left push forward, F3 front and F4
    back push to port.

    Parameters
    ----------
    ax : Axes
    p : USVParams
    F : (4,) array, optional
        Thrusts [N]; when given, each arrow is scaled by F_i / max|F| and the net (X, Y, N) is
        written in the title.
    """
    L, W = p.L_hull, p.W_hull
    T = thruster_matrix(p)
    pos = np.array([[0.0, W / 2], [0.0, -W / 2], [L / 2, 0.0], [-L / 2, 0.0]])
    scale = np.ones(NF) if F is None else as_array("F", F, (NF,)) / max(np.abs(F).max(), 1e-12)
    ax.add_patch(Rectangle((-L / 2, -W / 2), L, W, fill=False, lw=2))
    ax.annotate("", (0.7 * L, 0.0), (0.45 * L, 0.0), arrowprops={"arrowstyle": "->", "lw": 1})
    ax.text(0.72 * L, 0.0, "bow", va="center")
    for i in range(NF):
        dx, dy = 0.3 * L * scale[i] * T[:2, i]
        ax.plot(*pos[i], "ko")
        ax.arrow(*pos[i], dx, dy, width=0.01, color=f"C{i}", length_includes_head=True)
        ax.text(pos[i, 0] + 0.04, pos[i, 1] + 0.04, f"F{i + 1}", color=f"C{i}")
    ax.set_xlabel("body x (forward) [m]")
    ax.set_ylabel("body y (starboard) [m]")
    ax.set_aspect("equal")
    ax.set_xlim(-0.8 * L, 0.95 * L)
    ax.set_ylim(-W / 2 - 0.4 * L, W / 2 + 0.4 * L)
    if F is not None:
        X, Y, N = T @ np.asarray(F, dtype=float) + 0.0  # + 0.0 turns -0.0 into 0.0
        ax.set_title(f"(X, Y, N) = ({X:.3g} N, {Y:.3g} N, {N:.3g} N m)")
    return ax


def plot_trajectory(ax, X, *, arrows: int = 8, label=None, **style):
    """Path in the x-y plane, x (north) horizontal, with heading arrows (SPEC D1).

    Parameters
    ----------
    ax : Axes
    X : (K, 6) or (K, >=3) array
        States, time-major; columns 0, 1, 2 are x, y, psi.
    arrows : int
        Number of heading arrows (psi from north, clockwise, drawn as (cos psi, sin psi) in
        (x, y)); 0 for none.
    label : str, optional
    **style
        Passed to ``ax.plot``.
    """
    X = as_array("X", X, (None, None))
    if X.shape[1] < 3:
        raise ValueError(f"X must have at least 3 columns (x, y, psi), got shape {X.shape}")
    (line,) = ax.plot(X[:, 0], X[:, 1], label=label, **style)
    if arrows > 0:
        idx = np.linspace(0, X.shape[0] - 1, arrows).round().astype(int)
        psi = X[idx, 2]
        ax.quiver(
            X[idx, 0], X[idx, 1], np.cos(psi), np.sin(psi), color=line.get_color(),
            angles="xy", pivot="tail", width=0.006, scale=20,
        )  # fmt: skip
    _label_plane(ax)
    if label is not None:
        ax.legend()
    return ax


def plot_velocities(ax, t, X, **style):
    """Body velocities u, v [m/s] and yaw rate r [rad/s] against time.

    Parameters
    ----------
    ax : Axes
    t : (K,) array
        Times [s].
    X : (K, 6) array
        States (x, y, psi, u, v, r), time-major.
    """
    t = as_array("t", t, (None,))
    X = as_array("X", X, (t.size, NX))
    for col, name in zip((3, 4, 5), ("u [m/s]", "v [m/s]", "r [rad/s]"), strict=True):
        ax.plot(t, X[:, col], label=name, **style)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("body velocity")
    ax.grid(True, alpha=0.3)
    ax.legend()
    return ax


def plot_error_orders(
    ax,
    h,
    errors: Mapping[str, np.ndarray],
    *,
    orders: Mapping[str, float] | None = None,
    xlabel: str = "step size Ts [s]",
    ylabel: str = "error",
):
    """Errors against a step size on log-log axes, with dashed reference slopes.

    Parameters
    ----------
    ax : Axes
    h : (K,) array
        Step sizes (> 0).
    errors : mapping name -> (K,) array
        Errors (> 0) for each method, one per step size.
    orders : mapping name -> float, optional
        Reference slope for some methods: a dashed line C h**order through that method's
        geometric mean point.
    """
    h = as_array("h", h, (None,))
    orders = {} if orders is None else dict(orders)
    for i, (name, err) in enumerate(errors.items()):
        err = as_array(f"errors[{name!r}]", err, (h.size,))
        ax.loglog(h, err, "o-", color=f"C{i}", label=name)
        if name in orders:
            k = orders[name]
            C = np.exp(np.mean(np.log(err) - k * np.log(h)))
            ax.loglog(h, C * h**k, "--", color=f"C{i}", alpha=0.6, label=f"slope {k:g}")
    ax.set_xticks(h, [f"{v:.2g}" for v in h], minor=False)
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    return ax
