"""Benchmark: XLA's float64 ``jnp.sin`` + ``jnp.cos`` against :func:`jaxlag.fastmath.sincos`.

Run ``python benchmarks/fastmath.py [--repeats N]``. Every variant is jitted, warmed up, then timed
``N`` times; the table reports the median in ns per element (per evaluation for the scan rows).

Rows
----
* ``array n=16384``: one call on a float64 array of 16384 elements (throughput; XLA may split the
  loop over the machine's cores).
* ``array n=1``: one call on a 1-element array: dispatch overhead dominates and both are equal.
* ``scan n=1 x4096``: a ``lax.scan`` of 4096 dependent steps, each evaluating sin and cos of one
  scalar, the pattern inside an integrator (latency of a scalar evaluation, no dispatch).
* ``fast_math(jnp) n=16384``: :func:`jaxlag.trace.fast_math` applied to the ``jnp`` version, which must
  cost the same as calling ``fastmath`` directly.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from jaxlag import fastmath  # noqa: E402
from jaxlag.trace import fast_math  # noqa: E402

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


def median_seconds(fn, arg, repeats: int, warmup: int = 20) -> float:
    fn = jax.jit(fn)
    for _ in range(warmup):
        jax.block_until_ready(fn(arg))
    times = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(arg))
        times[i] = time.perf_counter() - t0
    return float(np.median(times))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=500)
    args = parser.parse_args(argv)

    rng = np.random.default_rng(0)
    big = jnp.asarray(rng.uniform(-10.0, 10.0, 16384))
    one = jnp.asarray(rng.uniform(-10.0, 10.0, 1))
    scalar = jnp.asarray(0.3)

    rows = [
        ("array n=16384", jnp_sincos, fastmath.sincos, big, big.size),
        ("array n=1", jnp_sincos, fastmath.sincos, one, one.size),
        ("scan n=1 x4096", _scan_version(jnp_sincos), _scan_version(fastmath.sincos), scalar, SCAN_STEPS),
        ("fast_math(jnp) n=16384", jnp_sincos, fast_math(jnp_sincos), big, big.size),
    ]
    # correctness guard: the fast path must agree with XLA to an ulp
    s_ref, c_ref = jax.jit(jnp_sincos)(big)
    s_new, c_new = jax.jit(fastmath.sincos)(big)
    err = max(float(jnp.max(jnp.abs(s_new - s_ref))), float(jnp.max(jnp.abs(c_new - c_ref))))
    assert err <= 2.3e-16, err

    print(f"jax {jax.__version__}, {os.cpu_count()} CPU(s), backend {jax.default_backend()}, "
          f"median of {args.repeats} runs after warm-up\n")
    print("| case | jnp.sin + jnp.cos (ns/elem) | fastmath.sincos (ns/elem) | speed-up |")
    print("| --- | ---: | ---: | ---: |")
    for name, ref, fast, x, n in rows:
        t_ref = median_seconds(ref, x, args.repeats) / n * 1e9
        t_fast = median_seconds(fast, x, args.repeats) / n * 1e9
        print(f"| {name} | {t_ref:.2f} | {t_fast:.2f} | {t_ref / t_fast:.2f}x |")


if __name__ == "__main__":
    main()
