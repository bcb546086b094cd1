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

import re

import numpy as np
import pytest
from conftest import GENERATED_C, HOVER, PRECISIONS, load, load_numpy, nominal, scalar_evaluator

from derive import casadi_backend
from derive.catalog import ALL_MODELS, build
from derive.codegen import NEAR_ANGLE
from derive.functions import by_name, for_target, jacobian_pattern
from derive.printing import step_angles
from derive.reference import (
    DT,
    inputs_of,
    random_points,
    rate_indices,
    reference,
    relative_error,
    special_points,
)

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


def expected(ref, function: str, args: list, coupled_jacobians: bool = False) -> list[tuple[np.ndarray, np.ndarray]]:
    """The reference's (value, magnitude) pairs; a step is judged on the coupled magnitude
    |x| + dt max|f terms| (Reference.coupled_step_magnitude): rounding in one entry of f reaches
    every entry of the step through the stages.

    With ``coupled_jacobians`` (the float C), each of the step's Jacobians is judged on its own scale
    at the point, the largest term magnitude of any of its entries (at least 1 in A_d, its diagonal):
    a float stage point xt is off by an ulp of x, which moves every entry of the next stage's
    Jacobians by that ulp times their derivatives (table6_plus: A_d[8][3] = -4.3e-4 off by 8e-9 at
    one of the 2000 points, 2.3e-7 of A_d's scale of 1)."""
    if by_name(function).step:
        return [(value, ref.coupled_step_magnitude(*args)) for value in ref.evaluate(function, *args)]
    pairs = ref.expected(function, *args)
    if coupled_jacobians and by_name(function).step_jacobians:
        return [
            (value, np.broadcast_to(size.reshape(-1, size.shape[-1]).max(axis=0), size.shape)) if value.ndim == 3 else (value, size)
            for value, size in pairs
        ]
    return pairs


def _one_ulp_sensitivity(ref, function: str, k: int, args: list, column: int, scale: float) -> float:
    """How far output ``k`` of the exact ``function`` moves, relative to ``scale``, when one entry of x moves
    by one float ulp, the largest over the entries and both directions: what a float evaluation cannot avoid."""
    x, rest = args[0][:, column], [a[:, column] if np.ndim(a) else a for a in args[1:]]
    base = ref.evaluate(function, x, *rest)[k]
    worst = 0.0
    for j in range(x.size):
        for direction in (np.inf, -np.inf):
            moved = x.copy()
            moved[j] = float(np.nextafter(np.float32(x[j]), np.float32(direction)))
            worst = max(worst, float(np.abs(ref.evaluate(function, moved, *rest)[k] - base).max()) / scale)
    return worst


def _within_float_conditioning(ref, function, k, args, per_point, mag, tol) -> np.ndarray:
    """The float C's step Jacobians where they miss ``tol``: accepted (error set to 0) where the exact
    Jacobians move by more than that error under one float ulp of a single state entry, and the error
    stays below 50 tol (a wrong entry would be off by far more). Only the
    singular Euler attitude does that among the test points (theta = 90 degrees of the rigid models:
    A_d moves by 3.4e-4 of its term scale, 6.9e4, and the float C is off by 1.9e-4; B_d by 1.0e-4 and 4.0e-5)."""
    out = per_point.copy()
    for column in np.flatnonzero(per_point > tol):
        scale = float(mag[..., column].max())
        if per_point[column] <= min(50 * tol, _one_ulp_sensitivity(ref, function, k, args, column, scale)):
            out[column] = 0.0
    assert np.count_nonzero(out != per_point) <= 1 + len(per_point) // 1000, "too many ill-conditioned points"
    return out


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
        for k, (value, mag) in enumerate(expected(ref, function, args, coupled_jacobians=implementation == "c_float")):
            assert got[k].shape == value.shape, f"{model.name} {implementation} {function}: shape"
            err = relative_error(got[k], value, mag)
            per_point = err.reshape(-1, err.shape[-1]).max(axis=0)
            if implementation == "c_float" and by_name(function).step_jacobians:
                per_point = _within_float_conditioning(ref, function, k, args, per_point, mag, tol)
            bad = int(per_point.argmax())
            assert per_point[bad] <= tol, (
                f"{model.name} {implementation} {function} output {k} at {labels[bad]}: "
                f"relative error {per_point[bad]:.3g} > {tol:g}"
            )


def test_generated_c_equals_casadi_directly(points, libraries):
    model, _, x, u, p = points
    ref = reference(model)
    for function in ("f", "jacobians", "rk4", "rk4_jacobians") + (("h", "output_jacobians") if model.ny else ()):
        args = inputs_of(model, function, x, u, p)
        mine = evaluate("c_double", model, function, args, libraries)
        theirs = evaluate("casadi", model, function, args, libraries)
        for a, b, (_, mag) in zip(mine, theirs, expected(ref, function, args)):
            # Both are correct to ~1e-15 of the term magnitude, so they agree to twice that.
            assert relative_error(a, b, mag).max() <= 2e-12, f"{model.name} C vs CasADi {function}"


def test_sparse_jacobians_are_casadis_at_every_non_zero_and_nothing_is_left_out(points, libraries):
    """``jacobians_sparse`` against CasADi's algorithmic Jacobians (independent of SymPy's symbolic
    ones, from which the pattern comes), at the 2000 random and the special points: every entry of
    CasADi's A and B outside the pattern is exactly 0, and the double C's, the float C's and the
    Python's values are CasADi's entries at the pattern (2e-12 of the term magnitude in double, the
    float tolerance in float). The pattern the header and the Python modules export is the same."""
    model, _, x, u, p = points
    pattern = jacobian_pattern(model)
    args = [np.asarray(v, dtype=np.float32).astype(float) for v in (x, u, p)]  # the float C's inputs, for all
    dense = evaluate("casadi", model, "jacobians", args, libraries)
    sizes = [mag for _, mag in expected(reference(model), "jacobians", args)]
    n = x.shape[-1]
    sparse = {
        implementation: evaluate(implementation, model, "jacobians_sparse", args, libraries)
        for implementation in ("c_double", "c_float", "python")
    }
    for k, name in enumerate(("A", "B")):
        index = list(pattern[name])
        flat, size = dense[k].reshape(-1, n), sizes[k].reshape(-1, n)
        assert np.count_nonzero(np.delete(flat, index, axis=0)) == 0, f"{model.name}: CasADi's {name} outside the pattern"
        for implementation, outputs in sparse.items():
            tol = PRECISIONS["float"][3] if implementation == "c_float" else 2e-12
            err = relative_error(outputs[k], flat[index], size[index]).max()
            assert err <= tol, f"{model.name} {implementation} {name}_nz: {err:.3g}"
    header = (GENERATED_C / f"{model.name}.h").read_text()
    module = load(model.name)
    for name, index in pattern.items():
        macro = re.search(rf"#define {model.name.upper()}_{name}_NZ_INDEX \{{(.*?)\}}", header, re.DOTALL)
        assert macro and [int(v) for v in re.findall(r"\d+", macro[1])] == list(index), name
        assert re.search(rf"#define {model.name.upper()}_{name}_NNZ {len(index)}\n", header), name
        assert module.__dict__[f"{name}_NZ_INDEX"] == index and module.__dict__[f"{name}_NNZ"] == len(index)
        assert load_numpy(model.name).__dict__[f"{name}_NZ_INDEX"] == index


@pytest.mark.parametrize("qw", [0.0, 1e-7], ids=["zero", "below the floor"])
@pytest.mark.parametrize("name", ["quat_plus", "quat_x", "quat_x_real"])
def test_degenerate_quaternion_is_left_alone_by_every_rk4(name, qw, libraries):
    """A quaternion at or below the renormalization floor (|q|^2 <= 1e-12; here 0 and about 1e-14)
    holds no attitude: C, Python, numpy and CasADi all leave it as it is, and the step's Jacobians
    there (C and Python) are the step's without the projection, as the reference computes them."""
    model = build(name)
    x = np.zeros(model.nx)
    x[model.indices("p", "q", "r")] = [0.5, -0.2, 0.1]
    x[model.unit_quaternion[0]] = qw
    u, p = np.full(model.nu, 200.0), np.array(load(name).DEFAULT_PARAMS)
    (c_next,) = libraries["double"].evaluate(model, "rk4", x, u, p, DT)
    py_next = np.array(load(name).rk4(list(x), list(u), list(p), DT))
    np_next = load_numpy(name).rk4(x, u, p, DT)
    (ca_next,) = casadi_backend.evaluate_batch(model, "rk4", x, u, p, DT)
    for other in (py_next, np_next, ca_next[:, 0]):
        np.testing.assert_allclose(other, c_next, rtol=1e-13, atol=1e-15)
    quaternion = list(model.unit_quaternion)
    assert np.all(np.abs(c_next[quaternion]) < 2e-7) and np.all(np.isfinite(c_next))  # not scaled to |q| = 1
    ref = reference(model)
    expected_jacobians = ref.expected("rk4_and_jacobians", x, u, p, DT)
    for got in (libraries["double"].evaluate(model, "rk4_and_jacobians", x, u, p, DT),
                [np.array(a) for a in load(name).rk4_and_jacobians(list(x), list(u), list(p), DT)]):  # fmt: skip
        np.testing.assert_allclose(got[0], c_next, rtol=1e-13, atol=1e-15)
        for value, (exact, size) in zip(got[1:], expected_jacobians[1:], strict=True):
            assert np.all(np.isfinite(value)) and relative_error(value, exact, size).max() <= 1e-12


@pytest.mark.parametrize("implementation", ["python", "c_double"])
@pytest.mark.parametrize("name", ALL_MODELS)
def test_step_jacobians_equal_central_differences_of_rk4(name, implementation, libraries):
    """The generated Python's and double C's rk4_jacobians (the chain rule through the stages) against
    central differences of their own rk4, at hover and at three random points, column by column. Step h = 1e-6 of
    each variable's scale (at least 1e-6): the differences' error, truncation h^2 |x'''| / 6 plus
    rounding eps |x_next| / h, was measured at up to 6e-7 of the column's largest entry (quat_x_real);
    5e-6 of it is allowed."""
    model = build(name)
    c = scalar_evaluator(load(name)) if implementation == "python" else libraries["double"].evaluate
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


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("name", [m for m in ALL_MODELS if step_angles(build(m))])
def test_the_steps_shared_trigonometry_holds_on_both_sides_of_its_bound(name, precision, libraries):
    """The C rk4 computes the angles' sin and cos once, at x, and at the other three stage points by
    angle addition with short series where the stage moves the angle by at most NEAR_ANGLE, calling
    sin and cos beyond. At one state with large rates, 80 step lengths from 1 ms to 0.2 s take every
    stage increment from far inside the bound to far outside (the test checks that both occur, from
    the reference's own stages), and the step equals the reference's (SymPy lambdify) to the
    cross-implementation tolerance at each."""
    model = build(name)
    ref, tol, dtype = reference(model), PRECISIONS[precision][3], PRECISIONS[precision][1]
    _, x, u, p = special_points(model, nominal(model), HOVER)[0]  # hover: no wind
    angles = list(step_angles(model))
    x, u = x.copy(), u * 1.1
    x[angles] = np.resize([0.7, 0.4, -2.0], len(angles))
    x[model.indices("X_dot", "Y_dot", "Z_dot")] = [3.0, -2.0, 1.0]
    x[rate_indices(model)] = [20.0, -15.0, 8.0]
    x, u, p = (np.asarray(v, dtype=dtype).astype(float) for v in (x, u, p))
    inside = outside = 0
    for dt in np.geomspace(1e-3, 0.2, 80):
        dt = float(np.asarray(dt, dtype=dtype))
        f = lambda s: ref.evaluate("f", s, u, p)[0]
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        for d in np.concatenate([dt / 2 * k1[angles], dt / 2 * k2[angles], dt * k3[angles]]):
            inside, outside = inside + (abs(d) <= NEAR_ANGLE), outside + (abs(d) > NEAR_ANGLE)
        (got,) = libraries[precision].evaluate(model, "rk4", x, u, p, dt)
        (value,) = ref.evaluate("rk4", x, u, p, dt)
        err = relative_error(got, value, ref.coupled_step_magnitude(x, u, p, dt)).max()
        assert err <= tol, f"{name} {precision} rk4 at dt = {dt:g}: relative error {err:.3g} > {tol:g}"
    assert inside >= 30 and outside >= 30, (inside, outside)
