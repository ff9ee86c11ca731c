"""Proposed tests for the lesson 03-05 plot helpers and exercise graders (not in the repo:
the helper writing them owns no test file). Fast (< 5 s), independent computations."""

from __future__ import annotations

import warnings

import control
import numpy as np
import pytest

from pmpc_edu import USVParams, discretize, plots
from pmpc_edu.exercises import check
from pmpc_edu.tightening import Cantelli, Gaussian, NoTightening, VysochanskijPetunin

VEHICLES = [
    USVParams(25.0, 3.75, 10.0, 40.0, 5.0, 1.2, 0.6),
    USVParams(40.0, 8.0, 15.0, 30.0, 7.0, 1.6, 0.9),
]


@pytest.fixture
def axes():
    fig, ax = plots.new_figure(1, 2)
    yield ax
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_covariance_ellipses_lie_on_the_n_sigma_contour(axes):
    means = np.array([[1.0, 2.0], [3.0, -1.0]])
    covs = np.array([[[0.5, 0.2], [0.2, 0.3]], [[2.0, 0.0], [0.0, 0.1]]])
    plots.plot_covariance_ellipses(axes[0], means, covs, n_sigma=2.0, label="2 sigma")
    assert len(axes[0].lines) == 2
    for line, m, S in zip(axes[0].lines, means, covs, strict=True):
        e = np.column_stack([line.get_xdata(), line.get_ydata()]) - m
        np.testing.assert_allclose(np.einsum("si,ij,sj->s", e, np.linalg.inv(S), e), 4.0)
    assert axes[0].lines[0].get_color() == axes[0].lines[1].get_color()
    with pytest.raises(ValueError, match="covs"):
        plots.plot_covariance_ellipses(axes[1], means, covs[:1])
    with pytest.raises(ValueError, match="n_sigma"):
        plots.plot_covariance_ellipses(axes[1], means, covs, n_sigma=0.0)


def test_singular_covariance_gives_a_segment(axes):
    plots.plot_covariance_ellipses(axes[0], np.zeros((1, 2)), np.diag([1.0, 0.0])[None])
    np.testing.assert_allclose(axes[0].lines[0].get_ydata(), 0.0, atol=1e-12)
    assert np.max(np.abs(axes[0].lines[0].get_xdata())) == pytest.approx(2.0, rel=1e-2)


def test_plot_curves_keeps_labels_when_adding(axes):
    x = np.arange(4.0)
    plots.plot_curves(axes[0], x, {"a": x**2}, xlabel="t [s]", ylabel="y")
    plots.plot_curves(axes[0], x, {"b": x}, marker=".")
    assert axes[0].get_xlabel() == "t [s]" and axes[0].get_ylabel() == "y"
    np.testing.assert_allclose(axes[0].lines[0].get_ydata(), x**2)
    with pytest.raises(ValueError, match="curves"):
        plots.plot_curves(axes[1], x, {"bad": [1.0, 2.0]})


def test_plot_kappa_draws_the_library_factors(axes):
    eps = np.array([0.01, 0.1, 0.5])
    plots.plot_kappa(axes[0], eps, [Gaussian(), Cantelli()])
    np.testing.assert_allclose(axes[0].lines[1].get_ydata(), np.sqrt((1 - eps) / eps))
    assert axes[0].get_xscale() == "log"


def test_plot_rate_intervals_error_bars(axes):
    rate = np.array([[0.1, 0.02]])
    lo, hi = rate - 0.01, rate + 0.02
    plots.plot_rate_intervals(axes[0], rate, lo, hi, groups=["g"], series=["a", "b"], eps=0.05)
    assert len(axes[0].containers) == 2
    with pytest.raises(ValueError, match="lower"):
        plots.plot_rate_intervals(axes[1], rate, lo[:, :1], hi, groups=["g"], series=["a", "b"],
                                  eps=0.05)  # fmt: skip


def test_plot_cloud_scatter(axes):
    pts = np.random.default_rng(0).standard_normal((50, 2))
    plots.plot_cloud(axes[0], pts)
    np.testing.assert_allclose(axes[0].collections[0].get_offsets(), pts)
    with pytest.raises(ValueError, match="points"):
        plots.plot_cloud(axes[1], np.zeros((5, 3)))


# ------------------------------------------------------------------------------ graders


@pytest.mark.parametrize("p", VEHICLES)
def test_03_1_is_the_linear_monte_carlo_variance(p):
    """Independent: simulate the linearised open loop with random w_k and compare."""
    rng = np.random.default_rng(1)
    _, A, B_d = discretize.rk4_linearise(np.zeros(6), np.zeros(4), p, 0.1)
    S = 200_000
    x = np.zeros((S, 6))
    for _ in range(15):
        x = x @ A.T + rng.normal(0.0, np.sqrt(0.1), (S, 4)) @ B_d.T
    var_mc = x[:, 0].var()
    # the grader accepts exactly the recursion value; the MC agrees within 2 %
    exact = sum(
        (np.linalg.matrix_power(A, k) @ B_d @ (0.1 * np.eye(4)) @ B_d.T
         @ np.linalg.matrix_power(A, k).T)[0, 0]
        for k in range(15)
    )  # fmt: skip
    assert var_mc == pytest.approx(exact, rel=0.02)
    assert check("03.1", exact, p=p)
    with pytest.raises(AssertionError, match="W_d = 0.1"):
        check("03.1", exact / 0.1, p=p)
    with pytest.raises(AssertionError, match="standard deviation"):
        check("03.1", np.sqrt(exact), p=p)


def test_04_1_value_and_hints():
    assert check("04.1", np.sqrt(19.0))
    with pytest.raises(AssertionError, match="Gaussian"):
        check("04.1", Gaussian().kappa(0.05))
    with pytest.raises(AssertionError, match="square root"):
        check("04.1", 19.0)
    with pytest.raises(AssertionError, match="Chebyshev"):
        check("04.1", np.sqrt(20.0))


def test_04_2_accepts_names_or_flags_and_grades_by_the_exponential_tail():
    assert check("04.2", ["vp", "cantelli"])
    assert check("04.2", {"Cantelli", "VP"})
    assert check("04.2", [False, True, False, True])
    for wrong in (["cantelli"], ["vp", "cantelli", "gaussian"], ["none"], []):
        with pytest.raises(AssertionError, match="04.2"):
            check("04.2", wrong)
    with pytest.raises(AssertionError, match="expected names"):
        check("04.2", ["chebyshev"])
    # independent: exp(-(1 + kappa)) against eps
    for t, ok in ((NoTightening(), False), (Gaussian(), False), (VysochanskijPetunin(), True)):
        assert bool(np.exp(-(1 + t.kappa(0.05))) <= 0.05) is ok


def _dlqr(p, eps):
    x = np.zeros(6)
    x[2] = np.pi / 4
    _, A_d, B_d = discretize.rk4_linearise(x, np.zeros(4), p, 0.1)
    A, B = discretize.augment(A_d, B_d)
    s = np.sqrt(1 + eps)
    Q = np.diag([10, 10, 5, 10, 30, 0.1, 0, 0, 0, 0.0])
    G, S, _ = control.dlqr(s * A, s * B, Q, 6 * np.eye(4))
    return A, B, S, -G


@pytest.mark.parametrize("p", VEHICLES)
def test_05_graders_agree_with_dlqr_and_the_null_mode(p):
    A, B, S, K = _dlqr(p, 0.05)
    rho = np.max(np.abs(np.linalg.eigvals(A + B @ K)))
    assert rho == pytest.approx(1 / 1.05, rel=1e-9)  # the null(T) thrust mode, 1/(1 + eps)
    assert check("05.1", rho, p=p)
    assert check("05.2", S[0, 0], p=p)
    with pytest.raises(AssertionError, match="scaled loop"):
        check("05.1", np.sqrt(1.05) * rho, p=p)
    with pytest.raises(AssertionError, match="stage weight"):
        check("05.2", 10.0, p=p)


def test_05_2_flags_the_plain_dare_when_it_exists():
    p = VEHICLES[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            _, _, S0, _ = _dlqr(p, 0.0)
        except Exception:
            pytest.skip("plain DARE has no numerical solution here")
    with pytest.raises(AssertionError, match="plain DARE"):
        check("05.2", S0[0, 0], p=p)
