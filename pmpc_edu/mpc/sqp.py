r"""The SQP driver: one control step as a trust-region loop over the stages.

:meth:`SQPController.step` runs, at most ``max_iter`` times (one iteration is the real-time
iteration of the paper's per-sample solve):

1. :func:`~pmpc_edu.mpc.stages.rollout` of the nominal plan (the shifted previous plan first);
2. :func:`~pmpc_edu.mpc.stages.linearise_plan` along it;
3. :func:`~pmpc_edu.mpc.stages.propagate_uncertainty` with the ancillary gains;
4. :func:`~pmpc_edu.mpc.stages.tighten` every row by :math:`\kappa(\varepsilon)\sqrt{h^T\Sigma h}`;
5. :func:`~pmpc_edu.mpc.stages.obstacle_terms` about the nominal plan;
6. write the subproblem's parameters and solve it with the backend;
7. accept the step if it lowers the merit (:eq:`eq-sqp-merit`), grow or shrink the trust region;
   once the accepted plan is within ``tol`` of the solution (:func:`within_tol`: the last step
   below ``tol``, or a fast contraction whose a-posteriori estimate is), re-linearise about
   it and stop when its KKT residual (:eq:`eq-kkt-residual`, from the QP's multipliers) is
   below ``kkt_tol`` as well.

The subproblem can carry the convexified curvature of the dynamics at the last QP's
multipliers (:func:`~pmpc_edu.mpc.stages.lagrangian_factor`; at a sample's first QP the
previous plan's, shifted), which turns the Gauss-Newton SQP's linear contraction into a fast
local one.

A failed solve at a later iteration keeps the last accepted iterate (``"sqp_partial"``); with no
accepted iterate the step takes a fallback (:mod:`pmpc_edu.mpc.fallback`).
"""

from __future__ import annotations

import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from ..compiled import kernel_set
from ..estimation import observable_subspace
from ..metrics import BINDING_TOL
from ..obstacles import Obstacle
from ..params import NF, NX
from ..terminal import (
    reference_linearisation,
    steady_state_covariance,
    terminal_set_level,
    terminal_weight,
)
from ..validation import ScenarioWarning, as_array, check_finite, check_int, check_psd
from . import fallback, stages
from .backends import QPBackend, QPSolution, make_backend
from .formulation import Formulation
from .result import StepResult
from .subproblem import Subproblem

__all__ = ["SQPController", "StepResult", "within_tol", "CONTRACTION_MAX"]


@dataclass(frozen=True)
class StepContext:
    """What is fixed over the SQP iterations of one step."""

    x_hat: np.ndarray
    P_hat: np.ndarray
    d_hat: np.ndarray
    t: float
    reference: stages.Reference
    activation: stages.Activation
    sqrt_alpha: float


@dataclass(frozen=True)
class Linearised:
    """One linearisation and everything computed from it (steps 1-5)."""

    lin: stages.Linearisation
    unc: stages.Uncertainty
    bounds: stages.Bounds
    terms: stages.ObstacleTerms


#: Largest observed contraction q = s_k / s_{k-1} for which :func:`within_tol` uses the
#: a-posteriori estimate (a fast contraction: second-order steps near a solution give
#: 1e-3..1e-2).
CONTRACTION_MAX = 0.1


def within_tol(accepted_steps, tol: float, estimate: bool = True) -> bool:
    r"""Whether the accepted plan is within ``tol`` [N] of the solution, judged from the
    accepted steps ``(length, held by the trust region)`` of this sample (:eq:`eq-sqp-stop`);
    ``estimate=False`` (the Gauss-Newton SQP, whose convergence is only linear) keeps the
    plain step test.

    Yes if the last step is shorter than ``tol``; or if the last two steps were free (not held
    by the trust region), contract fast, :math:`q = s_k/s_{k-1} \le` :data:`CONTRACTION_MAX`,
    and the a-posteriori estimate of a contraction,
    :math:`\|F_k - F^\star\| \le \tfrac{q}{1-q}\,s_k`, is below ``tol``. The estimate assumes
    the contraction goes on (it does near a solution, where the second-order SQP converges
    fast); the KKT residual is tested as well before a step says "converged".
    """
    if not accepted_steps:
        return False
    s, held = accepted_steps[-1]
    if s < tol:
        return True
    if not estimate or len(accepted_steps) < 2 or held:
        return False
    s_prev, held_prev = accepted_steps[-2]
    if held_prev or s_prev <= 0:
        return False
    q = s / s_prev
    return q <= CONTRACTION_MAX and q / (1.0 - q) * s < tol


@dataclass(frozen=True)
class Iterate:
    """An accepted SQP iterate and the linearisation it was computed about."""

    U: np.ndarray
    dU: np.ndarray
    X: np.ndarray
    at: Linearised
    value: float
    duals: dict | None = None


class _Clock:
    """Wall time per part of a step."""

    def __init__(self):
        self.parts = dict.fromkeys(("linearise", "covariance", "parameters", "solve_wall"), 0.0)

    @contextmanager
    def __call__(self, part: str):
        tic = time.perf_counter()
        yield
        self.parts[part] += time.perf_counter() - tic


class SQPController:
    """SQP-MPC over one compiled cvxpy problem.

    Parameters
    ----------
    scenario : pmpc_edu.scenarios.Scenario
        Vehicle, noise, MPC settings, reference, obstacles and state constraints.
    formulation : Formulation or None
        What to solve (default :meth:`Formulation.paper`); its ``eps`` defaults to the
        scenario's.
    max_iter : int or None
        SQP iterations per step (default: ``scenario.mpc.max_iter``).
    max_obstacles : int or None
        Number of obstacle slots (default: the scenario's obstacles).
    backend : str or QPBackend
        ``"clarabel"`` (persistent solver, the default), ``"cvxpy"`` (``problem.solve``), or a
        backend instance (used as it is; ``solver_options`` then do not apply).
    solver_options : dict or None
        Solver settings (e.g. ``{"max_iter": 50}``); the formulation's own needs
        (:meth:`Formulation.solver_settings`) are added where the user did not set them.
    kkt_tol : float or None
        Stationarity test of ``"converged"``: the KKT residual (:eq:`eq-kkt-residual`) at the
        accepted iterate, relative to the largest term of its sums
        (:meth:`~pmpc_edu.mpc.subproblem.Subproblem.kkt_residual`), must not exceed it (as
        well as the plan being within the scenario's ``tol``, :func:`within_tol`). None:
        1e-6, or 1e-3 with the
        terminal set (the solver returns the soft cone's multiplier such that the QP's own
        Lagrangian is stationary only to about 5e-5 relative, measured).
    second_order : bool
        Give the subproblem the Hessian of the Lagrangian in the thrusts, the curvature of the
        dynamics at the last QP's multipliers included
        (:func:`~pmpc_edu.mpc.stages.lagrangian_factor`; a sample's first QP uses the
        previous plan's multipliers shifted by one stage, Gauss-Newton when there are none):
        fast local convergence when the SQP iterates to convergence. Default False
        (Gauss-Newton throughout; a real-time iteration gains
        nothing from it, and its subproblem stays the smaller one).
    kernels : {"numpy", "numba"}
        Implementation of the rollout, the linearisation and the covariance stage
        (:func:`pmpc_edu.compiled.kernel_set`): numpy's (default), or the same formulas
        compiled by numba (the ``fast`` extra), a few times faster outside the QP.

    Notes
    -----
    The stages of :meth:`step` and the subproblem parameters they write:

    ============================  ==========================================================
    stage                         writes
    ============================  ==========================================================
    ``preview_reference``         the cost's ``q_x``, ``p_term``, ``J_bar`` (and ``xi_err``)
    (estimate)                    ``x0_dev``, the cost's ``r_du``
    ``linearise_plan``            ``A_k``, ``B_k``, ``c``; every parameter above is
                                  re-expressed about the new nominal
    ``propagate_uncertainty`` +
    ``tighten``                   ``u_hi``, ``u_lo`` (with the trust region), ``x_rows``
    ``obstacle_terms``            ``n_x``, ``n_y``, ``g``
    trust region                  ``u_hi``, ``u_lo``: the tighter of box and trust region
                                  (every iteration)
    terminal level                ``sqrt_alpha`` (with a terminal set)
    ============================  ==========================================================
    """

    def __init__(self, scenario, formulation: Formulation | None = None, *,
                 max_iter: int | None = None, max_obstacles: int | None = None,
                 backend: str | QPBackend = "clarabel", solver_options: dict | None = None,
                 kkt_tol: float | None = None, second_order: bool = False,
                 kernels: str = "numpy"):
        formulation = Formulation.paper() if formulation is None else formulation
        if not isinstance(formulation, Formulation):
            raise ValueError(f"formulation must be a Formulation, got {formulation!r}")
        from ..scenarios import Scenario

        if not isinstance(scenario, Scenario):
            raise ValueError(f"scenario must be a Scenario (pmpc_edu.scenarios.load(name)), "
                             f"got {scenario!r}")
        self.scenario = scenario
        self.formulation = f = formulation.resolve(scenario)
        cfg = scenario.mpc
        self.max_iter = check_int("max_iter", cfg.max_iter if max_iter is None else max_iter, 1)
        if kkt_tol is None:  # the soft terminal cone's multiplier is only as accurate as 1e-4
            kkt_tol = 1e-3 if formulation.terminal_set else 1e-6
        if not (isinstance(kkt_tol, int | float) and np.isfinite(kkt_tol) and kkt_tol > 0):
            raise ValueError(f"kkt_tol must be a finite number > 0 or None, got {kkt_tol!r}")
        self.kkt_tol = float(kkt_tol)
        if not isinstance(second_order, bool):
            raise ValueError(f"second_order must be True or False, got {second_order!r}")
        self.obstacles = tuple(scenario.obstacles)
        n_obs = len(self.obstacles) if max_obstacles is None else check_int(
            "max_obstacles", max_obstacles, 0)
        if n_obs < len(self.obstacles):
            raise ValueError(
                f"max_obstacles must be >= the scenario's {len(self.obstacles)} obstacles"
            )
        if solver_options is not None and not isinstance(solver_options, dict):
            raise ValueError(f"solver_options must be a dict or None, got {solver_options!r}")
        self.solver_options = {**f.solver_settings(), **(solver_options or {})}
        self.N, self.Ts, self.p = cfg.N, cfg.Ts, scenario.usv
        self.Q_xi = np.diag(np.concatenate([cfg.Q, np.zeros(NF)]))
        self.R = np.diag(cfg.R)
        A_aug, B_aug, Bd_aug = reference_linearisation(scenario)
        self.P_f, self.K_lqg = terminal_weight(A_aug, B_aug, self.Q_xi, self.R, cfg.terminal_eps)
        if not f.terminal_cost:
            self.P_f = np.zeros_like(self.P_f)
        rows = tuple(scenario.state_constraints)
        self.H_state = np.array([r.h for r in rows]) if rows else None
        self.b_state = np.array([r.upper for r in rows]) if rows else np.zeros(0)
        self.sub = Subproblem.build(
            self.N, cfg.Q, cfg.R, self.P_f, H_state=self.H_state, n_obs=n_obs,
            obstacle_form=f.obstacles, input_bounds=f.input_bounds, terminal_set=f.terminal_set,
            second_order=second_order,
        )
        self.sub.want_duals = self.max_iter > 1  # the KKT test and the curvature use them
        if f.terminal_set:
            self.Sigma_bar = steady_state_covariance(A_aug, B_aug, self.K_lqg, Bd_aug,
                                                     scenario.noise.W_d)
            alpha = self.terminal_level(np.asarray(scenario.noise.d_mean, float))
            if not (np.isfinite(alpha) and alpha > 0):
                raise ValueError(
                    f"terminal_set: the terminal-set level is {alpha!r} (must be finite and "
                    "> 0); with terminal_eps = 0 P_f is singular — use terminal_eps > 0"
                )
        # the joint filter's noise, for a (10, 10) P_hat (choice-consistent-covariance)
        U_d = observable_subspace(self.p)
        est = scenario.estimator
        self._filter_noise = {"R_v": np.asarray(scenario.noise.R_v, float),
                              "Q_d": est.q_d * U_d @ U_d.T, "q_floor": est.q_floor}
        self.backend = make_backend(backend, self.solver_options)
        self.kernels = kernel_set(kernels)
        self._fixed = None  # (formulation, uncertainty, bounds) without covariance terms
        self.reset()

    # ------------------------------------------------------------------ names
    @property
    def tightening(self):
        """The formulation's chance-constraint tightening."""
        return self.formulation.tightening

    @property
    def eps(self) -> float:
        """The formulation's violation probability."""
        return self.formulation.eps

    @property
    def obstacle_form(self) -> str:
        """The formulation's obstacle term."""
        return self.formulation.obstacles

    @property
    def terminal_set(self) -> bool:
        """Whether the subproblem has the terminal set."""
        return self.formulation.terminal_set

    @property
    def mode(self) -> str:
        """``"probabilistic"`` or ``"traditional"`` (:attr:`Formulation.kind`)."""
        return self.formulation.kind

    def set_formulation(self, formulation: Formulation) -> None:
        """Swap to another formulation of the same structure (obstacle form, terminal set,
        input bounds, covariance terms): only parameter values change, the compiled problem
        stays (e.g. another tightening or eps)."""
        if not isinstance(formulation, Formulation):
            raise ValueError(f"formulation must be a Formulation, got {formulation!r}")
        new = formulation.resolve(self.scenario)
        fixed = ("obstacles", "terminal_set", "terminal_cost", "input_bounds", "covariance")
        changed = [k for k in fixed if getattr(new, k) != getattr(self.formulation, k)]
        if changed:
            raise ValueError(f"formulation changes the subproblem's structure ({changed}); "
                             "build a new controller for it")
        self.formulation = new

    def terminal_level(self, d_hat) -> float:
        """alpha of the terminal set for the thrust F_ss = -d_hat (:eq:`eq-terminal-set`)."""
        kappa = self.tightening.kappa(self.eps)
        return terminal_set_level(self.P_f, self.K_lqg, self.scenario.mpc.F_max,
                                  -np.asarray(d_hat, float), self.Sigma_bar, kappa)

    def reset(self, F_prev=None, plan=None, duals=None) -> None:
        """Set the warm start: the previous thrust (default the scenario's F0), the previous
        plan (N, 4) (default none: the first nominal holds F_prev) and, for the second-order
        subproblem, that plan's QP multipliers (``duals_prev``: a dict with ``dynamics``
        (N, 6) and optionally ``box_hi``/``box_lo`` (N, 4), as ``Subproblem.duals`` gives
        them; default none: the sample's first QP is Gauss-Newton)."""
        F0 = self.scenario.F0 if F_prev is None else F_prev
        self.F_prev = as_array("F_prev", F0, (NF,)).copy()
        self.U_prev = None if plan is None else as_array("plan", plan, (self.N, NF)).copy()
        if duals is not None:
            if not isinstance(duals, dict) or "dynamics" not in duals:
                raise ValueError(f"duals must be None or a dict with 'dynamics', got {duals!r}")
            if ("box_hi" in duals) != ("box_lo" in duals):
                raise ValueError("duals: give both 'box_hi' and 'box_lo' or neither")
            shapes = {"dynamics": (self.N, NX), "box_hi": (self.N, NF), "box_lo": (self.N, NF)}
            duals = {k: as_array(f"duals[{k!r}]", duals[k], shape).copy()
                     for k, shape in shapes.items() if k in duals}
        self.duals_prev = duals
        self._n_fallback = 0
        self._t_last = None
        self._encounters = {}  # obstacle name -> side of an armed VO-cone encounter

    def set_obstacles(self, obstacles) -> None:
        """Replace the obstacles the controller avoids (e.g. a tracker's estimates at this
        step) without recompiling: at most ``sub.n_obs`` of them fill the fixed slots. An
        armed encounter stays armed on its side for an obstacle of the same name."""
        obstacles = tuple(obstacles)
        if not all(isinstance(o, Obstacle) for o in obstacles):
            raise ValueError("obstacles must be a sequence of Obstacle")
        if len(obstacles) > self.sub.n_obs:
            raise ValueError(f"obstacles: at most {self.sub.n_obs} (the compiled slots, "
                             f"max_obstacles), got {len(obstacles)}")
        self.obstacles = obstacles

    def _sides(self) -> np.ndarray:
        """Sides of the armed VO-cone encounters, per current obstacle (0: not armed)."""
        enc = getattr(self, "_encounters", {})
        return np.array([enc.get(ob.name, 0) for ob in self.obstacles], int)

    # ------------------------------------------------------------------ the step
    def step(self, x_hat, P_hat=None, d_hat=None, t: float = 0.0) -> StepResult:
        """One control step from the estimate (x_hat, P_hat, d_hat) at time t.

        The SQP is globalised by a trust region on the thrust plan: the first QP step is
        always taken; later steps are accepted only if they lower the merit, the trust region
        doubling after a full accepted step and halving after a rejection.

        Parameters
        ----------
        x_hat : (6,) array
            Mean state (EKF estimate; the raw measurement for the traditional controller).
        P_hat : (6, 6) array or None
            Its covariance (needed with covariance terms; ignored otherwise).
        d_hat : (4,) array or None
            Disturbance-mean estimate (needed with the observer; forced to 0 otherwise).
        t : float
            Time [s] (for the reference preview and the obstacles' predicted positions).
        """
        t0, clock = time.perf_counter(), _Clock()
        ctx = self._context(x_hat, P_hat, d_hat, t)
        cfg = self.scenario.mpc
        U_bar = (np.tile(self.F_prev, (self.N, 1)) if self.U_prev is None
                 else fallback.shifted_plan(self.U_prev))
        best, merit_best, trust = None, np.inf, cfg.trust_region
        solve_time, status, out, steps, it = 0.0, "max_iter", None, [], 0
        accepted_steps = []  # (length, held by the trust region) of each accepted step
        kkt, at, X_bar = float("nan"), None, None
        while True:
            if at is None and it >= self.max_iter:
                break  # no further iteration, and no stationarity test (status max_iter)
            if at is None:  # a new nominal: linearise about it (its rollout may be known)
                at = self._linearise(ctx, U_bar, clock, X_bar)
                if best is not None:
                    if best.duals is not None and within_tol(accepted_steps, cfg.tol,
                                                             self.sub.second_order):
                        # the nominal is the accepted iterate: is it a KKT point?
                        r, scale = self.sub.kkt_residual(best.duals)
                        kkt = r / scale
                        if kkt <= self.kkt_tol:
                            status = "converged"
                            break
                    # margins and obstacle terms moved with the nominal: like with like
                    if self._merit_moves(ctx):
                        merit_best = self._merit(best.U, best.X, ctx, at)
                if self.sub.second_order:  # only for a QP that will be solved
                    if best is not None:
                        duals = best.duals
                    else:  # a sample's first QP: the previous plan's multipliers, shifted
                        duals = (fallback.shifted_duals(self.duals_prev)
                                 if self.U_prev is not None else None)
                    self._write_curvature(ctx, at, duals, clock)
            if it >= self.max_iter:
                break
            it += 1  # QP solves
            centre = self._centre(U_bar, at)
            self.sub.write_trust_region(centre, trust)
            with clock("solve_wall"):
                out = self.backend.solve(self.sub)
            solve_time += out.solve_time
            if not out.ok:
                status = "sqp_partial" if best is not None else None
                break
            step = float(np.max(np.abs(out.U - U_bar)))
            steps.append(step)
            X_new = stages.rollout(ctx.x_hat, out.U, ctx.d_hat, self.p, self.Ts, self.kernels)
            # the first step is always taken: its merit is needed only if another follows
            last = best is None and it >= self.max_iter
            merit = np.nan if last else self._merit(out.U, X_new, ctx, at)
            accepted = best is None or merit <= merit_best + 1e-12 * abs(merit_best)
            if accepted:
                best = Iterate(out.U, out.dU, X_new, at, out.value, out.duals)
                merit_best, U_bar, X_bar, at = merit, out.U, X_new, None
                held = max(step, float(np.max(np.abs(out.U - centre)))) >= 0.99 * trust
                accepted_steps.append((step, held))  # held: the trust region bounds it
                if step >= 0.99 * trust:
                    trust = min(2.0 * trust, 8.0 * cfg.trust_region)
                if step < cfg.tol and out.duals is None and self.sub.want_duals:
                    status = "converged"  # a backend without multipliers: the step test only
                    break
            else:  # rejected: shrink the trust region, re-solve about the same nominal
                trust = 0.5 * min(trust, step)
                if trust < cfg.tol:
                    status = "stalled"  # the trust region collapsed after rejections
                    break
        if best is None:
            return self._fallback(ctx, out, it, solve_time, t0, clock)
        self._n_fallback = 0
        if best.at.bounds.infeasible:
            status = "tightening_infeasible"
        return self._result(ctx, best.U, best.dU, best.X, best.at, status, out, it, solve_time,
                            t0, clock, cost=best.value, step_norms=steps, kkt=kkt,
                            duals=best.duals)

    # ------------------------------------------------------------------ pieces of the step
    def _warn_time_backwards(self, t) -> None:
        """A :class:`~pmpc_edu.ScenarioWarning` when ``step`` is called with t before the
        previous call's (the warm start and the obstacles' predictions assume time moves on)."""
        t, last = check_finite("t", t), getattr(self, "_t_last", None)
        if last is not None and t < last:
            warnings.warn(f"t: step called with t = {t:g} s after t = {last:g} s (time going "
                          "backwards; call reset() to start a new run)", ScenarioWarning,
                          stacklevel=4)
        self._t_last = t

    def _context(self, x_hat, P_hat, d_hat, t) -> StepContext:
        """Check the estimate, preview the reference, run the VO test, write the step's
        parameters."""
        f = self.formulation
        x_hat = as_array("x_hat", x_hat, (NX,))
        self._warn_time_backwards(t)
        if f.covariance and P_hat is None:
            raise ValueError("this formulation needs P_hat (6, 6), or (10, 10) for a joint "
                             "state and disturbance estimate (pass zeros for a known state)")
        if f.disturbance_observer and d_hat is None:
            raise ValueError("this formulation needs d_hat (4,) (pass zeros for no disturbance)")
        P_hat = check_psd("P_hat", P_hat) if f.covariance else np.zeros((NX, NX))
        if P_hat.shape[0] not in (NX, NX + NF):
            raise ValueError("P_hat must be (6, 6) (state) or (10, 10) (joint state and "
                             f"disturbance, from JointEKF.P_joint), got {P_hat.shape}")
        d_hat = as_array("d_hat", d_hat, (NF,)) if f.disturbance_observer else np.zeros(NF)
        reference = stages.preview_reference(self.scenario, t, x_hat[2], d_hat)
        activation = stages.activate_obstacles(x_hat, self.obstacles, self.p.r_A, t,
                                               f.obstacles, tau=self.scenario.mpc.vo_horizon,
                                               sides=self._sides(), side_rule=f.vo_side)
        self._encounters = {ob.name: int(s) for ob, s in zip(self.obstacles, activation.side,
                                                               strict=True) if s}
        with self.sub.deferred():
            self.sub.write_initial(x_hat, self.F_prev)
            self.sub.write_reference(reference)
        sqrt_alpha = 0.0
        if f.terminal_set:
            sqrt_alpha = float(np.sqrt(self.terminal_level(d_hat)))
            self.sub.write_terminal_level(sqrt_alpha)
        return StepContext(x_hat, P_hat, d_hat, float(t), reference, activation, sqrt_alpha)

    def _write_curvature(self, ctx: StepContext, at: Linearised, duals, clock: _Clock) -> None:
        """The second-order subproblem's curvature about ``at`` at the multipliers ``duals`` (of
        the QP whose solution the nominal is; none: Gauss-Newton)."""
        cfg = self.scenario.mpc
        with clock("linearise"):
            lam = None if duals is None else -duals["dynamics"]
            active = None
            if duals is not None and "box_hi" in duals and "box_lo" in duals:
                mu = duals["box_hi"] + duals["box_lo"]
                active = mu > 1e-6 * max(1.0, float(np.abs(mu).max()))
            self.sub.write_hessian(stages.lagrangian_factor(
                at.lin, lam, cfg.Q, cfg.R, self.P_f, ctx.d_hat, self.p, self.Ts, active))

    def _linearise(self, ctx: StepContext, U_bar, clock: _Clock, X_bar=None) -> Linearised:
        """Steps 1-5 about the nominal U_bar (X_bar: its rollout, when known), and their
        parameter writes."""
        f = self.formulation
        with clock("linearise"):
            if X_bar is None:
                X_bar = stages.rollout(ctx.x_hat, U_bar, ctx.d_hat, self.p, self.Ts,
                                       self.kernels)
            lin = stages.linearise_plan(X_bar, U_bar, ctx.d_hat, self.p, self.Ts,
                                        stages=self.sub.second_order,  # for the curvature
                                        kernels=self.kernels)
        with clock("covariance"):
            if f.covariance:
                unc = stages.propagate_uncertainty(lin, ctx.P_hat, self.Q_xi, self.R, self.P_f,
                                                   self.scenario.noise.W_d, **self._filter_noise,
                                                   kernels=self.kernels)
                bounds = self._tighten(unc)
            else:
                unc, bounds = self._fixed_bounds()
        with clock("parameters"):
            kappa = f.tightening.kappa(f.eps) if f.obstacles == "chance" else 0.0
            terms = stages.obstacle_terms(X_bar, self.obstacles, ctx.activation, f.obstacles,
                                          unc.Sigma_x, kappa, ctx.t, self.Ts, self.p.r_A,
                                          self.sub.n_obs)
            with self.sub.deferred():
                self.sub.write_dynamics(lin)
                self.sub.write_bounds(bounds)
                self.sub.write_obstacles(terms)
        return Linearised(lin, unc, bounds, terms)

    def _tighten(self, unc: stages.Uncertainty) -> stages.Bounds:
        """The formulation's tightened bounds for the uncertainty ``unc`` (step 4)."""
        f = self.formulation
        return stages.tighten(unc, f.tightening, f.eps, self.scenario.mpc.F_max, self.H_state,
                              self.b_state, f.input_bounds, joint=f.joint,
                              thrust_margin=f.thrust_margin, W_d=self.scenario.noise.W_d)

    def _fixed_bounds(self) -> tuple[stages.Uncertainty, stages.Bounds]:
        """Without covariance terms the uncertainty is zero and the bounds do not depend on
        the nominal: computed once per formulation (read-only arrays, shared by the steps)."""
        if self._fixed is None or self._fixed[0] is not self.formulation:
            unc = stages.no_uncertainty(self.N)
            bounds = self._tighten(unc)
            for value in (*vars(unc).values(), *vars(bounds).values()):
                if isinstance(value, np.ndarray):
                    value.setflags(write=False)
            self._fixed = (self.formulation, unc, bounds)
        return self._fixed[1], self._fixed[2]

    def _centre(self, U_bar, at: Linearised) -> np.ndarray:
        """Trust-region centre: the nominal projected into the tightened box, so a margin that
        grew since the nominal was planned cannot make the QP infeasible."""
        if not self.formulation.input_bounds:
            return U_bar
        return fallback.clip_to_box(U_bar, at.bounds.u_bound)

    def _merit_moves(self, ctx: StepContext) -> bool:
        """Whether a plan's merit depends on the nominal it is judged about: through the
        terms of an active obstacle, or the state rows' margins when the covariance (and so
        the margins) moves with the nominal."""
        return bool(np.any(ctx.activation.active)) or (
            self.H_state is not None and self.formulation.covariance)

    def _merit(self, U, X, ctx: StepContext, at: Linearised) -> float:
        """True cost of a plan along its nonlinear rollout X (:eq:`eq-sqp-merit`): the NLP
        objective, the obstacle penalty evaluated exactly and exact penalties on the rows."""
        cfg, sub = self.scenario.mpc, self.sub
        J = stages.plan_cost(U, X, self.F_prev, ctx.reference, cfg.Q, cfg.R, self.P_f)
        J += stages.constraint_penalty(X, self.obstacles, ctx.activation, at.terms,
                                       self.formulation.obstacles, self.p.r_A, sub.slack_weight,
                                       self.H_state, at.bounds.x_bound)
        if self.formulation.terminal_set:  # the soft terminal cone, priced as the QP prices it
            J += sub.terminal_slack_weight * stages.terminal_excess(U, X, ctx.reference,
                                                                    self.P_f, ctx.sqrt_alpha)
        return float(J)

    def _fallback(self, ctx: StepContext, out: QPSolution | None, it, solve_time, t0,
                  clock) -> StepResult:
        """The documented fallback chain of :mod:`pmpc_edu.mpc.fallback`; the next step's
        nominal starts from this plan."""
        self._n_fallback += 1
        if self.U_prev is not None and self._n_fallback < self.N:
            U, kind = fallback.shifted_plan(self.U_prev), "fallback_shifted"
        else:
            U, kind = fallback.lq_law(ctx.x_hat, self.F_prev, ctx.reference, self.K_lqg,
                                      self.N), "fallback_lqr"
            # a constant, not an SQP plan: the next fallback re-evaluates the law rather than
            # shifting this plan (which would freeze the thrust)
            self._n_fallback = max(self._n_fallback, self.N)
        at = self._linearise(ctx, U, clock)
        if self.formulation.input_bounds:
            U = fallback.clip_to_box(U, at.bounds.u_bound)
        X = stages.rollout(ctx.x_hat, U, ctx.d_hat, self.p, self.Ts, self.kernels)  # kept
        dU = np.diff(np.vstack([self.F_prev, U]), axis=0)
        return self._result(ctx, U, dU, X, at, kind, out, it, solve_time, t0, clock,
                            is_fallback=True)

    def _result(self, ctx, U, dU, X, at: Linearised, status, out, it, solve_time, t0, clock,
                *, cost=float("nan"), step_norms=(), is_fallback=False,
                kkt=float("nan"), duals=None) -> StepResult:
        """The one place a StepResult is built; stores the plan (and its QP multipliers) as
        the next warm start."""
        self.F_prev = U[0].copy()
        self.U_prev = U
        self.duals_prev = duals
        slack = 0.0
        if self.formulation.terminal_set and not is_fallback:
            slack = stages.terminal_excess(U, X, ctx.reference, self.P_f, ctx.sqrt_alpha)
        unc, bounds = at.unc, at.bounds  # copies: without covariance they are shared
        return StepResult(
            F=U[0].copy(), X=X, U=U, dU=dU, Sigma_x=unc.Sigma_x.copy(),
            Sigma_u=unc.Sigma_u.copy(), margins_u=bounds.margins_u.copy(),
            margins_x=bounds.margins_x.copy(), status=status,
            solver_status="" if out is None else out.status, iterations=it,
            solve_time=solve_time, wall_time=time.perf_counter() - t0, fallback=is_fallback,
            cost=cost, cov_cost=float(at.unc.J_v), obstacle_active=ctx.activation.active,
            step_norms=list(step_norms), timings=dict(clock.parts),
            clarabel_status=None if out is None else out.solver_status,
            terminal_slack=slack, tightening_infeasible=bool(at.bounds.infeasible),
            kkt_residual=kkt, obstacle_rows=stages.obstacle_rows(
                X, at.unc.Sigma_x, len(self.obstacles), ctx.activation, at.terms,
                self.formulation.obstacles, BINDING_TOL, imposed=not is_fallback),
        )
