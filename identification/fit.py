"""``fit``: estimate physical parameters from one or several experiments, in one compiled loop.

Contract
--------
``fit(system, data, *, guess=None, fixed=None, method=LevenbergMarquardt(), shooting=SingleShooting(),
solver=jaxlag.RK4(), ...) -> FitResult``

* ``data`` — an :class:`~identification.Experiment`, or a list of them sharing one parameter set
  (each with its own initial state);
* ``guess`` — starting values of the free parameters (default: the model's defaults for every
  parameter not in ``fixed``); ``fixed`` — values held fixed;
* ``method`` — a method object that owns its options (:mod:`identification.methods`):
  :class:`~identification.LevenbergMarquardt` (the default: measured fastest and most robust, see
  ``benchmarks/fit.py``), :class:`~identification.GradientDescent`, :class:`~identification.Adam`, or
  :class:`~identification.Ipopt` (the CasADi + IPOPT reference estimator,
  :func:`identification.ipopt.fit_ipopt`); the aliases ``"lm"``, ``"gd"``, ``"adam"``, ``"ipopt"`` with
  ``options={...}`` and ``max_iter=`` still work;
* ``shooting`` — :class:`~identification.SingleShooting` or :class:`~identification.MultipleShooting`
  ``(segments, continuity_weight, polish)``, which cuts each record into segments with their own initial
  states (aliases ``"single"``/``"multiple"`` with the flat ``segments=``, ``continuity_weight=``,
  ``polish=``). ``continuity_weight`` (default 10) weights the continuity residuals ``x_end(segment s) -
  x0(segment s+1)`` against the data residuals (velocities scaled by the segment duration). With
  ``polish=True`` (the default) the multiple-shooting optimum is only the start of a single-shooting fit,
  and the result is that single-shooting estimate: ``settings["estimate_from"] == "single-shooting
  polish"``, its ``initial_states`` are those of the single simulation, and the multiple-shooting stage is
  in ``history["multiple_shooting_*"]``. With ``polish=False`` the result is the multiple-shooting
  estimate itself (``settings["estimate_from"] == "multiple shooting"``): ``cost`` is its objective (data
  plus weighted continuity), ``predicted`` is every segment's own simulation (each sample from its
  segment, so the boundaries show the continuity defect), and ``initial_states[i]`` holds, besides segment
  0's ``q0``/``qd0``, every segment's start ``"segments"`` ``(S, 2n)``, their sample indices
  ``"segment_start_index"`` and the defects ``"continuity_defect"`` ``(S-1, 2n)``;
* ``solver`` — a :class:`jaxlag.RK4`, :class:`jaxlag.Dopri5` or :class:`jaxlag.ImplicitMidpoint`
  object, or its alias with ``substeps=``;
* ``transforms={name: Log() | Bounded(lo, hi) | Identity()}`` (:mod:`identification.transforms`); the
  shorthands ``positive=`` (default: the model's ``metadata["positive"]``, else every parameter whose
  default is positive or absent, on a log scale) and ``bounds={name: (lo, hi)}`` remain;
* the unknown initial state is estimated as a nuisance (the default when the data do not give it), from
  a guess by local polynomial fits whose window adapts to the noise
  (:func:`identification.problem.initial_state_guesses`); an estimate far outside the range the data show
  is reported in the message, with the advice to give ``q0``/``qd0`` or use multiple shooting;
* the identifiability verdict (``identifiability[name]``, ``identifiable``) combines the singular values
  with the 95 % intervals: a parameter whose interval spans more than ``max_interval_ratio`` (default 10)
  is practically non-identifiable, and one at a bound of its transform is reported ``at_bound`` with a
  one-sided interval (:mod:`identification.result`);
* ``sensitivity`` — how the RK4 trajectory is differentiated: ``"variational"`` (default; the discrete
  variational equation of :mod:`jaxlag.sensitivity`, measured 3–4× faster per Jacobian for one
  experiment) or ``"autodiff"`` (``jacfwd`` through the ``lax.scan``). Same derivatives to round-off.

An option that does not apply to the chosen method, shooting scheme or solver raises ``ValueError``.

The whole optimisation is one jit-compiled program per problem structure and data shapes
(:mod:`identification._program`): a second fit with new data of the same shapes does not recompile.
The uncertainty analysis of its optimum runs in NumPy on the host
(:func:`identification.result.host_analysis`). ``timings``: ``compile_s`` (trace, lower and XLA compile
of the first call of a structure; ~0 afterwards) and ``run_s`` (everything else the call spends: preparation
with the initial-state guess, the program, the analysis and the packaging), with its parts ``prepare_s``,
``program_s`` and ``analysis_s`` (analysis and packaging). The
result carries estimates, standard errors, 95 % confidence intervals, the correlation matrix,
identifiability (see :mod:`identification.uncertainty`), per-channel fit quality, the history, and a
status with an actionable message (:class:`identification.status.RESULTS`).

Example
-------
>>> import identification as idf, jaxlag
>>> cart = jaxlag.models.cart_pendulum()
>>> data = idf.synthetic_experiment(cart, cart.defaults, duration=5.0, noise=1e-3, seed=0)
>>> res = idf.fit(cart, data, guess={"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21},
...               fixed={"l": 0.8, "g": 9.81}, method=idf.LevenbergMarquardt())
>>> res.converged, res.identifiable
(True, True)
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp

import jaxlag

from ._program import compiled_fit, run_compiled
from .methods import Ipopt, Method, MultipleShooting, SingleShooting, as_method, as_shooting
from .problem import as_experiments, known_noise, prepare
from .result import FitResult, host_analysis, package

__all__ = ["fit"]


def fit(
    system,
    data,
    *,
    guess: Mapping[str, float] | None = None,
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
    progress: bool = False,
    fast_math: bool = False,
    sensitivity: str = "variational",
    segments: int | None = None,
    polish: bool | None = None,
    continuity_weight: float | None = None,
    substeps: int | None = None,
    max_iter: int | None = None,
    options: Mapping[str, Any] | None = None,
) -> FitResult:
    """Fit the free parameters of ``system`` to ``data``.

    Args:
        system: the :class:`~jaxlag.LagrangianSystem`.
        data: an :class:`~identification.Experiment` or a list of them sharing the parameters.
        guess: starting values of the free parameters (default: the model's defaults of every parameter
            not in ``fixed``).
        fixed: values of the parameters held fixed.
        method: a method object (:class:`~identification.LevenbergMarquardt`, ``GradientDescent``,
            ``Adam``, ``Ipopt``) or its alias ``"lm"``, ``"gd"``, ``"adam"``, ``"ipopt"``.
        shooting: :class:`~identification.SingleShooting` / :class:`~identification.MultipleShooting`, or
            ``"single"`` / ``"multiple"`` (default: single; multiple for IPOPT).
        solver: a :class:`jaxlag.RK4` / ``Dopri5`` / ``ImplicitMidpoint`` object or its alias (IPOPT:
            RK4 only).
        transforms: ``{name: Transform}`` (:mod:`identification.transforms`).
        positive: names fitted on a log scale (``"auto"``: the model's ``metadata["positive"]``, else every
            parameter whose default is positive or absent; see :func:`identification.parameters.make_spec`).
        bounds: ``{name: (lo, hi)}``, fitted with a logistic transform.
        estimate_initial_state: ``None``: estimate the initial state where the data do not give it.
        identifiability_rtol: relative singular value below which a direction counts as undetermined.
        max_interval_ratio: a parameter whose 95 % interval ``[lo, hi]`` spans more than this factor
            (``max(|lo|, |hi|) / min(|lo|, |hi|)``, infinite when it contains 0) is practically
            non-identifiable.
        progress: print the iteration and cost from inside the compiled loop (a host callback) once the
            fit has run for over a second; for long fits. Such a program is not stored in JAX's persistent
            compilation cache.
        fast_math: fast float64 sin/cos in the simulation (:mod:`jaxlag.fastmath`).
        sensitivity: ``"variational"`` or ``"autodiff"`` (see the module docstring).
        segments, polish, continuity_weight: with ``shooting="multiple"``, the options of
            :class:`~identification.MultipleShooting`: ``segments`` shooting segments per record (default:
            one per 200 samples, at least 2), ``continuity_weight`` the weight of the continuity residuals
            (default 10), and ``polish`` (default ``True``) refines the multiple-shooting estimate by single
            shooting, so the returned estimate is the single-shooting optimum (``False``: the
            multiple-shooting estimate itself).
        substeps: with a string ``solver``, its steps per sample interval.
        max_iter, options: with a string ``method``, its iteration limit (evaluations; default: the method
            object's ``max_iter``) and its options by name, e.g. ``options={"ftol": 1e-10}`` for
            ``"lm"`` (the fields of :class:`~identification.LevenbergMarquardt`,
            :class:`~identification.GradientDescent`, :class:`~identification.Adam`; for ``"ipopt"``:
            IPOPT options). With a method object, give them to the object instead.

    Returns:
        A :class:`~identification.FitResult`: estimates, standard errors, intervals, status, history,
        identifiability and fit quality (its docstring explains every field).

    Raises:
        ValueError: an unknown name, a bad or inapplicable option, or data that do not fit the system.
        TypeError: ``data`` is not an experiment or a list of them.

    Example:
        >>> import identification as idf, jaxlag
        >>> cart = jaxlag.models.cart_pendulum()
        >>> data = idf.synthetic_experiment(cart, cart.defaults, duration=2.0, rate=50.0, noise=1e-3, seed=0)
        >>> res = idf.fit(cart, data, guess={"m1": 1.4, "k": 28.0}, fixed={"m2": 0.5, "b": 0.3, "l": 0.8, "g": 9.81},
        ...               method=idf.LevenbergMarquardt(max_iter=50))
        >>> res.converged, sorted(res.params)
        (True, ['k', 'm1'])
        >>> bool(abs(res.params["k"] - 20.0) < 4 * res.stderr["k"])
        True
    """
    method = as_method(method, options, max_iter)
    shooting = as_shooting(
        shooting,
        default="multiple" if isinstance(method, Ipopt) else "single",
        segments=segments,
        polish=polish,
        continuity_weight=continuity_weight,
    )
    solver = jaxlag.as_solver(solver, substeps=substeps)
    if isinstance(method, Ipopt):
        from .ipopt import fit_ipopt  # lazy: CasADi is imported only when asked for

        return fit_ipopt(
            system,
            data,
            guess=guess,
            fixed=fixed,
            positive=positive,
            bounds=bounds,
            transforms=transforms,
            solver=solver,
            shooting=shooting,
            estimate_initial_state=estimate_initial_state,
            method=method,
            identifiability_rtol=identifiability_rtol,
        )
    t_call = time.perf_counter()
    exps = as_experiments(data)
    problem, guess_v, fixed_v, arrays, z0 = prepare(
        system,
        exps,
        guess=guess,
        fixed=fixed,
        positive=positive,
        bounds=bounds,
        transforms=transforms,
        shooting=shooting,
        solver=solver,
        estimate_initial_state=estimate_initial_state,
        fast_math=fast_math,
        sensitivity=sensitivity,
        host=True,  # NumPy arrays: the compiled call transfers them itself (cheaper than jnp.asarray each)
        plausibility=True,
    )
    noise_known = known_noise(exps)
    polish_ = isinstance(shooting, MultipleShooting) and shooting.polish
    prog = compiled_fit(problem, method, polish_, bool(progress), False)
    fixed_j = {k: jnp.asarray(v) for k, v in fixed_v.items()}
    prepare_s = time.perf_counter() - t_call
    out, timings = run_compiled(prog, z0, arrays, fixed_j)
    t0 = time.perf_counter()
    out = jax.device_get(out)  # every output in one transfer
    # without the polish the estimate is the multiple-shooting one, with every segment's start unknown
    n_z = problem.n_z if (problem.multiple and not polish_) else None
    ss = problem.single_shooting()
    an = host_analysis(ss, out, noise_known, float(identifiability_rtol), n_z)
    settings = {
        "method": method.name,
        "solver": solver.name,
        "solver_options": solver.options,
        "substeps": getattr(solver, "substeps", None),
        "shooting": shooting.name,
        "segments": [e.n_segments for e in problem.experiments],
        "polish": polish_ if isinstance(shooting, MultipleShooting) else None,
        "continuity_weight": shooting.continuity_weight if isinstance(shooting, MultipleShooting) else None,
        "estimate_from": shooting.estimate_from,
        "max_iter": method.max_iter,
        "options": method.options(),
        "estimate_initial_state": [not e.x0_known for e in problem.experiments],
        "transforms": problem.spec.transform_names,
        "identifiability_rtol": float(identifiability_rtol),
        "max_interval_ratio": max_interval_ratio,
        "known_noise": noise_known,
        "fast_math": bool(fast_math),
        "sensitivity": sensitivity,
    }
    res = package(ss, out, an, fixed_v, exps, settings, timings, n_z)
    timings["prepare_s"] = prepare_s
    timings["program_s"] = timings["run_s"]
    timings["analysis_s"] = time.perf_counter() - t0
    # the fit's run time is the whole call but its compilation: preparation, program, analysis, packaging
    timings["run_s"] = time.perf_counter() - t_call - timings["compile_s"]
    return res
