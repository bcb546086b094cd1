"""CasADi functions against SymPy ``lambdify``, finite differences, and the compiled library cache."""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np
import pytest
import sympy as sp
from conftest import OS4, S
from hypothesis import given, settings
from hypothesis import strategies as st

from derive import casadi_backend as cb
from derive.functions import by_name
from derive.physics import MODEL_NAMES, build_model
from derive.reference import assert_close, random_points, random_steps, reference

N_RANDOM = 1000

# Tolerance of every CasADi-against-lambdify comparison, per entry:
#     |a - b| <= 1e-12 * max(1, |b|, magnitude)
# Both sides evaluate the same SymPy tree in double precision and differ only in the order of the
# operations (CasADi's graph against numpy's printed expression) and, for Jacobians, in algorithmic
# against symbolic differentiation. Standard rounding-error analysis bounds such differences by a
# small multiple of eps = 2.2e-16 times the *term magnitude* of the expression (derive.reference),
# not times the result: r' = (Ixx - Iyy) p q / Izz + ... cancels terms of 2e4 to leave 6e-5 at fast
# rates. max(1, ...) keeps an absolute floor for results near zero. 1e-12 is ~4500 eps: room for the
# few dozen operations per entry, and still a million times smaller than any wrong term would be.
RTOL = 1e-12


def close(actual, expected, magnitude, label: str = "") -> None:
    assert_close(actual, expected, magnitude, tol=RTOL, floor=1.0, label=label)


def samples(model, n: int, seed: int) -> tuple[np.ndarray, ...]:
    """The shared seeded sample (rotor speeds 0..700 rad/s) and a step length per point."""
    x, u, p = random_points(model, n, seed, nominal=OS4, rotor_speeds=(0.0, 700.0))
    return x, u, p, random_steps(n, seed)


def expected(model, function: str, *args) -> list[tuple[np.ndarray, np.ndarray]]:
    """The reference's (value, magnitude) pairs, matrices batch-first like the CasADi batch path."""
    pairs = reference(model).expected(function, *args)
    return [(v, m) if v.ndim <= 2 else (np.moveaxis(v, -1, 0), np.moveaxis(m, -1, 0)) for v, m in pairs]


# -- agreement with SymPy ---------------------------------------------------------------------


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_f_jacobians_and_rk4_agree_with_lambdify_at_random_points_and_steps(name):
    """The SX functions (the compiled ones: tests/test_cross_implementations.py), with a different
    step length in every column of the batch."""
    model = build_model(name)
    x, u, p, dt = samples(model, N_RANDOM, seed=MODEL_NAMES.index(name))
    for function, args in (("f", (x, u, p)), ("jacobians", (x, u, p)), ("rk4", (x, u, p, dt))):
        got = cb.evaluate_batch(model, function, *args, compiled=False)
        for k, (out, (value, mag)) in enumerate(zip(got, expected(model, function, *args))):
            close(out, value, mag, f"{name} {function} output {k}")


def _edge_point(draw, name: str) -> tuple[np.ndarray, ...]:
    """One point from the edges: pitch at the Euler singularity, stopped or racing rotors, zero Jr and A."""
    model = build_model(name)

    def floats(lo: float, hi: float) -> st.SearchStrategy[float]:
        return st.floats(lo, hi, allow_nan=False, allow_infinity=False)

    x = np.array(draw(st.lists(floats(-1e3, 1e3), min_size=model.nx, max_size=model.nx)))
    if model.unit_quaternion:
        q = np.array(draw(st.lists(floats(-1, 1), min_size=4, max_size=4)))
        x[list(model.unit_quaternion)] = q / np.linalg.norm(q) if np.linalg.norm(q) > 1e-3 else [1, 0, 0, 0]
    else:
        x[model.index("phi")], x[model.index("psi")] = draw(floats(-np.pi, np.pi)), draw(floats(-np.pi, np.pi))
        # theta on either side of +-90 deg, crossing the 1e-6 guard on cos(theta) of the rigid model
        x[model.index("theta")] = draw(st.sampled_from([1, -1])) * np.pi / 2 + draw(
            floats(-1e-5, 1e-5) | floats(-1.0, 1.0)
        )
    u = np.array(draw(st.lists(floats(0, 3000), min_size=model.nu, max_size=model.nu)))
    p = OS4 * np.array(draw(st.lists(floats(0.1, 10), min_size=model.npar, max_size=model.npar)))
    zeroed = draw(st.sets(st.sampled_from(["Jr", "Ax", "Ay", "Az"])))
    p[[model.param_names.index(k) for k in zeroed]] = 0.0
    dt = draw(floats(1e-6, 0.02))
    return x[:, None], u[:, None], p[:, None], np.array([[dt]])


@pytest.mark.parametrize("name", MODEL_NAMES)
@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(data=st.data())
def test_f_jacobians_and_rk4_agree_with_lambdify_at_edges(name, data):
    x, u, p, dt = _edge_point(data.draw, name)
    model = build_model(name)
    fns, ref = cb.functions(model, compiled=False), reference(model)
    ((f, f_mag),) = ref.expected("f", x, u, p)
    close(fns["f"](x, u, p).full(), f, f_mag, "f")
    A, B = fns["jacobians"](x, u, p)
    for got, (value, mag) in zip((A, B), ref.expected("jacobians", x, u, p)):
        close(got.full(), value[..., 0], mag[..., 0], "jacobians")
    # RK4 is accurate, and two correct implementations agree to rounding, only for dt |lambda| below
    # about 1; beyond it their rounding differences grow like (dt |lambda|)^4. Hold dt |lambda| <= 0.5.
    radius = float(np.max(np.abs(np.linalg.eigvals(A.full()))))
    dt = dt * min(1.0, 0.5 / radius) if radius > 0 else dt
    ((x_next, mag),) = ref.expected("rk4", x, u, p, dt)
    close(fns["rk4"](x, u, p, dt).full(), x_next, mag, "rk4")


def central_differences(model, function: str, x, u, p, dt, wrt: int) -> np.ndarray:
    """Central differences of ``function``'s first output with respect to input ``wrt`` (0: x, 1: u).

    All 2 * n * N perturbed points go through one batch call. The step 6e-6 * max(1, |v|) is about
    eps^(1/3), which balances truncation (h^2 f''' / 6) against rounding (eps |f| / h).
    """
    args = [x, u, p, dt][: 4 if function == "rk4" else 3]
    base = args[wrt]
    n_var, n = base.shape
    h = 6e-6 * np.maximum(1.0, np.abs(base))
    columns = []
    for sign in (1, -1):
        for j in range(n_var):
            moved = base.copy()
            moved[j] += sign * h[j]
            columns.append(moved)
    stacked = [np.tile(a, 2 * n_var) for a in args]
    stacked[wrt] = np.concatenate(columns, axis=1)
    (out,) = cb.evaluate_batch(model, function, *stacked, compiled=False)
    plus, minus = np.split(out, 2, axis=1)
    diff = (plus - minus).reshape(out.shape[0], n_var, n) / (2 * h[None])
    return diff.transpose(2, 0, 1)  # N x rows x n_var, like the Jacobian batches


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_jacobians_agree_with_central_differences(name):
    model = build_model(name)
    x, u, p, dt = samples(model, 100, seed=100 + MODEL_NAMES.index(name))
    if not model.unit_quaternion:
        theta = model.index("theta")  # pitch away from +-90 deg, where finite differences cross the guard
        x[theta] = np.clip(x[theta], -1.0, 1.0)
    A, B = cb.evaluate_batch(model, "jacobians", x, u, p, compiled=False)
    A_d, B_d = cb.evaluate_batch(model, "rk4_jacobians", x, u, p, dt, compiled=False)
    # Finite differences are good to about eps^(2/3) ~ 4e-11 of the function's scale; entries here
    # reach 1e3 (rates times inertia ratios), so 1e-6 relative to max(1, row max) is what they allow.
    for exact, function, wrt in ((A, "f", 0), (B, "f", 1), (A_d, "rk4", 0), (B_d, "rk4", 1)):
        approx = central_differences(model, function, x, u, p, dt, wrt)
        scale = np.maximum(1.0, np.abs(exact).max(axis=2, keepdims=True))
        assert np.all(np.abs(exact - approx) <= 1e-6 * scale), f"{function} d/d{'xu'[wrt]}"


# -- the walker -------------------------------------------------------------------------------


def test_walker_translates_every_supported_node():
    a, b = S("a"), S("b")
    exprs = [
        a**3 + (a + 3) ** -2 + sp.sqrt(b) + 1 / sp.sqrt(b) + b ** sp.Rational(3, 2) + (a**2 + 1) ** b,
        sp.sin(a) * sp.cos(b) - sp.tan(a) + sp.Abs(a - b) + sp.Float(0.25) * sp.pi + sp.Rational(1, 3),
        sp.Piecewise(
            (a, a > b),
            (b, sp.And(a <= 0, sp.Ne(b, 1))),
            (2 * a, sp.Or(sp.Eq(a, 0), sp.Not(b < 3))),
            (-a, True),
        ),
        sp.Piecewise((a, sp.Abs(sp.cos(a)) >= sp.Rational(1, 10**6)), (sp.Rational(1, 10**6), True)),
    ]
    sa, sb = ca.SX.sym("a"), ca.SX.sym("b")
    fn = ca.Function("walk", [sa, sb], cb.sympy_to_casadi(exprs, {a: sa, b: sb}))
    ref = sp.lambdify([a, b], exprs, "math")
    for va, vb in [(0.7, 2.0), (-0.3, 0.5), (0.0, 4.0), (-1.2, 1.0), (np.pi / 2, 2.5)]:
        got = [float(v) for v in fn(va, vb)]
        np.testing.assert_allclose(got, ref(va, vb), rtol=1e-14)


def test_walker_names_the_unsupported_node():
    a = S("a")
    with pytest.raises(cb.UnsupportedExpressionError, match=r"SymPy node exp \(exp\(a\)\)"):
        cb.sympy_to_casadi([sp.sin(a) + sp.exp(a)], {a: ca.SX.sym("a")})
    with pytest.raises(cb.UnsupportedExpressionError, match="free symbol c"):
        cb.sympy_to_casadi([a + S("c")], {a: ca.SX.sym("a")})
    with pytest.raises(cb.UnsupportedExpressionError, match="non-finite"):
        cb.sympy_to_casadi([a + sp.oo], {a: ca.SX.sym("a")})


def _count(fn: ca.Function, op: int) -> int:
    return sum(fn.instruction_id(k) == op for k in range(fn.n_instructions()))


@pytest.mark.parametrize("name", ["table6_plus", "rigid_x"])
def test_shared_subexpressions_stay_shared(name):
    # sin and cos of phi, theta, psi occur dozens of times in the SymPy tree; memoizing the walk on
    # the node makes each one CasADi node: three sines and three cosines in f.
    f = cb.functions(build_model(name), compiled=False)["f"]
    assert (_count(f, ca.OP_SIN), _count(f, ca.OP_COS)) == (3, 3)


# -- batch path, RK4 ---------------------------------------------------------------------------


@pytest.mark.parametrize("n", [5, 128, 130])  # one map of single calls; whole blocks; padded blocks
def test_batch_matches_single_calls_and_broadcasts_a_single_column(n):
    model = build_model("quat_plus")
    x, u, _, _ = samples(model, n, seed=7)
    fns = cb.functions(model, compiled=False)
    for function in fns.single:
        # p shared by every point (one column); a function of p alone takes it per point
        values = {"x": x, "u": u, "p": OS4 if by_name(function).inputs != ("p",) else np.tile(OS4[:, None], n), "dt": 0.01}
        args = [values[a] for a in by_name(function).inputs]
        batched = cb.evaluate_batch(model, function, *args, compiled=False)
        for k in (0, n // 2, n - 1):
            single = fns[function].call([a[:, k] if np.ndim(a) == 2 else a for a in args])
            for out, ref in zip(batched, single):
                point = (
                    out[:, k] if out.ndim == 2 else out[k]
                )  # vectors are ROWS x N, matrices N x ROWS x COLS
                np.testing.assert_array_equal(point, ref.full().reshape(point.shape))
    (stepped,) = cb.evaluate_batch(model, "rk4", x, u, OS4, 0.01, compiled=False)
    quaternion = list(model.unit_quaternion)
    np.testing.assert_allclose(np.linalg.norm(stepped[quaternion], axis=0), 1.0, rtol=0, atol=3e-16)  # renormalized


# -- compiled library --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def compiler():
    path = cb.find_compiler()
    if path is None:
        pytest.skip("no C compiler: install gcc or clang (the SX fallback is tested separately)")
    return path


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_compiled_and_sx_functions_give_identical_numbers(name, compiler):
    model = build_model(name)
    compiled, sx = cb.functions(model), cb.functions(model, compiled=False)
    assert compiled.compiled and not sx.compiled
    assert compiled.library.parent == cb.BUILD_DIR
    x, u, p, dt = samples(model, 200, seed=200 + MODEL_NAMES.index(name))
    assert list(compiled.single) == list(sx.single) == [
        "f", "jacobians", "rk4", "rk4_jacobians", "effectiveness", "parameter_jacobian",
    ]  # fmt: skip
    for function in sx.single:
        args = [{"x": x, "u": u, "p": p, "dt": dt}[a] for a in by_name(function).inputs]
        fast = cb.evaluate_batch(model, function, *args)
        slow = cb.evaluate_batch(model, function, *args, compiled=False)
        for a, b in zip(fast, slow):
            np.testing.assert_array_equal(a, b)  # -ffp-contract=off: bit for bit
        one = [v[:, 0] for v in args]  # and the single (unmapped) functions
        for a, b in zip(compiled[function].call(one), sx[function].call(one)):
            np.testing.assert_array_equal(a.full(), b.full())


def test_library_cache_reuses_the_build(tmp_path, compiler, monkeypatch):
    assert cb.functions(build_model("table6_plus")) is cb.functions(build_model("table6_plus"))  # once per process
    fns = cb.functions(build_model("table6_plus"), compiled=False).all()
    first = cb.build_library(fns, "table6_plus", tmp_path, compiler)
    stamp = first.stat().st_mtime_ns

    def no_compiling(*args):
        raise AssertionError("the cached library was rebuilt")

    monkeypatch.setattr(cb, "_compile", no_compiling)
    second = cb.build_library(fns, "table6_plus", tmp_path, compiler)
    assert second == first and second.stat().st_mtime_ns == stamp
    assert sorted(p.suffix for p in tmp_path.iterdir()) == [".c", ".lock", ".so"]  # the lock stays: see build_library
    # A different model is different C, hence a different hash and a new build.
    with pytest.raises(AssertionError, match="rebuilt"):
        cb.build_library(cb.functions(build_model("table6_x"), compiled=False).all(), "table6_x", tmp_path, compiler)


def test_without_a_compiler_the_sx_functions_are_used_and_said_once(monkeypatch):
    monkeypatch.setattr(cb, "find_compiler", lambda: None)
    cb._warn_no_compiler.cache_clear()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            first = cb.functions.__wrapped__(build_model("table6_plus"))  # bypass the per-process cache
            second = cb.functions.__wrapped__(build_model("nearhover_plus"))
        assert not first.compiled and not second.compiled
        assert len(caught) == 1 and "no C compiler" in str(caught[0].message)
    finally:
        cb._warn_no_compiler.cache_clear()
