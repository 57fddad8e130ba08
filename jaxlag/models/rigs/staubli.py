"""The Stäubli TX40: a six-axis industrial arm with measured motor torques (FIGAROH's example record).

Source: the FIGAROH toolbox, repository ``thanhndv212/figaroh-plus`` (commit ``c3b5172``, Apache-2.0):
``examples/staubli_TX40/data/{pos_read_data,curr_data}.csv``, ``config/T40X_config.yaml``,
``results/TX40_bp_5.csv`` and ``models/staubli_tx40_description/urdf/tx40_mdh_modified.urdf``. Cite
T. Nguyen et al., "FIGAROH: a Python toolbox for dynamic identification and geometric calibration of
robots and humans", IEEE-RAS Humanoids 2023.

The record
    One exciting trajectory, 45 000 samples at 5 kHz (9 s), **motor side**: encoder angles [rad] and
    torques [N·m at the motor: current reference × drive gain]; no time column, no velocities.

From motor to joint side (:func:`motor_to_joint`)
    The gear ratios are :data:`GEAR` ``N = (32, 32, 45, −48, 45, 32)`` and the wrist is coupled: motor 6
    turns with ``q5 + q6``. With the reduction matrix ``Nmat`` (:func:`reduction_matrix`: ``diag(N)``
    plus ``Nmat[5, 4] = N6``), ``q_motor = Nmat q``, so ``q = Nmat⁻¹ q_motor``, and by virtual work
    (``τ_motorᵀ q̇_motor = τᵀ q̇``) ``τ = Nmatᵀ τ_motor``: ``τ5 = 45 τm5 + 32 τm6``, ``τ6 = 32 τm6``.
    The encoder zero of joints 2 and 3 is not the URDF's: the record starts at ``Nmat⁻¹ q_motor =
    (0, π/2, −π/2, 0, 0, 0)`` and :data:`CALIBRATION` adds ``(0, −π/2, +π/2, 0, 0, 0)`` (as FIGAROH's
    example does), which puts the arm at the URDF's ``q = 0``: upper arm horizontal, forearm hanging.

    Checked against gravity (``tests/test_staubli.py``): at rest in that pose joint 2 holds
    τ2 = −24.3 N·m (first sample; −25.7 N·m over the first 10 ms), and the URDF's a-priori masses
    predict −23.65 N·m there, within the static friction (a-priori Coulomb level 8.3 N·m); without the
    ±π/2 shifts (upper arm straight up) they predict ≈ 0, with the shifts reversed ≈ +24 N·m.

    The wrist coupling is FIGAROH's and is kept, but this record does not decide it: fitting the base
    parameters (with FIGAROH's coupled-wrist terms) on the first 80 % of the protocol's samples, the
    motor-side prediction error on the last 20 % is 0.025/0.022 N·m on motors 5/6 with the coupling and
    0.024/0.019 without it (``Nmat[5, 4] = 0``), while the opposite sign (``−32``) is clearly worse
    (0.044/0.056); the other joints are unaffected.

Coordinates, inputs
    ``q1..q6`` [rad] the joint angles of the URDF (modified Denavit–Hartenberg frames written as URDF
    joint origins); inputs ``tau1..tau6`` [N·m] the joint torques.

Model (:func:`staubli_tx40`)
    The rigid-body tree of ``tx40_mdh_modified.urdf`` by :func:`jaxlag.bodies.from_urdf` in its
    "standard" inertial parametrisation (per link: ``m``, first moments ``mx, my, mz`` and the inertia
    about the link frame's origin, in which the torque is linear), plus the drive: per joint a rotor
    inertia ``Ia`` (``½ Ia q̇²``), viscous ``fv`` and Coulomb ``fs`` friction and a torque offset
    ``off`` (the measured torque is the model's plus ``off``), and the coupled wrist's three terms of
    FIGAROH's model: ``Iam6`` (kinetic energy ``Iam6 q̇5 q̇6``, so ``τ5 += Iam6 q̈6``,
    ``τ6 += Iam6 q̈5``), ``fvm6`` (``τ5 += fvm6 q̇6``, ``τ6 += fvm6 q̇5``) and ``fsm6`` (Coulomb
    friction of motor 6, ``fsm6 · s(q̇5 + q̇6)`` on both joints). The single-rotor physics (motor 6's
    rotor turning at ``N6 (q̇5 + q̇6)``) is the special case ``Ia6 = Iam6``. Coulomb friction is
    smoothed, ``s(v) = tanh(v / eps)`` with ``eps`` = :data:`COULOMB_EPS` (a fixed option, so the
    torque stays linear in every parameter).

Protocol (:func:`preprocess`, FIGAROH's, with one correction)
    Drop the first 0.1 s and keep up to 7.5 s; zero-phase Butterworth low-pass (order 4, 100 Hz) on the
    joint angles; velocities and accelerations by central differences; decimate by 10 twice
    (``scipy.signal.decimate``, zero-phase) the torque and the signals the regressor is built from, to
    50 Hz. FIGAROH's ``low_pass_filter_data`` passes ``ts · fc / 2 = 0.01`` to ``scipy.signal.butter``,
    which normalises by the Nyquist frequency: its "100 Hz" filter has its corner at 25 Hz. The
    decimation's own anti-alias filter (at 20 Hz) dominates either way.

Identification (``examples/staubli_tx40.py``)
    61 base parameters: FIGAROH's 60 combinations exactly (regrouped in FIGAROH's column order,
    :func:`figaroh_order`) plus joint 6's rotor inertia, which FIGAROH's set lacks. OLS on the first 80 %
    of the protocol's samples predicts the last 20 % with torque R² 0.995, 0.994, 0.987, 0.983, 0.83, 0.96
    (joints 1–6; FIGAROH's published values: 0.995, 0.993, 0.989, 0.983, 0.83, 0.95), and every FIGAROH
    base parameter agrees with ours within 2.6 combined standard deviations.

Published values
    :func:`read_figaroh_parameters` parses ``TX40_bp_5.csv`` (base-parameter expressions, OLS and WLS
    values, relative standard deviations in %); :data:`APRIORI` holds the config's a-priori drive values.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from .._data import data_dir

#: the project's shipped copy (``data/staubli_tx40/``, Apache-2.0, see its LICENSE and README.md)
DATA_DIR = data_dir("staubli_tx40")
#: sampling period [s] and rate [Hz] of the record (``ts`` of ``T40X_config.yaml``)
TS = 2e-4
FS = 1.0 / TS
#: gear ratios, motor angle / joint angle (``N`` of ``T40X_config.yaml``)
GEAR = (32.0, 32.0, 45.0, -48.0, 45.0, 32.0)
#: added to ``Nmat⁻¹ q_motor`` to get the URDF's joint angles (FIGAROH's "calibration between joint mdh
#: position and robot measure")
CALIBRATION = (0.0, -np.pi / 2, np.pi / 2, 0.0, 0.0, 0.0)
#: the identification protocol (see the module docstring and :func:`preprocess`)
PROTOCOL = {"start": 0.1, "stop": 7.5, "cutoff": 100.0, "butter_order": 4, "decimate": (10, 10)}
#: the record's column names (both CSV files)
COLUMNS = tuple(f"Joint_{i}" for i in range(1, 7))
#: the two CSV files of the original record
FILES = {"position": "pos_read_data.csv", "torque": "curr_data.csv"}
#: the shipped copy (see data/staubli_tx40/README.md)
SHIPPED = "tx40_record.npz"
#: a-priori drive values of ``T40X_config.yaml`` (joint side; the file states no units)
APRIORI = {
    "fv": (8.05, 5.53, 1.97, 1.11, 1.86, 0.65),
    "fs": (7.14, 8.26, 6.34, 2.48, 3.03, 0.282),
    "Ia": (0.362, 0.362, 0.0988, 0.0313, 0.0468, 0.0105),
    "off": (0.392, 1.37, 0.326, -0.102, -0.0288, 0.127),
    "Iam6": 9.64e-3,
    "fvm6": 0.616,
    "fsm6": 1.95,
}
#: smoothing velocity of the Coulomb friction ``fs · tanh(q̇ / eps)`` [rad/s] (the fitted record crosses
#: zero velocity at a few rad/s²·ms; 0.01 rad/s is below FIGAROH's zero-velocity band ``dq_lim_def``)
COULOMB_EPS = 0.01


def reduction_matrix(gear=GEAR) -> np.ndarray:
    """The TX40's reduction matrix ``Nmat`` with ``q_motor = Nmat q``: ``diag(gear)`` plus the wrist
    coupling ``Nmat[5, 4] = gear[5]`` (motor 6 turns with ``q5 + q6``).

    Args:
        gear: the six gear ratios (default :data:`GEAR`).

    Returns:
        ``(6, 6)`` float64 array.

    Raises:
        ValueError: ``gear`` does not hold six non-zero numbers.

    Example:
        >>> from jaxlag.models.rigs import staubli
        >>> staubli.reduction_matrix()[5]
        array([ 0.,  0.,  0.,  0., 32., 32.])
    """
    g = np.asarray(gear, dtype=float)
    if g.shape != (6,) or not np.all(np.isfinite(g)) or np.any(g == 0):
        raise ValueError(f"gear must be six non-zero gear ratios, got {gear!r}")
    N = np.diag(g)
    N[5, 4] = g[5]
    return N


def motor_to_joint(q_motor, tau_motor, *, gear=GEAR, calibration=CALIBRATION) -> tuple[np.ndarray, np.ndarray]:
    """Motor-side angles and torques to the URDF's joint angles and joint torques.

    ``q = Nmat⁻¹ q_motor + calibration`` and ``τ = Nmatᵀ τ_motor`` with ``Nmat`` =
    :func:`reduction_matrix` (see the module docstring).

    Args:
        q_motor: ``(N, 6)`` motor encoder angles [rad].
        tau_motor: ``(N, 6)`` motor torques [N·m].
        gear: the gear ratios (default :data:`GEAR`).
        calibration: added to the joint angles (default :data:`CALIBRATION`).

    Returns:
        ``(q, tau)``: two ``(N, 6)`` float64 arrays.

    Raises:
        ValueError: arrays that are not ``(N, 6)`` of one length.

    Example:
        >>> import numpy as np
        >>> from jaxlag.models.rigs import staubli
        >>> q, tau = staubli.motor_to_joint([[0, 32 * np.pi / 2, -45 * np.pi / 2, 0, 45, 64]], np.ones((1, 6)))
        >>> np.round(q, 6).tolist(), tau.tolist()
        ([[0.0, 0.0, 0.0, 0.0, 1.0, 1.0]], [[32.0, 32.0, 45.0, -48.0, 77.0, 32.0]])
    """
    qm = np.asarray(q_motor, dtype=float)
    tm = np.asarray(tau_motor, dtype=float)
    if qm.ndim != 2 or qm.shape[1] != 6 or tm.shape != qm.shape:
        raise ValueError(
            f"q_motor and tau_motor must both be (N, 6) arrays (one column per axis); got {qm.shape} and {tm.shape}"
        )
    N = reduction_matrix(gear)
    q = np.linalg.solve(N, qm.T).T + np.asarray(calibration, dtype=float)[None, :]
    return q, tm @ N


def _read_csv(path: Path) -> np.ndarray:
    """One of the record's CSV files: a header ``Joint_1,...,Joint_6``, then one row of six numbers per sample."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (a TX40 record is a folder with {sorted(FILES.values())})")
    with open(path, encoding="utf-8") as f:
        names = [h.strip().strip('"') for h in f.readline().split(",")]
    if tuple(names) != COLUMNS:
        raise ValueError(f"{path}: not a TX40 record file: the header must be {','.join(COLUMNS)}, got {names}")
    try:
        table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, dtype=float)
    except ValueError as e:
        raise ValueError(f"{path}: the rows do not parse as six numbers: {e}") from None
    if table.shape[1] != 6:
        raise ValueError(f"{path}: expected 6 columns, the rows hold {table.shape[1]}")
    return table


def read_record(source=None) -> dict[str, np.ndarray]:
    """The motor-side record: ``{"index", "q_motor", "tau_motor"}``.

    Args:
        source: ``None`` for the shipped copy (:data:`DATA_DIR` / :data:`SHIPPED`); a folder holding the
            original ``pos_read_data.csv`` and ``curr_data.csv`` (FIGAROH's
            ``examples/staubli_TX40/data/``); or an ``.npz`` with arrays ``q_motor``, ``tau_motor``
            ``(N, 6)`` and optionally ``index`` (the sample numbers in the original record).

    Returns:
        ``index (N,)`` int (sample ``k`` is at time ``k · TS``), ``q_motor`` and ``tau_motor`` ``(N, 6)``
        float64.

    Raises:
        FileNotFoundError: no such file or folder, or a folder without the two CSV files.
        ValueError: the files are not a TX40 record (headers, column counts, unequal lengths).

    Example:
        >>> from jaxlag.models.rigs import staubli
        >>> r = staubli.read_record()
        >>> r["q_motor"].shape, int(r["index"][0])
        ((38001, 6), 0)
    """
    if source is None:
        source = DATA_DIR / SHIPPED
    path = Path(source)
    if path.is_dir():
        qm, tm = _read_csv(path / FILES["position"]), _read_csv(path / FILES["torque"])
        if qm.shape != tm.shape:
            raise ValueError(f"{path}: {FILES['position']} has {len(qm)} rows but {FILES['torque']} has {len(tm)}")
        return {"index": np.arange(len(qm)), "q_motor": qm, "tau_motor": tm}
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such TX40 record (a folder with {sorted(FILES.values())}, or an .npz)")
    if path.suffix != ".npz":
        raise ValueError(f"{path}: give the folder holding {sorted(FILES.values())}, or an .npz copy")
    with np.load(path) as z:
        missing = [k for k in ("q_motor", "tau_motor") if k not in z.files]
        if missing:
            raise ValueError(f"{path}: not a TX40 record: no array(s) {missing} (found {z.files})")
        qm, tm = _decimal(z["q_motor"]), _decimal(z["tau_motor"])
        index = np.asarray(z["index"], dtype=np.int64) if "index" in z.files else np.arange(len(qm))
    if qm.ndim != 2 or qm.shape[1] != 6 or tm.shape != qm.shape or index.shape != (len(qm),):
        raise ValueError(f"{path}: q_motor, tau_motor must be (N, 6) and index (N,); got {qm.shape}, {tm.shape}")
    return {"index": index, "q_motor": qm, "tau_motor": tm}


def _decimal(a: np.ndarray) -> np.ndarray:
    """A float32 copy of the CSV's decimals read back as the shortest decimal each stands for (which is the
    CSV's number: it has at most 5 significant digits), as float64."""
    return a.astype(str).astype(np.float64) if a.dtype == np.float32 else np.asarray(a, dtype=np.float64)


def _is_source(source) -> bool:
    return source is None or isinstance(source, (str, os.PathLike))


def load(path=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, q, tau)`` of a TX40 record on the **joint side** (see :func:`motor_to_joint`).

    Args:
        path: ``None`` for the shipped copy (the first 7.6 s at 5 kHz, which hold the protocol's window
            0.1–7.5 s; see data/staubli_tx40/README.md), or any TX40 record: the folder holding the original
            ``pos_read_data.csv`` and ``curr_data.csv`` (all 45 000 samples), or an ``.npz`` copy
            (:func:`read_record`).

    Returns:
        ``t (N,)`` [s] (``index · TS``: the original record's clock, 0 at its first row), ``q (N, 6)``
        [rad] the URDF's joint angles, ``tau (N, 6)`` [N·m] the joint torques.

    Raises:
        FileNotFoundError: no such file or folder.
        ValueError: not a TX40 record (see :func:`read_record`).
        TypeError: ``path`` is neither ``None``, a string nor a path.

    Example:
        >>> from jaxlag.models.rigs import staubli
        >>> t, q, tau = staubli.load()
        >>> float(t[0]), q.shape, round(float(tau[0, 1]), 1)
        (0.0, (38001, 6), -24.3)
    """
    if not _is_source(path):
        raise TypeError(f"path must be None, a str or an os.PathLike, got {type(path).__name__}")
    r = read_record(path)
    q, tau = motor_to_joint(r["q_motor"], r["tau_motor"])
    return r["index"] * TS, q, tau


# ---------------------------------------------------------------------------------------------- FIGAROH
_TERM = re.compile(r"\s*([+-])?\s*(?:(\d+(?:\.\d*)?(?:[eE][+-]?\d+)?)\s*\*\s*)?([A-Za-z]+)(\d+)\s*")


def parse_expression(text: str) -> dict[str, float]:
    """A FIGAROH base-parameter expression as ``{standard parameter: coefficient}``.

    FIGAROH writes ``Izz1 + 1.0*Ia1 - 0.050625*m3 + ...``: terms ``[±][coefficient*]<name><joint>`` with
    names ``Ixx, Ixy, Ixz, Iyy, Iyz, Izz`` (inertia about the link frame's origin), ``mx, my, mz`` (first
    moments), ``m``, ``Ia`` (rotor inertia), ``fv``, ``fs`` (viscous, Coulomb friction), ``off``
    (offset) and the wrist's ``Iam``, ``fvm``, ``fsm`` (joint 6).

    Args:
        text: the expression.

    Returns:
        ``{"Izz1": 1.0, "Ia1": 1.0, "m3": -0.050625, ...}`` in the order written.

    Raises:
        ValueError: text that is not such a sum, or a parameter named twice.

    Example:
        >>> from jaxlag.models.rigs.staubli import parse_expression
        >>> parse_expression("Ixz2 - 0.225*mz3 - 0.007875*m3")
        {'Ixz2': 1.0, 'mz3': -0.225, 'm3': -0.007875}
    """
    out: dict[str, float] = {}
    pos = 0
    text = text.strip()
    while pos < len(text):
        m = _TERM.match(text, pos)
        if m is None or m.end() == pos or (pos > 0 and m.group(1) is None):
            raise ValueError(f"not a FIGAROH base-parameter expression at {text[pos:]!r} (in {text!r})")
        sign = -1.0 if m.group(1) == "-" else 1.0
        coef = float(m.group(2)) if m.group(2) else 1.0
        name = m.group(3) + m.group(4)
        if name in out:
            raise ValueError(f"{name} appears twice in {text!r}")
        out[name] = sign * coef
        pos = m.end()
    if not out:
        raise ValueError(f"empty FIGAROH base-parameter expression {text!r}")
    return out


def read_figaroh_parameters(path=None) -> list[dict]:
    """FIGAROH's identified base parameters, one dict per row of ``TX40_bp_5.csv`` (or ``TX40_ep_5.csv``).

    Each row of the file is ``expression,OLS value,OLS relative std [%],WLS value,WLS relative std [%]``.

    Args:
        path: ``None`` for the shipped ``TX40_bp_5.csv``, or the path of such a file.

    Returns:
        ``[{"expression": str, "terms": {name: coefficient} (see parse_expression), "ols": float,
        "ols_rsd": float, "wls": float, "wls_rsd": float}, ...]`` in the file's order.

    Raises:
        FileNotFoundError: no such file.
        ValueError: a row without five fields, a value that is not a number, or an expression that does
            not parse (the message gives the line).

    Example:
        >>> from jaxlag.models.rigs import staubli
        >>> rows = staubli.read_figaroh_parameters()
        >>> len(rows), rows[1]["expression"], rows[1]["ols"], rows[1]["ols_rsd"]
        (60, 'fv1', 8.107054, 0.51)
    """
    path = Path(DATA_DIR / "TX40_bp_5.csv" if path is None else path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such FIGAROH parameter file")
    rows = []
    with open(path, encoding="utf-8") as f:
        for i, line in enumerate(f, start=1):
            if not line.strip():
                continue
            fields = line.rstrip("\n").split(",")
            if len(fields) != 5:
                raise ValueError(f"{path}, line {i}: expected 5 comma-separated fields, got {len(fields)}")
            try:
                values = [float(x) for x in fields[1:]]
                terms = parse_expression(fields[0])
            except ValueError as e:
                raise ValueError(f"{path}, line {i}: {e}") from None
            rows.append(dict(zip(("ols", "ols_rsd", "wls", "wls_rsd"), values, strict=True)))
            rows[-1] = {"expression": fields[0].strip(), "terms": terms, **rows[-1]}
    return rows


# ---------------------------------------------------------------------------------------------- protocol
def preprocess(
    t,
    q,
    tau,
    *,
    start: float = PROTOCOL["start"],
    stop: float = PROTOCOL["stop"],
    cutoff: float = PROTOCOL["cutoff"],
    butter_order: int = PROTOCOL["butter_order"],
    decimate=PROTOCOL["decimate"],
):
    """FIGAROH's protocol: joint angles and torques at 5 kHz to ``(q, q̇, q̈, τ)`` at 50 Hz.

    1. the zero-phase Butterworth low-pass (``scipy.signal.butter(butter_order, cutoff, fs=1/Δt)``,
       ``filtfilt``) on the joint angles of the whole record given (so the cut below sees no filter edge);
    2. ``q̇``, ``q̈`` by central differences (``numpy.gradient``) of the filtered angles;
    3. decimation of ``q, q̇, q̈`` and of the measured torque by each factor of ``decimate`` in turn
       (``scipy.signal.decimate(..., zero_phase=True)``: its order-8 Chebyshev anti-alias filter sits at
       0.8 × the new Nyquist frequency, 20 Hz after 10 × 10). FIGAROH decimates the regressor's columns
       instead; the regressor is nonlinear in ``q``, but the angles are band-limited far below the first
       new Nyquist frequency (250 Hz), so the two differ only by the filtered part of products of signals;
    4. the samples with ``start <= t <= stop``.

    Args:
        t: ``(N,)`` uniform sample times [s] (:func:`load`).
        q: ``(N, 6)`` joint angles [rad].
        tau: ``(N, 6)`` joint torques [N·m].
        start, stop: the kept window [s] (FIGAROH: 0.1 and 7.5).
        cutoff: the Butterworth corner frequency [Hz] (100).
        butter_order: its order (4; ``filtfilt`` doubles it).
        decimate: the decimation factors, applied in turn ((10, 10)).

    Returns:
        ``{"t", "q", "qd", "qdd", "tau"}``: ``(M,)`` and ``(M, 6)`` float64 arrays at the decimated rate
        (``tau`` the decimated measured torque), ready for
        ``identification.equation_error.EquationErrorData(t, q, qd, qdd, tau)``.

    Raises:
        ValueError: non-uniform or too short ``t``, arrays of other shapes, a cutoff at or above the Nyquist
            frequency, or a window that holds no sample.

    Example:
        >>> from jaxlag.models.rigs import staubli
        >>> d = staubli.preprocess(*staubli.load())
        >>> d["q"].shape, round(float(d["t"][1] - d["t"][0]), 6)
        ((371, 6), 0.02)
    """
    from scipy import signal

    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    tau = np.asarray(tau, dtype=float)
    if t.ndim != 1 or q.shape != (t.shape[0], 6) or tau.shape != q.shape:
        raise ValueError(f"need t (N,), q (N, 6), tau (N, 6); got {t.shape}, {q.shape}, {tau.shape}")
    factors = tuple(int(k) for k in decimate)
    total = int(np.prod(factors)) if factors else 1
    if t.shape[0] < 30 * total:
        raise ValueError(f"{t.shape[0]} samples are too few for decimation by {factors}")
    dt = np.diff(t)
    ts = float(np.median(dt))
    if np.max(np.abs(dt - ts)) > 1e-6 * ts:
        raise ValueError("t must be uniformly sampled (the protocol filters and decimates); it is not")
    if not 0 < cutoff < 0.5 / ts:
        raise ValueError(f"cutoff={cutoff!r} Hz must lie between 0 and the Nyquist frequency {0.5 / ts:g} Hz")
    b, a = signal.butter(int(butter_order), cutoff, fs=1.0 / ts)
    qf = signal.filtfilt(b, a, q, axis=0)
    qd = np.gradient(qf, ts, axis=0)
    qdd = np.gradient(qd, ts, axis=0)
    arrays = [qf, qd, qdd, tau]
    tt = t
    for k in factors:
        arrays = [signal.decimate(x, k, axis=0, zero_phase=True) for x in arrays]
        tt = tt[::k]
    keep = (tt >= start - 1e-9 * ts) & (tt <= stop + 1e-9 * ts)
    if not np.any(keep):
        raise ValueError(f"no sample between start={start} s and stop={stop} s (the record spans {t[0]}..{t[-1]} s)")
    qf, qd, qdd, tau_d = (x[keep] for x in arrays)
    return {"t": tt[keep], "q": qf, "qd": qd, "qdd": qdd, "tau": tau_d}


# ---------------------------------------------------------------------------------------------- model
#: the URDF's joint names, in coordinate order; link ``j`` is ``link_j``
JOINTS = tuple(f"joint_{i}" for i in range(1, 7))
#: the coupled wrist's parameters (FIGAROH's names), a-priori values of ``T40X_config.yaml``
WRIST = {"wrist.Iam6": APRIORI["Iam6"], "wrist.fvm6": APRIORI["fvm6"], "wrist.fsm6": APRIORI["fsm6"]}
#: FIGAROH's field names -> this model's (``Ixx3`` -> ``link_3.Ixx``, ``fv2`` -> ``joint_2.damping``, ...)
FIGAROH_FIELDS = {
    **{f: f for f in ("Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz", "mx", "my", "mz", "m")},
    "Ia": "rotor_inertia",
    "fv": "damping",
    "fs": "coulomb",
    "off": "offset",
}
#: FIGAROH's order of the standard parameters (per joint; then the wrist), as its regressor's columns
FIGAROH_ORDER = ("Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz", "mx", "my", "mz", "m", "Ia", "fv", "fs", "off")


def figaroh_name(name: str) -> str:
    """This model's parameter name for one of FIGAROH's (``Ixx3`` -> ``link_3.Ixx``, ``fs1`` ->
    ``joint_1.coulomb``, ``Iam6`` -> ``wrist.Iam6``).

    Args:
        name: FIGAROH's name: a field of :data:`FIGAROH_FIELDS` and a joint number 1..6, or ``Iam6``,
            ``fvm6``, ``fsm6``.

    Returns:
        The parameter name of :func:`staubli_tx40`'s system.

    Raises:
        KeyError: not one of FIGAROH's TX40 parameter names.

    Example:
        >>> from jaxlag.models.rigs.staubli import figaroh_name
        >>> figaroh_name("mx2"), figaroh_name("Ia3"), figaroh_name("fvm6")
        ('link_2.mx', 'joint_3.rotor_inertia', 'wrist.fvm6')
    """
    if name in ("Iam6", "fvm6", "fsm6"):
        return f"wrist.{name}"
    m = re.fullmatch(r"([A-Za-z]+)([1-6])", name)
    if m is None or m.group(1) not in FIGAROH_FIELDS:
        raise KeyError(f"{name!r} is not one of FIGAROH's TX40 parameters (fields {list(FIGAROH_FIELDS)}, joints 1..6)")
    field, j = FIGAROH_FIELDS[m.group(1)], m.group(2)
    return f"link_{j}.{field}" if field in FIGAROH_ORDER[:10] else f"joint_{j}.{field}"


def figaroh_order() -> tuple[str, ...]:
    """This model's parameter names in FIGAROH's regressor order (per joint ``Ixx..m, Ia, fv, fs, off``,
    then ``Iam6, fvm6, fsm6``): passed as ``order=`` to :func:`identification.base_parameters`, it regroups
    the parameters as FIGAROH does (the earlier column kept).

    Returns:
        The 87 names (``tool0``'s, which only regroup into link 6's, are not among them).

    Raises:
        Nothing.

    Example:
        >>> from jaxlag.models.rigs.staubli import figaroh_order
        >>> figaroh_order()[:3], figaroh_order()[-1]
        (('link_1.Ixx', 'link_1.Ixy', 'link_1.Ixz'), 'wrist.fsm6')
    """
    names = [figaroh_name(f"{f}{j}") for j in range(1, 7) for f in FIGAROH_ORDER]
    return (*names, *(figaroh_name(k) for k in ("Iam6", "fvm6", "fsm6")))


def _wrist_kinetic(tree_kinetic, q, qd, p):
    return tree_kinetic(q, qd, p) + p["wrist.Iam6"] * qd[4] * qd[5]


def _wrist_dissipation(tree_dissipation, q, qd, p):
    return tree_dissipation(q, qd, p) + p["wrist.fvm6"] * qd[4] * qd[5]


def _wrist_forces(tree_forces, eps, t, q, qd, p, u):
    import jax.numpy as jnp

    s = p["wrist.fsm6"] * jnp.tanh((qd[4] + qd[5]) / eps)
    return tree_forces(t, q, qd, p, u) - jnp.zeros(6, dtype=jnp.result_type(qd, float)).at[4:].set(s)


def staubli_tx40(coulomb_smoothing: float = COULOMB_EPS, **params):
    """The Stäubli TX40 from its URDF (standard inertial parameters) with FIGAROH's drive model.

    The rigid-body tree of ``tx40_mdh_modified.urdf`` (:func:`jaxlag.bodies.from_urdf`,
    ``parametrization="standard"``), plus per joint ``joint_j.rotor_inertia`` (``½ Ia q̇²``),
    ``joint_j.damping`` (viscous), ``joint_j.coulomb`` (``fs · tanh(q̇ / ε)``) and ``joint_j.offset``
    (measured torque = model + offset), and the coupled wrist's ``wrist.Iam6``, ``wrist.fvm6``,
    ``wrist.fsm6`` (see the module docstring). Every parameter enters the torque linearly.

    Args:
        coulomb_smoothing: ``ε`` [rad/s] of the smoothed sign (a constant, default :data:`COULOMB_EPS`).
        **params: parameter defaults to override by name (``link_2.mx=2.2``: pass a dict with ``**``);
            defaults: the URDF's inertias (as standard parameters) and the config's a-priori drive values
            (:data:`APRIORI`).

    Returns:
        The :class:`~jaxlag.LagrangianSystem`: coordinates ``joint_1..joint_6``, inputs
        ``tau_joint_1..tau_joint_6``, 97 parameters (70 inertial: six links and the massless ``tool0``
        frame fixed to link 6, which only regroups into link 6; 24 joint extras; 3 wrist).

    Raises:
        TypeError: an override names no parameter (the message lists the valid names).

    Example:
        >>> from jaxlag.models.rigs.staubli import staubli_tx40
        >>> s = staubli_tx40()
        >>> s.n, len(s.parameter_names), s.defaults["joint_2.damping"], s.defaults["link_3.m"]
        (6, 97, 5.53, 4.07)
    """
    from ...bodies import from_urdf
    from ...system import LagrangianSystem
    from .._common import parameters

    eps = float(coulomb_smoothing)
    if not eps > 0:
        raise ValueError(f"coulomb_smoothing must be > 0 [rad/s], got {coulomb_smoothing!r}")
    extras = {
        opt: {j: APRIORI[key][i] for i, j in enumerate(JOINTS)}
        for opt, key in (("damping", "fv"), ("coulomb", "fs"), ("rotor_inertia", "Ia"), ("offset", "off"))
    }
    tree = from_urdf(
        DATA_DIR / "tx40_mdh_modified.urdf",
        parametrization="standard",
        coulomb_smoothing=eps,
        stiffness=False,
        name="staubli_tx40",
        **extras,
    )
    values = parameters("staubli_tx40()", {**tree.defaults, **WRIST}, params, options=("coulomb_smoothing",))
    units = {**tree.units, "wrist.Iam6": "kg m^2", "wrist.fvm6": "N m s", "wrist.fsm6": "N m"}
    from functools import partial

    return LagrangianSystem(
        kinetic=partial(_wrist_kinetic, tree.kinetic),
        potential=tree.potential,
        dissipation=partial(_wrist_dissipation, tree.dissipation),
        generalized_forces=partial(_wrist_forces, tree.generalized_forces, eps),
        coordinates=tree.coordinates,
        inputs=tree.inputs,
        parameters=values,
        units=units,
        name="staubli_tx40",
        metadata={
            **{k: v for k, v in tree.metadata.items() if k != "bodies"},
            "coulomb_smoothing": eps,
            "apriori": APRIORI,
        },
    )
