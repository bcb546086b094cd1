"""Every implementation against the one reference, at the same seeded points: SymPy ``lambdify``
(derive.reference) is the reference; CasADi (compiled), the generated C in double and in float,
the generated Python and its numpy batch are checked against it, every declared function that
each one has (derive.functions), at 2000 random points per model plus hover, stopped rotors,
large angles and rates (and theta = 90 degrees for rigid).

Tolerances: 1e-12 in double, 1e-5 in float (see conftest.PRECISIONS), relative to the term
magnitude of each entry (derive.reference). The generated C is also compared with CasADi directly,
the two compiled implementations users pick between.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import HOVER, PRECISIONS, load, load_numpy, nominal, scalar_evaluator

from derive import casadi_backend
from derive.catalog import ALL_MODELS, build
from derive.functions import by_name, for_target
from derive.reference import DT, inputs_of, random_points, reference, relative_error, special_points

N = 1000
#: Two seeded samples of N points per model: the seeds the separate C and cross-implementation tests
#: used before they were merged here, so every implementation now sees both (2000 random points).
SEEDS = (0, 500)
#: implementation -> (target in derive.functions, tolerance, numpy dtype of its inputs)
IMPLEMENTATIONS = {
    "c_double": ("c_double", PRECISIONS["double"][3], np.float64),
    "c_float": ("c_float", PRECISIONS["float"][3], np.float32),
    "python": ("python", 1e-12, np.float64),
    "numpy": ("numpy", 1e-12, np.float64),
    "casadi": ("casadi", 1e-12, np.float64),
}


@pytest.fixture(scope="module", params=ALL_MODELS)
def points(request):
    """2000 seeded random points and the special points of one model, as state-major columns."""
    model = build(request.param)
    samples = [random_points(model, N, seed=s + ALL_MODELS.index(model.name), nominal=nominal(model)) for s in SEEDS]
    x, u, p = (np.concatenate([sample[k] for sample in samples], axis=1) for k in range(3))
    labels = [f"random #{i} of seed {s} + model index" for s in SEEDS for i in range(N)]
    for label, x0, u0, p0 in special_points(model, nominal(model), HOVER):
        labels.append(label)
        x, u, p = np.column_stack([x, x0]), np.column_stack([u, u0]), np.column_stack([p, p0])
    return model, labels, x, u, p


def _per_point(evaluate, model, function, args):
    """Call a one-point evaluator at every column; outputs stacked with the batch axis last."""
    n = args[0].shape[-1]
    columns = [evaluate(model, function, *[a[:, i] if np.ndim(a) else a for a in args]) for i in range(n)]
    return [np.stack([np.asarray(c[k], dtype=float) for c in columns], axis=-1) for k in range(len(columns[0]))]


def evaluate(implementation: str, model, function: str, args: list, libraries) -> list[np.ndarray]:
    """One implementation of ``function`` at every column of ``args`` (declared shapes, batch last)."""
    if implementation in ("c_double", "c_float"):
        lib = libraries[implementation.removeprefix("c_")]
        return _per_point(lib.evaluate, model, function, args)
    if implementation == "python":
        return _per_point(scalar_evaluator(load(model.name)), model, function, args)
    if implementation == "numpy":
        out = getattr(load_numpy(model.name), function)(*args)
        return [np.asarray(o, dtype=float) for o in (out if isinstance(out, tuple) else (out,))]
    out = casadi_backend.evaluate_batch(model, function, *args)
    # CasADi returns vectors as ROWS x N and matrices as N x ROWS x COLS.
    return [o if o.ndim == 2 else np.moveaxis(o, 0, -1) for o in out]


def expected(ref, function: str, args: list) -> list[tuple[np.ndarray, np.ndarray]]:
    """The reference's (value, magnitude) pairs; a step is judged on the coupled magnitude
    |x| + dt max|f terms| (Reference.coupled_step_magnitude): rounding in one entry of f reaches
    every entry of the step through the stages."""
    if by_name(function).step:
        return [(value, ref.coupled_step_magnitude(*args)) for value in ref.evaluate(function, *args)]
    return ref.expected(function, *args)


@pytest.mark.parametrize("implementation", IMPLEMENTATIONS)
def test_every_implementation_matches_the_reference(points, implementation, libraries):
    model, labels, x, u, p = points
    target, tol, dtype = IMPLEMENTATIONS[implementation]
    # Inputs rounded to the implementation's precision first, so only the arithmetic is compared.
    x, u, p = (np.asarray(v, dtype=dtype).astype(float) for v in (x, u, p))
    ref = reference(model)
    for function in (fn.name for fn in for_target(target, model=model)):  # the reference evaluates every one
        args = [np.asarray(a, dtype=dtype).astype(float) if np.ndim(a) else a for a in inputs_of(model, function, x, u, p)]
        got = evaluate(implementation, model, function, args, libraries)
        for k, (value, mag) in enumerate(expected(ref, function, args)):
            assert got[k].shape == value.shape, f"{model.name} {implementation} {function}: shape"
            err = relative_error(got[k], value, mag)
            per_point = err.reshape(-1, err.shape[-1]).max(axis=0)
            bad = int(per_point.argmax())
            assert per_point[bad] <= tol, (
                f"{model.name} {implementation} {function} output {k} at {labels[bad]}: "
                f"relative error {per_point[bad]:.3g} > {tol:g}"
            )


def test_generated_c_equals_casadi_directly(points, libraries):
    model, _, x, u, p = points
    ref = reference(model)
    for function in ("f", "jacobians", "rk4") + (("h", "output_jacobians") if model.ny else ()):
        args = inputs_of(model, function, x, u, p)
        mine = evaluate("c_double", model, function, args, libraries)
        theirs = evaluate("casadi", model, function, args, libraries)
        for a, b, (_, mag) in zip(mine, theirs, expected(ref, function, args)):
            # Both are correct to ~1e-15 of the term magnitude, so they agree to twice that.
            assert relative_error(a, b, mag).max() <= 2e-12, f"{model.name} C vs CasADi {function}"


@pytest.mark.parametrize("name", ["quat_plus", "quat_x", "quat_x_real"])
def test_degenerate_quaternion_is_left_alone_by_every_rk4(name, libraries):
    """A zero quaternion cannot be renormalized: C, Python, numpy and CasADi all leave it as it is."""
    model = build(name)
    x = np.zeros(model.nx)
    x[model.indices("p", "q", "r")] = [0.5, -0.2, 0.1]
    u, p = np.full(model.nu, 200.0), np.array(load(name).DEFAULT_PARAMS)
    (c_next,) = libraries["double"].evaluate(model, "rk4", x, u, p, DT)
    py_next = np.array(load(name).rk4(list(x), list(u), list(p), DT))
    np_next = load_numpy(name).rk4(x, u, p, DT)
    (ca_next,) = casadi_backend.evaluate_batch(model, "rk4", x, u, p, DT)
    for other in (py_next, np_next, ca_next[:, 0]):
        np.testing.assert_allclose(other, c_next, rtol=1e-13, atol=1e-15)
    quaternion = list(model.unit_quaternion)
    assert np.all(c_next[quaternion] == 0.0) and np.all(np.isfinite(c_next))
    # the step's Jacobians there: the same step, no projection, finite
    step_next, A_d, B_d = (np.array(a) for a in load(name).rk4_and_jacobians(list(x), list(u), list(p), DT))
    np.testing.assert_allclose(step_next, c_next, rtol=1e-13, atol=1e-15)
    assert np.all(np.isfinite(A_d)) and np.all(np.isfinite(B_d))


@pytest.mark.parametrize("name", ALL_MODELS)
def test_step_jacobians_equal_central_differences_of_rk4(name):
    """The generated Python's rk4_jacobians (the chain rule through the stages) against central
    differences of its own rk4, at hover and at three random points, column by column. Step h = 1e-6 of
    each variable's scale (at least 1e-6): the differences' error, truncation h^2 |x'''| / 6 plus
    rounding eps |x_next| / h, was measured at up to 6e-7 of the column's largest entry (quat_x_real);
    5e-6 of it is allowed."""
    model = build(name)
    c = scalar_evaluator(load(name))
    samples = random_points(model, 3, seed=7, nominal=nominal(model))
    hover = special_points(model, nominal(model), HOVER)[0][1:]
    cases = [hover] + [tuple(v[:, i] for v in samples) for i in range(3)]
    for x, u, p in cases:
        A_d, B_d = c(model, "rk4_jacobians", x, u, p, DT)
        for matrix, vector, which in ((A_d, x, 0), (B_d, u, 1)):
            for j in range(vector.size):
                h = 1e-6 * max(1.0, abs(vector[j]))
                plus, minus = vector.copy(), vector.copy()
                plus[j] += h
                minus[j] -= h
                args_plus = (plus, u) if which == 0 else (x, plus)
                args_minus = (minus, u) if which == 0 else (x, minus)
                (up,) = c(model, "rk4", *args_plus, p, DT)
                (down,) = c(model, "rk4", *args_minus, p, DT)
                column = (up - down) / (2 * h)
                scale = np.abs(matrix[:, j]).max() + 1e-12
                assert np.abs(matrix[:, j] - column).max() <= 5e-6 * scale, (name, "A_d" if which == 0 else "B_d", j)
