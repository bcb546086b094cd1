"""The real-world options (derive/options.py) against closed forms and conservation laws.

Every expected value here comes from an independent source: the closed-form step response of a
linear first-order lag, the conservation of angular momentum of frame plus rotors, the definition of
specific force, the textbook ZYX body-rate map (typed here, not taken from derive.frames), and the
vanishing of a force -A (v - v_wind) at v = v_wind. The generated Python modules (the code users run)
are what is integrated and evaluated.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
from conftest import HOVER, load, nominal

from derive import catalog, options
from derive.airframes import builtin_airframe
from derive.catalog import BASE_MODELS, REAL_WORLD, build
from derive.reference import random_points

REAL = tuple(name for name, (_, chosen) in REAL_WORLD.items() if "lag" in chosen)  # the motor-lag models


def _integrate(module, x, u, p, t_end: float, dt: float) -> list[float]:
    """The generated RK4 step from 0 to t_end (a whole number of steps)."""
    steps = round(t_end / dt)
    assert math.isclose(steps * dt, t_end)
    for _ in range(steps):
        x = module.rk4(x, u, p, dt)
    return x


def _hover_state(model) -> np.ndarray:
    x = np.zeros(model.nx)
    if model.unit_quaternion:
        x[model.index("qw")] = 1.0
    x[model.indices(*(f"Omega{i}" for i in range(1, 5)))] = HOVER
    return x


def _commands(model, omega: float | list[float]) -> np.ndarray:
    u = np.zeros(model.nu)
    u[[model.input_index(f"Omega{i}_cmd") for i in range(1, 5)]] = omega
    return u


@pytest.mark.parametrize("name", REAL)
def test_motor_lag_reaches_63_percent_of_a_step_at_tau(name):
    """Omega' = (c - Omega) / tau from Omega(0) = 0: Omega(tau) = (1 - e^-1) c = 0.632 c."""
    model, module = build(name), load(name)
    p = nominal(model)
    tau = p[model.param_names.index("tau_m")]
    x = _hover_state(model)
    x[model.indices(*(f"Omega{i}" for i in range(1, 5)))] = 0.0
    command = 250.0  # inside [Omega_min, Omega_max] = [0, 320] rad/s
    x = _integrate(module, list(x), list(_commands(model, command)), list(p), tau, tau / 200)
    speeds = [x[model.index(f"Omega{i}")] for i in range(1, 5)]
    np.testing.assert_allclose(speeds, (1 - math.exp(-1)) * command, rtol=1e-9)


@pytest.mark.parametrize("name", REAL)
def test_commands_beyond_the_limits_are_clipped(name):
    """A command above Omega_max (below Omega_min) drives the rotor to the limit, not beyond: from
    the hover speed, after ten time constants the speed is limit + (hover - limit) e^-10."""
    model, module = build(name), load(name)
    p = nominal(model)
    tau, high = (p[model.param_names.index(k)] for k in ("tau_m", "Omega_max"))
    x = _hover_state(model)
    u = _commands(model, [1e4, -50.0, 1e4, -50.0])
    x = _integrate(module, list(x), list(u), list(p), 10 * tau, tau / 20)
    speeds = np.array([x[model.index(f"Omega{i}")] for i in range(1, 5)])
    decay = math.exp(-10)
    np.testing.assert_allclose(speeds[[0, 2]], high + (HOVER - high) * decay, rtol=1e-9)
    np.testing.assert_allclose(speeds[[1, 3]], HOVER * decay, rtol=1e-6)  # RK4 at tau/20: 1e-7
    # The Jacobian at a limit: zero beyond it (the command has no effect), one inside.
    _, B = module.jacobians(x, list(u), list(p))
    row, col = model.index("Omega1"), model.input_index("Omega1_cmd")
    assert B[row][col] == 0.0
    _, B_inside = module.jacobians(x, list(_commands(model, 200.0)), list(p))
    assert B_inside[row][col] == pytest.approx(1 / tau, rel=1e-12)


@pytest.mark.parametrize("name", REAL)
def test_rotor_spin_up_conserves_angular_momentum_about_body_z(name):
    """No thrust, no drag torque (b = d = 0), no air resistance, no gravity, frame at rest: spinning
    rotors 1 and 3 up turns the frame the other way so that Izz r + h_z = Izz r - Jr Omega_r stays 0.
    (For the Euler-rate models r stands for psi'; they start level, so the two are the same.)"""
    model, module = build(name), load(name)
    p = nominal(model)
    for key in ("b", "d", "Ax", "Ay", "Az", "g"):
        p[model.param_names.index(key)] = 0.0
    jr, izz = (p[model.param_names.index(k)] for k in ("Jr", "Izz"))
    x = _hover_state(model)
    x[model.indices(*(f"Omega{i}" for i in range(1, 5)))] = 0.0
    u = list(_commands(model, [300.0, 0.0, 300.0, 0.0]))
    rate = model.index("r") if model.has_states("r") else model.index("psi_dot")
    x = list(x)
    for _ in range(4):
        x = _integrate(module, x, u, list(p), 0.01, 1e-4)
        omegas = [x[model.index(f"Omega{i}")] for i in range(1, 5)]
        omega_r = omegas[0] - omegas[1] + omegas[2] - omegas[3]
        assert omega_r > 100.0  # the rotors really did spin up
        np.testing.assert_allclose(izz * x[rate], jr * omega_r, rtol=1e-9)


@pytest.mark.parametrize("name", REAL)
def test_accelerometer_reads_minus_g_at_hover_and_zero_in_free_fall(name):
    model, module = build(name), load(name)
    p = nominal(model)
    g = p[model.param_names.index("g")]
    accel = [model.output_names.index(f"accel_{a}") for a in "xyz"]
    y = module.h(list(_hover_state(model)), list(_commands(model, HOVER)), list(p))
    np.testing.assert_allclose([y[i] for i in accel], [0.0, 0.0, -g], rtol=1e-12, atol=1e-12)
    # Free fall: rotors stopped, no air resistance, moving and tumbling.
    for key in ("Ax", "Ay", "Az"):
        p[model.param_names.index(key)] = 0.0
    x, _, _ = random_points(model, 1, seed=5, nominal=nominal(model))
    x = x[:, 0]
    x[model.indices(*(f"Omega{i}" for i in range(1, 5)))] = 0.0
    y = module.h(list(x), list(_commands(model, 0.0)), list(p))
    np.testing.assert_allclose([y[i] for i in accel], 0.0, atol=1e-12)


def _rotation(model) -> callable:
    """The model's own body-to-world rotation (for table6: the rotation its X, Y rows use)."""
    return sp.lambdify([model.x], model.rotation, "numpy")


@pytest.mark.parametrize("name", tuple(REAL_WORLD))
def test_accelerometer_is_the_specific_force_from_the_models_own_derivative(name):
    """y_accel = R^T (v' - g e3) + bias, with v' from the generated f at the same point (the DC model
    too: its thrust comes from the rotor states, its airspeed from the wind inputs)."""
    model, module = build(name), load(name)
    rotation = _rotation(model)
    x, u, p = random_points(model, 200, seed=21, nominal=nominal(model))
    velocity = model.indices("X_dot", "Y_dot", "Z_dot")
    accel = [model.output_names.index(f"accel_{a}") for a in "xyz"]
    bias = [model.param_names.index(f"accel_bias_{a}") for a in "xyz"]
    for i in range(x.shape[1]):
        xdot = np.array(module.f(list(x[:, i]), list(u[:, i]), list(p[:, i])))
        g = p[model.param_names.index("g"), i]
        expected = rotation(x[:, i]).T @ (xdot[velocity] - [0.0, 0.0, g]) + p[bias, i]
        got = np.array(module.h(list(x[:, i]), list(u[:, i]), list(p[:, i])))[accel]
        scale = 1.0 + np.abs(xdot[velocity]).max() + g
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * scale)


@pytest.mark.parametrize("name", ["table6_x_real"])
def test_gyroscope_of_an_euler_rate_model_reads_the_body_rates(name):
    """p = phi' - psi' sin(theta), q = theta' cos(phi) + psi' sin(phi) cos(theta),
    r = -theta' sin(phi) + psi' cos(phi) cos(theta) (ZYX; the textbook map, typed here), plus bias."""
    model, module = build(name), load(name)
    x, u, p = random_points(model, 200, seed=22, nominal=nominal(model))
    gyro = [model.output_names.index(f"gyro_{a}") for a in "xyz"]
    bias = [model.param_names.index(f"gyro_bias_{a}") for a in "xyz"]
    for i in range(x.shape[1]):
        phi, theta, _ = x[model.indices("phi", "theta", "psi"), i]
        dphi, dtheta, dpsi = x[model.indices("phi_dot", "theta_dot", "psi_dot"), i]
        body = [
            dphi - dpsi * math.sin(theta),
            dtheta * math.cos(phi) + dpsi * math.sin(phi) * math.cos(theta),
            -dtheta * math.sin(phi) + dpsi * math.cos(phi) * math.cos(theta),
        ]
        got = np.array(module.h(list(x[:, i]), list(u[:, i]), list(p[:, i])))[gyro]
        np.testing.assert_allclose(got, np.array(body) + p[bias, i], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ["rigid_x_real", "quat_x_real"])
def test_gyroscope_of_a_body_rate_model_reads_its_rate_states(name):
    model, module = build(name), load(name)
    x, u, p = random_points(model, 50, seed=23, nominal=nominal(model))
    gyro = [model.output_names.index(f"gyro_{a}") for a in "xyz"]
    bias = [model.param_names.index(f"gyro_bias_{a}") for a in "xyz"]
    for i in range(x.shape[1]):
        got = np.array(module.h(list(x[:, i]), list(u[:, i]), list(p[:, i])))[gyro]
        np.testing.assert_array_equal(got, x[model.indices("p", "q", "r"), i] + p[bias, i])


@pytest.mark.parametrize("name", REAL)
def test_wind_equal_to_the_vehicle_velocity_cancels_the_air_resistance(name):
    """-A (v - v_wind) = 0 at v_wind = v: the accelerations equal those of the same model with A = 0."""
    model, module = build(name), load(name)
    x, u, p = random_points(model, 100, seed=24, nominal=nominal(model))
    velocity = model.indices("X_dot", "Y_dot", "Z_dot")
    wind = [model.input_index(f"wind_{a}") for a in "XYZ"]
    drag = [model.param_names.index(k) for k in ("Ax", "Ay", "Az")]
    for i in range(x.shape[1]):
        u_i, p_still = u[:, i].copy(), p[:, i].copy()
        u_i[wind] = x[velocity, i]
        p_still[drag] = 0.0
        moving = np.array(module.f(list(x[:, i]), list(u_i), list(p[:, i])))
        still = np.array(module.f(list(x[:, i]), list(u_i), list(p_still)))
        np.testing.assert_allclose(moving[velocity], still[velocity], rtol=1e-12, atol=1e-12)
        assert not np.allclose(moving[velocity], np.array(module.f(list(x[:, i]), list(u[:, i]), list(p[:, i])))[velocity])


@pytest.mark.parametrize("name", BASE_MODELS)
def test_every_variant_with_an_imu_reads_minus_g_at_hover_zero_in_free_fall_and_its_body_rates(name):
    """The IMU option on each base model (the near-hover ones and the geometry models included),
    evaluated from SymPy: the accelerometer at hover and in free fall, the gyroscope against the
    textbook ZYX body-rate map (or the body-rate states)."""
    model = options.imu(catalog.build(name))
    p = nominal(model)
    hover = builtin_airframe(catalog.default_airframe(model)).hover_speed()
    g = p[model.param_names.index("g")]
    h = sp.lambdify([model.x, model.u, model.p], list(model.outputs_eq), "math")
    level = np.zeros(model.nx)
    if model.unit_quaternion:
        level[model.index("qw")] = 1.0
    accel = [model.output_names.index(f"accel_{a}") for a in "xyz"]
    gyro = [model.output_names.index(f"gyro_{a}") for a in "xyz"]
    y = np.array(h(level, [hover] * model.nu, p), dtype=float)
    np.testing.assert_allclose(y[accel], [0.0, 0.0, -g], rtol=1e-12, atol=1e-12)
    still = p.copy()
    still[[model.param_names.index(k) for k in ("Ax", "Ay", "Az")]] = 0.0
    x, _, _ = random_points(model, 20, seed=31, nominal=p)
    for i in range(x.shape[1]):
        y = np.array(h(x[:, i], [0.0] * model.nu, still), dtype=float)
        np.testing.assert_allclose(y[accel], 0.0, atol=1e-12)
        if model.has_states("p", "q", "r"):
            body = x[model.indices("p", "q", "r"), i]
        else:
            phi, theta = x[model.indices("phi", "theta"), i]
            dphi, dtheta, dpsi = x[model.indices("phi_dot", "theta_dot", "psi_dot"), i]
            body = [
                dphi - dpsi * math.sin(theta),
                dtheta * math.cos(phi) + dpsi * math.sin(phi) * math.cos(theta),
                -dtheta * math.sin(phi) + dpsi * math.cos(phi) * math.cos(theta),
            ]
        np.testing.assert_allclose(y[gyro], body, rtol=1e-12, atol=1e-12)
