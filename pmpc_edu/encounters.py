r"""The encounter battery, the path metrics of an avoidance and the obstacle Monte Carlo.

The battery is the packaged scenario ``encounters`` (one vessel setting, one obstacle set per
variant: head-on, overtaking, overtaken, crossing from starboard and from port, two obstacles
at once, a stationary obstacle on the path; obstacle speeds from 0 to the vessel's cruise
speed). :func:`run_battery` runs every obstacle form on every variant and seed and
:func:`battery_markdown` writes the table of ``docs/encounters.md``
(``python -m pmpc_edu.encounters --out docs/encounters.md --json docs/encounters.json``, about
10 min on two cores; ``--from-json docs/encounters.json`` re-renders the table without running).

Path metrics (:func:`pmpc_edu.metrics.path_metrics`), one definition for the battery, the
reproduction and the tests:

* ``min_sep`` — the smallest clearance :math:`\|p - p_o\| - (r_A + r_o)` over every plant
  sub-step (the RK4 sub-steps of the plant are re-simulated from the recorded states, thrusts
  and disturbances), per obstacle; negative is a collision;
* ``path_excess`` — length of the sampled path minus the straight reference's [m];
* ``max_heading_dev`` — the largest :math:`|\psi - \psi_{path}|` [deg];
* ``backtrack`` — after ``t_skip`` (3 s), the largest drop of x or of y below its running
  maximum [m] (a loop shows as a backtrack);
* ``max_course_dev`` — the largest angle between the course over ground and the path
  direction where the speed exceeds 0.1 m/s [deg];
* ``final_error`` — distance of the final position from the reference's end [m].
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from .metrics import clopper_pearson, path_metrics, substep_separation
from .mpc.formulation import Formulation
from .mpc.sqp import SQPController
from .scenarios import load, variants
from .simulate import simulate

__all__ = [
    "BATTERY",
    "BATTERY_FORMS",
    "EXPECTED_FAILURES",
    "run_encounter",
    "run_battery",
    "battery_markdown",
    "obstacle_monte_carlo",
    "main",
]

#: The battery's scenario file (variants listed by :func:`pmpc_edu.scenarios.variants`).
BATTERY = "encounters"
#: Obstacle forms the battery tests for safety (``vo_point`` is the documented failure).
BATTERY_FORMS = ("penalty", "halfplane", "chance", "vo_cone")
#: (form, variant) pairs that are known to fail a battery criterion, with the reason; the
#: tests mark them as expected failures (strict) and the table says so.
EXPECTED_FAILURES: dict = {}


def run_encounter(variant: str, form: str, seed: int = 0, *, T_sim=None, scenario=None,
                  formulation: Formulation | None = None):
    """One closed loop of the probabilistic controller with obstacle form ``form`` on a
    battery variant; returns (SimResult, path metrics)."""
    sc = scenario if scenario is not None else load(BATTERY, variant)
    f = formulation if formulation is not None else Formulation.paper(obstacles=form)
    res = simulate(sc, SQPController(sc, f), seed=seed, T_sim=T_sim, progress=False)
    out = path_metrics(res, sc)
    out["fallbacks"] = int(np.sum(res.fallback))
    return res, out


def run_battery(forms=BATTERY_FORMS + ("vo_point",), seeds=(0, 1), names=None,
                T_sim=None) -> list:
    """Every (variant, form, seed) of the battery; a list of row dicts."""
    names = variants(BATTERY) if names is None else list(names)
    rows = []
    for name in names:
        for form in forms:
            for seed in seeds:
                _, m = run_encounter(name, form, seed, T_sim=T_sim)
                rows.append({"variant": name, "form": form, "seed": seed, **m})
    return rows


def _verdict(row_group) -> str:
    """``ok``, or the battery criteria that failed on some seed."""
    collide = any(r["min_sep"] <= 0 for r in row_group)
    off = any(r["final_error"] > 0.1 for r in row_group)
    parts = (["COLLISION"] if collide else []) + (["off target"] if off else [])
    return ", ".join(parts) if parts else "ok"


def _sep_range(rows, *forms) -> str:
    """`` (min sep lo–hi m)`` over the rows of the given forms, else ``""``."""
    seps = [r["min_sep"] for r in rows if r["form"] in forms]
    return f" (min sep {min(seps):.2f}–{max(seps):.2f} m)" if seps else ""


def _least_turning(rows) -> str:
    """Which safety-tested form has the smallest max heading deviation, per encounter."""
    wins: dict = {}
    names = list(dict.fromkeys(r["variant"] for r in rows))
    for name in names:
        g = [r for r in rows if r["variant"] == name and r["form"] in BATTERY_FORMS]
        if g:
            best = min(g, key=lambda r: r["max_heading_dev"])["form"]
            wins.setdefault(best, []).append(name)
    parts = [f"`{f}` in {len(v)} of {len(names)} ({', '.join(v)})" for f, v in
             sorted(wins.items(), key=lambda kv: -len(kv[1]))]
    return "The smallest max heading deviation: " + "; ".join(parts) + "."


def _closest(rows, form: str) -> str:
    """``": closest in <variant> (<sep> m)"`` for a form's rows, else ``""``."""
    g = [r for r in rows if r["form"] == form]
    if not g:
        return ""
    r = min(g, key=lambda r: r["min_sep"])
    return f": closest in {r['variant']} ({r['min_sep']:.2f} m)"


def battery_markdown(rows, command: str = "python -m pmpc_edu.encounters") -> str:
    """The table of docs/encounters.md: per variant and form, over the seeds, the minimum of
    the min separation and the ranges of path-length excess, max heading deviation and final
    error, and a verdict (collision, off target, loop)."""
    seeds = sorted({r["seed"] for r in rows})
    lines = [
        "# Encounter battery",
        "",
        f"Generated by `{command}` (seeds {', '.join(map(str, seeds))}; the probabilistic "
        "controller of the paper with each obstacle form; scenario `encounters`, see "
        "`pmpc-edu scenario show encounters`). Every number is measured; nothing here is the "
        "paper's.",
        "",
        "* **min sep** — the smallest clearance beyond the hulls over every plant sub-step and "
        "seed [m] (negative: collision; the safety margin rho is 1 m);",
        "* **path excess** — sampled path length minus the straight reference's [m];",
        "* **max heading dev** — largest |heading - 45 deg| [deg];",
        "* **backtrack** — after 3 s, the largest drop of x or y below its running maximum "
        "[m] (a loop, or a vessel that yields by backing away);",
        "* **final error** — distance from the target at the end [m] (criterion 0.1 m);",
        "* **verdict** — `ok` (no collision on any seed and within 0.1 m of the target), or "
        "what failed.",
        "",
        "| encounter | form | min sep [m] | path excess [m] | max heading dev [deg] "
        "| backtrack [m] | final error [m] | verdict |",
        "|---|---|---|---|---|---|---|---|",
    ]
    order = list(dict.fromkeys(r["variant"] for r in rows))
    forms = list(dict.fromkeys(r["form"] for r in rows))
    tested = [(n, f) for n in order for f in forms if f in BATTERY_FORMS]
    failed = [(n, f) for n, f in tested
              if _verdict([r for r in rows if r["variant"] == n and r["form"] == f]) != "ok"]
    summary = (
        f"**Result:** all {len(tested)} (encounter, form) pairs of the safety-tested forms "
        f"({', '.join(f'`{f}`' for f in BATTERY_FORMS)}) pass on every seed: no contact at any "
        "plant sub-step and the target reached within 0.1 m."
        if not failed else
        "**Result:** failures (the tests mark each as an expected, documented failure): "
        + "; ".join(f"`{f}` in {n}: {EXPECTED_FAILURES.get((f, n), 'not yet documented')}"
                    for n, f in failed) + "."
    )
    lines[4:4] = [
        summary,
        "",
        "How to read it. `penalty` (the per-stage hinge, the default) is soft: its gain sets "
        "how closely it passes" + _sep_range(rows, "penalty") + "; `halfplane`, `chance` and "
        "`vo_cone` are hard constraints at rho" + _sep_range(rows, "halfplane", "chance",
                                                             "vo_cone")
        + ". " + _least_turning(rows) + " "
        "`vo_point`, the single avoided point, is shown for comparison only"
        + _closest(rows, "vo_point")
        + "; at the paper scenario's dead-centre crossing it loops (docs/calibration.md). A "
        "large backtrack with a small final error is a vessel that backs away to let a faster "
        "obstacle pass, then returns.",
        "",
        "Settings: the paper scenario's vessel, weights and gains (K = 1000 moving, 20000 "
        "stationary, rho = 1 m), VO time horizon tau = 5 s (`mpc.vo_horizon`). `vo_cone` "
        "chooses its side once per encounter with the `ray` rule — the edge on the side the "
        "relative velocity already lies on when the encounter is armed, a dead-centre tie going "
        "to starboard — and keeps it until the closest approach is passed; "
        "`Formulation(vo_side=\"starboard\")` (`--vo-side starboard`) always passes the "
        "obstacle to port, COLREGs-like.",
        "",
    ]
    for name in order:
        for form in forms:
            g = [r for r in rows if r["variant"] == name and r["form"] == form]
            if not g:
                continue

            def rng(key, g=g):
                lo, hi = (f"{f(r[key] for r in g):.2f}" for f in (min, max))
                return lo if lo == hi else f"{lo}–{hi}"

            verdict = _verdict(g)
            known = EXPECTED_FAILURES.get((form, name))
            if known:
                verdict += f" (expected: {known})"
            lines.append(f"| {name} | `{form}` | {min(r['min_sep'] for r in g):.2f} | "
                         f"{rng('path_excess')} | {rng('max_heading_dev')} | "
                         f"{rng('backtrack')} | {rng('final_error')} | {verdict} |")
    return "\n".join(lines) + "\n"


def obstacle_monte_carlo(variant: str = "crossing_starboard", forms=BATTERY_FORMS,
                         runs: int = 10, position_sd: float = 0.25, seed: int = 2026,
                         T_sim=None) -> list:
    """Collision rate per formulation over vessel and obstacle noise, with its interval.

    Each run draws the vessel's disturbance and measurement noise and the obstacle's position
    measurements from child i of ``SeedSequence(seed)``; the obstacle is tracked
    (``[obstacle_noise]`` with ``position_sd``). A run counts as a collision when the
    clearance drops below 0 at some plant sub-step, and as an intrusion when it drops below
    rho (the safety disc the ``chance`` form bounds with probability eps at each stage; the
    per-run rate is not the per-stage probability and is not compared with eps).

    Returns one dict per form: ``collisions``, ``intrusions``, ``runs``, Clopper-Pearson 95 %
    intervals ``collision_ci``, ``intrusion_ci`` and the min separations.
    """
    from .params import ObstacleNoise

    base = load(BATTERY, variant)
    sc = base.replace(obstacle_noise=ObstacleNoise(position_sd=position_sd))
    children = np.random.SeedSequence(seed).spawn(runs)
    out = []
    for form in forms:
        seps = []
        for ss in children:
            ctrl = SQPController(sc, Formulation.paper(obstacles=form))
            res = simulate(sc, ctrl, seed=ss, T_sim=T_sim, progress=False)
            sep = substep_separation(res, sc)
            seps.append({ob.name: float(np.min(sep[ob.name])) for ob in sc.obstacles})
        rho = {ob.name: ob.rho for ob in sc.obstacles}
        col = sum(any(v < 0 for v in s.values()) for s in seps)
        intr = sum(any(v < rho[k] for k, v in s.items()) for s in seps)
        out.append({"form": form, "variant": variant, "runs": runs, "position_sd": position_sd,
                    "collisions": col, "collision_ci": clopper_pearson(col, runs),
                    "intrusions": intr, "intrusion_ci": clopper_pearson(intr, runs),
                    "min_sep": [min(s.values()) for s in seps]})
    return out


def monte_carlo_markdown(rows) -> str:
    """The Monte Carlo table appended to docs/encounters.md."""
    r0 = rows[0]
    lines = [
        "",
        "## Uncertain, tracked obstacle: collision rate over noise",
        "",
        f"Variant `{r0['variant']}`, {r0['runs']} runs per form (children of "
        "`SeedSequence(2026)`): vessel disturbance and measurement noise, and the obstacle's "
        f"position measured with sd {r0['position_sd']:g} m and tracked by the "
        "constant-velocity Kalman filter. Collision: clearance < 0 at some plant sub-step; "
        "intrusion: clearance < rho (the safety disc). Intervals: Clopper-Pearson 95 % over "
        "runs.",
        "",
        "| form | collisions / runs [95 % CI] | intrusions into the safety disc / runs [95 % CI] "
        "| min sep, min–max over runs [m] |",
        "|---|---|---|---|",
    ]
    lines[5:5] = [
        "How to read it: `chance` adds the tracked obstacle's predicted position covariance to "
        "the vessel's (kappa sqrt(n'(Sigma_vessel + Sigma_obstacle) n)); `halfplane` and "
        "`vo_cone` aim at the disc's edge itself, so the measurement noise can put them inside "
        "it; the soft `penalty` passes inside the disc by design. A run is one trial (the "
        "per-run rate is not the per-stage probability eps bounds and is not compared with "
        "it). Three encounters, more runs and the stage-1 obstacle-row statistic that is set "
        "against eps: docs/montecarlo.md, \"Obstacles\".",
        "",
    ]
    for r in rows:
        c, i = r["collision_ci"], r["intrusion_ci"]
        lines.append(f"| `{r['form']}` | {r['collisions']}/{r['runs']} [{c[0]:.2f}, {c[1]:.2f}]"
                     f" | {r['intrusions']}/{r['runs']} [{i[0]:.2f}, {i[1]:.2f}] | "
                     f"{min(r['min_sep']):.2f}–{max(r['min_sep']):.2f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    """``python -m pmpc_edu.encounters --out docs/encounters.md [--seeds 0,1] [--mc-runs 10]``."""
    p = argparse.ArgumentParser(prog="python -m pmpc_edu.encounters",
                                description="Run the encounter battery and write its table.")
    p.add_argument("--out", default="docs/encounters.md")
    p.add_argument("--seeds", default="0,1")
    p.add_argument("--mc-runs", type=int, default=10)
    p.add_argument("--json", default=None, help="also write the raw rows to this JSON file")
    p.add_argument("--from-json", default=None, help="re-render the rows of a --json file")
    a = p.parse_args(argv)
    seeds = tuple(int(s) for s in a.seeds.split(","))
    t0 = time.perf_counter()
    command = f"python -m pmpc_edu.encounters --seeds {a.seeds} --mc-runs {a.mc_runs}"
    if a.from_json:  # re-render a saved run (no simulation)
        saved = json.loads(Path(a.from_json).read_text())
        rows, mc = saved["battery"], saved.get("monte_carlo")
        command = saved.get("command", command)
    else:
        rows = run_battery(seeds=seeds)
        mc = obstacle_monte_carlo(runs=a.mc_runs) if a.mc_runs > 0 else None
        if a.json:
            Path(a.json).write_text(json.dumps({"command": command, "battery": rows,
                                                "monte_carlo": mc}, indent=1))
    text = battery_markdown(rows, command=command)
    if mc:
        text += monte_carlo_markdown(mc)
    if not a.from_json:
        text += f"\nwall time {time.perf_counter() - t0:.0f} s\n"
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

