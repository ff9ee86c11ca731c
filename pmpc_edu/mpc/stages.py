r"""The stages of one control step, as public functions with typed results.

One SQP iteration of the controller (:class:`~pmpc_edu.mpc.sqp.SQPController`) is, in order:

1. :func:`rollout` — the nonlinear RK4 mean prediction along the nominal thrust plan;
2. :func:`linearise_plan` — the exact Jacobians of the RK4 map along it
   (:eq:`eq-rk4-jacobian`) and the affine term, :class:`Linearisation`;
3. :func:`propagate_uncertainty` — ancillary Riccati gains (:eq:`eq-ancillary-riccati`), the
   covariance recursion (:eq:`eq-covariance-recursion`) and the thrust covariance
   (:eq:`eq-thrust-covariance`), :class:`Uncertainty`;
4. :func:`tighten` — the back-offs :math:`\kappa(\varepsilon)\sqrt{h^T\Sigma h}` of every row
   and the tightened bounds (:eq:`eq-tightened-input`, :eq:`eq-tightened-state`),
   :class:`Bounds`;
5. :func:`activate_obstacles` (once per control step) and :func:`obstacle_terms` — the
   velocity-obstacle test and the linearised obstacle terms, :class:`ObstacleTerms` (and, for
   the step's record, :func:`obstacle_rows`: where the plan stands against each row);
6. :func:`lagrangian_factor` (second-order subproblem only) — the Hessian of the Lagrangian at
   the QP's multipliers (the dynamics' curvature included) as a block-bidiagonal factor;

then the subproblem is written and solved (:mod:`pmpc_edu.mpc.subproblem`,
:mod:`pmpc_edu.mpc.backends`). :func:`plan_cost` is the one implementation of the NLP's objective
(:eq:`eq-stage-cost`), used by the SQP's merit test (:func:`merit`), the CasADi cross-check and
the benchmarks.

Every function here is pure: it reads its arguments and returns a new frozen value.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dpbtrf as _pbtrf

from .. import obstacles as obs
from ..compiled import NUMPY, Kernels
from ..covariance import (
    covariance_cost,
    estimator_recursion,
    riccati_recursion,
)
from ..discretize import (
    RK4Stages,
    affine_term,
    augment,
    rk4_hessian,
    rk4_linearise,
)
from ..model import inertial_velocity
from ..params import NF, NX
from ..reference import wrap_angle
from .result import ObstacleRows

__all__ = [
    "Reference",
    "Linearisation",
    "Uncertainty",
    "Bounds",
    "Activation",
    "ObstacleTerms",
    "VO_FORMS",
    "preview_reference",
    "rollout",
    "linearise_plan",
    "propagate_uncertainty",
    "no_uncertainty",
    "tighten",
    "activate_obstacles",
    "obstacle_terms",
    "obstacle_rows",
    "lagrangian_factor",
    "plan_cost",
    "constraint_penalty",
    "terminal_excess",
]


# ---------------------------------------------------------------------- typed results
@dataclass(frozen=True)
class Reference:
    """The reference over the horizon.

    Attributes
    ----------
    x : (N+1, 6) array
        State reference at stages 0..N, headings unwrapped about the current heading.
    xi_N : (10,) array
        Terminal reference of the augmented state, :math:`(x^{ref}_N, F^{ref})` with
        :math:`F^{ref} = -\\hat d` (:ref:`choice-du-augmentation`).
    """

    x: np.ndarray
    xi_N: np.ndarray


@dataclass(frozen=True)
class Linearisation:
    r"""The prediction model linearised along a nominal plan:
    :math:`x_{k+1} \approx A_k x_k + B_k F_k + c_k`, exact at :math:`(\bar X, \bar U)`.

    Attributes
    ----------
    X_bar : (N+1, 6) array
        Nominal states (the RK4 rollout of ``U_bar`` with :math:`\hat d` held).
    U_bar : (N, 4) array
        Nominal thrusts.
    A : (N, 6, 6) array
    B : (N, 6, 4) array
    c : (N, 6) array
        Affine terms (they carry :math:`B_k\hat d`).
    rk4 : RK4Stages or None
        The RK4 stages along the plan, kept for the curvature (:func:`lagrangian_factor`)
        when asked for (``linearise_plan(..., stages=True)``).
    """

    X_bar: np.ndarray
    U_bar: np.ndarray
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    rk4: RK4Stages | None = None


@dataclass(frozen=True)
class Uncertainty:
    r"""Covariances along the plan (zeros when the formulation has no covariance terms).

    Attributes
    ----------
    Sigma_x : (N+1, 6, 6) array
        State covariances.
    Sigma_u : (N, 4, 4) array
        Thrust covariances :math:`\Sigma^u_k` (:eq:`eq-thrust-covariance`).
    K_anc : (N, 4, 10) array
        Ancillary gains (a model of re-planning, never applied).
    J_v : float
        Covariance cost, a constant of the subproblem.
    """

    Sigma_x: np.ndarray
    Sigma_u: np.ndarray
    K_anc: np.ndarray
    J_v: float


@dataclass(frozen=True)
class Bounds:
    """Back-offs and tightened bounds of one linearisation.

    Attributes
    ----------
    margins_u : (N, 4) array
        Back-off of the thrust box per stage and thruster [N].
    margins_x : (N, n_s) array
        Back-off of the state rows at stages 1..N.
    u_bound : (N, 4) array
        :math:`F_{max}` minus the margin where that is >= 0; where the margin exceeds
        :math:`F_{max}` the chance constraint cannot be met and the entry falls back to the
        nominal bound :math:`F_{max}` (flagged by ``infeasible``).
    x_bound : (N, n_s) array
        :math:`b_r` minus the margin.
    infeasible : bool
        True when some tightened thrust interval, or some pair of opposite state rows, is empty
        (the step then reports ``status="tightening_infeasible"``).
    """

    margins_u: np.ndarray
    margins_x: np.ndarray
    u_bound: np.ndarray
    x_bound: np.ndarray
    infeasible: bool


@dataclass(frozen=True)
class Activation:
    """Which obstacles the velocity-obstacle test activated, and the avoided positions.

    Attributes
    ----------
    active : (n_o,) bool array
    p_avoid : (n_o, 2) array
        Avoided positions :math:`p_o + t_c v_o` (used by the single-point form ``vo_point``).
    t_c : (n_o,) array
        Time to collision at the current estimate [s] (``inf``: not on a collision course).
    side : (n_o,) int array
        Side of the VO cone of each armed ``vo_cone`` encounter (+1 starboard, -1 port; 0 not
        armed); carried from step to step by the controller so that it is chosen once per
        encounter.
    """

    active: np.ndarray
    p_avoid: np.ndarray
    t_c: np.ndarray = None
    side: np.ndarray = None

    def __post_init__(self):
        n_o = len(self.active)
        if self.t_c is None:
            object.__setattr__(self, "t_c", np.full(n_o, np.inf))
        if self.side is None:
            object.__setattr__(self, "side", np.zeros(n_o, int))


@dataclass(frozen=True)
class ObstacleTerms:
    """Linearised obstacle terms in the subproblem's fixed slots.

    Attributes
    ----------
    n_x, n_y, g : (n_slots, N) arrays
        Normals and offsets of :math:`n^T p_i \\ge g_i` (the penalty forms carry
        :math:`\\sqrt{K_o}` in them; ``vo_cone`` puts its offsets in ``g``); zero rows are
        inactive slots.
    centres : tuple
        Per obstacle, the predicted centres (N, 2) the per-stage forms used, else None.
    margins : tuple
        Per obstacle, the chance margins (N,) of the ``chance`` form, else 0.0.
    a_psi, a_u, a_v : (n_slots, N) arrays or None
        ``vo_cone`` only: coefficients of the linearised cone edge on (psi, u, v) at stages
        1..N (:func:`pmpc_edu.obstacles.vo_cone_terms`).
    cone_normals : tuple
        ``vo_cone`` only: per obstacle, the edge normals (N, 2) (zero rows released), else None.
    sds : tuple
        ``halfplane`` and ``chance``: per obstacle, the predicted sd (N,) [m] of the relative
        position along each row's normal, :math:`\\sqrt{n_i^T(\\Sigma_{x,i} + \\Sigma_{o,i})n_i}`
        (the chance margin is kappa times it), else None.
    """

    n_x: np.ndarray
    n_y: np.ndarray
    g: np.ndarray
    centres: tuple
    margins: tuple
    a_psi: np.ndarray | None = None
    a_u: np.ndarray | None = None
    a_v: np.ndarray | None = None
    cone_normals: tuple = ()
    sds: tuple = ()


# ---------------------------------------------------------------------- stages
def preview_reference(scenario, t: float, psi_now: float, d_hat: np.ndarray) -> Reference:
    """Reference at stages 0..N from time t (:ref:`choice-reference`), headings unwrapped
    about ``psi_now``; the terminal thrust reference is :math:`-\\hat d`."""
    N, Ts = scenario.mpc.N, scenario.mpc.Ts
    ref = np.array(scenario.reference.preview(t, N, Ts), float)
    ref[:, 2] = psi_now + wrap_angle(ref[:, 2] - psi_now)
    return Reference(ref, np.concatenate([ref[-1], -np.asarray(d_hat, float)]))


def rollout(x_hat, U, d_hat, p, Ts: float, kernels: Kernels = NUMPY) -> np.ndarray:
    """Nonlinear mean prediction X (N+1, 6): one RK4 step (:eq:`eq-rk4`) per stage with the
    thrust U[k] plus :math:`\\hat d` held (:ref:`choice-discretisation`); ``kernels``: the
    implementation (:func:`pmpc_edu.compiled.kernel_set`, default numpy's)."""
    return kernels.rollout(x_hat, np.asarray(U, float) + d_hat, p, Ts)


def linearise_plan(X_bar, U_bar, d_hat, p, Ts: float, stages: bool = False,
                   kernels: Kernels = NUMPY) -> Linearisation:
    """Exact RK4 Jacobians along the nominal plan (:eq:`eq-rk4-jacobian`) and the affine terms
    :math:`c_k = f_d(\\bar x_k, \\bar F_k + \\hat d) - A_k\\bar x_k - B_k\\bar F_k`;
    ``stages=True`` keeps the RK4 stages for the curvature at the same points (numpy's
    :func:`~pmpc_edu.discretize.rk4_linearise` then, whatever ``kernels`` says)."""
    if stages:
        _, A, B, rk4 = rk4_linearise(X_bar[:-1], U_bar + d_hat, p, Ts, stages=True)
    else:
        (_, A, B), rk4 = kernels.linearise(X_bar[:-1], U_bar + d_hat, p, Ts), None
    c = affine_term(X_bar[1:], A, B, X_bar[:-1], U_bar)
    return Linearisation(X_bar, U_bar, A, B, c, rk4)


def no_uncertainty(N: int) -> Uncertainty:
    """Zero covariances (a formulation without covariance terms)."""
    return Uncertainty(np.zeros((N + 1, NX, NX)), np.zeros((N, NF, NF)),
                       np.zeros((N, NF, NX + NF)), 0.0)


def propagate_uncertainty(lin: Linearisation, P_hat, Q_xi, R, P_f, W_d, *, R_v=None,
                          Q_d=None, q_floor: float = 0.0,
                          kernels: Kernels = NUMPY) -> Uncertainty:
    """Covariances along the linearisation.

    Ancillary gains by the backward Riccati recursion (:eq:`eq-ancillary-riccati`), then one of
    two models, chosen by the shape of ``P_hat``:

    * (6, 6), the state estimate's covariance (the paper's EKF beside the observer):
      :math:`\\Sigma^\\xi_0 = \\mathrm{blkdiag}(\\hat P, 0)`, the recursion
      :eq:`eq-covariance-recursion` and the thrust covariance :eq:`eq-thrust-covariance`;
    * (10, 10), the joint covariance of the state and disturbance estimates
      (:class:`~pmpc_edu.estimation.JointEKF`): the covariance propagated with the estimator
      in the loop (:func:`pmpc_edu.covariance.propagate_with_estimator`,
      :ref:`choice-consistent-covariance`); it needs ``R_v``, ``Q_d`` and ``q_floor``, the
      filter's measurement noise, disturbance random walk and floor. The thrust covariance at
      stage 0 is then 0 (the thrust commanded now is a known function of the estimate).

    The weights are the controller's constants (validated once, at construction), so the
    unchecked kernels are called.

    Parameters
    ----------
    lin : Linearisation
    P_hat : (6, 6) or (10, 10) array
        Covariance of the state estimate, or joint covariance of (x_hat, d_hat).
    Q_xi : (10, 10) array
    R : (4, 4) array
    P_f : (10, 10) array
    W_d : (4, 4) array
        Covariance of the disturbance acting over one sample.
    R_v : (6, 6) array, Q_d : (4, 4) array, q_floor : float
        Only for the joint covariance (see above).
    kernels : Kernels
        The implementation of the (6, 6) case (:func:`pmpc_edu.compiled.kernel_set`; default
        numpy's).
    """
    if P_hat.shape[0] == NX + NF:
        if R_v is None or Q_d is None:
            raise ValueError("a joint (10, 10) P_hat needs R_v and Q_d (the filter's noise)")
        A_aug, B_aug = augment(lin.A, lin.B)
        K_anc, _ = riccati_recursion(A_aug, B_aug, Q_xi, R, P_f)
        Sigma_x, Sigma_u, Sigma = estimator_recursion(lin.A, lin.B, K_anc, P_hat, W_d, R_v, Q_d,
                                                      np.eye(NX), float(q_floor))
        J_v = covariance_cost(Sigma, K_anc, Q_xi, R, P_f)
        return Uncertainty(Sigma_x, Sigma_u, K_anc, float(J_v))
    K_anc, Sigma, Sigma_u, J_v = kernels.augmented_propagation(lin.A, lin.B, P_hat, Q_xi, R,
                                                               P_f, W_d)
    return Uncertainty(Sigma[:, :NX, :NX], Sigma_u, K_anc, J_v)


def _opposite_pairs(H) -> list:
    """Index pairs (r, s) of state rows with h_s = -h_r (a two-sided bound)."""
    if H is None:
        return []
    return [(r, s) for r in range(len(H)) for s in range(r + 1, len(H))
            if np.allclose(H[r], -H[s])]


def tighten(unc: Uncertainty, tightening, eps: float, F_max: float, H_state=None,
            b_state=None, input_bounds: bool = True, *, joint: bool = False,
            thrust_margin: str = "thrust", W_d=None) -> Bounds:
    """Back-offs :math:`\\kappa(\\varepsilon)\\sqrt{h^T\\Sigma h}` and the tightened bounds
    (:eq:`eq-tightened-input`, :eq:`eq-tightened-state`).

    ``joint=True`` makes the state rows of a stage one joint chance constraint (eps split over
    them, :eq:`eq-bonferroni`); ``thrust_margin="with_disturbance"`` adds ``W_d`` (4, 4) to the
    thrust covariance (a reading of the paper's Fig. 8, off by default; see
    :data:`~pmpc_edu.mpc.formulation.THRUST_MARGINS`).

    A thrust back-off larger than :math:`F_{max}` leaves an empty interval: that entry keeps the
    nominal bound and ``Bounds.infeasible`` is set (never a silent clip to zero thrust). Two
    opposite state rows whose tightened bounds cross also set it (the rows are soft in the
    subproblem, so the QP stays feasible).
    """
    N = unc.Sigma_u.shape[0]
    Sigma_u = unc.Sigma_u
    if thrust_margin == "with_disturbance":
        if W_d is None:
            raise ValueError('thrust_margin="with_disturbance" needs W_d (4, 4)')
        Sigma_u = Sigma_u + np.asarray(W_d, float)
    elif thrust_margin != "thrust":
        raise ValueError(f"thrust_margin must be 'thrust' or 'with_disturbance', "
                         f"got {thrust_margin!r}")
    margins_u = tightening.margin(np.eye(NF), Sigma_u, eps)
    infeasible = False
    if input_bounds:
        u_bound = F_max - margins_u
        empty = u_bound < 0.0
        infeasible = bool(empty.any())
        u_bound = np.where(empty, F_max, u_bound)
    else:
        u_bound = np.full((N, NF), np.inf)
    if H_state is not None and len(H_state):
        margins_x = tightening.margin(H_state, unc.Sigma_x[1:], eps, joint=joint)
        x_bound = np.asarray(b_state, float)[None, :] - margins_x
        for r, s in _opposite_pairs(H_state):
            infeasible |= bool(np.any(x_bound[:, r] + x_bound[:, s] < 0.0))
    else:
        margins_x, x_bound = np.zeros((N, 0)), np.zeros((N, 0))
    return Bounds(margins_u, margins_x, u_bound, x_bound, infeasible)


#: Obstacle forms whose activation is the velocity-obstacle test (with the time horizon tau).
VO_FORMS = ("penalty", "vo_point", "vo_cone")


def activate_obstacles(x_hat, obstacles, r_A: float, t: float, form: str,
                       tau: float = np.inf, sides=None, side_rule: str = "ray") -> Activation:
    """The velocity-obstacle test at the current estimate (:eq:`eq-vo-cone`), fixed over the
    SQP iterations of a step, and the avoided positions (:eq:`eq-time-to-collision`).

    The cone is built with the safety radius :math:`R_o = r_A + r_o + \\rho_o`, so the term stays
    on until the predicted path clears the margin, not just the hull. An encounter counts only
    when :math:`t_c \\le \\tau` (the VO time horizon): a collision further ahead than
    :math:`\\tau` is left to later steps (:ref:`choice-obstacle-per-stage`).

    * ``penalty``, ``vo_point``: active while the test is positive (no memory);
    * ``vo_cone``: armed when the test first turns positive, on the side that
      :func:`~pmpc_edu.obstacles.cone_side` picks then (``side_rule``), and kept armed on that
      side, whatever the test says later, until the closest approach is passed
      (:math:`\\Delta p^T\\Delta v \\le 0` at the estimate); ``sides`` (n_o,) are the sides
      carried from the previous step (0: not armed);
    * ``halfplane``, ``chance``: always active.
    """
    n_o = len(obstacles)
    if not n_o:
        return Activation(np.zeros(0, bool), np.zeros((0, 2)))
    v_A = inertial_velocity(x_hat)
    p_A = np.asarray(x_hat[:2], float)
    # all obstacles at once: positions at t, velocities, radii of the safety discs
    V = np.array([ob.velocity for ob in obstacles], float)
    P = (np.array([ob.position for ob in obstacles], float)
         + (t - np.array([ob.epoch for ob in obstacles], float))[:, None] * V)
    # R_o = (r_A + rho_o) + r_o, the whole radius carried by the obstacle (r_A + rho_o is
    # not one ego radius for all of them)
    R_o = np.array([r_A + ob.rho + ob.radius for ob in obstacles], float)
    t_c = obs.collision_time(p_A, v_A, 0.0, P, V, R_o)
    p_avoid = P + np.where(np.isfinite(t_c), t_c, 0.0)[:, None] * V
    hit = t_c <= tau
    side = np.zeros(n_o, int)
    if form == "vo_cone":
        prev = np.zeros(n_o, int) if sides is None else np.asarray(sides, int)
        for o in range(n_o):
            closing = float((P[o] - p_A) @ (v_A - V[o])) > 0.0
            if prev[o] != 0 and closing:
                side[o] = prev[o]
            elif hit[o]:
                side[o] = obs.cone_side(p_A, v_A, P[o], V[o], side_rule)
        active = side != 0
    elif form in VO_FORMS:
        active = hit
    else:
        active = np.ones(n_o, bool)
    return Activation(active, p_avoid, t_c, side)


def obstacle_terms(X_bar, obstacles, activation: Activation, form: str, Sigma_x, kappa: float,
                   t: float, Ts: float, r_A: float, n_slots: int) -> ObstacleTerms:
    """Linearise every active obstacle term about the nominal positions (:eq:`eq-obstacle-hinge`,
    :eq:`eq-obstacle-halfplane`, :eq:`eq-obstacle-chance`, :eq:`eq-vo-cone`) into ``n_slots``
    fixed slots.

    ``chance`` tightens by :math:`\\kappa\\sqrt{n_i^T(\\Sigma_{x,i} + \\Sigma_{o,i})n_i}`: the
    vessel's predicted position covariance plus the obstacle's (zero for a known obstacle).
    """
    N = X_bar.shape[0] - 1
    n_x, n_y, g = (np.zeros((n_slots, N)) for _ in range(3))
    cone = form == "vo_cone"
    a = np.zeros((3, n_slots, N)) if cone else None
    centres, margins = [None] * len(obstacles), [0.0] * len(obstacles)
    normals, sds = [None] * len(obstacles), [None] * len(obstacles)
    p_bar = X_bar[1:, :2]
    for o, ob in enumerate(obstacles):
        if not activation.active[o]:
            continue
        R_o = obs.safety_radius(ob, r_A)
        if form == "vo_point":
            n, gi = obs.penalty_terms(p_bar, activation.p_avoid[o], R_o)
            w = np.sqrt(ob.gain)
            n, gi = w * n, w * gi
        elif cone:
            centres[o] = obs.predicted_centres(ob, t, N, Ts)
            coef, g[o], normals[o] = obs.vo_cone_terms(X_bar[1:], centres[o], ob.velocity, R_o,
                                                       int(activation.side[o]))
            a[:, o] = coef.T
            continue
        else:
            centres[o] = obs.predicted_centres(ob, t, N, Ts)
            margin = None
            if form in ("chance", "halfplane"):  # the rows' predicted sd (the chance margin)
                n0 = obs.unit_normals(p_bar, centres[o])
                S = Sigma_x[1:, :2, :2] + obs.predicted_covariances(ob, t, N, Ts)
                sds[o] = obs.chance_margin(n0, S, 1.0)
                if form == "chance":
                    margin = margins[o] = kappa * sds[o]
            n, gi = obs.halfplane_terms(p_bar, centres[o], R_o, margin)
            if form == "penalty":
                w = np.sqrt(ob.gain)
                n, gi = w * n, w * gi
        n_x[o], n_y[o], g[o] = n[:, 0], n[:, 1], gi
    if cone:
        return ObstacleTerms(n_x, n_y, g, tuple(centres), tuple(margins), a[0], a[1], a[2],
                             tuple(normals))
    return ObstacleTerms(n_x, n_y, g, tuple(centres), tuple(margins), sds=tuple(sds))


def obstacle_rows(X, Sigma_x, n_o: int, activation, terms, form, tol: float,
                  imposed=True) -> ObstacleRows | None:
    """The record of the ``n_o`` obstacles' rows at stages 1..N of a plan X (N+1, 6) under the
    terms it was solved with (:class:`~pmpc_edu.mpc.result.ObstacleRows`: normal, bound,
    margin, slack, binding, predicted centre and sd; the statistics :eq:`eq-obstacle-violation`
    and :eq:`eq-obstacle-violation-stage` read it). Sigma_x (N+1, 6, 6) is the plan's state
    covariance; a row binds when the plan lies within ``tol`` of its bound (the statistics'
    ``metrics.BINDING_TOL``); ``imposed`` is False for a fallback plan (no row was imposed on
    it)."""
    N = X.shape[0] - 1
    if not n_o:
        return None
    kind = {"halfplane": "position", "chance": "position", "vo_cone": "velocity"}.get(form,
                                                                                     "none")
    has = np.zeros((n_o, N), bool)
    normal, centre = np.zeros((n_o, N, 2)), np.zeros((n_o, N, 2))
    bound, margin, slack, sigma = (np.zeros((n_o, N)) for _ in range(4))
    for o in range(n_o):
        if kind == "none" or not activation.active[o] or terms.centres[o] is None:
            continue
        centre[o] = terms.centres[o]
        if kind == "position":
            n = np.stack([terms.n_x[o], terms.n_y[o]], axis=1)
            if form == "chance":
                margin[o] = terms.margins[o]
            lhs = np.sum(n * X[1:, :2], axis=1)
            sigma[o] = terms.sds[o]  # computed with the terms, along the same normals
            has[o] = True
        else:
            n = terms.cone_normals[o]
            w = np.stack([terms.a_psi[o], terms.a_u[o], terms.a_v[o]], axis=1)
            S, lhs = Sigma_x[1:, 2:5, 2:5], np.sum(w * X[1:, 2:5], axis=1)
            sigma[o] = np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", w, S, w), 0.0))
            has[o] = np.any(n != 0.0, axis=1)  # a released stage has a zero row
        normal[o] = n
        bound[o] = terms.g[o] - margin[o]
        slack[o] = np.where(has[o], lhs - terms.g[o], 0.0)
    binding = has & (np.abs(slack) <= tol) & bool(imposed)
    return ObstacleRows(kind, has, normal, bound, margin, slack, binding, centre, sigma)


def lagrangian_factor(lin: Linearisation, lam, Q, R, P_f, d_hat, p, Ts: float, active=None):
    r"""Block-bidiagonal factor of the second-order subproblem's curvature.

    The Hessian of the NLP's Lagrangian in the stage variables :math:`z_k = (x_k, F_k)`,
    :math:`z_N = x_N`, is block tridiagonal: the tracking cost's :math:`2Q`, :math:`2R` (on the
    increments) and :math:`2P_f`, plus the curvature of the dynamics
    :math:`\nabla^2_z(\lambda_k^Tf_d)(\bar x_k, \bar F_k + \hat d)` (:func:`rk4_hessian`), which
    Gauss-Newton leaves out. Stage by stage that curvature is strongly indefinite (the heading
    couples the velocities into the positions: eigenvalues of -1e3 and 1e3 were measured 7 m off
    the path), yet on the subspace the linearised dynamics allow the Hessian is positive
    definite near a solution. So the dynamics' own rows are added as a penalty,
    :math:`T = W + 2\rho\,C^TC` with :math:`C\delta = \delta x_{k+1} - A_k\delta x_k -
    B_k\delta F_k` (zero on every feasible step, so the QP's solution does not change;
    Finsler's lemma: T is positive definite for :math:`\rho` large enough, x_0 being fixed and
    left out of the curvature and of the penalty). :math:`\rho`
    starts at the Hessian's scale and grows tenfold until the block Cholesky
    factorisation :math:`T = LL^T` succeeds (up to 1e3 times that scale; beyond it the Hessian
    is not positive definite on the feasible steps, as happens far from a solution, and the
    curvature is halved, :math:`\beta = 1/2, ..., 1/16`, before falling back to Gauss-Newton,
    :math:`\beta = 0`); then :math:`\tfrac12\delta^TT\delta =
    \sum_k\|P_kz_k + O_kz_{k+1}\|^2` with :math:`P_k = L_{kk}^T/\sqrt2`,
    :math:`O_k = L_{k+1,k}^T/\sqrt2`. The first state is fixed by the QP; its block gets an
    identity.

    Parameters
    ----------
    lin : Linearisation
    lam : (N, 6) array or None
        Multipliers of the dynamics in the sign of the Lagrangian
        :math:`f + \sum_k\lambda_k^T(f_d(x_k, F_k) - x_{k+1})`, i.e. minus the QP's dual of
        its dynamics rows; None gives the Gauss-Newton Hessian.
    Q : (6,) array
    R : (4,) array
    P_f : (10, 10) array
    d_hat : (4,) array
    p : USVParams
    Ts : float
    active : (N, 4) bool array or None
        Thrusts held at their bound by the last QP (positive box multipliers). The Hessian
        need only be positive definite on the steps that keep them there, so the penalty also
        acts on these steps (zero while the bound stays active).

    Returns
    -------
    P : (N, 10, 10) array and P_N : (6, 6) array
        Diagonal blocks.
    O : (N, 10, 10) array
        Off-diagonal blocks (the last one's columns 6: are zero: z_N has only x_N).
    beta, rho : float
        The weight of the curvature and the penalty used.
    """
    A, B = lin.A, lin.B
    N = B.shape[0]
    D, E, scale = _tracking_hessian(N, *(np.asarray(a, float).tobytes() for a in (Q, R, P_f)))
    H = None
    if lam is not None:
        H = rk4_hessian(lin.X_bar[:-1], lin.U_bar + d_hat, lam, p, Ts, lin.rk4)
        H[0, :NX, :] = H[0, :, :NX] = 0.0  # x_0 is fixed: its curvature is irrelevant
    AB = np.concatenate([A, B], axis=2)  # (N, 6, 10)
    AB[0, :, :NX] = 0.0  # x_1 = B_0 F_0 (+ const): the penalty never involves the fixed x_0
    CtC_diag = np.einsum("kai,kaj->kij", AB, AB)
    # (curvature weight, penalty) to try: the exact Hessian with a growing penalty, then the
    # curvature halved (far from a solution the Hessian need not be PD on the feasible steps),
    # at last Gauss-Newton (beta = 0, PD without a penalty)
    ladder = [(1.0, r * scale) for r in (1.0, 10.0, 100.0, 1e3)]  # rho = 0 rarely suffices
    ladder += [(beta, 100.0 * scale) for beta in (0.5, 0.25, 0.125, 0.0625)] + [(0.0, 0.0)]
    for beta, rho in ([(0.0, 0.0)] if H is None else ladder):
        Dr, Er = D.copy(), E.copy()
        if H is not None:
            Dr[:N] += beta * H
        if rho:
            Dr[:N] += 2.0 * rho * CtC_diag
            Dr[1:, np.arange(NX), np.arange(NX)] += 2.0 * rho
            Er[:, :NX, :] -= 2.0 * rho * AB
            if active is not None:
                k, j = np.nonzero(active)
                Dr[k, NX + j, NX + j] += 2.0 * rho
        L_d, L_o = _block_cholesky(Dr, Er)
        if L_d is not None:
            break
    else:  # pragma: no cover - the Gauss-Newton Hessian is PD
        raise np.linalg.LinAlgError("the Gauss-Newton Hessian is not positive definite")
    c = 1.0 / np.sqrt(2.0)
    P = c * np.swapaxes(L_d[:N], 1, 2)
    O = c * np.swapaxes(L_o, 1, 2)
    return P, c * L_d[N, :NX, :NX].T, O, beta, rho


@functools.lru_cache(maxsize=16)
def _tracking_hessian(N: int, Q: bytes, R: bytes, P_f: bytes):
    """The tracking cost's Hessian W in the stage variables (:func:`lagrangian_factor`):
    diagonal blocks D (N + 1, 10, 10; the last one's F part a placeholder identity) and
    sub-diagonal blocks E (N, 10, 10), E[k] = d2/dz_{k+1} dz_k, and its scale
    max(1, max|D|); from the weights' bytes, computed once per controller (read-only)."""
    Qd, Rd = np.frombuffer(Q), np.frombuffer(R)
    P = np.frombuffer(P_f).reshape(NX + NF, NX + NF)
    Pf = 0.5 * (P + P.T)
    nz = NX + NF
    D = np.zeros((N + 1, nz, nz))
    E = np.zeros((N, nz, nz))
    D[0, :NX, :NX] = np.eye(NX)
    D[1:N, np.arange(NX), np.arange(NX)] = 2.0 * Qd
    iu = NX + np.arange(NF)
    D[:N, iu, iu] += 2.0 * Rd
    D[:N - 1, iu, iu] += 2.0 * Rd
    E[:N - 1, iu, iu] = -2.0 * Rd
    D[N, :NX, :NX] = 2.0 * Pf[:NX, :NX]
    D[N - 1, NX:, NX:] += 2.0 * Pf[NX:, NX:]
    E[N - 1, :NX, NX:] = 2.0 * Pf[:NX, NX:]
    D[N, NX:, NX:] = np.eye(NF)  # placeholder block of the absent F_N
    D.setflags(write=False)
    E.setflags(write=False)
    return D, E, max(float(np.abs(D).max()), 1.0)


@functools.lru_cache(maxsize=16)
def _band_index(n: int, b: int):
    """Positions in LAPACK's lower band storage (``ab[i - j, j] = T[i, j]``) of the lower
    triangles of the n diagonal blocks and of the n - 1 sub-diagonal blocks (b x b each) of a
    block-tridiagonal matrix, in the order ``D[:, r, c]`` (r >= c) and ``E.reshape(-1)``
    flatten them; and the lower-triangle indices (r, c)."""
    r, c = np.tril_indices(b)
    k = np.arange(n)[:, None]
    d_rows, d_cols = np.broadcast_to(r - c, (n, r.size)), k * b + c
    a, cc = np.divmod(np.arange(b * b), b)
    k = np.arange(n - 1)[:, None]
    e_rows, e_cols = np.broadcast_to(b + a - cc, (n - 1, a.size)), k * b + cc
    return ((d_rows.ravel(), d_cols.ravel()), (e_rows.ravel(), e_cols.ravel()), (r, c))


def _block_cholesky(D, E):
    """Cholesky factor of the block-tridiagonal matrix with diagonal blocks D and sub-diagonal
    blocks E (E[k] below D[k]); (None, None) when it is not positive definite.

    The matrix is banded (lower bandwidth 2b - 1 for blocks of size b), and a banded Cholesky
    factor has no fill outside the band, so one call of LAPACK's ``dpbtrf`` on the band
    storage gives every block: :math:`L_{kk}` (lower triangular) and :math:`L_{k+1,k}`, the
    same :math:`L_{kk}L_{kk}^T = D_k - L_{k,k-1}L_{k,k-1}^T`, :math:`L_{k+1,k} =
    E_kL_{kk}^{-T}` as block by block (Golub & Van Loan, *Matrix Computations*, 4th ed.,
    §4.3.5), without a Python loop over the stages."""
    n, b = D.shape[0], D.shape[1]
    (dr, dc), (er, ec), (r, c) = _band_index(n, b)
    ab = np.zeros((2 * b, n * b))
    ab[dr, dc] = D[:, r, c].ravel()
    ab[er, ec] = E.ravel()
    L, info = _pbtrf(ab, lower=1)
    if info != 0:
        return None, None
    L_d = np.zeros_like(D)
    L_d[:, r, c] = L[dr, dc].reshape(n, r.size)
    return L_d, L[er, ec].reshape(E.shape)


def plan_cost(U, X, F_prev, reference: Reference, Q, R, P_f) -> float:
    """The NLP's tracking objective of a plan along its rollout X (:eq:`eq-stage-cost`):

    .. math:: \\sum_{k=1}^{N-1}\\|x_k - x^{ref}_k\\|_Q^2 + \\sum_{k=0}^{N-1}\\|\\Delta F_k\\|_R^2
              + \\|\\xi_N - \\xi^{ref}_N\\|_{P_f}^2

    with the heading error wrapped; ``Q`` (6,) and ``R`` (4,) are the diagonal weights.
    """
    N = U.shape[0]
    e = X[1:N] - reference.x[1:N]
    e[:, 2] = wrap_angle(e[:, 2])
    dU = np.diff(np.vstack([F_prev, U]), axis=0)
    xi_err = np.concatenate([X[N], U[N - 1]]) - reference.xi_N
    return float(np.sum(Q * e**2) + np.sum(R * dU**2) + xi_err @ P_f @ xi_err)


def constraint_penalty(X, obstacles, activation: Activation, terms: ObstacleTerms, form: str,
                       r_A: float, slack_weight: float, H_state=None, x_bound=None) -> float:
    """Exact penalties of a plan's constraint violations along its rollout X, priced as the
    subproblem prices its slacks (:eq:`eq-sqp-merit`): the obstacle penalties evaluated on the
    true distances, L1 penalties on the half-planes, on the VO-cone rows (on the true inertial
    velocity) and on the state rows."""
    J = 0.0
    p = X[1:, :2]
    for o, ob in enumerate(obstacles):
        if not activation.active[o]:
            continue
        R_o = obs.safety_radius(ob, r_A)
        if form == "vo_point":
            dist = np.linalg.norm(p - activation.p_avoid[o], axis=1)
            J += ob.gain * np.sum(np.maximum(0.0, R_o - dist) ** 2)
        elif form == "penalty":
            dist = np.linalg.norm(p - terms.centres[o], axis=1)
            J += ob.gain * np.sum(np.maximum(0.0, R_o - dist) ** 2)
        elif form == "vo_cone":
            vA = inertial_velocity(X[1:])
            m = terms.cone_normals[o]
            J += slack_weight * np.sum(np.maximum(0.0, -np.sum(m * (vA - ob.velocity), axis=1)))
        else:
            dist = np.linalg.norm(p - terms.centres[o], axis=1)
            J += slack_weight * np.sum(np.maximum(0.0, R_o + terms.margins[o] - dist))
    if H_state is not None and len(H_state):
        J += slack_weight * np.sum(np.maximum(0.0, X[1:] @ H_state.T - x_bound))
    return float(J)


def terminal_excess(U, X, reference: Reference, P_f, sqrt_alpha: float) -> float:
    """How far a plan's terminal error lies outside the terminal ellipsoid
    (:eq:`eq-terminal-set`): :math:`\\max(0, \\sqrt{e^TP_fe} - \\sqrt\\alpha)`."""
    e = np.concatenate([X[-1], U[-1]]) - reference.xi_N
    return max(0.0, float(np.sqrt(max(e @ P_f @ e, 0.0))) - sqrt_alpha)
