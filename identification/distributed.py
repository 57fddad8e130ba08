"""``fit_batch`` over several processes (one host or many) with ``jax.distributed``.

Contract
--------
Start every process with :func:`initialize` (a thin wrapper of ``jax.distributed.initialize`` that
also selects the CPU collectives, gloo) *before* any JAX computation, then call
:func:`identification.fit_batch` in every process with the **same full batch** and the same options.
When ``jax.process_count() > 1``, ``fit_batch``:

* prepares and fits only this process's block of the batch, :func:`local_range` (contiguous blocks of
  ``ceil(B / P)`` elements, process 0 first), on this process's own devices and worker threads — the
  fits are independent, so the compiled program holds no communication;
* gathers every block's raw output to every process (:func:`gather`, one gloo all-gather of the
  ``SolveOutput`` arrays), so that every process returns the full :class:`~identification.BatchFitResult`
  for all ``B`` elements, equal to a one-process ``fit_batch`` of the same batch.

Pass the full list everywhere: experiments outside the local block are neither prepared nor fitted,
but they are read for whether every experiment gives its noise levels (``Experiment.noise``), which
selects the covariance for the whole batch as in one process. An input error in one process's block
is raised there only, and the other processes then wait in the gather until JAX's coordination service
ends the job, so validate the batch first where that matters. ``timings`` are this process's own
(its block's compile and run, plus the gather and the whole batch's host analysis).

:func:`launch` starts ``P`` local processes for a script (the coordinator on ``127.0.0.1`` and a free
port, each optionally pinned to a set of cores) — the way the test and ``benchmarks/multiprocess.py``
run it; on several hosts start the processes with your launcher (SLURM, ``mpirun``, ...) and call
:func:`initialize` with the coordinator's address, or with no arguments where JAX detects the cluster.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
from collections.abc import Sequence

import jax
import numpy as np

__all__ = ["initialize", "local_range", "gather", "launch", "free_port"]

#: Environment variables :func:`launch` sets and :func:`initialize` reads when called without arguments.
ENV_COORDINATOR, ENV_NUM_PROCESSES, ENV_PROCESS_ID = (
    "JAXLAG_COORDINATOR",
    "JAXLAG_NUM_PROCESSES",
    "JAXLAG_PROCESS_ID",
)


def initialize(
    coordinator_address: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    **kwargs,
) -> None:
    """Join this process to a ``jax.distributed`` job, with CPU collectives (gloo).

    Call it once, before any JAX computation. Arguments left ``None`` are read from the environment
    variables :func:`launch` sets (``JAXLAG_COORDINATOR``, ``JAXLAG_NUM_PROCESSES``,
    ``JAXLAG_PROCESS_ID``); where those are unset too, ``jax.distributed.initialize`` detects the
    cluster itself (SLURM, MPI, ...).

    Args:
        coordinator_address: ``"host:port"`` of process 0's coordinator service.
        num_processes: the number of processes in the job.
        process_id: this process's index, ``0 <= process_id < num_processes``.
        **kwargs: passed on to ``jax.distributed.initialize`` (e.g. ``local_device_ids``,
            ``initialization_timeout``).

    Returns:
        None.

    Raises:
        ValueError: ``process_id`` out of range, or only some of the three arguments known.

    Example (not run here: it must be the first JAX call of each process of a job)::

        from identification import distributed
        distributed.initialize("127.0.0.1:12345", num_processes=2, process_id=0)
    """
    env = os.environ
    coordinator_address = coordinator_address or env.get(ENV_COORDINATOR)
    if num_processes is None and ENV_NUM_PROCESSES in env:
        num_processes = int(env[ENV_NUM_PROCESSES])
    if process_id is None and ENV_PROCESS_ID in env:
        process_id = int(env[ENV_PROCESS_ID])
    given = [coordinator_address is not None, num_processes is not None, process_id is not None]
    if any(given) and not all(given):
        raise ValueError(
            "initialize needs coordinator_address, num_processes and process_id together (or none of "
            f"them, for JAX's cluster detection); got {coordinator_address!r}, {num_processes!r}, {process_id!r}"
        )
    if all(given) and not 0 <= int(process_id) < int(num_processes):
        raise ValueError(f"process_id must be in [0, {num_processes}), got {process_id!r}")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if all(given):
        jax.distributed.initialize(
            coordinator_address=coordinator_address,
            num_processes=int(num_processes),
            process_id=int(process_id),
            **kwargs,
        )
    else:
        jax.distributed.initialize(**kwargs)


def local_range(n: int, process_id: int | None = None, process_count: int | None = None) -> tuple[int, int]:
    """This process's block ``[lo, hi)`` of a global batch of ``n`` elements.

    Blocks are contiguous, of ``ceil(n / P)`` elements, process 0 first; the last blocks may be short or
    empty (``lo == hi``) when ``n`` is small.

    Args:
        n: the global batch size (positive).
        process_id: the process (default: ``jax.process_index()``).
        process_count: the number of processes ``P`` (default: ``jax.process_count()``).

    Returns:
        ``(lo, hi)``.

    Raises:
        ValueError: ``n < 1`` or ``process_id`` out of range.

    >>> from identification import distributed
    >>> distributed.local_range(10, 1, 4), distributed.local_range(10, 3, 4), distributed.local_range(5)
    ((3, 6), (9, 10), (0, 5))
    """
    pid = jax.process_index() if process_id is None else int(process_id)
    P = jax.process_count() if process_count is None else int(process_count)
    if int(n) < 1:
        raise ValueError(f"the batch must have at least one element, got n = {n!r}")
    if not 0 <= pid < P:
        raise ValueError(f"process_id must be in [0, {P}), got {process_id!r}")
    per = -(-int(n) // P)
    return min(pid * per, n), min((pid + 1) * per, n)


def gather(tree, n: int):
    """Concatenate every process's block of a batched pytree into the global batch, on every process.

    Each leaf holds this process's :func:`local_range` block along axis 0 (an empty block may hold any
    number of placeholder rows: at least one, they are dropped); the result holds the ``n`` global rows
    in order. One process: the leaves are returned as NumPy arrays, with no communication.

    Args:
        tree: a pytree of arrays with this process's block on axis 0 (``None`` leaves stay ``None``).
        n: the global batch size.

    Returns:
        The same pytree of NumPy arrays with ``n`` rows each.

    Raises:
        ValueError: a leaf whose row count is not this process's block size (or ≥ 1 for an empty block).

    >>> import numpy as np
    >>> from identification import distributed
    >>> distributed.gather({"a": np.arange(3.0)}, 3)["a"]
    array([0., 1., 2.])
    """
    lo, hi = local_range(n)
    per = -(-int(n) // jax.process_count())

    def pad(a):
        a = np.asarray(a)
        rows = hi - lo
        if a.ndim == 0 or (a.shape[0] != rows and not (rows == 0 and a.shape[0] >= 1)):
            raise ValueError(f"gather: a leaf of shape {a.shape} does not hold this process's {rows} rows")
        a = a[:rows] if rows else a[:0]
        if jax.process_count() == 1:
            return a
        fill = np.zeros((per - rows, *a.shape[1:]), a.dtype)
        return np.concatenate([a, fill])

    local = jax.tree_util.tree_map(pad, tree)
    if jax.process_count() == 1:
        return local
    from jax.experimental import multihost_utils

    stacked = multihost_utils.process_allgather(local, tiled=False)  # (P, per, ...) on every process
    return jax.tree_util.tree_map(lambda a: np.asarray(a).reshape(-1, *a.shape[2:])[:n], stacked)


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` now (for a coordinator address).

    Args:
        host: the interface to bind (default: loopback).

    Returns:
        The port number.

    Raises:
        OSError: no port could be bound.

    >>> from identification import distributed
    >>> 1024 <= distributed.free_port() < 65536
    True
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def launch(
    argv: Sequence[str],
    num_processes: int,
    *,
    cores: Sequence[Sequence[int]] | None = None,
    env: dict[str, str] | None = None,
    timeout: float | None = None,
    host: str = "127.0.0.1",
) -> list[subprocess.CompletedProcess]:
    """Run ``python argv...`` as ``num_processes`` local processes of one ``jax.distributed`` job.

    Each process gets ``JAXLAG_COORDINATOR`` (``host`` and a free port), ``JAXLAG_NUM_PROCESSES`` and
    ``JAXLAG_PROCESS_ID`` in its environment, so the script only calls :func:`initialize` with no
    arguments. All processes are waited for; on a timeout every one still running is killed.

    Args:
        argv: the arguments after ``python`` (e.g. ``["-m", "mypkg.job", "out.json"]``).
        num_processes: the number of processes (≥ 1).
        cores: optional, per process the CPU cores it is pinned to (``os.sched_setaffinity``, as ``taskset -c``).
        env: extra environment variables for every process.
        timeout: seconds to wait for all of them (``None``: no limit).
        host: the coordinator's interface.

    Returns:
        One ``subprocess.CompletedProcess`` per process (``returncode``, ``stdout``, ``stderr`` text).

    Raises:
        ValueError: ``num_processes < 1`` or ``cores`` of the wrong length.
        subprocess.TimeoutExpired: the processes did not finish within ``timeout`` (they are killed).

    >>> from identification import distributed
    >>> [p.stdout for p in distributed.launch(["-c", "import os; print(os.environ['JAXLAG_PROCESS_ID'])"], 2)]
    ['0\\n', '1\\n']
    """
    import time

    if int(num_processes) < 1:
        raise ValueError(f"num_processes must be at least 1, got {num_processes!r}")
    if cores is not None and len(cores) != num_processes:
        raise ValueError(f"cores must list the cores of each of the {num_processes} processes, got {len(cores)}")
    address = f"{host}:{free_port(host)}"
    procs, files = [], []
    for i in range(int(num_processes)):
        e = {**os.environ, **(env or {})}
        e.update({ENV_COORDINATOR: address, ENV_NUM_PROCESSES: str(num_processes), ENV_PROCESS_ID: str(i)})
        cmd = [sys.executable, *argv]
        if cores is not None:  # pin in a trampoline that then execs the command (no preexec_fn: the
            # parent may be a multithreaded JAX process, and fork + Python code there can deadlock)
            pin = "import os, sys; os.sched_setaffinity(0, {c!r}); os.execv(sys.executable, sys.argv[1:])"
            cmd = [sys.executable, "-c", pin.format(c=tuple(int(c) for c in cores[i])), *cmd]
        # files, not pipes: a process blocked on a full pipe while another is waited for would hang
        out, err = tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")
        files.append((out, err))
        procs.append(subprocess.Popen(cmd, env=e, stdout=out, stderr=err))
    deadline = None if timeout is None else time.monotonic() + timeout
    try:
        for p in procs:
            p.wait(timeout=None if deadline is None else max(deadline - time.monotonic(), 0.0))
    except subprocess.TimeoutExpired:
        for p in procs:
            if p.poll() is None:
                p.kill()
        for p in procs:
            p.wait()
        raise
    finally:
        texts = []
        for out, err in files:
            out.seek(0), err.seek(0)
            texts.append((out.read(), err.read()))
            out.close(), err.close()
    return [subprocess.CompletedProcess(p.args, p.returncode, o, e) for p, (o, e) in zip(procs, texts, strict=True)]
