"""Frama-C EVA (Debian package frama-c-base) over every generated C file: no run-time error anywhere in
the operating envelope (derive/eva.py, docs/embedded.md, section "Proof of no run-time errors").

EVA is abstract interpretation: an analysis without alarms means no input in the envelope makes any
operation of the analysed code non-finite, index out of bounds or read an uninitialized value. The
48 runs (12 models, double and float, the general envelope and the step's) take about 60 s of CPU, so
they start in the background when the suite is collected (conftest.py), beside the MISRA check.
Seeded faults show that the check finds what it should, so it cannot pass by not running.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import sys

import background
import numpy as np
import pytest
from conftest import GENERATED_C, ROOT, require_tool

from derive import eva
from derive.airframes import AirframeError, builtin_airframe, parse_airframe
from derive.catalog import ALL_MODELS, build, default_airframe
from derive.params import OPTION_SECTIONS, PARAMS

NAME = "eva"
RUN = re.compile(
    r"^(?P<model>\w+) \((?P<precision>double|float), (?P<envelope>general|rk4, [^)]+)\): "
    r"(?P<alarms>\d+) alarms, (?P<verdict>.+)$",
    re.MULTILINE,
)
GUARD = "((t3 >= 1.0/1000000.0) ? ((1.0/t3)) : (((t3 <= -1.0/1000000.0) ? ((1.0/t3)) : (1000000.0))))"


def start_in_background() -> None:
    """Called by conftest.py when this file's tests are collected."""
    if shutil.which("frama-c"):
        background.start(NAME, lambda: ([sys.executable, "-m", "derive.eva", "--generated", str(GENERATED_C)], ROOT), _key)


def _key() -> str:
    """What the runs' output depends on: Frama-C's version, derive/ and templates/ (derive.eva renders
    its drivers and envelopes from the models and airframes) and generated/c."""
    version = subprocess.run(["frama-c", "-version"], capture_output=True, text=True, check=True).stdout
    sources = sorted((ROOT / "derive").rglob("*.py")) + sorted((ROOT / "derive").rglob("*.toml"))
    sources += sorted((ROOT / "templates").rglob("*.j2")) + sorted(GENERATED_C.iterdir())
    return background.digest(version, sys.version, *(p for p in sources if p.is_file()))


def test_eva_proves_every_generated_c_file_free_of_run_time_errors():
    require_tool("frama-c", "frama-c-base")
    start_in_background()
    status, output = background.result(NAME)
    runs = {(m["model"], m["precision"], m["envelope"].split(",")[0]): m for m in RUN.finditer(output)}
    expected = {(n, p, e) for n in ALL_MODELS for p in eva.PRECISIONS for e in ("general", "rk4")}
    assert set(runs) == expected, output[-4000:]
    not_proven = [m.group(0) for m in runs.values() if m["verdict"] != "proven" or m["alarms"] != "0"]
    assert not not_proven and status == 0, output[-8000:]
    # rk4's runs use the model's own airframe.
    for name in ALL_MODELS:
        envelope = runs[(name, "double", "rk4")]["envelope"]
        assert envelope == f"rk4, {builtin_airframe(default_airframe(name)).name}"


@pytest.mark.parametrize("precision", eva.PRECISIONS)
@pytest.mark.parametrize("name", ALL_MODELS)
def test_the_drivers_call_every_function_the_header_declares(name, precision):
    """Between them the two drivers call each function of the generated file once, every input set."""
    suffix = "_f32" if precision == "float" else ""
    header = (GENERATED_C / f"{name}.h").read_text(encoding="utf-8")
    declared = set(re.findall(rf"^void ({name}{suffix}_\w+)\(", header, re.MULTILINE))
    declared = {d for d in declared if (precision == "float") == d.startswith(f"{name}_f32_")}
    model = build(name)
    frame = builtin_airframe(default_airframe(name))
    texts = [eva.driver(model, precision).text, eva.driver(model, precision, frame).text]
    called = [c for text in texts for c in re.findall(rf"^        ({name}\w+)\(", text, re.MULTILINE)]
    assert sorted(called) == sorted(declared)
    functions = {fn.name: fn for fn in eva.analysed_functions(model, precision)}
    for text in texts:  # every element of every input array is given its interval before the call
        for block in text.split("\n    {\n")[1:]:
            called_name = re.search(rf"^        {name}{suffix}_(\w+)\(", block, re.MULTILINE).group(1)
            for a in functions[called_name].input_arrays():
                if a.shape == ():
                    assert re.search(rf"^        {a.name} = Frama_C_\w+_interval\(", block, re.MULTILINE), a.name
                    continue
                entries = re.findall(rf"^        {a.name}\[(\d+)\] = Frama_C_\w+_interval\(", block, re.MULTILINE)
                assert sorted(map(int, entries)) == list(range(a.size(model))), (name, called_name, a.name)


def _seeded(tmp_path, name: str, old: str, new: str):
    """The generated C of ``name`` with the first ``old`` in its f replaced by ``new``."""
    folder = tmp_path / "c"
    folder.mkdir()
    shutil.copy(GENERATED_C / f"{name}.h", folder)
    source = (GENERATED_C / f"{name}.c").read_text(encoding="utf-8")
    assert old in source
    (folder / f"{name}.c").write_text(source.replace(old, new, 1), encoding="utf-8")
    return folder


def test_a_seeded_unguarded_division_is_found(tmp_path):
    """rigid_x's f with the cos(theta) guard taken out: EVA must report the division in f."""
    require_tool("frama-c", "frama-c-base")
    folder = _seeded(tmp_path, "rigid_x", GUARD, "(1.0/t3)")
    result = eva.analyse(build("rigid_x"), "double", folder, tmp_path)
    assert result.finished, result.output[-3000:]
    assert [a for a in result.alarms if a.function == "rigid_x_f" and "div_double" in a.text], result.alarms


def test_the_guard_written_with_fabs_is_not_provable(tmp_path):
    """Why the printer splits |c| >= k into two comparisons: EVA does not narrow t3 through fabs, so
    ``fabs(t3) >= 1e-6 ? 1/t3 : 1e6`` (the old form, the same result for every input) gives an alarm."""
    require_tool("frama-c", "frama-c-base")
    old_form = "((fabs(t3) >= 1.0/1000000.0) ? ((1.0/t3)) : (1000000.0))"
    folder = _seeded(tmp_path, "rigid_x", GUARD, old_form)
    result = eva.analyse(build("rigid_x"), "double", folder, tmp_path)
    assert result.finished and any(a.function == "rigid_x_f" for a in result.alarms), result.alarms


def test_a_seeded_out_of_bounds_read_is_found(tmp_path):
    """rigid_x's f reading x[12] of a 12-element state: EVA must report the access."""
    require_tool("frama-c", "frama-c-base")
    folder = _seeded(tmp_path, "rigid_x", "    const double x_phi = x[3];", "    const double x_phi = x[12];")
    result = eva.analyse(build("rigid_x"), "double", folder, tmp_path)
    assert [a for a in result.alarms if a.function == "rigid_x_f" and "out of bounds" in a.text], result.alarms


def test_short_alarms_and_the_summary_are_both_read():
    """An alarm printed on its Warning line is parsed, and a summary counting more alarms than were
    parsed (or unproven properties) is itself an alarm."""
    output = (
        "[eva:alarm] t.c:2: Warning: accessing out of bounds index. assert i < 3;\n"
        "[eva] done for function g\n"
        "  No errors or warnings raised during the analysis.\n  2 functions analyzed (out of 2): 100% coverage.\n"
        "  2 alarms generated by the analysis:\n"
    )
    alarms, finished = eva.parse(output, "int a[3];\nvoid g(void) { }\n", "t.c", 2)
    assert finished and alarms[0] == eva.Alarm("g", 2, "accessing out of bounds index. assert i < 3;")
    assert len(alarms) == 2 and alarms[1].function == "?"


def test_an_analysis_that_does_not_run_is_not_proven(tmp_path):
    """A generated file that does not preprocess (a missing header) is a failure, never a pass."""
    require_tool("frama-c", "frama-c-base")
    folder = tmp_path / "c"
    folder.mkdir()
    shutil.copy(GENERATED_C / "table6_plus_f32.c", folder)
    result = eva.analyse(build("table6_plus"), "float", folder, tmp_path)
    assert not result.finished and not result.proven


# -- the envelope: declared once, equal to what the loader accepts, and what docs/embedded.md says ---


@pytest.mark.parametrize("name", ALL_MODELS)
def test_the_envelope_bounds_every_input_and_the_loader_s_parameter_ranges(name):
    model = build(name)
    bounds = eva.envelope(model)
    assert [len(bounds[a]) for a in ("x", "u", "p")] == [model.nx, model.nu, model.npar]
    declared = {p.name: p for p in (*PARAMS, *(p for s in OPTION_SECTIONS.values() for p in s))}
    for q, r in zip(model.params, bounds["p"], strict=True):
        if (q.name, name) != ("Jr", "quat_x_dc"):
            assert (r.low, r.high) == (declared[q.name].low, declared[q.name].high), q.name
    if name == "quat_x_dc":  # the DC motor divides by Jr: the envelope's lowest Jr is the loader's
        low = bounds["p"][[q.name for q in model.params].index("Jr")].low
        assert low > 0 and _dc_airframe_with_jr(low)["Jr"] == low
        with pytest.raises(AirframeError, match="Jr"):
            _dc_airframe_with_jr(low / 2)
    for r in (*bounds["x"], *bounds["u"]):
        assert r.low < r.high and math.isfinite(r.low) and math.isfinite(r.high)


@pytest.mark.parametrize("name", ALL_MODELS)
def test_the_step_envelope_holds_the_airframe_and_its_rotor_speeds(name):
    model = build(name)
    frame = builtin_airframe(default_airframe(name))
    step = eva.step_envelope(model, frame)
    for q, value, r in zip(model.params, frame.values_for(model.params), step["p"], strict=True):
        assert r.low <= value <= r.high, q.name
    rotors = [r for q, r in zip((*model.states, *model.inputs), (*step["x"], *step["u"])) if q.name.startswith("Omega")
              and not q.name.endswith("_cmd")]  # fmt: skip
    assert rotors and all((r.low, r.high) == (0.0, frame["Omega_max"]) for r in rotors)
    assert (step["dt"][0].low, step["dt"][0].high) == (0.0, 0.01)


@pytest.mark.parametrize("name", ["rigid_plus", "rigid_x", "rigid_x_real", "quat_x"])
def test_only_the_float_euler_step_jacobians_get_the_narrower_range(name):
    """The rigid models' float rk4_jacobians and rk4_and_jacobians see theta within 75 degrees and rates
    within 20 rad/s; their rk4, their double twins and quat_x (no cos(theta) map) keep the step envelope."""
    model, frame = build(name), builtin_airframe(default_airframe(name))
    for precision in ("double", "float"):
        text = eva.driver(model, precision, frame).text
        blocks = text.split("\n    {\n")[1:]
        called = [re.search(r"^        \w+?_(rk4\w*)\(", block, re.MULTILINE).group(1) for block in blocks]
        assert sorted(called) == ["rk4", "rk4_and_jacobians", "rk4_jacobians"], called
        for function, block in zip(called, blocks, strict=True):
            narrow = name.startswith("rigid") and precision == "float" and function != "rk4"
            for index, (state, r) in enumerate(zip(model.state_names, eva.step_envelope(model, frame)["x"], strict=True)):
                expected = eva.EULER_FLOAT_STEP_JACOBIANS.get(state, r) if narrow else r
                pattern = rf"^        x\[{index}\] = Frama_C_\w+_interval\(([^,]+), ([^)]+)\);"
                low, high = re.search(pattern, block, re.MULTILINE).groups()
                assert float(low.rstrip("F")) == pytest.approx(expected.low, rel=1e-7), (precision, function, state)
                assert float(high.rstrip("F")) == pytest.approx(expected.high, rel=1e-7), (precision, function, state)


def _dc_airframe_with_jr(value: float):
    import tomllib

    data = tomllib.loads((ROOT / "derive" / "airframes" / "ferry_tutorial.toml").read_text(encoding="utf-8"))
    data["parameters"]["Jr"]["value"] = value
    return parse_airframe(data, "frame.toml")


def test_without_a_motor_section_rk4_s_rotors_reach_twice_the_hover_speed():
    frame = builtin_airframe("bresciani")
    step = eva.step_envelope(build("table6_plus"), frame)
    assert {(r.low, r.high) for r in step["u"]} == {(0.0, 2 * frame.hover_speed())}


def test_an_unknown_quantity_has_no_envelope():
    from dataclasses import replace

    model = build("table6_plus")
    renamed = replace(model.states[0], name="altitude")
    with pytest.raises(ValueError, match=r"table6_plus: no envelope for \['altitude'\]"):
        eva.envelope(replace(model, states=(renamed, *model.states[1:])))


def test_the_loader_refuses_a_dc_motor_airframe_without_rotor_inertia():
    """The envelope's narrowed Jr is what the loader enforces: Jr = 0 divides by zero in the DC motor."""
    import tomllib

    data = tomllib.loads((ROOT / "derive" / "airframes" / "ferry_tutorial.toml").read_text(encoding="utf-8"))
    data["parameters"]["Jr"]["value"] = 0.0
    with pytest.raises(AirframeError, match=r"parameters\.Jr \(with \[dc_motor\]\): must be positive"):
        parse_airframe(data, "frame.toml")
    del data["dc_motor"]  # without the DC motor, Jr = 0 (no gyroscopic effect) stays allowed
    assert parse_airframe(data, "frame.toml")["Jr"] == 0.0


def _readme_section() -> str:
    """docs/embedded.md's section "Proof of no run-time errors" (it was README's)."""
    text = (ROOT / "docs" / "embedded.md").read_text(encoding="utf-8")
    start = text.index("## Proof of no run-time errors")
    end = text.find("\n## ", start + 1)
    return text[start : end if end >= 0 else len(text)]


def test_readme_states_the_envelope():
    section = _readme_section()
    rows = dict(re.findall(r"^\| `([^`]+)`[^|]*\| ([^|]+) \|", section, re.MULTILINE))
    for names, r in _quantity_groups().items():
        assert names in rows, names
        assert rows[names].strip() == f"{_plain(r.low)} to {_plain(r.high)}", names
    assert rows["U"].strip() == f"{_plain(eva.GENERALIZED.low)} to {_plain(eva.GENERALIZED.high)}"
    assert rows["dt"].strip() == f"{_plain(eva.STEP.low)} to {_plain(eva.STEP.high)}"
    narrowed: dict[eva.Range, list[str]] = {}
    for name, r in eva.EULER_FLOAT_STEP_JACOBIANS.items():
        narrowed.setdefault(r, []).append(name)
    for r, names in narrowed.items():
        assert rows[", ".join(names)].strip() == f"{_plain(r.low)} to {_plain(r.high)}", names
    assert "from half to twice the airframe's value" in section and eva.STEP_PARAMETER_FACTOR == 2.0
    assert "python -m derive.eva" in section and "make eva" in section


def _quantity_groups() -> dict[str, eva.Range]:
    groups: dict[eva.Range, list[str]] = {}
    for name, r in eva.QUANTITIES.items():
        groups.setdefault(r, []).append(name)
    return {", ".join(names): r for r, names in groups.items()}


def _plain(value: float) -> str:
    if value == round(value) and abs(value) < 1e4:
        return str(int(value))
    return f"{value:.4g}".replace("e+0", "e").replace("e+", "e").replace("e-0", "e-")


# -- what docs/embedded.md says happens outside the envelope, checked on the compiled C ----------------------


def test_outside_the_envelope_the_outputs_are_what_readme_says(libraries):
    c, f32 = libraries["double"], libraries["float"]
    model = build("rigid_x")
    p = np.array(builtin_airframe().values)
    x = np.zeros(model.nx)
    u = np.full(model.nu, builtin_airframe().hover_speed())
    # a NaN input gives NaN outputs (nothing is checked or replaced)
    x_nan = x.copy()
    x_nan[3] = np.nan
    assert np.isnan(c.evaluate(model, "f", x_nan, u, p)[0]).any()
    # theta at exactly 90 degrees: large but finite (the cos(theta) guard)
    x_up = x.copy()
    x_up[4], x_up[11] = np.pi / 2, 1.0
    assert np.isfinite(c.evaluate(model, "f", x_up, u, p)[0]).all()
    # a parameter the loader refuses, m = 0: division by zero, non-finite accelerations
    p_zero = p.copy()
    p_zero[0] = 0.0
    assert not np.isfinite(c.evaluate(model, "f", x, u, p_zero)[0]).all()
    # float rk4 beyond its envelope: OS4 with the loader's smallest inertias, 1e-12 kg m^2, and one
    # rotor at 1e5 rad/s, dt = 10 ms (f there is finite; double rk4 too)
    p_tiny = p.copy()
    p_tiny[2:5] = [1e-12, 1e-12, 1e-12]
    parse_airframe(_os4_with_inertias(1e-12), "tiny.toml")  # the loader accepts it
    corner = np.array([1e5, 0.0, 0.0, 0.0])
    assert np.isfinite(f32.evaluate(model, "f", x, corner, p_tiny)[0]).all()
    assert not np.isfinite(f32.evaluate(model, "rk4", x, corner, p_tiny, 0.01)[0]).all()
    assert np.isfinite(c.evaluate(model, "rk4", x, corner, p_tiny, 0.01)[0]).all()
    # a state beyond float's range squared: 2e19 rad/s overflows the float gyroscopic products
    x_fast = x.copy()
    x_fast[9:12] = 2e19
    assert not np.isfinite(f32.evaluate(model, "f", x_fast, u, p)[0]).all()
    assert np.isfinite(c.evaluate(model, "f", x_fast, u, p)[0]).all()


def _os4_with_inertias(value: float) -> dict:
    import tomllib

    data = tomllib.loads((ROOT / "derive" / "airframes" / "os4.toml").read_text(encoding="utf-8"))
    for key in ("Ixx", "Iyy", "Izz"):
        data["parameters"][key] = {"value": value, "unit": "kg m^2", "source": "test"}
    return data
