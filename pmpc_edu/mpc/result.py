"""What one control step returns: :class:`StepResult`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["StepResult", "ObstacleRows"]


@dataclass(frozen=True)
class ObstacleRows:
    r"""The obstacle rows of each obstacle at stages 1..N of one step, as the accepted
    subproblem imposed them (:eq:`eq-obstacle-halfplane`, :eq:`eq-obstacle-chance`,
    :eq:`eq-vo-cone`).

    ``kind`` says what the rows are: ``"position"`` (``halfplane``, ``chance``:
    :math:`n^Tp_1 \ge b + m`, :math:`b = R_o + n^T\hat c_1` the nominal bound tangent to the
    safety disc about the predicted centre :math:`\hat c_1`, m the chance margin, 0 for
    ``halfplane``), ``"velocity"`` (``vo_cone``: the linearised edge of the cone,
    :math:`a^T(\psi_1, u_1, v_1) \ge b`, ``normal`` the edge normal m of
    :math:`m^T(v_A - v_o) \ge 0`, no margin) or ``"none"`` (the penalty forms have no row).
    The arrays run over the obstacles and stages 1..N, shape (n_o, N); stage 1 is ``[:, 0]``.

    Attributes
    ----------
    kind : str
    has_row : (n_o, N) bool array
        The obstacle has a (non-released) row at that stage.
    normal : (n_o, N, 2) array
        Unit normal n of the row (zeros without a row).
    bound : (n_o, N) array
        Nominal bound b (without the margin).
    margin : (n_o, N) array
        Back-off m of the row (``chance``: :math:`\kappa\sqrt{n^T(\Sigma_{x,1} +
        \Sigma_{o,1})n}`).
    slack : (n_o, N) array
        Left-hand side at the plan's mean minus the tightened bound b + m (>= 0 when the
        plan meets the row; the plan is the nonlinear rollout of the accepted thrusts).
    binding : (n_o, N) bool array
        ``|slack| <= tol``, the rule of the state rows (:func:`pmpc_edu.metrics.stage1_records`,
        ``metrics.BINDING_TOL``); always False for a fallback plan (no subproblem imposed it).
    centre : (n_o, N, 2) array
        Predicted obstacle centre at each stage that the row was built about.
    sigma : (n_o, N) array
        Predicted sd of the row's left-hand side at each stage i (position rows:
        :math:`\sqrt{n^T(\Sigma_{x,i} + \Sigma_{o,i})n}`, the vessel's and the obstacle's
        position covariances; velocity rows: :math:`\sqrt{a^T\Sigma a}` over (psi, u, v)).
    """

    kind: str
    has_row: np.ndarray
    normal: np.ndarray
    bound: np.ndarray
    margin: np.ndarray
    slack: np.ndarray
    binding: np.ndarray
    centre: np.ndarray
    sigma: np.ndarray


@dataclass
class StepResult:
    """Outcome of one control step (times in seconds).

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
        Predicted state covariances (zeros without covariance terms).
    Sigma_u : (N, 4, 4) array
        Predicted thrust covariances (:eq:`eq-thrust-covariance`).
    margins_u : (N, 4) array
        Back-off of the thrust box per stage, kappa sqrt(Sigma_u_jj).
    margins_x : (N, n_s) array
        Back-off of the state rows at stages 1..N.
    status : str
        ``"converged"`` (the last step was accepted and below ``tol`` *and* the KKT residual at
        the accepted plan with the QP's multipliers, :eq:`eq-kkt-residual`, is below
        ``kkt_tol``: a stationary point, not merely a short step; a backend that returns
        no multipliers is held to the step test alone), ``"max_iter"``,
        ``"stalled"`` (the trust region collapsed after rejected steps), ``"sqp_partial"`` (a later
        iteration failed; the last accepted iterate is used), ``"tightening_infeasible"`` (a
        back-off exceeded its bound: those entries used the nominal bound) or
        ``"fallback_shifted"`` / ``"fallback_lqr"``.
    solver_status : str
        Status of the last solve (:attr:`QPSolution.status`).
    iterations : int
        SQP iterations attempted.
    solve_time : float
        Sum of the solver's own times over the iterations [s].
    wall_time : float
        Wall time of the whole step [s].
    fallback : bool
        True when the thrust comes from a fallback (``fallback_*``).
    cost : float
        Optimal value of the subproblem whose solution was accepted last: the cost of the plan
        under the linearised model (the subproblem keeps its constant terms).
    cov_cost : float
        J_v, a constant of the subproblem.
    obstacle_active : (n_o,) bool array
        Which obstacles the VO test activated (``penalty``) or were constrained.
    step_norms : list of float
        ``max |U - U_bar|`` per SQP iteration.
    timings : dict
        Wall time [s] of the step's parts, summed over its iterations: ``linearise``,
        ``covariance`` (gains, Sigma, margins), ``parameters`` (obstacle terms and writes),
        ``solve_wall`` (the backend's whole call).
    clarabel_status : str or None
        The solver's own status string of the last solve where the backend exposes it.
    terminal_slack : float
        With a terminal set: how far the plan's terminal error lies outside it (0 inside).
    tightening_infeasible : bool
        Some back-off exceeded its bound at the accepted linearisation.
    kkt_residual : float
        Relative KKT residual of the last stationarity test (nan when none was made: a single
        iteration, or no accepted step below ``tol``).
    obstacle_rows : ObstacleRows or None
        The obstacle rows of the accepted subproblem (None without obstacles).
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
    tightening_infeasible: bool = False
    kkt_residual: float = float("nan")
    obstacle_rows: ObstacleRows | None = None
