"""Cart-pole: a cart with a point-mass pole, θ = 0 upright, a horizontal force on the cart.

Coordinates ``x`` [m], ``theta`` [rad] from upright (positive tips the pole toward +x).
Input ``F`` [N] on the cart. Parameters (defaults): ``mc`` = 1.0 kg cart, ``mp`` = 0.1 kg pole
mass at distance ``l`` = 0.5 m from the pivot, ``g`` = 9.81 m/s².

T = ½ (mc + mp) ẋ² + mp l ẋ θ̇ cos θ + ½ mp l² θ̇²,  V = mp g l cos θ,  Q = (F, 0).
"""

from __future__ import annotations

import jax.numpy as jnp

from ..system import LagrangianSystem, PointForce
from ._common import parameters

DEFAULTS = {"mc": 1.0, "mp": 0.1, "l": 0.5, "g": 9.81}
UNITS = {"mc": "kg", "mp": "kg", "l": "m", "g": "m/s^2", "x": "m", "theta": "rad", "F": "N"}


def kinetic(q, qd, p):
    x, th = q
    xd, thd = qd
    v = jnp.stack([xd + p["l"] * thd * jnp.cos(th), -p["l"] * thd * jnp.sin(th)])
    return 0.5 * p["mc"] * xd**2 + 0.5 * p["mp"] * v @ v


def cart_pole(**defaults) -> LagrangianSystem:
    """Cart-pole (see the module docstring).

    Args:
        **defaults: parameter defaults to override, by name: ``mc, mp, l, g`` (:data:`DEFAULTS` otherwise).

    Returns:
        The :class:`~jaxlag.LagrangianSystem` (coordinates ``x, theta``, inputs ``F``).

    Raises:
        TypeError: a keyword names no parameter of the model; the message lists the valid names.

    Example:
        >>> import jaxlag
        >>> jaxlag.models.cart_pole(mp=0.2).defaults["mp"]
        0.2
    """
    return LagrangianSystem(
        kinetic=kinetic,
        potential=lambda q, p: p["mp"] * p["g"] * p["l"] * jnp.cos(q[1]),
        forces=(
            PointForce(
                point=lambda q, p: jnp.stack([q[0], jnp.zeros_like(q[0])]),
                force=lambda t, q, qd, p, u: jnp.stack([u[0], jnp.zeros_like(u[0])]),
                name="F on the cart",
            ),
        ),
        coordinates=("x", "theta"),
        inputs=("F",),
        parameters=parameters("cart_pole()", DEFAULTS, defaults),
        units=UNITS,
        name="cart_pole",
        metadata={"q0": (0.0, 0.1), "qd0": (0.0, 0.0)},
    )
