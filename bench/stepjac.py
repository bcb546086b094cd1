"""The RK4 step and its Jacobians (an EKF's prediction) beside SymForce and CasADi, each at its best.

* ours: the generated ``rk4``, ``rk4_jacobians`` and ``rk4_and_jacobians`` (derive/chain.py: the chain
  rule through the four stages on the structural non-zeros);
* SymForce: ``rk4`` written out symbolically, four stages of f at symbolic stage points, so that its
  CSE shares subexpressions across the stages, and ``rk4_and_jacobians`` from SymForce's symbolic
  Jacobian of that step (bench/symforce_gen.py, :func:`~bench.symforce_gen.generate_step`; the way
  PX4's EKF prediction is generated); its ``rk4_jacobians`` calls that with a local x_next, as ours;
* CasADi: ``rk4`` and ``rk4_jacobians`` (its algorithmic derivative) through its C code generation.

Every implementation is checked against the reference (derive/reference.py) before it is timed, in
one harness per model and optimization level (bench/cbench.py, :data:`bench.cbench.LEVELS`).
"""

from __future__ import annotations

import time
from pathlib import Path

from bench import cbench, sources
from bench.sources import CTYPE, Impl, c_signature, eigen_map, eigen_view
from derive.airframes import builtin_airframe
from derive.codegen import C_TARGETS
from derive.functions import Function, by_name
from derive.model import Model
from derive.physics import build_model

__all__ = ["FUNCTIONS", "benchmark"]

#: What this section times, from the declarations.
FUNCTIONS: tuple[Function, ...] = tuple(by_name(n) for n in ("rk4", "rk4_jacobians", "rk4_and_jacobians"))


def symforce_step_source(model: Model, precision: str, entry: dict, column_major: bool = False) -> Impl:
    """extern "C" wrappers around SymForce's symbolic step and step-with-Jacobians (``entry``: the
    model's manifest entry ``step``), inputs viewed in place, outputs as ``Eigen::Map``. With
    ``column_major``, the Jacobians only, as SymForce writes them (Eigen's own order)."""
    key = "symforce_cm" if column_major else "symforce"
    prefix, t = f"{key}step{'32' * (precision == 'float')}", CTYPE[precision]
    cpp = entry["cpp_column_major"] if column_major else entry["cpp"]
    fused = by_name("rk4_and_jacobians")
    functions = [fn for fn in FUNCTIONS if fn.name in cpp or (fn.name == "rk4_jacobians" and fused.name in cpp)]

    text = [f"// SymForce C++ ({precision}) of {model.name}'s step, behind the uniform wrappers.", "#include <Eigen/Core>"]
    text += [f'#include "{cpp[name]["header"]}"' for name in cpp]
    text += ['extern "C" {', ""]
    symbols = {}
    for fn in functions:
        symbol = f"{prefix}_{model.name}_{fn.name}"
        symbols[fn.name] = symbol
        target = fn if fn.name in cpp else fused  # rk4_jacobians: the fused one with a local x_next
        ins = ", ".join([eigen_view(model, t, a) if a.shape else a.name for a in fn.input_arrays()])
        body = [] if fn.name in cpp else [f"    {t} x_next[{model.nx}];"]
        outs = ", ".join(eigen_map(model, t, a, column_major) for a in target.output_arrays())
        body.append(f"    {cpp[target.name]['function']}<{t}>({ins}, {outs});")
        text += [c_signature(fn, symbol, precision), "{", *body, "}", ""]
    text += ['}  // extern "C"', ""]
    label = "SymForce C++, symbolic step" + ", column-major" * column_major + (" <float>" if precision == "float" else "")
    files = [(f"{prefix}_{model.name}.cpp", "\n".join(text), "c++")]
    ops = entry["ops_column_major"] if column_major else entry["ops"]
    return Impl(key, label, precision, symbols, files, dict(ops), column_major)


def benchmark(
    name: str, manifest: dict, build: Path, repeats: int, batch_ms: float, seed: int, level: str = "-O2"
) -> dict:
    """Check, then time every implementation of :data:`FUNCTIONS` for one model (ns per call), built
    at the optimization ``level`` (:data:`bench.cbench.LEVELS`)."""
    model, frame = build_model(name), builtin_airframe("os4")
    impls = []
    for target in C_TARGETS:
        ours = {fn.name: f"{name}{target.suffix}_{fn.name}" for fn in FUNCTIONS}
        label = "ours (generated C)" + (", float" * (target.precision == "float"))
        step = manifest["models"][name]["step"]
        impls.append(Impl("ours", label, target.precision, ours))
        impls += [symforce_step_source(model, target.precision, step, cm) for cm in (False, True)]
        impls += [sources.casadi_source(model, target.precision, FUNCTIONS, key) for key in sources.CASADI_OPTIONS]
    started = time.perf_counter()
    library = cbench.build(model, impls, build / name / f"step_{cbench.level_folder(level)}", FUNCTIONS, level)
    x, u, p = cbench.sample(model, frame, cbench.TABLE_ROWS, seed)
    harness = cbench.Harness(library, model, x, u, p, FUNCTIONS)
    errors, cases = {}, []
    for impl in impls:
        for fn in FUNCTIONS:
            if fn.name in impl.symbols:
                errors[f"{impl.key}/{impl.precision}/{fn.name}"] = harness.check(impl, fn, cbench.CHECK_ROWS)
                cases.append(cbench.Case(impl, fn.name))
    timings = harness.time(cases, repeats, batch_ms, seed)
    print(f"bench: {name} {level}: the step and its Jacobians in {time.perf_counter() - started:.1f} s", flush=True)
    return {
        "timings": {"/".join(k): v for k, v in timings.items()},
        "errors": errors,
        "ops": {"symforce": step["ops"], "symforce_cm": step["ops_column_major"]},
    }
