"""Mass–spring–damper with a cubic (Duffing) spring and a known force.

Coordinate ``x`` [m]; input ``u`` [N]. m ẍ + d ẋ + k1 x + k3 x³ = u.
Parameters (defaults): ``m`` = 1.0 kg, ``d`` = 0.2 N·s/m, ``k1`` = 1.0 N/m, ``k3`` = 0.5 N/m³.

T = ½ m ẋ², V = ½ k1 x² + ¼ k3 x⁴, D = ½ d ẋ², Q = u.
"""

from __future__ import annotations

from ..signals import multisine
from ..system import LagrangianSystem
from ._common import parameters

DEFAULTS = {"m": 1.0, "d": 0.2, "k1": 1.0, "k3": 0.5}
UNITS = {"m": "kg", "d": "N s/m", "k1": "N/m", "k3": "N/m^3", "x": "m", "u": "N"}


def duffing(**defaults) -> LagrangianSystem:
    """Duffing oscillator (see the module docstring).

    Args:
        **defaults: parameter defaults to override, by name: ``m, d, k1, k3`` (:data:`DEFAULTS` otherwise).

    Returns:
        The :class:`~jaxlag.LagrangianSystem` (coordinates ``x``, inputs ``u``).

    Raises:
        TypeError: a keyword names no parameter of the model; the message lists the valid names.

    Example:
        >>> import jaxlag
        >>> jaxlag.models.duffing(k3=2.0).defaults["k3"]
        2.0
    """
    return LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * p["m"] * qd[0] ** 2,
        potential=lambda q, p: 0.5 * p["k1"] * q[0] ** 2 + 0.25 * p["k3"] * q[0] ** 4,
        dissipation=lambda q, qd, p: 0.5 * p["d"] * qd[0] ** 2,
        generalized_forces=lambda t, q, qd, p, u: u,
        coordinates=("x",),
        inputs=("u",),
        parameters=parameters("duffing()", DEFAULTS, defaults),
        units=UNITS,
        name="duffing",
        metadata={"q0": (0.0,), "qd0": (0.0,), "excitation": lambda ts: multisine(ts, 1.0)[:, None]},
    )
