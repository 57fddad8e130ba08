"""The one status enum of :mod:`identification`: why an estimator stopped, and what to do about it.

Contract
--------
:class:`RESULTS` is an :class:`enum.IntEnum`. Its integer values are the codes that the compiled
optimizers return (``FitResult.status``, ``BatchFitResult.status`` per element, ``MinimizeResult.reason``),
so they can live in arrays under ``jit`` and ``vmap``; ``RESULTS(code)`` turns a code back into a
member. Each member carries

* ``message`` — what happened and, for a failure, the remedy;
* ``converged`` — whether the stop counts as convergence.

``REASONS`` is the same content as a ``{code: message}`` dict, kept for existing code.

Example
-------
>>> from identification.status import RESULTS
>>> RESULTS(5).name, RESULTS(5).converged
('max_iter', False)
>>> RESULTS.gtol.message
'converged: gradient below gtol'
"""

from __future__ import annotations

import enum

__all__ = ["RESULTS", "REASONS"]


class RESULTS(enum.IntEnum):
    """Stop codes of the estimators: ``FitResult.status``, ``BatchFitResult.status``, ``MinimizeResult.reason``.

    ``RESULTS(code)`` turns a code back into a member; each member has a :attr:`message` (what happened
    and, for a failure, the remedy) and :attr:`converged`. The codes:

    * ``0`` ``running`` — not stopped (never in a returned result);
    * ``1`` ``gtol`` — converged: gradient below ``gtol``;
    * ``2`` ``ftol`` — converged: relative cost decrease below ``ftol``;
    * ``3`` ``xtol`` — converged: relative step below ``xtol``;
    * ``4`` ``zero_residual`` — converged: the residual is at roundoff (noise-free data);
    * ``5`` ``max_iter`` — not converged: the iteration limit was reached;
    * ``6`` ``nonfinite_start`` — not converged: the residual is not finite at the guess;
    * ``7`` ``no_progress`` — not converged: no step reduces the cost.
    * ``8`` ``stalled`` — not converged: gradient descent stalled away from a stationary point; raising
      ``max_iter`` does not help (use :class:`~identification.LevenbergMarquardt` or a better guess).

    Example:
        >>> from identification import RESULTS
        >>> RESULTS(2).name, RESULTS(2).converged
        ('ftol', True)
        >>> RESULTS.max_iter.converged, int(RESULTS.no_progress)
        (False, 7)
    """

    running = 0
    gtol = 1
    ftol = 2
    xtol = 3
    zero_residual = 4
    max_iter = 5
    nonfinite_start = 6
    no_progress = 7
    stalled = 8

    @property
    def message(self) -> str:
        """What happened; for a failure, the remedy."""
        return _MESSAGES[self]

    @property
    def converged(self) -> bool:
        """Whether this stop counts as convergence."""
        return self in (RESULTS.gtol, RESULTS.ftol, RESULTS.xtol, RESULTS.zero_residual)


_MESSAGES = {
    RESULTS.running: "running",
    RESULTS.gtol: "converged: gradient below gtol",
    RESULTS.ftol: "converged: relative cost decrease below ftol",
    RESULTS.xtol: "converged: relative step below xtol",
    RESULTS.zero_residual: "converged: residual reduced to roundoff (zero-residual problem)",
    RESULTS.max_iter: "not converged: max_iter reached; raise max_iter or improve the guess",
    RESULTS.nonfinite_start: "not converged: the residual is not finite at the initial guess; check the guess and "
    "the data",
    RESULTS.no_progress: "not converged: no step reduces the cost (damping exhausted); the problem may be "
    "non-identifiable or the simulation unstable near the guess",
    RESULTS.stalled: "not converged: gradient descent stalled away from a stationary point (no step lowers the "
    "cost, or it falls too slowly to get there); raising max_iter will not help: use LevenbergMarquardt or "
    "start from a better guess",
}

#: ``{code: message}``, the same content as :class:`RESULTS`.
REASONS = {int(m): m.message for m in RESULTS}
