"""``fit_ipopt``: the estimation problem of :func:`identification.fit`, solved by CasADi + IPOPT.

Contract
--------
``fit_ipopt(system, data, *, guess, fixed, positive="auto", bounds=None, transforms=None, solver=jaxlag.RK4(),
shooting=MultipleShooting(), estimate_initial_state=None, method=Ipopt(options, max_iter=500, tol=1e-10,
nlpsol_options, jit=False, cache=True), model=None)`` (also reached as ``identification.fit(..., method=Ipopt())``;
the flat ``substeps``, ``segments``, ``ipopt_options``, ``max_iter``, ``tol``, ``nlpsol_options``, ``cache``, ``jit``
remain) returns an :class:`~identification.FitResult`, like ``fit``:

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
  (through :func:`identification.problem.prepare`); positive parameters are estimated on a log scale as in
  ``fit``; a parameter with ``bounds=`` is an IPOPT variable in physical units with those bounds
  (IPOPT handles bounds natively; the logistic transform of ``fit`` is only used to report it);
  fixed parameters enter the NLP as parameters (constants of the solve); the initial state of an
  experiment is estimated when the data do not give it (or ``estimate_initial_state=True``),
  otherwise node 0 is fixed to it;
* uncertainty: :func:`identification.uncertainty.analyse` on the residual and Jacobian (both by CasADi)
  of the *single-shooting* residual at the IPOPT solution, in ``fit``'s decision variables;
* ``converged`` is IPOPT's ``return_status`` in ``('Solve_Succeeded', 'Solved_To_Acceptable_Level')``,
  ``reason`` is that status text, ``iterations`` IPOPT's iteration count, ``history`` IPOPT's
  per-iteration objective (``cost``) and primal/dual infeasibilities; ``status`` follows
  :class:`identification.status.RESULTS` (1 converged, 5 iteration or time limit, 7 other failure).

``ipopt_options`` are IPOPT options (``{"tol": 1e-12, "print_level": 5, "linear_solver": "mumps"}``;
prefixed with ``ipopt.`` for CasADi); ``nlpsol_options`` are CasADi ``nlpsol`` options.

Built once, solved many times
-----------------------------
The NLP is built once per *problem structure* and cached (``cache=True``, least recently used of 16):
the system (by content), the free/fixed names, transforms and bounds, per experiment the number of
samples, the observed coordinates, whether the initial state is known and the shooting segments, the
substeps and input kind, and the options. Everything that changes from one data set to the next
enters as CasADi NLP *parameters* (``nlpsol(..., {"x": w, "p": data, ...})``): the observations, the
channel weights, the sample times, the stage inputs, a known initial state and the values of the
fixed parameters. A second fit of new data with the same structure only fills the parameter vector
and calls the built solver, so its results are the same as a fresh build's (to rounding). The
translated :class:`~jaxlag.casadi.CasadiModel` is cached per system as well. :func:`clear_cache`
forgets both, :func:`cache_info` counts them.

``jit=True`` adds :data:`JIT_OPTIONS` to the ``nlpsol`` options: CasADi generates C for the NLP's
functions and compiles it with the system C compiler (``-O1``). That costs seconds once per
structure (about 9 s for the 10 s cart-pendulum record on 2 cores) and makes each solve about 5x
faster (function evaluations, mostly the Lagrangian Hessian, dominate IPOPT's time); the generated
code evaluates the same expressions, so the results are the same. The build files (generated C, object,
shared library) go to :func:`jaxlag.casadi.jit_directory`, a temporary directory removed at exit, not to
the working directory (:func:`jaxlag.casadi.build_jit`).

``timings``: ``model_s`` (translation to CasADi in this call; ~0 when cached), ``build_s`` (building
the NLP in this call; ~0 when cached), ``compile_s`` (their sum: the one-time work of this call),
``prepare_s`` (this call's parameter vector, start point and bounds), ``run_s`` (the IPOPT solve),
``analysis_s`` (single-shooting residual, Jacobian and uncertainty), ``translate_s`` and
``nlp_build_s`` (what the cached model and solver took when they were built), ``model_cached``,
``solver_cached``, and ``ipopt_wall_s`` (time in the NLP's function evaluations, from CasADi's stats;
per function in ``settings["ipopt_evaluations"]``; the rest of ``run_s`` is IPOPT itself).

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
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from functools import partial
from typing import Any

import casadi as ca
import jax
import jax.numpy as jnp
import numpy as np

import jaxlag
from jaxlag.casadi import CasadiModel, build_jit
from jaxlag.integrators import stage_times
from jaxlag.signals import as_input_fn

from .methods import Ipopt, MultipleShooting, SingleShooting, as_shooting
from .problem import as_experiments, initial_state_guesses, known_noise, prepare
from .result import FitResult, SolveOutput, package
from .transforms import Bounded, Log
from .uncertainty import analyse

__all__ = ["fit_ipopt", "CONVERGED_STATUSES", "build_interval_map", "clear_cache", "cache_info", "JIT_OPTIONS"]

CONVERGED_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
JIT_OPTIONS = {
    "jit": True,
    "compiler": "shell",
    "jit_options": {"flags": ["-O1"], "verbose": False},
    "jit_temp_suffix": True,
}
"""``nlpsol`` options of ``fit_ipopt(..., jit=True)``: the NLP functions compiled to C by the system compiler."""
_LIMIT_STATUSES = ("Maximum_Iterations_Exceeded", "Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded")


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
        u0, um, u1 = (U[base + j * m : base + (j + 1) * m] for j in range(3))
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
    return jax.vmap(u_fn)(t_st.ravel(), t_ref.ravel())  # (N-1)*substeps*3 rows of (m,)


def _stage_inputs(a, n_inputs: int, substeps: int, kind: str) -> np.ndarray:
    """Stage inputs ``(N-1, substeps*3*m)`` exactly as :func:`jaxlag.simulate.simulate_core` computes them
    (one jitted program: eager evaluation would compile every small operation separately)."""
    N = a["t"].shape[0]
    if n_inputs == 0:
        return np.zeros((N - 1, 0))
    U = _stage_inputs_jit(
        jnp.asarray(a["t"], dtype=jnp.float64), jnp.asarray(a["u"], dtype=jnp.float64), n_inputs, substeps, kind
    )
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
    for i, (k, tr) in enumerate(zip(spec.free, spec.transforms, strict=True)):
        v = theta[i]
        if isinstance(tr, Log):
            out[k] = ca.exp(v)
        elif isinstance(tr, Bounded) and how == "spec":
            out[k] = tr.lo + (tr.hi - tr.lo) / (1 + ca.exp(-v))
        else:
            out[k] = v
    return out


def _ipopt_options(ipopt_options, nlpsol_options, max_iter, tol):
    opts: dict[str, Any] = {
        "print_time": False,
        "show_eval_warnings": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.max_iter": int(max_iter),
        "ipopt.tol": float(tol),
    }
    for k, v in (ipopt_options or {}).items():
        opts[k if k.startswith("ipopt.") else f"ipopt.{k}"] = v
    opts.update(nlpsol_options or {})
    return opts


@dataclasses.dataclass
class _Built:
    """The NLP of one problem structure, built once: data and fixed values are NLP parameters."""

    solver: ca.Function  # nlpsol(x=w, p=data) with IPOPT
    rj: ca.Function  # (z, data) -> (r, dr/dz, X_1, ..., X_E): single-shooting residual at the solution
    n_w: int
    n_g: int
    n_p: int
    build_s: float
    solves: int = 0


_BUILT: OrderedDict = OrderedDict()  # structure key -> _Built (least recently used last out)
_MODELS: OrderedDict = OrderedDict()  # system -> CasadiModel
_CACHE_SIZE = 16


def clear_cache() -> None:
    """Forget every cached CasADi model and built IPOPT solver (they are rebuilt on the next call)."""
    _BUILT.clear()
    _MODELS.clear()


def cache_info() -> dict[str, int]:
    """Number of cached CasADi models and built IPOPT solvers."""
    return {"models": len(_MODELS), "solvers": len(_BUILT)}


def _lru_put(cache: OrderedDict, key, value) -> None:
    cache[key] = value
    cache.move_to_end(key)
    while len(cache) > _CACHE_SIZE:
        cache.popitem(last=False)


def _model_for(system) -> tuple[CasadiModel, bool]:
    """The cached :class:`CasadiModel` of ``system`` (equal systems share one), and whether it was cached."""
    m = _MODELS.get(system)
    if m is not None:
        _MODELS.move_to_end(system)
        return m, True
    m = CasadiModel(system)
    _lru_put(_MODELS, system, m)
    return m, False


def _data_layout(problem, model: CasadiModel, n_inputs: int, substeps: int):
    """Offsets of each experiment's data in the NLP parameter vector: ``(per-experiment dicts, fixed slice, n_p)``.

    Per experiment: ``Y`` (n_obs x N, column-major), ``W`` (n_obs), ``U`` (3 m substeps x N-1, the stage
    inputs), ``T`` (N, the sample times), ``X0`` (2n, the known initial state or zeros); then the fixed
    parameter values in ``model.params_names`` order.
    """
    ns = 2 * model.n
    nU = 3 * n_inputs * substeps
    out, off = [], 0
    for lay in problem.experiments:
        N, no = lay.n_samples, len(lay.obs_index)
        d = {}
        for key, size in (("Y", no * N), ("W", no), ("U", nU * (N - 1)), ("T", N), ("X0", ns)):
            d[key] = (off, off + size)
            off += size
        out.append(d)
    fixed_names = [k for k in model.params_names if k not in problem.spec.free]
    return out, (off, off + len(fixed_names)), fixed_names, off + len(fixed_names)


def _build(model: CasadiModel, problem, n_segs: Sequence[int], opts: Mapping[str, Any]) -> _Built:
    """Build the multiple-shooting NLP and the single-shooting residual/Jacobian of one problem structure."""
    t0 = time.perf_counter()
    spec = problem.spec
    substeps, m = problem.solver.substeps, model.n_inputs
    ns = 2 * model.n
    nU = 3 * m * substeps
    F = build_interval_map(model, substeps)
    maps: dict[int, ca.Function] = {}

    def fmap(count):
        if count not in maps:
            maps[count] = F.map(count)
        return maps[count]

    layout, (f0, f1), fixed_names, n_p = _data_layout(problem, model, m, substeps)
    pv = ca.MX.sym("data", n_p)
    PF = pv[f0:f1]
    fixed_sym = {k: PF[i] for i, k in enumerate(fixed_names)}

    def data(i):
        d, lay = layout[i], problem.experiments[i]
        N, no = lay.n_samples, len(lay.obs_index)
        sl = {k: pv[a:b] for k, (a, b) in d.items()}
        return (
            ca.reshape(sl["Y"], no, N),
            sl["W"],
            ca.reshape(sl["U"], nU, N - 1),
            ca.reshape(sl["T"], 1, N),
            sl["X0"],
        )

    def param_vector(free_vals):
        return ca.vertcat(*[free_vals[k] if k in free_vals else fixed_sym[k] for k in model.params_names])

    # ------------------------------------------------------------------ multiple shooting NLP
    nf = spec.n_free
    nw = nf + sum((S + 1) * ns for S in n_segs)
    w = ca.MX.sym("w", nw)
    P = param_vector(_transform_sx(spec, w[:nf], "ipopt"))
    obj_terms, g_terms = [], []
    off_w = nf
    for i, (lay, S) in enumerate(zip(problem.experiments, n_segs, strict=True)):
        Y, W, U, T, _ = data(i)
        obs = list(lay.obs_index)
        b = _segment_bounds(lay.n_samples, S)
        Xn = ca.reshape(w[off_w : off_w + (S + 1) * ns], ns, S + 1)
        off_w += (S + 1) * ns

        def weighted(states, cols, Y=Y, W=W, obs=obs):
            diff = Y[:, [int(c) for c in cols]] - states[obs, :]
            return ca.mtimes(ca.diag(W), diff)

        obj_terms.append(ca.sumsqr(weighted(Xn, b)))
        lengths = np.diff(b)
        cur = Xn[:, :S]
        for j in range(int(lengths.max())):
            A = int(np.sum(lengths > j))  # active segments: a prefix
            k = [int(v) for v in b[:A] + j]
            k1 = [v + 1 for v in k]
            nxt = fmap(A)(cur[:, :A], ca.repmat(P, 1, A), U[:, k], T[:, k], T[:, k1])
            interior = [s for s in range(A) if j + 1 < lengths[s]]
            ends = [s for s in range(A) if j + 1 == lengths[s]]
            if interior:
                obj_terms.append(ca.sumsqr(weighted(nxt[:, interior], [k1[s] for s in interior])))
            if ends:
                g_terms.append(ca.vec(nxt[:, ends] - Xn[:, [s + 1 for s in ends]]))
            cur = nxt
    obj = 0.5 * ca.sum1(ca.vertcat(*obj_terms))
    g = ca.vertcat(*g_terms) if g_terms else ca.MX(0, 1)
    # a jit build writes its C and objects into jaxlag.casadi.jit_directory(), not the working directory
    solver = build_jit(lambda o: ca.nlpsol("fit_ipopt", "ipopt", {"x": w, "p": pv, "f": obj, "g": g}, o), opts)

    # ------------------------------------------------------------------ single-shooting residual and Jacobian
    zs = ca.MX.sym("z", problem.n_z)
    Ps = param_vector(_transform_sx(spec, zs[:nf], "spec"))
    r_parts, state_parts = [], []
    off = nf
    for i, lay in enumerate(problem.experiments):
        Y, W, U, T, X0 = data(i)
        if lay.x0_known:
            x0 = X0
        else:
            x0 = zs[off : off + ns]
            off += ns
        K = lay.n_samples - 1
        X = F.mapaccum(K)(x0, ca.repmat(Ps, 1, K), U, T[:, :K], T[:, 1:])
        Xall = ca.horzcat(x0, X)
        R = ca.mtimes(ca.diag(W), Y - Xall[list(lay.obs_index), :])
        r_parts.append(ca.vec(R))  # sample-major, as make_residual
        state_parts.append(Xall)
    r_sym = ca.vertcat(*r_parts)
    rj = ca.Function("rj", [zs, pv], [r_sym, ca.jacobian(r_sym, zs)] + state_parts)
    return _Built(solver, rj, int(nw), int(g.numel()), int(n_p), time.perf_counter() - t0)


def fit_ipopt(
    system,
    data,
    *,
    guess: Mapping[str, float] | None = None,
    fixed: Mapping[str, float] | None = None,
    positive="auto",
    bounds=None,
    transforms=None,
    solver: jaxlag.solvers.Solver | str = "rk4",
    substeps: int | None = None,
    shooting: SingleShooting | MultipleShooting | str = "multiple",
    segments: int | None = None,
    estimate_initial_state: bool | None = None,
    method: Ipopt | None = None,
    ipopt_options: Mapping[str, Any] | None = None,
    max_iter: int | None = None,
    tol: float | None = None,
    nlpsol_options: Mapping[str, Any] | None = None,
    identifiability_rtol: float = 1e-7,
    model: CasadiModel | None = None,
    cache: bool | None = None,
    jit: bool | None = None,
) -> FitResult:
    """Fit the free parameters of ``system`` to ``data`` with CasADi + IPOPT; see the module docstring.

    Args:
        system, data, guess, fixed, positive, bounds, transforms, estimate_initial_state, identifiability_rtol:
            as for :func:`identification.fit`.
        solver, substeps: :class:`jaxlag.RK4` (or ``"rk4"`` with ``substeps``); the only integrator here.
        shooting, segments: :class:`~identification.MultipleShooting` ``(segments)`` (default; ``segments=None``:
            one node per sample interval) or :class:`~identification.SingleShooting`; continuity is an exact
            constraint, so ``continuity_weight`` and ``polish`` do not apply.
        method: an :class:`~identification.Ipopt` object with the IPOPT options; or, without it, the flat
            ``ipopt_options``, ``max_iter``, ``tol``, ``nlpsol_options``, ``cache`` and ``jit``.
        model: a prebuilt :class:`~jaxlag.casadi.CasadiModel` of ``system``.

    Returns:
        A :class:`~identification.FitResult` (``reason`` is IPOPT's return status).

    Raises:
        ValueError: a solver other than RK4, an option that does not apply (or flat options beside
            ``method=``), a segment count that does not fit, or ``model=`` for another system.

    Example:
        >>> import identification as idf, jaxlag
        >>> from identification.ipopt import fit_ipopt
        >>> pend = jaxlag.models.damped_pendulum()
        >>> data = idf.synthetic_experiment(pend, pend.defaults, duration=2.0, rate=50.0, noise=1e-3, seed=0)
        >>> res = fit_ipopt(pend, data, guess={"b": 0.15, "l": 1.2}, fixed={"m": 1.0, "g": 9.81},
        ...                 method=idf.Ipopt(max_iter=100))
        >>> res.converged, res.reason, sorted(res.params)
        (True, 'Solve_Succeeded', ['b', 'l'])
    """
    t_start = time.perf_counter()
    flat = {
        "ipopt_options": ipopt_options,
        "max_iter": max_iter,
        "tol": tol,
        "nlpsol_options": nlpsol_options,
        "cache": cache,
        "jit": jit,
    }
    given = sorted(k for k, v in flat.items() if v is not None)
    if method is None:
        method = Ipopt(
            options=ipopt_options,
            max_iter=500 if max_iter is None else max_iter,
            tol=1e-10 if tol is None else tol,
            nlpsol_options=nlpsol_options,
            jit=bool(jit),
            cache=True if cache is None else cache,
        )
    elif given:
        raise ValueError(f"{given} given beside method={method!r}; give them to the Ipopt object instead")
    solver = jaxlag.as_solver(solver, substeps=substeps)
    if not isinstance(solver, jaxlag.RK4):
        raise ValueError(
            f"fit_ipopt integrates with the JAX path's fixed-step RK4 only; got solver={solver!r} "
            "(use identification.fit for Dopri5 or ImplicitMidpoint)"
        )
    substeps = solver.substeps
    shooting = as_shooting(shooting, default="multiple", segments=segments)
    if isinstance(shooting, MultipleShooting) and (
        shooting.continuity_weight != MultipleShooting().continuity_weight or not shooting.polish
    ):
        raise ValueError(
            "continuity_weight and polish do not apply to IPOPT, whose continuity is an exact "
            "constraint; use MultipleShooting(segments=...) only"
        )
    exps = as_experiments(data)
    problem, guess_v, fixed_v, _, z0 = prepare(
        system,
        exps,
        guess=guess,
        fixed=fixed,
        positive=positive,
        bounds=bounds,
        transforms=transforms,
        solver=solver,
        estimate_initial_state=estimate_initial_state,
    )
    spec = problem.spec
    z0 = np.asarray(z0)
    n, ns = system.n, 2 * system.n
    model_cached = True
    if model is None:
        if method.cache:
            model, model_cached = _model_for(system)
        else:
            model, model_cached = CasadiModel(system), False
    elif tuple(model.params_names) != tuple(system.parameter_names) or model.system is not system:
        raise ValueError("model= must be CasadiModel(system) for this system with its parameter order")
    t_model = time.perf_counter()

    n_segs = []
    for i, e in enumerate(exps):
        K = e.n_samples - 1
        if isinstance(shooting, SingleShooting):
            S = 1
        elif shooting.segments is None:
            S = K
        else:
            S = shooting.segments
            if not 1 <= S <= K:
                raise ValueError(
                    f"segments={S} does not fit experiment {i} with {e.n_samples} samples; "
                    f"use 1..{K} (None: one shooting node per sample interval)"
                )
        n_segs.append(S)
    opts = _ipopt_options(
        method.ipopt_options,
        dict(JIT_OPTIONS if method.jit else {}, **method.nlpsol_options),
        method.max_iter,
        method.tol,
    )
    key = (model, problem, tuple(n_segs), repr(sorted(opts.items())))
    built = _BUILT.get(key) if method.cache else None
    solver_cached = built is not None
    if built is None:
        built = _build(model, problem, n_segs, opts)
        if method.cache:
            _lru_put(_BUILT, key, built)
    else:
        _BUILT.move_to_end(key)
    t_built = time.perf_counter()

    # ------------------------------------------------------------------ this call's data, start and bounds
    nf = spec.n_free
    theta0, lb_theta, ub_theta = [], [], []
    for k, tr in zip(spec.free, spec.transforms, strict=True):
        v = guess_v[k]
        if isinstance(tr, Log):
            theta0.append(np.log(v))
            lb_theta.append(-np.inf)
            ub_theta.append(np.inf)
        else:
            theta0.append(v)
            lb_theta.append(tr.lo if isinstance(tr, Bounded) else -np.inf)
            ub_theta.append(tr.hi if isinstance(tr, Bounded) else np.inf)
    arrays = [e.arrays(system) for e in exps]
    layout, (f0, f1), fixed_names, n_p = _data_layout(problem, model, system.n_inputs, substeps)
    p = np.zeros(n_p)
    p[f0:f1] = [float(fixed_v[k]) for k in fixed_names]
    w0 = [np.asarray(theta0, dtype=float)]
    lbw = [np.asarray(lb_theta, dtype=float)]
    ubw = [np.asarray(ub_theta, dtype=float)]
    off_z = nf
    for a, lay, S, d in zip(arrays, problem.experiments, n_segs, layout, strict=True):
        N = lay.n_samples
        Ustage = _stage_inputs(a, system.n_inputs, substeps, problem.input_kind)  # (N-1, 3 m substeps)
        x0_known = np.asarray(a["x0"], dtype=float) if lay.x0_known else np.zeros(ns)
        for name, val in (
            ("Y", np.asarray(a["y"], dtype=float)),  # (N, n_obs): column-major (n_obs, N)
            ("W", np.asarray(a["w"], dtype=float)),
            ("U", Ustage),
            ("T", np.asarray(a["t"], dtype=float)),
            ("X0", x0_known),
        ):
            lo_, hi_ = d[name]
            p[lo_:hi_] = np.ravel(val)
        b = _segment_bounds(N, S)
        # node guesses: the fit's x0 guess (or the known x0) at node 0, local data fits elsewhere
        if lay.x0_known:
            x0_guess = x0_known
        else:
            x0_guess = z0[off_z : off_z + ns]
            off_z += ns
        w0.append(np.concatenate([x0_guess, initial_state_guesses(a, n, b[1:]).ravel()]))
        lo = np.full((S + 1) * ns, -np.inf)
        hi = np.full((S + 1) * ns, np.inf)
        if lay.x0_known:
            lo[:ns] = hi[:ns] = x0_guess
        lbw.append(lo)
        ubw.append(hi)
    t_prepared = time.perf_counter()
    sol = built.solver(x0=np.concatenate(w0), p=p, lbx=np.concatenate(lbw), ubx=np.concatenate(ubw), lbg=0.0, ubg=0.0)
    t_solved = time.perf_counter()
    built.solves += 1
    stats = built.solver.stats()
    status_text = str(stats["return_status"])
    converged = status_text in CONVERGED_STATUSES
    code = 1 if converged else (5 if status_text in _LIMIT_STATUSES else 7)
    w_opt = np.asarray(sol["x"]).ravel()

    # ------------------------------------------------------------------ fit's z at the solution
    th = w_opt[:nf]
    z_par = []
    for i, tr in enumerate(spec.transforms):
        if isinstance(tr, Bounded):
            lo_b, hi_b = tr.lo, tr.hi
            s = np.clip((th[i] - lo_b) / (hi_b - lo_b), 1e-15, 1 - 1e-15)
            z_par.append(np.log(s / (1 - s)))
        else:
            z_par.append(th[i])
    z_parts = [np.asarray(z_par, dtype=float)]
    off_w = nf
    for lay, S in zip(problem.experiments, n_segs, strict=True):
        if not lay.x0_known:
            z_parts.append(w_opt[off_w : off_w + ns])
        off_w += (S + 1) * ns
    z = np.concatenate(z_parts)

    # ------------------------------------------------------------------ single-shooting residual and Jacobian
    outs = built.rj(z, p)
    r = np.asarray(outs[0]).ravel()
    J = np.asarray(ca.densify(outs[1]))
    cost = 0.5 * float(r @ r)
    n_data = problem.n_data
    noise_known = known_noise(exps)
    an = _analyse_jit(
        spec,
        jnp.asarray(z),
        jnp.asarray(r),
        jnp.asarray(J),
        jnp.asarray(cost),
        n_data,
        noise_known,
        float(identifiability_rtol),
    )
    sims, x0s = [], []
    for lay, Xall in zip(problem.experiments, outs[2:], strict=True):
        Xall = np.asarray(Xall)
        sims.append(Xall[list(lay.obs_index), :].T)
        x0s.append(Xall[:, 0])
    it = int(stats["iter_count"])
    hist = stats.get("iterations", {})
    history = {}
    for key_, name in (("obj", "cost"), ("inf_pr", "inf_pr"), ("inf_du", "inf_du"), ("mu", "mu")):
        if key_ in hist:
            history[name] = np.asarray(hist[key_], dtype=float)
    t_end = time.perf_counter()
    out = SolveOutput(
        z=z,
        cost=cost,
        iterations=it,
        reason=code,
        converged=converged,
        history=history,
        sims=tuple(sims),
        x0s=tuple(x0s),
    )
    ipopt_opts = {k[6:]: v for k, v in opts.items() if k.startswith("ipopt.")}
    settings = {
        "method": "ipopt",
        "solver": "rk4",
        "solver_options": solver.options,
        "substeps": substeps,
        "shooting": shooting.name,
        "segments": n_segs,
        "polish": None,
        "max_iter": method.max_iter,
        "options": ipopt_opts,
        "estimate_initial_state": [not e.x0_known for e in problem.experiments],
        "transforms": spec.transform_names,
        "identifiability_rtol": float(identifiability_rtol),
        "known_noise": noise_known,
        "ipopt_return_status": status_text,
        "n_variables": built.n_w,
        "n_constraints": built.n_g,
        "ipopt_evaluations": {
            k[7:]: {"calls": int(stats.get("n_call_" + k[7:], 0)), "wall_s": float(v)}
            for k, v in stats.items()
            if k.startswith("t_wall_nlp")
        },
    }
    timings = {
        "model_s": t_model - t_start,
        "build_s": t_built - t_model,
        "compile_s": t_built - t_start,
        "prepare_s": t_prepared - t_built,
        "run_s": t_solved - t_prepared,
        "analysis_s": t_end - t_solved,
        "translate_s": model.timings["total_s"],
        "nlp_build_s": built.build_s,
        "model_cached": model_cached,
        "solver_cached": solver_cached,
        "ipopt_wall_s": float(sum(v for k, v in stats.items() if k.startswith("t_wall_nlp"))),
    }
    res = package(problem, out, an, fixed_v, exps, settings, timings)
    return dataclasses.replace(res, reason=status_text, status=code)
