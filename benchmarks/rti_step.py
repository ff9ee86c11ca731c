"""The real-time-iteration step of the paper problem, alone: step, QP call and the rest
(issue 12; not a test).

``pmpc-edu bench`` steps several controllers and both CasADi solvers at every state of one
loop, which is what makes its ratios like for like but also leaves each controller's step with
cold caches. This script runs one controller (one backend) through the seeded paper loop and
reports the process-CPU medians of its step, of the backend's solve call inside it, and of
their difference (the work outside the QP). To compare two checkouts, run it under each:

    python benchmarks/rti_step.py --backend piqp
    PYTHONPATH=/path/to/other/checkout python benchmarks/rti_step.py --backend piqp
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import warnings

import numpy as np

import pmpc_edu
from pmpc_edu.bench import TimedBackend
from pmpc_edu.controller import ProbabilisticNMPC
from pmpc_edu.mpc.backends import make_backend
from pmpc_edu.scenarios import load
from pmpc_edu.simulate import simulate


class _Stepped(ProbabilisticNMPC):
    """The controller, recording the process CPU time of each step."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.cpu = []

    def step(self, x_hat, P_hat=None, d_hat=None, t=0.0):
        c0 = time.process_time()
        out = super().step(x_hat, P_hat, d_hat, t)
        self.cpu.append(time.process_time() - c0)
        return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", default="clarabel")
    ap.add_argument("--N", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated time (default 20)")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    sc = load("paper")
    sc = sc.replace(mpc=dataclasses.replace(sc.mpc, N=args.N))
    backend = TimedBackend(make_backend(args.backend))
    ctrl = _Stepped(sc, max_iter=1, backend=backend)
    simulate(sc, ctrl, 0, T_sim=args.seconds, progress=False)
    step, qp = np.array(ctrl.cpu[5:]), np.array(backend.cpu[5:])  # one QP per RTI step
    print(f"{pmpc_edu.__file__}: N = {args.N}, {args.backend}, {step.size} steps (CPU medians)")
    print(f"  step {1e3 * np.median(step):.3f} ms   QP call {1e3 * np.median(qp):.3f} ms   "
          f"outside {1e3 * np.median(step - qp):.3f} ms")


if __name__ == "__main__":
    main()
