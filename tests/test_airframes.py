"""Parameter files: the packaged ones load; each kind of bad file is rejected with its own message."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from derive.airframes import AIRFRAMES, AirframeError, builtin_airframe, load_airframe, parse_airframe

GOOD = {
    "m": ("0.650", "kg"), "l": ("0.23", "m"), "Ixx": ("7.5e-3", "kg m^2"), "Iyy": ("7.5e-3", "kg m^2"),
    "Izz": ("1.3e-2", "kg m^2"), "Jr": ("6e-5", "kg m^2"), "b": ("3.13e-5", "N s^2"),
    "d": ("7.5e-7", "N m s^2"), "Ax": ("0.1", "kg/s"), "Ay": ("0.1", "kg/s"), "Az": ("0.1", "kg/s"),
    "g": ("9.81", "m/s^2"),
}  # fmt: skip


def toml_text(overrides=None, drop=(), extra_lines="", header='name = "test"\n'):
    """A parameter file built line by line; ``overrides`` maps a key to its whole entry text."""
    overrides = overrides or {}
    lines = [header, "[parameters]"]
    for key, (value, unit) in GOOD.items():
        if key in drop:
            continue
        lines.append(f"{key} = " + overrides.get(key, f'{{ value = {value}, unit = "{unit}", source = "test" }}'))
    return "\n".join(lines) + "\n" + extra_lines


@pytest.mark.parametrize("name", AIRFRAMES)
def test_builtin_airframes_load(name):
    frame = builtin_airframe(name)
    assert len(frame.values) == 12 and all(s.strip() for s in frame.sources)


def test_os4_values_and_hover_speed():
    frame = builtin_airframe("os4")
    # Closed form from the OS4 values (m 0.650 kg, g 9.81 m/s^2, b 3.13e-5 N s^2):
    # sqrt(0.650 * 9.81 / (4 * 3.13e-5)) = 225.68 rad/s.
    assert frame.hover_speed() == pytest.approx(226.0, abs=0.5)
    assert frame["Ax"] == frame["Ay"] == frame["Az"] == 0.1  # the seed paper's air resistance


def test_unit_conversion_rpm_and_grams(tmp_path):
    text = toml_text(
        {
            "m": '{ value = 650, unit = "g", source = "t" }',
            "b": f'{{ value = {3.13e-5 * (2 * math.pi / 60) ** 2!r}, unit = "N/rpm^2", source = "t" }}',
            "Ixx": '{ value = 75000, unit = "g cm^2", source = "t" }',
        }
    )
    path = tmp_path / "units.toml"
    path.write_text(text)
    frame = load_airframe(path)
    assert frame["m"] == pytest.approx(0.650)
    assert frame["b"] == pytest.approx(3.13e-5, rel=1e-12)
    assert frame["Ixx"] == pytest.approx(7.5e-3)


BAD_FILES = [
    # (description, file text, message pattern naming the key and the problem)
    ("negative mass", toml_text({"m": '{ value = -1.0, unit = "kg", source = "t" }'}), r"parameters\.m: must be positive"),
    ("zero inertia", toml_text({"Iyy": '{ value = 0, unit = "kg m^2", source = "t" }'}), r"parameters\.Iyy: must be positive"),
    ("negative thrust coefficient", toml_text({"b": '{ value = -3e-5, unit = "N s^2", source = "t" }'}), r"parameters\.b: must be positive"),
    ("negative air resistance", toml_text({"Ax": '{ value = -0.1, unit = "kg/s", source = "t" }'}), r"parameters\.Ax: must not be negative"),
    ("missing key", toml_text(drop=("Jr",)), r"parameters\.Jr: missing"),
    ("unknown key", toml_text(extra_lines='mass2 = { value = 1, unit = "kg", source = "t" }\n'), r"parameters\.mass2: unknown parameter"),
    ("not finite", toml_text({"d": '{ value = nan, unit = "N m s^2", source = "t" }'}), r"parameters\.d: value must be finite"),
    ("infinite", toml_text({"l": '{ value = inf, unit = "m", source = "t" }'}), r"parameters\.l: value must be finite"),
    ("unknown unit", toml_text({"l": '{ value = 0.23, unit = "furlong", source = "t" }'}), r'parameters\.l: unknown unit "furlong"; a length takes "m", "cm", "mm"'),
    ("wrong dimension", toml_text({"Ixx": '{ value = 0.0075, unit = "kg", source = "t" }'}), r'parameters\.Ixx: unit "kg" is a mass, but Ixx is a moment of inertia'),
    ("missing unit", toml_text({"g": '{ value = 9.81, source = "t" }'}), r'parameters\.g: missing field "unit"'),
    ("missing source", toml_text({"g": '{ value = 9.81, unit = "m/s^2" }'}), r'parameters\.g: missing field "source"'),
    ("empty source", toml_text({"g": '{ value = 9.81, unit = "m/s^2", source = " " }'}), r"parameters\.g: source must be a non-empty string"),
    ("value is text", toml_text({"m": '{ value = "heavy", unit = "kg", source = "t" }'}), r"parameters\.m: value must be a number"),
    ("value is boolean", toml_text({"m": '{ value = true, unit = "kg", source = "t" }'}), r"parameters\.m: value must be a number"),
    ("unknown field", toml_text({"m": '{ value = 1, unit = "kg", source = "t", tolerance = 0.1 }'}), r"parameters\.m: unknown field\(s\) \['tolerance'\]"),
    ("bare number", toml_text({"m": "0.65"}), r"parameters\.m: expected a table"),
    ("impossible inertia", toml_text({"Izz": '{ value = 0.1, unit = "kg m^2", source = "t" }'}), r"parameters\.Izz: 0\.1 exceeds the sum of the other two principal moments"),
    ("no parameters table", 'name = "x"\n', r"missing top-level key 'parameters'"),
    ("unknown top-level key", toml_text(header='name = "x"\nmodel = "rigid"\n'), r"unknown top-level key\(s\) \['model'\]"),
    ("invalid TOML", "name = \n[parameters", r"not valid TOML"),
    ("overflows in SI", toml_text({"b": '{ value = 1e307, unit = "N/rpm^2", source = "t" }'}), r"parameters\.b: 1e\+307 N/rpm\^2 overflows to infinity"),
]


@pytest.mark.parametrize("what, text, pattern", BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_parameter_file_is_rejected_naming_file_key_and_problem(tmp_path, what, text, pattern):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(AirframeError) as info:
        load_airframe(path)
    message = str(info.value)
    assert message.startswith(str(path)), message
    assert re.search(pattern, message), message


def test_bad_file_messages_are_all_distinct(tmp_path):
    messages = set()
    for i, (_, text, _) in enumerate(BAD_FILES):
        path = tmp_path / f"bad{i}.toml"
        path.write_text(text)
        with pytest.raises(AirframeError) as info:
            load_airframe(path)
        messages.add(str(info.value).removeprefix(str(path)))
    assert len(messages) == len(BAD_FILES)


def test_a_folder_instead_of_a_file_is_a_clear_error(tmp_path):
    with pytest.raises(AirframeError, match=r"is a folder, not a parameter file; give the path of a \.toml file"):
        load_airframe(tmp_path)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(AirframeError, match=r"no such parameter file"):
        load_airframe(tmp_path / "absent.toml")


# -- files in tests/data/bad_airframes: each wrong in one way, each with its own message -------------

BAD_AIRFRAME_DIR = Path(__file__).resolve().parent / "data" / "bad_airframes"
ROOT_AIRFRAMES = Path(__file__).resolve().parent.parent / "derive" / "airframes"
#: file -> a pattern its message must match: what is wrong and what would be right.
BAD_AIRFRAME_FILES = {
    "mass_1e300.toml": r"parameters\.m: 1e\+300 kg is outside the plausible range 0\.001 to 10000 kg \(from 1 g",
    "mass_1e-300.toml": r"parameters\.m: 1e-300 kg is outside the plausible range 0\.001 to 10000 kg",
    "inertias_1e300.toml": r"parameters\.Ixx: 1e\+300 kg m\^2 is outside the plausible range 1e-12 to 1e\+06 kg m\^2",
    "thrust_coefficient_1e300.toml": r"parameters\.b: 1e\+300 N s\^2 is outside the plausible range 1e-12 to 10 N s\^2",
    "hover_out_of_reach.toml": r"parameters m, g and b give the hover rotor speed sqrt\(m g / \(4 b\)\) = 1\.566e\+08 rad/s, outside the plausible range 1 to 100000 rad/s",
    "zero_gravity.toml": r"parameters\.g: must be positive, got 0",
    "description_table.toml": r"description must be a string, e\.g\. description = \"\.\.\.\", got the table \{ a = 1 \}",
    "name_number.toml": r"name must be a non-empty string, e\.g\. name = \"\.\.\.\", got the integer 42",
    "parameters_array.toml": r"parameters must be a table \(\[parameters\] followed by lines such as m = \{ value",
    "empty.toml": r"no keys at all \(the file is empty or only comments\); a parameter file needs name = \"\.\.\.\" and a \[parameters\] table with m, l, Ixx",
    "only_comments.toml": r"no keys at all \(the file is empty or only comments\)",
    "latin1.toml": r"not UTF-8 text \(invalid start byte\); TOML files are UTF-8",
    "mass_huge_integer.toml": r"parameters\.m: 10{400} is too large for a floating-point number",
    "name_comment_terminator.toml": r"name \"x \*/ int oops; /\*\" contains '\*/'; it is copied into comments of the generated C",
    "motor_unknown_key.toml": r"motor\.torque: unknown parameter; \[motor\] holds \['tau_m', 'Omega_min', 'Omega_max'\]",
}  # fmt: skip


def test_every_bad_airframe_file_has_an_expected_message():
    assert sorted(p.name for p in BAD_AIRFRAME_DIR.iterdir()) == sorted(BAD_AIRFRAME_FILES)


@pytest.mark.parametrize("name", sorted(BAD_AIRFRAME_FILES))
def test_bad_airframe_file_is_rejected_with_its_message(name):
    path = BAD_AIRFRAME_DIR / name
    with pytest.raises(AirframeError) as info:
        load_airframe(path)
    message = str(info.value)
    assert message.startswith(f"{path}: "), message
    assert re.search(BAD_AIRFRAME_FILES[name], message), message


def test_a_file_with_a_utf8_byte_order_mark_loads_as_without_it():
    """Windows editors start UTF-8 files with EF BB BF; the file is the built-in OS4 with one."""
    path = Path(__file__).resolve().parent / "data" / "byte_order_mark_airframe.toml"
    assert path.read_bytes().startswith(b"\xef\xbb\xbf")
    assert load_airframe(path).values == builtin_airframe("os4").values


def test_the_hover_speed_in_the_message_is_the_closed_form():
    # hover_out_of_reach.toml: m = 1e4 kg, g = 9.81 m/s^2, b = 1e-12 N s^2.
    assert f"{math.sqrt(1e4 * 9.81 / (4 * 1e-12)):.4g}" == "1.566e+08"


@pytest.mark.parametrize(
    "call, pattern",
    [
        (lambda: load_airframe(None), r"expected the path of a parameter file \(str or os\.PathLike\), got None"),
        (lambda: load_airframe(42), r"expected the path of a parameter file .* got 42"),
        (lambda: parse_airframe(None, "here"), r"here: expected a TOML document \(a dict of name, description, parameters\), got NoneType"),
        (lambda: load_airframe(""), r"the path of the parameter file is empty; give a TOML file, or load a built-in airframe os4, bresciani, ferry_tutorial, iris, hexa_x, octa_coax"),
        (lambda: load_airframe("OS4"), r"OS4: no such parameter file \(the built-in airframes os4, bresciani, ferry_tutorial, iris, hexa_x, octa_coax are loaded with builtin_airframe\(name\)\)"),
        (lambda: builtin_airframe("OS4"), r'unknown built-in airframe "OS4" \(did you mean "os4"\? names are case-sensitive\); choose from os4, bresciani, ferry_tutorial, iris, hexa_x, octa_coax'),
    ],
    ids=["load None", "load int", "parse None", "load empty path", "load a name", "builtin wrong case"],
)  # fmt: skip
def test_api_rejects_wrong_arguments_with_airframe_error(call, pattern):
    with pytest.raises(AirframeError, match=pattern):
        call()


def test_wrong_types_at_the_top_level_are_rejected():
    with pytest.raises(AirframeError, match=r"x: description must be a string"):
        parse_airframe({"name": "n", "description": ["a"], "parameters": {}}, "x")
    with pytest.raises(AirframeError, match=r"x: name must be a non-empty string"):
        parse_airframe({"name": " ", "parameters": {}}, "x")


# Real vehicles far from OS4 must pass the plausibility ranges.
# Crazyflie 2.0: J. Foerster, "System identification of the Crazyflie 2.0 nano quadrocopter", ETH
# Zurich bachelor thesis, 2015 (diagonal of the inertia; kf, km per rpm^2; arm from motor to centre).
CRAZYFLIE = {
    "m": ("0.027", "kg"), "l": ("46", "mm"), "Ixx": ("1.657e-5", "kg m^2"), "Iyy": ("1.666e-5", "kg m^2"),
    "Izz": ("2.926e-5", "kg m^2"), "Jr": ("0", "kg m^2"), "b": ("3.16e-10", "N/rpm^2"),
    "d": ("7.94e-12", "N m/rpm^2"), "Ax": ("0", "kg/s"), "Ay": ("0", "kg/s"), "Az": ("0", "kg/s"),
    "g": ("9.81", "m/s^2"),
}  # fmt: skip
# PX4 Iris (PX4 SITL gazebo-classic models/iris): motorConstant 5.84e-6 N/(rad/s)^2 and
# momentConstant 0.06 m, so d = 0.06 * 5.84e-6; the longer arm 0.22 m.
IRIS = {
    "m": ("1.5", "kg"), "l": ("0.22", "m"), "Ixx": ("0.029125", "kg m^2"), "Iyy": ("0.029125", "kg m^2"),
    "Izz": ("0.055225", "kg m^2"), "Jr": ("0", "kg m^2"), "b": ("5.84e-6", "N/(rad/s)^2"),
    "d": ("3.504e-7", "N m/(rad/s)^2"), "Ax": ("0", "kg/s"), "Ay": ("0", "kg/s"), "Az": ("0", "kg/s"),
    "g": ("9.81", "m/s^2"),
}  # fmt: skip


@pytest.mark.parametrize("values", [CRAZYFLIE, IRIS], ids=["crazyflie", "iris"])
def test_real_vehicles_far_from_os4_are_plausible(tmp_path, values):
    lines = ['name = "t"', "[parameters]"]
    lines += [f'{k} = {{ value = {v}, unit = "{u}", source = "t" }}' for k, (v, u) in values.items()]
    path = tmp_path / "vehicle.toml"
    path.write_text("\n".join(lines) + "\n")
    frame = load_airframe(path)
    # Hover speed from the closed form sqrt(m g / (4 b)), b in SI (rpm -> rad/s: 60 / (2 pi)).
    b_si = float(values["b"][0]) * (60 / (2 * math.pi)) ** 2 if values["b"][1] == "N/rpm^2" else float(values["b"][0])
    assert frame.hover_speed() == pytest.approx(math.sqrt(float(values["m"][0]) * 9.81 / (4 * b_si)), rel=1e-12)


def test_every_parameter_dimension_has_units():
    from derive.airframes import _UNITS
    from derive.params import PARAMS

    for p in PARAMS:
        assert next(iter(_UNITS[p.dimension])) == p.unit, p.name  # the SI unit comes first


# -- ci95 and base: what derive.identify writes -------------------------------------------------------


def test_an_entry_may_carry_its_confidence_interval(tmp_path):
    path = tmp_path / "ci.toml"
    path.write_text(toml_text({"b": '{ value = 3.13e-5, unit = "N s^2", ci95 = [3.1e-5, 3.2e-5], source = "t" }'}))
    assert load_airframe(path)["b"] == 3.13e-5


@pytest.mark.parametrize(
    "ci95, pattern",
    [("[3.2e-5, 3.3e-5]", r"parameters\.b: ci95 \[3\.2e-05, 3\.3e-05\] does not hold the value 3\.13e-05"),
     ("[3.1e-5]", r"parameters\.b: ci95 must be \[low, high\], two finite numbers in the entry's unit \(N s\^2\), got \[3\.1e-05\]"),
     ('["a", 1]', r"parameters\.b: ci95 must be \[low, high\]"),
     ("[nan, 1.0]", r"parameters\.b: ci95 must be \[low, high\]")],
    ids=["not holding the value", "one number", "text", "nan"],
)  # fmt: skip
def test_a_bad_confidence_interval_is_refused(tmp_path, ci95, pattern):
    path = tmp_path / "ci.toml"
    path.write_text(toml_text({"b": f'{{ value = 3.13e-5, unit = "N s^2", ci95 = {ci95}, source = "t" }}'}))
    with pytest.raises(AirframeError, match=pattern):
        load_airframe(path)


def _fragment(tmp_path: Path, text: str, name: str = "fragment.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_fragment_replaces_the_entries_of_its_base(tmp_path):
    """base = "ferry_tutorial": the fragment's b, tau_m and name; everything else the built-in's."""
    path = _fragment(tmp_path, 'base = "ferry_tutorial"\nname = "mine"\n[parameters]\n'
                     'b = { value = 1.2e-7, unit = "N s^2", source = "stand" }\n'
                     '[motor]\ntau_m = { value = 20, unit = "ms", source = "steps" }\n')  # fmt: skip
    frame, base = load_airframe(path), builtin_airframe("ferry_tutorial")
    assert (frame.name, frame["b"], frame.source("b"), frame["tau_m"]) == ("mine", 1.2e-7, "stand", 0.02)
    assert frame.description == base.description
    for key in ("m", "d", "Omega_max", "R_int", "Kt"):
        assert frame[key] == base[key] and frame.source(key) == base.source(key), key


def test_a_fragment_on_a_file_beside_it_and_a_chain_of_bases(tmp_path):
    (tmp_path / "frames").mkdir()
    _fragment(tmp_path / "frames", 'base = "os4"\n[parameters]\nm = { value = 0.7, unit = "kg", source = "scale" }\n',
              "heavier.toml")  # fmt: skip
    path = _fragment(tmp_path, 'base = "frames/heavier.toml"\n[parameters]\nl = { value = 0.3, unit = "m", source = "rule" }\n')
    frame = load_airframe(path)
    assert (frame["m"], frame["l"], frame["b"], frame.name) == (0.7, 0.3, builtin_airframe("os4")["b"], "OS4")


def test_the_base_argument_merges_a_fragment_that_names_none(tmp_path):
    path = _fragment(tmp_path, '[parameters]\nb = { value = 3e-5, unit = "N s^2", source = "t" }\n')
    with pytest.raises(AirframeError, match=r"missing top-level key \"name\" \(or, for a fragment of another airframe"):
        load_airframe(path)
    assert load_airframe(path, base="os4")["b"] == 3e-5
    assert load_airframe(path, base=ROOT_AIRFRAMES / "bresciani.toml")["m"] == 1.0


@pytest.mark.parametrize(
    "text, pattern",
    [('base = "os5"\n', r'fragment\.toml: base "os5" is neither a built-in airframe \(did you mean "os4"\?\)'),
     ("base = 4\n", r"fragment\.toml: base must be a built-in airframe .* got the integer 4"),
     ('base = "absent.toml"\n', r"absent\.toml: no such parameter file"),
     ('base = "fragment.toml"\n', r'fragment\.toml: base "fragment\.toml": the bases loop back to \S+fragment\.toml'),
     ('base = "os4"\n[battery]\nR_int = { value = 0.1, unit = "ohm", source = "t" }\n',
      r"fragment\.toml: battery\.n_cells: missing \(a \[battery\] section needs all of"),
     ('base = "os4"\n[parameters]\nb = { value = 1e-10, unit = "N s^2", source = "t" }\n',
      r"fragment\.toml: parameters m, g and b give the hover rotor speed"),
     ('base = "os4"\n[parameters]\nmass = { value = 1, unit = "kg", source = "t" }\n',
      r"fragment\.toml: parameters\.mass: unknown parameter")],
    ids=["unknown name", "not a string", "missing file", "a loop", "incomplete new section", "implausible together",
         "unknown key"],
)  # fmt: skip
def test_a_bad_fragment_is_refused_naming_it(tmp_path, text, pattern):
    with pytest.raises(AirframeError, match=pattern):
        load_airframe(_fragment(tmp_path, text))


def test_a_bad_base_is_refused_naming_the_base(tmp_path):
    _fragment(tmp_path, toml_text({"m": '{ value = -1, unit = "kg", source = "t" }'}), "base.toml")
    with pytest.raises(AirframeError, match=r"base\.toml: parameters\.m: must be positive"):
        load_airframe(_fragment(tmp_path, 'base = "base.toml"\n'))
