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
   at once, vectorised (no loop), for the parameter leaves ``θ`` that carry a tangent (for a
   second-order system only ``∂a`` of the accelerations, by reverse mode);
3. the RK4 step Jacobian ``[A | B] = ∂y_{k+1}/∂(y_k, θ)`` from the stage Jacobians by the chain rule
   through the stages (``K₁ = [F₁|G₁]``, ``K_j = F_j (E + c_j h K_{j-1}) + [0|G_j]``,
   ``[A|B] = E + h/6 (K₁ + 2K₂ + 2K₃ + K₄)``, ``E = [I|0]``), batched small matrix products;
4. the tangent from the linear recurrence ``δy_{k+1} = A_k δy_k + B_k δθ (+ the data terms)`` by a
   ``lax.scan`` whose body is one 2n×2n matrix product.

Why: ``jax.jacfwd`` through the scan differentiates the loop body; on CPU that body becomes dozens of
tiny kernels per time step (measured 54 against 9 for the primal), and reverse mode through the scan
stores and replays every stage. Here the loop stays the primal one and everything differentiated is
vectorised over time, in struct-of-arrays form (each Jacobian entry one array over the stage points).
Measured on the cart-pendulum (1000 steps, 4 parameters and the initial state), CPU time in one
process: residual 0.82 ms, residual + Jacobian 1.6 ms against 6.9 ms for ``jacfwd`` through the scan;
reverse-mode gradient 1.9 ms against 57 ms. Under a large ``vmap`` the differentiated scan is already
amortised over the batch and is faster (``sensitivity="autodiff"`` in :func:`jaxlag.simulate_core`).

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

import functools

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
    one loop; a ``dot_general`` of tiny matrices becomes a matmul call per element (measured 3.5x
    slower for the recurrence below with 2n = 4 and 8 tangents)."""
    return jnp.sum(A * jnp.broadcast_to(x[..., None, :], A.shape), axis=-1)


# Small matrices as nested lists whose entries are Python floats (structural constants, folded here)
# or arrays over the stage points: the chain rule becomes fused element-wise arithmetic.
def _mul(a, b):
    if isinstance(a, float) and isinstance(b, float):
        return a * b
    if isinstance(a, float):
        return 0.0 if a == 0.0 else (b if a == 1.0 else a * b)
    if isinstance(b, float):
        return 0.0 if b == 0.0 else (a if b == 1.0 else a * b)
    return a * b


def _plus(a, b):
    if isinstance(a, float) and a == 0.0:
        return b
    if isinstance(b, float) and b == 0.0:
        return a
    return a + b


def _mm(A, B):
    out = []
    for row in A:
        new = []
        for j in range(len(B[0])):
            acc = 0.0
            for k, a in enumerate(row):
                acc = _plus(acc, _mul(a, B[k][j]))
            new.append(acc)
        out.append(new)
    return out


def _add(A, B):
    return [[_plus(a, b) for a, b in zip(ra, rb, strict=True)] for ra, rb in zip(A, B, strict=True)]


def _axpy(s, X, Y=None):
    """``s·X + Y`` entry-wise (``s`` a scalar or an array over the points)."""
    sx = [[_mul(x, s) if not isinstance(s, float) else _mul(s, x) for x in row] for row in X]
    return sx if Y is None else _add(sx, Y)


def _stack(X, L, dtype):
    """Nested list -> array ``(L, rows, cols)``."""
    rows = [jnp.stack([jnp.broadcast_to(jnp.asarray(e, dtype), (L,)) for e in row], axis=-1) for row in X]
    return jnp.stack(rows, axis=-2)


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

    def rule(rebuild, primals, tangents):
        p, y0, t0s, t1s, U = primals
        dparams, dy0, dt0s, dt1s, dU = tangents
        params = rebuild(p)
        ys, stages = recorded(params, y0, t0s, t1s, U)
        n_int, ns = ys.shape
        dtype = ys.dtype

        # the parameter leaves that carry a tangent (static structure)
        leaves, treedef = jax.tree_util.tree_flatten(p)
        dleaves = treedef.flatten_up_to(dparams)
        live = [i for i, d in enumerate(dleaves) if not isinstance(d, SymbolicZero)]
        theta, unravel = ravel_pytree([leaves[i] for i in live])
        P = theta.shape[0]

        def with_theta(th):
            new = list(leaves)
            for i, v in zip(live, unravel(th), strict=True):
                new[i] = v
            return rebuild(jax.tree_util.tree_unflatten(treedef, new))

        # stage points in stage-major order, index s·L + l for stage s of substep l (L = (N-1)·substeps)
        m = U.shape[1] // (3 * substeps)
        L = n_int * substeps
        h = (t1s - t0s) / substeps
        k = jnp.arange(substeps, dtype=dtype)
        t_sub = (t0s[:, None] + k[None, :] * h[:, None]).reshape(L)
        h_sub = jnp.repeat(h, substeps)
        t_st = jnp.concatenate([t_sub + cj * h_sub for cj in _C])
        y_st = jnp.transpose(stages, (2, 0, 1, 3)).reshape(4 * L, ns)
        U3 = U.reshape(L, 3, m)
        u_st = jnp.concatenate([U3[:, j] for j in _SLOT])

        def field_jac(t, y, u):
            f = lambda y_, th: jac_rhs(t, y_, with_theta(th), u)
            if n2:
                return jax.jacrev(lambda y_, th: f(y_, th)[n2:], argnums=(0, 1))(y, theta)
            return jax.jacfwd(f, argnums=(0, 1))(y, theta)

        # struct of arrays: every Jacobian entry is one array over the stage points (measured ~10x
        # faster for the chain rule below than (points, i, j) blocks, whose minor axis has length 2n)
        Fj, Gj = jax.vmap(field_jac, out_axes=-1)(t_st, y_st, u_st)
        Fj = Fj.reshape(Fj.shape[:2] + (4, L))
        Gj = Gj.reshape((Fj.shape[0], P, 4, L))
        rows0 = [[1.0 if c_ == r + n2 else 0.0 for c_ in range(ns)] for r in range(n2)]

        def F_(st):
            return rows0 + [[Fj[r, c_, st] for c_ in range(ns)] for r in range(Fj.shape[0])]

        def G_(st):
            return [[0.0] * P for _ in range(n2)] + [[Gj[r, p, st] for p in range(P)] for r in range(Gj.shape[0])]

        # chain rule through the stages: K_j = F_j (E + a_j h K_{j-1}) + [0 | G_j], E = [I | 0]
        eye = [[1.0 if r == c_ else 0.0 for c_ in range(ns)] for r in range(ns)]
        KA, KB = F_(0), G_(0)
        tA, tB = KA, KB
        for j, (a, w) in enumerate(((0.5, 2.0), (0.5, 2.0), (1.0, 1.0)), start=1):
            Fs = F_(j)
            KA = _mm(Fs, _axpy(a * h_sub, KA, eye))
            KB = _add(_mm(Fs, _axpy(a * h_sub, KB)), G_(j))
            tA, tB = _axpy(w, KA, tA), _axpy(w, KB, tB)
        A = _stack(_axpy(h_sub / 6.0, tA, eye), L, dtype)          # (L, ns, ns)
        if P:
            dtheta, _ = ravel_pytree([dleaves[i] for i in live])
            dtheta = dtheta.astype(dtype)
            Bd = [functools.reduce(_plus, [_mul(e, dtheta[p]) for p, e in enumerate(row)], 0.0)
                  for row in _axpy(h_sub / 6.0, tB)]
            cvec = _stack([Bd], L, dtype)[:, 0, :].reshape(n_int, substeps, ns)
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

    def make(rebuild):
        core = jax.custom_jvp(lambda p, *args: scan_path(rebuild(p), *args))
        core.defjvp(lambda primals, tangents: rule(rebuild, primals, tangents), symbolic_zeros=True)
        return core

    shared = make(lambda p: p)

    def path(params, y0, t0s, t1s, U):
        leaves, treedef = jax.tree_util.tree_flatten(params)
        const = [not isinstance(leaf, jax.core.Tracer) for leaf in leaves]
        if not any(const):
            return shared(params, y0, t0s, t1s, U)
        # concrete parameter values stay constants of the vector field, where the scalarizer folds them
        # (measured 2.5x for one trajectory of the cart-pendulum with constant parameters)
        traced = [leaf for leaf, c in zip(leaves, const, strict=True) if not c]

        def rebuild(tr):
            it = iter(tr)
            return jax.tree_util.tree_unflatten(treedef, [leaf if c else next(it)
                                                          for leaf, c in zip(leaves, const, strict=True)])

        return make(rebuild)(traced, y0, t0s, t1s, U)

    return path
