"""The flagship: MIT 2.003 "Cart and Pendulum, Lagrange Method".

Coordinates
    ``x`` [m]: cart position (spring relaxed at 0); ``theta`` [rad]: rod angle from hanging down.
Inputs
    ``F1`` [N]: horizontal force on the cart; ``F2`` [N]: horizontal force at the rod's tip.
Parameters (defaults)
    ``m1`` = 1.0 kg cart mass, ``m2`` = 0.5 kg rod mass, ``k`` = 20 N/m spring, ``b`` = 0.3 N·s/m
    dashpot, ``l`` = 0.8 m rod length, ``g`` = 9.81 m/s².

Physics
    T = ½ m1 ẋ² + ½ m2 v_G·v_G + ½ (m2 l²/12) θ̇²,  v_G = (ẋ + (l/2) θ̇ cos θ, (l/2) θ̇ sin θ)
    V = ½ k x² + m2 g (l/2)(1 − cos θ),  D = ½ b ẋ²
    Virtual work: Q_x = F1 − b ẋ + F2,  Q_θ = F2 l cos θ.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..signals import multisine
from ..system import LagrangianSystem, PointForce
from ._common import parameters

DEFAULTS = {"m1": 1.0, "m2": 0.5, "k": 20.0, "b": 0.3, "l": 0.8, "g": 9.81}
UNITS = {
    "m1": "kg",
    "m2": "kg",
    "k": "N/m",
    "b": "N s/m",
    "l": "m",
    "g": "m/s^2",
    "x": "m",
    "theta": "rad",
    "F1": "N",
    "F2": "N",
}


def kinetic(q, qd, p):
    x, th = q
    xd, thd = qd
    vG = jnp.stack([xd + 0.5 * p["l"] * thd * jnp.cos(th), 0.5 * p["l"] * thd * jnp.sin(th)])
    return 0.5 * p["m1"] * xd**2 + 0.5 * p["m2"] * vG @ vG + 0.5 * p["m2"] * p["l"] ** 2 / 12 * thd**2


def potential(q, p):
    return 0.5 * p["k"] * q[0] ** 2 + p["m2"] * p["g"] * 0.5 * p["l"] * (1 - jnp.cos(q[1]))


def dissipation(q, qd, p):
    return 0.5 * p["b"] * qd[0] ** 2


def excitation(ts, amplitude: float = 2.0):
    """Default excitation: a multisine F1 of 2 N RMS·√K scale, F2 = 0."""
    F1 = multisine(ts, amplitude=amplitude)
    return jnp.stack([F1, jnp.zeros_like(F1)], axis=1)


def cart_pendulum(**defaults) -> LagrangianSystem:
    """The cart–spring–dashpot with a uniform rod pinned at the cart (see the module docstring).

    Args:
        **defaults: parameter defaults to override, by name: ``m1, m2, k, b, l, g`` (:data:`DEFAULTS` otherwise).

    Returns:
        The :class:`~jaxlag.LagrangianSystem` (coordinates ``x, theta``, inputs ``F1, F2``).

    Raises:
        TypeError: a keyword names no parameter of the model; the message lists the valid names.

    Example:
        >>> import jaxlag
        >>> jaxlag.models.cart_pendulum(l=1.0).defaults["l"]
        1.0
    """
    params = parameters("cart_pendulum()", DEFAULTS, defaults)
    return LagrangianSystem(
        kinetic=kinetic,
        potential=potential,
        dissipation=dissipation,
        forces=(
            PointForce(
                point=lambda q, p: jnp.stack([q[0], jnp.zeros_like(q[0])]),
                force=lambda t, q, qd, p, u: jnp.stack([u[0], jnp.zeros_like(u[0])]),
                name="F1 at the cart",
            ),
            PointForce(
                point=lambda q, p: jnp.stack([q[0] + p["l"] * jnp.sin(q[1]), -p["l"] * jnp.cos(q[1])]),
                force=lambda t, q, qd, p, u: jnp.stack([u[1], jnp.zeros_like(u[1])]),
                name="F2 at the rod tip",
            ),
        ),
        coordinates=("x", "theta"),
        inputs=("F1", "F2"),
        parameters=params,
        units=UNITS,
        name="cart_pendulum",
        metadata={"q0": (0.05, 0.2), "qd0": (0.0, 0.0), "excitation": excitation},
    )
