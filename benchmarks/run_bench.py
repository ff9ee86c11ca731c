"""Run ``pmpc-edu bench`` for N = 20, 40, 60 and write ``benchmarks/results/bench.json``.

    /tmp/venv/bin/python benchmarks/run_bench.py [--steps K]

Same as ``pmpc-edu bench --horizons 20,40,60 --steps K --json benchmarks/results/bench.json``.
"""

import argparse
import sys
from pathlib import Path

from pmpc_edu.bench import format_table, run_bench

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--horizons", default="20,40,60")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench.json"))
    a = ap.parse_args()
    res = run_bench(a.horizons, a.steps, a.out, progress=lambda m: print(m, file=sys.stderr))
    print(format_table(res))
    for N, r in res["horizons"].items():
        for name, why in r.get("skipped", {}).items():
            print(f"N = {N}: {name} skipped: {why}", file=sys.stderr)
    print(f"wall {res['meta']['wall_time_s']:.1f} s, load average "
          f"{res['meta']['load_average_start']} -> {res['meta']['load_average_end']}")
