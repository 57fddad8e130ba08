"""Gauss–Newton covariance, standard errors, confidence intervals and identifiability.

Contract
--------
:func:`analyse` is a pure JAX function (vmappable) of the solution ``z``, the residual ``r`` and the
Jacobian ``J = ∂r/∂z``; with ``xp=numpy`` the same code runs on the host, for one fit or a whole
batch (leading axes). ``fit`` and ``fit_batch`` reduce the Jacobian in their programs to the
``(p, p)`` factor of :func:`reduce_jacobian` (pure ``jax.numpy``, no LAPACK call) and analyse it, or
all of a batch's factors at once, on the host (compiling the analysis into the program cost 0.25 s):

* Nuisance columns (initial states) are projected out: ``J⊥ = (I - P_n) J_p`` with ``P_n`` the
  orthogonal projector on the nuisance columns (QR), so ``J⊥ᵀJ⊥`` is the Schur complement and its
  inverse equals the parameter block of ``(JᵀJ)⁻¹``.
* Identifiability uses the SVD of the *scaled* sensitivity ``∂r/∂ln|p|`` (columns of ``J⊥`` scaled by
  ``|p| / (∂p/∂z)``). The parameters are locally identifiable when ``σ_min / σ_max > rtol``; otherwise
  every right-singular vector below the threshold is a direction in relative parameter changes that
  the data do not determine (for the cart–pendulum in free response, ``ln m1 + ln m2 + ln k + ln b``).
* Covariance in ``z``: ``s² (J⊥ᵀJ⊥)⁻¹`` with ``s² = 2·cost / (m - n_z)`` (or 1 when the noise levels
  are given, since residuals are then whitened). Parameters that take part in an undetermined
  direction get an infinite standard error, never a tight one.
* Standard errors in physical units by the delta method, ``se_p = (∂p/∂z)·se_z``; confidence intervals
  (in :mod:`identification.fit`) are formed on ``z`` and mapped back.
* A parameter *at a bound* (``at_bound``: -1 lower, +1 upper, 0 inside): a :class:`Bounded` parameter
  within ``BOUND_RTOL`` (1e-8) of the width of its interval from either end (``sigmoid(z) < 1e-8`` or
  ``> 1 - 1e-8``), or any parameter whose ``∂p/∂z`` is not positive and finite (the logistic or
  exponential underflowed: ``z`` ran off towards ``±∞``). There ``∂p/∂z → 0`` carries no sensitivity,
  and the scale ``|p|/(∂p/∂z)`` is infinite (``0·∞`` was NaN in the SVD input, and the SVD failed). Such a
  parameter is analysed as held at its bound: its column is replaced by a column orthogonal to all
  others, so the other parameters' covariance is the one with it fixed, and its own standard error is
  NaN (undetermined; :func:`identification.result.package` reports a one-sided interval).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxlag.linalg import qr_r

from .transforms import Bounded

__all__ = ["Analysis", "analyse", "reduce_jacobian", "at_bound", "BOUND_RTOL"]

#: A bounded parameter within this fraction of its interval's width from an end is at that bound.
BOUND_RTOL = 1e-8


class Analysis(NamedTuple):
    se_z: jax.Array  # standard errors on the transformed scale (inf where undetermined)
    cov_z: jax.Array  # covariance of the free parameters on the transformed scale
    singular_values: jax.Array  # of the scaled sensitivity, descending
    directions: jax.Array  # right-singular vectors (rows), in relative parameter changes
    identifiable: jax.Array  # structural: every direction above the rtol threshold
    sigma2: jax.Array
    at_bound: jax.Array | None = None  # per free parameter: -1 at its lower bound, +1 at its upper, 0 inside


def at_bound(spec, zp, xp=jnp):
    """Per free parameter, ``-1`` at its lower bound, ``+1`` at its upper bound, ``0`` inside (see the module
    docstring): ``sigmoid(z)`` of a :class:`~identification.transforms.Bounded` parameter within
    :data:`BOUND_RTOL` of 0 or 1, or ``∂p/∂z`` not positive and finite (sign from ``z``). Elementwise in the
    leading (batch) axes of ``zp``; ``xp``: ``jax.numpy`` or ``numpy``."""
    dpdz = spec.dp_dz(zp)
    lim = float(np.log(1.0 / BOUND_RTOL - 1.0))
    cols = []
    for i, t in enumerate(spec.transforms):
        z = zp[..., i]
        d = dpdz[..., i]
        dead = ~(xp.isfinite(d) & (d > 0))
        lower = (z < -lim) if isinstance(t, Bounded) else (dead & (z < 0))
        upper = (z > lim) if isinstance(t, Bounded) else (dead & (z >= 0))
        cols.append(xp.where(lower, -1, xp.where(upper, 1, 0)))
    return xp.stack(cols, axis=-1)


def reduce_jacobian(J, p: int):
    """The ``(p, p)`` factor ``R⊥`` with ``R⊥ᵀR⊥ = J⊥ᵀJ⊥``: the parameter block of the R factor of the
    QR decomposition of ``[J_n | J_p]`` (nuisance columns first). ``analyse(..., R⊥, n_z=J.shape[1])``
    equals ``analyse(..., J)``: ``J⊥ = Q₂R⊥`` with orthonormal ``Q₂``, so the projection, singular values
    and right-singular vectors are those of ``R⊥``. Pure ``jax.numpy`` with no LAPACK call
    (:func:`jaxlag.linalg.qr_r`), so the fit programs reduce their ``(m, n_z)`` Jacobians and the host
    analyses ``(p, p)`` (or ``(B, p, p)``) factors."""
    R = qr_r(jnp.concatenate([J[:, p:], J[:, :p]], axis=1))
    return R[R.shape[0] - p :, R.shape[1] - p :]


def analyse(
    spec, z, r, J, cost, n_data: int, known_noise: bool, rtol: float, xp=jnp, n_z: int | None = None
) -> Analysis:
    """The analysis of one fit, or of a batch with ``xp=numpy``: leading axes of ``z``, ``J``, ``cost``
    are batch axes. ``J`` is the Jacobian ``(m, n_z)`` or the reduced ``(p, p)`` factor of
    :func:`reduce_jacobian` with ``n_z`` (the number of unknowns, for the degrees of freedom)."""
    p = spec.n_free
    n_z = J.shape[-1] if n_z is None else int(n_z)
    bad = None
    if xp is np:
        z, J, cost = (np.array(a, dtype=float) for a in (z, J, cost))
        # a failed fit (non-finite start) gets a NaN analysis, as LAPACK under JAX gives, where NumPy
        # would raise: analyse a harmless stand-in and blank those elements afterwards
        bad = ~(np.all(np.isfinite(J), axis=(-2, -1)) & np.all(np.isfinite(z), axis=-1))
        if np.any(bad):
            J[bad] = np.eye(*J.shape[-2:])
            z[bad] = 0.0
    Jp, Jn = J[..., :p], J[..., p:]
    if Jn.shape[-1] > 0:
        Q, _ = xp.linalg.qr(Jn)
        Jp = Jp - Q @ (xp.swapaxes(Q, -1, -2) @ Jp)
    zp = z[..., :p]
    dpdz = spec.dp_dz(zp)
    pv = xp.stack([spec.from_z(zp)[k] for k in spec.free], axis=-1)
    bound = at_bound(spec, zp, xp)
    free_ = bound == 0
    # a parameter at a bound has no usable sensitivity (dp/dz -> 0 makes |p|/dpdz infinite): scale 1, and
    # its column replaced below
    rel_scale = xp.where(free_, xp.where(xp.abs(pv) > 0, xp.abs(pv), 1.0) / xp.where(free_, dpdz, 1.0), 1.0)
    Js = Jp * rel_scale[..., None, :]
    if xp is jnp or np.any(~free_):
        # the at-bound columns become (largest column norm) × a unit vector in extra rows, orthogonal to
        # every other column: the SVD then splits into that of the others (as if the bound parameter were
        # fixed) and one direction per bound parameter (the host path takes this branch only when needed,
        # so a fit with no parameter at a bound is analysed exactly as before)
        Js = xp.where(free_[..., None, :], Js, 0.0)
        norm = xp.max(xp.sqrt(xp.sum(Js * Js, axis=-2)), axis=-1)
        norm = xp.where(norm > 0, norm, 1.0)
        extra = (~free_)[..., None, :] * xp.eye(p) * norm[..., None, None]
        Js = xp.concatenate([Js, extra], axis=-2)
    _, S, Vt = xp.linalg.svd(Js, full_matrices=False)
    rel = S / xp.maximum(S[..., :1], 1e-300)
    good = rel > rtol
    identifiable = xp.all(good, axis=-1)
    dof = max(n_data - n_z, 1)
    sigma2 = xp.ones_like(cost) if known_noise else 2.0 * cost / dof
    # covariance of the relative (scaled) coordinates, then back to z: z-scale = rel_scale * s-scale
    inv = xp.where(good, 1.0 / xp.where(good, S, 1.0) ** 2, 0.0)
    V = xp.swapaxes(Vt, -1, -2)
    cov_s = sigma2[..., None, None] * (V * inv[..., None, :]) @ Vt
    cov_z = cov_s * (rel_scale[..., :, None] * rel_scale[..., None, :])
    involved = xp.any((~good)[..., None, :] & (xp.abs(V) > 1e-6), axis=-1)
    se_z = xp.where(involved, xp.inf, xp.sqrt(xp.maximum(xp.diagonal(cov_z, axis1=-2, axis2=-1), 0.0)))
    # a parameter at a bound: undetermined (NaN), and no covariance with the others
    se_z = xp.where(free_, se_z, xp.nan)
    both = free_[..., :, None] & free_[..., None, :]
    cov_z = xp.where(both, cov_z, xp.nan)
    out = Analysis(se_z, cov_z, S, Vt, identifiable, sigma2, bound)
    if bad is not None and np.any(bad):
        out = Analysis(
            *(
                np.where(bad.reshape(bad.shape + (1,) * (np.ndim(a) - bad.ndim)), np.nan, a)
                if np.asarray(a).dtype.kind == "f"
                else np.where(bad.reshape(bad.shape + (1,) * (np.ndim(a) - bad.ndim)), 0, a)
                if np.asarray(a).dtype.kind == "i"
                else np.where(bad, False, a)
                for a in out
            )
        )
    return out
