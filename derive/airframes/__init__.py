"""Airframe parameter files (TOML) with a unit and a source for every value, and their loader.

A file looks like::

    name = "OS4"
    description = "..."
    [parameters]
    m = { value = 0.650, unit = "kg", source = "Bouabdallah & Siegwart 2007" }
    ...

Every parameter of :data:`derive.physics.PARAMS` must be present, exactly once, with a unit of the
right dimension; values are converted to SI (rad/s for rotor speeds) on loading. Errors name the
file, the key and the problem.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from derive.physics import PARAMS

__all__ = ["AIRFRAMES", "DEFAULT_AIRFRAME", "Airframe", "AirframeError", "builtin_airframe", "load_airframe"]

DEFAULT_AIRFRAME = "os4"
AIRFRAMES = ("os4", "bresciani")

_RPM = 2 * math.pi / 60  # rad/s per rpm
# Units per dimension, each with its factor to the SI unit the model uses (the first entry).
_UNITS: dict[str, dict[str, float]] = {
    "mass": {"kg": 1.0, "g": 1e-3},
    "length": {"m": 1.0, "cm": 1e-2, "mm": 1e-3},
    "moment of inertia": {"kg m^2": 1.0, "g cm^2": 1e-7, "g m^2": 1e-3},
    "thrust coefficient": {"N s^2": 1.0, "N/(rad/s)^2": 1.0, "N/rpm^2": 1.0 / _RPM**2},
    "torque coefficient": {"N m s^2": 1.0, "N m/(rad/s)^2": 1.0, "N m/rpm^2": 1.0 / _RPM**2},
    "air resistance": {"kg/s": 1.0, "N s/m": 1.0},
    "acceleration": {"m/s^2": 1.0},
}
_DIMENSION = {
    "m": "mass", "l": "length", "Ixx": "moment of inertia", "Iyy": "moment of inertia",
    "Izz": "moment of inertia", "Jr": "moment of inertia", "b": "thrust coefficient",
    "d": "torque coefficient", "Ax": "air resistance", "Ay": "air resistance",
    "Az": "air resistance", "g": "acceleration",
}  # fmt: skip
# Zero is physical for these (no rotor gyroscopics, no air resistance); everything else must be > 0.
_MAY_BE_ZERO = {"Jr", "Ax", "Ay", "Az"}
_ENTRY_FIELDS = ("value", "unit", "source")
_TOP_LEVEL = ("name", "description", "parameters")


class AirframeError(ValueError):
    """A parameter file that cannot be used; the message names the file, key and problem."""


@dataclass(frozen=True)
class Airframe:
    """A validated parameter set in SI units, ordered like :data:`derive.physics.PARAMS`."""

    name: str
    description: str
    values: tuple[float, ...]
    sources: tuple[str, ...]

    def __getitem__(self, key: str) -> float:
        return self.values[[q.name for q in PARAMS].index(key)]

    def as_dict(self) -> dict[str, float]:
        return {q.name: v for q, v in zip(PARAMS, self.values)}

    def hover_speed(self) -> float:
        """Rotor speed (rad/s) at which four rotors carry the weight: sqrt(m g / (4 b))."""
        return math.sqrt(self["m"] * self["g"] / (4 * self["b"]))


def _dimension_of(unit: str) -> str | None:
    return next((dim for dim, units in _UNITS.items() if unit in units), None)


def _parse_entry(where: str, key: str, entry: object) -> tuple[float, str]:
    if not isinstance(entry, dict):
        raise AirframeError(f"{where}: expected a table {{ value, unit, source }}, got {entry!r}")
    for f in _ENTRY_FIELDS:
        if f not in entry:
            raise AirframeError(f"{where}: missing field {f!r}")
    unknown = sorted(set(entry) - set(_ENTRY_FIELDS))
    if unknown:
        raise AirframeError(f"{where}: unknown field(s) {unknown}; allowed are {list(_ENTRY_FIELDS)}")
    value, unit, source = entry["value"], entry["unit"], entry["source"]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise AirframeError(f"{where}: value must be a number, got {value!r}")
    if not math.isfinite(value):
        raise AirframeError(f"{where}: value must be finite, got {value!r}")
    if not isinstance(source, str) or not source.strip():
        raise AirframeError(f"{where}: source must be a non-empty string naming where the value comes from")
    dim = _DIMENSION[key]
    if not isinstance(unit, str):
        raise AirframeError(f"{where}: unit must be a string, got {unit!r}")
    if unit not in _UNITS[dim]:
        other = _dimension_of(unit)
        accepted = ", ".join(repr(u) for u in _UNITS[dim])
        if other is None:
            raise AirframeError(f"{where}: unknown unit {unit!r}; a {dim} takes {accepted}")
        raise AirframeError(f"{where}: unit {unit!r} is a {other}, but {key} is a {dim} ({accepted})")
    si = float(value) * _UNITS[dim][unit]
    if not math.isfinite(si):
        raise AirframeError(f"{where}: {value!r} {unit} overflows to infinity when converted to SI units")
    if key in _MAY_BE_ZERO:
        if si < 0:
            raise AirframeError(f"{where}: must not be negative, got {value!r}")
    elif si <= 0:
        raise AirframeError(f"{where}: must be positive, got {value!r}")
    return si, source


def parse_airframe(data: dict, origin: str) -> Airframe:
    """Validate a parsed TOML document; ``origin`` names it in error messages."""
    unknown = sorted(set(data) - set(_TOP_LEVEL))
    if unknown:
        raise AirframeError(f"{origin}: unknown top-level key(s) {unknown}; allowed are {list(_TOP_LEVEL)}")
    for key in ("name", "parameters"):
        if key not in data:
            raise AirframeError(f"{origin}: missing top-level key {key!r}")
    if not isinstance(data["name"], str) or not data["name"].strip():
        raise AirframeError(f"{origin}: name must be a non-empty string")
    table = data["parameters"]
    if not isinstance(table, dict):
        raise AirframeError(f"{origin}: parameters must be a table")
    expected = [q.name for q in PARAMS]
    extra = sorted(set(table) - set(expected))
    if extra:
        raise AirframeError(f"{origin}: parameters.{extra[0]}: unknown parameter; expected {expected}")
    missing = [k for k in expected if k not in table]
    if missing:
        raise AirframeError(f"{origin}: parameters.{missing[0]}: missing (all of {expected} are required)")
    parsed = [_parse_entry(f"{origin}: parameters.{k}", k, table[k]) for k in expected]
    values = tuple(v for v, _ in parsed)
    frame = Airframe(data["name"], str(data.get("description", "")), values, tuple(s for _, s in parsed))
    ixx, iyy, izz = frame["Ixx"], frame["Iyy"], frame["Izz"]
    for key, a, b_, c in (("Ixx", ixx, iyy, izz), ("Iyy", iyy, izz, ixx), ("Izz", izz, ixx, iyy)):
        if a > b_ + c:
            raise AirframeError(
                f"{origin}: parameters.{key}: {a:g} exceeds the sum of the other two principal moments "
                f"({b_:g} + {c:g}); no rigid body has such an inertia"
            )
    return frame


def load_airframe(path: str | Path) -> Airframe:
    """Load and validate a parameter file; raises :class:`AirframeError` naming file, key and problem."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise AirframeError(f"{path}: no such parameter file") from None
    except UnicodeDecodeError as exc:
        raise AirframeError(f"{path}: not UTF-8 text ({exc.reason})") from None
    except OSError as exc:
        raise AirframeError(f"{path}: cannot read the parameter file ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise AirframeError(f"{path}: not valid TOML: {exc}") from None
    return parse_airframe(data, str(path))


def builtin_airframe(name: str = DEFAULT_AIRFRAME) -> Airframe:
    """One of the packaged airframes (``AIRFRAMES``)."""
    if name not in AIRFRAMES:
        raise AirframeError(f"unknown built-in airframe {name!r}; choose from {AIRFRAMES}")
    ref = resources.files(__name__).joinpath(f"{name}.toml")
    with resources.as_file(ref) as path:
        frame = load_airframe(path)
    return frame
