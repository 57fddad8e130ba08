"""Known input signals u(t) for the equations of motion.

Contract
--------
An *input* is anything that maps a time ``t`` (a scalar) to a vector of shape ``(n_inputs,)``:

* :class:`Signal` — sampled values ``values[i]`` at strictly increasing times ``ts[i]``, with
  ``kind="linear"`` (piecewise-linear interpolation) or ``kind="zoh"`` (zero-order hold: the value at
  ``ts[i]`` holds on ``[ts[i], ts[i+1])``). Outside ``[ts[0], ts[-1]]`` the end values are held.
  ``Signal`` is a pytree whose leaves are ``ts`` and ``values``, so it is differentiable in the
  sample values and can be vmapped over (a batch of signals has ``values`` of shape
  ``(B, N, n_inputs)`` when vmapped with ``in_axes=0``).
* a JAX-traceable callable ``u(t) -> (n_inputs,)``.

Integrators evaluate inputs through :func:`as_input_fn`, which returns ``f(t, t_ref)``: ``t_ref`` is
the midpoint of the integration step that asks. A zero-order hold is located with ``t_ref``, so every
stage of a step sees the same held value, including the last stage at the step's right end (the
left limit), which is what a sampled-and-held actuator does. Linear interpolation is located with
``t`` itself.

Example
-------
>>> import jax.numpy as jnp
>>> from jaxlag import Signal
>>> s = Signal(jnp.array([0.0, 1.0, 2.0]), jnp.array([[0.0], [2.0], [0.0]]))
>>> s(0.25)
Array([0.5], dtype=float64)
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Signal", "as_input_fn", "multisine"]

_KINDS = ("linear", "zoh")


@jax.tree_util.register_pytree_node_class
class Signal:
    """Sampled input signal ``u(t)``; see the module docstring for the interpolation contract.

    Args:
        ts: sample times ``(N,)``, finite and strictly increasing.
        values: samples ``(N, n_inputs)``, or ``(N,)`` for one input.
        kind: ``"linear"`` (piecewise-linear interpolation, the default) or ``"zoh"`` (zero-order hold).
            Outside ``[ts[0], ts[-1]]`` the end values are held.

    Raises:
        ValueError: an unknown ``kind``, shapes that do not match, NaN/inf, or times that are not strictly
            increasing (naming the index). Checked eagerly; under a trace the caller is trusted.

    ``Signal(ts, values)(t)`` evaluates it; it is a pytree (leaves ``ts`` and ``values``), so it can be
    passed through ``jit``, ``vmap`` and ``grad``.

    Example:
        >>> import jax.numpy as jnp
        >>> from jaxlag import Signal
        >>> s = Signal(jnp.array([0.0, 1.0]), jnp.array([0.0, 2.0]), kind="zoh")
        >>> s.n_inputs, s(0.5).tolist()
        (1, [0.0])
    """

    def __init__(self, ts, values, kind: str = "linear"):
        if kind not in _KINDS:
            raise ValueError(f"Signal kind must be one of {_KINDS}, got {kind!r}")
        self.kind = kind
        # eager: validate host copies before the one transfer (validating device arrays cost two
        # device-to-host copies); under a trace: trust the caller
        concrete = _is_concrete(ts) and _is_concrete(values)
        xp = np if concrete else jnp
        ts, values = xp.asarray(ts, dtype=np.float64), xp.asarray(values, dtype=np.float64)
        if values.ndim == 1:
            values = values[:, None]
        if concrete:
            _validate(ts, values)
        self.ts, self.values = jnp.asarray(ts), jnp.asarray(values)

    @property
    def n_inputs(self) -> int:
        return self.values.shape[-1]

    def tree_flatten(self):
        return (self.ts, self.values), self.kind

    @classmethod
    def tree_unflatten(cls, kind, children):
        obj = object.__new__(cls)
        obj.kind = kind
        obj.ts, obj.values = children
        return obj

    def evaluate(self, t, t_ref=None):
        """Value at ``t``; ``t_ref`` (the step midpoint) locates a zero-order hold."""
        ts, vals = self.ts, self.values
        n = ts.shape[0]
        if n == 1:
            return vals[0]
        if self.kind == "zoh":
            loc = t if t_ref is None else t_ref
            i = jnp.clip(jnp.searchsorted(ts, loc, side="right") - 1, 0, n - 1)
            return vals[i]
        i = jnp.clip(jnp.searchsorted(ts, t, side="right") - 1, 0, n - 2)
        t0, t1 = ts[i], ts[i + 1]
        w = jnp.clip((t - t0) / (t1 - t0), 0.0, 1.0)
        return vals[i] + w * (vals[i + 1] - vals[i])

    def __call__(self, t):
        return self.evaluate(t)

    def __repr__(self):
        return f"Signal(kind={self.kind!r}, n_samples={self.ts.shape[0]}, n_inputs={self.n_inputs})"


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _validate(ts: np.ndarray, values: np.ndarray) -> None:
    if ts.ndim != 1:
        raise ValueError(f"Signal times must be 1-D, got shape {ts.shape}")
    if values.ndim != 2 or values.shape[0] != ts.shape[0]:
        raise ValueError(
            f"Signal values must have shape (len(ts), n_inputs) = ({ts.shape[0]}, n_inputs); got {values.shape}"
        )
    bad = np.flatnonzero(~np.isfinite(ts))
    if bad.size:
        raise ValueError(f"Signal times contain NaN or inf at index {bad[0]}; remove or fill those samples")
    bad = np.argwhere(~np.isfinite(values))
    if bad.size:
        r, c = bad[0]
        raise ValueError(f"Signal values contain NaN or inf at row {r}, channel {c}; fill or drop those samples")
    steps = np.diff(ts)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        i = bad[0] + 1
        raise ValueError(
            f"Signal times must be strictly increasing; ts[{i}] = {float(ts[i])!r} <= "
            f"ts[{i - 1}] = {float(ts[i - 1])!r}. "
            "Sort the samples and drop duplicates."
        )


def as_input_fn(inputs, n_inputs: int) -> Callable:
    """Normalise ``inputs`` to ``f(t, t_ref) -> (n_inputs,)``; ``None`` means all-zero inputs."""
    if inputs is None:
        zeros = jnp.zeros((n_inputs,))
        return lambda t, t_ref=None: zeros
    if isinstance(inputs, Signal):
        return inputs.evaluate
    if callable(inputs):
        return lambda t, t_ref=None: jnp.reshape(jnp.asarray(inputs(t), dtype=jnp.float64), (n_inputs,))
    raise TypeError(
        f"inputs must be None, a jaxlag.Signal, or a callable u(t) -> (n_inputs,); got {type(inputs).__name__}"
    )


def multisine(ts, amplitude: float = 1.0, freqs=(0.2, 0.45, 0.7, 1.1, 1.6, 2.3), phases=None):
    """Samples of a multisine ``A/√K · Σ_k sin(2π f_k t + φ_k)`` with Schroeder phases by default.

    Schroeder phases ``φ_k = -π k (k-1) / K`` keep the crest factor low, so the excitation is rich without
    large peaks. The model library's default excitations are multisines.

    Args:
        ts: sample times (any 1-D array), in s.
        amplitude: ``A``; the RMS of the sum is ``A/√2`` for distinct frequencies.
        freqs: the ``K`` frequencies ``f_k`` in Hz.
        phases: the phases ``φ_k`` in rad (default: Schroeder's).

    Returns:
        A ``jax.Array`` of shape ``(len(ts),)``.

    Raises:
        ValueError: (from ``jax.numpy``) ``phases`` whose length differs from ``freqs``'.

    Example:
        >>> import jax.numpy as jnp, jaxlag
        >>> u = jaxlag.multisine(jnp.linspace(0.0, 100.0, 100001), amplitude=2.0)
        >>> u.shape, round(float(jnp.sqrt(jnp.mean(u**2))), 2)
        ((100001,), 1.41)
    """
    ts = jnp.asarray(ts, dtype=jnp.float64)
    f = jnp.asarray(freqs, dtype=jnp.float64)
    K = f.shape[0]
    if phases is None:
        k = jnp.arange(1, K + 1, dtype=jnp.float64)
        phases = -jnp.pi * k * (k - 1) / K
    phases = jnp.asarray(phases, dtype=jnp.float64)
    return amplitude / jnp.sqrt(K) * jnp.sum(jnp.sin(2 * jnp.pi * f[None, :] * ts[:, None] + phases[None, :]), axis=1)
