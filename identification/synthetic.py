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
