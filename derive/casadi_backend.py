"""SymPy to CasADi: model functions, their Jacobians, an RK4 step and the compiled-library cache.

Every function of a model takes the model's column vectors ``x`` (NX), ``u`` (NU), ``p`` (NP) and,
for the integrator, the step ``dt`` (s); names follow ``<model>_<function>``:

=============================  ============  ===============================================
function                       inputs        outputs
=============================  ============  ===============================================
``<model>_f``                  x, u, p       xdot (NX)
``<model>_jacobians``          x, u, p       A = df/dx (NX x NX), B = df/du (NX x NU)
``<model>_rk4``                x, u, p, dt   x_next (NX), one classical RK4 step
``<model>_rk4_jacobians``      x, u, p, dt   A_d = dx_next/dx, B_d = dx_next/du (an EKF's prediction)
``<model>_h``                  x, u, p       y (NY), the outputs (models with outputs only)
``<model>_output_jacobians``   x, u, p       C = dy/dx, D = dy/du (models with outputs only)
=============================  ============  ===============================================

These are the declarations of :mod:`derive.functions` with the ``casadi`` target. Each also comes
as a block ``<model>_<function>_block64`` taking 64 stacked columns (x: NX x 64, ...), whose
generated C loops over the function. Every output is dense (a Jacobian's
structural zeros are written as zeros), so results land in numpy arrays as they are.

The SymPy expression tree is walked node by node into CasADi ``SX`` (no strings, no ``eval``); the
walk is memoized on the SymPy node, so a sub-expression that occurs many times becomes one shared
``SX`` node. Jacobians come from CasADi's algorithmic differentiation of that graph.

Compiled functions: CasADi's code generator writes one C file per model, the system C compiler turns
it into a shared library named by a hash of its content in :data:`BUILD_DIR`, and
``casadi.external`` loads it. A library with the same hash is reused, never rebuilt. Without a C
compiler the ``SX`` functions are used instead, with one warning per process.

Calling a CasADi function with numpy arrays costs more in argument conversion than the evaluation
of these small models (docs/benchmarks.md gives the figures). :func:`evaluate_batch` evaluates N states per call:
it maps the compiled blocks over N / 64 blocks and hands the numpy arrays over as raw buffers.
"""

from __future__ import annotations

import fcntl
import hashlib
import operator
import os
import shutil
import subprocess
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import cache, lru_cache, reduce
from pathlib import Path

import casadi as ca
import numpy as np
import sympy as sp

from derive.functions import FUNCTIONS, Function, for_target
from derive.model import QUATERNION_MIN_NORM2, Model

__all__ = [
    "BATCH_BLOCK",
    "BUILD_DIR",
    "CFLAGS",
    "CompileError",
    "ModelFunctions",
    "UnsupportedExpressionError",
    "batch",
    "build_functions",
    "build_library",
    "evaluate_batch",
    "find_compiler",
    "functions",
    "load_library",
    "rk4_step",
    "sympy_to_casadi",
]

#: Where compiled libraries are cached: ``<repository>/build/casadi`` (ignored by git, never generated/).
BUILD_DIR = Path(__file__).resolve().parent.parent / "build" / "casadi"
#: Compiler flags; ``-ffp-contract=off`` keeps the compiled arithmetic identical to the SX virtual
#: machine's (no fused multiply-adds), so both paths give the same numbers bit for bit.
CFLAGS = ("-O3", "-fPIC", "-shared", "-ffp-contract=off")
#: Columns per compiled block. Mapping a compiled function column by column pays CasADi's overhead per
#: call, more than f itself costs; a block pays it once per 64 states.
BATCH_BLOCK = 64


class UnsupportedExpressionError(TypeError):
    """A SymPy node the CasADi walker does not translate; the message names the node type."""


class CompileError(RuntimeError):
    """The C compiler was found but failed on CasADi's generated code."""


# -- SymPy -> CasADi --------------------------------------------------------------------------


def _power(base: ca.SX, exponent: sp.Expr, walk: Callable[[sp.Basic], ca.SX]) -> ca.SX:
    """``base ** exponent``: integer powers exactly, +-1/2 as square roots, anything else as pow."""
    if exponent.is_Integer:
        n = int(exponent)
        return base**n if n >= 0 else 1 / base ** (-n)
    if exponent == sp.S.Half:
        return ca.sqrt(base)
    if exponent == -sp.S.Half:
        return 1 / ca.sqrt(base)
    return ca.power(base, walk(exponent))


def _piecewise(pieces: list[tuple[ca.SX, ca.SX]]) -> ca.SX:
    """Nested ``if_else`` from the last piece outwards; no true condition left gives NaN, as SymPy."""
    result = ca.SX(np.nan)
    for value, condition in reversed(pieces):
        result = ca.if_else(condition, value, result)
    return result


def _fold(op: Callable[[ca.SX, ca.SX], ca.SX]) -> Callable[..., ca.SX]:
    return lambda *args: reduce(op, args)


# Node type -> CasADi operation on the already converted arguments.
_OPERATIONS: dict[type, Callable[..., ca.SX]] = {
    sp.Add: _fold(operator.add),
    sp.Mul: _fold(operator.mul),
    sp.sin: ca.sin,
    sp.cos: ca.cos,
    sp.tan: ca.tan,
    sp.Abs: ca.fabs,
    sp.StrictGreaterThan: operator.gt,
    sp.GreaterThan: operator.ge,
    sp.StrictLessThan: operator.lt,
    sp.LessThan: operator.le,
    sp.Equality: ca.eq,
    sp.Unequality: ca.ne,
    sp.And: _fold(ca.logic_and),
    sp.Or: _fold(ca.logic_or),
    sp.Not: ca.logic_not,
}


def _constant(node: sp.Basic) -> ca.SX:
    value = float(node)
    if not np.isfinite(value):
        raise UnsupportedExpressionError(f"cannot convert the non-finite SymPy constant {node} to CasADi")
    return ca.SX(value)


def sympy_to_casadi(exprs: Iterable[sp.Expr], symbols: Mapping[sp.Symbol, ca.SX]) -> list[ca.SX]:
    """Translate SymPy expressions into CasADi ``SX``, node by node, sharing repeated sub-expressions.

    Parameters
    ----------
    exprs : expressions in the symbols of ``symbols`` only.
    symbols : SymPy symbol -> scalar ``SX`` it stands for.

    Returns
    -------
    list of ca.SX
        One scalar ``SX`` per expression.

    Raises
    ------
    UnsupportedExpressionError
        For a node type without a translation (the message names it) or a symbol not in ``symbols``.
    """
    memo: dict[sp.Basic, ca.SX] = dict(symbols)

    def walk(node: sp.Basic) -> ca.SX:  # recursion depth is the tree depth (tens here)
        if node in memo:
            return memo[node]
        if isinstance(node, (sp.Number, sp.NumberSymbol)):
            out = _constant(node)
        elif node is sp.true or node is sp.false:
            out = ca.SX(float(bool(node)))
        elif isinstance(node, sp.Symbol):
            raise UnsupportedExpressionError(f"free symbol {node} is not an input of the CasADi function")
        elif isinstance(node, sp.Pow):
            out = _power(walk(node.base), node.exp, walk)
        elif isinstance(node, sp.Piecewise):
            out = _piecewise([(walk(e), walk(c)) for e, c in node.args])
        elif type(node) in _OPERATIONS:
            out = _OPERATIONS[type(node)](*(walk(a) for a in node.args))
        else:
            raise UnsupportedExpressionError(
                f"cannot convert SymPy node {type(node).__name__} ({node}) to CasADi; "
                f"supported are numbers, symbols, Pow, Piecewise, {', '.join(t.__name__ for t in _OPERATIONS)}"
            )
        memo[node] = out
        return out

    return [walk(sp.sympify(e)) for e in exprs]


# -- the functions of a model -----------------------------------------------------------------


@dataclass(frozen=True)
class ModelFunctions:
    """The CasADi functions of one model, one per declaration with the ``casadi`` target.

    Attributes
    ----------
    name : the model's name, the prefix of every function name.
    single : declared function name -> ``ca.Function`` (``f``, ``jacobians``, ``rk4``, ...).
    blocks : the same functions, each mapped over :data:`BATCH_BLOCK` columns.
    library : the shared library the functions were loaded from; None for ``SX`` functions.
    """

    name: str
    single: dict[str, ca.Function]
    blocks: dict[str, ca.Function]
    library: Path | None = None

    @property
    def compiled(self) -> bool:
        """True when the functions run compiled C (``casadi.external``), False for ``SX``."""
        return self.library is not None

    def __getitem__(self, function: str) -> ca.Function:
        try:
            return self.single[function]
        except KeyError:
            raise KeyError(f"{self.name}: no CasADi function {function!r}; there are {list(self.single)}") from None

    def block(self, function: str) -> ca.Function:
        """The block of ``function``: the function mapped over :data:`BATCH_BLOCK` columns."""
        self[function]  # a clear error for an unknown name
        return self.blocks[function]

    def all(self) -> tuple[ca.Function, ...]:
        """Every function: the declared ones, then their blocks."""
        return tuple(self.single.values()) + tuple(self.blocks.values())


def rk4_step(
    f: Callable[..., ca.SX], x: ca.SX, u: ca.SX, p: ca.SX, dt: ca.SX, unit_quaternion: Sequence[int] = ()
) -> ca.SX:
    """One classical RK4 step with zero-order-hold ``u``; renormalizes the states in ``unit_quaternion``.

    The quaternion's polynomial rotation matrix is a rotation only on ``|q| = 1`` (see
    :func:`derive.frames.rotation_from_quat`), so the step projects it back onto the unit sphere.
    """
    k1 = f(x, u, p)
    k2 = f(x + dt / 2 * k1, u, p)
    k3 = f(x + dt / 2 * k2, u, p)
    k4 = f(x + dt * k3, u, p)
    x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    if not unit_quaternion:
        return x_next
    rows = list(unit_quaternion)
    q = x_next[rows]
    norm2 = ca.dot(q, q)
    # Left unchanged where |q|^2 is at most QUATERNION_MIN_NORM2 (or NaN), as the generated C and Python do.
    scale = ca.if_else(norm2 > QUATERNION_MIN_NORM2, 1 / ca.sqrt(norm2), 1)
    parts = [x_next[i] for i in range(x.shape[0])]
    for j, i in enumerate(rows):
        parts[i] = q[j] * scale
    return ca.vertcat(*parts)


def _symbols(model: Model) -> tuple[ca.SX, ca.SX, ca.SX, dict[sp.Symbol, ca.SX]]:
    x, u, p = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu), ca.SX.sym("p", model.npar)
    table = {}
    for sym_vector, sx_vector in ((model.x, x), (model.u, u), (model.p, p)):
        table.update({s: sx_vector[i] for i, s in enumerate(sym_vector)})
    return x, u, p, table


def _dense_jacobian(expr: ca.SX, wrt: ca.SX) -> ca.SX:
    """``d expr / d wrt`` with its structural zeros stored: callers get plain dense matrices."""
    return ca.densify(ca.jacobian(expr, wrt))


def build_functions(model: Model, functions: tuple[Function, ...] = FUNCTIONS) -> ModelFunctions:
    """The ``SX`` functions of ``model`` for every declaration with the ``casadi`` target (uncached)."""
    x, u, p, table = _symbols(model)
    dt = ca.SX.sym("dt")
    args = {"x": x, "u": u, "p": p, "dt": dt}
    xdot = ca.vertcat(*sympy_to_casadi(model.rhs, table))
    f = ca.Function(f"{model.name}_f", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])
    results: dict[str, list[ca.SX]] = {}
    single = {}
    for fn in for_target("casadi", functions, model):
        if fn.step:
            results[fn.name] = [rk4_step(f, x, u, p, dt, model.unit_quaternion)]
        elif fn.jacobian_of:  # algorithmic differentiation, independent of SymPy's Jacobians
            (of,) = results[fn.jacobian_of]
            results[fn.name] = [_dense_jacobian(of, args[a]) for a in fn.wrt]
        else:
            results[fn.name] = [_dense_matrix(m, table) for m in fn.matrices(model)]
        inputs = [args[a] for a in fn.inputs]
        single[fn.name] = ca.Function(
            f"{model.name}_{fn.name}", inputs, results[fn.name], list(fn.inputs), list(fn.outputs)
        )
    blocks = {n: fn.map(f"{fn.name()}_block{BATCH_BLOCK}", "serial", BATCH_BLOCK, [], []) for n, fn in single.items()}
    return ModelFunctions(model.name, single, blocks)


def _dense_matrix(matrix: sp.MatrixBase, table: dict) -> ca.SX:
    """A SymPy matrix as a dense ``SX`` of the same shape (row-major SymPy, column-major CasADi)."""
    rows, cols = matrix.shape
    entries = sympy_to_casadi(list(matrix), table)
    return ca.densify(ca.reshape(ca.vertcat(*entries), cols, rows).T)


# -- the compiled-library cache ---------------------------------------------------------------


def find_compiler() -> str | None:
    """The C compiler: ``$CC`` if set, else the first of cc, gcc, clang on PATH; None if there is none."""
    candidates = [os.environ["CC"]] if os.environ.get("CC") else ["cc", "gcc", "clang"]
    return next((path for path in map(shutil.which, candidates) if path), None)


def _generated_c(fns: Sequence[ca.Function], stem: str) -> str:
    generator = ca.CodeGenerator(f"{stem}.c", {"with_header": False})
    for fn in fns:
        generator.add(fn)
    return generator.dump()


def _compile(compiler: str, source: Path, library: Path) -> None:
    """Compile ``source`` into ``library`` atomically (a temporary name, then a rename)."""
    partial = library.with_name(f"{library.name}.{os.getpid()}.tmp")
    result = subprocess.run(
        [compiler, *CFLAGS, str(source), "-o", str(partial), "-lm"],
        capture_output=True,
        text=True,
        check=False,
    )
    if result.returncode != 0:
        partial.unlink(missing_ok=True)
        raise CompileError(f"{compiler} failed on {source}:\n{result.stderr}")
    os.replace(partial, library)


def build_library(fns: Sequence[ca.Function], stem: str, build_dir: Path, compiler: str) -> Path:
    """Generate C for ``fns`` and compile it into ``build_dir``, unless a library with its hash exists.

    The file name carries a hash of the C code, the compiler and :data:`CFLAGS`, so a changed model
    gets a new library and an unchanged one is reused without running the compiler.
    """
    code = _generated_c(fns, stem)
    digest = hashlib.sha256("\n".join([code, compiler, *CFLAGS]).encode()).hexdigest()[:16]
    library = build_dir / f"{stem}_{digest}.so"
    if library.exists():
        return library
    build_dir.mkdir(parents=True, exist_ok=True)
    # One process compiles, others that need the same library at once wait for it (a lock on a file
    # beside it) instead of compiling it again; the source under a name of this process's own.
    with open(library.with_suffix(".lock"), "w", encoding="utf-8") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not library.exists():
            source = library.with_name(f"{library.stem}.{os.getpid()}.c")
            source.write_text(code, encoding="utf-8")
            _compile(compiler, source, library)
            os.replace(source, library.with_suffix(".c"))
    return library


def load_library(sx: ModelFunctions, library: Path) -> ModelFunctions:
    """The same functions, loaded from ``library`` with ``casadi.external``."""
    load = lambda fn: ca.external(fn.name(), str(library))
    single = {n: load(fn) for n, fn in sx.single.items()}
    blocks = {n: load(fn) for n, fn in sx.blocks.items()}
    return ModelFunctions(sx.name, single, blocks, library)


@cache
def _warn_no_compiler() -> None:
    """Say once per process that the compiled path is not available."""
    warnings.warn(
        "no C compiler found ($CC, cc, gcc, clang): CasADi model functions run in the SX virtual machine",
        RuntimeWarning,
        stacklevel=4,
    )


@cache
def functions(model: Model, *, compiled: bool = True) -> ModelFunctions:
    """The CasADi functions of ``model``, built once per process and model.

    Parameters
    ----------
    model : any ``Model`` (a built-in one from :func:`derive.physics.build_model`, or an extended one).
    compiled : load compiled C from :data:`BUILD_DIR` (built there on first use); falls back to
        the ``SX`` functions, with one warning per process, when there is no C compiler.
    """
    if not compiled:
        return build_functions(model)
    sx = functions(model, compiled=False)
    compiler = find_compiler()
    if compiler is None:
        _warn_no_compiler()
        return sx
    try:
        return load_library(sx, build_library(sx.all(), model.name, BUILD_DIR, compiler))
    except (OSError, CompileError) as exc:  # an unwritable build folder, a broken compiler
        warnings.warn(
            f"{model.name}: could not build or load the compiled CasADi functions ({exc}); using the SX functions",
            RuntimeWarning,
            stacklevel=2,
        )
        return sx


# -- many states per call ---------------------------------------------------------------------


@lru_cache(maxsize=256)  # bounded: callers may use many different N
def batch(model: Model, function: str, n: int, *, compiled: bool = True) -> ca.Function:
    """``functions(model)[function]`` over ``n`` stacked columns (x: NX x n, u: NU x n, p: NP x n, dt: 1 x n).

    A multiple of :data:`BATCH_BLOCK` maps the block; any other ``n`` maps the single function.
    """
    fns = functions(model, compiled=compiled)
    if n % BATCH_BLOCK == 0:
        return fns.block(function).map(n // BATCH_BLOCK)
    return fns[function].map(n)


@cache
def _shapes(model: Model, function: str, compiled: bool) -> tuple[tuple[int, ...], tuple[tuple[int, int], ...]]:
    """Rows of each input and (rows, cols) of each output of one point, asked of CasADi once."""
    fn = functions(model, compiled=compiled)[function]
    return tuple(fn.size1_in(i) for i in range(fn.n_in())), tuple(fn.size_out(i) for i in range(fn.n_out()))


def _stacked(a: np.ndarray, n: int, padded: int) -> np.ndarray:
    """The columns of ``a`` as C-order rows, which is CasADi's column-major stack of columns.

    One column is repeated for every point; columns past ``n`` repeat the last (their results
    are dropped).
    """
    out = np.empty((padded, a.shape[0]))
    out[:n] = a.T
    out[n:] = a[:, -1]
    return out


def _unpack(flat: np.ndarray, rows: int, cols: int, n: int) -> np.ndarray:
    """The first ``n`` points of one dense output -> ROWS x n (vectors) or n x ROWS x COLS (matrices)."""
    points = flat.reshape(-1, cols, rows)[:n].transpose(0, 2, 1)  # each point is column-major
    return points[:, :, 0].T if cols == 1 else points


def evaluate_batch(
    model: Model, function: str, *args: np.ndarray | float, compiled: bool = True
) -> list[np.ndarray]:
    """Evaluate ``functions(model)[function]`` at N points in one call, without CasADi's numpy conversion.

    The inputs are copied once into column stacks padded to a multiple of :data:`BATCH_BLOCK` (for
    N of at least one block) and handed to the mapped function as raw buffers
    (``Function.buffer``); CasADi converting numpy arguments would cost far more than evaluating
    these models (docs/benchmarks.md).

    Parameters
    ----------
    model : the model.
    function : the name of a declared function with the ``casadi`` target (``f``, ``jacobians``,
        ``rk4``, ``rk4_jacobians``).
    *args : the function's inputs with N columns (x: NX x N, u: NU x N, p: NP x N, dt: N values);
        an input given once (one column, or a scalar dt) is used for every point.
    compiled : use the compiled library (see :func:`functions`) or the ``SX`` functions.

    Returns
    -------
    list of numpy.ndarray
        Vector outputs as ROWS x N arrays (like the inputs); matrix outputs as N x ROWS x COLS.
    """
    rows_in, sizes_out = _shapes(model, function, compiled)
    name = f"{model.name}_{function}"
    arrays = [np.asarray(a, dtype=float).reshape(rows, -1) for rows, a in zip(rows_in, args, strict=True)]
    n = max(a.shape[1] for a in arrays)
    if n == 0:
        raise ValueError(f"{name}: no points to evaluate")
    wrong = [i for i, a in enumerate(arrays) if a.shape[1] not in (1, n)]
    if wrong:
        raise ValueError(f"{name}: input(s) {wrong} must have {n} columns (or one, shared by all)")
    padded = n if n < BATCH_BLOCK else -(-n // BATCH_BLOCK) * BATCH_BLOCK
    fn = batch(model, function, padded, compiled=compiled)
    inputs = [_stacked(a, n, padded) for a in arrays]
    outputs = [np.empty(padded * rows * cols) for rows, cols in sizes_out]
    buffer, evaluate = fn.buffer()
    for i, a in enumerate(inputs):
        buffer.set_arg(i, memoryview(a))
    for i, out in enumerate(outputs):
        buffer.set_res(i, memoryview(out))
    evaluate()
    return [_unpack(out, rows, cols, n) for out, (rows, cols) in zip(outputs, sizes_out)]
