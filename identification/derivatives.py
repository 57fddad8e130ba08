"""Savitzky–Golay smoothing and differentiation, for uniform *and* non-uniform sample times.

Contract
--------
``savgol(t, y, window=, order=, derivs=(0, 1, 2)) -> tuple of arrays`` returns, for every sample
``t[i]``, the value and derivatives at ``t[i]`` of the polynomial of degree ``order`` fitted by least
squares to the ``window`` samples around ``i`` (``window`` odd, ``order < window``):

    p_i(τ) = Σ_k c_ik τ^k  minimising  Σ_{j ∈ W(i)} (p_i(t_j − t_i) − y_j)²,   d^k y/dt^k (t_i) ≈ k! c_ik

* **non-uniform sampling** — the fit uses the actual ``t_j − t_i``, so jittered or irregular time
  stamps (the DFKI rig's 2 ms ± 1.7 ms) are handled exactly; on a uniform grid the weights reduce to
  the classical Savitzky–Golay convolution coefficients (checked against
  ``scipy.signal.savgol_coeffs`` in the tests);
* **edges** — the first and last ``window // 2`` samples use the nearest full window and evaluate the
  polynomial off centre (scipy's ``mode="interp"``), so the output has the input's length;
* ``y`` may be ``(N,)`` or ``(N, m)`` (each column filtered independently);
* everything is numpy, vectorised over samples: the per-sample normal equations are solved as one
  stacked ``(N, order+1, order+1)`` solve in a scaled time variable (``τ / half-window``), which keeps
  them well conditioned for the orders used in practice (≤ 6).

Choosing the window
-------------------
An SG filter of degree ``d`` over ``W`` samples passes frequencies up to about
``f_c ≈ (d + 1) / (3.2 W − 4.6) · fs`` (Schafer, "What is a Savitzky–Golay filter?", IEEE SPM 2011)
with a flat pass band; the k-th derivative is exact for polynomials of degree ≤ ``d``. The noise
gain of the k-th derivative grows like ``(W Δt)^(−k) / √W``, so second derivatives of quantised
encoder angles need windows of tens of milliseconds. Because the filter is zero-phase, filter the
measured inputs with the same window (``savgol(t, u, ..., derivs=(0,))``) so that both sides of an
equation-error regression see the same bandwidth.

Example
-------
>>> import numpy as np
>>> from identification.derivatives import savgol
>>> t = np.sort(np.random.default_rng(0).uniform(0, 1, 400))
>>> y, yd, ydd = savgol(t, np.sin(2 * np.pi * t), window=21, order=4)
>>> bool(np.max(np.abs(yd - 2 * np.pi * np.cos(2 * np.pi * t))) < 1e-2)
True
"""

from __future__ import annotations

from math import factorial

import numpy as np

__all__ = ["savgol", "savgol_weights", "savgol_coefficients", "resample_uniform"]


def _check(t, window, order, derivs):
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"t must be 1-D, got shape {t.shape}")
    N = t.shape[0]
    if int(window) != window or window < 3 or window % 2 == 0:
        raise ValueError(f"window must be an odd integer >= 3, got {window!r}")
    window = int(window)
    if window > N:
        raise ValueError(f"window={window} is longer than the {N} samples")
    if int(order) != order or not 0 <= order < window:
        raise ValueError(f"order must be an integer with 0 <= order < window={window}, got {order!r}")
    if any(int(k) != k or k < 0 or k > order for k in derivs):
        raise ValueError(f"derivs must be integers between 0 and order={order}, got {tuple(derivs)}")
    if not np.all(np.isfinite(t)):
        raise ValueError("t contains NaN or inf")
    if np.any(np.diff(t) <= 0):
        i = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise ValueError(f"t must be strictly increasing; t[{i}] = {t[i]!r} <= t[{i - 1}] = {t[i - 1]!r}")
    return t, window, int(order)


def savgol_weights(t, *, window: int, order: int, derivs=(0, 1, 2)):
    """Per-sample weights: ``(idx (N, W), {k: w_k (N, W)})`` with ``d^k y/dt^k (t_i) ≈ Σ_j w_k[i, j] y[idx[i, j]]``.

    Compute these once and apply them to many signals sampled at the same times.
    """
    t, W, d = _check(t, window, order, derivs)
    N = t.shape[0]
    h = W // 2
    start = np.clip(np.arange(N) - h, 0, N - W)
    idx = start[:, None] + np.arange(W)[None, :]
    tau = t[idx] - t[:, None]  # (N, W)
    scale = np.maximum(np.max(np.abs(tau), axis=1), 1e-300)  # per-sample scaling to [-1, 1]
    s = tau / scale[:, None]
    V = s[:, :, None] ** np.arange(d + 1)[None, None, :]  # (N, W, d+1)
    A = np.einsum("nwi,nwj->nij", V, V)
    P = np.linalg.solve(A, np.transpose(V, (0, 2, 1)))  # (N, d+1, W): rows of the pseudo-inverse
    weights = {int(k): factorial(int(k)) * P[:, int(k), :] / scale[:, None] ** int(k) for k in derivs}
    return idx, weights


def savgol(t, y, *, window: int, order: int = 3, derivs=(0, 1, 2)):
    """Smoothed value and derivatives of ``y`` at every sample time (see the module docstring).

    Returns a tuple with one array per entry of ``derivs``, each of ``y``'s shape.
    """
    y = np.asarray(y, dtype=float)
    t = np.asarray(t, dtype=float)
    if y.shape[0] != t.shape[0]:
        raise ValueError(f"y has {y.shape[0]} samples but t has {t.shape[0]}")
    if not np.all(np.isfinite(y)):
        raise ValueError("y contains NaN or inf; fill or drop those samples first")
    idx, w = savgol_weights(t, window=window, order=order, derivs=derivs)
    Y = y[idx]  # (N, W) or (N, W, m)
    out = []
    for k in derivs:
        wk = w[int(k)]
        out.append(np.einsum("nw,nw...->n...", wk, Y))
    return tuple(out)


def savgol_coefficients(window: int, order: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """Centred convolution weights on a uniform grid of spacing ``delta`` (as ``scipy.signal.savgol_coeffs``
    with ``use="dot"``): ``d^k y/dt^k`` at the centre is ``weights @ y[i - h : i + h + 1]``."""
    t = delta * (np.arange(window) - window // 2)
    _, w = savgol_weights(t, window=window, order=order, derivs=(deriv,))
    return w[deriv][window // 2]


def resample_uniform(t, y, dt: float | None = None):
    """Linear interpolation of ``y`` onto a uniform grid from ``t[0]`` with step ``dt`` (default: the
    median step). Returns ``(t_uniform, y_uniform)``. An alternative to the non-uniform filter when a
    later stage (a discrete-time model, an FFT) needs equal steps."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    dt = float(np.median(np.diff(t))) if dt is None else float(dt)
    tu = t[0] + dt * np.arange(int(np.floor((t[-1] - t[0]) / dt + 1e-9)) + 1)
    if y.ndim == 1:
        return tu, np.interp(tu, t, y)
    return tu, np.stack([np.interp(tu, t, y[:, j]) for j in range(y.shape[1])], axis=1)
