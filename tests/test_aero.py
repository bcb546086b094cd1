"""The aerodynamic options (derive/aero.py) against closed forms.

Every expected value is typed here from its source, not taken from derive: RotorPy's rotor drag
``-Omega_i K v`` summed over the rotors (rotorpy/vehicles/multirotor.py, compute_body_wrench), its yaw
moment ``-k_d l^2 Omega r`` from the tangential hub airspeed ``w x r_i``, RotorPy's parasitic drag
``-|v| C v`` at a 3-4-12 airspeed (|v| = 13), and Cheeseman & Bennett's ground-effect factor
``1 / (1 - (R / (4 z))^2)`` (ARC R&M 3021, 1955). The models are evaluated with ``sympy.lambdify`` of
``Model.rhs`` and with CasADi's algorithmic Jacobians, and the generated C of one combination is
compiled and compared with them.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import sympy as sp
from conftest import PRECISIONS, STRICT, build_c_library, nominal

from derive import aero, casadi_backend, codegen, options, render
from derive.airframes import builtin_airframe
from derive.catalog import custom
from derive.physics import MODEL_NAMES, build_model
from derive.reference import random_points, reference, relative_error

VELOCITY = ("X_dot", "Y_dot", "Z_dot")
ALL_OPTIONS = ("lag", "wind", "rotor_drag", "quadratic_drag", "ground_effect")
_LAMBDIFIED: dict[str, object] = {}


def _f(model, x, u, p) -> np.ndarray:
    """xdot of ``model`` by lambdify of its rhs (one point)."""
    if model.name not in _LAMBDIFIED:
        _LAMBDIFIED[model.name] = sp.lambdify([model.x, model.u, model.p], model.rhs, "numpy")
    return np.asarray(_LAMBDIFIED[model.name](x, u, p), dtype=float).ravel()


def _rates(model) -> list[int]:
    names = ("p", "q", "r") if model.has_states("p", "q", "r") else ("phi_dot", "theta_dot", "psi_dot")
    return model.indices(*names)


def _level(model, **states: float) -> np.ndarray:
    """Level, at rest at the origin, unless ``states`` say otherwise (by name)."""
    x = np.zeros(model.nx)
    if model.unit_quaternion:
        x[model.index("qw")] = 1.0
    for name, value in states.items():
        x[model.index(name)] = value
    return x


def _param(model, p: np.ndarray, name: str) -> float:
    return p[model.param_names.index(name)]


def _added(option, base_name: str, x, u):
    """(the option's addition to xdot, the extended model, its nominal p) at x, u."""
    base = build_model(base_name)
    model = option(base)
    p = nominal(model)
    return _f(model, x, u, p) - _f(base, x, u, p[: base.npar]), model, p


# -- rotor drag ------------------------------------------------------------------------------


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_rotor_drag_vanishes_at_hover_in_still_air(name):
    """No airspeed and no rates: every hub is at rest in the air, whatever the attitude and rotor speeds."""
    base = build_model(name)
    x, u, _ = random_points(base, 20, seed=31, nominal=nominal(base))
    x[base.indices(*VELOCITY)] = 0.0
    x[_rates(base)] = 0.0
    for i in range(x.shape[1]):
        added, _, _ = _added(aero.rotor_drag, name, x[:, i], u[:, i])
        assert np.all(added == 0.0)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_rotor_drag_at_a_body_velocity_is_minus_sum_omega_k_v(name):
    """Level (R = I), zero rates, equal rotor speeds: F = -sum(Omega_i) diag(k_d, k_d, k_z) v and, the
    hubs being symmetric about the centre (X and +), no moment about any axis."""
    base = build_model(name)
    v = np.array([2.0, -3.0, 1.5])
    x = _level(base, **dict(zip(VELOCITY, v)))
    speed = 400.0
    added, model, p = _added(aero.rotor_drag, name, x, np.full(base.nu, speed))
    k_d, k_z, m = (_param(model, p, k) for k in ("k_d", "k_z", "m"))
    expected = -4 * speed * np.array([k_d, k_d, k_z]) * v / m
    np.testing.assert_allclose(added[base.indices(*VELOCITY)], expected, rtol=1e-13)
    np.testing.assert_allclose(added[_rates(base)], 0.0, atol=1e-15)


def test_rotor_drag_of_one_front_rotor_yaws_the_vehicle():
    """+ layout, only rotor 1 (front, at (l, 0, 0)) turning, flying east at v: F_1 = -Omega k_d (0, v, 0),
    so M = r_1 x F_1 = (0, 0, -l Omega k_d v) about body z."""
    v, speed = 4.0, 500.0
    added, model, p = _added(
        aero.rotor_drag, "rigid_plus", _level(build_model("rigid_plus"), Y_dot=v), [speed, 0, 0, 0]
    )
    k_d, l, izz = (_param(model, p, k) for k in ("k_d", "l", "Izz"))
    np.testing.assert_allclose(added[model.index("r")], -l * speed * k_d * v / izz, rtol=1e-13)
    np.testing.assert_allclose(added[model.indices("p", "q")], 0.0, atol=1e-15)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_rotor_drag_damps_a_yaw_rate(name):
    """At rest, yawing at r: each hub moves at w x r_i = r (-y_i, x_i, 0), tangential, |r_i| = l; the
    drag -Omega k_d r l opposes it, so the yaw moment is -4 Omega k_d l^2 r and the net force 0.
    (The Euler-rate models: psi' stands in for r.)"""
    base = build_model(name)
    rate = -2.5
    x = _level(base, **{base.state_names[_rates(base)[2]]: rate})
    speed = 350.0
    added, model, p = _added(aero.rotor_drag, name, x, np.full(base.nu, speed))
    k_d, l, izz = (_param(model, p, k) for k in ("k_d", "l", "Izz"))
    np.testing.assert_allclose(added[_rates(base)[2]], -4 * speed * k_d * l**2 * rate / izz, rtol=1e-13)
    np.testing.assert_allclose(added[base.indices(*VELOCITY)], 0.0, atol=1e-15)


def test_rotor_drag_acts_in_the_body_frame():
    """Rolled 90 degrees, body y points down: descending at w, the hubs see -w along body y, so the
    drag uses k_d (in the rotor plane); level, the same descent is along the rotor axis (k_z)."""
    w, speed = 3.0, 300.0
    for roll, coefficient in ((math.pi / 2, "k_d"), (0.0, "k_z")):
        x = _level(build_model("rigid_x"), phi=roll, Z_dot=w)
        added, model, p = _added(aero.rotor_drag, "rigid_x", x, np.full(4, speed))
        expected = -4 * speed * _param(model, p, coefficient) * w / _param(model, p, "m")
        np.testing.assert_allclose(added[model.index("Z_dot")], expected, rtol=1e-12)
        np.testing.assert_allclose(added[model.indices("X_dot", "Y_dot")], 0.0, atol=1e-15)


@pytest.mark.parametrize(
    "option", [aero.rotor_drag, aero.quadratic_drag], ids=["rotor_drag", "quadratic_drag"]
)
@pytest.mark.parametrize("name", ["nearhover_x", "rigid_plus", "quat_x"])
def test_drag_vanishes_when_the_wind_moves_with_the_vehicle(name, option):
    """v_air = v - v_wind = 0 (and zero rates): no drag, at any attitude."""
    base = options.wind(build_model(name))
    model = option(base)
    x, u, p = random_points(model, 20, seed=32, nominal=nominal(model))
    x[_rates(model)] = 0.0
    for i in range(x.shape[1]):
        u[[model.input_index(f"wind_{a}") for a in "XYZ"], i] = x[model.indices(*VELOCITY), i]
        added = _f(model, x[:, i], u[:, i], p[:, i]) - _f(base, x[:, i], u[:, i], p[: base.npar, i])
        assert np.all(added == 0.0)


# -- quadratic drag --------------------------------------------------------------------------


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_quadratic_drag_is_minus_speed_times_c_v(name):
    """Level, v = (3, -4, 12) m/s, |v| = 13: F = -13 diag(c_dx, c_dy, c_dz) v (eps^2 = 1e-12 moves
    |v| by 4e-14), and no moment."""
    base = build_model(name)
    v = np.array([3.0, -4.0, 12.0])
    added, model, p = _added(
        aero.quadratic_drag, name, _level(base, **dict(zip(VELOCITY, v))), np.full(base.nu, 300.0)
    )
    c = np.array([_param(model, p, f"c_d{a}") for a in "xyz"])
    np.testing.assert_allclose(
        added[base.indices(*VELOCITY)], -13.0 * c * v / _param(model, p, "m"), rtol=1e-13
    )
    assert np.all(added[_rates(base)] == 0.0)


def test_quadratic_drag_acts_in_the_body_frame():
    """Rolled 90 degrees, a descent at w is along body y (c_dy); level, along body z (c_dz): -c w^2."""
    w = 6.0
    for roll, coefficient in ((math.pi / 2, "c_dy"), (0.0, "c_dz")):
        x = _level(build_model("quat_x"), Z_dot=w)
        x[list(build_model("quat_x").unit_quaternion)] = [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0]
        added, model, p = _added(aero.quadratic_drag, "quat_x", x, np.full(4, 300.0))
        expected = -_param(model, p, coefficient) * w * w / _param(model, p, "m")
        np.testing.assert_allclose(added[model.index("Z_dot")], expected, rtol=1e-12)
        np.testing.assert_allclose(added[model.indices("X_dot", "Y_dot")], 0.0, atol=1e-15)


@pytest.mark.parametrize("name", ["table6_x", "rigid_x", "quat_plus"])
def test_quadratic_drag_jacobian_is_finite_at_zero_airspeed(name):
    """|v| v has the Jacobian 0 at v = 0; with eps it is eps C (scaled by R and 1/m): finite, and
    within eps c / m of the base model's, both in the symbolic Jacobian the generated code prints and
    in CasADi's algorithmic one."""
    base = build_model(name)
    model = aero.quadratic_drag(options.wind(base))
    p = nominal(model)
    x = _level(model, X_dot=1.5, Z_dot=-2.0)
    u = np.full(model.nu, 300.0)
    u[[model.input_index(f"wind_{a}") for a in "XYZ"]] = [1.5, 0.0, -2.0]  # zero airspeed
    symbolic = sp.lambdify([model.x, model.u, model.p], model.rhs.jacobian(model.x), "numpy")(x, u, p)
    A, B = (np.asarray(m) for m in casadi_backend.functions(model, compiled=False)["jacobians"](x, u, p))
    A_base = np.asarray(
        casadi_backend.functions(options.wind(base), compiled=False)["jacobians"](x, u, p[: base.npar])[0]
    )
    bound = (
        float(aero.AIRSPEED_EPSILON) * max(_param(model, p, f"c_d{a}") for a in "xyz") / _param(model, p, "m")
    )
    for jacobian in (np.asarray(symbolic, dtype=float), A):
        assert np.all(np.isfinite(jacobian))
        np.testing.assert_allclose(jacobian, A_base, rtol=0, atol=1.01 * bound)
    assert np.all(np.isfinite(B))


# -- ground effect ---------------------------------------------------------------------------


def _thrust_factor(name: str, height: float) -> tuple[float, float, float]:
    """(factor, R_p, cap) read off the Z row at level hover: Z'' = g - factor U1 / m."""
    base = build_model(name)
    x = _level(base, Z=-height)
    added, model, p = _added(aero.ground_effect, name, x, np.full(base.nu, 300.0))
    plain = _f(base, x, np.full(base.nu, 300.0), p[: base.npar])[base.index("Z_dot")] - _param(model, p, "g")
    assert np.all(added[_rates(base)] == 0.0)  # the torques are not scaled
    return (
        1.0 + added[base.index("Z_dot")] / plain,
        _param(model, p, "R_p"),
        _param(model, p, "ground_effect_max_gain"),
    )


@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize("ratio", [0.5, 0.75, 1.0, 2.0, 5.0])
def test_ground_effect_is_cheeseman_bennett_above_the_cap(name, ratio):
    radius = builtin_airframe()["R_p"]
    factor, _, _ = _thrust_factor(name, ratio * radius)
    np.testing.assert_allclose(factor, 1.0 / (1.0 - (1.0 / (4.0 * ratio)) ** 2), rtol=1e-13)


def test_ground_effect_tends_to_one_far_away():
    radius = builtin_airframe()["R_p"]
    factor, _, _ = _thrust_factor("rigid_x", 100 * radius)
    np.testing.assert_allclose(factor, 1.0 / (1.0 - (1.0 / 400.0) ** 2), rtol=1e-13)
    assert abs(factor - 1.0) < 1e-5


@pytest.mark.parametrize("name", ["table6_plus", "rigid_x", "quat_x"])
@pytest.mark.parametrize("ratio", [0.4, 0.25, 0.1, 0.0, -0.5])
def test_ground_effect_is_capped_near_and_below_the_ground(name, ratio):
    """The factor 1 + gain is reached at z = (R / 4) sqrt(1 + 1 / gain) (0.433 R for 0.5) and held
    below it: at the formula's pole R / 4, on the ground (z = 0) and beneath it."""
    radius = builtin_airframe()["R_p"]
    factor, _, cap = _thrust_factor(name, ratio * radius)
    assert 0.25 * math.sqrt(1 + 1 / cap) > 0.4  # every ratio here is below the cap's height
    assert factor == pytest.approx(1.0 + cap, rel=1e-13)


def test_ground_effect_scales_the_tilted_thrust_and_is_finite_on_the_ground():
    """At rest (no air resistance), v' - g e3 is the thrust R (-U1 e3) / m: the option multiplies it
    by the factor whatever the attitude, leaves the rate rows alone, and f and its Jacobians are
    finite at Z = 0."""
    base = build_model("quat_x")
    model = aero.ground_effect(base)
    x, u, p = random_points(model, 20, seed=33, nominal=nominal(model))
    velocity, g = model.indices(*VELOCITY), np.array([0.0, 0.0, 1.0])
    for i in range(x.shape[1]):
        x[velocity, i] = 0.0
        radius = _param(model, p[:, i], "R_p")
        x[model.index("Z"), i] = -radius  # factor 1 / (1 - 1/16) = 16 / 15
        with_ge = _f(model, x[:, i], u[:, i], p[:, i])
        plain = _f(base, x[:, i], u[:, i], p[: base.npar, i])
        gravity = _param(model, p[:, i], "g") * g
        np.testing.assert_allclose(
            with_ge[velocity] - gravity, 16 / 15 * (plain[velocity] - gravity), rtol=1e-12, atol=1e-12
        )
        np.testing.assert_array_equal(with_ge[_rates(model)], plain[_rates(model)])
    x0 = _level(model)
    A, B = casadi_backend.functions(model, compiled=False)["jacobians"](x0, u[:, 0], p[:, 0])
    symbolic = sp.lambdify([model.x, model.u, model.p], model.rhs.jacobian(model.x), "numpy")(
        x0, u[:, 0], p[:, 0]
    )
    for values in (
        _f(model, x0, u[:, 0], p[:, 0]),
        np.asarray(A),
        np.asarray(B),
        np.asarray(symbolic, dtype=float),
    ):
        assert np.all(np.isfinite(values))


# -- the options together, through the catalog and the code generator ------------------------


def test_options_must_come_before_the_accelerometer():
    """Applied after imu, the accelerometer would not measure the new force: refused, naming the fix."""
    for option in (aero.rotor_drag, aero.quadratic_drag, aero.ground_effect):
        with pytest.raises(ValueError, match="before the imu option"):
            option(options.imu(build_model("rigid_x")))


@pytest.mark.parametrize("name", ["table6_x", "rigid_plus", "quat_x"])
def test_accelerometer_before_which_the_drags_were_applied_measures_them(name):
    """imu after the drag and ground-effect options: y_accel = R^T (v' - g e3) + bias at random points
    (half of them near the ground), v' from f."""
    model = options.imu(aero.ground_effect(aero.quadratic_drag(aero.rotor_drag(options.wind(build_model(name))))))
    x, u, p = _near_ground(model, 30, seed=34)
    outputs = sp.lambdify([model.x, model.u, model.p], model.outputs_eq, "numpy")
    rotation = sp.lambdify([model.x], model.rotation, "numpy")
    accel = [model.output_names.index(f"accel_{a}") for a in "xyz"]
    bias = [model.param_names.index(f"accel_bias_{a}") for a in "xyz"]
    for i in range(x.shape[1]):
        xdot = _f(model, x[:, i], u[:, i], p[:, i])[model.indices(*VELOCITY)]
        expected = rotation(x[:, i]).T @ (xdot - [0.0, 0.0, _param(model, p[:, i], "g")]) + p[bias, i]
        got = np.asarray(outputs(x[:, i], u[:, i], p[:, i]), dtype=float).ravel()[accel]
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-11 * (1 + np.abs(xdot).max()))


def _near_ground(model, n: int, seed: int):
    """random_points, with half the heights within a metre of the ground (the ground effect's range)."""
    x, u, p = random_points(model, n, seed=seed, nominal=nominal(model))
    x[model.index("Z"), : n // 2] = np.random.default_rng(seed).uniform(-1.0, 0.05, n // 2)
    return x, u, p


def test_random_points_sample_every_aero_option():
    model = custom("rigid_x", ALL_OPTIONS)
    x, u, p = _near_ground(model, 50, seed=35)
    assert p.shape == (model.npar, 50)
    for i in range(x.shape[1]):
        assert np.all(np.isfinite(_f(model, x[:, i], u[:, i], p[:, i])))


@pytest.fixture(scope="module")
def generated_c(tmp_path_factory):
    """The C of rigid_x with every aero option, written by the renderer into a temporary folder."""
    model = custom("rigid_x", ALL_OPTIONS)
    root = tmp_path_factory.mktemp("aero_c")
    render.write_outputs(codegen.c_outputs(model, builtin_airframe()), root, remove_stale=False)
    return model, root / "generated" / "c"


@pytest.fixture(scope="module")
def aero_libraries(generated_c, tmp_path_factory):
    """That C compiled once per precision (STRICT -O2 -fPIC, each file's stderr empty: conftest's
    build_c_library), for the warning check and the numbers alike."""
    model, folder = generated_c
    out = tmp_path_factory.mktemp("aero_lib")
    return {
        precision: build_c_library(
            [folder / f"{model.name}{suffix}.c"], out / f"libaero_{precision}.so", precision, include=folder
        )
        for precision, (suffix, *_) in PRECISIONS.items()
    }


@pytest.mark.parametrize("precision", PRECISIONS)
def test_generated_c_of_the_aero_options_compiles_warning_free(generated_c, aero_libraries, precision):
    """STRICT at -O2 with no diagnostic: the build of the library the numbers below come from."""
    model, folder = generated_c
    source = folder / f"{model.name}{PRECISIONS[precision][0]}.c"
    library = aero_libraries[precision]
    assert library.sources == [source] and library.flags[: len(STRICT) + 1] == [*STRICT, "-O2"]
    if precision == "float":  # -Wdouble-promotion catches double arithmetic; no double libm call either
        assert not re.search(r"\b(sqrt|sin|cos|fabs|pow)\(", source.read_text())


@pytest.mark.parametrize("precision", PRECISIONS)
def test_generated_c_of_the_aero_options_matches_the_reference(generated_c, aero_libraries, precision):
    """f and its Jacobians of the compiled C against lambdify of the model, near the ground too."""
    model, _ = generated_c
    _, dtype, _, tol = PRECISIONS[precision]
    lib = aero_libraries[precision]
    x, u, p = (v.astype(dtype).astype(float) for v in _near_ground(model, 200, seed=36))
    ref = reference(model)
    for function in ("f", "jacobians"):
        for k, (value, magnitude) in enumerate(ref.expected(function, x, u, p)):
            got = np.stack(
                [lib.evaluate(model, function, x[:, i], u[:, i], p[:, i])[k] for i in range(x.shape[1])],
                axis=-1,
            )
            err = relative_error(got, value, magnitude)
            assert err.max() <= tol, f"{function} output {k}: relative error {err.max():.3g} > {tol:g}"
