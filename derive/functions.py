"""Every generated function declared once: name, arguments, outputs and their shapes, docs, targets.

The printers, the code generator, the templates, the CasADi backend, the test reference and the
benchmarks all read :data:`FUNCTIONS`. Adding a function is one :class:`Function` entry plus the
expressions it evaluates; nothing else names it.

Two kinds of function exist:

* an *expression* function evaluates SymPy matrices of the ``Model`` (``expressions``), one per
  output, row-major;
* a *step* function (``rk4``) is one classical Runge-Kutta step of the state derivative ``f``; each
  backend writes its own stage loop around ``f`` (the C double build hoists the terms of u and p).

A function may also be the Jacobian of another (``jacobian_of``): its outputs are that function's
derivatives with respect to x and u (or the arrays ``wrt`` names: p for the parameter Jacobians). The printers evaluate its ``expressions`` (SymPy's symbolic
Jacobians); CasADi differentiates the other function algorithmically, so the two backends reach
the Jacobians independently.

The step's Jacobians (``step_jacobians``: ``rk4_jacobians``, and ``rk4_and_jacobians`` with the step
itself) have no expressions either: the generated C and Python apply the chain rule through the four
stages on the structural non-zeros (:mod:`derive.chain`), and CasADi differentiates its ``rk4``
algorithmically.

Shapes are written with the ``Model``'s dimension names (``NX``, ``NU``, ``NP``, ``NROTORS``, ``NY``),
the counts of A's and B's structural non-zeros (``A_NNZ``, ``B_NNZ``: :data:`NNZ`) or plain numbers;
:func:`dim` resolves one for a model.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import sympy as sp

from derive.model import Model

__all__ = [
    "ARRAYS",
    "FUNCTIONS",
    "NNZ",
    "TARGETS",
    "Array",
    "Function",
    "by_name",
    "dim",
    "dims",
    "for_target",
    "jacobian_pattern",
]

#: Where a function can be generated: C in double and float, scalar Python, numpy batch, CasADi.
TARGETS = ("c_double", "c_float", "python", "numpy", "casadi")


@dataclass(frozen=True)
class Array:
    """A named argument or result: ``shape`` is () for a scalar, (n,) for a vector, (rows, cols)."""

    name: str
    shape: tuple[str | int, ...]
    description: str

    def sizes(self, model: Model) -> tuple[int, ...]:
        """The shape in numbers for ``model``."""
        return tuple(dim(model, s) if isinstance(s, str) else s for s in self.shape)

    def size(self, model: Model) -> int:
        """The number of entries (1 for a scalar)."""
        n = 1
        for s in self.sizes(model):
            n *= s
        return n


def dims(model: Model) -> dict[str, int]:
    """The model's dimensions a shape may use, with their values for ``model`` (the counts of
    structural non-zeros, ``A_NNZ`` and ``B_NNZ``, are :func:`dim`'s, from the Jacobians)."""
    return {"NX": model.nx, "NU": model.nu, "NP": model.npar, "NROTORS": model.nrotors, "NY": model.ny}


#: The dimensions that count an output's structural non-zeros, and the dense output they belong to.
NNZ = {"A_NNZ": "A", "B_NNZ": "B"}


def dim(model: Model, name: str) -> int:
    """One dimension by name: :func:`dims`'s, or the length of a :func:`jacobian_pattern`."""
    if name in NNZ:
        return len(jacobian_pattern(model)[NNZ[name]])
    return dims(model)[name]


_x = Array("x", ("NX",), "state")
_u = Array("u", ("NU",), "rotor speeds (rad/s)")
_p = Array("p", ("NP",), "parameters")
_U = Array("U", (4,), "generalized inputs [U1 thrust (N), U2 roll (N), U3 pitch (N), U4 yaw torque (N m)]")
_dt = Array("dt", (), "step length (s)")

#: Every argument and result array, by name.
ARRAYS = {
    a.name: a
    for a in (
        _x, _u, _p, _U, _dt,
        Array("xdot", ("NX",), "state derivative"),
        Array("A", ("NX", "NX"), "df/dx, row-major"),
        Array("B", ("NX", "NU"), "df/du, row-major"),
        Array("x_next", ("NX",), "state after one step"),
        Array("A_d", ("NX", "NX"), "dx_next/dx"),
        Array("B_d", ("NX", "NU"), "dx_next/du"),
        Array("omega_sq", ("NROTORS",), "squared rotor speeds (rad^2/s^2)"),
        Array("y", ("NY",), "outputs (sensor readings)"),
        Array("C", ("NY", "NX"), "dh/dx, row-major"),
        Array("D", ("NY", "NU"), "dh/du, row-major"),
        Array("F_p", ("NX", "NP"), "df/dp, row-major"),
        Array("A_nz", ("A_NNZ",), "the structural non-zeros of A, at the row-major indices of jacobian_pattern"),
        Array("B_nz", ("B_NNZ",), "the structural non-zeros of B, at the row-major indices of jacobian_pattern"),
        Array("H_p", ("NY", "NP"), "dh/dp, row-major"),
        Array("E", (6, "NROTORS"), "rotor effectiveness [Fx, Fy, Fz, Mx, My, Mz] (body FRD) per unit Omega_i^2, row-major"),
    )
}  # fmt: skip

Expressions = Callable[[Model], tuple[sp.MatrixBase, ...]]


@dataclass(frozen=True)
class Function:
    """One generated function ``<model>_<name>(inputs..., outputs...)``.

    Attributes
    ----------
    name : the function's name after the model prefix.
    inputs, outputs : argument and result arrays, in call order (names from :data:`ARRAYS`).
    doc : the one-line doc of the C prototype; ``{MODEL}`` stands for the upper-case model name.
    python_doc : the docstring of the generated Python function (shapes as Python sees them).
    numpy_doc : the numpy batch module's docstring where it differs from ``python_doc``.
    targets : the subset of :data:`TARGETS` that get this function.
    expressions : the model's matrices, one per output.
    step : one RK4 step of ``f`` with u held (the stage loop is each backend's; no expressions).
    step_jacobians : the Jacobians A_d, B_d of that step (the last two outputs; an x_next before them
        is the step itself), by the chain rule through the stages (no expressions).
    jacobian_of : the function whose Jacobians the outputs are, if any.
    wrt : the input arrays those Jacobians are taken with respect to, one output each.
    """

    name: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    doc: str
    python_doc: str
    targets: frozenset[str]
    expressions: Expressions | None = None
    step: bool = False
    step_jacobians: bool = False
    jacobian_of: str = ""
    wrt: tuple[str, ...] = ("x", "u")
    numpy_doc: str = ""
    arrays: tuple[Array, ...] = ()
    applies: Callable[[Model], bool] = lambda model: True

    def __post_init__(self) -> None:
        known = {**ARRAYS, **{a.name: a for a in self.arrays}}
        unknown = [a for a in self.inputs + self.outputs if a not in known]
        if unknown:
            raise ValueError(f"function {self.name!r}: unknown arrays {unknown}; declared are {list(known)}")
        if not set(self.targets) <= set(TARGETS):
            raise ValueError(f"function {self.name!r}: unknown targets {sorted(set(self.targets) - set(TARGETS))}")
        if self.step and (self.expressions is not None or self.jacobian_of):
            raise ValueError(f"function {self.name!r}: a step has no expressions and is no Jacobian")
        if not self.step and self.expressions is None and not self.jacobian_of and not self.step_jacobians:
            raise ValueError(f"function {self.name!r}: give expressions, step=True, step_jacobians=True or jacobian_of")
        if self.step_jacobians and (self.step or self.expressions is not None or self.outputs[-2:] != ("A_d", "B_d")):
            raise ValueError(f"function {self.name!r}: step Jacobians end with outputs A_d, B_d and have no expressions")
        if self.jacobian_of and len(self.outputs) != len(self.wrt):
            raise ValueError(f"function {self.name!r}: a Jacobian has one output per array of wrt {self.wrt}")

    def array(self, name: str) -> Array:
        """The declaration of one of this function's arrays."""
        return next((a for a in self.arrays if a.name == name), None) or ARRAYS[name]

    def input_arrays(self) -> tuple[Array, ...]:
        return tuple(self.array(a) for a in self.inputs)

    def output_arrays(self) -> tuple[Array, ...]:
        return tuple(self.array(a) for a in self.outputs)

    def matrices(self, model: Model) -> tuple[sp.ImmutableMatrix, ...]:
        """The output matrices of an expression function, shapes checked against the declaration."""
        if self.expressions is None:
            raise ValueError(f"{self.name} has no expressions of its own (a step, or CasADi's Jacobian only)")
        mats = tuple(sp.ImmutableMatrix(m) for m in self.expressions(model))
        for array, m in zip(self.output_arrays(), mats, strict=True):
            rows, cols = (array.sizes(model) + (1,))[:2]
            if m.shape != (rows, cols):
                raise ValueError(f"{model.name}_{self.name}: {array.name} has shape {m.shape}, declared {(rows, cols)}")
        return mats


# The symbolic Jacobians are cached per model: several functions and every printer ask for them.
@cache
def _jacobians(model: Model) -> tuple[sp.MatrixBase, ...]:
    return sp.ImmutableMatrix(model.rhs.jacobian(model.x)), sp.ImmutableMatrix(model.rhs.jacobian(model.u))


@cache
def jacobian_pattern(model: Model) -> dict[str, tuple[int, ...]]:
    """The structural non-zeros of A = df/dx and B = df/du: for each, the row-major flat indices of
    the entries that are not identically zero in SymPy's Jacobians (every other entry is 0 at every
    point), in increasing order: the order of the outputs sized by :data:`NNZ`."""
    A, B = _jacobians(model)
    pattern = {name: tuple(i for i, e in enumerate(m) if e != 0) for name, m in (("A", A), ("B", B))}
    empty = [name for name, index in pattern.items() if not index]
    if empty:  # a zero-length C array is not C99
        raise ValueError(f"model {model.name!r}: {' and '.join(empty)} has no structural non-zero")
    return pattern


@cache
def _sparse_jacobians(model: Model) -> tuple[sp.MatrixBase, ...]:
    pattern = jacobian_pattern(model)
    return tuple(
        sp.ImmutableMatrix([m[i] for i in pattern[name]]) for name, m in zip(("A", "B"), _jacobians(model), strict=True)
    )


@cache
def _parameter_jacobian(model: Model) -> tuple[sp.MatrixBase, ...]:
    return (sp.ImmutableMatrix(model.rhs.jacobian(model.p)),)


@cache
def _output_parameter_jacobian(model: Model) -> tuple[sp.MatrixBase, ...]:
    return (sp.ImmutableMatrix(model.outputs_eq.jacobian(model.p)),)


def _allocation(model: Model) -> tuple[sp.MatrixBase, ...]:
    return (model.allocation * sp.Matrix([q.symbol for q in model.generalized]),)


@cache
def _output_jacobians(model: Model) -> tuple[sp.MatrixBase, ...]:
    return sp.ImmutableMatrix(model.outputs_eq.jacobian(model.x)), sp.ImmutableMatrix(model.outputs_eq.jacobian(model.u))


def _has_effectiveness(model: Model) -> bool:
    return model.effectiveness is not None


def _commands_rotor_speeds(model: Model) -> bool:
    return model.rotor_commands is not None


def _has_outputs(model: Model) -> bool:
    return model.ny > 0


_ALL = frozenset(TARGETS)
_GENERATED = frozenset(("c_double", "c_float", "python", "numpy"))
_PARAMETER_JACOBIAN_TARGETS = frozenset(("c_double", "casadi"))
#: The step's Jacobians: C and Python print one chain rule (derive/chain.py); CasADi differentiates
#: its rk4. The fused step and Jacobians is C and Python only (in CasADi it would double every model's
#: compiled library for no new check).
_STEP_JACOBIAN_TARGETS = frozenset(("c_double", "c_float", "python", "casadi"))

#: The generated functions, in the order they appear in every file.
FUNCTIONS: tuple[Function, ...] = (
    Function(
        "f", ("x", "u", "p"), ("xdot",),
        doc="State derivative: xdot[{MODEL}_NX] = f(x, u, p).",
        python_doc="State derivative xdot = f(x, u, p), NX values.",
        targets=_ALL, expressions=lambda m: (m.rhs,),
    ),
    Function(
        "jacobians", ("x", "u", "p"), ("A", "B"),
        doc="A = df/dx ({MODEL}_NX x {MODEL}_NX) and B = df/du ({MODEL}_NX x {MODEL}_NU), row-major; every entry written.",
        python_doc="A = df/dx (NX rows of NX) and B = df/du (NX rows of NU).",
        targets=_ALL, expressions=_jacobians, jacobian_of="f",
    ),
    Function(
        "f_and_jacobians", ("x", "u", "p"), ("xdot", "A", "B"),
        doc="f, A and B in one pass, sharing trigonometry and subexpressions.",
        python_doc="xdot, A and B in one pass, sharing subexpressions.",
        targets=_GENERATED, expressions=lambda m: (m.rhs, *_jacobians(m)),
    ),
    Function(
        "jacobians_sparse", ("x", "u", "p"), ("A_nz", "B_nz"),
        doc=(
            "The structural non-zeros of A and B only (an EKF's or MPC's sparse Jacobians): A[index[k]] = A_nz[k] "
            "for k < {MODEL}_A_NNZ, with const uint16_t index[] = {MODEL}_A_NZ_INDEX; B likewise; every other entry is 0."
        ),
        python_doc="The structural non-zeros of A and B: A_nz[k] is A's flat row-major entry A_NZ_INDEX[k], B_nz likewise.",
        numpy_doc="The structural non-zeros of A and B for every column of x: A_nz (A_NNZ, N) at A_NZ_INDEX, B_nz likewise.",
        targets=_GENERATED, expressions=_sparse_jacobians,
    ),
    Function(
        "rk4", ("x", "u", "p", "dt"), ("x_next",),
        doc="One classical Runge-Kutta (RK4) step of length dt (s) with u held: x_next = x(t + dt).",
        python_doc="One classical Runge-Kutta step of length dt (s) with u held; returns x(t + dt).",
        numpy_doc="One RK4 step of length dt (s) for every column of x; returns x(t + dt), shape of x.",
        targets=_ALL, step=True,
    ),
    Function(
        "rk4_and_jacobians", ("x", "u", "p", "dt"), ("x_next", "A_d", "B_d"),
        doc="One RK4 step and its Jacobians in one pass: x_next as rk4 gives it (to rounding), A_d and B_d as rk4_jacobians.",
        python_doc="One RK4 step and its Jacobians in one pass: (x_next, A_d, B_d).",
        targets=_STEP_JACOBIAN_TARGETS - {"casadi"}, step_jacobians=True,
    ),
    Function(
        "rk4_jacobians", ("x", "u", "p", "dt"), ("A_d", "B_d"),
        doc=(
            "Jacobians of one RK4 step: A_d = dx_next/dx ({MODEL}_NX x {MODEL}_NX), B_d = dx_next/du "
            "({MODEL}_NX x {MODEL}_NU), row-major (an EKF's prediction)."
        ),
        python_doc="Jacobians of one RK4 step: A_d = dx_next/dx (NX rows of NX), B_d = dx_next/du (NX rows of NU).",
        targets=_STEP_JACOBIAN_TARGETS, jacobian_of="rk4", step_jacobians=True,
    ),
    Function(
        "mixer", ("u", "p"), ("U",),
        doc="U[4] = [thrust U1 (N), roll U2 (N), pitch U3 (N), yaw torque U4 (N m)] from rotor speeds u (rad/s).",
        python_doc="[U1 thrust (N), U2 roll (N), U3 pitch (N), U4 yaw torque (N m)] from rotor speeds u (rad/s).",
        targets=_GENERATED, expressions=lambda m: (m.commanded_generalized_inputs,),
        applies=_commands_rotor_speeds,
    ),
    Function(
        "allocate", ("U", "p"), ("omega_sq",),
        doc=(
            "Inverse mixer: squared rotor speeds omega_sq[{MODEL}_NROTORS] (rad^2/s^2) that produce U[4]. "
            "Negative entries mean U is out of reach; clamp before taking square roots."
        ),
        python_doc="Squared rotor speeds (rad^2/s^2) producing U = [U1..U4]; negative means out of reach.",
        targets=_GENERATED, expressions=_allocation, applies=_commands_rotor_speeds,
    ),
    Function(
        "effectiveness", ("p",), ("E",),
        doc=(
            "E[6 * {MODEL}_NROTORS]: the rotors' body force and moment [Fx, Fy, Fz, Mx, My, Mz] (N, N m; FRD) "
            "per unit squared rotor speed, row-major: F_k = sum_i E[k * {MODEL}_NROTORS + i] Omega_i^2."
        ),
        python_doc="The rotors' [Fx, Fy, Fz, Mx, My, Mz] (N, N m; body FRD) per unit Omega_i^2: 6 rows of NROTORS.",
        numpy_doc="The effectiveness for every column of p: shape (6, NROTORS, N).",
        targets=_ALL, expressions=lambda m: (m.effectiveness,), applies=_has_effectiveness,
    ),
    Function(
        "h", ("x", "u", "p"), ("y",),
        doc="Outputs (sensor readings): y[{MODEL}_NY] = h(x, u, p).",
        python_doc="Outputs (sensor readings) y = h(x, u, p), NY values.",
        targets=_ALL, expressions=lambda m: (m.outputs_eq,), applies=_has_outputs,
    ),
    Function(
        "output_jacobians", ("x", "u", "p"), ("C", "D"),
        doc="C = dh/dx ({MODEL}_NY x {MODEL}_NX) and D = dh/du ({MODEL}_NY x {MODEL}_NU), row-major; every entry written.",
        python_doc="C = dh/dx (NY rows of NX) and D = dh/du (NY rows of NU).",
        targets=_ALL, expressions=_output_jacobians, jacobian_of="h", applies=_has_outputs,
    ),
    # For parameter estimation (an EKF with p in its state) and the FMU's directional derivatives
    # with respect to parameters; double C only, where the FMU needs them.
    Function(
        "parameter_jacobian", ("x", "u", "p"), ("F_p",),
        doc="F_p = df/dp ({MODEL}_NX x {MODEL}_NP), row-major; every entry written.",
        python_doc="F_p = df/dp (NX rows of NP).",
        targets=_PARAMETER_JACOBIAN_TARGETS, expressions=_parameter_jacobian, jacobian_of="f", wrt=("p",),
    ),
    Function(
        "output_parameter_jacobian", ("x", "u", "p"), ("H_p",),
        doc="H_p = dh/dp ({MODEL}_NY x {MODEL}_NP), row-major; every entry written.",
        python_doc="H_p = dh/dp (NY rows of NP).",
        targets=_PARAMETER_JACOBIAN_TARGETS, expressions=_output_parameter_jacobian, jacobian_of="h", wrt=("p",),
        applies=_has_outputs,
    ),
)  # fmt: skip


def for_target(
    target: str, functions: tuple[Function, ...] = FUNCTIONS, model: Model | None = None
) -> tuple[Function, ...]:
    """The functions generated for ``target`` (one of :data:`TARGETS`), in declaration order; with
    ``model``, only those the model has (see :attr:`Function.applies`)."""
    if target not in TARGETS:
        raise ValueError(f"unknown target {target!r}; choose from {TARGETS}")
    return tuple(fn for fn in functions if target in fn.targets and (model is None or fn.applies(model)))


def by_name(name: str, functions: tuple[Function, ...] = FUNCTIONS) -> Function:
    """The declaration of ``name``."""
    for fn in functions:
        if fn.name == name:
            return fn
    raise KeyError(f"no generated function {name!r}; declared are {[fn.name for fn in functions]}")
