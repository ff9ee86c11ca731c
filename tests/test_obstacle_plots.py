"""The lesson-08 and lesson-14 obstacle pictures draw what they say."""

from __future__ import annotations

from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from pmpc_edu import obstacles as obs  # noqa: E402
from pmpc_edu import plots  # noqa: E402


def test_plot_backtracking_marks_the_largest_drop_after_the_start_up():
    t = np.linspace(0.0, 10.0, 101)
    x = np.column_stack([np.minimum(t, 6.0), np.zeros_like(t)])
    x[60:81, 0] -= np.sin(np.linspace(0.0, np.pi, 21)) * 1.5  # a 1.5 m fall back and return
    x[5:10, 0] -= 3.0  # a larger drop before t_skip = 3 s: not counted
    run = SimpleNamespace(t=t, x=x)
    fig, ax = plots.new_figure()
    plots.plot_backtracking(ax, {"loop": run}, axis=0)
    (text,) = ax.texts
    drop = np.maximum.accumulate(x[:, 0]) - x[:, 0]
    assert text.get_text() == f"{drop[t >= 3.0].max():.2f} m"
    assert 1.4 < drop[t >= 3.0].max() < 1.6
    with pytest.raises(ValueError, match="axis"):
        plots.plot_backtracking(ax, {"loop": run}, axis=2)
    matplotlib.pyplot.close(fig)


def test_plot_obstacle_prediction_draws_one_ellipse_per_stage_at_the_predicted_centres():
    ob = obs.Obstacle("track", (1.0, 2.0), velocity=(0.5, -0.5), position_cov=0.01 * np.eye(2),
                      velocity_cov=0.04 * np.eye(2), accel_psd=0.1)
    fig, ax = plots.new_figure()
    plots.plot_obstacle_prediction(ax, ob, 1.0, 4, 0.5)
    centres_line, *ellipses = ax.lines
    np.testing.assert_allclose(np.column_stack(centres_line.get_data())[1:],
                               obs.predicted_centres(ob, 1.0, 4, 0.5))
    assert len(ellipses) == 4 and len(ax.patches) == 1
    covs = obs.predicted_covariances(ob, 1.0, 4, 0.5)
    for line, c, S in zip(ellipses, obs.predicted_centres(ob, 1.0, 4, 0.5), covs, strict=True):
        pts = np.column_stack(line.get_data()) - c  # on the 3-sigma contour
        np.testing.assert_allclose(np.einsum("ki,ij,kj->k", pts, np.linalg.inv(S), pts), 9.0,
                                   rtol=1e-9)
    plots.plot_obstacle_prediction(ax, ob, 1.0, 4, 0.5, disc=False)
    assert len(ax.patches) == 1  # no second disc
    matplotlib.pyplot.close(fig)
