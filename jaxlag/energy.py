"""Energy balance of a simulated (or measured) trajectory: ``E(t) − E(0) = W_in(t) − W_diss(t)``.

Contract
--------
``energy_balance(system, params, traj, inputs=None, *, quadrature="hermite") -> EnergyBalance``

For a :class:`~jaxlag.LagrangianSystem` with Lagrangian ``L``, Rayleigh dissipation ``D`` and applied
generalized forces ``Q_a`` (point forces by virtual work and direct generalized forces), Lagrange's
equations give the power balance

    dE/dt = q̇·Q_a − q̇·∂D/∂q̇ = P_in − P_diss,      E = q̇·∂L/∂q̇ − L   (= T + V for T quadratic in q̇),

so, integrated from the first sample,

    E(t) − E(0) = W_in(t) − W_diss(t),   W_in = ∫₀ᵗ P_in dt',   W_diss = ∫₀ᵗ P_diss dt'.

At every sample time ``traj.t`` the result holds ``E`` (``system.energy``), the accumulated works,
the powers (``P_diss = system.dissipated_power``, ``P_in = q̇·system.generalized_forces_at + P_diss``)
and the balance residual ``E(t) − E(0) + W_diss(t) − W_in(t)``: zero for the exact motion, so what it
shows is the integration error of the trajectory plus the quadrature error of the works. ``W_diss``
is the work removed by ``D`` (≥ 0 and non-decreasing for a dissipation that only removes energy, up
to the quadrature error); ``W_in`` is the work of every other generalized force, state-dependent ones
included (a friction written as a direct generalized force counts as input work).

Quadrature
----------
The works are accumulated interval by interval from the samples alone (no re-simulation), with the
state and its acceleration ``q̈ = system.accelerations`` at both ends of each interval:

* ``"hermite"`` (default) — the corrected trapezoid rule (Euler–Maclaurin end correction, the
  integral of the cubic Hermite interpolant of the power),

      ΔW_i = h/2 (P_i + P_{i+1}) + h²/12 (Ṗ_i − Ṗ_{i+1}),   h = t_{i+1} − t_i,

  with ``Ṗ = ∂P/∂t + ∂P/∂q·q̇ + ∂P/∂q̇·q̈ + ∂P/∂u·u̇`` by forward-mode autodiff. Its local error is
  ``h⁵ P⁽⁴⁾/720``: fourth order, the order of the default RK4 integrator, so for an RK4 trajectory the
  residual shrinks as ``h⁴`` and measures the simulation itself.
* ``"trapezoid"`` — ``ΔW_i = h/2 (P_i + P_{i+1})``, second order (for comparison).

Both work on non-uniform sample times. Every quantity at an interval end is evaluated with the input
that the integrators use on that interval (the input located at the interval's midpoint), so a
zero-order hold that jumps at a sample is integrated exactly like the simulation saw it. ``u̇`` is the
derivative of a callable ``u(t)`` (autodiff) or, for a :class:`~jaxlag.Signal` or input samples, the
slope of the input across the interval; that is exact when the signal's knots lie on the sample times
(samples given on ``traj.t``, as :func:`~jaxlag.simulate` takes them); with knots between samples the
power has kinks inside the intervals and no sample-based rule keeps its order.

``inputs`` is what was given to :func:`~jaxlag.simulate`: ``None`` (zero inputs), a ``Signal``, input
samples of shape ``(len(traj.t), n_inputs)`` (linear interpolation on ``traj.t``) or a callable.

Pure and traceable: works under ``jit`` (the system is static), ``vmap`` (e.g. over a batch of
trajectories and parameter sets) and ``grad``; float64 throughout. Called on concrete arrays it first
checks its arguments (a trajectory of another system, shapes, NaN/inf, times not increasing, missing
parameters, input channels) and raises a ``ValueError``/``TypeError`` naming the problem.

Example
-------
>>> import jax.numpy as jnp, jaxlag
>>> cart = jaxlag.models.cart_pendulum()
>>> ts = jnp.linspace(0.0, 5.0, 501)
>>> traj = jaxlag.simulate(system=cart, params=cart.defaults, q0=jnp.array([0.1, 1.0]),
...                        qd0=jnp.zeros(2), ts=ts)
>>> bal = jaxlag.energy_balance(cart, cart.defaults, traj)
>>> bool(bal.dissipated_work[-1] > 0.1 * bal.energy[0]), bool(abs(bal.residual).max() < 1e-6)
(True, True)
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .signals import Signal, as_input_fn
from .system import LagrangianSystem

__all__ = ["energy_balance", "EnergyBalance", "QUADRATURES"]

QUADRATURES = ("hermite", "trapezoid")


class EnergyBalance(NamedTuple):
    """Energy balance at the sample times ``t`` (all arrays of shape ``(N,)``, float64, SI units of the model).

    ``energy`` E = q̇·∂L/∂q̇ − L (= T + V); ``dissipated_work`` W_diss(t) = ∫₀ᵗ q̇·∂D/∂q̇ dt';
    ``input_work`` W_in(t) = ∫₀ᵗ q̇·Q_a dt' (point forces and direct generalized forces);
    ``residual`` E(t) − E(0) + W_diss(t) − W_in(t) (zero for the exact motion);
    ``dissipated_power`` and ``input_power`` at the samples (right limits; left limit at the last sample).

    Attributes:
        t: the sample times of the trajectory.
        energy: mechanical energy ``E`` at each sample.
        dissipated_work: ``W_diss(t)``, work removed by the Rayleigh dissipation since ``t[0]``.
        input_work: ``W_in(t)``, work done by the point and direct generalized forces since ``t[0]``.
        residual: ``E(t) − E(0) + W_diss(t) − W_in(t)``: the balance error, a measure of the simulation.
        dissipated_power: ``q̇·∂D/∂q̇`` at each sample.
        input_power: ``q̇·Q_a`` at each sample.

    Example:
        >>> import jax.numpy as jnp, jaxlag
        >>> cart = jaxlag.models.cart_pendulum()
        >>> traj = jaxlag.simulate(system=cart, params=cart.defaults, q0=jnp.array([0.1, 1.0]), qd0=jnp.zeros(2),
        ...                        ts=jnp.linspace(0.0, 5.0, 501))
        >>> eb = jaxlag.energy_balance(cart, cart.defaults, traj)  # no input: the damper takes what E loses
        >>> eb._fields[:3], eb.energy.shape, float(eb.input_work[-1])
        (('t', 'energy', 'dissipated_work'), (501,), 0.0)
    """

    t: jax.Array
    energy: jax.Array
    dissipated_work: jax.Array
    input_work: jax.Array
    residual: jax.Array
    dissipated_power: jax.Array
    input_power: jax.Array


def _is_traced(*xs) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for x in xs for leaf in jax.tree_util.tree_leaves(x))


def _trajectory_arrays(traj):
    try:
        t, q, qd = traj.t, traj.q, traj.qd
    except AttributeError:
        raise TypeError(
            f"traj must be a jaxlag.Trajectory (or any object with t, q and qd arrays), got {type(traj).__name__}"
        ) from None
    return t, q, qd


def _validate(system, params, t, q, qd, inputs):
    if not isinstance(system, LagrangianSystem):
        raise TypeError(f"energy_balance needs a jaxlag.LagrangianSystem as system, got {type(system).__name__}")
    t, q, qd = (np.asarray(a, dtype=float) for a in (t, q, qd))
    n = system.n
    if t.ndim != 1 or t.shape[0] < 2:
        if t.ndim == 2:
            raise ValueError(
                f"traj.t has shape {t.shape}: a batch of trajectories; map over it with "
                "jax.vmap(lambda tr: jaxlag.energy_balance(system, params, tr))"
            )
        raise ValueError(f"traj.t must be a 1-D array of at least 2 sample times; got shape {t.shape}")
    N = t.shape[0]
    for name, a in (("q", q), ("qd", qd)):
        if a.ndim != 2 or a.shape[0] != N:
            raise ValueError(f"traj.{name} must have shape (len(traj.t), n) = ({N}, {n}); got {a.shape}")
        if a.shape[1] != n:
            raise ValueError(
                f"traj.{name} has {a.shape[1]} coordinates but system {system.name!r} has {n} "
                f"{system.coordinates}: is this the trajectory of another system?"
            )
    for name, a in (("t", t), ("q", q), ("qd", qd)):
        bad = np.argwhere(~np.isfinite(a))
        if bad.size:
            raise ValueError(
                f"traj.{name} contains NaN or inf at index {tuple(int(i) for i in bad[0])}"
                + ("; the simulation diverged (see traj.status)" if name != "t" else "")
            )
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise ValueError(f"traj.t must be strictly increasing; t[{i}] = {t[i]!r} <= t[{i - 1}] = {t[i - 1]!r}")
    system.check_params(params, "energy_balance")
    if isinstance(params, dict):
        for k, v in params.items():
            if not np.all(np.isfinite(np.asarray(v, dtype=float))):
                raise ValueError(f"parameter {k!r} is NaN or inf")
    if inputs is not None and system.n_inputs == 0:
        raise ValueError(f"inputs were given but system {system.name!r} has no input channels")
    if isinstance(inputs, Signal):
        if inputs.n_inputs != system.n_inputs:
            raise ValueError(
                f"inputs have {inputs.n_inputs} channels but system {system.name!r} has "
                f"{system.n_inputs} inputs {system.inputs}"
            )
    elif inputs is not None and not callable(inputs):
        u = np.asarray(inputs, dtype=float)
        if u.ndim == 1 and system.n_inputs == 1:
            u = u[:, None]
        if u.shape != (N, system.n_inputs):
            raise ValueError(
                f"input samples must have shape (len(traj.t), n_inputs) = ({N}, {system.n_inputs}) "
                f"for inputs {system.inputs}; got {u.shape}"
            )
        bad = np.argwhere(~np.isfinite(u))
        if bad.size:
            raise ValueError(f"input samples contain NaN or inf at row {int(bad[0][0])}, channel {int(bad[0][1])}")


def energy_balance(system, params, traj, inputs=None, *, quadrature: str = "hermite") -> EnergyBalance:
    """Mechanical energy, dissipated and input work, and the balance residual at the samples of ``traj``.

    ``inputs`` are the inputs the trajectory was simulated (or measured) with, as given to
    :func:`~jaxlag.simulate`. See the module docstring (:mod:`jaxlag.energy`) for the maths, the
    quadrature and its order.

    Args:
        system: the :class:`~jaxlag.LagrangianSystem`.
        params: its parameter values (e.g. ``FitResult.all_params``).
        traj: a :class:`~jaxlag.Trajectory`, or anything with ``t``, ``q`` and ``qd`` arrays of shapes
            ``(N,)``, ``(N, n)``, ``(N, n)``.
        inputs: the inputs: a :class:`~jaxlag.Signal`, a callable ``u(t)``, or samples ``(N, n_inputs)``
            at ``traj.t`` (``None``: no inputs).
        quadrature: ``"hermite"`` (default; fourth order, like RK4, from the powers and their rates) or
            ``"trapezoid"`` (second order, for comparison).

    Returns:
        An :class:`EnergyBalance` at the samples ``traj.t``.

    Raises:
        ValueError: an unknown ``quadrature``, unknown or missing parameter names, or shapes that do not
            fit the system.
        TypeError: ``system`` is not a :class:`~jaxlag.LagrangianSystem`.

    Example:
        >>> import jax.numpy as jnp, jaxlag
        >>> cart = jaxlag.models.cart_pendulum()
        >>> traj = jaxlag.simulate(system=cart, params=cart.defaults, q0=jnp.array([0.1, 1.0]), qd0=jnp.zeros(2),
        ...                        ts=jnp.linspace(0.0, 5.0, 501))
        >>> eb = jaxlag.energy_balance(cart, cart.defaults, traj)
        >>> lost = eb.energy[0] - eb.energy[-1]  # E lost = work dissipated, to the integrator's accuracy
        >>> bool(lost > 0), bool(abs(lost - eb.dissipated_work[-1]) < 1e-6)
        (True, True)
    """
    if quadrature not in QUADRATURES:
        raise ValueError(f"unknown quadrature {quadrature!r}; choose one of {QUADRATURES}")
    t, q, qd = _trajectory_arrays(traj)
    if not _is_traced(params, t, q, qd, inputs):
        _validate(system, params, t, q, qd, inputs)
    elif not isinstance(system, LagrangianSystem):
        raise TypeError(f"energy_balance needs a jaxlag.LagrangianSystem as system, got {type(system).__name__}")
    else:
        system.check_params(params, "energy_balance")  # names only: works on traced values too
    as_jnp = lambda a: a if isinstance(a, jax.core.Tracer) else jnp.asarray(a, dtype=jnp.float64)
    t, q, qd = as_jnp(t), as_jnp(q), as_jnp(qd)
    if inputs is not None and not isinstance(inputs, Signal) and not callable(inputs):
        u = as_jnp(inputs)
        if u.ndim == 1 and system.n_inputs == 1:
            u = u[:, None]
        inputs = Signal(t, u)
    signal = inputs if (inputs is None or isinstance(inputs, Signal)) else None
    fn = None if signal is not None or inputs is None else inputs
    return _energy_balance_jit(system, quadrature, fn, params, t, q, qd, signal)


@partial(jax.jit, static_argnums=(0, 1, 2))
def _energy_balance_jit(system, quadrature, input_callable, params, t, q, qd, signal):
    inputs = signal if input_callable is None else input_callable
    u_fn = as_input_fn(inputs, system.n_inputs)

    def powers(ti, qi, qdi, ui):
        P_diss = system.dissipated_power(qi, qdi, params)
        P_in = qdi @ system.generalized_forces_at(ti, qi, qdi, params, ui) + P_diss
        return jnp.stack([P_diss, P_in])

    def input_rate(ti, t_ref, t0, t1):
        if input_callable is not None:  # a smooth u(t): its derivative by autodiff
            return jax.jvp(lambda s: u_fn(s, t_ref), (ti,), (jnp.ones_like(ti),))[1]
        if signal is None:  # no inputs
            return jnp.zeros((system.n_inputs,))
        # a sampled signal: its slope across the interval (exact for knots on the sample times)
        return (u_fn(t1, t_ref) - u_fn(t0, t_ref)) / (t1 - t0)

    def end(ti, qi, qdi, t_ref, t0, t1):
        """Power and its time derivative along the motion at one end of the interval [t0, t1]."""
        ui = u_fn(ti, t_ref)
        if quadrature == "trapezoid":
            return powers(ti, qi, qdi, ui), jnp.zeros(2)
        qdd = system.accelerations(ti, qi, qdi, params, ui)
        udot = input_rate(ti, t_ref, t0, t1)
        return jax.jvp(powers, (ti, qi, qdi, ui), (jnp.ones_like(ti), qdi, qdd, udot))

    t0, t1 = t[:-1], t[1:]
    t_ref = 0.5 * (t0 + t1)
    ends = jax.vmap(end)
    P0, dP0 = ends(t0, q[:-1], qd[:-1], t_ref, t0, t1)
    P1, dP1 = ends(t1, q[1:], qd[1:], t_ref, t0, t1)
    h = (t1 - t0)[:, None]
    dW = 0.5 * h * (P0 + P1) + h * h / 12.0 * (dP0 - dP1)
    W = jnp.concatenate([jnp.zeros((1, 2), dW.dtype), jnp.cumsum(dW, axis=0)], axis=0)
    E = jax.vmap(lambda qi, qdi: system.energy(qi, qdi, params))(q, qd)
    P = jnp.concatenate([P0, P1[-1:]], axis=0)
    W_diss, W_in = W[:, 0], W[:, 1]
    return EnergyBalance(
        t=t,
        energy=E,
        dissipated_work=W_diss,
        input_work=W_in,
        residual=E - E[0] + W_diss - W_in,
        dissipated_power=P[:, 0],
        input_power=P[:, 1],
    )
