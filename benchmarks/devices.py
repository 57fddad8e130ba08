"""``fit_batch`` on every CPU core: the worker that :mod:`benchmarks.fit` starts in a new interpreter.

``python -m benchmarks.devices IN.pkl OUT.json``. A JAX process sees one CPU device unless told
otherwise before its first computation, and on one device XLA runs the batched fit on one core. This
worker calls :func:`jaxlag.use_cpu_devices` right after importing jaxlag (one device per usable core),
so :func:`identification.fit_batch` shards its batch over the devices, and times it exactly as the
main process does (:func:`benchmarks.fit.run`): per batch size ``B``, ``calls[B]`` calls of
``fit_batch`` on the first ``B`` experiments; the first call compiles and is the warm-up when there
are more; fits/s = ``B / median(run_s)`` of the others.

``IN.pkl`` holds ``{"experiments": [...], "sizes": [...], "calls": {B: n}, "guess": {...}, "fixed": {...}}``
(the main process's own experiments, so no simulation is compiled here); ``OUT.json`` receives the
device count, the JAX flags and per ``B`` the same record as the main process's ``fit_batch`` entry
plus the estimates (to compare with the one-device fits).
"""

from __future__ import annotations

import jaxlag

N_DEVICES = jaxlag.use_cpu_devices()  # before any JAX computation: one CPU device per usable core

import pickle  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import identification as idf  # noqa: E402

from .common import jax_flags, load_average, write_json  # noqa: E402


def measure(experiments, sizes, calls, guess, fixed, log=print) -> dict:
    cart = jaxlag.models.cart_pendulum()
    out = {}
    for B in sizes:
        recs = []
        for _ in range(int(calls.get(B, 1))):
            res = idf.fit_batch(cart, experiments[:B], guess=guess, fixed=fixed, method="lm")
            recs.append(
                {
                    "compile_s": res.timings["compile_s"],
                    "run_s": res.timings["run_s"],
                    "converged": float(np.mean(res.converged)),
                    "iterations_median": float(np.median(res.iterations)),
                    "iterations_max": int(np.max(res.iterations)),
                    "devices": int(res.settings["devices"]),
                    "settings": {k: res.settings.get(k) for k in ("sensitivity", "chunk", "devices")},
                }
            )
            tm = res.timings
            log(f"#   {N_DEVICES} devices, B={B}: compile {tm['compile_s']:.2f} s, run {tm['run_s']:.2f} s")
        timed = recs[1:] or recs
        run_s = statistics.median(c["run_s"] for c in timed)
        out[B] = {
            "B": B,
            "run_s": run_s,
            "fits_per_s": B / run_s,
            "compile_s": recs[0]["compile_s"],
            "recompile_s_max": max((c["compile_s"] for c in recs[1:]), default=None),
            "converged": recs[-1]["converged"],
            "iterations_median": recs[-1]["iterations_median"],
            "iterations_max": recs[-1]["iterations_max"],
            "devices": recs[-1]["devices"],
            "calls": recs,
            "params": {k: np.asarray(v).tolist() for k, v in res.params.items()},
        }
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    src, dst = argv
    t0 = time.perf_counter()
    with open(src, "rb") as fh:
        job = pickle.load(fh)
    log = lambda m: print(m, file=sys.stderr, flush=True)
    doc = {"devices": N_DEVICES, "jax_flags": jax_flags(), "load_average_start": load_average()}
    doc["batch"] = measure(job["experiments"], job["sizes"], job["calls"], job["guess"], job["fixed"], log)
    doc.update(wall_s=time.perf_counter() - t0, load_average_end=load_average())
    write_json(dst, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
