"""Gauss–Newton covariance, standard errors, confidence intervals and identifiability.

Contract
--------
:func:`analyse` is a pure JAX function (vmappable, so ``fit_batch`` gets per-element uncertainty)
of the solution ``z``, the residual ``r`` and the Jacobian ``J = ∂r/∂z``; with ``xp=numpy`` the same
code runs on the host (``fit`` does that: a NumPy SVD of one Jacobian costs well under a millisecond,
while compiling it into the fit program cost 0.25 s):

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
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Analysis", "analyse"]


class Analysis(NamedTuple):
    se_z: jax.Array            # standard errors on the transformed scale (inf where undetermined)
    cov_z: jax.Array           # covariance of the free parameters on the transformed scale
    singular_values: jax.Array  # of the scaled sensitivity, descending
    directions: jax.Array      # right-singular vectors (rows), in relative parameter changes
    identifiable: jax.Array
    sigma2: jax.Array


def analyse(spec, z, r, J, cost, n_data: int, known_noise: bool, rtol: float, xp=jnp) -> Analysis:
    p = spec.n_free
    if xp is np:
        z, r, J, cost = (np.asarray(a, dtype=float) for a in (z, r, J, cost))
        if not (np.all(np.isfinite(J)) and np.all(np.isfinite(z))):
            # a failed fit (non-finite start): what LAPACK under JAX returns, where NumPy would raise
            nan = np.full(p, np.nan)
            return Analysis(nan, np.full((p, p), np.nan), nan, np.full((p, p), np.nan), np.asarray(False),
                            np.asarray(np.nan))
    Jp, Jn = J[:, :p], J[:, p:]
    if Jn.shape[1] > 0:
        Q, _ = xp.linalg.qr(Jn)
        Jp = Jp - Q @ (Q.T @ Jp)
    zp = z[:p]
    dpdz = spec.dp_dz(zp)
    pv = xp.stack([spec.from_z(zp)[k] for k in spec.free])
    rel_scale = xp.where(xp.abs(pv) > 0, xp.abs(pv), 1.0) / dpdz
    Js = Jp * rel_scale[None, :]
    _, S, Vt = xp.linalg.svd(Js, full_matrices=False)
    rel = S / xp.maximum(S[0], 1e-300)
    good = rel > rtol
    identifiable = xp.all(good)
    dof = max(n_data - J.shape[1], 1)
    sigma2 = xp.asarray(1.0) if known_noise else 2.0 * cost / dof
    # covariance of the relative (scaled) coordinates, then back to z: z-scale = rel_scale * s-scale
    inv = xp.where(good, 1.0 / xp.where(good, S, 1.0) ** 2, 0.0)
    cov_s = sigma2 * (Vt.T * inv[None, :]) @ Vt
    cov_z = cov_s * (rel_scale[:, None] * rel_scale[None, :])
    involved = xp.any((~good)[None, :] & (xp.abs(Vt.T) > 1e-6), axis=1)
    se_z = xp.where(involved, xp.inf, xp.sqrt(xp.maximum(xp.diagonal(cov_z), 0.0)))
    return Analysis(se_z, cov_z, S, Vt, identifiable, sigma2)
