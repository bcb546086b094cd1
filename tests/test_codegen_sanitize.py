"""The generated C under AddressSanitizer and UndefinedBehaviorSanitizer, on random and extreme inputs.

Extreme inputs (NaN, +-Inf, +-1e300, zero inertia and mass in p) must not trigger a sanitizer report;
they produce NaN or Inf in the outputs (IEEE arithmetic), which README states.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import compile_objects, nominal, require_tool

from derive.catalog import ALL_MODELS, build
from derive.functions import for_target

ROOT = Path(__file__).resolve().parent.parent
GENERATED = ROOT / "generated" / "c"
#: -g1: line tables, which the sanitizers' reports need; full -g makes gcc track every local of the
#: step's Jacobians (thousands of them) and compiles 3 times slower (quat_x_dc.c: 17.5 s, 5.2 s with -g1).
#: The level is each build's (BUILDS): -O0, since the instrumentation checks the same at every level and
#: -O1 compiles the step's Jacobians 2.5 (gcc) to 3.7 (clang) times slower (quat_x_dc.c with -g1: gcc
#: 5.0 s against 2.0 s, clang 8.9 against 2.4 s); -Os where the code itself differs.
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g1"]


def _call(model, fn, real: str, sfx: str) -> list[str]:
    """Declarations and the call of one declared function; its outputs go into the sink."""
    lines, args = [], []
    for array in fn.input_arrays():
        args.append({"U": "U"}.get(array.name, array.name))
    for array in fn.output_arrays():
        local = f"o_{fn.name}_{array.name}"
        lines.append(f"{real} {local}[{array.size(model)}];")
        args.append(local)
    lines.append(f"{model.name}{sfx}_{fn.name}({', '.join(args)});")
    for array in fn.output_arrays():
        lines.append(f"for (int i = 0; i < {array.size(model)}; ++i) sink += (double)o_{fn.name}_{array.name}[i];")
    return lines


def _driver(precision: str) -> str:
    """A C program that reads cases from stdin and calls every declared function of every model on
    them (derive.functions), the RK4 step also in place."""
    real, sfx = ("double", "") if precision == "double" else ("float", "_f32")
    target = "c_double" if precision == "double" else "c_float"
    calls = []
    for name in ALL_MODELS:
        m = build(name)
        n = name.upper()
        functions = for_target(target, model=m)
        body = [
            f"{real} x[{n}_NX], u[{n}_NU], p[{n}_NP], dt, U[4] = {{0}};",
            "if (fread(x, sizeof x, 1, stdin) != 1 || fread(u, sizeof u, 1, stdin) != 1 ||",
            "    fread(p, sizeof p, 1, stdin) != 1 || fread(&dt, sizeof dt, 1, stdin) != 1) return 2;",
        ]
        if any(fn.name == "mixer" for fn in functions):
            body.append(f"{name}{sfx}_mixer(u, p, U);  /* the allocation gets U the rotors produce */")
        for fn in functions:
            body += _call(m, fn, real, sfx)
        body.append(f"{name}{sfx}_rk4(x, u, p, dt, x);  /* in place */")
        body.append(f"for (int i = 0; i < {m.nx}; ++i) sink += (double)x[i];")
        calls.append("\n    {\n" + "".join(f"        {line}\n" for line in body) + "    }")
    includes = "\n".join(f'#include "{name}.h"' for name in ALL_MODELS)
    return f"""#include <stdio.h>
{includes}

int main(void)
{{
    double sink = 0.0;
    long cases = 0;
    for (;;) {{
        int c = getchar();
        if (c == EOF) break;
        ++cases;
{"".join(calls)}
    }}
    printf("%ld cases, sink %g\\n", cases, sink);
    return 0;
}}
"""


def _cases(precision: str) -> bytes:
    """Random and extreme cases: a marker byte, then each model's x, u, p, dt in order."""
    dtype = np.float64 if precision == "double" else np.float32
    rng = np.random.default_rng(11)
    extremes = [np.nan, np.inf, -np.inf, 1e300, -1e300, 0.0, -0.0, 1e-300]
    blob = bytearray()
    for case in range(200):
        blob += b"C"
        for name in ALL_MODELS:
            m = build(name)
            base = nominal(m)
            x, u, p = rng.normal(0, 3, m.nx), rng.uniform(0, 800, m.nu), base * rng.uniform(0.5, 2, m.npar)
            dt = np.array([0.01])
            if case >= 50:  # extreme values sprinkled into every array
                for arr in (x, u, p, dt):
                    hits = rng.random(arr.size) < 0.3
                    arr[hits] = rng.choice(extremes, hits.sum())
            if case % 7 == 0:
                p[[m.param_names.index(k) for k in ("m", "Ixx", "Iyy", "Izz")]] = 0.0  # zero mass and inertia
            for arr in (x, u, p, dt):
                with np.errstate(over="ignore"):
                    blob += arr.astype(dtype).tobytes()
    return bytes(blob)


#: The float C's other configuration, the one gcc and clang select at -Os (``__OPTIMIZE_SIZE__``: the
#: Jacobians' zeros cleared in loops, rk4 calling f four times; the double C has no such branch),
#: compiled at -O0 with the macro defined: the instrumentation checks the source the same at every
#: level, and -Os compiles the step's Jacobians several times slower.
SIZE_CONFIGURATION = ("-O0", "-D__OPTIMIZE_SIZE__=1")
#: (precision, compiler, its Debian package, flags): both compilers, both precisions at -O0, and the
#: float C once more in its size configuration.
BUILDS = [
    ("double", "gcc", "gcc", ("-O0",)), ("double", "clang", "clang", ("-O0",)),
    ("float", "gcc", "gcc", ("-O0",)), ("float", "clang", "clang", ("-O0",)), ("float", "gcc", "gcc", SIZE_CONFIGURATION),
]  # fmt: skip


@pytest.mark.parametrize(
    "precision, compiler, package, level", BUILDS,
    ids=[f"{b[0]}-{b[1]}{'-size' if b[3] == SIZE_CONFIGURATION else b[3][0]}" for b in BUILDS],
)  # fmt: skip
def test_sanitizers_stay_silent_on_extreme_inputs(tmp_path, compiler, package, precision, level):
    cc = require_tool(compiler, package)
    driver = tmp_path / "driver.c"
    driver.write_text(_driver(precision))
    suffix = "" if precision == "double" else "_f32"
    srcs = [driver] + [GENERATED / f"{name}{suffix}.c" for name in ALL_MODELS]
    exe = tmp_path / "driver"
    flags = [*SANITIZE, *level]
    objects = compile_objects(cc, ["-std=c99", *flags, f"-I{GENERATED}"], srcs, tmp_path)
    if level == SIZE_CONFIGURATION:  # the float files do take the branch of -Os then
        probe = subprocess.run([cc, "-Os", "-dM", "-E", "-"], input="", capture_output=True, text=True, check=True)
        assert "#define __OPTIMIZE_SIZE__ 1" in probe.stdout
        assert all("#if defined(__OPTIMIZE_SIZE__)" in src.read_text() for src in srcs[1:])
    link = subprocess.run([cc, *flags, *map(str, objects), "-o", str(exe), "-lm"], capture_output=True, text=True, check=False)
    assert link.returncode == 0, link.stderr
    run = subprocess.run(
        [str(exe)], input=_cases(precision), capture_output=True, check=False, timeout=300,
        env={"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0", "UBSAN_OPTIONS": "print_stacktrace=1"},
    )  # fmt: skip
    stderr = run.stderr.decode()
    assert run.returncode == 0, stderr
    assert "runtime error" not in stderr and "Sanitizer" not in stderr, stderr
    assert run.stdout.decode().startswith("200 cases")


@pytest.mark.parametrize("compiler, package", [("gcc", "gcc"), ("clang", "clang")])
def test_the_sanitizer_build_does_report_a_real_bug(tmp_path, compiler, package):
    """Guards the test above against a sanitizer that is silently inactive on this machine."""
    cc = require_tool(compiler, package)
    src = tmp_path / "bug.c"
    src.write_text("int main(void) { volatile int i = 4; int a[4] = {0}; a[i] = 1; return a[0]; }\n")
    exe = tmp_path / "bug"
    subprocess.run([cc, "-std=c99", *SANITIZE, "-O0", str(src), "-o", str(exe)], check=True, capture_output=True)
    run = subprocess.run([str(exe)], capture_output=True, check=False)
    assert run.returncode != 0 and b"runtime error" in run.stderr
