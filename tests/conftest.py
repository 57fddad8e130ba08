"""Shared configuration and independent (numpy / scipy) references for the jaxlag test-suite.

Double precision and *strict* rank promotion are switched on before jaxlag is imported, so every
library code path is exercised with ``jax_numpy_rank_promotion="raise"``: an implicit broadcast of
arrays of different ranks anywhere in jaxlag makes the tests fail.

The references in this file never call jaxlag: the cart-pendulum closed form is written out by hand
from the equations in ``jaxlag/models/cart_pendulum.py``'s docstring, and time integration uses
``scipy.integrate.solve_ivp``.
"""

import math

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")

from scipy.integrate import solve_ivp  # noqa: E402

import jaxlag  # noqa: E402

PARAM_NAMES = ("m1", "m2", "k", "b", "l", "g")


class CartClosedForm:
    """Hand-written cart-pendulum equations (numpy; broadcast over leading axes).

    (m1+m2) ẍ + m2 (l/2)(θ̈ cos θ − θ̇² sin θ) + k x = Q_x
    (m2 l²/3) θ̈ + m2 (l/2) ẍ cos θ + m2 g (l/2) sin θ = Q_θ
    Q_x = F1 − b ẋ + F2,  Q_θ = F2 l cos θ
    """

    @staticmethod
    def mass_matrix(q, p):
        q = np.asarray(q, dtype=float)
        th = q[..., 1]
        m1, m2, l = (np.asarray(p[k], dtype=float) for k in ("m1", "m2", "l"))
        shape = np.broadcast_shapes(th.shape, m1.shape, m2.shape, l.shape)
        M = np.empty(shape + (2, 2))
        M[..., 0, 0] = m1 + m2
        M[..., 0, 1] = M[..., 1, 0] = m2 * l / 2 * np.cos(th)
        M[..., 1, 1] = m2 * l**2 / 3
        return M

    @staticmethod
    def generalized_forces(q, qd, p, u):
        q, qd, u = (np.asarray(a, dtype=float) for a in (q, qd, u))
        F1, F2 = u[..., 0], u[..., 1]
        Qx = F1 - p["b"] * qd[..., 0] + F2
        Qth = F2 * p["l"] * np.cos(q[..., 1])
        return np.stack(np.broadcast_arrays(Qx, Qth), axis=-1)

    @classmethod
    def forcing(cls, q, qd, p, u):
        """Right-hand side f of M q̈ = f."""
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        x, th, thd = q[..., 0], q[..., 1], qd[..., 1]
        m2, l, k, g = p["m2"], p["l"], p["k"], p["g"]
        Q = cls.generalized_forces(q, qd, p, u)
        fx = Q[..., 0] - k * x + m2 * (l / 2) * thd**2 * np.sin(th)
        fth = Q[..., 1] - m2 * g * (l / 2) * np.sin(th)
        return np.stack(np.broadcast_arrays(fx, fth), axis=-1)

    @classmethod
    def accelerations(cls, q, qd, p, u):
        M = cls.mass_matrix(q, p)
        f = cls.forcing(q, qd, p, u)
        return np.linalg.solve(M, f[..., None])[..., 0]

    @staticmethod
    def energy(q, qd, p):
        """T + V by hand: T = ½(m1+m2)ẋ² + ½ m2 l ẋ θ̇ cos θ + ½ (m2 l²/3) θ̇², V = ½ k x² + m2 g (l/2)(1 − cos θ)."""
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        x, th, xd, thd = q[..., 0], q[..., 1], qd[..., 0], qd[..., 1]
        m1, m2, k, l, g = p["m1"], p["m2"], p["k"], p["l"], p["g"]
        T = 0.5 * (m1 + m2) * xd**2 + 0.5 * m2 * l * xd * thd * np.cos(th) + 0.5 * (m2 * l**2 / 3) * thd**2
        V = 0.5 * k * x**2 + m2 * g * (l / 2) * (1 - np.cos(th))
        return T + V

    @staticmethod
    def ode(p, F1=None, F2=None):
        """Scalar first-order right-hand side ``f(t, y)`` for solve_ivp; F1, F2 are callables of t."""
        m1, m2, k, b, l, g = (float(p[n]) for n in PARAM_NAMES)
        a = m1 + m2
        d = m2 * l * l / 3

        def f(t, y):
            x, th, xd, thd = y
            s, c = math.sin(th), math.cos(th)
            u1 = 0.0 if F1 is None else float(F1(t))
            u2 = 0.0 if F2 is None else float(F2(t))
            off = m2 * l / 2 * c
            r1 = u1 - b * xd + u2 - k * x + m2 * l / 2 * thd * thd * s
            r2 = u2 * l * c - m2 * g * l / 2 * s
            det = a * d - off * off
            return [xd, thd, (d * r1 - off * r2) / det, (a * r2 - off * r1) / det]

        return f


def piecewise_ivp(fun, ts, y0, rtol=1e-12, atol=1e-12, method="DOP853"):
    """Integrate with solve_ivp restarting at every sample time (inputs may kink/jump there).

    ``fun(t, y, i)`` receives the index ``i`` of the current interval ``[ts[i], ts[i+1]]``.
    Returns the states at ``ts``, shape ``(len(ts), len(y0))``.
    """
    ts = np.asarray(ts, dtype=float)
    ys = np.empty((ts.size, len(y0)))
    ys[0] = y0
    for i in range(ts.size - 1):
        sol = solve_ivp(lambda t, y, i=i: fun(t, y, i), (ts[i], ts[i + 1]), ys[i], method=method, rtol=rtol, atol=atol)
        assert sol.success, sol.message
        ys[i + 1] = sol.y[:, -1]
    return ys


def smooth_ivp(fun, ts, y0, rtol=1e-12, atol=1e-12, method="DOP853"):
    """One tight solve_ivp over the whole horizon, dense output sampled at ``ts`` (smooth fields)."""
    ts = np.asarray(ts, dtype=float)
    sol = solve_ivp(fun, (ts[0], ts[-1]), np.asarray(y0, dtype=float), method=method, t_eval=ts, rtol=rtol, atol=atol)
    assert sol.success, sol.message
    return sol.y.T


@pytest.fixture(scope="session")
def cart():
    """The flagship model, shared by every module so jit caches keyed on the system are reused."""
    return jaxlag.models.cart_pendulum()


@pytest.fixture(scope="session")
def pend():
    """The damped pendulum (1 DOF), shared across modules for the same reason as ``cart``."""
    return jaxlag.models.damped_pendulum()


@pytest.fixture(scope="session")
def closed_form():
    return CartClosedForm


@pytest.fixture(scope="session")
def ivp():
    """Independent scipy integrators: ``ivp.piecewise(fun(t, y, i), ts, y0)`` and ``ivp.smooth(fun, ts, y0)``."""

    class _IVP:
        piecewise = staticmethod(piecewise_ivp)
        smooth = staticmethod(smooth_ivp)

    return _IVP
