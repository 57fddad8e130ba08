"""The static description of an estimation problem, and its preparation from user input.

Contract
--------
A :class:`Problem` is the static (hashable) part of an estimation problem: the system, the parameter
spec, per experiment which state components are observed (:class:`ExperimentLayout`), whether its
initial state is known, the shooting layout and the integrator settings. Equal problems share one
compiled program. Data are a tuple of dicts of arrays, one per experiment (``t``, ``y``, ``u``, ``w``
and, when known, ``x0``), so the same program serves any data of the same shapes.

The decision vector is ``z = [free parameters (transformed) | nuisance]``. The nuisance is, per
experiment, its initial state ``(q0, qd0)`` when unknown (single shooting) or the initial state of
every shooting segment (multiple shooting; segment 0's is fixed when the initial state is known).

:func:`prepare` validates the user's input (names, guesses, shooting, solver) and returns a
:class:`Prepared` ``(problem, guess, fixed, data, z0)``, with the initial states guessed from the data
(:func:`initial_state_guesses`). Every engine (``fit``, ``fit_batch``, ``fit_ipopt``) starts from it.

Example
-------
>>> import identification as idf, jaxlag
>>> from identification.problem import prepare
>>> cart = jaxlag.models.cart_pendulum()
>>> e = idf.synthetic_experiment(cart, cart.defaults, duration=1.0, rate=50.0, noise=1e-3, seed=0)
>>> prep = prepare(cart, [e], guess={"m1": 1.2}, fixed={"m2": 0.5, "k": 20.0, "b": 0.3, "l": 0.8, "g": 9.81})
>>> prep.problem.n_z, prep.z0.shape          # m1 and the estimated (x, theta, x_dot, theta_dot) at t = 0
(5, (5,))
"""

from __future__ import annotations

import dataclasses
import hashlib
import threading
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

import jaxlag
from jaxlag.solvers import RK4, AnySolver, Solver

from .experiment import Experiment
from .methods import MultipleShooting, SingleShooting
from .parameters import ParameterSpec, make_spec

__all__ = [
    "Problem",
    "ExperimentLayout",
    "Prepared",
    "prepare",
    "as_experiments",
    "segment_layout",
    "single_shooting_z",
    "initial_state_guess",
    "initial_state_guesses",
    "initial_state_guesses_batch",
    "batch_x0_guesses",
    "noise_level",
    "state_ranges",
    "cached_guesses",
    "range_nodes",
    "known_noise",
    "SENSITIVITIES",
]

SENSITIVITIES = ("variational", "autodiff")


@dataclass(frozen=True)
class ExperimentLayout:
    """Static layout of one experiment: observed state components (indices into ``(q, qd)``), whether
    ``x0`` is known, the number of samples, and the shooting segments."""

    obs_index: tuple[int, ...]
    x0_known: bool
    n_samples: int
    n_segments: int = 1  # 1: single shooting
    segment_length: int = 0  # intervals per segment (multiple shooting)


@dataclass(frozen=True)
class Problem:
    """The static part of an estimation problem (see the module docstring)."""

    system: jaxlag.LagrangianSystem
    spec: ParameterSpec
    experiments: tuple[ExperimentLayout, ...]
    solver: AnySolver = RK4()
    input_kind: str = "linear"
    continuity_weight: float = 10.0
    fast_math: bool = False
    sensitivity: str = "variational"  # how the RK4 path is differentiated (see jaxlag.simulate_core)
    step_jacobians: str = "loop"  # their layout: "fused" in fit_batch's vmapped program

    @property
    def n_state(self) -> int:
        return 2 * self.system.n

    def nuisance_sizes(self) -> tuple[int, ...]:
        sizes = []
        for e in self.experiments:
            k = e.n_segments - (1 if e.x0_known else 0)
            sizes.append(k * self.n_state)
        return tuple(sizes)

    @property
    def n_z(self) -> int:
        return self.spec.n_free + sum(self.nuisance_sizes())

    @property
    def n_data(self) -> int:
        """Number of observed data values (samples × observed channels, over the experiments)."""
        return sum(e.n_samples * len(e.obs_index) for e in self.experiments)

    @property
    def multiple(self) -> bool:
        """Whether any experiment is cut into shooting segments."""
        return any(e.n_segments > 1 for e in self.experiments)

    def residual_size(self) -> int:
        """Length of the residual vector (static)."""
        m = 0
        for e in self.experiments:
            k = len(e.obs_index)
            if e.n_segments == 1:
                m += e.n_samples * k
            else:
                m += e.n_segments * (e.segment_length + 1) * k + (e.n_segments - 1) * self.n_state
        return m

    def single_shooting(self) -> Problem:
        """The same problem with every experiment in one segment (every other setting kept)."""
        exps = tuple(ExperimentLayout(e.obs_index, e.x0_known, e.n_samples) for e in self.experiments)
        return dataclasses.replace(self, experiments=exps)


def segment_layout(n_samples: int, n_segments: int) -> tuple[int, int]:
    """``(segment_length, padded_samples)`` for cutting ``n_samples`` into ``n_segments``."""
    L = -(-(n_samples - 1) // n_segments)
    return L, n_segments * L + 1


def single_shooting_z(problem: Problem, z):
    """Map a multiple-shooting decision vector to the single-shooting one (segment 0 states)."""
    p = problem.spec.n_free
    ns = problem.n_state
    parts = [z[:p]]
    off = p
    for e, size in zip(problem.experiments, problem.nuisance_sizes(), strict=True):
        if not e.x0_known:
            parts.append(z[off : off + ns])
        off += size
    return jnp.concatenate(parts)


def _powers(tt, deg: int):
    """``tt[..., None] ** [deg, ..., 1, 0]`` (``(..., deg+1)``, C order): the values of the power ufunc with integer
    exponents, column by column, with only the powers above 1 through ``pow`` (``x**1 = x`` and ``x**0 = 1`` are
    exact; the broadcast power spent most of the local fits' time on them)."""
    V = np.empty(tt.shape + (deg + 1,))
    for j, e in enumerate(range(deg, -1, -1)):
        V[..., j] = 1.0 if e == 0 else tt if e == 1 else np.power(tt, np.full(tt.shape, e))
    return V


def _local_fits(t, y, nodes, w: int, N: int):
    """Local quadratic least-squares fits over ``w`` samples around each node (shifted inwards at the ends),
    every channel of ``y`` at once: ``(coef (nodes, k, deg+1), unit standard errors (nodes, deg+1))`` (the
    coefficients' standard errors for unit noise), columns scaled as ``numpy.polyfit`` does, solved for all
    nodes by one batched QR."""
    nodes = np.asarray(nodes, dtype=int)
    return _local_fits_b(t[None], y[None], np.zeros(nodes.size, dtype=int), nodes, w, N)


def _local_fits_b(t, y, e, nodes, w: int, N: int):
    """:func:`_local_fits` of several equal-length records at once: ``t (E, N)``, ``y (E, N, k)``, and one fit
    per pair ``(record e[i], node nodes[i])`` (each pair's arithmetic is that of a one-record call)."""
    deg = min(2, w - 1)
    lo = np.maximum(0, np.minimum(nodes - w // 2, N - w))
    rows = lo[:, None] + np.arange(w)[None, :]  # (pairs, w)
    tt = t[e[:, None], rows] - t[e, nodes][:, None]
    V = _powers(tt, deg)  # polyfit's order: highest power first
    scale = np.sqrt(np.sum(V * V, axis=1))  # (pairs, deg+1)
    scale[scale == 0] = 1.0
    Vs = V / scale[:, None, :]
    Qv, Rv = np.linalg.qr(Vs)  # least squares by QR, all pairs at once
    rhs = np.einsum("nwk,nwj->nkj", Qv, y[e[:, None], rows])  # Qᵀy of every channel: (pairs, deg+1, channels)
    # one solve per channel (one solve with a column per channel rounds differently)
    coefs = [np.linalg.solve(Rv, rhs[..., j : j + 1])[..., 0] for j in range(y.shape[-1])]
    coefs = np.stack(coefs, axis=1) / scale[:, None, :]  # (pairs, channels, deg+1)
    unit_se = np.sqrt(np.sum(np.linalg.inv(Rv) ** 2, axis=-1)) / scale
    return coefs, unit_se


def noise_level(y) -> np.ndarray:
    """A robust estimate of white measurement noise per channel of ``y`` ``(N, k)``: the median absolute
    deviation of the third differences (noise variance ``20σ²``; a smooth signal sampled finely adds little),
    scaled to a standard deviation. ``0`` for fewer than 8 samples."""
    y = np.asarray(y, dtype=float)
    if y.shape[-2] < 8:
        return np.zeros(y.shape[:-2] + y.shape[-1:])
    d3 = np.diff(y, n=3, axis=-2)  # leading axes: several records at once
    mad = np.median(np.abs(d3 - np.median(d3, axis=-2, keepdims=True)), axis=-2)
    return 1.4826 * mad / np.sqrt(20.0)


#: window growth factor, and the half-width (in standard errors) of the intervals whose intersection decides
WINDOW_GROWTH = 1.4
ICI_GAMMA = 2.0


def initial_state_guesses(a, n: int, nodes, window: int = 7) -> np.ndarray:
    """Guesses of ``(q, qd)`` at the sample indices ``nodes`` from the data, ``(len(nodes), 2n)``.

    At each node, a local quadratic least-squares fit of every observed channel: the value of observed
    components, the slope of observed positions whose velocity is not observed, and 0 for unobserved
    components. The window starts at ``min(window, N)`` samples (shifted inwards at the ends) and grows (by
    :data:`WINDOW_GROWTH`) by the intersection-of-confidence-intervals rule: with the channel's noise level
    σ (:func:`noise_level`), each window's value and slope get intervals ``± ICI_GAMMA`` standard errors,
    and the window grows while the interval of the new window meets the intersection of all smaller ones.
    So on noisy data the window widens until the quadratic's bias reaches the noise in the estimate (a
    fixed short window differentiates the noise: at σ = 0.1 rad and 50 Hz, 7 samples put the velocity guess
    off by several rad/s), and on clean data it stays short. Each node and channel stops at its first
    window that fails.

    Args:
        a: an experiment's arrays (``t``, ``y``, ``obs_index``; :meth:`~identification.Experiment.arrays`).
        n: the number of coordinates.
        nodes: sample indices.
        window: the first (smallest) window.

    Returns:
        ``(len(nodes), 2n)``.

    >>> import numpy as np
    >>> t = np.linspace(0.0, 1.0, 51)
    >>> a = {"t": t, "y": np.stack([np.sin(t)], axis=1), "obs_index": (0,)}
    >>> np.round(initial_state_guesses(a, 1, [0]), 2) + 0.0   # sin at 0: value 0, slope 1
    array([[0., 1.]])
    """
    t, y, idx = np.asarray(a["t"], dtype=float), np.asarray(a["y"], dtype=float), a["obs_index"]
    nodes = np.asarray(nodes, dtype=int).ravel()
    return _guesses(t[None], y[None], idx, n, np.zeros(nodes.size, dtype=int), nodes, window)


def _guesses(t, y, idx, n: int, e, nodes, window: int) -> np.ndarray:
    """:func:`initial_state_guesses` of the pairs ``(record e[i], node nodes[i])`` of equal-length records
    ``t (E, N)``, ``y (E, N, k)`` observing ``idx``: ``(pairs, 2n)``. Each pair's window grows and stops on
    its own, so a pair's guess is that of a one-record, one-node call, bit for bit."""
    N = t.shape[1]
    x = np.zeros((nodes.size, 2 * n))
    if nodes.size == 0:
        return x
    w = min(window, N)
    coef, use = _local_fits_b(t, y, e, nodes, w, N)
    sigma = noise_level(y)[e]  # (pairs, k)
    growing = ((sigma > 0) & (w >= 3)).copy()
    if w >= 3:
        half = ICI_GAMMA * sigma[:, :, None] * use[:, None, -2:]  # value and slope
        lo, hi = coef[..., -2:] - half, coef[..., -2:] + half
    while np.any(growing) and w < N:
        w = min(N, max(w + 2, int(round(w * WINDOW_GROWTH))))
        c2, use = _local_fits_b(t, y, e, nodes, w, N)
        half = ICI_GAMMA * sigma[:, :, None] * use[:, None, -2:]
        lo2, hi2 = np.maximum(lo, c2[..., -2:] - half), np.minimum(hi, c2[..., -2:] + half)
        ok = growing & np.all(lo2 <= hi2, axis=-1)
        coef = np.where(ok[..., None], c2, coef)
        lo, hi = np.where(ok[..., None], lo2, lo), np.where(ok[..., None], hi2, hi)
        growing = ok
    for j, k in enumerate(idx):
        x[:, k] = coef[:, j, -1]  # value at the node
        if k < n and (k + n) not in idx:
            x[:, k + n] = coef[:, j, -2] if coef.shape[-1] >= 2 else 0.0  # slope at the node
    return x


def initial_state_guesses_batch(arrays: Sequence[Mapping[str, Any]], n: int, window: int = 7) -> np.ndarray | None:
    """The guess of ``(q, qd)`` at sample 0 of each of several records, ``(E, 2n)``, in one batched pass.

    Equal, bit for bit, to ``initial_state_guesses(a, n, [0], window)[0]`` of each record (every record's
    windows grow and stop on their own); ``fit_batch`` guesses a batch's initial states this way instead
    of one pass per element.

    Args:
        arrays: the records' arrays (:meth:`~identification.Experiment.arrays`), of equal length and
            observed components.
        n: the number of coordinates.
        window: the first window.

    Returns:
        ``(E, 2n)``, or ``None`` when the records differ in length or observed components (then guess each
        on its own).

    >>> import numpy as np
    >>> t = np.linspace(0.0, 1.0, 51)
    >>> recs = [{"t": t, "y": np.stack([np.sin(c * t)], axis=1), "obs_index": (0,)} for c in (1.0, 2.0)]
    >>> np.round(initial_state_guesses_batch(recs, 1), 1) + 0.0   # slopes 1 and 2 at t = 0
    array([[0., 1.],
           [0., 2.]])
    """
    if not arrays:
        return None
    idx = tuple(int(k) for k in arrays[0]["obs_index"])
    shape = np.shape(arrays[0]["y"])
    if any(tuple(int(k) for k in a["obs_index"]) != idx or np.shape(a["y"]) != shape for a in arrays):
        return None
    t = np.stack([np.asarray(a["t"], dtype=float) for a in arrays])
    y = np.stack([np.asarray(a["y"], dtype=float) for a in arrays])
    E = t.shape[0]
    return _guesses(t, y, idx, n, np.arange(E), np.zeros(E, dtype=int), window)


def batch_x0_guesses(system, experiments: Sequence[Experiment], shooting=None, estimate_initial_state=None):
    """The initial-state guesses :func:`prepare` would make for each experiment of a batch fitted one by one
    (``fit_batch``), all in one pass (:func:`initial_state_guesses_batch`): ``x0_guesses=[g[i]]`` for element
    ``i``. ``None`` where the batched pass does not apply (multiple shooting, no initial state to estimate,
    records of different shapes, or an experiment that does not fit the system: :func:`prepare` then
    reports it)."""
    if isinstance(shooting, MultipleShooting) or estimate_initial_state is False:
        return None
    try:
        arrs = [e.arrays(system) for e in experiments]
    except ValueError:
        return None
    if not estimate_initial_state and all("x0" in a for a in arrs):
        return None
    return initial_state_guesses_batch(arrs, system.n)


#: at most this many data sets keep their memoized guesses (:func:`cached_guesses`)
GUESS_CACHE_SIZE = 64
_GUESSES: OrderedDict = OrderedDict()  # data key -> {node: (2n,) guess}
_GUESSES_LOCK = threading.Lock()


def _data_key(a, n: int, window: int):
    """What :func:`initial_state_guesses` depends on: the times and observations (by content), the observed
    components, ``n`` and the first window."""
    t = np.ascontiguousarray(a["t"], dtype=float)
    y = np.ascontiguousarray(a["y"], dtype=float)
    h = hashlib.blake2b(t.tobytes(), digest_size=16)
    h.update(y.tobytes())
    return (int(n), tuple(int(k) for k in a["obs_index"]), t.shape, y.shape, int(window), h.digest())


def cached_guesses(a, n: int, nodes, window: int = 7) -> np.ndarray:
    """:func:`initial_state_guesses` ``(a, n, nodes, window)``, memoized per node on the data's content.

    Each node's guess depends on the data and that node only (a node's window grows and stops on its own), so
    the guesses at a set of nodes are those of any call that computed them: a later call with other nodes
    computes only the missing ones, all in one batched call. The memo is keyed by the times and observations
    themselves (a hash of their bytes), the observed components, ``n`` and ``window``: changed data are a new
    key, never a stale guess. It keeps the :data:`GUESS_CACHE_SIZE` most recently used data sets.

    Args:
        a: an experiment's arrays (``t``, ``y``, ``obs_index``).
        n: the number of coordinates.
        nodes: sample indices.
        window: the first window.

    Returns:
        ``(len(nodes), 2n)``, equal to ``initial_state_guesses(a, n, nodes, window)``.

    >>> import numpy as np
    >>> t = np.linspace(0.0, 1.0, 51)
    >>> a = {"t": t, "y": np.stack([np.sin(t)], axis=1), "obs_index": (0,)}
    >>> bool(np.array_equal(cached_guesses(a, 1, [0, 25]), initial_state_guesses(a, 1, [0, 25])))
    True
    """
    key = _data_key(a, n, window)
    with _GUESSES_LOCK:  # fits may run in several threads
        memo = _GUESSES.get(key)
        if memo is None:
            memo = _GUESSES[key] = {}
            while len(_GUESSES) > GUESS_CACHE_SIZE:
                _GUESSES.popitem(last=False)
        else:
            _GUESSES.move_to_end(key)
        memo = dict(memo)
    nodes = [int(k) for k in np.asarray(nodes, dtype=int).ravel()]
    missing = sorted(set(nodes) - memo.keys())
    if missing:
        new = dict(zip(missing, initial_state_guesses(a, n, missing, window), strict=True))
        memo.update(new)
        with _GUESSES_LOCK:
            _GUESSES.setdefault(key, {}).update(new)
    return np.array([memo[k] for k in nodes]).reshape(len(nodes), 2 * n)


def range_nodes(n_samples: int, nodes: int = 64) -> np.ndarray:
    """The sample indices :func:`state_ranges` takes the slopes at: ``nodes`` points over the record."""
    return np.unique(np.linspace(0, n_samples - 1, min(n_samples, nodes)).astype(int))


#: every RANGE_STRIDE-th node of :func:`range_nodes` is the cheap first look of the plausibility check
RANGE_STRIDE = 16


def state_ranges(a, n: int, nodes: int = 64, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The range ``(lo, hi)`` each state component shows in an experiment's data, ``(2n,)`` each: observed
    components their data's, a velocity whose position alone is observed that of the slopes of
    :func:`initial_state_guesses` at ``nodes`` points over the record, NaN otherwise (used to flag an
    implausible estimated initial state). ``stride > 1``: the slopes at every ``stride``-th of those points
    only, a sub-range of the full one (the guesses come from :func:`cached_guesses`)."""
    y, idx = np.asarray(a["y"], dtype=float), a["obs_index"]
    lo, hi = np.full(2 * n, np.nan), np.full(2 * n, np.nan)
    N = y.shape[0]
    g = cached_guesses(a, n, range_nodes(N, nodes)[:: int(stride)])
    for j, k in enumerate(idx):
        lo[k], hi[k] = np.min(y[:, j]), np.max(y[:, j])
        if k < n and (k + n) not in idx:
            lo[k + n], hi[k + n] = np.min(g[:, k + n]), np.max(g[:, k + n])
    return lo, hi


def initial_state_guess(arrays: dict, n: int, at: int = 0, window: int = 7) -> np.ndarray:
    """:func:`initial_state_guesses` at one sample index ``at``: ``(2n,)``."""
    return initial_state_guesses(arrays, n, [at], window)[0]


def as_experiments(data) -> list[Experiment]:
    """``data`` as a non-empty list of experiments (one :class:`~identification.Experiment`, or a list).

    Raises:
        TypeError: anything else.
    """
    if isinstance(data, Experiment):
        return [data]
    if isinstance(data, Sequence) and data and all(isinstance(e, Experiment) for e in data):
        return list(data)
    raise TypeError(f"data must be an identification.Experiment or a non-empty list of them; got {type(data).__name__}")


def known_noise(experiments: Sequence[Experiment]) -> bool:
    """Whether every experiment gives the noise level of every observed channel (then the covariance
    uses them instead of the residual estimate)."""
    return all(e.noise is not None and set(e.noise) == set(e.observations) for e in experiments)


class Prepared(NamedTuple):
    """What :func:`prepare` returns."""

    problem: Problem
    guess: dict[str, float]  # starting values of the free parameters
    fixed: dict[str, float]  # values of the fixed parameters
    data: tuple[dict[str, Any], ...]  # per-experiment arrays (jax, or NumPy with host=True)
    z0: Any  # starting decision vector


def prepare(
    system,
    experiments: Sequence[Experiment],
    *,
    guess: Mapping[str, float] | None = None,
    fixed: Mapping[str, float] | None = None,
    positive="auto",
    bounds=None,
    transforms=None,
    shooting: SingleShooting | MultipleShooting | None = None,
    solver: Solver | str = "rk4",
    substeps: int | None = None,
    estimate_initial_state: bool | None = None,
    fast_math: bool = False,
    sensitivity: str = "variational",
    host: bool = False,
    plausibility: bool = False,
    x0_guesses: Sequence | None = None,
) -> Prepared:
    """Validate the input and build the problem, its data arrays and the starting point.

    Args:
        system: the :class:`~jaxlag.LagrangianSystem`.
        experiments: a list of :class:`~identification.Experiment` sharing the parameters.
        guess: starting values of the free parameters (default: the model's defaults of every parameter not
            in ``fixed``).
        fixed: values held fixed.
        positive, bounds, transforms: the parameter transforms (:func:`identification.parameters.make_spec`).
        shooting: :class:`~identification.methods.SingleShooting` (``None``, the default) or
            :class:`~identification.methods.MultipleShooting`.
        solver: the integrator, a :class:`jaxlag.RK4`, :class:`jaxlag.Dopri5` or :class:`jaxlag.ImplicitMidpoint`
            object, or its alias (``"rk4"``, ``"dopri5"``, ``"midpoint"``) with ``substeps``.
        substeps: with a string ``solver``, its steps per sample interval (see :func:`jaxlag.as_solver`).
        estimate_initial_state: ``None``: estimate it where the data do not give it.
        fast_math: fast float64 sin/cos (:mod:`jaxlag.fastmath`).
        sensitivity: ``"variational"`` or ``"autodiff"`` (see :func:`jaxlag.simulate_core`).
        host: return the arrays as NumPy (for callers that stack many of them before one transfer).
        plausibility: guess an estimated initial state in one batched call with the slopes the plausibility
            check of the result looks at first (``state_ranges(..., stride=RANGE_STRIDE)``), memoized by
            :func:`cached_guesses`, so the check costs no second pass over the data (the guesses are the same).
        x0_guesses: per experiment, its initial-state guess ``(2n,)`` when already computed (by
            :func:`batch_x0_guesses`), used where single shooting estimates it; ``None``: guessed here.

    Returns:
        :class:`Prepared` ``(problem, guess, fixed, data, z0)``.

    Raises:
        ValueError: an unknown solver, sensitivity or parameter name, mixed input kinds, a missing initial
            state that may not be estimated, or a segment count that does not fit a record.
    """
    solver = jaxlag.as_solver(solver, substeps=substeps)
    if sensitivity not in SENSITIVITIES:
        raise ValueError(f"sensitivity must be one of {SENSITIVITIES}, got {sensitivity!r}")
    shooting = SingleShooting() if shooting is None else shooting
    if not isinstance(shooting, SingleShooting | MultipleShooting):
        raise TypeError(
            f"shooting must be a SingleShooting or MultipleShooting object, got {shooting!r} "
            "(identification.methods.as_shooting converts the string aliases)"
        )
    fixed = dict(fixed or {})
    if guess is None:
        guess = {k: v for k, v in system.defaults.items() if k not in fixed}
    spec, guess_v, fixed_v = make_spec(system, guess, fixed, positive, bounds, transforms)
    kinds = {e.input_kind for e in experiments}
    if len(kinds) > 1:
        raise ValueError("all experiments of one fit must use the same input_kind")
    multiple = isinstance(shooting, MultipleShooting)
    layouts, arrays, z_nuis = [], [], []
    for i, e in enumerate(experiments):
        a = e.arrays(system)
        known = "x0" in a
        est = (not known) if estimate_initial_state is None else bool(estimate_initial_state)
        if not known and not est:
            raise ValueError(
                f"experiment {i} gives no initial state (q0, qd0) and estimate_initial_state=False; "
                "give q0= and qd0= or let the fit estimate them"
            )
        x0_known = known and not est
        n_seg = 1
        L = 0
        if multiple:
            n_seg = shooting.segments or max(2, (e.n_samples - 1) // 200)
            if n_seg < 2 or n_seg > (e.n_samples - 1) // 2:
                raise ValueError(
                    f"segments={shooting.segments} does not fit experiment {i} with {e.n_samples} "
                    f"samples; use 2..{(e.n_samples - 1) // 2}"
                )
            L, _ = segment_layout(e.n_samples, n_seg)
        layouts.append(ExperimentLayout(tuple(int(k) for k in a["obs_index"]), x0_known, e.n_samples, n_seg, L))
        d = {"t": a["t"], "y": a["y"], "u": a["u"], "w": a["w"]}
        if x0_known:
            d["x0"] = a["x0"]
        arrays.append(d)
        first = 1 if x0_known else 0
        segs = range(first, n_seg)
        # every segment's start from the data at once (one batched least squares)
        at = [min(s * L, e.n_samples - 1) if n_seg > 1 else 0 for s in segs]
        if x0_guesses is not None and x0_guesses[i] is not None and n_seg == 1 and not x0_known:
            guesses = np.asarray(x0_guesses[i], dtype=float).reshape(1, 2 * system.n)
        elif plausibility and not x0_known:  # the check's first slopes in the same call (each node is independent)
            cached_guesses(a, system.n, sorted(set(at) | set(range_nodes(e.n_samples)[::RANGE_STRIDE].tolist())))
            guesses = cached_guesses(a, system.n, at)
        else:
            guesses = initial_state_guesses(a, system.n, at)
        z_nuis.extend(a["x0"] if (s == 0 and known) else g for s, g in zip(segs, guesses, strict=True))
    weight = shooting.continuity_weight if multiple else MultipleShooting().continuity_weight
    problem = Problem(system, spec, tuple(layouts), solver, kinds.pop(), float(weight), bool(fast_math), sensitivity)
    z0 = np.concatenate([spec.to_z(guess_v)] + [np.ravel(s) for s in z_nuis])
    put = (lambda v: np.asarray(v, dtype=float)) if host else jnp.asarray
    data = tuple({k: put(v) for k, v in d.items()} for d in arrays)
    return Prepared(problem, guess_v, fixed_v, data, put(z0))
