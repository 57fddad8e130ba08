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

from ..signals import multisine
from ..system import LagrangianSystem
from ._data import data_dir

#: the project's shipped copy (``data/silverbox/SNLS80mV.npz``; see data/README.md for terms)
DATA_DIR = data_dir("silverbox")
FS = 1e7 / 2**14
#: 0-based official split of SNLS80mV (see data/README.md)
SPLIT = {"train": (40650, 40650 + int(0.75 * (127400 - 40650))), "test": (40650 + int(0.75 * (127400 - 40650)), 127400),
         "arrow": (100, 40575)}
DEFAULTS = {"a": 41.0, "b": 1.85e5, "c": 7.5e5, "gain": 1.95e5, "offset": 0.0}
UNITS = {"a": "1/s", "b": "1/s^2", "c": "1/(V^2 s^2)", "gain": "1/s^2", "offset": "V/s^2", "y": "V", "u": "V"}


def silverbox(**defaults) -> LagrangianSystem:
    """Unit-mass Duffing oscillator with input gain and offset (see the module docstring)."""
    return LagrangianSystem(
        kinetic=lambda q, qd, p: 0.5 * qd[0] ** 2,
        potential=lambda q, p: 0.5 * p["b"] * q[0] ** 2 + 0.25 * p["c"] * q[0] ** 4,
        dissipation=lambda q, qd, p: 0.5 * p["a"] * qd[0] ** 2,
        generalized_forces=lambda t, q, qd, p, u: jnp.reshape(p["gain"] * u[0] + p["offset"], (1,)),
        coordinates=("y",),
        inputs=("u",),
        parameters={**DEFAULTS, **defaults},
        units=UNITS,
        name="silverbox",
        metadata={"q0": (0.0,), "qd0": (0.0,), "fs": FS, "split": SPLIT,
                  "excitation": lambda ts: multisine(ts, 0.05, freqs=(20.0, 45.0, 61.0, 70.0, 95.0, 130.0))[:, None],
                  "positive": ("a", "b", "gain")},
    )


def load(root=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, u, y)`` of the whole SNLS80mV record (131 072 samples; ``u`` = V1, ``y`` = V2, in V).

    The shipped copy stores V1, V2 as float32 and is rounded back to the CSV's 5 significant digits,
    so the values equal the original CSV exactly. ``root=`` names a folder with ``SNLS80mV.csv``.
    """
    if root is None:
        with np.load(DATA_DIR / "SNLS80mV.npz") as z:
            v1, v2 = z["V1"], z["V2"]
        # float32 holds 7 significant digits; the CSV has 5: round-trip through text restores them exactly
        u = np.array([float(f"{x:.5g}") for x in v1.tolist()])
        y = np.array([float(f"{x:.5g}") for x in v2.tolist()])
    else:
        d = np.genfromtxt(Path(root) / "SNLS80mV.csv", delimiter=",", skip_header=1, usecols=(0, 1))
        u, y = d[:, 0], d[:, 1]
    t = np.arange(u.shape[0]) / FS
    return t, u, y
