"""C / C++ sources of the implementations the benchmark compares with ours, one translation unit each.

Which functions are compared, and their signatures, come from the declarations
(:mod:`derive.functions`): :data:`BENCHED` is every declared C function of the state that the
reference (:mod:`derive.reference`) evaluates, and every implementation exposes each of them as
``<prefix>_<model>_<name>`` with the signature of our generated C (:func:`c_signature`), so the
harness calls them all through the same pointer types. Outputs are dense and row-major everywhere
(every entry written), as in our generated C; ``jacobians_sparse``'s are the vectors of A's and B's
structural non-zeros in the order of ``derive.functions.jacobian_pattern``.

SymPy has no RK4: its ``rk4`` is the classical step around its ``f`` (:func:`rk4_statements`: four
calls, the stage updates in loops, the structure of our float ``rk4`` at -Os). SymForce's is its
symbolic step (bench/symforce_gen.py).

Our own operation counts (:func:`ours_ops`) are read from the comments of the committed generated C,
the very files the harness compiles.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import sympy as sp
from sympy.codegen.ast import float32, real
from sympy.printing.c import C99CodePrinter

from derive.casadi_backend import build_functions
from derive.codegen import C_TARGETS
from derive.functions import Array, Function, by_name, for_target
from derive.model import QUATERNION_MIN_NORM2, Model

__all__ = [
    "BENCHED",
    "CASADI_OPTIONS",
    "CTYPE",
    "Impl",
    "benched",
    "c_signature",
    "casadi_code",
    "casadi_functions",
    "casadi_source",
    "eigen_map",
    "eigen_view",
    "empty_source",
    "floor_source",
    "ours_ops",
    "rk4_statements",
    "stores_source",
    "symforce_source",
    "sympy_source",
    "trig_calls",
]


def benched(model: Model | None = None) -> tuple[Function, ...]:
    """Every C function of the state in both precisions with a reference to check it against, of
    ``model`` if given (the mixer and the allocation do not depend on the state; ``rk4_jacobians`` is
    CasADi's only; the parameter Jacobians are double only, for the FMU, and not timed)."""
    return tuple(
        fn
        for fn in for_target("c_double", model=model)
        if "x" in fn.inputs and "c_float" in fn.targets and (fn.expressions is not None or fn.step)
    )


#: The functions compared with the other tools on the base models: those of :func:`benched` every
#: model has (named here rather than found by building a model at import time: h and
#: output_jacobians exist only in models with outputs, the real-world ones, see bench/realworld.py).
BENCHED: tuple[Function, ...] = tuple(fn for fn in benched() if fn.name not in ("h", "output_jacobians"))
CTYPE = {"double": "double", "float": "float"}
GENERATED_C = Path(__file__).resolve().parent.parent / "generated" / "c"


def ours_ops(model: Model, folder: Path = GENERATED_C) -> dict[str, dict[str, str]]:
    """Our operation counts per precision and public function: the text of the "Operations after
    CSE" comment of each function of ``generated/c/<model>.c`` and ``<model>_f32.c``."""
    out = {}
    for target in C_TARGETS:
        prefix = f"{model.name}{target.suffix}_"
        text = (folder / f"{prefix[:-1]}.c").read_text(encoding="utf-8")
        comment = rf"^ \* Operations after CSE: (.+)\.\n \*/\n(static )?void {prefix}(\w+)\("
        found = re.finditer(comment, text, re.MULTILINE)
        out[target.precision] = {m[3]: m[1] for m in found if not m[2]}
        if not out[target.precision]:
            raise RuntimeError(f"bench: no operation counts in {folder / (prefix[:-1] + '.c')}")
    return out


@dataclass
class Impl:
    """One implementation of one model in one precision, as the harness sees it.

    ``symbols`` maps a function name to the exported symbol; ``sources`` are (file name, text,
    language) to write and compile, empty for ours (the committed generated C is compiled as it is).
    ``column_major``: matrices are written column by column (Eigen's own order) instead of row by row.
    """

    key: str
    label: str
    precision: str
    symbols: dict[str, str]
    sources: list[tuple[str, str, str]] = field(default_factory=list)
    ops: dict[str, int] = field(default_factory=dict)
    column_major: bool = False


def c_signature(fn: Function, name: str, precision: str) -> str:
    """``void name(const real *x, ..., real dt, real *out, ...)``: our generated C's argument order."""
    t = CTYPE[precision]
    ins = [f"{t} {a.name}" if a.shape == () else f"const {t} *{a.name}" for a in fn.input_arrays()]
    return f"void {name}({', '.join(ins + [f'{t} *{a.name}' for a in fn.output_arrays()])})"


def _symbol(prefix: str, model: Model, fn: Function) -> str:
    return f"{prefix}_{model.name}_{fn.name}"


def _prefix(key: str, precision: str) -> str:
    return key if precision == "double" else f"{key}32"


def rk4_statements(model: Model, precision: str, stage: str) -> str:
    """The statements of one classical RK4 step around the C function ``stage(state, u, p, out)``:
    four calls, the stage updates in loops, the quaternion (if any) renormalized as our step does
    (left unchanged at a squared norm of at most ``QUATERNION_MIN_NORM2`` or NaN)."""
    t, n = CTYPE[precision], model.nx
    num = lambda v: _printer(precision).doprint(sp.Float(v))
    lines = [f"{t} {k}[{n}];" for k in ("k1", "k2", "k3", "k4", "xt")]
    lines += [f"const {t} half_dt = {num(0.5)}*dt;", f"const {t} sixth_dt = dt/{num(6)};", f"{stage}(x, u, p, k1);"]
    for k, previous, h in (("k2", "k1", "half_dt"), ("k3", "k2", "half_dt"), ("k4", "k3", "dt")):
        lines += [f"for (int i = 0; i < {n}; ++i) {{ xt[i] = x[i] + {h}*{previous}[i]; }}", f"{stage}(xt, u, p, {k});"]
    lines.append(
        f"for (int i = 0; i < {n}; ++i) {{ x_next[i] = x[i] + sixth_dt*(k1[i] + {num(2)}*(k2[i] + k3[i]) + k4[i]); }}"
    )
    if model.unit_quaternion:
        sqrt = "sqrt" if precision == "double" else "sqrtf"
        lines += [
            f"const {t} qn2 = " + " + ".join(f"x_next[{i}]*x_next[{i}]" for i in model.unit_quaternion) + ";",
            f"if (qn2 > {num(QUATERNION_MIN_NORM2)}) {{",
            f"    const {t} qs = {num(1)}/{sqrt}(qn2);",
            *[f"    x_next[{i}] *= qs;" for i in model.unit_quaternion],
            "}",
        ]
    return "\n".join(lines)


def _rk4(model: Model, prefix: str, precision: str, fn: Function) -> str:
    """An RK4 step around ``<prefix>_<model>_f`` (:func:`rk4_statements`)."""
    body = "".join(f"    {line}\n" for line in rk4_statements(model, precision, f"{prefix}_{model.name}_f").splitlines())
    return f"{c_signature(fn, _symbol(prefix, model, fn), precision)}\n{{\n{body}}}\n"


# -- SymPy's own printing: sympy.cse + C99CodePrinter, no tweaks --------------------------------------


def _printer(precision: str) -> C99CodePrinter:
    return C99CodePrinter({} if precision == "double" else {"type_aliases": {real: float32}})


def _renamed(model: Model) -> tuple[dict[sp.Symbol, sp.Symbol], list[tuple[str, int, sp.Symbol]]]:
    """Our symbols renamed ``x_<name>`` / ``u_<name>`` / ``p_<name>`` (a state may be called ``p``)."""
    subs, loads = {}, []
    for array, quantities in (("x", model.states), ("u", model.inputs), ("p", model.params)):
        for k, q in enumerate(quantities):
            local = sp.Symbol(f"{array}_{q.name}", real=True)
            subs[q.symbol] = local
            loads.append((array, k, local))
    return subs, loads


def sympy_source(model: Model, precision: str) -> Impl:
    """``sympy.cse`` (defaults) and ``C99CodePrinter`` (real -> float32 for float) of every function."""
    prefix, printer, t = _prefix("sympy", precision), _printer(precision), CTYPE[precision]
    subs, loads = _renamed(model)
    text = [
        f"/* SymPy {sp.__version__}: sympy.cse + C99CodePrinter, {precision}. Built by bench/run.py. */",
        "#define _DEFAULT_SOURCE /* SymPy prints M_SQRT2 and friends (POSIX, not C99) */",
        "#include <math.h>",
        "",
    ]
    ops = {}
    for fn in BENCHED:
        if fn.step:
            text.append(_rk4(model, prefix, precision, fn))
            continue
        flat = [
            (a, k, e.xreplace(subs)) for a, m in zip(fn.outputs, fn.matrices(model)) for k, e in enumerate(m)
        ]
        temps, reduced = sp.cse([e for _, _, e in flat])
        ops[fn.name] = int(sum(sp.count_ops(e) for _, e in temps) + sum(sp.count_ops(e) for e in reduced))
        used = set().union(*[e.free_symbols for _, e in temps], *[e.free_symbols for e in reduced])
        body = [f"    const {t} {s} = {a}[{k}];" for a, k, s in loads if s in used]
        body += [f"    const {t} {s} = {printer.doprint(e)};" for s, e in temps]
        body += [f"    {a}[{k}] = {printer.doprint(e)};" for (a, k, _), e in zip(flat, reduced)]
        text += [c_signature(fn, _symbol(prefix, model, fn), precision), "{", *body, "}", ""]
    label = "SymPy cse + C99 printer" + (", float" if precision == "float" else "")
    symbols = {fn.name: _symbol(prefix, model, fn) for fn in BENCHED}
    return Impl("sympy", label, precision, symbols, [(f"{prefix}_{model.name}.c", "\n".join(text), "c")], ops)


# -- CasADi's code generation, from the CasADi backend's functions -------------------------------------


#: CasADi's configurations, each timed (the tables show both; the targets take the faster per
#: function): the backend's ``SX`` graphs (the scalar expressions, already expanded: an ``MX`` graph
#: would only call them), code-generated as they are, and with CasADi's common-subexpression
#: elimination (the Function option ``cse``, CasADi 3.6 and later), which merges the repeated
#: subexpressions the SymPy-to-SX walk and the algorithmic Jacobians leave.
CASADI_OPTIONS = {"casadi": {}, "casadi_cse": {"cse": True}}


def _casadi_prefix(key: str, precision: str) -> str:
    """The symbol prefix of a CasADi configuration (:data:`CASADI_OPTIONS`): ``ca``, ``casadi_cse``, ..."""
    return _prefix("ca" if key == "casadi" else key, precision)


def casadi_functions(
    model: Model, prefix: str, functions: tuple[Function, ...] = BENCHED, options: dict | None = None
) -> dict[str, ca.Function]:
    """Every one of ``functions`` from the backend's outputs (f_and_jacobians from those of f and
    jacobians; one whose outputs the backend lacks is left out), matrices densified and transposed so
    their column-major storage is row-major; ``options`` are the Functions' (:data:`CASADI_OPTIONS`)."""
    fns = build_functions(model)
    sx = {"x": ca.SX.sym("x", model.nx), "u": ca.SX.sym("u", model.nu), "p": ca.SX.sym("p", model.npar)}
    sx["dt"] = ca.SX.sym("dt")
    results = {}
    for f in fns.single.values():
        outs = f(*[sx[f.name_in(i)] for i in range(f.n_in())])
        results.update(zip(f.name_out(), outs if isinstance(outs, tuple) else (outs,)))
    row_major = lambda e: ca.densify(e.T) if e.shape[1] > 1 else e
    return {
        fn.name: ca.Function(
            f"{_symbol(prefix, model, fn)}_eval",
            [sx[a] for a in fn.inputs],
            [row_major(results[a]) for a in fn.outputs],
            options or {},
        )
        for fn in functions
        if all(a in results for a in fn.outputs)
    }


def casadi_code(
    model: Model, precision: str, names: tuple[str, ...], fns: dict[str, ca.Function] | None = None,
    key: str = "casadi",
) -> tuple[str, dict[str, str]]:
    """CasADi's generated C (``casadi_real`` = the precision) of ``names``; returns (code, name -> eval
    name). ``key`` (a configuration of :data:`CASADI_OPTIONS`) prefixes the file's helpers."""
    prefix = _casadi_prefix(key, precision)
    fns = fns or casadi_functions(model, prefix, options=CASADI_OPTIONS[key])
    generator = ca.CodeGenerator(
        f"{prefix}_{model.name}.c", {"with_header": False, "casadi_real": CTYPE[precision]}
    )
    for name in names:
        generator.add(fns[name])
    return generator.dump(), {name: fns[name].name() for name in names}


def _casadi_wrapper(fn: Function, eval_fn: ca.Function, name: str, precision: str) -> str:
    ins = ", ".join(f"&{a.name}" if a.shape == () else a.name for a in fn.input_arrays())
    return "\n".join(
        [
            c_signature(fn, name, precision),
            "{",
            f"    const casadi_real *arg[{max(eval_fn.sz_arg(), 1)}] = {{{ins}}};",
            f"    casadi_real *res[{max(eval_fn.sz_res(), 1)}] = {{{', '.join(fn.outputs)}}};",
            f"    casadi_int iw[{max(eval_fn.sz_iw(), 1)}];",
            f"    casadi_real w[{max(eval_fn.sz_w(), 1)}];",
            f"    {eval_fn.name()}(arg, res, iw, w, 0);",
            "}",
            "",
        ]
    )


def casadi_source(
    model: Model, precision: str, functions: tuple[Function, ...] = BENCHED, key: str = "casadi"
) -> Impl:
    """CasADi's generated C plus the uniform wrappers of those of ``functions`` it has, in one
    translation unit; ``key`` names the configuration (:data:`CASADI_OPTIONS`)."""
    prefix = _casadi_prefix(key, precision)
    fns = casadi_functions(model, prefix, functions, CASADI_OPTIONS[key])
    code, _ = casadi_code(model, precision, tuple(fns), fns, key)
    wrappers = [_casadi_wrapper(fn, fns[fn.name], _symbol(prefix, model, fn), precision) for fn in functions if fn.name in fns]
    text = code + "\n/* Uniform wrappers of bench/run.py */\n" + "\n".join(wrappers)
    label = "CasADi codegen" + ", cse" * (key == "casadi_cse") + (", casadi_real=float" if precision == "float" else "")
    symbols = {fn.name: _symbol(prefix, model, fn) for fn in functions if fn.name in fns}
    return Impl(key, label, precision, symbols, [(f"{prefix}_{model.name}.c", text, "c")])


# -- SymForce's C++ (generated by bench/symforce_gen.py in .venv-bench) --------------------------------


def eigen_view(model: Model, ctype: str, a: Array) -> str:
    """The harness's input buffer ``a`` as the ``Eigen::Matrix`` SymForce takes, without a copy."""
    return f"*reinterpret_cast<const Eigen::Matrix<{ctype}, {a.size(model)}, 1> *>({a.name})"


def eigen_map(model: Model, ctype: str, a: Array, column_major: bool = False) -> str:
    """The output buffer ``a`` as an ``Eigen::Map``; a matrix as its transpose (Eigen is column-major,
    so SymForce's transpose is stored as ours, row-major), or with ``column_major`` as it is."""
    rows, cols = (a.sizes(model) + (1,))[:2]
    shape = f"{rows}, 1" if cols == 1 else f"{rows}, {cols}" if column_major else f"{cols}, {rows}"
    return f"Eigen::Map<Eigen::Matrix<{ctype}, {shape}>>({a.name})"


def symforce_source(model: Model, precision: str, entry: dict, column_major: bool = False) -> Impl:
    """extern "C" wrappers around SymForce's templated functions (``entry``: the manifest of the model).

    Inputs are the harness's buffers viewed as ``Eigen::Matrix`` without a copy (the harness aligns
    them to 64 bytes, stack arrays of 16 bytes or more are 16-byte aligned on x86-64); outputs are
    ``Eigen::Map`` s, SymForce's ``use_maps_for_outputs`` option. A matrix output is SymForce's
    transpose (Eigen is column-major), so its storage is row-major as ours; with ``column_major``, the
    functions with a matrix output only, each matrix as it is (Eigen's own order, SymForce at its
    best; the harness reads it back transposed). ``rk4`` is SymForce's symbolic step
    (bench/symforce_gen.py ``generate_step``: its CSE spans the four stages).
    """
    key = "symforce_cm" if column_major else "symforce"
    prefix, t = _prefix(key, precision), CTYPE[precision]
    cpp = entry["cpp_column_major"] if column_major else {**entry["cpp"], "rk4": entry["step"]["cpp"]["rk4"]}
    functions = [fn for fn in BENCHED if fn.name in cpp]
    text = [
        f"// SymForce C++ ({precision}) of {model.name} behind the uniform wrappers of bench/run.py.",
        "#include <Eigen/Core>",
    ]
    text += [f'#include "{cpp[fn.name]["header"]}"' for fn in functions]
    text += ['extern "C" {', ""]
    for fn in functions:
        ins = [eigen_view(model, t, a) if a.shape else a.name for a in fn.input_arrays()]
        outs = [eigen_map(model, t, a, column_major) for a in fn.output_arrays()]
        call = f"    {cpp[fn.name]['function']}<{t}>({', '.join(ins + outs)});"
        text += [c_signature(fn, _symbol(prefix, model, fn), precision), "{", call, "}", ""]
    text += ['}  // extern "C"', ""]
    label = "SymForce C++" + ", column-major" * column_major + (" <float>" if precision == "float" else "")
    symbols = {fn.name: _symbol(prefix, model, fn) for fn in functions}
    files = [(f"{prefix}_{model.name}.cpp", "\n".join(text), "c++")]
    ops = dict(entry["ops_column_major"] if column_major else {**entry["ops"], "rk4": entry["step"]["ops"]["rk4"]})
    return Impl(key, label, precision, symbols, files, ops, column_major)


# -- the sin/cos floor -----------------------------------------------------------------------------------


def trig_calls(exprs) -> list[sp.Expr]:
    """The distinct sin/cos calls of ``exprs``, in a stable order."""
    atoms = set().union(*[sp.sympify(e).atoms(sp.sin, sp.cos) for e in exprs])
    return sorted(atoms, key=sp.default_sort_key)


def _locals(model: Model) -> dict[sp.Symbol, sp.Symbol]:
    """The state's entries as the locals ``a0``, ``a1``, ... of the floors."""
    return {s: sp.Symbol(f"a{k}") for k, s in enumerate(model.x)}


def _loads(model: Model, precision: str, states: set[sp.Symbol]) -> list[str]:
    """``states`` into locals first: a store to the output could alias x and force a reload of an
    argument between sin and cos, which would keep gcc from pairing them into one sincos."""
    local = _locals(model)
    return [f"    const {CTYPE[precision]} {local[s]} = x[{k}];" for k, s in enumerate(model.x) if s in states]


def _trig_call(model: Model, precision: str, c: sp.Expr, shift: str = "") -> str:
    """``sin(a3)`` or ``sinf(a3 + h)``: one sin/cos call on the locals of :func:`_locals`."""
    suffix = "" if precision == "double" else "f"
    return f"{type(c).__name__}{suffix}({_printer(precision).doprint(c.args[0].xreplace(_locals(model)))}{shift})"


def _trig_values(model: Model, precision: str, trig: list[sp.Expr], states: set[sp.Symbol] = frozenset()) -> list[str]:
    """The loads of the arguments of ``trig`` (and of ``states``) and one local ``s<i>`` per call."""
    args = set().union(*[c.free_symbols for c in trig]) | set(states)
    calls = [f"    const {CTYPE[precision]} s{i} = {_trig_call(model, precision, c)};" for i, c in enumerate(trig)]
    return _loads(model, precision, args) + calls


def floor_source(model: Model, precision: str) -> Impl | None:
    """Only the model's sin/cos calls (None for a model without any): the floor under f and friends.

    An expression function evaluates the distinct sin/cos calls of its expressions and stores them
    in its first output; the step does that four times, each stage's arguments shifted by dt times
    the sum of the previous stage's results, the data dependence of a real RK4.
    """
    if not trig_calls(model.rhs):
        return None
    prefix, t = _prefix("floor", precision), CTYPE[precision]
    text = [
        f"/* Only the sin/cos calls of {model.name}, {precision}. Built by bench/run.py. */",
        "#include <math.h>",
        "",
    ]
    for fn in BENCHED:
        unused = " ".join(f"(void){a};" for a in fn.inputs[1:] + fn.outputs[1:])
        text.append(c_signature(fn, _symbol(prefix, model, fn), precision))
        if fn.step:
            trig = trig_calls(model.rhs)
            body = [
                *_loads(model, precision, set().union(*[c.free_symbols for c in trig])),
                f"    {t} acc = 0;",
                "    for (int s = 0; s < 4; ++s) {",
                f"        const {t} h = dt*acc;",
            ]
            body += [f"        const {t} s{i} = {_trig_call(model, precision, c, ' + h')};" for i, c in enumerate(trig)]
            body += ["        acc = " + " + ".join(f"s{i}" for i in range(len(trig))) + ";", "    }"]
            body += [f"    {fn.outputs[0]}[0] = acc;"]
        else:
            trig = trig_calls([e for m in fn.matrices(model) for e in m])
            body = _trig_values(model, precision, trig)
            body += [f"    {fn.outputs[0]}[{i}] = s{i};" for i in range(len(trig))]
        text += ["{", *body, f"    {unused}", "}", ""]
    label = f"floor: only the sin/cos calls ({len(trig_calls(model.rhs))} in f)"
    symbols = {fn.name: _symbol(prefix, model, fn) for fn in BENCHED}
    return Impl("floor", label, precision, symbols, [(f"{prefix}_{model.name}.c", "\n".join(text), "c")])


def stores_source(model: Model, precision: str) -> Impl:
    """The sin/cos calls and one store per output entry, in index order, and nothing else: the floor
    under any implementation that writes the outputs densely as ours does (every structural zero
    stored as 0, every constant as itself, every other entry as one of the sin/cos results or, for a
    model without any, of the state's entries, in turn). The step functions are left out."""
    prefix, printer, local = _prefix("stores", precision), _printer(precision), _locals(model)
    text = [f"/* The sin/cos calls and the stores of {model.name}, {precision}. Built by bench/run.py. */"]
    text += ["#include <math.h>", ""]
    symbols = {}
    for fn in BENCHED:
        if fn.step:
            continue
        matrices = fn.matrices(model)
        trig = trig_calls([e for m in matrices for e in m])
        body = _trig_values(model, precision, trig, set() if trig else set(model.x))
        values = [f"s{i}" for i in range(len(trig))] or [str(local[x]) for x in model.x]
        turn = 0
        for array, matrix in zip(fn.outputs, matrices, strict=True):
            for k, e in enumerate(matrix):
                if e.is_number:
                    body.append(f"    {array}[{k}] = {printer.doprint(sp.Float(e))};")
                else:
                    body.append(f"    {array}[{k}] = {values[turn % len(values)]};")
                    turn += 1
        symbols[fn.name] = _symbol(prefix, model, fn)
        unused = " ".join(f"(void){a};" for a in fn.inputs[1:])
        text += [c_signature(fn, symbols[fn.name], precision), "{", *body, f"    {unused}", "}", ""]
    label = "floor: " + ("the sin/cos calls and " if trig_calls(model.rhs) else "") + "one store per output entry"
    return Impl("stores", label, precision, symbols, [(f"{prefix}_{model.name}.c", "\n".join(text), "c")])


def empty_source(precision: str) -> Impl:
    """An f that only adds three inputs: what the harness loop and the indirect call cost by themselves."""
    f = by_name("f")
    name = _prefix("empty", precision) + "_f"
    text = f"{c_signature(f, name, precision)}\n{{\n    {f.outputs[0]}[0] = x[0] + u[0] + p[0];\n}}\n"
    return Impl(
        "empty",
        "harness overhead (an f that does nothing)",
        precision,
        {f.name: name},
        [(f"{name}.c", text, "c")],
    )
