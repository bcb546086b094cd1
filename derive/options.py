"""The real-world plant: model options on any variant, one function per assumption.

The seed paper's ideal plant has instant thrust, no disturbances and unlimited states; its section 1.1
names what a real-world model adds (motor dynamics, state limits), section 1.2 and its conclusion air
resistance and wind, and Table 1 how each state is observed. Each option below takes a ``Model`` and
returns ``model.extend(...)``: new states, inputs, parameters and outputs, and the forces or torques it
adds to the existing rows (superposed on the ones already there). The base derivation is untouched.

* :func:`motor_lag` -- rotor speeds become states following their commands with a first-order lag
  (RotorPy's and PX4's simulators), commands clipped to [Omega_min, Omega_max];
  :func:`rotor_acceleration_torque` puts the rotors' changing angular momentum on the frame.
* :func:`wind` -- a world-frame wind; the air resistance acts on the airspeed.
* :func:`imu` -- gyroscope (body rates) and accelerometer (specific force) outputs with constant biases.
* :func:`motion_capture` -- position and attitude outputs (the paper's "stereo vision").
* :func:`rotor_speed_sensors` -- the rotor speeds as outputs (the paper's voltage, current or optical
  sensing of the motors).

:func:`real_world` composes them in that order. The inertias Ixx, Iyy, Izz are the whole vehicle's,
rotors included; Jr is one rotor's inertia about its spin axis (a derivation with separate rotor
bodies agrees with these equations only then).
"""

from __future__ import annotations

import itertools

import sympy as sp

from derive import frames, physics
from derive.aero import ground_effect, quadratic_drag, rotor_drag
from derive.model import Model, Quantity, symbol
from derive.params import option_parameters

__all__ = [
    "OPTIONS",
    "clip",
    "imu",
    "motion_capture",
    "motor_lag",
    "real_world",
    "rotor_acceleration_torque",
    "rotor_speed_sensors",
    "wind",
]


_VELOCITY = ("X_dot", "Y_dot", "Z_dot")


def clip(value: sp.Expr, low: sp.Expr, high: sp.Expr) -> sp.Expr:
    """``value`` limited to [low, high]. Its derivative is 0 beyond a limit and 1 between them and at
    the limits themselves (the interior, one-sided derivative: a command exactly at a limit still moves
    the rotor, so linearizations there see the input)."""
    return sp.Piecewise((low, value < low), (high, value > high), (value, True))


def rotor_acceleration_torque(model: Model, speed_rates: list[sp.Expr]) -> dict[str, sp.Expr]:
    """Angular-acceleration terms from the rotors' changing angular momentum.

    Euler's equation for frame plus rotors, ``d/dt (I w + h) + w x (I w + h) = tau``, has the term
    ``dh/dt`` once the rotor speeds are states: ``h`` (:attr:`derive.model.Model.rotor_momentum`) is
    differentiated with respect to each rotor speed and multiplied by that speed's rate, and
    ``I w' = ... - dh/dt`` gives the reaction on the frame. Returned as additions to the rate rows.
    """
    h = model.rotor_momentum
    speeds = list(model.rotor_speeds)
    h_dot = sp.zeros(3, 1)
    for speed, rate in zip(speeds, speed_rates, strict=True):
        h_dot += h.diff(speed) * rate
    reaction = physics.angular_acceleration(model.inertia, -h_dot)
    return {name: sp.expand(reaction[i]) for i, name in enumerate(model.rate_names) if reaction[i] != 0}


def motor_lag(model: Model) -> Model:
    """First-order motors: ``Omega_i' = (clip(Omega_i_cmd) - Omega_i) / tau_m``.

    The rotor speeds (the base model's inputs ``Omega1..N``) become states of the same names; the
    inputs become the commands ``Omega1_cmd..``, each clipped to [Omega_min, Omega_max].
    """
    tau, low, high = (symbol(n) for n in ("tau_m", "Omega_min", "Omega_max"))
    speeds = tuple(model.inputs)
    states = tuple(Quantity(q.name, "rad/s", f"rotor {i} speed", q.latex) for i, q in enumerate(speeds, 1))
    commands = tuple(
        Quantity(f"{q.name}_cmd", "rad/s", f"rotor {i} speed command", rf"{q.tex}^{{cmd}}")
        for i, q in enumerate(speeds, 1)
    )
    rates = [(clip(c.symbol, low, high) - s.symbol) / tau for c, s in zip(commands, states)]
    extended = model.extend(
        f"{model.name}_lag",
        states=states,
        rhs=tuple(rates),
        inputs=commands,
        params=option_parameters("tau_m", "Omega_min", "Omega_max"),
        replaces=(physics.INSTANT_ROTORS,),
        assumptions=(
            (
                "first-order motors: Omega_i' = (Omega_i_cmd - Omega_i) / tau_m, commands clipped to "
                "[Omega_min, Omega_max]; gyroscopic torque -w x h_rotors"
            ),
            "Ixx, Iyy, Izz are the whole vehicle's inertia (rotors included), Jr one rotor's spin inertia",
            "the rotors' angular acceleration reacts on the frame: I w' gains -dh/dt",
        ),
        rotor_commands=sp.Matrix([c.symbol for c in commands]),
    )
    return extended.extend(extended.name, add_rhs=rotor_acceleration_torque(extended, rates))


def wind(model: Model) -> Model:
    """A world-frame (NED) wind as disturbance inputs; the air resistance acts on the airspeed.

    The force the base model applies to the ground velocity, ``air(v)`` (:func:`derive.physics.air_resistance`),
    becomes ``air(v - v_wind)``; the rows gain the difference, ``(air(v - v_wind) - air(v)) / m``.
    """
    gusts = tuple(
        Quantity(f"wind_{axis}", "m/s", f"wind velocity along world {axis} ({where})", rf"w_{{{axis}}}")
        for axis, where in (("X", "north"), ("Y", "east"), ("Z", "down"))
    )
    v = model.state_column(*_VELOCITY)
    w = sp.Matrix([q.symbol for q in gusts])
    extra = (physics.air_resistance(v - w) - physics.air_resistance(v)) / symbol("m")
    return model.extend(
        f"{model.name}_wind",
        inputs=model.inputs + gusts,
        add_rhs={name: sp.expand(extra[i]) for i, name in enumerate(_VELOCITY)},
        replaces=(physics.NO_WIND,),
        assumptions=("world-frame wind as inputs; linear air resistance on the airspeed -A (v - v_wind) per world axis",),
    )


def _specific_force(model: Model) -> sp.Matrix:
    """What an accelerometer measures, in the body frame: ``R^T (v' - g e3)``.

    The non-gravitational force over the mass: the thrust ``-U1 e3`` in the body frame plus the world
    forces besides weight and that thrust (air resistance, wind, rotor drag, the ground effect's extra
    thrust) turned into the body with ``R^T``. Written so (``R^T R = I`` used exactly for the plain
    thrust) the expression needs no trigonometric simplification.
    """
    m, g = symbol("m"), symbol("g")
    thrust = model.generalized[0].symbol
    rotation = model.rotation
    accel = sp.Matrix([model.rhs_compact[model.index(n)] for n in _VELOCITY])
    other = (m * (accel - sp.Matrix([0, 0, g])) - rotation * sp.Matrix([0, 0, -thrust])).applyfunc(sp.expand)
    body = sp.Matrix([0, 0, -thrust]) / m + rotation.T * other / m
    subs = {q.symbol: e for q, e in model.intermediates}
    return body.xreplace(subs)


def imu(model: Model) -> Model:
    """Gyroscope and accelerometer outputs, each with a constant bias (a parameter).

    The gyroscope measures the body rates. Models whose states are Euler-angle rates (``table6``,
    ``nearhover``) report the body rates those rates give through the exact ZYX map, which is what a
    gyroscope on that vehicle would read. The accelerometer measures the specific force
    (:func:`_specific_force`): (0, 0, -g) at hover in FRD, zero in free fall.
    """
    if model.has_states("p", "q", "r"):
        rates = model.state_column("p", "q", "r")
    else:
        phi, theta = (model.x[model.index(n)] for n in ("phi", "theta"))
        rates = frames.body_rates_from_euler_rates(phi, theta, model.state_column("phi_dot", "theta_dot", "psi_dot"))
    force = _specific_force(model)
    gyro = tuple(Quantity(f"gyro_{a}", "rad/s", f"gyroscope, body {a}", rf"\omega_{{{a}}}^{{gyro}}") for a in "xyz")
    accel = tuple(Quantity(f"accel_{a}", "m/s^2", f"accelerometer, body {a}", rf"f_{{{a}}}^{{acc}}") for a in "xyz")
    gyro_bias = option_parameters("gyro_bias_x", "gyro_bias_y", "gyro_bias_z")
    accel_bias = option_parameters("accel_bias_x", "accel_bias_y", "accel_bias_z")
    return model.extend(
        f"{model.name}_imu",
        params=gyro_bias + accel_bias,
        outputs=gyro + accel,
        outputs_eq=tuple(rates[i] + gyro_bias[i].symbol for i in range(3))
        + tuple(force[i] + accel_bias[i].symbol for i in range(3)),
        assumptions=(
            (
                "gyroscope: body rates plus a constant bias; accelerometer: specific force R^T (v' - g e3) "
                "in the body frame plus a constant bias (noise belongs to the simulation)"
            ),
        ),
    )


def motion_capture(model: Model) -> Model:
    """Position and attitude outputs (the paper's stereo vision; motion capture in a lab)."""
    names = ("X", "Y", "Z") + (("qw", "qx", "qy", "qz") if model.unit_quaternion else ("phi", "theta", "psi"))
    outputs = tuple(
        Quantity(f"mocap_{n}", model.states[model.index(n)].unit, f"motion capture, {model.states[model.index(n)].description}")
        for n in names
    )
    return model.extend(
        f"{model.name}_mocap",
        outputs=outputs,
        outputs_eq=tuple(model.x[model.index(n)] for n in names),
        assumptions=("motion capture (vision) measures position and attitude exactly; noise belongs to the simulation",),
    )


def rotor_speed_sensors(model: Model) -> Model:
    """The rotor speeds as outputs (optical or back-EMF sensing of the motors)."""
    outputs = tuple(
        Quantity(f"Omega{i}_meas", "rad/s", f"measured rotor {i} speed") for i in range(1, model.nrotors + 1)
    )
    return model.extend(
        f"{model.name}_rpm",
        outputs=outputs,
        outputs_eq=tuple(model.rotor_speeds),
        assumptions=("the rotor speeds are measured (optical or back-EMF sensing)",),
    )


#: Resting open-circuit voltage (V) of one lithium-polymer cell against its state of charge (0..1):
#: the table of ArduPilot's simulated battery (ArduPilot, libraries/SITL/SIM_Battery.cpp, ``soc_table``,
#: its percentages as fractions), from full to empty.
LIPO_OCV = (
    (1.0, 4.173), (0.9615, 4.112), (0.9231, 4.085), (0.8846, 4.071), (0.8462, 4.039), (0.8077, 3.987),
    (0.7692, 3.943), (0.7308, 3.908), (0.6923, 3.887), (0.6538, 3.854), (0.6154, 3.833), (0.5769, 3.801),
    (0.5385, 3.783), (0.5, 3.742), (0.4615, 3.715), (0.4231, 3.679), (0.3846, 3.636), (0.3462, 3.588),
    (0.3077, 3.543), (0.2692, 3.503), (0.2308, 3.462), (0.1923, 3.379), (0.1538, 3.296), (0.1154, 3.218),
    (0.0769, 3.165), (0.0385, 3.091), (0.02, 2.977), (0.015, 2.8), (0.013, 2.7), (0.012, 2.5),
    (0.011, 2.3), (0.01, 2.1), (0.009, 1.9), (0.008, 1.6), (0.007, 1.3), (0.006, 1.0), (0.004, 0.6),
    (0.002, 0.3), (0.0001, 0.01), (0.00001, 0.001),
)  # fmt: skip


def open_circuit_voltage(soc: sp.Expr) -> sp.Expr:
    """One cell's open-circuit voltage: :data:`LIPO_OCV` interpolated linearly, as ArduPilot does;
    above full the top segment continues, below the table's last point the voltage stays at its
    last value (a flight ends at the cut-off voltage long before)."""
    points = [(sp.Float(a), sp.Float(b)) for a, b in LIPO_OCV]
    pieces = []
    for (s_hi, v_hi), (s_lo, v_lo) in itertools.pairwise(points):
        line = v_lo + (v_hi - v_lo) / (s_hi - s_lo) * (soc - s_lo)
        pieces.append((line, soc >= s_lo))
    pieces.append((points[-1][1], True))
    return sp.Piecewise(*pieces)


def battery_terminal_voltage(soc: sp.Expr, current: sp.Expr) -> sp.Expr:
    """The pack's terminal voltage: ``n_cells OCV(soc) - R_int I`` (a resistive cell model)."""
    return symbol("n_cells") * open_circuit_voltage(soc) - symbol("R_int") * current


def esc_battery_current(duties: list[sp.Expr], currents: list[sp.Expr]) -> sp.Expr:
    """Lossless ESCs: the battery delivers ``sum D_i i_i`` (power in = power out, ``V D i = (D V) i``)."""
    return sp.Add(*[d * i for d, i in zip(duties, currents)])


def dc_motor_voltage_balance(duty: sp.Expr, supply: sp.Expr, current: sp.Expr, speed: sp.Expr) -> sp.Expr:
    """``L di/dt = D V - R i - Ke Omega``: the right-hand side (the ESC applies D V)."""
    return duty * supply - symbol("R_m") * current - symbol("Ke") * speed


def dc_motor_torque_balance(current: sp.Expr, speed: sp.Expr) -> sp.Expr:
    """``J Omega' = Kt i - d Omega^2 - b_m Omega``, over J = Jr: the propeller's drag torque
    ``d Omega^2`` included (the seed's companion tutorial leaves it out)."""
    return (symbol("Kt") * current - symbol("d") * speed**2 - symbol("b_m") * speed) / symbol("Jr")


def _quasi_static_supply(
    duties: list[sp.Expr], open_circuit: sp.Expr, omega: list[sp.Expr], voltage: sp.Symbol
) -> tuple[sp.Expr, sp.Expr, list[sp.Expr]]:
    """Terminal voltage, battery current and motor currents with L -> 0: ``i_i = (D_i V - Ke Omega_i) / R``.

    The battery current I(V) = a V - c is linear in the terminal voltage ``voltage``, so
    V = E - R_int I(V) gives V directly (solved by hand rather than with sympy.solve, whose output
    form is not stable across runs)."""
    quasi_static = [dc_motor_voltage_balance(d, voltage, 0, w) / symbol("R_m") for d, w in zip(duties, omega)]
    drawn = esc_battery_current(duties, quasi_static)
    a, c = sp.diff(drawn, voltage), -drawn.xreplace({voltage: 0})
    supply = (open_circuit + symbol("R_int") * c) / (1 + symbol("R_int") * a)
    return supply, drawn.xreplace({voltage: supply}), [q.xreplace({voltage: supply}) for q in quasi_static]


def dc_motors_on_battery(model: Model, electrical_lag: bool = False) -> Model:
    """DC motors driven by ESC duty cycles ``throttle1..`` (clipped to [0, 1]) from a battery.

    States: the rotor speeds ``Omega1..``, the state of charge ``soc`` (``soc' = -I / Q``) and, with
    ``electrical_lag``, the motor currents ``i1..``. Without it (L -> 0, valid where the electrical
    time constant L / R is far below the mechanical one J R / (Kt Ke), milliseconds against tens of
    milliseconds for small motors) the currents follow the voltage balance at once, and the terminal
    voltage, which depends on the current it supplies, is solved from the linear equations
    ``V = n OCV - R_int sum D_i i_i``, ``i_i = (D_i V - Ke Omega_i) / R``. The maximum rotor speed
    follows from the battery voltage at duty 1. Outputs: ``V_batt``, ``I_batt``.

    The ESCs are regenerative (complementary PWM, as most brushless ESCs with active braking): where
    ``Ke Omega > D V`` the current is negative, brakes the rotor and charges the battery (``soc`` may
    then rise; a simulation clamps it at 1). An ESC without braking would let the rotor coast.
    """
    speeds = tuple(model.inputs)
    n = len(speeds)
    states = tuple(Quantity(q.name, "rad/s", f"rotor {i} speed", q.latex) for i, q in enumerate(speeds, 1))
    throttles = tuple(
        Quantity(f"throttle{i}", "1", f"ESC {i} duty cycle (0..1)", rf"D_{{{i}}}") for i in range(1, n + 1)
    )
    soc = Quantity("soc", "1", "battery state of charge (0..1)", r"\mathrm{soc}")
    duties = [clip(t.symbol, sp.Integer(0), sp.Integer(1)) for t in throttles]
    omega = [s.symbol for s in states]
    voltage = sp.Symbol("V_terminal")
    if electrical_lag:
        coils = tuple(Quantity(f"i{k}", "A", f"motor {k} current", rf"i_{{{k}}}") for k in range(1, n + 1))
        currents = [c.symbol for c in coils]
        battery_current = esc_battery_current(duties, currents)
        supply = battery_terminal_voltage(soc.symbol, battery_current)
        current_rates = [dc_motor_voltage_balance(d, supply, i, w) / symbol("L_m") for d, i, w in zip(duties, currents, omega)]
    else:
        coils, current_rates = (), []
        # The solution checked as rational algebra, on plain symbols for the duties and the
        # open-circuit voltage (sympy.simplify of the Piecewise form took 11 s of a 12 s build).
        plain = [sp.Dummy(f"D{k}") for k in range(n)], sp.Dummy("E")
        supply, battery_current, _ = _quasi_static_supply(*plain, omega, voltage)
        # V = E - R_int I through the cell model itself (its open-circuit terms cancel as they are built)
        open_circuit = battery_terminal_voltage(soc.symbol, 0)
        drop = battery_terminal_voltage(soc.symbol, battery_current) - open_circuit
        if sp.cancel(supply - (plain[1] + drop)) != 0:
            raise ArithmeticError("the terminal voltage does not satisfy V = E - R_int I")
        supply, battery_current, currents = _quasi_static_supply(duties, open_circuit, omega, voltage)
    speed_rates = [dc_motor_torque_balance(i, w) for i, w in zip(currents, omega)]
    charge_rate = -battery_current / symbol("Q_batt")
    sections = ("R_m", "L_m", "Ke", "Kt", "b_m") if electrical_lag else ("R_m", "Ke", "Kt", "b_m")
    extended = model.extend(
        f"{model.name}_dc",
        states=states + coils + (soc,),
        rhs=(*speed_rates, *current_rates, charge_rate),
        inputs=throttles,
        params=option_parameters(*sections)
        + option_parameters("n_cells", "Q_batt", "R_int", "V_cutoff", "t_cutoff"),
        outputs=(
            Quantity("V_batt", "V", "battery terminal voltage", "V_{batt}"),
            Quantity("I_batt", "A", "battery current", "I_{batt}"),
        ),
        outputs_eq=(supply, battery_current),
        replaces=(physics.INSTANT_ROTORS,),
        assumptions=(
            "DC motors on regenerative (complementary-PWM) ESCs: L i' = D V_batt - R i - Ke Omega, "
            "Jr Omega' = Kt i - d Omega^2 - b_m Omega, duty D clipped to [0, 1]; a negative current brakes "
            "the rotor and charges the battery; gyroscopic torque -w x h_rotors"
            + ("" if electrical_lag else "; L -> 0 (the electrical time constant far below the mechanical one)"),
            (
                "battery: V_batt = n_cells OCV(soc) - R_int I (ArduPilot SITL LiPo OCV table), soc' = -I / Q, "
                "I = sum D_i i_i (lossless ESCs); the motors stop once V_batt has stayed below V_cutoff for "
                "t_cutoff, or at soc 0 (enforced by the simulation)"
            ),
            "Ixx, Iyy, Izz are the whole vehicle's inertia (rotors included), Jr one rotor's spin inertia",
            "the rotors' angular acceleration reacts on the frame: I w' gains -dh/dt",
        ),
        rotor_commands=None,
    )
    return extended.extend(extended.name, add_rhs=rotor_acceleration_torque(extended, speed_rates))


def dc_motors_with_inductance(model: Model) -> Model:
    """:func:`dc_motors_on_battery` with the motor currents as states (the electrical lag kept)."""
    return dc_motors_on_battery(model, electrical_lag=True)


#: The options in the order :func:`real_world` applies them, by name.
OPTIONS = {
    "lag": motor_lag,
    "dc": dc_motors_on_battery,
    "dc_inductance": dc_motors_with_inductance,
    "wind": wind,
    "rotor_drag": rotor_drag,
    "quadratic_drag": quadratic_drag,
    "ground_effect": ground_effect,
    "imu": imu,
    "mocap": motion_capture,
    "rpm": rotor_speed_sensors,
}


_MOTORS = ("lag", "dc", "dc_inductance")


def real_world(model: Model, options: tuple[str, ...], name: str) -> Model:
    """``model`` with the named options applied in the order of :data:`OPTIONS`, renamed ``name``."""
    unknown = [o for o in options if o not in OPTIONS]
    if unknown:
        raise ValueError(f"unknown model option(s) {unknown}; choose from {list(OPTIONS)}")
    motors = [o for o in options if o in _MOTORS]
    if len(motors) > 1:
        raise ValueError(f"choose one motor model, not {motors}")
    base = model
    for option, apply in OPTIONS.items():
        if option in options:
            model = apply(model)
    chosen = [o for o in OPTIONS if o in options]
    return model.extend(name, summary=f"{base.summary}; real-world options: {', '.join(chosen)}")
