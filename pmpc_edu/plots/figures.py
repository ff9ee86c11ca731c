r"""Figures of the paper (Figs. 4-11 of its Section 7) from simulation results.

Every function has the form ``plot_*(ax_or_fig, results, scenario=None, **style) -> axes``:

* ``ax_or_fig`` is an Axes (one-panel figures), a sequence of Axes of the right length, or a
  Figure (the panels are created on it);
* ``results`` is ``{"probabilistic": SimResult, "traditional": SimResult}`` (either key may be
  missing) or a single :class:`~pmpc_edu.simulate.SimResult`;
* ``scenario`` supplies the obstacles, ``F_max``, the disturbance mean and the end point; when it
  is None they are read from ``result.meta["config"]`` (written by :func:`simulate`);
* ``**style`` is passed to ``ax.plot`` for the controllers' lines (e.g. ``lw=1``).

Plane plots follow :ref:`choice-frames-signs`: **x (north) on the horizontal axis**, y (east)
vertical, equal
scales (this view mirrors starboard to the left of the direction of travel). Which signals
Figs. 5 and 6 split is our reading of the text; the paper's figures themselves are not available.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from ..obstacles import Obstacle
from ..reference import wrap_angle

__all__ = [
    "plot_trajectories",
    "plot_encounter_inset",
    "plot_x",
    "plot_y",
    "plot_cumulative_error",
    "plot_thrusts",
    "plot_disturbance_estimates",
    "plot_target_closeup",
    "plot_heading",
    "encounter_time",
    "cumulative_abs_error",
    "paper_figure",
    "paper_figures",
]

#: Drawing order and colour of the controllers.
CONTROLLERS = ("probabilistic", "traditional")
COLOURS = {"probabilistic": "C0", "traditional": "C3"}
_REF_STYLE = {"color": "k", "ls": "--", "lw": 1.0}


# ----------------------------------------------------------------------------- helpers
def _runs(results) -> list:
    """``[(label, SimResult), ...]`` in the order probabilistic, traditional, others."""
    if isinstance(results, Mapping):
        if not results:
            raise ValueError("results must hold at least one SimResult, got an empty mapping")
        keys = [k for k in CONTROLLERS if k in results]
        keys += [k for k in results if k not in CONTROLLERS]
        return [(k, results[k]) for k in keys]
    if not hasattr(results, "x") or not hasattr(results, "t"):
        raise ValueError("results must be a SimResult or a mapping label -> SimResult")
    return [(results.label, results)]


def _primary(results):
    """The probabilistic run (or the first / only one): ``(label, SimResult)``."""
    return _runs(results)[0]


def _axes(ax_or_fig, n: int, *, rows: int | None = None, sharex: bool = True) -> list:
    """``n`` Axes from an Axes (n = 1), a sequence of n Axes, or a Figure (panels created)."""
    if isinstance(ax_or_fig, Figure):
        rows = n if rows is None else rows
        axs = ax_or_fig.subplots(rows, n // rows, sharex=sharex, squeeze=False)
        return list(axs.ravel())
    if isinstance(ax_or_fig, Axes):
        axs = [ax_or_fig]
    elif isinstance(ax_or_fig, Sequence) or isinstance(ax_or_fig, np.ndarray):
        axs = list(np.ravel(np.asarray(ax_or_fig, dtype=object)))
    else:
        axs = None
    if axs is None or len(axs) != n or not all(isinstance(a, Axes) for a in axs):
        raise ValueError(
            f"ax_or_fig must be a Figure or {'an Axes' if n == 1 else f'{n} Axes'} for this "
            f"figure, got {ax_or_fig!r}"
        )
    return axs


def _config(result) -> dict:
    return result.meta.get("config", {}) if isinstance(result.meta, dict) else {}


def _obstacles(results, scenario) -> list:
    """Obstacles of the scenario, or rebuilt from the first result's metadata."""
    if scenario is not None:
        return list(scenario.obstacles)
    items = _config(_primary(results)[1]).get("obstacles", [])
    return [Obstacle(**item) for item in items]


def _setting(results, scenario, read, section: str, key: str):
    """``read(scenario)``, or ``config[section][key]`` of the first result's metadata."""
    if scenario is not None:
        return read(scenario)
    try:
        return _config(_primary(results)[1])[section][key]
    except KeyError:
        raise ValueError(f"{key} unknown: pass the scenario (result.meta has no config)") from None


def _F_max(results, scenario) -> float:
    return float(_setting(results, scenario, lambda s: s.mpc.F_max, "mpc", "F_max"))


def _d_mean(results, scenario) -> np.ndarray:
    return np.asarray(_setting(results, scenario, lambda s: s.noise.d_mean, "noise", "d_mean"))


def _end_point(results, scenario) -> np.ndarray:
    if scenario is not None:
        return np.asarray(scenario.reference.end, float)
    return np.asarray(_primary(results)[1].ref[-1, :2], float)


def _line_style(label: str, style: dict, colour: str | None = None) -> dict:
    return {"color": colour or COLOURS.get(label), "label": f"{label} NMPC", **style}


def _run_colours(results) -> dict:
    """label -> colour: the controllers' own (:data:`COLOURS`), and for other labels (e.g.
    obstacle forms) the next free colour in order, the same in a figure and its insets."""
    labels = [label for label, _ in _runs(results)]
    taken = {COLOURS[label] for label in labels if label in COLOURS}
    spare = [c for c in ("C0", "C1", "C6", "C8", "C9", "C7") if c not in taken]
    out, i = {}, 0
    for label in labels:
        if label in COLOURS:
            out[label] = COLOURS[label]
        else:
            out[label], i = spare[i % len(spare)], i + 1
    return out


def _plane(ax, title: str):
    ax.set_xlabel("x (north) [m]")
    ax.set_ylabel("y (east) [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_title(title)
    ax.legend(fontsize="small")


def _time_axis(ax, ylabel: str, title: str | None = None):
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)


def encounter_time(result, obstacle: Obstacle) -> float:
    """Time [s] of the closest approach of ``result``'s vehicle to ``obstacle``.

    Parameters
    ----------
    result : SimResult
        Uses ``t`` (K,) and ``x`` (K, 6).
    obstacle : Obstacle
    """
    if not isinstance(obstacle, Obstacle):
        raise ValueError("obstacle must be an Obstacle")
    centres = obstacle.position_at(result.t)
    dist = np.linalg.norm(result.x[:, :2] - centres, axis=-1)
    return float(result.t[int(np.argmin(dist))])


# ----------------------------------------------------------------------------- figures
def plot_trajectories(ax_or_fig, results, scenario=None, *, insets: bool = True, **style):
    """Fig. 4: x-y paths of both controllers, the reference line and the obstacles.

    Static obstacles are drawn as circles of radius r_o; a moving one at its encounter time
    (:func:`encounter_time` of the probabilistic vehicle) with a faint dotted track of its
    path over the run and a marker at the vehicle's position at that time. x (north) is the
    horizontal axis, equal aspect (:ref:`choice-frames-signs`). With ``insets`` (default), each
    encounter also gets a zoomed inset (:func:`plot_encounter_inset`; at most two, in the empty
    corners).

    Returns
    -------
    ax : Axes
    """
    (ax,) = _axes(ax_or_fig, 1)
    label0, first = _primary(results)
    ax.plot(first.ref[:, 0], first.ref[:, 1], **_REF_STYLE, label="reference")
    colours_of = _run_colours(results)
    for label, res in _runs(results):
        ax.plot(res.x[:, 0], res.x[:, 1], **_line_style(label, style, colours_of[label]))
    obstacles = _obstacles(results, scenario)
    t_draw = [0.0 if ob.is_static else encounter_time(first, ob) for ob in obstacles]
    centres = [ob.position_at(t) for ob, t in zip(obstacles, t_draw, strict=True)]
    lo, hi = _box(
        [r.x[:, :2] for _, r in _runs(results)] + [first.ref[:, :2]],
        [(c, ob.radius) for c, ob in zip(centres, obstacles, strict=True)],
    )
    colours = _obstacle_colours(len(obstacles))
    for ob, t, centre, colour in zip(obstacles, t_draw, centres, colours, strict=True):
        text = ob.name if ob.is_static else f"{ob.name} at t = {t:.1f} s"
        ax.add_patch(Circle(tuple(centre), ob.radius, color=colour, alpha=0.4, label=text))
        if not ob.is_static:
            track = ob.position_at(first.t)
            track[np.any((track < lo) | (track > hi), axis=1)] = np.nan  # keep the view
            ax.plot(track[:, 0], track[:, 1], ":", color=colour, alpha=0.5, lw=1)
            k = int(np.argmin(np.abs(first.t - t)))
            ax.plot(*first.x[k, :2], "o", color=colours_of[label0], ms=4)
    ax.autoscale_view()
    _plane(ax, "Fig. 4: trajectories")
    if insets:
        corners = ([0.03, 0.53, 0.42, 0.42], [0.55, 0.05, 0.42, 0.42])
        for ob, where, colour in zip(obstacles, corners, colours, strict=False):
            plot_encounter_inset(ax.inset_axes(where), results, ob, colour=colour, **style)
        ax.legend(fontsize="x-small", loc="lower right", bbox_to_anchor=(1.0, 0.5))
    return ax


def _obstacle_colours(n: int) -> list:
    """Obstacle colours, skipping the controllers' (C0, C3)."""
    free = [c for c in (f"C{i}" for i in range(10)) if c not in COLOURS.values()]
    return [free[1 + i % (len(free) - 1)] for i in range(n)]


def plot_encounter_inset(ax, results, obstacle: Obstacle, *, half_width: float | None = None,
                         colour: str = "C2", **style):
    """A close-up of one encounter: both paths and the reference; the obstacle disc and its
    safety ring (radius r_o + rho) at the first (probabilistic) vehicle's closest approach; for
    a moving obstacle its track and, in each controller's colour, its outline at that
    controller's own closest approach, with the vehicle's position then.

    ``half_width`` of the square view [m] (default r_o + rho + 2.5 m).
    """
    _, first = _primary(results)
    t_c = encounter_time(first, obstacle)
    centre = obstacle.position_at(t_c)
    hw = obstacle.radius + obstacle.rho + 2.5 if half_width is None else half_width
    ax.plot(first.ref[:, 0], first.ref[:, 1], **{**_REF_STYLE, "lw": 0.8})
    times = []
    colours_of = _run_colours(results)
    for label, res in _runs(results):
        t_r = encounter_time(res, obstacle)
        times.append(f"{t_r:.1f}")
        k = int(np.argmin(np.abs(res.t - t_r)))
        ax.plot(res.x[:, 0], res.x[:, 1],
                **{**_line_style(label, style, colours_of[label]), "lw": 1.2})
        ax.plot(*res.x[k, :2], "o", color=colours_of[label], ms=3)
        if not obstacle.is_static and res is not first:
            ax.add_patch(Circle(tuple(obstacle.position_at(t_r)), obstacle.radius, fill=False,
                                color=colours_of[label], lw=0.8))
    ax.add_patch(Circle(tuple(centre), obstacle.radius, color=colour, alpha=0.4))
    ax.add_patch(Circle(tuple(centre), obstacle.radius + obstacle.rho, fill=False, ls="--",
                        color=colour, lw=0.8))
    if not obstacle.is_static:
        track = obstacle.position_at(first.t)
        ax.plot(track[:, 0], track[:, 1], ":", color=colour, lw=0.8)
    ax.set_xlim(centre[0] - hw, centre[0] + hw)
    ax.set_ylim(centre[1] - hw, centre[1] + hw)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)
    ax.set_title(f"{obstacle.name}, closest at t = {' / '.join(times)} s", fontsize=7)
    ax.grid(True, alpha=0.3)
    return ax


def _box(paths: list, circles: list, pad: float = 0.05) -> tuple:
    """Padded bounding box ``(lo (2,), hi (2,))`` of paths (each (K, 2)) and circles
    ``(centre, radius)``; an obstacle's track is drawn only inside it."""
    pts = [np.asarray(p, float) for p in paths]
    pts += [np.asarray(c) + r * np.array([[-1.0, -1.0], [1.0, 1.0]]) for c, r in circles]
    lo, hi = np.min([p.min(axis=0) for p in pts], 0), np.max([p.max(axis=0) for p in pts], 0)
    margin = pad * (hi - lo).max() + 1.0
    return lo - margin, hi + margin


def _plot_position(axs, results, col: int, name: str, fig_no: int, style: dict):
    ax_pos, ax_err = axs
    first = _primary(results)[1]
    ax_pos.plot(first.t, first.ref[:, col], **_REF_STYLE, label=f"{name}_ref")
    for label, res in _runs(results):
        ax_pos.plot(res.t, res.x[:, col], **_line_style(label, style))
        ax_err.plot(res.t, res.x[:, col] - res.ref[:, col], **_line_style(label, style))
    ax_err.axhline(0.0, color="k", lw=0.8)
    _time_axis(ax_pos, f"{name} [m]", f"Fig. {fig_no}: {name} position and error")
    _time_axis(ax_err, f"{name} - {name}_ref [m]")
    ax_pos.legend(fontsize="small")
    ax_err.legend(fontsize="small")
    return axs


def plot_x(ax_or_fig, results, scenario=None, **style):
    """Fig. 5: x and x_ref against t (top) and the x error x - x_ref against t (bottom).

    Returns
    -------
    axes : list of 2 Axes
    """
    return _plot_position(_axes(ax_or_fig, 2), results, 0, "x", 5, style)


def plot_y(ax_or_fig, results, scenario=None, **style):
    """Fig. 6: y and y_ref against t (top) and the y error y - y_ref against t (bottom).

    Returns
    -------
    axes : list of 2 Axes
    """
    return _plot_position(_axes(ax_or_fig, 2), results, 1, "y", 6, style)


def cumulative_abs_error(result, col: int) -> np.ndarray:
    """``Ts * sum_{j<k} |e_j|`` at each sample time t_k, shape (K,); its last value is the IAE
    of :func:`pmpc_edu.metrics.iae` (the one definition of the IAE)."""
    Ts = result.t[1] - result.t[0]
    e = np.abs(result.x[:-1, col] - result.ref[:-1, col])
    return np.concatenate([[0.0], Ts * np.cumsum(e)])


def plot_cumulative_error(ax_or_fig, results, scenario=None, **style):
    """Fig. 7: cumulative absolute error ``Ts * cumsum |e|`` of x (left) and y (right) [m s].

    The value at the end of the run is the IAE reported in ``results.json``.

    Returns
    -------
    axes : list of 2 Axes
    """
    axs = _axes(ax_or_fig, 2, rows=1)
    for ax, col, name in zip(axs, (0, 1), ("x", "y"), strict=True):
        for label, res in _runs(results):
            ax.plot(res.t, cumulative_abs_error(res, col), **_line_style(label, style))
        _time_axis(ax, f"IAE of {name} up to t [m s]", f"Fig. 7: cumulative |{name} error|")
        ax.legend(fontsize="small")
    return axs


def plot_thrusts(ax_or_fig, results, scenario=None, **style):
    """Fig. 8: thrusts F1..F4 of the probabilistic controller with the nominal bounds
    +-F_max (dashed) and the stage-0 tightened bounds +-(F_max - margins_u) per step (dotted,
    see :ref:`choice-thrust-covariance`, :ref:`choice-violation`), and a fifth panel with the
    margins themselves.

    The margin is a few hundredths of a newton under the thrust covariance of
    :ref:`choice-thrust-covariance`, invisible on a +-30 N axis, so the last panel draws
    kappa sigma per thruster against time on its own scale, whatever its size: the stage-0
    margin (solid, the one the dotted bounds use; 0 when the covariance is propagated with the
    estimator in the loop, since the thrust commanded now is known) and, when the run recorded
    it, the stage-1 margin kappa sqrt(Sigma_u[1]) (dashed).

    ``ax_or_fig``: a Figure (2 x 2 thrust panels over a full-width margin panel), or 5 Axes
    (4 thrust panels, then the margin panel), or 4 Axes (no margin panel).

    Returns
    -------
    axes : list of 5 Axes (or 4 when given 4)
    """
    if isinstance(ax_or_fig, Figure):
        gs = ax_or_fig.add_gridspec(3, 2, height_ratios=(1.0, 1.0, 0.8))
        axs = [ax_or_fig.add_subplot(gs[r, c]) for r in range(2) for c in range(2)]
        for ax in axs[1:]:
            ax.sharex(axs[0])
        axs.append(ax_or_fig.add_subplot(gs[2, :], sharex=axs[0]))
    else:
        try:
            axs = _axes(ax_or_fig, 5)
        except ValueError:
            axs = _axes(ax_or_fig, 4)
    label, res = _primary(results)
    F_max = _F_max(results, scenario)
    t = res.t[:-1]
    for i, ax in enumerate(axs[:4]):
        ax.plot(t, res.F[:, i], **{"color": COLOURS.get(label), **style}, label=f"F{i + 1}")
        for sign in (1.0, -1.0):
            ax.axhline(
                sign * F_max,
                color="k",
                ls="--",
                lw=0.8,
                label="nominal bound" if sign > 0 else None,
            )
            ax.step(
                t,
                sign * (F_max - res.margins_u[:, i]),
                where="post",
                color="C1",
                ls=":",
                lw=1.0,
                label="tightened bound" if sign > 0 else None,
            )
        _time_axis(ax, f"F{i + 1} [N]", f"Fig. 8: F{i + 1} ({label} NMPC)")
        ax.legend(fontsize="x-small")
    if len(axs) == 5:
        _margin_panel(axs[4], res)
    return axs


def _margin_panel(ax, res):
    """kappa sigma per thruster against time: stage 0 (solid) and stage 1 (dashed)."""
    t = res.t[:-1]
    for i in range(res.margins_u.shape[1]):
        ax.plot(t, res.margins_u[:, i], color=f"C{i + 4}", lw=1.0, label=f"F{i + 1}, stage 0")
    kappa = _kappa(res)
    s1 = getattr(res, "sigma_u1", None)
    if s1 is not None and kappa is not None and np.all(np.isfinite(s1)):
        for i in range(s1.shape[1]):
            ax.plot(t, kappa * s1[:, i], color=f"C{i + 4}", lw=0.8, ls="--",
                    label=f"F{i + 1}, stage 1")
    peak = float(np.max(res.margins_u)) if res.margins_u.size else 0.0
    note = "stage 0: 0 (the commanded thrust is known)" if peak == 0.0 else (
        f"stage 0: max {peak:.3g} N")
    _time_axis(ax, "margin κσ [N]", f"Fig. 8: thrust-box margins ({note})")
    ax.legend(fontsize="x-small", ncol=4)


def _kappa(res):
    """kappa(eps) of the run's tightening (from its metadata), or None."""
    meta = res.meta if isinstance(res.meta, dict) else {}
    name, eps = meta.get("tightening"), meta.get("eps")
    if name is None or eps is None:
        return None
    from ..tightening import get_tightening

    return get_tightening(name).kappa(eps)


def plot_disturbance_estimates(ax_or_fig, results, scenario=None, **style):
    """Fig. 9: disturbance estimates d_hat_1..d_hat_4 of the probabilistic controller against
    the true mean (dashed, -7.5 N in the paper) and the realised d (faint), :ref:`choice-observer`.

    Returns
    -------
    axes : list of 4 Axes (2 x 2)
    """
    axs = _axes(ax_or_fig, 4, rows=2)
    label, res = _primary(results)
    d_mean = _d_mean(results, scenario)
    t = res.t[:-1]
    for i, ax in enumerate(axs):
        ax.plot(t, res.d[:, i], color="0.6", alpha=0.5, lw=0.6, label=f"realised d{i + 1}")
        ax.plot(
            t,
            res.d_hat[:, i],
            **{"color": COLOURS.get(label), **style},
            label=rf"estimate $\hat d_{i + 1}$",
        )
        ax.axhline(d_mean[i], color="k", ls="--", lw=0.8, label=f"mean {d_mean[i]:g} N")
        _time_axis(ax, f"d{i + 1} [N]", f"Fig. 9: disturbance on F{i + 1}")
        ax.legend(fontsize="x-small")
    return axs


def plot_target_closeup(ax_or_fig, results, scenario=None, *, half_width: float = 3.0, **style):
    """Fig. 10: both trajectories near the end point of the reference, (50, 50) in the paper.

    ``half_width`` [m] sets the window (end point +- half_width); x (north) horizontal.

    Returns
    -------
    ax : Axes
    """
    (ax,) = _axes(ax_or_fig, 1)
    end = _end_point(results, scenario)
    first = _primary(results)[1]
    ax.plot(first.ref[:, 0], first.ref[:, 1], **_REF_STYLE, label="reference")
    for label, res in _runs(results):
        ax.plot(res.x[:, 0], res.x[:, 1], **_line_style(label, style))
        ax.plot(*res.x[-1, :2], "o", color=COLOURS.get(label), ms=5)
    ax.plot(*end, "k+", ms=12, mew=2, label=f"target ({end[0]:g}, {end[1]:g})")
    _plane(ax, "Fig. 10: close-up at the target")
    ax.set_xlim(end[0] - half_width, end[0] + half_width)
    ax.set_ylim(end[1] - half_width, end[1] + half_width)
    ax.set_aspect("equal", adjustable="box")
    return ax


def plot_heading(ax_or_fig, results, scenario=None, **style):
    """Fig. 11: heading psi [deg] of both controllers against the reference (45 deg).

    psi is drawn as psi_ref + wrap(psi - psi_ref), so full turns do not show as jumps.

    Returns
    -------
    ax : Axes
    """
    (ax,) = _axes(ax_or_fig, 1)
    first = _primary(results)[1]
    ax.plot(first.t, np.degrees(first.ref[:, 2]), **_REF_STYLE, label="psi_ref")
    for label, res in _runs(results):
        psi = res.ref[:, 2] + wrap_angle(res.x[:, 2] - res.ref[:, 2])
        ax.plot(res.t, np.degrees(psi), **_line_style(label, style))
    _time_axis(ax, "psi [deg]", "Fig. 11: heading")
    ax.legend(fontsize="small")
    return ax


#: Figure key -> (function, figure size in inches).
FIGURES = {
    "fig04": (plot_trajectories, (6.4, 6.0)),
    "fig05": (plot_x, (7.0, 5.6)),
    "fig06": (plot_y, (7.0, 5.6)),
    "fig07": (plot_cumulative_error, (9.0, 3.8)),
    "fig08": (plot_thrusts, (9.0, 8.0)),
    "fig09": (plot_disturbance_estimates, (9.0, 6.0)),
    "fig10": (plot_target_closeup, (5.6, 5.2)),
    "fig11": (plot_heading, (7.0, 3.8)),
}


def paper_figure(key: str, results, scenario=None, **style) -> Figure:
    """One of Figs. 4-11 (``key`` in :data:`FIGURES`, e.g. ``"fig04"``) as a
    :class:`matplotlib.figure.Figure` not registered with pyplot (no GUI window, no pyplot
    memory); save it with ``fig.savefig(path)``."""
    if key not in FIGURES:
        raise ValueError(f"key must be one of {', '.join(FIGURES)}; got {key!r}")
    func, size = FIGURES[key]
    fig = Figure(figsize=size, layout="constrained")
    func(fig, results, scenario, **style)
    return fig


def paper_figures(results, scenario=None, **style) -> dict:
    """Figs. 4-11 as ``{"fig04": Figure, ..., "fig11": Figure}`` (:func:`paper_figure`)."""
    return {key: paper_figure(key, results, scenario, **style) for key in FIGURES}
