"""The peers' physics: the cart-pendulum's closed-form EOM and RK4, in JAX (``lax.scan``) and numba.

Closed form (the same system as :func:`jaxlag.models.cart_pendulum` with ``F2 = 0``)::

    (m1 + m2) ẍ + m2 (l/2)(θ̈ cos θ − θ̇² sin θ) + k x = F1 − b ẋ
    (m2 l²/3) θ̈ + m2 (l/2) ẍ cos θ + m2 g (l/2) sin θ = 0

solved for ``(ẍ, θ̈)`` by Cramer's rule. RK4 uses the input at the start, midpoint and end of every
sample interval, the midpoint value being ``0.5 (u_i + u_{i+1})`` (linear interpolation), which is
what :func:`jaxlag.simulate_core` does with a linear :class:`jaxlag.Signal`, so all implementations
compute the same numbers up to roundoff.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

P_NAMES = ("m1", "m2", "k", "b", "l", "g")


def accel(x, th, xd, thd, F, m1, m2, k, b, l, g, sin=jnp.sin, cos=jnp.cos):
    """``(ẍ, θ̈)`` of the closed-form EOM (works on JAX arrays, NumPy arrays or Python floats)."""
    s, c = sin(th), cos(th)
    hl = 0.5 * l
    a11 = m1 + m2
    a12 = m2 * hl * c
    a22 = m2 * l * l / 3.0
    f1 = F - b * xd - k * x + m2 * hl * thd * thd * s
    f2 = -m2 * g * hl * s
    det = a11 * a22 - a12 * a12
    return (f1 * a22 - a12 * f2) / det, (a11 * f2 - a12 * f1) / det


def stage_inputs(F):
    """Inputs at the start, midpoint and end of every interval: ``(F[:-1], 0.5 (F[:-1] + F[1:]), F[1:])``."""
    return F[:-1], 0.5 * (F[:-1] + F[1:]), F[1:]


# ---------------------------------------------------------------------- JAX
def jax_rk4_step(p, y, u0, um, u1, h):
    """One RK4 step on the state tuple ``(x, θ, ẋ, θ̇)`` (scalars; under vmap, struct of arrays)."""
    P = tuple(p[n] for n in P_NAMES)

    def f(y_, u):
        a, b = accel(*y_, u, *P)
        return (y_[2], y_[3], a, b)

    def axpy(a, k):
        return tuple(yi + a * ki for yi, ki in zip(y, k, strict=True))

    k1 = f(y, u0)
    k2 = f(axpy(0.5 * h, k1), um)
    k3 = f(axpy(0.5 * h, k2), um)
    k4 = f(axpy(h, k3), u1)
    return tuple(yi + (h / 6.0) * (a + 2.0 * (b + c) + d) for yi, a, b, c, d in zip(y, k1, k2, k3, k4, strict=True))


def jax_positions(p, q0, qd0, F, ts, state: str = "tuple"):
    """Positions ``(N, 2)`` at the sample times ``ts`` (RK4, one step per sample interval).

    ``state="tuple"`` carries the state as four scalars (under ``vmap``: four ``(B,)`` arrays, a
    struct of arrays); ``state="vector"`` carries one ``(4,)`` array and reads one ``(4,)`` row of
    stage inputs per step. Measured on 2 cores: the vector form is ~10× faster at B = 1 (XLA's loop
    overhead per carried buffer), the tuple form ~1.4× faster at B ≥ 1024.
    """
    u0, um, u1 = stage_inputs(F)
    hs = ts[1:] - ts[:-1]
    if state == "vector":
        P = tuple(p[n] for n in P_NAMES)

        def f(y, u):
            a, b = accel(y[0], y[1], y[2], y[3], u, *P)
            return jnp.stack([y[2], y[3], a, b])

        def vbody(y, x):
            u0_, um_, u1_, h = x[0], x[1], x[2], x[3]
            k1 = f(y, u0_)
            k2 = f(y + (0.5 * h) * k1, um_)
            k3 = f(y + (0.5 * h) * k2, um_)
            k4 = f(y + h * k3, u1_)
            y = y + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
            return y, y[:2]

        _, qs = jax.lax.scan(vbody, jnp.concatenate([q0, qd0]), jnp.stack([u0, um, u1, hs], axis=1))
        return jnp.concatenate([q0[None], qs], axis=0)

    def body(y, xs):
        y = jax_rk4_step(p, y, *xs)
        return y, (y[0], y[1])

    y0 = (q0[0], q0[1], qd0[0], qd0[1])
    _, (xs, ths) = jax.lax.scan(body, y0, (u0, um, u1, hs))
    return jnp.stack([jnp.concatenate([q0[:1], xs]), jnp.concatenate([q0[1:], ths])], axis=1)


def jax_rhs(p, y, F):
    """First-order vector field on a flat state ``y = (x, θ, ẋ, θ̇)`` (for diffrax)."""
    a, b = accel(y[0], y[1], y[2], y[3], F, *(p[n] for n in P_NAMES))
    return jnp.stack([y[2], y[3], a, b])


# ---------------------------------------------------------------------- NumPy / Python (scipy peer)
def py_rhs_factory(p, ts, F):
    """A plain-Python ``f(t, y)`` for ``scipy.integrate.solve_ivp`` (input by ``np.interp``)."""
    P = tuple(float(p[n]) for n in P_NAMES)
    ts = np.asarray(ts, dtype=float)
    F = np.asarray(F, dtype=float)

    def f(t, y):
        u = float(np.interp(t, ts, F))
        a, b = accel(y[0], y[1], y[2], y[3], u, *P, sin=math.sin, cos=math.cos)
        return np.array([y[2], y[3], a, b])

    return f


# ---------------------------------------------------------------------- numba
def build_numba(numba):
    """Compile-on-first-call numba kernels (``parallel=False``, IEEE arithmetic, no fastmath).

    Returns a dict: ``traj`` (one trajectory, scalar loop), ``batch_aos`` (loop over the batch,
    each element a scalar trajectory), ``batch_soa`` (time loop outside, batch innermost and
    contiguous: struct of arrays) and ``residual`` (the output-error residual of a fit).
    """
    njit = numba.njit
    sin, cos, exp = math.sin, math.cos, math.exp

    @njit(cache=False)
    def acc(x, th, xd, thd, F, m1, m2, k, b, l, g):
        s = sin(th)
        c = cos(th)
        hl = 0.5 * l
        a11 = m1 + m2
        a12 = m2 * hl * c
        a22 = m2 * l * l / 3.0
        f1 = F - b * xd - k * x + m2 * hl * thd * thd * s
        f2 = -m2 * g * hl * s
        det = a11 * a22 - a12 * a12
        return (f1 * a22 - a12 * f2) / det, (a11 * f2 - a12 * f1) / det

    @njit(cache=False)
    def step(x, th, xd, thd, u0, um, u1, h, m1, m2, k, b, l, g):
        h2 = 0.5 * h
        a1, b1 = acc(x, th, xd, thd, u0, m1, m2, k, b, l, g)
        x2, th2, xd2, thd2 = x + h2 * xd, th + h2 * thd, xd + h2 * a1, thd + h2 * b1
        a2, b2 = acc(x2, th2, xd2, thd2, um, m1, m2, k, b, l, g)
        x3, th3, xd3, thd3 = x + h2 * xd2, th + h2 * thd2, xd + h2 * a2, thd + h2 * b2
        a3, b3 = acc(x3, th3, xd3, thd3, um, m1, m2, k, b, l, g)
        x4, th4, xd4, thd4 = x + h * xd3, th + h * thd3, xd + h * a3, thd + h * b3
        a4, b4 = acc(x4, th4, xd4, thd4, u1, m1, m2, k, b, l, g)
        h6 = h / 6.0
        return (
            x + h6 * (xd + 2.0 * (xd2 + xd3) + xd4),
            th + h6 * (thd + 2.0 * (thd2 + thd3) + thd4),
            xd + h6 * (a1 + 2.0 * (a2 + a3) + a4),
            thd + h6 * (b1 + 2.0 * (b2 + b3) + b4),
        )

    @njit(cache=False)
    def traj(x, th, xd, thd, F, hs, m1, m2, k, b, l, g, out):
        out[0, 0] = x
        out[0, 1] = th
        for i in range(hs.shape[0]):
            x, th, xd, thd = step(x, th, xd, thd, F[i], 0.5 * (F[i] + F[i + 1]), F[i + 1], hs[i], m1, m2, k, b, l, g)
            out[i + 1, 0] = x
            out[i + 1, 1] = th

    @njit(cache=False)
    def batch_aos(Y0, F, hs, P, out):
        for j in range(Y0.shape[0]):
            traj(Y0[j, 0], Y0[j, 1], Y0[j, 2], Y0[j, 3], F, hs, P[0], P[1], P[2], P[3], P[4], P[5], out[j])

    @njit(cache=False)
    def batch_soa(Y0, F, hs, P, out):
        m1, m2, k, b, l, g = P[0], P[1], P[2], P[3], P[4], P[5]
        B = Y0.shape[1]
        x = Y0[0].copy()
        th = Y0[1].copy()
        xd = Y0[2].copy()
        thd = Y0[3].copy()
        out[0, 0, :] = x
        out[0, 1, :] = th
        for i in range(hs.shape[0]):
            u0, um, u1, h = F[i], 0.5 * (F[i] + F[i + 1]), F[i + 1], hs[i]
            for j in range(B):
                a, c, d, e = step(x[j], th[j], xd[j], thd[j], u0, um, u1, h, m1, m2, k, b, l, g)
                x[j] = a
                th[j] = c
                xd[j] = d
                thd[j] = e
                out[i + 1, 0, j] = a
                out[i + 1, 1, j] = c

    @njit(cache=False)
    def residual(z, F, hs, y, l, g, out):
        traj(z[4], z[5], z[6], z[7], F, hs, exp(z[0]), exp(z[1]), exp(z[2]), exp(z[3]), l, g, out)
        return (y - out).ravel()

    return {"traj": traj, "batch_aos": batch_aos, "batch_soa": batch_soa, "residual": residual}
