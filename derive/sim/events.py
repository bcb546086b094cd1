"""The simulation's events, declared once: what happens to a state after every plant step.

* The ground at Z = 0 (NED): a step that ends at or below it puts the vehicle on the ground, at rest
  (Z = 0, velocity and angular rates zero, X, Y and the attitude held where the step began: an
  inelastic contact whose friction holds the vehicle); a step that ends above it is flight, so a
  vehicle resting on the ground lifts off once its thrust exceeds its weight. The contact is an
  event, not a force in the model: on the ground the outputs ``h`` (the accelerometer among them)
  are those of the free-flight equations at the held state, so an accelerometer at rest on the
  ground with its motors off reads 0 (free fall), not (0, 0, -g).
* Euler angles wrapped into [-pi, pi) (the companion tutorial wraps phi and theta) by
  :data:`WRAPPED`, the SymPy expression the generated controllers wrap their yaw error with
  (:func:`derive.controllers.system.wrap_angle`), printed into the C driver
  (``templates/c/sim.c.j2``) and evaluated by numpy from the same prepared form, so both round alike.

* Rotor failures (a scenario's ``[[failures]]``, :class:`derive.sim.plant.Plant`'s ``failures``: each
  vehicle's time per rotor, ``inf`` never). From its time on, rotor ``i`` (1-based, the model's
  ``Omega<i>``) produces nothing: it is stopped. The fault sits between the controller and the plant,
  as in a real failure: the controller is not told and keeps commanding, and at every control instant
  ``t_k >= time`` the loops force the rotor's input, after the controller and the command limits, to
  0 and set the rotor's states to 0 (:func:`apply_failures`). Which input and states are the rotor's
  is derived from the model (:func:`rotor_stops`), for any number of rotors:

  - base models (the inputs are the rotor speeds): the input ``Omega<i>`` is 0;
  - a motor lag (``lag``, the ``*_real`` models): the command ``Omega<i>_cmd`` and the speed state
    ``Omega<i>`` are 0: a motor that stops at once, as a seized motor or a propeller that is gone
    (thrust and drag torque vanish at the failure; neither a spin-down nor the reaction of the
    rotor's lost angular momentum on the frame is modelled). The lag clips the command to
    [Omega_min, Omega_max], so a rotor stays stopped only where ``Omega_min = 0`` (both built-in
    airframes); a failure of a vehicle with ``Omega_min > 0`` is refused (:func:`failure_times`);
  - DC motors (``dc``, ``dc_inductance``: the inputs are ESC duty cycles): the duty ``throttle<i>``
    and the speed ``Omega<i>`` are 0, and with the electrical lag the coil current ``i<i>`` too: a
    dead motor, which draws no current from the battery.

  With those at 0 the stopped rotor's state rates are exactly 0, so RK4 keeps the states at 0 between
  control instants, and the rotor's speed (``Model.rotor_speeds``) is 0 throughout. A failure time
  between two control instants acts at the next one (the plant's inputs change only there).

A unit quaternion is not an event here: the generated ``rk4`` renormalizes it after every step by
the rule of :data:`derive.model.QUATERNION_MIN_NORM2`, and nothing scales it a second time.

:func:`event_layout` names the state and input indices the events touch; the C driver's template
(``templates/c/sim.c.j2``: ``sim_events`` after every plant step, ``sim_fail`` at every control step
of the C loop) and the numpy here (:func:`apply_events`: the CasADi backend and the tests;
:func:`apply_failures`: the Python loop) both read it. The battery cut-off, the event that ends a
vehicle's flight, is :mod:`derive.sim.flight`'s.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np
import sympy as sp

from derive.controllers.cascade import command_names, is_throttle
from derive.controllers.system import wrap_angle
from derive.model import Model
from derive.printing import prepared_expression, print_c_expression

__all__ = [
    "GROUND", "WRAPPED", "RotorStop", "apply_events", "apply_failures", "event_layout", "failure_times", "flags_for",
    "rotor_stops", "wrap_c",
]  # fmt: skip

#: Event flags, as in the driver template.
GROUND, WRAP_PHI, WRAP_THETA, WRAP_PSI = 1, 2, 4, 8
_WRAP_FLAGS = {"phi": WRAP_PHI, "theta": WRAP_THETA, "psi": WRAP_PSI}

_ANGLE = sp.Symbol("a", real=True)
#: The wrapped angle ``a - 2 pi floor((a + pi) / (2 pi))`` in ``a``, as both engines evaluate it
#: (constants as floats, CSE's preprocessing: ``a - 6.283185307179586*floor(0.15915494309189535*a + 0.5)``).
WRAPPED = prepared_expression(wrap_angle(_ANGLE))


def wrap_c(argument: str = "a") -> str:
    """:data:`WRAPPED` printed as a double-precision C expression in ``argument``."""
    return print_c_expression(WRAPPED.xreplace({_ANGLE: sp.Symbol(argument, real=True)}), "double")


@cache
def _wrap_numpy():
    return sp.lambdify(_ANGLE, WRAPPED, "numpy")


@dataclass(frozen=True)
class RotorStop:
    """What a failure of one rotor sets to 0 (:func:`rotor_stops`).

    Attributes
    ----------
    input : index of the input forced to 0: the rotor's speed, its speed command or its ESC's duty.
    states : indices of the states set to 0, in order: the rotor's speed where it is a state, and each
        state its rate needs at 0 to stay 0 (a DC motor's coil current); empty where the speed is an input.
    rest : those states' rates once stopped: 0, or expressions of the parameters alone (a motor lag's
        zero command clipped up to Omega_min), which :func:`failure_times` requires to be 0.
    """

    input: int
    states: tuple[int, ...]
    rest: tuple[sp.Expr, ...]


def _rotor_input(model: Model, rotor: int) -> sp.Symbol:
    """The input rotor ``rotor`` (0-based) follows: its commanded speed (``Model.rotor_commands``: the
    speed itself in the base models, the lag's command), else its ESC's duty (the commands of a
    DC-motor model, in rotor order)."""
    if model.rotor_commands is not None:
        command = model.rotor_commands[rotor]
    else:
        names = command_names(model)
        if not (is_throttle(names) and len(names) == model.nrotors):
            raise ValueError(f"{model.name}: no input per rotor (its commands are {', '.join(names)})")
        command = model.u[model.input_index(names[rotor])]
    if command not in set(model.u):
        raise ValueError(f"{model.name}: rotor {rotor + 1}'s command {command} is not one of its inputs")
    return command


@cache
def rotor_stops(model: Model) -> tuple[RotorStop, ...]:
    """Per rotor (rotor ``i`` the model's ``Omega<i>``), what a failure sets to 0, derived from the
    model: its input, and the smallest set of states that holds its speed at 0. Starting from the
    speed (where it is a state), each state whose rate, with the input and the set at 0, still depends
    on it joins the set (a DC motor's current, which drives the speed), until none does.

    Raises
    ------
    ValueError
        When a rotor has no input of its own, its speed is not 0 once stopped, a state is shared by
        two rotors' sets, or a stopped rotor's rates depend on anything but the parameters.
    """
    states = list(model.x)
    owner: dict[sp.Symbol, int] = {}
    stops = []
    for r, speed in enumerate(model.rotor_speeds):
        command = _rotor_input(model, r)
        held = {speed} & set(states)
        while True:
            zero = {s: 0 for s in held} | {command: 0}
            rest = {s: model.rhs[states.index(s)].xreplace(zero) for s in held}
            needed = set().union(*(e.free_symbols for e in rest.values())) & set(states)
            if needed <= held:
                break
            held |= needed
        if speed.xreplace(zero) != 0:
            raise ValueError(f"{model.name}: rotor {r + 1}'s speed {speed} is not 0 with its input {command} at 0")
        for s in held:
            if owner.setdefault(s, r) != r:
                raise ValueError(f"{model.name}: rotors {owner[s] + 1} and {r + 1} both need the state {s} to stop")
        stray = set().union(*(e.free_symbols for e in rest.values())) - set(model.p)
        if stray:
            raise ValueError(f"{model.name}: a stopped rotor {r + 1}'s rates depend on {', '.join(sorted(map(str, stray)))}")
        order = sorted(held, key=states.index)
        stops.append(RotorStop(list(model.u).index(command), tuple(states.index(s) for s in order),
                               tuple(rest[s] for s in order)))  # fmt: skip
    return tuple(stops)


@cache
def _rest_rates(model: Model, rotor: int):
    return sp.lambdify(list(model.p), list(rotor_stops(model)[rotor].rest), "numpy")


def failure_times(model: Model, params: np.ndarray, failures: Sequence[float] | np.ndarray, n: int) -> np.ndarray:
    """Each vehicle's failure time per rotor, checked: (n, nrotors) from ``failures`` ((nrotors,) for
    every vehicle, or (n, nrotors)), in s, ``inf`` never; ``params`` (n, npar) the vehicles' parameters.

    Raises
    ------
    ValueError
        For a wrong shape, a time that is NaN or negative, and a rotor that cannot stay stopped with
        its vehicle's parameters (a motor lag with Omega_min > 0).
    """
    times = np.asarray(failures, dtype=float)
    times = times[None, :] if times.ndim == 1 else times
    if times.ndim != 2 or times.shape[1] != model.nrotors or times.shape[0] not in (1, n):
        raise ValueError(
            f"failures: expected ({n}, {model.nrotors}) or ({model.nrotors},) times (s, inf: never) for the "
            f"rotors of {model.name}, got shape {np.shape(failures)}"
        )
    if np.isnan(times).any() or (times < 0).any():
        raise ValueError(f"failures: each time must be >= 0 s (inf: never), got {float(times[np.isnan(times) | (times < 0)][0])!r}")
    times = np.ascontiguousarray(np.broadcast_to(times, (n, model.nrotors)))
    params = np.broadcast_to(params, (n, model.npar))
    names = model.param_names
    for r, stop in enumerate(rotor_stops(model)):
        for v in np.flatnonzero(np.isfinite(times[:, r])):
            rates = np.asarray(_rest_rates(model, r)(*params[v]), dtype=float)
            for state, rate, rest in zip(stop.states, rates, stop.rest, strict=True):
                if rate != 0:
                    vehicle = f" of vehicle {v}" if n > 1 else ""
                    used = ", ".join(f"{q} = {params[v, names.index(str(q))]:g}" for q in sorted(rest.free_symbols, key=str))
                    raise ValueError(
                        f"failures: rotor {r + 1}{vehicle} cannot stay stopped: with {model.input_names[stop.input]} "
                        f"and its states at 0, the rate of {model.state_names[state]} is {rate:g}, not 0 ({used}; "
                        "a motor lag lifts a zero command to Omega_min: a rotor that can fail needs Omega_min = 0)"
                    )
    return times


def apply_failures(stops: Sequence[RotorStop], failures: np.ndarray, t: float, x: np.ndarray, u: np.ndarray) -> None:
    """The rotor failures in numpy, in place: at the control instant ``t``, each rotor whose time in
    ``failures`` (n, nrotors) has come (``t >= time``) gets its input in ``u`` (n, nu) and its states in
    ``x`` (n, nx) at 0, per vehicle (``stops``: :func:`rotor_stops`). The C loop's ``sim_fail`` does the same."""
    failed = t >= failures
    for r, stop in enumerate(stops):
        down = failed[:, r]
        u[down, stop.input] = 0.0
        for i in stop.states:
            x[down, i] = 0.0


def event_layout(model: Model) -> dict:
    """State and input indices the events touch: Z, the velocities and rates zeroed on the ground, the
    position and attitude held there, the angles wrapped, and per rotor the input and the states a
    failure sets to 0 (:func:`rotor_stops`)."""
    names = model.state_names
    rest = [n for n in ("X_dot", "Y_dot", "Z_dot") if n in names] + list(model.rate_names)
    held = [n for n in ("X", "Y", "phi", "theta", "psi", "qw", "qx", "qy", "qz") if n in names]
    return {
        "z": model.index("Z"),
        "at_rest": [model.index(n) for n in rest],
        "held": [model.index(n) for n in held],
        "angles": [{"flag": n.upper(), "index": model.index(n)} for n in ("phi", "theta", "psi") if n in names],
        "rotors": [{"input": stop.input, "states": list(stop.states)} for stop in _stops_or_none(model)],
    }


def _stops_or_none(model: Model) -> tuple[RotorStop, ...]:
    """:func:`rotor_stops`, or none for a model whose rotors cannot be stopped (its failures are
    refused by :func:`failure_times`, which says why)."""
    try:
        return rotor_stops(model)
    except ValueError:
        return ()


def flags_for(model: Model, ground: bool, wrap: Sequence[str]) -> int:
    """The event bit mask; ``wrap`` names Euler angles (those the model lacks are ignored)."""
    unknown = [a for a in wrap if a not in _WRAP_FLAGS]
    if unknown:
        raise ValueError(f"wrap: unknown angle(s) {unknown}; choose from phi, theta, psi")
    flags = GROUND if ground else 0
    for angle in wrap:
        if angle in model.state_names:
            flags |= _WRAP_FLAGS[angle]
    return flags


def apply_events(model: Model, x: np.ndarray, flags: int, before: np.ndarray | None = None) -> None:
    """The events in numpy, in place on ``x`` (n, nx), ``before`` the state the step began from
    (None: ``x`` itself): what the C driver does, for the CasADi backend and the tests."""
    layout = event_layout(model)
    before = x.copy() if before is None else before
    if flags & GROUND:
        down = x[:, layout["z"]] >= 0.0
        x[down, layout["z"]] = 0.0
        for i in layout["at_rest"]:
            x[down, i] = 0.0
        for i in layout["held"]:
            x[down, i] = before[down, i]
    for angle in layout["angles"]:
        if flags & _WRAP_FLAGS[angle["flag"].lower()]:
            x[:, angle["index"]] = _wrap_numpy()(x[:, angle["index"]])
