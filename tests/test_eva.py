"""Frama-C EVA (Debian package frama-c-base) over every generated C file: no run-time error anywhere in
the operating envelope (derive/eva.py, docs/embedded.md, section "Proof of no run-time errors").

EVA is abstract interpretation: an analysis without alarms means no input in the envelope makes any
operation of the analysed code non-finite, index out of bounds or read an uninitialized value. The
48 plant runs (12 models, double and float, the general envelope and the step's) take about 60 s of
CPU, the 96 controller runs (each model's PID and LQR, double and float, the general envelope and
the defaults) about 170 s, so they start in the background when the suite is collected
(conftest.py), beside the MISRA check. Seeded faults show that the check finds what it should, so it
cannot pass by not running.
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

from derive import controllers, eva
from derive.airframes import AirframeError, builtin_airframe, parse_airframe
from derive.catalog import ALL_MODELS, build, default_airframe
from derive.params import OPTION_SECTIONS, PARAMS, thrust_scales

NAME = "eva"
RUN = re.compile(
    r"^(?P<model>\w+) \((?P<precision>double|float), (?P<envelope>general|defaults|rk4, [^)]+)\): "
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
    its drivers and envelopes from the models, their controllers (derive/controllers/) and the
    airframes; templates/eva/ holds the drivers' templates) and generated/c (the plants' and the
    controllers' C)."""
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
    expected |= {(s.prefix, p, e) for n in ALL_MODELS for s in controllers.systems(build(n)) for p in eva.PRECISIONS
                 for e in ("general", "defaults")}  # fmt: skip
    assert len(expected) == 4 * len(ALL_MODELS) * 3 and set(runs) == expected, output[-4000:]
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


# -- the controllers: drivers, cases, seeded faults ---------------------------------------------------


def _systems():
    """(model, controller) for every model's generated controllers."""
    return [(name, system.name) for name in ALL_MODELS for system in controllers.systems(build(name))]


def _system(name: str, controller: str):
    model = build(name)
    return model, next(s for s in controllers.systems(model) if s.name == controller)


@pytest.mark.parametrize("precision", eva.PRECISIONS)
@pytest.mark.parametrize(("name", "controller"), _systems())
def test_the_controller_drivers_call_every_function_the_header_declares(name, controller, precision):
    """Between them the general and the defaults driver call every function of the controller's
    header, and each call of the step gives every entry of z, w, k and p its interval (k, in the
    defaults, as ``_defaults`` writes it), once per case of the envelope."""
    model, system = _system(name, controller)
    prefix, suffix = system.prefix, "_f32" if precision == "float" else ""
    header = (GENERATED_C / f"{prefix}.h").read_text(encoding="utf-8")
    declared = set(re.findall(rf"^void ({prefix}\w+)\(", header, re.MULTILINE))
    declared = {d for d in declared if (precision == "float") == d.startswith(f"{prefix}_f32_")}
    texts = {defaults: eva.controller_driver(system, model, precision, defaults).text for defaults in (False, True)}
    called = {c for text in texts.values() for c in re.findall(rf"^        ({prefix}\w+)\(", text, re.MULTILINE)}
    assert called == declared
    for defaults, text in texts.items():
        steps = [b for b in text.split("\n    {   /* ")[1:] if f"        {prefix}{suffix}_step(" in b]
        assert len(steps) == len(eva.controller_cases(system, model, defaults))
        for block in steps:
            for array in ("z", "w", "k", "p"):
                size = len(system.names(array))
                if defaults and array == "k":
                    assert f"        {prefix}{suffix}_defaults(k);\n" in block
                    assert not re.search(r"^        k\[", block, re.MULTILINE)
                    continue
                entries = re.findall(rf"^        {array}\[(\d+)\] = Frama_C_\w+_interval\(", block, re.MULTILINE)
                assert sorted(map(int, entries)) == list(range(size)), (prefix, array)
            results = ("z_next", "command") if system.states else ("command",)
            finite = re.findall(r"^        /\*@ assert \\is_finite\((\w+)\[\d+\]\); \*/", block, re.MULTILINE)
            expected = [a for a in results for _ in range(len(system.names("z") if a == "z_next" else system.outputs))]
            assert finite == (expected if defaults else [])


def _within(case: eva.Case, bounds: dict, point: dict) -> bool:
    """Whether ``point`` ((array, name) -> value) lies in the case's intervals (the envelope's elsewhere)."""
    for (array, name), value in point.items():
        r = case.get((array, name), bounds[(array, name)])
        if not r.low <= value <= r.high:
            return False
    return True


def test_the_cases_cover_every_unit_quaternion_and_idle_speed():
    """quat_x's PID: every unit quaternion and every Omega_low up to ROTOR_IDLE_RATIO Omega_high lies in
    some case, and in every case EVA's divisors are bounded away from zero: the squared norm's
    lower bound (the squares of the component held away from 0) and the rotors' range."""
    model, system = _system("quat_x", "pid")
    envelope = eva.controller_envelope(system, model)
    bounds = {(a, n): r for a in ("z", "w", "k", "p") for n, r in zip(system.names(a), envelope[a], strict=True)}
    cases = eva.controller_cases(system, model)
    rng = np.random.default_rng(7)
    top = eva.PID_SETTINGS["Omega_high"]
    for _ in range(2000):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        high = top.low * (top.high / top.low) ** rng.uniform()
        point = {("w", n): v for n, v in zip(("qw", "qx", "qy", "qz"), q)}
        point |= {("k", "Omega_high"): high, ("k", "Omega_low"): eva.ROTOR_IDLE_RATIO * high * rng.uniform()}
        assert any(_within(case, bounds, point) for case in cases), point
    for case in cases:
        squares = [min(r.low**2, r.high**2) if r.low * r.high > 0 else 0.0
                   for r in (case.get(("w", n), bounds[("w", n)]) for n in ("qw", "qx", "qy", "qz"))]  # fmt: skip
        assert sum(squares) >= 0.25
        assert case[("k", "Omega_high")].low ** 2 - case[("k", "Omega_low")].high ** 2 > 0


@pytest.mark.parametrize("name", ["table6_plus", "quat_x", "rigid_x_real", "quat_x_dc"])
def test_one_sample_keeps_the_pid_s_memory_in_its_envelope(name):
    """From memory, inputs, parameters and airframes of the envelope (seeded points, ends included;
    unit quaternions, Omega_low up to ROTOR_IDLE_RATIO Omega_high), the next memory is in the memory
    envelope again: a sampled check, in double by the declaration itself (DiscreteSystem.lambdified),
    of the argument derive.eva.MEMORY gives for why the envelope holds at every sample from the reset
    (EVA's intervals cannot show it: a filtered rate D - w (D - rate) loses that w lies in [0, 1])."""
    model, system = _system(name, "pid")
    envelope = eva.controller_envelope(system, model)
    step = system.lambdified()
    rng = np.random.default_rng(11)

    def sample(r: eva.Range) -> float:
        return float(rng.choice([r.low, r.high])) if rng.uniform() < 0.3 else float(rng.uniform(r.low, r.high))

    quaternion = [model.state_names[i] for i in model.unit_quaternion]
    for _ in range(300):
        point = {a: [sample(r) for r in envelope[a]] for a in ("z", "w", "k", "p")}
        if quaternion:
            q = rng.normal(size=4)
            for n, v in zip(quaternion, q / np.linalg.norm(q)):
                point["w"][system.index("w", n)] = float(v)
        k = point["k"]
        high = k[system.index("k", "Omega_high")]
        k[system.index("k", "Omega_low")] = eva.ROTOR_IDLE_RATIO * high * rng.uniform()
        z_next, command = step(point["z"], point["w"], point["k"], point["p"])
        for q, value, r in zip(system.states, z_next, envelope["z"], strict=True):
            assert r.low <= value <= r.high, (q.name, value)
        assert all(math.isfinite(c) for c in command)


def test_the_lqr_s_target_cases_hold_both_flags():
    """quat_x's LQR: the heading flag 0 with every box of the reference quaternion, and 1 with the
    heading reference within LQR_QUATERNION_HEADING; the Euler-angle models' LQR needs no case."""
    model, system = _system("quat_x", "lqr")
    cases = eva.controller_cases(system, model)
    flags = [case[("w", "has_psi")] for case in cases]
    assert [(r.low, r.high) for r in flags] == [(0.0, 0.0)] * 8 + [(1.0, 1.0)]
    assert cases[-1][("w", "psi_ref")] == eva.LQR_QUATERNION_HEADING
    assert [len(eva.controller_cases(s, m)) for m, s in [_system("rigid_x", "lqr"), _system("quat_x", "lqr")]] == [1, 9]
    assert len(eva.controller_cases(system, model, defaults=True)) == 2  # the flag's two values


@pytest.mark.parametrize(("name", "controller"), _systems())
def test_every_controller_entry_has_an_envelope_holding_its_finite_default(name, controller):
    """Each entry of z, w, k and p has a finite interval; every finite default parameter lies in the
    k envelope, and the infinite ones (no limit) are what the defaults' runs cover."""
    model, system = _system(name, controller)
    bounds = eva.controller_envelope(system, model)
    assert {a: len(bounds[a]) for a in bounds} == {a: len(system.names(a)) for a in ("z", "w", "k", "p")}
    for r in (r for rs in bounds.values() for r in rs):
        assert r.low < r.high and math.isfinite(r.low) and math.isfinite(r.high)
    assert all(r.low <= v <= r.high for v, r in zip(system.initial, bounds["z"], strict=True))
    infinite = []
    for q, value, r in zip(system.params, system.defaults, bounds["k"], strict=True):
        if math.isinf(value):
            infinite.append(q.name)
        else:
            assert r.low <= value <= r.high, q.name
    assert all(n.startswith(("integral_limit_", "limit_", "low_", "high_")) or n in ("Omega_high", "current_limit")
               for n in infinite), infinite  # fmt: skip


@pytest.mark.parametrize("preset", sorted(controllers.gains.PRESETS))
def test_the_gain_presets_lie_in_the_envelope(preset):
    """Every finite parameter of each preset (derive.controllers.gains.PRESETS) is one a user may tune."""
    model, system = _system("quat_x_dc", "pid")
    bounds = dict(zip(system.names("k"), eva.controller_envelope(system, model)["k"], strict=True))
    for name, value in controllers.gains.parameters(controllers.gains.PRESETS[preset]).items():
        assert math.isinf(value) or bounds[name].low <= value <= bounds[name].high, name


def test_an_unknown_controller_entry_has_no_envelope():
    from dataclasses import replace

    from derive.model import Quantity

    model, system = _system("table6_plus", "pid")
    extra = replace(system, params=(*system.params, Quantity("gain_scheduling", "1", "test")), defaults=(*system.defaults, 0.0))
    with pytest.raises(ValueError, match=r"table6_plus_pid: no envelope for \['gain_scheduling'\]"):
        eva.controller_envelope(extra, model)


def _seeded_controller(tmp_path, name: str, controller: str, precision: str, old: str, new: str):
    """The generated C of ``name``'s controller with the first ``old`` replaced by ``new``."""
    folder = tmp_path / "c"
    folder.mkdir()
    prefix = f"{name}_{controller}"
    for header in (f"{name}.h", f"{prefix}.h"):
        shutil.copy(GENERATED_C / header, folder)
    file = f"{prefix}{'_f32' if precision == 'float' else ''}.c"
    source = (GENERATED_C / file).read_text(encoding="utf-8")
    assert old in source
    (folder / file).write_text(source.replace(old, new, 1), encoding="utf-8")
    return folder


SEEDED_CONTROLLER_FAULTS = {
    "tilt guard": ("pid", "double", False, "/fmax(k_min_cos_tilt, cos(w_phi)*cos(w_theta))", "/(cos(w_phi)*cos(w_theta))",
                   "div_double"),
    "idle clamp": ("pid", "float", False, "fmaxf(square_low, t45 + t50)", "(t45 + t50)", "sqrt"),
    "a limit for a command": ("lqr", "double", True, "    command[0] = command_Omega1;", "    command[0] = k_high_Omega1;",
                              "is_finite(command[0])"),
}  # fmt: skip


@pytest.mark.parametrize("fault", SEEDED_CONTROLLER_FAULTS)
def test_a_seeded_fault_in_a_controller_is_found(tmp_path, fault):
    """table6_plus's controllers with a fault seeded: the tilt compensation's floor taken out (a
    division by cos(phi) cos(theta), zero at 90 degrees), the squared rotor speed's lower clamp taken
    out (sqrt of a negative number), and a command that writes its limit (infinite in the defaults)."""
    require_tool("frama-c", "frama-c-base")
    controller, precision, defaults, old, new, expected = SEEDED_CONTROLLER_FAULTS[fault]
    model, system = _system("table6_plus", controller)
    folder = _seeded_controller(tmp_path, "table6_plus", controller, precision, old, new)
    result = eva.analyse_controller(system, model, precision, folder, tmp_path, defaults)
    assert result.finished and not result.proven, result.output[-3000:]
    assert any(expected in a.text for a in result.alarms), result.alarms


def test_a_controller_analysis_that_does_not_run_is_not_proven(tmp_path):
    """A controller file without its headers does not preprocess: a failure, never a pass."""
    require_tool("frama-c", "frama-c-base")
    folder = tmp_path / "c"
    folder.mkdir()
    shutil.copy(GENERATED_C / "table6_plus_lqr_f32.c", folder)
    model, system = _system("table6_plus", "lqr")
    result = eva.analyse_controller(system, model, "float", folder, tmp_path)
    assert not result.finished and not result.proven


# -- the envelope: declared once, equal to what the loader accepts, and what docs/embedded.md says ---


@pytest.mark.parametrize("name", ALL_MODELS)
def test_the_envelope_bounds_every_input_and_the_loader_s_parameter_ranges(name):
    model = build(name)
    bounds = eva.envelope(model)
    assert [len(bounds[a]) for a in ("x", "u", "p")] == [model.nx, model.nu, model.npar]
    declared = {p.name: p for p in (*PARAMS, *(p for s in OPTION_SECTIONS.values() for p in s), *thrust_scales(8))}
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
    plants = section[: section.index("### The controllers")]  # the plants' tables
    rows = dict(re.findall(r"^\| `([^`]+)`[^|]*\| ([^|]+) \|", plants, re.MULTILINE))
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


def test_readme_states_the_controller_envelope():
    section = _readme_section()
    part = section[section.index("### The controllers") :]
    rows = dict(re.findall(r"^\| `([^`]+)`[^|]*\| ([^|]+) \|", part, re.MULTILINE))
    declared = {
        "gyro_x, gyro_y, gyro_z": eva.MEASUREMENTS["gyro_x"], "V_batt": eva.MEASUREMENTS["V_batt"],
        "dt": eva.SAMPLE_TIME, "kp, ki, kd": eva.LOOP_PARAMETERS["kp"],
        "integral_limit, limit": eva.LOOP_PARAMETERS["limit"], "derivative_filter": eva.LOOP_PARAMETERS["derivative_filter"],
        **{n: eva.PID_SETTINGS[n] for n in ("min_cos_tilt", "Omega_high", "current_limit")},
        "K_*": eva.LQR_GAIN, "V0": eva.LQR_VOLTAGE, "psi_ref": eva.LQR_QUATERNION_HEADING,
    }  # fmt: skip
    assert eva.LOOP_PARAMETERS["kp"] == eva.LOOP_PARAMETERS["ki"] == eva.LOOP_PARAMETERS["kd"]
    assert eva.LOOP_PARAMETERS["integral_limit"] == eva.LOOP_PARAMETERS["limit"]
    for names, r in declared.items():
        assert rows[names].strip() == f"{_plain(r.low)} to {_plain(r.high)}", names
    assert rows["Omega_low"].strip() == f"0 to {eva.ROTOR_IDLE_RATIO:g} `Omega_high`"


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
