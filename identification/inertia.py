"""Physically consistent inertia: the log-Cholesky parametrisation of a body's pseudo-inertia.

Contract
--------
A rigid body's ten inertial parameters (mass ``m``, centre of mass ``c``, inertia ``Ī`` about the COM)
are *physically consistent* (some mass distribution has them) exactly when the 4×4 pseudo-inertia

    J = [[Σ, h], [hᵀ, m]],   Σ = ∫ r rᵀ dm = ½ tr(I) 1 − I,   h = m c   (about the body frame's origin)

is positive definite: then ``m > 0``, ``Ī ≻ 0`` and the principal moments of ``Ī`` satisfy the triangle
inequalities ``J_i < J_j + J_k``. Rucker & Wensing ("Smooth parameterization of rigid-body inertia",
IEEE RA-L 7(2), 2022) write ``J = U Uᵀ`` with

    U = e^α [[e^{d1}, s12, s13, t1],
             [0,      e^{d2}, s23, t2],
             [0,      0,      e^{d3}, t3],
             [0,      0,      0,      1 ]],     θ = (α, d1, d2, d3, s12, s23, s13, t1, t2, t3) ∈ R¹⁰,

so every θ gives a physical body and every physical body (with strict inequalities) has one θ. Here
``m = e^{2α}``, ``c = t``, and ``Σ_c = m U₃ U₃ᵀ`` (``U₃`` the upper-left 3×3 block without ``e^α``) is the
second moment about the COM, ``Ī = tr(Σ_c) 1 − Σ_c``. The inverse map takes the upper-lower Cholesky
factor of ``Σ_c / m`` (``E S E = L Lᵀ`` with the exchange matrix ``E``, ``U₃ = E L E``).

**Planar bodies** (motion in the x–y plane: ``m, c_x, c_y, I_zz``): ``θ = (α, d, t1, t2)`` with
``m = e^{2α}``, ``c = (t1, t2)``, ``Ī_zz = m e^{2d}`` (``e^d`` is the radius of gyration about the COM):
the reduced log-Cholesky factor of the planar pseudo-inertia with an isotropic in-plane second moment,
so ``m > 0`` and ``Ī_zz > 0``.

**Conventions** of the parameter vectors (both for spatial and planar bodies):

* ``"physical"``: ``(m, com_x, com_y, com_z, Ixx, Iyy, Izz, Ixy, Ixz, Iyz)`` with the inertia about the
  COM (planar: ``(m, com_x, com_y, Izz)``);
* ``"standard"``: ``(m, mx, my, mz, Ixx, Iyy, Izz, Ixy, Ixz, Iyz)`` with the first moments ``m·c`` and
  the inertia about the body frame's origin (planar: ``(m, mx, my, Izz)``): the parameters in which the
  dynamics is linear (:mod:`identification.base_parameters`).

``Ixy, Ixz, Iyz`` are the off-diagonal *entries of the inertia matrix* (URDF's ``ixy``; ``Ixy = −∫xy dm``).
The two conventions are related by the parallel-axis theorem ``I_O = Ī + m (|c|² 1 − c cᵀ)``.

Fitting with it
---------------
:func:`consistent` returns a reparametrised :class:`jaxlag.LagrangianSystem`: each listed body's ten (or
four) parameters are replaced by ``<body>.lc_alpha, <body>.lc_d1, ...`` (defaults: the θ of the system's
defaults) and the original parameters are computed inside the user functions, so :func:`identification.fit`,
:func:`~identification.fit_batch` and :func:`~identification.equation_error.fit_equation_error` fit it
unchanged and every estimate is physical. :func:`to_physical` maps a result back: estimates, covariance
(delta method, ``G Σ_θ Gᵀ`` with ``G`` = :func:`jacobian`) and standard errors in the original parameters.
The map is nonlinear, so the residual is no longer linear in θ: equation error uses Levenberg–Marquardt;
warm-start it from the θ of a linear (base-parameter or unconstrained) fit projected onto the physical
set, or from the defaults.

Example
-------
>>> import numpy as np
>>> from identification import inertia
>>> rod = [2.0, 0.1, 0.0, 0.0, 0.02, 0.17, 0.17, 0.0, 0.0, 0.0]   # m, com, Ī about the COM
>>> theta = inertia.to_theta(rod)
>>> bool(np.allclose(inertia.from_theta(theta), rod, rtol=1e-12, atol=1e-15))
True
>>> inertia.violations([1.0, 0, 0, 0, 0.1, 0.1, 0.3, 0, 0, 0])   # Izz > Ixx + Iyy
['the principal moments about the COM [0.1 0.1 0.3] break the triangle inequality (J_i < J_j + J_k)']
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxlag.system import LagrangianSystem, PointForce

from .equation_error import EquationErrorData

__all__ = [
    "ROLES",
    "THETA",
    "PhysicalEstimates",
    "from_theta",
    "to_theta",
    "jacobian",
    "violations",
    "consistent",
    "physical_params",
    "to_physical",
]

#: the parameter roles of each kind and convention, in the order of the parameter vectors
ROLES = {
    ("spatial", "physical"): ("m", "com_x", "com_y", "com_z", "Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz"),
    ("spatial", "standard"): ("m", "mx", "my", "mz", "Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz"),
    ("planar", "physical"): ("m", "com_x", "com_y", "Izz"),
    ("planar", "standard"): ("m", "mx", "my", "Izz"),
}
#: the names of the log-Cholesky coordinates θ (parameters ``<body>.lc_<name>`` of :func:`consistent`)
THETA = {
    "spatial": ("alpha", "d1", "d2", "d3", "s12", "s23", "s13", "t1", "t2", "t3"),
    "planar": ("alpha", "d", "t1", "t2"),
}
_UNITS = {"alpha": "1 (m = exp(2 alpha) kg)", "d": "1 (log m)", "s": "m", "t": "m"}


def _kind(n: int, what: str) -> str:
    if n == 10:
        return "spatial"
    if n == 4:
        return "planar"
    raise ValueError(f"{what} must have 10 entries (a spatial body) or 4 (a planar body), got {n}")


def _check_convention(convention):
    if convention not in ("physical", "standard"):
        raise ValueError(f"convention must be 'physical' or 'standard', got {convention!r}")


def _from_theta(theta, kind: str, convention: str):
    """θ -> the parameter vector (traceable jnp; leading batch axes allowed)."""
    theta = jnp.asarray(theta, dtype=jnp.float64)
    th = [theta[..., i] for i in range(theta.shape[-1])]
    m = jnp.exp(2.0 * th[0])
    if kind == "planar":
        t1, t2 = th[2], th[3]
        Ibar = m * jnp.exp(2.0 * th[1])
        if convention == "physical":
            return jnp.stack([m, t1, t2, Ibar], axis=-1)
        return jnp.stack([m, m * t1, m * t2, Ibar + m * (t1**2 + t2**2)], axis=-1)
    d1, d2, d3, s12, s23, s13 = th[1:7]
    t = theta[..., 7:10]
    z = jnp.zeros_like(d1)
    U = jnp.stack(
        [
            jnp.stack([jnp.exp(d1), s12, s13], -1),
            jnp.stack([z, jnp.exp(d2), s23], -1),
            jnp.stack([z, z, jnp.exp(d3)], -1),
        ],
        -2,
    )
    Sc = m[..., None, None] * (U @ jnp.swapaxes(U, -1, -2))
    eye = jnp.broadcast_to(jnp.eye(3), Sc.shape)
    Ibar = jnp.trace(Sc, axis1=-2, axis2=-1)[..., None, None] * eye - Sc
    if convention == "standard":
        tt = jnp.sum(t * t, axis=-1)
        Ibar = Ibar + m[..., None, None] * (tt[..., None, None] * eye - t[..., :, None] * t[..., None, :])
        t = m[..., None] * t
    return jnp.stack(
        [m, t[..., 0], t[..., 1], t[..., 2]]
        + [Ibar[..., 0, 0], Ibar[..., 1, 1], Ibar[..., 2, 2], Ibar[..., 0, 1], Ibar[..., 0, 2], Ibar[..., 1, 2]],
        axis=-1,
    )


def from_theta(theta, convention: str = "physical"):
    """The inertial parameters of a log-Cholesky vector θ (traceable: works under ``jit``, ``grad``, ``vmap``).

    Args:
        theta: ``(10,)`` (spatial body) or ``(4,)`` (planar body) log-Cholesky coordinates (module docstring),
            or a batch ``(..., 10)`` / ``(..., 4)``.
        convention: ``"physical"`` (mass, COM, inertia about the COM) or ``"standard"`` (mass, first moments,
            inertia about the frame origin); the vector orders are :data:`ROLES`.

    Returns:
        The ``(10,)`` or ``(4,)`` parameter vector (``(..., 10)`` / ``(..., 4)`` for a batch), a JAX array.

    Raises:
        ValueError: ``theta`` of another length, or an unknown ``convention``.

    Example:
        >>> import numpy as np
        >>> from identification.inertia import from_theta
        >>> np.asarray(from_theta([0.0, np.log(0.1), 0.2, 0.0])).round(12).tolist()   # planar: m=1, ρ=0.1
        [1.0, 0.2, 0.0, 0.01]
        >>> np.asarray(from_theta([0.0, np.log(0.1), 0.2, 0.0], "standard")).round(12).tolist()
        [1.0, 0.2, 0.0, 0.05]
    """
    _check_convention(convention)
    n = int(np.shape(theta)[-1]) if np.ndim(theta) else 0
    return _from_theta(theta, _kind(n, "theta"), convention)


def _com_values(values, kind: str, convention: str):
    """``(m, c, Ī)`` in NumPy from a parameter vector of either convention (Ī (3, 3) or a scalar)."""
    v = np.asarray(values, dtype=float)
    m = v[0]
    if kind == "planar":
        first, Izz = v[1:3], v[3]
        c = first / m if convention == "standard" else first
        Ibar = Izz - m * (c @ c) if convention == "standard" else Izz
        return m, c, Ibar
    first = v[1:4]
    Ixx, Iyy, Izz, Ixy, Ixz, Iyz = v[4:10]
    I = np.array([[Ixx, Ixy, Ixz], [Ixy, Iyy, Iyz], [Ixz, Iyz, Izz]])
    c = first / m if convention == "standard" else first
    Ibar = I - m * ((c @ c) * np.eye(3) - np.outer(c, c)) if convention == "standard" else I
    return m, c, Ibar


def violations(values, convention: str = "physical", tol: float = 0.0) -> list[str]:
    """The physical-consistency conditions a parameter vector breaks (empty when it is physical).

    Conditions: finite values; ``m > tol``; ``Ī`` about the COM positive definite (eigenvalues ``> tol``);
    and, for a spatial body, the triangle inequalities of its principal moments, ``J_i < J_j + J_k``
    (``Σ_c = ½ tr(Ī) 1 − Ī`` positive definite, eigenvalues ``> tol``). A body on the boundary (a point, a
    rod or a lamina) breaks the strict inequalities: the log-Cholesky map needs them.

    Args:
        values: the ``(10,)`` or ``(4,)`` parameter vector (order :data:`ROLES`).
        convention: ``"physical"`` or ``"standard"`` (module docstring).
        tol: the margin the strict inequalities must exceed (default 0).

    Returns:
        A list of messages, one per broken condition.

    Raises:
        ValueError: ``values`` of another length, or an unknown ``convention``.

    Example:
        >>> from identification.inertia import violations
        >>> violations([0.5, 0.1, 0.0, 0.01], "standard")       # planar: Ī = 0.01 − 0.5·0.2² < 0
        ['the inertia about the COM is not positive: Izz = -0.01']
        >>> violations([0.5, 0.1, 0.0, 0.03], "standard")
        []
    """
    _check_convention(convention)
    v = np.asarray(values, dtype=float).reshape(-1)
    kind = _kind(v.size, "values")
    if not np.all(np.isfinite(v)):
        return ["the values are not all finite"]
    out = []
    if not v[0] > tol:
        return [f"the mass is not positive: m = {v[0]:.6g}"]
    m, c, Ibar = _com_values(v, kind, convention)
    if kind == "planar":
        if not Ibar > tol:
            out.append(f"the inertia about the COM is not positive: Izz = {Ibar:.3g}")
        return out
    ev = np.linalg.eigvalsh(Ibar)
    if not ev[0] > tol:
        out.append(
            f"the inertia about the COM is not positive definite: eigenvalues {np.array2string(ev, precision=4)}"
        )
    sc = np.linalg.eigvalsh(0.5 * np.trace(Ibar) * np.eye(3) - Ibar)
    if not sc[0] > tol:
        out.append(
            f"the principal moments about the COM {np.array2string(ev, precision=4)} break the triangle "
            "inequality (J_i < J_j + J_k)"
        )
    return out


def to_theta(values, convention: str = "physical") -> np.ndarray:
    """The log-Cholesky coordinates θ of a physically consistent parameter vector (inverse of :func:`from_theta`).

    Args:
        values: the ``(10,)`` or ``(4,)`` parameter vector (order :data:`ROLES`).
        convention: ``"physical"`` or ``"standard"`` (module docstring).

    Returns:
        ``(10,)`` or ``(4,)`` NumPy array θ.

    Raises:
        ValueError: the values are not physically consistent (the message lists the broken conditions,
            :func:`violations`), of another length, or an unknown ``convention``.

    Example:
        >>> import numpy as np
        >>> from identification.inertia import to_theta
        >>> to_theta([1.0, 0.2, 0.0, 0.01]).round(12).tolist()            # planar: α = 0, d = log 0.1
        [0.0, -2.302585092994, 0.2, 0.0]
    """
    bad = violations(values, convention)
    if bad:
        raise ValueError("to_theta: not a physically consistent body: " + "; ".join(bad))
    v = np.asarray(values, dtype=float).reshape(-1)
    kind = _kind(v.size, "values")
    m, c, Ibar = _com_values(v, kind, convention)
    alpha = 0.5 * np.log(m)
    if kind == "planar":
        return np.array([alpha, 0.5 * np.log(Ibar / m), c[0], c[1]])
    S = (0.5 * np.trace(Ibar) * np.eye(3) - Ibar) / m
    E = np.eye(3)[::-1]
    L = np.linalg.cholesky(E @ S @ E)
    U = E @ L @ E
    return np.array([alpha, np.log(U[0, 0]), np.log(U[1, 1]), np.log(U[2, 2]), U[0, 1], U[1, 2], U[0, 2], *c])


def jacobian(theta, convention: str = "physical") -> np.ndarray:
    """``∂values/∂θ`` of :func:`from_theta` (autodiff), for the delta method ``Σ_values = G Σ_θ Gᵀ``.

    Args:
        theta: ``(10,)`` or ``(4,)`` log-Cholesky coordinates.
        convention: ``"physical"`` or ``"standard"``.

    Returns:
        ``(10, 10)`` or ``(4, 4)`` NumPy array, rows the parameters (order :data:`ROLES`), columns θ.

    Raises:
        ValueError: ``theta`` of another length, or an unknown ``convention``.

    Example:
        >>> from identification.inertia import jacobian
        >>> jacobian([0.0, 0.0, 0.3, 0.0]).round(12).tolist()[0]     # ∂m/∂θ: m = exp(2α)
        [2.0, 0.0, 0.0, 0.0]
    """
    _check_convention(convention)
    th = np.asarray(theta, dtype=float).reshape(-1)
    kind = _kind(th.size, "theta")
    return np.asarray(jax.jacfwd(lambda x: _from_theta(x, kind, convention))(jnp.asarray(th)))


# ---------------------------------------------------------------------- reparametrised systems
def _expand(p, spec):
    """The original system's parameters from the reparametrised ones (traceable)."""
    out = dict(p)
    for _body, kind, convention, tnames, pnames in spec:
        th = jnp.stack([jnp.asarray(out.pop(n), dtype=jnp.float64) for n in tnames])
        vals = _from_theta(th, kind, convention)
        for i, n in enumerate(pnames):
            out[n] = vals[i]
    return out


def _wrap_qqd(fn, spec):
    return lambda q, qd, p: fn(q, qd, _expand(p, spec))


def _wrap_q(fn, spec):
    return lambda q, p: fn(q, _expand(p, spec))


def _wrap_t(fn, spec):
    return lambda t, q, qd, p, u: fn(t, q, qd, _expand(p, spec), u)


def _detect(system, body, given):
    """``(kind, convention, {role: parameter name})`` of one body."""
    names = set(system.parameter_names)
    if isinstance(given, Mapping):
        roles = dict(given)
        for key, r in ROLES.items():
            if set(roles) == set(r):
                missing = [v for v in roles.values() if v not in names]
                if missing:
                    raise ValueError(f"consistent: body {body!r}: {missing} are not parameters of {system.name}")
                return key[0], key[1], roles
        raise ValueError(
            f"consistent: body {body!r}: the roles {sorted(roles)} are none of the sets "
            + "; ".join(f"{k[0]} {k[1]}: {list(v)}" for k, v in ROLES.items())
        )
    if given not in (None, "auto"):
        raise TypeError(f"consistent: body {body!r}: give 'auto' or a mapping role -> parameter name, got {given!r}")
    for key, r in ROLES.items():
        if all(f"{body}.{role}" in names for role in r):
            return key[0], key[1], {role: f"{body}.{role}" for role in r}
    have = sorted(k for k in names if k.startswith(f"{body}."))
    raise ValueError(
        f"consistent: {system.name} has no complete set of inertial parameters '{body}.<role>' for body "
        f"{body!r} (it has {have}); the role sets are "
        + "; ".join(f"{k[0]} {k[1]}: {list(v)}" for k, v in ROLES.items())
        + "; or give bodies={body: {role: parameter name}}"
    )


def consistent(system, bodies, *, prefix: str = "lc_") -> LagrangianSystem:
    """A reparametrised system in which the listed bodies' inertias are physical by construction.

    Each body's parameters (the roles of :data:`ROLES`) are replaced by the log-Cholesky coordinates
    ``<body>.<prefix><name>`` (``name`` in :data:`THETA`), computed back inside every user function
    (``kinetic``, ``potential``, ``lagrangian``, ``dissipation``, point forces, ``generalized_forces``,
    constraints). Everything else (coordinates, inputs, other parameters, units, metadata) is kept;
    ``metadata["consistent_inertia"]`` records the map for :func:`to_physical` and :func:`physical_params`.

    Args:
        system: the :class:`jaxlag.LagrangianSystem`.
        bodies: the bodies: a sequence of names whose parameters are ``<body>.m``, ``<body>.com_x`` ... or
            ``<body>.mx`` ... (as :mod:`jaxlag.bodies` names them; kind and convention detected), or a
            mapping ``{body: "auto" | {role: parameter name}}`` for other names, e.g.
            ``{"link2": {"m": "m2", "mx": "mx2", "my": "my2", "Izz": "I2"}}`` (planar standard).
        prefix: the prefix of the θ names after ``<body>.``.

    Returns:
        The new :class:`jaxlag.LagrangianSystem` (name ``"<name> (log-Cholesky)"``); its defaults are the θ
        of the original defaults (when the system declares defaults).

    Raises:
        ValueError: a body's parameters are incomplete, claimed twice, or unknown; a θ name collides with an
            existing parameter; or a body's defaults are not physically consistent (the message says which
            condition fails).
        TypeError: ``system`` is not a LagrangianSystem or ``bodies`` has the wrong type.

    Example:
        >>> import jax.numpy as jnp, jaxlag, identification as idf
        >>> pend = jaxlag.LagrangianSystem(         # a planar body on a pin: T = ½ I_O θ̇², V = −g (m·c_x) cos θ
        ...     kinetic=lambda q, qd, p: 0.5 * p["I"] * qd[0] ** 2,
        ...     potential=lambda q, p: -9.81 * (p["mx"] * jnp.cos(q[0]) - p["my"] * jnp.sin(q[0])),
        ...     coordinates=("theta",), parameters={"m": 1.0, "mx": 0.5, "my": 0.0, "I": 0.3})
        >>> lc = idf.inertia.consistent(pend, {"bob": {"m": "m", "mx": "mx", "my": "my", "Izz": "I"}})
        >>> lc.parameter_names
        ('bob.lc_alpha', 'bob.lc_d', 'bob.lc_t1', 'bob.lc_t2')
        >>> q, qd = jnp.array([0.3]), jnp.array([0.0])
        >>> bool(jnp.allclose(lc.accelerations(0.0, q, qd, lc.defaults), pend.accelerations(0.0, q, qd, pend.defaults)))
        True
    """
    if not isinstance(system, LagrangianSystem):
        raise TypeError(f"consistent needs a jaxlag.LagrangianSystem, got {type(system).__name__}")
    if isinstance(bodies, str) or not isinstance(bodies, (Mapping, Sequence)) or not bodies:
        raise TypeError("consistent: bodies must be a non-empty sequence of body names or a mapping body -> roles")
    items = list(bodies.items()) if isinstance(bodies, Mapping) else [(b, "auto") for b in bodies]
    spec, owner = [], {}
    names = system.parameter_names
    for body, given in items:
        kind, convention, roles = _detect(system, body, given)
        pnames = tuple(roles[r] for r in ROLES[(kind, convention)])
        for n in pnames:
            if n in owner:
                raise ValueError(f"consistent: parameter {n!r} is claimed by bodies {owner[n]!r} and {body!r}")
            owner[n] = body
        tnames = tuple(f"{body}.{prefix}{t}" for t in THETA[kind])
        clash = [t for t in tnames if t in names]
        if clash:
            raise ValueError(f"consistent: the new names {clash} are parameters of {system.name} already; use prefix=")
        spec.append((str(body), kind, convention, tnames, pnames))
    spec = tuple(spec)
    by_body = {s[0]: s for s in spec}
    order = []
    for k in names:
        if k in owner:
            s = by_body[owner[k]]
            if s[3][0] not in order:
                order.extend(s[3])
        else:
            order.append(k)
    if isinstance(system.parameters, Mapping):
        d = system.defaults
        new = {}
        for s in spec:
            try:
                th = to_theta([d[n] for n in s[4]], s[2])
            except ValueError as e:
                raise ValueError(
                    f"consistent: the defaults of body {s[0]!r} ({dict((n, d[n]) for n in s[4])}) are not physical: "
                    f"{str(e).split(': ', 2)[-1]}; build the system with physical defaults"
                ) from None
            new.update(zip(s[3], th.tolist(), strict=True))
        parameters = {k: (new[k] if k in new else d[k]) for k in order}
    else:
        parameters = tuple(order)
    units = {k: v for k, v in system.units.items() if k not in owner}
    for s in spec:
        for tn, t in zip(s[3], THETA[s[1]], strict=True):
            units[tn] = _UNITS["alpha" if t == "alpha" else t[0]]
    w2 = lambda f: None if f is None else _wrap_qqd(f, spec)  # noqa: E731
    kwargs: dict[str, Any] = dict(
        kinetic=w2(system.kinetic),
        potential=None if system.potential is None else _wrap_q(system.potential, spec),
        lagrangian=w2(system.lagrangian),
        dissipation=w2(system.dissipation),
        forces=tuple(
            PointForce(point=_wrap_q(f.point, spec), force=_wrap_t(f.force, spec), name=f.name) for f in system.forces
        ),
        generalized_forces=None if system.generalized_forces is None else _wrap_t(system.generalized_forces, spec),
        coordinates=system.coordinates,
        inputs=system.inputs,
        parameters=parameters,
        name=f"{system.name} (log-Cholesky)",
        units=units,
        metadata={**system.metadata, "consistent_inertia": spec},
    )
    c = getattr(system, "constraints", None)
    if c is not None:
        kwargs["constraints"] = (
            dataclasses.replace(c, phi=_wrap_q(c.phi, spec)) if hasattr(c, "phi") else _wrap_q(c, spec)
        )
    return LagrangianSystem(**kwargs)


def _spec(system, caller):
    spec = system.metadata.get("consistent_inertia") if isinstance(system, LagrangianSystem) else None
    if spec is None:
        raise ValueError(f"{caller}: the system was not made by identification.inertia.consistent")
    return spec


def physical_params(system, params: Mapping[str, float]) -> dict[str, float]:
    """The original system's parameters from the reparametrised ones (θ of each body -> its inertial parameters).

    Args:
        system: a system made by :func:`consistent`.
        params: values of every parameter of ``system`` (e.g. ``{**result.fixed, **result.params}``).

    Returns:
        ``{name: value}`` of the original system's parameters.

    Raises:
        ValueError: ``system`` was not made by :func:`consistent`, or a θ value is missing.

    Example:
        >>> import jax.numpy as jnp, jaxlag, identification as idf
        >>> pend = jaxlag.LagrangianSystem(kinetic=lambda q, qd, p: 0.5 * p["I"] * qd[0] ** 2,
        ...     potential=lambda q, p: -9.81 * (p["mx"] * jnp.cos(q[0]) - p["my"] * jnp.sin(q[0])),
        ...     coordinates=("theta",), parameters={"m": 1.0, "mx": 0.5, "my": 0.0, "I": 0.3})
        >>> lc = idf.inertia.consistent(pend, {"bob": {"m": "m", "mx": "mx", "my": "my", "Izz": "I"}})
        >>> {k: round(v, 12) for k, v in idf.inertia.physical_params(lc, lc.defaults).items()}
        {'m': 1.0, 'mx': 0.5, 'my': 0.0, 'I': 0.3}
    """
    spec = _spec(system, "physical_params")
    missing = [n for s in spec for n in s[3] if n not in params]
    if missing:
        raise ValueError(f"physical_params: params lack {missing}")
    out = {k: float(v) for k, v in params.items()}
    for _b, kind, conv, tnames, pnames in spec:
        vals = np.asarray(_from_theta(np.array([out.pop(n) for n in tnames]), kind, conv))
        out.update(zip(pnames, vals.tolist(), strict=True))
    return out


@dataclass(eq=False)
class PhysicalEstimates:
    """Estimates of a log-Cholesky fit in the original parameters (from :func:`to_physical`).

    Attributes:
        params: every parameter of the original system (estimates and fixed values), ``{name: value}``.
        free: the original parameters that are estimated: the free non-θ parameters and every inertial
            parameter of a body with a free θ, in the order of ``covariance``.
        covariance: ``(k, k)`` covariance of ``free`` by the delta method, ``G Σ Gᵀ``.
        stderr: ``{name: standard error}`` of the names in ``free``.
        correlation: the corresponding correlation matrix.
        bodies: per body, ``{"mass": m, "com": c, "inertia_com": Ī (3×3 or scalar), "principal": moments,
            "physical": bool}`` (always physical, by construction; reported so it can be checked).

    Example:
        >>> import jax.numpy as jnp, jaxlag, identification as idf
        >>> pend = jaxlag.LagrangianSystem(kinetic=lambda q, qd, p: 0.5 * p["I"] * qd[0] ** 2,
        ...     potential=lambda q, p: -9.81 * (p["mx"] * jnp.cos(q[0]) - p["my"] * jnp.sin(q[0])),
        ...     coordinates=("theta",), parameters={"m": 1.0, "mx": 0.5, "my": 0.0, "I": 0.3})
        >>> lc = idf.inertia.consistent(pend, {"bob": {"m": "m", "mx": "mx", "my": "my", "Izz": "I"}})
        >>> est = idf.inertia.to_physical({"bob.lc_alpha": 0.0}, lc, covariance=[[0.01]])  # only α free
        >>> est.free, round(est.stderr["m"], 12)              # m = exp(2α): se = 2·0.1
        (('m', 'mx', 'my', 'I'), 0.2)
    """

    params: dict[str, float]
    free: tuple[str, ...]
    covariance: np.ndarray
    stderr: dict[str, float]
    correlation: np.ndarray
    bodies: dict[str, dict[str, Any]] = field(default_factory=dict)


def _ee_jacobian(system, values, free, data, weights):
    """``(J, r)``: the weighted equation-error residual over ``data`` at ``values`` and its Jacobian over ``free``."""
    ds = [data] if isinstance(data, EquationErrorData) else list(data)
    if not ds or not all(isinstance(d, EquationErrorData) for d in ds):
        raise TypeError("to_physical: data must be an EquationErrorData or a list of them")
    cat = lambda nm: jnp.asarray(np.concatenate([getattr(d, nm) for d in ds], axis=0))  # noqa: E731
    t, q, qd, qdd, u = (cat(nm) for nm in ("t", "q", "qd", "qdd", "u"))
    n = system.n
    w = jnp.ones(n) if weights is None else jnp.broadcast_to(jnp.asarray(weights, dtype=float), (n,))
    fixed = {k: jnp.asarray(v) for k, v in values.items() if k not in free}

    def r(pv):
        params = {**fixed, **{k: pv[i] for i, k in enumerate(free)}}

        def one(t_, q_, qd_, qdd_, u_):
            M, f = system.mass_matrix_and_forcing(t_, q_, qd_, params, u_)
            return M @ qdd_ - f

        return (jax.vmap(one)(t, q, qd, qdd, u) * w[None, :]).ravel()

    p0 = jnp.asarray([values[k] for k in free])
    J, res = jax.jit(lambda p: (jax.jacfwd(r)(p), r(p)))(p0)
    return np.asarray(J), np.asarray(res)


def _gn_covariance(J, res, rtol=1e-10):
    """``σ² (JᵀJ)⁻¹`` by the SVD, ``σ² = ‖r‖² / (m − p)``; a parameter in a direction with ``σ_i ≤ rtol σ_max``
    gets an infinite variance (NaN covariances with the others)."""
    dof = res.size - J.shape[1]
    if dof <= 0:
        raise ValueError(f"to_physical: {res.size} residuals in data for {J.shape[1]} free parameters")
    s2 = float(res @ res) / dof
    _, S, Vt = np.linalg.svd(J, full_matrices=False)
    good = S > rtol * max(S[0], 1e-300)
    V = Vt.T
    cov = s2 * (V[:, good] / S[good] ** 2) @ V[:, good].T
    bad = np.any(np.abs(V[:, ~good]) > 1e-6, axis=1)
    cov[bad, :] = np.nan
    cov[:, bad] = np.nan
    cov[bad, bad] = np.inf
    return cov


def to_physical(result, system, *, covariance=None, data=None, weights=None) -> PhysicalEstimates:
    """Estimates, covariance and standard errors of a fit of a :func:`consistent` system in the original parameters.

    With a covariance ``Σ`` over the fit's free parameters (the result's, or ``covariance=``) it is propagated
    by the delta method, ``Σ_phys = G Σ Gᵀ`` with ``G`` the Jacobian of the map from the free parameters (θ and
    the others) to the original ones (:func:`jacobian` per body). With ``data`` (an equation-error fit) the
    Gauss–Newton covariance is formed in the original parameters directly, ``σ² (J_physᵀ J_phys)⁻¹`` with
    ``J_phys = J_θ G⁻¹`` (columns of ``G`` scaled to unit norm first): the same where ``G`` is well conditioned,
    and still finite for an estimate at the edge of the physical set (``Ī → 0``, ``d → −∞``), where the θ
    covariance is degenerate. (When only some θ of a body are free, ``G`` is not square and the θ covariance
    is propagated.) A parameter the data do not determine gets an infinite standard error.

    Args:
        result: a :class:`~identification.FitResult` (its ``covariance`` is used), an
            :class:`~identification.equation_error.EquationErrorResult` (give ``data``: it reports no
            covariance), or a plain ``{name: value}`` dict of the free parameters (give ``covariance``).
        system: the system made by :func:`consistent` that was fitted.
        covariance: ``(p, p)`` covariance over the result's free parameters, instead of the result's own.
        data: the :class:`~identification.equation_error.EquationErrorData` (or list) of an equation-error
            fit: the Gauss–Newton covariance of its residual at the estimate is used (as above).
        weights: the per-coordinate weights of that equation-error fit (default 1).

    Returns:
        A :class:`PhysicalEstimates`.

    Raises:
        ValueError: ``system`` was not made by :func:`consistent`; no covariance available (the message says
            what to pass); a covariance of the wrong shape; parameter values missing; fewer residuals than
            free parameters in ``data``.
        TypeError: ``data`` is not equation-error data.

    Example:
        >>> import jax.numpy as jnp, jaxlag, identification as idf
        >>> pend = jaxlag.LagrangianSystem(kinetic=lambda q, qd, p: 0.5 * p["I"] * qd[0] ** 2,
        ...     potential=lambda q, p: -9.81 * (p["mx"] * jnp.cos(q[0]) - p["my"] * jnp.sin(q[0])),
        ...     coordinates=("theta",), parameters={"m": 1.0, "mx": 0.5, "my": 0.0, "I": 0.3})
        >>> lc = idf.inertia.consistent(pend, {"bob": {"m": "m", "mx": "mx", "my": "my", "Izz": "I"}})
        >>> est = idf.inertia.to_physical(lc.defaults, lc, covariance=1e-4 * jnp.eye(4))
        >>> round(est.params["I"], 12), est.bodies["bob"]["physical"]
        (0.3, True)
    """
    spec = _spec(system, "to_physical")
    if isinstance(result, Mapping):
        free = tuple(result)
        values = {**system.defaults, **{k: float(v) for k, v in result.items()}}
        cov = None
    else:
        free = tuple(result.free)
        values = {
            **system.defaults,
            **dict(getattr(result, "fixed", {})),
            **{k: float(v) for k, v in result.params.items()},
        }
        cov = getattr(result, "covariance", None)
    missing = [k for k in system.parameter_names if k not in values]
    if missing:
        raise ValueError(f"to_physical: no values for {missing}")
    theta_of = {n: s for s in spec for n in s[3]}
    col = {k: i for i, k in enumerate(free)}
    out_free: list[str] = []
    rows: list[np.ndarray] = []
    for k in free:
        if k not in theta_of:
            out_free.append(k)
            r = np.zeros(len(free))
            r[col[k]] = 1.0
            rows.append(r)
    bodies = {}
    phys = physical_params(system, values)
    for body, kind, conv, tnames, pnames in spec:
        th = np.array([values[n] for n in tnames])
        m, c, Ibar = _com_values([phys[n] for n in pnames], kind, conv)
        principal = np.linalg.eigvalsh(Ibar) if kind == "spatial" else np.array([Ibar])
        bodies[body] = {
            "mass": float(m),
            "com": np.asarray(c),
            "inertia_com": Ibar,
            "principal": principal,
            "physical": not violations([phys[n] for n in pnames], conv),
        }
        if not any(n in col for n in tnames):
            continue
        G = jacobian(th, conv)
        for i, pn in enumerate(pnames):
            r = np.zeros(len(free))
            for j, tn in enumerate(tnames):
                if tn in col:
                    r[col[tn]] = G[i, j]
            out_free.append(pn)
            rows.append(r)
    Gfull = np.array(rows).reshape(len(rows), len(free))
    if covariance is not None:
        cov = np.asarray(covariance, dtype=float)
    elif data is not None:
        J, res = _ee_jacobian(system, values, free, data, weights)
        if Gfull.shape[0] == Gfull.shape[1]:
            sc = np.maximum(np.linalg.norm(Gfull, axis=0), 1e-300)
            J_phys = np.linalg.solve((Gfull / sc).T, (J / sc).T).T  # J_θ = J_phys G
            cov_p = _gn_covariance(J_phys, res)
            return _estimates(phys, out_free, cov_p, bodies)
        cov = _gn_covariance(J, res)
    if cov is None:
        raise ValueError(
            f"to_physical: {type(result).__name__} carries no covariance; pass data= (the equation-error data of "
            "the fit) or covariance= (over the result's free parameters)"
        )
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (len(free), len(free)):
        raise ValueError(
            f"to_physical: covariance must be ({len(free)}, {len(free)}) over {list(free)}, got {cov.shape}"
        )
    return _estimates(phys, out_free, Gfull @ cov @ Gfull.T, bodies)


def _estimates(phys, out_free, cov_p, bodies):
    se = np.sqrt(np.clip(np.diag(cov_p), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov_p / np.outer(se, se)
    return PhysicalEstimates(
        params=phys,
        free=tuple(out_free),
        covariance=cov_p,
        stderr=dict(zip(out_free, se.tolist(), strict=True)),
        correlation=corr,
        bodies=bodies,
    )
