"""Equations of motion of a mechanism from its Lagrangian, by automatic differentiation.

Contract
--------
A :class:`LagrangianSystem` is an immutable, hashable description that closes over plain JAX
functions and holds no arrays. Parameters are always an explicit argument ``params``: a dict of named
scalars (any pytree works, but parameter-name checks need a dict). With ``q, qd`` of shape ``(n,)``
and inputs ``u`` of shape ``(n_inputs,)``:

* ``L(q, qd, p) = T(q, qd, p) - V(q, p)`` (or a user ``lagrangian``);
* mass matrix ``M(q, qd) = ∂²L/∂q̇²`` (symmetric positive definite for a physical system);
* generalized forces ``Q = Σ_j (∂r_j/∂q)ᵀ F_j  +  Q_direct(t, q, qd, p, u)  -  ∂D/∂q̇``, from point
  forces by virtual work, a direct generalized-force function and a Rayleigh dissipation ``D``;
* forcing ``f = ∂L/∂q - (∂²L/∂q̇∂q) q̇ + Q`` (sympy's ``forcing``: the right-hand side of
  ``M q̈ = f``);
* accelerations ``q̈ = M⁻¹ f``, by :func:`jaxlag.linalg.spd_solve` (closed form or unrolled
  Cholesky; never a pseudo-inverse);
* energy ``E = q̇·∂L/∂q̇ - L``.

Every method is a pure function of its array arguments and works under ``jit``, ``vmap``, ``grad``
and ``jacfwd`` with respect to params, states and inputs. Definitions are checked once, abstractly
(``jax.eval_shape``), when the system is built: a kinetic energy that returns a vector, or a point
force whose point and force dimensions differ, raises a ``ValueError`` naming the function and the
shapes found.

Example
-------
>>> import jax.numpy as jnp, jaxlag
>>> pend = jaxlag.LagrangianSystem(
...     kinetic=lambda q, qd, p: 0.5 * p["m"] * p["l"] ** 2 * qd[0] ** 2,
...     potential=lambda q, p: -p["m"] * p["g"] * p["l"] * jnp.cos(q[0]),
...     coordinates=("theta",))
>>> p = {"m": 1.0, "l": 1.0, "g": 9.81}
>>> pend.accelerations(0.0, jnp.array([0.5]), jnp.array([0.0]), p)
Array([-4.70316...], dtype=float64)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp

from .linalg import spd_solve

__all__ = ["LagrangianSystem", "PointForce", "ParameterError", "check_param_names"]


class ParameterError(ValueError, KeyError):
    """Parameter names that do not match a system's: some are missing or some are unknown.

    A ``ValueError`` (bad input); also a ``KeyError``, so that code written when a missing name raised
    ``KeyError`` keeps working. Raised by :meth:`LagrangianSystem.check_params` (and so by
    :func:`jaxlag.simulate`, :func:`jaxlag.simulate_core` and the fits); the message lists the missing and
    the unknown names and the system's parameters.

    Example:
        >>> import jaxlag
        >>> cart = jaxlag.models.cart_pendulum()
        >>> try:
        ...     cart.check_params({**cart.defaults, "mass": 1.0})
        ... except jaxlag.ParameterError as e:
        ...     isinstance(e, ValueError), "mass" in str(e)
        (True, True)
    """

    __str__ = Exception.__str__  # the message as written (KeyError would quote it)


def check_param_names(params, names: Sequence[str], label: str, caller: str | None = None) -> None:
    """Raise :class:`ParameterError` unless the keys of ``params`` are exactly ``names``.

    The one check behind :meth:`LagrangianSystem.check_params`, for code that holds its own list of
    names (a parameter vector's order, say). Only the keys are read; a ``params`` that is not a mapping
    is not checked.

    Args:
        params: the parameter values, a mapping of name to value.
        names: the valid names, all of them needed.
        label: what the names belong to, for the message (e.g. the system's name ``"cart_pendulum"``).
        caller: the public function's name, put before ``label`` in the message (default: none).

    Raises:
        ParameterError: names are missing or unknown; the message lists both and the valid names.

    Example:
        >>> check_param_names({"m": 1.0}, ("m",), "model")
        >>> try:
        ...     check_param_names({"mass": 1.0}, ("m",), "model")
        ... except ValueError as e:
        ...     print(e)
        model: params lack ['m'] and have unknown name(s) ['mass']; the system's parameters are ['m']
    """
    if not isinstance(params, Mapping):
        return
    missing = [k for k in names if k not in params]
    unknown = [k for k in params if k not in names]
    if missing or unknown:
        parts = [f"params lack {missing}"] if missing else []
        if unknown:
            parts.append(f"{'have' if missing else 'params have'} unknown name(s) {unknown}")
        what = " and ".join(parts)
        where = f"{caller}: {label}" if caller else label
        raise ParameterError(f"{where}: {what}; the system's parameters are {list(names)}")


@dataclass(frozen=True, eq=False)
class PointForce:
    """A force ``F(t, q, qd, params, u)`` applied at the point ``r(q, params)``.

    Its generalized force follows from virtual work, ``Q = (∂r/∂q)ᵀ F``, with the Jacobian by
    autodiff. ``r`` and ``F`` must return vectors of the same length (2 in a plane, 3 in space).

    Args:
        point: ``r(q, params) -> (d,)``, the point of application in an inertial frame.
        force: ``F(t, q, qd, params, u) -> (d,)``, the force there, in the same frame; ``u`` is the
            system's input vector at time ``t``.
        name: a label used in messages.

    Raises:
        ValueError: (when the :class:`LagrangianSystem` is built) ``point`` and ``force`` return vectors of
            different lengths; the message names the force and the shapes.

    Example:
        >>> import jax.numpy as jnp, jaxlag
        >>> push = jaxlag.PointForce(point=lambda q, p: jnp.array([q[0], 0.0]),
        ...                          force=lambda t, q, qd, p, u: jnp.array([u[0], 0.0]), name="F at the cart")
        >>> push.generalized(0.0, jnp.array([0.1, 0.2]), jnp.zeros(2), {}, jnp.array([3.0])).tolist()
        [3.0, 0.0]
    """

    point: Callable
    force: Callable
    name: str = "point force"

    def generalized(self, t, q, qd, params, u):
        J = jax.jacfwd(self.point)(q, params)
        return J.T @ self.force(t, q, qd, params, u)


class _KeyRecorder(dict):
    """A params stand-in that records which names a user function reads."""

    def __init__(self, value):
        super().__init__()
        self.seen: list[str] = []
        self._value = value

    def __getitem__(self, key):
        if key not in self.seen:
            self.seen.append(key)
        return self._value

    def __contains__(self, key):
        return True

    def get(self, key, default=None):
        return self[key]


@dataclass(frozen=True, eq=False)
class LagrangianSystem:
    """A mechanism described by its Lagrangian, dissipation and applied forces.

    Parameters
    ----------
    kinetic, potential:
        ``T(q, qd, params) -> scalar`` and ``V(q, params) -> scalar``. Give these or ``lagrangian``.
    lagrangian:
        ``L(q, qd, params) -> scalar``.
    dissipation:
        Rayleigh function ``D(q, qd, params) -> scalar``; contributes ``-∂D/∂q̇``.
    forces:
        A sequence of :class:`PointForce`.
    generalized_forces:
        Direct generalized forces ``Q(t, q, qd, params, u) -> (n,)``.
    coordinates, inputs:
        Names of the generalized coordinates (this fixes ``n``) and of the input channels.
    parameters:
        Optional mapping of parameter names to default values (or a sequence of names). When it is not
        given, the names are found by tracing the user functions with a recording dict.
    name:
        A label used in messages.
    units:
        Optional mapping of parameter and coordinate names to units (documentation and reports).
    metadata:
        Free-form extras; the model library stores a default initial state (``"q0"``, ``"qd0"``) and a
        default excitation ``"excitation"(ts) -> (len(ts), n_inputs)`` here.

    Raises
    ------
    ValueError
        Neither ``lagrangian`` nor ``kinetic``, both, no ``coordinates``, or a function that returns the
        wrong shape (the message names the function and the shapes found).
    TypeError
        An entry of ``forces`` that is not a :class:`PointForce`.

    Example
    -------
    >>> import jax.numpy as jnp, jaxlag
    >>> pend = jaxlag.LagrangianSystem(kinetic=lambda q, qd, p: 0.5 * p["m"] * qd[0] ** 2,
    ...                                potential=lambda q, p: 0.5 * p["k"] * q[0] ** 2,
    ...                                coordinates=("x",), parameters={"m": 2.0, "k": 8.0})
    >>> pend.parameter_names, pend.accelerations(0.0, jnp.array([0.5]), jnp.zeros(1), pend.defaults).tolist()
    (('m', 'k'), [-2.0])
    """

    kinetic: Callable | None = None
    potential: Callable | None = None
    lagrangian: Callable | None = None
    dissipation: Callable | None = None
    forces: Sequence[PointForce] = ()
    generalized_forces: Callable | None = None
    coordinates: Sequence[str] = ()
    inputs: Sequence[str] = ()
    parameters: Mapping[str, float] | Sequence[str] | None = None
    name: str = "LagrangianSystem"
    units: Mapping[str, str] = field(default_factory=dict)
    metadata: Mapping[str, object] = field(default_factory=dict)
    _parameter_names: tuple[str, ...] = field(init=False, repr=False)
    _parameter_set: frozenset[str] = field(init=False, repr=False)

    def __post_init__(self):
        if self.lagrangian is None and self.kinetic is None:
            raise ValueError("LagrangianSystem needs either lagrangian=L(q, qd, p) or kinetic=T(q, qd, p)")
        if self.lagrangian is not None and (self.kinetic is not None or self.potential is not None):
            raise ValueError("give either lagrangian= or kinetic=/potential=, not both")
        if not self.coordinates:
            raise ValueError("LagrangianSystem needs coordinates=(names...) to fix the number of coordinates")
        object.__setattr__(self, "coordinates", tuple(self.coordinates))
        object.__setattr__(self, "inputs", tuple(self.inputs))
        forces = tuple(self.forces)
        for f in forces:
            if not isinstance(f, PointForce):
                raise TypeError(f"forces= takes jaxlag.PointForce objects, got {type(f).__name__}")
        object.__setattr__(self, "forces", forces)
        object.__setattr__(self, "units", dict(self.units))
        object.__setattr__(self, "metadata", dict(self.metadata))
        object.__setattr__(self, "_parameter_names", self._check_definitions())
        object.__setattr__(self, "_parameter_set", frozenset(self._parameter_names))

    # ------------------------------------------------------------------ sizes and names
    @property
    def n(self) -> int:
        """Number of generalized coordinates."""
        return len(self.coordinates)

    @property
    def n_inputs(self) -> int:
        return len(self.inputs)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names of the parameters the user functions read (declared or found by tracing)."""
        return self._parameter_names

    @property
    def defaults(self) -> dict[str, float]:
        """Declared default parameter values (empty if none were declared)."""
        if isinstance(self.parameters, Mapping):
            return {k: float(v) for k, v in self.parameters.items()}
        return {}

    def check_params(self, params, caller: str | None = None) -> None:
        """Check the names in ``params`` against :attr:`parameter_names`, eagerly (names only).

        Every public function that takes ``params`` (:func:`jaxlag.simulate`,
        :func:`jaxlag.energy_balance`, ``identification.equation_error.predict_inputs``,
        ``required_forces``, ``equation_residuals``) calls this one check before it traces anything, so a
        typo fails at once with the same message everywhere. Only the dict keys are read, so it also
        works when the values are tracers. A ``params`` that is not a mapping (any other pytree) is
        not checked.

        Args:
            params: the parameter values, a mapping of name to value.
            caller: the public function's name, used in the message (default: none).

        Raises:
            ParameterError: (a ``ValueError``, and a ``KeyError`` for code written against the earlier
                behaviour) when a needed name is missing or a given name is not a parameter of the
                system; the message names both lists and the system's parameters.

        Example:
            >>> import jaxlag
            >>> pend = jaxlag.models.damped_pendulum()
            >>> try:
            ...     pend.check_params({"m": 1.0, "l": 1.0, "b": 0.1, "gg": 9.81}, "simulate")
            ... except ValueError as e:
            ...     print(str(e).split(";")[0])
            simulate: damped_pendulum: params lack ['g'] and have unknown name(s) ['gg']
        """
        if type(params) is dict and params.keys() == self._parameter_set:
            return  # the common case, at C speed: every name there and no other
        check_param_names(params, self._parameter_names, self.name, caller)

    # ------------------------------------------------------------------ the mechanics
    def L(self, q, qd, params):
        """The Lagrangian ``T - V``."""
        if self.lagrangian is not None:
            return self.lagrangian(q, qd, params)
        L = self.kinetic(q, qd, params)
        if self.potential is not None:
            L = L - self.potential(q, params)
        return L

    def mass_matrix(self, q, qd, params):
        """``M = ∂²L/∂q̇²`` (for a natural system it depends on ``q`` only)."""
        return jax.hessian(self.L, argnums=1)(q, qd, params)

    def momentum(self, q, qd, params):
        """Generalized momentum ``p = ∂L/∂q̇``."""
        return jax.grad(self.L, argnums=1)(q, qd, params)

    def generalized_forces_at(self, t, q, qd, params, u=None):
        """Total non-conservative generalized force ``Q`` (point forces, direct forces, dissipation)."""
        u = self._u(u)
        Q = jnp.zeros(self.n, dtype=jnp.result_type(q, qd, float))
        for f in self.forces:
            Q = Q + f.generalized(t, q, qd, params, u)
        if self.generalized_forces is not None:
            Q = Q + self.generalized_forces(t, q, qd, params, u)
        if self.dissipation is not None:
            Q = Q - jax.grad(self.dissipation, argnums=1)(q, qd, params)
        return Q

    def mass_matrix_and_forcing(self, t, q, qd, params, u=None):
        """``(M, f)`` with ``M q̈ = f``: one pass shares the derivatives of ``∂L/∂q̇``."""

        def dL_dqd(q_, qd_):
            return jax.grad(self.L, argnums=1)(q_, qd_, params)

        dL_dq = jax.grad(self.L, argnums=0)(q, qd, params)
        # (∂²L/∂q̇∂q) q̇ as one forward-mode directional derivative
        _, coriolis = jax.jvp(lambda q_: dL_dqd(q_, qd), (q,), (qd,))
        M = jax.jacfwd(lambda qd_: dL_dqd(q, qd_))(qd)
        f = dL_dq - coriolis + self.generalized_forces_at(t, q, qd, params, u)
        return M, f

    def forcing(self, t, q, qd, params, u=None):
        """Right-hand side ``f`` of ``M q̈ = f`` (sympy's ``forcing``)."""
        return self.mass_matrix_and_forcing(t, q, qd, params, u)[1]

    def accelerations(self, t, q, qd, params, u=None):
        """``q̈`` from ``M q̈ = ∂L/∂q - (∂²L/∂q̇∂q) q̇ + Q``, by a small SPD solve."""
        M, f = self.mass_matrix_and_forcing(t, q, qd, params, u)
        return spd_solve(M, f)

    def rhs(self, t, state, params, u=None):
        """First-order form: ``state = (q, qd)`` concatenated, returns ``(qd, q̈)`` concatenated."""
        n = self.n
        q, qd = state[:n], state[n:]
        return jnp.concatenate([qd, self.accelerations(t, q, qd, params, u)])

    def energy(self, q, qd, params):
        """Mechanical energy ``E = q̇·∂L/∂q̇ - L`` (conserved when there are no forces)."""
        return qd @ self.momentum(q, qd, params) - self.L(q, qd, params)

    def dissipated_power(self, q, qd, params):
        """Power removed by the dissipation, ``q̇·∂D/∂q̇`` (``2D`` for a quadratic ``D``)."""
        if self.dissipation is None:
            return jnp.zeros((), dtype=jnp.result_type(qd, float))
        return qd @ jax.grad(self.dissipation, argnums=1)(q, qd, params)

    def _u(self, u):
        if u is None:
            return jnp.zeros((self.n_inputs,))
        return u

    # ------------------------------------------------------------------ checks
    def _check_definitions(self) -> tuple[str, ...]:
        n, m = self.n, self.n_inputs
        q = jax.ShapeDtypeStruct((n,), jnp.float64)
        t = jax.ShapeDtypeStruct((), jnp.float64)
        u = jax.ShapeDtypeStruct((m,), jnp.float64)
        declared = self.parameters
        if isinstance(declared, Mapping):
            params = {k: jax.ShapeDtypeStruct((), jnp.float64) for k in declared}
            rec = None
        else:
            rec = _KeyRecorder(jnp.float64(1.0))
            params = rec

        def shape_of(fn, label, *args):
            try:
                if rec is None:
                    out = jax.eval_shape(fn, *args, params)
                else:
                    out = jax.eval_shape(lambda *a: fn(*a, rec), *args)
            except KeyError as e:
                raise KeyError(
                    f"{self.name}: {label} reads parameter {e} that is not among the declared parameters "
                    f"{list(declared) if declared is not None else []}"
                ) from None
            return out

        def want_scalar(fn, label, *args):
            out = shape_of(fn, label, *args)
            if not hasattr(out, "shape") or out.shape != ():
                found = getattr(out, "shape", type(out).__name__)
                raise ValueError(
                    f"{self.name}: {label} must return a scalar, but for q of shape ({n},) it returned "
                    f"shape {found}; sum the terms into one energy"
                )

        if self.lagrangian is not None:
            want_scalar(self.lagrangian, "lagrangian(q, qd, params)", q, q)
        else:
            want_scalar(self.kinetic, "kinetic(q, qd, params)", q, q)
            if self.potential is not None:
                want_scalar(self.potential, "potential(q, params)", q)
        if self.dissipation is not None:
            want_scalar(self.dissipation, "dissipation(q, qd, params)", q, q)
        for i, f in enumerate(self.forces):
            r = shape_of(f.point, f"forces[{i}].point(q, params)", q)
            F = shape_of(
                lambda t_, q_, qd_, u_, p_, f=f: f.force(t_, q_, qd_, p_, u_),
                f"forces[{i}].force(t, q, qd, params, u)",
                t,
                q,
                q,
                u,
            )
            if getattr(r, "ndim", None) != 1 or getattr(F, "shape", None) != r.shape:
                raise ValueError(
                    f"{self.name}: forces[{i}] ({f.name}) must give a point r(q, params) and a force "
                    f"F(t, q, qd, params, u) as vectors of the same length; found r of shape "
                    f"{getattr(r, 'shape', r)} and F of shape {getattr(F, 'shape', F)}"
                )
        if self.generalized_forces is not None:
            Q = shape_of(
                lambda t_, q_, qd_, u_, p_: self.generalized_forces(t_, q_, qd_, p_, u_),
                "generalized_forces(t, q, qd, params, u)",
                t,
                q,
                q,
                u,
            )
            if getattr(Q, "shape", None) != (n,):
                raise ValueError(
                    f"{self.name}: generalized_forces(t, q, qd, params, u) must return shape ({n},) "
                    f"(one entry per coordinate {self.coordinates}); it returned {getattr(Q, 'shape', Q)}"
                )
        if isinstance(declared, Mapping):
            return tuple(declared)
        if declared is not None:
            return tuple(declared)
        return tuple(rec.seen)

    def check_state(self, q0, qd0, params) -> None:
        """Eager check that the mass matrix is symmetric positive definite at ``(q0, qd0)``."""
        import numpy as np

        from .linalg import is_positive_definite

        # host arrays go to the jitted function as they are (its C++ dispatch transfers them)
        M = np.asarray(
            _mass_matrix_jit(self, np.asarray(q0, dtype=np.float64), np.asarray(qd0, dtype=np.float64), params)
        )
        ok, cond = is_positive_definite(M)
        if not ok:
            raise ValueError(
                f"{self.name}: the mass matrix ∂²L/∂q̇² is not positive definite at q0={np.asarray(q0).tolist()} "
                f"(eigenvalues {np.linalg.eigvalsh(0.5 * (M + M.T)).tolist()}); check that masses and "
                "inertias are positive and that every coordinate carries kinetic energy"
            )

    def __repr__(self):
        return (
            f"LagrangianSystem(name={self.name!r}, coordinates={self.coordinates}, inputs={self.inputs}, "
            f"parameters={list(self._parameter_names)})"
        )


@partial(jax.jit, static_argnums=0)
def _mass_matrix_jit(system, q, qd, params):
    return system.mass_matrix(q, qd, params)
