"""The compiled estimation programs and their cache (private: used by ``fit`` and ``fit_batch``).

One program per (problem structure, method, options, batching): the whole optimisation — the
optimizer's ``lax.while_loop``, the multiple-shooting stage and its single-shooting polish, and the
reduction of the final Jacobian to a ``(p, p)`` factor — is one jitted function of ``(z0, data,
fixed)``, so a new data set of the same shapes reuses the executable. It returns a
:class:`~identification.result.SolveOutput`.

Batched programs (``fit_batch``) hold no LAPACK call: a vmapped LAPACK kernel splits its batch over
XLA's intra-op pool and blocks a pool thread, and two such programs running at once (two worker
threads, two devices) deadlock. So every Levenberg–Marquardt solve in a batched program — the method's
own and the polish after any method — uses the ``jax.numpy`` Cholesky
(:meth:`~identification.methods.LevenbergMarquardt.optimizer` with ``batched=True``).

``compile_cached`` lowers and compiles a program once per argument shapes and shardings, with
:data:`COMPILER_OPTIONS`, and counts the compilations (:func:`compile_count`) so tests check
recompilation by counts, not by timings.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from functools import lru_cache
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from .methods import LevenbergMarquardt, Method
from .optimizers import LMState, minimize, residual_and_jacobian
from .problem import Problem, single_shooting_z
from .residuals import make_residual, split_residual
from .result import SolveOutput
from .uncertainty import reduce_jacobian

__all__ = ["solve", "compiled_fit", "compile_cached", "run_compiled", "compile_count", "COMPILER_OPTIONS"]


def solve(
    problem: Problem, method: Method, polish: bool, progress: bool, batched: bool, z0, data, fixed
) -> SolveOutput:
    """Trace-level fit: the optimisation, and for multiple shooting the polish by single shooting.

    Returns the :class:`~identification.result.SolveOutput` with the reduced ``(p, p)`` factor ``R`` of
    the final Jacobian (:func:`~identification.uncertainty.reduce_jacobian`), which
    :func:`~identification.result.host_analysis` analyses in NumPy (for a batch, all elements at once).
    """
    opt = method.optimizer(problem.residual_size(), batched=batched)
    fun = make_residual(problem, data, fixed)
    # zero residual = roundoff relative to the (weighted) data themselves
    floor = 1e-24 * 0.5 * sum(jnp.sum((d["y"] * d["w"][None, :]) ** 2) for d in data)
    res = minimize(opt, _with_progress(fun) if progress else fun, z0, max_iter=method.max_iter, cost_floor=floor)
    hist_ms = it_ms = None
    segment_x0s = defects = None
    if problem.multiple and polish:
        hist_ms, it_ms = res.history._asdict(), res.iterations
        ss = problem.single_shooting()
        fun = make_residual(ss, data, fixed)
        z_ss = single_shooting_z(problem, res.z)
        # the polish is LM with its default options, on the method's linear solver when it is LM; in a
        # batched program always without LAPACK (batched=True)
        lm = LevenbergMarquardt(linear_solver=method.linear_solver if isinstance(method, LevenbergMarquardt) else None)
        res = minimize(
            lm.optimizer(ss.residual_size(), batched=batched), fun, z_ss, max_iter=lm.max_iter, cost_floor=floor
        )
        problem = ss
    z = res.z
    if isinstance(res.state, LMState):
        r, J = res.state.r, res.state.J  # already evaluated at the accepted point
    else:
        r, J = residual_and_jacobian(fun, z)
    # the simulated observations from the residual of the problem solved (without the polish: the segments'
    # own simulations, every segment's start and the continuity defects)
    parts = split_residual(problem, data, z, r)
    sims = tuple(sim for sim, _, _ in parts)
    x0s, off_z = [], problem.spec.n_free
    for e, d, size, (_, starts, _) in zip(problem.experiments, data, problem.nuisance_sizes(), parts, strict=True):
        if starts is not None:
            x0s.append(starts[0])
        else:
            x0s.append(d["x0"] if e.x0_known else z[off_z : off_z + size])
        off_z += size
    if problem.multiple:  # multiple shooting without the polish: the estimate is the windowed fit's
        hist_ms, it_ms = res.history._asdict(), res.iterations
        segment_x0s = tuple(starts for _, starts, _ in parts)
        defects = tuple(dd for _, _, dd in parts)
        z = single_shooting_z(problem, z)
    return SolveOutput(
        z=z,
        cost=0.5 * jnp.sum(r * r),
        iterations=res.iterations,
        reason=res.reason,
        converged=res.converged,
        history=res.history._asdict(),
        sims=sims,
        x0s=tuple(x0s),
        R=reduce_jacobian(J, problem.spec.n_free),
        history_multiple=hist_ms,
        iterations_multiple=it_ms,
        segment_x0s=segment_x0s,
        defects=defects,
    )


def _with_progress(fun):
    """Print iteration and cost from inside the compiled loop once a fit has run for > 1 s."""
    state = {"start": None, "count": 0, "last": 0.0}

    def report(cost):
        now = time.perf_counter()
        if state["start"] is None:
            state["start"] = now
        state["count"] += 1
        if now - state["start"] > 1.0 and now - state["last"] > 0.5:
            state["last"] = now
            print(f"  evaluation {state['count']:5d}  cost {float(cost):.6e}", flush=True)

    def wrapped(z):
        r = fun(z)
        jax.debug.callback(report, 0.5 * jnp.sum(jax.lax.stop_gradient(r) ** 2))
        return r

    return wrapped


@lru_cache(maxsize=64)
def compiled_fit(
    problem: Problem, method: Method, polish: bool, progress: bool, batched: bool, chunk: int = 0, devices: int = 1
):
    """The jitted program for one problem structure and method (cached: no retrace for new data).

    ``batched``: the fit over a leading batch axis, ``vmap``-ed in chunks of ``chunk`` elements run one
    after another (``lax.map(..., batch_size=chunk)``; ``chunk=0``: the whole batch in one ``vmap``);
    ``devices > 1``: the same on every device's shard of the batch (``shard_map``).
    """

    def run(z0, data, fixed):
        return solve(problem, method, polish, progress, batched, z0, data, fixed)

    if not batched:
        return jax.jit(run)

    def batch_run(z0, data, fixed):
        if chunk <= 0:
            return jax.vmap(run, in_axes=(0, 0, None))(z0, data, fixed)
        return jax.lax.map(lambda zd: run(zd[0], zd[1], fixed), (z0, data), batch_size=chunk)

    if devices > 1:
        # each device fits its own shard, chunk after chunk, with no communication (the scalarized
        # programs bind primitives without varying-axis annotations, hence check_vma=False)
        mesh = Mesh(np.array(jax.devices()[:devices]), ("batch",))
        return jax.jit(
            jax.shard_map(
                batch_run,
                mesh=mesh,
                in_specs=(PartitionSpec("batch"), PartitionSpec("batch"), PartitionSpec()),
                out_specs=PartitionSpec("batch"),
                check_vma=False,
            )
        )
    return jax.jit(batch_run)


_COMPILED: OrderedDict = OrderedDict()  # bounded: least recently used executables are dropped
_COMPILED_MAX = 64
_COUNT = {"compilations": 0}

#: XLA options for the fit programs. XLA's while-loop invariant code motion hoists every scalar that
#: depends only on the parameters out of the integrator's time loop (54 loop-carried scalars for the
#: cart-pendulum), which costs compile time and buys nothing at run time here. Measured on the
#: benchmark fit (2 cores, interleaved): XLA compile 2.0 -> 1.65 s, run time unchanged (25.9 / 24.9 ms).
#: XLA:CPU's legacy (non-MLIR) fusion emitters: measured in one process, both orders, the benchmark fit
#: compiles in 1.43-1.55 against 1.90-2.01 s of XLA time with the same run time (7.25-7.53 against
#: 7.03-7.87 ms), and fit_batch at B = 256 compiles in 2.1 against 5.3 s and runs at 333 against
#: 311 fits/s. (Two sessions ago, before the loop option, they ran the fit 30 % slower.)
COMPILER_OPTIONS: dict[str, Any] = {
    "xla_disable_hlo_passes": "while-loop-invariant-code-motion",
    "xla_cpu_use_fusion_emitters": False,
}


def compile_count() -> int:
    """How many fit programs :func:`compile_cached` has compiled in this process (cache misses)."""
    return _COUNT["compilations"]


def run_compiled(prog, *args):
    """Compile ``prog`` once per argument shapes/shardings (cached), run it; return (outputs, timings)."""
    compiled, compile_s = compile_cached(prog, *args)
    t1 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, {"compile_s": compile_s, "run_s": time.perf_counter() - t1}


def compile_cached(prog, *args):
    """``(compiled, seconds spent compiling)`` for ``prog`` at these argument shapes/shardings (cached)."""
    leaves = jax.tree_util.tree_leaves(args)
    options = dict(COMPILER_OPTIONS)
    key = (
        prog,
        jax.tree_util.tree_structure(args),
        tuple((a.shape, str(a.dtype), str(getattr(a, "sharding", ""))) for a in leaves),
        tuple(sorted(options.items())),
    )
    t0 = time.perf_counter()
    compiled = _COMPILED.get(key)
    if compiled is None:
        compiled = prog.lower(*args).compile(compiler_options=options or None)
        _COUNT["compilations"] += 1
        _COMPILED[key] = compiled
        while len(_COMPILED) > _COMPILED_MAX:
            _COMPILED.popitem(last=False)
    else:
        _COMPILED.move_to_end(key)
    return compiled, time.perf_counter() - t0
