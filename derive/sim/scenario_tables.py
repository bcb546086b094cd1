"""The tables of a scenario file, each checked and turned into what a flight needs: the model, the
airframe and its overrides, the initial state, the rates, the limits and the rotor failures
(:mod:`derive.sim.scenario` holds the file as a whole). Every problem is a :class:`ScenarioError`
naming the file and the key."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from derive import analysis, catalog
from derive.airframes import Airframe, AirframeError, builtin_airframe, load_airframe, parse_entry
from derive.controllers.cascade import command_names, is_throttle
from derive.model import Model
from derive.params import OPTION_SECTIONS, PARAMS
from derive.sim.errors import ScenarioError
from derive.sim.events import failure_times
from derive.wording import did_you_mean, shown

__all__ = [
    "FAILURE", "LIMITS", "RATES", "TOP_LEVEL", "airframe", "failures", "initial", "limits", "model", "number", "params",
    "rates",
]  # fmt: skip

TOP_LEVEL = (
    "description", "model", "options", "airframe", "duration", "seed", "overrides", "rates", "initial",
    "limits", "controller", "reference", "wind", "sensors", "failures", "estimator",
)  # fmt: skip
RATES = ("plant", "control", "record")
#: The keys of a rotor failure (``[[failures]]``).
FAILURE = ("rotor", "time")
LIMITS = ("ground", "wrap", "rotor_speed")
_PARAMETERS = {p.name: p for p in PARAMS} | {p.name: p for ps in OPTION_SECTIONS.values() for p in ps}



def number(origin: str, key: str, value: object, *, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{origin}: {key} must be a finite number, got {shown(value)}")
    if positive and value <= 0:
        raise ScenarioError(f"{origin}: {key} must be positive, got {shown(value)}")
    return float(value)


def _table(origin: str, data: Mapping, key: str, allowed: tuple[str, ...] | None = None) -> dict:
    table = data.get(key, {})
    if not isinstance(table, dict):
        raise ScenarioError(f"{origin}: [{key}] must be a table, got {type(table).__name__}")
    if allowed is not None:
        unknown = sorted(set(table) - set(allowed))
        if unknown:
            raise ScenarioError(
                f"{origin}: {key}.{unknown[0]}: unknown key{did_you_mean(unknown[0], allowed)}; "
                f"[{key}] takes {', '.join(allowed)}"
            )
    return table


def model(origin: str, data: Mapping, folder: Path | None = None) -> Model:
    """The scenario's model: a built-in one by name, or ``<variant>_<geometry>`` of the scenario's
    airframe's own rotor geometry (:func:`derive.catalog.model_for`)."""
    if "model" not in data:
        raise ScenarioError(f"{origin}: missing key 'model' (one of {', '.join(catalog.ALL_MODELS)})")
    name, chosen = data["model"], data.get("options", [])
    if not isinstance(name, str):
        raise ScenarioError(f"{origin}: model must be a model name (a string), got {shown(name)}")
    if not isinstance(chosen, list) or not all(isinstance(o, str) for o in chosen):
        raise ScenarioError(f"{origin}: options must be a list of option names, got {shown(chosen)}")
    frame = _named_airframe(origin, data["airframe"], folder) if "airframe" in data and folder is not None else None
    own = frame is not None and frame.geometry is not None and name.endswith(f"_{frame.geometry.name}")
    if chosen and not own:
        try:
            catalog.check_options(name, chosen)
        except ValueError as exc:
            message = exc.args[0]
            raise ScenarioError(f"{origin}: {message}" if message.startswith("options ") else f"{origin}: options: {message}") from None
    try:
        return catalog.model_for(name, frame, tuple(chosen))
    except (ValueError, KeyError) as exc:
        raise ScenarioError(f"{origin}: model: {exc.args[0]}") from None


def airframe(origin: str, data: Mapping, model: Model, folder: Path) -> Airframe:
    return _named_airframe(origin, data.get("airframe", catalog.default_airframe(model)), folder)


def _named_airframe(origin: str, name: object, folder: Path) -> Airframe:
    if not isinstance(name, str):
        raise ScenarioError(f"{origin}: airframe must be a built-in airframe's name or a file, got {shown(name)}")
    try:
        if name.endswith(".toml"):
            return load_airframe(folder / name)
        return builtin_airframe(name)
    except (AirframeError, ValueError, KeyError) as exc:
        raise ScenarioError(f"{origin}: airframe: {exc.args[0]}") from None


def params(origin: str, data: Mapping, model: Model, frame: Airframe) -> np.ndarray:
    try:
        values = dict(zip(model.param_names, frame.values_for(model.params), strict=True))
    except AirframeError as exc:
        raise ScenarioError(f"{origin}: airframe: {exc.args[0]}") from None
    for key, entry in _table(origin, data, "overrides").items():
        if key not in values:
            raise ScenarioError(
                f"{origin}: overrides.{key}: {model.name} has no such parameter{did_you_mean(key, values)} "
                f"(its parameters are {', '.join(values)})"
            )
        try:
            values[key], _ = parse_entry(f"{origin}: overrides.{key}", _PARAMETERS[key], entry)
        except AirframeError as exc:
            raise ScenarioError(exc.args[0]) from None
    return np.array([values[n] for n in model.param_names])


def initial(origin: str, data: Mapping, model: Model, params: np.ndarray) -> np.ndarray:
    table = _table(origin, data, "initial")
    x = np.zeros(model.nx)
    names = model.state_names
    quaternion = "qw" in names
    if quaternion:
        x[model.index("qw")] = 1.0
    if "soc" in names:
        x[model.index("soc")] = 1.0
    angles = {}
    for key, value in table.items():
        if key == "rotors":
            rotors = [n for n in names if n.startswith("Omega")]
            if not rotors:
                raise ScenarioError(
                    f"{origin}: initial.rotors: {model.name} has no rotor states (its rotor speeds are inputs); "
                    "rotors = \"hover\" applies to models with motor states (the options lag or dc)"
                )
            if value != "hover":
                raise ScenarioError(
                    f"{origin}: initial.rotors: only \"hover\" is known (the rotors at the hover speed), "
                    f"got {shown(value)}; or set each of {', '.join(rotors)}"
                )
            hover, _ = analysis.hover_point(model, params)  # each rotor at its speed of the hover
            x[[model.index(n) for n in rotors]] = hover[[model.index(n) for n in rotors]]
        elif quaternion and key in ("phi", "theta", "psi"):
            angles[key] = number(origin, f"initial.{key}", value, positive=False)
        elif key in names:
            x[model.index(key)] = number(origin, f"initial.{key}", value, positive=False)
        else:
            raise ScenarioError(
                f"{origin}: initial.{key}: {model.name} has no such state{did_you_mean(key, names)} "
                f"(its states are {', '.join(names)})"
            )
    if angles:
        if any(k in table for k in ("qw", "qx", "qy", "qz")):
            raise ScenarioError(f"{origin}: initial: give the attitude as phi, theta, psi or as qw..qz, not both")
        half = {k: angles.get(k, 0.0) / 2 for k in ("phi", "theta", "psi")}
        cr, sr = math.cos(half["phi"]), math.sin(half["phi"])
        cp, sp_ = math.cos(half["theta"]), math.sin(half["theta"])
        cy, sy = math.cos(half["psi"]), math.sin(half["psi"])
        q = (cr * cp * cy + sr * sp_ * sy, sr * cp * cy - cr * sp_ * sy, cr * sp_ * cy + sr * cp * sy,
             cr * cp * sy - sr * sp_ * cy)  # fmt: skip
        x[[model.index(n) for n in ("qw", "qx", "qy", "qz")]] = q
    elif quaternion:
        q = x[[model.index(n) for n in ("qw", "qx", "qy", "qz")]]
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > 1e-6:
            raise ScenarioError(f"{origin}: initial: the quaternion qw..qz must have unit length, has {norm:.6g}")
    return x


def rates(origin: str, data: Mapping) -> tuple[float, float, float]:
    table = _table(origin, data, "rates", RATES)
    plant = number(origin, "rates.plant", table.get("plant", 1000.0))
    control_rate = number(origin, "rates.control", table.get("control", plant))
    record = number(origin, "rates.record", table.get("record", min(control_rate, 100.0)))
    for key, fast, slow in (("rates.control", plant, control_rate), ("rates.record", control_rate, record)):
        ratio = fast / slow
        if slow > fast or abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise ScenarioError(f"{origin}: {key}: {slow:g} Hz must divide {fast:g} Hz (a whole number of steps)")
    return plant, control_rate, record


def limits(origin: str, data: Mapping, model: Model, frame: Airframe) -> tuple[bool, tuple[str, ...], tuple | None]:
    table = _table(origin, data, "limits", LIMITS)
    ground = table.get("ground", True)
    if not isinstance(ground, bool):
        raise ScenarioError(f"{origin}: limits.ground must be true or false, got {shown(ground)}")
    wrap = table.get("wrap", ["phi", "theta", "psi"])
    if not isinstance(wrap, list) or any(a not in ("phi", "theta", "psi") for a in wrap):
        raise ScenarioError(f"{origin}: limits.wrap must list Euler angles among phi, theta, psi, got {shown(wrap)}")
    limits = table.get("rotor_speed")
    own = "Omega_max" in model.param_names or is_throttle(command_names(model))
    if limits is not None and own:
        raise ScenarioError(
            f"{origin}: limits.rotor_speed: {model.name} takes its limits from its motors (the parameters "
            "Omega_min and Omega_max, or duty cycles in [0, 1]); set those in [overrides] instead"
        )
    if limits is None:
        try:
            limits = (frame["Omega_min"], frame["Omega_max"])
        except KeyError:
            limits = None
    else:
        if not (isinstance(limits, list) and len(limits) == 2):
            raise ScenarioError(f"{origin}: limits.rotor_speed must be [low, high] in rad/s, got {shown(limits)}")
        low, high = (number(origin, "limits.rotor_speed", v, positive=False) for v in limits)
        if not 0 <= low < high:
            raise ScenarioError(f"{origin}: limits.rotor_speed: need 0 <= low < high (rad/s), got {shown(limits)}")
        limits = (low, high)
    return ground, tuple(wrap), limits


def failures(origin: str, data: Mapping, model: Model, params: np.ndarray) -> np.ndarray | None:
    """``[[failures]]`` (a table, or a list of tables): each rotor's failure time, (nrotors,) in s,
    ``inf`` for a rotor that does not fail (:mod:`derive.sim.events` states what a failure does); None
    without the key. Rotor ``i`` is the model's ``Omega<i>``, 1-based; each rotor fails at most once."""
    if "failures" not in data:
        return None
    given = data["failures"]
    entries = [("failures", given)] if isinstance(given, dict) else None
    if isinstance(given, list) and given and all(isinstance(e, dict) for e in given):
        entries = [(f"failures[{k}]", entry) for k, entry in enumerate(given)]
    if entries is None:
        raise ScenarioError(
            f"{origin}: failures must be a table or a list of tables ([[failures]] with rotor and time), "
            f"got {shown(given)}"
        )
    n = model.nrotors
    times, named = np.full(n, np.inf), {}
    for key, entry in entries:
        unknown = sorted(set(entry) - set(FAILURE))
        if unknown:
            raise ScenarioError(
                f"{origin}: {key}.{unknown[0]}: unknown key{did_you_mean(unknown[0], FAILURE)}; "
                f"a failure takes {', '.join(FAILURE)}"
            )
        missing = [k for k in FAILURE if k not in entry]
        if missing:
            raise ScenarioError(f"{origin}: {key}: missing key {missing[0]!r} (a failure takes {', '.join(FAILURE)})")
        rotor = entry["rotor"]
        if isinstance(rotor, bool) or not isinstance(rotor, int) or not 1 <= rotor <= n:
            raise ScenarioError(
                f"{origin}: {key}.rotor: {shown(rotor)} is not a rotor of {model.name} (its rotors are 1 .. {n}, "
                f"the speeds {', '.join(str(w) for w in model.rotor_speeds)})"
            )
        time = number(origin, f"{key}.time", entry["time"], positive=False)
        if time < 0:
            raise ScenarioError(f"{origin}: {key}.time must be >= 0 s (from the flight's start), got {shown(time)}")
        if rotor in named:
            raise ScenarioError(f"{origin}: {key}.rotor: rotor {rotor} fails twice ({named[rotor]} too); a rotor fails once")
        named[rotor], times[rotor - 1] = key, time
    try:
        failure_times(model, params, times, 1)
    except ValueError as exc:
        raise ScenarioError(f"{origin}: {exc.args[0]}") from None
    return times
