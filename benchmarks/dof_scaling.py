"""Compile and run time against the number of degrees of freedom (issue 19, item 6).

``python -m benchmarks.dof_scaling [--quick] [--max-dof 7] [--out PATH]``: for planar N-link pendulum
chains (N = 1 … 7, relative joint angles, a torque at every joint; :func:`chain`), the MultiArm rig's
three-arm chain and the 6-DOF spatial test arm of ``tests/robots/arm6.urdf`` (:func:`arm6`, by
``jaxlag.bodies.from_urdf``; ``--arm6 simulate`` leaves out its fits, which compile for minutes), it measures

* the size of the scalarized vector field (equations of ``jaxlag.simulate.scalar_rhs``) and of the
  field-Jacobian program of the variational equations (all rows, or for a large field the one row
  that each loop iteration computes: ``jaxlag.sensitivity.ROW_LOOP_MIN_EQUATIONS``);
* ``jaxlag.simulate`` B = 1, 1000 steps: compile (first call) and run (median);
* the equation-error fit (``identification.equation_error.fit_equation_error``, the masses and
  dampers free): compile (JAX's own trace + lowering + XLA durations of the call) and run (the rest);
* the output-error fit (``identification.fit``, multiple shooting as in ``examples/multiarm.py``, the
  masses and dampers free): compile and run (``FitResult.timings``);

and the CPU time of this process for the first simulate call and for each fit call (compile and run:
``*_cpu_s``, the figure to compare on a loaded machine, where the wall-clock durations above are inflated
by the other processes); prints a markdown table and a fitted exponent ``k`` of ``compile ∝ DOF^k``
(least squares on log-log, N ≥ 2), and writes ``benchmarks/results/dof_scaling.json``. Every model is a
new system, so every figure is a cold compile (the persistent compilation cache is off). ``--quick``: N ≤ 4, shorter
records. Not part of ``python -m benchmarks`` (the lead integrates it); the full run takes ~4 min on
the shared 2-core machine.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

RESULT = Path(__file__).resolve().parent / "results" / "dof_scaling.json"


# ---------------------------------------------------------------------- the models
def chain(n: int, **overrides):
    """A planar ``n``-link pendulum: relative joint angles ``q1 … qn`` (``q = 0`` hanging), link ``i``
    of mass ``m_i``, length ``l_i``, centre of mass ``c_i`` from its joint and inertia ``I_i`` about it,
    viscous joint damping ``b_i``, gravity ``g``, and a torque ``tau_i`` at every joint.

    ``T = Σ ½ m_i |v_ci|² + ½ I_i ω_i²`` with ``ω_i = q̇_1 + … + q̇_i``, ``V = Σ m_i g y_ci``,
    ``D = Σ ½ b_i q̇_i²``: the textbook serial chain, with the kinematics accumulated link by link
    (``O(n)`` operations for ``T``)."""
    import jaxlag

    defaults = {"g": 9.81}
    for i in range(1, n + 1):
        m = 1.0 / i
        defaults.update({f"m{i}": m, f"l{i}": 0.5, f"c{i}": 0.25, f"I{i}": m * 0.5**2 / 12.0, f"b{i}": 0.05})
    defaults.update(overrides)

    def kinetic(q, qd, p):
        phi = w = 0.0
        vx = vy = 0.0
        T = 0.0
        for i in range(n):
            phi, w = phi + q[i], w + qd[i]
            s, c = jnp.sin(phi), jnp.cos(phi)
            ci, li = p[f"c{i + 1}"], p[f"l{i + 1}"]
            ux, uy = vx + ci * c * w, vy + ci * s * w
            T = T + 0.5 * p[f"m{i + 1}"] * (ux * ux + uy * uy) + 0.5 * p[f"I{i + 1}"] * w * w
            vx, vy = vx + li * c * w, vy + li * s * w
        return T

    def potential(q, p):
        phi = 0.0
        y = 0.0
        V = 0.0
        for i in range(n):
            phi = phi + q[i]
            c = jnp.cos(phi)
            V = V - p[f"m{i + 1}"] * p["g"] * (y + p[f"c{i + 1}"] * c)
            y = y + p[f"l{i + 1}"] * c
        return V

    def dissipation(q, qd, p):
        return sum(0.5 * p[f"b{i + 1}"] * qd[i] ** 2 for i in range(n))

    return jaxlag.LagrangianSystem(
        kinetic=kinetic,
        potential=potential,
        dissipation=dissipation,
        generalized_forces=lambda t, q, qd, p, u: u,
        coordinates=tuple(f"q{i}" for i in range(1, n + 1)),
        inputs=tuple(f"tau{i}" for i in range(1, n + 1)),
        parameters=defaults,
        name=f"chain{n}",
    )


ARM6_URDF = Path(__file__).resolve().parents[1] / "tests" / "robots" / "arm6.urdf"
#: the arm's free parameters in the fits: the link masses and the joint dampers
ARM6_FREE = [f"link{i}.m" for i in range(1, 7)] + [f"joint{i}.damping" for i in range(1, 7)]


def arm6():
    """The 6-DOF spatial test arm of ``tests/robots/arm6.urdf`` (revolute joints, general axes and joint
    frames, Coulomb friction off), by :func:`jaxlag.bodies.from_urdf`."""
    from jaxlag import bodies

    return bodies.from_urdf(ARM6_URDF.read_text(), coulomb=False)


def excitation(ts, n: int, amplitude: float = 0.3):
    """A multisine torque per joint (distinct frequencies and phases), ``(len(ts), n)``."""
    import jaxlag

    cols = [
        jaxlag.multisine(ts, amplitude=amplitude / (i + 1), freqs=tuple(f * (1.0 + 0.13 * i) for f in (0.3, 0.7, 1.3)))
        for i in range(n)
    ]
    return np.stack([np.asarray(c) for c in cols], axis=1)


# ---------------------------------------------------------------------- measuring
class _CompileClock:
    """Sums JAX's own trace / lowering / XLA compile durations (``jax.monitoring`` events)."""

    EVENTS = {
        "/jax/core/compile/jaxpr_trace_duration": "trace",
        "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
        "/jax/core/compile/backend_compile_duration": "xla",
    }

    def __init__(self):
        self.totals = dict.fromkeys(self.EVENTS.values(), 0.0)
        self.on = False
        jax.monitoring.register_event_duration_secs_listener(self._listen)

    def _listen(self, event, duration, **_):
        if self.on and event in self.EVENTS:
            self.totals[self.EVENTS[event]] += duration

    @contextmanager
    def measure(self, out: dict):
        self.totals = dict.fromkeys(self.EVENTS.values(), 0.0)
        self.on = True
        try:
            yield
        finally:
            self.on = False
            out.update(self.totals)


def _median_time(fn, repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples)


def rhs_sizes(system, free=None) -> dict:
    """Equations of the scalarized vector field and of the variational equations' field Jacobian."""
    from jaxlag import sensitivity as sens
    from jaxlag.simulate import scalar_rhs

    n, m = system.n, system.n_inputs
    params = {k: jnp.asarray(v) for k, v in system.defaults.items()}
    y, u = jnp.full((2 * n,), 0.1), jnp.zeros((m,))
    t0 = time.perf_counter()
    rhs = scalar_rhs(system)
    eqns = len(jax.make_jaxpr(rhs)(0.0, y, params, u).jaxpr.eqns)
    t_scalarize = time.perf_counter() - t0
    raw = len(jax.make_jaxpr(system.rhs)(0.0, y, params, u).jaxpr.eqns)
    names = sorted(params)
    free = free or [k for k in names if k[0] in "mb" and k[1:].isdigit()]

    def with_theta(th):
        return {**params, **{k: th[i] for i, k in enumerate(free)}}

    # the field-Jacobian program the variational equations use: all rows at once, or (large fields) one
    # row per loop iteration, whose cotangent is an input
    fast = scalar_rhs(system, True)
    rows = len(jax.make_jaxpr(fast)(0.0, y, params, u).jaxpr.eqns) > (sens.ROW_LOOP_MIN_EQUATIONS or 10**9)
    ys, ths, us = (
        tuple(y[i] for i in range(2 * n)),
        tuple(jnp.asarray(1.0) for _ in free),
        tuple(u[i] for i in range(m)),
    )
    t0 = time.perf_counter()
    if rows:
        jac = sens._soa_jacobian_row(fast, with_theta, 2 * n, n, jnp.float64)
        jeq = len(jax.make_jaxpr(jac)(0.0, ys, ths, us, tuple(jnp.asarray(1.0) for _ in range(n))).jaxpr.eqns)
    else:
        jac = sens._soa_field_jacobian(fast, with_theta, 2 * n, n, jnp.float64)
        jeq = len(jax.make_jaxpr(jac)(0.0, ys, ths, us).jaxpr.eqns)
    return {
        "rhs_traced_eqns": raw,
        "rhs_eqns": eqns,
        "jacobian_eqns": jeq,
        "jacobian_layout": "one row per iteration" if rows else "all rows",
        "scalarize_s": t_scalarize,
        "jacobian_scalarize_s": time.perf_counter() - t0,
    }


def measure_model(system, clock: _CompileClock, quick: bool, label: str, free=None, q0=None, fits=True) -> dict:
    import identification as idf
    import jaxlag
    from identification.equation_error import equation_error_data, fit_equation_error

    n, m = system.n, system.n_inputs
    p = dict(system.defaults)
    free = free or [k for k in p if k[0] in "mb" and k[1:].isdigit()]
    fixed = {k: v for k, v in p.items() if k not in free}
    guess = {k: p[k] * 1.15 for k in free}
    row = {"dof": n, "model": label, "n_free": len(free)}
    row.update(rhs_sizes(system, free))
    q0 = np.full(n, 0.2) if q0 is None else np.asarray(q0, float)
    qd0 = np.zeros(n)

    # simulate, B = 1, 1000 steps
    ts = np.linspace(0.0, 10.0, 1001)
    U = excitation(ts, m) if m else None
    t0, c0 = time.perf_counter(), time.process_time()
    tr = jaxlag.simulate(system, p, q0, qd0, ts, U)
    jax.block_until_ready(tr.q)
    row["simulate_compile_s"] = time.perf_counter() - t0
    row["simulate_first_call_cpu_s"] = time.process_time() - c0
    row["simulate_run_s"] = _median_time(lambda: jaxlag.simulate(system, p, q0, qd0, ts, U).q, 5)
    if not fits:
        return row

    # synthetic record for both fits
    duration, rate = (3.0, 100.0) if quick else (6.0, 100.0)
    exp = idf.synthetic_experiment(
        system,
        p,
        duration=duration,
        rate=rate,
        noise=1e-4,
        q0=q0,
        qd0=qd0,
        inputs=excitation(np.linspace(0.0, duration, round(duration * rate) + 1), m) if m else None,
        substeps=4,
    )
    t = np.asarray(exp.t)
    q = np.stack([np.asarray(exp.observations[c]) for c in system.coordinates], axis=1)
    u = np.stack([np.asarray(exp.inputs[k]) for k in system.inputs], axis=1) if m else None

    # equation error: every compile of the call counted by JAX's duration events
    ee_data = equation_error_data(system, t=t, q=q, u=u, window=21, order=4)
    times: dict = {}
    t0, c0 = time.perf_counter(), time.process_time()
    with clock.measure(times):
        ee = fit_equation_error(system, ee_data, guess=guess, fixed=fixed)
    wall = time.perf_counter() - t0
    row["ee_call_cpu_s"] = time.process_time() - c0
    row["ee_compile_s"] = times["trace"] + times["lower"] + times["xla"]
    row["ee_run_s"] = wall - row["ee_compile_s"]
    row["ee_method"] = ee.method

    # output error, multiple shooting
    c0 = time.process_time()
    oe = idf.fit(
        system,
        exp,
        guess=guess,
        fixed=fixed,
        shooting="multiple",
        segments=4,
        polish=False,
        positive=free,
        max_iter=20,
    )
    row["oe_call_cpu_s"] = time.process_time() - c0
    row["oe_compile_s"] = oe.timings["compile_s"]
    row["oe_run_s"] = oe.timings["run_s"]
    row["oe_converged"] = bool(oe.converged)
    row["oe_max_rel_error"] = max(abs(oe.params[k] / p[k] - 1.0) for k in free)
    return row


def exponent(rows, key: str, min_dof: int = 2) -> float | None:
    """Least-squares slope of log(value) against log(DOF) over the chains with DOF ≥ ``min_dof``."""
    pts = [
        (r["dof"], r[key]) for r in rows if r["model"].startswith("chain") and r["dof"] >= min_dof and r.get(key, 0) > 0
    ]
    if len(pts) < 2:
        return None
    x = np.log([a for a, _ in pts])
    y = np.log([b for _, b in pts])
    return float(np.polyfit(x, y, 1)[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.dof_scaling", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="chains N = 1..4 and shorter records")
    ap.add_argument("--max-dof", type=int, default=None, help="largest chain (default 7; --quick: 4)")
    ap.add_argument("--out", default=str(RESULT), help=f"JSON output (default {RESULT})")
    ap.add_argument(
        "--arm6",
        choices=("none", "simulate", "all"),
        default=None,
        help="the 6-DOF spatial test arm (tests/robots/arm6.urdf): not at all, simulate only, or simulate and "
        "both fits (default: all; --quick: none)",
    )
    a = ap.parse_args(argv)
    jax.config.update("jax_enable_compilation_cache", False)  # cold compiles
    from benchmarks.common import machine_info, md_table, write_json

    max_dof = a.max_dof or (4 if a.quick else 7)
    if a.arm6 is None:
        a.arm6 = "none" if a.quick else "all"
    clock = _CompileClock()
    rows = []
    t_start = time.perf_counter()
    models = [(f"chain{n}", lambda n=n: chain(n), None) for n in range(1, max_dof + 1)]
    if not a.quick:
        from jaxlag.models.rigs.multiarm import multiarm

        models.append(("multiarm3", lambda: multiarm(3), None))
    if a.arm6 != "none":
        models.append(("arm6", arm6, ARM6_FREE))
    for label, make, free in models:
        fits = not (label == "arm6" and a.arm6 == "simulate")
        rows.append(measure_model(make(), clock, a.quick, label, free, fits=fits))
        r = rows[-1]
        print(
            f"{label}: rhs {r['rhs_eqns']} eqns, simulate {r['simulate_compile_s']:.2f} s, "
            f"ee {r.get('ee_compile_s', float('nan')):.2f} s, oe {r.get('oe_compile_s', float('nan')):.2f} s",
            file=sys.stderr,
            flush=True,
        )
    keys = (
        "simulate_compile_s",
        "simulate_first_call_cpu_s",
        "ee_compile_s",
        "ee_call_cpu_s",
        "oe_compile_s",
        "oe_call_cpu_s",
        "rhs_eqns",
        "jacobian_eqns",
    )
    fits = {k: exponent(rows, k) for k in keys}
    table = md_table(
        [
            "DOF",
            "model",
            "rhs equations",
            "Jacobian equations",
            "simulate compile [s]",
            "simulate 1st call CPU [s]",
            "simulate run [ms]",
            "eq.-error fit compile [s]",
            "eq.-error fit run [s]",
            "output-error fit compile [s]",
            "output-error fit run [s]",
            "eq.-error call CPU [s]",
            "output-error call CPU [s]",
        ],
        [
            [
                r["dof"],
                r["model"],
                r["rhs_eqns"],
                r["jacobian_eqns"],
                r["simulate_compile_s"],
                r["simulate_first_call_cpu_s"],
                r["simulate_run_s"] * 1e3,
                *(r.get(k, float("nan")) for k in ("ee_compile_s", "ee_run_s", "oe_compile_s", "oe_run_s")),
                *(r.get(k, float("nan")) for k in ("ee_call_cpu_s", "oe_call_cpu_s")),
            ]
            for r in rows
        ],
        align="rl" + "r" * 11,
    )
    print(table)
    print()
    print(
        "fitted exponent k of value ∝ DOF^k (chains, DOF ≥ 2): "
        + ", ".join(f"{k} {v:.2f}" for k, v in fits.items() if v is not None)
    )
    write_json(
        a.out,
        {
            "machine": machine_info(),
            "quick": a.quick,
            "rows": rows,
            "exponents": fits,
            "wall_s": time.perf_counter() - t_start,
            "table": table,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
