"""Rotor geometry declared rotor by rotor: positions, thrust axes, spins; the effectiveness and the allocation.

A :class:`Geometry` is any number (at least four) of :class:`Rotor` s, each at a position in the body
frame with a thrust axis and a spin sense, in the form of PX4's geometry files (PX4-Autopilot,
``src/lib/mixer/MultirotorMixer/geometries/``, BSD 3-Clause, PX4 Development Team; read by its
``Tools/px_generate_mixers.py``). Five of them are package data in ``derive/geometries/``
(:data:`GEOMETRIES`, with PX4's LICENSE beside them). Conventions, each applied in one function below:

* Body frame FRD (x forward, y right, z down); positions in m, from the centre of gravity.
* ``axis`` a_i is the thrust direction, normalized to a unit vector; up is ``[0, 0, -1]``.
* ``direction`` is the spin seen from above (from the side the thrust points to): dir_i = +1 for
  ``"CCW"``, -1 for ``"CW"``. The rotor spins about s_i = dir_i a_i.
* Rotor i's force is ``b Ct_i Omega_i^2 a_i`` (:func:`rotor_force`) and its moment about the centre of
  gravity ``b (Ct_i (r_i x a_i) - Cm_i dir_i a_i) Omega_i^2`` (:func:`rotor_moment`): PX4's formula, in
  which ``Cm_i`` (yaw moment per unit thrust, m) is not scaled by ``Ct_i``. A rotor without a ``Cm``
  takes the airframe's ``Cm_i = d / b``, so its reaction torque is ``-d dir_i a_i Omega_i^2``.

How this meets :mod:`derive.rotors` (the paper's "+" and "X" layouts): there a rotor turning
counter-clockwise seen from above spins about -z_body (up), which is its thrust axis a = [0, 0, -1],
so s = dir a as here; its reaction torque is ``-d Omega^2 s``, here ``-d dir a Omega^2``: the same. For
the counter-clockwise rotors 1 and 3 of those layouts (dir = +1) the yaw moment is ``+d Omega^2`` about
z_body (down), nose right; for the clockwise rotors 2 and 4, ``-d Omega^2``. Their thrust ``-b Omega^2
e3`` is ``b a Omega^2`` with Ct = 1. :func:`planar_geometry` writes those layouts as geometries, and
their :func:`geometry_mixer` is :func:`derive.rotors.derive_mixer`'s, term for term.

Numbers are exact: a decimal of a file is the decimal it spells (0.707107 is 707107/10^6), so the
effectiveness and its inverse cancel exactly where a layout is symmetric, and an axis is divided by
its exact norm.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import sympy as sp

from derive import rotors
from derive.model import symbol
from derive.wording import did_you_mean, shown, toml_type

__all__ = [
    "CONTROLS",
    "DIRECTIONS",
    "EFFECTIVENESS_ROWS",
    "GEOMETRIES",
    "UP",
    "Geometry",
    "GeometryError",
    "Rotor",
    "airframe_geometry",
    "allocation",
    "builtin_geometry",
    "control_effectiveness",
    "effectiveness",
    "geometry_mixer",
    "layout_geometry",
    "load_geometry",
    "parse_geometry",
    "planar_geometry",
    "rotor_force",
    "rotor_moment",
    "with_thrust_scales",
]

#: The spin senses seen from above, and dir_i of each (PX4's: +1 counter-clockwise).
DIRECTIONS = {"CCW": 1, "CW": -1}
#: The thrust axis of a rotor that declares none: up, -z_body.
UP = (sp.Integer(0), sp.Integer(0), sp.Integer(-1))
#: The rows of :func:`effectiveness`, per unit Omega_i^2: force, then moment, in body FRD.
EFFECTIVENESS_ROWS = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
#: The rows of :func:`control_effectiveness`: what a multirotor's allocation controls.
CONTROLS = ("thrust", "roll moment", "pitch moment", "yaw moment")
#: The PX4 geometry files shipped in derive/geometries/, by name (the file stem, as PX4 names them).
GEOMETRIES = ("quad_x", "quad_wide", "hex_x", "octa_cox", "quad_vtail")

_FILE_KEYS = ("info", "rotor_default", "rotors")
_INFO_KEYS = ("key", "description")
_ROTOR_KEYS = ("name", "position", "axis", "direction", "Ct", "Cm")
_DEFAULT_KEYS = ("axis", "direction", "Ct", "Cm")
_REFERENCE_KEYS = ("file", "name", "scale")
# Stand-ins for the symbols of an effectiveness (b, d, l, ...) when its rank is checked: a rank that
# holds at these values holds for all but special values of the parameters.
_GENERIC = tuple(sp.Rational(p, q) for p, q in ((3, 7), (5, 11), (13, 17), (19, 23), (29, 31), (37, 41)))


class GeometryError(ValueError):
    """A rotor geometry that cannot be used; the message names the file, the rotor and the problem."""


def _exact(where: str, value: object) -> sp.Expr:
    """A number of a file as the exact number it spells (a float by its shortest decimal); a SymPy
    expression as it is."""
    if isinstance(value, sp.Basic):
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise GeometryError(f"{where} must be a number, got the {toml_type(value)} {shown(value)}")
    if isinstance(value, float):
        if not math.isfinite(value):
            raise GeometryError(f"{where} must be finite, got {shown(value)}")
        return sp.Rational(repr(value))
    return sp.Integer(value)


def _vector(where: str, value: object) -> tuple[sp.Expr, sp.Expr, sp.Expr]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise GeometryError(f"{where} must be an array of three numbers [x, y, z], got {shown(value)}")
    x, y, z = (_exact(f"{where}[{i}]", v) for i, v in enumerate(value))
    return x, y, z


@dataclass(frozen=True)
class Rotor:
    """One rotor of a :class:`Geometry` (not :class:`derive.rotors.Rotor`, a planar layout's angle and spin).

    Attributes
    ----------
    name : an identifier, unique in its geometry (``"front_right"``).
    position : hub position in m, body FRD, from the centre of gravity (numbers or SymPy expressions).
    direction : ``"CW"`` or ``"CCW"``, seen from above (from the side the thrust points to).
    axis : thrust direction in body FRD, stored normalized to a unit vector; up, ``[0, 0, -1]``, by default.
    Ct : scale of the thrust coefficient b (1: this rotor's thrust is ``b Omega^2``).
    Cm : yaw moment per unit thrust (m), or None for the airframe's ``d / b``.

    Raises
    ------
    GeometryError
        Naming the rotor: a name that is no identifier, a direction that is neither "CW" nor "CCW", a
        position or axis that is not three finite numbers, a zero axis, a Ct that is not positive, a
        negative Cm (the direction says which way a rotor turns).
    """

    name: str
    position: tuple[sp.Expr, sp.Expr, sp.Expr]
    direction: str
    axis: tuple[sp.Expr, sp.Expr, sp.Expr] = UP
    Ct: sp.Expr | float = 1
    Cm: sp.Expr | float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise GeometryError(f"rotor name {shown(self.name)} must be an identifier, e.g. \"front_right\"")
        where = f"rotor {shown(self.name)}"
        if not isinstance(self.direction, str) or self.direction not in DIRECTIONS:
            raise GeometryError(
                f"{where}: direction {shown(self.direction)} is neither \"CW\" nor \"CCW\" (seen from above)"
            )
        axis = _vector(f"{where}: axis", self.axis)
        if any(not a.is_number for a in axis):
            raise GeometryError(f"{where}: axis {shown(list(self.axis))} must be three numbers")
        norm = sp.sqrt(sum(a**2 for a in axis))
        if norm == 0:
            raise GeometryError(f"{where}: axis is [0, 0, 0]; it must point where the thrust does (up: [0, 0, -1])")
        object.__setattr__(self, "position", _vector(f"{where}: position", self.position))
        object.__setattr__(self, "axis", tuple(a / norm for a in axis))
        ct = _exact(f"{where}: Ct", self.Ct)
        if ct.is_number and not ct > 0:
            raise GeometryError(f"{where}: Ct must be positive (a scale of b), got {ct}")
        object.__setattr__(self, "Ct", ct)
        if self.Cm is not None:
            cm = _exact(f"{where}: Cm", self.Cm)
            if cm.is_number and cm < 0:
                raise GeometryError(f"{where}: Cm must not be negative (direction says which way it turns), got {cm}")
            object.__setattr__(self, "Cm", cm)

    @property
    def spin(self) -> int:
        """dir_i: +1 counter-clockwise seen from above, -1 clockwise."""
        return DIRECTIONS[self.direction]

    @property
    def planar(self) -> bool:
        """True when the thrust points straight up, -z_body (the rotor may sit at any height)."""
        return self.axis == UP


@dataclass(frozen=True)
class Geometry:
    """A named rotor geometry: at least four :class:`Rotor` s whose thrust, roll, pitch and yaw moment
    are independent (the 4 x N :func:`control_effectiveness` has rank 4).

    ``key`` is PX4's short text key (``"4x"``) where the geometry comes from a PX4 file; ``origin`` names
    where it was declared (a file) in error messages.

    Raises
    ------
    GeometryError
        Naming ``origin`` (or the geometry) and the rotor: fewer than four rotors, a name used twice, a
        geometry name that is no identifier, controls that the rotors cannot produce independently.
    """

    name: str
    description: str
    rotors: tuple[Rotor, ...]
    key: str = ""
    origin: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        where = self.origin or f"geometry {shown(self.name)}"
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise GeometryError(
                f"{where}: the geometry name {shown(self.name)} must be an identifier: it names the models "
                "derived for it (<variant>_<geometry>); rename the file"
            )
        object.__setattr__(self, "rotors", tuple(self.rotors))
        if not all(isinstance(r, Rotor) for r in self.rotors):
            raise GeometryError(f"{where}: rotors must be derive.geometry.Rotor objects")
        if len(self.rotors) < 4:
            raise GeometryError(
                f"{where}: {len(self.rotors)} rotor(s); a multirotor needs at least 4 to control thrust, "
                "roll, pitch and yaw"
            )
        names = [r.name for r in self.rotors]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise GeometryError(f"{where}: rotors[{i}]: the name {shown(name)} is used by rotors[{names.index(name)}] too")
        _check_rank(where, self)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(r.name for r in self.rotors)

    @property
    def planar(self) -> bool:
        """True when every rotor thrusts straight up (:attr:`Rotor.planar`)."""
        return all(r.planar for r in self.rotors)


def rotor_force(rotor: Rotor, b: sp.Expr) -> sp.Matrix:
    """Force of one rotor per unit Omega^2, body FRD: ``b Ct a`` (N s^2)."""
    return b * rotor.Ct * sp.Matrix(rotor.axis)


def rotor_moment(rotor: Rotor, b: sp.Expr, d: sp.Expr) -> sp.Matrix:
    """Moment of one rotor about the centre of gravity per unit Omega^2, body FRD (N m s^2): its thrust's
    lever ``b Ct (r x a)`` and its reaction torque ``-b Cm dir a``, with ``b Cm = d`` for a rotor without Cm."""
    a = sp.Matrix(rotor.axis)
    drag = d if rotor.Cm is None else b * rotor.Cm
    return b * rotor.Ct * sp.Matrix(rotor.position).cross(a) - drag * rotor.spin * a


def effectiveness(geometry: Geometry, b: sp.Expr, d: sp.Expr) -> sp.Matrix:
    """The 6 x N effectiveness E: [Fx, Fy, Fz, Mx, My, Mz] (body FRD, N and N m) = E [Omega_1^2 .. Omega_N^2].

    Parameters
    ----------
    geometry : the rotors.
    b : thrust coefficient (N s^2), usually the model parameter ``symbol("b")``; each rotor scales it by Ct.
    d : drag torque coefficient (N m s^2), the reaction torque of rotors that declare no Cm.
    """
    columns = [sp.Matrix.vstack(rotor_force(r, b), rotor_moment(r, b, d)) for r in geometry.rotors]
    return sp.Matrix.hstack(*columns).applyfunc(sp.expand)


def control_effectiveness(geometry: Geometry, b: sp.Expr, d: sp.Expr) -> sp.Matrix:
    """The 4 x N rows of :data:`CONTROLS` of the effectiveness: thrust (-Fz, up), Mx, My, Mz."""
    E = effectiveness(geometry, b, d)
    return sp.Matrix.vstack(-E[2, :], E[3:6, :])


def _inverse(B: sp.Matrix) -> sp.Matrix:
    """The exact inverse of a square B, else the minimum-norm right inverse B^T (B B^T)^-1 (B of rank 4)."""
    inverse = B.inv() if B.shape[0] == B.shape[1] else B.T * (B * B.T).inv()
    return inverse.applyfunc(sp.simplify)


def allocation(geometry: Geometry, b: sp.Expr, d: sp.Expr) -> sp.Matrix:
    """N x 4 squared rotor speeds from [thrust, Mx, My, Mz]: the inverse of :func:`control_effectiveness`
    where it is square (four rotors), its pseudo-inverse (the minimum-norm squared speeds) otherwise."""
    return _inverse(control_effectiveness(geometry, b, d))


def _combination(B: sp.Matrix) -> str:
    """A combination of :data:`CONTROLS` that every column of ``B`` leaves zero, as text
    (": yaw moment + d/b thrust is zero whatever the rotor speeds"), or "" where none is found."""
    null = B.T.nullspace(simplify=True)
    if not null:
        return ""
    last = next(v for v in reversed(list(null[0])) if v != 0)
    text = ""
    for k, name in reversed(list(zip(null[0] / last, CONTROLS))):
        k = sp.simplify(k)
        if k == 0:
            continue
        negative = bool(k.could_extract_minus_sign())
        size = -k if negative else k
        term = name if size == 1 else f"({size}) {name}" if size.is_Add else f"{size} {name}"
        if text:
            text += f" {'-' if negative else '+'} {term}"
        else:
            text = f"-{term}" if negative else term
    return f": {text} is zero whatever the rotor speeds"


def _check_rank(where: str, geometry: Geometry) -> None:
    """The rows thrust, roll, pitch and yaw moment have rank 4 (at generic values of the symbols)."""
    B = control_effectiveness(geometry, symbol("b"), symbol("d"))
    free = sorted(B.free_symbols, key=str)
    generic = dict(zip(free, _GENERIC * (len(free) // len(_GENERIC) + 1)))
    rank = B.xreplace(generic).rank()
    if rank < 4:
        raise GeometryError(
            f"{where}: the rotors {', '.join(geometry.names)} cannot produce thrust, roll, pitch and yaw moment "
            f"independently (the 4 x {B.shape[1]} effectiveness has rank {rank}){_combination(B)}; check the "
            "positions, axes and directions"
        )


def with_thrust_scales(geometry: Geometry, scales: list[sp.Expr]) -> Geometry:
    """``geometry`` with rotor i's Ct replaced by ``scales[i]`` (the models' parameters Ct1..CtN)."""
    if len(scales) != len(geometry.rotors):
        raise ValueError(f"{len(geometry.rotors)} rotors but {len(scales)} thrust scales")
    rotors_ = tuple(replace(r, Ct=c) for r, c in zip(geometry.rotors, scales))
    return replace(geometry, rotors=rotors_)


def geometry_mixer(
    geometry: Geometry, omegas: list[sp.Symbol], arm: sp.Expr, b: sp.Expr, d: sp.Expr, plant: Geometry | None = None
) -> rotors.Mixer:
    """The :class:`derive.rotors.Mixer` of a geometry: U = [thrust (-Fz), Mx / arm, My / arm, Mz], the
    paper's inputs, from the :func:`control_effectiveness` rows of ``plant`` (the geometry with its
    thrust scales as symbols, :func:`with_thrust_scales`; ``geometry`` itself by default).

    Omega_r is ``sum(dir_i Omega_i)`` (rotor momentum ``-Jr Omega_r e3`` where every rotor thrusts up);
    the allocation is :func:`allocation` of the nominal ``geometry`` (its own Ct, numbers) with the roll
    and pitch columns times ``arm``: the (pseudo-)inverse of the nominal mixer matrix (``pinv(D B) =
    pinv(B) D^-1`` for a diagonal D and B of full row rank).
    """
    if len(omegas) != len(geometry.rotors):
        raise ValueError(f"{len(geometry.rotors)} rotors but {len(omegas)} rotor speeds")
    scale = sp.diag(1, 1 / arm, 1 / arm, 1)
    matrix = (scale * control_effectiveness(plant or geometry, b, d)).applyfunc(sp.expand)
    squares = sp.Matrix([w**2 for w in omegas])
    inverse = (allocation(geometry, b, d) * scale.inv()).applyfunc(sp.simplify)
    omega_r = sum((r.spin * w for r, w in zip(geometry.rotors, omegas)), sp.Integer(0))
    return rotors.Mixer((matrix * squares).applyfunc(sp.expand), omega_r, matrix, inverse)


def planar_geometry(
    name: str, description: str, layout: tuple[rotors.Rotor, ...], arm: sp.Expr | None = None
) -> Geometry:
    """A planar layout of :mod:`derive.rotors` (angles and spins) as a geometry: rotor k (1-based) named
    ``rotor<k>`` at ``arm (cos angle, sin angle, 0)`` (``arm`` the model parameter l by default), thrusting
    up, with Ct = 1 and the airframe's d / b."""
    arm = symbol("l") if arm is None else arm
    return Geometry(
        name, description, tuple(
            Rotor(f"rotor{k}", tuple(r.position(arm)), "CCW" if r.counter_clockwise else "CW")
            for k, r in enumerate(layout, start=1)
        ), origin=f"layout {shown(name)}",
    )  # fmt: skip


def layout_geometry(name: str) -> Geometry:
    """The built-in layout ``name`` of :data:`derive.rotors.LAYOUT_NAMES` ("plus", "x") as a geometry."""
    lay = rotors.layout(name)
    return planar_geometry(lay.name, lay.text, lay.rotors())


# -- files ---------------------------------------------------------------------------------------


def _keys(where: str, table: object, allowed: tuple[str, ...]) -> dict:
    if not isinstance(table, dict):
        raise GeometryError(f"{where} must be a table of {list(allowed)}, got the {toml_type(table)} {shown(table)}")
    unknown = [k for k in table if k not in allowed]
    if unknown:
        raise GeometryError(
            f"{where}: unknown key {shown(unknown[0])}{did_you_mean(unknown[0], allowed)}; allowed are {list(allowed)}"
        )
    return table


def _rotor(origin: str, i: int, entry: object, default: dict, scale: sp.Expr) -> Rotor:
    """``[[rotors]]`` entry ``i``, its missing fields from ``[rotor_default]`` (as PX4's tool fills them)."""
    where = f"{origin}: rotors[{i}]"
    name = entry.get("name") if isinstance(entry, dict) else None
    if isinstance(name, str):
        where += f" ({name})"
    fields = {**default, **_keys(where, entry, _ROTOR_KEYS)}
    if "name" not in fields:
        raise GeometryError(f"{where}: missing name")
    if not isinstance(name, str):
        raise GeometryError(f"{where}: name must be a string, got the {toml_type(name)} {shown(name)}")
    for key in ("position", "direction"):
        if key not in fields:
            raise GeometryError(f"{where}: missing {key} (in the rotor or in [rotor_default])")
    direction = fields["direction"]
    if isinstance(direction, str):
        direction = direction.upper()  # PX4's tool reads "cw" too
    try:
        x, y, z = _vector("position", fields["position"])
        return Rotor(
            name, (scale * x, scale * y, scale * z), direction, fields.get("axis", UP), fields.get("Ct", 1),
            fields.get("Cm"),
        )  # fmt: skip
    except GeometryError as exc:
        raise GeometryError(f"{where}: {str(exc).removeprefix(f'rotor {shown(name)}: ')}") from None


def _rotors(origin: str, data: dict, scale: sp.Expr) -> tuple[Rotor, ...]:
    default = _keys(f"{origin}: rotor_default", data.get("rotor_default", {}), _DEFAULT_KEYS)
    entries = data.get("rotors")
    if not isinstance(entries, list) or not entries or not all(isinstance(e, dict) for e in entries):
        raise GeometryError(
            f"{origin}: no [[rotors]]; a geometry lists each rotor as a [[rotors]] table with name, position "
            "and direction (and axis, Ct, Cm, or their [rotor_default])"
        )
    return tuple(_rotor(origin, i, entry, default, scale) for i, entry in enumerate(entries))


def _scale(where: str, value: object) -> sp.Expr:
    scale = _exact(where, value)
    if scale.is_number and not scale > 0:
        raise GeometryError(f"{where} must be positive, got {scale}")
    return scale


def parse_geometry(data: dict, origin: str, name: str, scale: float | sp.Expr = 1) -> Geometry:
    """Validate a parsed PX4 geometry file: ``[info]`` (key, description), ``[rotor_default]``, ``[[rotors]]``.

    Parameters
    ----------
    data : the document, as :func:`tomllib.loads` returns it.
    origin : names the document in error messages (a file name).
    name : the geometry's name (PX4 names a geometry by its file's stem).
    scale : multiplies every position (many PX4 files are normalized to a unit arm): the arm in m.
    """
    _keys(origin, data, _FILE_KEYS)
    if "info" not in data:
        raise GeometryError(f"{origin}: missing [info] (key = \"...\", description = \"...\")")
    info = _keys(f"{origin}: info", data["info"], _INFO_KEYS)
    for key in _INFO_KEYS:
        if key not in info:
            raise GeometryError(f"{origin}: info.{key}: missing (PX4's [info] has key and description)")
        if not isinstance(info[key], str):
            raise GeometryError(f"{origin}: info.{key} must be a string, got the {toml_type(info[key])} {shown(info[key])}")
    rotors_ = _rotors(origin, data, _scale(f"{origin}: scale", scale))
    return Geometry(name, info["description"], rotors_, info["key"], origin)


def _read(path: Path | resources.abc.Traversable, origin: str) -> dict:
    try:
        text = path.read_bytes().removeprefix(b"\xef\xbb\xbf").decode("utf-8")
        return tomllib.loads(text)
    except FileNotFoundError:
        raise GeometryError(f"{origin}: no such geometry file") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise GeometryError(f"{origin}: cannot read the geometry file: {exc}") from None


def _name(path: Path) -> str:
    """A geometry's name from its file (PX4's rule: the stem in lower case)."""
    return path.stem.lower()


def load_geometry(path: str | os.PathLike[str], scale: float | sp.Expr = 1) -> Geometry:
    """Load a PX4 geometry file as it is, its positions times ``scale`` (see :func:`parse_geometry`)."""
    path = Path(path)
    return parse_geometry(_read(path, str(path)), str(path), _name(path), scale)


def builtin_geometry(name: str, scale: float | sp.Expr = 1) -> Geometry:
    """One of the PX4 geometries shipped as package data (:data:`GEOMETRIES`), positions times ``scale``."""
    if name not in GEOMETRIES:
        raise GeometryError(f"unknown geometry {shown(name)}{did_you_mean(name, GEOMETRIES)}; choose from {', '.join(GEOMETRIES)}")
    origin = f"derive/geometries/{name}.toml"
    return parse_geometry(_read(resources.files("derive").joinpath("geometries", f"{name}.toml"), origin), origin, name, scale)


def airframe_geometry(data: dict, origin: str, folder: Path, description: str = "") -> Geometry | None:
    """The geometry of an airframe document, or None where it declares none.

    An airframe holds either ``[[rotors]]`` (and ``[rotor_default]``) tables as a PX4 file does, the
    geometry then named after the airframe file, or ``geometry = { file = "quad_wide.toml", scale = 1.0 }``:
    a PX4 geometry file in ``folder`` (beside the airframe), its positions times ``scale``; or
    ``geometry = { name = "hex_x", scale = 0.275 }``: one of the shipped :data:`GEOMETRIES`.
    """
    if "geometry" in data:
        if "rotors" in data or "rotor_default" in data:
            raise GeometryError(f"{origin}: both geometry and [[rotors]]/[rotor_default]; give one of them")
        ref = _keys(f"{origin}: geometry", data["geometry"], _REFERENCE_KEYS)
        scale = _scale(f"{origin}: geometry.scale", ref.get("scale", 1))
        if ("file" in ref) == ("name" in ref):
            raise GeometryError(
                f"{origin}: geometry needs one of file (a PX4 geometry file beside the airframe) and name (a "
                f"shipped one: {', '.join(GEOMETRIES)})"
            )
        if "name" in ref:
            if not isinstance(ref["name"], str):
                raise GeometryError(f"{origin}: geometry.name must be a string, got {shown(ref['name'])}")
            return builtin_geometry(ref["name"], scale)
        file = ref["file"]
        if not isinstance(file, str) or not file:
            raise GeometryError(f"{origin}: geometry.file must name a PX4 geometry file beside the airframe, got {shown(file)}")
        path = folder / file
        if not path.is_file():
            raise GeometryError(f"{origin}: geometry.file: no such file {path} (it is looked for beside the airframe)")
        return parse_geometry(_read(path, str(path)), str(path), _name(path), scale)
    if "rotors" not in data and "rotor_default" not in data:
        return None
    name = _name(Path(origin))
    return Geometry(name, description, _rotors(origin, data, sp.Integer(1)), "", origin)
