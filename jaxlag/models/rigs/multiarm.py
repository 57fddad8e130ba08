"""The Experimental Multi-Arm Pendulum (dynamicslab/MultiArm-Pendulum), cart locked: an arm chain.

Source: ``dynamicslab/MultiArm-Pendulum`` (MIT); Kaheman et al., "The Experimental Multi-Arm
Pendulum on a Cart", arXiv:2205.06231. Aluminium arms on ball bearings, optical encoders at 1 kHz.

Coordinates
    ``theta1`` … ``thetaN`` [rad]: **absolute** angle of each arm from the vertical, with
    **θ = 0 upright and θ = π hanging** (the rig's convention). No inputs (free swings).
Parameters (defaults: the authors' published values for the single/double pendulum)
    ``m_i`` [kg] arm mass; ``a_i`` [m] centre of mass from the arm's own pivot; ``L_i`` [m] pivot to
    the next pivot (arms 1 … N−1 only: the last arm's length does not enter the dynamics);
    ``I_i`` [kg m²] inertia **about the centre of mass**; ``k_i`` [N m s] joint damping; ``g`` [m/s²].

Physics
    p_i = Σ_{j<i} L_j e(θ_j) + a_i e(θ_i),  e(θ) = (sin θ, cos θ)   (height is the second component)
    T = Σ ½ m_i |ṗ_i|² + ½ I_i θ̇_i²,  V = Σ m_i g p_i,y
    D = ½ k1 θ̇1² + Σ_{i≥2} ½ k_i (θ̇_i − θ̇_{i−1})²   (bearing i sits between arms i−1 and i)

Identifiability
    Without an input, the data fix the equations only up to a common factor: for one arm only
    ``ω² = m1 g a1 / (I1 + m1 a1²)`` and ``k1 / (I1 + m1 a1²)``; for two arms six ratios of the
    seven combinations ``I1 + m1 a1² + m2 L1²``, ``I2 + m2 a2²``, ``m2 L1 a2``, ``(m1 a1 + m2 L1) g``,
    ``m2 a2 g``, ``k1``, ``k2``. Fix the masses, ``g`` and one length (see :func:`identifiable`).
"""

from __future__ import annotations

import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ...system import LagrangianSystem
from .._common import parameters
from .._data import data_dir

#: the project's shipped copy (``data/multiarm_pendulum/``, MIT, see its LICENSE)
DATA_DIR = data_dir("multiarm_pendulum")
_FILES = {
    1: ("single_pendulum_train.npz",),
    2: ("double_pendulum_train_segments_00-15.npz", "double_pendulum_train.npz"),
}

PUBLISHED = {
    1: {
        "a1": 0.14775490106282646,
        "m1": 0.1475845717930773,
        "I1": 0.00010911850520768577,
        "k1": 0.0002239401254935462,
        "g": 9.81001310127465,
    },
    2: {
        "m1": 0.09384397479834065,
        "m2": 0.13759597049941155,
        "a1": 0.10856521461039578,
        "a2": 0.11677901844565573,
        "L1": 0.17271920381751893,
        "I1": 0.00043752942975691005,
        "I2": 0.001268829392577409,
        "k1": 0.00023714278269358068,
        "k2": 1.0000001933055762e-05,
        "g": 9.808580233621502,
    },
}


def _names(n):
    names = []
    for i in range(1, n + 1):
        names += [f"m{i}", f"a{i}", f"I{i}", f"k{i}"]
        if i < n:
            names.append(f"L{i}")
    return names + ["g"]


def _units(n):
    u = {"g": "m/s^2"}
    for i in range(1, n + 1):
        u.update({f"m{i}": "kg", f"a{i}": "m", f"L{i}": "m", f"I{i}": "kg m^2", f"k{i}": "N m s", f"theta{i}": "rad"})
    return u


def multiarm(n_arms: int = 2, **params) -> LagrangianSystem:
    """Chain of ``n_arms`` arms with absolute angles (θ = 0 upright); see the module docstring.

    Args:
        n_arms: the number of arms (1 or 2 for the rig's published values; more repeat the second arm).
        **params: parameter defaults to override, by name: ``m_i, a_i, I_i, k_i`` for every arm,
            ``L_i`` for arms 1 … n−1, and ``g``.

    Returns:
        The :class:`~jaxlag.LagrangianSystem` (coordinates ``theta1 … thetaN``, no inputs).

    Raises:
        ValueError: ``n_arms < 1``.
        TypeError: a keyword names no parameter of this chain (e.g. ``L2`` of a two-arm chain: the last
            arm's length does not enter the dynamics); the message lists the valid names.

    Example:
        >>> import jaxlag
        >>> s = jaxlag.models.multiarm(2, k2=0.0)
        >>> s.coordinates, s.defaults["k2"]
        (('theta1', 'theta2'), 0.0)
    """
    n = int(n_arms)
    if n < 1:
        raise ValueError(f"n_arms must be at least 1, got {n_arms!r}")
    base = PUBLISHED.get(n)
    if base is None:  # more arms than published: repeat the last published arm
        base = dict(PUBLISHED[2])
        for i in range(3, n + 1):
            base.update(
                {
                    f"m{i}": base["m2"],
                    f"a{i}": base["a2"],
                    f"I{i}": base["I2"],
                    f"k{i}": base["k2"],
                    f"L{i - 1}": base["L1"],
                }
            )
    params = parameters(
        f"multiarm(n_arms={n})",
        {k: float(base[k]) for k in _names(n)},
        params,
        notes={f"L{n}": "the last arm's length does not enter the dynamics"},
    )

    def points_and_velocities(q, qd, p):
        out = []
        pivot = jnp.zeros(2, dtype=jnp.result_type(q, float))
        vpivot = jnp.zeros(2, dtype=jnp.result_type(qd, float))
        for i in range(n):
            e = jnp.stack([jnp.sin(q[i]), jnp.cos(q[i])])
            de = qd[i] * jnp.stack([jnp.cos(q[i]), -jnp.sin(q[i])])
            a = p[f"a{i + 1}"]
            out.append((pivot + a * e, vpivot + a * de))
            if i < n - 1:
                L = p[f"L{i + 1}"]
                pivot, vpivot = pivot + L * e, vpivot + L * de
        return out

    def kinetic(q, qd, p):
        T = 0.0
        for i, (_, v) in enumerate(points_and_velocities(q, qd, p)):
            T = T + 0.5 * p[f"m{i + 1}"] * (v @ v) + 0.5 * p[f"I{i + 1}"] * qd[i] ** 2
        return T

    def potential(q, p):
        V = 0.0
        for i, (r, _) in enumerate(points_and_velocities(q, jnp.zeros_like(q), p)):
            V = V + p[f"m{i + 1}"] * p["g"] * r[1]
        return V

    def dissipation(q, qd, p):
        D = 0.5 * p["k1"] * qd[0] ** 2
        for i in range(1, n):
            D = D + 0.5 * p[f"k{i + 1}"] * (qd[i] - qd[i - 1]) ** 2
        return D

    return LagrangianSystem(
        kinetic=kinetic,
        potential=potential,
        dissipation=dissipation,
        coordinates=tuple(f"theta{i}" for i in range(1, n + 1)),
        inputs=(),
        parameters=params,
        units=_units(n),
        name=f"multiarm{n}",
        metadata={
            "q0": (jnp.pi - 0.5,) + (jnp.pi,) * (n - 1),
            "qd0": (0.0,) * n,
            "published": dict(PUBLISHED.get(n, {})),
            "n_arms": n,
        },
    )


def single_pendulum(**defaults) -> LagrangianSystem:
    """One arm (the MultiArm rig's single pendulum)."""
    return multiarm(1, **defaults)


def double_pendulum(**defaults) -> LagrangianSystem:
    """Two arms (the MultiArm rig's double pendulum)."""
    return multiarm(2, **defaults)


def identifiable(p, n_arms: int) -> dict[str, float]:
    """The combinations a free swing determines (ratios, so any common scale cancels)."""
    if n_arms == 1:
        J = p["I1"] + p["m1"] * p["a1"] ** 2
        return {
            "omega0^2 = m1 g a1/(I1+m1 a1^2) [1/s^2]": p["m1"] * p["g"] * p["a1"] / J,
            "k1/(I1+m1 a1^2) [1/s]": p["k1"] / J,
        }
    if n_arms == 2:
        C = p["m2"] * p["L1"] * p["a2"]
        return {
            "(I1+m1 a1^2+m2 L1^2)/(m2 L1 a2)": (p["I1"] + p["m1"] * p["a1"] ** 2 + p["m2"] * p["L1"] ** 2) / C,
            "(I2+m2 a2^2)/(m2 L1 a2)": (p["I2"] + p["m2"] * p["a2"] ** 2) / C,
            "(m1 a1+m2 L1) g/(m2 L1 a2) [1/s^2]": (p["m1"] * p["a1"] + p["m2"] * p["L1"]) * p["g"] / C,
            "g/L1 [1/s^2]": p["g"] / p["L1"],
            "k1/(m2 L1 a2) [1/s]": p["k1"] / C,
            "k2/(m2 L1 a2) [1/s]": p["k2"] / C,
        }
    raise ValueError("identifiable() is written out for one or two arms")


def load_segments(n_arms: int, source=None) -> list[tuple[np.ndarray, np.ndarray]]:
    """The rig's training segments as ``[(t (N,), y (N, 2n)), ...]``; ``y`` columns θ1..θn, θ̇1..θ̇n.

    The segments are consecutive pieces of one record (each starts one sample after the previous
    ends), so neighbouring segments may be joined into one experiment.

    Args:
        n_arms: 1 or 2, the arm count of the record (checked against the width of ``y``).
        source: ``None`` for the shipped copy in ``data/multiarm_pendulum/`` (all 4 single-pendulum
            segments; double-pendulum segments 0–15 of 26); a folder holding the original
            ``single_pendulum_train.npz`` / ``double_pendulum_train.npz``; or the path of any ``.npz`` in
            the rig's format (``segment_<id>_t``, ``segment_<id>_y`` arrays, e.g. the original
            ``*_pendulum_test.npz``).

    Returns:
        The segments in the order of their ids.

    Raises:
        ValueError: ``n_arms`` is not 1 or 2 with ``source=None``; the file holds no segments, or a
            segment's ``y`` is not ``(len(t), 2 n_arms)``.
        FileNotFoundError: no such file.

    Example:
        >>> from jaxlag.models.rigs import multiarm
        >>> segs = multiarm.load_segments(1)
        >>> len(segs), segs[0][1].shape
        (4, (9167, 2))
    """
    if source is None:
        if n_arms not in _FILES:
            raise ValueError(f"the rig has data for 1 or 2 arms, not {n_arms!r}")
        path = DATA_DIR / _FILES[n_arms][0]
    elif Path(source).is_dir():
        if n_arms not in _FILES:
            raise ValueError(f"the rig has data for 1 or 2 arms, not {n_arms!r}")
        path = Path(source) / _FILES[n_arms][-1]
    else:
        path = Path(os.fspath(source))
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such MultiArm record")
    with np.load(path) as z:
        ids = sorted(k[len("segment_") : -2] for k in z.files if k.startswith("segment_") and k.endswith("_t"))
        segs = [
            (np.asarray(z[f"segment_{i}_t"], dtype=float), np.asarray(z[f"segment_{i}_y"], dtype=float)) for i in ids
        ]
    if not segs:
        raise ValueError(f"{path}: no segment_<id>_t / segment_<id>_y arrays (found {list(np.load(path).files)})")
    for i, (t, y) in zip(ids, segs, strict=True):
        if t.ndim != 1 or y.shape != (t.shape[0], 2 * n_arms):
            raise ValueError(
                f"{path}: segment {i} has t of shape {t.shape} and y of shape {y.shape}; a record of "
                f"{n_arms} arm(s) needs y of shape (len(t), {2 * n_arms}) (θ1..θn, θ̇1..θ̇n)"
            )
    return segs
