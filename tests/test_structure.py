"""The shape of the identification package: the import graph, the method/shooting/transform objects and
their string aliases, the typed output every engine builds, and the two bugs that configuration by dict
had hidden (both failed on main before the split):

1. ``fit_batch(method="gd" | "adam", shooting="multiple")`` polished with LM on LAPACK's Cholesky, because
   the ``jnp`` solve was chosen only when ``method == "lm"``: a vmapped LAPACK call in a batched program run
   from worker threads, the deadlock DESIGN.md describes;
2. ``Problem.single_shooting()`` rebuilt the problem positionally and dropped ``step_jacobians``.
"""

import ast
import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import identification as idf
import jaxlag
from identification._program import compiled_fit
from identification.methods import as_method, as_shooting
from identification.problem import prepare
from identification.transforms import Bounded, Identity, Log

ROOT = Path(__file__).resolve().parents[1]
GUESS = {"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21}
FIXED = {"l": 0.8, "g": 9.81}


@pytest.fixture(scope="module")
def short(cart):
    return idf.synthetic_experiment(cart, cart.defaults, duration=2.0, rate=50.0, noise=1e-3, seed=4)


# ---------------------------------------------------------------------- the two bugs
def _lowered_batch_text(cart, data, method):
    prep = prepare(cart, [data], guess=GUESS, fixed=FIXED, shooting=idf.MultipleShooting(segments=2))
    problem = dataclasses.replace(prep.problem, step_jacobians="fused")
    prog = compiled_fit(problem, as_method(method, max_iter=3), True, False, True, 2, 1)
    stack = lambda a: jnp.stack([a, a])
    fixed = {k: jnp.asarray(v) for k, v in prep.fixed.items()}
    return prog.lower(stack(prep.z0), jax.tree_util.tree_map(stack, prep.data), fixed).as_text()


@pytest.mark.parametrize("method", ["lm", "gd", "adam"])
def test_batched_multiple_shooting_program_holds_no_lapack_call(cart, short, method):
    """Bug 1: the polish after GD/Adam in fit_batch's program used LAPACK's Cholesky."""
    txt = _lowered_batch_text(cart, short, method).lower()
    assert "lapack" not in txt and "custom_call" not in txt


def test_single_shooting_keeps_every_other_setting(cart, short):
    """Bug 2: single_shooting() dropped step_jacobians (and would drop any field added later)."""
    prep = prepare(
        cart,
        [short],
        guess=GUESS,
        fixed=FIXED,
        shooting=idf.MultipleShooting(segments=3),
        solver=jaxlag.RK4(substeps=2),
        fast_math=True,
        sensitivity="autodiff",
    )
    p = dataclasses.replace(prep.problem, step_jacobians="fused", continuity_weight=3.0)
    ss = p.single_shooting()
    assert all(e.n_segments == 1 for e in ss.experiments)
    for f in dataclasses.fields(p):
        if f.name != "experiments":
            assert getattr(ss, f.name) == getattr(p, f.name), f.name


def test_fit_batch_refuses_a_lapack_linear_solver(cart, short):
    with pytest.raises(ValueError, match="deadlock"):
        idf.fit_batch(cart, [short], guess=GUESS, fixed=FIXED, method=idf.LevenbergMarquardt(linear_solver="lapack"))


# ---------------------------------------------------------------------- the import graph
def _modules(pkg):
    return {
        ".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__"): p
        for p in (ROOT / pkg).rglob("*.py")
    }


def _top_level_imports(name, path, known):
    """(module, imported names) of every module-level import of ``path`` into the packages in ``known``."""
    tree = ast.parse(path.read_text())
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = []
    for node in tree.body:
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            for alias in node.names:
                full = f"{base}.{alias.name}"
                if full in known:  # `from . import module`
                    out.append((full, None))
                elif base in known:
                    out.append((base, alias.name))
        elif isinstance(node, ast.Import):
            out.extend((a.name, None) for a in node.names if a.name in known)
    return out


@pytest.mark.parametrize("pkg", ["identification", "jaxlag"])
def test_no_private_names_cross_modules_and_no_import_cycles(pkg):
    mods = {**_modules("identification"), **_modules("jaxlag")}
    graph = {}
    for name, path in mods.items():
        if not name.startswith(pkg):
            continue
        edges = _top_level_imports(name, path, mods)
        private = [(m, n) for m, n in edges if n is not None and n.startswith("_") and m != name]
        assert not private, f"{name} imports private names {private}"
        graph[name] = {m for m, _ in edges if m.startswith(pkg) and m != pkg and not path.name == "__init__.py"}
    state = {}

    def visit(n, stack):
        state[n] = 1
        for m in graph.get(n, ()):
            assert state.get(m) != 1, f"import cycle: {' -> '.join([*stack, n, m])}"
            if m not in state:
                visit(m, [*stack, n])
        state[n] = 2

    for n in graph:
        if n not in state:
            visit(n, [])


# ---------------------------------------------------------------------- objects and aliases
def test_string_aliases_build_the_same_objects():
    assert as_method("lm") == idf.LevenbergMarquardt()
    assert as_method("gd", {"step_size": 0.5}, 40) == idf.GradientDescent(step_size=0.5, max_iter=40)
    assert as_method("adam", {"learning_rate": 0.2}) == idf.Adam(learning_rate=0.2)
    assert as_method("ipopt", {"print_level": 0}) == idf.Ipopt(options={"print_level": 0})
    assert as_shooting("multiple", segments=4, polish=False) == idf.MultipleShooting(segments=4, polish=False)
    assert as_shooting(None) == idf.SingleShooting()
    assert hash(idf.LevenbergMarquardt(ftol=1e-9)) == hash(idf.LevenbergMarquardt(ftol=1e-9))


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: as_method("gd", {"damping": 1.0}), "'damping' does not apply to method 'gd'"),
        (lambda: as_method("lm", {"learning_rate": 0.1}), "'learning_rate' does not apply to method 'lm'"),
        (lambda: as_method(idf.Adam(), max_iter=5), "give them to the method object"),
        (lambda: as_method("newton"), "unknown method 'newton'"),
        (lambda: as_shooting("single", segments=4), "apply to multiple shooting only"),
        (lambda: as_shooting(idf.MultipleShooting(), polish=False), "give them to the MultipleShooting object"),
        (lambda: idf.LevenbergMarquardt(ftol=-1.0), "ftol must be positive"),
        (lambda: idf.GradientDescent(line_search="wolfe"), "line_search"),
        (lambda: idf.Adam(b1=1.0), r"b1 must lie in \[0, 1\)"),
        (lambda: idf.MultipleShooting(segments=0), "segments must be a positive integer"),
        (lambda: Bounded(1.0, 0.0), "finite lo < hi"),
    ],
)
def test_inapplicable_or_bad_options_are_errors(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_fit_rejects_options_that_do_not_apply(cart, short):
    with pytest.raises(ValueError, match="apply to multiple shooting only"):
        idf.fit(cart, short, guess=GUESS, fixed=FIXED, segments=4)
    with pytest.raises(ValueError, match="substeps does not apply to solver 'dopri5'"):
        idf.fit(cart, short, guess=GUESS, fixed=FIXED, solver="dopri5", substeps=2)
    with pytest.raises(ValueError, match="given beside the solver object"):
        idf.fit(cart, short, guess=GUESS, fixed=FIXED, solver=jaxlag.RK4(), substeps=2)
    with pytest.raises(ValueError, match="does not apply to method 'lm'"):
        idf.fit(cart, short, guess=GUESS, fixed=FIXED, options={"learning_rate": 0.1})


def test_object_and_string_forms_give_the_same_fit(cart, short):
    a = idf.fit(
        cart,
        short,
        guess=GUESS,
        fixed=FIXED,
        method="lm",
        options={"ftol": 1e-11},
        max_iter=50,
        solver="rk4",
        substeps=1,
    )
    b = idf.fit(
        cart,
        short,
        guess=GUESS,
        fixed=FIXED,
        method=idf.LevenbergMarquardt(ftol=1e-11, max_iter=50),
        solver=jaxlag.RK4(substeps=1),
    )
    assert a.params == b.params and a.stderr == b.stderr and a.iterations == b.iterations
    assert a.settings == b.settings


def test_every_method_option_reaches_the_optimizer(cart, short):
    """No option is accepted and ignored: changing one changes the optimizer's path."""
    base = idf.fit(cart, short, guess=GUESS, fixed=FIXED, method=idf.LevenbergMarquardt(max_iter=4))
    damped = idf.fit(cart, short, guess=GUESS, fixed=FIXED, method=idf.LevenbergMarquardt(damping=100.0, max_iter=4))
    assert base.history["damping"][0] != damped.history["damping"][0]
    assert base.params != damped.params
    assert base.iterations == 4 and base.status == int(idf.RESULTS.max_iter)


def test_transform_objects_equal_the_shorthands(cart, short):
    a = idf.fit(cart, short, guess=GUESS, fixed=FIXED, bounds={"b": (0.05, 1.0)})
    b = idf.fit(cart, short, guess=GUESS, fixed=FIXED, transforms={"b": Bounded(0.05, 1.0)})
    assert a.params == b.params and b.settings["transforms"]["b"] == "bounded"
    c = idf.fit(cart, short, guess=GUESS, fixed=FIXED, transforms={"m1": Identity(), "m2": Log()})
    assert c.settings["transforms"] == {"m1": "none", "m2": "log", "k": "log", "b": "log"}
    np.testing.assert_allclose(c.params["m1"], a.params["m1"], rtol=1e-6)
    with pytest.raises(ValueError, match="both bounds= and transforms="):
        idf.fit(cart, short, guess=GUESS, fixed=FIXED, bounds={"b": (0, 1)}, transforms={"b": Log()})


def test_transforms_round_trip_and_differentiate():
    """to_z inverts from_z, and dp_dz is the derivative of from_z (central differences)."""
    z = np.linspace(-3.0, 3.0, 13)
    for t in (Log(), Bounded(-2.0, 5.0), Identity()):
        p = t.from_z(z)
        np.testing.assert_allclose([t.to_z(v) for v in p], z, rtol=1e-12, atol=1e-12)
        h = 1e-6
        np.testing.assert_allclose(t.dp_dz(z), (t.from_z(z + h) - t.from_z(z - h)) / (2 * h), rtol=1e-8)
        np.testing.assert_allclose(np.asarray(t.from_z(jnp.asarray(z))), p, rtol=1e-14)  # XLA vs NumPy exp


# ---------------------------------------------------------------------- results
def test_all_params_feed_the_simulator(cart, short):
    res = idf.fit(cart, short, guess={"m1": 1.4, "k": 28.0}, fixed={"m2": 0.5, "b": 0.3, **FIXED})
    assert set(res.all_params) == set(cart.parameter_names)
    assert res.all_params["m1"] == res.params["m1"] and res.all_params["l"] == 0.8
    x0 = res.initial_states[0]
    traj = jaxlag.simulate(
        system=cart,
        params=res.all_params,
        q0=x0["q0"],
        qd0=x0["qd0"],
        ts=short.t,
        inputs=jaxlag.Signal(
            short.t, np.stack([short.inputs.get(k, np.zeros(short.n_samples)) for k in cart.inputs], axis=1)
        ),
    )
    np.testing.assert_allclose(np.asarray(traj.q[:, 0]), res.predicted[0]["x"], atol=1e-10)
    assert "all_params" in res.to_dict()


def test_status_enum_carries_the_remedy():
    assert idf.RESULTS(5).converged is False and "raise max_iter" in idf.RESULTS(5).message
    assert all(idf.RESULTS(c).converged for c in (1, 2, 3, 4))
    from identification.optimizers import REASONS

    assert REASONS == {int(m): m.message for m in idf.RESULTS}
