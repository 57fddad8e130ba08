"""fit_batch over two processes (jax.distributed, gloo CPU collectives on 127.0.0.1) against one process.

Two worker processes (``identification.distributed.launch``) each call ``distributed.initialize()`` and
``fit_batch`` on a global batch of 8 cart-pendulum experiments (2 s at 50 Hz). Each worker is given the
true experiments only in its own block (``local_range``) and experiments of other seeds elsewhere, so
the full result it returns can only equal the one-process fit if its block was fitted there and the
other block came from the other process. Workers write their results atomically; the check runs here.
"""

from __future__ import annotations

import os
import subprocess
import textwrap
from pathlib import Path

import numpy as np
import pytest

import identification as idf
import jaxlag
from identification import distributed

ROOT = Path(__file__).resolve().parents[1]
B = 8
GUESS = {"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21}
FIXED = {"l": 0.8, "g": 9.81}
TIMEOUT = 300.0  # seconds for both workers (generous: the suite runs on a loaded 2-core machine)

WORKER = textwrap.dedent(
    """
    import os, sys
    import numpy as np
    from identification import distributed
    distributed.initialize()  # from the environment launch() sets; before any JAX computation
    import jax
    import identification as idf, jaxlag
    pid, P = jax.process_index(), jax.process_count()
    assert P == 2, P
    lo, hi = distributed.local_range({B})
    cart = jaxlag.models.cart_pendulum()
    # the true experiment in this process's block; another seed's data outside it (never read)
    batch = [idf.synthetic_experiment(cart, cart.defaults, duration=2.0, rate=50.0, noise=1e-3,
                                      seed=s if lo <= s < hi else 100 + s) for s in range({B})]
    res = idf.fit_batch(cart, batch, guess={GUESS!r}, fixed={FIXED!r})
    arrays = dict(status=res.status, converged=res.converged, cost=res.cost, lo=lo, hi=hi, P=P)
    arrays.update({{"p_" + k: v for k, v in res.params.items()}})
    arrays.update({{"s_" + k: v for k, v in res.stderr.items()}})
    out = os.path.join(sys.argv[1], f"out{{pid}}.npz")
    tmp = out[:-4] + ".tmp.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, out)  # atomic: the test never reads a half-written file
    """
).format(B=B, GUESS=GUESS, FIXED=FIXED)


@pytest.fixture(scope="module")
def reference():
    cart = jaxlag.models.cart_pendulum()
    batch = [
        idf.synthetic_experiment(cart, cart.defaults, duration=2.0, rate=50.0, noise=1e-3, seed=s) for s in range(B)
    ]
    return idf.fit_batch(cart, batch, guess=GUESS, fixed=FIXED)


@pytest.fixture(scope="module")
def workers(tmp_path_factory):
    d = tmp_path_factory.mktemp("distributed")
    script = d / "worker.py"
    script.write_text(WORKER)
    env = {"PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    try:
        procs = distributed.launch([str(script), str(d)], 2, env=env, timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the two fit_batch processes did not finish within {TIMEOUT:.0f} s (killed)")
    for i, p in enumerate(procs):
        assert p.returncode == 0, f"worker {i} failed ({p.returncode}):\n{p.stderr[-4000:]}"
    return [dict(np.load(d / f"out{i}.npz")) for i in range(2)]


def test_two_processes_split_the_batch(workers):
    assert [(int(w["lo"]), int(w["hi"]), int(w["P"])) for w in workers] == [(0, 4, 2), (4, 8, 2)]


@pytest.mark.parametrize("i", [0, 1])
def test_every_process_gets_the_one_process_result(workers, reference, i):
    w = workers[i]
    np.testing.assert_array_equal(w["status"], reference.status)
    np.testing.assert_array_equal(w["converged"], reference.converged)
    assert reference.converged.all()
    np.testing.assert_allclose(w["cost"], reference.cost, rtol=1e-12, atol=0)
    for name in reference.free:
        np.testing.assert_allclose(w["p_" + name], reference.params[name], rtol=1e-12, atol=0, err_msg=name)
        np.testing.assert_allclose(w["s_" + name], reference.stderr[name], rtol=1e-12, atol=0, err_msg=name)


def test_local_range_blocks_cover_the_batch_in_order():
    for n in (1, 2, 5, 8, 9):
        for P in (1, 2, 3, 4):
            blocks = [distributed.local_range(n, p, P) for p in range(P)]
            assert blocks[0][0] == 0 and blocks[-1][1] == n
            assert all(a[1] == b[0] for a, b in zip(blocks, blocks[1:], strict=False))
            assert all(hi - lo <= -(-n // P) for lo, hi in blocks)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="process_id"):
        distributed.local_range(4, 2, 2)
    with pytest.raises(ValueError, match="at least one"):
        distributed.local_range(0, 0, 1)
    with pytest.raises(ValueError, match="together"):
        distributed.initialize("127.0.0.1:1234")
    with pytest.raises(ValueError, match="num_processes"):
        distributed.launch(["-c", "pass"], 0)


def test_launch_sets_the_job_environment_and_pins_cores():
    core = min(os.sched_getaffinity(0))
    env = "os.environ['JAXLAG_PROCESS_ID'], os.environ['JAXLAG_NUM_PROCESSES']"
    code = f"import os; print({env}, *os.sched_getaffinity(0))"
    procs = distributed.launch(["-c", code], 2, cores=[[core], [core]], timeout=TIMEOUT)
    assert [p.stdout.split() for p in procs] == [["0", "2", str(core)], ["1", "2", str(core)]]
    with pytest.raises(ValueError, match="cores"):
        distributed.launch(["-c", "pass"], 2, cores=[[core]])
