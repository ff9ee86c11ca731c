"""A table of malformed inputs (CLI, TOML, API, saved files).

For every entry: a non-zero exit code (CLI) or a ValueError (everything else), the offending
argument or key named in the message, no traceback, no work started and no new file in the
working folder (every case runs in its own empty temporary folder).
"""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pmpc_edu import bench, cli, mcrunner, reproduce, scenarios
from pmpc_edu import montecarlo as mc
from pmpc_edu import simulate as sim
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.mpc import Formulation
from pmpc_edu.params import MPCConfig
from pmpc_edu.simulate import SimResult
from pmpc_edu.validation import check_int

DATA = Path(__file__).parent / "data" / "scenarios"
SHORT = str(DATA / "short.toml")
SHORT_TEXT = Path(SHORT).read_text()

# ---------------------------------------------------------------- setups (run before snapshot)


def _afile(tmp):
    (tmp / "afile").write_text("not a folder")


def _npz_dir(tmp):
    (tmp / "sub.npz").mkdir()


def _stream(seed):
    def make(tmp):
        sc = scenarios.load(SHORT)
        head = mcrunner.study_header(sc, seed, sc.T_sim, False)
        (tmp / "m.runs.jsonl").write_text(json.dumps(head) + "\n")
    return make


def _tiny_result(n=3) -> SimResult:
    rng = np.random.default_rng(0)
    return SimResult(
        t=0.1 * np.arange(n + 1), x=rng.normal(size=(n + 1, 6)), y=rng.normal(size=(n + 1, 6)),
        x_hat=rng.normal(size=(n, 6)), P_hat_diag=np.ones((n, 6)), d_hat=np.zeros((n, 4)),
        d=np.zeros((n, 4)), F=np.zeros((n, 4)), ref=np.zeros((n + 1, 6)),
        margins_u=np.zeros((n, 4)), margins_x=np.zeros((n, 0)), solve_time=np.ones(n),
        wall_time=np.ones(n), iterations=np.ones(n, int), fallback=np.zeros(n, bool),
        status=["converged"] * n, meta={"controller": "probabilistic"})


def _saved(change=None, text=None, json_text=None, drop=None):
    """A saved result ``r.npz``/``r.json`` with one array changed, a key dropped, or a file's
    content replaced."""
    def make(tmp):
        res = _tiny_result()
        res.save(tmp / "r")
        if change or drop:
            with np.load(tmp / "r.npz") as data:
                arrays = {k: data[k] for k in data.files if k != drop}
            arrays.update(change or {})
            with open(tmp / "r.npz", "wb") as fh:
                np.savez(fh, **arrays)
        if text is not None:
            raw = (tmp / "r.npz").read_bytes()
            (tmp / "r.npz").write_bytes(raw[: len(raw) // 2] if text == "truncate" else text)
        if json_text is not None:
            if json_text == "delete":
                (tmp / "r.json").unlink()
            else:
                (tmp / "r.json").write_text(json_text)
    return make


def _toml(pattern, replacement):
    """A copy of the short fixture with one line changed (``pattern`` a regex)."""
    text, n = re.subn(pattern, replacement, SHORT_TEXT, count=1, flags=re.M)
    assert n == 1, pattern
    return text


# ---------------------------------------------------------------- the table
S = ["--scenario", SHORT]
SIM = ["simulate", *S, "--json", "o.json"]
MC = ["montecarlo", *S, "--runs", "2", "--tightening", "cantelli", "--json", "m.json"]

CLI_CASES = [
    # (id, argv, name in message, setup)
    ("sim-seed-negative", [*SIM, "--seed", "-1"], "--seed", None),
    ("sim-seed-float", [*SIM, "--seed", "1.5"], "--seed", None),
    ("sim-seed-text", [*SIM, "--seed", "abc"], "--seed", None),
    ("sim-tsim-negative", [*SIM, "--T-sim", "-1"], "--T-sim", None),
    ("sim-tsim-huge", [*SIM, "--T-sim", "1e12"], "--T-sim", None),
    ("sim-tsim-nan", [*SIM, "--T-sim", "nan"], "--T-sim", None),
    ("sim-tsim-not-multiple", [*SIM, "--T-sim", "0.55"], "--T-sim", None),
    ("sim-eps-zero", [*SIM, "--eps", "0"], "--eps", None),
    ("sim-eps-above-one", [*SIM, "--eps", "1.5"], "--eps", None),
    ("sim-tightening", [*SIM, "--tightening", "foo"], "--tightening", None),
    ("sim-obstacles", [*SIM, "--obstacles", "bogus"], "--obstacles", None),
    ("sim-controller", [*SIM, "--controller", "pid"], "--controller", None),
    ("sim-json-under-file", ["simulate", *S, "--json", "afile/x.json"], "--json", _afile),
    ("sim-json-folder", ["simulate", *S, "--json", "."], "--json", None),
    ("sim-json-empty", ["simulate", *S, "--json", ""], "--json", None),
    ("sim-json-missing", ["simulate", *S], "--json", None),
    ("sim-save-under-file", [*SIM, "--save", "afile/p"], "--save", _afile),
    ("sim-save-folder", [*SIM, "--save", "sub"], "--save", _npz_dir),
    ("sim-unknown-scenario", ["simulate", "--scenario", "nope", "--json", "o.json"], "nope",
     None),
    ("sim-missing-file", ["simulate", "--scenario", "missing.toml", "--json", "o.json"],
     "missing.toml", None),
    ("reproduce-out-file", ["reproduce", "--out", "afile"], "--out", _afile),
    ("reproduce-out-empty", ["reproduce", "--out", ""], "--out", None),
    ("reproduce-seed", ["reproduce", "--out", "r", "--seed", "-2"], "--seed", None),
    ("reproduce-formats", ["reproduce", "--out", "r", "--formats", "png,gif"], "--formats",
     None),
    ("mc-runs-zero", [*MC[:4], "0", *MC[5:]], "--runs", None),
    ("mc-runs-float", [*MC[:4], "2.7", *MC[5:]], "--runs", None),
    ("mc-runs-huge", [*MC[:4], "100000", *MC[5:]], "--runs", None),
    ("mc-jobs-zero", [*MC, "--jobs", "0"], "--jobs", None),
    ("mc-jobs-huge", [*MC, "--jobs", "1000"], "--jobs", None),
    ("mc-seed-negative", [*MC, "--seed", "-1"], "--seed", None),
    ("mc-seed-bool-like", [*MC, "--seed", "True"], "--seed", None),
    ("mc-tsim-negative", [*MC, "--T-sim", "-3"], "--T-sim", None),
    ("mc-eps", [*MC, "--eps", "0.1,1.5"], "eps", None),
    ("mc-tightening", [*MC[:6], "foo", *MC[7:]], "foo", None),
    ("mc-cluster-zero", [*MC, "--cluster", "local:0"], "--cluster", None),
    ("mc-cluster-unknown", [*MC, "--cluster", "mars"], "--cluster", None),
    ("mc-scheduler", [*MC, "--scheduler", "foo"], "--scheduler", None),
    ("mc-cluster-and-scheduler", [*MC, "--cluster", "local", "--scheduler", "tcp://h:1"],
     "--cluster", None),
    ("mc-json-under-file", [*MC[:-1], "afile/x.json"], "--json", _afile),
    ("mc-plots-file", [*MC, "--plots", "afile"], "--plots", _afile),
    ("mc-resume-nothing", [*MC, "--resume"], "--resume", None),
    ("mc-stream-exists", MC, "--json", _stream(0)),
    ("mc-resume-other-seed", [*MC, "--resume", "--seed", "3"], "--resume", _stream(0)),
    ("bench-horizons-huge", ["bench", "--horizons", "100000"], "--horizons", None),
    ("bench-horizons-one", ["bench", "--horizons", "1"], "--horizons", None),
    ("bench-horizons-text", ["bench", "--horizons", "a,b"], "--horizons", None),
    ("bench-steps", ["bench", "--steps", "1"], "--steps", None),
    ("bench-json-under-file", ["bench", "--json", "afile/x"], "--json", _afile),
    ("bench-seed", ["bench", "--seed", "-1"], "--seed", None),
    ("bench-kernels", ["bench", "--kernels", "fortran"], "--kernels", None),
    ("simulate-kernels", ["simulate", "--kernels", "C", "--json", "m.json"], "--kernels", None),
    ("scenario-show-unknown", ["scenario", "show", "nope"], "nope", None),
]

TOML_CASES = [
    # (id, pattern, replacement, key in message)
    ("N-huge", r"^N = \{ value = 10,", "N = { value = 100000000,", "mpc.N"),
    ("N-float", r"^N = \{ value = 10,", "N = { value = 2.5,", "mpc.N"),
    ("N-bool", r"^N = \{ value = 10,", "N = { value = true,", "mpc.N"),
    ("max-iter-huge", r"^max_iter = \{ value = 3,", "max_iter = { value = 1000000,",
     "mpc.max_iter"),
    ("T-sim-huge", r"^T_sim = \{ value = 6.0,", "T_sim = { value = 1e12,", "T_sim"),
    ("substeps-huge", r"^plant_substeps = \{ value = 4,", "plant_substeps = { value = 100000,",
     "plant_substeps"),
    ("substeps-zero", r"^plant_substeps = \{ value = 4,", "plant_substeps = { value = 0,",
     "plant_substeps"),
    ("W_d-negative", r"^W_d_diag = \{ value = \[0.1,", "W_d_diag = { value = [-0.1,",
     "noise.W_d_diag"),
    ("R_v-negative", r"^R_v_diag = \{ value = \[0.0025,", "R_v_diag = { value = [-0.0025,",
     "noise.R_v_diag"),
    ("eps-zero", r"^eps = \{ value = 0.1,", "eps = { value = 0.0,", "mpc.eps"),
    ("Ts-negative", r"^Ts = \{ value = 0.1,", "Ts = { value = -0.1,", "mpc.Ts"),
    ("m-nan", r"^m = \{ value = 25.0,", "m = { value = nan,", "usv.m"),
]


def _replay(**kw):
    sc = scenarios.load(SHORT)
    args = {"seed": 0, "run_index": 0} | kw
    return lambda tmp: mc.replay(sc, Formulation("cantelli", 0.1), args["seed"],
                                 args["run_index"])


def _simulate(seed):
    def call(tmp):
        sc = scenarios.load(SHORT)
        sim.simulate(sc, ProbabilisticNMPC(sc), seed=seed, T_sim=0.1, progress=False)
    return call


def _mc(**kw):
    def call(tmp):
        sc = scenarios.load(SHORT)
        mc.run_montecarlo(sc, [Formulation("cantelli", 0.1)], **({"runs": 1} | kw))
    return call


API_CASES = [
    # (id, call(tmp), name in message, setup)
    ("replay-index-float", _replay(run_index=2.7), "run_index", None),
    ("replay-index-bool", _replay(run_index=True), "run_index", None),
    ("replay-index-none", _replay(run_index=None), "run_index", None),
    ("replay-index-negative", _replay(run_index=-1), "run_index", None),
    ("replay-seed-negative", _replay(seed=-1), "seed", None),
    ("simulate-seed-float", _simulate(1.5), "seed", None),
    ("simulate-seed-text", _simulate("a"), "seed", None),
    ("controller-from-name", lambda tmp: ProbabilisticNMPC("paper"), "scenario", None),
    ("mc-runs-bool", _mc(runs=True), "runs", None),
    ("mc-jobs-float", _mc(jobs=2.5), "jobs", None),
    ("mc-seed-float", _mc(seed=0.5), "seed", None),
    ("mc-resume-without-stream", _mc(resume=True), "resume", None),
    ("mpc-N-huge", lambda tmp: MPCConfig(N=10**6), "N", None),
    ("run-seed-negative", lambda tmp: mc.run_seed(-1, 0), "seed", None),
    ("steps-huge", lambda tmp: sim.number_of_steps(1e12, 0.1), "T_sim", None),
    ("bench-horizons", lambda tmp: bench.run_bench(horizons="5000"), "horizons", None),
    ("bench-steps", lambda tmp: bench.run_bench(horizons="10", steps=1), "steps", None),
    ("bench-json", lambda tmp: bench.run_bench(horizons="10", json_out="afile/b.json"),
     "json_out", _afile),
    ("bench-kernels", lambda tmp: bench.run_bench(horizons="10", kernels="C"), "kernels", None),
    ("controller-kernels", lambda tmp: ProbabilisticNMPC(scenarios.load("paper"), kernels=1),
     "kernels", None),
    ("reproduce-out-file", lambda tmp: reproduce.reproduce("afile"), "out_dir", _afile),
    ("reproduce-seed", lambda tmp: reproduce.reproduce("r", seed=1.5), "seed", None),
    ("save-under-file", lambda tmp: _tiny_result().save("afile/x"), "path", _afile),
    ("check-int-float", lambda tmp: check_int("k", 2.0), "k", None),
    ("load-truncated-npz", lambda tmp: SimResult.load("r"), "r.npz", _saved(text="truncate")),
    ("load-npz-not-zip", lambda tmp: SimResult.load("r"), "r.npz", _saved(text=b"hello")),
    ("load-json-truncated", lambda tmp: SimResult.load("r"), "r.json",
     _saved(json_text='{"meta": {')),
    ("load-json-missing", lambda tmp: SimResult.load("r"), "r.json",
     _saved(json_text="delete")),
    ("load-npz-missing", lambda tmp: SimResult.load("nothing"), "nothing.npz", None),
    ("load-key-missing", lambda tmp: SimResult.load("r"), "'x'", _saved(drop="x")),
    ("load-shape", lambda tmp: SimResult.load("r"), "'x'", _saved(change={"x": np.zeros((4, 5))})),
    ("load-nan", lambda tmp: SimResult.load("r"), "'y'",
     _saved(change={"y": np.full((4, 6), np.nan)})),
    ("load-dtype", lambda tmp: SimResult.load("r"), "'fallback'",
     _saved(change={"fallback": np.zeros(3)})),
    ("load-short-status", lambda tmp: SimResult.load("r"), "'status'",
     _saved(json_text='{"meta": {}, "status": ["converged"]}')),
    ("load-status-not-str", lambda tmp: SimResult.load("r"), "'status'",
     _saved(json_text='{"meta": {}, "status": [1, 2, 3]}')),
    ("load-meta-not-dict", lambda tmp: SimResult.load("r"), "'meta'",
     _saved(json_text='{"meta": [], "status": ["a", "b", "c"]}')),
]


def test_the_table_has_at_least_60_inputs():
    assert len(CLI_CASES) + len(TOML_CASES) + len(API_CASES) >= 60


def _listing(folder: Path) -> set:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@pytest.fixture
def no_work(monkeypatch, tmp_path):
    """Empty working folder; any simulation or benchmark that starts fails the test."""
    def work(*a, **k):
        raise AssertionError("work started")

    for module, name in ((reproduce, "simulate"), (mc, "simulate"), (mcrunner, "execute"),
                         (bench, "_one_horizon")):
        monkeypatch.setattr(module, name, work)
    monkeypatch.setenv("PMPC_EDU_LOG_DIR", str(tmp_path / "logs"))
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize("argv,name,setup", [c[1:] for c in CLI_CASES],
                         ids=[c[0] for c in CLI_CASES])
def test_cli_refuses(no_work, capsys, argv, name, setup):
    if setup:
        setup(no_work)
    before = _listing(no_work)
    code = cli.main(argv)
    out, err = capsys.readouterr()
    assert code != 0
    assert name in err, err
    assert "Traceback" not in out + err and "work started" not in err
    assert len(err.strip().splitlines()) == 1, err
    assert _listing(no_work) == before


@pytest.mark.parametrize("pattern,replacement,key", [c[1:] for c in TOML_CASES],
                         ids=[c[0] for c in TOML_CASES])
def test_toml_refused(no_work, pattern, replacement, key):
    path = no_work / "bad.toml"
    path.write_text(_toml(pattern, replacement))
    before = _listing(no_work)
    with pytest.raises(ValueError) as info:
        scenarios.load(path)
    assert key in str(info.value)
    assert _listing(no_work) == before


@pytest.mark.parametrize("call,name,setup", [c[1:] for c in API_CASES],
                         ids=[c[0] for c in API_CASES])
def test_api_refuses(no_work, call, name, setup):
    if setup:
        setup(no_work)
    before = _listing(no_work)
    with pytest.raises(ValueError) as info:
        call(no_work)
    assert name in str(info.value), str(info.value)
    assert "Traceback" not in str(info.value)
    assert _listing(no_work) == before


@pytest.mark.parametrize("argv,name", [
    (["simulate", *S, "--seed", "-1", "--json", "o.json"], "--seed"),
    (["simulate", *S, "--T-sim", "1e12", "--json", "o.json"], "--T-sim"),
    (["montecarlo", *S, "--runs", "2.7", "--json", "m.json"], "--runs"),
])
def test_cli_subprocess_exit_2_one_line(tmp_path, argv, name):
    env = dict(os.environ, PMPC_EDU_LOG_DIR=str(tmp_path / "logs"), MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-m", "pmpc_edu.cli", *argv], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert name in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_the_stacked_psd_check_decides_as_the_single_one():
    """check_psd_stack gives, matrix by matrix, the verdict and the symmetric part of
    check_psd (random PSD, slightly indefinite and slightly asymmetric matrices)."""
    from pmpc_edu.validation import check_psd, check_psd_stack

    rng = np.random.default_rng(7)
    for _ in range(200):
        L = rng.normal(size=(3, 3))
        M = L @ L.T + rng.choice([0.0, -1.0]) * abs(np.linalg.eigvalsh(L @ L.T).min()) * 1.001 \
            * np.eye(3)
        M = M + rng.choice([0.0, 1e-6]) * rng.normal(size=(3, 3))
        stack = np.stack([np.eye(3), M])
        try:
            single = check_psd("M", M, 3)
        except ValueError as exc:
            with pytest.raises(ValueError, match=r"S\[1\] " + str(exc).split("M ", 1)[1][:8]):
                check_psd_stack("S", stack, 3)
        else:
            np.testing.assert_array_equal(check_psd_stack("S", stack, 3)[1], single)
