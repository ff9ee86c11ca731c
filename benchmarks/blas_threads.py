"""Per-step time of the fast path with BLAS/OpenMP threads = 1 versus the default.

    /tmp/venv/bin/python benchmarks/blas_threads.py [--steps K] [--repeats R]

Thread counts are fixed when numpy loads OpenBLAS, so each setting runs in a fresh process
(``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS`` all set, or all unset).
Settings alternate over ``repeats`` rounds so a change of machine load hits both alike.
Writes ``benchmarks/results/blas_threads.json``.
"""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
CHILD = (
    "import json, sys; from pmpc_edu.bench import time_steps; "
    "print(json.dumps({N: time_steps(int(N), int(sys.argv[2])) for N in sys.argv[1].split(',')}))"
)


def run(threads, horizons, steps):
    env = {k: v for k, v in os.environ.items() if k not in VARS}
    if threads is not None:
        env.update({k: str(threads) for k in VARS})
    out = subprocess.run([sys.executable, "-c", CHILD, horizons, str(steps)], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--horizons", default="20,40,60")
    a = ap.parse_args()
    rows = {"default": [], "1": []}
    for _ in range(a.repeats):
        for label, threads in (("default", None), ("1", 1)):
            rows[label].append(run(threads, a.horizons, a.steps))
    result = {"steps": a.steps, "repeats": a.repeats, "cpu_count": os.cpu_count(),
              "load_average_end": list(os.getloadavg()), "runs": rows}
    path = Path(__file__).parent / "results" / "blas_threads.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(result, indent=1))
    print("| N | threads | median step wall ms, per run | median step CPU ms, per run |")
    print("|---|---|---|---|")
    for N in a.horizons.split(","):
        for label in rows:
            wall = ", ".join(f"{r[N]['wall_ms']['median']:.1f}" for r in rows[label])
            cpu = ", ".join(f"{r[N]['cpu_ms']['median']:.1f}" for r in rows[label])
            print(f"| {N} | {label} | {wall} | {cpu} |")
