"""Rotor failures (derive.sim.events): a scenario's ``[[failures]]`` and a plant's per-vehicle failure
times, validated; what a failure stops, derived from each model and checked against what its options
declare; a quadcopter that loses a rotor falls, flying as it did until then; both loops fly it alike.

The independent references: the unfailed flight (flown without failures, it must equal the failed one
bit for bit up to the failure), free fall (no vehicle falls faster with its rotors pushing up), the
models' own equations (the compiled ``f``: a stopped rotor's rates are exactly 0), and the Python
loop for the C loop (tests/test_sim_fast.py's comparison and tolerance).
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_sim_fast import InOrderLQR, assert_same
from test_sim_scenario import each_refused_with_its_own_message, refusal

from derive import casadi_backend, catalog
from derive.airframes import builtin_airframe
from derive.sim import c_loop, library
from derive.sim.engines import simulate
from derive.sim.events import rotor_stops
from derive.sim.lqr import LQR
from derive.sim.plant import Plant
from derive.sim.scenario import load_scenario

HOVER = """
model = "rigid_x"
duration = 1.0
[initial]
Z = -1.0
[controller]
type = "pid"
[reference]
Z = -1.0
"""


def _scenario(tmp_path, text: str, name: str = "failing.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return load_scenario(path), path


# -- the scenario's [[failures]] --------------------------------------------------------------------------

#: A motor lag idling at 50 rad/s: a zero command is clipped up to Omega_min, so its rotor cannot stop
#: (Omega3' = (50 - 0) / tau_m = 50 / 0.0125 s = 4000 rad/s^2).
IDLING = HOVER.replace("rigid_x", "rigid_x_real") + '[overrides]\nOmega_min = { value = 50, unit = "rad/s", source = "idle" }\n'
IDLING_MESSAGE = (
    r"failures: rotor 3 cannot stay stopped: with Omega3_cmd and its states at 0, the rate of Omega3 is 4000, not 0 "
    r"\(Omega_max = 320, Omega_min = 50, tau_m = 0\.0125; a motor lag lifts a zero command to Omega_min"
)
BAD = [
    (HOVER + "[[failures]]\nrotor = 5\ntime = 0.5\n", r"failures\[0\]\.rotor: 5 is not a rotor of rigid_x \(its rotors are 1 \.\. 4"),
    (HOVER + "[[failures]]\nrotor = 0\ntime = 0.5\n", r"failures\[0\]\.rotor: 0 is not a rotor"),
    (HOVER + "[[failures]]\nrotor = 2.0\ntime = 0.5\n", r"failures\[0\]\.rotor: 2\.0 is not a rotor"),
    (HOVER + "[[failures]]\nrotor = true\ntime = 0.5\n", r"failures\[0\]\.rotor: true is not a rotor"),
    (HOVER + "[[failures]]\nrotor = 1\ntime = -0.5\n", r"failures\[0\]\.time must be >= 0 s"),
    (HOVER + "[[failures]]\nrotor = 1\ntime = \"soon\"\n", r"failures\[0\]\.time must be a finite number"),
    (HOVER + "[[failures]]\nrotor = 1\ntime = inf\n", r"failures\[0\]\.time must be a finite number, got inf"),
    (HOVER + "[[failures]]\nrotor = 1\ntime = 0.5\nspeed = 0\n", r"failures\[0\]\.speed: unknown key.*a failure takes rotor, time"),
    (HOVER + "[[failures]]\nrotr = 1\ntime = 0.5\n", r"failures\[0\]\.rotr: unknown key \(did you mean \"rotor\"\?\)"),
    (HOVER + "[[failures]]\ntime = 0.5\n", r"failures\[0\]: missing key 'rotor'"),
    (HOVER + "[[failures]]\nrotor = 2\ntime = 0.5\n[[failures]]\nrotor = 2\ntime = 0.7\n",
     r"failures\[1\]\.rotor: rotor 2 fails twice \(failures\[0\] too\)"),
    (HOVER + "[failures]\nrotor = 9\ntime = 0.5\n", r"failures\.rotor: 9 is not a rotor"),
    ("failures = 3\n" + HOVER, r"failures must be a table or a list of tables"),
    ("failures = []\n" + HOVER, r"failures must be a table or a list of tables \(\[\[failures\]\] with rotor and time\), got \[\]"),
    (IDLING + "[[failures]]\nrotor = 3\ntime = 0.5\n", IDLING_MESSAGE),
]  # fmt: skip


@pytest.mark.parametrize("text, message", BAD, ids=[m for _, m in BAD])
def test_bad_failures_are_refused_naming_file_and_key(tmp_path, text, message):
    refusal(tmp_path, text, message)


def test_bad_failure_messages_are_all_different(tmp_path):
    each_refused_with_its_own_message(tmp_path, BAD)


def test_failures_in_a_file_are_each_rotors_time(tmp_path):
    """Rotors 1-based (Omega<i>), in any order, a single [failures] table too; the others never fail."""
    text = HOVER + "[[failures]]\nrotor = 4\ntime = 0.75\n[[failures]]\nrotor = 2\ntime = 0\n"
    sc, _ = _scenario(tmp_path, text)
    np.testing.assert_array_equal(sc.failures, [math.inf, 0.0, math.inf, 0.75])
    np.testing.assert_array_equal(sc.plant().failures, [[math.inf, 0.0, math.inf, 0.75]])
    one, _ = _scenario(tmp_path, HOVER + "[failures]\nrotor = 1\ntime = 0.25\n", "one.toml")
    np.testing.assert_array_equal(one.failures, [0.25, math.inf, math.inf, math.inf])
    none, _ = _scenario(tmp_path, HOVER, "none.toml")
    assert none.failures is None and none.plant().failures is None


# -- the plant's per-vehicle failure times ----------------------------------------------------------------


def _plant(name: str, n: int, failures, omega_min: float | None = None) -> Plant:
    model = catalog.build(name)
    params = np.tile(builtin_airframe(catalog.default_airframe(model)).values_for(model.params), (n, 1))
    if omega_min is not None:
        params[1:, model.param_names.index("Omega_min")] = omega_min  # every vehicle but the first
    return Plant(model, params, 1e-3, failures=failures)


@pytest.mark.parametrize("failures, message", [
    ([1.0, 2.0, 3.0], r"failures: expected \(2, 4\) or \(4,\) times .* got shape \(3,\)"),
    (np.ones((3, 4)), r"failures: expected \(2, 4\) or \(4,\) times .* got shape \(3, 4\)"),
    ([1.0, math.nan, math.inf, math.inf], r"failures: each time must be >= 0 s \(inf: never\), got nan"),
    ([[1.0, 2.0, math.inf, math.inf], [0.0, -1.0, 0.0, 0.0]], r"failures: each time must be >= 0 s .* got -1\.0"),
])  # fmt: skip
def test_plant_refuses_bad_failure_times(failures, message):
    with pytest.raises(ValueError, match=message):
        _plant("rigid_x", 2, failures)


def test_plant_refuses_only_the_vehicle_whose_rotor_cannot_stop():
    """Omega_min > 0 (an idling lag) lifts the zero command: refused for the vehicle that has it and a
    failure, not for one that has it and none."""
    never = [math.inf] * 4
    plant = _plant("rigid_x_real", 3, [[1.0, math.inf, math.inf, math.inf], never, never], omega_min=20.0)
    assert plant.failures.shape == (3, 4)
    with pytest.raises(ValueError, match=r"failures: rotor 2 of vehicle 2 cannot stay stopped: .* Omega2 is 1600, not 0"):
        _plant("rigid_x_real", 3, [never, never, [math.inf, 0.5, math.inf, math.inf]], omega_min=20.0)


# -- what a failure stops, for every model ---------------------------------------------------------------

#: Each model's rotor i: the input a failure forces to 0 and the states it sets to 0, as the options
#: declare them (derive/options.py): base models' inputs are the speeds, a lag's the commands with
#: the speeds as states, a DC motor's the duties with the speeds (and the coil currents) as states.
MODELS = [(name, ()) for name in catalog.ALL_MODELS] + [("quat_x", ("dc_inductance",)), ("rigid_x", ("lag", "wind"))]


def _expected(model) -> list[tuple[str, list[str]]]:
    states, inputs = set(model.state_names), model.input_names
    out = []
    for i in range(1, model.nrotors + 1):
        if f"throttle{i}" in inputs:
            out.append((f"throttle{i}", [f"Omega{i}"] + ([f"i{i}"] if f"i{i}" in states else [])))
        elif f"Omega{i}_cmd" in inputs:
            out.append((f"Omega{i}_cmd", [f"Omega{i}"]))
        else:
            out.append((f"Omega{i}", []))
    return out


def _model(name: str, options: tuple[str, ...]):
    return catalog.custom(name, options) if options else catalog.build(name)


@pytest.mark.parametrize("name, options", MODELS, ids=[n + "".join(f"+{o}" for o in opts) for n, opts in MODELS])
def test_each_rotor_stops_what_the_options_declare(name, options):
    model = _model(name, options)
    stops = rotor_stops(model)
    got = [(model.input_names[s.input], [model.state_names[i] for i in s.states]) for s in stops]
    assert got == _expected(model)


@pytest.mark.parametrize("name", ["rigid_x_real", "quat_x_real", "quat_x_dc"])
def test_a_stopped_rotor_stays_stopped_in_the_compiled_model(name):
    """The compiled ``f`` at random states and inputs, one rotor stopped (its input and the states
    of its stop at 0, its speed state among them): those states' rates are exactly 0, so RK4 keeps
    them at 0 between control instants; each rotor in turn. (Where the speeds are inputs there is no
    state to hold: the loops' zero input is the record's, test_a_batch_flies_each_vehicle_its_own_failures.)"""
    model = catalog.build(name)
    plant = _plant(name, 8, None)
    rng = np.random.default_rng(3)
    x = rng.uniform(-0.5, 0.5, (8, model.nx))
    u = rng.uniform(0.0, 1.0, (8, model.nu))
    rotors = [model.index(str(w)) for w in model.rotor_speeds if str(w) in model.state_names]
    if rotors:
        x[:, rotors] = rng.uniform(100.0, 300.0, (8, len(rotors)))
    if "soc" in model.state_names:
        x[:, model.index("soc")] = rng.uniform(0.3, 1.0, 8)
    if "qw" in model.state_names:
        q = model.indices("qw", "qx", "qy", "qz")
        x[:, q] /= np.linalg.norm(x[:, q], axis=1, keepdims=True)
    if not plant.command_names[0].startswith("throttle"):
        u[:, plant.command_index] *= 300.0
    for r, stop in enumerate(rotor_stops(model)):
        assert model.index(str(model.rotor_speeds[r])) in stop.states
        xs, us = x.copy(), u.copy()
        xs[:, list(stop.states)], us[:, stop.input] = 0.0, 0.0
        rates = plant.f(xs, us)
        assert np.all(rates[:, list(stop.states)] == 0.0)
        assert np.any(rates != 0.0)  # the vehicle itself still moves


# -- a quadcopter that loses a rotor -----------------------------------------------------------------------


def _fly(sc, failures, n: int = 1, engine: str = "auto", duration: float | None = None, controller=None):
    """``sc`` flown by ``n`` vehicles with ``failures`` ((nrotors,), (n, nrotors) or None), under its
    own controller unless ``controller`` is given."""
    plant = Plant(sc.model, np.tile(sc.params, (n, 1)), sc.dt, ground=sc.ground, wrap=sc.wrap,
                  rotor_limits=sc.rotor_limits, failures=failures)  # fmt: skip
    return simulate(
        plant, sc.x0, controller or sc.controller(), duration or sc.duration, reference=sc.reference(), wind=sc.wind(),
        sensors=sc.sensors(n), record_rate=sc.record_rate, seed=sc.seed, engine=engine,
    )  # fmt: skip


def test_the_shipped_quadcopter_falls_once_it_loses_a_rotor():
    """quad_rotor_failure: rotor 1 stops at 1 s. Until then the flight is the unfailed one bit for bit;
    from then on Omega1 is 0 in the record, and within 0.5 s the vehicle has lost more than 0.5 m
    and tilted more than 0.5 rad (the unfailed one holds Z and qx to 1e-6), but no more than free
    fall's 0.5 g t^2."""
    sc = load_scenario("quad_rotor_failure")
    assert sc.model.name == "quat_x" and list(sc.failures) == [1.0, math.inf, math.inf, math.inf]
    failed, unfailed = sc.run(), dataclasses.replace(sc, failures=None).run()
    before, after = failed.t < 1.0, failed.t >= 1.0
    assert before.sum() == 100 and after.sum() > 100
    for field in ("x", "u"):
        np.testing.assert_array_equal(getattr(failed, field)[before], getattr(unfailed, field)[before])
    assert np.all(failed["Omega1"][after] == 0.0) and np.all(failed["Omega1"][before] > 200.0)
    assert np.all(unfailed["Omega1"][after] > 200.0)

    window = (failed.t >= 1.0) & (failed.t <= 1.5)
    height = -failed["Z"][window]
    tilt = np.arccos(np.clip(1.0 - 2.0 * (failed["qx"] ** 2 + failed["qy"] ** 2), -1.0, 1.0))[window]  # body z from vertical
    assert height[0] - height[-1] > 0.5 and tilt.max() > 0.5
    dt, g = failed.t[window] - 1.0, sc.params[sc.model.param_names.index("g")]  # g: OS4's, 9.81 m/s^2
    assert np.all(height[0] - height <= 0.5 * g * dt**2 + 1e-12)
    assert np.max(np.abs(unfailed["Z"] + 2.0)) < 1e-6 and np.max(np.abs(unfailed["qx"])) < 1e-6
    assert failed.reason == "end of the flight at t = 3 s"


def test_a_failure_between_control_instants_acts_at_the_next_one():
    """At 500 Hz the controller samples at 1.000 and 1.002 s: a failure at 1.0005 s flies as one at
    1.002 s, bit for bit, and not as one at 1.000 s."""
    sc = dataclasses.replace(load_scenario("quad_rotor_failure"), record_rate=500.0)
    at = {t: _fly(sc, [t, math.inf, math.inf, math.inf], duration=1.1) for t in (1.0, 1.0005, 1.002)}
    np.testing.assert_array_equal(at[1.0005].x, at[1.002].x)
    assert not np.array_equal(at[1.0005].x, at[1.0].x)
    k = at[1.0005].t.searchsorted(1.0)
    assert at[1.0005]["Omega1"][k] > 200.0 and at[1.0005]["Omega1"][k + 1] == 0.0


# -- both loops, per vehicle ---------------------------------------------------------------------------------

#: Shipped scenarios with per-vehicle failures (vehicle 0: none), shortened: the base model with its
#: speeds as inputs, motor lags (their speed states) under the PID with wind and noisy sensors and
#: under the LQR, and DC motors on the battery (the duty and the speed state).
FLIGHTS = {
    "quad_rotor_failure": (2.0, [[math.inf] * 4, [1.0, math.inf, math.inf, math.inf], [math.inf, math.inf, 0.3, 1.2]]),
    "gust_rejection": (3.0, [[math.inf] * 4, [math.inf, math.inf, 2.5, math.inf], [0.5, math.inf, math.inf, 0.5]]),
    "lqr_hover": (1.5, [[math.inf] * 4, [math.inf, 0.8, math.inf, math.inf], [0.0, math.inf, math.inf, math.inf]]),
    "battery_endurance": (1.5, [[math.inf] * 4, [math.inf, math.inf, math.inf, 0.6], [1.0, 1.0, math.inf, math.inf]]),
}


def _batch(name: str, engine: str, in_order: bool = False):
    """Scenario ``name`` flown by the three vehicles of :data:`FLIGHTS` on ``engine`` (the LQR's
    product summed in order with ``in_order``, as test_sim_fast's InOrderLQR)."""
    duration, failures = FLIGHTS[name]
    sc = dataclasses.replace(load_scenario(name), duration=duration)
    controller = sc.controller()
    if in_order and type(controller) is LQR:
        assert set(sc.tables["controller"]) == {"type"}, "InOrderLQR(rate) is the scenario's LQR only without options"
        controller = InOrderLQR(sc.control_rate)
    return sc, _fly(sc, failures, 3, engine, controller=controller)


@pytest.mark.parametrize("name", FLIGHTS)
def test_a_batch_flies_each_vehicle_its_own_failures(name):
    """Three vehicles, each with its own failure times, on the C loop: each failed rotor exactly 0
    from its time on (its input, and the speed state where it has one), every rotor turning before
    the vehicle's first failure; each vehicle the same batch's unfailed flight bit for bit until its
    first failure (vehicle 0, which has none, throughout), and, without turbulence, vehicle 0 the
    single unfailed flight bit for bit. (A batch's Dryden turbulence rounds unlike a single
    vehicle's, by about 1e-14 m: there the batch is the reference.)"""
    sc, ours = _batch(name, "c")
    failures = FLIGHTS[name][1]
    unfailed = _fly(sc, None, 3, "c")
    stops = rotor_stops(sc.model)
    for v, times in enumerate(failures):
        healthy = ours.t < min(times)
        assert np.all(ours.u[healthy, v][:, [stop.input for stop in stops]] > 0.0)
        for r, time in enumerate(times):
            stopped = ours.t >= time
            assert np.all(ours.u[stopped, v, stops[r].input] == 0.0)
            for i in stops[r].states:
                assert np.all(ours.x[stopped, v, i] == 0.0)
        for field in ("x", "u", "y"):
            np.testing.assert_array_equal(getattr(ours, field)[healthy, v], getattr(unfailed, field)[healthy, v])
        assert healthy.all() == (v == 0)
    if sc.wind() is None:
        alone = _fly(sc, None, 1, "c")
        for field in ("x", "u", "y"):
            np.testing.assert_array_equal(getattr(ours, field)[:, :1], getattr(alone, field), err_msg=field)


def test_threads_and_blocks_fly_the_failures_alike(monkeypatch):
    """The C loop's batch in threads (each on its own range of vehicles, every one with its own
    failures) and in short blocks (failures inside a block and across its edges): the single call's
    flight, bit for bit."""
    name = "quad_rotor_failure"
    monkeypatch.setattr(c_loop, "_workers", lambda n: 1)
    single = _batch(name, "c")[1]
    monkeypatch.setattr(c_loop, "_workers", lambda n: 3)  # one vehicle per thread
    assert_same(_batch(name, "c")[1], single, exact=True)
    monkeypatch.setattr(c_loop, "_workers", lambda n: 1)
    monkeypatch.setattr(c_loop, "BLOCK_STEPS", 7)
    assert_same(_batch(name, "c")[1], single, exact=True)


def test_the_c_loop_flies_failures_as_the_python_loop():
    """The batches above on both loops, in a subprocess whose numpy uses the C library's arctan2 and
    arcsin (no SIMD dispatch) and with the LQR's product summed in order, as
    tests/test_sim_fast.py::test_c_loop_equals_python_loop_with_numpy_on_the_c_library: identical to
    the last bit. (In this process numpy's own arctan2 may differ by an ulp, which a tumbling
    vehicle amplifies beyond test_sim_fast's 1e-12.)"""
    from numpy._core import _multiarray_umath

    root = str(Path(__file__).resolve().parents[1])
    env = dict(os.environ, NPY_DISABLE_CPU_FEATURES=" ".join(_multiarray_umath.__cpu_dispatch__))
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])])
    result = subprocess.run([sys.executable, __file__, *FLIGHTS], capture_output=True, text=True, env=env, check=False)
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.parametrize("name", ["rigid_x", "rigid_x_real", "quat_x_dc"])
def test_the_driver_and_the_loop_compile_without_warnings(name):
    """The library's rendered driver (sim_fail among its events) and closed loop, for a model whose
    rotors are inputs (sim_fail touches no state), one with lag states and one with DC motors,
    under the strict flags of the generated code's tests (gcc)."""
    from conftest import STRICT, require_tool

    program = require_tool("gcc", "gcc")
    model = catalog.build(name)
    _plant(name, 1, None)  # builds the library
    folder = library.build_dir() / f"{model.name}_{library._fingerprint(model, casadi_backend.find_compiler())}"
    for source in (f"{model.name}_sim.c", f"{model.name}_sim_control.c"):
        command = [program, *STRICT, "-O2", "-c", str(folder / source), "-o", os.devnull]
        result = subprocess.run(command, capture_output=True, text=True, check=False)
        assert result.returncode == 0, f"{source}: {result.stderr}"


def _compare(names: list[str]) -> int:
    """The subprocess of the test above: each batch flown both ways, compared bit for bit."""
    failed = 0
    for name in names:
        try:
            assert_same(_batch(name, "c")[1], _batch(name, "python", in_order=True)[1], exact=True)
        except AssertionError as error:
            print(f"{name}: {error}")
            failed += 1
    return failed


if __name__ == "__main__":  # the subprocess of test_the_c_loop_flies_failures_as_the_python_loop
    sys.path.insert(0, str(Path(__file__).parent))
    sys.exit(_compare(sys.argv[1:]))
