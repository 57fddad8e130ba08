"""Generated C kernels for batches of RK4 trajectories and their forward sensitivities (private).

What: :func:`rk4_path` is a drop-in for :func:`jaxlag.sensitivity.rk4_path` (``path(params, y0, t0s,
t1s, U) -> ys``, a ``jax.custom_jvp`` function) whose primal and JVP run in C, compiled once per model
with the system compiler and called through ``jax.ffi`` from the compiled program. Under ``vmap`` the
call receives the whole batch (``vmap_method="broadcast_all"``), and the kernel runs it in blocks of
``LANES`` elements, one element per SIMD lane: every scalar of the vector field is a lane vector (struct
of arrays, the batch innermost, :mod:`jaxlag._jaxpr.c`).

* primal kernel: classical RK4, ``substeps`` steps per sample interval, the arithmetic of
  :func:`jaxlag.integrators.rk4_step` operation by operation (stage ``y + (c·h)·k``, end
  ``y + (h/6)·(k₁ + 2(k₂ + k₃) + k₄)``), the ``system.rhs`` scalarized by the C target;
* sensitivity kernel: the same step and the forward sensitivities ``S = ∂y/∂(θ_live, y0)`` of the
  discrete RK4 map (the stage Jacobians ``[∂f/∂y | ∂f/∂θ]`` from the scalarized reverse-mode Jacobian of
  the accelerations, chained through the stages: ``dk_j = F_j dy_j + [G_j | 0]``), so the tangent is
  ``S·(δθ, δy0)`` — what :mod:`jaxlag.sensitivity` computes, in another order (equal to round-off).

Flags: ``-O3 -march=native -mprefer-vector-width=512 -ffp-contract=off -fno-math-errno
-fno-trapping-math -fopenmp-simd`` (:data:`CFLAGS`): IEEE arithmetic (no ``-ffast-math``, no fused
multiply-add contraction), so the kernels agree with the XLA path to round-off. Trig: ``trig="fast"``
(default) evaluates sin/cos by :mod:`jaxlag.fastmath`'s algorithm in C (<= 1 ulp, vectorised with the
rest; the XLA path's Jacobians use the same functions), ``trig="ieee"`` by libm (a scalar call per lane).

Build and cache: the generated source and the FFI shim (a small C++ handler against
``jax.ffi.include_dir()``, built once per jax version; the kernel's address and a hash of its source are
its attributes, so the persistent compilation cache never mixes two kernels) are compiled into
``$XDG_CACHE_HOME/jaxlag/kernels`` (default ``~/.cache``; ``JAXLAG_KERNEL_CACHE`` overrides), named by a
hash of the source and flags, written atomically (a temporary file renamed). No compiler, a failed build
or a primitive the generator does not translate raise :class:`KernelUnavailable` (internal;
``identification.fit_batch(kernel="auto")`` then takes the XLA path and reports why).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero

from ._jaxpr.c import C_FAST_TRIG, FAST_TRIG_SOURCE, CUnsupportedError, lane_function

__all__ = ["KernelUnavailable", "rk4_path", "compiler", "available", "unsupported", "LANES", "CFLAGS"]

#: float64 lanes per block (AVX-512: one register; two AVX2 registers)
LANES = 8
CFLAGS = (
    "-O3",
    "-march=native",
    "-mprefer-vector-width=512",
    "-ffp-contract=off",
    "-fno-math-errno",
    "-fno-trapping-math",
    "-fopenmp-simd",
    "-fPIC",
    "-shared",
)
_TARGET = "jaxlag_lane_call"
_LOCK = threading.RLock()


class KernelUnavailable(RuntimeError):
    """The C kernel cannot be used: no compiler, a failed build, or a model the generator does not translate."""


def compiler() -> str | None:
    """The C compiler: ``$CC``, else ``gcc``, else ``cc`` (``None``: none on ``PATH``)."""
    for c in (os.environ.get("CC"), "gcc", "cc"):
        if c and shutil.which(c):
            return shutil.which(c)
    return None


def _cxx() -> str | None:
    for c in (os.environ.get("CXX"), "g++", "c++"):
        if c and shutil.which(c):
            return shutil.which(c)
    return None


def available() -> str | None:
    """``None`` when kernels can be built here, else the reason (no C or C++ compiler)."""
    if compiler() is None:
        return "no C compiler (gcc or cc, or $CC) on PATH"
    if _cxx() is None:
        return "no C++ compiler (g++ or c++, or $CXX) on PATH for the jax.ffi shim"
    return None


def cache_dir() -> str:
    root = os.environ.get("JAXLAG_KERNEL_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "jaxlag", "kernels"
    )
    os.makedirs(root, exist_ok=True)
    return root


def _build(source: str, suffix: str, cmd_head: list[str], extra: list[str]) -> str:
    """Compile ``source`` into the cache (by hash of source and command); return the library path."""
    key = hashlib.sha256("\0".join([source, *cmd_head, *extra, jax.__version__]).encode()).hexdigest()[:24]
    path = os.path.join(cache_dir(), f"{key}.so")
    if os.path.exists(path):
        return path
    with tempfile.TemporaryDirectory(dir=cache_dir()) as tmp:
        src = os.path.join(tmp, f"k{suffix}")
        with open(src, "w") as fh:
            fh.write(source)
        out = os.path.join(tmp, "k.so")
        proc = subprocess.run([*cmd_head, src, "-o", out, *extra], capture_output=True, text=True)
        if proc.returncode != 0:
            raise KernelUnavailable(f"the C kernel did not compile ({cmd_head[0]}): {proc.stderr.strip()[-2000:]}")
        os.replace(out, path)  # atomic: another process sees the old state or the whole library
    return path


_SHIM = r"""
#include <cstdint>
#include "xla/ffi/api/ffi.h"
namespace ffi = xla::ffi;
typedef int (*lane_kernel)(int64_t n, const int64_t *counts, const double *const *ins, double *const *outs);
// fn: the kernel's address; key: a hash of its source, so that two kernels never share a compiled program
// (the persistent compilation cache keys programs by their HLO, which holds both attributes)
static ffi::Error Impl(ffi::RemainingArgs args, ffi::RemainingRets rets, int64_t fn, int64_t key) {
  const size_t na = args.size(), nr = rets.size();
  if (na + nr > 32) return ffi::Error(ffi::ErrorCode::kInvalidArgument, "jaxlag lane kernel: too many buffers");
  int64_t counts[32];
  const double *ins[32];
  double *outs[32];
  for (size_t i = 0; i < na; ++i) {
    auto b = args.get<ffi::AnyBuffer>(i);
    if (b.has_error()) return b.error();
    if (b->element_type() != ffi::DataType::F64)
      return ffi::Error(ffi::ErrorCode::kInvalidArgument, "jaxlag lane kernel: float64 operands only");
    ins[i] = static_cast<const double *>(b->untyped_data());
    counts[i] = static_cast<int64_t>(b->element_count());
  }
  for (size_t i = 0; i < nr; ++i) {
    auto r = rets.get<ffi::AnyBuffer>(i);
    if (r.has_error()) return r.error();
    outs[i] = static_cast<double *>((*r)->untyped_data());
    counts[na + i] = static_cast<int64_t>((*r)->element_count());
  }
  (void)key;
  int rc = reinterpret_cast<lane_kernel>(static_cast<intptr_t>(fn))(static_cast<int64_t>(na), counts, ins, outs);
  if (rc != 0) return ffi::Error(ffi::ErrorCode::kInvalidArgument, "jaxlag lane kernel: operand sizes do not match");
  return ffi::Error::Success();
}
XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxlag_lane_call, Impl,
                              ffi::Ffi::Bind().RemainingArgs().RemainingRets().Attr<int64_t>("fn").Attr<int64_t>("key"));
"""


@lru_cache(maxsize=1)
def _shim() -> ctypes.CDLL:
    """Build (once per jax version, cached on disk), load and register the ``jax.ffi`` handler."""
    reason = available()
    if reason:
        raise KernelUnavailable(reason)
    path = _build(
        _SHIM, ".cc", [_cxx(), "-O2", "-std=c++17", "-w", "-fPIC", "-shared", f"-I{jax.ffi.include_dir()}"], []
    )
    lib = ctypes.cdll.LoadLibrary(path)
    jax.ffi.register_ffi_target(_TARGET, jax.ffi.pycapsule(lib.jaxlag_lane_call), platform="cpu")
    return lib


# ---------------------------------------------------------------------- the generated source
_TEMPLATE = r"""
/* generated by jaxlag._ckernel for %(label)s: RK4 (%(sub)d substeps) and forward sensitivities, %(lanes)d lanes */
#include <math.h>
#include <stdint.h>
#define L %(lanes)d
#define NS %(ns)d
#define N2 %(n2)d
#define NP %(np)d
#define NPL %(npl)d
#define NQ %(nq)d
#define Y0LIVE %(y0live)d
#define M %(m)d
#define SUB %(sub)d
#define W (3 * M * SUB)
#define NIN (1 + NS + NP + M)
#define NROW (NS - N2)
#define NC (NS + NPL)
%(trig)s
%(field)s
%(jac)s

static const double CST[4] = {0.0, 0.5, 0.5, 1.0};
static const int SLOT[4] = {0, 1, 1, 2};

static int sizes(const int64_t *cnt, int64_t *B, int64_t *N1) {
    if (cnt[1] %% NS) return 1;
    *B = cnt[1] / NS;
    if (*B == 0) { *N1 = 0; return 0; }
    *N1 = cnt[2] / *B;
    if (cnt[0] != *B * NP || cnt[2] != *B * *N1 || cnt[3] != *B * *N1 || cnt[4] != *B * *N1 * W) return 1;
    return 0;
}

/* ins: th (B, NP), y0 (B, NS), t0s (B, N1), t1s (B, N1), U (B, N1, W); outs: ys (B, N1, NS) */
int jaxlag_primal(int64_t n, const int64_t *cnt, const double *const *ins, double *const *outs) {
    int64_t B, N1;
    if (n != 5 || sizes(cnt, &B, &N1) || cnt[5] != B * N1 * NS) return 1;
    const double *th = ins[0], *y0 = ins[1], *t0s = ins[2], *t1s = ins[3], *U = ins[4];
    double *ys = outs[0];
    for (int64_t b0 = 0; b0 < B; b0 += L) {
        int64_t idx[L];
        double in[NIN][L], y[NS][L], k[4][NS][L], fo[NS][L], t0[L], h[L];
        for (int l = 0; l < L; ++l) idx[l] = b0 + l < B ? b0 + l : B - 1;
        for (int p = 0; p < NP; ++p)
            for (int l = 0; l < L; ++l) in[1 + NS + p][l] = th[idx[l] * NP + p];
        for (int c = 0; c < NS; ++c)
            for (int l = 0; l < L; ++l) y[c][l] = y0[idx[l] * NS + c];
        for (int64_t i = 0; i < N1; ++i) {
            for (int l = 0; l < L; ++l) {
                t0[l] = t0s[idx[l] * N1 + i];
                h[l] = (t1s[idx[l] * N1 + i] - t0[l]) / SUB;
            }
            for (int kk = 0; kk < SUB; ++kk) {
                for (int s = 0; s < 4; ++s) {
                    _Pragma("omp simd") for (int l = 0; l < L; ++l) {
                        const double t = t0[l] + (double)kk * h[l];
                        in[0][l] = s == 0 ? t : (s == 3 ? t + h[l] : t + 0.5 * h[l]);
                    }
                    for (int c = 0; c < NS; ++c) {
                        _Pragma("omp simd") for (int l = 0; l < L; ++l)
                            in[1 + c][l] = s == 0 ? y[c][l] : y[c][l] + (CST[s] * h[l]) * k[s - 1][c][l];
                    }
                    for (int j = 0; j < M; ++j)
                        for (int l = 0; l < L; ++l)
                            in[1 + NS + NP + j][l] = U[(idx[l] * N1 + i) * W + 3 * M * kk + SLOT[s] * M + j];
                    field(&in[0][0], &fo[0][0]);
                    for (int c = 0; c < NS; ++c)
                        _Pragma("omp simd") for (int l = 0; l < L; ++l) k[s][c][l] = fo[c][l];
                }
                for (int c = 0; c < NS; ++c)
                    _Pragma("omp simd") for (int l = 0; l < L; ++l)
                        y[c][l] = y[c][l] + (h[l] / 6.0) * (k[0][c][l] + 2.0 * (k[1][c][l] + k[2][c][l]) + k[3][c][l]);
            }
            for (int l = 0; l < L && b0 + l < B; ++l)
                for (int c = 0; c < NS; ++c) ys[((b0 + l) * N1 + i) * NS + c] = y[c][l];
        }
    }
    return 0;
}

/* as jaxlag_primal, and outs[1]: S (B, N1, NS, NQ), S = d y / d (th[LIVE], y0 if Y0LIVE) */
int jaxlag_sens(int64_t n, const int64_t *cnt, const double *const *ins, double *const *outs) {
    int64_t B, N1;
    if (n != 5 || sizes(cnt, &B, &N1) || cnt[5] != B * N1 * NS || cnt[6] != B * N1 * NS * NQ) return 1;
    const double *th = ins[0], *y0 = ins[1], *t0s = ins[2], *t1s = ins[3], *U = ins[4];
    double *ys = outs[0], *So = outs[1];
    for (int64_t b0 = 0; b0 < B; b0 += L) {
        int64_t idx[L];
        double in[NIN][L], y[NS][L], k[4][NS][L], fo[NS + NROW * NC][L], t0[L], h[L];
        double S[NS][NQ][L], Ss[NS][NQ][L], dk[NS][NQ][L], T[NS][NQ][L];
        for (int l = 0; l < L; ++l) idx[l] = b0 + l < B ? b0 + l : B - 1;
        for (int p = 0; p < NP; ++p)
            for (int l = 0; l < L; ++l) in[1 + NS + p][l] = th[idx[l] * NP + p];
        for (int c = 0; c < NS; ++c) {
            for (int l = 0; l < L; ++l) y[c][l] = y0[idx[l] * NS + c];
            for (int q = 0; q < NQ; ++q)
                for (int l = 0; l < L; ++l) S[c][q][l] = (Y0LIVE && q == NPL + c) ? 1.0 : 0.0;
        }
        for (int64_t i = 0; i < N1; ++i) {
            for (int l = 0; l < L; ++l) {
                t0[l] = t0s[idx[l] * N1 + i];
                h[l] = (t1s[idx[l] * N1 + i] - t0[l]) / SUB;
            }
            for (int kk = 0; kk < SUB; ++kk) {
                for (int s = 0; s < 4; ++s) {
                    _Pragma("omp simd") for (int l = 0; l < L; ++l) {
                        const double t = t0[l] + (double)kk * h[l];
                        in[0][l] = s == 0 ? t : (s == 3 ? t + h[l] : t + 0.5 * h[l]);
                    }
                    for (int c = 0; c < NS; ++c) {
                        _Pragma("omp simd") for (int l = 0; l < L; ++l)
                            in[1 + c][l] = s == 0 ? y[c][l] : y[c][l] + (CST[s] * h[l]) * k[s - 1][c][l];
                        for (int q = 0; q < NQ; ++q)
                            _Pragma("omp simd") for (int l = 0; l < L; ++l)
                                Ss[c][q][l] = s == 0 ? S[c][q][l] : S[c][q][l] + (CST[s] * h[l]) * dk[c][q][l];
                    }
                    for (int j = 0; j < M; ++j)
                        for (int l = 0; l < L; ++l)
                            in[1 + NS + NP + j][l] = U[(idx[l] * N1 + i) * W + 3 * M * kk + SLOT[s] * M + j];
                    field_jac(&in[0][0], &fo[0][0]);
                    for (int c = 0; c < NS; ++c)
                        _Pragma("omp simd") for (int l = 0; l < L; ++l) k[s][c][l] = fo[c][l];
                    /* dk = F Ss + [G | 0]: rows < N2 are the velocities (dk = Ss[r + N2]) */
                    for (int r = 0; r < NS; ++r)
                        for (int q = 0; q < NQ; ++q) {
                            if (r < N2) {
                                _Pragma("omp simd") for (int l = 0; l < L; ++l) dk[r][q][l] = Ss[r + N2][q][l];
                                continue;
                            }
                            const double *Jr = fo[NS + (r - N2) * NC];
                            double acc[L];
                            _Pragma("omp simd") for (int l = 0; l < L; ++l)
                                acc[l] = q < NPL ? Jr[(NS + q) * L + l] : 0.0;
                            for (int c = 0; c < NS; ++c)
                                _Pragma("omp simd") for (int l = 0; l < L; ++l) acc[l] += Jr[c * L + l] * Ss[c][q][l];
                            _Pragma("omp simd") for (int l = 0; l < L; ++l) dk[r][q][l] = acc[l];
                        }
                    const double wgt = (s == 0 || s == 3) ? 1.0 : 2.0;
                    for (int c = 0; c < NS; ++c)
                        for (int q = 0; q < NQ; ++q)
                            _Pragma("omp simd") for (int l = 0; l < L; ++l)
                                T[c][q][l] = s == 0 ? dk[c][q][l] : T[c][q][l] + wgt * dk[c][q][l];
                }
                for (int c = 0; c < NS; ++c) {
                    _Pragma("omp simd") for (int l = 0; l < L; ++l)
                        y[c][l] = y[c][l] + (h[l] / 6.0) * (k[0][c][l] + 2.0 * (k[1][c][l] + k[2][c][l]) + k[3][c][l]);
                    for (int q = 0; q < NQ; ++q)
                        _Pragma("omp simd") for (int l = 0; l < L; ++l) S[c][q][l] += (h[l] / 6.0) * T[c][q][l];
                }
            }
            for (int l = 0; l < L && b0 + l < B; ++l)
                for (int c = 0; c < NS; ++c) {
                    ys[((b0 + l) * N1 + i) * NS + c] = y[c][l];
                    for (int q = 0; q < NQ; ++q) So[(((b0 + l) * N1 + i) * NS + c) * NQ + q] = S[c][q][l];
                }
        }
    }
    return 0;
}
"""


def _programs(system, treedef, n_leaves: int, live: tuple, ns: int, m: int):
    """The scalarized field and field-plus-Jacobian programs as closed jaxprs on scalar inputs
    ``(t, y_0…, θ_0…, u_0…)``: ``f`` (ns outputs), and ``f, [∂f_r/∂y | ∂f_r/∂θ_live]`` for the rows
    ``r ≥ n`` (a second-order system's accelerations; the first ``n`` rows are the velocities)."""
    n2 = system.n

    def call(t, ys, ths, us):
        params = jax.tree_util.tree_unflatten(treedef, list(ths))
        u = jnp.stack(us) if us else jnp.zeros((0,), jnp.float64)
        f = system.rhs(t, jnp.stack(ys), params, u)
        return tuple(f[i] for i in range(ns))

    def field(t, ys, ths, us):
        return call(t, ys, ths, us)

    def field_jac(t, ys, ths, us):
        def g(ys_, thl):
            th = list(ths)
            for i, v in zip(live, thl, strict=True):
                th[i] = v
            return call(t, ys_, th, us)

        outs, pullback = jax.vjp(g, ys, tuple(ths[i] for i in live))
        ents = []
        for r in range(n2, ns):
            dys, dths = pullback(tuple(jnp.ones_like(o) if j == r else jnp.zeros_like(o) for j, o in enumerate(outs)))
            ents.extend([*dys, *dths])
        return (*outs, *ents)

    sc = jax.ShapeDtypeStruct((), jnp.float64)
    args = (sc, (sc,) * ns, (sc,) * n_leaves, (sc,) * m)
    # the C target scalarizes as it translates (one statement per scalar operation, folded and shared)
    return jax.make_jaxpr(field)(*args), jax.make_jaxpr(field_jac)(*args)


class _Kernel:
    def __init__(self, lib, path, nq, key):
        self.lib = lib
        self.path = path
        self.nq = nq
        self.key = key
        self.primal = ctypes.cast(lib.jaxlag_primal, ctypes.c_void_p).value
        self.sens = ctypes.cast(lib.jaxlag_sens, ctypes.c_void_p).value


@lru_cache(maxsize=64)
def kernel_source(
    system, substeps: int, treedef, n_leaves: int, live: tuple, y0_live: bool, ns: int, m: int, trig: str = "fast"
) -> str:
    """The generated C source (raises :class:`~jaxlag._jaxpr.c.CUnsupportedError` for an untranslatable model)."""
    fp, fjp = _programs(system, treedef, n_leaves, live, ns, m)
    label = f"{type(system).__name__} rhs"
    rules = C_FAST_TRIG if trig == "fast" else None
    with jax.ensure_compile_time_eval():  # constant equations evaluated, not staged into a caller's trace
        field = lane_function(fp, "field", label, rules)
        jac = lane_function(fjp, "field_jac", label + " Jacobian", rules)
    return _TEMPLATE % {
        "label": label,
        "lanes": LANES,
        "ns": ns,
        "n2": system.n,
        "np": n_leaves,
        "npl": len(live),
        "nq": len(live) + (ns if y0_live else 0),
        "y0live": int(y0_live),
        "m": m,
        "sub": substeps,
        "trig": FAST_TRIG_SOURCE if trig == "fast" else "",
        "field": field,
        "jac": jac,
    }


@lru_cache(maxsize=64)
def kernel(
    system, substeps: int, treedef, n_leaves: int, live: tuple, y0_live: bool, ns: int, m: int, trig: str = "fast"
) -> _Kernel:
    """Generate, compile (cached on disk) and load the kernels for one model and tangent structure."""
    with _LOCK:
        _shim()
        try:
            src = kernel_source(system, substeps, treedef, n_leaves, live, y0_live, ns, m, trig)
        except CUnsupportedError as err:
            raise KernelUnavailable(str(err)) from None
        path = _build(src, ".c", [compiler(), *CFLAGS, "-std=gnu11"], ["-lm"])
        lib = ctypes.cdll.LoadLibrary(path)
        key = int.from_bytes(hashlib.sha256(src.encode()).digest()[:8], "little", signed=True)
        return _Kernel(lib, path, len(live) + (ns if y0_live else 0), key)


def _ffi(k, fn: int, outs, *args):
    call = jax.ffi.ffi_call(_TARGET, outs, vmap_method="broadcast_all")
    return call(*args, fn=np.int64(fn), key=np.int64(k.key))


@lru_cache(maxsize=64)
def _core(system, substeps: int, treedef, n_leaves: int, trig: str):
    def prep(leaves, y0, t0s, t1s, U):
        th = jnp.stack([jnp.asarray(x, jnp.float64) for x in leaves]) if leaves else jnp.zeros((0,), jnp.float64)
        return th, *(jnp.asarray(a, jnp.float64) for a in (y0, t0s, t1s, U))

    def meta(y0, U):
        ns = int(y0.shape[-1])
        w = int(U.shape[-1])
        if w % (3 * substeps):
            raise KernelUnavailable(f"stage-input rows of width {w} are not 3·substeps·m")
        return ns, w // (3 * substeps)

    def primal(*args):
        leaves, (y0, t0s, t1s, U) = args[:n_leaves], args[n_leaves:]
        ns, m = meta(y0, U)
        k = kernel(system, substeps, treedef, n_leaves, (), False, ns, m, trig)
        ops = prep(leaves, y0, t0s, t1s, U)
        return _ffi(k, k.primal, jax.ShapeDtypeStruct((t0s.shape[-1], ns), jnp.float64), *ops)

    def rule(primals, tangents):
        leaves, (y0, t0s, t1s, U) = primals[:n_leaves], primals[n_leaves:]
        dleaves, (dy0, dt0, dt1, dU) = tangents[:n_leaves], tangents[n_leaves:]
        if not all(isinstance(d, SymbolicZero) for d in (dt0, dt1, dU)):
            raise KernelUnavailable(
                "tangents of the sample times or stage inputs (the C kernel differentiates by θ, y0)"
            )
        live = tuple(i for i, d in enumerate(dleaves) if not isinstance(d, SymbolicZero))
        y0_live = not isinstance(dy0, SymbolicZero)
        ns, m = meta(y0, U)
        k = kernel(system, substeps, treedef, n_leaves, live, y0_live, ns, m, trig)
        n1 = t0s.shape[-1]
        ops = prep(leaves, y0, t0s, t1s, U)
        outs = (jax.ShapeDtypeStruct((n1, ns), jnp.float64), jax.ShapeDtypeStruct((n1, ns, k.nq), jnp.float64))
        ys, S = _ffi(k, k.sens, outs, *ops)
        if k.nq == 0:
            return ys, jnp.zeros_like(ys)
        dz = [jnp.asarray(dleaves[i], jnp.float64).reshape(1) for i in live]
        if y0_live:
            dz.append(jnp.asarray(dy0, jnp.float64))
        # S·dz as one matrix product over all (sample, state) rows: under jacfwd (a vmap over the tangent
        # directions) one (N1·ns, Q) × (Q, D) GEMM per element
        return ys, (S.reshape(n1 * ns, k.nq) @ jnp.concatenate(dz)).reshape(n1, ns)

    core = jax.custom_jvp(primal)
    core.defjvp(rule, symbolic_zeros=True)
    return core


@lru_cache(maxsize=64)
def unsupported(system, substeps: int = 1) -> str | None:
    """``None`` when the kernels can be generated for ``system`` (every primitive of its vector field and
    of the field's Jacobian translated; scalar parameters), else the reason. Generates the source (no
    compilation); the build itself can still fail (:class:`KernelUnavailable` when tracing)."""
    leaves, treedef = jax.tree_util.tree_flatten(dict(system.defaults))
    if any(np.shape(x) != () for x in leaves):
        return "the C kernel takes scalar parameters only"
    ns = 2 * system.n
    try:
        kernel_source(system, substeps, treedef, len(leaves), tuple(range(len(leaves))), True, ns, system.n_inputs)
    except CUnsupportedError as err:
        return str(err)
    return None


@lru_cache(maxsize=128)
def rk4_path(system, substeps: int, trig: str = "fast"):
    """``path(params, y0, t0s, t1s, U) -> ys`` as :func:`jaxlag.sensitivity.rk4_path`, primal and JVP in C.

    Raises (at trace time) :class:`KernelUnavailable` when the kernel cannot be built or the parameters
    are not scalars."""

    def path(params, y0, t0s, t1s, U):
        leaves, treedef = jax.tree_util.tree_flatten(params)
        if any(jnp.shape(x) != () for x in leaves):
            raise KernelUnavailable("the C kernel takes scalar parameters only")
        return _core(system, substeps, treedef, len(leaves), trig)(*leaves, y0, t0s, t1s, U)

    return path
