"""C / C++ sources of the implementations the benchmark compares with ours, one translation unit each.

Every implementation exposes the same four functions (``<prefix>_<model>_<kind>``), so the harness
calls them all through the same pointer types:

=====================  ====================================================================
kind                   signature (``real`` is double or float)
=====================  ====================================================================
``f``                  ``void (const real *x, const real *u, const real *p, real *xdot)``
``jacobians``          ``void (const real *x, const real *u, const real *p, real *A, real *B)``
``f_and_jacobians``    ``void (const real *x, const real *u, const real *p, real *xdot, real *A, real *B)``
``rk4``                ``void (const real *x, const real *u, const real *p, real dt, real *x_next)``
=====================  ====================================================================

A and B are dense and row-major everywhere (every entry written), as in our generated C.
An RK4 that a tool does not provide (SymPy, SymForce) is composed around that tool's ``f`` by
:func:`derive.printing.c_rk4_body`, the very statements our own ``rk4`` is made of.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import sympy as sp
from sympy.codegen.ast import float32, real
from sympy.printing.c import C99CodePrinter

from derive.casadi_backend import build_functions
from derive.model import Model
from derive.printing import c_rk4_body

__all__ = ["KINDS", "Impl", "casadi_source", "floor_source", "symforce_source", "sympy_source"]

KINDS = ("f", "jacobians", "f_and_jacobians", "rk4")
CTYPE = {"double": "double", "float": "float"}
_ARGS = "const {t} *x, const {t} *u, const {t} *p"
_SIGNATURES = {
    "f": _ARGS + ", {t} *xdot",
    "jacobians": _ARGS + ", {t} *A, {t} *B",
    "f_and_jacobians": _ARGS + ", {t} *xdot, {t} *A, {t} *B",
    "rk4": _ARGS + ", {t} dt, {t} *x_next",
}


@dataclass
class Impl:
    """One implementation of one model in one precision, as the harness sees it.

    ``symbols`` maps a kind to the exported symbol; ``sources`` are (file name, text, language) to
    write and compile, empty for ours (the committed generated C is compiled as it is).
    """

    key: str
    label: str
    precision: str
    symbols: dict[str, str]
    sources: list[tuple[str, str, str]] = field(default_factory=list)
    ops: dict[str, int] = field(default_factory=dict)


def _signature(name: str, kind: str, precision: str) -> str:
    return f"void {name}({_SIGNATURES[kind].format(t=CTYPE[precision])})"


def _nx_macro(model: Model) -> str:
    """The dimension macro :func:`derive.printing.c_rk4_body` refers to."""
    return f"#define {model.name.upper()}_NX {model.nx}\n"


def _rk4(model: Model, prefix: str, precision: str, f_name: str) -> str:
    stage = lambda state, out: f"{f_name}({state}, u, p, {out})"
    body = "\n".join(f"    {line}" for line in c_rk4_body(model, precision, stage))
    return f"{_signature(f'{prefix}_{model.name}_rk4', 'rk4', precision)}\n{{\n{body}\n}}\n"


# -- SymPy's own printing: sympy.cse + C99CodePrinter, no tweaks --------------------------------------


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
    """``sympy.cse`` (defaults) and ``C99CodePrinter`` (real -> float32 for float) of f and [A, B]."""
    prefix = "sympy" if precision == "double" else "sympy32"
    settings = {} if precision == "double" else {"type_aliases": {real: float32}}
    printer, t = C99CodePrinter(settings), CTYPE[precision]
    subs, loads = _renamed(model)
    rhs = model.rhs.xreplace(subs)
    xs = [subs[s] for s in model.x]
    us = [subs[s] for s in model.u]
    arrays = {
        "f": [("xdot", rhs)],
        "jacobians": [("A", rhs.jacobian(xs)), ("B", rhs.jacobian(us))],
    }
    arrays["f_and_jacobians"] = arrays["f"] + arrays["jacobians"]
    text = [
        f"/* SymPy {sp.__version__}: sympy.cse + C99CodePrinter, {precision}. Built by bench/run.py. */",
        "#define _DEFAULT_SOURCE /* SymPy prints M_SQRT2 and friends (POSIX, not C99) */",
        "#include <math.h>",
        _nx_macro(model),
    ]
    ops = {}
    for kind, outs in arrays.items():
        flat = [(name, k, e) for name, m in outs for k, e in enumerate(m)]  # row-major
        temps, reduced = sp.cse([e for _, _, e in flat])
        ops[kind] = int(sum(sp.count_ops(e) for _, e in temps) + sum(sp.count_ops(e) for e in reduced))
        used = set().union(*[e.free_symbols for _, e in temps], *[e.free_symbols for e in reduced])
        body = [f"    const {t} {s} = {a}[{k}];" for a, k, s in loads if s in used]
        body += [f"    const {t} {s} = {printer.doprint(e)};" for s, e in temps]
        body += [f"    {a}[{k}] = {printer.doprint(e)};" for (a, k, _), e in zip(flat, reduced)]
        text += [_signature(f"{prefix}_{model.name}_{kind}", kind, precision), "{", *body, "}", ""]
    text.append(_rk4(model, prefix, precision, f"{prefix}_{model.name}_f"))
    label = "SymPy cse + C99 printer" + (", float" if precision == "float" else "")
    symbols = {kind: f"{prefix}_{model.name}_{kind}" for kind in KINDS}
    return Impl("sympy", label, precision, symbols, [(f"{prefix}_{model.name}.c", "\n".join(text), "c")], ops)


# -- CasADi's code generation, from the CasADi backend's functions -------------------------------------


def _casadi_functions(model: Model, prefix: str) -> dict[str, ca.Function]:
    """The backend's f, jacobians and rk4, renamed; A, B densified and transposed to row-major."""
    fns = build_functions(model)
    x, u, p = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu), ca.SX.sym("p", model.np)
    dt = ca.SX.sym("dt")
    xdot = fns.f(x, u, p)
    A, B = fns.jacobians(x, u, p)
    dense = [ca.densify(A.T), ca.densify(B.T)]  # column-major storage of A^T = A row-major
    name = f"{prefix}_{model.name}"
    return {
        "f": ca.Function(f"{name}_f_eval", [x, u, p], [xdot]),
        "jacobians": ca.Function(f"{name}_jacobians_eval", [x, u, p], dense),
        "f_and_jacobians": ca.Function(f"{name}_f_and_jacobians_eval", [x, u, p], [xdot, *dense]),
        "rk4": ca.Function(f"{name}_rk4_eval", [x, u, p, dt], [fns.rk4(x, u, p, dt)]),
    }


def _casadi_wrapper(fn: ca.Function, name: str, kind: str, precision: str) -> str:
    ins = {"f": "x, u, p", "jacobians": "x, u, p", "f_and_jacobians": "x, u, p", "rk4": "x, u, p, &dt"}[kind]
    outs = {"f": "xdot", "jacobians": "A, B", "f_and_jacobians": "xdot, A, B", "rk4": "x_next"}[kind]
    return "\n".join(
        [
            _signature(name, kind, precision),
            "{",
            f"    const casadi_real *arg[{max(fn.sz_arg(), 1)}] = {{{ins}}};",
            f"    casadi_real *res[{max(fn.sz_res(), 1)}] = {{{outs}}};",
            f"    casadi_int iw[{max(fn.sz_iw(), 1)}];",
            f"    casadi_real w[{max(fn.sz_w(), 1)}];",
            f"    {fn.name()}(arg, res, iw, w, 0);",
            "}",
            "",
        ]
    )


def casadi_code(
    model: Model, precision: str, kinds: tuple[str, ...] = KINDS, fns: dict[str, ca.Function] | None = None
) -> tuple[str, dict[str, str]]:
    """CasADi's generated C (``casadi_real`` = the precision) of ``kinds``; returns (code, kind -> eval name)."""
    prefix = "ca" if precision == "double" else "ca32"
    fns = fns or _casadi_functions(model, prefix)
    generator = ca.CodeGenerator(
        f"{prefix}_{model.name}.c", {"with_header": False, "casadi_real": CTYPE[precision]}
    )
    for kind in kinds:
        generator.add(fns[kind])
    return generator.dump(), {kind: fns[kind].name() for kind in kinds}


def casadi_source(model: Model, precision: str) -> Impl:
    """CasADi's generated C plus the uniform wrappers, in one translation unit."""
    prefix = "ca" if precision == "double" else "ca32"
    fns = _casadi_functions(model, prefix)
    code, _ = casadi_code(model, precision, KINDS, fns)
    wrappers = [_casadi_wrapper(fns[k], f"{prefix}_{model.name}_{k}", k, precision) for k in KINDS]
    text = code + "\n/* Uniform wrappers of bench/run.py */\n" + "\n".join(wrappers)
    label = "CasADi codegen" + (", casadi_real=float" if precision == "float" else "")
    symbols = {kind: f"{prefix}_{model.name}_{kind}" for kind in KINDS}
    return Impl("casadi", label, precision, symbols, [(f"{prefix}_{model.name}.c", text, "c")])


# -- SymForce's C++ (generated by bench/symforce_gen.py in .venv-bench) --------------------------------


def symforce_source(model: Model, precision: str, entry: dict) -> Impl:
    """extern "C" wrappers around SymForce's templated functions (``entry``: the manifest of the model).

    Inputs are the harness's buffers viewed as ``Eigen::Matrix`` without a copy (the harness aligns
    them to 64 bytes, stack arrays of 16 bytes or more are 16-byte aligned on x86-64); outputs are
    ``Eigen::Map`` s, SymForce's ``use_maps_for_outputs`` option.
    """
    prefix = "sf" if precision == "double" else "sf32"
    t, nx, nu, np_ = CTYPE[precision], model.nx, model.nu, model.np
    cpp = entry["cpp"]
    view = lambda n, a: f"*reinterpret_cast<const Eigen::Matrix<{t}, {n}, 1> *>({a})"
    ins = f"{view(nx, 'x')}, {view(nu, 'u')}, {view(np_, 'p')}"
    xd = f"Eigen::Map<Eigen::Matrix<{t}, {nx}, 1>>(xdot)"
    AB = f"Eigen::Map<Eigen::Matrix<{t}, {nx}, {nx}>>(A), Eigen::Map<Eigen::Matrix<{t}, {nu}, {nx}>>(B)"
    calls = {
        "f": f"{cpp['f']['function']}<{t}>({ins}, {xd});",
        "jacobians": f"{cpp['jacobians']['function']}<{t}>({ins}, {AB});",
        "f_and_jacobians": f"{cpp['f_and_jacobians']['function']}<{t}>({ins}, {xd}, {AB});",
    }
    text = [
        f"// SymForce C++ ({precision}) of {model.name} behind the uniform wrappers of bench/run.py.",
        "#include <Eigen/Core>",
    ]
    text += [f'#include "{cpp[k]["header"]}"' for k in calls]
    text += [_nx_macro(model), 'extern "C" {', ""]
    for kind, call in calls.items():
        text += [_signature(f"{prefix}_{model.name}_{kind}", kind, precision), "{", f"    {call}", "}", ""]
    text += [_rk4(model, prefix, precision, f"{prefix}_{model.name}_f"), '}  // extern "C"', ""]
    label = "SymForce C++" + (" <float>" if precision == "float" else "")
    symbols = {kind: f"{prefix}_{model.name}_{kind}" for kind in KINDS}
    return Impl(
        "symforce",
        label,
        precision,
        symbols,
        [(f"{prefix}_{model.name}.cpp", "\n".join(text), "c++")],
        dict(entry["ops"]),
    )


# -- the sin/cos floor -----------------------------------------------------------------------------------


def trig_calls(model: Model, exprs) -> list[sp.Expr]:
    """The distinct sin/cos calls of ``exprs``, in a stable order."""
    atoms = set().union(*[sp.sympify(e).atoms(sp.sin, sp.cos) for e in exprs])
    return sorted(atoms, key=sp.default_sort_key)


def floor_source(model: Model, precision: str) -> Impl | None:
    """Only the model's sin/cos calls (None for a model without any): the floor under f and friends.

    ``f``, ``jacobians`` and ``f_and_jacobians`` evaluate the distinct sin/cos calls of their
    expressions and store them; ``rk4`` does that four times, each stage's arguments shifted by
    dt times the sum of the previous stage's results, the data dependence of a real RK4.
    """
    jac = list(model.rhs.jacobian(model.x)) + list(model.rhs.jacobian(model.u))
    calls = {"f": trig_calls(model, model.rhs), "jacobians": trig_calls(model, jac)}
    calls["f_and_jacobians"] = trig_calls(model, list(model.rhs) + jac)
    if not calls["f"]:
        return None
    prefix = "floor" if precision == "double" else "floor32"
    t = CTYPE[precision]
    suffix = "" if precision == "double" else "f"
    printer = C99CodePrinter({} if precision == "double" else {"type_aliases": {real: float32}})
    local = {s: sp.Symbol(f"a{k}") for k, s in enumerate(model.x)}

    def loads(trig: list[sp.Expr]) -> list[str]:
        """Arguments into locals first: a store to the output could alias x and force a reload of the
        argument between sin and cos, which would keep gcc from pairing them into one sincos."""
        used = sorted(set().union(*[c.free_symbols for c in trig]) & set(local), key=lambda s: str(local[s]))
        return [f"    const {t} {local[s]} = x[{list(model.x).index(s)}];" for s in used]

    def call(c: sp.Expr, shift: str = "") -> str:
        return f"{type(c).__name__}{suffix}({printer.doprint(c.args[0].xreplace(local))}{shift})"

    out_name = {"f": "xdot", "jacobians": "A", "f_and_jacobians": "xdot"}
    unused = {
        "f": "(void)u; (void)p;",
        "jacobians": "(void)u; (void)p; (void)B;",
        "f_and_jacobians": "(void)u; (void)p; (void)A; (void)B;",
    }
    text = [
        f"/* Only the sin/cos calls of {model.name}, {precision}. Built by bench/run.py. */",
        "#include <math.h>",
        "",
    ]
    for kind, trig in calls.items():
        body = loads(trig) + [f"    const {t} s{i} = {call(c)};" for i, c in enumerate(trig)]
        body += [f"    {out_name[kind]}[{i}] = s{i};" for i in range(len(trig))]
        text += [
            _signature(f"{prefix}_{model.name}_{kind}", kind, precision),
            "{",
            *body,
            f"    {unused[kind]}",
            "}",
            "",
        ]
    trig = calls["f"]
    stage = [f"        const {t} s{i} = {call(c, ' + h')};" for i, c in enumerate(trig)]
    text += [
        _signature(f"{prefix}_{model.name}_rk4", "rk4", precision),
        "{",
        *loads(trig),
        f"    {t} acc = 0;",
        "    for (int s = 0; s < 4; ++s) {",
        f"        const {t} h = dt*acc;",
        *stage,
        "        acc = " + " + ".join(f"s{i}" for i in range(len(trig))) + ";",
        "    }",
        "    x_next[0] = acc;",
        "    (void)u; (void)p;",
        "}",
        "",
    ]
    n_calls = {k: len(v) for k, v in calls.items()}
    label = f"floor: only the sin/cos calls ({n_calls['f']} in f)"
    symbols = {kind: f"{prefix}_{model.name}_{kind}" for kind in KINDS}
    return Impl("floor", label, precision, symbols, [(f"{prefix}_{model.name}.c", "\n".join(text), "c")])


def empty_source(precision: str) -> Impl:
    """An f that only copies one entry: what the harness loop and the indirect call cost by themselves."""
    prefix = "empty" if precision == "double" else "empty32"
    name = f"{prefix}_f"
    text = f"{_signature(name, 'f', precision)}\n{{\n    xdot[0] = x[0] + u[0] + p[0];\n}}\n"
    return Impl(
        "empty",
        "harness overhead (an f that does nothing)",
        precision,
        {"f": name},
        [(f"{prefix}.c", text, "c")],
    )
