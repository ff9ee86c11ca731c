"""The compiled kernels (pmpc_edu.compiled, numba) in the controller: the same closed loop as
numpy's, also where the thrust box binds; the Riccati gains against python-control's; the kernel
selection's errors. Each kernel against a reference written out in the test:
tests/test_lean_step.py (run there for both kernel sets)."""

from __future__ import annotations

import dataclasses

import control
import numpy as np
import pytest

from pmpc_edu import compiled
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.mpc import Formulation, SQPController
from pmpc_edu.scenarios import load
from pmpc_edu.simulate import simulate

needs_numba = pytest.mark.skipif(not compiled.available(),
                                 reason="numba is not installed (pip install 'pmpc-edu[fast]')")


def test_unknown_kernels_are_refused_with_the_names():
    with pytest.raises(ValueError, match=r"kernels must be one of \('numpy', 'numba'\)"):
        compiled.kernel_set("fortran")
    with pytest.raises(ValueError, match="kernels must be one of"):
        ProbabilisticNMPC(load("paper"), kernels="C")


@needs_numba
def test_compiled_rk4_refuses_a_step_length_that_is_not_positive():
    sc = load("paper")
    for Ts in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="Ts"):
            compiled.rollout(np.zeros(6), np.zeros((3, 4)), sc.usv, Ts)
        with pytest.raises(ValueError, match="Ts"):
            compiled.linearise(np.zeros((3, 6)), np.zeros((3, 4)), sc.usv, Ts)


def test_numba_kernels_without_numba_say_how_to_install_it(monkeypatch):
    monkeypatch.setattr(compiled, "numba", None)
    with pytest.raises(ValueError, match=r"pmpc-edu\[fast\]"):
        ProbabilisticNMPC(load("paper"), kernels="numba")
    assert ProbabilisticNMPC(load("paper")).kernels.name == "numpy"


@needs_numba
def test_gains_are_python_controls_lq_gain_at_the_dare_solution():
    """A constant augmented model with P_f the stationary Riccati solution: every stage's gain
    is python-control's ``dlqr`` gain (its own Riccati solver), K = -G."""
    sc = load("paper")
    rng = np.random.default_rng(3)
    A_d = np.eye(6) + 0.05 * rng.normal(size=(6, 6))
    B_d = 0.1 * rng.normal(size=(6, 4))
    A = np.block([[A_d, B_d], [np.zeros((4, 6)), np.eye(4)]])
    B = np.vstack([B_d, np.eye(4)])
    Q_xi = np.diag(np.concatenate([sc.mpc.Q, 1e-3 * np.ones(4)]))
    R = np.diag(sc.mpc.R)
    G, P_are, _ = control.dlqr(A, B, Q_xi, R)
    N = 12
    K, Sigma, Sigma_u, _ = compiled.augmented_propagation(
        np.tile(A_d, (N, 1, 1)), np.tile(B_d, (N, 1, 1)), 1e-2 * np.eye(6), Q_xi, R, P_are,
        0.1 * np.eye(4))
    for k in range(N):
        np.testing.assert_allclose(K[k], -G, rtol=1e-8, atol=1e-10)
    # the closed loop Phi = A - B G is python-control's too: Sigma_1 from it directly
    Phi = A - B @ G
    S0 = np.zeros((10, 10))
    S0[:6, :6] = 1e-2 * np.eye(6)
    Bd = np.vstack([B_d, np.zeros((4, 4))])
    np.testing.assert_allclose(Sigma[1], Phi @ S0 @ Phi.T + Bd @ (0.1 * np.eye(4)) @ Bd.T,
                               rtol=1e-9, atol=1e-14)


def _run(sc, kernels, T_sim, **kw):
    ctrl = ProbabilisticNMPC(sc, kernels=kernels, **kw)
    return simulate(sc, ctrl, seed=4, T_sim=T_sim, progress=False)


@needs_numba
def test_closed_loop_with_numba_kernels_is_numpys():
    """The paper scenario (EKF, observer, Cantelli margins, the obstacles' penalty), 4 s:
    the same thrusts, estimates, margins and statuses with either kernel set."""
    sc = load("paper")
    a, b = _run(sc, "numpy", 4.0), _run(sc, "numba", 4.0)
    assert a.status == b.status
    np.testing.assert_allclose(b.F, a.F, rtol=0, atol=1e-8)
    np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.margins_u, a.margins_u, rtol=0, atol=1e-9)
    assert np.max(a.margins_u) > 0.1  # the covariance stage is in the loop


@needs_numba
def test_numba_kernels_where_the_thrust_box_binds():
    """9 m off the path the thrust box binds at many stages: eight SQP iterations of one step
    (full probabilistic problem, the accepted and rejected steps of the trust region) with each
    kernel set give the same plan and covariances."""
    sc = load("paper")
    sc = sc.replace(obstacles=(), mpc=dataclasses.replace(sc.mpc, tol=1e-6))
    t = 10.0
    x = np.array(sc.reference(t), float)
    x[0] -= np.sin(x[2]) * 9.0
    x[1] += np.cos(x[2]) * 9.0
    P_hat, d_hat = 1e-3 * np.eye(6), -7.5 * np.ones(4)
    out = []
    for kernels in compiled.KERNELS:
        ctrl = SQPController(sc, Formulation.paper(), max_iter=8, kernels=kernels)
        ctrl.reset(F_prev=7.5 * np.ones(4))
        out.append(ctrl.step(x, P_hat, d_hat, t))
    a, b = out
    assert (a.status, a.iterations) == (b.status, b.iterations)
    np.testing.assert_allclose(b.step_norms, a.step_norms, rtol=0, atol=1e-9)
    assert np.sum(np.abs(a.U) >= sc.mpc.F_max - a.margins_u - 1e-6) >= 10  # the box binds
    np.testing.assert_allclose(b.U, a.U, rtol=0, atol=1e-7)
    np.testing.assert_allclose(b.Sigma_x, a.Sigma_x, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(b.Sigma_u, a.Sigma_u, rtol=1e-9, atol=1e-15)
    assert b.cov_cost == pytest.approx(a.cov_cost, rel=1e-10)
