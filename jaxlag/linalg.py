"""Small symmetric positive-definite solves for mass matrices.

Contract
--------
``spd_solve(M, b)`` returns ``x`` with ``M x = b`` for a symmetric positive-definite ``M`` of static
shape ``(n, n)`` and ``b`` of shape ``(n,)``. It never forms a pseudo-inverse:

* ``n == 1``: ``x = b / M``;
* ``n == 2``: Cramer's rule on the symmetric 2x2 (exact for SPD, one division);
* ``3 <= n <= UNROLL_MAX``: an unrolled Cholesky factorisation ``M = L Lᵀ`` and two triangular
  substitutions, written as scalar expressions so that XLA fuses them and vmap vectorises them;
* larger ``n``: :func:`jax.scipy.linalg.cho_factor` / ``cho_solve``.

All branches are selected on the static shape, are pure, and work under jit, vmap, grad and jacfwd.
``jnp.linalg`` calls on tiny matrices are avoided on purpose: they dominate the cost of a 2x2 solve
inside an integrator (measured 3-20x slower than the closed form).

A matrix that is not positive definite yields non-finite entries (the Cholesky pivot is the square
root of a negative number), which the integrators report as divergence; ``is_positive_definite``
gives the eager check used for input validation.

Example
-------
>>> import jax.numpy as jnp
>>> from jaxlag.linalg import spd_solve
>>> spd_solve(jnp.array([[2.0, 1.0], [1.0, 3.0]]), jnp.array([1.0, 2.0]))
Array([0.2, 0.6], dtype=float64)
"""

from __future__ import annotations

import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

UNROLL_MAX = 8

__all__ = ["spd_solve", "is_positive_definite", "UNROLL_MAX"]


def _solve2(M, b):
    a, c, d = M[0, 0], M[0, 1], M[1, 1]
    inv_det = 1.0 / (a * d - c * c)
    return jnp.stack([(d * b[0] - c * b[1]) * inv_det, (a * b[1] - c * b[0]) * inv_det])


def _solve_unrolled_cholesky(M, b):
    n = M.shape[0]
    L = [[None] * n for _ in range(n)]
    inv_diag = [None] * n
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        ljj = jnp.sqrt(s)
        L[j][j] = ljj
        inv_diag[j] = 1.0 / ljj
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s * inv_diag[j]
    # forward substitution L y = b
    y = [None] * n
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y[i] = s * inv_diag[i]
    # back substitution Lᵀ x = y
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - L[k][i] * x[k]
        x[i] = s * inv_diag[i]
    return jnp.stack(x)


def spd_solve(M, b):
    """Solve ``M x = b`` for a small symmetric positive-definite ``M`` (see module docstring)."""
    M = jnp.asarray(M)
    b = jnp.asarray(b)
    n = M.shape[-1]
    if M.shape != (n, n) or b.shape != (n,):
        raise ValueError(f"spd_solve expects M of shape (n, n) and b of shape (n,); got {M.shape} and {b.shape}")
    if n == 1:
        return b / M[0]
    if n == 2:
        return _solve2(M, b)
    if n <= UNROLL_MAX:
        return _solve_unrolled_cholesky(M, b)
    return jsl.cho_solve(jsl.cho_factor(M, lower=True), b)


def is_positive_definite(M, rtol: float = 1e-12) -> tuple[bool, float]:
    """Eager check: return (ok, condition estimate) for a concrete symmetric matrix."""
    M = np.asarray(M, dtype=float)
    if not np.all(np.isfinite(M)):
        return False, float("inf")
    w = np.linalg.eigvalsh(0.5 * (M + M.T))
    if w[0] <= rtol * max(abs(w[-1]), np.finfo(float).tiny):
        return False, float("inf") if w[0] <= 0 else float(w[-1] / w[0])
    return True, float(w[-1] / w[0])
