r"""The probabilistic SQP-MPC of the paper and its "traditional NMPC" baseline (SPEC §2, §3, §9).

One control step (DESIGN.md "Data flow"):

1. roll the nonlinear RK4 model along the nominal plan (the shifted previous plan at the first
   SQP iteration) -> :math:`\bar X, \bar U`;
2. linearise the RK4 map exactly along it (SPEC D4) -> :math:`A_k, B_k, c_k`;
3. propagate the covariance of the dF-augmented state with the ancillary Riccati gains
   (SPEC D6, paper Eq. (31) reconstructed) -> :math:`\Sigma^\xi_k, \Sigma^u_k`;
4. tighten every constraint row by :math:`\kappa(\varepsilon)\sqrt{h^T\Sigma h}` (Cantelli by
   default, paper Eqs. (16)-(21));
5. linearise the obstacle terms about :math:`\bar X` (SPEC D11);
6. write the parameters of the compiled cvxpy problem and solve it with Clarabel;
7. stop when :math:`\max|U - \bar U| <` ``tol`` or after ``max_iter`` iterations.

The traditional NMPC (``mode="traditional"``, SPEC §8, D10) is the same controller with no
disturbance estimate, no covariance terms, no tightening and no input bounds.

Solver outcomes are data. A failed or inaccurate solve at SQP iteration i > 0 keeps the last
successful iterate (status ``"sqp_partial"``); at the first iteration the controller falls back
to the shifted previous plan, or to the LQ law when there is none, clipped to the stage-0
tightened box (unclipped for the traditional controller). Either way ``fallback=True`` and the
status says why.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from . import obstacles as obs
from .covariance import (
    _propagate,
    _riccati,
    covariance_cost,
    disturbance_input_aug,
    initial_covariance,
    thrust_covariance,
)
from .discretize import augment, rk4_linearise, rk4_step
from .params import NF, NX
from .reference import wrap_angle
from .subproblem import OBSTACLE_FORMS, Subproblem
from .terminal import steady_state_covariance, terminal_set_level, terminal_weight
from .tightening import Cantelli, NoTightening, Tightening
from .validation import as_array, check_eps, check_psd

__all__ = ["ProbabilisticNMPC", "StepResult", "MODES"]


def _count(name: str, value, minimum: int = 1) -> int:
    """An integer >= minimum (no silent truncation of 2.7 to 2)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)

MODES = ("probabilistic", "traditional")
_OK = {"optimal"}


@dataclass
class StepResult:
    """Outcome of one control step (SPEC D16 names; times in seconds).

    Attributes
    ----------
    F : (4,) array
        Thrust to apply now.
    X : (N+1, 6) array
        Planned mean states: the nonlinear RK4 rollout of the accepted plan U with d_hat held
        (equal to the subproblem's linear prediction once the SQP has converged).
    U : (N, 4) array
        Planned thrusts. ``dU`` (N, 4): planned increments.
    Sigma_x : (N+1, 6, 6) array
        Predicted state covariances (zeros for the traditional controller).
    Sigma_u : (N, 4, 4) array
        Predicted thrust covariances (SPEC D6).
    margins_u : (N, 4) array
        Tightening of the thrust box per stage, kappa sqrt(Sigma_u_jj).
    margins_x : (N, n_s) array
        Tightening of the state rows at stages 1..N.
    status : str
        ``"converged"`` (last step accepted and below ``tol``), ``"max_iter"``, ``"stalled"``
        (the trust region collapsed after rejected steps), ``"sqp_partial"`` (a later
        iteration failed; the last accepted iterate is used) or ``"fallback_shifted"`` /
        ``"fallback_lqr"``.
    solver_status : str
        Status of the last solve, in cvxpy's names (``optimal``, ``optimal_inaccurate``,
        ``infeasible``, ``user_limit``, ...), or ``"SolverError: ..."``.
    clarabel_status : str or None
        Clarabel's own status string of the last solve (``Solved``, ``AlmostSolved``,
        ``MaxIterations``, ...) on the fast path; None on the cvxpy path, which hides it.
    terminal_slack : float
        With ``terminal_set``: how far the accepted plan's terminal error lies outside the
        terminal ellipsoid, in the norm sqrt(e'P_f e) (0 inside). The set is soft, so check it.
    iterations : int
        SQP iterations attempted.
    solve_time : float
        Sum of the solver's own times over the iterations [s].
    wall_time : float
        Wall time of the whole step [s].
    fallback : bool
        True when the thrust comes from a fallback (``fallback_*``); ``sqp_partial`` uses the
        last accepted SQP iterate and is not a fallback (its status says what happened).
    cost : float
        Optimal value of the subproblem whose solution was accepted last (up to the constant
        reference terms).
    cov_cost : float
        J_v = sum tr(Q Sigma) + tr(R K Sigma K') + tr(P_f Sigma_N), a constant of the subproblem.
    obstacle_active : (n_o,) bool array
        Which obstacles the VO test activated (``penalty``) or were constrained.
    step_norms : list of float
        max |U - U_bar| per SQP iteration.
    timings : dict
        Wall time [s] of the step's parts, summed over its iterations: ``linearise`` (rollout
        and RK4 Jacobians), ``covariance`` (gains, Sigma, margins), ``parameters`` (writing the
        Parameters, obstacle terms), ``solve_wall`` (the whole ``problem.solve``: cvxpy plus
        Clarabel; Clarabel's own share is ``solve_time``).
    """

    F: np.ndarray
    X: np.ndarray
    U: np.ndarray
    dU: np.ndarray
    Sigma_x: np.ndarray
    Sigma_u: np.ndarray
    margins_u: np.ndarray
    margins_x: np.ndarray
    status: str
    solver_status: str
    iterations: int
    solve_time: float
    wall_time: float
    fallback: bool
    cost: float = float("nan")
    cov_cost: float = 0.0
    obstacle_active: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    step_norms: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    clarabel_status: str | None = None
    terminal_slack: float = 0.0


class ProbabilisticNMPC:
    """SQP-MPC over one compiled cvxpy problem, solved by Clarabel.

    Parameters
    ----------
    scenario : pmpc_edu.scenarios.Scenario
        Vehicle, noise, MPC settings, reference, obstacles and state constraints.
    tightening : Tightening
        Chance-constraint formulation (default :class:`Cantelli`, the paper's); swapping it,
        or ``eps``, only changes parameter values.
    mode : {"probabilistic", "traditional"}
    obstacles : {"penalty", "halfplane", "chance"}
        Obstacle formulation (SPEC D11).
    eps : float or None
        Violation probability (default: ``scenario.mpc.eps``).
    max_obstacles : int or None
        Number of obstacle slots (default: the scenario's obstacles, at least 1 if it has any).
    max_iter : int or None
        SQP iterations per step (default: ``scenario.mpc.max_iter``).
    solver_options : dict or None
        Clarabel settings (e.g. ``{"max_iter": 50}``).
    fast : bool
        Drive one persistent Clarabel solver through cvxpy's compiled parameter-to-data map
        (:class:`~pmpc_edu.fastpath.ClarabelFastPath`) instead of ``problem.solve``; the cvxpy
        problem stays the single source of truth and both give the same solution
        (``tests/test_fastpath.py``). ``fast=False`` is the plain cvxpy path.
    """

    def __init__(
        self,
        scenario,
        tightening: Tightening | None = None,
        *,
        mode: str = "probabilistic",
        obstacles: str = "penalty",
        eps: float | None = None,
        max_obstacles: int | None = None,
        max_iter: int | None = None,
        solver_options: dict | None = None,
        fast: bool = True,
        terminal_set: bool = False,
    ):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if obstacles not in OBSTACLE_FORMS:
            raise ValueError(f"obstacles must be one of {OBSTACLE_FORMS}, got {obstacles!r}")
        self.scenario = scenario
        self.mode = mode
        self.probabilistic = mode == "probabilistic"
        if tightening is None:
            tightening = Cantelli() if self.probabilistic else NoTightening()
        if not isinstance(tightening, Tightening):
            raise ValueError(f"tightening must be a Tightening instance, got {tightening!r}")
        if not self.probabilistic and tightening.kappa(0.5) != 0.0:
            raise ValueError("the traditional controller has no tightening (SPEC D10); "
                             f"got tightening={tightening.name!r}")
        self.tightening = tightening
        self.eps = check_eps("eps", scenario.mpc.eps if eps is None else eps)
        self.max_iter = _count("max_iter", scenario.mpc.max_iter if max_iter is None else max_iter)
        for name, flag in (("fast", fast), ("terminal_set", terminal_set)):
            if not isinstance(flag, (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {flag!r}")
        self.obstacle_form = obstacles
        self.obstacles = tuple(scenario.obstacles)
        n_obs = len(self.obstacles) if max_obstacles is None else _count(
            "max_obstacles", max_obstacles, minimum=0)
        if n_obs < len(self.obstacles):
            raise ValueError(
                f"max_obstacles must be >= the scenario's {len(self.obstacles)} obstacles"
            )
        self.solver_options = dict(solver_options or {})
        if terminal_set:
            # The terminal cone is degenerate at its solution: with Clarabel's default 1e-8
            # tolerances the primal residual grows again once the gap is tiny and the solve
            # ends "AlmostSolved" (measured: 14 of 50 steps fell back). Tolerances 1e-6 (gap)
            # and 1e-7 (feasibility) stop before that; the user's settings take precedence.
            for key, val in (("tol_gap_abs", 1e-6), ("tol_gap_rel", 1e-6), ("tol_feas", 1e-7)):
                self.solver_options.setdefault(key, val)
        cfg = scenario.mpc
        self.N, self.Ts = cfg.N, cfg.Ts
        self.p = scenario.usv
        self.Q_xi = np.diag(np.concatenate([cfg.Q, np.zeros(NF)]))
        self.R = np.diag(cfg.R)
        self.P_f, self.K_lqg = self._terminal()
        rows = tuple(scenario.state_constraints)
        self.H_state = np.array([r.h for r in rows]) if rows else None
        self.b_state = np.array([r.upper for r in rows]) if rows else np.zeros(0)
        self.sub = Subproblem.build(
            self.N,
            cfg.Q,
            cfg.R,
            self.P_f,
            H_state=self.H_state,
            n_obs=n_obs,
            obstacle_form=obstacles,
            input_bounds=self.probabilistic,
            terminal_set=terminal_set,
        )
        self.terminal_set = terminal_set
        if terminal_set:
            self.Sigma_bar = self._stationary_covariance()
            alpha = self.terminal_level(np.asarray(scenario.noise.d_mean, float))
            if not (np.isfinite(alpha) and alpha > 0):
                raise ValueError(
                    f"terminal_set: the terminal-set level is {alpha!r} (must be finite and "
                    "> 0); with terminal_eps = 0 P_f is singular — use terminal_eps > 0"
                )
        self._clock = {}
        self._raw_status = None
        self.fast = None
        if fast:
            from .fastpath import ClarabelFastPath

            self.fast = ClarabelFastPath.for_controller(self)
        self.reset()

    # ------------------------------------------------------------------ set-up
    def _terminal(self):
        """Terminal weight P_f and LQ gain on the linearisation at the reference (SPEC §7)."""
        x_ref = np.zeros(NX)
        x_ref[2] = self.scenario.reference.heading
        _, A_d, B_d = rk4_linearise(x_ref[None], np.zeros((1, NF)), self.p, self.Ts)
        A_aug, B_aug = augment(A_d[0], B_d[0])
        return terminal_weight(A_aug, B_aug, self.Q_xi, self.R, self.scenario.mpc.terminal_eps)

    def _stationary_covariance(self):
        """Sigma_bar of (31) under K_lqg at the reference linearisation (SPEC §7.1, §7.3)."""
        x_ref = np.zeros(NX)
        x_ref[2] = self.scenario.reference.heading
        _, A_d, B_d = rk4_linearise(x_ref[None], np.zeros((1, NF)), self.p, self.Ts)
        A_aug, B_aug = augment(A_d[0], B_d[0])
        return steady_state_covariance(A_aug, B_aug, self.K_lqg, disturbance_input_aug(B_d[0]),
                                       self.scenario.noise.W_d)

    def terminal_level(self, d_hat) -> float:
        """alpha of the terminal set for the thrust F_ss = -d_hat (SPEC §7.3)."""
        kappa = self.tightening.kappa(self.eps)
        return terminal_set_level(self.P_f, self.K_lqg, self.scenario.mpc.F_max,
                                  -np.asarray(d_hat, float), self.Sigma_bar, kappa)

    def reset(self) -> None:
        """Forget the warm start (previous plan) and the previous thrust."""
        self.F_prev = np.asarray(self.scenario.F0, float).copy()
        self.U_prev: np.ndarray | None = None
        self._n_fallback = 0

    # ------------------------------------------------------------------ pieces
    def _reference(self, t: float, psi_now: float, d_hat: np.ndarray):
        """Reference over the horizon with headings unwrapped about the current heading."""
        ref = np.array(self.scenario.reference.preview(t, self.N, self.Ts), float)
        ref[:, 2] = psi_now + wrap_angle(ref[:, 2] - psi_now)
        F_ref = -d_hat  # SPEC D5: F_ref = T^+(C nu + D nu) - d_hat = -d_hat at zero velocity
        return ref, np.concatenate([ref[-1], F_ref])

    def _rollout(self, x_hat, U, d_hat):
        """Nonlinear mean prediction with the commanded thrust plus d_hat held (SPEC D4)."""
        X = np.empty((self.N + 1, NX))
        X[0] = x_hat
        for k in range(self.N):
            X[k + 1] = rk4_step(X[k], U[k] + d_hat, None, self.p, self.Ts)
        return X

    def _uncertainty(self, A_d, B_d, P_hat):
        """Covariance along the linearisation and the tightening margins (SPEC D6, §3)."""
        N = self.N
        if not self.probabilistic:
            z = np.zeros
            return z((N + 1, NX, NX)), z((N, NF, NF)), z((N, NF)), z((N, len(self.b_state))), 0.0
        A_aug, B_aug = augment(A_d, B_d)
        # the kernels of ancillary_gains / propagate_covariance: Q_xi, R, P_f and W_d are
        # constants validated at construction, P_hat in step(); nothing is re-checked per step
        K_anc, _ = _riccati(A_aug, B_aug, self.Q_xi, self.R, self.P_f)
        Sigma = _propagate(A_aug, B_aug, K_anc, initial_covariance(P_hat),
                           disturbance_input_aug(B_d), self.scenario.noise.W_d)
        Sigma_u = thrust_covariance(Sigma, K_anc)
        eye = np.eye(NF)
        margins_u = self.tightening.margin(eye, Sigma_u, self.eps)
        Sigma_x = Sigma[:, :NX, :NX]
        if self.H_state is not None:
            margins_x = self.tightening.margin(self.H_state, Sigma_x[1:], self.eps)
        else:
            margins_x = np.zeros((N, 0))
        J_v = covariance_cost(Sigma, K_anc, self.Q_xi, self.R, self.P_f)
        return Sigma_x, Sigma_u, margins_u, margins_x, J_v

    def _obstacle_activation(self, x_hat, t):
        """VO test and avoided positions at the current estimate (SPEC D11, fixed per step)."""
        if not self.obstacles:
            return np.zeros(0, bool), np.zeros((0, 2))
        psi, u, v = x_hat[2], x_hat[3], x_hat[4]
        v_A = np.array([u * np.cos(psi) - v * np.sin(psi), u * np.sin(psi) + v * np.cos(psi)])
        # the cone is built with the safety radius R_o = r_A + r_o + rho (SPEC D11), so the
        # penalty stays on until the predicted path clears the margin, not just the hull
        p_avoid, active = np.zeros((len(self.obstacles), 2)), np.zeros(len(self.obstacles), bool)
        for o, ob in enumerate(self.obstacles):
            pa, act = obs.avoided_position(x_hat[:2], v_A, self.p.r_A + ob.rho, [ob], t)
            p_avoid[o], active[o] = pa[0], act[0]
        if self.obstacle_form != "penalty":
            active = np.ones(len(self.obstacles), bool)
        return np.asarray(active, bool), np.asarray(p_avoid, float)

    def _obstacle_params(self, X_bar, t, ctx, Sigma_x):
        """Fill the fixed obstacle slots (normals, offsets) about the nominal X_bar (SPEC D11);
        records the predicted centres and chance margins in ``ctx`` for the merit."""
        sub = self.sub
        if not sub.n_obs:
            return
        active, p_avoid = ctx["active"], ctx["p_avoid"]
        ctx["centres"] = [None] * len(self.obstacles)
        ctx["obs_margin"] = [0.0] * len(self.obstacles)
        n_x = np.zeros((sub.n_obs, self.N))
        n_y = np.zeros_like(n_x)
        g = np.zeros_like(n_x)
        p_bar = X_bar[1:, :2]
        for o, ob in enumerate(self.obstacles):
            if not active[o]:
                continue
            R_o = obs.safety_radius(ob, self.p.r_A)
            if self.obstacle_form == "penalty":
                n, gi = obs.penalty_terms(p_bar, p_avoid[o], R_o)
                w = np.sqrt(ob.gain)
                n, gi = w * n, w * gi
            else:
                centres = obs.predicted_centres(ob, t, self.N, self.Ts)
                margin = None
                if self.obstacle_form == "chance":
                    n0 = obs.unit_normals(p_bar, centres)
                    kappa = self.tightening.kappa(self.eps)
                    margin = obs.chance_margin(n0, Sigma_x[1:, :2, :2], kappa)
                    ctx["obs_margin"][o] = margin
                ctx["centres"][o] = centres
                n, gi = obs.halfplane_terms(p_bar, centres, R_o, margin)
            n_x[o], n_y[o], g[o] = n[:, 0], n[:, 1], gi
        sub.set("n_x", n_x)
        sub.set("n_y", n_y)
        sub.set("g", g)

    def _solve(self):
        """Solve the compiled problem with Clarabel; return (ok, status, solver_time)."""
        tic = time.perf_counter()
        if self.fast is not None:
            out = self.fast.solve_as_controller()
            self._clock["solve_wall"] += time.perf_counter() - tic
            res = self.fast.result
            self._raw_status = None if res is None else str(res.status)
            return out
        self._raw_status = None  # cvxpy does not expose Clarabel's own status string
        try:
            self.sub.problem.solve(solver=cp.CLARABEL, **self.solver_options)
        except cp.error.SolverError as exc:
            self._clock["solve_wall"] += time.perf_counter() - tic
            return False, f"SolverError: {exc}", 0.0
        self._clock["solve_wall"] += time.perf_counter() - tic
        stats = self.sub.problem.solver_stats
        t_solve = float(stats.solve_time or 0.0) if stats is not None else 0.0
        status = str(self.sub.problem.status)
        ok = status in _OK and self.sub.U.value is not None
        return ok, status, t_solve

    # ------------------------------------------------------------------ the step
    def _merit(self, U, X, ctx) -> float:
        """True cost of a plan along its nonlinear rollout X: the NLP objective with the
        obstacle penalty evaluated exactly and exact (L1) penalties on the constraint rows."""
        N, cfg = self.N, self.scenario.mpc
        e = X[1:N] - ctx["ref"][1:N]
        e[:, 2] = wrap_angle(e[:, 2])
        dU = np.diff(np.vstack([self.F_prev, U]), axis=0)
        xi_err = np.concatenate([X[N], U[N - 1]]) - ctx["xi_ref"]
        J = np.sum(cfg.Q * e**2) + np.sum(cfg.R * dU**2) + xi_err @ self.P_f @ xi_err
        w = self.sub.slack_weight
        p = X[1:, :2]
        for o, ob in enumerate(self.obstacles):
            if not ctx["active"][o]:
                continue
            R_o = obs.safety_radius(ob, self.p.r_A)
            if self.obstacle_form == "penalty":
                dist = np.linalg.norm(p - ctx["p_avoid"][o], axis=1)
                J += ob.gain * np.sum(np.maximum(0.0, R_o - dist) ** 2)
            else:
                dist = np.linalg.norm(p - ctx["centres"][o], axis=1)
                J += w * np.sum(np.maximum(0.0, R_o + ctx["obs_margin"][o] - dist))
        if self.sub.n_state_rows:
            J += w * np.sum(np.maximum(0.0, X[1:] @ self.H_state.T - ctx["x_bound"]))
        if self.terminal_set:  # the soft terminal cone, priced as the subproblem prices it
            dist = np.sqrt(max(float(xi_err @ self.P_f @ xi_err), 0.0))
            J += self.sub.terminal_slack_weight * max(0.0, dist - ctx["sqrt_alpha"])
        return float(J)

    def _linearise(self, x_hat, U_bar, d_hat, P_hat, t, ctx):
        """Steps 1-5: rollout, exact RK4 linearisation, covariance, margins, obstacle terms;
        writes the parameters. Returns (X_bar, unc)."""
        sub, cfg, clock = self.sub, self.scenario.mpc, self._clock
        tic = time.perf_counter()
        X_bar = self._rollout(x_hat, U_bar, d_hat)
        _, A_d, B_d = rk4_linearise(X_bar[:-1], U_bar + d_hat, self.p, self.Ts)
        c = X_bar[1:] - np.einsum("kij,kj->ki", A_d, X_bar[:-1])
        c -= np.einsum("kij,kj->ki", B_d, U_bar)
        toc = time.perf_counter()
        clock["linearise"] += toc - tic
        unc = self._uncertainty(A_d, B_d, P_hat)
        Sigma_x, _, margins_u, margins_x, _ = unc
        tic = time.perf_counter()
        clock["covariance"] += tic - toc
        sub.set_dynamics(A_d, B_d, c)
        centre = U_bar
        if sub.input_bounds:
            bound = np.maximum(cfg.F_max - margins_u, 0.0)
            sub.set("u_bound", bound)
            # the trust region is centred on the nominal projected into the new box, so a
            # margin that grew since the nominal was planned cannot make the QP infeasible
            centre = np.clip(U_bar, -bound, bound)
        if sub.n_state_rows:
            ctx["x_bound"] = self.b_state[None, :] - margins_x
            sub.set("x_bound", ctx["x_bound"])
        self._obstacle_params(X_bar, t, ctx, Sigma_x)
        sub.set("U_bar", centre)
        clock["parameters"] += time.perf_counter() - tic
        return X_bar, unc

    def step(self, x_hat, P_hat=None, d_hat=None, t: float = 0.0) -> StepResult:
        """One control step from the estimate (x_hat, P_hat, d_hat) at time t.

        The SQP is globalised by a trust region on the thrust plan: the first QP step is
        always taken (one iteration is the real-time iteration of the paper's per-sample
        solve); later steps are accepted only if they lower the true cost (:meth:`_merit`),
        the trust region doubling after a full accepted step and halving after a rejection.

        Parameters
        ----------
        x_hat : (6,) array
            Mean state (EKF estimate; the raw measurement for the traditional controller).
        P_hat : (6, 6) array or None
            Its covariance (ignored, and may be None, for the traditional controller).
        d_hat : (4,) array or None
            Disturbance-mean estimate (forced to 0 for the traditional controller).
        t : float
            Time [s] (for the reference preview and the obstacles' predicted positions).
        """
        t0 = time.perf_counter()
        self._clock = dict.fromkeys(("linearise", "covariance", "parameters", "solve_wall"), 0.0)
        x_hat = as_array("x_hat", x_hat, (NX,))
        if self.probabilistic:
            if P_hat is None or d_hat is None:
                raise ValueError("the probabilistic controller needs P_hat (6, 6) and d_hat (4,)"
                                 " (pass zeros explicitly for a known state / no disturbance)")
            P_hat = check_psd("P_hat", P_hat, NX)
            d_hat = as_array("d_hat", d_hat, (NF,))
        else:
            P_hat, d_hat = np.zeros((NX, NX)), np.zeros(NF)
        N, sub, cfg = self.N, self.sub, self.scenario.mpc
        ref, xi_ref = self._reference(t, x_hat[2], d_hat)
        sub.set("x0", x_hat)
        sub.set("F_prev", self.F_prev)
        if N > 1:
            sub.set("q_ref", ref[1:N] * cfg.Q)
        sub.set("p_ref", self.P_f @ xi_ref)
        ctx = {"ref": ref, "xi_ref": xi_ref}
        if self.terminal_set:
            ctx["sqrt_alpha"] = float(np.sqrt(self.terminal_level(d_hat)))
            sub.set("xi_ref", xi_ref)
            sub.set("sqrt_alpha", ctx["sqrt_alpha"])
        if self.U_prev is None:
            U_bar = np.tile(self.F_prev, (N, 1))
        else:
            U_bar = np.vstack([self.U_prev[1:], self.U_prev[-1:]])
        ctx["active"], ctx["p_avoid"] = self._obstacle_activation(x_hat, t)

        best, merit_best = None, np.inf
        trust = cfg.trust_region
        solve_time, status, solver_status, steps = 0.0, "max_iter", "", []
        it = 0
        relinearised = False
        for it in range(1, self.max_iter + 1):  # noqa: B007 (it is reported after the loop)
            if not relinearised:
                X_bar, unc = self._linearise(x_hat, U_bar, d_hat, P_hat, t, ctx)
                if best is not None:  # margins moved with the nominal: compare like with like
                    merit_best = self._merit(best[0], best[2], ctx)
            relinearised = False
            sub.set("trust", trust)
            ok, solver_status, ts = self._solve()
            solve_time += ts
            if not ok:
                status = "sqp_partial" if best is not None else None
                break
            U_new = np.array(sub.U.value)
            step = float(np.max(np.abs(U_new - U_bar)))
            steps.append(step)
            X_new = self._rollout(x_hat, U_new, d_hat)
            merit = self._merit(U_new, X_new, ctx)
            accepted = best is None or merit <= merit_best + 1e-12 * abs(merit_best)
            if accepted:
                best = (U_new, np.array(sub.dU.value), X_new, unc, float(sub.problem.value))
                merit_best = merit
                U_bar = U_new
                if step >= 0.99 * trust:
                    trust = min(2.0 * trust, 8.0 * cfg.trust_region)
            else:  # rejected: shrink the trust region, re-solve about the same nominal
                trust = 0.5 * min(trust, step)
                relinearised = True  # the parameters still describe that nominal
            if accepted and step < cfg.tol:
                status = "converged"
                break
            if trust < cfg.tol:
                status = "stalled"  # the trust region collapsed after rejections
                break
        if best is None:
            return self._fallback(x_hat, P_hat, d_hat, ref, xi_ref, solver_status, it,
                                  solve_time, t0, ctx["active"])
        self._n_fallback = 0
        U, dU, X, unc, cost = best
        Sigma_x, Sigma_u, margins_u, margins_x, J_v = unc
        self.F_prev = U[0].copy()
        self.U_prev = U
        return StepResult(
            F=U[0].copy(), X=X, U=U, dU=dU, Sigma_x=Sigma_x, Sigma_u=Sigma_u,
            margins_u=margins_u, margins_x=margins_x, status=status,
            solver_status=solver_status, iterations=it, solve_time=solve_time,
            wall_time=time.perf_counter() - t0, fallback=False, cost=cost,
            cov_cost=float(J_v), obstacle_active=ctx["active"], step_norms=steps,
            timings=dict(self._clock), clarabel_status=self._raw_status,
            terminal_slack=self._terminal_excess(U, X, ctx),
        )

    def _terminal_excess(self, U, X, ctx) -> float:
        """sqrt(e'P_f e) - sqrt(alpha), floored at 0, of a plan (0 without a terminal set)."""
        if not self.terminal_set:
            return 0.0
        e = np.concatenate([X[self.N], U[self.N - 1]]) - ctx["xi_ref"]
        return max(0.0, float(np.sqrt(max(e @ self.P_f @ e, 0.0))) - ctx["sqrt_alpha"])

    def _fallback(self, x_hat, P_hat, d_hat, ref, xi_ref, solver_status, it, solve_time, t0,
                  active):
        """Documented fallback (DESIGN.md): the shifted previous plan while it lasts, then —
        after N consecutive fallbacks, or with no plan — the LQ law about the current reference,
        dF = K_lqg (xi - xi_ref,0); clipped to the stage-0 tightened box (unclipped for the
        traditional controller, SPEC D10). The next step's nominal starts from this plan."""
        N = self.N
        self._n_fallback += 1
        if self.U_prev is not None and self._n_fallback < N:
            U = np.vstack([self.U_prev[1:], self.U_prev[-1:]])
            kind = "fallback_shifted"
        else:
            xi = np.concatenate([x_hat, self.F_prev])
            err = xi - np.concatenate([ref[0], xi_ref[NX:]])
            err[2] = wrap_angle(err[2])
            U = np.tile(self.F_prev + self.K_lqg @ err, (N, 1))
            kind = "fallback_lqr"
            # its plan is a constant, not an SQP plan: the next fallback re-evaluates the law
            # rather than shifting this plan (which would freeze the thrust)
            self._n_fallback = max(self._n_fallback, N)
        X_bar = self._rollout(x_hat, U, d_hat)
        _, A_d, B_d = rk4_linearise(X_bar[:-1], U + d_hat, self.p, self.Ts)
        Sigma_x, Sigma_u, margins_u, margins_x, J_v = self._uncertainty(A_d, B_d, P_hat)
        if self.probabilistic:
            bound = np.maximum(self.scenario.mpc.F_max - margins_u, 0.0)
            U = np.clip(U, -bound, bound)
            X_bar = self._rollout(x_hat, U, d_hat)  # the prediction of the plan actually kept
        dU = np.diff(np.vstack([self.F_prev, U]), axis=0)
        self.F_prev = U[0].copy()
        self.U_prev = U
        return StepResult(
            F=U[0].copy(), X=X_bar, U=U, dU=dU, Sigma_x=Sigma_x, Sigma_u=Sigma_u,
            margins_u=margins_u, margins_x=margins_x, status=kind,
            solver_status=solver_status, iterations=it, solve_time=solve_time,
            wall_time=time.perf_counter() - t0, fallback=True, cov_cost=float(J_v),
            obstacle_active=active, timings=dict(self._clock),
            clarabel_status=self._raw_status,
        )
