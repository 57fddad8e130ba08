"""The two inertial parametrisations of a rigid body and the map between them.

Physical (``parametrization="physical"``)
    mass ``m``, centre of mass ``com_x, com_y, com_z`` in the body (link) frame, and the inertia tensor
    **about the centre of mass**, in the axes of the body frame: ``Ixx, Ixy, Ixz, Iyy, Iyz, Izz``.
    This is what a URDF ``<inertial>`` block holds (after turning its ``rpy`` into the link axes).
Standard (``parametrization="standard"``, Pinocchio's order)
    ``m``, the first moments ``mx, my, mz`` (``= m · com``) and the inertia tensor **about the origin of
    the body frame**, body axes: ``Ixx, Ixy, Iyy, Ixz, Iyz, Izz``. The kinetic and potential energies,
    and so the inverse dynamics, are *linear* in these ten numbers (the base-parameter machinery
    needs that); the order is Pinocchio's ``Inertia.toDynamicParameters()``.

The map (parallel-axis theorem, ``c`` the centre of mass, ``E`` the identity)::

    h   = m c
    I_O = I_C + m (|c|² E − c cᵀ)          (physical -> standard)
    c   = h / m,  I_C = I_O − (|h|² E − h hᵀ) / m   (standard -> physical)

A massless body (``m = 0``) maps to ``c = 0`` and ``I_C = I_O`` (its first moments must then be 0).

Planar bodies have ``m, com_x, com_y, Izz`` (physical, ``Izz`` about the COM) and ``m, mx, my, Izz``
(standard, ``Izz`` about the frame origin): ``Izz_O = Izz_C + m (cx² + cy²)``.

Both functions work on a whole parameter dict (names ``<body>.<field>``) and leave every other name
(joint friction, rotor inertias, ...) as it is. They are plain JAX arithmetic, so they work on tracers
(``jax.jacfwd`` of them maps covariances from one parametrisation to the other).
"""

from __future__ import annotations

from collections.abc import Mapping

import jax.numpy as jnp
import numpy as np

__all__ = [
    "PHYSICAL",
    "STANDARD",
    "PHYSICAL_PLANAR",
    "STANDARD_PLANAR",
    "physical_to_standard",
    "standard_to_physical",
]

#: fields of a spatial body in the physical parametrisation (inertia about the COM), in order
PHYSICAL = ("m", "com_x", "com_y", "com_z", "Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")
#: fields of a spatial body in the standard parametrisation (Pinocchio's order; inertia about the frame)
STANDARD = ("m", "mx", "my", "mz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
#: fields of a planar body, physical (``Izz`` about the COM)
PHYSICAL_PLANAR = ("m", "com_x", "com_y", "Izz")
#: fields of a planar body, standard (``Izz`` about the frame origin)
STANDARD_PLANAR = ("m", "mx", "my", "Izz")

_LAYOUTS = {
    "physical": (PHYSICAL, PHYSICAL_PLANAR),
    "standard": (STANDARD, STANDARD_PLANAR),
}


def body_fields(parametrization: str, planar: bool) -> tuple[str, ...]:
    """The field names of one body: ``body_fields("standard", False)`` is :data:`STANDARD`.

    Raises:
        ValueError: ``parametrization`` is neither ``"physical"`` nor ``"standard"``.
    """
    if parametrization not in _LAYOUTS:
        raise ValueError(f"parametrization must be 'physical' or 'standard', got {parametrization!r}")
    return _LAYOUTS[parametrization][1 if planar else 0]


def _bodies_in(params: Mapping, fields: tuple[str, ...]) -> list[str]:
    """Prefixes ``b`` for which every ``b.<field>`` is in ``params`` (in the order of their ``.m``)."""
    out = []
    for k in params:
        if k.endswith(".m"):
            b = k[:-2]
            if all(f"{b}.{f}" in params for f in fields):
                out.append(b)
    return out


def _convert(params: Mapping, source: str, target: str) -> dict:
    src_s, src_p = _LAYOUTS[source]
    dst_s, dst_p = _LAYOUTS[target]
    spatial = _bodies_in(params, src_s)
    planar = [b for b in _bodies_in(params, src_p) if b not in spatial]
    done: dict[str, object] = {}
    for b in spatial:
        done.update(_spatial(b, params, source))
    for b in planar:
        done.update(_planar(b, params, source))
    owned = {f"{b}.{f}" for b in spatial for f in src_s} | {f"{b}.{f}" for b in planar for f in src_p}
    out: dict[str, object] = {}
    for k, v in params.items():  # keep the order of the input, each body's block in the target's order
        if k in owned:
            b = k[:-2] if k.endswith(".m") else None
            if b is not None and (b in spatial or b in planar):
                fields = dst_s if b in spatial else dst_p
                for f in fields:
                    out[f"{b}.{f}"] = done[f"{b}.{f}"]
            continue
        out[k] = v
    return out


def _spatial(b: str, p: Mapping, source: str) -> dict:
    g = lambda f: p[f"{b}.{f}"]  # noqa: E731
    m = g("m")
    if source == "physical":
        cx, cy, cz = g("com_x"), g("com_y"), g("com_z")
        c2 = cx * cx + cy * cy + cz * cz
        return {
            f"{b}.m": m,
            f"{b}.mx": m * cx,
            f"{b}.my": m * cy,
            f"{b}.mz": m * cz,
            f"{b}.Ixx": g("Ixx") + m * (c2 - cx * cx),
            f"{b}.Ixy": g("Ixy") - m * cx * cy,
            f"{b}.Iyy": g("Iyy") + m * (c2 - cy * cy),
            f"{b}.Ixz": g("Ixz") - m * cx * cz,
            f"{b}.Iyz": g("Iyz") - m * cy * cz,
            f"{b}.Izz": g("Izz") + m * (c2 - cz * cz),
        }
    hx, hy, hz = g("mx"), g("my"), g("mz")
    inv = _inverse_mass(m)
    h2 = hx * hx + hy * hy + hz * hz
    return {
        f"{b}.m": m,
        f"{b}.com_x": hx * inv,
        f"{b}.com_y": hy * inv,
        f"{b}.com_z": hz * inv,
        f"{b}.Ixx": g("Ixx") - (h2 - hx * hx) * inv,
        f"{b}.Ixy": g("Ixy") + hx * hy * inv,
        f"{b}.Ixz": g("Ixz") + hx * hz * inv,
        f"{b}.Iyy": g("Iyy") - (h2 - hy * hy) * inv,
        f"{b}.Iyz": g("Iyz") + hy * hz * inv,
        f"{b}.Izz": g("Izz") - (h2 - hz * hz) * inv,
    }


def _planar(b: str, p: Mapping, source: str) -> dict:
    g = lambda f: p[f"{b}.{f}"]  # noqa: E731
    m = g("m")
    if source == "physical":
        cx, cy = g("com_x"), g("com_y")
        return {f"{b}.m": m, f"{b}.mx": m * cx, f"{b}.my": m * cy, f"{b}.Izz": g("Izz") + m * (cx * cx + cy * cy)}
    hx, hy = g("mx"), g("my")
    inv = _inverse_mass(m)
    return {
        f"{b}.m": m,
        f"{b}.com_x": hx * inv,
        f"{b}.com_y": hy * inv,
        f"{b}.Izz": g("Izz") - (hx * hx + hy * hy) * inv,
    }


def _inverse_mass(m):
    """``1/m``, and 0 for a massless body (Python arithmetic for plain numbers, ``jnp.where`` otherwise)."""
    if isinstance(m, (int, float, np.floating, np.integer)):
        return 0.0 if m == 0 else 1.0 / m
    safe = jnp.where(m == 0, 1.0, m)
    return jnp.where(m == 0, 0.0, 1.0 / safe)


def physical_to_standard(params: Mapping) -> dict:
    """Map a parameter dict from the physical to the standard inertial parametrisation.

    Every body whose physical fields are all present (``<b>.m, <b>.com_x, ... <b>.Izz``; planar:
    ``<b>.m, <b>.com_x, <b>.com_y, <b>.Izz``) is replaced by its standard fields (``<b>.m, <b>.mx,
    <b>.my, <b>.mz, <b>.Ixx, <b>.Ixy, <b>.Iyy, <b>.Ixz, <b>.Iyz, <b>.Izz``, inertia about the frame
    origin); other names pass through unchanged. See the module docstring for the formulas.

    Args:
        params: parameter values by name (floats, NumPy or JAX scalars, tracers).

    Returns:
        A new dict: each body's block in the standard order, at the place of its ``.m``.

    Raises:
        KeyError: never for a well-formed dict; a body is recognised only when all its fields are there.

    Example:
        >>> from jaxlag.bodies import physical_to_standard
        >>> p = {"arm.m": 2.0, "arm.com_x": 0.5, "arm.com_y": 0.0, "arm.Izz": 0.25, "j.damping": 0.3}
        >>> physical_to_standard(p)  # planar body: Izz about the frame = 0.25 + 2 * 0.5**2
        {'arm.m': 2.0, 'arm.mx': 1.0, 'arm.my': 0.0, 'arm.Izz': 0.75, 'j.damping': 0.3}
    """
    return _convert(params, "physical", "standard")


def standard_to_physical(params: Mapping) -> dict:
    """Map a parameter dict from the standard to the physical inertial parametrisation.

    The inverse of :func:`physical_to_standard`: ``c = h / m`` and ``I_C = I_O − (|h|² E − h hᵀ) / m``; a
    massless body gets ``c = 0`` and ``I_C = I_O``. Other names pass through unchanged.

    Args:
        params: parameter values by name, bodies in the standard fields (``<b>.m, <b>.mx, ...``).

    Returns:
        A new dict: each body's block in the physical order (``m, com_x, com_y, com_z, Ixx, Ixy, Ixz,
        Iyy, Iyz, Izz``; planar ``m, com_x, com_y, Izz``).

    Raises:
        KeyError: never for a well-formed dict; a body is recognised only when all its fields are there.

    Example:
        >>> from jaxlag.bodies import standard_to_physical
        >>> standard_to_physical({"arm.m": 2.0, "arm.mx": 1.0, "arm.my": 0.0, "arm.Izz": 0.75})
        {'arm.m': 2.0, 'arm.com_x': 0.5, 'arm.com_y': 0.0, 'arm.Izz': 0.25}
    """
    return _convert(params, "standard", "physical")
