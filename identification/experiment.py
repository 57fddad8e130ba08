"""Experiment: one record of measured data, validated on construction.

Contract
--------
``Experiment(t, observations, inputs=None, *, noise=None, q0=None, qd0=None, input_kind="linear",
zero_inputs=False)``

* ``t`` — sample times, shape ``(N,)``, finite and strictly increasing (non-uniform is fine);
* ``observations`` — ``{name: (N,) array}`` for a subset of the coordinates; a velocity is observed
  by the name ``"<coordinate>_dot"`` (e.g. ``"x_dot"``);
* ``inputs`` — ``{name: (N,) array}`` of known input samples. Every input of the system must be
  given: an input of the system that is missing is an error (raised by :meth:`Experiment.check_against`,
  i.e. by ``fit`` before anything is compiled, and by :meth:`Experiment.from_csv` with ``system=``),
  unless ``zero_inputs`` says that it was zero;
* ``zero_inputs`` — the inputs that were zero and are not given as columns: ``False`` (default: none,
  every input of the system needs a column), ``True`` or ``"all"`` (every input not in ``inputs`` is
  zero), or a sequence of input names such as ``("F2",)`` (a single name as a string also works). A
  name both in ``inputs`` and in ``zero_inputs`` is an error; a name the system does not have is
  reported by :meth:`Experiment.check_against`;
* ``noise`` — optional ``{observed name: σ}`` measurement noise levels; residuals are divided by σ
  (weighted least squares), and with σ given the covariance uses it instead of the residual estimate;
* ``q0``, ``qd0`` — optional known initial state; when absent, the fit estimates it.

Every problem raises a ``ValueError`` that names the column, row or index and says what to do (``row i``
is the 0-based sample index of the arrays given; the messages of :meth:`Experiment.from_csv` give the
file's line numbers instead, the header being line 1).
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


def _row(i: int) -> str:
    return f"row {i}"


def _as_1d(name: str, v, n: int | None, where=_row) -> np.ndarray:
    """``v`` as a finite 1-D float array of ``n`` samples; ``where(i)`` names sample ``i`` in messages."""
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
            f"column {name!r} contains NaN or inf at {where(int(bad[0]))} ({bad.size} bad rows); "
            "drop or interpolate those samples"
        )
    return a


def _check_increasing(t: np.ndarray, where=_row) -> None:
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise ValueError(
            f"t must be strictly increasing: {where(i)} has t={float(t[i])!r} <= t={float(t[i - 1])!r} at "
            f"{where(i - 1)}; sort the rows and drop duplicate time stamps"
        )


def _zero_inputs(value, given) -> bool | tuple[str, ...]:
    """Normalise ``zero_inputs``: ``False``, ``True`` (every missing input) or a tuple of names."""
    if value is None or value is False or (isinstance(value, np.bool_) and not value):
        return False
    if value is True or isinstance(value, np.bool_) or (isinstance(value, str) and value == "all"):
        return True
    names = (value,) if isinstance(value, str) else value
    try:
        names = tuple(names)
    except TypeError:
        raise TypeError(f"zero_inputs must be False, True, 'all' or a sequence of input names, got {value!r}") from None
    bad = [k for k in names if not isinstance(k, str)]
    if bad:
        raise TypeError(f"zero_inputs must name inputs by strings, got {bad!r} in {value!r}")
    names = tuple(dict.fromkeys(names))
    both = [k for k in names if k in given]
    if both:
        raise ValueError(
            f"input(s) {both} are both given in inputs= and declared zero in zero_inputs=; "
            "drop them from one of the two"
        )
    return names or False


def _missing_inputs_message(missing, system) -> str:
    return (
        f"no data for input(s) {list(missing)} of {system.name} (its inputs: {list(system.inputs)}); an input "
        f"without data is not assumed to be zero: give its samples (inputs={{{missing[0]!r}: ...}}, or a column "
        f"{missing[0]!r} in the CSV file), or, if it was zero, say so with zero_inputs={tuple(missing)!r} "
        "(zero_inputs=True for every missing input; --zero-inputs on the command line)"
    )


@dataclass(frozen=True, eq=False)
class Experiment:
    """One experiment's measured data, validated on construction.

    CSV format (:meth:`from_csv`, :meth:`to_csv`, and the command line's ``jaxlag fit DATA.csv``): a header
    row, then one row per sample, comma-separated numbers. The columns are ``t`` (time in s), the observed
    coordinates by name (``x``, ``theta``: in the system's units, m or rad, see ``system.units``), observed
    velocities as ``<coordinate>_dot`` (``x_dot``: m/s, rad/s), and the inputs by name (``F1``: N, N·m),
    in any order, e.g. ``t,x,theta,F1,F2``. Every input of the system needs a column unless
    ``zero_inputs`` names it. Messages about a file give its line numbers (the header is line 1).

    Args:
        t: sample times, shape ``(N,)`` with ``N >= 3``, finite and strictly increasing (non-uniform
            sampling is fine).
        observations: ``{name: (N,) array}`` for a subset of the coordinates; a velocity is observed
            by the name ``"<coordinate>_dot"``.
        inputs: ``{name: (N,) array}`` of the measured input samples; every input of the system needs
            one, unless ``zero_inputs`` declares it zero.
        noise: optional ``{observed name: σ}``; residuals are divided by σ and the covariance uses it.
        q0, qd0: optional known initial state (both or neither); absent, the fit estimates it.
        input_kind: ``"linear"`` (interpolate the input samples) or ``"zoh"`` (zero-order hold).
        zero_inputs: the inputs that were zero and have no samples: ``False`` (default: none),
            ``True`` or ``"all"`` (every input of the system not in ``inputs``), or a sequence of names,
            e.g. ``("F2",)``. Stored normalised as ``False``, ``True`` or a tuple of names.

    Raises:
        ValueError: a column that is not 1-D, of the wrong length or with NaN/inf (naming the column and
            the first bad row), ``t`` not strictly increasing (naming the row), fewer than 3 samples, no
            observations, a noise level for an unobserved name or not positive, an unknown
            ``input_kind``, a non-finite ``q0``/``qd0``, or an input both in ``inputs`` and ``zero_inputs``.
        TypeError: ``zero_inputs`` is not a bool, ``"all"`` or a sequence of names.

    Example:
        >>> import numpy as np, identification as idf, jaxlag
        >>> cart = jaxlag.models.cart_pendulum()  # inputs F1, F2
        >>> t = np.linspace(0, 1, 11)
        >>> e = idf.Experiment(t=t, observations={"x": np.sin(t)}, inputs={"F1": np.cos(t)})
        >>> e.missing_inputs(cart)
        ('F2',)
        >>> e = idf.Experiment(t=t, observations={"x": np.sin(t)}, inputs={"F1": np.cos(t)}, zero_inputs=("F2",))
        >>> e.arrays(cart)["u"][:2, 1].tolist()
        [0.0, 0.0]
    """

    t: np.ndarray
    observations: Mapping[str, np.ndarray]
    inputs: Mapping[str, np.ndarray] = field(default_factory=dict)
    noise: Mapping[str, float] | None = None
    q0: np.ndarray | None = None
    qd0: np.ndarray | None = None
    input_kind: str = "linear"
    zero_inputs: bool | tuple[str, ...] = False

    def __post_init__(self):
        t = _as_1d("t", self.t, None)
        if t.shape[0] < 3:
            raise ValueError(f"an experiment needs at least 3 samples; t has {t.shape[0]}")
        _check_increasing(t)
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
        object.__setattr__(self, "zero_inputs", _zero_inputs(self.zero_inputs, inp))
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

    def missing_inputs(self, system) -> tuple[str, ...]:
        """The inputs of ``system`` that have neither samples (``inputs``) nor a ``zero_inputs`` declaration.

        Args:
            system: the :class:`~jaxlag.LagrangianSystem` the data are for.

        Returns:
            The names, in the system's input order (empty when every input is accounted for).

        Example:
            >>> import numpy as np, identification as idf, jaxlag
            >>> t = np.linspace(0, 1, 5)
            >>> idf.Experiment(t=t, observations={"x": t}).missing_inputs(jaxlag.models.cart_pendulum())
            ('F1', 'F2')
        """
        if self.zero_inputs is True:
            return ()
        declared = self.zero_inputs or ()
        return tuple(k for k in system.inputs if k not in self.inputs and k not in declared)

    def check_against(self, system) -> None:
        """Check the names and shapes against ``system``.

        Args:
            system: the :class:`~jaxlag.LagrangianSystem` the data are for.

        Raises:
            ValueError: an observed name that is neither a coordinate nor ``<coordinate>_dot``, an input
                (or a ``zero_inputs`` name) that the system does not have, an input of the system without
                data and not declared in ``zero_inputs`` (the message names it and the fix), or ``q0``/``qd0``
                of the wrong shape.

        Example:
            >>> import numpy as np, identification as idf, jaxlag
            >>> t = np.linspace(0, 1, 5)
            >>> idf.Experiment(t=t, observations={"x": t}, zero_inputs=True).check_against(
            ...     jaxlag.models.cart_pendulum())
        """
        valid = list(system.coordinates) + [c + "_dot" for c in system.coordinates]
        for k in self.observations:
            if k not in valid:
                raise ValueError(f"observed column {k!r} is not a coordinate of {system.name}; valid names: {valid}")
        for k in self.inputs:
            if k not in system.inputs:
                raise ValueError(
                    f"input column {k!r} is not an input of {system.name}; valid inputs: {list(system.inputs)}"
                )
        if self.zero_inputs is not True:
            for k in self.zero_inputs or ():
                if k not in system.inputs:
                    raise ValueError(
                        f"zero_inputs names {k!r}, which is not an input of {system.name}; "
                        f"valid inputs: {list(system.inputs)}"
                    )
        for nm in ("q0", "qd0"):
            v = getattr(self, nm)
            if v is not None and v.shape != (system.n,):
                raise ValueError(
                    f"{nm} must have shape ({system.n},) for coordinates {system.coordinates}; got {v.shape}"
                )
        missing = self.missing_inputs(system)
        if missing:
            raise ValueError(_missing_inputs_message(missing, system))

    def arrays(self, system) -> dict[str, np.ndarray]:
        """Dense arrays in the system's order.

        Args:
            system: the :class:`~jaxlag.LagrangianSystem` the data are for.

        Returns:
            ``{"t": (N,), "y": (N, n_obs), "u": (N, n_inputs), "w": (n_obs,), "obs_index": (n_obs,)}`` and
            ``"x0": (2n,)`` when the initial state is known; ``w`` is 1/σ (or 1), ``obs_index`` indexes the
            stacked state ``(q, qd)``, and the columns of ``u`` of inputs declared in ``zero_inputs`` are zero.

        Raises:
            ValueError: as :meth:`check_against`, or only one of ``q0``/``qd0`` given.

        Example:
            >>> import numpy as np, identification as idf, jaxlag
            >>> t = np.linspace(0, 1, 5)
            >>> e = idf.Experiment(t=t, observations={"theta": t}, inputs={"F2": t}, zero_inputs=["F1"])
            >>> a = e.arrays(jaxlag.models.cart_pendulum())
            >>> a["obs_index"].tolist(), a["u"][-1].tolist()
            ([1], [0.0, 1.0])
        """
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
    def from_csv(cls, path, *, system=None, noise=None, input_kind: str = "linear", zero_inputs=False) -> Experiment:
        """Read an experiment from a CSV file with a header row ``t,<observed...>,<inputs...>``.

        Args:
            path: the file. Its first line is the header: ``t`` and, with ``system``, each further
                column a coordinate, a velocity ``<coordinate>_dot`` or an input of the system. Blank lines
                are skipped.
            system: the :class:`~jaxlag.LagrangianSystem` the data are for: sorts the columns into
                observations and inputs, and checks the names (and that every input has a column, unless
                ``zero_inputs`` says otherwise). Without it every column but ``t`` is an observation.
            noise, input_kind, zero_inputs: as for :class:`Experiment`; e.g. ``zero_inputs=("F2",)``
                when the file has no column ``F2`` because that input was zero, ``zero_inputs=True`` for
                every input without a column.

        Returns:
            The :class:`Experiment`.

        Raises:
            ValueError: naming the file and, for a bad value, its line number (the header is line 1):
                an empty file, no ``t`` column, a row with the wrong number of fields, a value that is not
                a number, NaN/inf, ``t`` not strictly increasing, no data rows, a column that is neither a
                coordinate nor an input of ``system``, an input of ``system`` without a column (and not in
                ``zero_inputs``), or any other check of :class:`Experiment`.
            OSError: the file cannot be opened.

        Example:
            >>> import pathlib, tempfile, identification as idf, jaxlag
            >>> path = pathlib.Path(tempfile.mkdtemp()) / "run.csv"
            >>> _ = path.write_text("t,x,F1\\n0,0.0,1\\n0.1,0.01,1\\n0.2,0.04,1\\n")
            >>> cart = jaxlag.models.cart_pendulum()
            >>> idf.Experiment.from_csv(path, system=cart, zero_inputs=("F2",)).inputs["F1"].tolist()
            [1.0, 1.0, 1.0]
        """
        with open(path, newline="") as fh:
            reader = csv.reader(fh)
            try:
                header = [h.strip() for h in next(reader)]
            except StopIteration:
                raise ValueError(f"{path}: the file is empty; expected a header row such as t,x,theta,F1") from None
            rows, lines = [], []
            for row in reader:
                lineno = reader.line_num  # the file's line number (the header is line 1)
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
                lines.append(lineno)
        if "t" not in header:
            raise ValueError(f"{path}: no 't' column; the header must start with t, e.g. t,x,theta,F1 (got {header})")
        if not rows:
            raise ValueError(f"{path}: no data rows under the header")
        data = np.asarray(rows, dtype=float)
        where = lambda i: f"line {lines[i]}"  # noqa: E731
        try:
            cols = {h: _as_1d(h, data[:, i], None, where) for i, h in enumerate(header)}
            _check_increasing(cols["t"], where)
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None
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
        try:
            exp = cls(t=t, observations=obs, inputs=inp, noise=noise, input_kind=input_kind, zero_inputs=zero_inputs)
            if system is not None:
                exp.check_against(system)
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None
        return exp

    def to_csv(self, path) -> None:
        """Write ``t``, the observations and the inputs as CSV (17 significant digits), atomically.

        Inputs named in ``zero_inputs`` are written as columns of zeros, so the file reads back without
        ``zero_inputs``; with ``zero_inputs=True`` the file has only the given input columns and is read
        back with ``Experiment.from_csv(path, system=..., zero_inputs=True)``. ``noise``, ``q0``/``qd0`` and
        ``input_kind`` are not part of the CSV format (:meth:`to_npz` keeps them).

        Args:
            path: the file to write (replaced if it exists; its folder must exist).

        Raises:
            OSError: the file cannot be written (nothing is left at ``path`` then).

        Example:
            >>> import pathlib, tempfile, numpy as np, identification as idf
            >>> path = pathlib.Path(tempfile.mkdtemp()) / "run.csv"
            >>> t = np.linspace(0, 1, 3)
            >>> idf.Experiment(t=t, observations={"x": t}, zero_inputs=("F1",)).to_csv(path)
            >>> path.read_text().splitlines()[:2]
            ['t,x,F1', '0,0,0']
        """
        zeros = () if self.zero_inputs is True else (self.zero_inputs or ())
        header = ["t", *self.observations, *self.inputs, *zeros]
        cols = [self.t, *self.observations.values(), *self.inputs.values(), *(np.zeros_like(self.t) for _ in zeros)]
        body = np.stack(cols, axis=1)

        def write(fh):
            fh.write(",".join(header) + "\n")
            np.savetxt(fh, body, delimiter=",", fmt="%.17g")

        atomic_write(path, write, text=True)

    @classmethod
    def from_npz(cls, path) -> Experiment:
        """Read an experiment written by :meth:`to_npz` (every field, column order kept).

        Args:
            path: the ``.npz`` file.

        Returns:
            The :class:`Experiment`.

        Raises:
            ValueError: no ``t`` array, or any check of :class:`Experiment`.
            OSError: the file cannot be read.

        Example:
            >>> import pathlib, tempfile, numpy as np, identification as idf
            >>> path = pathlib.Path(tempfile.mkdtemp()) / "run.npz"
            >>> t = np.linspace(0, 1, 3)
            >>> idf.Experiment(t=t, observations={"x": t}, zero_inputs=True).to_npz(path)
            >>> idf.Experiment.from_npz(path).zero_inputs
            True
        """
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
            zero = False
            if "zero_inputs" in files:
                zi = z["zero_inputs"]
                zero = bool(zi) if zi.dtype == bool else tuple(str(k) for k in zi)
            t = z["t"]
        return cls(t=t, observations=obs, inputs=inp, noise=noise, q0=q0, qd0=qd0, input_kind=kind, zero_inputs=zero)

    def to_npz(self, path) -> None:
        """Write every field (``t``, observations, inputs, noise, ``q0``/``qd0``, ``input_kind``,
        ``zero_inputs``) to an ``.npz`` file, atomically; :meth:`from_npz` reads it back.

        Args:
            path: the file to write (replaced if it exists; its folder must exist).

        Raises:
            OSError: the file cannot be written (nothing is left at ``path`` then).

        Example:
            >>> import pathlib, tempfile, numpy as np, identification as idf
            >>> path = pathlib.Path(tempfile.mkdtemp()) / "run.npz"
            >>> idf.Experiment(t=np.arange(3.0), observations={"x": np.zeros(3)}).to_npz(path)
            >>> idf.Experiment.from_npz(path).n_samples
            3
        """
        arrays = {"t": self.t, "input_kind": np.array(self.input_kind)}
        arrays.update({f"obs:{k}": v for k, v in self.observations.items()})
        arrays.update({f"input:{k}": v for k, v in self.inputs.items()})
        if self.noise:
            arrays.update({f"noise:{k}": np.array(v) for k, v in self.noise.items()})
        if self.q0 is not None:
            arrays["q0"] = self.q0
        if self.qd0 is not None:
            arrays["qd0"] = self.qd0
        if self.zero_inputs:
            zi = self.zero_inputs
            arrays["zero_inputs"] = np.array(True) if zi is True else np.array(list(zi), dtype=str)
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
