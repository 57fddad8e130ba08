"""The ``jaxlag`` command: ``models``, ``demo``, ``simulate``, ``fit``, ``bench``.

Conventions: ``--help`` on every subcommand; results on stdout (``--json`` for machine output);
errors as one line on stderr, ``jaxlag: error: ...``, naming the path, value or flag at fault, with
exit code 2 for bad usage or input and 1 for a fit that did not converge. Every user error is found
before anything is compiled or fitted: unknown names, malformed values, data files that are missing,
directories, binary or not CSV, output paths in a missing or unwritable folder. Output files are
written atomically (temporary file + rename).

``--model`` takes a name from :data:`jaxlag.models.REGISTRY` (``jaxlag models`` lists them), or a
user model as ``pkg.module:factory`` (the current directory is searched first) or
``path/to/file.py:factory``: ``factory()`` is called without arguments and must return a
:class:`jaxlag.LagrangianSystem` (an attribute that already is one is used as it is). See
:func:`load_model`.

JAX's persistent compilation cache is on by default for the command line (directory
``$JAXLAG_CACHE_DIR`` or ``~/.cache/jaxlag/xla``; ``--no-cache`` turns it off), so a second run
skips most of the compile time.

Example
-------
>>> from identification.cli import build_parser
>>> build_parser().parse_args(["fit", "data.csv", "--model", "pkg.models:my_arm", "--zero-inputs", "all"]).zero_inputs
'all'
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import sys
import tempfile
import time

__all__ = ["main", "build_parser", "load_model", "describe_model", "fit_figure", "CLIError"]


class CLIError(Exception):
    """A user-facing error: :func:`main` prints it as one line, ``jaxlag: error: ...``, and exits with 2.

    Raised before any compile or fit, with a message that names the flag, path or value at fault and
    says what to do.

    Example:
        >>> str(CLIError("--max-iter must be a positive integer, got 0"))
        '--max-iter must be a positive integer, got 0'
    """


def _one_line(e: BaseException) -> str:
    """The message of ``e`` on one line, without ``KeyError``'s repr quotes."""
    if isinstance(e, KeyError) and type(e).__str__ is KeyError.__str__ and len(e.args) == 1:
        text = f"no entry {e.args[0]!r}"  # a bare KeyError('x') says only 'x'
    else:
        text = str(e) or type(e).__name__
    return " ".join(ln.strip() for ln in text.splitlines() if ln.strip())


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


def _names(text: str, what: str, valid, kind: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names:
        raise CLIError(f"{what}: expected comma-separated {kind} names, got {text!r}")
    unknown = [k for k in names if k not in valid]
    if unknown:
        raise CLIError(f"{what}: unknown {kind}(s) {unknown}; valid: {list(valid)}")
    return names


# ---------------------------------------------------------------------- models
def load_model(spec: str):
    """The system named by a ``--model`` value.

    Args:
        spec: a name in :data:`jaxlag.models.REGISTRY` (e.g. ``"cart_pendulum"``), a module attribute
            ``"pkg.module:factory"`` (imported with the current directory first on ``sys.path``), or a
            file attribute ``"path/to/file.py:factory"``. The attribute is called without arguments and
            must return a :class:`jaxlag.LagrangianSystem`; an attribute that is one is taken as it is.

    Returns:
        The :class:`jaxlag.LagrangianSystem`.

    Raises:
        CLIError: the name is unknown, the module or file cannot be found or imported, it has no such
            attribute, the attribute is not callable, calling it fails, or it returns something other
            than a ``LagrangianSystem``. The one-line message names ``spec``.

    Example:
        >>> load_model("duffing").coordinates
        ('x',)
    """
    import jaxlag
    from jaxlag.models import REGISTRY

    if spec in REGISTRY:
        return REGISTRY[spec]()
    if ":" not in spec:
        raise CLIError(
            f"unknown model {spec!r}; available: {', '.join(REGISTRY)} (jaxlag models lists them), "
            "or a model of your own as pkg.module:factory or path/to/file.py:factory"
        )
    where, attr = spec.rsplit(":", 1)
    if not where or not attr:
        raise CLIError(f"--model {spec!r}: expected pkg.module:factory or path/to/file.py:factory")
    if where.endswith(".py") or os.sep in where or "/" in where:
        path = where
        if not os.path.exists(path):
            raise CLIError(f"--model {spec!r}: file {path!r} not found")
        if not os.path.isfile(path):
            raise CLIError(f"--model {spec!r}: {path!r} is not a file; give a Python file, e.g. models.py:factory")
        name = "_jaxlag_user_model_" + "".join(c if c.isalnum() else "_" for c in os.path.abspath(path))
        try:
            mspec = importlib.util.spec_from_file_location(name, path)
            if mspec is None or mspec.loader is None:
                raise CLIError(f"--model {spec!r}: {path!r} is not a Python file (give a .py file)")
            module = importlib.util.module_from_spec(mspec)
            sys.modules[name] = module
            folder = os.path.dirname(os.path.abspath(path))
            if folder not in sys.path:
                sys.path.insert(0, folder)  # so that the file can import its neighbours
            mspec.loader.exec_module(module)
        except CLIError:
            raise
        except Exception as e:
            sys.modules.pop(name, None)
            raise CLIError(f"--model {spec!r}: importing {path!r} raised {type(e).__name__}: {_one_line(e)}") from None
        origin = path
    else:
        if os.getcwd() not in sys.path:
            sys.path.insert(0, os.getcwd())
        try:
            module = importlib.import_module(where)
        except ModuleNotFoundError as e:
            if e.name and (where == e.name or where.startswith(e.name + ".")):
                raise CLIError(
                    f"--model {spec!r}: no module named {e.name!r} (looked in the current directory and on "
                    "sys.path; install the package, set PYTHONPATH, or give path/to/file.py:factory)"
                ) from None
            raise CLIError(
                f"--model {spec!r}: importing {where!r} raised ModuleNotFoundError: {_one_line(e)}"
            ) from None
        except Exception as e:
            raise CLIError(f"--model {spec!r}: importing {where!r} raised {type(e).__name__}: {_one_line(e)}") from None
        origin = f"module {where!r}"
    if not hasattr(module, attr):
        found = sorted(k for k, v in vars(module).items() if callable(v) and not k.startswith("_"))
        raise CLIError(f"--model {spec!r}: {origin} has no attribute {attr!r}; its callables: {found}")
    obj = getattr(module, attr)
    if isinstance(obj, jaxlag.LagrangianSystem):
        return obj
    if not callable(obj):
        raise CLIError(
            f"--model {spec!r}: {attr!r} is not callable (type {type(obj).__name__}); give a factory function "
            "that returns a jaxlag.LagrangianSystem"
        )
    try:
        system = obj()
    except Exception as e:
        raise CLIError(
            f"--model {spec!r}: calling {attr}() raised {type(e).__name__}: {_one_line(e)} "
            "(the factory is called without arguments)"
        ) from None
    if not isinstance(system, jaxlag.LagrangianSystem):
        raise CLIError(f"--model {spec!r}: {attr}() returned a {type(system).__name__}, not a jaxlag.LagrangianSystem")
    return system


def _unit(system, name: str) -> str:
    u = system.units.get(name, "")
    if not u and name.endswith("_dot"):
        base = system.units.get(name[:-4], "")
        u = f"{base}/s" if base else ""
    return u


def describe_model(name: str, system) -> dict:
    """What ``jaxlag models`` says about one model, JSON-ready.

    Args:
        name: the model's name or ``--model`` spec.
        system: its :class:`jaxlag.LagrangianSystem`.

    Returns:
        ``{"name", "system", "description", "coordinates", "inputs", "parameters", "excitation"}``;
        coordinates, inputs and parameters are lists of ``{"name", "unit"}`` (parameters also
        ``"default"``, ``None`` when the model declares none); ``excitation`` is whether the model has
        a default input signal (used by ``jaxlag simulate``).

    Example:
        >>> import jaxlag
        >>> d = describe_model("duffing", jaxlag.models.duffing())
        >>> d["parameters"][0]
        {'name': 'm', 'unit': 'kg', 'default': 1.0}
    """
    from jaxlag.models import REGISTRY

    doc = (REGISTRY[name].__doc__ or "") if name in REGISTRY else ""
    defaults = system.defaults
    return {
        "name": name,
        "system": system.name,
        "description": doc.strip().splitlines()[0].strip() if doc.strip() else "",
        "coordinates": [{"name": c, "unit": _unit(system, c)} for c in system.coordinates],
        "inputs": [{"name": c, "unit": _unit(system, c)} for c in system.inputs],
        "parameters": [
            {"name": k, "unit": _unit(system, k), "default": defaults.get(k)} for k in system.parameter_names
        ],
        "excitation": system.metadata.get("excitation") is not None and system.n_inputs > 0,
    }


def _with_unit(item: dict) -> str:
    return f"{item['name']} [{item['unit']}]" if item["unit"] else item["name"]


def cmd_models(args) -> int:
    from jaxlag.models import REGISTRY

    specs = args.names or list(REGISTRY)
    described = [describe_model(s, load_model(s)) for s in specs]
    if args.json:
        print(json.dumps(described, indent=2))
        return 0
    for i, d in enumerate(described):
        if i:
            print()
        print(f"{d['name']}" + (f" — {d['description']}" if d["description"] else ""))
        print(f"  coordinates: {', '.join(_with_unit(c) for c in d['coordinates'])}")
        inputs = ", ".join(_with_unit(c) for c in d["inputs"]) or "none"
        print(f"  inputs:      {inputs}" + ("  (default excitation: yes)" if d["excitation"] else ""))
        print("  parameters:")
        for p in d["parameters"]:
            default = "no default" if p["default"] is None else f"{p['default']:g}"
            print(f"    {p['name']:<12} {default:>12}  {p['unit']}")
    if not args.names:
        print("\nuse one with --model NAME; a model of your own with --model pkg.module:factory or file.py:factory")
    return 0


# ---------------------------------------------------------------------- files
def _check_output_file(path: str, flag: str, example: str) -> None:
    """Raise CLIError unless ``path`` can be written (its folder exists and accepts a new file)."""
    if os.path.isdir(path):
        raise CLIError(f"{flag} {path!r} is a directory; give a file name, e.g. {os.path.join(path, example)}")
    folder = os.path.dirname(path) or "."
    if not os.path.exists(folder):
        raise CLIError(f"{flag} {path!r}: the folder {folder!r} does not exist; create it first or choose another path")
    if not os.path.isdir(folder):
        raise CLIError(f"{flag} {path!r}: {folder!r} is not a folder")
    _probe_folder(folder, f"{flag} {path!r}")


def _probe_folder(folder: str, what: str) -> None:
    try:  # os.access says yes to root even on a read-only file system: try it
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".jaxlag-probe-")
    except OSError as e:
        raise CLIError(f"{what}: cannot write in the folder {folder!r} ({e.strerror or e})") from None
    os.close(fd)
    os.unlink(probe)


def _check_output_dir(path: str, flag: str) -> None:
    """Create ``path`` (and its parents) if needed and check that files can be written in it."""
    if os.path.exists(path) and not os.path.isdir(path):
        raise CLIError(f"{flag} {path!r} is a file, not a folder; give a folder for the outputs")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        raise CLIError(f"{flag} {path!r}: cannot create the folder ({e.strerror or e})") from None
    _probe_folder(path, f"{flag} {path!r}")


def _write(path: str, flag: str, write, *, text: bool) -> None:
    from .experiment import atomic_write

    try:
        atomic_write(path, write, text=text)
    except OSError as e:
        raise CLIError(f"{flag} {path!r}: cannot write the file ({e.strerror or e})") from None


def _write_json(path: str, flag: str, payload) -> None:
    _write(path, flag, lambda fh: json.dump(payload, fh, indent=2), text=True)


def _check_data_file(path: str) -> list[str]:
    """The header of ``path``; CLIError unless it is a readable UTF-8 text file that starts like a CSV."""
    if not os.path.exists(path):
        raise CLIError(f"data file {path!r} not found")
    if os.path.isdir(path):
        raise CLIError(
            f"data file {path!r} is a directory; give the CSV file itself, e.g. {os.path.join(path, 'data.csv')}"
        )
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as e:
        raise CLIError(f"data file {path!r} cannot be read ({e.strerror or e})") from None
    if b"\x00" in raw:
        raise CLIError(f"data file {path!r} is a binary file (it contains NUL bytes), not a CSV text file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        raise CLIError(
            f"data file {path!r} is not UTF-8 text: byte 0x{raw[e.start]:02x} on line {line} cannot be decoded; "
            "save it as a UTF-8 CSV file"
        ) from None
    first = next((ln for ln in text.splitlines() if ln.strip()), None)
    if first is None:
        raise CLIError(f"data file {path!r} is empty; expected a header row such as t,x,theta,F1 and data rows")
    if "," not in first:
        raise CLIError(
            f"data file {path!r} is not a CSV file: its first line {first[:40]!r} is not a comma-separated "
            "header such as t,x,theta,F1"
        )
    return [h.strip() for h in first.split(",")]


def _zero_inputs(path: str, header: list[str], system, zero_inputs) -> tuple[str, ...]:
    """The inputs without a column in ``header``, checked against ``--zero-inputs``."""
    absent = tuple(nm for nm in system.inputs if nm not in header)
    valid = {"t", *system.coordinates, *(c + "_dot" for c in system.coordinates), *system.inputs}
    if any(h not in valid for h in header):
        return absent  # Experiment.from_csv names the unknown column, the more basic mistake
    if zero_inputs == "all":
        return absent
    given = tuple(zero_inputs or ())
    unlisted = [nm for nm in absent if nm not in given]
    if unlisted:
        raise CLIError(
            f"data file {path!r} has no column for input(s) {unlisted} of the model; add the column(s), or "
            f"say they were zero with --zero-inputs {','.join(unlisted)} (or --zero-inputs all)"
        )
    present = [nm for nm in given if nm in header]
    if present:
        raise CLIError(
            f"--zero-inputs {','.join(given)}: data file {path!r} has a column for {present}; "
            "drop it from --zero-inputs or from the file"
        )
    return absent


def _read_data(path: str, system, zero: tuple[str, ...]):
    """The experiment in ``path`` for ``system``, the inputs ``zero`` having no column (checked before)."""
    from .experiment import Experiment

    try:
        return Experiment.from_csv(path, system=system, zero_inputs=zero or False)
    except (ValueError, KeyError, OSError) as e:
        msg = _one_line(e)
        raise CLIError(msg if path in msg else f"data file {path!r}: {msg}") from None


# ---------------------------------------------------------------------- figure
def _prefixed(unit: str, scale: float):
    """``(factor, unit)`` with an SI prefix so that ``scale`` shows as a number near 1 (simple units only)."""
    if not unit or not unit.isalpha() or not (scale > 0) or scale >= 0.1:
        return 1.0, unit
    if scale >= 1e-4:
        return 1e3, "m" + unit
    return 1e6, "µ" + unit


def fit_figure(t, measured, predicted, *, units=None, sigma=None, title: str = "", sigma_label: str = "σ"):
    """The measured-versus-fitted figure of ``jaxlag demo`` and ``jaxlag fit --plot`` (after notebook 02).

    One column per observed channel: on top the measured samples as dots in front of the fitted model's
    thin line, in the channel's unit; below the residual (measured − fitted) as dots, in the same unit
    with an SI prefix where the residual is small (e.g. mm for m), over a shaded ±σ band.

    Args:
        t: sample times [s], shape ``(N,)``.
        measured, predicted: ``{channel: (N,) array}``, the data and the model at the estimates (e.g.
            ``FitResult.predicted[0]``); the channels of ``measured`` are plotted in their order.
        units: ``{channel: unit}`` (e.g. ``system.units``; missing channels are unitless).
        sigma: ``{channel: σ}``, the noise level drawn as the band (default: none drawn).
        title: the figure's title.
        sigma_label: how the band is labelled (e.g. ``"σ (noise added)"``).

    Returns:
        A :class:`matplotlib.figure.Figure` (made without pyplot; save it with ``fig.savefig``). Its
        axes are ``fig.axes``: the top row of the channels, then their residual panels.

    Raises:
        ValueError: a channel of ``measured`` has no prediction, or the lengths differ from ``t``.

    Example:
        >>> import numpy as np
        >>> t = np.linspace(0, 1, 50)
        >>> fig = fit_figure(t, {"x": np.sin(t)}, {"x": np.sin(t)}, units={"x": "m"}, sigma={"x": 1e-3})
        >>> fig.axes[1].get_ylabel()
        'residual [mm]'
    """
    import numpy as np
    from matplotlib.figure import Figure

    units = dict(units or {})
    sigma = dict(sigma or {})
    t = np.asarray(t, dtype=float)
    names = list(measured)
    for k in names:
        if k not in predicted:
            raise ValueError(f"channel {k!r} is measured but has no prediction; predicted has {list(predicted)}")
        if np.shape(measured[k]) != t.shape or np.shape(predicted[k]) != t.shape:
            raise ValueError(f"channel {k!r}: measured and predicted need the shape of t {t.shape}")
    n = len(names)
    fig = Figure(figsize=(max(6.0, 5.2 * n), 5.6), layout="constrained")
    grid = fig.add_gridspec(2, n, height_ratios=[2, 1])
    tops = [fig.add_subplot(grid[0, j]) for j in range(n)]
    bottoms = [fig.add_subplot(grid[1, j], sharex=tops[j]) for j in range(n)]
    for j, k in enumerate(names):
        y, yhat = np.asarray(measured[k], dtype=float), np.asarray(predicted[k], dtype=float)
        unit = units.get(k, "")
        color = f"C{3 * j % 10}"
        top, bot = tops[j], bottoms[j]
        top.plot(t, yhat, "-", lw=0.9, color=color, zorder=2, label=f"fitted model {k}")
        top.plot(t, y, ".", ms=2.5, color="0.15", alpha=0.55, mec="none", zorder=3, label=f"measured {k}")
        top.set_ylabel(f"{k} [{unit}]" if unit else k)
        top.set_title(k)
        lo, hi = float(min(y.min(), yhat.min())), float(max(y.max(), yhat.max()))
        span = hi - lo if hi > lo else 1.0
        top.set_ylim(lo - 0.05 * span, hi + 0.25 * span)  # headroom: the legend covers no data
        top.legend(loc="upper right", fontsize=8, markerscale=3, ncol=2)
        top.grid(alpha=0.3)
        top.tick_params(labelbottom=False)
        e = y - yhat
        s = sigma.get(k)
        factor, runit = _prefixed(unit, float(s) if s else float(np.sqrt(np.mean(e**2))))
        rms = float(np.sqrt(np.mean(e**2)))
        if s:
            bot.axhspan(
                -factor * s, factor * s, color="0.85", zorder=1, label=f"± {sigma_label} = {factor * s:.3g} {runit}"
            )
        bot.axhline(0.0, color="0.4", lw=0.6, zorder=1)
        bot.plot(
            t,
            factor * e,
            ".",
            ms=2.5,
            color=color,
            mec="none",
            zorder=3,
            label=f"residual, RMS {factor * rms:.3g} {runit}",
        )
        bot.set_ylabel(f"residual [{runit}]" if runit else "residual")
        bot.set_xlabel("time t [s]")
        top_e = float(np.max(np.abs(factor * e))) if e.size else 1.0
        top_e = max(top_e, factor * float(s or 0.0), 1e-300)
        bot.set_ylim(-1.15 * top_e, 1.8 * top_e)
        bot.legend(loc="upper right", fontsize=8, markerscale=3, ncol=2)
        bot.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return fig


def _save_figure(path: str, flag: str, fig) -> None:
    _write(path, flag, lambda fh: fig.savefig(fh, format="png", dpi=110), text=False)


# ---------------------------------------------------------------------- demo
DEMO_TRUTH = {"m1": 1.0, "m2": 0.5, "k": 20.0, "b": 0.3, "l": 0.8, "g": 9.81}
DEMO_GUESS = {"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21}  # 30–40 % off
DEMO_NOISE = 1e-3


def _units_payload(system) -> dict[str, str]:
    names = [*system.parameter_names, *system.coordinates, *system.inputs]
    return {k: _unit(system, k) for k in names}


def cmd_demo(args) -> int:
    import jaxlag

    from . import fit, synthetic_experiment

    _check_output_dir(args.out, "--out")  # before the fit
    t_start = time.perf_counter()
    cart = jaxlag.models.cart_pendulum()
    data = synthetic_experiment(
        cart, DEMO_TRUTH, duration=10.0, rate=100.0, noise=DEMO_NOISE, seed=args.seed, substeps=4
    )
    # no progress callback: the fit takes ~0.1 s, and host callbacks keep JAX from caching the executable
    res = fit(cart, data, guess=DEMO_GUESS, fixed={"l": 0.8, "g": 9.81}, method=args.method)
    png = os.path.join(args.out, "demo_fit.png")
    js = os.path.join(args.out, "demo_result.json")
    payload = res.to_dict()
    payload["units"] = _units_payload(cart)
    payload["truth"] = DEMO_TRUTH
    payload["guess"] = DEMO_GUESS
    payload["noise"] = {k: DEMO_NOISE for k in data.observed}
    _write_json(js, "--out", payload)
    if not args.no_plot:
        fig = fit_figure(
            data.t,
            data.observations,
            res.predicted[0],
            units=cart.units,
            sigma=payload["noise"],
            sigma_label="σ (noise added)",
            title="jaxlag demo: cart–pendulum, fitted m1, m2, k, b",
        )
        _save_figure(png, "--out", fig)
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

    system = load_model(args.model)
    params = _kv(args.params, "--params")
    unknown = [k for k in params if k not in system.parameter_names]
    if unknown:
        raise CLIError(f"--params: unknown parameter(s) {unknown}; {args.model} has {list(system.parameter_names)}")
    missing = [k for k in system.parameter_names if k not in params and k not in system.defaults]
    if missing:
        raise CLIError(
            f"--model {args.model!r} declares no default for {missing}; give them with --params, "
            f"e.g. --params {missing[0]}=1.0"
        )
    if not args.duration > 0 or not args.rate > 0:
        raise CLIError(f"--duration and --rate must be positive, got {args.duration:g} s and {args.rate:g} Hz")
    if not args.noise >= 0:
        raise CLIError(f"--noise must be >= 0, got {args.noise:g}")
    if args.substeps < 1:
        raise CLIError(f"--substeps must be a positive integer, got {args.substeps}")
    q0 = _floats(args.q0, "--q0")
    qd0 = _floats(args.qd0, "--qd0")
    for nm, v in (("--q0", q0), ("--qd0", qd0)):
        if v is not None and len(v) != system.n:
            raise CLIError(f"{nm} needs {system.n} values for coordinates {list(system.coordinates)}, got {len(v)}")
    valid = [*system.coordinates, *(c + "_dot" for c in system.coordinates)]
    observe = _names(args.observe, "--observe", valid, "coordinate") if args.observe else None
    _check_output_file(args.out, "--out", "data.csv")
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
        raise CLIError(f"simulating {args.model!r}: {_one_line(e)}") from None
    try:
        data.to_csv(args.out)
    except OSError as e:
        raise CLIError(f"--out {args.out!r}: cannot write the file ({e.strerror or e})") from None
    columns = ["t", *data.observed, *data.inputs]
    if args.json:
        print(json.dumps({"out": args.out, "samples": data.n_samples, "columns": columns}))
    else:
        print(f"wrote {args.out}: {data.n_samples} samples, columns {','.join(columns)}")
    return 0


# ---------------------------------------------------------------------- fit
def _fit_options(args, system):
    """Everything ``fit`` takes, parsed and checked against ``system`` (no JAX work)."""
    from .methods import as_method, as_shooting

    valid = list(system.parameter_names)
    fixed = _kv(args.fixed, "--fixed")
    guess_given = _kv(args.guess, "--guess")
    if args.free:
        free = [s.strip() for s in args.free.split(",") if s.strip()]
    else:
        free = [k for k in valid if k not in fixed]
    unknown = [k for k in [*free, *fixed, *guess_given] if k not in valid]
    if unknown:
        raise CLIError(f"unknown parameter(s) {unknown}; {args.model} has parameters {valid}")
    both = [k for k in free if k in fixed]
    if both:
        raise CLIError(f"{both} are in both --free and --fixed; choose one for each")
    if not free:
        raise CLIError(f"no free parameters: --fixed holds every one of {valid}")
    extra = [k for k in guess_given if k not in free]
    if extra:
        raise CLIError(f"--guess gives {extra}, which are not free (--free {','.join(free)})")
    defaults = system.defaults
    nodefault = [k for k in valid if k not in defaults and k not in fixed and k not in guess_given]
    if nodefault:
        flag = "--guess" if nodefault[0] in free else "--fixed"
        raise CLIError(
            f"--model {args.model!r} declares no default for {nodefault}; give them with --guess (free) or "
            f"--fixed, e.g. {flag} {nodefault[0]}=1.0"
        )
    for k in valid:
        if k not in free and k not in fixed:
            fixed[k] = defaults[k]
    guess = {k: guess_given.get(k, defaults.get(k)) for k in free}

    text = (args.positive or "auto").strip()
    if text.lower() == "auto":
        positive = "auto"
    elif text.lower() == "none":
        positive = ()
    else:
        positive = tuple(_names(text, "--positive", valid, "parameter"))
        notfree = [k for k in positive if k not in free]
        if notfree:
            raise CLIError(f"--positive {text}: {notfree} are not free (free: {','.join(free)})")
    if args.max_iter is not None and args.max_iter < 1:
        raise CLIError(f"--max-iter must be a positive integer, got {args.max_iter}")
    try:
        method = as_method(args.method, None, args.max_iter)
    except ValueError as e:
        raise CLIError(f"--method {args.method}: {_one_line(e)}") from None
    shooting_name = args.shooting or ("multiple" if args.method == "ipopt" else "single")
    ms_flags = [
        f
        for f, v in (
            ("--segments", args.segments),
            ("--continuity-weight", args.continuity_weight),
            ("--no-polish", True if args.no_polish else None),
        )
        if v is not None
    ]
    if shooting_name == "single" and ms_flags:
        raise CLIError(f"{', '.join(ms_flags)} apply to multiple shooting only; add --shooting multiple")
    if args.segments is not None and args.segments < 1:
        raise CLIError(f"--segments must be a positive integer, got {args.segments}")
    if args.continuity_weight is not None and not args.continuity_weight > 0:
        raise CLIError(f"--continuity-weight must be positive, got {args.continuity_weight:g}")
    try:
        shooting = as_shooting(
            shooting_name,
            segments=args.segments,
            continuity_weight=args.continuity_weight,
            polish=False if args.no_polish else None,
        )
    except ValueError as e:
        raise CLIError(f"--shooting {shooting_name}: {_one_line(e)}") from None
    if args.substeps < 1:
        raise CLIError(f"--substeps must be a positive integer, got {args.substeps}")

    q0 = _floats(args.q0, "--q0")
    qd0 = _floats(args.qd0, "--qd0")
    for nm, v in (("--q0", q0), ("--qd0", qd0)):
        if v is not None and len(v) != system.n:
            raise CLIError(f"{nm} needs {system.n} values for coordinates {list(system.coordinates)}, got {len(v)}")
    if (q0 is None) != (qd0 is None):
        raise CLIError("give both --q0 and --qd0 (a known initial state), or neither (then it is estimated)")

    zero_inputs = None
    if args.zero_inputs is not None:
        if args.zero_inputs.strip().lower() == "all":
            zero_inputs = "all"
        else:
            zero_inputs = tuple(_names(args.zero_inputs, "--zero-inputs", list(system.inputs), "input"))
    return {
        "guess": guess,
        "fixed": fixed,
        "positive": positive,
        "method": method,
        "shooting": shooting,
        "q0": q0,
        "qd0": qd0,
        "zero_inputs": zero_inputs,
    }


def cmd_fit(args) -> int:
    import dataclasses

    import numpy as np

    from . import fit

    system = load_model(args.model)
    opts = _fit_options(args, system)
    if args.out:
        _check_output_file(args.out, "--out", "result.json")
    if args.plot:
        _check_output_file(args.plot, "--plot", "fit.png")
    header = _check_data_file(args.data)
    zero = _zero_inputs(args.data, header, system, opts["zero_inputs"])
    data = _read_data(args.data, system, zero)
    if opts["q0"] is not None:
        data = dataclasses.replace(data, q0=np.asarray(opts["q0"]), qd0=np.asarray(opts["qd0"]))
    try:
        res = fit(
            system,
            data,
            guess=opts["guess"],
            fixed=opts["fixed"],
            method=opts["method"],
            shooting=opts["shooting"],
            positive=opts["positive"],
            substeps=args.substeps,
            progress=not args.json,
        )
    except (ValueError, KeyError) as e:
        raise CLIError(f"fitting {args.model!r} to {args.data!r}: {_one_line(e)}") from None
    payload = res.to_dict()
    payload["model"] = args.model
    payload["data"] = args.data
    payload["units"] = _units_payload(system)
    if args.out:
        _write_json(args.out, "--out", payload)
    if args.plot:
        sigma = {k: q["rms"] for k, q in res.fit_quality.items()}
        fig = fit_figure(
            data.t,
            data.observations,
            res.predicted[0],
            units={k: _unit(system, k) for k in data.observed},
            sigma=sigma,
            sigma_label="RMS",
            title=f"jaxlag fit: {args.model} on {os.path.basename(args.data)}",
        )
        _save_figure(args.plot, "--plot", fig)
    if args.json:
        print(json.dumps(payload))
    else:
        print(res.summary())
        print(
            f"identifiable: {res.identifiable}   compile {res.timings['compile_s']:.2f} s   "
            f"fit {res.timings['run_s'] * 1e3:.1f} ms"
        )
        for p in (args.out, args.plot):
            if p:
                print(f"wrote {p}")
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
    """The ``jaxlag`` argument parser (subcommands ``models``, ``demo``, ``simulate``, ``fit``, ``bench``).

    Returns:
        The :class:`argparse.ArgumentParser`; each subcommand sets ``func`` to its handler.

    Example:
        >>> build_parser().parse_args(["fit", "data.csv", "--model", "duffing"]).method
        'lm'
    """
    p = argparse.ArgumentParser(
        prog="jaxlag",
        description="Equations of motion from JAX Lagrangians and "
        "identification of physical parameters from trajectories.",
    )
    p.add_argument("--version", action="version", version="jaxlag 0.1.0")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    model_help = (
        "a library model (see `jaxlag models`), or your own as pkg.module:factory or path/to/file.py:factory "
        "(factory() returns a jaxlag.LagrangianSystem)"
    )

    m = sub.add_parser(
        "models",
        help="list the models: coordinates, inputs, parameters, units and defaults",
        description="List the library's models (jaxlag.models.REGISTRY), or describe the ones named, "
        "which may be your own (pkg.module:factory or path/to/file.py:factory).",
    )
    m.add_argument("names", nargs="*", metavar="MODEL", help="models to describe (default: every library model)")
    m.add_argument("--json", action="store_true", help="print the descriptions as JSON")
    m.set_defaults(func=cmd_models, no_cache=True)

    d = sub.add_parser("demo", help="simulate the cart-pendulum, fit m1, m2, k, b, print and save the result")
    d.add_argument(
        "--out", default="jaxlag-demo", metavar="DIR", help="output folder, created if needed (default: ./jaxlag-demo)"
    )
    d.add_argument("--method", default="lm", choices=["lm", "gd", "adam"], help="default: lm")
    d.add_argument("--seed", type=int, default=0, help="noise seed (default: 0)")
    d.add_argument("--no-plot", action="store_true", help="skip the PNG")
    d.add_argument("--json", action="store_true", help="print the result as JSON")
    d.add_argument("--no-cache", action="store_true", help="disable the persistent compilation cache")
    d.set_defaults(func=cmd_demo)

    s = sub.add_parser("simulate", help="simulate a model and write a CSV (t, coordinates, inputs)")
    s.add_argument("--model", required=True, help=model_help)
    s.add_argument("--out", required=True, metavar="FILE.csv", help="CSV file to write")
    s.add_argument(
        "--params", metavar="NAME=VALUE,...", help="parameter values, e.g. m1=1.0,k=20 (default: the model's defaults)"
    )
    s.add_argument(
        "--noise",
        type=float,
        default=0.0,
        metavar="SIGMA",
        help="measurement noise σ on the observed columns, in their units (default: 0)",
    )
    s.add_argument(
        "--duration", type=float, default=10.0, metavar="SECONDS", help="length of the record in seconds (default: 10)"
    )
    s.add_argument(
        "--rate", type=float, default=100.0, metavar="HZ", help="sampling rate in samples per second, Hz (default: 100)"
    )
    s.add_argument("--seed", type=int, default=0, help="noise seed (default: 0)")
    s.add_argument("--q0", metavar="VALUES", help="initial coordinates, comma-separated (default: the model's)")
    s.add_argument("--qd0", metavar="VALUES", help="initial velocities, comma-separated (default: the model's)")
    s.add_argument(
        "--observe", metavar="NAMES", help="observed columns, e.g. x,theta or x_dot (default: all coordinates)"
    )
    s.add_argument("--free-response", action="store_true", help="no input (default: the model's excitation)")
    s.add_argument("--substeps", type=int, default=4, help="RK4 steps per sample interval (default: 4)")
    s.add_argument("--json", action="store_true", help="print what was written as JSON")
    s.add_argument("--no-cache", action="store_true", help="disable the persistent compilation cache")
    s.set_defaults(func=cmd_simulate)

    f = sub.add_parser("fit", help="fit parameters of a model to a CSV of measurements")
    f.add_argument("data", help="CSV with header t,<coordinates>,<inputs> (velocities as <coordinate>_dot)")
    f.add_argument("--model", required=True, help=model_help)
    f.add_argument("--free", metavar="NAMES", help="free parameters, e.g. m1,m2,k,b (default: all not fixed)")
    f.add_argument(
        "--fixed",
        metavar="NAME=VALUE,...",
        help="fixed values, e.g. l=0.8,g=9.81 (others not free take the model defaults)",
    )
    f.add_argument(
        "--guess", metavar="NAME=VALUE,...", help="starting values, e.g. m1=1.4,k=28 (default: the model defaults)"
    )
    f.add_argument(
        "--method",
        default="lm",
        choices=["lm", "gd", "adam", "ipopt"],
        help="optimiser (default: lm, Levenberg-Marquardt)",
    )
    f.add_argument("--max-iter", type=int, metavar="N", help="iteration limit of the method (default: the method's)")
    f.add_argument(
        "--positive",
        metavar="NAMES|none|auto",
        help="parameters fitted on a log scale (kept positive), e.g. m1,k; 'none' for none; "
        "'auto' (default): the model's choice, else every parameter",
    )
    f.add_argument(
        "--shooting",
        default=None,
        choices=["single", "multiple"],
        help="default: single for lm/gd/adam, multiple for ipopt",
    )
    f.add_argument(
        "--segments",
        type=int,
        metavar="N",
        help="multiple shooting: segments per record (default: one per 200 samples)",
    )
    f.add_argument(
        "--continuity-weight",
        type=float,
        metavar="W",
        help="multiple shooting: weight of the continuity residuals (default: 10)",
    )
    f.add_argument(
        "--no-polish",
        action="store_true",
        help="multiple shooting: return its own estimate, without the single-shooting polish",
    )
    f.add_argument(
        "--q0", metavar="VALUES", help="known initial coordinates, comma-separated (with --qd0; default: estimated)"
    )
    f.add_argument("--qd0", metavar="VALUES", help="known initial velocities, comma-separated (with --q0)")
    f.add_argument(
        "--zero-inputs",
        metavar="NAMES|all",
        help="inputs that were zero and have no column in the data file, e.g. F2 (default: every input needs a column)",
    )
    f.add_argument("--substeps", type=int, default=1, metavar="N", help="RK4 steps per sample interval (default: 1)")
    f.add_argument("--out", metavar="FILE.json", help="write the result as JSON to this file")
    f.add_argument(
        "--plot", metavar="FILE.png", help="save a PNG of measured versus fitted and the residuals to this file"
    )
    f.add_argument("--json", action="store_true", help="print the result as JSON")
    f.add_argument("--no-cache", action="store_true", help="disable the persistent compilation cache")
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
    """Run the ``jaxlag`` command line.

    Args:
        argv: the arguments (default: ``sys.argv[1:]``).

    Returns:
        The exit code: 0 success, 1 a fit that did not converge (or an unexpected failure, printed as
        one line; ``JAXLAG_DEBUG=1`` re-raises it), 2 bad usage or input (one line on stderr), 130
        interrupted.

    Example:
        >>> main(["models", "no_such_model"])  # the one-line error goes to stderr
        2
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        _setup_cache(args)
        return int(args.func(args) or 0)
    except CLIError as e:
        print(f"jaxlag: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxlag: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # an unexpected failure: still one line, and a hint
        print(
            f"jaxlag: error: {type(e).__name__}: {_one_line(e)} (set JAXLAG_DEBUG=1 for a traceback)", file=sys.stderr
        )
        if os.environ.get("JAXLAG_DEBUG"):
            raise
        return 1


def _setup_cache(args) -> None:
    import jaxlag

    if getattr(args, "no_cache", False):
        return
    try:
        jaxlag.enable_compilation_cache()
    except OSError:
        return


if __name__ == "__main__":
    sys.exit(main())
