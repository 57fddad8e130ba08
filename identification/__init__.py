"""identification: fit the physical parameters of a jaxlag system to measured trajectories.

Public names: :class:`Experiment`, :func:`fit`, :func:`fit_batch`, :class:`FitResult`,
:class:`BatchFitResult`, :func:`synthetic_experiment`, and the optimizers in
:mod:`identification.optimizers`. Importing it switches on float64 (through jaxlag).
"""

import jaxlag as _jaxlag  # noqa: F401  (switches on x64)

from . import optimizers  # noqa: E402
from .batch import BatchFitResult, fit_batch  # noqa: E402
from .experiment import Experiment, stack  # noqa: E402
from .fit import METHODS, FitResult, fit  # noqa: E402
from .synthetic import synthetic_experiment  # noqa: E402

__all__ = ["Experiment", "stack", "fit", "fit_batch", "FitResult", "BatchFitResult", "METHODS",
           "synthetic_experiment", "optimizers"]
