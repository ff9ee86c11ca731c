"""Tests of pmpc_edu.reference: the ramp reference of SPEC D2 and wrap_angle."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pmpc_edu.reference import RampReference, wrap_angle

PI4 = math.pi / 4


@pytest.fixture
def ramp():
    return RampReference()  # the paper's defaults: (0,0) -> (50,50) at sqrt(2) m/s


@pytest.mark.parametrize(
    "t, s",
    [(0.0, 0.0), (10.0, 10.0), (12.34, 12.34), (50.0, 50.0), (60.0, 50.0), (-3.0, 0.0)],
)
def test_paper_ramp_values(ramp, t, s):
    # SPEC D2: x_ref(t) = (s, s, pi/4, 0, 0, 0), s = min(1 m/s * t, 50 m) (clamped at 0 before t=0)
    np.testing.assert_allclose(ramp(t), [s, s, PI4, 0, 0, 0], atol=1e-12)


def test_call_is_batched(ramp):
    t = np.array([[0.0, 10.0], [50.0, 60.0]])
    out = ramp(t)
    assert out.shape == (2, 2, 6)
    np.testing.assert_allclose(out[..., 0], np.minimum(t, 50.0), atol=1e-12)
    np.testing.assert_allclose(out[..., 1], np.minimum(t, 50.0), atol=1e-12)
    assert np.all(out[..., 3:] == 0.0)


def test_end_point_is_exact(ramp):
    assert ramp(50.0)[0] == 50.0 and ramp(1e6)[1] == 50.0


def test_preview_shape_and_stage_times(ramp):
    t, N, Ts = 3.0, 15, 0.1
    P = ramp.preview(t, N, Ts)
    assert P.shape == (N + 1, 6)
    times = t + Ts * np.arange(N + 1)
    np.testing.assert_allclose(P[:, 0], times, atol=1e-12)  # 1 m/s per axis
    np.testing.assert_allclose(P, np.stack([ramp(ti) for ti in times]), atol=1e-12)
    # across the arrival time the preview saturates at the end point
    P = ramp.preview(49.5, 10, 0.1)
    np.testing.assert_allclose(P[:6, 0], 49.5 + 0.1 * np.arange(6), atol=1e-12)
    np.testing.assert_allclose(P[5:, :2], 50.0, atol=1e-12)


def test_geometry_of_the_45_degree_line(ramp):
    assert ramp.heading == pytest.approx(PI4)
    np.testing.assert_allclose(ramp.direction, np.array([1.0, 1.0]) / math.sqrt(2))
    # starboard of a NE heading is south-east: negative north, positive east
    np.testing.assert_allclose(ramp.starboard, np.array([-1.0, 1.0]) / math.sqrt(2))
    assert ramp.length == pytest.approx(50 * math.sqrt(2))
    assert ramp.duration == pytest.approx(50.0)


def test_starboard_is_right_of_heading_in_ned():
    # Heading north: starboard is east; heading east: starboard is south (NED, psi clockwise).
    north = RampReference((0, 0), (10, 0), 1.0)
    east = RampReference((0, 0), (0, 10), 1.0)
    np.testing.assert_allclose(north.starboard, [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(east.starboard, [-1.0, 0.0], atol=1e-15)
    assert east.heading == pytest.approx(math.pi / 2)


def test_cross_and_along_track_signs(ramp):
    # (10, 12) lies east of the line x = y: to starboard, by 2/sqrt(2)
    assert ramp.cross_track([10.0, 12.0]) == pytest.approx(math.sqrt(2))
    assert ramp.cross_track([12.0, 10.0]) == pytest.approx(-math.sqrt(2))
    assert ramp.along_track([10.0, 12.0]) == pytest.approx(22 / math.sqrt(2))
    # a full state works too (first two entries are the position), batched
    X = np.array([[5.0, 5.0, 0.3, 1, 2, 3], [0.0, 1.0, 0, 0, 0, 0]])
    np.testing.assert_allclose(ramp.cross_track(X), [0.0, 1 / math.sqrt(2)], atol=1e-12)


@given(
    st.floats(-1e3, 1e3),
    st.floats(-1e3, 1e3),
    st.floats(-1e3, 1e3),
    st.floats(-1e3, 1e3),
    st.floats(-50, 50),
    st.floats(-50, 50),
)
def test_track_coordinates_rebuild_the_point(x0, y0, x1, y1, a, c):
    if math.hypot(x1 - x0, y1 - y0) < 1e-3:
        return
    ref = RampReference((x0, y0), (x1, y1), 1.0)
    p = np.array([x0, y0]) + a * ref.direction + c * ref.starboard
    assert ref.along_track(p) == pytest.approx(a, abs=1e-9)
    assert ref.cross_track(p) == pytest.approx(c, abs=1e-9)
    assert np.dot(ref.direction, ref.starboard) == pytest.approx(0.0, abs=1e-12)
    # starboard is the direction turned +90 degrees (clockwise in NED)
    psi = ref.heading
    np.testing.assert_allclose(
        ref.starboard, [math.cos(psi + math.pi / 2), math.sin(psi + math.pi / 2)], atol=1e-12
    )


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"start": (1, 1), "end": (1, 1)}, "end"),
        ({"speed": 0.0}, "speed"),
        ({"speed": -1.0}, "speed"),
        ({"speed": math.inf}, "speed"),
        ({"start": (0, math.nan)}, "start"),
        ({"end": (1, 2, 3)}, "end"),
    ],
)
def test_invalid_reference_raises(kwargs, word):
    with pytest.raises(ValueError, match=word):
        RampReference(**kwargs)


def test_preview_validates(ramp):
    with pytest.raises(ValueError, match="N"):
        ramp.preview(0.0, -1, 0.1)
    with pytest.raises(ValueError, match="Ts"):
        ramp.preview(0.0, 5, 0.0)
    with pytest.raises(ValueError, match="t"):
        ramp(math.nan)


@given(st.floats(-1e6, 1e6))
def test_wrap_angle_range_and_congruence(a):
    w = wrap_angle(a)
    assert isinstance(w, float)
    assert -math.pi < w <= math.pi
    k = (a - w) / (2 * math.pi)
    assert k == pytest.approx(round(k), abs=1e-6)
    assert wrap_angle(w) == pytest.approx(w, abs=1e-12)  # idempotent


@given(st.floats(-math.pi, math.pi, exclude_min=True))
def test_wrap_angle_identity_inside_range(a):
    assert wrap_angle(a) == a


def test_wrap_angle_edges_and_arrays():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi  # (-pi, pi]: -pi maps to +pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-1e-20) == pytest.approx(0.0, abs=1e-19)
    a = np.array([[0.0, 2 * math.pi + 0.1], [-2 * math.pi - 0.1, 7.0]])
    w = wrap_angle(a)
    assert w.shape == (2, 2)
    np.testing.assert_allclose(w, [[0.0, 0.1], [-0.1, 7.0 - 2 * math.pi]], atol=1e-12)
    # heading error use: the short way round
    assert wrap_angle(math.radians(350) - math.radians(10)) == pytest.approx(math.radians(-20))
