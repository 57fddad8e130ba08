"""Identify the DFKI design C.1 double pendulum from its recorded runs, and predict measured torques.

    python examples/dfki_double_pendulum.py                 # shipped data (data/dfki_double_pendulum)
    python examples/dfki_double_pendulum.py --no-oe         # equation error only (~20 s)
    python examples/dfki_double_pendulum.py --source /work/shared/data/dfki_double_pendulum

Protocol
--------
1. ``(q, q̇, q̈)`` from the encoder angles by the non-uniform Savitzky–Golay filter
   (:mod:`identification.derivatives`, default 121 samples ≈ 0.24 s, degree 4); the measured torques
   pass through the same filter for fitting, but every R² below is against the *raw* measured torque.
2. Equation error (:mod:`identification.equation_error`): the torque is linear in
   ``I1, I2, m1, r2, Ir, b1, b2, cf1, cf2`` with ``m2``, ``r1`` fixed (they are not separable from
   torque data), so one linear least-squares solve on the five 10 s excitation runs.
3. Validation on runs not used: the two swing-ups (large angles, link 1 upright), and
   leave-one-run-out over all seven runs. R² per driven joint; on a passive joint (measured torque 0)
   the RMS of the predicted torque is reported instead, since R² is meaningless there.
4. Output error: multiple shooting (``identification.fit(..., shooting="multiple")``, 0.5 s
   segments, measured torques as inputs), warm-started from step 2, on run 143601.
5. Comparison with the authors' published ``model_1.0`` / ``model_2.0`` on the same runs, and of the
   identifiable base parameters.

Figures are written to ``--out`` (default ``examples/figures``); a JSON summary beside them.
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
from identification.equation_error import (  # noqa: E402
    equation_error_data,
    fit_equation_error,
    predict_inputs,
    r2_score,
)
from jaxlag.models.rigs.dfki import (  # noqa: E402
    PUBLISHED,
    RUNS,
    base_parameters,
    dfki_double_pendulum,
    load_run,
)

FREE = ("I1", "I2", "m1", "r2", "Ir", "b1", "b2", "cf1", "cf2")
EXCITATION = ("20230629-143339", "20230629-143524", "20230629-143601", "20230629-143704", "20230629-144115")
SWING_UP = ("20230629-154220", "20230629-154548")
PASSIVE = {"20230629-143704": 0, "20230629-144115": 1}  # run -> index of the passive joint
OE_RUN = "20230629-143601"


def fixed_parameters():
    """Geometry, gravity, gear ratio and the two inseparable parameters (m2, r1) from model_2.0."""
    ref = PUBLISHED["model_2.0"]
    return {k: v for k, v in ref.items() if k not in FREE}


def ee_data(system, run, source=None, window=121, order=4):
    d = load_run(run, source)
    q = np.stack([d["pos_meas1"], d["pos_meas2"]], axis=1)
    u = np.stack([d["tau_meas1"], d["tau_meas2"]], axis=1)
    return equation_error_data(system, t=d["time"], q=q, u=u, window=window, order=order)


def scores(system, params, data):
    """Per joint: R² against the raw measured torque (driven) or RMS predicted torque (passive)."""
    out = {}
    for run, e in data.items():
        tau_hat = predict_inputs(system, params, e)
        r2 = r2_score(e.info["u_raw"], tau_hat)
        row = {}
        for j in range(2):
            if PASSIVE.get(run) == j:
                row[f"tau{j + 1}"] = {
                    "passive": True,
                    "rms_pred": float(np.sqrt(np.mean(tau_hat[:, j] ** 2))),
                    "rms_meas": float(np.sqrt(np.mean(e.info["u_raw"][:, j] ** 2))),
                }
            else:
                row[f"tau{j + 1}"] = {"passive": False, "r2": float(r2[j])}
        out[run] = row
    return out


def fmt(cell):
    if cell["passive"]:
        return f"(passive, pred RMS {cell['rms_pred']:.3f})"
    return f"{cell['r2']:.3f}"


def fit_ee(system, data, runs):
    fixed = fixed_parameters()
    guess = {k: PUBLISHED["model_2.0"][k] for k in FREE}
    return fit_equation_error(system, [data[r] for r in runs], guess=guess, fixed=fixed, positive=())


def fit_oe(system, ee_params, run, source=None, segments=20, max_iter=40):
    d = load_run(run, source)
    exp = idf.Experiment(
        t=d["time"],
        observations={"q1": d["pos_meas1"], "q2": d["pos_meas2"]},
        inputs={"tau1": d["tau_meas1"], "tau2": d["tau_meas2"]},
    )
    return idf.fit(
        system,
        exp,
        guess={k: ee_params[k] for k in FREE},
        fixed=fixed_parameters(),
        shooting="multiple",
        segments=segments,
        polish=False,
        max_iter=max_iter,
        positive=FREE,
        options={"ftol": 1e-7},
    )


def free_run_error(system, params, run, data, source=None, duration=2.0):
    """RMS angle error of an open-loop simulation driven by the measured torques (from the filtered
    state at the first sample after the filter's edge)."""
    d = load_run(run, source)
    e = data[run]
    k0 = int(np.searchsorted(d["time"], e.t[0]))
    k1 = int(np.searchsorted(d["time"], e.t[0] + duration))
    s = slice(k0, k1)
    u = np.stack([d["tau_meas1"][s], d["tau_meas2"][s]], axis=1)
    tr = jaxlag.simulate(system=system, params=params, q0=e.q[0], qd0=e.qd[0], ts=d["time"][s], inputs=u)
    q = np.stack([d["pos_meas1"][s], d["pos_meas2"][s]], axis=1)
    return np.sqrt(np.mean((np.asarray(tr.q) - q) ** 2, axis=0)), d["time"][s], np.asarray(tr.q), q


def plot(system, sets, data, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = ("20230629-154548", "20230629-143704", "20230629-144115")
    fig, axes = plt.subplots(len(runs), 2, figsize=(12, 8), sharex="row")
    for i, run in enumerate(runs):
        e = data[run]
        for j in range(2):
            ax = axes[i, j]
            ax.plot(e.t, e.info["u_raw"][:, j], color="0.6", lw=0.6, label="measured (motor current)")
            for label, params, style in sets:
                ax.plot(e.t, predict_inputs(system, params, e)[:, j], style, lw=1.0, label=label)
            ax.set_title(f"run {run[-6:]} ({RUNS[run].split(',')[0]}): joint {j + 1}", fontsize=9)
            ax.set_ylabel(f"tau{j + 1} [N m]")
            ax.grid(alpha=0.3)
            if i == len(runs) - 1:
                ax.set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("DFKI double pendulum: measured vs predicted joint torque on runs not used for the fit")
    fig.tight_layout()
    path = out / "dfki_torque_prediction.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--source", default=None, help="folder with the original CSV files (default: shipped data/)")
    ap.add_argument("--window", type=int, default=121, help="Savitzky–Golay window [samples]")
    ap.add_argument("--order", type=int, default=4, help="Savitzky–Golay degree")
    ap.add_argument("--no-oe", action="store_true", help="skip the output-error refinement")
    ap.add_argument("--sweep", action="store_true", help="also report the sensitivity to the filter window")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "figures"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    system = dfki_double_pendulum()
    data = {r: ee_data(system, r, args.source, args.window, args.order) for r in RUNS}
    fixed = fixed_parameters()
    print(
        f"DFKI design C.1, 7 runs, SG window {args.window} samples (median step "
        f"{np.median(np.diff(data[EXCITATION[0]].t)) * 1e3:.2f} ms, non-uniform), degree {args.order}"
    )
    print(
        f"fixed: m2 = {fixed['m2']:.4f} kg, r1 = {fixed['r1']:.3f} m (model_2.0), l1 = {fixed['l1']}, "
        f"gr = {fixed['gr']:.0f}, g = {fixed['g']}"
    )

    ee = fit_ee(system, data, EXCITATION)
    print(f"\n[1] equation error on the 5 excitation runs ({ee.method}, {ee.n_samples} samples)")
    print(ee.summary(PUBLISHED["model_2.0"], "model_2.0"))

    sets = {"equation error": ee.params, "model_1.0": PUBLISHED["model_1.0"], "model_2.0": PUBLISHED["model_2.0"]}
    results = {"window": args.window, "order": args.order, "equation_error": {"params": ee.params, "stderr": ee.stderr}}
    oe = None
    if not args.no_oe:
        t0 = time.perf_counter()
        oe = fit_oe(system, ee.params, OE_RUN, args.source)
        oe_params = {**fixed, **oe.params}
        sets["output error"] = oe_params
        print(
            f"\n[2] output error, multiple shooting (20 x 0.5 s) on run {OE_RUN[-6:]}, warm-started: "
            f"{oe.reason} after {oe.iterations} iterations ({time.perf_counter() - t0:.0f} s)"
        )
        results["output_error"] = {"params": oe_params, "reason": oe.reason, "iterations": oe.iterations}

    print("\n[3] measured-torque R² on the swing-up runs (not used by any fit), joint 1 / joint 2")
    sc = {name: scores(system, p, {r: data[r] for r in SWING_UP}) for name, p in sets.items()}
    for name in sets:
        print(
            f"  {name:>15}: "
            + "   ".join(f"{r[-6:]}: {fmt(sc[name][r]['tau1'])} / {fmt(sc[name][r]['tau2'])}" for r in SWING_UP)
        )
    results["swing_up_scores"] = sc

    print("\n[4] leave-one-run-out: each run predicted by an equation-error fit on the other six")
    loo = {}
    for r in RUNS:
        fit_r = fit_ee(system, data, [k for k in RUNS if k != r])
        loo[r] = scores(system, fit_r.params, {r: data[r]})[r]
    pub = {name: scores(system, PUBLISHED[name], data) for name in ("model_1.0", "model_2.0")}
    print(f"  {'run':>8} {'what':<58} {'LOO fit':>34} {'model_1.0':>34} {'model_2.0':>34}")
    for r in RUNS:
        cells = [f"{fmt(c['tau1'])} / {fmt(c['tau2'])}" for c in (loo[r], pub["model_1.0"][r], pub["model_2.0"][r])]
        print(f"  {r[-6:]:>8} {RUNS[r]:<58} " + " ".join(f"{c:>34}" for c in cells))
    driven = [c["r2"] for r in RUNS for c in loo[r].values() if not c["passive"]]
    print(
        f"  driven joints, LOO: median R² {np.median(driven):.3f}, min {np.min(driven):.3f}, "
        f"{sum(v >= 0.85 for v in driven)}/{len(driven)} at or above 0.85"
    )
    results["leave_one_out"] = loo
    results["published_scores"] = pub

    print("\n[5] identifiable base parameters")
    names = list(base_parameters(ee.params))
    print(f"  {'':>12} " + " ".join(f"{n:>12}" for n in names))
    for name, p in sets.items():
        b = base_parameters(p)
        print(f"  {name[:12]:>12} " + " ".join(f"{b[n]:12.4g}" for n in names))
    results["base_parameters"] = {name: base_parameters(p) for name, p in sets.items()}

    print("\n[6] open-loop simulation driven by the measured torques, 2 s: RMS angle error [rad], q1 / q2")
    fr = {}
    for r in ("20230629-143704", "20230629-144115", "20230629-154548"):
        row = {}
        for name, p in sets.items():
            row[name] = free_run_error(system, p, r, data, args.source)[0].tolist()
        fr[r] = row
        print(f"  {r[-6:]}: " + "   ".join(f"{n}: {v[0]:.3f} / {v[1]:.3f}" for n, v in row.items()))
    results["free_run_rms_rad"] = fr

    if args.sweep:
        print("\n[7] sensitivity to the SG window (equation error on the excitation runs -> swing-ups)")
        for w in (41, 81, 121, 161, 201):
            dw = {r: ee_data(system, r, args.source, w, args.order) for r in RUNS}
            fw = fit_ee(system, dw, EXCITATION)
            s = scores(system, fw.params, {r: dw[r] for r in SWING_UP})
            b = base_parameters(fw.params)
            print(
                f"  window {w:3d} ({w * 2} ms): R² "
                + "  ".join(f"{s[r]['tau1']['r2']:.3f}/{s[r]['tau2']['r2']:.3f}" for r in SWING_UP)
                + f"   I1+m2 l1² {b['I1+m2*l1^2']:.4f}  I2 {b['I2']:.4f}  m2 r2 {b['m2*r2']:.4f}"
            )

    styles = {"equation error": "C0-", "output error": "C3--", "model_2.0": "C2:"}
    path = plot(system, [(k, v, styles[k]) for k, v in sets.items() if k in styles], data, out)
    (out / "dfki_double_pendulum.json").write_text(json.dumps(results, indent=1, default=float))
    print(
        f"\nfigure: {path}\nsummary: {out / 'dfki_double_pendulum.json'}\ntotal {time.perf_counter() - t_start:.0f} s"
    )
    return results


if __name__ == "__main__":
    main()
