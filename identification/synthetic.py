"""Synthetic experiments: simulate a model and add measurement noise (for demos, tests, benchmarks).

``synthetic_experiment(system, params, *, duration, rate, noise, seed, ...)`` simulates with RK4 at
``substeps`` per sample interval (default 1: the same discretisation the fit uses, so noise-free
data have an exact optimum; pass more for data from a finer integration) under the model's default
excitation, observes the positions (or ``observe=``) and adds Gaussian noise of standard deviation
``noise``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import jax.numpy as jnp
import numpy as np

import jaxlag

from .experiment import Experiment

__all__ = ["synthetic_experiment"]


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
    """Simulate ``system`` and return an :class:`Experiment` of noisy observations."""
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
    rng = np.random.default_rng(seed)
    obs = {k: X[:, names.index(k)] + noise * rng.standard_normal(N) for k in observe}
    inp = {nm: u[:, j] for j, nm in enumerate(system.inputs)}
    kw = {}
    if give_initial_state:
        kw = {"q0": q0, "qd0": qd0}
    nz = {k: noise for k in observe} if (noise_known and noise > 0) else None
    return Experiment(t=ts, observations=obs, inputs=inp, noise=nz, **kw)
