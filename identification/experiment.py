"""Experiment: one record of measured data, validated on construction.

Contract
--------
``Experiment(t, observations, inputs=None, *, noise=None, q0=None, qd0=None, input_kind="linear")``

* ``t`` — sample times, shape ``(N,)``, finite and strictly increasing (non-uniform is fine);
* ``observations`` — ``{name: (N,) array}`` for a subset of the coordinates; a velocity is observed
  by the name ``"<coordinate>_dot"`` (e.g. ``"x_dot"``);
* ``inputs`` — ``{name: (N,) array}`` of known input samples (missing inputs of the system are zero);
* ``noise`` — optional ``{observed name: σ}`` measurement noise levels; residuals are divided by σ
  (weighted least squares), and with σ given the covariance uses it instead of the residual estimate;
* ``q0``, ``qd0`` — optional known initial state; when absent, the fit estimates it.

Every problem raises a ``ValueError`` that names the column, row or index and says what to do.
:meth:`Experiment.from_csv` reads a header row ``t, <coordinates...>, <inputs...>``;
:meth:`from_npz` / :meth:`to_npz` round-trip the same content; :func:`stack` makes a batch of
experiments of equal length for :func:`identification.fit_batch`.

Example
-------
>>> import numpy as np, identification as idf
>>> t = np.linspace(0, 1, 11)
>>> e = idf.Experiment(t=t, observations={"x": np.sin(t)}, inputs={"F1": np.zeros(11)})
>>> e.n_samples, e.observed
(11, ('x',))
"""

from __future__ import annotations

import csv
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Experiment", "stack", "atomic_write"]


def _as_1d(name: str, v, n: int | None) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"column {name!r} must be 1-D, got shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(
            f"column {name!r} has {a.shape[0]} samples but t has {n}; give every column one value per sample time"
        )
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise ValueError(
            f"column {name!r} contains NaN or inf at row {int(bad[0])} ({bad.size} bad rows); "
            "drop or interpolate those samples"
        )
    return a


@dataclass(frozen=True, eq=False)
class Experiment:
    """One experiment's measured data, validated on construction (see the module docstring).

    CSV format (:meth:`from_csv`, :meth:`to_csv`, and the command line's ``jaxlag fit DATA.csv``): a header
    row, then one row per sample, comma-separated numbers. The columns are ``t`` (time in s), the observed
    coordinates by name (``x``, ``theta``: in the system's units, m or rad, see ``system.units``), observed
    velocities as ``<coordinate>_dot`` (``x_dot``: m/s, rad/s), and the inputs by name (``F1``: N, N·m),
    in any order, e.g. ``t,x,theta,F1,F2``.

    Args:
        t: sample times, shape ``(N,)`` with ``N >= 3``, finite and strictly increasing.
        observations: ``{name: (N,) array}`` for a subset of the coordinates; a velocity is observed by the
            name ``"<coordinate>_dot"``.
        inputs: ``{name: (N,) array}`` of the measured input samples.
        noise: optional ``{observed name: σ}``; residuals are divided by σ and the covariance uses it.
        q0, qd0: optional known initial state (both or neither); absent, the fit estimates it.
        input_kind: ``"linear"`` (interpolate the input samples) or ``"zoh"`` (zero-order hold).

    Raises:
        ValueError: a column that is not 1-D, of the wrong length or with NaN/inf, ``t`` not strictly
            increasing, fewer than 3 samples, no observations, a bad noise level, an unknown
            ``input_kind``, or a non-finite ``q0``/``qd0``.

    Example:
        >>> import numpy as np, identification as idf
        >>> t = np.linspace(0, 1, 11)
        >>> e = idf.Experiment(t=t, observations={"x": np.sin(t)}, inputs={"F1": np.cos(t)})
        >>> e.n_samples, e.observed
        (11, ('x',))
    """

    t: np.ndarray
    observations: Mapping[str, np.ndarray]
    inputs: Mapping[str, np.ndarray] = field(default_factory=dict)
    noise: Mapping[str, float] | None = None
    q0: np.ndarray | None = None
    qd0: np.ndarray | None = None
    input_kind: str = "linear"

    def __post_init__(self):
        t = _as_1d("t", self.t, None)
        if t.shape[0] < 3:
            raise ValueError(f"an experiment needs at least 3 samples; t has {t.shape[0]}")
        steps = np.diff(t)
        bad = np.flatnonzero(steps <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            raise ValueError(
                f"t must be strictly increasing: row {i} has t={float(t[i])!r} <= t[{i - 1}]={float(t[i - 1])!r}; "
                "sort the rows and drop duplicate time stamps"
            )
        if not self.observations:
            raise ValueError("observations is empty; give at least one observed coordinate, e.g. {'x': x_meas}")
        obs = {str(k): _as_1d(str(k), v, t.shape[0]) for k, v in self.observations.items()}
        inp = {str(k): _as_1d(str(k), v, t.shape[0]) for k, v in (self.inputs or {}).items()}
        noise = None
        if self.noise is not None:
            noise = {}
            for k, s in self.noise.items():
                if k not in obs:
                    raise ValueError(f"noise given for {k!r}, which is not observed; observed: {list(obs)}")
                s = float(s)
                if not np.isfinite(s) or s <= 0:
                    raise ValueError(f"noise level for {k!r} must be positive and finite, got {s}")
                noise[k] = s
        if self.input_kind not in ("linear", "zoh"):
            raise ValueError(f"input_kind must be 'linear' or 'zoh', got {self.input_kind!r}")
        for nm in ("q0", "qd0"):
            v = getattr(self, nm)
            if v is not None:
                a = np.atleast_1d(np.asarray(v, dtype=float))
                if not np.all(np.isfinite(a)):
                    raise ValueError(f"{nm} contains NaN or inf")
                object.__setattr__(self, nm, a)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "observations", obs)
        object.__setattr__(self, "inputs", inp)
        object.__setattr__(self, "noise", noise)

    # ------------------------------------------------------------------ views
    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def observed(self) -> tuple[str, ...]:
        return tuple(self.observations)

    @property
    def initial_state_known(self) -> bool:
        return self.q0 is not None and self.qd0 is not None

    def check_against(self, system) -> None:
        """Raise a ``ValueError`` if names do not match the system's coordinates and inputs."""
        valid = list(system.coordinates) + [c + "_dot" for c in system.coordinates]
        for k in self.observations:
            if k not in valid:
                raise ValueError(f"observed column {k!r} is not a coordinate of {system.name}; valid names: {valid}")
        for k in self.inputs:
            if k not in system.inputs:
                raise ValueError(
                    f"input column {k!r} is not an input of {system.name}; valid inputs: {list(system.inputs)}"
                )
        for nm in ("q0", "qd0"):
            v = getattr(self, nm)
            if v is not None and v.shape != (system.n,):
                raise ValueError(
                    f"{nm} must have shape ({system.n},) for coordinates {system.coordinates}; got {v.shape}"
                )

    def arrays(self, system) -> dict[str, np.ndarray]:
        """Dense arrays in the system's order: ``t (N,)``, ``y (N, n_obs)``, ``u (N, n_inputs)``,
        ``w (n_obs,)`` (1/σ or 1), ``obs_index (n_obs,)`` into the stacked state ``(q, qd)``."""
        self.check_against(system)
        names = list(system.coordinates) + [c + "_dot" for c in system.coordinates]
        idx = np.array([names.index(k) for k in self.observations], dtype=np.int32)
        y = np.stack([self.observations[k] for k in self.observations], axis=1)
        u = np.zeros((self.n_samples, system.n_inputs))
        for j, nm in enumerate(system.inputs):
            if nm in self.inputs:
                u[:, j] = self.inputs[nm]
        w = np.array([1.0 / self.noise[k] if self.noise and k in self.noise else 1.0 for k in self.observations])
        out = {"t": self.t, "y": y, "u": u, "w": w, "obs_index": idx}
        if self.initial_state_known:
            out["x0"] = np.concatenate([self.q0, self.qd0])
        elif self.q0 is not None or self.qd0 is not None:
            raise ValueError("give both q0 and qd0, or neither (then the initial state is estimated)")
        return out

    # ------------------------------------------------------------------ I/O
    @classmethod
    def from_csv(cls, path, *, system=None, noise=None, input_kind: str = "linear") -> Experiment:
        """Read ``t, <observed coordinates>, <inputs>`` columns (header row required)."""
        with open(path, newline="") as fh:
            reader = csv.reader(fh)
            try:
                header = [h.strip() for h in next(reader)]
            except StopIteration:
                raise ValueError(f"{path}: the file is empty; expected a header row such as t,x,theta,F1") from None
            rows = []
            for lineno, row in enumerate(reader, start=2):
                if not row or all(not c.strip() for c in row):
                    continue
                if len(row) != len(header):
                    raise ValueError(
                        f"{path}: line {lineno} has {len(row)} fields but the header has "
                        f"{len(header)}; every row needs one value per column"
                    )
                try:
                    rows.append([float(c) for c in row])
                except ValueError:
                    raise ValueError(f"{path}: line {lineno} has a value that is not a number: {row}") from None
        if "t" not in header:
            raise ValueError(f"{path}: no 't' column; the header must start with t, e.g. t,x,theta,F1 (got {header})")
        if not rows:
            raise ValueError(f"{path}: no data rows under the header")
        data = np.asarray(rows, dtype=float)
        cols = {h: data[:, i] for i, h in enumerate(header)}
        t = cols.pop("t")
        if system is None:
            obs, inp = cols, {}
        else:
            valid = list(system.coordinates) + [c + "_dot" for c in system.coordinates]
            unknown = [h for h in cols if h not in valid and h not in system.inputs]
            if unknown:
                raise ValueError(
                    f"{path}: column(s) {unknown} are neither coordinates {valid} nor inputs "
                    f"{list(system.inputs)} of {system.name}"
                )
            obs = {h: v for h, v in cols.items() if h in valid}
            inp = {h: v for h, v in cols.items() if h in system.inputs}
        return cls(t=t, observations=obs, inputs=inp, noise=noise, input_kind=input_kind)

    def to_csv(self, path) -> None:
        header = ["t", *self.observations, *self.inputs]
        cols = [self.t, *self.observations.values(), *self.inputs.values()]
        body = np.stack(cols, axis=1)

        def write(fh):
            fh.write(",".join(header) + "\n")
            np.savetxt(fh, body, delimiter=",", fmt="%.17g")

        atomic_write(path, write, text=True)

    @classmethod
    def from_npz(cls, path) -> Experiment:
        with np.load(path, allow_pickle=False) as z:
            files = list(z.files)  # in the order written: column order is preserved
            if "t" not in files:
                raise ValueError(f"{path}: no 't' array; expected arrays t, obs:<name>, input:<name>")
            obs = {k[4:]: z[k] for k in files if k.startswith("obs:")}
            inp = {k[6:]: z[k] for k in files if k.startswith("input:")}
            noise = {k[6:]: float(z[k]) for k in files if k.startswith("noise:")} or None
            q0 = z["q0"] if "q0" in files else None
            qd0 = z["qd0"] if "qd0" in files else None
            kind = str(z["input_kind"]) if "input_kind" in files else "linear"
            t = z["t"]
        return cls(t=t, observations=obs, inputs=inp, noise=noise, q0=q0, qd0=qd0, input_kind=kind)

    def to_npz(self, path) -> None:
        arrays = {"t": self.t, "input_kind": np.array(self.input_kind)}
        arrays.update({f"obs:{k}": v for k, v in self.observations.items()})
        arrays.update({f"input:{k}": v for k, v in self.inputs.items()})
        if self.noise:
            arrays.update({f"noise:{k}": np.array(v) for k, v in self.noise.items()})
        if self.q0 is not None:
            arrays["q0"] = self.q0
        if self.qd0 is not None:
            arrays["qd0"] = self.qd0
        atomic_write(path, lambda fh: np.savez(fh, **arrays), text=False)


def stack(experiments: Sequence[Experiment], system) -> dict[str, np.ndarray]:
    """Stack equal-length experiments into arrays with a leading batch axis (for ``fit_batch``).

    Args:
        experiments: a non-empty sequence of :class:`Experiment` with the same observed channels, the same
            number of samples, and all with or all without a known initial state.
        system: the :class:`~jaxlag.LagrangianSystem` whose coordinate and input order the arrays follow.

    Returns:
        ``{"t": (B, N), "y": (B, N, n_obs), "u": (B, N, n_inputs), "w": (B, n_obs), "obs_index": (n_obs,)}``
        (and ``"x0": (B, 2n)`` when the initial states are known), as :meth:`Experiment.arrays` per element.

    Raises:
        ValueError: no experiments, an experiment whose shapes or observed channels differ from the first
            (named by its index), or any check of :meth:`Experiment.arrays`.

    Example:
        >>> import numpy as np, identification as idf, jaxlag
        >>> pend = jaxlag.models.damped_pendulum()
        >>> t = np.linspace(0, 1, 11)
        >>> es = [idf.Experiment(t=t, observations={"theta": a * np.cos(t)}, inputs={"tau": 0 * t}) for a in (1, 2)]
        >>> idf.stack(es, pend)["y"].shape
        (2, 11, 1)
    """
    if not experiments:
        raise ValueError("stack needs at least one experiment")
    arrs = [e.arrays(system) for e in experiments]
    first = arrs[0]
    for i, a in enumerate(arrs[1:], start=1):
        if a["y"].shape != first["y"].shape or not np.array_equal(a["obs_index"], first["obs_index"]):
            raise ValueError(
                f"experiment {i} has observations {experiments[i].observed} with "
                f"{experiments[i].n_samples} samples, but experiment 0 has {experiments[0].observed} "
                f"with {experiments[0].n_samples}; fit_batch needs equal shapes (use fit for mixed)"
            )
        if ("x0" in a) != ("x0" in first):
            raise ValueError(f"experiment {i} and experiment 0 differ in whether the initial state is known")
    out = {k: np.stack([a[k] for a in arrs]) for k in first if k != "obs_index"}
    out["obs_index"] = first["obs_index"]
    return out


def atomic_write(path, write, *, text: bool) -> None:
    """Write a file through a temporary sibling and ``os.replace``: no half-written result on failure."""
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path)) or "."
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=os.path.basename(path))
    try:
        with os.fdopen(fd, "w" if text else "wb") as fh:
            write(fh)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file ordinary permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
