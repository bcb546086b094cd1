"""The shipped scenarios of the geometry airframes fly: the Iris (quad_wide), the hexacopter X and the
coaxial octocopter hover and follow their steps under the generated PID and LQR.

Each bound is a property of the step response a user would check (it settles into the 2 % band of
the step and stays there; the other axes hold), not a copy of the numbers flown.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import load

from derive import catalog
from derive.airframes import builtin_airframe
from derive.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.xdist_group("sim-geometry")


def heading(result) -> np.ndarray:
    """The ZYX yaw of the recorded quaternion (closed form)."""
    qw, qx, qy, qz = (result.signal(n).ravel() for n in ("qw", "qx", "qy", "qz"))
    return np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy**2 + qz**2))


def settling_time(t, signal, start, end, target, step) -> float:
    """The time after ``start`` from which ``signal`` stays within 2 % of ``step`` of ``target`` until
    ``end``; inf when it is outside at the end."""
    window = (t >= start) & (t < end)
    outside = np.abs(signal[window] - target) > 0.02 * abs(step)
    if outside[-1]:
        return np.inf
    last = np.nonzero(outside)[0]
    return float(t[window][last[-1] + 1] - start) if len(last) else 0.0


@pytest.fixture(scope="module")
def flights():
    names = ("iris_steps", "hexa_steps", "octa_yaw_step", "hexa_rotor_failure")
    return {name: load_scenario(name).run() for name in names}


def test_iris_on_quad_wide_hovers_and_follows_its_steps(flights):
    r = flights["iris_steps"]
    t = r.t
    assert np.all(np.isfinite(r.x))
    before = t < 1.0
    assert np.abs(r.signal("X").ravel()[before]).max() < 1e-9 and np.abs(r.signal("Z").ravel()[before] + 2).max() < 1e-9
    assert settling_time(t, r.signal("X").ravel(), 1.0, 6.0, 1.0, 1.0) < 4.5
    assert settling_time(t, r.signal("Z").ravel(), 6.0, 10.01, -3.0, -1.0) < 3.0
    assert np.abs(r.signal("Y").ravel()).max() < 1e-6 and np.abs(heading(r)).max() < 1e-6


def test_hexacopter_hovers_and_follows_its_steps_under_the_lqr(flights):
    r = flights["hexa_steps"]
    t = r.t
    assert settling_time(t, r.signal("Y").ravel(), 1.0, 4.0, 1.0, 1.0) < 2.5
    assert settling_time(t, heading(r), 4.0, 8.01, 0.5, 0.5) < 2.0
    assert np.abs(r.signal("Z").ravel() + 2.0).max() < 0.05 and np.abs(r.signal("X").ravel()).max() < 0.01


def test_coaxial_octocopter_hovers_and_flies_a_yaw_step(flights):
    """The yaw moment of a coaxial pair is the difference of its rotors' reaction torques: the heading
    reaches 1 rad and holds, the height and position do not move."""
    r = flights["octa_yaw_step"]
    t = r.t
    assert settling_time(t, heading(r), 1.0, 6.01, 1.0, 1.0) < 4.5
    assert np.abs(r.signal("Z").ravel() + 2.0).max() < 1e-3
    assert max(np.abs(r.signal(n).ravel()).max() for n in ("X", "Y")) < 1e-3
    # The upper and lower rotor of each arm turn at different speeds while it turns: in PX4's order,
    # rotors 1-4 are the upper front-right, front-left, rear-left, rear-right ones, and the lower ones
    # of the same arms are rotors 6, 5, 8, 7.
    turning = (t > 1.0) & (t < 2.0)
    upper, lower = r.u[turning, 0][:, [0, 1, 2, 3]], r.u[turning, 0][:, [5, 4, 7, 6]]
    assert np.abs(upper - lower).max(axis=0).min() > 10.0  # rad/s, on every arm


def test_five_rotors_of_the_hexacopter_hover_only_with_the_opposite_one_stopped():
    """The static balance behind hexa_rotor_failure: with rotor 1 (mid_right) at rest, the thrust and the
    three moment rows of the other five columns of the generated effectiveness have a one-dimensional
    family of solutions, and in every one of them rotor 2 (mid_left) carries nothing: the others then
    carry m g / 4 each, sqrt(m g / (4 b)) = 961 rad/s, below the airframe's 1100 rad/s."""
    model = catalog.build("quat_hex_x")
    frame = builtin_airframe("hexa_x")
    p = frame.values_for(model.params)
    E = np.array(load(model.name).effectiveness(list(p)))
    rows = np.vstack([-E[2], E[3:6]])[:, 1:]  # thrust (up), Mx, My, Mz of rotors 2..6
    m, g, b = frame["m"], frame["g"], frame["b"]
    particular = np.linalg.lstsq(rows, [m * g, 0.0, 0.0, 0.0], rcond=None)[0]
    _, singular, vt = np.linalg.svd(rows)
    null = vt[-1]
    assert singular.min() > 1e-3 * singular.max() and len(singular) == 4  # rank 4: a one-dimensional null space
    # rotor 2's squared speed is 0 in every solution (to rounding of the ~1e6 rad^2/s^2 of the others)
    assert abs(particular[0]) < 1e-12 * np.abs(particular).max() and abs(null[0]) < 1e-12
    # The solution with equal loads on the other four: each m g / (4 b) in squared speed.
    squares = particular + null * (m * g / (4 * b) - particular[1]) / null[1]
    np.testing.assert_allclose(squares[1:], m * g / (4 * b), rtol=1e-9)
    speed = np.sqrt(m * g / (4 * b))
    assert 955 < speed < 965 and speed < frame["Omega_max"]


def test_a_hexacopter_that_loses_a_rotor_keeps_its_height_and_position(flights):
    """hexa_rotor_failure: rotor 1 stops at 1 s; over the whole flight the height stays within 0.2 m of
    2 m, the position within 0.5 m and the tilt under 0.25 rad, while the yaw rate drifts (no yaw
    margin is left). The quadcopter of quad_rotor_failure falls (tests/test_sim_rotor_failure.py)."""
    r = flights["hexa_rotor_failure"]
    t = r.t
    assert np.all(r.u[t >= 1.0, 0, 0] == 0.0) and np.all(r.u[t < 1.0, 0, 0] > 0.0)
    assert np.abs(r.signal("Z").ravel() + 2.0).max() < 0.2
    assert np.hypot(r.signal("X").ravel(), r.signal("Y").ravel()).max() < 0.5
    qx, qy = r.signal("qx").ravel(), r.signal("qy").ravel()
    assert (2 * np.arcsin(np.clip(np.hypot(qx, qy), 0, 1))).max() < 0.25
    assert abs(r.signal("r").ravel()[-1]) > 1.0  # the yaw is given up


def test_a_scenario_flies_the_geometry_of_its_own_airframe(tmp_path):
    """A user's airframe file with its own geometry (PX4's hex_x at a 0.3 m arm, products of inertia):
    a scenario naming quat_hex_x with it flies the model derived for that geometry, full tensor and all,
    not the built-in 0.275 m one, and hovers."""
    text = (ROOT / "derive" / "airframes" / "hexa_x.toml").read_text(encoding="utf-8")
    text = text.replace('geometry = { name = "hex_x", scale = 0.275 }', 'geometry = { name = "hex_x", scale = 0.3 }')
    text = text.replace("[parameters]\n", '[parameters]\nIxy = { value = 1e-3, unit = "kg m^2", source = "test" }\n', 1)
    (tmp_path / "my_hexa.toml").write_text(text, encoding="utf-8")
    (tmp_path / "hover.toml").write_text(
        'description = "my hexa hovers"\nmodel = "quat_hex_x"\nairframe = "my_hexa.toml"\nduration = 2.0\n'
        '[rates]\nplant = 1000\ncontrol = 500\nrecord = 100\n[initial]\nZ = -2.0\n[controller]\ntype = "lqr"\n'
        "[reference]\nZ = -2.0\n",
        encoding="utf-8",
    )
    scenario = load_scenario(tmp_path / "hover.toml")
    model = scenario.model
    assert "Ixy" in model.param_names and model is not catalog.build("quat_hex_x")
    assert float(model.rotor_positions[1, 0]) == pytest.approx(0.3)  # mid_right at y = 0.3 m
    r = scenario.run()
    assert np.abs(r.signal("Z").ravel() + 2.0).max() < 1e-6
