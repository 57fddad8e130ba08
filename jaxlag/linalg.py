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

``cholesky_solve(M, b)`` and ``qr_r(A)`` are the same kind of building block for the small dense
systems of the estimators (normal equations, the R factor of a sensitivity Jacobian): written in
``jax.numpy`` vector operations, one per column, with no LAPACK call. A vmapped LAPACK call
(``potrf``, ``geqrf``, ``gesdd``) splits its batch over XLA's intra-op thread pool and blocks a pool
thread until the parts finish; two such programs running at once (two threads, or a batch sharded
over two CPU devices) then wait on each other for ever. Programs built from these functions have no
custom calls at all, so they can run concurrently and XLA:CPU compiles their loops whole.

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

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

UNROLL_MAX = 8

__all__ = ["spd_solve", "cholesky_solve", "qr_r", "is_positive_definite", "UNROLL_MAX"]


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
    """Solve ``M x = b`` for a small symmetric positive-definite ``M`` (see module docstring).

    Closed forms for ``n`` = 1 and 2, an unrolled Cholesky factorisation up to ``UNROLL_MAX``, LAPACK's
    Cholesky beyond; never a pseudo-inverse. Pure ``jax.numpy``: works under ``jit``, ``vmap`` and
    ``grad``. The mass-matrix solve of every :class:`~jaxlag.LagrangianSystem`.

    Args:
        M: ``(n, n)`` symmetric positive-definite matrix.
        b: ``(n,)`` right-hand side.

    Returns:
        ``x``, shape ``(n,)``. Definiteness is not checked here (under a trace no check is possible): the
        Cholesky branches give non-finite values for a matrix that is not positive definite, and
        :meth:`LagrangianSystem.check_state` checks a mass matrix eagerly.

    Raises:
        ValueError: shapes other than ``(n, n)`` and ``(n,)``.

    Example:
        >>> import jax.numpy as jnp, jaxlag
        >>> jaxlag.spd_solve(jnp.array([[4.0, 1.0], [1.0, 3.0]]), jnp.array([1.0, 2.0])).tolist()
        [0.09090909090909091, 0.6363636363636364]
    """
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


def cholesky_solve(M, b):
    """Solve ``M x = b`` for a symmetric positive-definite ``M`` ``(n, n)`` and ``b`` ``(n,)`` by a
    column-oriented Cholesky factorisation ``M = L Lᵀ`` and two triangular substitutions, each step a
    few vector operations of length ``n`` (``O(n)`` operations in the program, ``O(n³)`` arithmetic;
    no LAPACK call, see the module docstring). Not positive definite: non-finite entries.

    >>> import jax.numpy as jnp
    >>> from jaxlag.linalg import cholesky_solve
    >>> cholesky_solve(jnp.array([[4.0, 2.0, 0.0], [2.0, 5.0, 1.0], [0.0, 1.0, 2.0]]), jnp.array([2.0, 3.0, 1.0])) * 7
    Array([2., 3., 2.], dtype=float64)
    """
    M = jnp.asarray(M)
    b = jnp.asarray(b)
    n = M.shape[-1]
    if M.shape != (n, n) or b.shape != (n,):
        raise ValueError(f"cholesky_solve expects M of shape (n, n) and b of shape (n,); got {M.shape} and {b.shape}")
    rows = jnp.arange(n)
    L = jnp.zeros_like(M)
    for j in range(n):
        # column j of L: (M[:, j] - Σ_{k<j} L[:, k] L[j, k]) / L[j, j], zero above the diagonal
        v = M[:, j] - jnp.sum(L * L[j][None, :], axis=1)
        d = jnp.sqrt(v[j])
        L = L.at[:, j].set(jnp.where(rows >= j, v / d, 0.0))
    y = jnp.zeros_like(b)
    for i in range(n):  # L y = b
        y = y.at[i].set((b[i] - jnp.sum(L[i] * y)) / L[i, i])
    x = jnp.zeros_like(b)
    for i in reversed(range(n)):  # Lᵀ x = y
        x = x.at[i].set((y[i] - jnp.sum(L[:, i] * x)) / L[i, i])
    return x


def qr_r(A):
    """The ``(n, n)`` upper-triangular factor ``R`` of ``A = QR`` for ``A`` ``(m, n)``, ``m ≥ n``, by
    Householder reflections in vector operations (no LAPACK call, see the module docstring). ``RᵀR =
    AᵀA`` and ``R`` has the singular values and right-singular vectors of ``A``, without squaring
    its condition number as the normal matrix does. Row signs follow the reflections (``R[k, k]`` may
    be negative).

    >>> import jax.numpy as jnp
    >>> from jaxlag.linalg import qr_r
    >>> A = jnp.array([[3.0, 1.0], [4.0, 2.0], [0.0, 2.0]])
    >>> bool(jnp.allclose(qr_r(A).T @ qr_r(A), A.T @ A))
    True
    """
    A = jnp.asarray(A)
    if A.ndim != 2 or A.shape[0] < A.shape[1]:
        raise ValueError(f"qr_r expects a matrix of shape (m, n) with m >= n; got {A.shape}")
    m, n = A.shape
    rows = jnp.arange(m)

    def reflect(k, A):
        x = jnp.where(rows >= k, jax.lax.dynamic_index_in_dim(A, k, axis=1, keepdims=False), 0.0)
        norm = jnp.sqrt(jnp.sum(x * x))
        alpha = jnp.where(x[k] < 0, norm, -norm)  # reflect x onto alpha·e_k, no cancellation
        v = x.at[k].add(-alpha)
        vv = jnp.sum(v * v)
        scale = jnp.where(vv > 0, 2.0 / jnp.where(vv > 0, vv, 1.0), 0.0)
        return A - (scale * v)[:, None] * jnp.sum(v[:, None] * A, axis=0)[None, :]

    # one loop over the columns: unrolled, its n copies were 7n kernels to compile (~0.15 s for n = 8)
    A = jax.lax.fori_loop(0, n, reflect, A)
    return jnp.triu(A[:n])


def is_positive_definite(M, rtol: float = 1e-12) -> tuple[bool, float]:
    """Eager check: return (ok, condition estimate) for a concrete symmetric matrix."""
    M = np.asarray(M, dtype=float)
    if not np.all(np.isfinite(M)):
        return False, float("inf")
    w = np.linalg.eigvalsh(0.5 * (M + M.T))
    if w[0] <= rtol * max(abs(w[-1]), np.finfo(float).tiny):
        return False, float("inf") if w[0] <= 0 else float(w[-1] / w[0])
    return True, float(w[-1] / w[0])
