"""The results sections of the two READMEs, rendered from a full run's record (``all.json``).

The docs change only when asked: ``python -m benchmarks --update-docs`` (after a full run) or
``python -m benchmarks --update-docs --from benchmarks/results/all.json`` (from the stored record,
without re-running). Both call :func:`update_docs`, which replaces the text between
``<!-- results:start -->`` and ``<!-- results:end -->`` in ``benchmarks/README.md`` (every table) and in
the project ``README.md`` (machine, versions and targets) and leaves the rest of each file as it was.
A quick run's record is refused: its figures must not land in the docs.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping
from typing import Any

from .common import TABLE_ORDER, Target, targets_table, write_text_atomic

START, END = "<!-- results:start -->", "<!-- results:end -->"
BENCH_README = os.path.join("benchmarks", "README.md")
TOP_README = "README.md"


class DocsError(ValueError):
    """The docs cannot be rewritten as asked (a quick record, a missing file or marker); one line."""


def _target(t: Target | Mapping[str, Any]) -> Target:
    if isinstance(t, Target):
        return t
    return Target(**{k: t[k] for k in ("name", "goal", "measured", "ratio", "passed", "note")})


def load_results(path: str) -> dict[str, Any]:
    """The record of a full run of ``python -m benchmarks`` (``all.json``), checked.

    Args:
        path: the JSON file written by a full run, e.g. ``benchmarks/results/all.json``.

    Returns:
        The record as a dict (targets as stored: dicts).

    Raises:
        DocsError: the file is missing, is not JSON, is not the whole suite's record, or is a quick run.

    Example:
        >>> load_results("benchmarks/results/all.json")["name"]  # doctest: +SKIP
        'all'
    """
    try:
        with open(path) as fh:
            doc = json.load(fh)
    except OSError as e:
        raise DocsError(f"cannot read {path}: {e.strerror}") from None
    except json.JSONDecodeError as e:
        raise DocsError(f"{path} is not JSON ({e.msg}, line {e.lineno})") from None
    if not isinstance(doc, dict) or doc.get("name") != "all":
        raise DocsError(
            f"{path} is not the record of `python -m benchmarks` (all.json); the docs need the whole suite's record"
        )
    check_full(doc, path)
    return doc


def check_full(doc: Mapping[str, Any], what: str = "this run") -> None:
    """Raise :class:`DocsError` unless ``doc`` is the record of a full (not ``--quick``) run."""
    if doc.get("quick", True):
        raise DocsError(
            f"{what} is a quick run: its figures must not land in the docs (run the full "
            "`python -m benchmarks --update-docs`)"
        )


def results_markdown(doc: Mapping[str, Any]) -> str:
    """The results section of ``benchmarks/README.md``: run, machine, versions, targets, every table.

    Args:
        doc: the suite's record, as returned by the run or read back from ``all.json``.

    Returns:
        Markdown text ending in a newline (without the markers).

    Example:
        >>> text = results_markdown(load_results("benchmarks/results/all.json"))  # doctest: +SKIP
    """
    sim, ft, gr = doc["simulate"], doc["fit"], doc["grad"]
    m, v, f = doc["machine"], doc["versions"], doc["jax_flags"]
    quick, waited = bool(doc["quick"]), float(doc.get("waited_for_load_s") or 0.0)
    vers = ", ".join(f"{k} {v[k]}" for k in ("python", "jax", "jaxlib", "numpy", "scipy", "numba", "diffrax", "casadi"))
    lines = [
        f"Run `python -m benchmarks{' --quick' if quick else ''}` on {doc['started'][:10]} "
        f"({'quick' if quick else 'full'} run, {doc['wall_s']:.0f} s in all: simulate {sim['wall_s']:.0f} s, "
        f"fit {ft['wall_s']:.0f} s, gradient cost {gr['wall_s']:.0f} s"
        + (f"; after waiting {waited:.0f} s for the load to drop" if waited > 1 else "")
        + ").",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores ({m['cores_usable']} usable), {m['memory_gib']} GiB; "
        f"{m['platform']}. Load average (1, 5, 15 min) at the start {doc['load_average_start']}, at the end "
        f"{doc['load_average_end']}: the machine was shared, so absolute figures are noisy; ratios come from "
        "interleaved measurements in the same run.",
        "",
        f"Versions: {vers}. JAX: backend {f['backend']}, x64 {f['jax_enable_x64']}, XLA_FLAGS "
        f"`{f['XLA_FLAGS'] or '(none)'}`.",
        "",
        "### Targets",
        "",
        targets_table([_target(t) for t in doc["targets"]]),
        "",
    ]
    for title, part, key in (("Simulate", sim, "simulate"), ("Fit", ft, "fit"), ("Gradient cost", gr, "grad")):
        lines += [f"### {title}", ""]
        for table in TABLE_ORDER[key]:
            if part["tables"].get(table):
                lines += [part["tables"][table], ""]
        lines += [f"* {n}" for n in part["notes"]] + ([""] if part["notes"] else [])
    return "\n".join(lines).rstrip() + "\n"


def summary_markdown(doc: Mapping[str, Any]) -> str:
    """The results section of the project ``README.md``: run, machine, versions and targets only."""
    return results_markdown(doc).split("### Simulate")[0].rstrip() + "\n\nFull tables: `benchmarks/README.md`.\n"


def replace_section(text: str, section: str, what: str = "the file") -> str:
    """``text`` with the part between the results markers replaced by ``section``; the rest unchanged.

    Raises:
        DocsError: ``text`` does not hold each marker exactly once, start before end.
    """
    if text.count(START) != 1 or text.count(END) != 1 or text.index(START) > text.index(END):
        raise DocsError(f"{what} must hold {START} and then {END}, once each")
    return re.sub(re.escape(START) + r".*?" + re.escape(END), lambda _: f"{START}\n{section}{END}", text, flags=re.S)


def update_docs(doc: Mapping[str, Any], readme: str = BENCH_README, top_readme: str = TOP_README) -> list[str]:
    """Rewrite the results sections of ``benchmarks/README.md`` and ``README.md`` from a full run's record.

    Both files are read and checked before either is written (each atomically), so a refusal leaves both
    as they were.

    Args:
        doc: the suite's record (the run's own, or :func:`load_results` of ``all.json``).
        readme: the benchmarks README (every table); default ``benchmarks/README.md`` under the current directory.
        top_readme: the project README (machine, versions, targets); default ``README.md`` there.

    Returns:
        The two paths written.

    Raises:
        DocsError: ``doc`` is a quick run, or a file is missing or lacks the markers (run from the
            repository root).

    Example:
        >>> update_docs(load_results("benchmarks/results/all.json"))  # doctest: +SKIP
        ['benchmarks/README.md', 'README.md']
    """
    check_full(doc)
    new = {}
    for path, section in ((readme, results_markdown(doc)), (top_readme, summary_markdown(doc))):
        try:
            with open(path) as fh:
                old = fh.read()
        except OSError as e:
            raise DocsError(f"cannot read {path} ({e.strerror}): run --update-docs from the repository root") from None
        new[path] = replace_section(old, section, path)
    for path, text in new.items():
        write_text_atomic(path, text)
    return list(new)
