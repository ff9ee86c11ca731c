"""Obstacle Monte Carlo over vessel and obstacle noise (docs/montecarlo.md, "Obstacles").

    nice -n 10 python benchmarks/obstacle_montecarlo.py --runs 20 --jobs 2 \
        --json docs/montecarlo/obstacles.json --doc docs/montecarlo.md
    python benchmarks/obstacle_montecarlo.py --from-json docs/montecarlo/obstacles.json \
        --doc docs/montecarlo.md           # re-render the table, no simulation
    nice -n 10 python benchmarks/obstacle_montecarlo.py --runs 20 --jobs 2 --forms chance \
        --merge-into docs/montecarlo/obstacles.json --doc docs/montecarlo.md
                                           # re-run a subset, merge it into the saved study

For every encounter variant of the battery (scenario ``encounters``) with the obstacle's
position measured with noise and tracked (``[obstacle_noise]``), every combination (obstacle
form, tightening, eps) runs the same R seeded closed loops (:func:`pmpc_edu.montecarlo.
run_montecarlo`: run i uses ``SeedSequence(seed).spawn(R)[i]`` in every combination). Reported
per combination: the runs with a collision (clearance < 0 at some plant sub-step) and with an
intrusion into the safety disc (clearance < rho), Clopper-Pearson over runs; and for the row
forms the stage-1 obstacle-row statistic of :func:`pmpc_edu.montecarlo.
obstacle_conditional_family` (binding share, the rate conditional on binding against eps,
z-scores, observed against predicted row violations) and the same test at every stage j of the
plan (:func:`pmpc_edu.montecarlo.obstacle_stage_family`: the realised position at step k + j
beyond the stage-j row given that it binds, pooled over j and per j, with a between-runs
interval). ``--forms`` runs a subset of the combinations; ``--merge-into`` puts them in place
of the same combinations of a saved study (the per-run keys both hold must agree: the same
seeded runs), keeping the others.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from pmpc_edu.montecarlo import obstacle_conditional_family, run_montecarlo
from pmpc_edu.mpc.formulation import Formulation
from pmpc_edu.params import ObstacleNoise
from pmpc_edu.scenarios import load
from pmpc_edu.simulate import package_versions

VARIANTS = ("head_on", "crossing_starboard", "stationary")
#: (obstacle form, tightening, eps); the paper's tightening is Cantelli at eps = 0.1.
COMBINATIONS = (("penalty", "cantelli", 0.1), ("halfplane", "cantelli", 0.1),
                ("vo_cone", "cantelli", 0.1), ("chance", "cantelli", 0.1),
                ("chance", "cantelli", 0.2), ("chance", "gaussian", 0.1))
BEGIN, END = "<!-- obstacle-montecarlo:begin -->", "<!-- obstacle-montecarlo:end -->"
#: per-run keys kept in the committed JSON (enough to recompute every statistic)
KEEP = ("run_index", "collisions", "min_clearance", "obstacle_stage1", "obstacle_stages",
        "fallbacks", "iae_x", "iae_y")


def scenario_for(variant: str, position_sd: float):
    """The battery variant with the obstacles measured with noise and tracked."""
    return load("encounters", variant).replace(
        obstacle_noise=ObstacleNoise(position_sd=position_sd))


def select(forms=None, combinations=COMBINATIONS) -> tuple:
    """The combinations whose obstacle form is in ``forms`` (all when None)."""
    if forms is None:
        return tuple(combinations)
    known = {o for o, _, _ in combinations}
    bad = set(forms) - known
    if bad:
        raise ValueError(f"forms must be among {sorted(known)}, got {sorted(bad)}")
    return tuple(c for c in combinations if c[0] in forms)


def _same(a, b, rel: float = 1e-9) -> bool:
    """Equal per-run values: counts, flags and names exactly, floats to ``rel`` (a changed
    summation order moves the last digits, not the runs)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k], rel) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y, rel) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) or isinstance(b, float):
        if isinstance(a, bool) or isinstance(b, bool) or a is None or b is None:
            return a == b
        return math.isclose(a, b, rel_tol=rel, abs_tol=1e-12)
    return a == b


def merge(old: dict, new: dict) -> dict:
    """``old`` with the combinations of ``new`` (same seed, runs, position sd) put in place of
    the matching (variant, form, tightening, eps) entries, the others kept. The per-run keys both
    studies hold must agree (the same seeded runs: counts exactly, floats to 1e-9 relative); a
    mismatch raises ``ValueError``."""
    for key in ("seed", "runs", "position_sd", "T_sim"):
        if old.get(key) != new.get(key):
            raise ValueError(f"cannot merge studies with different {key}: {old.get(key)!r} vs "
                             f"{new.get(key)!r}")
    for name, v in new["variants"].items():
        if name not in old["variants"]:
            old["variants"][name] = v
            continue
        entries = old["variants"][name]["combinations"]
        index = {(c["obstacles"], c["tightening"], c["eps"]): i for i, c in enumerate(entries)}
        for c in v["combinations"]:
            i = index.get((c["obstacles"], c["tightening"], c["eps"]))
            if i is None:
                entries.append(c)
                continue
            if len(entries[i]["per_run"]) != len(c["per_run"]):
                raise ValueError(f"{name} {c['obstacles']} {c['tightening']} {c['eps']}: "
                                 "a different number of completed runs than the saved study")
            for r_old, r_new in zip(entries[i]["per_run"], c["per_run"], strict=True):
                bad = [k for k in r_old if k in r_new and not _same(r_old[k], r_new[k])]
                if bad:
                    raise ValueError(f"{name} {c['obstacles']} {c['tightening']} {c['eps']}: run "
                                     f"{r_old.get('run_index')} differs from the saved study "
                                     f"in {bad}")
            entries[i] = c
    old.setdefault("reruns", []).append(
        {"combinations": sorted({f"{c['obstacles']} {c['tightening']} {c['eps']:g}"
                                 for v in new["variants"].values() for c in v["combinations"]}),
         "variants": list(new["variants"]), "wall_time_s": new["wall_time_s"],
         "package_versions": new["package_versions"]})
    return old


def run_study(variants=VARIANTS, combinations=COMBINATIONS, runs: int = 20, seed: int = 2026,
              position_sd: float = 0.25, jobs: int = 1, T_sim=None) -> dict:
    """Run every (variant, combination); a compact JSON-ready dict."""
    t0 = time.perf_counter()
    out = {"seed": seed, "runs": runs, "position_sd": position_sd, "T_sim": T_sim,
           "variants": {}, "package_versions": package_versions()}
    for variant in variants:
        sc = scenario_for(variant, position_sd)
        combos = [Formulation.paper(obstacles=o, tightening=t, eps=e)
                  for o, t, e in combinations]
        mc = run_montecarlo(sc, combos, runs, seed=seed, jobs=jobs, T_sim=T_sim,
                            progress=False, cluster="pool" if jobs > 1 else None)
        entries = []
        for c in mc["combinations"]:
            entries.append({
                "obstacles": c["obstacles"], "tightening": c["tightening"], "eps": c["eps"],
                "completed": c["completed"], "failures": c["failures"],
                "fallbacks": c["fallbacks"],
                "violation": {"obstacle": {k: v for k, v in c["violation"]["obstacle"].items()
                                           if k not in ("per_run", "rows")}},
                "per_run": [{k: r[k] for k in KEEP if k in r} for r in c["per_run"]],
            })
        out["variants"][variant] = {"scenario_sha256": sc.sha256, "config": sc.to_dict(),
                                    "meta": {k: v for k, v in mc["meta"].items()
                                             if k != "package_versions"},
                                    "combinations": entries}
    out["wall_time_s"] = time.perf_counter() - t0
    return out


def refresh(study: dict) -> dict:
    """Recompute every combination's obstacle statistics from its per-run counts."""
    for v in study["variants"].values():
        rho = {ob["name"]: _value(ob["rho"]) for ob in v["config"]["obstacles"]}
        for c in v["combinations"]:
            c["violation"]["obstacle"].update(obstacle_conditional_family(c["per_run"], rho))
    return study


def _value(x):
    return x["value"] if isinstance(x, dict) else x


def _ci(entry, digits=2) -> str:
    lo, hi = entry["ci95"]
    return "–" if lo is None else f"[{lo:.{digits}f}, {hi:.{digits}f}]"


def table(study: dict) -> str:
    """The markdown table of docs/montecarlo.md."""
    head = ("| encounter | form | tightening, ε | collision runs [95 % CP] | runs inside the "
            "safety disc [95 % CP] | min clearance over runs [m] | stage-1 row binds: share "
            "(n) | stage-1 plan inside the tightened row: share | rate beyond the row given "
            "binding [95 % CI] | z mean, sd (n) | row violations observed / predicted | "
            "beyond-row frequency, all trials |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, v in study["variants"].items():
        for c in v["combinations"]:
            ob = c["violation"]["obstacle"]
            col, intr, mc = ob["collision_runs"], ob["intrusion_runs"], ob["min_clearance"]
            cells = [name, f"`{c['obstacles']}`", f"{c['tightening']}, {c['eps']:g}",
                     f"{col['violations']}/{col['trials']} {_ci(col)}",
                     f"{intr['violations']}/{intr['trials']} {_ci(intr)}",
                     f"{mc['min']:.2f} – {mc['max']:.2f}"]
            if ob.get("binding_share") is not None:
                cd, z, ov = ob["conditional"], ob["zscore"], ob["observed_vs_predicted"]
                rate = "– (no binding trial)" if cd["rate"] is None else (
                    f"{cd['rate']:.3f} {_ci(cd, 3)}" if cd["ci95"][0] is not None else
                    f"{cd['rate']:.3f} (one run: no interval)")
                pos = ob["kind"] == "position"
                cells += [f"{ob['binding_share']:.4f} ({cd['n']})",
                          f"{ob['infeasible_share']:.4f}",
                          rate if pos else "– (velocity row)",
                          f"{z['mean']:+.2f}, {z['sd']:.2f} ({z['n']})" if pos and z["n"] > 1
                          else "–",
                          f"{ov['observed']} / {ov['predicted']:.1f}" if pos else "–",
                          (f"{ob['closed_loop_frequency']['rate']:.4f}" if pos else "–")]
            else:
                cells += ["– (no row)"] * 6
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def stage_table(study: dict) -> str:
    """The markdown table of the stage-j test (:func:`pmpc_edu.montecarlo.
    obstacle_stage_family`) for the combinations that have it."""
    head = ("| encounter | form | tightening, ε | stage rows binding: share | rate beyond the "
            "stage-j row given it binds, pooled over j [95 % between-runs CI] (n) | model rate "
            "Φ(−κ) | observed / predicted (binding trials) | inside the disc (binding trials) | "
            "z mean, sd: binding trials (n) | z mean, sd: all stage trials (n) | per stage j: "
            "violations / binding trials |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, v in study["variants"].items():
        for c in v["combinations"]:
            cs = c["violation"]["obstacle"].get("conditional_stage")
            if not cs:
                continue
            if cs["n"]:
                lo = cs["ci95"][0]
                rate = (f"{cs['rate']:.3f} " + (_ci(cs, 3) if lo is not None else
                                                "(one run: no interval)") + f" ({cs['n']})")
                model = f"{cs['predicted'] / cs['n']:.4f}"
            else:
                rate, model = "– (no binding trial)", "–"
            zb, za = cs["zscore"], cs["zscore_all"]
            per = ", ".join(f"{j}: {e['violations']}/{e['n']}"
                            for j, e in cs["per_stage"].items()) or "–"
            if c["obstacles"] != "chance":
                model = "– (no margin, no ε)"
            lines.append("| " + " | ".join([
                name, f"`{c['obstacles']}`", f"{c['tightening']}, {c['eps']:g}",
                f"{cs['binding_share']:.4f}", rate, model,
                f"{cs['violations']} / {cs['predicted']:.1f}",
                f"{cs['intrusions']}",
                f"{zb['mean']:+.2f}, {zb['sd']:.2f} ({zb['n']})" if zb["n"] > 1 else "–",
                f"{za['mean']:+.2f}, {za['sd']:.2f} ({za['n']})" if za["n"] > 1 else "–",
                per]) + " |")
    return "\n".join(lines)


def section(study: dict, command: str) -> str:
    """The generated block of docs/montecarlo.md (between the markers)."""
    versions = study["package_versions"]
    return "\n".join([
        BEGIN,
        f"Generated by `{command}` from `docs/montecarlo/obstacles.json` (seed "
        f"{study['seed']}, {study['runs']} runs per combination, obstacle position measured "
        f"with sd {study['position_sd']:g} m; pmpc-edu {versions.get('pmpc-edu')}, numpy "
        f"{versions.get('numpy')}, cvxpy {versions.get('cvxpy')}, clarabel "
        f"{versions.get('clarabel')}; wall time {study['wall_time_s']:.0f} s)."
        + "".join(f" Re-run with the same seed and merged: {', '.join(r['combinations'])} "
                  f"({r['wall_time_s']:.0f} s)." for r in study.get("reruns", [])),
        "",
        table(study),
        "",
        "The chance constraint tested as posed at each stage j of the plan "
        "({eq}`eq-obstacle-violation-stage`): trials are (step k, obstacle, stage j) whose "
        "stage-j row binds; the event is the realised position at step k + j beyond that row "
        "about the obstacle's true position at t_{k+j}.",
        "",
        stage_table(study),
        END,
    ])


def write_doc(doc: Path, study: dict, command: str) -> None:
    """Replace the generated block of ``doc`` (append it when absent)."""
    text = doc.read_text() if doc.exists() else ""
    block = section(study, command)
    if BEGIN in text and END in text:
        pre, rest = text.split(BEGIN, 1)
        text = pre + block + rest.split(END, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    doc.write_text(text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--position-sd", type=float, default=0.25)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--forms", default=None,
                    help="comma-separated obstacle forms to run (default: all)")
    ap.add_argument("--json", default=None, help="write the study here")
    ap.add_argument("--merge-into", default=None,
                    help="merge the combinations run into this saved study and write it back")
    ap.add_argument("--from-json", default=None, help="re-render a saved study")
    ap.add_argument("--doc", default=None, help="markdown file whose generated block to replace")
    a = ap.parse_args(argv)
    if a.from_json:
        study = refresh(json.loads(Path(a.from_json).read_text()))
        if a.json:  # the refreshed statistics (e.g. after a change of the families)
            Path(a.json).write_text(json.dumps(study, separators=(",", ":")) + "\n")
    else:
        combos = select(None if a.forms is None else tuple(a.forms.split(",")))
        study = run_study(tuple(a.variants.split(",")), combos, runs=a.runs, seed=a.seed,
                          position_sd=a.position_sd, jobs=a.jobs)
        if a.json:  # the runs themselves first (a failed merge keeps them)
            Path(a.json).write_text(json.dumps(study, separators=(",", ":")) + "\n")
        if a.merge_into:
            study = refresh(merge(json.loads(Path(a.merge_into).read_text()), study))
            Path(a.merge_into).write_text(json.dumps(study, separators=(",", ":")) + "\n")
    command = (f"python benchmarks/obstacle_montecarlo.py --runs {study['runs']} --seed "
               f"{study['seed']} --position-sd {study['position_sd']:g}")
    print(table(study))
    print(stage_table(study))
    if a.doc:
        write_doc(Path(a.doc), study, command)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
