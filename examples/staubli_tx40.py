"""Identify the Stäubli TX40's base parameters from its measured motor torques, and compare with FIGAROH.

    python examples/staubli_tx40.py                               # shipped data (data/staubli_tx40)
    python examples/staubli_tx40.py --source /work/shared/data/staubli_tx40   # the original CSV record

Protocol
--------
1. Motor side to joint side (:func:`jaxlag.models.rigs.staubli.motor_to_joint`: gear ratios, the wrist
   coupling, the q2/q3 calibration), then FIGAROH's protocol (:func:`~jaxlag.models.rigs.staubli.preprocess`):
   Butterworth 100 Hz zero-phase on the angles, central differences, decimation 10 × 10 of the signals and
   the torque (5 kHz -> 50 Hz), the window 0.1–7.5 s.
2. The model (:func:`~jaxlag.models.rigs.staubli.staubli_tx40`): the URDF's rigid-body tree in standard
   inertial parameters (``jaxlag.bodies``), rotor inertias, viscous and Coulomb friction and torque offsets
   per joint, FIGAROH's three coupled-wrist terms. Its base parameters
   (:func:`identification.base_parameters` over random states, regrouped in FIGAROH's column order so that
   the combinations are FIGAROH's where the two agree).
3. Equation-error least squares of the base parameters on the first 80 % of the window (OLS, white-noise
   covariance); torque R² per joint on the last 20 %.
4. Every FIGAROH base parameter (``TX40_bp_5.csv``) is a combination ``e·π`` of standard parameters; when
   ``e`` lies in our identifiable space (``e ⟂`` the null space), its value and standard deviation follow
   from ours (``e = Pᵀc``: value ``c·β̂``, variance ``cᵀ Σ c``), whether or not it is one of our base
   parameters. FIGAROH fitted the whole window with its sign-function Coulomb model and zero-velocity
   samples removed; the comparison is of two fits of one record, not of truth.
5. FIGAROH's OLS values, mapped into our base parameters (least-norm standard parameters that reproduce
   them), predict the same held-out torques: R² per joint side by side.

Figures and a JSON summary are written to ``--out`` (default ``examples/figures``).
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
from identification.equation_error import EquationErrorData, r2_score  # noqa: E402
from jaxlag.models.rigs import staubli  # noqa: E402

TRAIN_FRACTION = 0.8


def protocol_data(source=None):
    """The protocol's samples as equation-error data (u = the decimated measured joint torque)."""
    d = staubli.preprocess(*staubli.load(source))
    return EquationErrorData(d["t"], d["q"], d["qd"], d["qdd"], d["tau"], {"u_raw": d["tau"]})


def split(data, fraction=TRAIN_FRACTION):
    k = int(round(fraction * data.n_samples))
    return data.window(0, k), data.window(k, data.n_samples)


def structural_base(system, seed=0):
    """Base parameters over random states, FIGAROH's column order (tool0's massless frame fixed at 0)."""
    fixed = {k: 0.0 for k in system.parameter_names if k.startswith("tool0.")}
    free = [k for k in system.parameter_names if k not in fixed]
    return idf.base_parameters(system, free=free, fixed=fixed, order=staubli.figaroh_order(), seed=seed)


def figaroh_vector(base, terms):
    """FIGAROH's expression as a vector over our free parameters, or None when it names one we do not have."""
    e = np.zeros(len(base.free))
    for name, c in terms.items():
        ours = staubli.figaroh_name(name)
        if ours not in base.free:
            return None
        e[base.free.index(ours)] = c
    return e


def compare_with_figaroh(base, fit, rows, tol=1e-6):
    """Per FIGAROH row: identifiable in our model?, one of our base parameters?, our value and rel. std."""
    Qn = np.linalg.qr(base.null_space)[0] if base.null_space.size else np.zeros((len(base.free), 0))
    out = []
    for row in rows:
        e = figaroh_vector(base, row["terms"])
        rec = {k: row[k] for k in ("expression", "ols", "ols_rsd", "wls", "wls_rsd")}
        if e is None:
            out.append({**rec, "identifiable": False, "why": "names a parameter this model does not have"})
            continue
        leak = float(np.linalg.norm(Qn.T @ e) / np.linalg.norm(e))
        if leak > tol:
            out.append({**rec, "identifiable": False, "why": f"not identifiable here (null-space part {leak:.2g})"})
            continue
        c = np.linalg.lstsq(base.P.T, e, rcond=None)[0]
        value = float(c @ fit.values)
        std = float(np.sqrt(c @ fit.covariance @ c))
        nz = np.flatnonzero(np.abs(c) > 1e-9)
        same = len(nz) == 1 and abs(c[nz[0]] - 1.0) < 1e-6
        out.append(
            {
                **rec,
                "identifiable": True,
                "same_combination": bool(same),
                "ours": base.names[nz[0]] if same else None,
                "value": value,
                "std": std,
                "rsd": 100 * std / abs(value) if value else float("inf"),
                "z_vs_ols": (value - row["ols"]) / np.hypot(std, abs(row["ols"]) * row["ols_rsd"] / 100),
            }
        )
    return out


def figaroh_beta(base, rows):
    """Our base parameters at the least-norm standard parameters that reproduce FIGAROH's OLS values."""
    E, b = [], []
    for row in rows:
        e = figaroh_vector(base, row["terms"])
        if e is not None:
            E.append(e)
            b.append(row["ols"])
    pi = np.linalg.lstsq(np.array(E), np.array(b), rcond=None)[0]
    return base.P @ pi


def plot(test, pred, pred_fig, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 2, figsize=(12, 8), sharex=True)
    r2 = r2_score(test.u, pred)
    r2f = r2_score(test.u, pred_fig)
    for j, ax in enumerate(axes.ravel()):
        ax.plot(test.t, test.u[:, j], color="0.5", lw=1.2, label="measured (decimated)")
        ax.plot(test.t, pred[:, j], "C0-", lw=1.0, label=f"fitted here, R² {r2[j]:.3f}")
        ax.plot(test.t, pred_fig[:, j], "C3:", lw=1.0, label=f"FIGAROH OLS, R² {r2f[j]:.3f}")
        ax.set_ylabel(f"tau{j + 1} [N m]")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle("Stäubli TX40: joint torques on the held-out last 20 % (not used by our fit)")
    fig.tight_layout()
    path = out / "staubli_tx40_torques.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_parameters(cmp, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [c for c in cmp if c["identifiable"]]
    fig, ax = plt.subplots(figsize=(12, 4.5))
    x = np.arange(len(rows))
    ref = np.array([abs(c["ols"]) if c["ols"] else 1.0 for c in rows])
    ax.errorbar(x - 0.15, [c["ols"] / r for c, r in zip(rows, ref, strict=True)],
                yerr=[c["ols_rsd"] / 100 * abs(c["ols"]) / r for c, r in zip(rows, ref, strict=True)],
                fmt="C3o", ms=3, lw=0.8, label="FIGAROH OLS ± 1 std")  # fmt: skip
    ax.errorbar(x + 0.15, [c["value"] / r for c, r in zip(rows, ref, strict=True)],
                yerr=[c["std"] / r for c, r in zip(rows, ref, strict=True)],
                fmt="C0s", ms=3, lw=0.8, label="fitted here ± 1 std")  # fmt: skip
    ax.set_xticks(x)
    ax.set_xticklabels([c["expression"].split(" ")[0] + ("" if c["same_combination"] else "*") for c in rows],
                       rotation=90, fontsize=6)  # fmt: skip
    ax.set_ylim(-3, 3)
    ax.set_ylabel("value / |FIGAROH OLS|")
    ax.set_title("TX40 base parameters (FIGAROH's combinations; * = not one of ours but identifiable here)", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = out / "staubli_tx40_parameters.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--source", default=None, help="folder with the original CSV files (default: shipped data/)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "figures"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    data = protocol_data(args.source)
    train, test = split(data)
    print(
        f"TX40: {data.n_samples} samples at {1 / np.median(np.diff(data.t)):.0f} Hz over "
        f"{data.t[0]:.2f}-{data.t[-1]:.2f} s; "
        f"fit on {train.n_samples} ({train.t[0]:.2f}-{train.t[-1]:.2f} s), test on {test.n_samples}"
    )
    system = staubli.staubli_tx40()
    t0 = time.perf_counter()
    base = structural_base(system)
    print(f"\n[1] {base.rank} base parameters of {len(base.free)} ({time.perf_counter() - t0:.0f} s)")
    t0 = time.perf_counter()
    fit = base.fit(train)
    pred = fit.predict(test)
    r2 = r2_score(test.u, pred)
    print(f"\n[2] OLS on the first 80 % ({time.perf_counter() - t0:.0f} s); R² per joint, train / held-out test:")
    for j in range(6):
        print(f"  joint {j + 1}: {list(fit.r2.values())[j]:.4f} / {r2[j]:.4f}")

    rows = staubli.read_figaroh_parameters()
    cmp = compare_with_figaroh(base, fit, rows)
    ident = [c for c in cmp if c["identifiable"]]
    same = [c for c in ident if c["same_combination"]]
    print(
        f"\n[3] FIGAROH's {len(rows)} base parameters: {len(same)} are ours exactly, {len(ident) - len(same)} more are "
        f"identifiable combinations of ours, {len(rows) - len(ident)} are not identifiable here"
    )
    print(f"  {'FIGAROH expression':<60} {'OLS':>10} {'rsd%':>7} {'here':>10} {'rsd%':>7} {'z':>6}")
    for c in cmp:
        e = c["expression"] if len(c["expression"]) <= 60 else c["expression"][:57] + "..."
        if c["identifiable"]:
            mark = "" if c["same_combination"] else "*"
            here = f"{c['value']:10.4g} {c['rsd']:7.1f} {c['z_vs_ols']:6.1f}"
            print(f"  {e + mark:<60} {c['ols']:10.4g} {c['ols_rsd']:7.1f} {here}")
        else:
            print(f"  {e:<60} {c['ols']:10.4g} {c['ols_rsd']:7.1f}   ({c['why']})")

    beta_f = figaroh_beta(base, rows)
    Y, r0 = base.regressor_on(test, inputs=False)
    pred_fig = Y @ beta_f + r0
    r2f = r2_score(test.u, pred_fig)
    Yall, r0all = base.regressor_on(data, inputs=False)
    r2f_all = r2_score(data.u, Yall @ beta_f + r0all)
    r2_all = r2_score(data.u, Yall @ fit.values + r0all)
    print("\n[4] torque R² per joint, held-out 20 %: here / FIGAROH's OLS values (whole window in brackets)")
    for j in range(6):
        print(f"  joint {j + 1}: {r2[j]:.4f} / {r2f[j]:.4f}   ({r2_all[j]:.4f} / {r2f_all[j]:.4f})")

    p1 = plot(test, pred, pred_fig, out)
    p2 = plot_parameters(cmp, out)
    results = {
        "samples": {"total": data.n_samples, "train": train.n_samples, "test": test.n_samples},
        "base_parameters": {n: {"value": fit.params[n], "stderr": fit.stderr[n]} for n in fit.names},
        "r2_train": fit.r2,
        "r2_test": dict(zip(system.coordinates, r2.tolist(), strict=True)),
        "r2_test_figaroh_ols": dict(zip(system.coordinates, r2f.tolist(), strict=True)),
        "r2_window": dict(zip(system.coordinates, r2_all.tolist(), strict=True)),
        "r2_window_figaroh_ols": dict(zip(system.coordinates, r2f_all.tolist(), strict=True)),
        "figaroh_comparison": cmp,
    }
    (out / "staubli_tx40.json").write_text(json.dumps(results, indent=1, default=float))
    print(f"\nfigures: {p1}, {p2}\nsummary: {out / 'staubli_tx40.json'}\ntotal {time.perf_counter() - t_start:.0f} s")
    return results


if __name__ == "__main__":
    main()
