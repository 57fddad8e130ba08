"""A user's own model, not in jaxlag's library: a mass–spring–damper driven by a force.

Used by tests/test_cli.py to check that ``jaxlag simulate/fit --model <spec>`` works for any factory,
given as ``tests/user_models/my_model.py:mass_spring_damper`` (a file path) or
``user_models.my_model:mass_spring_damper`` (a module, importable from ``tests/``).

m ẍ + c ẋ + k x = F, coordinate ``x`` [m], input ``F`` [N].

The other names below are deliberately wrong factories, for the command line's error messages.
"""

import jax.numpy as jnp

import jaxlag

DEFAULTS = {"m": 2.0, "c": 0.8, "k": 50.0}
UNITS = {"m": "kg", "c": "N s/m", "k": "N/m", "x": "m", "F": "N"}


def excitation(ts):
    """A two-tone force [N] of shape (len(ts), 1)."""
    ts = jnp.asarray(ts)
    return (3.0 * jnp.sin(2 * jnp.pi * 0.7 * ts) + 2.0 * jnp.sin(2 * jnp.pi * 1.9 * ts + 0.4))[:, None]


def mass_spring_damper(**overrides):
    """The mass–spring–damper (defaults m = 2 kg, c = 0.8 N s/m, k = 50 N/m)."""
    return jaxlag.LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m"] * qd[0] ** 2,
        potential=lambda q, p: 0.5 * p["k"] * q[0] ** 2,
        dissipation=lambda q, qd, p: 0.5 * p["c"] * qd[0] ** 2,
        generalized_forces=lambda t, q, qd, p, u: u,
        coordinates=("x",),
        inputs=("F",),
        parameters={**DEFAULTS, **overrides},
        units=UNITS,
        name="mass_spring_damper",
        metadata={"q0": (0.02,), "qd0": (0.0,), "excitation": excitation},
    )


def without_defaults():
    """The same system with parameter names but no default values."""
    sys_ = mass_spring_damper()
    return jaxlag.LagrangianSystem(
        kinetic=sys_.kinetic,
        potential=sys_.potential,
        dissipation=sys_.dissipation,
        generalized_forces=sys_.generalized_forces,
        coordinates=("x",),
        inputs=("F",),
        parameters=("m", "c", "k"),
        units=UNITS,
        name="msd_without_defaults",
        metadata=dict(sys_.metadata),
    )


NOT_CALLABLE = 42


def returns_a_dict():
    return dict(DEFAULTS)


def needs_an_argument(mass):
    return mass_spring_damper(m=mass)


def raises():
    raise RuntimeError("this factory is broken")
