"""Benchmarks of jaxlag and identification against hand-written and third-party peers.

Plain scripts, run as ``python -m benchmarks`` (everything), ``python -m benchmarks.simulate`` or
``python -m benchmarks.fit``; add ``--quick`` for a short run. See ``benchmarks/README.md``.
"""
