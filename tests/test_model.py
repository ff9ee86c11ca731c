"""USV model: thruster map (SPEC D1), dynamics and analytic Jacobians (SPEC §1.5)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pmpc_edu.model import disturbance_matrix, dynamics, jacobians, rotation, thruster_matrix
from pmpc_edu.params import USVParams

P = USVParams(25.0, 3.75, 10.0, 40.0, 5.0, 1.2, 0.6)
P_COUPLED = USVParams(25.0, 3.75, 10.0, 40.0, 5.0, 1.2, 0.6, d_vr=1.5, d_rv=-0.7)

finite = st.floats(-3.0, 3.0, allow_nan=False)
states = arrays(float, 6, elements=finite)
thrusts = arrays(float, 4, elements=st.floats(-40.0, 40.0, allow_nan=False))


def test_thruster_matrix_equal_channel_disturbance():
    T = thruster_matrix(P)
    np.testing.assert_allclose(T @ (-7.5 * np.ones(4)), [-15.0, 15.0, 0.0], atol=1e-12)


def test_thruster_matrix_rank_and_null_space():
    T = thruster_matrix(P)
    assert np.linalg.matrix_rank(T) == 3
    W, L = P.W_hull, P.L_hull
    n = np.array([1.0, -1.0, -W / L, W / L])
    np.testing.assert_allclose(T @ n, 0.0, atol=1e-12)
    # the null direction is orthogonal to the equal-channel disturbance (SPEC D1)
    assert abs(n @ np.ones(4)) < 1e-12


def test_inertial_mean_force_at_45_degrees():
    tau = thruster_matrix(P) @ (-7.5 * np.ones(4))
    f_inertial = rotation(np.pi / 4)[:2, :2] @ tau[:2]
    np.testing.assert_allclose(f_inertial, [-15 * np.sqrt(2), 0.0], atol=1e-12)
    assert f_inertial[0] == pytest.approx(-21.2, abs=0.02)


def test_sway_thrusters_push_to_port():
    # positive F3 (front) alone: negative body Y (port) and a negative (anticlockwise) yaw moment
    tau = thruster_matrix(P) @ np.array([0.0, 0.0, 1.0, 0.0])
    assert tau[1] < 0 and tau[2] < 0


def test_dynamics_hand_values():
    x = np.array([1.0, 2.0, 0.3, 1.0, 0.5, 0.2])
    F = np.array([3.0, 1.0, -2.0, 0.5])
    dx = dynamics(x, F, None, P)
    X, Y, Nm = thruster_matrix(P) @ F
    c, s = np.cos(0.3), np.sin(0.3)
    expect = [
        1.0 * c - 0.5 * s,
        1.0 * s + 0.5 * c,
        0.2,
        (X + 25 * 0.5 * 0.2 - 10 * 1.0) / 25,
        (Y - 25 * 1.0 * 0.2 - 40 * 0.5) / 25,
        (Nm - 5 * 0.2) / 3.75,
    ]
    np.testing.assert_allclose(dx, expect, rtol=1e-12)


def test_disturbance_adds_to_thrust():
    x = np.array([0.0, 0.0, 0.1, 0.2, -0.1, 0.05])
    F, d = np.array([1.0, 2.0, 3.0, 4.0]), np.array([-0.5, 0.2, 0.1, -0.3])
    np.testing.assert_allclose(dynamics(x, F, d, P), dynamics(x, F + d, None, P))


def _fd_jacobians(x, F, p, h=1e-6):
    A = np.column_stack(
        [(dynamics(x + h * e, F, None, p) - dynamics(x - h * e, F, None, p)) / (2 * h)
         for e in np.eye(6)]
    )
    B = np.column_stack(
        [(dynamics(x, F + h * e, None, p) - dynamics(x, F - h * e, None, p)) / (2 * h)
         for e in np.eye(4)]
    )
    return A, B


@settings(max_examples=200, deadline=None)
@given(states, thrusts, st.sampled_from([P, P_COUPLED]))
def test_jacobians_match_finite_differences(x, F, p):
    A, B = jacobians(x, F, p)
    A_fd, B_fd = _fd_jacobians(x, F, p)
    np.testing.assert_allclose(A, A_fd, atol=1e-7)
    np.testing.assert_allclose(B, B_fd, atol=1e-7)


def test_batched_jacobians_equal_single():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(7, 6))
    F = rng.normal(size=(7, 4))
    A, B = jacobians(X, F, P)
    assert A.shape == (7, 6, 6) and B.shape == (7, 6, 4)
    for k in range(7):
        Ak, Bk = jacobians(X[k], F[k], P)
        np.testing.assert_array_equal(A[k], Ak)
        np.testing.assert_array_equal(B[k], Bk)
    np.testing.assert_allclose(dynamics(X, F, None, P)[3], dynamics(X[3], F[3], None, P))


def test_disturbance_matrix_is_B():
    _, B = jacobians(np.zeros(6), np.zeros(4), P)
    np.testing.assert_allclose(disturbance_matrix(P), B)
    np.testing.assert_allclose(B[3:], np.linalg.solve(P.M, thruster_matrix(P)))


@pytest.mark.parametrize(
    "field,value",
    [("m", 0.0), ("m", -1.0), ("Izz", np.nan), ("d_u", -10.0), ("d_v", 0.0),
     ("d_r", np.inf), ("L_hull", -1.2), ("W_hull", 0.0), ("d_vr", np.nan), ("m", "25")],
)
def test_usv_params_validation(field, value):
    kwargs = dict(m=25, Izz=3.75, d_u=10, d_v=40, d_r=5, L_hull=1.2, W_hull=0.6)
    kwargs[field] = value
    with pytest.raises(ValueError, match=field):
        USVParams(**kwargs)


def test_shape_errors():
    with pytest.raises(ValueError, match="x"):
        dynamics(np.zeros(5), np.zeros(4), None, P)
    with pytest.raises(ValueError, match="F"):
        dynamics(np.zeros(6), np.zeros(3), None, P)
    with pytest.raises(ValueError, match="x"):
        jacobians(np.zeros(7), None, P)


def test_ego_radius():
    assert P.r_A == pytest.approx(0.5 * np.sqrt(1.2**2 + 0.6**2))


@settings(max_examples=200, deadline=None)
@given(states, thrusts, arrays(float, 4, elements=st.floats(-10, 10)),
       st.sampled_from([P, P_COUPLED]))
def test_point_dynamics_equal_batched(x, F, d, p):
    """The scalar single-point path and the batched path are the same equations."""
    single = dynamics(x, F, d, p)
    batched = dynamics(x[None], F[None], d[None], p)[0]
    np.testing.assert_allclose(single, batched, rtol=1e-13, atol=1e-12)
