"""`make bench`, the benchmark's one entry point: our generated code beside SymForce, CasADi, SymPy's printer.

Run from the repository root (``make bench`` runs the first form, after setting up .venv and .venv-bench)::

    .venv/bin/python -m bench.run [all] [--models table6_plus quat_x] [--repeats 51] [--quick]
                                  [--real-models table6_x_real quat_x_real quat_x_dc] [--real-repeats 21]
    .venv/bin/python -m bench.run report          # docs/benchmarks.md again from build/bench/results.json
    .venv/bin/python -m bench.run --diagnose      # what bounds each missed target, from the same results
    .venv-bench/bin/python -m bench.run symforce-gen --build B --models M ...      (run by ``all``)
    .venv-bench/bin/python -m bench.run symforce-python --build B --models M        (run by ``all``)
    .venv-bench/bin/python -m bench.run ekf-gen --build B                            (run by ``all``)

``all``: SymForce's code is generated in .venv-bench (bench/symforce_gen.py); for every model one C
harness is built under build/bench/ and every implementation of every benchmarked function
(:data:`bench.sources.BENCHED`, from the declarations) is checked against the reference
(:mod:`derive.reference`) before anything is timed (a disagreement aborts with a message naming
it); C timings, Python timings (per call and batches, CasADi's included), whole trajectories, the
wall time of ``python -m derive generate``, op counts (the generated comments) and Cortex-M4F sizes are
measured; then the real-world models (bench/realworld.py: ours only, every function each has, op
counts, checked ns per call, Cortex-M4F bytes and stack at -Os and -O2); where qemu-system-arm is
installed, the instructions per call of the firmware example's closed loop (:func:`bench.mcu.flight_instructions`);
the raw numbers go to
build/bench/results.json and the report (bench/report.py, templates/bench/benchmarks.md.j2) to
docs/benchmarks.md; the diagnosis of the missed targets (bench/diagnose.py: the floors, the
instruction counts of the compiled code) to build/bench/diagnosis.md, and to stdout with
``--diagnose``, which runs nothing and reads the last run's results.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np
import sympy as sp

from bench import (
    cbench,
    diagnose,
    ekfbench,
    mcu,
    pybench,
    realworld,
    report,
    simbench,
    sources,
    stepjac,
    sweepbench,
)
from bench.cbench import CHECK_ROWS, TABLE_ROWS
from bench.sources import BENCHED
from derive import casadi_backend as cb
from derive.airframes import builtin_airframe
from derive.codegen import C_TARGETS
from derive.functions import by_name
from derive.physics import build_model
from derive.reference import DT, assert_close, reference

ROOT = Path(__file__).resolve().parent.parent
BENCH_PYTHON = ROOT / ".venv-bench" / "bin" / "python"
AIRFRAME = "os4"
BATCH = 100_000
STEPS = 10_000  # 10 s at 1 kHz
SEED = 20240611


def _first_line(cmd: list[str]) -> str:
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, check=False).stdout
    except FileNotFoundError:
        return "not installed"
    return out.splitlines()[0].strip() if out else "unknown"


def machine() -> dict:
    lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
    model = re.search(r"Model name:\s*(.+)", lscpu)
    macros = (cbench.EIGEN_DIR / "Eigen" / "src" / "Core" / "util" / "Macros.h").read_text(encoding="utf-8")
    version = ".".join(
        re.search(rf"#define EIGEN_{w}_VERSION (\d+)", macros).group(1) for w in ("WORLD", "MAJOR", "MINOR")
    )
    where = (
        "Debian libeigen3-dev" if str(cbench.EIGEN_DIR).startswith("/usr") else "the copy in CasADi's wheel"
    )
    return {
        "cpu": model.group(1).strip() if model else platform.processor(),
        "cores": os.cpu_count(),
        "os": platform.platform(),
        "gcc": _first_line(["gcc", "--version"]),
        "g++": _first_line(["g++", "--version"]),
        "clang": _first_line(["clang", "--version"]),
        "arm-none-eabi-gcc": _first_line(["arm-none-eabi-gcc", "--version"]),
        "python": platform.python_version(),
        "sympy": sp.__version__,
        "casadi": ca.__version__,
        "numpy": np.__version__,
        "eigen": f"{version} ({where})",
    }


def load() -> list[float]:
    return list(os.getloadavg())


def busy(seconds: float = 1.0) -> float:
    """Fraction of all cores busy over ``seconds`` while this process sleeps: other work on the machine."""

    def sample() -> tuple[int, int]:
        fields = [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
        idle = fields[3] + fields[4]  # idle + iowait
        return sum(fields) - idle, sum(fields)

    try:
        b0, t0 = sample()
        time.sleep(seconds)
        b1, t1 = sample()
    except OSError:
        return float("nan")
    return (b1 - b0) / max(t1 - t0, 1)


def _bench_python(command: str, args: argparse.Namespace, models: list[str]) -> subprocess.CompletedProcess:
    """``python -m bench.run <command>`` in .venv-bench, where SymForce lives."""
    if not BENCH_PYTHON.exists():
        raise SystemExit(f"bench: {BENCH_PYTHON} is missing; `make bench` creates it (SymForce lives there)")
    cmd = [str(BENCH_PYTHON), "-m", "bench.run", command, "--build", str(args.build), "--models", *models]
    cmd += ["--py-repeats", str(args.py_repeats)]
    result = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise SystemExit(f"bench: {command} in .venv-bench failed:\n{result.stdout}\n{result.stderr}")
    return result


# -- C ---------------------------------------------------------------------------------------------------


def c_benchmarks(name: str, manifest: dict, args: argparse.Namespace, build: Path, level: str = "-O2") -> dict:
    model, frame, entry = build_model(name), builtin_airframe(AIRFRAME), manifest["models"][name]
    impls = []
    for target in C_TARGETS:
        precision = target.precision
        symbols = {fn.name: f"{name}{target.suffix}_{fn.name}" for fn in BENCHED}
        impls.append(
            sources.Impl(
                "ours", "ours (generated C)" + (", float" * (precision == "float")), precision, symbols
            )
        )
        impls.append(sources.sympy_source(model, precision))
        impls += [sources.casadi_source(model, precision, key=key) for key in sources.CASADI_OPTIONS]
        impls += [sources.symforce_source(model, precision, entry, cm) for cm in (False, True)]
        floor = sources.floor_source(model, precision)
        impls += [floor] if floor else []
        impls.append(sources.stores_source(model, precision))
        impls.append(sources.empty_source(precision))
    started = time.perf_counter()
    library = cbench.build(model, impls, build / name / cbench.level_folder(level), level=level)
    print(f"bench: {name} {level}: harness built in {time.perf_counter() - started:.1f} s", flush=True)
    x, u, p = cbench.sample(model, frame, TABLE_ROWS, SEED)
    harness = cbench.Harness(library, model, x, u, p)
    errors, cases = {}, []
    for impl in impls:
        for fn in BENCHED:
            if fn.name not in impl.symbols:
                continue
            if impl.key not in ("floor", "stores", "empty"):
                errors[f"{impl.key}/{impl.precision}/{fn.name}"] = harness.check(impl, fn, CHECK_ROWS)
            cases.append(cbench.Case(impl, fn.name))
    print(f"bench: {name}: {len(errors)} implementation/function pairs agree with the reference", flush=True)
    started = time.perf_counter()
    timings = harness.time(cases, args.repeats, args.batch_ms, SEED)
    print(f"bench: {name} {level}: C timings in {time.perf_counter() - started:.1f} s", flush=True)
    return {
        "timings": {"/".join(k): v for k, v in timings.items()},
        "labels": {f"{i.key}/{i.precision}": i.label for i in impls},
        # the language of each implementation's translation units (ours: the generated C), for the flags table
        "languages": {i.key: sorted({lang for _, _, lang in i.sources} or {"c"}) for i in impls},
        "errors": errors,
        "ops": {
            "ours": sources.ours_ops(model),
            "sympy": next(i.ops for i in impls if i.key == "sympy"),
            "symforce": {**entry["ops"], "rk4": entry["step"]["ops"]["rk4"]},
            "symforce_cm": entry["ops_column_major"],
        },
        "floor_calls": len(sources.trig_calls(model.rhs)),
        # A's and B's entries, and how many of them are structural non-zeros (what jacobians_sparse writes)
        **{key: sum(a.size(model) for a in by_name(fn).output_arrays())
           for key, fn in (("entries", "jacobians"), ("nnz", "jacobians_sparse"))},
        "targets": {
            t.precision: {"hoist_step": t.hoist_step, "zero_fill_loop": t.zero_fill_loop} for t in C_TARGETS
        },
        # what gcc made of each precision's jacobians, ours and SymPy's printer's (the float note)
        "code": {
            f"{impl.key}/{impl.precision}/jacobians": cbench.code_profile(library, impl.symbols["jacobians"])
            for impl in impls if impl.key in ("ours", "sympy")
        },
        "harness": harness,
        "inputs": (x, u, p),
    }


# -- Python ----------------------------------------------------------------------------------------------


def _lambdify_math(model, fn) -> object:
    """SymPy ``lambdify`` (``math``) of ``fn``'s matrices: vectors as flat lists, matrices as nested ones."""
    mats = [list(m) if m.shape[1] == 1 else m.tolist() for m in fn.matrices(model)]
    return sp.lambdify(
        [list(model.x), list(model.u), list(model.p)], mats[0] if len(mats) == 1 else mats, "math"
    )


def python_per_call(name: str, x: np.ndarray, u: np.ndarray, p: np.ndarray, args: argparse.Namespace) -> dict:
    """Our generated Python, lambdify and the compiled CasADi functions, per call, each checked first."""
    model = build_model(name)
    ours = pybench.load_module(ROOT / "generated" / "python" / f"{name}.py", f"ours_{name}")
    fns = cb.functions(model)
    if not fns.compiled:
        raise SystemExit("bench: the CasADi backend found no C compiler")
    calls, cases = 1000, {}
    for fn in BENCHED:
        lists, arrays = (pybench.point_inputs(fn, x, u, p, as_list) for as_list in (True, False))
        impls = []
        if "python" in fn.targets:
            impls.append(("ours", getattr(ours, fn.name), lists))
        if fn.expressions is not None:
            impls.append(("lambdify", _lambdify_math(model, fn), lists))
        if "casadi" in fn.targets:
            impls.append(("casadi", fns[fn.name], arrays))
        for key, call, inputs in impls:
            pybench.check_points(f"{key} {fn.name}", fn, model, call, inputs, x, u, p)
            cases[f"{key}/{fn.name}"] = (pybench.cycling(call, inputs, calls), calls)
    result = pybench.interleaved(cases, args.py_repeats, seed=1)
    print(f"bench: {name}: Python per call done", flush=True)
    return result


def python_batches(name: str, args: argparse.Namespace) -> dict:
    """One call on BATCH states: our numpy module, CasADi's evaluate_batch, lambdify (the reference)."""
    model, frame = build_model(name), builtin_airframe(AIRFRAME)
    ours = pybench.load_module(ROOT / "generated" / "python" / f"{name}_numpy.py", f"ours_{name}_numpy")
    bx, bu, _ = cbench.sample(model, frame, BATCH, SEED + 1)
    X, U, P = bx.T.copy(), bu.T.copy(), np.array(frame.values)  # state-major, one parameter vector for all
    ref, cases = reference(model), {}
    for fn in BENCHED:
        inputs = [{"x": X, "u": U, "p": P, "dt": DT}[a] for a in fn.inputs]
        impls = [("lambdify_numpy", lambda *a, fn=fn: ref.evaluate(fn.name, *a))]
        if "numpy" in fn.targets:
            impls.append(("ours_numpy", getattr(ours, fn.name)))
        if "casadi" in fn.targets:
            impls.append(("casadi_batch", lambda *a, fn=fn: cb.evaluate_batch(model, fn.name, *a)))
        expected = ref.expected(fn.name, *inputs)
        for key, call in impls:
            got = call(*inputs)
            got = [got] if len(fn.outputs) == 1 and key == "ours_numpy" else got
            for array, g, (value, magnitude) in zip(fn.outputs, got, expected, strict=True):
                g = (
                    np.moveaxis(g, 0, -1) if key == "casadi_batch" and g.ndim == 3 else g
                )  # N x R x C -> R x C x N
                try:
                    assert_close(g, value, magnitude, tol=1e-9, label=f"{key} {fn.name} {array}")
                except AssertionError as exc:
                    raise SystemExit(f"bench: {exc}; not timing it") from None
            cases[f"{key}/{fn.name}"] = (lambda call=call, inputs=inputs: call(*inputs), 1)
    result = pybench.interleaved(cases, args.batch_repeats, seed=2)
    print(f"bench: {name}: batches done", flush=True)
    return {"results": result, "n": BATCH}


def symforce_python(name: str, x: np.ndarray, u: np.ndarray, p: np.ndarray, args: argparse.Namespace) -> dict:
    """SymForce's Python backend beside ours, in .venv-bench (it checks SymForce against the reference)."""
    np.savez(Path(args.build) / name / "python_inputs.npz", x=x, u=u, p=p)
    result = _bench_python("symforce-python", args, [name])
    print(f"bench: {name}: SymForce Python done", flush=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


def trajectories(name: str, harness: cbench.Harness, args: argparse.Namespace) -> dict:
    """10 s at 1 kHz from one state: our C (one call), CasADi mapaccum (one call), generated Python."""
    model, frame = build_model(name), builtin_airframe(AIRFRAME)
    p, dt = np.array(frame.values), cbench.STEP
    t = np.arange(STEPS) * dt
    phase = np.arange(model.nu)[:, None] * np.pi / 2
    U = frame.hover_speed() * (1.0 + 0.02 * np.sin(2 * np.pi * 0.5 * t[None, :] + phase))  # (NU, STEPS)
    Ut = np.ascontiguousarray(U.T)
    x0 = np.zeros(model.nx)
    if model.unit_quaternion:
        x0[model.unit_quaternion[0]] = 1.0
    ours = pybench.load_module(ROOT / "generated" / "python" / f"{name}.py", f"ours_traj_{name}")
    mapped = cb.functions(model)["rk4"].mapaccum(f"{name}_trajectory", STEPS)
    u_rows, p_list = [list(map(float, r)) for r in Ut], list(map(float, p))

    def python_loop() -> list[list[float]]:
        x, out = list(map(float, x0)), []
        for k in range(STEPS):
            x = ours.rk4(x, u_rows[k], p_list, dt)
            out.append(x)
        return out

    c_traj = harness.trajectory(x0, Ut, p, dt)
    scale = float(np.max(np.abs(c_traj)))
    others = {
        "CasADi mapaccum": np.asarray(mapped(x0, U, p, dt).full()).T,
        "generated Python": np.array(python_loop()),
    }
    for label, other in others.items():
        try:
            assert_close(other, c_traj, tol=1e-9, floor=scale, label=f"{name} trajectory through {label}")
        except AssertionError as exc:
            raise SystemExit(f"bench: {exc} (against the C one)") from None
    cases = {
        "c": (lambda: harness.trajectory(x0, Ut, p, dt), 1),
        "casadi": (lambda: mapped(x0, U, p, dt).full(), 1),
        "python": (python_loop, 1),
    }
    result = pybench.interleaved(cases, args.traj_repeats, seed=4)
    print(f"bench: {name}: trajectories done", flush=True)
    return {
        "steps": STEPS,
        "dt": dt,
        "results": result,
        "final": [float(v) for v in c_traj[-1]],
        "max_abs_state": scale,
    }


def generation(repeats: int) -> dict:
    """Wall time of ``python -m derive generate --root <fresh tmpdir>`` in fresh processes."""
    python = ROOT / ".venv" / "bin" / "python"
    python = python if python.exists() else Path(sys.executable)
    times = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory(prefix="bench-derive-") as tmp:
            started = time.perf_counter()
            cmd = [str(python), "-m", "derive", "generate", "--root", tmp]
            result = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
            times.append(time.perf_counter() - started)
            if result.returncode != 0:
                raise SystemExit(f"bench: python -m derive generate failed:\n{result.stderr}")
            files = sum(1 for f in Path(tmp).rglob("*") if f.is_file())
    print("bench: generation timed", flush=True)
    return {"seconds": times, "median": statistics.median(times), "files": files}


def build_flags() -> dict:
    """How each side is compiled, for the page: the harness's units per language (:data:`bench.cbench.FLAGS`,
    after the level's flags), the Cortex-M4F builds (:mod:`bench.mcu`) and CasADi's compiled Functions
    in the Python section (``derive.casadi_backend.CFLAGS``)."""
    return {
        "units": {lang: {"compiler": f.compiler, "flags": list(f.flags), "includes": list(f.includes)}
                  for lang, f in cbench.FLAGS.items()},
        "levels": {level: list(flags) for level, flags in cbench.LEVELS.items()},
        "mcu": {"compiler": mcu.CC, "levels": list(mcu.LEVELS), "flags": mcu.MCU_FLAGS[1:] + mcu.SECTIONS},
        "casadi_python": list(cb.CFLAGS),
    }  # fmt: skip


def run_all(args: argparse.Namespace) -> dict:
    """Everything ``make bench`` measures, in one results dict."""
    build = Path(args.build)
    build.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    results = {
        "machine": machine(),
        "load_start": load(),
        "busy_start": busy(),
        "args": vars(args),
        "models": args.models,
    }
    _bench_python("symforce-gen", args, args.models)
    manifest = json.loads((build / "symforce" / "manifest.json").read_text(encoding="utf-8"))
    results["machine"]["symforce"] = manifest["symforce"]
    results["functions"] = {
        fn.name: {"targets": sorted(fn.targets), "inputs": list(fn.inputs), "outputs": list(fn.outputs)}
        for fn in BENCHED
    }
    results["flags"] = build_flags()
    results["c"], results["levels"], harnesses = {}, {}, {}
    for level in cbench.LEVELS:  # -O2 first: its harness is the one Python and trajectories reuse
        results["levels"][level] = {}
        for name in args.models:
            r = c_benchmarks(name, manifest, args, build, level)
            if level == "-O2":
                harnesses[name] = (r.pop("harness"), r.pop("inputs"))
                results["c"][name] = r
            else:
                r.pop("harness"), r.pop("inputs")
            results["levels"][level][name] = {k: r[k] for k in ("timings", "errors", "labels", "code")}
    results["step_levels"] = {
        level: {
            name: stepjac.benchmark(name, manifest, build, args.repeats, args.batch_ms, SEED, level)
            for name in args.models
        }
        for level in cbench.LEVELS
    }
    results["step"] = results["step_levels"]["-O2"]
    first = args.models[0]
    harness, (x, u, p) = harnesses[first]
    results["python"] = {
        first: {
            "per_call": python_per_call(first, x, u, p, args),
            "batch": python_batches(first, args),
            "symforce_process": symforce_python(first, x, u, p, args),
        }
    }
    results["trajectory"] = {first: trajectories(first, harness, args)}
    results["generation"] = generation(args.derive_repeats)
    results["mcu_levels"] = {
        level: {name: mcu.sizes(build_model(name), build / "mcu" / cbench.level_folder(level) / name, level) for name in args.models}
        for level in mcu.LEVELS
    }
    results["mcu"] = results["mcu_levels"][mcu.LEVELS[0]]
    results["mcu_target"] = list(mcu.TARGET)
    print("bench: Cortex-M4F sizes done", flush=True)
    _bench_python("ekf-gen", args, list(ekfbench.MODELS))
    results["ekf"] = ekfbench.benchmark(build / "ekf" / "symforce" / "manifest.json", build, args.real_repeats)
    print("bench: the EKF's covariance prediction timed", flush=True)
    if shutil.which(mcu.QEMU[0]):
        results["mcu_flight"] = {name: mcu.flight_instructions(name, build / "firmware" / "O2") for name in mcu.FLIGHT_MODELS}
        results["mcu_flight"] |= {f"{name} on its EKF": mcu.flight_instructions(name, build / "firmware" / "O2", estimator=True)
                                  for name in mcu.EKF_FLIGHT_MODELS}  # fmt: skip
        print("bench: Cortex-M4F firmware loop counted in QEMU", flush=True)
    section = time.perf_counter()
    results["real_world"] = {
        name: realworld.benchmark(name, build / "real", args.real_repeats, args.batch_ms, SEED)
        for name in args.real_models
    }
    results["real_world_seconds"] = time.perf_counter() - section
    results["simulation"] = simbench.benchmark(3 if args.quick else 5)
    results["sweep"] = sweepbench.benchmark(1000 if args.quick else sweepbench.RUNS)
    results["load_end"], results["busy_end"] = load(), busy()
    results["seconds"] = time.perf_counter() - started
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.run", description=__doc__.splitlines()[0])
    commands = ("all", "report", "symforce-gen", "symforce-python", "ekf-gen")
    parser.add_argument(
        "command", nargs="?", default="all", choices=commands, help="what to run (default: all)"
    )
    parser.add_argument(
        "--models",
        nargs="+",
        default=["table6_plus", "quat_x"],
        help="models to time in C and size (the first also gets Python and trajectories)",
    )
    parser.add_argument("--repeats", type=int, default=51, help="interleaved repeats of the C timings")
    parser.add_argument(
        "--real-models",
        nargs="*",
        default=list(realworld.MODELS),
        help="real-world models: our C only, every function they have (none: skip the section)",
    )
    parser.add_argument(
        "--real-repeats", type=int, default=21, help="interleaved repeats of the real-world C timings"
    )
    parser.add_argument("--batch-ms", type=float, default=3.0, help="length of one timed C batch (ms)")
    parser.add_argument("--py-repeats", type=int, default=21)
    parser.add_argument("--batch-repeats", type=int, default=15)
    parser.add_argument("--traj-repeats", type=int, default=7)
    parser.add_argument("--derive-repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="few repeats: checks that everything runs")
    parser.add_argument(
        "--diagnose",
        action="store_true",
        help="run nothing: print what bounds each missed target in the last run (BUILD/results.json): "
        "the floors, the compiled code's instruction counts; also written to BUILD/diagnosis.md",
    )
    parser.add_argument("--build", type=Path, default=ROOT / "build" / "bench")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks.md")
    args = parser.parse_args(argv)
    if args.quick:
        args.repeats, args.py_repeats, args.batch_repeats, args.traj_repeats, args.derive_repeats = (
            5,
            3,
            2,
            2,
            1,
        )
        args.real_repeats = 3
    if args.command == "symforce-gen":
        from bench import symforce_gen  # SymForce is importable in .venv-bench only

        symforce_gen.main(args.build / "symforce", args.models)
        return 0
    if args.command == "ekf-gen":
        from bench import symforce_gen  # SymForce, in .venv-bench only: imported first, it sets its epsilon

        ekfbench.generate(args.build / "ekf" / "symforce", tuple(args.models))
        return 0
    if args.command == "symforce-python":
        name = args.models[0]
        manifest, inputs = args.build / "symforce" / "manifest.json", args.build / name / "python_inputs.npz"
        print(json.dumps(pybench.symforce_python(manifest, name, inputs, args.py_repeats)))
        return 0
    if args.diagnose or args.command == "report":
        results = json.loads((args.build / "results.json").read_text(encoding="utf-8"))
        if args.diagnose:
            text = diagnose.text(results)
            (args.build / "diagnosis.md").write_text(text, encoding="utf-8")
            print(text, end="")
            return 0
    else:
        results = run_all(args)
        (args.build / "results.json").write_text(json.dumps(results, indent=1, default=str), encoding="utf-8")
    args.out.write_text(report.markdown(results), encoding="utf-8")
    (args.build / "diagnosis.md").write_text(diagnose.text(results), encoding="utf-8")
    print(f"bench: wrote {args.out} and {args.build / 'diagnosis.md'} from {args.build / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
