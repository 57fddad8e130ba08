# %% [markdown]
# # A thousand fits at once: batch identification, coverage and speed
#
# A 95 % confidence interval makes a frequentist promise: **if the experiment were repeated many times,
# the interval would contain the true value in 95 % of the repetitions.** One fit (notebook 02) cannot test
# that; a thousand can. `identification.fit_batch` runs independent fits of many equal-shape experiments
# as *one* program — the single-experiment fit under `jax.vmap` — so the thousand fits cost one compilation
# and run together. It uses every core by itself: the batch is cut into one part per core, each fitted
# by the same compiled program from its own thread (one XLA:CPU program runs on one core).
#
# The Monte-Carlo study: the same cart-and-pendulum ($m_1 = 1$ kg, $m_2 = 0.5$ kg, $k = 20$ N/m,
# $b = 0.3$ N s/m), 1000 short experiments (4 s at 50 Hz, the model's multisine push on the cart) that
# differ only in their measurement noise ($\sigma = 10^{-3}$, a different seed each), each fitted from its
# own random guess 30–50 % off. We look at
#
# 1. the distribution of the estimates against the truth and against the predicted standard errors,
# 2. the coverage of the 95 % intervals: the fraction $\hat c$ that contain the truth. If the intervals
#    are right, $1000\,\hat c \sim \mathrm{Binomial}(1000, 0.95)$, so $\hat c$ should fall in the band
#    $0.95 \pm 1.96\sqrt{0.95\cdot 0.05/1000} \approx [0.936, 0.964]$ 95 % of the time,
# 3. where the time goes: compilation versus running, and how the speed compares with other tools.

# %%
import json
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Patch
from scipy import stats

import identification as idf
import jaxlag

plt.rcParams.update({"figure.dpi": 100, "axes.grid": True, "grid.alpha": 0.3})
cart = jaxlag.models.cart_pendulum()
truth = cart.defaults
FIXED = {"l": truth["l"], "g": truth["g"]}
FREE = ("m1", "m2", "k", "b")
UNIT = {"m1": "kg", "m2": "kg", "k": "N/m", "b": "N s/m"}
B = 1000

t0 = time.perf_counter()
batch = idf.synthetic_experiments(cart, truth, seeds=range(B), duration=4.0, rate=50.0, noise=1e-3)  # one simulation
rng = np.random.default_rng(2024)
factor = 1 + rng.choice([-1.0, 1.0], (B, 4)) * rng.uniform(0.3, 0.5, (B, 4))  # 30-50 % off, either side
guesses = {name: truth[name] * factor[:, i] for i, name in enumerate(FREE)}
print(f"{B} experiments of {batch[0].n_samples} samples made in {time.perf_counter() - t0:.1f} s")

# %%
t0 = time.perf_counter()
res = idf.fit_batch(cart, batch, guess=guesses, fixed=FIXED, method="lm")
wall = time.perf_counter() - t0
print(res.summary())
print(
    f"wall time of the fit_batch call: {wall:.1f} s "
    f"(compile {res.timings['compile_s']:.1f} s + run {res.timings['run_s']:.1f} s + host-side preparation)"
)
reasons, counts = np.unique(res.reasons, return_counts=True)
print("status counts:", {str(r): int(n) for r, n in zip(reasons, counts, strict=True)})

# %% [markdown]
# ## 1. The estimates
#
# Histograms of the 1000 estimates, with the truth, and the normal density that the fits themselves predict
# (centred on the truth, width = the median reported standard error). If the uncertainty analysis is right,
# the histogram and the curve agree.

# %%
fig, axes = plt.subplots(1, 4, figsize=(15, 3.8))
for ax, name in zip(axes, FREE, strict=True):
    v, se = res.params[name], np.median(res.stderr[name])
    ax.hist(v, bins=40, density=True, color="C0", alpha=0.6, label=f"{B} estimates")
    grid = np.linspace(v.min(), v.max(), 200)
    ax.plot(grid, stats.norm.pdf(grid, truth[name], se), "k-", label=f"N(truth, median s.e. {se:.2g})")
    ax.axvline(truth[name], color="C3", lw=2, label=f"truth {truth[name]:g}")
    ax.set(xlabel=f"{name} [{UNIT[name]}]", ylabel=f"probability density [1/({UNIT[name]})]")
    ax.set_ylim(top=1.5 * ax.get_ylim()[1])
    ax.xaxis.set_major_locator(plt.MaxNLocator(4))
    ax.legend(fontsize=7, loc="upper left")
    ax.ticklabel_format(axis="x", useOffset=False)
fig.suptitle("1000 independent fits, each from its own guess 30–50 % off")
plt.tight_layout()
plt.show()
for name in FREE:
    v = res.params[name]
    print(
        f"{name:>3}: mean {v.mean():.6g} (truth {truth[name]:g}), sample std {v.std(ddof=1):.3g}, "
        f"median reported s.e. {np.median(res.stderr[name]):.3g}"
    )

# %% [markdown]
# ## 2. Coverage of the 95 % confidence intervals

# %%
inside = {name: (res.ci95[name][:, 0] <= truth[name]) & (truth[name] <= res.ci95[name][:, 1]) for name in FREE}
coverage = {name: float(v.mean()) for name, v in inside.items()}
lo, hi = stats.binom.interval(0.95, B, 0.95)
print("coverage:", {k: f"{v:.3f}" for k, v in coverage.items()}, f"| binomial 95 % band [{lo / B:.3f}, {hi / B:.3f}]")

fig, ax = plt.subplots(figsize=(7, 4))
ax.axhspan(lo / B, hi / B, color="0.85", label=f"binomial 95 % band for n = {B}")
ax.axhline(0.95, color="k", ls="--", label="nominal 0.95")
ax.plot(range(4), [coverage[n] for n in FREE], "o", ms=10, color="C0", label="observed coverage")
ax.set(
    xticks=range(4),
    xticklabels=list(FREE),
    xlabel="parameter",
    ylim=(0.90, 1.0),
    ylabel="fraction of 95 % CIs containing the truth [–]",
    title="Monte-Carlo coverage of the 95 % intervals",
)
ax.legend(loc="lower right")
plt.show()

# %% [markdown]
# The observed coverages sit inside the band that sampling alone explains: the reported intervals mean what
# they say (for this well-excited experiment at this noise level, where the linearisation behind the
# Gauss–Newton covariance is accurate).
#
# ## 3. Where the time goes
#
# `res.timings` separates the one-off compilation of the vmapped program from running it. The compile
# time hardly depends on the batch size (though a new batch size is a new shape, and compiles again); the
# run time grows with it. A second batch of the same shapes reuses the compiled program. The rest of the
# wall time is spent on the host, preparing the 1000 problems before the compiled program starts.

# %%
host = wall - res.timings["compile_s"] - res.timings["run_s"]
parts = {
    "compile (once)": res.timings["compile_s"],
    f"run ({B} fits)": res.timings["run_s"],
    "host-side preparation": host,
}
fig, ax = plt.subplots(figsize=(8, 2.4))
left = 0.0
for (label, seconds), color in zip(parts.items(), ("C1", "C0", "C7"), strict=True):
    ax.barh(0, seconds, left=left, color=color, label=f"{label}: {seconds:.1f} s")
    left += seconds
ax.set(
    yticks=[],
    xlabel="wall time [s]",
    title=f"fit_batch of {B} experiments: {res.fits_per_second:.0f} fits/s once compiled "
    f"({1e3 / res.fits_per_second:.1f} ms per fit)",
)
ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.4), ncol=3, fontsize=9)
plt.show()

# %% [markdown]
# ## 4. Against peers
#
# The benchmarks in `benchmarks/` (run `python -m benchmarks.simulate` and `python -m benchmarks.fit`)
# time jaxlag against hand-written closed forms, numba and scipy on the same problems and write JSON files to
# `benchmarks/results/`. This cell plots whatever results it finds there; it does not run the benchmarks
# (they take longer than this notebook should).

# %%
RESULTS = Path("..") / "benchmarks" / "results"
found = sorted(RESULTS.glob("*.json")) if RESULTS.is_dir() else []
print("benchmark result files:", [p.name for p in found] or "none")


def load(name):
    # results/<name>.json, or the <name> section of results/all.json
    for path, key in ((RESULTS / f"{name}.json", None), (RESULTS / "all.json", name)):
        if path.exists():
            doc = json.loads(path.read_text())
            doc = doc.get(key) if key else doc
            if isinstance(doc, dict):
                return doc
    return None


def simulate_panels(doc):
    # seconds per trajectory: one trajectory (B = 1), and the largest batch size measured
    res = doc["results"]
    sizes = sorted({int(B) for per_B in res.values() for B in per_B})
    panels = []
    for B in dict.fromkeys([1, sizes[-1]]):
        bars = {c: per_B[str(B)]["seconds"] / B for c, per_B in res.items() if per_B.get(str(B), {}).get("seconds")}
        label = "one trajectory" if B == 1 else f"a batch of {B} trajectories"
        steps = doc.get("problem", {}).get("steps")
        panels.append(
            (f"simulation, {label}" + (f" of {steps} RK4 steps" if steps else "") + ": seconds per trajectory", bars)
        )
    return panels


def fit_panels(doc):
    # seconds per fit: single fits (identification.fit per method, peers) and batched fits per element
    bars = {f"identification.fit ({m})": s["run_s"] for m, s in doc.get("single", {}).items() if s.get("run_s")}
    bars.update({name: p["seconds"] for name, p in doc.get("peers", {}).items() if p.get("seconds")})
    for B_, e in doc.get("batch", {}).items():
        for cand, v in e.items():
            if isinstance(v, dict) and v.get("fits_per_s"):
                bars[f"{cand}, B = {B_}, per fit"] = 1.0 / v["fits_per_s"]
    if doc.get("scipy_numba_loop", {}).get("fits_per_s"):
        bars["scipy + numba, Python loop, per fit"] = 1.0 / doc["scipy_numba_loop"]["fits_per_s"]
    data = doc.get("problem", {}).get("data", "")
    return [("identification: seconds per fit" + (f"\n{data}" if data else ""), bars)]


panels = []
for name, extract in (("simulate", simulate_panels), ("fit", fit_panels)):
    doc = load(name)
    if doc is None:
        continue
    try:
        new = [(t, b) for t, b in extract(doc) if b]
    except (AttributeError, KeyError, TypeError, ValueError, IndexError) as err:
        print(f"{name}: unrecognised result layout ({err!r}); skipped")
        continue
    note = f"{doc.get('machine', {}).get('cpu', 'unknown CPU')}" + (", quick run" if doc.get("quick") else "")
    panels += [(f"{t}\n{note}, load average {doc.get('load_average_start')}", b) for t, b in new]

if not panels:
    print(
        "No benchmark results to plot: benchmarks/results/ has no simulate.json or fit.json yet.\n"
        "Run `python -m benchmarks.simulate` and `python -m benchmarks.fit` from the repository root, then\n"
        "rebuild this notebook (`python notebooks/build.py 03`). The comparison chart is skipped."
    )
else:
    heights = [1.3 + 0.32 * len(b) for _, b in panels]
    fig, axes = plt.subplots(
        len(panels), 1, figsize=(10, sum(heights)), squeeze=False, gridspec_kw={"height_ratios": heights}
    )
    for ax, (title, bars) in zip(axes[:, 0], panels, strict=True):
        names = sorted(bars, key=bars.get)
        ours = ["C0" if ("jaxlag" in n or "identification" in n or "fit_batch" in n) else "C7" for n in names]
        ax.barh(names, [bars[n] for n in names], color=ours)
        ax.bar_label(ax.containers[0], labels=[f"{bars[n]:.3g} s" for n in names], fontsize=8, padding=3)
        ax.set(xscale="log", xlabel="time [s] (log scale, lower is better)", title=title)
        ax.set_xlim(right=ax.get_xlim()[1] * 4)
        ax.tick_params(axis="y", labelsize=8)
        ax.legend(
            handles=[Patch(color="C0", label="jaxlag / identification"), Patch(color="C7", label="peers")],
            loc="lower right",
            fontsize=8,
        )
    plt.tight_layout()
    plt.show()

# %% [markdown]
# Read the chart for what it measures, on the machine it names: hand-written closed forms and numba loops
# are the speed of light for one small mechanism, so the generic autodiff path is judged by how close it
# comes to them, and by what it offers that they do not — equations derived from three energy functions,
# forward- and reverse-mode derivatives through the integrator, and batches under `vmap`. A "quick" run
# uses fewer repeats and smaller batches than the full benchmark.

# %% [markdown]
# **What to take away.** `fit_batch` turns a Monte-Carlo study — a thousand complete nonlinear
# identifications with uncertainty analysis — into one call of a few seconds on two cores (measured when
# this notebook was built: about 2.6 s of compilation, paid once per experiment shape, and about 0.8 s of
# running). The estimates scatter as the reported standard errors predict, and
# the 95 % intervals contain the truth about 95 % of the time: the uncertainty that `identification`
# reports can be taken at face value for experiments like this one.
