"""Free/fixed parameter split, and transforms that keep estimates physical.

Contract
--------
:class:`ParameterSpec` is a static (hashable) description: the ordered free names, the fixed names,
and each free parameter's transform. ``pack(values) -> z`` maps physical values to the unconstrained
vector ``z`` the optimizers see; ``unpack(z, fixed_values) -> params dict`` maps back. Transforms:

* ``"log"`` for positive parameters: ``p = exp(z)``; then ``∂p/∂z = p``, so the Jacobian in ``z`` is
  the *relative* sensitivity, which is exactly the scaling identifiability needs;
* ``"bounded"`` on ``(lo, hi)``: ``p = lo + (hi - lo)·sigmoid(z)``;
* ``"none"``: ``p = z``.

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

__all__ = ["ParameterSpec", "make_spec"]


@dataclass(frozen=True)
class ParameterSpec:
    free: tuple[str, ...]
    fixed: tuple[str, ...]
    transforms: tuple[str, ...]
    bounds: tuple[tuple[float, float] | None, ...]

    @property
    def n_free(self) -> int:
        return len(self.free)

    def to_z(self, values: Mapping[str, float]) -> np.ndarray:
        z = []
        for name, tr, bd in zip(self.free, self.transforms, self.bounds, strict=True):
            v = float(values[name])
            if tr == "log":
                z.append(np.log(v))
            elif tr == "bounded":
                lo, hi = bd
                s = (v - lo) / (hi - lo)
                z.append(np.log(s / (1 - s)))
            else:
                z.append(v)
        return np.asarray(z, dtype=float)

    def from_z(self, z):
        """Physical values of the free parameters (a JAX function of ``z``; NumPy for a NumPy ``z``)."""
        xp = np if isinstance(z, np.ndarray) else jnp
        out = {}
        for i, (name, tr, bd) in enumerate(zip(self.free, self.transforms, self.bounds, strict=True)):
            zi = z[..., i]
            if tr == "log":
                out[name] = xp.exp(zi)
            elif tr == "bounded":
                lo, hi = bd
                out[name] = lo + (hi - lo) / (1 + xp.exp(-zi))
            else:
                out[name] = zi
        return out

    def dp_dz(self, z):
        """Diagonal of ``∂p/∂z`` (NumPy for a NumPy ``z``)."""
        xp = np if isinstance(z, np.ndarray) else jnp
        cols = []
        for i, (tr, bd) in enumerate(zip(self.transforms, self.bounds, strict=True)):
            zi = z[..., i]
            if tr == "log":
                cols.append(xp.exp(zi))
            elif tr == "bounded":
                lo, hi = bd
                s = 1 / (1 + xp.exp(-zi))
                cols.append((hi - lo) * s * (1 - s))
            else:
                cols.append(xp.ones_like(zi))
        return xp.stack(cols, axis=-1)

    def params(self, z, fixed_values):
        """Full params dict: free from ``z`` plus the fixed values (arrays or floats)."""
        return {**fixed_values, **self.from_z(z)}


def make_spec(system, guess: Mapping[str, float], fixed: Mapping[str, float] | None,
              positive: Sequence[str] | str | None = "auto",
              bounds: Mapping[str, tuple[float, float]] | None = None) -> tuple[ParameterSpec, dict, dict]:
    """Validate names and build the spec. Returns ``(spec, guess_values, fixed_values)``."""
    valid = list(system.parameter_names)
    fixed = dict(fixed or {})
    guess = dict(guess or {})
    bounds = dict(bounds or {})
    for label, names in (("guess", guess), ("fixed", fixed), ("bounds", bounds)):
        unknown = [k for k in names if k not in valid]
        if unknown:
            raise ValueError(f"unknown parameter name(s) {unknown} in {label}=; {system.name} has parameters {valid}")
    both = sorted(set(guess) & set(fixed))
    if both:
        raise ValueError(f"parameter(s) {both} are both in guess= (free) and fixed=; choose one for each")
    missing = [k for k in valid if k not in guess and k not in fixed]
    if missing:
        raise ValueError(f"parameter(s) {missing} are neither free (guess=) nor fixed (fixed=); every one of "
                         f"{valid} needs a value in one of them")
    free = tuple(k for k in valid if k in guess)
    if not free:
        raise ValueError(f"no free parameters: give at least one of {valid} in guess=")
    if positive == "auto":
        positive = system.metadata.get("positive", valid)
    elif positive is None:
        positive = ()
    transforms, bds = [], []
    for k in free:
        v = float(guess[k])
        if not np.isfinite(v):
            raise ValueError(f"guess for {k!r} is {v}; give a finite starting value")
        if k in bounds:
            lo, hi = map(float, bounds[k])
            if not lo < v < hi:
                raise ValueError(f"guess {k}={v} lies outside its bounds ({lo}, {hi}); start strictly inside")
            transforms.append("bounded")
            bds.append((lo, hi))
        elif k in positive:
            if v <= 0:
                raise ValueError(f"guess {k}={v} is not positive, but {k} is a positive parameter (estimated on a "
                                 f"log scale); give a positive guess, or pass positive=() to fit it unconstrained")
            transforms.append("log")
            bds.append(None)
        else:
            transforms.append("none")
            bds.append(None)
    for k, v in fixed.items():
        if not np.all(np.isfinite(np.asarray(v, dtype=float))):
            raise ValueError(f"fixed value for {k!r} is not finite")
    spec = ParameterSpec(free=free, fixed=tuple(fixed), transforms=tuple(transforms), bounds=tuple(bds))
    return spec, {k: float(guess[k]) for k in free}, {k: float(v) for k, v in fixed.items()}
