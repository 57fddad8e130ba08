"""``fit_ipopt``: the estimation problem of :func:`identification.fit`, solved by CasADi + IPOPT.

Contract
--------
``fit_ipopt(system, data, *, guess, fixed, positive="auto", bounds=None, solver="rk4", substeps=1,
shooting="multiple", segments=None, estimate_initial_state=None, ipopt_options=None, max_iter=500)``
returns an :class:`~identification.fit.FitResult`, like ``fit``:

* the model is :class:`jaxlag.casadi.CasadiModel` (the user's JAX functions translated to CasADi SX,
  equations of motion by CasADi's AD);
* the integrator is the JAX path's: RK4 with ``substeps`` equal steps per sample interval, the inputs
  interpolated on the data (``input_kind`` linear or zero-order hold) at the start, midpoint and end of
  every substep, evaluated by the same :class:`jaxlag.Signal` and :func:`jaxlag.integrators.stage_times`
  as :func:`jaxlag.simulate.simulate_core`; so at the solution the cost equals ``fit``'s single-shooting
  cost to rounding;
* direct multiple shooting (``shooting="multiple"``): the state at every shooting node is a decision
  variable, by default one node per sample (``segments=None``; ``segments=S`` cuts each record into
  ``S`` segments of near-equal length), continuity is an equality constraint; ``shooting="single"``
  keeps only the initial states. Several experiments share the parameters, each has its own nodes;
* parameters: names are validated and the spec built by :func:`identification.parameters.make_spec`
  (through :func:`identification.fit.prepare`); positive parameters are estimated on a log scale as in
  ``fit``; a parameter with ``bounds=`` is an IPOPT variable in physical units with those bounds
  (IPOPT handles bounds natively; the logistic transform of ``fit`` is only used to report it);
  fixed parameters are constants; the initial state of an experiment is estimated when the data do not
  give it (or ``estimate_initial_state=True``), otherwise node 0 is fixed to it;
* uncertainty: :func:`identification.uncertainty.analyse` on the residual and Jacobian (both by CasADi)
  of the *single-shooting* residual at the IPOPT solution, in ``fit``'s decision variables;
* ``converged`` is IPOPT's ``return_status`` in ``('Solve_Succeeded', 'Solved_To_Acceptable_Level')``,
  ``reason`` is that status text, ``iterations`` IPOPT's iteration count, ``history`` IPOPT's
  per-iteration objective (``cost``) and primal/dual infeasibilities; ``status`` follows
  :data:`identification.optimizers.REASONS` (1 converged, 5 iteration or time limit, 7 other failure).

``ipopt_options`` are IPOPT options (``{"tol": 1e-12, "print_level": 5, "linear_solver": "mumps"}``;
prefixed with ``ipopt.`` for CasADi); ``nlpsol_options`` are CasADi ``nlpsol`` options.

Example
-------
>>> import identification as idf, jaxlag
>>> from identification.ipopt import fit_ipopt
>>> cart = jaxlag.models.cart_pendulum()
>>> data = idf.synthetic_experiment(cart, cart.defaults, duration=2.0, rate=50.0, noise=0.0)
>>> res = fit_ipopt(cart, data, guess={"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21},
...                 fixed={"l": 0.8, "g": 9.81})
>>> res.converged, round(res.params["k"], 6)
(True, 20.0)
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from functools import partial
from typing import Any

import casadi as ca
import jax
import jax.numpy as jnp
import numpy as np

import jaxlag
from jaxlag.casadi import CasadiModel
from jaxlag.integrators import stage_times
from jaxlag.signals import as_input_fn

from .experiment import Experiment
from .fit import FitResult, package, prepare
from .residuals import initial_state_guess
from .uncertainty import analyse

__all__ = ["fit_ipopt", "CONVERGED_STATUSES", "build_interval_map"]

CONVERGED_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
_LIMIT_STATUSES = ("Maximum_Iterations_Exceeded", "Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded")


def _as_experiments(data) -> list[Experiment]:
    if isinstance(data, Experiment):
        return [data]
    if isinstance(data, Sequence) and data and all(isinstance(e, Experiment) for e in data):
        return list(data)
    raise TypeError("data must be an identification.Experiment or a non-empty list of them; "
                    f"got {type(data).__name__}")


def build_interval_map(model: CasadiModel, substeps: int) -> ca.Function:
    """``F(x, p, U, t0, t1) -> x1``: ``substeps`` RK4 steps over one sample interval (SX).

    ``U`` holds the stage inputs ``(substep, stage in (start, midpoint, end), input)`` flattened in
    that order; the arithmetic is :func:`jaxlag.integrators.rk4_step`'s.
    """
    ns, npar, m = 2 * model.n, model.p.numel(), model.n_inputs
    x = ca.SX.sym("x", ns)
    p = ca.SX.sym("p", npar)
    U = ca.SX.sym("U", 3 * m * substeps)
    t0 = ca.SX.sym("t0")
    t1 = ca.SX.sym("t1")
    h = (t1 - t0) / substeps
    f = model.rhs
    y = x
    for k in range(substeps):
        t = t0 + k * h
        base = 3 * m * k
        u0, um, u1 = (U[base + j * m:base + (j + 1) * m] for j in range(3))
        k1 = f(t, y, p, u0)
        k2 = f(t + 0.5 * h, y + (0.5 * h) * k1, p, um)
        k3 = f(t + 0.5 * h, y + (0.5 * h) * k2, p, um)
        k4 = f(t + h, y + h * k3, p, u1)
        y = y + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    return ca.Function("rk4_interval", [x, p, U, t0, t1], [y], ["x", "p", "U", "t0", "t1"], ["x1"])


@partial(jax.jit, static_argnums=(2, 3, 4))
def _stage_inputs_jit(ts, u, n_inputs: int, substeps: int, kind: str):
    sig = jaxlag.Signal(ts, u, kind=kind)
    u_fn = as_input_fn(sig, n_inputs)
    t_st, t_ref = stage_times(ts, substeps)
    return jax.vmap(u_fn)(t_st.ravel(), t_ref.ravel())    # (N-1)*substeps*3 rows of (m,)


def _stage_inputs(a, n_inputs: int, substeps: int, kind: str) -> np.ndarray:
    """Stage inputs ``(N-1, substeps*3*m)`` exactly as :func:`jaxlag.simulate.simulate_core` computes them
    (one jitted program: eager evaluation would compile every small operation separately)."""
    N = a["t"].shape[0]
    if n_inputs == 0:
        return np.zeros((N - 1, 0))
    U = _stage_inputs_jit(jnp.asarray(a["t"], dtype=jnp.float64), jnp.asarray(a["u"], dtype=jnp.float64),
                          n_inputs, substeps, kind)
    return np.asarray(U).reshape(N - 1, substeps * 3 * n_inputs)


_analyse_jit = jax.jit(analyse, static_argnums=(0, 5, 6, 7))


def _segment_bounds(n_samples: int, n_segments: int) -> np.ndarray:
    """Node sample indices ``(S+1,)``: the first ``(N-1) % S`` segments one interval longer."""
    K = n_samples - 1
    L, r = divmod(K, n_segments)
    lengths = [L + 1] * r + [L] * (n_segments - r)
    return np.concatenate([[0], np.cumsum(lengths)]).astype(int)


def _transform_sx(spec, theta, how: str):
    """Physical free-parameter values from a symbolic vector: ``how="ipopt"`` (IPOPT variables: log for
    positive, physical for bounded and unconstrained) or ``how="spec"`` (``fit``'s z, logistic for bounded)."""
    out = {}
    for i, (k, tr, bd) in enumerate(zip(spec.free, spec.transforms, spec.bounds, strict=True)):
        v = theta[i]
        if tr == "log":
            out[k] = ca.exp(v)
        elif tr == "bounded" and how == "spec":
            lo, hi = bd
            out[k] = lo + (hi - lo) / (1 + ca.exp(-v))
        else:
            out[k] = v
    return out


def _param_vector(model: CasadiModel, free: Mapping, fixed: Mapping):
    return ca.vertcat(*[free[k] if k in free else float(fixed[k]) for k in model.params_names])


def _ipopt_options(ipopt_options, nlpsol_options, max_iter, tol):
    opts: dict[str, Any] = {"print_time": False, "show_eval_warnings": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                            "ipopt.max_iter": int(max_iter), "ipopt.tol": float(tol)}
    for k, v in (ipopt_options or {}).items():
        opts[k if k.startswith("ipopt.") else f"ipopt.{k}"] = v
    opts.update(nlpsol_options or {})
    return opts


def fit_ipopt(system, data, *, guess: Mapping[str, float] | None = None, fixed: Mapping[str, float] | None = None,
              positive="auto", bounds=None, solver: str = "rk4", substeps: int = 1, shooting: str = "multiple",
              segments: int | None = None, estimate_initial_state: bool | None = None,
              ipopt_options: Mapping[str, Any] | None = None, max_iter: int = 500, tol: float = 1e-10,
              nlpsol_options: Mapping[str, Any] | None = None, identifiability_rtol: float = 1e-7,
              model: CasadiModel | None = None) -> FitResult:
    """Fit the free parameters of ``system`` to ``data`` with CasADi + IPOPT; see the module docstring."""
    t_start = time.perf_counter()
    if solver != "rk4":
        raise ValueError(f"fit_ipopt integrates with the JAX path's fixed-step RK4 only; got solver={solver!r} "
                         "(use identification.fit for 'dopri5' or 'midpoint')")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    substeps = int(substeps)
    if shooting not in ("single", "multiple"):
        raise ValueError(f"shooting must be 'single' or 'multiple', got {shooting!r}")
    exps = _as_experiments(data)
    problem, guess_v, fixed_v, _, z0 = prepare(
        system, exps, guess=guess, fixed=fixed, positive=positive, bounds=bounds, shooting="single",
        segments=None, solver="rk4", substeps=substeps, estimate_initial_state=estimate_initial_state,
        continuity_weight=10.0)
    spec = problem.spec
    z0 = np.asarray(z0)
    n, ns = system.n, 2 * system.n
    if model is None:
        model = CasadiModel(system)
    elif tuple(model.params_names) != tuple(system.parameter_names) or model.system is not system:
        raise ValueError("model= must be CasadiModel(system) for this system with its parameter order")
    t_model = time.perf_counter()

    F = build_interval_map(model, substeps)
    maps: dict[int, ca.Function] = {}

    def fmap(count):
        if count not in maps:
            maps[count] = F.map(count)
        return maps[count]

    # ------------------------------------------------------------------ decision variables
    nf = spec.n_free
    theta0, lb_theta, ub_theta = [], [], []
    for k, tr, bd in zip(spec.free, spec.transforms, spec.bounds, strict=True):
        v = guess_v[k]
        if tr == "log":
            theta0.append(np.log(v))
            lb_theta.append(-np.inf)
            ub_theta.append(np.inf)
        else:
            theta0.append(v)
            lb_theta.append(bd[0] if tr == "bounded" else -np.inf)
            ub_theta.append(bd[1] if tr == "bounded" else np.inf)
    arrays = [e.arrays(system) for e in exps]
    n_segs = []
    for i, e in enumerate(exps):
        K = e.n_samples - 1
        if shooting == "single":
            S = 1
        elif segments is None:
            S = K
        else:
            S = int(segments)
            if not 1 <= S <= K:
                raise ValueError(f"segments={segments} does not fit experiment {i} with {e.n_samples} samples; "
                                 f"use 1..{K} (None: one shooting node per sample interval)")
        n_segs.append(S)
    nw = nf + sum((S + 1) * ns for S in n_segs)
    w = ca.MX.sym("w", nw)
    theta = w[:nf]
    P = _param_vector(model, _transform_sx(spec, theta, "ipopt"), fixed_v)
    w0 = [np.asarray(theta0, dtype=float)]
    lbw = [np.asarray(lb_theta, dtype=float)]
    ubw = [np.asarray(ub_theta, dtype=float)]

    obj_terms, g_terms, layouts = [], [], []
    off_w, off_z = nf, nf
    for e, a, lay, S in zip(exps, arrays, problem.experiments, n_segs, strict=True):
        N = e.n_samples
        obs = list(lay.obs_index)
        Y = ca.DM(np.asarray(a["y"]).T)                       # (n_obs, N)
        Wt = ca.DM(np.asarray(a["w"], dtype=float))           # (n_obs, 1)
        tt = np.asarray(a["t"], dtype=float)
        Ustage = _stage_inputs(a, system.n_inputs, substeps, problem.input_kind)
        b = _segment_bounds(N, S)
        Xn = ca.reshape(w[off_w:off_w + (S + 1) * ns], ns, S + 1)
        # node guesses: the fit's x0 guess (or the known x0) at node 0, local data fits elsewhere
        if lay.x0_known:
            x0_guess = np.asarray(a["x0"], dtype=float)
        else:
            x0_guess = z0[off_z:off_z + ns]
            off_z += ns
        guesses = [x0_guess] + [initial_state_guess(a, n, int(k)) for k in b[1:]]
        w0.append(np.concatenate(guesses))
        lo = np.full((S + 1) * ns, -np.inf)
        hi = np.full((S + 1) * ns, np.inf)
        if lay.x0_known:
            lo[:ns] = hi[:ns] = x0_guess
        lbw.append(lo)
        ubw.append(hi)
        off_w += (S + 1) * ns

        def weighted(states, cols, Y=Y, Wt=Wt, obs=obs):
            diff = Y[:, list(cols)] - states[obs, :]
            return ca.mtimes(ca.diag(Wt), diff)

        obj_terms.append(ca.sumsqr(weighted(Xn, b)))
        lengths = np.diff(b)
        cur = Xn[:, :S]
        for j in range(int(lengths.max())):
            A = int(np.sum(lengths > j))                      # active segments: a prefix
            k = b[:A] + j
            nxt = fmap(A)(cur[:, :A], ca.repmat(P, 1, A), ca.DM(Ustage[k].T), ca.DM(tt[k]).T,
                          ca.DM(tt[k + 1]).T)
            interior = [s for s in range(A) if j + 1 < lengths[s]]
            ends = [s for s in range(A) if j + 1 == lengths[s]]
            if interior:
                obj_terms.append(ca.sumsqr(weighted(nxt[:, interior], k[interior] + 1)))
            if ends:
                g_terms.append(ca.vec(nxt[:, ends] - Xn[:, [s + 1 for s in ends]]))
            cur = nxt
        layouts.append((b, Ustage, tt, Y, Wt, obs))

    obj = 0.5 * ca.sum1(ca.vertcat(*obj_terms))
    g = ca.vertcat(*g_terms) if g_terms else ca.MX(0, 1)
    opts = _ipopt_options(ipopt_options, nlpsol_options, max_iter, tol)
    nlp_solver = ca.nlpsol("fit_ipopt", "ipopt", {"x": w, "f": obj, "g": g}, opts)
    t_built = time.perf_counter()
    sol = nlp_solver(x0=np.concatenate(w0), lbx=np.concatenate(lbw), ubx=np.concatenate(ubw), lbg=0.0, ubg=0.0)
    t_solved = time.perf_counter()
    stats = nlp_solver.stats()
    status_text = str(stats["return_status"])
    converged = status_text in CONVERGED_STATUSES
    code = 1 if converged else (5 if status_text in _LIMIT_STATUSES else 7)
    w_opt = np.asarray(sol["x"]).ravel()

    # ------------------------------------------------------------------ fit's z at the solution
    th = w_opt[:nf]
    z_par = []
    for i, (tr, bd) in enumerate(zip(spec.transforms, spec.bounds, strict=True)):
        if tr == "bounded":
            lo_b, hi_b = bd
            s = np.clip((th[i] - lo_b) / (hi_b - lo_b), 1e-15, 1 - 1e-15)
            z_par.append(np.log(s / (1 - s)))
        else:
            z_par.append(th[i])
    z_parts = [np.asarray(z_par, dtype=float)]
    off_w = nf
    for lay, S in zip(problem.experiments, n_segs, strict=True):
        if not lay.x0_known:
            z_parts.append(w_opt[off_w:off_w + ns])
        off_w += (S + 1) * ns
    z = np.concatenate(z_parts)

    # ------------------------------------------------------------------ single-shooting residual and Jacobian
    zs = ca.MX.sym("z", z.shape[0])
    Ps = _param_vector(model, _transform_sx(spec, zs[:nf], "spec"), fixed_v)
    r_parts, state_parts = [], []
    off = nf
    for lay, (_, Ustage, tt, Y, Wt, obs), a in zip(problem.experiments, layouts, arrays, strict=True):
        if lay.x0_known:
            x0 = ca.DM(np.asarray(a["x0"], dtype=float))
        else:
            x0 = zs[off:off + ns]
            off += ns
        K = tt.shape[0] - 1
        X = F.mapaccum(K)(x0, ca.repmat(Ps, 1, K), ca.DM(Ustage.T), ca.DM(tt[:-1]).T, ca.DM(tt[1:]).T)
        Xall = ca.horzcat(x0, X)
        R = ca.mtimes(ca.diag(Wt), Y - Xall[obs, :])
        r_parts.append(ca.vec(R))                              # sample-major, as make_residual
        state_parts.append(Xall)
    r_sym = ca.vertcat(*r_parts)
    rj = ca.Function("rj", [zs], [r_sym, ca.jacobian(r_sym, zs)] + state_parts)
    outs = rj(z)
    r = np.asarray(outs[0]).ravel()
    J = np.asarray(ca.densify(outs[1]))
    cost = 0.5 * float(r @ r)
    n_data = sum(e.n_samples * len(e.obs_index) for e in problem.experiments)
    known_noise = all(e.noise is not None and set(e.noise) == set(e.observations) for e in exps)
    an = _analyse_jit(spec, jnp.asarray(z), jnp.asarray(r), jnp.asarray(J), jnp.asarray(cost), n_data, known_noise,
                 float(identifiability_rtol))
    sims, x0s = [], []
    for lay, Xall in zip(problem.experiments, outs[2:], strict=True):
        Xall = np.asarray(Xall)
        sims.append(Xall[list(lay.obs_index), :].T)
        x0s.append(Xall[:, 0])
    it = int(stats["iter_count"])
    hist = stats.get("iterations", {})
    history = {}
    for key, name in (("obj", "cost"), ("inf_pr", "inf_pr"), ("inf_du", "inf_du"), ("mu", "mu")):
        if key in hist:
            history[name] = np.asarray(hist[key], dtype=float)
    t_end = time.perf_counter()
    raw = {"z": z, "cost": cost, "iterations": it, "reason": code, "converged": converged,
           "history": history, "analysis": {k: np.asarray(v) for k, v in an._asdict().items()},
           "sims": tuple(sims), "x0s": tuple(x0s)}
    ipopt_opts = {k[6:]: v for k, v in opts.items() if k.startswith("ipopt.")}
    settings = {"method": "ipopt", "solver": "rk4", "substeps": substeps, "shooting": shooting,
                "segments": n_segs, "max_iter": int(max_iter), "options": ipopt_opts,
                "estimate_initial_state": [not e.x0_known for e in problem.experiments],
                "transforms": dict(zip(spec.free, spec.transforms, strict=True)),
                "identifiability_rtol": float(identifiability_rtol), "known_noise": known_noise,
                "ipopt_return_status": status_text, "n_variables": int(nw), "n_constraints": int(g.numel())}
    timings = {"model_s": t_model - t_start, "build_s": t_built - t_model, "run_s": t_solved - t_built,
               "analysis_s": t_end - t_solved, "translate_s": model.timings["total_s"],
               "ipopt_wall_s": float(sum(v for k, v in stats.items() if k.startswith("t_wall_nlp")))}
    res = package(problem, raw, fixed_v, exps, settings, timings)
    return dataclasses.replace(res, reason=status_text, status=code)
