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
* **CasADi + IPOPT**, same data and guess: ``identification.fit(..., method="ipopt")`` (direct multiple
  shooting, one node per sample, exact Hessian; :mod:`identification.ipopt`) and the same with the NLP
  compiled to C (``fit_ipopt(..., jit=True)``, full run only). The first call translates the model and
  builds the NLP (once per problem structure; reported as the build), the next fits reuse the built
  solver with the data as NLP parameters; fit time is the wall time of the whole call (median over
  seeds), split into prepare / IPOPT solve (function evaluations by kind, IPOPT itself) / uncertainty;
* **batch throughput**: ``identification.fit_batch`` (its defaults) at B = 256 and 1024 (quick: 64) in
  fits per second (``B / res.timings["run_s"]``) with the fraction converged and its compile time, in
  this process (one JAX CPU device) and again in a new process that exposes every usable core as a
  device (``jaxlag.use_cpu_devices()`` right after import, :mod:`benchmarks.devices`; same experiments,
  same calls), with the ratio and the agreement of the estimates; the naive JAX LM vmapped at the same
  B; Python loops of scipy+numba fits and of CasADi + IPOPT fits over the batch's first experiments (a
  documented number timed, extrapolated: each fit is independent). The fit_batch targets are evaluated
  against the faster of the two configurations, the one-device figure beside it;
* **the public calls**: the wall time of every ``identification.fit`` / ``fit_batch`` call beside its
  ``run_s``; the LM fit and fit_batch (smallest B) again with the initial state known (stored in the
  data) as the contrast to the default, where the fit estimates it;
* **the C limit** (:mod:`benchmarks.c_limit`): ``scipy.optimize.least_squares`` over the C residual
  with a finite-difference Jacobian (a peer), one C residual + Jacobian evaluation (checked against
  ``jax.jacfwd`` of the closed-form JAX residual), the C Levenberg–Marquardt fit of one experiment and of
  the largest batch on one thread and on every core;
* **fits users run** (:mod:`benchmarks.user_fits`): the DFKI two-run output-error fit and a three-arm
  chain, compile and run time;
* **translation**: ``jaxlag.casadi.CasadiModel(system)`` for every model of ``jaxlag.models.REGISTRY``;
* **persistent compilation cache** (full run only): ``jaxlag demo`` in two new processes sharing a new,
  empty ``JAXLAG_CACHE_DIR``; the first is the cold demo, the second reads the cache.

The quick run skips GD and Adam (a single Adam fit runs for tens of seconds on 2 cores), the naive
JAX LM, CasADi + IPOPT and the compile-cache processes, and runs fit_batch at B = 64 only.
"""

from __future__ import annotations

import functools
import statistics
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import identification as idf
import jaxlag
from identification.problem import initial_state_guess

from . import c_limit, user_fits
from . import closed_form as cf
from .common import (
    TABLE_ORDER,
    Target,
    benchmark_parser,
    compile_jax,
    environment,
    finish,
    fmt_time,
    log,
    md_table,
    optional_import,
    time_interleaved,
    wait_for_load,
)
from .common import print_report as _print_report

NAME = "fit"
GUESS = {"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21}
FIXED = {"l": 0.8, "g": 9.81}
FREE = ("m1", "m2", "k", "b")
DURATION, RATE, NOISE = 10.0, 100.0, 1e-3

# seeds: fits per method (the first, compiling call is the warm-up); batch_calls: fit_batch calls per B
# ipopt_loop_fits / ipopt_jit_loop_fits: fits of the IPOPT loops (of the largest batch's experiments) that are
# timed; translation_repeats: CasadiModel builds per model; demo_cache: the two `jaxlag demo` processes
FULL = {
    "seeds": {"lm": 7, "gd": 2, "adam": 2},
    "peer_seeds": 7,
    "batch_sizes": (256, 1024),
    "batch_calls": {256: 3, 1024: 2},
    "loop_fits": 24,
    "naive": True,
    "naive_batch_sizes": (),
    "ipopt": True,
    "ipopt_seeds": 7,
    "ipopt_jit": True,
    "ipopt_loop_fits": 12,
    "ipopt_jit_loop_fits": 32,
    "translation_repeats": 7,
    "demo_cache": True,
    "devices_sizes": (256, 1024),
}
QUICK = {
    "seeds": {"lm": 3},
    "peer_seeds": 3,
    "batch_sizes": (64,),
    "batch_calls": {},
    "loop_fits": 8,
    "naive": False,
    "naive_batch_sizes": (),
    "ipopt": False,
    "ipopt_seeds": 1,
    "ipopt_jit": False,
    "ipopt_loop_fits": 2,
    "ipopt_jit_loop_fits": 0,
    "translation_repeats": 1,
    "demo_cache": False,
    "devices_sizes": (64,),
}
# the fit compile of the stored full run at the start of session 8 (benchmarks/results/all.json of commit 6e0d4f5,
# 2026-12-16): "today's" figure of the no-regression target (same machine type; the same-run ratio
# fit_batch compile / fit compile is the other compile target)
BASE_FIT_COMPILE_S = 1.253
KNOWN = "lm, initial state known"
SCIPY_NUMBA = "scipy least_squares lm + numba RK4"
SCIPY_C = "scipy least_squares lm + C residual (FD Jacobian)"
IPOPT = "identification.fit ipopt (CasADi + IPOPT)"
IPOPT_JIT = "fit_ipopt jit=True (CasADi C code + IPOPT)"
IPOPT_VARIANTS = {IPOPT: False, IPOPT_JIT: True}


@functools.lru_cache(maxsize=1)
def cart_model():
    """The cart-pendulum system shared by the fit and gradient benchmarks (its compiled simulation is reused)."""
    return jaxlag.models.cart_pendulum()


def experiment(cart, seed: int, known: bool = False):
    """The benchmark's data; ``known``: the true initial state is stored, so the fit does not estimate it."""
    return idf.synthetic_experiment(
        cart, cart.defaults, duration=DURATION, rate=RATE, noise=NOISE, seed=seed, give_initial_state=known
    )


def timed_fit(*args, **kw):
    """``identification.fit(*args, **kw)`` and the wall time of the public call."""
    t0 = time.perf_counter()
    res = idf.fit(*args, **kw)
    return res, time.perf_counter() - t0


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
        N = 11  # compile on a tiny problem (same argument types as the real one)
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
        return {
            "seconds": dt,
            "params": p,
            "converged": bool(sol.success),
            "nfev": int(sol.nfev),
            "njev": None if sol.njev is None else int(sol.njev),
            "status": int(sol.status),
            "cost": float(sol.cost),
        }


class ScipyC:
    """``scipy.optimize.least_squares(method="lm")`` over the C reference residual (``benchmarks/c_limit.c``,
    IEEE build), finite-difference Jacobian: what a scipy user with a compiled residual writes."""

    def __init__(self, kernel):
        from scipy.optimize import least_squares

        self.least_squares = least_squares
        self.k = kernel

    def fit(self, t, y, F, z0) -> dict[str, Any]:
        fun = self.k.residual(F, np.diff(t), y, FIXED["l"], FIXED["g"])
        t0 = time.perf_counter()
        sol = self.least_squares(fun, z0, method="lm", ftol=1e-12, xtol=1e-12, gtol=1e-12)
        dt = time.perf_counter() - t0
        return {
            "seconds": dt,
            "params": dict(zip(FREE, np.exp(sol.x[:4]), strict=True)),
            "converged": bool(sol.success),
            "nfev": int(sol.nfev),
            "status": int(sol.status),
            "cost": float(sol.cost),
        }


def c_fit_limit(kernels, cart, exps, barr, lm_opt, fb_est, nt: int, quick: bool) -> dict[str, Any]:
    """The C limit of the fit (``benchmarks/c_limit.c``): one residual + Jacobian evaluation (cost, Jᵀr, JᵀJ by
    forward sensitivities) checked against ``jax.jacfwd`` of the closed-form JAX residual; the C
    Levenberg–Marquardt fit of one experiment (1 thread) and of the largest batch (1 thread and every core)."""
    out: dict[str, Any] = {"threads_all_cores": nt, "single": {}, "batch": {}, "evaluation": {}}
    t, y, F, z0 = arrays(cart, exps[0])
    hs = np.diff(t)
    # the reference Jacobian: jax.jacfwd of the closed-form RK4 residual (benchmarks/closed_form.py), not the C code
    ts = jnp.asarray(t)

    def residual(z):
        p = {"m1": jnp.exp(z[0]), "m2": jnp.exp(z[1]), "k": jnp.exp(z[2]), "b": jnp.exp(z[3]), **FIXED}
        return (jnp.asarray(y) - cf.jax_positions(p, z[4:6], z[6:8], jnp.asarray(F), ts, state="vector")).ravel()

    r_ref = np.asarray(jax.jit(residual)(jnp.asarray(z0)))
    J_ref = np.asarray(jax.jit(jax.jacfwd(residual))(jnp.asarray(z0)))
    g_ref, H_ref = J_ref.T @ r_ref, J_ref.T @ J_ref
    Y1 = np.ascontiguousarray(y[:, :, None])
    Z1 = np.ascontiguousarray(z0[:, None])
    for fl, k in kernels.items():
        if k is None:
            continue
        ev = k.normal(F, hs, Y1, FIXED["l"], FIXED["g"], 1)
        c, g, H = ev(Z1)
        rec = {
            "cost_rel_diff": abs(float(c[0]) - 0.5 * float(r_ref @ r_ref)) / (0.5 * float(r_ref @ r_ref)),
            "grad_rel_diff": float(np.max(np.abs(g[0] - g_ref)) / np.max(np.abs(g_ref))),
            "hess_rel_diff": float(np.max(np.abs(H[0] - H_ref)) / np.max(np.abs(H_ref))),
        }
        tm = time_interleaved(
            {"jac": lambda ev=ev: ev(Z1), "cost": lambda ev=ev: ev(Z1, False)},
            repeats=5 if not quick else 3,
            min_time=0.05 if not quick else 0.02,
            budget=2.0,
        )
        rec.update(residual_jacobian_s=tm["jac"].median, residual_s=tm["cost"].median)
        out["evaluation"][fl] = rec
        # one fit after another (1 thread): the same experiments, starting point and unknowns as scipy's peers
        fit1 = None
        recs = []
        for si, e in enumerate(exps):
            ti, yi, Fi, zi = arrays(cart, e)
            fit1 = k.lm(Fi, np.diff(ti), np.ascontiguousarray(yi[:, :, None]), FIXED["l"], FIXED["g"], 1)
            fit1(zi[:, None])  # warm the caches
            t0 = time.perf_counter()
            r = fit1(zi[:, None])
            dt = time.perf_counter() - t0
            recs.append(
                {
                    "seed": si,
                    "seconds": dt,
                    "params": _params_from_z(r["z"][:, 0]),
                    "converged": bool(r["converged"][0]),
                    "iterations": int(r["iterations"][0]),
                    "status": int(r["status"][0]),
                }
            )
        out["single"][fl] = _peer_summary(recs, lm_opt, {k_: cart.defaults[k_] for k_ in FREE})
    # the batch: every experiment of the largest batch at once
    B = len(barr)
    Yb = np.ascontiguousarray(np.stack([a[1] for a in barr], axis=2))  # (N+1, 2, B)
    Zb = np.ascontiguousarray(np.stack([a[3] for a in barr], axis=1))  # (8, B)
    tb, Fb = barr[0][0], barr[0][2]
    for fl, k in kernels.items():
        if k is None:
            continue
        for n_thr in sorted({1, nt}) if fl == "fast" else [nt]:
            fitb = k.lm(Fb, np.diff(tb), Yb, FIXED["l"], FIXED["g"], n_thr)
            t0 = time.perf_counter()
            r = fitb(Zb)
            dt = time.perf_counter() - t0
            pb = _params_from_z(r["z"].T)
            agree = (
                float(np.max(np.stack([np.abs(pb[q] - fb_est[q][:B]) / np.abs(fb_est[q][:B]) for q in FREE])))
                if fb_est is not None
                else None
            )
            out["batch"][f"{fl}, {n_thr} thread{'s' if n_thr > 1 else ''}"] = {
                "flavour": fl,
                "threads": n_thr,
                "B": B,
                "seconds": dt,
                "fits_per_s": B / dt,
                "converged": float(np.mean(r["converged"])),
                "iterations_median": float(np.median(r["iterations"])),
                "iterations_max": int(np.max(r["iterations"])),
                "rel_diff_vs_fit_batch_max": agree,
            }
    return out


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
            small = accept & (
                (cost - cost_new <= ftol * cost) | (jnp.linalg.norm(delta) <= xtol * (jnp.linalg.norm(z) + xtol))
            )
            z = jnp.where(accept, z + delta, z)
            lam = jnp.where(accept, lam / 10.0, lam * 10.0)
            return z, lam, jnp.where(accept, cost_new, cost), it + 1, small | (lam > 1e16)

        z, lam, cost, it, done = jax.lax.while_loop(cond, body, (z0, jnp.asarray(damping), c0, 0, False))
        return z, cost, it, done & (lam <= 1e16)

    return fit


def _params_from_z(z) -> dict[str, float]:
    z = np.asarray(z)
    return (
        dict(zip(FREE, np.exp(z[..., :4]).T, strict=True))
        if z.ndim > 1
        else {k: float(np.exp(z[i])) for i, k in enumerate(FREE)}
    )


# ---------------------------------------------------------------------- peer 3: CasADi + IPOPT
def _ipopt_fit(cart, e, jit: bool) -> dict[str, Any]:
    """One CasADi + IPOPT fit: ``identification.fit(method="ipopt")``, or ``fit_ipopt(..., jit=True)``."""
    from identification.ipopt import fit_ipopt

    t0 = time.perf_counter()
    if jit:
        res = fit_ipopt(cart, e, guess=GUESS, fixed=FIXED, jit=True)
    else:
        res = idf.fit(cart, e, guess=GUESS, fixed=FIXED, method="ipopt")
    wall = time.perf_counter() - t0
    ev = res.settings.get("ipopt_evaluations", {})
    return {
        "seconds": wall,
        "params": dict(res.params),
        "converged": bool(res.converged),
        "iterations": int(res.iterations),
        "reason": res.reason,
        "cost": float(res.cost),
        "timings": dict(res.timings),
        "evaluations_s": {k: v["wall_s"] for k, v in ev.items()},
        "evaluation_calls": {k: v["calls"] for k, v in ev.items()},
    }


def ipopt_single(cart, exps, n_seeds: int, jit: bool, lm_opt, truth) -> dict[str, Any]:
    """First call (translation + NLP build [+ C compile]: the warm-up), then ``n_seeds`` timed fits of new data
    (the cached solver with the data as NLP parameters); medians, and where a solve's time goes."""
    recs = []
    for s in range(n_seeds + 1):  # seed 0 twice: the first call builds
        r = _ipopt_fit(cart, exps[s % n_seeds], jit)
        r["seed"] = s % n_seeds
        recs.append(r)
    first, timed = recs[0], recs[1:]
    ft = first["timings"]
    med = statistics.median
    evals = sorted({k for r in timed for k in r["evaluations_s"]})
    ev_med = {k: med(r["evaluations_s"].get(k, 0.0) for r in timed) for k in evals}
    out = _peer_summary(timed, lm_opt, truth, compile_s=ft["compile_s"])
    out.update(
        jit=jit,
        first_call_s=first["seconds"],
        translate_s=ft["translate_s"],
        nlp_build_s=ft["nlp_build_s"],
        first_prepare_s=ft["prepare_s"],
        first_run_s=ft["run_s"],
        rebuild_s_max=max(r["timings"]["build_s"] for r in timed),
        all_cached=all(r["timings"]["solver_cached"] for r in timed),
        prepare_s=med(r["timings"]["prepare_s"] for r in timed),
        solve_s=med(r["timings"]["run_s"] for r in timed),
        analysis_s=med(r["timings"]["analysis_s"] for r in timed),
        evaluations_s=ev_med,
        evaluation_calls=timed[-1]["evaluation_calls"],
        ipopt_internal_s=med(r["timings"]["run_s"] - sum(r["evaluations_s"].values()) for r in timed),
        iterations=med(r["iterations"] for r in timed),
        first=first,
    )
    return out


def ipopt_loop(cart, bexps, n: int, jit: bool, fb_params) -> dict[str, Any]:
    """A Python loop of ``n`` CasADi + IPOPT fits (the solver is already built), timed as a whole."""
    t0 = time.perf_counter()
    recs = [_ipopt_fit(cart, bexps[i], jit) for i in range(n)]
    dt = time.perf_counter() - t0
    agree = (
        [
            max(abs(r["params"][k] - float(fb_params[k][i])) / abs(float(fb_params[k][i])) for k in FREE)
            for i, r in enumerate(recs)
        ]
        if fb_params is not None
        else []
    )
    return {
        "fits_timed": n,
        "of": len(bexps),
        "seconds": dt,
        "fits_per_s": n / dt,
        "converged": float(np.mean([r["converged"] for r in recs])),
        "iterations_median": float(np.median([r["iterations"] for r in recs])),
        "iterations_max": int(max(r["iterations"] for r in recs)),
        "rel_diff_vs_fit_batch_max": max(agree) if agree else None,
        "jit": jit,
        "note": "serial loop over the first experiments of the batch; fits/s extrapolated to any B "
        "(every fit is independent: the cost is linear in B)",
    }


def translation_times(repeats: int) -> dict[str, dict[str, Any]]:
    """``jaxlag.casadi.CasadiModel(system)`` (jaxpr -> SX translation, then CasADi's AD of the EOM) for every
    model in ``jaxlag.models.REGISTRY``: the first build, and the median of ``repeats`` builds after it."""
    from jaxlag.casadi import CasadiModel
    from jaxlag.models import REGISTRY

    out = {}
    for name, ctor in REGISTRY.items():
        system = ctor()
        samples = []
        for _ in range(repeats + 1):
            t0 = time.perf_counter()
            m = CasadiModel(system)
            samples.append((time.perf_counter() - t0, m.timings["translate_s"], m.timings["derive_s"]))
        rest = samples[1:]
        out[name] = {
            "n": system.n,
            "n_params": len(system.parameter_names),
            "n_inputs": system.n_inputs,
            "first_s": samples[0][0],
            "total_s": statistics.median(x[0] for x in rest),
            "translate_s": statistics.median(x[1] for x in rest),
            "derive_s": statistics.median(x[2] for x in rest),
            "repeats": repeats,
            "samples_s": [x[0] for x in rest],
            "rhs_instructions": int(m.rhs.n_instructions()),
        }
    return out


def demo_cache_effect(timeout: float = 240.0) -> dict[str, Any]:
    """``jaxlag demo`` run twice, in two fresh processes sharing a new, empty JAX persistent compilation cache
    (``JAXLAG_CACHE_DIR``): the first is cold (it fills the cache), the second reads it."""
    import json
    import os
    import subprocess
    import sys
    import tempfile

    runs = []
    with tempfile.TemporaryDirectory(prefix="jaxlag-bench-cache-") as d:
        env = dict(os.environ, JAXLAG_CACHE_DIR=os.path.join(d, "xla"))
        for i in range(2):
            cmd = [sys.executable, "-m", "identification.cli", "demo", "--json", "--out", os.path.join(d, f"out{i}")]
            t0 = time.perf_counter()
            p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
            wall = time.perf_counter() - t0
            if p.returncode != 0:
                return {
                    "error": f"jaxlag demo exited with {p.returncode}: {p.stderr.strip().splitlines()[-1:]}",
                    "runs": runs,
                }
            res = json.loads(p.stdout)
            runs.append(
                {
                    "wall_s": wall,
                    "compile_s": res["timings"]["compile_s"],
                    "run_s": res["timings"]["run_s"],
                    "converged": bool(res["converged"]),
                    "params": res["params"],
                }
            )
        files = [f for _, _, fs in os.walk(os.path.join(d, "xla")) for f in fs]
    return {
        "runs": runs,
        "cache_entries": len(files),
        "command": "python -m identification.cli demo --json "
        "(= jaxlag demo), JAXLAG_CACHE_DIR = a new temporary directory, two processes one after the other",
        "compile_ratio": runs[1]["compile_s"] / runs[0]["compile_s"],
        "wall_ratio": runs[1]["wall_s"] / runs[0]["wall_s"],
    }


def devices_subprocess(bexps, sizes, calls, timeout: float) -> dict[str, Any]:
    """``fit_batch`` at each ``B`` in ``sizes`` in a new interpreter that exposes every usable core as a JAX CPU
    device (``jaxlag.use_cpu_devices()`` right after import; :mod:`benchmarks.devices`), on the same experiments
    (pickled) and with the same calls per ``B`` as this process; stopped after ``timeout`` seconds."""
    import json
    import os
    import pickle
    import subprocess
    import sys
    import tempfile

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with tempfile.TemporaryDirectory(prefix="jaxlag-bench-devices-") as d:
        src, dst = os.path.join(d, "job.pkl"), os.path.join(d, "out.json")
        with open(src, "wb") as fh:
            pickle.dump(
                {
                    "experiments": list(bexps[: max(sizes)]),
                    "sizes": list(sizes),
                    "calls": {B: calls.get(B, 1) for B in sizes},
                    "guess": GUESS,
                    "fixed": FIXED,
                },
                fh,
            )
        t0 = time.perf_counter()
        try:
            p = subprocess.run(
                [sys.executable, "-m", "benchmarks.devices", src, dst],
                cwd=root,
                capture_output=True,
                text=True,
                timeout=timeout,
            )
        except subprocess.TimeoutExpired as err:
            done = [ln for ln in (err.stderr or b"").decode(errors="replace").splitlines() if ln.startswith("#")]
            return {
                "error": f"benchmarks.devices did not finish in {timeout:.0f} s (stopped); last progress: "
                f"{done[-1][2:].strip() if done else 'none'}",
                "wall_s": time.perf_counter() - t0,
            }
        wall = time.perf_counter() - t0
        for line in p.stderr.splitlines():
            if line.startswith("#"):
                log(line[2:])
        if p.returncode != 0 or not os.path.exists(dst):
            tail = (p.stderr.strip().splitlines() or ["(no output)"])[-1]
            return {"error": f"benchmarks.devices exited with {p.returncode}: {tail[:200]}", "wall_s": wall}
        with open(dst) as fh:
            out = json.load(fh)
    out["batch"] = {int(B): v for B, v in out["batch"].items()}
    out["process_wall_s"] = wall
    out["command"] = "python -m benchmarks.devices (a new interpreter; jaxlag.use_cpu_devices() right after import)"
    return out


def batch_configs(doc, B) -> list[tuple[str, dict[str, Any]]]:
    """``[(label, fit_batch entry)]`` measured at ``B``: this process (1 device) and the all-cores process."""
    e = doc["batch"][B]
    n1 = doc.get("main_devices", 1)
    out = [(f"{n1} device{'s' if n1 > 1 else ''}", e["fit_batch"])]
    if "fit_batch_devices" in e:
        nd = e["fit_batch_devices"]["devices"]
        out.append((f"{nd} devices", e["fit_batch_devices"]))
    return out


def best_config(doc, B) -> tuple[str, dict[str, Any]]:
    """The fastest configuration measured at ``B`` (what the fit_batch targets are evaluated against)."""
    return max(batch_configs(doc, B), key=lambda c: c[1]["fits_per_s"])


# ---------------------------------------------------------------------- the run
def run(
    quick: bool = False, write: bool = True, settings: dict | None = None, out_dir: str | None = None
) -> dict[str, Any]:
    t_start = time.perf_counter()
    doc = environment()
    cfg = dict(QUICK if quick else FULL, **(settings or {}))
    doc.update(
        name=NAME,
        quick=quick,
        settings={k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.items()},
        problem={
            "model": "cart_pendulum",
            "free": list(FREE),
            "fixed": FIXED,
            "guess": GUESS,
            "truth": {k: cart_model().defaults[k] for k in FREE},
            "data": f"synthetic_experiment(duration={DURATION}, rate={RATE}, noise={NOISE}), x and theta",
            "unknowns": "4 log-parameters + initial state (x, theta, x_dot, theta_dot)",
        },
    )
    notes: list[str] = []
    doc["main_devices"] = jax.device_count()
    cart = cart_model()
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
    for m in seeds_by_method:  # first calls (compile) of every method
        log(f"fit method={m}: first call (compile) ...")
        res, wall = timed_fit(cart, exps[0], guess=GUESS, fixed=FIXED, method=m)
        single[m] = {"compile_s": res.timings["compile_s"], "first_run_s": res.timings["run_s"]}
        per_seed[m].append(_fit_record(res, 0, wall))
    for s in range(1, n_seeds):  # then the timed fits, interleaved by seed
        for m, k in seeds_by_method.items():
            if s < k:
                res, wall = timed_fit(cart, exps[s], guess=GUESS, fixed=FIXED, method=m)
                per_seed[m].append(_fit_record(res, s, wall))
    # the same LM fits with the initial state known (stored in the data): the contrast to the default (estimated)
    kexps = [experiment(cart, s, known=True) for s in range(seeds_by_method["lm"])]
    log("fit method=lm, initial state known: first call (compile) ...")
    per_seed[KNOWN] = []
    for s in range(len(kexps)):
        res, wall = timed_fit(cart, kexps[s], guess=GUESS, fixed=FIXED, method="lm")
        if s == 0:
            single[KNOWN] = {"compile_s": res.timings["compile_s"], "first_run_s": res.timings["run_s"]}
        per_seed[KNOWN].append(_fit_record(res, s, wall))
    lm_opt = {r["seed"]: r["params"] for r in per_seed["lm"]}
    for m, recs in per_seed.items():
        for r in recs:
            r["rel_err_vs_lm"] = rel_err(r["params"], lm_opt[r["seed"]]) if r["seed"] in lm_opt else None
            r["rel_err_vs_truth"] = rel_err(r["params"], truth)
        timed = [r["run_s"] for r in recs[1:]] or [recs[0]["run_s"]]
        if len(recs) == 1:
            notes.append(f"{m}: only one fit, its run_s (right after compile) is reported")
        walls = [r["wall_s"] for r in recs[1:]] or [recs[0]["wall_s"]]
        single[m].update(
            run_s=statistics.median(timed),
            run_s_samples=timed,
            wall_s=statistics.median(walls),
            wall_s_samples=walls,
            wall_over_run=statistics.median(w / r for w, r in zip(walls, timed, strict=True)),
            program_s=statistics.median(r["program_s"] for r in (recs[1:] or recs)),
            wall_over_program=statistics.median(
                w / r["program_s"] for w, r in zip(walls, recs[1:] or recs, strict=True)
            ),
            recompile_s_max=max((r["compile_s"] for r in recs[1:]), default=None),
            iterations=statistics.median(r["iterations"] for r in recs),
            converged=sum(r["converged"] for r in recs) / len(recs),
            rel_err_vs_lm_max=max((r["rel_err_vs_lm"] for r in recs if r["rel_err_vs_lm"] is not None), default=None),
            rel_err_vs_truth_max=max(r["rel_err_vs_truth"] for r in recs),
            fits=recs,
        )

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
        for s in range(cfg["peer_seeds"] + 1):  # seed 0 twice: the first call is the warm-up
            e = exps[s % cfg["peer_seeds"]]
            out = sn.fit(*arrays(cart, e))
            out["seed"] = s % cfg["peer_seeds"]
            recs.append(out)
        recs = recs[1:]
        peers[SCIPY_NUMBA] = _peer_summary(recs, lm_opt, truth, build_s=sn.build_s)

    kernels = {fl: c_limit.build(fl) for fl in c_limit.FLAVOURS}
    doc["c_limit_builds"] = {
        fl: (k.info() if k is not None else {"error": c_limit.UNAVAILABLE[fl]}) for fl, k in kernels.items()
    }
    if kernels["ieee"] is None:
        notes.append(f"C limit not built ({c_limit.UNAVAILABLE['ieee']}): the scipy + C residual peer is skipped")
    else:
        log("scipy least_squares over the C residual ...")
        sc = ScipyC(kernels["ieee"])
        recs = []
        for s in range(cfg["peer_seeds"] + 1):  # seed 0 twice: the first call is the warm-up
            out = sc.fit(*arrays(cart, exps[s % cfg["peer_seeds"]]))
            out["seed"] = s % cfg["peer_seeds"]
            recs.append(out)
        peers[SCIPY_C] = _peer_summary(recs[1:], lm_opt, truth, build_s=kernels["ieee"].build_s)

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
        recs.append(
            {
                "seed": s % cfg["peer_seeds"],
                "seconds": dt,
                "params": _params_from_z(z),
                "converged": bool(conv),
                "iterations": int(it),
                "cost": float(cost),
            }
        )
    if cfg["naive"]:
        peers["naive JAX LM (jit, closed-form RK4)"] = _peer_summary(recs[1:], lm_opt, truth, compile_s=c1.total_s)

    casadi = optional_import("casadi")
    if casadi is None:
        notes.append("casadi is not importable: the CasADi + IPOPT peer and the translation times are skipped")
    elif not cfg["ipopt"]:
        notes.append("quick run: the CasADi + IPOPT peer is skipped (its fits and loops take ~5 s)")
    if casadi is not None and cfg["ipopt"]:
        from identification.ipopt import clear_cache

        clear_cache()  # the first call translates and builds from scratch
        for name, jit in IPOPT_VARIANTS.items():
            if jit and not cfg["ipopt_jit"]:
                notes.append(f"quick run: {name} is skipped (its one-time C compile takes ~10 s)")
                continue
            k = min(cfg["ipopt_seeds"], n_seeds)
            log(f"{name}: first call (build), then {k} timed fits ...")
            try:
                peers[name] = ipopt_single(cart, exps, k, jit, lm_opt, truth)
            except Exception as err:  # noqa: BLE001 - jit needs a working C compiler; skip with a note
                if not jit:
                    raise
                notes.append(f"{name} skipped: {type(err).__name__}: {str(err).strip().splitlines()[0][:160]}")

    # ---------------- batch throughput
    batch: dict[int, dict[str, Any]] = {}
    sizes = tuple(cfg["batch_sizes"])
    Bmax = max(sizes)
    log(f"generating {Bmax} experiments for the batch ...")
    bexps = [experiment(cart, 1000 + i) for i in range(Bmax)]
    barr = [arrays(cart, e) for e in bexps]
    est_by_B: dict[int, dict[str, np.ndarray]] = {}
    for B in sizes:
        log(f"fit_batch B={B} ...")
        calls = []
        for _ in range(cfg["batch_calls"].get(B, 1)):
            t0 = time.perf_counter()
            res = idf.fit_batch(cart, bexps[:B], guess=GUESS, fixed=FIXED, method="lm")
            wall = time.perf_counter() - t0
            calls.append(
                {
                    "wall_s": wall,
                    "compile_s": res.timings["compile_s"],
                    "run_s": res.timings["run_s"],
                    "prepare_s": res.timings.get("prepare_s"),
                    "program_s": res.timings.get("program_s", res.timings["run_s"]),
                    "converged": float(np.mean(res.converged)),
                    "iterations_median": float(np.median(res.iterations)),
                    "iterations_max": int(np.max(res.iterations)),
                    "settings": {
                        k: res.settings.get(k) for k in ("sensitivity", "chunk", "devices", "kernel", "kernel_fallback")
                    },
                }
            )
        timed = calls[1:] or calls  # the first (compiling) call is the warm-up when there are more
        run_s = statistics.median(c["run_s"] for c in timed)
        if len(calls) == 1:
            notes.append(f"fit_batch B={B}: one call only; its run_s (right after compiling) is reported")
        est = {k: np.asarray(v) for k, v in res.params.items()}
        est_by_B[B] = est
        entry = {
            "fit_batch": {
                "B": B,
                "run_s": run_s,
                # the wall time of the public call, its compile excluded (the first call's, when it is the only one)
                "wall_s": statistics.median(c["wall_s"] - (c["compile_s"] if c is calls[0] else 0.0) for c in timed),
                "wall_over_run": statistics.median(
                    (c["wall_s"] - (c["compile_s"] if c is calls[0] else 0.0)) / c["run_s"] for c in timed
                ),
                "program_s": statistics.median(c["program_s"] for c in timed),
                "prepare_s": statistics.median(c["prepare_s"] or 0.0 for c in timed),
                "fits_per_s": B / run_s,
                "compile_s": calls[0]["compile_s"],
                "recompile_s_max": max((c["compile_s"] for c in calls[1:]), default=None),
                "converged": calls[-1]["converged"],
                "iterations_median": calls[-1]["iterations_median"],
                "iterations_max": calls[-1]["iterations_max"],
                "calls": calls,
            }
        }
        if B in cfg["naive_batch_sizes"]:
            entry["naive_jax_lm"] = _naive_batch(prog, barr[:B], est, budget=10.0)
        if B == Bmax and res.settings.get("kernel") == "c":
            # the default ran the generated C kernel (kernel="auto"): the XLA path beside it, same data
            log(f"fit_batch B={B}, kernel='xla' ...")
            xcalls = []
            for _ in range(max(cfg["batch_calls"].get(B, 1), 2)):
                rx = idf.fit_batch(cart, bexps[:B], guess=GUESS, fixed=FIXED, method="lm", kernel="xla")
                xcalls.append({"compile_s": rx.timings["compile_s"], "run_s": rx.timings["run_s"]})
            x_run = statistics.median(c["run_s"] for c in xcalls[1:])
            entry["fit_batch_xla"] = {
                "B": B,
                "run_s": x_run,
                "fits_per_s": B / x_run,
                "compile_s": xcalls[0]["compile_s"],
                "c_over_xla": x_run / run_s,
                "rel_diff_max": max(
                    float(np.max(np.abs(np.asarray(rx.params[k]) - est[k]) / np.abs(est[k]))) for k in GUESS
                ),
            }
        batch[B] = entry
    # fit_batch with the initial state known, at the smallest B (the default above estimates it)
    Bk = min(sizes)
    log(f"fit_batch B={Bk}, initial state known ...")
    kb = [experiment(cart, 1000 + i, known=True) for i in range(Bk)]
    kcalls = []
    for _ in range(max(cfg["batch_calls"].get(Bk, 1), 1 if doc["quick"] else 2)):
        t0 = time.perf_counter()
        res = idf.fit_batch(cart, kb, guess=GUESS, fixed=FIXED, method="lm")
        wall = time.perf_counter() - t0
        kcalls.append(
            {
                "wall_s": wall,
                "compile_s": res.timings["compile_s"],
                "run_s": res.timings["run_s"],
                "converged": float(np.mean(res.converged)),
                "iterations_median": float(np.median(res.iterations)),
                "iterations_max": int(np.max(res.iterations)),
            }
        )
    kt = kcalls[1:] or kcalls
    krun = statistics.median(c["run_s"] for c in kt)
    batch[Bk]["fit_batch_known"] = {
        "B": Bk,
        "run_s": krun,
        "fits_per_s": Bk / krun,
        "compile_s": kcalls[0]["compile_s"],
        "wall_s": statistics.median(c["wall_s"] for c in kt),
        "converged": kcalls[-1]["converged"],
        "iterations_median": kcalls[-1]["iterations_median"],
        "iterations_max": kcalls[-1]["iterations_max"],
        "calls": kcalls,
    }
    dsizes = tuple(B for B in cfg["devices_sizes"] if B in batch)
    if dsizes and doc["main_devices"] > 1:
        notes.append(f"this process already has {doc['main_devices']} JAX devices: the all-cores process is skipped")
    elif dsizes:
        # the time limit: 30 s + 1.5x what the same calls took on one device (a hang must not eat the suite's budget)
        limit = 30.0 + 1.5 * sum(c["compile_s"] + c["run_s"] for B in dsizes for c in batch[B]["fit_batch"]["calls"])
        log(f"fit_batch on every CPU core, B={', '.join(map(str, dsizes))}: a new process (limit {limit:.0f} s) ...")
        dv = devices_subprocess(bexps, dsizes, cfg["batch_calls"], timeout=limit)
        doc["devices_process"] = {k: v for k, v in dv.items() if k != "batch"}
        if "error" in dv:
            notes.append(f"fit_batch on all cores failed: {dv['error']}")
        elif dv["devices"] < 2:
            notes.append("only one usable core: the all-cores fit_batch process measured one device")
        for B, r in dv.get("batch", {}).items():
            p2 = r.pop("params")
            r["rel_diff_vs_one_device_max"] = float(
                np.max(np.stack([np.abs(np.asarray(p2[k]) - est_by_B[B][k]) / np.abs(est_by_B[B][k]) for k in FREE]))
            )
            batch[B]["fit_batch_devices"] = r
    if sn is not None:
        n = cfg["loop_fits"]
        log(f"scipy + numba: a Python loop of {n} fits ...")
        t0 = time.perf_counter()
        conv = [sn.fit(*barr[i])["converged"] for i in range(n)]
        dt = time.perf_counter() - t0
        doc["scipy_numba_loop"] = {
            "fits_timed": n,
            "seconds": dt,
            "fits_per_s": n / dt,
            "converged": float(np.mean(conv)),
            "note": "serial loop; fits/s extrapolated to any B (cost is linear in B)",
        }
    loops: dict[str, dict[str, Any]] = {}
    for name, jit in IPOPT_VARIANTS.items():
        n = min(cfg["ipopt_jit_loop_fits" if jit else "ipopt_loop_fits"], Bmax)
        if name in peers and n > 0:
            log(f"{name}: a Python loop of {n} fits ...")
            loops[name] = ipopt_loop(cart, bexps, n, jit, est_by_B[Bmax])
    doc["ipopt_loop"] = loops
    if any(k is not None for k in kernels.values()):
        log(f"the C limit of the fit: one evaluation, one fit, a batch of {Bmax} ...")
        doc["c_limit"] = c_fit_limit(kernels, cart, exps[: cfg["peer_seeds"]], barr, lm_opt, est_by_B[Bmax],
                                     c_limit.threads(), bool(doc["quick"]))  # fmt: skip
    else:
        notes.append(f"C limit not built ({c_limit.UNAVAILABLE.get('ieee')}): its fit rows and targets skip")
    log("user paths: the DFKI two-run output-error fit and a three-arm chain ...")
    doc["user_fits"] = user_fits.run(quick=bool(doc["quick"]))
    if casadi is not None:
        log("CasADi translation of every model in jaxlag.models.REGISTRY ...")
        doc["translation"] = translation_times(cfg["translation_repeats"])
    if cfg["demo_cache"]:
        log("jaxlag demo in two fresh processes sharing a new persistent compilation cache ...")
        doc["demo_cache"] = demo_cache_effect()
        if "error" in doc["demo_cache"]:
            notes.append(f"compile-cache measurement failed: {doc['demo_cache']['error']}")
    else:
        notes.append("quick run: the compile-cache measurement (two `jaxlag demo` processes, ~20 s) is skipped")
    doc.update(single=single, peers=peers, batch=batch, notes=notes)
    doc["targets"] = targets(doc)
    doc["tables"] = tables(doc)
    return finish(doc, NAME, t_start, write, out_dir)


def _naive_batch(prog, arrs, est, budget: float) -> dict[str, Any]:
    """The naive JAX LM, vmapped over the batch: compile, time (median), agreement with fit_batch."""
    Z0 = jnp.asarray(np.stack([a[3] for a in arrs]))
    Y = jnp.asarray(np.stack([a[1] for a in arrs]))
    FF = jnp.asarray(np.stack([a[2] for a in arrs]))
    B = Z0.shape[0]
    cb = compile_jax(jax.vmap(prog), Z0, Y, FF)
    holder = {}
    tm = time_interleaved(
        {"naive": lambda: holder.update(out=jax.block_until_ready(cb.call(Z0, Y, FF)))},
        repeats=3,
        min_repeats=1,
        min_time=0.0,
        budget=budget,
    )["naive"]
    z, cost, it, conv = holder["out"]
    pn = _params_from_z(z)
    agree = np.max(np.stack([np.abs(pn[k] - est[k]) / np.abs(est[k]) for k in FREE]), axis=0)
    return {
        "B": B,
        "run_s": tm.median,
        "fits_per_s": B / tm.median,
        "compile_s": cb.total_s,
        "converged": float(np.mean(np.asarray(conv))),
        "timing": tm,
        "iterations_median": float(np.median(np.asarray(it))),
        "iterations_max": int(np.max(np.asarray(it))),
        "frac_within_1e-6_of_fit_batch": float(np.mean(agree <= 1e-6)),
    }


def _fit_record(res, seed: int, wall: float | None = None) -> dict[str, Any]:
    return {
        "seed": seed,
        "wall_s": wall,
        "compile_s": res.timings["compile_s"],
        "run_s": res.timings["run_s"],
        # the compiled program alone (run_s holds the whole call: preparation, program, analysis)
        "program_s": res.timings.get("program_s", res.timings["run_s"]),
        "prepare_s": res.timings.get("prepare_s"),
        "iterations": int(res.iterations),
        "converged": bool(res.converged),
        "reason": res.reason,
        "params": dict(res.params),
        "cost": float(res.cost),
    }


def _peer_summary(recs, lm_opt, truth, **extra) -> dict[str, Any]:
    for r in recs:
        r["rel_err_vs_lm"] = rel_err(r["params"], lm_opt[r["seed"]]) if r["seed"] in lm_opt else None
        r["rel_err_vs_truth"] = rel_err(r["params"], truth)
    return {
        "seconds": statistics.median(r["seconds"] for r in recs),
        "samples": [r["seconds"] for r in recs],
        "converged": sum(r["converged"] for r in recs) / len(recs),
        "rel_err_vs_lm_max": max((r["rel_err_vs_lm"] for r in recs if r["rel_err_vs_lm"] is not None), default=None),
        "rel_err_vs_truth_max": max(r["rel_err_vs_truth"] for r in recs),
        "fits": recs,
        **extra,
    }


def targets(doc) -> list[Target]:
    t: list[Target] = []
    lm = doc["single"]["lm"]
    sp = doc["peers"].get("scipy least_squares lm + numba RK4")
    run_ms = lm["run_s"] * 1e3
    faster = None if sp is None else lm["run_s"] < sp["seconds"]
    t.append(
        Target(
            "one LM fit",
            "≤ 10 ms and faster than scipy+numba",
            f"{run_ms:.1f} ms; scipy+numba {sp['seconds'] * 1e3:.1f} ms" if sp else f"{run_ms:.1f} ms",
            (sp["seconds"] / lm["run_s"]) if sp else None,
            (run_ms <= 10.0) and (faster is not False),
            "ratio = scipy+numba time / LM time (> 1: LM faster)",
        )
    )
    c = lm["compile_s"]
    t.append(Target("fit compile", "≤ 2 s", f"{c:.2f} s", c / 2.0, c <= 2.0, "LM, first call; ratio = measured / goal"))
    Bs = sorted(doc["batch"])
    B = 1024 if 1024 in doc["batch"] else Bs[-1]
    # the fit_batch targets hold for the fastest configuration measured (this process's one device, or the new
    # process with every core as a device); the one-device figure is shown next to it
    lbl, fb = best_config(doc, B)
    one = doc["batch"][B]["fit_batch"]
    multi = len(batch_configs(doc, B)) > 1
    ok = fb["fits_per_s"] >= 300.0 and fb["converged"] == 1.0
    qnote = "" if B == 1024 else f"{'quick run: ' if doc.get('quick') else ''}measured at B={B}"
    cfg_note = f"best configuration: {lbl}" if multi else "one configuration measured: 1 device"
    one_note = (
        f"1 device: {one['fits_per_s']:.0f} fits/s, {100 * one['converged']:.1f} % converged"
        if multi and fb is not one
        else ""
    )
    t.append(
        Target(
            "fit_batch at B=1024",
            "≥ 300 fits/s, 100 % converged",
            f"{fb['fits_per_s']:.0f} fits/s, {100 * fb['converged']:.1f} % converged ({lbl})",
            fb["fits_per_s"] / 300.0,
            ok,
            "; ".join(x for x in (cfg_note, one_note, qnote) if x),
        )
    )
    if sp is not None:
        e = sp["rel_err_vs_lm_max"]
        ip = doc["peers"].get(IPOPT)
        t.append(
            Target(
                "LM reaches the least-squares optimum",
                "rel. error ≤ 1e-8",
                f"{e:.2e}",
                e / 1e-8,
                e <= 1e-8,
                "vs scipy least_squares (tolerances 1e-12) on the same data, every seed"
                + (f"; IPOPT vs LM: {ip['rel_err_vs_lm_max']:.1e}" if ip else ""),
            )
        )
    lp = doc.get("scipy_numba_loop")
    if lp:
        r = fb["fits_per_s"] / lp["fits_per_s"]
        one_r = f"1 device: {one['fits_per_s'] / lp['fits_per_s']:.2f}×" if multi and fb is not one else ""
        t.append(
            Target(
                "fit_batch vs scipy+numba loop, B=1024",
                "≥ 3× throughput",
                f"{r:.2f}× ({lbl})",
                r,
                r >= 3.0,
                "; ".join(x for x in (f"{fb['fits_per_s']:.0f} vs {lp['fits_per_s']:.0f} fits/s", one_r, qnote) if x),
            )
        )
    loops = doc.get("ipopt_loop", {})
    if loops:
        # the reference is the faster IPOPT loop measured (the C-code variant when it ran)
        ref_name = max(loops, key=lambda n: loops[n]["fits_per_s"])
        ref = loops[ref_name]
        others = "; ".join(
            f"vs {n.split(' (')[0]} loop: {fb['fits_per_s'] / v['fits_per_s']:.1f}×"
            for n, v in loops.items()
            if n != ref_name
        )
        lbl_ip = "CasADi C code + IPOPT" if ref["jit"] else "CasADi + IPOPT"
        r = fb["fits_per_s"] / ref["fits_per_s"]
        one_r = f"1 device: {one['fits_per_s'] / ref['fits_per_s']:.1f}×" if multi and fb is not one else ""
        t.append(
            Target(
                "fit_batch vs CasADi+IPOPT loop, B=1024",
                "≥ 50× throughput",
                f"{r:.1f}× ({lbl})",
                r,
                r >= 50.0,
                "; ".join(
                    x
                    for x in (
                        f"vs the {lbl_ip} loop ({ref['fits_timed']} fits timed, extrapolated)",
                        one_r,
                        others,
                        qnote,
                    )
                    if x
                ),
            )
        )
        per_B = []
        for b in Bs:
            lb, best = best_config(doc, b)
            per_B.append(
                (
                    best["fits_per_s"] / ref["fits_per_s"],
                    b,
                    lb,
                    doc["batch"][b]["fit_batch"]["fits_per_s"] / ref["fits_per_s"],
                )
            )
        worst = min(per_B)
        t.append(
            Target(
                "JAX vs IPOPT at batch scale",
                "≥ 10× throughput",
                f"{worst[0]:.1f}× (worst, B={worst[1]})",
                worst[0],
                worst[0] >= 10.0,
                "; ".join(
                    [
                        f"B={b}: {x:.1f}× ({lb}; 1 device {x1:.1f}×)"
                        if lb != "1 device"
                        else f"B={b}: {x:.1f}× (1 device)"
                        for x, b, lb, x1 in sorted(per_B, key=lambda v: v[1])
                    ]
                    + [f"vs the {lbl_ip} loop"]
                    + ([qnote.replace("B=", "B ≤ ")] if qnote else [])
                ),
            )
        )
    else:
        why = "skipped in the quick run" if doc.get("quick") else "the CasADi + IPOPT peer did not run"
        t.append(Target("fit_batch vs CasADi+IPOPT loop, B=1024", "≥ 50× throughput", "not run", None, None, why))
        t.append(Target("JAX vs IPOPT at batch scale", "≥ 10× throughput", "not run", None, None, why))
    dc = doc.get("demo_cache")
    if dc and "runs" in dc and len(dc["runs"]) == 2:
        w = dc["runs"][0]["wall_s"]
        t.append(
            Target(
                "jaxlag demo, cold",
                "≤ 30 s",
                f"{w:.1f} s",
                w / 30.0,
                w <= 30.0,
                f"new process, empty compilation cache (compile {dc['runs'][0]['compile_s']:.1f} s); "
                f"second process with the cache: {dc['runs'][1]['wall_s']:.1f} s "
                f"(compile {dc['runs'][1]['compile_s']:.1f} s)",
            )
        )
    else:
        t.append(
            Target(
                "jaxlag demo, cold",
                "≤ 30 s",
                "not run",
                None,
                None,
                "skipped in the quick run" if doc.get("quick") else (dc or {}).get("error", ""),
            )
        )
    for m in ("gd", "adam"):
        s = doc["single"].get(m)
        if s is None:
            t.append(
                Target(
                    f"{m.upper()} reaches the LM optimum",
                    "rel. error ≤ 1e-6",
                    "not run",
                    None,
                    None,
                    "skipped in the quick run",
                )
            )
            continue
        e = s["rel_err_vs_lm_max"]
        t.append(
            Target(
                f"{m.upper()} reaches the LM optimum",
                "rel. error ≤ 1e-6",
                f"{e:.2e}",
                e / 1e-6,
                e <= 1e-6,
                f"{s['iterations']:.0f} iterations, {100 * s['converged']:.0f} % report converged",
            )
        )
    return t + issue20_targets(doc)


def _ratio_target(name, goal, x, need, measured, note, ok_extra=True) -> Target:
    return Target(
        name, goal, measured if x is not None else "not run", x, None if x is None else (x >= need and ok_extra), note
    )


def issue20_targets(doc) -> list[Target]:
    """The targets of issue 20 for the fit (C-limit peer, overhead, compile, batch ratios)."""
    t: list[Target] = []
    lm = doc["single"]["lm"]
    q = doc.get("quick")
    sc = doc["peers"].get(SCIPY_C)
    x = sc["seconds"] / lm["wall_s"] if sc else None
    t.append(
        _ratio_target(
            "one LM fit vs scipy least_squares + C residual",
            "≥ 2× faster",
            x,
            2.0,
            f"{x:.2f}×" if x else "",
            f"scipy (FD Jacobian) {sc['seconds'] * 1e3:.1f} ms vs the public fit call {lm['wall_s'] * 1e3:.1f} ms "
            f"(run_s {lm['run_s'] * 1e3:.1f} ms: {sc['seconds'] / lm['run_s']:.2f}×)"
            if sc
            else "the C residual was not built: " + str(doc.get("c_limit_builds", {}).get("ieee", {}).get("error")),
        )
    )
    # run_s now holds the whole call but its compile (preparation, program, analysis), so wall / run_s is ~1
    # by construction: the overhead judged is the host work beyond the compiled program (program_s)
    w = lm.get("wall_over_program", lm.get("wall_over_run"))
    t.append(
        Target(
            "public fit overhead",
            "wall ≤ 1.1× the program's time",
            f"{w:.2f}× ({lm['wall_s'] * 1e3:.1f} vs {lm.get('program_s', lm['run_s']) * 1e3:.1f} ms)",
            w,
            w <= 1.1,
            "median over the timed LM fits (initial state estimated) of wall / program_s of the same call; "
            f"run_s (the whole call but compile) is {lm['run_s'] * 1e3:.1f} ms, "
            f"wall / run_s {lm['wall_over_run']:.2f}×",
        )
    )
    Bs = sorted(doc["batch"])
    B = 1024 if 1024 in doc["batch"] else Bs[-1]
    qnote = "" if B == 1024 else f"{'quick run: ' if q else ''}measured at B={B}"
    fb1 = doc["batch"][B]["fit_batch"]
    wb = fb1.get("wall_over_run")
    t.append(
        Target(
            "fit_batch host preparation inside its reported time",
            "wall ≤ 1.1× run_s",
            f"{wb:.2f}×",
            wb,
            wb <= 1.1,
            "; ".join(
                x
                for x in (
                    f"B={B}, 1 device, the calls after the compiling one; run_s holds the per-element preparation "
                    f"({fb1['prepare_s']:.2f} s of {fb1['run_s']:.2f} s)"
                    if fb1.get("prepare_s") is not None
                    else f"B={B}, 1 device, the calls after the compiling one",
                    qnote,
                )
                if x
            ),
        )
    )
    c = lm["compile_s"]
    t.append(
        Target(
            "fit compile, no regression",
            f"≤ {BASE_FIT_COMPILE_S:.2f} s (today's)",
            f"{c:.2f} s",
            c / BASE_FIT_COMPILE_S,
            c <= BASE_FIT_COMPILE_S,
            "LM, first call; today's = benchmarks/results/all.json at the start of session 8 (2026-12-16 run)",
        )
    )
    cb = fb1["compile_s"] / c
    t.append(
        Target(
            "fit_batch compile vs fit compile",
            "≤ 2×",
            f"{cb:.2f}× ({fb1['compile_s']:.2f} vs {c:.2f} s)",
            cb,
            cb <= 2.0,
            "; ".join(x for x in ("same run, first calls", qnote) if x),
        )
    )
    lbl, fb = best_config(doc, B)
    conv = fb["converged"] == 1.0
    cn = f"{100 * fb['converged']:.1f} % converged ({lbl})"
    x = fb["fits_per_s"] * lm["run_s"]
    t.append(
        _ratio_target(
            "fit_batch vs a loop of identification.fit, B=1024",
            "≥ 8× throughput, all converged",
            x,
            8.0,
            f"{x:.2f}×, {cn}",
            "; ".join(
                x_
                for x_ in (
                    f"loop = 1 / run_s of one fit; against the public calls' wall time: "
                    f"{fb['fits_per_s'] * lm['wall_s']:.2f}×",
                    qnote,
                )
                if x_
            ),
            conv,
        )
    )
    lp = doc.get("scipy_numba_loop")
    x = fb["fits_per_s"] / lp["fits_per_s"] if lp else None
    t.append(
        _ratio_target(
            "fit_batch vs the scipy+numba loop, B=1024",
            "≥ 15× throughput, all converged",
            x,
            15.0,
            f"{x:.2f}×, {cn}" if x else "",
            "; ".join(x_ for x_ in ("issue 20's goal (the ≥ 3× target above is the older one)", qnote) if x_),
            conv,
        )
    )
    lj = doc.get("ipopt_loop", {}).get(IPOPT_JIT)
    x = fb["fits_per_s"] / lj["fits_per_s"] if lj else None
    t.append(
        _ratio_target(
            "fit_batch vs the CasADi C code + IPOPT loop, B=1024",
            "≥ 100× throughput, all converged",
            x,
            100.0,
            f"{x:.1f}×, {cn}" if x else "",
            "skipped in the quick run" if q and x is None else "; ".join(x_ for x_ in (qnote,) if x_),
            conv,
        )
    )
    cl = doc.get("c_limit")
    if cl and cl["single"]:
        worst = max(v["rel_err_vs_lm_max"] for v in cl["single"].values())
        ev = max(max(e["grad_rel_diff"], e["hess_rel_diff"]) for e in cl["evaluation"].values())
        t.append(
            Target(
                "C limit LM reaches identification's LM optimum",
                "rel. error ≤ 1e-6; Jᵀr, JᵀJ within 1e-9 of jax.jacfwd",
                f"{worst:.2e}; {ev:.1e}",
                worst / 1e-6,
                worst <= 1e-6 and ev <= 1e-9,
                "every seed, both flavours; the C sensitivities against jax.jacfwd of the closed-form JAX residual",
            )
        )
    else:
        err = doc.get("c_limit_builds", {}).get("ieee", {}).get("error", "not measured")
        t.append(
            Target(
                "C limit LM reaches identification's LM optimum",
                "rel. error ≤ 1e-6; Jᵀr, JᵀJ within 1e-9 of jax.jacfwd",
                "not run",
                None,
                None,
                f"C limit not built: {err}",
            )
        )
    return t


def tables(doc) -> dict[str, str]:
    rows = []
    for m, s in doc["single"].items():
        rows.append(
            [
                f"identification.fit {m}" + (" (initial state estimated)" if m == "lm" else ""),
                fmt_time(s["compile_s"]),
                fmt_time(s["run_s"]),
                fmt_time(s.get("wall_s")),
                s["iterations"],
                f"{100 * s['converged']:.0f} %",
                s["rel_err_vs_lm_max"],
                s["rel_err_vs_truth_max"],
                len(s["run_s_samples"]),
            ]
        )
    for name, p in doc["peers"].items():
        comp = p.get("compile_s", p.get("build_s"))
        its = statistics.median(r.get("iterations", r.get("nfev", 0)) for r in p["fits"])
        rows.append(
            [
                name,
                fmt_time(comp),
                fmt_time(p["seconds"]),
                fmt_time(p["seconds"]),
                its,
                f"{100 * p['converged']:.0f} %",
                p["rel_err_vs_lm_max"],
                p["rel_err_vs_truth_max"],
                len(p["samples"]),
            ]
        )
    single = md_table(
        [
            "fit",
            "compile / build",
            "fit time (median; run_s)",
            "public call wall (median)",
            "iterations (scipy: nfev)",
            "converged",
            "max rel. err vs LM optimum",
            "max rel. err vs truth",
            "fits timed",
        ],
        rows,
    )
    brows = []
    for B, e in sorted(doc["batch"].items()):
        for name, key in (
            ("identification.fit_batch lm", "fit_batch"),
            ("identification.fit_batch lm, every core a device (new process)", "fit_batch_devices"),
            ("identification.fit_batch lm, initial state known, 1 device", "fit_batch_known"),
            ("naive JAX LM (vmap)", "naive_jax_lm"),
        ):
            if key in e:
                r = e[key]
                if key == "fit_batch_devices":
                    name = f"identification.fit_batch lm, {r['devices']} devices (new process, use_cpu_devices)"
                elif key == "fit_batch":
                    name += f", {doc.get('main_devices', 1)} device" + ("s" if doc.get("main_devices", 1) > 1 else "")
                brows.append(
                    [
                        name,
                        B,
                        r["fits_per_s"],
                        f"{100 * r['converged']:.1f} %",
                        fmt_time(r["run_s"]),
                        fmt_time(r["compile_s"]),
                        f"{r['iterations_median']:.0f} / {r['iterations_max']}",
                    ]
                )
    lp = doc.get("scipy_numba_loop")
    if lp:
        brows.append(
            [
                f"scipy+numba Python loop ({lp['fits_timed']} fits, extrapolated)",
                "any",
                lp["fits_per_s"],
                f"{100 * lp['converged']:.1f} %",
                fmt_time(lp["seconds"]),
                "—",
                "—",
            ]
        )
    for name, lq in doc.get("ipopt_loop", {}).items():
        pr = doc["peers"][name]
        brows.append(
            [
                f"{name.split(' (')[0]} {'(C code) ' if lq['jit'] else ''}Python loop "
                f"({lq['fits_timed']} of {lq['of']} fits timed, extrapolated)",
                "any",
                lq["fits_per_s"],
                f"{100 * lq['converged']:.1f} %",
                fmt_time(lq["seconds"]),
                fmt_time(pr["compile_s"]),
                f"{lq['iterations_median']:.0f} / {lq['iterations_max']}",
            ]
        )
    batch = md_table(
        ["batch", "B", "fits/s", "converged", "run time", "compile / build", "iterations median / max"], brows
    )
    ratio_rows = []
    naive = any("naive_jax_lm" in e for e in doc["batch"].values())
    loops = doc.get("ipopt_loop", {})
    single_lm = doc["single"]["lm"]["run_s"]
    multi = any("fit_batch_devices" in e for e in doc["batch"].values())
    for B, e in sorted(doc["batch"].items()):
        nv = e.get("naive_jax_lm")
        one = e["fit_batch"]
        best_lbl = best_config(doc, B)[0]
        for lbl, fb in batch_configs(doc, B):
            row = [B, lbl + (" (best)" if multi and lbl == best_lbl else ""), fb["fits_per_s"]]
            if multi:
                row += [fb["fits_per_s"] / one["fits_per_s"], fb.get("rel_diff_vs_one_device_max", 0.0)]
            row += [fb["fits_per_s"] / lp["fits_per_s"] if lp else None, fb["fits_per_s"] * single_lm]
            row += [fb["fits_per_s"] / lq["fits_per_s"] for lq in loops.values()]
            if naive:
                row += [
                    fb["fits_per_s"] / nv["fits_per_s"] if nv else None,
                    f"{100 * nv['frac_within_1e-6_of_fit_batch']:.1f} %" if nv and fb is one else "—",
                ]
            ratio_rows.append(row)
    hdr = ["B", "fit_batch on", "fits/s"]
    if multi:
        hdr += ["/ 1 device", "max rel. diff of the estimates vs 1 device"]
    hdr += ["/ scipy+numba loop", "/ loop of identification.fit"]
    hdr += [f"/ {'IPOPT (C code)' if lq['jit'] else 'IPOPT'} loop" for lq in loops.values()]
    if naive:
        hdr += ["/ naive JAX LM (vmap)", "naive LM within 1e-6 of fit_batch"]
    ratios = md_table(hdr, ratio_rows, align="ll" + "r" * (len(hdr) - 2))
    out = {
        "single": "Single fit (median over seeds; the compiling call is excluded)\n\n" + single,
        "batch": "Batch throughput\n\n" + batch,
        "batch_ratios": "Batch ratios (same run; the all-cores process ran right after this process's fit_batch "
        "calls, one after the other, not interleaved)\n\n" + ratios,
    }
    out.update(_ipopt_tables(doc))
    out.update(_issue20_tables(doc))
    return out


def _issue20_tables(doc) -> dict[str, str]:
    out = {}
    rows = []
    for m, s in doc["single"].items():
        if s.get("wall_s") is not None:
            rows.append([f"identification.fit {m}", fmt_time(s.get("program_s")), fmt_time(s["run_s"]),
                         fmt_time(s["wall_s"]), s["wall_over_run"], s.get("wall_over_program")])  # fmt: skip
    for B, e in sorted(doc["batch"].items()):
        fb = e["fit_batch"]
        if fb.get("wall_s") is not None:
            rows.append([f"identification.fit_batch lm, B={B}", fmt_time(fb.get("program_s")), fmt_time(fb["run_s"]),
                         fmt_time(fb["wall_s"]), fb["wall_over_run"],
                         fb["wall_s"] / fb["program_s"] if fb.get("program_s") else None])  # fmt: skip
    if rows:
        out["overhead"] = (
            "The public calls' wall time against their reported run_s (the whole call but its compile: "
            "preparation, program, analysis) and the compiled program's own time program_s (medians over the "
            "non-compiling calls; fit_batch: the calls after the first, or the first minus its compile_s when it "
            "is the only one)\n\n"
            + md_table(["call", "program_s", "run_s", "wall time", "wall / run_s", "wall / program_s"], rows)
        )
    cl = doc.get("c_limit")
    if cl:
        lm = doc["single"]["lm"]
        rows = []
        for fl, e in cl["evaluation"].items():
            rows.append(
                [
                    f"C {c_limit.LABELS[fl]}: one residual + Jacobian (cost, Jᵀr, JᵀJ), 1 thread",
                    "1",
                    fmt_time(e["residual_jacobian_s"]),
                    "—",
                    f"residual alone {fmt_time(e['residual_s'])}; Jᵀr {e['grad_rel_diff']:.1e}, JᵀJ "
                    f"{e['hess_rel_diff']:.1e} from jax.jacfwd",
                ]
            )
        for fl, p in cl["single"].items():
            its = statistics.median(r["iterations"] for r in p["fits"])
            rows.append(
                [
                    f"C {c_limit.LABELS[fl]}: LM, one fit, 1 thread",
                    "1",
                    fmt_time(p["seconds"]),
                    f"{100 * p['seconds'] / lm['run_s']:.0f} %",
                    f"{its:.0f} iterations, {100 * p['converged']:.0f} % converged, max rel. err vs LM "
                    f"{p['rel_err_vs_lm_max']:.1e}",
                ]
            )
        Bs = sorted(doc["batch"])
        Bmax = Bs[-1]
        _, fb = best_config(doc, Bmax)
        for r in cl["batch"].values():
            thr = f"{r['threads']} thread{'s' if r['threads'] > 1 else ''}"
            rows.append(
                [
                    f"C {c_limit.LABELS[r['flavour']]}: LM, batch, {thr}",
                    f"{r['B']:,}",
                    f"{r['fits_per_s']:.0f} fits/s",
                    f"{100 * fb['fits_per_s'] / r['fits_per_s']:.0f} %",
                    f"{100 * r['converged']:.1f} % converged, iterations {r['iterations_median']:.0f} / "
                    f"{r['iterations_max']}; max rel. diff vs fit_batch "
                    + (f"{r['rel_diff_vs_fit_batch_max']:.1e}" if r["rel_diff_vs_fit_batch_max"] is not None else "—"),
                ]
            )
        out["c_fit"] = (
            "The C limit of the fit (`benchmarks/c_limit.c`: forward sensitivities of the RK4 scheme, normal "
            "equations accumulated per step, LM per element, lock-step per block of lanes with converged lanes "
            "masked; the same 8 unknowns, data and starting point as the scipy peers). 'jaxlag as % of it': one "
            "fit: C time / identification.fit run_s; batch: the best fit_batch configuration's fits/s / C fits/s\n\n"
            + md_table(["C limit", "B", "time or throughput", "jaxlag as % of it", "note"], rows, align="lrrrl")
        )
    uf = doc.get("user_fits")
    if uf:
        out["user_fits"] = user_fits.table(uf)
    return out


def _ipopt_tables(doc) -> dict[str, str]:
    out = {}
    ips = {n: doc["peers"][n] for n in IPOPT_VARIANTS if n in doc["peers"]}
    if ips:
        rows = []
        for name, p in ips.items():
            ev = p["evaluations_s"]
            calls = p["evaluation_calls"]
            other = sum(v for k, v in ev.items() if k not in ("nlp_hess_l", "nlp_jac_g"))
            rows.append(
                [
                    name,
                    fmt_time(p["translate_s"]),
                    fmt_time(p["nlp_build_s"]),
                    fmt_time(p["first_prepare_s"]),
                    fmt_time(p["prepare_s"]),
                    fmt_time(p["solve_s"]),
                    f"{fmt_time(ev.get('nlp_hess_l'))} ({calls.get('nlp_hess_l', 0)}×)",
                    f"{fmt_time(ev.get('nlp_jac_g'))} ({calls.get('nlp_jac_g', 0)}×)",
                    fmt_time(other),
                    fmt_time(p["ipopt_internal_s"]),
                    fmt_time(p["analysis_s"]),
                    fmt_time(p["seconds"]),
                    f"{p['iterations']:.0f}",
                ]
            )
        out["ipopt_profile"] = (
            "CasADi + IPOPT: where the time of one fit goes (one-time: translation, NLP build [+ C compile], first "
            "prepare [+ the stage-input JIT]; per fit: medians over the timed fits, which reuse the built solver with "
            "the data as NLP parameters)\n\n"
            + md_table(
                [
                    "fit",
                    "translation (once)",
                    "NLP build (once)",
                    "first prepare (once)",
                    "prepare",
                    "IPOPT solve",
                    "of which Lagrangian Hessian",
                    "constraint Jacobian",
                    "other evaluations",
                    "IPOPT itself",
                    "uncertainty",
                    "whole fit call",
                    "iterations",
                ],
                rows,
            )
        )
        lm = doc["single"]["lm"]["run_s"]
        loops = doc.get("ipopt_loop", {})
        head, r1 = ["", *ips], ["one fit: IPOPT time / LM time", *[p["seconds"] / lm for p in ips.values()]]
        rows = [r1]
        for B in sorted(doc["batch"]):
            for lbl, r in batch_configs(doc, B):
                fb = r["fits_per_s"]
                rows.append(
                    [
                        f"B={B}: fit_batch ({lbl}) fits/s / IPOPT loop fits/s",
                        *[fb / loops[n]["fits_per_s"] if n in loops else None for n in ips],
                    ]
                )
        rows.append(["IPOPT loop fits/s", *[loops[n]["fits_per_s"] if n in loops else None for n in ips]])
        rows.append(
            [
                "max rel. diff IPOPT vs fit_batch (loop fits)",
                *[loops[n]["rel_diff_vs_fit_batch_max"] if n in loops else None for n in ips],
            ]
        )
        out["jax_vs_ipopt"] = (
            "JAX against CasADi + IPOPT (same run; > 1: JAX faster; IPOPT time = the whole "
            "fit call with the solver built)\n\n" + md_table(head, rows)
        )
    tr = doc.get("translation")
    if tr:
        rows = [
            [
                name,
                v["n"],
                v["n_params"],
                fmt_time(v["first_s"]),
                fmt_time(v["total_s"]),
                fmt_time(v["translate_s"]),
                fmt_time(v["derive_s"]),
                v["rhs_instructions"],
            ]
            for name, v in tr.items()
        ]
        out["translation"] = (
            f"JAX -> CasADi translation per model (`jaxlag.casadi.CasadiModel(system)`: jaxpr -> SX, "
            f"then the EOM by CasADi's AD; median of {next(iter(tr.values()))['repeats']} after the "
            "first)\n\n"
            + md_table(
                [
                    "model",
                    "n",
                    "params",
                    "first build",
                    "median build",
                    "translation",
                    "CasADi AD of the EOM",
                    "rhs instructions",
                ],
                rows,
            )
        )
    dc = doc.get("demo_cache")
    if dc and len(dc.get("runs", [])) == 2:
        a, b = dc["runs"]
        out["demo_cache"] = (
            "Persistent compilation cache: `jaxlag demo` in two new processes, one after the other, sharing a new "
            f"empty cache directory (`JAXLAG_CACHE_DIR`; {dc['cache_entries']} entries written)\n\n"
            + md_table(
                ["process", "wall time", "fit compile", "fit run"],
                [
                    ["first (cold, fills the cache)", *(fmt_time(a[k]) for k in ("wall_s", "compile_s", "run_s"))],
                    ["second (reads the cache)", *(fmt_time(b[k]) for k in ("wall_s", "compile_s", "run_s"))],
                    ["second / first", dc["wall_ratio"], dc["compile_ratio"], "—"],
                ],
            )
        )
    return out


def print_report(doc) -> None:
    _print_report(doc, "fit", TABLE_ORDER["fit"])


def main(argv=None) -> dict:
    ap = benchmark_parser(
        "python -m benchmarks.fit", __doc__.splitlines()[0], "LM only, B = 64, no IPOPT, fewer seeds", "fit.json"
    )
    ap.add_argument("--batch-sizes", type=int, nargs="+", help="override the fit_batch sizes")
    a = ap.parse_args(argv)
    wait_for_load(a.max_load, a.max_wait)
    settings = {"batch_sizes": tuple(a.batch_sizes)} if a.batch_sizes else None
    doc = run(quick=a.quick, write=not a.no_write, settings=settings, out_dir=a.out)
    print_report(doc)
    return doc


if __name__ == "__main__":
    main()
