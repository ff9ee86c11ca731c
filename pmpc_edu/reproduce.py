r"""The reproduction job: both controllers on the paper scenario, Figs. 4-11 and the numbers
(the paper's reported results, :ref:`choice-calibration-targets`; what a violation is,
:ref:`choice-violation`).

:func:`reproduce` runs the probabilistic and the traditional NMPC with the same seed (common
random numbers, :ref:`choice-noise`) and writes into ``out_dir``::

    probabilistic.npz/.json, traditional.npz/.json  the two SimResults
    fig04.png ... fig11.png (and .pdf)              the paper's figures
    results.json     {probabilistic, traditional, paper, ratios, meta}
    results.md       the paper's numbers beside ours

:func:`simulate_job` is one closed loop with its metrics (the ``pmpc-edu simulate`` command).
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing as mp
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from . import scenarios as _scenarios
from .metrics import avoidance_summary, summarise
from .mpc.formulation import Formulation
from .mpc.sqp import SQPController
from .outputs import Outputs, check_output_dir, check_output_file
from .simulate import SimResult, package_versions, simulate
from .validation import check_int, check_positive, check_seed

__all__ = [
    "reproduce",
    "simulate_job",
    "paper_numbers",
    "results_markdown",
    "write_json",
    "check_formats",
    "PAPER",
    "FAST_T_SIM",
    "FORMATS",
]

#: Duration of ``fast=True`` runs [s] (before the moving obstacle, met at ~11 s).
FAST_T_SIM = 8.0
#: Figure file formats accepted by :func:`reproduce`.
FORMATS = ("png", "pdf", "svg")

# : The paper's reported numbers (:ref:`choice-calibration-targets`, FOUND-text). IAE in m s
# (printed as "m" in the
#: paper); steady-state errors in m. The probabilistic error at the target is "about 0" in
#: the text, with no number.
PAPER = {
    "probabilistic": {"iae_x": 124.115, "iae_y": 105.418},
    "traditional": {
        "iae_x": 248.284,
        "iae_y": 149.93,
        "sse_x": 2.0,
        "sse_y": 1.25,
        "offset_norm": 2.36,
    },
    "ratios": {"x": 2.0004, "y": 1.4222, "pooled": 1.73},
    "notes": {
        "source": "choice-calibration-targets (paper text, Section 7); IAE over 70 s",
        "probabilistic_sse": "the text says the probabilistic error at the target is about 0",
        "offset_norm": "sqrt(2^2 + 1.25^2) from the traditional steady-state errors",
        "pooled": "(248.284 + 149.93) / (124.115 + 105.418)",
    },
}


def paper_numbers() -> dict:
    """A deep copy of :data:`PAPER` (the ``paper`` block of ``results.json``)."""
    return json.loads(json.dumps(PAPER))


def _scenario(scenario):
    return scenario if isinstance(scenario, _scenarios.Scenario) else _scenarios.load(scenario)


def _git_commit() -> str | None:
    """``git rev-parse HEAD`` of the source tree (None outside a git checkout)."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
            capture_output=True, text=True, timeout=10, check=False,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return out.stdout.strip() or None


#: Fields of ``SimResult.meta`` copied into the ``meta`` block of a job's metrics.
_JOB_META = (
    "controller formulation tightening eps obstacles max_iter kernels seed scenario "
    "scenario_sha256 T_sim "
    "config "
    "package_versions"
).split()


def simulate_job(
    scenario,
    formulation: Formulation | None = None,
    seed=0,
    T_sim=None,
    progress: bool | None = None,
    backend: str = "clarabel",
    kernels: str = "numpy",
) -> tuple[SimResult, dict]:
    """One closed loop and its metrics, with the configuration in ``metrics["meta"]``.

    Parameters
    ----------
    scenario : Scenario, str or path
        A loaded scenario, a packaged name (``"paper"``) or a TOML path.
    formulation : Formulation or None
        What the controller solves (default :meth:`Formulation.paper`; the baseline is
        :meth:`Formulation.traditional`).
    seed : int
        Noise seed (common random numbers, :ref:`choice-noise`).
    T_sim : float or None
        Duration [s] (default: the scenario's).
    backend : str
        QP backend (:data:`pmpc_edu.mpc.backends.BACKENDS`).
    kernels : {"numpy", "numba"}
        The controller's kernels (:func:`pmpc_edu.compiled.kernel_set`).

    Returns
    -------
    result : SimResult
    metrics : dict
        :func:`pmpc_edu.metrics.summarise` plus ``meta`` (seed, scenario name and hash,
        formulation, package versions, wall time).
    """
    formulation = Formulation.paper() if formulation is None else formulation
    if not isinstance(formulation, Formulation):
        raise ValueError(f"formulation must be a Formulation, got {formulation!r}")
    sc = _scenario(scenario)
    T_sim = None if T_sim is None else check_positive("T_sim", T_sim)
    seed = check_seed("seed", seed)
    ctrl = SQPController(sc, formulation, backend=backend, kernels=kernels)
    t0 = time.perf_counter()
    result = simulate(sc, ctrl, seed=seed, T_sim=T_sim, progress=progress)
    # a run that stopped before its first step has no metrics, only its meta (aborted)
    metrics = summarise(result, sc) if len(result.F) else {}
    meta = {k: result.meta[k] for k in _JOB_META}
    if result.aborted:
        meta["aborted"] = result.aborted
    meta["wall_time_s"] = time.perf_counter() - t0
    metrics["meta"] = meta
    return result, metrics


def _ratios(prob: dict, trad: dict) -> dict:
    def ratio(a, b):
        return a / b if b > 0 else math.nan

    return {
        "x": ratio(trad["iae_x"], prob["iae_x"]),
        "y": ratio(trad["iae_y"], prob["iae_y"]),
        "pooled": ratio(trad["iae_x"] + trad["iae_y"], prob["iae_x"] + prob["iae_y"]),
    }


def _jsonable(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj)}")


def write_json(path, obj, *, outputs: Outputs | None = None) -> Path:
    """Write ``obj`` (dicts, lists, numbers, numpy scalars/arrays) as indented JSON, atomically
    (or as part of the ``outputs`` transaction)."""
    text = json.dumps(obj, indent=1, default=_jsonable)
    if outputs is None:
        path = check_output_file("path", path)
        with Outputs() as out:
            out.path(path).write_text(text)
        return path
    path = Path(path)
    outputs.path(path).write_text(text)
    return path


def check_formats(formats) -> tuple:
    """Figure formats as a tuple; a string is comma-separated. Raises ValueError unless a
    non-empty subset of :data:`FORMATS`."""
    if isinstance(formats, str):
        formats = [f.strip() for f in formats.split(",") if f.strip()]
    formats = tuple(formats)
    bad = [f for f in formats if f not in FORMATS]
    if not formats or bad:
        raise ValueError(
            f"formats must be a non-empty subset of {', '.join(FORMATS)}; got {formats!r}"
        )
    return formats


def _render(key: str, runs: dict, sc, targets: dict) -> str:
    """Draw one paper figure and save it to ``targets`` (format -> file); return ``key``.

    The constrained layout is computed for the first format only and then frozen, so every
    format shows the same layout (and the layout, a third of the drawing time, runs once).
    """
    from .plots.figures import paper_figure

    fig = paper_figure(key, runs, sc)
    for fmt, path in targets.items():
        fig.savefig(path, dpi=150 if fmt == "png" else None, format=fmt)
        fig.set_layout_engine("none")
    return key


def _write_figures(out: Path, runs: dict, sc, formats: tuple, tx: Outputs, pool=None) -> list:
    """Figs. 4-11 in every format, into the transaction ``tx``; with a ``pool`` (one worker)
    the worker takes figures from the end of the list while this process draws from the front
    (a figure the worker has not started is cancelled and drawn here)."""
    from .plots.figures import FIGURES

    targets = {key: {fmt: tx.path(out / f"{key}.{fmt}") for fmt in formats} for key in FIGURES}
    queued = {}
    if pool is not None:
        for key in reversed(list(FIGURES)):
            queued[key] = pool.submit(_render, key, runs, sc, targets[key])
    for key in FIGURES:
        if key not in queued or queued[key].cancel():
            _render(key, runs, sc, targets[key])
    for future in queued.values():
        if not future.cancelled():
            future.result()  # re-raises a failure in the worker
    return [f"{key}.{fmt}" for key in FIGURES for fmt in formats]


def _job(kind: str, sc, progress, job: dict) -> tuple[SimResult, dict]:
    """The closed loop of one of the two controllers (:func:`simulate_job`)."""
    formulation = Formulation.paper() if kind == "probabilistic" else Formulation.traditional()
    return simulate_job(sc, formulation, progress=progress, **job)


def _helper_pool(jobs: int):
    """A one-worker pool of a forked process for the second half of the work, or a null
    context (``jobs`` = 1, or no ``fork`` start method: spawning would re-import everything
    and cost more than it saves)."""
    if jobs < 2 or sys.platform != "linux" or "fork" not in mp.get_all_start_methods():
        return contextlib.nullcontext()
    return ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("fork"))


def reproduce(
    out_dir,
    seed: int = 0,
    fast: bool = False,
    formats=("png", "pdf"),
    progress: bool | None = None,
    scenario="paper",
    backend: str = "clarabel",
    jobs: int = 2,
) -> dict:
    """Run both controllers, save the results, Figs. 4-11, ``results.json`` and ``results.md``.

    Parameters
    ----------
    out_dir : path
        Output directory (created; checked before any run). Every file is written under a
        temporary name and renamed when all succeeded: the call leaves all of its outputs or
        nothing new.
    seed : int
        Noise seed shared by both controllers (common random numbers, :ref:`choice-noise`).
    fast : bool
        Run only :data:`FAST_T_SIM` seconds (a smoke test: the obstacles are not reached and
        the numbers are not comparable with the paper's; ``meta.fast`` says so).
    formats : sequence of {"png", "pdf", "svg"}, or a comma-separated string
    progress : bool or None
        Progress bars (default: when stderr is a terminal).
    scenario : Scenario, str or path
        Default the packaged ``paper`` scenario.
    backend : str
        QP backend of both controllers (:data:`pmpc_edu.mpc.backends.BACKENDS`; default
        Clarabel, the one the published numbers use).
    jobs : int
        Processes (1 or 2): with 2, the traditional loop runs in a forked worker beside the
        probabilistic one and the figures are shared between the two (Linux only; elsewhere
        one process). The results do not depend on it; the solve times are measured in
        whichever process ran the loop.

    Returns
    -------
    dict
        The content of ``results.json``: ``probabilistic``, ``traditional`` (each
        :func:`pmpc_edu.metrics.summarise`), ``paper`` (:data:`PAPER`), ``ratios``
        (traditional / probabilistic IAE: x, y, pooled) and ``meta``.
    """
    formats = check_formats(formats)
    out = check_output_dir("out_dir", out_dir)
    seed = check_seed("seed", seed)
    jobs = check_int("jobs", jobs, 1, 2)
    sc = _scenario(scenario)
    T_sim = FAST_T_SIM if fast else sc.T_sim
    t0 = time.perf_counter()
    runs, blocks = {}, {}
    with _helper_pool(jobs) as pool:
        job = dict(seed=seed, T_sim=T_sim, backend=backend)
        other = None if pool is None else pool.submit(_job, "traditional", sc, False, job)
        runs["probabilistic"], blocks["probabilistic"] = _job("probabilistic", sc, progress, job)
        runs["traditional"], blocks["traditional"] = (
            _job("traditional", sc, progress, job) if other is None else other.result())
        for kind in blocks:
            blocks[kind].pop("meta")
        tx = Outputs()
        with tx:
            for kind in runs:
                runs[kind].save(out / kind, outputs=tx)
            results = _finish(out, runs, blocks, sc, formats, seed, fast, T_sim, t0, tx,
                              backend, pool)
    return results


def _finish(out, runs, blocks, sc, formats, seed, fast, T_sim, t0, tx,
            backend="clarabel", pool=None) -> dict:
    """Figures, ``results.json`` and ``results.md`` into the transaction ``tx``."""
    # the avoidance of each run (a run that stopped at its first step has no path)
    paths = {k: avoidance_summary(r, sc) for k, r in runs.items() if len(r.F) > 1}
    figures = _write_figures(out, runs, sc, formats, tx, pool)
    meta = {
        "seed": seed,
        "scenario": sc.name,
        "scenario_sha256": sc.sha256,
        "package_versions": package_versions(),
        "fast": bool(fast),
        "backend": backend,
        "T_sim": T_sim,
        "git_commit": _git_commit(),
        "config": runs["probabilistic"].meta["config"],
        "controllers": {
            k: {f: r.meta[f] for f in ("tightening", "eps", "obstacles", "max_iter")}
            for k, r in runs.items()
        },
        "figures": figures,
        "note": (
            f"fast mode: {T_sim:g} s only, not comparable with the paper's 70 s"
            if fast
            else f"full run of {T_sim:g} s"
        ),
    }
    meta["wall_time_s"] = time.perf_counter() - t0
    results = {
        **blocks,
        "paper": paper_numbers(),
        "ratios": _ratios(blocks["probabilistic"], blocks["traditional"]),
        "paths": paths,
        "meta": meta,
    }
    write_json(out / "results.json", results, outputs=tx)
    tx.path(out / "results.md").write_text(results_markdown(results))
    return results


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, str):
        return v
    return "nan" if not math.isfinite(v) else f"{v:.{digits}f}"


def _paper(v) -> str:
    """A paper number as the paper prints it (no added digits)."""
    return v if isinstance(v, str) else f"{v:g}"


def _comparison_rows(res: dict) -> list:
    P, R = res["paper"], res["ratios"]
    pp, pt = P["probabilistic"], P["traditional"]
    op, ot = res["probabilistic"], res["traditional"]
    rows = [
        (f"IAE {c} [m s]", pp[f"iae_{c}"], op[f"iae_{c}"], pt[f"iae_{c}"], ot[f"iae_{c}"])
        for c in "xy"
    ]
    rows += [
        (f"steady-state error {c} [m]", "≈ 0", op[f"sse_{c}"], pt[f"sse_{c}"], ot[f"sse_{c}"])
        for c in "xy"
    ]
    rows.append(("offset norm [m]", "≈ 0", op["offset_norm"], pt["offset_norm"], ot["offset_norm"]))
    lines = [
        "| quantity | paper, probabilistic | ours, probabilistic | paper, traditional "
        "| ours, traditional |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {r[0]} | {_paper(r[1])} | {_fmt(r[2])} | {_paper(r[3])} | {_fmt(r[4])} |" for r in rows
    ]
    lines += ["", "| IAE ratio traditional / probabilistic | paper | ours |", "|---|---|---|"]
    lines += [f"| {k} | {_paper(P['ratios'][k])} | {_fmt(R[k], 4)} |" for k in ("x", "y", "pooled")]
    return lines


def _run_rows(res: dict) -> list:
    op, ot = res["probabilistic"], res["traditional"]
    names = sorted(set(op["min_separation"]) | set(ot["min_separation"]))
    rows = [
        (f"min separation to {n} [m]", op["min_separation"].get(n), ot["min_separation"].get(n))
        for n in names
    ]
    rows += [
        ("collisions (samples)", op["collisions"], ot["collisions"]),
        ("max abs thrust [N]", op["max_abs_thrust"], ot["max_abs_thrust"]),
        ("input violations, nominal box", op["violations_nominal"], ot["violations_nominal"]),
        ("input violations, tightened box", op["violations_tightened"], ot["violations_tightened"]),
        ("solve time median [ms]", op["solve_time_ms"]["median"], ot["solve_time_ms"]["median"]),
        ("solve time p90 [ms]", op["solve_time_ms"]["p90"], ot["solve_time_ms"]["p90"]),
        ("SQP iterations, mean", op["sqp_iterations"]["mean"], ot["sqp_iterations"]["mean"]),
        ("fallbacks", op["fallbacks"], ot["fallbacks"]),
    ]
    lines = ["| run | probabilistic | traditional |", "|---|---|---|"]
    for name, a, b in rows:
        cells = [str(v) if isinstance(v, int) else _fmt(v) for v in (a, b)]
        lines.append(f"| {name} | {cells[0]} | {cells[1]} |")
    return lines


def _path_rows(res: dict) -> list:
    """The avoidance table: does the run read like the paper's (no loop, close passes, the
    manoeuvres' timing, the heading between the encounters)?"""
    paths = res.get("paths") or {}
    if not {"probabilistic", "traditional"} <= set(paths):
        return []
    op, ot = paths["probabilistic"], paths["traditional"]
    rows = [
        ("backtrack of x or y after 3 s [m] (loop if > 0.5)", op["backtrack"], ot["backtrack"]),
        ("max course deviation from the path [deg] (loop if > 90)", op["max_course_dev"],
         ot["max_course_dev"]),
    ]
    for name in op["obstacles"]:
        a, b = op["obstacles"][name], ot["obstacles"][name]
        rows += [
            (f"{name}: min separation, every plant sub-step [m]", a["min_sep"], b["min_sep"]),
            (f"{name}: closest approach [s]", a["t_closest"], b["t_closest"]),
            (f"{name}: manoeuvre starts [s] (heading > 5 deg off its offset)",
             a["manoeuvre_start"], b["manoeuvre_start"]),
        ]
    rows += [
        ("heading offset from the path outside the encounters [deg]", op["heading_offset"],
         ot["heading_offset"]),
        ("RMS heading deviation from the path outside the encounters [deg]",
         op["heading_rms_calm"], ot["heading_rms_calm"]),
        ("max heading deviation [deg]", op["max_heading_dev"], ot["max_heading_dev"]),
    ]
    lines = ["", "| avoidance | probabilistic | traditional |", "|---|---|---|"]
    lines += [f"| {n} | {_fmt(a, 2)} | {_fmt(b, 2)} |" for n, a, b in rows]
    return lines


def results_markdown(results: dict) -> str:
    """``results.md``: the paper's numbers beside ours, then the run's other metrics."""
    m = results["meta"]
    head = [
        f"# Reproduction of Cerci & Yalcin (2026), Section 7 — scenario `{m['scenario']}`",
        "",
        f"seed {m['seed']}, T_sim = {m['T_sim']:g} s, scenario sha256 "
        f"`{m['scenario_sha256'][:12]}`, commit `{m.get('git_commit') or 'unknown'}`"
        + (" — **fast mode: not comparable with the paper**" if m["fast"] else ""),
        "",
        "**Read these numbers with care.** The paper's Table 1 (vehicle parameters) is lost, "
        "and so are its equations and its controller settings: every vehicle and controller "
        "value used here (mass, damping, hull size, Q, R, N, F_max, the obstacle gains and "
        "positions, the observer and EKF settings) is a documented placeholder chosen by this "
        "project, not the paper's value — see the scenario's provenance "
        f"(`pmpc-edu scenario show {m['scenario']}`). Only the sampling time, the reference "
        "path, the disturbance (mean -7.5 N, variance 0.1 N^2) and the violation probability "
        "are the paper's. The paper's numbers below are quoted from its Section 7; IAE is "
        'in m s (the paper prints "m").',
        "",
    ]
    tail = ["", f"wall time {m['wall_time_s']:.1f} s", ""]
    return "\n".join(head + _comparison_rows(results) + [""] + _run_rows(results)
                     + _path_rows(results) + tail)
