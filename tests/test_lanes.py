"""The generated C kernel of ``fit_batch`` (``kernel="c"``: :mod:`jaxlag._ckernel`, :mod:`jaxlag._jaxpr.c`).

References: the XLA path of :mod:`jaxlag.sensitivity` (the RK4 trajectories and their step Jacobians)
to 1e-12, central finite differences of the C primal for the sensitivities, and ``fit_batch(kernel="xla")``
for whole fits (cart-pendulum and double pendulum). The fallback is taken and reported for a model the
generator does not translate, and a bad ``kernel=`` is a clear error.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import identification as idf
import jaxlag
from jaxlag import _ckernel
from jaxlag._jaxpr.c import C_RULES, CUnsupportedError, lane_function
from jaxlag._jaxpr.primitives import ELEMENTWISE
from jaxlag.simulate import rk4_path as xla_path

pytestmark = pytest.mark.skipif(_ckernel.available() is not None, reason="no C/C++ compiler for the C kernel")

N = 121  # samples: short horizons keep the compile and run cheap
TS = jnp.linspace(0.0, 1.2, N)


@pytest.fixture(scope="module")
def cart():
    return jaxlag.models.cart_pendulum()


def _inputs(system, substeps, seed=0):
    rng = np.random.default_rng(seed)
    U = jnp.asarray(rng.normal(size=(N - 1, 3 * substeps * system.n_inputs)))
    p = {k: jnp.asarray(v * (1.0 + 0.1 * rng.uniform())) for k, v in system.defaults.items()}
    y0 = jnp.asarray(rng.uniform(-0.5, 0.5, size=2 * system.n))
    return p, y0, U


def test_kernel_matches_xla_path(cart):
    """Trajectories and their Jacobians by (θ, y0) under vmap: C kernel = XLA variational path to 1e-12
    (2 RK4 substeps per sample interval)."""
    substeps = 2
    p, y0, U = _inputs(cart, substeps)
    # the XLA reference with its compact step-Jacobian layout ("loop": same values, compiles faster)
    cpath, xpath = _ckernel.rk4_path(cart, substeps), xla_path(cart, substeps, True, False, "loop")
    free = ("m1", "k", "b")

    def jac(path):
        def f(th, y0_):
            q = dict(p, **dict(zip(free, th, strict=True)))
            return path(q, y0_, TS[:-1], TS[1:], U)

        return jax.jit(jax.vmap(lambda th, y0_: (f(th, y0_), *jax.jacfwd(f, argnums=(0, 1))(th, y0_))))

    th = jnp.stack([jnp.array([p[k] for k in free]) * (1.0 + 0.05 * i) for i in range(2)])
    Y0 = jnp.stack([y0 * (1.0 - 0.1 * i) for i in range(2)])
    got, ref = jac(cpath)(th, Y0), jac(xpath)(th, Y0)
    for g, r in zip(got, ref, strict=True):
        scale = float(jnp.max(jnp.abs(r)))
        assert float(jnp.max(jnp.abs(g - r))) <= 1e-12 * max(scale, 1.0)


def test_ieee_trig_flavour(cart):
    """The libm flavour of the kernel (trig="ieee") equals the XLA primal (libm sin/cos) to 1e-13."""
    p, y0, U = _inputs(cart, 1, seed=5)
    got = jax.jit(_ckernel.rk4_path(cart, 1, "ieee"))(p, y0, TS[:-1], TS[1:], U)
    ref = jax.jit(xla_path(cart, 1, True, False, "fused"))(p, y0, TS[:-1], TS[1:], U)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-13 * float(jnp.max(jnp.abs(ref))))


def test_kernel_jacobian_against_finite_differences(cart):
    """The C sensitivities against central differences of the C primal (an independent derivative)."""
    p, y0, U = _inputs(cart, 1, seed=3)
    path = _ckernel.rk4_path(cart, 1)
    f = jax.jit(lambda m2, y0_: path(dict(p, m2=m2), y0_, TS[:-1], TS[1:], U))
    J_m2, J_y0 = jax.jit(jax.jacfwd(lambda m2, y0_: path(dict(p, m2=m2), y0_, TS[:-1], TS[1:], U), (0, 1)))(p["m2"], y0)
    h = 1e-6
    fd = (f(p["m2"] + h, y0) - f(p["m2"] - h, y0)) / (2 * h)
    np.testing.assert_allclose(J_m2, fd, rtol=0, atol=1e-7 * float(jnp.max(jnp.abs(fd))))
    e = jnp.eye(4)[1] * h
    fd0 = (f(p["m2"], y0 + e) - f(p["m2"], y0 - e)) / (2 * h)
    np.testing.assert_allclose(J_y0[..., 1], fd0, rtol=0, atol=1e-7 * float(jnp.max(jnp.abs(fd0))))


@pytest.mark.parametrize("model", ["cart", "double"])
def test_fit_batch_c_equals_xla(cart, model):
    """fit_batch(kernel="c") = fit_batch(kernel="xla") to 1e-12 (B = 8, short horizon), both reported."""
    if model == "cart":
        system = cart
        fixed = {"l": 0.8, "g": 9.81}
        guess = {"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21}
    else:
        system = jaxlag.models.double_pendulum()
        names = sorted(system.defaults)
        free = names[:2]
        fixed = {k: v for k, v in system.defaults.items() if k not in free}
        guess = {k: 1.15 * system.defaults[k] for k in free}
    data = [
        idf.synthetic_experiment(system, system.defaults, duration=1.0, rate=50.0, noise=1e-3, seed=s) for s in range(8)
    ]
    rc = idf.fit_batch(system, data, guess=guess, fixed=fixed, kernel="c")
    rx = idf.fit_batch(system, data, guess=guess, fixed=fixed, kernel="xla")
    assert rc.settings["kernel"] == "c" and rc.settings["kernel_fallback"] is None
    assert rx.settings["kernel"] == "xla"
    assert bool(np.all(rc.converged)) and bool(np.all(rx.converged))
    for k in guess:
        a, b = np.asarray(rc.params[k]), np.asarray(rx.params[k])
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=0)


def _erfinv_pendulum():
    """The damped pendulum with a (made-up) nonlinear joint friction through erf_inv, a primitive the
    scalarizer supports and the C target does not (no libm function)."""
    from jaxlag.models.pendulum import DEFAULTS
    from jaxlag.signals import multisine
    from jaxlag.system import LagrangianSystem

    return LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m"] * p["l"] ** 2 * qd[0] ** 2,
        potential=lambda q, p: -p["m"] * p["g"] * p["l"] * jnp.cos(q[0]),
        dissipation=lambda q, qd, p: 0.5 * p["b"] * qd[0] ** 2,
        generalized_forces=lambda t, q, qd, p, u: u - 0.01 * jax.scipy.special.erfinv(0.5 * jnp.tanh(qd)),
        coordinates=("theta",),
        inputs=("tau",),
        parameters=dict(DEFAULTS),
        name="erfinv_pendulum",
        metadata={"q0": (0.5,), "qd0": (0.0,), "excitation": lambda ts: multisine(ts, 1.0)[:, None]},
    )


def test_unsupported_primitive_falls_back_and_is_reported():
    """kernel="auto" takes the XLA path for a model the generator cannot translate and reports why;
    kernel="c" raises a ValueError naming the primitive; the generator's own error names it too."""
    system = _erfinv_pendulum()
    with pytest.raises(CUnsupportedError, match="erf_inv"):
        lane_function(jax.make_jaxpr(jax.scipy.special.erfinv)(0.1), "f")
    data = [
        idf.synthetic_experiment(system, system.defaults, duration=1.0, rate=30.0, noise=1e-3, seed=s) for s in range(2)
    ]
    kw = dict(guess={"b": 0.15}, fixed={"m": 1.0, "l": 1.0, "g": 9.81})
    res = idf.fit_batch(system, data, **kw)
    assert res.settings["kernel"] == "xla"
    assert "erf_inv" in res.settings["kernel_fallback"]
    assert bool(np.all(res.converged))
    np.testing.assert_allclose(res.params["b"], 0.1, rtol=0.05)
    with pytest.raises(ValueError, match="erf_inv"):
        idf.fit_batch(system, data, kernel="c", **kw)


def test_c_rules_cover_the_one_list():
    """Every element-wise primitive of the one list has a C rule, but erf_inv (no libm function) and
    convert_element_type (handled by the target)."""
    assert ELEMENTWISE - set(C_RULES) == {"erf_inv", "convert_element_type"}


def test_bad_kernel_value(cart):
    data = [idf.synthetic_experiment(cart, cart.defaults, duration=0.5, rate=20.0, noise=1e-3, seed=0)]
    with pytest.raises(ValueError, match="kernel must be one of"):
        idf.fit_batch(
            cart, data, guess={"m1": 1.2}, fixed={"m2": 0.5, "k": 20.0, "b": 0.3, "l": 0.8, "g": 9.81}, kernel="gpu"
        )
