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

Identifiability verdict, per free parameter (``FitResult.identifiability[name]``; for a batch, per
element):

* ``"structurally non-identifiable"`` — it takes part in a direction of relative parameter changes
  that the data do not determine at all (relative singular value ``<= identifiability_rtol``; standard
  error ``inf``);
* ``"at bound"`` — it ran into a bound of its transform (:func:`identification.uncertainty.at_bound`):
  its interval is one-sided, ``(bound, nan)`` or ``(nan, bound)``, the other end undetermined, and its
  standard error NaN;
* ``"practically non-identifiable"`` — its 95 % interval ``[lo, hi]`` spans more than a factor
  ``max_interval_ratio`` (default :data:`MAX_INTERVAL_RATIO` = 10): ``max(|lo|, |hi|) / min(|lo|, |hi|)
  > 10``, or the interval contains 0 (then not even the sign is determined). For a log-scale parameter
  ``hi/lo = exp(2·t·se_z)``, so the verdict is a relative standard error above ``ln(10)/(2·1.96)`` ≈ 59 %;
* ``"identifiable"`` otherwise.

``identifiable`` is True only when every free parameter is identifiable; ``structurally_identifiable``
keeps the singular-value test alone. The ``message`` names each parameter that is not, and why.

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
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np

from .parameters import ParameterSpec
from .problem import Problem, segment_layout
from .status import RESULTS
from .transforms import Bounded, Log
from .uncertainty import Analysis, analyse

__all__ = [
    "SolveOutput",
    "FitResult",
    "BatchFitResult",
    "host_analysis",
    "package",
    "package_batch",
    "MAX_INTERVAL_RATIO",
    "VERDICTS",
]

#: A free parameter whose 95 % interval spans more than this factor is practically non-identifiable.
MAX_INTERVAL_RATIO = 10.0
IDENTIFIABLE = "identifiable"
PRACTICAL = "practically non-identifiable"
STRUCTURAL = "structurally non-identifiable"
AT_BOUND = "at bound"
#: The per-parameter identifiability verdicts (see the module docstring).
VERDICTS = (IDENTIFIABLE, PRACTICAL, STRUCTURAL, AT_BOUND)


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
    # multiple shooting without polish: per experiment every segment's initial state (S, 2n) and the
    # continuity defects x_end(segment s) - x0(segment s+1), (S-1, 2n)
    segment_x0s: tuple | None = None
    defects: tuple | None = None


def host_analysis(
    problem: Problem, out: SolveOutput, known_noise: bool, rtol: float, n_z: int | None = None
) -> Analysis:
    """The uncertainty and identifiability analysis of ``out.R`` in NumPy (one fit, or a batch).

    Args:
        problem: the problem solved.
        out: the solve's output, with its reduced factor ``R``.
        known_noise: whether the residuals are whitened by given noise levels (then σ² = 1).
        rtol: the identifiability threshold on relative singular values.
        n_z: the number of unknowns, for the degrees of freedom (default: the length of ``out.z``; a
            multiple-shooting estimate without polish has every segment's initial state among them).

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
        n_z=z.shape[-1] if n_z is None else int(n_z),
    )


@lru_cache(maxsize=256)
def _t975(dof: int) -> float:
    from scipy.stats import t as student_t

    return float(student_t.ppf(0.975, max(dof, 1)))


def _bound_value(t, side: int) -> float:
    """The bound a parameter with transform ``t`` ran into (``side`` -1 lower, +1 upper)."""
    if isinstance(t, Bounded):
        return t.lo if side < 0 else t.hi
    if isinstance(t, Log):
        return 0.0 if side < 0 else np.inf
    return -np.inf if side < 0 else np.inf


def _intervals(spec: ParameterSpec, z, se_z, q, bound=None):
    """95 % intervals on ``z`` mapped back; a parameter at a bound gets ``(bound, nan)`` / ``(nan, bound)``."""
    zp = z[..., : spec.n_free]
    lo = spec.from_z(zp - q * se_z)
    hi = spec.from_z(zp + q * se_z)
    out = {}
    for i, (k, t) in enumerate(zip(spec.free, spec.transforms, strict=True)):
        a, b = np.array(lo[k], dtype=float), np.array(hi[k], dtype=float)
        if bound is not None:
            side = np.asarray(bound)[..., i]
            a = np.where(side < 0, _bound_value(t, -1), np.where(side > 0, np.nan, a))
            b = np.where(side > 0, _bound_value(t, 1), np.where(side < 0, np.nan, b))
        out[k] = (a, b)
    return out


def _interval_ratio(lo, hi):
    """``max(|lo|, |hi|) / min(|lo|, |hi|)`` of each interval; ``inf`` when it contains 0 or is not finite."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    a, b = np.abs(lo), np.abs(hi)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        same_sign = (np.sign(lo) * np.sign(hi) > 0) & np.isfinite(lo) & np.isfinite(hi)
        r = np.maximum(a, b) / np.minimum(a, b)
    return np.where(same_sign, r, np.inf)


def _verdicts(spec: ParameterSpec, se_z, bound, ci, ratio: float):
    """Per free parameter ``(verdict array, interval-ratio array)``, elementwise over leading axes."""
    out, ratios = {}, {}
    for i, k in enumerate(spec.free):
        r = _interval_ratio(*ci[k])
        s = np.asarray(se_z)[..., i]
        side = np.asarray(bound)[..., i] if bound is not None else np.zeros_like(s, dtype=int)
        v = np.where(
            side != 0, AT_BOUND, np.where(np.isposinf(s), STRUCTURAL, np.where(r > ratio, PRACTICAL, IDENTIFIABLE))
        )
        out[k], ratios[k] = v, r
    return out, ratios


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
    """Outcome of :func:`identification.fit` (and :func:`identification.ipopt.fit_ipopt`).

    Dict fields are keyed by parameter name; arrays over the free parameters are in the order of ``free``.
    ``params`` holds the free parameters' estimates, ``fixed`` the fixed values, and :attr:`all_params`
    both, ready for :func:`jaxlag.simulate`, :func:`jaxlag.energy_balance` or
    :func:`identification.equation_error.predict_inputs`. :attr:`message` is ``reason`` followed by what the
    identifiability analysis found, each finding with its remedy; :meth:`summary` prints a table and
    :meth:`to_dict` gives JSON-ready content.

    Attributes:
        params: the estimates of the free parameters, ``{name: float}``.
        stderr: their standard errors in physical units (delta method from the transformed scale); ``inf``
            for a parameter in an undetermined direction, NaN for a parameter at a bound.
        ci95: their 95 % confidence intervals ``{name: (lo, hi)}``, formed on the transformed scale with
            Student's t quantile and mapped back (so a positive parameter's interval stays positive); at a
            bound, one-sided: ``(bound, nan)`` or ``(nan, bound)``.
        correlation: ``(p, p)`` correlation matrix of the free parameters (NaN rows and columns where the
            standard error is not finite).
        covariance: ``(p, p)`` covariance of the free parameters in physical units: the projected
            Gauss–Newton covariance ``sigma2 · (J⊥ᵀJ⊥)⁻¹`` on the transformed scale, with the initial states
            projected out as nuisance parameters, scaled by ``∂p/∂z`` (see :mod:`identification.uncertainty`).
        free: the names of the free (estimated) parameters, in the order of the arrays.
        fixed: the values of the parameters held fixed.
        cost: ``½‖r‖²`` at the estimate, ``r`` the residuals of every observed channel and sample (divided
            by the noise levels when the experiments give them).
        iterations: residual + Jacobian evaluations (Levenberg–Marquardt) or gradient evaluations (gradient
            descent, Adam); IPOPT's iteration count for IPOPT.
        converged: whether the stop counts as convergence (``identification.RESULTS(status).converged``;
            for IPOPT, a successful IPOPT return status).
        status: the stop code, an int of the enum :class:`identification.RESULTS`: ``1`` gtol, ``2``
            ftol, ``3`` xtol, ``4`` zero residual (converged); ``5`` max_iter, ``6`` non-finite start,
            ``7`` no progress (not converged). ``identification.RESULTS(status).message`` is its text with
            the remedy; the enum lists every code.
        reason: the text of ``status`` (for IPOPT, IPOPT's return status).
        identifiable: whether every free parameter's verdict in ``identifiability`` is ``"identifiable"``.
        singular_values: singular values, descending, of the scaled sensitivity ``∂r/∂ln|p|`` (the
            Jacobian in relative parameter changes, initial states projected out); a value below
            ``identifiability_rtol`` times the largest marks an undetermined direction.
        undetermined: those directions, one ``{name: component}`` dict each, in relative parameter changes
            (e.g. ``{"m1": 0.5, "m2": 0.5, "k": 0.5, "b": 0.5}``: scaling all four together is not seen).
        fit_quality: per observed channel (``"x"``, or ``"x[1]"`` for experiment 1 of several),
            ``{"rms": RMS of the residual, "fit_percent": 100·(1 − ‖y − ŷ‖/‖y − mean(y)‖)}``.
        initial_states: per experiment, ``{"q0": (n,) array, "qd0": (n,) array}``: the initial state used,
            given by the data or estimated.
        history: per-iteration arrays, one entry per evaluation after the first. Levenberg–Marquardt,
            gradient descent and Adam: ``"cost"``, ``"grad_norm"`` (‖∇cost‖∞ on the transformed scale),
            ``"damping"`` (LM's λ; GD's step size; Adam's learning rate) and ``"accepted"`` (the step
            changed the estimate); with multiple shooting and ``polish``, the multiple-shooting stage's
            arrays again under ``"multiple_shooting_cost"`` etc. IPOPT: ``"cost"``, ``"inf_pr"``,
            ``"inf_du"``, ``"mu"``.
        settings: what was run, JSON-ready: ``method``, ``solver``, ``solver_options``, ``substeps``,
            ``shooting``, ``segments``, ``polish``, ``max_iter``, ``options`` (the method's),
            ``estimate_initial_state``, ``transforms``, ``identifiability_rtol``, ``known_noise``,
            ``fast_math``, ``sensitivity``.
        timings: seconds: ``compile_s`` (trace and compile on the first fit of a problem structure, ~0
            afterwards) and ``run_s`` (the rest of the call: preparation, the optimisation, the analysis and
            the packaging), and for :func:`identification.fit` its parts ``prepare_s`` (validation, data
            arrays, initial-state guess), ``program_s`` (the compiled program) and ``analysis_s`` (analysis and
            packaging).
        n_data: the number of residuals (observed samples × channels, all experiments).
        sigma2: the residual variance behind the covariance: ``2·cost / (n_data − number of unknowns)``,
            or 1 when the noise levels are given (the residuals are then whitened).
        predicted: per experiment, ``{observed channel: (N,) array}``: the simulated observations at the
            estimate, from the experiment's initial state.
        identifiability: per free parameter, its verdict: ``"identifiable"``, ``"practically
            non-identifiable"`` (95 % interval wider than a factor
            :data:`identification.result.MAX_INTERVAL_RATIO`, or containing 0), ``"structurally
            non-identifiable"`` (in an undetermined direction) or ``"at bound"``.
        interval_ratio: per free parameter, ``max(|lo|, |hi|) / min(|lo|, |hi|)`` of its 95 % interval
            (``inf`` when the interval contains 0 or is not finite).
        at_bound: the names of the free parameters that ran into a bound of their transform.
        structurally_identifiable: the singular-value test alone (no undetermined direction).
        notes: the analysis's findings beyond ``reason``, each with its remedy (they make up
            :attr:`message`).

    Example:
        >>> import identification as idf, jaxlag
        >>> cart = jaxlag.models.cart_pendulum()
        >>> data = idf.synthetic_experiment(cart, cart.defaults, duration=2.0, rate=50.0, noise=1e-3, seed=0)
        >>> res = idf.fit(cart, data, guess={"m1": 1.4, "k": 28.0}, fixed={"m2": 0.5, "b": 0.3, "l": 0.8, "g": 9.81})
        >>> res.free, res.converged, idf.RESULTS(res.status).converged
        (('m1', 'k'), True, True)
        >>> res.covariance.shape, sorted(res.history)
        ((2, 2), ['accepted', 'cost', 'damping', 'grad_norm'])
        >>> res.predicted[0]["x"].shape, sorted(res.initial_states[0])
        ((101,), ['q0', 'qd0'])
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
    identifiability: dict[str, str] = field(default_factory=dict)
    interval_ratio: dict[str, float] = field(default_factory=dict)
    at_bound: list[str] = field(default_factory=list)
    structurally_identifiable: bool = True
    notes: list[str] = field(default_factory=list)

    @property
    def all_params(self) -> dict[str, float]:
        """Every parameter value, free (estimated) and fixed."""
        return {**self.fixed, **self.params}

    @property
    def message(self) -> str:
        """``reason``, then what the analysis found: undetermined directions, parameters at a bound or with
        too wide an interval, an implausible initial state — each with its remedy."""
        msg = self.reason
        if not self.structurally_identifiable:
            dirs = "; ".join(_format_direction(d) for d in self.undetermined)
            msg += (
                f". The parameters are NOT locally identifiable from these data: the direction {dirs} is "
                "undetermined (fix one of these parameters, or excite the system, e.g. with a known input)"
            )
        for note in self.notes:
            msg += ". " + note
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
                "structurally_identifiable": self.structurally_identifiable,
                "identifiability": self.identifiability,
                "interval_ratio": self.interval_ratio,
                "at_bound": self.at_bound,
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
    length ``B`` (``ci95[name]`` is ``(B, 2)``). ``identifiability[name]`` is the ``(B,)`` array of
    verdicts (see :mod:`identification.result`), ``identifiable`` is True where every parameter is
    identifiable, ``at_bound[name]`` is ``(B,)``: -1 at the lower bound, +1 at the upper, 0 inside.

    The fields mean what they mean in :class:`FitResult`, per element; ``len(res)`` is ``B``.

    Attributes:
        params: ``{name: (B,) array}`` of estimates of the free parameters.
        stderr: ``{name: (B,) array}`` of standard errors in physical units.
        ci95: ``{name: (B, 2) array}`` of 95 % intervals (lower, upper).
        cost: ``(B,)`` ``½‖r‖²`` at each estimate.
        iterations: ``(B,)`` evaluations each element took.
        converged: ``(B,)`` bool, per element (elements are independent).
        status: ``(B,)`` stop codes of :class:`identification.RESULTS`; :attr:`reasons` has their texts.
        identifiable: ``(B,)`` bool: every free parameter of the element is identifiable.
        free: the names of the free parameters.
        settings: what was run (as :attr:`FitResult.settings`, plus the batch's ``chunk``/``workers``).
        timings: seconds for the whole batch: ``compile_s`` and ``run_s`` (the per-element preparation
            ``prepare_s``, the program ``program_s`` and the batch's analysis).
        fixed: the fixed values, shared by the batch.
        identifiability: ``{name: (B,) array}`` of verdicts (:data:`identification.result.VERDICTS`).
        interval_ratio: ``{name: (B,) array}``: ``max(|lo|, |hi|) / min(|lo|, |hi|)`` of each interval.
        at_bound: ``{name: (B,) int array}``: -1 at the lower bound, +1 at the upper, 0 inside.
        structurally_identifiable: ``(B,)`` bool: the singular-value test alone.

    Example:
        >>> import numpy as np, identification as idf, jaxlag
        >>> cart = jaxlag.models.cart_pendulum()
        >>> data = [idf.synthetic_experiment(cart, cart.defaults, duration=2.0, rate=50.0, noise=1e-3, seed=s)
        ...         for s in range(4)]
        >>> res = idf.fit_batch(cart, data, guess={"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21},
        ...                     fixed={"l": 0.8, "g": 9.81})
        >>> len(res), res.ci95["k"].shape, bool(res.converged.all())
        (4, (4, 2), True)
        >>> res.reasons[0].startswith("converged")
        True
    """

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
    identifiability: dict[str, np.ndarray] = field(default_factory=dict)
    interval_ratio: dict[str, np.ndarray] = field(default_factory=dict)
    at_bound: dict[str, np.ndarray] = field(default_factory=dict)
    structurally_identifiable: np.ndarray | None = None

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


def _notes(spec: ParameterSpec, verdict, ratio, ci, bound, ratio_max: float) -> list[str]:
    """The message's sentences on the parameters that are not identifiable, with the reason and remedy."""
    notes = []
    at = [k for k in spec.free if verdict[k] == AT_BOUND]
    if at:
        parts = []
        for i, k in enumerate(spec.free):
            if k in at:
                side = int(np.asarray(bound)[i])
                parts.append(
                    f"{k} at its {'lower' if side < 0 else 'upper'} bound {_bound_value(spec.transforms[i], side):.6g}"
                )
        notes.append(
            "Parameter(s) ran into a bound: " + ", ".join(parts) + " (the optimum lies on or beyond it, so "
            "its interval is one-sided and its standard error undetermined; widen the bound if it is not "
            "physical, or fix the parameter there)"
        )
    prac = [k for k in spec.free if verdict[k] == PRACTICAL]
    if prac:
        parts = [
            f"{k} in [{float(ci[k][0]):.3g}, {float(ci[k][1]):.3g}]"
            + (" (contains 0)" if not np.isfinite(ratio[k]) else f" (a factor {float(ratio[k]):.3g})")
            for k in prac
        ]
        notes.append(
            f"Practically non-identifiable (95 % interval wider than a factor {ratio_max:g}): "
            + "; ".join(parts)
            + ". The data determine these poorly: excite the system more, use more or less noisy data, or fix "
            "them"
        )
    return notes


def _implausible_initial_states(problem: Problem, experiments: Sequence, x0s) -> list[str]:
    """Sentences for each estimated initial state with a component far outside the range the data show."""
    from .problem import RANGE_STRIDE, state_ranges

    names = list(problem.system.coordinates) + [c + "_dot" for c in problem.system.coordinates]
    out = []

    def outside(lo, hi, x):
        span = hi - lo
        tol = 0.5 * span + 1e-12 * np.maximum(np.abs(lo), np.abs(hi))
        return np.isfinite(lo) & ((x < lo - tol) | (x > hi + tol) | ~np.isfinite(x))

    for i, (e, lay, x0) in enumerate(zip(experiments, problem.experiments, x0s, strict=True)):
        if lay.x0_known:
            continue
        a = e.arrays(problem.system)
        x = np.asarray(x0, dtype=float)
        # first the slopes at every RANGE_STRIDE-th node: their range lies inside the full one, so a state
        # inside it (with its tolerance) is inside the full range too, and the verdict is the full check's
        if not np.any(outside(*state_ranges(a, problem.system.n, stride=RANGE_STRIDE), x)):
            continue
        lo, hi = state_ranges(a, problem.system.n)
        bad = outside(lo, hi, x)
        if np.any(bad):
            parts = [f"{names[k]} = {x[k]:.3g} against [{lo[k]:.3g}, {hi[k]:.3g}]" for k in np.flatnonzero(bad)]
            where = "" if len(experiments) == 1 else f" of experiment {i}"
            out.append(
                f"The estimated initial state{where} is implausible, far outside the range the data show: "
                + ", ".join(parts)
                + ". Give the initial state (Experiment(..., q0=..., qd0=...)) or use multiple shooting "
                "(shooting='multiple')"
            )
    return out


def package(
    problem: Problem,
    out: SolveOutput,
    an: Analysis,
    fixed_v: Mapping[str, float],
    experiments: Sequence,
    settings: dict[str, Any],
    timings: dict[str, float],
    n_z: int | None = None,
) -> FitResult:
    """A :class:`FitResult` from one solve's output and its analysis.

    Args:
        problem: the (single-shooting) problem whose optimum ``out`` is.
        out: the solve's output.
        an: its analysis (:func:`host_analysis`, or :func:`~identification.uncertainty.analyse`).
        fixed_v: the fixed parameters' values.
        experiments: the experiments fitted (for the fit quality of each channel).
        settings, timings: recorded as given (``settings["max_interval_ratio"]``, default
            :data:`MAX_INTERVAL_RATIO`, is the practical-identifiability limit).
        n_z: the number of unknowns for the degrees of freedom (default: the length of ``out.z``).

    Returns:
        The :class:`FitResult`.
    """
    spec = problem.spec
    z = np.asarray(out.z)
    an = Analysis(*(None if v is None else np.asarray(v) for v in an))
    bound = an.at_bound if an.at_bound is not None else np.zeros(spec.n_free, dtype=int)
    n_data = problem.n_data
    q = _t975(n_data - (z.shape[0] if n_z is None else int(n_z)))
    pv = {k: float(v) for k, v in spec.from_z(z[: spec.n_free]).items()}
    dpdz = np.asarray(spec.dp_dz(z[: spec.n_free]))
    se_z = an.se_z
    stderr = {k: float(dpdz[i] * se_z[i]) for i, k in enumerate(spec.free)}
    ci_arr = _intervals(spec, z, se_z, q, bound)
    ci = {k: (float(a), float(b)) for k, (a, b) in ci_arr.items()}
    ratio_max = float(settings.get("max_interval_ratio", MAX_INTERVAL_RATIO))
    verdict_a, ratio_a = _verdicts(spec, se_z, bound, ci_arr, ratio_max)
    verdict = {k: str(v) for k, v in verdict_a.items()}
    ratio = {k: float(v) for k, v in ratio_a.items()}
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
        if out.segment_x0s is not None:
            segs = np.asarray(out.segment_x0s[i])
            x0s[-1]["segments"] = segs
            x0s[-1]["segment_start_index"] = np.arange(segs.shape[0]) * segment_layout(lay.n_samples, segs.shape[0])[0]
            x0s[-1]["continuity_defect"] = np.asarray(out.defects[i])
    it = int(out.iterations)
    history = {k: np.asarray(v)[:it] for k, v in out.history.items()}
    if out.history_multiple is not None:
        itm = int(out.iterations_multiple)
        for k, v in out.history_multiple.items():
            history[f"multiple_shooting_{k}"] = np.asarray(v)[:itm]
    status = int(out.reason)
    notes = _notes(spec, verdict, ratio, ci, bound, ratio_max)
    notes += _implausible_initial_states(problem, experiments, out.x0s)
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
        identifiable=bool(an.identifiable) and all(v == IDENTIFIABLE for v in verdict.values()),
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
        identifiability=verdict,
        interval_ratio=ratio,
        at_bound=[k for k in spec.free if verdict[k] == AT_BOUND],
        structurally_identifiable=bool(an.identifiable),
        notes=notes,
    )


def package_batch(
    problem: Problem,
    out: SolveOutput,
    an: Analysis,
    fixed_v: Mapping[str, float],
    settings: dict[str, Any],
    timings: dict[str, float],
    n_z: int | None = None,
) -> BatchFitResult:
    """A :class:`BatchFitResult` from a batch's output (leading batch axis) and its analysis.

    Args:
        problem: the (single-shooting) problem of every element.
        out: the batched output, as NumPy arrays.
        an: its analysis (:func:`host_analysis` of the batch).
        fixed_v: the fixed parameters' values (shared by the batch).
        settings, timings: recorded as given (``settings["max_interval_ratio"]``: see :func:`package`).
        n_z: the number of unknowns for the degrees of freedom (default: the length of ``out.z``).

    Returns:
        The :class:`BatchFitResult`.
    """
    spec = problem.spec
    z = np.asarray(out.z)
    se_z = np.asarray(an.se_z)
    dpdz = np.asarray(spec.dp_dz(z[:, : spec.n_free]))
    q = _t975(problem.n_data - (z.shape[1] if n_z is None else int(n_z)))
    pv = {k: np.asarray(v) for k, v in spec.from_z(z[:, : spec.n_free]).items()}
    stderr = {k: dpdz[:, i] * se_z[:, i] for i, k in enumerate(spec.free)}
    bound = np.asarray(an.at_bound) if an.at_bound is not None else np.zeros(se_z.shape, dtype=int)
    ci_arr = _intervals(spec, z, se_z, q, bound)
    ci = {k: np.stack([lo, hi], axis=1) for k, (lo, hi) in ci_arr.items()}
    ratio_max = float(settings.get("max_interval_ratio", MAX_INTERVAL_RATIO))
    verdict, ratio = _verdicts(spec, se_z, bound, ci_arr, ratio_max)
    structural = np.asarray(an.identifiable, dtype=bool)
    every = np.all(np.stack([verdict[k] == IDENTIFIABLE for k in spec.free]), axis=0)
    return BatchFitResult(
        params=pv,
        stderr=stderr,
        ci95=ci,
        cost=np.asarray(out.cost),
        iterations=np.asarray(out.iterations),
        converged=np.asarray(out.converged).astype(bool),
        status=np.asarray(out.reason),
        identifiable=structural & every,
        free=spec.free,
        settings=settings,
        timings=timings,
        fixed=dict(fixed_v),
        identifiability=verdict,
        interval_ratio=ratio,
        at_bound={k: bound[:, i] for i, k in enumerate(spec.free)},
        structurally_identifiable=structural,
    )
