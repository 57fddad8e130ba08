"""Benchmark: simulating the cart-pendulum, jaxlag against a closed form, numba, diffrax and scipy.

Run ``python -m benchmarks.simulate [--quick]``. Problem: 10 s, RK4 with dt = 0.01 (1000 steps), both
positions saved at every step, float64, the model's multisine F1 excitation, a batch of ``B`` initial
positions (zero initial velocities), ``B`` = 1, 64, 1024, 16384 (quick: 1, 64).

Candidates
----------
* ``jaxlag``: ``jax.jit(jax.vmap(lambda q0: jaxlag.simulate_core(cart, params, q0, qd0, ts, sig).q))``;
  at B = 1 also the un-vmapped call and the public ``jaxlag.simulate`` (validation included);
* ``closed-form JAX``: hand-written RK4 of the closed-form EOM in ``lax.scan``, vmapped (and un-vmapped
  at B = 1), in two styles: the state as four scalars (struct of arrays under vmap) and as one
  ``(4,)`` vector; the faster of the two at each B is the reference of the ratios;
* ``numba``: the same closed form and RK4 compiled with ``@njit`` (``parallel=False``): a scalar loop
  (B = 1), a loop over the batch of scalar trajectories (AoS) and a time loop with the batch as the
  innermost contiguous loop (SoA);
* ``jaxlag`` with per-trajectory parameters: ``jax.vmap`` over ``(params, q0)`` with ``m1, m2, k, b``
  different for every trajectory (the scalarizer cannot fold them), and the same with the input samples
  passed per trajectory (``jaxlag.Signal(ts, U_b)`` inside the vmapped function; B ≤ 1024);
* ``C limit``: :mod:`benchmarks.c_limit` (``c_limit.c`` built at run time with the system compiler,
  struct of arrays, batch innermost, ``#pragma omp simd`` over blocks of trajectories), IEEE (scalar
  libm) and ``-ffast-math`` (libmvec's vector ``sin``/``cos``), on one thread and on every usable core
  (OpenMP), with the per-trajectory parameters of the row above; every jaxlag row is also reported as a
  percentage of it;
* ``jaxlag scalar=False``: ``simulate_core(..., scalar=False)``, the autodiff EOM without
  :func:`jaxlag.scalarize.scalarize`;
* ``diffrax``: classical RK4 (a ``diffrax.AbstractERK`` with the RK4 Butcher tableau; diffrax 0.7 has
  no built-in RK4) with ``dt0 = 0.01`` and ``SaveAt(ts=ts)``, vmapped, on jaxlag's
  autodiff EOM (``cart.rhs``, what a diffrax user would plug in) and on the closed form; ``Dopri5``
  with ``rtol = 1e-8, atol = 1e-10`` (B = 1, 64); jaxlag's own ``solver="dopri5"`` for reference;
* ``scipy``: ``solve_ivp`` RK45 and DOP853 (``rtol = 1e-8, atol = 1e-10``) at B = 1 with a plain
  Python right-hand side; a batch costs B times as much (serial), so its throughput is the same;
* ``CasADi``: the EOM derived by CasADi from the translated Lagrangian (``jaxlag.casadi``), one RK4
  step as a ``casadi.Function`` (the JAX path's arithmetic and stage inputs), ``mapaccum`` over the
  1000 steps, ``map`` over the batch, called numerically (SX virtual machine), and the same mapped
  function generated as C and compiled (``jit``, ``-O2``), up to B = 1024 (the VM up to B = 64;
  quick: the C code at B = 1, 64 and the VM at B = 1); ``casadi.integrator`` with the ``rk`` (RK4,
  one step per sample) and ``cvodes`` (rtol 1e-8) plugins at B = 1 (full run only).

The biggest batch (B = 16384) skips ``scalar=False`` and diffrax-on-the-closed-form (tens of seconds
per call) and takes 2 repeats after the warm-up (others: 3 to 7); the quick run keeps only the
candidates the targets need (jaxlag, the closed forms, numba) and two CasADi rows, and skips diffrax
(its compile alone takes 2–4 s of the quick run's minute; the diffrax target is then not evaluated).

Throughput is trajectory-steps per second: ``B * 1000 / (seconds per call)`` (output samples for the
adaptive solvers). Compile time is ``jax.jit(f).lower(x).compile()`` for JAX, first call for numba.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

import jaxlag

from . import c_limit
from . import closed_form as cf
from .common import (
    TABLE_ORDER,
    Target,
    benchmark_parser,
    blocking,
    compile_jax,
    environment,
    finish,
    fmt_time,
    log,
    md_table,
    optional_import,
    time_interleaved,
    wait_for_load,
)
from .common import print_report as _print_report

NAME = "simulate"
DT = 0.01
N_STEPS = 1000
SIZES_FULL = (1, 64, 1024, 16384)
SIZES_QUICK = (1, 64)

# settings: (repeats, min_repeats, min_time per sample, time budget per candidate and size)
FULL = {"repeats": 7, "min_repeats": 3, "min_repeats_big": 2, "min_time": 0.05, "budget": 5.0}
QUICK = {"repeats": 5, "min_repeats": 3, "min_repeats_big": 2, "min_time": 0.02, "budget": 0.6}

JAXLAG = "jaxlag (vmap)"
JAXLAG_B1 = "jaxlag (no vmap)"
PUBLIC = "jaxlag.simulate (public)"
CF = "closed-form JAX, scalar state (vmap)"
CF_VEC = "closed-form JAX, vector state (vmap)"
CF_B1 = "closed-form JAX, scalar state (no vmap)"
CF_VEC_B1 = "closed-form JAX, vector state (no vmap)"
JAXLAG_TP = "jaxlag (no vmap), params traced"
CF_VEC_TP = "closed-form JAX, vector state (no vmap), params traced"
CF_VMAP = (CF, CF_VEC)
CF_NOVMAP = (CF_B1, CF_VEC_B1)
NB_SCALAR = "numba scalar loop"
NB_AOS = "numba batch loop (AoS)"
NB_SOA = "numba batch innermost (SoA)"
NOSCALAR = "jaxlag scalar=False (vmap)"
DFX_RK4 = "diffrax RK4, autodiff EOM (vmap)"
DFX_RK4_CF = "diffrax RK4, closed form (vmap)"
DFX_DP5 = "diffrax Dopri5 rtol 1e-8, autodiff EOM"
JL_DP5 = "jaxlag dopri5 rtol 1e-8 (vmap)"
SP_RK45 = "scipy RK45 rtol 1e-8"
SP_DOP853 = "scipy DOP853 rtol 1e-8"
CA_VM = "CasADi RK4: SX step, mapaccum + map"
CA_C = "CasADi RK4: the same, C code (jit)"
CA_RK = "CasADi integrator 'rk' (RK4)"
CA_CVODES = "CasADi integrator 'cvodes' rtol 1e-8"
CASADI = (CA_VM, CA_C, CA_RK, CA_CVODES)
CA_JIT = {
    "jit": True,
    "compiler": "shell",
    "jit_options": {"flags": ["-O2"], "verbose": False},
    "jit_temp_suffix": True,
}
JAXLAG_PP = "jaxlag (vmap), per-trajectory params"
JAXLAG_PPU = "jaxlag (vmap), per-trajectory params and inputs"
PP_MAX_B_INPUTS = 1024  # per-trajectory input samples: B x 1001 x 2 doubles per call (262 MB at B = 16384)
C_IEEE_1 = "C limit, IEEE (scalar libm), 1 thread"
C_IEEE_N = "C limit, IEEE (scalar libm), all cores"
C_FAST_1 = "C limit, fast-math (libmvec), 1 thread"
C_FAST_N = "C limit, fast-math (libmvec), all cores"
C_ROWS = {C_IEEE_1: ("ieee", False), C_IEEE_N: ("ieee", True), C_FAST_1: ("fast", False), C_FAST_N: ("fast", True)}
# relative agreement of the C limit with jaxlag.simulate (max |dq| / max |q| over all trajectories and samples):
# IEEE arithmetic differs by rounding only; -ffast-math reassociates and libmvec's sin/cos are within 4 ulp
C_TOL = {"ieee": 1e-12, "fast": 1e-10}
JAXLAG_ROWS = (JAXLAG, JAXLAG_B1, PUBLIC, JAXLAG_PP, JAXLAG_PPU, JAXLAG_TP, NOSCALAR, JL_DP5)
CA_MAX_B = 1024  # CasADi's map(B) takes ~20 s to build and its VM ~30 s per call at B = 16384
CA_VM_MAX_B = 64  # the VM's throughput is flat in B (~0.5e6 steps/s): 2 s per call at B = 1024


class Setup:
    """The problem: model, parameters, time grid, input samples and a bank of initial positions."""

    def __init__(self, max_batch: int):
        self.cart = jaxlag.models.cart_pendulum()
        self.params = dict(self.cart.defaults)
        self.ts = jnp.asarray(np.arange(N_STEPS + 1) * DT)
        self.U = jnp.asarray(self.cart.metadata["excitation"](self.ts))  # (N+1, 2): F1, F2 = 0
        self.F = self.U[:, 0]
        self.sig = jaxlag.Signal(self.ts, self.U)
        self.qd0 = jnp.zeros(2)
        rng = np.random.default_rng(0)
        self.q0_bank = np.stack(
            [0.05 + 0.05 * rng.uniform(-1, 1, max_batch), 0.2 + 0.3 * rng.uniform(-1, 1, max_batch)], axis=1
        )
        # per-trajectory parameters (the batch-estimation case): m1, m2, k, b within ±20 % of the defaults, l and g
        # fixed; not constant across the batch, so the scalarizer cannot fold them
        self.p_bank = {n: self.params[n] * (1.0 + 0.2 * rng.uniform(-1, 1, max_batch)) for n in ("m1", "m2", "k", "b")}
        self.notes: list[str] = []
        self.signal_inside = self._signal_inside_jit_ok()

    def _signal_inside_jit_ok(self) -> bool:
        """Whether ``jaxlag.Signal(ts, u)`` can be built inside the traced function (the issue's form)."""
        try:
            jax.eval_shape(
                lambda q0: (
                    jaxlag.simulate_core(
                        self.cart, self.params, q0, self.qd0, self.ts, jaxlag.Signal(self.ts, self.U)
                    ).q
                ),
                jnp.zeros(2),
            )
            return True
        except Exception as err:  # noqa: BLE001
            self.notes.append(
                f"jaxlag.Signal(ts, u) built inside the jitted function fails ({type(err).__name__}: "
                f"{str(err).splitlines()[0][:120]}); the benchmark builds the Signal outside "
                "and closes over it (same program)"
            )
            return False

    def signal(self):
        return jaxlag.Signal(self.ts, self.U) if self.signal_inside else self.sig

    def q0(self, B: int):
        return jnp.asarray(self.q0_bank[:B])

    def pp(self, B: int) -> dict:
        """Per-trajectory parameters ``{m1, m2, k, b: (B,)}`` (``l``, ``g`` stay the model's constants)."""
        return {n: jnp.asarray(v[:B]) for n, v in self.p_bank.items()}

    def P_matrix(self, B: int) -> np.ndarray:
        """The same parameters as the C kernel's ``(6, B)`` rows ``m1, m2, k, b, l, g``."""
        rows = [self.p_bank[n][:B] if n in self.p_bank else np.full(B, self.params[n]) for n in cf.P_NAMES]
        return np.ascontiguousarray(np.stack(rows))


# ---------------------------------------------------------------------- candidate builders
def jaxlag_fn(s: Setup, scalar: bool = True, solver: str = "rk4", params=None):
    kw = {} if solver == "rk4" else {"solver": solver, "rtol": 1e-8, "atol": 1e-10}
    params = s.params if params is None else params

    def one(q0):
        return jaxlag.simulate_core(s.cart, params, q0, s.qd0, s.ts, s.signal(), scalar=scalar, **kw).q

    return one


def jaxlag_pp_fn(s: Setup, inputs: bool = False):
    """``(p, q0[, U]) -> q``: per-trajectory parameters (and, with ``inputs``, per-trajectory input samples
    made into a ``jaxlag.Signal`` inside the traced function), for ``vmap``."""
    fixed = {n: v for n, v in s.params.items() if n not in s.p_bank}

    if inputs:

        def one_u(p, q0, U):
            return jaxlag.simulate_core(s.cart, {**fixed, **p}, q0, s.qd0, s.ts, jaxlag.Signal(s.ts, U)).q

        return one_u

    def one(p, q0):
        return jaxlag.simulate_core(s.cart, {**fixed, **p}, q0, s.qd0, s.ts, s.signal()).q

    return one


def closed_form_fn(s: Setup, state: str = "tuple"):
    return lambda q0: cf.jax_positions(s.params, q0, s.qd0, s.F, s.ts, state=state)


_DFX_RK4 = None


def diffrax_rk4(dfx):
    """Classical RK4 as a diffrax ``AbstractERK`` (diffrax 0.7 ships none; this is its documented route
    to a custom explicit method: a Butcher tableau). No embedded error estimate: fixed steps only."""
    global _DFX_RK4
    if _DFX_RK4 is None:
        from diffrax._local_interpolation import ThirdOrderHermitePolynomialInterpolation

        tab = dfx.ButcherTableau(
            a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
            b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
            b_error=np.zeros(4),
            c=np.array([0.5, 0.5, 1.0]),
        )

        class RK4(dfx.AbstractERK):
            tableau: ClassVar = tab
            interpolation_cls: ClassVar[Callable] = ThirdOrderHermitePolynomialInterpolation.from_k

            def order(self, terms):
                return 4

        _DFX_RK4 = RK4
    return _DFX_RK4()


def diffrax_fn(s: Setup, dfx, eom: str, adaptive: bool):
    if eom == "autodiff":
        vf = lambda t, y, args: s.cart.rhs(t, y, s.params, s.sig.evaluate(t))
    else:
        vf = lambda t, y, args: cf.jax_rhs(s.params, y, s.sig.evaluate(t)[0])
    term = dfx.ODETerm(vf)
    saveat = dfx.SaveAt(ts=s.ts)
    if adaptive:
        solver, ctrl, max_steps = dfx.Dopri5(), dfx.PIDController(rtol=1e-8, atol=1e-10), 200_000
    else:
        solver, ctrl, max_steps = diffrax_rk4(dfx), dfx.ConstantStepSize(), 2 * N_STEPS + 16
    t0, t1 = float(s.ts[0]), float(s.ts[-1])

    def one(q0):
        y0 = jnp.concatenate([q0, s.qd0])
        sol = dfx.diffeqsolve(
            term,
            solver,
            t0=t0,
            t1=t1,
            dt0=DT,
            y0=y0,
            saveat=saveat,
            stepsize_controller=ctrl,
            max_steps=max_steps,
            throw=False,
        )
        return sol.ys[:, :2], sol.stats["num_steps"]

    return one


class NumbaPeer:
    def __init__(self, numba, s: Setup):
        t0 = time.perf_counter()
        self.k = cf.build_numba(numba)
        self.F = np.asarray(s.F)
        self.hs = np.diff(np.asarray(s.ts))
        self.P = np.array([s.params[n] for n in cf.P_NAMES])
        # compile every kernel on a tiny problem (numba compiles on first call)
        out1 = np.empty((N_STEPS + 1, 2))
        self.k["traj"](0.0, 0.1, 0.0, 0.0, self.F, self.hs, *self.P, out1)
        Y = np.zeros((2, 4))
        self.k["batch_aos"](Y, self.F, self.hs, self.P, np.empty((2, N_STEPS + 1, 2)))
        self.k["batch_soa"](np.ascontiguousarray(Y.T), self.F, self.hs, self.P, np.empty((N_STEPS + 1, 2, 2)))
        self.build_s = time.perf_counter() - t0

    def scalar(self, q0):
        out = np.empty((N_STEPS + 1, 2))
        return lambda: self.k["traj"](q0[0], q0[1], 0.0, 0.0, self.F, self.hs, *self.P, out) or out

    def aos(self, q0s):
        Y = np.concatenate([q0s, np.zeros_like(q0s)], axis=1)
        out = np.empty((q0s.shape[0], N_STEPS + 1, 2))
        return lambda: self.k["batch_aos"](Y, self.F, self.hs, self.P, out) or out

    def soa(self, q0s):
        Y = np.ascontiguousarray(np.concatenate([q0s, np.zeros_like(q0s)], axis=1).T)
        out = np.empty((N_STEPS + 1, 2, q0s.shape[0]))
        return lambda: self.k["batch_soa"](Y, self.F, self.hs, self.P, out) or out


class CasadiPeer:
    """The cart-pendulum in CasADi: the EOM derived by CasADi from the translated Lagrangian
    (:class:`jaxlag.casadi.CasadiModel`), one RK4 step with the JAX path's arithmetic and stage inputs
    (:func:`identification.ipopt.build_interval_map`, parameters folded in as constants), ``mapaccum``
    over the 1000 steps and ``map`` over the batch, called numerically; optionally the whole mapped
    function generated as C and compiled (CasADi ``jit``, ``-O2``); and ``casadi.integrator`` with the
    fixed-step ``rk`` plugin (RK4, one step per sample) and ``cvodes`` (rtol 1e-8, atol 1e-10), the input
    a linear ``casadi.interpolant`` of the samples (what ``jaxlag.Signal`` does)."""

    def __init__(self, ca, s: Setup):
        from identification.ipopt import build_interval_map
        from jaxlag.casadi import CasadiModel
        from jaxlag.integrators import stage_times

        self.ca = ca
        # the stage inputs (start, midpoint, end of every step), as simulate_core computes them: data, not build
        t_st, _ = jax.jit(stage_times, static_argnums=1)(s.ts, 1)
        Ust = np.asarray(jax.jit(jax.vmap(s.sig.evaluate))(t_st.ravel())).reshape(N_STEPS, -1)
        t0 = time.perf_counter()
        self.model = cm = CasadiModel(s.cart)
        self.translate_s = cm.timings["total_s"]
        F = build_interval_map(cm, 1)
        x, Us, a, b = ca.SX.sym("x", 4), ca.SX.sym("U", 3 * s.cart.n_inputs), ca.SX.sym("t0"), ca.SX.sym("t1")
        self.p = ca.DM(cm.param_vector(s.params))
        step = ca.Function("rk4_step", [x, Us, a, b], [F(x, self.p, Us, a, b)])
        self.traj = step.mapaccum("rk4_traj", N_STEPS)
        self.step_instructions = int(step.n_instructions())
        ts = np.asarray(s.ts)
        self.args = (ca.DM(Ust.T), ca.DM(ts[:-1]).T, ca.DM(ts[1:]).T)
        self.ts = ts
        self.U = np.asarray(s.U)
        self.build_s = time.perf_counter() - t0

    def x0(self, q0s):
        return self.ca.DM(np.concatenate([q0s, np.zeros_like(q0s)], axis=1).T)  # (4, B)

    def mapped(self, q0s, jit: bool):
        """``(call, build seconds)``: ``traj.map(B)`` (VM) or the same as one C-compiled Function."""
        ca, B = self.ca, q0s.shape[0]
        t0 = time.perf_counter()
        fn = self.traj.map(B) if B > 1 else self.traj
        if jit:
            xs = ca.MX.sym("x", 4, B)
            ins = [ca.MX.sym(n, *a.shape) for n, a in zip(("U", "t0", "t1"), self.args, strict=True)]
            from jaxlag.casadi import with_jit_directory

            # with_jit_directory: the build files go to a temporary directory, not the working directory
            fn = ca.Function("rk4_batch", [xs, *ins], [fn(xs, *ins)], with_jit_directory(CA_JIT))
        X0 = self.x0(q0s)
        build = time.perf_counter() - t0
        return (lambda: fn(X0, *self.args)), build

    def integrator(self, plugin: str, q0):
        """``(call, build seconds, info)`` for ``casadi.integrator`` at B = 1."""
        ca = self.ca
        t0 = time.perf_counter()
        x, t = ca.MX.sym("x", 4), ca.MX.sym("t")
        F1 = ca.interpolant("F1", "linear", [self.ts], self.U[:, 0])
        u = ca.vertcat(
            F1(t), *[ca.interpolant(f"u{j}", "linear", [self.ts], self.U[:, j])(t) for j in range(1, self.U.shape[1])]
        )
        ode = self.model.rhs(t, x, self.p, u)
        opts = (
            {"number_of_finite_elements": 1}
            if plugin == "rk"
            else {"reltol": 1e-8, "abstol": 1e-10, "max_num_steps": 200_000}
        )
        integ = ca.integrator(
            f"{plugin}_int", plugin, {"x": x, "t": t, "ode": ode}, float(self.ts[0]), self.ts[1:], opts
        )
        x0 = self.x0(q0[None, :])
        build = time.perf_counter() - t0
        info: dict[str, Any] = {}

        def run():
            out = integ(x0=x0)["xf"]
            if plugin == "cvodes":
                info["mean_steps"] = float(integ.stats()["nsteps"])
            return out

        return run, build, info

    @staticmethod
    def positions(out, q0s) -> np.ndarray:
        """``(B, N+1, 2)`` positions from a ``(4, N*B)`` CasADi output (the initial positions prepended)."""
        B = q0s.shape[0]
        X = np.asarray(out).reshape(4, B, N_STEPS)
        q = np.transpose(X[:2], (1, 2, 0))
        return np.concatenate([np.asarray(q0s)[:, None, :], q], axis=1)


def scipy_fn(s: Setup, method: str):
    from scipy.integrate import solve_ivp

    f = cf.py_rhs_factory(s.params, s.ts, s.F)
    ts = np.asarray(s.ts)
    y0 = np.concatenate([s.q0_bank[0], [0.0, 0.0]])
    info: dict[str, Any] = {}

    def run():
        sol = solve_ivp(f, (ts[0], ts[-1]), y0, method=method, t_eval=ts, rtol=1e-8, atol=1e-10)
        info.update(nfev=int(sol.nfev), status=int(sol.status))
        return sol.y[:2].T

    return run, info


# ---------------------------------------------------------------------- the run
def _maxdiff(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))))


def run(
    quick: bool = False, sizes=None, write: bool = True, settings: dict | None = None, out_dir: str | None = None
) -> dict[str, Any]:
    t_start = time.perf_counter()
    doc = environment()
    sizes = tuple(sizes or (SIZES_QUICK if quick else SIZES_FULL))
    cfg = dict(QUICK if quick else FULL, **(settings or {}))
    doc.update(
        name=NAME,
        quick=quick,
        sizes=list(sizes),
        timing=cfg,
        problem={
            "model": "cart_pendulum",
            "duration_s": N_STEPS * DT,
            "dt": DT,
            "steps": N_STEPS,
            "solver": "rk4",
            "saved": "q at every step",
            "dtype": "float64",
            "input": "multisine F1 (cart.metadata['excitation'])",
        },
    )
    s = Setup(max(sizes))
    numba = optional_import("numba")
    dfx = optional_import("diffrax")
    notes = s.notes
    if numba is None:
        notes.append("numba is not importable: numba peers skipped")
    if dfx is None:
        notes.append("diffrax is not importable: diffrax peers skipped")
    nb = NumbaPeer(numba, s) if numba is not None else None
    if nb is not None:
        log(f"numba kernels built in {nb.build_s:.2f} s")
    casadi = optional_import("casadi")
    cap = CasadiPeer(casadi, s) if casadi is not None else None
    if cap is None:
        notes.append("casadi is not importable: CasADi peers skipped")
    else:
        log(f"CasADi model and RK4 step built in {cap.build_s:.2f} s (translation {cap.translate_s:.3f} s)")
        if max(sizes) > CA_MAX_B:
            notes.append(
                f"CasADi RK4 peers run up to B = {CA_MAX_B} (the VM up to B = {CA_VM_MAX_B}, its throughput "
                "is flat in B): at B = 16384 building CasADi's map(B) alone takes ~20 s and the VM needs "
                "~30 s per call"
            )

    kernels = {fl: c_limit.build(fl) for fl in c_limit.FLAVOURS}
    nt = c_limit.threads()
    doc["c_limit"] = {
        "threads_all_cores": nt,
        "builds": {
            fl: (k.info() if k is not None else {"error": c_limit.UNAVAILABLE[fl]}) for fl, k in kernels.items()
        },
        "tolerance_rel": C_TOL,
        "source": "benchmarks/c_limit.c",
    }
    for fl, k in kernels.items():
        if k is None:
            notes.append(
                f"C limit ({c_limit.LABELS[fl]}) not built: {c_limit.UNAVAILABLE[fl]}; its rows and targets skip"
            )
        else:
            log(
                f"C limit {fl}: built in {k.build_s:.2f} s, {len(k.vectorized_loops)} loops vectorized, "
                f"vector math {k.vector_math_symbols or 'none'}"
            )
    if nt < 2:
        notes.append("one usable core: the C limit's all-cores rows are the 1-thread rows and are not repeated")

    results: dict[str, dict[int, dict[str, Any]]] = {}
    checks: dict[int, dict[str, float]] = {}
    c_checks: dict[int, dict[str, float]] = {}

    def put(name, B, **kw):
        results.setdefault(name, {})[B] = kw

    for B in sizes:
        log(f"B = {B}: compiling ...")
        q0s = s.q0(B)
        jax_cands: dict[str, tuple] = {
            JAXLAG: (jax.vmap(jaxlag_fn(s)), q0s),
            CF: (jax.vmap(closed_form_fn(s)), q0s),
            CF_VEC: (jax.vmap(closed_form_fn(s, "vector")), q0s),
        }
        if B == 1:
            jax_cands[JAXLAG_B1] = (jaxlag_fn(s), q0s[0])
            jax_cands[CF_B1] = (closed_form_fn(s), q0s[0])
            jax_cands[CF_VEC_B1] = (closed_form_fn(s, "vector"), q0s[0])
        if B == 1 and not quick:
            pj = {k: jnp.asarray(v) for k, v in s.params.items()}
            jax_cands[JAXLAG_TP] = (lambda q0, p: jaxlag_fn(s, params=p)(q0), q0s[0], pj)
            jax_cands[CF_VEC_TP] = (lambda q0, p: cf.jax_positions(p, q0, s.qd0, s.F, s.ts, state="vector"), q0s[0], pj)
        # per-trajectory parameters (and, up to PP_MAX_B_INPUTS, per-trajectory input samples: B copies of the
        # multisine passed as data, so the row can be checked against the shared-input one)
        pp = s.pp(B)
        jax_cands[JAXLAG_PP] = (jax.vmap(jaxlag_pp_fn(s)), pp, q0s)
        if B <= PP_MAX_B_INPUTS:
            UB = jnp.broadcast_to(s.U, (B, *s.U.shape)) + 0.0
            jax_cands[JAXLAG_PPU] = (jax.vmap(jaxlag_pp_fn(s, inputs=True)), pp, q0s, UB)
        # the quick run keeps only what the targets need; the biggest batch skips the slow extras
        extras = not quick and B <= 1024
        if extras:
            jax_cands[NOSCALAR] = (jax.vmap(jaxlag_fn(s, scalar=False)), q0s)
        if dfx is not None and not quick:  # the quick run skips diffrax (its compile: 2-4 s)
            jax_cands[DFX_RK4] = (jax.vmap(diffrax_fn(s, dfx, "autodiff", False)), q0s)
            if extras:
                jax_cands[DFX_RK4_CF] = (jax.vmap(diffrax_fn(s, dfx, "closed", False)), q0s)
            if B <= 64 and not quick:
                jax_cands[DFX_DP5] = (jax.vmap(diffrax_fn(s, dfx, "autodiff", True)), q0s)
        if B <= 64 and not quick:
            jax_cands[JL_DP5] = (jax.vmap(jaxlag_fn(s, solver="dopri5")), q0s)
        compiled = {}
        for name, (fn, *args) in jax_cands.items():
            c = compile_jax(fn, *args)
            compiled[name] = (c, args)
            log(f"  {name}: compile {c.total_s:.2f} s (trace+lower {c.lower_s:.2f} s)")
        cands = {name: blocking(c.call, *args) for name, (c, args) in compiled.items()}
        if B == 1:
            q0np, qd0np, Unp, tsnp = np.asarray(q0s[0]), np.zeros(2), np.asarray(s.U), np.asarray(s.ts)
            t0 = time.perf_counter()
            tr = jaxlag.simulate(system=s.cart, params=s.params, q0=q0np, qd0=qd0np, ts=tsnp, inputs=Unp)
            jax.block_until_ready(tr.q)
            first_call = time.perf_counter() - t0
            cands[PUBLIC] = lambda q0=q0np, qd0=qd0np, ts=tsnp, U=Unp: jax.block_until_ready(
                jaxlag.simulate(system=s.cart, params=s.params, q0=q0, qd0=qd0, ts=ts, inputs=U).q
            )
        q0np_b = np.asarray(q0s)
        if nb is not None:
            if B == 1:
                cands[NB_SCALAR] = nb.scalar(q0np_b[0])
            cands[NB_AOS] = nb.aos(q0np_b)
            cands[NB_SOA] = nb.soa(q0np_b)
        c_info: dict[str, dict] = {}
        Pm = s.P_matrix(B)
        Y0 = np.ascontiguousarray(np.concatenate([q0np_b, np.zeros_like(q0np_b)], axis=1).T)
        hs = np.diff(np.asarray(s.ts))
        for name, (fl, all_cores) in C_ROWS.items():
            k = kernels[fl]
            if k is None or (all_cores and nt < 2):
                continue
            n_thr = nt if all_cores else 1
            cands[name] = k.simulator(Pm, Y0, np.asarray(s.F), hs, n_thr)
            c_info[name] = {"threads": n_thr, "flavour": fl, "compile_s": k.build_s, "compile_note": "C build"}
        ca_build: dict[str, float] = {}
        ca_info: dict[str, dict] = {}
        if cap is not None and B <= CA_MAX_B and (not quick or B <= 64):
            want = [(CA_C, True)] + ([(CA_VM, False)] if B <= (1 if quick else CA_VM_MAX_B) else [])
            for name, jit in want:
                try:
                    cands[name], ca_build[name] = cap.mapped(q0np_b, jit)
                except Exception as err:  # noqa: BLE001 - jit needs a working C compiler
                    if not jit:
                        raise
                    notes.append(f"{name} skipped at B={B}: {type(err).__name__}: {str(err).strip()[:160]}")
            if B == 1 and not quick:
                for name, plugin in ((CA_RK, "rk"), (CA_CVODES, "cvodes")):
                    cands[name], ca_build[name], ca_info[name] = cap.integrator(plugin, q0np_b[0])
        sp_info = {}
        if B == 1 and not quick:
            for name, method in ((SP_RK45, "RK45"), (SP_DOP853, "DOP853")):
                cands[name], sp_info[name] = scipy_fn(s, method)
        log(f"B = {B}: timing {len(cands)} candidates interleaved ...")
        outs: dict[str, Any] = {}
        timings = time_interleaved(
            cands,
            repeats=cfg["repeats"],
            min_repeats=cfg["min_repeats"] if B < 16384 else cfg["min_repeats_big"],
            min_time=cfg["min_time"],
            budget=cfg["budget"],
            seed=B,
            outputs=outs,
        )
        for name, tm in timings.items():
            per_call = tm.median
            extra: dict[str, Any] = {}
            if name in compiled:
                c = compiled[name][0]
                extra.update(compile_s=c.total_s, lower_s=c.lower_s, xla_compile_s=c.compile_s)
            elif name == PUBLIC:
                extra.update(first_call_s=first_call, compile_s=first_call - per_call)
            elif name in (NB_SCALAR, NB_AOS, NB_SOA) and nb is not None:
                extra.update(compile_s=nb.build_s, compile_note="numba build of all kernels (first calls)")
            elif name in ca_build:
                extra.update(
                    compile_s=cap.build_s + ca_build[name],
                    build_s=ca_build[name],
                    model_and_step_build_s=cap.build_s,
                    compile_note="CasadiModel + RK4 step (once) + map(B) [+ C compile] for this B",
                )
            if name in c_info:
                extra.update(c_info[name])
            if name in sp_info:
                extra.update(sp_info[name], extrapolated="B trajectories cost B times as much (serial loop)")
            put(name, B, seconds=per_call, steps_per_s=B * N_STEPS / per_call, timing=tm, **extra)

        # correctness: the last output of every candidate's timed calls, compared with jaxlag
        ref = np.asarray(outs.pop(JAXLAG))
        ref_pp = np.asarray(outs.pop(JAXLAG_PP))
        chk: dict[str, float] = {}
        cchk: dict[str, float] = {}
        for name, out in outs.items():
            if name in C_ROWS:  # (N+1, 2, B) against the per-trajectory-params jaxlag row, relative
                d = _maxdiff(np.transpose(out, (2, 0, 1)), ref_pp)
                chk[name] = d
                cchk[name] = d / float(np.max(np.abs(ref_pp)))
                continue
            if name == JAXLAG_PPU:
                chk[name] = _maxdiff(out, ref_pp)
                continue
            if isinstance(out, tuple):  # diffrax: (ys, num_steps)
                out, nsteps = out
                results[name][B]["mean_steps"] = float(np.mean(np.asarray(nsteps)))
            if name in CASADI:
                out = CasadiPeer.positions(out, q0np_b)
                if "mean_steps" in ca_info.get(name, {}):
                    results[name][B]["mean_steps"] = ca_info[name]["mean_steps"]
            out = np.asarray(out)
            if name == NB_SOA:
                out = np.transpose(out, (2, 0, 1))
            chk[name] = _maxdiff(out, ref if out.ndim == 3 else ref[0])
        checks[B] = chk
        c_checks[B] = cchk
        del ref, ref_pp, outs, cands, compiled
    doc["results"] = results
    doc["max_abs_diff_vs_jaxlag"] = checks
    doc["c_limit"]["max_rel_diff_vs_jaxlag"] = c_checks
    doc["numba_build_s"] = nb.build_s if nb is not None else None
    if cap is not None:
        doc["casadi"] = {
            "model_and_step_build_s": cap.build_s,
            "translate_s": cap.translate_s,
            "step_instructions": cap.step_instructions,
            "max_batch": CA_MAX_B,
        }
    doc["notes"] = notes
    doc["ratios"] = ratios(results, sizes)
    doc["targets"] = targets(doc, quick)
    doc["tables"] = tables(doc)
    return finish(doc, NAME, t_start, write, out_dir)


def _get(results, name, B, key="seconds"):
    return results.get(name, {}).get(B, {}).get(key)


def _best(results, names, B):
    """``(seconds, name)`` of the fastest of ``names`` at ``B``."""
    vals = [(_get(results, n, B), n) for n in names if _get(results, n, B) is not None]
    return min(vals) if vals else (None, None)


def _best_numba(results, B):
    names = [NB_SCALAR] if B == 1 else [NB_AOS, NB_SOA]
    vals = [(_get(results, n, B, "steps_per_s"), n) for n in names if _get(results, n, B) is not None]
    return max(vals) if vals else (None, None)


def ratios(results, sizes) -> dict[int, dict[str, Any]]:
    out = {}
    for B in sizes:
        jl = _get(results, JAXLAG, B)
        r: dict[str, Any] = {}
        if jl is None:
            continue
        cf_t, cf_n = _best(results, CF_VMAP, B)
        r["jaxlag_over_closed_form_time"] = jl / cf_t
        r["closed_form_reference"] = cf_n
        if B == 1 and _get(results, JAXLAG_B1, B):
            jl1 = _get(results, JAXLAG_B1, B)
            cf1_t, cf1_n = _best(results, CF_NOVMAP, B)
            r["jaxlag_novmap_over_closed_form_time"] = jl1 / cf1_t
            r["closed_form_novmap_reference"] = cf1_n
            r["public_over_core_time"] = _get(results, PUBLIC, B) / jl1
        nbt, nbn = _best_numba(results, B)
        if nbt:
            r["jaxlag_pct_of_numba"] = 100.0 * _get(results, JAXLAG, B, "steps_per_s") / nbt
            r["numba_reference"] = nbn
            if B == 1 and _get(results, JAXLAG_B1, B):
                r["jaxlag_novmap_pct_of_numba"] = 100.0 * _get(results, JAXLAG_B1, B, "steps_per_s") / nbt
        for key, name in (
            ("jaxlag_over_diffrax_rk4_autodiff", DFX_RK4),
            ("jaxlag_over_diffrax_rk4_closed_form", DFX_RK4_CF),
        ):
            if _get(results, name, B):
                r[key] = _get(results, name, B) / jl  # throughput ratio = inverse time ratio
        for key, name in (
            ("jaxlag_over_casadi_vm", CA_VM),
            ("jaxlag_over_casadi_c", CA_C),
            ("jaxlag_over_casadi_rk", CA_RK),
        ):
            if _get(results, name, B):
                r[key] = _get(results, name, B) / jl
        if _get(results, NOSCALAR, B):
            r["scalarize_speedup"] = _get(results, NOSCALAR, B) / jl
        # every jaxlag figure as a fraction of the C limit at the same B (throughput, %), per flavour and cores
        lim = {n: _get(results, n, B, "steps_per_s") for n in C_ROWS if _get(results, n, B)}
        if lim:
            r["pct_of_c_limit"] = {
                n: {c: 100.0 * _get(results, n, B, "steps_per_s") / v for c, v in lim.items()}
                for n in JAXLAG_ROWS
                if _get(results, n, B)
            }
        if _get(results, JAXLAG_TP, B) and _get(results, CF_VEC_TP, B):
            r["traced_params_jaxlag_over_closed_form_time"] = _get(results, JAXLAG_TP, B) / _get(results, CF_VEC_TP, B)
            r["traced_params_slowdown_jaxlag"] = _get(results, JAXLAG_TP, B) / _get(results, JAXLAG_B1, B)
            r["traced_params_slowdown_closed_form"] = _get(results, CF_VEC_TP, B) / _get(results, CF_VEC_B1, B)
        out[B] = r
    return out


def targets(doc, quick: bool) -> list[Target]:
    res, rat, sizes = doc["results"], doc["ratios"], doc["sizes"]
    Bmax = max(sizes)
    note_big = "" if Bmax == 16384 else f"quick run: measured at B={Bmax}, not 16384"
    t: list[Target] = []
    r = rat.get(Bmax, {})
    pct = r.get("jaxlag_pct_of_numba")
    vs = f"vs {r.get('numba_reference')}" if pct else ""
    t.append(
        Target(
            "simulate B=16384 throughput",
            "≥ 25 % of numba",
            fmt_pct(pct),
            pct / 100 if pct else None,
            None if pct is None else pct >= 25.0,
            "; ".join(x for x in (vs, note_big) if x),
        )
    )
    r1 = rat.get(1, {})
    p1 = r1.get("jaxlag_novmap_pct_of_numba", r1.get("jaxlag_pct_of_numba"))
    t.append(
        Target(
            "simulate B=1 throughput",
            "≥ 25 % of scalar numba",
            fmt_pct(p1),
            p1 / 100 if p1 else None,
            None if p1 is None else p1 >= 25.0,
            "un-vmapped jaxlag vs numba scalar loop",
        )
    )
    big = [B for B in sizes if B >= 64]
    worst = max((rat[B]["jaxlag_over_closed_form_time"], B) for B in big) if big else None
    if worst:
        t.append(
            Target(
                "autodiff EOM vs closed form, B ≥ 64",
                "time ≤ 1.1× closed form",
                f"{worst[0]:.2f}× (worst, at B={worst[1]})",
                worst[0],
                worst[0] <= 1.1,
                "; ".join(
                    f"B={B}: {rat[B]['jaxlag_over_closed_form_time']:.2f}× vs "
                    f"{rat[B]['closed_form_reference'].split(',')[1].split('(')[0].strip()}"
                    for B in big
                ),
            )
        )
    if 1 in rat:
        x = rat[1].get("jaxlag_novmap_over_closed_form_time", rat[1]["jaxlag_over_closed_form_time"])
        t.append(
            Target(
                "autodiff EOM vs closed form, B=1",
                "time ≤ 1.5× closed form",
                f"{x:.2f}×",
                x,
                x <= 1.5,
                f"un-vmapped, vs {rat[1].get('closed_form_novmap_reference')}; vmapped: "
                f"{rat[1]['jaxlag_over_closed_form_time']:.2f}×",
            )
        )
    comp = [(res[JAXLAG][B]["compile_s"], B) for B in sizes if B in res.get(JAXLAG, {})]
    if 1 in res.get(JAXLAG_B1, {}):
        comp.append((res[JAXLAG_B1][1]["compile_s"], "1 (no vmap)"))
    if comp:
        worst_c = max(comp, key=lambda c: c[0])
        t.append(
            Target(
                "simulate compile",
                "≤ 1 s",
                f"{worst_c[0]:.2f} s (worst, B={worst_c[1]})",
                worst_c[0],
                worst_c[0] <= 1.0,
                "; ".join(f"B={b}: {c:.2f} s" for c, b in comp),
            )
        )
    d = r.get("jaxlag_over_diffrax_rk4_autodiff")
    dcf = r.get("jaxlag_over_diffrax_rk4_closed_form")
    t.append(
        Target(
            "jaxlag vs diffrax fixed-step, B=16384",
            "≥ 10× throughput",
            f"{d:.1f}×" if d else "not run",
            d,
            None if d is None else d >= 10.0,
            "skipped in the quick run"
            if quick and d is None
            else "; ".join(
                x
                for x in (
                    "diffrax on the same autodiff EOM (cart.rhs)",
                    note_big,
                    f"diffrax on the closed form: {dcf:.1f}×" if dcf else "",
                )
                if x
            ),
        )
    )
    chk = doc["max_abs_diff_vs_jaxlag"]
    peers = (CF, CF_VEC, CF_B1, CF_VEC_B1, NB_SCALAR, NB_AOS, NB_SOA)
    worst = max((v for c in chk.values() for k, v in c.items() if k in peers), default=None)
    t.append(
        Target(
            "trajectories agree: jaxlag, closed form, numba",
            "max abs Δq < 1e-10",
            "—" if worst is None else f"{worst:.2e}",
            None if worst is None else worst / 1e-10,
            None if worst is None else worst < 1e-10,
            "all B, all trajectories, all samples",
        )
    )
    t += c_limit_targets(doc)
    return t


def _c_skip(doc, flavour) -> str:
    b = doc.get("c_limit", {}).get("builds", {}).get(flavour, {})
    return f"C limit not built: {b['error']}" if "error" in b else "C limit row not measured"


def c_limit_targets(doc) -> list[Target]:
    """The issue's targets against the C limit (per-trajectory parameters) and its agreement with jaxlag."""
    res, rat, sizes = doc["results"], doc["ratios"], doc["sizes"]
    Bmax = max(sizes)
    note_big = "" if Bmax == 16384 else f"quick run: measured at B={Bmax}, not 16384"
    t: list[Target] = []
    lim_name = C_FAST_N if _get(res, C_FAST_N, Bmax) else C_FAST_1
    pct = rat.get(Bmax, {}).get("pct_of_c_limit", {}).get(JAXLAG_PP, {}).get(lim_name)
    thr = _get(res, lim_name, Bmax, "threads")
    t.append(
        Target(
            "simulate per-trajectory params, B=16384",
            "≥ 25 % of the fast-math C limit, same cores",
            fmt_pct(pct),
            None if pct is None else pct / 100,
            None if pct is None else pct >= 25.0,
            "; ".join(
                x
                for x in (
                    f"jaxlag {_get(res, JAXLAG_PP, Bmax, 'steps_per_s'):.3g} vs C "
                    f"{_get(res, lim_name, Bmax, 'steps_per_s'):.3g} "
                    f"steps/s ({thr} thread{'s' if thr != 1 else ''})"
                    if pct is not None
                    else _c_skip(doc, "fast"),
                    note_big,
                )
                if x
            ),
        )
    )
    p1 = None
    if _get(res, C_IEEE_1, 1) and _get(res, JAXLAG_B1, 1):
        p1 = 100.0 * _get(res, JAXLAG_B1, 1, "steps_per_s") / _get(res, C_IEEE_1, 1, "steps_per_s")
    t.append(
        Target(
            "simulate B=1 vs the scalar IEEE C kernel",
            "≥ 50 % of its throughput",
            fmt_pct(p1),
            None if p1 is None else p1 / 100,
            None if p1 is None else p1 >= 50.0,
            "un-vmapped jaxlag (params constant) vs C IEEE, 1 thread, B=1" if p1 is not None else _c_skip(doc, "ieee"),
        )
    )
    cc = doc.get("c_limit", {}).get("max_rel_diff_vs_jaxlag", {})
    for fl, tol in C_TOL.items():
        vals = [v for c in cc.values() for n, v in c.items() if C_ROWS[n][0] == fl]
        worst = max(vals) if vals else None
        t.append(
            Target(
                f"C limit ({c_limit.LABELS[fl]}) agrees with jaxlag.simulate",
                f"max rel. Δq ≤ {tol:.0e}",
                "—" if worst is None else f"{worst:.2e}",
                None if worst is None else worst / tol,
                None if worst is None else worst <= tol,
                "per-trajectory params, every B, trajectory and sample; relative to max |q|"
                if worst is not None
                else _c_skip(doc, fl),
            )
        )
    fast = doc.get("c_limit", {}).get("builds", {}).get("fast", {})
    syms = fast.get("vector_math_symbols")
    t.append(
        Target(
            "C limit fast-math: sin/cos are vector calls",
            "libmvec symbols imported",
            ", ".join(syms) if syms else ("not built" if "error" in fast else "none"),
            None,
            None if "error" in fast or not fast else bool(syms),
            f"{len(fast.get('vectorized_loops', []))} loops vectorized (-fopt-info-vec)"
            if "error" not in fast and fast
            else _c_skip(doc, "fast"),
        )
    )
    return t


def fmt_pct(p):
    return "—" if p is None else f"{p:.1f} %"


ORDER = (
    JAXLAG,
    JAXLAG_B1,
    PUBLIC,
    CF,
    CF_VEC,
    CF_B1,
    CF_VEC_B1,
    JAXLAG_TP,
    CF_VEC_TP,
    NB_SCALAR,
    NB_AOS,
    NB_SOA,
    NOSCALAR,
    DFX_RK4,
    DFX_RK4_CF,
    DFX_DP5,
    JL_DP5,
    SP_RK45,
    SP_DOP853,
    CA_VM,
    CA_C,
    CA_RK,
    CA_CVODES,
    JAXLAG_PP,
    JAXLAG_PPU,
    C_IEEE_1,
    C_IEEE_N,
    C_FAST_1,
    C_FAST_N,
)


def tables(doc) -> dict[str, str]:
    res, sizes, rat, chk = doc["results"], doc["sizes"], doc["ratios"], doc["max_abs_diff_vs_jaxlag"]
    names = [n for n in ORDER if n in res]
    thr = [[n] + [_get(res, n, B, "steps_per_s") for B in sizes] for n in names]
    per = [[n] + [fmt_time(_get(res, n, B)) for B in sizes] for n in names]
    comp = [
        [n] + [fmt_time(_get(res, n, B, "compile_s")) for B in sizes] for n in names if n not in (SP_RK45, SP_DOP853)
    ]
    hdr = ["candidate"] + [f"B={B}" for B in sizes]
    ratio_rows = []
    for B in sizes:
        r = rat.get(B, {})
        c = chk.get(B, {})
        nbdiff = max((c[k] for k in (NB_SCALAR, NB_AOS, NB_SOA) if k in c), default=None)
        cfdiff = max((c[k] for k in CF_VMAP + CF_NOVMAP if k in c), default=None)
        ratio_rows.append(
            [
                f"B={B}",
                r.get("jaxlag_over_closed_form_time"),
                r.get("jaxlag_novmap_over_closed_form_time"),
                fmt_pct(r.get("jaxlag_pct_of_numba")),
                fmt_pct(r.get("jaxlag_novmap_pct_of_numba")),
                r.get("jaxlag_over_diffrax_rk4_autodiff"),
                r.get("jaxlag_over_diffrax_rk4_closed_form"),
                r.get("jaxlag_over_casadi_vm"),
                r.get("jaxlag_over_casadi_c"),
                r.get("scalarize_speedup"),
                cfdiff,
                nbdiff,
            ]
        )
    ratio_hdr = [
        "B",
        "jaxlag / best closed-form time",
        "(no vmap)",
        "jaxlag % of numba",
        "(no vmap)",
        "× diffrax RK4 (autodiff EOM)",
        "× diffrax RK4 (closed form)",
        "× CasADi RK4",
        "× CasADi RK4 (C)",
        "scalarize speed-up",
        "max abs Δq vs closed form",
        "max abs Δq vs numba",
    ]
    other = []
    for B in sizes:
        for n, v in chk.get(B, {}).items():
            if n in CF_VMAP + CF_NOVMAP + (NB_SCALAR, NB_AOS, NB_SOA):
                continue
            steps = _get(res, n, B, "mean_steps") or _get(res, n, B, "nfev")
            other.append([f"B={B}", n, v, steps])
    r1 = rat.get(1, {})
    tp = ""
    if "traced_params_jaxlag_over_closed_form_time" in r1:
        tp = (
            "Parameters as constants (the rows above) or as runtime arguments (as inside a fit), B = 1, no "
            "vmap\n\n"
            + md_table(
                ["", "params constant", "params traced", "slow-down"],
                [
                    [
                        "jaxlag",
                        fmt_time(_get(res, JAXLAG_B1, 1)),
                        fmt_time(_get(res, JAXLAG_TP, 1)),
                        r1["traced_params_slowdown_jaxlag"],
                    ],
                    [
                        "closed-form JAX, vector state",
                        fmt_time(_get(res, CF_VEC_B1, 1)),
                        fmt_time(_get(res, CF_VEC_TP, 1)),
                        r1["traced_params_slowdown_closed_form"],
                    ],
                    [
                        "jaxlag / closed form",
                        r1.get("jaxlag_novmap_over_closed_form_time"),
                        r1["traced_params_jaxlag_over_closed_form_time"],
                        "—",
                    ],
                ],
            )
        )
    return {
        **c_limit_tables(doc),
        "params_traced": tp,
        "throughput": "Throughput, trajectory-steps/s (median; higher is better)\n\n" + md_table(hdr, thr),
        "per_call": "Time per call (median after warm-up)\n\n" + md_table(hdr, per),
        "compile": "Compile time (jit lower+compile; numba: build of all kernels; public simulate: first call "
        "minus a steady call; CasADi: model, step, map(B) and C compile)\n\n" + md_table(hdr, comp),
        "ratios": "Ratios (same run) and correctness (max abs difference of q, all trajectories)\n\n"
        + md_table(ratio_hdr, ratio_rows),
        "other_diffs": "Other candidates vs jaxlag RK4 (max abs Δq; adaptive solvers differ by RK4's own error; "
        "last column: mean steps (diffrax/jaxlag dopri5, cvodes) or nfev (scipy))\n\n"
        + md_table(["B", "candidate", "max abs Δq", "steps / nfev"], other, align="llrr"),
    }


def c_limit_tables(doc) -> dict[str, str]:
    """The C limit: how it was built (the vectorization evidence) and every jaxlag figure as a fraction of it."""
    cl = doc.get("c_limit")
    if not cl:
        return {}
    res, rat, sizes = doc["results"], doc["ratios"], doc["sizes"]
    rows = []
    for fl, b in cl["builds"].items():
        if "error" in b:
            rows.append([c_limit.LABELS[fl], "not built: " + b["error"], "—", "—", "—", "—"])
            continue
        flags = b["commands"][0].split(" -fPIC")[0].split(" ", 1)[1]
        worst = max(
            (v for c in cl.get("max_rel_diff_vs_jaxlag", {}).values() for n, v in c.items() if C_ROWS[n][0] == fl),
            default=None,
        )
        rows.append(
            [
                c_limit.LABELS[fl],
                f"`{os.path.basename(b['compiler'])} {flags}` ({b['compiler_version']}; OpenMP {b['openmp'] or 'off'}; "
                f"widest SIMD enabled {8 * b['simd_bytes']}-bit, loops vectorized with "
                f"{8 * b.get('vector_bytes_used', 0)}-bit vectors)",
                fmt_time(b["build_s"]),
                str(len(b["vectorized_loops"])),
                ", ".join(f"`{x}`" for x in b["vector_math_symbols"]) or "none (scalar libm calls)",
                worst,
            ]
        )
    build = (
        f"The C limit (`benchmarks/c_limit.c`, built at run time; all cores = {cl['threads_all_cores']} OpenMP "
        "threads): compiler flags, loops vectorized (`-fopt-info-vec`), the vector-math symbols the library "
        "imports, and its agreement with jaxlag.simulate (per-trajectory params, max |Δq| / max |q|)\n\n"
        + md_table(
            ["flavour", "built with", "build", "loops vectorized", "vector sin/cos", "max rel. Δq vs jaxlag"],
            rows,
            align="llrrlr",
        )
    )
    frac = []
    cols = [n for n in C_ROWS if any(_get(res, n, B) for B in sizes)]
    for B in sizes:
        pc = rat.get(B, {}).get("pct_of_c_limit", {})
        for n in JAXLAG_ROWS:
            if n in pc:
                frac.append([f"B={B}", n, _get(res, n, B, "steps_per_s"), *[fmt_pct(pc[n].get(c)) for c in cols]])
    out = {"c_build": build}
    if frac:
        out["c_limit"] = (
            "jaxlag as a fraction of the C limit (throughput %, same B; the C kernel takes per-trajectory "
            "parameters; 'all cores' rows against jaxlag, which may use every core of the process)\n\n"
            + md_table(
                ["B", "jaxlag candidate", "steps/s", *[f"% of {c[len('C limit, ') :]}" for c in cols]],
                frac,
                align="ll" + "r" * (1 + len(cols)),
            )
        )
    return out


def print_report(doc) -> None:
    _print_report(doc, "simulate", TABLE_ORDER["simulate"])


def main(argv=None) -> dict:
    ap = benchmark_parser(
        "python -m benchmarks.simulate",
        __doc__.splitlines()[0],
        "B = 1, 64, fewer repeats, no diffrax",
        "simulate.json",
    )
    ap.add_argument("--sizes", type=int, nargs="+", help="override the batch sizes")
    a = ap.parse_args(argv)
    wait_for_load(a.max_load, a.max_wait)
    doc = run(quick=a.quick, sizes=a.sizes, write=not a.no_write, out_dir=a.out)
    print_report(doc)
    return doc


if __name__ == "__main__":
    main()
