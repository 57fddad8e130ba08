"""Holonomic constraints ``Φ(q, params) = 0``: closed kinematic loops, sliders, rolling without slip in position.

Contract
--------
``LagrangianSystem(..., constraints=phi)``, or ``constraints=jaxlag.Constraints(phi, baumgarte=(α, β))``, adds
``m`` scleronomic holonomic constraints ``Φ(q, params) = 0`` to a system of ``n`` coordinates, with
``phi(q, params) -> (m,)`` and ``1 <= m < n``. The coordinates stay the ``n`` of the open tree (a closed loop is
cut at one joint and closed again by ``Φ``), and the system moves with ``n - m`` degrees of freedom.

Accelerations and multipliers solve the KKT system of the constrained Lagrange equations

.. code-block:: text

    [ M    Φ_qᵀ ] [  q̈ ]   [ f ]
    [ Φ_q   0   ] [ −λ ] = [ γ ]      γ = −(Φ̇_q) q̇ − 2α Φ̇ − β² Φ,   Φ̇ = Φ_q q̇,

that is ``M q̈ = f + Φ_qᵀ λ`` (``f`` the unconstrained forcing of :meth:`~jaxlag.LagrangianSystem.forcing`) and
``Φ_q q̈ = γ`` (the constraint differentiated twice, ``Φ̈ + 2α Φ̇ + β² Φ = 0``).

Sign convention: ``Q_c = Φ_qᵀ λ`` is the generalized constraint force, the force the constraints add to the
right-hand side of ``M q̈ = f``. It is the convention of sympy's ``LagrangesMethod`` (its ``mass_matrix_full``
holds ``−Φ_qᵀ`` beside ``M``, so its multipliers are these λ). For a loop closed by ``Φ = r_a(q) − r_b(q)``
(two points of the cut joint that must coincide), ``λ`` is the joint force that acts on the body carrying
``r_a``, in the frame of ``Φ``, and ``−λ`` acts on the other body.

Solve. No LU and no pseudo-inverse: with ``a0 = M⁻¹ f`` and ``A = M⁻¹ Φ_qᵀ`` (``m + 1`` solves with the SPD mass
matrix), the Schur complement ``S = Φ_q M⁻¹ Φ_qᵀ`` is SPD whenever ``Φ_q`` has full row rank, so

.. code-block:: text

    λ = S⁻¹ (γ − Φ_q a0),     q̈ = a0 + A λ,

both by :func:`jaxlag.linalg.spd_solve` (closed forms for ``m <= 2``, unrolled Cholesky beyond). The whole
solve is scalar arithmetic, so :mod:`jaxlag.scalarize` turns it into one fused program like any other right-hand
side, and :func:`jaxlag.simulate` (``RK4``, ``Dopri5``), ``jit``, ``vmap``, ``grad`` and ``jacfwd`` work as for
an unconstrained system. At a singular configuration (``Φ_q`` rank-deficient, e.g. a four-bar at a change point
with every link on one line) ``S`` is singular and the solve gives non-finite values (the simulation reports
``diverged``); :meth:`~jaxlag.LagrangianSystem.check_state` rejects such a start eagerly.

Drift and its remedies
----------------------
The exact solution from a consistent state keeps ``Φ = 0`` and ``Φ̇ = 0``, but an integrator only keeps
``Φ̈ = 0`` up to its truncation error, so ``Φ`` drifts (in the worst case quadratically in time). Two remedies:

* **Baumgarte stabilisation** (default ``baumgarte=(10.0, 10.0)``, in 1/s): ``Φ̈ + 2αΦ̇ + β²Φ = 0`` turns the
  drift into a damped oscillator (critically damped for ``α = β``) that decays at the rate ``α``. On the manifold
  (``Φ = Φ̇ = 0``) the terms vanish, so the exact motion is unchanged; off it they pull the state back. They add
  eigenvalues ``−α ± √(α² − β²)``: a fixed-step solver needs ``h·α`` well inside its stability region (RK4:
  ``h·α < 2.7``), and a larger ``α`` is not better once the drift is at round-off. ``baumgarte=None`` (or
  ``(0, 0)``) switches it off.
* **Projection** (:func:`project`): a few Gauss–Newton steps that move ``q`` onto ``Φ = 0`` (minimum Euclidean
  change) and ``q̇`` onto ``Φ_q q̇ = 0`` (minimum kinetic-energy change, the ``M``-metric projection).
  :func:`simulate_projected` applies it after every sample interval.

Measured on :func:`jaxlag.models.four_bar` (undamped, unforced, from rest at θ1 = 1 rad; RK4 with
``h`` = 0.01 s, 10⁴ steps = 100 s; ``max |Φ|`` over the run, ``tests/test_constraints.py``): no stabilisation
0.11 m (the loop visibly opens), Baumgarte (10, 10) 1.1e-6 m (bounded), no Baumgarte but projection after every
step 3.9e-16 m. At this step the stabilised drift is the truncation error the restoring terms balance: it falls
with ``h⁴`` like RK4's error.

Initial states
--------------
:func:`consistent_state` completes a partly given state: it keeps some coordinates (by default the first
``n - m``) and their velocities, and solves the others by Newton's method on ``Φ = 0`` and the linear
``Φ_q q̇ = 0``. :meth:`~jaxlag.LagrangianSystem.check_state` (and so :func:`jaxlag.simulate`) *rejects* an
inconsistent start with a ``ValueError`` that gives the residuals and the call that fixes it: an integration
from a state off the manifold is not a motion of the mechanism (the Baumgarte terms would drag it onto the
manifold by an artificial transient). ``Constraints(tol=...)`` sets the accepted residual.

What does not handle constraints
--------------------------------
:class:`jaxlag.ImplicitMidpoint` (its canonical form has no constraint forces) and equation-error
identification (its inverse dynamics ``M q̈ − f`` would need the unknown ``λ``) raise a ``ValueError`` for a
constrained system. The CasADi engine (:class:`jaxlag.casadi.CasadiModel`) translates ``phi`` and solves the same
KKT system with CasADi's derivatives and linear solver, so IPOPT fits work with constraints too.

Maintainer notes
----------------
* The KKT solve lives in :func:`_kkt` and is called from ``LagrangianSystem.accelerations``; ``forcing`` and
  ``mass_matrix_and_forcing`` stay unconstrained on purpose (they are the open-tree dynamics that equation error
  and the reference tests compare).
* ``γ``'s term ``(Φ̇_q) q̇`` is the second directional derivative of ``Φ`` along ``q̇``: one nested ``jvp``
  (:func:`kinematics`), no Hessian.
* A :class:`Constraints` is part of its system's content key (``phi`` by code, closure and globals, the
  options by value), so equal constraint definitions share compiled programs.
* A projection step inside ``simulate_core`` needs a hook there (a ``Projected(solver)`` case in its solver
  dispatch, applying :func:`project` to each sample's state inside the scan); :func:`simulate_projected` does the
  same from outside, one ``simulate_core`` call per sample interval.

Example
-------
>>> import jax, jax.numpy as jnp, jaxlag
>>> fb = jaxlag.models.four_bar()
>>> q0, qd0 = jnp.asarray(fb.metadata["q0"]), jnp.zeros(3)
>>> phi, phid = fb.constraint_residuals(q0, qd0, fb.defaults)
>>> float(jnp.max(jnp.abs(phi))) < 1e-12
True
>>> traj = jaxlag.simulate(fb, fb.defaults, q0, qd0, jnp.linspace(0.0, 1.0, 101), solver=jaxlag.RK4(substeps=2))
>>> float(jnp.max(jnp.abs(jax.vmap(lambda q: fb.constraints.phi(q, fb.defaults))(traj.q)))) < 1e-6
True
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .linalg import spd_solve

__all__ = ["Constraints", "ConstraintForces", "project", "consistent_state", "simulate_projected"]

#: Baumgarte's (α, β) in 1/s when none is given.
DEFAULT_BAUMGARTE = (10.0, 10.0)


def _finite_nonneg(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"Constraints: {name} must be a real number, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"Constraints: {name} must be a finite number >= 0, got {value!r}")
    return v


@dataclass(frozen=True, eq=False)
class Constraints:
    """Holonomic constraints ``phi(q, params) = 0`` of a :class:`~jaxlag.LagrangianSystem`, with their options.

    Give it as ``LagrangianSystem(..., constraints=jaxlag.Constraints(phi, ...))``; a bare function
    ``constraints=phi`` is the same as ``Constraints(phi)``. The equations, the sign of the multipliers and the
    drift remedies are in :mod:`jaxlag.constraints`.

    Args:
        phi: ``phi(q, params) -> (m,)``, the constraint residuals (zero on the manifold), ``1 <= m < n``.
            Time does not enter (scleronomic constraints).
        baumgarte: ``(α, β)`` in 1/s, the stabilisation ``Φ̈ + 2αΦ̇ + β²Φ = 0`` (default ``(10.0, 10.0)``,
            critically damped at 10/s); ``None`` or ``(0, 0)`` for none.
        tol: the largest ``max|Φ|`` (in ``Φ``'s units) and ``max|Φ_q q̇|`` (per second) that
            :meth:`~jaxlag.LagrangianSystem.check_state` accepts in an initial state (default 1e-8).
        names: optional labels of the ``m`` constraints (e.g. ``("loop_x", "loop_y")``), used in messages.

    Raises:
        TypeError: ``phi`` is not callable, or an option of the wrong type.
        ValueError: ``baumgarte`` is not a pair of finite numbers ``>= 0``, ``tol`` is not positive, or (when the
            system is built) ``phi`` does not return a vector of ``1 <= m < n`` entries, or ``names`` does not
            have ``m`` entries.

    Example:
        >>> import jax.numpy as jnp, jaxlag
        >>> def same_angle(q, p):
        ...     return jnp.stack([q[0] - q[1]])
        >>> c = jaxlag.Constraints(same_angle, baumgarte=(5.0, 5.0))
        >>> c.alpha, c.beta, c == jaxlag.Constraints(same_angle, baumgarte=(5, 5)), c == jaxlag.Constraints(same_angle)
        (5.0, 5.0, True, False)
    """

    phi: Callable
    baumgarte: tuple[float, float] | None = DEFAULT_BAUMGARTE
    tol: float = 1e-8
    names: Sequence[str] | None = None

    def __post_init__(self):
        if not callable(self.phi):
            raise TypeError(f"Constraints: phi must be a function phi(q, params) -> (m,), got {self.phi!r}")
        b = (0.0, 0.0) if self.baumgarte is None else self.baumgarte
        if isinstance(b, (str, bytes)) or not isinstance(b, Sequence) or len(b) != 2:
            raise ValueError(f"Constraints: baumgarte must be a pair (alpha, beta) in 1/s or None, got {b!r}")
        object.__setattr__(self, "baumgarte", (_finite_nonneg("alpha", b[0]), _finite_nonneg("beta", b[1])))
        tol = _finite_nonneg("tol", self.tol)
        if tol <= 0.0:
            raise ValueError(f"Constraints: tol must be positive, got {self.tol!r}")
        object.__setattr__(self, "tol", tol)
        if self.names is not None:
            names = tuple(self.names)
            if not all(isinstance(s, str) for s in names):
                raise TypeError(f"Constraints: names must be strings, got {self.names!r}")
            object.__setattr__(self, "names", names)

    @property
    def alpha(self) -> float:
        """Baumgarte's damping rate α [1/s] (the ``2αΦ̇`` term)."""
        return self.baumgarte[0]

    @property
    def beta(self) -> float:
        """Baumgarte's frequency β [1/s] (the ``β²Φ`` term)."""
        return self.baumgarte[1]

    def _key_parts(self):
        return ("Constraints", self.phi, self.baumgarte, self.tol, self.names)

    def __eq__(self, other):
        """Equal when ``phi`` is equal by content (see :class:`~jaxlag.LagrangianSystem`) and the options are."""
        if not isinstance(other, Constraints):
            return NotImplemented
        from .system import _Keyer

        return self is other or _Keyer(watch=False).value(self._key_parts()) == _Keyer(watch=False).value(
            other._key_parts()
        )

    def __hash__(self):
        from .system import _Keyer

        return hash(_Keyer(watch=False).value(self._key_parts()))


class ConstraintForces(NamedTuple):
    """What :meth:`~jaxlag.LagrangianSystem.constraint_forces` returns: the multipliers and the force they make.

    Attributes:
        multipliers: ``λ``, shape ``(m,)``, one per constraint (sign: ``Φ_qᵀ λ`` is the constraint force).
        generalized: ``Q_c = Φ_qᵀ λ``, shape ``(n,)``, the generalized constraint force in ``M q̈ = f + Q_c``.

    A pytree (a ``NamedTuple``), so it passes through ``jit`` and ``vmap``.

    Example:
        >>> import jax.numpy as jnp, jaxlag
        >>> fb = jaxlag.models.four_bar()
        >>> cf = fb.constraint_forces(0.0, jnp.asarray(fb.metadata["q0"]), jnp.zeros(3), fb.defaults)
        >>> cf.multipliers.shape, cf.generalized.shape
        ((2,), (3,))
    """

    multipliers: jax.Array
    generalized: jax.Array


# ---------------------------------------------------------------------------------------------- the mathematics
def kinematics(phi, q, qd, params):
    """``(Φ, Φ̇, Φ_q, (Φ̇_q) q̇)``: the residual, its rate, its Jacobian and the convective term of ``Φ̈``.

    Shared by :class:`~jaxlag.LagrangianSystem` (accelerations, constraint forces, state checks) and the
    projection here; one forward-mode pass of nested ``jvp`` gives ``Φ̇`` and ``(Φ̇_q) q̇`` without a Hessian.

    Args:
        phi: the constraint function ``phi(q, params) -> (m,)``.
        q, qd: coordinates and velocities, shape ``(n,)``.
        params: the parameter dict passed to ``phi``.

    Returns:
        ``(Phi, Phid, J, conv)``: shapes ``(m,)``, ``(m,)``, ``(m, n)`` and ``(m,)``.

    Raises:
        Whatever ``phi`` raises; shapes are checked when the system is built.

    >>> import jax.numpy as jnp
    >>> phi = lambda q, p: jnp.array([q[0] ** 2 + q[1] ** 2 - p["r"] ** 2])  # a point on a circle
    >>> Phi, Phid, J, conv = kinematics(phi, jnp.array([1.0, 0.0]), jnp.array([0.0, 2.0]), {"r": 1.0})
    >>> float(Phi[0]), float(Phid[0]), J.tolist(), float(conv[0])
    (0.0, 0.0, [[2.0, 0.0]], 8.0)
    """
    f = lambda x: phi(x, params)  # noqa: E731
    J = jax.jacfwd(f)(q)

    def rate(x):
        return jax.jvp(f, (x,), (qd,))

    (Phi, Phid), (_, conv) = jax.jvp(rate, (q,), (qd,))
    return Phi, Phid, J, conv


def _gamma(c: Constraints, Phi, Phid, conv):
    """Right-hand side of ``Φ_q q̈ = γ``: ``−(Φ̇_q) q̇ − 2αΦ̇ − β²Φ``."""
    g = -conv
    if c.alpha:
        g = g - (2.0 * c.alpha) * Phid
    if c.beta:
        g = g - (c.beta**2) * Phi
    return g


def _kkt(M, f, J, gamma):
    """``(q̈, λ)`` of ``M q̈ = f + Jᵀλ``, ``J q̈ = γ`` by the Schur complement (two SPD solves, no LU)."""
    m = J.shape[0]
    a0 = spd_solve(M, f)
    A = jnp.stack([spd_solve(M, J[i]) for i in range(m)], axis=1)  # M⁻¹ Jᵀ, (n, m)
    S = J @ A
    S = 0.5 * (S + S.T)  # symmetric to round-off; spd_solve reads one triangle
    lam = spd_solve(S, gamma - J @ a0)
    return a0 + A @ lam, lam


def constrained_accelerations(system, t, q, qd, params, u=None):
    """``(q̈, λ, Φ_q)`` of a constrained system (used by ``LagrangianSystem.accelerations``)."""
    M, f = system.mass_matrix_and_forcing(t, q, qd, params, u)
    c = system.constraints
    Phi, Phid, J, conv = kinematics(c.phi, q, qd, params)
    qdd, lam = _kkt(M, f, J, _gamma(c, Phi, Phid, conv))
    return qdd, lam, J


def _need_constraints(system, caller: str):
    if getattr(system, "constraints", None) is None:
        raise ValueError(
            f"{caller}: {system.name} has no constraints; build it with "
            "LagrangianSystem(..., constraints=phi) or jaxlag.Constraints(phi)"
        )


def _concrete(*xs) -> bool:
    return not any(isinstance(leaf, jax.core.Tracer) for x in xs for leaf in jax.tree_util.tree_leaves(x))


# ---------------------------------------------------------------------------------------------- projection
def project(system, q, qd, params, *, iterations: int = 3):
    """Project a state onto the constraint manifold: ``Φ(q) = 0`` and ``Φ_q q̇ = 0``.

    Positions: ``iterations`` Gauss–Newton steps of minimum Euclidean length,
    ``q ← q − Φ_qᵀ (Φ_q Φ_qᵀ)⁻¹ Φ`` (quadratic convergence near the manifold: from a drift of 1e-6, two
    steps reach round-off). Velocities, at the projected ``q``: the projection in the kinetic-energy metric,
    ``q̇ ← q̇ − M⁻¹ Φ_qᵀ (Φ_q M⁻¹ Φ_qᵀ)⁻¹ Φ_q q̇`` (the smallest change of kinetic energy that satisfies the
    velocity constraint). Pure JAX (``spd_solve`` only): jit-, vmap- and grad-able.

    Args:
        system: a :class:`~jaxlag.LagrangianSystem` with ``constraints``.
        q, qd: the state, shape ``(n,)`` each.
        params: the parameter dict.
        iterations: the number of position steps (a positive integer; default 3).

    Returns:
        ``(q, qd)``, the projected state.

    Raises:
        ValueError: the system has no constraints, or ``iterations`` is not a positive integer.

    Example:
        >>> import jax.numpy as jnp, jaxlag
        >>> from jaxlag.constraints import project
        >>> fb = jaxlag.models.four_bar()
        >>> q = jnp.asarray(fb.metadata["q0"]) + 1e-3   # off the manifold
        >>> qp, qdp = project(fb, q, jnp.array([1.0, 0.0, 0.0]), fb.defaults)
        >>> phi, phid = fb.constraint_residuals(qp, qdp, fb.defaults)
        >>> bool(jnp.max(jnp.abs(phi)) < 1e-12 and jnp.max(jnp.abs(phid)) < 1e-12)
        True
    """
    _need_constraints(system, "project")
    if isinstance(iterations, bool) or not isinstance(iterations, numbers.Integral) or iterations < 1:
        raise ValueError(f"project: iterations must be a positive integer, got {iterations!r}")
    phi = lambda x: system.constraints.phi(x, params)  # noqa: E731
    q = jnp.asarray(q, dtype=jnp.float64)
    qd = jnp.asarray(qd, dtype=jnp.float64)
    for _ in range(int(iterations)):
        J = jax.jacfwd(phi)(q)
        q = q - J.T @ spd_solve(J @ J.T, phi(q))
    J = jax.jacfwd(phi)(q)
    M = system.mass_matrix(q, qd, params)
    A = jnp.stack([spd_solve(M, J[i]) for i in range(J.shape[0])], axis=1)
    S = J @ A
    qd = qd - A @ spd_solve(0.5 * (S + S.T), J @ qd)
    return q, qd


def _coordinate_indices(system, fixed, m: int) -> list[int]:
    n = system.n
    if fixed is None:
        return list(range(n - m))
    if isinstance(fixed, (str, numbers.Integral)):
        fixed = (fixed,)
    out = []
    for c in fixed:
        if isinstance(c, str):
            if c not in system.coordinates:
                raise ValueError(f"consistent_state: {c!r} is not a coordinate of {system.name} {system.coordinates}")
            out.append(system.coordinates.index(c))
        elif isinstance(c, numbers.Integral) and not isinstance(c, bool) and -n <= int(c) < n:
            out.append(int(c) % n)
        else:
            raise ValueError(f"consistent_state: fixed takes coordinate names or indices in [0, {n}), got {c!r}")
    if len(set(out)) != len(out):
        raise ValueError(f"consistent_state: fixed names a coordinate twice: {fixed!r}")
    if n - len(out) < m:
        raise ValueError(
            f"consistent_state: {system.name} has {m} constraints, so at most {n - m} of its {n} coordinates can be "
            f"fixed; got {len(out)} ({fixed!r})"
        )
    return sorted(out)


def consistent_state(system, params, q, qd=None, *, fixed=None, iterations: int = 20):
    """A consistent state near ``(q, qd)``: the ``fixed`` coordinates kept, the others solved from the constraints.

    Positions: Newton's method on ``Φ(q) = 0`` in the free coordinates, starting from the given values (the
    branch of a mechanism with several assemblies, e.g. a four-bar's open or crossed form, is the one nearest to
    the guess). With more free coordinates than constraints, each step is the minimum-norm Gauss–Newton step.
    Velocities: the fixed coordinates' velocities are kept and the free ones solved from ``Φ_q q̇ = 0`` (minimum
    norm change of the given ones when there are more free coordinates than constraints).

    Args:
        system: a :class:`~jaxlag.LagrangianSystem` with ``constraints``.
        params: the parameter dict.
        q: the coordinates, shape ``(n,)``; the free ones are the starting guess.
        qd: the velocities, shape ``(n,)`` (default zeros).
        fixed: the coordinates to keep, by name or index (default: the first ``n − m``, e.g. a four-bar's crank).
        iterations: Newton steps (default 20, a fixed count so the function also traces).

    Returns:
        ``(q, qd)`` as float64 arrays.

    Raises:
        ValueError: the system has no constraints; ``fixed`` names an unknown coordinate or leaves fewer free
            coordinates than constraints; or (when called with concrete values) Newton's method did not reach
            ``max|Φ| <= tol`` (the loop cannot close for these parameters and fixed values, or the free coordinates
            are at a singular configuration); the message gives the residual.

    Example:
        >>> import jax.numpy as jnp, jaxlag
        >>> from jaxlag.constraints import consistent_state
        >>> fb = jaxlag.models.four_bar()
        >>> q, qd = consistent_state(fb, fb.defaults, jnp.array([1.2, 0.3, 1.5]), jnp.array([2.0, 0.0, 0.0]))
        >>> float(q[0]), float(qd[0])
        (1.2, 2.0)
        >>> phi, phid = fb.constraint_residuals(q, qd, fb.defaults)
        >>> bool(jnp.max(jnp.abs(phi)) < 1e-12 and jnp.max(jnp.abs(phid)) < 1e-12)
        True
    """
    _need_constraints(system, "consistent_state")
    c = system.constraints
    n = system.n
    q = jnp.asarray(q, dtype=jnp.float64)
    qd = jnp.zeros(n) if qd is None else jnp.asarray(qd, dtype=jnp.float64)
    if q.shape != (n,) or qd.shape != (n,):
        raise ValueError(f"consistent_state: q and qd must have shape ({n},); got {q.shape} and {qd.shape}")
    if isinstance(iterations, bool) or not isinstance(iterations, numbers.Integral) or iterations < 1:
        raise ValueError(f"consistent_state: iterations must be a positive integer, got {iterations!r}")
    fixed_idx = _coordinate_indices(system, fixed, system.n_constraints)
    free = tuple(i for i in range(n) if i not in fixed_idx)
    q, qd = _consistent_jit(system, free, int(iterations), params, q, qd)
    if _concrete(q, qd, params):
        res = float(np.max(np.abs(np.asarray(c.phi(q, params)))))
        if not res <= c.tol:
            coords = [system.coordinates[i] for i in fixed_idx]
            raise ValueError(
                f"consistent_state: {system.name}: no consistent state found near q={np.asarray(q).tolist()} with "
                f"{coords} fixed (max|phi| = {res:.3g} after {iterations} Newton steps, tol {c.tol:g}); the loop "
                "cannot close for these parameters and fixed values, or the free coordinates are at a singular "
                "configuration: change the fixed values, the guess, or fixed="
            )
    return q, qd


def _consistent_impl(system, free, iterations, params, q, qd):
    phi = lambda x: system.constraints.phi(x, params)  # noqa: E731
    free = np.asarray(free)

    def newton(_, q):
        Jd = jax.jacfwd(phi)(q)[:, free]
        return q.at[free].add(-(Jd.T @ spd_solve(Jd @ Jd.T, phi(q))))

    q = jax.lax.fori_loop(0, iterations, newton, q)  # one loop body to compile, any number of steps
    J = jax.jacfwd(phi)(q)
    Jd = J[:, free]
    qd = qd.at[free].add(-(Jd.T @ spd_solve(Jd @ Jd.T, J @ qd)))
    return q, qd


_consistent_jit = jax.jit(_consistent_impl, static_argnums=(0, 1, 2))


# ---------------------------------------------------------------------------------------------- projected runs
def simulate_projected(system, params, q0, qd0, ts, inputs=None, *, solver=None, iterations: int = 2):
    """:func:`jaxlag.simulate` with the state projected onto the manifold (:func:`project`) after every interval.

    Each sample interval ``[ts[k], ts[k+1]]`` is integrated by :func:`jaxlag.simulate_core` with ``solver`` (so
    with ``RK4(substeps=1)`` and ``ts`` spaced by the step, the projection follows every step), then the state is
    projected. The accelerations keep the system's Baumgarte terms (switch them off with ``baumgarte=None`` to see
    projection alone). The result is a :class:`jaxlag.Trajectory` at ``ts``; eager calls validate like
    :func:`jaxlag.simulate` (parameter names, a consistent initial state). Pure: jit-, vmap- and jacfwd-able
    (``RK4``; ``Dopri5`` restarts its step size at every interval).

    Args:
        system: a :class:`~jaxlag.LagrangianSystem` with ``constraints``.
        params: the parameter dict.
        q0, qd0: a consistent initial state (see :func:`consistent_state`), shape ``(n,)`` each.
        ts: the sample times, strictly increasing, shape ``(N,)``.
        inputs: ``None``, a :class:`~jaxlag.Signal`, samples ``(N, n_inputs)`` on ``ts`` or a callable ``u(t)``.
        solver: :class:`jaxlag.RK4` (default ``RK4()``) or :class:`jaxlag.Dopri5`.
        iterations: Gauss–Newton position steps per projection (default 2).

    Returns:
        A :class:`jaxlag.Trajectory` (``status`` as for :func:`jaxlag.simulate`: diverged, max_steps_reached or
        blew_up; ``stats`` empty).

    Raises:
        ValueError: the system has no constraints, a bad solver, bad parameter names, or an initial state that
            is inconsistent or at a singular configuration (eager calls).

    Example:
        >>> import jax, jax.numpy as jnp, jaxlag
        >>> from jaxlag.constraints import simulate_projected
        >>> fb = jaxlag.models.four_bar()
        >>> q0 = jnp.asarray(fb.metadata["q0"])
        >>> traj = simulate_projected(fb, fb.defaults, q0, jnp.zeros(3), jnp.linspace(0.0, 1.0, 101))
        >>> phi = jax.vmap(lambda q: fb.constraints.phi(q, fb.defaults))(traj.q)
        >>> bool(jnp.max(jnp.abs(phi)) < 1e-14), int(traj.status)
        (True, 0)
    """
    from .signals import Signal
    from .solvers import RK4, Dopri5, as_solver

    _need_constraints(system, "simulate_projected")
    solver = RK4() if solver is None else as_solver(solver)
    if not isinstance(solver, (RK4, Dopri5)):
        raise ValueError(f"simulate_projected runs jaxlag.RK4 or jaxlag.Dopri5, got {solver!r}")
    if isinstance(iterations, bool) or not isinstance(iterations, numbers.Integral) or iterations < 1:
        raise ValueError(f"simulate_projected: iterations must be a positive integer, got {iterations!r}")
    traced = not _concrete(params, q0, qd0, ts, inputs if isinstance(inputs, Signal) else None)
    ts = ts if isinstance(ts, jax.core.Tracer) else np.asarray(ts, dtype=np.float64)
    if inputs is not None and not isinstance(inputs, Signal) and not callable(inputs):
        arr = inputs if isinstance(inputs, jax.core.Tracer) else np.asarray(inputs, dtype=np.float64)
        if arr.ndim == 1 and system.n_inputs == 1:
            arr = arr[:, None]
        inputs = Signal(ts, arr)
    if not traced:
        system.check_params(params, "simulate_projected")
        t = np.asarray(ts)
        if t.ndim != 1 or t.shape[0] < 2 or not np.all(np.diff(t) > 0):
            raise ValueError(f"simulate_projected: ts must be strictly increasing, of at least 2 times; got {t!r}")
        system.check_state(q0, qd0, params)
    sig = inputs if (inputs is None or isinstance(inputs, Signal)) else None
    fn = None if sig is not None or inputs is None else inputs
    return _projected_jit(system, solver, int(iterations), fn, params, jnp.asarray(q0), jnp.asarray(qd0), ts, sig)


def _projected_impl(system, solver, iterations, input_callable, params, q0, qd0, ts, signal):
    from .simulate import Trajectory, simulate_core
    from .solvers import BLOW_UP_FACTOR, RESULTS

    inputs = signal if input_callable is None else input_callable

    def body(state, tt):
        q, qd = state
        tr = simulate_core(system, params, q, qd, tt, inputs, solver=solver)
        q1, qd1 = project(system, tr.q[-1], tr.qd[-1], params, iterations=iterations)
        return (q1, qd1), (q1, qd1, tr.status)

    pairs = jnp.stack([ts[:-1], ts[1:]], axis=1)
    _, (qs, qds, st) = jax.lax.scan(body, (q0, qd0), pairs)
    q = jnp.concatenate([q0[None], qs], axis=0)
    qd = jnp.concatenate([qd0[None], qds], axis=0)
    y = jnp.concatenate([q, qd], axis=1)
    status = jnp.where(jnp.any(st == int(RESULTS.max_steps_reached)), int(RESULTS.max_steps_reached), 0)
    y0 = jnp.concatenate([q0, qd0])
    blew_up = jnp.max(jnp.abs(y)) > BLOW_UP_FACTOR * (1.0 + jnp.max(jnp.abs(y0)))
    status = jnp.where(blew_up & (status == 0), int(RESULTS.blew_up), status)
    status = jnp.where(jnp.all(jnp.isfinite(y)), status, int(RESULTS.diverged))
    return Trajectory(t=ts, q=q, qd=qd, status=status.astype(jnp.int32), stats={})


_projected_jit = jax.jit(_projected_impl, static_argnums=(0, 1, 2, 3))
