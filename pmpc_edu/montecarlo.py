r"""Monte Carlo comparison of chance-constraint formulations (issue 7, :ref:`choice-vp-large-eps`,
:ref:`choice-violation`).

For every *combination* (tightening, eps, obstacle form) the same R seeded closed loops are run:
run i uses the child ``numpy.random.SeedSequence(seed).spawn(R)[i]`` in every combination
(common random numbers), so any run can be replayed alone with :func:`replay`. Rates are
measured as :ref:`choice-violation` defines them:

* ``input`` - a correctness count that must be 0: commanded thrust outside its stage-0 tightened
  box (tolerance 1e-6 N, :func:`pmpc_edu.metrics.input_violations`);
* ``state`` (scenarios with state rows, e.g. ``channel``) - trials are every (step, row) imposed
  at stage 1, whatever kappa (``none`` has trials too); an event is the realised
  :math:`x_{k+1}` outside the *nominal* bound (:func:`pmpc_edu.metrics.state_violations`);
* ``obstacle`` (scenarios with obstacles) - trials are steps x obstacles, an event is a realised
  separation :math:`< 0` at :math:`x_{k+1}`; beside it the stage-1 obstacle-row statistic of
  :func:`obstacle_conditional_family` (the rate beyond the row given that it binds, the number
  set against eps for ``chance``, :eq:`eq-obstacle-violation`), the same test at every stage
  j of the plan (``conditional_stage``, :func:`obstacle_stage_family`,
  :eq:`eq-obstacle-violation-stage`), and the runs with a collision or an intrusion into the
  safety disc at some plant sub-step.

Each family is pooled over rows and runs, with per-row results (``rows``), "any row in a step"
(``any_row``) and per-run rates (``per_run``), each with a 95 % Clopper-Pearson interval next to
eps (plus a between-run Student-t interval, see :func:`pool_family`). Runs execute in-process,
on a dask ``LocalCluster``, a pool of spawned processes or a running dask scheduler, each
finished run streamed to ``OUT.runs.jsonl`` and an interrupted study resumable
(:mod:`pmpc_edu.mcrunner`, ``docs/scaling.md``); workers are processes with BLAS/OpenMP threads
set to 1, so a script that calls :func:`run_montecarlo` with ``jobs > 1`` needs the
``if __name__ == "__main__":`` guard.
``--randomise`` draws, per run and from the run's own generator (spawn key
``(i, 2)``, independent of the noise streams ``(i, 0), (i, 1)`` used by
:func:`pmpc_edu.simulate.noise_realisation`), the ranges in :data:`RANDOMISE_RANGES`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
import traceback

import numpy as np

from . import mcrunner, metrics
from . import obstacles as obs
from .mpc.backends import BACKENDS
from .mpc.formulation import Formulation
from .mpc.sqp import SQPController
from .params import NoiseParams
from .simulate import number_of_steps, package_versions, simulate
from .validation import LIMITS, check_limited, check_positive, check_seed, limit

__all__ = [
    "RANDOMISE_RANGES", "make_combinations", "run_seed", "randomise_scenario",
    "replay", "run_montecarlo", "rate_summary", "pool_family", "table", "add_parser", "run_cli",
    "conditional_family", "conditional_table", "obstacle_conditional_family",
    "obstacle_stage_family",
]

#: Per-run randomisation of ``--randomise`` (uniform draws; obstacles around the scenario's).
RANDOMISE_RANGES = {
    "d_mean": {"low": -9.0, "high": -6.0, "unit": "N",
               "note": "current mean, one draw applied to all four thrusters"},
    "obstacle_position": {"half_width": 1.0, "unit": "m",
                          "note": "scenario position + U[-1, 1] per axis"},
    "obstacle_velocity": {"half_width": 0.1, "unit": "m/s",
                          "note": "moving obstacles only: velocity + U[-0.1, 0.1] per axis"},
}


def _controller(scenario, formulation: Formulation, qp_backend="clarabel") -> SQPController:
    """The controller of one formulation on ``scenario`` (QP backend by name)."""
    return SQPController(scenario, formulation, backend=qp_backend)


def make_combinations(tightenings, eps_values, obstacle_forms=("penalty",), scenario=None):
    """All probabilistic formulations (:meth:`Formulation.paper`) of the given tightenings,
    eps values and obstacle forms, validated before any run (duplicates removed, order kept).

    Raises ``ValueError`` for an unknown tightening, an eps outside (0, 1), an obstacle form not
    in ``OBSTACLE_FORMS``, an empty list, or (given ``scenario``) anything the controller
    refuses to build.
    """
    out = list(dict.fromkeys(Formulation.paper(tightening=t, eps=e, obstacles=o)
                             for t in tightenings for e in eps_values for o in obstacle_forms))
    if not out:
        raise ValueError("need at least one tightening, one eps and one obstacle form")
    for combo in out:
        combo.tightening.kappa(combo.eps)
        if scenario is not None:
            _controller(scenario, combo)
    return out


def run_seed(seed: int, run_index: int) -> np.random.SeedSequence:
    """A fresh copy of ``SeedSequence(seed).spawn(R)[run_index]`` (independent of R)."""
    seed, run_index = check_seed("seed", seed), check_seed("run_index", run_index)
    return np.random.SeedSequence(seed, spawn_key=(run_index,))


def randomise_scenario(scenario, rng: np.random.Generator):
    """Scenario with the current mean and the obstacles drawn per :data:`RANDOMISE_RANGES`.

    * current mean: one draw ``U[-9, -6]`` N applied to all four thrusters (scenario: -7.5);
    * every obstacle position: the scenario's + ``U[-1, 1]`` m per axis;
    * moving obstacles' velocity: the scenario's + ``U[-0.1, 0.1]`` m/s per axis (static ones
      stay static); radius, gain and rho unchanged.

    Returns ``(scenario, drawn)``; ``drawn`` is a JSON-ready dict of the values used.
    """
    rr = RANDOMISE_RANGES
    d = float(rng.uniform(rr["d_mean"]["low"], rr["d_mean"]["high"]))
    nz = scenario.noise
    noise = NoiseParams(d_mean=np.full(4, d), W_d=nz.W_d, R_v=nz.R_v)
    drawn, new_obs = {"d_mean": d, "obstacles": {}}, []
    for ob in scenario.obstacles:
        pos = ob.position + rng.uniform(-1, 1, 2) * rr["obstacle_position"]["half_width"]
        vel = np.array(ob.velocity, float)
        if np.any(vel):
            vel = vel + rng.uniform(-1, 1, 2) * rr["obstacle_velocity"]["half_width"]
        new_obs.append(dataclasses.replace(ob, position=pos, velocity=vel))
        drawn["obstacles"][ob.name] = {"position": pos.tolist(), "velocity": vel.tolist()}
    return scenario.replace(noise=noise, obstacles=tuple(new_obs)), drawn


def _counts(flags: np.ndarray, names) -> dict:
    """Per-row and any-row counts of a boolean (steps, rows) event array."""
    return {
        "rows": {n: {"violations": int(flags[:, i].sum()), "trials": int(flags.shape[0])}
                 for i, n in enumerate(names)},
        "any_row": {"violations": int(flags.any(axis=1).sum()), "trials": int(flags.shape[0])},
    }


def _run_row(result, scenario, run_index: int) -> dict:
    """The per-run row of the JSON (no timings, so it is reproducible)."""
    inp = metrics.input_violations(result, scenario.mpc.F_max)
    _, collisions = metrics.min_separation(result, scenario)
    n = len(result.F)
    row = {
        "run_index": int(run_index),
        **metrics.iae(result),
        "input": {"violations": inp["violations_tightened"],
                  "violations_nominal": inp["violations_nominal"],
                  "trials": inp["input_trials"], "steps": n},
        "state": metrics.state_violations(result, scenario),
        "collisions": collisions,
        "margin_x_mean": float(result.margins_x.mean()) if result.margins_x.size else None,
        "margin_u_mean": float(result.margins_u.mean()) if n else None,
        "fallbacks": int(np.sum(result.fallback)),
    }
    if scenario.state_constraints and getattr(result, "X1", None) is not None:
        row["stage1"] = metrics.stage1_counts(result, scenario)
    if scenario.obstacles:
        sep = np.stack([obs.separation(result.x[1:, :2], ob, result.t[1:], scenario.usv.r_A)
                        for ob in scenario.obstacles], axis=1)
        row["obstacle"] = _counts(sep < 0.0, [ob.name for ob in scenario.obstacles])
        clear = metrics.substep_separation(result, scenario)
        row["min_clearance"] = {k: float(np.min(v)) for k, v in clear.items()}
        if getattr(result, "obs_has_row", None) is not None:
            row["obstacle_stage1"] = metrics.obstacle_stage1_counts(result, scenario)
            row["obstacle_stages"] = metrics.obstacle_stage_counts(result, scenario)
    return row


def replay(scenario, combination: Formulation, seed: int, run_index: int, *, T_sim=None,
           randomise: bool = False, qp_backend: str = "clarabel"):
    """Replay run ``run_index`` of a Monte Carlo alone.

    Returns ``(row, result)``: the per-run row exactly as in the JSON ``per_run`` list and the
    :class:`pmpc_edu.simulate.SimResult` of the run. ``seed`` and ``run_index`` are integers
    >= 0 (``2.7`` or ``True`` are refused, never rounded).
    """
    if not isinstance(combination, Formulation):
        raise ValueError(f"combination must be a Formulation, got {combination!r}")
    seed, run_index = check_seed("seed", seed), check_seed("run_index", run_index)
    if T_sim is not None:  # before the controller is built
        number_of_steps(check_positive("T_sim", T_sim), scenario.mpc.Ts)
    drawn = None
    if randomise:
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(run_index), 2)))
        scenario, drawn = randomise_scenario(scenario, rng)
    result = simulate(scenario, _controller(scenario, combination, qp_backend),
                      run_seed(seed, run_index), T_sim=T_sim, progress=False)
    # no step at all (the first step failed): nothing to measure; the row says it failed
    row = _run_row(result, scenario, run_index) if len(result.F) else {"run_index": run_index}
    if drawn is not None:
        row["randomised"] = drawn
    return row, result


def _task(scenario, combination, seed, run_index, T_sim, randomise, qp_backend="clarabel"):
    """Worker body: ``(row, solve_times)``; a raised error, an aborted run or non-finite
    metrics become a failure row (never a NaN row counted as a success)."""
    try:
        row, result = replay(scenario, combination, seed, run_index, T_sim=T_sim,
                             randomise=randomise, qp_backend=qp_backend)
    except Exception as exc:  # noqa: BLE001 - reported in the JSON, not hidden
        text = "".join(traceback.format_exception_only(type(exc), exc)).strip()
        return {"run_index": int(run_index), "error": text}, []
    problem = _run_problem(row, result)
    if problem:
        return {"run_index": int(run_index), "error": problem,
                "steps_completed": len(result.F)}, []
    return row, result.solve_time.tolist()


def _run_problem(row, result) -> str | None:
    """Why a finished run cannot count as a success (None when it can)."""
    if result.aborted:
        a = result.aborted
        return f"aborted at step {a['step']} (t = {a['t']:g} s): {a['reason']}"
    bad = [k for k in ("iae_x", "iae_y") if not np.isfinite(row.get(k, np.nan))]
    if bad:
        return f"non-finite metrics: {', '.join(bad)}"
    return None


def _failure(run_index, exc) -> tuple:
    return {"run_index": int(run_index), "error": f"worker: {exc!r}"}, []


def _backend(jobs, cluster, scheduler, n_tasks) -> tuple[str, int, int]:
    """``(backend, workers, jobs for meta)`` of :func:`pmpc_edu.mcrunner.execute`."""
    if cluster is not None and scheduler is not None:
        raise ValueError("--cluster and --scheduler exclude each other; give one")
    jobs = _default_jobs() if jobs is None else check_limited("jobs", jobs, "jobs")
    if scheduler is not None:
        if not mcrunner.dask_available():
            raise ValueError("--scheduler needs dask.distributed: pip install 'pmpc-edu[scale]'")
        return "dask", jobs, jobs
    if cluster is not None:
        kind, w = mcrunner.parse_cluster(cluster)
        if kind == "local" and not mcrunner.dask_available():
            raise ValueError("--cluster local needs dask.distributed: pip install "
                             "'pmpc-edu[scale]' (or use --cluster pool)")
        w = jobs if w is None else w
        backend = "dask" if kind == "local" else "pool"
        return backend, max(1, min(w, n_tasks)), w
    workers = min(jobs, n_tasks)
    if workers <= 1:
        return "inprocess", 1, jobs
    return ("dask" if mcrunner.dask_available() else "pool"), workers, jobs


def _execute(tasks, backend, workers, scheduler, progress, stream):
    """Outcomes of ``tasks`` (argument tuples of :func:`_task`): those already in ``stream``
    (resume), the others run and each streamed as it finishes. SIGINT -> Interrupted."""
    out = [None] * len(tasks)
    todo = []
    for i, args in enumerate(tasks):
        stored = stream.outcome(args[1], args[3]) if stream is not None else None
        if stored is None:
            todo.append(i)
        else:
            out[i] = (stored[0], stored[1])

    def on_done(j, result):
        i = todo[j]
        if isinstance(result, BaseException):
            result = _failure(tasks[i][3], result)
        out[i] = result
        if stream is not None:
            stream.write(tasks[i][1], tasks[i][3], result)

    try:
        mcrunner.execute(_task, [tasks[i] for i in todo], on_done, backend=backend,
                         workers=workers, scheduler=scheduler, progress=progress)
    except KeyboardInterrupt:
        done = sum(o is not None for o in out)
        raise mcrunner.Interrupted(done, len(tasks), stream.path if stream else None) from None
    finally:
        if stream is not None:
            stream.close()
    return out, len(tasks) - len(todo)


def rate_summary(violations: int, trials: int, eps=None) -> dict:
    """``{"violations", "trials", "rate", "ci95", "eps"}`` (rate None when there are no trials)."""
    lo, hi = metrics.clopper_pearson(int(violations), int(trials))
    return {"violations": int(violations), "trials": int(trials),
            "rate": violations / trials if trials else None, "ci95": [lo, hi], "eps": eps}


def pool_family(per_run: list, eps=None, run_index=None) -> dict:
    """Pool one constraint family over runs.

    ``per_run`` holds one ``{"rows": {name: {"violations", "trials"}}, "any_row": {...}}`` per
    run (the layout of :func:`pmpc_edu.metrics.state_violations`); ``run_index`` labels them
    (default 0, 1, ...). Returns the pooled rate over every (step, row) trial, plus ``rows``,
    ``any_row`` and ``per_run`` rate summaries, and ``between_runs`` (mean, std and a 95 %
    Student-t interval of the per-run rates).

    The Clopper-Pearson intervals treat every trial as an independent Bernoulli draw. Closed-loop
    steps are autocorrelated and rows may be correlated, which makes those intervals too narrow;
    ``between_runs`` only assumes independent runs.
    """
    names = list(dict.fromkeys(n for r in per_run for n in r["rows"]))
    rows = {n: rate_summary(sum(r["rows"][n]["violations"] for r in per_run),
                            sum(r["rows"][n]["trials"] for r in per_run), eps) for n in names}
    any_v = sum(r["any_row"]["violations"] for r in per_run)
    any_t = sum(r["any_row"]["trials"] for r in per_run)
    runs = []
    for i, r in enumerate(per_run):
        k = sum(c["violations"] for c in r["rows"].values())
        entry = rate_summary(k, sum(c["trials"] for c in r["rows"].values()), eps)
        runs.append({"run_index": i if run_index is None else int(run_index[i]), **entry})
    out = rate_summary(sum(s["violations"] for s in rows.values()),
                       sum(s["trials"] for s in rows.values()), eps)
    out.update(rows=rows, any_row=rate_summary(any_v, any_t, eps), per_run=runs,
               between_runs=_between_runs([r["rate"] for r in runs if r["rate"] is not None]))
    return out


def _between_runs(rates) -> dict:
    """Mean, std and 95 % Student-t interval of per-run rates (runs are independent)."""
    from scipy import stats

    v = np.asarray(rates, float)
    if v.size < 2:
        return {"mean": float(v.mean()) if v.size else None, "std": None, "ci95_t": None}
    m, sd = float(v.mean()), float(v.std(ddof=1))
    half = float(stats.t.ppf(0.975, v.size - 1)) * sd / np.sqrt(v.size)
    return {"mean": m, "std": sd, "ci95_t": [m - half, m + half]}


def _zscore(z_n, z_sum, z_sq) -> dict:
    """Mean and (unbiased) sd of pooled z-scores from their count, sum and sum of squares."""
    z_mean = z_sum / z_n if z_n else None
    z_sd = float(np.sqrt(max(z_sq / z_n - z_mean**2, 0.0) * z_n / (z_n - 1))) if z_n > 1 else None
    return {"mean": z_mean, "sd": z_sd, "n": int(z_n)}


def conditional_family(rows: list) -> dict:
    """The headline of the state rows (:ref:`choice-violation-statistic`) from the per-run
    ``stage1`` counts (:func:`pmpc_edu.metrics.stage1_counts`).

    * ``conditional``: violation rate among the (step, row) trials whose stage-1 row binds,
      after the burn-in, with its n and a between-runs interval - the number to set against
      eps; ``conditional_rows``: the same per row;
    * ``binding_share``: binding trials / trials after the burn-in;
    * ``zscore``: mean and sd of the one-step errors in units of the predicted sd, after the
      burn-in (about 0 and 1 when the covariance is consistent);
    * ``observed_vs_predicted``: violations after the burn-in and the Gaussian model's count;
    * ``closed_loop_frequency``: the unconditional per-step rate after the burn-in with its
      between-runs interval - diluted by the non-binding steps, *not* a number to compare
      with eps;
    * ``startup``: trials and violations before the burn-in, reported apart.

    Returns ``{}`` when no run has the counts.
    """
    runs = [r["stage1"] for r in rows if "stage1" in r]
    if not runs:
        return {}

    def arr(key, part=lambda s: s["all"]):
        return np.array([part(s)[key] for s in runs], float)

    def cond(part):
        return metrics.conditional_rate(arr("binding_violations", part), arr("binding", part))

    names = list(dict.fromkeys(n for s in runs for n in s["rows"]))
    trials = arr("trials")
    zscore = _zscore(arr("z_n").sum(), arr("z_sum").sum(), arr("z_sumsq").sum())
    freq = metrics.conditional_rate(arr("violations"), trials)
    freq["method"] = "unconditional per (step, row) after the burn-in; " + freq["method"]
    return {
        "conditional": cond(lambda s: s["all"]),
        "conditional_rows": {n: cond(lambda s, n=n: s["rows"][n]) for n in names},
        "binding_share": float(arr("binding").sum() / trials.sum()) if trials.sum() else None,
        "infeasible_share": (float(arr("infeasible").sum() / trials.sum())
                             if trials.sum() else None),
        "zscore": zscore,
        "observed_vs_predicted": {"observed": int(arr("violations").sum()),
                                  "predicted": float(arr("predicted").sum()),
                                  "model": "Gaussian, stage-1 mean and sd of each plan"},
        "closed_loop_frequency": freq,
        "startup": {"burn_in_s": runs[0]["burn_in_s"],
                    "trials": int(sum(s["startup"]["trials"] for s in runs)),
                    "violations": int(sum(s["startup"]["violations"] for s in runs))},
        "binding_tol": runs[0]["binding_tol"],
    }


def obstacle_conditional_family(rows: list, rho=None) -> dict:
    """The headline of the obstacle rows (:ref:`choice-violation-statistic`) from the per-run
    ``obstacle_stage1`` counts (:func:`pmpc_edu.metrics.obstacle_stage1_counts`) and
    ``min_clearance``.

    * ``conditional``: rate of a realised next position beyond the stage-1 row (about the
      obstacle's true position) among the trials whose stage-1 row binds, with its n and a
      between-runs interval — the number to set against eps (``chance`` form);
      ``conditional_disc``: the same for an intrusion into the safety disc (<= it);
    * ``binding_share``, ``infeasible_share``: binding / infeasible trials over all trials;
    * ``zscore``: one-step errors of the relative position along the normal in predicted sds
      (vessel plus obstacle covariance; about 0 and 1 when consistent);
    * ``observed_vs_predicted``: row violations over all trials and the Gaussian model's count;
    * ``closed_loop_frequency`` (row) and ``closed_loop_disc``: unconditional per-trial rates
      (not compared with eps);
    * ``collision_runs`` / ``intrusion_runs``: runs whose clearance falls below 0 / below rho
      (``rho`` {name: rho}) at some plant sub-step, Clopper-Pearson over runs (runs are
      independent).

    * ``conditional_stage`` (:func:`obstacle_stage_family`): the same test at every stage j of
      the plan (:eq:`eq-obstacle-violation-stage`), pooled over j and per stage.

    Returns ``{}`` when no run has the counts.
    """
    runs = [r["obstacle_stage1"] for r in rows if "obstacle_stage1" in r]
    out = {}
    clear = [r["min_clearance"] for r in rows if "min_clearance" in r]
    if clear:
        col = sum(min(c.values()) < 0.0 for c in clear)
        out["collision_runs"] = rate_summary(col, len(clear))
        if rho is not None:
            intr = sum(any(v < rho[k] for k, v in c.items()) for c in clear)
            out["intrusion_runs"] = rate_summary(intr, len(clear))
        out["min_clearance"] = {"min": float(min(min(c.values()) for c in clear)),
                                "max": float(max(min(c.values()) for c in clear))}
    if not runs:
        return out

    def arr(key):
        return np.array([s[key] for s in runs], float)

    trials = arr("trials")
    zscore = _zscore(arr("z_n").sum(), arr("z_sum").sum(), arr("z_sumsq").sum())

    def share(key):
        return float(arr(key).sum() / trials.sum()) if trials.sum() else None

    freq = metrics.conditional_rate(arr("row_violations"), trials)
    freq["method"] = "unconditional per (step, obstacle) trial; " + freq["method"]
    disc = metrics.conditional_rate(arr("intrusions"), trials)
    disc["method"] = "unconditional per (step, obstacle) trial; " + disc["method"]
    out.update({
        "kind": runs[0]["kind"],
        "conditional": metrics.conditional_rate(arr("binding_row_violations"), arr("binding")),
        "conditional_disc": metrics.conditional_rate(arr("binding_intrusions"),
                                                     arr("binding")),
        "binding_share": share("binding"), "infeasible_share": share("infeasible"),
        "zscore": zscore,
        "observed_vs_predicted": {"observed": int(arr("row_violations").sum()),
                                  "predicted": float(arr("predicted").sum()),
                                  "model": "Gaussian, stage-1 mean and sd of each plan"},
        "closed_loop_frequency": freq, "closed_loop_disc": disc,
        "startup": {"burn_in_s": runs[0]["burn_in_s"],
                    "trials": int(sum(s["startup"]["trials"] for s in runs)),
                    "row_violations": int(sum(s["startup"]["row_violations"] for s in runs))},
        "binding_tol": runs[0]["binding_tol"],
    })
    stage = obstacle_stage_family(rows)
    if stage:
        out["conditional_stage"] = stage
    return out


def obstacle_stage_family(rows: list) -> dict:
    """The chance constraint tested as posed at each stage j (:eq:`eq-obstacle-violation-stage`)
    from the per-run ``obstacle_stages`` counts (:func:`pmpc_edu.metrics.obstacle_stage_counts`).

    ``{"rate", "n", "ci95", "method"}``: the rate of a realised position p_{k+j} beyond the
    stage-j row (about the true obstacle) among the (k, obstacle, j) trials whose stage-j row
    binds, pooled over j, with the between-runs interval (the trials at different j and nearby
    k overlap in time, so the run is the unit); ``violations`` (the count), ``predicted`` (the
    Gaussian model's expected count among those trials, n Phi(-kappa) at binding chance rows),
    ``intrusions`` (inside the safety disc), ``zscore`` of the binding trials and
    ``zscore_all`` of every trial with a row (``zscore_all_per_stage``: a list over j);
    ``per_stage`` {j: the same for stage j alone} for the stages with a binding trial, and
    ``stages_without_binding``. Position rows only; ``{}`` otherwise or without the counts.
    """
    runs = [r["obstacle_stages"] for r in rows if "obstacle_stages" in r]
    if not runs or runs[0]["kind"] != "position":
        return {}

    def arr(key):
        return np.array([s[key] for s in runs], float)  # (runs, N)

    b, k = arr("binding"), arr("binding_row_violations")

    def block(sel):
        out = metrics.conditional_rate(k[:, sel].sum(axis=1), b[:, sel].sum(axis=1))
        out["method"] = ("(step, obstacle, stage) trials whose row binds; " + out["method"])
        out["violations"] = int(k[:, sel].sum())
        out["predicted"] = float(arr("binding_predicted")[:, sel].sum())
        out["intrusions"] = int(arr("binding_intrusions")[:, sel].sum())
        out["zscore"] = _zscore(arr("bz_n")[:, sel].sum(), arr("bz_sum")[:, sel].sum(),
                                arr("bz_sumsq")[:, sel].sum())
        return out

    N = b.shape[1]
    out = block(slice(None))
    out["zscore_all"] = _zscore(arr("z_n").sum(), arr("z_sum").sum(), arr("z_sumsq").sum())
    zn, zs, zq = arr("z_n").sum(axis=0), arr("z_sum").sum(axis=0), arr("z_sumsq").sum(axis=0)
    out["zscore_all_per_stage"] = [_zscore(zn[j], zs[j], zq[j]) for j in range(b.shape[1])]
    out["per_stage"] = {str(j + 1): block(slice(j, j + 1)) for j in range(N) if b[:, j].sum()}
    out["stages_without_binding"] = [j + 1 for j in range(N) if not b[:, j].sum()]
    out["binding_share"] = float(b.sum() / arr("trials").sum()) if arr("trials").sum() else None
    out["burn_in_s"], out["binding_tol"] = runs[0]["burn_in_s"], runs[0]["binding_tol"]
    return out


def conditional_table(mc: dict) -> str:
    """Plain-text table of the state-row headline (:func:`conditional_family`): per combination
    the conditional rate [95 % between-runs CI] (n) next to eps, the binding share, the z-score
    sd, observed / predicted violations, the closed-loop frequency (not compared with eps) and
    the start-up violations."""
    head = (f"{'tightening':<10} {'eps':>5} {'cond. rate [95% CI] (n)':<34} {'binding':>7}"
            f" {'z sd':>5} {'obs/pred':>13} {'cl-freq':>7} {'start-up':>8}")
    lines = [head]
    for c in mc["combinations"]:
        st = c["violation"].get("state") or {}
        if "conditional" not in st:
            continue
        cd, ov = st["conditional"], st["observed_vs_predicted"]
        lo, hi = cd["ci95"]
        ci = "-" if lo is None else f"[{lo:.3f}, {hi:.3f}]"
        rate = "-" if cd["rate"] is None else f"{cd['rate']:.3f}"
        sd = st["zscore"]["sd"]
        share = st["binding_share"]
        cell = f"{rate} {ci} ({cd['n']})"
        lines.append(
            f"{c['tightening']:<10} {c['eps']:>5.3g} {cell:<34}"
            f" {share if share is not None else float('nan'):>7.3f}"
            f" {sd if sd is not None else float('nan'):>5.2f}"
            f" {str(ov['observed']) + '/' + format(ov['predicted'], '.0f'):>13}"
            f" {st['closed_loop_frequency']['rate'] or 0:>7.4f}"
            f" {st['startup']['violations']:>8}")
    return "\n".join(lines)


def _mean_std(values) -> dict:
    v = np.asarray(values, float)
    if not v.size:
        return {"mean": None, "std": None, "per_run": []}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
            "per_run": v.tolist()}


def _mean(values):
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def _summarise(combo, runs, outcomes, has_rows, has_obstacles, rho=None) -> dict:
    """One entry of ``combinations`` from the ``runs`` outcomes of ``combo`` (``rho``: the
    obstacles' safety margins by name)."""
    rows = [r for r, _ in outcomes if "error" not in r]
    failures = [r for r, _ in outcomes if "error" in r]
    inp = rate_summary(sum(r["input"]["violations"] for r in rows),
                       sum(r["input"]["trials"] for r in rows))
    inp.update(steps=sum(r["input"]["steps"] for r in rows), eps=None,
               violations_nominal=sum(r["input"]["violations_nominal"] for r in rows))
    idx = [r["run_index"] for r in rows]
    violation = {"input": inp}
    if has_rows:
        violation["state"] = pool_family([r["state"] for r in rows], combo.eps, idx)
        violation["state"].update(conditional_family(rows))
    if has_obstacles:
        violation["obstacle"] = pool_family([r["obstacle"] for r in rows], combo.eps, idx)
        violation["obstacle"].update(obstacle_conditional_family(rows, rho))
    times = np.concatenate([np.asarray(t, float) for _, t in outcomes] + [np.zeros(0)])
    return {
        **combo.to_dict(), "runs": runs, "completed": len(rows),
        "violation": violation,
        "collisions": sum(r["collisions"] for r in rows),
        "iae_x": _mean_std([r["iae_x"] for r in rows]),
        "iae_y": _mean_std([r["iae_y"] for r in rows]),
        "margin_mean": {"x": _mean(r["margin_x_mean"] for r in rows),
                        "u": _mean(r["margin_u_mean"] for r in rows)},
        "solve_time_ms": metrics.timing_summary(times),
        "fallbacks": sum(r["fallbacks"] for r in rows),
        "failures": failures, "per_run": rows,
    }


def run_montecarlo(scenario, combinations, runs: int, *, seed: int = 0, jobs: int | None = None,
                   T_sim=None, randomise: bool = False, progress=None, cluster=None,
                   scheduler=None, stream=None, resume: bool = False,
                   qp_backend: str = "clarabel") -> dict:
    """Run ``runs`` seeded closed loops per combination; return the JSON-ready summary.

    Runs are executed in-process (``jobs == 1``), on a dask ``LocalCluster`` (the default for
    ``jobs > 1`` when dask is installed), a process pool, or a running dask scheduler; each
    finished run is appended to ``stream`` (a ``.runs.jsonl`` path) as it completes, and
    ``resume`` reuses the runs already there (:mod:`pmpc_edu.mcrunner`). The per-run rows
    depend only on the seeds, never on the backend. SIGINT raises
    :class:`pmpc_edu.mcrunner.Interrupted` after stopping the workers.

    Parameters
    ----------
    scenario : Scenario
    combinations : list of Formulation (see :func:`make_combinations`); an eps of None takes
        the scenario's
    runs : int >= 1
    seed : int >= 0, root of the per-run seeds (:func:`run_seed`)
    jobs : int >= 1 or None (CPU count); 1 runs in-process
    T_sim : float or None, duration of each run [s] (default ``scenario.T_sim``)
    randomise : bool, per-run draws of :data:`RANDOMISE_RANGES`
    progress : bool or None, progress bar (default: when stderr is a terminal)
    cluster : ``"local"``, ``"local:W"``, ``"pool"``, ``"pool:W"`` or None (see above)
    scheduler : ``"tcp://HOST:PORT"`` of a running dask scheduler, or None
    stream : path or None, the ``.runs.jsonl`` file; resume : bool, reuse its finished runs
    qp_backend : str, the controller's QP backend (:data:`pmpc_edu.mpc.backends.BACKENDS`)
    """
    combinations = list(combinations)
    if not combinations or not all(isinstance(c, Formulation) for c in combinations):
        raise ValueError("combinations must be a non-empty list of Formulation objects")
    combinations = [c.resolve(scenario) for c in combinations]
    runs = check_limited("runs", runs, "runs")
    seed = check_seed("seed", seed)
    if runs * len(combinations) > limit("tasks"):
        raise ValueError(f"runs x combinations must be <= {limit('tasks')}, got "
                         f"{runs} x {len(combinations)} ({LIMITS['tasks'][1]})")
    n_tasks = runs * len(combinations)
    backend, workers, jobs = _backend(jobs, cluster, scheduler, n_tasks)
    if scheduler is not None:
        scheduler = mcrunner.check_scheduler(scheduler)
    T_sim = scenario.T_sim if T_sim is None else check_positive("T_sim", T_sim)
    number_of_steps(T_sim, scenario.mpc.Ts)  # the same rule as simulate, before any run
    for combo in combinations:
        _controller(scenario, combo, qp_backend)  # refuse before any run
    if stream is not None:
        header = mcrunner.study_header(scenario, seed, T_sim, randomise, qp_backend)
        stream = mcrunner.Stream(stream, header, resume)
    elif resume:
        raise ValueError("resume needs a stream (the .runs.jsonl of --json OUT)")
    t0 = time.perf_counter()
    tasks = [(scenario, c, seed, i, T_sim, randomise, qp_backend) for c in combinations
             for i in range(runs)]
    outcomes, reused = _execute(tasks, backend, workers, scheduler, progress, stream)
    flags = bool(scenario.state_constraints), bool(scenario.obstacles)
    rho = {ob.name: ob.rho for ob in scenario.obstacles}
    out = [_summarise(c, int(runs), outcomes[j * runs:(j + 1) * runs], *flags, rho)
           for j, c in enumerate(combinations)]
    meta = {"seed": int(seed), "scenario": scenario.name, "scenario_sha256": scenario.sha256,
            "runs": int(runs), "jobs": int(jobs), "T_sim": float(T_sim),
            "randomise": bool(randomise), "qp_backend": qp_backend,
            "tol_input_N": metrics.TOL_INPUT,
            "state_rows": [r.name for r in scenario.state_constraints],
            "obstacles": [ob.name for ob in scenario.obstacles],
            "package_versions": package_versions(),
            "failed_runs": sum(len(c["failures"]) for c in out),
            "execution": {"backend": backend, "workers": workers, "scheduler": scheduler,
                          "resumed_runs": reused},
            "wall_time_s": time.perf_counter() - t0}
    if randomise:
        meta["randomise_ranges"] = RANDOMISE_RANGES
    return {"combinations": out, "meta": meta}


def _default_jobs() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _fmt_rate(entry) -> str:
    if entry["rate"] is None:
        return "-"
    lo, hi = entry["ci95"]
    return f"{entry['rate']:.4f} [{lo:.4f}, {hi:.4f}]"


def table(mc: dict) -> str:
    """Plain-text table of a Monte Carlo summary (one line per combination).

    ``cl-freq`` is the closed-loop frequency: the pooled per-step state rate over all steps (the
    obstacle rate for scenarios without state rows), with Clopper-Pearson bounds that treat the
    steps as independent; it is not what eps bounds (:func:`conditional_table` has that);
    ``margin`` the mean state-row margin [m]; times in ms; ``fb`` fallbacks.
    """
    head = (f"{'tightening':<10} {'eps':>5} {'obst':<9} {'runs':>4} {'cl-freq [95% CI]':<26}"
            f" {'any_row':<8} {'input':>5} {'IAE x':>7} {'IAE y':>7} {'margin':>7}"
            f" {'t_mean':>7} {'t_p90':>7} {'fb':>4} {'fail':>4}")
    lines = [head]
    for c in mc["combinations"]:
        st = c["violation"].get("state") or c["violation"].get("obstacle")
        mx = c["margin_mean"]["x"]
        iae_x, iae_y = c["iae_x"]["mean"], c["iae_y"]["mean"]
        lines.append(
            f"{c['tightening']:<10} {c['eps']:>5.3g} {c['obstacles']:<9} {c['completed']:>4} "
            f"{_fmt_rate(st) if st else '-':<26} "
            f"{(st['any_row']['rate'] or 0) if st else 0:<8.4f} "
            f"{c['violation']['input']['violations']:>5} "
            f"{iae_x or float('nan'):>7.3f} {iae_y or float('nan'):>7.3f} "
            f"{mx if mx is not None else float('nan'):>7.4f} "
            f"{c['solve_time_ms']['mean']:>7.2f} {c['solve_time_ms']['p90']:>7.2f} "
            f"{c['fallbacks']:>4} {len(c['failures']):>4}")
    return "\n".join(lines)


def _csv(kind):
    def parse(text):
        try:
            return [kind(s) for s in str(text).split(",") if s.strip()]
        except ValueError as exc:
            raise ValueError(f"expected a comma-separated list, got {text!r}") from exc
    return parse


def add_parser(subparsers) -> None:
    """Register ``montecarlo`` (sets ``func=run_cli``)."""
    from .validation import raw_number

    p = subparsers.add_parser("montecarlo", help="Monte Carlo comparison of formulations")
    p.add_argument("--scenario", required=True, metavar="NAME|PATH")
    p.add_argument("--runs", required=True, type=raw_number, metavar="R")
    p.add_argument("--tightening", default="cantelli,vp,gaussian,none", type=_csv(str))
    p.add_argument("--eps", default=None, type=_csv(float), help="default: the scenario's eps")
    p.add_argument("--obstacles", default="penalty", type=_csv(str))
    p.add_argument("--jobs", type=raw_number, default=None, metavar="J",
                   help="workers (default: CPU count); 1 runs in this process")
    p.add_argument("--seed", type=raw_number, default=0, metavar="S")
    p.add_argument("--T-sim", dest="T_sim", type=raw_number, default=None, metavar="T")
    p.add_argument("--json", required=True, metavar="OUT",
                   help="summary file; each finished run is also streamed to OUT.runs.jsonl")
    p.add_argument("--resume", action="store_true",
                   help="complete an interrupted study from OUT.runs.jsonl (same seeds)")
    p.add_argument("--cluster", default=None, metavar="local[:W]|pool[:W]",
                   help="dask LocalCluster of W workers (default when dask is installed) or "
                        "the process pool")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="a running dask scheduler (see docs/scaling.md)")
    p.add_argument("--plots", default=None, metavar="DIR", help="write the PNG figures here")
    p.add_argument("--randomise", action="store_true", help="draw current and obstacles per run")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--backend", dest="qp_backend", default="clarabel", choices=sorted(BACKENDS),
                   help="QP backend of the controller (default clarabel)")
    p.set_defaults(func=run_cli)


def _resume_hint(args) -> str:
    import shlex

    argv = list(getattr(args, "argv", None) or [])
    if not argv:
        return "run the same command again with --resume"
    if "--resume" not in argv:
        argv.append("--resume")
    return "resume with: " + shlex.join(["pmpc-edu", *argv])


def run_cli(args) -> int:
    """Run the ``montecarlo`` command; bad input raises ``ValueError`` before any run.

    Returns 0 when every run succeeded, 1 when any failed (the summary says how many) and 130
    after SIGINT (the finished runs stay in ``OUT.runs.jsonl``; ``--resume`` completes it).
    """
    from . import scenarios
    from .outputs import Outputs, check_output_dir, check_output_file

    runs = check_limited("--runs", args.runs, "runs")
    seed = check_seed("--seed", args.seed)
    jobs = None if args.jobs is None else check_limited("--jobs", args.jobs, "jobs")
    T_sim = None if args.T_sim is None else check_positive("--T-sim", args.T_sim)
    json_out = check_output_file("--json", args.json)
    stream = mcrunner.stream_path(json_out)
    check_output_file("--json", stream)
    if args.plots:
        check_output_dir("--plots", args.plots)
    sc = scenarios.load(args.scenario)
    eps = args.eps if args.eps is not None else [sc.mpc.eps]
    combos = make_combinations(args.tightening, eps, args.obstacles, scenario=sc)
    try:
        with mcrunner.sigterm_as_interrupt():
            mc = run_montecarlo(sc, combos, runs, seed=seed, jobs=jobs,
                                T_sim=T_sim, randomise=args.randomise,
                                progress=False if args.no_progress else None,
                                cluster=getattr(args, "cluster", None),
                                scheduler=getattr(args, "scheduler", None), stream=stream,
                                resume=getattr(args, "resume", False),
                                qp_backend=getattr(args, "qp_backend", "clarabel"))
    except mcrunner.Interrupted as exc:
        print(f"pmpc-edu montecarlo: {exc}; {_resume_hint(args)}", file=sys.stderr)
        return 130
    with Outputs() as out:
        out.path(json_out).write_text(json.dumps(mc, indent=1))
        paths = []
        if args.plots:
            from .plots.montecarlo import save_montecarlo_plots

            paths = save_montecarlo_plots(mc, args.plots, outputs=out)
    print(table(mc))
    if any("conditional" in (c["violation"].get("state") or {}) for c in mc["combinations"]):
        print(conditional_table(mc))
    for path in paths:
        print(path)
    failed, total = mc["meta"]["failed_runs"], runs * len(combos)
    if failed:
        print(f"pmpc-edu montecarlo: {failed} of {total} runs failed (their errors are under "
              f"'failures' in {json_out}); {_resume_hint(args)} to run them again",
              file=sys.stderr)
        return 1
    return 0
