"""The DFKI double pendulum from its authors' URDF (jaxlag.bodies): checked against the hand-written model,
then identified from the measured torques through its base parameters.

    python examples/dfki_urdf.py                  # shipped data and URDF files (data/dfki_double_pendulum)

Protocol (the split of ``examples/dfki_double_pendulum.py``)
--------
1. ``jaxlag.models.rigs.dfki_urdf.dfki_urdf()``: design C.1, model 1.1 (acrobot file; the pendubot file gives
   the same system here, both joints carry torque inputs), standard inertial parameters, with the rig's
   drive (rotors with gear ratio 6, rotor 2 on link 1; viscous and ``atan(100 q̇)`` Coulomb friction).
2. Against the hand-written ``dfki_double_pendulum``: mass matrix and inverse dynamics at 200 random
   states for the authors' two parameter sets (``from_hand_parameters``), largest relative difference.
3. Base parameters (:func:`identification.base_parameters`, random states), equation-error least squares
   (:meth:`~identification.base_parameters.BaseParameters.fit`) on the five 10 s excitation runs, derivatives
   by the Savitzky–Golay filter of 121 samples, degree 4 (as the hand-written example).
4. Measured-torque R² on the two swing-ups (not used), beside the hand-written model's equation-error fit on
   the same runs and the authors' published sets; leave-one-run-out over the seven runs.

Figures and a JSON summary are written to ``--out`` (default ``examples/figures``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # use this checkout's jaxlag/identification

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import identification as idf  # noqa: E402
from identification.equation_error import (  # noqa: E402
    equation_error_data,
    fit_equation_error,
    predict_inputs,
    r2_score,
)
from jaxlag.models.rigs import dfki  # noqa: E402
from jaxlag.models.rigs import dfki_urdf as du  # noqa: E402

EXCITATION = ("20230629-143339", "20230629-143524", "20230629-143601", "20230629-143704", "20230629-144115")
SWING_UP = ("20230629-154220", "20230629-154548")
PASSIVE = {"20230629-143704": 0, "20230629-144115": 1}
HAND_FREE = ("I1", "I2", "m1", "r2", "Ir", "b1", "b2", "cf1", "cf2")


def ee_data(system, run, window=121, order=4):
    d = dfki.load_run(run)
    q = np.stack([d["pos_meas1"], d["pos_meas2"]], axis=1)
    u = np.stack([d["tau_meas1"], d["tau_meas2"]], axis=1)
    return equation_error_data(system, t=d["time"], q=q, u=u, window=window, order=order)


def compare_models(urdf, hand, n=200, seed=0):
    """Largest relative differences of M and of M q̈ − f between the two models at random states."""

    def dyn(system):
        def f(q, qd, qdd, p):
            M, f0 = system.mass_matrix_and_forcing(0.0, q, qd, p, jnp.zeros(2))
            return M, M @ qdd - f0

        return jax.jit(jax.vmap(f, in_axes=(0, 0, 0, None)))

    rng = np.random.default_rng(seed)
    q, qd, qdd = (jnp.asarray(rng.uniform(-a, a, (n, 2))) for a in (np.pi, 3.0, 10.0))
    out = {}
    for name in ("model_1.0", "model_2.0"):
        ph = dfki.PUBLISHED[name]
        Mu, tu = dyn(urdf)(q, qd, qdd, du.from_hand_parameters(ph, urdf))
        Mh, th = dyn(hand)(q, qd, qdd, ph)
        out[name] = {
            "mass_matrix": float(jnp.max(jnp.abs(Mu - Mh)) / jnp.max(jnp.abs(Mh))),
            "inverse_dynamics": float(jnp.max(jnp.abs(tu - th)) / jnp.max(jnp.abs(th))),
        }
    return out


def scores(pred, data):
    out = {}
    for run, tau_hat in pred.items():
        raw = data[run].info["u_raw"]
        r2 = r2_score(raw, tau_hat)
        out[run] = [None if PASSIVE.get(run) == j else float(r2[j]) for j in range(2)]
    return out


def fmt(row):
    return " / ".join("passive" if v is None else f"{v:.3f}" for v in row)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "figures"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    urdf, hand = du.dfki_urdf(), dfki.dfki_double_pendulum()
    print(f"URDF: {du.urdf_path()}  ({len(urdf.parameter_names)} parameters)")
    cmp = compare_models(urdf, hand)
    print("\n[1] URDF model vs hand-written model at 200 random states, largest relative difference")
    for name, c in cmp.items():
        print(f"  {name}: mass matrix {c['mass_matrix']:.1e}, inverse dynamics {c['inverse_dynamics']:.1e}")
    ref = dfki.PUBLISHED["model_1.0"]
    d = urdf.defaults
    print(
        f"  the file's Ixx are model_1.0's I1, I2 written about the COM: about the joints they are "
        f"{d['Link1.Ixx']:.4f} / {d['Link2.Ixx']:.4f} kg m² where model_1.0 has {ref['I1']:.4f} / {ref['I2']:.4f}"
    )

    data = {r: ee_data(urdf, r) for r in dfki.RUNS}
    fixed = {k: 0.0 for k in urdf.parameter_names if k.startswith("Weight.")}
    base = idf.base_parameters(urdf, free=[k for k in urdf.parameter_names if k not in fixed], fixed=fixed)
    print(f"\n[2] {base.summary()}")
    fit = base.fit([data[r] for r in EXCITATION])
    print(fit.summary())
    # the hand-written model's equation-error fit, as examples/dfki_double_pendulum.py
    pub = dfki.PUBLISHED["model_2.0"]
    hand_fixed = {k: v for k, v in pub.items() if k not in HAND_FREE}

    def fit_hand(runs):
        return fit_equation_error(
            hand, [data[r] for r in runs], guess={k: pub[k] for k in HAND_FREE}, fixed=hand_fixed, positive=()
        )

    ee = fit_hand(EXCITATION)
    sets = {
        "URDF base parameters": {r: fit.predict(data[r]) for r in dfki.RUNS},
        "hand-written EE fit": {r: predict_inputs(hand, ee.params, data[r]) for r in dfki.RUNS},
        **{n: {r: predict_inputs(hand, dfki.PUBLISHED[n], data[r]) for r in dfki.RUNS} for n in dfki.PUBLISHED},
    }
    sc = {name: scores(pred, data) for name, pred in sets.items()}
    print("\n[3] measured-torque R² on the swing-ups (not used by any fit), joint 1 / joint 2")
    for name in sets:
        print(f"  {name:>22}: " + "   ".join(f"{r[-6:]}: {fmt(sc[name][r])}" for r in SWING_UP))

    print("\n[4] leave-one-run-out: URDF base parameters / hand-written model")
    loo = {}
    for r in dfki.RUNS:
        others = [k for k in dfki.RUNS if k != r]
        fu = base.fit([data[k] for k in others])
        fh = fit_hand(others)
        loo[r] = {
            "urdf": scores({r: fu.predict(data[r])}, data)[r],
            "hand": scores({r: predict_inputs(hand, fh.params, data[r])}, data)[r],
        }
        print(f"  {r[-6:]} {dfki.RUNS[r]:<58} {fmt(loo[r]['urdf']):>16}   {fmt(loo[r]['hand']):>16}")
    du_ = [v for r in loo for v in loo[r]["urdf"] if v is not None]
    dh_ = [v for r in loo for v in loo[r]["hand"] if v is not None]
    print(f"  driven joints: median R² {np.median(du_):.3f} (URDF) / {np.median(dh_):.3f} (hand-written)")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 6.5), sharex="row")
    for i, r in enumerate(SWING_UP):
        e = data[r]
        for j in range(2):
            ax = axes[i, j]
            ax.plot(e.t, e.info["u_raw"][:, j], color="0.6", lw=0.6, label="measured")
            ax.plot(e.t, sets["URDF base parameters"][r][:, j], "C0-", lw=1.0, label="URDF, base parameters")
            ax.plot(e.t, sets["hand-written EE fit"][r][:, j], "C3--", lw=1.0, label="hand-written, EE fit")
            ax.set_title(f"swing-up {r[-6:]}: joint {j + 1}", fontsize=9)
            ax.set_ylabel(f"tau{j + 1} [N m]")
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("DFKI double pendulum from its URDF: measured vs predicted torque on the swing-ups (not fitted)")
    fig.tight_layout()
    path = out / "dfki_urdf_swing_ups.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    results = {
        "model_check": cmp,
        "base_parameters": {n: {"value": fit.params[n], "stderr": fit.stderr[n]} for n in fit.names},
        "hand_written_base_parameters": dfki.base_parameters(ee.params),
        "swing_up_r2": sc,
        "leave_one_out": loo,
    }
    (out / "dfki_urdf.json").write_text(json.dumps(results, indent=1, default=float))
    print(f"\nfigure: {path}\nsummary: {out / 'dfki_urdf.json'}\ntotal {time.perf_counter() - t_start:.0f} s")
    return results


if __name__ == "__main__":
    main()
