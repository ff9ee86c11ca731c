r"""How to solve: QP backends behind one interface.

A backend solves the controller's compiled convex subproblem
(:class:`~pmpc_edu.mpc.subproblem.Subproblem`) with the parameter values written into it and
returns a :class:`QPSolution`. The cvxpy problem stays the single source of truth: every backend
solves exactly the problem cvxpy compiled.

* :class:`CvxpyBackend` — ``problem.solve(solver=CLARABEL)``: cvxpy applies the parameters,
  builds a new Clarabel solver and inverts its reduction chain at every call (the plain path).
* :class:`ClarabelBackend` — one persistent Clarabel solver driven through cvxpy's compiled
  parameter-to-data map (:class:`~pmpc_edu.mpc.fastpath.ClarabelFastPath`), the default.
* :class:`QPSolverBackend` — one persistent QP solver (OSQP, DAQP, PIQP; optional
  packages) driven through the same compiled map (:mod:`pmpc_edu.mpc.qpsolvers`),
  warm-started from the previous solution; registered in :data:`BACKENDS` when importable.
  QPs only: the terminal set's second-order cone is refused when the solver is bound.
* :class:`PairedBackend` — solves with two backends and keeps both answers (tests and benchmarks
  compare or time backends this way, without touching the controller).

Solver outcomes are data: any exception a solver raises becomes a solution with ``ok=False`` and a
status naming it, and the controller takes its documented fallback.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from . import qpsolvers
from .fastpath import SOLVER_ERROR_MESSAGE, ClarabelFastPath

__all__ = [
    "QPSolution",
    "QPBackend",
    "CvxpyBackend",
    "ClarabelBackend",
    "QPSolverBackend",
    "PairedBackend",
    "MISSING",
    "BACKENDS",
    "make_backend",
]

_OK = {"optimal"}


@dataclass(frozen=True)
class QPSolution:
    """Outcome of one QP solve.

    Attributes
    ----------
    ok : bool
        True iff the status is ``"optimal"`` and a solution is present.
    status : str
        cvxpy's status name (``optimal``, ``optimal_inaccurate``, ``infeasible``,
        ``user_limit``, ...), ``"SolverError: ..."``, or ``"<ExceptionType>: ..."`` for any
        other exception the solver raised.
    solver_status : str or None
        The solver's own status string (Clarabel's ``Solved``, ``AlmostSolved``, ...) where the
        backend exposes it.
    iterations : int or None
        Solver iterations.
    solve_time : float
        The solver's own time [s].
    wall_time : float
        Wall time of the whole call [s] (parameter mapping, solver, unpacking).
    U, dU : (N, 4) arrays or None
        Planned thrusts and increments.
    value : float
        Optimal value of the subproblem (nan without a solution).
    duals : dict or None
        Multipliers by constraint group (:meth:`~pmpc_edu.mpc.subproblem.Subproblem.duals`),
        when the backend provides them and a solution is present.
    """

    ok: bool
    status: str
    solver_status: str | None
    iterations: int | None
    solve_time: float
    wall_time: float
    U: np.ndarray | None
    dU: np.ndarray | None
    value: float
    duals: dict | None = None


def _solution(sub, status, solver_status, iterations, solve_time, tic,
              duals: bool = True) -> QPSolution:
    """Read the subproblem's variables (and multipliers) into a QPSolution."""
    ok = status in _OK and sub.U.value is not None
    U = np.array(sub.U.value) if ok else None
    dU = np.array(sub.dU.value) if ok else None
    value = float(sub.problem.value) if ok else float("nan")
    # duals=False: the backend writes no multipliers; want_duals False: nobody reads them
    duals = sub.duals() if ok and duals and getattr(sub, "want_duals", True) else None
    return QPSolution(ok, status, solver_status, iterations, float(solve_time),
                      time.perf_counter() - tic, U, dU, value, duals)


def _failure(exc: Exception, tic: float, solver_status=None) -> QPSolution:
    name = "SolverError" if isinstance(exc, cp.error.SolverError) else type(exc).__name__
    return QPSolution(False, f"{name}: {exc}", solver_status, None, 0.0,
                      time.perf_counter() - tic, None, None, float("nan"))


class QPBackend(ABC):
    """Interface: ``solve(subproblem) -> QPSolution``.

    Parameters
    ----------
    settings : dict or None
        Solver settings (keyword arguments of the solver, e.g. ``{"max_iter": 50}``).
    """

    #: Short name (``--backend`` on the command line).
    name: str = ""

    def __init__(self, settings: dict | None = None):
        if settings is not None and not isinstance(settings, dict):
            raise ValueError(f"settings must be a dict or None, got {settings!r}")
        self.settings = dict(settings or {})

    @abstractmethod
    def solve(self, subproblem) -> QPSolution:
        """Solve ``subproblem`` with its current parameter values; never raises for a solver
        failure (the status says what happened)."""


class CvxpyBackend(QPBackend):
    """``problem.solve(solver=cp.CLARABEL, **settings)``: cvxpy's own path."""

    name = "cvxpy"

    def solve(self, subproblem) -> QPSolution:
        tic = time.perf_counter()
        problem = subproblem.problem
        try:
            problem.solve(solver=cp.CLARABEL, **self.settings)
        except Exception as exc:  # recorded in the status; the controller falls back
            return _failure(exc, tic)
        stats = problem.solver_stats
        t_solve = float(stats.solve_time or 0.0) if stats is not None else 0.0
        iters = None if stats is None or stats.num_iters is None else int(stats.num_iters)
        # cvxpy does not expose Clarabel's own status string
        return _solution(subproblem, str(problem.status), None, iters, t_solve, tic)


class ClarabelBackend(QPBackend):
    """One persistent Clarabel solver per subproblem, its data updated in place
    (:class:`~pmpc_edu.mpc.fastpath.ClarabelFastPath`).

    Parameters
    ----------
    settings : dict or None
        Clarabel settings; ``presolve_enable`` and ``input_sparse_dropzeros`` are forced off.
    verify : int
        Number of first solves whose data are checked against cvxpy's own.
    eliminate : bool
        Solve the program with cvxpy's auxiliary variables eliminated
        (:class:`~pmpc_edu.mpc.elimination.Elimination`, default) or as cvxpy compiled it.

    Attributes
    ----------
    fast : ClarabelFastPath or None
        The persistent solver, built at the first solve.
    """

    name = "clarabel"

    def __init__(self, settings: dict | None = None, *, verify: int = 1, eliminate: bool = True):
        super().__init__(settings)
        self.verify, self.eliminate = verify, eliminate
        self.fast: ClarabelFastPath | None = None
        self._problem = None

    def bind(self, subproblem) -> ClarabelFastPath:
        """The persistent solver of ``subproblem`` (built on first use)."""
        if self.fast is None or self._problem is not subproblem.problem:
            self.fast = ClarabelFastPath(subproblem.problem, subproblem.variables(),
                                         self.settings, verify=self.verify,
                                         constraints=subproblem.dual_constraints()
                                         if getattr(subproblem, "want_duals", True) else None,
                                         eliminate=self.eliminate)
            self._problem = subproblem.problem
        return self.fast

    def solve(self, subproblem) -> QPSolution:
        tic = time.perf_counter()
        fast = self.bind(subproblem)
        try:
            status, t_solve = fast.solve()
        except Exception as exc:  # recorded in the status; the controller falls back
            return _failure(exc, tic)
        res = fast.result
        raw = None if res is None else str(res.status)
        if status == "solver_error":
            return QPSolution(False, f"SolverError: {SOLVER_ERROR_MESSAGE}", raw, None, 0.0,
                              time.perf_counter() - tic, None, None, float("nan"))
        iters = None if res is None else int(res.iterations)
        return _solution(subproblem, status, raw, iters, t_solve, tic)


class QPSolverBackend(QPBackend):
    """One persistent QP solver per subproblem (:class:`~pmpc_edu.mpc.qpsolvers.QPPath`),
    its data updated in place and warm-started from the previous solution.

    Parameters
    ----------
    solver : str
        A name in :data:`pmpc_edu.mpc.qpsolvers.PATHS` (``osqp``, ``daqp``, ``piqp``); its
        package must be installed.
    settings : dict or None
        The solver's own settings (on top of its defaults,
        :attr:`~pmpc_edu.mpc.qpsolvers.QPPath.DEFAULTS`).
    verify : int
        Number of first solves whose data are checked against cvxpy's own.
    eliminate : bool
        As for :class:`ClarabelBackend`.

    Raises
    ------
    ValueError
        At the first solve (binding) of a subproblem that is not a QP (the terminal set).
    """

    def __init__(self, solver: str, settings: dict | None = None, *, verify: int = 1,
                 eliminate: bool = True):
        super().__init__(settings)
        if solver not in qpsolvers.PATHS:
            raise ValueError(f"solver must be one of {sorted(qpsolvers.PATHS)}, got {solver!r}")
        if solver not in qpsolvers.AVAILABLE:
            raise ValueError(f"solver {solver!r} needs the package "
                             f"{qpsolvers.PATHS[solver].module!r} (pip install 'pmpc-edu[qp]')")
        self.name, self.verify, self.eliminate = solver, verify, eliminate
        self.fast = None
        self._problem = None

    def bind(self, subproblem):
        """The persistent solver of ``subproblem`` (built on first use; a ValueError for a
        problem the solver cannot take)."""
        if self.fast is None or self._problem is not subproblem.problem:
            cls = qpsolvers.PATHS[self.name]
            fast = cls(subproblem.problem, subproblem.variables(), self.settings,
                       verify=self.verify, constraints=subproblem.dual_constraints()
                       if getattr(subproblem, "want_duals", True) else None,
                       eliminate=self.eliminate)
            _ = fast.cone_dims  # compiles now: cones the solver cannot take are refused here
            self.fast, self._problem = fast, subproblem.problem
        return self.fast

    def solve(self, subproblem) -> QPSolution:
        tic = time.perf_counter()
        fast = self.bind(subproblem)
        set_up = fast.is_set_up
        try:
            status, t_solve = fast.solve()
        except Exception as exc:  # recorded in the status; the controller falls back
            if isinstance(exc, ValueError) and not set_up:
                raise  # the solver refused its settings when it was built: bad input, say so
            return _failure(exc, tic, fast.solver_status)
        if status == "solver_error":
            return QPSolution(False, f"SolverError: solver {self.name!r} failed "
                              f"({fast.solver_status})", fast.solver_status, fast.iterations,
                              t_solve, time.perf_counter() - tic, None, None, float("nan"))
        return _solution(subproblem, status, fast.solver_status, fast.iterations, t_solve, tic)


def _qp_backend(solver: str):
    """A QPSolverBackend factory for ``solver``, as BACKENDS holds them."""

    def make(settings: dict | None = None, **kwargs) -> QPSolverBackend:
        return QPSolverBackend(solver, settings, **kwargs)

    make.__doc__ = f"The persistent {solver} backend (:class:`QPSolverBackend`)."
    return make


class PairedBackend(QPBackend):
    """Solve with ``other`` and then with ``primary``, return the primary's solution.

    The subproblem's variables end with the primary's values. Every pair is kept in
    :attr:`log` as ``(other_solution, primary_solution)``, so a test or benchmark can compare or
    time two backends on exactly the QPs a closed loop produces.
    """

    name = "paired"

    def __init__(self, primary: QPBackend, other: QPBackend):
        super().__init__(None)
        for label, b in (("primary", primary), ("other", other)):
            if not isinstance(b, QPBackend):
                raise ValueError(f"{label} must be a QPBackend, got {b!r}")
        self.primary, self.other = primary, other
        self.log: list[tuple[QPSolution, QPSolution]] = []

    def solve(self, subproblem) -> QPSolution:
        second = self.other.solve(subproblem)
        first = self.primary.solve(subproblem)
        self.log.append((second, first))
        return first


#: Backends by name: Clarabel (default), cvxpy, and each QP solver whose package is installed.
BACKENDS = {"clarabel": ClarabelBackend, "cvxpy": CvxpyBackend,
            **{name: _qp_backend(name) for name in qpsolvers.AVAILABLE}}
#: QP solvers known but not installed here: name -> why (``pip install 'pmpc-edu[qp]'``).
MISSING = {name: f"package {p.module!r} is not installed (pip install 'pmpc-edu[qp]')"
           for name, p in qpsolvers.PATHS.items() if name not in qpsolvers.AVAILABLE}


def make_backend(backend, settings: dict | None = None) -> QPBackend:
    """A backend from a name in :data:`BACKENDS` (built with ``settings``) or an instance (used
    as it is)."""
    if isinstance(backend, QPBackend):
        return backend
    if backend in MISSING:
        raise ValueError(f"backend {backend!r} is not available: {MISSING[backend]}")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {sorted(BACKENDS)} or a QPBackend, "
                         f"got {backend!r}")
    return BACKENDS[backend](settings)
