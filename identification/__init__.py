"""identification: fit the physical parameters of a jaxlag system to measured trajectories.

Public names: :class:`Experiment`, :func:`fit`, :func:`fit_batch`, :class:`FitResult`,
:class:`BatchFitResult`, :func:`synthetic_experiment`; the method objects :class:`LevenbergMarquardt`,
:class:`GradientDescent`, :class:`Adam`, :class:`Ipopt` and the shooting schemes :class:`SingleShooting`,
:class:`MultipleShooting` (:mod:`identification.methods`); the parameter transforms :class:`Log`,
:class:`Bounded`, :class:`Identity` (:mod:`identification.transforms`); the status enum :class:`RESULTS`
(:mod:`identification.status`); and the optimizers in :mod:`identification.optimizers`. Importing it
switches on float64 (through jaxlag).

Modules, by job (DESIGN.md has the picture): ``experiment`` (data), ``parameters`` and ``transforms``
(free/fixed split), ``problem`` (the static problem and its preparation), ``residuals``, ``optimizers``,
``methods``, ``_program`` (the compiled programs and their cache), ``uncertainty``, ``result`` (the typed
raw output and the packaged results), ``fit`` / ``batch`` / ``ipopt`` (the front doors), ``status``,
``equation_error``, ``derivatives``, ``synthetic``, ``cli``.
"""

import jaxlag as _jaxlag  # noqa: F401  (switches on x64)

from . import optimizers  # noqa: E402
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
from .synthetic import synthetic_experiment  # noqa: E402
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
]
