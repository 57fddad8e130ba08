"""Synthetic experiments: simulate a model and add measurement noise (for demos, tests, benchmarks).

``synthetic_experiment(system, params, *, duration, rate, noise, seed, ...)`` simulates with RK4 at
``substeps`` per sample interval (default 1: the same discretisation the fit uses, so noise-free
data have an exact optimum; pass more for data from a finer integration) under the model's default
excitation, observes the positions (or ``observe=``) and adds Gaussian noise of standard deviation
``noise``. ``synthetic_experiments(system, params, *, seeds, ...)`` draws a Monte-Carlo batch: one
simulation, independent noise per seed, experiment ``i`` equal to ``synthetic_experiment(..., seed=seeds[i])``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import jax.numpy as jnp
import numpy as np

import jaxlag

from .experiment import Experiment

__all__ = ["synthetic_experiment", "synthetic_experiments"]


def synthetic_experiment(
    system,
    params: Mapping[str, float] | None = None,
    *,
    duration: float = 10.0,
    rate: float = 100.0,
    noise: float = 0.0,
    seed: int = 0,
    q0=None,
    qd0=None,
    inputs=None,
    observe: Sequence[str] | None = None,
    substeps: int = 1,
    free_response: bool = False,
    give_initial_state: bool = False,
    noise_known: bool = False,
) -> Experiment:
    """Simulate ``system`` and return an :class:`Experiment` of noisy observations.

    Args:
        system: the :class:`~jaxlag.LagrangianSystem`.
        params: parameter values; missing names take the system's defaults (``None``: the defaults).
        duration: record length in seconds (default 10 s).
        rate: sample rate in Hz (default 100 Hz): ``round(duration·rate) + 1`` samples from t = 0.
        noise: standard deviation of the Gaussian noise added to every observed channel, in its unit.
        seed: seed of the noise (``numpy.random.default_rng``).
        q0, qd0: initial state (default: the model's ``metadata["q0"]``/``["qd0"]``, else zeros).
        inputs: input samples, reshaped to ``(N, n_inputs)`` (default: the model's default excitation,
            ``metadata["excitation"]``, or zeros).
        observe: the channels to observe, coordinate names or ``"<coordinate>_dot"`` (default: the
            positions).
        substeps: RK4 steps per sample interval (1: the fit's own discretisation).
        free_response: zero inputs (no excitation), whatever the model's default.
        give_initial_state: store the true ``q0``/``qd0`` in the experiment (the fit then uses them).
        noise_known: store ``noise`` as the experiment's noise levels (weighted least squares).

    Returns:
        The :class:`~identification.Experiment`.

    Raises:
        ValueError: unknown parameter or channel names, or bad shapes (from :func:`jaxlag.simulate`);
            ``jaxlag`` raises if the simulation fails (``throw=True``).

    Example:
        >>> import identification as idf, jaxlag
        >>> cart = jaxlag.models.cart_pendulum()
        >>> e = idf.synthetic_experiment(cart, duration=1.0, rate=50.0, noise=1e-3, seed=1)
        >>> e.n_samples, e.observed, sorted(e.inputs)
        (51, ('x', 'theta'), ['F1', 'F2'])
    """
    clean = _clean_record(system, params, duration, rate, q0, qd0, inputs, observe, substeps, free_response)
    return _noisy(clean, noise, seed, give_initial_state, noise_known)


def synthetic_experiments(
    system,
    params: Mapping[str, float] | None = None,
    *,
    seeds: Sequence[int],
    duration: float = 10.0,
    rate: float = 100.0,
    noise: float = 0.0,
    q0=None,
    qd0=None,
    inputs=None,
    observe: Sequence[str] | None = None,
    substeps: int = 1,
    free_response: bool = False,
    give_initial_state: bool = False,
    noise_known: bool = False,
) -> list[Experiment]:
    """A Monte-Carlo batch: one simulation of ``system``, observed with independent noise once per seed.

    The experiments differ only in their measurement noise, which is what a coverage study or a parametric
    bootstrap of one design needs (e.g. ``identification.fit_batch`` over them). The trajectory is simulated
    once, so a thousand experiments cost one simulation and a thousand noise draws; experiment ``i`` equals
    ``synthetic_experiment(system, params, seed=seeds[i], ...)`` with the same other arguments, value for value.

    Args:
        system: the :class:`~jaxlag.LagrangianSystem`.
        params: parameter values; missing names take the system's defaults (``None``: the defaults).
        seeds: one noise seed (``numpy.random.default_rng``) per experiment, a non-empty sequence of ints.
        duration, rate, noise, q0, qd0, inputs, observe, substeps: as in :func:`synthetic_experiment`.
        free_response, give_initial_state, noise_known: as in :func:`synthetic_experiment`.

    Returns:
        A list of ``len(seeds)`` :class:`~identification.Experiment` objects.

    Raises:
        ValueError: ``seeds`` empty or not integers; and what :func:`synthetic_experiment` raises.

    Example:
        >>> import identification as idf, jaxlag
        >>> cart = jaxlag.models.cart_pendulum()
        >>> batch = idf.synthetic_experiments(cart, seeds=range(3), duration=1.0, rate=50.0, noise=1e-3)
        >>> len(batch), batch[0].n_samples, bool((batch[0].observations["x"] != batch[1].observations["x"]).any())
        (3, 51, True)
    """
    seeds = list(seeds)
    if not seeds or not all(isinstance(s, (int, np.integer)) and not isinstance(s, bool) for s in seeds):
        raise ValueError(
            f"synthetic_experiments: seeds must be a non-empty sequence of ints (one per experiment), got {seeds!r}"
        )
    clean = _clean_record(system, params, duration, rate, q0, qd0, inputs, observe, substeps, free_response)
    return [_noisy(clean, noise, int(s), give_initial_state, noise_known) for s in seeds]


def _clean_record(system, params, duration, rate, q0, qd0, inputs, observe, substeps, free_response) -> dict:
    """The noise-free simulated record that the noisy experiments are drawn from."""
    params = dict(system.defaults if params is None else {**system.defaults, **params})
    N = int(round(duration * rate)) + 1
    ts = np.arange(N) / rate
    q0 = np.asarray(system.metadata.get("q0", np.zeros(system.n)) if q0 is None else q0, dtype=float)
    qd0 = np.asarray(system.metadata.get("qd0", np.zeros(system.n)) if qd0 is None else qd0, dtype=float)
    if inputs is None:
        exc = system.metadata.get("excitation")
        if free_response or exc is None or system.n_inputs == 0:
            u = np.zeros((N, system.n_inputs))
        else:
            u = np.asarray(exc(jnp.asarray(ts)))
    else:
        u = np.asarray(inputs, dtype=float).reshape(N, system.n_inputs)
    traj = jaxlag.simulate(system=system, params=params, q0=q0, qd0=qd0, ts=ts, inputs=u, substeps=substeps, throw=True)
    names = list(system.coordinates) + [c + "_dot" for c in system.coordinates]
    X = np.concatenate([np.asarray(traj.q), np.asarray(traj.qd)], axis=1)
    observe = tuple(system.coordinates) if observe is None else tuple(observe)
    unknown = [k for k in observe if k not in names]
    if unknown:
        raise ValueError(f"synthetic_experiment: unknown channels {unknown} in observe=; choose from {names}")
    clean = {k: X[:, names.index(k)] for k in observe}
    inp = {nm: u[:, j] for j, nm in enumerate(system.inputs)}
    return {"t": ts, "clean": clean, "inputs": inp, "q0": q0, "qd0": qd0}


def _noisy(clean: dict, noise: float, seed: int, give_initial_state: bool, noise_known: bool) -> Experiment:
    """One experiment: the clean record plus Gaussian noise of standard deviation ``noise`` from ``seed``."""
    N = clean["t"].shape[0]
    rng = np.random.default_rng(seed)
    obs = {k: x + noise * rng.standard_normal(N) for k, x in clean["clean"].items()}
    kw = {"q0": clean["q0"], "qd0": clean["qd0"]} if give_initial_state else {}
    nz = {k: noise for k in obs} if (noise_known and noise > 0) else None
    return Experiment(t=clean["t"], observations=obs, inputs=dict(clean["inputs"]), noise=nz, **kw)
