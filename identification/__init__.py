"""identification: fit the physical parameters of a jaxlag system to measured trajectories.

Public names: :class:`Experiment`, :func:`fit`, :func:`fit_batch`, :class:`FitResult`,
:class:`BatchFitResult`, :func:`synthetic_experiment`, :func:`synthetic_experiments`; the method objects
:class:`LevenbergMarquardt`, :class:`GradientDescent`, :class:`Adam`, :class:`Ipopt` and the shooting schemes
:class:`SingleShooting`, :class:`MultipleShooting` (:mod:`identification.methods`); the parameter transforms
:class:`Log`, :class:`Bounded`, :class:`Identity` (:mod:`identification.transforms`); the status enum :class:`RESULTS`
(:mod:`identification.status`); and the optimizers in :mod:`identification.optimizers`. Importing it
switches on float64 (through jaxlag).

Modules, by job (DESIGN.md has the picture): ``experiment`` (data), ``parameters`` and ``transforms``
(free/fixed split), ``problem`` (the static problem and its preparation), ``residuals``, ``optimizers``,
``methods``, ``_program`` (the compiled programs and their cache), ``uncertainty``, ``result`` (the typed
raw output and the packaged results), ``fit`` / ``batch`` / ``ipopt`` (the front doors), ``status``,
``equation_error``, ``derivatives``, ``synthetic``, ``cli``; ``base_parameters`` (:func:`base_parameters`,
:func:`fit_base_parameters`: the identifiable combinations of standard inertial parameters and their
equation-error fit) and ``inertia`` (``identification.inertia``: the log-Cholesky parametrisation of physically
consistent inertia, :func:`identification.inertia.consistent`, :func:`identification.inertia.to_physical`).
"""

import jaxlag as _jaxlag  # noqa: F401  (switches on x64)

from . import inertia as inertia  # noqa: E402  (a module: identification.inertia, not in __all__)
from . import optimizers  # noqa: E402
from .base_parameters import BaseParameterFit, BaseParameters, base_parameters, fit_base_parameters  # noqa: E402
from .batch import fit_batch  # noqa: E402
from .experiment import Experiment, stack  # noqa: E402
from .fit import fit  # noqa: E402
from .methods import (  # noqa: E402
    METHODS,
    Adam,
    GradientDescent,
    Ipopt,
    LevenbergMarquardt,
    MultipleShooting,
    SingleShooting,
)
from .result import BatchFitResult, FitResult  # noqa: E402
from .status import RESULTS  # noqa: E402
from .synthetic import synthetic_experiment, synthetic_experiments  # noqa: E402
from .transforms import Bounded, Identity, Log  # noqa: E402

__all__ = [
    "Experiment",
    "stack",
    "fit",
    "fit_batch",
    "FitResult",
    "BatchFitResult",
    "METHODS",
    "synthetic_experiment",
    "synthetic_experiments",
    "optimizers",
    "LevenbergMarquardt",
    "GradientDescent",
    "Adam",
    "Ipopt",
    "SingleShooting",
    "MultipleShooting",
    "Log",
    "Bounded",
    "Identity",
    "RESULTS",
    "base_parameters",
    "fit_base_parameters",
    "BaseParameters",
    "BaseParameterFit",
]
