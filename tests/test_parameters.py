"""identification.parameters.make_spec: the ``positive="auto"`` rule, on a user's own system whose
parameters include a force offset with a negative default (issue 16)."""

import jax
import numpy as np
import pytest

import identification as idf
import jaxlag
from identification.parameters import make_spec

jax.config.update("jax_enable_x64", True)

DEFAULTS = {"m": 1.0, "k": 4.0, "c": 0.5, "f0": -0.3, "bias": 0.0}


def _offset_oscillator(**metadata):
    """m ẍ + c ẋ + k x = F + f0 + bias: a spring-mass-damper with a constant force offset ``f0`` (negative by
    default) and a second offset ``bias`` that is zero by default."""
    return jaxlag.LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m"] * qd[0] ** 2,
        potential=lambda q, p: 0.5 * p["k"] * q[0] ** 2,
        dissipation=lambda q, qd, p: 0.5 * p["c"] * qd[0] ** 2,
        generalized_forces=lambda t, q, qd, p, u: u + p["f0"] + p["bias"],
        coordinates=("x",),
        inputs=("F",),
        parameters=DEFAULTS,
        name="offset_oscillator",
        metadata=metadata,
    )


@pytest.fixture(scope="module")
def osc():
    return _offset_oscillator()


def test_auto_fits_non_positive_defaults_unconstrained(osc):
    spec, guess, _ = make_spec(osc, dict(osc.defaults), None, "auto")
    assert spec.transform_names == {"m": "log", "k": "log", "c": "log", "f0": "none", "bias": "none"}
    assert guess["f0"] == -0.3
    np.testing.assert_allclose(spec.from_z(spec.to_z(guess))["f0"], -0.3, rtol=0, atol=0)


def test_auto_follows_the_model_metadata_and_explicit_lists(osc):
    listed = _offset_oscillator(positive=("m", "k"))
    spec, _, _ = make_spec(listed, {"m": 1.0, "k": 4.0, "c": 0.5, "f0": -0.3}, {"bias": 0.0}, "auto")
    assert spec.transform_names == {"m": "log", "k": "log", "c": "none", "f0": "none"}
    spec, _, _ = make_spec(osc, {"m": 1.0, "c": 0.5}, {"k": 4.0, "f0": -0.3, "bias": 0.0}, ("c",))
    assert spec.transform_names == {"m": "none", "c": "log"}
    spec, _, _ = make_spec(osc, {"m": 1.0, "f0": -0.3}, {"k": 4.0, "c": 0.5, "bias": 0.0}, None)
    assert spec.transform_names == {"m": "none", "f0": "none"}
    # a positive parameter still needs a positive guess, with the fix in the message
    with pytest.raises(ValueError, match=r"guess k=-1.0 is not positive.*positive=\(\)"):
        make_spec(osc, {**osc.defaults, "k": -1.0}, None, "auto")
    # an explicit positive list may still name a parameter with a negative default: then the guess fails
    with pytest.raises(ValueError, match=r"guess f0=-0.3 is not positive"):
        make_spec(osc, dict(osc.defaults), None, ("f0",))


def test_auto_without_defaults_keeps_every_parameter_positive():
    bare = jaxlag.LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m"] * qd[0] ** 2,
        potential=lambda q, p: 0.5 * p["k"] * q[0] ** 2,
        coordinates=("x",),
        parameters=("m", "k"),
    )
    spec, _, _ = make_spec(bare, {"m": 1.0, "k": 2.0}, None, "auto")
    assert spec.transform_names == {"m": "log", "k": "log"}


def test_fit_with_no_guess_recovers_a_negative_offset(osc):
    """Issue 16: ``fit(system, data)`` with no guess started from the defaults and rejected f0 = −0.3 as a
    guess for a positive parameter. Noise-free data from known parameters: the fit recovers them."""
    truth = {"m": 1.2, "k": 5.0, "c": 0.4, "f0": -0.25, "bias": 0.0}
    ts = np.linspace(0.0, 6.0, 301)
    u = np.sin(1.3 * ts) + 0.5 * np.sin(3.1 * ts)
    data = idf.synthetic_experiment(osc, truth, duration=6.0, rate=50.0, q0=[0.2], qd0=[0.0], inputs=u[:, None])
    res = idf.fit(osc, data, fixed={"bias": 0.0})
    assert res.converged, res.reason
    assert res.settings["transforms"] == {"m": "log", "k": "log", "c": "log", "f0": "none"}
    for k in ("m", "k", "c", "f0"):
        assert res.params[k] == pytest.approx(truth[k], rel=1e-6), (k, res.params[k])
    # and the same without fixing the zero-default bias: it is fitted unconstrained, not rejected
    spec, _, _ = make_spec(osc, dict(osc.defaults), None, "auto")
    assert spec.transform_names["bias"] == "none"
    with pytest.raises(ValueError, match="not positive"):  # the behaviour before: every parameter log-scaled
        make_spec(osc, dict(osc.defaults), None, tuple(osc.parameter_names))
