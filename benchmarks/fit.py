"""Benchmark: identifying the cart-pendulum's parameters, identification.fit against scipy+numba and plain JAX.

Run ``python -m benchmarks.fit [--quick]``.

Problem
-------
4 free parameters (``m1, m2, k, b``; ``l = 0.8``, ``g = 9.81`` fixed) and the unknown initial state
from 1001 samples of ``x`` and ``θ``: ``identification.synthetic_experiment(cart, cart.defaults,
duration=10.0, rate=100.0, noise=1e-3, seed=s)``, guess ``{"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21}``.

Figures
-------
* **single fit** (``identification.fit``, methods ``lm``, ``gd``, ``adam``): compile time
  (``res.timings["compile_s"]`` of the first call), fit time (median of ``res.timings["run_s"]``
  over fits of new data of the same shapes, which do not recompile; the compiling call is the
  warm-up and is not counted), iterations, convergence, and the largest relative parameter error
  against the LM optimum of the same data and against the truth;
* **peers, same data and guess**: ``scipy.optimize.least_squares`` (MINPACK ``lm``, finite-difference
  Jacobian) over a numba-compiled RK4 residual of the closed-form EOM, estimating the same 8 unknowns
  (4 log-parameters and the initial state); and a naive plain-JAX Levenberg–Marquardt (what a user
  would write: ``jax.jacfwd`` of a residual on the closed-form ``lax.scan`` RK4, ``jnp.linalg.solve``,
  ``(JᵀJ + λI) δ = -Jᵀr``, ``λ₀ = 1e-3``, ×10 / ÷10), jitted;
* **batch throughput**: ``identification.fit_batch`` at B = 256 and 1024 (quick: 64 and 256) in fits
  per second (``B / res.timings["run_s"]``) with the fraction converged and its compile time; the naive
  JAX LM vmapped at the same B; a Python loop of scipy+numba fits (a few timed, extrapolated).

The quick run skips GD and Adam (a single Adam fit runs for tens of seconds on 2 cores) and the naive
JAX LM.
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import identification as idf
import jaxlag
from identification.residuals import initial_state_guess

from . import closed_form as cf
from .common import (
    Target,
    compile_jax,
    environment,
    finish,
    fmt_time,
    log,
    md_table,
    optional_import,
    section,
    targets_table,
    time_interleaved,
    wait_for_load,
)

NAME = "fit"
GUESS = {"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21}
FIXED = {"l": 0.8, "g": 9.81}
FREE = ("m1", "m2", "k", "b")
DURATION, RATE, NOISE = 10.0, 100.0, 1e-3

# seeds: fits per method (the first, compiling call is the warm-up); batch_calls: fit_batch calls per B
FULL = {"seeds": {"lm": 7, "gd": 2, "adam": 2}, "peer_seeds": 7, "batch_sizes": (256, 1024),
        "batch_calls": {256: 3, 1024: 2}, "loop_fits": 24, "naive": True, "naive_batch_sizes": ()}
QUICK = {"seeds": {"lm": 3}, "peer_seeds": 3, "batch_sizes": (64, 256), "batch_calls": {}, "loop_fits": 8,
         "naive": False, "naive_batch_sizes": ()}


def experiment(cart, seed: int):
    return idf.synthetic_experiment(cart, cart.defaults, duration=DURATION, rate=RATE, noise=NOISE, seed=seed)


def rel_err(p: dict, ref: dict) -> float:
    return max(abs(float(p[k]) - float(ref[k])) / abs(float(ref[k])) for k in FREE)


def arrays(cart, e):
    """``t, y (N, 2), F1 (N,), z0 (8,)``: the data and the same starting point identification uses."""
    a = e.arrays(cart)
    x0 = initial_state_guess(a, cart.n)
    z0 = np.concatenate([np.log([GUESS[k] for k in FREE]), x0])
    return (np.ascontiguousarray(a["t"]), np.ascontiguousarray(a["y"]), np.ascontiguousarray(a["u"][:, 0]), z0)


# ---------------------------------------------------------------------- peer 1: scipy + numba
class ScipyNumba:
    def __init__(self, numba):
        from scipy.optimize import least_squares

        self.least_squares = least_squares
        t0 = time.perf_counter()
        self.k = cf.build_numba(numba)
        self._res = self.k["residual"]
        N = 11          # compile on a tiny problem (same argument types as the real one)
        self._res(np.zeros(8), np.zeros(N), np.full(N - 1, 0.1), np.zeros((N, 2)), 0.8, 9.81, np.empty((N, 2)))
        self.build_s = time.perf_counter() - t0

    def fit(self, t, y, F, z0) -> dict[str, Any]:
        hs = np.diff(t)
        out = np.empty_like(y)
        fun = lambda z: self._res(z, F, hs, y, FIXED["l"], FIXED["g"], out)
        t0 = time.perf_counter()
        sol = self.least_squares(fun, z0, method="lm", ftol=1e-12, xtol=1e-12, gtol=1e-12)
        dt = time.perf_counter() - t0
        p = dict(zip(FREE, np.exp(sol.x[:4]), strict=True))
        return {"seconds": dt, "params": p, "converged": bool(sol.success), "nfev": int(sol.nfev),
                "njev": None if sol.njev is None else int(sol.njev),
                "status": int(sol.status), "cost": float(sol.cost)}


# ---------------------------------------------------------------------- peer 2: naive plain-JAX LM
def naive_lm_program(ts, max_iter: int = 100, damping: float = 1e-3, ftol: float = 1e-12, xtol: float = 1e-10):
    """``fit(z0, y, F) -> (z, cost, iterations, converged)``: textbook LM in one ``lax.while_loop``."""
    ts = jnp.asarray(ts)

    def residual(z, y, F):
        p = {"m1": jnp.exp(z[0]), "m2": jnp.exp(z[1]), "k": jnp.exp(z[2]), "b": jnp.exp(z[3]), **FIXED}
        q = cf.jax_positions(p, z[4:6], z[6:8], F, ts, state="vector")
        return (y - q).ravel()

    def fit(z0, y, F):
        fun = lambda z: residual(z, y, F)
        r0 = fun(z0)
        c0 = 0.5 * r0 @ r0

        def cond(c):
            z, lam, cost, it, done = c
            return (~done) & (it < max_iter)

        def body(c):
            z, lam, cost, it, done = c
            r = fun(z)
            J = jax.jacfwd(fun)(z)
            A = J.T @ J
            g = J.T @ r
            delta = jnp.linalg.solve(A + lam * jnp.eye(z.shape[0]), -g)
            r_new = fun(z + delta)
            cost_new = 0.5 * r_new @ r_new
            accept = jnp.isfinite(cost_new) & (cost_new < cost)
            small = accept & ((cost - cost_new <= ftol * cost) |
                              (jnp.linalg.norm(delta) <= xtol * (jnp.linalg.norm(z) + xtol)))
            z = jnp.where(accept, z + delta, z)
            lam = jnp.where(accept, lam / 10.0, lam * 10.0)
            return z, lam, jnp.where(accept, cost_new, cost), it + 1, small | (lam > 1e16)

        z, lam, cost, it, done = jax.lax.while_loop(cond, body, (z0, jnp.asarray(damping), c0, 0, False))
        return z, cost, it, done & (lam <= 1e16)

    return fit


def _params_from_z(z) -> dict[str, float]:
    z = np.asarray(z)
    return dict(zip(FREE, np.exp(z[..., :4]).T, strict=True)) if z.ndim > 1 else \
        {k: float(np.exp(z[i])) for i, k in enumerate(FREE)}


# ---------------------------------------------------------------------- the run
def run(quick: bool = False, write: bool = True, settings: dict | None = None) -> dict[str, Any]:
    t_start = time.perf_counter()
    doc = environment()
    cfg = dict(QUICK if quick else FULL, **(settings or {}))
    doc.update(name=NAME, quick=quick, settings={k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.items()},
               problem={"model": "cart_pendulum", "free": list(FREE), "fixed": FIXED, "guess": GUESS,
                        "truth": {k: jaxlag.models.cart_pendulum().defaults[k] for k in FREE},
                        "data": f"synthetic_experiment(duration={DURATION}, rate={RATE}, noise={NOISE}), x and theta",
                        "unknowns": "4 log-parameters + initial state (x, theta, x_dot, theta_dot)"})
    notes: list[str] = []
    cart = jaxlag.models.cart_pendulum()
    truth = {k: cart.defaults[k] for k in FREE}
    seeds_by_method = cfg["seeds"]
    n_seeds = max(max(seeds_by_method.values()), cfg["peer_seeds"])
    log(f"generating {n_seeds} experiments ...")
    exps = [experiment(cart, s) for s in range(n_seeds)]
    if quick:
        notes.append("quick run: GD and Adam skipped (one Adam fit runs for tens of seconds)")

    # ---------------- single fits, identification.fit
    single: dict[str, dict[str, Any]] = {}
    per_seed: dict[str, list[dict[str, Any]]] = {m: [] for m in seeds_by_method}
    for m in seeds_by_method:                  # first calls (compile) of every method
        log(f"fit method={m}: first call (compile) ...")
        res = idf.fit(cart, exps[0], guess=GUESS, fixed=FIXED, method=m)
        single[m] = {"compile_s": res.timings["compile_s"], "first_run_s": res.timings["run_s"]}
        per_seed[m].append(_fit_record(res, 0))
    for s in range(1, n_seeds):                # then the timed fits, interleaved by seed
        for m, k in seeds_by_method.items():
            if s < k:
                res = idf.fit(cart, exps[s], guess=GUESS, fixed=FIXED, method=m)
                per_seed[m].append(_fit_record(res, s))
    lm_opt = {r["seed"]: r["params"] for r in per_seed["lm"]}
    for m, recs in per_seed.items():
        for r in recs:
            r["rel_err_vs_lm"] = rel_err(r["params"], lm_opt[r["seed"]]) if r["seed"] in lm_opt else None
            r["rel_err_vs_truth"] = rel_err(r["params"], truth)
        timed = [r["run_s"] for r in recs[1:]] or [recs[0]["run_s"]]
        if len(recs) == 1:
            notes.append(f"{m}: only one fit, its run_s (right after compile) is reported")
        single[m].update(
            run_s=statistics.median(timed), run_s_samples=timed,
            recompile_s_max=max((r["compile_s"] for r in recs[1:]), default=None),
            iterations=statistics.median(r["iterations"] for r in recs),
            converged=sum(r["converged"] for r in recs) / len(recs),
            rel_err_vs_lm_max=max((r["rel_err_vs_lm"] for r in recs if r["rel_err_vs_lm"] is not None), default=None),
            rel_err_vs_truth_max=max(r["rel_err_vs_truth"] for r in recs), fits=recs)

    # ---------------- peers on the same data
    peers: dict[str, dict[str, Any]] = {}
    numba = optional_import("numba")
    sn = None
    if numba is None:
        notes.append("numba is not importable: the scipy+numba peer is skipped")
    else:
        log("scipy + numba: building the residual ...")
        sn = ScipyNumba(numba)
        recs = []
        for s in range(cfg["peer_seeds"] + 1):       # seed 0 twice: the first call is the warm-up
            e = exps[s % cfg["peer_seeds"]]
            out = sn.fit(*arrays(cart, e))
            out["seed"] = s % cfg["peer_seeds"]
            recs.append(out)
        recs = recs[1:]
        peers["scipy least_squares lm + numba RK4"] = _peer_summary(recs, lm_opt, truth, build_s=sn.build_s)

    t, y0_, F0_, z00 = arrays(cart, exps[0])
    prog = naive_lm_program(t)
    if cfg["naive"]:
        log("naive JAX LM: compile ...")
        c1 = compile_jax(prog, jnp.asarray(z00), jnp.asarray(y0_), jnp.asarray(F0_))
    else:
        notes.append("quick run: the naive JAX LM peer is skipped")
    recs = []
    for s in range(cfg["peer_seeds"] + 1 if cfg["naive"] else 0):
        _, y, F, z0 = arrays(cart, exps[s % cfg["peer_seeds"]])
        args = (jnp.asarray(z0), jnp.asarray(y), jnp.asarray(F))
        t0 = time.perf_counter()
        z, cost, it, conv = jax.block_until_ready(c1.call(*args))
        dt = time.perf_counter() - t0
        recs.append({"seed": s % cfg["peer_seeds"], "seconds": dt, "params": _params_from_z(z),
                     "converged": bool(conv), "iterations": int(it), "cost": float(cost)})
    if cfg["naive"]:
        peers["naive JAX LM (jit, closed-form RK4)"] = _peer_summary(recs[1:], lm_opt, truth, compile_s=c1.total_s)

    # ---------------- batch throughput
    batch: dict[int, dict[str, Any]] = {}
    sizes = tuple(cfg["batch_sizes"])
    Bmax = max(sizes)
    log(f"generating {Bmax} experiments for the batch ...")
    bexps = [experiment(cart, 1000 + i) for i in range(Bmax)]
    barr = [arrays(cart, e) for e in bexps]
    for B in sizes:
        log(f"fit_batch B={B} ...")
        calls = []
        for _ in range(cfg["batch_calls"].get(B, 1)):
            res = idf.fit_batch(cart, bexps[:B], guess=GUESS, fixed=FIXED, method="lm")
            calls.append({"compile_s": res.timings["compile_s"], "run_s": res.timings["run_s"],
                          "converged": float(np.mean(res.converged)),
                          "iterations_median": float(np.median(res.iterations)),
                          "iterations_max": int(np.max(res.iterations))})
        timed = calls[1:] or calls        # the first (compiling) call is the warm-up when there are more
        run_s = statistics.median(c["run_s"] for c in timed)
        if len(calls) == 1:
            notes.append(f"fit_batch B={B}: one call only; its run_s (right after compiling) is reported")
        est = {k: np.asarray(v) for k, v in res.params.items()}
        entry = {"fit_batch": {"B": B, "run_s": run_s, "fits_per_s": B / run_s,
                               "compile_s": calls[0]["compile_s"],
                               "recompile_s_max": max((c["compile_s"] for c in calls[1:]), default=None),
                               "converged": calls[-1]["converged"],
                               "iterations_median": calls[-1]["iterations_median"],
                               "iterations_max": calls[-1]["iterations_max"], "calls": calls}}
        if B in cfg["naive_batch_sizes"]:
            entry["naive_jax_lm"] = _naive_batch(prog, barr[:B], est, budget=10.0)
        batch[B] = entry
    if sn is not None:
        n = cfg["loop_fits"]
        log(f"scipy + numba: a Python loop of {n} fits ...")
        t0 = time.perf_counter()
        conv = [sn.fit(*barr[i])["converged"] for i in range(n)]
        dt = time.perf_counter() - t0
        doc["scipy_numba_loop"] = {"fits_timed": n, "seconds": dt, "fits_per_s": n / dt,
                                   "converged": float(np.mean(conv)),
                                   "note": "serial loop; fits/s extrapolated to any B (cost is linear in B)"}
    doc.update(single=single, peers=peers, batch=batch, notes=notes)
    doc["targets"] = targets(doc)
    doc["tables"] = tables(doc)
    return finish(doc, NAME, t_start, write)


def _naive_batch(prog, arrs, est, budget: float) -> dict[str, Any]:
    """The naive JAX LM, vmapped over the batch: compile, time (median), agreement with fit_batch."""
    Z0 = jnp.asarray(np.stack([a[3] for a in arrs]))
    Y = jnp.asarray(np.stack([a[1] for a in arrs]))
    FF = jnp.asarray(np.stack([a[2] for a in arrs]))
    B = Z0.shape[0]
    cb = compile_jax(jax.vmap(prog), Z0, Y, FF)
    holder = {}
    tm = time_interleaved({"naive": lambda: holder.update(out=jax.block_until_ready(cb.call(Z0, Y, FF)))},
                          repeats=3, min_repeats=1, min_time=0.0, budget=budget)["naive"]
    z, cost, it, conv = holder["out"]
    pn = _params_from_z(z)
    agree = np.max(np.stack([np.abs(pn[k] - est[k]) / np.abs(est[k]) for k in FREE]), axis=0)
    return {"B": B, "run_s": tm.median, "fits_per_s": B / tm.median, "compile_s": cb.total_s,
            "converged": float(np.mean(np.asarray(conv))), "timing": tm,
            "iterations_median": float(np.median(np.asarray(it))), "iterations_max": int(np.max(np.asarray(it))),
            "frac_within_1e-6_of_fit_batch": float(np.mean(agree <= 1e-6))}


def _fit_record(res, seed: int) -> dict[str, Any]:
    return {"seed": seed, "compile_s": res.timings["compile_s"], "run_s": res.timings["run_s"],
            "iterations": int(res.iterations), "converged": bool(res.converged), "reason": res.reason,
            "params": dict(res.params), "cost": float(res.cost)}


def _peer_summary(recs, lm_opt, truth, **extra) -> dict[str, Any]:
    for r in recs:
        r["rel_err_vs_lm"] = rel_err(r["params"], lm_opt[r["seed"]]) if r["seed"] in lm_opt else None
        r["rel_err_vs_truth"] = rel_err(r["params"], truth)
    return {"seconds": statistics.median(r["seconds"] for r in recs), "samples": [r["seconds"] for r in recs],
            "converged": sum(r["converged"] for r in recs) / len(recs),
            "rel_err_vs_lm_max": max((r["rel_err_vs_lm"] for r in recs if r["rel_err_vs_lm"] is not None),
                                     default=None),
            "rel_err_vs_truth_max": max(r["rel_err_vs_truth"] for r in recs), "fits": recs, **extra}


def targets(doc) -> list[Target]:
    t: list[Target] = []
    lm = doc["single"]["lm"]
    sp = doc["peers"].get("scipy least_squares lm + numba RK4")
    run_ms = lm["run_s"] * 1e3
    faster = None if sp is None else lm["run_s"] < sp["seconds"]
    t.append(Target("one LM fit", "≤ 10 ms and faster than scipy+numba",
                    f"{run_ms:.1f} ms; scipy+numba {sp['seconds'] * 1e3:.1f} ms" if sp else f"{run_ms:.1f} ms",
                    (sp["seconds"] / lm["run_s"]) if sp else None, (run_ms <= 10.0) and (faster is not False),
                    "ratio = scipy+numba time / LM time (> 1: LM faster)"))
    c = lm["compile_s"]
    t.append(Target("fit compile", "≤ 2 s", f"{c:.2f} s", c / 2.0, c <= 2.0, "LM, first call; ratio = measured / goal"))
    Bs = sorted(doc["batch"])
    B = 1024 if 1024 in doc["batch"] else Bs[-1]
    fb = doc["batch"][B]["fit_batch"]
    ok = fb["fits_per_s"] >= 300.0 and fb["converged"] == 1.0
    t.append(Target("fit_batch at B=1024", "≥ 300 fits/s, 100 % converged",
                    f"{fb['fits_per_s']:.0f} fits/s, {100 * fb['converged']:.1f} % converged", fb["fits_per_s"] / 300.0,
                    ok, "" if B == 1024 else f"quick run: measured at B={B}"))
    for m in ("gd", "adam"):
        s = doc["single"].get(m)
        if s is None:
            t.append(Target(f"{m.upper()} reaches the LM optimum", "rel. error ≤ 1e-6", "not run", None, None,
                            "skipped in the quick run"))
            continue
        e = s["rel_err_vs_lm_max"]
        t.append(Target(f"{m.upper()} reaches the LM optimum", "rel. error ≤ 1e-6", f"{e:.2e}", e / 1e-6, e <= 1e-6,
                        f"{s['iterations']:.0f} iterations, {100 * s['converged']:.0f} % report converged"))
    return t


def tables(doc) -> dict[str, str]:
    rows = []
    for m, s in doc["single"].items():
        rows.append([f"identification.fit {m}", fmt_time(s["compile_s"]), fmt_time(s["run_s"]), s["iterations"],
                     f"{100 * s['converged']:.0f} %", s["rel_err_vs_lm_max"], s["rel_err_vs_truth_max"],
                     len(s["run_s_samples"])])
    for name, p in doc["peers"].items():
        comp = p.get("compile_s", p.get("build_s"))
        its = statistics.median(r.get("iterations", r.get("nfev", 0)) for r in p["fits"])
        rows.append([name, fmt_time(comp), fmt_time(p["seconds"]), its, f"{100 * p['converged']:.0f} %",
                     p["rel_err_vs_lm_max"], p["rel_err_vs_truth_max"], len(p["samples"])])
    single = md_table(["fit", "compile / build", "fit time (median)", "iterations (scipy: nfev)", "converged",
                       "max rel. err vs LM optimum", "max rel. err vs truth", "fits timed"], rows)
    brows = []
    for B, e in sorted(doc["batch"].items()):
        for name, key in (("identification.fit_batch lm", "fit_batch"), ("naive JAX LM (vmap)", "naive_jax_lm")):
            if key in e:
                r = e[key]
                brows.append([name, B, r["fits_per_s"], f"{100 * r['converged']:.1f} %", fmt_time(r["run_s"]),
                              fmt_time(r["compile_s"]), f"{r['iterations_median']:.0f} / {r['iterations_max']}"])
    lp = doc.get("scipy_numba_loop")
    if lp:
        brows.append([f"scipy+numba Python loop ({lp['fits_timed']} fits, extrapolated)", "any", lp["fits_per_s"],
                      f"{100 * lp['converged']:.1f} %", fmt_time(lp["seconds"]), "—", "—"])
    batch = md_table(["batch", "B", "fits/s", "converged", "run time", "compile", "iterations median / max"], brows)
    ratio_rows = []
    naive = any("naive_jax_lm" in e for e in doc["batch"].values())
    single_lm = doc["single"]["lm"]["run_s"]
    for B, e in sorted(doc["batch"].items()):
        fb, nv = e["fit_batch"], e.get("naive_jax_lm")
        row = [B, fb["fits_per_s"] / lp["fits_per_s"] if lp else None, fb["fits_per_s"] * single_lm]
        if naive:
            row += [fb["fits_per_s"] / nv["fits_per_s"] if nv else None,
                    f"{100 * nv['frac_within_1e-6_of_fit_batch']:.1f} %" if nv else "—"]
        ratio_rows.append(row)
    hdr = ["B", "fit_batch / scipy+numba loop", "fit_batch / loop of identification.fit"]
    if naive:
        hdr += ["fit_batch / naive JAX LM (vmap)", "naive LM within 1e-6 of fit_batch"]
    ratios = md_table(hdr, ratio_rows)
    return {"single": "Single fit (median over seeds; the compiling call is excluded)\n\n" + single,
            "batch": "Batch throughput\n\n" + batch, "batch_ratios": "Batch ratios (same run)\n\n" + ratios}


def print_report(doc) -> None:
    section(f"fit ({'quick' if doc['quick'] else 'full'}) — {doc['machine']['cpu']}, {doc['machine']['cores']} cores")
    for key in ("single", "batch", "batch_ratios"):
        print(doc["tables"][key], end="\n\n")
    print("Targets\n\n" + targets_table(doc["targets"]), end="\n\n")
    for n in doc["notes"]:
        print(f"* note: {n}")
    print(f"\nfit benchmark wall time {doc['wall_s']:.1f} s; load average {doc['load_average_start']} -> "
          f"{doc['load_average_end']}; results: {doc.get('path', '(not written)')}", flush=True)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.fit", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="LM only, B = 64 and 256, fewer seeds")
    ap.add_argument("--no-write", action="store_true", help="do not write benchmarks/results/fit.json")
    ap.add_argument("--batch-sizes", type=int, nargs="+", help="override the fit_batch sizes")
    ap.add_argument("--max-load", type=float, default=None, help="wait until the 1-min load is below this")
    ap.add_argument("--max-wait", type=float, default=0.0, help="wait at most this many seconds for --max-load")
    a = ap.parse_args(argv)
    wait_for_load(a.max_load, a.max_wait)
    settings = {"batch_sizes": tuple(a.batch_sizes)} if a.batch_sizes else None
    doc = run(quick=a.quick, write=not a.no_write, settings=settings)
    print_report(doc)
    return doc


if __name__ == "__main__":
    main()
