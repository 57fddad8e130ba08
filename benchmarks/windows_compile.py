"""Compile time of a windowed fit: windows as a list of experiments against the same windows as shooting
segments of one record (issue 16: 12.2 s against 2.0 s for 17 windows, because ``make_residual`` traced
each experiment's simulation separately; equal experiments are now vmapped, one trace per layout).

``python -m benchmarks.windows_compile [--windows 17] [--repeats 3]`` runs each case in a fresh process
(no shared trace or compile cache) and prints the median ``compile_s`` and the compile count of each.
Not part of ``python -m benchmarks``; the numbers go in the maintainer's report, not in a test.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

CASE = r"""
import json, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import identification as idf, jaxlag
from identification._program import compile_count

case, W = sys.argv[1], int(sys.argv[2])
cart = jaxlag.models.cart_pendulum()
rec = idf.synthetic_experiment(cart, cart.defaults, duration=float(W), rate=50.0, noise=1e-3, seed=0)
kw = dict(guess={"m1": 1.2, "m2": 0.45, "k": 22.0, "b": 0.25}, fixed={"l": 0.8, "g": 9.81})
t = np.asarray(rec.t)
if case == "experiments":
    data = []
    for s in range(W):
        sl = slice(50 * s, 50 * s + 51)
        data.append(idf.Experiment(t=t[sl] - t[sl][0],
                                   observations={k: np.asarray(v)[sl] for k, v in rec.observations.items()},
                                   inputs={k: np.asarray(v)[sl] for k, v in rec.inputs.items()}))
    extra = {}
else:
    data, extra = rec, {"shooting": idf.MultipleShooting(segments=W, polish=False)}
c0 = compile_count()
t0 = time.perf_counter()
res = idf.fit(cart, data, **kw, **extra)
wall = time.perf_counter() - t0
print(json.dumps({"compile_s": res.timings["compile_s"], "run_s": res.timings["run_s"], "wall_s": wall,
                  "compilations": compile_count() - c0, "converged": bool(res.converged),
                  "m1": res.params["m1"]}))
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.windows_compile", description=__doc__.split("\n")[0])
    ap.add_argument("--windows", type=int, default=17, help="number of 1 s windows (default 17)")
    ap.add_argument("--repeats", type=int, default=3, help="fresh processes per case (default 3)")
    a = ap.parse_args(argv)
    out = {}
    for case in ("segments", "experiments"):
        runs = []
        for _ in range(a.repeats):
            p = subprocess.run(
                [sys.executable, "-c", CASE, case, str(a.windows)], capture_output=True, text=True, check=True
            )
            runs.append(json.loads(p.stdout.strip().splitlines()[-1]))
        out[case] = {
            "compile_s_median": statistics.median(r["compile_s"] for r in runs),
            "compile_s": [round(r["compile_s"], 3) for r in runs],
            "run_s_median": statistics.median(r["run_s"] for r in runs),
            "compilations": runs[0]["compilations"],
            "converged": all(r["converged"] for r in runs),
        }
        print(case, json.dumps(out[case]), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
