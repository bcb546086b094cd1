"""The command line: every bad input ends with a specific ``error: ...``, exit status 2, no traceback,
and the committed generated/ untouched; generate --out / --model write only where they are told."""

from __future__ import annotations

import contextlib
import io
import math
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
from test_airframes import BAD_AIRFRAME_DIR, BAD_AIRFRAME_FILES

from derive.cli import main, reduce_heading_deg

ROOT = Path(__file__).resolve().parent.parent
GENERATED = ROOT / "generated"
CMP = ["compare", "table6_plus", "rigid_plus"]
LIN = ["linearize", "table6_plus"]

# (id, arguments, pattern the error message must match). {tmp} is a temporary folder, {file} a file in it.
BAD_INVOCATIONS = [
    ("rtol nan", [*CMP, "--rtol", "nan"], r"argument --rtol: 'nan' is not a finite number"),
    ("rtol inf", [*CMP, "--rtol", "inf"], r"argument --rtol: 'inf' is not a finite number"),
    ("rtol negative", [*CMP, "--rtol", "-1e-3"], r"argument --rtol: '-1e-3': must be a finite number >= 0"),
    ("atol negative", [*CMP, "--atol", "-1"], r"argument --atol: '-1': must be a finite number >= 0"),
    ("atol negative, = form", [*CMP, "--atol=-0.5"], r"argument --atol: '-0\.5': must be a finite number >= 0"),
    ("rtol text", [*CMP, "--rtol", "tight"], r"argument --rtol: 'tight' is not a number"),
    ("dt overflows", [*LIN, "--dt", "1e300"], r"error: --dt 1e\+300: the zero-order-hold pair Ad = expm\(A dt\), Bd is not finite"),
    ("dt zero", [*LIN, "--dt", "0"], r"argument --dt: '0': must be a positive number"),
    ("dt nan", [*LIN, "--dt", "nan"], r"argument --dt: 'nan' is not a finite number"),
    ("speed negative", [*LIN, "--speed", "-5"], r"argument --speed: '-5': must be >= 0: it is the ground speed; to fly the other way add 180 to --heading-deg"),
    ("speed text", [*LIN, "--speed", "abc"], r"argument --speed: 'abc' is not a number"),
    ("speed out of reach", [*LIN, "--speed", "1e300"], r"error: table6_plus: no usable trim at 1e\+300 m/s, heading 0 deg: it needs pitch theta = -90\.000 deg"),
    ("heading inf", [*LIN, "--heading-deg", "inf"], r"argument --heading-deg: 'inf' is not a finite number"),
    ("heading text", [*LIN, "--heading-deg", "north"], r"argument --heading-deg: 'north' is not a number"),
    ("max rotor speed nan", [*LIN, "--max-rotor-speed", "nan"], r"argument --max-rotor-speed: 'nan' is not a finite number"),
    ("rotor limit below hover", [*LIN, "--max-rotor-speed", "100"], r"error: table6_plus: no trim at 0 m/s, heading 0 deg under the rotor-speed limit 100 rad/s"),
    ("airframe empty", [*LIN, "--airframe", ""], r"error: --airframe is empty: give a built-in airframe \(os4, bresciani, ferry_tutorial, iris, hexa_x, octa_coax\) or the path of a parameter file \(\.toml\)"),
    ("airframe wrong case", [*LIN, "--airframe", "OS4"], r'error: OS4: no such parameter file, and not a built-in airframe \(did you mean "os4"\? names are case-sensitive\) \(the built-in ones are os4, bresciani, ferry_tutorial, iris, hexa_x, octa_coax\)'),
    ("airframe missing file", [*LIN, "--airframe", "{tmp}/absent.toml"], r"error: \S+/absent\.toml: no such parameter file, and not a built-in airframe"),
    ("airframe is a folder", [*LIN, "--airframe", "{tmp}"], r"error: \S+: is a folder, not a parameter file; give the path of a \.toml file"),
    ("unknown model", ["linearize", "table7_plus"], r'argument MODEL: unknown model "table7_plus" \(did you mean "table6_plus"\?\); choose from table6_plus, table6_x'),
    ("no common layout", ["compare", "quat_x", "table6_x"], r"error: quat_x and table6_x have no common layout"),
    ("no command", [], r"error: the following arguments are required: \{generate,check,linearize,compare,simulate,sweep,tune,fmu,identify\}"),
    ("root missing", ["generate", "--root", "/nonexistent/dir"], r"error: --root /nonexistent/dir: no such folder"),
    ("root is a file", ["generate", "--root", "{file}"], r"error: --root \S+/a_file: not a folder"),
    ("check root missing", ["check", "--root", "/nonexistent/dir"], r"error: --root /nonexistent/dir: no such folder"),
    ("out parent missing", ["generate", "--out", "/nonexistent/a/b"], r"error: --out /nonexistent/a/b: the parent folder /nonexistent/a does not exist; create it first"),
    ("out is a file", ["generate", "--out", "{file}"], r"error: --out \S+/a_file: exists and is not a folder"),
    ("out empty", ["generate", "--out", ""], r"error: --out is empty: give a folder"),
    ("out and root", ["generate", "--root", ".", "--out", "{tmp}/x"], r"argument --out: not allowed with argument --root"),
    ("custom airframe into generated/", ["generate", "--airframe", "bresciani"], r"error: refusing to write the airframe 'bresciani' into \./generated/ and \./docs/: those hold the committed derivation .* write to another folder with --out DIR"),
    ("model subset into generated/", ["generate", "--model", "table6_plus"], r"error: refusing to write only table6_plus into \./generated/ and \./docs/"),
    ("unknown model for generate", ["generate", "--model", "nosuch", "--out", "{tmp}/x"], r'argument --model: unknown model "nosuch"; choose from table6_plus'),
    ("out is the repository", ["generate", "--model", "quat_x", "--airframe", "bresciani", "--out", "."], r"error: --out \S+: refusing to write into the repository's committed derivation"),
    ("out is generated/", ["generate", "--out", "generated"], r"error: --out \S+/generated: refusing to write into the repository's committed derivation"),
    ("unknown option", ["generate", "--model", "quat_plus", "--options", "imu,nope", "--out", "{tmp}/x"], r"argument --options: \"imu,nope\": unknown option \"nope\"; give options from lag, dc, dc_inductance, wind, rotor_drag, quadratic_drag, ground_effect, imu, mocap, rpm"),
    ("options without out", ["generate", "--model", "quat_plus", "--options", "imu"], r"error: --options makes new models: write them to a folder of their own with --out DIR"),
    ("options on a real-world model", ["generate", "--model", "quat_x_real", "--options", "imu", "--out", "{tmp}/x"], r"error: --options applies to base models given with --model .*, not quat_x_real"),
    ("options need the airframe's section", ["generate", "--model", "quat_plus", "--options", "lag", "--airframe", "bresciani", "--out", "{tmp}/x"], r'error: airframe "Bresciani2008" has no value for tau_m: the model needs the \[motor\] section \(tau_m, Omega_min, Omega_max\)'),
    ("fmu options without a model", ["fmu", "--options", "lag", "--out", "{tmp}/fmu1"], r"error: --options applies to base models given with --model"),
    ("fmu options on a real-world model", ["fmu", "--model", "rigid_x_real", "--options", "imu", "--out", "{tmp}/fmu2"], r"error: --options applies to base models given with --model .*, not rigid_x_real"),
    ("fmu airframe without the model's values", ["fmu", "--model", "rigid_x", "--options", "lag", "--airframe", "bresciani", "--out", "{tmp}/fmu3"], r'error: airframe "Bresciani2008" has no value for tau_m: the model needs the \[motor\] section'),
    ("fmu out is a file", ["fmu", "--model", "rigid_x", "--out", "{file}"], r"error: --out (\S+/a_file): \1 exists and is not a folder"),
    ("fmu out under a file", ["fmu", "--model", "rigid_x", "--out", "{file}/fmus"], r"error: --out \S+/a_file/fmus: \S+/a_file exists and is not a folder"),
    ("fmu out empty", ["fmu", "--model", "rigid_x", "--out", ""], r"error: --out is empty: give a folder"),
    ("fmu unknown model", ["fmu", "--model", "table7_plus"], r'argument --model: unknown model "table7_plus" \(did you mean "table6_plus"\?\)'),
]  # fmt: skip


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONHASHSEED": "0"}


def run_cli(args: list[str], cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "derive", *args], cwd=cwd, env=_env(), capture_output=True, text=True, timeout=300,
        check=False,
    )  # fmt: skip


def snapshot(base: Path) -> dict[str, bytes]:
    return {str(p.relative_to(base)): p.read_bytes() for p in sorted(base.rglob("*")) if p.is_file()}


def run_in_process(args: list[str]) -> subprocess.CompletedProcess:
    """``python -m derive ARGS`` as :func:`run_cli` sees it, but in this process (no interpreter start
    and imports per run): the exit status ``main`` returns or raises, what it prints, and every
    warning it issues written to stderr as Python would. A traceback escapes as the exception itself."""
    out, err = io.StringIO(), io.StringIO()
    with (
        contextlib.chdir(ROOT),
        contextlib.redirect_stdout(out),
        contextlib.redirect_stderr(err),
        warnings.catch_warnings(record=True) as caught,
    ):
        warnings.simplefilter("always")
        try:
            status = main(args, prog="python -m derive")
        except SystemExit as exit_:
            status = exit_.code
    for w in caught:
        err.write(warnings.formatwarning(w.message, w.category, w.filename, w.lineno))
    return subprocess.CompletedProcess(["python", "-m", "derive", *args], status, out.getvalue(), err.getvalue())


@pytest.fixture(scope="module")
def bad_runs(tmp_path_factory):
    """Every bad invocation and every bad airframe file, run in this process (a subprocess each took
    over a minute in all; the subprocess path itself is covered by the tests below that use run_cli)."""
    tmp = tmp_path_factory.mktemp("cli")
    (tmp / "a_file").write_text("not a folder\n")
    jobs = {what: [a.format(tmp=tmp, file=tmp / "a_file") for a in args] for what, args, _ in BAD_INVOCATIONS}
    for name in BAD_AIRFRAME_FILES:
        jobs[f"airframe {name}"] = ["generate", "--airframe", str(BAD_AIRFRAME_DIR / name), "--out", str(tmp / name)]
    before = snapshot(GENERATED)
    results = {what: run_in_process(args) for what, args in jobs.items()}
    return results, before, tmp


def _assert_clean_error(result: subprocess.CompletedProcess, pattern: str) -> None:
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr and "Warning" not in result.stderr, result.stderr
    assert result.stdout == "", result.stdout
    assert re.search(pattern, result.stderr), result.stderr
    assert "error: " in result.stderr.splitlines()[0]
    assert "invalid _" not in result.stderr and "<function" not in result.stderr  # no internal names


@pytest.mark.parametrize("what, pattern", [(w, p) for w, _, p in BAD_INVOCATIONS], ids=[w for w, _, _ in BAD_INVOCATIONS])
def test_bad_invocation_exits_2_with_its_message(bad_runs, what, pattern):
    results, _, _ = bad_runs
    _assert_clean_error(results[what], pattern)


@pytest.mark.parametrize("name", sorted(BAD_AIRFRAME_FILES))
def test_bad_airframe_file_exits_2_with_its_message_and_writes_nothing(bad_runs, name):
    results, _, tmp = bad_runs
    _assert_clean_error(results[f"airframe {name}"], r"error: \S+" + re.escape(name) + ": " + BAD_AIRFRAME_FILES[name])
    assert not (tmp / name).exists(), "the --out folder was created although the airframe was refused"


def test_a_refused_command_makes_no_folder(bad_runs):
    """Neither fmu nor generate --out leaves a folder behind when it refuses the run (generate's
    refusals of {tmp}/x come from the options and the airframe, found while deriving)."""
    _, _, tmp = bad_runs
    assert sorted(p.name for p in tmp.iterdir()) == ["a_file"]


def test_a_bad_invocation_through_the_interpreter_exits_2():
    """The subprocess path of the in-process runs above: the exit status and message of a real run."""
    result = run_cli([*CMP, "--rtol", "nan"])
    _assert_clean_error(result, r"argument --rtol: 'nan' is not a finite number")


def test_bad_inputs_leave_generated_unchanged(bad_runs):
    results, before, _ = bad_runs
    assert len(results) >= 15 + 8
    assert snapshot(GENERATED) == before


def test_argparse_type_names_are_user_facing_words():
    result = run_cli([*LIN, "--max-rotor-speed", "fast"])
    assert "argument --max-rotor-speed: 'fast' is not a number" in result.stderr
    assert "(see python -m derive linearize --help)" in result.stderr


# -- headings and what the commands print ---------------------------------------------------------


@pytest.mark.parametrize(
    "given, expected",
    [(0.0, 0.0), (30.0, 30.0), (180.0, 180.0), (-180.0, 180.0), (540.0, 180.0), (-190.0, 170.0), (359.0, -1.0),
     (-720.0, 0.0), (1e308, float(int(1e308) % 360 - 360))],
)  # fmt: skip
def test_heading_is_reduced_to_minus_180_exclusive_to_180(given, expected):
    # Expected values by hand, and for 1e308 by exact integer arithmetic (1e308 is an integer).
    assert reduce_heading_deg(given) == expected
    assert -180.0 < reduce_heading_deg(given) <= 180.0


def test_huge_heading_prints_a_short_reduced_psi():
    result = run_cli([*LIN, "--speed", "10", "--heading-deg", "1e308"])
    assert result.returncode == 0, result.stderr
    psi = int(1e308) % 360 - 360  # -64 deg: 1e308 deg is the same direction
    assert f"at forward flight 10 m/s, heading {psi} deg" in result.stdout
    assert f"psi = {psi:+.4f} deg" in result.stdout


def test_generate_out_writes_one_model_for_a_custom_airframe_and_nothing_else(tmp_path):
    out = tmp_path / "models"
    (out / "c").mkdir(parents=True)
    keep = out / "c" / "mine.c"
    keep.write_text("int mine;\n")  # a file of the user's: --out never removes anything
    before = snapshot(GENERATED)
    result = run_cli(["generate", "--model", "table6_plus", "--airframe", "bresciani", "--out", str(out)], cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert snapshot(GENERATED) == before
    expected = {
        "c/table6_plus.h", "c/table6_plus.c", "c/table6_plus_f32.c", "c/quadcopter_models.cmake",
        "c/quadcopter_models.mk", "python/table6_plus.py", "python/table6_plus_numpy.py", "docs/equations.md",
        # its controller, beside the plant
        "c/table6_plus_pid.h", "c/table6_plus_pid.c", "c/table6_plus_pid_f32.c", "python/table6_plus_pid.py",
        "python/table6_plus_pid_numpy.py", "c/table6_plus_lqr.h", "c/table6_plus_lqr.c", "c/table6_plus_lqr_f32.c",
        "python/table6_plus_lqr.py", "python/table6_plus_lqr_numpy.py",
    }  # fmt: skip
    assert set(snapshot(out)) == expected | {"c/mine.c"} and keep.read_text() == "int mine;\n"
    header = (out / "c" / "table6_plus.h").read_text()
    assert "Bresciani2008" in header and "{ 1.0, 0.24, 0.0081," in header  # Bresciani's m, l, Ixx
    assert "QUADCOPTER_MODELS := table6_plus table6_plus_pid table6_plus_lqr\n" in (out / "c" / "quadcopter_models.mk").read_text()


def test_generate_out_creates_a_new_folder_whose_parent_exists(tmp_path):
    result = run_cli(["generate", "--model", "quat_x", "--out", "new"], cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "new" / "c" / "quat_x.h").is_file()
    assert result.stdout.startswith("derive: 18 file(s) written in new\n")


def test_console_script_and_module_are_the_same_program():
    script = Path(sys.executable).parent / "quadcopter-derive"
    assert script.is_file(), "make derive installs the console script into .venv/bin"
    args = [*CMP, "--speed", "10"]
    by_script = subprocess.run([str(script), *args], cwd=ROOT, capture_output=True, text=True, check=False)
    by_module = run_cli(args)
    assert by_script.returncode == by_module.returncode == 1  # they differ: 1, like diff
    assert by_script.stdout == by_module.stdout and "A, B differ in" in by_script.stdout


def test_speed_zero_is_hover_and_the_default_tolerances_are_printed():
    result = run_cli(["compare", "table6_plus", "nearhover_plus", "--speed", "0", "--heading-deg", "-0"])
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("compare table6_plus and nearhover_plus at hover, heading 0 deg\n")
    assert f"|a - b| > {1e-10:g} + {1e-8:g} max(|a|, |b|) nowhere" in result.stdout
    assert math.isclose(float(re.search(r"rotor speeds ([\d.]+)", result.stdout)[1]), 225.678, abs_tol=5e-4)


def test_a_custom_combination_of_options_is_written_where_out_says(tmp_path):
    """generate --model B --options ... writes the new model <B>_<options> (C and Python) into --out."""
    result = run_cli(["generate", "--model", "quat_plus", "--options", "imu,lag", "--out", str(tmp_path / "out")])
    assert result.returncode == 0, result.stderr
    header = (tmp_path / "out" / "c" / "quat_plus_lag_imu.h").read_text()
    assert "#define QUAT_PLUS_LAG_IMU_NY 6" in header and "void quat_plus_lag_imu_h(" in header
    assert (tmp_path / "out" / "python" / "quat_plus_lag_imu.py").is_file()
    assert not (tmp_path / "out" / "c" / "quat_plus.h").exists()


def test_a_reader_that_stops_early_is_not_an_error(tmp_path):
    """``quadcopter-derive ... | head -1``: the closed pipe ends the output quietly (no "error: Broken
    pipe" on stderr), whenever the reader stops. A reader that never reads makes it certain."""
    import subprocess
    import sys

    command = [sys.executable, "-m", "derive", "generate", "--model", "table6_plus", "--out", str(tmp_path)]
    run = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    run.stdout.close()  # nobody reads: the first write meets a closed pipe
    _, err = run.communicate(timeout=300)
    assert "Broken pipe" not in err and "Traceback" not in err, err
    assert run.returncode == 0
