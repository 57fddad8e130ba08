"""Shared benchmark machinery: machine and version capture, timing, markdown tables, atomic JSON.

Timing rules (every benchmark in this package follows them)
-----------------------------------------------------------
* JAX programs are compiled explicitly, ``jax.jit(f).lower(*args).compile()``, and that wall time is
  reported as the *compile time* (tracing + lowering + XLA compilation; the two parts are recorded
  separately). Steady-state calls go to the compiled executable and end in ``block_until_ready``.
* Every steady-state figure is the **median** of ``repeats`` samples taken after one warm-up call. A
  sample times ``number`` back-to-back calls (``number`` chosen so that a sample lasts at least
  ``min_time``) and divides by ``number``.
* Candidates that are compared are timed **interleaved**: round-robin, in a freshly shuffled order each
  round, so a burst of load from other processes hits all of them alike. Ratios are always formed
  from figures of the same process run.
* A per-candidate time budget lowers the number of repeats of very slow candidates (never below
  ``min_repeats``), so the whole suite keeps its runtime limit on a 2-core machine.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import importlib
import json
import math
import os
import platform
import random
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import jax

jax.config.update("jax_enable_x64", True)
# compile times are cold compiles: never read (or write) JAX's persistent compilation cache
jax.config.update("jax_enable_compilation_cache", False)

# the tables of each benchmark, in the order they are printed and written to benchmarks/README.md
TABLE_ORDER = {
    "simulate": ("throughput", "per_call", "compile", "ratios", "c_limit", "c_build", "other_diffs", "params_traced"),
    "fit": (
        "single",
        "overhead",
        "batch",
        "batch_ratios",
        "c_fit",
        "user_fits",
        "jax_vs_ipopt",
        "ipopt_profile",
        "translation",
        "demo_cache",
    ),
    "grad": ("grad_times", "grad_compile", "grad_vs"),
}
VERSION_PACKAGES = ("python", "jax", "jaxlib", "numpy", "scipy", "numba", "diffrax", "equinox", "casadi")


# ---------------------------------------------------------------------- environment
def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def machine_info() -> dict[str, Any]:
    import jaxlag

    affinity = jaxlag.usable_cores()
    mem = None
    with contextlib.suppress(OSError, ValueError, IndexError):
        with open("/proc/meminfo") as fh:
            mem = round(int(fh.readline().split()[1]) / 2**20, 1)
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "cores_usable": affinity,
        "memory_gib": mem,
        "platform": platform.platform(),
    }


def versions() -> dict[str, str]:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name in VERSION_PACKAGES[1:]:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def jax_flags() -> dict[str, Any]:
    cfg = jax.config
    names = (
        "jax_enable_x64",
        "jax_platforms",
        "jax_disable_jit",
        "jax_default_matmul_precision",
        "jax_enable_compilation_cache",
        "jax_compilation_cache_dir",
        "jax_debug_nans",
    )
    flags = {n: getattr(cfg, n, None) for n in names}
    flags["backend"] = jax.default_backend()
    flags["devices"] = [str(d) for d in jax.devices()]
    flags["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "")
    flags["JAX_ENABLE_X64_env"] = os.environ.get("JAX_ENABLE_X64", "")
    return flags


def optional_import(name: str):
    """The module, or ``None`` (benchmarks of optional peers are then skipped with a note)."""
    try:
        return importlib.import_module(name)
    except Exception:  # noqa: BLE001 - any import failure means "skip this peer"
        return None


def wait_for_load(max_load: float | None, max_wait: float = 0.0, poll: float = 15.0) -> float:
    """Sleep (up to ``max_wait`` s) until the 1-minute load average is below ``max_load``."""
    if not max_load or max_wait <= 0:
        return 0.0
    t0 = time.perf_counter()
    while (la := load_average()) and la[0] > max_load and time.perf_counter() - t0 < max_wait:
        print(f"# load average {la[0]:.2f} > {max_load}: waiting ...", flush=True)
        time.sleep(poll)
    return time.perf_counter() - t0


# ---------------------------------------------------------------------- timing
@dataclass
class Timing:
    """Seconds per call: median of ``repeats`` samples of ``number`` calls each, after warm-up."""

    median: float
    min: float
    max: float
    iqr: float
    repeats: int
    number: int
    warmup_s: float
    samples: list[float] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _summary(samples: Sequence[float], number: int, warmup_s: float) -> Timing:
    s = sorted(samples)
    q = statistics.quantiles(s, n=4) if len(s) >= 2 else [s[0], s[0], s[0]]
    return Timing(statistics.median(s), s[0], s[-1], q[2] - q[0], len(s), number, warmup_s, list(samples))


def _sample(fn: Callable[[], Any], number: int, outputs: dict | None = None, name: str = "") -> float:
    t0 = time.perf_counter()
    for _ in range(number):
        out = fn()
    dt = (time.perf_counter() - t0) / number
    if outputs is not None:
        outputs[name] = out
    return dt


def time_interleaved(
    candidates: Mapping[str, Callable[[], Any]],
    *,
    repeats: int = 7,
    min_repeats: int = 3,
    min_time: float = 0.05,
    budget: float | Mapping[str, float] = 10.0,
    warmup: int = 1,
    seed: int = 0,
    outputs: dict[str, Any] | None = None,
) -> dict[str, Timing]:
    """Time zero-argument callables (each must block until its result is ready) round-robin.

    Per candidate: ``warmup`` calls (the last one times a call), ``number = ceil(min_time / t_call)``
    calls per sample, and ``repeats`` samples, lowered to fit ``budget`` seconds (a float, or a dict
    by candidate name) but never below ``min_repeats``. Samples are taken in rounds, one sample of
    every candidate per round, in a new random order each round. If ``outputs`` is a dict, the
    result of each candidate's last call is stored in it (to check correctness without extra calls).
    """
    names = list(candidates)
    number, reps, warm = {}, {}, {}
    for n in names:
        fn = candidates[n]
        t_call = 0.0
        for _ in range(max(1, warmup)):
            t_call = _sample(fn, 1, outputs, n)
        warm[n] = t_call
        number[n] = max(1, math.ceil(min_time / max(t_call, 1e-9)))
        b = budget.get(n, 10.0) if isinstance(budget, Mapping) else budget
        per_sample = max(t_call, 1e-9) * number[n]
        reps[n] = int(min(repeats, max(min_repeats, b // per_sample)))
    samples: dict[str, list[float]] = {n: [] for n in names}
    rng = random.Random(seed)
    for r in range(max(reps.values())):
        order = [n for n in names if r < reps[n]]
        rng.shuffle(order)
        for n in order:
            samples[n].append(_sample(candidates[n], number[n], outputs, n))
    return {n: _summary(samples[n], number[n], warm[n]) for n in names}


def time_one(fn: Callable[[], Any], **kw) -> Timing:
    return time_interleaved({"f": fn}, **kw)["f"]


@dataclass
class Compiled:
    """A compiled JAX executable and how long it took to get it."""

    call: Callable
    lower_s: float
    compile_s: float

    @property
    def total_s(self) -> float:
        return self.lower_s + self.compile_s


def compile_jax(fn: Callable, *args) -> Compiled:
    """``jax.jit(fn).lower(*args).compile()``, timed (trace + lower, then XLA compile)."""
    t0 = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    return Compiled(compiled, t1 - t0, t2 - t1)


def blocking(compiled: Callable, *args) -> Callable[[], Any]:
    """A zero-argument callable running ``compiled(*args)`` to completion."""
    return lambda: jax.block_until_ready(compiled(*args))


# ---------------------------------------------------------------------- formatting
def fmt(x: Any, digits: int = 3) -> str:
    """Compact human formatting of a figure (``—`` for missing)."""
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return f"{x:,}"
    if isinstance(x, float):
        if not math.isfinite(x):
            return str(x)
        a = abs(x)
        if a == 0:
            return "0"
        if a >= 1e6 or a < 1e-3:
            return f"{x:.{digits - 1}e}"
        return f"{x:.{digits}g}" if a < 1000 else f"{x:,.0f}"
    return str(x)


def fmt_time(s: float | None) -> str:
    if s is None or not math.isfinite(s):
        return "—"
    if s < 1e-3:
        return f"{s * 1e6:.1f} µs"
    if s < 1.0:
        return f"{s * 1e3:.2f} ms"
    return f"{s:.2f} s"


def md_table(headers: Sequence[str], rows: Sequence[Sequence[Any]], align: str | None = None) -> str:
    """A GitHub markdown table; cells are formatted with :func:`fmt` unless already strings."""
    cells = [[c if isinstance(c, str) else fmt(c) for c in row] for row in rows]
    align = align or ("l" + "r" * (len(headers) - 1))
    sep = ["---:" if a == "r" else ":---" for a in align]
    lines = ["| " + " | ".join(headers) + " |", "| " + " | ".join(sep) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in cells]
    return "\n".join(lines)


# ---------------------------------------------------------------------- targets
@dataclass
class Target:
    """A performance target from the issues: ``measured`` against ``goal`` (``passed`` None = not run)."""

    name: str
    goal: str
    measured: str
    ratio: float | None
    passed: bool | None
    note: str = ""

    def status(self) -> str:
        return "SKIP" if self.passed is None else ("PASS" if self.passed else "FAIL")


def targets_table(targets: Sequence[Target]) -> str:
    rows = [
        [t.name, t.goal, t.measured, fmt(t.ratio) if t.ratio is not None else "—", t.status(), t.note] for t in targets
    ]
    return md_table(["target", "goal", "measured", "ratio", "result", "note"], rows, align="lllrll")


# ---------------------------------------------------------------------- results
def _clean(x: Any) -> Any:
    if isinstance(x, Timing | Target):
        return _clean(asdict(x) | ({"status": x.status()} if isinstance(x, Target) else {}))
    if isinstance(x, Mapping):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if hasattr(x, "tolist") and not isinstance(x, str):
        return _clean(x.tolist())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, bool | int | str) or x is None:
        return x
    return str(x)


def write_json(path: str, obj: Any) -> str:
    """Write ``obj`` as JSON atomically: a temp file in the same directory, fsync, ``os.replace``."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=d)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(_clean(obj), fh, indent=1, allow_nan=False)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path


def write_text_atomic(path: str, text: str) -> None:
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=d)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def environment() -> dict[str, Any]:
    return {
        "machine": machine_info(),
        "versions": versions(),
        "jax_flags": jax_flags(),
        "argv": sys.argv,
        "started": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "load_average_start": load_average(),
    }


def results_dir(quick: bool = False, out: str | None = None) -> str:
    """Where a run writes its JSON: ``out``, or ``benchmarks/results`` under the current directory.

    A quick run writes to the ``quick/`` subfolder of it, so it never overwrites a full run's records.
    Nothing is ever written beside the installed package (site-packages).
    """
    base = os.path.abspath(out) if out else os.path.join(os.getcwd(), "benchmarks", "results")
    return os.path.join(base, "quick") if quick else base


def finish(
    doc: dict[str, Any], name: str, t_start: float, write: bool = True, out: str | None = None
) -> dict[str, Any]:
    """Stamp wall time and final load, and write ``<name>.json`` to :func:`results_dir` (``out``)."""
    doc["wall_s"] = time.perf_counter() - t_start
    doc["load_average_end"] = load_average()
    if write:
        doc["path"] = write_json(os.path.join(results_dir(doc["quick"], out), f"{name}.json"), doc)
    return doc


def section(title: str) -> None:
    print(f"\n## {title}\n", flush=True)


def log(msg: str) -> None:
    print(f"# {msg}", file=sys.stderr, flush=True)


def print_report(doc, name: str, table_order) -> None:
    """Print a benchmark's tables (in ``table_order``), its targets and notes, and its wall time."""
    section(
        f"{name} ({'quick' if doc['quick'] else 'full'}) — {doc['machine']['cpu']}, {doc['machine']['cores']} cores"
    )
    for key in table_order:
        if doc["tables"].get(key):
            print(doc["tables"][key], end="\n\n")
    print("Targets\n\n" + targets_table(doc["targets"]), end="\n\n")
    for n in doc["notes"]:
        print(f"* note: {n}")
    print(
        f"\n{name} benchmark wall time {doc['wall_s']:.1f} s; load average {doc['load_average_start']} -> "
        f"{doc['load_average_end']}; results: {doc.get('path', '(not written)')}",
        flush=True,
    )


def benchmark_parser(prog: str, description: str, quick_help: str, results_file: str):
    """The options every benchmark script shares: --quick, --out, --no-write, --max-load, --max-wait."""
    import argparse

    ap = argparse.ArgumentParser(prog=prog, description=description)
    ap.add_argument("--quick", action="store_true", help=f"{quick_help}; writes quick/{results_file}")
    ap.add_argument("--out", metavar="DIR", help="results directory (default: ./benchmarks/results)")
    ap.add_argument("--no-write", action="store_true", help=f"do not write {results_file}")
    ap.add_argument("--max-load", type=float, default=None, help="wait until the 1-min load is below this")
    ap.add_argument("--max-wait", type=float, default=0.0, help="wait at most this many seconds for --max-load")
    return ap
