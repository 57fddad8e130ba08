"""Benchmark: the cost of derivatives of the output-error loss, reverse against forward mode, two sensitivities.

Run ``python -m benchmarks.grad [--quick]``.

Problem
-------
The cart-pendulum fit of :mod:`benchmarks.fit`: 1001 samples of ``x`` and ``θ`` (seed 0), 1000 RK4
steps, free ``m1, m2, k, b`` (log scale) and the initial state (8 unknowns ``z``), ``l`` and ``g``
fixed. The residual is ``identification.residuals.make_residual`` on the ``Problem`` that
``identification.problem.prepare(..., sensitivity=s)`` builds, with the data and fixed values as runtime
arguments (as inside a fit), for ``s`` = ``"variational"`` (the discrete variational equation of
:mod:`jaxlag.sensitivity`; ``fit``'s default) and ``"autodiff"`` (JAX differentiating the ``lax.scan``;
``fit_batch``'s default).

Figures
-------
For each batch size ``B`` (1 and 1024; quick: 1 and 16) and each sensitivity, three programs, each
``jax.jit``-compiled on its own (compile time = trace + lower + XLA compile, reported apart):

* **loss** ``0.5‖r(z)‖²``;
* **grad** ``jax.grad(loss)(z)`` (reverse mode, all 8 unknowns);
* **jacfwd** ``jax.jacfwd`` of the residuals w.r.t. ``(m1, m2, k, b)`` (4 columns, forward mode; the
  initial state held at its value).

``B = 1`` is the un-vmapped program; ``B > 1`` is ``jax.vmap`` of it over ``z`` and the data (the seed-0
record repeated, every element started from its own ``z``: the guess and the data-based initial state,
perturbed by 5 % and 1e-3). All six programs of one ``B`` are timed interleaved
(:func:`benchmarks.common.time_interleaved`); figures are medians after a warm-up call. At ``B = 1024``
a call takes seconds, so each program gets 2–3 timed calls. Ratios: grad / loss, jacfwd / loss,
grad / jacfwd (reverse against forward mode), and autodiff / variational per program; the
derivatives of the two sensitivities are compared element by element.
"""

from __future__ import annotations

import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from identification.problem import prepare
from identification.residuals import make_residual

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
    time_interleaved,
    wait_for_load,
)
from .common import print_report as _print_report
from .fit import FIXED, GUESS, cart_model, experiment

NAME = "grad"
SENSITIVITIES = ("variational", "autodiff")
PROGRAMS = ("loss", "grad", "jacfwd")
N_PARAMS = 4  # m1, m2, k, b: the first entries of z
# timing per batch size: small B like the simulate benchmark; at large B a call takes seconds
# sensitivities: "both" at every B, or {B: (names,)}: the quick run's 1-minute limit leaves room for 6 compiles
# (~2.5 s each), not 12, so it times identification.fit's default (variational) only
FULL = {
    "sizes": (1, 1024),
    "sensitivities": "both",
    "small": {"repeats": 7, "min_repeats": 3, "min_time": 0.05, "budget": 2.0},
    "large": {"repeats": 3, "min_repeats": 2, "min_time": 0.0, "budget": 7.0},
}
QUICK = {
    "sizes": (1, 8),
    "sensitivities": {1: ("variational",), 8: ("variational",)},
    "small": {"repeats": 3, "min_repeats": 2, "min_time": 0.02, "budget": 0.3},
    "large": {"repeats": 2, "min_repeats": 1, "min_time": 0.0, "budget": 2.0},
}
LARGE_B = 256  # from this size on, the "large" timing settings


def programs(cart, e, sensitivity: str):
    """``({name: fun(z, data, fixed)}, (z0, data, fixed))`` for one sensitivity."""
    problem, _, fixed_v, data, z0 = prepare(cart, [e], guess=GUESS, fixed=FIXED, sensitivity=sensitivity)
    fixed = {k: jnp.asarray(v) for k, v in fixed_v.items()}

    def residual(z, d, f):
        return make_residual(problem, d, f)(z)

    def loss(z, d, f):
        r = residual(z, d, f)
        return 0.5 * jnp.sum(r * r)

    def grad(z, d, f):
        return jax.grad(loss)(z, d, f)

    def jacfwd(z, d, f):
        return jax.jacfwd(lambda th: residual(jnp.concatenate([th, z[N_PARAMS:]]), d, f))(z[:N_PARAMS])

    return {"loss": loss, "grad": grad, "jacfwd": jacfwd}, (z0, data, fixed)


def batch_args(z0, data, fixed, B: int, seed: int = 0):
    """``B`` starting points around ``z0`` (5 % on the log-parameters, 1e-3 on the initial state), the data
    repeated ``B`` times, and the shared fixed values."""
    rng = np.random.default_rng(seed)
    scale = np.r_[np.full(N_PARAMS, 0.05), np.full(z0.shape[0] - N_PARAMS, 1e-3)]
    Z = jnp.asarray(np.asarray(z0)[None, :] + scale[None, :] * rng.standard_normal((B, z0.shape[0])))
    D = jax.tree_util.tree_map(lambda a: jnp.asarray(np.repeat(np.asarray(a)[None], B, axis=0)), data)
    return Z, D, fixed


def _rel_diff(a, b, batched: bool) -> float:
    """Largest, over the batch, of ``max|a - b| / max|b|`` per element."""
    a, b = np.asarray(a), np.asarray(b)
    if not batched:
        a, b = a[None], b[None]
    a, b = a.reshape(a.shape[0], -1), b.reshape(b.shape[0], -1)
    return float(np.max(np.max(np.abs(a - b), axis=1) / np.maximum(np.max(np.abs(b), axis=1), 1e-300)))


def run(
    quick: bool = False,
    write: bool = True,
    settings: dict | None = None,
    in_suite: bool = False,
    out_dir: str | None = None,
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
            "free": ["m1", "m2", "k", "b"],
            "fixed": FIXED,
            "guess": GUESS,
            "data": "benchmarks.fit.experiment(cart, seed=0): 1001 samples of x and theta, 1000 RK4 steps",
            "unknowns": "z = 4 log-parameters + initial state (8)",
            "loss": "0.5 * sum(r**2), r = identification.residuals.make_residual(problem, data, fixed)(z)",
            "grad": "jax.grad(loss) w.r.t. all of z (reverse mode)",
            "jacfwd": "jax.jacfwd of r w.r.t. z[:4] = log(m1, m2, k, b) (forward mode, 4 columns)",
        },
    )
    notes: list[str] = []
    cart = cart_model()
    e = experiment(cart, 0)
    funs, base = {}, {}
    for s in SENSITIVITIES:
        funs[s], base[s] = programs(cart, e, s)
    results: dict[int, dict[str, Any]] = {}
    for B in cfg["sizes"]:
        tcfg = cfg["large" if B >= LARGE_B else "small"]
        sens = SENSITIVITIES if cfg["sensitivities"] == "both" else tuple(cfg["sensitivities"].get(B, SENSITIVITIES))
        compiled, cands, comp = {}, {}, {}
        log(f"B = {B}: compiling {len(sens) * len(PROGRAMS)} programs ...")
        for s in sens:
            z0, data, fixed = base[s]
            args = (z0, data, fixed) if B == 1 else batch_args(z0, data, fixed, B)
            for p in PROGRAMS:
                f = funs[s][p] if B == 1 else jax.vmap(funs[s][p], in_axes=(0, 0, None))
                c = compile_jax(f, *args)
                key = f"{s} {p}"
                compiled[key] = c
                comp[key] = {"total_s": c.total_s, "lower_s": c.lower_s, "xla_s": c.compile_s}
                cands[key] = lambda c=c, args=args: jax.block_until_ready(c.call(*args))
                log(f"  {key}: compile {c.total_s:.2f} s (trace+lower {c.lower_s:.2f} s)")
        log(f"B = {B}: timing {len(cands)} programs interleaved ...")
        outs: dict[str, Any] = {}
        tm = time_interleaved(
            cands,
            repeats=tcfg["repeats"],
            min_repeats=tcfg["min_repeats"],
            min_time=tcfg["min_time"],
            budget=tcfg["budget"],
            outputs=outs,
            seed=B,
        )
        per = {s: {p: tm[f"{s} {p}"].median for p in PROGRAMS} for s in sens}
        ratios = {
            s: {
                "grad/loss": per[s]["grad"] / per[s]["loss"],
                "jacfwd/loss": per[s]["jacfwd"] / per[s]["loss"],
                "grad/jacfwd": per[s]["grad"] / per[s]["jacfwd"],
            }
            for s in sens
        }
        both = len(sens) == len(SENSITIVITIES)
        vs = {p: per["autodiff"][p] / per["variational"][p] for p in PROGRAMS} if both else None
        agree = (
            {p: _rel_diff(outs[f"variational {p}"], outs[f"autodiff {p}"], B > 1) for p in PROGRAMS} if both else None
        )
        results[B] = {
            "B": B,
            "sensitivities": list(sens),
            "seconds": per,
            "per_element_s": {s: {p: v / B for p, v in d.items()} for s, d in per.items()},
            "ratios": ratios,
            "autodiff_over_variational": vs,
            "rel_diff_variational_vs_autodiff": agree,
            "compile": comp,
            "timings": {k: v for k, v in tm.items()},
            "finite": all(bool(np.all(np.isfinite(np.asarray(v)))) for v in outs.values()),
        }
        for s in sens:
            log(
                f"  {s}: loss {fmt_time(per[s]['loss'])}, grad {fmt_time(per[s]['grad'])}, "
                f"jacfwd {fmt_time(per[s]['jacfwd'])}"
            )
        del compiled, cands, outs
    if cfg["sensitivities"] != "both":
        used = sorted({x for v in cfg["sensitivities"].values() for x in v})
        notes.append(
            f"quick run: sensitivity {' and '.join(used)} only (6 compiles fit the 1-minute limit, 12 do "
            "not); both at every B, and their agreement, in the full run"
        )
    if any(B >= LARGE_B for B in cfg["sizes"]):
        notes.append(
            f"B ≥ {LARGE_B}: a call takes seconds, so each program is timed in "
            f"{cfg['large']['min_repeats']}–{cfg['large']['repeats']} calls after its warm-up call"
        )
    if in_suite:
        notes.append(
            "compile times are measured after the simulate and fit benchmarks of the same process, which "
            "warm JAX and jaxlag's scalarized-EOM cache"
        )
    doc.update(results=results, notes=notes)
    doc["targets"] = targets(doc)
    doc["tables"] = tables(doc)
    return finish(doc, NAME, t_start, write, out_dir)


def targets(doc) -> list[Target]:
    cmp = {B: r for B, r in doc["results"].items() if r["rel_diff_variational_vs_autodiff"] is not None}
    if not cmp:
        return [
            Target(
                "derivatives agree: variational vs autodiff",
                "max rel. diff ≤ 1e-8",
                "not run",
                None,
                None,
                "skipped in the quick run (one sensitivity)",
            )
        ]
    worst = max((r["rel_diff_variational_vs_autodiff"][p], B, p) for B, r in cmp.items() for p in ("grad", "jacfwd"))
    return [
        Target(
            "derivatives agree: variational vs autodiff",
            "max rel. diff ≤ 1e-8",
            f"{worst[0]:.1e}",
            worst[0] / 1e-8,
            worst[0] <= 1e-8 and all(r["finite"] for r in doc["results"].values()),
            f"grad and jacfwd, every element, B = {', '.join(map(str, cmp))} (worst: {worst[2]} at B={worst[1]})",
        )
    ]


def tables(doc) -> dict[str, str]:
    rows, crows, vrows = [], [], []
    for B, r in doc["results"].items():
        for s in r["sensitivities"]:
            sec, ra = r["seconds"][s], r["ratios"][s]
            pe = r["per_element_s"][s]
            rows.append(
                [
                    B,
                    s,
                    fmt_time(sec["loss"]),
                    fmt_time(sec["grad"]),
                    fmt_time(sec["jacfwd"]),
                    ra["grad/loss"],
                    ra["jacfwd/loss"],
                    ra["grad/jacfwd"],
                    "—" if B == 1 else " / ".join(fmt_time(pe[p]) for p in PROGRAMS),
                ]
            )
            c = r["compile"]
            crows.append(
                [
                    B,
                    s,
                    *[f"{fmt_time(c[f'{s} {p}']['total_s'])} ({fmt_time(c[f'{s} {p}']['lower_s'])})" for p in PROGRAMS],
                ]
            )
        v, a = r["autodiff_over_variational"], r["rel_diff_variational_vs_autodiff"]
        if v is not None:
            vrows.append([B, v["loss"], v["grad"], v["jacfwd"], a["loss"], a["grad"], a["jacfwd"]])
    main = md_table(
        [
            "B",
            "sensitivity",
            "loss",
            "grad (reverse)",
            "jacfwd (4 params)",
            "grad / loss",
            "jacfwd / loss",
            "grad / jacfwd",
            "per element: loss / grad / jacfwd",
        ],
        rows,
        align="ll" + "r" * 7,
    )
    comp = md_table(["B", "sensitivity", "loss", "grad", "jacfwd"], crows, align="llrrr")
    out = {
        "grad_times": "Time per call (median after warm-up; the loss, its gradient by `jax.grad`, the Jacobian of "
        "the residuals w.r.t. (m1, m2, k, b) by `jax.jacfwd`; 1000 RK4 steps, 2002 residuals)\n\n" + main,
        "grad_compile": "Compile time (jit trace + lower + XLA compile; trace + lower in parentheses)\n\n" + comp,
    }
    if vrows:
        vs = md_table(
            [
                "B",
                "loss: autodiff / variational",
                "grad: autodiff / variational",
                "jacfwd: autodiff / variational",
                "max rel. diff loss",
                "max rel. diff grad",
                "max rel. diff jacfwd",
            ],
            vrows,
        )
        out["grad_vs"] = (
            "The two sensitivities (same run; > 1: the variational form is faster) and the agreement of "
            "their results (largest over the batch of max |Δ| / max |autodiff|)\n\n" + vs
        )
    return out


def print_report(doc) -> None:
    _print_report(doc, "gradient cost", TABLE_ORDER["grad"])


def main(argv=None) -> dict:
    ap = benchmark_parser(
        "python -m benchmarks.grad",
        __doc__.splitlines()[0],
        "B = 1 and 8, variational only, fewer repeats",
        "grad.json",
    )
    ap.add_argument("--sizes", type=int, nargs="+", help="override the batch sizes")
    a = ap.parse_args(argv)
    wait_for_load(a.max_load, a.max_wait)
    doc = run(
        quick=a.quick, write=not a.no_write, settings={"sizes": tuple(a.sizes)} if a.sizes else None, out_dir=a.out
    )
    print_report(doc)
    return doc


if __name__ == "__main__":
    main()
