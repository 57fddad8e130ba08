"""The model library's contract: every entry is a factory function returning a LagrangianSystem, every
factory rejects unknown keywords naming the valid ones, every parameter of every model changes its
motion, and every public function that takes params names the missing and the unknown ones."""

from __future__ import annotations

import inspect

import jax.numpy as jnp
import numpy as np
import pytest

import jaxlag
from identification.equation_error import (
    EquationErrorData,
    _predict_jit,
    _required_jit,
    _residual_jit,
    equation_residuals,
    predict_inputs,
    required_forces,
)
from jaxlag.models import REGISTRY
from jaxlag.system import ParameterError

#: every factory of jaxlag.models, by name (REGISTRY holds them all; multiarm(1) is the rig's other chain)
FACTORIES = {**REGISTRY, "multiarm(1)": lambda **kw: jaxlag.models.multiarm(1, **kw)}


def test_every_entry_is_a_factory_function_and_registry_is_complete():
    names = [n for n in jaxlag.models.__all__ if n not in ("REGISTRY", "rigs") and not n.startswith("load_")]
    assert sorted(names) == sorted(REGISTRY)
    for name in names:
        f = getattr(jaxlag.models, name)
        assert inspect.isfunction(f), (name, type(f))
        assert REGISTRY[name] is f
        system = f()
        assert isinstance(system, jaxlag.LagrangianSystem), name
    assert jaxlag.models.multiarm(2).n == 2 and jaxlag.models.multiarm(3).n == 3
    assert jaxlag.models.multiarm(1).coordinates == ("theta1",)
    # the loaders are functions too, and the rig modules keep their published values
    for name in ("load_dfki_run", "load_dfki_parameters", "load_multiarm_segments", "load_silverbox"):
        assert inspect.isfunction(getattr(jaxlag.models, name)), name
    assert set(jaxlag.models.rigs.dfki.PUBLISHED) == {"model_1.0", "model_2.0"}
    assert set(jaxlag.models.rigs.multiarm.PUBLISHED) == {1, 2}


@pytest.mark.parametrize("name", sorted(FACTORIES))
def test_factory_rejects_an_unknown_keyword_naming_the_valid_ones(name):
    factory = FACTORIES[name]
    valid = factory().parameter_names
    with pytest.raises(TypeError, match="unknown parameter name") as exc:
        factory(not_a_parameter=1.0)
    msg = str(exc.value)
    assert "not_a_parameter" in msg
    for k in valid:
        assert repr(k) in msg, (k, msg)
    # a real parameter is still accepted and lands in the defaults
    k = valid[-1]
    assert factory(**{k: 0.123}).defaults[k] == 0.123


def test_the_issue_examples_are_rejected():
    with pytest.raises(TypeError, match=r"\['cf_1'\].*'cf1'"):
        jaxlag.models.dfki_double_pendulum(cf_1=0.3)
    with pytest.raises(TypeError, match="does not enter the dynamics"):  # l2 was silently dropped
        jaxlag.models.dfki_double_pendulum(l2=0.3)
    with pytest.raises(TypeError, match=r"\['L2'\].*does not enter the dynamics"):
        jaxlag.models.multiarm(2, L2=0.2)
    with pytest.raises(TypeError, match=r"\['m3'\].*'k2'"):  # names depend on n_arms
        jaxlag.models.multiarm(2, m3=0.1)
    assert jaxlag.models.dfki_double_pendulum(coulomb_slope=5.0).metadata["coulomb_slope"] == 5.0


def _short_run(system):
    """Inputs, sample times and initial state for a short, excited motion of ``system``."""
    fs = system.metadata.get("fs")
    ts = np.arange(201) / fs if fs else np.linspace(0.0, 1.0, 101)
    q0 = np.array([0.01]) if fs else np.asarray(system.metadata["q0"], dtype=float)
    qd0 = np.asarray(system.metadata["qd0"], dtype=float)
    exc = system.metadata.get("excitation")
    u = np.asarray(exc(jnp.asarray(ts))) if (exc is not None and system.n_inputs) else None
    return dict(ts=ts, q0=q0, qd0=qd0, inputs=u, substeps=4 if fs else 2)


@pytest.mark.parametrize("name", sorted(FACTORIES))
def test_every_parameter_changes_the_trajectory(name):
    """The project's rule against ignored parameters: each parameter of each model, perturbed by 10 %
    (a zero default: set to a tenth of the largest default), changes a short simulated trajectory."""
    system = FACTORIES[name]()
    p0 = system.defaults
    assert set(system.parameter_names) == set(p0) and p0
    run = _short_run(system)

    def q(params):
        r = run
        if system.constraints is not None:  # a closed loop: its start assembled for these parameters (crank kept)
            q0, qd0 = jaxlag.constraints.consistent_state(system, params, run["q0"])
            r = {**run, "q0": q0, "qd0": qd0}
        return np.asarray(jaxlag.simulate(system=system, params=params, throw=True, **r).q)

    Q0 = q(p0)
    scale = np.max(np.abs(Q0 - Q0[0]))
    assert np.all(np.isfinite(Q0)) and scale > 0  # the reference motion really moves
    dead = {}
    for k in system.parameter_names:
        bumped = 1.1 * p0[k] if p0[k] != 0 else 0.1 * max(abs(v) for v in p0.values())
        rel = np.max(np.abs(q({**p0, k: bumped}) - Q0)) / scale
        if not rel > 1e-7:  # measured: ≥ 1.2e-5 (duffing's k3)
            dead[k] = rel
    assert not dead, f"{name}: parameters that do not change the motion: {dead}"


# ----------------------------------------------------------------------------- params of public functions
@pytest.fixture(scope="module")
def duffing_case():
    system = jaxlag.models.duffing()
    p = system.defaults
    N = 50
    rng = np.random.default_rng(0)
    data = EquationErrorData(
        np.arange(N) * 0.01,
        rng.normal(size=(N, 1)),
        rng.normal(size=(N, 1)),
        rng.normal(size=(N, 1)),
        rng.normal(size=(N, 1)),
    )
    ts = np.linspace(0.0, 1.0, 21)
    traj = jaxlag.simulate(system=system, params=p, q0=[0.1], qd0=[0.0], ts=ts)
    return system, p, data, traj


def _bad(p):
    """``p`` without ``k3`` and with an unknown ``k4``."""
    return {**{k: v for k, v in p.items() if k != "k3"}, "k4": 1.0}


@pytest.mark.parametrize("fn", [predict_inputs, required_forces, equation_residuals])
def test_equation_error_functions_name_missing_and_unknown_parameters(duffing_case, fn):
    system, p, data, _ = duffing_case
    jitted = {predict_inputs: _predict_jit, required_forces: _required_jit, equation_residuals: _residual_jit}[fn]
    traced_before = jitted._cache_size()
    with pytest.raises(ValueError, match=r"lack \['k3'\].*unknown name\(s\) \['k4'\]") as exc:
        fn(system, _bad(p), data)
    msg = str(exc.value)
    assert fn.__name__ in msg and "'m', 'd', 'k1', 'k3'" in msg  # the caller and the valid names
    assert jitted._cache_size() == traced_before  # eager: raised before any trace
    assert isinstance(exc.value, ParameterError) and isinstance(exc.value, KeyError)  # old callers
    with pytest.raises(ValueError, match=r"unknown name\(s\) \['k4'\]"):  # unknown alone
        fn(system, {**p, "k4": 1.0}, data)
    with pytest.raises(ValueError, match=r"lack \['k3'\]"):  # missing alone
        fn(system, {k: v for k, v in p.items() if k != "k3"}, data)
    assert np.asarray(fn(system, p, data)).shape == (50, 1)
    with pytest.raises(ValueError, match=r"data.q has 2 column\(s\)"):
        fn(system, p, EquationErrorData(data.t, np.zeros((50, 2)), data.qd, data.qdd, data.u))


def test_energy_balance_and_simulate_name_missing_and_unknown_parameters(duffing_case):
    system, p, _, traj = duffing_case
    with pytest.raises(ValueError, match=r"energy_balance: duffing: params lack \['k3'\] and have unknown name"):
        jaxlag.energy_balance(system, _bad(p), traj)
    with pytest.raises(ValueError, match=r"lack \['k3'\].*\['k4'\]"):
        jaxlag.simulate(system=system, params=_bad(p), q0=[0.1], qd0=[0.0], ts=traj.t)
    with pytest.raises(ValueError, match=r"unknown name\(s\) \['k4'\]"):
        jaxlag.simulate(system=system, params={**p, "k4": 1.0}, q0=[0.1], qd0=[0.0], ts=traj.t)
