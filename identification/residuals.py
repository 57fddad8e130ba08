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
  components multiplied by the segment duration so the units agree). The fit polishes the
  multiple-shooting estimate with single shooting, so continuity holds exactly in the final result.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import jaxlag
from jaxlag.simulate import simulate_core, stage_inputs

from .problem import ExperimentLayout, Problem

__all__ = ["make_residual", "state_trajectory"]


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
            tables.append(
                None if not problem.solver.fixed_step else jax.vmap(lambda a, b: _stage_table(problem, a, b))(ts, us)
            )

    def fun(z):
        params = problem.spec.params(z[:p], fixed)
        out = []
        off = p
        for e, d, size, U in zip(problem.experiments, data, sizes, tables, strict=True):
            nz = z[off : off + size]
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
