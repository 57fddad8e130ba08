"""Residual vectors for output-error identification: single and multiple shooting.

Contract
--------
A :class:`Problem` is the static (hashable) part of an estimation problem: the system, the parameter
spec, per experiment which state components are observed, whether its initial state is known, the
shooting scheme and the integrator settings. Data are a tuple of dicts of arrays, one per experiment
(``t``, ``y``, ``u``, ``w`` and, when known, ``x0``), so the same compiled residual serves any data of
the same shapes, and ``vmap`` over a leading batch axis fits many experiments at once.

The decision vector is ``z = [free parameters (transformed) | nuisance]``. The nuisance is, per
experiment, its initial state ``(q0, qd0)`` when unknown (single shooting) or the initial state of
every shooting segment (multiple shooting; segment 0's is fixed when the initial state is known).

* single shooting: ``r = w ⊙ (y - h(simulate(params, x0)))``, observed components ``h``;
* multiple shooting: the record is cut into ``S`` segments of equal length (the last is padded and
  masked), all simulated in parallel by ``vmap``; data residuals as above, plus continuity residuals
  ``c ⊙ (x_end(segment s) - x0(segment s+1))`` with ``c`` scaled from the data weights (velocity
  components multiplied by the segment duration so the units agree). The fit polishes the
  multiple-shooting estimate with single shooting, so continuity holds exactly in the final result.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

import jaxlag
from jaxlag.simulate import simulate_core, stage_inputs

from .parameters import ParameterSpec

__all__ = ["Problem", "ExperimentLayout", "make_residual", "state_trajectory", "initial_state_guess",
           "initial_state_guesses", "segment_layout"]


@dataclass(frozen=True)
class ExperimentLayout:
    obs_index: tuple[int, ...]
    x0_known: bool
    n_samples: int
    n_segments: int = 1          # 1: single shooting
    segment_length: int = 0      # intervals per segment (multiple shooting)


@dataclass(frozen=True)
class Problem:
    system: jaxlag.LagrangianSystem
    spec: ParameterSpec
    experiments: tuple[ExperimentLayout, ...]
    solver: str = "rk4"
    substeps: int = 1
    input_kind: str = "linear"
    continuity_weight: float = 10.0
    fast_math: bool = False
    sensitivity: str = "variational"     # how the RK4 path is differentiated (see jaxlag.simulate_core)
    step_jacobians: str = "loop"         # their layout: "fused" in fit_batch's vmapped program

    @property
    def n_state(self) -> int:
        return 2 * self.system.n

    def nuisance_sizes(self) -> tuple[int, ...]:
        sizes = []
        for e in self.experiments:
            k = e.n_segments - (1 if e.x0_known else 0)
            sizes.append(k * self.n_state)
        return tuple(sizes)

    @property
    def n_z(self) -> int:
        return self.spec.n_free + sum(self.nuisance_sizes())

    @property
    def n_data(self) -> int:
        """Number of observed data values (samples × observed channels, over the experiments)."""
        return sum(e.n_samples * len(e.obs_index) for e in self.experiments)

    def residual_size(self) -> int:
        """Length of the residual vector (static)."""
        m = 0
        for e in self.experiments:
            k = len(e.obs_index)
            if e.n_segments == 1:
                m += e.n_samples * k
            else:
                m += e.n_segments * (e.segment_length + 1) * k + (e.n_segments - 1) * self.n_state
        return m

    def single_shooting(self) -> Problem:
        exps = tuple(ExperimentLayout(e.obs_index, e.x0_known, e.n_samples) for e in self.experiments)
        return Problem(self.system, self.spec, exps, self.solver, self.substeps, self.input_kind,
                       self.continuity_weight, self.fast_math, self.sensitivity)


def segment_layout(n_samples: int, n_segments: int) -> tuple[int, int]:
    """``(segment_length, padded_samples)`` for cutting ``n_samples`` into ``n_segments``."""
    L = -(-(n_samples - 1) // n_segments)
    return L, n_segments * L + 1


def _stage_table(problem: Problem, ts, us):
    """The solver's stage inputs for one record (fixed-step solvers; ``None`` otherwise): they depend
    only on the data, so :func:`make_residual` forms them once, outside the optimizer's iterations."""
    if problem.solver not in ("rk4", "midpoint"):
        return None
    return stage_inputs(problem.system, ts, jaxlag.Signal(ts, us, kind=problem.input_kind), problem.substeps)


def state_trajectory(problem: Problem, params, x0, d, U=None):
    """Full state trajectory ``(N, 2n)`` of one experiment from ``x0`` (single shooting); ``U`` its
    stage inputs (:func:`_stage_table`), formed here when not given."""
    n = problem.system.n
    sig = jaxlag.Signal(d["t"], d["u"], kind=problem.input_kind)
    tr = simulate_core(problem.system, params, x0[:n], x0[n:], d["t"], sig, solver=problem.solver,
                       substeps=problem.substeps, fast_math=problem.fast_math,
                       sensitivity=problem.sensitivity, stage_inputs=U,
                       step_jacobians=problem.step_jacobians)
    return jnp.concatenate([tr.q, tr.qd], axis=1)


def _pad(a, total):
    extra = total - a.shape[0]
    if extra == 0:
        return a
    return jnp.concatenate([a, jnp.repeat(a[-1:], extra, axis=0)], axis=0)


def _segment_data(e: ExperimentLayout, d):
    """Sample times and inputs of every shooting segment, ``(S, L+1)`` and ``(S, L+1, m)``, and the
    sample index of each ``(S, L+1)`` (the last segment padded past the record's end)."""
    S, L = e.n_segments, e.segment_length
    total = S * L + 1
    N = e.n_samples
    t = d["t"]
    dt_last = t[-1] - t[-2]
    t_pad = jnp.concatenate([t, t[-1] + dt_last * jnp.arange(1, total - N + 1, dtype=t.dtype)])
    idx = np.arange(S)[:, None] * L + np.arange(L + 1)[None, :]
    return t_pad[idx], _pad(d["u"], total)[idx], idx


def _segments(problem: Problem, e: ExperimentLayout, d, params, starts, U=None):
    """Simulate all segments in parallel; returns states ``(S, L+1, 2n)`` and the sample indices.
    ``U``: the segments' stage inputs ``(S, …)``, formed here when not given."""
    ts, us, idx = _segment_data(e, d)
    n = problem.system.n
    if U is None:
        U = jax.vmap(lambda a, b: _stage_table(problem, a, b))(ts, us)

    def one(x0, ts_, us_, U_):
        sig = jaxlag.Signal(ts_, us_, kind=problem.input_kind)
        tr = simulate_core(problem.system, params, x0[:n], x0[n:], ts_, sig, solver=problem.solver,
                           substeps=problem.substeps, fast_math=problem.fast_math,
                           sensitivity=problem.sensitivity, stage_inputs=U_,
                           step_jacobians=problem.step_jacobians)
        return jnp.concatenate([tr.q, tr.qd], axis=1)

    X = jax.vmap(one)(starts, ts, us, U)
    return X, idx


def make_residual(problem: Problem, data, fixed):
    """``fun(z) -> r`` for the problem on ``data`` (tuple of per-experiment dicts)."""
    p = problem.spec.n_free
    sizes = problem.nuisance_sizes()
    ns = problem.n_state
    # stage inputs depend on the data only: formed here, once, not in every evaluation of fun
    tables = []
    for e, d in zip(problem.experiments, data, strict=True):
        if e.n_segments == 1:
            tables.append(_stage_table(problem, d["t"], d["u"]))
        else:
            ts, us, _ = _segment_data(e, d)
            tables.append(None if problem.solver not in ("rk4", "midpoint")
                          else jax.vmap(lambda a, b: _stage_table(problem, a, b))(ts, us))

    def fun(z):
        params = problem.spec.params(z[:p], fixed)
        out = []
        off = p
        for e, d, size, U in zip(problem.experiments, data, sizes, tables, strict=True):
            nz = z[off:off + size]
            off += size
            obs = np.asarray(e.obs_index)
            if e.n_segments == 1:
                x0 = d["x0"] if e.x0_known else nz
                X = state_trajectory(problem, params, x0, d, U)
                out.append(((d["y"] - X[:, obs]) * d["w"][None, :]).ravel())
                continue
            starts = nz.reshape(-1, ns)
            if e.x0_known:
                starts = jnp.concatenate([d["x0"][None], starts], axis=0)
            X, idx = _segments(problem, e, d, params, starts, U)
            S, L = e.n_segments, e.segment_length
            N = e.n_samples
            y_pad = _pad(d["y"], S * L + 1)
            mask = np.zeros((S, L + 1))
            mask[:, :L] = 1.0
            mask[-1, L] = 1.0
            mask = mask * (idx < N)
            res = (y_pad[idx] - X[:, :, obs]) * d["w"][None, None, :] * mask[:, :, None]
            out.append(res.ravel())
            seg_T = (d["t"][-1] - d["t"][0]) / S
            wq = problem.continuity_weight * jnp.mean(d["w"])
            cw = jnp.concatenate([jnp.full((ns // 2,), 1.0), jnp.full((ns // 2,), 1.0) * seg_T]) * wq
            out.append(((X[:-1, -1, :] - starts[1:]) * cw[None, :]).ravel())
        return jnp.concatenate(out)

    return fun


def initial_state_guesses(a, n: int, nodes, window: int = 7) -> np.ndarray:
    """Guesses of ``(q, qd)`` at the sample indices ``nodes`` from the data, ``(len(nodes), 2n)``: at each, a
    local quadratic fit of every observed position (value and slope) over ``min(window, N)`` samples
    (shifted inwards at the ends), observed velocities by the same fit's value, and 0 for unobserved
    components. The least-squares fits (columns scaled as ``numpy.polyfit`` does) are solved for all
    nodes at once by a batched QR."""
    t, y, idx = np.asarray(a["t"], dtype=float), np.asarray(a["y"], dtype=float), a["obs_index"]
    N = t.shape[0]
    nodes = np.asarray(nodes, dtype=int)
    x = np.zeros((nodes.size, 2 * n))
    if nodes.size == 0:
        return x
    w = min(window, N)
    deg = min(2, w - 1)
    lo = np.maximum(0, np.minimum(nodes - window // 2, N - window))
    rows = lo[:, None] + np.arange(w)[None, :]                         # (nodes, w)
    tt = t[rows] - t[nodes][:, None]
    V = tt[..., None] ** np.arange(deg, -1, -1)[None, None, :]         # polyfit's order: highest power first
    scale = np.sqrt(np.sum(V * V, axis=1))                            # (nodes, deg+1)
    scale[scale == 0] = 1.0
    Vs = V / scale[:, None, :]
    Qv, Rv = np.linalg.qr(Vs)                                          # least squares by QR, all nodes at once
    for j, k in enumerate(idx):
        rhs = np.einsum("nwk,nw->nk", Qv, y[rows, j])
        coef = np.linalg.solve(Rv, rhs[..., None])[..., 0] / scale    # (nodes, deg+1)
        x[:, k] = coef[:, -1]                                          # value at the node
        if k < n and (k + n) not in idx:
            x[:, k + n] = coef[:, -2] if deg >= 1 else 0.0            # slope at the node
    return x


def initial_state_guess(arrays: dict, n: int, at: int = 0, window: int = 7) -> np.ndarray:
    """:func:`initial_state_guesses` at one sample index ``at``: ``(2n,)``."""
    return initial_state_guesses(arrays, n, [at], window)[0]
