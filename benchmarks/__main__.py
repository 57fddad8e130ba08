"""Run every benchmark: ``python -m benchmarks [--quick]``.

Runs :mod:`benchmarks.simulate`, :mod:`benchmarks.fit` (which starts :mod:`benchmarks.devices` in a new
process for ``fit_batch`` on every core) and :mod:`benchmarks.grad` in one process, prints their tables
and the list of targets, writes ``benchmarks/results/{simulate,fit,grad,all}.json`` and refreshes the
results section of ``benchmarks/README.md`` (between ``<!-- results:start -->`` and
``<!-- results:end -->``) and the targets in the project README.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import re
import time

from . import fit, grad, simulate
from .common import (
    RESULTS_DIR,
    environment,
    load_average,
    section,
    targets_table,
    wait_for_load,
    write_json,
    write_text_atomic,
)

README = os.path.join(os.path.dirname(os.path.abspath(__file__)), "README.md")
TOP_README = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md")
START, END = "<!-- results:start -->", "<!-- results:end -->"


def results_markdown(env, sim, ft, gr, targets, quick: bool, wall_s: float, waited: float = 0.0) -> str:
    m, v, f = env["machine"], env["versions"], env["jax_flags"]
    vers = ", ".join(f"{k} {v[k]}" for k in ("python", "jax", "jaxlib", "numpy", "scipy", "numba", "diffrax",
                                               "casadi"))
    lines = [
        f"Run `python -m benchmarks{' --quick' if quick else ''}` on {env['started'][:10]} "
        f"({'quick' if quick else 'full'} run, {wall_s:.0f} s in all: simulate {sim['wall_s']:.0f} s, "
        f"fit {ft['wall_s']:.0f} s, gradient cost {gr['wall_s']:.0f} s"
        + (f"; after waiting {waited:.0f} s for the load to drop" if waited > 1 else "")
        + ").",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores ({m['cores_usable']} usable), {m['memory_gib']} GiB; "
        f"{m['platform']}. Load average (1, 5, 15 min) at the start {env['load_average_start']}, at the end "
        f"{load_average()}: the machine was shared, so absolute figures are noisy; ratios come from "
        "interleaved measurements in the same run.",
        "",
        f"Versions: {vers}. JAX: backend {f['backend']}, x64 {f['jax_enable_x64']}, XLA_FLAGS "
        f"`{f['XLA_FLAGS'] or '(none)'}`.",
        "",
        "### Targets",
        "",
        targets_table(targets),
        "",
        "### Simulate",
        "",
    ]
    for key in ("throughput", "per_call", "compile", "ratios", "other_diffs", "params_traced"):
        if sim["tables"].get(key):
            lines += [sim["tables"][key], ""]
    lines += [f"* {n}" for n in sim["notes"]] + ([""] if sim["notes"] else [])
    lines += ["### Fit", ""]
    for key in fit.TABLE_ORDER:
        if ft["tables"].get(key):
            lines += [ft["tables"][key], ""]
    lines += [f"* {n}" for n in ft["notes"]] + ([""] if ft["notes"] else [])
    lines += ["### Gradient cost", ""]
    for key in grad.TABLE_ORDER:
        if gr["tables"].get(key):
            lines += [gr["tables"][key], ""]
    lines += [f"* {n}" for n in gr["notes"]] + ([""] if gr["notes"] else [])
    return "\n".join(lines).rstrip() + "\n"


def refresh_readme(text: str, path: str = README) -> None:
    old = open(path).read() if os.path.exists(path) else f"# Benchmarks\n\n## Results\n\n{START}\n{END}\n"
    if START not in old or END not in old:
        old = old.rstrip() + f"\n\n## Results\n\n{START}\n{END}\n"
    new = re.sub(re.escape(START) + r".*?" + re.escape(END), lambda _: f"{START}\n{text}{END}", old, flags=re.S)
    write_text_atomic(path, new)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description="Run all jaxlag benchmarks.")
    ap.add_argument("--quick", action="store_true", help="short run (about a minute or two on 2 cores)")
    ap.add_argument("--no-write", action="store_true", help="write neither results/*.json nor README.md")
    ap.add_argument("--no-readme", action="store_true", help="do not refresh the results in README.md")
    ap.add_argument("--max-load", type=float, default=None, help="wait until the 1-min load is below this")
    ap.add_argument("--max-wait", type=float, default=0.0, help="wait at most this many seconds for --max-load")
    a = ap.parse_args(argv)
    waited = wait_for_load(a.max_load, a.max_wait)
    t0 = time.perf_counter()
    env = environment()
    write = not a.no_write
    sim = simulate.run(quick=a.quick, write=write)
    simulate.print_report(sim)
    ft = fit.run(quick=a.quick, write=write)
    fit.print_report(ft)
    gr = grad.run(quick=a.quick, write=write, in_suite=True)
    grad.print_report(gr)
    targets = list(sim["targets"]) + list(ft["targets"]) + list(gr["targets"])
    wall = time.perf_counter() - t0
    section("all targets")
    print(targets_table(targets))
    passed = sum(t.passed is True for t in targets)
    failed = sum(t.passed is False for t in targets)
    print(f"\n{passed} PASS, {failed} FAIL, {len(targets) - passed - failed} SKIP; total wall time {wall:.1f} s "
          f"({'quick' if a.quick else 'full'} run)")
    doc = dict(env, name="all", quick=a.quick, waited_for_load_s=waited, wall_s=wall, load_average_end=load_average(),
               finished=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"), targets=targets,
               simulate=sim, fit=ft, grad=gr)
    if write:
        write_json(os.path.join(RESULTS_DIR, "all.json"), doc)
        if not a.no_readme:
            text = results_markdown(env, sim, ft, gr, targets, a.quick, wall, waited)
            refresh_readme(text)
            # the project README carries the machine, versions and the targets; the full tables stay here
            short = text.split("### Simulate")[0].rstrip() + "\n\nFull tables: `benchmarks/README.md`.\n"
            if os.path.exists(TOP_README) and START in open(TOP_README).read():
                refresh_readme(short, TOP_README)
            print(f"results written to {RESULTS_DIR}/, {README} and {TOP_README}")
    return doc


if __name__ == "__main__":
    main()
