r"""Closed-loop simulation: the true plant, the noise, the estimators and a controller
(:eq:`eq-ocp`, :ref:`choice-ekf-settings`, :ref:`choice-noise`; :doc:`/theory/sqp`).

Per sample k (t_k = k Ts):

1. measure :math:`y_k = x_k + v_k`, :math:`v_k \sim \mathcal N(0, R_v)`;
2. probabilistic controller: EKF (prediction with :math:`F_{k-1} + \hat d_{k-1}`, then
   correction) -> :math:`\hat x_k, \hat P_k`; disturbance observer -> :math:`\hat d_k`.
   Traditional controller: :math:`\hat x_k = y_k`, no :math:`\hat d` (:ref:`choice-traditional`);
3. :math:`F_k` from the controller's step;
4. plant: ``plant_substeps`` RK4 sub-steps of the nonlinear model over Ts with
   :math:`F_k + d_k` held, :math:`d_k \sim \mathcal N(\bar d, W_d)` drawn once per Ts
   (:ref:`choice-noise`).

The disturbance and the measurement noise come from two separate children of one
:class:`numpy.random.SeedSequence`, so both controllers run with the same seed see the same
realisations (common random numbers).
"""

from __future__ import annotations

import json
import time
import traceback
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .discretize import rk4_step
from .estimation import EKF, DisturbanceObserver, JointEKF, ObstacleTracker
from .mpc.sqp import SQPController
from .outputs import Outputs, check_output_file
from .params import NF, NX
from .validation import ScenarioWarning, check_psd_stack, check_seed, number_of_steps

__all__ = ["SimResult", "simulate", "noise_realisation", "obstacle_measurement_noise",
           "number_of_steps", "package_versions"]


def package_versions() -> dict:
    """Versions of the packages that shape a result (recorded in every result file)."""
    import importlib.metadata as md
    import platform

    out = {"python": platform.python_version()}
    for name in ("pmpc-edu", "numpy", "scipy", "cvxpy", "clarabel", "control", "matplotlib",
                 "numba"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def _check_seed(seed):
    if seed is None or isinstance(seed, np.random.SeedSequence):
        return seed
    return check_seed("seed", seed)


def _draw(rng, mean, cov, size):
    """Gaussian draws; a singular covariance (e.g. a deterministic current, W_d = 0) is
    sampled through its eigendecomposition, a positive definite one through Cholesky (the
    realisations of every positive definite scenario are unchanged)."""
    cov = np.asarray(cov, float)
    try:
        np.linalg.cholesky(cov)
        method = "cholesky"
    except np.linalg.LinAlgError:
        method = "eigh"
    return rng.multivariate_normal(mean, cov, size=size, method=method)


def noise_realisation(scenario, seed, n_steps: int):
    """Disturbance d (n, 4) and measurement noise v (n+1, 6) for a run (:ref:`choice-noise`).

    ``seed`` is an int, a :class:`numpy.random.SeedSequence` or None (fresh entropy, recorded).
    Returns ``(d, v, seed_entropy)``.
    """
    seed = _check_seed(seed)
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    ss_d, ss_v = ss.spawn(2)
    rng_d, rng_v = np.random.default_rng(ss_d), np.random.default_rng(ss_v)
    nz = scenario.noise
    d = _draw(rng_d, nz.d_mean, nz.W_d, n_steps)
    v = _draw(rng_v, np.zeros(NX), nz.R_v, n_steps + 1)
    return d, v, ss.entropy


def obstacle_measurement_noise(scenario, entropy, n_steps: int, spawn_key=()) -> np.ndarray:
    """Obstacle position-measurement noise (n+1, n_o, 2) [m] of a run (``[obstacle_noise]``).

    Drawn from the third child of the run's :class:`numpy.random.SeedSequence` (entropy and
    spawn key as recorded), so the vessel's disturbance and measurement noise
    (:func:`noise_realisation`, the first two children) are the same with and without obstacle
    noise (common random numbers).
    """
    n_o = len(scenario.obstacles)
    if scenario.obstacle_noise is None or not n_o:
        return np.zeros((n_steps + 1, n_o, 2))
    ss = np.random.SeedSequence(entropy, spawn_key=tuple(spawn_key) + (2,))
    rng = np.random.default_rng(ss)
    return scenario.obstacle_noise.position_sd * rng.standard_normal((n_steps + 1, n_o, 2))


@dataclass
class SimResult:
    """History of one closed loop, time-major.

    Attributes
    ----------
    t : (n+1,) array            sample times [s]
    x : (n+1, 6) array          true states
    y : (n+1, 6) array          measurements
    x_hat : (n, 6) array        estimates used by the controller
    P_hat_diag : (n, 6) array   diagonal of the EKF covariance (zeros for the traditional one)
    d_hat : (n, 4) array        disturbance-mean estimates
    d : (n, 4) array            realised disturbance
    F : (n, 4) array            applied thrusts
    ref : (n+1, 6) array        reference
    margins_u : (n, 4) array    stage-0 thrust tightening
    margins_x : (n, n_s) array  stage-1 state-row tightening
    solve_time, wall_time : (n,) arrays [s]
    iterations : (n,) int array
    fallback : (n,) bool array
    status : list of str
    meta : dict                 seed, scenario, configuration, package versions, wall time;
                                ``meta["aborted"]`` (step, t, reason, traceback) when the run
                                stopped early (see :attr:`aborted`)
    X1 : (n, 6) array           the plan's stage-1 mean state (what x_{k+1} is compared with)
    U1 : (n, 4) array           the plan's stage-1 thrust (what F_{k+1} is compared with)
    sigma_x1 : (n, 6) array     predicted sd of the stage-1 state, sqrt(diag Sigma_x[1])
    sigma_u1 : (n, 4) array     predicted sd of the stage-1 thrust, sqrt(diag Sigma_u[1])
    sigma_rows1 : (n, n_s)      predicted sd of each state row at stage 1, sqrt(h' Sigma_x[1] h)
    obs_has_row, obs_normal, obs_bound, obs_margin, obs_slack, obs_binding,
    obs_centre, obs_sigma : (n, n_o, N[, 2]) arrays
                                the obstacle rows of each obstacle at stages 1..N per step
                                (stage 1: ``[:, :, 0]``)
                                (:class:`~pmpc_edu.mpc.result.ObstacleRows`: has a row, unit
                                normal, nominal bound, margin, slack, binding, predicted centre,
                                predicted sd); ``meta["obstacle_rows"]`` is their kind
    obs_track : (n, n_o, 4) array  with noisy obstacle measurements (``[obstacle_noise]``):
                                the tracker's estimate of each obstacle at the step's time,
                                (p_N, p_E, v_N, v_E), which the controller planned with
    obs_track_cov : (n, n_o, 4, 4) array
                                its covariance (:eq:`eq-cv-tracker`; None without tracking)

    The stage-1 arrays are None for results saved before they were recorded (the obstacle
    ones also without obstacles).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    x_hat: np.ndarray
    P_hat_diag: np.ndarray
    d_hat: np.ndarray
    d: np.ndarray
    F: np.ndarray
    ref: np.ndarray
    margins_u: np.ndarray
    margins_x: np.ndarray
    solve_time: np.ndarray
    wall_time: np.ndarray
    iterations: np.ndarray
    fallback: np.ndarray
    status: list
    meta: dict = field(default_factory=dict)
    X1: np.ndarray | None = None
    U1: np.ndarray | None = None
    sigma_x1: np.ndarray | None = None
    sigma_u1: np.ndarray | None = None
    sigma_rows1: np.ndarray | None = None
    obs_has_row: np.ndarray | None = None
    obs_normal: np.ndarray | None = None
    obs_bound: np.ndarray | None = None
    obs_margin: np.ndarray | None = None
    obs_slack: np.ndarray | None = None
    obs_binding: np.ndarray | None = None
    obs_centre: np.ndarray | None = None
    obs_sigma: np.ndarray | None = None
    obs_track: np.ndarray | None = None
    obs_track_cov: np.ndarray | None = None

    _ARRAYS = ("t", "x", "y", "x_hat", "P_hat_diag", "d_hat", "d", "F", "ref", "margins_u",
               "margins_x", "solve_time", "wall_time", "iterations", "fallback")
    _STAGE1 = ("X1", "U1", "sigma_x1", "sigma_u1", "sigma_rows1")
    #: The obstacle rows at stages 1..N (:class:`~pmpc_edu.mpc.result.ObstacleRows`), by field.
    _OBSTACLE_ROWS = {"obs_has_row": "has_row", "obs_normal": "normal", "obs_bound": "bound",
                  "obs_margin": "margin", "obs_slack": "slack", "obs_binding": "binding",
                  "obs_centre": "centre", "obs_sigma": "sigma"}
    #: The obstacle tracker's estimates per step (with ``[obstacle_noise]`` only).
    _TRACK = ("obs_track", "obs_track_cov")

    @property
    def label(self) -> str:
        """Controller label, e.g. ``"probabilistic"``."""
        return str(self.meta.get("controller", "controller"))

    @property
    def aborted(self) -> dict | None:
        """``{"step", "t", "reason", "traceback"}`` when the run stopped before ``T_sim``, else
        None (the arrays then hold the steps completed before the failure)."""
        return self.meta.get("aborted")

    @staticmethod
    def paths(path) -> tuple[Path, Path]:
        """The ``.npz`` and ``.json`` files of ``path`` (a suffix .npz/.json is dropped)."""
        path = Path(path)
        base = path.with_suffix("") if path.suffix in (".npz", ".json") else path
        return base.with_name(base.name + ".npz"), base.with_name(base.name + ".json")

    def save(self, path, *, outputs: Outputs | None = None) -> tuple[Path, Path]:
        """Write ``path.npz`` (arrays) and ``path.json`` (metadata and statuses), atomically:
        both files or neither. ``outputs`` adds the two files to a caller's transaction
        (:class:`pmpc_edu.outputs.Outputs`), which then renames them."""
        npz, js = self.paths(path)
        if outputs is None:
            check_output_file("path", npz)
            check_output_file("path", js)
            with Outputs() as out:
                return self.save(path, outputs=out)
        with outputs.path(npz).open("wb") as fh:
            keys = self._ARRAYS + self._STAGE1 + tuple(self._OBSTACLE_ROWS) + self._TRACK
            np.savez_compressed(fh, **{k: getattr(self, k) for k in keys
                                       if getattr(self, k) is not None})
        meta = {"meta": self.meta, "status": list(self.status)}
        outputs.path(js).write_text(json.dumps(meta, indent=1, default=_jsonable))
        return npz, js

    @classmethod
    def load(cls, path) -> SimResult:
        """Read a result written by :meth:`save`.

        Raises
        ------
        ValueError
            Naming the file: missing or unreadable, not an ``.npz`` / JSON file, a key missing,
            an array of the wrong shape or dtype, non-finite numbers, or a status list whose
            length is not the number of steps.
        """
        npz, js = cls.paths(path)
        arrays = _read_arrays(npz, cls._ARRAYS,
                              optional=cls._STAGE1 + tuple(cls._OBSTACLE_ROWS) + cls._TRACK)
        try:
            extra = json.loads(js.read_text())
        except OSError as exc:
            raise ValueError(f"{js}: cannot be read: {exc.strerror or exc}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{js}: not a valid JSON file: {exc}") from None
        if not isinstance(extra, dict) or set(extra) != {"meta", "status"}:
            raise ValueError(f"{js}: expected an object with keys 'meta' and 'status'")
        status, meta = extra["status"], extra["meta"]
        n = _check_arrays(npz, arrays)
        _check_obstacle_rows(npz, arrays, n, tuple(cls._OBSTACLE_ROWS))
        _check_track(npz, arrays, n)
        if not isinstance(meta, dict):
            raise ValueError(f"{js}: 'meta' must be an object")
        if not isinstance(status, list) or not all(isinstance(s, str) for s in status):
            raise ValueError(f"{js}: 'status' must be a list of strings")
        if len(status) != n:
            raise ValueError(f"{js}: 'status' has {len(status)} entries for {n} steps in {npz}")
        return cls(**arrays, status=status, meta=meta)


#: Shape of each saved array: ``"n"`` steps, ``"n1"`` samples (n + 1), numbers fixed, None free.
_SHAPES = {"t": ("n1",), "x": ("n1", NX), "y": ("n1", NX), "x_hat": ("n", NX),
           "P_hat_diag": ("n", NX), "d_hat": ("n", NF), "d": ("n", NF), "F": ("n", NF),
           "ref": ("n1", NX), "margins_u": ("n", NF), "margins_x": ("n", None),
           "solve_time": ("n",), "wall_time": ("n",), "iterations": ("n",), "fallback": ("n",)}
#: numpy dtype kinds accepted per array (float arrays: floats only, finite).
_KINDS = {"iterations": "iu", "fallback": "b"}


def _read_arrays(npz: Path, keys, optional=()) -> dict:
    try:
        with np.load(npz, allow_pickle=False) as data:
            missing = [k for k in keys if k not in data.files]
            if missing:
                raise ValueError(f"{npz}: missing array {missing[0]!r} (has: "
                                 f"{', '.join(data.files) or 'none'})")
            return {k: np.array(data[k]) for k in tuple(keys) + tuple(optional)
                    if k in data.files}
    except FileNotFoundError:
        raise ValueError(f"{npz}: no such file") from None
    except OSError as exc:
        raise ValueError(f"{npz}: cannot be read: {exc.strerror or exc}") from None
    except (zipfile.BadZipFile, EOFError, KeyError) as exc:
        raise ValueError(f"{npz}: not a valid .npz file (truncated?): {exc}") from None
    except ValueError as exc:
        if str(exc).startswith(str(npz)):
            raise
        raise ValueError(f"{npz}: not a valid .npz file: {exc}") from None


def _check_arrays(npz: Path, arrays: dict) -> int:
    """Check shapes, dtypes and finiteness; return the number of steps n."""
    F = arrays["F"]
    if F.ndim != 2:
        raise ValueError(f"{npz}: array 'F' must have shape (n, {NF}), got {F.shape}")
    sizes = {"n": F.shape[0], "n1": F.shape[0] + 1}
    for key, shape in _SHAPES.items():
        arr = arrays[key]
        want = tuple(sizes.get(s, s) for s in shape)
        ok = arr.ndim == len(want) and all(w is None or w == a
                                           for w, a in zip(want, arr.shape, strict=True))
        if not ok:
            text = "(" + ", ".join("any" if w is None else str(w) for w in want) + ")"
            raise ValueError(f"{npz}: array {key!r} must have shape {text}, got {arr.shape}")
        kinds = _KINDS.get(key, "f")
        if arr.dtype.kind not in kinds and not (kinds == "f" and arr.dtype.kind in "iu"):
            raise ValueError(f"{npz}: array {key!r} has dtype {arr.dtype}, expected "
                             f"{ {'f': 'float', 'iu': 'integer', 'b': 'bool'}[kinds] }")
        if kinds == "f" and not np.all(np.isfinite(arr)):
            raise ValueError(f"{npz}: array {key!r} holds non-finite numbers")
    return sizes["n"]


def _check_obstacle_rows(npz: Path, arrays: dict, n: int, keys) -> None:
    """The obstacle-row arrays: all or none, shapes (n, n_o, N) / (n, n_o, N, 2) with one
    n_o and N, bool flags, finite floats."""
    present = [k for k in keys if k in arrays]
    if not present:
        return
    missing = [k for k in keys if k not in arrays]
    if missing:
        raise ValueError(f"{npz}: has {present[0]!r} but not {missing[0]!r} (the stage-1 "
                         "obstacle arrays come together)")
    first = arrays[keys[0]]
    n_o, N = first.shape[1:] if first.ndim == 3 else (None, None)
    for k in keys:
        arr = arrays[k]
        want = (n, n_o, N, 2) if k in ("obs_normal", "obs_centre") else (n, n_o, N)
        if n_o is None or arr.shape != want:
            raise ValueError(f"{npz}: array {k!r} must have shape (n, n_o, N"
                             f"{', 2' if len(want) == 4 else ''}) with n = {n} steps, got "
                             f"{arr.shape}")
        if k in ("obs_has_row", "obs_binding"):
            if arr.dtype.kind != "b":
                raise ValueError(f"{npz}: array {k!r} has dtype {arr.dtype}, expected bool")
        elif arr.dtype.kind not in "fiu" or not np.all(np.isfinite(arr)):
            raise ValueError(f"{npz}: array {k!r} must hold finite floats")


def _check_track(npz: Path, arrays: dict, n: int) -> None:
    """The tracker arrays: both or neither, (n, n_o, 4) and (n, n_o, 4, 4), finite, each
    covariance symmetric positive semidefinite."""
    present = [k for k in SimResult._TRACK if k in arrays]
    if not present:
        return
    if len(present) == 1:
        other = next(k for k in SimResult._TRACK if k not in arrays)
        raise ValueError(f"{npz}: has {present[0]!r} but not {other!r} (they come together)")
    mean, cov = arrays["obs_track"], arrays["obs_track_cov"]
    n_o = mean.shape[1] if mean.ndim == 3 else None
    for k, arr, want in (("obs_track", mean, (n, n_o, 4)), ("obs_track_cov", cov, (n, n_o, 4, 4))):
        if n_o is None or arr.shape != want:
            raise ValueError(f"{npz}: array {k!r} must have shape (n, n_o, 4"
                             f"{', 4' if len(want) == 4 else ''}) with n = {n} steps, got "
                             f"{arr.shape}")
        if arr.dtype.kind not in "fiu" or not np.all(np.isfinite(arr)):
            raise ValueError(f"{npz}: array {k!r} must hold finite floats")
    for k in range(n):  # named [step][obstacle]
        check_psd_stack(f"{npz}: obs_track_cov[{k}]", cov[k], 4)


def _jsonable(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.integer, np.floating, np.bool_)):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj)}")


def _progress(total, enabled, desc):
    """A tqdm bar when enabled (default: only when stderr is a terminal)."""
    import sys

    from tqdm.auto import tqdm

    if enabled is None:
        enabled = sys.stderr.isatty()
    return tqdm(total=total, desc=desc, disable=not enabled, leave=False)


def simulate(scenario, controller: SQPController, seed=0, *, T_sim: float | None = None,
             progress: bool | None = None) -> SimResult:
    """Run one closed loop of ``controller`` on ``scenario``.

    Parameters
    ----------
    scenario : Scenario
    controller : SQPController (e.g. ProbabilisticNMPC)
        Its :class:`~pmpc_edu.mpc.formulation.Formulation` says what is in the loop: the EKF
        (``estimator``; otherwise the raw measurement, with covariance R_v when the
        formulation has covariance terms) and the disturbance observer.
    seed : int, SeedSequence or None
        Seed of the noise realisation (common random numbers across controllers).
    T_sim : float, optional
        Duration [s] (default ``scenario.T_sim``).
    progress : bool or None
        Show a progress bar (default: when stderr is a terminal).

    Returns
    -------
    SimResult
        When a step raises (the controller, the estimator) or the plant state stops being
        finite, the run stops there and the result holds the steps completed before, with
        ``meta["aborted"]`` recording the step, time, reason and traceback (no lost work; see
        :attr:`SimResult.aborted`).
    """
    seed = _check_seed(seed)
    Ts = scenario.mpc.Ts
    T_sim = scenario.T_sim if T_sim is None else T_sim
    n = number_of_steps(T_sim, Ts)
    T_sim = float(T_sim)
    if controller.scenario is not scenario and controller.scenario != scenario:
        raise ValueError(
            "controller was built for a different scenario than the one simulated "
            f"({controller.scenario.name!r} vs {scenario.name!r}, or a modified copy): build "
            "it from the same Scenario object"
        )
    if scenario.modified:  # a freshly loaded scenario was checked by the loader
        for message in scenario.consistency_issues():
            warnings.warn(message, ScenarioWarning, stacklevel=2)
    spawn_key = seed.spawn_key if isinstance(seed, np.random.SeedSequence) else ()
    d, v, entropy = noise_realisation(scenario, seed, n)
    p, nz = scenario.usv, scenario.noise
    form = controller.formulation
    controller.reset()
    tracker, e_obs = None, None
    if scenario.obstacle_noise is not None and scenario.obstacles:
        on = scenario.obstacle_noise
        tracker = ObstacleTracker(scenario.obstacles, on.position_sd, on.accel_psd,
                                  on.initial_velocity_sd)
        e_obs = obstacle_measurement_noise(scenario, entropy, n, spawn_key)
    est = scenario.estimator
    # one filter on (x, d) in place of the EKF and the observer (choice-consistent-covariance)
    joint = form.estimator and form.disturbance_observer and est.model == "joint"
    ekf = dob = None
    if joint:
        ekf = JointEKF(p, Ts, nz.W_d, nz.R_v, q_d=est.q_d, P_d0=est.P_d0, q_floor=est.q_floor)
    else:
        ekf = EKF(p, Ts, nz.W_d, nz.R_v, q_floor=est.q_floor) if form.estimator else None
        dob = DisturbanceObserver(p, Ts, est.tau_dob) if form.disturbance_observer else None
    P_meas = np.asarray(nz.R_v, float) if form.covariance else None  # without the EKF
    n_s = len(scenario.state_constraints)
    x = np.zeros((n + 1, NX))
    y = np.zeros((n + 1, NX))
    rec = {k: np.zeros((n, NX)) for k in ("x_hat", "P_hat_diag")}
    rec.update({k: np.zeros((n, NF)) for k in ("d_hat", "F", "margins_u")})
    margins_x = np.zeros((n, n_s))
    stage1 = {"X1": np.zeros((n, NX)), "U1": np.zeros((n, NF)), "sigma_x1": np.zeros((n, NX)),
              "sigma_u1": np.zeros((n, NF)), "sigma_rows1": np.zeros((n, n_s))}
    H_rows = np.array([r.h for r in scenario.state_constraints]).reshape(n_s, NX)
    n_o = len(scenario.obstacles)
    N = scenario.mpc.N
    obs1 = ({k: np.zeros((n, n_o, N, 2) if k in ("obs_normal", "obs_centre") else (n, n_o, N),
                         bool if k in ("obs_has_row", "obs_binding") else float)
             for k in SimResult._OBSTACLE_ROWS} if n_o else {})
    track = ({"obs_track": np.zeros((n, n_o, 4)), "obs_track_cov": np.zeros((n, n_o, 4, 4))}
             if tracker is not None else {})
    row_kind = None
    solve_time, wall_time = np.zeros(n), np.zeros(n)
    iterations, fallback, status = np.zeros(n, int), np.zeros(n, bool), []
    x[0] = scenario.x0
    F_prev, d_hat = np.asarray(scenario.F0, float), np.zeros(NF)
    t0 = time.perf_counter()
    aborted = None
    with _progress(n, progress, controller.mode) as bar:
        for k in range(n):
            t = k * Ts
            y[k] = x[k] + v[k]
            try:
                if joint:
                    x_hat, P_hat, d_hat = ekf.step(y[k], F_prev if k else None)
                elif ekf is not None:
                    x_hat, P_hat = ekf.step(y[k], F_prev if k else None, d_hat if k else None)
                else:
                    x_hat, P_hat = y[k], P_meas
                if dob is not None:
                    d_hat = dob.update(y[k], F_prev if k else None)
                if tracker is not None:  # noisy obstacle positions -> tracked means, covariances
                    z = np.array([ob.position_at(t) for ob in scenario.obstacles]) + e_obs[k]
                    controller.set_obstacles(tracker.update(t, z))
                    track["obs_track"][k] = np.array(tracker.z)
                    track["obs_track_cov"][k] = np.array(tracker.P)
                res = controller.step(x_hat, P_hat, d_hat if (dob is not None or joint) else None,
                                      t)
                x_next = rk4_step(x[k], res.F, d[k], p, Ts, substeps=scenario.plant_substeps)
                if not (np.all(np.isfinite(x_next)) and np.all(np.isfinite(res.F))):
                    raise FloatingPointError("the plant state or the thrust is not finite")
            except Exception as exc:  # noqa: BLE001 - last resort: keep the steps done so far
                aborted = {"step": k, "t": t,
                           "reason": "".join(traceback.format_exception_only(type(exc), exc))
                           .strip().replace("\n", " "),
                           "traceback": traceback.format_exc()}
                break
            F_prev = res.F
            x[k + 1] = x_next
            rec["x_hat"][k], rec["d_hat"][k], rec["F"][k] = x_hat, d_hat, res.F
            rec["P_hat_diag"][k] = np.diag(P_hat)[:NX] if P_hat is not None else 0.0
            rec["margins_u"][k] = res.margins_u[0]
            if n_s:
                margins_x[k] = res.margins_x[0]
            _record_stage1(stage1, k, res, H_rows)
            rows = res.obstacle_rows
            if obs1 and rows is not None and rows.has_row.shape == (n_o, N):
                row_kind = rows.kind
                for key, attr in SimResult._OBSTACLE_ROWS.items():
                    obs1[key][k] = getattr(rows, attr)
            solve_time[k], wall_time[k] = res.solve_time, res.wall_time
            iterations[k], fallback[k] = res.iterations, res.fallback
            status.append(res.status)
            bar.update()
    if aborted is not None:  # keep the k completed steps (k + 1 samples)
        n = aborted["step"]
        x, y, d = x[: n + 1], y[: n + 1], d[:n]
        rec = {key: val[:n] for key, val in rec.items()}
        margins_x, solve_time, wall_time = margins_x[:n], solve_time[:n], wall_time[:n]
        iterations, fallback = iterations[:n], fallback[:n]
        stage1 = {key: val[:n] for key, val in stage1.items()}
        obs1 = {key: val[:n] for key, val in obs1.items()}
        track = {key: val[:n] for key, val in track.items()}
    y[n] = x[n] + v[n]
    t_grid = Ts * np.arange(n + 1)
    meta = {
        "controller": controller.mode,
        "formulation": form.to_dict(),
        "tightening": controller.tightening.name,
        "eps": controller.eps,
        "obstacles": controller.obstacle_form,
        "max_iter": controller.max_iter,
        "kernels": controller.kernels.name,
        "seed": entropy,
        "scenario": scenario.name,
        "scenario_sha256": scenario.sha256,
        "config": scenario.to_dict(),
        "T_sim": T_sim,
        "obstacle_tracking": tracker is not None,
        "obstacle_rows": row_kind,
        "package_versions": package_versions(),
        "wall_time_s": time.perf_counter() - t0,
    }
    if aborted is not None:
        meta["aborted"] = aborted
    return SimResult(
        t=t_grid, x=x, y=y, x_hat=rec["x_hat"], P_hat_diag=rec["P_hat_diag"],
        d_hat=rec["d_hat"], d=d, F=rec["F"], ref=np.asarray(scenario.reference(t_grid)),
        margins_u=rec["margins_u"], margins_x=margins_x, solve_time=solve_time,
        wall_time=wall_time, iterations=iterations, fallback=fallback, status=status, meta=meta,
        **stage1, **obs1, **track,
    )


def _record_stage1(stage1: dict, k: int, res, H_rows) -> None:
    """Store the plan's stage-1 prediction of step k (mean and predicted spreads): what the
    realised x_{k+1} and F_{k+1} are compared with (:func:`pmpc_edu.metrics.stage1_records`).
    For a horizon of one step the thrust at stage 1 is not planned (NaN)."""
    stage1["X1"][k] = res.X[1]
    S1 = res.Sigma_x[1]
    stage1["sigma_x1"][k] = np.sqrt(np.clip(np.diag(S1), 0.0, None))
    stage1["sigma_rows1"][k] = np.sqrt(np.clip(np.einsum("ri,ij,rj->r", H_rows, S1, H_rows),
                                               0.0, None))
    if len(res.U) > 1:
        stage1["U1"][k] = res.U[1]
        stage1["sigma_u1"][k] = np.sqrt(np.clip(np.diag(res.Sigma_u[1]), 0.0, None))
    else:
        stage1["U1"][k] = stage1["sigma_u1"][k] = np.nan
