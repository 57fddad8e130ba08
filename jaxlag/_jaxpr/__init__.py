"""One jaxpr interpreter for jaxlag's two scalar targets (private; see ``README.md`` beside this file).

* :mod:`.primitives`: the one list of supported primitives (:data:`SUPPORTED`, by class);
* :mod:`.core`: the evaluator (environment, calls inlined, custom derivatives, rule dispatch, fallback);
* :mod:`.objarray`: structural and movement rules on object arrays, shared by every target;
* :mod:`.scalar`: the scalarizer's target (JAX scalars, folding, shared subexpressions), used by
  :mod:`jaxlag.scalarize`;
* :mod:`.fast_trig`: the fast sin/cos rule table (:data:`FAST_TRIG`);
* :mod:`.casadi`: the CasADi target (``casadi.SX`` scalars), used by :mod:`jaxlag.casadi`.
"""

from .core import evaluate, primitive_names
from .fast_trig import FAST_TRIG
from .primitives import CALLS, CUSTOM_DERIVATIVE, ELEMENTWISE, MOVEMENT, STRUCTURAL, SUPPORTED

__all__ = [
    "evaluate",
    "primitive_names",
    "FAST_TRIG",
    "SUPPORTED",
    "ELEMENTWISE",
    "STRUCTURAL",
    "MOVEMENT",
    "CALLS",
    "CUSTOM_DERIVATIVE",
]
