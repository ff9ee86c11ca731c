"""How Monte Carlo runs are executed: in-process, a local process pool, or dask.distributed;
each finished run streamed to disk, an interrupted study resumable.

:func:`execute` runs independent tasks and calls back as each one finishes, so
:func:`pmpc_edu.montecarlo.run_montecarlo` writes the run's row to the *stream*
(``OUT.runs.jsonl``: a header line, then one JSON object per finished run) before the next one
completes. ``--resume`` reads the stream back (:class:`Stream`) and runs only what is missing.
Every run's result depends only on ``(seed, run_index)`` and the combination, never on where or
when it ran, so the per-run rows are identical whichever backend ran them:

* ``in-process`` (``--jobs 1``);
* ``pool`` - a :class:`concurrent.futures.ProcessPoolExecutor` of spawned workers;
* ``dask`` - a ``dask.distributed`` ``LocalCluster`` (``--cluster local[:W]``, the default when
  the ``scale`` extra is installed) or a running scheduler (``--scheduler tcp://HOST:PORT``,
  see ``docs/scaling.md``).

SIGINT (Ctrl-C) or SIGTERM stops a study promptly: queued runs are cancelled, the workers are
stopped (pool workers ignore SIGINT themselves and are terminated by the parent; a
``LocalCluster`` is closed), what finished stays in the stream, and :class:`Interrupted` says
how many runs that is.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import json
import os
import re
import signal
import sys
from pathlib import Path

from .validation import limit

__all__ = ["Interrupted", "Stream", "execute", "parse_cluster", "check_scheduler", "stream_path",
           "study_header", "dask_available", "sigterm_as_interrupt", "STREAM_FORMAT"]

#: ``format`` of the stream's header line.
STREAM_FORMAT = "pmpc-edu montecarlo runs v1"
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class Interrupted(Exception):
    """A study stopped by SIGINT; ``done`` of ``total`` runs finished (kept in ``stream``)."""

    def __init__(self, done: int, total: int, stream: Path | None):
        self.done, self.total, self.stream = done, total, stream
        where = f" and kept in {stream}" if stream is not None else ""
        super().__init__(f"interrupted: {done} of {total} runs finished{where}")


def dask_available() -> bool:
    """True when ``dask.distributed`` can be imported (the ``scale`` extra)."""
    return importlib.util.find_spec("distributed") is not None


def parse_cluster(text) -> tuple[str, int | None]:
    """``"local"`` / ``"local:W"`` (dask LocalCluster) or ``"pool"`` / ``"pool:W"`` (process
    pool) -> ``(kind, W or None)``; raises ValueError naming ``--cluster``."""
    top = limit("jobs")
    m = re.fullmatch(r"(local|pool)(?::(\d+))?", str(text).strip())
    if not m:
        raise ValueError(f"--cluster must be local, local:W, pool or pool:W (W an integer "
                         f"from 1 to {top}), got {text!r}")
    workers = None if m.group(2) is None else int(m.group(2))
    if workers is not None and not 1 <= workers <= top:
        raise ValueError(f"--cluster: the number of workers W must lie in [1, {top}], got "
                         f"{workers}")
    return m.group(1), workers


def check_scheduler(address) -> str:
    """A dask scheduler address ``tcp://HOST:PORT``; raises ValueError naming --scheduler."""
    text = str(address).strip()
    if not re.fullmatch(r"(tcp|tls|inproc|ws|wss)://[^\s/]+(:\d{1,5})?/?", text):
        raise ValueError(f"--scheduler must be an address like tcp://HOST:PORT, got {address!r}")
    return text


def stream_path(json_out) -> Path:
    """The stream of ``--json OUT``: ``OUT`` with ``.json`` replaced by ``.runs.jsonl``."""
    out = Path(json_out)
    stem = out.name[: -len(".json")] if out.name.endswith(".json") else out.name
    return out.with_name(stem + ".runs.jsonl")


def study_header(scenario, seed: int, T_sim: float, randomise: bool,
                 qp_backend: str = "clarabel") -> dict:
    """What a stream's rows depend on besides the combination and the run index.

    The QP backend is part of it: backends agree to their tolerances, not bit for bit, so a
    study resumed with another backend would mix two sets of runs.
    """
    desc = {k: v for k, v in scenario.to_dict().items() if k not in ("path", "modified")}
    digest = hashlib.sha256(json.dumps(desc, sort_keys=True, default=str).encode()).hexdigest()
    return {"format": STREAM_FORMAT, "seed": int(seed), "scenario": scenario.name,
            "scenario_digest": digest, "T_sim": float(T_sim), "randomise": bool(randomise),
            "qp_backend": str(qp_backend)}


def _key(combo, run_index) -> str:
    return json.dumps([combo.to_dict(), int(run_index)], sort_keys=True)


class Stream:
    """The ``OUT.runs.jsonl`` of a study: opened new, or (``resume``) read back and appended.

    ``done`` maps a task key to its ``(row, solve_times)`` for every run already finished
    without error (failed runs are run again on resume). Raises ValueError naming
    ``--resume`` / ``--json`` before any run when the file does not fit the study.
    """

    def __init__(self, path, header: dict, resume: bool):
        self.path, self.header, self.done = Path(path), dict(header), {}
        if resume:
            if not self.path.is_file():
                raise ValueError(f"--resume: no stream {self.path} to resume from (it is "
                                 "written beside --json OUT while a study runs)")
            self.done = self._read()
        elif self.path.exists():
            raise ValueError(f"--json: {self.path} already holds runs of a study; add --resume "
                             "to complete or reuse it, or delete it to start afresh")
        self._fh = None

    def _read(self) -> dict:
        try:
            lines = self.path.read_text().splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"--resume: {self.path} cannot be read: {exc}") from None
        if not lines:
            raise ValueError(f"--resume: {self.path} is empty")
        try:
            head = json.loads(lines[0])
        except json.JSONDecodeError:
            head = None
        if not isinstance(head, dict) or head.get("format") != STREAM_FORMAT:
            raise ValueError(f"--resume: {self.path} is not a Monte Carlo stream "
                             f"(first line must be a header with format {STREAM_FORMAT!r})")
        for field in ("seed", "scenario_digest", "T_sim", "randomise", "qp_backend"):
            if head.get(field) != self.header[field]:
                raise ValueError(f"--resume: {self.path} was written with {field} = "
                                 f"{head.get(field)!r}, this study has {self.header[field]!r}")
        done = {}
        for number, line in enumerate(lines[1:], start=2):
            try:
                entry = json.loads(line)
                key, row, times = entry["key"], entry["row"], entry["solve_time"]
            except (json.JSONDecodeError, KeyError, TypeError):
                if number == len(lines):  # cut short by the interruption: run it again
                    continue
                raise ValueError(f"--resume: {self.path}:{number} is not a run record") from None
            if "error" not in row:
                done[key] = (row, times)
        return done

    def outcome(self, combo, run_index):
        """The stored ``(row, solve_times)`` of a finished run, or None."""
        return self.done.get(_key(combo, run_index))

    def write(self, combo, run_index, outcome) -> None:
        """Append one finished run (flushed and synced: it survives a crash)."""
        if self._fh is None:
            new = not self.path.exists() or self.path.stat().st_size == 0
            if not new:  # an interrupted write may have left half a line: drop it
                raw = self.path.read_bytes()
                if not raw.endswith(b"\n"):
                    with self.path.open("r+b") as fh:
                        fh.truncate(raw.rfind(b"\n") + 1)
            self._fh = self.path.open("a")
            if new:
                self._fh.write(json.dumps(self.header) + "\n")
        row, times = outcome
        self._fh.write(json.dumps({"key": _key(combo, run_index), "row": row,
                                   "solve_time": times}) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


@contextlib.contextmanager
def sigterm_as_interrupt():
    """Treat SIGTERM (a batch system's stop, ``kill``) like Ctrl-C while the study runs, so it
    too stops the workers and keeps the finished runs (main thread only; restored after)."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


# ---------------------------------------------------------------- execution
def _init_worker():
    """Pool worker: one BLAS thread; SIGINT is the parent's to handle (it terminates us)."""
    for var in _THREAD_VARS:
        os.environ[var] = "1"
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def single_threaded_env():
    """Set the BLAS/OpenMP thread counts to 1 for spawned workers (restored afterwards)."""
    old = {v: os.environ.get(v) for v in _THREAD_VARS}
    os.environ.update({v: "1" for v in _THREAD_VARS})
    try:
        yield
    finally:
        for v, val in old.items():
            if val is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = val


def _progress(total, enabled):
    from tqdm.auto import tqdm

    enabled = sys.stderr.isatty() if enabled is None else enabled
    return tqdm(total=total, desc="montecarlo", unit="run", disable=not enabled)


def execute(fn, tasks, on_done, *, backend: str = "inprocess", workers: int = 1,
            scheduler: str | None = None, progress=None) -> None:
    """Run ``fn(*args)`` for every ``args`` in ``tasks``; call ``on_done(i, result)`` in the
    parent as task ``i`` finishes (``result`` is the exception when the worker itself died).

    ``backend`` is ``"inprocess"``, ``"pool"`` (``workers`` spawned processes) or ``"dask"``
    (a LocalCluster of ``workers`` processes, or the scheduler at ``scheduler``). A
    KeyboardInterrupt cancels what is queued, stops the workers and propagates.
    """
    with _progress(len(tasks), progress) as bar:
        def done(i, result):
            on_done(i, result)
            bar.update()

        if backend == "inprocess" or not tasks:
            for i, args in enumerate(tasks):
                done(i, fn(*args))
        elif backend == "pool":
            _run_pool(fn, tasks, workers, done)
        elif backend == "dask":
            _run_dask(fn, tasks, workers, scheduler, done)
        else:
            raise ValueError(f"backend must be inprocess, pool or dask, got {backend!r}")


def _run_pool(fn, tasks, workers, done) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with single_threaded_env():
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                   initializer=_init_worker)
        try:
            futures = {pool.submit(fn, *args): i for i, args in enumerate(tasks)}
            for fut in as_completed(futures):
                try:
                    result = fut.result()
                except Exception as exc:  # noqa: BLE001 - a dead worker (BrokenProcessPool)
                    result = exc
                done(futures[fut], result)
        except BaseException:
            _stop_pool(pool)
            raise
        pool.shutdown(wait=True)


def _stop_pool(pool) -> None:
    """Cancel the queue and terminate the workers now (running runs are abandoned)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    # (taken before the shutdown, which drops the executor's reference to it)
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        with contextlib.suppress(Exception):
            p.terminate()
    for p in procs:
        with contextlib.suppress(Exception):
            p.join(timeout=5)
    # Let the executor's manager thread finish closing its wake-up pipe now: at interpreter
    # exit concurrent.futures wakes every manager thread, and in Python 3.11 that races with a
    # thread still closing its pipe (an OSError printed as "Exception ignored ... _shutdown").
    if manager is not None:
        with contextlib.suppress(Exception):
            manager.join(timeout=5)


def _run_dask(fn, tasks, workers, scheduler, done) -> None:
    import logging
    import uuid

    from distributed import Client, LocalCluster, as_completed

    cluster = None
    with single_threaded_env():
        if scheduler is None:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.ERROR)
        client = Client(scheduler if scheduler is not None else cluster,
                        set_as_default=False)
    futures = []
    with contextlib.ExitStack() as teardown:
        try:
            tag = uuid.uuid4().hex[:8]
            futures = [client.submit(fn, *args, key=f"pmpc-run-{tag}-{i}", pure=False)
                       for i, args in enumerate(tasks)]
            index = {f.key: i for i, f in enumerate(futures)}
            # The main thread waits on a condition in ``as_completed``; fetching a result goes
            # through ``distributed.utils.sync``, whose cancel callback fails with a NameError
            # (printed with a traceback) when a Ctrl-C lands before its coroutine has started,
            # so an interrupt that arrives during the fetch is held until the run is recorded.
            with _HeldInterrupts() as held:
                for fut in as_completed(futures, loop=client.loop):
                    with held():  # (the fetched run is kept before a held interrupt)
                        try:
                            result = fut.result()
                        except Exception as exc:  # noqa: BLE001 - a failed or lost run
                            result = exc
                        done(index[fut.key], result)
        except BaseException:
            # We stop the workers on purpose: the scheduler and the client then log the broken
            # connections as errors with tracebacks. Silence them until the cluster is closed.
            teardown.enter_context(_silenced_loggers("distributed", "tornado"))  # and children
            with contextlib.suppress(Exception):
                client.cancel(futures)
            if cluster is not None:  # our own workers: stop the running runs now, not in 4 s
                _terminate_local_workers(cluster)
            raise
        finally:
            with contextlib.suppress(Exception):
                client.close()
            if cluster is not None:
                with contextlib.suppress(Exception):
                    cluster.close()


@contextlib.contextmanager
def _silenced_loggers(*prefixes):
    """Raise every logger named ``prefix`` or ``prefix.*`` above CRITICAL for the block (the
    children each have a level of their own, e.g. ``distributed.client``,
    ``tornado.application``); restore their levels after."""
    import logging

    names = [n for n in list(logging.root.manager.loggerDict)
             if any(n == p or n.startswith(p + ".") for p in prefixes)]
    loggers = [logging.getLogger(n) for n in sorted(set(names) | set(prefixes))]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


class _HeldInterrupts:
    """In the main thread, wrap the SIGINT and SIGTERM handlers that raise (Python's default
    for SIGINT, :func:`sigterm_as_interrupt`'s for SIGTERM) so that a signal arriving inside a
    ``held()`` block is raised when the block ends instead; outside the blocks, and in other
    threads, nothing changes. The handlers are restored on exit."""

    def __init__(self):
        self._old, self._inside, self._pending = {}, False, None

    def __enter__(self):
        import threading

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                old = signal.getsignal(sig)
                if callable(old):
                    self._old[sig] = old
                    signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False

    def _handler(self, signum, frame):
        if self._inside:
            self._pending = (signum, frame)
        else:
            self._old[signum](signum, frame)

    @contextlib.contextmanager
    def __call__(self):
        self._inside = True
        try:
            yield
        finally:
            self._inside = False
            pending, self._pending = self._pending, None
            if pending is not None:
                self._old[pending[0]](*pending)


def _terminate_local_workers(cluster) -> None:
    """SIGTERM the worker processes of our LocalCluster (their nannies then close at once)."""
    for nanny in list(getattr(cluster, "workers", {}).values()):
        pid = getattr(getattr(getattr(nanny, "process", None), "process", None), "pid", None)
        if pid:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGTERM)
