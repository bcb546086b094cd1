"""The command line, ``quadcopter-derive`` (or ``python -m derive``): generate, check, linearize, compare,
simulate, sweep, tune, fmu, identify.

This module parses and validates the arguments, calls :mod:`derive.manifest`, :mod:`derive.render` and
:mod:`derive.analysis`, and formats their results as text. Every bad input ends with ``error: ...`` on
stderr and exit status 2, never a traceback: argparse's own errors (unknown options, a wrong model
name, an option value that is not a number) and the checks here (non-finite or negative tolerances, a
negative speed, a folder that does not exist, an airframe file that cannot be used, a result that is
not finite).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import shutil
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

import numpy as np

from derive import analysis, catalog, files, render
from derive.airframes import (
    AIRFRAMES,
    DEFAULT_AIRFRAME,
    Airframe,
    AirframeError,
    builtin_airframe,
    load_airframe,
)
from derive.analysis import Comparison, Linearization, OperatingPoint
from derive.catalog import ALL_MODELS, BASE_MODELS
from derive.geometry import GeometryError, load_geometry
from derive.manifest import all_outputs, outputs_for
from derive.model import Model
from derive.options import OPTIONS
from derive.physics import GEOMETRY_VARIANTS, MODEL_NAMES, build_model
from derive.render import Output
from derive.sim.errors import ScenarioError, SimulationError
from derive.wording import did_you_mean, shown

if TYPE_CHECKING:  # the simulation imports matplotlib and the compiled plant: only for simulate
    from derive.sim.result import Result
    from derive.sim.scenario import Scenario

__all__ = [
    "EXIT_CODES",
    "UsageError",
    "format_comparison",
    "format_linearization",
    "main",
    "parser",
    "reduce_heading_deg",
    "resolve_airframe",
]

PROG = "quadcopter-derive"


#: The exit statuses of every command.
EXIT_CODES = {
    0: "done (for simulate: the flight ended at its duration or at a battery cut-off)",
    1: "check: generated files are stale; compare: the linearizations differ",
    2: "bad input (a command line, a file, a folder that cannot be used) or a file that cannot be written",
    3: "simulate: the flight diverged (a state stopped being finite); the CSV holds it up to there",
    130: "interrupted (Ctrl-C); every file written is whole, none is half-written",
}


class UsageError(ValueError):
    """A command line that cannot be carried out; the message says why and what would work."""


# -- option values --------------------------------------------------------------------------------


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def _checked(test: Callable[[float], bool], requirement: str) -> Callable[[str], float]:
    """An argparse type: a finite number that passes ``test``; the error says ``requirement``."""

    def parse(text: str) -> float:
        value = _number(text)
        if not test(value):
            raise argparse.ArgumentTypeError(f"{text!r}: {requirement}")
        return value

    parse.__name__ = requirement  # argparse names the type by it if anything else goes wrong
    return parse


_positive = _checked(lambda v: v > 0, "must be a positive number")
_percentile = _checked(lambda v: 0 < v <= 100, "a percentile must lie in (0, 100]")
_tolerance = _checked(lambda v: v >= 0, "must be a finite number >= 0")
_speed = _checked(
    lambda v: v >= 0,
    "must be >= 0: it is the ground speed; to fly the other way add 180 to --heading-deg",
)


def _count(text: str) -> int:
    """A positive whole number (``--runs``, ``--workers``, ``--chunk``)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be a positive whole number")
    return value


_count.__name__ = "positive whole number"


def reduce_heading_deg(heading_deg: float) -> float:
    """The same direction in (-180, 180] degrees (exact: ``math.fmod`` does not round)."""
    h = math.fmod(heading_deg, 360.0)
    if h > 180.0:
        h -= 360.0
    elif h <= -180.0:
        h += 360.0
    return h + 0.0  # -0.0 -> 0.0


def _heading(text: str) -> float:
    return reduce_heading_deg(_number(text))


_heading.__name__ = "heading in degrees"


def resolve_airframe(spec: str) -> Airframe:
    """A built-in airframe name (:data:`~derive.airframes.AIRFRAMES`) or the path of a parameter file.

    Raises
    ------
    AirframeError
        For an empty name, a name that is neither built in nor an existing file, or a bad file.
    """
    names = ", ".join(AIRFRAMES)
    if not spec.strip():
        raise AirframeError(
            f"--airframe is empty: give a built-in airframe ({names}) or the path of a parameter file (.toml)"
        )
    if spec in AIRFRAMES:
        return builtin_airframe(spec)
    path = Path(spec)
    if path.exists():
        return load_airframe(path)
    raise AirframeError(
        f"{spec}: no such parameter file, and not a built-in airframe{did_you_mean(spec, AIRFRAMES)} "
        f"(the built-in ones are {names})"
    )


def _existing_folder(text: str, option: str) -> Path:
    if not text.strip():
        raise UsageError(f"{option} is empty: give a folder")
    path = Path(text)
    if not path.exists():
        raise UsageError(f"{option} {text}: no such folder")
    if not path.is_dir():
        raise UsageError(f"{option} {text}: not a folder")
    return path


def _refuse_committed_folder(out: Path, root: Path) -> None:
    """``--out`` must not be the repository root, its generated/ (or a folder inside) or its docs/:
    there the written files would replace the committed derivation."""
    out, root = out.resolve(), root.resolve()
    committed = [root / render.GENERATED_DIRS[0], root / "docs"]
    if out == root or any(out == c or c in out.parents for c in committed[:1]) or out == committed[1]:
        raise UsageError(
            f"--out {out}: refusing to write into the repository's committed derivation "
            f"({root}/{render.GENERATED_DIRS[0]}/ and {root}/docs/); give a folder of its own"
        )


def _output_folder(text: str) -> Path:
    """``--out``: an existing folder, or a new one whose parent exists (the caller creates it once
    everything is rendered, so a refused run makes no folder)."""
    if not text.strip():
        raise UsageError("--out is empty: give a folder")
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise UsageError(f"--out {text}: exists and is not a folder")
    if not path.exists():
        parent = path.absolute().parent
        if not parent.is_dir():
            raise UsageError(f"--out {text}: the parent folder {parent} does not exist; create it first")
    return path


def _fmu_folder(text: str) -> Path:
    """``fmu --out``: a folder, created with its parents (the default build/fmu on a fresh clone);
    it only ever receives finished ``.fmu`` files."""
    if not text.strip():
        raise UsageError("--out is empty: give a folder")
    path = Path(text)
    blocking = next((p for p in (path, *path.parents) if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        raise UsageError(f"--out {text}: {blocking} exists and is not a folder")
    path.mkdir(parents=True, exist_ok=True)
    return path


# -- commands --------------------------------------------------------------------------------------


def _selected_models(names: Sequence[str] | None) -> tuple[str, ...]:
    if not names:
        return ALL_MODELS
    return tuple(n for n in catalog.KNOWN_MODELS if n in set(names))  # the usual order, each once


#: generate and check render the models in one process per usable core (derive.manifest.outputs_for).
_JOBS = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _built_models(args: argparse.Namespace, airframe: Airframe | None = None) -> list[Model]:
    """The models of ``--model`` (default: all), or with ``--options`` the base models of
    ``--model`` with those options (:func:`derive.catalog.custom`)."""
    if getattr(args, "geometry", None) is not None:
        return _geometry_models(args, airframe)
    models = _selected_models(args.model)
    if args.options is None:
        return [catalog.build(m) for m in models]
    bases = [m for m in models if m not in BASE_MODELS] if args.model else []
    if bases or not args.model:
        raise UsageError(
            f"--options applies to base models given with --model ({', '.join(BASE_MODELS)})"
            + (f", not {', '.join(bases)}" if bases else "")
        )
    return [catalog.custom(m, args.options) for m in models]


def _geometry_models(args: argparse.Namespace, airframe: Airframe) -> list[Model]:
    """``generate --geometry FILE [--scale S] [--variant V] [--options LIST]``: the models of ``airframe``
    (the geometry file's rotors on the airframe's values), ``<variant>_<file stem>`` (with
    ``_<options>``), both geometry variants by default (:func:`derive.catalog.model_for`: the full
    inertia tensor where the airframe declares products of inertia)."""
    if args.model:
        raise UsageError("--geometry derives the models of a geometry file: give --variant, not --model")
    names = [f"{v}_{airframe.geometry.name}" for v in args.variant or GEOMETRY_VARIANTS]
    return [catalog.model_for(n, airframe, tuple(args.options or ())) for n in names]


def _relocated(outputs: list[Output]) -> list[Output]:
    """For ``--out``: what goes under generated/ (c/, python/) at the top, the rest where it is."""
    return [Output(o.path.removeprefix(f"{render.GENERATED_DIRS[0]}/"), o.text) for o in outputs]


def _model_options(text: str) -> tuple[str, ...]:
    """``--options lag,wind,imu``: names of derive.options.OPTIONS, comma-separated."""
    chosen = tuple(o.strip() for o in text.split(",") if o.strip())
    unknown = [o for o in chosen if o not in OPTIONS]
    if not chosen or unknown:
        guess = did_you_mean(unknown[0], OPTIONS) if unknown else ""
        what = f"unknown option {shown(unknown[0])}{guess}; " if unknown else ""
        raise argparse.ArgumentTypeError(
            f"{shown(text)}: {what}give options from {', '.join(OPTIONS)}, comma-separated (e.g. lag,wind,imu)"
        )
    return chosen


def _one_of(names: Sequence[str], what: str) -> Callable[[str], str]:
    """An argparse type: one of ``names``, else an error with the closest one (argparse's ``choices``
    lists them all but guesses none)."""

    def parse(text: str) -> str:
        if text not in names:
            raise argparse.ArgumentTypeError(
                f"unknown {what} {shown(text)}{did_you_mean(text, names)}; choose from {', '.join(names)}"
            )
        return text

    parse.__name__ = what
    return parse


def _flight_folder(text: str) -> Path:
    """``simulate --out``: a folder, or a new one (made with its parents once the flight is loaded);
    refused before any work when it, or a folder above it, exists and is not a folder."""
    if not text.strip():
        raise UsageError("--out is empty: give a folder")
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise UsageError(f"--out {text}: exists and is not a folder")
    blocking = next((p for p in path.parents if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        raise UsageError(f"--out {text}: {blocking} exists and is not a folder")
    return path


def _free_space(path: Path) -> int:
    """Bytes free on the file system of ``path`` (or of the nearest folder above it that exists)."""
    existing = next(p for p in (path, *path.parents) if p.exists())
    return shutil.disk_usage(existing).free


def _size(n: float) -> str:
    """A size in bytes as people read it: 950 bytes, 12.4 kB, ... up to PB."""
    units = ("bytes", "kB", "MB", "GB", "TB", "PB")
    power = 0 if n < 1000 else min(int(math.log10(n) // 3), len(units) - 1)
    return f"{n:.0f} bytes" if power == 0 else f"{n / 1000**power:.3g} {units[power]}"


def _simulate(args: argparse.Namespace) -> int:
    """Fly a scenario; write DIR/<scenario>.csv (streamed as it flies), its metadata
    DIR/<scenario>.json and its figures; print why and when the flight ended.

    Exit status 0 when the flight ended at its duration or at a battery cut-off, 3 when a state
    stopped being finite (the CSV then holds the flight up to there), 130 on Ctrl-C.
    """
    from derive.sim import plots, scenario  # matplotlib and the compiled plant: only for this command
    from derive.sim.record import Recorder

    out = _flight_folder(args.out)
    sc = scenario.load_scenario(args.scenario)
    csv_path, meta_path = out / f"{sc.name}.csv", out / f"{sc.name}.json"
    targets = [] if args.no_csv else [csv_path, meta_path]
    if not args.no_figures:
        targets += [out / f"{sc.name}_{kind}.png" for kind in plots.kinds(sc.model.output_names, "estimator" in sc.tables)]
    for target in targets:
        if target.is_dir():
            raise UsageError(f"--out {args.out}: {target} exists and is a folder, not a file")
    if not args.no_csv:
        rows, size = sc.csv_size()
        free = _free_space(out)
        if size > free:
            raise UsageError(
                f"{sc.origin}: duration: the flight's CSV would take up to {_size(size)} ({rows} rows at "
                f"rates.record {sc.record_rate:g} Hz), more than the {_size(free)} free where --out {args.out} is; "
                "shorten the flight, lower rates.record, or give --no-csv"
            )
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    progress = None if sys.stderr.isatty() else False
    try:
        with contextlib.nullcontext() if args.no_csv else files.atomic_file(csv_path) as fh:
            result = sc.run(backend=args.backend, progress=progress, recorder=Recorder("figures", fh))
        if not args.no_csv:
            written.append(csv_path)
            written.append(files.write_atomic(meta_path, _metadata(sc, result)))
        if not args.no_figures:
            references = sc.reference_samples(result.t)
            plots.figures(result, out, sc.name, references=references, param_names=sc.model.param_names,
                          written=written)  # fmt: skip
    except KeyboardInterrupt:
        print(f"interrupted: {_written(written)}", file=sys.stderr)
        return 130
    except OSError as exc:
        where = f"{exc.filename}: {exc.strerror}" if exc.filename else str(exc)
        print(f"error: {where}; {_written(written)}", file=sys.stderr)
        return 2
    print(f"{sc.name}: {sc.model.name}, {result.reason}")
    print(f"flight time: {result.ended[0]:.6g} s")
    for path in written:
        print(f"  {path}")
    if result.diverged:
        kept = "the CSV holds the flight up to there" if not args.no_csv else "no CSV was asked for"
        print(f"error: the flight diverged ({result.reason}); {kept}", file=sys.stderr)
        return 3
    return 0


def _check_cluster(args: argparse.Namespace) -> None:
    """``--scheduler`` an address, and not with ``--workers`` (sweep, tune)."""
    if args.scheduler is not None and not re.fullmatch(r"[a-z]+://\S+:\d+", args.scheduler):
        raise UsageError(f"--scheduler {args.scheduler}: give the scheduler's address, e.g. tcp://10.0.0.5:8786")
    if args.scheduler is not None and args.workers is not None:
        raise UsageError("--workers sets the size of the LocalCluster; a running cluster (--scheduler) has its own")


def _sweep(args: argparse.Namespace) -> int:
    """Fly a sweep on Dask into DIR/<sweep>/ (resuming its parts), then write its figures and summary."""
    from derive.sweep import report, runner, store  # dask, pandas, pyarrow: only for this command
    from derive.sweep.spec import SweepError

    out = _flight_folder(args.out)
    _check_cluster(args)
    try:
        source = runner.sweep_source(args.sweep, args.runs)
        folder = out / source.name
        table = runner.run_sweep(args.sweep, out, workers=args.workers, chunk=args.chunk, scheduler=args.scheduler,
                                 runs=args.runs, progress=sys.stderr.isatty())  # fmt: skip
    except (SweepError, store.SweepFolderError) as exc:
        raise UsageError(str(exc)) from None
    except (TimeoutError, OSError) as exc:
        if args.scheduler is None:
            raise
        raise UsageError(f"--scheduler {args.scheduler}: no Dask scheduler answered ({exc})") from None
    except KeyboardInterrupt:
        done = len(store.parts(folder)) if folder.is_dir() else 0
        print(f"interrupted: {done} part(s) in {folder}; the same command resumes from them", file=sys.stderr)
        return 130
    written = [] if args.no_figures else report.report(folder, table)
    manifest = json.loads((folder / store.MANIFEST).read_text(encoding="utf-8"))
    print(report.summary(table, manifest), end="")
    print(f"{len(store.parts(folder))} part(s) in {folder}")
    for path in written:
        print(f"  {path}")
    return 0


def _tune(args: argparse.Namespace) -> int:
    """Tune PID loops of a scenario on Dask; write the gains as a scenario fragment and the figures."""
    from derive.sweep import tune  # dask, scipy.optimize: only for this command

    out = _flight_folder(args.out)
    _check_cluster(args)
    if args.percentile is not None and args.sweep is None:
        raise UsageError("--percentile: a percentile of the runs' costs needs --sweep (one flight has one cost)")
    loops = tuple(part.strip() for part in args.loops.split(",") if part.strip())
    try:
        result = tune.tune(args.scenario, loops, sweep=args.sweep, percentile=args.percentile, duration=args.duration,
                           workers=args.workers, scheduler=args.scheduler, generations=args.generations,
                           population=args.population, seed=args.seed)  # fmt: skip
    except tune.TuneError as exc:
        message = str(exc)
        raise UsageError(f"--{message}" if message.startswith(("loops:", "percentile:", "duration:")) else message) from None
    except (TimeoutError, OSError) as exc:
        if args.scheduler is None:
            raise
        raise UsageError(f"--scheduler {args.scheduler}: no Dask scheduler answered ({exc})") from None
    out.mkdir(parents=True, exist_ok=True)
    written = [tune.write_fragment(result, out), *([] if args.no_figures else tune.figures(result, out))]
    flights = "one flight" if result.runs == 1 else f"{result.runs} runs of {args.sweep}"
    statistic = "" if result.runs == 1 else (" (mean)" if args.percentile is None else f" ({args.percentile:g}th percentile)")
    print(f"tune {result.scenario}: {', '.join(result.loops)} over {flights} of {result.duration:g} s; "
          f"{result.evaluations} candidates in {result.generations + 1} generations, {result.seconds:.0f} s")  # fmt: skip
    print(f"cost{statistic}: {result.before:.6g} before (the scenario's gains), {result.after:.6g} after")
    for name, value in result.tuned.items():
        print(f"  {name}: {result.start[name]:g} -> {value:.6g}")
    for path in written:
        print(f"  {path}")
    return 0


def _written(paths: Sequence[Path]) -> str:
    """What a stopped ``simulate`` leaves: the files written in full (no file is left half-written)."""
    return "written before it: " + ", ".join(map(str, paths)) if paths else "nothing was written"


def _metadata(sc: Scenario, result: Result) -> str:
    """DIR/<scenario>.json: what the CSV beside it holds (scenario, model, the unit of every column,
    the versions that made it), so that the CSV stays a plain table with one header line."""
    import importlib.metadata
    import platform

    versions = {"python": platform.python_version()}
    for package in ("quadcopter-derive", "numpy", "sympy", "casadi"):
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:  # pragma: no cover - a source tree without install
            versions[package] = "unknown"
    meta = {
        "scenario": sc.name,
        "origin": sc.origin,
        "description": sc.description,
        "model": sc.model.name,
        "airframe": sc.airframe.name,
        "seed": sc.seed,
        "rates_hz": {"plant": 1.0 / sc.dt, "control": sc.control_rate, "record": sc.record_rate},
        "reason": result.reason,
        "flight_time_s": float(result.ended[0]),
        # [[failures]]: each failing rotor (1-based, the model's Omega<i>) and when it stops (s)
        "failures": [] if sc.failures is None else [
            {"rotor": i + 1, "time_s": float(t)} for i, t in enumerate(sc.failures) if np.isfinite(t)
        ],
        "estimator": None if result.estimates is None else _estimator_summary(sc, result.estimates),
        "csv": f"{sc.name}.csv",
        "columns": [{"name": name, "unit": unit} for name, unit in sc.units().items()],
        "versions": versions,
    }
    return json.dumps(meta, indent=2) + "\n"


def _estimator_summary(sc: Scenario, estimates) -> dict:
    """The [estimator]'s consistency over the flight (vehicle 0): the mean NEES against its degrees of
    freedom, and each group's rate, updates, gate rejections and mean NIS against its degrees of freedom."""
    groups = sc.tables["estimator"]["groups"]
    return {
        "type": "ekf", "error_coordinates": list(estimates.names),
        "nees_mean": float(np.nanmean(estimates.nees[:, 0])), "nees_dof": len(estimates.names),
        "groups": {g: {"rate_hz": float(groups[g]), "updates": estimates.updates[g], "rejected": int(estimates.rejected[g][0]),
                       "nis_mean": float(estimates.nis_mean[g][0]), "nis_dof": estimates.dof[g]} for g in estimates.nis},
    }  # fmt: skip


def _generate(args: argparse.Namespace) -> int:
    # None: each model its own default airframe (derive.catalog.default_airframe), as make derive does.
    airframe = None if args.airframe is None else resolve_airframe(args.airframe)
    models = _selected_models(args.model)
    if args.geometry is None and (args.scale is not None or args.variant):
        raise UsageError("--scale and --variant apply to --geometry FILE")
    if args.geometry is not None:
        if args.out is None:
            raise UsageError(
                "--geometry makes new models: write them to a folder of their own with --out DIR"
            )
        # The geometry file's rotors with the airframe's values (default: the default airframe's).
        args.scale = 1 if args.scale is None else args.scale
        airframe = (airframe or builtin_airframe(DEFAULT_AIRFRAME)).with_geometry(
            load_geometry(args.geometry, args.scale)
        )
    if args.options is not None and args.out is None:
        raise UsageError("--options makes new models: write them to a folder of their own with --out DIR")
    if args.out is not None:
        # The folder is checked before the (slow) derivation and made after it: a bad --out is
        # reported at once, and a run refused on the way leaves nothing behind.
        out = _output_folder(args.out)
        _refuse_committed_folder(out, Path("." if args.root is None else args.root))
        outputs = _relocated(outputs_for(_built_models(args, airframe), airframe, _JOBS))
        out.mkdir(exist_ok=True)
        changed = render.write_outputs(outputs, out, remove_stale=False)
        where = f"written in {out}"
    else:
        root = _existing_folder("." if args.root is None else args.root, "--root")
        custom = []
        if airframe is not None:
            custom.append(f"the airframe {args.airframe!r}")
        if models != ALL_MODELS:
            custom.append(f"only {', '.join(models)}")
        if custom:
            raise UsageError(
                f"refusing to write {' and '.join(custom)} into {root}/{render.GENERATED_DIRS[0]}/ and "
                f"{root}/docs/: those hold the committed derivation (every model, the default airframe "
                f"{DEFAULT_AIRFRAME}), and make check-generated compares against it; "
                "write to another folder with --out DIR"
            )
        changed = render.write_outputs(all_outputs(airframe, jobs=_JOBS), root)
        where = "written or removed"
    print(f"derive: {len(changed)} file(s) {where}" + "".join(f"\n  {c}" for c in changed))
    return 0


def _fmu(args: argparse.Namespace) -> int:
    """Build OUT/<model>.fmu for each selected model (FMI 2.0, Model Exchange and Co-Simulation)."""
    from derive import fmu  # the FMI headers come from FMPy: only for this command

    airframe = None if args.airframe is None else resolve_airframe(args.airframe)
    # Every description rendered before anything is written: an airframe without a value a model
    # needs stops the command with no folder made and no FMU replaced.
    try:
        rendered = [fmu.fmu_sources(m, airframe) for m in _built_models(args)]
        fmu.build_tools()  # a missing compiler or FMPy stops the command before the folder is made
        out = _fmu_folder(args.out)
        for sources in rendered:
            print(f"  {fmu.pack_fmu(sources, out)}")
    except fmu.FmuError as exc:
        raise UsageError(str(exc)) from None
    return 0


def _fragment_path(text: str) -> Path:
    """``identify --out``: a file; its folder is made with its parents once the log is fitted, so it
    is refused before any work when it, or a folder above it, exists and is not a folder."""
    if not text.strip():
        raise UsageError("--out is empty: give the fragment's file, e.g. --out build/identified.toml")
    path = Path(text)
    if path.is_dir():
        raise UsageError(
            f"--out {text}: is a folder; give the fragment's file, e.g. {path / 'identified.toml'}"
        )
    blocking = next((p for p in path.parents if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        raise UsageError(f"--out {text}: {blocking} exists and is not a folder")
    return path


def _identify(args: argparse.Namespace) -> int:
    """Fit the plant parameters of a thrust-stand log; write the airframe fragment, then its figures."""
    from derive.identify import LogError, figures, fragment, identify  # matplotlib, scipy.stats: only here

    out = _fragment_path(args.out)
    folder = out.parent if args.figures is None else Path(args.figures)
    if not args.no_figures and (
        blocking := next((p for p in (folder, *folder.parents) if p.exists() and not p.is_dir()), None)
    ):
        raise UsageError(f"--figures {folder}: {blocking} exists and is not a folder")
    if args.base is not None and args.base not in AIRFRAMES and not Path(args.base).is_file():
        raise UsageError(
            f"--base {args.base}: not a built-in airframe{did_you_mean(args.base, AIRFRAMES)} ({', '.join(AIRFRAMES)}) "
            "and no such parameter file"
        )
    try:
        result = identify(
            args.log, samples=args.samples, speed=args.speed, poles=args.poles, esc_range=args.esc_range
        )
    except LogError as exc:
        raise UsageError(str(exc)) from None
    written, left_out = fragment.write_fragment(result, out, args.base)
    for note in left_out:
        print(f"warning: {note}", file=sys.stderr)
    paths = [written]
    if not args.no_figures:
        paths += figures.figures(result, folder, out.stem)
    print(result.summary())
    for path in paths:
        print(f"  {path}")
    return 0


def _esc_range(text: str) -> tuple[float, float]:
    """``--esc-range 1000,2000``: the ESC's pulse widths (µs) at duty 0 and 1."""
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"{text!r}: give LOW,HIGH in µs, e.g. 1000,2000")
    low, high = (_number(part) for part in parts)
    if not 0 <= low < high:
        raise argparse.ArgumentTypeError(f"{text!r}: needs 0 <= LOW < HIGH")
    return low, high


_esc_range.__name__ = "pulse range"


def _check(args: argparse.Namespace) -> int:
    root = _existing_folder(args.root, "--root")
    airframe = None if args.airframe is None else resolve_airframe(args.airframe)
    problems = render.check_outputs(all_outputs(airframe, jobs=_JOBS), root)
    if problems:
        print("generated files are stale; run `make derive`:\n" + "\n".join(problems), file=sys.stderr)
        return 1
    print("generated files match a fresh derivation")
    return 0


def _require_finite(lin: Linearization, dt_option: str) -> None:
    if not (np.all(np.isfinite(lin.A)) and np.all(np.isfinite(lin.B))):
        raise UsageError(f"{lin.model}: the linearization A, B is not finite at this operating point")
    if lin.Ad is not None and not (np.all(np.isfinite(lin.Ad)) and np.all(np.isfinite(lin.Bd))):
        raise UsageError(
            f"{dt_option} {lin.dt:g}: the zero-order-hold pair Ad = expm(A dt), Bd is not finite "
            "(the matrix exponential overflows); use a sample time of the order of the dynamics, e.g. 0.01 s"
        )


def _linearize(args: argparse.Namespace) -> int:
    p, model = resolve_airframe(args.airframe).values, build_model(args.model)
    heading = math.radians(args.heading_deg)
    op = analysis.trim(model, p, args.speed, heading, max_rotor_speed=args.max_rotor_speed)
    lin = analysis.linearize(model, op.x, op.u, p, dt=args.dt)
    _require_finite(lin, "--dt")
    print(format_linearization(lin, op))
    return 0


def _compare(args: argparse.Namespace) -> int:
    p, heading = resolve_airframe(args.airframe).values, math.radians(args.heading_deg)
    first, second = build_model(args.first), build_model(args.second)
    result = analysis.compare(first, second, p, args.speed, heading, rtol=args.rtol, atol=args.atol)
    print(format_comparison(result))
    return 1 if result.differences else 0


# -- text ------------------------------------------------------------------------------------------


def _trim_line(op: OperatingPoint, width: int) -> str:
    angles = ", ".join(
        f"{n} = {round(math.degrees(v), 4) + 0.0:+.4f} deg"  # + 0.0 turns -0.0 into 0.0
        for n, v in zip(("phi", "theta", "psi"), (op.phi, op.theta, op.psi))
    )
    speeds = ", ".join(f"{w:.3f}" for w in op.u)
    return f"  {op.model:<{width}}  {angles}; rotor speeds {speeds} rad/s"


def format_comparison(c: Comparison) -> str:
    """The comparison as text: both trims, the state mapping, then every differing entry."""
    a, b = c.first.model, c.second.model
    width = max(len(a), len(b))
    lines = [f"compare {a} and {b} at {c.first.describe()}", "trim (each model its own):"]
    lines += [_trim_line(op, width) for op in (c.first, c.second)]
    if c.renamed:
        euler, body = ", ".join(e for e, _ in c.renamed), ", ".join(r for _, r in c.renamed)
        lines.append(
            f"states mapped by name; the Euler rates {euler} are compared as the body rates {body} "
            "(the near-hover models use Euler rates as body rates; equal at phi = theta = 0)"
        )
    else:
        lines.append("states mapped by name (same layout)")
    tolerance = f"|a - b| > {c.atol:g} + {c.rtol:g} max(|a|, |b|)"
    if not c.differences:
        lines.append(f"A and B are identical ({tolerance} nowhere)")
        return "\n".join(lines)
    count = len(c.differences)
    lines.append(f"A, B differ in {count} {'entry' if count == 1 else 'entries'} ({tolerance}):")
    label_width = max(len(d.label) for d in c.differences)
    lines.append(f"  {'entry':<{label_width}}  {a:>{max(width, 14)}}  {b:>{max(width, 14)}}")
    lines += [
        f"  {d.label:<{label_width}}  {d.first:>{max(width, 14)}.6g}  {d.second:>{max(width, 14)}.6g}"
        for d in c.differences
    ]
    return "\n".join(lines)


def _entries(name: str, M: np.ndarray, rows: tuple[str, ...], cols: tuple[str, ...]) -> list[str]:
    return [f"  {name}[{rows[i]}'/{cols[j]}] = {M[i, j]:.6g}" for i, j in zip(*np.nonzero(M))]


def format_linearization(lin: Linearization, op: OperatingPoint) -> str:
    """The operating point, the non-zero entries of A and B (and Ad, Bd), and the eigenvalues of A."""
    lines = [f"linearize {lin.model} at {op.describe()}", "trim:", _trim_line(op, len(lin.model))]
    lines.append("non-zero entries of A = df/dx and B = df/du:")
    lines += _entries("A", lin.A, lin.state_names, lin.state_names)
    lines += _entries("B", lin.B, lin.state_names, lin.input_names)
    if lin.Ad is not None:
        lines.append(f"zero-order hold, dt = {lin.dt:g} s: non-zero entries of Ad and Bd:")
        lines += _entries("Ad", lin.Ad, lin.state_names, lin.state_names)
        lines += _entries("Bd", lin.Bd, lin.state_names, lin.input_names)
    eigenvalues = np.sort_complex(np.linalg.eigvals(lin.A))
    lines.append(
        "eigenvalues of A: " + ", ".join(f"{e.real:.6g}" if e.imag == 0 else f"{e:.6g}" for e in eigenvalues)
    )
    return "\n".join(lines)


# -- the parser ------------------------------------------------------------------------------------


def _airframe_option(
    cmd: argparse.ArgumentParser, help_text: str, default: str | None = DEFAULT_AIRFRAME
) -> None:
    cmd.add_argument("--airframe", default=default, metavar="NAME|FILE", help=help_text)


def _positive_scale(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{shown(text)} is not a number (the arm in m, e.g. 0.25)") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"{shown(text)}: the scale must be a positive number of metres")
    return value


def _model_selection_options(cmd: argparse.ArgumentParser, what_options_make: str) -> None:
    """``--model`` (repeatable) and ``--options``, read by :func:`_built_models`."""
    cmd.add_argument(
        "--model", action="append", type=_one_of(catalog.KNOWN_MODELS, "model"), metavar="NAME",
        help=f"only this model (repeatable; default: all of {', '.join(ALL_MODELS)})",
    )  # fmt: skip
    cmd.add_argument(
        "--options", type=_model_options, default=None, metavar="LIST",
        help=f"real-world options for each --model (a base model), comma-separated from {', '.join(OPTIONS)}; "
        + what_options_make,
    )  # fmt: skip


def _operating_point_options(cmd: argparse.ArgumentParser) -> None:
    cmd.add_argument(
        "--speed", type=_speed, default=0.0, help="ground speed in m/s, >= 0 (default: 0, hover)"
    )
    cmd.add_argument(
        "--heading-deg", type=_heading, default=0.0,
        help="heading = yaw in degrees, reduced to (-180, 180] (default: 0)",
    )  # fmt: skip
    _airframe_option(
        cmd, f"built-in airframe {', '.join(AIRFRAMES)} or a TOML file (default: {DEFAULT_AIRFRAME})"
    )


class _Parser(argparse.ArgumentParser):
    """Errors as one line and a pointer to ``--help``: the usage text depends on the terminal width.

    Values such as ``-1e-3`` are values, not options (Python 3.13's argparse rule; 3.11 and 3.12 read
    only ``-1`` and ``-.5`` as negative numbers, so ``--rtol -1e-3`` was "expected one argument").
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-\.?\d")

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n(see {self.prog} --help)\n")


def parser(prog: str = PROG) -> argparse.ArgumentParser:
    """The argument parser of :func:`main`."""
    top = _Parser(
        prog=prog,
        description="Derive quadcopter plant models and write their C and Python; trim, linearize and compare them.",
    )
    sub = top.add_subparsers(
        dest="command", required=True, metavar="{generate,check,linearize,compare,simulate,sweep,tune,fmu,identify}"
    )
    gen = sub.add_parser(
        "generate", help="derive the models and write the C, the Python and docs/equations.md",
        description="Without options: every model, the default airframe, into ROOT/generated and ROOT/docs "
        "(what make derive does). A custom airframe or a subset of models needs --out.",
    )  # fmt: skip
    where = gen.add_mutually_exclusive_group()
    where.add_argument(
        "--root", default=None, help="repository root whose generated/ and docs/ are written (default: .)"
    )
    where.add_argument(
        "--out", default=None, metavar="DIR",
        help="write DIR/c/, DIR/python/ and DIR/docs/equations.md instead (created if its parent exists)",
    )  # fmt: skip
    _airframe_option(
        gen,
        f"built-in airframe {', '.join(AIRFRAMES)} or a TOML file, for every model (default: each model's own: "
        f"{DEFAULT_AIRFRAME}, and the DC-motor models' {catalog.DC_AIRFRAME})",
        default=None,
    )
    _model_selection_options(gen, "writes <model>_<options> with --out")
    gen.add_argument(
        "--geometry", default=None, metavar="FILE",
        help="derive the models of a PX4 geometry file (rotor positions, axes, spins), <variant>_<file stem>, "
        "with --out; the airframe's values with the file's rotors",
    )  # fmt: skip
    gen.add_argument(
        "--scale", type=_positive_scale, default=None, metavar="S",
        help="with --geometry: multiply the file's positions by S (PX4 normalizes some files to a unit arm: S is the arm in m)",
    )  # fmt: skip
    gen.add_argument(
        "--variant", action="append", choices=GEOMETRY_VARIANTS, default=None,
        help=f"with --geometry: only this variant (repeatable; default: {' and '.join(GEOMETRY_VARIANTS)})",
    )  # fmt: skip
    gen.set_defaults(func=_generate)
    chk = sub.add_parser("check", help="fail when generated files differ from a fresh derivation")
    chk.add_argument("--root", default=".", help="repository root to compare (default: .)")
    _airframe_option(
        chk, "the airframe the committed files were made with (default: each model's own)", default=None
    )
    chk.set_defaults(func=_check)
    lin = sub.add_parser("linearize", help="trim a model and print A, B (and the ZOH pair) and eigenvalues")
    lin.add_argument(
        "model", type=_one_of(MODEL_NAMES, "model"), metavar="MODEL", help=f"one of {', '.join(MODEL_NAMES)}"
    )
    _operating_point_options(lin)
    lin.add_argument(
        "--dt", type=_positive, default=None, help="also print the zero-order-hold pair for dt (s)"
    )
    lin.add_argument("--max-rotor-speed", type=_positive, default=None, help="rotor-speed limit in rad/s")
    lin.set_defaults(func=_linearize)
    cmp = sub.add_parser(
        "compare", help="linearize two models at one flight condition; exit 1 if they differ"
    )
    cmp.add_argument(
        "first",
        type=_one_of(MODEL_NAMES, "model"),
        metavar="FIRST",
        help=f"a model: {', '.join(MODEL_NAMES)}",
    )
    cmp.add_argument(
        "second", type=_one_of(MODEL_NAMES, "model"), metavar="SECOND", help="another model (or the same)"
    )
    _operating_point_options(cmp)
    cmp.add_argument("--rtol", type=_tolerance, default=1e-8, help="relative tolerance, >= 0 (default: 1e-8)")
    cmp.add_argument(
        "--atol", type=_tolerance, default=1e-10, help="absolute tolerance, >= 0 (default: 1e-10)"
    )
    cmp.set_defaults(func=_compare)
    sim = sub.add_parser(
        "simulate", help="fly a scenario (shipped name or TOML file); write its CSV and figures",
        description="Fly SCENARIO on the compiled generated C; write DIR/<scenario>.csv (t, then every state, "
        "input and output by its generated name) and DIR/<scenario>_*.png.",
    )  # fmt: skip
    sim.add_argument("scenario", metavar="SCENARIO", help="a shipped scenario's name or a scenario TOML file")
    sim.add_argument(
        "--out", default="build/flights", metavar="DIR", help="output folder (default: build/flights)"
    )
    what = sim.add_mutually_exclusive_group()
    what.add_argument("--no-figures", action="store_true", help="write only the CSV")
    what.add_argument("--no-csv", action="store_true", help="write only the figures (make figures)")
    sim.add_argument("--backend", choices=("c", "casadi"), default="c",
                     help="c: the compiled generated C (default); casadi: no compiler needed, slower")  # fmt: skip
    sim.set_defaults(func=_simulate)
    _sweep_parser(sub)
    _tune_parser(sub)
    fmu = sub.add_parser(
        "fmu", help="export models as FMI 2.0 FMUs (Model Exchange and Co-Simulation)",
        description="Build DIR/<model>.fmu from the generated C of each model: modelDescription.xml, "
        "binaries/linux64/<model>.so and sources/ (needs a C compiler and the FMI headers of fmpy).",
    )  # fmt: skip
    _model_selection_options(fmu, "builds <model>_<options>.fmu")
    _airframe_option(
        fmu,
        f"built-in airframe {', '.join(AIRFRAMES)} or a TOML file whose values become the start values "
        f"(default: each model's own: {DEFAULT_AIRFRAME}, and the DC-motor models' {catalog.DC_AIRFRAME})",
        default=None,
    )
    fmu.add_argument("--out", default="build/fmu", metavar="DIR",
                     help="output folder, created with its parents (default: build/fmu)")  # fmt: skip
    fmu.set_defaults(func=_fmu)
    _identify_parser(sub)
    return top


def _cluster_options(cmd: argparse.ArgumentParser) -> None:
    """``--workers`` and ``--scheduler``: the Dask cluster of sweep and tune (checked by :func:`_check_cluster`)."""
    cmd.add_argument("--workers", type=_count, default=None, metavar="N",
                     help="worker processes of the LocalCluster (default: one per core)")  # fmt: skip
    cmd.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                     help="the address of a running Dask scheduler, instead of a LocalCluster")  # fmt: skip


def _sweep_parser(sub: argparse._SubParsersAction) -> None:
    swp = sub.add_parser(
        "sweep", help="fly a Monte-Carlo sweep (shipped name or TOML file) on Dask; write its table and figures",
        description="Fly every run of SWEEP in chunks as Dask tasks (a LocalCluster of one process per core, or a "
        "running cluster with --scheduler); write DIR/<sweep>/part-<first>-<last>.parquet per chunk, its "
        "manifest.json, the figures and summary.txt. The same sweep again resumes; another refuses the folder.",
    )  # fmt: skip
    swp.add_argument("sweep", metavar="SWEEP", help="a shipped sweep's name or a sweep TOML file")
    swp.add_argument("--out", default="build/sweeps", metavar="DIR", help="output folder (default: build/sweeps)")
    swp.add_argument("--runs", type=_count, default=None, metavar="N",
                     help="the number of runs instead of the file's (another sample set, another folder hash)")  # fmt: skip
    _cluster_options(swp)
    swp.add_argument("--chunk", type=_count, default=None, metavar="N",
                     help="runs per task (default: 100, fewer when that leaves a worker idle)")  # fmt: skip
    swp.add_argument("--no-figures", action="store_true", help="write only the parts and the manifest")
    swp.set_defaults(func=_sweep)


def _tune_parser(sub: argparse._SubParsersAction) -> None:
    tun = sub.add_parser(
        "tune", help="tune PID loops of a scenario (the tutorial's cost, differential evolution on Dask)",
        description="Tune kp, ki, kd of the named loops of SCENARIO's cascaded PID to minimize the integral of "
        "Q e^2 + R u^2 (Q = 1, R = 10: the companion tutorial's Optimal_PID/OptPID.m; e the loop's error, u its "
        "output), over its flight or the mean (or --percentile) over a sweep's runs; each generation of "
        "candidates flies as batches of vehicles on Dask. Writes DIR/<scenario>_tuned.toml (a [controller.gains] "
        "fragment) and DIR/<scenario>_tune_<loop>.png.",
    )  # fmt: skip
    tun.add_argument("scenario", metavar="SCENARIO", help="a shipped scenario's name or a scenario TOML file")
    tun.add_argument("--loops", required=True, metavar="LOOP,...", help="the loops to tune, e.g. roll,pitch")
    tun.add_argument("--sweep", default=None, metavar="SWEEP", help="a sweep of SCENARIO whose runs every candidate flies")
    tun.add_argument("--percentile", type=_percentile, default=None, metavar="P",
                     help="with --sweep: the P-th percentile of the runs' costs, P in (0, 100] (default: the mean)")  # fmt: skip
    tun.add_argument("--duration", type=_positive, default=None, metavar="S", help="fly S seconds instead of the scenario's duration")  # fmt: skip
    tun.add_argument("--generations", type=_count, default=12, metavar="N", help="generations of the search (default 12)")
    tun.add_argument("--population", type=_count, default=8, metavar="N",
                     help="candidates per generation per tuned gain (default 8)")  # fmt: skip
    tun.add_argument("--seed", type=int, default=0, metavar="N", help="the search's seed (default 0)")
    tun.add_argument("--out", default="build/tune", metavar="DIR", help="output folder (default: build/tune)")
    _cluster_options(tun)
    tun.add_argument("--no-figures", action="store_true", help="write only the fragment")
    tun.set_defaults(func=_tune)


def _identify_parser(sub: argparse._SubParsersAction) -> None:
    idf = sub.add_parser(
        "identify", help="fit b, d, tau_m, Omega_max, R_int (and the DC motor) to a thrust-stand log",
        description="Read LOG, the CSV export of the RCbenchmark / Tyto Robotics thrust-stand software; fit each "
        "parameter it holds with a 95 %% confidence interval; write FRAGMENT, an airframe fragment the airframe "
        "loader merges (SI units, ci95, sources), and figures of each fit (FRAGMENT's stem + _thrust.png, ...).",
    )  # fmt: skip
    idf.add_argument("log", metavar="LOG", help="the thrust-stand log (.csv)")
    idf.add_argument(
        "--out", required=True, metavar="FRAGMENT", help="the fragment to write (.toml), atomically"
    )
    idf.add_argument(
        "--base", default=None, metavar="NAME|FILE",
        help=f"the airframe the fragment is for ({', '.join(AIRFRAMES)} or a TOML file): written as its base key, "
        "so that FRAGMENT loads as an airframe; the merged airframe is checked before anything is written",
    )  # fmt: skip
    where = idf.add_mutually_exclusive_group()
    where.add_argument(
        "--figures", default=None, metavar="DIR", help="folder of the figures (default: FRAGMENT's)"
    )
    where.add_argument("--no-figures", action="store_true", help="write only the fragment")
    idf.add_argument("--samples", choices=("auto", "ramp", "plateaus"), default="auto",
                     help="ramp: every sample where the rotor turns; plateaus: the steady samples of an ESC "
                     "signal's steps; auto (default): plateaus when the ESC signal has them")  # fmt: skip
    idf.add_argument("--speed", choices=("auto", "optical", "electrical"), default="auto",
                     help="the speed column (default: optical, else electrical)")  # fmt: skip
    idf.add_argument("--poles", type=int, default=None, metavar="N",
                     help="magnet poles, for an electrical speed column holding the electrical speed")  # fmt: skip
    idf.add_argument("--esc-range", type=_esc_range, default=(1000.0, 2000.0), metavar="LOW,HIGH",
                     help="the ESC's pulse widths in µs at duty 0 and 1 (default: 1000,2000), for the DC motor")  # fmt: skip
    idf.set_defaults(func=_identify)


def main(argv: Sequence[str] | None = None, prog: str = PROG) -> int:
    """Run one command; returns the exit status (:data:`EXIT_CODES`).

    Parameters
    ----------
    argv : the arguments without the program name; ``sys.argv[1:]`` when None.
    prog : the program name in messages (``python -m derive`` passes its own).
    """
    args = parser(prog).parse_args(argv)  # exits 2 with "error: ..." on a bad command line
    try:
        with warnings.catch_warnings():
            # one line per warning (the default format repeats a line of our source after it)
            warnings.showwarning = _show_warning
            return _run(args)
    except KeyboardInterrupt:  # Ctrl-C outside a flight (which says what it wrote): files are whole or absent
        print("interrupted", file=sys.stderr)
        return 130


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"warning: {message}", file=sys.stderr)


def _run(args: argparse.Namespace) -> int:
    try:
        # Overflow in a trim far outside the flight envelope is reported as a TrimError, not as warnings.
        with np.errstate(all="ignore"):
            return args.func(args)
    except (
        UsageError,
        AirframeError,
        analysis.TrimError,
        analysis.LayoutError,
        ScenarioError,
        SimulationError,
        GeometryError,
    ) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader of our output stopped early (``| head``): not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so that exiting flushes nowhere
        return 0
    except OSError as exc:  # e.g. an unwritable folder; nothing was half-written (atomic writes)
        print(f"error: {exc.filename}: {exc.strerror}" if exc.filename else f"error: {exc}", file=sys.stderr)
        return 2
