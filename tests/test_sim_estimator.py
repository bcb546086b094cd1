"""A scenario's [estimator]: the generated EKF in the loop (derive.sim.estimator).

The closed loop on the estimate is judged against the same scenario flown on the true state (the
same sensors, noise streams and controller): the position and attitude RMS tracking errors may be
at most 1.5 times those of the true-state flight. The filter in the loop is checked against the
generated Python EKF, which tests/test_ekf.py checks against filterpy.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import sys

import numpy as np
import pytest
from conftest import GENERATED_PY

from derive.cli import main
from derive.sim import estimator
from derive.sim.engines import simulate
from derive.sim.result import euler_from_quaternion
from derive.sim.scenario import ScenarioError, load_scenario

SCENARIOS = ("estimator_hover", "estimator_steps")


def _rms(result, sc) -> tuple[float, float]:
    """RMS over the flight of the position error to the reference (m, its norm) and of the attitude
    error (rad, the norm of roll, pitch and heading error; level flight and the reference heading)."""
    ref = sc.reference_samples(result.t)
    x, names = result.x[:, 0, :], result.state_names
    position = np.stack([x[:, names.index(a)] - ref[a] for a in ("X", "Y", "Z")], axis=1)
    if "qw" in names:
        angles = np.stack(euler_from_quaternion(x[:, [names.index(n) for n in ("qw", "qx", "qy", "qz")]]), axis=1)
    else:
        angles = x[:, [names.index(n) for n in ("phi", "theta", "psi")]].copy()
    angles[:, 2] = np.arctan2(np.sin(angles[:, 2] - ref.get("psi", 0.0)), np.cos(angles[:, 2] - ref.get("psi", 0.0)))
    return float(np.sqrt(np.mean(np.sum(position**2, axis=1)))), float(np.sqrt(np.mean(np.sum(angles**2, axis=1))))


def _without_estimator(sc):
    return dataclasses.replace(sc, tables={k: v for k, v in sc.tables.items() if k != "estimator"})


@pytest.mark.parametrize("name", SCENARIOS)
def test_flying_on_the_estimate_tracks_within_1_5_times_the_true_state_flight(name):
    sc = load_scenario(name)
    estimated, true = sc.run(progress=False), _without_estimator(sc).run(progress=False)
    assert true.estimates is None and estimated.estimates is not None
    assert not estimated.diverged and estimated.t[-1] == pytest.approx(sc.duration)
    (pos, att), (pos_true, att_true) = _rms(estimated, sc), _rms(true, sc)
    assert pos <= 1.5 * pos_true, (pos, pos_true)
    assert att <= 1.5 * att_true, (att, att_true)
    # the controller flew on the estimate, not the state: the two flights differ
    assert not np.array_equal(estimated.x, true.x)
    E = estimated.estimates
    groups = sc.tables["estimator"]["groups"]
    for group, rate in groups.items():
        assert E.updates[group] == round(sc.duration * rate)
        assert E.rejected[group][0] == 0
        assert 0 < E.nis_mean[group][0] < 2 * E.dof[group]  # no worse than twice its expectation
    assert np.all(np.isfinite(E.nees)) and np.mean(E.nees) < 2 * len(E.names)
    assert E.x.shape == (len(E.t), 1, len(sc.model.state_names)) and E.std.shape == E.error.shape


def test_the_filter_in_the_loop_is_the_generated_ekf():
    """One prediction and each group's update of the loop's Estimator (the simulation library's C)
    against the generated Python EKF, from the same state: equal to 1e-12."""
    sc = load_scenario("estimator_steps")
    model = sc.model
    bank = sc.sensors()
    est = sc.estimator(sensors=bank)
    est.start(sc.x0[None], sc.params[None])
    u = np.zeros((1, model.nu))
    u[0, :4] = sc.x0[[model.index(f"Omega{i}") for i in range(1, 5)]] + np.array([5.0, -3.0, 2.0, 1.0])
    if str(GENERATED_PY) not in sys.path:
        sys.path.insert(0, str(GENERATED_PY))
    python = importlib.import_module(f"{model.name}_ekf")
    x, P = list(sc.x0), list(est.P[0])
    est.predict(u)
    x, P = python.ekf_predict(x, P, list(u[0]), list(sc.params), est.dt, list(est.Q))
    np.testing.assert_allclose(est.x[0], x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(est.P[0], P, rtol=1e-12, atol=1e-18)
    y = bank.sample(0.0, np.array([python._plant.h(x, list(u[0]), list(sc.params))]))  # noisy readings
    est.update(0, y, u)
    for group in est.config.groups:
        rows = est.rows[group]
        x, P, nis = getattr(python, f"ekf_update_{group}")(x, P, list(u[0]), list(y[0, rows]), list(sc.params), list(est.R[group]))
        assert est.nis_now[group][0] == pytest.approx(nis, rel=1e-10)
    np.testing.assert_allclose(est.x[0], x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(est.P[0], P, rtol=1e-10, atol=1e-18)


def test_the_filters_noise_is_the_sensors():
    """R: each channel's white-noise variance (sigma = ND sqrt(rate)); a quaternion's rotation vector
    twice the component's sigma; Q = diag(process^2 dt)."""
    sc = load_scenario("estimator_steps")
    est = sc.estimator(sensors=sc.sensors())
    gyro = 0.005 * np.pi / 180 * np.sqrt(500)  # MPU-6000, 0.005 deg/s/sqrt(Hz) at 500 Hz
    accel = 400e-6 * 9.80665 * np.sqrt(500)
    np.testing.assert_allclose(est.R["imu"], [gyro**2] * 3 + [accel**2] * 3, rtol=1e-12)
    np.testing.assert_allclose(est.R["mocap"], [1e-6] * 3 + [(2 * 0.5e-3) ** 2] * 3, rtol=1e-12)
    process = np.array([estimator.PROCESS[estimator._kind(n)] for n in est.filter.error_names])
    np.testing.assert_allclose(est.Q.reshape(16, 16), np.diag(process**2 / 500), rtol=1e-12)


def test_the_c_loop_refuses_an_estimator():
    sc = load_scenario("estimator_steps")
    with pytest.raises(ValueError, match="the C loop flies no estimator"):
        simulate(sc.plant(), sc.x0, sc.controller(), 0.01, sensors=sc.sensors(), engine="c",
                 estimator=sc.estimator(sensors=sc.sensors()))  # fmt: skip


BASE = """model = "quat_x_real"
duration = 0.1
[rates]
plant = 1000
control = 500
[initial]
Z = -1.0
rotors = "hover"
[controller]
type = "pid"
[sensors.gyro]
preset = "mpu6000"
rate = 500
[sensors.accel]
preset = "mpu6000"
rate = 500
"""

BAD = [
    ('[estimator]\ntype = "ukf"\ngroups = { imu = 500 }\n', r'estimator.type: unknown type "ukf" \(did you mean "ekf"\?\); choose one of ekf'),
    ('[estimator]\ntype = "ekf"\n', "estimator.groups: expected a table of sensor groups and rates"),
    ('[estimator]\ntype = "ekf"\ngroups = { imu = 500 }\nspeed = 2\n', "estimator.speed: unknown key"),
    ('[estimator]\ntype = "ekf"\ngroups = { imus = 500 }\n', r'estimator.groups.imus: not a sensor group of quat_x_real \(did you mean "imu"\?\)'),
    ('[estimator]\ntype = "ekf"\ngroups = { imu = 300 }\n', "estimator.groups.imu: 300 Hz is not the control rate 500 Hz divided by a whole number"),
    ('[estimator]\ntype = "ekf"\ngroups = { imu = -1 }\n', r"estimator.groups.imu: expected a rate in Hz > 0"),
    ('[estimator]\ntype = "ekf"\ngroups = { mocap = 100 }\n', "estimator.groups.mocap: no sensor in \\[sensors\\] reads mocap_X"),
    ('[estimator]\ntype = "ekf"\ngroups = { imu = 500 }\ninitial = { psi = 0.1 }\n', r'estimator.initial.psi: not an error coordinate'),
    ('[estimator]\ntype = "ekf"\ngroups = { imu = 500 }\nprocess = { X = -1 }\n', "estimator.process.X: expected a positive number"),
]


@pytest.mark.parametrize(("text", "pattern"), BAD, ids=[f"bad{i}" for i in range(len(BAD))])
def test_a_bad_estimator_table_is_refused_naming_the_key(tmp_path, text, pattern):
    path = tmp_path / "bad.toml"
    path.write_text(BASE + text, encoding="utf-8")
    with pytest.raises(ScenarioError, match=pattern) as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path}: ")


def test_an_estimator_needs_sensor_outputs_and_sensors(tmp_path):
    path = tmp_path / "plain.toml"
    path.write_text(BASE.replace("quat_x_real", "quat_x").replace('rotors = "hover"\n', "").split("[sensors.gyro]")[0]
                    + '[estimator]\ntype = "ekf"\ngroups = { imu = 500 }\n', encoding="utf-8")  # fmt: skip
    with pytest.raises(ScenarioError, match="quat_x has no sensor outputs for an EKF"):
        load_scenario(path)
    path.write_text(BASE.split("[sensors.gyro]")[0] + '[estimator]\ntype = "ekf"\ngroups = { imu = 500 }\n', encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"\[estimator\] takes its noise from \[sensors\]"):
        load_scenario(path)
    dc = BASE.replace('model = "quat_x_real"', 'model = "quat_x_dc"') + '[estimator]\ntype = "ekf"\ngroups = { mocap = 100 }\n'
    path.write_text(dc, encoding="utf-8")
    with pytest.raises(ScenarioError, match="estimator.groups.mocap: not a sensor group of quat_x_dc; quat_x_dc measures imu, rpm"):
        load_scenario(path)


def test_simulate_writes_the_estimate_figure_and_the_filters_consistency(tmp_path, capsys):
    path = tmp_path / "short.toml"
    path.write_text(BASE.replace("duration = 0.1", "duration = 0.5") + '[estimator]\ntype = "ekf"\ngroups = { imu = 500 }\n',
                    encoding="utf-8")  # fmt: skip
    assert main(["simulate", str(path), "--out", str(tmp_path / "out")]) == 0
    meta = json.loads((tmp_path / "out" / "short.json").read_text(encoding="utf-8"))
    block = meta["estimator"]
    assert block["nees_dof"] == 16 and len(block["error_coordinates"]) == 16
    assert block["groups"]["imu"]["updates"] == 250 and block["groups"]["imu"]["nis_dof"] == 6
    assert np.isfinite(block["nees_mean"]) and np.isfinite(block["groups"]["imu"]["nis_mean"])
    assert (tmp_path / "out" / "short_estimate.png").stat().st_size > 10_000
    assert "short_estimate.png" in capsys.readouterr().out


def test_with_biased_sensors_the_bias_filter_flies_and_finds_the_biases():
    """estimator_steps with a constant gyroscope bias (0.02, -0.015, 0.01 rad/s) and accelerometer
    bias (0.3, -0.2, 0.1 m/s^2) the filter does not know: the plain filter's residuals outgrow its gates
    and it loses the vehicle; with ``biases = true`` (quat_x_real_ekf_bias) the flight tracks within
    1.5 x the true-state flight, no update is gated out, and the estimated accelerometer biases are the
    true ones to 0.02 m/s^2, the gyroscope's to 0.005 rad/s."""
    from derive.sim.scenario import parse_scenario, read_toml, scenario_path

    data = read_toml(scenario_path("estimator_steps"), "estimator_steps.toml")
    gyro, accel = [0.02, -0.015, 0.01], [0.3, -0.2, 0.1]
    data["sensors"]["gyro"]["initial_bias"], data["sensors"]["accel"]["initial_bias"] = gyro, accel
    flights = {}
    for biases in (False, True):
        sc = parse_scenario({**data, "estimator": {**data["estimator"], "biases": biases}}, "biased.toml", "biased")
        flights[biases] = (sc, sc.run(progress=False))
    sc, plain = flights[False]
    true = _without_estimator(sc).run(progress=False)
    pos_true, att_true = _rms(true, sc)
    assert _rms(plain, sc)[0] > 3 * pos_true and plain.estimates.rejected["mocap"][0] > 0
    sc, biased = flights[True]
    pos, att = _rms(biased, sc)
    assert pos <= 1.5 * pos_true and att <= 1.5 * att_true, (pos, pos_true, att, att_true)
    E = biased.estimates
    assert E.names[-6:] == ("gyro_bias_x", "gyro_bias_y", "gyro_bias_z", "accel_bias_x", "accel_bias_y", "accel_bias_z")
    assert all(E.rejected[g][0] == 0 for g in E.rejected)
    np.testing.assert_allclose(E.x[-1, 0, -3:], accel, atol=0.02)
    np.testing.assert_allclose(E.x[-1, 0, -6:-3], gyro, atol=0.005)
