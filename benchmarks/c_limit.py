"""The compiled-C limit: a hand-vectorized C cart-pendulum RK4, built at run time and loaded with ctypes.

``benchmarks/c_limit.c`` (shipped with the package) holds the kernels: the closed-form cart-pendulum
(:mod:`benchmarks.closed_form`) with classical RK4 and the same stage inputs as
:func:`jaxlag.simulate_core` with a linear :class:`jaxlag.Signal`, struct of arrays with the batch
innermost and contiguous, one ``#pragma omp simd`` loop over a block of at most 64 trajectories per
time step, per-trajectory parameters, OpenMP threads over the blocks; the output-error residual of one
trajectory (for scipy's ``least_squares``); the cost, ``Jᵀr`` and ``JᵀJ`` of a batch of residuals by
forward sensitivities of the RK4 scheme w.r.t. ``(log m1, log m2, log k, log b)`` and the initial
state; and a Levenberg–Marquardt fit of every element of a batch (lock-step per block, converged lanes
masked).

It is built with the system compiler (``gcc``, else ``cc``) in two flavours:

* ``ieee``: ``-O3 -march=native`` — IEEE arithmetic, scalar libm ``sin``/``cos`` (the loops that call
  them stay scalar);
* ``fast``: ``-O3 -march=native -ffast-math`` (plus ``-fno-builtin-sin -fno-builtin-cos``, so GCC does not
  fuse the pair into a ``sincos`` call it cannot vectorize, and ``-mprefer-vector-width=512``, so an
  AVX-512 machine uses its 8 lanes) — glibc's vector math library (libmvec) supplies
  ``sin``/``cos`` of a whole vector (``_ZGVdN4v_sin`` for AVX2, ``_ZGVeN8v_sin`` for AVX-512, or the
  ``sincos`` variants), so every loop vectorizes. The object is linked without ``-ffast-math``, so
  GCC's ``crtfastmath.o`` (which would set flush-to-zero for the whole process, JAX included) is not
  linked in.

Each build records its command lines, the compiler's vectorization report (``-fopt-info-vec``: which
loops of ``c_limit.c`` vectorized) and the vector-math symbols the library imports (read from the
shared object's dynamic string table): the evidence that ``sin``/``cos`` are vector calls. No compiler,
or a failed build: :func:`build` returns ``None`` with the reason in :data:`UNAVAILABLE`, and the
benchmarks' rows and targets that need the limit say so (SKIP).

``python -m benchmarks.c_limit`` builds both flavours and prints that evidence and a few timings.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import re
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "c_limit.c")
FLAVOURS = {
    "ieee": ["-O3", "-march=native"],
    # -fno-builtin-sin/-cos: GCC would otherwise fuse sin(x) and cos(x) into one sincos (cexpi) call, which has
    # no vector variant it can use, and the loop would stay scalar; as plain calls, math.h's simd declarations
    # (glibc, under -ffast-math) map them to libmvec
    # -mprefer-vector-width=512: on an AVX-512 machine GCC otherwise keeps to 256-bit vectors (its tuning default for
    # Skylake-X); with 512 the loops take libmvec's 8-lane _ZGVeN8v_sin/cos, measured 1.6x faster here (no effect
    # without AVX-512)
    "fast": [
        "-O3",
        "-march=native",
        "-ffast-math",
        "-fno-builtin-sin",
        "-fno-builtin-cos",
        "-mprefer-vector-width=512",
    ],
}
LABELS = {"ieee": "IEEE, scalar libm", "fast": "fast-math, libmvec"}
NZ = 8  # unknowns of a fit: 4 log-parameters + the initial state
UNAVAILABLE: dict[str, str] = {}  # flavour -> why it could not be built

_dbl = ctypes.POINTER(ctypes.c_double)
_int = ctypes.POINTER(ctypes.c_int)
_TMP: list[str] = []


def _cleanup() -> None:
    for d in _TMP:
        shutil.rmtree(d, ignore_errors=True)


atexit.register(_cleanup)


def compiler() -> str | None:
    """The C compiler used: ``$CC``, else ``gcc``, else ``cc`` (``None``: none found)."""
    for c in (os.environ.get("CC"), "gcc", "cc"):
        if c and shutil.which(c):
            return shutil.which(c)
    return None


def _p(a: np.ndarray, ptr=_dbl):
    return a.ctypes.data_as(ptr)


@dataclass
class Kernel:
    """One built flavour of ``c_limit.c``: the loaded library and the evidence of how it was built."""

    flavour: str
    path: str
    lib: Any
    compiler: str
    compiler_version: str
    commands: list[list[str]]
    build_s: float
    openmp: int
    simd_bytes: int
    vector_math_symbols: list[str]
    vectorized_loops: list[str] = field(default_factory=list)
    missed_loops: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def label(self) -> str:
        return LABELS[self.flavour]

    def info(self) -> dict[str, Any]:
        """The build record (JSON-able)."""
        return {
            "flavour": self.flavour,
            "label": self.label,
            "compiler": self.compiler,
            "compiler_version": self.compiler_version,
            "commands": [" ".join(c) for c in self.commands],
            "build_s": self.build_s,
            "openmp": self.openmp,
            "simd_bytes": self.simd_bytes,
            "vector_math_symbols": self.vector_math_symbols,
            "vectorized_loops": self.vectorized_loops,
            "vector_bytes_used": vector_bytes(self.vectorized_loops),
            "missed_loops": self.missed_loops[:20],
            "notes": self.notes,
        }

    # ------------------------------------------------------------------ calls
    def simulator(self, P: np.ndarray, Y0: np.ndarray, F: np.ndarray, hs: np.ndarray, nthreads: int = 1):
        """A zero-argument callable simulating ``B`` trajectories; returns ``out`` of shape ``(N+1, 2, B)``.

        ``P``: ``(6, B)`` rows ``m1, m2, k, b, l, g``; ``Y0``: ``(4, B)``; ``F``: ``(N+1,)``; ``hs``: ``(N,)``.
        """
        P, Y0 = np.ascontiguousarray(P, float), np.ascontiguousarray(Y0, float)
        F, hs = np.ascontiguousarray(F, float), np.ascontiguousarray(hs, float)
        B, N = P.shape[1], hs.shape[0]
        out = np.empty((N + 1, 2, B))
        f, args = self.lib.sim_batch, (B, N, _p(F), _p(hs), _p(P), _p(Y0), _p(out), int(nthreads))

        def run():
            f(*args)
            return out

        return run

    def residual(self, F: np.ndarray, hs: np.ndarray, y: np.ndarray, l: float, g: float):
        """``fun(z) -> r``: the residual ``y - q(z)`` of one trajectory, flattened ``(2 (N+1),)`` (a new array)."""
        F, hs, y = (np.ascontiguousarray(a, float) for a in (F, hs, y))
        N = hs.shape[0]
        f = self.lib.residual_one

        def fun(z):
            z = np.ascontiguousarray(z, float)
            r = np.empty(2 * (N + 1))
            f(N, _p(F), _p(hs), _p(y), float(l), float(g), _p(z), _p(r))
            return r

        return fun

    def normal(self, F, hs, Y: np.ndarray, l: float, g: float, nthreads: int = 1):
        """``ev(Z, sens=True) -> (cost (B,), grad (B, 8), hess (B, 8, 8))`` for data ``Y`` ``(N+1, 2, B)`` and
        unknowns ``Z`` ``(8, B)``: one residual + Jacobian evaluation of every element (``sens=False``: the
        cost only)."""
        F, hs, Y = (np.ascontiguousarray(a, float) for a in (F, hs, Y))
        N, B = hs.shape[0], Y.shape[2]
        cost, grad, hess = np.empty(B), np.empty((B, NZ)), np.empty((B, NZ, NZ))
        f = self.lib.normal_batch

        def ev(Z, sens: bool = True):
            Z = np.ascontiguousarray(Z, float)
            f(B, N, _p(F), _p(hs), _p(Y), float(l), float(g), _p(Z), int(sens), _p(cost), _p(grad), _p(hess), nthreads)
            return cost, grad, hess

        return ev

    def lm(
        self,
        F,
        hs,
        Y: np.ndarray,
        l: float,
        g: float,
        nthreads: int = 1,
        max_iter=100,
        ftol=1e-12,
        xtol=1e-10,
        gtol=1e-10,
    ):
        """``fit(Z0) -> dict(z (8, B), iterations, status, cost)``: a Levenberg–Marquardt fit of every element."""
        F, hs, Y = (np.ascontiguousarray(a, float) for a in (F, hs, Y))
        N, B = hs.shape[0], Y.shape[2]
        f = self.lib.lm_batch

        def fit(Z0):
            Z = np.array(Z0, dtype=float, order="C", copy=True)
            it, st, c = np.empty(B, np.int32), np.empty(B, np.int32), np.empty(B)
            tol = (float(ftol), float(xtol), float(gtol))
            f(B, N, _p(F), _p(hs), _p(Y), float(l), float(g), _p(Z), int(max_iter), *tol, _p(it, _int), _p(st, _int),
              _p(c), int(nthreads))  # fmt: skip
            return {"z": Z, "iterations": it, "status": st, "cost": c, "converged": st > 0}

        return fit


def _declare(lib) -> None:
    i, d = ctypes.c_int, ctypes.c_double
    lib.sim_batch.argtypes = [i, i, _dbl, _dbl, _dbl, _dbl, _dbl, i]
    lib.residual_one.argtypes = [i, _dbl, _dbl, _dbl, d, d, _dbl, _dbl]
    lib.normal_batch.argtypes = [i, i, _dbl, _dbl, _dbl, d, d, _dbl, i, _dbl, _dbl, _dbl, i]
    lib.lm_batch.argtypes = [i, i, _dbl, _dbl, _dbl, d, d, _dbl, i, d, d, d, _int, _int, _dbl, i]
    for name in ("sim_batch", "residual_one", "normal_batch", "lm_batch", "simd_bytes", "fast_math", "openmp"):
        getattr(lib, name).restype = i


def _vector_symbols(path: str) -> list[str]:
    """The libmvec symbols (``_ZGV…``) named in the shared object (its dynamic imports)."""
    with open(path, "rb") as fh:
        data = fh.read()
    return sorted({m.decode() for m in re.findall(rb"_ZGV[A-Za-z0-9_]+", data)})


def _loop_report(text: str, func_lines: dict[str, tuple[int, int]]) -> tuple[list[str], list[str]]:
    """``(vectorized, missed)`` loops of c_limit.c from ``-fopt-info-vec-all`` output: ``function:line`` with the
    vector sizes used (the main loop and its vectorized epilogue), and the loops not vectorized."""

    def where(line: int) -> str:
        for name, (a, b) in func_lines.items():
            if a <= line <= b:
                return f"{name}:{line}"
        return f"line {line}"

    vec: dict[int, set[str]] = {}
    missed: set[int] = set()
    for ln in text.splitlines():
        m = re.match(r".*c_limit\.c:(\d+):\d+: (optimized|missed): (.*)", ln)
        if not m:
            continue
        line, kind, msg = int(m.group(1)), m.group(2), m.group(3)
        if kind == "optimized" and "loop vectorized" in msg:
            size = re.search(r"using (\d+) byte vectors", msg)
            vec.setdefault(line, set()).add(size.group(1) if size else "?")
        elif kind == "missed" and msg.startswith("couldn't vectorize loop"):
            missed.add(line)
    vectorized = [
        f"{where(n)} ({', '.join(sorted(v, key=int, reverse=True))} byte vectors)" for n, v in sorted(vec.items())
    ]
    return vectorized, [where(n) for n in sorted(missed - set(vec))]


def vector_bytes(loops: list[str]) -> int:
    """The widest vectors the compiler used in the vectorized loops (bytes; 0: none)."""
    sizes = [int(x) for ln in loops for x in re.findall(r"\d+", ln.split("(")[-1])]
    return max(sizes, default=0)


def _functions(src: str) -> dict[str, tuple[int, int]]:
    """Line ranges of the top-level functions of the C source (for naming the loops of the report)."""
    out, lines = {}, src.splitlines()
    starts = [
        (i + 1, m.group(1))
        for i, ln in enumerate(lines)
        if (m := re.match(r"^(?:static |INLINE |int |void )+(?:\w+\s+)*?(\w+)\(", ln))
    ]
    for k, (a, name) in enumerate(starts):
        b = starts[k + 1][0] - 1 if k + 1 < len(starts) else len(lines)
        out[name] = (a, b)
    return out


_BUILT: dict[str, Kernel | None] = {}


def build(flavour: str) -> Kernel | None:
    """Build and load one flavour (``"ieee"`` or ``"fast"``) once per process; ``None`` when it cannot be built
    (the reason in :data:`UNAVAILABLE`). The first call builds every flavour, in parallel compiler processes."""
    if flavour not in _BUILT:
        from concurrent.futures import ThreadPoolExecutor

        todo = [f for f in FLAVOURS if f not in _BUILT]
        with ThreadPoolExecutor(len(todo)) as ex:
            for f, k in zip(todo, ex.map(_build, todo), strict=True):
                _BUILT[f] = k
    return _BUILT[flavour]


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180)


def _build(flavour: str) -> Kernel | None:
    cc = compiler()
    if cc is None:
        UNAVAILABLE[flavour] = "no C compiler (gcc or cc) on PATH"
        return None
    d = tempfile.mkdtemp(prefix=f"jaxlag-c-limit-{flavour}-")
    _TMP.append(d)
    obj, so = os.path.join(d, "c_limit.o"), os.path.join(d, f"c_limit_{flavour}.so")
    flags = FLAVOURS[flavour]
    notes: list[str] = []
    t0 = time.perf_counter()
    version = (_run([cc, "--version"]).stdout.splitlines() or ["?"])[0]
    # first choice: OpenMP threads and GCC's vectorization report; without an OpenMP runtime, the SIMD pragmas only
    # (one thread); a compiler without -fopt-info (clang) builds without the report
    p = None
    for omp, report in (
        (["-fopenmp"], True),
        (["-fopenmp-simd"], True),
        (["-fopenmp"], False),
        (["-fopenmp-simd"], False),
    ):
        comp = [cc, *flags, "-fPIC", "-std=gnu11", *omp, *(["-fopt-info-vec-all"] if report else []), "-c", SOURCE]
        comp += ["-o", obj]
        p = _run(comp)
        if p.returncode == 0:
            break
    if p.returncode == 0 and omp == ["-fopenmp-simd"]:
        notes.append("-fopenmp failed (no OpenMP runtime?): one thread only")
    if p.returncode == 0 and not report:
        notes.append("the compiler does not take -fopt-info-vec-all: no vectorization report")
    if p.returncode != 0:
        UNAVAILABLE[flavour] = f"{os.path.basename(cc)} failed: {(p.stderr.strip().splitlines() or ['?'])[-1][:160]}"
        return None
    report = p.stderr
    # linked without -ffast-math: crtfastmath.o (flush-to-zero for the whole process) stays out
    link = [cc, "-shared", *("-fopenmp" if o == "-fopenmp" else "" for o in omp), obj, "-o", so, "-lm"]
    link = [a for a in link if a]
    if flavour == "fast":
        link.append("-lmvec")
    p = _run(link)
    if p.returncode != 0 and flavour == "fast":
        link = link[:-1]
        notes.append("-lmvec not found: linked without libmvec")
        p = _run(link)
    if p.returncode != 0:
        UNAVAILABLE[flavour] = f"linking failed: {(p.stderr.strip().splitlines() or ['?'])[-1][:160]}"
        return None
    try:
        lib = ctypes.CDLL(so)
    except OSError as e:
        UNAVAILABLE[flavour] = f"cannot load the library: {e}"
        return None
    _declare(lib)
    with open(SOURCE) as fh:
        vec, missed = _loop_report(report, _functions(fh.read()))
    k = Kernel(
        flavour=flavour,
        path=so,
        lib=lib,
        compiler=cc,
        compiler_version=version,
        commands=[comp, link],
        build_s=time.perf_counter() - t0,
        openmp=int(lib.openmp()),
        simd_bytes=int(lib.simd_bytes()),
        vector_math_symbols=_vector_symbols(so),
        vectorized_loops=vec,
        missed_loops=missed,
        notes=notes,
    )
    if flavour == "fast" and not k.vector_math_symbols:
        k.notes.append("no libmvec symbol in the library: sin/cos were not vectorized")
    return k


def threads() -> int:
    """Threads of the all-cores runs: the cores this process may use."""
    import jaxlag

    return jaxlag.usable_cores()


def main(argv=None) -> int:
    """``python -m benchmarks.c_limit``: build both flavours, print the evidence and a few timings."""
    import json

    from .closed_form import P_NAMES

    nt = threads()
    for fl in FLAVOURS:
        k = build(fl)
        if k is None:
            print(f"{fl}: not built: {UNAVAILABLE[fl]}")
            continue
        print(json.dumps(k.info(), indent=1))
        N = 1000
        F = np.sin(np.arange(N + 1) * 0.01)
        hs = np.full(N, 0.01)
        p = dict(m1=1.0, m2=0.3, k=25.0, b=0.2, l=0.8, g=9.81)
        for B in (1, 1024):
            P = np.array([[p[n]] * B for n in P_NAMES])
            Y0 = np.zeros((4, B))
            Y0[1] = 0.2
            for t in sorted({1, nt}):
                run = k.simulator(P, Y0, F, hs, t)
                run()
                t0 = time.perf_counter()
                n = 0
                while time.perf_counter() - t0 < 0.2:
                    run()
                    n += 1
                dt = (time.perf_counter() - t0) / n
                print(f"{fl} B={B} threads={t}: {B * N / dt:.3e} steps/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
