"""Airframe parameter files (TOML) with a unit and a source for every value, and their loader.

A file looks like::

    name = "OS4"
    description = "..."
    [parameters]
    m = { value = 0.650, unit = "kg", source = "Bouabdallah & Siegwart 2007" }
    ...

A file may also declare its rotor geometry (:mod:`derive.geometry`): ``[[rotors]]`` and
``[rotor_default]`` tables as in a PX4 geometry file, or ``geometry = { file = "quad_wide.toml", scale = 1.0 }``
naming a PX4 geometry file beside it (the positions times ``scale``).

Every parameter of :data:`derive.params.PARAMS` must be present, exactly once, with a unit of the
right dimension; values are converted to SI (rad/s for rotor speeds) on loading and must lie in the
parameter's plausible range (declared with its reason in :mod:`derive.params`), and the hover rotor
speed they imply must be plausible too. Errors name the file, the key and the problem, and say what
would be right.

An entry may carry ``ci95 = [low, high]``, a 95 % confidence interval in the entry's unit (what
``quadcopter-derive identify`` writes): it must hold the value, and it is checked, not kept.

A file with ``base = "NAME"`` (a built-in airframe) or ``base = "FILE.toml"`` (beside the file) is a
fragment of that airframe: the base is loaded and checked on its own, then every entry of the file
replaces the base's entry of the same name in the same section (a section the base lacks must be
complete), ``name`` and ``description`` replace the base's, and the whole is checked again::

    base = "ferry_tutorial"
    [parameters]
    b = { value = 1.2133e-07, unit = "N s^2", ci95 = [1.204e-07, 1.223e-07], source = "identified ..." }
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np

from derive.geometry import Geometry, GeometryError, airframe_geometry
from derive.params import (
    HOVER_SPEED_RANGE,
    INERTIA_PRODUCTS,
    NARROWED_BY_SECTION,
    OPTION_SECTIONS,
    PARAMS,
    Parameter,
)
from derive.rotors import hover_speed
from derive.wording import did_you_mean, shown, toml_type

__all__ = [
    "AIRFRAMES",
    "DEFAULT_AIRFRAME",
    "Airframe",
    "AirframeError",
    "builtin_airframe",
    "load_airframe",
    "parse_airframe",
    "parse_entry",
]

DEFAULT_AIRFRAME = "os4"
AIRFRAMES = ("os4", "bresciani", "ferry_tutorial", "iris", "hexa_x", "octa_coax")

_RPM = 2 * math.pi / 60  # rad/s per rpm
# Units per dimension, each with its factor to the SI unit the model uses (the first entry).
_UNITS: dict[str, dict[str, float]] = {
    "mass": {"kg": 1.0, "g": 1e-3},
    "length": {"m": 1.0, "cm": 1e-2, "mm": 1e-3},
    "moment of inertia": {"kg m^2": 1.0, "g cm^2": 1e-7, "g m^2": 1e-3},
    # kgf/(rad/s)^2: a test stand weighing thrust in kilograms-force (standard gravity 9.80665 m/s^2).
    "thrust coefficient": {"N s^2": 1.0, "N/(rad/s)^2": 1.0, "N/rpm^2": 1.0 / _RPM**2, "kgf/(rad/s)^2": 9.80665},
    "torque coefficient": {"N m s^2": 1.0, "N m/(rad/s)^2": 1.0, "N m/rpm^2": 1.0 / _RPM**2},
    "air resistance": {"kg/s": 1.0, "N s/m": 1.0},
    "acceleration": {"m/s^2": 1.0},
    "resistance": {"ohm": 1.0, "mohm": 1e-3},
    "inductance": {"H": 1.0, "mH": 1e-3, "uH": 1e-6},
    "back-EMF constant": {"V s/rad": 1.0},
    "torque constant": {"N m/A": 1.0},
    "rotational damping": {"N m s": 1.0, "N m s/rad": 1.0},
    "count": {"1": 1.0},
    "charge": {"C": 1.0, "A s": 1.0, "Ah": 3600.0, "mAh": 3.6},
    "voltage": {"V": 1.0},
    "time": {"s": 1.0, "ms": 1e-3},
    "angular speed": {"rad/s": 1.0, "rpm": _RPM},
    "angular rate": {"rad/s": 1.0, "deg/s": math.pi / 180},
    # Rotor drag F = -Omega k v: N per (rad/s) per (m/s). Parasitic drag F = -c |v| v: N per (m/s)^2.
    "rotor drag coefficient": {"kg/rad": 1.0, "N s^2/(m rad)": 1.0},
    "quadratic drag coefficient": {"kg/m": 1.0, "N s^2/m^2": 1.0, "N/(m/s)^2": 1.0},
    "ratio": {"1": 1.0, "%": 1e-2},
}
_ENTRY_FIELDS = ("value", "unit", "source")
_OPTIONAL_FIELDS = ("ci95",)
_TOP_LEVEL = ("name", "description", "base", "parameters", *OPTION_SECTIONS, "geometry", "rotor_default", "rotors")
_SECTIONS = ("parameters", *OPTION_SECTIONS)  # the tables of entries, merged entry by entry onto a base


class AirframeError(ValueError):
    """A parameter file that cannot be used; the message names the file, key and problem."""


@dataclass(frozen=True)
class Airframe:
    """A validated parameter set in SI units, ordered like :data:`derive.params.PARAMS`.

    ``options`` holds the values of the optional sections (``[motor]``, ``[sensors]``: the
    parameters of :data:`derive.params.OPTION_SECTIONS`) as (name, value, source), in declaration order.
    ``geometry`` is the rotor geometry the file declares, or None (the models' built-in layouts).

    Two kinds of value need no entry: the inertia tensor's off-diagonal entries
    (:data:`derive.params.INERTIA_PRODUCTS`, optional in ``[parameters]``) are 0 where not given, and
    each rotor's thrust scale ``Ct<i>`` (:func:`derive.params.thrust_scales`) is the geometry's ``Ct``
    of rotor i.
    """

    name: str
    description: str
    values: tuple[float, ...]
    sources: tuple[str, ...]
    options: tuple[tuple[str, float, str], ...] = ()
    geometry: Geometry | None = None

    def _entry(self, key: str) -> tuple[float, str] | None:
        """The value of ``key`` and where it comes from, or None where the airframe has none."""
        names = [q.name for q in PARAMS]
        if key in names:
            return self.values[names.index(key)], self.sources[names.index(key)]
        for name, value, source in self.options:
            if name == key:
                return value, source
        if key in {q.name for q in INERTIA_PRODUCTS}:
            return 0.0, "not given: principal axes along the body axes"
        rotor = key.removeprefix("Ct")
        if self.geometry is not None and key.startswith("Ct") and rotor.isdigit():
            i = int(rotor) - 1
            if 0 <= i < len(self.geometry.rotors):
                r = self.geometry.rotors[i]
                return float(r.Ct), f"geometry {self.geometry.name}, rotor {i + 1} ({r.name})"
        return None

    def __getitem__(self, key: str) -> float:
        entry = self._entry(key)
        if entry is None:
            known = [q.name for q in PARAMS] + [name for name, _, _ in self.options]
            raise KeyError(f"airframe {shown(self.name)} has no parameter {shown(key)}; it has {known}")
        return entry[0]

    def source(self, key: str) -> str:
        """Where the value of ``key`` comes from."""
        entry = self._entry(key)
        if entry is None:
            raise KeyError(f"airframe {shown(self.name)} has no parameter {shown(key)}")
        return entry[1]

    def with_geometry(self, geometry: Geometry) -> Airframe:
        """This airframe's values on another rotor geometry (its rotors' Ct and count), checked again."""
        frame = replace(self, geometry=geometry)
        _check_hover(f"airframe {shown(self.name)} on geometry {geometry.name}", frame)
        return frame

    @property
    def products_of_inertia(self) -> bool:
        """True when the file declares a non-zero Ixy, Ixz or Iyz (its models take the full tensor)."""
        return any(self[q.name] != 0.0 for q in INERTIA_PRODUCTS)

    @property
    def rotor_count(self) -> int:
        """The number of rotors: the geometry's, or the four of the built-in layouts."""
        return 4 if self.geometry is None else len(self.geometry.rotors)

    def values_for(self, params: tuple) -> tuple[float, ...]:
        """The values of a model's parameter vector (its ``params``, base and option parameters).

        Raises
        ------
        AirframeError
            Naming the section the airframe lacks for an option parameter.
        """
        names = {q.name for q in params}
        declared = [n for n, v, _ in self.options if n in {q.name for q in INERTIA_PRODUCTS} and v != 0.0]
        if declared and not {q.name for q in INERTIA_PRODUCTS} <= names:
            raise AirframeError(
                f"airframe {shown(self.name)} declares products of inertia ({', '.join(declared)}), but the model "
                "has a diagonal inertia and would ignore them: use the model derived for the airframe's geometry "
                "with the full tensor (derive.catalog.model_for, or a scenario naming <variant>_<geometry> with "
                "this airframe), or remove them"
            )
        out = []
        for q in params:
            try:
                out.append(self[q.name])
            except KeyError:
                section = next((s for s, ps in OPTION_SECTIONS.items() if q.name in {p.name for p in ps}), None)
                if section is None and q.name.startswith("Ct"):
                    rotors_ = "no geometry" if self.geometry is None else f"{self.rotor_count} rotors"
                    raise AirframeError(
                        f"airframe {shown(self.name)} has no value for {q.name}: the model's rotor thrust scales "
                        f"come from the airframe's rotor geometry, and it declares {rotors_} ([[rotors]] or geometry = "
                        "{ file = ..., scale = ... })"
                    ) from None
                raise AirframeError(
                    f"airframe {shown(self.name)} has no value for {q.name}: the model needs the "
                    f"[{section}] section ({', '.join(p.name for p in OPTION_SECTIONS.get(section, ()))})"
                ) from None
        return tuple(out)

    def hover_speed(self) -> float:
        """Rotor speed (rad/s) at which its rotors (four, or the geometry's N) carry the weight with equal
        speeds as if they thrust straight up: sqrt(m g / (N b))."""
        return hover_speed(self["m"], self["g"], self["b"], self.rotor_count)


def _dimension_of(unit: str) -> str | None:
    return next((dim for dim, units in _UNITS.items() if unit in units), None)


def _plain(value: float) -> str:
    return f"{value:g}"


def _check_range(where: str, spec: Parameter, value: object, unit: str, si: float) -> None:
    """Sign first (its own message), then the plausible range of :mod:`derive.params`."""
    if spec.signed:
        pass  # a bias: either sign
    elif spec.may_be_zero:
        if si < 0:
            raise AirframeError(f"{where}: must not be negative, got {shown(value)}")
    elif si <= 0:
        raise AirframeError(f"{where}: must be positive, got {shown(value)}")
    if si != 0 and not spec.low <= si <= spec.high:
        given = f"{shown(value)} {unit}" + ("" if unit == spec.unit else f" = {si:g} {spec.unit}")
        raise AirframeError(
            f"{where}: {given} is outside the plausible range {_plain(spec.low)} to {_plain(spec.high)} "
            f"{spec.unit} ({spec.reason}); check the value and its unit"
        )


def parse_entry(where: str, spec: Parameter, entry: object) -> tuple[float, str]:
    """One ``{ value, unit, source }`` entry of parameter ``spec`` -> (SI value, source); ``where`` names it."""
    if not isinstance(entry, dict):
        raise AirframeError(f"{where}: expected a table {{ value, unit, source }}, got {shown(entry)}")
    for f in _ENTRY_FIELDS:
        if f not in entry:
            raise AirframeError(f"{where}: missing field {shown(f)}")
    unknown = sorted(set(entry) - set(_ENTRY_FIELDS) - set(_OPTIONAL_FIELDS))
    if unknown:
        raise AirframeError(
            f"{where}: unknown field(s) {unknown}; allowed are {list(_ENTRY_FIELDS + _OPTIONAL_FIELDS)}"
        )
    value, unit, source = entry["value"], entry["unit"], entry["source"]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise AirframeError(f"{where}: value must be a number, got {shown(value)}")
    try:
        value_float = float(value)
    except OverflowError:  # an integer beyond the float range
        raise AirframeError(f"{where}: {value} is too large for a floating-point number") from None
    if not math.isfinite(value_float):
        raise AirframeError(f"{where}: value must be finite, got {shown(value)}")
    if not isinstance(source, str) or not source.strip():
        raise AirframeError(f"{where}: source must be a non-empty string naming where the value comes from")
    dim = spec.dimension
    if not isinstance(unit, str):
        raise AirframeError(f"{where}: unit must be a string, got {shown(unit)}")
    if unit not in _UNITS[dim]:
        other = _dimension_of(unit)
        accepted = ", ".join(shown(u) for u in _UNITS[dim])
        if other is None:
            raise AirframeError(f"{where}: unknown unit {shown(unit)}; a {dim} takes {accepted}")
        raise AirframeError(f"{where}: unit {shown(unit)} is a {other}, but {spec.name} is a {dim} ({accepted})")
    try:
        si = float(value) * _UNITS[dim][unit]
    except OverflowError:  # an integer too large for a float
        si = math.inf
    if not math.isfinite(si):
        raise AirframeError(f"{where}: {shown(value)} {unit} overflows to infinity when converted to SI units")
    _check_range(where, spec, value, unit, si)
    if "ci95" in entry:
        _check_interval(where, entry["ci95"], value_float, unit)
    return si, source


def _check_interval(where: str, interval: object, value: float, unit: str) -> None:
    """``ci95 = [low, high]``: two finite numbers in the entry's unit with low <= value <= high."""
    numbers = isinstance(interval, list) and len(interval) == 2
    numbers = numbers and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in interval)
    if not numbers or not all(math.isfinite(float(v)) for v in interval):
        raise AirframeError(
            f"{where}: ci95 must be [low, high], two finite numbers in the entry's unit ({unit}), got {shown(interval)}"
        )
    low, high = (float(v) for v in interval)
    if not low <= value <= high:
        raise AirframeError(
            f"{where}: ci95 {shown(interval)} does not hold the value {shown(value)}; a 95 % confidence "
            "interval is [low, high] around it, in the same unit"
        )


def _check_inertia(origin: str, frame: Airframe) -> None:
    ixx, iyy, izz = frame["Ixx"], frame["Iyy"], frame["Izz"]
    ixy, ixz, iyz = (frame[q.name] for q in INERTIA_PRODUCTS)
    if (ixy, ixz, iyz) != (0.0, 0.0, 0.0):
        _check_tensor(origin, ((ixx, ixy, ixz), (ixy, iyy, iyz), (ixz, iyz, izz)))
        return
    for key, a, b_, c in (("Ixx", ixx, iyy, izz), ("Iyy", iyy, izz, ixx), ("Izz", izz, ixx, iyy)):
        if a > b_ + c:
            raise AirframeError(
                f"{origin}: parameters.{key}: {a:g} exceeds the sum of the other two principal moments "
                f"({b_:g} + {c:g}); no rigid body has such an inertia"
            )


def _check_tensor(origin: str, tensor: tuple[tuple[float, ...], ...]) -> None:
    """A full inertia tensor: positive definite, and its principal moments (eigenvalues) obey the
    triangle inequality every rigid body's do."""
    moments = np.linalg.eigvalsh(np.array(tensor))
    given = "parameters.Ixx .. Izz with Ixy, Ixz, Iyz"
    if moments[0] <= 0:
        raise AirframeError(
            f"{origin}: {given}: the inertia tensor is not positive definite (principal moments "
            f"{', '.join(f'{v:.4g}' for v in moments)} kg m^2); check the signs: Ixy is the tensor's entry, "
            "-integral(x y dm)"
        )
    if moments[2] > moments[0] + moments[1] * (1 + 1e-12):
        raise AirframeError(
            f"{origin}: {given}: the largest principal moment {moments[2]:.4g} kg m^2 exceeds the sum of the other "
            f"two ({moments[0]:.4g} + {moments[1]:.4g}); no rigid body has such an inertia"
        )


def _check_hover(origin: str, frame: Airframe) -> None:
    low, high, reason = HOVER_SPEED_RANGE
    speed = frame.hover_speed()
    if not low <= speed <= high:
        raise AirframeError(
            f"{origin}: parameters m, g and b give the hover rotor speed sqrt(m g / ({frame.rotor_count} b)) = "
            f"{speed:.4g} rad/s, "
            f"outside the plausible range {_plain(low)} to {_plain(high)} rad/s ({reason}); check b and its unit"
        )


def _text(origin: str, data: dict, key: str, required: bool) -> str:
    if key not in data:
        if required:
            fragment = "parameters" not in data or not set(data) - set(_SECTIONS)
            hint = " (or, for a fragment of another airframe, base = \"NAME\" or \"FILE.toml\")" if fragment else ""
            raise AirframeError(f"{origin}: missing top-level key {shown(key)}{hint}")
        return ""
    value = data[key]
    if not isinstance(value, str) or (required and not value.strip()):
        kind = "a non-empty string" if required else "a string"
        raise AirframeError(
            f"{origin}: {key} must be {kind}, e.g. {key} = \"...\", got the {toml_type(value)} {shown(value)}"
        )
    # The name and description go into comments and docstrings of the generated C and Python.
    bad = [c for c in ("*/", '"""', "\\") if c in value] + (["a line break"] if "\n" in value or "\r" in value else [])
    if bad or not value.isprintable():
        what = ", ".join(repr(b) if b != "a line break" else b for b in bad) or "a non-printable character"
        raise AirframeError(
            f"{origin}: {key} {shown(value)} contains {what}; it is copied into comments of the generated C and "
            "Python, so it must be one printable line without */, triple quotes or backslashes"
        )
    return value


def parse_airframe(data: dict, origin: str, folder: str | os.PathLike[str] | None = None) -> Airframe:
    """Validate a parsed TOML document.

    Parameters
    ----------
    data : the document, as :func:`tomllib.loads` returns it.
    origin : names the document in error messages (a file name).
    folder : where the files the document names are looked up, a ``base = "FILE.toml"`` and a
        ``geometry.file`` (default: the folder of ``origin``; for a bare name, the working folder).

    Raises
    ------
    AirframeError
        Naming ``origin``, the key and the problem.
    """
    if isinstance(data, dict) and "base" in data:
        data = _on_base(data, origin, Path(origin).parent if folder is None else Path(folder), ())
    if not isinstance(data, dict):
        raise AirframeError(
            f"{origin}: expected a TOML document (a dict of name, description, parameters), "
            f"got {type(data).__name__}"
        )
    if not data:
        raise AirframeError(
            f"{origin}: no keys at all (the file is empty or only comments); a parameter file needs "
            f"name = \"...\" and a [parameters] table with {', '.join(q.name for q in PARAMS)}, each "
            "{ value, unit, source } (like derive/airframes/os4.toml in the package)"
        )
    unknown = sorted(set(data) - set(_TOP_LEVEL))
    if unknown:
        raise AirframeError(f"{origin}: unknown top-level key(s) {unknown}; allowed are {list(_TOP_LEVEL)}")
    name = _text(origin, data, "name", required=True)
    if "parameters" not in data:
        raise AirframeError(f"{origin}: missing top-level key 'parameters'")
    description = _text(origin, data, "description", required=False)
    table = data["parameters"]
    if not isinstance(table, dict):
        raise AirframeError(
            f"{origin}: parameters must be a table ([parameters] followed by lines such as "
            f"m = {{ value = 0.65, unit = \"kg\", source = \"...\" }}), got {type(table).__name__}"
        )
    expected, optional = [q.name for q in PARAMS], [q.name for q in INERTIA_PRODUCTS]
    _check_keys(
        origin, "parameters", table, expected, f"expected {expected} (and optionally {optional})",
        f"all of {expected} are required", optional,
    )  # fmt: skip
    parsed = [parse_entry(f"{origin}: parameters.{q.name}", q, table[q.name]) for q in PARAMS]
    products = tuple(
        (q.name, *parse_entry(f"{origin}: parameters.{q.name}", q, table[q.name])) for q in INERTIA_PRODUCTS if q.name in table
    )
    options = products + tuple(o for section in OPTION_SECTIONS if section in data for o in _section(origin, data, section))
    try:
        geometry = airframe_geometry(data, origin, Path(origin).parent if folder is None else Path(folder), description)
    except GeometryError as exc:
        raise AirframeError(str(exc)) from None
    frame = Airframe(name, description, tuple(v for v, _ in parsed), tuple(s for _, s in parsed), options, geometry)
    for section, narrowed in NARROWED_BY_SECTION.items():
        if section in data:
            for q in narrowed:
                _check_range(f"{origin}: parameters.{q.name} (with [{section}])", q, frame[q.name], q.unit, frame[q.name])
    _check_inertia(origin, frame)
    _check_hover(origin, frame)
    return frame


def _check_keys(
    origin: str, table_name: str, table: dict, expected: list[str], holds: str, needs: str, optional: list[str] = ()
) -> None:
    """Every key of ``table`` is one of ``expected`` or ``optional``, and every one of ``expected`` is there."""
    extra = sorted(set(table) - set(expected) - set(optional))
    if extra:
        raise AirframeError(f"{origin}: {table_name}.{extra[0]}: unknown parameter; {holds}")
    missing = [k for k in expected if k not in table]
    if missing:
        raise AirframeError(f"{origin}: {table_name}.{missing[0]}: missing ({needs})")


def _section(origin: str, data: dict, section: str) -> list[tuple[str, float, str]]:
    """An optional section: every parameter it declares, each once, nothing else."""
    table, specs = data[section], OPTION_SECTIONS[section]
    expected = [q.name for q in specs]
    if not isinstance(table, dict):
        raise AirframeError(f"{origin}: [{section}] must be a table of {expected}, got {type(table).__name__}")
    _check_keys(
        origin, section, table, expected, f"[{section}] holds {expected}", f"a [{section}] section needs all of {expected}"
    )
    out = []
    for q in specs:
        value, source = parse_entry(f"{origin}: {section}.{q.name}", q, table[q.name])
        out.append((q.name, value, source))
    names = {n: v for n, v, _ in out}
    if section == "motor" and names["Omega_min"] >= names["Omega_max"]:
        raise AirframeError(f"{origin}: motor.Omega_min must be below motor.Omega_max")
    return out


def _on_base(data: dict, origin: str, folder: Path, chain: tuple[str, ...]) -> dict:
    """``data`` merged onto its ``base``: the base (itself perhaps on a base) loaded and checked on its
    own, then each entry of ``data`` in place of the base's, section by section. ``chain`` holds the
    files already on the way, so that a loop of bases is an error rather than a recursion."""
    spec = data["base"]
    if not isinstance(spec, str) or not spec.strip():
        raise AirframeError(
            f"{origin}: base must be a built-in airframe ({_builtin_names()}) or a parameter file "
            f"(.toml, beside this one), got the {toml_type(spec)} {shown(spec)}"
        )
    if spec in AIRFRAMES:
        path = Path(str(resources.files(__name__).joinpath(f"{spec}.toml")))
    elif spec.endswith(".toml"):
        path = folder / spec
    else:
        raise AirframeError(
            f"{origin}: base {shown(spec)} is neither a built-in airframe{did_you_mean(spec, AIRFRAMES)} "
            f"({_builtin_names()}) nor a .toml file"
        )
    key = str(path.resolve())
    if key in chain:
        raise AirframeError(f"{origin}: base {shown(spec)}: the bases loop back to {path}")
    base = _read_document(path)
    if isinstance(base, dict) and "base" in base:
        base = _on_base(base, str(path), path.parent, (*chain, key))
    parse_airframe(base, str(path))  # the base on its own: its errors name it
    merged = dict(base)
    for name, value in data.items():
        if name in _SECTIONS and isinstance(value, dict) and isinstance(merged.get(name), dict):
            merged[name] = {**merged[name], **value}
        elif name != "base":
            merged[name] = value
    return merged


def _read_document(path: Path) -> dict:
    """The TOML document of a parameter file (a byte-order mark dropped); errors name the file."""
    if path.is_dir():
        raise AirframeError(f"{path}: is a folder, not a parameter file; give the path of a .toml file")
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise AirframeError(
            f"{path}: no such parameter file (the built-in airframes {_builtin_names()} are loaded "
            "with builtin_airframe(name))"
        ) from None
    except OSError as exc:
        raise AirframeError(f"{path}: cannot read the parameter file ({exc.strerror})") from None
    raw = raw.removeprefix(b"\xef\xbb\xbf")  # a byte-order mark, as Windows editors write: not part of the TOML
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise AirframeError(f"{path}: not UTF-8 text ({exc.reason}); TOML files are UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise AirframeError(f"{path}: not valid TOML: {exc}") from None


def load_airframe(path: str | os.PathLike[str], base: str | os.PathLike[str] | None = None) -> Airframe:
    """Load and validate a parameter file.

    Parameters
    ----------
    path : the TOML file. The packaged airframes are loaded by name with :func:`builtin_airframe`.
    base : an airframe to merge the file onto, in place of the file's own ``base`` key: a built-in
        airframe's name, or a ``.toml`` file (relative to the working folder). For a fragment such
        as ``quadcopter-derive identify`` writes.

    Raises
    ------
    AirframeError
        Naming the file, the key and the problem.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise AirframeError(f"expected the path of a parameter file (str or os.PathLike), got {path!r}")
    if str(path) == "":
        raise AirframeError(
            f"the path of the parameter file is empty; give a TOML file, or load a built-in airframe "
            f"{_builtin_names()} with builtin_airframe(name)"
        )
    path = Path(path)
    data = _read_document(path)
    if base is not None:
        given = str(base)
        data = {**data, "base": given if given in AIRFRAMES else str(Path(given).absolute())}
    return parse_airframe(data, str(path), path.parent)


def _builtin_names() -> str:
    return ", ".join(AIRFRAMES)


def builtin_airframe(name: str = DEFAULT_AIRFRAME) -> Airframe:
    """One of the packaged airframes, by name (:data:`AIRFRAMES`; the default is OS4).

    Raises
    ------
    AirframeError
        For a name that is not one of :data:`AIRFRAMES`.
    """
    if name not in AIRFRAMES:
        raise AirframeError(
            f"unknown built-in airframe {shown(name)}{did_you_mean(name, AIRFRAMES)}; choose from {_builtin_names()}"
        )
    ref = resources.files(__name__).joinpath(f"{name}.toml")
    with resources.as_file(ref) as path:
        frame = load_airframe(path)
    return frame
