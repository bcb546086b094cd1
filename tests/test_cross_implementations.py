"""Every implementation at the same 1000 seeded points per model: SymPy lambdify (the reference),
CasADi (compiled), the generated C in double and in float, the generated Python and its numpy batch.

Each is checked against the reference (tolerances as in tests/reference.py: 1e-12 in double, 1e-5
in float, relative to the term magnitude), and the generated C directly against CasADi, the two
compiled implementations users pick between.
"""

from __future__ import annotations

import numpy as np
import pytest
from reference import DT, compare_with_reference, random_points, reference, relative_error, special_points
from test_codegen_c import PRECISIONS, libraries  # noqa: F401  (the compiled-library fixture)
from test_codegen_python import load, load_numpy, scalar_evaluator

from derive import casadi_backend
from derive.physics import MODEL_NAMES, build_model

N = 1000


@pytest.fixture(scope="module", params=MODEL_NAMES)
def points(request):
    name = request.param
    x, u, p = random_points(build_model(name), N, seed=500 + MODEL_NAMES.index(name))
    return name, x, u, p


def casadi_outputs(name, x, u, p):
    (f,) = casadi_backend.evaluate_batch(name, "f", x, u, p)
    A, B = casadi_backend.evaluate_batch(name, "jacobians", x, u, p)
    (x_next,) = casadi_backend.evaluate_batch(name, "rk4", x, u, p, DT)
    # CasADi returns matrices as N x rows x cols; the reference is rows x cols x N.
    return {"f": f, "A": np.moveaxis(A, 0, -1), "B": np.moveaxis(B, 0, -1), "rk4": x_next}


def test_casadi_matches_the_reference(points):
    name, x, u, p = points
    ref = reference(name).expected(x, u, p, DT)
    got = casadi_outputs(name, x, u, p)
    pairs = {"f": ref["f"][0], "A": ref["jacobians"][0], "B": ref["jacobians"][1], "rk4": ref["rk4"][0]}
    for key, (value, mag) in pairs.items():
        assert relative_error(got[key], value, mag).max() <= 1e-12, f"{name} CasADi {key}"


@pytest.mark.parametrize("precision", PRECISIONS)
def test_generated_c_matches_the_reference(points, libraries, precision):  # noqa: F811
    name, x, u, p = points
    lib = libraries[precision]
    pts = [(f"random #{i}", x[:, i], u[:, i], p[:, i]) for i in range(N)]
    compare_with_reference(lib.evaluate, name, PRECISIONS[precision][3], pts, lib.dtype)


def test_generated_python_and_numpy_match_the_reference(points):
    name, x, u, p = points
    pts = [(f"random #{i}", x[:, i], u[:, i], p[:, i]) for i in range(N)]
    compare_with_reference(scalar_evaluator(load(name)), name, 1e-12, pts, np.float64)
    ref = reference(name).expected(x, u, p, DT)
    batch = load_numpy(name)
    value, mag = ref["f"][0]
    assert relative_error(batch.f(x, u, p), value, mag).max() <= 1e-12
    for got, (value, mag) in zip(batch.jacobians(x, u, p), ref["jacobians"]):
        assert relative_error(got, value, mag).max() <= 1e-12


def test_generated_c_equals_casadi_directly(points, libraries):  # noqa: F811
    name, x, u, p = points
    model, lib = build_model(name), libraries["double"]
    ref = reference(name).expected(x, u, p, DT)
    theirs = casadi_outputs(name, x, u, p)
    ours = {"f": [], "A": [], "B": [], "rk4": []}
    for i in range(N):
        (f,) = lib.evaluate(model, "f", x[:, i], u[:, i], p[:, i])
        A, B = lib.evaluate(model, "jacobians", x[:, i], u[:, i], p[:, i])
        (x_next,) = lib.evaluate(model, "rk4", x[:, i], u[:, i], p[:, i], dt=DT)
        for key, value in zip(("f", "A", "B", "rk4"), (f, A, B, x_next)):
            ours[key].append(value)
    mags = {"f": ref["f"][0][1], "A": ref["jacobians"][0][1], "B": ref["jacobians"][1][1], "rk4": ref["rk4"][0][1]}
    for key, values in ours.items():
        mine = np.stack(values, axis=-1)
        # Both are correct to ~1e-15 of the term magnitude, so they agree to twice that.
        assert relative_error(mine, theirs[key], mags[key]).max() <= 2e-12, f"{name} C vs CasADi {key}"


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_casadi_matches_the_reference_at_special_points(name):
    """Hover, large angles, zero rotor speed (and theta = 90 degrees for rigid), as for C and Python."""
    model = build_model(name)
    points = special_points(model)
    x, u, p = (np.stack([pt[k] for pt in points], axis=1) for k in (1, 2, 3))
    ref = reference(name).expected(x, u, p, DT)
    got = casadi_outputs(name, x, u, p)
    pairs = {"f": ref["f"][0], "A": ref["jacobians"][0], "B": ref["jacobians"][1], "rk4": ref["rk4"][0]}
    for key, (value, mag) in pairs.items():
        assert relative_error(got[key], value, mag).max() <= 1e-12, f"{name} CasADi {key}"


@pytest.mark.parametrize("name", ["quat_plus", "quat_x"])
def test_degenerate_quaternion_is_left_alone_by_every_rk4(name, libraries):  # noqa: F811
    """A zero quaternion cannot be renormalized: C, Python, numpy and CasADi all leave it as it is."""
    model = build_model(name)
    x = np.zeros(model.nx)
    x[-3:] = [0.5, -0.2, 0.1]
    u, p = np.full(model.nu, 200.0), np.array(load(name).DEFAULT_PARAMS)
    (c_next,) = libraries["double"].evaluate(model, "rk4", x, u, p, dt=DT)
    py_next = np.array(load(name).rk4(list(x), list(u), list(p), DT))
    np_next = load_numpy(name).rk4(x, u, p, DT)
    (ca_next,) = casadi_backend.evaluate_batch(name, "rk4", x, u, p, DT)
    for other in (py_next, np_next, ca_next[:, 0]):
        np.testing.assert_allclose(other, c_next, rtol=1e-13, atol=1e-15)
    assert np.all(c_next[3:7] == 0.0) and np.all(np.isfinite(c_next))
