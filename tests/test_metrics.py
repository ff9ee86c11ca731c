"""Tests of pmpc_edu.metrics on hand-made results with known answers (DESIGN.md "Metrics")."""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from pmpc_edu import metrics
from pmpc_edu.obstacles import Obstacle
from pmpc_edu.scenarios import StateConstraint

TS = 0.1


def _result(x, ref=None, F=None, margins_u=None, n_fields=True):
    """A SimResult-like object: t (K,), x (K, 6), ref (K, 6), F (K-1, 4), ..."""
    x = np.asarray(x, float)
    K = x.shape[0]
    n = K - 1
    return SimpleNamespace(
        t=TS * np.arange(K),
        x=x,
        ref=np.zeros((K, 6)) if ref is None else np.asarray(ref, float),
        F=np.zeros((n, 4)) if F is None else np.asarray(F, float),
        margins_u=np.zeros((n, 4)) if margins_u is None else np.asarray(margins_u, float),
        solve_time=np.linspace(0.001, 0.010, n),
        wall_time=np.linspace(0.002, 0.020, n),
        iterations=np.arange(n) % 3 + 1,
        fallback=np.arange(n) % 4 == 0,
        status=["converged" if k % 2 else "max_iter" for k in range(n)],
    )


def _states(px, py):
    x = np.zeros((len(px), 6))
    x[:, 0], x[:, 1] = px, py
    return x


def test_iae_of_a_constant_error_excludes_the_final_sample():
    K = 11
    x = _states(np.full(K, 2.0), np.full(K, -1.0))
    x[-1, :2] = 100.0  # the state after the last applied input is not counted
    out = metrics.iae(_result(x))
    assert out["iae_x"] == pytest.approx(TS * 10 * 2.0)
    assert out["iae_y"] == pytest.approx(TS * 10 * 1.0)


def test_iae_against_a_loop():
    rng = np.random.default_rng(0)
    x, ref = rng.normal(size=(31, 6)), rng.normal(size=(31, 6))
    out = metrics.iae(_result(x, ref))
    want = [TS * sum(abs(x[k, c] - ref[k, c]) for k in range(30)) for c in (0, 1)]
    assert (out["iae_x"], out["iae_y"]) == pytest.approx(want)


def test_steady_state_error_over_the_last_window():
    K = 101  # t = 0 .. 10 s
    ex = np.where(np.arange(K) >= 80, -2.0, 5.0)  # t >= 8 s: -2
    ey = np.where(np.arange(K) >= 80, np.where(np.arange(K) % 2, 1.0, -0.5), 7.0)
    out = metrics.steady_state_error(_result(_states(ex, ey)), window=2.0)
    sel = np.arange(81, K)  # the last 2 s: t in (8, 10], 20 samples
    assert out["sse_x"] == pytest.approx(2.0)
    assert out["sse_signed_x"] == pytest.approx(-2.0)
    assert out["sse_y"] == pytest.approx(np.abs(ey[sel]).mean())
    assert out["sse_signed_y"] == pytest.approx(ey[sel].mean())
    assert out["offset_norm"] == pytest.approx(math.hypot(2.0, np.abs(ey[sel]).mean()))
    assert out["sse_window_s"] == 2.0


def test_separation_and_collisions_against_a_loop():
    K = 101
    px = np.linspace(0.0, 10.0, K)
    x = _states(px, np.full(K, 1.0))
    obstacles = (
        Obstacle("static", (5.0, 0.0), radius=1.0),
        Obstacle("moving", (0.0, 4.0), (1.0, 0.0), radius=0.5),
    )
    sc = SimpleNamespace(usv=SimpleNamespace(r_A=0.5), obstacles=obstacles)
    sep, collisions = metrics.min_separation(_result(x), sc)
    t = TS * np.arange(K)
    want_sep, want_coll = {}, 0
    for ob in obstacles:
        d = [
            math.hypot(
                px[k] - ob.position[0] - ob.velocity[0] * t[k],
                1.0 - ob.position[1] - ob.velocity[1] * t[k],
            )
            - 0.5
            - ob.radius
            for k in range(K)
        ]
        want_sep[ob.name] = min(d)
        want_coll += sum(v < 0 for v in d)
    assert sep == pytest.approx(want_sep)
    assert sep["static"] == pytest.approx(1.0 - 1.5)  # passes 1 m from the centre
    assert sep["moving"] == pytest.approx(3.0 - 1.0)  # moves alongside, 3 m away
    assert collisions == want_coll > 0


def test_input_violations_count_entries_outside_each_box():
    F = np.array(
        [[29.0, -30.5, 0.0, 10.0], [30.0 + 1e-7, 5.0, -29.5, 30.0], [-31.0, 0.0, 0.0, 0.0]]
    )
    margins = np.full((3, 4), 0.6)
    out = metrics.input_violations(_result(np.zeros((4, 6)), F=F, margins_u=margins), 30.0)
    assert out["violations_nominal"] == 2  # -30.5 and -31.0 (1e-7 is inside the tolerance)
    # tightened box |F| <= 29.4: also 29.5, 30 + 1e-7 and 30.0
    assert out["violations_tightened"] == 5
    assert out["input_trials"] == 24
    assert out["max_abs_thrust"] == 31.0


def test_state_violations_per_row_and_any_row():
    x = np.zeros((6, 6))
    x[:, 1] = [0.0, 2.0, -2.0, 0.5, 3.0, -0.2]
    rows = (
        StateConstraint("east", (0, 1, 0, 0, 0, 0), 1.0),
        StateConstraint("west", (0, -1, 0, 0, 0, 0), 1.0),
    )
    out = metrics.state_violations(_result(x), SimpleNamespace(state_constraints=rows))
    # x_{k+1} for k = 0..4: 2.0, -2.0, 0.5, 3.0, -0.2 (x_0 is not a realised prediction)
    assert out["rows"] == {
        "east": {"violations": 2, "trials": 5},
        "west": {"violations": 1, "trials": 5},
    }
    assert out["any_row"] == {"violations": 3, "trials": 5}
    empty = metrics.state_violations(_result(x), SimpleNamespace(state_constraints=()))
    assert empty["any_row"]["trials"] == 0


def test_timing_summary_in_milliseconds():
    s = np.array([0.004, 0.001, 0.003, 0.002, 0.010])
    out = metrics.timing_summary(s)
    assert out["median"] == pytest.approx(3.0)
    assert out["max"] == pytest.approx(10.0)
    assert out["mean"] == pytest.approx(4.0)
    assert out["p90"] == pytest.approx(np.percentile(1e3 * s, 90))
    assert math.isnan(metrics.timing_summary([])["median"])


@given(
    n=st.integers(1, 400), frac=st.floats(0.0, 1.0), level=st.sampled_from([0.8, 0.9, 0.95, 0.99])
)
@settings(max_examples=60, deadline=None)
def test_clopper_pearson_matches_scipy_binomtest(n, frac, level):
    k = int(round(frac * n))
    lo, hi = metrics.clopper_pearson(k, n, level)
    ci = stats.binomtest(k, n).proportion_ci(confidence_level=level, method="exact")
    assert lo == pytest.approx(ci.low, abs=1e-9)
    assert hi == pytest.approx(ci.high, abs=1e-9)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


@pytest.mark.parametrize(
    "k, n, level", [(-1, 5, 0.95), (6, 5, 0.95), (1, -1, 0.95), (1, 5, 1.0), (1, 5, 0.0)]
)
def test_clopper_pearson_rejects_bad_input(k, n, level):
    with pytest.raises(ValueError):
        metrics.clopper_pearson(k, n, level)


def test_summarise_layout_is_json_serialisable():
    K = 21
    x = _states(np.linspace(0, 2, K), np.linspace(0, 1, K))
    sc = SimpleNamespace(
        usv=SimpleNamespace(r_A=0.5),
        mpc=SimpleNamespace(F_max=30.0),
        obstacles=(Obstacle("o", (1.0, 3.0), radius=0.5),),
        state_constraints=(),
    )
    res = _result(x)
    out = metrics.summarise(res, sc)
    json.dumps(out)
    for key in (
        "iae_x",
        "iae_y",
        "sse_x",
        "sse_y",
        "min_separation",
        "collisions",
        "violations_nominal",
        "violations_tightened",
        "max_abs_thrust",
        "solve_time_ms",
        "sqp_iterations",
        "fallbacks",
    ):
        assert key in out, key
    assert set(out["solve_time_ms"]) == {"median", "p90", "max", "mean"}
    assert out["sqp_iterations"] == {"mean": pytest.approx(np.mean(res.iterations)), "max": 3}
    assert out["fallbacks"] == 5  # k = 0, 4, 8, 12, 16
    assert out["statuses"] == {"converged": 10, "max_iter": 10}
    assert set(out["min_separation"]) == {"o"}
