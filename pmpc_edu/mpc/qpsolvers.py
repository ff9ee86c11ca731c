r"""Persistent QP solvers (OSQP, DAQP, PIQP) fed through the compiled parameter map.

Every solver here shares with :class:`~pmpc_edu.mpc.fastpath.ClarabelFastPath` (through
:class:`~pmpc_edu.mpc.fastpath.PersistentPath`) cvxpy's parametric cone program, the
:class:`~pmpc_edu.mpc.fastpath.DataMap` from the parameter vector to the data and the index
arrays back to the variables. Clarabel's data read as a QP: with ``z`` equality rows first
(cvxpy's zero cone) and the inequality rows after them (the nonnegative cone,
:math:`A x + s = b`, :math:`s \ge 0`),

.. math:: \min_x \tfrac12 x^T P x + q^T x + q_0 \quad\text{s.t.}\quad
          A_{1:z}\,x = b_{1:z},\quad A_{z+1:m}\,x \le b_{z+1:m}.

The sparsity pattern is fixed, so each solver is set up once and its data are overwritten in
place at every solve. Where the solver takes a warm start it starts from the nominal plan
(a zero step: the variables are deviations from the nominal) with the previous solution's
multipliers (OSQP), or from the previous active set (DAQP); the interior point (PIQP) starts
cold. A problem with other cones (the second-order cone of the terminal set) is
not a QP: it is refused with a :class:`ValueError` when the solver is bound to it.

The solvers' statuses map to cvxpy's names with cvxpy's own tables (``OSQP.STATUS_MAP``, ...);
the objective value is computed from the data (the same formula for every solver).
Each solver is optional: :data:`AVAILABLE` lists the ones importable here.
"""

from __future__ import annotations

import importlib.util
import time

import numpy as np
import scipy.sparse as sp
from cvxpy import settings as cps

from .fastpath import PersistentPath, other_cones

__all__ = ["QPPath", "OSQPPath", "DAQPPath", "PIQPPath", "AVAILABLE", "PATHS"]

_INF = 1e30  # "no bound" for the solvers that want a finite number


def _csc32(M) -> sp.csc_matrix:
    """A scipy csc_matrix with int32 indices (what OSQP's bindings take)."""
    M = sp.csc_matrix(M)
    M.indices = M.indices.astype(np.int32)
    M.indptr = M.indptr.astype(np.int32)
    return M


def _value_index(pattern: sp.csc_array, rows) -> tuple[sp.csc_array, np.ndarray]:
    """The rows ``rows`` of a CSC pattern and, for their entries in CSC order, the positions
    of those entries in the full pattern's value vector."""
    marked = sp.csc_array((np.arange(1, pattern.nnz + 1, dtype=float), pattern.indices,
                           pattern.indptr), shape=pattern.shape)
    sub = sp.csc_array(marked[rows])
    sub.sort_indices()
    return sub, np.rint(sub.data).astype(np.int64) - 1


class QPPath(PersistentPath):
    """A persistent QP solver over a compiled DPP problem (abstract: one subclass a solver).

    Parameters
    ----------
    problem, variables, verify :
        As for :class:`~pmpc_edu.mpc.fastpath.PersistentPath`.
    settings : dict or None
        The solver's own settings (names as the solver spells them), on top of
        :attr:`DEFAULTS`; an unknown name is refused when the solver is built.

    Attributes
    ----------
    solver_status : str or None
        The solver's own status of the last solve. ``iterations``: its iterations.
    timings : dict
        Wall times [s] of the last solve: ``data`` (parameter vector and map), ``update``
        (data into the solver), ``solve`` (the solver alone), ``unpack``.
    """

    #: Short name (the backend's).
    name = ""
    #: The Python module the solver needs.
    module = ""
    #: Settings used unless the caller sets them.
    DEFAULTS: dict = {}

    def __init__(self, problem, variables=None, settings: dict | None = None, *,
                 verify: int = 1, constraints=None, eliminate: bool = True):
        self.solver_status, self.iterations = None, None
        self._warm = None
        self._z = None  # the last solve's multipliers (conic convention), where known
        super().__init__(problem, variables, settings, verify=verify, constraints=constraints,
                         eliminate=eliminate)

    # ------------------------------------------------------------------ set-up
    def _check_cones(self, dims) -> None:
        present = other_cones(dims)
        if present:
            raise ValueError(
                f"backend {self.name!r} solves QPs only; this problem has "
                f"{', '.join(f'{k} cones ({v} rows)' for k, v in present.items())} "
                "(the terminal set is a second-order cone: use backend 'clarabel' or 'cvxpy')"
            )

    def _compile(self) -> None:
        super()._compile()
        m, z = self._map.m, self._map.n_eq
        self.n_eq, self.n_in = z, m - z
        P = self._map.P
        rows = np.asarray(P.indices, np.int64)  # the pattern in CSC order (zeros kept)
        cols = np.repeat(np.arange(P.shape[1]), np.diff(P.indptr))
        self._diag = rows == cols
        self._P_rows, self._P_cols = rows, cols
        # full symmetric P: the upper pattern plus its strict lower mirror
        marked = sp.csc_array((np.arange(1, P.nnz + 1, dtype=float), P.indices, P.indptr),
                              shape=P.shape)
        full = sp.csc_array(marked + sp.triu(marked, 1).T)
        full.sort_indices()
        self._P_full = full
        self._P_full_idx = np.rint(full.data).astype(np.int64) - 1
        self._A_eq, self._A_eq_idx = _value_index(self._map.A, slice(0, z))
        self._A_in, self._A_in_idx = _value_index(self._map.A, slice(z, m))
        self._warm = None

    @property
    def is_set_up(self) -> bool:
        """Whether the solver has been built (its first solve has run)."""
        return self._solver is not None

    def _options(self) -> dict:
        opts = {**self.DEFAULTS, **self.settings}
        opts.pop("verbose", None)
        return opts

    # ------------------------------------------------------------------ pieces for subclasses
    def full_P(self, P_vals) -> sp.csc_array:
        """The symmetric P (both triangles) with the upper-triangle values ``P_vals``."""
        F = self._P_full
        return sp.csc_array((P_vals[self._P_full_idx], F.indices, F.indptr), shape=F.shape)

    def split_A(self, A_vals):
        """(A_eq, A_in) as CSC matrices of their fixed patterns."""
        E, Ineq = self._A_eq, self._A_in
        return (sp.csc_array((A_vals[self._A_eq_idx], E.indices, E.indptr), shape=E.shape),
                sp.csc_array((A_vals[self._A_in_idx], Ineq.indices, Ineq.indptr),
                             shape=Ineq.shape))

    def objective(self, P_vals, q, q0, x) -> float:
        """0.5 x'Px + q'x + q0 from the upper-triangle values of P."""
        r, c = self._P_rows, self._P_cols
        terms = P_vals * x[r] * x[c]
        return float(np.sum(terms) - 0.5 * np.sum(terms[self._diag]) + q @ x + q0)

    def _setup(self, P_vals, q, A_vals, b) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _update(self, P_vals, q, A_vals, b) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _run(self):  # pragma: no cover - abstract
        """Solve; return (cvxpy status, solver status, iterations, x, warm-start state)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ solve
    def solve(self) -> tuple[str, float]:
        """Solve with the current parameter values.

        Returns
        -------
        status : str
            cvxpy's name (``"optimal"``, ``"optimal_inaccurate"``, ``"infeasible"``,
            ``"user_limit"``, ``"solver_error"``, ...).
        solve_time : float
            Wall time [s] of the solver's work on this data: update + solve.
        """
        t0 = time.perf_counter()
        P_vals, q, q0, A_vals, b = self._prepare()
        t1 = time.perf_counter()
        if self._solver is None:
            self._setup(P_vals, q, A_vals, b)
        else:
            self._update(P_vals, q, A_vals, b)
        t2 = time.perf_counter()
        status, raw, iters, x, warm = self._run()
        t3 = time.perf_counter()
        self.n_solves += 1
        self.solver_status, self.iterations = raw, iters
        if status in cps.SOLUTION_PRESENT:
            x = np.asarray(x, float)
            value = self.objective(P_vals, q, q0, x)
            self._warm = warm if status == cps.OPTIMAL else self._warm
        else:
            value = None
        self._write_solution(status, x, value, self._z if status in cps.SOLUTION_PRESENT else None)
        t4 = time.perf_counter()
        self.timings = {"data": t1 - t0, "update": t2 - t1, "solve": t3 - t2,
                        "unpack": t4 - t3}
        return status, t3 - t1


class OSQPPath(QPPath):
    """OSQP (operator splitting; osqp >= 1.0): ``setup`` once, then ``update(q=, l=, u=, Px=,
    Ax=)`` and ``warm_start(x=0, y=)``: the primal start is the nominal plan itself (zero step:
    the variables are deviations from the nominal, which is the shifted previous plan at a new
    sample and the last accepted iterate within one), the dual start the previous solution's
    multipliers. Measured at N = 20 on the paper scenario: the converged SQP's QPs take 75 OSQP
    iterations (median; 250 warm-started from the previous step itself, 375 cold), the
    real-time iteration's 175 either way.

    Defaults: eps_abs = eps_rel = 1e-5 with solution polishing and max_iter = 40000. Measured on
    the fixture scenarios: OSQP's own 1e-3 leaves plans up to 0.4 N off; with 1e-6 and 10000
    iterations a quarter of the solves with exact-penalty slacks (half-planes, state rows) ended
    at the iteration limit; with these settings they ended optimal, polished to within 1e-7 N
    (median) and 5e-5 N (max) of Clarabel's plans - a measurement made before the subproblem
    moved to deviation coordinates. In deviation coordinates, problems with state rows defeat
    it: in 4 s closed loops 38 of 40 ``speedbox`` QPs and 30 of 40 ``channel`` QPs end at the
    iteration limit (``user_limit``; the controller then takes its documented fallback, and
    ``tests/test_qp_backends.py`` keeps the ``short_channel`` case as an expected failure).
    The slacks of the soft rows enter the cost only linearly, a direction ADMM converges in
    slowly. Use Clarabel or PIQP for scenarios with state rows; OSQP suits the paper scenario.
    """

    name, module = "osqp", "osqp"
    DEFAULTS = {"eps_abs": 1e-5, "eps_rel": 1e-5, "polishing": True, "max_iter": 40000}

    def _bounds(self, b):
        lo = np.concatenate([b[: self.n_eq], np.full(self.n_in, -np.inf)])
        return lo, b

    def _setup(self, P_vals, q, A_vals, b) -> None:
        import osqp

        P, A = self._map.matrices(P_vals, A_vals)
        lo, up = self._bounds(b)
        self._solver = osqp.OSQP()
        self._solver.setup(_csc32(P), q, _csc32(A), lo, up, verbose=False, **self._options())

    def _update(self, P_vals, q, A_vals, b) -> None:
        lo, up = self._bounds(b)
        self._solver.update(q=q, l=lo, u=up, Px=P_vals, Ax=A_vals)
        if self._warm is not None:
            self._solver.warm_start(x=np.zeros(self._map.n), y=self._warm[1])

    def _run(self):
        from cvxpy.reductions.solvers.qp_solvers.osqp_qpif import OSQP

        res = self._solver.solve(raise_error=False)
        status = OSQP.STATUS_MAP.get(int(res.info.status_val), cps.SOLVER_ERROR)
        x = None if res.x is None else np.array(res.x)
        y = None if res.y is None else np.array(res.y)
        self._z = y  # the multipliers in the conic form's convention
        return status, str(res.info.status), int(res.info.iter), x, (x, y)


class DAQPPath(QPPath):
    """DAQP (dual active set, dense): ``Model.setup`` once, then ``update(H=, f=, A=, bupper=,
    blower=)``; the model keeps its active set from the previous solve (the warm start).

    Dense: every change of A or P refactors an n x n problem (O(n^3)); problems with more than
    ``settings["max_variables"]`` variables (default 400) are refused when binding, with the
    measured reason (the subproblem keeps the states as variables: the paper scenario's QP
    has 336 variables at N = 20 after the elimination of cvxpy's auxiliaries, 570 before; an
    update of A at 850 variables, an earlier form, took ~0.3 s).
    """

    name, module = "daqp", "daqp"
    DEFAULTS = {"max_variables": 400}

    def _compile(self) -> None:
        super()._compile()
        limit = int(self._options()["max_variables"])
        if self._map.n > limit:
            raise ValueError(
                f"backend 'daqp' is dense: this problem has {self._map.n} variables > "
                f"max_variables = {limit} (an update refactors an n x n matrix; use a sparse "
                "backend such as 'osqp' or 'piqp', or raise settings['max_variables'])"
            )
        self._sense = np.concatenate([np.full(self.n_eq, 5), np.zeros(self.n_in)]).astype(
            np.int32)
        self._last = None

    def _dense(self, P_vals, A_vals):
        H = self.full_P(P_vals).toarray()
        A = self._map.matrices(P_vals, A_vals)[1].toarray()
        return np.ascontiguousarray(H), np.ascontiguousarray(A)

    def _lower(self, b):
        return np.concatenate([b[: self.n_eq], np.full(self.n_in, -_INF)])

    def _setup(self, P_vals, q, A_vals, b) -> None:
        import daqp

        H, A = self._dense(P_vals, A_vals)
        self._solver = daqp.Model()
        opts = self._options()
        opts.pop("max_variables")
        unknown = sorted(set(opts) - set(self._solver.settings))
        if unknown:
            raise ValueError(f"settings: DAQP has no setting(s) {unknown}")
        self._solver.settings = opts
        flag = self._solver.setup(H, q, A, b.copy(), self._lower(b), self._sense)
        flag = flag[0] if isinstance(flag, tuple) else flag
        if flag < 0:
            raise RuntimeError(f"DAQP setup failed with exit flag {flag}")
        self._last = (P_vals.copy(), A_vals.copy())

    def _update(self, P_vals, q, A_vals, b) -> None:
        new_P = not np.array_equal(P_vals, self._last[0])
        new_A = not np.array_equal(A_vals, self._last[1])
        H, A = self._dense(P_vals, A_vals) if (new_P or new_A) else (None, None)
        self._solver.update(H=H if new_P else None, f=q, A=A if new_A else None,
                            bupper=b.copy(), blower=self._lower(b))
        self._last = (P_vals.copy(), A_vals.copy())

    def _run(self):
        from cvxpy.reductions.solvers.qp_solvers.daqp_qpif import DAQP

        x, _, flag, info = self._solver.solve()
        status = DAQP.STATUS_MAP.get(int(flag), cps.SOLVER_ERROR)
        lam = info.get("lam")  # the multipliers of the rows (conic convention)
        self._z = None if lam is None else np.array(lam, float)
        return status, f"exitflag {int(flag)}", int(info["iterations"]), np.array(x), None


class PIQPPath(QPPath):
    """PIQP (proximal interior point, sparse): ``setup`` once, then ``update(P=, c=, A=, b=,
    G=, h_u=)`` on the fixed patterns. (An interior point: no warm start.)"""

    name, module = "piqp", "piqp"
    #: The Ruiz scaling of the first data is kept for the updates
    #: (``preconditioner_reuse_on_update``): measured at N = 20 on the paper loop, the same
    #: iterations per QP (15 real-time, 8-9 converged) and 0.08-0.16 ms less per update. The
    #: KKT systems are solved with both the equality and the inequality rows condensed
    #: (``kkt_solver``, given by its name: a ``piqp.KKTSolver`` member): on the converged
    #: deterministic loop the same iterations and plans (to 1e-12 N) as ``sparse_ldlt``, and
    #: 8-9 % less time per QP at N = 20 and 60.
    DEFAULTS = {"eps_abs": 1e-8, "eps_rel": 1e-9, "preconditioner_reuse_on_update": True,
                "kkt_solver": "sparse_ldlt_cond"}

    def _compile(self) -> None:
        super()._compile()
        self._mats = None  # the data matrices of the new patterns, built at the next solve

    def _data(self, P_vals, A_vals):
        """(P, A_eq, A_in) as CSC matrices of the fixed patterns: built once per compilation,
        then only their values are overwritten (PIQP copies them at ``setup``/``update``)."""
        parts = ((self._P_full, P_vals[self._P_full_idx]), (self._A_eq, A_vals[self._A_eq_idx]),
                 (self._A_in, A_vals[self._A_in_idx]))
        if self._mats is None:
            self._mats = tuple(sp.csc_matrix((vals, M.indices.copy(), M.indptr.copy()),
                                             shape=M.shape) for M, vals in parts)
        else:
            for M, (_, vals) in zip(self._mats, parts, strict=True):
                M.data[:] = vals
        return self._mats

    def _setup(self, P_vals, q, A_vals, b) -> None:
        import piqp

        P, A_eq, A_in = self._data(P_vals, A_vals)
        self._solver = piqp.SparseSolver()
        self._solver.settings.verbose = False
        for key, val in self._options().items():
            if not hasattr(self._solver.settings, key):
                raise ValueError(f"settings: PIQP has no setting {key!r}")
            if key == "kkt_solver" and isinstance(val, str):
                members = piqp.KKTSolver.__members__
                if val not in members:
                    raise ValueError(f"settings: kkt_solver must be one of {list(members)}, "
                                     f"got {val!r}")
                val = members[val]
            setattr(self._solver.settings, key, val)
        z = self.n_eq
        self._solver.setup(P, q, A_eq, b[:z], A_in, None, b[z:])

    def _update(self, P_vals, q, A_vals, b) -> None:
        P, A_eq, A_in = self._data(P_vals, A_vals)
        z = self.n_eq
        self._solver.update(P=P, c=q, A=A_eq, b=b[:z], G=A_in, h_u=b[z:])

    def _run(self):
        from cvxpy.reductions.solvers.qp_solvers.piqp_qpif import PIQP

        st = self._solver.solve()
        status = PIQP.STATUS_MAP.get(st.name, cps.SOLVER_ERROR)
        res = self._solver.result
        self._z = np.concatenate([np.asarray(res.y), np.asarray(res.z_u)])
        return status, st.name, int(res.info.iter), np.array(res.x), None


#: Every QP solver here by name.
PATHS = {p.name: p for p in (OSQPPath, DAQPPath, PIQPPath)}
#: The ones whose module is importable in this environment.
AVAILABLE = {k: p for k, p in PATHS.items() if importlib.util.find_spec(p.module) is not None}
