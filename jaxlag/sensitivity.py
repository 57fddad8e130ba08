"""Forward sensitivities of a fixed-step RK4 trajectory by the discrete variational equation.

Contract
--------
:func:`rk4_path` builds ``path(params, y0, t0s, t1s, U) -> ys``: the states after each of the ``N-1``
sample intervals ``[t0s[i], t1s[i]]`` of ``substeps`` classical RK4 steps of ``y' = f(t, y, params, u)``
(``U[i]`` the flat stage-input row of interval ``i``, as in :func:`jaxlag.integrators.rk4_advance`). It
is a ``jax.custom_jvp`` function. Its value is the plain ``lax.scan`` of RK4 steps, bit for bit. Its
JVP is the exact derivative of that discrete map — what ``jax.jvp`` through the scan gives, up to
round-off — computed in another order:

1. the primal scan, recording each step's four stage states (nothing is differentiated in the loop);
2. the vector-field Jacobians ``F = ∂f/∂y`` and ``G = ∂f/∂θ`` at all ``4·(N-1)·substeps`` stage points
   at once, vectorised (no loop), for the parameter leaves ``θ`` that carry a tangent;
3. the RK4 step Jacobian ``[A | B] = ∂y_{k+1}/∂(y_k, θ)`` from the stage Jacobians by the chain rule
   through the stages (``K₁ = [F₁|G₁]``, ``K_j = F_j (E + c_j h K_{j-1}) + [0|G_j]``,
   ``[A|B] = E + h/6 (K₁ + 2K₂ + 2K₃ + K₄)``, ``E = [I|0]``), batched small matrix products;
4. the tangent from the linear recurrence ``δy_{k+1} = A_k δy_k + B_k δθ (+ the data terms)`` by a
   ``lax.scan`` whose body is one 2n×2n matrix product.

Why: ``jax.jacfwd`` through the scan differentiates the loop body; on CPU that body becomes dozens of
tiny kernels per time step (measured 54 against 9 for the primal), and reverse mode through the scan
stores and replays every stage. Here the loop stays the primal one and everything differentiated is
vectorised over time. Measured on the cart-pendulum (1000 steps, 8 directions): residual + Jacobian
11.1 → 3.8 ms, reverse-mode gradient 57 → 2.7 ms (``benchmarks/``).

The rule is linear in the tangents and made of transposable primitives, so reverse mode (``grad``)
works by JAX's transposition of it; it composes with ``vmap`` and with higher-order derivatives
(derivatives of the rule differentiate the primal scan in the ordinary way). Tangents that are
symbolically zero cost nothing: fixed parameters are left out of ``θ``, and the terms for tangents
of the sample times or inputs (rare: differentiating with respect to the data) are formed only when
such tangents exist, by ``jax.jvp`` of each interval's map.

Example
-------
>>> import jax, jax.numpy as jnp
>>> from jaxlag.sensitivity import rk4_path
>>> f = lambda t, y, p, u: -p["a"] * y                   # y' = -a y, y(t) = exp(-a t)
>>> path = rk4_path(f, 1)
>>> ts = jnp.linspace(0.0, 1.0, 101)
>>> g = lambda a: path({"a": a}, jnp.ones(1), ts[:-1], ts[1:], jnp.zeros((100, 0)))[-1, 0]
>>> bool(jnp.allclose(jax.grad(g)(2.0), -jnp.exp(-2.0), rtol=1e-8))     # d/da exp(-a) = -exp(-a)
True
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero
from jax.flatten_util import ravel_pytree

from . import integrators as _int

__all__ = ["rk4_path", "linear_recurrence"]

_C = (0.0, 0.5, 0.5, 1.0)       # RK4 stage nodes; the stage-input slot of each (start, mid, mid, end)
_SLOT = (0, 1, 1, 2)


def _matvec(A, x):
    """``A @ x`` as a broadcast product and a sum over the short axis. XLA on CPU fuses this into
    one loop; a ``dot_general`` of tiny matrices under ``vmap`` becomes a batched matmul call per
    element, measured several times slower for 2n = 4."""
    return jnp.sum(A * jnp.broadcast_to(x[..., None, :], A.shape), axis=-1)


def _matmul(A, B):
    """``A @ B`` for small trailing matrices, by broadcasting (see :func:`_matvec`)."""
    return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)


def linear_recurrence(A, c, x0):
    """States ``x_1 … x_N`` of ``x_{i+1} = A_i x_i + c_i`` from ``x_0``: ``A`` ``(N, n, n)``,
    ``c`` ``(N, n)``, ``x0`` ``(n,)``.

    A sequential ``lax.scan`` with one small matrix-vector product per step: measured faster on CPU
    than the parallel prefix ``lax.associative_scan`` (0.40 against 0.49 ms for 1000 steps and 8
    tangents) and much cheaper to compile."""
    def body(x, Ac):
        Ai, ci = Ac
        x = _matvec(Ai, x) + ci
        return x, x

    _, xs = jax.lax.scan(body, x0, (A, c))
    return xs


def _stages(rhs, params, t, y, h, u):
    """One RK4 step with the same arithmetic as :func:`jaxlag.integrators.rk4_step`, also returning
    the four stage states ``(4, n)``."""
    u0, um, u1 = u
    k1 = rhs(t, y, params, u0)
    y2 = y + (0.5 * h) * k1
    k2 = rhs(t + 0.5 * h, y2, params, um)
    y3 = y + (0.5 * h) * k2
    k3 = rhs(t + 0.5 * h, y3, params, um)
    y4 = y + h * k3
    k4 = rhs(t + h, y4, params, u1)
    return y + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4), jnp.stack([y, y2, y3, y4])


def rk4_path(rhs, substeps: int, *, jac_rhs=None, second_order: int = 0):
    """``path(params, y0, t0s, t1s, U) -> ys`` for ``y' = rhs(t, y, params, u)`` with ``substeps`` RK4
    steps per interval and a custom forward-mode derivative (see the module docstring).

    ``jac_rhs``: the same vector field, evaluated where its Jacobians are formed (default ``rhs``);
    jaxlag passes its fast-trig variant, which vectorises over the stage points. ``second_order=n``
    declares the first-order form of a second-order system, ``f = (y[n:], a(t, y))``: only ``∂a`` is
    then formed, by reverse mode (``n`` adjoints; measured 1.5–2× cheaper than ``2n`` tangents).
    """
    substeps = int(substeps)
    jac_rhs = rhs if jac_rhs is None else jac_rhs
    n2 = int(second_order)

    def advance(params, y, t0, t1, Ui):
        return _int.rk4_advance(lambda t, y_, u: rhs(t, y_, params, u), t0, t1, y, substeps, Ui)

    def scan_path(params, y0, t0s, t1s, U):
        def body(y, xs):
            y = advance(params, y, *xs)
            return y, y

        _, ys = jax.lax.scan(body, y0, (t0s, t1s, U))
        return ys

    path = jax.custom_jvp(scan_path)

    def recorded(params, y0, t0s, t1s, U):
        """The primal scan, also returning every stage state ``(N-1, substeps, 4, n)``."""
        m = U.shape[1] // (3 * substeps)

        def body(y, xs):
            t0, t1, Ui = xs
            h = (t1 - t0) / substeps
            rec = []
            for k in range(substeps):
                b = 3 * m * k
                u = (Ui[b:b + m], Ui[b + m:b + 2 * m], Ui[b + 2 * m:b + 3 * m])
                y, st = _stages(rhs, params, t0 + k * h, y, h, u)
                rec.append(st)
            return y, (y, jnp.stack(rec))

        _, (ys, stages) = jax.lax.scan(body, y0, (t0s, t1s, U))
        return ys, stages

    def rule(primals, tangents):
        params, y0, t0s, t1s, U = primals
        dparams, dy0, dt0s, dt1s, dU = tangents
        ys, stages = recorded(params, y0, t0s, t1s, U)
        n_int, ns = ys.shape
        dtype = ys.dtype

        # the parameter leaves that carry a tangent (static structure)
        leaves, treedef = jax.tree_util.tree_flatten(params)
        dleaves = treedef.flatten_up_to(dparams)
        live = [i for i, d in enumerate(dleaves) if not isinstance(d, SymbolicZero)]
        theta, unravel = ravel_pytree([leaves[i] for i in live])
        P = theta.shape[0]

        def with_theta(th):
            new = list(leaves)
            for i, v in zip(live, unravel(th), strict=True):
                new[i] = v
            return jax.tree_util.tree_unflatten(treedef, new)

        # stage times and inputs, (N-1, substeps, 4) and (N-1, substeps, 4, m)
        m = U.shape[1] // (3 * substeps)
        h = (t1s - t0s) / substeps
        k = jnp.arange(substeps, dtype=dtype)
        c = jnp.asarray(_C, dtype)
        t_st = (t0s[:, None] + k[None, :] * h[:, None])[:, :, None] + c[None, None, :] * h[:, None, None]
        U3 = U.reshape(n_int, substeps, 3, m)
        u_st = U3[:, :, jnp.asarray(_SLOT), :]

        def field_jac(t, y, u):
            if not n2:
                return jax.jacfwd(lambda y_, th: jac_rhs(t, y_, with_theta(th), u), argnums=(0, 1))(y, theta)
            Fa, Ga = jax.jacrev(lambda y_, th: jac_rhs(t, y_, with_theta(th), u)[n2:], argnums=(0, 1))(y, theta)
            top = jnp.concatenate([jnp.zeros((n2, ns - n2), dtype), jnp.eye(n2, dtype=dtype)], axis=1)
            return (jnp.concatenate([top, Fa], axis=0),
                    jnp.concatenate([jnp.zeros((n2, P), dtype), Ga.reshape(ns - n2, P)], axis=0))

        flat = lambda a: a.reshape((n_int * substeps * 4,) + a.shape[3:])
        F, G = jax.vmap(field_jac)(flat(t_st), flat(stages), flat(u_st))
        F = F.reshape(n_int, substeps, 4, ns, ns)
        G = G.reshape(n_int, substeps, 4, ns, P)

        # chain rule through the stages: K_j = F_j (E + a_j h K_{j-1}) + [0 | G_j]
        hh = h[:, None, None, None]
        eye = jnp.eye(ns, dtype=dtype)
        E = jnp.broadcast_to(jnp.concatenate([eye, jnp.zeros((ns, P), dtype)], axis=1),
                             (n_int, substeps, ns, ns + P))
        K = jnp.concatenate([F[:, :, 0], G[:, :, 0]], axis=-1)
        total = K
        for j, (a, w) in enumerate(((0.5, 2.0), (0.5, 2.0), (1.0, 1.0)), start=1):
            K = _matmul(F[:, :, j], E + (a * hh) * K)
            K = K.at[..., ns:].add(G[:, :, j])
            total = total + w * K
        Phi = E + (hh / 6.0) * total                      # (N-1, substeps, ns, ns + P)
        A = Phi[..., :ns].reshape(-1, ns, ns)
        B = Phi[..., ns:]
        if P:
            dtheta, _ = ravel_pytree([dleaves[i] for i in live])
            cvec = _matvec(B, dtheta.astype(dtype))
        else:
            cvec = jnp.zeros((n_int, substeps, ns), dtype)

        data = [(j, d) for j, d in ((2, dt0s), (3, dt1s), (4, dU)) if not isinstance(d, SymbolicZero)]
        if data:
            # tangents of the sample times / inputs: jvp of each interval's map, added at its last substep
            y_start = jnp.concatenate([y0[None], ys[:-1]], axis=0)

            def data_term(y, t0, t1, Ui, *ds):
                args = [params, y, t0, t1, Ui]

                def g(*vals):
                    a = list(args)
                    for (j, _), v in zip(data, vals, strict=True):
                        a[j] = v
                    return advance(*a)

                return jax.jvp(g, [args[j] for j, _ in data], list(ds))[1]

            extra = jax.vmap(data_term)(y_start, t0s, t1s, U, *[d for _, d in data])
            cvec = cvec.at[:, -1].add(extra)

        x0 = jnp.zeros_like(y0) if isinstance(dy0, SymbolicZero) else dy0
        xs = linear_recurrence(A, cvec.reshape(-1, ns), x0)
        return ys, xs.reshape(n_int, substeps, ns)[:, -1]

    path.defjvp(rule, symbolic_zeros=True)
    return path
