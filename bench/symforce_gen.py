"""SymForce's C++ and Python code for the same equations as ours (run in .venv-bench by ``make bench``).

``bench/run.py`` runs it there as ``.venv-bench/bin/python -m bench.run symforce-gen --build DIR
--models MODEL ...``. For each model and each benchmarked function with expressions
(:data:`bench.sources.BENCHED`), the declared SymPy matrices (``Function.matrices``, exactly what
our printer is given) are walked node by node into SymForce's symbolic API (``sf.Symbol`` inputs
named like our states, inputs and parameters), and ``symforce.codegen.Codegen`` generates, with its
default settings and its own CSE:

* C++ (``CppConfig(use_maps_for_outputs=True)``): ``<model>_<function>``, templated on Scalar and
  instantiated for double and float by the harness; a matrix output is its transpose (Eigen is
  column-major, so A^T's storage is A row-major, the layout of ours);
* Python (``PythonConfig()``): the same functions, numpy arrays out.

SymForce has no RK4 of its own: :func:`generate_step` writes the step symbolically, four stages of
``f`` at symbolic stage points, so that SymForce's CSE spans them (the ``rk4`` of every table), and
differentiates it for the step's Jacobians (bench/stepjac.py times those).
``DIR/symforce/manifest.json`` lists the files, function names and SymForce's "Total ops" per function.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import symforce

symforce.set_epsilon_to_symbol()  # our expressions use no epsilon; this only silences the warning

import symforce.symbolic as sf
import sympy as sp
from symforce import codegen
from symforce.values import Values

from bench.sources import BENCHED
from derive.physics import build_model

_FUNCTIONS = {sp.sin: sf.sin, sp.cos: sf.cos, sp.Abs: sf.Abs}


def to_symforce(expr: sp.Expr, table: dict[sp.Symbol, object]) -> object:
    """The SymPy expression ``expr`` rebuilt in SymForce's symbolic API; ``table`` maps our symbols."""
    memo: dict[sp.Basic, object] = dict(table)

    def walk(node: sp.Basic) -> object:
        if node in memo:
            return memo[node]
        if node.is_Integer:
            out = sf.Integer(int(node))
        elif node.is_Rational:
            out = sf.Rational(int(node.p), int(node.q))
        elif node.is_Float:
            out = sf.Float(float(node))
        elif isinstance(node, sp.Add):
            out = sf.Add(*[walk(a) for a in node.args])
        elif isinstance(node, sp.Mul):
            out = sf.Mul(*[walk(a) for a in node.args])
        elif isinstance(node, sp.Pow):
            out = sf.Pow(walk(node.base), walk(node.exp))
        elif type(node) in _FUNCTIONS:
            out = _FUNCTIONS[type(node)](*[walk(a) for a in node.args])
        else:
            raise TypeError(f"symforce_gen: no SymForce translation for {type(node).__name__} ({node})")
        memo[node] = out
        return out

    return walk(expr)


def _total_ops(path: Path) -> int:
    match = re.search(r"Total ops: (\d+)", path.read_text(encoding="utf-8"))
    if match is None:
        raise RuntimeError(f"symforce_gen: no 'Total ops' comment in {path}")
    return int(match.group(1))


def _cpp(inputs: Values, outputs: Values, name: str, out: Path) -> tuple[dict, int]:
    """SymForce's C++ of one function (``CppConfig(use_maps_for_outputs=True)``): its header and
    function name, and its "Total ops"."""
    cg = codegen.Codegen(inputs, outputs, codegen.CppConfig(use_maps_for_outputs=True), name=name)
    paths = cg.generate_function(output_dir=out / "cpp", skip_directory_nesting=True, namespace="sfbench")
    header = next(p for p in paths.generated_files if p.suffix == ".h")
    function = "".join(w.capitalize() for w in name.split("_"))
    if not re.search(rf"\b{function}\(", header.read_text(encoding="utf-8")):
        raise RuntimeError(f"symforce_gen: {header} does not define {function}")
    return {"header": str(header), "function": f"sfbench::{function}"}, _total_ops(header)


def generate(name: str, out: Path) -> dict:
    """Generate the C++ and Python functions of one model into ``out``; returns its manifest entry."""
    model = build_model(name)
    x = sf.Matrix(model.nx, 1, [sf.Symbol(q.name) for q in model.states])
    u = sf.Matrix(model.nu, 1, [sf.Symbol(q.name) for q in model.inputs])
    p = sf.Matrix(model.npar, 1, [sf.Symbol(q.name) for q in model.params])
    table = {s: x[i] for i, s in enumerate(model.x)}
    table.update({s: u[i] for i, s in enumerate(model.u)})
    table.update({s: p[i] for i, s in enumerate(model.p)})

    def matrix(m: sp.MatrixBase) -> sf.Matrix:
        return sf.Matrix(m.shape[0], m.shape[1], [to_symforce(e, table) for e in m])

    inputs = Values(x=x, u=u, p=p)
    entry: dict = {"cpp": {}, "python": {}, "ops": {}, "cpp_column_major": {}, "ops_column_major": {}}
    for fn in BENCHED:
        if fn.expressions is None:
            continue
        mats = dict(zip(fn.outputs, map(matrix, fn.matrices(model))))
        cpp = Values(**{a: m.T if m.shape[1] > 1 else m for a, m in mats.items()})
        entry["cpp"][fn.name], entry["ops"][fn.name] = _cpp(inputs, cpp, f"{name}_{fn.name}", out)
        if any(m.shape[1] > 1 for m in mats.values()):  # Eigen's own layout: the matrices as they are
            cm = _cpp(inputs, Values(**mats), f"{name}_{fn.name}_cm", out)
            entry["cpp_column_major"][fn.name], entry["ops_column_major"][fn.name] = cm
        cg = codegen.Codegen(inputs, Values(**mats), codegen.PythonConfig(), name=f"{name}_{fn.name}")
        paths = cg.generate_function(
            output_dir=out / "python", skip_directory_nesting=True, namespace="sfbench"
        )
        module = next(p for p in paths.generated_files if p.name == f"{name}_{fn.name}.py")
        entry["python"][fn.name] = {"file": str(module), "function": f"{name}_{fn.name}"}
    return entry


def main(out: Path, models: list[str]) -> Path:
    """Generate every model's code into ``out``; returns the manifest's path."""
    out = out.resolve()
    manifest = {"symforce": symforce.__version__, "sympy": sp.__version__, "models": {}}
    for name in models:
        manifest["models"][name] = generate(name, out / name)
        manifest["models"][name]["step"] = generate_step(name, out / name)
    path = out / "manifest.json"
    path.write_text(json.dumps(manifest, indent=1), encoding="utf-8")
    return path


# -- the RK4 step and its Jacobians, SymForce at its best ----------------------------------------------

#: The step functions SymForce generates from symbolic stages (bench/stepjac.py times them).
STEP_FUNCTIONS = ("rk4", "rk4_and_jacobians")


def symbolic_rk4(model, x: sf.Matrix, u: sf.Matrix, p: sf.Matrix, dt: object) -> sf.Matrix:
    """One RK4 step written out symbolically: the four stages are f at symbolic stage points, so
    SymForce's CSE shares every subexpression across them (the terms of u and p once, as ours hoists).
    The quaternion is renormalized without the generated code's guard (|q|^2 > 1e-12), which the
    benchmark's states near hover never reach."""
    fixed = {s: u[i] for i, s in enumerate(model.u)}
    fixed.update({s: p[i] for i, s in enumerate(model.p)})

    def f(state: sf.Matrix) -> sf.Matrix:
        table = {**fixed, **{s: state[i] for i, s in enumerate(model.x)}}
        return sf.Matrix(model.nx, 1, [to_symforce(e, table) for e in model.rhs])

    k1 = f(x)
    k2 = f(x + dt / 2 * k1)
    k3 = f(x + dt / 2 * k2)
    k4 = f(x + dt * k3)
    x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    rows = list(model.unit_quaternion)
    if rows:
        norm = sf.sqrt(sum(x_next[i] ** 2 for i in rows))
        x_next = sf.Matrix(model.nx, 1, [x_next[i] / norm if i in rows else x_next[i] for i in range(model.nx)])
    return x_next


def generate_step(name: str, out: Path) -> dict:
    """SymForce's C++ ``rk4`` and ``rk4_and_jacobians`` (A_d, B_d by SymForce's own symbolic Jacobian
    of the symbolic step, as PX4's EKF is generated) of one model; returns the manifest entry."""
    model = build_model(name)
    x = sf.Matrix(model.nx, 1, [sf.Symbol(q.name) for q in model.states])
    u = sf.Matrix(model.nu, 1, [sf.Symbol(q.name) for q in model.inputs])
    p = sf.Matrix(model.npar, 1, [sf.Symbol(q.name) for q in model.params])
    dt = sf.Symbol("dt")
    x_next = symbolic_rk4(model, x, u, p, dt)
    A_d, B_d = x_next.jacobian(x), x_next.jacobian(u)
    inputs = Values(x=x, u=u, p=p, dt=dt)
    outputs = {
        "rk4": Values(x_next=x_next),
        # transposed: Eigen is column-major, so A_d^T's storage is A_d row-major, the layout of ours
        "rk4_and_jacobians": Values(x_next=x_next, A_d=A_d.T, B_d=B_d.T),
    }
    entry: dict = {"cpp": {}, "ops": {}}
    for fn_name in STEP_FUNCTIONS:
        entry["cpp"][fn_name], entry["ops"][fn_name] = _cpp(inputs, outputs[fn_name], f"{name}_step_{fn_name}", out)
    cm = _cpp(inputs, Values(x_next=x_next, A_d=A_d, B_d=B_d), f"{name}_step_rk4_and_jacobians_cm", out)
    entry["cpp_column_major"], entry["ops_column_major"] = {"rk4_and_jacobians": cm[0]}, {"rk4_and_jacobians": cm[1]}
    return entry
