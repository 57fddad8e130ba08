"""Benchmark: ``fit_batch`` in 2 processes × 1 core (``jax.distributed``) against 1 process × 2 threads.

Run ``python -m benchmarks.multiprocess [--B 1024] [--calls 3] [--out PATH]`` (standalone; not part of
``python -m benchmarks``). Writes ``benchmarks/results/multiprocess.json``.

The batch is the fit benchmark's (:mod:`benchmarks.fit`): ``B`` cart-pendulum experiments, 10 s at
100 Hz, 4 free parameters and the initial state estimated, the same guess and fixed values. The
parent builds the experiments once and pickles them; each configuration runs in fresh interpreters
started by :func:`identification.distributed.launch`:

* ``1 process x 2 threads`` — one process pinned to the first two usable cores, today's default
  (``fit_batch`` cuts the batch into one part per usable core, run by a pool of threads);
* ``2 processes x 1 core`` — two processes, each pinned to one core (``os.sched_setaffinity``, as
  ``taskset -c`` does, so XLA's pools and ``fit_batch``'s workers see one core), joined by
  :func:`identification.distributed.initialize` (gloo collectives on 127.0.0.1); each fits its half
  and the all-gather gives both the full result.

Each process calls ``fit_batch`` ``calls`` times on the full batch; the first call compiles and is a
warm-up. The wall time of each public call is measured in process 0 (processes start each call
together, after a barrier; the call ends after the gather, so it waits for the slower half). fits/s =
``B / median(wall)`` over the timed calls; ``run_s`` (the program, in each process) is shown apart.
The two configurations' estimates are compared (max relative difference).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import sys
import tempfile
import time

WORKER_FLAG = "--worker"


def _worker(in_path: str, out_path: str) -> None:
    """One process of a configuration: fit the pickled batch ``calls`` times, write the timings (rank 0)."""
    distributed = None
    if int(os.environ.get("JAXLAG_NUM_PROCESSES", "1")) > 1:
        from identification import distributed

        distributed.initialize()  # before any JAX computation
    import jax
    import numpy as np

    import identification as idf
    import jaxlag

    with open(in_path, "rb") as fh:
        job = pickle.load(fh)
    cart = jaxlag.models.cart_pendulum()
    walls, runs, compiles = [], [], []
    for _ in range(job["calls"]):
        if distributed is not None:
            from jax.experimental import multihost_utils

            multihost_utils.sync_global_devices("fit_batch call")  # start together
        t0 = time.perf_counter()
        res = idf.fit_batch(cart, job["experiments"], guess=job["guess"], fixed=job["fixed"])
        walls.append(time.perf_counter() - t0)
        runs.append(res.timings["run_s"])
        compiles.append(res.timings["compile_s"])
    if jax.process_index() == 0:
        rec = {
            "processes": jax.process_count(),
            "usable_cores_per_process": jaxlag.usable_cores(),
            "workers_per_process": res.settings["workers"],
            "wall_s": walls,
            "run_s": runs,
            "compile_s": compiles,
            "converged": float(np.mean(res.converged)),
            "params": {k: np.asarray(v).tolist() for k, v in res.params.items()},
        }
        tmp = out_path + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(rec, fh)
        os.replace(tmp, out_path)


def _summary(rec: dict, B: int) -> dict:
    timed = rec["wall_s"][1:] or rec["wall_s"]
    runs = rec["run_s"][1:] or rec["run_s"]
    wall = statistics.median(timed)
    return {
        "processes": rec["processes"],
        "cores_per_process": rec["usable_cores_per_process"],
        "threads_per_process": rec["workers_per_process"],
        "wall_s_median": wall,
        "run_s_median": statistics.median(runs),
        "fits_per_s": B / wall,
        "compile_s_first": rec["compile_s"][0],
        "converged": rec["converged"],
        "wall_s": rec["wall_s"],
        "run_s": rec["run_s"],
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.multiprocess", description=__doc__.splitlines()[0])
    ap.add_argument("--B", type=int, default=1024, help="batch size (default 1024)")
    ap.add_argument("--calls", type=int, default=3, help="fit_batch calls per configuration, the first a warm-up")
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per configuration")
    here = os.path.dirname(os.path.abspath(__file__))
    ap.add_argument("--out", default=os.path.join(here, "results", "multiprocess.json"))
    args = ap.parse_args(argv)
    if args.B < 2 or args.calls < 1:
        raise SystemExit("--B must be at least 2 and --calls at least 1")

    from identification import distributed

    from . import fit as bfit
    from .common import environment, load_average, write_json

    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        raise SystemExit(f"this benchmark needs 2 usable cores, this process has {cores}")
    cart = bfit.cart_model()
    t0 = time.perf_counter()
    experiments = [bfit.experiment(cart, s) for s in range(args.B)]
    print(f"# {args.B} experiments in {time.perf_counter() - t0:.1f} s", flush=True)
    root = os.path.dirname(here)
    env = {"PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)}
    configs = {
        "1 process x 2 threads": dict(num_processes=1, cores=[cores[:2]]),
        "2 processes x 1 core": dict(num_processes=2, cores=[cores[:1], cores[1:2]]),
    }
    load_before = load_average()
    rows = {}
    with tempfile.TemporaryDirectory() as d:
        job = os.path.join(d, "job.pkl")
        with open(job, "wb") as fh:
            pickle.dump({"experiments": experiments, "guess": bfit.GUESS, "fixed": bfit.FIXED, "calls": args.calls}, fh)
        params = {}
        for name, cfg in configs.items():
            out = os.path.join(d, f"{len(rows)}.json")
            procs = distributed.launch(
                ["-m", "benchmarks.multiprocess", WORKER_FLAG, job, out],
                cfg["num_processes"],
                cores=cfg["cores"],
                env=env,
                timeout=args.timeout,
            )
            for i, p in enumerate(procs):
                if p.returncode != 0:
                    raise RuntimeError(f"{name}: process {i} failed ({p.returncode}):\n{p.stderr[-4000:]}")
            with open(out) as fh:
                rec = json.load(fh)
            params[name] = rec.pop("params")
            rows[name] = _summary(rec, args.B)
            r = rows[name]
            print(
                f"# {name}: {r['fits_per_s']:.1f} fits/s (wall median {r['wall_s_median']:.2f} s, run "
                f"{r['run_s_median']:.2f} s, first compile {r['compile_s_first']:.2f} s)",
                flush=True,
            )
    a, b = (params[n] for n in configs)
    max_rel = max(abs(x - y) / abs(y) for k in a for x, y in zip(a[k], b[k], strict=True))
    one, two = (rows[n]["fits_per_s"] for n in configs)
    doc = {
        "benchmark": "fit_batch: 2 processes x 1 core (jax.distributed, gloo) vs 1 process x 2 threads",
        "B": args.B,
        "calls": args.calls,
        "problem": "benchmarks.fit experiments (10 s at 100 Hz, initial state estimated), benchmarks.fit GUESS/FIXED",
        "configurations": rows,
        "ratio_2proc_over_1proc": two / one,
        "max_rel_param_difference": max_rel,
        "load_average_before": load_before,
        "load_average_after": load_average(),
        "environment": environment(),
    }
    write_json(args.out, doc)
    print(f"# 2 processes / 1 process: {two / one:.2f}x; params agree to {max_rel:.1e}; wrote {args.out}")
    return doc


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == WORKER_FLAG:
        _worker(sys.argv[2], sys.argv[3])
    else:
        main()
