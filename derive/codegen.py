"""Context builders for the C and Python targets, and the list of files each model produces.

Each builder turns one ``Model`` (and the default airframe) into the plain data a template
arranges; printing and every decision happen here and in :mod:`derive.printing`.
"""

from __future__ import annotations

import math
import textwrap

import sympy as sp

from derive import render
from derive.airframes import Airframe
from derive.model import Model
from derive.printing import (
    PRECISIONS,
    Printed,
    c_literal,
    c_rk4_body,
    print_c,
    print_python,
    python_rk4_body,
    rk4_hoisting,
)

__all__ = ["build_fragments", "c_outputs", "python_outputs"]

_LAYOUT_TEXT = {
    "plus": "rotor 1 front, 2 right, 3 rear, 4 left; 1 and 3 counter-clockwise seen from above",
    "x": "rotor 1 front-left, 2 front-right, 3 rear-right, 4 rear-left; 1 and 3 counter-clockwise seen from above",
}
_KERNELS = ("f", "jacobians", "f_and_jacobians", "mixer", "allocate")


def _quantities(model: Model, prefix: str) -> dict[str, list[dict]]:
    def rows(qs, kind):
        return [
            {"index": i, "name": q.name, "unit": q.unit, "description": q.description,
             "macro": f"{prefix}_{kind}_{q.name.upper()}"}
            for i, q in enumerate(qs)
        ]  # fmt: skip

    return {"states": rows(model.states, "X"), "inputs": rows(model.inputs, "U"), "params": rows(model.params, "P")}


_ATTITUDE_TEXT = {
    "table6": (
        "ZYX Euler angles as printed in Table 6: the X, Y force rows use R = Rz(-psi) Ry(theta) Rx(phi), "
        "the rotational rows the right-handed psi (consistent only at psi = 0; see docs/equations.md)"
    ),
    "nearhover": "ZYX Euler angles, R = Rz(psi) Ry(theta) Rx(phi) maps body to world; Euler rates stand in for body rates",
    "rigid": "ZYX Euler angles, R = Rz(psi) Ry(theta) Rx(phi) maps body to world; body rates p, q, r",
    "quat": "unit quaternion [qw, qx, qy, qz], scalar first, body to world; body rates p, q, r",
}


def _conventions(model: Model) -> list[str]:
    """The conventions paragraph of a generated file, wrapped at 96 columns."""
    text = (
        "Conventions: world frame NED (X north, Y east, Z down, gravity +g along Z); body frame FRD "
        f"(x forward, y right, z down); attitude: {_ATTITUDE_TEXT.get(model.variant, model.variant)}. "
        "SI units throughout; rotor speeds in rad/s."
    )
    return textwrap.wrap(text, 96)


def _notes(model: Model) -> list[str]:
    notes = []
    if model.euler_singular:
        notes += [
            "Singularity: the Euler-rate map divides by cos(theta). Where |cos(theta)| < 1e-6 the code",
            "uses 1e-6 instead, so the results there are large but finite; use a quat_* model to fly",
            "through theta = +-90 degrees.",
        ]
    if model.unit_quaternion:
        notes += ["The quaternion's rotation matrix assumes |q| = 1; the rk4 step renormalizes q."]
    return notes


def _inputs_text(model: Model, airframe: Airframe) -> str:
    """Stable text of what a model's files derive from (hashed into the preamble): the model's
    expressions, the airframe, the printing code and the versions of the tools that print."""
    parts = [sp.srepr(model.rhs), sp.srepr(model.mixer), sp.srepr(model.allocation), repr(airframe)]
    return "\n".join(parts + [render.generator_fingerprint()])


def _literal(value: float) -> str:
    """Shortest round-trip literal of a parameter value (C and Python alike); finite only."""
    if not math.isfinite(value):
        raise ValueError(f"cannot print the non-finite parameter value {value!r} as a default")
    return repr(float(value))


def _docs(model: Model) -> dict[str, str]:
    n = model.name.upper()
    rk4 = "One classical Runge-Kutta (RK4) step of length dt (s) with u held: x_next = x(t + dt)."
    if model.unit_quaternion:
        rk4 += " Renormalizes the quaternion after the step."
    return {
        "f": f"State derivative: xdot[{n}_NX] = f(x, u, p).",
        "jacobians": f"A = df/dx ({n}_NX x {n}_NX) and B = df/du ({n}_NX x {n}_NU), row-major; every entry written.",
        "f_and_jacobians": "f, A and B in one pass, sharing trigonometry and subexpressions.",
        "rk4": rk4,
        "mixer": "U[4] = [thrust U1 (N), roll U2 (N), pitch U3 (N), yaw torque U4 (N m)] from rotor speeds u (rad/s).",
        "allocate": (
            f"Inverse mixer: squared rotor speeds omega_sq[{n}_NROTORS] (rad^2/s^2) that produce U[4]. "
            "Negative entries mean U is out of reach; clamp before taking square roots."
        ),
    }


def _signatures(model: Model, ctype: str, fname: str) -> dict[str, str]:
    n = model.name.upper()
    x, u, p = f"const {ctype} x[{n}_NX]", f"const {ctype} u[{n}_NU]", f"const {ctype} p[{n}_NP]"
    A, B = f"{ctype} A[{n}_NX * {n}_NX]", f"{ctype} B[{n}_NX * {n}_NU]"
    xdot = f"{ctype} xdot[{n}_NX]"
    return {
        "f": f"{fname}_f({x}, {u}, {p}, {xdot})",
        "jacobians": f"{fname}_jacobians({x}, {u}, {p}, {A}, {B})",
        "f_and_jacobians": f"{fname}_f_and_jacobians({x}, {u}, {p}, {xdot}, {A}, {B})",
        "rk4": f"{fname}_rk4({x}, {u}, {p}, {ctype} dt, {ctype} x_next[{n}_NX])",
        "mixer": f"{fname}_mixer({u}, {p}, {ctype} U[4])",
        "allocate": f"{fname}_allocate(const {ctype} U[4], {p}, {ctype} omega_sq[{n}_NROTORS])",
    }


# How structural zeros are written, per precision: the double build (hosts) stores every entry once,
# which measured fastest; the float build (microcontrollers) clears arrays with many zeros in a
# loop first, which keeps table6_plus's f + jacobians + rk4 under 2 KiB on a Cortex-M4F.
_ZERO_FILL_LOOP = {"double": False, "float": True}


def _c_assignments(printed: Printed, zero: str, sizes: dict[str, str], zero_fill_loop: bool) -> list[str]:
    """Output stores; with ``zero_fill_loop``, arrays with many structural zeros are cleared first."""
    lines = []
    cleared = {a for a in sizes if zero_fill_loop and printed.zero_count(a, zero) > 8}
    for a in sorted(cleared, key=list(sizes).index):
        lines.append(f"for (int i = 0; i < {sizes[a]}; ++i) {{ {a}[i] = {zero}; }} /* structural zeros */")
    lines += [f"{a}[{i}] = {e};" for a, i, e in printed.outputs if not (a in cleared and e == zero)]
    return lines


def _c_functions(model: Model, precision: str) -> list[dict]:
    ctype, suffix = PRECISIONS[precision]
    fname = model.name + suffix
    n = model.name.upper()
    sizes = {"xdot": f"{n}_NX", "A": f"{n}_NX * {n}_NX", "B": f"{n}_NX * {n}_NU", "U": "4", "omega_sq": f"{n}_NROTORS"}
    zero = c_literal(0, precision)
    sigs, docs = _signatures(model, ctype, fname), _docs(model)
    functions = []
    for what in _KERNELS:
        printed = print_c(model, what, precision)
        functions.append({
            "storage": "", "signature": sigs[what], "doc": docs[what], "ops": printed.ops, "loads": printed.loads,
            "temps": [("int" if cond else ctype, name, e) for name, e, cond in printed.temps],
            "body": _c_assignments(printed, zero, sizes, _ZERO_FILL_LOOP[precision]),
        })  # fmt: skip
    if _HOIST_RK4[precision]:
        rk4 = _hoisted_rk4(model, precision, fname, sigs["rk4"], docs["rk4"])
    else:
        f_ops = functions[0]["ops"]
        rk4 = [{
            "storage": "", "signature": sigs["rk4"], "doc": docs["rk4"], "ops": f"4 x f ({4 * f_ops}) + {8 * model.nx} for the stages",
            "loads": (), "temps": (), "body": c_rk4_body(model, precision, lambda s, k: f"{fname}_f({s}, u, p, {k})"),
        }]  # fmt: skip
    return functions[:3] + rk4 + functions[3:]


# RK4 per precision: the double build hoists the terms of u and p out of the four stages (they are
# held over the step), which measured faster on hosts; the float build calls f four times, which
# keeps the code small on microcontrollers.
_HOIST_RK4 = {"double": True, "float": False}


def _unused_arrays(printed: Printed, arrays: tuple[str, ...]) -> list[str]:
    used = {array for _, array, _ in printed.loads}
    return [f"(void){a};" for a in arrays if a not in used]


def _hoisted_rk4(model: Model, precision: str, fname: str, signature: str, doc: str) -> list[dict]:
    """A static stage function of x (and c, the hoisted terms), and the RK4 step around it."""
    ctype, _ = PRECISIONS[precision]
    n = model.name.upper()
    nc = len(rk4_hoisting(model)[0])
    stage = print_c(model, "rk4_stage", precision)
    inv = print_c(model, "rk4_invariants", precision)
    stage_name = f"{fname}_rk4_stage"
    stage_fn = {
        "storage": "static ",
        "signature": (f"{stage_name}(const {ctype} x[{n}_NX], const {ctype} u[{n}_NU], const {ctype} p[{n}_NP], "
                      f"const {ctype} c[{nc}], {ctype} xdot[{n}_NX])"),
        "doc": "The state derivative at x with the terms of u and p precomputed in c (one RK4 stage).",
        "ops": stage.ops, "loads": stage.loads,
        "temps": [("int" if cond else ctype, name, e) for name, e, cond in stage.temps],
        "body": _unused_arrays(stage, ("u", "p")) + [f"{a}[{i}] = {e};" for a, i, e in stage.outputs],
    }  # fmt: skip
    body = [f"{ctype} c[{nc}]; /* terms of u and p only: computed once, not in each of the four stages */"]
    body += [f"{a}[{i}] = {e};" for a, i, e in inv.outputs]
    body += c_rk4_body(model, precision, lambda s, k: f"{stage_name}({s}, u, p, c, {k})")
    rk4 = {
        "storage": "", "signature": signature, "doc": doc, "loads": inv.loads,
        "ops": f"{inv.ops} once + 4 x {stage.ops} + {8 * model.nx} for the stages",
        "temps": [("int" if cond else ctype, name, e) for name, e, cond in inv.temps], "body": body,
    }  # fmt: skip
    return [stage_fn, rk4]


def c_outputs(model: Model, airframe: Airframe) -> list[render.Output]:
    """``generated/c/<model>.h``, ``<model>.c`` (double) and ``<model>_f32.c`` (float)."""
    prefix = model.name.upper()
    inputs = _inputs_text(model, airframe)
    precisions = []
    outputs = []
    for precision, note in (
        ("double", "Build with the system math library (-lm)."),
        ("float", "Single precision: float literals and sinf/cosf/sqrtf only, no double arithmetic."),
    ):
        ctype, suffix = PRECISIONS[precision]
        functions = _c_functions(model, precision)
        public = [fn for fn in functions if not fn["storage"]]
        precisions.append({"ctype": ctype, "file": f"{model.name}{suffix}.c", "functions": public})
        context = {"header": f"{model.name}.h", "ctype": ctype, "precision_note": note, "functions": functions}
        outputs.append(
            render.render(f"generated/c/{model.name}{suffix}.c", "c/model.c.j2", model.name, context, inputs)
        )
    header = {
        "guard": f"{prefix}_H",
        "MODEL": prefix,
        "model": model.name,
        "prefix": model.name,
        "summary": model.summary,
        "layout": model.layout,
        "layout_text": _LAYOUT_TEXT.get(model.layout, model.layout),
        "conventions": _conventions(model),
        "notes": _notes(model),
        "nx": model.nx,
        "nu": model.nu,
        "np": model.np,
        "airframe": airframe.name,
        "default_params": [_literal(v) for v in airframe.values],
        "default_params_f32": [_literal(v) + "F" for v in airframe.values],
        "precisions": precisions,
        **_quantities(model, prefix),
    }
    outputs.insert(0, render.render(f"generated/c/{model.name}.h", "c/model.h.j2", model.name, header, inputs))
    return outputs


_PY_ARGS = {"f": "x, u, p", "jacobians": "x, u, p", "f_and_jacobians": "x, u, p", "mixer": "u, p", "allocate": "U, p"}
_PY_DOCS = {
    "f": "State derivative xdot = f(x, u, p), NX values.",
    "jacobians": "A = df/dx (NX rows of NX) and B = df/du (NX rows of NU).",
    "f_and_jacobians": "xdot, A and B in one pass, sharing subexpressions.",
    "mixer": "[U1 thrust (N), U2 roll (N), U3 pitch (N), U4 yaw torque (N m)] from rotor speeds u (rad/s).",
    "allocate": "Squared rotor speeds (rad^2/s^2) producing U = [U1..U4]; negative means out of reach.",
}


def _batch_arrays(printed: Printed, columns: dict[str, int]) -> list[dict]:
    """Numpy outputs: preallocated (zeros when some entries are structural zeros), filled row by row."""
    arrays: dict[str, list[tuple[int, str]]] = {}
    for a, i, e in printed.outputs:
        arrays.setdefault(a, []).append((i, e))
    out = []
    for a, entries in arrays.items():
        cols = columns.get(a)
        shape = (len(entries) // cols, cols) if cols else (len(entries),)
        stores = [(f"{i // cols}, {i % cols}" if cols else str(i), e) for i, e in entries if e != "0.0"]
        out.append({
            "name": a, "shape": "(" + ", ".join(map(str, shape)) + ",)",
            "init": "empty" if len(stores) == len(entries) else "zeros", "stores": stores,
        })  # fmt: skip
    return out


def _python_functions(model: Model, module: str) -> list[dict]:
    columns = {"A": model.nx, "B": model.nu}
    functions = []
    for what in _KERNELS:
        printed = print_python(model, what, module)
        arrays: dict[str, list[str]] = {}
        for a, _, e in printed.outputs:
            arrays.setdefault(a, []).append(e)
        args = _PY_ARGS[what]
        functions.append({
            "name": what, "args": args, "doc": _PY_DOCS[what], "ops": printed.ops,
            "loads": printed.loads, "temps": printed.temps,
            "arrays": [(a, columns.get(a), entries) for a, entries in arrays.items()],
            "batch_shape": ", ".join(f"{a}[0]" for a in args.split(", ")),
            "batch_arrays": _batch_arrays(printed, columns),
        })  # fmt: skip
    return functions


def python_outputs(model: Model, airframe: Airframe) -> list[render.Output]:
    """``generated/python/<model>.py`` (standalone, ``math`` only) and ``<model>_numpy.py`` (batch)."""
    inputs = _inputs_text(model, airframe)
    common = {
        "model": model.name,
        "summary": model.summary,
        "nx": model.nx,
        "nu": model.nu,
        "np": model.np,
        "state_names": list(model.state_names),
        "input_names": list(model.input_names),
        "param_names": list(model.param_names),
        "default_params": [_literal(v) for v in airframe.values],
        "airframe": airframe.name,
        "notes": _notes(model),
        "layout_text": _LAYOUT_TEXT.get(model.layout, model.layout),
        "conventions": _conventions(model),
    }
    scalar = {**common, "functions": _python_functions(model, "math"), "rk4": python_rk4_body(model, "f")}
    batch = {**common, "functions": _python_functions(model, "numpy"), "rk4": python_rk4_body(model, "f", "numpy")}
    return [
        render.render(f"generated/python/{model.name}.py", "python/model.py.j2", model.name, scalar, inputs),
        render.render(f"generated/python/{model.name}_numpy.py", "python/model_numpy.py.j2", model.name, batch, inputs),
    ]


def build_fragments(models: list[Model]) -> list[render.Output]:
    """A CMake include and a Makefile fragment listing the generated C sources."""
    context = {"models": [m.name for m in models]}
    inputs = " ".join(m.name for m in models)
    return [
        render.render("generated/c/quadcopter_models.cmake", "c/sources.cmake.j2", "all models", context, inputs),
        render.render("generated/c/quadcopter_models.mk", "c/sources.mk.j2", "all models", context, inputs),
    ]
