"""jaxlag: equations of motion from a JAX Lagrangian, and fast differentiable simulation.

float64: importing jaxlag switches on ``jax_enable_x64`` (``jax.config.update("jax_enable_x64",
True)``), because identification needs double precision; set it yourself before creating arrays
if you import jax first. Public names: :class:`LagrangianSystem`, :class:`PointForce`,
:class:`Signal`, :func:`simulate`, :class:`Trajectory`, :func:`energy_balance`,
:class:`EnergyBalance`, :mod:`jaxlag.models`.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from . import models  # noqa: E402
from .energy import EnergyBalance, energy_balance  # noqa: E402
from .linalg import spd_solve  # noqa: E402
from .signals import Signal, multisine  # noqa: E402
from .simulate import RESULTS, SOLVERS, Trajectory, simulate, simulate_core  # noqa: E402
from .system import LagrangianSystem, PointForce  # noqa: E402

__version__ = "0.1.0"


def enable_compilation_cache(path: str | None = None, min_compile_time_s: float = 0.2) -> str:
    """Switch on JAX's persistent compilation cache (default ``$JAXLAG_CACHE_DIR`` or
    ``~/.cache/jaxlag/xla``) so that a rerun of a script skips most XLA compile time. Programs with host
    callbacks (e.g. ``fit(progress=True)``) are never cached by JAX. Returns the directory."""
    import os

    d = path or os.environ.get("JAXLAG_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "jaxlag", "xla")
    os.makedirs(d, exist_ok=True)
    _jax.config.update("jax_compilation_cache_dir", d)
    _jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    _jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return d

def use_cpu_devices(n: int | None = None) -> int:
    """Expose ``n`` CPU devices to JAX (default: the cores this process may use), so that
    :func:`identification.fit_batch` shards its batch over them. Measured on 2 cores: fit_batch at
    B = 256 ran 1.8x faster on 2 devices than on 1 (one XLA CPU device runs a batched loop on one
    core). Call it right after the imports, before any JAX computation; returns the device count.

    It sets ``jax_num_cpu_devices``, a process-wide JAX setting, so it is opt-in. Once JAX's backend is
    initialised the count can no longer change: a different request then raises ``RuntimeError``.
    """
    import os

    from jax._src import xla_bridge

    want = int(n) if n is not None else len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") \
        else (os.cpu_count() or 1)
    if want < 1:
        raise ValueError(f"use_cpu_devices needs n >= 1, got {n!r}")
    if xla_bridge.backends_are_initialized():
        have = _jax.local_device_count()
        if have != want and _jax.default_backend() == "cpu":
            raise RuntimeError(f"JAX is already initialised with {have} CPU device(s); call "
                               f"jaxlag.use_cpu_devices({want}) right after the imports, before any JAX "
                               f"computation (or set XLA_FLAGS=--xla_force_host_platform_device_count={want})")
        return have
    _jax.config.update("jax_num_cpu_devices", want)
    return want


__all__ = ["LagrangianSystem", "PointForce", "Signal", "multisine", "simulate", "simulate_core", "Trajectory",
           "RESULTS", "SOLVERS", "energy_balance", "EnergyBalance", "models", "spd_solve", "enable_compilation_cache",
           "use_cpu_devices", "__version__"]
