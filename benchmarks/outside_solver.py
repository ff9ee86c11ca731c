"""Time of one SQP iteration outside the QP solver, per stage (issue 12, item 2; not a test).

A seeded closed loop of the paper scenario (probabilistic controller, one SQP iteration per
step, Clarabel) records the inputs of every step: ``(x_hat, P_hat, d_hat, t)``, the previous
thrust and plan, and the QP's solution. Then the same steps are replayed ``--repeats`` times
with a backend that hands back the recorded solution, so every replayed step does exactly the
work of the real one except the QP call: its wall time is the time outside the solver. The
stage times are the step's own ``StepResult.timings`` (linearise, covariance, parameters); "rest"
is the remainder of the step (estimate checks, reference preview, VO test, trial rollout, merit,
result). ``outside_cpu`` is the replayed step's process CPU time: on a loaded machine a
step of a millisecond or two is often descheduled once or more (a few ms each), which the wall
time of the whole step (``outside``) then includes; the short parts rarely are.

    python benchmarks/outside_solver.py [--N 20] [--steps 40] [--repeats 5] [--json OUT]
        [--kernels numpy|numba]
    PYTHONHASHSEED=0 valgrind --tool=callgrind --callgrind-out-file=cg.R.out \
        python benchmarks/outside_solver.py --steps 15 --repeats R --count-only

``--count-only`` prints nothing but the number of replayed steps. Instructions per replayed
step (independent of the machine's load) = (callgrind's total with ``--repeats 2`` minus the
total with ``--repeats 0``, which does everything but the replays) / the number printed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
import warnings

import numpy as np

from pmpc_edu.compiled import KERNELS
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.mpc.backends import QPBackend
from pmpc_edu.scenarios import load
from pmpc_edu.simulate import simulate

PARTS = ("linearise", "covariance", "parameters", "rest", "outside", "outside_cpu")


class _Recorder(ProbabilisticNMPC):
    """The controller, keeping the inputs and warm start of every step."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.calls = []

    def step(self, x_hat, P_hat=None, d_hat=None, t=0.0):
        before = (self.F_prev.copy(), None if self.U_prev is None else self.U_prev.copy())
        out = super().step(x_hat, P_hat, d_hat, t)
        self.calls.append((np.array(x_hat), np.array(P_hat), np.array(d_hat), float(t), before))
        return out


class _Tape(QPBackend):
    """Wraps a backend; records its solutions, or hands them back in order (``replay``)."""

    name = "tape"

    def __init__(self, inner):
        super().__init__()
        self.inner, self.tape, self.pos, self.replay = inner, [], 0, False

    def solve(self, subproblem):
        if self.replay:
            out = self.tape[self.pos]
            self.pos += 1
            return out
        out = self.inner.solve(subproblem)
        self.tape.append(out)
        return out


def record(N: int, steps: int, seed: int = 0, kernels: str = "numpy"):
    """A closed loop of ``steps`` steps; returns the controller (its backend set to replay)."""
    sc = load("paper")
    sc = sc.replace(mpc=dataclasses.replace(sc.mpc, N=N))
    ctrl = _Recorder(sc, kernels=kernels)
    ctrl.backend = tape = _Tape(ctrl.backend)
    simulate(sc, ctrl, seed=seed, T_sim=steps * sc.mpc.Ts, progress=False)
    tape.replay = True
    return ctrl


def replay(ctrl, skip: int = 5) -> dict:
    """Replay every recorded step after the first ``skip``; per-part times [s] per step."""
    tape = ctrl.backend
    tape.pos = 0
    times = {k: [] for k in PARTS}
    for i, (x_hat, P_hat, d_hat, t, (F_prev, U_prev)) in enumerate(ctrl.calls):
        ctrl.reset(F_prev, U_prev)
        if i < skip:
            tape.pos += 1  # one QP per step (max_iter = 1)
            continue
        tic, cpu = time.perf_counter(), time.process_time()
        res = ProbabilisticNMPC.step(ctrl, x_hat, P_hat, d_hat, t)  # not recorded again
        wall, cpu = time.perf_counter() - tic, time.process_time() - cpu
        times["outside_cpu"].append(cpu)  # the replayed solve call costs ~1 us
        tm = res.timings
        for key in PARTS[:3]:
            times[key].append(tm[key])
        outside = wall - tm["solve_wall"]
        times["outside"].append(outside)
        times["rest"].append(outside - sum(tm[key] for key in PARTS[:3]))
    return times


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", type=int, default=20)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default=None)
    ap.add_argument("--count-only", action="store_true")
    ap.add_argument("--kernels", default="numpy", choices=KERNELS,
                    help="the controller's kernels (pmpc_edu.compiled.kernel_set)")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", RuntimeWarning)
    ctrl = record(args.N, args.steps, kernels=args.kernels)
    rounds = [replay(ctrl) for _ in range(args.repeats)]
    if args.count_only:
        print(sum(len(r["outside"]) for r in rounds))
        return 0
    med = {k: [1e3 * float(np.median(r[k])) for r in rounds] for k in PARTS}
    print(f"N = {args.N}, kernels {args.kernels}, {len(rounds[0]['outside'])} steps x "
          f"{args.repeats} rounds "
          "(ms per SQP iteration, median per round; median of rounds)")
    for k in PARTS:
        print(f"{k:>11}: {np.median(med[k]):6.3f}   " + " ".join(f"{v:.3f}" for v in med[k]))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"N": args.N, "kernels": args.kernels,
                       "ms": {k: float(np.median(v)) for k, v in med.items()},
                       "rounds_ms": med}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
