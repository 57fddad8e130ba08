"""``fit``: estimate physical parameters from one or several experiments, in one compiled loop.

Contract
--------
``fit(system, data, *, guess, fixed, method="lm", ...) -> FitResult``

* ``data`` — an :class:`~identification.Experiment`, or a list of them sharing one parameter set
  (each with its own initial state);
* ``guess`` — starting values of the free parameters (default: the model's defaults for every
  parameter not in ``fixed``); ``fixed`` — values held fixed;
* ``method`` — ``"lm"`` (Levenberg–Marquardt, the default: measured fastest and most robust, see
  ``benchmarks/fit.py``), ``"gd"`` (preconditioned gradient descent, Armijo), ``"adam"``, or
  ``"ipopt"`` (the CasADi + IPOPT reference estimator, :func:`identification.ipopt.fit_ipopt`;
  ``options`` are then IPOPT options and ``shooting`` defaults to ``"multiple"``);
* ``positive`` (default: every parameter, or the model's ``metadata["positive"]``) are estimated on a
  log scale; ``bounds={name: (lo, hi)}`` uses a logistic transform;
* the unknown initial state is estimated as a nuisance (the default when the data do not give it);
* ``shooting="multiple"`` with ``segments=S`` cuts each record into ``S`` segments with their own
  initial states (continuity as heavily weighted residuals), then polishes with single shooting;
* ``sensitivity`` — how the RK4 trajectory is differentiated: ``"variational"`` (default; the discrete
  variational equation of :mod:`jaxlag.sensitivity`, measured 3–4× faster per Jacobian for one
  experiment) or ``"autodiff"`` (``jacfwd`` through the ``lax.scan``). Same derivatives to round-off.

The whole optimisation is one jit-compiled program per problem structure and data shapes: a second
fit with new data of the same shapes does not recompile. The uncertainty analysis of its optimum
(one QR and one SVD of the Jacobian) runs in NumPy on the host, which is cheaper than compiling it
(``fit_batch`` keeps it in its vmapped program). ``timings``: ``compile_s`` (trace, lower and XLA
compile of the first call of a structure; ~0 afterwards) and ``run_s`` (the program and the analysis).
The result carries estimates, standard errors, 95 % confidence intervals, the correlation matrix,
identifiability (see :mod:`identification.uncertainty`), per-channel fit quality, the history, and a
status with an actionable message.

Example
-------
>>> import identification as idf, jaxlag
>>> cart = jaxlag.models.cart_pendulum()
>>> data = idf.synthetic_experiment(cart, cart.defaults, duration=5.0, noise=1e-3, seed=0)
>>> res = idf.fit(cart, data, guess={"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21},
...               fixed={"l": 0.8, "g": 9.81})
>>> res.converged, res.identifiable
(True, True)
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from .experiment import Experiment
from .optimizers import REASONS, LMState, adam, gradient_descent, levenberg_marquardt, minimize, residual_and_jacobian
from .parameters import ParameterSpec, make_spec
from .residuals import ExperimentLayout, Problem, initial_state_guesses, make_residual, segment_layout
from .uncertainty import analyse, reduce_jacobian

__all__ = ["fit", "FitResult", "METHODS", "prepare"]

METHODS = ("lm", "gd", "adam")
DEFAULT_MAX_ITER = {"lm": 100, "gd": 5000, "adam": 3000}


def _optimizer(method: str, options: tuple, residual_size: int | None = None):
    opts = dict(options)
    if method == "lm":
        return levenberg_marquardt(residual_shape=(residual_size,) if residual_size else None, **opts)
    if method == "gd":
        return gradient_descent(**opts)
    if method == "adam":
        return adam(**opts)
    raise ValueError(f"unknown method {method!r}; choose one of {METHODS} (or 'ipopt' where available)")


@dataclass
class FitResult:
    """Outcome of :func:`fit`. Dict fields are keyed by parameter name."""

    params: dict[str, float]
    stderr: dict[str, float]
    ci95: dict[str, tuple[float, float]]
    correlation: np.ndarray
    covariance: np.ndarray
    free: tuple[str, ...]
    fixed: dict[str, float]
    cost: float
    iterations: int
    converged: bool
    status: int
    reason: str
    identifiable: bool
    singular_values: np.ndarray
    undetermined: list[dict[str, float]]
    fit_quality: dict[str, dict[str, float]]
    initial_states: list[dict[str, np.ndarray]]
    history: dict[str, np.ndarray]
    settings: dict[str, Any]
    timings: dict[str, float] = field(default_factory=dict)
    n_data: int = 0
    sigma2: float = float("nan")
    predicted: list[dict[str, np.ndarray]] = field(default_factory=list)   # simulated observations per experiment

    @property
    def message(self) -> str:
        msg = self.reason
        if not self.identifiable:
            dirs = "; ".join(_format_direction(d) for d in self.undetermined)
            msg += (f". The parameters are NOT locally identifiable from these data: the direction {dirs} is "
                    "undetermined (fix one of these parameters, or excite the system, e.g. with a known input)")
        return msg

    def summary(self, truth: Mapping[str, float] | None = None) -> str:
        """A plain-text table of estimates, standard errors and 95 % intervals."""
        head = f"{'param':>8} " + (f"{'true':>11} " if truth else "") + \
               f"{'estimate':>12} {'stderr':>11} {'95% CI':>27}"
        lines = [head, "-" * len(head)]
        for k in self.free:
            lo, hi = self.ci95[k]
            tv = f"{truth[k]:11.6g} " if truth and k in truth else ("" if not truth else f"{'':11} ")
            lines.append(f"{k:>8} {tv}{self.params[k]:12.7g} {self.stderr[k]:11.3g} [{lo:12.7g}, {hi:12.7g}]")
        lines.append(f"cost {self.cost:.6g} after {self.iterations} iterations: {self.message}")
        for ch, q in self.fit_quality.items():
            lines.append(f"  {ch}: RMS {q['rms']:.3g}, fit {q['fit_percent']:.2f} %")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready content."""
        def clean(x):
            if isinstance(x, dict):
                return {k: clean(v) for k, v in x.items()}
            if isinstance(x, list | tuple):
                return [clean(v) for v in x]
            if isinstance(x, np.ndarray):
                return clean(x.tolist())
            if isinstance(x, float | np.floating):
                x = float(x)
                return x if np.isfinite(x) else str(x)
            if isinstance(x, np.integer | np.bool_):
                return x.item()
            return x

        return clean({
            "params": self.params, "stderr": self.stderr, "ci95": self.ci95, "free": list(self.free),
            "fixed": self.fixed, "correlation": self.correlation, "cost": self.cost,
            "iterations": self.iterations, "converged": self.converged, "status": self.status,
            "message": self.message, "identifiable": self.identifiable,
            "singular_values": self.singular_values, "undetermined": self.undetermined,
            "fit_quality": self.fit_quality, "initial_states": self.initial_states,
            "settings": self.settings, "timings": self.timings, "n_data": self.n_data,
            "history": {k: v for k, v in self.history.items()},
        })


def _format_direction(d: Mapping[str, float]) -> str:
    return " ".join(f"{v:+.2f}·ln({k})" for k, v in d.items() if abs(v) > 1e-3)


# ---------------------------------------------------------------------- problem setup
def _as_experiments(data) -> list[Experiment]:
    if isinstance(data, Experiment):
        return [data]
    if isinstance(data, Sequence) and data and all(isinstance(e, Experiment) for e in data):
        return list(data)
    raise TypeError("data must be an identification.Experiment or a non-empty list of them; "
                    f"got {type(data).__name__}")


def prepare(system, experiments: list[Experiment], *, guess, fixed, positive, bounds, shooting, segments,
            solver, substeps, estimate_initial_state, continuity_weight, fast_math=False,
            sensitivity="variational", host=False):
    """Validate and build ``(problem, spec values, per-experiment arrays, z0)``; ``host=True`` returns the
    arrays as NumPy (for callers that stack many of them before one transfer)."""
    if solver not in ("rk4", "dopri5", "midpoint"):
        raise ValueError(f"unknown solver {solver!r}; choose rk4, dopri5 or midpoint")
    if shooting not in ("single", "multiple"):
        raise ValueError(f"shooting must be 'single' or 'multiple', got {shooting!r}")
    fixed = dict(fixed or {})
    if guess is None:
        defaults = system.defaults
        guess = {k: v for k, v in defaults.items() if k not in fixed}
    spec, guess_v, fixed_v = make_spec(system, guess, fixed, positive, bounds)
    kinds = {e.input_kind for e in experiments}
    if len(kinds) > 1:
        raise ValueError("all experiments of one fit must use the same input_kind")
    layouts, arrays, z_nuis = [], [], []
    for i, e in enumerate(experiments):
        a = e.arrays(system)
        known = "x0" in a
        est = (not known) if estimate_initial_state is None else bool(estimate_initial_state)
        if not known and not est:
            raise ValueError(f"experiment {i} gives no initial state (q0, qd0) and estimate_initial_state=False; "
                             "give q0= and qd0= or let the fit estimate them")
        x0_known = known and not est
        n_seg = 1
        L = 0
        if shooting == "multiple":
            n_seg = int(segments) if segments else max(2, (e.n_samples - 1) // 200)
            if n_seg < 2 or n_seg > (e.n_samples - 1) // 2:
                raise ValueError(f"segments={segments} does not fit experiment {i} with {e.n_samples} samples; "
                                 f"use 2..{(e.n_samples - 1) // 2}")
            L, _ = segment_layout(e.n_samples, n_seg)
        layouts.append(ExperimentLayout(tuple(int(k) for k in a["obs_index"]), x0_known, e.n_samples, n_seg, L))
        d = {"t": a["t"], "y": a["y"], "u": a["u"], "w": a["w"]}
        if x0_known:
            d["x0"] = a["x0"]
        arrays.append(d)
        first = 1 if x0_known else 0
        segs = range(first, n_seg)
        # every segment's start from the data at once (one batched least squares)
        guesses = initial_state_guesses(a, system.n, [min(s * L, e.n_samples - 1) if n_seg > 1 else 0 for s in segs])
        z_nuis.extend(a["x0"] if (s == 0 and known) else g for s, g in zip(segs, guesses, strict=True))
    problem = Problem(system, spec, tuple(layouts), solver, int(substeps), kinds.pop(),
                      float(continuity_weight), bool(fast_math), _sensitivity(sensitivity))
    z0 = np.concatenate([spec.to_z(guess_v)] + [np.ravel(s) for s in z_nuis])
    put = (lambda v: np.asarray(v, dtype=float)) if host else jnp.asarray
    data = tuple({k: put(v) for k, v in d.items()} for d in arrays)
    return problem, guess_v, fixed_v, data, put(z0)


# ---------------------------------------------------------------------- the compiled program
def _sensitivity(name: str) -> str:
    if name not in ("variational", "autodiff"):
        raise ValueError(f"sensitivity must be 'variational' or 'autodiff', got {name!r}")
    return name


def _ms_to_ss(problem: Problem, z):
    """Map a multiple-shooting decision vector to the single-shooting one (segment 0 states)."""
    p = problem.spec.n_free
    ns = problem.n_state
    parts = [z[:p]]
    off = p
    for e, size in zip(problem.experiments, problem.nuisance_sizes(), strict=True):
        if not e.x0_known:
            parts.append(z[off:off + ns])
        off += size
    return jnp.concatenate(parts)


def _solve(problem: Problem, method: str, options: tuple, max_iter: int, polish: bool, progress: bool,
           z0, data, fixed):
    """Trace-level fit: optimisation and polish. Returns a dict of arrays, with the reduced ``(p, p)``
    factor of the final Jacobian (:func:`~identification.uncertainty.reduce_jacobian`), which
    :func:`host_analysis` analyses in NumPy (for a batch, all elements at once)."""
    opt = _optimizer(method, options, problem.residual_size())
    out: dict[str, Any] = {}
    multiple = any(e.n_segments > 1 for e in problem.experiments)
    fun = make_residual(problem, data, fixed)
    if progress:
        fun_progress = _with_progress(fun)
    else:
        fun_progress = fun
    # zero residual = roundoff relative to the (weighted) data themselves
    floor = 1e-24 * 0.5 * sum(jnp.sum((d["y"] * d["w"][None, :]) ** 2) for d in data)
    res = minimize(opt, fun_progress, z0, max_iter=max_iter, cost_floor=floor)
    if multiple:
        out["history_multiple_shooting"] = res.history._asdict()
        out["iterations_multiple_shooting"] = res.iterations
        ss = problem.single_shooting()
        fun = make_residual(ss, data, fixed)
        z_ss = _ms_to_ss(problem, res.z)
        if polish:
            lin = dict(options).get("linear_solver", "lapack") if method == "lm" else "lapack"
            res = minimize(levenberg_marquardt(residual_shape=(ss.residual_size(),), linear_solver=lin), fun, z_ss,
                           max_iter=DEFAULT_MAX_ITER["lm"], cost_floor=floor)
        else:
            res = res._replace(z=z_ss)
        problem = ss
    z = res.z
    if isinstance(res.state, LMState):
        r, J = res.state.r, res.state.J       # already evaluated at the accepted point
    else:
        r, J = residual_and_jacobian(fun, z)
    cost = 0.5 * jnp.sum(r * r)
    out["R"] = reduce_jacobian(J, problem.spec.n_free)     # analysed on the host (host_analysis)
    sims, x0s = [], []
    off_z, off_r = problem.spec.n_free, 0
    for e, d, size in zip(problem.experiments, data, problem.nuisance_sizes(), strict=True):
        x0s.append(d["x0"] if e.x0_known else z[off_z:off_z + size])
        off_z += size
        m = e.n_samples * len(e.obs_index)
        sims.append(d["y"] - r[off_r:off_r + m].reshape(e.n_samples, -1) / d["w"][None, :])   # simulated observations
        off_r += m
    out.update(z=z, cost=cost, iterations=res.iterations, reason=res.reason, converged=res.converged,
               history=res.history._asdict(), sims=tuple(sims), x0s=tuple(x0s))
    return out


def _with_progress(fun):
    """Print iteration and cost from inside the compiled loop once a fit has run for > 1 s."""
    state = {"start": None, "count": 0, "last": 0.0}

    def report(cost):
        now = time.perf_counter()
        if state["start"] is None:
            state["start"] = now
        state["count"] += 1
        if now - state["start"] > 1.0 and now - state["last"] > 0.5:
            state["last"] = now
            print(f"  evaluation {state['count']:5d}  cost {float(cost):.6e}", flush=True)

    def wrapped(z):
        r = fun(z)
        jax.debug.callback(report, 0.5 * jnp.sum(jax.lax.stop_gradient(r) ** 2))
        return r

    return wrapped


@lru_cache(maxsize=64)
def compiled_fit(problem: Problem, method: str, options: tuple, max_iter: int, polish: bool, progress: bool,
                 batched: bool, chunk: int = 0, devices: int = 1):
    """The jitted program for one problem structure (cached: no retrace for new data).

    The program ends at the optimum's reduced ``(p, p)`` Jacobian factor
    (:func:`~identification.uncertainty.reduce_jacobian`, no LAPACK call); :func:`host_analysis` does
    the uncertainty and identifiability analysis in NumPy, for one fit or a whole batch at once
    (measured: 0.25 s less XLA compile than analysing in the program; the reduced factor instead of
    ``r`` and ``J`` saved 0.16 ms of a 7.6 ms fit).

    ``batched``: the fit over a leading batch axis, ``vmap``-ed in chunks of ``chunk`` elements run one
    after another (``lax.map(..., batch_size=chunk)``; ``chunk=0``: the whole batch in one ``vmap``);
    ``devices > 1``: the same on every device's shard of the batch (``shard_map``).
    """
    def run(z0, data, fixed):
        return _solve(problem, method, options, max_iter, polish, progress, z0, data, fixed)

    if not batched:
        return jax.jit(run)

    def batch_run(z0, data, fixed):
        if chunk <= 0:
            return jax.vmap(run, in_axes=(0, 0, None))(z0, data, fixed)
        return jax.lax.map(lambda zd: run(zd[0], zd[1], fixed), (z0, data), batch_size=chunk)

    if devices > 1:
        # each device fits its own shard, chunk after chunk, with no communication (the scalarized
        # programs bind primitives without varying-axis annotations, hence check_vma=False)
        mesh = Mesh(np.array(jax.devices()[:devices]), ("batch",))
        return jax.jit(jax.shard_map(batch_run, mesh=mesh, in_specs=(PartitionSpec("batch"), PartitionSpec("batch"),
                                                                     PartitionSpec()),
                                     out_specs=PartitionSpec("batch"), check_vma=False))
    return jax.jit(batch_run)


# ---------------------------------------------------------------------- packaging
def _t975(dof: int) -> float:
    from scipy.stats import t as student_t

    return float(student_t.ppf(0.975, max(dof, 1)))


def _intervals(spec: ParameterSpec, z, se_z, q):
    zp = z[..., :spec.n_free]
    lo = spec.from_z(zp - q * se_z)
    hi = spec.from_z(zp + q * se_z)
    return {k: (np.asarray(lo[k]), np.asarray(hi[k])) for k in spec.free}


def _quality(y, ysim, names):
    out = {}
    for j, nm in enumerate(names):
        e = y[:, j] - ysim[:, j]
        dev = y[:, j] - y[:, j].mean()
        out[nm] = {"rms": float(np.sqrt(np.mean(e**2))),
                   "fit_percent": float(100.0 * (1.0 - np.linalg.norm(e) / max(np.linalg.norm(dev), 1e-300)))}
    return out


def host_analysis(problem: Problem, raw, known_noise: bool, rtol: float):
    """``raw`` with the analysis (:func:`identification.uncertainty.analyse` in NumPy) of its reduced
    factor ``R`` in place of it; ``raw`` may hold one fit or a batch (leading axis)."""
    raw = dict(raw)
    R, z = np.asarray(raw.pop("R")), np.asarray(raw["z"])
    raw["analysis"] = analyse(problem.spec, z, None, R, np.asarray(raw["cost"]), problem.n_data, known_noise, rtol,
                              xp=np, n_z=z.shape[-1])._asdict()
    return raw


def package(problem: Problem, raw, fixed_v, experiments, settings, timings) -> FitResult:
    spec = problem.spec
    z = np.asarray(raw["z"])
    an = {k: np.asarray(v) for k, v in raw["analysis"].items()}
    n_data = problem.n_data
    q = _t975(n_data - z.shape[0])
    pv = {k: float(v) for k, v in spec.from_z(z[:spec.n_free]).items()}
    dpdz = np.asarray(spec.dp_dz(z[:spec.n_free]))
    se_z = an["se_z"]
    stderr = {k: float(dpdz[i] * se_z[i]) for i, k in enumerate(spec.free)}
    ci = {k: (float(a), float(b)) for k, (a, b) in _intervals(spec, z, se_z, q).items()}
    cov_z = an["cov_z"]
    cov_p = cov_z * dpdz[:, None] * dpdz[None, :]
    d = np.sqrt(np.maximum(np.diagonal(cov_z), 1e-300))
    corr = cov_z / (d[:, None] * d[None, :])
    corr[~np.isfinite(se_z), :] = np.nan
    corr[:, ~np.isfinite(se_z)] = np.nan
    S = an["singular_values"]
    rel = S / max(S[0], 1e-300)
    und = []
    for i in np.flatnonzero(rel <= settings["identifiability_rtol"]):
        v = an["directions"][i]
        v = v * np.sign(v[np.argmax(np.abs(v))])
        und.append({k: float(v[j]) for j, k in enumerate(spec.free)})
    quality, x0s, predicted = {}, [], []
    names = list(problem.system.coordinates) + [c + "_dot" for c in problem.system.coordinates]
    n = problem.system.n
    for i, (e, lay, sim, x0) in enumerate(zip(experiments, problem.experiments, raw["sims"], raw["x0s"],
                                              strict=True)):
        sim = np.asarray(sim)
        obs_names = [names[k] for k in lay.obs_index]
        y = np.stack([e.observations[k] for k in obs_names], axis=1)
        qual = _quality(y, sim, obs_names)
        predicted.append({k: sim[:, j] for j, k in enumerate(obs_names)})
        for ch, v in qual.items():
            quality[ch if len(experiments) == 1 else f"{ch}[{i}]"] = v
        x0 = np.asarray(x0)
        x0s.append({"q0": x0[:n], "qd0": x0[n:]})
    hist_raw = {k: np.asarray(v) for k, v in raw["history"].items()}
    it = int(raw["iterations"])
    history = {k: v[:it] for k, v in hist_raw.items()}
    if "history_multiple_shooting" in raw:
        itm = int(raw["iterations_multiple_shooting"])
        for k, v in raw["history_multiple_shooting"].items():
            history[f"multiple_shooting_{k}"] = np.asarray(v)[:itm]
    status = int(raw["reason"])
    return FitResult(params=pv, stderr=stderr, ci95=ci, correlation=corr, covariance=cov_p, free=spec.free,
                     fixed=dict(fixed_v), cost=float(raw["cost"]), iterations=it,
                     converged=bool(raw["converged"]), status=status, reason=REASONS[status],
                     identifiable=bool(an["identifiable"]), singular_values=S, undetermined=und,
                     fit_quality=quality, initial_states=x0s, history=history, settings=settings,
                     timings=timings, n_data=n_data, sigma2=float(an["sigma2"]), predicted=predicted)


def _check_method(method):
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {METHODS}, or 'ipopt' for fit()")


def fit(system, data, *, guess: Mapping[str, float] | None = None, fixed: Mapping[str, float] | None = None,
        method: str = "lm", positive="auto", bounds=None, shooting: str | None = None, segments: int | None = None,
        solver: str = "rk4", substeps: int = 1, estimate_initial_state: bool | None = None,
        max_iter: int | None = None, options: Mapping[str, Any] | None = None, polish: bool = True,
        continuity_weight: float = 10.0, identifiability_rtol: float = 1e-7,
        progress: bool = False, fast_math: bool = False, sensitivity: str = "variational") -> FitResult:
    """Fit the free parameters of ``system`` to ``data``; see the module docstring."""
    if method == "ipopt":
        from .ipopt import fit_ipopt  # lazy: CasADi is imported only when asked for

        return fit_ipopt(system, data, guess=guess, fixed=fixed, positive=positive, bounds=bounds, solver=solver,
                         substeps=substeps, shooting=shooting or "multiple", segments=segments,
                         estimate_initial_state=estimate_initial_state, ipopt_options=options,
                         max_iter=int(max_iter or 500), identifiability_rtol=identifiability_rtol)
    shooting = shooting or "single"
    _check_method(method)
    exps = _as_experiments(data)
    problem, guess_v, fixed_v, arrays, z0 = prepare(
        system, exps, guess=guess, fixed=fixed, positive=positive, bounds=bounds, shooting=shooting,
        segments=segments, solver=solver, substeps=substeps, estimate_initial_state=estimate_initial_state,
        continuity_weight=continuity_weight, fast_math=fast_math, sensitivity=sensitivity)
    max_iter = int(max_iter or DEFAULT_MAX_ITER[method])
    known_noise = all(e.noise is not None and set(e.noise) == set(e.observations) for e in exps)
    opts = tuple(sorted((options or {}).items()))
    prog = compiled_fit(problem, method, opts, max_iter, bool(polish), bool(progress), False)
    fixed_j = {k: jnp.asarray(v) for k, v in fixed_v.items()}
    raw, timings = run_compiled(prog, z0, arrays, fixed_j)
    t0 = time.perf_counter()
    raw = host_analysis(problem, raw, known_noise, float(identifiability_rtol))
    timings["run_s"] += time.perf_counter() - t0       # the fit's run time includes its analysis
    settings = {"method": method, "solver": solver, "substeps": int(substeps), "shooting": shooting,
                "segments": [e.n_segments for e in problem.experiments], "max_iter": max_iter,
                "options": dict(opts), "estimate_initial_state": [not e.x0_known for e in problem.experiments],
                "transforms": dict(zip(problem.spec.free, problem.spec.transforms, strict=True)),
                "identifiability_rtol": float(identifiability_rtol), "known_noise": known_noise,
                "fast_math": bool(fast_math), "sensitivity": sensitivity}
    return package(problem, raw, fixed_v, exps, settings, timings)


_COMPILED: OrderedDict = OrderedDict()     # bounded: least recently used executables are dropped
_COMPILED_MAX = 64

#: XLA options for the fit programs. XLA's while-loop invariant code motion hoists every scalar that
#: depends only on the parameters out of the integrator's time loop (54 loop-carried scalars for the
#: cart-pendulum), which costs compile time and buys nothing at run time here. Measured on the
#: benchmark fit (2 cores, interleaved): XLA compile 2.0 -> 1.65 s, run time unchanged (25.9 / 24.9 ms).
#: XLA:CPU's legacy (non-MLIR) fusion emitters: measured in one process, both orders, the benchmark fit
#: compiles in 1.43-1.55 against 1.90-2.01 s of XLA time with the same run time (7.25-7.53 against
#: 7.03-7.87 ms), and fit_batch at B = 256 compiles in 2.1 against 5.3 s and runs at 333 against
#: 311 fits/s. (Two sessions ago, before the loop option, they ran the fit 30 % slower.)
COMPILER_OPTIONS: dict[str, Any] = {"xla_disable_hlo_passes": "while-loop-invariant-code-motion",
                                    "xla_cpu_use_fusion_emitters": False}


def run_compiled(prog, *args):
    """Compile ``prog`` once per argument shapes/shardings (cached), run it; return (outputs, timings)."""
    compiled, compile_s = compile_cached(prog, *args)
    t1 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, {"compile_s": compile_s, "run_s": time.perf_counter() - t1}


def compile_cached(prog, *args):
    """``(compiled, seconds spent compiling)`` for ``prog`` at these argument shapes/shardings (cached)."""
    leaves = jax.tree_util.tree_leaves(args)
    options = dict(COMPILER_OPTIONS)
    key = (prog, jax.tree_util.tree_structure(args),
           tuple((a.shape, str(a.dtype), str(getattr(a, "sharding", ""))) for a in leaves),
           tuple(sorted(options.items())))
    t0 = time.perf_counter()
    compiled = _COMPILED.get(key)
    if compiled is None:
        compiled = prog.lower(*args).compile(compiler_options=options or None)
        _COMPILED[key] = compiled
        while len(_COMPILED) > _COMPILED_MAX:
            _COMPILED.popitem(last=False)
    else:
        _COMPILED.move_to_end(key)
    return compiled, time.perf_counter() - t0
