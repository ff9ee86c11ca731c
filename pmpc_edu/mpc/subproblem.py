r"""The convex subproblem of one SQP iteration, built once in cvxpy with Parameters (DPP).

At every SQP iteration the controller linearises the RK4 prediction model about its nominal plan
:math:`(\bar X, \bar F)` and solves

.. math::

    \min_{\Delta F}\ \sum_{k=1}^{N-1}\|x_k - x^{ref}_k\|_Q^2 + \sum_{k=0}^{N-1}\|\Delta F_k\|_R^2
    + \|\xi_N - \xi^{ref}_N\|_{P_f}^2 + J_{obs}

subject to :math:`x_0 = \hat x`, :math:`x_{k+1} = A_k x_k + B_k F_k + c_k`
(:ref:`choice-discretisation`), :math:`F_k = F_{k-1} + \Delta F_k` (:ref:`choice-du-augmentation`),
the tightened thrust box :math:`|F_{k,j}| \le F_{max} - \kappa\sigma^u_{k,j}`
(:eq:`eq-tightened-input`), the tightened state rows
:math:`h_r^T x_k \le b_r - \kappa\sqrt{h_r^T\Sigma^x_k h_r}` (:eq:`eq-tightened-state`), a trust
region :math:`|F_k - \tilde F_k| \le \Delta` about a centre :math:`\tilde F_k` (the nominal,
clipped into the box), and the obstacle terms (:eq:`eq-obstacle-hinge`,
:eq:`eq-obstacle-halfplane`, :eq:`eq-obstacle-chance`). The box and the trust region both bound
each thrust, so the problem carries their intersection, one pair of rows
:math:`\max(-b_{k,j}, \tilde F_{k,j} - \Delta) \le F_{k,j}
\le \min(b_{k,j}, \tilde F_{k,j} + \Delta)` (:math:`b` the tightened bound): with the box
the solver factors 8N rows for them, not 16N; each row's multiplier belongs to whichever of
the two bounds is the tighter (:meth:`Subproblem.duals`). A *second-order* subproblem
(``second_order=True``) replaces the tracking cost's constant quadratic forms by a factor of
the Hessian of the Lagrangian, curvature of the dynamics included
(:meth:`Subproblem.write_hessian`).

**Deviation coordinates.** The variables are the *step* from the nominal plan,
:math:`\delta X = X - \bar X`, :math:`\delta F = F - \bar F`, :math:`\delta\Delta F`, so every
number the solver sees is of the size of the step and of the cost's gradient, not of the
positions: at 50 m from the origin the absolute form's objective is about -3.7e6 where the true
cost is about 3e4, and the solver's relative tolerances then allow errors of centinewtons. The
objective keeps its constant (the cost of the nominal plan, ``J_bar``), so the optimal value is
the cost of the new plan under the linearised model. The typed writers take absolute
quantities (reference, bounds, obstacle half-planes, trust-region centre) and convert them about
the nominal of the last :meth:`write_dynamics`; ``X``, ``U``, ``dU`` are the absolute plan
(cvxpy expressions, nominal plus step) for reading back.

Everything that changes between steps is a :class:`cvxpy.Parameter`, so the problem is compiled
once; obstacles use fixed slots (inactive slots have zero weight), so adding obstacles never
recompiles. The cost is written as quadratic forms of whole variables with **constant** weights
plus parameterised linear terms (the smallest problem for cvxpy).
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from ..params import NF, NX
from .formulation import OBSTACLE_FORMS

#: The vo_cone rows' coefficients on (psi, u, v) (:class:`~pmpc_edu.mpc.stages.ObstacleTerms`).
_VO_CONE_ROWS = ("a_psi", "a_u", "a_v")

__all__ = ["Subproblem"]

#: The derived parameters, in the order they are refreshed: the cost's linear terms, the
#: state rows' bounds, the obstacle rows and the thrust rows (box and trust region) about the
#: nominal.
_REFRESHES = ("cost", "bounds", "obstacles", "thrust")

#: Relative distance below which the box's and the trust region's bound of a thrust count as
#: the same (:meth:`Subproblem.duals` then gives the row's multiplier to the box).
_TIE = 1e-9


@dataclass
class Subproblem:
    """The parametric QP (cvxpy) and its parameters; built by :meth:`build`.

    Attributes
    ----------
    problem : cvxpy.Problem
    X_dev, U_dev, dU_dev : cvxpy.Variable
        The step from the nominal: states (N+1, 6), thrusts (N, 4), increments (N, 4).
    X, U, dU : cvxpy.Expression
        The absolute plan, nominal plus step: read ``.value`` after a solve and before the
        next :meth:`write_dynamics` (which moves the nominal).
    par : dict[str, cvxpy.Parameter]
        Every parameter by name (see :meth:`build` for the list and shapes).
    cons : dict[str, list]
        The constraints whose multipliers the SQP reads (:meth:`duals`), by group.
    """

    problem: cp.Problem
    X_dev: cp.Variable
    U_dev: cp.Variable
    dU_dev: cp.Variable
    slack: cp.Variable | None
    state_slack: cp.Variable | None
    terminal_slack: cp.Variable | None
    par: dict
    cons: dict
    N: int
    n_state_rows: int
    n_obs: int
    obstacle_form: str
    input_bounds: bool
    slack_weight: float
    Q: np.ndarray
    R: np.ndarray
    P_f: np.ndarray
    H_state: np.ndarray | None
    second_order: bool = False
    terminal_slack_weight: float = 1e2
    #: backends read the multipliers back (:meth:`duals`) only when this is set (the SQP sets
    #: it when it iterates: a real-time iteration never uses them)
    want_duals: bool = True
    _raw: dict = field(default_factory=dict, repr=False)
    #: the refreshes held back by :meth:`deferred` (None: every write refreshes at once)
    _pending: set | None = field(default=None, repr=False)
    _box_binds: tuple | None = field(default=None, repr=False)

    def __post_init__(self):
        par = self.par
        self.X = par["X_bar"] + self.X_dev
        self.U = par["U_bar"] + self.U_dev
        self.dU = par["dU_bar"] + self.dU_dev
        N = self.N
        # the nominal starts at zero: until write_dynamics, deviations are absolute values
        self._raw.update(X_bar=np.zeros((N + 1, NX)), U_bar=np.zeros((N, NF)),
                         x0=None, F_prev=None, reference=None, A=None, B=None, c=None,
                         u_bound=None, x_bound=None, obstacles=None, trust=None)
        for name in ("X_bar", "U_bar"):
            par[name].save_value(self._raw[name].copy())
        par["dU_bar"].save_value(np.zeros((N, NF)))

    @classmethod
    def build(
        cls,
        N: int,
        Q: np.ndarray,
        R: np.ndarray,
        P_f: np.ndarray,
        H_state: np.ndarray | None = None,
        n_obs: int = 0,
        obstacle_form: str = "penalty",
        input_bounds: bool = True,
        slack_weight: float = 1e4,
        terminal_set: bool = False,
        terminal_slack_weight: float = 1e2,
        second_order: bool = False,
    ) -> Subproblem:
        r"""Build the problem once.

        Parameters
        ----------
        N : int
            Horizon.
        Q : (6,) array
            Diagonal state weight (constant).
        R : (4,) array
            Diagonal weight on dF (constant).
        P_f : (10, 10) array
            Terminal weight on xi_N - xi_ref (constant, from the Riccati terminal ingredient).
        H_state : (n_s, 6) array or None
            Rows h_r of the state constraints h_r^T x_k <= b_k,r, k = 1..N.
        n_obs : int
            Number of obstacle slots.
        obstacle_form : one of :data:`~pmpc_edu.mpc.formulation.OBSTACLE_FORMS`
            ``vo_cone`` writes its rows on (psi, u, v) into ``a_psi``, ``a_u``, ``a_v``, ``g``
            (``n_x``, ``n_y`` stay zero).
        input_bounds : bool
            Impose the (tightened) thrust box (the traditional NMPC has none,
            :ref:`choice-traditional`).
        slack_weight : float
            Exact-penalty weight on the slacks of the half-planes and of the state rows.
        terminal_set : bool
            Add the ellipsoidal terminal set (:eq:`eq-terminal-set`) as a second-order cone
            :math:`\|L_f^T(\xi_N - \xi^{ref}_N)\|_2 \le \sqrt{\alpha} + s_T`,
            :math:`P_f = L_fL_f^T`, with a penalised slack :math:`s_T \ge 0`.
        terminal_slack_weight : float
            Weight of that slack (a norm, priced linearly). It is **not** an exact penalty: along
            a ramp the cone's multipliers reach 1e2-1e5, and the 1e4 of the linear rows made the
            cone so badly scaled that Clarabel failed in 29 of 50 steps. So the terminal set is
            soft; the controller reports how far each plan lies outside it.
        second_order : bool
            Replace the constant quadratic forms of the tracking cost (Q, R, P_f) by
            :math:`\sum_k\|P_kz_k + O_kz_{k+1}\|_2^2`, :math:`z_k = (\delta x_k, \delta F_k)`,
            with parameters ``P_hess``, ``O_hess`` (:meth:`write_hessian`): a factor of the
            Hessian of the Lagrangian, entering linearly so that the problem stays DPP and
            banded.
        """
        if obstacle_form not in OBSTACLE_FORMS:
            raise ValueError(
                f"obstacle_form must be one of {OBSTACLE_FORMS}, got {obstacle_form!r}"
            )
        X = cp.Variable((N + 1, NX), name="X_dev")
        U = cp.Variable((N, NF), name="U_dev")
        dU = cp.Variable((N, NF), name="dU_dev")
        par = {
            "x0_dev": cp.Parameter(NX, name="x0_dev"),
            "A": [cp.Parameter((NX, NX), name=f"A{k}") for k in range(N)],
            "B": [cp.Parameter((NX, NF), name=f"B{k}") for k in range(N)],
            "c": cp.Parameter((N, NX), name="c"),
            "q_x": cp.Parameter((N - 1, NX), name="q_x") if N > 1 else None,
            "r_du": cp.Parameter((N, NF), name="r_du"),
            "p_term": cp.Parameter(NX + NF, name="p_term"),
            "J_bar": cp.Parameter(name="J_bar"),
            # the thrust rows: the tighter of bound - F_bar (box) and centre - F_bar + Delta
            "u_hi": cp.Parameter((N, NF), name="u_hi"),
            "u_lo": cp.Parameter((N, NF), name="u_lo"),  # bound + F_bar, Delta - centre + F_bar
            # the nominal, for reading the absolute plan back (not part of the problem)
            "X_bar": cp.Parameter((N + 1, NX), name="X_bar"),
            "U_bar": cp.Parameter((N, NF), name="U_bar"),
            "dU_bar": cp.Parameter((N, NF), name="dU_bar"),
        }
        cons = {"initial": [X[0] == par["x0_dev"]],
                "increments": [U[0] == dU[0]] + ([U[1:] == U[:-1] + dU[1:]] if N > 1 else []),
                # x_{k+1} = A_k x_k + B_k F_k + c_k in deviations; c is the defect of the
                # nominal (zero along a rollout)
                "dynamics": [X[k + 1] == par["A"][k] @ X[k] + par["B"][k] @ U[k] + par["c"][k]
                             for k in range(N)],
                # |F_kj| <= F_max - margin_kj (:eq:`eq-tightened-input`, with input_bounds)
                # and |F_kj - centre_kj| <= Delta: their intersection, one pair of rows
                "thrust_hi": [U <= par["u_hi"]],
                "thrust_lo": [-U <= par["u_lo"]]}
        Qd, Rd = np.asarray(Q, float), np.asarray(R, float)
        # sum_k ||dU_bar_k + ddU_k||_R^2 = const + 2 (R dU_bar)'ddU + ddU' R ddU
        cost = par["J_bar"] + 2 * cp.sum(cp.multiply(par["r_du"], dU))
        if not second_order:
            cost += cp.quad_form(cp.vec(dU, order="C"), sp.diags(np.tile(Rd, N)))
        n_s = 0 if H_state is None else int(np.asarray(H_state).shape[0])
        state_slack = None
        if n_s:  # h_r^T x_k <= b_kr - margin_kr + s_kr  (:eq:`eq-tightened-state`)
            # An exact (L1) penalty: the rows hold whenever they can; a realised state that the
            # noise pushed beyond the bound makes the subproblem feasible, not infeasible.
            par["x_rows"] = cp.Parameter((N, n_s), name="x_rows")  # bound - h'x_bar
            state_slack = cp.Variable((N, n_s), nonneg=True, name="state_slack")
            cons["state_rows"] = [X[1:] @ np.asarray(H_state, float).T
                                  <= par["x_rows"] + state_slack]
            cost += slack_weight * cp.sum(state_slack)
        if N > 1:  # sum_k ||x_bar_k + dx_k - x_ref_k||_Q^2 = const + 2 q_x'dx + dx'Q dx
            cost += 2 * cp.sum(cp.multiply(par["q_x"], X[1:N]))
            if not second_order:
                cost += cp.quad_form(cp.vec(X[1:N], order="C"), sp.diags(np.tile(Qd, N - 1)))
        terminal_slack = None
        xi_N = cp.hstack([X[N], U[N - 1]])  # terminal (:ref:`choice-du-augmentation`)
        cost += 2 * par["p_term"] @ xi_N
        if not second_order:
            cost += cp.quad_form(xi_N, 0.5 * (P_f + P_f.T))
        if terminal_set:  # (xi_N - xi_ref)' P_f (xi_N - xi_ref) <= alpha as an SOC
            L_f = np.linalg.cholesky(0.5 * (P_f + P_f.T))
            par["xi_err"] = cp.Parameter(NX + NF, name="xi_err")  # xi_bar_N - xi_ref
            par["sqrt_alpha"] = cp.Parameter(nonneg=True, name="sqrt_alpha")
            # soft: the set holds whenever it can, and a ramp the vehicle cannot yet follow
            # does not make the QP infeasible
            terminal_slack = cp.Variable(nonneg=True, name="terminal_slack")
            cons["terminal"] = [cp.norm(L_f.T @ xi_N + L_f.T @ par["xi_err"], 2)
                                <= par["sqrt_alpha"] + terminal_slack]
            cost += terminal_slack_weight * terminal_slack

        slack = None
        if n_obs:
            par["n_x"] = cp.Parameter((n_obs, N), name="n_x")
            par["n_y"] = cp.Parameter((n_obs, N), name="n_y")
            par["g"] = cp.Parameter((n_obs, N), name="g")  # g - n'p_bar
            lin = [
                cp.multiply(par["n_x"][o], X[1:, 0]) + cp.multiply(par["n_y"][o], X[1:, 1])
                for o in range(n_obs)
            ]
            if obstacle_form in ("penalty", "vo_point"):  # K_o sum_i max(0, R_o - n'(p - c))^2
                for o in range(n_obs):  # n, g carry the factor sqrt(a_o K_o)
                    cost += cp.sum_squares(cp.pos(par["g"][o] - lin[o]))
            else:  # n_i'p_i >= g_i - s_i, s >= 0, exact penalty on s (:ref:`choice-obstacle-point`)
                if obstacle_form == "vo_cone":  # m'(v_A - v_o) >= 0, linearised on (psi, u, v)
                    for key in ("a_psi", "a_u", "a_v"):
                        par[key] = cp.Parameter((n_obs, N), name=key)
                    lin = [
                        cp.multiply(par["a_psi"][o], X[1:, 2])
                        + cp.multiply(par["a_u"][o], X[1:, 3])
                        + cp.multiply(par["a_v"][o], X[1:, 4])
                        for o in range(n_obs)
                    ]
                slack = cp.Variable((n_obs, N), nonneg=True, name="slack")
                cons["obstacles"] = [lin[o] >= par["g"][o] - slack[o] for o in range(n_obs)]
                cost += slack_weight * cp.sum(slack)

        if second_order:  # the whole curvature: sum_k ||P_k z_k + O_k z_{k+1}||^2
            nz = NX + NF
            par["P_hess"] = [cp.Parameter((nz, nz), name=f"P_hess{k}") for k in range(N)]
            par["O_hess"] = [cp.Parameter((nz, nz), name=f"O_hess{k}") for k in range(N - 1)]
            par["O_hess"].append(cp.Parameter((nz, NX), name=f"O_hess{N - 1}"))
            par["P_hess"].append(cp.Parameter((NX, NX), name=f"P_hess{N}"))
            z = [cp.hstack([X[k], U[k]]) for k in range(N)] + [X[N]]
            cost += sum(cp.sum_squares(par["P_hess"][k] @ z[k] + par["O_hess"][k] @ z[k + 1])
                        for k in range(N))
            cost += cp.sum_squares(par["P_hess"][N] @ z[N])

        problem = cp.Problem(cp.Minimize(cost), [c for group in cons.values() for c in group])
        if not problem.is_dcp(dpp=True):  # pragma: no cover - a build error, not user input
            raise RuntimeError("the MPC subproblem is not DPP")
        H = None if H_state is None else np.asarray(H_state, float).copy()
        return cls(problem, X, U, dU, slack, state_slack, terminal_slack, par, cons, N, n_s,
                   n_obs, obstacle_form, input_bounds, slack_weight, Qd.copy(), Rd.copy(),
                   np.array(P_f, float), H, second_order, terminal_slack_weight)

    @property
    def box_tighter(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Where the thrust box, not the trust region, is the tighter bound of a thrust row
        (a tie counts as the box's): ``(upper, lower)``, (N, 4) bool each, for the rows as last
        written; None without a box. :meth:`duals` splits the rows' multipliers by it, so it
        must be read after a solve and before the next write of bounds or trust region (as
        every backend does)."""
        return self._box_binds

    # ------------------------------------------------------------------ typed writes
    def write_initial(self, x0, F_prev) -> None:
        """The current estimate x0 (6,) and the previous thrust F_prev (4,)."""
        self._raw["x0"] = self._checked("x0", x0, (NX,))
        self._raw["F_prev"] = self._checked("F_prev", F_prev, (NF,))
        self._refresh("cost")

    def write_reference(self, reference) -> None:
        """The reference of the cost (:eq:`eq-stage-cost`): ``reference.x`` (N+1, 6) and
        ``reference.xi_N`` (10,)."""
        x = self._checked("reference.x", reference.x, (self.N + 1, NX))
        xi = self._checked("reference.xi_N", reference.xi_N, (NX + NF,))
        self._raw["reference"] = (x, xi)
        self._refresh("cost")

    def write_terminal_level(self, sqrt_alpha: float) -> None:
        """The radius sqrt(alpha) of the terminal ellipsoid (:eq:`eq-terminal-set`)."""
        self._write("sqrt_alpha", sqrt_alpha)

    def write_dynamics(self, lin) -> None:
        """The linearisation (:class:`~pmpc_edu.mpc.stages.Linearisation`): A (N, 6, 6),
        B (N, 6, 4), c (N, 6) and its nominal plan ``X_bar``, ``U_bar``, about which the
        problem is posed (every other write is re-expressed about it).

        The 2N matrices are written with ``Parameter.save_value``, which skips cvxpy's
        per-assignment validation (36 us each): the shapes are checked once here instead.
        """
        N, A, B, c = self.N, lin.A, lin.B, lin.c
        if A.shape != (N, NX, NX) or B.shape != (N, NX, NF) or c.shape != (N, NX):
            raise ValueError(
                f"A, B, c must have shapes {(N, NX, NX)}, {(N, NX, NF)}, {(N, NX)}; "
                f"got {A.shape}, {B.shape}, {c.shape}"
            )
        if not (np.isfinite(A).all() and np.isfinite(B).all() and np.isfinite(c).all()):
            raise ValueError("A, B, c must hold finite numbers only")
        X_bar = self._checked("X_bar", lin.X_bar, (N + 1, NX))
        U_bar = self._checked("U_bar", lin.U_bar, (N, NF))
        A, B = np.array(A, float), np.array(B, float)  # one copy each, the stages are views
        for k in range(N):
            self.par["A"][k].save_value(A[k])
            self.par["B"][k].save_value(B[k])
        # defect of the nominal under the linear model (zero when X_bar is U_bar's rollout)
        defect = ((A @ X_bar[:-1, :, None])[..., 0] + (B @ U_bar[:, :, None])[..., 0]
                  + c - X_bar[1:])
        self.par["c"].save_value(defect)
        self._raw.update(X_bar=X_bar, U_bar=U_bar, A=A, B=B)
        self.par["X_bar"].save_value(X_bar)
        self.par["U_bar"].save_value(U_bar)
        self._refresh(*_REFRESHES)

    def write_bounds(self, bounds) -> None:
        """The tightened bounds of a :class:`~pmpc_edu.mpc.stages.Bounds` (thrust box when the
        problem has one, state rows when it has them)."""
        if self.input_bounds:
            self._raw["u_bound"] = self._checked("u_bound", bounds.u_bound, (self.N, NF))
        if self.n_state_rows:
            self._raw["x_bound"] = self._checked("x_bound", bounds.x_bound,
                                                 (self.N, self.n_state_rows))
        self._refresh("bounds", "thrust")

    def write_obstacles(self, terms) -> None:
        """Normals and offsets of an :class:`~pmpc_edu.mpc.stages.ObstacleTerms`
        (:math:`n^Tp_i \\ge g_i` in absolute positions)."""
        if self.n_obs:
            shape = (self.n_obs, self.N)
            names = ("n_x", "n_y", "g") + (_VO_CONE_ROWS if self.obstacle_form == "vo_cone"
                                           else ())
            self._raw["obstacles"] = {name: self._checked(name, getattr(terms, name), shape)
                                      for name in names}
            self._refresh("obstacles")

    def write_trust_region(self, centre, radius: float) -> None:
        """The box ``|U - centre| <= radius`` (needed before a solve: the thrust rows are the
        trust region, intersected with the thrust box when the problem has one)."""
        centre = self._checked("trust centre", centre, (self.N, NF))
        radius = float(self._checked("trust radius", radius, ()))
        if radius < 0:
            raise ValueError(f"trust radius must be >= 0, got {radius!r}")
        self._raw["trust"] = (centre, radius)
        self._refresh("thrust")

    def write_hessian(self, factor) -> None:
        """The block-bidiagonal factor ``(P, P_N, O, rho)`` of
        :func:`~pmpc_edu.mpc.stages.lagrangian_factor`: the curvature
        :math:`\\sum_k\\|P_kz_k + O_kz_{k+1}\\|^2` of a second-order subproblem."""
        if not self.second_order:
            raise ValueError("write_hessian needs a subproblem built with second_order=True")
        N, nz = self.N, NX + NF
        P, P_N, O = (np.asarray(a, float) for a in factor[:3])
        if (P.shape != (N, nz, nz) or P_N.shape != (NX, NX) or O.shape != (N, nz, nz)
                or not all(np.all(np.isfinite(a)) for a in (P, P_N, O))):
            raise ValueError(f"the factor must be finite arrays of shapes {(N, nz, nz)}, "
                             f"{(NX, NX)}, {(N, nz, nz)}")
        for k in range(N):
            self.par["P_hess"][k].save_value(np.array(P[k]))
            self.par["O_hess"][k].save_value(np.array(O[k] if k < N - 1 else O[k][:, :NX]))
        self.par["P_hess"][N].save_value(np.array(P_N))

    @contextmanager
    def deferred(self):
        """Hold back the re-expression of written quantities about the nominal until the block
        ends, then redo each derived parameter once: for several writes in a row (a new
        nominal, its bounds and its obstacle terms), each of which would otherwise refresh what
        the next one overwrites. Nested blocks refresh at the end of the outermost."""
        if self._pending is not None:
            yield self
            return
        self._pending = set()
        try:
            yield self
        finally:
            pending, self._pending = self._pending, None
            self._refresh(*(name for name in _REFRESHES if name in pending))

    # ------------------------------------------------------------------ derived parameters
    def _refresh(self, *names) -> None:
        """Re-express the named quantities about the nominal (see :data:`_REFRESHES`), now or,
        inside :meth:`deferred`, at the end of the block."""
        if self._pending is not None:
            self._pending.update(names)
            return
        for name in names:
            getattr(self, f"_refresh_{name}")()

    def _refresh_cost(self) -> None:
        """Linear terms and constant of the cost about the nominal (once x0, F_prev and the
        reference are written)."""
        raw = self._raw
        if raw["x0"] is None or raw["F_prev"] is None or raw["reference"] is None:
            return
        N, Q, R = self.N, self.Q, self.R
        X_bar, U_bar = raw["X_bar"], raw["U_bar"]
        x_ref, xi_ref = raw["reference"]
        self.par["x0_dev"].save_value(raw["x0"] - X_bar[0])
        dU_bar = np.diff(np.vstack([raw["F_prev"], U_bar]), axis=0)
        self.par["dU_bar"].save_value(dU_bar)
        self.par["r_du"].save_value(R * dU_bar)
        e = X_bar[1:N] - x_ref[1:N]
        if N > 1:
            self.par["q_x"].save_value(Q * e)
        xi_err = np.concatenate([X_bar[N], U_bar[N - 1]]) - xi_ref
        self.par["p_term"].save_value(self.P_f @ xi_err)
        if "xi_err" in self.par:
            self.par["xi_err"].save_value(xi_err)
        J_bar = float((Q * e**2).sum() + (R * dU_bar**2).sum() + xi_err @ self.P_f @ xi_err)
        self.par["J_bar"].save_value(np.array(J_bar))

    def _box(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The thrust box about the nominal, (bound - F_bar, bound + F_bar); None without one
        (or before :meth:`write_bounds`)."""
        raw = self._raw
        if not self.input_bounds or raw["u_bound"] is None:
            return None
        return raw["u_bound"] - raw["U_bar"], raw["u_bound"] + raw["U_bar"]

    def _refresh_thrust(self) -> None:
        """The thrust rows about the nominal: per thrust, the tighter of the box's and the
        trust region's bound (the intersection of two boxes is a box)."""
        raw = self._raw
        if raw["trust"] is None:
            return
        centre, radius = raw["trust"]
        offset = centre - raw["U_bar"]
        hi, lo = offset + radius, radius - offset
        box = self._box()
        if box is None:
            self._box_binds = None
        else:
            # a tie (the trust region's edge on the box's, to rounding) counts as the box's
            self._box_binds = tuple(b <= t + _TIE * (1.0 + np.abs(t))
                                    for b, t in ((box[0], hi), (box[1], lo)))
            hi, lo = np.minimum(hi, box[0]), np.minimum(lo, box[1])
        self.par["u_hi"].save_value(hi)
        self.par["u_lo"].save_value(lo)

    def _refresh_bounds(self) -> None:
        raw = self._raw
        if self.n_state_rows and raw["x_bound"] is not None:
            self.par["x_rows"].save_value(raw["x_bound"] - raw["X_bar"][1:] @ self.H_state.T)

    def _refresh_obstacles(self) -> None:
        """The rows' offsets about the nominal: g - (the row's left side at the nominal)."""
        raw = self._raw["obstacles"]
        if not self.n_obs or raw is None:
            return
        x = self._raw["X_bar"][1:]
        for name, value in raw.items():
            if name != "g":
                self.par[name].save_value(value)
        g = raw["g"] - raw["n_x"] * x[:, 0] - raw["n_y"] * x[:, 1]
        if self.obstacle_form == "vo_cone":
            g = g - raw["a_psi"] * x[:, 2] - raw["a_u"] * x[:, 3] - raw["a_v"] * x[:, 4]
        self.par["g"].save_value(g)

    # ------------------------------------------------------------------ checks
    @staticmethod
    def _checked(name: str, value, shape) -> np.ndarray:
        arr = np.array(value, dtype=float)
        if arr.shape != tuple(shape):
            raise ValueError(f"{name} must have shape {tuple(shape)}, got {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} must hold finite numbers only")
        return arr

    def _write(self, name: str, value) -> None:
        """Write a parameter by name, checking shape, finiteness and sign once here and
        storing it with ``Parameter.save_value`` (cvxpy's own validation costs ~36 us a write)."""
        param = self.par[name]
        arr = self._checked(f"parameter {name}", value, param.shape)
        if param.is_nonneg() and (arr < 0).any():
            raise ValueError(f"parameter {name} must be >= 0")
        param.save_value(arr)

    # ------------------------------------------------------------------ read back
    def variables(self) -> list:
        """The variables a backend writes back: the steps of U first, then of dU and X, and
        the slacks present."""
        out = [self.U_dev, self.dU_dev, self.X_dev]
        return out + [v for v in (self.slack, self.state_slack, self.terminal_slack)
                      if v is not None]

    def dual_constraints(self) -> list:
        """The constraints whose multipliers :meth:`duals` reads (a backend writes their
        ``dual_value``)."""
        return [c for group in self.cons.values() for c in group]

    def duals(self) -> dict | None:
        """Multipliers of the last solve by group, with cvxpy's sign convention (the
        Lagrangian adds ``dual * (lhs - rhs)`` of every constraint, inequalities >= 0):
        ``dynamics`` (N, 6), ``initial`` (6,), ``box_hi``/``box_lo``/``trust_hi``/``trust_lo``
        (N, 4), ``state_rows`` (N, n_s), ``obstacles`` (n_obs, N), ``terminal`` (); None when
        a value is missing.

        A thrust row bounds by the tighter of the box and the trust region (the module's
        notes); its multiplier is the box's where the box is the tighter (a tie included, to
        a relative 1e-9) and
        the trust region's elsewhere, the other's is zero: a valid pair of multipliers of the
        problem with both rows, whose solution is the same. The split is by the rows as last
        written (:attr:`box_tighter`): call this after a solve and before the next write of
        the bounds or the trust region (the backends do; their ``QPSolution.duals`` keep it)."""
        out = {}
        for name, group in self.cons.items():
            vals = [c.dual_value for c in group]
            if any(v is None for v in vals):
                return None
            if name == "dynamics" or name == "obstacles":
                out[name] = np.array(vals, float)
            elif name == "increments":
                out[name] = np.vstack([np.atleast_2d(v) for v in vals])
            else:
                out[name] = np.array(vals[0], float)
        hi, lo = out.pop("thrust_hi"), out.pop("thrust_lo")
        if self._box_binds is None:
            out["trust_hi"], out["trust_lo"] = hi, lo
        else:
            box_hi, box_lo = self._box_binds
            out["box_hi"], out["trust_hi"] = np.where(box_hi, hi, 0.0), np.where(box_hi, 0.0, hi)
            out["box_lo"], out["trust_lo"] = np.where(box_lo, lo, 0.0), np.where(box_lo, 0.0, lo)
        return out

    def kkt_residual(self, duals: dict) -> tuple[float, float]:
        r"""KKT residual :eq:`eq-kkt-residual` of the nonlinear program at the current nominal
        (the plan of the last :meth:`write_dynamics`) with the multipliers ``duals`` (of the QP
        whose solution that plan is; :meth:`duals`).

        The problem as written about a nominal *is* the NLP's first-order data there: its
        linear terms are the cost's gradient, its A, B, obstacle normals and rows the
        constraints' Jacobians, its offsets the constraints' values. So the residual is that of
        this problem at zero step, with the trust-region rows left out (they are not part of
        the NLP, so their multipliers must vanish at a stationary point). The increments are
        eliminated exactly (dF is affine in F); the slacks take their smallest feasible values.

        Returns
        -------
        r : float
            max of the stationarity, primal-feasibility, dual-feasibility and complementarity
            residuals (sup norms), in the cost's units.
        scale : float
            The scale to compare r with: max(1, the largest term of the stationarity sums:
            the cost's gradient and every multiplier times its constraint's gradient). The
            stationarity is a cancellation of such terms, so this measures its relative
            accuracy (the scaling of the dual residual that interior-point codes use).
        """
        par, N, H = self.par, self.N, self.H_state
        val = {name: par[name].value for name in ("c", "x0_dev", "r_du", "p_term")}
        A = np.array([P.value for P in par["A"]])
        B = np.array([P.value for P in par["B"]])
        y = np.asarray(duals["dynamics"], float)  # (N, 6), Lagrangian + y'(x+ - A x - B u)
        gX = np.zeros((N + 1, NX))  # stationarity w.r.t. x_1..x_N (row 0 unused)
        gU = np.zeros((N, NF))
        sizes = [1.0]  # the largest term of each sum: the scale of its cancellation

        def term(value):
            value = np.asarray(value, float)
            sizes.append(float(np.abs(value).max(initial=0.0)))
            return value

        # cost gradient at zero step
        if N > 1:
            gX[1:N] += term(2.0 * par["q_x"].value)
        gX[N] += term(2.0 * val["p_term"][:NX])
        gU[N - 1] += term(2.0 * val["p_term"][NX:])
        r_du = val["r_du"]  # d/dF of sum ||dF||_R^2 through dF_k = F_k - F_{k-1}
        gU += term(2.0 * r_du)
        gU[:-1] -= 2.0 * r_du[1:]
        # dynamics
        gX[1:] += term(y)
        gX[1:N] -= term(np.einsum("kji,kj->ki", A[1:], y[1:]))
        gU -= term(np.einsum("kji,kj->ki", B, y))
        feas = [np.abs(val["c"]).max(initial=0.0), np.abs(val["x0_dev"]).max(initial=0.0)]
        comp, dual_feas = [0.0], [0.0]
        box = self._box()
        if box is not None:
            mu_hi, mu_lo = duals["box_hi"], duals["box_lo"]
            u_hi, u_lo = box
            gU += term(mu_hi) - term(mu_lo)
            feas.append(max(0.0, -u_hi.min(), -u_lo.min()))
            comp.append(max(np.abs(mu_hi * u_hi).max(), np.abs(mu_lo * u_lo).max()))
            dual_feas.append(max(0.0, -mu_hi.min(), -mu_lo.min()))
        w = self.slack_weight
        if self.n_state_rows:
            mu, rows = duals["state_rows"], par["x_rows"].value  # rows = bound - h'x
            gX[1:] += term(mu @ H)
            s = np.maximum(0.0, -rows)
            comp += [np.abs(mu * np.maximum(0.0, rows)).max(), np.abs((w - mu) * s).max()]
            dual_feas.append(max(0.0, -mu.min(), (mu - w).max()))
        if self.n_obs:
            g = par["g"].value
            rows = {0: par["n_x"].value, 1: par["n_y"].value}  # coefficients by state
            if self.obstacle_form == "vo_cone":
                rows = {2 + i: par[key].value for i, key in enumerate(_VO_CONE_ROWS)}
            if self.obstacle_form in ("penalty", "vo_point"):  # d/dx of sum (g - n'dx)_+^2
                weight = 2.0 * np.maximum(0.0, g)
                for i, coef in rows.items():
                    gX[1:, i] -= term(np.sum(weight * coef, axis=0))
            else:  # rows g - s - n'dx <= 0
                mu = duals["obstacles"]
                for i, coef in rows.items():
                    gX[1:, i] -= term(np.sum(mu * coef, axis=0))
                s = np.maximum(0.0, g)
                comp += [np.abs(mu * np.maximum(0.0, -g)).max(), np.abs((w - mu) * s).max()]
                dual_feas.append(max(0.0, -mu.min(), (mu - w).max()))
        if self.terminal_slack is not None:
            mu = float(duals["terminal"])
            e = par["xi_err"].value
            n = float(np.sqrt(max(e @ self.P_f @ e, 0.0)))
            if n > 0.0:
                grad = term(mu * (self.P_f @ e) / n)
                gX[N] += grad[:NX]
                gU[N - 1] += grad[NX:]
            sqrt_alpha = float(par["sqrt_alpha"].value)
            s = max(0.0, n - sqrt_alpha)
            w_T = self.terminal_slack_weight
            comp += [abs(mu * max(0.0, sqrt_alpha - n)), abs((w_T - mu) * s)]
            dual_feas.append(max(0.0, -mu, mu - w_T))
        stat = max(np.abs(gX[1:]).max(), np.abs(gU).max())
        #: the parts of the last residual (for diagnosis)
        self.kkt_parts = {"stationarity_x": float(np.abs(gX[1:]).max()),
                          "stationarity_F": float(np.abs(gU).max()),
                          "feasibility": float(max(feas)), "complementarity": float(max(comp)),
                          "dual_feasibility": float(max(dual_feas))}
        return float(max(stat, max(feas), max(comp), max(dual_feas))), float(max(sizes))

    def parameters(self) -> list[cp.Parameter]:
        """All parameters of the problem, flat."""
        return list(self.problem.parameters())
