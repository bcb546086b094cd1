"""MISRA C:2012 of the generated C, checked with cppcheck's MISRA addon (Debian package cppcheck).

Every generated plant C file (double and float, every model) and the controller C of
:data:`CONTROLLER_MODELS` may show findings only of the rules in :data:`DEVIATIONS`, each an
advisory rule with the reason it is not met (docs/embedded.md lists the same); the plants' float
files also in their size configuration (:data:`SIZE`). The
checks over all files take several minutes of CPU (cppcheck 2.10's symbol database and value flow on
the long generated functions), so they start in the background when the suite is collected (conftest.py,
tests/background.py) and these tests collect them. A seeded violation shows the check finds what it
should, so it cannot pass by not running.
"""

from __future__ import annotations

import functools
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import NamedTuple

import background
from conftest import GENERATED_C, ROOT, require_tool

from derive import controllers

#: Advisory rules the generated C does not follow, with the reason. Required and mandatory rules: none.
DEVIATIONS = {
    "12.1": "advisory: the printed expressions rely on C's precedence of * over + and - "
    "(t2*t3 + t6); parentheses around every product would make the long generated expressions "
    "unreadable and change nothing the compiler does",
    "2.5": "advisory: the header declares an index macro for every state, input and parameter "
    "(TABLE6_PLUS_X_PHI ...), the sizes and the non-zero patterns (TABLE6_PLUS_A_NZ_INDEX) for firmware "
    "to use; a translation unit uses only some",
}
FINDING = re.compile(
    r"^(?P<file>[^\s:][^:]*):(?P<line>\d+):\d+: style: misra violation[^\n]*\[misra-c2012-(?P<rule>[\d.]+)\]$",
    re.MULTILINE,
)
NAME = "misra"


#: The models whose generated controller C (``<model>_pid.c``, ``_f32.c``) is checked: one of each
#: kind of input the cascaded PID's expressions take (Euler angles and Euler rates, a quaternion, a
#: gyroscope, the DC-motor model's battery voltage, rotor speeds and duty cycles), from one template.
#: Every controller file would add about 8 s of CPU each (its long conditional expressions).
CONTROLLER_MODELS = ("table6_plus", "quat_x", "rigid_x_real", "quat_x_dc")
_CONTROLLER_SUFFIXES = tuple(f"_{name}" for name in controllers.NAMES)


#: The models whose generated EKF C (``<model>_ekf.c``, ``_ekf_bias.c``, their ``_f32.c``) is checked,
#: in its one configuration (it has no size branch): one Euler-angle model, one with a quaternion
#: (its error state), from one template. Every EKF file adds 10 to 20 s of CPU.
ESTIMATOR_MODELS = ("rigid_x_real", "quat_x_real")


def _estimator_of(path: Path) -> str | None:
    """The model of a generated EKF file (``quat_x_real_ekf_bias_f32.c`` -> ``quat_x_real``), else None."""
    stem = path.stem.removesuffix("_f32").removesuffix("_bias")
    return stem.removesuffix("_ekf") if stem.endswith("_ekf") else None


def _is_estimator(path: Path) -> bool:
    return _estimator_of(path) is not None


def _controller_of(path: Path) -> str | None:
    """The model of a generated controller file (``quat_x_pid_f32.c`` -> ``quat_x``), None for a plant's."""
    stem = path.stem.removesuffix("_f32")
    for suffix in _CONTROLLER_SUFFIXES:
        if stem.endswith(suffix):
            return stem.removesuffix(suffix)
    return None


class Check(NamedTuple):
    """One background check: its name, the files of generated/c it covers, the macros it defines."""

    name: str
    pattern: str
    defines: tuple[str, ...] = ()
    controllers: tuple[str, ...] = CONTROLLER_MODELS  # whose controller files among the pattern's
    estimators: bool = True  # the EKFs' files among the pattern's

    def files(self, folder: Path) -> list[Path]:
        """The pattern's plant files, the controller files of :attr:`controllers`, the EKFs' if :attr:`estimators`."""
        chosen = []
        for path in sorted(folder.glob(self.pattern)):
            if _is_estimator(path):
                if self.estimators and _estimator_of(path) in ESTIMATOR_MODELS:
                    chosen.append(path)
                continue
            model = _controller_of(path)
            if model is None or model in self.controllers:
                chosen.append(path)
        return chosen


#: Every file in its default configuration, and the float C's size configuration: gcc and clang
#: define ``__OPTIMIZE_SIZE__`` at -Os, where the float file takes its other branches (loops clearing
#: the Jacobians' zeros, rk4 calling f four times); the double C has no such branch. The second is
#: about 120 s of CPU over the 12 float files.
DEFAULT = Check(NAME, "*.c")
SIZE = Check("misra-size", "*_f32.c", ("-D__OPTIMIZE_SIZE__",), (), False)  # no size branch in controllers, EKFs


def command(files: list[Path], include: Path, defines: tuple[str, ...] = ()) -> list[str]:
    """cppcheck with its MISRA addon. ``UNUSEDFUNCTION_ONLY=1`` makes cppcheck skip its own checkers
    (bounds, null pointers, ...; cppcheck 2.10's lib/cppcheck.cpp, CppCheck::checkNormalTokens, ticket
    10648), whose findings this test never reads: the addon works on the dump, which is written
    before them, so its findings are the same, and the run takes about a quarter less CPU (420 s
    against 552 s over the 24 files, one at a time)."""
    cppcheck = shutil.which("cppcheck") or "cppcheck"
    flags = ["--addon=misra", "--std=c99", "--max-configs=1", "-q", f"-I{include}", *defines]
    return ["env", "UNUSEDFUNCTION_ONLY=1", cppcheck, *flags, *map(str, files)]


def _prepare(check: Check) -> tuple[list[str], Path]:
    """cppcheck writes its .dump and .ctu-info files beside the sources, so it checks a copy of
    generated/c (in the session's background folder, removed with it), never the folder itself."""
    copy = background.work_dir(check.name) / "c"
    shutil.copytree(GENERATED_C, copy)
    return command(check.files(copy), copy, check.defines), copy


def _key(check: Check) -> str:
    """What a check's output depends on: cppcheck's version and its MISRA addon, the command (with the
    copy's folder left out), and every file of generated/c (the checked ones and the headers)."""
    cppcheck = shutil.which("cppcheck") or "cppcheck"
    version = subprocess.run([cppcheck, "--version"], capture_output=True, text=True, check=True).stdout
    addons = sorted(Path(os.path.realpath(cppcheck)).parents[1].glob("lib/*/cppcheck/addons/misra*.py"))
    checked = check.files(GENERATED_C)
    argv = " ".join(command([Path(f.name) for f in checked], Path("."), check.defines))
    return background.digest(version, argv, *addons, *checked, *sorted(GENERATED_C.glob("*.h")))


def start_in_background() -> None:
    """Called by conftest.py when this file's tests are collected (once per session)."""
    if shutil.which("cppcheck"):
        for check in (DEFAULT, SIZE):
            background.start(check.name, functools.partial(_prepare, check), functools.partial(_key, check))


def findings(output: str) -> list[tuple[str, int, str]]:
    return [(m["file"], int(m["line"]), m["rule"]) for m in FINDING.finditer(output)]


def _size_branches(path: Path) -> list[range]:
    """The lines of a file's ``#if defined(__OPTIMIZE_SIZE__)`` branches, up to their ``#else``."""
    out, start = [], None
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if line.startswith("#if defined(__OPTIMIZE_SIZE__)"):
            start = number
        elif start is not None and line.startswith("#else"):
            out.append(range(start, number))
            start = None
    return out


def _assert_only_deviations(check: Check) -> None:
    """The background ``check`` ran on every file of its pattern and found only deviations;
    in the configuration it checks: every float file has findings (12.1, in rk4's four calls of f)
    inside its size branches when __OPTIMIZE_SIZE__ is defined, and none there when it is not."""
    require_tool("cppcheck", "cppcheck")
    start_in_background()
    status, output = background.result(check.name)
    assert status == 0, output
    found = findings(output)
    checked = {Path(f).name for f, _, _ in found}
    missing = {p.name for p in check.files(GENERATED_C)} - checked
    assert not missing, f"files with no finding at all (each has 12.1 findings): not checked? {sorted(missing)}"
    others = [f for f in found if f[2] not in DEVIATIONS]
    assert not others, f"{len(others)} findings of rules that are not deviations, e.g. {others[:5]}"
    unparsed = [ln for ln in output.splitlines() if "misra" in ln and not FINDING.match(ln)]
    assert not unparsed, unparsed[:5]
    sized = "-D__OPTIMIZE_SIZE__" in check.defines
    for path in sorted(p for p in GENERATED_C.glob("*_f32.c") if _controller_of(p) is None and not _is_estimator(p)):
        branches = _size_branches(path)
        assert branches, f"{path.name} has no size branch"
        inside = [line for f, line, _ in found if Path(f).name == path.name and any(line in b for b in branches)]
        assert bool(inside) == sized, f"{check.name}: {len(inside)} findings in {path.name}'s size branches"


def test_generated_c_has_no_misra_findings_but_the_documented_deviations():
    _assert_only_deviations(DEFAULT)


def test_the_float_c_compiled_for_size_has_no_misra_findings_but_the_documented_deviations():
    _assert_only_deviations(SIZE)


def test_a_seeded_violation_is_found(tmp_path):
    """An integer literal in floating arithmetic (rules 10.3/10.4), the kind of finding the printer
    used to produce: the same command must report it."""
    require_tool("cppcheck", "cppcheck")
    source = tmp_path / "seeded.c"
    source.write_text("double twice(double x);\ndouble twice(double x)\n{\n    const double y = 2*x;\n    return y;\n}\n")
    run = subprocess.run(command([source], tmp_path), capture_output=True, text=True, check=False)
    rules = {rule for _, _, rule in findings(run.stdout + run.stderr)}
    assert rules & {"10.3", "10.4"}, run.stdout + run.stderr


def test_readme_lists_the_deviations():
    text = (ROOT / "docs" / "embedded.md").read_text(encoding="utf-8")
    for rule in DEVIATIONS:
        assert f"| {rule} |" in text, f"docs/embedded.md's MISRA deviations table has no row for rule {rule}"
