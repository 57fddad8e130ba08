"""Shared configuration and independent (numpy / scipy) references for the jaxlag test-suite.

Double precision and *strict* rank promotion are switched on before jaxlag is imported, so every
library code path is exercised with ``jax_numpy_rank_promotion="raise"``: an implicit broadcast of
arrays of different ranks anywhere in jaxlag makes the tests fail.

The references in this file never call jaxlag: the cart-pendulum closed form is written out by hand
from the equations in ``jaxlag/models/cart_pendulum.py``'s docstring, and time integration uses
``scipy.integrate.solve_ivp``.

Speed (the suite runs on two xdist workers, ``-n 2 --dist loadgroup`` in pyproject.toml):

* One persistent XLA compilation cache for the session: a new temporary directory (removed at the end)
  shared by the workers, the notebook kernels and the README interpreter (fixture ``xla_cache_env``), so a
  program compiled in one process is loaded, not compiled again, by the others. In-process counts of
  compilations (``identification._program.compile_count()``, jit cache sizes) are unchanged by it: a
  program loaded from the persistent cache is still a cache miss of the process's own caches.
* Work units: a module runs whole on one worker (its module fixtures and the programs its tests share
  are built once), except the modules of :data:`SPREAD`, whose independent long tests go to whichever
  worker is free. The units start longest first (:data:`WEIGHTS_S`), so the two workers finish together.
"""

import math
import os
import shutil
import tempfile

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")

# ---------------------------------------------------------------------------------------------- XLA cache
# Set before jaxlag is imported and anything compiles: JAX decides at its first compilation whether the
# process uses a persistent cache. The first pytest process (the xdist controller, or the only process)
# makes the directory; the workers it starts inherit the variable.
# JAXLAG_TEST_XLA_CACHE=0 runs without it; set to a directory, the session uses (and keeps) that one.
_CACHE_VAR = "JAXLAG_TEST_XLA_CACHE"
_OWN_CACHE = None
if not os.environ.get(_CACHE_VAR):
    _OWN_CACHE = os.environ[_CACHE_VAR] = tempfile.mkdtemp(prefix="jaxlag-test-xla-")
if os.environ[_CACHE_VAR] != "0":
    jax.config.update("jax_compilation_cache_dir", os.environ[_CACHE_VAR])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def pytest_unconfigure(config):
    if _OWN_CACHE is not None and not hasattr(config, "workerinput"):
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def xla_cache_env() -> dict[str, str]:
    """Environment variables that give a child Python process (a notebook kernel, the README's interpreter)
    this session's persistent compilation cache; JAX reads them at import."""
    if os.environ[_CACHE_VAR] == "0":
        return {}
    return {
        "JAX_COMPILATION_CACHE_DIR": os.environ[_CACHE_VAR],
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
        "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0",
    }


from scipy.integrate import solve_ivp  # noqa: E402

import jaxlag  # noqa: E402

PARAM_NAMES = ("m1", "m2", "k", "b", "l", "g")


class CartClosedForm:
    """Hand-written cart-pendulum equations (numpy; broadcast over leading axes).

    (m1+m2) ẍ + m2 (l/2)(θ̈ cos θ − θ̇² sin θ) + k x = Q_x
    (m2 l²/3) θ̈ + m2 (l/2) ẍ cos θ + m2 g (l/2) sin θ = Q_θ
    Q_x = F1 − b ẋ + F2,  Q_θ = F2 l cos θ
    """

    @staticmethod
    def mass_matrix(q, p):
        q = np.asarray(q, dtype=float)
        th = q[..., 1]
        m1, m2, l = (np.asarray(p[k], dtype=float) for k in ("m1", "m2", "l"))
        shape = np.broadcast_shapes(th.shape, m1.shape, m2.shape, l.shape)
        M = np.empty(shape + (2, 2))
        M[..., 0, 0] = m1 + m2
        M[..., 0, 1] = M[..., 1, 0] = m2 * l / 2 * np.cos(th)
        M[..., 1, 1] = m2 * l**2 / 3
        return M

    @staticmethod
    def generalized_forces(q, qd, p, u):
        q, qd, u = (np.asarray(a, dtype=float) for a in (q, qd, u))
        F1, F2 = u[..., 0], u[..., 1]
        Qx = F1 - p["b"] * qd[..., 0] + F2
        Qth = F2 * p["l"] * np.cos(q[..., 1])
        return np.stack(np.broadcast_arrays(Qx, Qth), axis=-1)

    @classmethod
    def forcing(cls, q, qd, p, u):
        """Right-hand side f of M q̈ = f."""
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        x, th, thd = q[..., 0], q[..., 1], qd[..., 1]
        m2, l, k, g = p["m2"], p["l"], p["k"], p["g"]
        Q = cls.generalized_forces(q, qd, p, u)
        fx = Q[..., 0] - k * x + m2 * (l / 2) * thd**2 * np.sin(th)
        fth = Q[..., 1] - m2 * g * (l / 2) * np.sin(th)
        return np.stack(np.broadcast_arrays(fx, fth), axis=-1)

    @classmethod
    def accelerations(cls, q, qd, p, u):
        M = cls.mass_matrix(q, p)
        f = cls.forcing(q, qd, p, u)
        return np.linalg.solve(M, f[..., None])[..., 0]

    @staticmethod
    def energy(q, qd, p):
        """T + V by hand: T = ½(m1+m2)ẋ² + ½ m2 l ẋ θ̇ cos θ + ½ (m2 l²/3) θ̇², V = ½ k x² + m2 g (l/2)(1 − cos θ)."""
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        x, th, xd, thd = q[..., 0], q[..., 1], qd[..., 0], qd[..., 1]
        m1, m2, k, l, g = p["m1"], p["m2"], p["k"], p["l"], p["g"]
        T = 0.5 * (m1 + m2) * xd**2 + 0.5 * m2 * l * xd * thd * np.cos(th) + 0.5 * (m2 * l**2 / 3) * thd**2
        V = 0.5 * k * x**2 + m2 * g * (l / 2) * (1 - np.cos(th))
        return T + V

    @staticmethod
    def ode(p, F1=None, F2=None):
        """Scalar first-order right-hand side ``f(t, y)`` for solve_ivp; F1, F2 are callables of t."""
        m1, m2, k, b, l, g = (float(p[n]) for n in PARAM_NAMES)
        a = m1 + m2
        d = m2 * l * l / 3

        def f(t, y):
            x, th, xd, thd = y
            s, c = math.sin(th), math.cos(th)
            u1 = 0.0 if F1 is None else float(F1(t))
            u2 = 0.0 if F2 is None else float(F2(t))
            off = m2 * l / 2 * c
            r1 = u1 - b * xd + u2 - k * x + m2 * l / 2 * thd * thd * s
            r2 = u2 * l * c - m2 * g * l / 2 * s
            det = a * d - off * off
            return [xd, thd, (d * r1 - off * r2) / det, (a * r2 - off * r1) / det]

        return f


def piecewise_ivp(fun, ts, y0, rtol=1e-12, atol=1e-12, method="DOP853"):
    """Integrate with solve_ivp restarting at every sample time (inputs may kink/jump there).

    ``fun(t, y, i)`` receives the index ``i`` of the current interval ``[ts[i], ts[i+1]]``.
    Returns the states at ``ts``, shape ``(len(ts), len(y0))``.
    """
    ts = np.asarray(ts, dtype=float)
    ys = np.empty((ts.size, len(y0)))
    ys[0] = y0
    for i in range(ts.size - 1):
        sol = solve_ivp(lambda t, y, i=i: fun(t, y, i), (ts[i], ts[i + 1]), ys[i], method=method, rtol=rtol, atol=atol)
        assert sol.success, sol.message
        ys[i + 1] = sol.y[:, -1]
    return ys


def smooth_ivp(fun, ts, y0, rtol=1e-12, atol=1e-12, method="DOP853"):
    """One tight solve_ivp over the whole horizon, dense output sampled at ``ts`` (smooth fields)."""
    ts = np.asarray(ts, dtype=float)
    sol = solve_ivp(fun, (ts[0], ts[-1]), np.asarray(y0, dtype=float), method=method, t_eval=ts, rtol=rtol, atol=atol)
    assert sol.success, sol.message
    return sol.y.T


@pytest.fixture(scope="session")
def cart():
    """The flagship model, shared by every module so jit caches keyed on the system are reused."""
    return jaxlag.models.cart_pendulum()


@pytest.fixture(scope="session")
def pend():
    """The damped pendulum (1 DOF), shared across modules for the same reason as ``cart``."""
    return jaxlag.models.damped_pendulum()


@pytest.fixture(scope="session")
def closed_form():
    return CartClosedForm


@pytest.fixture(scope="session")
def ivp():
    """Independent scipy integrators: ``ivp.piecewise(fun(t, y, i), ts, y0)`` and ``ivp.smooth(fun, ts, y0)``."""

    class _IVP:
        piecewise = staticmethod(piecewise_ivp)
        smooth = staticmethod(smooth_ivp)

    return _IVP


# ---------------------------------------------------------------------------------------------- scheduling
#: Seconds the slow tests take, single process on a quiet machine (estimates from ``--durations=0``; only the
#: relative figures matter): ``{node id prefix: seconds for all the tests under it}``. A test under a prefix
#: weighs its share of the longest matching prefix; any other test DEFAULT_S. The weights only order the
#: work units (longest first); a stale figure costs balance, never correctness.
WEIGHTS_S: dict[str, float] = {
    "tests/test_notebooks.py::test_notebook_builds_from_its_script_and_executes": 160.0,
    "tests/test_simulate.py": 180.0,
    "tests/test_gd.py::test_gd_reaches_the_lm_optimum": 130.0,
    "tests/test_gd.py": 150.0,
    "tests/test_docs.py::test_site": 30.0,
    "tests/test_docs.py::test_api": 1.0,
    "tests/test_docs.py::test_notebooks": 1.0,
    "tests/test_docs.py::test_doctests": 60.0,
    "tests/test_readme.py::test_python_blocks_run_as_pasted": 25.0,
    "tests/test_casadi.py::test_jit_build": 32.0,
    "tests/test_casadi.py": 90.0,
    "tests/test_sensitivity.py": 60.0,
    "tests/test_xla_options.py": 25.0,
    "tests/test_fit.py": 80.0,
    "tests/test_honest.py": 60.0,
    "tests/test_real_rigs.py": 80.0,
    "tests/test_cli.py": 60.0,
    "tests/test_batch.py": 60.0,
    "tests/test_compile_cache.py": 30.0,
    # session 8's modules (estimates from single-process runs on a loaded machine, divided by the load)
    "tests/test_bodies.py": 100.0,
    "tests/test_compile_scaling.py": 45.0,
    "tests/test_constraints.py": 50.0,
    "tests/test_urdf.py": 40.0,
    "tests/test_distributed.py": 40.0,
    "tests/test_fastmath.py": 40.0,
    "tests/test_dfki_urdf.py": 35.0,
    "tests/test_bench_cli.py": 60.0,
    "tests/test_base_parameters.py": 25.0,
    "tests/test_inertia.py": 25.0,
    "tests/test_staubli.py": 15.0,
    # session 9's modules (CPU seconds of a -n 2 run at load 4-9, scaled like the others)
    "tests/test_lanes.py": 80.0,
    "tests/test_overhead.py": 25.0,
}
DEFAULT_S = 0.5

#: Modules whose tests are independent and long: their tests are spread over the workers one by one,
#: except that tests sharing a module-scoped fixture (or an ``xdist_group`` mark) stay together.
SPREAD: tuple[str, ...] = (
    "tests/test_notebooks.py",
    "tests/test_gd.py",
    "tests/test_docs.py",
    "tests/test_readme.py",
    "tests/test_casadi.py",
    "tests/test_xla_options.py",
    "tests/test_cli.py",
)


def _shared_fixtures(item) -> list[str]:
    """The module-, class- or package-scoped fixtures ``item`` uses (directly or through other fixtures)."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return []
    return [
        name
        for name in item.fixturenames
        if (defs := info.name2fixturedefs.get(name)) and defs[-1].scope in ("module", "class", "package")
    ]


def _groups(item) -> list[str]:
    return [str(m.args[0] if m.args else m.kwargs.get("name", "default")) for m in item.iter_markers("xdist_group")]


def _work_units(items) -> list[list]:
    """The items in work units, in collection order: a whole module, or in a SPREAD module each set of tests
    connected by shared module fixtures; tests with the same ``xdist_group`` mark are joined in any case."""
    parent: dict[str, str] = {}

    def find(x):
        while parent.setdefault(x, x) != x:
            parent[x] = x = parent[parent[x]]
        return x

    for item in items:
        module = item.nodeid.split("::", 1)[0]
        links = [f"{module}::{f}" for f in _shared_fixtures(item)] if module in SPREAD else [module]
        for link in links + [f"group {g}" for g in _groups(item)]:
            parent[find(item.nodeid)] = find(link)
    units: dict[str, list] = {}
    for item in items:
        units.setdefault(find(item.nodeid), []).append(item)
    return list(units.values())


def pytest_collection_modifyitems(config, items):
    """On an xdist worker with ``--dist loadgroup``: make every work unit of several tests one xdist group and
    order the units longest first (every worker collects the same items, so all of them agree)."""
    if not hasattr(config, "workerinput") or config.getoption("dist", None) != "loadgroup":
        return
    counts = {p: sum(1 for it in items if it.nodeid.startswith(p)) for p in WEIGHTS_S}

    def weight(item):
        best = max((p for p in WEIGHTS_S if item.nodeid.startswith(p)), key=len, default=None)
        return DEFAULT_S if best is None else WEIGHTS_S[best] / counts[best]

    units = _work_units(items)
    for k, unit in enumerate(units):
        if len(unit) > 1:  # xdist names an item's group by all its marks: give every item of the unit the same
            names = {f"unit-{k}"}.union(*(_groups(it) for it in unit))  # no "@" or "]" in a name (xdist)
            for it in unit:
                for name in names.difference(_groups(it)):
                    it.add_marker(pytest.mark.xdist_group(name))
    units.sort(key=lambda unit: -sum(map(weight, unit)))  # stable: equal weights keep collection order
    items[:] = [it for unit in units for it in unit]


def pytest_addoption(parser, pluginmanager):
    """``-p no:xdist`` (one process, as the helpers' instructions run single tests): accept pyproject's
    ``-n``/``--dist`` options and ignore them, instead of failing on unknown arguments."""
    if not pluginmanager.hasplugin("xdist"):
        group = parser.getgroup("xdist", "distributed testing (pytest-xdist is disabled: ignored)")
        # pytest reserves lowercase short options for plugins that use the group's _addoption, as xdist does
        group._addoption("-n", "--numprocesses", dest="ignored_numprocesses", help="ignored without xdist")
        group._addoption("--dist", dest="ignored_dist", help="ignored without xdist")


def pytest_configure(config):
    if not config.pluginmanager.hasplugin("xdist"):  # the mark xdist registers, used by tests/test_gd.py
        config.addinivalue_line("markers", "xdist_group(name): tests that one xdist worker runs (ignored here)")
