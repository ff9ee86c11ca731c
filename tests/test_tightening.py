"""Tests of pmpc_edu.tightening (SPEC §3, D13): closed forms, ordering, margins, Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import binomtest, norm

from pmpc_edu.tightening import (
    TIGHTENINGS,
    Cantelli,
    Gaussian,
    NoTightening,
    Tightening,
    VysochanskijPetunin,
    get_tightening,
)

ALL = (NoTightening(), Cantelli(), Gaussian(), VysochanskijPetunin())
EPS_GRID = np.linspace(1e-4, 1.0 - 1e-4, 2001)


# --------------------------------------------------------------------------- kappa closed forms
def test_cantelli_eps_0p1_is_exactly_three():
    assert Cantelli().kappa(0.1) == 3.0


@pytest.mark.parametrize("eps", [1e-3, 0.01, 0.05, 0.2, 0.5, 0.9])
def test_cantelli_closed_form(eps):
    assert Cantelli().kappa(eps) == pytest.approx(np.sqrt((1 - eps) / eps), rel=1e-14)


@pytest.mark.parametrize("eps", [1e-3, 0.01, 0.05, 0.1, 0.3, 0.5, 0.8])
def test_gaussian_matches_scipy(eps):
    assert Gaussian().kappa(eps) == pytest.approx(norm.ppf(1 - eps), rel=1e-12, abs=1e-15)
    # kappa is the (1 - eps) quantile: the upper tail beyond it is eps
    assert norm.sf(Gaussian().kappa(eps)) == pytest.approx(eps, rel=1e-10)


def test_none_is_zero():
    assert NoTightening().kappa(0.1) == 0.0


@pytest.mark.parametrize(
    ("eps", "expected"),
    [(0.05, np.sqrt(4 / 0.45 - 1)), (0.1, np.sqrt(4 / 0.9 - 1)), (0.3, np.sqrt(2.1 / 1.9))],
)
def test_vp_branches(eps, expected):
    assert VysochanskijPetunin().kappa(eps) == pytest.approx(expected, rel=1e-14)


def _vp_bound(lam):
    """One-sided Vysochanskij-Petunin bound on Pr{y - mean >= lam sigma}, unimodal y."""
    lam2 = lam**2
    return 4 / (9 * (1 + lam2)) if lam2 >= 5 / 3 else (3 - lam2) / (3 * (1 + lam2))


@pytest.mark.parametrize("eps", [0.01, 0.1, 1 / 6, 0.2, 0.5, 0.9])
def test_vp_kappa_inverts_the_inequality(eps):
    assert _vp_bound(VysochanskijPetunin().kappa(eps)) == pytest.approx(eps, rel=1e-12)


def test_cantelli_kappa_inverts_the_inequality():
    for eps in (0.01, 0.1, 0.5):
        k = Cantelli().kappa(eps)
        assert 1 / (1 + k**2) == pytest.approx(eps, rel=1e-12)


def test_vp_continuous_at_one_sixth():
    vp = VysochanskijPetunin()
    assert vp.kappa(1 / 6) == pytest.approx(np.sqrt(5 / 3), rel=1e-14)
    below, above = vp.kappa(1 / 6 - 1e-9), vp.kappa(1 / 6 + 1e-9)
    assert abs(below - above) < 1e-7
    assert below == pytest.approx(np.sqrt(5 / 3), abs=1e-7)


def test_ordering_cantelli_vp_gaussian_on_all_of_0_1():
    """Cantelli >= VP >= Gaussian holds on the whole of (0, 1) (grid 1e-4 .. 1 - 1e-4).

    Cantelli > VP: 1/eps - 1 > 4/(9 eps) - 1 and (1 - eps)/eps > (3 - 3eps)/(1 + 3eps).
    VP >= Gaussian: a Gaussian is unimodal, so the VP bound must hold for it.
    """
    c = np.array([Cantelli().kappa(e) for e in EPS_GRID])
    v = np.array([VysochanskijPetunin().kappa(e) for e in EPS_GRID])
    g = np.array([Gaussian().kappa(e) for e in EPS_GRID])
    assert np.all(c > v)
    assert np.all(v > g)
    # and all three decrease in eps
    for k in (c, v, g):
        assert np.all(np.diff(k) < 0)


@pytest.mark.parametrize("tight", ALL, ids=lambda t: t.name)
@pytest.mark.parametrize("eps", [0, 1, 0.0, 1.0, -0.1, 1.5, np.nan, np.inf, -np.inf, "a", None])
def test_invalid_eps_raises(tight, eps):
    with pytest.raises(ValueError, match="eps"):
        tight.kappa(eps)
    with pytest.raises(ValueError, match="eps"):
        tight.margin(np.ones(2), np.eye(2), eps)


def test_base_class_is_abstract():
    with pytest.raises(TypeError):
        Tightening()


# --------------------------------------------------------------------------- registry
def test_registry_and_names():
    assert set(TIGHTENINGS) == {"none", "cantelli", "gaussian", "vp"}
    for name, cls in TIGHTENINGS.items():
        assert cls.name == name
        assert isinstance(get_tightening(name), cls)
    assert isinstance(get_tightening("vysochanskij-petunin"), VysochanskijPetunin)
    assert isinstance(get_tightening("Cantelli"), Cantelli)


@pytest.mark.parametrize("bad", ["chebyshev", "", 3, None])
def test_unknown_name_raises_listing_accepted(bad):
    with pytest.raises(ValueError, match="cantelli.*gaussian.*none.*vp"):
        get_tightening(bad)


# --------------------------------------------------------------------------- margins
@st.composite
def psd_case(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    n = draw(st.integers(1, 5))
    r = draw(st.integers(1, 4))
    batch = draw(st.sampled_from([(), (3,), (2, 3)]))
    rank = draw(st.integers(1, n))
    rng = np.random.default_rng(seed)
    L = rng.normal(size=batch + (n, rank)) * draw(st.floats(1e-3, 1e3))
    Sigma = L @ np.swapaxes(L, -1, -2)
    h = rng.normal(size=(r, n))
    return Sigma, h


@settings(max_examples=60, deadline=None)
@given(case=psd_case(), eps=st.floats(1e-3, 0.999), which=st.sampled_from(ALL))
def test_margin_is_kappa_sigma(case, eps, which):
    Sigma, h = case
    kappa = which.kappa(eps)
    out = which.margin(h, Sigma, eps)
    assert out.shape == Sigma.shape[:-2] + (h.shape[0],)
    flat = Sigma.reshape((-1,) + Sigma.shape[-2:])
    expected = np.empty((flat.shape[0], h.shape[0]))
    for b, S in enumerate(flat):
        for j, hj in enumerate(h):
            expected[b, j] = kappa * np.sqrt(max(float(hj @ S @ hj), 0.0))
    scale = np.abs(kappa) * np.sqrt(np.max(np.abs(flat)) * np.sum(h**2, axis=1).max())
    np.testing.assert_allclose(out.reshape(expected.shape), expected, rtol=1e-9, atol=1e-7 * scale)
    # a single row (n,) drops the trailing axis
    single = which.margin(h[0], Sigma, eps)
    assert single.shape == Sigma.shape[:-2]
    np.testing.assert_allclose(single, out[..., 0], rtol=1e-12, atol=1e-300)


def test_margin_cantelli_value():
    Sigma = np.array([[4.0, 1.0], [1.0, 9.0]])
    assert Cantelli().margin([1.0, 0.0], Sigma, 0.1) == pytest.approx(6.0)
    np.testing.assert_allclose(
        Cantelli().margin(np.eye(2), np.stack([Sigma, 4 * Sigma]), 0.1), [[6, 9], [12, 18]]
    )


def test_margin_clips_roundoff_but_rejects_non_psd():
    v = np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)
    h = np.array([2.0, -1.0, 0.0])  # orthogonal to v: h^T v v^T h = 0 up to round-off
    Sigma = 1e3 * np.outer(v, v)
    assert Cantelli().margin(h, Sigma, 0.1) == pytest.approx(0.0, abs=1e-5)
    with pytest.raises(ValueError, match="positive semidefinite"):
        Cantelli().margin(np.ones(2), -np.eye(2), 0.1)
    with pytest.raises(ValueError, match="positive semidefinite"):
        Cantelli().margin([1.0, 0.0], np.diag([-1e-6, 1.0]), 0.1)


@pytest.mark.parametrize(
    ("h", "Sigma"),
    [
        (np.ones(3), np.eye(2)),
        (np.ones((2, 3)), np.eye(2)),
        (np.ones((2, 2, 2)), np.eye(2)),
        (np.ones(2), np.ones(2)),
        (np.ones(2), np.ones((2, 3))),
        (np.ones(2), np.full((2, 2), np.nan)),
    ],
)
def test_margin_bad_shapes_raise(h, Sigma):
    with pytest.raises(ValueError):
        Cantelli().margin(h, Sigma, 0.1)


# --------------------------------------------------------------------------- Monte Carlo
def _cp_interval(k, n, level=0.999):
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=level, method="exact")
    return ci.low, ci.high


def _linear_gaussian_samples(rng, n_samples=40_000, steps=25):
    """Samples of x_steps of x+ = A x + w, w ~ N(0, W), x0 ~ N(0, S0); and Sigma by recursion."""
    A = np.array([[0.9, 0.2], [-0.1, 0.7]])
    W = np.array([[0.04, 0.01], [0.01, 0.09]])
    S0 = np.diag([0.5, 0.2])
    X = rng.multivariate_normal(np.zeros(2), S0, size=n_samples)
    Sigma = S0.copy()
    for _ in range(steps):
        X = X @ A.T + rng.multivariate_normal(np.zeros(2), W, size=n_samples)
        Sigma = A @ Sigma @ A.T + W
    return X, Sigma


@pytest.mark.parametrize("eps", [0.1, 0.05])
def test_monte_carlo_linear_gaussian(eps):
    """Scalar constraint h^T x <= b with the mean placed so the tightened bound is active.

    Gaussian: violation rate inside a 99.9% binomial band around eps. Cantelli and VP: rate <= eps
    (the 99.9% Clopper-Pearson upper limit is below eps). none: rate ~ 1/2.
    """
    rng = np.random.default_rng(20260110)
    X, Sigma = _linear_gaussian_samples(rng)
    n = X.shape[0]
    h, b = np.array([1.0, -0.5]), 2.0
    z = X @ h  # zero-mean part of h^T x
    for tight in ALL:
        mean = b - tight.margin(h, Sigma, eps)  # h^T x_bar exactly at the tightened bound
        k = int(np.sum(mean + z > b))
        lo, hi = _cp_interval(k, n)
        if tight.name == "gaussian":
            assert binomtest(k, n, eps).pvalue > 1e-3, (k / n, eps)
        elif tight.name == "none":
            assert lo < 0.5 < hi
        else:
            assert hi < eps, (tight.name, k / n)
    # Cantelli is far below eps for a Gaussian (3 sigma <-> 0.00135 at eps = 0.1)
    k_c = int(np.sum(z > Cantelli().margin(h, Sigma, eps)))
    assert k_c / n < eps / 5


def _standardised(name, rng, size, eps=0.1):
    """Zero-mean, unit-variance samples of a few non-Gaussian laws."""
    if name == "uniform":
        return rng.uniform(-np.sqrt(3), np.sqrt(3), size)
    if name == "exponential":  # skewed to the right, unimodal
        return rng.exponential(1.0, size) - 1.0
    if name == "two-point":
        # Cantelli's extremal law at kappa_VP < lam < kappa_Cantelli: not unimodal, and
        # Pr{z >= lam} = 1/(1 + lam^2) > eps
        lam = 0.5 * (VysochanskijPetunin().kappa(eps) + Cantelli().kappa(eps))
        p = 1 / (1 + lam**2)
        return np.where(rng.uniform(size=size) < p, lam, -1 / lam)
    raise AssertionError(name)


@pytest.mark.parametrize("law", ["uniform", "exponential", "two-point"])
@pytest.mark.parametrize("eps", [0.05, 0.1, 0.3])
def test_non_gaussian_cantelli_always_vp_when_unimodal(law, eps):
    rng = np.random.default_rng([7, int(eps * 100), len(law)])
    n = 40_000
    z = 2.0 * _standardised(law, rng, n, eps)  # sigma = 2
    Sigma = np.array([[4.0]])
    rates = {}
    for tight in (Cantelli(), VysochanskijPetunin(), Gaussian()):
        k = int(np.sum(z > tight.margin([1.0], Sigma, eps)))
        rates[tight.name] = (k, _cp_interval(k, n))
    assert rates["cantelli"][1][1] < eps  # distribution-free
    if law != "two-point":
        assert rates["vp"][1][1] < eps  # unimodal laws
    else:
        assert rates["vp"][1][0] > eps  # VP needs unimodality
        assert rates["gaussian"][1][0] > eps


def test_gaussian_tightening_fails_for_skewed_law():
    """Shifted exponential, eps = 0.05: Pr{E - 1 > 1.645} = exp(-2.645) = 0.071 > 0.05."""
    rng = np.random.default_rng(11)
    n = 40_000
    z = _standardised("exponential", rng, n)
    k = int(np.sum(z > Gaussian().margin([1.0], np.eye(1), 0.05)))
    lo, hi = _cp_interval(k, n)
    assert lo > 0.05
    assert lo < np.exp(-1 - norm.ppf(0.95)) < hi
