"""Estimation methods and shooting schemes as objects that own their options.

Contract
--------
``fit(system, data, method=LevenbergMarquardt(ftol=1e-10), shooting=MultipleShooting(segments=8))``.
Each object is frozen and hashable (it is part of the key of the compiled program: two equal objects
share one executable) and validates its options on construction.

Methods:

* :class:`LevenbergMarquardt` — the default; measured fastest and most robust (``benchmarks/fit.py``).
* :class:`GradientDescent` — gradient descent preconditioned by the Gauss–Newton matrix, with
  Barzilai–Borwein steps and Armijo backtracking; converged only at a stationary point.
* :class:`Adam`.
* :class:`Ipopt` — the CasADi + IPOPT reference estimator (:func:`identification.ipopt.fit_ipopt`).

The first three build an :class:`~identification.optimizers.Optimizer` (``init, step, terminate``)
with :meth:`optimizer`; see :mod:`identification.optimizers` for the algorithms and their options.

Shooting schemes:

* :class:`SingleShooting` — one simulation per experiment from its initial state.
* :class:`MultipleShooting` ``(segments=None, continuity_weight=10.0, polish=True)`` — each record cut
  into ``segments`` shooting segments with their own initial states (``None``: one per 200 samples, at
  least 2), continuity as residuals weighted by ``continuity_weight``; ``polish=True`` then refines the
  estimate by single shooting from it, so the returned estimate is the single-shooting optimum reached
  from a wider basin. For :class:`Ipopt`, continuity is an exact constraint (no weight, no polish) and
  ``segments=None`` means one shooting node per sample interval.

:func:`as_method` and :func:`as_shooting` turn the string aliases (``"lm"``, ``"gd"``, ``"adam"``,
``"ipopt"``; ``"single"``, ``"multiple"``) and the older flat keywords into these objects. An option
that does not apply to the chosen method or scheme raises ``ValueError``; it is never ignored.

Example
-------
>>> from identification.methods import LevenbergMarquardt, as_method
>>> as_method("lm", {"ftol": 1e-9}) == LevenbergMarquardt(ftol=1e-9)
True
>>> as_method("gd", {"damping": 2.0})
Traceback (most recent call last):
...
ValueError: option 'damping' does not apply to method 'gd' (GradientDescent); its options are ['step_size', \
'line_search', 'precondition', 'levenberg', 'gtol', 'ftol', 'xtol', 'armijo', 'max_backtracks', 'window', \
'linear_solver', 'max_iter']
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from . import optimizers as _opt

__all__ = [
    "Method",
    "LevenbergMarquardt",
    "GradientDescent",
    "Adam",
    "Ipopt",
    "SingleShooting",
    "MultipleShooting",
    "as_method",
    "as_shooting",
    "METHODS",
]


def _positive_int(owner: str, name: str, v) -> int:
    if isinstance(v, bool) or int(v) != v or v < 1:
        raise ValueError(f"{owner}: {name} must be a positive integer, got {v!r}")
    return int(v)


def _positive(owner: str, name: str, v, zero_ok: bool = False) -> float:
    v = float(v)
    if not (v >= 0 if zero_ok else v > 0) or v != v:
        raise ValueError(f"{owner}: {name} must be {'non-negative' if zero_ok else 'positive'}, got {v!r}")
    return v


@dataclass(frozen=True)
class Method:
    """Base class of the estimation methods."""

    name = "method"

    def options(self) -> dict[str, Any]:
        """The options as a JSON-ready dict (what a result's ``settings["options"]`` records)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "max_iter"}


@dataclass(frozen=True)
class LevenbergMarquardt(Method):
    """Levenberg–Marquardt (:func:`identification.optimizers.levenberg_marquardt`).

    Args:
        damping: initial damping λ₀.
        gtol, ftol, xtol: gradient, relative cost-decrease and relative step tolerances.
        max_damping: damping at which the fit gives up (reason ``no_progress``).
        min_decrease: floor of Nielsen's damping decrease.
        stationary: scaled-gradient level below which a point counts as near-stationary.
        final_step: relative step below which the last step is taken unevaluated (0: off).
        linear_solver: ``None`` (the engine chooses: LAPACK Cholesky for one fit, the ``jax.numpy``
            Cholesky in ``fit_batch``, whose batched programs must hold no LAPACK call), ``"lapack"`` or
            ``"jnp"``.
        max_iter: maximum number of residual + Jacobian evaluations.

    Raises:
        ValueError: a non-positive tolerance or count, or an unknown ``linear_solver``.

    Example:
        >>> import identification as idf
        >>> lm = idf.LevenbergMarquardt(ftol=1e-10, max_iter=50)
        >>> lm.name, lm.max_iter, lm.options()["ftol"]
        ('lm', 50, 1e-10)
        >>> idf.LevenbergMarquardt(gtol=0.0)
        Traceback (most recent call last):
        ...
        ValueError: LevenbergMarquardt: gtol must be positive, got 0.0
    """

    damping: float = 1.0
    gtol: float = 1e-10
    ftol: float = 1e-12
    xtol: float = 1e-10
    max_damping: float = 1e16
    min_decrease: float = 0.1
    stationary: float = 1e-4
    final_step: float = 1e-6
    linear_solver: str | None = None
    max_iter: int = 100
    name = "lm"

    def __post_init__(self):
        for k in ("damping", "gtol", "ftol", "xtol", "max_damping", "min_decrease", "stationary"):
            object.__setattr__(self, k, _positive("LevenbergMarquardt", k, getattr(self, k)))
        object.__setattr__(self, "final_step", _positive("LevenbergMarquardt", "final_step", self.final_step, True))
        object.__setattr__(self, "max_iter", _positive_int("LevenbergMarquardt", "max_iter", self.max_iter))
        if self.linear_solver not in (None, "lapack", "jnp"):
            raise ValueError(
                f"LevenbergMarquardt: linear_solver must be None, 'lapack' or 'jnp', got {self.linear_solver!r}"
            )

    def optimizer(self, residual_size: int | None = None, *, batched: bool = False) -> _opt.Optimizer:
        """The :class:`~identification.optimizers.Optimizer`; ``batched``: for a vmapped program (the
        ``jax.numpy`` Cholesky unless ``linear_solver`` says otherwise)."""
        lin = self.linear_solver or ("jnp" if batched else "lapack")
        kw = {k: v for k, v in self.options().items() if k != "linear_solver"}
        return _opt.levenberg_marquardt(
            residual_shape=(residual_size,) if residual_size else None, linear_solver=lin, **kw
        )


@dataclass(frozen=True)
class GradientDescent(Method):
    """Preconditioned gradient descent (:func:`identification.optimizers.gradient_descent`).

    It reports convergence only at a stationary point, by a scale-free test (the residual's cosine with
    the Jacobian's column space); a run that cannot get there ends with status ``stalled``.

    Args:
        step_size: first trial step.
        line_search: ``"armijo"`` (Barzilai–Borwein trial steps, backtracking) or ``"fixed"``.
        precondition: ``"gauss-newton"`` (default; ``True``): ``JᵀJ`` plus a Levenberg term that fades at
            stationarity, refreshed every iteration; ``"jacobi"``: the running maximum of ``diag(JᵀJ)``;
            ``"none"`` (``False``).
        levenberg: weight of the Levenberg term of the Gauss–Newton preconditioner.
        gtol: stationarity tolerance on the cosine between the residual and the Jacobian's column space.
        ftol: relative cost decrease, predicted by the Gauss–Newton model, below which a point counts as
            converged when the step is also below ``xtol`` or no step lowers the cost.
        xtol: relative Gauss–Newton step tolerance.
        armijo: sufficient-decrease constant.
        max_backtracks: halvings per line search.
        window: iterations between progress checks (a run that ends at ``max_iter`` with under 1 % of the
            predicted remaining decrease achieved in its last window is ``stalled``).
        linear_solver: ``None`` (LAPACK for one fit, ``jax.numpy`` in ``fit_batch``), ``"lapack"`` or ``"jnp"``.
        max_iter: maximum number of gradient evaluations.

    Raises:
        ValueError: a non-positive tolerance or count, or an unknown ``line_search``, ``precondition`` or
            ``linear_solver``.

    Example:
        >>> import identification as idf
        >>> gd = idf.GradientDescent(max_iter=2000)
        >>> gd.name, gd.precondition, gd.max_iter
        ('gd', 'gauss-newton', 2000)
    """

    step_size: float = 1.0
    line_search: str = "armijo"
    precondition: str = "gauss-newton"
    levenberg: float = 1.0
    gtol: float = 1e-10
    ftol: float = 1e-12
    xtol: float = 1e-10
    armijo: float = 1e-4
    max_backtracks: int = 30
    window: int = 100
    linear_solver: str | None = None
    max_iter: int = 5000
    name = "gd"

    def __post_init__(self):
        for k in ("step_size", "gtol", "ftol", "xtol", "armijo"):
            object.__setattr__(self, k, _positive("GradientDescent", k, getattr(self, k)))
        object.__setattr__(self, "levenberg", _positive("GradientDescent", "levenberg", self.levenberg, True))
        for k in ("max_backtracks", "window", "max_iter"):
            object.__setattr__(self, k, _positive_int("GradientDescent", k, getattr(self, k)))
        if self.line_search not in ("armijo", "fixed"):
            raise ValueError(f"GradientDescent: line_search must be 'armijo' or 'fixed', got {self.line_search!r}")
        pre = {True: "gauss-newton", False: "none"}.get(self.precondition, self.precondition)
        if pre not in ("gauss-newton", "jacobi", "none"):
            raise ValueError(
                f"GradientDescent: precondition must be 'gauss-newton', 'jacobi' or 'none', got {self.precondition!r}"
            )
        object.__setattr__(self, "precondition", pre)
        if self.linear_solver not in (None, "lapack", "jnp"):
            raise ValueError(
                f"GradientDescent: linear_solver must be None, 'lapack' or 'jnp', got {self.linear_solver!r}"
            )

    def optimizer(self, residual_size: int | None = None, *, batched: bool = False) -> _opt.Optimizer:
        """The :class:`~identification.optimizers.Optimizer`; ``batched``: for a vmapped program (the
        ``jax.numpy`` Cholesky unless ``linear_solver`` says otherwise)."""
        lin = self.linear_solver or ("jnp" if batched else "lapack")
        kw = {k: v for k, v in self.options().items() if k != "linear_solver"}
        return _opt.gradient_descent(linear_solver=lin, **kw)


@dataclass(frozen=True)
class Adam(Method):
    """Adam with bias correction and a decaying learning rate (:func:`identification.optimizers.adam`).

    Args:
        learning_rate: initial learning rate (in the transformed parameters).
        b1, b2, eps: Adam's moment decay rates and denominator floor.
        decay_steps: the learning rate halves every ``decay_steps`` iterations.
        gtol, xtol: gradient and relative step tolerances.
        max_iter: maximum number of gradient evaluations.

    Raises:
        ValueError: a non-positive option, or ``b1``/``b2`` outside ``[0, 1)``.

    Example:
        >>> import identification as idf
        >>> idf.Adam(learning_rate=0.05).learning_rate
        0.05
        >>> idf.Adam(b1=1.0)
        Traceback (most recent call last):
        ...
        ValueError: Adam: b1 must lie in [0, 1), got 1.0
    """

    learning_rate: float = 0.1
    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-12
    decay_steps: float = 400.0
    gtol: float = 1e-12
    xtol: float = 1e-13
    max_iter: int = 3000
    name = "adam"

    def __post_init__(self):
        for k in ("learning_rate", "eps", "decay_steps", "gtol", "xtol"):
            object.__setattr__(self, k, _positive("Adam", k, getattr(self, k)))
        for k in ("b1", "b2"):
            v = float(getattr(self, k))
            if not 0 <= v < 1:
                raise ValueError(f"Adam: {k} must lie in [0, 1), got {v!r}")
            object.__setattr__(self, k, v)
        object.__setattr__(self, "max_iter", _positive_int("Adam", "max_iter", self.max_iter))

    def optimizer(self, residual_size: int | None = None, *, batched: bool = False) -> _opt.Optimizer:
        """The :class:`~identification.optimizers.Optimizer` (``residual_size``, ``batched``: unused)."""
        return _opt.adam(**self.options())


@dataclass(frozen=True)
class Ipopt(Method):
    """CasADi + IPOPT (:func:`identification.ipopt.fit_ipopt`), the reference estimator.

    Args:
        options: IPOPT options, e.g. ``{"ipopt.linear_solver": "mumps"}`` (``"ipopt."`` prefix optional).
        max_iter: IPOPT's iteration limit.
        tol: IPOPT's convergence tolerance.
        nlpsol_options: CasADi ``nlpsol`` options.
        jit: compile the NLP's functions to C (CasADi's JIT; needs a C compiler).
        cache: reuse the CasADi model and NLP of an equal problem.

    Raises:
        ValueError: a non-positive ``max_iter`` or ``tol``.

    Example:
        >>> import identification as idf
        >>> m = idf.Ipopt({"linear_solver": "mumps"}, max_iter=200)
        >>> m.name, m.max_iter, m.ipopt_options
        ('ipopt', 200, {'linear_solver': 'mumps'})
    """

    options_: tuple = ()
    max_iter: int = 500
    tol: float = 1e-10
    nlpsol_options_: tuple = ()
    jit: bool = False
    cache: bool = True
    name = "ipopt"

    def __init__(
        self,
        options: Mapping[str, Any] | None = None,
        max_iter: int = 500,
        tol: float = 1e-10,
        nlpsol_options: Mapping[str, Any] | None = None,
        jit: bool = False,
        cache: bool = True,
    ):
        object.__setattr__(self, "options_", tuple(sorted(dict(options or {}).items())))
        object.__setattr__(self, "max_iter", _positive_int("Ipopt", "max_iter", max_iter))
        object.__setattr__(self, "tol", _positive("Ipopt", "tol", tol))
        object.__setattr__(self, "nlpsol_options_", tuple(sorted(dict(nlpsol_options or {}).items())))
        object.__setattr__(self, "jit", bool(jit))
        object.__setattr__(self, "cache", bool(cache))

    @property
    def ipopt_options(self) -> dict[str, Any]:
        return dict(self.options_)

    @property
    def nlpsol_options(self) -> dict[str, Any]:
        return dict(self.nlpsol_options_)

    def options(self) -> dict[str, Any]:
        return {
            "options": self.ipopt_options,
            "tol": self.tol,
            "nlpsol_options": self.nlpsol_options,
            "jit": self.jit,
            "cache": self.cache,
        }


METHODS = {"lm": LevenbergMarquardt, "gd": GradientDescent, "adam": Adam, "ipopt": Ipopt}


def as_method(
    method: Method | str = "lm", options: Mapping[str, Any] | None = None, max_iter: int | None = None
) -> Method:
    """A method object from an object or a string alias with the older ``options``/``max_iter``.

    Args:
        method: a :class:`Method`, or ``"lm"``, ``"gd"``, ``"adam"``, ``"ipopt"``.
        options: with a string alias, the method's options (for ``"ipopt"``: IPOPT options).
        max_iter: with a string alias, the iteration limit (default: the method's).

    Returns:
        The method object.

    Raises:
        ValueError: an unknown alias, an option that the method does not have, or ``options``/``max_iter``
            given together with a method object (give them to the object instead).

    >>> as_method("adam", max_iter=50)
    Adam(learning_rate=0.1, b1=0.9, b2=0.999, eps=1e-12, decay_steps=400.0, gtol=1e-12, xtol=1e-13, max_iter=50)
    """
    if isinstance(method, Method):
        if options or max_iter is not None:
            raise ValueError(
                f"options=/max_iter= are for a string method; give them to the method object instead, "
                f"e.g. {type(method).__name__}(max_iter=...)"
            )
        return method
    if method not in METHODS:
        raise ValueError(
            f"unknown method {method!r}; choose one of {list(METHODS)} or an object such as "
            "identification.LevenbergMarquardt()"
        )
    cls = METHODS[method]
    kw = {} if max_iter is None else {"max_iter": max_iter}
    if method == "ipopt":
        return cls(options=options, **kw)
    names = [f.name for f in dataclasses.fields(cls)]
    for k in options or {}:
        if k not in names:
            raise ValueError(
                f"option {k!r} does not apply to method {method!r} ({cls.__name__}); its options are {names}"
            )
    return cls(**{**dict(options or {}), **kw})


# ---------------------------------------------------------------------- shooting
@dataclass(frozen=True)
class SingleShooting:
    """One simulation per experiment, from its (known or estimated) initial state.

    The default of :func:`identification.fit` (except for :class:`Ipopt`). It has no options; its string
    alias is ``"single"``.

    Example:
        >>> import identification as idf
        >>> idf.SingleShooting().name
        'single'
    """

    name = "single"

    @property
    def estimate_from(self) -> str:
        """What produces the returned estimate (recorded as ``settings["estimate_from"]``)."""
        return "single shooting"


@dataclass(frozen=True)
class MultipleShooting:
    """Multiple shooting (see the module docstring).

    Args:
        segments: shooting segments per record (``None``: one per 200 samples, at least 2; for
            :class:`Ipopt`, one per sample interval).
        continuity_weight: weight of the continuity residuals, relative to the data weights.
        polish: refine the estimate by single shooting from it (default ``True``): the returned estimate is
            then the single-shooting optimum, reached from the wider basin of multiple shooting, and the
            multiple-shooting stage's history is kept under ``"multiple_shooting_*"`` keys; ``False``
            returns the multiple-shooting estimate itself.

    Raises:
        ValueError: ``segments`` not a positive integer, or a non-positive ``continuity_weight``.

    Example:
        >>> import identification as idf
        >>> idf.MultipleShooting(segments=8)
        MultipleShooting(segments=8, continuity_weight=10.0, polish=True)
    """

    segments: int | None = None
    continuity_weight: float = 10.0
    polish: bool = True
    name = "multiple"

    def __post_init__(self):
        if self.segments is not None:
            object.__setattr__(self, "segments", _positive_int("MultipleShooting", "segments", self.segments))
        object.__setattr__(
            self, "continuity_weight", _positive("MultipleShooting", "continuity_weight", self.continuity_weight)
        )
        object.__setattr__(self, "polish", bool(self.polish))

    @property
    def estimate_from(self) -> str:
        """What produces the returned estimate: ``"single-shooting polish"`` (multiple shooting, then single
        shooting from its optimum) or ``"multiple shooting"`` (without the polish)."""
        return "single-shooting polish" if self.polish else "multiple shooting"


def as_shooting(
    shooting: SingleShooting | MultipleShooting | str | None = None, *, default: str = "single", **given
) -> SingleShooting | MultipleShooting:
    """A shooting object from an object or a string alias with the older flat keywords.

    Args:
        shooting: an object, ``"single"``, ``"multiple"``, or ``None`` (``default``).
        default: the alias that ``None`` stands for.
        **given: the flat keywords the caller passed (``segments``, ``continuity_weight``, ``polish``; ``None``
            means not passed).

    Returns:
        The shooting object.

    Raises:
        ValueError: an unknown alias; a flat keyword with an object, or with single shooting.

    >>> as_shooting("multiple", segments=4)
    MultipleShooting(segments=4, continuity_weight=10.0, polish=True)
    """
    given = {k: v for k, v in given.items() if v is not None}
    if isinstance(shooting, SingleShooting | MultipleShooting):
        if given:
            raise ValueError(
                f"{sorted(given)} given together with shooting={shooting!r}; give them to the "
                "MultipleShooting object instead"
            )
        return shooting
    shooting = default if shooting is None else shooting
    if shooting == "single":
        if given:
            raise ValueError(
                f"{sorted(given)} apply to multiple shooting only; with shooting='single' they would "
                "be ignored (use shooting=MultipleShooting(...))"
            )
        return SingleShooting()
    if shooting == "multiple":
        return MultipleShooting(**given)
    raise ValueError(
        f"shooting must be 'single', 'multiple' or a SingleShooting/MultipleShooting object, got {shooting!r}"
    )
