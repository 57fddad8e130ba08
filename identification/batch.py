"""``fit_batch``: thousands of independent fits in one compiled, vmapped program.

Contract
--------
``fit_batch(system, batch, *, guess, fixed, method="lm", ...) -> BatchFitResult``

* ``batch`` — a list of equal-shape :class:`~identification.Experiment` objects;
* ``guess`` — a dict of scalars (shared start) or of arrays of shape ``(B,)`` (one start per element);
* the same options as :func:`identification.fit` (single experiment per element; not IPOPT);
* ``chunk`` (default 4) — elements are fitted ``chunk`` at a time under ``vmap``, the chunks one
  after another (``lax.map``); ``0`` vmaps each part of the batch at once. A lock-step batch runs until
  its slowest element converges, and its per-step working set (tangent trajectories, stage Jacobians:
  tens of MB) leaves the cache: measured on 2 cores (B = 512, 1000 samples, 8 unknowns, 2 worker
  threads) 318, 322–333, 291–298, 208 and 170 fits/s for chunks of 2, 4, 8, 16 and 32;
* ``workers`` (default: the usable cores) — on one device the batch is cut into that many equal parts
  (at most one per chunk), fitted concurrently by the same compiled program from a pool of threads
  (XLA:CPU runs one program on one core). Measured, B = 1024 on 2 cores: 233–258 fits/s against
  ~146 with one thread;
* ``sensitivity`` — default ``"variational"`` for chunks, ``"autodiff"`` for one vmap of a large part
  (measured faster in each case; see :func:`jaxlag.simulate_core`);
* ``kernel`` (default ``"auto"``) — where the RK4 trajectories and their forward sensitivities run:
  ``"c"``, a C kernel generated from the model (``jaxlag/_jaxpr/c.py``), compiled once per model with the
  system compiler (IEEE flags, cached on disk) and called from the compiled program through ``jax.ffi``,
  the batch elements in SIMD lanes (``identification/BATCH.md``); ``"xla"``, the XLA program of
  :mod:`jaxlag.sensitivity`; ``"auto"``, C when it is available and supports the problem (an RK4 solver,
  the variational sensitivities, a C and C++ compiler, every primitive of the model translated), else
  XLA. The two agree to round-off (tested to 1e-12). The choice and the reason for a fallback are
  reported in ``settings["kernel"]`` and ``settings["kernel_fallback"]``. The C kernel evaluates sin/cos
  with libm also under ``fast_math=True``.

Each element runs the same program as :func:`fit` (``jax.vmap`` of it), so ``fit_batch`` equals a
loop of ``fit``. Elements are independent: a non-finite simulation in one element is rejected by its
own optimizer and never touches the others; ``converged`` and ``status`` are per element.

No LAPACK: every Levenberg–Marquardt solve in the batched program — the method's own and the
multiple-shooting polish after any method — uses :func:`jaxlag.linalg.cholesky_solve`
(:meth:`identification.LevenbergMarquardt.optimizer` with ``batched=True``; ``linear_solver="lapack"``
is refused), and the program reduces each element's Jacobian to a ``(p, p)`` factor
(:func:`identification.uncertainty.reduce_jacobian`), analysed for the whole batch in NumPy on the
host. A vmapped LAPACK kernel splits its batch over XLA's intra-op thread pool and blocks a pool
thread until the pieces finish, so two programs running at once — two threads, or a batch sharded over
two CPU devices — waited on each other for ever (seen in a debugger: both pool threads in
``ParallelBatchMap`` of ``lapack_dgeqrf_ffi``). That was the hang that kept earlier versions from
chunking over devices and from the XLA loop option there.

Devices: when ``jax.device_count() > 1`` the batch axis is sharded across the devices with a
``NamedSharding`` over a 1-D mesh (padded to a multiple of the device count with copies of element
0, dropped afterwards), and each device fits its shard in chunks (``shard_map`` of the chunked map,
no communication). Several processes (``jax.distributed``, see :mod:`identification.distributed`): every
process passes the full batch, fits its own contiguous block on its local devices, and gets the whole
result through one all-gather of the raw outputs.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

import jaxlag
from jaxlag import _ckernel

from . import distributed
from ._program import compile_cached, compiled_fit
from .experiment import Experiment
from .methods import Ipopt, Method, MultipleShooting, SingleShooting, as_method, as_shooting
from .problem import SENSITIVITIES, batch_x0_guesses, known_noise, prepare
from .result import BatchFitResult, SolveOutput, host_analysis, package_batch

__all__ = ["fit_batch", "BatchFitResult"]

#: The values of ``fit_batch(..., kernel=)``: ``"auto"`` (C when available and supported), ``"xla"``, ``"c"``.
KERNELS = ("auto", "xla", "c")
#: Default ``chunk`` per kernel: the C kernel runs 8 lanes per block, so it takes larger chunks.
DEFAULT_CHUNK = {"xla": 4, "c": 16}


def _mesh_put(tree, n_dev):
    mesh = Mesh(np.array(jax.local_devices()), ("batch",))
    sh = NamedSharding(mesh, PartitionSpec("batch"))
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, sh), tree)


def fit_batch(
    system,
    batch: Sequence[Experiment],
    *,
    guess: Mapping[str, Any] | None = None,
    fixed: Mapping[str, float] | None = None,
    method: Method | str = "lm",
    shooting: SingleShooting | MultipleShooting | str | None = None,
    solver: jaxlag.solvers.Solver | str = "rk4",
    transforms=None,
    positive="auto",
    bounds=None,
    estimate_initial_state: bool | None = None,
    identifiability_rtol: float = 1e-7,
    max_interval_ratio: float = 10.0,
    fast_math: bool = False,
    sensitivity: str | None = None,
    chunk: int | None = None,
    workers: int | None = None,
    shard: bool | None = None,
    segments: int | None = None,
    polish: bool | None = None,
    continuity_weight: float | None = None,
    substeps: int | None = None,
    max_iter: int | None = None,
    options: Mapping[str, Any] | None = None,
    kernel: str = "auto",
) -> BatchFitResult:
    """Fit every experiment of ``batch`` independently, in one vmapped program; see the module docstring.

    Args:
        system: the :class:`~jaxlag.LagrangianSystem`.
        batch: a non-empty list of equal-shape :class:`~identification.Experiment` objects.
        guess: a dict of scalars (a shared start) or of ``(B,)`` arrays (one start per element).
        fixed, method, shooting, solver, transforms, positive, bounds: as for :func:`identification.fit`
            (``method`` not ``Ipopt``; a Levenberg–Marquardt ``linear_solver="lapack"`` is refused, since
            LAPACK calls deadlock concurrent batched programs).
        estimate_initial_state, identifiability_rtol, max_interval_ratio, fast_math: as for
            :func:`identification.fit`.
        segments, polish, continuity_weight, substeps, max_iter, options: as for :func:`identification.fit`.
        sensitivity: ``"variational"`` (default with chunks) or ``"autodiff"`` (default for ``chunk=0``).
        chunk: elements fitted at a time under ``vmap`` (0: each part in one vmap; default 4 with the XLA
            kernel, 16 with the C kernel).
        workers: threads on one device (default: the usable cores).
        shard: shard over the devices (default: when there is more than one).
        kernel: ``"auto"`` (default), ``"xla"`` or ``"c"``: see the module docstring; the choice is in
            ``settings["kernel"]``, the reason ``"auto"`` fell back in ``settings["kernel_fallback"]``.

    Returns:
        A :class:`~identification.BatchFitResult`.

    Raises:
        ValueError: a bad option (including an unknown ``kernel``, or ``kernel="c"`` where the C kernel is
            unavailable or does not support the problem: the reason is named), an element that differs in
            structure from element 0 (named), or an element's own input error (prefixed with its index).
        TypeError: ``batch`` is not a non-empty list of experiments.

    >>> import identification as idf, jaxlag
    >>> cart = jaxlag.models.cart_pendulum()
    >>> data = [idf.synthetic_experiment(cart, cart.defaults, duration=2.0, rate=50.0, noise=1e-3, seed=s)
    ...         for s in range(4)]
    >>> res = idf.fit_batch(cart, data, guess={"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21},
    ...                     fixed={"l": 0.8, "g": 9.81})
    >>> res.params["m1"].shape, bool(res.converged.all()), res.settings["kernel"] in ("c", "xla")
    ((4,), True, True)
    """
    max_interval_ratio = float(max_interval_ratio)
    if not max_interval_ratio > 1.0:
        raise ValueError(f"max_interval_ratio must be a factor above 1, got {max_interval_ratio!r}")
    method = as_method(method, options, max_iter)
    if isinstance(method, Ipopt):
        raise ValueError(
            "fit_batch runs the JAX estimators (LevenbergMarquardt, GradientDescent, Adam); for IPOPT "
            "call identification.fit(..., method=Ipopt()) per experiment"
        )
    if getattr(method, "linear_solver", None) == "lapack":
        raise ValueError(
            "fit_batch refuses LevenbergMarquardt(linear_solver='lapack'): a vmapped LAPACK call "
            "deadlocks batched programs run concurrently; leave linear_solver=None (the jnp Cholesky)"
        )
    shooting = as_shooting(shooting, segments=segments, polish=polish, continuity_weight=continuity_weight)
    solver = jaxlag.as_solver(solver, substeps=substeps)
    if isinstance(batch, Experiment) or not isinstance(batch, Sequence) or not batch:
        raise TypeError("fit_batch takes a non-empty list of identification.Experiment objects of equal shape")
    B = len(batch)
    if not isinstance(kernel, str) or kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {KERNELS} (auto: C when available), got {kernel!r}")
    # which kernel: the C one needs RK4, the variational sensitivities and a compiler
    fallback = None
    if kernel != "xla":
        if not isinstance(solver, jaxlag.RK4):
            fallback = f"solver {solver.name!r}: the C kernel integrates RK4 only"
        elif sensitivity == "autodiff" or (sensitivity is None and chunk == 0):
            fallback = "sensitivity='autodiff' (chunk=0): the C kernel computes the variational sensitivities"
        else:
            fallback = _ckernel.available() or _ckernel.unsupported(system, solver.substeps)
        if fallback and kernel == "c":
            raise ValueError(f"fit_batch(kernel='c'): the C kernel is not available here: {fallback}")
    use_c = kernel != "xla" and fallback is None
    if chunk is None:
        chunk = DEFAULT_CHUNK["c" if use_c else "xla"]
    if isinstance(chunk, bool) or int(chunk) != chunk or chunk < 0:
        raise ValueError(f"chunk must be a non-negative integer (0: one vmap over the whole batch), got {chunk!r}")
    if workers is not None and (isinstance(workers, bool) or int(workers) != workers or workers < 1):
        raise ValueError(f"workers must be a positive integer (threads on one device), got {workers!r}")
    if sensitivity is not None and sensitivity not in SENSITIVITIES:
        raise ValueError(f"sensitivity must be one of {SENSITIVITIES}, got {sensitivity!r}")
    n_dev = jax.local_device_count()  # several processes: each fits its block on its own devices
    lo, hi = distributed.local_range(B)
    local = range(lo, hi) if hi > lo else range(1)  # an empty block fits element 0, dropped by the gather
    use_shard = (n_dev > 1) if shard is None else bool(shard)
    nd = n_dev if use_shard else 1
    # measured: chunks of a few elements run fastest with the variational sensitivities, one vmap of a
    # large batch with the differentiated scan (B = 256: 35 vs 28 fits/s)
    sensitivity = sensitivity or ("variational" if chunk else "autodiff")
    guess = dict(guess) if guess is not None else None
    per_elem = {k: np.broadcast_to(np.asarray(v, dtype=float), (B,)) for k, v in (guess or {}).items()}
    t_prep = time.perf_counter()  # the per-element host preparation is part of the reported run time
    probs, z0s, datas = [], [], []
    # every element's initial-state guess in one batched pass (None: prepare guesses each)
    x0g = batch_x0_guesses(system, [batch[i] for i in local], shooting, estimate_initial_state)
    for j, i in enumerate(local):
        e = batch[i]
        g = {k: float(v[i]) for k, v in per_elem.items()} if guess is not None else None
        try:
            problem, _, fixed_v, data, z0 = prepare(
                system,
                [e],
                guess=g,
                fixed=fixed,
                positive=positive,
                bounds=bounds,
                transforms=transforms,
                shooting=shooting,
                solver=solver,
                estimate_initial_state=estimate_initial_state,
                fast_math=fast_math,
                sensitivity=sensitivity,
                host=True,
                x0_guesses=None if x0g is None else [x0g[j]],
            )
        except ValueError as err:
            raise ValueError(f"batch element {i}: {err}") from None
        if probs and problem != probs[0]:
            raise ValueError(
                f"batch element {i} differs in structure (observed channels, samples or known "
                "initial state) from element 0; fit_batch needs equal shapes"
            )
        probs.append(problem)
        z0s.append(z0)
        datas.append(data)
    # the step Jacobians' fused layout: the vmapped program runs faster with it (see jaxlag.sensitivity);
    # "c": the generated C kernel (jaxlag/simulate.py's rk4_path)
    problem = replace(probs[0], step_jacobians="c" if use_c else "fused")
    # stack on the host: jnp.stack of B device arrays compiles a B-operand concatenation (measured
    # 3.2 s of XLA compile for B = 1000)
    z0 = np.stack(z0s)
    data = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *datas)
    noise_known = known_noise(batch)
    polish_ = isinstance(shooting, MultipleShooting) and shooting.polish
    fixed_j = {k: jnp.asarray(v) for k, v in fixed_v.items()}
    prog = compiled_fit(problem, method, polish_, False, True, int(chunk), nd)
    # one part per device (sharded) or per worker thread on one device, all of one shape (padded with
    # copies of element 0, dropped afterwards), so that one compiled program serves every part
    nb = len(local)  # this process's elements (all B in one process)
    n_parts = 1 if use_shard else max(1, min(int(workers or jaxlag.usable_cores()), -(-nb // max(int(chunk), 1))))
    size = -(-nb // (nd * n_parts)) * nd
    pad = size * n_parts - nb
    if pad:
        z0 = np.concatenate([z0, np.repeat(z0[:1], pad, axis=0)])
        data = jax.tree_util.tree_map(lambda a: np.concatenate([a, np.repeat(a[:1], pad, axis=0)]), data)
    parts = [
        jax.tree_util.tree_map(lambda a, i=i: jnp.asarray(a[i * size : (i + 1) * size]), (z0, data))
        for i in range(n_parts)
    ]
    if use_shard:
        parts = [_mesh_put(parts[0], n_dev)]
    prepare_s = time.perf_counter() - t_prep
    try:
        compiled, compile_s = compile_cached(prog, *parts[0], fixed_j)
    except _ckernel.KernelUnavailable as err:  # raised while tracing: a model the generator cannot translate
        if kernel == "c":
            raise ValueError(f"fit_batch(kernel='c'): the C kernel is not available for this problem: {err}") from None
        fallback, use_c = str(err), False
        problem = replace(problem, step_jacobians="fused")
        prog = compiled_fit(problem, method, polish_, False, True, int(chunk), nd)
        compiled, compile_s = compile_cached(prog, *parts[0], fixed_j)
    t0 = time.perf_counter()
    if n_parts == 1:
        outs = [jax.block_until_ready(compiled(*parts[0], fixed_j))]
    else:
        with ThreadPoolExecutor(n_parts) as pool:
            outs = list(pool.map(lambda a: jax.block_until_ready(compiled(*a, fixed_j)), parts))
    out: SolveOutput = jax.tree_util.tree_map(lambda *xs: np.concatenate([np.asarray(x) for x in xs])[:nb], *outs)
    if jax.process_count() > 1:  # every process gets every block (identification.distributed)
        out = distributed.gather(out, B)
    program_s = time.perf_counter() - t0
    timings = {"compile_s": compile_s, "run_s": prepare_s + program_s, "prepare_s": prepare_s, "program_s": program_s}
    t0 = time.perf_counter()
    ss = problem.single_shooting()
    n_z = problem.n_z if (problem.multiple and not polish_) else None
    an = host_analysis(ss, out, noise_known, float(identifiability_rtol), n_z)
    timings["run_s"] += time.perf_counter() - t0  # the run time includes the batch's analysis
    settings = {
        "method": method.name,
        "solver": solver.name,
        "solver_options": solver.options,
        "substeps": getattr(solver, "substeps", None),
        "shooting": shooting.name,
        "polish": polish_ if isinstance(shooting, MultipleShooting) else None,
        "continuity_weight": shooting.continuity_weight if isinstance(shooting, MultipleShooting) else None,
        "estimate_from": shooting.estimate_from,
        "max_iter": method.max_iter,
        "options": method.options(),
        "devices": n_dev if use_shard else 1,
        "sensitivity": sensitivity,
        "chunk": int(chunk),
        "workers": n_parts,
        "kernel": "c" if use_c else "xla",
        "kernel_fallback": fallback,
        "transforms": ss.spec.transform_names,
        "identifiability_rtol": float(identifiability_rtol),
        "max_interval_ratio": max_interval_ratio,
    }
    return package_batch(ss, out, an, fixed_v, settings, timings, n_z)
