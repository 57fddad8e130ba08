"""jaxlag's XLA:CPU backend option (``jaxlag.XLA_CPU_BACKEND_OPTIONS``): applied at import, before JAX
starts its backend, it compiles a time loop (here 16 kB per iteration, above XLA's 1 kB default) as
one function; the opt-out leaves ``XLA_FLAGS`` alone. Each case runs in a new process, since XLA
reads ``XLA_FLAGS`` once."""

import json
import os
import subprocess
import sys

import jaxlag

PROBE = r"""
import json, os, jaxlag, jax, jax.numpy as jnp
if os.environ.get("PROBE_DEVICES"):
    jaxlag.use_cpu_devices(int(os.environ["PROBE_DEVICES"]))
f = jax.jit(lambda x: jax.lax.fori_loop(0, 100, lambda i, y: jnp.sin(y) + 0.1 * y, x))
text = f.lower(jnp.ones(2000)).compile().as_text()
print(json.dumps({"active": jaxlag.XLA_CPU_OPTIONS_ACTIVE, "flags": os.environ.get("XLA_FLAGS", ""),
                  "small_call": "xla_cpu_small_call" in text, "value": float(f(jnp.ones(2000))[0])}))
"""


def _probe(**env):
    base = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXLAG_XLA_FLAGS")}
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env={**base, **env}, capture_output=True, text=True, timeout=300, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_option_is_active_in_this_process():
    """conftest imports jaxlag before any JAX computation, as the docs ask of users."""
    assert jaxlag.XLA_CPU_OPTIONS_ACTIVE
    for k, v in jaxlag.XLA_CPU_BACKEND_OPTIONS.items():
        assert f"{k}={v}" in os.environ["XLA_FLAGS"]


def test_time_loop_becomes_one_call_and_opt_out_restores_thunks():
    on = _probe()
    off = _probe(JAXLAG_XLA_FLAGS="0")
    merged = _probe(XLA_FLAGS="--xla_backend_extra_options=xla_cpu_use_fusion_emitters")
    assert on["active"] and on["small_call"]
    assert not off["active"] and not off["small_call"] and off["flags"] == ""
    # an existing backend-options list is extended, not replaced
    assert merged["active"] and merged["small_call"]
    assert merged["flags"].count("--xla_backend_extra_options=") == 1
    assert "xla_cpu_use_fusion_emitters," in merged["flags"]
    assert on["value"] == off["value"] == merged["value"]


def test_not_applied_with_several_cpu_devices():
    """Sharded programs hang in XLA's runtime with hoisted loops, so several devices keep thunk loops,
    whether they are asked for by XLA_FLAGS or by jaxlag.use_cpu_devices (which takes the option back)."""
    inherited = "--xla_backend_extra_options=" + ",".join(f"{k}={v}" for k, v in jaxlag.XLA_CPU_BACKEND_OPTIONS.items())
    forced = _probe(XLA_FLAGS="--xla_force_host_platform_device_count=2")
    asked = _probe(PROBE_DEVICES="2")
    # a child process inherits the option from its parent's environment: still taken out
    forced_inherited = _probe(XLA_FLAGS="--xla_force_host_platform_device_count=2 " + inherited)
    asked_inherited = _probe(XLA_FLAGS=inherited, PROBE_DEVICES="2")
    one = _probe(PROBE_DEVICES="1")
    for out in (forced, asked, forced_inherited, asked_inherited):
        assert not out["active"] and not out["small_call"]
        assert "xla_cpu_small_while_loop_byte_threshold" not in out["flags"]
    assert one["active"] and one["small_call"]
