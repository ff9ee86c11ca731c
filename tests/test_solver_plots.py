"""plots.solver (lesson 12): what each picture draws, and ValueError for malformed input."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import scipy.sparse as sp  # noqa: E402

from pmpc_edu import plots  # noqa: E402


@pytest.fixture
def two_axes():
    fig, axs = plots.new_figure(1, 2)
    yield axs
    plt.close(fig)


def test_cone_program_draws_both_patterns_and_the_cone_boundary(two_axes):
    P = sp.diags([1.0, 2.0, 3.0])
    A = sp.csr_array(np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0],
                               [1.0, 0.0, 0.0]]))
    axs = plots.plot_cone_program(two_axes, P, A, 2)
    assert "3 entries" in axs[0].get_title() and "5 entries" in axs[1].get_title()
    assert [line.get_ydata()[0] for line in axs[1].get_lines()][-1] == 1.5  # after row 2
    texts = " ".join(t.get_text() for t in axs[1].texts)
    assert "2 equalities" in texts and "2 inequalities" in texts


def test_cone_program_rejects_bad_input(two_axes):
    P, A = sp.eye(3), sp.eye(4, 3)
    with pytest.raises(ValueError, match="n_zero"):
        plots.plot_cone_program(two_axes, P, A, 5)
    with pytest.raises(ValueError, match="P must be"):
        plots.plot_cone_program(two_axes, sp.eye(2), A, 1)
    with pytest.raises(ValueError, match="axes must be 2 Axes"):
        plots.plot_cone_program(two_axes[0], P, A, 1)


def test_ipm_history_draws_the_recorded_quantities(two_axes):
    history = {"iteration": np.arange(4), "res_primal": [1.0, 1e-3, 1e-6, 1e-9],
               "gap_rel": [2.0, 1e-1, 1e-4, 0.0]}
    ax = plots.plot_ipm_history(two_axes[0], history)
    assert len(ax.get_lines()) == 2 and ax.get_yscale() == "log"
    with pytest.raises(ValueError, match="res_primal"):
        plots.plot_ipm_history(two_axes[0], {"iteration": [0, 1], "res_primal": [1.0]})
    with pytest.raises(ValueError, match="none of"):
        plots.plot_ipm_history(two_axes[0], {"iteration": [0, 1]})
    with pytest.raises(ValueError, match="iteration"):
        plots.plot_ipm_history(two_axes[0], {"mu": [1.0]})


def test_multipliers_one_line_per_row_against_the_stage(two_axes):
    mu = np.array([[0.0, 1.0], [2.0, 0.0], [3.0, 0.5]])
    ax = plots.plot_multipliers(two_axes[0], mu, ["a", "b"])
    lines = ax.get_lines()
    np.testing.assert_array_equal(lines[0].get_xdata(), [1, 2, 3])
    np.testing.assert_array_equal(lines[1].get_ydata(), [1.0, 0.0, 0.5])
    with pytest.raises(ValueError, match="one label per column"):
        plots.plot_multipliers(two_axes[0], mu, ["a"])
    with pytest.raises(ValueError, match="stages"):
        plots.plot_multipliers(two_axes[0], mu, ["a", "b"], stages=[1, 2])
