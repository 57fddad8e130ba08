"""Benchmark: XLA's float64 ``jnp.sin`` + ``jnp.cos`` against :func:`jaxlag.fastmath.sincos`.

Run ``python -m benchmarks.fastmath [--repeats N]`` (from the repository root, or anywhere once
installed). Every variant is jitted, warmed up, then timed ``N`` times; the table reports the median in ns
per element (per evaluation for the scan rows).

Rows
----
* ``array n=16384``: one call on a float64 array of 16384 elements (throughput; XLA may split the
  loop over the machine's cores).
* ``array n=1``: one call on a 1-element array: dispatch overhead dominates and both are equal.
* ``scan n=1 x4096``: a ``lax.scan`` of 4096 dependent steps, each evaluating sin and cos of one
  scalar, the pattern inside an integrator (latency of a scalar evaluation, no dispatch).
* ``--simulate``: whole :func:`jaxlag.simulate` runs of the double pendulum (RK4, 2000 steps) with
  ``fast_math=False`` and ``fast_math=True`` (the scalarizer's ``FAST_TRIG`` rules), for one
  trajectory and for a ``vmap`` over 64.
"""

from __future__ import annotations

import argparse
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxlag import fastmath  # noqa: E402

SCAN_STEPS = 4096


def jnp_sincos(x):
    return jnp.sin(x), jnp.cos(x)


def _scan_version(sincos):
    def run(x0):
        def step(x, _):
            s, c = sincos(x)
            return x + 1e-3 * (s + c), None

        return jax.lax.scan(step, x0, None, length=SCAN_STEPS)[0]

    return run


def median_seconds(fns, arg, repeats: int, warmup: int = 20, blocks: int = 10) -> list[float]:
    """Median wall time of each jitted ``fn(arg)``; the functions are timed in interleaved blocks so
    that a noisy machine (other processes on the 2 cores) affects them alike."""
    fns = [jax.jit(f) for f in fns]
    for f in fns:
        for _ in range(warmup):
            jax.block_until_ready(f(arg))
    samples: list[list[float]] = [[] for _ in fns]
    per_block = max(1, repeats // blocks)
    for _ in range(blocks):
        for f, out in zip(fns, samples, strict=True):
            for _ in range(per_block):
                t0 = time.perf_counter()
                jax.block_until_ready(f(arg))
                out.append(time.perf_counter() - t0)
    return [float(np.median(t)) for t in samples]


def _simulation_rows(repeats: int):
    """Whole simulations: double pendulum, RK4, 2000 steps, one trajectory and a vmap of 64."""
    from jaxlag import models, simulate

    system = models.double_pendulum()
    params, ts = system.defaults, jnp.linspace(0.0, 2.0, 2001)

    def one(fast):
        return lambda q0: simulate(system, params, q0, jnp.zeros(2), ts, fast_math=fast).q

    q0 = jnp.array([0.6, -0.4])
    batch = q0 + 0.01 * jnp.arange(64.0)[:, None]
    steps = ts.size - 1
    return [
        ("simulate 1 trajectory (per step)", one(False), one(True), q0, steps),
        ("simulate vmap 64 (per step and trajectory)", jax.vmap(one(False)), jax.vmap(one(True)), batch, steps * 64),
    ], max(5, repeats // 50)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=500)
    parser.add_argument(
        "--simulate", action="store_true", help="also time whole jaxlag simulations with fast_math=False and True"
    )
    args = parser.parse_args(argv)

    rng = np.random.default_rng(0)
    big = jnp.asarray(rng.uniform(-10.0, 10.0, 16384))
    one = jnp.asarray(rng.uniform(-10.0, 10.0, 1))
    scalar = jnp.asarray(0.3)

    rows = [
        ("array n=16384", jnp_sincos, fastmath.sincos, big, big.size),
        ("array n=1", jnp_sincos, fastmath.sincos, one, one.size),
        ("scan n=1 x4096", _scan_version(jnp_sincos), _scan_version(fastmath.sincos), scalar, SCAN_STEPS),
    ]
    # correctness guard: the fast path must agree with XLA to an ulp
    s_ref, c_ref = jax.jit(jnp_sincos)(big)
    s_new, c_new = jax.jit(fastmath.sincos)(big)
    err = max(float(jnp.max(jnp.abs(s_new - s_ref))), float(jnp.max(jnp.abs(c_new - c_ref))))
    assert err <= 2.3e-16, err

    print(
        f"jax {jax.__version__}, {os.cpu_count()} CPU(s), backend {jax.default_backend()}, "
        f"median of {args.repeats} runs after warm-up\n"
    )
    print("| case | jnp.sin + jnp.cos (ns/elem) | fastmath.sincos (ns/elem) | speed-up |")
    print("| --- | ---: | ---: | ---: |")
    for name, ref, fast, x, n in rows:
        t_ref, t_fast = (t / n * 1e9 for t in median_seconds([ref, fast], x, args.repeats))
        print(f"| {name} | {t_ref:.2f} | {t_fast:.2f} | {t_ref / t_fast:.2f}x |", flush=True)
    if args.simulate:
        sim_rows, reps = _simulation_rows(args.repeats)
        print("\n| simulation (double pendulum, RK4) | fast_math=False (ns) | fast_math=True (ns) | speed-up |")
        print("| --- | ---: | ---: | ---: |")
        for name, ref, fast, x, n in sim_rows:
            t_ref, t_fast = (t / n * 1e9 for t in median_seconds([ref, fast], x, reps, warmup=2, blocks=5))
            print(f"| {name} | {t_ref:.1f} | {t_fast:.1f} | {t_ref / t_fast:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
