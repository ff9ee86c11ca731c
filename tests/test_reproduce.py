"""Tests of pmpc_edu.reproduce and the ``pmpc-edu simulate`` / ``reproduce`` commands, and the
golden closed-loop regression.

Golden files (``tests/data/golden/``) are regenerated only on request::

    PMPC_REGENERATE_GOLDEN=1 pytest tests/test_reproduce.py -k golden

They are compared at rtol = 1e-6 (plus atol = 1e-6 times the array's scale for entries near
zero): the SQP subproblems are solved by Clarabel to ~1e-8, so a faithful re-implementation
(e.g. a fast path) stays well inside, while a change of behaviour (model, cost, constraint,
estimator, noise stream) shows up (SPEC D15).
"""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from pmpc_edu import cli, scenarios
from pmpc_edu import reproduce as rep
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.mpc import Formulation
from pmpc_edu.simulate import SimResult, simulate

DATA = Path(__file__).parent / "data"
SHORT = DATA / "scenarios" / "short.toml"
GOLDEN = DATA / "golden" / "short_3s_seed0.npz"
GOLDEN_FIELDS = ("x", "F", "x_hat", "d_hat", "margins_u")
CONTROLLER_KEYS = {
    "iae_x": float,
    "iae_y": float,
    "sse_x": float,
    "sse_y": float,
    "offset_norm": float,
    "min_separation": dict,
    "collisions": int,
    "violations_nominal": int,
    "violations_tightened": int,
    "max_abs_thrust": float,
    "solve_time_ms": dict,
    "sqp_iterations": dict,
    "fallbacks": int,
}
FIGS = [f"fig{k:02d}" for k in range(4, 12)]


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    return out, rep.reproduce(out, seed=0, fast=True, progress=False)


def test_reproduce_writes_every_file(fast_run):
    out, _ = fast_run
    for key in FIGS:
        for fmt in ("png", "pdf"):
            path = out / f"{key}.{fmt}"
            assert path.is_file() and path.stat().st_size > 1000, path
        assert (out / f"{key}.png").read_bytes()[:4] == b"\x89PNG"
        assert (out / f"{key}.pdf").read_bytes()[:5] == b"%PDF-"
    for name in ("probabilistic", "traditional"):
        assert (out / f"{name}.npz").is_file() and (out / f"{name}.json").is_file()
    assert (out / "results.json").is_file() and (out / "results.md").is_file()


def test_results_json_layout(fast_run):
    out, returned = fast_run
    res = json.loads((out / "results.json").read_text())
    assert set(res) == {"probabilistic", "traditional", "paper", "ratios", "paths", "meta"}
    assert res["ratios"] == pytest.approx(returned["ratios"])
    for kind in ("probabilistic", "traditional"):  # the avoidance block of every run
        assert {"backtrack", "max_course_dev", "obstacles", "heading_rms_calm"} <= set(
            res["paths"][kind])
    for kind in ("probabilistic", "traditional"):
        block = res[kind]
        for key, typ in CONTROLLER_KEYS.items():
            assert isinstance(block[key], typ), (kind, key)
        assert set(block["min_separation"]) == {"moving", "stationary"}
        assert set(block["solve_time_ms"]) >= {"median", "p90", "max"}
        assert set(block["sqp_iterations"]) == {"mean", "max"}
    meta = res["meta"]
    for key in (
        "seed",
        "scenario",
        "scenario_sha256",
        "package_versions",
        "wall_time_s",
        "fast",
        "T_sim",
        "git_commit",
    ):
        assert key in meta, key
    assert meta["fast"] is True and meta["T_sim"] == rep.FAST_T_SIM and meta["seed"] == 0
    assert meta["scenario"] == "paper"
    assert meta["scenario_sha256"] == scenarios.load("paper").sha256
    assert meta["wall_time_s"] > 0 and "numpy" in meta["package_versions"]
    assert "fast" in meta["note"]


def test_ratios_and_metrics_recomputed_from_the_saved_runs(fast_run):
    """The saved SimResults are the runs the numbers come from, with common random numbers."""
    out, res = fast_run
    runs = {k: SimResult.load(out / k) for k in ("probabilistic", "traditional")}
    p, t = runs["probabilistic"], runs["traditional"]
    np.testing.assert_array_equal(p.d, t.d)
    np.testing.assert_allclose(p.y - p.x, t.y - t.x, atol=1e-12)
    assert p.t[-1] == pytest.approx(rep.FAST_T_SIM)
    iae = {k: 0.1 * np.abs(r.x[:-1, :2] - r.ref[:-1, :2]).sum(axis=0) for k, r in runs.items()}
    for kind in runs:
        assert res[kind]["iae_x"] == pytest.approx(iae[kind][0])
        assert res[kind]["iae_y"] == pytest.approx(iae[kind][1])
    r = res["ratios"]
    assert r["x"] == pytest.approx(iae["traditional"][0] / iae["probabilistic"][0])
    assert r["y"] == pytest.approx(iae["traditional"][1] / iae["probabilistic"][1])
    assert r["pooled"] == pytest.approx(iae["traditional"].sum() / iae["probabilistic"].sum())
    assert res["probabilistic"]["violations_tightened"] == 0  # SPEC D14 correctness check


def test_paper_block_holds_the_papers_numbers(fast_run):
    P = fast_run[1]["paper"]
    assert P["probabilistic"] == {"iae_x": 124.115, "iae_y": 105.418}
    assert P["traditional"] == {
        "iae_x": 248.284,
        "iae_y": 149.93,
        "sse_x": 2.0,
        "sse_y": 1.25,
        "offset_norm": 2.36,
    }
    assert P["ratios"] == {"x": 2.0004, "y": 1.4222, "pooled": 1.73}
    # the quoted ratios follow from the quoted IAEs
    assert 248.284 / 124.115 == pytest.approx(P["ratios"]["x"], abs=1e-4)
    assert 149.93 / 105.418 == pytest.approx(P["ratios"]["y"], abs=1e-4)
    assert (248.284 + 149.93) / (124.115 + 105.418) == pytest.approx(1.73, abs=5e-3)
    assert np.hypot(2.0, 1.25) == pytest.approx(2.36, abs=5e-3)


def test_results_md_shows_the_papers_numbers_beside_ours(fast_run):
    out, res = fast_run
    md = (out / "results.md").read_text()
    for number in (
        "124.115",
        "105.418",
        "248.284",
        "149.93",
        "2.0004",
        "1.4222",
        "1.73",
        "2.36",
        "1.25",
    ):
        assert number in md, number
    assert f"{res['probabilistic']['iae_x']:.3f}" in md
    assert f"{res['ratios']['pooled']:.4f}" in md
    assert "Table 1" in md and "placeholder" in md and "provenance" in md
    assert "fast mode" in md
    for row in (
        "min separation to moving",
        "collisions",
        "max abs thrust",
        "violations",
        "solve time median",
        "solve time p90",
        "wall time",
    ):
        assert row in md, row


def test_bad_formats_are_rejected(tmp_path):
    with pytest.raises(ValueError, match="formats"):
        rep.reproduce(tmp_path, fast=True, formats=("png", "jpg"))
    assert not list(tmp_path.iterdir())  # rejected before any work


def test_simulate_job_records_the_configuration():
    form = Formulation.paper(tightening="gaussian", eps=0.2, obstacles="halfplane")
    result, m = rep.simulate_job(SHORT, form, 4, T_sim=0.3)
    assert result.F.shape == (3, 4)
    meta = m["meta"]
    assert (meta["controller"], meta["tightening"], meta["eps"], meta["obstacles"]) == (
        "probabilistic",
        "gaussian",
        0.2,
        "halfplane",
    )
    assert meta["seed"] == 4 and meta["scenario"] == "short" and meta["T_sim"] == 0.3
    assert Formulation.from_dict(meta["formulation"]) == form
    with pytest.raises(ValueError, match="formulation"):
        rep.simulate_job(SHORT, "robust")
    with pytest.raises(ValueError, match="controller"):
        Formulation.from_options("robust")
    with pytest.raises(ValueError, match="eps"):
        Formulation.paper(eps=1.0)


def test_one_process_gives_the_same_results_and_figures(fast_run, tmp_path):
    """``jobs=2`` (the default: the traditional loop and half the figures in a forked worker)
    and ``jobs=1`` (all in this process) write the same runs, numbers and PNG pixels."""
    from PIL import Image

    out2, res2 = fast_run
    res1 = rep.reproduce(tmp_path, seed=0, fast=True, progress=False, formats="png", jobs=1)
    for kind in ("probabilistic", "traditional"):
        a, b = SimResult.load(out2 / kind), SimResult.load(tmp_path / kind)
        for name in ("x", "y", "x_hat", "F", "d", "margins_u"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        for key in ("iae_x", "iae_y", "max_abs_thrust", "violations_nominal"):
            assert res1[kind][key] == res2[kind][key], (kind, key)
    assert res1["ratios"] == res2["ratios"] and res1["paths"] == res2["paths"]
    for key in FIGS:
        a = np.asarray(Image.open(out2 / f"{key}.png"))
        b = np.asarray(Image.open(tmp_path / f"{key}.png"))
        assert a.shape == b.shape and np.array_equal(a, b), key
    with pytest.raises(ValueError, match="jobs must be an integer in \\[1, 2\\]"):
        rep.reproduce(tmp_path / "x", fast=True, jobs=3)


# ----------------------------------------------------------------------------- CLI
def test_cli_reproduce_fast_returns_0(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(rep, "FAST_T_SIM", 0.5)  # keep the test short; same code path
    out = tmp_path / "rep"
    code = cli.main(["reproduce", "--out", str(out), "--fast", "--formats", "png", "--no-progress"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "124.115" in printed and "wall time" in printed
    assert sorted(p.name for p in out.glob("fig*")) == [f"{k}.png" for k in FIGS]
    assert json.loads((out / "results.json").read_text())["meta"]["T_sim"] == 0.5


def test_cli_simulate_writes_the_json_layout(tmp_path, capsys):
    path = tmp_path / "m.json"
    code = cli.main(
        [
            "simulate",
            "--scenario",
            str(SHORT),
            "--controller",
            "probabilistic",
            "--tightening",
            "vp",
            "--eps",
            "0.2",
            "--obstacles",
            "penalty",
            "--seed",
            "5",
            "--T-sim",
            "0.5",
            "--json",
            str(path),
            "--save",
            str(tmp_path / "run"),
            "--no-progress",
        ]
    )
    assert code == 0
    m = json.loads(path.read_text())
    for key, typ in CONTROLLER_KEYS.items():
        assert isinstance(m[key], typ), key
    meta = m["meta"]
    assert meta["seed"] == 5 and meta["scenario"] == "short"
    assert meta["scenario_sha256"] == scenarios.load(SHORT).sha256
    assert (meta["tightening"], meta["eps"], meta["obstacles"]) == ("vp", 0.2, "penalty")
    assert meta["config"]["mpc"]["N"] == 10 and meta["wall_time_s"] > 0
    assert "numpy" in meta["package_versions"]
    saved = SimResult.load(tmp_path / "run")
    assert saved.F.shape == (5, 4) and saved.meta["tightening"] == "vp"
    assert m["iae_x"] == pytest.approx(0.1 * np.abs(saved.x[:-1, 0] - saved.ref[:-1, 0]).sum())


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--eps", "1.5"], "--eps"),
        (["--eps", "0"], "--eps"),
        (["--tightening", "chebyshev"], "--tightening"),
        (["--scenario", "nowhere"], "unknown scenario"),
        (["--T-sim", "-1"], "--T-sim"),
    ],
)
def test_cli_simulate_bad_arguments_return_2(tmp_path, capsys, argv, needle):
    path = tmp_path / "m.json"
    assert cli.main(["simulate", "--json", str(path), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pmpc-edu: error:") and needle in err
    assert len(err.strip().splitlines()) == 1
    assert not path.exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate"],
        ["simulate", "--json", "x", "--controller", "mpc"],
        ["reproduce"],
        ["simulate", "--json", "x", "--eps", "abc"],
    ],
)
def test_cli_bad_usage_returns_2(argv, capsys):
    assert cli.main(argv) == 2
    assert "usage" in capsys.readouterr().err


def test_cli_reproduce_bad_formats_return_2(tmp_path, capsys):
    assert cli.main(["reproduce", "--out", str(tmp_path), "--formats", "png,gif"]) == 2
    assert "formats" in capsys.readouterr().err


# ----------------------------------------------------------------------------- golden
def _golden_runs(fast=True):
    sc = scenarios.load(SHORT)
    return {
        m: simulate(sc, ProbabilisticNMPC(sc, mode=m, fast=fast), seed=0, T_sim=3.0,
                    progress=False)
        for m in ("probabilistic", "traditional")
    }


@pytest.mark.parametrize("fast", [True, False])
def test_golden_closed_loop(fast):
    """Both solve paths (the persistent-Clarabel fast path and cvxpy's problem.solve) hold to
    the same golden file (SPEC D15)."""
    runs = _golden_runs(fast)
    arrays = {f"{m}.{f}": getattr(r, f) for m, r in runs.items() for f in GOLDEN_FIELDS}
    if os.environ.get("PMPC_REGENERATE_GOLDEN") == "1" and fast:
        GOLDEN.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(GOLDEN, **arrays)
        pytest.skip(f"regenerated {GOLDEN.name}")
    assert GOLDEN.is_file(), "missing golden file: run with PMPC_REGENERATE_GOLDEN=1"
    with np.load(GOLDEN) as gold:
        assert set(gold.files) == set(arrays)
        for key, want in gold.items():
            scale = max(1.0, float(np.abs(want).max()))
            np.testing.assert_allclose(arrays[key], want, rtol=1e-6, atol=1e-6 * scale, err_msg=key)
    # the golden run must itself be a meaningful one: 30 steps, solved, no fallbacks
    for r in runs.values():
        assert r.F.shape == (30, 4) and not r.fallback.any()


def test_cli_has_the_simulate_and_reproduce_commands():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert {"scenario", "simulate", "reproduce"} <= set(sub.choices)
    assert len(cli._COMMANDS) == len(sub.choices)
