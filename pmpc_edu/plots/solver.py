r"""Inside the QP solver (lesson 12): the cone program's sparsity, an interior-point run, the
multipliers of the tightened rows along the horizon.

* ``plot_cone_program(axes, P, A, n_zero)`` -- spy plots of the objective's :math:`P` and of the
  constraint matrix :math:`A` of the cone program
  :math:`\min \tfrac12x^TPx + q^Tx` s.t. :math:`Ax + s = b`, :math:`s \in K`, with the
  boundary between the zero cone (equalities) and the nonnegative cone (inequalities) marked;
* ``plot_ipm_history(ax, history)`` -- the residuals, the relative duality gap and the barrier
  parameter :math:`\mu` per interior-point iteration;
* ``plot_multipliers(ax, mu, labels)`` -- the multipliers of constraint rows against the stage of
  the horizon (the price of each row's back-off).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from matplotlib.axes import Axes
from matplotlib.ticker import MaxNLocator

__all__ = ["plot_cone_program", "plot_ipm_history", "plot_multipliers"]

#: The per-iteration quantities ``plot_ipm_history`` draws, with their labels.
_HISTORY = (("res_primal", "primal residual"), ("res_dual", "dual residual"),
            ("gap_rel", "relative gap"), ("mu", r"barrier $\mu$"))


def _axes_pair(axes) -> list:
    axs = list(np.ravel(np.asarray(axes, dtype=object)))
    if len(axs) != 2 or not all(isinstance(a, Axes) for a in axs):
        raise ValueError(f"axes must be 2 Axes, got {axes!r}")
    return axs


def plot_cone_program(axes, P, A, n_zero: int, *, markersize: float = 0.6, **style):
    """Sparsity of the cone program's ``P`` (n, n) and ``A`` (m, n).

    Parameters
    ----------
    axes : 2 Axes
        Left: ``P``; right: ``A``.
    P, A : scipy sparse matrices or arrays
        Only the pattern (the stored entries) is drawn; ``P`` may be the upper triangle.
    n_zero : int
        Rows of ``A`` in the zero cone (the first ``n_zero``); a line marks where the
        nonnegative cone's rows start.
    markersize : float
    **style
        Passed to ``ax.spy``.

    Returns
    -------
    axes : list of 2 Axes
    """
    axs = _axes_pair(axes)
    P, A = sp.csr_array(P), sp.csr_array(A)
    if P.shape[0] != P.shape[1] or A.shape[1] != P.shape[0]:
        raise ValueError(f"P must be (n, n) and A (m, n); got {P.shape} and {A.shape}")
    if isinstance(n_zero, bool) or not 0 <= int(n_zero) <= A.shape[0]:
        raise ValueError(f"n_zero must be an integer in [0, {A.shape[0]}], got {n_zero!r}")
    for ax, M, name in ((axs[0], P, "P"), (axs[1], A, "A")):
        ax.spy(M, markersize=markersize, aspect="auto", **style)
        ax.set_title(f"{name}: {M.shape[0]} x {M.shape[1]}, {M.nnz} entries", fontsize=9)
        ax.set_xlabel("variable (column)")
        ax.xaxis.set_major_locator(MaxNLocator(5))
        ax.yaxis.set_major_locator(MaxNLocator(6))
        ax.tick_params(labelsize=8)
    axs[0].set_ylabel("variable (row)")
    axs[1].set_ylabel("constraint row")
    n_zero = int(n_zero)
    axs[1].axhline(n_zero - 0.5, color="C3", lw=0.8)
    box = {"facecolor": "white", "alpha": 0.85, "edgecolor": "none", "pad": 1.0}
    for y, text in ((n_zero / 2, f"zero cone: {n_zero} equalities"),
                    ((n_zero + A.shape[0]) / 2, f"nonnegative cone: {A.shape[0] - n_zero} "
                     "inequalities")):
        axs[1].text(0.03 * A.shape[1], y, text, color="C3", fontsize=8, va="center",
                    bbox=box)
    return axs


def plot_ipm_history(ax, history: dict, **style):
    """Residuals, relative gap and barrier parameter of an interior-point run (log scale).

    Parameters
    ----------
    ax : Axes
    history : dict
        ``iteration`` (K,) and any of ``res_primal``, ``res_dual``, ``gap_rel``, ``mu`` (K,)
        (e.g. Clarabel's ``DefaultInfo`` recorded at every iteration).
    **style
        Passed to every ``ax.semilogy``.

    Returns
    -------
    ax : Axes
    """
    if not isinstance(ax, Axes):
        raise ValueError(f"ax must be an Axes, got {ax!r}")
    if "iteration" not in history:
        raise ValueError("history must have an 'iteration' entry")
    it = np.asarray(history["iteration"], float)
    drawn = 0
    for key, label in _HISTORY:
        if key in history:
            y = np.asarray(history[key], float)
            if y.shape != it.shape:
                raise ValueError(f"history[{key!r}] must have the shape of the iterations "
                                 f"{it.shape}, got {y.shape}")
            ax.semilogy(it, np.maximum(np.abs(y), 1e-300), marker="o", ms=3, label=label,
                        **style)
            drawn += 1
    if not drawn:
        raise ValueError(f"history has none of {[k for k, _ in _HISTORY]}")
    ax.set_xlabel("interior-point iteration")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def plot_multipliers(ax, mu, labels, *, stages=None, **style):
    """Multipliers of constraint rows against the stage of the horizon.

    Parameters
    ----------
    ax : Axes
    mu : (N, r) array
        Multiplier of row j at stage k (``QPSolution.duals["state_rows"]``, ...).
    labels : sequence of r str
    stages : (N,) array or None
        Stage numbers (default 1..N: the state rows act on x_1..x_N).
    **style
        Passed to every ``ax.plot``.

    Returns
    -------
    ax : Axes
    """
    if not isinstance(ax, Axes):
        raise ValueError(f"ax must be an Axes, got {ax!r}")
    mu = np.asarray(mu, float)
    if mu.ndim != 2 or len(labels) != mu.shape[1]:
        raise ValueError(f"mu must be (N, r) with one label per column; got {mu.shape} and "
                         f"{len(labels)} labels")
    k = np.arange(1, mu.shape[0] + 1) if stages is None else np.asarray(stages, float)
    if k.shape != (mu.shape[0],):
        raise ValueError(f"stages must have shape ({mu.shape[0]},), got {k.shape}")
    for j, label in enumerate(labels):
        ax.plot(k, mu[:, j], marker="o", ms=3, label=label, **style)
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set_xlabel("stage k of the horizon")
    ax.set_ylabel("multiplier (cost per unit of bound)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return ax
