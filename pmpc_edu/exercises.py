r"""Course helpers and exercise checks for the lessons (``lessons/NN_topic.ipynb``).

* :func:`fast_mode`, :func:`by_mode` -- the ``PMPC_FAST`` switch that shortens anything long,
  so the test suite can run every lesson top to bottom in seconds.
* :func:`check` -- grades the answer a student wrote into an exercise cell. It prints
  ``not attempted yet`` for ``None``, raises :class:`AssertionError` with a hint for a wrong
  answer and prints ``correct`` otherwise. Every grader **computes the right answer itself from
  the library** (never a number copied from ``lessons/solutions/``), from the objects the lesson
  passes in as keyword context (e.g. ``p=p``, the vehicle of the lesson).
* :func:`course_manoeuvre` -- the thrust schedule that lesson 02 and its check share.

Adding an exercise (lessons 03 onwards follow the same pattern, see ``lessons/README.md``): write
``_grade_NN_k(answer, **context)`` that raises ``AssertionError`` (via :func:`_compare`) and
register it with ``@_exercise("NN.k", "question", needs=("p", ...))``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
import scipy.integrate

from .discretize import rk4_step, zoh
from .model import dynamics, jacobians, thruster_matrix
from .params import NF, NX, USVParams
from .validation import as_array, check_positive

__all__ = [
    "EXERCISES",
    "Exercise",
    "Manoeuvre",
    "by_mode",
    "check",
    "course_manoeuvre",
    "fast_mode",
]

_TRUE, _FALSE = ("1", "true", "yes", "on"), ("", "0", "false", "no", "off")


def fast_mode() -> bool:
    """True when the environment variable ``PMPC_FAST`` asks for the short version of a lesson.

    Accepted values (case-insensitive): ``1, true, yes, on`` (fast) and ``0, false, no, off`` or
    unset/empty (full). Anything else raises ``ValueError``.
    """
    value = os.environ.get("PMPC_FAST", "").strip().lower()
    if value in _TRUE:
        return True
    if value in _FALSE:
        return False
    raise ValueError(
        f"PMPC_FAST must be one of {_TRUE + _FALSE[1:]} or unset, got {os.environ['PMPC_FAST']!r}"
    )


def by_mode(full, fast):
    """Return ``fast`` in fast mode (``PMPC_FAST=1``) and ``full`` otherwise."""
    return fast if fast_mode() else full


# --------------------------------------------------------------------------- the manoeuvre


@dataclass(frozen=True)
class Manoeuvre:
    """A piecewise-constant thrust schedule from an initial state (lesson 02).

    Attributes
    ----------
    x0 : (6,) array
        Initial state (x, y, psi, u, v, r).
    durations : (K,) array
        Length of each segment [s] (> 0).
    F_segments : (K, 4) array
        Thrust held during each segment [N].
    """

    x0: np.ndarray
    durations: np.ndarray
    F_segments: np.ndarray = field(repr=False)

    def __post_init__(self):
        d = as_array("durations", self.durations, (None,))
        if d.size == 0 or np.any(d <= 0):
            raise ValueError("durations must be a non-empty array of values > 0")
        object.__setattr__(self, "x0", as_array("x0", self.x0, (NX,)))
        object.__setattr__(self, "durations", d)
        F_seg = as_array("F_segments", self.F_segments, (d.size, NF))
        object.__setattr__(self, "F_segments", F_seg)

    @property
    def T_end(self) -> float:
        """Total duration [s]."""
        return float(np.sum(self.durations))

    def inputs(self, Ts: float) -> np.ndarray:
        """Thrusts (K, 4) held over the K = T_end/Ts steps of length ``Ts``.

        ``Ts`` must divide every segment, so the held inputs equal the schedule exactly.
        """
        Ts = check_positive("Ts", Ts)
        per_segment = self.durations / Ts
        if not np.allclose(per_segment, np.round(per_segment), rtol=0.0, atol=1e-9):
            raise ValueError(f"Ts must divide every segment duration {self.durations}, got {Ts}")
        return np.repeat(self.F_segments, np.round(per_segment).astype(int), axis=0)


def course_manoeuvre() -> Manoeuvre:
    """The lesson-02 manoeuvre: 6 s from surge 1 m/s -- accelerate, turn, push sideways.

    Segments of 2 s: F = (10, 10, 0, 0), (8, 2, 3, -3), (0, 0, -5, -5) N, from
    x0 = (0, 0, 0, 1, 0, 0). Every Ts in {0.4, 0.2, 0.1, 0.05, 0.025, ...} divides the segments.
    """
    return Manoeuvre(
        x0=np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0]),
        durations=np.array([2.0, 2.0, 2.0]),
        F_segments=np.array(
            [[10.0, 10.0, 0.0, 0.0], [8.0, 2.0, 3.0, -3.0], [0.0, 0.0, -5.0, -5.0]]
        ),
    )


# --------------------------------------------------------------------------- the registry


@dataclass(frozen=True)
class Exercise:
    """One registered exercise: its key ``"NN.k"``, the question, the context it needs."""

    key: str
    question: str
    grade: Callable[..., None] = field(repr=False)
    needs: tuple[str, ...] = ()


_REGISTRY: dict[str, Exercise] = {}
#: Read-only view of every registered exercise, by key ("01.1", ...).
EXERCISES = MappingProxyType(_REGISTRY)


def _exercise(key: str, question: str, needs: tuple[str, ...] = ()):
    def register(grade):
        _REGISTRY[key] = Exercise(key, question, grade, tuple(needs))
        return grade

    return register


def check(key: str, answer, **context) -> bool | None:
    """Grade ``answer`` to exercise ``key``; the lesson passes its objects as ``context``.

    Returns ``None`` (and prints ``not attempted yet``) when ``answer`` is ``None``, ``True``
    (and prints ``correct``) for a right answer; raises ``AssertionError`` with a hint for a
    wrong one, and ``ValueError`` for an unknown key or missing context (e.g. ``p=p``).
    """
    if key not in _REGISTRY:
        raise ValueError(f"key must be one of {sorted(_REGISTRY)}, got {key!r}")
    ex = _REGISTRY[key]
    missing = [name for name in ex.needs if name not in context]
    extra = [name for name in context if name not in ex.needs]
    if missing or extra:
        raise ValueError(
            f"check({key!r}) takes context {list(ex.needs)} as keywords, "
            f"missing {missing}, unexpected {extra}"
        )
    if answer is None:
        print(f"{key}: not attempted yet -- replace None with your answer and run again.")
        return None
    ex.grade(answer, **context)
    print(f"{key}: correct.")
    return True


def _number(key: str, answer) -> float:
    try:
        value = np.asarray(answer, dtype=float)
    except (TypeError, ValueError):
        raise AssertionError(f"{key}: expected a single number, got {answer!r}") from None
    if value.size != 1 or not np.isfinite(value).all():
        raise AssertionError(f"{key}: expected a single finite number, got {answer!r}")
    return float(value.reshape(()))


def _vector(key: str, answer, n: int) -> np.ndarray:
    try:
        value = np.asarray(answer, dtype=float)
    except (TypeError, ValueError):
        raise AssertionError(f"{key}: expected {n} numbers, got {answer!r}") from None
    if value.shape != (n,) or not np.isfinite(value).all():
        raise AssertionError(f"{key}: expected {n} finite numbers (shape ({n},)), got {answer!r}")
    return value


def _compare(key, value, expected, *, rtol, atol=0.0, hint, mistakes=()):
    """Pass if ``value`` is close to ``expected``; otherwise raise with the matching hint.

    ``mistakes`` is a sequence of (value of a typical wrong answer, hint for that mistake).
    """
    if np.isclose(value, expected, rtol=rtol, atol=atol):
        return
    for wrong, why in mistakes:
        if np.isclose(value, wrong, rtol=rtol, atol=atol):
            raise AssertionError(f"{key}: {value:.6g} is not right. Hint: {why}")
    raise AssertionError(f"{key}: {value:.6g} is not right. Hint: {hint}")


def _require_vehicle(p) -> USVParams:
    if not isinstance(p, USVParams):
        raise ValueError(f"p must be a USVParams, got {type(p).__name__}")
    return p


# --------------------------------------------------------------------------- lesson 01


@_exercise("01.1", "Steady surge speed [m/s] with F = (5, 5, 0, 0) N and no current.", ("p",))
def _grade_01_1(answer, p):
    p = _require_vehicle(p)
    F = np.array([5.0, 5.0, 0.0, 0.0])
    tau = thruster_matrix(p) @ F  # at rest with r = 0, C(nu) nu = 0: D nu = T F (SPEC §1.4)
    nu = np.linalg.solve(p.D, tau)
    _compare(
        "01.1",
        _number("01.1", answer),
        nu[0],
        rtol=1e-3,
        hint="at steady state the surge thrust X = F1 + F2 balances the damping d_u u.",
        mistakes=[
            (tau[0] / p.m, "that is the initial acceleration du/dt [m/s^2], not a speed."),
            (F[0] / p.d_u, "both F1 and F2 push forward: use the total surge force X."),
        ],
    )


@_exercise("01.2", "A nonzero thrust pattern F (4,) that produces no force and no moment.", ("p",))
def _grade_01_2(answer, p):
    T = thruster_matrix(_require_vehicle(p))
    F = _vector("01.2", answer, NF)
    norm = np.linalg.norm(F)
    if norm < 1e-9:
        raise AssertionError("01.2: the zero vector is trivially force-free; find a nonzero F.")
    tau = T @ (F / norm)
    if np.linalg.norm(tau) > 1e-6:
        raise AssertionError(
            f"01.2: F/|F| produces tau = (X, Y, N) = {np.round(tau, 4)}, not zero. Hint: F1 "
            "and F2 must cancel in X, F3 and F4 in Y, and the two moments must cancel in N."
        )


# --------------------------------------------------------------------------- lesson 02


def _exact_final_state(man: Manoeuvre, p: USVParams) -> np.ndarray:
    """Final state of ``man`` by solve_ivp (DOP853, tolerances 1e-12), segment by segment."""
    x = man.x0
    for duration, F in zip(man.durations, man.F_segments, strict=True):
        sol = scipy.integrate.solve_ivp(
            lambda _t, z, F=F: dynamics(z, F, None, p),
            (0.0, duration),
            x,
            method="DOP853",
            rtol=1e-12,
            atol=1e-12,
        )
        x = sol.y[:, -1]
    return x


def _rk4_final_error(man: Manoeuvre, p: USVParams, Ts: float, exact: np.ndarray) -> float:
    x = man.x0
    for F in man.inputs(Ts):
        x = rk4_step(x, F, None, p, Ts)
    return float(np.linalg.norm(x - exact))


@_exercise(
    "02.1",
    "Order of RK4 from the final-state error of course_manoeuvre() at Ts = 0.2 and 0.1 s.",
    ("p",),
)
def _grade_02_1(answer, p):
    p = _require_vehicle(p)
    man = course_manoeuvre()
    exact = _exact_final_state(man, p)
    e_coarse, e_fine = (_rk4_final_error(man, p, Ts, exact) for Ts in (0.2, 0.1))
    _compare(
        "02.1",
        _number("02.1", answer),
        np.log2(e_coarse / e_fine),
        rtol=0.0,
        atol=0.05,
        hint="the order is log(e(0.2)/e(0.1)) / log(0.2/0.1), with e the norm of the error of the "
        "final state after all the RK4 steps.",
        mistakes=[
            (e_coarse / e_fine, "that is the error ratio; take its log base 2 (the Ts ratio)."),
            (1.0, "order 1 is forward Euler; did you step with RK4 (rk4_step)?"),
            (5.0, "order 5 is the local (one-step) error; use the error after the whole run."),
        ],
    )


@_exercise(
    "02.2",
    "ZOH B_d entry from F1 to surge u, linearised at rest (x = 0, F = 0), Ts = 0.1 s.",
    ("p",),
)
def _grade_02_2(answer, p):
    p = _require_vehicle(p)
    Ts = 0.1
    A, B = jacobians(np.zeros(NX), np.zeros(NF), p)
    _, B_d = zoh(A, B, Ts)
    _compare(
        "02.2",
        _number("02.2", answer),
        B_d[3, 0],
        rtol=1e-5,
        hint="at rest the surge row decouples: du/dt = -(d_u/m) u + F1/m + F2/m; integrate "
        "exp(-(d_u/m) s)/m over one held step.",
        mistakes=[(Ts / p.m, "Ts/m is forward Euler; ZOH integrates the decay of u over a step.")],
    )


# --------------------------------------------------------------------------- lessons 03-05
# (imports of the lessons' modules are local to the graders, so this block only appends)

#: The D17 weights (SPEC D17) used by the lesson-05 exercises: Q on x, R on dF.
_Q_D17 = np.array([10.0, 10.0, 5.0, 10.0, 30.0, 0.1])
_R_D17 = np.full(NF, 6.0)


def _open_loop_variance(p: USVParams, N: int, Ts: float, W_d, method: str = "rk4") -> np.ndarray:
    """Variances (N+1,) of x from rest (x = 0, F = 0), Sigma0 = 0, K = 0 (paper Eq. (31))."""
    from .covariance import propagate_covariance
    from .discretize import euler, rk4_linearise

    if method == "rk4":
        _, A, B = rk4_linearise(np.zeros((N, NX)), np.zeros((N, NF)), p, Ts)
    else:
        A_c, B_c = jacobians(np.zeros(NX), np.zeros(NF), p)
        A, B = (np.broadcast_to(M, (N,) + M.shape) for M in euler(A_c, B_c, Ts))
    K = np.zeros((N, NF, NX))
    return propagate_covariance(A, B, K, np.zeros((NX, NX)), B, W_d)[:, 0, 0]


@_exercise(
    "03.1",
    "Open-loop variance of x [m^2] after 15 RK4 steps from rest: Sigma0 = 0, K = 0, W_d = 0.1 I.",
    ("p",),
)
def _grade_03_1(answer, p):
    p = _require_vehicle(p)
    W_d = 0.1 * np.eye(NF)
    var = _open_loop_variance(p, 16, 0.1, W_d)  # (17,): steps 0..16
    value = _number("03.1", answer)
    _compare(
        "03.1",
        value,
        var[15],
        rtol=1e-4,
        hint="iterate Sigma <- A Sigma A^T + B_d W_d B_d^T fifteen times from Sigma = 0, with "
        "(A, B_d) the RK4 Jacobians at rest (discretize.rk4_linearise), and read Sigma[0, 0].",
        mistakes=[
            (var[14], "that is the variance after 14 steps; apply the recursion 15 times."),
            (var[16], "that is the variance after 16 steps; apply the recursion 15 times."),
            (var[15] / 0.1, "the disturbance covariance is W_d = 0.1 I, not the identity."),
            (np.sqrt(var[15]), "that is the standard deviation [m]; the question asks for the "
             "variance [m^2]."),
            (_open_loop_variance(p, 15, 0.1, W_d, "euler")[15], "that is forward Euler; "
             "linearise the RK4 map (its B_d already moves the position within one step)."),
        ],
    )


@_exercise("04.1", "Cantelli back-off factor kappa for eps = 0.05.", ())
def _grade_04_1(answer):
    from .tightening import Cantelli, Gaussian, VysochanskijPetunin

    eps = 0.05
    _compare(
        "04.1",
        _number("04.1", answer),
        Cantelli().kappa(eps),
        rtol=1e-6,
        hint="set the Cantelli bound sigma^2 / (sigma^2 + a^2) equal to eps and solve for "
        "a = kappa sigma.",
        mistakes=[
            (Gaussian().kappa(eps), "that is the Gaussian quantile, valid only for Gaussians."),
            (VysochanskijPetunin().kappa(eps), "that is Vysochanskij-Petunin (unimodal only)."),
            ((1 - eps) / eps, "that is kappa squared: take the square root."),
            (np.sqrt(1 / eps), "that is the two-sided Chebyshev factor; Cantelli is one-sided."),
            (np.sqrt(eps / (1 - eps)), "the ratio is upside down: kappa grows as eps shrinks."),
        ],
    )


def _exponential_tail(kappa: float) -> float:
    """Pr{Z >= kappa} for the standardised shifted exponential Z = E - 1, E ~ Exp(1)."""
    from scipy.stats import expon

    return float(expon.sf(1.0 + kappa))


def _flags(key: str, answer, names: tuple[str, ...]) -> np.ndarray:
    """Answer as booleans over ``names``: a collection of names or one 0/1 flag per name."""
    if isinstance(answer, str):
        answer = [answer]
    items = list(answer) if isinstance(answer, (list, tuple, set, frozenset)) else None
    if items and all(isinstance(a, str) for a in items):
        picked = {a.strip().lower() for a in items}
        unknown = picked - set(names)
        if unknown:
            raise AssertionError(f"{key}: expected names from {list(names)}, got {sorted(unknown)}")
        return np.array([n in picked for n in names])
    flags = _vector(key, answer, len(names))
    if not np.all((flags == 0) | (flags == 1)):
        raise AssertionError(f"{key}: expected one 0/1 (False/True) flag per formulation {names}")
    return flags.astype(bool)


@_exercise(
    "04.2",
    "Which tightenings (none, cantelli, gaussian, vp) hold for a shifted exponential, eps = 0.05?",
    (),
)
def _grade_04_2(answer):
    from .tightening import TIGHTENINGS

    eps = 0.05
    names = tuple(TIGHTENINGS)
    kappa = {n: TIGHTENINGS[n]().kappa(eps) for n in names}
    rate = {n: _exponential_tail(kappa[n]) for n in names}
    expected = np.array([rate[n] <= eps for n in names])
    got = _flags("04.2", answer, names)
    why = {
        "none": "kappa = 0 constrains the mean only; here Pr{Z >= 0} = exp(-1).",
        "cantelli": "Cantelli assumes nothing but a finite variance.",
        "gaussian": f"the Gaussian quantile assumes a Gaussian; compare exp(-(1 + "
        f"{kappa['gaussian']:.3f})) with eps.",
        "vp": "Vysochanskij-Petunin assumes a unimodal distribution: is the exponential one?",
    }
    for n, g, e in zip(names, got, expected, strict=True):
        if g != e:
            raise AssertionError(
                f"04.2: look again at {n!r}. Hint: {why[n]} For Z = E - 1 the violation rate is "
                "Pr{Z >= kappa} = exp(-(1 + kappa))."
            )


def _terminal_setting(p: USVParams, terminal_eps: float):
    """(A_aug, B_aug, P_f, K_lqg) at rest on the paper heading pi/4, Ts = 0.1, D17 weights."""
    from .discretize import augment, rk4_linearise
    from .terminal import terminal_weight

    x = np.zeros(NX)
    x[2] = np.pi / 4
    _, A_d, B_d = rk4_linearise(x, np.zeros(NF), p, 0.1)
    A, B = augment(A_d, B_d)
    Q_xi = np.diag(np.concatenate([_Q_D17, np.zeros(NF)]))
    P_f, K = terminal_weight(A, B, Q_xi, np.diag(_R_D17), terminal_eps)
    return A, B, P_f, K


def _rho(M) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(M))))


@_exercise(
    "05.1",
    "Spectral radius of A + B K_lqg (augmented, at rest on heading pi/4) for terminal_eps = 0.05.",
    ("p",),
)
def _grade_05_1(answer, p):
    p = _require_vehicle(p)
    eps = 0.05
    A, B, _, K = _terminal_setting(p, eps)
    rho = _rho(A + B @ K)
    _compare(
        "05.1",
        _number("05.1", answer),
        rho,
        rtol=1e-6,
        hint="take K_lqg from terminal.terminal_weight(A_aug, B_aug, blkdiag(Q, 0), R, 0.05) and "
        "the largest |eigenvalue| of A_aug + B_aug @ K_lqg.",
        mistakes=[
            (np.sqrt(1 + eps) * rho, "that is the scaled loop sqrt(1 + eps)(A + BK); the "
             "question asks for the real closed loop A + BK."),
            (1.0, "1 is the plain DARE (terminal_eps = 0) or the open loop: the null(T) thrust "
             "mode stays marginal."),
            (_rho(A - B @ K), "sign convention: dF = K xi with K = -G, so the loop is A + BK."),
        ],
    )


@_exercise(
    "05.2",
    "Terminal cost-to-go xi^T P_f xi of a 1 m north error (terminal_eps = 0.05, as in 05.1).",
    ("p",),
)
def _grade_05_2(answer, p):
    import warnings

    p = _require_vehicle(p)
    _, _, P_f, _ = _terminal_setting(p, 0.05)
    mistakes = [(_Q_D17[0], "that is the stage weight Q[0, 0] of one step only; P_f adds up the "
                 "whole LQ tail.")]  # fmt: skip
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            plain = _terminal_setting(p, 0.0)[2][0, 0]
        mistakes.append((plain, "that is the plain DARE (terminal_eps = 0); scale the pair by "
                         "sqrt(1.05) first."))  # fmt: skip
    except ValueError:  # the plain DARE may have no numerical solution for this vehicle
        pass
    _compare(
        "05.2",
        _number("05.2", answer),
        P_f[0, 0],
        rtol=1e-6,
        hint="with xi = (1, 0, ..., 0) the cost-to-go xi^T P_f xi is the entry P_f[0, 0].",
        mistakes=mistakes,
    )


# --------------------------------------------------------------------------- lessons 06-09
# (imports local to the graders, as for lessons 03-05, so this block only appends)


@_exercise("06.1", "Scalar decision variables of the subproblem (no obstacles) for N = 15.", ())
def _grade_06_1(answer):
    from .subproblem import Subproblem

    N = 15
    sub = Subproblem.build(N, np.ones(NX), np.ones(NF), np.eye(NX + NF))
    expected = sum(v.size for v in sub.problem.variables())  # X, U, dU (DESIGN.md)
    _compare(
        "06.1",
        _number("06.1", answer),
        expected,
        rtol=0.0,
        atol=1e-9,
        hint="count the entries of the three variables: states X (N+1, 6), thrusts U (N, 4) and "
        "increments dU (N, 4).",
        mistakes=[
            (N * NF, "the increments are not the only variables: states and thrusts are too."),
            ((N + 1) * NX + N * NF, "the thrusts F and the increments dF are both variables."),
            (N * (NX + 2 * NF), "the states run from x_0 to x_N: N + 1 of them."),
            (2 * N * NF, "the states are variables too (tied to the inputs by equalities)."),
        ],
    )


def _sqp_start_plans(p: USVParams):
    """(controller, 1-iteration plan, converged plan) at the paper start of lesson 07."""
    import dataclasses

    from .controller import ProbabilisticNMPC
    from .scenarios import load
    from .tightening import NoTightening

    paper = load("paper")
    sc = paper.replace(usv=p, obstacles=(), mpc=dataclasses.replace(paper.mpc, tol=1e-7))
    plans = []
    for max_iter in (1, 50):
        ctrl = ProbabilisticNMPC(sc, NoTightening(), max_iter=max_iter)
        plans.append(ctrl.step(sc.x0, np.zeros((NX, NX)), sc.noise.d_mean, 0.0).U)
    return ctrl, sc, plans


@_exercise(
    "07.1",
    "NLP cost gap J(1 SQP iteration) - J(converged) at the paper start (lesson 07 settings).",
    ("p",),
)
def _grade_07_1(answer, p):
    try:
        from .nlp import discrete_cost
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("check('07.1') needs casadi: pip install -e '.[lessons]'") from exc

    value = _number("07.1", answer)  # parse first: the SQP below takes a moment
    ctrl, sc, (U_1, U_conv) = _sqp_start_plans(_require_vehicle(p))
    J_1, J_conv = (discrete_cost(ctrl, sc.x0, np.zeros(NF), sc.noise.d_mean, 0.0, U)
                   for U in (U_1, U_conv))  # fmt: skip
    gap = J_1 - J_conv
    _compare(
        "07.1",
        value,
        gap,
        rtol=1e-4,
        hint="evaluate discrete_cost for the plan after one iteration (max_iter=1) and for the "
        "converged plan, and subtract.",
        mistakes=[
            (-gap, "the sign: one iteration costs more than the converged plan."),
            (J_1 / J_conv, "that is the ratio of the costs; the question asks for the difference."),
            (gap / J_conv, "that is the relative gap; the question asks for the difference."),
        ],
    )


@_exercise("08.1", "Time to collision [s] of the head-on encounter of lesson 08.", ("p",))
def _grade_08_1(answer, p):
    from .obstacles import Obstacle, time_to_collision

    p = _require_vehicle(p)
    ob = Obstacle("head-on", (20.0, 0.0), velocity=(-0.5, 0.0), radius=1.0)
    t_c = time_to_collision((0.0, 0.0), (1.5, 0.0), p.r_A, [ob])[0]
    R = p.r_A + ob.radius
    _compare(
        "08.1",
        _number("08.1", answer),
        t_c,
        rtol=1e-6,
        hint="contact is when the centres are R = r_A + r_o apart; they close at the relative "
        "speed |v_A - v_B|.",
        mistakes=[
            (20.0 / 2.0, "that is when the centres meet; contact happens R = r_A + r_o earlier."),
            ((20.0 - ob.radius) / 2.0, "the ego vehicle has a radius too: R = r_A + r_o."),
            ((20.0 - R) / 1.5, "the obstacle moves toward you: use the relative speed 2 m/s."),
            ((20.0 - R) / 1.0, "head-on, the speeds add: the relative speed is 1.5 + 0.5 m/s."),
        ],
    )


@_exercise(
    "09.1",
    "Observer steps until the DOB error falls below 5% (tau = 0.5 s, Ts = 0.1 s).",
    ("p",),
)
def _grade_09_1(answer, p):
    from .estimation import observable_subspace, observer_error_matrix

    p = _require_vehicle(p)
    Ts, tau = 0.1, 0.5
    U = observable_subspace(p)
    Lam_U = U.T @ observer_error_matrix(p, Ts, tau) @ U  # the error dynamics on row(T)
    rate = float(np.max(np.abs(np.linalg.eigvals(Lam_U))))
    steps = 0
    while rate**steps >= 0.05:
        steps += 1
    _compare(
        "09.1",
        _number("09.1", answer),
        steps,
        rtol=0.0,
        atol=1e-9,
        hint="on the observable subspace the error shrinks by the eigenvalue 1 - Ts/tau per "
        "step: find the first k with (1 - Ts/tau)^k < 0.05.",
        mistakes=[
            (steps - 1, "at that step the error is still above 5%: take the first k below it."),
            (
                np.ceil(np.log(20.0) * tau / Ts),
                "that is the continuous-time decay exp(-k Ts/tau) (or 3 tau); the discrete "
                "observer contracts by 1 - Ts/tau per step.",
            ),
            (tau / Ts, "tau/Ts steps is one time constant, not 5%."),
            (0.0, "the eigenvalue 1 belongs to null(T), where there is no error to remove."),
        ],
    )
