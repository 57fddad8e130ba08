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

__all__ = ["LagrangianSystem", "PointForce", "Signal", "multisine", "simulate", "simulate_core", "Trajectory",
           "RESULTS", "SOLVERS", "energy_balance", "EnergyBalance", "models", "spd_solve", "enable_compilation_cache",
           "__version__"]
