"""Projects that use only the build fragments of generated/c: README's CMake and Make snippets, built.

The CMake project is README's own ``cmake-consumer`` block (``path/to/`` pointed at this repository)
around README's ``hover.c``; it must configure, build (linking libm through the INTERFACE target) and
print what README shows. The Make projects define ``CFLAGS`` recursively with
``-I$(QUADCOPTER_MODELS_DIR)`` and include another makefile after the fragment, the case in which a
late-expanded ``QUADCOPTER_MODELS_DIR`` turned into ``./``; one of them is README's ``make-consumer``
block verbatim.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

from conftest import require_tool
from test_readme import BLOCKS, console_steps

ROOT = Path(__file__).resolve().parent.parent
GENERATED_C = ROOT / "generated" / "c"

# A float program for the Make projects: the hover rotor speed from the inverse mixer.
PLANT_C = r"""
#include <math.h>
#include <stdio.h>
#include "table6_plus.h"

int main(void)
{
    const float p[TABLE6_PLUS_NP] = TABLE6_PLUS_DEFAULT_PARAMS_F32;
    const float U[4] = {p[TABLE6_PLUS_P_M] * p[TABLE6_PLUS_P_G], 0.0F, 0.0F, 0.0F};
    float omega_sq[TABLE6_PLUS_NROTORS];
    table6_plus_f32_allocate(U, p, omega_sq);
    printf("%.2f\n", (double)sqrtf(omega_sq[0]));
    return 0;
}
"""
# sqrt(m g / (4 b)) for OS4: sqrt(0.650 * 9.81 / (4 * 3.13e-5)) = 225.678 rad/s.
PLANT_PRINTS = "225.68\n"
RULES_MK = "plant: plant.c $(SRCS)\n\t$(CC) $(CFLAGS) -o $@ $^ $(LDLIBS)\n"


def _block(kind: str) -> str:
    (block,) = [b for b in BLOCKS if b.kind == kind]
    return block.text


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in {"MAKEFLAGS", "MFLAGS", "MAKELEVEL"}}


def _run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=300, check=False)


def test_cmake_consumer_from_readme_configures_builds_and_runs(tmp_path):
    cmake = require_tool("cmake", "cmake")
    require_tool("cc", "gcc")
    project = tmp_path / "project"
    project.mkdir()
    (project / "CMakeLists.txt").write_text(_block("cmake-consumer").replace("path/to/", f"{ROOT}/"))
    (project / "hover.c").write_text(_block("c-program"))
    build = tmp_path / "build"
    configure = _run([cmake, "-S", str(project), "-B", str(build)], tmp_path)
    assert configure.returncode == 0, configure.stdout + configure.stderr
    compiled = _run([cmake, "--build", str(build)], tmp_path)
    assert compiled.returncode == 0, compiled.stdout + compiled.stderr
    run = _run([str(build / "hover")], tmp_path)
    ((_, expected),) = console_steps(_block("c-build"))
    assert run.returncode == 0 and run.stdout.rstrip("\n") == expected


def test_cmake_float_target_carries_include_dir_and_libm(tmp_path):
    cmake = require_tool("cmake", "cmake")
    project = tmp_path / "project"
    project.mkdir()
    (project / "CMakeLists.txt").write_text(
        "cmake_minimum_required(VERSION 3.13)\nproject(plant C)\n"
        f"include({GENERATED_C}/quadcopter_models.cmake)\n"
        f"include({GENERATED_C}/quadcopter_models.cmake)\n"  # twice: the targets are defined once
        "add_executable(plant plant.c)\ntarget_link_libraries(plant PRIVATE quadcopter_models_f32)\n"
    )
    (project / "plant.c").write_text(PLANT_C)
    build = tmp_path / "build"
    for step in ([cmake, "-S", str(project), "-B", str(build)], [cmake, "--build", str(build)]):
        result = _run(step, tmp_path)
        assert result.returncode == 0, result.stdout + result.stderr
    assert _run([str(build / "plant")], tmp_path).stdout == PLANT_PRINTS


def _make_project(folder: Path, makefile: str) -> subprocess.CompletedProcess:
    folder.mkdir(parents=True)
    (folder / "Makefile").write_text(makefile)
    (folder / "rules.mk").write_text(RULES_MK)
    (folder / "plant.c").write_text(PLANT_C)
    return _run(["make", "--no-print-directory", "plant"], folder)


def _late_cflags_makefile(fragment_dir: Path) -> str:
    """The failing case of the issue: recursive CFLAGS naming the folder, an include after the fragment."""
    return (
        "CFLAGS = -std=c99 -O0 -Wall -Wextra -Werror -I$(QUADCOPTER_MODELS_DIR)\n"
        f"include {fragment_dir}/quadcopter_models.mk\n"
        "SRCS := $(QUADCOPTER_MODELS_F32_SOURCES)\n"
        "LDLIBS := $(QUADCOPTER_MODELS_LDLIBS)\n"
        "include rules.mk\n"
    )


def test_make_consumer_with_recursive_cflags_and_a_later_include_builds(tmp_path):
    require_tool("make", "make")
    require_tool("cc", "gcc")
    result = _make_project(tmp_path / "p", _late_cflags_makefile(GENERATED_C))
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"-I{GENERATED_C}/" in result.stdout  # the folder, not ./
    assert _run([str(tmp_path / "p" / "plant")], tmp_path).stdout == PLANT_PRINTS


def test_the_old_late_expanding_fragment_fails_that_build(tmp_path):
    """Guards the test above: with ``?=`` (expanded when used) the same project gets -I./ and fails."""
    require_tool("make", "make")
    old = tmp_path / "old_c"
    shutil.copytree(GENERATED_C, old)
    text = (old / "quadcopter_models.mk").read_text()
    text, n = re.subn(
        r"ifeq .*?\nendif\n", "QUADCOPTER_MODELS_DIR ?= $(dir $(lastword $(MAKEFILE_LIST)))\n", text, flags=re.DOTALL
    )
    assert n == 1
    (old / "quadcopter_models.mk").write_text(text)
    result = _make_project(tmp_path / "p", _late_cflags_makefile(old))
    assert result.returncode != 0 and "-I " not in result.stdout and " -I./ " in result.stdout + " "


def test_make_consumer_from_readme_builds(tmp_path):
    require_tool("make", "make")
    require_tool("cc", "gcc")
    block = _block("make-consumer").replace("path/to/", f"{ROOT}/")
    makefile = "CFLAGS = -std=c99 -O0 -Wall -Wextra -Werror\n" + block + "include rules.mk\n"
    result = _make_project(tmp_path / "p", makefile)
    assert result.returncode == 0, result.stdout + result.stderr
    assert _run([str(tmp_path / "p" / "plant")], tmp_path).stdout == PLANT_PRINTS


def test_make_fragment_folder_can_be_set_without_the_final_slash(tmp_path):
    require_tool("make", "make")
    makefile = (
        f"QUADCOPTER_MODELS_DIR := {GENERATED_C}\n"
        f"include {GENERATED_C}/quadcopter_models.mk\n"
        "show:\n\t@echo $(firstword $(QUADCOPTER_MODELS_SOURCES))\n"
    )
    (tmp_path / "Makefile").write_text(makefile)
    result = _run(["make", "--no-print-directory", "show"], tmp_path)
    assert result.stdout == f"{GENERATED_C}/table6_plus.c\n", result.stderr
