"""identification.fit_batch: equals a loop of fit, isolates bad elements, calibrated intervals, two devices.

Every batch here has 8 elements of one 5 s / 50 Hz record with the initial state estimated, so all
fit_batch calls share one compiled program, and the individual fits share the program of test_fit.py
(same session-wide ``cart`` from tests/conftest.py, same shapes). The Monte-Carlo calibration therefore
runs as 25 batches of 8 (5 s records rather than 4 s, to reuse that program).

Rank promotion: strict (conftest's 'raise' policy), like the rest of the suite.
"""

import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

import identification as idf
import jaxlag

jax.config.update("jax_enable_x64", True)

TRUTH = dict(jaxlag.models.cart_pendulum().defaults)
FREE = ("m1", "m2", "k", "b")
GUESS = {"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21}
FIXED = {"l": 0.8, "g": 9.81}
DURATION, RATE, SIGMA = 5.0, 50.0, 1e-3
B = 8
SEEDS = tuple(range(500, 500 + B))
MC_BATCHES = 25  # 25 x 8 = 200 Monte-Carlo data sets
DEVICE_SEEDS = SEEDS[:5]  # 5 elements on 2 devices: one padding element


def synth(cart, seed):
    return idf.synthetic_experiment(cart, TRUTH, duration=DURATION, rate=RATE, noise=SIGMA, seed=seed, substeps=1)


_DEVICE_SCRIPT = textwrap.dedent("""
    import json, sys
    import jax
    import identification as idf
    import jaxlag
    cart = jaxlag.models.cart_pendulum()
    truth = dict(cart.defaults)
    seeds = json.loads(sys.argv[1])
    data = [idf.synthetic_experiment(cart, truth, duration={duration}, rate={rate}, noise={sigma}, seed=s,
                                     substeps=1) for s in seeds]
    res = idf.fit_batch(cart, data, guess={guess!r}, fixed={fixed!r})
    print("RESULT" + json.dumps({{
        "device_count": jax.device_count(),
        "devices": res.settings["devices"],
        "chunk": res.settings["chunk"],
        "params": {{k: v.tolist() for k, v in res.params.items()}},
        "converged": res.converged.tolist(),
        "n": len(res),
    }}))
""").format(duration=DURATION, rate=RATE, sigma=SIGMA, guess=GUESS, fixed=FIXED)


@pytest.fixture(scope="module")
def two_device_run():
    """Started first and run in the background while the other tests of this module run."""
    env = {
        **os.environ,
        "XLA_FLAGS": (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip(),
    }
    proc = subprocess.Popen(
        [sys.executable, "-c", _DEVICE_SCRIPT, json.dumps(list(DEVICE_SEEDS))],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    yield proc
    if proc.poll() is None:
        proc.kill()
        proc.communicate()


@pytest.fixture(scope="module")
def noisy_batch(cart, two_device_run):
    return [synth(cart, seed) for seed in SEEDS]


@pytest.fixture(scope="module")
def batch_fit(cart, noisy_batch):
    return idf.fit_batch(cart, noisy_batch, guess=GUESS, fixed=FIXED)


@pytest.fixture(scope="module")
def loop_fits(cart, noisy_batch):
    return [idf.fit(cart, e, guess=GUESS, fixed=FIXED) for e in noisy_batch]


def test_batch_equals_loop_of_fit(batch_fit, loop_fits):
    res = batch_fit
    assert len(res) == B and res.free == FREE
    assert res.settings["devices"] == 1
    problems = []
    for i, single in enumerate(loop_fits):
        for k in FREE:
            rel = abs(res.params[k][i] / single.params[k] - 1.0)
            if not rel <= 1e-10:
                problems.append(f"element {i} {k}: rel diff {rel:.2e}")
            np.testing.assert_allclose(res.stderr[k][i], single.stderr[k], rtol=1e-6, err_msg=f"element {i} {k}")
            np.testing.assert_allclose(res.ci95[k][i], single.ci95[k], rtol=1e-6, err_msg=f"element {i} {k}")
        if bool(res.converged[i]) != single.converged:
            problems.append(f"element {i}: converged {bool(res.converged[i])} vs {single.converged}")
        assert bool(res.identifiable[i]) == single.identifiable
        np.testing.assert_allclose(res.cost[i], single.cost, rtol=1e-8)
    assert np.all(res.converged)
    assert not problems, "fit_batch differs from a loop of fit: " + "; ".join(problems)


def test_chunking_and_one_vmap_agree(cart, noisy_batch, batch_fit):
    """Chunks with a remainder (5 elements, chunks of 3) and one vmap of the batch (chunk=0, autodiff
    sensitivities, so the XLA kernel) give the default (the kernel's default chunk, variational) results."""
    from identification.batch import DEFAULT_CHUNK

    kernel = batch_fit.settings["kernel"]
    assert batch_fit.settings["chunk"] == DEFAULT_CHUNK[kernel] and batch_fit.settings["sensitivity"] == "variational"
    for kw, n in (({"chunk": 3, "workers": 2}, 5), ({"chunk": 0, "workers": 1}, B)):
        res = idf.fit_batch(cart, noisy_batch[:n], guess=GUESS, fixed=FIXED, **kw)
        assert res.settings["chunk"] == kw["chunk"]
        # 5 elements in chunks of 3 on 2 worker threads: two concurrent parts of 3 (one padding element)
        assert res.settings["workers"] == kw["workers"]
        assert res.settings["sensitivity"] == ("variational" if kw["chunk"] else "autodiff")
        for k in FREE:
            np.testing.assert_allclose(res.params[k], batch_fit.params[k][:n], rtol=1e-10, err_msg=f"{kw} {k}")
        assert np.array_equal(res.converged, batch_fit.converged[:n])
    with pytest.raises(ValueError, match="chunk must be a non-negative integer"):
        idf.fit_batch(cart, noisy_batch, guess=GUESS, fixed=FIXED, chunk=-1)
    with pytest.raises(ValueError, match="workers must be a positive integer"):
        idf.fit_batch(cart, noisy_batch, guess=GUESS, fixed=FIXED, workers=0)


def test_batched_program_has_no_custom_calls(cart, noisy_batch, batch_fit):
    """Vmapped LAPACK kernels split their batch over XLA's thread pool and block a pool thread, so two
    batched programs running at once (worker threads, devices) deadlock. The batched fit must have none:
    its LM solves and Jacobian reductions are jax.numpy (jaxlag.linalg). The one custom call allowed is the
    generated C kernel's (``kernel="c"``), which runs on the calling thread."""
    import dataclasses
    import re

    from identification._program import compile_cached, compile_count, compiled_fit
    from identification.problem import prepare

    problem, _, fixed_v, data, z0 = prepare(cart, [noisy_batch[0]], guess=GUESS, fixed=FIXED, host=True)
    kernel = batch_fit.settings["kernel"]
    problem = dataclasses.replace(problem, step_jacobians="c" if kernel == "c" else "fused")  # as fit_batch does
    settings = batch_fit.settings
    prog = compiled_fit(problem, idf.LevenbergMarquardt(), False, False, True, settings["chunk"], 1)
    stack = lambda a: jax.numpy.asarray(np.stack([a] * (B // settings["workers"])))
    count = compile_count()
    compiled, _ = compile_cached(
        prog, stack(z0), jax.tree_util.tree_map(stack, data), {k: jax.numpy.asarray(v) for k, v in fixed_v.items()}
    )
    assert compile_count() == count, "expected the program fit_batch compiled for this batch (cached)"
    assert batch_fit.settings["options"]["linear_solver"] is None  # the engine's choice: jnp in a batch
    targets = set(re.findall(r'custom_call_target="([^"]+)"', compiled.as_text()))
    assert targets == ({"jaxlag_lane_call"} if kernel == "c" else set()), targets


def test_batch_estimates_are_sensible(batch_fit):
    for k in FREE:
        err = np.abs(batch_fit.params[k] - TRUTH[k])
        assert np.all(err <= 4 * batch_fit.stderr[k]), (k, err, batch_fit.stderr[k])


def test_bad_element_is_isolated(cart, noisy_batch, batch_fit):
    """Element 3 starts from k = 1e9 (RK4 at 50 Hz is unstable for ω·dt ≈ 500): its simulation is not finite,
    it must fail on its own, and the other seven must give exactly what they give in the all-good batch."""
    bad = 3
    guess = {k: np.full(B, v) for k, v in GUESS.items()}
    guess["k"][bad] = 1e9
    guess["b"][bad] = 1e-9
    from identification._program import compile_count

    count = compile_count()
    res = idf.fit_batch(cart, noisy_batch, guess=guess, fixed=FIXED)
    assert compile_count() == count, "a new guess must not need a new program"
    assert not res.converged[bad]
    assert int(res.status[bad]) == 6, res.reasons[bad]
    assert "not finite" in res.reasons[bad]
    single_bad = idf.fit(cart, noisy_batch[bad], guess={k: float(v[bad]) for k, v in guess.items()}, fixed=FIXED)
    assert single_bad.status == 6 and not single_bad.converged
    for i in range(B):
        if i == bad:
            continue
        assert res.converged[i] and int(res.status[i]) == int(batch_fit.status[i])
        assert int(res.iterations[i]) == int(batch_fit.iterations[i])
        for k in FREE:
            np.testing.assert_allclose(res.params[k][i], batch_fit.params[k][i], rtol=1e-13, err_msg=f"element {i} {k}")
            np.testing.assert_allclose(res.stderr[k][i], batch_fit.stderr[k][i], rtol=1e-10)


def test_ci_coverage_monte_carlo(cart):
    """Empirical coverage of the 95 % intervals over 200 noisy data sets must be in [0.90, 0.99]."""
    hits = {k: 0 for k in FREE}
    n = 0
    estimates = {k: [] for k in FREE}
    for j in range(MC_BATCHES):
        data = [synth(cart, 10_000 + B * j + i) for i in range(B)]
        res = idf.fit_batch(cart, data, guess=GUESS, fixed=FIXED)
        assert np.all(res.converged), res.reasons
        for k in FREE:
            lo, hi = res.ci95[k][:, 0], res.ci95[k][:, 1]
            hits[k] += int(np.sum((lo < TRUTH[k]) & (TRUTH[k] < hi)))
            estimates[k].append(res.params[k])
        n += len(res)
    assert n >= 200
    coverage = {k: hits[k] / n for k in FREE}
    for k in FREE:
        assert 0.90 <= coverage[k] <= 0.99, coverage
    # the estimator is unbiased to within its Monte-Carlo error
    for k in FREE:
        e = np.concatenate(estimates[k])
        assert abs(e.mean() - TRUTH[k]) < 4 * e.std(ddof=1) / np.sqrt(n), (k, e.mean(), e.std())


def test_two_devices_equal_single_device(batch_fit, two_device_run):
    """fit_batch sharded over 2 (forced host) devices, 5 elements padded to 6, equals the single-device
    fit_batch of this process (whose first 5 elements are the same data sets)."""
    out, err = two_device_run.communicate(timeout=600)
    assert two_device_run.returncode == 0, err[-3000:]
    line = [ln for ln in out.splitlines() if ln.startswith("RESULT")]
    assert line, out[-2000:] + err[-2000:]
    got = json.loads(line[-1][len("RESULT") :])
    assert got["device_count"] == 2
    assert got["devices"] == 2
    assert got["chunk"] == batch_fit.settings["chunk"]  # each device fits its shard in chunks (shard_map of lax.map)
    assert jax.device_count() == 1 and batch_fit.settings["devices"] == 1
    assert got["n"] == len(DEVICE_SEEDS)
    for i in range(len(DEVICE_SEEDS)):
        assert got["converged"][i] == bool(batch_fit.converged[i])
        for k in FREE:
            np.testing.assert_allclose(
                got["params"][k][i], batch_fit.params[k][i], rtol=1e-10, err_msg=f"element {i} {k}"
            )


def test_use_cpu_devices_in_a_fresh_process():
    """jaxlag.use_cpu_devices exposes the requested CPU devices, and refuses to change them later."""
    script = (
        "import jax, jax.numpy as jnp, jaxlag\n"
        "assert jaxlag.use_cpu_devices(2) == 2\n"
        "assert jax.device_count() == 2, jax.devices()\n"
        "jnp.ones(3).block_until_ready()\n"
        "assert jaxlag.use_cpu_devices(2) == 2\n"
        "try:\n    jaxlag.use_cpu_devices(1)\nexcept RuntimeError as e:\n    print('refused:', e)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "refused: JAX is already initialised with 2 CPU device(s)" in out.stdout
