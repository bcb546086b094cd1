"""The generated Python (scalar, ``math`` only) and numpy batch modules against the reference,
and the scalar modules under MicroPython 1.27 against CPython."""

from __future__ import annotations

import ast
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REQUIRE_TOOLS, require_tool
from reference import (
    DT,
    FUNCTIONS,
    compare_with_reference,
    random_points,
    reference,
    relative_error,
    special_points,
)

from derive.airframes import builtin_airframe
from derive.physics import MODEL_NAMES, build_model

ROOT = Path(__file__).resolve().parent.parent
GENERATED = ROOT / "generated" / "python"
N_RANDOM = 1000


def load(name: str):
    spec = importlib.util.spec_from_file_location(f"generated_{name}", GENERATED / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def scalar_evaluator(module):
    def evaluate(model, what, *args, dt=None):
        lists = [list(map(float, a)) for a in args]
        out = module.rk4(*lists, dt) if what == "rk4" else getattr(module, what)(*lists)
        return (out,) if what in ("f", "rk4", "mixer", "allocate") else out

    return evaluate


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_scalar_module_imports_only_math(name):
    tree = ast.parse((GENERATED / f"{name}.py").read_text())
    imports = {a.name for node in ast.walk(tree) if isinstance(node, ast.Import) for a in node.names}
    imports |= {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert imports == {"math"}


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_scalar_module_constants_come_from_the_model(name):
    module, model = load(name), build_model(name)
    assert (module.NX, module.NU, module.NP) == (model.nx, model.nu, model.np)
    assert module.STATE_NAMES == model.state_names and module.INPUT_NAMES == model.input_names
    assert module.PARAM_NAMES == model.param_names
    assert module.DEFAULT_PARAMS == builtin_airframe().values


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_scalar_python_matches_reference(name):
    model = build_model(name)
    x, u, p = random_points(model, N_RANDOM, seed=100 + MODEL_NAMES.index(name))
    points = [(f"random #{i}", x[:, i], u[:, i], p[:, i]) for i in range(N_RANDOM)] + special_points(model)
    compare_with_reference(scalar_evaluator(load(name)), name, 1e-12, points, np.float64)


def load_numpy(name: str):
    spec = importlib.util.spec_from_file_location(f"generated_{name}_numpy", GENERATED / f"{name}_numpy.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_numpy_batch_matches_reference(name):
    model, ref, batch = build_model(name), reference(name), load_numpy(name)
    x, u, p = random_points(model, N_RANDOM, seed=200 + MODEL_NAMES.index(name))
    expected = ref.expected(x, u, p, DT)
    got = {
        "f": [batch.f(x, u, p)],
        "jacobians": list(batch.jacobians(x, u, p)),
        "f_and_jacobians": list(batch.f_and_jacobians(x, u, p)),
        "rk4": [batch.rk4(x, u, p, DT)],
        "mixer": [batch.mixer(u, p)],
        "allocate": [batch.allocate(expected["mixer"][0][0], p)],
    }
    for what in FUNCTIONS:
        for actual, (value, mag) in zip(got[what], expected[what]):
            assert actual.shape == value.shape, what
            assert relative_error(actual, value, mag).max() <= 1e-12, f"{name} {what}"
    # One state (1-D) with shared parameters also works.
    one = batch.f(x[:, 0], u[:, 0], p[:, 0])
    np.testing.assert_allclose(one, expected["f"][0][0][:, 0], rtol=1e-12, atol=1e-12)


# -- MicroPython -------------------------------------------------------------------------------
RUNNER = ROOT / "tests" / "micropython" / "run.mjs"
PACKAGE = ROOT / "node_modules" / "@micropython" / "micropython-webassembly-pyscript"
FIXED_STATES = 5


def _fixed_points(model):
    x, u, p = random_points(model, FIXED_STATES, seed=300)
    pts = [(x[:, i], u[:, i], p[:, i]) for i in range(FIXED_STATES)]
    return pts + [(x0, u0, p0) for _, x0, u0, p0 in special_points(model)]


def _script(name: str, points) -> str:
    """A script for both interpreters: evaluates every function, prints JSON with repr floats."""
    rows = json.dumps([[list(map(float, x)), list(map(float, u)), list(map(float, p))] for x, u, p in points])
    return f"""
import json
import sys
import {name} as m
print(sys.implementation.name)
out = []
for x, u, p in json.loads('{rows}'):
    xd, A, B = m.f_and_jacobians(x, u, p)
    U = m.mixer(u, p)
    out.append([m.f(x, u, p), m.jacobians(x, u, p)[0], m.jacobians(x, u, p)[1], xd, A, B,
                m.rk4(x, u, p, {DT!r}), U, m.allocate(U, p)])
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


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_micropython_reproduces_cpython(micropython, tmp_path, name):
    script = tmp_path / "check.py"
    script.write_text(_script(name, _fixed_points(build_model(name))))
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
