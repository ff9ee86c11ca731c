r"""Fast path: one persistent Clarabel solver fed through cvxpy's parameter-to-data map.

``problem.solve(solver=cp.CLARABEL)`` re-applies the parameters to the compiled cone program,
builds a **new** Clarabel solver (equilibration, symbolic factorisation, allocations) and
inverts the reduction chain at every call. The subproblem of the SQP
(:mod:`pmpc_edu.mpc.subproblem`) has a fixed structure, so all of that except the numbers
can be done once:

1. after the first compilation take cvxpy's parametric cone program
   (``problem._cache.param_prog``, a ``ParamConeProg``). Its condensed maps give, for a
   parameter vector :math:`p` (every parameter value flattened, plus a trailing 1),

   .. math:: \mathrm{vals}(P) = R_P\,p,\quad (q, q_0) = R_q\,p,\quad
             \mathrm{vals}(A) = R_A\,p,\quad b = R_b\,p

   for a sparsity pattern that is fixed by the structure (an entry that is zero for the
   current values stays an explicit zero). These maps are stacked into **one** sparse matrix,
   so the data of a solve is one sparse mat-vec;
2. keep one ``clarabel.DefaultSolver`` with presolve and zero-dropping off and, at every solve,
   overwrite its data in place with ``solver.update(P=, q=, A=, b=)`` (value vectors for the
   fixed pattern), then ``solver.solve()``;
3. map the primal solution back to the cvxpy variables, and (optionally) the dual solution
   back to the constraints' ``dual_value``, by fixed index arrays (found once by pushing probe
   vectors through cvxpy's own inversion of the reduction chain), set the problem's value and
   status, and map Clarabel's status to cvxpy's name with cvxpy's table.

The first solve(s) are checked against ``ParamConeProg.apply_parameters(keep_zeros=True)``
(pattern and values), which is what the cvxpy path hands to Clarabel. If the problem is
recompiled or Clarabel refuses an update, the solver is rebuilt and counted (``n_rebuilds``).
Dual values are written back for the constraints named at construction (the SQP reads the
multipliers for its KKT residual, :eq:`eq-kkt-residual`), with cvxpy's sign convention.

This reads cvxpy internals (``ParamConeProg.reduced_A / reduced_P / q``; written against cvxpy
1.9.3 and Clarabel 0.11.1); the check above fails loudly if they change meaning.
"""

from __future__ import annotations

import copy
import time

import clarabel
import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from cvxpy import settings as cps
from cvxpy.cvxcore.python import canonInterface
from cvxpy.reductions.solution import Solution
from cvxpy.reductions.solvers import utilities
from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import CLARABEL, dims_to_solver_cones
from cvxpy.reductions.solvers.conic_solvers.conic_solver import ConicSolver

from .elimination import Elimination

__all__ = ["PersistentPath", "ClarabelFastPath", "DataMap", "STATUS_MAP", "SOLVER_ERROR_MESSAGE",
           "other_cones"]

#: Clarabel status -> cvxpy status, cvxpy's own table (``CLARABEL.STATUS_MAP``).
STATUS_MAP = dict(CLARABEL.STATUS_MAP)
#: The text of cvxpy's SolverError for a failed Clarabel solve (the controller reports it).
SOLVER_ERROR_MESSAGE = (
    "Solver 'CLARABEL' failed. Try another solver, or solve with verbose=True for more "
    "information."
)
#: Settings the persistent solver needs for in-place data updates.
_UPDATE_SETTINGS = {"presolve_enable": False, "input_sparse_dropzeros": False}


def other_cones(dims) -> dict:
    """The cones of cvxpy's cone dimensions ``dims`` beyond equalities and inequalities, by
    name, with their row counts (empty for a QP)."""
    rows = {"second-order": sum(dims.soc), "exponential": dims.exp,
            "semidefinite": len(dims.psd), "power": len(dims.p3d)}
    return {name: count for name, count in rows.items() if count}


def _pattern_key(M) -> tuple:
    """(shape, indptr bytes, indices bytes) of a CSC matrix: equal keys = equal patterns."""
    return (M.shape, np.asarray(M.indptr, np.int64).tobytes(),
            np.asarray(M.indices, np.int64).tobytes())


class DataMap:
    """Stacked linear map from the parameter vector to Clarabel's data (P triu, q, A, b).

    ``R @ p`` gives ``[vals(P) (nP), q (n), q_0 (1), vals(A) (nA), b (m)]``; ``P`` and ``A``
    are CSC patterns (upper triangle of P, ``A`` in Clarabel's sign ``A x + s = b``).
    """

    def __init__(self, pp):
        n = pp.x.size
        pp.reduced_A.cache()
        RA, (idx_a, ptr_a, (m, ncol)) = pp.reduced_A.reduced_mat, pp.reduced_A.problem_data_index
        if ncol != n + 1:
            raise RuntimeError(f"unexpected cone-program layout: {ncol} columns for n = {n}")
        RA = sp.csr_array(RA)
        n_a = int(ptr_a[n])  # entries of the n variable columns; the rest are b's
        self.A = sp.csc_array((np.zeros(n_a), idx_a[:n_a], ptr_a[: n + 1]), shape=(m, n))
        sel_b = sp.csr_array(
            (np.ones(len(idx_a) - n_a), (idx_a[n_a:], np.arange(len(idx_a) - n_a))),
            shape=(m, len(idx_a) - n_a),
        )
        blocks_P, self.P = self._upper_P(pp, n)
        Rq = sp.csr_array(pp.q)
        self.R = sp.csr_array(sp.vstack([blocks_P, Rq, -RA[:n_a], sel_b @ RA[n_a:]]))
        nP, nA = self.P.nnz, n_a
        self.slices = {"P": slice(0, nP), "q": slice(nP, nP + n), "q0": nP + n,
                       "A": slice(nP + n + 1, nP + n + 1 + nA),
                       "b": slice(nP + n + 1 + nA, nP + n + 1 + nA + m)}
        self.n, self.m = n, m
        #: equality rows (cvxpy's zero cone, first); the parameter vector's constant column
        self.n_eq = int(pp.cone_dims.zero)
        self.const_col = int(pp.param_id_to_col[canonInterface.lo.CONSTANT_ID])

    @staticmethod
    def _upper_P(pp, n):
        """Rows of the P map for the upper triangle, in CSC order, and that pattern."""
        if pp.P is None:
            return sp.csr_array((0, pp.total_param_size + 1)), sp.csc_array((n, n))
        pp.reduced_P.cache()
        RP, index = pp.reduced_P.reduced_mat, pp.reduced_P.problem_data_index
        if index is None:
            return sp.csr_array((0, pp.total_param_size + 1)), sp.csc_array((n, n))
        idx, ptr, shape = index
        cols = np.repeat(np.arange(shape[1]), np.diff(ptr))
        keep = np.flatnonzero(idx <= cols)  # CSC order with rows sorted is preserved
        counts = np.bincount(cols[keep], minlength=n)
        ptr_u = np.concatenate([[0], np.cumsum(counts)])
        P = sp.csc_array((np.zeros(keep.size), idx[keep], ptr_u), shape=(n, n))
        return sp.csr_array(RP)[keep], P

    def apply(self, p):
        """(P_vals, q, q0, A_vals, b) for the parameter vector p."""
        v = self.R @ p
        s = self.slices
        return v[s["P"]], v[s["q"]], float(v[s["q0"]]), v[s["A"]], v[s["b"]]

    def matrices(self, P_vals, A_vals):
        """CSC matrices of the fixed patterns with the given values."""
        P = sp.csc_array((P_vals, self.P.indices, self.P.indptr), shape=self.P.shape)
        A = sp.csc_array((A_vals, self.A.indices, self.A.indptr), shape=self.A.shape)
        return P, A


class PersistentPath:
    """What every persistent solver of a compiled DPP ``problem`` shares: cvxpy's parametric
    cone program, the :class:`DataMap` from the parameter vector to the solver data, the fixed
    index arrays from the solver's ``x`` back to the cvxpy variables, the check of the data
    against cvxpy's own, and the write-back of a solution (value, status, variables) as
    ``Problem.unpack`` would do it. A subclass adds one solver (:class:`ClarabelFastPath`, the
    QP solvers of :mod:`pmpc_edu.mpc.qpsolvers`).

    Parameters
    ----------
    problem : cvxpy.Problem
        A DPP problem; it is compiled (for Clarabel's conic form) here if it was not already.
    variables : list of cvxpy.Variable or None
        Variables whose ``.value`` is written after each solve (default: all of the problem's).
    settings : dict or None
        The solver's settings.
    verify : int
        Number of solves (from the first) whose data are checked against cvxpy's own
        ``apply_parameters(keep_zeros=True)``: same sparsity pattern, same values.
    constraints : list of cvxpy.Constraint or None
        Constraints of the problem whose ``dual_value`` is written after each solve (as
        ``problem.solve`` writes it); default none.
    eliminate : bool
        Hand the solver a QP (equality and inequality rows only) with its row-defined
        variables (cvxpy's auxiliary variables of ``sum_squares``) eliminated,
        :class:`~pmpc_edu.mpc.elimination.Elimination` (default); the variables,
        multipliers and value written back are the full program's. A program with cones
        (the terminal set) is solved as cvxpy compiled it: Clarabel's stopping rules are
        relative to the data's norms, which the elimination changes, and on a small cone
        program the eliminated answer was measured 3.5e-5 from a tight solve where cvxpy's
        program's was 1.1e-6 (same settings; ``tests/test_elimination.py``).

    Attributes
    ----------
    n_rebuilds : int
        Solvers rebuilt after the first (recompilation or a refused update); 0 in a normal loop.
    n_solves : int
    status : str
        cvxpy status of the last solve. ``value``: its objective value (problem.value).
    x, z : numpy.ndarray or None
        The last solution of cvxpy's cone program (the full one, also when the solver got
        the eliminated program): primal ``x`` and conic dual ``z`` (``A x + s = b``, ``z`` in
        the dual cone; None where the solver gives no multipliers, and both None after a
        solve without a solution).
    """

    def __init__(self, problem: cp.Problem, variables=None, settings: dict | None = None, *,
                 verify: int = 1, constraints=None, eliminate: bool = True):
        if not isinstance(problem, cp.Problem):
            raise ValueError(f"problem must be a cvxpy.Problem, got {type(problem).__name__}")
        if not problem.is_dcp(dpp=True):
            raise ValueError("problem must be DPP (problem.is_dcp(dpp=True)) for a fixed map")
        self.problem = problem
        self.variables = list(problem.variables() if variables is None else variables)
        known = {v.id for v in problem.variables()}
        for v in self.variables:
            if not isinstance(v, cp.Variable) or v.id not in known:
                raise ValueError(f"variables must be Variables of the problem, got {v!r}")
        if settings is not None and not isinstance(settings, dict):
            raise ValueError(f"settings must be a dict or None, got {settings!r}")
        self.constraints = list(constraints or [])
        known = {c.id for c in problem.constraints}
        for c in self.constraints:
            if getattr(c, "id", None) not in known:
                raise ValueError(f"constraints must be constraints of the problem, got {c!r}")
        self.settings = dict(settings or {})
        if not isinstance(eliminate, bool):
            raise ValueError(f"eliminate must be True or False, got {eliminate!r}")
        self.eliminate = eliminate
        self.verify = int(verify)
        if self.verify < 0:
            raise ValueError(f"verify must be an int >= 0, got {verify!r}")
        self.n_rebuilds, self.n_solves, self.n_retries = 0, 0, 0
        self.status, self.value = None, None
        self.x = self.z = None  # the cone program's primal and conic dual of the last solve
        self.timings: dict = {}
        self._solver = None
        self._pp = None
        if all(p.value is not None for p in problem.parameters()):
            self._compile()  # else at the first solve (cvxpy compiles with values set)

    # ------------------------------------------------------------------ set-up
    def _compile(self) -> None:
        """Take the parametric cone program, build the data map and the variable map."""
        problem = self.problem
        _, chain, inverse_data = problem.get_problem_data(cp.CLARABEL)
        pp = problem._cache.param_prog
        if pp is None:
            raise ValueError("problem has no cached parametric program (is it DPP?)")
        mine = {p.id for p in problem.parameters()}
        if not set(pp.id_to_param) <= mine | {canonInterface.lo.CONSTANT_ID}:
            raise ValueError("the fast path needs parameters that enter the cone program as is")
        self._check_cones(pp.cone_dims)
        self._pp, self._chain = pp, chain
        self._data_map = DataMap(pp)  # cvxpy's program, as problem.solve hands it over
        self._map = self._data_map  # what the solver gets
        if self.eliminate and not other_cones(pp.cone_dims):
            reduced = Elimination(self._data_map)
            if reduced.k:
                self._map = reduced
        self._pvec = self._parameter_slots(pp)
        self._data_cones = dims_to_solver_cones(pp.cone_dims)
        solver_dims = copy.copy(pp.cone_dims)
        solver_dims.zero = self._map.n_eq
        self._cones = dims_to_solver_cones(solver_dims)
        self._index = self._variable_index(pp, chain, inverse_data)
        self._dual_index = self._constraint_index(chain, inverse_data)
        self._solver = None
        self._checks_left = self.verify

    def _check_cones(self, dims) -> None:
        """Refuse cones the solver cannot take (ValueError); every cone is fine here."""

    def _variable_index(self, pp, chain, inverse_data) -> list:
        """Index arrays x[idx] -> variable value, found by inverting probe vectors through
        cvxpy's reduction chain (all but the solver) and checked with a second probe."""
        n = pp.x.size
        probes = [1.0 + np.arange(n), 2.0 + 3.0 * np.arange(n)]
        recovered = []
        for probe in probes:
            sol = Solution(cps.OPTIMAL, 0.0, {pp.x.id: probe.copy()}, {}, {})
            for red, inv in reversed(list(zip(chain.reductions, inverse_data, strict=True))[:-1]):
                sol = red.invert(sol, inv)
            recovered.append(sol.primal_vars)
        index = []
        for v in self.variables:
            val = np.asarray(recovered[0].get(v.id), float)
            idx = np.rint(val - 1.0).astype(np.int64)
            if (val.shape != v.shape or np.any(idx < 0) or np.any(idx >= n)
                    or not np.array_equal(np.asarray(recovered[1][v.id]), probes[1][idx])):
                raise ValueError(f"variable {v.name()} is not a plain selection of the solver's "
                                 "x (diag/symmetric/sparse variables are not supported)")
            index.append((v, idx, bool(v.attributes.get("nonneg") or v.attributes.get("nonpos")
                                       or v.attributes.get("bounds") is not None)))
        return index

    def _constraint_index(self, chain, inverse_data) -> list:
        """Index arrays and signs z[idx] * sign -> constraint dual, found by inverting probe
        vectors through the whole chain (the solver's inversion included) and checked with a
        second probe."""
        if not self.constraints:
            return []
        m = self._data_map.m
        probes = [1.0 + np.arange(m), 2.0 + 3.0 * np.arange(m)]
        recovered = []
        steps = list(zip(chain.reductions, inverse_data, strict=True))
        solver_inv = steps[-1][1]
        zero = solver_inv[ConicSolver.DIMS].zero
        for probe in probes:  # what CLARABEL.invert does with z, then the rest of the chain
            duals = utilities.get_dual_values(probe[:zero], utilities.extract_dual_value,
                                              solver_inv[CLARABEL.EQ_CONSTR])
            duals |= utilities.get_dual_values(probe[zero:], utilities.extract_dual_value,
                                               solver_inv[CLARABEL.NEQ_CONSTR])
            sol = Solution(cps.OPTIMAL, 0.0,
                           {solver_inv[CLARABEL.VAR_ID]: np.zeros(self._data_map.n)},
                           duals, {})
            for red, inv in reversed(steps[:-1]):
                sol = red.invert(sol, inv)
            recovered.append(sol.dual_vars)
        index = []
        for c in self.constraints:
            val = recovered[0].get(c.id)
            if val is None:
                raise ValueError(f"constraint {c} has no dual in the cone program")
            val = np.asarray(val, float)
            sign = np.where(val < 0, -1.0, 1.0)
            idx = np.rint(np.abs(val) - 1.0).astype(np.int64)
            second = sign * probes[1][np.clip(idx, 0, m - 1)]
            if (np.any(idx < 0) or np.any(idx >= m)
                    or not np.allclose(np.asarray(recovered[1][c.id], float), second)):
                raise ValueError(f"the dual of constraint {c} is not a plain selection of z")
            index.append((c, idx, sign))
        return index

    def rebuild(self) -> None:
        """Recompile the maps and drop the solver (next solve builds a new one); counted."""
        self._compile()
        self.n_rebuilds += 1

    def _prepare(self):
        """Compile or follow a recompilation, run the pending data checks, and return the data
        ``(P_vals, q, q0, A_vals, b)`` of the current parameter values."""
        if self._pp is None:
            self._compile()
        elif self.problem._cache.param_prog is not self._pp:  # recompiled behind our back
            self.rebuild()
        if self._checks_left > 0:
            self.check_data()
            self._checks_left -= 1
        return self._map.apply(self.parameter_vector())

    @property
    def elimination(self):
        """The :class:`~pmpc_edu.mpc.elimination.Elimination` between cvxpy's program and the
        solver's (None when the solver gets cvxpy's program as it is)."""
        if self._pp is None:
            self._compile()
        return None if self._map is self._data_map else self._map

    @property
    def cone_dims(self):
        """cvxpy's cone dimensions of the compiled program (``zero`` equality rows first,
        then ``nonneg`` inequality rows, then cones)."""
        if self._pp is None:
            self._compile()
        return self._pp.cone_dims

    # ------------------------------------------------------------------ data
    def parameter_vector(self) -> np.ndarray:
        """The flattened parameter vector p (total_param_size + 1,) of the current values
        (cvxpy's ``get_parameter_vector``: each value in column-major order at its column,
        the constant 1 at its own), written into one vector allocated at compilation through
        a column-major view per parameter; a copy is returned."""
        if self._pp is None:
            self._compile()
        vec, slots = self._pvec
        for param, view in slots:
            value = param.value
            if value is None:
                raise ValueError(f"parameter {param.name()} has no value")
            view[...] = value
        return vec.copy()

    @staticmethod
    def _parameter_slots(pp) -> tuple:
        """The parameter vector (with the constant set) and, per parameter, a view of its
        columns in the parameter's shape, column-major (how cvxpy flattens it)."""
        vec = np.zeros(pp.total_param_size + 1)
        slots = []
        for pid, col in pp.param_id_to_col.items():
            if pid == canonInterface.lo.CONSTANT_ID:
                vec[col] = 1.0
                continue
            param = pp.id_to_param[pid]
            size = pp.param_id_to_size[pid]
            slots.append((param, vec[col:col + size].reshape(param.shape, order="F")))
        if not pp.total_param_size:  # cvxpy's vector is then the constant alone
            vec[:] = 1.0
        return vec, slots

    def data(self) -> dict:
        """cvxpy's cone program for the current parameter values, as ``problem.solve`` hands
        it to Clarabel (the full program, before any elimination): ``P`` (upper triangle,
        CSC), ``q``, ``A``, ``b``, ``cones``, and ``q0`` (the objective's constant)."""
        P_vals, q, q0, A_vals, b = self._data_map.apply(self.parameter_vector())
        P, A = self._data_map.matrices(P_vals, A_vals)
        return {"P": P, "q": q, "A": A, "b": b, "q0": q0, "cones": self._data_cones}

    def check_data(self, rtol: float = 1e-12) -> None:
        """Compare the map's data with ``apply_parameters(keep_zeros=True)`` (what the cvxpy
        path gives Clarabel): identical patterns and values, else :class:`RuntimeError`."""
        mine = self.data()
        pp = self._pp
        saved = [(r, r.mapping_nonzero) for r in (pp.reduced_A, pp.reduced_P)]
        try:
            P, q, q0, A, b = pp.apply_parameters(quad_obj=True, keep_zeros=True)
        finally:  # keep_zeros is cached in the program: do not change the cvxpy path's work
            for reduced, mapping in saved:
                reduced.mapping_nonzero = mapping
        ref = {"P": sp.triu(P).tocsc(), "A": sp.csc_array(-A)}
        for name in ("P", "A"):
            ref[name].sort_indices()
            if _pattern_key(ref[name]) != _pattern_key(mine[name]):
                raise RuntimeError(f"sparsity pattern of {name} differs from cvxpy's")
            scale = max(1.0, float(np.max(np.abs(ref[name].data), initial=0.0)))
            if not np.allclose(mine[name].data, ref[name].data, rtol=rtol, atol=rtol * scale):
                raise RuntimeError(f"values of {name} differ from cvxpy's")
        for name, a, c in (("q", mine["q"], q), ("b", mine["b"], b), ("q0", mine["q0"], q0)):
            if not np.allclose(a, c, rtol=rtol, atol=rtol * max(1.0, np.max(np.abs(c)))):
                raise RuntimeError(f"values of {name} differ from cvxpy's")

    # ------------------------------------------------------------------ results
    def _csc(self, P_vals, q, A_vals, b):
        P, A = self._map.matrices(P_vals, A_vals)
        return P, q, A, b

    def _write_solution(self, status, x, value, z=None) -> None:
        """Variables, value and status of the problem, as ``Problem.unpack`` would set them:
        ``x`` (the solver's primal vector) and ``value`` (objective with its constant) when a
        solution is present, cleared variables and +-inf when infeasible or unbounded, nothing
        touched on a solver error (cvxpy raises before unpacking)."""
        if status in cps.SOLUTION_PRESENT:
            if self._map is not self._data_map:  # a solution of the reduced program
                x, z = self._map.expand(x, z)
            x = np.asarray(x, float)
            self.x, self.z = x, None if z is None else np.asarray(z, float)
            for v, idx, project in self._index:
                val = x[idx]
                v.save_value(v.project(val) if project else val)
            z = None if z is None else np.asarray(z, float)
            for c, idx, sign in self._dual_index:  # conic duals z (A x + s = b, z in K*)
                c.save_dual_value(None if z is None else sign * z[idx])
        elif status in cps.INF_OR_UNB:
            self.x = self.z = None
            for v, _, _ in self._index:
                v.save_value(None)
            for c, _, _ in self._dual_index:
                c.save_dual_value(None)
            value = np.inf if status in (cps.INFEASIBLE, cps.INFEASIBLE_INACCURATE) else -np.inf
        else:  # solver_error: cvxpy raises before unpacking and leaves the problem as it was
            self.x = self.z = None
            self.status, self.value = status, None
            return
        self.status, self.value = status, value
        self.problem._value = value  # what Problem.unpack writes (cvxpy private attributes)
        self.problem._status = status


class ClarabelFastPath(PersistentPath):
    """Solve a compiled DPP ``problem`` with one persistent Clarabel solver.

    Parameters
    ----------
    problem : cvxpy.Problem
        A DPP problem; it is compiled for Clarabel here if it was not already.
    variables : list of cvxpy.Variable or None
        Variables whose ``.value`` is written after each solve (default: all of the problem's).
    settings : dict or None
        Clarabel settings (the keyword arguments one would pass to ``problem.solve``, e.g.
        ``{"max_iter": 50}``); ``verbose`` defaults to False. ``presolve_enable`` and
        ``input_sparse_dropzeros`` are forced to False (needed by ``update``).
    verify : int
        Number of solves (from the first) whose data are checked against cvxpy's own
        ``apply_parameters(keep_zeros=True)``: same sparsity pattern, same values.

    Attributes
    ----------
    n_rebuilds : int
        Solvers rebuilt after the first (recompilation or a refused update); 0 in a normal loop.
    n_solves : int
    status : str
        cvxpy status of the last solve. ``value``: its objective value (problem.value).
    result : clarabel.DefaultSolution
        Clarabel's last solution object.
    timings : dict
        Wall times [s] of the last solve's phases: ``data`` (parameter vector and map),
        ``update``, ``solve`` (``solver.solve()`` alone: the floor), ``unpack``; ``solver`` is
        Clarabel's own ``solve_time`` (it includes the set-up time of the construction);
        ``solve_cpu`` is the process CPU time of ``solve()``.
    """

    def __init__(self, problem: cp.Problem, variables=None, settings: dict | None = None, *,
                 verify: int = 1, constraints=None, eliminate: bool = True):
        self._accept_unknown = bool((settings or {}).get(CLARABEL.ACCEPT_UNKNOWN, False))
        #: also record the solve's process CPU time in ``timings["solve_cpu"]`` (for benchmarks;
        #: ``time.process_time`` is a system call that costs up to ~1 ms on a loaded machine)
        self.measure_cpu = False
        self.result = None
        super().__init__(problem, variables, settings, verify=verify, constraints=constraints,
                         eliminate=eliminate)

    def _clarabel_settings(self):
        opts = dict(self.settings)
        verbose = bool(opts.pop("verbose", False))
        for key, val in _UPDATE_SETTINGS.items():
            if opts.get(key, val) != val:
                raise ValueError(f"settings[{key!r}] must be {val} for in-place data updates")
            opts[key] = val
        return CLARABEL.parse_solver_opts(verbose, opts)

    def _new_solver(self, P, q, A, b) -> None:
        self._solver = clarabel.DefaultSolver(P, q, A, b, self._cones, self._clarabel_settings())
        if not self._solver.is_data_update_allowed():  # pragma: no cover - settings forced
            raise RuntimeError("Clarabel refuses data updates with these settings")

    # ------------------------------------------------------------------ solve
    def solve(self) -> tuple[str, float]:
        """Solve with the current parameter values.

        Returns
        -------
        status : str
            cvxpy's name (``"optimal"``, ``"optimal_inaccurate"``, ``"infeasible"``,
            ``"user_limit"``, ``"solver_error"``, ...).
        solve_time : float
            Wall time [s] of the solver's work on this data: ``update`` + ``solve()``. (The
            persistent solver's own ``solve_time`` keeps adding the set-up time of its
            construction, so it is recorded in :attr:`timings` but not returned.)
        """
        t0 = time.perf_counter()
        P_vals, q, q0, A_vals, b = self._prepare()
        t1 = time.perf_counter()
        fresh = self._solver is None
        if fresh:
            self._new_solver(*self._csc(P_vals, q, A_vals, b))
        else:
            try:
                self._solver.update(P=P_vals, q=q, A=A_vals, b=b)
            except Exception:  # pattern or dimensions refused: rebuild once
                self.n_rebuilds += 1
                self._new_solver(*self._csc(P_vals, q, A_vals, b))
                fresh = True
        t2 = time.perf_counter()
        c2 = time.process_time() if self.measure_cpu else 0.0
        res = self._solver.solve()
        if not fresh and self._status(res) not in (cps.OPTIMAL, cps.INFEASIBLE, cps.UNBOUNDED,
                                                    cps.USER_LIMIT):
            # An updated solver keeps the equilibration computed for its first data; on a hard
            # instance that can end "inaccurate" where a fresh solve (what problem.solve does)
            # succeeds. Retry once from scratch, counted in n_retries (not when the solver was
            # built for this very solve, and not on a user limit: the result would repeat).
            self.n_retries += 1
            self._new_solver(*self._csc(P_vals, q, A_vals, b))
            res = self._solver.solve()
        t3 = time.perf_counter()
        c3 = time.process_time() if self.measure_cpu else 0.0
        self.n_solves += 1
        self.result = res
        status = self._status(res)
        self._unpack(res, status, q0)
        t4 = time.perf_counter()
        self.timings = {"data": t1 - t0, "update": t2 - t1, "solve": t3 - t2,
                        "unpack": t4 - t3, "solver": float(res.solve_time), "solve_cpu": c3 - c2}
        return status, t3 - t1

    def _status(self, res) -> str:
        """Clarabel status -> cvxpy name, as ``CLARABEL.invert`` does."""
        name = str(res.status)
        if (name == "InsufficientProgress" and self._accept_unknown and res.x is not None
                and res.z is not None):
            return cps.OPTIMAL_INACCURATE
        return STATUS_MAP.get(name, cps.SOLVER_ERROR)

    def _unpack(self, res, status, q0) -> None:
        """Variables, value and status of the problem, as ``Problem.unpack`` would set them."""
        value = float(res.obj_val) + q0 if status in cps.SOLUTION_PRESENT else None
        self._write_solution(status, res.x, value, res.z)
