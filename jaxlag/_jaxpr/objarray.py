"""Primitives on NumPy object arrays of scalars, shared by every target of the interpreter.

Array values are held as object arrays whose elements are the target's scalars (JAX scalars for the
scalarizer, ``casadi.SX`` or Python numbers for the CasADi translation). Everything that only moves
elements around is the same for all targets and lives here: :func:`structural` (the primitives of
:data:`~jaxlag._jaxpr.primitives.STRUCTURAL`, given the target's scalar ``add``/``mul``/``max``/``min``
for the contractions) and :func:`movement` (gathers and scatters with constant indices). Both return
``None`` for a case they do not handle, so the caller takes its fallback.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from functools import reduce

import numpy as np

__all__ = ["structural", "movement", "dot_general", "pad", "reduce_axes"]


def dot_general(a, b, dimension_numbers, add: Callable = operator.add, mul: Callable = operator.mul):
    """``lax.dot_general`` as explicit sums of scalar products."""
    (lc, rc), (lb, rb) = dimension_numbers
    lf = [i for i in range(a.ndim) if i not in lc and i not in lb]
    rf = [i for i in range(b.ndim) if i not in rc and i not in rb]
    A = np.transpose(a, list(lb) + lf + list(lc))
    Bm = np.transpose(b, list(rb) + list(rc) + rf)
    bs = [a.shape[i] for i in lb]
    nb = int(np.prod(bs)) if bs else 1
    fa = [a.shape[i] for i in lf]
    fb = [b.shape[i] for i in rf]
    nc = int(np.prod([a.shape[i] for i in lc])) if lc else 1
    A = A.reshape(nb, int(np.prod(fa)) if fa else 1, nc)
    Bm = Bm.reshape(nb, nc, int(np.prod(fb)) if fb else 1)
    out = np.empty((nb, A.shape[1], Bm.shape[2]), dtype=object)
    for i in range(nb):
        for j in range(A.shape[1]):
            for k in range(Bm.shape[2]):
                terms = [mul(A[i, j, c], Bm[i, c, k]) for c in range(nc)]
                out[i, j, k] = reduce(add, terms) if terms else 0.0
    return out.reshape(tuple(bs) + tuple(fa) + tuple(fb))


def pad(x, padval, padding_config):
    """``lax.pad`` (low, high and interior padding; negative amounts crop)."""
    for axis, (lo, hi, interior) in enumerate(padding_config):
        n = x.shape[axis]
        if interior > 0 and n > 1:
            size = n + (n - 1) * interior
            shape = list(x.shape)
            shape[axis] = size
            y = np.empty(shape, dtype=object)
            y[...] = padval
            idx = [slice(None)] * x.ndim
            idx[axis] = slice(0, size, interior + 1)
            y[tuple(idx)] = x
            x = y
        for amount, at_start in ((lo, True), (hi, False)):
            if amount > 0:
                shape = list(x.shape)
                shape[axis] = amount
                block = np.empty(shape, dtype=object)
                block[...] = padval
                x = np.concatenate([block, x] if at_start else [x, block], axis=axis)
            elif amount < 0:
                idx = [slice(None)] * x.ndim
                idx[axis] = slice(-amount, None) if at_start else slice(0, x.shape[axis] + amount)
                x = x[tuple(idx)]
    return x


def reduce_axes(x, axes, op: Callable):
    """Reduce ``x`` over ``axes`` with the binary ``op``."""
    axes = tuple(axes)
    if not axes:
        return x
    moved = np.moveaxis(x, axes, tuple(range(x.ndim - len(axes), x.ndim)))
    keep = moved.shape[: x.ndim - len(axes)]
    flat = moved.reshape(keep + (-1,))
    out = np.empty(keep, dtype=object)
    for idx in np.ndindex(*keep):
        out[idx] = reduce(op, list(flat[idx]))
    return out


def _iota(params, out_aval):
    d = params["dimension"]
    vals = np.broadcast_to(
        np.reshape(np.arange(out_aval.shape[d]), [-1 if i == d else 1 for i in range(len(out_aval.shape))]),
        out_aval.shape,
    )
    vals = vals.astype(out_aval.dtype)
    out = np.empty(vals.shape, dtype=object)
    for idx in np.ndindex(*vals.shape):
        out[idx] = vals[idx]
    return out


def structural(
    name,
    ins,
    params,
    out_avals=None,
    *,
    add: Callable = operator.add,
    fmax: Callable = max,
    fmin: Callable = min,
    mul: Callable = operator.mul,
):
    """Evaluate a structural primitive on object arrays; ``None`` if ``name`` is not one."""
    x = ins[0] if ins else None
    if name == "slice":
        strides = params.get("strides") or (1,) * x.ndim
        return [
            x[
                tuple(
                    slice(s, e, st)
                    for s, e, st in zip(params["start_indices"], params["limit_indices"], strides, strict=True)
                )
            ]
        ]
    if name == "squeeze":
        return [np.squeeze(x, axis=tuple(params["dimensions"]))]
    if name == "reshape":
        if params.get("dimensions") not in (None, ()):
            return None
        return [np.reshape(x, params["new_sizes"])]
    if name == "broadcast_in_dim":
        shape, dims = params["shape"], params["broadcast_dimensions"]
        tmp = [1] * len(shape)
        for i, d in enumerate(dims):
            tmp[d] = x.shape[i]
        return [np.broadcast_to(np.reshape(x, tmp), shape).copy()]
    if name == "transpose":
        return [np.transpose(x, params["permutation"])]
    if name == "concatenate":
        return [np.concatenate(ins, axis=params["dimension"])]
    if name == "pad":
        return [pad(x, ins[1][()], params["padding_config"])]
    if name == "rev":
        return [np.flip(x, axis=tuple(params["dimensions"]))]
    if name == "split":
        cuts = np.cumsum(params["sizes"])[:-1]
        return list(np.split(x, cuts, axis=params["axis"]))
    if name == "stack":
        return [np.stack(ins, axis=params.get("axis", 0))]
    if name == "unstack":
        ax = params.get("axis", 0)
        return [np.take(x, i, axis=ax) for i in range(x.shape[ax])]
    if name == "iota" and out_avals is not None:
        return [_iota(params, out_avals[0])]
    if name == "dot_general":
        return [dot_general(ins[0], ins[1], params["dimension_numbers"], add, mul)]
    if name == "reduce_sum":
        return [reduce_axes(x, params["axes"], add)]
    if name == "reduce_prod":
        return [reduce_axes(x, params["axes"], mul)]
    if name == "reduce_max":
        return [reduce_axes(x, params["axes"], fmax)]
    if name == "reduce_min":
        return [reduce_axes(x, params["axes"], fmin)]
    return None


#: Operand positions that hold data (the others are indices) of the movement primitives.
MOVEMENT_DATA = {"gather": (0,), "dynamic_slice": (0,), "dynamic_update_slice": (0, 1), "scatter": (0, 2)}


def movement(eqn, ins, is_constant: Callable) -> list | None:
    """Data movement with constant indices (``gather``, ``dynamic_slice``, ``dynamic_update_slice``, plain
    ``scatter``): run the primitive on element ids (exact in float64) and pick the elements they name.

    ``is_constant(element)`` tells a target's constants from its symbols. ``None`` (take the fallback)
    when an index operand is not constant, the data are not float64, or the scatter combines values.
    """
    import jax

    name = eqn.primitive.name
    data_pos = MOVEMENT_DATA[name]
    if name == "scatter" and eqn.params.get("update_jaxpr") is not None:
        return None
    if any(not all(is_constant(e) for e in a.ravel()) for i, a in enumerate(ins) if i not in data_pos):
        return None
    if any(np.dtype(eqn.invars[i].aval.dtype) != np.float64 for i in data_pos):
        return None
    pool, args, offset = [], [], 0
    for i, a in enumerate(ins):
        if i in data_pos:
            ids = np.arange(offset, offset + a.size, dtype=np.float64).reshape(a.shape)
            offset += a.size
            pool.extend(a.ravel())
            args.append(ids)
        else:
            args.append(np.asarray(a.tolist() if a.ndim else a[()], dtype=eqn.invars[i].aval.dtype))
    with jax.ensure_compile_time_eval():  # concrete ids, also inside the scalarizer's trace
        res = np.asarray(eqn.primitive.bind(*args, **eqn.params))
    out = np.empty(res.shape, dtype=object)
    for idx in np.ndindex(*res.shape):
        v = float(res[idx])
        k = int(v) if np.isfinite(v) and v == int(v) and 0 <= v < offset else None
        out[idx] = pool[k] if k is not None else v  # not an id: a fill value
    return [out]
