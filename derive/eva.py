"""The operating envelope of the generated C, and Frama-C EVA's proof of no run-time error over it.

:data:`QUANTITIES` bounds every state and input a model may have, :data:`STEP` the RK4 step length
and :data:`GENERALIZED` the allocator's inputs; parameters range over what the airframe loader
accepts (:mod:`derive.params`, narrowed as :data:`derive.params.NARROWED_BY_SECTION` says). From them
:func:`driver` writes a C entry point that gives every input its whole interval
(``Frama_C_double_interval``) and calls every generated function of one model in one precision, and
:func:`analyse` runs Frama-C's EVA plug-in (abstract interpretation, sound for these programs) over
driver and generated file. EVA reports an alarm wherever it cannot prove that no operation yields
a non-finite value (``-warn-special-float non-finite``, its default), that every array access is
in bounds and every value read initialized; no alarm means none of these can happen for any input
in the envelope.

The generated controllers (:mod:`derive.controllers`: ``<model>_pid``, ``<model>_lqr``) meet the
same bar: :func:`controller_envelope` bounds their memory z, inputs w, parameters k (what a user may
tune: :data:`LOOP_PARAMETERS`, :data:`PID_SETTINGS`, :data:`LQR_GAIN`, ...) and the plant's
parameters p; :func:`controller_driver` calls ``step`` once per case of :func:`controller_cases`
(boxes that cover the envelope where a divisor depends on several inputs at once), and
:func:`analyse_controller` runs EVA over it. A second driver per controller takes k exactly as its
``_defaults`` writes it, infinite limits included, and proves no NaN and finite results.

``python -m derive.eva [MODEL ...]`` (``make eva``) analyses every model and its controllers, or the
ones named, in double and float and prints each run's alarms; it exits with 1 if any has one. It
reads the C from ``--generated DIR``, by default the checkout's committed ``generated/c``; an
installed package has none, so there each model's C is rendered first, byte for byte what ``make
derive`` writes for it (:func:`derive.codegen.c_outputs` with the model's default airframe, and its
controllers'), into the work folder.
"""

from __future__ import annotations

import argparse
import itertools
import math
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from derive import codegen, functions, printing, render
from derive.airframes import Airframe
from derive.controllers.system import DiscreteSystem, input_source
from derive.model import Model, Quantity
from derive.params import (
    INERTIA_PRODUCTS,
    NARROWED_BY_SECTION,
    OPTION_SECTIONS,
    PARAMS,
    option_parameters,
    parameter,
    thrust_scales,
)

__all__ = [
    "CONTROLLER_OPTIONS",
    "FLAG",
    "GENERALIZED",
    "LOOP_PARAMETERS",
    "LQR_GAIN",
    "LQR_QUATERNION_HEADING",
    "LQR_VOLTAGE",
    "MEASUREMENTS",
    "MEMORY",
    "PID_SETTINGS",
    "PRECISIONS",
    "QUANTITIES",
    "REFERENCE_QUANTITY",
    "ROTOR_IDLE_RATIO",
    "SAMPLE_TIME",
    "STEP",
    "STEP_PARAMETER_FACTOR",
    "STEP_ROTOR_HOVER_MULTIPLE",
    "Alarm",
    "Analysis",
    "Case",
    "Range",
    "analyse",
    "analyse_controller",
    "analysed_functions",
    "analyses",
    "command",
    "controller_analyses",
    "controller_cases",
    "controller_driver",
    "controller_envelope",
    "driver",
    "envelope",
    "main",
    "parse",
    "report",
    "step_envelope",
]


#: The two C precisions, as :data:`derive.codegen.C_TARGETS` names them.
PRECISIONS = ("double", "float")


@dataclass(frozen=True)
class Range:
    """A closed interval of one input, with the reason for its ends."""

    low: float
    high: float
    reason: str


_ANGLE = Range(-2 * math.pi, 2 * math.pi, "any attitude, and an angle that has wrapped once")
_RATE = Range(-50.0, 50.0, "body or Euler-angle rates up to 50 rad/s (2900 deg/s, past racing-drone flips)")
_SPEED = Range(-100.0, 100.0, "velocities up to 100 m/s along each world axis")
_OMEGA_MAX = option_parameters("Omega_max")[0].high
#: The rotor speeds of every model: up to the octocopters' eight.
_ROTOR_NAMES = tuple(f"Omega{i}" for i in range(1, 9))
_ROTOR = Range(0.0, _OMEGA_MAX, f"from rest to {_OMEGA_MAX:g} rad/s, the largest Omega_max the loader accepts")

#: The envelope of the states and inputs, by quantity name. A model with a quantity not named here
#: cannot be analysed (:func:`envelope` says which), so a new option must declare its bounds.
QUANTITIES: dict[str, Range] = {
    **dict.fromkeys(("X", "Y", "Z"), Range(-1e4, 1e4, "within 10 km of the origin along each axis")),
    **dict.fromkeys(("phi", "theta", "psi"), _ANGLE),
    **dict.fromkeys(("qw", "qx", "qy", "qz"), Range(-1.0, 1.0, "any attitude: each component of a unit quaternion")),
    **dict.fromkeys(("X_dot", "Y_dot", "Z_dot"), _SPEED),
    **dict.fromkeys(("p", "q", "r", "phi_dot", "theta_dot", "psi_dot"), _RATE),
    **dict.fromkeys(_ROTOR_NAMES, _ROTOR),
    **dict.fromkeys(
        tuple(f"{n}_cmd" for n in _ROTOR_NAMES),
        Range(-10 * _OMEGA_MAX, 10 * _OMEGA_MAX, "any command up to ten times the largest Omega_max: the model clips it"),
    ),
    **dict.fromkeys(
        ("throttle1", "throttle2", "throttle3", "throttle4"),
        Range(-1.0, 2.0, "any duty command, below 0 and above 1 too: the model clips it to [0, 1]"),
    ),
    **dict.fromkeys(("wind_X", "wind_Y", "wind_Z"), Range(-50.0, 50.0, "wind up to 50 m/s along each axis")),
    "soc": Range(0.0, 1.0, "from an empty to a full battery"),
}

#: The step length of ``rk4``.
STEP = Range(0.0, 1e-2, "up to 10 ms, the longest step the simulation uses at 100 Hz")

#: The allocator's inputs U = [U1, U2, U3, U4]: beyond the thrust of four rotors at the largest b and
#: Omega_max the loader accepts (4e11 N), rounded up to a power of ten.
_LARGEST_THRUST = 4 * parameter("b").high * _OMEGA_MAX**2
_U_BOUND = 10.0 ** math.ceil(math.log10(_LARGEST_THRUST))
GENERALIZED = Range(-_U_BOUND, _U_BOUND, f"beyond the {_LARGEST_THRUST:g} N the largest b and Omega_max produce")

#: How far ``rk4``'s envelope lets each positive parameter of the airframe move: from 1/2 to 2 times
#: its value (a payload, a battery, a propeller change, an estimate off by a factor of two).
STEP_PARAMETER_FACTOR = 2.0

#: Rotor speeds in ``rk4``'s envelope reach the airframe's Omega_max ([motor]); without that section,
#: this multiple of the hover speed (a thrust-to-weight ratio of 4).
STEP_ROTOR_HOVER_MULTIPLE = 2.0

_ROTOR_SPEEDS = set(_ROTOR_NAMES)

#: The float step Jacobians of a model whose Euler-rate map divides by cos(theta) (``cos_theta_guard``)
#: are proven on a narrower attitude and rate range: near the singularity each stage multiplies by
#: terms up to (rate / cos^2 theta) ~ 5e13 at the guard, and four of them exceed float range in the
#: analysis (at theta 60 degrees with 50 rad/s rates too, since a 10 ms step carries a stage point to the
#: singularity). Every other function, and the double step Jacobians, keep the whole step envelope.
EULER_FLOAT_STEP_JACOBIANS = {
    "theta": Range(-math.radians(75), math.radians(75), "pitch within 75 degrees of level"),
    **dict.fromkeys(("p", "q", "r"), Range(-20.0, 20.0, "body rates up to 20 rad/s (1150 deg/s)")),
}


def _parameter_ranges(model: Model) -> dict[str, Range]:
    """What the airframe loader accepts for each of ``model``'s parameters."""
    declared = {
        p.name: p
        for p in (
            *PARAMS, *INERTIA_PRODUCTS, *(p for section in OPTION_SECTIONS.values() for p in section),
            *thrust_scales(model.nrotors),
        )
    }
    names = {q.name for q in model.params}
    for section, narrowed in NARROWED_BY_SECTION.items():
        if names & {p.name for p in OPTION_SECTIONS[section]}:
            declared.update({p.name: p for p in narrowed})
    return {n: Range(p.low, p.high, p.reason) for n, p in declared.items()}


def envelope(model: Model) -> dict[str, list[Range]]:
    """The interval of every entry of x, u, p and U for ``model``'s functions other than ``rk4``."""
    unknown = [q.name for q in (*model.states, *model.inputs) if q.name not in QUANTITIES]
    if unknown:
        raise ValueError(f"{model.name}: no envelope for {unknown}; declare them in derive.eva.QUANTITIES")
    params = _parameter_ranges(model)
    return {
        "x": [QUANTITIES[q.name] for q in model.states],
        "u": [QUANTITIES[q.name] for q in model.inputs],
        "p": [params[q.name] for q in model.params],
        "U": [GENERALIZED] * 4,
    }


def step_envelope(model: Model, airframe: Airframe) -> dict[str, list[Range]]:
    """``rk4``'s envelope for ``model`` flying ``airframe``: the states and inputs of :func:`envelope`
    with rotor speeds up to the airframe's largest, parameters within :data:`STEP_PARAMETER_FACTOR` of
    the airframe's (signed ones, sensor biases, over their whole range), and dt in :data:`STEP`.

    An RK4 step over the loader's whole parameter ranges cannot be finite for every dt: a 1e-12 kg m^2
    inertia under 1e5 rad/s rotors turns at 1e24 rad/s^2, and four stages of that overflow.
    """
    general = envelope(model)
    try:
        top = airframe["Omega_max"]
        why = f"up to the airframe's Omega_max, {top:g} rad/s"
    except KeyError:
        top = STEP_ROTOR_HOVER_MULTIPLE * airframe.hover_speed()
        why = f"up to {STEP_ROTOR_HOVER_MULTIPLE:g} times the airframe's hover speed, {top:g} rad/s"
    rotor = Range(0.0, top, why)
    spread = STEP_PARAMETER_FACTOR
    declared = _parameter_ranges(model)
    params = []
    for q, value in zip(model.params, airframe.values_for(model.params), strict=True):
        if declared[q.name].low < 0:
            params.append(declared[q.name])
        else:
            params.append(Range(value / spread, value * spread, f"{airframe.name}'s {value:g} {q.unit}, /{spread:g} to x{spread:g}"))
    return {
        "x": [rotor if q.name in _ROTOR_SPEEDS else r for q, r in zip(model.states, general["x"], strict=True)],
        "u": [rotor if q.name in _ROTOR_SPEEDS else r for q, r in zip(model.inputs, general["u"], strict=True)],
        "p": params,
        "dt": [STEP],
    }


def analysed_functions(model: Model, precision: str) -> tuple[functions.Function, ...]:
    """The functions of ``model``'s generated C in ``precision`` ("double" or "float")."""
    return functions.for_target(_target(precision).target, model=model)


def _target(precision: str) -> codegen.CTarget:
    return next(t for t in codegen.C_TARGETS if t.precision == precision)


def _stepping(fn: functions.Function) -> bool:
    """Whether ``fn`` integrates over dt (the step and its Jacobians), so needs the step envelope."""
    return fn.step or fn.step_jacobians


def _called(model: Model, precision: str, airframe: Airframe | None) -> list[functions.Function]:
    """What one driver calls: every function but the stepping ones (general envelope), or those alone."""
    return [fn for fn in analysed_functions(model, precision) if _stepping(fn) == (airframe is not None)]


def _helpers(model: Model, precision: str, airframe: Airframe | None) -> int:
    """The functions the stepping ones call beside those the driver calls: for a model with angles,
    rk4's sin/cos helper (EVA reads the files without ``__OPTIMIZE_SIZE__``; rk4 writes its stages
    out), and the step Jacobians' chain rule and its stage (static functions, derive/codegen.py)."""
    if airframe is None:
        return 0
    rk4 = int(bool(printing.step_angles(model)))
    return sum(rk4 if fn.step else 2 if "x_next" in fn.outputs else 0 for fn in _called(model, precision, airframe))


def _narrowed(
    model: Model, precision: str, fn: functions.Function, bounds: dict[str, list[Range]]
) -> dict[str, list[Range]]:
    """``bounds`` for one call: :data:`EULER_FLOAT_STEP_JACOBIANS` applied where it applies."""
    if not (fn.step_jacobians and precision == "float" and model.cos_theta_guard is not None):
        return bounds
    x = [EULER_FLOAT_STEP_JACOBIANS.get(q.name, r) for q, r in zip(model.states, bounds["x"], strict=True)]
    return {**bounds, "x": x}


def _label(airframe: Airframe | None) -> str:
    """The envelope's name in reports: "general", or "rk4, <airframe>"."""
    return f"rk4, {airframe.name}" if airframe else "general"


def driver(model: Model, precision: str, airframe: Airframe | None = None) -> render.Output:
    """The analysis entry point ``eva_main`` for ``model`` in ``precision`` ("double" or "float").

    Without ``airframe``: every function but the stepping ones over :func:`envelope`. With it:
    ``rk4`` and its Jacobians over :func:`step_envelope` for that airframe (the float step Jacobians
    of an Euler-rate model within :data:`EULER_FLOAT_STEP_JACOBIANS`).
    """
    target = _target(precision)
    bounds = envelope(model) if airframe is None else step_envelope(model, airframe)
    suffix = "F" if precision == "float" else ""

    def literal(value: float) -> str:
        return repr(float(value)) + suffix

    calls = []
    for fn in _called(model, precision, airframe):
        ranges = _narrowed(model, precision, fn, bounds)
        arrays = [*fn.input_arrays(), *fn.output_arrays()]
        calls.append({
            "name": f"{model.name}{target.suffix}_{fn.name}",
            "arrays": [{"name": a.name, "size": a.size(model), "scalar": a.shape == ()} for a in arrays],
            "arguments": [("&" if a.shape == () and a in fn.output_arrays() else "") + a.name for a in arrays],
            "inputs": [
                {"name": a.name, "scalar": a.shape == (),
                 "ranges": [(literal(r.low), literal(r.high)) for r in ranges[a.name]]}
                for a in fn.input_arrays()
            ],
        })  # fmt: skip
    context = {
        "header": f"{model.name}.h",
        "ctype": target.ctype,
        "interval": "Frama_C_float_interval" if precision == "float" else "Frama_C_double_interval",
        "envelope": _label(airframe),
        "calls": calls,
    }
    kind = f"_step_{airframe.name}" if airframe else ""
    path = f"eva/{model.name}{target.suffix}{kind}_eva.c"
    return render.render(path, "eva/driver.c.j2", model.name, context, command="python -m derive.eva")


# -- the controllers ----------------------------------------------------------------------------------
#
# A controller's step (derive.controllers: command = output(z, w, k, p), z_next = update(z, w, k, p))
# is proven over :func:`controller_envelope`: its memory z within what its own clamps keep it in, its
# inputs w within the plant's envelope, its parameters k within what a user may tune (declared
# below, one range each), and the plant's parameters p as the loader accepts them.

#: A 0/1 entry (a reference's ``has_<axis>``, a mode, a loop's ``started_<loop>``): the controllers read
#: it as set above 1/2, so the whole interval holds both values (and whatever lies between).
FLAG = Range(0.0, 1.0, "0 or 1 (read as set above 1/2): the interval holds both")

_GYRO_BIAS = option_parameters("gyro_bias_x")[0].high
_MEASURED_RATE = Range(
    _RATE.low - _GYRO_BIAS, _RATE.high + _GYRO_BIAS,
    f"the body rates' envelope and a gyroscope bias up to {_GYRO_BIAS:g} rad/s, the loader's largest",
)  # fmt: skip

#: The plant outputs a controller reads as measurements, beside the states (:data:`QUANTITIES`).
#: The battery voltage divides the DC-motor controllers' duties (speed to duty, and the LQR's
#: V0 / V_batt), at least by :data:`derive.controllers.blocks.MIN_VOLTAGE`: its envelope starts at
#: 0 V (a broken sense line, a dead pack) and goes to 1 kV.
MEASUREMENTS: dict[str, Range] = {
    **dict.fromkeys(("gyro_x", "gyro_y", "gyro_z"), _MEASURED_RATE),
    **dict.fromkeys((f"{n}_meas" for n in _ROTOR_NAMES), _ROTOR),
    "V_batt": Range(0.0, 1e3, "0 V (a broken sense line, a dead pack) to 1 kV"),
}  # fmt: skip

#: A reference ``<axis>_ref`` ranges over the envelope of its axis's quantity.
REFERENCE_QUANTITY = {"X": "X", "Y": "Y", "Z": "Z", "phi": "phi", "theta": "theta", "psi": "psi", "psi_rate": "psi_dot"}

#: The sample time of every PID loop. The loops divide by it (the backward difference of a
#: measurement, and the derivative filter's dt / (T_f + dt)): a real controller runs at a fixed,
#: positive rate.
SAMPLE_TIME = Range(1e-4, 1.0, "from 10 kHz (racing firmware's fastest loops run at 8 kHz) to 1 Hz")

#: What a user may tune in each PID loop (:data:`derive.controllers.blocks.GAINS`; the Python API,
#: :class:`derive.controllers.gains.Loop`, accepts any value >= 0). The gains reach the loader's
#: largest vehicle: a roll-rate loop crossing over at 30 rad/s on 1e6 kg m^2 needs kp = 3e7 N m s/rad.
#: The limits, in the loop's output unit, reach ten times the largest torque such a vehicle needs:
#: 10 t at a thrust-to-weight ratio of 10 under 100 m/s^2 lifts with 1e7 N, 1e8 N m at a 10 m arm.
#: A limit of infinity (the default where a loop has none: :func:`controller_driver`'s "defaults") is
#: outside this envelope.
LOOP_PARAMETERS: dict[str, Range] = {
    **dict.fromkeys(("kp", "ki", "kd"), Range(0.0, 1e8, "0 to 1e8: the loader's largest vehicle needs 3e7")),
    **dict.fromkeys(("integral_limit", "limit"), Range(0.0, 1e8, "0 to 1e8 N or N m, ten times the largest needed")),
    "derivative_filter": Range(0.0, 1.0, "0 (no filter) to 1 s; the filter divides by T_f + dt, at least dt"),
}  # fmt: skip

#: The largest ``Omega_low`` for an ``Omega_high``: a motor idles at a fraction of its top speed
#: (ArduPilot's default MOT_SPIN_MIN is 15 % of the throttle range).
ROTOR_IDLE_RATIO = 0.25

#: The cascaded PID's settings (:func:`derive.controllers.cascade.cascaded_pid`). The tilt
#: compensation divides by max(cos phi cos theta, min_cos_tilt): its floor stays above zero
#: (:class:`derive.controllers.gains.PIDGains` accepts (0, 1]). The allocation divides the rotors'
#: range by the moments' spread where the spread exceeds it; EVA cannot relate the two, so it needs
#: the range bounded away from zero: ``Omega_low`` at most :data:`ROTOR_IDLE_RATIO` of ``Omega_high``
#: (:func:`_rotor_limit_cases`).
PID_SETTINGS: dict[str, Range] = {
    "dt": SAMPLE_TIME,
    "max_tilt": Range(0.0, math.pi / 2, "0 to 90 degrees (PIDGains accepts (0, 90) degrees)"),
    "min_cos_tilt": Range(1e-6, 1.0, "a tilt compensation of at most a million times, to none"),
    **dict.fromkeys(("feed_forward", "cascade", "yaw_angle", "desaturate"), FLAG),
    "Omega_low": Range(0.0, ROTOR_IDLE_RATIO * _OMEGA_MAX, f"0 to {ROTOR_IDLE_RATIO:g} Omega_high"),
    "Omega_high": Range(option_parameters("Omega_max")[0].low, _OMEGA_MAX, "the Omega_max the loader accepts"),
    "current_limit": Range(0.0, 1e4, "0 to 10 kA per ESC"),
}  # fmt: skip

#: The LQR's gains K (command units per unit of the error coordinate); the design's (python-control's
#: dlqr on the hover linearization) are far smaller for the shipped airframes.
LQR_GAIN = Range(-1e8, 1e8, "any sign, up to 1e8 command units per error unit")
#: The heading reference of a quaternion model's LQR, where the reference sets it (``has_psi``). The
#: LQR builds the yaw quaternion (cos psi_ref/2, 0, 0, sin psi_ref/2) and normalizes it (dividing by
#: cos^2 + sin^2, 1 up to rounding), but EVA (Frama-C 25) bounds cos and sin tighter than [-1, 1]
#: only within +-pi/4, so it cannot keep that sum from zero beyond +-90 degrees of heading: a limit
#: of the analysis, not of the code, which holds this range alone.
LQR_QUATERNION_HEADING = Range(-math.pi / 2, math.pi / 2, "within 90 degrees of north (EVA's cos and sin)")
#: The LQR's design voltage ``V0`` (0: no scaling): up to the largest battery voltage.
LQR_VOLTAGE = Range(0.0, MEASUREMENTS["V_batt"].high, "0 (no scaling) to the largest battery voltage")

#: The memory of a PID loop (:func:`derive.controllers.blocks.pid`), by entry. ``I_<loop>`` is
#: clamped to +-integral_limit, or (the anti-windup) kept between that and its previous value.
#: ``D_<loop>`` moves towards the measurement's rate (a weight dt / (T_f + dt) in (0, 1]), so it stays
#: within the rate's envelope, by its unit: velocities, measured rates, or a rate's backward
#: difference over the shortest dt. ``last_<loop>`` is the previous measured rate. So from the reset
#: (zeros) every sample's memory stays in this envelope (tests/test_eva.py checks one sample from
#: points of it).
MEMORY: dict[str, Range] = {
    "I": Range(-LOOP_PARAMETERS["integral_limit"].high, LOOP_PARAMETERS["integral_limit"].high,
               "within +-integral_limit"),
    "started": FLAG,
    "D m/s": _SPEED,
    "D rad/s": _MEASURED_RATE,
    "D rad/s/s": Range(
        (_MEASURED_RATE.low - _MEASURED_RATE.high) / SAMPLE_TIME.low, (_MEASURED_RATE.high - _MEASURED_RATE.low) / SAMPLE_TIME.low,
        "the difference of two measured rates over the shortest dt",
    ),
    "last rad/s": _MEASURED_RATE,
}  # fmt: skip


def _input_range(name: str) -> Range | None:
    """A controller input's interval: a flag's, a reference's axis's, or the measured quantity's."""
    source, what = input_source(name)
    if source == "flag":
        return FLAG
    if source == "reference":
        return QUANTITIES[REFERENCE_QUANTITY[what]] if what in REFERENCE_QUANTITY else None
    return QUANTITIES.get(name, MEASUREMENTS.get(name))


def _memory_range(q: Quantity) -> Range | None:
    """A PID loop's memory entry's interval (:data:`MEMORY`, by entry and unit)."""
    kind = q.name.split("_", 1)[0]
    return MEMORY.get(kind if kind in ("I", "started") else f"{kind} {q.unit}")


def _pid_parameter(name: str) -> Range | None:
    """A setting of :data:`PID_SETTINGS`, or a loop's ``<gain>_<loop>`` (:data:`LOOP_PARAMETERS`)."""
    if name in PID_SETTINGS:
        return PID_SETTINGS[name]
    return next((r for gain, r in LOOP_PARAMETERS.items() if name.startswith(f"{gain}_")), None)


def _lqr_parameter(name: str) -> Range | None:
    """K_<command>_<coordinate>, V0, and u0_, low_, high_<command> and ref_<state> within the
    command's or the state's envelope."""
    if name.startswith("K_"):
        return LQR_GAIN
    if name == "V0":
        return LQR_VOLTAGE
    kind, _, quantity = name.partition("_")
    return QUANTITIES.get(quantity) if kind in ("u0", "low", "high", "ref") else None


_PARAMETER_RANGES = {"pid": _pid_parameter, "lqr": _lqr_parameter}


def controller_envelope(system: DiscreteSystem, model: Model) -> dict[str, list[Range]]:
    """The interval of every entry of ``system``'s z, w, k and p (``model`` is its plant)."""
    ranges = {
        "z": [_memory_range(q) for q in system.states],
        "w": [_input_range(q.name) for q in system.inputs],
        "k": [_PARAMETER_RANGES[system.name](q.name) for q in system.params],
    }
    unknown = [n for a, rs in ranges.items() for n, r in zip(system.names(a), rs, strict=True) if r is None]
    if unknown:
        raise ValueError(f"{system.prefix}: no envelope for {unknown}; declare them in derive.eva")
    params = _parameter_ranges(model)
    return {**ranges, "p": [params[n] for n in system.names("p")]}


#: One case of a controller's envelope: the intervals it puts in place of the envelope's, by
#: (array, name).
Case = dict[tuple[str, str], Range]


def _quaternion_cases(array: str, names: list[str]) -> list[Case]:
    """Eight boxes that cover every unit quaternion: one component of at least 1/2 in magnitude (four
    squares summing to 1 cannot all be below 1/4), either sign, the others over [-1, 1]. A
    controller divides by the squared norm; EVA's intervals cannot keep a sum of four squares of
    [-1, 1] from zero, but in each box it is at least 1/4."""
    half = Range(0.5, 1.0, "at least 1/2"), Range(-1.0, -0.5, "at most -1/2")
    return [{(array, n): r} for n in names for r in half]


def _lqr_target_cases(names: list[str]) -> list[Case]:
    """The LQR's target quaternion, which it normalizes: ``ref_<q>`` (:func:`_quaternion_cases`)
    where the reference does not set the heading (``has_psi`` 0), the yaw quaternion
    (cos psi_ref/2, 0, 0, sin psi_ref/2) where it does (1), with ``psi_ref`` within
    :data:`LQR_QUATERNION_HEADING`. Each value of the flag (0 or 1, the header's contract) is its
    own case, so that EVA does not join the two targets."""
    unset, given = Range(0.0, 0.0, "not set"), Range(1.0, 1.0, "set")
    cases = [{("w", "has_psi"): unset, **box} for box in _quaternion_cases("k", [f"ref_{n}" for n in names])]
    return [*cases, {("w", "has_psi"): given, ("w", "psi_ref"): LQR_QUATERNION_HEADING}]


def _rotor_limit_cases() -> list[Case]:
    """``Omega_high`` over :data:`PID_SETTINGS`'s range in geometric pieces, ``Omega_low`` in each up to
    :data:`ROTOR_IDLE_RATIO` of the piece's top, every piece's ratio below 1 / that: in each case
    the rotors' range ``Omega_high^2 - Omega_low^2`` is bounded away from zero. Together they cover
    every ``0 <= Omega_low <= ROTOR_IDLE_RATIO Omega_high``."""
    top = PID_SETTINGS["Omega_high"]
    n = math.floor(math.log(top.high / top.low) / math.log(1 / ROTOR_IDLE_RATIO)) + 1
    ends = [top.low * (top.high / top.low) ** (j / n) for j in range(n)] + [top.high]
    return [{("k", "Omega_high"): Range(a, b, "a piece"), ("k", "Omega_low"): Range(0.0, ROTOR_IDLE_RATIO * b, "idle")}
            for a, b in itertools.pairwise(ends)]  # fmt: skip


def controller_cases(system: DiscreteSystem, model: Model, defaults: bool = False) -> list[Case]:
    """The cases that together cover ``system``'s envelope: every combination of the splits it
    needs, where a divisor depends on several inputs at once (a quaternion's norm, the rotors'
    range). With ``defaults`` (k as ``_defaults`` writes it) the splits of k fall away."""
    quaternion = [model.state_names[i] for i in model.unit_quaternion]
    splits = []
    if quaternion and system.name == "pid":  # its measured attitude (blocks.euler_from_quaternion)
        splits.append(_quaternion_cases("w", quaternion))
    if quaternion and system.name == "lqr":  # its target (lqr.lqr: the heading)
        splits.append(_lqr_target_cases(quaternion))
    if "Omega_high" in system.names("k"):
        splits.append(_rotor_limit_cases())
    cases: list[Case] = [{}]
    for split in splits:
        cases = [{**case, **part} for case in cases for part in split]
    if defaults:
        unsplit = [{key: r for key, r in case.items() if key[0] != "k"} for case in cases]
        cases = list({tuple((key, r.low, r.high) for key, r in case.items()): case for case in unsplit}.values())
    return cases


def _described(case: Case) -> str:
    return ", ".join(f"{name} {r.low:.6g} to {r.high:.6g}" for (_, name), r in case.items()) or "the whole envelope"


def _controller_label(defaults: bool) -> str:
    """The controllers' envelopes in reports: "general", or "defaults" (k as ``_defaults`` writes it)."""
    return "defaults" if defaults else "general"


def _controller_calls(system: DiscreteSystem, defaults: bool) -> tuple[str, ...]:
    """The functions one controller driver calls (without the prefix): the general one ``init`` (of a
    controller with memory) and ``step``, the one of the defaults ``defaults`` and ``step``."""
    if defaults:
        return ("defaults", "step")
    return ("init", "step") if system.states else ("step",)


def controller_driver(system: DiscreteSystem, model: Model, precision: str, defaults: bool = False) -> render.Output:
    """The analysis entry point ``eva_main`` for the controller ``system`` of ``model`` in
    ``precision``: ``init`` alone, then ``step`` once per case of :func:`controller_cases`, every
    entry of z, w, k and p over :func:`controller_envelope` (as the case narrows it).

    With ``defaults``: k as ``<prefix>_defaults`` writes it (infinite limits included, where a loop
    or a command has none), z, w and p over the envelope; the analysis then accepts infinite values
    (``-warn-special-float nan``) and asserts instead that the commands and the next memory are finite.
    """
    target = _target(precision)
    bounds = controller_envelope(system, model)
    suffix = "F" if precision == "float" else ""
    name = lambda fn: f"{system.prefix}{target.suffix}_{fn}"

    def literal(value: float) -> str:
        return repr(float(value)) + suffix

    nz = len(system.states)
    given = [a for a in ("z", "w", "k", "p") if a != "z" or nz]
    results = {"z_next": nz, "command": len(system.outputs)} if nz else {"command": len(system.outputs)}
    arrays = [{"name": a, "size": len(system.names(a))} for a in given]
    arrays += [{"name": a, "size": size} for a, size in results.items()]
    cases = []
    if "init" in _controller_calls(system, defaults):
        cases.append({"comment": "the memory at reset", "arrays": [{"name": "z", "size": nz}], "before": [],
                      "inputs": [], "call": name("init"), "arguments": ["z"], "finite": []})  # fmt: skip
    for case in controller_cases(system, model, defaults):
        inputs = []
        for a in given:
            if defaults and a == "k":
                continue
            for i, (n, r) in enumerate(zip(system.names(a), bounds[a], strict=True)):
                r = case.get((a, n), r)
                inputs.append((f"{a}[{i}]", literal(r.low), literal(r.high)))
        cases.append({
            "comment": _described(case), "arrays": arrays,
            "before": [f"{name('defaults')}(k);"] if defaults else [], "inputs": inputs, "call": name("step"),
            "arguments": [*given, *results],
            "finite": [f"{a}[{i}]" for a, size in results.items() for i in range(size)] if defaults else [],
        })  # fmt: skip
    f = "f" if precision == "float" else ""
    context = {
        "prefix": system.prefix, "header": f"{system.prefix}.h", "envelope": _controller_label(defaults),
        "special": "a NaN" if defaults else "a non-finite value", "finite": defaults, "ctype": target.ctype,
        "interval": "Frama_C_float_interval" if precision == "float" else "Frama_C_double_interval",
        "minmax": [{"name": f"fmax{f}", "op": ">="}, {"name": f"fmin{f}", "op": "<="}], "cases": cases,
    }  # fmt: skip
    kind = "_defaults" if defaults else ""
    path = f"eva/{system.prefix}{target.suffix}{kind}_eva.c"
    return render.render(path, "eva/controller.c.j2", model.name, context, command="python -m derive.eva")


#: What the controllers' analyses add to :func:`command`: EVA subdivides an expression that reads
#: a variable twice (a square x*x, which intervals alone bound as [-a^2, a^2], and sqrt's argument
#: with it) into four pieces of that variable; and it keeps no values per statement (nothing reads
#: them: the alarms and the properties' statuses are the same, only the summary's count of reached
#: statements is lost), which makes the drivers' many cases three times faster.
CONTROLLER_OPTIONS = ("-eva-subdivide-non-linear", "4", "-eva-no-results")


def command(sources: list[Path], include: Path, special: str = "non-finite", options: tuple[str, ...] = ()) -> list[str]:
    """The Frama-C command line: EVA from ``eva_main``, alarms for any non-finite float (the default;
    ``special="nan"``: for NaN only), then ``options``."""
    frama_c = shutil.which("frama-c") or "frama-c"
    return [
        frama_c, "-eva", "-main", "eva_main", "-warn-special-float", special, "-eva-auto-loop-unroll", "64",
        f"-cpp-extra-args=-I{include}", "-eva-msg-key=-initial-state,-final-states", *options,
        *map(str, sources),
    ]  # fmt: skip


# An alarm's text follows "Warning:" on the same line when it is short, on indented lines when not.
_ALARM = re.compile(
    r"^\[eva:alarm\] (?P<file>[^:]+):(?P<line>\d+): Warning: *(?P<text>.*(?:\n  .*)*)", re.MULTILINE
)
_DEFINITION = re.compile(r"^(?:static (?:inline )?)?void (\w+)\(", re.MULTILINE)
_ANALYSER_WARNINGS = re.compile(r"by the Eva analyzer: +(\d+) errors? +(\d+) warnings?")
_NO_WARNINGS = "No errors or warnings raised during the analysis."
_ALARM_COUNT = re.compile(r"(\d+) alarms? generated by the analysis")
_UNPROVEN = re.compile(
    r"^ +(?P<kind>Assertions|Preconditions) +\d+ valid +(?P<unknown>\d+) unknown +(?P<invalid>\d+) invalid", re.MULTILINE
)
_ANALYSED = re.compile(r"(\d+) functions? analyzed \(out of \d+\)")


@dataclass(frozen=True)
class Alarm:
    """One alarm: the generated function it is in, the line, and what EVA could not prove."""

    function: str
    line: int
    text: str


@dataclass(frozen=True)
class Analysis:
    """One EVA run over one model in one precision and envelope: its alarms and whether it finished
    cleanly (the analysis summary printed, no error and no warning of the analyser itself)."""

    model: str
    precision: str
    envelope: str
    alarms: tuple[Alarm, ...]
    finished: bool
    output: str

    @property
    def proven(self) -> bool:
        return self.finished and not self.alarms


def _function_at(source: str) -> Callable[[int], str]:
    """Line number -> the function of ``source`` it is in (the step Jacobians' static stage, and the
    step's sin/cos helper, belong to their step)."""
    starts = [(source.count("\n", 0, m.start()) + 1, m.group(1)) for m in _DEFINITION.finditer(source)]

    def at(line: int) -> str:
        name = "?"
        for first, fn in starts:
            if first <= line:
                name = fn
        return name.removesuffix("_stage").removesuffix("_sincos").replace("_rk4_chain", "_rk4_and_jacobians")

    return at


def parse(
    output: str, source: str, source_name: str, analysed: int, driver: tuple[str, str] | None = None
) -> tuple[tuple[Alarm, ...], bool]:
    """The alarms of an EVA run (each attributed to its function of ``source``) and whether it finished:
    the analyser raised no error or warning of its own and reached ``analysed`` functions (a call
    that surely fails would leave the calls after it unanalysed). ``driver`` (its file name and
    text) names the expression of each of its assertions EVA could not prove."""
    at = _function_at(source)
    driver_lines = driver[1].splitlines() if driver else []
    alarms, assertions = [], 0
    for m in _ALARM.finditer(output):
        file, line, text = Path(m["file"]).name, int(m["line"]), " ".join(m["text"].split())
        if file == source_name:
            fn = at(line)
        else:
            fn = f"{file} (driver)"
            if driver and file == driver[0] and text.startswith("assertion got status") and line <= len(driver_lines):
                assertions += 1
                text = f"{text} {driver_lines[line - 1].strip()}"
        alarms.append(Alarm(fn, line, text))
    # The summary must agree: every alarm parsed, no property of a library function (sqrt's argument)
    # left unknown or invalid, no assertion of the driver unproven but those parsed, no error or
    # warning of the analyser, every called function analysed.
    counted = _ALARM_COUNT.search(output)
    unproven = {m["kind"]: int(m["unknown"]) + int(m["invalid"]) for m in _UNPROVEN.finditer(output)}
    if (int(counted.group(1)) if counted else 0) != len(alarms) - assertions or unproven.get("Preconditions", 0) or (
        unproven.get("Assertions", 0) != assertions
    ):
        alarms.append(Alarm("?", 0, "the analysis summary reports alarms or unproven properties not parsed here"))
    warnings = _ANALYSER_WARNINGS.search(output)
    quiet = _NO_WARNINGS in output or (warnings is not None and warnings.groups() == ("0", "0"))
    reached = _ANALYSED.search(output)
    finished = (
        quiet and "User Error" not in output and reached is not None and int(reached.group(1)) == analysed
    )
    return tuple(alarms), finished


def analyse(
    model: Model, precision: str, generated_c: Path, work: Path, airframe: Airframe | None = None
) -> Analysis:
    """Run EVA over ``model``'s generated C in ``precision`` (read from ``generated_c``) with its
    driver: the general envelope, or ``rk4``'s for ``airframe``."""
    out = driver(model, precision, airframe)
    entry = work / Path(out.path).name
    entry.write_text(out.text, encoding="utf-8")
    generated_c = generated_c.resolve()
    source = generated_c / f"{model.name}{_target(precision).suffix}.c"
    run = subprocess.run(
        command([entry, source], generated_c), cwd=work, capture_output=True, text=True, check=False
    )
    output = run.stdout + run.stderr
    # eva_main, the functions it calls, and the stepping functions' helpers.
    analysed = 1 + len(_called(model, precision, airframe)) + _helpers(model, precision, airframe)
    alarms, finished = parse(output, source.read_text(encoding="utf-8"), source.name, analysed)
    return Analysis(model.name, precision, _label(airframe), alarms, finished and run.returncode == 0, output)


def analyse_controller(
    system: DiscreteSystem, model: Model, precision: str, generated_c: Path, work: Path, defaults: bool = False
) -> Analysis:
    """Run EVA over the controller ``system``'s generated C (``<model>_<name>[_f32].c``, read from
    ``generated_c``) in ``precision`` with :func:`controller_driver`'s driver."""
    out = controller_driver(system, model, precision, defaults)
    entry = work / Path(out.path).name
    entry.write_text(out.text, encoding="utf-8")
    generated_c = generated_c.resolve()
    source = generated_c / f"{system.prefix}{_target(precision).suffix}.c"
    special = "nan" if defaults else "non-finite"
    run = subprocess.run(
        command([entry, source], generated_c, special, CONTROLLER_OPTIONS), cwd=work, capture_output=True,
        text=True, check=False,
    )  # fmt: skip
    output = run.stdout + run.stderr
    # eva_main and the functions it calls (EVA leaves fmin and fmax, which the libc declares, out of its count).
    analysed = 1 + len(_controller_calls(system, defaults))
    alarms, finished = parse(output, source.read_text(encoding="utf-8"), source.name, analysed, (entry.name, out.text))
    label = _controller_label(defaults)
    return Analysis(system.prefix, precision, label, alarms, finished and run.returncode == 0, output)


def controller_analyses(model: Model, generated_c: Path, work: Path) -> list[Analysis]:
    """Every analysis of ``model``'s controllers (:func:`derive.controllers.systems`): both precisions,
    the general envelope and the defaults."""
    from derive.controllers import systems

    return [analyse_controller(system, model, precision, generated_c, work, defaults)
            for system in systems(model) for precision in PRECISIONS for defaults in (False, True)]  # fmt: skip


def analyses(model: Model, generated_c: Path, work: Path) -> list[Analysis]:
    """Every analysis of one model: both precisions, the general envelope and ``rk4``'s for the
    model's default airframe; then its controllers' (:func:`controller_analyses`)."""
    from derive.airframes import builtin_airframe
    from derive.catalog import default_airframe

    frame = builtin_airframe(default_airframe(model))
    plant = [analyse(model, precision, generated_c, work, a) for precision in PRECISIONS for a in (None, frame)]
    return plant + controller_analyses(model, generated_c, work)


def report(result: Analysis) -> str:
    """One run in a few lines: the verdict, then each alarm by function and line."""
    verdict = "proven" if result.proven else ("ALARMS" if result.finished else "DID NOT FINISH")
    lines = [f"{result.model} ({result.precision}, {result.envelope}): {len(result.alarms)} alarms, {verdict}"]
    lines += [f"  {a.function}:{a.line}: {a.text[:200]}" for a in result.alarms]
    if not result.finished:
        lines.append(result.output[-3000:])
    return "\n".join(lines)


def _render_c(model: Model, work: Path) -> Path:
    """``model``'s generated C and its controllers' as ``make derive`` writes them, in
    ``work``/generated/c (for an installed package, which has no checkout's generated/c); returns
    that folder."""
    from derive.airframes import builtin_airframe
    from derive.catalog import default_airframe

    frame = builtin_airframe(default_airframe(model))
    print(f"derive.eva: no generated/c of a checkout here: rendering the C of {model.name} ({frame.name}) "
          f"into {work / 'generated' / 'c'}", file=sys.stderr, flush=True)  # fmt: skip
    from derive.controllers import codegen as controller_codegen
    from derive.controllers import systems

    outputs = codegen.c_outputs(model, frame)
    for system in systems(model):
        outputs += controller_codegen.c_outputs(system, f"{model.name}.h")
    render.write_outputs(outputs, work, remove_stale=False)
    return work / "generated" / "c"


def main(argv: list[str] | None = None) -> int:
    from derive.catalog import ALL_MODELS, build

    parser = argparse.ArgumentParser(prog="python -m derive.eva", description=__doc__.split("\n\n")[0])
    parser.add_argument("models", nargs="*", default=list(ALL_MODELS), help="models to analyse (default: all)")
    parser.add_argument(
        "--generated", type=Path, default=None,
        help="the generated C (default: the checkout's generated/c; in an installed package, rendered into the work folder)",
    )  # fmt: skip
    parser.add_argument("--keep", type=Path, help="write the drivers (<model>[_f32][_step_<airframe>]_eva.c, "
                        "<model>_<controller>[_f32][_defaults]_eva.c) here")
    args = parser.parse_args(argv)
    committed = render.ROOT / "generated" / "c"
    failed = 0
    with tempfile.TemporaryDirectory(prefix="quadcopter-eva-") as temporary:
        work = args.keep or Path(temporary)
        work.mkdir(parents=True, exist_ok=True)
        for name in args.models:
            model = build(name)
            generated = args.generated or (committed if committed.is_dir() else _render_c(model, work))
            for result in analyses(model, generated, work):
                print(report(result), flush=True)
                failed += not result.proven
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
