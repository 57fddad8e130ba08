"""jaxlag.linalg: the small solves, checked against NumPy's LAPACK (an independent implementation).

``cholesky_solve`` and ``qr_r`` exist so that batched estimator programs hold no LAPACK custom call
(vmapped LAPACK kernels block XLA's thread pool and deadlock concurrent programs); the tests check the
numbers and that the compiled programs really contain no custom call.
"""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxlag.linalg import cholesky_solve, qr_r, spd_solve


def _spd(rng, n):
    A = rng.normal(size=(3 * n, n))
    return A.T @ A + 0.1 * np.eye(n)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 12])
def test_cholesky_solve_matches_numpy(n):
    rng = np.random.default_rng(n)
    M, b = _spd(rng, n), rng.normal(size=n)
    x = np.asarray(cholesky_solve(jnp.asarray(M), jnp.asarray(b)))
    ref = np.linalg.solve(M, b)
    np.testing.assert_allclose(x, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    if n <= 8:
        np.testing.assert_allclose(
            np.asarray(spd_solve(jnp.asarray(M), jnp.asarray(b))), ref, rtol=1e-11, atol=1e-12 * np.abs(ref).max()
        )


def test_cholesky_solve_vmaps_and_differentiates():
    rng = np.random.default_rng(0)
    Ms = np.stack([_spd(rng, 6) for _ in range(5)])
    bs = rng.normal(size=(5, 6))
    xs = np.asarray(jax.vmap(cholesky_solve)(jnp.asarray(Ms), jnp.asarray(bs)))
    np.testing.assert_allclose(xs, np.linalg.solve(Ms, bs[..., None])[..., 0], rtol=1e-11, atol=1e-12)
    # d/db of M⁻¹b is M⁻¹, by central differences as the reference
    J = np.asarray(jax.jacfwd(cholesky_solve, argnums=1)(jnp.asarray(Ms[0]), jnp.asarray(bs[0])))
    eps = 1e-6
    fd = np.stack(
        [
            (np.linalg.solve(Ms[0], bs[0] + eps * e) - np.linalg.solve(Ms[0], bs[0] - eps * e)) / (2 * eps)
            for e in np.eye(6)
        ],
        axis=1,
    )
    np.testing.assert_allclose(J, fd, rtol=1e-7, atol=1e-9)


def test_cholesky_solve_of_an_indefinite_matrix_is_not_finite():
    x = cholesky_solve(jnp.array([[1.0, 2.0], [2.0, 1.0]]), jnp.array([1.0, 0.0]))
    assert not np.all(np.isfinite(np.asarray(x)))
    with pytest.raises(ValueError, match="cholesky_solve expects"):
        cholesky_solve(jnp.eye(3), jnp.ones(2))


@pytest.mark.parametrize("shape", [(7, 1), (40, 4), (200, 8), (9, 9)])
def test_qr_r_matches_numpy(shape):
    rng = np.random.default_rng(shape[1])
    A = rng.normal(size=shape) * np.logspace(0, 3, shape[1])[None, :]  # columns of different scales
    R = np.asarray(qr_r(jnp.asarray(A)))
    assert np.array_equal(R, np.triu(R))
    np.testing.assert_allclose(R.T @ R, A.T @ A, rtol=1e-12, atol=1e-12 * np.abs(A.T @ A).max())
    np.testing.assert_allclose(np.abs(R), np.abs(np.linalg.qr(A, mode="r")), rtol=1e-10, atol=1e-12 * np.abs(R).max())
    np.testing.assert_allclose(np.linalg.svd(R, compute_uv=False), np.linalg.svd(A, compute_uv=False), rtol=1e-12)


def test_qr_r_keeps_a_tiny_singular_value_the_normal_matrix_loses():
    """A column dependence at 1e-10 relative: R resolves it, AᵀA (condition 1e20) cannot."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(100, 3))
    A[:, 2] = A[:, 0] + 1e-10 * rng.normal(size=100)
    s_ref = np.linalg.svd(A, compute_uv=False)
    s = np.linalg.svd(np.asarray(qr_r(jnp.asarray(A))), compute_uv=False)
    np.testing.assert_allclose(s, s_ref, rtol=1e-6)
    assert s[-1] / s[0] < 1e-9


def test_no_custom_calls_in_compiled_programs():
    rng = np.random.default_rng(1)
    M, b, A = _spd(rng, 8), rng.normal(size=8), rng.normal(size=(50, 8))
    for f, args in (
        (jax.vmap(cholesky_solve), (np.stack([M] * 4), np.stack([b] * 4))),
        (jax.vmap(qr_r), (np.stack([A] * 4),)),
    ):
        txt = jax.jit(f).lower(*args).compile().as_text()
        assert not re.findall(r"custom_call_target=\"([^\"]+)\"", txt)
    # the reference: the LAPACK route does have one (so the check above can fail)
    lapack = jax.jit(jax.vmap(lambda M_, b_: jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(M_), b_)))
    assert re.findall(r"custom_call_target", lapack.lower(np.stack([M] * 4), np.stack([b] * 4)).compile().as_text())
