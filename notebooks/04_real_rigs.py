# %% [markdown]
# # Identifying real machines
#
# Four public data sets recorded on **real hardware**, each with a different difficulty, fitted with the
# same library that the other notebooks exercise on synthetic data:
#
# | rig | what is measured | model | figure of merit |
# |---|---|---|---|
# | DFKI double pendulum (acrobot/pendubot, design C.1) | joint angles at ≈ 500 Hz and the **motor torques** | rigid double pendulum + rotor inertia + viscous and smoothed Coulomb friction | measured-torque R² on runs not used for fitting |
# | MultiArm pendulum (single and double arm, cart locked) | encoder angles at 1 kHz, free swings, no input | arm chain in absolute angles, θ = 0 upright | RMS angle error when each segment is simulated from its first sample |
# | Silverbox (electronic Duffing oscillator) | input and output voltage at 610 Hz | ÿ + a ẏ + b y + c y³ = g u + f0 | free-run RMS error on the official test parts |
# | Stäubli TX40 (six-axis industrial arm, FIGAROH's record) | motor angles and torques at 5 kHz | the URDF's rigid-body tree (`jaxlag.bodies`) + rotors, friction, offsets, coupled wrist | held-out torque R², base parameters against FIGAROH's |
#
# The data are the small copies shipped in `data/` (licences and source notes in `data/README.md`). Two
# identification routes are used:
#
# * **equation error** (`identification.equation_error`): the generalized force that measured
#   $(q, \dot q, \ddot q)$ require, $\tau = \frac{d}{dt}\frac{\partial L}{\partial \dot q} - \frac{\partial L}{\partial q} + \frac{\partial D}{\partial \dot q} - Q_\text{other}$,
#   comes straight from autodiff of the Lagrangian (`M q̈ − f(u=0)`); derivatives come from a
#   Savitzky–Golay filter that handles non-uniform time stamps (`identification.derivatives`). When the
#   model is linear in the parameters this is one least-squares solve — a fast first estimate;
# * **output error** (`identification.fit`), warm-started from it: simulate, compare, Levenberg–Marquardt;
#   multiple shooting where a long simulation would drift (chaotic double pendulum, controlled rig).
#
# The full protocols (more runs, sweeps, JSON summaries) are `examples/dfki_double_pendulum.py`,
# `examples/multiarm.py` and `examples/silverbox.py`.

# %%
import json
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import identification as idf
import jaxlag
from identification.equation_error import equation_error_data, fit_equation_error, predict_inputs, r2_score
from jaxlag.models.rigs import dfki, dfki_urdf, staubli
from jaxlag.models.rigs import multiarm as ma
from jaxlag.models.rigs import silverbox as sb

T_START = time.perf_counter()
plt.rcParams.update({"figure.dpi": 90, "axes.grid": True, "grid.alpha": 0.3})
print("jaxlag from", Path(jaxlag.__file__).parent)

# %% [markdown]
# ## 1. DFKI double pendulum: predicting measured motor torques
#
# Coordinates: $q_1$ (shoulder) from the downward vertical, $q_2$ (elbow) **relative** to link 1. The rig's
# model $M(q)\ddot q + C(q,\dot q)\dot q - G(q) + F(\dot q) = \tau$ is written as a Lagrangian: the motor
# rotors are two kinetic-energy terms, $\tfrac12 I_r (g_r\dot q_1)^2 + \tfrac12 I_r(\dot q_1 - g_r \dot q_2)^2$,
# which give exactly the rig's $M_{11} \mathrel{+}= g_r^2 I_r + I_r$, $M_{12} \mathrel{-}= g_r I_r$,
# $M_{22} \mathrel{+}= g_r^2 I_r$; friction $b_i\dot q_i + c_{f,i}\arctan(100\,\dot q_i)$ is a dissipation
# function plus a generalized force. Torque data identify only *base parameters*
# ($I_1 + m_2 l_1^2$, $I_2$, $m_2 r_2$, $m_1 r_1 + m_2 l_1$, $I_r$, $b_i$, $c_{f,i}$), so $m_2$ and $r_1$ are
# fixed; the torque is then **linear** in $I_1, I_2, m_1, r_2, I_r, b_1, b_2, c_{f1}, c_{f2}$.
#
# We fit on the five 10 s excitation runs and predict the two swing-up runs (link 1 goes to upright: a
# very different motion). The Savitzky–Golay window is 121 samples (0.24 s, degree 4): shorter windows
# leave so much noise in $\ddot q$ that least squares shrinks the inertias (errors in variables) — the
# example script's `--sweep` shows R² rising from 0.63 (41 samples) to 0.87–0.95 (121).

# %%
system = dfki.dfki_double_pendulum()
ref = dfki.PUBLISHED["model_2.0"]
FREE = ("I1", "I2", "m1", "r2", "Ir", "b1", "b2", "cf1", "cf2")
fixed = {k: v for k, v in ref.items() if k not in FREE}


def dfki_data(run, window=121):
    d = dfki.load_run(run)
    return equation_error_data(
        system,
        t=d["time"],
        q=np.stack([d["pos_meas1"], d["pos_meas2"]], 1),
        u=np.stack([d["tau_meas1"], d["tau_meas2"]], 1),
        window=window,
        order=4,
    )


data = {run[-6:]: dfki_data(run) for run in dfki.RUNS}
excitation, swing_up = ["143339", "143524", "143601", "143704", "144115"], ["154220", "154548"]
t0 = time.perf_counter()
ee = fit_equation_error(
    system, [data[r] for r in excitation], guess={k: ref[k] for k in FREE}, fixed=fixed, positive=()
)
print(f"{ee.method} least squares on {ee.n_samples} samples in {time.perf_counter() - t0:.1f} s")
print(ee.summary(ref, "model_2.0"))

# %%
sets = {
    "fitted here": ee.params,
    "published model_1.0": dfki.PUBLISHED["model_1.0"],
    "published model_2.0": dfki.PUBLISHED["model_2.0"],
}
print("R² of the measured torque on the swing-ups (not used for fitting), joint 1 / joint 2")
for name, p in sets.items():
    cells = []
    for r in swing_up:
        r2 = r2_score(data[r].info["u_raw"], predict_inputs(system, p, data[r]))
        cells.append(f"{r}: {r2[0]:.3f} / {r2[1]:.3f}")
    print(f"  {name:>20}:  " + "    ".join(cells))
print("\nidentifiable base parameters")
base = {name: dfki.base_parameters(p) for name, p in sets.items()}
print(f"{'':>22}" + "".join(f"{k:>13}" for k in base["fitted here"]))
for name, b in base.items():
    print(f"{name:>22}" + "".join(f"{v:13.4g}" for v in b.values()))

# %%
fig, axes = plt.subplots(2, 2, figsize=(12, 6.5))
for i, r in enumerate(["154548", "144115"]):
    e = data[r]
    for j in range(2):
        ax = axes[i, j]
        ax.plot(e.t, e.info["u_raw"][:, j], color="0.6", lw=0.6, label="measured (motor current)")
        ax.plot(e.t, predict_inputs(system, ee.params, e)[:, j], "C0", lw=1.0, label="predicted, fitted here")
        ax.plot(e.t, predict_inputs(system, ref, e)[:, j], "C2:", lw=1.0, label="predicted, model_2.0")
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"joint {j + 1} torque [N m]")
        ax.set_title(f"run {r}: {dfki.RUNS['20230629-' + r]}", fontsize=9)
        ax.legend(fontsize=7)
fig.suptitle("DFKI double pendulum: measured torque vs the torque the model needs for the measured motion")
fig.tight_layout()

# %% [markdown]
# On the swing-ups the fitted set predicts the measured torques at least as well as the authors' sets
# (both joints R² ≈ 0.87–0.95). The bottom row is the run with a *passive* elbow: the measured elbow
# torque is zero, and the model's predicted elbow torque (spikes at velocity reversals, up to ≈ 0.4 N m)
# shows what the rigid model with smoothed Coulomb friction cannot explain — stiction of the passive
# joint. Leave-one-run-out over all seven runs (in the example script) gives R² ≥ 0.85 on 11 of the 12
# driven joints; the exception is joint 1 of run 143339 (R² 0.53; published sets 0.29–0.33), where the
# shoulder torque is small and mostly friction.

# %% [markdown]
# ## 2. Silverbox: an electronic Duffing oscillator
#
# $\ddot y + a\dot y + b y + c y^3 = g\,u + f_0$ with unit mass (only ratios are identifiable):
# $T = \tfrac12\dot y^2$, $V = \tfrac12 b y^2 + \tfrac14 c y^4$, $D = \tfrac12 a \dot y^2$, $Q = g u + f_0$.
# Official split (0-based): train = first 75 % of `[40650:127400]`, test = the last 25 %, arrow =
# `[100:40575]` (growing amplitude: an extrapolation). Equation error gives a first estimate in one
# solve; output error on the first 5000 training samples (single shooting, RK4 with 2 substeps per
# sample) refines it; the free run over the test parts is a jitted `lax.scan`.

# %%
sbox = sb.silverbox()
t, u, y = sb.load()
a0 = sb.SPLIT["train"][0]
tr = slice(a0, a0 + 5000)
e_sb = equation_error_data(sbox, t=t[tr], q=y[tr, None], u=u[tr, None], window=11, order=6)
ee_sb = fit_equation_error(
    sbox, e_sb, guess={"a": 40.0, "b": 1.8e5, "c": 5e5, "gain": 1.5e5, "offset": 1.0}, positive=()
)
t0 = time.perf_counter()
oe_sb = idf.fit(
    sbox,
    idf.Experiment(t=t[tr], observations={"y": y[tr]}, inputs={"u": u[tr]}),
    guess=ee_sb.guess(),
    positive=("a", "b", "c", "gain"),
    substeps=2,
)
print(f"output error: {oe_sb.reason} after {oe_sb.iterations} iterations ({time.perf_counter() - t0:.1f} s)")
print(f"{'':>8}{'equation error':>16}{'output error':>14}")
for k in ("a", "b", "c", "gain", "offset"):
    print(f"{k:>8}{ee_sb.params[k]:16.5g}{oe_sb.params[k]:14.5g}")


def free_run(p, lo, hi):
    yd0 = (y[lo + 2] - y[lo]) * sb.FS / 2  # central difference at the second sample
    tr_ = jaxlag.simulate(
        system=sbox, params=p, q0=[y[lo + 1]], qd0=[yd0], ts=t[lo + 1 : hi], inputs=u[lo + 1 : hi, None], substeps=2
    )
    return t[lo + 1 : hi], y[lo + 1 : hi], np.asarray(tr_.q[:, 0])


runs_sb = {}
for name in ("test", "arrow"):
    tt, ym, ys = free_run(oe_sb.params, *sb.SPLIT[name])
    runs_sb[name] = (tt, ym, ys)
    print(
        f"free run on {name:>5} ({len(tt)} samples): RMS error {1e3 * np.sqrt(np.mean((ys - ym) ** 2)):.3f} mV "
        f"(signal {1e3 * np.sqrt(np.mean(ym**2)):.1f} mV; target ≤ 1.5 mV, README reference fit ≈ 1 mV)"
    )

# %%
fig, axes = plt.subplots(2, 2, figsize=(12, 6), gridspec_kw={"width_ratios": [1, 2]})
tt, ym, ys = runs_sb["test"]
z = slice(2000, 2200)
axes[0, 0].plot(tt[z], 1e3 * ym[z], color="0.5", lw=2, alpha=0.6, label="measured")
axes[0, 0].plot(tt[z], 1e3 * ys[z], "C0--", lw=1, label="free-run simulation")
axes[0, 0].set_ylabel("output y [mV]")
axes[0, 0].set_xlabel("time [s]")
axes[0, 0].legend(fontsize=8)
axes[0, 0].set_title("test part, zoom", fontsize=9)
axes[1, 0].plot(tt[z], 1e3 * (ym - ys)[z], "C3", lw=1, label="error, measured − simulated")
axes[1, 0].set_ylabel("error [mV]")
axes[1, 0].set_xlabel("time [s]")
axes[1, 0].legend(fontsize=8)
for i, name in enumerate(("test", "arrow")):
    tt, ym, ys = runs_sb[name]
    ax = axes[i, 1]
    ax.plot(tt, 1e3 * ym, color="0.8", lw=0.4, label="measured output")
    ax.plot(tt, 1e3 * (ym - ys), "C3", lw=0.4, label=f"error (RMS {1e3 * np.sqrt(np.mean((ym - ys) ** 2)):.2f} mV)")
    ax.set_ylabel("output, error [mV]")
    ax.set_xlabel("time [s]")
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(f"{name} part: measured output and free-run error", fontsize=9)
fig.suptitle("Silverbox: free-run simulation of the identified Duffing model")
fig.tight_layout()

# %% [markdown]
# The error stays near 1 mV on both test parts, 2 % of the signal; on the arrow test it grows with the
# amplitude, where the cubic spring is an approximation of the circuit.
#
# ## 3. MultiArm pendulum: free swings, θ = 0 upright
#
# Absolute angles from the upright, θ = π hanging; arm $i$ with mass $m_i$, centre of mass $a_i$ from its
# pivot, pivot-to-pivot length $L_i$ and inertia $I_i$ about its centre of mass; damping from
# $D = \tfrac12 k_1\dot\theta_1^2 + \tfrac12 k_2(\dot\theta_2-\dot\theta_1)^2$. A free swing determines the
# equations only up to a common factor, so the masses (and $a_2$), and $g = 9.81$ are fixed (and the
# elbow damping $k_2$, which these swings do not determine, at 0); the comparison with the published
# values is made on the combinations the data determine (`jaxlag.models.rigs.multiarm.identifiable`).
# The segments are consecutive pieces of one record, so the fit segments are joined into one experiment
# and fitted by **multiple shooting** (`identification.fit(..., shooting="multiple", polish=False)`: windows
# of 2.3–2.7 s with estimated initial states; a single-shooting polish over 20 s of a chaotic motion would
# throw the estimate away), observing the angles and the measured angular velocities. Every segment is
# then simulated from its first measured sample.


# %%
@partial(jax.jit, static_argnums=0)
def _simulate_segments(system, params, Y0, T):
    n = system.n
    return jax.vmap(lambda y0, ts: jaxlag.simulate_core(system, params, y0[:n], y0[n:], ts).q)(Y0, T)


def segment_rms(system, params, segs):
    # every segment simulated from its first sample (measured θ, θ̇); RMS angle error per segment and arm
    P = {k: jnp.asarray(float(v)) for k, v in params.items()}
    Q = np.asarray(
        _simulate_segments(
            system, P, jnp.asarray(np.stack([Y[0] for _, Y in segs])), jnp.asarray(np.stack([t for t, _ in segs]))
        )
    )
    Y = np.stack([Y[:, : system.n] for _, Y in segs])
    return np.sqrt(np.mean((Q - Y) ** 2, axis=1)), Q


def identify_arm(n, train, fixed, free, every, substeps, windows, max_iter=60):
    system = ma.multiarm(n)
    pub = ma.PUBLISHED[n]
    e_list = [equation_error_data(system, t=t, q=Y[:, :n], window=41, order=4) for t, Y in train]
    ee = fit_equation_error(system, e_list, guess={k: pub[k] for k in free}, fixed=fixed, positive=free)
    T = np.concatenate([t for t, _ in train])
    Y = np.concatenate([Y for _, Y in train])
    obs = {f"theta{i + 1}": Y[::every, i] for i in range(n)}  # angles, σ = 1 mrad
    obs |= {f"theta{i + 1}_dot": Y[::every, n + i] for i in range(n)}  # measured velocities, σ = 50 mrad/s
    noise = {k: 5e-2 if k.endswith("_dot") else 1e-3 for k in obs}
    exp = idf.Experiment(t=T[::every], observations=obs, noise=noise)
    oe = idf.fit(
        system,
        exp,
        guess=ee.guess(),
        fixed=fixed,
        shooting="multiple",
        segments=windows,
        polish=False,
        substeps=substeps,
        positive=free,
        max_iter=max_iter,
        options={"ftol": 1e-7},
    )
    return system, ee, {**fixed, **oe.params}, oe


# %%
t0 = time.perf_counter()
segs1 = ma.load_segments(1)
pub1 = ma.PUBLISHED[1]
s1, ee1, oe1, res1 = identify_arm(
    1, segs1[:2], {"m1": pub1["m1"], "a1": pub1["a1"], "g": 9.81}, ("I1", "k1"), every=5, substeps=1, windows=8
)
rms1 = {
    name: segment_rms(s1, p, segs1)[0][:, 0]
    for name, p in {"output error": oe1, "equation error": ee1.params, "published": pub1}.items()
}
print(f"single pendulum ({time.perf_counter() - t0:.0f} s): output error {res1.reason}")
print("RMS angle error per segment [mrad] (segments 0, 1 fitted; 2, 3 held out)")
for name, r in rms1.items():
    print(f"  {name:>15}: " + "  ".join(f"{1e3 * v:7.1f}" for v in r) + f"   held-out mean {1e3 * r[2:].mean():.1f}")
for name, p in {"output error": oe1, "published": pub1}.items():
    print(f"  {name:>15}: " + ", ".join(f"{k} = {v:.5g}" for k, v in ma.identifiable(p, 1).items()))

# %%
t0 = time.perf_counter()
segs2 = ma.load_segments(2)
pub2 = ma.PUBLISHED[2]
free2 = ("a1", "I1", "k1", "L1", "I2")  # k2 is not determined by these swings: fixed at 0
fixed2 = {k: pub2[k] for k in ("m1", "m2", "a2")} | {"g": 9.81, "k2": 0.0}
s2, ee2, oe2, res2 = identify_arm(2, segs2[:8], fixed2, free2, every=10, substeps=2, windows=8)
print(f"double pendulum ({time.perf_counter() - t0:.0f} s): output error {res2.reason}")
sets2 = {"output error": oe2, "equation error": ee2.params, "published": pub2}
rms2 = {name: segment_rms(s2, p, segs2)[0] for name, p in sets2.items()}
print("held-out segments 8-15, mean RMS angle error [mrad], arm 1 / arm 2")
for name, r in rms2.items():
    print(f"  {name:>15}: {1e3 * r[8:, 0].mean():5.2f} / {1e3 * r[8:, 1].mean():5.2f}")
print("identifiable combinations (output error | published)")
c_oe, c_pub = ma.identifiable(oe2, 2), ma.identifiable(pub2, 2)
for k in c_pub:
    print(f"  {k:<40} {c_oe[k]:10.5g} | {c_pub[k]:10.5g}")

# %%
fig, axes = plt.subplots(2, 2, figsize=(12, 6.5))
k = 2  # a held-out single-pendulum segment
t_, Y_ = segs1[k]
for name, p, ls in (("output error", oe1, "-"), ("published", pub1, ":")):
    q = segment_rms(s1, p, [segs1[k]])[1][0]
    axes[0, 0].plot(t_, 1e3 * (q[:, 0] - Y_[:, 0]), ls=ls, lw=1, label=f"{name} parameters")
axes[0, 0].set_title(f"single pendulum, held-out segment {k}: simulated − measured", fontsize=9)
axes[0, 0].set_xlabel("time [s]")
axes[0, 0].set_ylabel("theta1 error [mrad]")
axes[0, 0].legend(fontsize=8)
w = 0.27
for j, (name, r) in enumerate(rms1.items()):
    axes[0, 1].bar(np.arange(4) + (j - 1) * w, 1e3 * r, w, label=name)
axes[0, 1].set_xticks(range(4))
axes[0, 1].set_xlabel("segment (0, 1 fitted)")
axes[0, 1].set_ylabel("RMS angle error [mrad]")
axes[0, 1].set_title("single pendulum: every segment from its first sample", fontsize=9)
axes[0, 1].legend(fontsize=8)
k = 8
t_, Y_ = segs2[k]
for name, p, ls in (("output error", oe2, "-"), ("published", pub2, ":")):
    q = segment_rms(s2, p, [segs2[k]])[1][0]
    for i in range(2):
        axes[1, 0].plot(t_, 1e3 * (q[:, i] - Y_[:, i]), color=f"C{i}", ls=ls, lw=1, label=f"theta{i + 1}, {name}")
axes[1, 0].set_title(f"double pendulum, held-out segment {k}: simulated − measured", fontsize=9)
axes[1, 0].set_xlabel("time [s]")
axes[1, 0].set_ylabel("angle error [mrad]")
axes[1, 0].legend(fontsize=7)
for j, (name, r) in enumerate(rms2.items()):
    axes[1, 1].bar(np.arange(len(segs2)) + (j - 1) * w, 1e3 * r.mean(axis=1), w, label=name)
axes[1, 1].set_xticks(range(len(segs2)))
axes[1, 1].set_xlabel("segment (0-7 fitted)")
axes[1, 1].set_ylabel("RMS angle error [mrad], mean of arms")
axes[1, 1].set_title("double pendulum: every segment from its first sample", fontsize=9)
axes[1, 1].legend(fontsize=8)
fig.suptitle("MultiArm pendulum: free swings simulated from the first sample of each segment")
fig.tight_layout()


# %% [markdown]
# The single-pendulum published set drifts in phase (its $\omega_0^2$ is 0.26 % higher than what these
# segments say), so its error grows to 40–220 mrad over 9 s; the fitted set stays within a few to tens of
# mrad. On the chaotic double pendulum both sets reach 4–10 mrad on the held-out segments, within a few
# per cent of each other; the inertia and gravity ratios agree to better than 0.5 %, the damping ratios
# do not (viscous damping is a rough model of the bearings, and $k_2$ is not excited enough to be
# determined).


# %% [markdown]
# ## 4. The DFKI pendulum from its authors' URDF (`jaxlag.bodies`)
#
# The same rig, now read from the authors' URDF (design C.1, model 1.1) by `jaxlag.bodies.from_urdf` in the
# *standard* inertial parametrisation (mass, first moments $m c$, inertia about the joint frame: the torque
# is linear in them), with the rig's drive added as joint extras (rotors with gear ratio 6, rotor 2 on
# link 1; viscous and $\arctan(100\,\dot q)$ Coulomb friction): `jaxlag.models.rigs.dfki_urdf`. Given the
# same parameter values it is the hand-written model (mass matrix and inverse dynamics to rounding), and
# `identification.base_parameters` finds its identifiable combinations by QR over random states — the
# regrouping the hand-written example does by hand, plus the two off-axis first moments the hand-written
# model assumes zero. Two quirks of the file: it writes the authors' $I_1, I_2$ (about the joint axes) into
# URDF's about-the-COM slot, and `Joint2`'s roll −3.1416 is not −π (link 2 is turned by −7.3 µrad).

# %%
urdf = dfki_urdf.dfki_urdf()
rng = np.random.default_rng(0)
qs, qds, qdds = (jnp.asarray(rng.uniform(-a, a, (100, 2))) for a in (np.pi, 3.0, 10.0))


def inverse_dynamics(sys_, p):
    def f(q, qd, qdd):
        M, f0 = sys_.mass_matrix_and_forcing(0.0, q, qd, p, jnp.zeros(2))
        return M @ qdd - f0

    return jax.jit(jax.vmap(f))(qs, qds, qdds)


p10 = dfki.PUBLISHED["model_1.0"]
diff = inverse_dynamics(urdf, dfki_urdf.from_hand_parameters(p10, urdf)) - inverse_dynamics(system, p10)
print(
    "URDF vs hand-written inverse dynamics (model_1.0, 100 random states): max |diff| "
    f"{float(jnp.max(jnp.abs(diff))):.1e} N m"
)
d = urdf.defaults
print(
    f"the file's Ixx about the joints: {d['Link1.Ixx']:.4f} / {d['Link2.Ixx']:.4f} kg m² "
    f"(model_1.0: {p10['I1']:.4f} / {p10['I2']:.4f})"
)
weight = {k: 0.0 for k in urdf.parameter_names if k.startswith("Weight.")}
base = idf.base_parameters(urdf, free=[k for k in urdf.parameter_names if k not in weight], fixed=weight)
print(base.summary())
bfit = base.fit([data[r] for r in excitation])
print(bfit.summary())
print("\nR² of the measured torque on the swing-ups (not fitted), joint 1 / joint 2")
predictors = {
    "URDF, base parameters": lambda r: bfit.predict(data[r]),
    "hand-written, fitted": lambda r: predict_inputs(system, ee.params, data[r]),
}
for name, pred in predictors.items():
    cells = [f"{r}: " + " / ".join(f"{v:.3f}" for v in r2_score(data[r].info["u_raw"], pred(r))) for r in swing_up]
    print(f"  {name:>22}:  " + "    ".join(cells))

# %% [markdown]
# The two fits predict the swing-ups equally well (within 0.01 in R²; leave-one-run-out over the seven
# runs in `examples/dfki_urdf.py`: median 0.928 against 0.927), and the combinations both models have agree
# within 2 % ($m_2 r_2$, $I_2$, $m_1 r_1 + m_2 l_1$, $I_r$, the friction). The extra freedom of the URDF model
# (off-axis centres of mass, one rotor inertia per joint) buys nothing on these records: the hand-written
# model already has the rig's structure.
#
# ## 5. Stäubli TX40: a six-axis industrial arm (FIGAROH's record)
#
# One exciting trajectory of a real TX40 at 5 kHz, motor side: encoder angles and torques (FIGAROH's
# example, Apache-2.0). `jaxlag.models.rigs.staubli.load` turns them to the joint side: gear ratios
# $N = (32, 32, 45, -48, 45, 32)$ and the wrist coupling (motor 6 turns with $q_5 + q_6$):
# $q = N_\mathrm{mat}^{-1} q_m$, $\tau = N_\mathrm{mat}^\top \tau_m$, then $q_2 \mathrel{-}= \pi/2$,
# $q_3 \mathrel{+}= \pi/2$ to meet the URDF's zero. **Checked against gravity:** the record starts at rest in
# the URDF's $q = 0$ (upper arm horizontal, forearm hanging), where the URDF's a-priori masses need
# $-23.7$ N m at joint 2 and the motor delivers $-24.3$ to $-25.7$ N m (the rest is static friction);
# without the shifts the upper arm would stand upright and need nothing.

# %%
t_tx, q_tx, tau_tx = staubli.load()
tx40 = staubli.staubli_tx40()
q0 = jnp.asarray(q_tx[:50].mean(0))
h = 1e-6
V = lambda q: float(tx40.potential(q, tx40.defaults))  # noqa: E731
grav = [(V(q0 + h * e) - V(q0 - h * e)) / (2 * h) for e in jnp.eye(6)]
print(f"{len(tx40.parameter_names)} parameters. At rest:")
print("  gravity torque of the URDF's masses " + " ".join(f"{g:7.2f}" for g in grav))
print("  measured joint torque               " + " ".join(f"{v:7.2f}" for v in tau_tx[:50].mean(0)))
prot = staubli.preprocess(t_tx, q_tx, tau_tx)  # Butterworth 100 Hz, differences, decimation 10 x 10, 0.1-7.5 s
fig, axes = plt.subplots(1, 2, figsize=(12, 3.2))
axes[0].plot(t_tx, q_tx, lw=0.8)
axes[0].set_xlabel("time [s]")
axes[0].set_ylabel("joint angle [rad]")
axes[0].set_title("TX40 record, joint side (5 kHz)", fontsize=9)
axes[1].plot(t_tx, tau_tx, lw=0.4, alpha=0.5)
axes[1].plot(prot["t"], prot["tau"], "k.", ms=1.5)
axes[1].set_xlabel("time [s]")
axes[1].set_ylabel("joint torque [N m]")
axes[1].set_title("joint torques: 5 kHz and the protocol's 50 Hz samples (black)", fontsize=9)
fig.tight_layout()

# %% [markdown]
# The model is the URDF's tree in standard parameters with FIGAROH's drive: rotor inertia, viscous and
# Coulomb friction and a torque offset per joint, and the coupled wrist's three terms. Its 61 base
# parameters, regrouped in FIGAROH's column order, contain all 60 of FIGAROH's combinations exactly (plus
# joint 6's rotor inertia, which FIGAROH's set lacks). Compiling the 6-DOF inverse dynamics and its
# regressor takes minutes today (issue 19, item 6), so this notebook shows the results of
# `examples/staubli_tx40.py` (OLS on the first 80 % of the protocol's samples, R² on the last 20 %);
# `tests/test_staubli.py` repeats the fit with an independent NumPy Newton–Euler regressor and gets the
# same R².

# %%
tx = json.loads((Path("..") / "examples" / "figures" / "staubli_tx40.json").read_text())
print("held-out torque R² per joint: fitted here | FIGAROH's published OLS values")
for k in tx["r2_test"]:
    print(f"  {k}: {tx['r2_test'][k]:.4f} | {tx['r2_test_figaroh_ols'][k]:.4f}")
cmp = tx["figaroh_comparison"]
z = np.array([c["z_vs_ols"] for c in cmp if c["identifiable"]])
exact = sum(c["identifiable"] and c["same_combination"] for c in cmp)
print(
    f"FIGAROH's {len(cmp)} base parameters: {exact} are ours exactly; |ours - theirs| / combined std: "
    f"median {np.median(np.abs(z)):.2f}, max {np.max(np.abs(z)):.2f}"
)
print(f"  {'':<60}{'FIGAROH OLS':>12}{'rsd %':>8}{'here':>12}{'rsd %':>8}")
for c in cmp[:14]:
    print(f"  {c['expression'][:60]:<60}{c['ols']:12.4g}{c['ols_rsd']:8.1f}{c['value']:12.4g}{c['rsd']:8.1f}")
fig, ax = plt.subplots(figsize=(12, 8))
ax.imshow(plt.imread(Path("..") / "examples" / "figures" / "staubli_tx40_torques.png"))
ax.axis("off")

# %% [markdown]
# Every FIGAROH base parameter agrees with ours within 2.6 combined standard deviations; the well-determined
# ones (relative standard deviation below 5 %: the shoulder and elbow inertias, friction, the gravity
# moments) agree to a few per cent. The held-out torques are predicted with R² 0.96–0.995 except joint 5
# (0.83, with either parameter set). On the wrist coupling the record is less decisive than on the shifts:
# without any coupling the motor-side prediction error is as small as with FIGAROH's (0.024/0.019 against
# 0.025/0.022 N m on motors 5/6), while the coupling with the opposite sign is clearly worse.
#
# ## Summary


# %%
def r2s(p, r):
    return r2_score(data[r].info["u_raw"], predict_inputs(system, p, data[r]))


def pair(values, fmt, unit=""):
    a, b = values
    return f"{a:{fmt}} / {b:{fmt}}{unit}"


def free_run_rms(part):
    return f"{1e3 * np.sqrt(np.mean(np.subtract(*runs_sb[part][1:]) ** 2)):.3f} mV"


rows = [
    (
        "DFKI swing-up 154220, R² joint 1/2",
        "≥ 0.85",
        pair(r2s(ee.params, "154220"), ".3f"),
        pair(r2s(ref, "154220"), ".3f"),
    ),
    (
        "DFKI swing-up 154548, R² joint 1/2",
        "≥ 0.85",
        pair(r2s(ee.params, "154548"), ".3f"),
        pair(r2s(ref, "154548"), ".3f"),
    ),
    ("Silverbox test, free-run RMS", "≤ 1.5 mV", free_run_rms("test"), "≈ 1 mV (README)"),
    ("Silverbox arrow, free-run RMS", "≤ 1.5 mV", free_run_rms("arrow"), "-"),
    (
        "MultiArm single, held-out RMS",
        "-",
        f"{1e3 * rms1['output error'][2:].mean():.1f} mrad",
        f"{1e3 * rms1['published'][2:].mean():.1f} mrad",
    ),
    (
        "MultiArm double, held-out RMS arm 1/2",
        "-",
        pair(1e3 * rms2["output error"][8:].mean(0), ".1f", " mrad"),
        pair(1e3 * rms2["published"][8:].mean(0), ".1f", " mrad"),
    ),
]
print(f"{'figure':<40}{'target':>10}{'identified here':>22}{'published parameters':>24}")
for r in rows:
    print(f"{r[0]:<40}{r[1]:>10}{r[2]:>22}{r[3]:>24}")
print(f"\nnotebook run time {time.perf_counter() - T_START:.0f} s")
