"""jaxlag: equations of motion from a JAX Lagrangian, and fast differentiable simulation.

float64: importing jaxlag switches on ``jax_enable_x64`` (``jax.config.update("jax_enable_x64",
True)``), because identification needs double precision; set it yourself before creating arrays
if you import jax first. Public names: :class:`LagrangianSystem`, :class:`PointForce`, :class:`Constraints`
(holonomic constraints, :mod:`jaxlag.constraints`),
:class:`Signal`, :func:`simulate`, :class:`Trajectory`, the solver objects :class:`RK4`, :class:`Dopri5`,
:class:`ImplicitMidpoint` (:func:`as_solver`), the status enum :class:`RESULTS`, :func:`energy_balance`,
:class:`EnergyBalance`, :mod:`jaxlag.models`.

XLA: importing jaxlag also adds :data:`XLA_CPU_BACKEND_OPTIONS` to ``XLA_FLAGS`` (process-wide; the
integrator loops run 1.4–3.6× faster with it), so import jaxlag before the first JAX computation;
``JAXLAG_XLA_FLAGS=0`` opts out, :data:`XLA_CPU_OPTIONS_ACTIVE` tells whether it took effect.
"""

import os as _os

#: XLA:CPU backend option that jaxlag adds to ``XLA_FLAGS`` at import (before JAX starts its backend).
#: A while loop whose body touches fewer bytes than the threshold per iteration is compiled as one
#: function ("small call") instead of the thunk runtime's one kernel launch per operation and
#: iteration. Every integrator time loop is such a loop: dozens of tiny kernels per step were the
#: cost. Loops holding a custom call (LAPACK) are never hoisted, whatever the threshold. Measured on
#: 2 cores, in one process each: residual of 1000 RK4 steps 0.73 -> 0.20 ms, residual + Jacobian
#: 1.40 -> 1.03 ms, one LM fit 16 -> 11 ms, GD 2.1 -> 0.73 s, Adam 1.5 -> 0.96 s, fit_batch B = 64
#: 75 -> 93 fits/s. Set ``JAXLAG_XLA_FLAGS=0`` to leave ``XLA_FLAGS`` alone.
XLA_CPU_BACKEND_OPTIONS = {"xla_cpu_small_while_loop_byte_threshold": "1000000000"}


def _cpu_device_request() -> int:
    """CPU devices requested through the environment (``XLA_FLAGS`` / ``JAX_NUM_CPU_DEVICES``)."""
    import re

    m = re.search(r"--xla_force_host_platform_device_count=(\d+)", _os.environ.get("XLA_FLAGS", ""))
    n = int(m.group(1)) if m else 1
    try:
        n = max(n, int(_os.environ.get("JAX_NUM_CPU_DEVICES", "1")))
    except ValueError:
        pass
    return n


def _edit_backend_options(flags: str, add: dict[str, str] | None = None, drop=()) -> str:
    """``XLA_FLAGS`` with entries added to / dropped from its ``--xla_backend_extra_options`` list."""
    tokens = flags.split()
    prefix = "--xla_backend_extra_options="
    at = next((i for i, tok in enumerate(tokens) if tok.startswith(prefix)), None)
    entries = [e for e in (tokens[at][len(prefix) :].split(",") if at is not None else []) if e]
    entries = [e for e in entries if e.split("=", 1)[0] not in drop]
    entries += [f"{k}={v}" for k, v in (add or {}).items() if not any(e.split("=", 1)[0] == k for e in entries)]
    if at is not None:
        tokens.pop(at)
    if entries:
        tokens.insert(at if at is not None else len(tokens), prefix + ",".join(entries))
    return " ".join(tokens)


def _set_flags(flags: str) -> None:
    if flags:
        _os.environ["XLA_FLAGS"] = flags
    else:
        _os.environ.pop("XLA_FLAGS", None)


def _add_xla_cpu_options() -> bool:
    """Merge :data:`XLA_CPU_BACKEND_OPTIONS` into ``XLA_FLAGS``; ``True`` when they are in effect,
    ``False`` when opted out, too late (the backend had started), or when several CPU devices are
    requested. Then the options are taken out of ``XLA_FLAGS`` (also when inherited from a parent
    process) and multi-device runs keep the thunk loops: sharded programs that hold vmapped LAPACK
    calls hung with hoisted loops (measured at B >= 16 on 2 devices; the cause, found later, is the
    LAPACK kernels' batch splitting, which blocks XLA's thread pool while two programs run at once).
    identification.fit_batch no longer holds such calls, but user programs may."""
    from jax._src import xla_bridge

    flags = _os.environ.get("XLA_FLAGS", "")
    if xla_bridge.backends_are_initialized():
        return all(k in flags for k in XLA_CPU_BACKEND_OPTIONS) and _cpu_device_request() == 1
    if _cpu_device_request() > 1:
        _set_flags(_edit_backend_options(flags, drop=XLA_CPU_BACKEND_OPTIONS))
        return False
    if all(k in flags for k in XLA_CPU_BACKEND_OPTIONS):
        return True
    if _os.environ.get("JAXLAG_XLA_FLAGS", "1") == "0":
        return False
    _set_flags(_edit_backend_options(flags, add=XLA_CPU_BACKEND_OPTIONS))
    return True


def _remove_xla_cpu_options() -> None:
    """Take :data:`XLA_CPU_BACKEND_OPTIONS` out of ``XLA_FLAGS`` (before the backend starts)."""
    global XLA_CPU_OPTIONS_ACTIVE
    _set_flags(_edit_backend_options(_os.environ.get("XLA_FLAGS", ""), drop=XLA_CPU_BACKEND_OPTIONS))
    XLA_CPU_OPTIONS_ACTIVE = False


#: Whether :data:`XLA_CPU_BACKEND_OPTIONS` apply in this process (``False`` when JAX had already
#: started its backend when jaxlag was imported: import jaxlag before the first JAX computation).
XLA_CPU_OPTIONS_ACTIVE = _add_xla_cpu_options()

import jax as _jax  # noqa: E402

_jax.config.update("jax_enable_x64", True)

from . import bodies, constraints, models  # noqa: E402, F401  (jaxlag.constraints: the submodule, imported for access)
from .constraints import Constraints  # noqa: E402
from .energy import EnergyBalance, energy_balance  # noqa: E402
from .linalg import spd_solve  # noqa: E402
from .signals import Signal, multisine  # noqa: E402
from .simulate import Trajectory, simulate, simulate_core  # noqa: E402
from .solvers import RESULTS, RK4, SOLVERS, Dopri5, ImplicitMidpoint, Solver, as_solver  # noqa: E402
from .system import LagrangianSystem, ParameterError, PointForce  # noqa: E402

__version__ = "0.1.0"


def enable_compilation_cache(path: str | None = None, min_compile_time_s: float = 0.2) -> str:
    """Switch on JAX's persistent compilation cache (default ``$JAXLAG_CACHE_DIR`` or
    ``~/.cache/jaxlag/xla``) so that a rerun of a script skips most XLA compile time. Programs with host
    callbacks (e.g. ``fit(progress=True)``) are never cached by JAX. Returns the directory.

    It sets process-wide JAX options (``jax_compilation_cache_dir`` and the thresholds), so call it once,
    early. The command line does this unless ``--no-cache`` is given.

    Args:
        path: the cache directory, created if missing (default: ``$JAXLAG_CACHE_DIR``, else
            ``~/.cache/jaxlag/xla``).
        min_compile_time_s: programs that compiled faster than this are not stored.

    Returns:
        The directory, as a string.

    Raises:
        OSError: the directory cannot be created.

    Example:
        >>> import os, tempfile, jax, jaxlag
        >>> names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
        ...          "jax_persistent_cache_min_entry_size_bytes")
        >>> before = {k: getattr(jax.config, k) for k in names}
        >>> d = jaxlag.enable_compilation_cache(os.path.join(tempfile.mkdtemp(), "xla"))
        >>> os.path.isdir(d), jax.config.jax_compilation_cache_dir == d
        (True, True)
        >>> for k, v in before.items():  # this example puts the settings back
        ...     jax.config.update(k, v)
    """
    import os

    d = path or os.environ.get("JAXLAG_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "jaxlag", "xla")
    os.makedirs(d, exist_ok=True)
    _jax.config.update("jax_compilation_cache_dir", d)
    _jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    _jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return d


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity set; ``os.cpu_count()`` where that is unknown).

    :func:`identification.fit_batch` starts one worker thread per usable core by default.

    Returns:
        The number of cores, at least 1.

    Raises:
        Nothing: it falls back to ``os.cpu_count()`` (or 1) where the affinity set is not available.

    Example:
        >>> import jaxlag
        >>> jaxlag.usable_cores() >= 1
        True
    """
    try:
        return len(_os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return _os.cpu_count() or 1


def use_cpu_devices(n: int | None = None) -> int:
    """Expose ``n`` CPU devices to JAX (default: the cores this process may use), so that
    :func:`identification.fit_batch` shards its batch over them. On one machine this is not needed
    for speed: fit_batch already runs one worker thread per core on a single device, with the loop
    option (see ``benchmarks/README.md`` for the two configurations measured side by side). Call it
    right after the imports, before any JAX computation; returns the device count.

    With ``n > 1`` it also takes :data:`XLA_CPU_BACKEND_OPTIONS` back out of ``XLA_FLAGS`` (sharded
    programs with vmapped LAPACK calls hung with hoisted loops; see ``_add_xla_cpu_options``), so
    loops run at the slower thunk speed in that process.

    It sets ``jax_num_cpu_devices``, a process-wide JAX setting, so it is opt-in. Once JAX's backend is
    initialised the count can no longer change: a different request then raises ``RuntimeError``.

    Args:
        n: the number of CPU devices (default: :func:`usable_cores`).

    Returns:
        The device count now in effect.

    Raises:
        ValueError: ``n < 1``.
        RuntimeError: JAX has already started with another device count.

    Example:
        >>> import jax, jaxlag
        >>> n = jax.local_device_count()  # JAX has started: only the count in effect can be asked for
        >>> jaxlag.use_cpu_devices(n) == n
        True
    """
    from jax._src import xla_bridge

    want = int(n) if n is not None else usable_cores()
    if want < 1:
        raise ValueError(f"use_cpu_devices needs n >= 1, got {n!r}")
    if xla_bridge.backends_are_initialized():
        have = _jax.local_device_count()
        if have != want and _jax.default_backend() == "cpu":
            raise RuntimeError(
                f"JAX is already initialised with {have} CPU device(s); call "
                f"jaxlag.use_cpu_devices({want}) right after the imports, before any JAX "
                f"computation (or set XLA_FLAGS=--xla_force_host_platform_device_count={want})"
            )
        return have
    if want > 1:
        _remove_xla_cpu_options()  # see _add_xla_cpu_options (sharded LAPACK + hoisted loops hung)
    _jax.config.update("jax_num_cpu_devices", want)
    return want


__all__ = [
    "LagrangianSystem",
    "ParameterError",
    "PointForce",
    "Constraints",
    "Signal",
    "multisine",
    "simulate",
    "simulate_core",
    "Trajectory",
    "RESULTS",
    "SOLVERS",
    "Solver",
    "RK4",
    "Dopri5",
    "ImplicitMidpoint",
    "as_solver",
    "energy_balance",
    "EnergyBalance",
    "models",
    "spd_solve",
    "usable_cores",
    "enable_compilation_cache",
    "use_cpu_devices",
    "XLA_CPU_BACKEND_OPTIONS",
    "XLA_CPU_OPTIONS_ACTIVE",
    "__version__",
]
