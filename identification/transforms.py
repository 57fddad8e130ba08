"""Parameter transforms: the map between a physical parameter ``p`` and the unconstrained ``z`` the
optimizers see.

Contract
--------
A transform is a frozen (hashable) object with

* ``to_z(p) -> z`` (host, float), the inverse of
* ``from_z(z) -> p`` (NumPy for a NumPy ``z``, else ``jax.numpy``; elementwise, any shape), and
* ``dp_dz(z)``, the derivative of ``from_z`` (elementwise).

Three are provided:

* :class:`Log` — ``p = exp(z)`` for positive parameters. ``∂p/∂z = p``, so the Jacobian in ``z`` is
  the *relative* sensitivity, the scaling that identifiability needs, and an interval formed on ``z``
  stays positive.
* :class:`Bounded` ``(lo, hi)`` — ``p = lo + (hi - lo)·sigmoid(z)``.
* :class:`Identity` — ``p = z``.

``fit(..., transforms={"b": Bounded(0.0, 1.0)})`` chooses them per parameter; the older keywords
``positive=`` (names fitted with :class:`Log`) and ``bounds={name: (lo, hi)}`` (:class:`Bounded`)
remain as shorthands. Each transform's ``name`` (``"log"``, ``"bounded"``, ``"none"``) is what a
result's ``settings["transforms"]`` records.

Example
-------
>>> import numpy as np
>>> from identification.transforms import Bounded, Log
>>> t = Bounded(0.0, 2.0)
>>> round(float(t.from_z(np.asarray(t.to_z(0.5)))), 12)
0.5
>>> float(Log().dp_dz(np.asarray(0.0)))
1.0
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

__all__ = ["Transform", "Log", "Bounded", "Identity", "as_transform"]


def _xp(z):
    return np if isinstance(z, np.ndarray | np.generic | float | int) else jnp


@dataclass(frozen=True)
class Transform:
    """Base class of the parameter transforms (see the module docstring)."""

    name = "transform"

    def check(self, name: str, value: float) -> None:
        """Raise ``ValueError`` when the starting value ``value`` of parameter ``name`` is outside the
        transform's domain."""

    def to_z(self, p: float) -> float:
        raise NotImplementedError

    def from_z(self, z):
        raise NotImplementedError

    def dp_dz(self, z):
        raise NotImplementedError


@dataclass(frozen=True)
class Identity(Transform):
    """``p = z``: an unconstrained parameter (e.g. an offset that may be negative).

    Any starting value is accepted. ``fit(..., transforms={"offset": Identity()})``; the name ``"none"``
    (or ``"identity"``) stands for it.

    Example:
        >>> from identification import Identity
        >>> Identity().to_z(-2.5), float(Identity().from_z(-2.5))
        (-2.5, -2.5)
    """

    name = "none"

    def to_z(self, p: float) -> float:
        return float(p)

    def from_z(self, z):
        return z

    def dp_dz(self, z):
        return _xp(z).ones_like(z)


@dataclass(frozen=True)
class Log(Transform):
    """``p = exp(z)``: a positive parameter, fitted on a log scale.

    The default for every parameter that ``positive=`` selects. The Jacobian in ``z`` is the relative
    sensitivity, and an interval formed on ``z`` stays positive. A starting value that is not positive
    raises ``ValueError`` at the fit's start (:meth:`check`), naming the parameter and the remedy.

    Example:
        >>> import numpy as np
        >>> from identification import Log
        >>> round(Log().to_z(np.e), 12), float(Log().from_z(np.asarray(0.0)))
        (1.0, 1.0)
    """

    name = "log"

    def check(self, name: str, value: float) -> None:
        if not value > 0:
            raise ValueError(
                f"guess {name}={value} is not positive, but {name} is a positive parameter (estimated "
                f"on a log scale); give a positive guess, or fit it unconstrained "
                f"(transforms={{{name!r}: Identity()}} or positive=())"
            )

    def to_z(self, p: float) -> float:
        return float(np.log(float(p)))

    def from_z(self, z):
        return _xp(z).exp(z)

    def dp_dz(self, z):
        return _xp(z).exp(z)


@dataclass(frozen=True)
class Bounded(Transform):
    """``p = lo + (hi - lo)·sigmoid(z)``: a parameter inside the open interval ``(lo, hi)``.

    Args:
        lo, hi: the bounds, finite, ``lo < hi``. The starting value must lie strictly inside.

    Raises:
        ValueError: unless ``lo < hi`` are finite; at the fit's start, a guess outside ``(lo, hi)``.

    ``fit(..., bounds={name: (lo, hi)})`` is the shorthand. A parameter that runs into a bound is reported
    as ``"at bound"`` with a one-sided interval (:class:`~identification.FitResult`).

    Example:
        >>> import numpy as np
        >>> from identification import Bounded
        >>> b = Bounded(0.02, 1.0)
        >>> float(b.from_z(np.asarray(0.0)))  # the midpoint
        0.51
        >>> Bounded(1.0, 0.0)
        Traceback (most recent call last):
        ...
        ValueError: Bounded needs finite lo < hi, got (1.0, 0.0)
    """

    lo: float
    hi: float
    name = "bounded"

    def __post_init__(self):
        lo, hi = float(self.lo), float(self.hi)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"Bounded needs finite lo < hi, got ({self.lo}, {self.hi})")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    def check(self, name: str, value: float) -> None:
        if not self.lo < value < self.hi:
            raise ValueError(
                f"guess {name}={value} lies outside its bounds ({self.lo}, {self.hi}); start strictly inside"
            )

    def to_z(self, p: float) -> float:
        s = (float(p) - self.lo) / (self.hi - self.lo)
        return float(np.log(s / (1 - s)))

    def from_z(self, z):
        return self.lo + (self.hi - self.lo) / (1 + _xp(z).exp(-z))

    def dp_dz(self, z):
        s = 1 / (1 + _xp(z).exp(-z))
        return (self.hi - self.lo) * s * (1 - s)


_BY_NAME = {"log": Log, "none": Identity, "identity": Identity}


def as_transform(t, name: str = "") -> Transform:
    """A :class:`Transform` from an object, a name (``"log"``, ``"none"``/``"identity"``) or a
    ``(lo, hi)`` pair (:class:`Bounded`).

    Args:
        t: the transform, its name, or a bounds pair.
        name: the parameter's name, for the error message.

    Returns:
        The transform object.

    Raises:
        ValueError: for an unknown name or a malformed pair.

    >>> as_transform((0.0, 1.0))
    Bounded(lo=0.0, hi=1.0)
    """
    if isinstance(t, Transform):
        return t
    if isinstance(t, str):
        if t in _BY_NAME:
            return _BY_NAME[t]()
        raise ValueError(
            f"unknown transform {t!r} for {name!r}; use identification.transforms.Log(), Identity() or Bounded(lo, hi)"
        )
    try:
        lo, hi = t
    except (TypeError, ValueError):
        raise ValueError(
            f"transform for {name!r} must be a Transform, 'log', 'none' or a (lo, hi) pair; got {t!r}"
        ) from None
    return Bounded(lo, hi)
