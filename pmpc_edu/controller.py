r"""The probabilistic SQP-MPC of the paper and its "traditional NMPC" baseline — the public face.

:class:`ProbabilisticNMPC` is :class:`~pmpc_edu.mpc.sqp.SQPController` with the keyword
arguments the lessons use (``tightening``, ``mode``, ``obstacles``, ``eps``, ``terminal_set``,
``fast``), which it turns into one :class:`~pmpc_edu.mpc.formulation.Formulation`. One control
step (:meth:`~pmpc_edu.mpc.sqp.SQPController.step`) runs the stages of
:mod:`pmpc_edu.mpc.stages`:

1. roll the nonlinear RK4 model along the nominal plan (the shifted previous plan at the first
   SQP iteration) -> :math:`\bar X, \bar U`;
2. linearise the RK4 map exactly along it (:eq:`eq-rk4-jacobian`) -> :math:`A_k, B_k, c_k`;
3. propagate the covariance of the dF-augmented state with the ancillary Riccati gains
   (:eq:`eq-covariance-recursion`) -> :math:`\Sigma^\xi_k, \Sigma^u_k`;
4. tighten every constraint row by :math:`\kappa(\varepsilon)\sqrt{h^T\Sigma h}` (Cantelli by
   default, :eq:`eq-cantelli`);
5. linearise the obstacle terms about :math:`\bar X` (:eq:`eq-obstacle-hinge`);
6. write the parameters of the compiled cvxpy problem and solve it with the QP backend
   (Clarabel by default);
7. accept or reject the step by its merit; stop when :math:`\max|U - \bar U| <` ``tol`` or after
   ``max_iter`` iterations.

The traditional NMPC (``mode="traditional"``, :ref:`choice-traditional`) is the same controller
with :meth:`Formulation.traditional`: no disturbance estimate, no covariance terms, no tightening
and no input bounds.
"""

from __future__ import annotations

from .mpc.formulation import Formulation
from .mpc.sqp import SQPController, StepResult
from .tightening import Tightening

__all__ = ["ProbabilisticNMPC", "StepResult", "MODES", "Formulation"]

MODES = ("probabilistic", "traditional")


def legacy_formulation(tightening: Tightening | None = None, *, mode: str = "probabilistic",
                       obstacles: str = "penalty", eps: float | None = None,
                       terminal_set: bool = False) -> Formulation:
    """The :class:`Formulation` named by the legacy keyword arguments."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if tightening is not None and not isinstance(tightening, Tightening):
        raise ValueError(f"tightening must be a Tightening instance, got {tightening!r}")
    if mode == "traditional":
        if tightening is not None and tightening.kappa(0.5) != 0.0:
            raise ValueError("the traditional controller has no tightening "
                             f"(see the notes, choice-traditional); got {tightening.name!r}")
        return Formulation.traditional(obstacles=obstacles, eps=eps, terminal_set=terminal_set)
    changes = {} if tightening is None else {"tightening": tightening}
    return Formulation.paper(obstacles=obstacles, eps=eps, terminal_set=terminal_set, **changes)


class ProbabilisticNMPC(SQPController):
    """SQP-MPC over one compiled cvxpy problem (see :class:`~pmpc_edu.mpc.sqp.SQPController`).

    Parameters
    ----------
    scenario : pmpc_edu.scenarios.Scenario
    tightening : Tightening or None
        Chance-constraint formulation (default :class:`~pmpc_edu.tightening.Cantelli`).
    mode : {"probabilistic", "traditional"}
    obstacles : one of :data:`~pmpc_edu.mpc.formulation.OBSTACLE_FORMS`
        ``penalty`` (default, per-stage hinge), ``vo_point``, ``halfplane``, ``chance`` or
        ``vo_cone``.
    eps : float or None
        Violation probability (default: ``scenario.mpc.eps``).
    terminal_set : bool
        Add the soft ellipsoidal terminal set.
    fast : bool
        True: the persistent Clarabel backend (default); False: cvxpy's ``problem.solve``.
    formulation : Formulation or None
        Name the formulation directly instead (then the five arguments above stay at their
        defaults).
    max_obstacles, max_iter, solver_options, backend, kkt_tol, second_order, kernels :
        As for :class:`~pmpc_edu.mpc.sqp.SQPController` (``backend`` overrides ``fast``).
    """

    def __init__(self, scenario, tightening: Tightening | None = None, *,
                 mode: str = "probabilistic", obstacles: str = "penalty",
                 eps: float | None = None, max_obstacles: int | None = None,
                 max_iter: int | None = None, solver_options: dict | None = None,
                 fast: bool = True, terminal_set: bool = False,
                 formulation: Formulation | None = None, backend=None, kkt_tol: float | None = None,
                 second_order: bool = False, kernels: str = "numpy"):
        if not isinstance(fast, bool):
            raise ValueError(f"fast must be True or False, got {fast!r}")
        if formulation is None:
            formulation = legacy_formulation(tightening, mode=mode, obstacles=obstacles,
                                             eps=eps, terminal_set=terminal_set)
        elif (tightening, mode, obstacles, eps, terminal_set) != (
                None, "probabilistic", "penalty", None, False):
            raise ValueError("give either formulation or the legacy arguments (tightening, "
                             "mode, obstacles, eps, terminal_set), not both")
        if backend is None:
            backend = "clarabel" if fast else "cvxpy"
        super().__init__(scenario, formulation, max_iter=max_iter, max_obstacles=max_obstacles,
                         backend=backend, solver_options=solver_options, kkt_tol=kkt_tol,
                         second_order=second_order, kernels=kernels)
