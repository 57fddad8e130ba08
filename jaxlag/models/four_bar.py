"""Planar four-bar linkage: a closed loop of three moving uniform bars, closed by holonomic constraints.

Geometry
    Ground pivots ``O = (0, 0)`` and ``D = (l0, 0)``; crank ``O–A`` (length ``l1``), coupler ``A–B`` (``l2``),
    rocker ``D–B`` (``l3``). Gravity ``g`` along ``−y``.
Coordinates ``theta1``, ``theta2``, ``theta3`` [rad]
    Absolute angles of crank, coupler and rocker from the ``+x`` axis (the open chain O–A–B and the rocker,
    cut at the joint ``B``).
Constraints (``m = 2``, one degree of freedom)
    Loop closure ``Φ = A + l2 e(θ2) − (D + l3 e(θ3)) = 0``, ``e(θ) = (cos θ, sin θ)``: the coupler's end and
    the rocker's end meet at ``B``. Baumgarte ``(α, β) = (10, 10)`` 1/s. The multipliers ``λ`` are the force of
    the joint ``B`` on the coupler (``−λ`` acts on the rocker), in ``x, y``.
Input ``tau`` [N·m]
    Motor torque on the crank at ``O``: ``Q = (τ, 0, 0)``.
Parameters (defaults)
    ``m1`` = 0.5, ``m2`` = 1.0, ``m3`` = 0.8 kg bar masses (uniform bars: centre of mass at mid-length, inertia
    ``m l²/12`` about it); ``l0`` = 1.0, ``l1`` = 0.3, ``l2`` = 1.0, ``l3`` = 0.8 m (a Grashof crank–rocker: the
    crank turns fully, and ``Φ_q`` never loses rank); ``b`` = 0.05 N·m·s/rad viscous friction at the crank
    bearing (``D = ½ b θ̇1²``); ``g`` = 9.81 m/s².
Initial state (``metadata``)
    ``theta1`` = 1.0 rad at rest, ``theta2``, ``theta3`` of the open assembly (``B`` above the line ``A–D``),
    computed in closed form for the factory's parameters.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from ..constraints import Constraints
from ..signals import multisine
from ..system import LagrangianSystem
from ._common import parameters

DEFAULTS = {"m1": 0.5, "m2": 1.0, "m3": 0.8, "l0": 1.0, "l1": 0.3, "l2": 1.0, "l3": 0.8, "b": 0.05, "g": 9.81}
UNITS = {
    "m1": "kg",
    "m2": "kg",
    "m3": "kg",
    "l0": "m",
    "l1": "m",
    "l2": "m",
    "l3": "m",
    "b": "N m s/rad",
    "g": "m/s^2",
    "theta1": "rad",
    "theta2": "rad",
    "theta3": "rad",
    "tau": "N m",
}
THETA1_0 = 1.0


def _e(th):
    return jnp.stack([jnp.cos(th), jnp.sin(th)])


def _e_perp(th):
    return jnp.stack([-jnp.sin(th), jnp.cos(th)])


def kinetic(q, qd, p):
    t1, t2, t3 = q
    w1, w2, w3 = qd
    v1 = 0.5 * p["l1"] * w1 * _e_perp(t1)
    v2 = p["l1"] * w1 * _e_perp(t1) + 0.5 * p["l2"] * w2 * _e_perp(t2)
    v3 = 0.5 * p["l3"] * w3 * _e_perp(t3)
    T = 0.5 * (p["m1"] * v1 @ v1 + p["m2"] * v2 @ v2 + p["m3"] * v3 @ v3)
    return T + 0.5 / 12.0 * (
        p["m1"] * p["l1"] ** 2 * w1**2 + p["m2"] * p["l2"] ** 2 * w2**2 + p["m3"] * p["l3"] ** 2 * w3**2
    )


def potential(q, p):
    t1, t2, t3 = q
    y1 = 0.5 * p["l1"] * jnp.sin(t1)
    y2 = p["l1"] * jnp.sin(t1) + 0.5 * p["l2"] * jnp.sin(t2)
    y3 = 0.5 * p["l3"] * jnp.sin(t3)
    return p["g"] * (p["m1"] * y1 + p["m2"] * y2 + p["m3"] * y3)


def dissipation(q, qd, p):
    return 0.5 * p["b"] * qd[0] ** 2


def loop_closure(q, p):
    """``Φ(q) = A + l2 e(θ2) − D − l3 e(θ3)``, shape ``(2,)``: the coupler's end minus the rocker's end."""
    t1, t2, t3 = q
    return p["l1"] * _e(t1) + p["l2"] * _e(t2) - jnp.stack([p["l0"], 0.0 * p["l0"]]) - p["l3"] * _e(t3)


def assemble(theta1: float, p) -> tuple[float, float, float]:
    """``(θ1, θ2, θ3)`` of the open assembly at crank angle ``theta1`` (``B`` to the left of ``A → D``), closed form.

    Raises:
        ValueError: the loop cannot close at this crank angle (``|l2 − l3| <= |AD| <= l2 + l3`` fails).
    """
    ax, ay = p["l1"] * math.cos(theta1), p["l1"] * math.sin(theta1)
    dx, dy = p["l0"] - ax, -ay
    d = math.hypot(dx, dy)
    l2, l3 = p["l2"], p["l3"]
    if not (abs(l2 - l3) <= d <= l2 + l3) or d == 0.0:
        raise ValueError(
            f"four_bar(): the loop cannot close at theta1 = {theta1} with l0={p['l0']}, l1={p['l1']}, l2={l2}, "
            f"l3={l3} (|AD| = {d:.4g} must lie in [|l2 - l3|, l2 + l3])"
        )
    a = (l2**2 - l3**2 + d**2) / (2.0 * d)
    h = math.sqrt(max(l2**2 - a**2, 0.0))
    ux, uy = dx / d, dy / d
    bx, by = ax + a * ux - h * uy, ay + a * uy + h * ux
    return theta1, math.atan2(by - ay, bx - ax), math.atan2(by, bx - p["l0"])


def excitation(ts, amplitude: float = 0.5):
    """Default excitation: a multisine crank torque (N·m)."""
    return multisine(ts, amplitude=amplitude)[:, None]


def four_bar(**defaults) -> LagrangianSystem:
    """The four-bar linkage: three uniform bars in a closed loop, a torque on the crank (see the module docstring).

    Args:
        **defaults: parameter defaults to override, by name: ``m1, m2, m3, l0, l1, l2, l3, b, g``
            (:data:`DEFAULTS` otherwise).

    Returns:
        The :class:`~jaxlag.LagrangianSystem` (coordinates ``theta1, theta2, theta3``, input ``tau``, two loop-closure
        constraints); ``metadata["q0"]`` is a consistent initial state for these defaults.

    Raises:
        TypeError: a keyword names no parameter of the model; the message lists the valid names.
        ValueError: the lengths cannot close the loop at the initial crank angle.

    Example:
        >>> import jaxlag
        >>> fb = jaxlag.models.four_bar(b=0.0)
        >>> fb.n, fb.n_constraints, fb.defaults["b"]
        (3, 2, 0.0)
    """
    params = parameters("four_bar()", DEFAULTS, defaults)
    q0 = assemble(THETA1_0, params)
    return LagrangianSystem(
        kinetic=kinetic,
        potential=potential,
        dissipation=dissipation,
        generalized_forces=lambda t, q, qd, p, u: jnp.stack([u[0], 0.0 * u[0], 0.0 * u[0]]),
        coordinates=("theta1", "theta2", "theta3"),
        inputs=("tau",),
        parameters=params,
        units=UNITS,
        name="four_bar",
        metadata={"q0": q0, "qd0": (0.0, 0.0, 0.0), "excitation": excitation},
        constraints=Constraints(loop_closure, baumgarte=(10.0, 10.0), names=("loop_x", "loop_y")),
    )
