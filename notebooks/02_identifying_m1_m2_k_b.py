# %% [markdown]
# # Identifying $m_1$, $m_2$, $k$ and $b$ from measured motion
#
# The cart-and-pendulum of notebook 01 has parameters $p = (m_1, m_2, k, b)$ that we do not know; the rod
# length $l = 0.8$ m and $g = 9.81$ m/s² are known. We push the cart with a known force $F_1(t)$ and measure
# the cart position $x$ and the rod angle $\theta$ at 50 Hz with noise $\sigma = 10^{-3}$ (m, rad).
#
# **Output-error identification.** For a candidate $p$ (and an initial state $x_0 = (q_0, \dot q_0)$, which
# we do not know either and estimate alongside) simulate, and compare with the data:
#
# $$ r(p, x_0) = \big(y_i - h(x(t_i;\,p, x_0))\big)_{i=1..N}, \qquad
#    \min_{p,\,x_0}\ \tfrac12\,\lVert r\rVert^2 . $$
#
# Positive parameters are estimated as $z = \ln p$. Three optimizers are available in `identification.fit`,
# all running inside one compiled loop, with the Jacobian $J = \partial r/\partial z$ by forward-mode
# autodiff through the integrator:
#
# * `"gd"` — preconditioned gradient descent, $\delta = -\alpha\,D^{-1} J^{\mathsf T} r$ with a line search;
# * `"adam"` — Adam, a gradient method with per-coordinate step sizes from running moments;
# * `"lm"` — Levenberg–Marquardt,
#   $(J^{\mathsf T}J + \lambda\,\mathrm{diag}\,J^{\mathsf T}J)\,\delta = -J^{\mathsf T} r$,
#   which uses the least-squares structure (Gauss–Newton near the optimum).
#
# At the optimum the Gauss–Newton covariance $\hat\sigma^2 (J^{\mathsf T}J)^{-1}$ gives standard errors and
# 95 % confidence intervals, and the singular values of the (scaled) sensitivity tell whether the data
# determine the parameters at all.

# %%
import time

import matplotlib.pyplot as plt
import numpy as np

import identification as idf
import jaxlag

plt.rcParams.update({"figure.dpi": 100, "axes.grid": True, "grid.alpha": 0.3})
cart = jaxlag.models.cart_pendulum()
truth = cart.defaults  # m1 = 1 kg, m2 = 0.5 kg, k = 20 N/m, b = 0.3 N s/m
FIXED = {"l": truth["l"], "g": truth["g"]}
FREE = ("m1", "m2", "k", "b")
UNIT = {"m1": "kg", "m2": "kg", "k": "N/m", "b": "N s/m"}
guess = {"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21}  # 30-40 % off
data = idf.synthetic_experiment(cart, truth, duration=10.0, rate=50.0, noise=1e-3, seed=0)
print(f"{data.n_samples} samples of {data.observed}; inputs {tuple(data.inputs)}")

# %%
fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
axes[0].plot(data.t, data.inputs["F1"], "C2", label="known input $F_1$")
axes[0].set_ylabel("force [N]")
axes[1].plot(data.t, data.observations["x"], ".", ms=3, label="measured $x$")
axes[1].set_ylabel("$x$ [m]")
axes[2].plot(data.t, data.observations["theta"], ".", ms=3, color="C3", label=r"measured $\theta$")
axes[2].set(xlabel="time $t$ [s]", ylabel=r"$\theta$ [rad]")
for a in axes:
    a.legend(loc="upper right")
axes[0].set_title("the experiment: 10 s at 50 Hz, noise σ = 1e-3")
plt.tight_layout()
plt.show()

# %% [markdown]
# ## 1. Three optimizers on the same data
#
# Each call compiles one program for the problem's structure and the data shapes (the compile time is
# reported separately), then runs it.

# %%
fits = {}
for method in ("gd", "adam", "lm"):
    fits[method] = res = idf.fit(cart, data, guess=guess, fixed=FIXED, method=method)
    print(f"--- {method}: compile {res.timings['compile_s']:.1f} s, run {res.timings['run_s']:.2f} s")
    print(res.summary(truth))

# %%
m_data = fits["lm"].n_data
floor = 0.5 * (m_data - 4 - 4) * 1e-3**2  # expected ½‖r‖² at the optimum: ½ (N - n_z) σ²
fig, ax = plt.subplots(figsize=(8, 4.5))
for method, res in fits.items():
    c = res.history["cost"]
    ax.plot(np.arange(1, c.size + 1), c, label=f"{method}: {res.iterations} iterations, {res.timings['run_s']:.2f} s")
ax.axhline(floor, color="k", ls=":", label=r"noise floor $\frac{1}{2}(N - n_z)\,\sigma^2$")
ax.set(
    xscale="log",
    yscale="log",
    xlabel="iteration + 1",
    ylabel="cost ½‖r‖² [m², rad²]",
    title="convergence from a guess 30–40 % off",
)
ax.legend()
plt.show()
for method, res in fits.items():
    dev = max(abs(res.params[k] / fits["lm"].params[k] - 1) for k in FREE)
    print(f"{method:>4}: converged = {res.converged!s:5} ({res.reason}); largest relative difference from lm {dev:.1e}")

# %% [markdown]
# All three reach the same minimum, at the noise floor. Levenberg–Marquardt needs about ten iterations —
# each is a Gauss–Newton step on a problem whose residual is small at the optimum — while the gradient
# methods need hundreds to thousands. That is why `"lm"` is the default. Read the status lines with the
# numbers: a gradient method may stop with "no step reduces the cost" although its estimate agrees with
# Levenberg–Marquardt's to many digits — its line search has run out of representable decrease *at* the
# minimum, so the estimate is fine and the verdict merely pessimistic.
#
# ## 2. Fitted versus measured
#
# The fit returns the model simulated at the estimates (parameters and estimated initial state) for every
# observed channel, `FitResult.predicted` (one dict per experiment). Lay it over the data: the residuals
# should be white noise of standard deviation $\sigma = 10^{-3}$.

# %%
best = fits["lm"]
fig, axes = plt.subplots(2, 2, figsize=(12, 5.5), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
for j, (name, unit, small) in enumerate((("x", "m", "mm"), ("theta", "rad", "mrad"))):
    y, yhat = data.observations[name], best.predicted[0][name]
    label = "$x$" if name == "x" else r"$\theta$"
    axes[0, j].plot(data.t, y, ".", ms=3, color="0.5", label=f"measured {label}")
    axes[0, j].plot(data.t, yhat, f"C{3 * j}", label=f"fitted model {label}")
    axes[0, j].set(ylabel=f"{label} [{unit}]")
    axes[0, j].legend(loc="upper right")
    axes[1, j].plot(
        data.t,
        1e3 * (y - yhat),
        ".",
        ms=2,
        color=f"C{3 * j}",
        label=f"residual, RMS {1e3 * np.std(y - yhat):.3f} {small}",
    )
    axes[1, j].axhspan(-1, 1, color="0.85", label="± σ")
    axes[1, j].set(xlabel="time $t$ [s]", ylabel=f"residual [{small}]")
    axes[1, j].legend(loc="upper right", fontsize=9)
axes[0, 0].set_title("cart position")
axes[0, 1].set_title("rod angle")
plt.tight_layout()
plt.show()

# %% [markdown]
# ## 3. Confidence intervals
#
# The 95 % intervals from the Gauss–Newton covariance (formed on $\ln p$ and mapped back), shown as the
# relative error $\hat p/p_{\rm true} - 1$. The truth should lie inside about 95 % of the time — notebook 03
# checks that claim over a thousand experiments.

# %%
fig, ax = plt.subplots(figsize=(7, 4))
for i, name in enumerate(FREE):
    est, (lo, hi) = best.params[name], best.ci95[name]
    rel = 100 * (est / truth[name] - 1)
    err = [[100 * (est - lo) / truth[name]], [100 * (hi - est) / truth[name]]]
    ax.errorbar(
        i,
        rel,
        yerr=err,
        fmt="o",
        capsize=6,
        color=f"C{i}",
        label=f"{name} = {est:.5g} {UNIT[name]}, 95 % CI [{lo:.5g}, {hi:.5g}]",
    )
ax.axhline(0.0, color="k", lw=1, label="truth")
ax.set(
    xticks=range(4),
    xticklabels=[f"${n[0]}_{n[1]}$" if len(n) == 2 else f"${n}$" for n in FREE],
    xlabel="parameter",
    ylabel="estimate / truth − 1 [%]",
    title="estimates with 95 % confidence intervals",
)
ax.legend(fontsize=8, loc="best")
plt.show()

# %% [markdown]
# ## 4. Identifiability: what a free response cannot tell
#
# Without an input, the equations of motion are
#
# $$ \big(m_1 A + m_2 B(q)\big)\,\ddot q = -k\,x\,e_1 - b\,\dot x\,e_1 + m_2\, C(q,\dot q), $$
#
# linear in $(m_1, m_2, k, b)$ (with $l$, $g$ known). Multiply all four by the same $c > 0$: both sides
# scale by $c$ and the motion is unchanged. A free response can therefore determine only the **ratios**
# $m_2/m_1$, $k/m_1$, $b/m_1$ — the direction $\ln m_1 + \ln m_2 + \ln k + \ln b$ is invisible. A known
# force in newtons fixes the scale: $F_1$ enters unscaled, so the forced response determines all four.
#
# The fit detects this from the singular values of the scaled sensitivity $\partial r/\partial\ln p$:

# %%
free = idf.synthetic_experiment(
    cart, truth, duration=10.0, rate=50.0, noise=1e-3, seed=1, free_response=True, q0=(0.1, 0.5), qd0=(0.0, 0.0)
)
res_free = idf.fit(cart, free, guess=guess, fixed=FIXED, method="lm")  # same shapes: no recompilation
res_forced = fits["lm"]
print("free response:   identifiable =", res_free.identifiable)
print("  message:", res_free.message)
print("  undetermined direction (in ln p):", {k: round(v, 3) for k, v in res_free.undetermined[0].items()})
print("  standard errors:", res_free.stderr)
print("  the ratios are determined:")
for name in ("m2", "k", "b"):
    r_est, r_true = res_free.params[name] / res_free.params["m1"], truth[name] / truth["m1"]
    print(f"    {name}/m1 = {r_est:.5f}  (truth {r_true:.5f}, error {100 * (r_est / r_true - 1):+.3f} %)")
print("forced response: identifiable =", res_forced.identifiable, "|", res_forced.message)


# %%
# the cost along the invisible direction: scale (m1, m2, k, b) by c at each fit's optimum
def cost_along_scale(res, exp, c):
    p = {**res.params, **res.fixed}
    p.update({name: c * res.params[name] for name in FREE})
    x0 = res.initial_states[0]
    tr = jaxlag.simulate(system=cart, params=p, q0=x0["q0"], qd0=x0["qd0"], ts=exp.t, inputs=exp.arrays(cart)["u"])
    y = np.stack([exp.observations[k] for k in ("x", "theta")], axis=1)
    return 0.5 * np.sum((y - np.asarray(tr.q)) ** 2)


cs = np.geomspace(0.7, 1 / 0.7, 31)  # symmetric in ln c, includes c = 1
fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
for res, label, color in ((res_forced, "forced response", "C0"), (res_free, "free response", "C3")):
    s = res.singular_values / res.singular_values[0]
    axes[0].semilogy(np.arange(1, 5), s, "o-", color=color, label=label)
    axes[1].semilogy(
        cs,
        [cost_along_scale(res, data if res is res_forced else free, c) for c in cs],
        "o-",
        ms=3,
        color=color,
        label=label,
    )
axes[0].axhline(res_free.settings["identifiability_rtol"], color="k", ls=":", label="identifiability threshold")
axes[0].set(
    xticks=range(1, 5),
    xlabel="singular value index",
    ylabel=r"$\sigma_i / \sigma_1$ (scaled sensitivity) [–]",
    title="singular values of ∂r/∂ln p",
)
axes[1].set(
    xlabel=r"common scale factor $c$ on $(m_1, m_2, k, b)$ [–]",
    ylabel="cost ½‖r‖² [m², rad²]",
    title="cost along $p \\to c\\,p$",
)
for a in axes:
    a.legend()
plt.tight_layout()
plt.show()

# %% [markdown]
# In free response the smallest singular value collapses to rounding level and the cost is flat along
# $p \to c\,p$: the software reports the parameters as not identifiable, names the undetermined direction
# (all four with equal weight, i.e. $\ln(m_1 m_2 k b)$), gives them infinite standard errors rather than
# misleadingly tight ones — yet the ratios it returns are accurate. With the known force the same
# direction costs a lot, and all four parameters are determined.
#
# ## 5. Long records: single versus multiple shooting
#
# On a long record of a large swing the single-shooting cost is treacherous. Release the rod at
# $\theta_0 = 2.5$ rad, near the top, and excite the cart for 20 s: the simulated trajectory depends so
# sensitively on the parameters that, after a few seconds, a wrong guess predicts a motion unrelated to the
# data and the cost surface is full of local minima.
#
# **Multiple shooting** cuts the record into $S$ segments of length $T/S$, gives each segment its own
# initial state $s_j$ (initialised from the data) and simulates them independently:
#
# $$ \min_{p,\,s_1..s_S}\ \tfrac12 \sum_j \sum_{t_i\in\text{seg } j} \lVert y_i - h(x(t_i;\,p, s_j))\rVert^2
#    + \tfrac12 \sum_j \lVert c \odot (x(t_{j+1};\,p, s_j) - s_{j+1})\rVert^2 . $$
#
# Each segment is short, so it stays close to the data even for a poor $p$, and the continuity residuals
# (second sum) pull the segments into one trajectory as the fit converges. `identification.fit` then
# polishes the result with single shooting, so the final estimate and its uncertainty are those of one
# continuous trajectory.

# %%
# 20 s at 25 Hz: 501 samples like the first experiment, so single shooting reuses its compiled program
long = idf.synthetic_experiment(
    cart, truth, duration=20.0, rate=25.0, noise=1e-3, seed=3, q0=(0.05, 2.5), qd0=(0.0, 0.0)
)
SEGMENTS = 20  # of 1 s each
far = {"m1": 0.7, "m2": 0.6, "k": 14.0, "b": 0.6}  # factors 0.7, 1.2, 0.7, 2.0


def rel_err(res):
    return max(abs(res.params[k] / truth[k] - 1) for k in FREE)


single = idf.fit(cart, long, guess=far, fixed=FIXED, shooting="single")
multi = idf.fit(cart, long, guess=far, fixed=FIXED, shooting="multiple", segments=SEGMENTS)
for label, res in (("single shooting", single), (f"multiple shooting, {SEGMENTS} segments", multi)):
    print(
        f"--- {label}: compile {res.timings['compile_s']:.1f} s, run {res.timings['run_s']:.2f} s, "
        f"largest relative error {rel_err(res):.1e}"
    )
    print(res.summary(truth))

# %%
fig, axes = plt.subplots(1, 2, figsize=(13, 4.3), gridspec_kw={"width_ratios": [2, 1]})
axes[0].plot(long.t, long.observations["theta"], ".", ms=2, color="0.5", label=r"measured $\theta$")
axes[0].plot(long.t, single.predicted[0]["theta"], "C1", lw=1.2, label=f"single shooting (error {rel_err(single):.0%})")
axes[0].plot(
    long.t, multi.predicted[0]["theta"], "C0--", lw=1.2, label=f"multiple shooting (error {rel_err(multi):.0e})"
)
axes[0].set(
    xlabel="time $t$ [s]",
    ylabel=r"$\theta$ [rad] (the rod goes over the top)",
    title="20 s record at 25 Hz, rod released at 2.5 rad",
)
axes[0].legend(loc="lower left", fontsize=9)
c = single.history["cost"]
axes[1].plot(np.arange(c.size), c, "C1", label="single shooting")
cm = multi.history["multiple_shooting_cost"]
axes[1].plot(np.arange(cm.size), cm, "C0", label=f"multiple shooting ({SEGMENTS} segments)")
cp = multi.history["cost"]
axes[1].plot(cm.size - 1 + np.arange(cp.size), cp, "C0:", lw=2, label="… then single-shooting polish")
axes[1].axhline(
    0.5 * long.n_samples * 2 * 1e-6, color="k", ls=":", lw=1, label=r"noise floor $\approx\frac{1}{2}N\sigma^2$"
)
axes[1].set(yscale="log", xlabel="iteration", ylabel="cost ½‖r‖² [m², rad²]", title="convergence")
axes[1].legend(fontsize=8)
plt.tight_layout()
plt.show()

# %% [markdown]
# **How wide is each basin?** One guess is an anecdote. Try several more, drawn log-uniformly between 0.5
# and 1.6 times the truth for each parameter (same shapes, so no recompilation):

# %%
rng = np.random.default_rng(0)
guesses = [far] + [
    {k: truth[k] * f for k, f in zip(FREE, np.exp(rng.uniform(np.log(0.5), np.log(1.6), 4)), strict=True)}
    for _ in range(6)
]
runs = {"single": [single], "multiple": [multi]}  # guess 0 is `far`, fitted above
t0 = time.perf_counter()
for g in guesses[1:]:
    runs["single"].append(idf.fit(cart, long, guess=g, fixed=FIXED, shooting="single"))
    runs["multiple"].append(idf.fit(cart, long, guess=g, fixed=FIXED, shooting="multiple", segments=SEGMENTS))
errors = {k: [rel_err(r) for r in v] for k, v in runs.items()}
print(f"{len(guesses) - 1} more guesses x 2 fits in {time.perf_counter() - t0:.1f} s")
tol = 1e-2
for k, v in errors.items():
    print(f"{k:9s} shooting reached the truth (error < {tol:.0%}) from {sum(e < tol for e in v)} of {len(v)} guesses")

fig, ax = plt.subplots(figsize=(8, 4))
idx = np.arange(len(guesses))
bars = ax.bar(idx - 0.2, errors["single"], 0.4, color="C1", label="single shooting")
ax.bar_label(
    bars,
    labels=["conv.*" if r.converged else "max_iter" if r.status == 5 else "stuck" for r in runs["single"]],
    fontsize=7,
)
ax.bar(idx + 0.2, errors["multiple"], 0.4, color="C0", label=f"multiple shooting ({SEGMENTS} segments)")
ax.axhline(tol, color="k", ls=":", label="1 % (success threshold)")
ax.set(
    yscale="log",
    ylim=(1e-5, 1e2),
    xticks=idx,
    xticklabels=[f"guess {i}" for i in idx],
    xlabel="starting guess",
    ylabel="largest relative parameter error [–]",
    title="basin of attraction on the 20 s record",
)
ax.legend(loc="upper center", ncol=3, fontsize=8)
plt.show()

# %% [markdown]
# Single shooting stops far from the truth from every one of these starts — either at `max_iter` wandering
# through the rugged cost, or "converged" (marked *) at a wrong local minimum whose cost is orders of magnitude
# above the noise floor: a local optimizer's "converged" means only that it cannot improve, so always compare
# the final cost, or the fit quality, with the noise level. Multiple shooting
# reaches the truth from all of them: short segments keep the residual nearly quadratic in $p$, widening the
# basin of attraction far beyond that of single shooting. It costs more per iteration (20 segments with 4
# initial-state components each: 80 more unknowns), which is why single shooting remains the default for
# short, well-behaved records.
