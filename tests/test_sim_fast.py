"""The compiled closed loop (derive.sim.c_loop) against the Python loop of derive.sim.engines.simulate.

``engine="c"`` promises the results of ``engine="python"``; the independent reference is the Python
loop itself, flown with the same plant, controller, sensors, wind and seeds. Where the two may
round differently it is numpy's doing, and the tests pin that down:

* the cascaded PID is one generated kernel (derive/controllers) printed twice, into the numpy module
  the Python loop calls and the C the compiled loop links: the same operations in the same order;
* numpy hands matrix products to BLAS (blocked sums with fused multiply-adds, in an order that
  even depends on the batch size): the LQR's ``e @ K.T``. Flown on the Python loop with that
  product summed term by term (``InOrderLQR`` below), the results are identical;
* numpy computes ``sin``, ``cos``, ``arctan2`` and ``arcsin`` with its own SIMD code on some CPUs
  (the cascaded PID's heading, Euler angles and position loop; the LQR's heading); with numpy's
  dispatch turned off (``NPY_DISABLE_CPU_FEATURES``, in a subprocess) it uses the C library, and
  the results are identical.

Everything else is bit for bit; with both effects as they are, the results agree to 1e-12 of each
signal's largest magnitude (at least 1, in SI units): what a few ulps of difference in a
transcendental function, fed back for a flight of a few seconds, leaves.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import math
import os
import subprocess
import sys
import tomllib
import warnings
from collections.abc import Callable
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from derive import analysis, casadi_backend
from derive.airframes import builtin_airframe
from derive.catalog import build, default_airframe
from derive.controllers import gains
from derive.sim import c_loop, library, references, sensors, wind
from derive.sim.cascaded_pid import CascadedPID
from derive.sim.control import OpenLoop
from derive.sim.engines import simulate, takes
from derive.sim.lqr import LQR
from derive.sim.plant import Plant
from derive.sim.references import Pulses, Ramp, Setpoints, Step, Waypoints
from derive.sim.result import Result
from derive.sim.scenario import scenario_path

RATE = 500.0  # the controllers' rate: two plant steps of 1 ms per control step
TOLERANCE = 1e-12
#: Each kind the model has: a Gauss-Markov bias sampled faster than the loop (skipped instants),
#: a sensor slower than the loop (held readings), a constant bias, rotor speeds and the battery.
SENSORS = {
    "gyro": {"preset": "px4_iris", "rate": 1000},
    "accel": {"preset": "mpu6000", "rate": 250},
    "mocap": {"preset": "assumed", "rate": 100, "initial_bias": 0.01},
    "rpm": {"preset": "assumed", "rate": 500},
    "battery": {"preset": "assumed", "rate": 100},
}


# -- the flights ------------------------------------------------------------------------------------


class _InOrderProduct(np.ndarray):
    """A gain matrix ``K.T`` whose product ``e @ K.T`` sums term by term, as the C does (not BLAS)."""

    def __rmatmul__(self, e: np.ndarray) -> np.ndarray:
        gains = np.asarray(self)
        out = e[:, :1] * gains[0]
        for j in range(1, gains.shape[0]):
            out = out + e[:, j : j + 1] * gains[j]
        return out


class InOrderLQR(LQR):
    """The LQR with its product ``e @ K.T`` summed in order."""

    def reset(self, plant):
        super().reset(plant)
        self.design = dataclasses.replace(self.design, K=self.design.K.view(_InOrderProduct))


@dataclasses.dataclass(frozen=True)
class Case:
    """One flight. ``uses``: the numpy functions on its path that may not be the C library's;
    ``blas``: it has a matrix product numpy hands to BLAS."""

    model: str
    controller: str
    reference: object = None
    duration: float = 1.0
    record_rate: float | None = None
    uses: frozenset = frozenset()
    blas: bool = False
    label: str = ""

    @property
    def id(self) -> str:
        return f"{self.model}-{self.controller}" + (f"-{self.label}" if self.label else "")


def _vehicle_reference(t: float) -> dict:
    """A reference that is not a Setpoints: per-vehicle heights, and a position loop from t = 0.4 s."""
    values = {"Z": np.array([-1.0, -1.3]), "psi": 0.1}
    if t >= 0.4:
        values["X"] = 0.3
    return values


def _sooner(entry: dict, factor: float) -> dict:
    """A step or pulses entry of a [reference] table with its times divided by ``factor``."""
    if "time" in entry:
        return {**entry, "time": entry["time"] / factor}
    return {**entry, "plateaus": [[start / factor, end / factor, v] for start, end, v in entry["plateaus"]]}


def _per_vehicle_height(t: float) -> np.ndarray:
    """A signal of one's own in a Setpoints: each vehicle's height setpoint, the second one sinking."""
    return np.array([-1.0, -1.2 + 0.1 * t])


#: The generated cascaded PID evaluates every intermediate of its declaration, whatever the modes:
#: the heading's sine and cosine, the position loop's arctan2, the quaternion's Euler angles
#: (arctan2, arcsin) and the yaw wrap's floor.
_PID = frozenset({"cos", "sin", "arctan2", "arcsin", "floor"})
_EULER = _PID
_POSITION = _PID
_QUATERNION = _PID
_LQR = frozenset({"cos", "sin"})
_LQR_QUATERNION = frozenset({"cos", "arctan2", "arcsin"})
CLIMB = Setpoints({"Z": Step(0.3, -1.3, -1.0), "psi": Step(0.5, 0.2)})
TUTORIAL = Setpoints({"Z": -1.2, "phi": Pulses([[0.2, 0.5, 0.05]]), "psi_rate": 0.2})
MOVE = Setpoints({"X": Ramp(0.2, 0.5), "Y": -0.2, "Z": -1.5, "psi": 0.1})
HOLD = Setpoints({"X": Step(0.3, 0.2), "Z": -1.2, "psi": 0.1})
#: The tutorial scenario's references (steps and pulses) 50 times sooner: its 75 s in 1.5 s, every
#: breakpoint at a control step.
TUTORIAL_SCENARIO = references.from_config({
    axis: _sooner(entry, 50.0)
    for axis, entry in tomllib.loads(scenario_path("tutorial_closed_loop").read_text())["reference"].items()
})  # fmt: skip
#: A ramp that ends, straight lines between waypoints (one between control steps), held waypoints.
PATHS = Setpoints({
    "X": Ramp(0.1, 0.5, initial=0.2, end=0.6),
    "Y": Waypoints([0.1, 0.4, 0.7011], [0.0, 0.3, -0.1], interpolation="linear"),
    "Z": Waypoints([0.0, 0.5], [-1.0, -1.2]),
    "psi": Step(0.3, 0.1),
})  # fmt: skip
#: Tables on some axes, a signal only Python can evaluate (per vehicle) on another.
MIXED = Setpoints({"X": Ramp(0.2, 0.3), "Z": _per_vehicle_height, "psi": 0.1})
CASES = [
    Case("table6_x", "pid", CLIMB, uses=_EULER),
    Case("table6_x", "pid_tutorial", TUTORIAL, uses=_EULER),
    Case("table6_x", "pid_position", MOVE, uses=_POSITION),
    Case("table6_x", "lqr", HOLD, uses=_LQR, blas=True),
    Case("table6_x", "open_loop"),
    Case("table6_x", "pid_tutorial", TUTORIAL_SCENARIO, duration=1.5, uses=_EULER, label="scenario"),
    Case("rigid_x_real", "pid_position", PATHS, uses=_POSITION, label="paths"),
    Case("rigid_x_real", "pid_position", MIXED, uses=_POSITION, label="mixed"),
    Case("rigid_x_real", "pid", CLIMB, record_rate=100.0, uses=_EULER),
    Case("rigid_x_real", "pid_tutorial", TUTORIAL, uses=_EULER),
    Case("rigid_x_real", "pid_position", MOVE, uses=_POSITION),
    Case("rigid_x_real", "pid_vehicles", _vehicle_reference, uses=_POSITION),
    Case("rigid_x_real", "lqr", HOLD, record_rate=50.0, uses=_LQR, blas=True),
    Case("rigid_x_real", "open_loop"),
    Case("quat_x_real", "pid", CLIMB, uses=_QUATERNION),
    Case("quat_x_real", "pid_tutorial", TUTORIAL, uses=_QUATERNION),
    Case("quat_x_real", "pid_position", MOVE, uses=_QUATERNION | _POSITION),
    Case("quat_x_real", "lqr", HOLD, uses=_LQR | _LQR_QUATERNION, blas=True),
    Case("quat_x_dc", "pid_dc", CLIMB, uses=_QUATERNION),
    Case("quat_x_dc", "pid_dc_position", MOVE, uses=_QUATERNION | _POSITION),
    Case("quat_x_dc", "lqr", HOLD, uses=_LQR | _LQR_QUATERNION, blas=True),
    Case("quat_x_dc", "open_loop"),
]
BY_ID = {case.id: case for case in CASES}


def params_of(name: str, n: int) -> np.ndarray:
    """The model's airframe for every vehicle; vehicle 1 is 5 % heavier (its own constants)."""
    model = build(name)
    p = np.tile(builtin_airframe(default_airframe(name)).values_for(model.params), (n, 1))
    p[1:, model.param_names.index("m")] *= 1.05
    return p


@cache
def plant_of(name: str, n: int = 2) -> Plant:
    return Plant(build(name), params_of(name, n), 1e-3, n=n)


@cache
def hover_of(name: str) -> tuple[np.ndarray, np.ndarray]:
    return analysis.hover_point(build(name), params_of(name, 1)[0])


def start_of(name: str, n: int = 2) -> np.ndarray:
    """Hover at 1 m; vehicle 1 0.2 m north, turned 0.1 rad."""
    model = build(name)
    x0 = np.tile(hover_of(name)[0], (n, 1))
    x0[:, model.index("Z")] = -1.0
    x0[1, model.index("X")] = 0.2
    if "psi" in model.state_names:
        x0[1, model.index("psi")] = 0.1
    else:
        x0[1, model.indices("qw", "qz")] = math.cos(0.05), math.sin(0.05)
    return x0


def controller_of(case: Case, in_order: bool = False):
    name = case.controller
    if name == "open_loop":  # the hover commands, 0.1 % more for vehicle 1
        model = build(case.model)
        hover = hover_of(case.model)[1][[model.input_index(c) for c in plant_of(case.model).command_names]]
        return OpenLoop(np.stack([hover, 1.001 * hover]), RATE)
    if name == "lqr":
        return (InOrderLQR if in_order else LQR)(RATE)
    pid = CascadedPID
    if name == "pid_tutorial":
        return pid(gains.TUTORIAL_GAINS, RATE)
    return pid(gains.DEFAULT_GAINS, RATE, current_limit=10.0 if name.startswith("pid_dc") else None)


def flight(case: Case, engine: str, in_order: bool = False) -> Result:
    """``case`` flown by ``engine``, with noisy sensors and Dryden turbulence, a gust and a mean wind."""
    plant = plant_of(case.model)
    model = plant.model
    kinds = {kind: cfg for kind, cfg in SENSORS.items() if sensors._kind_channels(kind, model.output_names)}
    bank = sensors.SensorBank(sensors.from_config(kinds, model.output_names), model.output_names, plant.n, 11)
    gusty = wind.Sum(
        wind.Dryden(altitude=5.0, airspeed=1.0, w20=7.7),
        wind.Gust(start=0.2, duration=0.4, amplitude=[0.0, 3.0, -0.5]),
        wind.ConstantWind([0.5, 0.0, 0.0]),
    )
    return simulate(
        plant, start_of(case.model), controller_of(case, in_order), case.duration, reference=case.reference,
        wind=gusty if len(plant.wind_index) else None, sensors=bank if model.ny else None,
        record_rate=case.record_rate, seed=5, engine=engine,
    )  # fmt: skip


def assert_same(a: Result, b: Result, exact: bool, why: str = "") -> None:
    """Equal flights: bit for bit, or every signal to TOLERANCE of its largest magnitude (at least 1)."""
    assert a.reason == b.reason
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.ended, b.ended)
    for field in ("x", "u", "y"):
        ours, theirs = getattr(a, field), getattr(b, field)
        if exact:
            np.testing.assert_array_equal(ours, theirs, err_msg=field)
        else:
            assert ours.shape == theirs.shape
            scale = np.maximum(np.max(np.abs(ours), axis=(0, 1)), 1.0)
            worst = np.max(np.abs(ours - theirs) / scale, initial=0.0)
            assert worst <= TOLERANCE, f"{field}: {worst:.3g} of the scale ({why})"


@cache
def numpy_is_libm(name: str) -> bool:
    """Whether numpy's ``name`` returns the C library's results (it may use its own SIMD code)."""
    libm = ctypes.CDLL(ctypes.util.find_library("m"))
    c_name = {"arctan2": "atan2", "arcsin": "asin"}.get(name, name)
    function = getattr(libm, c_name)
    binary = name in ("arctan2", "hypot")
    function.restype, function.argtypes = ctypes.c_double, [ctypes.c_double] * (2 if binary else 1)
    rng = np.random.default_rng(0)
    a, b = rng.uniform(-1.0, 1.0, 4000), rng.normal(0.0, 3.0, 4000)
    ours = getattr(np, name)(a, b) if binary else getattr(np, name)(a)
    theirs = [function(p, q) for p, q in zip(a, b)] if binary else [function(p) for p in a]
    return bool(np.array_equal(ours, theirs))


def exact_here(case: Case) -> bool:
    return not case.blas and all(numpy_is_libm(name) for name in case.uses)


# -- the C loop equals the Python loop -----------------------------------------------------------------


@pytest.mark.parametrize("case", CASES, ids=[case.id for case in CASES])
def test_c_loop_equals_python_loop(case):
    """Every controller and mode with sensors and wind: bit for bit where numpy computes as the C
    library does (see the module docstring), else to TOLERANCE."""
    ours, theirs = flight(case, "c"), flight(case, "python")
    assert_same(ours, theirs, exact_here(case), why="numpy's BLAS or SIMD arctan2/arcsin")


@pytest.mark.parametrize("case", [c for c in CASES if c.blas and c.model.startswith(("table6", "rigid"))],
                         ids=lambda c: c.id)  # fmt: skip
def test_c_loop_differs_from_python_loop_only_by_blas(case):
    """The LQR on the Euler-angle models, its product summed in order on the Python side: identical."""
    if not all(numpy_is_libm(name) for name in case.uses):
        pytest.skip("numpy's trigonometry is not the C library's here (covered by the libm test)")
    assert_same(flight(case, "c"), flight(case, "python", in_order=True), exact=True)


def test_c_loop_equals_python_loop_with_numpy_on_the_c_library():
    """The cases with arctan2 and arcsin (and BLAS products, summed in order) in a subprocess whose
    numpy uses no SIMD dispatch: identical to the last bit."""
    from numpy._core import _multiarray_umath

    ids = [case.id for case in CASES if not exact_here(case)]
    env = dict(os.environ, NPY_DISABLE_CPU_FEATURES=" ".join(_multiarray_umath.__cpu_dispatch__))
    result = subprocess.run(
        [sys.executable, __file__, *ids], capture_output=True, text=True, env=env, check=False
    )
    assert result.returncode == 0, result.stdout + result.stderr


def _compare_in_order(ids: list[str]) -> int:
    """The subprocess of the test above: each case flown both ways, compared bit for bit."""
    failed = 0
    for case_id in ids:
        case = BY_ID[case_id]
        try:
            assert_same(flight(case, "c"), flight(case, "python", in_order=case.blas), exact=True)
        except AssertionError as error:
            print(f"{case_id}: {error}")
            failed += 1
    return failed


# -- how a flight ends ------------------------------------------------------------------------------------


def _dc_flight(capacities: list[float], engine: str, duration: float = 1.5, **columns: list[float]) -> Result:
    """quat_x_dc hovering at 1 m with noisy battery and rotor-speed sensors; t_cutoff 0.1 s unless
    ``columns`` (parameter name -> one value per vehicle) say otherwise."""
    name = "quat_x_dc"
    model = build(name)
    p = params_of(name, len(capacities))
    p[:, model.param_names.index("Q_batt")] = capacities
    p[:, model.param_names.index("t_cutoff")] = 0.1
    for parameter, values in columns.items():
        p[:, model.param_names.index(parameter)] = values
    plant = Plant(model, p, 1e-3)
    kinds = {"battery": SENSORS["battery"], "rpm": SENSORS["rpm"]}
    bank = sensors.SensorBank(sensors.from_config(kinds, model.output_names), model.output_names, plant.n, 3)
    x0 = start_of(name, max(plant.n, 2))[: plant.n]  # one vehicle: the first of two
    return simulate(plant, x0, CascadedPID(rate=RATE, current_limit=10.0), duration,
                    reference=Setpoints({"Z": -1.0}), sensors=bank, engine=engine)  # fmt: skip


def test_battery_cut_off_ends_both_at_the_same_step():
    """A 10 A s battery (vehicle 0) sinks below V_cutoff at about 0.6 s and cuts off t_cutoff = 0.1 s
    later: the same step, reason and readings in both loops; the other vehicle flies on to the end,
    and with both batteries small the flight ends at the second cut-off. (quat_x_dc: its inverse
    mixer and Euler angles round as in the first test.)"""
    one = [_dc_flight([10.0, 2520.0], engine) for engine in ("c", "python")]
    assert one[0].reason.startswith("battery cut-off") and one[0].ended[1] == 1.5
    assert 0.3 < one[0].ended[0] < 1.0
    assert_same(*one, exact=False)
    both = [_dc_flight([10.0, 12.0], engine) for engine in ("c", "python")]
    assert both[0].t[-1] == max(both[0].ended) < 1.5
    assert_same(*both, exact=False)


#: Four vehicles, each battery's (Q_batt C, V_cutoff V, t_cutoff s) its own: the tutorial's pack
#: with its 10 s timer, a 10 A s pack cut off at the first sample below 8.325 V, the same pack with a
#: 0.3 s timer, and a 20 A s pack with a 0.5 V cut-off and a 600 s timer, which empties first.
BATTERIES = {"Q_batt": [2520.0, 10.0, 10.0, 20.0], "V_cutoff": [8.325, 8.325, 8.325, 0.5],
             "t_cutoff": [10.0, 0.0, 0.3, 600.0]}  # fmt: skip


def test_per_vehicle_timers_end_both_loops_alike():
    """Each vehicle's own V_cutoff and t_cutoff, in one flight: both loops end each vehicle at the same
    step with the same reason and the same flight (the first flies to the end, the second cuts off
    at its first sample below V_cutoff, the third 0.3 s after its voltage went below, the fourth when
    its soc reaches 0, last), and a vehicle's motors are off from the control step that starts at
    its cut-off on. Each vehicle flown alone: the same end and reason in both loops, the reason its own."""
    capacities, others = BATTERIES["Q_batt"], {k: v for k, v in BATTERIES.items() if k != "Q_batt"}
    batch = [_dc_flight(capacities, engine, 4.0, **others) for engine in ("c", "python")]
    assert_same(*batch, exact=False)
    assert batch[0].reason == batch[1].reason
    assert np.array_equal(batch[0].ended, batch[1].ended)
    ended = batch[0].ended
    assert ended[0] == 4.0 and 0.3 < ended[1] < ended[2] < ended[3] < 4.0
    assert batch[0].reason.startswith(f"battery empty: soc reached 0 at t = {ended[3]:g} s")
    for i in (1, 2, 3):  # recorded at every control step: the motors off from the one at the cut-off on
        off = batch[0].t >= ended[i]
        throttles = batch[0].u[:, i, :4]
        assert np.all(throttles[off] == 0.0) and np.any(throttles[~off][-1] > 0.0)
    alone = []
    for i, q in enumerate(capacities):
        columns = {name: [values[i]] for name, values in others.items()}
        flights = [_dc_flight([q], engine, 4.0, **columns) for engine in ("c", "python")]
        assert flights[0].reason == flights[1].reason and flights[0].ended[0] == flights[1].ended[0]
        alone.append(flights[0].reason)
    assert alone[0] == "end of the flight at t = 4 s"
    assert alone[1].startswith("battery cut-off") and ", for 0 s (" in alone[1]
    assert alone[2].startswith("battery cut-off") and ", for 0.3 s (" in alone[2]
    assert alone[3].startswith("battery empty: soc reached 0 at t = ")


def test_diverging_state_ends_both_the_same_way(monkeypatch):
    """Vehicle 1's height setpoint jumps to -1e308 m at 0.5 s: infinite thrust, and its state stops
    being finite one step later; the C loop (in blocks of 7 steps) ends it at the same step with the
    same reason, NaN and inf where the Python loop has them. The other two fly on to the end, exactly
    as they fly without it."""
    monkeypatch.setattr(c_loop, "BLOCK_STEPS", 7)
    name = "table6_x"
    plant = Plant(build(name), params_of(name, 3), 1e-3)

    def setpoints(t: float) -> dict:
        return {"Z": np.array([-1.0, -1e308 if t >= 0.5 else -1.0, -1.0]), "psi": 0.1}

    results = []
    for engine in ("c", "python"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # numpy's inf - inf
            results.append(simulate(plant, start_of(name, 3), CascadedPID(gains.TUTORIAL_GAINS, RATE), 2.0,
                                    reference=setpoints, record_rate=100.0, engine=engine))  # fmt: skip
    assert results[0].reason == "vehicle 1: the state stopped being finite at t = 0.502 s"
    assert_same(*results, exact=numpy_is_libm("cos"))
    # vehicle 1 ended alone: the others flew to the end, as they fly without it
    np.testing.assert_array_equal(results[0].ended, [2.0, 0.502, 2.0])
    assert np.all(np.isfinite(results[0].x[:, [0, 2]])) and not np.all(np.isfinite(results[0].x[-1, 1]))
    alone = simulate(Plant(build(name), params_of(name, 3)[[0, 2]], 1e-3), start_of(name, 3)[[0, 2]],
                     CascadedPID(gains.TUTORIAL_GAINS, RATE), 2.0, reference=lambda t: {"Z": -1.0, "psi": 0.1},
                     record_rate=100.0, engine="c")  # fmt: skip
    np.testing.assert_array_equal(results[0].x[:, [0, 2]], alone.x)


def test_the_threads_of_a_flight_can_be_capped(monkeypatch):
    """QUADCOPTER_SIM_THREADS caps the threads a block is flown in (a sweep's Dask workers fly in one
    thread each); unset, one per usable core; a value that is not a count is refused by name."""
    cores = len(os.sched_getaffinity(0))
    many = 64 * (cores + 1)
    monkeypatch.delenv(c_loop.THREADS_VARIABLE, raising=False)
    assert c_loop._workers(many) == cores
    monkeypatch.setenv(c_loop.THREADS_VARIABLE, "1")
    assert c_loop._workers(many) == 1
    monkeypatch.setenv(c_loop.THREADS_VARIABLE, "0")
    with pytest.raises(ValueError, match=r"QUADCOPTER_SIM_THREADS='0': give a whole number of threads >= 1"):
        c_loop._workers(many)


def test_threads_do_not_change_the_flight(monkeypatch):
    """A block flown in threads, each on its own range of vehicles, is the single call's, bit for bit:
    with noisy sensors, wind and a vehicle that diverges (ranges fly the whole block); and when every
    vehicle of one range ends while the others fly on (the block is flown again as one call from the
    saved state), and when every vehicle ends (the flight ends at the same step)."""
    case = Case("rigid_x_real", "pid", CLIMB, duration=0.302, record_rate=100.0, uses=_EULER)
    monkeypatch.setattr(c_loop, "BLOCK_STEPS", 7)
    monkeypatch.setattr(c_loop, "_workers", lambda n: 1)
    one = flight(case, "c")
    monkeypatch.setattr(c_loop, "_workers", lambda n: 2)  # vehicles 0 | 1
    assert_same(flight(case, "c"), one, exact=True)

    name = "table6_x"
    plant = Plant(build(name), params_of(name, 5), 1e-3)

    def flown(jumps: list[float], workers: int) -> Result:  # vehicle i's setpoint jumps to -1e308 m at jumps[i]
        monkeypatch.setattr(c_loop, "_workers", lambda n: workers)
        at = np.array(jumps)

        def setpoints(t: float) -> dict:
            return {"Z": np.where(t >= at, -1e308, -1.0), "psi": 0.1}

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return simulate(plant, start_of(name, 5), CascadedPID(gains.TUTORIAL_GAINS, RATE), 0.2,
                            reference=setpoints, record_rate=100.0, engine="c")  # fmt: skip

    for jumps in ([0.05, 0.02, 1.0, 1.0, 1.0], [0.05, 0.02, 0.11, 0.03, 0.07]):  # ranges 0-1 | 2-4 (threads 2)
        single = flown(jumps, 1)
        for workers in (2, 3):
            assert_same(flown(jumps, workers), single, exact=True)
    assert single.t[-1] == pytest.approx(0.112) and single.reason.startswith("vehicle 1: ")


def test_blocks_do_not_change_the_flight(monkeypatch):
    """Blocks of 7 control steps, records every 5, a flight of 251 steps: the same as one block per
    1000 steps, bit for bit (both in C), and as the Python loop."""
    case = Case("rigid_x_real", "pid", CLIMB, duration=0.502, record_rate=100.0, uses=_EULER)
    whole = flight(case, "c")
    monkeypatch.setattr(c_loop, "BLOCK_STEPS", 7)
    blocks = flight(case, "c")
    assert_same(blocks, whole, exact=True)
    assert_same(blocks, flight(case, "python"), exact_here(case))
    assert len(blocks.t) == math.ceil(251 / 5) + 1 and blocks.t[-1] == 0.502


def test_controller_is_left_as_the_python_loop_leaves_it():
    """The generated PID's memory (integrals, filtered rates, last samples) after the flight."""
    case = BY_ID["rigid_x_real-pid"]
    controllers = [controller_of(case), controller_of(case)]
    for engine, pid in zip(("c", "python"), controllers):
        simulate(
            plant_of(case.model), start_of(case.model), pid, 0.5, reference=case.reference, engine=engine
        )
    ours, theirs = (c.z for c in controllers)
    assert ours.shape == (2, len(controllers[0].system.names("z"))) and np.any(ours != 0)
    scale = np.maximum(np.max(np.abs(theirs), axis=0), 1.0)
    assert np.max(np.abs(ours - theirs) / scale) <= TOLERANCE


# -- which loop flies -------------------------------------------------------------------------------------


class Hover:
    """A controller of one's own: the C loop cannot fly it."""

    rate = RATE

    def reset(self, plant):
        self.commands = np.tile(hover_of("rigid_x_real")[1][:4], (plant.n, 1))

    def update(self, t, signals, reference):
        return self.commands


@pytest.mark.parametrize(
    "controller, message",
    [
        (Hover(), r"engine='c': the controller is a .*Hover; the C loop flies only the built-in CascadedPID"),
        (OpenLoop(lambda t: np.full(4, 280.0), RATE), r"engine='c': the OpenLoop's commands are a schedule"),
        (type("MyPID", (CascadedPID,), {})(rate=RATE), r"engine='c': the controller is a .*MyPID"),
    ],
)
def test_engine_c_refuses_what_only_python_can_fly(controller, message):
    plant, x0 = plant_of("rigid_x_real"), start_of("rigid_x_real")
    with pytest.raises(ValueError, match=message):
        simulate(plant, x0, controller, 0.1, engine="c")
    auto, python = (simulate(plant, x0, controller, 0.1, engine=engine) for engine in ("auto", "python"))
    assert_same(auto, python, exact=True)  # "auto" falls back to the Python loop


def test_engine_auto_picks_the_c_loop_for_the_built_in_controllers():
    plant = plant_of("rigid_x_real")
    assert takes("auto", plant, CascadedPID(rate=RATE), wind.Dryden(5.0, 1.0, w20=7.7))
    assert not takes("python", plant, CascadedPID(rate=RATE))
    assert not takes("auto", plant, Hover())
    bank = sensors.SensorBank([], plant.model.output_names, 3, 0)
    assert "not for 2 vehicles" in c_loop.unsupported(plant, LQR(), None, bank)
    with pytest.raises(ValueError, match=r"engine: 'fortran' is not one of 'auto', 'python', 'c'"):
        simulate(plant, start_of("rigid_x_real"), Hover(), 0.1, engine="fortran")


# -- the blocks' inputs --------------------------------------------------------------------------------------


def test_sensor_plan_draws_what_sample_draws():
    """Readings assembled from plans over uneven chunks of time equal ``sample`` call by call: a
    Gauss-Markov bias at twice the call rate, a random walk at a third of it, a constant bias on
    channels that are not adjacent."""
    outputs = ("a", "b", "c", "d", "e", "f")
    bank_sensors = [
        sensors.Sensor("fast", ("a", "b"), 1000.0, 0.01, bias_random_walk=0.1, bias_tau=2.0),
        sensors.Sensor("slow", ("c",), 500.0 / 3, 0.02, bias_random_walk=0.3),
        sensors.Sensor("apart", ("f", "d"), 500.0, 0.03, initial_bias=[0.5, -0.5]),
    ]
    n, times = 3, np.arange(400) / 500.0
    rng = np.random.default_rng(1)
    y = rng.normal(size=(len(times) + 1, n, len(outputs)))
    reference = sensors.SensorBank(bank_sensors, outputs, n, 9)
    expected = [reference.sample(t, y[k]) for k, t in enumerate(times)]
    planned = sensors.SensorBank(bank_sensors, outputs, n, 9)
    held = np.zeros((n, len(outputs)))
    got, k = [], 0
    for size in (1, 2, 150, 7, 240):
        refresh, bias, noise = planned.plan(times[k : k + size])
        for j in range(size):
            fresh = refresh[j]
            held[:, fresh] = (y[k + j][:, fresh] + bias[j][:, fresh]) + noise[j][:, fresh]
            reading = held.copy()
            reading[:, ~planned.covered] = y[k + j][:, ~planned.covered]
            got.append(reading)
        k += size
    np.testing.assert_array_equal(np.array(got), np.array(expected))
    assert planned.bias.keys() == reference.bias.keys()
    for name in reference.bias:
        np.testing.assert_array_equal(planned.bias[name], reference.bias[name])
    with pytest.raises(ValueError, match="time went backwards"):
        planned.plan([0.1])


def test_built_in_signals_go_as_tables_and_the_others_as_values():
    """A Setpoints' built-in signals are handed over as their tables, concatenated axis after axis;
    only the other axes (a signal of one's own, per vehicle) are evaluated in Python, block by block;
    with none of them no array of values is made at all."""
    times = np.arange(3) / RATE
    tables = c_loop._reference_tables(MIXED)
    x, z, psi = (c_loop.REFERENCE_AXES.index(axis) for axis in ("X", "Z", "psi"))
    assert np.flatnonzero(tables["tabled"]).tolist() == [x, psi]
    assert tables["rows"].tolist() == [0, 1, 1, 1, 1, 1, 1, 1]  # X's one row, psi a constant
    assert tables["initial"][[x, psi]].tolist() == [0.0, 0.1]
    assert [tables[name].tolist() for name in ("row_t", "row_v", "row_s")] == [[0.2], [0.0], [0.3]]
    values, present = c_loop._reference_block(MIXED, times, 2, tables["tabled"])
    np.testing.assert_array_equal(values[:, :, z], [_per_vehicle_height(t) for t in times])
    assert not values[:, :, [x, psi]].any()
    assert present.tolist() == [[a in (x, z, psi) for a in range(len(c_loop.REFERENCE_AXES))]] * 3
    values, present = c_loop._reference_block(CLIMB, times, 2, c_loop._reference_tables(CLIMB)["tabled"])
    assert values is None and present.any()
    assert not c_loop._reference_tables(_vehicle_reference)["tabled"].any()  # not a Setpoints: called


@pytest.mark.parametrize(
    "profile",
    [
        lambda: wind.Dryden(altitude=5.0, airspeed=1.0, w20=7.7),
        lambda: wind.Gust(start=0.01, duration=0.02, amplitude=[1.0, -2.0, 0.5]),
        lambda: wind.Sum(
            wind.ConstantWind([1.0, 0.0, 0.0]), wind.Dryden(altitude=20.0, airspeed=3.0, w20=5.0)
        ),
    ],
    ids=["dryden", "gust", "sum"],
)
def test_wind_update_many_is_update_in_turn(profile: Callable[[], wind.WindProfile]):
    """The same winds and the same state afterwards (the next call continues alike)."""
    times = (np.arange(60)[:, None] / 1000.0 + np.arange(2) * 5e-4).ravel()
    position = np.zeros((4, 3))
    one, many = profile(), profile()
    one.reset(4, 21)
    many.reset(4, 21)
    expected = np.array([one.update(t, position) for t in times.tolist()])
    got = np.concatenate([many.update_many(times[:7], position), many.update_many(times[7:], position)])
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(many.update(0.07, position), one.update(0.07, position))


# -- the C itself --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("compiler", ["gcc", "clang"])
def test_closed_loop_c_compiles_without_warnings(compiler):
    """The rendered sim_control.c of the library (rigid_x_real) under the strict flags of the
    generated code's tests."""
    from conftest import STRICT, require_tool

    program = require_tool(compiler, compiler)
    model = build("rigid_x_real")
    plant_of("rigid_x_real")  # builds the library
    folder = (
        library.build_dir()
        / f"{model.name}_{library._fingerprint(model, casadi_backend.find_compiler())}"
    )
    source = folder / f"{model.name}_sim_control.c"
    command = [program, *STRICT, "-O2", "-c", str(source), "-o", os.devnull]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stderr


if __name__ == "__main__":  # the subprocess of test_c_loop_equals_python_loop_with_numpy_on_the_c_library
    sys.path.insert(0, str(Path(__file__).parent))
    sys.exit(_compare_in_order(sys.argv[1:]))
