"""Steady straight level flight (trim) of the four-rotor models, and the hover of any model.

Operating points: position at the origin, world velocity ``V (cos h, sin h, 0)`` at ground speed
``V`` and heading ``h``, the nose along the direction of travel (``psi = h``), zero angular rates.
Hover is ``V = 0``. A trim solves for roll, pitch and the rotor speeds that make every acceleration
zero (CasADi's Newton rootfinder); :func:`hover_point` also solves the extra states and commands of
the motor models (lag, DC motors).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
import sympy as sp

from derive import casadi_backend
from derive.controllers import blocks
from derive.controllers.cascade import command_names, is_throttle
from derive.controllers.lqr import DROPPED_STATES
from derive.model import Model
from derive.options import LIPO_OCV

__all__ = ["SINGULAR_COS_THETA", "OperatingPoint", "TrimError", "hover", "hover_point", "trim"]

#: A trim with |cos(theta)| below this is refused: Euler angles are singular at theta = +-90 deg
#: (roll and yaw become one rotation) and the trim's unknowns (phi, theta) stop being unique there.
SINGULAR_COS_THETA = 1e-3

_POSITION = ("X", "Y", "Z")
_VELOCITY = ("X_dot", "Y_dot", "Z_dot")
_EULER = ("phi", "theta", "psi")
_RATES = ("phi_dot", "theta_dot", "psi_dot", "p", "q", "r")
_QUATERNION = ("qw", "qx", "qy", "qz")
#: The open-circuit voltage of one full LiPo cell (V, :data:`derive.options.LIPO_OCV` at soc 1).
_FULL_CELL_VOLTAGE = LIPO_OCV[0][1]


class TrimError(ValueError):
    """No steady flight exists (or none was found) for the requested operating point."""



@dataclass(frozen=True, eq=False)
class OperatingPoint:
    """A trim: state ``x`` and rotor speeds ``u`` with ``f(x, u, p) = (V cos h, V sin h, 0, 0, ...)``.

    ``speed`` is in m/s, ``heading`` in rad; ``phi``, ``theta``, ``psi`` are the trim attitude (rad).
    """

    model: str
    x: np.ndarray
    u: np.ndarray
    speed: float
    heading: float
    phi: float
    theta: float
    psi: float

    def describe(self) -> str:
        """``hover, heading 0 deg`` or ``forward flight 10 m/s, heading 30 deg``."""
        where = "hover" if self.speed == 0 else f"forward flight {self.speed:g} m/s"
        return f"{where}, heading {math.degrees(self.heading):g} deg"


def _quaternion_zyx(phi: ca.SX, theta: ca.SX, psi: ca.SX) -> list[ca.SX]:
    """Scalar-first unit quaternion of the ZYX Euler angles (the standard half-angle closed form)."""
    cr, sr = ca.cos(phi / 2), ca.sin(phi / 2)
    cp, sp_ = ca.cos(theta / 2), ca.sin(theta / 2)
    cy, sy = ca.cos(psi / 2), ca.sin(psi / 2)
    return [
        cr * cp * cy + sr * sp_ * sy,
        sr * cp * cy - cr * sp_ * sy,
        cr * sp_ * cy + sr * cp * sy,
        cr * cp * sy - sr * sp_ * cy,
    ]


def _steady_state(model: Model, phi: ca.SX, theta: ca.SX, psi: ca.SX, velocity: list[ca.SX]) -> ca.SX:
    """The state vector of steady straight flight: origin, given attitude and velocity, zero rates."""
    values: dict[str, ca.SX | float] = {name: 0.0 for name in _POSITION + _RATES}
    values.update(zip(_VELOCITY, velocity))
    if set(_QUATERNION) <= set(model.state_names):
        values.update(zip(_QUATERNION, _quaternion_zyx(phi, theta, psi)))
    else:
        values.update(phi=phi, theta=theta, psi=psi)
    unknown = [name for name in model.state_names if name not in values]
    if unknown:
        raise ValueError(f"{model.name}: trim does not know how to set the state(s) {unknown}")
    return ca.vertcat(*(values[name] for name in model.state_names))


def _initial_guess(model: Model, p: np.ndarray, speed: float, heading: float) -> np.ndarray:
    """Roll, pitch and rotor speeds from the force balance of the consistent ZYX rotation.

    ``R e3 U1 = m g e3 - A v`` gives the thrust direction; seen from the yawed frame it fixes
    theta and phi. Exact for the consistent models, a nearby start for Table 6's -psi rows.
    """
    m, b, ax, ay, az, g = (p[model.param_names.index(n)] for n in ("m", "b", "Ax", "Ay", "Az", "g"))
    v = speed * np.array([math.cos(heading), math.sin(heading), 0.0])
    needed = np.array([0.0, 0.0, m * g]) - np.array([ax, ay, az]) * v
    c, s = math.cos(heading), math.sin(heading)
    d = np.array([c * needed[0] + s * needed[1], -s * needed[0] + c * needed[1], needed[2]])
    thrust = float(np.linalg.norm(d))
    if thrust == 0:
        return np.zeros(6)
    # R e3 = (cos(phi) sin(theta), -sin(phi), cos(phi) cos(theta)) in the yawed frame.
    theta = math.atan2(d[0], d[2])
    phi = math.asin(np.clip(-d[1] / thrust, -1, 1))
    return np.array([phi, theta, *[math.sqrt(thrust / (4 * b))] * 4])  # U1 = b (O1^2 + ... + O4^2)


def _allocated_speeds(model: Model, p: np.ndarray, generalized: ca.SX) -> ca.SX:
    """Rotor speeds ``sqrt(allocation U)`` of an over-actuated model (more than four rotors): the
    minimum-norm squared speeds (:attr:`derive.model.Model.allocation`) of the generalized inputs U1..U4,
    the one trim among the many that spreads the load as evenly as the geometry allows (equal speeds
    where it is symmetric)."""
    allocation = np.array(sp.Matrix(model.allocation).xreplace(dict(zip(model.p, p))), dtype=float)
    return ca.sqrt(ca.mtimes(ca.DM(allocation), generalized))


def _solve_trim(model: Model, p: np.ndarray, speed: float, heading: float) -> tuple[np.ndarray, np.ndarray]:
    """Newton on the six accelerations (velocity and rate rows) in phi, theta and four rotor speeds, or,
    with more rotors (the inputs their speeds), in phi, theta and U1..U4 (:func:`_allocated_speeds`)."""
    over = model.nu > 4 and model.nu == model.nrotors and model.rotor_commands == model.u
    if model.nu != 4 and not over:
        raise ValueError(f"{model.name}: trim solves for four rotor speeds; this model has {model.nu} inputs")
    fns = casadi_backend.functions(model, compiled=False)
    z = ca.SX.sym("z", 6)
    velocity = [speed * math.cos(heading), speed * math.sin(heading), 0.0]
    x = _steady_state(model, z[0], z[1], heading, velocity)
    rows = [i for i, name in enumerate(model.state_names) if name in _VELOCITY + _RATES]
    u = _allocated_speeds(model, p, z[2:]) if over else z[2:]
    residual = fns["f"](x, u, ca.DM(p))[rows]
    solver = ca.rootfinder(
        f"{model.name}_trim", "newton", {"x": z, "g": residual}, {"abstol": 1e-12, "max_iter": 50}
    )
    guess = _initial_guess(model, p, speed, heading)
    _check_guess(model, guess, speed, heading)
    if over:  # U1 the thrust the four equal speeds of the guess give, no moments
        b = p[model.param_names.index("b")]
        guess = np.array([guess[0], guess[1], 4 * b * guess[2] ** 2, 0.0, 0.0, 0.0])
    try:
        solution = np.asarray(solver(guess, []).full()).ravel()
    except RuntimeError:
        raise TrimError(
            f"{model.name}: no trim found at {_where(speed, heading)}: Newton's method did not converge "
            "from the consistent-rotation guess"
        ) from None
    state = ca.Function("state", [z], [x])
    speeds = ca.Function("speeds", [z], [u])
    inputs = np.asarray(speeds(solution).full()).ravel()
    return np.asarray(state(solution).full()).ravel(), np.concatenate([solution[:2], inputs])


def _check_guess(model: Model, guess: np.ndarray, speed: float, heading: float) -> None:
    """Refuse before solving when no thrust is needed (attitude undetermined) or pitch is near +-90 deg."""
    if not np.any(guess[2:]):
        raise TrimError(
            f"{model.name}: no trim at {_where(speed, heading)}: it needs zero thrust "
            "(no weight and no drag), which leaves the attitude undetermined"
        )
    _check_pitch(model.name, float(guess[1]), speed, heading)


def _check_pitch(name: str, theta: float, speed: float, heading: float) -> None:
    if abs(math.cos(theta)) < SINGULAR_COS_THETA:
        raise TrimError(
            f"{name}: no usable trim at {_where(speed, heading)}: it needs pitch theta = "
            f"{math.degrees(theta):.3f} deg, where Euler angles are singular"
        )


def _where(speed: float, heading: float) -> str:
    return f"{speed:g} m/s, heading {math.degrees(heading):g} deg"


def _total_thrust(model: Model, u: np.ndarray, p: np.ndarray) -> float:
    """U1 (N) of the model's own mixer at rotor speeds ``u``."""
    values = dict(zip(model.u, map(float, u))) | dict(zip(model.p, map(float, p)))
    return float(model.generalized_inputs[0].xreplace(values))


def _check_trim(model: Model, p: np.ndarray, op: OperatingPoint, max_rotor_speed: float | None) -> None:
    """Refuse trims that are not steady, sit at the Euler singularity, or exceed the speed limit."""
    where = _where(op.speed, op.heading)
    xdot = np.asarray(casadi_backend.functions(model, compiled=False)["f"](op.x, op.u, p).full()).ravel()
    expected = np.zeros(model.nx)
    expected[[model.index(n) for n in ("X", "Y")]] = op.x[[model.index(n) for n in ("X_dot", "Y_dot")]]
    # Newton stops at max |residual| < 1e-12 (m/s^2, rad/s^2); 1e-9 leaves room for rounding.
    if not np.all(np.abs(xdot - expected) <= 1e-9):
        raise TrimError(f"{model.name}: no steady flight at {where}: the residual is {xdot - expected}")
    _check_pitch(model.name, op.theta, op.speed, op.heading)
    if max_rotor_speed is not None and float(np.max(op.u)) > max_rotor_speed:
        limit_thrust = _total_thrust(model, np.full(model.nu, max_rotor_speed), p)
        needed = _total_thrust(model, op.u, p)
        raise TrimError(
            f"{model.name}: no trim at {where} under the rotor-speed limit {max_rotor_speed:g} rad/s: "
            f"steady flight needs {needed:.4g} N of thrust (rotor speeds up to {np.max(op.u):.1f} rad/s), "
            f"but {model.nu} rotors at the limit give at most {limit_thrust:.4g} N"
        )


def trim(
    model: Model,
    p: Sequence[float],
    speed: float = 0.0,
    heading: float = 0.0,
    *,
    max_rotor_speed: float | None = None,
) -> OperatingPoint:
    """Steady straight level flight at ground ``speed`` (m/s) along ``heading`` (rad), nose first.

    Parameters
    ----------
    model : a four-rotor model of any variant.
    p : parameter values, ordered like ``model.p``.
    speed, heading : the ground velocity ``speed (cos heading, sin heading, 0)``; yaw psi = heading.
    max_rotor_speed : optional limit (rad/s). The trim is unique up to rotor-speed signs (zero rates
        leave only Omega^2 in the equations), so a trim above the limit means none exists below it.

    Raises
    ------
    TrimError
        When Newton's method fails, the trim needs a rotor speed above ``max_rotor_speed``, or the
        attitude is at the Euler singularity (|cos(theta)| < :data:`SINGULAR_COS_THETA`).
    """
    p = np.asarray(p, dtype=float)
    x, z = _solve_trim(model, p, float(speed), float(heading))
    # With zero rates the rotor speeds enter only squared: take the positive root of each.
    op = OperatingPoint(
        model.name, x, np.abs(z[2:]), float(speed), float(heading), z[0], z[1], float(heading)
    )
    _check_trim(model, p, op, max_rotor_speed)
    return op


def hover(
    model: Model, p: Sequence[float], heading: float = 0.0, *, max_rotor_speed: float | None = None
) -> OperatingPoint:
    """The hover trim (zero ground speed) at yaw ``heading``; see :func:`trim`."""
    return trim(model, p, 0.0, heading, max_rotor_speed=max_rotor_speed)



def hover_point(model: Model, p: Sequence[float], soc: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The hover state ``x0`` and inputs ``u0`` (wind 0) of any model: level, at the origin, heading 0.

    * Inputs that are the rotor speeds (the base models): :func:`derive.analysis.hover`.
    * Otherwise (motor lag, DC motors) Newton's method (CasADi) on the vertical-acceleration and
      angular-acceleration rows and the rows of the extra states (rotor speeds, currents), in those
      states and the commands: a lag's commands equal the rotor speeds; a DC motor's duty holds its
      speed with the battery at ``soc``. The state of charge stays at ``soc`` (it drains,
      ``soc' = -I / Q``, the one row of f that is not zero at hover).

    Raises
    ------
    derive.TrimError
        When Newton's method does not converge or the hover is not steady.
    """
    p = np.asarray(p, dtype=float)
    commands = [model.input_index(name) for name in command_names(model)]
    speeds_are_inputs = model.rotor_speeds.free_symbols <= set(model.u) and model.nu == model.nrotors
    if speeds_are_inputs:
        op = hover(model, p)
        return op.x, op.u
    names = model.state_names
    mechanics = set(_POSITION + _VELOCITY + _EULER + _QUATERNION + _RATES)
    extra = [i for i, name in enumerate(names) if name not in mechanics and name not in DROPPED_STATES]
    rows = [model.index("Z_dot")] + [model.index(n) for n in model.rate_names] + extra
    # More speed commands than accelerations to hold (six or eight rotors): the commands are the
    # allocated speeds of U1..U4 (:func:`_allocated_speeds`), four unknowns.
    over = len(commands) > len(rows) - len(extra) and model.rotor_commands is not None
    free = len(rows) - len(extra) if over else len(commands)
    if len(rows) != len(extra) + free:
        raise ValueError(
            f"{model.name}: hover needs as many commands as constraints: {len(commands)} commands for "
            f"{len(rows) - len(extra)} accelerations"
        )
    z = ca.SX.sym("z", len(extra) + free)
    base = _hover_state(model, soc)
    x = ca.vertcat(*(z[extra.index(i)] if i in extra else base[i] for i in range(model.nx)))
    chosen = _allocated_speeds(model, p, z[len(extra) :]) if over else z[len(extra) :]
    u = ca.vertcat(*(chosen[commands.index(j)] if j in commands else 0.0 for j in range(model.nu)))
    fns = casadi_backend.functions(model, compiled=False)
    residual = fns["f"](x, u, ca.DM(p))[rows]
    # abstol 1e-9: a DC motor's row is its torque balance over Jr, terms of 1e4 rad/s^2 on the
    # tutorial's motors, whose rounding alone is near 1e-12; 1e-9 is 1e-13 of them.
    solver = ca.rootfinder(
        f"{model.name}_hover", "newton", {"x": z, "g": residual}, {"abstol": 1e-9, "max_iter": 50}
    )
    guess = _hover_guess(model, p, base, extra, commands)
    if over:
        guess = np.concatenate([guess[: len(extra)], [p[model.param_names.index("m")] * p[model.param_names.index("g")], 0, 0, 0]])
    try:
        solution = np.asarray(solver(guess, []).full()).ravel()
    except RuntimeError:
        raise TrimError(f"{model.name}: no hover found: Newton's method did not converge") from None
    x0, u0 = base.copy(), np.zeros(model.nu)
    x0[extra] = solution[: len(extra)]
    u0[commands] = np.asarray(ca.Function("u", [z], [chosen])(solution).full()).ravel()
    xdot = np.asarray(fns["f"](x0, u0, p).full()).ravel()
    steady = [i for i, name in enumerate(names) if name not in DROPPED_STATES]
    if not np.all(np.abs(xdot[steady]) <= 1e-9 * np.maximum(1.0, np.abs(x0[steady]))):
        raise TrimError(f"{model.name}: the hover found is not steady: f = {xdot}")
    return x0, u0


def _hover_state(model: Model, soc: float) -> np.ndarray:
    """Level at the origin, heading 0, at rest; the state of charge at ``soc``; other states 0."""
    x = np.zeros(model.nx)
    if "qw" in model.state_names:
        x[model.index("qw")] = 1.0
    if "soc" in model.state_names:
        x[model.index("soc")] = soc
    return x


def _duty(model: Model, p: np.ndarray, speed: float, voltage: float) -> float:
    """The ESC duty that holds ``speed`` at ``voltage`` (:func:`derive.controllers.blocks.speed_to_duty`)."""
    w, v = sp.Symbol("w"), sp.Symbol("v")
    duty = blocks.speed_to_duty(w, v)[0].xreplace(dict(zip(model.p, p)))
    return float(duty.xreplace({w: speed, v: voltage}))


def _hover_guess(
    model: Model, p: np.ndarray, base: np.ndarray, extra: list[int], commands: list[int]
) -> np.ndarray:
    """Newton's start: rotor speeds from the inverse mixer at U = (m g, 0, 0, 0); commands equal to
    them (a lag), or their steady-state duty at the open-circuit voltage (DC motors); other states 0."""
    values = dict(zip(model.param_names, p))
    allocation = np.array(sp.Matrix(model.allocation).xreplace(dict(zip(model.p, p))), dtype=float)
    squares = allocation @ np.array([values["m"] * values["g"], 0.0, 0.0, 0.0])
    speeds = np.sqrt(np.maximum(squares, 0.0))
    rotor = [f"Omega{k}" for k in range(1, model.nrotors + 1)]
    states = [
        speeds[rotor.index(model.state_names[i])] if model.state_names[i] in rotor else 0.0 for i in extra
    ]
    names = command_names(model)
    if is_throttle(names):
        voltage = values["n_cells"] * _FULL_CELL_VOLTAGE
        if "V_batt" in model.output_names:  # the open-circuit voltage: no current at zero duty
            x = base.copy()
            x[extra] = states
            y = casadi_backend.functions(model, compiled=False)["h"](x, np.zeros(model.nu), p)
            voltage = float(np.asarray(y.full()).ravel()[model.output_names.index("V_batt")])
        guess = [min(max(_duty(model, p, speed, voltage), 0.0), 1.0) for speed in speeds]
    else:
        guess = list(speeds)
    return np.array(states + guess)
