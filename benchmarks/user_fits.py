"""Fits users run beyond the cart-pendulum: compile and run time of the public :func:`identification.fit` call.

* **DFKI two-run output-error fit**: the DFKI double pendulum (:func:`jaxlag.models.dfki_double_pendulum`,
  14 parameters, a stiff ``atan`` Coulomb term) on two recorded excitation runs (``143601`` and
  ``143524``; the first 2 s of each, ~1000 non-uniform samples at 500 Hz, quick: 1 s), measured torques as
  inputs, 7 parameters free (``I1, I2, r2, b1, b2, cf1, cf2``, unconstrained: ``b2`` is about 0 on these
  runs, and a log transform would chase it to −∞) from the published ``model_2.0`` values (a warm
  start, as after an equation-error fit), the rest fixed (``m1`` and ``Ir`` too: a window of 1–2 s does not
  separate them), the initial state of each run estimated, single shooting, LM with ``ftol = 1e-7`` (as
  ``examples/dfki_double_pendulum.py``: on real data the model's own error dominates). The two runs have
  different sample times, so the residual has one stage per run.
* **Three-arm chain**: :func:`jaxlag.models.multiarm` with ``n_arms=3`` (the published second arm
  repeated), a synthetic free swing from its ``metadata["q0"]`` (5 s at 100 Hz, quick: 2 s; noise 1 mrad),
  ``I1, I2, I3, k1`` free from 1.2× the truth, the masses, lengths and ``g`` fixed, the initial state
  estimated.

Each is fitted twice: the first call compiles (its ``compile_s`` and ``run_s`` are reported), the second
reuses the program (its ``run_s`` and the wall time of the public call).
"""

from __future__ import annotations

import time
from typing import Any

import identification as idf
import jaxlag

from .common import fmt_time, md_table

DFKI_FREE = ("I1", "I2", "r2", "b1", "b2", "cf1", "cf2")
DFKI_RUNS = ("143601", "143524")
ARM_FREE = ("I1", "I2", "I3", "k1")


def _record(fits: list[tuple[Any, float]], truth: dict | None, extra: dict) -> dict[str, Any]:
    (r0, w0), (r1, w1) = fits
    out = {
        "compile_s": r0.timings["compile_s"],
        "first_run_s": r0.timings["run_s"],
        "first_wall_s": w0,
        "run_s": r1.timings["run_s"],
        "wall_s": w1,
        "recompile_s": r1.timings["compile_s"],
        "iterations": int(r1.iterations),
        "converged": bool(r1.converged),
        "reason": r1.reason,
        "params": {k: float(v) for k, v in r1.params.items()},
        **extra,
    }
    if truth:
        out["rel_err_vs_truth_max"] = max(abs(float(r1.params[k]) - truth[k]) / abs(truth[k]) for k in truth)
    return out


def dfki_two_run(quick: bool) -> dict[str, Any]:
    from jaxlag.models.rigs import dfki

    s = jaxlag.models.dfki_double_pendulum()
    ref = dfki.PUBLISHED["model_2.0"]
    T = 1.0 if quick else 2.0
    exps = []
    for run in DFKI_RUNS:
        d = dfki.load_run(run)
        k = d["time"] <= d["time"][0] + T
        exps.append(
            idf.Experiment(
                t=d["time"][k] - d["time"][0],
                observations={"q1": d["pos_meas1"][k], "q2": d["pos_meas2"][k]},
                inputs={"tau1": d["tau_meas1"][k], "tau2": d["tau_meas2"][k]},
            )
        )
    kw = dict(
        guess={k: ref[k] for k in DFKI_FREE},
        fixed={k: v for k, v in ref.items() if k not in DFKI_FREE},
        positive=(),  # b2 is ~0 on these runs: a log transform would chase it to -inf
        method="lm",
        options={"ftol": 1e-7},  # as examples/dfki_double_pendulum.py: real data, the model's own error dominates
    )
    fits = []
    for _ in range(2):
        t0 = time.perf_counter()
        res = idf.fit(s, exps, **kw)
        fits.append((res, time.perf_counter() - t0))
    return _record(
        fits,
        None,
        {
            "what": f"DFKI double pendulum, runs {' + '.join(DFKI_RUNS)}, first {T:g} s each, output error, "
            f"{len(DFKI_FREE)} free + 2 initial states",
            "samples": [e.n_samples for e in exps],
            "free": list(DFKI_FREE),
        },
    )


def three_arms(quick: bool) -> dict[str, Any]:
    s = jaxlag.models.multiarm(n_arms=3)
    truth = {k: float(s.defaults[k]) for k in ARM_FREE}
    T = 2.0 if quick else 5.0
    fits = []
    for seed in range(2):
        e = idf.synthetic_experiment(s, duration=T, rate=100.0, noise=1e-3, seed=seed)
        t0 = time.perf_counter()
        res = idf.fit(
            s,
            e,
            guess={k: 1.2 * v for k, v in truth.items()},
            fixed={k: v for k, v in s.defaults.items() if k not in ARM_FREE},
            method="lm",
        )
        fits.append((res, time.perf_counter() - t0))
    return _record(
        fits,
        truth,
        {
            "what": f"multiarm(n_arms=3), synthetic free swing {T:g} s at 100 Hz, {len(ARM_FREE)} free + initial state",
            "samples": [int(round(T * 100)) + 1],
            "free": list(ARM_FREE),
        },
    )


def run(quick: bool = False) -> dict[str, Any]:
    """Both fits; a fit that raises is recorded as its error (the row then says so)."""
    out = {}
    for name, fn in (("DFKI two-run output error", dfki_two_run), ("three-arm chain", three_arms)):
        try:
            out[name] = fn(quick)
        except Exception as err:  # noqa: BLE001 - a failing user path is a result, not a crash of the suite
            out[name] = {"error": f"{type(err).__name__}: {str(err).splitlines()[0][:200]}"}
    return out


def table(uf: dict[str, Any]) -> str:
    rows = []
    for name, r in uf.items():
        if "error" in r:
            rows.append([name, "—", "—", "—", "—", "—", "—", r["error"]])
            continue
        rows.append(
            [
                name,
                ", ".join(f"{n:,}" for n in r["samples"]),
                fmt_time(r["compile_s"]),
                fmt_time(r["run_s"]),
                fmt_time(r["wall_s"]),
                r["iterations"],
                "yes" if r["converged"] else f"no ({r['reason']})",
                r["what"]
                + (f"; max rel. err vs truth {r['rel_err_vs_truth_max']:.1e}" if "rel_err_vs_truth_max" in r else ""),
            ]
        )
    return (
        "Fits users run (`benchmarks/user_fits.py`): the first call's compile time, then a second call's run_s "
        "and public-call wall time\n\n"
        + md_table(
            ["fit", "samples", "compile", "run_s", "wall", "iterations", "converged", "what"], rows, align="lrrrrrll"
        )
    )
