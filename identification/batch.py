"""``fit_batch``: thousands of independent fits in one compiled, vmapped program.

Contract
--------
``fit_batch(system, batch, *, guess, fixed, method="lm", ...) -> BatchFitResult``

* ``batch`` — a list of equal-shape :class:`~identification.Experiment` objects;
* ``guess`` — a dict of scalars (shared start) or of arrays of shape ``(B,)`` (one start per element);
* the same options as :func:`identification.fit` (single experiment per element);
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
  (measured faster in each case; see :func:`jaxlag.simulate_core`).

Each element runs the same program as :func:`fit` (``jax.vmap`` of it), so ``fit_batch`` equals a
loop of ``fit``. Elements are independent: a non-finite simulation in one element is rejected by its
own optimizer and never touches the others; ``converged`` and ``status`` are per element.

No LAPACK: the batched program's LM solves use :func:`jaxlag.linalg.cholesky_solve` (option
``linear_solver="jnp"``) and it reduces each element's Jacobian to a ``(p, p)`` factor
(:func:`identification.uncertainty.reduce_jacobian`), analysed for the whole batch in NumPy on the
host. A vmapped LAPACK kernel splits its batch over XLA's intra-op thread pool and blocks a pool
thread until the pieces finish, so two programs running at once — two threads, or a batch sharded over
two CPU devices — waited on each other for ever (seen in a debugger: both pool threads in
``ParallelBatchMap`` of ``lapack_dgeqrf_ffi``). That was the hang that kept earlier versions from
chunking over devices and from the XLA loop option there.

Devices: when ``jax.device_count() > 1`` the batch axis is sharded across the devices with a
``NamedSharding`` over a 1-D mesh (padded to a multiple of the device count with copies of element
0, dropped afterwards), and each device fits its shard in chunks (``shard_map`` of the chunked map,
no communication). On several hosts, call ``jax.distributed.initialize()`` in every process first;
the same code then shards over all global devices (each process should pass the full batch or use
``jax.make_array_from_process_local_data``).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

import jaxlag

from .experiment import Experiment
from .fit import (
    DEFAULT_MAX_ITER,
    _check_method,
    _intervals,
    _t975,
    compile_cached,
    compiled_fit,
    host_analysis,
    prepare,
)
from .optimizers import REASONS

__all__ = ["fit_batch", "BatchFitResult"]


@dataclass
class BatchFitResult:
    """Per-element results; arrays carry a leading batch axis of length ``B``."""

    params: dict[str, np.ndarray]
    stderr: dict[str, np.ndarray]
    ci95: dict[str, np.ndarray]          # (B, 2)
    cost: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    status: np.ndarray
    identifiable: np.ndarray
    free: tuple[str, ...]
    settings: dict[str, Any]
    timings: dict[str, float] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.cost.shape[0])

    @property
    def reasons(self) -> list[str]:
        return [REASONS[int(s)] for s in self.status]

    @property
    def fits_per_second(self) -> float:
        return len(self) / self.timings["run_s"]

    def coverage(self, truth: Mapping[str, float]) -> dict[str, float]:
        """Fraction of elements whose 95 % interval contains ``truth[name]`` (Monte-Carlo calibration)."""
        return {k: float(np.mean((self.ci95[k][:, 0] <= truth[k]) & (truth[k] <= self.ci95[k][:, 1])))
                for k in self.free if k in truth}

    def summary(self) -> str:
        lines = [f"{len(self)} fits, {int(self.converged.sum())} converged, "
                 f"{int(self.identifiable.sum())} identifiable, run {self.timings['run_s']:.3f} s "
                 f"({self.fits_per_second:.1f} fits/s), compile {self.timings['compile_s']:.2f} s"]
        for k in self.free:
            v = self.params[k]
            iqr = np.subtract(*np.percentile(v, [75, 25]))
            lines.append(f"{k:>8}: median {np.median(v):.6g}, spread (IQR) {iqr:.3g}")
        return "\n".join(lines)


def _mesh_put(tree, n_dev):
    mesh = Mesh(np.array(jax.devices()), ("batch",))
    sh = NamedSharding(mesh, PartitionSpec("batch"))
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, sh), tree)


def fit_batch(system, batch: Sequence[Experiment], *, guess: Mapping[str, Any] | None = None,
              fixed: Mapping[str, float] | None = None, method: str = "lm", positive="auto", bounds=None,
              shooting: str = "single", segments: int | None = None, solver: str = "rk4", substeps: int = 1,
              estimate_initial_state: bool | None = None, max_iter: int | None = None,
              options: Mapping[str, Any] | None = None, polish: bool = True, continuity_weight: float = 10.0,
              identifiability_rtol: float = 1e-7, shard: bool | None = None,
              fast_math: bool = False, sensitivity: str | None = None, chunk: int = 4,
              workers: int | None = None) -> BatchFitResult:
    """Fit every experiment of ``batch`` independently, in one vmapped program; see the module docstring.

    >>> import identification as idf, jaxlag
    >>> cart = jaxlag.models.cart_pendulum()
    >>> data = [idf.synthetic_experiment(cart, cart.defaults, duration=2.0, rate=50.0, noise=1e-3, seed=s)
    ...         for s in range(4)]
    >>> res = idf.fit_batch(cart, data, guess={"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21},
    ...                     fixed={"l": 0.8, "g": 9.81})
    >>> res.params["m1"].shape, bool(res.converged.all())
    ((4,), True)
    """
    _check_method(method)
    if isinstance(batch, Experiment) or not isinstance(batch, Sequence) or not batch:
        raise TypeError("fit_batch takes a non-empty list of identification.Experiment objects of equal shape")
    B = len(batch)
    if isinstance(chunk, bool) or int(chunk) != chunk or chunk < 0:
        raise ValueError(f"chunk must be a non-negative integer (0: one vmap over the whole batch), got {chunk!r}")
    if workers is not None and (isinstance(workers, bool) or int(workers) != workers or workers < 1):
        raise ValueError(f"workers must be a positive integer (threads on one device), got {workers!r}")
    n_dev = jax.device_count()
    use_shard = (n_dev > 1) if shard is None else bool(shard)
    nd = n_dev if use_shard else 1
    # measured: chunks of a few elements run fastest with the variational sensitivities, one vmap of a
    # large batch with the differentiated scan (B = 256: 35 vs 28 fits/s)
    sensitivity = sensitivity or ("variational" if chunk else "autodiff")
    guess = dict(guess) if guess is not None else None
    per_elem = {k: np.broadcast_to(np.asarray(v, dtype=float), (B,)) for k, v in (guess or {}).items()}
    probs, z0s, datas = [], [], []
    for i, e in enumerate(batch):
        g = {k: float(v[i]) for k, v in per_elem.items()} if guess is not None else None
        try:
            problem, _, fixed_v, data, z0 = prepare(
                system, [e], guess=g, fixed=fixed, positive=positive, bounds=bounds, shooting=shooting,
                segments=segments, solver=solver, substeps=substeps,
                estimate_initial_state=estimate_initial_state, continuity_weight=continuity_weight,
                fast_math=fast_math, sensitivity=sensitivity, host=True)
        except ValueError as err:
            raise ValueError(f"batch element {i}: {err}") from None
        if probs and problem != probs[0]:
            raise ValueError(f"batch element {i} differs in structure (observed channels, samples or known "
                             "initial state) from element 0; fit_batch needs equal shapes")
        probs.append(problem)
        z0s.append(z0)
        datas.append(data)
    # the step Jacobians' fused layout: the vmapped program runs faster with it (see jaxlag.sensitivity)
    problem = replace(probs[0], step_jacobians="fused")
    # stack on the host: jnp.stack of B device arrays compiles a B-operand concatenation (measured
    # 3.2 s of XLA compile for B = 1000)
    z0 = np.stack(z0s)
    data = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *datas)
    max_iter = int(max_iter or DEFAULT_MAX_ITER[method])
    known_noise = all(e.noise is not None and set(e.noise) == set(e.observations) for e in batch)
    options = dict(options or {})
    if method == "lm":
        # no LAPACK call in a batched program: vmapped LAPACK kernels deadlock concurrent programs
        options.setdefault("linear_solver", "jnp")
    opts = tuple(sorted(options.items()))
    fixed_j = {k: jnp.asarray(v) for k, v in fixed_v.items()}
    prog = compiled_fit(problem, method, opts, max_iter, bool(polish), False, True, int(chunk), nd)
    # one part per device (sharded) or per worker thread on one device, all of one shape (padded with
    # copies of element 0, dropped afterwards), so that one compiled program serves every part
    n_parts = 1 if use_shard else max(1, min(int(workers or jaxlag.usable_cores()), -(-B // max(int(chunk), 1))))
    size = -(-B // (nd * n_parts)) * nd
    pad = size * n_parts - B
    if pad:
        z0 = np.concatenate([z0, np.repeat(z0[:1], pad, axis=0)])
        data = jax.tree_util.tree_map(lambda a: np.concatenate([a, np.repeat(a[:1], pad, axis=0)]), data)
    parts = [jax.tree_util.tree_map(lambda a, i=i: jnp.asarray(a[i * size:(i + 1) * size]), (z0, data))
             for i in range(n_parts)]
    if use_shard:
        parts = [_mesh_put(parts[0], n_dev)]
    compiled, compile_s = compile_cached(prog, *parts[0], fixed_j)
    t0 = time.perf_counter()
    if n_parts == 1:
        outs = [jax.block_until_ready(compiled(*parts[0], fixed_j))]
    else:
        with ThreadPoolExecutor(n_parts) as pool:
            outs = list(pool.map(lambda a: jax.block_until_ready(compiled(*a, fixed_j)), parts))
    raw = jax.tree_util.tree_map(lambda *xs: np.concatenate([np.asarray(x) for x in xs]), *outs)
    timings = {"compile_s": compile_s, "run_s": time.perf_counter() - t0}
    t0 = time.perf_counter()
    raw = jax.tree_util.tree_map(lambda a: a[:B], raw)
    spec = problem.spec
    z = raw["z"]
    an = host_analysis(problem, raw, known_noise, float(identifiability_rtol))["analysis"]
    timings["run_s"] += time.perf_counter() - t0       # the run time includes the batch's analysis
    se_z = an["se_z"]
    dpdz = np.asarray(spec.dp_dz(z[:, :spec.n_free]))
    n_data = problem.n_data
    q = _t975(n_data - z.shape[1])
    pv = {k: np.asarray(v) for k, v in spec.from_z(z[:, :spec.n_free]).items()}
    stderr = {k: dpdz[:, i] * se_z[:, i] for i, k in enumerate(spec.free)}
    ci = {k: np.stack([lo, hi], axis=1) for k, (lo, hi) in _intervals(spec, z, se_z, q).items()}
    settings = {"method": method, "solver": solver, "substeps": int(substeps), "shooting": shooting,
                "max_iter": max_iter, "options": dict(opts), "devices": n_dev if use_shard else 1,
                "sensitivity": sensitivity, "chunk": int(chunk), "workers": n_parts}
    return BatchFitResult(params=pv, stderr=stderr, ci95=ci, cost=raw["cost"], iterations=raw["iterations"],
                          converged=raw["converged"].astype(bool), status=raw["reason"],
                          identifiable=np.asarray(an["identifiable"], dtype=bool), free=spec.free,
                          settings=settings, timings=timings)
