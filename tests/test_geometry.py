"""Rotor geometries: PX4's files give PX4's effectiveness, the paper's layouts today's mixer, bad ones an error."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from conftest import S

from derive import rotors
from derive.airframes import AirframeError, builtin_airframe, load_airframe
from derive.geometry import (
    GEOMETRIES,
    Geometry,
    GeometryError,
    Rotor,
    allocation,
    builtin_geometry,
    control_effectiveness,
    effectiveness,
    geometry_mixer,
    layout_geometry,
    load_geometry,
    planar_geometry,
)
from derive.physics import build_model, derive_model
from derive.wording import shown

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "derive" / "geometries"
b, d, l, m, g = S("b"), S("d"), S("l"), S("m"), S("g")


def px4_matrix(path: Path, scale: float = 1.0) -> np.ndarray:
    """PX4's 6 x N matrix of a geometry file, typed from PX4-Autopilot's Tools/px_generate_mixers.py
    (parse_geometry_toml, geometry_to_thrust_matrix, geometry_to_torque_matrix): a rotor's missing
    fields come from [rotor_default]; with the axis normalized, thrust = Ct a and torque = Ct (r x a)
    - Cm a dir, dir = +1 for CCW, -1 for CW. PX4 stacks torque over thrust; here force comes first.
    ``scale`` multiplies the positions (PX4's tool takes none: its files are in metres or normalized)."""
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    rotors_ = [{**data.get("rotor_default", {}), **r} for r in data["rotors"]]
    position = scale * np.array([r["position"] for r in rotors_], dtype=float)
    axis = np.array([r["axis"] for r in rotors_], dtype=float)
    axis /= np.linalg.norm(axis, axis=1)[:, np.newaxis]
    spin = np.array([[1.0 if r["direction"].upper() == "CCW" else -1.0] for r in rotors_])
    ct = np.array([[r["Ct"]] for r in rotors_], dtype=float)
    cm = np.array([[r["Cm"]] for r in rotors_], dtype=float)
    thrust = ct * axis
    torque = ct * np.cross(position, axis) - cm * axis * spin
    return np.vstack([thrust.T, torque.T])


def numeric(matrix: sp.Matrix, **values: float) -> np.ndarray:
    return np.array(matrix.xreplace({S(k): v for k, v in values.items()}), dtype=float)


@pytest.mark.parametrize("name", GEOMETRIES)
def test_effectiveness_of_every_shipped_px4_geometry_is_b_times_px4s_matrix(name):
    geometry = builtin_geometry(name)
    E = effectiveness(geometry, b, d)
    assert E.shape == (6, len(geometry.rotors))
    # Every shipped file gives Cm, so d does not enter: the yaw moment is b Cm.
    assert E.free_symbols == {b}
    reference = px4_matrix(SHIPPED / f"{name}.toml")
    np.testing.assert_allclose(numeric(E / b, b=1.0), reference, rtol=0, atol=1e-12)
    np.testing.assert_allclose(numeric(E, b=3.1e-5), 3.1e-5 * reference, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", GEOMETRIES)
def test_allocation_is_the_pseudo_inverse_of_px4s_thrust_roll_pitch_yaw_rows(name):
    """PX4 mixes with numpy's pseudo-inverse; on the rows -Fz (thrust up), Mx, My, Mz it is the allocation."""
    reference = px4_matrix(SHIPPED / f"{name}.toml")[[2, 3, 4, 5]] * [[-1], [1], [1], [1]]
    A = allocation(builtin_geometry(name), b, d)
    np.testing.assert_allclose(numeric(A, b=1.0), np.linalg.pinv(reference), rtol=1e-12, atol=1e-12)


def test_a_rotors_column_is_the_formula_by_hand():
    """A rotor 1 m ahead, counter-clockwise, Ct = 2, no Cm: r x a = (1, 0, 0) x (0, 0, -1) = (0, 1, 0), so
    the force is (0, 0, -2 b), the moment 2 b (0, 1, 0) - d (+1) (0, 0, -1) = (0, 2 b, d): nose up, and
    nose right from the reaction torque (Cm = d / b, not scaled by Ct)."""
    ahead = Rotor("ahead", (1, 0, 0), "CCW", Ct=2)
    others = (Rotor("r", (0, 1, 0), "CW"), Rotor("behind", (-1, 0, 0), "CCW"), Rotor("left", (0, -1, 0), "CW"))
    E = effectiveness(Geometry("t", "", (ahead, *others)), b, d)
    assert E[:, 0] == sp.Matrix([0, 0, -2 * b, 0, 2 * b, d])
    # A file's Cm wins over d / b: the reaction torque is b Cm.
    E = effectiveness(Geometry("t", "", (Rotor("ahead", (1, 0, 0), "CCW", Ct=2, Cm=0.05), *others)), b, d)
    assert E[5, 0] == b / 20


def test_per_rotor_thrust_scales_may_be_symbols():
    """Ct as SymPy symbols flows through (the model parameters do not declare them yet)."""
    cts = sp.symbols("Ct1:5", positive=True)
    geometry = Geometry("t", "", tuple(
        Rotor(f"r{i}", (x, y, 0), "CCW" if i % 2 else "CW", Ct=ct)
        for i, ((x, y), ct) in enumerate(zip(((1, 0), (0, 1), (-1, 0), (0, -1)), cts))
    ))  # fmt: skip
    assert list(control_effectiveness(geometry, b, d)[0, :]) == [b * ct for ct in cts]


@pytest.mark.parametrize(
    "name, layout", [("plus", rotors.plus_layout), ("x", rotors.x_layout), ("hexa", rotors.hexa_x_layout)]
)
def test_the_papers_layouts_as_geometries_give_todays_mixer(name, layout):
    omegas = list(sp.symbols(f"w1:{len(layout()) + 1}", real=True))
    today = rotors.derive_mixer(layout(), omegas, l, b, d)
    mixer = geometry_mixer(planar_geometry(name, "", layout()), omegas, l, b, d)
    assert mixer.matrix == today.matrix
    assert mixer.allocation == today.allocation
    assert mixer.omega_r == today.omega_r
    assert (mixer.U - today.U).applyfunc(sp.expand) == sp.zeros(4, 1)


def test_layout_directions_match_the_stated_correspondence():
    """Rotors 1 and 3 of the paper's layouts turn counter-clockwise: CCW here, yaw moment +d (nose right)."""
    geometry = layout_geometry("plus")
    assert [r.direction for r in geometry.rotors] == ["CCW", "CW", "CCW", "CW"]
    assert list(effectiveness(geometry, b, d)[5, :]) == [d, -d, d, -d]


def test_quad_vtail_tilted_axes_give_lateral_force():
    """The rear rotors' axes [0, +-0.707106, -0.707106] normalize to [0, +-1/sqrt(2), -1/sqrt(2)]."""
    geometry = builtin_geometry("quad_vtail")
    E = effectiveness(geometry, b, d)
    names = geometry.names
    half = sp.sqrt(2) / 2
    assert list(E[0, :]) == [0, 0, 0, 0]
    assert E[1, names.index("rear_left")] == half * b and E[1, names.index("rear_right")] == -half * b
    assert E[1, names.index("front_left")] == E[1, names.index("front_right")] == 0
    assert E[2, names.index("rear_left")] == -half * b and not geometry.planar


@pytest.mark.parametrize("name", ["hex_x", "octa_cox"])
def test_allocation_of_more_than_four_rotors_is_the_moore_penrose_inverse(name):
    geometry = builtin_geometry(name, scale=0.25)
    B, A = control_effectiveness(geometry, b, d), allocation(geometry, b, d)
    assert A.shape == (len(geometry.rotors), 4)
    zero = sp.zeros(*B.shape)
    assert (B * A * B - B).applyfunc(sp.simplify) == zero
    assert (A * B * A - A).applyfunc(sp.simplify) == sp.zeros(*A.shape)
    assert (B * A).applyfunc(sp.simplify) == sp.eye(4)
    assert ((A * B).T - A * B).applyfunc(sp.simplify) == sp.zeros(len(geometry.rotors))


@pytest.mark.parametrize("name", ["quad_x", "quad_wide", "quad_vtail"])
def test_allocation_of_four_rotors_is_the_exact_inverse(name):
    geometry = builtin_geometry(name)
    B, A = control_effectiveness(geometry, b, d), allocation(geometry, b, d)
    assert (A * B).applyfunc(sp.simplify) == sp.eye(4) == (B * A).applyfunc(sp.simplify)


def test_scale_multiplies_positions():
    unit, scaled = builtin_geometry("hex_x"), builtin_geometry("hex_x", scale=0.25)
    assert scaled.rotors[0].position == (0, sp.Rational(1, 4), 0)
    assert [tuple(4 * c for c in r.position) for r in scaled.rotors] == [r.position for r in unit.rotors]
    assert scaled.name == "hex_x" and scaled.key == "6x"


# -- bad geometries ---------------------------------------------------------------------------

QUAD = [
    {"name": "front_right", "position": [0.2, 0.2, 0.0], "direction": "CCW"},
    {"name": "rear_left", "position": [-0.2, -0.2, 0.0], "direction": "CCW"},
    {"name": "front_left", "position": [0.2, -0.2, 0.0], "direction": "CW"},
    {"name": "rear_right", "position": [-0.2, 0.2, 0.0], "direction": "CW"},
]


def px4_text(rotor_tables, default=None, info='key = "t"\ndescription = "test"', extra=""):
    """A PX4 geometry file: [info], [rotor_default] and one [[rotors]] table per dict."""
    default = {"axis": [0.0, 0.0, -1.0], "Ct": 1.0, "Cm": 0.05} if default is None else default
    lines = ["[info]", info, extra, "[rotor_default]", *(f"{k} = {shown(v)}" for k, v in default.items())]
    for table in rotor_tables:
        lines += ["[[rotors]]", *(f"{k} = {shown(v)}" for k, v in table.items())]
    return "\n".join(lines) + "\n"


def edited(i, **changes):
    """QUAD with rotor ``i``'s fields changed (None removes one)."""
    tables = [dict(t) for t in QUAD]
    tables[i].update(changes)
    tables[i] = {k: v for k, v in tables[i].items() if v is not None}
    return tables


BAD = {
    "three_rotors": (px4_text(QUAD[:3]), ["3 rotor(s)", "at least 4"]),
    "zero_axis": (px4_text(edited(2, axis=[0.0, 0.0, 0.0])), ["rotors[2] (front_left)", "axis is [0, 0, 0]"]),
    "all_clockwise": (
        px4_text([{**t, "direction": "CW"} for t in QUAD]),
        ["front_right, rear_left, front_left, rear_right", "rank 3", "yaw moment + 1/20 thrust is zero"],
    ),
    "in_a_line": (
        px4_text([{**t, "position": [x, 0.0, 0.0]} for t, x in zip(QUAD, (0.1, -0.1, 0.2, -0.2))]),
        ["rank 3", "roll moment is zero"],
    ),
    "duplicate_name": (
        px4_text(edited(3, name="rear_left")), ['rotors[3]: the name "rear_left" is used by rotors[1] too'],
    ),
    "unknown_rotor_key": (
        px4_text(edited(0, positon=[0.2, 0.2, 0.0], position=None)),
        ['rotors[0] (front_right): unknown key "positon" (did you mean "position"?)'],
    ),
    "unknown_default_key": (
        px4_text(QUAD, default={"axis": [0.0, 0.0, -1.0], "Kt": 1.0}), ['rotor_default: unknown key "Kt"'],
    ),
    "unknown_top_level_key": (px4_text(QUAD, extra="[mixer]\nx = 1"), ['unknown key "mixer"']),
    "bad_direction": (
        px4_text(edited(1, direction="clockwise")),
        ['rotors[1] (rear_left): direction "CLOCKWISE" is neither "CW" nor "CCW"'],
    ),
    "missing_position": (px4_text(edited(2, position=None)), ["rotors[2] (front_left): missing position"]),
    "missing_direction": (
        px4_text(edited(0, direction=None)), ["rotors[0] (front_right): missing direction"],
    ),
    "missing_name": (px4_text(edited(1, name=None)), ["rotors[1]: missing name"]),
    "position_of_two": (
        px4_text(edited(3, position=[0.2, 0.2])), ["rotors[3] (rear_right): position must be an array of three"],
    ),
    "position_text": (
        px4_text(edited(3, position=["0.2", 0.2, 0.0])), ['rotors[3] (rear_right): position[0] must be a number'],
    ),
    "negative_thrust_scale": (px4_text(edited(0, Ct=-1.0)), ["rotors[0] (front_right): Ct must be positive"]),
    "negative_cm": (px4_text(edited(0, Cm=-0.05)), ["rotors[0] (front_right): Cm must not be negative"]),
    "rotor_name_not_identifier": (px4_text(edited(0, name="front right")), ['"front right" must be an identifier']),
    "no_info": (px4_text(QUAD, info="").replace("[info]\n", ""), ["missing [info]"]),
}


@pytest.mark.parametrize("case", BAD)
def test_bad_geometry_file_is_refused_naming_the_file_and_the_rotor(case, tmp_path):
    text, fragments = BAD[case]
    path = tmp_path / f"{case}.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(GeometryError) as info:
        load_geometry(path)
    message = str(info.value)
    assert message.startswith(f"{path}: "), message
    for fragment in fragments:
        assert fragment in message, message
    assert isinstance(info.value, ValueError)


def test_bad_geometry_in_code_names_the_rotor():
    with pytest.raises(GeometryError, match='rotor "r1": direction "cw" is neither'):
        Rotor("r1", (1, 0, 0), "cw")
    with pytest.raises(GeometryError, match='rotor "r1": axis is'):
        Rotor("r1", (1, 0, 0), "CW", axis=(0, 0, 0))
    with pytest.raises(GeometryError, match='geometry "t": 2 rotor'):
        Geometry("t", "", (Rotor("a", (1, 0, 0), "CW"), Rotor("b", (-1, 0, 0), "CCW")))
    with pytest.raises(GeometryError, match="scale must be positive"):
        builtin_geometry("quad_x", scale=0)


def test_the_shipped_files_are_px4s_unchanged_with_the_licence():
    """The package data is the files of the shared data folder as PX4 wrote them, with PX4's BSD licence."""
    assert sorted(p.stem for p in SHIPPED.glob("*.toml")) == sorted(GEOMETRIES)
    licence = (SHIPPED / "LICENSE").read_text(encoding="utf-8")
    assert "PX4 Development Team" in licence and "Redistribution and use in source and binary forms" in licence
    assert "src/lib/mixer/MultirotorMixer/geometries/" in (SHIPPED / "README.md").read_text(encoding="utf-8")


# -- in an airframe file ----------------------------------------------------------------------


def airframe_text(extra: str) -> str:
    """OS4's parameter file with ``extra``: its top-level keys first, its tables (from the first ``[``) last."""
    os4 = (ROOT / "derive" / "airframes" / "os4.toml").read_text(encoding="utf-8")
    keys, bracket, tables = ("\n" + extra).partition("\n[")
    return f"{keys}\n{os4}\n{bracket}{tables}\n"


def test_airframe_with_rotor_tables_has_that_geometry(tmp_path):
    rotor_tables = px4_text(QUAD).split("[rotor_default]", 1)[1]
    path = tmp_path / "wide_frame.toml"
    path.write_text(airframe_text("[rotor_default]" + rotor_tables), encoding="utf-8")
    frame = load_airframe(path)
    assert frame.geometry is not None and frame.geometry.name == "wide_frame"
    assert frame.geometry.names == ("front_right", "rear_left", "front_left", "rear_right")
    assert frame.geometry.rotors[0].position == (sp.Rational(1, 5), sp.Rational(1, 5), 0)
    assert frame.geometry.description == frame.description


def test_airframe_pointing_at_a_px4_file_beside_it(tmp_path):
    (tmp_path / "quad_wide.toml").write_bytes((SHIPPED / "quad_wide.toml").read_bytes())
    path = tmp_path / "frame.toml"
    path.write_text(airframe_text('geometry = { file = "quad_wide.toml", scale = 2.0 }'), encoding="utf-8")
    geometry = load_airframe(path).geometry
    wide = builtin_geometry("quad_wide", scale=2)
    assert geometry.name == "quad_wide" and geometry.rotors == wide.rotors


@pytest.mark.parametrize(
    "extra, fragment",
    [
        ('geometry = { file = "nowhere.toml" }', "geometry.file: no such file"),
        ('geometry = { file = "quad_x.toml", scale = -1.0 }', "geometry.scale must be positive"),
        ('geometry = { file = "quad_x.toml", arm = 1.0 }', 'geometry: unknown key "arm"'),
        ('geometry = { file = "quad_x.toml" }\n[[rotors]]\nname = "a"', "both geometry and [[rotors]]"),
        ('[[rotors]]\nname = "a"\nposition = [1.0, 0.0, 0.0]', "rotors[0] (a): missing direction"),
    ],
)
def test_airframe_with_a_bad_geometry_is_refused_naming_it(tmp_path, extra, fragment):
    (tmp_path / "quad_x.toml").write_bytes((SHIPPED / "quad_x.toml").read_bytes())
    path = tmp_path / "frame.toml"
    path.write_text(airframe_text(extra), encoding="utf-8")
    with pytest.raises(AirframeError) as info:
        load_airframe(path)
    assert str(info.value).startswith(f"{path}: ") and fragment in str(info.value), str(info.value)


def test_airframe_without_a_geometry_has_none():
    assert builtin_airframe("os4").geometry is None


# -- models ---------------------------------------------------------------------------------


@pytest.mark.parametrize("variant", ["rigid", "quat"])
def test_a_layout_as_geometry_derives_the_same_model(variant):
    """The paper's X layout written as a geometry: its model is the built-in one where the frame is
    symmetric and every rotor's thrust scale is 1."""
    model, today = derive_model(variant, layout_geometry("x")), build_model(f"{variant}_x")
    assert model.name == today.name == f"{variant}_x"
    nominal = {S(n): 0 for n in ("Ixy", "Ixz", "Iyz")} | {S(f"Ct{i}"): 1 for i in range(1, 5)}
    assert (model.rhs.xreplace(nominal) - today.rhs).applyfunc(sp.simplify) == sp.zeros(model.nx, 1)
    assert model.mixer_matrix.xreplace(nominal) == today.mixer_matrix and model.allocation == today.allocation
    assert model.param_names == today.param_names + ("Ct1", "Ct2", "Ct3", "Ct4")


@pytest.mark.parametrize("variant, name", [("rigid", "hex_x"), ("quat", "octa_cox")])
def test_a_px4_geometry_derives_a_model_that_hovers_at_equal_speeds(variant, name):
    geometry = builtin_geometry(name, scale=0.25)
    model = derive_model(variant, geometry)
    n = len(geometry.rotors)
    assert model.name == f"{variant}_{name}" and model.layout == name and model.nu == n
    # Equal speeds: the moments cancel (as many CW as CCW, symmetric arms), thrust n b Omega^2 carries m g.
    rest = {s: 0 for s in model.x} | {S("qw"): 1} | {w: sp.sqrt(m * g / (n * b)) for w in model.u}
    nominal = {S(f"Ct{i}"): 1 for i in range(1, n + 1)}
    assert model.rhs.xreplace(rest | nominal).applyfunc(sp.simplify) == sp.zeros(model.nx, 1)
    assert (model.mixer_matrix.xreplace(nominal) * model.allocation).applyfunc(sp.simplify) == sp.eye(4)


def test_models_refuse_the_papers_variants():
    with pytest.raises(GeometryError, match="rigid and quat, not nearhover"):
        derive_model("nearhover", builtin_geometry("quad_x"))
