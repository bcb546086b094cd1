"""``docs/equations.md``: every model's equations, conventions, tables and the errata."""

from __future__ import annotations

import sympy as sp

from derive import physics, render, rotors
from derive.airframes import Airframe
from derive.errata import errata
from derive.model import QUATERNION_MIN_NORM2, Model
from derive.params import OPTION_SECTIONS
from derive.physics import PARAMS

__all__ = ["equations_document"]


def _lhs(tex: str) -> str:
    """LaTeX of a state's time derivative."""
    if tex.startswith(r"\dot{"):
        return r"\ddot{" + tex[len(r"\dot{") :]
    return rf"\dot{{{tex}}}"


def _model_context(model: Model, frames_airframe: str) -> dict:
    names = model.latex_names
    tex = lambda e: sp.latex(e, symbol_names=names)
    return {
        "name": model.name,
        "summary": model.summary,
        "assumptions": list(model.assumptions),
        "states": [(i, q.name, q.tex, q.unit, q.description) for i, q in enumerate(model.states)],
        "inputs": [(i, q.name, q.tex, q.unit, q.description) for i, q in enumerate(model.inputs)],
        "intermediates": [(q.tex, tex(e), q.unit, q.description) for q, e in model.intermediates],
        "equations": [(_lhs(q.tex), tex(e)) for q, e in zip(model.states, model.rhs_compact)],
        "allocation": tex(model.allocation),
        "singular": model.euler_singular,
        "guard": None if model.cos_theta_guard is None else _tex_number(model.cos_theta_guard),
        "quaternion": bool(model.unit_quaternion),
        "quaternion_min_norm2": _tex_number(QUATERNION_MIN_NORM2),
        "extra_params": [q.name for q in model.params[len(PARAMS) :]],
        "airframe": frames_airframe,
        "outputs": [(i, q.name, q.tex, q.unit, q.description) for i, q in enumerate(model.outputs)],
        "output_equations": [(q.tex, tex(e)) for q, e in zip(model.outputs, model.outputs_eq)],
    }


def _tex_number(value: sp.Expr) -> str:
    """A constant as LaTeX: ``10^{-6}`` for a power of ten, else SymPy's form."""
    exponent = sp.log(value, 10)
    return f"10^{{{int(exponent)}}}" if exponent.is_integer else sp.latex(value)


def _physics(model: Model, names: dict[sp.Symbol, str]) -> dict[str, str]:
    """Every formula the conventions and parameter sections show, printed from the derivation."""
    tex = lambda e: sp.latex(e, symbol_names=names, order="none")
    b, d, l, m, g = (sp.Symbol(n, real=True) for n in ("b", "d", "l", "m", "g"))
    omega_i, angle_i = sp.Symbol(r"\Omega_i", real=True), sp.Symbol("a_i", real=True)
    ccw = rotors.Rotor(angle_i, counter_clockwise=True)
    thrust = rotors.rotor_thrust(b, omega_i)
    thrust_u1 = next(q.symbol for q in model.generalized)
    hover_squares = model.allocation * sp.Matrix([m * g] + [0] * (len(model.generalized) - 1))
    return {
        "thrust": tex(-thrust[2]),
        "thrust_vector": tex(thrust.T),
        "reaction": tex(rotors.rotor_reaction_torque(ccw, d, omega_i)[2]),
        "position": tex(ccw.position(l).T),
        "momentum": tex(physics.rotor_momentum()[2]),
        "omega_r": tex(model.intermediate("Omega_r")),
        "hover": tex(sp.Pow(sp.factor(hover_squares[0]), sp.Rational(1, 2), evaluate=False)),
        "u1": tex(thrust_u1),
    }


def equations_document(
    models: list[Model], airframe: Airframe, frames: dict[str, Airframe] | None = None
) -> render.Output:
    """Render the equations page for ``models``, with ``airframe``'s values in the parameter table;
    ``frames`` names each model's own airframe (for the option parameters), ``airframe`` by default."""
    frames = frames or {m.name: airframe for m in models}
    params = [
        (i, q.name, q.tex, q.unit, q.description, f"{v:g}", s)
        for i, (q, v, s) in enumerate(zip(PARAMS, airframe.values, airframe.sources))
    ]
    names: dict[sp.Symbol, str] = {}
    for m in models:
        names.update(m.latex_names)
    found = [
        {
            "title": e.title,
            "quantity": e.quantity,
            "printed": sp.latex(e.printed, symbol_names=names),
            "consistent": sp.latex(e.consistent, symbol_names=names),
            "difference": sp.latex(e.difference, symbol_names=names),
            "explanation": e.explanation,
            "at_hover": None if e.at_hover is None else sp.latex(e.at_hover, symbol_names=names),
        }
        for e in errata()
    ]
    # The conventions section shows the paper's layouts: a model of one, or the built-in quat_x.
    first = next((m for m in models if m.layout in rotors.LAYOUT_NAMES), None) or physics.build_model("quat_x")
    layouts = {m.layout: m for m in models}
    option_params = []
    for section, qs in OPTION_SECTIONS.items():
        for q in qs:
            users = [m for m in models if q.name in m.param_names]
            if users:
                frame = frames[users[0].name]
                option_params.append((
                    section, q.name, q.tex, q.unit, q.description, f"{frame[q.name]:g}",
                    f"{frame.source(q.name)} ({frame.name}, as in `{users[0].name}`)",
                ))  # fmt: skip
    context = {
        "option_params": option_params,
        "models": [_model_context(m, frames[m.name].name) for m in models],
        "variants": [
            {"name": v.name, "use": v.use, "attitude": v.attitude_states, "valid": v.valid}
            for v in physics.VARIANT_RECORDS
        ],
        "layouts": [(name, m.layout_text) for name, m in layouts.items()],
        "counter_clockwise": [i + 1 for i, r in enumerate(rotors.layout(first.layout).rotors()) if r.counter_clockwise],
        "generalized": [(q.tex, q.description, q.unit) for q in first.generalized],
        "physics": _physics(first, names),
        "params": params,
        "airframe": airframe.name,
        "hover": f"{airframe.hover_speed():.1f}",
        "errata": found,
    }
    return render.render("docs/equations.md", "docs/equations.md.j2", "all models", context)
