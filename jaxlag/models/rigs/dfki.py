"""The DFKI RIC Underactuated Lab double pendulum (acrobot/pendubot platform), design C.1.

Source: ``dfki-ric-underactuated-lab/double_pendulum`` (BSD-3-Clause); Wiebe et al., "Open Source
Dual-Purpose Acrobot and Pendubot Platform", IEEE RAM 31(2), 2024. The rig's own model is
``M(q) q̈ + C(q, q̇) q̇ − G(q) + F(q̇) = τ``; this module writes the same model as a Lagrangian so that
autodiff reproduces it term by term.

Coordinates
    ``q1`` [rad]: link 1 (shoulder, fixed base) from the downward vertical;
    ``q2`` [rad]: link 2 **relative to link 1** (elbow). ``q = 0`` hangs straight down.
Inputs
    ``tau1``, ``tau2`` [N·m]: the joint torques (the rig records them, estimated from motor current).
    By virtual work on the relative coordinates they enter as ``Q = (τ1, τ2)``.
Parameters (defaults: the authors' ``model_2.0`` identification)
    ``m1``, ``m2`` [kg] link masses; ``r1``, ``r2`` [m] pivot-to-centre-of-mass distances;
    ``I1``, ``I2`` [kg m²] link inertias **about the joint axes** (not about the centres of mass);
    ``Ir`` [kg m²] motor rotor inertia; ``gr`` = 6 gear ratio (fixed); ``l1`` = 0.2 m,
    ``l2`` = 0.3 m link lengths (fixed; ``l2`` does not enter the dynamics);
    ``b1``, ``b2`` [N m s] viscous friction; ``cf1``, ``cf2`` [N m] Coulomb friction; ``g`` [m/s²].

Physics
    T = ½ I1 q̇1² + ½ m2 l1² q̇1² + m2 l1 r2 cos q2 · q̇1 (q̇1 + q̇2) + ½ I2 (q̇1 + q̇2)²
        + ½ Ir (gr q̇1)² + ½ Ir (q̇1 − gr q̇2)²                       (the two motor rotors)
    V = −m1 g r1 cos q1 − m2 g (l1 cos q1 + r2 cos(q1 + q2))
    D = ½ b1 q̇1² + ½ b2 q̇2²
    Q = (τ1 − cf1 atan(k q̇1), τ2 − cf2 atan(k q̇2)),  k = 100 s/rad (the rig's smoothing).

    Hence M11 = I1 + I2 + m2 l1² + 2 m2 l1 r2 cos q2 + gr² Ir + Ir, M12 = I2 + m2 l1 r2 cos q2 − gr Ir,
    M22 = I2 + gr² Ir: exactly the rig's mass matrix (rotor 1 spins at gr·q̇1 on the base; rotor 2
    sits on link 1 and spins at q̇1 − gr·q̇2, which gives the −gr·Ir coupling).

Identifiability
    Torque data determine only the *base parameters* ``I1 + m2 l1²``, ``I2``, ``m2 r2``,
    ``m1 r1 + m2 l1``, ``Ir``, ``b_i``, ``cf_i`` (see :func:`base_parameters`): ``m1``, ``m2`` and
    ``r1`` cannot be separated. Fix ``m2`` and ``r1`` and every other parameter is identifiable; the
    torque is then *linear* in the free parameters (``I1, I2, m1, r2, Ir, b1, b2, cf1, cf2``).

Coulomb smoothness
    ``atan(100 q̇)`` has slope 100 at q̇ = 0: a stiff but smooth term. In an output-error simulation
    near velocity reversals it needs small steps (a step of 2 ms with cf ≈ 0.1 N·m and an inertia of
    ≈ 0.05 kg m² gives ``h·cf·100/I ≈ 0.4``, inside RK4's stability region but not accurate); equation
    error uses it pointwise and is unaffected. ``coulomb_slope=`` changes the 100.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ...signals import multisine
from ...system import LagrangianSystem
from .._common import parameters
from .._data import data_dir

#: the project's shipped copy (``data/dfki_double_pendulum/``, BSD-3-Clause, see its LICENSE)
DATA_DIR = data_dir("dfki_double_pendulum")
#: the recorded runs of 2023-06-29 (design C.1, sys_id) and what they excite
RUNS = {
    "20230629-143339": "10 s excitation, both joints driven",
    "20230629-143524": "10 s excitation, both joints driven",
    "20230629-143601": "10 s excitation, both joints driven (largest amplitudes)",
    "20230629-143704": "10 s excitation, shoulder passive (tau1 = 0), elbow driven",
    "20230629-144115": "10 s excitation, elbow passive (tau2 = 0), shoulder driven",
    "20230629-154220": "6 s swing-up, link 1 reaches upright",
    "20230629-154548": "6 s swing-up, link 1 reaches upright",
}
COLUMNS = ("time", "pos_meas1", "pos_meas2", "vel_meas1", "vel_meas2", "tau_con1", "tau_con2", "tau_meas1", "tau_meas2")

#: the authors' identified sets (data/system_identification/identified_parameters/design_C.1/...); their
#: l2 = 0.3 is the module constant L2, not a parameter
PUBLISHED = {
    "model_1.0": {
        "I1": 0.031887199591513114,
        "I2": 0.05086984812807257,
        "Ir": 6.287203962819607e-05,
        "b1": 0.001,
        "b2": 0.001,
        "cf1": 0.16,
        "cf2": 0.12,
        "g": 9.81,
        "gr": 6.0,
        "l1": 0.2,
        "m1": 0.5234602302310271,
        "m2": 0.6255677234174437,
        "r1": 0.2,
        "r2": 0.25569305436052964,
    },
    "model_2.0": {
        "I1": 0.042111626356002546,
        "I2": 0.0510352807011669,
        "Ir": 6.287203962819607e-05,
        "b1": 0.003690870343196907,
        "b2": 0.0006450852127932183,
        "cf1": 0.17467189894350432,
        "cf2": 0.10999997753612206,
        "g": 9.81,
        "gr": 6.0,
        "l1": 0.2,
        "m1": 0.7586436245588385,
        "m2": 0.33693688400430855,
        "r1": 0.2,
        "r2": 0.4684380078598044,
    },
}

#: the distal link length l2 = 0.3 m does not enter the dynamics (no load at the tip), so it is not a
#: parameter of the system (a declared parameter that changes nothing would be silently ignored)
L2 = 0.3
DEFAULTS = dict(PUBLISHED["model_2.0"])
#: parameters that are geometry/constants, never fitted
FIXED = ("gr", "l1", "g")
UNITS = {
    "m1": "kg",
    "m2": "kg",
    "r1": "m",
    "r2": "m",
    "l1": "m",
    "l2": "m",
    "I1": "kg m^2",
    "I2": "kg m^2",
    "Ir": "kg m^2",
    "gr": "1",
    "b1": "N m s",
    "b2": "N m s",
    "cf1": "N m",
    "cf2": "N m",
    "g": "m/s^2",
    "q1": "rad",
    "q2": "rad",
    "tau1": "N m",
    "tau2": "N m",
}


def kinetic(q, qd, p):
    _, q2 = q
    w1, w2 = qd
    gr, Ir = p["gr"], p["Ir"]
    links = (
        0.5 * p["I1"] * w1**2
        + 0.5 * p["m2"] * p["l1"] ** 2 * w1**2
        + p["m2"] * p["l1"] * p["r2"] * jnp.cos(q2) * w1 * (w1 + w2)
        + 0.5 * p["I2"] * (w1 + w2) ** 2
    )
    rotors = 0.5 * Ir * (gr * w1) ** 2 + 0.5 * Ir * (w1 - gr * w2) ** 2
    return links + rotors


def potential(q, p):
    q1, q2 = q
    return -p["g"] * (p["m1"] * p["r1"] * jnp.cos(q1) + p["m2"] * (p["l1"] * jnp.cos(q1) + p["r2"] * jnp.cos(q1 + q2)))


def dissipation(q, qd, p):
    return 0.5 * p["b1"] * qd[0] ** 2 + 0.5 * p["b2"] * qd[1] ** 2


def excitation(ts):
    """Default excitation for synthetic experiments: multisine joint torques of ≈ 0.5 and 0.3 N·m."""
    tau1 = multisine(ts, 0.5, freqs=(0.3, 0.7, 1.1, 1.6, 2.3))
    tau2 = multisine(ts, 0.3, freqs=(0.4, 0.9, 1.3, 1.9, 2.6))
    return jnp.stack([tau1, tau2], axis=1)


def base_parameters(p) -> dict[str, float]:
    """The combinations that torque data identify (the rig's model is linear in these)."""
    return {
        "I1+m2*l1^2": p["I1"] + p["m2"] * p["l1"] ** 2,
        "I2": p["I2"],
        "m2*r2": p["m2"] * p["r2"],
        "m1*r1+m2*l1": p["m1"] * p["r1"] + p["m2"] * p["l1"],
        "Ir": p["Ir"],
        "b1": p["b1"],
        "b2": p["b2"],
        "cf1": p["cf1"],
        "cf2": p["cf2"],
    }


def dfki_double_pendulum(coulomb_slope: float = 100.0, **params) -> LagrangianSystem:
    """The DFKI design C.1 double pendulum with rotor inertia and friction (see the module docstring).

    Args:
        coulomb_slope: ``k`` of the smoothed Coulomb friction ``cf · atan(k q̇)`` [s/rad] (the rig's 100).
        **params: parameter defaults to override, by name: ``m1, m2, r1, r2, I1, I2, Ir, gr, l1, b1, b2,
            cf1, cf2, g`` (the authors' ``model_2.0`` otherwise, :data:`DEFAULTS`).

    Returns:
        The :class:`~jaxlag.LagrangianSystem` (coordinates ``q1, q2``, inputs ``tau1, tau2``).

    Raises:
        TypeError: a keyword names no parameter (e.g. ``cf_1``, or ``l2``, which does not enter the
            dynamics); the message lists the valid names.

    Example:
        >>> import jaxlag
        >>> s = jaxlag.models.dfki_double_pendulum(cf1=0.2)
        >>> s.coordinates, s.defaults["cf1"]
        (('q1', 'q2'), 0.2)
    """
    k = float(coulomb_slope)
    values = parameters(
        "dfki_double_pendulum()",
        DEFAULTS,
        params,
        options=("coulomb_slope",),
        notes={"l2": f"the distal link length (L2 = {L2} m) does not enter the dynamics"},
    )

    def forces(t, q, qd, p, u):
        return jnp.stack([u[0] - p["cf1"] * jnp.arctan(k * qd[0]), u[1] - p["cf2"] * jnp.arctan(k * qd[1])])

    return LagrangianSystem(
        kinetic=kinetic,
        potential=potential,
        dissipation=dissipation,
        generalized_forces=forces,
        coordinates=("q1", "q2"),
        inputs=("tau1", "tau2"),
        parameters=values,
        units=UNITS,
        name="dfki_double_pendulum",
        metadata={
            "q0": (0.0, 0.0),
            "qd0": (0.0, 0.0),
            "fixed": FIXED,
            "published": PUBLISHED,
            "excitation": excitation,
            "coulomb_slope": k,
            "positive": ("m1", "m2", "r1", "r2", "I1", "I2", "Ir", "b1", "b2", "cf1", "cf2"),
        },
    )


# ---------------------------------------------------------------------------------------------- records
def _is_path(source) -> bool:
    """A path (``os.PathLike``, or a string naming an existing file or ending in ``.csv``/``.npz``)."""
    if isinstance(source, os.PathLike):
        return True
    return isinstance(source, str) and (source.endswith((".csv", ".npz")) or os.path.isfile(source))


def read_trajectory(path) -> dict[str, np.ndarray]:
    """Every column of one DFKI record file, ``{column: (N,) float64 array}``.

    Reads the rig's original format, a ``trajectory.csv`` (a header line of comma-separated column
    names, optionally after ``#``, as ``numpy.savetxt`` writes it; then one row of numbers per sample),
    or a ``.npz`` holding one array per column (the project's shipped copies). The record must hold the
    measured columns :data:`COLUMNS`.

    Args:
        path: the ``.csv`` or ``.npz`` file.

    Returns:
        ``{column name: (N,) array}`` for every column of the file.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a DFKI record: a column of :data:`COLUMNS` is missing (the message lists the ones
            found), the columns differ in length, or a row does not parse as numbers.

    Example:
        >>> from jaxlag.models.rigs import dfki
        >>> d = dfki.read_trajectory(dfki.DATA_DIR / "20230629-143601.npz")
        >>> d["time"].shape
        (5000,)
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such DFKI record file")
    if path.suffix == ".npz":
        with np.load(path) as z:
            out = {k: np.asarray(z[k], dtype=float) for k in z.files}
    else:
        with open(path, encoding="utf-8") as f:
            header = f.readline()
        names = [h.strip().strip('"') for h in header.lstrip("#").split(",")]
        try:
            table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, dtype=float)
        except ValueError as e:
            raise ValueError(
                f"{path}: not a DFKI trajectory.csv (a header line of column names, then rows of numbers): {e}"
            ) from None
        if table.shape[1] != len(names):
            raise ValueError(f"{path}: the header names {len(names)} columns but the rows hold {table.shape[1]}")
        out = {k: table[:, i].copy() for i, k in enumerate(names)}
    missing = [k for k in COLUMNS if k not in out]
    if missing:
        raise ValueError(
            f"{path}: not a DFKI double-pendulum record: it lacks the column(s) {missing}; found {list(out)}"
        )
    lengths = {v.shape for v in out.values()}
    if len(lengths) != 1 or len(next(iter(lengths))) != 1:
        raise ValueError(f"{path}: the columns must be 1-D arrays of one length; found shapes {sorted(lengths)}")
    return out


def load_run(run, root=None) -> dict[str, np.ndarray]:
    """One recorded run as ``{column: (N,) array}`` with the rig's column names (at least :data:`COLUMNS`).

    Args:
        run: a key of :data:`RUNS` (the last 6 digits are enough, e.g. ``"143601"``), read from the
            project's shipped copy ``data/dfki_double_pendulum/<run>.npz``; or the path of any DFKI record
            file (a ``trajectory.csv`` in the rig's original format, or a ``.npz``; see
            :func:`read_trajectory`), e.g. another day's ``.../sys_id/20230629/<run>/trajectory.csv``.
        root: with a key of :data:`RUNS`, a folder holding the original
            ``design_C.1__sys_id__20230629__<run>__trajectory.csv`` files to read instead of the shipped copy.

    Returns:
        ``{column: (N,) float64 array}``: the shipped copies hold the 9 :data:`COLUMNS`, an original
        ``trajectory.csv`` all of its columns.

    Raises:
        KeyError: ``run`` is neither a path nor a key of :data:`RUNS` (the message lists the runs).
        FileNotFoundError: the file does not exist.
        ValueError: the file is not a DFKI record (see :func:`read_trajectory`).

    Example:
        >>> from jaxlag.models.rigs import dfki
        >>> d = dfki.load_run("143601")
        >>> sorted(d) == sorted(dfki.COLUMNS), d["tau_meas1"].shape
        (True, (5000,))
    """
    if _is_path(run):
        if root is not None:
            raise ValueError(f"give either a run key with root= or the path of a record, not both (run={run!r})")
        return read_trajectory(run)
    matches = [k for k in RUNS if k == run or k.endswith(str(run))]
    if len(matches) != 1:
        raise KeyError(f"unknown run {run!r}; runs: {list(RUNS)} (or give the path of a trajectory.csv)")
    run = matches[0]
    if root is None:
        path = DATA_DIR / f"{run}.npz"
        if not path.exists():
            raise FileNotFoundError(f"{path} not found; the DFKI runs ship in the repository's data/ folder")
        return read_trajectory(path)
    return read_trajectory(Path(root) / f"design_C.1__sys_id__{run.split('-')[0]}__{run}__trajectory.csv")


#: entries of the authors' ``model_parameters.yml`` that are not parameters of the model: the distal link
#: length (it does not enter the dynamics, see :data:`L2`) and the motors' torque limits [N m]
NOT_PARAMETERS = ("l2", "tl1", "tl2")
#: the shipped parameter files, by the authors' model name
PARAMETER_FILES = {name: f"design_C.1_{name}__model_parameters.yml" for name in PUBLISHED}


def read_model_parameters(path) -> dict[str, float]:
    """Every entry of one of the authors' ``model_parameters.yml`` files, ``{name: value}``.

    The files are flat YAML maps of numbers, one ``name: number`` per line (as PyYAML writes a dict of
    floats). This reader accepts exactly that: blank lines and ``#`` comments are skipped, a value may
    be quoted, and ``.inf``/``.nan`` spell YAML's infinities. Anything else (nesting, lists, text
    values, a repeated name) is an error, not a guess.

    Args:
        path: the ``.yml`` file.

    Returns:
        ``{name: float}`` in the file's order.

    Raises:
        FileNotFoundError: no such file.
        ValueError: a line is not ``name: number`` (the message gives the line), or a name repeats.

    Example:
        >>> from jaxlag.models.rigs import dfki
        >>> p = dfki.read_model_parameters(dfki.DATA_DIR / dfki.PARAMETER_FILES["model_1.0"])
        >>> p["l2"], p["tl1"], p["gr"]
        (0.3, 10.0, 6.0)
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such parameter file")
    special = {".inf": np.inf, "+.inf": np.inf, "-.inf": -np.inf, ".nan": np.nan}
    out: dict[str, float] = {}
    with open(path, encoding="utf-8") as f:
        for i, raw in enumerate(f, start=1):
            line = raw.split(" #", 1)[0].rstrip()
            if not line.strip() or line.lstrip().startswith("#") or line.strip() in ("---", "..."):
                continue
            name, sep, value = line.partition(":")
            name, value = name.strip().strip("'\""), value.strip().strip("'\"")
            try:
                if line[0].isspace() or not sep or not name:
                    raise ValueError
                number = special[value.lower()] if value.lower() in special else float(value)
            except ValueError:
                raise ValueError(
                    f"{path}, line {i}: expected 'name: number' (a flat map of numbers), got {raw.rstrip()!r}"
                ) from None
            if name in out:
                raise ValueError(f"{path}, line {i}: {name!r} is given twice")
            out[name] = number
    return out


def load_parameters(source="model_2.0") -> dict[str, float]:
    """The model's parameters from one of the authors' ``model_parameters.yml`` files.

    Args:
        source: ``"model_1.0"`` or ``"model_2.0"`` (the shipped files, :data:`PARAMETER_FILES`), or the
            path of any such file (e.g. another design's
            ``data/system_identification/identified_parameters/<design>/<model>/model_parameters.yml``).

    Returns:
        ``{name: float}`` with exactly the names of :data:`DEFAULTS`, ready for
        ``dfki_double_pendulum(**p)``, ``jaxlag.simulate(params=p)`` or ``predict_inputs``. The file's
        entries in :data:`NOT_PARAMETERS` (``l2``, torque limits) are not model parameters and are left
        out; :func:`read_model_parameters` returns every entry.

    Raises:
        KeyError: ``source`` is neither a path nor a shipped model name.
        FileNotFoundError: no such file.
        ValueError: the file lacks a parameter of the model, holds an entry that is neither a parameter
            nor in :data:`NOT_PARAMETERS`, or does not parse (see :func:`read_model_parameters`).

    Example:
        >>> from jaxlag.models.rigs import dfki
        >>> dfki.load_parameters("model_1.0") == dfki.PUBLISHED["model_1.0"]
        True
    """
    if isinstance(source, str) and source in PARAMETER_FILES:
        path = DATA_DIR / PARAMETER_FILES[source]
    elif isinstance(source, os.PathLike) or (
        isinstance(source, str) and (source.endswith((".yml", ".yaml")) or os.path.isfile(source))
    ):
        path = Path(source)
    else:
        raise KeyError(
            f"unknown parameter set {source!r}; shipped: {list(PARAMETER_FILES)} (or give the path "
            "of a model_parameters.yml)"
        )
    entries = read_model_parameters(path)
    missing = [k for k in DEFAULTS if k not in entries]
    other = [k for k in entries if k not in DEFAULTS and k not in NOT_PARAMETERS]
    if missing or other:
        raise ValueError(
            f"{path}: "
            + "; ".join(
                ([f"lacks the parameter(s) {missing}"] if missing else [])
                + ([f"holds entries {other} that the model does not know"] if other else [])
            )
            + f"; the model's parameters are {list(DEFAULTS)} (ignored entries: {list(NOT_PARAMETERS)})"
        )
    return {k: entries[k] for k in DEFAULTS}
