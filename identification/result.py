"""What every estimator returns: the typed raw output, its host analysis, and the packaged results.

Contract
--------
Every engine — the compiled LM/GD/Adam program of :func:`identification.fit`, the batched program of
:func:`identification.fit_batch` and CasADi + IPOPT (:func:`identification.ipopt.fit_ipopt`) — ends
in one :class:`SolveOutput` (for a batch, every field with a leading batch axis). Then:

* :func:`host_analysis` turns its reduced Jacobian factor ``R`` into an
  :class:`~identification.uncertainty.Analysis` in NumPy, for one fit or a whole batch at once
  (engines that have the full Jacobian, IPOPT, call :func:`~identification.uncertainty.analyse`
  directly);
* :func:`package` builds a :class:`FitResult`, :func:`package_batch` a :class:`BatchFitResult`.

Intervals are formed on the transformed scale ``z`` and mapped back (so a positive parameter's
interval stays positive), with Student's t quantile for ``n_data - n_z`` degrees of freedom; standard
errors are in physical units by the delta method.

Example
-------
>>> import identification as idf, jaxlag
>>> cart = jaxlag.models.cart_pendulum()
>>> data = idf.synthetic_experiment(cart, cart.defaults, duration=2.0, rate=50.0, noise=1e-3, seed=0)
>>> res = idf.fit(cart, data, guess={"m1": 1.4, "k": 28.0}, fixed={"m2": 0.5, "b": 0.3, "l": 0.8, "g": 9.81})
>>> sorted(res.all_params) == sorted(cart.parameter_names)
True
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from .parameters import ParameterSpec
from .problem import Problem
from .status import RESULTS
from .uncertainty import Analysis, analyse

__all__ = ["SolveOutput", "FitResult", "BatchFitResult", "host_analysis", "package", "package_batch"]


class SolveOutput(NamedTuple):
    """The raw output of an estimator's solve (arrays; a batch has a leading axis on each)."""

    z: Any  # decision vector at the solution (single-shooting layout)
    cost: Any  # ½‖r‖² there
    iterations: Any  # evaluations (LM/GD/Adam) or IPOPT iterations
    reason: Any  # stop code (identification.status.RESULTS)
    converged: Any
    history: dict[str, Any]  # per-iteration arrays (NaN past the end)
    sims: tuple  # per experiment: the simulated observations (N, n_obs)
    x0s: tuple  # per experiment: the initial state (2n,)
    R: Any = None  # the reduced (p, p) Jacobian factor, analysed by host_analysis
    history_multiple: dict[str, Any] | None = None  # the multiple-shooting stage (before the polish)
    iterations_multiple: Any = None


def host_analysis(problem: Problem, out: SolveOutput, known_noise: bool, rtol: float) -> Analysis:
    """The uncertainty and identifiability analysis of ``out.R`` in NumPy (one fit, or a batch).

    Args:
        problem: the problem solved.
        out: the solve's output, with its reduced factor ``R``.
        known_noise: whether the residuals are whitened by given noise levels (then σ² = 1).
        rtol: the identifiability threshold on relative singular values.

    Returns:
        :class:`~identification.uncertainty.Analysis` (NumPy arrays).
    """
    z = np.asarray(out.z)
    return analyse(
        problem.spec,
        z,
        None,
        np.asarray(out.R),
        np.asarray(out.cost),
        problem.n_data,
        known_noise,
        rtol,
        xp=np,
        n_z=z.shape[-1],
    )


def _t975(dof: int) -> float:
    from scipy.stats import t as student_t

    return float(student_t.ppf(0.975, max(dof, 1)))


def _intervals(spec: ParameterSpec, z, se_z, q):
    zp = z[..., : spec.n_free]
    lo = spec.from_z(zp - q * se_z)
    hi = spec.from_z(zp + q * se_z)
    return {k: (np.asarray(lo[k]), np.asarray(hi[k])) for k in spec.free}


def _quality(y, ysim, names):
    out = {}
    for j, nm in enumerate(names):
        e = y[:, j] - ysim[:, j]
        dev = y[:, j] - y[:, j].mean()
        out[nm] = {
            "rms": float(np.sqrt(np.mean(e**2))),
            "fit_percent": float(100.0 * (1.0 - np.linalg.norm(e) / max(np.linalg.norm(dev), 1e-300))),
        }
    return out


def _format_direction(d: Mapping[str, float]) -> str:
    return " ".join(f"{v:+.2f}·ln({k})" for k, v in d.items() if abs(v) > 1e-3)


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, float | np.floating):
        x = float(x)
        return x if np.isfinite(x) else str(x)
    if isinstance(x, np.integer | np.bool_):
        return x.item()
    return x


@dataclass
class FitResult:
    """Outcome of :func:`identification.fit`. Dict fields are keyed by parameter name.

    ``params`` holds the free parameters' estimates, ``fixed`` the fixed values, and ``all_params`` both,
    ready for :func:`jaxlag.simulate`, :func:`jaxlag.energy_balance` or
    :func:`identification.equation_error.predict_inputs`. ``status`` is an
    :class:`identification.status.RESULTS` code, ``reason`` its text (for IPOPT, IPOPT's status), and
    ``message`` adds what the identifiability analysis found.
    """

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
    predicted: list[dict[str, np.ndarray]] = field(default_factory=list)  # simulated observations per experiment

    @property
    def all_params(self) -> dict[str, float]:
        """Every parameter value, free (estimated) and fixed."""
        return {**self.fixed, **self.params}

    @property
    def message(self) -> str:
        msg = self.reason
        if not self.identifiable:
            dirs = "; ".join(_format_direction(d) for d in self.undetermined)
            msg += (
                f". The parameters are NOT locally identifiable from these data: the direction {dirs} is "
                "undetermined (fix one of these parameters, or excite the system, e.g. with a known input)"
            )
        return msg

    def summary(self, truth: Mapping[str, float] | None = None) -> str:
        """A plain-text table of estimates, standard errors and 95 % intervals."""
        head = (
            f"{'param':>8} " + (f"{'true':>11} " if truth else "") + f"{'estimate':>12} {'stderr':>11} {'95% CI':>27}"
        )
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
        return _jsonable(
            {
                "params": self.params,
                "stderr": self.stderr,
                "ci95": self.ci95,
                "free": list(self.free),
                "fixed": self.fixed,
                "all_params": self.all_params,
                "correlation": self.correlation,
                "cost": self.cost,
                "iterations": self.iterations,
                "converged": self.converged,
                "status": self.status,
                "message": self.message,
                "identifiable": self.identifiable,
                "singular_values": self.singular_values,
                "undetermined": self.undetermined,
                "fit_quality": self.fit_quality,
                "initial_states": self.initial_states,
                "settings": self.settings,
                "timings": self.timings,
                "n_data": self.n_data,
                "history": dict(self.history),
            }
        )


@dataclass
class BatchFitResult:
    """Per-element results of :func:`identification.fit_batch`; arrays carry a leading batch axis of
    length ``B`` (``ci95[name]`` is ``(B, 2)``)."""

    params: dict[str, np.ndarray]
    stderr: dict[str, np.ndarray]
    ci95: dict[str, np.ndarray]  # (B, 2)
    cost: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    status: np.ndarray
    identifiable: np.ndarray
    free: tuple[str, ...]
    settings: dict[str, Any]
    timings: dict[str, float] = field(default_factory=dict)
    fixed: dict[str, float] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.cost.shape[0])

    @property
    def all_params(self) -> dict[str, np.ndarray]:
        """Every parameter value per element, ``(B,)`` each: the estimates and the fixed values."""
        return {**{k: np.full(len(self), v) for k, v in self.fixed.items()}, **self.params}

    @property
    def reasons(self) -> list[str]:
        return [RESULTS(int(s)).message for s in self.status]

    @property
    def fits_per_second(self) -> float:
        return len(self) / self.timings["run_s"]

    def coverage(self, truth: Mapping[str, float]) -> dict[str, float]:
        """Fraction of elements whose 95 % interval contains ``truth[name]`` (Monte-Carlo calibration)."""
        return {
            k: float(np.mean((self.ci95[k][:, 0] <= truth[k]) & (truth[k] <= self.ci95[k][:, 1])))
            for k in self.free
            if k in truth
        }

    def summary(self) -> str:
        lines = [
            f"{len(self)} fits, {int(self.converged.sum())} converged, "
            f"{int(self.identifiable.sum())} identifiable, run {self.timings['run_s']:.3f} s "
            f"({self.fits_per_second:.1f} fits/s), compile {self.timings['compile_s']:.2f} s"
        ]
        for k in self.free:
            v = self.params[k]
            iqr = np.subtract(*np.percentile(v, [75, 25]))
            lines.append(f"{k:>8}: median {np.median(v):.6g}, spread (IQR) {iqr:.3g}")
        return "\n".join(lines)


def package(
    problem: Problem,
    out: SolveOutput,
    an: Analysis,
    fixed_v: Mapping[str, float],
    experiments: Sequence,
    settings: dict[str, Any],
    timings: dict[str, float],
) -> FitResult:
    """A :class:`FitResult` from one solve's output and its analysis.

    Args:
        problem: the (single-shooting) problem whose optimum ``out`` is.
        out: the solve's output.
        an: its analysis (:func:`host_analysis`, or :func:`~identification.uncertainty.analyse`).
        fixed_v: the fixed parameters' values.
        experiments: the experiments fitted (for the fit quality of each channel).
        settings, timings: recorded as given.

    Returns:
        The :class:`FitResult`.
    """
    spec = problem.spec
    z = np.asarray(out.z)
    an = Analysis(*(np.asarray(v) for v in an))
    n_data = problem.n_data
    q = _t975(n_data - z.shape[0])
    pv = {k: float(v) for k, v in spec.from_z(z[: spec.n_free]).items()}
    dpdz = np.asarray(spec.dp_dz(z[: spec.n_free]))
    se_z = an.se_z
    stderr = {k: float(dpdz[i] * se_z[i]) for i, k in enumerate(spec.free)}
    ci = {k: (float(a), float(b)) for k, (a, b) in _intervals(spec, z, se_z, q).items()}
    cov_z = an.cov_z
    cov_p = cov_z * dpdz[:, None] * dpdz[None, :]
    d = np.sqrt(np.maximum(np.diagonal(cov_z), 1e-300))
    corr = cov_z / (d[:, None] * d[None, :])
    corr[~np.isfinite(se_z), :] = np.nan
    corr[:, ~np.isfinite(se_z)] = np.nan
    S = an.singular_values
    rel = S / max(S[0], 1e-300)
    und = []
    for i in np.flatnonzero(rel <= settings["identifiability_rtol"]):
        v = an.directions[i]
        v = v * np.sign(v[np.argmax(np.abs(v))])
        und.append({k: float(v[j]) for j, k in enumerate(spec.free)})
    quality, x0s, predicted = {}, [], []
    names = list(problem.system.coordinates) + [c + "_dot" for c in problem.system.coordinates]
    n = problem.system.n
    for i, (e, lay, sim, x0) in enumerate(zip(experiments, problem.experiments, out.sims, out.x0s, strict=True)):
        sim = np.asarray(sim)
        obs_names = [names[k] for k in lay.obs_index]
        y = np.stack([e.observations[k] for k in obs_names], axis=1)
        qual = _quality(y, sim, obs_names)
        predicted.append({k: sim[:, j] for j, k in enumerate(obs_names)})
        for ch, v in qual.items():
            quality[ch if len(experiments) == 1 else f"{ch}[{i}]"] = v
        x0 = np.asarray(x0)
        x0s.append({"q0": x0[:n], "qd0": x0[n:]})
    it = int(out.iterations)
    history = {k: np.asarray(v)[:it] for k, v in out.history.items()}
    if out.history_multiple is not None:
        itm = int(out.iterations_multiple)
        for k, v in out.history_multiple.items():
            history[f"multiple_shooting_{k}"] = np.asarray(v)[:itm]
    status = int(out.reason)
    return FitResult(
        params=pv,
        stderr=stderr,
        ci95=ci,
        correlation=corr,
        covariance=cov_p,
        free=spec.free,
        fixed=dict(fixed_v),
        cost=float(out.cost),
        iterations=it,
        converged=bool(out.converged),
        status=status,
        reason=RESULTS(status).message,
        identifiable=bool(an.identifiable),
        singular_values=S,
        undetermined=und,
        fit_quality=quality,
        initial_states=x0s,
        history=history,
        settings=settings,
        timings=timings,
        n_data=n_data,
        sigma2=float(an.sigma2),
        predicted=predicted,
    )


def package_batch(
    problem: Problem,
    out: SolveOutput,
    an: Analysis,
    fixed_v: Mapping[str, float],
    settings: dict[str, Any],
    timings: dict[str, float],
) -> BatchFitResult:
    """A :class:`BatchFitResult` from a batch's output (leading batch axis) and its analysis.

    Args:
        problem: the (single-shooting) problem of every element.
        out: the batched output, as NumPy arrays.
        an: its analysis (:func:`host_analysis` of the batch).
        fixed_v: the fixed parameters' values (shared by the batch).
        settings, timings: recorded as given.

    Returns:
        The :class:`BatchFitResult`.
    """
    spec = problem.spec
    z = np.asarray(out.z)
    se_z = np.asarray(an.se_z)
    dpdz = np.asarray(spec.dp_dz(z[:, : spec.n_free]))
    q = _t975(problem.n_data - z.shape[1])
    pv = {k: np.asarray(v) for k, v in spec.from_z(z[:, : spec.n_free]).items()}
    stderr = {k: dpdz[:, i] * se_z[:, i] for i, k in enumerate(spec.free)}
    ci = {k: np.stack([lo, hi], axis=1) for k, (lo, hi) in _intervals(spec, z, se_z, q).items()}
    return BatchFitResult(
        params=pv,
        stderr=stderr,
        ci95=ci,
        cost=np.asarray(out.cost),
        iterations=np.asarray(out.iterations),
        converged=np.asarray(out.converged).astype(bool),
        status=np.asarray(out.reason),
        identifiable=np.asarray(an.identifiable, dtype=bool),
        free=spec.free,
        settings=settings,
        timings=timings,
        fixed=dict(fixed_v),
    )
