"""Plot helpers of lessons 06-09 (pmpc_edu.plots.course): they draw what they are given."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from pmpc_edu import obstacles as obs  # noqa: E402
from pmpc_edu import plots  # noqa: E402


@pytest.fixture
def ax():
    fig, ax = plots.new_figure()
    yield ax
    plt.close(fig)


def test_plot_thrust_plan_holds_each_row_over_a_step(ax):
    U = np.arange(12.0).reshape(3, 4)
    plots.plot_thrust_plan(ax, U, 0.1, bound=5.0)
    line = ax.lines[0]
    np.testing.assert_allclose(line.get_xdata(), [0.0, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(line.get_ydata(), [0.0, 4.0, 8.0, 8.0])
    assert len(ax.lines) == 4 + 2  # four thrusters and the two bounds
    with pytest.raises(ValueError, match="U"):
        plots.plot_thrust_plan(ax, np.zeros((3, 3)), 0.1)


def test_plot_step_norms_is_log_and_floors_zeros(ax):
    plots.plot_step_norms(ax, {"a": [1.0, 1e-3, 0.0]}, tol=1e-6)
    assert ax.get_yscale() == "log"
    np.testing.assert_allclose(ax.lines[0].get_ydata(), [1.0, 1e-3, 1e-12])
    np.testing.assert_allclose(ax.lines[0].get_xdata(), [1, 2, 3])


def test_plot_velocity_obstacle_colours_by_the_vo_test(ax):
    ob = obs.Obstacle("b", (10.0, 0.0), velocity=(0.0, 0.0), radius=1.0)
    plots.plot_velocity_obstacle(ax, (0.0, 0.0), (1.0, 0.0), 0.5, ob)  # straight at it
    labels = [line.get_label() for line in ax.lines]
    assert "v_A (in VO)" in labels
    ax.clear()
    plots.plot_velocity_obstacle(ax, (0.0, 0.0), (0.0, 1.0), 0.5, ob)  # sideways
    assert "v_A (free)" in [line.get_label() for line in ax.lines]


def test_plot_halfplane_line_is_tangent_to_the_disc(ax):
    centre, R, p_bar = np.array([3.0, 1.0]), 2.0, np.array([0.0, 0.0])
    plots.plot_halfplane(ax, p_bar, centre, R)
    n = (p_bar - centre) / np.linalg.norm(p_bar - centre)
    line = next(ln for ln in ax.lines if ln.get_label() == "n'(p - c) = R")
    pts = np.column_stack([line.get_xdata(), line.get_ydata()])
    np.testing.assert_allclose((pts - centre) @ n, R)  # every point on n'(p - c) = R
    with pytest.raises(ValueError, match="p_bar"):
        plots.plot_halfplane(ax, centre, centre, R)


def test_plot_obstacles_draws_a_disc_at_the_predicted_position(ax):
    ob = obs.Obstacle("m", (0.0, 0.0), velocity=(1.0, 2.0), radius=0.5)
    plots.plot_obstacles(ax, [ob], t=2.0, r_A=0.3)
    discs = [p for p in ax.patches if hasattr(p, "center")]
    np.testing.assert_allclose(discs[0].center, (2.0, 4.0))
    assert {round(d.radius, 9) for d in discs} == {0.5, 0.8}


def test_plot_signals_lines_and_levels(ax):
    t = np.arange(5) * 0.1
    plots.plot_signals(ax, t, {"s": t**2}, ylabel="y", hlines={"one": 1.0})
    np.testing.assert_allclose(ax.lines[0].get_ydata(), t**2)
    np.testing.assert_allclose(ax.lines[1].get_ydata(), [1.0, 1.0])
    with pytest.raises(ValueError, match="signals"):
        plots.plot_signals(ax, t, {"bad": [1.0, 2.0]}, ylabel="y")
