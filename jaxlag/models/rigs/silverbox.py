"""The Silverbox benchmark: an analogue electronic circuit that behaves as a forced Duffing oscillator.

Source: nonlinearbenchmark.org, record ``SNLS80mV``; cite T. Wigren and J. Schoukens, "Three
free data sets for development and benchmarking in nonlinear system identification", ECC 2013.

Coordinate ``y`` [V]: the output voltage (the "displacement"). Input ``u`` [V]: the input voltage.
Only ratios are identifiable, so the mass is fixed at 1 and the model reads

    ÿ + a ẏ + b y + c y³ = gain · u + offset

Parameters (defaults: the reference output-error fit quoted in the data README)
    ``a`` = 41 s⁻¹ damping, ``b`` = 1.85e5 s⁻² linear stiffness, ``c`` = 7.5e5 V⁻² s⁻² cubic
    stiffness, ``gain`` = 1.95e5 s⁻² input gain, ``offset`` = 0 V s⁻² constant force.

Lagrangian form: T = ½ ẏ², V = ½ b y² + ¼ c y⁴, D = ½ a ẏ², Q = gain·u + offset.

Sampling: fs = 10⁷/2¹⁴ ≈ 610.35 Hz; the natural frequency √b/2π ≈ 68 Hz is a ninth of fs, so a
fixed-step RK4 needs a few substeps per sample for a sub-mV free run (see ``examples/silverbox.py``).
"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ...signals import multisine
from ...system import LagrangianSystem
from .._common import parameters
from .._data import data_dir

#: the project's shipped copy (``data/silverbox/SNLS80mV.npz``; see data/README.md for terms)
DATA_DIR = data_dir("silverbox")
FS = 1e7 / 2**14
#: 0-based official split of SNLS80mV (see data/README.md)
SPLIT = {
    "train": (40650, 40650 + int(0.75 * (127400 - 40650))),
    "test": (40650 + int(0.75 * (127400 - 40650)), 127400),
    "arrow": (100, 40575),
}
DEFAULTS = {"a": 41.0, "b": 1.85e5, "c": 7.5e5, "gain": 1.95e5, "offset": 0.0}
UNITS = {"a": "1/s", "b": "1/s^2", "c": "1/(V^2 s^2)", "gain": "1/s^2", "offset": "V/s^2", "y": "V", "u": "V"}


def silverbox(**params) -> LagrangianSystem:
    """Unit-mass Duffing oscillator with input gain and offset (see the module docstring).

    Args:
        **params: parameter defaults to override, by name: ``a, b, c, gain, offset`` (:data:`DEFAULTS`
            otherwise).

    Returns:
        The :class:`~jaxlag.LagrangianSystem` (coordinate ``y``, input ``u``; ``metadata`` holds the
        sampling rate ``fs`` and the official ``split``).

    Raises:
        TypeError: a keyword names no parameter (the mass is fixed at 1, so ``m`` is one); the message
            lists the valid names.

    Example:
        >>> import jaxlag
        >>> s = jaxlag.models.silverbox(offset=0.5)
        >>> s.inputs, s.defaults["offset"]
        (('u',), 0.5)
    """
    return LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * qd[0] ** 2,
        potential=lambda q, p: 0.5 * p["b"] * q[0] ** 2 + 0.25 * p["c"] * q[0] ** 4,
        dissipation=lambda q, qd, p: 0.5 * p["a"] * qd[0] ** 2,
        generalized_forces=lambda t, q, qd, p, u: jnp.reshape(p["gain"] * u[0] + p["offset"], (1,)),
        coordinates=("y",),
        inputs=("u",),
        parameters=parameters(
            "silverbox()", DEFAULTS, params, notes={"m": "only ratios are identifiable, so the mass is fixed at 1"}
        ),
        units=UNITS,
        name="silverbox",
        metadata={
            "q0": (0.0,),
            "qd0": (0.0,),
            "fs": FS,
            "split": SPLIT,
            "excitation": lambda ts: multisine(ts, 0.05, freqs=(20.0, 45.0, 61.0, 70.0, 95.0, 130.0))[:, None],
            "positive": ("a", "b", "gain"),
        },
    )


def _read_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``V1``, ``V2`` of a record in nonlinearbenchmark.org's CSV format: a header line of quoted column
    names (``"V1","V2",``: a trailing comma, so an empty last column), then one row per sample. Columns
    other than V1, V2 (the overload flags some records carry on their first row) are not read."""
    with open(path, encoding="utf-8") as f:
        names = [h.strip().strip('"').strip("'") for h in f.readline().split(",")]
    missing = [k for k in ("V1", "V2") if k not in names]
    if missing:
        raise ValueError(
            f"{path}: not a Silverbox record: the header lacks {missing} (found {names}); "
            "expected V1 (input voltage) and V2 (output voltage)"
        )
    try:
        d = np.loadtxt(
            path, delimiter=",", skiprows=1, usecols=(names.index("V1"), names.index("V2")), ndmin=2, dtype=float
        )
    except ValueError as e:
        raise ValueError(f"{path}: the V1, V2 columns do not parse as numbers: {e}") from None
    return d[:, 0], d[:, 1]


def _shortest_decimal(a: np.ndarray) -> np.ndarray:
    """A float32 copy of a decimal record read back as float64: each value is the shortest decimal that
    rounds to it in float32 (NumPy's float32 repr), which is the decimal the copy was made from. On the
    shipped copy this equals rounding to the CSV's 5 significant digits, bit for bit."""
    return a.astype(str).astype(np.float64) if a.dtype == np.float32 else np.asarray(a, dtype=np.float64)


def load(source=None, *, fs: float = FS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, u, y)`` of a Silverbox record (``u`` = V1, the input voltage; ``y`` = V2, the output; in V).

    Args:
        source: ``None`` for the shipped copy of SNLS80mV (131 072 samples; it stores V1, V2 as float32,
            rounded back to the CSV's 5 significant digits, so the values equal the original CSV exactly);
            the path of any Silverbox record: a ``.csv`` in nonlinearbenchmark.org's format (e.g.
            ``SNLS80mV.csv``, ``Schroeder80mV.csv``) or an ``.npz`` with ``V1``, ``V2`` arrays (float32
            arrays are read back as the shortest decimal they stand for); or a folder holding
            ``SNLS80mV.csv``.
        fs: the sampling rate [Hz] of the record, for ``t`` (every Silverbox record: 10⁷/2¹⁴).

    Returns:
        ``t = arange(N) / fs``, ``u``, ``y``: three ``(N,)`` float64 arrays.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is not a Silverbox record (no V1/V2 columns or arrays, unequal lengths,
            values that do not parse), or ``fs`` is not positive.

    Example:
        >>> from jaxlag.models.rigs import silverbox
        >>> t, u, y = silverbox.load()
        >>> t.shape, float(u[0]), float(y[0])
        ((131072,), 0.0057756, 0.0093978)
    """
    if not fs > 0:
        raise ValueError(f"fs must be a positive sampling rate in Hz, got {fs!r}")
    if source is None:
        with np.load(DATA_DIR / "SNLS80mV.npz") as z:
            v1, v2 = z["V1"], z["V2"]
        # float32 holds 7 significant digits; the CSV has 5: round-trip through text restores them exactly
        u = np.array([float(f"{x:.5g}") for x in v1.tolist()])
        y = np.array([float(f"{x:.5g}") for x in v2.tolist()])
    else:
        path = Path(source)
        if path.is_dir():
            path = path / "SNLS80mV.csv"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such Silverbox record")
        if path.suffix == ".npz":
            with np.load(path) as z:
                missing = [k for k in ("V1", "V2") if k not in z.files]
                if missing:
                    raise ValueError(f"{path}: not a Silverbox record: no array(s) {missing} (found {z.files})")
                u, y = _shortest_decimal(z["V1"].ravel()), _shortest_decimal(z["V2"].ravel())
        else:
            u, y = _read_csv(path)
        if u.shape != y.shape:
            raise ValueError(f"{path}: V1 has {u.shape[0]} samples but V2 has {y.shape[0]}")
    t = np.arange(u.shape[0]) / fs
    return t, u, y
