"""Planar double pendulum of two point masses on massless rods.

Coordinates ``theta1``, ``theta2`` [rad]: absolute angles of each rod from hanging down.
Inputs ``tau1`` (shoulder) and ``tau2`` (elbow) [N·m]: joint torques; the elbow torque acts on link 2
and reacts on link 1, so by virtual work Q = (τ1 − τ2, τ2) in absolute angles.
Parameters (defaults): ``m1`` = ``m2`` = 1.0 kg, ``l1`` = ``l2`` = 1.0 m, ``g`` = 9.81 m/s².
"""

from __future__ import annotations

import jax.numpy as jnp

from ..system import LagrangianSystem
from ._common import parameters

DEFAULTS = {"m1": 1.0, "m2": 1.0, "l1": 1.0, "l2": 1.0, "g": 9.81}
UNITS = {
    "m1": "kg",
    "m2": "kg",
    "l1": "m",
    "l2": "m",
    "g": "m/s^2",
    "theta1": "rad",
    "theta2": "rad",
    "tau1": "N m",
    "tau2": "N m",
}


def _positions(q, p):
    t1, t2 = q
    r1 = jnp.stack([p["l1"] * jnp.sin(t1), -p["l1"] * jnp.cos(t1)])
    r2 = r1 + jnp.stack([p["l2"] * jnp.sin(t2), -p["l2"] * jnp.cos(t2)])
    return r1, r2


def lagrangian(q, qd, p):
    t1, t2 = q
    w1, w2 = qd
    v1 = p["l1"] * w1 * jnp.stack([jnp.cos(t1), jnp.sin(t1)])
    v2 = v1 + p["l2"] * w2 * jnp.stack([jnp.cos(t2), jnp.sin(t2)])
    r1, r2 = _positions(q, p)
    T = 0.5 * p["m1"] * v1 @ v1 + 0.5 * p["m2"] * v2 @ v2
    V = p["g"] * (p["m1"] * r1[1] + p["m2"] * r2[1])
    return T - V


def double_pendulum(**defaults) -> LagrangianSystem:
    """Double pendulum with absolute angles and joint torques (see the module docstring).

    Args:
        **defaults: parameter defaults to override, by name: ``m1, m2, l1, l2, g`` (:data:`DEFAULTS` otherwise).

    Returns:
        The :class:`~jaxlag.LagrangianSystem` (coordinates ``theta1, theta2``, inputs ``tau1, tau2``).

    Raises:
        TypeError: a keyword names no parameter of the model; the message lists the valid names.

    Example:
        >>> import jaxlag
        >>> jaxlag.models.double_pendulum(l2=0.5).defaults["l2"]
        0.5
    """
    return LagrangianSystem(
        lagrangian=lagrangian,
        generalized_forces=lambda t, q, qd, p, u: jnp.stack([u[0] - u[1], u[1]]),
        coordinates=("theta1", "theta2"),
        inputs=("tau1", "tau2"),
        parameters=parameters("double_pendulum()", DEFAULTS, defaults),
        units=UNITS,
        name="double_pendulum",
        metadata={"q0": (0.6, -0.4), "qd0": (0.0, 0.0)},
    )
