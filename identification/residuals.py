"""Residual vectors for output-error identification: single and multiple shooting.

Contract
--------
``make_residual(problem, data, fixed) -> fun(z) -> r`` for a :class:`~identification.problem.Problem`
and its data (a tuple of per-experiment dicts of arrays: ``t``, ``y``, ``u``, ``w`` and, when known,
``x0``), so the same compiled residual serves any data of the same shapes, and ``vmap`` over a leading
batch axis fits many experiments at once.

The decision vector is ``z = [free parameters (transformed) | nuisance]``. The nuisance is, per
experiment, its initial state ``(q0, qd0)`` when unknown (single shooting) or the initial state of
every shooting segment (multiple shooting; segment 0's is fixed when the initial state is known).

* single shooting: ``r = w ⊙ (y - h(simulate(params, x0)))``, observed components ``h``;
* multiple shooting: the record is cut into ``S`` segments of equal length (the last is padded and
  masked), all simulated in parallel by ``vmap``; data residuals as above, plus continuity residuals
  ``c ⊙ (x_end(segment s) - x0(segment s+1))`` with ``c`` scaled from the data weights (velocity
  components multiplied by the segment duration so the units agree). By default the fit polishes the
  multiple-shooting estimate with single shooting, so continuity holds exactly in the final result;
  without the polish, :func:`split_residual` recovers each segment's own simulation and the defects.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import jaxlag
from jaxlag.simulate import simulate_core, stage_inputs

from .problem import ExperimentLayout, Problem

__all__ = ["make_residual", "split_residual", "state_trajectory"]


def _stage_table(problem: Problem, ts, us):
    """The solver's stage inputs for one record (fixed-step solvers; ``None`` otherwise): they depend
    only on the data, so :func:`make_residual` forms them once, outside the optimizer's iterations."""
    if not problem.solver.fixed_step:
        return None
    return stage_inputs(problem.system, ts, jaxlag.Signal(ts, us, kind=problem.input_kind), problem.solver.substeps)


def state_trajectory(problem: Problem, params, x0, d, U=None):
    """Full state trajectory ``(N, 2n)`` of one experiment from ``x0`` (single shooting); ``U`` its
    stage inputs (:func:`_stage_table`), formed here when not given."""
    n = problem.system.n
    sig = jaxlag.Signal(d["t"], d["u"], kind=problem.input_kind)
    tr = simulate_core(
        problem.system,
        params,
        x0[:n],
        x0[n:],
        d["t"],
        sig,
        solver=problem.solver,
        fast_math=problem.fast_math,
        sensitivity=problem.sensitivity,
        stage_inputs=U,
        step_jacobians=problem.step_jacobians,
    )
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
        tr = simulate_core(
            problem.system,
            params,
            x0[:n],
            x0[n:],
            ts_,
            sig,
            solver=problem.solver,
            fast_math=problem.fast_math,
            sensitivity=problem.sensitivity,
            stage_inputs=U_,
            step_jacobians=problem.step_jacobians,
        )
        return jnp.concatenate([tr.q, tr.qd], axis=1)

    X = jax.vmap(one)(starts, ts, us, U)
    return X, idx


def _stage_tables(problem: Problem, e: ExperimentLayout, d):
    """The stage inputs of one experiment (per segment for multiple shooting; ``None`` for adaptive solvers)."""
    if e.n_segments == 1:
        return _stage_table(problem, d["t"], d["u"])
    ts, us, _ = _segment_data(e, d)
    return None if not problem.solver.fixed_step else jax.vmap(lambda a, b: _stage_table(problem, a, b))(ts, us)


def _continuity_weights(problem: Problem, e: ExperimentLayout, d):
    """The weights ``(2n,)`` of one experiment's continuity residuals."""
    ns = problem.n_state
    seg_T = (d["t"][-1] - d["t"][0]) / e.n_segments
    wq = problem.continuity_weight * jnp.mean(d["w"])
    return jnp.concatenate([jnp.full((ns // 2,), 1.0), jnp.full((ns // 2,), 1.0) * seg_T]) * wq


def _segment_starts(problem: Problem, e: ExperimentLayout, d, nz):
    """Every shooting segment's initial state ``(S, 2n)`` from the experiment's nuisance ``nz``."""
    starts = nz.reshape(-1, problem.n_state)
    if e.x0_known:
        starts = jnp.concatenate([d["x0"][None], starts], axis=0)
    return starts


def _experiment_residual(problem: Problem, e: ExperimentLayout, d, nz, params, U):
    """The residual of one experiment (1-D): data residuals, then (multiple shooting) continuity."""
    obs = np.asarray(e.obs_index)
    if e.n_segments == 1:
        x0 = d["x0"] if e.x0_known else nz
        X = state_trajectory(problem, params, x0, d, U)
        return ((d["y"] - X[:, obs]) * d["w"][None, :]).ravel()
    starts = _segment_starts(problem, e, d, nz)
    X, idx = _segments(problem, e, d, params, starts, U)
    S, L = e.n_segments, e.segment_length
    N = e.n_samples
    y_pad = _pad(d["y"], S * L + 1)
    mask = np.zeros((S, L + 1))
    mask[:, :L] = 1.0
    mask[-1, L] = 1.0
    mask = mask * (idx < N)
    res = (y_pad[idx] - X[:, :, obs]) * d["w"][None, None, :] * mask[:, :, None]
    cw = _continuity_weights(problem, e, d)
    return jnp.concatenate([res.ravel(), ((X[:-1, -1, :] - starts[1:]) * cw[None, :]).ravel()])


def _groups(problem: Problem, data) -> list[list[int]]:
    """Experiments of equal layout and data shapes, grouped (in order of first appearance): each group is
    traced once and vmapped over its members."""
    groups: dict = {}
    for i, (e, d) in enumerate(zip(problem.experiments, data, strict=True)):
        key = (e, tuple(sorted((k, tuple(np.shape(v)), str(getattr(v, "dtype", ""))) for k, v in d.items())))
        groups.setdefault(key, []).append(i)
    return list(groups.values())


def make_residual(problem: Problem, data, fixed):
    """``fun(z) -> r`` for the problem on ``data`` (tuple of per-experiment dicts).

    Experiments of equal layout and data shapes (e.g. the windows of one record given as a list of
    experiments) are traced once and ``vmap``-ped over (one simulation in the program instead of one per
    experiment, which made a fit of 17 windows compile 6× slower than the same windows as shooting
    segments); the residual keeps the experiments' order. A lone experiment is traced as itself.
    """
    p = problem.spec.n_free
    sizes = problem.nuisance_sizes()
    offs = np.concatenate([[p], p + np.cumsum(sizes)]).astype(int)
    # stage inputs depend on the data only: formed here, once, not in every evaluation of fun (for a
    # group of equal experiments, by one vmap over their stacked data)
    groups = _groups(problem, data)
    tables, stacked = {}, {}
    for g in groups:
        e = problem.experiments[g[0]]
        if len(g) == 1:
            tables[g[0]] = _stage_tables(problem, e, data[g[0]])
            continue
        D = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[data[i] for i in g])
        U = jax.vmap(lambda d, e=e: _stage_tables(problem, e, d))(D) if problem.solver.fixed_step else None
        stacked[g[0]] = (D, U)

    def fun(z):
        params = problem.spec.params(z[:p], fixed)
        out = [None] * len(problem.experiments)
        for g in groups:
            e = problem.experiments[g[0]]
            if len(g) == 1:
                i = g[0]
                out[i] = _experiment_residual(problem, e, data[i], z[offs[i] : offs[i + 1]], params, tables[i])
                continue
            D, U = stacked[g[0]]
            NZ = jnp.stack([z[offs[i] : offs[i + 1]] for i in g])
            R = jax.vmap(lambda d, nz, u, e=e: _experiment_residual(problem, e, d, nz, params, u))(D, NZ, U)
            for j, i in enumerate(g):
                out[i] = R[j]
        return jnp.concatenate(out)

    return fun


def split_residual(problem: Problem, data, z, r):
    """The simulated observations, segment starts and continuity defects behind a residual ``r`` at ``z``.

    Returns, per experiment, ``(sim (N, k), starts, defects)``: ``sim`` the simulated observed channels at
    every sample (for multiple shooting, each sample from the segment it belongs to, so a segment's first
    sample is that segment's own start and the boundaries show the continuity defect; never the data);
    ``starts`` every segment's initial state ``(S, 2n)`` and ``defects`` ``x_end(segment s) - x0(segment
    s+1)`` ``(S-1, 2n)``, both ``None`` for an experiment in one segment.
    """
    p = problem.spec.n_free
    out = []
    off_z, off_r = p, 0
    for e, d, size in zip(problem.experiments, data, problem.nuisance_sizes(), strict=True):
        nz = z[off_z : off_z + size]
        off_z += size
        k = len(e.obs_index)
        if e.n_segments == 1:
            m = e.n_samples * k
            out.append((d["y"] - r[off_r : off_r + m].reshape(e.n_samples, -1) / d["w"][None, :], None, None))
            off_r += m
            continue
        S, L, N = e.n_segments, e.segment_length, e.n_samples
        m = S * (L + 1) * k
        res = r[off_r : off_r + m].reshape(S, L + 1, k)
        off_r += m
        # every sample's unmasked entry: positions 0..L-1 of each segment, then the last segment's end
        flat = jnp.concatenate([res[:, :L, :].reshape(S * L, k), res[-1:, L, :]], axis=0)[:N]
        sim = d["y"] - flat / d["w"][None, :]
        mc = (S - 1) * problem.n_state
        defects = r[off_r : off_r + mc].reshape(S - 1, problem.n_state) / _continuity_weights(problem, e, d)[None, :]
        off_r += mc
        out.append((sim, _segment_starts(problem, e, d, nz), defects))
    return out
