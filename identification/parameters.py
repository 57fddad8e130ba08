"""Free/fixed parameter split, and transforms that keep estimates physical.

Contract
--------
:class:`ParameterSpec` is a static (hashable) description: the ordered free names, the fixed names,
and each free parameter's transform. ``to_z(values) -> z`` maps physical values to the unconstrained
vector ``z`` the optimizers see; ``params(z, fixed_values) -> params dict`` maps back. Transforms:

:class:`~identification.transforms.Log` for positive parameters (``p = exp(z)``; ``∂p/∂z = p``, so the
Jacobian in ``z`` is the *relative* sensitivity, which is exactly the scaling identifiability needs),
:class:`~identification.transforms.Bounded` on ``(lo, hi)`` and :class:`~identification.transforms.Identity`.

Confidence intervals are formed on ``z`` and mapped back, so a positive parameter's interval stays
positive; standard errors are given in physical units by the delta method.

:func:`make_spec` checks names and raises a ``ValueError`` that lists the valid names for a typo, a
parameter neither free nor fixed, or a non-positive guess for a positive parameter.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from .transforms import Identity, Log, Transform, as_transform

__all__ = ["ParameterSpec", "make_spec"]


@dataclass(frozen=True)
class ParameterSpec:
    """The static split of a system's parameters: ordered ``free`` names, ``fixed`` names, and one
    :class:`~identification.transforms.Transform` per free parameter."""

    free: tuple[str, ...]
    fixed: tuple[str, ...]
    transforms: tuple[Transform, ...]

    @property
    def n_free(self) -> int:
        return len(self.free)

    @property
    def transform_names(self) -> dict[str, str]:
        """``{name: transform name}`` (``"log"``, ``"bounded"``, ``"none"``), as results record them."""
        return {k: t.name for k, t in zip(self.free, self.transforms, strict=True)}

    def to_z(self, values: Mapping[str, float]) -> np.ndarray:
        return np.asarray(
            [t.to_z(float(values[k])) for k, t in zip(self.free, self.transforms, strict=True)], dtype=float
        )

    def from_z(self, z):
        """Physical values of the free parameters (a JAX function of ``z``; NumPy for a NumPy ``z``)."""
        return {k: t.from_z(z[..., i]) for i, (k, t) in enumerate(zip(self.free, self.transforms, strict=True))}

    def dp_dz(self, z):
        """Diagonal of ``∂p/∂z`` (NumPy for a NumPy ``z``)."""
        xp = np if isinstance(z, np.ndarray) else jnp
        return xp.stack([t.dp_dz(z[..., i]) for i, t in enumerate(self.transforms)], axis=-1)

    def params(self, z, fixed_values):
        """Full params dict: free from ``z`` plus the fixed values (arrays or floats)."""
        return {**fixed_values, **self.from_z(z)}


def make_spec(
    system,
    guess: Mapping[str, float],
    fixed: Mapping[str, float] | None,
    positive: Sequence[str] | str | None = "auto",
    bounds: Mapping[str, tuple[float, float]] | None = None,
    transforms: Mapping[str, Transform | str | tuple[float, float]] | None = None,
) -> tuple[ParameterSpec, dict, dict]:
    """Validate names and build the spec.

    Args:
        system: the :class:`~jaxlag.LagrangianSystem`.
        guess: starting values of the free parameters.
        fixed: values held fixed.
        positive: names fitted on a log scale. ``"auto"`` (default): the model's ``metadata["positive"]``
            when it has one; otherwise every parameter whose default (``system.defaults``) is positive or
            that has no default, while a parameter declared with a default ``<= 0`` (e.g. a force offset
            of −0.3 N, or a term that is zero by default) is fitted unconstrained
            (:class:`~identification.transforms.Identity`), since a log scale cannot hold the model's own
            default. ``None`` or ``()``: none. A sequence: exactly those names.
        bounds: ``{name: (lo, hi)}``, fitted with :class:`~identification.transforms.Bounded`.
        transforms: ``{name: Transform}``, taking precedence over ``positive`` for those names.

    Returns:
        ``(spec, guess_values, fixed_values)``.

    Raises:
        ValueError: an unknown name (listing the valid ones), a parameter both free and fixed or neither, a
            name in both ``bounds`` and ``transforms``, or a guess outside its transform's domain.
    """
    valid = list(system.parameter_names)
    fixed = dict(fixed or {})
    guess = dict(guess or {})
    bounds = dict(bounds or {})
    transforms = dict(transforms or {})
    for label, names in (("guess", guess), ("fixed", fixed), ("bounds", bounds), ("transforms", transforms)):
        unknown = [k for k in names if k not in valid]
        if unknown:
            raise ValueError(f"unknown parameter name(s) {unknown} in {label}=; {system.name} has parameters {valid}")
    both = sorted(set(guess) & set(fixed))
    if both:
        raise ValueError(f"parameter(s) {both} are both in guess= (free) and fixed=; choose one for each")
    both = sorted(set(bounds) & set(transforms))
    if both:
        raise ValueError(f"parameter(s) {both} are in both bounds= and transforms=; give each one transform")
    missing = [k for k in valid if k not in guess and k not in fixed]
    if missing:
        raise ValueError(
            f"parameter(s) {missing} are neither free (guess=) nor fixed (fixed=); every one of "
            f"{valid} needs a value in one of them"
        )
    free = tuple(k for k in valid if k in guess)
    if not free:
        raise ValueError(f"no free parameters: give at least one of {valid} in guess=")
    if isinstance(positive, str) and positive == "auto":
        if "positive" in system.metadata:
            positive = system.metadata["positive"]
        else:
            defaults = system.defaults
            positive = [k for k in valid if k not in defaults or float(defaults[k]) > 0]
    elif positive is None:
        positive = ()
    chosen = []
    for k in free:
        v = float(guess[k])
        if not np.isfinite(v):
            raise ValueError(f"guess for {k!r} is {v}; give a finite starting value")
        if k in transforms:
            t = as_transform(transforms[k], k)
        elif k in bounds:
            t = as_transform(tuple(bounds[k]), k)
        elif k in positive:
            t = Log()
        else:
            t = Identity()
        t.check(k, v)
        chosen.append(t)
    for k, v in fixed.items():
        if not np.all(np.isfinite(np.asarray(v, dtype=float))):
            raise ValueError(f"fixed value for {k!r} is not finite")
    spec = ParameterSpec(free=free, fixed=tuple(fixed), transforms=tuple(chosen))
    return spec, {k: float(guess[k]) for k in free}, {k: float(v) for k, v in fixed.items()}
