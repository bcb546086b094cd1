"""PID tuning (derive.sweep.tune) and the controller's signals read from a flight (derive.sim.replay).

* the cost against closed forms: constant signals, a ramp;
* the replay against what the flight computed: the commands it recorded, and the angle PID's output
  ``kp (phi_ref - phi)`` of a pure P loop from the recorded angle and the reference;
* the closed loop's linearization at the tutorial's gains against the poles of the documented roll loop
  ``Ixx s^3 + Kd s^2 + Kp s + Ki`` (docs/simulation.md), mapped by ``exp(s dt)``;
* a tuning of the tutorial's roll loop on a LocalCluster (slow): the cost below its own gains', the
  reported costs those of flights made here, the tuned loop's eigenvalues inside the unit circle, and
  its flight, from the written fragment, settling into the 2 % band of the roll step;
* bad input: an unknown loop or scenario, a loop the scenario does not fly, a sweep of another
  scenario, a percentile outside (0, 100].
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from derive import cli
from derive.controllers.gains import TUTORIAL_GAINS, with_parameter
from derive.sim.cascaded_pid import CascadedPID
from derive.sim.engines import simulate
from derive.sim.plant import Plant
from derive.sim.replay import controller_signals
from derive.sim.scenario import load_scenario, parse_scenario, read_toml, scenario_path
from derive.sweep import metrics
from derive.sweep.tune import (
    COST_Q,
    COST_R,
    TuneError,
    TuneResult,
    TuneSpec,
    candidate_costs,
    fragment,
    loop_linearization,
    quadratic_cost,
    tune,
)

SCENARIO = "tutorial_closed_loop"  # the tutorial's closed loop (tutorial_roll is its open-loop run)


def test_the_cost_of_constant_signals_is_their_weighted_squares_times_the_time():
    rate, seconds, e0, u0 = 1000.0, 2.5, 0.3, -0.05
    samples = round(seconds * rate)
    cost = quadratic_cost(np.full((samples, 2), e0), np.full((samples, 2), u0), rate)
    expected = (COST_Q * e0**2 + COST_R * u0**2) * seconds  # (Q e0^2 + R u0^2) T, Q = 1, R = 10
    assert cost == pytest.approx([expected, expected], rel=1e-12)


def test_the_cost_of_a_ramp_is_the_sum_of_its_held_squares():
    rate, samples = 200.0, 401
    t = np.arange(samples) / rate
    cost = quadratic_cost(t, np.zeros(samples), rate, q=3.0)
    # the held ramp e = t_k on [t_k, t_k+1): sum_k 3 (k / rate)^2 / rate = 3 (K-1) K (2K-1) / (6 rate^3)
    expected = 3.0 * (samples - 1) * samples * (2 * samples - 1) / (6.0 * rate**3)
    assert cost == pytest.approx(expected, rel=1e-12)


def _batch_flight(kp, duration=2.0, **overrides):
    scenario = load_scenario(SCENARIO)
    n = len(kp)
    plant = Plant(scenario.model, np.tile(scenario.params, (n, 1)), scenario.dt, ground=scenario.ground,
                  wrap=scenario.wrap, rotor_limits=scenario.rotor_limits)  # fmt: skip
    base = scenario.controller()
    controller = CascadedPID(base.gains, base.rate, overrides={"kp_roll": kp, **overrides})
    reference = scenario.reference()
    result = simulate(plant, scenario.x0, controller, duration, reference=reference, record_rate=scenario.control_rate)
    return scenario, plant, controller, reference, result


def test_the_replay_reads_the_commands_the_flight_recorded():
    _, plant, controller, reference, result = _batch_flight([0.5, 2.0, 6.0], duration=1.0)
    names = [f"speed{i}" for i in range(1, 5)]
    t, signals = controller_signals(result, plant, controller, reference, names)
    assert len(t) == round(1.0 * controller.rate)
    for i, name in enumerate(names):  # the recorded inputs: the commands, within the rotor limits (not reached)
        assert np.allclose(signals[name], result.u[:-1, :, i], rtol=1e-12, atol=1e-9)


def test_the_replayed_angle_loop_output_is_its_proportional_law():
    kp = np.array([0.5, 2.0, 6.0])
    _, plant, controller, reference, result = _batch_flight(kp, duration=6.0, ki_roll=0.0, kd_roll=0.0)
    t, signals = controller_signals(result, plant, controller, reference, ["error_roll", "roll"])
    phi_ref = np.array([reference(float(tk))["phi"] for tk in t])
    error = phi_ref[:, None] - result.signals("phi")[:-1]  # reference minus measured angle, as recorded
    assert np.abs(phi_ref).max() == pytest.approx(0.2)  # the pulse at 3-5 s is in the flight
    assert np.array_equal(signals["error_roll"], error)
    assert np.allclose(signals["roll"], kp * error, rtol=1e-13, atol=1e-15)  # a P loop in the angle mode: torque


def test_the_replay_needs_every_control_sample():
    scenario = load_scenario(SCENARIO)
    plant, controller = scenario.plant(), scenario.controller()
    result = simulate(plant, scenario.x0, controller, 0.1, reference=scenario.reference(), record_rate=50.0)
    with pytest.raises(ValueError, match="recorded at the controller's rate"):
        controller_signals(result, plant, controller, scenario.reference(), ["roll"])


def test_the_roll_loop_linearization_has_the_documented_poles():
    scenario = load_scenario(SCENARIO)
    found = loop_linearization(scenario, TUTORIAL_GAINS, "roll")
    assert found.loop[:3] == ("phi", "phi_dot", "I_roll")
    rest = [i for i, name in enumerate(found.names) if name not in found.loop]
    index = [found.names.index(name) for name in found.loop]
    assert np.abs(found.J[np.ix_(index, rest)]).max() <= 1e-8  # nothing else acts on the loop
    Ixx = scenario.params[scenario.model.param_names.index("Ixx")]
    roll = TUTORIAL_GAINS.roll
    poles = np.roots([Ixx, roll.kd, roll.kp, roll.ki])  # docs/simulation.md: -6.14 +- 14.70j, -1.05 (rad/s)
    assert np.sort_complex(poles) == pytest.approx(np.sort_complex([-6.1412 + 14.6985j, -6.1412 - 14.6985j, -1.0509]),
                                                   abs=1e-3)  # fmt: skip
    expected = np.exp(poles / scenario.control_rate)
    moving = np.sort_complex(found.eigenvalues[np.abs(found.eigenvalues) > 1e-6])
    # the zero-order hold of one control period: within 1e-4 of exp(s dt) at |s| dt ~ 0.016
    assert moving == pytest.approx(np.sort_complex(expected), abs=1e-4)
    assert found.spectral_radius < 1


def test_the_fragment_loads_into_the_scenario():
    tuned = {"kp_roll": 0.123456789012345, "ki_roll": 0.5, "kd_roll": 0.0625}
    gains = TUTORIAL_GAINS
    for name, value in tuned.items():
        gains = with_parameter(gains, name, value)
    result = TuneResult(SCENARIO, SCENARIO, ("roll",), {"kp_roll": 2.0, "ki_roll": 2.0, "kd_roll": 0.1}, tuned, gains,
                        1.0, 0.5, 3, 40, 1, 6.0, 1.0)  # fmt: skip
    document = read_toml(scenario_path(SCENARIO), SCENARIO)
    document["controller"] |= tomllib.loads(fragment(result))["controller"]
    loaded = parse_scenario(document, "merged", "merged").controller().gains
    assert loaded == gains


@pytest.mark.parametrize(
    ("scenario", "loops", "options", "message"),
    [
        (SCENARIO, ["rol"], {}, r"loops: no loop 'rol' \(did you mean \"roll\"\?\)"),
        ("tutorial_closed_lop", ["roll"], {}, r"no shipped scenario of that name \(did you mean"),
        (SCENARIO, ["roll_rate"], {}, r"roll_rate: tutorial_closed_loop does not fly it \(attitude_mode = \"angle\""),
        (SCENARIO, ["roll"], {"percentile": 0}, r"percentile: must lie in \(0, 100\], got 0"),
        (SCENARIO, ["roll"], {"percentile": 100.5}, r"percentile: must lie in \(0, 100\], got 100.5"),
        ("tutorial_roll", ["roll"], {}, r"the controller is not the cascaded PID"),
        (SCENARIO, ["roll"], {"sweep": "other.toml"}, r"its base scenario is tutorial_roll, not tutorial_closed_loop"),
        (SCENARIO, ["roll"], {"sweep": "spread.toml"}, r'vary."controller.gains.roll.kp": the sweep varies a gain'),
    ],
)  # fmt: skip
def test_bad_tunings_are_refused(scenario, loops, options, message, tmp_path):
    vary = '[vary."overrides.m"]\ndistribution = "uniform"\nrelative = 0.1\n'
    (tmp_path / "other.toml").write_text(f'scenario = "tutorial_roll"\nruns = 4\n{vary}', encoding="utf-8")
    (tmp_path / "spread.toml").write_text(
        f'scenario = "{SCENARIO}"\nruns = 4\n{vary}[vary."controller.gains.roll.kp"]\ndistribution = "lognormal"\n'
        "sigma_log = 0.1\n", encoding="utf-8",
    )  # fmt: skip
    if "sweep" in options:
        options = {**options, "sweep": tmp_path / options["sweep"]}
    with pytest.raises(TuneError, match=message):
        tune(scenario, loops, **options)


def test_the_command_refuses_a_percentile_outside_its_range(capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(["tune", SCENARIO, "--loops", "roll", "--sweep", "tutorial_mass_spread", "--percentile", "0"])
    assert stop.value.code == 2
    assert "a percentile must lie in (0, 100]" in capsys.readouterr().err
    assert cli.main(["tune", SCENARIO, "--loops", "roll", "--percentile", "50"]) == 2
    assert "--percentile: a percentile of the runs' costs needs --sweep" in capsys.readouterr().err
    assert cli.main(["tune", SCENARIO, "--loops", "roll,yaw"]) == 2
    assert 'yaw: tutorial_closed_loop does not fly it (yaw_mode = "rate"' in capsys.readouterr().err


def test_tuning_lowers_the_tutorial_cost_and_the_tuned_loop_is_stable(tmp_path):
    duration = 6.0  # the take-off and the first roll pulse (0.2 rad at 3-5 s)
    result = tune(SCENARIO, ["roll"], duration=duration, workers=2, generations=5, population=5, seed=1)
    assert result.after < result.before
    spec = TuneSpec(SCENARIO, duration, ("roll",), tuple(result.start))
    here = candidate_costs(spec, np.array([list(result.start.values()), list(result.tuned.values())]))
    assert here[:, 0] == pytest.approx([result.before, result.after], rel=1e-12)  # flown again in this process
    scenario = load_scenario(SCENARIO)
    assert loop_linearization(scenario, result.gains, "roll").spectral_radius < 1
    document = read_toml(scenario_path(SCENARIO), SCENARIO)
    document["controller"] |= tomllib.loads(fragment(result))["controller"]
    document["duration"] = 20.0  # a roll step held long enough to settle: 0.2 rad at 1 s, the height held at 1 m
    document["reference"] = {"Z": -1.0, "phi": {"type": "step", "time": 1.0, "value": 0.2}}
    document["initial"] = {"Z": -1.0}
    tuned = parse_scenario(document, "tuned", "tuned")
    assert tuned.controller().gains == result.gains
    flight = tuned.run()
    found = metrics.evaluate(flight, tuned.duration, tuned.reference())  # phi: its first jump, at 1 s
    assert bool(found["finished"][0])
    assert 0 < found["phi.settling_time"][0] < 19.0  # in the 2 % band of the step before the flight's end
