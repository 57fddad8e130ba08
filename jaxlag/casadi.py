"""CasADi as a second engine: the user's JAX functions translated to CasADi SX, derivatives by CasADi.

Why
---
The equations of motion of a :class:`~jaxlag.LagrangianSystem` are derived by JAX's autodiff. This
module gives an independent derivation of the same equations: it translates the *user* functions
(kinetic and potential energy or Lagrangian, dissipation, point forces, direct generalized forces)
into CasADi ``SX`` expressions by interpreting their jaxprs, and then differentiates them with
CasADi's own AD. JAX's derivatives are never translated. Agreement of the two engines is therefore
a strong check of both, and the CasADi side brings CasADi's tools along: C code generation, and
IPOPT for estimation (:mod:`identification.ipopt`).

Translation
-----------
:func:`translate` traces ``fun`` with :func:`jax.make_jaxpr` and re-evaluates the jaxpr with every array
value held as a NumPy *object array of scalars* (``casadi.SX`` scalars, or plain Python numbers for
constants), with the interpreter that :mod:`jaxlag.scalarize` uses too (:mod:`jaxlag._jaxpr`; its
``README.md`` gives the invariants). :data:`SUPPORTED` is its one list of primitives:

* element-wise primitives become CasADi scalar operations (comparisons and ``and``/``or``/``not``/``xor``
  as 0/1 expressions, ``select_n`` as ``casadi.if_else``);
* structural primitives (``slice``, ``reshape``, ``broadcast_in_dim``, ``concatenate``, ``pad``, ...) are
  index bookkeeping on the object arrays, ``dot_general`` and ``reduce_*`` explicit sums, products and
  ``fmax``/``fmin``;
* pure data movement with constant indices (``gather``, ``dynamic_slice``, ``dynamic_update_slice``,
  ``scatter``) is resolved by running the primitive on element ids;
* nested ``jit``/``closed_call``/``checkpoint`` bodies are inlined, and for ``custom_jvp_call`` /
  ``custom_vjp_call`` the primal body is translated (CasADi then differentiates the primal
  expression; a custom rule that is not the derivative of its primal is not reproduced);
* an equation whose inputs are all constants is evaluated by JAX itself (any primitive);
* anything else (``cumsum``, ``cond``, ``while``, ``scan``, ``sort``, linear algebra, ...) raises
  :class:`UnsupportedPrimitiveError` (a ``NotImplementedError``) naming the primitive, the user
  function and, where known, the source line.

Model
-----
:class:`CasadiModel` builds, from the translated ``L``, ``D``, points ``r_j``, forces ``F_j`` and direct
``Q_direct``, with CasADi's AD:

* ``L(q, qd, p)``, ``mass_matrix(q, qd, p) = casadi.hessian(L, qd)``, ``energy(q, qd, p)``;
* ``generalized_forces(t, q, qd, p, u) = Σ_j jacobian(r_j, q)ᵀ F_j + Q_direct - gradient(D, qd)``;
* ``forcing = ∂L/∂q - jacobian(∂L/∂q̇, q) q̇ + Q`` and ``accelerations = solve(M, forcing)``;
* with ``system.constraints``: ``phi`` translated too, and ``accelerations`` from the KKT system
  ``[M, Φ_qᵀ; Φ_q, 0] [q̈; −λ] = [forcing; γ]`` of :mod:`jaxlag.constraints` (``Φ_q`` and ``γ`` by CasADi's AD,
  solved by ``casadi.solve``);
* ``rhs(t, x, p, u) = (q̇, q̈)`` for ``x = (q, q̇)``.

Each is a ``casadi.Function``; the parameter argument ``p`` is a vector in ``params_names`` order
(default ``system.parameter_names``). :meth:`CasadiModel.evaluate` takes NumPy arguments (and a params
dict) and returns NumPy arrays. :func:`export_c` writes C source of the right-hand side through
``casadi.CodeGenerator``.

C compilation (CasADi ``jit``)
-------------------------------
CasADi's ``jit`` with the ``shell`` compiler writes its build files (``jit_tmp*.c``,
``tmp_casadi_compiler_shell*.o``/``.so``) into the current working directory by default, and leaves
them there when its objects outlive the interpreter or the process is killed. :func:`jit_options`
and :func:`with_jit_directory` point them at :func:`jit_directory`, a private temporary directory of
this process (removed at exit), through the shell compiler's ``directory`` option; CasADi's own
clean-up is switched off so that nothing is removed twice. One case needs more: an ``nlpsol`` with
``jit=True`` writes the generated C of its functions to the working directory whatever the options
say (CasADi 3.8: its code generator is given the bare file name); :func:`build_jit` moves that file
into the directory as soon as the build returns, so it is in the working directory only while the
C compiler runs (a process killed during that compile can still leave it behind).

Example
-------
>>> import numpy as np, jaxlag
>>> from jaxlag.casadi import CasadiModel
>>> cart = jaxlag.models.cart_pendulum()
>>> cm = CasadiModel(cart)
>>> qdd = cm.evaluate("accelerations", 0.0, [0.1, 0.2], [0.0, 0.0], cart.defaults, [1.0, 0.0])
>>> bool(np.allclose(qdd, cart.accelerations(0.0, np.array([0.1, 0.2]), np.zeros(2), cart.defaults,
...                                          np.array([1.0, 0.0])), rtol=1e-12))
True
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence

import casadi as ca
import jax
import numpy as np

from ._jaxpr import SUPPORTED as _SUPPORTED
from ._jaxpr.casadi import CasadiTarget, UnsupportedPrimitiveError, const_objects, operand
from ._jaxpr.core import evaluate

__all__ = [
    "CasadiModel",
    "translate",
    "export_c",
    "UnsupportedPrimitiveError",
    "SUPPORTED",
    "sx_elements",
    "sx_scalar",
    "to_sx",
    "jit_directory",
    "jit_options",
    "with_jit_directory",
    "build_jit",
]


SUPPORTED = _SUPPORTED
"""Names of the jaxpr primitives the translation handles (any primitive works on constants); the one list
of :mod:`jaxlag._jaxpr`, shared with the scalarizer."""

_f = operand


# ---------------------------------------------------------------------- public translation
def sx_elements(x: ca.SX, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """An object array of SX scalars from a CasADi column vector (``shape`` default ``(numel,)``).

    The symbolic leaves that :func:`translate` takes.

    Args:
        x: a CasADi ``SX`` (or anything ``casadi.SX`` accepts), read column-major.
        shape: the array's shape (default ``(x.numel(),)``).

    Returns:
        A NumPy object array of scalar ``SX``.

    Raises:
        ValueError: (from NumPy) a ``shape`` whose size is not ``x.numel()``.

    Example:
        >>> import casadi as ca
        >>> from jaxlag.casadi import sx_elements
        >>> sx_elements(ca.SX.sym("q", 2)).tolist()
        [SX(q_0), SX(q_1)]
    """
    x = ca.SX(x)
    k = x.numel()
    out = np.empty((k,), dtype=object)
    flat = ca.vec(x)
    for i in range(k):
        out[i] = flat[i]
    return out.reshape((k,) if shape is None else shape)


def sx_scalar(x) -> np.ndarray:
    """A 0-d object array holding one SX scalar (NumPy would otherwise try to iterate it).

    Args:
        x: a scalar CasADi expression or number.

    Returns:
        A 0-d NumPy object array.

    Raises:
        NotImplementedError: (from CasADi) ``x`` cannot be made an ``SX``.

    Example:
        >>> import casadi as ca
        >>> from jaxlag.casadi import sx_scalar
        >>> sx_scalar(ca.SX.sym("t")).shape
        ()
    """
    out = np.empty((), dtype=object)
    out[()] = ca.SX(x)
    return out


def to_sx(a: np.ndarray) -> ca.SX:
    """An object array of scalars back to CasADi: a scalar, a column vector (1-D) or a matrix (2-D).

    Args:
        a: an object array of ``SX`` scalars or numbers (the output of :func:`translate`).

    Returns:
        The ``casadi.SX``.

    Raises:
        ValueError: ``a`` has more than 2 dimensions.

    Example:
        >>> import casadi as ca
        >>> from jaxlag.casadi import sx_elements, to_sx
        >>> q = ca.SX.sym("q", 2)
        >>> to_sx(sx_elements(q) * 2).shape
        (2, 1)
    """
    a = np.asarray(a, dtype=object)
    if a.ndim == 0:
        return ca.SX(_f(a[()]))
    if a.ndim == 1:
        return ca.vertcat(*[ca.SX(_f(e)) for e in a]) if a.size else ca.SX(0, 1)
    if a.ndim == 2:
        return ca.vertcat(*[ca.horzcat(*[ca.SX(_f(e)) for e in row]) for row in a]) if a.size else ca.SX(*a.shape)
    raise ValueError(f"to_sx handles 0-, 1- and 2-D arrays; got shape {a.shape}")


def _aval(x):
    if isinstance(x, ca.SX | ca.MX | ca.DM):
        raise TypeError(
            "translate takes object arrays of SX scalars as symbolic leaves: wrap a CasADi vector "
            "with jaxlag.casadi.sx_elements(x) (shape (n,)) or sx_scalar(x) (shape ())"
        )
    if isinstance(x, np.ndarray) and x.dtype == object:
        return jax.ShapeDtypeStruct(x.shape, np.float64)
    a = np.asarray(x)
    dt = np.float64 if a.dtype.kind in "fc" or a.dtype == object else a.dtype
    return jax.ShapeDtypeStruct(a.shape, dt)


def translate(fun: Callable, *args, label: str | None = None):
    """Evaluate the JAX function ``fun`` on symbolic arguments, returning object arrays of CasADi SX.

    Args:
        fun: a JAX-traceable function.
        *args: pytrees whose leaves are object arrays of ``casadi.SX`` scalars (see :func:`sx_elements`,
            :func:`sx_scalar`) or numbers/arrays (constants). Every leaf is traced as float64 of its shape.
        label: names the function in error messages (default: its ``__name__``).

    Returns:
        ``fun``'s output pytree with object-array leaves (SX scalars, or numbers where constant); turn one
        into a CasADi expression with :func:`to_sx`.

    Raises:
        UnsupportedPrimitiveError: ``fun`` uses a primitive outside :data:`SUPPORTED` on symbolic values
            (the message names it, ``label`` and the source line).
        TypeError: a leaf is a bare CasADi matrix (wrap it with :func:`sx_elements`).

    Example:
        >>> import casadi as ca, jax.numpy as jnp
        >>> from jaxlag.casadi import sx_elements, to_sx, translate
        >>> x = ca.SX.sym("x", 2)
        >>> out = to_sx(translate(lambda v: jnp.sin(v) * v[::-1], sx_elements(x)))
        >>> float(ca.Function("f", [x], [ca.jacobian(out, x)])([0.0, 2.0])[0, 0])
        2.0
    """
    label = label or getattr(fun, "__name__", "function")
    flat, tree = jax.tree_util.tree_flatten(args)
    avals = [_aval(x) for x in flat]
    closed, out_shape = jax.make_jaxpr(lambda *fl: fun(*jax.tree_util.tree_unflatten(tree, fl)), return_shape=True)(
        *avals
    )
    ins = [x if isinstance(x, np.ndarray) and x.dtype == object else const_objects(x) for x in flat]
    outs = evaluate(closed.jaxpr, closed.consts, ins, CasadiTarget(label))
    _, out_tree = jax.tree_util.tree_flatten(out_shape)
    return jax.tree_util.tree_unflatten(out_tree, outs)


# ---------------------------------------------------------------------- the model
_SIGNATURES = {
    "L": ("q", "qd", "p"),
    "mass_matrix": ("q", "qd", "p"),
    "energy": ("q", "qd", "p"),
    "generalized_forces": ("t", "q", "qd", "p", "u"),
    "forcing": ("t", "q", "qd", "p", "u"),
    "accelerations": ("t", "q", "qd", "p", "u"),
    "rhs": ("t", "x", "p", "u"),
}


class CasadiModel:
    """CasADi functions of a :class:`~jaxlag.LagrangianSystem`, derived by CasADi's AD.

    Attributes ``L``, ``mass_matrix``, ``energy`` (``(q, qd, p)``), ``generalized_forces``, ``forcing``,
    ``accelerations`` (``(t, q, qd, p, u)``) and ``rhs`` (``(t, x, p, u)``, ``x = (q, qd)``) are
    ``casadi.Function`` objects; ``p`` is the parameter vector in :attr:`params_names` order. The SX
    expressions are in :attr:`expressions` (symbols :attr:`t`, :attr:`q`, :attr:`qd`, :attr:`p`,
    :attr:`u`, :attr:`x`); :attr:`timings` holds the translation and derivation times in seconds.

    Args:
        system: the :class:`~jaxlag.LagrangianSystem`; its user functions are translated by
            :func:`translate`.
        params_names: the order of the parameter vector ``p`` (default: ``system.parameter_names``); it
            must hold every parameter of the system.

    Raises:
        ValueError: ``params_names`` lacks a parameter of the system.
        UnsupportedPrimitiveError: a user function uses a JAX primitive outside :data:`SUPPORTED`.

    Example:
        >>> import numpy as np, jax.numpy as jnp, jaxlag
        >>> from jaxlag.casadi import CasadiModel
        >>> pend = jaxlag.models.damped_pendulum()
        >>> model = CasadiModel(pend)
        >>> p = [pend.defaults[k] for k in model.params_names]
        >>> a = float(model.accelerations(0.0, [0.5], [0.0], p, [0.0]))
        >>> ref = float(pend.accelerations(0.0, jnp.array([0.5]), jnp.zeros(1), pend.defaults, jnp.zeros(1))[0])
        >>> bool(np.isclose(a, ref, rtol=1e-13))
        True
    """

    def __init__(self, system, params_names: Sequence[str] | None = None):
        self.system = system
        names = tuple(system.parameter_names) if params_names is None else tuple(params_names)
        missing = [k for k in system.parameter_names if k not in names]
        if missing:
            raise ValueError(
                f"{system.name}: params_names lacks {missing}; the system's parameters are "
                f"{list(system.parameter_names)}"
            )
        self.params_names = names
        n, m = system.n, system.n_inputs
        self.n, self.n_inputs = n, m
        t0 = time.perf_counter()
        self.t = ca.SX.sym("t")
        self.q = ca.SX.sym("q", n)
        self.qd = ca.SX.sym("qd", n)
        self.p = ca.SX.sym("p", len(names))
        self.u = ca.SX.sym("u", m)
        self.x = ca.vertcat(self.q, self.qd)
        t_, q_, qd_, u_ = sx_scalar(self.t), sx_elements(self.q), sx_elements(self.qd), sx_elements(self.u)
        P = {k: sx_scalar(self.p[i]) for i, k in enumerate(names)}

        def tr(fn, label, *args):
            try:
                out = translate(fn, *args, label=label)
            except UnsupportedPrimitiveError as e:
                raise UnsupportedPrimitiveError(f"{system.name}: {e}", e.primitive, e.function) from None
            except KeyError as e:
                raise KeyError(
                    f"{system.name}: {label} reads parameter {e} that is not in params_names {list(names)}"
                ) from None
            return to_sx(out)

        s = system
        if s.lagrangian is not None:
            L = tr(s.lagrangian, "lagrangian(q, qd, params)", q_, qd_, P)
        else:
            L = tr(s.kinetic, "kinetic(q, qd, params)", q_, qd_, P)
            if s.potential is not None:
                L = L - tr(s.potential, "potential(q, params)", q_, P)
        D = tr(s.dissipation, "dissipation(q, qd, params)", q_, qd_, P) if s.dissipation is not None else None
        points = []
        for i, f in enumerate(s.forces):
            r = tr(f.point, f"forces[{i}].point(q, params) ({f.name})", q_, P)
            F = tr(f.force, f"forces[{i}].force(t, q, qd, params, u) ({f.name})", t_, q_, qd_, P, u_)
            points.append((r, F))
        Qd = (
            tr(s.generalized_forces, "generalized_forces(t, q, qd, params, u)", t_, q_, qd_, P, u_)
            if s.generalized_forces is not None
            else None
        )
        t1 = time.perf_counter()

        q, qd = self.q, self.qd
        M, dL_dqd = ca.hessian(L, qd)
        dL_dq = ca.gradient(L, q)
        Q = ca.SX.zeros(n)
        for r, F in points:
            Q = Q + ca.mtimes(ca.jacobian(r, q).T, F)
        if Qd is not None:
            Q = Q + Qd
        if D is not None:
            Q = Q - ca.gradient(D, qd)
        coriolis = ca.mtimes(ca.jacobian(dL_dqd, q), qd)
        f = dL_dq - coriolis + Q
        qdd = ca.solve(M, f)
        Phi = None
        if s.constraints is not None:  # the KKT system of jaxlag.constraints, by CasADi's AD and its solver
            c = s.constraints
            Phi = tr(c.phi, "constraints phi(q, params)", q_, P)
            G = ca.jacobian(Phi, q)
            Phid = ca.mtimes(G, qd)
            gamma = -ca.mtimes(ca.jacobian(Phid, q), qd) - 2.0 * c.alpha * Phid - c.beta**2 * Phi
            mc = Phi.shape[0]
            K = ca.vertcat(ca.horzcat(M, G.T), ca.horzcat(G, ca.SX.zeros(mc, mc)))
            qdd = ca.solve(K, ca.vertcat(f, gamma))[:n]  # [q̈; −λ]
        E = ca.dot(qd, dL_dqd) - L
        self.expressions = {
            "L": L,
            "mass_matrix": M,
            "energy": E,
            "generalized_forces": Q,
            "forcing": f,
            "accelerations": qdd,
            "rhs": ca.vertcat(qd, qdd),
            "dissipation": D,
            "points": points,
            "direct_forces": Qd,
            "constraints": Phi,
        }
        sym = {"t": self.t, "q": q, "qd": qd, "p": self.p, "u": self.u}
        fns = {}
        for key, sig in _SIGNATURES.items():
            if key == "rhs":
                continue
            fns[key] = ca.Function(key, [sym[a] for a in sig], [self.expressions[key]], list(sig), [key])
        acc = fns["accelerations"]
        xs = ca.SX.sym("x", 2 * n)
        rhs_expr = ca.vertcat(xs[n:], acc(self.t, xs[:n], xs[n:], self.p, self.u))
        fns["rhs"] = ca.Function("rhs", [self.t, xs, self.p, self.u], [rhs_expr], ["t", "x", "p", "u"], ["xdot"])
        self._rhs_x = xs
        self._rhs_expr = rhs_expr
        self.functions = fns
        for key, fn in fns.items():
            setattr(self, key, fn)
        t2 = time.perf_counter()
        self.timings = {"translate_s": t1 - t0, "derive_s": t2 - t1, "total_s": t2 - t0}

    # ------------------------------------------------------------------ helpers
    @property
    def time_dependent(self) -> bool:
        """Whether the right-hand side depends on ``t`` (a time-dependent force)."""
        return bool(ca.depends_on(self._rhs_expr, self.t))

    def param_vector(self, params) -> np.ndarray:
        """Parameter vector in :attr:`params_names` order from a dict (or a sequence, checked)."""
        if isinstance(params, Mapping):
            missing = [k for k in self.params_names if k not in params]
            if missing:
                raise KeyError(
                    f"{self.system.name}: params lack {missing}; the parameters are {list(self.params_names)}"
                )
            return np.array([float(params[k]) for k in self.params_names])
        v = np.asarray(params, dtype=float).ravel()
        if v.shape != (len(self.params_names),):
            raise ValueError(
                f"params vector must have {len(self.params_names)} entries {list(self.params_names)}; got {v.shape}"
            )
        return v

    def evaluate(self, name: str, *args):
        """Evaluate function ``name`` at NumPy arguments (params as a dict or a vector).

        ``L`` and ``energy`` return a float, ``mass_matrix`` an ``(n, n)`` array, the others 1-D arrays.
        ``u`` may be omitted (zero inputs).
        """
        if name not in _SIGNATURES:
            raise KeyError(f"unknown function {name!r}; choose one of {list(_SIGNATURES)}")
        sig = _SIGNATURES[name]
        if len(args) == len(sig) - 1 and sig[-1] == "u":
            args = (*args, np.zeros(self.n_inputs))
        if len(args) != len(sig):
            raise TypeError(f"{name} takes arguments {sig}; got {len(args)} values")
        vals = []
        for a, v in zip(sig, args, strict=True):
            if a == "p":
                vals.append(self.param_vector(v))
            else:
                vals.append(np.asarray(v, dtype=float).reshape(-1))
        out = np.asarray(self.functions[name](*vals).full())
        if name in ("L", "energy"):
            return float(out[0, 0])
        if name == "mass_matrix":
            return out
        return out.ravel()


# ---------------------------------------------------------------------- C export
def export_c(
    system,
    path,
    name: str = "rhs",
    *,
    with_time: bool = False,
    header: bool = False,
    model: CasadiModel | None = None,
    options: Mapping | None = None,
):
    """Write C source of the first-order right-hand side through ``casadi.CodeGenerator``.

    The generated function ``name`` has inputs ``x`` (state ``(q, qd)``, ``2n``), ``p`` (parameters in
    ``system.parameter_names`` order) and ``u`` (``n_inputs``), and output ``xdot`` (``2n``); with
    ``with_time=True`` a scalar ``t`` comes first (required when a force depends on time). It follows
    CasADi's C API (``int name(const casadi_real** arg, casadi_real** res, casadi_int* iw,
    casadi_real* w, int mem)`` plus ``name_work``/``name_n_in``/...), with no dependency on CasADi.
    ``header=True`` also writes ``<stem>.h``. Returns the path of the ``.c`` file.

    Args:
        system: the :class:`~jaxlag.LagrangianSystem`.
        path: the file to write (``.c`` is appended when missing).
        name: the C function's name.
        with_time: give the function a first input ``t``.
        header: also write the header ``<stem>.h``.
        model: a prebuilt :class:`CasadiModel` of ``system`` (default: built here).
        options: extra ``casadi.CodeGenerator`` options.

    Returns:
        The path of the ``.c`` file, as a string.

    Raises:
        ValueError: the right-hand side depends on time and ``with_time`` is ``False``.
        OSError: the file cannot be written.

    Example:
        >>> import os, tempfile, jaxlag
        >>> from jaxlag.casadi import export_c
        >>> path = export_c(jaxlag.models.damped_pendulum(), os.path.join(tempfile.mkdtemp(), "pend"))
        >>> path.endswith("pend.c"), "int rhs(" in open(path).read()
        (True, True)
    """
    model = model or CasadiModel(system)
    path = os.fspath(path)
    if not path.endswith(".c"):
        path = path + ".c"
    if model.time_dependent and not with_time:
        raise ValueError(
            f"{system.name}: the right-hand side depends on time t (a time-dependent force); "
            "pass with_time=True to export name(t, x, p, u)"
        )
    n = system.n
    x = ca.SX.sym("x", 2 * n)
    t = ca.SX.sym("t")
    xdot = model.rhs(t, x, model.p, model.u)
    if with_time:
        fn = ca.Function(name, [t, x, model.p, model.u], [xdot], ["t", "x", "p", "u"], ["xdot"])
    else:
        fn = ca.Function(name, [x, model.p, model.u], [ca.substitute(xdot, t, 0.0)], ["x", "p", "u"], ["xdot"])
    d, base = os.path.split(os.path.abspath(path))
    opts = {"with_header": bool(header)}
    opts.update(options or {})
    cg = ca.CodeGenerator(base, opts)
    cg.add(fn)
    cg.generate(d + os.sep)
    return path


# ---------------------------------------------------------------------- C compilation (CasADi jit)
_JIT_DIR: str | None = None


def jit_directory() -> str:
    """The private temporary directory of this process for CasADi's JIT build files (created on first use,
    removed with its contents at interpreter exit).

    Returns:
        The directory's path.

    Raises:
        OSError: the temporary directory cannot be created.

    Example:
        >>> import os
        >>> from jaxlag.casadi import jit_directory
        >>> os.path.isdir(jit_directory()) and jit_directory() == jit_directory()
        True
    """
    global _JIT_DIR
    if _JIT_DIR is None or not os.path.isdir(_JIT_DIR):
        _JIT_DIR = tempfile.mkdtemp(prefix="jaxlag-casadi-jit-")
        atexit.register(shutil.rmtree, _JIT_DIR, True)
    return _JIT_DIR


def with_jit_directory(options: Mapping | None) -> dict:
    """A copy of CasADi ``Function``/``nlpsol`` options in which a ``jit`` build with the ``shell`` compiler
    writes its files into :func:`jit_directory` (``jit_options["directory"]``, unless given) and CasADi's own
    removal of them is off (``jit_cleanup``, ``jit_options["cleanup"]``; the directory is removed at exit).
    Options without ``jit`` or with another compiler are returned unchanged (copied).

    Args:
        options: CasADi options, or ``None``.

    Returns:
        The new options dict.

    Raises:
        Nothing; options are not validated here (CasADi does that).

    Example:
        >>> from jaxlag.casadi import jit_directory, with_jit_directory
        >>> opts = with_jit_directory({"jit": True, "compiler": "shell"})
        >>> opts["jit_options"]["directory"].startswith(jit_directory())
        True
    """
    opts = dict(options or {})
    if not opts.get("jit") or opts.get("compiler", "clang") != "shell":
        return opts
    jo = dict(opts.get("jit_options") or {})
    if "directory" not in jo:
        jo["directory"] = jit_directory() + os.sep
        jo.setdefault("cleanup", False)
        opts.setdefault("jit_cleanup", False)
    opts["jit_options"] = jo
    return opts


def jit_options(flags: Sequence[str] = ("-O1",), **options) -> dict:
    """Options that compile a CasADi ``Function`` (or an ``nlpsol``'s functions, with :func:`build_jit`) to C
    with the system compiler (``compiler="shell"``, ``flags``), the build files in :func:`jit_directory`.

    Args:
        flags: compiler flags.
        **options: further CasADi options, overriding the defaults.

    Returns:
        The options dict.

    Raises:
        Nothing here; a missing C compiler fails when CasADi builds the function.

    Example:
        >>> from jaxlag.casadi import jit_options
        >>> o = jit_options(("-O2",))
        >>> o["jit"], o["compiler"], o["jit_options"]["flags"]
        (True, 'shell', ['-O2'])
    """
    base = {
        "jit": True,
        "compiler": "shell",
        "jit_temp_suffix": True,
        "jit_options": {"flags": list(flags), "verbose": False},
    }
    base.update(options)
    return with_jit_directory(base)


def build_jit(build: Callable[[dict], ca.Function], options: Mapping | None) -> ca.Function:
    """``build(with_jit_directory(options))``, then move the generated C that an ``nlpsol`` wrote to the working
    directory into :func:`jit_directory` (see the module docstring). For example
    ``build_jit(lambda o: casadi.nlpsol("s", "ipopt", nlp, o), jit_options())``.

    Args:
        build: makes the CasADi function from an options dict.
        options: CasADi options (with or without ``jit``).

    Returns:
        What ``build`` returns.

    Raises:
        Whatever ``build`` raises (e.g. CasADi's error when no C compiler is found).

    Example:
        >>> import casadi as ca
        >>> from jaxlag.casadi import build_jit
        >>> x = ca.SX.sym("x")
        >>> f = build_jit(lambda o: ca.Function("f", [x], [x**2], o), None)  # no jit: built as is
        >>> float(f(3.0))
        9.0
    """
    opts = with_jit_directory(options)
    jo = opts.get("jit_options") or {}
    d = jo.get("directory") if opts.get("jit") else None
    if not d or not os.path.isdir(d):
        return build(opts)
    cwd = os.getcwd()
    before = set(os.listdir(d))
    try:
        return build(opts)
    finally:
        # CasADi reserves each name in the directory (mkstemps), then writes an nlpsol's code under the same
        # name in the working directory: move every such file to its reserved place
        for name in sorted(set(os.listdir(d)) - before):
            stray = os.path.join(cwd, name)
            if name.endswith(".c") and os.path.isfile(stray) and not os.path.samefile(cwd, d):
                os.replace(stray, os.path.join(d, name))
