"""``fit_batch``: thousands of independent fits in one compiled, vmapped program.

Contract
--------
``fit_batch(system, batch, *, guess, fixed, method="lm", ...) -> BatchFitResult``

* ``batch`` — a list of equal-shape :class:`~identification.Experiment` objects;
* ``guess`` — a dict of scalars (shared start) or of arrays of shape ``(B,)`` (one start per element);
* the same options as :func:`identification.fit` (single experiment per element);
* ``chunk`` (default 8) — on one device, elements are fitted ``chunk`` at a time under ``vmap``, the
  chunks one after another (``lax.map``); ``0`` vmaps the whole batch at once. Measured on 2 cores
  (B = 128, 1000 samples, 8 unknowns): 61–63 fits/s for chunks of 4–16 against 24 fits/s for one vmap
  of the batch — a lock-step batch runs until its slowest element converges, and its per-step working
  set (tangent trajectories, stage Jacobians: tens of MB) leaves the cache;
* ``sensitivity`` — default ``"variational"`` for chunks, ``"autodiff"`` for one vmap of the whole
  batch (measured faster in each case; see :func:`jaxlag.simulate_core`).

Each element runs the same program as :func:`fit` (``jax.vmap`` of it), so ``fit_batch`` equals a
loop of ``fit``. Elements are independent: a non-finite simulation in one element is rejected by its
own optimizer and never touches the others; ``converged`` and ``status`` are per element.

Devices: when ``jax.device_count() > 1`` the batch axis is sharded across the devices with a
``NamedSharding`` over a 1-D mesh (padded to a multiple of the device count with copies of element
0, dropped afterwards), as one vmap of the whole batch: chunking over several XLA:CPU devices
(``lax.map`` over chunks split across devices, ``shard_map`` of ``lax.map``, or even two independent
single-device chunked programs dispatched to the two devices at once) hung at B ≥ 32–256 in tests —
two programs with while loops running concurrently on XLA:CPU devices — so it is not used there.
On several hosts, call ``jax.distributed.initialize()`` in every process first; the same code then
shards over all global devices (each process should pass the full batch or use
``jax.make_array_from_process_local_data``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .experiment import Experiment
from .fit import DEFAULT_MAX_ITER, _check_method, _intervals, _t975, compiled_fit, prepare, run_compiled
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
              fast_math: bool = False, sensitivity: str | None = None, chunk: int = 8) -> BatchFitResult:
    """Fit every experiment of ``batch`` independently, in one vmapped program; see the module docstring."""
    _check_method(method)
    if isinstance(batch, Experiment) or not isinstance(batch, Sequence) or not batch:
        raise TypeError("fit_batch takes a non-empty list of identification.Experiment objects of equal shape")
    B = len(batch)
    if isinstance(chunk, bool) or int(chunk) != chunk or chunk < 0:
        raise ValueError(f"chunk must be a non-negative integer (0: one vmap over the whole batch), got {chunk!r}")
    n_dev = jax.device_count()
    use_shard = (n_dev > 1) if shard is None else bool(shard)
    nd = n_dev if use_shard else 1
    # Over several devices the whole batch is one sharded vmap: chunking it (lax.map over chunks split
    # over the devices, or shard_map of lax.map over local shards) deadlocked XLA:CPU at B >= 32-256.
    chunk = int(chunk) if nd == 1 else 0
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
    problem = probs[0]
    # stack on the host: jnp.stack of B device arrays compiles a B-operand concatenation (measured
    # 3.2 s of XLA compile for B = 1000)
    z0 = jnp.asarray(np.stack(z0s))
    data = jax.tree_util.tree_map(lambda *xs: jnp.asarray(np.stack(xs)), *datas)
    max_iter = int(max_iter or DEFAULT_MAX_ITER[method])
    known_noise = all(e.noise is not None and set(e.noise) == set(e.observations) for e in batch)
    opts = tuple(sorted((options or {}).items()))
    fixed_j = {k: jnp.asarray(v) for k, v in fixed_v.items()}
    prog = compiled_fit(problem, method, opts, max_iter, bool(polish), float(identifiability_rtol), known_noise,
                        False, True, chunk)
    pad = (-B) % nd
    if pad:
        z0 = jnp.concatenate([z0, jnp.repeat(z0[:1], pad, axis=0)])
        data = jax.tree_util.tree_map(lambda a: jnp.concatenate([a, jnp.repeat(a[:1], pad, axis=0)]), data)
    if use_shard:
        z0, data = _mesh_put((z0, data), n_dev)
    raw, timings = run_compiled(prog, z0, data, fixed_j)
    raw = jax.tree_util.tree_map(lambda a: np.asarray(a)[:B], raw)
    spec = problem.spec
    z = raw["z"]
    se_z = raw["analysis"]["se_z"]
    dpdz = np.asarray(spec.dp_dz(z[:, :spec.n_free]))
    n_data = problem.n_data
    q = _t975(n_data - z.shape[1])
    pv = {k: np.asarray(v) for k, v in spec.from_z(z[:, :spec.n_free]).items()}
    stderr = {k: dpdz[:, i] * se_z[:, i] for i, k in enumerate(spec.free)}
    ci = {k: np.stack([lo, hi], axis=1) for k, (lo, hi) in _intervals(spec, z, se_z, q).items()}
    settings = {"method": method, "solver": solver, "substeps": int(substeps), "shooting": shooting,
                "max_iter": max_iter, "options": dict(opts), "devices": n_dev if use_shard else 1,
                "sensitivity": sensitivity, "chunk": int(chunk)}
    return BatchFitResult(params=pv, stderr=stderr, ci95=ci, cost=raw["cost"], iterations=raw["iterations"],
                          converged=raw["converged"].astype(bool), status=raw["reason"],
                          identifiable=raw["analysis"]["identifiable"].astype(bool), free=spec.free,
                          settings=settings, timings=timings)
