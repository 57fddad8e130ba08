"""Equations of motion of a mechanism from its Lagrangian, by automatic differentiation.

Contract
--------
A :class:`LagrangianSystem` is an immutable, hashable description that closes over plain JAX
functions and holds no arrays; two built from the same definitions are equal (see "Equality and
compiled programs" below). Parameters are always an explicit argument ``params``: a dict of named
scalars (any pytree works, but parameter-name checks need a dict). With ``q, qd`` of shape ``(n,)``
and inputs ``u`` of shape ``(n_inputs,)``:

* ``L(q, qd, p) = T(q, qd, p) - V(q, p)`` (or a user ``lagrangian``);
* mass matrix ``M(q, qd) = ∂²L/∂q̇²`` (symmetric positive definite for a physical system);
* generalized forces ``Q = Σ_j (∂r_j/∂q)ᵀ F_j  +  Q_direct(t, q, qd, p, u)  -  ∂D/∂q̇``, from point
  forces by virtual work, a direct generalized-force function and a Rayleigh dissipation ``D``;
* forcing ``f = ∂L/∂q - (∂²L/∂q̇∂q) q̇ + Q`` (sympy's ``forcing``: the right-hand side of
  ``M q̈ = f``);
* accelerations ``q̈ = M⁻¹ f``, by :func:`jaxlag.linalg.spd_solve` (closed form or unrolled
  Cholesky; never a pseudo-inverse);
* energy ``E = q̇·∂L/∂q̇ - L``;
* with ``constraints=phi`` (holonomic, ``phi(q, params) -> (m,)``, ``1 <= m < n``; or a
  :class:`jaxlag.Constraints` with Baumgarte rates ``(α, β)``): accelerations and multipliers of the KKT
  system ``M q̈ = f + Φ_qᵀ λ``, ``Φ_q q̈ = −(Φ̇_q) q̇ − 2αΦ̇ − β²Φ``, solved through the SPD Schur complement
  ``Φ_q M⁻¹ Φ_qᵀ`` (two ``spd_solve`` calls, no LU); ``Q_c = Φ_qᵀ λ`` is the generalized constraint force
  (:meth:`LagrangianSystem.constraint_forces`), ``f`` and ``M`` stay those of the unconstrained tree, and
  :meth:`LagrangianSystem.check_state` rejects an initial state off the constraint manifold or at a singular
  configuration. The equations, the drift remedies (Baumgarte, projection) and measured drift are in
  :mod:`jaxlag.constraints`.

Every method is a pure function of its array arguments and works under ``jit``, ``vmap``, ``grad``
and ``jacfwd`` with respect to params, states and inputs. Definitions are checked once, abstractly
(``jax.eval_shape``), when the system is built: a kinetic energy that returns a vector, or a point
force whose point and force dimensions differ, raises a ``ValueError`` naming the function and the
shapes found.

Equality and compiled programs
------------------------------
A system is a static argument of every compiled program (``jaxlag.simulate``, the fits, the energy
checks, the IPOPT solvers), so its ``==`` and ``hash`` decide when a program is reused. Two systems are
equal when they were built from the same definitions, *compared by content*, so that rebuilding a system
(a re-run notebook cell, a second ``jaxlag.models.cart_pendulum()``) reuses the compiled programs:

* ``name``, ``coordinates``, ``inputs``, the declared ``parameters`` (names, order and default values),
  ``units`` and ``metadata`` are compared by value;
* each user function (``kinetic``, ``potential``, ``lagrangian``, ``dissipation``,
  ``generalized_forces``, each :class:`PointForce`'s ``point`` and ``force`` and its ``name``, the
  ``phi`` of the ``constraints``, whose options are compared by value) is compared
  by what decides its numbers: its code object (bytecode, constants, names, line numbers), its default
  arguments, the values in its closure cells and the value of every global name its code reads. A
  function defined anew from the same source (a fresh ``def`` or ``lambda``) is therefore equal to the
  old one when it refers to equal values; a closure over a different number, a global bound to a
  different value, or the same source moved to other lines (the line numbers are part of the code
  object), makes a different system.

Values (in closures, globals, defaults, parameters, metadata) are compared as follows: ``None``, bools,
ints, strings and bytes by value, floats and complex numbers by their bits (``0.0 != -0.0``), tuples,
lists, dicts and sets item by item, NumPy and JAX arrays by dtype, shape and bytes, Python functions by
content as above (recursively; ``functools.partial`` by function and arguments), bound methods by
function and the identity of their object, :class:`PointForce` by content; anything else (modules,
classes, ``jax.jit``-wrapped or ``custom_jvp`` functions, other systems, other objects) by identity.

Changes after a system was built. A system is fixed when it is built, and JAX's caches need a static
argument that never changes, so what its functions refer to is watched: a global name a function reads
that is rebound, a closure variable that is rebound, a function's ``__code__``/``__defaults__``/
``__kwdefaults__`` that is replaced and a NumPy array it refers to that is changed in place. When one of
these now holds different content, the system's ``hash`` (so every call that compiles or reuses a
program for it: ``jaxlag.simulate``, the fits) raises a ``ValueError`` that names the change and says to
build the system again, and the system equals only itself. So a program is traced with the values the
system was built with, and is reused only by systems built with equal ones. Rebinding to equal content
(a re-run cell that defines the same helper or constant again) is not a change, and binding the old
value back makes the system usable again. Not watched, but read once, when the system is built: the
contents of lists, dicts and sets a function refers to (a list that a function appends to while it is
traced, a trace counter, must not make the system unusable), attributes of objects compared by identity
(``module.attr``, ``obj.attr``), and the system's ``parameters``, ``units`` and ``metadata`` (stored as
read-only copies). A global or closure variable that the function itself assigns (``global n; n += 1``)
is compared by where it lives, not by value. To use new contents of a list or an object, build the
system again after the change: the new system differs from the old one and compiles its own programs.

Example
-------
>>> import jax.numpy as jnp, jaxlag
>>> pend = jaxlag.LagrangianSystem(
...     kinetic=lambda q, qd, p: 0.5 * p["m"] * p["l"] ** 2 * qd[0] ** 2,
...     potential=lambda q, p: -p["m"] * p["g"] * p["l"] * jnp.cos(q[0]),
...     coordinates=("theta",))
>>> p = {"m": 1.0, "l": 1.0, "g": 9.81}
>>> pend.accelerations(0.0, jnp.array([0.5]), jnp.array([0.0]), p)
Array([-4.70316...], dtype=float64)
"""

from __future__ import annotations

import dis
import functools
import types
import weakref
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .constraints import ConstraintForces, Constraints, constrained_accelerations, kinematics
from .linalg import spd_solve

__all__ = ["LagrangianSystem", "PointForce", "ParameterError", "check_param_names"]


class ParameterError(ValueError, KeyError):
    """Parameter names that do not match a system's: some are missing or some are unknown.

    A ``ValueError`` (bad input); also a ``KeyError``, so that code written when a missing name raised
    ``KeyError`` keeps working. Raised by :meth:`LagrangianSystem.check_params` (and so by
    :func:`jaxlag.simulate`, :func:`jaxlag.simulate_core` and the fits); the message lists the missing and
    the unknown names and the system's parameters.

    Example:
        >>> import jaxlag
        >>> cart = jaxlag.models.cart_pendulum()
        >>> try:
        ...     cart.check_params({**cart.defaults, "mass": 1.0})
        ... except jaxlag.ParameterError as e:
        ...     isinstance(e, ValueError), "mass" in str(e)
        (True, True)
    """

    __str__ = Exception.__str__  # the message as written (KeyError would quote it)


def check_param_names(params, names: Sequence[str], label: str, caller: str | None = None) -> None:
    """Raise :class:`ParameterError` unless the keys of ``params`` are exactly ``names``.

    The one check behind :meth:`LagrangianSystem.check_params`, for code that holds its own list of
    names (a parameter vector's order, say). Only the keys are read; a ``params`` that is not a mapping
    is not checked.

    Args:
        params: the parameter values, a mapping of name to value.
        names: the valid names, all of them needed.
        label: what the names belong to, for the message (e.g. the system's name ``"cart_pendulum"``).
        caller: the public function's name, put before ``label`` in the message (default: none).

    Raises:
        ParameterError: names are missing or unknown; the message lists both and the valid names.

    Example:
        >>> check_param_names({"m": 1.0}, ("m",), "model")
        >>> try:
        ...     check_param_names({"mass": 1.0}, ("m",), "model")
        ... except ValueError as e:
        ...     print(e)
        model: params lack ['m'] and have unknown name(s) ['mass']; the system's parameters are ['m']
    """
    if not isinstance(params, Mapping):
        return
    missing = [k for k in names if k not in params]
    unknown = [k for k in params if k not in names]
    if missing or unknown:
        parts = [f"params lack {missing}"] if missing else []
        if unknown:
            parts.append(f"{'have' if missing else 'params have'} unknown name(s) {unknown}")
        what = " and ".join(parts)
        where = f"{caller}: {label}" if caller else label
        raise ParameterError(f"{where}: {what}; the system's parameters are {list(names)}")


# ---------------------------------------------------------------------------------------------- content keys
# A system's equality and hash come from a *content key* (see "Equality and compiled programs" in the module
# docstring) and a *watch list*: the objects whose rebinding would change the key. The key is computed when
# the system is built and recomputed only when a watched object changed, so a hash costs a few identity checks.

_MISSING = object()  # a name or cell with no value (watch entries compare by identity)
_NO_REF = float("inf")
_ABSENT = ("<absent>",)  # its key
_READS_GLOBAL = frozenset({"LOAD_GLOBAL", "LOAD_NAME", "LOAD_FROM_DICT_OR_GLOBALS"})
_WRITES_GLOBAL = frozenset({"STORE_GLOBAL", "DELETE_GLOBAL", "STORE_NAME", "DELETE_NAME"})
_WRITES_CELL = frozenset({"STORE_DEREF", "DELETE_DEREF"})


class _Identity:
    """Key of an object compared by identity (it holds the object, so the id is not reused meanwhile)."""

    __slots__ = ("obj",)

    def __init__(self, obj):
        self.obj = obj

    def __eq__(self, other):
        return type(other) is _Identity and other.obj is self.obj

    def __hash__(self):
        return id(self.obj)

    def __repr__(self):
        return f"<identity of {type(self.obj).__name__} at {id(self.obj):#x}>"


class _ReadOnlyDict(dict):
    """A ``dict`` that cannot be changed: a system's ``parameters``, ``units`` and ``metadata``.

    A dict subclass, so ``json.dumps``, ``dict(...)``, ``{**...}`` and ``isinstance(x, dict)`` work."""

    def _read_only(self, *args, **kwargs):
        raise TypeError(
            "a LagrangianSystem's parameters, units and metadata are read-only (the system is immutable and "
            "compared by content); build a new one, e.g. dataclasses.replace(system, metadata={**system.metadata, "
            "'key': value})"
        )

    __setitem__ = __delitem__ = __ior__ = clear = pop = popitem = setdefault = update = _read_only

    def __reduce__(self):
        return (_ReadOnlyDict, (dict(self),))

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self


@functools.lru_cache(maxsize=4096)
def _code_names(code: types.CodeType) -> tuple[tuple[str, ...], frozenset[str], frozenset[str]]:
    """Global names read, global names written and cell names written by ``code`` and the code nested in it."""
    reads: dict[str, None] = {}
    writes, cells = set(), set()
    stack = [code]
    while stack:
        c = stack.pop()
        for ins in dis.get_instructions(c):
            if ins.opname in _READS_GLOBAL:
                reads[ins.argval] = None
            elif ins.opname in _WRITES_GLOBAL:
                writes.add(ins.argval)
            elif ins.opname in _WRITES_CELL:
                cells.add(ins.argval)
        stack.extend(k for k in c.co_consts if isinstance(k, types.CodeType))
    return tuple(reads), frozenset(writes), frozenset(cells)


class _Keyer:
    """Builds content keys of values; with ``watch=True`` it also records what :func:`_changed` re-checks."""

    def __init__(self, watch: bool = True):
        self.watch = watch
        self.done: dict[int, tuple] = {}  # id(function) -> its key, when it does not depend on where it is
        self.stack: dict[int, int] = {}  # id(function) -> depth, for the functions being keyed (recursion)
        self.outer = _NO_REF  # the smallest depth a back reference in the key being built points to
        self.active: set[int] = set()  # ids of containers being keyed (a list that holds itself)
        self.keep: list = []  # what the ids above refer to, alive while the keyer is
        self.where = "?"  # the function being keyed, for messages
        self.globals: dict = {}  # (id(dict), name) -> (dict, name, value, where)
        self.cells: dict = {}  # id(cell) -> (cell, value, where, variable)
        self.funcs: dict = {}  # id(fn) -> (fn, code, defaults, kwdefaults)
        self.arrays: dict = {}  # id(array) -> (array, dtype, shape, bytes, where)

    def watches(self) -> tuple:
        return (
            tuple(self.globals.values()),
            tuple(self.cells.values()),
            tuple(self.funcs.values()),
            tuple(self.arrays.values()),
        )

    def value(self, v):
        t = type(v)
        if v is None or t in (bool, int, str, bytes):
            return (t.__name__, v)
        if t is float:
            return ("float", v.hex())
        if t is complex:
            return ("complex", v.real.hex(), v.imag.hex())
        if isinstance(v, types.FunctionType):
            return self.function(v)
        if isinstance(v, np.ndarray):
            if v.dtype.hasobject:
                return _Identity(v)
            key = ("ndarray", v.dtype.str, v.shape, v.tobytes())
            if self.watch:
                self.arrays.setdefault(id(v), (v, v.dtype.str, v.shape, key[3], self.where))
            return key
        if isinstance(v, np.generic):
            return _Identity(v) if v.dtype.hasobject else ("numpy", v.dtype.str, v.tobytes())
        if isinstance(v, jax.Array) and not isinstance(v, jax.core.Tracer):
            try:
                a = np.asarray(v)
            except Exception:  # not addressable from this host: by identity
                return _Identity(v)
            return ("jax.Array", a.dtype.str, a.shape, a.tobytes())
        if isinstance(v, (tuple, list, dict, set, frozenset)):
            if id(v) in self.active:
                return _Identity(v)
            self.active.add(id(v))
            self.keep.append(v)
            try:
                kind = t.__name__ if t in (tuple, list, dict, set, frozenset, _ReadOnlyDict) else _Identity(t)
                if isinstance(v, dict):
                    return (kind, tuple((self.value(k), self.value(x)) for k, x in v.items()))
                if isinstance(v, (set, frozenset)):
                    return (kind, frozenset(self.value(x) for x in v))
                return (kind, tuple(self.value(x) for x in v))
            finally:
                self.active.discard(id(v))
        if isinstance(v, functools.partial):
            return ("partial", self.value(v.func), self.value(v.args), self.value(v.keywords))
        if isinstance(v, types.MethodType):
            return ("method", self.value(v.__func__), _Identity(v.__self__))
        if isinstance(v, PointForce):
            return ("PointForce", self.value(v.point), self.value(v.force), v.name)
        return _Identity(v)

    def function(self, f: types.FunctionType):
        fid = id(f)
        key = self.done.get(fid)
        if key is not None:
            return key
        depth = self.stack.get(fid)
        if depth is not None:  # recursion: a reference by how many levels up the function is being keyed
            self.outer = min(self.outer, depth)
            return ("function-ref", len(self.stack) - depth)
        depth, outer = len(self.stack), self.outer
        self.stack[fid], self.outer = depth, _NO_REF
        self.keep.append(f)
        where, self.where = self.where, getattr(f, "__qualname__", "?")
        try:
            key = self._function(f)
        finally:
            del self.stack[fid]
            self.where = where
        if self.outer >= depth:  # no reference to a function above this one: the key holds anywhere
            self.done[fid] = key
            self.outer = outer
        else:
            self.outer = min(outer, self.outer)
        return key

    def _function(self, f: types.FunctionType):
        code = f.__code__
        reads, writes, cell_writes = _code_names(code)
        g = f.__globals__
        glob = []
        for name in reads:
            if name in writes:  # state the function itself assigns (a counter): where it lives, not its value
                glob.append((name, "assigned", _Identity(g)))
                continue
            v = g.get(name, _MISSING)
            if self.watch:
                self.globals.setdefault((id(g), name), (g, name, v, self.where))
            glob.append((name, _ABSENT if v is _MISSING else self.value(v)))
        closure = []
        for name, cell in zip(code.co_freevars, f.__closure__ or (), strict=True):
            if name in cell_writes:
                closure.append(("assigned", _Identity(cell)))
                continue
            try:
                v = cell.cell_contents
            except ValueError:  # an empty cell (a name assigned later in the enclosing function)
                v = _MISSING
            if self.watch:
                self.cells.setdefault(id(cell), (cell, v, self.where, name))
            closure.append(_ABSENT if v is _MISSING else self.value(v))
        if self.watch:
            self.funcs.setdefault(id(f), (f, code, f.__defaults__, f.__kwdefaults__))
        return (
            "function",
            code,
            self.value(f.__defaults__),
            self.value(f.__kwdefaults__),
            tuple(closure),
            tuple(glob),
        )


class _Key:
    """A content key and its hash, interned (:func:`_intern`): equal keys are one object, so comparing two
    systems is an identity check."""

    __slots__ = ("key", "hash", "__weakref__")

    def __init__(self, key: tuple):
        self.key, self.hash = key, hash(key)


_INTERNED: weakref.WeakValueDictionary = weakref.WeakValueDictionary()


def _intern(key: tuple) -> _Key:
    """The one :class:`_Key` of ``key`` (alive while a system holds it)."""
    k = _INTERNED.get(key)
    if k is None:
        k = _INTERNED[key] = _Key(key)
    return k


def _changed(watches) -> str | None:
    """``None`` if every watched binding still holds the object it held when the key was computed, else
    what changed first (for the message)."""
    globals_, cells, funcs, arrays = watches
    for g, name, v, where in globals_:
        if g.get(name, _MISSING) is not v:
            return f"the global {name!r} read by {where} was rebound"
    for cell, v, where, name in cells:
        try:
            now = cell.cell_contents
        except ValueError:
            now = _MISSING
        if now is not v:
            return f"the closure variable {name!r} of {where} was rebound"
    for f, code, defaults, kwdefaults in funcs:
        if f.__code__ is not code or f.__defaults__ is not defaults or f.__kwdefaults__ is not kwdefaults:
            return f"the __code__, __defaults__ or __kwdefaults__ of {f.__qualname__} was replaced"
    for a, dtype, shape, data, where in arrays:
        if a.shape != shape or a.dtype.str != dtype or a.tobytes() != data:
            return f"an array of shape {shape} that {where} refers to was changed in place"
    return None


@dataclass(frozen=True, eq=False)
class PointForce:
    """A force ``F(t, q, qd, params, u)`` applied at the point ``r(q, params)``.

    Its generalized force follows from virtual work, ``Q = (∂r/∂q)ᵀ F``, with the Jacobian by
    autodiff. ``r`` and ``F`` must return vectors of the same length (2 in a plane, 3 in space).

    Args:
        point: ``r(q, params) -> (d,)``, the point of application in an inertial frame.
        force: ``F(t, q, qd, params, u) -> (d,)``, the force there, in the same frame; ``u`` is the
            system's input vector at time ``t``.
        name: a label used in messages.

    Raises:
        ValueError: (when the :class:`LagrangianSystem` is built) ``point`` and ``force`` return vectors of
            different lengths; the message names the force and the shapes.

    Example:
        >>> import jax.numpy as jnp, jaxlag
        >>> push = jaxlag.PointForce(point=lambda q, p: jnp.array([q[0], 0.0]),
        ...                          force=lambda t, q, qd, p, u: jnp.array([u[0], 0.0]), name="F at the cart")
        >>> push.generalized(0.0, jnp.array([0.1, 0.2]), jnp.zeros(2), {}, jnp.array([3.0])).tolist()
        [3.0, 0.0]
    """

    point: Callable
    force: Callable
    name: str = "point force"

    def __eq__(self, other):
        """Equal when ``point`` and ``force`` are equal by content (see :class:`LagrangianSystem`) and the
        names are equal."""
        if not isinstance(other, PointForce):
            return NotImplemented
        return self is other or _Keyer(watch=False).value(self) == _Keyer(watch=False).value(other)

    def __hash__(self):
        return hash(_Keyer(watch=False).value(self))

    def generalized(self, t, q, qd, params, u):
        J = jax.jacfwd(self.point)(q, params)
        return J.T @ self.force(t, q, qd, params, u)


class _KeyRecorder(dict):
    """A params stand-in that records which names a user function reads."""

    def __init__(self, value):
        super().__init__()
        self.seen: list[str] = []
        self._value = value

    def __getitem__(self, key):
        if key not in self.seen:
            self.seen.append(key)
        return self._value

    def __contains__(self, key):
        return True

    def get(self, key, default=None):
        return self[key]


@dataclass(frozen=True, eq=False)
class LagrangianSystem:
    """A mechanism described by its Lagrangian, dissipation and applied forces.

    ``parameters``, ``units`` and ``metadata`` are stored as read-only copies (a ``dict`` subclass whose
    changes raise ``TypeError``). Two systems built from the same definitions are equal and hash alike,
    so they share compiled programs: the user functions are compared by their code, defaults, closure
    values and the globals they read, everything else by value (the rules, and what is re-checked when a
    global is rebound or an array changed after the system was built, are in the module docstring
    "Equality and compiled programs": such a change makes ``hash(system)``, and so every compiled call,
    raise a ``ValueError`` that says to build the system again).

    Parameters
    ----------
    kinetic, potential:
        ``T(q, qd, params) -> scalar`` and ``V(q, params) -> scalar``. Give these or ``lagrangian``.
    lagrangian:
        ``L(q, qd, params) -> scalar``.
    dissipation:
        Rayleigh function ``D(q, qd, params) -> scalar``; contributes ``-∂D/∂q̇``.
    forces:
        A sequence of :class:`PointForce`.
    generalized_forces:
        Direct generalized forces ``Q(t, q, qd, params, u) -> (n,)``.
    coordinates, inputs:
        Names of the generalized coordinates (this fixes ``n``) and of the input channels.
    parameters:
        Optional mapping of parameter names to default values (or a sequence of names). When it is not
        given, the names are found by tracing the user functions with a recording dict.
    name:
        A label used in messages.
    units:
        Optional mapping of parameter and coordinate names to units (documentation and reports).
    metadata:
        Free-form extras; the model library stores a default initial state (``"q0"``, ``"qd0"``) and a
        default excitation ``"excitation"(ts) -> (len(ts), n_inputs)`` here.
    constraints:
        Optional holonomic constraints ``phi(q, params) -> (m,)`` that must stay zero (``1 <= m < n``): a
        function, or a :class:`jaxlag.Constraints` that also holds the Baumgarte rates and the tolerance of
        :meth:`check_state`. The accelerations then solve the KKT system ``M q̈ = f + Φ_qᵀ λ``,
        ``Φ_q q̈ = −(Φ̇_q) q̇ − 2αΦ̇ − β²Φ`` (see :mod:`jaxlag.constraints`); :meth:`constraint_forces` gives
        ``λ`` and ``Φ_qᵀ λ``.

    Raises
    ------
    ValueError
        Neither ``lagrangian`` nor ``kinetic``, both, no ``coordinates``, or a function that returns the
        wrong shape (the message names the function and the shapes found; for ``constraints``, anything but
        a vector of ``1 <= m < n`` entries).
    TypeError
        An entry of ``forces`` that is not a :class:`PointForce`; ``constraints`` that is neither a function
        nor a :class:`jaxlag.Constraints`.
    KeyError
        A user function reads a parameter that is not among the declared ``parameters``.

    Example
    -------
    >>> import jaxlag
    >>> jaxlag.models.cart_pendulum() == jaxlag.models.cart_pendulum()  # rebuilt: equal, one compiled program
    True
    >>> jaxlag.models.cart_pendulum(l=1.0) == jaxlag.models.cart_pendulum()  # other defaults
    False
    """

    kinetic: Callable | None = None
    potential: Callable | None = None
    lagrangian: Callable | None = None
    dissipation: Callable | None = None
    forces: Sequence[PointForce] = ()
    generalized_forces: Callable | None = None
    coordinates: Sequence[str] = ()
    inputs: Sequence[str] = ()
    parameters: Mapping[str, float] | Sequence[str] | None = None
    name: str = "LagrangianSystem"
    units: Mapping[str, str] = field(default_factory=dict)
    metadata: Mapping[str, object] = field(default_factory=dict)
    constraints: Constraints | Callable | None = None
    _parameter_names: tuple[str, ...] = field(init=False, repr=False)
    _parameter_set: frozenset[str] = field(init=False, repr=False)
    _n_constraints: int = field(init=False, repr=False)
    _key_state: tuple = field(init=False, repr=False)  # (interned content key, watch list)

    def __post_init__(self):
        if self.lagrangian is None and self.kinetic is None:
            raise ValueError("LagrangianSystem needs either lagrangian=L(q, qd, p) or kinetic=T(q, qd, p)")
        if self.lagrangian is not None and (self.kinetic is not None or self.potential is not None):
            raise ValueError("give either lagrangian= or kinetic=/potential=, not both")
        if not self.coordinates:
            raise ValueError("LagrangianSystem needs coordinates=(names...) to fix the number of coordinates")
        object.__setattr__(self, "coordinates", tuple(self.coordinates))
        object.__setattr__(self, "inputs", tuple(self.inputs))
        forces = tuple(self.forces)
        for f in forces:
            if not isinstance(f, PointForce):
                raise TypeError(f"forces= takes jaxlag.PointForce objects, got {type(f).__name__}")
        object.__setattr__(self, "forces", forces)
        if isinstance(self.parameters, Mapping):
            object.__setattr__(self, "parameters", _ReadOnlyDict(self.parameters))
        elif self.parameters is not None:
            object.__setattr__(self, "parameters", tuple(self.parameters))
        object.__setattr__(self, "units", _ReadOnlyDict(self.units))
        object.__setattr__(self, "metadata", _ReadOnlyDict(self.metadata))
        if self.constraints is not None and not isinstance(self.constraints, Constraints):
            if not callable(self.constraints):
                raise TypeError(
                    f"{self.name}: constraints= takes a function phi(q, params) -> (m,) or a jaxlag.Constraints, "
                    f"got {type(self.constraints).__name__}"
                )
            object.__setattr__(self, "constraints", Constraints(self.constraints))
        object.__setattr__(self, "_parameter_names", self._check_definitions())
        object.__setattr__(self, "_parameter_set", frozenset(self._parameter_names))
        key, watches = self._content_key()
        object.__setattr__(self, "_key_state", (_intern(key), watches))

    # ------------------------------------------------------------------ equality (see the module docstring)
    def _content_key(self) -> tuple[tuple, tuple]:
        """``(key, watches)``: the content key and what :func:`_changed` re-checks before it is used."""
        fns, data = _Keyer(), _Keyer(watch=False)  # the user functions are watched; our read-only copies need not be
        fn = lambda f: None if f is None else fns.value(f)  # noqa: E731
        key = (
            self.name,
            self.coordinates,
            self.inputs,
            fn(self.kinetic),
            fn(self.potential),
            fn(self.lagrangian),
            fn(self.dissipation),
            tuple(fns.value(f) for f in self.forces),
            fn(self.generalized_forces),
            data.value(self.parameters),
            self._parameter_names,
            data.value(self.units),
            data.value(self.metadata),
            None if self.constraints is None else fns.value(self.constraints._key_parts()),
        )
        return key, fns.watches()

    def _stale(self) -> str | None:
        """What changed in the definitions since the system was built, or ``None``.

        A watched binding that now holds another object with the same content (a re-run cell that
        defines the same helper again) is not a change: the watch list is renewed and ``None`` returned.
        """
        key, watches = self._key_state
        what = _changed(watches)
        if what is None:
            return None
        new_key, new_watches = self._content_key()
        if new_key == key.key:
            object.__setattr__(self, "_key_state", (key, new_watches))
            return None
        return what

    def __eq__(self, other):
        """Equal when built from the same definitions, by content (see the module docstring); a system
        whose definitions changed since it was built equals only itself."""
        if self is other:
            return True
        if not isinstance(other, LagrangianSystem):
            return NotImplemented
        # interned: equal keys are one object while a system holds them
        return self._key_state[0] is other._key_state[0] and self._stale() is None and other._stale() is None

    def __hash__(self):
        """The hash of the content key (fixed when the system is built).

        Raises:
            ValueError: what a user function refers to changed since the system was built (a global or
                closure variable rebound to another value, a default replaced, an array changed in place),
                so a compiled program of this system could hold the old numbers; build the system again.
        """
        what = self._stale()
        if what is not None:
            raise ValueError(
                f"{self.name}: {what} after this LagrangianSystem was built, so its compiled programs may "
                "hold the old value; build the system again (a system is fixed when it is built and shares "
                "compiled programs with every system built from the same definitions)"
            )
        return self._key_state[0].hash

    # ------------------------------------------------------------------ sizes and names
    @property
    def n(self) -> int:
        """Number of generalized coordinates."""
        return len(self.coordinates)

    @property
    def n_inputs(self) -> int:
        return len(self.inputs)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names of the parameters the user functions read (declared or found by tracing)."""
        return self._parameter_names

    @property
    def defaults(self) -> dict[str, float]:
        """Declared default parameter values (empty if none were declared)."""
        if isinstance(self.parameters, Mapping):
            return {k: float(v) for k, v in self.parameters.items()}
        return {}

    def check_params(self, params, caller: str | None = None) -> None:
        """Check the names in ``params`` against :attr:`parameter_names`, eagerly (names only).

        Every public function that takes ``params`` (:func:`jaxlag.simulate`,
        :func:`jaxlag.energy_balance`, ``identification.equation_error.predict_inputs``,
        ``required_forces``, ``equation_residuals``) calls this one check before it traces anything, so a
        typo fails at once with the same message everywhere. Only the dict keys are read, so it also
        works when the values are tracers. A ``params`` that is not a mapping (any other pytree) is
        not checked.

        Args:
            params: the parameter values, a mapping of name to value.
            caller: the public function's name, used in the message (default: none).

        Raises:
            ParameterError: (a ``ValueError``, and a ``KeyError`` for code written against the earlier
                behaviour) when a needed name is missing or a given name is not a parameter of the
                system; the message names both lists and the system's parameters.

        Example:
            >>> import jaxlag
            >>> pend = jaxlag.models.damped_pendulum()
            >>> try:
            ...     pend.check_params({"m": 1.0, "l": 1.0, "b": 0.1, "gg": 9.81}, "simulate")
            ... except ValueError as e:
            ...     print(str(e).split(";")[0])
            simulate: damped_pendulum: params lack ['g'] and have unknown name(s) ['gg']
        """
        if type(params) is dict and params.keys() == self._parameter_set:
            return  # the common case, at C speed: every name there and no other
        check_param_names(params, self._parameter_names, self.name, caller)

    # ------------------------------------------------------------------ the mechanics
    def L(self, q, qd, params):
        """The Lagrangian ``T - V``."""
        if self.lagrangian is not None:
            return self.lagrangian(q, qd, params)
        L = self.kinetic(q, qd, params)
        if self.potential is not None:
            L = L - self.potential(q, params)
        return L

    def mass_matrix(self, q, qd, params):
        """``M = ∂²L/∂q̇²`` (for a natural system it depends on ``q`` only)."""
        return jax.hessian(self.L, argnums=1)(q, qd, params)

    def momentum(self, q, qd, params):
        """Generalized momentum ``p = ∂L/∂q̇``."""
        return jax.grad(self.L, argnums=1)(q, qd, params)

    def generalized_forces_at(self, t, q, qd, params, u=None):
        """Total non-conservative generalized force ``Q`` (point forces, direct forces, dissipation)."""
        u = self._u(u)
        Q = jnp.zeros(self.n, dtype=jnp.result_type(q, qd, float))
        for f in self.forces:
            Q = Q + f.generalized(t, q, qd, params, u)
        if self.generalized_forces is not None:
            Q = Q + self.generalized_forces(t, q, qd, params, u)
        if self.dissipation is not None:
            Q = Q - jax.grad(self.dissipation, argnums=1)(q, qd, params)
        return Q

    def mass_matrix_and_forcing(self, t, q, qd, params, u=None):
        """``(M, f)`` with ``M q̈ = f``: one pass shares the derivatives of ``∂L/∂q̇``."""

        def dL_dqd(q_, qd_):
            return jax.grad(self.L, argnums=1)(q_, qd_, params)

        dL_dq = jax.grad(self.L, argnums=0)(q, qd, params)
        # (∂²L/∂q̇∂q) q̇ as one forward-mode directional derivative
        _, coriolis = jax.jvp(lambda q_: dL_dqd(q_, qd), (q,), (qd,))
        M = jax.jacfwd(lambda qd_: dL_dqd(q, qd_))(qd)
        f = dL_dq - coriolis + self.generalized_forces_at(t, q, qd, params, u)
        return M, f

    def forcing(self, t, q, qd, params, u=None):
        """Right-hand side ``f`` of ``M q̈ = f`` (sympy's ``forcing``)."""
        return self.mass_matrix_and_forcing(t, q, qd, params, u)[1]

    def accelerations(self, t, q, qd, params, u=None):
        """``q̈`` from ``M q̈ = ∂L/∂q - (∂²L/∂q̇∂q) q̇ + Q``, by a small SPD solve.

        With ``constraints``, ``q̈`` of the KKT system ``M q̈ = f + Φ_qᵀ λ``, ``Φ_q q̈ = γ`` (Baumgarte's ``γ``;
        see :mod:`jaxlag.constraints`), by two SPD solves through the Schur complement ``Φ_q M⁻¹ Φ_qᵀ``.
        """
        if self.constraints is not None:
            return constrained_accelerations(self, t, q, qd, params, u)[0]
        M, f = self.mass_matrix_and_forcing(t, q, qd, params, u)
        return spd_solve(M, f)

    # ------------------------------------------------------------------ constraints
    @property
    def n_constraints(self) -> int:
        """Number of holonomic constraints ``m`` (0 without ``constraints``); ``n - m`` degrees of freedom."""
        return self._n_constraints

    def constraint_residuals(self, q, qd, params):
        """``(Φ(q), Φ̇ = Φ_q q̇)``, each of shape ``(m,)``: zero on the constraint manifold.

        Args:
            q, qd: coordinates and velocities, shape ``(n,)``.
            params: the parameter dict.

        Returns:
            The pair ``(Φ, Φ̇)``.

        Raises:
            ValueError: the system has no constraints.

        Example:
            >>> import jax.numpy as jnp, jaxlag
            >>> sc = jaxlag.models.slider_crank()
            >>> phi, phid = sc.constraint_residuals(jnp.asarray(sc.metadata["q0"]), jnp.zeros(3), sc.defaults)
            >>> bool(jnp.max(jnp.abs(phi)) < 1e-12), phid.tolist()
            (True, [0.0, 0.0])
        """
        self._need_constraints("constraint_residuals")
        Phi, Phid, _, _ = kinematics(self.constraints.phi, q, qd, params)
        return Phi, Phid

    def constraint_jacobian(self, q, params):
        """``Φ_q = ∂Φ/∂q``, shape ``(m, n)``, by forward-mode autodiff.

        Args:
            q: coordinates, shape ``(n,)``.
            params: the parameter dict.

        Returns:
            The ``(m, n)`` Jacobian (full row rank away from singular configurations).

        Raises:
            ValueError: the system has no constraints.

        Example:
            >>> import jax.numpy as jnp, jaxlag
            >>> fb = jaxlag.models.four_bar()
            >>> fb.constraint_jacobian(jnp.asarray(fb.metadata["q0"]), fb.defaults).shape
            (2, 3)
        """
        self._need_constraints("constraint_jacobian")
        return jax.jacfwd(lambda q_: self.constraints.phi(q_, params))(q)

    def constraint_forces(self, t, q, qd, params, u=None) -> ConstraintForces:
        """The multipliers ``λ`` and the generalized constraint force ``Q_c = Φ_qᵀ λ`` at a state.

        Sign: ``M q̈ = f + Φ_qᵀ λ`` (``f`` = :meth:`forcing`); the λ of sympy's ``LagrangesMethod``. For a loop
        closed by ``Φ = r_a − r_b`` (two points of a cut joint), ``λ`` is the joint force on the body of ``r_a``.
        Computed by the same KKT solve as :meth:`accelerations` (Baumgarte terms included).

        Args:
            t: time.
            q, qd: coordinates and velocities, shape ``(n,)``.
            params: the parameter dict.
            u: inputs, shape ``(n_inputs,)`` (default zeros).

        Returns:
            A :class:`jaxlag.constraints.ConstraintForces` ``(multipliers (m,), generalized (n,))``.

        Raises:
            ValueError: the system has no constraints.

        Example:
            >>> import jax.numpy as jnp, jaxlag
            >>> sc = jaxlag.models.slider_crank()
            >>> cf = sc.constraint_forces(0.0, jnp.asarray(sc.metadata["q0"]), jnp.zeros(3), sc.defaults)
            >>> cf.multipliers.shape, cf.generalized.shape
            ((2,), (3,))
        """
        self._need_constraints("constraint_forces")
        _, lam, J = constrained_accelerations(self, t, q, qd, params, u)
        return ConstraintForces(multipliers=lam, generalized=J.T @ lam)

    def _need_constraints(self, caller):
        if self.constraints is None:
            raise ValueError(
                f"{self.name}.{caller}: the system has no constraints; build it with "
                "LagrangianSystem(..., constraints=phi) or constraints=jaxlag.Constraints(phi)"
            )

    def rhs(self, t, state, params, u=None):
        """First-order form: ``state = (q, qd)`` concatenated, returns ``(qd, q̈)`` concatenated."""
        n = self.n
        q, qd = state[:n], state[n:]
        return jnp.concatenate([qd, self.accelerations(t, q, qd, params, u)])

    def energy(self, q, qd, params):
        """Mechanical energy ``E = q̇·∂L/∂q̇ - L`` (conserved when there are no forces)."""
        return qd @ self.momentum(q, qd, params) - self.L(q, qd, params)

    def dissipated_power(self, q, qd, params):
        """Power removed by the dissipation, ``q̇·∂D/∂q̇`` (``2D`` for a quadratic ``D``)."""
        if self.dissipation is None:
            return jnp.zeros((), dtype=jnp.result_type(qd, float))
        return qd @ jax.grad(self.dissipation, argnums=1)(q, qd, params)

    def _u(self, u):
        if u is None:
            return jnp.zeros((self.n_inputs,))
        return u

    # ------------------------------------------------------------------ checks
    def _check_definitions(self) -> tuple[str, ...]:
        n, m = self.n, self.n_inputs
        q = jax.ShapeDtypeStruct((n,), jnp.float64)
        t = jax.ShapeDtypeStruct((), jnp.float64)
        u = jax.ShapeDtypeStruct((m,), jnp.float64)
        declared = self.parameters
        if isinstance(declared, Mapping):
            params = {k: jax.ShapeDtypeStruct((), jnp.float64) for k in declared}
            rec = None
        else:
            rec = _KeyRecorder(jnp.float64(1.0))
            params = rec

        def shape_of(fn, label, *args):
            try:
                if rec is None:
                    out = jax.eval_shape(fn, *args, params)
                else:
                    out = jax.eval_shape(lambda *a: fn(*a, rec), *args)
            except KeyError as e:
                raise KeyError(
                    f"{self.name}: {label} reads parameter {e} that is not among the declared parameters "
                    f"{list(declared) if declared is not None else []}"
                ) from None
            return out

        def want_scalar(fn, label, *args):
            out = shape_of(fn, label, *args)
            if not hasattr(out, "shape") or out.shape != ():
                found = getattr(out, "shape", type(out).__name__)
                raise ValueError(
                    f"{self.name}: {label} must return a scalar, but for q of shape ({n},) it returned "
                    f"shape {found}; sum the terms into one energy"
                )

        if self.lagrangian is not None:
            want_scalar(self.lagrangian, "lagrangian(q, qd, params)", q, q)
        else:
            want_scalar(self.kinetic, "kinetic(q, qd, params)", q, q)
            if self.potential is not None:
                want_scalar(self.potential, "potential(q, params)", q)
        if self.dissipation is not None:
            want_scalar(self.dissipation, "dissipation(q, qd, params)", q, q)
        for i, f in enumerate(self.forces):
            r = shape_of(f.point, f"forces[{i}].point(q, params)", q)
            F = shape_of(
                lambda t_, q_, qd_, u_, p_, f=f: f.force(t_, q_, qd_, p_, u_),
                f"forces[{i}].force(t, q, qd, params, u)",
                t,
                q,
                q,
                u,
            )
            if getattr(r, "ndim", None) != 1 or getattr(F, "shape", None) != r.shape:
                raise ValueError(
                    f"{self.name}: forces[{i}] ({f.name}) must give a point r(q, params) and a force "
                    f"F(t, q, qd, params, u) as vectors of the same length; found r of shape "
                    f"{getattr(r, 'shape', r)} and F of shape {getattr(F, 'shape', F)}"
                )
        if self.generalized_forces is not None:
            Q = shape_of(
                lambda t_, q_, qd_, u_, p_: self.generalized_forces(t_, q_, qd_, p_, u_),
                "generalized_forces(t, q, qd, params, u)",
                t,
                q,
                q,
                u,
            )
            if getattr(Q, "shape", None) != (n,):
                raise ValueError(
                    f"{self.name}: generalized_forces(t, q, qd, params, u) must return shape ({n},) "
                    f"(one entry per coordinate {self.coordinates}); it returned {getattr(Q, 'shape', Q)}"
                )
        n_c = 0
        if self.constraints is not None:
            c = self.constraints
            P = shape_of(c.phi, "constraints phi(q, params)", q)
            shape = getattr(P, "shape", None)
            if shape is None or len(shape) != 1 or not 1 <= shape[0] < n:
                found = f"shape {shape}" if shape is not None else type(P).__name__
                raise ValueError(
                    f"{self.name}: constraints phi(q, params) must return a vector of shape (m,) with 1 <= m < n = {n} "
                    f"(one residual per constraint, zero on the manifold; at least one degree of freedom left), but "
                    f"for q of shape ({n},) it returned {found}"
                    "; stack the residuals, e.g. jnp.stack([phi_x, phi_y])"
                )
            n_c = shape[0]
            if c.names is not None and len(c.names) != n_c:
                raise ValueError(
                    f"{self.name}: Constraints(names=...) has {len(c.names)} names for {n_c} constraints {c.names}"
                )
        object.__setattr__(self, "_n_constraints", n_c)
        if isinstance(declared, Mapping):
            return tuple(declared)
        if declared is not None:
            return tuple(declared)
        return tuple(rec.seen)

    def check_state(self, q0, qd0, params) -> None:
        """Eager check of an initial state: a positive-definite mass matrix, and a consistent state when constrained.

        :func:`jaxlag.simulate` calls it before it integrates. Without constraints it checks that ``M(q0)`` is
        symmetric positive definite. With constraints it also *rejects* (decided so: a start off the manifold is
        not a motion of the mechanism, and the Baumgarte terms would pull it onto the manifold by an artificial
        transient) a state at a singular configuration, where ``Φ_q`` loses rank (smallest singular value
        ``<= 1e-8`` times the largest), and a state with ``max|Φ(q0)| > tol`` or ``max|Φ_q q̇0| > tol``
        (``jaxlag.Constraints(tol=...)``, default 1e-8). :func:`jaxlag.constraints.consistent_state` repairs an
        inconsistent state.

        Args:
            q0, qd0: the initial coordinates and velocities, shape ``(n,)``.
            params: the parameter dict.

        Returns:
            ``None``.

        Raises:
            ValueError: a mass matrix that is not positive definite (its eigenvalues in the message); for a
                constrained system, a rank-deficient ``Φ_q`` (its singular values in the message) or an
                inconsistent state (the residuals, the tolerance and the call that repairs it).

        Example:
            >>> import jax.numpy as jnp, jaxlag
            >>> fb = jaxlag.models.four_bar()
            >>> fb.check_state(jnp.asarray(fb.metadata["q0"]), jnp.zeros(3), fb.defaults)  # consistent: no error
            >>> try:
            ...     fb.check_state(jnp.array([1.0, 0.5, 1.5]), jnp.zeros(3), fb.defaults)
            ... except ValueError as e:
            ...     print(str(e).split(";")[0])
            four_bar: the initial state violates the constraints
        """
        import numpy as np

        from .linalg import is_positive_definite
        from .scalarize import evaluate_on_host

        # folded in NumPy, not compiled: XLA took 3-4 s for the mass matrix of a 6-DOF arm (issue 19)
        M = evaluate_on_host(self.mass_matrix, np.asarray(q0, np.float64), np.asarray(qd0, np.float64), params)
        ok, cond = is_positive_definite(M)
        if not ok:
            raise ValueError(
                f"{self.name}: the mass matrix ∂²L/∂q̇² is not positive definite at q0={np.asarray(q0).tolist()} "
                f"(eigenvalues {np.linalg.eigvalsh(0.5 * (M + M.T)).tolist()}); check that masses and "
                "inertias are positive and that every coordinate carries kinetic energy"
            )
        if self.constraints is None:
            return
        Phi, Phid, J = (
            np.asarray(a)
            for a in _constraint_state_jit(
                self, np.asarray(q0, dtype=np.float64), np.asarray(qd0, dtype=np.float64), params
            )
        )
        where = f"q0={np.asarray(q0, dtype=float).tolist()}"
        if not (np.all(np.isfinite(Phi)) and np.all(np.isfinite(J))):
            raise ValueError(f"{self.name}: the constraints phi(q, params) are not finite at {where}: {Phi.tolist()}")
        sv = np.linalg.svd(J, compute_uv=False)
        if not sv[-1] > 1e-8 * max(sv[0], np.finfo(float).tiny):
            raise ValueError(
                f"{self.name}: the constraint Jacobian Φ_q is rank-deficient at {where} (singular values "
                f"{sv.tolist()}): a singular configuration (e.g. every link of a loop on one line), where the "
                "constraint forces are undetermined and the KKT solve fails; start the motion away from it"
            )
        tol = self.constraints.tol
        r_pos, r_vel = float(np.max(np.abs(Phi))), float(np.max(np.abs(Phid)))
        if r_pos > tol or r_vel > tol:
            labels = self.constraints.names or tuple(f"phi[{i}]" for i in range(Phi.shape[0]))
            raise ValueError(
                f"{self.name}: the initial state violates the constraints; max|phi(q0)| = {r_pos:.3g} and "
                f"max|Phi_q qd0| = {r_vel:.3g} exceed tol = {tol:g} ({dict(zip(labels, Phi.tolist(), strict=True))}); "
                "complete the state with q0, qd0 = jaxlag.constraints.consistent_state(system, params, q0, qd0) "
                "(keeps the first n - m coordinates and their velocities, solves the others), or project it with "
                "jaxlag.constraints.project(system, q0, qd0, params)"
            )

    def __repr__(self):
        return (
            f"LagrangianSystem(name={self.name!r}, coordinates={self.coordinates}, inputs={self.inputs}, "
            f"parameters={list(self._parameter_names)})"
        )


@partial(jax.jit, static_argnums=0)
def _mass_matrix_jit(system, q, qd, params):
    return system.mass_matrix(q, qd, params)


@partial(jax.jit, static_argnums=0)
def _constraint_state_jit(system, q, qd, params):
    Phi, Phid, J, _ = kinematics(system.constraints.phi, q, qd, params)
    return Phi, Phid, J
