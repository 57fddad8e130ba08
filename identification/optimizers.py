"""Least-squares optimizers in plain jax.numpy: gradient descent, Adam, Levenberg–Marquardt.

Contract
--------
Each optimizer is a small :class:`Optimizer` of pure functions over NamedTuple state, for a residual
function ``fun(z) -> r`` (cost ``½‖r‖²``):

* ``init(fun, z0) -> state``
* ``step(fun, state) -> (state, info)`` — one iteration; ``info`` holds per-step diagnostics
  (:class:`StepInfo`: cost, gradient norm, damping or step size, accepted), kept apart from the carried
  state in the manner of blackjax's ``HMCState``/``HMCInfo``;
* ``terminate(state) -> (done, reason)``.

:func:`minimize` runs ``step`` inside one ``lax.while_loop`` (no per-iteration Python), records a
fixed-length history, and is jit- and vmap-able. Derivatives use forward mode (``jax.jacfwd``),
which for a handful of parameters is several times cheaper than reverse mode through a ``lax.scan``
integrator; the gradient is ``g = Jᵀr``.

Algorithms
----------
* ``levenberg_marquardt`` — solves ``(JᵀJ + λ D) δ = -Jᵀr`` with Marquardt scaling ``D = diag(JᵀJ)``
  (running maximum, as in MINPACK) by a small Cholesky solve; gain ratio ``ρ`` = actual / predicted
  reduction; accept when ``ρ > 1e-4`` and the new residual is finite (a non-finite simulation is
  always rejected); Nielsen's damping update. Initial damping ``λ₀ = 1``: measured, textbook
  ``1e-3`` lands some fits in wrong minima. It stops without evaluating the next trial point when,
  at a near-stationary accepted point, that step is below ``xtol`` and predicts a relative decrease
  below ``ftol`` (a confirmation evaluation would change nothing); and when the step is below
  ``final_step`` and the contraction of successive steps bounds the error left after it below
  ``xtol``, it takes that step without evaluating it and stops (``r`` and ``J`` are then those of the
  point one step before).
* ``gradient_descent`` — preconditioned gradient descent ``δ = -α P⁻¹ g`` with the Gauss–Newton matrix
  plus a Levenberg term that fades at stationarity as ``P`` (refreshed every iteration), Barzilai–Borwein
  trial steps and Armijo backtracking; it converges only where a scale-free stationarity test holds
  (see :func:`gradient_descent`).
* ``adam`` — Kingma & Ba with bias correction and an exponentially decaying learning rate, so it
  converges to a point rather than hovering at the learning-rate scale.

Stop codes: :class:`identification.status.RESULTS` (0 running, 1 gradient small (gtol), 2 cost decrease
small (ftol), 3 step small (xtol), 4 zero residual, 5 max iterations, 6 non-finite start, 7 cannot make
progress, 8 gradient descent stalled), each with its remedy text.

Example
-------
>>> import jax.numpy as jnp
>>> from identification.optimizers import levenberg_marquardt, minimize
>>> rosen = lambda z: jnp.stack([10 * (z[1] - z[0] ** 2), 1 - z[0]])
>>> out = minimize(levenberg_marquardt(), rosen, jnp.array([-1.2, 1.0]), max_iter=100)
>>> [round(float(v), 6) for v in out.state.z]
[1.0, 1.0]
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

from jaxlag.linalg import cholesky_solve, spd_solve

from .status import REASONS, RESULTS

__all__ = [
    "Optimizer",
    "StepInfo",
    "LMState",
    "GDState",
    "AdamState",
    "levenberg_marquardt",
    "gradient_descent",
    "adam",
    "minimize",
    "MinimizeResult",
    "REASONS",
    "RESULTS",
    "residual_and_jacobian",
]


class Optimizer(NamedTuple):
    init: Callable
    step: Callable
    terminate: Callable
    name: str


class StepInfo(NamedTuple):
    cost: jax.Array  # cost after the step
    grad_norm: jax.Array  # ‖g‖∞ at the point after the step
    damping: jax.Array  # λ for LM, step size α / learning rate for GD and Adam
    accepted: jax.Array  # the step changed z


def residual_and_jacobian(fun, z):
    """``(r, J)`` in one forward-mode pass (``jacfwd`` with the residual as auxiliary output)."""

    def f(z_):
        r = fun(z_)
        return r, r

    J, r = jax.jacfwd(f, has_aux=True)(z)
    return r, J


def _cost(r):
    return 0.5 * jnp.sum(r * r)


def _finite(x):
    return jnp.all(jnp.isfinite(x))


# ---------------------------------------------------------------------- Levenberg–Marquardt
def _normal_solve(M, b, linear_solver: str = "lapack"):
    """Solve the damped normal equations (SPD): closed form up to 4 unknowns, else a Cholesky
    factorisation — LAPACK's (``"lapack"``) or :func:`jaxlag.linalg.cholesky_solve` (``"jnp"``, no
    custom call: what ``fit_batch`` uses, since vmapped LAPACK calls deadlock concurrent programs).
    The unrolled scalar Cholesky of :func:`jaxlag.linalg.spd_solve` pays off inside an integrator, not
    here: for 8 unknowns it doubled the compile time of the whole LM loop (measured 1.3 against 0.6 s)."""
    if M.shape[-1] <= 4:
        return spd_solve(M, b)
    if linear_solver == "jnp":
        return cholesky_solve(M, b)
    return jsl.cho_solve(jsl.cho_factor(M, lower=True), b)


class LMState(NamedTuple):
    z: jax.Array  # accepted point (after a final unevaluated step: that step's end)
    r: jax.Array  # residual at the last accepted evaluated point (z, except after a final step)
    J: jax.Array  # Jacobian there
    cost: jax.Array
    z_trial: jax.Array  # the next point to evaluate
    pred: jax.Array  # predicted reduction of the trial step
    damping: jax.Array
    nu: jax.Array
    scale: jax.Array  # running max of diag(JᵀJ)
    cost0: jax.Array  # cost at the starting point
    cost_floor: jax.Array  # absolute "zero residual" level (see minimize's cost_floor)
    iteration: jax.Array  # evaluations so far (the first is the starting point)
    reason: jax.Array
    step_prev: jax.Array  # norm of the last accepted step (inf before the first)


def levenberg_marquardt(
    *,
    damping: float = 1.0,
    gtol: float = 1e-10,
    ftol: float = 1e-12,
    xtol: float = 1e-10,
    max_damping: float = 1e16,
    min_decrease: float = 0.1,
    stationary: float = 1e-4,
    final_step: float = 1e-6,
    residual_shape: tuple[int, ...] | None = None,
    linear_solver: str = "lapack",
) -> Optimizer:
    """Levenberg–Marquardt with Marquardt scaling and Nielsen damping updates (see module docstring).

    Each ``step`` evaluates the residual and Jacobian exactly once, at the trial point, so the
    compiled loop holds a single copy of the (expensive) forward-mode simulation.

    ``final_step``: the last step is taken without evaluating the residual at its end when, at a
    near-stationary accepted point, the proposed step ``δ`` is below ``final_step`` (relative) and the
    contraction of successive steps ``c = ‖δ‖ / ‖previous accepted step‖ ≤ ½`` bounds the error left
    after it, ``c/(1 − c)·‖δ‖``, below ``xtol`` (relative). The fit then ends (reason 3); the returned
    ``r`` and ``J`` are those of the last evaluated point, one step ``δ`` before. This saves the
    evaluation that would only confirm the step. ``0`` turns the shortcut off.

    ``linear_solver``: ``"lapack"`` (Cholesky by LAPACK) or ``"jnp"`` (the same factorisation in
    ``jax.numpy`` vector operations, no custom call; see :func:`jaxlag.linalg.cholesky_solve`).

    Args:
        damping, gtol, ftol, xtol, max_damping, min_decrease, stationary, final_step: as the fields of
            :class:`identification.LevenbergMarquardt` (initial damping; gradient, relative cost-decrease
            and relative step tolerances; the damping at which it gives up; the floor of Nielsen's
            decrease; the near-stationary level; the unevaluated final step).
        residual_shape: the residual's shape, when known (saves an abstract evaluation in ``init``).
        linear_solver: ``"lapack"`` or ``"jnp"``, as above.

    Returns:
        The :class:`Optimizer` (run it with :func:`minimize`).

    Raises:
        ValueError: an unknown ``linear_solver``.

    Example:
        >>> import jax.numpy as jnp
        >>> from identification.optimizers import levenberg_marquardt, minimize
        >>> A, b = jnp.array([[1.0, 0.0], [1.0, 1.0], [1.0, 2.0]]), jnp.array([1.0, 3.0, 5.0])
        >>> out = minimize(levenberg_marquardt(), lambda z: A @ z - b, jnp.zeros(2), max_iter=50)
        >>> [round(float(v), 9) for v in out.z], bool(out.converged)  # the line y = 1 + 2 t
        ([1.0, 2.0], True)
    """
    if linear_solver not in ("lapack", "jnp"):
        raise ValueError(f"linear_solver must be 'lapack' or 'jnp', got {linear_solver!r}")

    def init(fun, z0):
        r = jax.ShapeDtypeStruct(residual_shape, z0.dtype) if residual_shape else jax.eval_shape(fun, z0)
        nan = jnp.asarray(jnp.nan, z0.dtype)
        return LMState(
            z0,
            jnp.full(r.shape, jnp.nan, z0.dtype),
            jnp.full(r.shape + z0.shape, jnp.nan, z0.dtype),
            jnp.asarray(jnp.inf, z0.dtype),
            z0,
            nan,
            jnp.asarray(damping, z0.dtype),
            jnp.asarray(2.0, z0.dtype),
            jnp.full(z0.shape, 1e-300, z0.dtype),
            jnp.asarray(jnp.inf, z0.dtype),
            jnp.asarray(-jnp.inf, z0.dtype),
            jnp.zeros((), jnp.int32),
            jnp.zeros((), jnp.int32),
            jnp.asarray(jnp.inf, z0.dtype),
        )

    def step(fun, s: LMState):
        first = s.iteration == 0
        r_t, J_t = residual_and_jacobian(fun, s.z_trial)
        cost_t = _cost(r_t)
        ok = _finite(r_t) & _finite(J_t) & jnp.isfinite(cost_t)
        actual = s.cost - cost_t
        rho = jnp.where(ok & (s.pred > 0), actual / jnp.where(s.pred > 0, s.pred, 1.0), -1.0)
        # When the predicted decrease is below the roundoff of the summed cost, the gain ratio is noise:
        # accept a trial that does not raise the cost beyond that roundoff (so jit and vmap agree).
        tiny = 4.0 * (r_t.size**0.5) * jnp.finfo(s.cost.dtype).eps * s.cost
        accept = ok & (first | (rho > 1e-4) | ((s.pred <= tiny) & (cost_t <= s.cost + tiny)))
        lam = jnp.where(
            first,
            s.damping,
            jnp.where(accept, s.damping * jnp.maximum(min_decrease, 1.0 - (2.0 * rho - 1.0) ** 3), s.damping * s.nu),
        )
        nu = jnp.where(accept | first, 2.0, 2.0 * s.nu)
        pick = lambda a, b: jnp.where(accept, a, b)
        z, r, J, cost = pick(s.z_trial, s.z), pick(r_t, s.r), pick(J_t, s.J), pick(cost_t, s.cost)
        f_rel = jnp.abs(actual) / jnp.maximum(s.cost, 1e-300)
        x_rel = jnp.linalg.norm(s.z_trial - s.z) / (jnp.linalg.norm(s.z) + xtol)
        # termination tests on the accepted point
        A = J.T @ J
        g = J.T @ r
        rnorm = jnp.sqrt(2.0 * cost)
        colnorm = jnp.sqrt(jnp.diagonal(A))
        gcos = jnp.max(jnp.abs(g) / jnp.maximum(colnorm * rnorm, 1e-300))
        cost0 = jnp.where(first, cost_t, s.cost0)
        reason = jnp.where(first & ~ok, 6, 0)
        # zero-residual problems: the residual fell to roundoff relative to the start
        reason = jnp.where((reason == 0) & ((cost <= 1e-24 * cost0) | (cost <= s.cost_floor)), 4, reason)
        reason = jnp.where((reason == 0) & (gcos <= gtol), 1, reason)
        # As in MINPACK, the ftol and xtol tests also apply to a rejected trial: near the optimum the
        # predicted decrease and the trial step shrink to roundoff. Growing damping also shrinks them
        # far from an optimum, so these tests also ask for a near-stationary point (gradient cosine).
        near = gcos <= stationary
        reason = jnp.where(
            (reason == 0) & ~first & near & (f_rel <= ftol) & (s.pred / jnp.maximum(s.cost, 1e-300) <= ftol), 2, reason
        )
        reason = jnp.where((reason == 0) & ~first & near & (x_rel <= xtol), 3, reason)
        reason = jnp.where((reason == 0) & (lam > max_damping), 7, reason).astype(jnp.int32)
        # propose the next trial point from the accepted one
        scale = jnp.maximum(s.scale, jnp.diagonal(A))
        delta = -_normal_solve(A + lam * jnp.diag(scale), g, linear_solver)
        pred = -(g @ delta) - 0.5 * delta @ (A @ delta)
        # the next step would be below xtol and predicts a negligible decrease at a near-stationary
        # accepted point: stop without spending an evaluation on it (saves the confirmation step)
        dnorm, znorm = jnp.linalg.norm(delta), jnp.linalg.norm(z) + xtol
        tiny_next = accept & near & (dnorm <= xtol * znorm) & (pred <= ftol * jnp.maximum(cost, 1e-300))
        reason = jnp.where((reason == 0) & tiny_next, 3, reason).astype(jnp.int32)
        # a small step whose remaining error (bounded by the contraction of successive steps) is below
        # xtol: take it without evaluating the residual there, and stop
        step_prev = jnp.where(accept & ~first, jnp.linalg.norm(s.z_trial - s.z), s.step_prev)
        c = dnorm / jnp.maximum(step_prev, 1e-300)
        last = (
            (reason == 0)
            & accept
            & ~first
            & near
            & (dnorm <= final_step * znorm)
            & (c <= 0.5)
            & (c / (1.0 - c) * dnorm <= xtol * znorm)
        )
        reason = jnp.where(last, 3, reason).astype(jnp.int32)
        z_out = jnp.where(last, z + delta, z)
        new = LMState(
            z_out, r, J, cost, z + delta, pred, lam, nu, scale, cost0, s.cost_floor, s.iteration + 1, reason, step_prev
        )
        return new, StepInfo(cost, jnp.max(jnp.abs(g)), lam, accept)

    def terminate(s):
        return s.reason != 0

    return Optimizer(init, step, terminate, "lm")


# ---------------------------------------------------------------------- gradient descent
class GDState(NamedTuple):
    z: jax.Array  # the next point to evaluate
    cost: jax.Array  # cost at z_prev, the last evaluated point
    g: jax.Array
    scale: jax.Array  # running max of diag(JᵀJ) (MINPACK's scaling)
    alpha: jax.Array
    z_prev: jax.Array
    g_prev: jax.Array
    cost_mark: jax.Array  # cost at the last progress checkpoint (every `window` iterations)
    slow: jax.Array  # the last window removed < 1 % of the decrease the Gauss–Newton model says remains
    cost0: jax.Array
    cost_floor: jax.Array
    iteration: jax.Array
    reason: jax.Array
    cosine: jax.Array  # ‖P_J r‖ / ‖r‖ at z_prev (the stationarity measure)


def _value_grad_precond(fun, z):
    r, J = residual_and_jacobian(fun, z)
    return _cost(r), J.T @ r, jnp.sum(J * J, axis=0), _finite(r) & _finite(J)


def gradient_descent(
    *,
    step_size: float = 1.0,
    line_search: str = "armijo",
    precondition: str | bool = "gauss-newton",
    levenberg: float = 1.0,
    gtol: float = 1e-10,
    ftol: float = 1e-12,
    xtol: float = 1e-10,
    armijo: float = 1e-4,
    max_backtracks: int = 30,
    window: int = 100,
    linear_solver: str = "lapack",
) -> Optimizer:
    """Preconditioned gradient descent ``δ = -α P⁻¹ g`` with Barzilai–Borwein steps and Armijo backtracking.

    Preconditioner (``precondition``), refreshed at every iteration from the Jacobian that the gradient
    ``g = Jᵀr`` needs anyway:

    * ``"gauss-newton"`` (default, also ``True``): ``P = JᵀJ + levenberg·c·S``, the Gauss–Newton matrix plus a
      Levenberg term, ``S`` the running maximum of ``diag(JᵀJ)`` (MINPACK's scaling) and ``c`` the
      stationarity measure below (``c ≤ 1``). Far from a stationary point the step leans toward the
      scaled gradient; near it ``P`` becomes ``JᵀJ`` and the iteration converges like Gauss–Newton.
    * ``"jacobi"``: ``P = S``; ``"none"`` (also ``False``): ``P = I``.

    Why: with ``diag(JᵀJ)`` taken at the start and kept fixed (the former design), a BB step that pushes
    a log-parameter (e.g. a damper) onto a plateau — where its sensitivity ``∂r/∂log c`` has fallen by
    orders of magnitude — leaves the preconditioner 10¹²× too large in that coordinate; the iteration
    never comes back (measured on a 2-DOF spring chain: a damper at 1e-6× its optimum after 5000
    iterations). The running maximum ``S`` keeps the Levenberg term from collapsing on such a plateau.

    Step: BB1 in the metric ``P`` (``sᵀPs / sᵀy``; ``step_size`` at the first iteration), halved until
    Armijo's sufficient decrease holds, or — once the decrease is below the cost's roundoff
    ``4√m·ε·cost`` — until the cost does not rise beyond it. ``line_search="fixed"``: ``α = step_size``.

    Convergence is a stationary point, tested scale-free with the cosine between the residual and the
    column space of ``J``, ``c = √(gᵀ(JᵀJ)⁺g / (2·cost))`` (the square root of the relative Gauss–Newton
    decrement; invariant to the scaling of the parameters; at a point with ``c``, every parameter is
    within ``c·√(m − n)`` standard errors of the least-squares optimum of the local linear model):

    * reason 1: ``c ≤ gtol``;
    * reason 3: the Gauss–Newton step ``(JᵀJ)⁻¹g`` is below ``xtol`` relative to ``z`` and predicts a
      relative decrease ``c²/2 ≤ ftol``;
    * reason 2: the line search finds no lower cost, and the decrease the Gauss–Newton model still
      predicts is within ``ftol`` (or the roundoff) of the cost: converged to the cost's resolution;
    * reason 4: zero residual (the cost fell to roundoff);
    * reason 8 (``stalled``): the line search finds no lower cost while the point is not stationary, or
      ``max_iter`` ends a run whose last ``window`` iterations removed under 1 % of the decrease the
      Gauss–Newton model says remains. Otherwise ``max_iter`` is reason 5.

    ``linear_solver``: as :func:`levenberg_marquardt`'s (``"jnp"`` in batched programs).
    """
    if line_search not in ("armijo", "fixed"):
        raise ValueError(f"line_search must be 'armijo' or 'fixed', got {line_search!r}")
    if precondition is True:
        precondition = "gauss-newton"
    elif precondition is False:
        precondition = "none"
    if precondition not in ("gauss-newton", "jacobi", "none"):
        raise ValueError(f"precondition must be 'gauss-newton', 'jacobi' or 'none', got {precondition!r}")
    if linear_solver not in ("lapack", "jnp"):
        raise ValueError(f"linear_solver must be 'lapack' or 'jnp', got {linear_solver!r}")
    ridge = 1e-12  # relative ridge of the stationarity solve (Jacobi-scaled JᵀJ has a unit diagonal)

    def init(fun, z0):
        nan = jnp.asarray(jnp.nan, z0.dtype)
        i0 = jnp.zeros((), jnp.int32)
        return GDState(
            z0,
            nan,
            jnp.zeros_like(z0),
            jnp.full(z0.shape, 1e-300, z0.dtype),
            jnp.asarray(step_size, z0.dtype),
            z0,
            jnp.zeros_like(z0),
            jnp.asarray(jnp.inf, z0.dtype),
            jnp.asarray(False),
            jnp.asarray(jnp.inf, z0.dtype),
            jnp.asarray(-jnp.inf, z0.dtype),
            i0,
            i0,
            nan,
        )

    def step(fun, s: GDState):
        first = s.iteration == 0
        r, J = residual_and_jacobian(fun, s.z)
        cost = _cost(r)
        g = J.T @ r
        ok = _finite(r) & _finite(J) & jnp.isfinite(cost)
        A = J.T @ J
        D = jnp.diagonal(A)
        D = jnp.maximum(D, 1e-12 * jnp.max(D) + 1e-300)
        scale = jnp.maximum(s.scale, jnp.diagonal(A))
        # stationarity: Gauss–Newton step and decrement, in Jacobi-scaled coordinates
        sd = jnp.sqrt(D)
        n = g.shape[0]
        gs = g / sd
        ds = _normal_solve(A / (sd[:, None] * sd[None, :]) + ridge * jnp.eye(n, dtype=A.dtype), gs, linear_solver)
        dec = jnp.maximum(gs @ ds, 0.0)
        cosine = jnp.sqrt(dec / jnp.maximum(2.0 * cost, 1e-300))
        newton_rel = jnp.linalg.norm(ds / sd) / (jnp.linalg.norm(s.z) + xtol)
        if precondition == "gauss-newton":
            P = A + levenberg * jnp.minimum(cosine, 1.0) * jnp.diag(scale)
            d = -_normal_solve(P, g, linear_solver)
            metric = lambda v: P @ v
        elif precondition == "jacobi":
            d = -g / scale
            metric = lambda v: scale * v
        else:
            d = -g
            metric = lambda v: v
        cost0 = jnp.where(first, cost, s.cost0)
        reason = jnp.where(first & ~ok, 6, 0)
        zero = (cost <= 1e-24 * cost0) | (cost <= s.cost_floor) | (cost <= 1e-300)
        reason = jnp.where((reason == 0) & zero, 4, reason)
        reason = jnp.where((reason == 0) & (cosine <= gtol), 1, reason)
        reason = jnp.where((reason == 0) & ~first & (newton_rel <= xtol) & (0.5 * dec <= ftol * cost), 3, reason)
        roundoff = 4.0 * (r.size**0.5) * jnp.finfo(cost.dtype).eps * cost
        if line_search == "armijo":
            sv, yv = s.z - s.z_prev, g - s.g_prev
            sy = sv @ yv
            bb = jnp.where((sy > 0) & ~first, (sv @ metric(sv)) / jnp.where(sy > 0, sy, 1.0), s.alpha)
            alpha0 = jnp.clip(bb, 1e-12, 1e6)
            slope = g @ d

            def acceptable(a, cost_a):
                return jnp.isfinite(cost_a) & ((cost_a <= cost + armijo * a * slope) | (cost_a <= cost + roundoff))

            def cond(c):
                a, cost_a, k = c
                return ~acceptable(a, cost_a) & (k < max_backtracks)

            def body(c):
                a, _, k = c
                a = 0.5 * a
                return a, _cost(fun(s.z + a * d)), k + 1

            alpha, cost_a, _ = jax.lax.while_loop(cond, body, (alpha0, _cost(fun(s.z + alpha0 * d)), 0))
            moved = acceptable(alpha, cost_a)
            resolved = 0.5 * dec <= jnp.maximum(ftol * cost, roundoff)
            reason = jnp.where((reason == 0) & ~moved, jnp.where(resolved, 2, 8), reason)
        else:
            alpha = s.alpha
            moved = jnp.asarray(True)
        # progress over the last `window` iterations, against the decrease the Gauss–Newton model predicts
        at_mark = s.iteration % window == 0
        made = s.cost_mark - cost
        slow = jnp.where(at_mark & ~first, (made < 0.01 * (made + 0.5 * dec)) & (0.5 * dec > ftol * cost), s.slow)
        cost_mark = jnp.where(at_mark, cost, s.cost_mark)
        reason = reason.astype(jnp.int32)
        go = moved & (reason == 0)
        z_new = jnp.where(go, s.z + alpha * d, s.z)
        new = GDState(
            z_new, cost, g, scale, alpha, s.z, g, cost_mark, slow, cost0, s.cost_floor, s.iteration + 1, reason, cosine
        )
        return new, StepInfo(cost, jnp.max(jnp.abs(g)), alpha, go)

    def terminate(s):
        return s.reason != 0

    return Optimizer(init, step, terminate, "gd")


# ---------------------------------------------------------------------- Adam
class AdamState(NamedTuple):
    z: jax.Array
    cost: jax.Array
    g: jax.Array
    m: jax.Array
    v: jax.Array
    best_z: jax.Array
    best_cost: jax.Array
    iteration: jax.Array
    reason: jax.Array


def adam(
    *,
    learning_rate: float = 0.1,
    b1: float = 0.9,
    b2: float = 0.999,
    eps: float = 1e-12,
    decay_steps: float = 400.0,
    gtol: float = 1e-12,
    xtol: float = 1e-13,
) -> Optimizer:
    """Adam with bias correction and learning rate ``lr·2^(-k/decay_steps)``; keeps the best iterate.

    Args:
        learning_rate, b1, b2, eps, decay_steps, gtol, xtol: as the fields of :class:`identification.Adam`
            (initial learning rate; moment decay rates; denominator floor; iterations per halving of the
            learning rate; gradient and relative step tolerances).

    Returns:
        The :class:`Optimizer` (run it with :func:`minimize`); its result's ``z`` is the best iterate.

    Raises:
        Nothing at construction; :class:`identification.Adam` validates the options.

    Example:
        >>> import jax.numpy as jnp
        >>> from identification.optimizers import adam, minimize
        >>> out = minimize(adam(learning_rate=0.1), lambda z: z - jnp.array([1.0, -2.0]), jnp.zeros(2), max_iter=3000)
        >>> [round(float(v), 4) for v in out.z]
        [1.0, -2.0]
    """

    def init(fun, z0):
        zeros = jnp.zeros_like(z0)
        inf = jnp.asarray(jnp.inf, z0.dtype)
        return AdamState(z0, inf, zeros, zeros, zeros, z0, inf, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))

    def step(fun, s: AdamState):
        first = s.iteration == 0
        cost, g, _, ok = _value_grad_precond(fun, s.z)
        ok = ok & jnp.isfinite(cost)
        better = ok & (cost < s.best_cost)
        best_z = jnp.where(better, s.z, s.best_z)
        best_cost = jnp.where(better, cost, s.best_cost)
        k = s.iteration + 1
        # a non-finite simulation is rejected: step back to the best point and damp the momentum
        g = jnp.where(ok, g, 0.0)
        m = jnp.where(ok, b1 * s.m + (1 - b1) * g, 0.5 * s.m)
        v = jnp.where(ok, b2 * s.v + (1 - b2) * g * g, s.v)
        mhat = m / (1 - b1**k)
        vhat = v / (1 - b2**k)
        lr = learning_rate * 2.0 ** (-k / decay_steps)
        upd = -lr * mhat / (jnp.sqrt(vhat) + eps)
        base = jnp.where(ok, s.z, s.best_z)
        step_rel = jnp.linalg.norm(upd) / (jnp.linalg.norm(base) + xtol)
        reason = jnp.where(first & ~ok, 6, 0)
        reason = jnp.where((reason == 0) & ok & (cost <= 1e-300), 4, reason)
        reason = jnp.where((reason == 0) & ok & (jnp.max(jnp.abs(g)) <= gtol * jnp.maximum(1.0, cost)), 1, reason)
        reason = jnp.where((reason == 0) & ok & ~first & (step_rel <= xtol), 3, reason).astype(jnp.int32)
        z_new = jnp.where(reason == 0, base + upd, base)
        new = AdamState(z_new, jnp.where(ok, cost, s.cost), g, m, v, best_z, best_cost, k, reason)
        return new, StepInfo(cost, jnp.max(jnp.abs(g)), lr, ok)

    def terminate(s):
        return s.reason != 0

    return Optimizer(init, step, terminate, "adam")


# ---------------------------------------------------------------------- the loop
class MinimizeResult(NamedTuple):
    state: Any
    z: jax.Array  # best point (Adam: best iterate; others: final)
    cost: jax.Array
    iterations: jax.Array
    reason: jax.Array
    converged: jax.Array
    history: StepInfo  # arrays of length max_iter + 1 (entry 0: the start); NaN past the end


def minimize(opt: Optimizer, fun: Callable, z0, *, max_iter: int = 200, cost_floor=None) -> MinimizeResult:
    """Run ``opt`` on ``fun`` from ``z0`` in one ``lax.while_loop``; jit- and vmap-able.

    ``cost_floor`` (LM): a cost at or below which the residual counts as zero (roundoff), e.g.
    ``1e-24`` times the cost of the data themselves; without it, only a 1e-24 reduction from the
    starting cost counts.

    ``iterations`` counts gradient/Jacobian evaluations (the first is at ``z0``); ``history`` has
    ``max_iter`` entries, entry ``i`` after evaluation ``i + 1``, NaN past the end.

    Args:
        opt: an :class:`Optimizer` (:func:`levenberg_marquardt`, :func:`gradient_descent`, :func:`adam`).
        fun: the residual function ``fun(z) -> r`` (1-D), pure and traceable.
        z0: the starting point (1-D float array).
        max_iter: the evaluation limit (static: it fixes the history's length).
        cost_floor: see above.

    Returns:
        A :class:`MinimizeResult`: ``state`` (the optimizer's final state), ``z``, ``cost``, ``iterations``,
        ``reason`` (an :class:`identification.RESULTS` code), ``converged`` and ``history``
        (:class:`StepInfo` of arrays).

    Raises:
        Nothing for a bad problem: a non-finite start or a failed search is reported by ``reason``; JAX's
        own errors for a ``fun`` that cannot be traced.

    Example:
        >>> import jax.numpy as jnp
        >>> from identification.optimizers import levenberg_marquardt, minimize
        >>> out = minimize(levenberg_marquardt(), lambda z: jnp.array([z[0] - 3.0, 2 * (z[1] + 1.0)]), jnp.zeros(2))
        >>> [round(float(v), 9) for v in out.z], int(out.reason) in (1, 2, 3, 4), out.history.cost.shape
        ([3.0, -1.0], True, (200,))
    """
    s0 = opt.init(fun, z0)
    if cost_floor is not None and isinstance(s0, LMState | GDState):
        s0 = s0._replace(cost_floor=jnp.asarray(cost_floor, s0.cost.dtype))
    nan = jnp.full((max_iter,), jnp.nan, dtype=z0.dtype)
    hist0 = StepInfo(nan, nan, nan, jnp.zeros((max_iter,), bool))

    def cond(c):
        s, _ = c
        return (~opt.terminate(s)) & (s.iteration < max_iter)

    def body(c):
        s, h = c
        i = s.iteration
        s, info = opt.step(fun, s)
        h = StepInfo(
            h.cost.at[i].set(info.cost),
            h.grad_norm.at[i].set(info.grad_norm),
            h.damping.at[i].set(info.damping),
            h.accepted.at[i].set(info.accepted),
        )
        return s, h

    s, hist = jax.lax.while_loop(cond, body, (s0, hist0))
    reason = jnp.where(s.reason == 0, 5, s.reason)
    if isinstance(s, GDState):  # max_iter on a run that has stopped making progress: stalled, not max_iter
        reason = jnp.where((s.reason == 0) & s.slow, 8, reason)
    reason = reason.astype(jnp.int32)
    if isinstance(s, AdamState):
        z, cost = s.best_z, s.best_cost
    elif isinstance(s, GDState):
        z, cost = s.z_prev, s.cost  # the last evaluated point
    else:
        z, cost = s.z, s.cost
    converged = (reason == 1) | (reason == 2) | (reason == 3) | (reason == 4)
    return MinimizeResult(s, z, cost, s.iteration, reason, converged, hist)
