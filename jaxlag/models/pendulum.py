"""Damped pendulum: a point mass on a massless rod, with viscous joint damping and a joint torque.

Coordinates ``theta`` [rad] from hanging down. Input ``tau`` [N·m] at the joint.
Parameters (defaults): ``m`` = 1.0 kg, ``l`` = 1.0 m, ``b`` = 0.1 N·m·s/rad, ``g`` = 9.81 m/s².

T = ½ m l² θ̇², V = −m g l cos θ, D = ½ b θ̇², Q = τ.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..signals import multisine
from ..system import LagrangianSystem
from ._common import parameters

DEFAULTS = {"m": 1.0, "l": 1.0, "b": 0.1, "g": 9.81}
UNITS = {"m": "kg", "l": "m", "b": "N m s/rad", "g": "m/s^2", "theta": "rad", "tau": "N m"}


def damped_pendulum(**defaults) -> LagrangianSystem:
    """Point-mass pendulum with joint damping ``b`` and joint torque input ``tau`` (see the module docstring).

    Args:
        **defaults: parameter defaults to override, by name: ``m, l, b, g`` (:data:`DEFAULTS` otherwise).

    Returns:
        The :class:`~jaxlag.LagrangianSystem` (coordinates ``theta``, inputs ``tau``).

    Raises:
        TypeError: a keyword names no parameter of the model; the message lists the valid names.

    Example:
        >>> import jaxlag
        >>> jaxlag.models.damped_pendulum(b=0.5).defaults["b"]
        0.5
    """
    return LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m"] * p["l"] ** 2 * qd[0] ** 2,
        potential=lambda q, p: -p["m"] * p["g"] * p["l"] * jnp.cos(q[0]),
        dissipation=lambda q, qd, p: 0.5 * p["b"] * qd[0] ** 2,
        generalized_forces=lambda t, q, qd, p, u: u,
        coordinates=("theta",),
        inputs=("tau",),
        parameters=parameters("damped_pendulum()", DEFAULTS, defaults),
        units=UNITS,
        name="damped_pendulum",
        metadata={"q0": (0.5,), "qd0": (0.0,), "excitation": lambda ts: multisine(ts, 1.0)[:, None]},
    )
