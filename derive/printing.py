"""CSE and the C / Python printers: SymPy expressions -> printed ``(lhs, rhs)`` terms and op counts.

Python decides everything here (precision, names, which outputs); templates only arrange the
printed lines. One :func:`kernel` per declared function (:mod:`derive.functions`) holds the common
subexpressions and outputs of that function, computed once and printed for every target;
:func:`print_c` and :func:`print_python` return everything one file needs in one call.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import sympy as sp
from sympy.codegen.ast import float32, real
from sympy.core.exprtools import factor_terms
from sympy.functions.elementary.piecewise import ExprCondPair
from sympy.printing.c import C99CodePrinter
from sympy.printing.codeprinter import CodePrinter
from sympy.printing.precedence import PRECEDENCE, precedence
from sympy.printing.pycode import PythonCodePrinter
from sympy.simplify import cse_opts

from derive.chain import chain, entry, nonzeros, spell
from derive.functions import Function, by_name
from derive.model import QUATERNION_MIN_NORM2, Model

__all__ = [
    "Kernel",
    "Printed",
    "PrintedChain",
    "PrintedFile",
    "PrintedStep",
    "kernel",
    "local_names",
    "prepared_expression",
    "print_c",
    "print_c_expression",
    "print_c_number",
    "print_python",
    "python_entry",
    "rk4_hoisting",
    "step_angles",
]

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


#: sympy.cse's "basic" optimizations, split: :func:`_prepared` applies their preprocessing
#: (sub_pre, then factor_terms) to each expression once per process, since the same entries of f and
#: the Jacobians reach several functions (f, jacobians, f_and_jacobians, the steps); cse then only
#: postprocesses (sub_post). The same result as ``optimizations="basic"``, in about half the time.
_CSE_POST = [(None, cse_opts.sub_post)]


@cache
def _prepared(e: sp.Expr) -> sp.Expr:
    """One output entry as :func:`_kernel` hands it to CSE: constants as floats, then CSE's
    basic preprocessing."""
    return factor_terms(cse_opts.sub_pre(_numeric_constants_as_floats(e)))


def _float_arguments(expr: sp.Expr) -> sp.Expr:
    """Integer arguments of Min, Max and Piecewise values as floats, so that Python computes in
    floats as C does (``min(max(d, 0.0), 1.0)``; exponents stay integers)."""
    def fix(e):
        if isinstance(e, (sp.Min, sp.Max)):
            return e.func(*[sp.Float(a) if a.is_Integer else a for a in e.args], evaluate=False)
        if isinstance(e, sp.Piecewise):
            return sp.Piecewise(*[(sp.Float(v) if v.is_Integer else v, c) for v, c in e.args], evaluate=False)
        return e

    return expr.replace(lambda e: isinstance(e, (sp.Min, sp.Max, sp.Piecewise)), fix)


def prepared_expression(e: sp.Expr) -> sp.Expr:
    """A lone expression (a controller's, an event's) as :func:`_kernel` prepares an output entry,
    with the integer arguments of Min, Max and Piecewise as floats: what both printers then print."""
    return _float_arguments(_prepared(e))


@cache
def _kernel(model: Model, name: str, arrays: tuple[tuple[str, sp.ImmutableMatrix], ...]) -> Kernel:
    """CSE of one function's named output arrays (row-major)."""
    flat: list[tuple[str, int, sp.Expr]] = []
    for array, matrix in arrays:
        flat += [(array, k, e) for k, e in enumerate(matrix)]  # row-major
    exprs = [_prepared(e) for _, _, e in flat]
    temps, reduced = _inline_conditions(
        *sp.cse(exprs, symbols=sp.numbered_symbols("t", real=True), optimizations=_CSE_POST, order="canonical")
    )
    outputs = tuple((a, k, e) for (a, k, _), e in zip(flat, reduced))
    ops = _count_ops([e for _, e in temps] + [e for _, _, e in outputs])
    return Kernel(name, tuple(temps), outputs, ops)


def _inline_conditions(
    temps: list[tuple[sp.Symbol, sp.Expr]], exprs: list[sp.Expr]
) -> tuple[list[tuple[sp.Symbol, sp.Expr]], list[sp.Expr]]:
    """Put every condition CSE extracted back into the branches that test it.

    ``(t3 >= 1e-6) ? 1/t3 : ...`` instead of a flag ``t4 = t3 >= 1e-6`` and ``t4 ? 1/t3 : ...``: the
    comparison stands beside the value it protects, where a reader sees it and where a static
    analyser narrows ``t3`` inside the branch (Frama-C's EVA cannot relate a separate flag to ``t3``,
    so it could not prove the division safe). A comparison costs less than the load of a flag.
    """
    conditions: dict[sp.Symbol, sp.Expr] = {}
    kept = []
    for symbol, e in temps:
        e = e.xreplace(conditions)
        if isinstance(e, sp.logic.boolalg.Boolean):
            conditions[symbol] = e
        else:
            kept.append((symbol, e))
    return kept, [e.xreplace(conditions) for e in exprs]


def kernel(model: Model, fn: Function) -> Kernel:
    """CSE of one declared expression function (see :mod:`derive.functions`)."""
    return _kernel(model, fn.name, tuple(zip(fn.outputs, fn.matrices(model))))


@cache
def step_angles(model: Model) -> tuple[int, ...]:
    """The states whose sine or cosine (of the state itself) the RK4 stage takes: the Euler angles;
    none for a quaternion model. In state order: a stage of a shared-trigonometry step reads them
    from ``sc``. Trigonometry of anything else (sin(2 phi), tan) stays in the stage."""
    found = {a.args[0] for e in rk4_hoisting(model)[2] for a in e.atoms(sp.sin, sp.cos)}
    return tuple(i for i, s in enumerate(model.x) if s in found)


def _angle_symbols(model: Model) -> dict[sp.Expr, sp.Symbol]:
    """sin(x_i) and cos(x_i) of every :func:`step_angles` state -> the symbol a stage reads instead,
    named ``sin(phi)`` (no model quantity can have that name; its C local is ``sin_phi``)."""
    out = {}
    for i in step_angles(model):
        x = model.x[i]
        out[sp.sin(x)], out[sp.cos(x)] = sp.Symbol(f"sin({x.name})", real=True), sp.Symbol(f"cos({x.name})", real=True)
    return out


def _step_kernels(model: Model, shared_trig: bool) -> tuple[Kernel, Kernel]:
    """The two halves of a hoisted RK4 step: the terms of u and p (into ``c``) and the stage; with
    ``shared_trig``, the stage reads the sines and cosines of the angles instead of computing them."""
    _, values, core = rk4_hoisting(model)
    if shared_trig:
        core = sp.ImmutableMatrix(core.xreplace(_angle_symbols(model)))
    return _kernel(model, "rk4_invariants", (("c", values),)), _kernel(model, "rk4_stage", (("xdot", core),))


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
    """Irrational constants (sqrt(2), pi) as the nearest double, so every printer emits a plain
    literal of the same number: C's 17 digits and Python's shortest repr both read back as exactly
    that double. (A 17-digit decimal of the constant itself can read back as the double next to
    it: sqrt(2)'s, 1.4142135623730950, is read as 1.4142135623730949.)"""
    atoms = [a for a in expr.atoms(sp.Pow, sp.NumberSymbol) if a.is_number and not a.is_Rational]
    return expr.xreplace({a: sp.Float(float(a.evalf(30)), 17) for a in atoms}) if atoms else expr


def _comparisons(condition: sp.Basic) -> list[sp.Basic]:
    """A branch condition as comparisons of a value with a bound, any one of which selects the branch.

    ``|a| >= k`` (k > 0) becomes ``a >= k`` or ``a <= -k`` and a disjunction its terms, so the C
    printer writes one ternary per comparison, each branch with its own test. Same result for every
    input, NaN included (every comparison with NaN is false); but a static analyser can narrow ``a``
    to the side each branch tests, which it cannot do through ``fabs`` or ``||``.
    """
    if isinstance(condition, sp.Or):
        return [t for arg in condition.args for t in _comparisons(arg)]
    if isinstance(condition, (sp.GreaterThan, sp.StrictGreaterThan)) and isinstance(condition.lhs, sp.Abs):
        bound = condition.rhs
        if bound.is_number and bound.is_positive:
            a = condition.lhs.args[0]
            return [condition.func(a, bound), condition.reversed.func(a, -bound)]
    return [condition]


class _CPrinter(C99CodePrinter):
    """C99 printer: named inputs, integer powers as products, one-line ternaries, chosen precision."""

    def __init__(self, names: dict[sp.Symbol, str], precision: str):
        settings = {"type_aliases": {real: float32}} if precision == "float" else {}
        super().__init__(settings)
        self._names = names
        self._precision = precision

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
            for test in reversed(_comparisons(c)):
                text = f"(({self._print(test)}) ? ({self._branch(e)}) : ({text}))"
        return text

    def _branch(self, e: sp.Expr) -> str:
        return self._print(sp.Float(e) if e.is_Number else e)

    def _print_Float(self, expr: sp.Float) -> str:
        # In double, the shortest literal that reads back as the double nearest the number (Python's
        # repr: 0.1, 1e-06, 1.4142135623730951), the double the Python printer writes too; SymPy's 17
        # digits of a Float held to more bits than a double can read back as the double next to it.
        value = float(expr)
        if self._precision == "double" and math.isfinite(value):
            return repr(value)
        return super()._print_Float(expr)

    def _print_Integer(self, expr: sp.Integer) -> str:
        # A floating literal (2.0, 2.0F), never an integer one: every number in f, h and their
        # Jacobians is real, and MISRA C:2012 rules 10.3 and 10.4 forbid mixing an essentially
        # signed operand (2) into floating arithmetic (2*u). The compiled code is the same.
        return self._print(sp.Float(int(expr)))


#: Functions both Python modules have, by SymPy's name: their name in ``math`` and in ``numpy``.
_PY_FUNCTIONS = {
    "sin": ("sin", "sin"), "cos": ("cos", "cos"), "tan": ("tan", "tan"), "asin": ("asin", "arcsin"),
    "atan2": ("atan2", "arctan2"), "floor": ("floor", "floor"),
}  # fmt: skip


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
        if name in _PY_FUNCTIONS:
            args = ", ".join(self._print(a) for a in expr.args)
            return f"{self._module}.{_PY_FUNCTIONS[name][self._module == 'numpy']}({args})"
        return super()._print_Function(expr)

    _print_sin = _print_cos = _print_tan = _print_asin = _print_atan2 = _print_floor = _print_Function

    def _extremum(self, expr: sp.Basic, builtin: str, ufunc: str) -> str:
        """``min``/``max`` of scalars; for arrays numpy's element-wise ``fmin``/``fmax``, pairwise: C99's
        ``fmin``/``fmax``, which the C printer writes, so a NaN operand gives the other one in both."""
        args = [self._print(a) for a in expr.args]
        if self._module != "numpy":
            return f"{builtin}({', '.join(args)})"
        text = args[0]
        for a in args[1:]:
            text = f"numpy.{ufunc}({text}, {a})"
        return text

    def _print_Min(self, expr: sp.Min) -> str:
        return self._extremum(expr, "min", "fmin")

    def _print_Max(self, expr: sp.Max) -> str:
        return self._extremum(expr, "max", "fmax")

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

    def _logical(self, expr: sp.Basic, name: str, word: str) -> str:
        """``and``/``or``/``not`` for scalars; element-wise ``numpy.logical_*`` for arrays."""
        args = [self._print(a) for a in expr.args]
        if self._module == "numpy":
            text = args[0]
            for a in args[1:]:
                text = f"numpy.logical_{name}({text}, {a})"
            return text if name != "not" else f"numpy.logical_not({args[0]})"
        if name == "not":
            return f"(not {args[0]})"
        return "(" + f" {word} ".join(args) + ")"

    def _print_And(self, expr: sp.And) -> str:
        return self._logical(expr, "and", "and")

    def _print_Or(self, expr: sp.Or) -> str:
        return self._logical(expr, "or", "or")

    def _print_Not(self, expr: sp.Not) -> str:
        return self._logical(expr, "not", "not")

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
    for array, quantities in (("x", model.states), ("u", model.inputs), ("p", model.params), ("U", model.generalized)):
        for k, q in enumerate(quantities):
            names[q.symbol] = (f"{array}_{q.name}", array, k)
    return names


#: The arrays a body loads, in the order it loads them: a plant's x, u, p, U and a stage's sines
#: and cosines (sc); a controller's (:mod:`derive.controllers`) memory z, inputs w and parameters k;
#: an EKF's (:mod:`derive.estimator`) state after the step, step Jacobian, covariances and measurement.
_LOAD_ORDER = ("x", "u", "p", "U", "sc", "z", "w", "k", "x_next", "A_d", "P", "Q", "y")


def load_order(load: tuple[str, str, int]) -> tuple[int, int]:
    """The order a body loads its inputs in (:data:`_LOAD_ORDER`), each array by index."""
    return _LOAD_ORDER.index(load[1]), load[2]


@dataclass(frozen=True)
class Printed:
    """A printed function body: input loads, temporaries and output assignments, in order."""

    loads: tuple[tuple[str, str, int], ...]  # (local, array, index)
    temps: tuple[tuple[str, str], ...]  # (name, expression); conditions are inlined where tested
    outputs: tuple[tuple[str, int, str], ...]  # (array, index, expression), zeros included
    ops: int
    zero: str  # how the printer writes 0 (structural zeros in ``outputs`` are exactly this text)
    temp_uses: tuple[tuple[int, ...], ...]  # per temporary, the earlier temporaries it reads
    output_uses: tuple[tuple[int, ...], ...]  # per output entry, the temporaries it reads

    def zero_count(self, array: str) -> int:
        return sum(1 for a, _, e in self.outputs if a == array and e == self.zero)


@dataclass(frozen=True)
class PrintedStep:
    """A hoisted RK4 step: ``invariants`` (terms of u and p, stored in ``c``) and the ``stage`` in x, c;
    with shared trigonometry, the stage also reads ``sc``: the sine and cosine of each state of
    ``angles`` (sc[2k], sc[2k + 1] for the k-th), which the step computes once at x and carries to
    the other stage points by angle addition."""

    invariants: Printed
    stage: Printed
    n_invariants: int
    angles: tuple[int, ...] = ()


@dataclass(frozen=True)
class PrintedChain:
    """The step's Jacobians (:mod:`derive.chain`), printed: the ``stage`` (f into ``xdot`` and the
    non-zeros of [A  B] into ``J``, ``n_nonzeros`` of them), then per stage the locals
    (name, expression) of dk and the assignments (array, index, expression) to A_d and B_d, and the
    entries no stage reaches (array, index, printed 0 or 1)."""

    stage: Printed
    n_nonzeros: int
    locals: tuple[tuple[tuple[str, str], ...], ...]
    writes: tuple[tuple[tuple[str, int, str], ...], ...]
    rest: tuple[tuple[str, int, str], ...]


@dataclass(frozen=True)
class PrintedFile:
    """Everything one generated file needs from the printer, in one call.

    ``bodies`` maps every declared function to its printed body: a :class:`Printed` for an
    expression function, a :class:`PrintedStep` for a hoisted step, None for a step that calls
    ``f`` four times. ``ops`` is the operation count text of each function (after CSE);
    ``literals`` the printed numbers the file's boilerplate uses (0, 1, 0.5, 2, 6, and the
    quaternion's renormalization floor). The fused step
    and Jacobians (``rk4_and_jacobians``) is a :class:`PrintedChain`; ``rk4_jacobians`` has no body
    (None): it calls the fused function.
    """

    functions: tuple[Function, ...]
    bodies: dict[str, Printed | PrintedStep | PrintedChain | None]
    ops: dict[str, str]
    literals: dict[str, str]


def _printed(model: Model, k: Kernel, printer: CodePrinter, names: dict) -> Printed:
    """Print one kernel: loads of the inputs it uses, its temporaries, every output entry."""
    zero = printer.doprint(sp.Float(0))
    used = set().union(*[e.free_symbols for _, e in k.temps], *[e.free_symbols for _, _, e in k.outputs])
    loads = tuple(sorted((names[s] for s in used if s in names), key=load_order))
    temps = tuple((str(s), printer.doprint(e)) for s, e in k.temps)
    outs = tuple((a, i, printer.doprint(e) if e != 0 else zero) for a, i, e in k.outputs)
    index = {s: i for i, (s, _) in enumerate(k.temps)}
    uses = lambda e: tuple(sorted(index[s] for s in e.free_symbols if s in index))
    temp_uses, output_uses = tuple(uses(e) for _, e in k.temps), tuple(uses(e) for _, _, e in k.outputs)
    return Printed(loads, temps, outs, k.ops, zero, temp_uses, output_uses)


def _stage_kernel(model: Model) -> Kernel:
    """One stage of the step's Jacobians: f into ``xdot`` and the varying entries of [A  B] into ``J``
    (:func:`derive.chain.nonzeros`), taken from the CSE of ``f_and_jacobians`` with the temporaries
    nothing else needs dropped (one CSE less per model)."""
    full = kernel(model, by_name("f_and_jacobians"))
    entries = {("xdot", i): ("xdot", i) for i in range(model.nx)}
    for k, (i, c) in enumerate(nonzeros(model)):
        entries[entry(model.nx, model.nu, i, c, ("A", "B"))] = ("J", k)
    picked = {entries[a, i]: e for a, i, e in full.outputs if (a, i) in entries}
    outputs = tuple((*name, picked[name]) for name in sorted(picked, key=lambda n: (n[0] != "xdot", n[1])))
    needed = set().union(*[e.free_symbols for _, _, e in outputs])
    temps = []
    for symbol, e in reversed(full.temps):
        if symbol in needed:
            temps.append((symbol, e))
            needed |= e.free_symbols
    temps.reverse()
    return Kernel("rk4_jacobians_stage", tuple(temps), outputs, _count_ops([e for _, e in temps] + [e for _, _, e in outputs]))


def _printed_chain(
    model: Model, printer: CodePrinter, names: dict, element: Callable[[str, int], str]
) -> tuple[PrintedChain, str]:
    """The step's Jacobians printed, and the op count text; ``element(array, index)`` writes an entry
    of A_d or B_d in the language."""
    k = _stage_kernel(model)
    spelled = spell(chain(model), lambda v: printer.doprint(sp.Float(v)), element)
    # the stage loops: xt (2 per entry), k_sum and xt (4, twice), x_next (3)
    ops = f"4 x stage ({4 * k.ops}) + {spelled.ops} for the chain rule + {13 * model.nx} for the stages"
    body = PrintedChain(_printed(model, k, printer, names), len(k.outputs) - model.nx, spelled.locals, spelled.writes, spelled.rest)
    return body, ops


def _print_file(
    model: Model, functions: tuple[Function, ...], make_printer: Callable[[dict[sp.Symbol, str]], CodePrinter],
    hoist_step: bool, invariant: Callable[[int], str] = lambda i: f"c[{i}]",
    element: Callable[[str, int], str] = lambda array, i: f"{array}[{i}]",
    shared_trig: bool = False,
) -> PrintedFile:
    names = local_names(model)
    printer = make_printer({s: n[0] for s, n in names.items()})
    bodies: dict[str, Printed | PrintedStep | PrintedChain | None] = {}
    ops: dict[str, str] = {}
    stages = f"{8 * model.nx} for the stages"  # 4 stage updates and the final sum, 2 operations each
    step_jacobians: tuple[PrintedChain, str] | None = None  # printed once for both functions
    for fn in functions:
        if fn.step_jacobians:
            step_jacobians = step_jacobians or _printed_chain(model, printer, names, element)
            # rk4_jacobians has no body of its own: it calls the fused function
            bodies[fn.name] = step_jacobians[0] if "x_next" in fn.outputs else None
            ops[fn.name] = step_jacobians[1]
        elif not fn.step:
            body = _printed(model, kernel(model, fn), printer, names)
            bodies[fn.name], ops[fn.name] = body, str(body.ops)
        elif hoist_step:
            symbols = rk4_hoisting(model)[0]
            invariants, stage = _step_kernels(model, shared_trig)
            angles = step_angles(model) if shared_trig else ()
            trig = {s: (f"{e.func.__name__}_{e.args[0].name}", "sc", k)
                    for k, (e, s) in enumerate(_angle_symbols(model).items())} if shared_trig else {}  # fmt: skip
            staged = {**names, **trig}
            hoisted = make_printer({**{s: n[0] for s, n in staged.items()}, **{c: invariant(i) for i, c in enumerate(symbols)}})
            step = PrintedStep(
                _printed(model, invariants, printer, names), _printed(model, stage, hoisted, staged), len(symbols), angles
            )  # fmt: skip
            bodies[fn.name] = step
            shared = f" + sin/cos of {len(angles)} angles once" if angles else ""
            ops[fn.name] = f"{step.invariants.ops} once + 4 x {step.stage.ops} + {stages}{shared}"
        else:
            f_ops = kernel(model, by_name("f")).ops
            bodies[fn.name], ops[fn.name] = None, f"4 x f ({4 * f_ops}) + {stages}"
    constants = (("zero", 0), ("one", 1), ("half", 0.5), ("two", 2), ("six", 6), ("qn2_min", QUATERNION_MIN_NORM2))
    literals = {k: printer.doprint(sp.Float(v)) for k, v in constants}
    return PrintedFile(functions, bodies, ops, literals)


def print_c(model: Model, functions: tuple[Function, ...], precision: str, hoist_step: bool) -> PrintedFile:
    """A C file's functions printed in ``precision`` (``double`` or ``float``); ``hoist_step``
    splits the RK4 step into the terms of u and p and a stage (which the C step writes out four times)."""
    return _print_file(model, functions, lambda names: _CPrinter(names, precision), hoist_step, shared_trig=True)


def print_c_expression(expr: sp.Expr, precision: str) -> str:
    """One expression as the C printer of ``precision`` writes it (its symbols by their names)."""
    return _CPrinter({}, precision).doprint(expr)


def print_c_number(value: float, precision: str) -> str:
    """A number as the C printer of ``precision`` writes it (``0.5``, ``0.5F``)."""
    return _CPrinter({}, precision).doprint(sp.Float(value))


def print_python(model: Model, functions: tuple[Function, ...], module: str = "math") -> PrintedFile:
    """A Python file's functions printed with ``math`` (scalar) or ``numpy`` (vectorized). The scalar
    RK4 step is hoisted, with the terms of u and p in locals ``c0``, ``c1``, ... (its template writes
    the four stages inline, on scalar locals); the numpy step calls ``f`` four times. A_d and B_d
    are lists of rows (``A_d[i][j]``)."""
    return _print_file(
        model, functions, lambda names: _PyPrinter(names, module), hoist_step=module == "math",
        invariant=lambda i: f"c{i}", element=lambda array, i: python_entry(model, array, i),
    )


def python_entry(model: Model, array: str, index: int) -> str:
    """Entry ``index`` (flat, row-major) of A_d or B_d as Python indexes a list of rows: ``A_d[1][3]``."""
    columns = model.nx if array == "A_d" else model.nu
    return f"{array}[{index // columns}][{index % columns}]"
