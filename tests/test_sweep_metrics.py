"""Run metrics (derive.sweep.metrics) against closed forms: step responses of first and second order
systems, a free fall onto the ground, crafted battery cut-offs and divergences, tilts.

Reference values: a first-order response 1 - exp(-t / tau) rises (10-90 %) in tau ln 9 and settles
into 2 % in tau ln 50; a second-order one with damping zeta overshoots by exp(-pi zeta / sqrt(1 - zeta^2))
(Ogata, Modern Control Engineering, 5th ed., sec. 5-3), its rise time found here by brentq on the
closed form; a fall from rest through h reaches sqrt(2 g h). Records every 1 ms: an interpolated
crossing is within dt^2 |x''| / (8 |x'|) of the continuous one (below 1e-6 s for the first-order
responses here, 2e-6 s for the second-order ones, which start with zero slope), a sampled peak within
|x''| dt^2 / 8 (5e-6 of the step).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from derive.airframes import builtin_airframe
from derive.catalog import build
from derive.sim.control import OpenLoop
from derive.sim.engines import simulate
from derive.sim.plant import Plant
from derive.sim.references import Constant, Pulses, Ramp, Setpoints, Step, Waypoints
from derive.sim.result import Result
from derive.sweep import metrics
from derive.sweep.metrics import Step as MetricStep
from derive.sweep.metrics import evaluate, metric_names, steps_of

DT = 1e-3
G = 9.81


def crafted(t: np.ndarray, states: dict[str, np.ndarray], outputs: dict[str, np.ndarray] | None = None,
            ended: np.ndarray | None = None) -> Result:  # fmt: skip
    """A Result built by hand: states and outputs (K, n) by name, no inputs, g = 9.81."""
    outputs = outputs or {}
    x = np.stack(list(states.values()), axis=2)
    k, n = x.shape[:2]
    y = np.stack(list(outputs.values()), axis=2) if outputs else np.zeros((k, n, 0))
    params = np.tile([1.0, 0.2, 0.01, 0.01, 0.02, 1e-5, 1e-5, 1e-7, 0.0, 0.0, 0.0, G], (n, 1))
    ended = np.full(n, t[-1]) if ended is None else ended
    return Result("crafted", t, x, np.zeros((k, n, 0)), y, tuple(states), (), tuple(outputs), params, "crafted", ended)


def hovering(t: np.ndarray, n: int, **states: np.ndarray) -> dict[str, np.ndarray]:
    """X, Z, Z_dot of n vehicles at 1 m, overridden by ``states``."""
    base = {"X": np.zeros((len(t), n)), "Z": np.full((len(t), n), -1.0), "Z_dot": np.zeros((len(t), n))}
    return base | states


# -- steps -------------------------------------------------------------------------------------------


def test_the_steps_of_every_kind_of_signal():
    inf = math.inf
    assert steps_of(Step(1.0, 2.0, initial=0.5)) == [MetricStep(0.0, 0.5, 1.0, start=True), MetricStep(1.0, 2.0, inf)]
    assert steps_of(Pulses([[3, 5, 0.2], [9, 11, -0.2]])) == [
        MetricStep(0.0, 0.0, 3.0, start=True), MetricStep(3.0, 0.2, 5.0), MetricStep(5.0, 0.0, 9.0),
        MetricStep(9.0, -0.2, 11.0), MetricStep(11.0, 0.0, inf),
    ]  # fmt: skip
    assert steps_of(Waypoints([0, 10, 20], [0, 1, 0])) == [
        MetricStep(0.0, 0.0, 10.0, start=True), MetricStep(10.0, 1.0, 20.0), MetricStep(20.0, 0.0, inf),
    ]  # fmt: skip
    assert steps_of(Constant(3.0)) == [MetricStep(0.0, 3.0, inf, start=True)]
    assert steps_of(Ramp(start=1.0, slope=1.0)) == [MetricStep(0.0, 0.0, 1.0, start=True)]  # a ramp is no jump
    assert steps_of(Ramp(start=0.0, slope=1.0)) == [None]  # not flat at t = 0: no start either
    assert steps_of(lambda t: 1.0) == []  # a callable of one's own: only calling it tells its value


def _first_order(t: np.ndarray, taus: np.ndarray, at: float) -> np.ndarray:
    return np.where(t[:, None] < at, 0.0, 1.0 - np.exp(-(t[:, None] - at) / taus))


def test_a_first_order_step_rises_in_tau_ln9_and_settles_in_tau_ln50():
    taus = np.array([0.2, 0.5, 1.0])
    t = np.arange(11001) * DT  # the step at 1 s, then 10 s
    x = _first_order(t, taus, 1.0)
    result = crafted(t, hovering(t, 3, X=x))
    out = evaluate(result, t[-1], Setpoints({"X": Step(1.0, 1.0)}))
    assert out["X.rise_time"] == pytest.approx(taus * math.log(9), abs=1e-6)
    assert out["X.settling_time"] == pytest.approx(taus * math.log(50), abs=1e-6)
    assert np.all(out["X.overshoot"] == 0.0)
    assert out["X.steady_state_error"] == pytest.approx(np.exp(-(t[-1] - 1.0) / taus), rel=1e-12)
    error = x - np.where(t >= 1.0, 1.0, 0.0)[:, None]
    assert out["X.rms_error"] == pytest.approx(np.sqrt(np.mean(error**2, axis=0)), rel=1e-12)
    # step 0, the start, is from 0 to 0: no step
    assert np.all(np.isnan(evaluate(result, t[-1], {"X": Step(1.0, 1.0)}, steps={"X": 0})["X.rise_time"]))


def test_the_start_is_the_step_from_each_vehicles_initial_value():
    taus, start = np.array([0.3, 0.6]), np.array([0.3, -2.0])
    t = np.arange(8001) * DT
    x = 1.0 - (1.0 - start) * np.exp(-t[:, None] / taus)
    out = evaluate(crafted(t, hovering(t, 2, X=x)), t[-1], {"X": Constant(1.0)})  # no jump: the start
    assert out["X.rise_time"] == pytest.approx(taus * math.log(9), abs=1e-6)
    assert out["X.settling_time"] == pytest.approx(taus * math.log(50), abs=1e-6)


def test_a_steps_window_ends_at_the_next_breakpoint():
    """A pulse of 1 from 1 s to 3 s: the window is [1, 3); the error at its end is exp(-2 / tau)."""
    taus = np.array([0.2, 0.25])
    t = np.arange(6001) * DT
    x = np.where(t[:, None] < 3.0, _first_order(t, taus, 1.0), np.exp(-2 / taus) * np.exp(-(t[:, None] - 3) / taus))
    out = evaluate(crafted(t, hovering(t, 2, X=x)), t[-1], {"X": Pulses([[1.0, 3.0, 1.0]])})
    assert out["X.rise_time"] == pytest.approx(taus * math.log(9), abs=1e-6)
    assert out["X.steady_state_error"] == pytest.approx(np.exp(-(2.0 - DT) / taus), rel=1e-9)  # the record at 2.999 s
    falling = evaluate(crafted(t, hovering(t, 2, X=x)), t[-1], {"X": Pulses([[1.0, 3.0, 1.0]])}, steps=2)
    assert falling["X.rise_time"] == pytest.approx(taus * math.log(9), abs=1e-6)  # from exp(-2/tau) to 0


def test_a_second_order_step_overshoots_by_the_closed_form():
    zetas, omega = np.array([0.2, 0.5, 0.7]), 2 * math.pi
    t = np.arange(16001) * DT
    s = np.maximum(t - 1.0, 0.0)[:, None]
    wd = omega * np.sqrt(1 - zetas**2)
    x = 1 - np.exp(-zetas * omega * s) * (np.cos(wd * s) + zetas / np.sqrt(1 - zetas**2) * np.sin(wd * s))
    out = evaluate(crafted(t, hovering(t, 3, X=x)), t[-1], {"X": Step(1.0, 1.0)})
    assert out["X.overshoot"] == pytest.approx(np.exp(-np.pi * zetas / np.sqrt(1 - zetas**2)), abs=2e-5)
    for i, (zeta, w) in enumerate(zip(zetas, wd)):
        def response(time, zeta=zeta, w=w):
            return 1 - math.exp(-zeta * omega * time) * (math.cos(w * time) + zeta / math.sqrt(1 - zeta**2) * math.sin(w * time))

        peak = math.pi / w  # the response rises monotonically up to its first peak
        rise = brentq(lambda u: response(u) - 0.9, 0, peak, xtol=1e-14) - brentq(lambda u: response(u) - 0.1, 0, peak, xtol=1e-14)
        assert out["X.rise_time"][i] == pytest.approx(rise, abs=5e-6), zeta


def test_angle_errors_are_wrapped():
    """A yaw step from 3.0 rad to -3.0 rad is 2 pi - 6 = 0.283 rad the short way round."""
    tau, short = 0.4, 2 * math.pi - 6.0
    t = np.arange(6001) * DT
    psi = np.remainder(3.0 + short * _first_order(t, np.array([tau]), 1.0) + math.pi, 2 * math.pi) - math.pi
    states = hovering(t, 1) | {"phi": np.zeros_like(psi), "theta": np.zeros_like(psi), "psi": psi}
    out = evaluate(crafted(t, states), t[-1], {"psi": Step(1.0, -3.0, initial=3.0)})
    assert out["psi.rise_time"] == pytest.approx([tau * math.log(9)], abs=1e-6)
    assert out["psi.settling_time"] == pytest.approx([tau * math.log(50)], abs=1e-6)
    assert out["psi.rms_error"][0] < short


# -- how a flight ended ----------------------------------------------------------------------------


def test_a_vehicle_with_its_motors_off_hits_the_ground_at_sqrt_2gh():
    """A real flight: table6_x on the tutorial's airframe (no air resistance) dropped from 2 m with
    its rotors stopped, beside one resting on the ground. The records after the touchdown hold a
    vertical speed of 0 (the ground event); the estimate from the last airborne records is exact."""
    model = build("table6_x")
    airframe = builtin_airframe("ferry_tutorial")
    plant = Plant(model, np.tile(airframe.values_for(model.params), (2, 1)), 1e-3)
    x0 = np.zeros((2, model.nx))
    x0[0, model.index("Z")] = -2.0
    result = simulate(plant, x0, OpenLoop([0.0] * 4, rate=100), 1.0, record_rate=50)
    assert result.signal("Z", 0)[-1] == 0.0 and result.signal("Z_dot", 0)[-1] == 0.0
    out = evaluate(result, 1.0)
    assert out["impact_speed"][0] == pytest.approx(math.sqrt(2 * airframe["g"] * 2.0), rel=1e-9)
    assert np.isnan(out["impact_speed"][1])  # on the ground throughout: no touchdown
    assert list(out["crashed"]) == [True, False] and out["finished"].all() and not out["diverged"].any()


def test_a_slow_descent_is_a_landing_not_a_crash():
    """0.5 m/s down to the ground at t = 2 s (the last two airborne records give a = 0)."""
    t = np.arange(151) * 0.02
    z = np.minimum(-1.0 + 0.5 * t, 0.0)[:, None]
    w = np.where(z < 0, 0.5, 0.0)
    result = crafted(t, hovering(t, 1, Z=z, Z_dot=w))
    out = evaluate(result, t[-1])
    assert out["impact_speed"] == pytest.approx([0.5], rel=1e-12) and not out["crashed"][0]
    assert evaluate(result, t[-1], crash_speed=0.4)["crashed"][0]


def test_cut_off_divergence_and_the_battery_are_read_up_to_each_vehicles_end():
    """Three vehicles, V_batt = 12 - 0.1 t, I_batt = 2 A: one flies the 10 s, one cuts off at 5 s and
    then falls to the ground (in a batch a cut-off vehicle goes on being recorded: none of that
    counts), one diverges at 3 s. Energies: 2 (12 t - 0.05 t^2) up to each one's last record."""
    t = np.arange(101) * 0.1
    z = np.full((101, 3), -1.0)
    w = np.zeros((101, 3))
    z[60:, 1], w[50:60, 1] = 0.0, 10.0  # after the cut-off: falling, on the ground at 6 s
    x = np.zeros((101, 3))
    x[30:, 2] = np.nan
    states = hovering(t, 3, X=x, Z=z, Z_dot=w)
    states["Z"][30:, 2] = np.nan
    voltage = np.tile(12.0 - 0.1 * t[:, None], (1, 3))
    voltage[51:, 1] = 5.0  # the motors off: whatever it reads then is not the run's
    outputs = {"V_batt": voltage, "I_batt": np.full((101, 3), 2.0)}
    result = crafted(t, states, outputs, ended=np.array([t[-1], 5.0, t[30]]))
    out = evaluate(result, 10.0)
    assert list(out["finished"]) == [True, False, False]
    assert list(out["cutoff"]) == [False, True, False]
    assert list(out["diverged"]) == [False, False, True]
    assert not out["crashed"].any() and np.isnan(out["impact_speed"]).all()

    def drawn(until):
        return 2 * (12 * until - 0.05 * until**2)

    assert out["energy"] == pytest.approx([drawn(t[-1]), drawn(5.0), drawn(t[29])], rel=1e-12)
    assert out["min_voltage"] == pytest.approx([12 - 0.1 * t[-1], 11.5, 12 - 0.1 * t[29]], rel=1e-12)


def test_what_does_not_apply_is_nan():
    t = np.arange(11) * 0.1
    out = evaluate(crafted(t, hovering(t, 2)), 1.0, {"Z": -1.0})  # a constant setpoint the vehicles hold
    assert list(out) == metric_names({"Z": -1.0})
    for name in ("impact_speed", "max_tilt", "energy", "min_voltage", "Z.rise_time", "Z.overshoot"):
        assert np.isnan(out[name]).all(), name
    assert out["Z.rms_error"] == pytest.approx([0.0, 0.0])
    assert not out["cutoff"].any() and out["finished"].all()


def test_the_tilt_from_euler_angles_and_from_quaternions():
    t = np.arange(3) * 0.1
    euler = hovering(t, 1) | {"phi": np.full((3, 1), 0.3), "theta": np.full((3, 1), 0.4)}
    assert evaluate(crafted(t, euler), 0.2)["max_tilt"] == pytest.approx([math.acos(math.cos(0.3) * math.cos(0.4))])
    about_x = [math.cos(0.25), math.sin(0.25), 0.0, 0.0]  # 0.5 rad about x, a quaternion of length 2
    q = {c: np.full((3, 1), 2 * v) for c, v in zip(("qw", "qx", "qy", "qz"), about_x)}
    assert evaluate(crafted(t, hovering(t, 1) | q), 0.2)["max_tilt"] == pytest.approx([0.5], rel=1e-12)


def test_the_declared_metrics_are_the_ones_returned():
    names = metric_names(Setpoints({"Z": Step(1, -2, initial=-1), "psi_rate": 0.5}))
    assert names[: len(metrics.FLIGHT_METRICS)] == [m.name for m in metrics.FLIGHT_METRICS]
    assert names[len(metrics.FLIGHT_METRICS) :] == [f"Z.{m.name}" for m in metrics.STEP_METRICS]  # psi_rate: none


# -- downsampled trajectories ----------------------------------------------------------------------


def test_a_downsampled_trajectory_is_the_last_record_at_or_before_each_time():
    """Records every 0.03 s over 1.2 s, Z = -t; 5 points at 0, 0.3, 0.6, 0.9, 1.2 s hold the records at
    0, 0.3, 0.6, 0.9, 1.2 s (on the grid), and at 0.25 s steps the ones at 0, 0.24, 0.48, 0.75, 0.99;
    a vehicle that ended at 0.5 s has NaN after its last record read; only referenced axes are kept."""
    t = np.arange(41) * 0.03
    z = np.column_stack([-t, -2 * t])
    ended = np.array([t[-1], 0.5])
    result = crafted(t, hovering(t, 2, Z=z), ended=ended)
    paths = metrics.trajectories(result, 1.2, {"Z": -1.0}, points=5)
    assert list(paths) == ["Z"] and paths["Z"].dtype == np.float32 and paths["Z"].shape == (2, 5)
    assert paths["Z"][0].tolist() == pytest.approx([0.0, -0.3, -0.6, -0.9, -1.2], abs=1e-6)
    assert paths["Z"][1, :2].tolist() == pytest.approx([0.0, -0.6], abs=1e-6) and np.isnan(paths["Z"][1, 2:]).all()
    on_quarters = metrics.trajectories(result, 1.0, {"Z": -1.0}, points=5)["Z"][0]
    assert on_quarters.tolist() == pytest.approx([0.0, -0.24, -0.48, -0.75, -0.99], abs=1e-6)
    assert metrics.trajectories(result, 1.2, None) == {}
