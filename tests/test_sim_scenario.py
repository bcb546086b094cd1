"""Scenario files (derive.sim.scenario) and the simulate command: shipped scenarios load, bad files
are refused with a message naming the file, key and problem, the CSV holds every signal, and a
seeded flight repeats bit for bit."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from derive.cli import main
from derive.sim.scenario import SCENARIOS, ScenarioError, load_scenario

GOOD = """
model = "rigid_x"
duration = 1.0
[controller]
type = "open_loop"
commands = [200, 200, 200, 200]
"""


def test_every_shipped_scenario_loads():
    expected = {
        "tutorial_roll", "tutorial_pitch", "tutorial_thrust", "tutorial_yaw", "tutorial_closed_loop",
        "lqr_hover", "gust_rejection", "battery_endurance", "quad_rotor_failure",
    }  # fmt: skip
    assert expected <= set(SCENARIOS)
    for name in SCENARIOS:
        sc = load_scenario(name)
        assert sc.duration > 0 and sc.description


def test_a_minimal_file_flies(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(GOOD, encoding="utf-8")
    sc = load_scenario(path)
    assert sc.name == "mine" and sc.airframe.name == "OS4"
    result = sc.run()
    assert result.t[-1] == pytest.approx(1.0)


def test_initial_euler_angles_of_a_quaternion_model(tmp_path):
    """phi, theta, psi given for a quaternion model become its unit quaternion (ZYX, half angles)."""
    path = tmp_path / "q.toml"
    path.write_text(GOOD.replace("rigid_x", "quat_x") + "[initial]\nphi = 0.3\npsi = 1.0\n", encoding="utf-8")
    sc = load_scenario(path)
    q = sc.x0[[sc.model.index(n) for n in ("qw", "qx", "qy", "qz")]]
    # Rz(1.0) Rx(0.3) as a quaternion product: (cos 0.5, 0, 0, sin 0.5) (x) (cos 0.15, sin 0.15, 0, 0)
    expected = [math.cos(0.5) * math.cos(0.15), math.cos(0.5) * math.sin(0.15),
                math.sin(0.5) * math.sin(0.15), math.sin(0.5) * math.cos(0.15)]  # fmt: skip
    np.testing.assert_allclose(q, expected, atol=1e-15)


BAD = [
    ("", "empty scenario"),
    ("model = \n", "invalid TOML"),
    ('duration = 1.0\n[controller]\ntype = "open_loop"\ncommands = [0, 0, 0, 0]\n', "missing key 'model'"),
    (GOOD.replace("rigid_x", "rigid_y"), r'model: unknown model "rigid_y" \(did you mean "rigid_x"\?\); choose from table6_plus'),
    (GOOD.replace("duration = 1.0", 'duration = "long"'), "duration must be a finite number"),
    (GOOD.replace("duration = 1.0", "duration = -1.0"), "duration must be positive"),
    (GOOD.replace("duration = 1.0", ""), "missing key 'duration'"),
    ("speed = 3\n" + GOOD, "speed: unknown key"),
    (GOOD + "[initial]\nomega = 3\n", "initial.omega: rigid_x has no such state"),
    (GOOD + "[overrides]\nm = { value = -1, unit = \"kg\", source = \"x\" }\n", "overrides.m: must be positive"),
    (GOOD + "[overrides]\nm = { value = 1, unit = \"lb\", source = \"x\" }\n", r'overrides.m: unknown unit "lb"; a mass takes "kg", "g"'),
    (GOOD + "[overrides]\ntau_m = { value = 0.01, unit = \"s\", source = \"x\" }\n", "overrides.tau_m: rigid_x has no"),
    (GOOD + "[rates]\nplant = 1000\ncontrol = 300\n", "rates.control: 300 Hz must divide 1000 Hz"),
    (GOOD + "[rates]\nplant = 0\n", "rates.plant must be positive"),
    (GOOD + "[limits]\nrotor_speed = [300, 100]\n", "limits.rotor_speed: need 0 <= low < high"),
    (GOOD + "[limits]\nwrap = [\"yaw\"]\n", "limits.wrap must list Euler angles"),
    (GOOD.replace('"open_loop"', '"mpc"'), r'bad.toml: controller.type: unknown controller "mpc"; choose one of pid, lqr, open_loop'),
    (GOOD.replace("[200, 200, 200, 200]", "[200, 200]"), r"\[controller\]"),
    (GOOD + "[wind]\ntype = \"hurricane\"\n", r"\[wind\]"),
    (GOOD + "[sensors.gyro]\npreset = \"mpu6000\"\nrate = 1000\n", r"\[sensors\]: rigid_x has no outputs"),
    (GOOD.replace("rigid_x", "rigid_x_real") + "[sensors.gyro]\npreset = \"nosuch\"\nrate = 1000\n", r'sensors.gyro.preset: unknown preset "nosuch"'),
    (GOOD + "[reference]\nW = 3\n", r'reference: unknown axis "W"; the axes are X, Y, Z'),
    ("airframe = \"nosuch\"\n" + GOOD, "airframe:"),
    ("seed = -1\n" + GOOD, "seed must be a non-negative integer"),
    (GOOD.replace("rigid_x", "quat_x") + "[initial]\nqw = 0.5\n", "must have unit length"),
    (GOOD + "[initial]\nrotors = \"hover\"\n", "initial.rotors"),
    (GOOD.replace("rigid_x", "rigid_x_real") + "[limits]\nrotor_speed = [0, 100]\n", "takes its limits from its motors"),
    (GOOD.replace("duration = 1.0", "duration = 0.0015"), "not a whole number of control periods"),
    (GOOD + "rate = 250\n[rates]\ncontrol = 500\n", "controller.rate: 250 Hz differs from rates.control 500 Hz"),
]


def refusal(folder, text: str, pattern: str) -> str:
    """What loading ``text``, saved as ``folder/bad.toml``, is refused with: a ScenarioError that starts
    with the file's path and matches ``pattern``; returned without the path."""
    path = folder / "bad.toml"
    folder.mkdir(exist_ok=True)
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError, match=pattern) as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path}: ")
    return str(info.value).replace(str(path), "")


def each_refused_with_its_own_message(folder, cases: list[tuple[str, str]]) -> None:
    """Every (text, pattern) of ``cases`` refused as :func:`refusal` says, no two messages alike."""
    messages = {refusal(folder / str(i), text, pattern) for i, (text, pattern) in enumerate(cases)}
    assert len(messages) == len(cases)


@pytest.mark.parametrize("text, message", BAD, ids=[m for _, m in BAD])
def test_bad_scenarios_are_refused_naming_file_key_and_problem(tmp_path, text, message):
    refusal(tmp_path, text, message)


def test_bad_scenario_messages_are_all_different(tmp_path):
    each_refused_with_its_own_message(tmp_path, BAD)


def test_unknown_scenario_name():
    with pytest.raises(ScenarioError, match="no shipped scenario of that name"):
        load_scenario("tutorial_loop")


def test_the_same_seed_flies_the_same_flight_bit_for_bit():
    """gust_rejection: Dryden turbulence and noisy sensors; the seed fixes every random number."""
    sc = load_scenario("gust_rejection")
    first, again = sc.run(), sc.run()
    for a, b in ((first.x, again.x), (first.y, again.y), (first.u, again.u)):
        np.testing.assert_array_equal(a, b)
    assert np.std(first.signal("wind_Y")) > 0.1  # the wind did blow
    other = load_scenario("gust_rejection")
    other = type(sc)(**{**sc.__dict__, "seed": sc.seed + 1})
    assert not np.array_equal(other.run().x, first.x)


def test_simulate_command_writes_the_csv_and_figures(tmp_path, capsys):
    status = main(["simulate", "tutorial_thrust", "--out", str(tmp_path)])
    assert status == 0
    printed = capsys.readouterr().out
    assert "tutorial_thrust: table6_x, end of the flight at t = 30 s" in printed
    with open(tmp_path / "tutorial_thrust.csv", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    sc = load_scenario("tutorial_thrust")
    assert rows[0] == ["t", *sc.model.state_names, *sc.model.input_names]
    assert len(rows) == 1 + 30 * 100 + 1
    t, z = float(rows[-1][0]), float(rows[-1][1 + sc.model.index("Z")])
    # Z = -(4 b Omega^2 / m - g) t^2 / 2 (the tutorial's numbers, see tests/test_sim_engine.py)
    assert z == pytest.approx(-(4 * 1.144e-8 * 2500**2 / (0.284 / 9.81) - 9.81) * t**2 / 2, rel=1e-9)
    for kind in ("states", "trajectory", "rotors"):
        assert (tmp_path / f"tutorial_thrust_{kind}.png").stat().st_size > 10_000


def test_simulate_command_refuses_a_bad_file(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace("duration = 1.0", "duration = 0"), encoding="utf-8")
    assert main(["simulate", str(path), "--out", str(tmp_path)]) == 2
    assert "duration must be positive" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.csv"))
