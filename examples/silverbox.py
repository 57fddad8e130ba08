"""Identify the Silverbox electronic Duffing oscillator and report the benchmark's free-run errors.

    python examples/silverbox.py                       # shipped data (data/silverbox/SNLS80mV.npz)
    python examples/silverbox.py --train-samples 5000  # fit on the first 5000 training samples only
    python examples/silverbox.py --source /work/shared/data/silverbox

Protocol (the benchmark's official split, 0-based slices of SNLS80mV)
--------
* train: the first 75 % of ``[40650:127400]`` → ``[40650:105712]`` (65 062 samples, multisine);
* test: the last 25 % → ``[105712:127400]`` (21 688 samples);
* arrow test: ``[100:40575]`` (40 475 samples, growing-amplitude noise: extrapolates in amplitude).

1. Equation error: ``(y, ẏ, ÿ)`` by Savitzky–Golay (11 samples, degree 6, uniform fs = 610.35 Hz);
   ``ÿ + a ẏ + b y + c y³ = gain·u + offset`` is linear in all five parameters: one solve.
2. Output error: ``identification.fit`` (single shooting, RK4 with 2 substeps per sample, initial
   state estimated) on the training part, warm-started from step 1. ``--shooting multiple`` uses
   multiple shooting instead (useful from a poor start).
3. Free run: ``jaxlag.simulate`` (jitted ``lax.scan``) over the test and arrow parts from the state
   at their first sample (y measured, ẏ by central difference); RMS error in mV over every sample.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # use this checkout's jaxlag/identification

import numpy as np  # noqa: E402

import identification as idf  # noqa: E402
import jaxlag  # noqa: E402
from identification.equation_error import equation_error_data, fit_equation_error  # noqa: E402
from jaxlag.models.rigs.silverbox import DEFAULTS, FS, SPLIT, load, silverbox  # noqa: E402

FREE = ("a", "b", "c", "gain", "offset")


def equation_error(system, t, u, y, window=11, order=6):
    e = equation_error_data(system, t=t, q=y[:, None], u=u[:, None], window=window, order=order)
    guess = {k: (v if v != 0 else 1.0) for k, v in DEFAULTS.items()}
    return fit_equation_error(system, e, guess=guess, fixed={}, positive=())


def output_error(system, t, u, y, guess, substeps=2, shooting="single", segments=None):
    exp = idf.Experiment(t=t, observations={"y": y}, inputs={"u": u})
    kw = {"shooting": "multiple", "segments": segments or max(2, len(t) // 1000)} if shooting == "multiple" else {}
    return idf.fit(system, exp, guess=dict(guess), fixed={}, positive=("a", "b", "c", "gain"), substeps=substeps, **kw)


def free_run(system, params, t, u, y, substeps=2):
    """Simulate from the measured state at the first sample; returns the simulated output."""
    yd0 = (y[1] - y[0]) * FS if len(y) < 3 else (y[2] - y[0]) * FS / 2  # central difference at sample 1
    y0 = y[0] if len(y) < 3 else y[1]
    k = 0 if len(y) < 3 else 1
    tr = jaxlag.simulate(
        system=system, params=params, q0=[y0], qd0=[yd0], ts=t[k:], inputs=u[k:, None], substeps=substeps
    )
    ys = np.asarray(tr.q[:, 0])
    return np.concatenate([y[:k], ys])


def rms_mv(e) -> float:
    return float(1e3 * np.sqrt(np.mean(np.asarray(e) ** 2)))


def plot(t, y, ysim, name, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    ax[0].plot(t, 1e3 * y, color="0.5", lw=0.6, label="measured V2")
    ax[0].plot(t, 1e3 * ysim, "C0", lw=0.5, label="free-run simulation")
    ax[0].set_ylabel("output y [mV]")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[1].plot(t, 1e3 * (y - ysim), "C3", lw=0.5, label=f"error (RMS {rms_mv(y - ysim):.3f} mV)")
    ax[1].set_ylabel("error [mV]")
    ax[1].set_xlabel("time [s]")
    ax[1].legend(loc="upper right", fontsize=8)
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle(f"Silverbox, {name} part: measured vs free-run simulation of the identified Duffing model")
    fig.tight_layout()
    path = out / f"silverbox_{name}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--source",
        default=None,
        help="a Silverbox .csv or .npz, or a folder with SNLS80mV.csv (default: shipped data/)",
    )
    ap.add_argument("--train-samples", type=int, default=None, help="fit on the first N training samples")
    ap.add_argument("--substeps", type=int, default=2, help="RK4 steps per sample interval")
    ap.add_argument("--shooting", choices=("single", "multiple"), default="single")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "figures"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    system = silverbox()
    t, u, y = load(args.source)
    a, b = SPLIT["train"]
    if args.train_samples:
        b = min(b, a + int(args.train_samples))
    tr = slice(a, b)
    print(f"Silverbox SNLS80mV: {len(t)} samples at {FS:.2f} Hz; output RMS {rms_mv(y):.1f} mV")
    print(f"train [{a}:{b}] ({b - a} samples), test {list(SPLIT['test'])}, arrow {list(SPLIT['arrow'])}")

    ee = equation_error(system, t[tr], u[tr], y[tr])
    print(f"\n[1] equation error ({ee.method}): " + ", ".join(f"{k} = {ee.params[k]:.5g}" for k in FREE))

    t0 = time.perf_counter()
    oe = output_error(system, t[tr], u[tr], y[tr], ee.guess(), args.substeps, args.shooting)
    print(
        f"[2] output error ({args.shooting} shooting, RK4 x{args.substeps}): {oe.reason} after "
        f"{oe.iterations} iterations ({time.perf_counter() - t0:.1f} s; compile {oe.timings['compile_s']:.1f} s)"
    )
    ref = {"a": 41.0, "b": 1.85e5, "c": 7.5e5, "gain": 1.95e5}
    print(f"    {'param':>7} {'equation error':>15} {'output error':>15} {'README reference':>17}")
    for k in FREE:
        r = f"{ref[k]:17.4g}" if k in ref else f"{'-':>17}"
        print(f"    {k:>7} {ee.params[k]:15.6g} {oe.params[k]:15.6g} {r}")
    q = oe.fit_quality["y"]
    print(f"    training fit: RMS {1e3 * q['rms']:.3f} mV ({q['fit_percent']:.2f} %)")

    results = {
        "train": [a, b],
        "equation_error": ee.params,
        "output_error": oe.params,
        "output_error_stderr": oe.stderr,
        "free_run_rms_mV": {},
    }
    print("\n[3] free-run RMS error [mV] (target <= 1.5 mV; README reference fit ~1 mV)")
    for name in ("test", "arrow"):
        lo, hi = SPLIT[name]
        s = slice(lo, hi)
        t1 = time.perf_counter()
        ysim = free_run(system, oe.params, t[s], u[s], y[s], args.substeps)
        dt_sim = time.perf_counter() - t1
        ysim_ee = free_run(system, ee.params, t[s], u[s], y[s], args.substeps)
        e = y[s] - ysim
        results["free_run_rms_mV"][name] = {
            "output_error": rms_mv(e),
            "equation_error": rms_mv(y[s] - ysim_ee),
            "signal_rms": rms_mv(y[s]),
        }
        print(
            f"  {name:>5} ({hi - lo} samples, signal RMS {rms_mv(y[s]):.1f} mV): output error {rms_mv(e):.3f} mV"
            f"  (equation-error parameters: {rms_mv(y[s] - ysim_ee):.2f} mV; simulate {dt_sim:.2f} s)"
        )
        path = plot(t[s], y[s], ysim, name, out)
        print(f"        figure: {path}")
    (out / "silverbox.json").write_text(json.dumps(results, indent=1, default=float))
    print(f"\nsummary: {out / 'silverbox.json'}\ntotal {time.perf_counter() - t_start:.0f} s")
    return results


if __name__ == "__main__":
    main()
