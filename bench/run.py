"""`make bench`: our generated code side by side with SymForce, CasADi, SymPy's printer and a floor.

Run from the repository root (``make bench`` does, after setting up .venv and .venv-bench)::

    .venv/bin/python -m bench.run [--models table6_plus quat_x] [--repeats 31] [--quick]

Steps: SymForce's code is generated in .venv-bench (bench/symforce_gen.py); for every model one C
harness is built under build/bench/ and every implementation is checked against SymPy before
anything is timed (a disagreement aborts with a message naming it); C timings, Python timings,
whole trajectories, the wall time of ``python -m derive generate``, op counts and Cortex-M4F sizes
are measured; the raw numbers go to build/bench/results.json and the tables to docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np
import sympy as sp

from bench import cbench, mcu, pybench, report, sources
from derive import casadi_backend as cb
from derive.airframes import builtin_airframe
from derive.physics import build_model

ROOT = Path(__file__).resolve().parent.parent
BENCH_PYTHON = ROOT / ".venv-bench" / "bin" / "python"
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
    eigen = Path("/usr/include/eigen3/Eigen/src/Core/util/Macros.h")
    eigen_version = (
        ".".join(
            re.search(rf"#define EIGEN_{w}_VERSION (\d+)", eigen.read_text()).group(1)
            for w in ("WORLD", "MAJOR", "MINOR")
        )
        if eigen.exists()
        else "not found"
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
        "eigen": eigen_version,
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


# -- SymForce ------------------------------------------------------------------------------------------


def symforce_manifest(models: list[str], out: Path) -> dict:
    if not BENCH_PYTHON.exists():
        raise SystemExit(f"bench: {BENCH_PYTHON} is missing; `make bench` creates it (SymForce lives there)")
    cmd = [str(BENCH_PYTHON), "-m", "bench.symforce_gen", str(out), *models]
    result = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise SystemExit(f"bench: SymForce code generation failed:\n{result.stdout}\n{result.stderr}")
    return json.loads((out / "manifest.json").read_text(encoding="utf-8"))


# -- C ---------------------------------------------------------------------------------------------------


def our_ops(model_name: str) -> dict[str, str]:
    """Our op counts, from the "Operations after CSE" comment above each generated function."""
    text = (ROOT / "generated" / "c" / f"{model_name}.c").read_text(encoding="utf-8")
    ops = {}
    for kind in sources.KINDS:
        match = re.search(rf"Operations after CSE: ([^\n]*?)\.?\n \*/\nvoid {model_name}_{kind}\(", text)
        ops[kind] = match.group(1) if match else "?"
    return ops


def c_benchmarks(name: str, manifest: dict, args, build: Path) -> dict:
    model = build_model(name)
    frame = builtin_airframe("os4")
    entry = manifest["models"][name]
    impls = []
    for precision in ("double", "float"):
        suffix = "" if precision == "double" else "_f32"
        impls.append(
            sources.Impl(
                "ours",
                "ours (generated C)" + (", float" if suffix else ""),
                precision,
                {k: f"{name}{suffix}_{k}" for k in sources.KINDS},
            )
        )
        impls += [
            sources.sympy_source(model, precision),
            sources.casadi_source(model, precision),
            sources.symforce_source(model, precision, entry),
        ]
        floor = sources.floor_source(model, precision)
        impls += [floor] if floor else []
        impls.append(sources.empty_source(precision))
    started = time.perf_counter()
    library = cbench.build(model, impls, build / name)
    print(f"bench: {name}: harness built in {time.perf_counter() - started:.1f} s", flush=True)
    x, u, p = cbench.sample_inputs(
        model, np.array(frame.values), frame.hover_speed(), cbench.TABLE_ROWS, SEED
    )
    harness = cbench.Harness(library, model, x, u, p)
    ref = cbench.reference(model)
    errors, cases = {}, []
    for impl in impls:
        for kind in impl.symbols:
            if impl.key not in ("floor", "empty"):
                errors[f"{impl.key}/{impl.precision}/{kind}"] = harness.check(
                    impl, kind, ref, range(0, 1024, 64)
                )
            cases.append(cbench.Case(impl, kind))
    print(f"bench: {name}: {len(errors)} implementation/function pairs agree with SymPy", flush=True)
    started = time.perf_counter()
    timings = harness.time(cases, args.repeats, args.batch_ms, SEED)
    print(f"bench: {name}: C timings in {time.perf_counter() - started:.1f} s", flush=True)
    labels = {f"{i.key}/{i.precision}": i.label for i in impls}
    ops = {
        "ours": our_ops(name),
        "sympy": next(i.ops for i in impls if i.key == "sympy"),
        "symforce": entry["ops"],
    }
    return {
        "timings": {"/".join(k): v for k, v in timings.items()},
        "labels": labels,
        "errors": errors,
        "ops": ops,
        "floor_calls": len(sources.trig_calls(model, model.rhs)),
        "harness": harness,
        "inputs": (x, u, p),
    }


# -- Python ----------------------------------------------------------------------------------------------


def _close(label: str, got, expect, rtol: float = 1e-9) -> None:
    got, expect = np.asarray(got, dtype=float), np.asarray(expect, dtype=float)
    scale = np.abs(expect) + np.max(np.abs(expect))
    if got.shape != expect.shape or not np.all(
        np.abs(got - expect) <= rtol * np.where(scale > 0, scale, 1.0)
    ):
        raise SystemExit(
            f"bench: {label} disagrees with SymPy (shape {got.shape} vs {expect.shape}); not timing it"
        )


def python_benchmarks(name: str, x: np.ndarray, u: np.ndarray, p: np.ndarray, args, build: Path) -> dict:
    model = build_model(name)
    ref = cbench.reference(model)
    ours = pybench.load_module(ROOT / "generated" / "python" / f"{name}.py", f"ours_{name}")
    ours_np = pybench.load_module(ROOT / "generated" / "python" / f"{name}_numpy.py", f"ours_{name}_numpy")
    fns = cb.functions(name)
    if not fns.compiled:
        raise SystemExit("bench: the CasADi backend found no C compiler")
    lists, arrays = pybench.as_lists(x, u, p), pybench.as_arrays(x, u, p)
    xs, us, ps = list(model.x), list(model.u), list(model.p)
    lam_f = sp.lambdify([xs, us, ps], list(model.rhs), "math")
    jac = [model.rhs.jacobian(model.x).tolist(), model.rhs.jacobian(model.u).tolist()]
    lam_jac = sp.lambdify([xs, us, ps], jac, "math")
    dt = cbench.DT
    # Same numbers first.
    for (xl, ul, pl), (xa, ua, pa) in zip(lists, arrays):
        A_ref, B_ref = (m.reshape(model.nx, -1) for m in ref.jacobians(xa, ua, pa))
        f_ref = ref.f(xa, ua, pa)
        _close("generated Python f", ours.f(xl, ul, pl), f_ref)
        _close("generated Python jacobians", np.hstack(ours.jacobians(xl, ul, pl)), np.hstack([A_ref, B_ref]))
        _close("generated Python rk4", ours.rk4(xl, ul, pl, dt), ref.rk4(xa, ua, pa, dt))
        _close("lambdify f", lam_f(xl, ul, pl), f_ref)
        _close("lambdify jacobians", np.hstack(lam_jac(xl, ul, pl)), np.hstack([A_ref, B_ref]))
        _close("CasADi f", fns.f(xa, ua, pa).full().ravel(), f_ref)
        A_ca, B_ca = fns.jacobians(xa, ua, pa)
        _close("CasADi jacobians", np.hstack([A_ca.full(), B_ca.full()]), np.hstack([A_ref, B_ref]))
        _close("CasADi rk4", fns.rk4(xa, ua, pa, dt).full().ravel(), ref.rk4(xa, ua, pa, dt))
    calls = 1000
    cases = pybench.per_call_cases(ours, x, u, p, calls)
    cases[("lambdify", "f")] = (pybench.cycling(lam_f, lists, calls), calls)
    cases[("lambdify", "jacobians")] = (pybench.cycling(lam_jac, lists, calls), calls)
    cases[("casadi", "f")] = (pybench.cycling(fns.f, arrays, calls), calls)
    cases[("casadi", "jacobians")] = (pybench.cycling(fns.jacobians, arrays, calls), calls)
    cases[("casadi", "rk4")] = (pybench.cycling(lambda a, b, c: fns.rk4(a, b, c, dt), arrays, calls), calls)
    per_call = pybench.interleaved({"/".join(k): v for k, v in cases.items()}, args.py_repeats, seed=1)
    print(f"bench: {name}: Python per call done", flush=True)

    # Batches: state-major (NX, N) arrays, p one column for all.
    frame = builtin_airframe("os4")
    bx, bu, _ = cbench.sample_inputs(model, np.array(frame.values), frame.hover_speed(), BATCH, SEED + 1)
    X, U, P = np.ascontiguousarray(bx.T), np.ascontiguousarray(bu.T), np.array(frame.values)
    lam_np = cbench.Reference(model)
    cols = [0, 1, BATCH // 2, BATCH - 1]
    f_ours, f_ca = ours_np.f(X, U, P), cb.evaluate_batch(name, "f", X, U, P)[0]
    A_ours, B_ours = ours_np.jacobians(X, U, P)
    A_ca, B_ca = cb.evaluate_batch(name, "jacobians", X, U, P)
    for c in cols:
        f_ref = ref.f(X[:, c], U[:, c], P)
        A_ref, B_ref = (m.reshape(model.nx, -1) for m in ref.jacobians(X[:, c], U[:, c], P))
        _close("numpy batch f", f_ours[:, c], f_ref)
        _close("CasADi batch f", f_ca[:, c], f_ref)
        _close(
            "numpy batch jacobians", np.hstack([A_ours[..., c], B_ours[..., c]]), np.hstack([A_ref, B_ref])
        )
        _close("CasADi batch jacobians", np.hstack([A_ca[c], B_ca[c]]), np.hstack([A_ref, B_ref]))
        _close("lambdify numpy batch f", lam_np.f(X, U, P)[:, c], f_ref)
    batch_cases = {
        "ours_numpy/f": (lambda: ours_np.f(X, U, P), 1),
        "ours_numpy/jacobians": (lambda: ours_np.jacobians(X, U, P), 1),
        "casadi_batch/f": (lambda: cb.evaluate_batch(name, "f", X, U, P), 1),
        "casadi_batch/jacobians": (lambda: cb.evaluate_batch(name, "jacobians", X, U, P), 1),
        "lambdify_numpy/f": (lambda: lam_np.f(X, U, P), 1),
    }
    batch = pybench.interleaved(batch_cases, args.batch_repeats, seed=2)
    print(f"bench: {name}: batches done", flush=True)

    # SymForce's Python backend beside ours, in .venv-bench.
    inputs = build / name / "python_inputs.npz"
    np.savez(inputs, x=x, u=u, p=p)
    cmd = [
        str(BENCH_PYTHON),
        "-m",
        "bench.pybench",
        str(build / "symforce" / "manifest.json"),
        name,
        str(inputs),
        str(args.py_repeats),
    ]
    result = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    try:
        sf = json.loads(result.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        raise SystemExit(f"bench: SymForce Python timing failed:\n{result.stdout}\n{result.stderr}") from None
    if "error" in sf or result.returncode != 0:
        raise SystemExit(f"bench: {sf.get('error', result.stderr)}; not timing it")
    print(f"bench: {name}: SymForce Python done", flush=True)
    return {"per_call": per_call, "batch": batch, "batch_n": BATCH, "symforce_process": sf}


def trajectories(name: str, harness: cbench.Harness, args) -> dict:
    """10 s at 1 kHz from one state: our C (one call), CasADi mapaccum (one call), generated Python."""
    model = build_model(name)
    frame = builtin_airframe("os4")
    p = np.array(frame.values)
    t = np.arange(STEPS) * cbench.DT
    phase = np.arange(model.nu)[:, None] * np.pi / 2
    U = frame.hover_speed() * (1.0 + 0.02 * np.sin(2 * np.pi * 0.5 * t[None, :] + phase))  # (NU, STEPS)
    Ut = np.ascontiguousarray(U.T)
    x0 = np.zeros(model.nx)
    if model.unit_quaternion:
        x0[model.unit_quaternion[0]] = 1.0
    ours = pybench.load_module(ROOT / "generated" / "python" / f"{name}.py", f"ours_traj_{name}")
    mapped = cb.functions(name).rk4.mapaccum(f"{name}_trajectory", STEPS)
    u_rows, p_list = [list(map(float, r)) for r in Ut], list(map(float, p))

    def python_loop() -> list[list[float]]:
        x, out = list(map(float, x0)), []
        for k in range(STEPS):
            x = ours.rk4(x, u_rows[k], p_list, cbench.DT)
            out.append(x)
        return out

    c_traj = harness.trajectory(x0, Ut, p, cbench.DT)
    ca_traj = np.asarray(mapped(x0, U, p, cbench.DT).full()).T
    py_traj = np.array(python_loop())
    scale = np.max(np.abs(c_traj))
    for label, other in (("CasADi mapaccum", ca_traj), ("generated Python", py_traj)):
        err = np.max(np.abs(other - c_traj)) / scale
        if not err <= 1e-9:
            raise SystemExit(f"bench: {name} trajectory through {label} differs from the C one by {err:.3g}")
    cases = {
        "c": (lambda: harness.trajectory(x0, Ut, p, cbench.DT), 1),
        "casadi": (lambda: mapped(x0, U, p, cbench.DT).full(), 1),
        "python": (python_loop, 1),
    }
    result = pybench.interleaved(cases, args.traj_repeats, seed=4)
    print(f"bench: {name}: trajectories done", flush=True)
    return {
        "steps": STEPS,
        "dt": cbench.DT,
        "results": result,
        "final": [float(v) for v in c_traj[-1]],
        "max_abs_state": float(scale),
    }


def generation(repeats: int) -> dict:
    """Wall time of ``python -m derive generate --root <fresh tmpdir>`` in fresh processes."""
    python = ROOT / ".venv" / "bin" / "python"
    python = python if python.exists() else Path(sys.executable)
    times = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory(prefix="bench-derive-") as tmp:
            started = time.perf_counter()
            result = subprocess.run(
                [str(python), "-m", "derive", "generate", "--root", tmp],
                cwd=ROOT,
                capture_output=True,
                text=True,
                check=False,
            )
            times.append(time.perf_counter() - started)
            if result.returncode != 0:
                raise SystemExit(f"bench: python -m derive generate failed:\n{result.stderr}")
            files = sum(1 for _ in Path(tmp).rglob("*") if _.is_file())
    print("bench: generation timed", flush=True)
    return {"seconds": times, "median": statistics.median(times), "files": files}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.run", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--models",
        nargs="+",
        default=["table6_plus", "quat_x"],
        help="models to time in C and size (the first also gets Python and trajectories)",
    )
    parser.add_argument("--repeats", type=int, default=51, help="interleaved repeats of the C timings")
    parser.add_argument("--batch-ms", type=float, default=3.0, help="length of one timed C batch (ms)")
    parser.add_argument("--py-repeats", type=int, default=21)
    parser.add_argument("--batch-repeats", type=int, default=15)
    parser.add_argument("--traj-repeats", type=int, default=7)
    parser.add_argument("--derive-repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="few repeats: checks that everything runs")
    parser.add_argument("--build", default=str(ROOT / "build" / "bench"))
    parser.add_argument("--out", default=str(ROOT / "docs" / "benchmarks.md"))
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="rewrite --out from the results.json of the last run in --build, measuring nothing",
    )
    args = parser.parse_args(argv)
    if args.report_only:
        saved = json.loads((Path(args.build) / "results.json").read_text(encoding="utf-8"))
        Path(args.out).write_text(report.markdown(saved), encoding="utf-8")
        return 0
    if args.quick:
        args.repeats, args.py_repeats, args.batch_repeats, args.traj_repeats, args.derive_repeats = (
            5,
            3,
            2,
            2,
            1,
        )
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
    manifest = symforce_manifest(args.models, build / "symforce")
    results["machine"]["symforce"] = manifest["symforce"]
    results["c"], harnesses = {}, {}
    for name in args.models:
        r = c_benchmarks(name, manifest, args, build)
        harnesses[name] = (r.pop("harness"), r.pop("inputs"))
        results["c"][name] = r
    first = args.models[0]
    harness, (x, u, p) = harnesses[first]
    results["python"] = {first: python_benchmarks(first, x, u, p, args, build)}
    results["trajectory"] = {first: trajectories(first, harness, args)}
    results["generation"] = generation(args.derive_repeats)
    results["mcu"] = {name: mcu.sizes(build_model(name), build / "mcu" / name) for name in args.models}
    print("bench: Cortex-M4F sizes done", flush=True)
    results["load_end"], results["busy_end"] = load(), busy()
    results["seconds"] = time.perf_counter() - started
    (build / "results.json").write_text(json.dumps(results, indent=1, default=str), encoding="utf-8")
    Path(args.out).write_text(report.markdown(results), encoding="utf-8")
    print(f"bench: wrote {args.out} and {build / 'results.json'} in {results['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
