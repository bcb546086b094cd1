"""The generated Python (scalar, ``math`` only) and numpy batch modules, and the scalar modules
under MicroPython 1.27 against CPython (their numbers against the reference:
tests/test_cross_implementations.py)."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import GENERATED_PY as GENERATED
from conftest import HOVER, OS4, REQUIRE_TOOLS, ROOT, load, load_numpy, nominal, require_tool

from derive.airframes import builtin_airframe
from derive.catalog import ALL_MODELS, build, default_airframe
from derive.functions import for_target
from derive.physics import MODEL_NAMES, build_model
from derive.reference import DT, random_points, reference, special_points


@pytest.mark.parametrize("name", ALL_MODELS)
def test_scalar_module_imports_only_math(name):
    tree = ast.parse((GENERATED / f"{name}.py").read_text())
    imports = {a.name for node in ast.walk(tree) if isinstance(node, ast.Import) for a in node.names}
    imports |= {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert imports == {"math"}


@pytest.mark.parametrize("name", ALL_MODELS)
def test_scalar_module_constants_come_from_the_model(name):
    module, model = load(name), build(name)
    assert (module.NX, module.NU, module.NP) == (model.nx, model.nu, model.npar)
    assert module.STATE_NAMES == model.state_names and module.INPUT_NAMES == model.input_names
    assert module.PARAM_NAMES == model.param_names
    assert module.DEFAULT_PARAMS == builtin_airframe(default_airframe(name)).values_for(model.params)
    if model.ny:
        assert (module.NY, module.OUTPUT_NAMES) == (model.ny, model.output_names)
    else:
        assert not hasattr(module, "NY") and not hasattr(module, "h")


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_numpy_batch_takes_one_state_as_1d(name):
    """One state (1-D) with shared parameters gives 1-D results (the batch itself is checked in
    tests/test_cross_implementations.py)."""
    model, batch = build_model(name), load_numpy(name)
    x, u, p = random_points(model, 3, seed=200 + MODEL_NAMES.index(name), nominal=OS4)
    one = batch.f(x[:, 0], u[:, 0], p[:, 0])
    assert one.shape == (model.nx,)
    (expected,) = reference(model).evaluate("f", x, u, p)
    np.testing.assert_allclose(one, expected[:, 0], rtol=1e-12, atol=1e-12)


# -- MicroPython -------------------------------------------------------------------------------
RUNNER = ROOT / "tests" / "micropython" / "run.mjs"
PACKAGE = ROOT / "node_modules" / "@micropython" / "micropython-webassembly-pyscript"
FIXED_STATES = 5


def _fixed_points(model):
    x, u, p = random_points(model, FIXED_STATES, seed=300, nominal=nominal(model))
    pts = [(x[:, i], u[:, i], p[:, i]) for i in range(FIXED_STATES)]
    return pts + [(x0, u0, p0) for _, x0, u0, p0 in special_points(model, nominal(model), HOVER)]


def _script(name: str, points) -> str:
    """A script for both interpreters: evaluates every declared function of the generated module
    (derive.functions, the allocation at the mixer's U), prints JSON with repr floats."""
    rows = json.dumps([[list(map(float, x)), list(map(float, u)), list(map(float, p))] for x, u, p in points])
    calls = [f"m.{fn.name}({', '.join(fn.inputs)})" for fn in for_target("python", model=build(name))]
    return f"""
import json
import sys
import {name} as m
print(sys.implementation.name)
out = []
dt = {DT!r}
for x, u, p in json.loads('{rows}'):
    U = m.mixer(u, p) if hasattr(m, "mixer") else None
    out.append([{", ".join(calls)}])
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def micropython():
    node = require_tool("node", "nodejs")
    if not PACKAGE.is_dir():
        message = "MicroPython not installed: run `npm ci` (make test does) for @micropython/micropython-webassembly-pyscript"
        if REQUIRE_TOOLS:
            pytest.fail(message)
        pytest.skip(message)
    return node


def _flatten(value):
    if isinstance(value, list):
        return [v for item in value for v in _flatten(item)]
    return [float(value)]


@pytest.mark.parametrize("name", ALL_MODELS)
def test_micropython_reproduces_cpython(micropython, tmp_path, name):
    script = tmp_path / "check.py"
    script.write_text(_script(name, _fixed_points(build(name))))
    result = subprocess.run(
        [micropython, str(RUNNER), str(script), str(GENERATED / f"{name}.py")],
        capture_output=True, text=True, check=False, timeout=120,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    implementation, upy_json = result.stdout.split("\n", 1)
    assert implementation == "micropython"
    upy = _flatten(json.loads(upy_json))
    cpy_out = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, check=True,
        env={**os.environ, "PYTHONPATH": str(GENERATED)},
    ).stdout  # fmt: skip
    implementation, cpy_json = cpy_out.split("\n", 1)
    assert implementation == "cpython"
    cpy = _flatten(json.loads(cpy_json))
    assert len(upy) == len(cpy) > 0
    # Same IEEE doubles on both; only libm's sin/cos may differ in the last bit.
    np.testing.assert_allclose(upy, cpy, rtol=1e-13, atol=1e-300)
