"""jaxlag: equations of motion from a JAX Lagrangian, and fast differentiable simulation.

float64: importing jaxlag switches on ``jax_enable_x64`` (``jax.config.update("jax_enable_x64",
True)``), because identification needs double precision; set it yourself before creating arrays
if you import jax first. Public names: :class:`LagrangianSystem`, :class:`PointForce`,
:class:`Signal`, :func:`simulate`, :class:`Trajectory`, :mod:`jaxlag.models`.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from . import models  # noqa: E402
from .linalg import spd_solve  # noqa: E402
from .signals import Signal, multisine  # noqa: E402
from .simulate import RESULTS, SOLVERS, Trajectory, simulate, simulate_core  # noqa: E402
from .system import LagrangianSystem, PointForce  # noqa: E402

__version__ = "0.1.0"

__all__ = ["LagrangianSystem", "PointForce", "Signal", "multisine", "simulate", "simulate_core", "Trajectory",
           "RESULTS", "SOLVERS", "models", "spd_solve", "__version__"]
