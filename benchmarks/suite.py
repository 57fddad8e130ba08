"""The whole suite: ``python -m benchmarks`` and ``jaxlag bench`` (the same options, the same code).

Runs :mod:`benchmarks.simulate`, :mod:`benchmarks.fit` (which starts :mod:`benchmarks.devices` in a new
process for ``fit_batch`` on every core) and :mod:`benchmarks.grad` in one process, prints their tables
and the list of targets, and writes ``simulate.json``, ``fit.json``, ``grad.json`` and ``all.json`` to
``benchmarks/results/`` under the current directory (``--out DIR``: to ``DIR``); a ``--quick`` run writes
to the ``quick/`` subfolder, so it never overwrites the full run's records.

Nothing else is written unless asked: ``--update-docs`` (full runs only) then rewrites the results
sections of ``benchmarks/README.md`` and ``README.md`` (:mod:`benchmarks.docs`), and
``--update-docs --from benchmarks/results/all.json`` does so from a stored full run without running.

This module imports no JAX at the top, so the options are checked (and bad combinations refused)
before anything is compiled.
"""

from __future__ import annotations

import argparse
import sys

RUN_OPTIONS = ("quick", "out", "no_write", "max_load", "max_wait")


def add_arguments(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the suite's options to ``ap`` (``python -m benchmarks`` and the ``jaxlag bench`` subcommand)."""
    ap.add_argument(
        "--quick",
        action="store_true",
        help="short run (a minute or two on 2 cores); writes to the quick/ subfolder, never the docs",
    )
    ap.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help="results directory (default: ./benchmarks/results under the current directory)",
    )
    ap.add_argument("--no-write", action="store_true", help="write no JSON (print the tables only)")
    ap.add_argument(
        "--update-docs",
        action="store_true",
        help="also rewrite the results sections of benchmarks/README.md and README.md "
        "(full runs only; run from the repository root)",
    )
    ap.add_argument(
        "--from",
        dest="from_json",
        metavar="ALL_JSON",
        default=None,
        help="with --update-docs: take the figures from this stored full run (all.json), run nothing",
    )
    ap.add_argument("--max-load", type=float, default=None, help="wait until the 1-min load is below this")
    ap.add_argument("--max-wait", type=float, default=0.0, help="wait at most this many seconds for --max-load")
    return ap


def check(a: argparse.Namespace) -> str | None:
    """The reason the combination of options in ``a`` is refused, or ``None`` when it is fine."""
    if a.update_docs and a.quick:
        return "--update-docs cannot be combined with --quick: a quick run's figures must not land in the docs"
    if a.update_docs and a.no_write:
        return "--update-docs needs the run's record: drop --no-write"
    if a.from_json is not None:
        if not a.update_docs:
            return "--from only goes with --update-docs (it rewrites the docs from a stored full run)"
        given = [o for o in RUN_OPTIONS if getattr(a, o) not in (None, False, 0.0)]
        if given:
            flags = ", ".join("--" + o.replace("_", "-") for o in given)
            return f"--from renders a stored run and runs nothing: drop {flags}"
    return None


def build_parser(prog: str = "python -m benchmarks") -> argparse.ArgumentParser:
    """The suite's argument parser."""
    return add_arguments(argparse.ArgumentParser(prog=prog, description="Run all jaxlag benchmarks."))


def run(a: argparse.Namespace) -> dict:
    """Run the suite (or, with ``--from``, only rewrite the docs) as the checked options ``a`` say.

    Returns:
        The suite's record (``all.json``'s content), or the stored record for ``--from``.

    Raises:
        benchmarks.docs.DocsError: the docs cannot be rewritten (missing file or markers, a quick record).
    """
    if a.from_json is not None:
        from . import docs

        doc = docs.load_results(a.from_json)
        for path in docs.update_docs(doc):
            print(f"rewrote the results section of {path} from {a.from_json}")
        return doc
    return _run_suite(a)


def _run_suite(a: argparse.Namespace) -> dict:
    import datetime as _dt
    import os
    import time

    from . import docs, fit, grad, simulate
    from .common import environment, load_average, results_dir, section, targets_table, wait_for_load, write_json

    if a.update_docs:  # fail before the run, not after it, when the docs are not where they must be
        for path in (docs.BENCH_README, docs.TOP_README):
            if not os.path.isfile(path):
                raise docs.DocsError(f"--update-docs: {path} not found; run from the repository root")
    waited = wait_for_load(a.max_load, a.max_wait)
    t0 = time.perf_counter()
    env = environment()
    write = not a.no_write
    sim = simulate.run(quick=a.quick, write=write, out_dir=a.out)
    simulate.print_report(sim)
    ft = fit.run(quick=a.quick, write=write, out_dir=a.out)
    fit.print_report(ft)
    gr = grad.run(quick=a.quick, write=write, in_suite=True, out_dir=a.out)
    grad.print_report(gr)
    targets = list(sim["targets"]) + list(ft["targets"]) + list(gr["targets"])
    wall = time.perf_counter() - t0
    section("all targets")
    print(targets_table(targets))
    passed = sum(t.passed is True for t in targets)
    failed = sum(t.passed is False for t in targets)
    print(
        f"\n{passed} PASS, {failed} FAIL, {len(targets) - passed - failed} SKIP; total wall time {wall:.1f} s "
        f"({'quick' if a.quick else 'full'} run)"
    )
    doc = dict(
        env,
        name="all",
        quick=a.quick,
        waited_for_load_s=waited,
        wall_s=wall,
        load_average_end=load_average(),
        finished=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        targets=targets,
        simulate=sim,
        fit=ft,
        grad=gr,
    )
    if write:
        out = results_dir(a.quick, a.out)
        write_json(os.path.join(out, "all.json"), doc)
        print(f"results written to {out}/")
    if a.update_docs:
        written = docs.update_docs(doc)
        print(f"rewrote the results sections of {' and '.join(written)}")
    return doc


def main(argv=None, prog: str = "python -m benchmarks") -> int:
    """``python -m benchmarks [options]``: 0 when the run finished, 2 (one line on stderr) for refused options.

    Example:
        >>> main(["--update-docs", "--quick"])  # doctest: +SKIP
        2
    """
    a = build_parser(prog).parse_args(argv)
    err = check(a)
    if err is None:
        try:
            run(a)
            return 0
        except Exception as e:
            from .docs import DocsError  # already imported when it is one

            if not isinstance(e, DocsError):  # a file or marker missing, a quick record: one line
                raise
            err = str(e)
    print(f"{prog}: error: {err}", file=sys.stderr)
    return 2
