"""No lost work, no silent nonsense: atomic outputs, partial results, streamed and resumable
Monte Carlo (in-process, process pool, dask), SIGINT, failures, singular noise, warnings."""

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from pmpc_edu import ScenarioWarning, cli, mcrunner, reproduce, scenarios
from pmpc_edu import montecarlo as mc
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.mpc import Formulation
from pmpc_edu.mpc.sqp import SQPController
from pmpc_edu.outputs import Outputs
from pmpc_edu.params import NoiseParams
from pmpc_edu.simulate import SimResult, simulate
from pmpc_edu.validation import check_int

DATA = Path(__file__).parent / "data" / "scenarios"
SHORT = str(DATA / "short.toml")
SHORT_CHANNEL = str(DATA / "short_channel.toml")
needs_dask = pytest.mark.skipif(not mcrunner.dask_available(),
                                reason="dask.distributed not installed (pmpc-edu[scale])")


def _listing(folder: Path) -> set:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


# ---------------------------------------------------------------- check_int
@pytest.mark.parametrize("value", [True, False, 2.7, 2.0, None, "3", np.float64(1.0)])
def test_check_int_refuses_non_integers(value):
    with pytest.raises(ValueError, match=r"^count must be an integer in \[0, 9\]"):
        check_int("count", value, 0, 9)


def test_check_int_accepts_numpy_integers_and_checks_the_range():
    assert check_int("k", np.int64(4), 1) == 4 and type(check_int("k", np.int64(4))) is int
    with pytest.raises(ValueError, match=r"k must be an integer >= 5, got 4"):
        check_int("k", 4, 5)
    with pytest.raises(ValueError, match=r"k must be an integer in \[0, 3\], got 4"):
        check_int("k", 4, 0, 3)


def test_no_integer_check_is_written_out_by_hand():
    root = Path(__file__).parents[1] / "pmpc_edu"
    pattern = (r"isinstance\([\w.]+, bool\) or not isinstance\([\w.]+, "
               r"(numbers\.Integral|int\)|\(int, np\.integer\))")
    hits = [f"{p.name}:{i}" for p in root.rglob("*.py") if p.name != "validation.py"
            for i, line in enumerate(p.read_text().splitlines(), 1) if re.search(pattern, line)]
    assert hits == []


def test_every_limit_is_documented_with_its_cost():
    from pmpc_edu.validation import LIMITS

    doc = (Path(__file__).parents[1] / "docs" / "scaling.md").read_text()
    for key, (top, why) in LIMITS.items():
        assert f"| `{key}` | {top} |" in doc and why in doc, key


# ---------------------------------------------------------------- atomic outputs
def test_outputs_all_or_nothing(tmp_path):
    with pytest.raises(RuntimeError), Outputs() as out:
        out.path(tmp_path / "new" / "deeper" / "a.txt").write_text("a")
        out.path(tmp_path / "b.txt").write_text("b")
        raise RuntimeError("disk full")
    assert _listing(tmp_path) == set()
    with Outputs() as out:
        out.path(tmp_path / "new" / "a.txt").write_text("a")
        out.path(tmp_path / "b.txt").write_text("b")
    assert _listing(tmp_path) == {"new", "new/a.txt", "b.txt"}
    assert (tmp_path / "new" / "a.txt").read_text() == "a"
    (tmp_path / "c.txt").mkdir()  # a folder where the last file goes: nothing is replaced
    with pytest.raises(ValueError, match="c.txt is a folder"), Outputs() as out:
        out.path(tmp_path / "b.txt").write_text("new b")
        out.path(tmp_path / "c.txt").write_text("c")
    assert (tmp_path / "b.txt").read_text() == "b"
    assert _listing(tmp_path) == {"new", "new/a.txt", "b.txt", "c.txt"}


def test_reproduce_leaves_nothing_when_a_figure_fails(tmp_path, monkeypatch):
    sc = scenarios.load(SHORT)
    res = simulate(sc, ProbabilisticNMPC(sc), 0, T_sim=0.2, progress=False)

    def job(sc_, kind, **kw):
        return res, {"meta": {}}

    def figures(out, runs, sc_, formats, tx, pool=None):
        tx.path(out / "fig04.png").write_bytes(b"png")
        raise OSError("no space left on device")

    monkeypatch.setattr(reproduce, "simulate_job", job)
    monkeypatch.setattr(reproduce, "_write_figures", figures)
    (tmp_path / "old.txt").write_text("kept")
    with pytest.raises(OSError, match="no space"):
        reproduce.reproduce(tmp_path / "out", scenario=sc, progress=False)
    assert _listing(tmp_path) == {"old.txt"}


def test_simulate_save_failure_leaves_no_output(tmp_path, monkeypatch):
    real = SimResult.save

    def failing_save(self, path, *, outputs=None):
        real(self, path, outputs=outputs)  # both files written under temporary names
        raise OSError("quota exceeded")

    monkeypatch.setattr(SimResult, "save", failing_save)
    monkeypatch.setenv("PMPC_EDU_LOG_DIR", str(tmp_path / "logs"))
    monkeypatch.chdir(tmp_path)
    code = cli.main(["simulate", "--scenario", SHORT, "--T-sim", "0.2", "--json", "out/o.json",
                     "--save", "out/run", "--no-progress"])
    assert code == 1
    logs = {f"logs/{p.name}" for p in (tmp_path / "logs").glob("*")}
    assert _listing(tmp_path) == {"logs"} | logs and len(logs) == 1
    assert not (tmp_path / "out").exists()


def test_montecarlo_plot_failure_writes_no_summary_but_keeps_the_runs(tmp_path, monkeypatch):
    import pmpc_edu.plots.montecarlo as plots

    def failing(mc_json, directory, *, outputs):
        outputs.path(Path(directory) / "violation_rates.png").write_bytes(b"png")
        raise OSError("disk full")

    monkeypatch.setattr(plots, "save_montecarlo_plots", failing)
    monkeypatch.setenv("PMPC_EDU_LOG_DIR", str(tmp_path / "logs"))
    monkeypatch.chdir(tmp_path)
    code = cli.main(["montecarlo", "--scenario", SHORT_CHANNEL, "--runs", "1", "--tightening",
                     "cantelli", "--T-sim", "0.3", "--jobs", "1", "--json", "m.json",
                     "--plots", "plots", "--no-progress"])
    assert code == 1
    assert {p for p in _listing(tmp_path) if not p.startswith("logs")} == {"m.runs.jsonl"}
    assert len((tmp_path / "m.runs.jsonl").read_text().splitlines()) == 2


# ---------------------------------------------------------------- partial results
def _failing_step(fail_at):
    real = SQPController.step

    def step(self, x_hat, P_hat=None, d_hat=None, t=0.0):
        if t >= fail_at - 1e-9:
            raise ZeroDivisionError("solver blew up")
        return real(self, x_hat, P_hat, d_hat, t)
    return step


def test_simulate_returns_the_steps_before_a_failure(tmp_path, monkeypatch):
    sc = scenarios.load(SHORT)
    monkeypatch.setattr(SQPController, "step", _failing_step(0.3))
    res = simulate(sc, ProbabilisticNMPC(sc), 0, T_sim=1.0, progress=False)
    assert res.aborted["step"] == 3 and res.aborted["t"] == pytest.approx(0.3)
    assert "ZeroDivisionError: solver blew up" in res.aborted["reason"]
    assert "Traceback" in res.aborted["traceback"]
    assert res.F.shape == (3, 4) and res.x.shape == (4, 6) and len(res.status) == 3
    assert np.all(np.isfinite(res.x)) and np.all(np.isfinite(res.y))
    back = SimResult.load(res.save(tmp_path / "partial")[0])
    assert back.aborted["step"] == 3 and np.array_equal(back.x, res.x)


def test_simulate_cli_writes_the_partial_run_and_exits_1(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(SQPController, "step", _failing_step(0.2))
    monkeypatch.chdir(tmp_path)
    code = cli.main(["simulate", "--scenario", SHORT, "--T-sim", "1", "--json", "o.json",
                     "--save", "run", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 1 and "stopped at step 2" in err and "ZeroDivisionError" in err
    assert _listing(tmp_path) == {"o.json", "run.npz", "run.json"}
    assert SimResult.load("run").aborted["step"] == 2


def test_a_failure_at_the_first_step_is_reported_not_crashed(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(SQPController, "step", _failing_step(0.0))
    monkeypatch.chdir(tmp_path)
    code = cli.main(["simulate", "--scenario", SHORT, "--T-sim", "1", "--json", "o.json",
                     "--no-progress"])
    assert code == 1 and "stopped at step 0" in capsys.readouterr().err
    assert json.loads(Path("o.json").read_text())["meta"]["aborted"]["step"] == 0
    sc = scenarios.load(SHORT_CHANNEL)
    doc = mc.run_montecarlo(sc, COMBOS, 1, seed=0, jobs=1, T_sim=0.3, progress=False)
    assert doc["combinations"][0]["failures"][0]["error"].startswith("aborted at step 0")


def test_ctrl_c_in_process_keeps_the_finished_runs(tmp_path, monkeypatch):
    real = SQPController.step

    def interrupt(self, x_hat, P_hat=None, d_hat=None, t=0.0):
        if self.formulation.tightening.name == "cantelli" and getattr(interrupt, "armed", 0):
            raise KeyboardInterrupt
        return real(self, x_hat, P_hat, d_hat, t)

    real_replay = mc.replay

    def replay(scenario, combination, seed, run_index, **kw):
        interrupt.armed = run_index == 1
        return real_replay(scenario, combination, seed, run_index, **kw)

    monkeypatch.setattr(SQPController, "step", interrupt)
    monkeypatch.setattr(mc, "replay", replay)
    sc = scenarios.load(SHORT_CHANNEL)
    with pytest.raises(mcrunner.Interrupted, match="1 of 3 runs finished") as info:
        mc.run_montecarlo(sc, COMBOS, 3, seed=0, jobs=1, T_sim=0.3, progress=False,
                          stream=tmp_path / "s.runs.jsonl")
    assert info.value.done == 1
    assert len((tmp_path / "s.runs.jsonl").read_text().splitlines()) == 2


# ---------------------------------------------------------------- unexpected errors
def test_unexpected_error_one_line_and_a_log(tmp_path, monkeypatch, capsys):
    def boom(args):
        raise KeyError("surprise")

    monkeypatch.setattr(cli, "_cmd_scenario", boom)
    monkeypatch.setenv("PMPC_EDU_LOG_DIR", str(tmp_path))
    assert cli.main(["scenario", "list"]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    log = Path(re.search(r"traceback in (\S+);", err).group(1))
    assert log.parent == tmp_path and "KeyError: 'surprise'" in log.read_text()
    assert "Traceback" in log.read_text()
    assert cli.main(["--debug", "scenario", "list"]) == 1
    assert "Traceback" in capsys.readouterr().err
    assert cli.main(["scenario", "--debug", "list"]) == 1
    assert "Traceback" in capsys.readouterr().err


# ---------------------------------------------------------------- noise and warnings
def test_singular_noise_covariances_are_sampled():
    sc = scenarios.load(SHORT)
    R = np.array(sc.noise.R_v)
    R[2, 2] = 0.0  # an exact heading sensor
    sc = sc.replace(noise=NoiseParams(d_mean=sc.noise.d_mean, W_d=np.zeros((4, 4)), R_v=R))
    res = simulate(sc, ProbabilisticNMPC(sc), 3, T_sim=0.5, progress=False)
    assert res.aborted is None and len(res.F) == 5
    assert np.array_equal(res.d, np.broadcast_to(sc.noise.d_mean, res.d.shape))
    assert np.array_equal(res.y[:, 2], res.x[:, 2])
    assert np.all(res.y[:, 0] != res.x[:, 0])


def test_packaged_scenarios_load_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScenarioWarning)
        for name in (*scenarios.available(), SHORT, SHORT_CHANNEL):
            scenarios.load(name)


def test_obstacle_overlapping_the_vessel_warns(tmp_path):
    text = Path(SHORT).read_text()
    text, n = re.subn(r"^position = \{ value = \[[^\]]*\]", "position = { value = [0.0, 0.0]",
                      text, count=1, flags=re.M)
    assert n == 1
    (tmp_path / "s.toml").write_text(text)
    with pytest.warns(ScenarioWarning, match=r"obstacles\.\w+: overlaps the vessel at t = 0"):
        scenarios.load(tmp_path / "s.toml")


def test_reference_far_outside_the_channel_warns(tmp_path):
    text = Path(SHORT_CHANNEL).read_text()
    text, n = re.subn(r"^half_width = \{ value = 1.5", "half_width = { value = 0.5", text,
                      count=1, flags=re.M)
    assert n == 1
    (tmp_path / "c.toml").write_text(text)
    with pytest.warns(ScenarioWarning, match="reference: leaves the state bound"):
        sc = scenarios.load(tmp_path / "c.toml")
    moved = sc.replace(x0=sc.x0)  # a modified scenario is checked again by simulate
    with pytest.warns(ScenarioWarning, match="reference: leaves"):
        simulate(moved, ProbabilisticNMPC(moved), 0, T_sim=0.1, progress=False)


def test_step_with_time_going_backwards_warns():
    sc = scenarios.load(SHORT)
    ctrl = ProbabilisticNMPC(sc, mode="traditional")
    ctrl.step(sc.x0, t=0.5)
    with pytest.warns(ScenarioWarning, match="time going backwards"):
        ctrl.step(sc.x0, t=0.2)
    ctrl.reset()
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScenarioWarning)
        ctrl.step(sc.x0, t=0.0)


# ---------------------------------------------------------------- Monte Carlo: streaming
COMBOS = [Formulation("cantelli", 0.1)]


def _rows(doc):
    return [r for c in doc["combinations"] for r in c["per_run"]]


@pytest.fixture(scope="module")
def reference_study(tmp_path_factory):
    """3 runs of 0.5 s, in-process, streamed."""
    tmp = tmp_path_factory.mktemp("stream")
    sc = scenarios.load(SHORT_CHANNEL)
    doc = mc.run_montecarlo(sc, COMBOS, 3, seed=5, jobs=1, T_sim=0.5, progress=False,
                            stream=tmp / "a.runs.jsonl")
    return sc, doc, tmp / "a.runs.jsonl"


def test_every_finished_run_is_streamed(reference_study):
    _, doc, stream = reference_study
    lines = [json.loads(line) for line in stream.read_text().splitlines()]
    assert lines[0]["format"] == mcrunner.STREAM_FORMAT and lines[0]["seed"] == 5
    assert [e["row"] for e in lines[1:]] == _rows(doc)
    assert all(len(e["solve_time"]) == 5 for e in lines[1:])


def test_resume_completes_an_interrupted_study_identically(reference_study, tmp_path):
    sc, doc, stream = reference_study
    lines = stream.read_text().splitlines()
    cut = tmp_path / "b.runs.jsonl"
    cut.write_text("\n".join(lines[:2]) + "\n" + lines[2][:40])  # 1 run + half a line
    again = mc.run_montecarlo(sc, COMBOS, 3, seed=5, jobs=1, T_sim=0.5, progress=False,
                              stream=cut, resume=True)
    assert again["meta"]["execution"]["resumed_runs"] == 1
    assert _rows(again) == _rows(doc)
    stored = [json.loads(line) for line in cut.read_text().splitlines()[1:]]  # half line gone
    assert sorted(e["row"]["run_index"] for e in stored) == [0, 1, 2]
    more = mc.run_montecarlo(sc, COMBOS, 4, seed=5, jobs=1, T_sim=0.5, progress=False,
                             stream=cut, resume=True)  # a larger R reuses the 3 runs
    assert more["meta"]["execution"]["resumed_runs"] == 3
    assert _rows(more)[:3] == _rows(doc) and _rows(more)[3]["run_index"] == 3
    with pytest.raises(ValueError, match="--resume: .* seed = 5, this study has 6"):
        mc.run_montecarlo(sc, COMBOS, 3, seed=6, jobs=1, T_sim=0.5, progress=False,
                          stream=cut, resume=True)
    with pytest.raises(ValueError, match="--resume: .* qp_backend = 'clarabel', this study "
                                         "has 'piqp'"):
        mc.run_montecarlo(sc, COMBOS, 3, seed=5, jobs=1, T_sim=0.5, progress=False,
                          stream=cut, resume=True, qp_backend="piqp")


def test_failed_runs_give_exit_1_and_are_counted(tmp_path, monkeypatch, capsys):
    real = mc.simulate

    def flaky(scenario, controller, seed, **kw):
        if seed.spawn_key == (1,):
            raise RuntimeError("boom in run 1")
        return real(scenario, controller, seed, **kw)

    monkeypatch.setattr(mc, "simulate", flaky)
    out = tmp_path / "m.json"
    code = cli.main(["montecarlo", "--scenario", SHORT_CHANNEL, "--runs", "2", "--tightening",
                     "cantelli", "--T-sim", "0.3", "--jobs", "1", "--json", str(out),
                     "--no-progress"])
    err = capsys.readouterr().err
    assert code == 1 and "1 of 2 runs failed" in err and "--resume" in err
    doc = json.loads(out.read_text())
    assert doc["meta"]["failed_runs"] == 1
    monkeypatch.setattr(mc, "simulate", real)  # a resume runs the failed run again
    assert cli.main(["montecarlo", "--scenario", SHORT_CHANNEL, "--runs", "2", "--tightening",
                     "cantelli", "--T-sim", "0.3", "--jobs", "1", "--json", str(out),
                     "--no-progress", "--resume"]) == 0
    doc = json.loads(out.read_text())
    assert doc["meta"]["failed_runs"] == 0 and doc["meta"]["execution"]["resumed_runs"] == 1


def test_nan_metrics_and_aborted_runs_are_failures(monkeypatch):
    sc = scenarios.load(SHORT_CHANNEL)
    real_iae = mc.metrics.iae
    monkeypatch.setattr(mc.metrics, "iae", lambda r: {**real_iae(r), "iae_x": float("nan")})
    doc = mc.run_montecarlo(sc, COMBOS, 1, seed=0, jobs=1, T_sim=0.3, progress=False)
    c = doc["combinations"][0]
    assert c["completed"] == 0 and doc["meta"]["failed_runs"] == 1
    assert c["failures"][0]["error"] == "non-finite metrics: iae_x"
    monkeypatch.setattr(mc.metrics, "iae", real_iae)
    monkeypatch.setattr(SQPController, "step", _failing_step(0.2))
    doc = mc.run_montecarlo(sc, COMBOS, 1, seed=0, jobs=1, T_sim=0.5, progress=False)
    fail = doc["combinations"][0]["failures"][0]
    assert fail["error"].startswith("aborted at step 2 (t = 0.2 s): ZeroDivisionError")
    assert fail["steps_completed"] == 2


def test_backend_choice(monkeypatch):
    monkeypatch.setattr(mcrunner, "dask_available", lambda: True)
    assert mc._backend(2, None, None, 10) == ("dask", 2, 2)
    assert mc._backend(1, None, None, 10) == ("inprocess", 1, 1)
    assert mc._backend(4, None, None, 1) == ("inprocess", 1, 4)  # one run: no pool
    assert mc._backend(None, "local:3", None, 10)[:2] == ("dask", 3)
    assert mc._backend(2, "pool", None, 10) == ("pool", 2, 2)
    monkeypatch.setattr(mcrunner, "dask_available", lambda: False)
    assert mc._backend(2, None, None, 10) == ("pool", 2, 2)  # the default without dask
    with pytest.raises(ValueError, match="--cluster local needs dask"):
        mc._backend(2, "local", None, 10)
    with pytest.raises(ValueError, match="--scheduler needs dask"):
        mc._backend(2, None, "tcp://h:1", 10)


# ---------------------------------------------------------------- dask
@needs_dask
def test_local_cluster_gives_the_same_rows_as_jobs_1(reference_study):
    sc, doc, _ = reference_study
    two = mc.run_montecarlo(sc, COMBOS, 3, seed=5, cluster="local:2", T_sim=0.5,
                            progress=False)
    assert two["meta"]["execution"] == {"backend": "dask", "workers": 2, "scheduler": None,
                                        "resumed_runs": 0}
    assert _rows(two) == _rows(doc)


@pytest.mark.skipif(signal.getsignal(signal.SIGINT) is not signal.default_int_handler,
                    reason="needs Python's own SIGINT handler")
def test_held_interrupts_raise_when_the_block_ends():
    steps = []
    with mcrunner._HeldInterrupts() as held:
        with pytest.raises(KeyboardInterrupt):
            with held():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)  # the handler has run by now, and held the interrupt back
                steps.append("inside, after the signal")
        assert steps == ["inside, after the signal"]
        with pytest.raises(KeyboardInterrupt):  # outside a block: at once
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            steps.append("not reached")
    assert steps == ["inside, after the signal"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored


@pytest.mark.parametrize("backend", ["pool", pytest.param("dask", marks=needs_dask)])
def test_a_run_that_raises_reaches_on_done_as_its_exception(backend):
    got = {}
    mcrunner.execute(math.sqrt, [(4.0,), (-1.0,), (9.0,)], got.__setitem__, backend=backend,
                     workers=2, progress=False)
    assert got[0] == 2.0 and got[2] == 3.0
    assert isinstance(got[1], ValueError) and "math domain error" in str(got[1])


@needs_dask
@pytest.mark.slow
def test_scheduler_address_gives_the_same_rows(reference_study):
    from distributed import LocalCluster

    sc, doc, _ = reference_study
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster:
        two = mc.run_montecarlo(sc, COMBOS, 3, seed=5, scheduler=cluster.scheduler_address,
                                T_sim=0.5, progress=False)
    assert two["meta"]["execution"]["scheduler"].startswith("tcp://")
    assert _rows(two) == _rows(doc)


# ---------------------------------------------------------------- SIGINT
def _descendants(pid):
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as fh:
            for child in fh.read().split():
                out += [int(child), *_descendants(int(child))]
    return out


def _running(pid):
    try:
        with open(f"/proc/{pid}/status") as fh:
            return not any(line.startswith("State:") and "Z" in line for line in fh)
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize("cluster,signum", [
    ("pool:2", signal.SIGINT),
    pytest.param("pool:2", signal.SIGTERM, marks=pytest.mark.slow),
    pytest.param("local:2", signal.SIGINT, marks=[needs_dask, pytest.mark.slow]),
])
def test_sigint_stops_promptly_keeps_runs_and_resumes(tmp_path, cluster, signum):
    env = dict(os.environ, MPLBACKEND="Agg")
    argv = [sys.executable, "-m", "pmpc_edu.cli", "montecarlo", "--scenario", SHORT_CHANNEL,
            "--runs", "8", "--tightening", "cantelli", "--T-sim", "1", "--seed", "2",
            "--cluster", cluster, "--json", "m.json", "--no-progress"]
    proc = subprocess.Popen(argv, cwd=tmp_path, env=env, stderr=subprocess.PIPE, text=True)
    stream = tmp_path / "m.runs.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if stream.exists() and len(stream.read_text().splitlines()) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the study ended before it could be interrupted"
    workers = _descendants(proc.pid)
    t0 = time.time()
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    stopped = time.time() - t0
    assert proc.returncode == 130, err
    assert stopped < 10.0, f"took {stopped:.1f} s to stop"
    assert "Traceback" not in err and "--resume" in err
    kept = int(re.search(r"interrupted: (\d+) of 8 runs finished", err).group(1))
    assert 1 <= kept < 8
    time.sleep(1.0)
    assert [p for p in workers if _running(p)] == []  # no orphaned workers
    assert not (tmp_path / "m.json").exists()
    sc = scenarios.load(SHORT_CHANNEL)
    doc = mc.run_montecarlo(sc, COMBOS, 8, seed=2, jobs=1, T_sim=1.0, progress=False,
                            stream=stream, resume=True)
    assert doc["meta"]["execution"]["resumed_runs"] == kept
    assert [r["run_index"] for r in _rows(doc)] == list(range(8))
    stored = {json.loads(line)["row"]["run_index"]: json.loads(line)["row"]
              for line in stream.read_text().splitlines()[1:]}
    assert [stored[i] for i in range(8)] == _rows(doc)


def test_stop_pool_joins_the_executors_manager_thread():
    """The pool stopped on an interrupt leaves no manager thread running: at interpreter exit
    concurrent.futures would wake it while it closes its pipe (a traceback on stderr). The
    thread is taken before ``shutdown``, which drops the executor's reference to it."""
    import concurrent.futures
    import multiprocessing

    pool = concurrent.futures.ProcessPoolExecutor(
        2, mp_context=multiprocessing.get_context("fork"))
    for _ in range(4):
        pool.submit(time.sleep, 2.0)
    time.sleep(0.3)
    manager = pool._executor_manager_thread
    assert manager is not None and manager.is_alive()
    mcrunner._stop_pool(pool)
    assert not manager.is_alive()
