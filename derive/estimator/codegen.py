"""The EKF's generated files: ``generated/c/<model>_ekf.h``, ``.c`` (double), ``_f32.c`` (float) and
``generated/python/<model>_ekf.py``.

The math is :mod:`derive.estimator.ekf`'s, printed by the plant's printers (:mod:`derive.printing`):
the covariance propagation as straight-line code on the structural non-zeros, each group's residual
and Jacobian after CSE. The templates (``templates/c/ekf.{h,c}.j2``, ``templates/python/ekf.py.j2``)
call the plant's generated ``rk4_and_jacobians`` and lay out the sequential Joseph updates, whose
loops run over the error coordinates with each row of H written out on its non-zeros.
"""

from __future__ import annotations

from functools import cache

import sympy as sp

from derive import render
from derive.codegen import C_TARGETS, _c_body
from derive.estimator.ekf import Filter, ekf, measurement, propagation
from derive.model import Model
from derive.printing import (
    Kernel,
    Printed,
    _count_ops,
    _CPrinter,
    _kernel,
    _printed,
    _PyPrinter,
    local_names,
    print_c_number,
)

__all__ = ["c_outputs", "has_ekf", "python_outputs", "variants"]


def has_ekf(model: Model, biases: bool = False) -> bool:
    """Whether ``model`` gets an EKF (it has outputs of a sensor group), and with ``biases`` one that
    estimates the sensors' biases too (it has their parameters)."""
    try:
        ekf(model, biases)
    except ValueError:
        return False
    return True


def variants(model: Model) -> tuple[bool, ...]:
    """The EKFs ``make derive`` writes for ``model``: (False,) the filter, then (True,) the one that
    estimates the sensor biases where the model has them; () for a model without sensor outputs."""
    return tuple(b for b in (False, True) if has_ekf(model, b))


def _propagation_names(model: Model, biases: bool) -> dict[sp.Symbol, tuple[str, str, int]]:
    flt, prop = ekf(model, biases), propagation(model, biases)
    nx, ne = model.nx, flt.ne
    names: dict[sp.Symbol, tuple[str, str, int]] = {}
    for i, n in enumerate(flt.state_names):
        names[prop.x[i]] = (f"x_{n}", "x", i)
        names[prop.x_next[i]] = (f"x_next_{n}", "x_next", i)
    for i in range(nx):
        for j in range(nx):
            names[prop.A_d[i][j]] = (f"A_d_{i}_{j}", "A_d", i * nx + j)
    for i in range(ne):
        for j in range(i, ne):
            names[prop.P[i][j]] = (f"P_{i}_{j}", "P", i * ne + j)
            names[prop.Q[i][j]] = (f"Q_{i}_{j}", "Q", i * ne + j)
    return names


@cache
def _propagation_kernel(model: Model, biases: bool) -> Kernel:
    """``P_out`` from the structured propagation: A_e's mapped entries, M's products, the upper
    triangle (off the diagonal in temporaries ``n_i_j``, each stored twice)."""
    flt, prop = ekf(model, biases), propagation(model, biases)
    ne = flt.ne
    temps = list(prop.mapped) + list(prop.products)
    value: dict[tuple[int, int], sp.Expr] = {}
    for i, j, e in prop.upper:
        if i == j:
            value[i, j] = e
        else:
            symbol = sp.Symbol(f"n_{i}_{j}", real=True)
            temps.append((symbol, e))
            value[i, j] = symbol
    outputs = tuple(("P_out", i * ne + j, value[min(i, j), max(i, j)]) for i in range(ne) for j in range(ne))
    return Kernel(f"{flt.prefix}_propagate", tuple(temps), outputs, _count_ops([e for _, e in temps]))


@cache
def _mapping_kernel(model: Model, biases: bool) -> Kernel:
    """A_e in full (the dense propagation's first step)."""
    flt, prop = ekf(model, biases), propagation(model, biases)
    ne = flt.ne
    outputs = tuple(("A_e", i * ne + j, prop.entries[i, j]) for i in range(ne) for j in range(ne))
    return Kernel(f"{flt.prefix}_mapping", tuple(prop.mapped), outputs, _count_ops([e for _, e in prop.mapped]))


def _measurement_kernel(model: Model, group: str, biases: bool) -> Kernel:
    meas = measurement(model, group, biases)
    nonzero = [meas.H[i, j] for i, cols in enumerate(meas.pattern) for j in cols]
    return _kernel(model, f"{ekf(model, biases).prefix}_update_{group}",
                   (("nu", sp.ImmutableMatrix(meas.nu)), ("H", sp.ImmutableMatrix(nonzero))))  # fmt: skip


def _measurement_names(model: Model, group: str, biases: bool) -> dict[sp.Symbol, tuple[str, str, int]]:
    meas, flt = measurement(model, group, biases), ekf(model, biases)
    names = {s: n for s, n in local_names(model).items() if n[1] in ("x", "u", "p")}
    names |= {s: (f"x_{n}", "x", model.nx + k) for k, (s, n) in enumerate(zip(flt.bias_symbols(), flt.biases, strict=True))}
    names |= {s: (str(s), "y", k) for k, s in enumerate(meas.y)}
    return names


def _rows(model: Model, group: str, biases: bool) -> list[dict]:
    """Per residual entry: its name, and (H index, error coordinate) of each non-zero of its row."""
    meas = measurement(model, group, biases)
    out, k = [], 0
    for i, cols in enumerate(meas.pattern):
        out.append({"index": i, "name": meas.group.residuals[i], "terms": [(k + n, c) for n, c in enumerate(cols)]})
        k += len(cols)
    return out


def _injection(flt: Filter) -> dict:
    plain = [(i, flt.error_index(i)) for i in range(flt.nx) if i not in flt.quaternion]
    return {"plain": plain, "quaternion": list(flt.quaternion), "rotation": list(flt.rotation)}


def _common(model: Model, biases: bool = False) -> dict:
    flt = ekf(model, biases)
    return {
        "model": model.name, "MODEL": model.name.upper(), "prefix": flt.prefix, "PREFIX": flt.prefix.upper(),
        "summary": model.summary, "ne": flt.ne, "nx": flt.nx, "plant_nx": model.nx, "error_names": list(flt.error_names),
        "biases": list(flt.biases), "state_names": list(flt.state_names),
        "groups": [{"name": g.name, "NAME": g.name.upper(), "outputs": list(g.outputs), "residuals": list(g.residuals),
                    "ny": len(g.outputs), "nr": len(g.residuals), "gate": g.gate, "rows": _rows(model, g.name, biases),
                    "nnz": sum(len(c) for c in measurement(model, g.name, biases).pattern)} for g in flt.groups],
        "inject": _injection(flt), "ops": {"propagate": _propagation_kernel(model, biases).ops,
                                           "dense": 2 * flt.ne**3 + _mapping_kernel(model, biases).ops},
        "quaternion": bool(flt.quaternion),
    }  # fmt: skip


def c_outputs(model: Model, biases: bool = False) -> list[render.Output]:
    """``generated/c/<model>_ekf.h``, ``.c`` (double) and ``_f32.c`` (float); with ``biases``
    ``<model>_ekf_bias.*``, the filter that estimates the sensor biases."""
    common = _common(model, biases)
    prefix = common["prefix"]
    header = f"{prefix}.h"
    files = [render.render(f"generated/c/{header}", "c/ekf.h.j2", model.name,
                           {**common, "plant_header": f"{model.name}.h",
                            "targets": [{"suffix": t.suffix, "ctype": t.ctype} for t in C_TARGETS],
                            "gates": {t.suffix: {g["NAME"]: print_c_number(g["gate"], t.precision) for g in common["groups"]}
                                      for t in C_TARGETS}})]  # fmt: skip
    ne = common["ne"]
    for target in C_TARGETS:
        printer = lambda names, precision=target.precision: _CPrinter(names, precision)
        pnames = _propagation_names(model, biases)
        propagate = _printed(None, _propagation_kernel(model, biases), printer({s: n[0] for s, n in pnames.items()}), pnames)
        mapping = _printed(None, _mapping_kernel(model, biases), printer({s: n[0] for s, n in pnames.items()}), pnames)
        updates = {}
        for g in common["groups"]:
            names = _measurement_names(model, g["name"], biases)
            body = _printed(None, _measurement_kernel(model, g["name"], biases), printer({s: n[0] for s, n in names.items()}), names)
            updates[g["name"]] = _body(body, target.ctype, {"nu": str(g["nr"]), "H": str(g["nnz"])},
                                       ("x", "u", "p", "y"))  # fmt: skip
        lit = {name: print_c_number(v, target.precision) for name, v in (("zero", 0.0), ("half", 0.5), ("one", 1.0))}
        context = {
            **common, "header": header, "suffix": target.suffix, "ctype": target.ctype, "note": target.note,
            "sqrt": "sqrtf" if target.precision == "float" else "sqrt", "lit": lit,
            "propagate": _body(propagate, target.ctype, {"P_out": f"{ne * ne}"}, ("x", "x_next", "A_d", "P", "Q")),
            "mapping": _body(mapping, target.ctype, {"A_e": f"{ne * ne}"}, ("x", "x_next", "A_d")),
            "updates": updates,
        }  # fmt: skip
        files.append(render.render(f"generated/c/{prefix}{target.suffix}.c", "c/ekf.c.j2", model.name, context))
    return files


def _body(printed: Printed, ctype: str, sizes: dict[str, str], inputs: tuple[str, ...]) -> dict:
    used = {array for _, array, _ in printed.loads}
    return {**_c_body(printed, ctype, sizes, False), "unused": [a for a in inputs if a not in used]}


def _python_loads(printed: Printed, nx: int) -> list[tuple[str, str]]:
    """(local, entry) for each load: A_d is a list of rows, every other array flat."""
    return [(name, f"A_d[{index // nx}][{index % nx}]" if array == "A_d" else f"{array}[{index}]")
            for name, array, index in printed.loads]  # fmt: skip


def python_outputs(model: Model, biases: bool = False) -> list[render.Output]:
    """``generated/python/<model>_ekf.py`` (``<model>_ekf_bias.py`` with ``biases``): scalar Python on
    lists (``math`` only), beside the plant's module."""
    common = _common(model, biases)
    printer = lambda names: _PyPrinter(names, "math")
    names = _propagation_names(model, biases)
    propagate = _printed(None, _propagation_kernel(model, biases), printer({s: n[0] for s, n in names.items()}), names)
    mapping = _printed(None, _mapping_kernel(model, biases), printer({s: n[0] for s, n in names.items()}), names)
    updates = {}
    for g in common["groups"]:
        gnames = _measurement_names(model, g["name"], biases)
        body = _printed(None, _measurement_kernel(model, g["name"], biases), printer({s: n[0] for s, n in gnames.items()}), gnames)
        updates[g["name"]] = {"loads": _python_loads(body, model.nx), "temps": body.temps,
                              "nu": [e for a, _, e in body.outputs if a == "nu"],
                              "H": [e for a, _, e in body.outputs if a == "H"]}  # fmt: skip

    def _kernel_text(body: Printed, array: str) -> dict:
        return {"loads": _python_loads(body, model.nx), "temps": body.temps,
                "values": [e for a, _, e in body.outputs if a == array]}  # fmt: skip

    context = {**common, "propagate": _kernel_text(propagate, "P_out"), "mapping": _kernel_text(mapping, "A_e"),
               "updates": updates, "gates": {g["name"]: repr(g["gate"]) for g in common["groups"]}}  # fmt: skip
    return [render.render(f"generated/python/{common['prefix']}.py", "python/ekf.py.j2", model.name, context)]
