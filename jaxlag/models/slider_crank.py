"""Slider-crank: a crank, a connecting rod and a slider on the ``x`` axis, closed by holonomic constraints.

Geometry
    Crank ``O–A`` (uniform bar, length ``r``, pivot ``O = (0, 0)``), connecting rod ``A–B`` (uniform bar, length
    ``l > r``), slider (a point mass) at ``B = (x, 0)`` on a horizontal guide through ``O`` (no offset). Gravity
    ``g`` along ``−y``.
Coordinates ``theta`` [rad], ``phi`` [rad], ``x`` [m]
    Crank angle and rod angle, both absolute from ``+x``; slider position.
Constraints (``m = 2``, one degree of freedom)
    ``Φ = A + l e(φ) − (x, 0) = (r cos θ + l cos φ − x, r sin θ + l sin φ) = 0``: the rod's end is on the slider.
    Closed form (the branch with the rod pointing to ``+x``): ``φ = −asin(r sin θ / l)``,
    ``x = r cos θ + √(l² − r² sin² θ)``. Baumgarte ``(α, β) = (10, 10)`` 1/s. The multipliers ``λ`` are the force
    of the pin ``B`` on the rod (``−λ`` acts on the slider; ``−λ_y`` is the guide's normal reaction carried
    through the slider), in ``x, y``.
Inputs ``tau`` [N·m], ``F`` [N]
    Torque on the crank at ``O`` and a force on the slider along ``+x`` (gas force): ``Q = (τ, 0, F)``.
Parameters (defaults)
    ``m1`` = 0.4 kg crank, ``m2`` = 0.6 kg rod (uniform bars, inertia ``m l²/12`` about the centre),
    ``m3`` = 1.0 kg slider, ``r`` = 0.2 m, ``l`` = 0.6 m, ``c`` = 0.5 N·s/m viscous friction of the slider
    (``D = ½ c ẋ²``), ``g`` = 9.81 m/s².
Initial state (``metadata``)
    ``theta`` = 0.5 rad at rest, ``phi`` and ``x`` from the closed form.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from ..constraints import Constraints
from ..signals import multisine
from ..system import LagrangianSystem
from ._common import parameters

DEFAULTS = {"m1": 0.4, "m2": 0.6, "m3": 1.0, "r": 0.2, "l": 0.6, "c": 0.5, "g": 9.81}
UNITS = {
    "m1": "kg",
    "m2": "kg",
    "m3": "kg",
    "r": "m",
    "l": "m",
    "c": "N s/m",
    "g": "m/s^2",
    "theta": "rad",
    "phi": "rad",
    "x": "m",
    "tau": "N m",
    "F": "N",
}
THETA_0 = 0.5


def kinetic(q, qd, p):
    th, ph, _ = q
    thd, phd, xd = qd
    r, l = p["r"], p["l"]
    v_rod = jnp.stack(
        [-r * thd * jnp.sin(th) - 0.5 * l * phd * jnp.sin(ph), r * thd * jnp.cos(th) + 0.5 * l * phd * jnp.cos(ph)]
    )
    T_crank = 0.5 * (p["m1"] * r**2 / 3.0) * thd**2
    T_rod = 0.5 * p["m2"] * v_rod @ v_rod + 0.5 * (p["m2"] * l**2 / 12.0) * phd**2
    return T_crank + T_rod + 0.5 * p["m3"] * xd**2


def potential(q, p):
    th, ph, _ = q
    return p["g"] * (
        p["m1"] * 0.5 * p["r"] * jnp.sin(th) + p["m2"] * (p["r"] * jnp.sin(th) + 0.5 * p["l"] * jnp.sin(ph))
    )


def dissipation(q, qd, p):
    return 0.5 * p["c"] * qd[2] ** 2


def pin_on_slider(q, p):
    """``Φ(q) = A + l e(φ) − (x, 0)``, shape ``(2,)``: the rod's end minus the slider's pin."""
    th, ph, x = q
    return jnp.stack([p["r"] * jnp.cos(th) + p["l"] * jnp.cos(ph) - x, p["r"] * jnp.sin(th) + p["l"] * jnp.sin(ph)])


def assemble(theta: float, p) -> tuple[float, float, float]:
    """``(θ, φ, x)`` at crank angle ``theta``, closed form (rod towards ``+x``).

    Raises:
        ValueError: the rod is not longer than the crank (``l <= r``: the mechanism locks).
    """
    r, l = p["r"], p["l"]
    if not l > r > 0:
        raise ValueError(f"slider_crank(): the rod must be longer than the crank, 0 < r < l; got r={r}, l={l}")
    s = r * math.sin(theta) / l
    return theta, -math.asin(s), r * math.cos(theta) + l * math.sqrt(1.0 - s * s)


def excitation(ts, amplitude: float = 0.5):
    """Default excitation: a multisine crank torque (N·m), no slider force."""
    tau = multisine(ts, amplitude=amplitude)
    return jnp.stack([tau, jnp.zeros_like(tau)], axis=1)


def slider_crank(**defaults) -> LagrangianSystem:
    """The slider-crank: crank, connecting rod and slider, a crank torque and a slider force (module docstring).

    Args:
        **defaults: parameter defaults to override, by name: ``m1, m2, m3, r, l, c, g`` (:data:`DEFAULTS` otherwise).

    Returns:
        The :class:`~jaxlag.LagrangianSystem` (coordinates ``theta, phi, x``, inputs ``tau, F``, two constraints);
        ``metadata["q0"]`` is a consistent initial state for these defaults.

    Raises:
        TypeError: a keyword names no parameter of the model; the message lists the valid names.
        ValueError: ``l <= r`` (the mechanism cannot turn).

    Example:
        >>> import jaxlag
        >>> sc = jaxlag.models.slider_crank(r=0.25)
        >>> sc.coordinates, sc.n_constraints, round(sc.metadata["q0"][2], 6)
        (('theta', 'phi', 'x'), 2, 0.807302)
    """
    params = parameters("slider_crank()", DEFAULTS, defaults)
    q0 = assemble(THETA_0, params)
    return LagrangianSystem(
        kinetic=kinetic,
        potential=potential,
        dissipation=dissipation,
        generalized_forces=lambda t, q, qd, p, u: jnp.stack([u[0], 0.0 * u[0], u[1]]),
        coordinates=("theta", "phi", "x"),
        inputs=("tau", "F"),
        parameters=params,
        units=UNITS,
        name="slider_crank",
        metadata={"q0": q0, "qd0": (0.0, 0.0, 0.0), "excitation": excitation},
        constraints=Constraints(pin_on_slider, baumgarte=(10.0, 10.0), names=("pin_x", "pin_y")),
    )
