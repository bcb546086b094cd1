"""Controllers for the simulation: the interface, open loop, a cascaded PID and an LQR about hover.

The engine calls ``controller.reset(plant)`` once before a flight, then at ``t = k / controller.rate``
(k = 0, 1, ...) ``command = controller.update(t, signals, reference)`` and holds the command until
the next call (zero-order hold):

* ``signals``: every state of the model by name (the true state, standing in for an estimator), the
  ZYX Euler angles ``phi``, ``theta``, ``psi`` (also for quaternion models) and every model output
  as the sensors deliver it (``gyro_x``, ``V_batt``, ``Omega1_meas``, ...), each an (n,) array;
* ``reference``: the setpoints at ``t`` (:mod:`derive.sim.references`), scalars or (n,) arrays;
* ``command``: (n, ncmd), one column per ``plant.command_names`` (every input but the wind).

Conventions (:mod:`derive.frames`, :mod:`derive.rotors`): world NED, body FRD, thrust along -z_body,
so hover needs ``U1 = m g``; the generalized inputs are U1 (thrust, N), U2 and U3 (roll and pitch
torque / l, N) and U4 (yaw torque, N m), and ``plant.allocate(U)`` returns the squared rotor speeds
that produce them (the model's inverse mixer).

Controllers here:

* :class:`OpenLoop` -- constant or scheduled commands.
* :class:`CascadedPID` -- the generated cascaded PID of the model (:mod:`derive.controllers.cascade`):
  altitude, attitude and yaw loops, optionally an outer position loop; gains in
  :class:`PIDGains` (:data:`DEFAULT_GAINS` for OS4, :data:`TUTORIAL_GAINS` from the seed paper's
  companion tutorial).
* :class:`LQR` -- a discrete LQR about hover on the reduced error state of :func:`error_state`
  (:func:`hover_point`, :func:`reduced_linearization`, :func:`lqr_design`).

DC-motor models take duty cycles: the generated cascaded PID turns its rotor speeds into duties by
the motors' steady state (:func:`derive.controllers.blocks.speed_to_duty`, the ESC's feed-forward).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import Protocol, runtime_checkable

import casadi as ca
import numpy as np
import sympy as sp

from derive import analysis, casadi_backend
from derive.controllers import blocks
from derive.controllers.cascade import RATE_SOURCES, command_names, is_throttle
from derive.controllers.codegen import numpy_module
from derive.controllers.gains import DEFAULT_GAINS, PRESETS, TUTORIAL_GAINS, Loop, PIDGains, parameters
from derive.controllers.lqr import DROPPED_STATES, ROTATION_VECTOR, reduced_names
from derive.controllers.system import input_source
from derive.model import Model
from derive.options import LIPO_OCV
from derive.sim.config import table_type
from derive.sim.loop_layout import controller as generated_controller
from derive.sim.plant import parameter_matrix
from derive.wording import did_you_mean, shown

__all__ = [
    "BRYSON_SCALES",
    "DEFAULT_GAINS",
    "DROPPED_STATES",
    "LQR",
    "PRESETS",
    "RATE_SOURCES",
    "TUTORIAL_GAINS",
    "CascadedPID",
    "Controller",
    "ErrorState",
    "LQRDesign",
    "Loop",
    "OpenLoop",
    "PIDGains",
    "PlantLike",
    "ReducedLinearization",
    "bryson",
    "error_state",
    "from_config",
    "hover_point",
    "lqr_design",
    "reduced_linearization",
]

Signals = Mapping[str, np.ndarray]
Reference = Mapping[str, "np.ndarray | float"]



# -- the interface ----------------------------------------------------------------------------


class PlantLike(Protocol):
    """What a controller may use of the simulated plant (``derive.sim.plant.Plant``)."""

    model: Model
    n: int  # vehicles simulated together
    params: np.ndarray  # (n, model.npar)
    command_names: tuple[str, ...]  # the inputs a controller sets
    command_low: np.ndarray  # (n, ncmd), -inf where none
    command_high: np.ndarray  # (n, ncmd), inf where none

    def param(self, name: str) -> np.ndarray:
        """The (n,) values of parameter ``name``."""
        ...

    def allocate(self, U: np.ndarray) -> np.ndarray:
        """Squared rotor speeds (n, nrotors) for generalized inputs U (n, 4); negative = out of reach."""
        ...


@runtime_checkable
class Controller(Protocol):
    """A controller the engine can fly: any object with these three members.

    Attributes
    ----------
    rate : how often (Hz) the engine calls :meth:`update`; the command is held in between.
    """

    rate: float

    def reset(self, plant: PlantLike) -> None:
        """Called once before the flight: size the internal state for ``plant.n`` vehicles."""
        ...

    def update(self, t: float, signals: Signals, reference: Reference) -> np.ndarray:
        """The command (n, ncmd) at time ``t`` (s), columns in the order of ``plant.command_names``."""
        ...


def _command_indices(model: Model) -> list[int]:
    return [model.input_index(name) for name in command_names(model)]


def _column(values: Mapping[str, object], name: str, n: int) -> np.ndarray:
    """``values[name]`` as an (n,) float array (a scalar is broadcast)."""
    return np.broadcast_to(np.asarray(values[name], dtype=float), (n,))


# A wrong type in a scenario file is a wrong value of that file: every problem of a table is a
# ValueError naming its key, which the scenario loader reports with the file name (hence the noqa:
# TRY004 on the type checks).


def _positive(where: str, value: object) -> float:
    """``value`` as a float; ValueError unless it is a finite positive int or float (not a bool)."""
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ValueError(f"{where} must be a positive number, got {shown(value)}")
    return float(value)


# -- open loop --------------------------------------------------------------------------------


class OpenLoop:
    """Commands without feedback: constant (ncmd,) or (n, ncmd), or a callable ``t -> commands``.

    Parameters
    ----------
    commands : the commands in the order of ``plant.command_names``, or a function of t returning them.
    rate : update rate (Hz); a schedule is sampled at this rate and held.
    """

    def __init__(
        self, commands: np.ndarray | Sequence[float] | Callable[[float], np.ndarray], rate: float = 100.0
    ):
        self.commands = commands if callable(commands) else np.asarray(commands, dtype=float)
        self.rate = _positive("OpenLoop: rate", rate)
        self._shape: tuple[int, int] | None = None

    def reset(self, plant: PlantLike) -> None:
        self._shape = (plant.n, len(plant.command_names))
        if not callable(self.commands):
            self._broadcast(self.commands)

    def _broadcast(self, value: np.ndarray) -> np.ndarray:
        value = np.asarray(value, dtype=float)
        try:
            return np.array(np.broadcast_to(value, self._shape))
        except ValueError:
            raise ValueError(
                f"OpenLoop: commands of shape {value.shape} do not fit {self._shape} (vehicles, commands)"
            ) from None

    def unread(self, axes: Sequence[str]) -> dict[str, str]:
        """The reference axes among ``axes`` this controller ignores, each with why: all of them."""
        return {axis: "an open-loop controller reads no reference" for axis in axes}

    def update(self, t: float, signals: Signals, reference: Reference) -> np.ndarray:
        if self._shape is None:
            raise RuntimeError("OpenLoop: call reset(plant) before update")
        return self._broadcast(self.commands(t) if callable(self.commands) else self.commands)


# -- cascaded PID -----------------------------------------------------------------------------

#: The open-circuit voltage of one full LiPo cell (V, :data:`derive.options.LIPO_OCV` at soc 1): the
#: battery voltage assumed when the signals carry no ``V_batt``.
_FULL_CELL_VOLTAGE = LIPO_OCV[0][1]


class CascadedPID:
    """The generated cascaded PID of the plant's model (:mod:`derive.controllers.cascade`, whose
    docstring states the loops), flown through its numpy module: position, altitude, attitude and yaw
    loops to rotor-speed commands, or duty cycles for DC-motor models.

    ``reset`` sets the generated controller's parameters from ``gains``
    (:func:`derive.controllers.gains.parameters`), the sample time ``1 / rate``, the plant's
    rotor-speed limits (its commands' range; 0 and no top speed for duty-cycle commands) and the ESC
    current limit; ``update`` hands it the signals by name and the reference
    with its ``has_<axis>`` flags. The C loop (:mod:`derive.sim.fast`) calls the same generated C.

    Parameters
    ----------
    gains : the loop gains (:data:`DEFAULT_GAINS`, :data:`TUTORIAL_GAINS`, or your own).
    rate : update rate (Hz); every loop uses dt = 1 / rate.
    current_limit : DC motors only: the ESCs' current limit (A per motor), applied with the measured
        rotor speeds; None for none. A flight from rest needs one: stalled motors draw tens of amperes.
    """

    NAME = "pid"

    def __init__(
        self, gains: PIDGains = DEFAULT_GAINS, rate: float = 500.0, *, current_limit: float | None = None
    ) -> None:
        self.gains = gains
        self.rate = _positive("CascadedPID: rate", rate)
        self.current_limit = current_limit
        self._plant: PlantLike | None = None

    def reset(self, plant: PlantLike) -> None:
        model, n = plant.model, plant.n
        self.system = generated_controller(model, self.NAME)
        self._module = numpy_module(self.system)
        values = dict(zip(self.system.names("k"), self.system.defaults))
        values |= parameters(self.gains)
        values["dt"] = 1.0 / self.rate
        if "current_limit" in values:
            values["current_limit"] = math.inf if self.current_limit is None else float(self.current_limit)
        k = np.tile(np.array([values[name] for name in self.system.names("k")]), (n, 1))
        if not is_throttle(plant.command_names):
            k[:, self.system.index("k", "Omega_low")] = np.maximum(np.asarray(plant.command_low, dtype=float)[:, 0], 0.0)
            k[:, self.system.index("k", "Omega_high")] = np.asarray(plant.command_high, dtype=float)[:, 0]
        self._plant, self._n = plant, n
        self.k = k
        self.z = np.tile(np.array(self.system.initial, dtype=float), (n, 1))

    def unread(self, axes: Sequence[str]) -> dict[str, str]:
        """The reference axes among ``axes`` that :meth:`update` ignores, each with why: the yaw axis
        of the other yaw mode, and ``phi``, ``theta`` while ``X`` or ``Y`` is set (the position loop
        then makes the attitude setpoints)."""
        yaw = "psi" if self.gains.yaw_mode == "angle" else "psi_rate"
        reads = ("X", "Y", "Z", "phi", "theta", yaw)
        why = {}
        for axis in axes:
            if axis not in reads:
                why[axis] = (
                    f"this PID controller reads {', '.join(reads)} (yaw_mode = {shown(self.gains.yaw_mode)})"
                )
            elif axis in ("phi", "theta") and ("X" in axes or "Y" in axes):
                why[axis] = "the position loop sets the attitude while X or Y is given; give one or the other"
        return why

    def update(self, t: float, signals: Signals, reference: Reference) -> np.ndarray:
        if self._plant is None:
            raise RuntimeError("CascadedPID: call reset(plant) before update")
        w = controller_inputs(self.system, signals, reference, self._n)
        z_next, command = self._module.step(self.z.T, w, self.k.T, self._plant.params.T)
        self.z = np.column_stack(z_next)
        return np.column_stack(command)


def controller_inputs(system, signals: Signals, reference: Reference, n: int) -> np.ndarray:
    """A generated controller's inputs w (NW, n): the signals by name, each reference axis
    ``<axis>_ref`` (0 where not given) and its flag ``has_<axis>``."""
    rows = []
    for name in system.names("w"):
        kind, key = input_source(name)
        if kind == "flag":
            rows.append(np.full(n, 1.0 if key in reference else 0.0))
        elif kind == "reference":
            rows.append(_column(reference, key, n) if key in reference else np.zeros(n))
        elif key in signals:
            rows.append(_column(signals, key, n))
        else:
            raise KeyError(f"{system.prefix}: the signals have no {key!r}")
    return np.array(rows)


# -- LQR about hover --------------------------------------------------------------------------

_POSITION = ("X", "Y", "Z")
_VELOCITY = ("X_dot", "Y_dot", "Z_dot")
_EULER = ("phi", "theta", "psi")
_QUATERNION = ("qw", "qx", "qy", "qz")
_RATES = ("p", "q", "r", "phi_dot", "theta_dot", "psi_dot")
_ROTATION_VECTOR = ROTATION_VECTOR


def _quat_left(q: np.ndarray) -> np.ndarray:
    """The matrix L(q) with ``q (x) a = L(q) a`` (Hamilton product, scalar first)."""
    w, x, y, z = q
    return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


@dataclass(frozen=True, eq=False)
class ErrorState:
    """Reduced error coordinates of a model's state, and the linear maps between the two tangents.

    The reduced coordinates are the full state minus its reference, except: a unit quaternion's
    four components become the three of the attitude error ``2 vec(q_ref^-1 (x) q)`` (body frame;
    a rotation vector to first order), and the states of :data:`DROPPED_STATES` are left out. The
    13-state quaternion linearization has an uncontrollable direction (the quaternion's norm), so
    an LQR needs this reduction.

    Attributes
    ----------
    model : the model's name.
    state_names : the full state, in model order.
    names : the reduced coordinates: the state order, ``rot_x, rot_y, rot_z`` in place of
        ``qw..qz``, dropped states omitted.
    x0 : the full state the maps are taken at (its quaternion matters).
    E : (nx, nr), the full tangent from the reduced one, ``dx = E dz``.
    T : (nr, nx), the reduced from the full tangent, ``dz = T dx``; ``T E = I``.
    """

    model: str
    state_names: tuple[str, ...]
    names: tuple[str, ...]
    x0: np.ndarray
    E: np.ndarray
    T: np.ndarray

    def reduce(self, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The reduced pair ``(T A E, T B)`` of a full linearization."""
        return self.T @ A @ self.E, self.T @ B


def error_state(model: Model, x0: Sequence[float] | None = None) -> ErrorState:
    """The reduced error coordinates of ``model`` about ``x0`` (default: level, heading 0).

    For Euler-angle models the reduced state is the full state minus the reference (``E = T = I``,
    dropped states aside). For quaternion models, about ``q0``: ``q = q0 (x) [1, dtheta / 2]`` to first
    order, so ``dq = L(q0)[:, 1:] dtheta / 2`` (E) and ``dtheta = 2 L(q0*)[1:, :] dq`` (T); their
    product is ``[L(q0*) L(q0)]`` without its first row and column, the identity for a unit q0.
    """
    names = model.state_names
    x0 = np.zeros(model.nx) if x0 is None else np.asarray(x0, dtype=float)
    has_quat = set(_QUATERNION) <= set(names)
    if x0.shape != (model.nx,):
        raise ValueError(f"{model.name}: x0 has shape {x0.shape}, expected ({model.nx},)")
    reduced = list(reduced_names(model))  # the generated LQR's coordinates (derive.controllers.lqr)
    E = np.zeros((model.nx, len(reduced)))
    T = np.zeros((len(reduced), model.nx))
    for k, name in enumerate(reduced):
        if name not in _ROTATION_VECTOR:
            E[names.index(name), k] = T[k, names.index(name)] = 1.0
    if has_quat:
        quat = [names.index(n) for n in _QUATERNION]
        rot = [reduced.index(n) for n in _ROTATION_VECTOR]
        q0 = x0[quat] if np.any(x0[quat]) else np.array([1.0, 0.0, 0.0, 0.0])
        q0 = q0 / np.linalg.norm(q0)
        x0 = x0.copy()
        x0[quat] = q0
        E[np.ix_(quat, rot)] = 0.5 * _quat_left(q0)[:, 1:]
        T[np.ix_(rot, quat)] = 2.0 * _quat_left(q0 * np.array([1.0, -1.0, -1.0, -1.0]))[1:, :]
    return ErrorState(model.name, names, tuple(reduced), x0, E, T)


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
    derive.analysis.TrimError
        When Newton's method does not converge or the hover is not steady.
    """
    p = np.asarray(p, dtype=float)
    commands = _command_indices(model)
    speeds_are_inputs = model.rotor_speeds.free_symbols <= set(model.u) and model.nu == model.nrotors == 4
    if speeds_are_inputs:
        op = analysis.hover(model, p)
        return op.x, op.u
    names = model.state_names
    mechanics = set(_POSITION + _VELOCITY + _EULER + _QUATERNION + _RATES)
    extra = [i for i, name in enumerate(names) if name not in mechanics and name not in DROPPED_STATES]
    rows = [model.index("Z_dot")] + [model.index(n) for n in model.rate_names] + extra
    if len(rows) != len(extra) + len(commands):
        raise ValueError(
            f"{model.name}: hover needs as many commands as constraints: {len(commands)} commands for "
            f"{len(rows) - len(extra)} accelerations"
        )
    z = ca.SX.sym("z", len(extra) + len(commands))
    base = _hover_state(model, soc)
    x = ca.vertcat(*(z[extra.index(i)] if i in extra else base[i] for i in range(model.nx)))
    u = ca.vertcat(*(z[len(extra) + commands.index(j)] if j in commands else 0.0 for j in range(model.nu)))
    fns = casadi_backend.functions(model, compiled=False)
    residual = fns["f"](x, u, ca.DM(p))[rows]
    # abstol 1e-9: a DC motor's row is its torque balance over Jr, terms of 1e4 rad/s^2 on the
    # tutorial's motors, whose rounding alone is near 1e-12; 1e-9 is 1e-13 of them.
    solver = ca.rootfinder(
        f"{model.name}_hover", "newton", {"x": z, "g": residual}, {"abstol": 1e-9, "max_iter": 50}
    )
    guess = _hover_guess(model, p, base, extra, commands)
    try:
        solution = np.asarray(solver(guess, []).full()).ravel()
    except RuntimeError:
        raise analysis.TrimError(f"{model.name}: no hover found: Newton's method did not converge") from None
    x0, u0 = base.copy(), np.zeros(model.nu)
    x0[extra], u0[commands] = solution[: len(extra)], solution[len(extra) :]
    xdot = np.asarray(fns["f"](x0, u0, p).full()).ravel()
    steady = [i for i, name in enumerate(names) if name not in DROPPED_STATES]
    if not np.all(np.abs(xdot[steady]) <= 1e-9 * np.maximum(1.0, np.abs(x0[steady]))):
        raise analysis.TrimError(f"{model.name}: the hover found is not steady: f = {xdot}")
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
    squares = parameter_matrix(model, "allocation", p)[0] @ np.array([values["m"] * values["g"], 0.0, 0.0, 0.0])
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


@dataclass(frozen=True, eq=False)
class ReducedLinearization:
    """A model's hover linearization in reduced error coordinates, commands only (no wind).

    Attributes
    ----------
    error_state : the coordinates (names, E, T).
    x0, u0 : the hover point (full state, all inputs).
    command_names : the inputs kept (the columns of B).
    A, B : the reduced continuous pair ``T A E``, ``T B``.
    dt, Ad, Bd : the zero-order-hold pair at sample time dt (None without dt).
    full : the full linearization (all states and inputs).
    """

    error_state: ErrorState
    x0: np.ndarray
    u0: np.ndarray
    command_names: tuple[str, ...]
    A: np.ndarray
    B: np.ndarray
    dt: float | None
    Ad: np.ndarray | None
    Bd: np.ndarray | None
    full: analysis.Linearization

    @property
    def names(self) -> tuple[str, ...]:
        return self.error_state.names

    @property
    def commands(self) -> np.ndarray:
        """The hover commands (ncmd,)."""
        return self.u0[[self.full.input_names.index(n) for n in self.command_names]]


def reduced_linearization(
    model: Model, p: Sequence[float], dt: float | None = None, soc: float = 1.0
) -> ReducedLinearization:
    """Linearize ``model`` at :func:`hover_point` and reduce it with :func:`error_state`.

    Parameters
    ----------
    model, p : the model and its parameter values.
    dt : sample time (s) of the zero-order-hold pair (:func:`derive.analysis.zero_order_hold`), or None.
    soc : state of charge of the hover (DC-motor models).
    """
    x0, u0 = hover_point(model, p, soc)
    full = analysis.linearize(model, x0, u0, p)
    es = error_state(model, x0)
    A, B = es.reduce(full.A, full.B[:, _command_indices(model)])
    Ad, Bd = analysis.zero_order_hold(A, B, dt) if dt is not None else (None, None)
    return ReducedLinearization(es, x0, u0, command_names(model), A, B, dt, Ad, Bd, full)


#: Bryson's rule ``Q = diag(1 / x_max^2)``, ``R = diag(1 / u_max^2)`` with these largest acceptable
#: deviations: position 0.1 m, attitude 0.1 rad (Euler angles or the rotation vector), velocity 1 m/s,
#: body (or Euler) rates 1 rad/s; rotor-speed states ("rotor") and commands ("command") a fraction of
#: their hover value (0.2: 45 rad/s on OS4). Other states (motor currents) take 1 in their own unit.
BRYSON_SCALES = {"position": 0.1, "attitude": 0.1, "velocity": 1.0, "rate": 1.0, "rotor": 0.2, "command": 0.2}


def _scale_kind(name: str) -> str | None:
    if name in _POSITION:
        return "position"
    if name in _EULER + _ROTATION_VECTOR:
        return "attitude"
    if name in _VELOCITY:
        return "velocity"
    if name in _RATES:
        return "rate"
    if name.startswith("Omega") and name[5:].isdigit():
        return "rotor"
    return None


def bryson(
    reduced: ReducedLinearization, scales: Mapping[str, float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Bryson's-rule weights (Q, R) of a reduced linearization; ``scales`` overrides :data:`BRYSON_SCALES`."""
    chosen = dict(BRYSON_SCALES)
    for key, value in (scales or {}).items():
        if key not in BRYSON_SCALES:
            raise ValueError(f"bryson: unknown scale {key!r}; the scales are {', '.join(BRYSON_SCALES)}")
        chosen[key] = _positive(f"bryson: scale {key!r}", value)
    x0 = reduced.error_state.T @ reduced.x0  # trim values in reduced order (rotor speeds)
    state = []
    for name, trim in zip(reduced.names, x0):
        kind = _scale_kind(name)
        scale = 1.0 if kind is None else chosen[kind]
        state.append(scale * abs(trim) if kind == "rotor" else scale)
    command = chosen["command"] * np.abs(reduced.commands)
    if np.any(command == 0):
        raise ValueError(f"{reduced.full.model}: a hover command is 0, so Bryson's rule has no input scale")
    return np.diag(1.0 / np.square(state)), np.diag(1.0 / np.square(command))


@dataclass(frozen=True, eq=False)
class LQRDesign:
    """A discrete LQR ``u = u0 - K e`` on a reduced hover linearization.

    Attributes
    ----------
    reduced : the plant (:func:`reduced_linearization` at dt = 1 / rate).
    K : (ncmd, nr) gain.
    Q, R : the weights used.
    eigenvalues : of the closed loop ``Ad - Bd K`` (inside the unit circle when stable).
    """

    reduced: ReducedLinearization
    K: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    eigenvalues: np.ndarray

    @property
    def spectral_radius(self) -> float:
        """The largest closed-loop eigenvalue magnitude (< 1: stable)."""
        return float(np.max(np.abs(self.eigenvalues)))


def lqr_design(
    model: Model,
    p: Sequence[float],
    rate: float,
    Q: np.ndarray | None = None,
    R: np.ndarray | None = None,
    *,
    scales: Mapping[str, float] | None = None,
    soc: float = 1.0,
) -> LQRDesign:
    """A discrete LQR (``control.dlqr``) for the ZOH pair at ``rate`` (Hz) of the reduced hover linearization.

    Q and R default to Bryson's rule (:func:`bryson`, :data:`BRYSON_SCALES`). Needs python-control
    (a runtime dependency of the package, in pyproject.toml's dependencies; imported here, on first use).
    """
    import control

    reduced = reduced_linearization(model, p, 1.0 / _positive("lqr_design: rate", rate), soc)
    default_Q, default_R = bryson(reduced, scales)
    Q = default_Q if Q is None else np.atleast_2d(np.asarray(Q, dtype=float))
    R = default_R if R is None else np.atleast_2d(np.asarray(R, dtype=float))
    nr, ncmd = reduced.Bd.shape
    if Q.shape != (nr, nr) or R.shape != (ncmd, ncmd):
        raise ValueError(
            f"{model.name}: Q must be {nr} x {nr} (states {', '.join(reduced.names)}) and R {ncmd} x {ncmd} "
            f"(commands {', '.join(reduced.command_names)}); got {Q.shape} and {R.shape}"
        )
    K, _, _ = control.dlqr(reduced.Ad, reduced.Bd, Q, R)
    K = np.asarray(K)
    return LQRDesign(reduced, K, Q, R, np.linalg.eigvals(reduced.Ad - reduced.Bd @ K))


class LQR:
    """Discrete LQR about hover, ``u = u0 - K e``, clipped to the command limits.

    ``reset`` designs for ``plant.model`` with the first vehicle's parameters (:func:`lqr_design`);
    every vehicle shares K, but each gets its own hover commands where they have a closed form
    (rotor-speed commands: ``sqrt(allocate(m g, 0, 0, 0))``). The law itself is the generated LQR
    (:mod:`derive.controllers.lqr`, flown through its numpy module here and its C in the C loop):
    the reduced error of the state signals against the hover state with the reference's position
    ``X``, ``Y``, ``Z`` and heading ``psi`` where given; attitude references are not used (LQR
    regulates the whole state to hover).

    DC-motor models are designed on the duty cycles directly (the throttle is the input of their
    linearization, with the rotor speeds as states) at ``soc``; the duty is then scaled by
    ``V0 / V_batt`` (design voltage over measured voltage) so that the motor voltage ``D V`` stays
    as designed while the battery discharges (PX4 scales its thrust likewise, MC_BAT_SCALE_EN).

    Parameters
    ----------
    rate : update rate (Hz), also the design's sample rate.
    Q, R : weights, default Bryson's rule with ``scales`` (:data:`BRYSON_SCALES`).
    soc : the state of charge the DC-motor design assumes.
    """

    NAME = "lqr"

    def __init__(
        self,
        rate: float = 500.0,
        Q: np.ndarray | None = None,
        R: np.ndarray | None = None,
        *,
        scales: Mapping[str, float] | None = None,
        soc: float = 1.0,
    ) -> None:
        self.rate = _positive("LQR: rate", rate)
        self.Q, self.R, self.scales, self.soc = Q, R, scales, soc
        self.design: LQRDesign | None = None

    def unread(self, axes: Sequence[str]) -> dict[str, str]:
        """The reference axes among ``axes`` that :meth:`update` ignores: all but X, Y, Z and psi."""
        return {a: "the LQR controller reads X, Y, Z, psi" for a in axes if a not in (*_POSITION, "psi")}

    def reset(self, plant: PlantLike) -> None:
        model = plant.model
        if tuple(plant.command_names) != command_names(model):
            raise ValueError(
                f"LQR: the plant's commands {plant.command_names} are not those of {model.name}, "
                f"{command_names(model)}"
            )
        self.design = lqr_design(
            model, plant.params[0], self.rate, self.Q, self.R, scales=self.scales, soc=self.soc
        )
        reduced = self.design.reduced
        n = plant.n
        self._n, self._model, self._plant_params = n, model, plant.params
        self._reference = np.tile(reduced.x0, (n, 1))
        self._u0 = np.tile(reduced.commands, (n, 1))
        self._low, self._high = (
            np.asarray(plant.command_low, dtype=float),
            np.asarray(plant.command_high, dtype=float),
        )
        self._voltage = None
        if is_throttle(plant.command_names):
            if "V_batt" in model.output_names:
                fns = casadi_backend.functions(model, compiled=False)
                y = np.asarray(fns["h"](reduced.x0, reduced.u0, plant.params[0]).full()).ravel()
                self._voltage = float(y[model.output_names.index("V_batt")])
        elif model.rotor_commands is not None:  # each vehicle's own hover speeds
            U = np.zeros((n, 4))
            U[:, 0] = plant.param("m") * plant.param("g")
            speeds = np.sqrt(np.maximum(np.asarray(plant.allocate(U), dtype=float), 0.0))
            self._u0 = speeds
            rotor = [
                model.state_names.index(f"Omega{k}")
                for k in range(1, model.nrotors + 1)
                if f"Omega{k}" in model.state_names
            ]
            if len(rotor) == model.nrotors:
                self._reference[:, rotor] = speeds

        self._fill_parameters(plant)

    def _fill_parameters(self, plant: PlantLike) -> None:
        """The generated LQR's parameters per vehicle (n, NK): the design's K on the reduced error's
        coordinates, the hover commands and state, the command limits, the design voltage."""
        model, n = plant.model, plant.n
        self.system = generated_controller(model, self.NAME)
        self._module = numpy_module(self.system)
        names = self.system.names("k")
        coordinates = self.design.reduced.names
        k = np.tile(np.array(self.system.defaults, dtype=float), (n, 1))
        column = {name: i for i, name in enumerate(names)}
        for c, command in enumerate(plant.command_names):
            for e, coordinate in enumerate(coordinates):
                k[:, column[f"K_{command}_{coordinate}"]] = self.design.K[c, e]
            k[:, column[f"u0_{command}"]] = self._u0[:, c]
            k[:, column[f"low_{command}"]] = self._low[:, c]
            k[:, column[f"high_{command}"]] = self._high[:, c]
        for i, state in enumerate(model.state_names):
            k[:, column[f"ref_{state}"]] = self._reference[:, i]
        if "V0" in column:
            k[:, column["V0"]] = 0.0 if self._voltage is None else self._voltage
        self.k = k

    def update(self, t: float, signals: Signals, reference: Reference) -> np.ndarray:
        if self.design is None:
            raise RuntimeError("LQR: call reset(plant) before update")
        w = controller_inputs(self.system, signals, reference, self._n)
        _, command = self._module.step((), w, self.k.T, self._plant_params.T)
        return np.column_stack(command)


# -- configuration ----------------------------------------------------------------------------

_CONFIG_KEYS = {
    "pid": ("type", "rate", "preset", "gains", "current_limit"),
    "lqr": ("type", "rate", "Q", "R", "scales", "soc"),
    "open_loop": ("type", "rate", "commands"),
}


def _gains_from_config(preset: PIDGains, table: object) -> PIDGains:
    if not isinstance(table, Mapping):
        raise ValueError(f"controller.gains: expected a table, got {shown(table)}")  # noqa: TRY004
    loops, settings = (
        PIDGains.loop_names(),
        [f.name for f in fields(PIDGains) if f.name not in PIDGains.loop_names()],
    )
    changes: dict[str, object] = {}
    for key, value in table.items():
        where = f"controller.gains.{key}"
        if key in loops:
            if not isinstance(value, Mapping):
                raise ValueError(f"{where}: expected a table like {{ kp = 1.0, ki = 0.1 }}, got {shown(value)}")
            allowed = [f.name for f in fields(Loop)]
            unknown = [k for k in value if k not in allowed]
            if unknown:
                raise ValueError(
                    f"{where}: unknown key(s) {', '.join(map(shown, unknown))}{did_you_mean(unknown[0], allowed)}; "
                    f"a loop has {', '.join(allowed)}"
                )
            try:
                changes[key] = replace(getattr(preset, key), **value)
            except ValueError as exc:
                raise ValueError(f"{where}: {exc}") from None
        elif key in settings:
            changes[key] = value
        else:
            raise ValueError(
                f"{where}: unknown key{did_you_mean(key, [*loops, *settings])}; the loops are {', '.join(loops)} "
                f"and the settings {', '.join(settings)}"
            )
    try:
        return replace(preset, **changes)
    except ValueError as exc:
        raise ValueError(f"controller.gains: {exc}") from None


def from_config(cfg: Mapping[str, object]) -> Controller:
    """A controller from a ``[controller]`` table (parsed TOML)::

        [controller]
        type = "pid"            # "pid", "lqr" or "open_loop"
        rate = 500              # Hz
        preset = "tutorial"     # pid: "default" (OS4) or "tutorial"
        current_limit = 20      # pid, DC motors: the ESCs' current limit (A), optional
        [controller.gains]      # pid: overrides of the preset, per loop or setting
        altitude = { kp = 6.0, ki = 1.0 }
        attitude_mode = "angle"

    ``type = "lqr"`` takes ``scales`` (a table over :data:`BRYSON_SCALES`), ``Q`` and ``R`` (the
    diagonals, as lists) and ``soc``; ``type = "open_loop"`` takes ``commands`` (a list, one per command).

    Raises
    ------
    ValueError
        Naming ``controller.<key>`` and the problem: a missing or unknown type, an unknown key, a
        rate that is not a positive number, an unknown preset, loop or loop key, a bad gain or mode.
    """
    kind = table_type(cfg, "controller", _CONFIG_KEYS, "controller")
    unknown = [k for k in cfg if k not in _CONFIG_KEYS[kind]]
    if unknown:
        raise ValueError(
            f"controller: unknown key(s) {', '.join(map(shown, unknown))}{did_you_mean(unknown[0], _CONFIG_KEYS[kind])} for type {shown(kind)}; "
            f"its keys are {', '.join(_CONFIG_KEYS[kind])}"
        )
    rate = _positive("controller.rate", cfg.get("rate", 500.0))
    if kind == "pid":
        preset = cfg.get("preset", "default")
        if preset not in PRESETS:
            raise ValueError(
                f"controller.preset: unknown preset {shown(preset)}{did_you_mean(preset, PRESETS)}; choose one of {', '.join(PRESETS)}"
            )
        gains = _gains_from_config(PRESETS[preset], cfg.get("gains", {}))
        limit = cfg.get("current_limit")
        limit = None if limit is None else _positive("controller.current_limit", limit)
        return CascadedPID(gains, rate, current_limit=limit)
    if kind == "lqr":
        weights = {}
        for key in ("Q", "R"):
            if key in cfg:
                values = cfg[key]
                if not isinstance(values, Sequence) or not values or isinstance(values, str):
                    raise ValueError(
                        f"controller.{key}: expected the diagonal as a list of numbers, got {shown(values)}"
                    )
                weights[key] = np.diag([_positive(f"controller.{key}[{k}]", v) for k, v in enumerate(values)])
        scales = cfg.get("scales")
        if scales is not None:
            if not isinstance(scales, Mapping):
                raise ValueError(
                    f"controller.scales: expected a table over {', '.join(BRYSON_SCALES)}, got {shown(scales)}"
                )
            for key, value in scales.items():
                if key not in BRYSON_SCALES:
                    raise ValueError(
                        f"controller.scales: unknown scale {shown(key)}; the scales are {', '.join(BRYSON_SCALES)}"
                    )
                _positive(f"controller.scales.{key}", value)
        soc = _positive("controller.soc", cfg.get("soc", 1.0))
        return LQR(rate, weights.get("Q"), weights.get("R"), scales=scales, soc=soc)
    if "commands" not in cfg:
        raise ValueError(
            "controller: an open_loop controller needs the key 'commands' (a list, one per command)"
        )
    commands = cfg["commands"]
    if isinstance(commands, str) or not isinstance(commands, Sequence):
        raise ValueError(f"controller.commands: expected a list of numbers, got {shown(commands)}")  # noqa: TRY004
    for k, value in enumerate(commands):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"controller.commands[{k}]: expected a finite number, got {shown(value)}")
    return OpenLoop(commands, rate)
