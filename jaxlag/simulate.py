"""``simulate``: the one front door for integrating a :class:`~jaxlag.LagrangianSystem`.

Contract
--------
``simulate(system=, params=, q0=, qd0=, ts=, inputs=None, *, solver=jaxlag.RK4(), ...)`` returns a
:class:`Trajectory` whose ``t``, ``q`` and ``qd`` are given at exactly the requested sample times
``ts`` (``q[0] == q0``). The integration runs in one ``lax.scan`` over the sample intervals; every
solver is jit-compiled once per (system, solver object, shapes), vmappable over params, initial
states and inputs, and differentiable in forward mode (``jacfwd``) and reverse mode (``grad``; for
``Dopri5`` pass ``loop="scan"``).

Solvers are objects that own their options (:mod:`jaxlag.solvers`): :class:`~jaxlag.RK4` (default,
``substeps`` fixed steps per interval), :class:`~jaxlag.Dopri5` (adaptive, ``rtol``/``atol``, at most
``max_steps`` attempts per interval, ``loop``), :class:`~jaxlag.ImplicitMidpoint` (symplectic,
``substeps`` per interval, ``iterations`` fixed-point sweeps). The strings ``"rk4"``, ``"dopri5"`` and
``"midpoint"`` with the flat keywords ``substeps``, ``rtol``, ``atol``, ``max_substeps``, ``loop``,
``iterations`` still work; a keyword that the chosen solver does not use raises ``ValueError``.

``fast_math=True`` evaluates float64 sin/cos with :mod:`jaxlag.fastmath` (≤ 1 ulp, vectorisable), carries
the RK4 state as separate scalars (under ``vmap``: one contiguous ``(B,)`` array per component) and
compiles :func:`simulate` with :data:`FAST_MATH_COMPILER_OPTIONS` (512-bit vectors). Measured on the
cart-pendulum with per-trajectory parameters (2-core AVX-512 machine, CPU time): 1.6–1.7× the default
at B = 1024 and 4096; for one trajectory no gain (0.93–1.13×, within the noise). Use it for batches
(``identification/BATCH.md`` has the profile).

Status
------
``Trajectory.status`` is an int32 code, a value of the enum :class:`~jaxlag.RESULTS`:
``successful`` (0), ``diverged`` (1: the state became non-finite; ``q``/``qd`` after that point are
not meaningful), ``max_steps_reached`` (2: the adaptive solver ran out of steps), ``blew_up`` (3: the
state stayed finite but some sampled component exceeds ``1e6 · (1 + max|y0|)`` in magnitude, with
``y0 = (q0, qd0)``, :data:`jaxlag.solvers.BLOW_UP_FACTOR` = 1e6: a step far too large for a stiff
system, or a model made unstable by its parameters). ``Trajectory.message`` gives the member's remedy
text. Called eagerly, ``simulate`` warns on a non-zero status, or raises if ``throw=True``; under
``jit``/``vmap`` the status is returned per trajectory.

The blow-up bound is relative to each trajectory's own initial state (a cart that starts at 1e3 m may
travel to 1e8 m), with an absolute floor of 1e6 for a start at rest at the origin. It is not scaled by
the parameters: parameter values carry arbitrary units, and the stiff case the bound exists for is one
with a large parameter (a pendulum with ``g`` = 1e9 integrated with ``h`` = 0.1 s reaches ``|θ|`` ≈ 1e8
from ``θ0`` = 0.5 with every value finite). It is checked once on the sampled trajectory, after the
integration (one reduction; nothing in the time loop).

Inputs are validated eagerly (outside a trace): shapes, NaN/inf, strictly increasing ``ts``, missing
parameter names, and a mass matrix that is not positive definite at ``q0``.

Example
-------
>>> import jax.numpy as jnp, jaxlag
>>> cart = jaxlag.models.cart_pendulum()
>>> ts = jnp.linspace(0.0, 1.0, 101)
>>> traj = jaxlag.simulate(system=cart, params=cart.defaults, q0=jnp.array([0.1, 0.0]),
...                        qd0=jnp.zeros(2), ts=ts)
>>> traj.q.shape, int(traj.status)
((101, 2), 0)
>>> fine = jaxlag.simulate(system=cart, params=cart.defaults, q0=jnp.array([0.1, 0.0]),
...                        qd0=jnp.zeros(2), ts=ts, solver=jaxlag.Dopri5(rtol=1e-10, atol=1e-12))
>>> bool(abs(fine.q[-1, 1] - traj.q[-1, 1]) < 1e-7)
True
"""

from __future__ import annotations

import warnings
from functools import lru_cache
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import integrators as _int
from . import sensitivity as _sens
from .scalarize import FAST_TRIG, scalarize
from .signals import Signal, as_input_fn
from .solvers import BLOW_UP_FACTOR, RESULTS, RK4, SOLVERS, Dopri5, ImplicitMidpoint, Solver, as_solver

__all__ = ["simulate", "Trajectory", "RESULTS", "SOLVERS"]


class Trajectory(NamedTuple):
    """Sampled solution: ``t`` (N,), ``q`` (N, n), ``qd`` (N, n), ``status`` and solver ``stats``.

    Returned by :func:`simulate` and :func:`simulate_core`; under ``vmap`` every field has the batch axes in
    front.

    Attributes:
        t: the requested sample times ``ts``.
        q, qd: positions and velocities at those times; ``q[0] == q0``, ``qd[0] == qd0``.
        status: int32 code of :class:`jaxlag.RESULTS` (0 ``successful``; the enum lists the failures), one
            per trajectory.
        stats: solver counters, e.g. the steps taken by :class:`jaxlag.Dopri5`.
        successful: ``status == 0`` (a property).
        message: the status's text with its remedy; for a batch, how many failed and the first failure.

    Example:
        >>> import jax.numpy as jnp, jaxlag
        >>> cart = jaxlag.models.cart_pendulum()
        >>> traj = jaxlag.simulate(system=cart, params=cart.defaults, q0=jnp.array([0.1, 0.0]), qd0=jnp.zeros(2),
        ...                        ts=jnp.linspace(0.0, 1.0, 101))
        >>> traj.q.shape, bool(traj.successful), traj.message
        ((101, 2), True, 'successful')
    """

    t: jax.Array
    q: jax.Array
    qd: jax.Array
    status: jax.Array
    stats: dict[str, Any]

    @property
    def successful(self):
        return self.status == 0

    @property
    def message(self) -> str:
        s = np.asarray(self.status)
        if s.ndim == 0:
            return RESULTS(int(s)).message
        bad = np.flatnonzero(s != 0)
        if bad.size == 0:
            return RESULTS.successful.message
        first = RESULTS(int(s.flat[bad[0]])).message
        return f"{bad.size} of {s.size} trajectories failed; first (index {bad[0]}): {first}"


def _is_traced(*xs) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for x in xs for leaf in jax.tree_util.tree_leaves(x))


def _validate(system, params, q0, qd0, ts, inputs):
    n = system.n
    for name, v in (("q0", q0), ("qd0", qd0)):
        a = np.asarray(v, dtype=float)
        if a.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},) for coordinates {system.coordinates}; got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} contains NaN or inf at index {int(np.flatnonzero(~np.isfinite(a))[0])}")
    t = np.asarray(ts, dtype=float)
    if t.ndim != 1 or t.shape[0] < 2:
        raise ValueError(f"ts must be a 1-D array of at least 2 sample times; got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"ts contains NaN or inf at index {int(np.flatnonzero(~np.isfinite(t))[0])}")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise ValueError(
            f"ts must be strictly increasing; ts[{i}] = {float(t[i])!r} <= ts[{i - 1}] = {float(t[i - 1])!r}"
        )
    system.check_params(params)
    if isinstance(params, dict):
        for k, v in params.items():
            if not np.all(np.isfinite(np.asarray(v, dtype=float))):
                raise ValueError(f"parameter {k!r} is NaN or inf")
    if isinstance(inputs, Signal) and inputs.n_inputs != system.n_inputs:
        raise ValueError(
            f"inputs have {inputs.n_inputs} channels but the system has {system.n_inputs} inputs {system.inputs}"
        )
    system.check_state(q0, qd0, params)


def simulate(
    system=None,
    params=None,
    q0=None,
    qd0=None,
    ts=None,
    inputs=None,
    *,
    solver: str | Solver = "rk4",
    substeps: int | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    max_substeps: int | None = None,
    loop: str | None = None,
    iterations: int | None = None,
    fast_math: bool = False,
    throw: bool = False,
) -> Trajectory:
    """Integrate ``system`` from ``(q0, qd0)`` and return the trajectory at the times ``ts``.

    Args:
        system: the :class:`~jaxlag.LagrangianSystem`.
        params: parameter values, a dict over ``system.parameter_names`` (scalars or arrays; traced
            values are fine).
        q0, qd0: initial coordinates and velocities, shape ``(n,)``.
        ts: sample times, strictly increasing, shape ``(N,)`` with ``N >= 2``; ``ts[0]`` is the start.
        inputs: ``None`` (zero inputs), a :class:`~jaxlag.Signal`, an array of samples of shape
            ``(N, n_inputs)`` (linear interpolation on ``ts``; ``(N,)`` for one input) or a callable
            ``u(t)``.
        solver: a solver object, :class:`~jaxlag.RK4` (default), :class:`~jaxlag.Dopri5` or
            :class:`~jaxlag.ImplicitMidpoint`, or one of the aliases ``"rk4"``, ``"dopri5"``,
            ``"midpoint"``.
        substeps, rtol, atol, max_substeps, loop, iterations: the solver's options as flat keywords,
            with a string ``solver`` only (``max_substeps`` is ``Dopri5``'s ``max_steps``); ``None``
            means the solver's default. Prefer the object form, e.g. ``solver=jaxlag.RK4(substeps=4)``.
        fast_math: evaluate sin/cos with :mod:`jaxlag.fastmath` (faster for ``vmap`` batches; no gain for
            one trajectory; see above).
        throw: raise instead of warning when an eagerly run simulation fails.

    Returns:
        A :class:`Trajectory` (``t``, ``q``, ``qd`` at ``ts``; ``status`` a :class:`~jaxlag.RESULTS`
        code; ``stats`` ``{"n_steps", "n_rejected"}`` for ``Dopri5``, ``{}`` otherwise).

    Raises:
        TypeError: a required argument is missing, or ``solver`` is neither a string nor a solver.
        ValueError: an unknown solver, a flat option that does not apply to the chosen solver (or any
            flat option beside a solver object), a bad option value, or bad inputs (shapes, NaN/inf,
            ``ts`` not increasing, a mass matrix not positive definite at ``q0``).
        KeyError: missing or unknown parameter names (listed, with the valid ones).
        RuntimeError: with ``throw=True``, when the simulation fails (status not ``successful``).

    Warns:
        RuntimeWarning: an eagerly run simulation failed (``throw=False``).

    Example:
        >>> import jax.numpy as jnp, jaxlag
        >>> osc = jaxlag.models.cart_pendulum()
        >>> traj = jaxlag.simulate(system=osc, params=osc.defaults, q0=jnp.array([0.1, 0.0]),
        ...                        qd0=jnp.zeros(2), ts=jnp.linspace(0.0, 1.0, 11),
        ...                        solver=jaxlag.RK4(substeps=4))
        >>> traj.message
        'successful'
    """
    if system is None or params is None or q0 is None or qd0 is None or ts is None:
        raise TypeError("simulate needs system=, params=, q0=, qd0= and ts=")
    solver = as_solver(
        solver, substeps=substeps, rtol=rtol, atol=atol, max_substeps=max_substeps, loop=loop, iterations=iterations
    )
    # concrete arrays stay on the host until the jitted call (validation reads them there)
    ts_ = ts if isinstance(ts, jax.core.Tracer) else np.asarray(ts, dtype=np.float64)
    if inputs is not None and not isinstance(inputs, Signal) and not callable(inputs):
        arr = inputs if isinstance(inputs, jax.core.Tracer) else np.asarray(inputs, dtype=np.float64)
        if arr.ndim == 1 and system.n_inputs == 1:
            arr = arr[:, None]
        inputs = Signal(ts_, arr)
    traced = _is_traced(params, q0, qd0, ts, inputs)
    if not traced:
        _validate(system, params, q0, qd0, ts_, inputs)
    sig = inputs if (inputs is None or isinstance(inputs, Signal)) else None
    fn = None if sig is not None or inputs is None else inputs
    as_f64 = lambda x: x if isinstance(x, jax.core.Tracer) else np.asarray(x, np.float64)  # jit transfers it
    run = _simulate_jit_fast if fast_math else _simulate_jit
    traj = run(system, solver, bool(fast_math), fn, params, as_f64(q0), as_f64(qd0), ts_, sig)
    if not traced and int(traj.status) != 0:
        msg = f"simulate: {traj.message}"
        if throw:
            raise RuntimeError(msg)
        warnings.warn(msg, RuntimeWarning, stacklevel=2)
    return traj


#: XLA options of the ``fast_math=True`` programs of :func:`simulate`: vectorise with 512-bit registers where
#: the CPU has them (XLA:CPU prefers 256 bits; LLVM keeps 256 on a CPU without AVX-512). The fast trig and
#: the scalar-state RK4 then run 8 float64 lanes of a ``vmap`` batch per instruction: measured (2-core AVX-512
#: Xeon, per-trajectory parameters, B = 1024, CPU time) 1.6–1.7× the default path, against 1.0–1.3× with
#: 256 bits. Pass it to your own ``jax.jit(..., compiler_options=FAST_MATH_COMPILER_OPTIONS)`` around a
#: ``vmap`` of :func:`simulate_core` with ``fast_math=True`` (``from jaxlag.simulate import
#: FAST_MATH_COMPILER_OPTIONS``), and for a batch of more than a few thousand trajectories map over
#: chunks of ~1000 (``jax.lax.map(..., batch_size=1024)``: measured 1.5× one ``vmap`` at B = 16384, whose
#: per-component arrays no longer fit the cache).
FAST_MATH_COMPILER_OPTIONS: dict[str, Any] = {"xla_cpu_prefer_vector_width": 512}


def _simulate_impl(system, solver, fast_math, input_callable, params, q0, qd0, ts, signal):
    """One compiled program per (system, solver object, fast_math, input callable) and shapes."""
    return simulate_core(
        system,
        params,
        q0,
        qd0,
        ts,
        signal if input_callable is None else input_callable,
        solver=solver,
        fast_math=fast_math,
    )


_simulate_jit = jax.jit(_simulate_impl, static_argnums=(0, 1, 2, 3))
_simulate_jit_fast = jax.jit(_simulate_impl, static_argnums=(0, 1, 2, 3), compiler_options=FAST_MATH_COMPILER_OPTIONS)


@lru_cache(maxsize=128)
def scalar_rhs(system, fast_math: bool = False):
    """``system.rhs`` scalarized (see :mod:`jaxlag.scalarize`), one cached wrapper per system.

    Sharing the wrapper means the scalarizer runs once per argument signature, not once per
    integrator stage and per trace.
    """
    return scalarize(system.rhs, FAST_TRIG if fast_math else None)


@lru_cache(maxsize=128)
def scalar_canonical_field(system, fast_math: bool = False):
    """The canonical (q, p) vector field of the midpoint solver, scalarized and jitted."""
    return scalarize(_int.canonical_field(system), FAST_TRIG if fast_math else None)


@lru_cache(maxsize=128)
def rk4_path(system, substeps: int, scalar: bool, fast_math: bool, step_jacobians: str = "loop"):
    """:func:`jaxlag.sensitivity.rk4_path` for one system and substep count (cached, so every trace
    shares one custom-derivative function). Its Jacobians use the fast-trig vector field (≤ 1 ulp,
    vectorised over all stage points) and the second-order structure of ``system.rhs``. With
    ``fast_math`` the primal scan carries the state as separate scalars (``scalar_state``): under ``vmap``
    each component is then one contiguous ``(B,)`` array and the fast trig vectorises over the batch
    (measured faster there; with libm trig it is slower, so the IEEE path keeps the vector state)."""
    if step_jacobians == "c":  # the generated C kernel (identification.fit_batch(kernel="c"), jaxlag._ckernel)
        from . import _ckernel

        return _ckernel.rk4_path(system, substeps)
    rhs = scalar_rhs(system, fast_math) if scalar else system.rhs
    jac = scalar_rhs(system, True) if scalar else system.rhs
    return _sens.rk4_path(
        rhs,
        substeps,
        jac_rhs=jac,
        second_order=system.n,
        step_jacobians=step_jacobians,
        scalar_state=bool(fast_math and scalar),
    )


def stage_inputs(system, ts, inputs=None, substeps: int = 1):
    """The inputs at every stage of the fixed-step solvers (``rk4``, ``midpoint``): ``(N-1, 3·substeps·m)``,
    one flat row per sample interval (start, midpoint and end of each substep), evaluated at once,
    vectorised. They depend only on the data, so a fit computes them once, outside its iterations, and
    passes them to :func:`simulate_core` (``stage_inputs=``): evaluated inside the residual they were
    an interpolation search per evaluation (0.1 ms of the 1 ms of a batched residual + Jacobian)."""
    u_fn = as_input_fn(inputs, system.n_inputs)
    t_st, t_ref = _int.stage_times(ts, substeps)
    return jax.vmap(u_fn)(t_st.ravel(), t_ref.ravel()).reshape(ts.shape[0] - 1, -1)


_stage_inputs = stage_inputs


def simulate_core(
    system,
    params,
    q0,
    qd0,
    ts,
    inputs=None,
    *,
    solver: str | Solver = "rk4",
    substeps: int | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    max_substeps: int | None = None,
    loop: str | None = None,
    iterations: int | None = None,
    scalar: bool = True,
    fast_math: bool = False,
    sensitivity: str = "variational",
    stage_inputs=None,
    step_jacobians: str = "loop",
) -> Trajectory:
    """Trace-level simulation without validation or jit: for use inside other jitted code.

    Args:
        system, params, q0, qd0, ts: as for :func:`simulate` (arrays, not validated).
        inputs: ``None``, a :class:`~jaxlag.Signal` or a callable ``u(t)`` (no raw sample arrays).
        solver, substeps, rtol, atol, max_substeps, loop, iterations: the solver, as for
            :func:`simulate` (an object, or a string with flat options that apply to it).
        scalar: integrate the scalarized vector field (:func:`scalar_rhs`; default) rather than
            ``system.rhs`` as traced.
        fast_math: sin/cos by :mod:`jaxlag.fastmath`.
        sensitivity: (``RK4`` only) how the trajectory is differentiated: ``"variational"`` (default) by
            the discrete variational equation of :mod:`jaxlag.sensitivity`, vectorised over time —
            measured 3–4× faster for one trajectory in forward mode and ~20× in reverse mode;
            ``"autodiff"`` by JAX differentiating the ``lax.scan`` — faster for large ``vmap`` batches,
            where the loop's kernels are already amortised over the batch and the variational form's
            extra memory traffic dominates (measured ~3× at B = 256). Both give the same derivatives to
            round-off.
        stage_inputs: the table of :func:`stage_inputs` for these ``ts``, ``inputs`` and ``substeps``
            (fixed-step solvers), when the caller has it already.
        step_jacobians: (``"variational"`` only) ``"loop"`` or ``"fused"``, the layout of the RK4 step
            Jacobians (:func:`jaxlag.sensitivity.rk4_path`); ``"fused"`` for code that ``vmap``-s this
            over several trajectories (``identification.fit_batch``), ``"loop"`` compiles faster.

    Returns:
        A :class:`Trajectory`; its ``status`` is a traced int32 :class:`~jaxlag.RESULTS` code.

    Raises:
        ValueError / TypeError: a bad solver or option (see :func:`jaxlag.as_solver`), or an unknown
            ``sensitivity``.

    Example:
        >>> import jax, jax.numpy as jnp, jaxlag
        >>> cart = jaxlag.models.cart_pendulum()
        >>> ts = jnp.linspace(0.0, 1.0, 11)
        >>> final = jax.jit(lambda q0: jaxlag.simulate_core(cart, cart.defaults, q0, jnp.zeros(2), ts,
        ...                                                solver=jaxlag.RK4(substeps=2)).q[-1])
        >>> final(jnp.array([0.1, 0.0])).shape
        (2,)
    """
    solver = as_solver(
        solver, substeps=substeps, rtol=rtol, atol=atol, max_substeps=max_substeps, loop=loop, iterations=iterations
    )
    if sensitivity not in ("variational", "autodiff"):
        raise ValueError(f"sensitivity must be 'variational' or 'autodiff', got {sensitivity!r}")
    system.check_params(params, "simulate_core")  # names only: works on traced values
    n = system.n
    u_fn = as_input_fn(inputs, system.n_inputs)
    rhs = scalar_rhs(system, fast_math) if scalar else system.rhs
    y0 = jnp.concatenate([q0, qd0])
    intervals = (ts[:-1], ts[1:])
    stats: dict[str, Any] = {}
    status = jnp.zeros((), jnp.int32)

    if solver.fixed_step:
        # every stage input of a fixed-step solver is known in advance: evaluate them all at once,
        # vectorised, so the time loop does no interpolation search
        substeps = solver.substeps
        U = _stage_inputs(system, ts, inputs, substeps) if stage_inputs is None else stage_inputs

    if isinstance(solver, RK4):
        if sensitivity == "variational":
            ys = rk4_path(system, substeps, scalar, fast_math, step_jacobians)(params, y0, *intervals, U)
        else:
            field = lambda t, y, u: rhs(t, y, params, u)

            def body(y, xs):
                t0, t1, Ui = xs
                y = _int.rk4_advance(field, t0, t1, y, substeps, Ui)
                return y, y

            _, ys = jax.lax.scan(body, y0, (*intervals, U))
    elif isinstance(solver, Dopri5):
        rtol, atol = solver.rtol, solver.atol

        def field(t, y, t_ref):
            return rhs(t, y, params, u_fn(t, t_ref))

        carry0 = _int.AdaptiveCarry(
            _int.initial_step(field, ts[0], y0, rtol, atol, ts[1] - ts[0]),
            jnp.zeros((), jnp.int32),
            jnp.zeros((), jnp.int32),
            jnp.zeros((), bool),
        )

        def body(c, tt):
            y, ac = c
            y, ac = _int.dopri5_advance(
                field, tt[0], tt[1], y, ac, rtol=rtol, atol=atol, max_steps=solver.max_steps, loop=solver.loop
            )
            return (y, ac), y

        (_, ac), ys = jax.lax.scan(body, (y0, carry0), intervals)
        stats = {"n_steps": ac.n_steps, "n_rejected": ac.n_rejected}
        status = jnp.where(ac.exhausted, int(RESULTS.max_steps_reached), status)
    elif isinstance(solver, ImplicitMidpoint):
        cf = scalar_canonical_field(system, fast_math) if scalar else _int.canonical_field(system)
        rhs_q = lambda t, z, u: cf(t, z, params, u)
        z0 = _int.to_canonical(system, params, y0)
        iterations = solver.iterations

        def body(z, xs):
            t0, t1, Ui = xs
            z = _int.midpoint_advance(system, params, rhs_q, t0, t1, z, substeps, iterations, Ui)
            return z, _int.from_canonical(system, params, z)

        _, ys = jax.lax.scan(body, z0, (*intervals, U))
    else:  # a Solver subclass this function does not know
        raise TypeError(
            f"simulate_core cannot run solver {solver!r}; use jaxlag.RK4, jaxlag.Dopri5 or jaxlag.ImplicitMidpoint"
        )

    ys = jnp.concatenate([y0[None], ys], axis=0)
    # blow-up: a finite state far beyond its initial scale (see RESULTS.blew_up); NaN compares False,
    # and a non-finite state is reported as diverged below
    bound = BLOW_UP_FACTOR * (1.0 + jnp.max(jnp.abs(y0)))
    blew_up = jnp.max(jnp.abs(ys)) > bound
    status = jnp.where(blew_up & (status == 0), int(RESULTS.blew_up), status)
    finite = jnp.all(jnp.isfinite(ys))
    status = jnp.where(finite, status, int(RESULTS.diverged))
    return Trajectory(t=ts, q=ys[:, :n], qd=ys[:, n:], status=status.astype(jnp.int32), stats=stats)
