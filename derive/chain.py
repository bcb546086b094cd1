"""The RK4 step's Jacobians, A_d = dx_next/dx and B_d = dx_next/du, written out on structural non-zeros.

The chain rule through the four stages of ``rk4`` (u and p held): at the stage point xt = x + h k,

    dk = d k / d(x, u) = A(xt) M + [0  B(xt)],   M = d xt / d(x, u) = [I  0] + h dk_previous,

so ``dk_s = [A_s  B_s] + h_s A_s dk_(s-1)`` with h = dt/2, dt/2, dt for stages 2, 3, 4, and
``[A_d  B_d] = [I  0] + dt/6 (dk_1 + 2 dk_2 + 2 dk_3 + dk_4)``. The sparsity of A and B is known
when the code is generated (SymPy's Jacobians), and so is that of every dk_s: the products run only
over entries that can be non-zero, as straight-line statements without loops or zero reads (which a
static analyser also follows without unrolling). For table6_plus, the 47 non-zeros of [A  B] (41 of
them varying, 6 constant ones) give 106 entries of [A_d  B_d] out of 192 that can be non-zero, and
1478 operations for the chain rule, against 13824 for three dense products.

:func:`chain` decides the statements; :func:`spell` prints them for a language, given how it writes
a number and an entry of A_d (``A_d[15]`` in C, ``A_d[1][3]`` in Python): products of a number 1
drop the factor, numbers fold. Each stage evaluates ``f`` and the varying entries of [A  B], in that
order (:func:`nonzeros`), into ``xdot`` and ``J``. The quaternion's renormalization and its
derivative stay in the templates, beside the step's own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import sympy as sp

from derive.functions import by_name
from derive.model import Model

__all__ = ["Chain", "Spelled", "chain", "entry", "nonzeros", "spell"]

#: The step lengths of stages 2, 3 and 4 (stage 1 is at x itself), and each stage's weight in the sum.
STAGE_STEPS = ("half_dt", "half_dt", "dt")
WEIGHTS = (1, 2, 2, 1)


@cache
def _jacobian(model: Model) -> sp.ImmutableMatrix:
    """[A  B], from the declared Jacobians."""
    a, b = by_name("jacobians").matrices(model)
    return sp.ImmutableMatrix(a.row_join(b))


def nonzeros(model: Model) -> tuple[tuple[int, int], ...]:
    """The entries (row, column) of [A  B] = d f / d(x, u) that vary, row by row: the entries of J.
    Constant entries (a position's derivative by its velocity, 1) enter the chain as numbers."""
    jac = _jacobian(model)
    return tuple((i, c) for i in range(jac.rows) for c in range(jac.cols) if not jac[i, c].is_number)


def entry(nx: int, nu: int, row: int, col: int, arrays: tuple[str, str] = ("A_d", "B_d")) -> tuple[str, int]:
    """(array, flat row-major index) of column ``col`` of a row of [A  B]-shaped matrices (``arrays``
    names the NX x NX and NX x NU parts)."""
    return (arrays[0], row * nx + col) if col < nx else (arrays[1], row * nu + col - nx)


#: An operand of the statements: a number, or the text of a value the code holds (``J[3]``, a local).
Operand = float | str
#: One entry's value at a stage: its own entry of [A  B] (None if zero), the stage's step symbol and
#: the products (factor, previous value) that step multiplies.
Value = tuple[Operand | None, str, tuple[tuple[Operand, Operand], ...]]


@dataclass(frozen=True)
class Chain:
    """The statements of the step's Jacobians, stage by stage, in no language yet.

    ``locals`` holds, per stage, (name, value) for each entry of dk_s that can be non-zero and is not
    a number (``d<s>_<row>_<col>``), in terms of ``J[k]`` (the stage's varying entries of [A  B]),
    the previous stage's values and ``half_dt`` or ``dt``. ``writes`` holds, per stage, for each such
    entry of [A_d  B_d]: (array, flat row-major index, its dk value, the weight, whether the entry
    holds a partial sum already, whether this write completes it: [I 0] + sixth_dt (sum), whether it
    is on A_d's diagonal). ``rest``
    holds the entries no stage reaches: (array, index, 0 or 1 on A_d's diagonal).
    :func:`spell` prints the statements in a language.
    """

    nx: int
    nu: int
    locals: tuple[tuple[tuple[str, Value], ...], ...]
    writes: tuple[tuple[tuple[str, int, Operand, int, bool, bool, bool], ...], ...]
    rest: tuple[tuple[str, int, int], ...]


@cache
def chain(model: Model) -> Chain:
    """The chain rule of ``rk4``'s Jacobians for ``model`` on the structural non-zeros."""
    nx, nu = model.nx, model.nu
    jac = _jacobian(model)
    own: dict[tuple[int, int], Operand] = {
        (i, c): float(jac[i, c]) for i in range(nx) for c in range(nx + nu) if jac[i, c].is_number and jac[i, c] != 0
    }
    own.update({rc: f"J[{k}]" for k, rc in enumerate(nonzeros(model))})
    rows_of_a: dict[int, list[int]] = {}
    for i, c in sorted(own):
        if c < nx:
            rows_of_a.setdefault(i, []).append(c)
    previous: dict[tuple[int, int], Operand] = {}
    written: set[tuple[int, int]] = set()
    all_locals, all_writes = [], []
    for s in range(1, 5):
        step = STAGE_STEPS[s - 2] if s > 1 else ""
        values: dict[tuple[int, int], Value] = {}
        # Column by column: column c of dk_s needs only column c of dk_(s-1), so each previous value
        # dies once its column is done.
        for c in range(nx + nu):
            for i in range(nx):
                terms = tuple((own[i, j], previous[j, c]) for j in rows_of_a.get(i, ()) if (j, c) in previous)
                if terms or (i, c) in own:
                    values[i, c] = (own.get((i, c)), step, terms)
        # a value that is a number (stage 1's 1 for a position's velocity) is used as that number
        names: dict[tuple[int, int], Operand] = {
            rc: v[0] if not v[2] and isinstance(v[0], float) else f"d{s}_{rc[0]}_{rc[1]}" for rc, v in values.items()
        }
        all_locals.append(tuple((names[rc], v) for rc, v in values.items() if isinstance(names[rc], str)))
        all_writes.append(tuple(
            (*entry(nx, nu, *rc), names[rc], WEIGHTS[s - 1], rc in written, s == 4, rc[0] == rc[1]) for rc in values
        ))  # fmt: skip
        written.update(values)
        previous = names
    # Entries never reached (the pattern of dk_4 holds those of every stage): 1 on A_d's diagonal, else 0.
    rest = tuple(
        (*entry(nx, nu, i, c), int(i == c)) for i in range(nx) for c in range(nx + nu) if (i, c) not in written
    )
    return Chain(nx, nu, tuple(all_locals), tuple(all_writes), rest)


@dataclass(frozen=True)
class Spelled:
    """The statements in one language: per stage the locals (name, expression) and the assignments
    (array, index, expression); the entries no stage reaches (array, index, literal); the operation count."""

    locals: tuple[tuple[tuple[str, str], ...], ...]
    writes: tuple[tuple[tuple[str, int, str], ...], ...]
    rest: tuple[tuple[str, int, str], ...]
    ops: int


def spell(steps: Chain, literal: Callable[[float], str], element: Callable[[str, int], str]) -> Spelled:
    """``steps`` printed with ``literal`` (a number as the language writes it) and ``element`` (an
    entry of A_d or B_d, read back where an entry adds to its partial sum)."""
    ops = 0
    literal = cache(literal)

    def operand(v: Operand) -> str:
        return literal(v) if isinstance(v, float) else v

    def total(parts: list[str]) -> str:
        """A sum of printed terms, ``a - b`` rather than ``a + -b``."""
        nonlocal ops
        ops += len(parts) - 1
        return parts[0] + "".join(f" - {p[1:]}" if p.startswith("-") else f" + {p}" for p in parts[1:])

    def product(a: Operand, b: Operand) -> Operand:
        nonlocal ops
        if isinstance(a, float) and isinstance(b, float):
            return a * b
        if isinstance(b, float):
            a, b = b, a
        if isinstance(a, float):
            if a in (1.0, -1.0):
                return b if a == 1.0 else f"-{b}"
            a = literal(a)
        ops += 1
        return f"{a}*{b}"

    def value(v: Value) -> str:
        nonlocal ops
        mine, step, terms = v
        products = [product(f, d) for f, d in terms]
        number = sum(p for p in products if isinstance(p, float))
        parts = [p for p in products if isinstance(p, str)] + ([literal(number)] if number else [])
        pieces = [] if mine is None else [operand(mine)]
        if parts:
            ops += 1
            if len(parts) == 1 and parts[0].startswith("-"):
                pieces.append(f"-{step}*{parts[0][1:]}")
            else:
                pieces.append(f"{step}*({total(parts)})" if len(parts) > 1 else f"{step}*{parts[0]}")
        return total(pieces) if pieces else literal(0.0)

    def write(array: str, index: int, d: Operand, weight: int, partial: bool, last: bool, diagonal: bool) -> str:
        nonlocal ops
        term = operand(d) if weight == 1 else product(float(weight), d)
        term = term if isinstance(term, str) else literal(term)
        if partial:
            term = total([element(array, index), term])
        if not last:
            return term
        ops += 1 + diagonal
        scaled = f"sixth_dt*({term})" if partial or " " in term else f"sixth_dt*{term}"
        return f"{scaled} + {literal(1.0)}" if diagonal else scaled

    locals_ = tuple(tuple((name, value(v)) for name, v in stage) for stage in steps.locals)
    writes = tuple(tuple((w[0], w[1], write(*w)) for w in stage) for stage in steps.writes)
    rest = tuple((a, i, literal(float(v))) for a, i, v in steps.rest)
    return Spelled(locals_, writes, rest, ops)
