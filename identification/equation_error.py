"""Equation-error (inverse-dynamics) identification: fit parameters to the *forces* that measured
motions require, straight from the Lagrangian by autodiff.

Contract
--------
Given measured ``(q, q̇, q̈)`` (from :mod:`identification.derivatives`) and inputs ``u``, the
generalized force the inputs must supply is

    τ_req = M(q) q̈ − f(t, q, q̇; p, u = 0)
          = d/dt ∂L/∂q̇ − ∂L/∂q + ∂D/∂q̇ − Q_other(t, q, q̇)

(``system.mass_matrix_and_forcing`` evaluated with the inputs switched off, so ``Q_other`` holds every
non-input force: Coulomb friction, offsets, point forces that do not depend on ``u``). The
equation-error residual is ``r = M q̈ − f(u) = τ_req − Q_in(u)``, and for a system whose input map
``B = ∂f/∂u`` is invertible the *predicted inputs* are ``û = B⁺ τ_req`` (for joint torques, ``B = I``
and ``û = τ_req``: the model's prediction of the measured torque).

:func:`fit_equation_error` minimises ``Σ ‖w ⊙ r‖²`` over all samples of one or several records
(no simulation, so no initial states and no continuity):

* ``method="linear"`` — when ``r`` is affine in the free parameters (most rigid-body models written
  in physical parameters with fixed lengths: inertias, masses times lengths, viscous and Coulomb
  coefficients, input gains) one linear least-squares solve is the exact minimiser. Affinity is
  checked numerically (the residual at a second point must match the linearisation to 1e-8).
* ``method="lm"`` — Levenberg–Marquardt (:func:`identification.optimizers.levenberg_marquardt`,
  :func:`~identification.optimizers.minimize`, one jitted loop) on the same residual, with the
  positivity / bounds transforms of :func:`identification.parameters.make_spec`.
* ``method="auto"`` (default) — linear when affine and the solution respects ``positive``;
  otherwise LM warm-started from the (clipped) linear solution.

The result's :meth:`EquationErrorResult.guess` is the warm start for an output-error fit:
``identification.fit(system, experiments, guess=ee.guess(), fixed=ee.fixed)``.

Caveats (real data)
-------------------
* Standard errors assume white residuals; SG-filtered residuals are correlated over about a
  window, so the reported errors are optimistic by roughly √window.
* Noise in ``q̈`` multiplies the inertias: equation error is biased towards smaller inertias when the
  derivative filter is too short, and loses bandwidth when it is too long. Filter the inputs with the
  same zero-phase filter (``smooth_inputs=True`` in :func:`equation_error_data`).

Example
-------
>>> import numpy as np, jaxlag, identification as idf
>>> from identification.equation_error import equation_error_data, fit_equation_error
>>> sys = jaxlag.models.duffing()
>>> e = idf.synthetic_experiment(sys, sys.defaults, duration=20.0, rate=200.0)
>>> d = equation_error_data(sys, e, window=9, order=4)
>>> res = fit_equation_error(sys, d, guess={"d": 1.0, "k1": 2.0, "k3": 1.0}, fixed={"m": 1.0})
>>> res.method, round(res.params["k1"], 2)
('linear', 1.0)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxlag.system import LagrangianSystem

from .derivatives import savgol
from .experiment import Experiment
from .optimizers import REASONS, levenberg_marquardt, minimize
from .parameters import make_spec

__all__ = [
    "EquationErrorData",
    "EquationErrorResult",
    "equation_error_data",
    "required_forces",
    "equation_residuals",
    "predict_inputs",
    "fit_equation_error",
    "r2_score",
]


@dataclass(frozen=True, eq=False)
class EquationErrorData:
    """Samples for equation error: ``t (N,)``, ``q, qd, qdd (N, n)``, ``u (N, m)``.

    Usually made by :func:`equation_error_data` from an experiment; 1-D arrays are taken as one column.

    Args:
        t: sample times ``(N,)``.
        q, qd, qdd: positions, velocities and accelerations ``(N, n)``.
        u: inputs ``(N, m)`` (``(N, 0)`` for none).
        info: free-form extras; per-sample arrays here (such as ``u_raw``) are cut by :meth:`window`.

    Raises:
        ValueError: an array with another number of samples than ``t``, or NaN/inf.

    Example:
        >>> import numpy as np
        >>> from identification.equation_error import EquationErrorData
        >>> t = np.linspace(0.0, 1.0, 5)
        >>> d = EquationErrorData(t, np.sin(t), np.cos(t), -np.sin(t), np.zeros((5, 0)))
        >>> d.n_samples, d.q.shape, d.trim(1).n_samples
        (5, (5, 1), 3)
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    u: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        N = np.asarray(self.t).shape[0]
        for nm in ("q", "qd", "qdd", "u"):
            a = np.asarray(getattr(self, nm), dtype=float)
            if a.ndim == 1:
                a = a[:, None]
            if a.shape[0] != N:
                raise ValueError(f"{nm} has {a.shape[0]} samples but t has {N}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{nm} contains NaN or inf")
            object.__setattr__(self, nm, a)
        object.__setattr__(self, "t", np.asarray(self.t, dtype=float))

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    def trim(self, k: int) -> EquationErrorData:
        """Drop ``k`` samples at each end (where the derivative filter evaluates off centre)."""
        return self.window(k, self.n_samples - k)

    def window(self, start: int, stop: int) -> EquationErrorData:
        """Samples ``start:stop`` (per-sample arrays in ``info``, such as ``u_raw``, are cut too)."""
        s = slice(start, stop)
        info = {
            k: (v[s] if isinstance(v, np.ndarray) and v.shape[:1] == (self.n_samples,) else v)
            for k, v in self.info.items()
        }
        return EquationErrorData(self.t[s], self.q[s], self.qd[s], self.qdd[s], self.u[s], info)


def equation_error_data(
    system,
    data=None,
    *,
    t=None,
    q=None,
    u=None,
    qd=None,
    window: int = 21,
    order: int = 4,
    smooth_inputs: bool = True,
    velocity: str = "filter",
    trim: bool = True,
) -> EquationErrorData:
    """Positions → ``(q, q̇, q̈)`` by the Savitzky–Golay filter of :mod:`identification.derivatives`.

    Give an :class:`~identification.Experiment` (positions observed under the coordinate names,
    inputs under the input names) or arrays ``t (N,)``, ``q (N, n)``, ``u (N, m)``. ``velocity="filter"``
    differentiates the positions; ``velocity="measured"`` smooths the given ``qd`` (or the
    experiment's ``<coordinate>_dot`` observations) and differentiates it once for ``q̈``.
    ``smooth_inputs`` passes the inputs through the same zero-phase filter. ``trim`` drops the
    ``window // 2`` samples at each end.

    Args:
        system: the :class:`~jaxlag.LagrangianSystem`.
        data: an :class:`~identification.Experiment` with every coordinate observed; or ``None`` and the
            arrays ``t``, ``q``, ``u`` (and ``qd``).
        t, q, u, qd: the arrays, when ``data`` is not given (``u`` default: zeros).
        window, order: the Savitzky–Golay window (odd number of samples) and polynomial order.
        smooth_inputs: filter the inputs with the same zero-phase filter.
        velocity: ``"filter"`` or ``"measured"``, as above.
        trim: drop the ``window // 2`` samples at each end.

    Returns:
        The :class:`EquationErrorData` (``info`` records the filter and the raw inputs ``u_raw``).

    Raises:
        ValueError: a coordinate not observed, ``velocity="measured"`` without velocities, an unknown
            ``velocity``, or a window that does not fit (:func:`identification.derivatives.savgol`).
        TypeError: ``data`` is not an :class:`~identification.Experiment`.

    Example:
        >>> import numpy as np, jaxlag
        >>> from identification.equation_error import equation_error_data
        >>> pend = jaxlag.models.damped_pendulum()
        >>> t = np.linspace(0.0, 2.0, 201)
        >>> d = equation_error_data(pend, t=t, q=np.sin(t), window=11, order=4)
        >>> d.n_samples, bool(np.allclose(d.qdd[:, 0], -np.sin(d.t), atol=1e-5))
        (191, True)
    """
    n, m = system.n, system.n_inputs
    if data is not None:
        if not isinstance(data, Experiment):
            raise TypeError(f"data must be an identification.Experiment, got {type(data).__name__}")
        missing = [c for c in system.coordinates if c not in data.observations]
        if missing:
            raise ValueError(f"equation error needs every coordinate observed; missing {missing}")
        t = data.t
        q = np.stack([data.observations[c] for c in system.coordinates], axis=1)
        u = (
            np.stack([data.inputs.get(nm, np.zeros(data.n_samples)) for nm in system.inputs], axis=1)
            if m
            else np.zeros((data.n_samples, 0))
        )
        if velocity == "measured":
            qd = np.stack([data.observations[c + "_dot"] for c in system.coordinates], axis=1)
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float).reshape(t.shape[0], n)
    u = np.zeros((t.shape[0], m)) if u is None else np.asarray(u, dtype=float).reshape(t.shape[0], m)
    if velocity == "filter":
        qs, qds, qdds = savgol(t, q, window=window, order=order, derivs=(0, 1, 2))
    elif velocity == "measured":
        if qd is None:
            raise ValueError("velocity='measured' needs qd= (or <coordinate>_dot observations)")
        qd = np.asarray(qd, dtype=float).reshape(t.shape[0], n)
        (qs,) = savgol(t, q, window=window, order=order, derivs=(0,))
        qds, qdds = savgol(t, qd, window=window, order=order, derivs=(0, 1))
    else:
        raise ValueError(f"velocity must be 'filter' or 'measured', got {velocity!r}")
    us = savgol(t, u, window=window, order=order, derivs=(0,))[0] if (smooth_inputs and m) else u
    d = EquationErrorData(t, qs, qds, qdds, us, {"window": window, "order": order, "velocity": velocity, "u_raw": u})
    if trim:
        d = d.trim(window // 2)
    return d


# ---------------------------------------------------------------------- the autodiff inverse dynamics
def _per_sample(system):
    if getattr(system, "constraints", None) is not None:
        raise ValueError(
            f"{system.name} has holonomic constraints: its inverse dynamics M q̈ − f would need the unknown "
            "constraint forces Φ_qᵀλ, which equation error does not model; fit it by output error "
            "(identification.fit) instead"
        )

    def required(t, q, qd, qdd, params):
        M, f0 = system.mass_matrix_and_forcing(t, q, qd, params, jnp.zeros((system.n_inputs,), q.dtype))
        return M @ qdd - f0

    def residual(t, q, qd, qdd, u, params):
        M, f = system.mass_matrix_and_forcing(t, q, qd, params, u)
        return M @ qdd - f

    def input_map(t, q, qd, params):
        u0 = jnp.zeros((system.n_inputs,), q.dtype)
        return jax.jacfwd(lambda u_: system.forcing(t, q, qd, params, u_))(u0)

    return required, residual, input_map


def _arrays(data):
    return tuple(jnp.asarray(a) for a in (data.t, data.q, data.qd, data.qdd, data.u))


def _checked_arrays(system, params, data, caller: str):
    """The eager checks shared by the three public functions below, then the data as jnp arrays."""
    if not isinstance(system, LagrangianSystem):
        raise TypeError(f"{caller} needs a jaxlag.LagrangianSystem as system, got {type(system).__name__}")
    system.check_params(params, caller)
    if not isinstance(data, EquationErrorData):
        raise TypeError(
            f"{caller}: data must be an EquationErrorData (see equation_error_data), got {type(data).__name__}"
        )
    for nm, width, names in (
        ("q", system.n, system.coordinates),
        ("qd", system.n, system.coordinates),
        ("qdd", system.n, system.coordinates),
        ("u", system.n_inputs, system.inputs),
    ):
        got = getattr(data, nm).shape[1]
        if got != width:
            raise ValueError(
                f"{caller}: data.{nm} has {got} column(s) but system {system.name!r} has {width} "
                f"{names}: is this the data of another system?"
            )
    return _arrays(data)


def required_forces(system, params, data: EquationErrorData) -> np.ndarray:
    """The generalized force the measured motion requires, ``τ_req = M q̈ − f(u = 0)``, at every sample.

    Args:
        system: the :class:`jaxlag.LagrangianSystem`.
        params: every parameter of ``system`` by name (e.g. ``fit_equation_error(...).params``).
        data: the samples, from :func:`equation_error_data`.

    Returns:
        ``(N, n)`` NumPy array, one column per coordinate.

    Raises:
        ValueError: ``params`` lack a parameter of the system or hold a name that is not one (a
            :class:`jaxlag.system.ParameterError`, which names both), or the data have the wrong
            number of columns.
        TypeError: ``system`` or ``data`` has the wrong type.

    Example:
        >>> import numpy as np, jaxlag
        >>> sys = jaxlag.models.duffing()
        >>> d = EquationErrorData(np.zeros(1), [[0.5]], [[0.0]], [[2.0]], [[0.0]])
        >>> required_forces(sys, sys.defaults, d)        # m q̈ + k1 q + k3 q³ = 2 + 0.5 + 0.0625
        array([[2.5625]])
    """
    t, q, qd, qdd, _ = _checked_arrays(system, params, data, "required_forces")
    return np.asarray(_required_jit(system, t, q, qd, qdd, params))


def equation_residuals(system, params, data: EquationErrorData) -> np.ndarray:
    """The equation-error residual ``r = M q̈ − f(u)`` (required minus applied generalized force).

    Args:
        system: the :class:`jaxlag.LagrangianSystem`.
        params: every parameter of ``system`` by name.
        data: the samples, from :func:`equation_error_data` (``data.u`` are the applied inputs).

    Returns:
        ``(N, n)`` NumPy array, one column per coordinate (zero where the model explains the motion).

    Raises:
        ValueError: missing or unknown parameter names (a :class:`jaxlag.system.ParameterError`), or
            data with the wrong number of columns.
        TypeError: ``system`` or ``data`` has the wrong type.

    Example:
        >>> import numpy as np, jaxlag
        >>> sys = jaxlag.models.duffing()
        >>> d = EquationErrorData(np.zeros(1), [[0.5]], [[0.0]], [[2.0]], [[2.5625]])
        >>> equation_residuals(sys, sys.defaults, d)
        array([[0.]])
    """
    return np.asarray(_residual_jit(system, *_checked_arrays(system, params, data, "equation_residuals"), params))


def predict_inputs(system, params, data: EquationErrorData) -> np.ndarray:
    """The inputs the model says produced the measured motion, ``û = B⁺ τ_req`` with ``B = ∂f/∂u``.

    Exact for affine input maps (for joint torques ``B = I`` and ``û = τ_req``); a least-squares
    solution per sample otherwise.

    Args:
        system: the :class:`jaxlag.LagrangianSystem`.
        params: every parameter of ``system`` by name.
        data: the samples, from :func:`equation_error_data`.

    Returns:
        ``(N, m)`` NumPy array, one column per input channel.

    Raises:
        ValueError: missing or unknown parameter names (a :class:`jaxlag.system.ParameterError`), or
            data with the wrong number of columns.
        TypeError: ``system`` or ``data`` has the wrong type.

    Example:
        >>> import numpy as np, jaxlag
        >>> sys = jaxlag.models.duffing()
        >>> d = EquationErrorData(np.zeros(1), [[0.5]], [[0.0]], [[2.0]], [[0.0]])
        >>> predict_inputs(sys, sys.defaults, d)
        array([[2.5625]])
    """
    t, q, qd, qdd, _ = _checked_arrays(system, params, data, "predict_inputs")
    return np.asarray(_predict_jit(system, t, q, qd, qdd, params))


def _required_jit_impl(system, t, q, qd, qdd, params):
    req, _, _ = _per_sample(system)
    return jax.vmap(req, in_axes=(0, 0, 0, 0, None))(t, q, qd, qdd, params)


def _residual_jit_impl(system, t, q, qd, qdd, u, params):
    _, res, _ = _per_sample(system)
    return jax.vmap(res, in_axes=(0, 0, 0, 0, 0, None))(t, q, qd, qdd, u, params)


def _standard_errors(J, sigma2: float, rtol: float = 1e-10) -> np.ndarray:
    """Gauss–Newton standard errors ``sqrt(diag(σ² (JᵀJ)⁻¹))`` from the SVD of ``J`` (never a
    pseudo-inverse of the normal matrix): a parameter that takes part in a direction with
    ``σ_i / σ_max ≤ rtol`` is not determined by the data and gets ``inf``; a non-finite ``J`` gives NaN."""
    if not np.all(np.isfinite(J)):
        return np.full(J.shape[1], np.nan)
    _, S, Vt = np.linalg.svd(J, full_matrices=False)
    good = S > rtol * max(S[0], 1e-300)
    var = sigma2 * np.sum((Vt.T[:, good] / S[good]) ** 2, axis=1)
    undetermined = np.any(np.abs(Vt.T[:, ~good]) > 1e-6, axis=1)
    return np.where(undetermined, np.inf, np.sqrt(var))


def _predict_jit_impl(system, t, q, qd, qdd, params):
    req, _, bmap = _per_sample(system)
    R = jax.vmap(req, in_axes=(0, 0, 0, 0, None))(t, q, qd, qdd, params)
    B = jax.vmap(bmap, in_axes=(0, 0, 0, None))(t, q, qd, params)  # (N, n, m)
    return jax.vmap(lambda B_, r_: jnp.linalg.lstsq(B_, r_)[0])(B, R)  # least squares: û = argmin ‖B û − τ‖


_required_jit = jax.jit(_required_jit_impl, static_argnums=0)
_residual_jit = jax.jit(_residual_jit_impl, static_argnums=0)
_predict_jit = jax.jit(_predict_jit_impl, static_argnums=0)


def r2_score(measured, predicted) -> np.ndarray:
    """Coefficient of determination per column: ``1 − Σ(y − ŷ)² / Σ(y − ȳ)²``.

    Args:
        measured: ``(N,)`` or ``(N, k)`` measured values.
        predicted: the predictions, same shape.

    Returns:
        ``(k,)`` array of R² values (1: perfect; 0: no better than the mean).

    Raises:
        ValueError: (from NumPy) shapes that do not broadcast.

    Example:
        >>> import numpy as np
        >>> from identification.equation_error import r2_score
        >>> r2_score(np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.0, 4.0])).round(6).tolist()
        [0.5]
    """
    y = np.asarray(measured, dtype=float)
    yh = np.asarray(predicted, dtype=float)
    if y.ndim == 1:
        y, yh = y[:, None], yh[:, None]
    ss_res = np.sum((y - yh) ** 2, axis=0)
    ss_tot = np.sum((y - y.mean(axis=0)) ** 2, axis=0)
    return 1.0 - ss_res / np.maximum(ss_tot, 1e-300)


# ---------------------------------------------------------------------- fitting
@dataclass
class EquationErrorResult:
    """Outcome of :func:`fit_equation_error`; dicts keyed by parameter name.

    Attributes:
        params: every parameter value, the estimates and the fixed ones.
        free: the names of the estimated parameters.
        fixed: the fixed values.
        stderr: standard errors of the estimates (white-residual assumption; see the module's caveats).
        method: ``"linear"`` or ``"lm"``: the method that produced the estimate.
        affine: whether the residual was found affine in the free parameters.
        cost: ``½ Σ ‖w ⊙ r‖²`` at the estimate.
        rms: RMS of the residual per coordinate (in generalized-force units).
        iterations: LM evaluations (1 for the linear solve).
        converged: whether the fit converged.
        reason: the stop reason's text.
        n_samples: samples used, over all records.
        weights: the per-coordinate weights ``w``.

    Example:
        >>> import jaxlag, identification as idf
        >>> from identification.equation_error import equation_error_data, fit_equation_error
        >>> duff = jaxlag.models.duffing()
        >>> e = idf.synthetic_experiment(duff, duff.defaults, duration=20.0, rate=200.0)
        >>> d = equation_error_data(duff, e, window=9, order=4)
        >>> res = fit_equation_error(duff, d, guess={"d": 1.0, "k1": 2.0, "k3": 1.0}, fixed={"m": 1.0})
        >>> sorted(res.guess()), res.converged
        (['d', 'k1', 'k3'], True)
    """

    params: dict[str, float]
    free: tuple[str, ...]
    fixed: dict[str, float]
    stderr: dict[str, float]
    method: str
    affine: bool
    cost: float
    rms: dict[str, float]
    iterations: int
    converged: bool
    reason: str
    n_samples: int
    weights: np.ndarray

    def guess(self) -> dict[str, float]:
        """The free parameters' estimates: a warm start for ``identification.fit(..., guess=)``."""
        return {k: self.params[k] for k in self.free}

    def summary(self, reference: Mapping[str, float] | None = None, ref_label: str = "reference") -> str:
        head = f"{'param':>8} {'estimate':>12} {'stderr':>10}" + (f" {ref_label:>12}" if reference else "")
        lines = [head, "-" * len(head)]
        for k in self.free:
            ref = f" {reference[k]:12.5g}" if reference and k in reference else ""
            lines.append(f"{k:>8} {self.params[k]:12.5g} {self.stderr[k]:10.2g}{ref}")
        lines.append(
            f"equation error ({self.method}, {self.n_samples} samples): cost {self.cost:.4g}; "
            + ", ".join(f"RMS {k} {v:.3g}" for k, v in self.rms.items())
        )
        return "\n".join(lines)


def _as_list(data) -> list[EquationErrorData]:
    if isinstance(data, EquationErrorData):
        return [data]
    if isinstance(data, Sequence) and data and all(isinstance(d, EquationErrorData) for d in data):
        return list(data)
    raise TypeError("data must be an EquationErrorData or a non-empty list of them (see equation_error_data)")


def _concat(ds):
    cat = lambda nm: jnp.asarray(np.concatenate([getattr(d, nm) for d in ds], axis=0))
    return cat("t"), cat("q"), cat("qd"), cat("qdd"), cat("u")


def fit_equation_error(
    system,
    data,
    *,
    guess: Mapping[str, float] | None = None,
    fixed: Mapping[str, float] | None = None,
    weights=None,
    method: str = "auto",
    positive="auto",
    bounds=None,
    max_iter: int = 100,
) -> EquationErrorResult:
    """Least-squares fit of the equation-error residual (see the module docstring).

    ``weights`` — per-coordinate scalars ``(n,)`` (e.g. 1/noise of each joint's torque); default 1.
    ``guess``/``fixed`` as in :func:`identification.fit` (default guess: the model's defaults).

    Args:
        system: the :class:`~jaxlag.LagrangianSystem`.
        data: an :class:`EquationErrorData`, or a non-empty list of them (records sharing the parameters).
        guess, fixed: starting values of the free parameters and the fixed values.
        weights: per-coordinate weights ``(n,)``, as above.
        method: ``"auto"`` (default), ``"linear"`` or ``"lm"`` (see the module docstring).
        positive, bounds: as for :func:`identification.fit`.
        max_iter: the LM evaluation limit.

    Returns:
        An :class:`EquationErrorResult`; its :meth:`~EquationErrorResult.guess` warm-starts
        :func:`identification.fit`.

    Raises:
        ValueError: an unknown ``method``, unknown parameter names, or ``method="linear"`` for a residual
            that is not affine in the free parameters.
        TypeError: ``data`` is not an :class:`EquationErrorData` or a list of them.

    Example:
        >>> import jaxlag, identification as idf
        >>> from identification.equation_error import equation_error_data, fit_equation_error
        >>> duff = jaxlag.models.duffing()
        >>> e = idf.synthetic_experiment(duff, duff.defaults, duration=20.0, rate=200.0)
        >>> d = equation_error_data(duff, e, window=9, order=4)
        >>> res = fit_equation_error(duff, d, guess={"d": 1.0, "k1": 2.0, "k3": 1.0}, fixed={"m": 1.0})
        >>> res.method, round(res.params["k3"], 2)
        ('linear', 0.5)
    """
    if method not in ("auto", "linear", "lm"):
        raise ValueError(f"method must be 'auto', 'linear' or 'lm', got {method!r}")
    ds = _as_list(data)
    fixed = dict(fixed or {})
    if guess is None:
        guess = {k: v for k, v in system.defaults.items() if k not in fixed}
    spec, guess_v, fixed_v = make_spec(system, guess, fixed, positive, bounds)
    w = np.ones(system.n) if weights is None else np.broadcast_to(np.asarray(weights, dtype=float), (system.n,))
    w = np.array(w, dtype=float)
    arrays = _concat(ds)
    N = int(arrays[0].shape[0])
    free = spec.free
    wj = jnp.asarray(w)
    fixed_j = {k: jnp.asarray(v) for k, v in fixed_v.items()}
    positive_names = [k for k, tr in zip(free, spec.transforms, strict=True) if getattr(tr, "name", tr) == "log"]

    def r_phys(pvec):
        params = {**fixed_j, **{k: pvec[i] for i, k in enumerate(free)}}
        R = _residual_jit_impl(system, *arrays, params)
        return (R * wj[None, :]).ravel()

    def r_and_jac(pvec):
        # the residual and its Jacobian from one forward-mode pass (jacfwd's primal is the residual): one
        # program, compiled once per call, for the start, the affinity check and the solution (three
        # separate programs before: the un-scalarized inverse dynamics of a 6-DOF arm traced and compiled
        # for each)
        J, r = jax.jacfwd(lambda p_: (lambda r_: (r_, r_))(r_phys(p_)), has_aux=True)(pvec)
        return r, J

    rj = jax.jit(r_and_jac)
    p0 = jnp.asarray([guess_v[k] for k in free])
    r0, J = rj(p0)
    # affinity check at a second point
    p1 = p0 * 1.37 + 0.11 * jnp.where(p0 == 0, 1.0, jnp.abs(p0))
    r1, _ = rj(p1)
    lin = r0 + J @ (p1 - p0)
    affine = bool(np.linalg.norm(np.asarray(r1 - lin)) <= 1e-8 * max(float(np.linalg.norm(np.asarray(r1))), 1e-300))
    if method == "linear" and not affine:
        raise ValueError(
            f"{system.name}: the equation-error residual is not affine in the free parameters "
            f"{list(free)}; use method='lm'"
        )
    result_p = None
    how, iters, converged, reason = "linear", 1, True, "exact linear least squares"
    if affine and method in ("auto", "linear"):
        Jn, r0n = np.asarray(J), np.asarray(r0)
        colscale = np.maximum(np.linalg.norm(Jn, axis=0), 1e-300)
        dp = np.linalg.lstsq(Jn / colscale, -r0n, rcond=None)[0] / colscale
        result_p = np.asarray(p0) + dp
        bad = [k for i, k in enumerate(free) if k in positive_names and result_p[i] <= 0]
        if bad and method == "auto":
            guess_v = {
                k: (float(result_p[i]) if result_p[i] > 0 else max(1e-3 * abs(guess_v[k]), 1e-12))
                for i, k in enumerate(free)
            }
            result_p = None
            reason = f"linear solution had non-positive {bad}; refined by LM on a log scale"
    if result_p is None:
        how = "lm"
        z0 = jnp.asarray(spec.to_z(guess_v))

        def fun(z):
            pv = spec.from_z(z)
            return r_phys(jnp.stack([pv[k] for k in free]))

        run = jax.jit(lambda z: minimize(levenberg_marquardt(), fun, z, max_iter=max_iter))
        out = run(z0)
        pv = spec.from_z(out.z)
        result_p = np.asarray([float(pv[k]) for k in free])
        iters, converged = int(out.iterations), bool(out.converged)
        reason = (reason + "; " if reason.startswith("linear solution") else "") + REASONS[int(out.reason)]
    r, Jp = (np.asarray(a) for a in rj(jnp.asarray(result_p)))
    cost = 0.5 * float(r @ r)
    dof = max(r.size - len(free), 1)
    sigma2 = 2 * cost / dof
    se = _standard_errors(Jp, sigma2)
    R = r.reshape(N, system.n) / w[None, :]
    params = {**fixed_v, **{k: float(result_p[i]) for i, k in enumerate(free)}}
    return EquationErrorResult(
        params=params,
        free=free,
        fixed=fixed_v,
        stderr={k: float(se[i]) for i, k in enumerate(free)},
        method=how,
        affine=affine,
        cost=cost,
        rms={c: float(np.sqrt(np.mean(R[:, j] ** 2))) for j, c in enumerate(system.coordinates)},
        iterations=iters,
        converged=converged,
        reason=reason,
        n_samples=N,
        weights=w,
    )
