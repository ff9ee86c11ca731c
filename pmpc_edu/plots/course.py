r"""Pictures for the lessons (model, discretisation, uncertainty, constraints, obstacles).

One ``plot_*(ax, ...) -> ax`` function per picture; a lesson creates its axes with
:func:`new_figure` and adds at most a few lines of styling. Plane plots follow
:ref:`choice-frames-signs` / issue 5: **x (north) on the horizontal axis, y (east) on the vertical
axis**, equal scales. Seen from above, this view mirrors starboard to the left of the direction of
travel.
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
    "label_plane",
    "ellipse_boundary",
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


def label_plane(ax):
    """Label an x-y plane the course's way: x (north) horizontal, equal scales, a light grid."""
    ax.set_xlabel("x (north) [m]")
    ax.set_ylabel("y (east) [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)


def plot_thruster_layout(ax, p: USVParams, F=None):
    """The hull seen from above with its four thrusters and their positive directions
    (:ref:`choice-frames-signs`).

    Drawn in body axes with body x (forward) horizontal and body y (starboard) vertical, the same
    orientation as :func:`plot_trajectory` at psi = 0. Thruster positions and directions are read
    off :func:`pmpc_edu.model.thruster_matrix`: F1 right and F2 left push forward, F3 front and F4
    back push to port.

    Parameters
    ----------
    ax : Axes
    p : USVParams
    F : (4,) array, optional
        Thrusts [N]; when given, each arrow is scaled by ``F_i / max|F|`` and the net (X, Y, N) is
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
    """Path in the x-y plane, x (north) horizontal, with heading arrows
    (:ref:`choice-frames-signs`).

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
    label_plane(ax)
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


# --------------------------------------------------------------------------- lessons 06-09

from matplotlib.patches import Circle, Polygon  # noqa: E402

from ..obstacles import cone_geometry, in_velocity_obstacle  # noqa: E402


def plot_thrust_plan(ax, U, Ts: float, *, bound=None, label=None, **style):
    """Planned thrusts F_1..F_4 (N, 4) as held steps over the horizon (lesson 06).

    Parameters
    ----------
    ax : Axes
    U : (N, 4) array
        Thrust plan [N], row k held over [k Ts, (k+1) Ts).
    Ts : float
        Sampling time [s].
    bound : float, optional
        Draw the box +-bound [N] as dotted lines.
    label : str, optional
        Prefix of the legend entries (e.g. ``"by hand"``).
    **style
        Passed to ``ax.step``.
    """
    U = as_array("U", U, (None, NF))
    t = Ts * np.arange(U.shape[0] + 1)
    for j in range(NF):
        name = f"F{j + 1}" if label is None else f"{label}: F{j + 1}"
        ax.step(t, np.append(U[:, j], U[-1, j]), where="post", color=f"C{j}", label=name, **style)
    if bound is not None:
        for sign in (1, -1):
            ax.axhline(sign * bound, color="k", ls=":", lw=1)
    ax.set_xlabel("time into the horizon [s]")
    ax.set_ylabel("thrust [N]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="x-small", loc="upper left", bbox_to_anchor=(1.02, 1.0))
    return ax


def plot_step_norms(ax, step_norms: Mapping[str, np.ndarray], *, tol=None):
    """SQP step norm ``max|U - U_bar|`` against the iteration, log scale (lesson 07,
    :ref:`choice-discretisation`).

    Parameters
    ----------
    ax : Axes
    step_norms : mapping label -> (n_it,) array
        Step norms [N] per iteration (``StepResult.step_norms``); zeros are drawn at 1e-12.
    tol : float, optional
        Stopping tolerance, drawn as a dashed line.
    """
    for name, s in step_norms.items():
        s = as_array(f"step_norms[{name!r}]", s, (None,))
        ax.semilogy(np.arange(1, s.size + 1), np.maximum(s, 1e-12), "o-", label=name)
    if tol is not None:
        ax.axhline(tol, color="k", ls="--", lw=1, label=f"tol = {tol:g}")
    ax.set_xlabel("SQP iteration")
    ax.set_ylabel("step norm max|U - U_bar| [N]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    return ax


def plot_obstacles(ax, obstacles, t: float = 0.0, *, r_A=None):
    """Obstacle discs at time t (solid), and grown by the ego radius r_A (dashed) when given.

    ``obstacles`` is a sequence of :class:`pmpc_edu.obstacles.Obstacle`; x (north) horizontal.
    """
    for ob in obstacles:
        c = ob.position_at(t)
        ax.add_patch(Circle(c, ob.radius, color="0.5", alpha=0.5, label=ob.name))
        if r_A is not None:
            ax.add_patch(Circle(c, ob.radius + r_A, fill=False, ls="--", color="0.4"))
        if not ob.is_static:
            ax.arrow(*c, *ob.velocity, width=0.05, color="0.3", length_includes_head=True)
    label_plane(ax)
    ax.autoscale_view()
    return ax


def plot_velocity_obstacle(ax, p_A, v_A, r_A: float, obstacle, t: float = 0.0, length: float = 3.0):
    """The velocity obstacle VO_AB = CC_AB + v_B in velocity space (lesson 08, :eq:`eq-vo-cone`).

    Draws the cone (apex v_B, axis toward the obstacle, half-angle ``asin(R/|dp|)`` from
    :func:`pmpc_edu.obstacles.cone_geometry`), the obstacle's velocity v_B and the ego's v_A,
    red when v_A lies inside the VO (:func:`pmpc_edu.obstacles.in_velocity_obstacle`).
    Axes: v_x (north) horizontal, v_y (east) vertical [m/s].
    """
    p_A = as_array("p_A", p_A, (2,))
    v_A = as_array("v_A", v_A, (2,))
    axis, half = (
        float(a[0])
        for a in cone_geometry(p_A, r_A, obstacle.position_at(t)[None], [obstacle.radius])
    )
    v_B = np.asarray(obstacle.velocity, float)
    sides = [v_B + length * np.array([np.cos(a), np.sin(a)]) for a in (axis - half, axis + half)]
    ax.add_patch(Polygon([sides[0], v_B, sides[1]], closed=True, color="C1", alpha=0.3, label="VO"))
    inside = bool(in_velocity_obstacle(p_A, v_A, r_A, [obstacle], t)[0])
    ax.annotate(
        "", v_A, (0, 0), arrowprops={"arrowstyle": "->", "lw": 2, "color": "C3" if inside else "C2"}
    )
    ax.plot(
        *v_A, "o", color="C3" if inside else "C2", label="v_A (in VO)" if inside else "v_A (free)"
    )
    ax.plot(*v_B, "ks", label="v_B (apex)")
    ax.plot(0.0, 0.0, "k+")  # the origin of velocity space (tail of v_A)
    ax.set_xlabel("v_x (north) [m/s]")
    ax.set_ylabel("v_y (east) [m/s]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return ax


def plot_halfplane(ax, p_bar, centre, R: float, extent: float = 2.0):
    """The tangent half-plane n'(p - c) >= R of a disc about a nominal point
    (:ref:`choice-obstacle-point`).

    Draws the disc of radius R around ``centre`` (2,), the nominal point ``p_bar`` (2,), the
    normal ``n = (p_bar - c)/|p_bar - c|`` and the half-plane boundary (the tangent line at c + R n)
    with its excluded side shaded: free space outside the disc but on the shaded side is what
    the linearisation gives away (it is conservative).
    """
    p_bar = as_array("p_bar", p_bar, (2,))
    centre = as_array("centre", centre, (2,))
    if np.linalg.norm(p_bar - centre) < 1e-9:
        raise ValueError("p_bar must differ from centre (the normal is undefined there)")
    n = (p_bar - centre) / np.linalg.norm(p_bar - centre)
    tangent = np.array([-n[1], n[0]])
    foot = centre + R * n
    w = (R + extent) * 1.5
    line = np.array([foot - w * tangent, foot + w * tangent])
    behind = [line[0], line[1], line[1] - 2 * w * n, line[0] - 2 * w * n]
    ax.add_patch(
        Polygon(behind, closed=True, color="C3", alpha=0.15, label="excluded by the half-plane")
    )
    ax.add_patch(Circle(centre, R, color="0.5", alpha=0.5, label="disc of radius R"))
    ax.plot(*line.T, "C3-", lw=1.5, label="n'(p - c) = R")
    ax.plot(*p_bar, "ko", label="nominal point")
    ax.annotate("", foot + 0.6 * R * n, foot, arrowprops={"arrowstyle": "->", "color": "k"})
    label_plane(ax)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlim(centre[0] - R - extent, centre[0] + R + extent)
    ax.set_ylim(centre[1] - R - extent, centre[1] + R + extent)
    ax.legend(fontsize="x-small", loc="best", framealpha=0.6)
    return ax


def plot_signals(ax, t, signals: Mapping[str, np.ndarray], *, ylabel: str, hlines=None, **style):
    """Time series against t, one line per entry, with optional horizontal guide lines.

    Parameters
    ----------
    ax : Axes
    t : (K,) array
        Times [s].
    signals : mapping label -> (K,) array
    ylabel : str
    hlines : mapping label -> float, optional
        Reference levels drawn as dashed lines (e.g. the true disturbance mean).
    **style
        Passed to ``ax.plot``.
    """
    t = as_array("t", t, (None,))
    for name, s in signals.items():
        ax.plot(t, as_array(f"signals[{name!r}]", s, (t.size,)), label=name, **style)
    for i, (name, level) in enumerate((hlines or {}).items()):
        ax.axhline(level, color="k", ls=("--", ":", "-.")[i % 3], lw=1, label=name)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return ax


__all__ += [
    "plot_thrust_plan",
    "plot_step_norms",
    "plot_obstacles",
    "plot_velocity_obstacle",
    "plot_halfplane",
    "plot_signals",
]


# --------------------------------------------------------------------------- lessons 03-05


def ellipse_boundary(mean, cov, n_sigma: float, n_points: int = 64) -> np.ndarray:
    """Boundary (n_points, 2) of {z: (z - mean)^T cov^-1 (z - mean) = n_sigma^2} (PSD cov)."""
    lam, U = np.linalg.eigh(0.5 * (cov + cov.T))
    s = np.linspace(0.0, 2.0 * np.pi, n_points)
    circle = np.stack([np.cos(s), np.sin(s)], axis=-1)
    return mean + n_sigma * (circle * np.sqrt(np.clip(lam, 0.0, None))) @ U.T


def plot_covariance_ellipses(ax, means, covs, *, n_sigma: float = 2.0, label=None, **style):
    r"""``n_sigma`` position ellipses of a propagated covariance in the x-y plane (lesson 03).

    Each ellipse is :math:`\{z: (z - \bar p_k)^T\Sigma_k^{-1}(z - \bar p_k) = n_\sigma^2\}`, drawn
    with x (north) horizontal (:ref:`choice-frames-signs`). For a Gaussian position it holds
    :math:`1 - e^{-n_\sigma^2/2}` of the probability (86.5 % for 2 sigma).

    Parameters
    ----------
    ax : Axes
    means : (K, 2) array
        Mean positions (x, y) [m].
    covs : (K, 2, 2) array
        Position covariances [m^2], symmetric PSD.
    n_sigma : float
        Size of the ellipses in standard deviations (> 0).
    label : str, optional
        Legend label (given to the first ellipse only).
    **style
        Passed to ``ax.plot``.
    """
    means = as_array("means", means, (None, 2))
    covs = as_array("covs", covs, (means.shape[0], 2, 2))
    if not n_sigma > 0:
        raise ValueError(f"n_sigma must be > 0, got {n_sigma!r}")
    color = style.pop("color", None)
    for k in range(means.shape[0]):
        pts = ellipse_boundary(means[k], covs[k], float(n_sigma))
        (line,) = ax.plot(pts[:, 0], pts[:, 1], color=color, label=label if k == 0 else None,
                          **style)  # fmt: skip
        color = line.get_color()
    label_plane(ax)
    if label is not None:
        ax.legend(fontsize="small")
    return ax


def plot_cloud(ax, points, *, label=None, **style):
    """Monte Carlo positions (S, 2) as a scatter in the x-y plane, x (north) horizontal.

    ``**style`` is passed to ``ax.scatter`` (default small translucent dots).
    """
    points = as_array("points", points, (None, 2))
    style = {"s": 2, "alpha": 0.3, **style}
    ax.scatter(points[:, 0], points[:, 1], label=label, **style)
    label_plane(ax)
    if label is not None:
        ax.legend(fontsize="small", markerscale=4)
    return ax


def plot_curves(
    ax,
    x,
    curves: Mapping[str, np.ndarray],
    *,
    xlabel: str = "",
    ylabel: str = "",
    logx: bool = False,
    logy: bool = False,
    **style,
):
    """One line per named curve against a common abscissa (lessons 03-05).

    Parameters
    ----------
    ax : Axes
    x : (K,) array
    curves : mapping name -> (K,) array
    xlabel, ylabel : str
        Axis labels (an empty string leaves the current label, so curves can be added).
    logx, logy : bool
        Logarithmic axes.
    **style
        Passed to every ``ax.plot`` call (e.g. ``marker="o"``).
    """
    x = as_array("x", x, (None,))
    for name, y in curves.items():
        y = as_array(f"curves[{name!r}]", y, (x.size,))
        ax.plot(x, y, label=name, **style)
    ax.set_xscale("log" if logx else "linear")
    ax.set_yscale("log" if logy else "linear")
    if xlabel:
        ax.set_xlabel(xlabel)
    if ylabel:
        ax.set_ylabel(ylabel)
    ax.grid(True, which="both", alpha=0.3)
    if curves:
        ax.legend(fontsize="small")
    return ax


def plot_kappa(ax, eps, tightenings):
    r"""Back-off factor :math:`\kappa(\varepsilon)` of each tightening against eps (lesson 04).

    Parameters
    ----------
    ax : Axes
    eps : (K,) array
        Violation probabilities in (0, 1), drawn on a log axis.
    tightenings : sequence of :class:`pmpc_edu.tightening.Tightening`
        Each curve is ``[t.kappa(e) for e in eps]``, labelled ``t.name``.
    """
    eps = as_array("eps", eps, (None,))
    curves = {t.name: np.array([t.kappa(e) for e in eps]) for t in tightenings}
    plot_curves(ax, eps, curves, xlabel="violation probability eps", ylabel="kappa(eps)",
                logx=True)  # fmt: skip
    return ax


def plot_rate_intervals(ax, rate, lower, upper, *, groups, series, eps: float):
    """Empirical violation rates with confidence intervals, grouped (lesson 04).

    Parameters
    ----------
    ax : Axes
    rate, lower, upper : (G, S) arrays
        Rate and its interval (e.g. Clopper-Pearson) for each group (distribution) and series
        (tightening).
    groups : sequence of G str
        Labels of the groups on the horizontal axis.
    series : sequence of S str
        Legend labels of the series.
    eps : float
        The target violation probability (dashed horizontal line).
    """
    G, S = len(groups), len(series)
    rate = as_array("rate", rate, (G, S))
    lower = as_array("lower", lower, (G, S))
    upper = as_array("upper", upper, (G, S))
    pos = np.arange(G)
    width = 0.8 / max(S, 1)
    for j, name in enumerate(series):
        xj = pos - 0.4 + (j + 0.5) * width
        err = np.stack([rate[:, j] - lower[:, j], upper[:, j] - rate[:, j]])
        ax.errorbar(xj, rate[:, j], yerr=np.clip(err, 0.0, None), fmt="o", capsize=3,
                    color=f"C{j}", label=name)  # fmt: skip
    ax.axhline(eps, color="k", ls="--", lw=1, label=f"eps = {eps:g}")
    ax.set_xticks(pos, list(groups))
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.set_ylim(0.0, 1.0)
    ax.set_ylabel("violation rate")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize="small", loc="center left", bbox_to_anchor=(1.0, 0.5))
    return ax


__all__ += [
    "plot_covariance_ellipses",
    "plot_cloud",
    "plot_curves",
    "plot_kappa",
    "plot_rate_intervals",
]


# --------------------------------------------------------------------------- lessons 08, 14

from ..obstacles import predicted_centres, predicted_covariances  # noqa: E402


def plot_obstacle_prediction(ax, obstacle, t: float, N: int, Ts: float, *, n_sigma: float = 3.0,
                             label=None, disc: bool = True, **style):
    r"""An uncertain obstacle's predicted centres and ``n_sigma`` position ellipses at the stages
    t + i Ts, i = 1..N, with its disc at t (lesson 14, :eq:`eq-cv-tracker`).

    The centres are :func:`pmpc_edu.obstacles.predicted_centres` and the covariances
    :func:`pmpc_edu.obstacles.predicted_covariances` (the tracker's estimate propagated with the
    constant-velocity model and its white-noise acceleration). x (north) horizontal.

    Parameters
    ----------
    ax : Axes
    obstacle : :class:`pmpc_edu.obstacles.Obstacle`
    t : float
        Time of the prediction [s] (the control step's time).
    N : int
        Number of stages.
    Ts : float
        Stage length [s].
    n_sigma : float
        Ellipse size in standard deviations (> 0).
    label : str, optional
        Legend label of the ellipses (default ``"<name>: n_sigma ellipses"``).
    disc : bool
        Draw the obstacle's disc at t and label the centres (default); False for a second
        prediction of the same obstacle in the same axes.
    **style
        Passed to the ellipses' ``ax.plot`` (e.g. ``color``).
    """
    centres = predicted_centres(obstacle, t, N, Ts)
    covs = predicted_covariances(obstacle, t, N, Ts)
    now = obstacle.position_at(t)
    color = style.pop("color", "C3")
    if disc:
        ax.add_patch(Circle(now, obstacle.radius, color="0.5", alpha=0.35,
                            label=f"{obstacle.name} at t = {t:g} s (estimate)"))  # fmt: skip
    ax.plot(*np.vstack([now, centres]).T, "x-", color=color, ms=3, lw=0.8,
            label="predicted centres" if disc else None)  # fmt: skip
    text = f"{obstacle.name}: {n_sigma:g}-sigma ellipses" if label is None else label
    plot_covariance_ellipses(ax, centres, covs, n_sigma=n_sigma, label=text, color=color,
                             lw=0.8, **style)  # fmt: skip
    ax.autoscale_view()
    return ax


def plot_backtracking(ax, results: Mapping, *, axis: int = 0, t_skip: float = 3.0):
    """One coordinate of each run against time with its running maximum, the drop between
    them shaded and its largest value after ``t_skip`` marked (lesson 08; the ``backtrack``
    of :func:`pmpc_edu.metrics.path_metrics`).

    Parameters
    ----------
    ax : Axes
    results : mapping label -> SimResult
    axis : {0, 1}
        0 for x (north), 1 for y (east).
    t_skip : float
        Drops before this time [s] are not counted (the start-up).
    """
    if axis not in (0, 1):
        raise ValueError(f"axis must be 0 (x) or 1 (y), got {axis!r}")
    name = ("x (north)", "y (east)")[axis]
    for i, (label, res) in enumerate(results.items()):
        c = res.x[:, axis]
        top = np.maximum.accumulate(c)
        drop = np.where(res.t >= t_skip, top - c, 0.0)
        k = int(np.argmax(drop))
        colour = f"C{i}"
        ax.plot(res.t, c, color=colour, label=f"{label}: {name}")
        ax.plot(res.t, top, color=colour, ls="--", lw=0.8)
        ax.fill_between(res.t, c, top, color=colour, alpha=0.25)
        ax.annotate(f"{drop[k]:.2f} m", (res.t[k], c[k]), textcoords="offset points",
                    xytext=(6, -14), color=colour, fontsize="small")  # fmt: skip
    ax.plot([], [], "k--", lw=0.8, label="running maximum")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"{name} [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return ax


__all__ += ["plot_obstacle_prediction", "plot_backtracking"]
