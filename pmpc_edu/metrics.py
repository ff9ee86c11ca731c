"""Metrics of a closed loop, one definition everywhere (:ref:`choice-violation`).

* IAE = ``Ts * sum |e|`` [m s] over the run, for x and y;
* steady-state error ``sse_*`` = mean ``|e|`` over the last ``window`` seconds (default 10 s), with
  the signed mean beside it; offset norm = sqrt(sse_x^2 + sse_y^2);
* separation = ``||p - p_o|| - (r_A + r_o)`` [m]; ``collisions`` = samples with separation < 0;
* input violations: (step, thruster, side) triples outside the nominal box ``|F| <= F_max`` and
  outside the stage-0 tightened box (tolerance 1e-6 N — a correctness count,
  :ref:`choice-violation`);
* state violations: realised x_{k+1} outside the *nominal* bound of each state row imposed at
  stage 1 (trials: every (step, row), whatever kappa);
* timings in ms as {median, p90, max, mean}; SQP iterations as {mean, max};
* the path of an avoidance (:func:`path_metrics`): clearance at every plant sub-step, path-length
  excess, heading and course deviations, backtrack (a loop), final error, manoeuvre timing.

What a chance constraint bounds (:ref:`choice-violation-statistic`): eps bounds the probability
that x_{k+1} violates a row *given that the plan puts its stage-1 mean on the tightened bound*.
:func:`stage1_records` marks those steps ("binding"), :func:`stage1_counts` sums them per run,
and :func:`ratio_interval` gives the between-runs interval of the pooled conditional rate; the
unconditional per-step rate is a "closed-loop frequency", diluted by the steps where the row does
not bind, and is not compared with eps. :func:`block_bootstrap_interval` is the alternative for
one long run.

The obstacle rows have the same statistic (:ref:`choice-violation-statistic`,
:func:`obstacle_stage1_records`): for the ``chance`` form, eps bounds the probability that the
realised next position lies beyond the stage-1 row, about the obstacle's *true* position, given
that the plan puts its stage-1 mean on the tightened row; the intrusion into the safety disc
(a subset of that event) is reported beside it. The same test at every stage j of the plan
(:func:`obstacle_stage_records`, :eq:`eq-obstacle-violation-stage`): the realised position at
step k + j beyond the stage-j row about the true obstacle, given that the stage-j row binds.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from . import obstacles as obs
from .discretize import rk4_step
from .model import inertial_velocity
from .reference import wrap_angle
from .validation import check_int

__all__ = [
    "iae",
    "steady_state_error",
    "min_separation",
    "input_violations",
    "state_violations",
    "timing_summary",
    "clopper_pearson",
    "summarise",
    "substep_separation",
    "path_metrics",
    "manoeuvre_start",
    "avoidance_summary",
    "stage1_records",
    "stage1_counts",
    "ratio_interval",
    "block_bootstrap_interval",
    "conditional_rate",
    "obstacle_stage1_records",
    "obstacle_stage1_counts",
    "obstacle_stage_records",
    "obstacle_stage_counts",
    "tracking_nees",
    "BINDING_TOL",
    "BURN_IN",
]

TOL_INPUT = 1e-6
#: A stage-1 row "binds" when its planned mean lies within this distance of the tightened bound
#: (units of the row: m, m/s); the plans are solved to ~1e-8, so binding rows sit far closer.
BINDING_TOL = 1e-4
#: Start-up reported apart [s]: the estimator converges from d_hat = 0 against the current.
BURN_IN = 6.0


def iae(result) -> dict:
    """IAE of x and y [m s]: ``Ts * sum_k |x_k - x_ref,k|`` over the applied samples."""
    Ts = result.t[1] - result.t[0]
    e = np.abs(result.x[:-1, :2] - result.ref[:-1, :2])
    return {"iae_x": float(Ts * e[:, 0].sum()), "iae_y": float(Ts * e[:, 1].sum())}


def steady_state_error(result, window: float = 10.0) -> dict:
    """Mean ``|e|`` (and signed mean) of x and y over the last ``window`` seconds."""
    sel = result.t >= result.t[-1] - window + 1e-9
    e = result.x[sel, :2] - result.ref[sel, :2]
    sse = np.abs(e).mean(axis=0)
    return {
        "sse_x": float(sse[0]),
        "sse_y": float(sse[1]),
        "sse_signed_x": float(e[:, 0].mean()),
        "sse_signed_y": float(e[:, 1].mean()),
        "offset_norm": float(np.hypot(*sse)),
        "sse_window_s": float(window),
    }


def min_separation(result, scenario) -> tuple[dict, int]:
    """Minimum separation per obstacle [m] and the number of samples in collision."""
    out, collisions = {}, 0
    r_A = scenario.usv.r_A
    for ob in scenario.obstacles:
        sep = obs.separation(result.x[:, :2], ob, result.t, r_A)
        out[ob.name] = float(np.min(sep))
        collisions += int(np.sum(sep < 0.0))
    return out, collisions


def input_violations(result, F_max: float) -> dict:
    """Thrust samples outside the nominal and the stage-0 tightened boxes
    (:ref:`choice-violation`)."""
    F = result.F
    nominal = int(np.sum(np.abs(F) > F_max + TOL_INPUT))
    bound = F_max - result.margins_u
    tightened = int(np.sum(np.abs(F) > bound + TOL_INPUT))
    return {
        "violations_nominal": nominal,
        "violations_tightened": tightened,
        "input_trials": int(F.size * 2),
        "max_abs_thrust": float(np.max(np.abs(F))) if F.size else 0.0,
    }


def state_violations(result, scenario) -> dict:
    """Realised x_{k+1} outside the nominal bound of each state row (:ref:`choice-violation`).

    Returns per-row ``{name: {"violations", "trials"}}`` and ``any_row`` (steps in which some
    row is violated).
    """
    rows = scenario.state_constraints
    if not rows:
        return {"rows": {}, "any_row": {"violations": 0, "trials": 0}}
    H = np.array([r.h for r in rows])
    b = np.array([r.upper for r in rows])
    viol = result.x[1:] @ H.T > b[None, :]
    return {
        "rows": {
            r.name: {"violations": int(viol[:, i].sum()), "trials": int(viol.shape[0])}
            for i, r in enumerate(rows)
        },
        "any_row": {"violations": int(viol.any(axis=1).sum()), "trials": int(viol.shape[0])},
    }


def timing_summary(seconds) -> dict:
    """{median, p90, max, mean} in milliseconds."""
    ms = 1e3 * np.asarray(seconds, float)
    if ms.size == 0:
        return {"median": float("nan"), "p90": float("nan"), "max": float("nan"),
                "mean": float("nan")}
    return {"median": float(np.median(ms)), "p90": float(np.percentile(ms, 90)),
            "max": float(ms.max()), "mean": float(ms.mean())}


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) two-sided confidence interval for a binomial rate k/n."""
    if n < 0 or k < 0 or k > n:
        raise ValueError(f"need 0 <= k <= n, got k={k!r}, n={n!r}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level!r}")
    if n == 0:
        return 0.0, 1.0
    a = 1.0 - level
    lo = 0.0 if k == 0 else float(stats.beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def summarise(result, scenario) -> dict:
    """Every metric of one run as a JSON-serialisable dict (the controller block of
    ``results.json``)."""
    out = {}
    out.update(iae(result))
    out.update(steady_state_error(result))
    sep, collisions = min_separation(result, scenario)
    out["min_separation"] = sep
    out["collisions"] = collisions
    out.update(input_violations(result, scenario.mpc.F_max))
    out["state_violations"] = state_violations(result, scenario)
    out["solve_time_ms"] = timing_summary(result.solve_time)
    out["step_time_ms"] = timing_summary(result.wall_time)
    out["sqp_iterations"] = {"mean": float(np.mean(result.iterations)),
                             "max": int(np.max(result.iterations))}
    out["fallbacks"] = int(np.sum(result.fallback))
    out["tightening_infeasible"] = int(sum(s == "tightening_infeasible" for s in result.status))
    out["statuses"] = {s: int(c) for s, c in zip(*np.unique(result.status, return_counts=True),
                                                 strict=True)}
    return out


# ----------------------------------------------------------------- avoidance and path
def _speed_and_course(x) -> tuple:
    vx, vy = inertial_velocity(x).T
    return np.hypot(vx, vy), np.arctan2(vy, vx)


def substep_separation(result, scenario) -> dict:
    """Clearance to each obstacle at every plant sub-step, {name: (n * substeps + 1,)} [m].

    The plant's RK4 sub-steps are re-run from each recorded state with the recorded thrust and
    disturbance (the plant is deterministic given them), so a contact between two samples is
    not missed.
    """
    m = scenario.plant_substeps
    Ts = float(result.t[1] - result.t[0])
    h = Ts / m
    pts, times = [result.x[0, :2]], [result.t[0]]
    for k in range(len(result.F)):
        xk = result.x[k]
        for j in range(1, m + 1):
            xk = rk4_step(xk, result.F[k], result.d[k], scenario.usv, h)
            pts.append(xk[:2])
            times.append(result.t[k] + j * h)
    P, T = np.array(pts), np.array(times)
    return {ob.name: obs.separation(P, ob, T, scenario.usv.r_A) for ob in scenario.obstacles}


def manoeuvre_start(result, window, offset: float, threshold_deg: float = 5.0) -> float:
    """First time in ``window`` (t0, t1) at which the heading leaves its own offset from the
    path direction by more than ``threshold_deg`` (nan if it never does)."""
    psi_path = _path_heading(result)
    dev = np.degrees(wrap_angle(result.x[:, 2] - psi_path)) - offset
    sel = (result.t >= window[0]) & (result.t <= window[1]) & (np.abs(dev) > threshold_deg)
    return float(result.t[sel][0]) if np.any(sel) else float("nan")


def _path_heading(result) -> float:
    d = result.ref[-1, :2] - result.ref[0, :2]
    return float(np.arctan2(d[1], d[0]))


def path_metrics(result, scenario, t_skip: float = 3.0, quiet: float = 5.0) -> dict:
    """The path metrics of the module docstring for one run, plus per obstacle the time of
    closest approach, and the heading offset and its RMS deviation outside the encounters
    (more than ``quiet`` seconds from every closest approach, after ``t_skip``)."""
    x, t = result.x, result.t
    psi_path = _path_heading(result)
    seps = substep_separation(result, scenario)
    m = scenario.plant_substeps
    per = {}
    for ob in scenario.obstacles:
        s = seps[ob.name]
        per[ob.name] = {"min_sep": float(np.min(s)), "t_closest": float(np.argmin(s) / m
                                                                          * (t[1] - t[0]))}
    seg = np.linalg.norm(np.diff(x[:, :2], axis=0), axis=1).sum()
    straight = float(np.linalg.norm(result.ref[-1, :2] - result.ref[0, :2]))
    dev = np.degrees(wrap_angle(x[:, 2] - psi_path))
    late = t >= t_skip
    back = 0.0  # a run shorter than t_skip has nothing to backtrack
    for c in (0, 1) if np.any(late) else ():
        run_max = np.maximum.accumulate(x[:, c])
        back = max(back, float(np.max((run_max - x[:, c])[late])))
    speed, course = _speed_and_course(x)
    moving = late & (speed > 0.1)
    cdev = np.degrees(np.abs(wrap_angle(course - psi_path)))
    calm = late.copy()
    for v in per.values():
        calm &= np.abs(t - v["t_closest"]) > quiet
    offset = float(np.median(dev[calm])) if np.any(calm) else 0.0
    return {
        "obstacles": per,
        "min_sep": min((v["min_sep"] for v in per.values()), default=float("inf")),
        "path_excess": float(seg - straight),
        "max_heading_dev": float(np.max(np.abs(dev))),
        "backtrack": back,
        "max_course_dev": float(np.max(cdev[moving])) if np.any(moving) else 0.0,
        "final_error": float(np.linalg.norm(x[-1, :2] - result.ref[-1, :2])),
        "heading_offset": offset,
        "heading_rms_calm": float(np.sqrt(np.mean(dev[calm] ** 2))) if np.any(calm) else 0.0,
    }


def avoidance_summary(result, scenario, lead: float = 5.0) -> dict:
    """:func:`path_metrics` plus, per obstacle, the start of the manoeuvre: the first time in
    the ``lead`` seconds before the closest approach at which the heading leaves its own offset
    by more than 5 deg (the ``reproduce`` job's ``paths`` block)."""
    m = path_metrics(result, scenario)
    for v in m["obstacles"].values():
        v["manoeuvre_start"] = manoeuvre_start(result, (v["t_closest"] - lead,
                                                        v["t_closest"] + 0.5),
                                               m["heading_offset"])
    return m


def _rows(scenario):
    rows = scenario.state_constraints
    H = np.array([r.h for r in rows]).reshape(len(rows), -1)
    b = np.array([r.upper for r in rows], float)
    return rows, H, b


def stage1_records(result, scenario, tol: float = BINDING_TOL) -> dict:
    r"""Per step and state row, what the plan predicted for stage 1 and what happened
    (:ref:`choice-violation-statistic`).

    Needs a result with the stage-1 plan recorded (``X1``, ``sigma_rows1``). With
    :math:`\bar X_1` the plan's stage-1 mean, :math:`b` the nominal bound and :math:`m_1` the
    stage-1 margin, each (step, row) gets

    * ``slack`` = :math:`b - m_1 - h^T\bar X_1` (>= 0 when the plan meets the tightened row);
    * ``binding`` = :math:`|slack| \le` ``tol``; ``infeasible`` = :math:`slack < -` ``tol``;
    * ``violated`` = :math:`h^Tx_{k+1} > b` (the nominal bound, :ref:`choice-violation`);
    * ``z`` = :math:`(h^Tx_{k+1} - h^T\bar X_1)/\sigma_1`, the one-step error in units of the
      predicted sd :math:`\sigma_1 = \sqrt{h^T\Sigma^x_1h}`;
    * ``p_model`` = :math:`1 - \Phi((b - h^T\bar X_1)/\sigma_1)`, the violation probability the
      Gaussian model predicts (its sum is the model-predicted count).

    Returns a dict of (n, r) arrays plus ``t`` (n,) and ``names`` (r,).
    """
    if getattr(result, "X1", None) is None or getattr(result, "sigma_rows1", None) is None:
        raise ValueError("result must carry the stage-1 plan (X1, sigma_rows1): simulate records "
                         "it; results saved by older versions do not")
    tol = float(tol)
    if not np.isfinite(tol) or tol <= 0:
        raise ValueError(f"tol must be a finite number > 0, got {tol!r}")
    rows, H, b = _rows(scenario)
    plan = result.X1 @ H.T
    slack = b[None, :] - result.margins_x - plan
    real = result.x[1:] @ H.T
    sig = np.asarray(result.sigma_rows1, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(sig > 0, (real - plan) / sig, np.nan)
        p_model = np.where(sig > 0, stats.norm.sf((b[None, :] - plan) / sig),
                           (plan > b[None, :]).astype(float))
    return {"t": result.t[:-1], "names": [r.name for r in rows], "slack": slack,
            "binding": np.abs(slack) <= tol, "infeasible": slack < -tol,
            "violated": real > b[None, :], "z": z, "p_model": p_model}


def stage1_counts(result, scenario, burn_in: float = BURN_IN, tol: float = BINDING_TOL) -> dict:
    """Summable per-run counts of :func:`stage1_records`, split at ``burn_in`` [s] (>= 0).

    Per row (``rows``) and pooled over rows (``all``), after the burn-in: ``trials``,
    ``violations``, ``binding`` (binding steps), ``binding_violations``, ``infeasible``,
    ``predicted`` (sum of the Gaussian model's probabilities), and ``z_n, z_sum, z_sumsq`` (the
    one-step z-scores); ``startup``: trials and violations before ``burn_in``.
    """
    burn_in = float(burn_in)
    if not np.isfinite(burn_in) or burn_in < 0:
        raise ValueError(f"burn_in must be a finite number >= 0 [s], got {burn_in!r}")
    rec = stage1_records(result, scenario, tol)
    late = rec["t"] >= burn_in - 1e-9

    def block(sel):
        v, bnd = rec["violated"][sel], rec["binding"][sel]
        z = rec["z"][sel]
        z = z[np.isfinite(z)]
        return {"trials": int(v.size), "violations": int(v.sum()), "binding": int(bnd.sum()),
                "binding_violations": int((v & bnd).sum()),
                "infeasible": int(rec["infeasible"][sel].sum()),
                "predicted": float(np.nansum(rec["p_model"][sel])),
                "z_n": int(z.size), "z_sum": float(z.sum()), "z_sumsq": float((z**2).sum())}

    out = {"rows": {n: block((late, i)) for i, n in enumerate(rec["names"])},
           "all": block(late), "burn_in_s": burn_in, "binding_tol": float(tol)}
    early = ~late
    out["startup"] = {"trials": int(rec["violated"][early].size),
                      "violations": int(rec["violated"][early].sum())}
    return out


def ratio_interval(k, n, level: float = 0.95) -> tuple[float, float]:
    r"""Between-runs interval of a pooled rate :math:`\hat r = \sum_i k_i / \sum_i n_i`.

    Runs are independent; the steps inside a run are not (one-step errors are strongly
    autocorrelated), so the run is the unit: the ratio estimator's linearised variance
    :math:`\frac{R}{R-1}\sum_i (k_i - \hat r n_i)^2 / (\sum_i n_i)^2` with a Student-t quantile
    on R - 1 degrees of freedom (a cluster-robust interval), clipped to [0, 1].

    Parameters
    ----------
    k, n : (R,) arrays
        Events and trials per run (0 <= k <= n); runs with n = 0 carry no information.
    level : float in (0, 1)

    Returns (nan, nan) with fewer than two runs with trials.
    """
    k, n = np.asarray(k, float), np.asarray(n, float)
    if k.shape != n.shape or k.ndim != 1:
        raise ValueError(f"k and n must be 1-D arrays of the same length, got {k.shape}, {n.shape}")
    if np.any(n < 0) or np.any(k < 0) or np.any(k > n):
        raise ValueError("k and n must satisfy 0 <= k <= n per run")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level!r}")
    use = n > 0
    k, n = k[use], n[use]
    R = k.size
    if R < 2:
        return float("nan"), float("nan")
    r = k.sum() / n.sum()
    var = R / (R - 1) * np.sum((k - r * n) ** 2) / n.sum() ** 2
    half = float(stats.t.ppf(0.5 + level / 2, R - 1)) * np.sqrt(var)
    return float(max(0.0, r - half)), float(min(1.0, r + half))


def block_bootstrap_interval(events, mask, block: int, n_boot: int, rng: np.random.Generator,
                             level: float = 0.95) -> tuple[float, float]:
    """Moving-block bootstrap (percentile) interval of the rate of ``events`` among the steps
    where ``mask`` holds, for one long autocorrelated run.

    ``events``, ``mask`` : (T,) bool arrays; ``block`` (>= 1) the block length in steps (longer
    than the correlation time); ``n_boot`` (>= 10) resamples; ``rng`` a numpy Generator.
    """
    e, m = np.asarray(events, bool), np.asarray(mask, bool)
    if e.shape != m.shape or e.ndim != 1:
        raise ValueError("events and mask must be 1-D arrays of the same length")
    block = check_int("block", block, 1, e.size)
    n_boot = check_int("n_boot", n_boot, 10)
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    T, block = e.size, int(block)
    n_blocks = -(-T // block)
    starts = rng.integers(0, T - block + 1, size=(int(n_boot), n_blocks))
    idx = (starts[:, :, None] + np.arange(block)[None, None, :]).reshape(int(n_boot), -1)[:, :T]
    hits, trials = (e & m)[idx].sum(axis=1), m[idx].sum(axis=1)
    rates = hits[trials > 0] / trials[trials > 0]
    if rates.size == 0:
        return float("nan"), float("nan")
    a = (1.0 - level) / 2
    return float(np.quantile(rates, a)), float(np.quantile(rates, 1 - a))


def conditional_rate(k, n, level: float = 0.95) -> dict:
    """``{"rate", "n", "ci95", "method"}`` of the pooled rate sum(k)/sum(n) over runs, with the
    between-runs interval of :func:`ratio_interval` (rate None without trials)."""
    k, n = np.asarray(k, float), np.asarray(n, float)
    total = float(n.sum())
    lo, hi = ratio_interval(k, n, level) if k.size else (float("nan"), float("nan"))
    method = "between-runs ratio estimator, Student-t on runs - 1 d.o.f."
    if total and lo == hi:  # no spread between runs (e.g. no event at all): say what is known
        lo, hi = clopper_pearson(int(k.sum()), int(total), level)
        method = ("pooled Clopper-Pearson (the runs do not vary, the between-runs interval is "
                  "degenerate; steps are not independent, so read it as optimistic)")
    return {"rate": float(k.sum() / total) if total else None, "n": int(total),
            "ci95": [None if np.isnan(lo) else lo, None if np.isnan(hi) else hi],
            "method": method}


def _obstacle_rows_input(result, scenario, tol, need_plan: bool = False):
    """Check that ``result`` carries obstacle rows for ``scenario``'s obstacles (and the
    stage-1 plan ``X1`` when ``need_plan``); return (row kind, obstacles, tol as a float)."""
    if getattr(result, "obs_has_row", None) is None or (
            need_plan and getattr(result, "X1", None) is None):
        wanted = "obs_has_row, ..., X1" if need_plan else "obs_has_row, ..."
        raise ValueError(f"result must carry the obstacle rows ({wanted}): simulate records "
                         "them for a scenario with obstacles; results saved by older versions "
                         "do not")
    tol = float(tol)
    if not np.isfinite(tol) or tol <= 0:
        raise ValueError(f"tol must be a finite number > 0, got {tol!r}")
    n_o = result.obs_has_row.shape[1]
    if n_o != len(scenario.obstacles):
        raise ValueError(f"result has rows for {n_o} obstacles, the scenario has "
                         f"{len(scenario.obstacles)}")
    return result.meta.get("obstacle_rows") or "none", scenario.obstacles, tol


def obstacle_stage1_records(result, scenario, tol: float = BINDING_TOL) -> dict:
    r"""Per step and obstacle, the stage-1 obstacle row the plan imposed and what happened
    (:ref:`choice-violation-statistic`, :eq:`eq-obstacle-chance`, :eq:`eq-obstacle-violation`).

    Needs a result with the obstacle rows recorded (``obs_*``, ``X1``; :func:`simulate`
    records them). For a step k and an obstacle with a *position* row (``halfplane``,
    ``chance``) — unit normal n, predicted stage-1 centre :math:`\hat c_1`, margin m,
    predicted sd :math:`\sigma_1` of :math:`n^T(p_1 - c_1)` — with :math:`p_{k+1}` the
    realised (true) position, :math:`c_{k+1}` the obstacle's *true* position at
    :math:`t_{k+1}` and :math:`R_o = r_A + r_o + \rho_o`:

    * ``slack`` = :math:`n^T\bar p_1 - (R_o + n^T\hat c_1 + m)`, ``binding`` =
      :math:`|slack| \le` ``tol`` (the rule of :func:`stage1_records`), ``infeasible`` =
      :math:`slack < -` ``tol``;
    * ``row_violated`` = :math:`n^T(p_{k+1} - c_{k+1}) < R_o`: beyond the linearised row
      (tangent to the safety disc, nominal, about the true centre) — the event whose
      probability the chance constraint bounds by eps at a binding plan;
    * ``intrusion`` = :math:`\|p_{k+1} - c_{k+1}\| < R_o`: inside the safety disc (a subset
      of ``row_violated``: the half-plane lies outside the disc);
    * ``z`` = :math:`(n^T(p_{k+1} - c_{k+1}) - n^T(\bar p_1 - \hat c_1))/\sigma_1`, the
      one-step error of the relative position along n in predicted sds (vessel and obstacle);
    * ``p_model`` = :math:`\Phi((R_o - n^T(\bar p_1 - \hat c_1))/\sigma_1)`, the Gaussian
      model's probability of ``row_violated``.

    ``trial`` marks the (step, obstacle) pairs with a position row. For ``vo_cone`` (a
    velocity row) only ``trial`` and ``binding`` are filled (no eps to compare with); for the
    penalty forms there are no trials. Returns (n, n_o) arrays plus ``t`` (n,), ``names``
    (n_o,) and ``kind``.
    """
    kind, obstacles, tol = _obstacle_rows_input(result, scenario, tol, need_plan=True)
    n, n_o = result.obs_has_row.shape[:2]
    has = result.obs_has_row[:, :, 0] & (kind != "none")
    slack = result.obs_slack[:, :, 0]
    out = {"t": result.t[:n], "names": [ob.name for ob in obstacles], "kind": kind,
           "trial": has, "slack": slack, "binding": has & (np.abs(slack) <= tol),
           "infeasible": has & (slack < -tol)}
    nan = np.full((n, n_o), np.nan)
    false = np.zeros((n, n_o), bool)
    out.update(row_violated=false, intrusion=false, z=nan, p_model=nan)
    if kind != "position":
        return out
    nrm = result.obs_normal[:, :, 0]
    c_hat = result.obs_centre[:, :, 0]
    sig = result.obs_sigma[:, :, 0]
    c_true = np.stack([ob.position_at(result.t[1:n + 1]) for ob in obstacles], axis=1)
    R_o = np.array([obs.safety_radius(ob, scenario.usv.r_A) for ob in obstacles])[None, :]
    rel = result.x[1:n + 1, None, :2] - c_true
    real = np.sum(nrm * rel, axis=2)
    plan = np.sum(nrm * (result.X1[:n, None, :2] - c_hat), axis=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(has & (sig > 0), (real - plan) / sig, np.nan)
        p_model = np.where(has & (sig > 0), stats.norm.cdf((R_o - plan) / sig),
                           np.where(has, (plan < R_o).astype(float), np.nan))
    out.update(row_violated=has & (real < R_o),
               intrusion=has & (np.linalg.norm(rel, axis=2) < R_o), z=z, p_model=p_model)
    return out


def obstacle_stage1_counts(result, scenario, burn_in: float = 0.0,
                           tol: float = BINDING_TOL) -> dict:
    """Summable per-run counts of :func:`obstacle_stage1_records`, pooled over the obstacles,
    from ``burn_in`` [s] on (default 0: the battery's encounters happen in the first seconds),
    with the steps before reported apart (``startup``).

    ``trials`` (step-obstacle pairs with a row), ``binding``, ``infeasible``,
    ``row_violations`` / ``intrusions`` (all trials), ``binding_row_violations`` /
    ``binding_intrusions`` (binding trials), ``predicted`` (the Gaussian model's expected
    ``row_violations``), ``z_n, z_sum, z_sumsq``, plus ``kind``, ``burn_in_s`` and
    ``binding_tol``.
    """
    burn_in = float(burn_in)
    if not np.isfinite(burn_in) or burn_in < 0:
        raise ValueError(f"burn_in must be a finite number >= 0 [s], got {burn_in!r}")
    rec = obstacle_stage1_records(result, scenario, tol)
    late = (rec["t"] >= burn_in - 1e-9)[:, None] & rec["trial"]
    early = (rec["t"] < burn_in - 1e-9)[:, None] & rec["trial"]
    b = rec["binding"] & late
    z = rec["z"][late]
    z = z[np.isfinite(z)]
    return {"kind": rec["kind"], "trials": int(late.sum()), "binding": int(b.sum()),
            "infeasible": int((rec["infeasible"] & late).sum()),
            "row_violations": int((rec["row_violated"] & late).sum()),
            "intrusions": int((rec["intrusion"] & late).sum()),
            "binding_row_violations": int((rec["row_violated"] & b).sum()),
            "binding_intrusions": int((rec["intrusion"] & b).sum()),
            "predicted": float(np.nansum(np.where(late, rec["p_model"], np.nan))),
            "z_n": int(z.size), "z_sum": float(z.sum()), "z_sumsq": float((z**2).sum()),
            "startup": {"trials": int(early.sum()),
                        "row_violations": int((rec["row_violated"] & early).sum())},
            "burn_in_s": burn_in, "binding_tol": float(tol)}


def obstacle_stage_records(result, scenario, tol: float = BINDING_TOL) -> dict:
    r"""Per step k, obstacle and stage j = 1..N, the stage-j obstacle row the plan imposed and
    what happened j steps later (:eq:`eq-obstacle-violation-stage`; j = 1 is
    :func:`obstacle_stage1_records`).

    For a *position* row (``halfplane``, ``chance``) at stage j — unit normal :math:`n_j`,
    predicted centre :math:`\hat c_j`, margin :math:`m_j`, predicted sd :math:`\sigma_j` of
    :math:`n_j^T(p_j - c_j)` (vessel covariance propagated with the ancillary gain plus the
    tracker's), plan offset :math:`\bar r_j = n_j^T(\bar p_j - \hat c_j)` (from the recorded
    slack: :math:`n_j^T\bar p_j` = slack + bound + margin) — with :math:`p_{k+j}` the realised
    position and :math:`c_{k+j}` the obstacle's true position at :math:`t_{k+j}`:

    * ``binding`` = :math:`|slack_j| \le` ``tol`` (the rule of :func:`stage1_records`);
    * ``row_violated`` = :math:`n_j^T(p_{k+j} - c_{k+j}) < R_o`; ``intrusion`` =
      :math:`\|p_{k+j} - c_{k+j}\| < R_o`;
    * ``z`` = :math:`(n_j^T(p_{k+j} - c_{k+j}) - \bar r_j)/\sigma_j`;
    * ``p_model`` = :math:`\Phi((R_o - \bar r_j)/\sigma_j)` (Gaussian model of
      ``row_violated``; :math:`\Phi(-\kappa)` at a binding chance row).

    ``trial`` marks the (k, obstacle, j) with a row whose outcome step k + j lies inside the run
    (the last j - 1 steps have no outcome at stage j). A velocity row (``vo_cone``) fills only
    ``trial`` and ``binding``. Returns (n, n_o, N) arrays plus ``t`` (n,), ``names``, ``kind``.
    """
    kind, obstacles, tol = _obstacle_rows_input(result, scenario, tol)
    n, n_o, N = result.obs_has_row.shape
    k_idx = np.arange(n)[:, None, None]
    j_idx = np.arange(1, N + 1)[None, None, :]
    inside = (k_idx + j_idx) <= n  # x[k + j] exists
    has = result.obs_has_row & inside & (kind != "none")
    slack = np.where(has, result.obs_slack, 0.0)
    out = {"t": result.t[:n], "names": [ob.name for ob in obstacles], "kind": kind,
           "trial": has, "slack": slack, "binding": has & (np.abs(slack) <= tol),
           "infeasible": has & (slack < -tol)}
    shape = (n, n_o, N)
    out.update(row_violated=np.zeros(shape, bool), intrusion=np.zeros(shape, bool),
               z=np.full(shape, np.nan), p_model=np.full(shape, np.nan))
    if kind != "position":
        return out
    step = np.minimum(k_idx + j_idx, n) + np.zeros(shape, int)  # outcome sample per trial
    t_out = result.t[step]  # (n, n_o, N)
    c_true = np.zeros(shape + (2,))
    for o, ob in enumerate(obstacles):
        c_true[:, o] = ob.position_at(t_out[:, o].ravel()).reshape(n, N, 2)
    R_o = np.array([obs.safety_radius(ob, scenario.usv.r_A) for ob in obstacles])[None, :, None]
    nrm = result.obs_normal
    rel = result.x[step, :2] - c_true
    real = np.sum(nrm * rel, axis=-1)
    plan = (result.obs_slack + result.obs_bound + result.obs_margin
            - np.sum(nrm * result.obs_centre, axis=-1))
    sig = result.obs_sigma
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(has & (sig > 0), (real - plan) / sig, np.nan)
        p_model = np.where(has & (sig > 0), stats.norm.cdf((R_o - plan) / sig),
                           np.where(has, (plan < R_o).astype(float), np.nan))
    out.update(row_violated=has & (real < R_o),
               intrusion=has & (np.linalg.norm(rel, axis=-1) < R_o), z=z, p_model=p_model)
    return out


def obstacle_stage_counts(result, scenario, burn_in: float = 0.0,
                          tol: float = BINDING_TOL) -> dict:
    """Summable per-run counts of :func:`obstacle_stage_records` per stage j = 1..N (lists of
    length N, entry j - 1), pooled over the obstacles, over the steps k with t_k >= ``burn_in``.

    ``trials``, ``binding``, ``infeasible``, ``row_violations`` and ``predicted`` (all trials:
    observed and the Gaussian model's expected count), ``binding_row_violations``,
    ``binding_intrusions``,
    ``binding_predicted`` (the Gaussian model's expected row violations among the binding
    trials), ``bz_n, bz_sum, bz_sumsq`` (z-scores of the binding trials) and ``z_n, z_sum,
    z_sumsq`` (all trials), plus ``kind``, ``burn_in_s`` and ``binding_tol``.
    """
    burn_in = float(burn_in)
    if not np.isfinite(burn_in) or burn_in < 0:
        raise ValueError(f"burn_in must be a finite number >= 0 [s], got {burn_in!r}")
    rec = obstacle_stage_records(result, scenario, tol)
    late = (rec["t"] >= burn_in - 1e-9)[:, None, None] & rec["trial"]
    b = rec["binding"] & late
    z = np.where(np.isfinite(rec["z"]), rec["z"], 0.0)
    zl, zb = late & np.isfinite(rec["z"]), b & np.isfinite(rec["z"])
    p = np.where(np.isfinite(rec["p_model"]), rec["p_model"], 0.0)

    def per_stage(mask, values=None, cast=int):
        v = mask if values is None else np.where(mask, values, 0.0)
        return [cast(x) for x in v.sum(axis=(0, 1))]

    return {"kind": rec["kind"], "trials": per_stage(late), "binding": per_stage(b),
            "infeasible": per_stage(late & rec["infeasible"]),
            "row_violations": per_stage(late & rec["row_violated"]),
            "predicted": per_stage(late, p, float),
            "binding_row_violations": per_stage(b & rec["row_violated"]),
            "binding_intrusions": per_stage(b & rec["intrusion"]),
            "binding_predicted": per_stage(b, p, float),
            "bz_n": per_stage(zb), "bz_sum": per_stage(zb, z, float),
            "bz_sumsq": per_stage(zb, z**2, float),
            "z_n": per_stage(zl), "z_sum": per_stage(zl, z, float),
            "z_sumsq": per_stage(zl, z**2, float),
            "burn_in_s": burn_in, "binding_tol": float(tol)}


def tracking_nees(result, scenario) -> np.ndarray:
    r"""Normalised estimation error squared of the in-loop obstacle tracker, per step and
    obstacle (n, n_o): :math:`e^TP^{-1}e` with :math:`e = \hat z - z` the error of the tracked
    (position, velocity) against the obstacle's true constant-velocity motion, P the tracker's
    covariance (:eq:`eq-cv-tracker`). For a consistent tracker its mean is 4, the dimension
    (Bar-Shalom et al. 2001); the first step of a track (velocity not yet observed) is NaN.

    Raises
    ------
    ValueError
        When the run did not track its obstacles (no ``[obstacle_noise]``, or a result saved
        before the tracker was recorded).
    """
    if result.obs_track is None or result.obs_track_cov is None:
        raise ValueError("tracking_nees needs a run with noisy obstacle measurements "
                         "([obstacle_noise]): this result records no tracker estimates")
    n, n_o = result.obs_track.shape[:2]
    if n_o != len(scenario.obstacles):
        raise ValueError(f"the result tracks {n_o} obstacles, the scenario has "
                         f"{len(scenario.obstacles)}: pass the scenario it was run with")
    t = np.asarray(result.t[:n], float)
    truth = np.zeros((n, n_o, 4))
    for o, ob in enumerate(scenario.obstacles):
        truth[:, o, :2] = ob.position_at(t)
        truth[:, o, 2:] = ob.velocity
    e = result.obs_track - truth
    nees = np.full((n, n_o), np.nan)
    if n > 1:
        nees[1:] = np.einsum("koi,koi->ko", e[1:],
                             np.linalg.solve(result.obs_track_cov[1:], e[1:, ..., None])[..., 0])
    return nees
