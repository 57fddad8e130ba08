"""The host work around a compiled fit: what a warm ``identification.fit`` call does beside its program.

Counted, not timed: a warm fit compiles nothing and reads its outputs back in one explicit transfer (no
implicit device-to-host copy); the reported ``run_s`` holds the call's preparation, program and analysis.
The initial-state guesses keep their values bit for bit (``_powers`` is the power ufunc; a node's guess does
not depend on the other nodes, which the memo relies on), the memo follows the data, and the plausibility
check's first look (a subset of the nodes) gives the full check's verdict.
"""

from __future__ import annotations

import time

import jax
import numpy as np
import pytest

import identification as idf
import jaxlag
from identification import problem as P
from identification._program import compile_count
from identification.result import _implausible_initial_states

GUESS = {"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21}
FIXED = {"l": 0.8, "g": 9.81}


@pytest.fixture(scope="module")
def cart():
    return jaxlag.models.cart_pendulum()


@pytest.fixture(scope="module")
def exps(cart):
    return [
        idf.synthetic_experiment(cart, cart.defaults, duration=2.0, rate=50.0, noise=1e-3, seed=s) for s in range(3)
    ]


@pytest.fixture(scope="module")
def warm(cart, exps):
    """A first (compiling) fit, so the tests below see warm calls."""
    return idf.fit(cart, exps[0], guess=GUESS, fixed=FIXED)


def test_warm_fit_compiles_nothing_and_transfers_once(cart, exps, warm, monkeypatch):
    calls = []
    real = jax.device_get
    monkeypatch.setattr(jax, "device_get", lambda x: calls.append(1) or real(x))
    n = compile_count()
    # an implicit device-to-host copy (np.asarray / float of a device array) raises under this guard;
    # the one explicit jax.device_get of every output is allowed
    with jax.transfer_guard_device_to_host("disallow"):
        res = idf.fit(cart, exps[1], guess=GUESS, fixed=FIXED)
    assert compile_count() == n, "a warm fit of the same shapes must reuse the compiled program"
    assert len(calls) == 1, f"expected one device_get of the outputs, got {len(calls)}"
    assert res.converged and res.timings["compile_s"] < 0.05


def test_fit_run_s_holds_the_whole_call(cart, exps, warm):
    t0 = time.perf_counter()
    res = idf.fit(cart, exps[2], guess=GUESS, fixed=FIXED)
    wall = time.perf_counter() - t0
    tm = res.timings
    assert set(tm) >= {"compile_s", "run_s", "prepare_s", "program_s", "analysis_s"}
    assert min(tm["prepare_s"], tm["program_s"], tm["analysis_s"]) > 0
    # run_s holds preparation, program, analysis and packaging; nothing but the option parsing is outside
    assert tm["run_s"] >= tm["prepare_s"] + tm["program_s"] + tm["analysis_s"]
    assert tm["run_s"] + tm["compile_s"] <= wall
    assert wall - tm["run_s"] - tm["compile_s"] < 0.2 * wall + 2e-3


def test_fit_batch_run_s_includes_the_per_element_preparation(cart, exps):
    res = idf.fit_batch(cart, exps[:2], guess=GUESS, fixed=FIXED, method=idf.LevenbergMarquardt(max_iter=20))
    tm = res.timings
    assert tm["prepare_s"] > 0 and tm["program_s"] > 0
    assert tm["run_s"] >= tm["prepare_s"] + tm["program_s"]


def test_powers_are_the_power_ufunc_bit_for_bit():
    rng = np.random.default_rng(0)
    tt = rng.standard_normal((17, 23)) * 10.0 ** rng.uniform(-6, 2, (17, 23))
    tt[0, :5] = 0.0
    for deg in (0, 1, 2):
        ref = tt[..., None] ** np.arange(deg, -1, -1)[None, None, :]
        got = P._powers(tt, deg)
        assert got.flags.c_contiguous and got.shape == ref.shape
        assert np.array_equal(got, ref)


def test_local_fits_match_polyfit(cart, exps):
    """Each node's local quadratic is numpy.polyfit of its window (an independent reference)."""
    a = exps[0].arrays(cart)
    t, y = a["t"], a["y"]
    N, w = t.shape[0], 9
    nodes = np.array([0, 3, N // 2, N - 1])
    coef, _ = P._local_fits(t, y, nodes, w, N)
    for i, k in enumerate(nodes):
        lo = max(0, min(k - w // 2, N - w))
        for j in range(y.shape[1]):
            ref = np.polyfit(t[lo : lo + w] - t[k], y[lo : lo + w, j], 2)
            np.testing.assert_allclose(coef[i, j], ref, rtol=1e-9, atol=1e-12)


def test_a_node_guess_does_not_depend_on_the_other_nodes(cart, exps):
    for noise, e in ((1e-3, exps[0]), (0.05, None)):
        e = e or idf.synthetic_experiment(cart, cart.defaults, duration=2.0, rate=50.0, noise=noise, seed=7)
        a = e.arrays(cart)
        nodes = P.range_nodes(a["t"].shape[0])
        together = P.initial_state_guesses(a, cart.n, nodes)
        for i in (0, 5, len(nodes) - 1):
            assert np.array_equal(P.initial_state_guesses(a, cart.n, [nodes[i]])[0], together[i])


def test_cached_guesses_follow_the_data(cart, exps):
    a = {k: np.array(v) if isinstance(v, np.ndarray) else v for k, v in exps[1].arrays(cart).items()}
    nodes = [0, 10, 40]
    g1 = P.cached_guesses(a, cart.n, nodes)
    assert np.array_equal(g1, P.initial_state_guesses(a, cart.n, nodes))
    assert np.array_equal(P.cached_guesses(a, cart.n, nodes[::-1]), g1[::-1])  # from the memo, any order
    a["y"] += 0.25  # the same arrays, changed in place: a new key, never the stale guess
    g2 = P.cached_guesses(a, cart.n, nodes)
    assert np.array_equal(g2, P.initial_state_guesses(a, cart.n, nodes))
    assert not np.array_equal(g1, g2)
    np.testing.assert_allclose(g2[:, :2], g1[:, :2] + 0.25, atol=1e-9)  # both positions observed: shifted values
    for _ in range(P.GUESS_CACHE_SIZE + 3):  # bounded
        a["y"] += 1.0
        P.cached_guesses(a, cart.n, [0])
    assert len(P._GUESSES) <= P.GUESS_CACHE_SIZE


def test_plausibility_first_look_gives_the_full_verdict(cart):
    """The strided node set's range lies inside the full one, so the early exit never changes a verdict."""
    e = idf.synthetic_experiment(cart, cart.defaults, duration=4.0, rate=50.0, noise=0.02, seed=3)
    a = e.arrays(cart)
    lo_s, hi_s = P.state_ranges(a, cart.n, stride=P.RANGE_STRIDE)
    lo, hi = P.state_ranges(a, cart.n)
    fin = np.isfinite(lo)
    assert np.array_equal(fin, np.isfinite(lo_s))
    assert np.all(lo[fin] <= lo_s[fin]) and np.all(hi_s[fin] <= hi[fin])
    prob = P.prepare(cart, [e], guess=GUESS, fixed=FIXED).problem.single_shooting()
    span = hi - lo
    for x in (
        np.array([0.05, 0.2, 0.0, 0.0]),
        np.where(fin, hi + 0.45 * span, 0.0),  # inside the full tolerance, maybe outside the subset's
        np.where(fin, hi + 0.55 * span, 0.0),  # outside
        np.array([0.05, 0.2, np.nan, 0.0]),
    ):
        full = [k for k in range(4) if fin[k] and not (lo[k] - 0.5 * span[k] <= x[k] <= hi[k] + 0.5 * span[k])]
        notes = _implausible_initial_states(prob, [e], [x])
        assert bool(notes) == bool(full), (x, notes)


def test_batched_initial_state_guesses_equal_one_by_one(cart):
    """fit_batch guesses every element's initial state in one pass: the same values as one call per element."""
    es = [
        idf.synthetic_experiment(cart, cart.defaults, duration=2.0, rate=50.0, noise=nz, seed=s)
        for s, nz in enumerate((0.0, 1e-3, 0.05, 1e-3))
    ]
    arrs = [e.arrays(cart) for e in es]
    got = P.initial_state_guesses_batch(arrs, cart.n)
    ref = np.stack([P.initial_state_guesses(a, cart.n, [0])[0] for a in arrs])
    assert np.array_equal(got, ref)
    assert np.array_equal(P.batch_x0_guesses(cart, es), ref)
    # and prepare with the batched guess starts where it would have started on its own
    own = P.prepare(cart, [es[2]], guess=GUESS, fixed=FIXED, host=True)
    given = P.prepare(cart, [es[2]], guess=GUESS, fixed=FIXED, host=True, x0_guesses=[got[2]])
    assert np.array_equal(own.z0, given.z0)
    # where the batched pass does not apply: None (prepare guesses each element)
    short = idf.synthetic_experiment(cart, cart.defaults, duration=1.0, rate=50.0, noise=1e-3, seed=9)
    assert P.batch_x0_guesses(cart, [es[0], short]) is None
    assert P.batch_x0_guesses(cart, es, idf.MultipleShooting(segments=2)) is None
    assert P.batch_x0_guesses(cart, es, estimate_initial_state=False) is None
