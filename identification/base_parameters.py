"""Base parameters: the combinations of inertial and friction parameters that force data identify.

Contract
--------
When the free parameters ``π`` enter the dynamics linearly (the *standard* inertial parameters of each
body: mass ``m``, first moments ``m·c``, inertia about the joint frame; viscous and Coulomb friction
coefficients, torque offsets, rotor inertias, input gains), the equation-error residual of
:mod:`identification.equation_error` is affine in them:

    r(q, q̇, q̈, u; π) = M q̈ − f(u) = Y(q, q̇, q̈, u) π + r₀(q, q̇, q̈, u).

The regressor ``Y = ∂r/∂π`` is exact by autodiff (``jax.jacfwd`` over the parameter vector, ``vmap``
over the samples, one compiled program per system and free set, evaluated in chunks of 256 samples);
``r₀`` holds what the fixed parameters and the inputs contribute (for joint torques with every inertial
parameter free, ``r₀ = −u`` and ``Y π`` is the torque the motion requires). Linearity is checked
numerically: the Jacobian at the reference values and at two other parameter points must agree column
by column (to 1e-9 of the column); otherwise a ``ValueError`` names the parameters whose columns change,
the products found by the second derivative (e.g. ``m2·r2``), and a set whose fixing removes them.

Some columns of ``Y`` are combinations of others at *every* state: for a planar double pendulum the
mass ``m2`` of the second link acts exactly like ``l1²`` of link 1's inertia plus ``l1`` of its first
moment. Only the *base parameters* ``β = π_B + K π_D`` are identifiable, ``π_B`` the independent columns
and ``π_D`` the dependent ones, ``Y_D = Y_B K``, so ``Y π = Y_B β``. :func:`base_parameters` finds them
over exciting samples (random states by default, or measured data):

1. the stacked regressor ``Y`` (``N·n`` rows, sample-major) with every column scaled to unit norm (a
   column below 1e-13 of the largest norm is a parameter that does not act: dependent, coefficient 0);
2. the independent columns, by ``order``: ``"given"`` (default) keeps a column when the part of it
   orthogonal to all columns before it (``|R_jj|`` of the unpivoted Householder QR of the scaled columns,
   as FIGAROH's ``get_baseIndex``) exceeds ``rtol``, so an earlier parameter is kept and a later one that
   is a combination of earlier ones is regrouped into them (with bodies listed from the base outwards,
   the textbook regrouping: ``I1 + m2·l1²``); ``"pivoted"`` uses ``scipy.linalg.qr(pivoting=True)``
   (rank: ``|R_ii| > rtol·|R_00|``), the numerically best-conditioned choice; a sequence of names gives a
   priority order (those first, the rest in the system's order);
3. the rank is cross-checked against the SVD of the scaled regressor (singular values above
   ``rtol·σ_max``): when the two disagree the rank is ambiguous at this ``rtol`` and a ``ValueError``
   shows the singular values around the cut;
4. ``K = R11⁻¹ R12`` by least squares on the scaled columns; an entry whose scaled size is at most
   ``rtol`` is set to exactly 0 (it contributes less to its column than the rank tolerance), every other
   entry is kept at full precision: ``K``, ``P`` and every value returned are unrounded.

Names
-----
Each base parameter is named ``"<independent> + c1*<dependent1> - c2*<dependent2> ..."`` in the system's
parameter names, the dependent ones in the system's order, each coefficient printed with ``digits`` (6)
significant digits, ``1*`` omitted: e.g. ``"I1 + 0.04*m2"``. The rounding is for reading only; use
:attr:`BaseParameters.P` (``β = P π``) or :meth:`BaseParameters.values` for numbers.

Fitting
-------
:meth:`BaseParameters.fit` (or :func:`fit_base_parameters`) solves the equation-error least squares for
``β`` on :func:`identification.equation_error.equation_error_data` records (the differentiation is
theirs), with optional per-coordinate weights ``w`` (rows of coordinate ``j`` scaled by ``w_j``):
``β̂ = argmin ‖W (Y_B β + r₀)‖²`` by QR of the column-scaled ``W Y_B``, covariance ``σ² (Y_BᵀW²Y_B)⁻¹`` with
``σ² = ‖W r‖² / (N·n − n_b)``, 95 % intervals with Student's t quantile, and R² per coordinate of the
predicted against the measured generalized force. ``weights="auto"`` estimates the noise of each
coordinate from an unweighted fit (``σ_j² = ‖r_j‖² / (N − n_b/n)``) and refits with ``w_j = 1/σ_j`` (an error
when a coordinate's residual RMS is below 1e-10 of its measured force: noise-free data).
The caveats of :mod:`identification.equation_error` apply (filtered residuals are correlated, so on real
data the standard errors are optimistic).

Example
-------
>>> import jax.numpy as jnp, jaxlag, identification as idf
>>> def T(q, qd, p):  # planar double pendulum, standard parameters (first moments, inertia about the joint)
...     w1, w12 = qd[0], qd[0] + qd[1]
...     return (0.5 * p["I1"] * w1**2 + 0.5 * p["m2"] * p["l1"] ** 2 * w1**2 + 0.5 * p["I2"] * w12**2
...             + p["l1"] * w1 * w12 * (p["mx2"] * jnp.cos(q[1]) - p["my2"] * jnp.sin(q[1])))
>>> def V(q, p):
...     s1, s12, c1, c12 = jnp.sin(q[0]), jnp.sin(q[0] + q[1]), jnp.cos(q[0]), jnp.cos(q[0] + q[1])
...     return p["g"] * (p["mx1"] * s1 + p["my1"] * c1 + p["m2"] * p["l1"] * s1 + p["mx2"] * s12 + p["my2"] * c12)
>>> dp = jaxlag.LagrangianSystem(kinetic=T, potential=V, coordinates=("q1", "q2"), parameters=dict(
...     mx1=0.1, my1=0.0, I1=0.05, m2=0.6, mx2=0.2, my2=0.01, I2=0.04, l1=0.3, g=9.81))
>>> base = idf.base_parameters(dp, fixed={"l1": 0.3, "g": 9.81})
>>> base.names
('mx1 + 0.3*m2', 'my1', 'I1 + 0.09*m2', 'mx2', 'my2', 'I2')
>>> round(base.values(dp.defaults)["I1 + 0.09*m2"], 12)
0.104
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from jaxlag.system import LagrangianSystem

from .equation_error import EquationErrorData, r2_score

__all__ = ["BaseParameters", "BaseParameterFit", "base_parameters", "fit_base_parameters"]

#: samples per evaluation of the compiled regressor program (the last chunk is padded)
CHUNK = 256
#: a column whose norm is at most this fraction of the largest column's is a parameter that does not act
ZERO_COLUMN = 1e-13
#: relative tolerance of the linearity check (Jacobian columns at three parameter points)
LINEARITY_RTOL = 1e-9


# ---------------------------------------------------------------------- the compiled regressor
def _chunk_impl(system, free, t, q, qd, qdd, u, pfree, fixed):
    """Per sample: ``(J, r)`` with ``r = M q̈ − f(u)`` (n,) and ``J = ∂r/∂π`` (n, p) at ``π = pfree``."""

    def value(pv, t_, q_, qd_, qdd_, u_):
        params = dict(fixed)
        params.update({k: pv[i] for i, k in enumerate(free)})
        M, f = system.mass_matrix_and_forcing(t_, q_, qd_, params, u_)
        out = M @ qdd_ - f
        return out, out

    def per_sample(t_, q_, qd_, qdd_, u_):
        return jax.jacfwd(lambda pv: value(pv, t_, q_, qd_, qdd_, u_), has_aux=True)(pfree)

    return jax.vmap(per_sample)(t, q, qd, qdd, u)


def _hessian_impl(system, free, t, q, qd, qdd, u, pfree, fixed):
    """``∂²r/∂π²`` per sample (N, n, p, p): only to name the products when the residual is not linear."""

    def res(pv, t_, q_, qd_, qdd_, u_):
        params = dict(fixed)
        params.update({k: pv[i] for i, k in enumerate(free)})
        M, f = system.mass_matrix_and_forcing(t_, q_, qd_, params, u_)
        return M @ qdd_ - f

    def per_sample(t_, q_, qd_, qdd_, u_):
        return jax.jacfwd(jax.jacfwd(lambda pv: res(pv, t_, q_, qd_, qdd_, u_)))(pfree)

    return jax.vmap(per_sample)(t, q, qd, qdd, u)


_chunk = jax.jit(_chunk_impl, static_argnums=(0, 1))
_hessian = jax.jit(_hessian_impl, static_argnums=(0, 1))


def _evaluate(system, free, arrays, pfree, fixed, inputs: bool = True):
    """The regressor and value of ``r = M q̈ − f(u)`` at every sample, ``(Y (N, n, p), r (N, n))`` in NumPy, at
    the parameters ``pfree``; ``inputs=False`` switches the inputs off (``r`` is then ``τ_req = M q̈ − f(0)``).

    Always in chunks of :data:`CHUNK` samples (the last one padded), so one program per system and free set
    serves every data size."""
    N = arrays[0].shape[0]
    c = CHUNK
    fixed_j = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in fixed.items()}
    pf = jnp.asarray(np.asarray(pfree, dtype=float))
    arrays = tuple(arrays[:4]) + (arrays[4] if inputs else np.zeros_like(arrays[4]),)
    Js, vs = [], []
    for s in range(0, N, c):
        k = min(c, N - s)
        part = [a[s : s + k] for a in arrays]
        if k < c:
            part = [np.concatenate([a, np.repeat(a[-1:], c - k, axis=0)], axis=0) for a in part]
        J, v = _chunk(system, free, *(jnp.asarray(a) for a in part), pf, fixed_j)
        Js.append(np.asarray(J)[:k])
        vs.append(np.asarray(v)[:k])
    return np.concatenate(Js, axis=0), np.concatenate(vs, axis=0)


# ---------------------------------------------------------------------- inputs and checks
def _data_list(data, caller):
    if isinstance(data, EquationErrorData):
        return [data]
    if isinstance(data, Sequence) and not isinstance(data, str) and data:
        if all(isinstance(d, EquationErrorData) for d in data):
            return list(data)
    raise TypeError(
        f"{caller}: data must be an EquationErrorData or a non-empty list of them "
        f"(identification.equation_error.equation_error_data), got {type(data).__name__}"
    )


def _arrays(system, ds, caller):
    for d in ds:
        for nm, width, names in (
            ("q", system.n, system.coordinates),
            ("qd", system.n, system.coordinates),
            ("qdd", system.n, system.coordinates),
            ("u", system.n_inputs, system.inputs),
        ):
            got = getattr(d, nm).shape[1]
            if got != width:
                raise ValueError(
                    f"{caller}: data.{nm} has {got} column(s) but system {system.name!r} has {width} "
                    f"{names}: is this the data of another system?"
                )
    return tuple(np.concatenate([getattr(d, nm) for d in ds], axis=0) for nm in ("t", "q", "qd", "qdd", "u"))


def _random_states(system, n_samples: int, seed: int):
    """Exciting random states: ``q ~ U(−π, π)``, ``q̇ ~ U(−3, 3)``, ``q̈ ~ U(−10, 10)``, ``u ~ N(0, 1)``, ``t = 0``."""
    rng = np.random.default_rng(seed)
    n, m = system.n, system.n_inputs
    return (
        np.zeros(n_samples),
        rng.uniform(-np.pi, np.pi, (n_samples, n)),
        rng.uniform(-3.0, 3.0, (n_samples, n)),
        rng.uniform(-10.0, 10.0, (n_samples, n)),
        rng.standard_normal((n_samples, m)),
    )


def _split(system, free, fixed, caller):
    if not isinstance(system, LagrangianSystem):
        raise TypeError(f"{caller} needs a jaxlag.LagrangianSystem, got {type(system).__name__}")
    if getattr(system, "constraints", None) is not None:
        raise ValueError(
            f"{caller}: {system.name} has holonomic constraints, whose forces Φ_qᵀλ enter M q̈ − f; base "
            "parameters need an unconstrained (reduced-coordinate or tree) model"
        )
    names = system.parameter_names
    fixed = {} if fixed is None else dict(fixed)
    unknown = [k for k in fixed if k not in names]
    if free is None:
        free = tuple(k for k in names if k not in fixed)
    else:
        if isinstance(free, str):
            raise TypeError(f"{caller}: free must be a sequence of parameter names, got the string {free!r}")
        free = tuple(free)
        unknown += [k for k in free if k not in names]
        dup = sorted({k for k in free if free.count(k) > 1})
        if dup:
            raise ValueError(f"{caller}: free names {dup} more than once")
    if unknown:
        raise ValueError(f"{caller}: {sorted(set(unknown))} are not parameters of {system.name}; it has {list(names)}")
    both = [k for k in free if k in fixed]
    if both:
        raise ValueError(f"{caller}: {both} are both free and fixed; give each parameter once")
    if not free:
        raise ValueError(f"{caller}: no free parameters (every parameter of {system.name} is fixed)")
    defaults = system.defaults
    rest = [k for k in names if k not in free and k not in fixed]
    missing = [k for k in rest if k not in defaults]
    if missing:
        raise ValueError(
            f"{caller}: {missing} are neither free nor fixed and {system.name} declares no default for them; "
            "give their values with fixed={...}"
        )
    fixed_all = {k: float(fixed[k]) if k in fixed else defaults[k] for k in names if k not in free}
    bad = [k for k, v in fixed_all.items() if not np.isfinite(v)]
    if bad:
        raise ValueError(f"{caller}: fixed values of {bad} are not finite")
    reference = np.array([defaults.get(k, 1.0) for k in free], dtype=float)
    reference = np.where(np.isfinite(reference), reference, 1.0)
    return free, fixed_all, reference


def _format_name(lead: str, terms, digits: int) -> str:
    out = lead
    for c, nm in terms:
        s = f"{abs(c):.{digits}g}"
        out += (" - " if c < 0 else " + ") + (nm if s == "1" else f"{s}*{nm}")
    return out


def _cover(pairs, free):
    """A small set of parameters that meets every product (greedy vertex cover; squares force their name)."""
    chosen = {i for i, j in pairs if i == j}
    left = [(i, j) for i, j in pairs if i not in chosen and j not in chosen]
    while left:
        count: dict[int, int] = {}
        for i, j in left:
            count[i] = count.get(i, 0) + 1
            count[j] = count.get(j, 0) + 1
        best = max(count, key=lambda k: (count[k], -k))
        chosen.add(best)
        left = [(i, j) for i, j in left if best not in (i, j)]
    return [free[k] for k in sorted(chosen)]


def _check_linear(system, free, arrays, reference, fixed, seed):
    """Raise when the Jacobian columns change with the parameters (the residual is not linear in them)."""
    k = min(arrays[0].shape[0], CHUNK)
    probe = tuple(a[:k] for a in arrays)
    rng = np.random.default_rng(seed + 1)
    scale = np.where(reference != 0, np.abs(reference), max(float(np.max(np.abs(reference))), 1.0))
    Y0 = _evaluate(system, free, probe, reference, fixed)[0]
    if not np.all(np.isfinite(Y0)):
        bad = [free[i] for i in range(len(free)) if not np.all(np.isfinite(Y0[..., i]))]
        raise ValueError(
            f"base_parameters: the regressor of {system.name} is not finite in the columns of {bad} at the "
            "reference values (the defaults); check the model and the fixed values"
        )
    mag = np.max(np.abs(Y0), axis=(0, 1))
    changed = np.zeros(len(free), dtype=bool)
    for _ in range(2):
        alt = reference * (1.0 + 0.4 * rng.uniform(-1, 1, len(free))) + 0.3 * scale * rng.uniform(-1, 1, len(free))
        Y1 = _evaluate(system, free, probe, alt, fixed)[0]
        m1 = np.maximum(mag, np.max(np.abs(np.where(np.isfinite(Y1), Y1, 0.0)), axis=(0, 1)))
        diff = np.max(np.abs(Y1 - Y0), axis=(0, 1))
        changed |= ~(diff <= LINEARITY_RTOL * m1 + 1e-14 * max(float(np.max(m1)), 1e-300))
    if not changed.any():
        return
    bad = [free[i] for i in np.flatnonzero(changed)]
    h = np.asarray(_hessian(system, free, *(jnp.asarray(a[:4]) for a in probe), jnp.asarray(reference), fixed))
    hmax = np.max(np.abs(h), axis=(0, 1))
    pairs = [
        (i, j)
        for i in range(len(free))
        for j in range(i, len(free))
        if hmax[i, j] > 1e-10 * max(float(np.max(hmax)), 1e-300)
    ]
    shown = ", ".join(free[i] + "²" if i == j else f"{free[i]}·{free[j]}" for i, j in pairs[:12])
    shown += ", …" if len(pairs) > 12 else ""
    fix = _cover(pairs, free) if pairs else bad
    raise ValueError(
        f"base_parameters: the inverse dynamics of {system.name} is not linear in {bad} (their regressor "
        f"columns change with the parameters; second derivatives in {shown or 'none found at the probe'}). "
        "Base parameters need the forces linear in the free parameters (standard inertial parameters m, m·c "
        "and the inertia about the joint frame; friction coefficients, offsets): fix some parameters with "
        f"fixed={{...}} (fixing {fix} removes every product found) or write the model in standard parameters "
        "(jaxlag.bodies: parametrization='standard')"
    )


# ---------------------------------------------------------------------- the result objects
@dataclass(eq=False)
class BaseParameters:
    """The identifiable combinations of a system's free parameters (from :func:`base_parameters`).

    ``β = P π`` over the free parameters ``π`` (in the order of ``free``); equivalently
    ``β = π_B + K π_D`` with ``π_B`` the ``independent`` and ``π_D`` the ``dependent`` parameters.

    Attributes:
        system: the :class:`jaxlag.LagrangianSystem`.
        free: the free parameters ``π``, in the system's order (or the given one).
        fixed: the values of every other parameter, used in every evaluation.
        names: the base parameters' names (format in the module docstring), one per independent parameter.
        independent: the independent parameters ``π_B`` (each base parameter's leading name), in ``free`` order.
        dependent: the dependent parameters ``π_D`` (regrouped into the independent ones, or not acting).
        K: ``(n_b, n_d)`` array, ``β = π_B + K π_D`` (unrounded; see the module docstring).
        P: ``(n_b, p)`` array, ``β = P π`` with the columns in the order of ``free``.
        null_space: ``(p, n_d)`` array whose columns span the parameter changes the data cannot see
            (``Y · null_space = 0``): column ``j`` is ``e_{d_j} − Σ_i K_ij e_{b_i}``.
        unidentifiable: the same directions as ``{name: component}`` dicts (``{"m1": 1.0}`` for a parameter
            that does not act; ``{"m2": 1.0, "I1": -0.09, "mx1": -0.3}`` for a regrouped one).
        rank: the number of base parameters ``n_b``.
        singular_values: singular values, descending, of the column-scaled regressor (acting columns only).
        rtol: the rank tolerance used.
        order: the column order rule used (``"given"``, ``"pivoted"`` or the priority names).
        regressor: ``(N·n, n_b)`` regressor ``Y_B`` of the base parameters on the samples used (rows
            sample-major: sample 0's coordinates, then sample 1's, ...).
        n_samples: the number of samples used.
        dependency_residual: the largest ``‖Y_D − Y_B K‖`` over the dependent columns, in units of the
            column norms (rounding level when the regrouping is exact).
        reference: the free parameters' values at which the regressor was evaluated (the defaults).

    Example:
        >>> import jaxlag, identification as idf
        >>> pend = jaxlag.models.damped_pendulum()          # m l² θ̈ + b θ̇ + m g l sin θ: only m l², m l, b act
        >>> base = idf.base_parameters(pend, free=("m", "b"), fixed={"l": 1.0, "g": 9.81})
        >>> base.names, base.rank
        (('m', 'b'), 2)
    """

    system: LagrangianSystem
    free: tuple[str, ...]
    fixed: dict[str, float]
    names: tuple[str, ...]
    independent: tuple[str, ...]
    dependent: tuple[str, ...]
    K: np.ndarray
    P: np.ndarray
    null_space: np.ndarray
    unidentifiable: list[dict[str, float]]
    rank: int
    singular_values: np.ndarray
    rtol: float
    order: Any
    regressor: np.ndarray
    n_samples: int
    dependency_residual: float
    reference: dict[str, float] = field(default_factory=dict)

    def values(self, params: Mapping[str, float]) -> dict[str, float]:
        """The base parameters ``β = P π`` of a parameter set (e.g. the defaults or published values).

        Args:
            params: values of (at least) every free parameter, by name.

        Returns:
            ``{base name: value}``.

        Raises:
            ValueError: a free parameter is missing from ``params``.

        Example:
            >>> import jaxlag, identification as idf
            >>> pend = jaxlag.models.damped_pendulum()
            >>> idf.base_parameters(pend, free=("m", "b"), fixed={"l": 1.0, "g": 9.81}).values({"m": 2.0, "b": 0.1})
            {'m': 2.0, 'b': 0.1}
        """
        missing = [k for k in self.free if k not in params]
        if missing:
            raise ValueError(f"values: params lack the free parameter(s) {missing}")
        pi = np.array([float(params[k]) for k in self.free])
        return dict(zip(self.names, (self.P @ pi).tolist(), strict=True))

    def regressor_on(self, data, inputs: bool = True):
        """The regressor of the base parameters on data: ``r = Y β + r₀`` (``inputs=True``: the equation-error
        residual ``M q̈ − f(u)``) or ``τ_req = Y β + r₀`` (``inputs=False``: ``M q̈ − f(0)``, the generalized
        force the motion requires).

        Args:
            data: an :class:`~identification.equation_error.EquationErrorData` or a list of them (concatenated).
            inputs: whether the data's inputs enter (see above).

        Returns:
            ``(Y, r0)``: ``(N, n, n_b)`` and ``(N, n)`` NumPy arrays.

        Raises:
            TypeError: ``data`` is not equation-error data.
            ValueError: the data have the wrong number of columns for the system.

        Example:
            >>> import numpy as np, jaxlag, identification as idf
            >>> from identification.equation_error import EquationErrorData
            >>> pend = jaxlag.models.damped_pendulum()
            >>> base = idf.base_parameters(pend, free=("m", "b"), fixed={"l": 1.0, "g": 9.81})
            >>> d = EquationErrorData(np.zeros(1), [[0.0]], [[2.0]], [[1.0]], [[0.5]])   # θ, θ̇, θ̈, τ
            >>> Y, r0 = base.regressor_on(d)               # r = m (l² θ̈ + g l sin θ) + b θ̇ − τ
            >>> Y.tolist(), r0.tolist()
            ([[[1.0, 2.0]]], [[-0.5]])
        """
        return self._evaluate(_arrays(self.system, _data_list(data, "regressor_on"), "regressor_on"), inputs)

    def _evaluate(self, arrays, inputs=True):
        """``(Y_B, r0)`` of ``r = Y_B β + r₀`` (the columns B of the full regressor; ``r₀ = r(π_ref) − Y π_ref``)."""
        pref = np.array([self.reference[k] for k in self.free])
        Y, v = _evaluate(self.system, self.free, arrays, pref, self.fixed, inputs)
        B = [self.free.index(k) for k in self.independent]
        return Y[..., B], v - Y @ pref

    def fit(self, data, weights=None) -> BaseParameterFit:
        """Equation-error least squares of the base parameters, with covariances (module docstring, "Fitting").

        Args:
            data: an :class:`~identification.equation_error.EquationErrorData` or a list of them (records
                sharing the parameters), from :func:`~identification.equation_error.equation_error_data`.
            weights: ``None`` (all 1), per-coordinate weights ``(n,)`` (e.g. 1/noise of each joint's
                torque), or ``"auto"`` (estimated from an unweighted fit).

        Returns:
            A :class:`BaseParameterFit`.

        Raises:
            TypeError: ``data`` is not equation-error data.
            ValueError: wrong columns, fewer residuals than base parameters, data that do not excite a
                base parameter (the regressor is rank deficient at ``rtol``), bad weights, or
                ``weights="auto"`` on residuals that are exactly zero in a coordinate.

        Example:
            >>> import numpy as np, jaxlag, identification as idf
            >>> from identification.equation_error import EquationErrorData
            >>> pend = jaxlag.models.damped_pendulum()
            >>> base = idf.base_parameters(pend, free=("m", "b"), fixed={"l": 1.0, "g": 9.81})
            >>> t = np.linspace(0, 4, 200); q = np.sin(2 * t); qd = 2 * np.cos(2 * t); qdd = -4 * np.sin(2 * t)
            >>> tau = 0.7 * (qdd + 9.81 * np.sin(q)) + 0.05 * qd          # m = 0.7, b = 0.05, no noise
            >>> fit = base.fit(EquationErrorData(t, q, qd, qdd, tau))
            >>> {k: round(v, 10) for k, v in fit.params.items()}, round(fit.r2["theta"], 12)
            ({'m': 0.7, 'b': 0.05}, 1.0)
        """
        return _fit(self, data, weights)

    def summary(self) -> str:
        """A table of the base parameters and what they regroup.

        Returns:
            The text.

        Raises:
            Nothing.

        Example:
            >>> import jaxlag, identification as idf
            >>> pend = jaxlag.models.damped_pendulum()
            >>> print(idf.base_parameters(pend, free=("m", "b"), fixed={"l": 1.0, "g": 9.81}).summary())
            2 base parameters of 2 free (rank tolerance 1e-08, order 'given', 200 samples):
              m
              b
        """
        lines = [
            f"{self.rank} base parameters of {len(self.free)} free (rank tolerance {self.rtol:g}, order "
            f"{self.order!r}, {self.n_samples} samples):"
        ]
        lines += [f"  {n}" for n in self.names]
        absent = [d for d in self.unidentifiable if len(d) == 1]
        if absent:
            lines.append("do not act: " + ", ".join(next(iter(d)) for d in absent))
        return "\n".join(lines)


@dataclass(eq=False)
class BaseParameterFit:
    """Equation-error estimates of base parameters (from :meth:`BaseParameters.fit` or :func:`fit_base_parameters`).

    Attributes:
        base: the :class:`BaseParameters` fitted.
        names: the base parameters' names.
        params: the estimates ``{name: value}``.
        stderr: their standard errors ``sqrt(diag(covariance))``.
        ci95: their 95 % confidence intervals ``{name: (lo, hi)}`` (Student's t, ``dof`` degrees of freedom).
        covariance: ``(n_b, n_b)`` ``σ² (Y_BᵀW²Y_B)⁻¹``.
        correlation: the corresponding correlation matrix.
        sigma2: the weighted residual variance ``‖W r‖² / dof``.
        weights: ``(n,)`` the per-coordinate weights used.
        dof: ``N·n − n_b``.
        n_samples: ``N``, over all records.
        r2: per coordinate, R² of the predicted against the measured generalized force (for joint torques:
            the model's torque against the measured torque ``u`` of the data, filtered as the data are).
        rms: per coordinate, the RMS of the unweighted residual ``M q̈ − f(u)``.

    Example:
        >>> import numpy as np, jaxlag, identification as idf
        >>> from identification.equation_error import EquationErrorData
        >>> pend = jaxlag.models.damped_pendulum()
        >>> base = idf.base_parameters(pend, free=("m", "b"), fixed={"l": 1.0, "g": 9.81})
        >>> t = np.linspace(0, 4, 200); q = np.sin(2 * t); qd = 2 * np.cos(2 * t); qdd = -4 * np.sin(2 * t)
        >>> tau = 0.7 * (qdd + 9.81 * np.sin(q)) + 0.05 * qd + 1e-3 * np.random.default_rng(0).standard_normal(200)
        >>> fit = base.fit(EquationErrorData(t, q, qd, qdd, tau))
        >>> fit.dof, bool(abs(fit.params["m"] - 0.7) < 4 * fit.stderr["m"]), fit.ci95["b"][0] < fit.params["b"]
        (198, True, True)
    """

    base: BaseParameters
    names: tuple[str, ...]
    params: dict[str, float]
    stderr: dict[str, float]
    ci95: dict[str, tuple[float, float]]
    covariance: np.ndarray
    correlation: np.ndarray
    sigma2: float
    weights: np.ndarray
    dof: int
    n_samples: int
    r2: dict[str, float]
    rms: dict[str, float]

    @property
    def values(self) -> np.ndarray:
        """The estimates as an ``(n_b,)`` array in the order of ``names``."""
        return np.array([self.params[k] for k in self.names])

    def predict(self, data) -> np.ndarray:
        """The generalized force the model requires for the data's motion, ``τ̂ = M q̈ − f(0)`` at the estimates
        (for joint torques: the predicted joint torques; compare with the raw ``data.info["u_raw"]``).

        Args:
            data: an :class:`~identification.equation_error.EquationErrorData` or a list of them.

        Returns:
            ``(N, n)`` NumPy array.

        Raises:
            TypeError: ``data`` is not equation-error data.
            ValueError: the data have the wrong number of columns for the system.

        Example:
            >>> import numpy as np, jaxlag, identification as idf
            >>> from identification.equation_error import EquationErrorData
            >>> pend = jaxlag.models.damped_pendulum()
            >>> base = idf.base_parameters(pend, free=("m", "b"), fixed={"l": 1.0, "g": 9.81})
            >>> t = np.linspace(0, 4, 200); q = np.sin(2 * t); qd = 2 * np.cos(2 * t); qdd = -4 * np.sin(2 * t)
            >>> d = EquationErrorData(t, q, qd, qdd, 0.7 * (qdd + 9.81 * np.sin(q)) + 0.05 * qd)
            >>> bool(np.allclose(base.fit(d).predict(d)[:, 0], d.u[:, 0], atol=1e-10))
            True
        """
        Y, r0 = self.base.regressor_on(data, inputs=False)
        return Y @ self.values + r0

    def summary(self, reference: Mapping[str, float] | None = None, ref_label: str = "reference") -> str:
        """A table of the estimates, standard errors (and a reference, e.g. published values), and R².

        Args:
            reference: optional ``{base name: value}`` (e.g. ``base.values(published_params)``).
            ref_label: the reference column's heading.

        Returns:
            The text.

        Raises:
            Nothing.

        Example:
            >>> import numpy as np, jaxlag, identification as idf
            >>> from identification.equation_error import EquationErrorData
            >>> pend = jaxlag.models.damped_pendulum()
            >>> base = idf.base_parameters(pend, free=("m", "b"), fixed={"l": 1.0, "g": 9.81})
            >>> t = np.linspace(0, 4, 200); q = np.sin(2 * t)
            >>> d = EquationErrorData(t, q, 2 * np.cos(2 * t), -4 * q, 0.7 * (-4 * q + 9.81 * np.sin(q)) + 1e-3 * t)
            >>> print(base.fit(d).summary().splitlines()[0])
                    base parameter     estimate     stderr
        """
        w = max(len("base parameter"), *(len(n) for n in self.names))
        head = f"{'base parameter':>{w + 8}} {'estimate':>12} {'stderr':>10}" + (
            f" {ref_label:>12}" if reference else ""
        )
        lines = [head, "-" * len(head)]
        for k in self.names:
            ref = f" {reference[k]:12.5g}" if reference and k in reference else ""
            lines.append(f"{k:>{w + 8}} {self.params[k]:12.5g} {self.stderr[k]:10.2g}{ref}")
        lines.append(
            f"equation error, {self.n_samples} samples, dof {self.dof}: "
            + ", ".join(f"R² {k} {v:.4f}" for k, v in self.r2.items())
        )
        return "\n".join(lines)


# ---------------------------------------------------------------------- the front doors
def base_parameters(
    system,
    data_or_states=None,
    *,
    free: Sequence[str] | None = None,
    fixed: Mapping[str, float] | None = None,
    rtol: float = 1e-8,
    order: str | Sequence[str] = "given",
    digits: int = 6,
    seed: int = 0,
) -> BaseParameters:
    """The base parameters of a system: the linear combinations of its free parameters that force data
    identify, named in the original parameters (algorithm, tolerances and name format in the module docstring).

    Args:
        system: the :class:`jaxlag.LagrangianSystem`, linear in the free parameters (standard parameters).
        data_or_states: the samples over which the regressor is examined: ``None`` (default: 200 random
            states, or ``10·p/n`` when more, ``p`` free parameters), an int (that many random states:
            ``q ~ U(−π, π)``, ``q̇ ~ U(−3, 3)``, ``q̈ ~ U(−10, 10)``, inputs ``~ N(0, 1)``, seeded by ``seed``), or
            measured data: an :class:`~identification.equation_error.EquationErrorData` or a list of them
            (then only what *these* data excite is identifiable).
        free: the parameters to examine (default: every parameter not in ``fixed``).
        fixed: values of parameters held fixed (geometry, gravity, gear ratios); parameters neither free
            nor fixed keep their defaults.
        rtol: the rank tolerance, ``0 < rtol < 1`` (see the module docstring), default 1e-8.
        order: ``"given"`` (default), ``"pivoted"``, or a sequence of free parameter names to prefer as
            independent (see the module docstring).
        digits: significant digits of the coefficients in the names (display only).
        seed: the random states' seed (and the linearity check's parameter points).

    Returns:
        A :class:`BaseParameters`; :meth:`BaseParameters.fit` estimates them from data.

    Raises:
        TypeError: ``system`` is not a LagrangianSystem, ``data_or_states`` of another type, ``free`` a string.
        ValueError: unknown, duplicate or both free and fixed names; parameters without a value; a system
            with constraints; the forces are not linear in a free parameter (the message names them, the
            products and what to fix); fewer residuals ``N·n`` than free parameters; a bad ``rtol``,
            ``order`` or ``digits``; a non-finite regressor; or a rank that is ambiguous at ``rtol``
            (SVD and QR disagree: the message shows the singular values around the cut).

    Example:
        >>> import jaxlag, identification as idf
        >>> cart = jaxlag.models.cart_pendulum()      # the mass of the bob and the length act only as m2·l, m2·l²
        >>> base = idf.base_parameters(cart, free=("m1", "m2", "k", "b"), fixed={"l": 0.8, "g": 9.81})
        >>> base.names, base.rank
        (('m1', 'm2', 'k', 'b'), 4)
    """
    caller = "base_parameters"
    if not (isinstance(rtol, (int, float)) and not isinstance(rtol, bool) and 0.0 < rtol < 1.0):
        raise ValueError(f"{caller}: rtol must be a number with 0 < rtol < 1, got {rtol!r}")
    if not (isinstance(digits, int) and 1 <= digits <= 17):
        raise ValueError(f"{caller}: digits must be an int from 1 to 17, got {digits!r}")
    free, fixed_all, reference = _split(system, free, fixed, caller)
    p, n = len(free), system.n
    if isinstance(order, str):
        if order not in ("given", "pivoted"):
            raise ValueError(f"{caller}: order must be 'given', 'pivoted' or a sequence of free names, got {order!r}")
        priority = list(range(p))
    else:
        order = tuple(order)
        bad = [k for k in order if k not in free]
        if bad:
            raise ValueError(f"{caller}: order names {bad} that are not free parameters {list(free)}")
        priority = [free.index(k) for k in order] + [i for i, k in enumerate(free) if k not in order]
    if data_or_states is None or (
        isinstance(data_or_states, (int, np.integer)) and not isinstance(data_or_states, bool)
    ):
        N = max(200, math.ceil(10 * p / n)) if data_or_states is None else int(data_or_states)
        if N < 1:
            raise ValueError(f"{caller}: the number of random states must be positive, got {N}")
        arrays = _random_states(system, N, seed)
    else:
        arrays = _arrays(system, _data_list(data_or_states, caller), caller)
        N = arrays[0].shape[0]
    if N * n < p:
        raise ValueError(
            f"{caller}: too few samples: {N} samples × {n} coordinates = {N * n} equations for {p} free "
            f"parameters; give at least {math.ceil(p / n)} samples (random states: an int ≥ {math.ceil(p / n)}), "
            "better several times more"
        )
    _check_linear(system, free, arrays, reference, fixed_all, seed)
    Y4 = _evaluate(system, free, arrays, reference, fixed_all)[0]
    Y = Y4.reshape(N * n, p)
    if not np.all(np.isfinite(Y)):
        raise ValueError(f"{caller}: the regressor of {system.name} is not finite on these samples")
    norms = np.linalg.norm(Y, axis=0)
    acting = norms > ZERO_COLUMN * max(float(norms.max()), 1e-300)
    if not acting.any():
        raise ValueError(f"{caller}: none of the free parameters {list(free)} acts on the forces at these samples")
    idx = [i for i in priority if acting[i]]
    Ys = Y[:, idx] / norms[idx]
    S = np.linalg.svd(Ys, compute_uv=False)
    rank_svd = int(np.sum(S > rtol * S[0]))
    if order == "pivoted":
        _, R, piv = scipy.linalg.qr(Ys, mode="economic", pivoting=True)
        d = np.abs(np.diag(R))
        r = int(np.sum(d > rtol * d[0]))
        chosen = {idx[j] for j in piv[:r]}
    else:
        R = np.linalg.qr(Ys, mode="r")
        d = np.abs(np.diag(R))
        chosen = {idx[j] for j in range(len(idx)) if d[j] > rtol}
    if len(chosen) != rank_svd:
        k = len(chosen)
        lo, hi = max(0, min(k, rank_svd) - 2), min(len(S), max(k, rank_svd) + 2)
        raise ValueError(
            f"{caller}: the rank of {system.name}'s regressor is ambiguous at rtol={rtol:g}: the SVD counts "
            f"{rank_svd} singular values above rtol·σ_max but the QR ({order!r}) keeps {k} columns; relative "
            f"singular values {lo + 1}..{hi}: {np.array2string(S[lo:hi] / S[0], precision=2)}. Use more or "
            "more exciting samples, or an rtol inside a clear gap of the singular values"
        )
    B = [i for i in range(p) if i in chosen]
    D = [i for i in range(p) if i not in chosen]
    sB = norms[B]
    YsB = Y[:, B] / sB
    Qb, Rb = np.linalg.qr(YsB)
    K = np.zeros((len(B), len(D)))
    resid = 0.0
    for j, dj in enumerate(D):
        if not acting[dj]:
            continue
        col = Y[:, dj] / norms[dj]
        ks = scipy.linalg.solve_triangular(Rb, Qb.T @ col)
        resid = max(resid, float(np.linalg.norm(col - YsB @ ks)))
        ks = np.where(np.abs(ks) <= rtol, 0.0, ks)
        K[:, j] = ks * norms[dj] / sB
    Pm = np.zeros((len(B), p))
    Pm[np.arange(len(B)), B] = 1.0
    Pm[:, D] = K
    Nul = np.zeros((p, len(D)))
    unid = []
    for j, dj in enumerate(D):
        Nul[dj, j] = 1.0
        Nul[B, j] = -K[:, j]
        unid.append({free[dj]: 1.0, **{free[B[i]]: float(-K[i, j]) for i in range(len(B)) if K[i, j] != 0.0}})
    names = tuple(
        _format_name(free[b], [(K[i, j], free[D[j]]) for j in range(len(D)) if K[i, j] != 0.0], digits)
        for i, b in enumerate(B)
    )
    return BaseParameters(
        system=system,
        free=free,
        fixed=fixed_all,
        names=names,
        independent=tuple(free[i] for i in B),
        dependent=tuple(free[i] for i in D),
        K=K,
        P=Pm,
        null_space=Nul,
        unidentifiable=unid,
        rank=len(B),
        singular_values=S,
        rtol=float(rtol),
        order=order,
        regressor=Y[:, B],
        n_samples=int(N),
        dependency_residual=resid,
        reference=dict(zip(free, reference.tolist(), strict=True)),
    )


def _solve(A, b, rtol, names):
    """Least squares by QR of the column-scaled ``A``: ``(x, R⁻¹ scaled back)``; rank-deficient ``A`` raises."""
    s = np.linalg.norm(A, axis=0)
    if np.any(s == 0) or not np.all(np.isfinite(A)):
        zero = [names[i] for i in np.flatnonzero(~(s > 0) | ~np.isfinite(s))]
        raise ValueError(f"fit: the data do not excite the base parameter(s) {zero} (zero or non-finite columns)")
    As = A / s
    Q, R = np.linalg.qr(As)
    sv = np.linalg.svd(R, compute_uv=False)
    if sv[-1] <= rtol * sv[0]:
        _, _, Vt = np.linalg.svd(R)
        worst = names[int(np.argmax(np.abs(Vt[-1])))]
        raise ValueError(
            f"fit: the data do not excite every base parameter (relative singular value {sv[-1] / sv[0]:.2g} "
            f"<= rtol {rtol:g}; the weakest direction involves {worst!r}): the base parameters were found on "
            "other samples; call base_parameters on these data, or use more exciting data"
        )
    x = scipy.linalg.solve_triangular(R, Q.T @ b) / s
    Rinv = scipy.linalg.solve_triangular(R, np.eye(R.shape[0])) / s[:, None]
    return x, Rinv


def _fit(base: BaseParameters, data, weights) -> BaseParameterFit:
    sys_ = base.system
    n, nb = sys_.n, base.rank
    arrays = _arrays(sys_, _data_list(data, "fit"), "fit")
    N = arrays[0].shape[0]
    dof = N * n - nb
    if dof <= 0:
        raise ValueError(
            f"fit: {N} samples × {n} coordinates = {N * n} residuals for {nb} base parameters; give more samples"
        )
    Y, r0 = base._evaluate(arrays)
    Yq, r0q = base._evaluate(arrays, inputs=False)
    A0 = Y.reshape(N * n, nb)
    b0 = -r0.reshape(N * n)

    def solve(w):
        rows = np.tile(w, N)
        x, Rinv = _solve(A0 * rows[:, None], b0 * rows, base.rtol, base.names)
        return x, Rinv, (A0 @ x - b0).reshape(N, n)

    if weights is None:
        w = np.ones(n)
    elif isinstance(weights, str):
        if weights != "auto":
            raise ValueError(f"fit: weights must be None, an array of {n} positive numbers or 'auto', got {weights!r}")
        _, _, res = solve(np.ones(n))
        s2 = np.sum(res**2, axis=0) / max(N - nb / n, 1.0)
        signal = np.sqrt(np.mean(r0**2, axis=0))
        zero = [sys_.coordinates[j] for j in range(n) if not s2[j] > (1e-10 * signal[j]) ** 2]
        if zero:
            raise ValueError(
                f"fit: weights='auto' found residuals exactly zero in {zero} (RMS below 1e-10 of the measured "
                "force: noise-free data), so their noise level cannot be estimated; give weights= explicitly"
            )
        w = 1.0 / np.sqrt(s2)
    else:
        w = np.asarray(weights, dtype=float)
        if w.shape == ():
            w = np.full(n, float(w))
        if w.shape != (n,) or not np.all(np.isfinite(w)) or not np.all(w > 0):
            raise ValueError(f"fit: weights must be {n} positive finite numbers (one per coordinate), got {weights!r}")
    x, Rinv, res = solve(w)
    wres = res * w[None, :]
    sigma2 = float(np.sum(wres**2) / dof)
    cov = sigma2 * (Rinv @ Rinv.T)
    se = np.sqrt(np.diag(cov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    from scipy.stats import t as student_t  # imported here: scipy.stats costs ~1 s at `import identification`

    tq = float(student_t.ppf(0.975, dof))
    pred = Yq @ x + r0q
    meas = pred - res
    r2 = r2_score(meas, pred)
    coords = sys_.coordinates
    return BaseParameterFit(
        base=base,
        names=base.names,
        params=dict(zip(base.names, x.tolist(), strict=True)),
        stderr=dict(zip(base.names, se.tolist(), strict=True)),
        ci95={k: (float(x[i] - tq * se[i]), float(x[i] + tq * se[i])) for i, k in enumerate(base.names)},
        covariance=cov,
        correlation=corr,
        sigma2=sigma2,
        weights=w,
        dof=int(dof),
        n_samples=int(N),
        r2={c: float(r2[j]) for j, c in enumerate(coords)},
        rms={c: float(np.sqrt(np.mean(res[:, j] ** 2))) for j, c in enumerate(coords)},
    )


def fit_base_parameters(base, data, *, weights=None, **options) -> BaseParameterFit:
    """Equation-error estimates of base parameters with covariances: :meth:`BaseParameters.fit`, or, given a
    system, :func:`base_parameters` on the same data first.

    Args:
        base: a :class:`BaseParameters`, or a :class:`jaxlag.LagrangianSystem` (its base parameters are then
            found on ``data`` with ``options``).
        data: an :class:`~identification.equation_error.EquationErrorData` or a list of them, from
            :func:`~identification.equation_error.equation_error_data`.
        weights: ``None``, per-coordinate weights ``(n,)`` or ``"auto"`` (see the module docstring).
        **options: with a system: ``free``, ``fixed``, ``rtol``, ``order``, ``digits`` of :func:`base_parameters`.

    Returns:
        A :class:`BaseParameterFit`.

    Raises:
        TypeError: ``base`` is neither, or ``options`` given with a :class:`BaseParameters`.
        ValueError: as for :func:`base_parameters` and :meth:`BaseParameters.fit`.

    Example:
        >>> import numpy as np, jaxlag, identification as idf
        >>> from identification.equation_error import EquationErrorData
        >>> pend = jaxlag.models.damped_pendulum()
        >>> t = np.linspace(0, 4, 200); q = np.sin(2 * t); qd = 2 * np.cos(2 * t); qdd = -4 * np.sin(2 * t)
        >>> d = EquationErrorData(t, q, qd, qdd, 0.7 * (qdd + 9.81 * np.sin(q)) + 0.05 * qd)
        >>> fit = idf.fit_base_parameters(pend, d, free=("m", "b"), fixed={"l": 1.0, "g": 9.81})
        >>> fit.names, fit.dof, round(fit.params["m"], 10)
        (('m', 'b'), 198, 0.7)
    """
    if isinstance(base, BaseParameters):
        if options:
            raise TypeError(
                f"fit_base_parameters: {sorted(options)} apply only when a system is given; these base "
                "parameters are already determined"
            )
        return base.fit(data, weights)
    if isinstance(base, LagrangianSystem):
        return base_parameters(base, data, **options).fit(data, weights)
    raise TypeError(
        f"fit_base_parameters: base must be a BaseParameters or a jaxlag.LagrangianSystem, got {type(base).__name__}"
    )
