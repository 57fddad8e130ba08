"""The ``jaxlag`` command: ``demo``, ``simulate``, ``fit``, ``bench``.

Conventions: ``--help`` on every subcommand; results on stdout (``--json`` for machine output);
errors as one line on stderr, ``jaxlag: error: ...``, with exit code 2 for bad usage or input and 1
for a fit that did not converge; output files are written atomically (temporary file + rename).

JAX's persistent compilation cache is on by default for the command line (directory
``$JAXLAG_CACHE_DIR`` or ``~/.cache/jaxlag/xla``; ``--no-cache`` turns it off), so a second run
skips most of the compile time.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

__all__ = ["main"]


class CLIError(Exception):
    """A user-facing error: printed as one line, exit code 2."""


def _kv(text: str | None, what: str) -> dict[str, float]:
    out: dict[str, float] = {}
    if not text:
        return out
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        if "=" not in item:
            raise CLIError(f"{what}: expected name=value, got {item!r} (e.g. m1=1.0,k=20)")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = float(v)
        except ValueError:
            raise CLIError(f"{what}: value of {k.strip()!r} is not a number: {v!r}") from None
    return out


def _floats(text: str | None, what: str):
    if text is None:
        return None
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise CLIError(f"{what}: expected comma-separated numbers, got {text!r}") from None


def _model(name: str):
    from jaxlag.models import REGISTRY

    if name not in REGISTRY:
        raise CLIError(f"unknown model {name!r}; available: {', '.join(sorted(REGISTRY))}")
    return REGISTRY[name]()


def _setup_cache(args) -> None:
    import jaxlag

    if getattr(args, "no_cache", False):
        return
    try:
        jaxlag.enable_compilation_cache()
    except OSError:
        return


def _write_json(path: str, payload) -> None:
    from .experiment import atomic_write

    atomic_write(path, lambda fh: json.dump(payload, fh, indent=2), text=True)


# ---------------------------------------------------------------------- demo
DEMO_TRUTH = {"m1": 1.0, "m2": 0.5, "k": 20.0, "b": 0.3, "l": 0.8, "g": 9.81}
DEMO_GUESS = {"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21}  # 30–40 % off


def _plot(path, system, data, res, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    import jaxlag

    from .experiment import atomic_write

    params = {**res.fixed, **res.params}
    u = np.stack([data.inputs.get(nm, np.zeros(data.n_samples)) for nm in system.inputs], axis=1)
    x0 = res.initial_states[0]
    tr = jaxlag.simulate(system=system, params=params, q0=x0["q0"], qd0=x0["qd0"], ts=data.t, inputs=u)
    names = list(system.coordinates)
    obs = [k for k in data.observed if k in names]
    fig, axes = plt.subplots(len(obs) + 1, 1, figsize=(9, 2.6 * (len(obs) + 1)), sharex=True)
    for ax, k in zip(axes, obs, strict=False):
        j = names.index(k)
        unit = system.units.get(k, "")
        ax.plot(data.t, data.observations[k], ".", ms=2, color="0.5", label=f"measured {k}")
        ax.plot(data.t, np.asarray(tr.q[:, j]), "-", lw=1.2, color="C0", label=f"fitted model {k}")
        ax.set_ylabel(f"{k} [{unit}]")
        ax.legend(loc="upper right", fontsize=8)
    ax = axes[-1]
    for k in obs:
        j = names.index(k)
        ax.plot(
            data.t,
            data.observations[k] - np.asarray(tr.q[:, j]),
            lw=0.8,
            label=f"residual {k} [{system.units.get(k, '')}]",
        )
    ax.set_ylabel("residual")
    ax.set_xlabel("time t [s]")
    ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110), text=False)
    plt.close(fig)


def cmd_demo(args) -> int:
    import jaxlag

    from . import fit, synthetic_experiment

    t_start = time.perf_counter()
    cart = jaxlag.models.cart_pendulum()
    data = synthetic_experiment(cart, DEMO_TRUTH, duration=10.0, rate=100.0, noise=1e-3, seed=args.seed, substeps=4)
    # no progress callback: the fit takes ~0.1 s, and host callbacks keep JAX from caching the executable
    res = fit(cart, data, guess=DEMO_GUESS, fixed={"l": 0.8, "g": 9.81}, method=args.method)
    os.makedirs(args.out, exist_ok=True)
    png = os.path.join(args.out, "demo_fit.png")
    js = os.path.join(args.out, "demo_result.json")
    payload = res.to_dict()
    payload["truth"] = DEMO_TRUTH
    payload["guess"] = DEMO_GUESS
    _write_json(js, payload)
    if not args.no_plot:
        _plot(png, cart, data, res, "jaxlag demo: cart–pendulum, fitted m1, m2, k, b")
    total = time.perf_counter() - t_start
    if args.json:
        print(json.dumps(payload))
    else:
        print("jaxlag demo: cart-pendulum (MIT 2.003), 10 s at 100 Hz, multisine F1, noise σ = 1e-3 on x and θ")
        print(f"fit m1, m2, k, b by {args.method} from a guess 30-40 % off; l and g fixed\n")
        print(res.summary(DEMO_TRUTH))
        print(
            f"\nidentifiable: {res.identifiable}   compile {res.timings['compile_s']:.2f} s   "
            f"fit {res.timings['run_s'] * 1e3:.1f} ms   total {total:.1f} s"
        )
        print(f"wrote {js}" + ("" if args.no_plot else f" and {png}"))
    return 0 if res.converged else 1


# ---------------------------------------------------------------------- simulate
def cmd_simulate(args) -> int:
    from .synthetic import synthetic_experiment

    system = _model(args.model)
    params = _kv(args.params, "--params")
    unknown = [k for k in params if k not in system.parameter_names]
    if unknown:
        raise CLIError(f"--params: unknown parameter(s) {unknown}; {args.model} has {list(system.parameter_names)}")
    if args.duration <= 0 or args.rate <= 0:
        raise CLIError("--duration and --rate must be positive")
    if args.noise < 0:
        raise CLIError("--noise must be >= 0")
    q0 = _floats(args.q0, "--q0")
    qd0 = _floats(args.qd0, "--qd0")
    for nm, v in (("--q0", q0), ("--qd0", qd0)):
        if v is not None and len(v) != system.n:
            raise CLIError(f"{nm} needs {system.n} values for coordinates {list(system.coordinates)}")
    observe = args.observe.split(",") if args.observe else None
    try:
        data = synthetic_experiment(
            system,
            params,
            duration=args.duration,
            rate=args.rate,
            noise=args.noise,
            seed=args.seed,
            q0=q0,
            qd0=qd0,
            observe=observe,
            free_response=args.free_response,
            substeps=args.substeps,
        )
    except (ValueError, KeyError, RuntimeError) as e:
        raise CLIError(str(e).strip("'\"")) from None
    data.to_csv(args.out)
    if args.json:
        print(json.dumps({"out": args.out, "samples": data.n_samples, "columns": ["t", *data.observed, *data.inputs]}))
    else:
        print(f"wrote {args.out}: {data.n_samples} samples, columns t,{','.join([*data.observed, *data.inputs])}")
    return 0


# ---------------------------------------------------------------------- fit
def cmd_fit(args) -> int:
    from . import Experiment, fit

    system = _model(args.model)
    if not os.path.exists(args.data):
        raise CLIError(f"data file {args.data!r} not found")
    fixed = _kv(args.fixed, "--fixed")
    guess_given = _kv(args.guess, "--guess")
    valid = list(system.parameter_names)
    if args.free:
        free = [s.strip() for s in args.free.split(",") if s.strip()]
    else:
        free = [k for k in valid if k not in fixed]
    unknown = [k for k in [*free, *fixed, *guess_given] if k not in valid]
    if unknown:
        raise CLIError(f"unknown parameter(s) {unknown}; {args.model} has parameters {valid}")
    extra = [k for k in guess_given if k not in free]
    if extra:
        raise CLIError(f"--guess gives {extra}, which are not free (--free {','.join(free)})")
    defaults = system.defaults
    for k in valid:
        if k not in free and k not in fixed:
            fixed[k] = defaults[k]
    guess = {k: guess_given.get(k, defaults[k]) for k in free}
    try:
        data = Experiment.from_csv(args.data, system=system)
        res = fit(
            system,
            data,
            guess=guess,
            fixed=fixed,
            method=args.method,
            shooting=args.shooting,
            segments=args.segments,
            substeps=args.substeps,
            progress=not args.json,
        )
    except (ValueError, KeyError) as e:
        raise CLIError(str(e).strip("'\"")) from None
    payload = res.to_dict()
    if args.out:
        _write_json(args.out, payload)
    if args.json:
        print(json.dumps(payload))
    else:
        print(res.summary())
        print(
            f"identifiable: {res.identifiable}   compile {res.timings['compile_s']:.2f} s   "
            f"fit {res.timings['run_s'] * 1e3:.1f} ms"
        )
        if args.out:
            print(f"wrote {args.out}")
    return 0 if res.converged else 1


# ---------------------------------------------------------------------- bench
def cmd_bench(args) -> int:
    try:
        from benchmarks import suite
    except ImportError:
        raise CLIError(
            "the benchmarks package is not installed with jaxlag: reinstall it, "
            "pip install '.[bench]' from the repository"
        ) from None

    err = suite.check(args)
    if err is not None:
        raise CLIError(err)
    from benchmarks.docs import DocsError

    try:
        suite.run(args)
    except DocsError as e:
        raise CLIError(str(e)) from None
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="jaxlag",
        description="Equations of motion from JAX Lagrangians and "
        "identification of physical parameters from trajectories.",
    )
    p.add_argument("--version", action="version", version="jaxlag 0.1.0")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    d = sub.add_parser("demo", help="simulate the cart-pendulum, fit m1, m2, k, b, print and save the result")
    d.add_argument("--out", default="jaxlag-demo", help="output directory (default: ./jaxlag-demo)")
    d.add_argument("--method", default="lm", choices=["lm", "gd", "adam"])
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--no-plot", action="store_true", help="skip the PNG")
    d.add_argument("--json", action="store_true", help="print the result as JSON")
    d.add_argument("--no-cache", action="store_true", help="disable the persistent compilation cache")
    d.set_defaults(func=cmd_demo)

    s = sub.add_parser("simulate", help="simulate a model and write a CSV (t, coordinates, inputs)")
    s.add_argument("--model", required=True)
    s.add_argument("--out", required=True, help="CSV file to write")
    s.add_argument("--params", help="overrides, e.g. m1=1.0,k=20")
    s.add_argument("--noise", type=float, default=0.0, help="measurement noise σ on the observed columns")
    s.add_argument("--duration", type=float, default=10.0)
    s.add_argument("--rate", type=float, default=100.0, help="samples per second")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--q0", help="initial coordinates, comma-separated")
    s.add_argument("--qd0", help="initial velocities, comma-separated")
    s.add_argument("--observe", help="observed columns (default: all coordinates)")
    s.add_argument("--free-response", action="store_true", help="no input (default: the model's excitation)")
    s.add_argument("--substeps", type=int, default=4)
    s.add_argument("--json", action="store_true")
    s.add_argument("--no-cache", action="store_true")
    s.set_defaults(func=cmd_simulate)

    f = sub.add_parser("fit", help="fit parameters of a model to a CSV of measurements")
    f.add_argument("data", help="CSV with header t,<coordinates>,<inputs>")
    f.add_argument("--model", required=True)
    f.add_argument("--free", help="free parameters, e.g. m1,m2,k,b (default: all not fixed)")
    f.add_argument("--fixed", help="fixed values, e.g. l=0.8,g=9.81 (others not free take the model defaults)")
    f.add_argument("--guess", help="starting values (default: the model defaults)")
    f.add_argument("--method", default="lm", choices=["lm", "gd", "adam", "ipopt"])
    f.add_argument(
        "--shooting",
        default=None,
        choices=["single", "multiple"],
        help="default: single for lm/gd/adam, multiple for ipopt",
    )
    f.add_argument("--segments", type=int)
    f.add_argument("--substeps", type=int, default=1)
    f.add_argument("--out", help="write the result as JSON to this file")
    f.add_argument("--json", action="store_true", help="print the result as JSON")
    f.add_argument("--no-cache", action="store_true")
    f.set_defaults(func=cmd_fit)

    b = sub.add_parser(
        "bench",
        help="run the benchmark suite (= python -m benchmarks); results in ./benchmarks/results",
        description="Run the benchmark suite (benchmarks.suite), as "
        "`python -m benchmarks` does. The JSON goes to ./benchmarks/results/ under the current "
        "directory (--quick: its quick/ subfolder); the READMEs change only with --update-docs.",
    )
    try:
        from benchmarks.suite import add_arguments  # argparse only: no JAX import here
    except ImportError:  # cmd_bench then says how to reinstall
        pass
    else:
        add_arguments(b)
    b.set_defaults(func=cmd_bench, no_cache=True)  # compile times are cold: no persistent compilation cache
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        _setup_cache(args)
        return int(args.func(args) or 0)
    except CLIError as e:
        print(f"jaxlag: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxlag: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # an unexpected failure: still one line, and a hint
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"jaxlag: error: {type(e).__name__}: {msg} (set JAXLAG_DEBUG=1 for a traceback)", file=sys.stderr)
        if os.environ.get("JAXLAG_DEBUG"):
            raise
        return 1


if __name__ == "__main__":
    sys.exit(main())
