"""Solver objects for :func:`jaxlag.simulate` and the simulation status enum :class:`RESULTS`.

A solver object owns its options, so an option can only be given to a solver that uses it:

* :class:`RK4` — classical fourth-order Runge–Kutta, ``substeps`` fixed steps per sample interval;
* :class:`Dopri5` — adaptive Dormand–Prince 5(4), ``rtol``/``atol``, at most ``max_steps`` attempted
  steps per sample interval, ``loop`` ``"while"`` (stops early; forward-mode differentiable) or
  ``"scan"`` (always ``max_steps`` masked attempts; differentiable in both modes);
* :class:`ImplicitMidpoint` — symplectic implicit midpoint rule, ``substeps`` per interval, ``iterations``
  fixed-point sweeps per step.

The objects are frozen dataclasses: immutable, hashable and compared by value, so equal objects share
one compiled program (they are static arguments of the jitted simulation). The strings ``"rk4"``,
``"dopri5"`` and ``"midpoint"`` (also ``"implicit_midpoint"``) remain aliases of the default objects;
:func:`as_solver` turns a string plus the old flat keywords (``substeps``, ``rtol``, ``atol``,
``max_substeps``, ``loop``, ``iterations``) into an object, and rejects a keyword that the chosen solver
does not use.

:class:`RESULTS` is the status of a simulation (``Trajectory.status`` holds its integer value, one per
trajectory under ``vmap``); each member carries its remedy text as ``.message``.

Example
-------
>>> import jaxlag
>>> jaxlag.as_solver("dopri5", rtol=1e-6) == jaxlag.Dopri5(rtol=1e-6)
True
>>> jaxlag.as_solver("rk4", rtol=1e-6)
Traceback (most recent call last):
...
ValueError: rtol does not apply to solver 'rk4' (fixed step); use solver=jaxlag.Dopri5(rtol=...)
>>> jaxlag.RESULTS(2).name
'max_steps_reached'
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
import numbers
from dataclasses import dataclass
from typing import Any, ClassVar, Union

__all__ = [
    "Solver",
    "RK4",
    "Dopri5",
    "ImplicitMidpoint",
    "AnySolver",
    "as_solver",
    "SOLVERS",
    "RESULTS",
    "BLOW_UP_FACTOR",
]

#: A trajectory "blew up" (:attr:`RESULTS.blew_up`) when some sampled state component exceeds
#: ``BLOW_UP_FACTOR * (1 + max|y0|)`` in magnitude, ``y0 = (q0, qd0)`` its initial state.
BLOW_UP_FACTOR = 1e6
_FACTOR_TEXT = f"{BLOW_UP_FACTOR:.0e}".replace("e+0", "e").replace("e+", "e")  # "1e6"


def _positive_int(owner: str, name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{owner}: {name} must be a positive integer, got {value!r}")
    if isinstance(value, numbers.Integral):
        v = int(value)
    elif math.isfinite(float(value)) and float(value).is_integer():
        v = int(value)  # 2.0 is accepted as 2 (as the flat keywords always were)
    else:
        raise ValueError(f"{owner}: {name} must be a positive integer, got {value!r}")
    if v < 1:
        raise ValueError(f"{owner}: {name} must be a positive integer, got {value!r}")
    return v


def _positive_float(owner: str, name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{owner}: {name} must be a positive number, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{owner}: {name} must be a positive finite number, got {value!r}")
    return v


class Solver:
    """Base class of the solver objects (:class:`RK4`, :class:`Dopri5`, :class:`ImplicitMidpoint`).

    Every solver has a ``name`` (its string alias), a ``fixed_step`` property and :attr:`options` (its
    fields as a dict). Solvers are frozen and hashable: equal objects share one compiled program. The
    subclasses own and validate their options (``Args`` and ``Raises`` there); use them, or
    :func:`as_solver` for a string alias.

    Example:
        >>> import jaxlag
        >>> [isinstance(s, jaxlag.Solver) for s in (jaxlag.RK4(), jaxlag.Dopri5(), jaxlag.ImplicitMidpoint())]
        [True, True, True]
        >>> jaxlag.RK4(substeps=2).options, jaxlag.RK4().fixed_step
        ({'substeps': 2}, True)
    """

    name: ClassVar[str]
    _kind: ClassVar[str]  # a few words for error messages

    @property
    def fixed_step(self) -> bool:
        """``True`` when the solver takes a fixed number of equal steps per sample interval."""
        raise NotImplementedError

    @property
    def options(self) -> dict[str, Any]:
        """The solver's options, ``{field name: value}``."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def _set(self, name, value):
        object.__setattr__(self, name, value)  # frozen dataclass: normalise once in __post_init__


@dataclass(frozen=True)
class RK4(Solver):
    """Classical fourth-order Runge–Kutta with ``substeps`` equal steps per sample interval.

    Args:
        substeps: number of equal RK4 steps per sample interval (a positive integer; default 1). The
            stage inputs are evaluated at the start, midpoint and end of every step.

    Raises:
        ValueError / TypeError: ``substeps`` is not a positive integer.

    Example:
        >>> import jaxlag
        >>> jaxlag.RK4(substeps=2)
        RK4(substeps=2)
    """

    name: ClassVar[str] = "rk4"
    _kind: ClassVar[str] = "fixed step"
    substeps: int = 1

    def __post_init__(self):
        self._set("substeps", _positive_int("RK4", "substeps", self.substeps))

    @property
    def fixed_step(self) -> bool:
        """``True``: RK4 takes ``substeps`` equal steps per sample interval."""
        return True


@dataclass(frozen=True)
class Dopri5(Solver):
    """Adaptive Dormand–Prince 5(4) with steps clipped to land on every sample time.

    Args:
        rtol: relative tolerance of the local error (positive; default 1e-8).
        atol: absolute tolerance of the local error (positive; default 1e-10). The error is measured
            in the RMS norm scaled by ``atol + rtol·|y|``.
        max_steps: at most this many attempted steps (accepted or rejected) per sample interval
            (a positive integer; default 64). An interval left unfinished sets the status
            :attr:`RESULTS.max_steps_reached`.
        loop: ``"while"`` (default; stops as soon as the interval is done; differentiable in forward
            mode, ``jacfwd``) or ``"scan"`` (always ``max_steps`` masked attempts; differentiable in
            both modes, ``grad`` too).

    Raises:
        ValueError / TypeError: a tolerance that is not a positive finite number, ``max_steps`` not a
            positive integer, or ``loop`` not ``"while"``/``"scan"``.

    Example:
        >>> import jaxlag
        >>> jaxlag.Dopri5(rtol=1e-6, loop="scan").fixed_step
        False
    """

    name: ClassVar[str] = "dopri5"
    _kind: ClassVar[str] = "adaptive: its steps follow rtol/atol"
    rtol: float = 1e-8
    atol: float = 1e-10
    max_steps: int = 64
    loop: str = "while"

    def __post_init__(self):
        self._set("rtol", _positive_float("Dopri5", "rtol", self.rtol))
        self._set("atol", _positive_float("Dopri5", "atol", self.atol))
        self._set("max_steps", _positive_int("Dopri5", "max_steps", self.max_steps))
        if self.loop not in ("while", "scan"):
            raise ValueError(f"Dopri5: loop must be 'while' or 'scan', got {self.loop!r}")

    @property
    def fixed_step(self) -> bool:
        """``False``: Dopri5 chooses its steps from the error estimate."""
        return False


@dataclass(frozen=True)
class ImplicitMidpoint(Solver):
    """Implicit midpoint rule in canonical coordinates ``(q, p)``: symplectic, second order.

    Args:
        substeps: number of equal steps per sample interval (a positive integer; default 1).
        iterations: fixed-point sweeps that solve each implicit step (a positive integer; default 6).

    Raises:
        ValueError / TypeError: an option that is not a positive integer.

    Example:
        >>> import jaxlag
        >>> jaxlag.ImplicitMidpoint(substeps=2, iterations=8).name
        'midpoint'
    """

    name: ClassVar[str] = "midpoint"
    _kind: ClassVar[str] = "fixed step"
    substeps: int = 1
    iterations: int = 6

    def __post_init__(self):
        self._set("substeps", _positive_int("ImplicitMidpoint", "substeps", self.substeps))
        self._set("iterations", _positive_int("ImplicitMidpoint", "iterations", self.iterations))

    @property
    def fixed_step(self) -> bool:
        """``True``: the midpoint rule takes ``substeps`` equal steps per sample interval."""
        return True


#: Any solver object (for annotations).
AnySolver = Union[RK4, Dopri5, ImplicitMidpoint]  # noqa: UP007 (a runtime alias; `|` on classes also works)

#: The string aliases, in documentation order (``"implicit_midpoint"`` is accepted too).
SOLVERS = ("rk4", "dopri5", "midpoint")
_ALIASES: dict[str, type] = {
    "rk4": RK4,
    "dopri5": Dopri5,
    "midpoint": ImplicitMidpoint,
    "implicit_midpoint": ImplicitMidpoint,
}
#: old flat keyword -> field name of the solver object
_FLAT = {
    "substeps": "substeps",
    "rtol": "rtol",
    "atol": "atol",
    "max_substeps": "max_steps",
    "loop": "loop",
    "iterations": "iterations",
    "max_steps": "max_steps",
}


def _users(field: str) -> list[type]:
    return [c for c in (RK4, Dopri5, ImplicitMidpoint) if field in {f.name for f in dataclasses.fields(c)}]


def as_solver(solver: str | Solver = "rk4", **given) -> AnySolver:
    """The solver object for ``solver``: an object is returned as is; a string alias becomes that
    solver built from the flat options in ``given``.

    Args:
        solver: a solver object (:class:`RK4`, :class:`Dopri5`, :class:`ImplicitMidpoint`) or one of the
            aliases ``"rk4"``, ``"dopri5"``, ``"midpoint"`` (also ``"implicit_midpoint"``).
        **given: the flat options the caller actually passed: ``substeps``, ``rtol``, ``atol``,
            ``max_substeps`` (the old name of ``max_steps``; ``max_steps`` is accepted too), ``loop``,
            ``iterations``. A value ``None`` means "not given" (the callers' sentinel).

    Returns:
        The solver object (hashable; equal options give equal objects).

    Raises:
        ValueError: an unknown solver string (the message lists the choices); an option that does not
            apply to the chosen solver (named, with the object form to use); any option given beside
            a solver object (pass options to the object); a bad option value (see the objects).
        TypeError: ``solver`` is neither a string nor a solver object, or an unknown option name.

    Example:
        >>> import jaxlag
        >>> jaxlag.as_solver("midpoint", substeps=2)
        ImplicitMidpoint(substeps=2, iterations=6)
        >>> s = jaxlag.RK4(substeps=3)
        >>> jaxlag.as_solver(s) is s
        True
    """
    given = {k: v for k, v in given.items() if v is not None}
    if given and not given.keys() <= _FLAT.keys():
        raise TypeError(
            f"unknown solver option(s) {sorted(set(given) - set(_FLAT))}; the options are "
            f"{sorted(set(_FLAT) - {'max_steps'})}"
        )
    if isinstance(solver, Solver):
        if given:
            raise ValueError(
                f"option(s) {sorted(given)} given beside the solver object {solver!r}; pass options "
                f"to the solver object, e.g. solver=jaxlag.{type(solver).__name__}(...)"
            )
        return solver
    if not isinstance(solver, str):
        raise TypeError(
            f"solver must be a string alias {SOLVERS} or a solver object (jaxlag.RK4, jaxlag.Dopri5, "
            f"jaxlag.ImplicitMidpoint); got {solver!r}"
        )
    if not given:
        return _from_string_cached(solver, ())
    try:
        key = tuple(sorted((k, type(v), v) for k, v in given.items()))
        hash(key)
    except TypeError:  # an unhashable option value: build (and reject) it uncached
        return _from_string(solver, tuple(given.items()))
    return _from_string_cached(solver, key)


def _from_string(solver: str, items) -> AnySolver:
    cls = _ALIASES.get(solver)
    if cls is None:
        raise ValueError(
            f"unknown solver {solver!r}; choose one of {SOLVERS + ('implicit_midpoint',)} or pass a "
            f"solver object (jaxlag.RK4, jaxlag.Dopri5, jaxlag.ImplicitMidpoint)"
        )
    fields = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in ((item[0], item[-1]) for item in items):
        field = _FLAT[key]
        if field not in fields:
            alternatives = " or ".join(f"solver=jaxlag.{c.__name__}({field}=...)" for c in _users(field))
            raise ValueError(f"{key} does not apply to solver {solver!r} ({cls._kind}); use {alternatives}")
        if field in kwargs:
            raise ValueError(f"both max_substeps and max_steps given for solver {solver!r}; give max_steps once")
        kwargs[field] = value
    return cls(**kwargs)


@functools.lru_cache(maxsize=256)
def _from_string_cached(solver: str, key) -> AnySolver:
    """:func:`_from_string` memoised (``simulate`` calls :func:`as_solver` once per call);
    the key holds each value's type, so ``substeps=True`` is not taken for ``substeps=1``."""
    return _from_string(solver, key)


class RESULTS(enum.IntEnum):
    """Status of a simulation; ``Trajectory.status`` holds the integer value (an int32 array, one per
    trajectory under ``vmap``). Each member carries its remedy text as ``.message``.

    Members:
        successful (0): every sample was reached with a finite state within the blow-up bound.
        diverged (1): the state became non-finite (``q``/``qd`` after that point are not meaningful).
        max_steps_reached (2): the adaptive solver ran out of steps in some sample interval.
        blew_up (3): the state stayed finite but left the bound ``|y_i(t_k)| <= BLOW_UP_FACTOR ·
            (1 + max_j |y0_j|)`` at some sample ``t_k`` (``y = (q, qd)``, ``y0`` the initial state,
            ``BLOW_UP_FACTOR = 1e6``): the signature of a step far too large for a stiff system (RK4 at
            ``h`` = 0.1 s on a pendulum with ``g`` = 1e9 reaches ``|θ|`` ≈ 1e8 from 0.5), or of a model
            made unstable by its parameters (e.g. negative damping). The bound is per trajectory
            (per element under ``vmap``) and relative to the initial state, with an absolute floor of
            ``BLOW_UP_FACTOR`` for a start at rest at the origin; it is checked on the sampled
            trajectory after the integration (one reduction, no cost in the time loop). A legitimate
            motion that grows a millionfold over its initial scale (e.g. an unforced drift over a very
            long horizon) is flagged too: the status then says so, it does not change ``q``/``qd``.

    A status has one value: ``diverged`` takes precedence over ``max_steps_reached``, which takes
    precedence over ``blew_up``.

    Example:
        >>> import jaxlag
        >>> jaxlag.RESULTS(0) is jaxlag.RESULTS.successful, jaxlag.RESULTS.successful.message
        (True, 'successful')
    """

    def __new__(cls, value: int, message: str):
        obj = int.__new__(cls, value)
        obj._value_ = value
        obj.message = message
        return obj

    successful = 0, "successful"
    diverged = (
        1,
        (
            "diverged: the state became non-finite; reduce the step (more substeps, e.g. "
            "solver=jaxlag.RK4(substeps=4)), check the parameters (positive masses, stiffness) or use "
            "solver=jaxlag.Dopri5()"
        ),
    )
    max_steps_reached = (
        2,
        (
            "max_steps reached: the adaptive solver needed more steps per sample interval; "
            "raise jaxlag.Dopri5(max_steps=...) or loosen its rtol/atol"
        ),
    )
    blew_up = (
        3,
        (
            f"blew up: the state stayed finite but grew beyond {_FACTOR_TEXT} x (1 + max|q0, qd0|) "
            "(jaxlag.solvers.BLOW_UP_FACTOR); "
            "the step is too large for the system (reduce it: more substeps, e.g. solver=jaxlag.RK4(substeps=10), "
            "or solver=jaxlag.Dopri5()), or the parameters make the model unstable (check signs of damping and "
            "stiffness); q/qd after that point are not meaningful"
        ),
    )
