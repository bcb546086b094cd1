"""Controllers and references (derive/sim/control.py, derive/sim/references.py) against closed forms.

Independent references: the reference signals' definitions evaluated by hand; the PID's terms
written out sample by sample; the hover rotor speed sqrt(m g / (4 b)) (four equal rotors carrying
the weight); the rotor geometry of derive.rotors (which side each rotor is on) for the signs of the
allocation; the DC motor's rows of f (CasADi) for the speed-to-duty feed-forward; python-control's
dlqr and ctrb for the LQR.
"""

from __future__ import annotations

import math
from functools import cache

import control as ct
import numpy as np
import pytest
import sympy as sp

from derive import analysis, casadi_backend, rotors
from derive.airframes import builtin_airframe
from derive.catalog import ALL_MODELS, build, default_airframe
from derive.controllers import blocks, design, gains
from derive.controllers.gains import Loop
from derive.controllers.system import DiscreteSystem, Part
from derive.model import Quantity, symbol
from derive.sim import control, controller_config, loop_layout, references
from derive.sim import lqr as sim_lqr
from derive.sim.cascaded_pid import CascadedPID
from derive.sim.plant import Plant
from derive.sim.result import euler_from_quaternion

RATE = 500.0


def params_of(name: str) -> np.ndarray:
    model = build(name)
    return np.array(builtin_airframe(default_airframe(name)).values_for(model.params))


@cache
def plant_of(name: str, n: int = 1) -> Plant:
    return Plant(build(name), params_of(name), 1e-3, n=n)


def value(name: str, param: str) -> float:
    model = build(name)
    return float(params_of(name)[model.param_names.index(param)])


def hover_speed(name: str) -> float:
    """sqrt(m g / (N b)): N equal rotors carrying the weight (typed here, not taken from the code)."""
    return math.sqrt(value(name, "m") * value(name, "g") / (build(name).nrotors * value(name, "b")))


def f_of(name: str, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    fns = casadi_backend.functions(build(name), compiled=False)
    return np.asarray(fns["f"](x, u, params_of(name)).full()).ravel()


def signals_at(name: str, x: np.ndarray, u: np.ndarray, n: int = 1) -> dict[str, np.ndarray]:
    """What the engine hands a controller at state x, inputs u: states, Euler angles, outputs."""
    model = build(name)
    out = {s: np.full(n, x[i]) for i, s in enumerate(model.state_names)}
    if "qw" in out:
        angles = euler_from_quaternion(x[model.indices("qw", "qx", "qy", "qz")])
        out.update({a: np.full(n, float(v)) for a, v in zip(("phi", "theta", "psi"), angles)})
    if model.ny:
        y = np.asarray(
            casadi_backend.functions(model, compiled=False)["h"](x, u, params_of(name)).full()
        ).ravel()
        out.update({s: np.full(n, y[i]) for i, s in enumerate(model.output_names)})
    return out


# -- references -----------------------------------------------------------------------------------


def test_constant_step_and_ramp_follow_their_definitions():
    assert references.Constant(1.5)(123.0) == 1.5
    step = references.Step(time=2.0, value=-2.0, initial=-1.0)
    assert [step(t) for t in (0.0, 1.999, 2.0, 10.0)] == [-1.0, -1.0, -2.0, -2.0]
    ramp = references.Ramp(start=1.0, slope=0.5, initial=2.0, end=3.0)
    # initial before the start, initial + slope (t - start) on the ramp, held from the end on
    assert [ramp(t) for t in (0.0, 1.0, 2.0, 3.0, 9.0)] == [2.0, 2.0, 2.5, 3.0, 3.0]
    assert references.Ramp(0.0, -1.0)(4.0) == -4.0  # no end: rises (here falls) for ever


def test_pulses_are_plateaus_and_zero_elsewhere():
    pulses = references.Pulses([(3, 5, 0.2), (9, 11, -0.2)])
    expected = {
        0.0: 0.0,
        2.99: 0.0,
        3.0: 0.2,
        4.99: 0.2,
        5.0: 0.0,
        8.0: 0.0,
        9.0: -0.2,
        10.5: -0.2,
        11.0: 0.0,
    }
    assert {t: pulses(t) for t in expected} == expected


def test_waypoints_hold_and_interpolate():
    hold = references.Waypoints([0, 10, 20], [0, 1, -1])
    assert [hold(t) for t in (-1, 0, 9.9, 10, 15, 20, 30)] == [0, 0, 0, 1, 1, -1, -1]
    linear = references.Waypoints([0, 10, 20], [0, 1, -1], interpolation="linear")
    # straight lines: 0 + 1 * 2.5 / 10 and 1 + (-2) * 5 / 10; the end values outside
    assert [linear(t) for t in (-1, 2.5, 10, 15, 25)] == pytest.approx([0, 0.25, 1, 0, -1])


def _times_at_and_around(*breakpoints: float) -> list[float]:
    """Each breakpoint, the floats just before and after it, and a grid from -5 s to 30 s."""
    near = [b for t in breakpoints for b in (math.nextafter(t, -math.inf), t, math.nextafter(t, math.inf))]
    return sorted({*near, *np.linspace(-5.0, 30.0, 701).tolist()})


def _step(t: float) -> float:
    """Step(time=2, value=-2, initial=-1): the initial value before its time, the value from it on."""
    return -1.0 if t < 2.0 else -2.0


def _ramp(t: float) -> float:
    """Ramp(start=1, slope=0.5, initial=2, end=3): 2 until 1 s, 2 + 0.5 (t - 1) until 3 s, then 3."""
    if t < 1.0:
        return 2.0
    return 2.0 + 0.5 * (t - 1.0) if t < 3.0 else 3.0


def _pulses(t: float) -> float:
    """Pulses [(3, 5, 0.2), (5, 6, 0.4), (9, 11, -0.2)], base 0.1: a plateau's value inside it."""
    for start, end, value in ((3.0, 5.0, 0.2), (5.0, 6.0, 0.4), (9.0, 11.0, -0.2)):
        if start <= t < end:
            return value
    return 0.1


WAYPOINT_TIMES, WAYPOINT_VALUES = [0.0, 10.0, 12.5, 20.0], [0.0, 1.0, -0.3, -1.0]


def _hold(t: float) -> float:
    """Waypoints held: the value of the latest waypoint at or before t (the first one's before it)."""
    before = [v for time, v in zip(WAYPOINT_TIMES, WAYPOINT_VALUES) if time <= t]
    return before[-1] if before else WAYPOINT_VALUES[0]


@pytest.mark.parametrize(
    "signal, definition, exact",
    [
        (references.Step(time=2.0, value=-2.0, initial=-1.0), _step, True),
        (references.Ramp(start=1.0, slope=0.5, initial=2.0, end=3.0), _ramp, False),
        (references.Pulses([(3, 5, 0.2), (5, 6, 0.4), (9, 11, -0.2)], base=0.1), _pulses, True),
        (references.Waypoints(WAYPOINT_TIMES, WAYPOINT_VALUES), _hold, True),
        (references.Waypoints(WAYPOINT_TIMES, WAYPOINT_VALUES, interpolation="linear"),
         lambda t: float(np.interp(t, WAYPOINT_TIMES, WAYPOINT_VALUES)), False),
        (references.Constant(-1.5), lambda t: -1.5, True),
    ],
    ids=["step", "ramp", "pulses", "hold", "linear", "constant"],
)  # fmt: skip
def test_segment_tables_are_the_signals_definitions(signal, definition, exact):
    """Each built-in signal's table (what the compiled loop evaluates) against the signal's
    definition, at every breakpoint, just before and after it and on a grid: the held values
    exactly, the ramp and the straight lines to 1e-15 (numpy.interp rounds in its own order); and
    calling the signal is evaluating its table."""
    table = signal.segments()
    assert references.segments_of(signal) == table
    times = _times_at_and_around(*table.times)
    ours = [table.at(t) for t in times]
    assert ours == [signal(t) for t in times]
    expected = [definition(t) for t in times]
    if exact:
        assert ours == expected
    else:
        np.testing.assert_allclose(ours, expected, rtol=1e-15, atol=1e-15)


def test_segment_tables_rows():
    """The rows themselves: a constant has none; a step one; a ramp its slope from its start and 0
    from its end (none when it ends where it starts); touching plateaus share the row where one ends
    and the next starts; linear waypoints the slopes to the next waypoint."""
    assert references.Constant(2.0).segments() == references.Segments(2.0)
    assert references.Step(1.0, 3.0, -1.0).segments() == references.Segments(-1.0, (1.0,), (3.0,), (0.0,))
    ramp = references.Ramp(start=1.0, slope=0.5, initial=2.0, end=3.0).segments()
    assert ramp == references.Segments(2.0, (1.0, 3.0), (2.0, 3.0), (0.5, 0.0))
    assert references.Ramp(1.0, -2.0).segments() == references.Segments(0.0, (1.0,), (0.0,), (-2.0,))
    assert references.Ramp(1.0, 0.5, 2.0, end=1.0).segments() == references.Segments(2.0)
    pulses = references.Pulses([(3, 5, 0.2), (5, 6, 0.4)], base=0.1).segments()
    assert pulses == references.Segments(0.1, (3.0, 5.0, 6.0), (0.2, 0.4, 0.1), (0.0, 0.0, 0.0))
    linear = references.Waypoints([0, 10, 20], [0, 1, -1], interpolation="linear").segments()
    assert linear == references.Segments(0.0, (0.0, 10.0, 20.0), (0.0, 1.0, -1.0), (0.1, -0.2, 0.0))
    with pytest.raises(ValueError, match="must increase strictly"):
        references.Segments(0.0, (1.0, 1.0), (0.0, 1.0), (0.0, 0.0))
    with pytest.raises(ValueError, match="2 times, 1 values and 2 slopes"):
        references.Segments(0.0, (1.0, 2.0), (0.0,), (0.0, 0.0))


def test_only_a_signal_that_evaluates_its_table_has_one():
    """A callable of one's own, or a built-in signal's subclass with a call of its own, is no table
    (the compiled loop calls it); a subclass that keeps the call keeps the table."""

    class Wobble(references.Step):
        def __call__(self, t: float) -> float:
            return super().__call__(t) + 0.01 * math.sin(t)

    class Named(references.Step):
        pass

    assert references.segments_of(lambda t: 1.0) is None
    assert references.segments_of(Wobble(1.0, 2.0)) is None
    assert references.segments_of(Named(1.0, 2.0)) == references.Step(1.0, 2.0).segments()
    assert references.segments_of(3.0) is None


def test_setpoints_from_a_toml_table():
    setpoints = references.from_config({
        "Z": {"type": "step", "time": 60, "value": -2, "initial": -1},
        "phi": {"type": "pulses", "plateaus": [[3, 5, 0.2], [9, 11, -0.2]]},
        "X": {"type": "waypoints", "times": [0, 10], "values": [0, 1], "interpolation": "linear"},
        "psi": {"type": "ramp", "start": 1, "slope": 0.1},
        "psi_rate": 0.05,
    })  # fmt: skip
    assert setpoints(4.0) == pytest.approx({"Z": -1.0, "phi": 0.2, "X": 0.4, "psi": 0.3, "psi_rate": 0.05})
    assert setpoints(60.0)["Z"] == -2.0
    assert "theta" not in setpoints(0.0)


@pytest.mark.parametrize(
    "cfg, message",
    [
        ({"W": 1.0}, r'reference: unknown axis "W"; the axes are X, Y, Z'),
        ({"Z": {"time": 1, "value": 2}}, r"reference\.Z: missing key 'type'"),
        ({"Z": {"type": "sine"}}, r'reference\.Z\.type: unknown type "sine"; choose one of constant, step'),
        ({"Z": {"type": "step", "value": 2}}, r"reference\.Z: a step needs the key\(s\) time"),
        ({"Z": {"type": "step", "time": 1, "value": 2, "valu": 3}},
         r'reference\.Z: unknown key\(s\) "valu" \(did you mean "value"\?\) for a step'),
        ({"X": {"type": "waypoints", "times": [0, 2, 1], "values": [0, 1, 2]}},
         r"reference\.X: Waypoints: times must increase strictly, but times\[2\] = 1 follows times\[1\] = 2"),
        ({"X": {"type": "waypoints", "times": [0, 1], "values": [0]}},
         r"reference\.X: Waypoints: 2 times but 1 values"),
        ({"X": {"type": "waypoints", "times": [0], "values": [0], "interpolation": "cubic"}},
         r"reference\.X: Waypoints: interpolation must be one of \('hold', 'linear'\)"),
        ({"phi": {"type": "pulses", "plateaus": [[3, 2, 0.1]]}},
         r"reference\.phi: Pulses: plateau 0 ends at 2 s, not after"),
        ({"phi": {"type": "pulses", "plateaus": [[0, 4, 0.1], [3, 5, 0.2]]}},
         r"reference\.phi: Pulses: plateau 1 starts at 3 s, before plateau 0 ends at 4 s"),
        ({"Z": "high"}, r"reference\.Z: expected a number or a table with a 'type', got \"high\""),
        ({"Z": {"type": "step", "time": True, "value": 1}},
         r"reference\.Z: Step: time must be a number, got true"),
        ({"Z": math.inf}, r"reference\.Z must be finite, got inf"),
        ({"psi": {"type": "ramp", "start": 5, "slope": 1, "end": 2}},
         r"reference\.psi: Ramp: end 2 s is before start 5 s"),
    ],
)  # fmt: skip
def test_bad_reference_tables_are_rejected_naming_key_and_problem(cfg, message):
    with pytest.raises(ValueError, match=message):
        references.from_config(cfg)


# -- the PID block ----------------------------------------------------------------------------------


class DeclaredPID:
    """The PID loop of derive.controllers.blocks (its declaration, evaluated by lambdify, per vehicle)
    behind the interface these tests were written for: ``update(setpoint, measurement, rate=None)``."""

    def __init__(self, kp=0.0, ki=0.0, kd=0.0, *, dt, n=1, limits=(-math.inf, math.inf), integral_limit=math.inf,
                 derivative_filter=0.0):  # fmt: skip
        self.gains = {"kp": kp, "ki": ki, "kd": kd, "integral_limit": integral_limit, "derivative_filter": derivative_filter}
        self.dt, self.n, self.limits = dt, n, limits
        self._steps, self.z = {}, None

    def _step(self, measured: bool):
        if measured not in self._steps:
            r, y, rate, dt, low, high = (symbol(n) for n in ("r", "y", "rate", "dt", "low", "high"))
            block = blocks.pid("loop", r - y, rate if measured else None, y, dt, ("1", "1"), low=low, high=high)
            inputs = [Quantity(n, "1", n) for n in ("r", "y", "rate")]
            top = Part(inputs=tuple(inputs), params=tuple(Quantity(n, "1", n) for n in ("dt", "low", "high")),
                       defaults=(0.0, 0.0, 0.0))  # fmt: skip
            part = top + block
            system = DiscreteSystem("pid", "test", "one PID loop", part.states, part.initial, part.inputs, part.params,
                                    part.defaults, (), (Quantity("u", "1", "u"),), sp.ImmutableMatrix(part.updates),
                                    sp.ImmutableMatrix([block.results["loop"]]), part.definitions)  # fmt: skip
            self._steps[measured] = (system, system.lambdified())
        return self._steps[measured]

    def update(self, setpoint, measurement, rate=None) -> np.ndarray:
        system, step = self._step(rate is not None)
        if self.z is None:
            self.z = [list(system.initial) for _ in range(self.n)]
        out = []
        for i in range(self.n):
            at = lambda v, i=i: float(np.broadcast_to(np.asarray(v, dtype=float), (self.n,))[i])
            values = {"dt": self.dt, "low": at(self.limits[0]), "high": at(self.limits[1]), "limit": math.inf}
            values |= {name: at(v) for name, v in self.gains.items()}
            k = [values[name.removesuffix("_loop")] for name in system.names("k")]
            self.z[i], (u,) = step(self.z[i], [at(setpoint), at(measurement), 0.0 if rate is None else at(rate)], k, [])
            out.append(u)
        self._system = system
        return np.array(out)

    @property
    def integral(self) -> np.ndarray:
        return np.array([z[self._system.index("z", "I_loop")] for z in self.z])

    def reset(self):
        self.z = None


PID = DeclaredPID


def test_pid_setpoint_step_gives_no_derivative_kick():
    """At a setpoint step the output jumps by kp * step (+ one sample of integral), not kd / dt."""
    kp, ki, kd, dt = 2.0, 0.5, 0.3, 0.01
    pid = PID(kp, ki, kd, dt=dt)
    assert pid.update(0.0, 1.0) == pytest.approx([kp * -1.0 + ki * -1.0 * dt])  # first sample: no history
    out = pid.update(5.0, 1.0)  # setpoint 0 -> 5, measurement unchanged
    assert out == pytest.approx([kp * 4.0 + ki * dt * (-1.0 + 4.0)])
    # a measurement step of the same size does give the derivative term -kd * (dy / dt)
    pid.reset()
    pid.update(0.0, 0.0)
    assert pid.update(0.0, 1.0) == pytest.approx([-kp - ki * dt - kd * 1.0 / dt])


def test_pid_uses_a_measured_rate_and_filters_it():
    tau, dt, kd = 0.02, 0.01, 1.0
    pid = PID(0.0, 0.0, kd, dt=dt, derivative_filter=tau)
    assert pid.update(0.0, 0.0, rate=2.0) == pytest.approx([-2.0])  # the filter starts at the first rate
    alpha = dt / (tau + dt)  # backward Euler of tau d' + d = rate
    assert pid.update(0.0, 0.0, rate=5.0) == pytest.approx([-(2.0 + alpha * 3.0)])
    assert pid.update(0.0, 0.0, rate=5.0) == pytest.approx([-(2.0 + (1 - (1 - alpha) ** 2) * 3.0)])


def test_pid_integrator_stops_while_saturated_and_recovers_at_once():
    kp, ki, dt, high = 0.1, 1.0, 0.01, 0.5
    pid = PID(kp, ki, dt=dt, limits=(-high, high))
    outputs = [pid.update(1.0, 0.0)[0] for _ in range(1000)]  # 10 s of error 1
    assert max(outputs) == high
    # integrating stopped when the output reached the limit: I = high - kp e
    assert pid.integral[0] == pytest.approx(high - kp)
    naive = ki * 1000 * dt  # 10 without anti-windup
    assert pid.integral[0] < naive / 20
    # the error reverses: the output leaves the limit on the first sample (a wound-up integrator
    # would hold it there for about naive / ki = 10 s)
    assert pid.update(-1.0, 0.0)[0] < high - kp


def test_pid_integral_and_output_limits():
    pid = PID(0.0, 10.0, dt=0.1, limits=(-1.0, 2.0), integral_limit=0.7)
    for _ in range(50):
        out = pid.update(1.0, 0.0)
    assert pid.integral[0] == pytest.approx(0.7) and out[0] == pytest.approx(0.7)
    pid = PID(3.0, dt=0.1, limits=(-1.0, 2.0))
    assert pid.update(10.0, 0.0)[0] == 2.0 and pid.update(-10.0, 0.0)[0] == -1.0


def test_pid_is_vectorized_over_vehicles():
    """Every vehicle's column is the scalar PID of its own signals and gains."""
    rng = np.random.default_rng(3)
    n, steps = 5, 40
    kp, ki, kd = rng.uniform(0.5, 2, n), rng.uniform(0, 1, n), rng.uniform(0, 0.1, n)
    setpoints, measurements = rng.normal(size=(steps, n)), rng.normal(size=(steps, n))
    batch = PID(kp, ki, kd, dt=0.01, n=n, limits=(-1.5, 1.5), integral_limit=0.4, derivative_filter=0.02)
    together = np.array([batch.update(s, m) for s, m in zip(setpoints, measurements)])
    for i in range(n):
        one = PID(
            kp[i], ki[i], kd[i], dt=0.01, limits=(-1.5, 1.5), integral_limit=0.4, derivative_filter=0.02
        )
        alone = [one.update(s, m)[0] for s, m in zip(setpoints[:, i], measurements[:, i])]
        assert together[:, i] == pytest.approx(alone, abs=1e-15)


# -- the cascaded PID and the allocation ------------------------------------------------------------


@pytest.mark.parametrize("name", ["rigid_x", "quat_plus", "nearhover_plus", "rigid_x_real", "table6_x_real"])
def test_cascaded_pid_at_hover_commands_the_hover_speeds(name):
    model = build(name)
    x0, u0 = analysis.hover_point(model, params_of(name))
    pid = CascadedPID(rate=RATE)
    pid.reset(plant_of(name))
    command = pid.update(0.0, signals_at(name, x0, u0), {"Z": 0.0, "psi": 0.0})
    assert command == pytest.approx(np.full((1, 4), hover_speed(name)), rel=1e-12)


def allocated_speeds(model, U, p) -> np.ndarray:
    """Rotor speeds of the generated controllers' allocation (derive.controllers.blocks.allocation,
    unsaturated: no top speed) for generalized inputs U at parameters p."""
    part, squares = blocks.allocation(model, [sp.Float(v) for v in U], sp.Float(0), sp.oo, sp.true, Part())
    values = dict(zip(model.p, p))
    for s, e in part.definitions:
        values[s] = e.xreplace(values)
    return np.sqrt([float(q.xreplace(values)) for q in squares])


@pytest.mark.parametrize("name", ["rigid_x", "rigid_plus", "quat_x_real"])
@pytest.mark.parametrize("axis, side", [(1, ("y", -1)), (2, ("x", +1))])
def test_roll_and_pitch_torque_demands_speed_up_the_rotors_the_layout_dictates(name, axis, side):
    """A positive roll torque (about body x, right side down) speeds up the rotors on the left
    (body -y), a positive pitch torque (nose up) the front ones (+x); which rotor is where comes from
    the geometry of derive.rotors, the sign each rotor gets from the model's mixer matrix."""
    model = build(name)
    U = [value(name, "m") * value(name, "g"), 0.0, 0.0, 0.0]
    hover = allocated_speeds(model, U, params_of(name))
    U[axis] = 0.2  # N: torque / l
    changed = allocated_speeds(model, U, params_of(name))
    mixer = np.asarray(model.mixer_matrix.xreplace(dict(zip(model.p, params_of(name)))), dtype=float)
    positions = [r.position(sp.Integer(1)) for r in rotors.layout(model.layout).rotors()]
    coordinate = [float(p["xy".index(side[0])]) for p in positions]
    for k in range(model.nrotors):
        if abs(coordinate[k]) < 1e-12:  # "+" layout: rotors on the axis do not take part
            assert mixer[axis, k] == 0 and changed[k] == pytest.approx(hover[k], rel=1e-12)
        else:
            on_side = np.sign(coordinate[k]) == side[1]
            assert np.sign(mixer[axis, k]) == (1 if on_side else -1)
            assert (changed[k] > hover[k]) == on_side


def test_tilt_compensation_and_thrust_clamp():
    """Tilted by phi, the thrust is m g / (cos phi cos theta) (zero errors, feed-forward on)."""
    name = "rigid_x"
    pid = CascadedPID(rate=RATE)
    pid.reset(plant_of(name))
    model = build(name)
    x0, u0 = analysis.hover_point(model, params_of(name))
    x = x0.copy()
    x[model.index("phi")] = 0.3
    squares = pid.update(0.0, signals_at(name, x, u0), {"Z": 0.0, "phi": 0.3}) ** 2
    thrust = value(name, "b") * squares.sum()
    assert thrust == pytest.approx(value(name, "m") * value(name, "g") / math.cos(0.3), rel=1e-12)


def test_position_loop_tilts_towards_the_target():
    """A target north (+X) at heading 0 pitches nose down (theta < 0); east (+Y) rolls right (phi > 0)."""
    name = "rigid_x"
    model = build(name)
    x0, u0 = analysis.hover_point(model, params_of(name))
    pid = CascadedPID(rate=RATE)
    pid.reset(plant_of(name))
    signals = signals_at(name, x0, u0)

    declared = loop_layout.controller(model, "pid")  # the declaration the flown module was printed from

    def setpoints(reference):  # the generated controller's intermediates at its first sample
        w = control.controller_inputs(pid.system, signals, reference, pid.k.shape[0])[:, 0]
        values = declared.intermediate_values(pid.z[0], w, pid.k[0], params_of(name))
        return [values["phi_setpoint"]], [values["theta_setpoint"]]

    phi, theta = setpoints({"X": 1.0, "Y": 0.0})
    assert theta[0] < 0 and phi[0] == pytest.approx(0.0, abs=1e-15)
    phi, theta = setpoints({"X": 0.0, "Y": 1.0})
    assert phi[0] > 0 and theta[0] == pytest.approx(0.0, abs=1e-15)
    phi, theta = setpoints({"X": 100.0, "Y": 0.0})  # the acceleration limit binds: theta = -atan(a_max / g)
    a_max, g = gains.DEFAULT_GAINS.position.limit, value(name, "g")
    assert theta[0] == pytest.approx(-min(math.atan(a_max / g), gains.DEFAULT_GAINS.max_tilt), rel=1e-14)


def test_cascaded_pid_is_vectorized_over_vehicles():
    name, n = "rigid_x_real", 3
    model = build(name)
    x0, u0 = analysis.hover_point(model, params_of(name))
    pid = CascadedPID(rate=RATE)
    pid.reset(plant_of(name, n))
    signals = signals_at(name, x0, u0, n)
    signals["Z"] = np.array([0.0, 0.1, -0.1])  # below, at and above the setpoint 0 (NED)
    command = pid.update(0.0, signals, {"Z": 0.0})
    assert command.shape == (n, 4)
    assert command[1, 0] > command[0, 0] > command[2, 0]  # too low climbs: more thrust


# -- the DC motors ---------------------------------------------------------------------------------


def test_cascaded_pid_on_the_dc_model_commands_the_hover_duty():
    name = "quat_x_dc"
    model = build(name)
    x0, u0 = analysis.hover_point(model, params_of(name))
    pid = CascadedPID(rate=RATE)
    pid.reset(plant_of(name))
    command = pid.update(0.0, signals_at(name, x0, u0), {"Z": 0.0})
    assert command == pytest.approx(u0[None, :4], rel=1e-9)


def test_esc_current_limit_bounds_a_stalled_motor():
    """At standstill the motor current is D V / R_m: with the ESC current limit the generated PID's
    duty for a large thrust demand is capped at R_m i_max / V; without it, it is not."""
    name = "quat_x_dc"
    model = build(name)
    x0, u0 = analysis.hover_point(model, params_of(name))
    R_m, limit = value(name, "R_m"), 10.0
    signals = dict(signals_at(name, x0, u0))
    for k in range(1, 5):
        signals[f"Omega{k}_meas"] = np.zeros(1)  # stalled
    voltage = float(signals["V_batt"][0])
    commands = {}
    for current_limit in (None, limit):
        pid = CascadedPID(rate=RATE, current_limit=current_limit)
        pid.reset(plant_of(name))
        commands[current_limit] = pid.update(0.0, signals, {"Z": -5.0})  # climb: the altitude loop asks for thrust
    assert commands[limit] == pytest.approx(np.full((1, 4), R_m * limit / voltage), rel=1e-12)
    assert np.all(commands[None] > commands[limit])


def test_dc_vehicle_takes_off_from_rest_only_with_a_current_limit():
    """Stalled motors at the feed-forward's duty draw ~90 A each and pull V_batt below the cut-off at
    once; with the ESC current limit it stays above, and the vehicle climbs to its setpoint. The
    cut-off here is at the first sample below (t_cutoff 0): the sag lasts only tens of milliseconds,
    which the airframe's 10 s timer would ride out."""
    from derive.sim.engines import simulate

    name = "quat_x_dc"
    model = build(name)
    x0 = np.zeros(model.nx)
    x0[model.index("qw")], x0[model.index("soc")] = 1.0, 1.0
    setpoint = references.Setpoints({"Z": -1.0})
    p = params_of(name).copy()
    p[model.param_names.index("t_cutoff")] = 0.0
    plain = simulate(Plant(model, p, 1e-3), x0, CascadedPID(rate=RATE), 2.0, reference=setpoint)
    assert plain.reason.startswith("battery cut-off")
    limited = simulate(
        Plant(model, p, 1e-3), x0, CascadedPID(rate=RATE, current_limit=10.0), 2.0, reference=setpoint
    )
    assert limited.reason.startswith("end of the flight")
    assert limited.signal("V_batt").min() >= value(name, "V_cutoff")
    assert limited.final("Z")[0] == pytest.approx(-1.0, abs=0.05)


# -- hover points ----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ALL_MODELS)
def test_hover_point_is_steady_at_the_hover_speed(name):
    model = build(name)
    x0, u0 = analysis.hover_point(model, params_of(name))
    xdot = f_of(name, x0, u0)
    steady = [i for i, s in enumerate(model.state_names) if s != "soc"]  # the battery drains at hover
    assert xdot[steady] == pytest.approx(np.zeros(len(steady)), abs=1e-9)
    if "soc" in model.state_names:
        assert xdot[model.index("soc")] < 0
    rotor = np.array([x0[model.index(f"Omega{k}")] if f"Omega{k}" in model.state_names
                      else u0[model.input_index(f"Omega{k}")] for k in range(1, model.nrotors + 1)])  # fmt: skip
    assert rotor == pytest.approx(np.full(model.nrotors, hover_speed(name)), rel=1e-10)
    wind = [model.input_index(w) for w in model.input_names if w.startswith("wind_")]
    assert not np.any(u0[wind])


# -- LQR -----------------------------------------------------------------------------------------


def scaled_controllability_rank(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray
) -> tuple[int, float]:
    """Rank of the controllability matrix in Bryson-scaled units with time scaled so that |eig| <= 1:
    the same rank as ctrb(A, B), without the powers of A's fast motor modes (80 rad/s, 1e4 rad/s^2
    rows of the DC motors) swamping the slow position modes in floating point."""
    sx, su = 1 / np.sqrt(np.diag(Q)), 1 / np.sqrt(np.diag(R))
    As, Bs = A * sx[None, :] / sx[:, None], B * su[None, :] / sx[:, None]
    As = As / max(1.0, np.max(np.abs(np.linalg.eigvals(As))))
    singular = np.linalg.svd(ct.ctrb(As, Bs), compute_uv=False)
    return int(np.linalg.matrix_rank(ct.ctrb(As, Bs))), float(singular[-1] / singular[0])


@pytest.mark.parametrize("name", ALL_MODELS)
def test_lqr_stabilizes_the_reduced_hover_linearization(name):
    model = build(name)
    lqr = design.lqr_design(model, params_of(name), RATE)
    red = lqr.reduced
    es = red.error_state
    nr = len(red.names)
    assert es.T @ es.E == pytest.approx(np.eye(nr), abs=1e-15)
    rank, conditioning = scaled_controllability_rank(red.A, red.B, lqr.Q, lqr.R)
    print(f"{name}: {nr} reduced states, controllability rank {rank} (smallest/largest singular value "
          f"{conditioning:.1e}), closed-loop spectral radius {lqr.spectral_radius:.6f}")  # fmt: skip
    assert rank == nr
    assert lqr.spectral_radius < 1
    assert np.max(np.abs(np.linalg.eigvals(red.Ad - red.Bd @ lqr.K))) == pytest.approx(
        lqr.spectral_radius
    )
    expected = 12 + sum(s.startswith("Omega") for s in model.state_names)
    assert nr == expected and "soc" not in red.names


@pytest.mark.parametrize("name", ["quat_x", "quat_plus"])
def test_full_quaternion_linearization_is_uncontrollable(name):
    """The 13-state linearization has rank 12 (the quaternion's norm cannot be steered): dlqr fails."""
    model = build(name)
    p = params_of(name)
    x0, u0 = analysis.hover_point(model, p)

    lin = analysis.linearize(model, x0, u0, p, 1 / RATE)
    assert lin.A.shape == (13, 13)
    assert np.linalg.matrix_rank(ct.ctrb(lin.A, lin.B)) == 12
    with pytest.raises(np.linalg.LinAlgError):
        ct.dlqr(lin.Ad, lin.Bd, np.eye(13), np.eye(4))


def generated_error(model, x: np.ndarray, ref: np.ndarray, psi: float | None = None) -> np.ndarray:
    """The reduced error the generated LQR (derive.controllers.lqr) computes for state x against the
    hover state ref (and a reference heading psi, if given), in the design's coordinate order."""
    system = loop_layout.controller(model, "lqr")
    k = dict(zip(system.names("k"), system.defaults)) | {f"ref_{n}": v for n, v in zip(model.state_names, ref)}
    w = dict(zip(model.state_names, x)) | ({"psi_ref": psi, "has_psi": 1.0} if psi is not None else {})
    values = system.intermediate_values(
        [], [w.get(n, 0.0) for n in system.names("w")], [k[n] for n in system.names("k")], list(params_of(model.name))
    )
    names = analysis.error_state(model, ref).names
    return np.array([values.get(f"error_{n}", values.get(f"diff_{n}")) for n in names])


@pytest.mark.parametrize("name", ["quat_x_real", "rigid_x_real"])
def test_error_state_is_the_first_order_reduced_coordinate(name):
    """The generated LQR's error of x0 + E dz is dz to first order (E the design's map from the reduced
    coordinates to the state); a roll by a is the rotation vector (2 sin(a/2), 0, 0)."""
    model = build(name)
    x0, _ = analysis.hover_point(model, params_of(name))
    es = analysis.error_state(model, x0)
    dz = np.random.default_rng(0).normal(size=len(es.names)) * 1e-6
    assert generated_error(model, x0 + es.E @ dz, x0) == pytest.approx(dz, abs=1e-11)
    if "qw" in model.state_names:
        x = x0.copy()
        x[model.indices("qw", "qx")] = math.cos(0.4 / 2), math.sin(0.4 / 2)
        rot = generated_error(model, x, x0)[[es.names.index(n) for n in ("rot_x", "rot_y", "rot_z")]]
        assert rot == pytest.approx([2 * math.sin(0.2), 0.0, 0.0], abs=1e-15)


def test_error_state_is_yaw_invariant():
    """The same offset seen from a yawed reference gives the same error as from heading 0: the state
    turned by the yaw (position and velocity rotated, the quaternion premultiplied by the yaw's,
    written out here) against the reference heading."""
    name = "quat_x_real"
    model = build(name)
    x0, _ = analysis.hover_point(model, params_of(name))
    x = x0.copy()
    x[model.indices("X", "Y", "X_dot")] = 0.3, -0.2, 0.5
    x[model.indices("qw", "qy")] = math.cos(0.05), math.sin(0.05)  # pitched by 0.1 rad
    at_zero = generated_error(model, x, x0)
    yaw = 1.2
    turn = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    xr = x.copy()
    for pair in (("X", "Y"), ("X_dot", "Y_dot")):
        xr[model.indices(*pair)] = turn @ x[model.indices(*pair)]
    c, s_ = math.cos(yaw / 2), math.sin(yaw / 2)
    qw, qx, qy, qz = x[model.indices("qw", "qx", "qy", "qz")]
    xr[model.indices("qw", "qx", "qy", "qz")] = c * qw - s_ * qz, c * qx - s_ * qy, c * qy + s_ * qx, c * qz + s_ * qw
    assert generated_error(model, xr, x0, psi=yaw) == pytest.approx(at_zero, abs=1e-12)


@pytest.mark.parametrize("name", ["rigid_x_real", "quat_x_real", "quat_x_dc"])
def test_lqr_controller_holds_hover_and_climbs_towards_a_target_above(name):
    model = build(name)
    x0, u0 = analysis.hover_point(model, params_of(name))
    lqr = sim_lqr.LQR(RATE)
    lqr.reset(plant_of(name))
    signals = signals_at(name, x0, u0)
    assert lqr.update(0.0, signals, {}) == pytest.approx(u0[None, :4], rel=1e-9)
    climb = lqr.update(0.0, signals, {"Z": -0.5})  # 0.5 m above (NED)
    assert np.all(climb > u0[:4])
    far = lqr.update(0.0, signals, {"Z": -1e3})
    assert np.all(far <= plant_of(name).command_high)


# -- configuration and the open loop ---------------------------------------------------------------


def test_controllers_from_toml_tables():
    pid = controller_config.from_config({"type": "pid", "rate": 250, "preset": "tutorial",
                               "gains": {"altitude": {"kp": 7.0}, "attitude_mode": "cascade"}})  # fmt: skip
    assert isinstance(pid, CascadedPID) and pid.rate == 250
    assert pid.gains.altitude == Loop(kp=7.0, ki=0.5, kd=2.0)  # the preset's loop, kp overridden
    assert pid.gains.attitude_mode == "cascade" and not pid.gains.feed_forward
    assert controller_config.from_config({"type": "pid"}).gains == gains.DEFAULT_GAINS
    assert controller_config.from_config({"type": "pid", "current_limit": 12}).current_limit == 12.0
    lqr = controller_config.from_config({"type": "lqr", "rate": 500, "scales": {"position": 0.2}})
    assert isinstance(lqr, sim_lqr.LQR) and lqr.scales == {"position": 0.2}
    loop = controller_config.from_config({"type": "open_loop", "rate": 100, "commands": [1, 2, 3, 4]})
    loop.reset(plant_of("rigid_x", 2))
    assert loop.update(0.0, {}, {}) == pytest.approx(np.tile([1, 2, 3, 4], (2, 1)))
    assert isinstance(pid, control.Controller) and isinstance(loop, control.Controller)


@pytest.mark.parametrize(
    "cfg, message",
    [
        ({"rate": 500}, r"controller: missing key 'type'; choose one of pid, lqr, open_loop"),
        ({"type": "mpc"}, r'controller\.type: unknown controller "mpc"'),
        ({"type": "pid", "gain": {}}, r'controller: unknown key\(s\) "gain" \(did you mean "gains"\?\) for type "pid"'),
        ({"type": "pid", "rate": 0}, r"controller\.rate must be a positive number, got 0"),
        (
            {"type": "pid", "current_limit": -5},
            r"controller\.current_limit must be a positive number, got -5",
        ),
        (
            {"type": "pid", "preset": "px4"},
            r'controller\.preset: unknown preset "px4"; choose one of default, tutorial',
        ),
        (
            {"type": "pid", "gains": {"heave": {}}},
            r"controller\.gains\.heave: unknown key; the loops are altitude",
        ),
        (
            {"type": "pid", "gains": {"roll": {"kq": 1}}},
            r'controller\.gains\.roll: unknown key\(s\) "kq"; a loop has kp',
        ),
        (
            {"type": "pid", "gains": {"roll": {"kp": -1}}},
            r"controller\.gains\.roll: Loop: kp must not be negative",
        ),
        (
            {"type": "pid", "gains": {"yaw_mode": "heading"}},
            r"controller\.gains: PIDGains: yaw_mode must be one of",
        ),
        (
            {"type": "lqr", "scales": {"angle": 0.1}},
            r'controller\.scales: unknown scale "angle"; the scales are position',
        ),
        ({"type": "lqr", "Q": "eye"}, r"controller\.Q: expected the diagonal as a list of numbers"),
        ({"type": "open_loop"}, r"controller: an open_loop controller needs the key 'commands'"),
        ({"type": "open_loop", "commands": [1, "x"]}, r"controller\.commands\[1\]: expected a finite number"),
    ],
)
def test_bad_controller_tables_are_rejected_naming_key_and_problem(cfg, message):
    with pytest.raises(ValueError, match=message):
        controller_config.from_config(cfg)


def test_open_loop_schedule_and_shape_check():
    loop = control.OpenLoop(lambda t: [t, 2 * t, 3 * t, 4 * t], rate=50)
    loop.reset(plant_of("rigid_x"))
    assert loop.update(0.5, {}, {}) == pytest.approx(np.array([[0.5, 1.0, 1.5, 2.0]]))
    with pytest.raises(ValueError, match=r"OpenLoop: commands of shape \(3,\) do not fit \(1, 4\)"):
        control.OpenLoop([1, 2, 3]).reset(plant_of("rigid_x"))


# -- one short closed loop -------------------------------------------------------------------------


def test_cascaded_pid_flies_a_short_climb_and_turn():
    """A smoke test of the interface in the engine (the step-response tests are test_sim_engine's)."""
    from derive.sim.engines import simulate

    name = "quat_x_real"
    model = build(name)
    x0, _ = analysis.hover_point(model, params_of(name))
    x0[model.index("Z")] = -1.0
    result = simulate(plant_of(name), x0, CascadedPID(rate=RATE), 3.0,
                      reference=references.Setpoints({"Z": -1.5, "psi": 0.3}))  # fmt: skip
    assert result.final("Z")[0] == pytest.approx(-1.5, abs=0.02)
    assert euler_from_quaternion(result.x[-1, 0, model.indices("qw", "qx", "qy", "qz")])[2] == pytest.approx(
        0.3, abs=0.01
    )
