"""CSE and the C / Python printers: SymPy expressions -> printed ``(lhs, rhs)`` terms and op counts.

Python decides everything here (precision, names, which outputs); templates only arrange the
printed lines. One :func:`kernel` per generated function holds the common subexpressions and
outputs of that function, computed once and printed for every target.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import sympy as sp
from sympy.codegen.ast import float32, real
from sympy.functions.elementary.piecewise import ExprCondPair
from sympy.printing.c import C99CodePrinter
from sympy.printing.codeprinter import CodePrinter
from sympy.printing.precedence import PRECEDENCE, precedence
from sympy.printing.pycode import PythonCodePrinter

from derive.model import Model

__all__ = [
    "PRECISIONS",
    "Kernel",
    "Printed",
    "c_literal",
    "kernel",
    "local_names",
    "print_c",
    "print_python",
]

#: C precisions: name -> (C type, suffix of the generated names).
PRECISIONS = {"double": ("double", ""), "float": ("float", "_f32")}
_MAX_POWER_AS_PRODUCT = 8


@dataclass(frozen=True)
class Kernel:
    """One function's math after CSE.

    ``temps`` are (symbol, expr) pairs in evaluation order; ``outputs`` are (array, index, expr)
    for every entry the function writes, zeros included; ``ops`` counts operations after CSE.
    """

    name: str
    temps: tuple[tuple[sp.Symbol, sp.Expr], ...]
    outputs: tuple[tuple[str, int, sp.Expr], ...]
    ops: int


def _count_ops(exprs) -> int:
    return int(sum(sp.count_ops(e, visual=False) for e in exprs))


def _hoist(exprs: list[sp.Expr], varying: set[sp.Symbol]) -> tuple[list[sp.Expr], list[sp.Symbol], list[sp.Expr]]:
    """Loop-invariant code motion for an integrator step: every largest subexpression free of
    ``varying`` (the state, which changes from stage to stage) becomes a symbol ``c<k>``.

    Returns the rewritten expressions, the new symbols and what each stands for. Sums and
    products are split, so ``(a*x)/Ixx`` yields ``c = 1/Ixx`` and ``a*x*c``.
    """
    table: dict[sp.Expr, sp.Symbol] = {}

    def invariant(e: sp.Expr) -> sp.Expr:
        if e.is_Atom or e.is_number:
            return e
        if e not in table:
            table[e] = sp.Symbol(f"c{len(table)}", real=True)
        return table[e]

    def visit(e: sp.Expr) -> sp.Expr:
        if isinstance(e, (sp.logic.boolalg.Boolean, ExprCondPair)) or e.is_Atom:
            return e.func(*[visit(a) for a in e.args]) if e.args else e  # conditions stay in place
        if not e.free_symbols & varying:
            return invariant(e)
        if isinstance(e, (sp.Add, sp.Mul)):
            fixed = [a for a in e.args if not a.free_symbols & varying]
            moving = [visit(a) for a in e.args if a.free_symbols & varying]
            if fixed:
                moving.append(invariant(fixed[0] if len(fixed) == 1 else e.func(*fixed)))
            return e.func(*moving)
        return e.func(*[visit(a) for a in e.args])

    rewritten = [visit(e) for e in exprs]
    return rewritten, list(table.values()), list(table.keys())


@cache
def rk4_hoisting(model: Model) -> tuple[tuple[sp.Symbol, ...], sp.ImmutableMatrix, sp.ImmutableMatrix]:
    """f split for an RK4 step with u and p held: (symbols c, their values in u and p, f in x and c)."""
    rhs = [_numeric_constants_as_floats(e) for e in model.rhs]
    core, symbols, values = _hoist(rhs, set(model.x))
    return tuple(symbols), sp.ImmutableMatrix(values), sp.ImmutableMatrix(core)


def _outputs_of(model: Model, what: str) -> list[tuple[str, sp.ImmutableMatrix]]:
    """The named output arrays of each generated function, as SymPy matrices (row-major)."""
    if what in ("rk4_invariants", "rk4_stage"):
        _, values, core = rk4_hoisting(model)
        return [("c", values)] if what == "rk4_invariants" else [("xdot", core)]
    jac_x = model.rhs.jacobian(model.x)
    jac_u = model.rhs.jacobian(model.u)
    arrays = {
        "f": [("xdot", model.rhs)],
        "jacobians": [("A", jac_x), ("B", jac_u)],
        "f_and_jacobians": [("xdot", model.rhs), ("A", jac_x), ("B", jac_u)],
        "mixer": [("U", model.mixer)],
        "allocate": [("omega_sq", model.allocation * sp.Matrix(_GENERALIZED_SYMBOLS))],
    }
    return arrays[what]


@cache
def kernel(model: Model, what: str) -> Kernel:
    """CSE of one generated function (``f``, ``jacobians``, ``f_and_jacobians``, ``mixer``, ``allocate``,
    and the two halves of a hoisted RK4 step, ``rk4_invariants`` and ``rk4_stage``)."""
    flat: list[tuple[str, int, sp.Expr]] = []
    for array, matrix in _outputs_of(model, what):
        flat += [(array, k, e) for k, e in enumerate(matrix)]  # row-major
    exprs = [_numeric_constants_as_floats(e) for _, _, e in flat]
    temps, reduced = sp.cse(
        exprs, symbols=sp.numbered_symbols("t", real=True), optimizations="basic", order="canonical"
    )
    outputs = tuple((a, k, e) for (a, k, _), e in zip(flat, reduced))
    ops = _count_ops([e for _, e in temps] + [e for _, _, e in outputs])
    return Kernel(what, tuple(temps), outputs, ops)


def _is_small_int(n: sp.Expr) -> bool:
    return n.is_Integer and 0 < abs(int(n)) <= _MAX_POWER_AS_PRODUCT


def _power_as_product(printer, base: sp.Expr, exp: int, one: str) -> str:
    """``x**3`` as ``(x*x*x)``; the parentheses keep it one factor wherever it lands (``a/(x*x)``)."""
    factor = printer.parenthesize(base, PRECEDENCE["Mul"], strict=True)
    product = "*".join([factor] * abs(exp))
    if abs(exp) > 1:
        product = f"({product})"
    return product if exp > 0 else f"({one}/{product})"


def _numeric_constants_as_floats(expr: sp.Expr) -> sp.Expr:
    """Irrational constants (sqrt(2), pi) as 17-digit floats, so every printer emits a plain literal."""
    atoms = [a for a in expr.atoms(sp.Pow, sp.NumberSymbol) if a.is_number and not a.is_Rational]
    return expr.xreplace({a: sp.Float(a.evalf(30), 17) for a in atoms}) if atoms else expr


class _CPrinter(C99CodePrinter):
    """C99 printer: named inputs, integer powers as products, one-line ternaries, chosen precision."""

    def __init__(self, names: dict[sp.Symbol, str], precision: str):
        settings = {"type_aliases": {real: float32}} if precision == "float" else {}
        super().__init__(settings)
        self._names = names

    def _print_Symbol(self, expr: sp.Symbol) -> str:
        return self._names.get(expr, expr.name)

    def _print_Pow(self, expr: sp.Pow) -> str:
        base, exp = expr.as_base_exp()
        if _is_small_int(exp):
            return _power_as_product(self, base, int(exp), self._print(sp.Float(1)))
        return super()._print_Pow(expr)

    def _print_Piecewise(self, expr: sp.Piecewise) -> str:
        if expr.args[-1].cond is not sp.true:
            raise ValueError("Piecewise without an otherwise branch cannot be printed")
        text = self._branch(expr.args[-1].expr)
        for e, c in reversed(expr.args[:-1]):
            text = f"(({self._print(c)}) ? ({self._branch(e)}) : ({text}))"
        return text

    def _branch(self, e: sp.Expr) -> str:
        return self._print(sp.Float(e) if e.is_Number else e)


class _PyPrinter(PythonCodePrinter):
    """Python printer for standalone code: ``math`` only, integer powers as products, ternaries."""

    def __init__(self, names: dict[sp.Symbol, str], module: str = "math"):
        super().__init__({"fully_qualified_modules": True, "standard": "python3"})
        self._names = names
        self._module = module

    def _print_Symbol(self, expr: sp.Symbol) -> str:
        return self._names.get(expr, expr.name)

    def _print_Pow(self, expr: sp.Pow, rational: bool = False) -> str:
        base, exp = expr.as_base_exp()
        if _is_small_int(exp):
            return _power_as_product(self, base, int(exp), "1.0")
        if exp == sp.Rational(1, 2):
            return f"{self._module}.sqrt({self._print(base)})"
        return super()._print_Pow(expr, rational=rational)

    def _print_Function(self, expr: sp.Function) -> str:
        name = type(expr).__name__
        if name in ("sin", "cos", "tan"):
            return f"{self._module}.{name}({self._print(expr.args[0])})"
        return super()._print_Function(expr)

    _print_sin = _print_cos = _print_tan = _print_Function

    def _print_Abs(self, expr: sp.Abs) -> str:
        return f"abs({self._print(expr.args[0])})"

    def _print_Piecewise(self, expr: sp.Piecewise) -> str:
        if expr.args[-1].cond is not sp.true:
            raise ValueError("Piecewise without an otherwise branch cannot be printed")
        text = self._print(expr.args[-1].expr)
        for e, c in reversed(expr.args[:-1]):
            if self._module == "numpy":
                text = f"numpy.where({self._print(c)}, {self._print(e)}, {text})"
            else:
                text = f"({self._print(e)} if {self._print(c)} else {text})"
        return text

    def _print_Rational(self, expr: sp.Rational) -> str:
        return f"{int(expr.p)}/{int(expr.q)}" if expr.q != 1 else str(int(expr.p))

    def _print_Float(self, expr: sp.Float) -> str:
        return repr(float(expr))

    def _print_Integer(self, expr: sp.Integer) -> str:
        return str(int(expr))

    def parenthesize(self, item, level, strict=False):
        if precedence(item) < level or (not strict and precedence(item) <= level):
            return f"({self._print(item)})"
        return self._print(item)


def local_names(model: Model) -> dict[sp.Symbol, tuple[str, str, int]]:
    """Symbol -> (local name, array, index) for every x, u, p and U entry.

    Locals carry the array as a prefix (``x_phi``, ``u_Omega1``, ``p_m``), so the body rate ``p``
    and the parameter array ``p`` never collide, whatever names a model declares.
    """
    names: dict[sp.Symbol, tuple[str, str, int]] = {}
    for array, quantities in (("x", model.states), ("u", model.inputs), ("p", model.params)):
        for k, q in enumerate(quantities):
            names[q.symbol] = (f"{array}_{q.name}", array, k)
    for k, s in enumerate(_GENERALIZED_SYMBOLS):
        names[s] = (f"U_{s.name}", "U", k)
    return names


_GENERALIZED_SYMBOLS = sp.symbols("U1:5", real=True)


@dataclass(frozen=True)
class Printed:
    """A printed function body: input loads, temporaries and output assignments, in order."""

    loads: tuple[tuple[str, str, int], ...]  # (local, array, index)
    temps: tuple[tuple[str, str, bool], ...]  # (name, expression, is a condition)
    outputs: tuple[tuple[str, int, str], ...]  # (array, index, expression), zeros included
    ops: int

    def zero_count(self, array: str, zero: str) -> int:
        return sum(1 for a, _, e in self.outputs if a == array and e == zero)


def _printed(model: Model, what: str, make_printer: Callable[[dict[sp.Symbol, str]], CodePrinter]) -> Printed:
    """Print one kernel: loads of the inputs it uses, its temporaries, every output entry."""
    k = kernel(model, what)
    names = local_names(model)
    hoisted = {c: f"c[{i}]" for i, c in enumerate(rk4_hoisting(model)[0])} if what == "rk4_stage" else {}
    printer = make_printer({**{s: n[0] for s, n in names.items()}, **hoisted})
    zero = printer.doprint(sp.Float(0))
    used = set().union(*[e.free_symbols for _, e in k.temps], *[e.free_symbols for _, _, e in k.outputs])
    loads = tuple(sorted((names[s] for s in used if s in names), key=lambda n: ("xupU".index(n[1]), n[2])))
    temps = tuple((str(s), printer.doprint(e), isinstance(e, sp.logic.boolalg.Boolean)) for s, e in k.temps)
    outs = tuple((a, i, printer.doprint(e) if e != 0 else zero) for a, i, e in k.outputs)
    return Printed(loads, temps, outs, k.ops)


def print_c(model: Model, what: str, precision: str) -> Printed:
    """One function printed as C in ``precision`` (``double`` or ``float``)."""
    return _printed(model, what, lambda names: _CPrinter(names, precision))


def print_python(model: Model, what: str, module: str = "math") -> Printed:
    """One function printed as Python using ``math`` (scalar) or ``numpy`` (vectorized)."""
    return _printed(model, what, lambda names: _PyPrinter(names, module))


def c_literal(value: float | sp.Expr, precision: str) -> str:
    """A numeric literal in the C precision (``0.5`` or ``0.5F``)."""
    return _CPrinter({}, precision).doprint(sp.Float(value))


def c_rk4_body(model: Model, precision: str, stage: Callable[[str, str], str]) -> list[str]:
    """Statements of one classical RK4 step in C; renormalizes a quaternion.

    ``stage(state, out)`` is the C call that writes the derivative at ``state`` into ``out``
    (``<model>_f(...)``, or the hoisted stage function).
    """
    ctype, _ = PRECISIONS[precision]
    lit = lambda v: c_literal(v, precision)
    n = f"{model.name.upper()}_NX"
    lines = [
        f"{ctype} k1[{n}], k2[{n}], k3[{n}], k4[{n}], xt[{n}];",
        f"const {ctype} half_dt = {lit(0.5)}*dt;",
        f"const {ctype} sixth_dt = dt/{lit(6)};",
        f"{stage('x', 'k1')};",
        f"for (int i = 0; i < {n}; ++i) {{ xt[i] = x[i] + half_dt*k1[i]; }}",
        f"{stage('xt', 'k2')};",
        f"for (int i = 0; i < {n}; ++i) {{ xt[i] = x[i] + half_dt*k2[i]; }}",
        f"{stage('xt', 'k3')};",
        f"for (int i = 0; i < {n}; ++i) {{ xt[i] = x[i] + dt*k3[i]; }}",
        f"{stage('xt', 'k4')};",
        f"for (int i = 0; i < {n}; ++i) {{ x_next[i] = x[i] + sixth_dt*(k1[i] + {lit(2)}*(k2[i] + k3[i]) + k4[i]); }}",
    ]
    if model.unit_quaternion:
        q = model.unit_quaternion
        sqrt = "sqrtf" if precision == "float" else "sqrt"
        lines += [
            "/* Renormalize the attitude quaternion (left unchanged if its squared norm is zero or NaN). */",
            f"const {ctype} qn2 = " + " + ".join(f"x_next[{i}]*x_next[{i}]" for i in q) + ";",
            f"if (qn2 > {lit(0)}) {{",
            f"    const {ctype} qs = {lit(1)}/{sqrt}(qn2);",
            *[f"    x_next[{i}] *= qs;" for i in q],
            "}",
        ]
    return lines


def python_rk4_body(model: Model, f_name: str, module: str = "math") -> list[str]:
    """Statements of one RK4 step in Python (lists with ``math``, arrays with ``numpy``)."""
    if module == "numpy":
        lines = [
            f"k1 = {f_name}(x, u, p)",
            f"k2 = {f_name}(x + (0.5*dt)*k1, u, p)",
            f"k3 = {f_name}(x + (0.5*dt)*k2, u, p)",
            f"k4 = {f_name}(x + dt*k3, u, p)",
            "x_next = x + (dt/6.0)*(k1 + 2.0*(k2 + k3) + k4)",
        ]
    else:
        lines = [
            f"k1 = {f_name}(x, u, p)",
            f"k2 = {f_name}([xi + 0.5*dt*ki for xi, ki in zip(x, k1)], u, p)",
            f"k3 = {f_name}([xi + 0.5*dt*ki for xi, ki in zip(x, k2)], u, p)",
            f"k4 = {f_name}([xi + dt*ki for xi, ki in zip(x, k3)], u, p)",
            "x_next = [xi + dt/6.0*(a + 2.0*(b + c) + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4)]",
        ]
    if model.unit_quaternion:
        q = model.unit_quaternion
        lines.append("# Renormalize the attitude quaternion (left unchanged if its norm is zero).")
        lines.append("qn2 = " + " + ".join(f"x_next[{i}]*x_next[{i}]" for i in q))
        if module == "numpy":
            lines += [
                "qs = numpy.where(qn2 > 0.0, 1.0/numpy.sqrt(numpy.where(qn2 > 0.0, qn2, 1.0)), 1.0)",
                f"x_next[{q[0]}:{q[-1] + 1}] = x_next[{q[0]}:{q[-1] + 1}]*qs",
            ]
        else:
            lines += ["if qn2 > 0.0:", "    qs = 1.0/math.sqrt(qn2)"]
            lines += [f"    x_next[{i}] *= qs" for i in q]
    lines.append("return x_next")
    return lines
