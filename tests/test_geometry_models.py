"""Models derived for a rotor geometry: the built-in airframes' hexacopter, coaxial octocopter and Iris,
the tilted quad_vtail, the full inertia tensor and each rotor's thrust scale.

Reference values come from outside the derivation: PX4's formula typed independently
(``test_geometry.px4_matrix``), closed forms (the equal-speed hover, Newton's second law with the axes
the file gives), numpy's pseudo-inverse, and the conservation of angular momentum and energy.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
import sympy as sp
from conftest import S, load
from test_geometry import SHIPPED, px4_matrix

from derive import catalog, physics
from derive.airframes import Airframe, AirframeError, builtin_airframe, parse_airframe
from derive.analysis import hover_point, trim
from derive.geometry import builtin_geometry
from derive.options import real_world
from derive.physics import derive_model

#: The built-in airframes with a geometry, their geometry and its scale (the airframe files' own).
AIRFRAMES = {"iris": ("quad_wide", 1.0), "hexa_x": ("hex_x", 0.275), "octa_coax": ("octa_cox", 0.25)}


def params(model, **changes: float) -> list[float]:
    frame = builtin_airframe(catalog.default_airframe(model))
    p = dict(zip(model.param_names, frame.values_for(model.params)))
    p.update(changes)
    return [p[n] for n in model.param_names]


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_generated_effectiveness_is_b_times_px4s_matrix(airframe):
    """The committed Python's ``effectiveness(p)``: b times PX4's matrix of the airframe's geometry at
    its scale, rows Fx, Fy, Fz, Mx, My, Mz (PX4 stacks torque over thrust), to 1e-12 relative."""
    geometry, scale = AIRFRAMES[airframe]
    model = catalog.build(f"quat_{geometry}")
    assert catalog.default_airframe(model) == airframe
    p = params(model)
    E = np.array(load(model.name).effectiveness(p))
    b = builtin_airframe(airframe)["b"]
    np.testing.assert_allclose(E, b * px4_matrix(SHIPPED / f"{geometry}.toml", scale), rtol=0, atol=1e-12 * b)


@pytest.mark.parametrize("name", catalog.GENERATED_GEOMETRY_MODELS + ("rigid_hex_x", "rigid_octa_cox"))
def test_hover_trim_is_equal_speeds_and_the_allocation_its_pseudo_inverse(name):
    """Symmetric geometries hover at equal speeds sqrt(m g / (N b)) (closed form); the allocation is
    numpy's pseudo-inverse of the mixer (the trim's minimum-norm squared speeds)."""
    model = catalog.build(name)
    frame = builtin_airframe(catalog.default_airframe(model))
    p = params(model)
    _, u0 = hover_point(model, p)
    n = model.nrotors
    np.testing.assert_allclose(u0, np.sqrt(frame["m"] * frame["g"] / (n * frame["b"])), rtol=1e-12)
    values = dict(zip(model.p, p))
    mixer = np.array(model.mixer_matrix.xreplace(values), dtype=float)
    allocation = np.array(model.allocation.xreplace(values), dtype=float)
    np.testing.assert_allclose(allocation, np.linalg.pinv(mixer), rtol=1e-10, atol=1e-12 * np.abs(allocation).max())
    np.testing.assert_allclose(mixer @ allocation, np.eye(4), atol=1e-12)


def test_forward_flight_trim_of_a_hexacopter_balances_drag_with_equal_speeds():
    """At 5 m/s the hexacopter pitches nose down by atan(Ax v / (m g)) (the linear drag's closed form)
    with six equal speeds carrying |(Ax v, m g)|."""
    model = catalog.build("quat_hex_x")
    frame = builtin_airframe("hexa_x")
    op = trim(model, params(model), 5.0, 0.0)
    m, g, ax, b = frame["m"], frame["g"], frame["Ax"], frame["b"]
    assert op.theta == pytest.approx(-np.arctan(ax * 5.0 / (m * g)), rel=1e-10)
    np.testing.assert_allclose(op.u, np.sqrt(np.hypot(ax * 5.0, m * g) / (6 * b)), rtol=1e-10)


def test_a_weaker_rotor_changes_the_plant_not_the_allocation():
    """Ct1 = 0.95 (rotor 1 5 % weaker) scales its thrust and thrust's lever by 0.95, not the reaction
    torque b Cm (PX4's formula), and leaves the nominal allocation as the flight controller's mixer is."""
    model = catalog.build("quat_hex_x")
    nominal, weak = params(model), params(model, Ct1=0.95)
    E0, E1 = (np.array(load(model.name).effectiveness(p)) for p in (nominal, weak))
    np.testing.assert_allclose(E1[:5, 0], 0.95 * E0[:5, 0], rtol=1e-15)
    assert E1[5, 0] == E0[5, 0] and np.array_equal(E1[:, 1:], E0[:, 1:])
    generated = load(model.name)
    U = [20.0, 0.1, -0.2, 0.01]
    assert generated.allocate(U, nominal) == generated.allocate(U, weak)


def test_tilted_quad_vtail_produces_the_lateral_force_its_axes_imply():
    """quad_vtail's rear rotors lean sideways: level, at rest, the model's acceleration is
    (g e3 + sum b Ct_i Omega_i^2 a_i) / m in NED (Newton with the file's normalized axes, numpy)."""
    model = derive_model("quat", builtin_geometry("quad_vtail"))
    data = px4_matrix(SHIPPED / "quad_vtail.toml")
    assert np.abs(data[1]).max() > 0.1, "some rotors thrust sideways"
    omegas = np.array([500.0, 520.0, 480.0, 510.0])
    frame = builtin_airframe("os4")
    m, b, g = frame["m"], frame["b"], frame["g"]
    p = dict(zip(model.param_names, frame.with_geometry(builtin_geometry("quad_vtail")).values_for(model.params)))
    state = {S(n): 0.0 for n in model.state_names} | {S("qw"): 1.0}
    values = state | dict(zip(model.u, omegas)) | {S(k): v for k, v in p.items()}
    rhs = np.array(model.rhs.xreplace(values), dtype=float).ravel()
    force = b * data[:3] @ omegas**2
    expected = force / m + [0.0, 0.0, g]
    accel = rhs[[model.index(n) for n in ("X_dot", "Y_dot", "Z_dot")]]
    np.testing.assert_allclose(accel, expected, rtol=1e-12)
    assert abs(accel[1]) > 0.1  # m/s^2 sideways: the tilt is not lost


def test_a_tilted_rotor_spinning_up_keeps_the_total_angular_momentum():
    """The rotor momentum follows each rotor's axis: with the motor lag, spinning quad_vtail's rotors up
    from rest (no thrust: b tiny, no air), the body's momentum I w plus the rotors' h stays zero
    (no external torque): a reaction along each tilted axis, not only about body z."""
    vtail = real_world(
        derive_model("quat", builtin_geometry("quad_vtail"), full_inertia=True), ("lag",), "quat_quad_vtail_lag"
    )
    frame = builtin_airframe("os4").with_geometry(builtin_geometry("quad_vtail"))
    p = dict(zip(vtail.param_names, frame.values_for(vtail.params))) | {"Ixy": 2e-4, "Ixz": -1e-4, "Iyz": 3e-4}
    p.update(b=1e-12, d=1e-15, Jr=6e-5)
    f = sp.lambdify([vtail.x, vtail.u], vtail.rhs.xreplace({S(k): v for k, v in p.items()}), "numpy")
    h = sp.lambdify([vtail.x], vtail.rotor_momentum.xreplace({S(k): v for k, v in p.items()}), "numpy")
    inertia = np.array(vtail.inertia.xreplace({S(k): v for k, v in p.items()}), dtype=float)
    x = np.zeros(vtail.nx)
    x[vtail.index("qw")] = 1.0
    u = np.array([300.0, 320.0, 310.0, 330.0])
    dt, rates = 1e-4, [vtail.index(n) for n in ("p", "q", "r")]
    for _ in range(2000):  # 0.2 s: 16 motor time constants of 12.5 ms
        k1 = f(x, u).ravel()
        k2 = f(x + dt / 2 * k1, u).ravel()
        k3 = f(x + dt / 2 * k2, u).ravel()
        k4 = f(x + dt * k3, u).ravel()
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    body = inertia @ x[rates] + np.asarray(h(x), dtype=float).ravel()
    assert np.abs(np.asarray(h(x), dtype=float)).max() > 1e-3  # the rotors spin
    np.testing.assert_allclose(body, 0.0, atol=1e-9)


def hexa_with_products() -> Airframe:
    """The hexa_x airframe with products of inertia (each within a tenth of the moments)."""
    data = tomllib.loads((SHIPPED.parent / "airframes" / "hexa_x.toml").read_text(encoding="utf-8"))
    for key, value in (("Ixy", -2.0e-3), ("Ixz", 1.5e-3), ("Iyz", -1.0e-3)):
        data["parameters"][key] = {"value": value, "unit": "kg m^2", "source": "test"}
    return parse_airframe(data, "hexa_with_products.toml", SHIPPED.parent / "airframes")


def test_full_inertia_tensor_conserves_angular_momentum_and_energy():
    """An airframe with products of inertia gets the full-tensor model (catalog.model_for): torque-free
    (rotors stopped, no rotor inertia), RK4 of its equations keeps the world angular momentum R I w and
    the energy w.I w / 2 (Euler's equations with the full tensor: the diagonal model, which would
    precess differently, is refused for such an airframe)."""
    frame = hexa_with_products()
    model = catalog.model_for("quat_hex_x", frame)
    assert {"Ixy", "Ixz", "Iyz"} <= set(model.param_names) and physics.FULL_INERTIA in model.assumptions
    with pytest.raises(AirframeError, match="declares products of inertia .* diagonal inertia"):
        frame.values_for(catalog.build("quat_hex_x").params)
    values = dict(zip(model.param_names, frame.values_for(model.params))) | {"Jr": 0.0}
    subs = {S(k): v for k, v in values.items()}
    f = sp.lambdify([model.x], model.rhs.xreplace(subs | {w: 0.0 for w in model.u}), "numpy")
    inertia = np.array(model.inertia.xreplace(subs), dtype=float)
    x = np.zeros(model.nx)
    x[model.index("qw")] = 1.0
    rates = [model.index(n) for n in ("p", "q", "r")]
    quat = [model.index(n) for n in ("qw", "qx", "qy", "qz")]
    x[rates] = (1.0, -2.0, 0.5)

    def momentum(state):
        qw, qx, qy, qz = state[quat]
        R = np.array([
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
            [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
            [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)],
        ])  # fmt: skip
        w = state[rates]
        return R @ inertia @ w, w @ inertia @ w / 2

    L0, T0 = momentum(x)
    dt = 1e-3
    for _ in range(2000):  # 2 s
        k1 = f(x).ravel()
        k2 = f(x + dt / 2 * k1).ravel()
        k3 = f(x + dt / 2 * k2).ravel()
        k4 = f(x + dt * k3).ravel()
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[quat] /= np.linalg.norm(x[quat])
    L, T = momentum(x)
    np.testing.assert_allclose(L, L0, rtol=0, atol=1e-9 * np.linalg.norm(L0))
    assert T == pytest.approx(T0, rel=1e-9)


def test_airframe_products_of_inertia_are_checked_as_a_tensor():
    """Ixy, Ixz, Iyz are optional in [parameters]; a tensor that is not positive definite, or whose
    principal moments break the triangle inequality, is refused naming the keys."""
    text = (SHIPPED.parent / "airframes" / "hexa_x.toml").read_text(encoding="utf-8")
    data = tomllib.loads(text)
    data["parameters"]["Ixy"] = {"value": 0.001, "unit": "kg m^2", "source": "test"}
    frame = parse_airframe(data, "hexa_with_products.toml", SHIPPED.parent / "airframes")
    assert frame["Ixy"] == 0.001 and frame["Iyz"] == 0.0
    data["parameters"]["Ixy"] = {"value": 0.05, "unit": "kg m^2", "source": "test"}
    with pytest.raises(AirframeError, match=r"parameters.Ixx .. Izz with Ixy, Ixz, Iyz: the inertia tensor is not positive definite"):
        parse_airframe(data, "bad.toml", SHIPPED.parent / "airframes")
    data["parameters"]["Ixy"] = {"value": 0.001, "unit": "kg", "source": "test"}
    with pytest.raises(AirframeError, match="parameters.Ixy"):
        parse_airframe(data, "bad.toml", SHIPPED.parent / "airframes")


def test_a_geometry_model_needs_an_airframe_with_its_rotors():
    """A hexacopter model with a four-rotor airframe, or with one without a geometry, is refused naming Ct."""
    model = catalog.build("quat_hex_x")
    with pytest.raises(AirframeError, match="no value for Ct5.*declares 4 rotors"):
        builtin_airframe("iris").values_for(model.params)
    with pytest.raises(AirframeError, match="no value for Ct1.*declares no geometry"):
        builtin_airframe("os4").values_for(model.params)


def test_names_with_underscores_work_everywhere():
    """quat_hex_x and rigid_quad_wide: built, their airframe found from the model, not from the name."""
    for name in ("quat_hex_x", "rigid_quad_wide", "quat_octa_cox"):
        model = catalog.build(name)
        assert model.name == name and model.variant == name.split("_")[0]
    assert catalog.default_airframe(catalog.build("rigid_quad_wide")) == "iris"
    assert catalog.custom("quat_hex_x", ("lag", "imu")).name == "quat_hex_x_lag_imu"
