"""Forward sensitivities of a fixed-step RK4 trajectory by the discrete variational equation.

Contract
--------
:func:`rk4_path` builds ``path(params, y0, t0s, t1s, U) -> ys``: the states after each of the ``N-1``
sample intervals ``[t0s[i], t1s[i]]`` of ``substeps`` classical RK4 steps of ``y' = f(t, y, params, u)``
(``U[i]`` the flat stage-input row of interval ``i``, as in :func:`jaxlag.integrators.rk4_advance`). It
is a ``jax.custom_jvp`` function. Its value is the plain ``lax.scan`` of RK4 steps, bit for bit (for a
vector field above ``STAGE_LOOP_MIN_EQUATIONS``, one loop over all RK4 stages with the same arithmetic:
equal to round-off, and one copy of the field in the compiled loop instead of ``4·substeps``). Its
JVP is the exact derivative of that discrete map — what ``jax.jvp`` through the scan gives, up to
round-off — computed in another order:

1. the primal scan, recording each step's four stage states (nothing is differentiated in the loop);
2. the vector-field Jacobians ``F = ∂f/∂y`` and ``G = ∂f/∂θ`` at all ``4·(N-1)·substeps`` stage points,
   vectorised over the points of each stage, for the parameter leaves ``θ`` that carry a tangent (for
   a second-order system only ``∂a`` of the accelerations), by reverse mode on scalar inputs and
   outputs, scalarized: every entry is one array over the points (for a vector field above
   ``ROW_LOOP_MIN_EQUATIONS``, one row per iteration of a loop over stages and rows, which XLA compiles
   2–3× faster: ``jaxlag/_jaxpr/README.md``, "Speed");
3. the RK4 step Jacobian ``[A | B] = ∂y_{k+1}/∂(y_k, θ)`` from the stage Jacobians by the chain rule
   through the stages (``K₁ = [F₁|G₁]``, ``K_j = F_j (E + c_j h K_{j-1}) + [0|G_j]``,
   ``[A|B] = E + h/6 (K₁ + 2K₂ + 2K₃ + K₄)``, ``E = [I|0]``), vectorised over the points: by a short
   scan over the stages (``step_jacobians="loop"``, a compact program) or entry by entry in one fused
   expression (``"fused"``, faster under ``vmap``);
4. the sensitivity matrices ``S_k = ∂y_k/∂(θ, y0)`` from ``S_{k+1} = A_k S_k + [B_k | 0]``,
   ``S_0 = [0 | I]``, by a ``lax.scan`` with one small fused kernel per step. They depend on the primals only, so
   under ``jacfwd`` (a ``vmap`` over tangent directions) they are formed once; each direction is the
   contraction ``δy_k = S_k (δθ, δy0)`` (plus, for tangents of the data, a tangent recurrence).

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

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero
from jax.flatten_util import ravel_pytree

from . import integrators as _int

__all__ = ["rk4_path", "linear_recurrence"]

_C = (0.0, 0.5, 0.5, 1.0)  # RK4 stage nodes; the stage-input slot of each (start, mid, mid, end)
_SLOT = (0, 1, 1, 2)


def _matvec(A, x):
    """``A @ x`` as a broadcast product and a sum over the short axis. XLA on CPU fuses this into
    one loop; a ``dot_general`` of tiny matrices becomes a matmul call per element (measured 3.5x
    slower for the recurrence below with 2n = 4 and 8 tangents)."""
    return jnp.sum(A * jnp.broadcast_to(x[..., None, :], A.shape), axis=-1)


# Small matrices as nested lists whose entries are Python floats (structural constants, folded here)
# or arrays over the stage points: the fused chain rule becomes element-wise arithmetic.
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


_STAGE_COEF = ((0.5, 2.0), (0.5, 2.0), (1.0, 1.0))  # (c_j, weight) of RK4 stages 2-4


def _step_jacobians(KF, h, ns: int, n2: int, fused: bool = False):
    """The RK4 step Jacobians ``[A_l | B_l] = ∂y_{l+1}/∂(y_l, θ)`` ``(L, ns, ns+P)`` from the field
    Jacobians ``KF`` ``(4, n_rows, ns+P, L)`` (stage, output row, ``[∂f/∂y | ∂f/∂θ]`` column, point;
    the rows are ``f[n2:]``, the first ``n2`` rows of a second-order system being ``[0 I | 0]``) and the
    step sizes ``h`` ``(L,)``, by the chain rule through the stages:
    ``K₁ = [F₁|G₁]``, ``K_j = F_j (E + c_j h K_{j-1}) + [0|G_j]``, ``[A|B] = E + h/6 (K₁ + 2K₂ + 2K₃ + K₄)``,
    ``E = [I|0]``.

    ``fused=False``: one ``lax.scan`` over the three later stages, carrying ``K`` and the weighted sum as
    ``(ns, ns+P, L)`` arrays; the loop boundary materialises each stage's ``K``. ``fused=True``: one
    unrolled expression per entry (structural zeros and ones folded), which XLA fuses into a single
    kernel that recomputes the shared chain for every entry: about 30 fused computations of ~120
    operations for the cart-pendulum. Measured on the benchmark fit (interleaved, one process): the
    loop compiles 0.3–0.4 s faster and runs as fast for one trajectory, while under a ``vmap`` of 4
    its ``(4, ns, ns+P, L)`` carries leave the cache and a residual + Jacobian evaluation is 13 %
    slower, so batched fits use ``fused=True``."""
    n_rows, C, L = KF.shape[1], KF.shape[2], KF.shape[3]
    if fused:
        P = C - ns
        dtype = KF.dtype
        F_ = lambda st: (
            [[1.0 if c == r + n2 else 0.0 for c in range(ns)] for r in range(n2)]
            + [[KF[st, r, c] for c in range(ns)] for r in range(n_rows)]
        )
        G_ = lambda st: [[0.0] * P for _ in range(n2)] + [[KF[st, r, ns + p] for p in range(P)] for r in range(n_rows)]
        eye = [[1.0 if r == c else 0.0 for c in range(ns)] for r in range(ns)]
        KA, KB = F_(0), G_(0)
        tA, tB = KA, KB
        for j, (c, w) in enumerate(_STAGE_COEF, start=1):
            Fs = F_(j)
            KA = _mm(Fs, _axpy(c * h, KA, eye))
            KB = _add(_mm(Fs, _axpy(c * h, KB)), G_(j))
            tA, tB = _axpy(w, KA, tA), _axpy(w, KB, tB)
        A, Bm = _axpy(h / 6.0, tA, eye), _axpy(h / 6.0, tB)
        # one stack of all entries (nested stacks of rows were 10 % slower under vmap)
        flat = [jnp.broadcast_to(jnp.asarray(e, dtype), (L,)) for r in range(ns) for e in (*A[r], *Bm[r])]
        return jnp.stack(flat, axis=-1).reshape(L, ns, C)

    E = jnp.eye(ns, C, dtype=KF.dtype)[:, :, None]  # [I | 0]
    hb = h[None, None, :]

    def body(carry, x):
        K, T = carry
        Fr, c, w = x
        M = E + (c * hb) * K  # (ns, C, L)
        new = sum(Fr[:, k, None, :] * M[None, k] for k in range(ns))  # F_j rows · M, unrolled
        new = new + jnp.concatenate([jnp.zeros((n_rows, ns, L), KF.dtype), Fr[:, ns:]], axis=1)
        K = jnp.concatenate([M[n2:ns], new]) if n2 else new  # rows [0 I | 0] · M = M[n2:]
        return (K, T + w * K), None

    K1 = jnp.concatenate([jnp.broadcast_to(E[n2:ns], (n2, C, L)), KF[0]]) if n2 else KF[0]
    coef = jnp.asarray(_STAGE_COEF, KF.dtype)
    (_, T), _ = jax.lax.scan(body, (K1, K1), (KF[1:], coef[:, 0], coef[:, 1]))
    return jnp.transpose(E + (hb / 6.0) * T, (2, 0, 1))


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


def _soa_field_jacobian(jac_rhs, with_theta, ns: int, n2: int, dtype):
    """``jac(t, ys, ths, us) -> [(∂f_r/∂y_c for c), (∂f_r/∂θ_p for p)] for each output row r`` at one
    point, with the state, parameters and inputs given as separate scalars and every entry returned as
    its own scalar (rows ``r`` are the accelerations ``f[n2:]`` of a second-order system, else all of
    ``f``), by reverse mode, one pullback per row, and scalarized as a whole.

    Why scalars: ``vmap``-ed over the stage points, the Jacobian of a vector field taking a ``(ns,)``
    state slices its input columns and stacks its outputs; reverse mode turns every slice into a pad
    and every stack into slices, and XLA spent about half of a batched residual + Jacobian evaluation
    moving these blocks (pads, transposes, copies; measured in a profile of 8 vmapped evaluations).
    With scalar inputs and outputs the whole program is element-wise arithmetic on arrays over the
    points, and the scalarizer folds the one-hot cotangents."""
    from .scalarize import scalarize

    def acc(t, ys, ths, us):
        y = jnp.stack(ys)
        u = jnp.stack(us) if us else jnp.zeros((0,), dtype)
        f = jac_rhs(t, y, with_theta(jnp.stack(ths) if ths else jnp.zeros((0,), dtype)), u)
        return tuple(f[i] for i in range(n2, ns))

    def jac(t, ys, ths, us):
        outs, pullback = jax.vjp(lambda ys_, ths_: acc(t, ys_, ths_, us), ys, ths)
        return [
            pullback(tuple(jnp.ones_like(o) if j == i else jnp.zeros_like(o) for j, o in enumerate(outs)))
            for i in range(len(outs))
        ]

    return scalarize(jac)


def _soa_jacobian_row(jac_rhs, with_theta, ns: int, n2: int, dtype):
    """One row of :func:`_soa_field_jacobian` per call: ``row(t, ys, ths, us, cts) -> (∂(cts·f)/∂y_c for c),
    (∂(cts·f)/∂θ_p for p)``, the pullback of the cotangent ``cts`` (a one-hot row selector, given as
    scalars that the scalarizer cannot fold), scalarized.

    Why: XLA duplicates cheap element-wise producers into every fusion that consumes them, so the
    ``n_rows·(ns+P)`` entries of the whole Jacobian as separate outputs of one program each re-derived
    most of it (the three-arm chain: 1805 equations became 11 300 lines of optimized HLO and 20 s of
    XLA time on the loaded machine). One row per loop iteration is one reverse sweep with ``ns+P``
    outputs: 5 000 lines, 8 s, and it ran faster too (0.91 against 1.32 ms at 800 points)."""
    from .scalarize import scalarize

    def acc(t, ys, ths, us):
        y = jnp.stack(ys)
        u = jnp.stack(us) if us else jnp.zeros((0,), dtype)
        f = jac_rhs(t, y, with_theta(jnp.stack(ths) if ths else jnp.zeros((0,), dtype)), u)
        return tuple(f[i] for i in range(n2, ns))

    def row(t, ys, ths, us, cts):
        _, pullback = jax.vjp(lambda ys_, ths_: acc(t, ys_, ths_, us), ys, ths)
        return pullback(tuple(cts))

    return scalarize(row)


#: Vector fields of more scalar equations than this get their field Jacobians one row per loop
#: iteration (:func:`_soa_jacobian_row`) instead of all rows in one program (:func:`_soa_field_jacobian`);
#: ``None``: never. See ``jaxlag/_jaxpr/README.md`` ("Speed") for the measured crossover.
ROW_LOOP_MIN_EQUATIONS: int | None = 150


def _use_row_loop(rhs, params, y0, t0s, U, substeps: int) -> bool:
    limit = ROW_LOOP_MIN_EQUATIONS
    return limit is not None and _field_size(rhs, params, y0, t0s, U, substeps) > limit


def _sensitivity_matrices(AB, ns: int, P: int, y0_live: bool, L: int, dtype):
    """``S`` ``(L, ns, Q)`` from ``S_{l+1} = A_l S_l + [B_l | 0]``, ``S_0 = [0 | I]`` (the identity block
    only when the initial state carries a tangent; ``Q = P (+ ns)``); ``AB = [A | B]`` ``(L, ns, ns+P)``.

    One ``lax.scan`` carrying ``S_l`` as one ``(ns, Q)`` array, its body one fused kernel (the carry as
    ``ns·Q`` separate scalars was ``ns·Q`` kernels: 33 for the cart-pendulum, 0.2 s of XLA compile for
    the benchmark fit, with no faster run, alone or under ``vmap``). It takes one
    ``(L, ns·(ns+P))`` array and gives one ``(L, ns·Q)`` array: under ``vmap``, scan moves the batch axis
    of every sequence, and 32 separate ones were 32 copies each way (~20 % of a batched evaluation)."""
    Q = P + (ns if y0_live else 0)
    C = ns + P
    S0 = jnp.eye(ns, Q, P, dtype=dtype)  # [0 | I]

    def body(S, x):
        x = x.reshape(ns, C)
        new = sum(x[:, c, None] * S[c][None, :] for c in range(ns))  # A_l S_l, unrolled
        if P:
            new = new + jnp.pad(x[:, ns:], ((0, 0), (0, Q - P)))  # + [B_l | 0]
        return new, new

    _, out = jax.lax.scan(body, S0, AB.reshape(L, ns * C), length=L)
    return out.reshape(-1, ns, Q)


#: A vector field of more scalar equations than this is integrated by a loop over the RK4 stages
#: (:func:`_stage_loop`) instead of unrolled steps: XLA then compiles one copy of the field instead of
#: ``4·substeps``. Smaller fields (the cart-pendulum's 104, the DFKI pendulum's 107) keep the unrolled
#: steps, bit for bit. See ``jaxlag/_jaxpr/README.md`` ("Speed"). ``None`` disables the loop.
STAGE_LOOP_MIN_EQUATIONS: int | None = 300


def _field_size(rhs, params, y0, t0s, U, substeps: int) -> int:
    """Equations of one evaluation of ``rhs`` at these argument shapes (a trace, no computation)."""
    m = U.shape[1] // (3 * substeps)
    spec = lambda x: jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x))
    args = (spec(t0s[0]), spec(y0), jax.tree_util.tree_map(spec, params), jax.ShapeDtypeStruct((m,), U.dtype))
    return len(jax.make_jaxpr(rhs)(*args).jaxpr.eqns)


def _use_stage_loop(rhs, params, y0, t0s, U, substeps: int) -> bool:
    limit = STAGE_LOOP_MIN_EQUATIONS
    return limit is not None and _field_size(rhs, params, y0, t0s, U, substeps) > limit


def _stage_loop(rhs, params, y0, t0s, t1s, U, substeps: int):
    """RK4 over every sample interval with ``rhs`` evaluated once per iteration of one loop over all the
    stages (``4·substeps`` iterations per interval), the same arithmetic as
    :func:`jaxlag.integrators.rk4_step` operation by operation (stage state ``y + (c·h)·k``, end
    ``y + (h/6)·(k₁ + 2(k₂ + k₃) + k₄)``), the stage's role selected by its index. Returns the states
    after each interval ``(N-1, ns)`` and every stage state ``(N-1, substeps, 4, ns)``.

    Why: unrolled, a step of a large vector field is ``4·substeps`` copies of it in the loop body, and
    XLA's compile time grows with the copies (the three-arm chain's fit: 8 copies of 345 equations).
    """
    n_int, ns = t0s.shape[0], y0.shape[0]
    m = U.shape[1] // (3 * substeps)
    h = (t1s - t0s) / substeps
    k = jnp.arange(substeps, dtype=t0s.dtype)
    t_sub = t0s[:, None] + k[None, :] * h[:, None]  # t0 + k·h, as rk4_advance forms it
    h_sub = jnp.broadcast_to(h[:, None], t_sub.shape)
    t_st = jnp.stack([t_sub, t_sub + 0.5 * h_sub, t_sub + 0.5 * h_sub, t_sub + h_sub], axis=-1).reshape(-1)
    h_st = jnp.repeat(h_sub.reshape(-1), 4)
    if m:
        u_st = U.reshape(n_int, substeps, 3, m)[:, :, jnp.asarray(_SLOT), :].reshape(-1, m)
    else:
        u_st = jnp.zeros((4 * n_int * substeps, 0), U.dtype)
    role = jnp.tile(jnp.arange(4, dtype=jnp.int32), n_int * substeps)

    def body(c, x):
        y, y_in, k1, k23 = c
        t, hh, u, j = x
        kj = rhs(t, y_in, params, u)
        end = y + (hh / 6.0) * (k1 + 2.0 * k23 + kj)  # used at stage 4 only, where k23 = k₂ + k₃
        nxt = y + jnp.where(j == 2, hh, 0.5 * hh) * kj
        last = j == 3
        y_new = jnp.where(last, end, y)
        carry = (
            y_new,
            jnp.where(last, end, nxt),
            jnp.where(j == 0, kj, k1),
            jnp.where(j == 1, kj, jnp.where(j == 2, k23 + kj, k23)),
        )
        return carry, (y_in, y_new)

    z = jnp.zeros_like(y0)
    _, (st, yy) = jax.lax.scan(body, (y0, y0, z, z), (t_st, h_st, u_st, role))
    ys = yy.reshape(n_int, 4 * substeps, ns)[:, -1]
    return ys, st.reshape(n_int, substeps, 4, ns)


def rk4_path(
    rhs, substeps: int, *, jac_rhs=None, second_order: int = 0, step_jacobians: str = "loop", scalar_state: bool = False
):
    """``path(params, y0, t0s, t1s, U) -> ys`` for ``y' = rhs(t, y, params, u)`` with ``substeps`` RK4
    steps per interval and a custom forward-mode derivative (see the module docstring).

    ``jac_rhs``: the same vector field, evaluated where its Jacobians are formed (default ``rhs``);
    jaxlag passes its fast-trig variant, which vectorises over the stage points. ``second_order=n``
    declares the first-order form of a second-order system, ``f = (y[n:], a(t, y))``: only ``∂a`` is
    then formed, by reverse mode (``n`` adjoints; measured 1.5–2× cheaper than ``2n`` tangents).

    ``step_jacobians``: ``"loop"`` (default) or ``"fused"``, how the chain rule through the stages is
    laid out (see :func:`_step_jacobians`): ``"fused"`` runs faster under a ``vmap`` of several
    trajectories and compiles slower.

    ``scalar_state``: the primal scan carries the state as ``ns`` separate scalars and runs the RK4
    stages component by component (same arithmetic), so that under ``vmap`` every component is one
    contiguous ``(B,)`` array. With a vectorisable vector field (jaxlag's fast trig) this runs faster;
    with libm ``sin``/``cos`` XLA duplicates the trig calls into each component's kernel and it runs
    slower (measured; ``identification/BATCH.md``).
    """
    if step_jacobians not in ("loop", "fused"):
        raise ValueError(f"step_jacobians must be 'loop' or 'fused', got {step_jacobians!r}")
    fused = step_jacobians == "fused"
    substeps = int(substeps)
    jac_rhs = rhs if jac_rhs is None else jac_rhs
    n2 = int(second_order)

    def advance(params, y, t0, t1, Ui):
        return _int.rk4_advance(lambda t, y_, u: rhs(t, y_, params, u), t0, t1, y, substeps, Ui)

    def advance_soa(params, yt, t0, t1, Ui):
        """``advance`` on the state as a tuple of scalars, with the RK4 arithmetic component by component
        (the same operations as :func:`jaxlag.integrators.rk4_step`, so the same bits)."""
        if substeps > 4:  # rk4_advance's fori_loop over substeps
            y = advance(params, jnp.stack(yt), t0, t1, Ui)
            return tuple(y[i] for i in range(y.shape[0]))
        n_y = len(yt)
        f = lambda t, y_, u: (lambda k: tuple(k[i] for i in range(n_y)))(rhs(t, jnp.stack(y_), params, u))
        axpy = lambda y_, c, k_: tuple(a + c * b for a, b in zip(y_, k_, strict=True))
        h = (t1 - t0) / substeps
        m = Ui.shape[0] // (3 * substeps)
        for j in range(substeps):
            b = 3 * m * j
            u0, um, u1 = Ui[b : b + m], Ui[b + m : b + 2 * m], Ui[b + 2 * m : b + 3 * m]
            t = t0 + j * h
            k1 = f(t, yt, u0)
            k2 = f(t + 0.5 * h, axpy(yt, 0.5 * h, k1), um)
            k3 = f(t + 0.5 * h, axpy(yt, 0.5 * h, k2), um)
            k4 = f(t + h, axpy(yt, h, k3), u1)
            yt = tuple(
                y_ + (h / 6.0) * (a + 2.0 * (b_ + c) + d) for y_, a, b_, c, d in zip(yt, k1, k2, k3, k4, strict=True)
            )
        return yt

    def scan_path(params, y0, t0s, t1s, U):
        if _use_stage_loop(rhs, params, y0, t0s, U, substeps):
            return _stage_loop(rhs, params, y0, t0s, t1s, U, substeps)[0]
        if not scalar_state:

            def body(y, xs):
                y = advance(params, y, *xs)
                return y, y

            _, ys = jax.lax.scan(body, y0, (t0s, t1s, U))
            return ys

        # the state as separate scalars and the RK4 stages component by component: under vmap every
        # component is one contiguous (B,) array (struct of arrays), where a (ns,) state becomes a
        # (B, ns) carry and (ns, B) stage arrays (identification/BATCH.md)
        def body_s(yt, xs):
            yt = advance_soa(params, yt, *xs)
            return yt, yt

        _, ys = jax.lax.scan(body_s, tuple(y0[i] for i in range(y0.shape[0])), (t0s, t1s, U))
        return jnp.stack(ys, axis=-1)

    def recorded(params, y0, t0s, t1s, U):
        """The primal scan, also returning every stage state ``(N-1, substeps, 4, n)``."""
        if _use_stage_loop(rhs, params, y0, t0s, U, substeps):
            return _stage_loop(rhs, params, y0, t0s, t1s, U, substeps)
        m = U.shape[1] // (3 * substeps)

        def body(y, xs):
            t0, t1, Ui = xs
            h = (t1 - t0) / substeps
            rec = []
            for k in range(substeps):
                b = 3 * m * k
                u = (Ui[b : b + m], Ui[b + m : b + 2 * m], Ui[b + 2 * m : b + 3 * m])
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

        # the field Jacobians in struct-of-arrays form: every state component and input is one array over
        # the points of a stage, every Jacobian entry comes out as one array (see _soa_field_jacobian).
        # One stage per iteration of a short loop: its outputs are materialised, where a fusible
        # Jacobian was fused into (and recomputed by) each consumer of the chain rule below (measured 18
        # against 1 ms for 8 evaluations; XLA:CPU drops optimization_barrier before fusion).
        y_sl = jnp.transpose(stages, (2, 3, 0, 1)).reshape(4, ns, L)
        U3 = jnp.transpose(U.reshape(L, 3, m), (1, 2, 0))  # (3, m, L)
        u_sl = jnp.stack([U3[j] for j in _SLOT])  # (4, m, L)
        th_list = tuple(theta[i] for i in range(P))
        n_rows = ns - n2
        if _use_row_loop(jac_rhs, params, y0, t0s, U, substeps):
            # one pullback per iteration of a loop over (stage, row) pairs, its cotangent a loop input
            row = jax.vmap(_soa_jacobian_row(jac_rhs, with_theta, ns, n2, dtype), in_axes=(0, 0, None, 0, None))

            def stage_row(a):
                dys, dths = row(a[0], tuple(a[1]), th_list, tuple(a[2]), tuple(a[3][i] for i in range(n_rows)))
                return jnp.stack([jnp.broadcast_to(e, (L,)) for e in (*dys, *dths)])

            rep = lambda x: jnp.repeat(x, n_rows, axis=0)
            onehot = jnp.tile(jnp.eye(n_rows, dtype=dtype), (4, 1))
            ent = jax.lax.map(stage_row, (rep(t_st.reshape(4, L)), rep(y_sl), rep(u_sl), onehot))
        else:
            jac = jax.vmap(_soa_field_jacobian(jac_rhs, with_theta, ns, n2, dtype), in_axes=(0, 0, None, 0))

            def stage_jac(a):
                rows = jac(a[0], tuple(a[1]), th_list, tuple(a[2]))
                # one stacked output: under vmap every separate loop output is moved (copied) on its own
                return jnp.stack([jnp.broadcast_to(e, (L,)) for dys, dths in rows for e in (*dys, *dths)])

            ent = jax.lax.map(stage_jac, (t_st.reshape(4, L), y_sl, u_sl))  # (4, n_rows·(ns+P), L)
        AB = _step_jacobians(ent.reshape(4, n_rows, ns + P, L), h_sub, ns, n2, fused)  # (L, ns, ns+P): [A | B]

        # the sensitivity matrix S_l = ∂y_l/∂(θ, y0) by S_{l+1} = A_l S_l + [B_l | 0], S_0 = [0 | I]: it
        # depends on the primals only, so under jacfwd (a vmap over tangent directions) it is formed once,
        # and every direction is one contraction S·(δθ, δy0) afterwards
        y0_live = not isinstance(dy0, SymbolicZero)
        Q = P + (ns if y0_live else 0)
        xs = jnp.zeros((n_int, ns), dtype)
        if Q:
            S = _sensitivity_matrices(AB, ns, P, y0_live, L, dtype)  # (L, ns, Q)
            dz = []
            if P:
                dtheta, _ = ravel_pytree([dleaves[i] for i in live])
                dz.append(dtheta.astype(dtype))
            if y0_live:
                dz.append(dy0.astype(dtype))
            xs = S.reshape(n_int, substeps, ns, Q)[:, -1] @ jnp.concatenate(dz)

        data = [(j, d) for j, d in ((2, dt0s), (3, dt1s), (4, dU)) if not isinstance(d, SymbolicZero)]
        if data:
            # tangents of the sample times / inputs (rare: differentiating with respect to the data): jvp of
            # each interval's map, added at its last substep and carried by the tangent recurrence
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
            cvec = jnp.zeros((n_int, substeps, ns), dtype).at[:, -1].add(extra)
            xd = linear_recurrence(AB[:, :, :ns], cvec.reshape(-1, ns), jnp.zeros_like(y0))
            xs = xs + xd.reshape(n_int, substeps, ns)[:, -1]
        return ys, xs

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
            return jax.tree_util.tree_unflatten(
                treedef, [leaf if c else next(it) for leaf, c in zip(leaves, const, strict=True)]
            )

        return make(rebuild)(traced, y0, t0s, t1s, U)

    return path
