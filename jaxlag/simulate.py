"""``simulate``: the one front door for integrating a :class:`~jaxlag.LagrangianSystem`.

Contract
--------
``simulate(system=, params=, q0=, qd0=, ts=, inputs=None, *, solver="rk4", ...)`` returns a
:class:`Trajectory` whose ``t``, ``q`` and ``qd`` are given at exactly the requested sample times
``ts`` (``q[0] == q0``). The integration runs in one ``lax.scan`` over the sample intervals; every
solver is jit-compiled once per (system, solver options, shapes), vmappable over params, initial
states and inputs, and differentiable in forward mode (``jacfwd``) and reverse mode (``grad``; for
``dopri5`` pass ``loop="scan"``).

Solvers: ``"rk4"`` (default, ``substeps`` fixed steps per interval), ``"dopri5"`` (adaptive,
``rtol``/``atol``, at most ``max_substeps`` attempts per interval), ``"midpoint"`` (symplectic
implicit midpoint, ``substeps`` per interval, ``iterations`` fixed-point sweeps).

``fast_math=True`` evaluates float64 sin/cos with :mod:`jaxlag.fastmath` (≤ 1 ulp, vectorisable):
faster for batches under ``vmap``, slower for one trajectory (measured; see ``benchmarks/``).

Status
------
``Trajectory.status`` is an int code (see :data:`RESULTS`): ``0`` success, ``1`` the state became
non-finite (divergence; ``q``/``qd`` after that point are not meaningful), ``2`` the adaptive solver
ran out of steps. Called eagerly, ``simulate`` warns on a non-zero status, or raises if
``throw=True``; under ``jit``/``vmap`` the status is returned per trajectory.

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
"""

from __future__ import annotations

import warnings
from functools import lru_cache, partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import integrators as _int
from . import sensitivity as _sens
from .scalarize import FAST_TRIG, scalarize
from .signals import Signal, as_input_fn
from .solvers import RESULTS, SOLVERS

__all__ = ["simulate", "Trajectory", "RESULTS", "SOLVERS"]


class Trajectory(NamedTuple):
    """Sampled solution: ``t`` (N,), ``q`` (N, n), ``qd`` (N, n), ``status`` and solver ``stats``."""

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
            raise ValueError(
                f"{name} must have shape ({n},) for coordinates {system.coordinates}; got {a.shape}"
            )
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
        raise ValueError(f"ts must be strictly increasing; ts[{i}] = {float(t[i])!r} <= "
                         f"ts[{i - 1}] = {float(t[i - 1])!r}")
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


def simulate(system=None, params=None, q0=None, qd0=None, ts=None, inputs=None, *, solver: str = "rk4",
             substeps: int = 1, rtol: float = 1e-8, atol: float = 1e-10, max_substeps: int = 64,
             loop: str = "while", iterations: int = 6, fast_math: bool = False, throw: bool = False) -> Trajectory:
    """Integrate ``system`` from ``(q0, qd0)`` and return the trajectory at the times ``ts``.

    ``inputs`` may be ``None`` (zero inputs), a :class:`~jaxlag.Signal`, an array of samples of shape
    ``(len(ts), n_inputs)`` (linear interpolation on ``ts``) or a callable ``u(t)``. See the module
    docstring for solvers, status codes and differentiability.
    """
    if system is None or params is None or q0 is None or qd0 is None or ts is None:
        raise TypeError("simulate needs system=, params=, q0=, qd0= and ts=")
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; choose one of {SOLVERS}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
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
    as_f64 = lambda x: x if isinstance(x, jax.core.Tracer) else np.asarray(x, np.float64)   # jit transfers it
    traj = _simulate_jit(system, solver, int(substeps), float(rtol), float(atol), int(max_substeps), loop,
                         int(iterations), bool(fast_math), fn, params, as_f64(q0), as_f64(qd0), ts_, sig)
    if not traced and int(traj.status) != 0:
        msg = f"simulate: {traj.message}"
        if throw:
            raise RuntimeError(msg)
        warnings.warn(msg, RuntimeWarning, stacklevel=2)
    return traj


@partial(jax.jit, static_argnums=(0, 1, 2, 3, 4, 5, 6, 7, 8, 9))
def _simulate_jit(system, solver, substeps, rtol, atol, max_substeps, loop, iterations, fast_math, input_callable,
                  params, q0, qd0, ts, signal):
    return simulate_core(system, params, q0, qd0, ts, signal if input_callable is None else input_callable,
                         solver=solver, substeps=substeps, rtol=rtol, atol=atol, max_substeps=max_substeps,
                         loop=loop, iterations=iterations, fast_math=fast_math)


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
    vectorised over all stage points) and the second-order structure of ``system.rhs``."""
    rhs = scalar_rhs(system, fast_math) if scalar else system.rhs
    jac = scalar_rhs(system, True) if scalar else system.rhs
    return _sens.rk4_path(rhs, substeps, jac_rhs=jac, second_order=system.n, step_jacobians=step_jacobians)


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


def simulate_core(system, params, q0, qd0, ts, inputs=None, *, solver="rk4", substeps=1, rtol=1e-8,
                  atol=1e-10, max_substeps=64, loop="while", iterations=6, scalar: bool = True,
                  fast_math: bool = False, sensitivity: str = "variational", stage_inputs=None,
                  step_jacobians: str = "loop") -> Trajectory:
    """Trace-level simulation without validation or jit: for use inside other jitted code.

    ``sensitivity`` (``rk4`` only) chooses how the trajectory is differentiated: ``"variational"``
    (default) by the discrete variational equation of :mod:`jaxlag.sensitivity`, vectorised over time —
    measured 3–4× faster for one trajectory in forward mode and ~20× in reverse mode; ``"autodiff"`` by
    JAX differentiating the ``lax.scan`` — faster for large ``vmap`` batches, where the loop's kernels
    are already amortised over the batch and the variational form's extra memory traffic dominates
    (measured ~3× at B = 256). Both give the same derivatives to round-off.

    ``step_jacobians`` (``"variational"`` only): ``"loop"`` or ``"fused"``, the layout of the RK4 step
    Jacobians (:func:`jaxlag.sensitivity.rk4_path`); ``"fused"`` for code that ``vmap``-s this over
    several trajectories (``identification.fit_batch``), ``"loop"`` compiles faster.

    ``stage_inputs``: the table of :func:`stage_inputs` for these ``ts`` and ``inputs`` (fixed-step
    solvers), when the caller has it already.
    """
    if sensitivity not in ("variational", "autodiff"):
        raise ValueError(f"sensitivity must be 'variational' or 'autodiff', got {sensitivity!r}")
    n = system.n
    u_fn = as_input_fn(inputs, system.n_inputs)
    rhs = scalar_rhs(system, fast_math) if scalar else system.rhs
    y0 = jnp.concatenate([q0, qd0])
    intervals = (ts[:-1], ts[1:])
    stats: dict[str, Any] = {}
    status = jnp.zeros((), jnp.int32)

    if solver in ("rk4", "midpoint"):
        # every stage input of a fixed-step solver is known in advance: evaluate them all at once,
        # vectorised, so the time loop does no interpolation search
        U = _stage_inputs(system, ts, inputs, substeps) if stage_inputs is None else stage_inputs

    if solver == "rk4":
        if sensitivity == "variational":
            ys = rk4_path(system, substeps, scalar, fast_math, step_jacobians)(params, y0, *intervals, U)
        else:
            field = lambda t, y, u: rhs(t, y, params, u)

            def body(y, xs):
                t0, t1, Ui = xs
                y = _int.rk4_advance(field, t0, t1, y, substeps, Ui)
                return y, y

            _, ys = jax.lax.scan(body, y0, (*intervals, U))
    elif solver == "dopri5":
        def field(t, y, t_ref):
            return rhs(t, y, params, u_fn(t, t_ref))

        carry0 = _int.AdaptiveCarry(
            _int.initial_step(field, ts[0], y0, rtol, atol, ts[1] - ts[0]),
            jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32), jnp.zeros((), bool))

        def body(c, tt):
            y, ac = c
            y, ac = _int.dopri5_advance(field, tt[0], tt[1], y, ac, rtol=rtol, atol=atol,
                                        max_substeps=max_substeps, loop=loop)
            return (y, ac), y

        (_, ac), ys = jax.lax.scan(body, (y0, carry0), intervals)
        stats = {"n_steps": ac.n_steps, "n_rejected": ac.n_rejected}
        status = jnp.where(ac.exhausted, 2, status)
    elif solver == "midpoint":
        cf = scalar_canonical_field(system, fast_math) if scalar else _int.canonical_field(system)
        rhs_q = lambda t, z, u: cf(t, z, params, u)
        z0 = _int.to_canonical(system, params, y0)

        def body(z, xs):
            t0, t1, Ui = xs
            z = _int.midpoint_advance(system, params, rhs_q, t0, t1, z, substeps, iterations, Ui)
            return z, _int.from_canonical(system, params, z)

        _, ys = jax.lax.scan(body, z0, (*intervals, U))
    else:
        raise ValueError(f"unknown solver {solver!r}; choose one of {SOLVERS}")

    ys = jnp.concatenate([y0[None], ys], axis=0)
    finite = jnp.all(jnp.isfinite(ys))
    status = jnp.where(finite, status, 1)
    return Trajectory(t=ts, q=ys[:, :n], qd=ys[:, n:], status=status.astype(jnp.int32), stats=stats)
