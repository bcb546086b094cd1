"""Context builders for the C and Python targets, and the list of files each model produces.

Each builder takes one ``Model``, the declared functions (:mod:`derive.functions`) and the default
airframe, asks the printer for everything one file needs in one call, and arranges the result into
the plain data a template lays out. The shape of the code (signatures, zero-fill loops, the RK4
stage structure) lives in the template macros (``templates/c/macros.j2``,
``templates/python/macros.j2``); the decisions (precision, hoisting, which arrays are cleared in
a loop) are made here.
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass

from derive import render
from derive.airframes import Airframe
from derive.functions import FUNCTIONS, NNZ, Array, Function, by_name, for_target, jacobian_pattern
from derive.model import Model, short_number
from derive.printing import (
    Printed,
    PrintedChain,
    PrintedFile,
    PrintedStep,
    load_order,
    print_c,
    print_c_number,
    print_python,
    python_entry,
)  # fmt: skip

__all__ = ["C_TARGETS", "CTarget", "build_fragments", "c_outputs", "python_outputs"]


@dataclass(frozen=True)
class CTarget:
    """One C precision and the decisions made for it.

    ``hoist_step``: the RK4 step computes the terms of u and p once, outside its four stages (which
    it writes out, each in a block of its own, rather than calling a stage function), and
    the sines and cosines of the angles once, at x, carrying them to the other stage points by
    angle addition (:data:`NEAR_ANGLE`), with the stage updates written out entry by entry (gcc
    keeps the loops at -O2, and the arrays in memory); measured faster on hosts. ``small_step`` and
    ``zero_fill_loop`` apply when the file is compiled for size (``__OPTIMIZE_SIZE__``, which gcc
    and clang define at -Os and -Oz), and keep table6_plus's float f + jacobians + rk4 under 2 KiB
    on a Cortex-M4F at -Os: the step calls f four times instead, and arrays with more than
    :data:`_ZERO_FILL_MIN` structural zeros are cleared in a loop first. At every other level, and
    always without them, every entry is stored once, in index order with the zeros among the
    non-zeros (faster on hosts, docs/benchmarks.md: gcc turns a loop into memset or ``rep stos``, and
    merges neighbouring stores, which storing the zeros first would keep apart).
    """

    target: str
    precision: str
    ctype: str
    suffix: str
    note: str
    hoist_step: bool
    small_step: bool
    zero_fill_loop: bool


C_TARGETS = (
    CTarget("c_double", "double", "double", "", "Build with the system math library (-lm).", True, False, False),
    CTarget(
        "c_float", "float", "float", "_f32",
        "Single precision: float literals and sinf/cosf/sqrtf only, no double arithmetic.", True, True, True,
    ),
)  # fmt: skip
#: A stage point's angle within this (rad) of the step's start gets its sine and cosine from the
#: start's by angle addition, with the Taylor series of sin d and cos d - 1 (so the four stages share
#: one sin and cos per angle); a farther one calls sin and cos. 0.25 rad covers a 1 kHz step up to
#: 250 rad/s and a 100 Hz step up to 25 rad/s (the last stage moves by dt times the rate).
NEAR_ANGLE = 0.25
#: Half an ulp of 1: the series' remainder at NEAR_ANGLE stays below a sixteenth of it.
_UNIT_ROUNDOFF = {"double": 2.0**-53, "float": 2.0**-24}
_ZERO_FILL_MIN = 8
#: Where the four RK4 stages evaluate f (the comments of the step's Jacobians).
_STAGE_POINTS = ("x", "x + dt/2 k1", "x + dt/2 k2", "x + dt k3")
#: The step from x to the next stage's point after each stage (none after the last).
_STAGE_NEXT = ("half_dt", "half_dt", "dt", "")


def _quantities(model: Model, prefix: str) -> dict[str, list[dict]]:
    def rows(qs, group):
        return [
            {"index": i, "name": q.name, "unit": q.unit, "description": q.description,
             "macro": f"{prefix}_{group}_{q.name.upper()}"}
            for i, q in enumerate(qs)
        ]  # fmt: skip

    return {
        "states": rows(model.states, "X"), "inputs": rows(model.inputs, "U"), "params": rows(model.params, "P"),
        "outputs": rows(model.outputs, "Y"),
    }  # fmt: skip


def _conventions(model: Model) -> list[str]:
    """The conventions paragraph of a generated file, wrapped at 96 columns."""
    text = (
        "Conventions: world frame NED (X north, Y east, Z down, gravity +g along Z); body frame FRD "
        f"(x forward, y right, z down); attitude: {model.attitude}. "
        "SI units throughout; rotor speeds in rad/s."
    )
    return textwrap.wrap(text, 96)


def _notes(model: Model) -> list[str]:
    notes = []
    if model.cos_theta_guard is not None:
        guard = short_number(model.cos_theta_guard)
        notes += [
            f"Singularity: the Euler-rate map divides by cos(theta). Where |cos(theta)| < {guard} the code",
            f"uses {guard} instead, so the results there are large but finite; use a quat_* model to fly",
            "through theta = +-90 degrees.",
        ]
    if model.unit_quaternion:
        notes += ["The quaternion's rotation matrix assumes |q| = 1; the rk4 step renormalizes q."]
    return notes


def _literal(value: float) -> str:
    """Shortest round-trip literal of a parameter value (C and Python alike); finite only."""
    if not math.isfinite(value):
        raise ValueError(f"cannot print the non-finite parameter value {value!r} as a default")
    return repr(float(value))


def _doc(model: Model, fn: Function, text: str, step_note: bool = True) -> str:
    """A function's doc for ``model``: the declaration's text, plus (C) the quaternion note of a step."""
    doc = text.format(MODEL=model.name.upper())
    if step_note and fn.step and model.unit_quaternion:
        doc += " Renormalizes the quaternion after the step."
    return doc


def _c_size(model: Model, array: Array) -> str:
    """The C extent of an array: ``TABLE6_PLUS_NX * TABLE6_PLUS_NU``, ``4``; empty for a scalar."""
    prefix = model.name.upper()
    return " * ".join(f"{prefix}_{s}" if isinstance(s, str) else str(s) for s in array.shape)


def _c_params(model: Model, fn: Function) -> list[dict]:
    """The parameters of a C function: inputs (const), then outputs."""
    ins = [{"const": bool(a.shape), "name": a.name, "size": _c_size(model, a)} for a in fn.input_arrays()]
    outs = [{"const": False, "name": a.name, "size": _c_size(model, a)} for a in fn.output_arrays()]
    return ins + outs


def _sunk(printed: Printed) -> list[list[int]]:
    """Which temporaries to define just before each output entry: those it reads, not defined before
    it, with what they read, in their order (CSE's order puts every temporary after what it reads).

    A temporary defined where it is first needed lives shorter than one defined with all the others
    at the top: fewer values held across the stores, fewer spills to the stack.
    """
    defined: set[int] = set()
    out = []
    for roots in printed.output_uses:
        stack, found = list(roots), set()
        while stack:
            i = stack.pop()
            if i not in defined and i not in found:
                found.add(i)
                stack.extend(printed.temp_uses[i])
        defined |= found
        out.append(sorted(found))
    if len(defined) != len(printed.temps):  # CSE made a temporary no output reads: a printer bug
        raise ValueError(f"{len(printed.temps) - len(defined)} temporaries that no output entry reads")
    return out


def _c_body(printed: Printed, ctype: str, sizes: dict[str, str], zero_fill_loop: bool) -> dict:
    """Loads, then the stores, each after the temporaries it is the first to need (:func:`_sunk`);
    with ``zero_fill_loop``, the arrays to clear in a loop first. A structural zero reads no
    temporary, so leaving out the cleared zeros (at -Os) leaves every temporary defined."""
    cleared = [a for a in sizes if zero_fill_loop and printed.zero_count(a) > _ZERO_FILL_MIN]
    temps = [(ctype, name, e) for name, e in printed.temps]
    before = _sunk(printed)
    return {
        "loads": printed.loads,
        "stores": [
            (a, i, e, a in cleared and e == printed.zero, [temps[t] for t in ts])
            for (a, i, e), ts in zip(printed.outputs, before, strict=True)
        ],
        "cleared": [(a, sizes[a]) for a in cleared],
        "zero": printed.zero,
    }


def _c_functions(model: Model, target: CTarget, printed: PrintedFile) -> list[dict]:
    """Every function of one C file, in declaration order (a hoisted step with angles adds its
    sin/cos helper first)."""
    fname = model.name + target.suffix
    out = []
    for fn in printed.functions:
        body = printed.bodies[fn.name]
        sizes = {a.name: _c_size(model, a) for a in fn.output_arrays()}
        entry = {
            "name": f"{fname}_{fn.name}", "storage": "", "only_if": "", "small": None, "doc": _doc(model, fn, fn.doc), "ops": printed.ops[fn.name],
            "params": _c_params(model, fn), "unused": [], "loads": (), "stores": [], "cleared": [],
        }  # fmt: skip
        if isinstance(body, Printed):
            used = {array for _, array, _ in body.loads}
            unused = [a.name for a in fn.input_arrays() if a.shape and a.name not in used]  # e.g. u of h without wind
            out.append({**entry, "shape": "expressions", "unused": unused,
                        **_c_body(body, target.ctype, sizes, target.zero_fill_loop)})  # fmt: skip
        elif isinstance(body, PrintedStep):
            near_name = f"{fname}_{fn.name}_sincos"
            ops = printed.ops[fn.name]
            if body.angles:
                # inline: measured faster at -O2 (gcc inlines it, or keeps a copy); MISRA C rule 8.10: an inline
                # function is static
                speed_only = "!defined(__OPTIMIZE_SIZE__)" if target.small_step else ""
                out.append({**_sincos_near(near_name, target, printed.literals), "only_if": speed_only})
                ops += f" + {3 * len(body.angles)} x {_sincos_ops(target.precision)} for the angles at the other stage points"
            if target.small_step:
                ops += f"; at -Os: 4 x f ({4 * int(printed.ops['f'])}) + {8 * model.nx} for the stages"
            # The four stages written out in rk4, each in a block of its own: gcc at -O2 does not
            # inline a stage function as large as quat_x's (4 calls left; measured slower).
            step = _rk4_context(model, target, "", printed.literals)
            step["inline"] = {**_c_body(body.stage, target.ctype, {}, False), "unused": []}
            step["angles"] = [{"state": i, "k": 2 * k} for k, i in enumerate(body.angles)]
            step["near"] = near_name
            step["n_sc"] = 2 * len(body.angles)
            step["unrolled"], step["n"] = True, model.nx
            small = _rk4_context(model, target, f"{fname}_f", printed.literals) if target.small_step else None
            out.append({**entry, "ops": ops, "shape": "hoisted step", **_c_body(body.invariants, target.ctype, {}, False),
                        "n_invariants": body.n_invariants, "rk4": step, "small": small})  # fmt: skip
        elif isinstance(body, PrintedChain):
            stage_name = f"{fname}_{fn.name}_stage"
            j = {"const": False, "name": "J", "size": str(body.n_nonzeros)}
            out.append(_static_stage(
                stage_name, "f and the varying entries J of [A B] = df/d(x, u) at x (one stage of the step's Jacobians).",
                body.stage, target, _c_params(model, by_name("f")) + [j], {"xdot": sizes["x_next"], "J": j["size"]},
            ))  # fmt: skip
            # The chain rule is a static function both public ones call (one copy of the code; MISRA C
            # rule 8.7: a public function that its own file calls should have internal linkage).
            out.append({
                **entry, "name": _chain_name(fname), "storage": "static ", "shape": "step jacobians",
                "doc": "The step and its Jacobians (rk4_and_jacobians and rk4_jacobians call it).",
                "chain": _chain_context(model, target, stage_name, body, printed.literals),
            })  # fmt: skip
            out.append({**entry, "shape": "step jacobians, from the chain", "chain_name": _chain_name(fname), "x_next": "x_next"})
        elif fn.step_jacobians:
            out.append({**entry, "shape": "step jacobians, from the chain", "chain_name": _chain_name(fname), "x_next": "",
                        "nx": f"{model.name.upper()}_NX"})  # fmt: skip
        else:
            rk4 = _rk4_context(model, target, f"{fname}_f", printed.literals)
            out.append({**entry, "shape": "step", "rk4": rk4})
    return out


def _series(precision: str, first: int) -> list[tuple[int, float]]:
    """(degree, coefficient) of the Taylor series of sin d (``first`` 3, the terms after d) or
    cos d - 1 (``first`` 2), up to the first degree whose next term is below a sixteenth of the
    unit roundoff at |d| = NEAR_ANGLE (the series alternate with falling terms there, so the next
    term bounds the remainder)."""
    terms, n = [], first
    while True:
        terms.append((n, (-1) ** (n // 2) / math.factorial(n)))
        n += 2
        if NEAR_ANGLE**n / math.factorial(n) < _UNIT_ROUNDOFF[precision] / 16:
            return terms


def _horner(coefficients: list[str], x: str) -> str:
    """c0 + x*(c1 + x*(c2 ...)) printed."""
    text = coefficients[-1]
    for c in reversed(coefficients[:-1]):
        text = f"{c} + {x}*({text})"
    return text


def _sincos_ops(precision: str) -> int:
    """The operations of the sin/cos helper's series branch: d2; sin d, 2 per term after d and the
    product with d; cos d - 1, 2 per term but one; 8 for the two angle additions."""
    return 2 * len(_series(precision, 3)) + 2 * len(_series(precision, 2)) + 9


def _sincos_near(name: str, target: CTarget, literals: dict) -> dict:
    """The step's static helper: sin and cos of a + d from those of a (see :data:`NEAR_ANGLE`)."""
    number = lambda v: print_c_number(v, target.precision)
    sin_terms, cos_terms = _series(target.precision, 3), _series(target.precision, 2)
    sin_d = f"d*({_horner([literals['one']] + [number(c) for _, c in sin_terms], 'd2')})"
    cos_d = f"d2*({_horner([number(c) for _, c in cos_terms], 'd2')})"
    suffix = "f" if target.precision == "float" else ""
    real = lambda n: {"const": False, "name": n, "size": ""}
    return {
        "name": name, "storage": "static inline ", "small": None, "shape": "sincos near", "unused": [], "loads": (),
        "stores": [], "cleared": [],
        "ops": f"{_sincos_ops(target.precision)} (or sin{suffix} and cos{suffix})",
        "doc": (f"sc = the sine and cosine of a + d, from s = sin a and co = cos a: for |d| <= {number(NEAR_ANGLE)} by "
                f"angle addition with the Taylor series of sin d (to d^{sin_terms[-1][0]}) and cos d - 1 (to "
                f"d^{cos_terms[-1][0]}), whose remainder there is below a sixteenth of the unit roundoff; otherwise "
                f"sin{suffix} and cos{suffix} of at = a + d."),
        "params": [real("s"), real("co"), real("d"), real("at"), {"const": False, "name": "sc", "size": "2"}],
        "near": {"bound": number(NEAR_ANGLE), "sin_d": sin_d, "cos_d": cos_d, "sin": f"sin{suffix}", "cos": f"cos{suffix}"},
    }  # fmt: skip


def _static_stage(name: str, doc: str, stage: Printed, target: CTarget, params: list[dict], sizes: dict[str, str]) -> dict:
    """A step's static stage function: ``stage`` printed with ``params`` (u or p marked unused if it
    reads neither), every entry stored."""
    used = {array for _, array, _ in stage.loads}
    return {
        "name": name, "storage": "static ", "only_if": "", "small": None, "ops": str(stage.ops), "shape": "expressions", "doc": doc, "params": params,
        "unused": [a for a in ("u", "p") if a not in used], **_c_body(stage, target.ctype, sizes, False),
    }  # fmt: skip


def _chain_name(fname: str) -> str:
    """The static function that holds the step's Jacobians in the file of ``fname``."""
    return f"{fname}_rk4_chain"


def _chain_context(model: Model, target: CTarget, stage: str, body: PrintedChain, literals: dict) -> dict:
    """What the ``rk4_chain`` macro needs: the stages' statements, the entries no stage reaches, sizes,
    literals, the quaternion. Every entry is stored, zeros too, in both precisions (never cleared in
    a loop first): the quaternion's projection reads whole rows, and a static analyser does not
    unroll a loop over NX x NX entries."""
    return {
        **_rk4_context(model, target, stage, literals), "nu": f"{model.name.upper()}_NU", "nnz": body.n_nonzeros,
        "rest": list(body.rest),
        "stages": [{"at": at, "next": nxt, "locals": loc, "writes": w}
                   for at, nxt, loc, w in zip(_STAGE_POINTS, _STAGE_NEXT, body.locals, body.writes)],
    }  # fmt: skip


def _rk4_context(model: Model, target: CTarget, stage: str, literals: dict | None = None) -> dict:
    """What the ``rk4_steps`` macro needs: the function each stage calls (``stage(x, u, p, k)``; a
    hoisted step sets ``inline`` instead), sizes, literals, the quaternion."""
    if literals is None:
        literals = print_c(model, (), target.precision, False).literals
    suffix = "f" if target.precision == "float" else ""
    return {
        "ctype": target.ctype, "nx": f"{model.name.upper()}_NX", "stage": stage,
        "lit": literals, "quaternion": list(model.unit_quaternion), "angles": [], "unrolled": False, "inline": None,
        "sqrt": f"sqrt{suffix}", "sin": f"sin{suffix}", "cos": f"cos{suffix}",
    }  # fmt: skip


def c_outputs(model: Model, airframe: Airframe, functions: tuple[Function, ...] = FUNCTIONS) -> list[render.Output]:
    """``generated/c/<model>.h``, ``<model>.c`` (double) and ``<model>_f32.c`` (float)."""
    prefix = model.name.upper()
    precisions = []
    outputs = []
    for target in C_TARGETS:
        printed = print_c(model, for_target(target.target, functions, model), target.precision, target.hoist_step)
        fns = _c_functions(model, target, printed)
        public = [fn for fn in fns if not fn["storage"]]
        precisions.append({"ctype": target.ctype, "file": f"{model.name}{target.suffix}.c", "functions": public})
        context = {
            "header": f"{model.name}.h", "ctype": target.ctype, "precision_note": target.note, "functions": fns,
        }  # fmt: skip
        path = f"generated/c/{model.name}{target.suffix}.c"
        outputs.append(render.render(path, "c/model.c.j2", model.name, context))
    header = {
        "guard": f"{prefix}_H",
        "MODEL": prefix,
        "model": model.name,
        "prefix": model.name,
        "summary": model.summary,
        "layout": model.layout,
        "layout_text": model.layout_text,
        "conventions": _conventions(model),
        "notes": _notes(model),
        "nx": model.nx,
        "nu": model.nu,
        "np": model.npar,
        "nrotors": model.nrotors,
        "ny": model.ny,
        "airframe": airframe.name,
        "default_params": [_literal(v) for v in airframe.values_for(model.params)],
        "default_params_f32": [_literal(v) + "F" for v in airframe.values_for(model.params)],
        "precisions": precisions,
        "patterns": _patterns(model, list(for_target("c_double", functions, model)), f"{model.name}_"),
        **_quantities(model, prefix),
    }
    outputs.insert(0, render.render(f"generated/c/{model.name}.h", "c/model.h.j2", model.name, header))
    return outputs


def _patterns(model: Model, functions: list[Function], prefix: str) -> list[dict]:
    """The structural non-zero patterns that ``functions``' outputs are laid out by (``A_nz`` by
    A's): the dimension counting them, the dense output's name, its row-major flat indices and the
    functions that write in that order (``prefix`` + name)."""
    users = {s: sorted({prefix + fn.name for fn in functions for a in fn.output_arrays() if s in a.shape}) for s in NNZ}
    return [
        {"nnz": s, "name": NNZ[s], "index": jacobian_pattern(model)[NNZ[s]], "writers": ", ".join(users[s])}
        for s in NNZ if users[s]
    ]  # fmt: skip


def _batch_arrays(printed: Printed, columns: dict[str, int]) -> list[dict]:
    """Numpy outputs: preallocated (zeros when some entries are structural zeros), filled row by row."""
    arrays: dict[str, list[tuple[int, str]]] = {}
    for a, i, e in printed.outputs:
        arrays.setdefault(a, []).append((i, e))
    out = []
    for a, entries in arrays.items():
        cols = columns.get(a)
        shape = (len(entries) // cols, cols) if cols else (len(entries),)
        stores = [(f"{i // cols}, {i % cols}" if cols else str(i), e) for i, e in entries if e != printed.zero]
        out.append({
            "name": a, "shape": "(" + ", ".join(map(str, shape)) + ",)",
            "init": "empty" if len(stores) == len(entries) else "zeros", "stores": stores,
        })  # fmt: skip
    return out


def _python_expressions(entry: dict, body: Printed, columns: dict[str, int], inputs: tuple[str, ...]) -> dict:
    """An expression function of a Python module: loads, temporaries, its arrays (rows of ``columns``)."""
    arrays: dict[str, list[str]] = {}
    for a, _, e in body.outputs:
        arrays.setdefault(a, []).append(e)
    return {
        **entry, "loads": body.loads, "temps": body.temps,
        "arrays": [(a, columns.get(a), entries) for a, entries in arrays.items()],
        "batch_shape": ", ".join(f"{a}[0]" for a in inputs),
        "batch_arrays": _batch_arrays(body, columns),
    }  # fmt: skip


def _python_functions(model: Model, printed: PrintedFile, module: str) -> list[dict]:
    """Expression functions first, then the step and its Jacobians (which call ``f`` and
    ``f_and_jacobians``), as the modules read best."""
    ordered = sorted(printed.functions, key=lambda fn: fn.step or fn.step_jacobians)  # stable: declaration order
    out = []
    for fn in ordered:
        doc = fn.numpy_doc if module == "numpy" and fn.numpy_doc else fn.python_doc
        entry = {
            "name": fn.name, "args": ", ".join(fn.inputs), "doc": _doc(model, fn, doc, False), "step": fn.step,
            "step_jacobians": fn.step_jacobians, "fused": "x_next" in fn.outputs, "ops": printed.ops[fn.name],
        }  # fmt: skip
        body = printed.bodies[fn.name]
        if body is None:
            out.append({**entry, "quaternion": list(model.unit_quaternion), "lit": printed.literals})
            continue
        if isinstance(body, PrintedStep):
            out.append({
                **entry, "hoisted": True, "quaternion": list(model.unit_quaternion), "lit": printed.literals,
                "fixed_loads": sorted({load for load in (*body.invariants.loads, *body.stage.loads) if load[1] != "x"},
                                      key=load_order),
                "state_loads": [load for load in body.stage.loads if load[1] == "x"],
                "invariants": {"temps": list(body.invariants.temps), "outputs": list(body.invariants.outputs)},
                "stage": {"temps": list(body.stage.temps), "outputs": list(body.stage.outputs)}, "nx": model.nx,
            })  # fmt: skip
            continue
        if isinstance(body, PrintedChain):
            stage = {
                "name": f"_{fn.name}_stage", "args": "x, u, p", "step": False, "step_jacobians": False,
                "doc": "f and the varying entries J of [A B] = df/d(x, u) at x (one stage of the step's Jacobians).",
                "ops": str(body.stage.ops),
            }  # fmt: skip
            out.append(_python_expressions(stage, body.stage, {}, ("x", "u", "p")))
            out.append({
                **entry, "quaternion": list(model.unit_quaternion), "lit": printed.literals, "stage": stage["name"],
                "stages": [{"at": at, "next": nxt, "locals": loc, "writes": [(python_entry(model, a, i), e) for a, i, e in w]}
                           for at, nxt, loc, w in zip(_STAGE_POINTS, _STAGE_NEXT, body.locals, body.writes)],
                "ones": [python_entry(model, a, i) for a, i, v in body.rest if v == printed.literals["one"]],
            })  # fmt: skip
            continue
        assert isinstance(body, Printed)
        columns = {a.name: a.sizes(model)[1] for a in fn.output_arrays() if len(a.shape) == 2}
        out.append(_python_expressions(entry, body, columns, fn.inputs))
    return out


def python_outputs(
    model: Model, airframe: Airframe, functions: tuple[Function, ...] = FUNCTIONS
) -> list[render.Output]:
    """``generated/python/<model>.py`` (standalone, ``math`` only) and ``<model>_numpy.py`` (batch)."""
    common = {
        "model": model.name,
        "summary": model.summary,
        "nx": model.nx,
        "nu": model.nu,
        "np": model.npar,
        "state_names": list(model.state_names),
        "input_names": list(model.input_names),
        "param_names": list(model.param_names),
        "output_names": list(model.output_names),
        "ny": model.ny,
        "default_params": [_literal(v) for v in airframe.values_for(model.params)],
        "airframe": airframe.name,
        "notes": _notes(model),
        "layout_text": model.layout_text,
        "conventions": _conventions(model),
    }
    files = (("python", "math", "", "python/model.py.j2"), ("numpy", "numpy", "_numpy", "python/model_numpy.py.j2"))
    outputs = []
    for target, module, suffix, template in files:
        printed = print_python(model, for_target(target, functions, model), module)
        context = {
            **common, "functions": _python_functions(model, printed, module),
            "patterns": _patterns(model, list(for_target(target, functions, model)), ""),
        }  # fmt: skip
        outputs.append(render.render(f"generated/python/{model.name}{suffix}.py", template, model.name, context))
    return outputs


def build_fragments(units: list[str]) -> list[render.Output]:
    """A CMake include and a Makefile fragment listing the generated C sources: ``<unit>.c`` and
    ``<unit>_f32.c`` of every unit (each model, each of its controllers)."""
    context = {"models": list(units)}
    return [
        render.render("generated/c/quadcopter_models.cmake", "c/sources.cmake.j2", "all models", context),
        render.render("generated/c/quadcopter_models.mk", "c/sources.mk.j2", "all models", context),
    ]
