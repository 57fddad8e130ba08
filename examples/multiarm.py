"""Identify the MultiArm rig's single and double pendulum from free swings; simulate every segment.

    python examples/multiarm.py                 # both pendulums, shipped data (data/multiarm_pendulum)
    python examples/multiarm.py --arms 1        # the single pendulum only (~1 min)
    python examples/multiarm.py --source /work/shared/data/multiarm_pendulum     # all 26 double segments

Protocol
--------
The rig's "training segments" are consecutive pieces of one free-swing record per pendulum (each
starts one sample after the previous one ends; amplitudes decay along the record).

* Identifiability: a free swing fixes the equations only up to a common factor, so the masses and
  ``g`` (and for two arms ``a2``) are fixed — masses at the published values, ``g`` = 9.81 — and
  the rest is fitted: ``I1, k1`` for one arm; ``a1, L1, I1, I2, k1`` for two. The elbow damping
  ``k2`` is not determined by these swings (left free it creeps to 0 and stops LM converging; the
  published value 1e-5 sits at what looks like their lower bound), so it is fixed at 0. Parameter
  sets are compared through the combinations the data determine
  (:func:`jaxlag.models.rigs.multiarm.identifiable`).
* Fit segments: single pendulum segments 0–1 (18 s), double pendulum segments 0–7 (21 s, the larger
  swings). Validation: every other segment (shipped: double 8–15; ``--source``: 8–25).
* Step 1, equation error on the fit segments (SG filter, 41 samples = 41 ms, degree 4; linear for one
  arm, LM for two since ``L1`` and ``a1`` enter quadratically).
* Step 2, output error with multiple shooting: the fit segments joined into one experiment,
  subsampled (single: 200 Hz, double: 100 Hz; RK4 substeps keep the step ≤ 5 ms), cut into shooting
  windows of ≈ 2.3–2.7 s whose initial states are estimated (``identification.fit(...,
  shooting="multiple", polish=False)``: a single-shooting polish over a 10 s chaotic record would
  throw the estimate away), warm-started from step 1. Observed: the angles and the rig's measured
  angular velocities, weighted 1/(1 mrad) and 1/(50 mrad/s).
* Figure of merit: each segment simulated at 1 kHz from its first sample (measured θ, θ̇), RMS angle
  error per arm, with our parameters and with the published ones.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from functools import partial
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # use this checkout's jaxlag/identification

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import identification as idf  # noqa: E402
from identification.equation_error import equation_error_data, fit_equation_error  # noqa: E402
from jaxlag.models.rigs.multiarm import PUBLISHED, identifiable, load_segments, multiarm  # noqa: E402
from jaxlag.simulate import simulate_core  # noqa: E402

CONFIG = {
    1: {
        "fixed": ("m1", "a1"),
        "free": ("I1", "k1"),
        "train": (0, 1),
        "every": 5,
        "substeps": 1,
        "windows_per_segment": 4,
        "extra_fixed": {},
    },
    2: {
        "fixed": ("m1", "m2", "a2"),
        "free": ("a1", "I1", "k1", "L1", "I2"),
        "train": tuple(range(8)),
        "every": 10,
        "substeps": 2,
        "windows_per_segment": 1,
        "extra_fixed": {"k2": 0.0},
    },
}
#: output-error weights: 1/σ with σ = 1 mrad for angles and 50 mrad/s for the measured velocities (the
#: spread of the rig's θ̇ around the SG derivative of its θ)
NOISE = {"angle": 1e-3, "velocity": 5e-2}
G = 9.81
SG_WINDOW = 41


def fixed_parameters(n):
    return {**{k: PUBLISHED[n][k] for k in CONFIG[n]["fixed"]}, "g": G, **CONFIG[n]["extra_fixed"]}


@partial(jax.jit, static_argnums=(0, 5))
def _simulate_segments(system, params, q0, qd0, ts, substeps):
    def one(q0_, qd0_, ts_):
        return simulate_core(system, params, q0_, qd0_, ts_, substeps=substeps).q

    return jax.vmap(one)(q0, qd0, ts)


def simulate_segments(system, params, segments, substeps=1):
    """Every segment simulated from its first sample (θ, θ̇ as measured), at the data's sample times."""
    n = system.n
    Y0 = np.stack([Y[0] for _, Y in segments])
    T = np.stack([t for t, _ in segments])
    P = {k: jnp.asarray(float(v)) for k, v in params.items()}
    return np.asarray(
        _simulate_segments(system, P, jnp.asarray(Y0[:, :n]), jnp.asarray(Y0[:, n:]), jnp.asarray(T), int(substeps))
    )


def segment_rms(system, params, segments):
    """RMS angle error per segment and arm, shape (S, n) [rad]."""
    Q = simulate_segments(system, params, segments)
    Y = np.stack([Y[:, : system.n] for _, Y in segments])
    return np.sqrt(np.mean((Q - Y) ** 2, axis=1))


def identify(n, segments, verbose=True):
    """Equation error, then multiple-shooting output error, on the configured fit segments."""
    cfg = CONFIG[n]
    system = multiarm(n)
    fixed = fixed_parameters(n)
    train = [segments[i] for i in cfg["train"]]
    ee_data = [equation_error_data(system, t=t, q=Y[:, :n], window=SG_WINDOW, order=4) for t, Y in train]
    t0 = time.perf_counter()
    ee = fit_equation_error(
        system, ee_data, guess={k: PUBLISHED[n][k] for k in cfg["free"]}, fixed=fixed, positive=cfg["free"]
    )
    t_ee = time.perf_counter() - t0
    T = np.concatenate([t for t, _ in train])
    Y = np.concatenate([Y for _, Y in train])
    k = cfg["every"]
    obs = {f"theta{i + 1}": Y[::k, i] for i in range(n)}
    obs.update({f"theta{i + 1}_dot": Y[::k, n + i] for i in range(n)})
    noise = {name: NOISE["velocity" if name.endswith("_dot") else "angle"] for name in obs}
    exp = idf.Experiment(t=T[::k], observations=obs, noise=noise)
    windows = cfg["windows_per_segment"] * len(train)
    t0 = time.perf_counter()
    oe = idf.fit(
        system,
        exp,
        guess=ee.guess(),
        fixed=fixed,
        shooting="multiple",
        segments=windows,
        polish=False,
        substeps=cfg["substeps"],
        positive=cfg["free"],
        max_iter=60,
        options={"ftol": 1e-7},
    )
    t_oe = time.perf_counter() - t0
    if verbose:
        print(
            f"  equation error ({ee.method}, {ee.n_samples} samples, {t_ee:.0f} s): "
            + ", ".join(f"{k} = {ee.params[k]:.4g}" for k in cfg["free"])
        )
        print(
            f"  output error, multiple shooting ({windows} windows over {T[-1] - T[0]:.1f} s at "
            f"{1 / np.median(np.diff(T[::k])):.0f} Hz, RK4 x{cfg['substeps']}): {oe.reason} after "
            f"{oe.iterations} iterations ({t_oe:.0f} s, compile {oe.timings['compile_s']:.0f} s)"
        )
    return system, ee, {**fixed, **oe.params}, oe


def report(n, segments, out: Path, verbose=True):
    cfg = CONFIG[n]
    label = {1: "single", 2: "double"}[n]
    print(
        f"\n=== {label} pendulum: {len(segments)} segments of {segments[0][0][-1] - segments[0][0][0]:.2f} s; "
        f"fit on {list(cfg['train'])}; fixed {fixed_parameters(n)}"
    )
    system, ee, oe_params, oe = identify(n, segments, verbose)
    sets = {"output error": oe_params, "equation error": ee.params, "published": PUBLISHED[n]}
    rms = {name: segment_rms(system, p, segments) for name, p in sets.items()}
    val = [i for i in range(len(segments)) if i not in cfg["train"]]
    print("  per-segment RMS angle error [mrad] from the first sample (mean over arms; * = fit segment):")
    marks = [("*" if i in cfg["train"] else "") + str(i) for i in range(len(segments))]
    print("    segment   " + " ".join(f"{m:>6}" for m in marks))
    for name, r in rms.items():
        print(f"    {name[:14]:>14} " + " ".join(f"{1e3 * v:6.1f}" for v in r.mean(axis=1)))
    summary = {}
    for name, r in rms.items():
        summary[name] = {
            "validation_mean_mrad": (1e3 * r[val].mean(axis=0)).tolist(),
            "validation_median_mrad": (1e3 * np.median(r[val], axis=0)).tolist(),
            "fit_segments_mean_mrad": (1e3 * r[list(cfg["train"])].mean(axis=0)).tolist(),
        }
    print(
        "  validation segments, mean RMS per arm [mrad]: "
        + "   ".join(
            f"{name}: " + " / ".join(f"{v:.2f}" for v in s["validation_mean_mrad"]) for name, s in summary.items()
        )
    )
    print("  identifiable combinations:")
    combos = {name: identifiable(p, n) for name, p in sets.items()}
    for key in combos["published"]:
        print(f"    {key:<42} " + "  ".join(f"{name}: {combos[name][key]:.5g}" for name in sets))
    print(
        "  parameters (output error vs published): "
        + ", ".join(f"{k} {oe_params[k]:.4g}/{PUBLISHED[n][k]:.4g}" for k in cfg["free"])
    )
    path = plot(system, n, segments, sets, rms, val, out)
    print(f"  figure: {path}")
    return {
        "params": {k: {name: float(p[k]) for name, p in sets.items()} for k in PUBLISHED[n]},
        "oe_stderr": oe.stderr,
        "rms": summary,
        "per_segment_mrad": {name: (1e3 * r).tolist() for name, r in rms.items()},
        "identifiable": combos,
        "fit_segments": list(cfg["train"]),
        "validation_segments": val,
        "oe_reason": oe.reason,
    }


def plot(system, n, segments, sets, rms, val, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    show = val[0]
    t, Y = segments[show]
    fig, axes = plt.subplots(3, 1, figsize=(11, 8))
    sims = {
        name: simulate_segments(system, p, [segments[show]])[0] for name, p in sets.items() if name != "equation error"
    }
    ax = axes[0]
    for i in range(n):
        ax.plot(t, Y[:, i], color=f"C{i}", lw=2.5, alpha=0.35, label=f"theta{i + 1} measured")
        ax.plot(
            t,
            sims["output error"][:, i],
            color=f"C{i}",
            ls="--",
            lw=1.0,
            label=f"theta{i + 1} simulated (output-error parameters)",
        )
    ax.set_ylabel("angle [rad] (π = hanging)")
    ax.set_xlabel("time [s]")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(f"segment {show} (not used for fitting), simulated from its first sample")
    ax = axes[1]
    for (name, q), ls in zip(sims.items(), ("-", ":"), strict=False):
        for i in range(n):
            ax.plot(
                t, 1e3 * (q[:, i] - Y[:, i]), color=f"C{i}", ls=ls, lw=1.0, label=f"theta{i + 1}, {name} parameters"
            )
    ax.set_ylabel("simulated − measured [mrad]")
    ax.set_xlabel("time [s]")
    ax.legend(fontsize=8, loc="upper left")
    for a in axes:
        a.grid(alpha=0.3)
    n_plots = 2
    ax = axes[n_plots]
    idx = np.arange(len(segments))
    w = 0.27
    for j, (name, r) in enumerate(rms.items()):
        ax.bar(idx + (j - 1) * w, 1e3 * r.mean(axis=1), w, label=name)
    ax.set_xlabel("segment (fit segments: " + ", ".join(str(i) for i in CONFIG[n]["train"]) + ")")
    ax.set_ylabel("RMS angle error [mrad]")
    ax.set_xticks(idx)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    fig.suptitle(f"MultiArm {'single' if n == 1 else 'double'} pendulum: free swings, measured vs simulated")
    fig.tight_layout()
    path = out / f"multiarm_{'single' if n == 1 else 'double'}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--source", default=None, help="folder with the original *_pendulum_train.npz (or one such file)")
    ap.add_argument("--arms", type=int, choices=(1, 2), nargs="*", default=(1, 2))
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "figures"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    results = {}
    for n in args.arms:
        results[{1: "single", 2: "double"}[n]] = report(n, load_segments(n, args.source), out)
    (out / "multiarm.json").write_text(json.dumps(results, indent=1, default=float))
    print(f"\nsummary: {out / 'multiarm.json'}\ntotal {time.perf_counter() - t_start:.0f} s")
    return results


if __name__ == "__main__":
    main()
