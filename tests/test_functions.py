"""The declaration of generated functions (derive/functions.py) is the only place a function is named.

A throwaway function, registered by appending one entry to the declarations, is generated in C
(double and float) and Python (scalar and numpy), compiled, run and compared with the reference,
with no other edit anywhere. Its expressions are independent physics (the kinetic energy and the
thrust power), written here, so the reference evaluates them from SymPy like every other function.
"""

from __future__ import annotations

import re
import subprocess

import numpy as np
import pytest
import sympy as sp
from conftest import (
    HOVER,
    OS4,
    PRECISIONS,
    STRICT,
    build_c_library,
    load_module,
    require_tool,
    scalar_evaluator,
)

from derive import codegen, render
from derive.airframes import builtin_airframe
from derive.casadi_backend import build_functions
from derive.functions import FUNCTIONS, TARGETS, Array, Function, for_target
from derive.physics import build_model
from derive.reference import Reference, random_points, relative_error


def _energy(model) -> tuple[sp.Matrix, ...]:
    """Kinetic energy (translation + rotation) and the power the rotors' thrust delivers along -z_body."""
    v = sp.Matrix([model.x[i] for i in model.indices("X_dot", "Y_dot", "Z_dot")])
    names = ("p", "q", "r") if model.has_states("p", "q", "r") else ("phi_dot", "theta_dot", "psi_dot")
    w = sp.Matrix([model.x[i] for i in model.indices(*names)])
    m, ixx, iyy, izz = (sp.Symbol(n, real=True) for n in ("m", "Ixx", "Iyy", "Izz"))
    kinetic = m * (v.T * v)[0] / 2 + (ixx * w[0] ** 2 + iyy * w[1] ** 2 + izz * w[2] ** 2) / 2
    return (sp.Matrix([kinetic, model.generalized_inputs[0] * sp.sqrt((v.T * v)[0])]),)


THROWAWAY = Function(
    "energy", ("x", "u", "p"), ("E",),
    doc="Kinetic energy E[0] (J) and thrust times speed E[1] (W).",
    python_doc="[kinetic energy (J), thrust times speed (W)].",
    targets=frozenset(("c_double", "c_float", "python", "numpy", "casadi")),
    expressions=_energy,
    arrays=(Array("E", (2,), "energy and power"),),
)  # fmt: skip
EXTENDED = (*FUNCTIONS, THROWAWAY)


@pytest.fixture(scope="module", params=["rigid_x", "quat_plus"])
def generated(request, tmp_path_factory):
    """C and Python of one model with the throwaway function, written into a temporary folder."""
    model = build_model(request.param)
    root = tmp_path_factory.mktemp("throwaway")
    frame = builtin_airframe()
    outputs = codegen.c_outputs(model, frame, EXTENDED) + codegen.python_outputs(model, frame, EXTENDED)
    render.write_outputs(outputs, root)
    return model, root


def test_a_registered_function_is_generated_in_c_and_python(generated):
    model, root = generated
    header = (root / "generated" / "c" / f"{model.name}.h").read_text()
    assert f"void {model.name}_energy(const double x[" in header
    assert f"void {model.name}_f32_energy(const float x[" in header
    assert "Kinetic energy E[0] (J) and thrust times speed E[1] (W)." in header
    assert "def energy(x, u, p):" in (root / "generated" / "python" / f"{model.name}.py").read_text()
    assert "def energy(x, u, p):" in (root / "generated" / "python" / f"{model.name}_numpy.py").read_text()


@pytest.mark.parametrize("precision", PRECISIONS)
def test_a_registered_function_compiles_and_matches_the_reference(generated, precision, tmp_path):
    model, root = generated
    c_dir = root / "generated" / "c"
    cc = require_tool("gcc", "gcc")
    src = c_dir / f"{model.name}{PRECISIONS[precision][0]}.c"
    check = subprocess.run([cc, *STRICT, "-c", str(src), "-o", str(tmp_path / "o.o")], capture_output=True, text=True, check=False)
    assert check.returncode == 0 and check.stderr == "", check.stderr
    functions = {fn.name: fn for fn in EXTENDED}
    lib = build_c_library([src], tmp_path / "lib.so", precision, include=c_dir, functions=functions)
    ref = Reference(model, EXTENDED)
    x, u, p = random_points(model, 200, seed=11, nominal=OS4)
    # compare the arithmetic, not the rounding of the inputs
    x, u, p = (np.asarray(v, dtype=lib.dtype).astype(float) for v in (x, u, p))
    ((value, mag),) = ref.expected("energy", x, u, p)
    got = np.stack([lib.evaluate(model, "energy", x[:, i], u[:, i], p[:, i])[0] for i in range(x.shape[1])], axis=-1)
    assert relative_error(got, value, mag).max() <= PRECISIONS[precision][3]


def test_a_registered_function_in_python_and_numpy_matches_the_reference(generated):
    model, root = generated
    py = root / "generated" / "python"
    scalar = load_module(py / f"{model.name}.py", f"throwaway_{model.name}")
    batch = load_module(py / f"{model.name}_numpy.py", f"throwaway_{model.name}_numpy")
    x, u, p = random_points(model, 100, seed=12, nominal=OS4)
    ((value, mag),) = Reference(model, EXTENDED).expected("energy", x, u, p)
    assert relative_error(batch.energy(x, u, p), value, mag).max() <= 1e-12
    evaluate = scalar_evaluator(scalar, {fn.name: fn for fn in EXTENDED})
    one = [evaluate(model, "energy", x[:, i], u[:, i], p[:, i])[0] for i in range(x.shape[1])]
    assert relative_error(np.stack(one, axis=-1), value, mag).max() <= 1e-12


def test_a_registered_function_is_built_by_casadi_and_matches_the_reference():
    model = build_model("quat_x")
    fns = build_functions(model, EXTENDED)
    assert "energy" in fns.single
    x, u, p = random_points(model, 50, seed=13, nominal=OS4)
    ((value, mag),) = Reference(model, EXTENDED).expected("energy", x, u, p)
    got = np.stack([np.asarray(fns["energy"](x[:, i], u[:, i], p[:, i])).ravel() for i in range(50)], axis=-1)
    assert relative_error(got, value, mag).max() <= 1e-12


def test_hover_energy_is_zero_and_the_reference_sees_it():
    """A closed form for the throwaway itself: at hover, level and at rest, both entries are 0."""
    model = build_model("rigid_x")
    x = np.zeros(model.nx)
    ((value, _),) = Reference(model, EXTENDED).expected("energy", x, np.full(4, HOVER), OS4)
    np.testing.assert_array_equal(value, [0.0, 0.0])


def test_declarations_are_checked():
    with pytest.raises(ValueError, match="unknown arrays"):
        Function("bad", ("x", "nope"), ("xdot",), "d", "d", frozenset(TARGETS), expressions=lambda m: (m.rhs,))
    with pytest.raises(ValueError, match="unknown targets"):
        Function("bad", ("x",), ("xdot",), "d", "d", frozenset(("fortran",)), expressions=lambda m: (m.rhs,))
    with pytest.raises(ValueError, match="give expressions"):
        Function("bad", ("x",), ("xdot",), "d", "d", frozenset(TARGETS))
    wrong_shape = Function("bad", ("x",), ("A",), "d", "d", frozenset(TARGETS), expressions=lambda m: (m.rhs,))
    with pytest.raises(ValueError, match="declared"):
        wrong_shape.matrices(build_model("table6_plus"))


def test_every_target_lists_what_the_generated_files_contain():
    """The C header's prototypes and the Python module's functions are exactly the declarations."""
    model = build_model("quat_x")
    header = codegen.c_outputs(model, builtin_airframe())[0].text
    prototypes = re.findall(rf"^void {model.name}_(\w+)\(", header, flags=re.MULTILINE)
    for target, suffix in (("c_double", ""), ("c_float", "f32_")):
        declared = {fn.name for fn in for_target(target, model=model)}
        mine = [n for n in prototypes if n.startswith("f32_") == (suffix == "f32_")]
        found = {n.removeprefix(suffix) for n in mine}
        assert len(found) == len(mine)  # each prototype once
        assert found == declared
    module = codegen.python_outputs(model, builtin_airframe())[0].text
    assert {fn.name for fn in for_target("python", model=model)} == {
        line[4:].split("(")[0] for line in module.splitlines() if line.startswith("def ") and not line.startswith("def _")
    }
