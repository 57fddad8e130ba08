"""Pure integrator kernels: advance a state across one sample interval.

Contract
--------
Every kernel has the signature ``advance(field, t0, t1, y, carry) -> (y, carry)`` where
``field(t, y, t_ref)`` is the first-order vector field (``t_ref`` the midpoint of the step that
asks, used to locate zero-order-hold inputs), ``y`` a flat state, and ``carry`` solver-specific
state that persists across intervals (the adaptive step size and counters). They contain no Python
loop over steps that depends on data: fixed-step kernels unroll a static number of substeps, the
adaptive kernel runs a bounded ``lax.while_loop`` (or a masked ``lax.scan``). All are jit-, vmap-,
``jvp``- and (except ``dopri5`` with ``loop="while"``) ``vjp``-able.

Kernels
-------
* ``rk4`` — classical fourth-order Runge–Kutta, ``substeps`` equal steps per interval. Order 4.
* ``dopri5`` — Dormand–Prince 5(4) with an elementary error controller
  ``h ← h·clip(0.9·err^(-1/5), 0.2, 5)``, error in the RMS norm scaled by ``atol + rtol·|y|``. Steps are
  clipped to land exactly on each sample time. At most ``max_steps`` attempted steps per interval;
  an interval that is not finished sets ``AdaptiveCarry.exhausted`` (status
  ``RESULTS.max_steps_reached``). ``loop="while"`` stops as soon as the interval is done (forward-mode
  differentiable); ``loop="scan"`` always runs ``max_steps`` masked steps (differentiable in both modes).
* ``midpoint`` — the implicit midpoint rule in canonical coordinates ``(q, p)``, ``p = ∂L/∂q̇``, with
  a fixed number of fixed-point iterations. It is symplectic for conservative systems (energy error
  bounded, not growing) and second order. Velocities are recovered from momenta by one Newton step,
  exact for Lagrangians quadratic in ``q̇`` (every mechanical system).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .linalg import spd_solve

__all__ = [
    "rk4_step",
    "rk4_advance",
    "stage_times",
    "dopri5_step",
    "dopri5_advance",
    "midpoint_advance",
    "canonical_field",
    "AdaptiveCarry",
]


def rk4_step(field, t, y, h, u=None):
    """One classical RK4 step of size ``h``.

    ``field(t, y, u)``; ``u`` is a triple of input values at the step's start, midpoint and end
    (precomputed outside the time loop), or ``None`` for a field without inputs.
    """
    u0, um, u1 = (None, None, None) if u is None else u
    k1 = field(t, y, u0)
    k2 = field(t + 0.5 * h, y + (0.5 * h) * k1, um)
    k3 = field(t + 0.5 * h, y + (0.5 * h) * k2, um)
    k4 = field(t + h, y + h * k3, u1)
    return y + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def rk4_advance(field, t0, t1, y, substeps: int, U=None):
    """``substeps`` equal RK4 steps from ``t0`` to ``t1``.

    ``U`` is a flat vector ``(substeps * 3 * m,)`` of stage inputs (start, midpoint, end of each substep).
    A flat row layout matters: measured, slicing a ``(3, m)`` block out of a 3-D table inside the
    time loop made the loop 8x slower than static slices of one flat row.
    """
    h = (t1 - t0) / substeps

    def stage_inputs(k):
        if U is None:
            return None
        m = U.shape[0] // (3 * substeps)
        base = 3 * m * k
        if isinstance(k, int):
            return U[base : base + m], U[base + m : base + 2 * m], U[base + 2 * m : base + 3 * m]
        return tuple(jax.lax.dynamic_slice(U, (base + j * m,), (m,)) for j in range(3))

    if substeps <= 4:
        for k in range(substeps):
            y = rk4_step(field, t0 + k * h, y, h, stage_inputs(k))
        return y
    return jax.lax.fori_loop(0, substeps, lambda k, y_: rk4_step(field, t0 + k * h, y_, h, stage_inputs(k)), y)


def stage_times(ts, substeps: int):
    """Times ``(N-1, substeps, 3)`` of the start, midpoint and end of every fixed substep, and the
    matching step midpoints (where a zero-order hold is located)."""
    h = (ts[1:] - ts[:-1]) / substeps
    k = jnp.arange(substeps, dtype=ts.dtype)
    c = jnp.array([0.0, 0.5, 1.0], dtype=ts.dtype)
    t = ts[:-1, None, None] + (k[None, :, None] + c[None, None, :]) * h[:, None, None]
    t_ref = ts[:-1, None, None] + (k[None, :, None] + 0.5) * h[:, None, None] + 0.0 * c[None, None, :]
    return t, t_ref


# Dormand–Prince 5(4) tableau
_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0)
_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
)
_B5 = (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0.0)
_B4 = (5179 / 57600, 0.0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40)
_E = tuple(b5 - b4 for b5, b4 in zip(_B5, _B4, strict=True))


def dopri5_step(field, t, y, h):
    """One Dormand–Prince step: returns ``(y5, error_estimate)``."""
    t_ref = t + 0.5 * h
    ks = []
    for i in range(7):
        yi = y
        for a, k in zip(_A[i], ks, strict=False):
            if a != 0.0:
                yi = yi + (h * a) * k
        ks.append(field(t + _C[i] * h, yi, t_ref))
    y5 = y
    err = jnp.zeros_like(y)
    for b, e, k in zip(_B5, _E, ks, strict=True):
        if b != 0.0:
            y5 = y5 + (h * b) * k
        if e != 0.0:
            err = err + (h * e) * k
    return y5, err


class AdaptiveCarry(NamedTuple):
    h: jax.Array  # proposed next step size
    n_steps: jax.Array  # accepted steps so far
    n_rejected: jax.Array  # rejected steps so far
    exhausted: jax.Array  # an interval ran out of max_steps


def initial_step(field, t0, y0, rtol, atol, span):
    """Hairer's starting step estimate, bounded by the first interval."""
    f0 = field(t0, y0, t0)
    scale = atol + rtol * jnp.abs(y0)
    d0 = jnp.sqrt(jnp.mean((y0 / scale) ** 2))
    d1 = jnp.sqrt(jnp.mean((f0 / scale) ** 2))
    h0 = jnp.where((d0 < 1e-5) | (d1 < 1e-5), 1e-6, 0.01 * d0 / jnp.maximum(d1, 1e-300))
    return jnp.minimum(h0, span)


def dopri5_advance(field, t0, t1, y, carry: AdaptiveCarry, *, rtol, atol, max_steps, loop):
    """Adaptive Dormand–Prince steps from ``t0`` to exactly ``t1``, at most ``max_steps`` attempts."""

    def attempt(state):
        t, y, h, n_acc, n_rej, count = state
        remaining = t1 - t
        last = h >= remaining
        h_eff = jnp.where(last, remaining, h)
        y_new, err = dopri5_step(field, t, y, h_eff)
        scale = atol + rtol * jnp.maximum(jnp.abs(y), jnp.abs(y_new))
        ms = jnp.mean((err / scale) ** 2)
        # a masked (finished) step has err = 0: keep sqrt's derivative finite there
        err_norm = jnp.where(ms > 0, jnp.sqrt(jnp.where(ms > 0, ms, 1.0)), 0.0)
        finite = jnp.all(jnp.isfinite(y_new)) & jnp.isfinite(err_norm)
        accept = finite & (err_norm <= 1.0)
        factor = jnp.where(finite, jnp.clip(0.9 * jnp.maximum(err_norm, 1e-10) ** -0.2, 0.2, 5.0), 0.2)
        h_next = jnp.where(accept & last, jnp.maximum(h, h_eff * factor), h_eff * factor)
        t_new = jnp.where(accept, jnp.where(last, t1, t + h_eff), t)
        y_out = jnp.where(accept, y_new, y)
        return (t_new, y_out, h_next, n_acc + accept, n_rej + (~accept), count + 1)

    init = (t0, y, carry.h, carry.n_steps, carry.n_rejected, jnp.zeros((), jnp.int32))
    if loop == "while":
        state = jax.lax.while_loop(lambda s: (s[0] < t1) & (s[5] < max_steps), attempt, init)
    elif loop == "scan":

        def masked(s, _):
            new = attempt(s)
            active = s[0] < t1
            return jax.tree_util.tree_map(lambda a, b: jnp.where(active, a, b), new, s), None

        state, _ = jax.lax.scan(masked, init, None, length=max_steps)
    else:
        raise ValueError(f"dopri5 loop must be 'while' or 'scan', got {loop!r}")
    t_end, y_end, h, n_acc, n_rej, _ = state
    return y_end, AdaptiveCarry(h, n_acc, n_rej, carry.exhausted | (t_end < t1))


def midpoint_advance(system, params, rhs_q, t0, t1, z, substeps: int, iterations: int, U=None):
    """Implicit midpoint in canonical ``z = (q, p)`` from ``t0`` to ``t1``.

    ``rhs_q(t, z, u)`` is the canonical vector field; ``U[k]`` holds substep ``k``'s stage inputs
    (start, midpoint, end).
    """
    h = (t1 - t0) / substeps

    def step(k, z_):
        t = t0 + k * h
        tm = t + 0.5 * h
        if U is None:
            u0 = um = None
        else:
            m = U.shape[0] // (3 * substeps)
            if isinstance(k, int):
                u0, um = U[3 * m * k : 3 * m * k + m], U[3 * m * k + m : 3 * m * k + 2 * m]
            else:
                u0, um = (jax.lax.dynamic_slice(U, (3 * m * k + j * m,), (m,)) for j in range(2))
        z1 = z_ + h * rhs_q(t, z_, u0)
        for _ in range(iterations):
            z1 = z_ + h * rhs_q(tm, 0.5 * (z_ + z1), um)
        return z1

    if substeps <= 4:
        for k in range(substeps):
            z = step(k, z)
        return z
    return jax.lax.fori_loop(0, substeps, step, z)


def canonical_field(system):
    """``f(t, z, params, u)`` for ``z = (q, p)``: ``q̇ = v(q, p)``, ``ṗ = ∂L/∂q + Q``."""
    if getattr(system, "constraints", None) is not None:
        raise ValueError(
            f"{system.name} has holonomic constraints, which the implicit midpoint solver's canonical form does "
            "not include; use solver=jaxlag.RK4(...) or jaxlag.Dopri5(...) (see jaxlag.constraints)"
        )
    n = system.n

    def f(t, z_, params, u):
        q, p = z_[:n], z_[n:]
        zero = jnp.zeros_like(q)
        M = system.mass_matrix(q, zero, params)
        qd = spd_solve(M, p - system.momentum(q, zero, params))
        pdot = jax.grad(system.L, argnums=0)(q, qd, params) + system.generalized_forces_at(t, q, qd, params, u)
        return jnp.concatenate([qd, pdot])

    return f


def to_canonical(system, params, y):
    n = system.n
    q, qd = y[:n], y[n:]
    return jnp.concatenate([q, system.momentum(q, qd, params)])


def from_canonical(system, params, z):
    n = system.n
    q, p = z[:n], z[n:]
    zero = jnp.zeros_like(q)
    M = system.mass_matrix(q, zero, params)
    return jnp.concatenate([q, spd_solve(M, p - system.momentum(q, zero, params))])
