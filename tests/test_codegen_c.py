"""The generated C: strict builds on gcc, clang and arm-none-eabi-gcc; no heap, recursion or state.

Its numbers against the reference: tests/test_cross_implementations.py.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import GENERATED_C as GENERATED
from conftest import OS4, PRECISIONS, STRICT, build_c_library, compile_objects, nominal, require_tool
from conftest import c_sources as sources

from derive import catalog
from derive.airframes import builtin_airframe
from derive.catalog import ALL_MODELS
from derive.functions import for_target
from derive.physics import build_model
from derive.reference import inputs_of, random_points, reference, relative_error

CORTEX_M4F = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]


@pytest.mark.parametrize("compiler, package", [("gcc", "gcc"), ("clang", "clang")])
@pytest.mark.parametrize("precision", PRECISIONS)
def test_every_file_compiles_warning_free(request, tmp_path, compiler, package, precision):
    """STRICT at -O2, no diagnostic at all. With gcc that is the build of the shared libraries every
    numeric test calls (conftest.build_c_library: STRICT -O2 -fPIC, each file compiled and checked
    for an empty stderr), so it is not compiled a second time here. clang diagnoses in its front end
    (Sema), whatever the optimization level, so ``-fsyntax-only`` shows every warning STRICT asks for
    without generating code (clang's code generation runs in tests/test_codegen_sanitize.py)."""
    cc = require_tool(compiler, package)
    if compiler == "gcc":
        library = request.getfixturevalue("libraries")[precision]
        assert library.sources == sources(precision) and library.flags[: len(STRICT) + 1] == [*STRICT, "-O2"]
        return
    for src in sources(precision):
        result = subprocess.run([cc, *STRICT, "-O2", "-fsyntax-only", str(src)], capture_output=True, text=True, check=False)
        assert result.returncode == 0 and result.stderr == "", f"{src.name}:\n{result.stderr}"


def test_clang_front_end_reports_what_strict_forbids(tmp_path):
    """Guards the syntax-only check above: a conversion and a double promotion are reported."""
    cc = require_tool("clang", "clang")
    src = tmp_path / "bad.c"
    src.write_text("float f(double d) { float x = d; return x * 2.0; }\n")
    result = subprocess.run([cc, *STRICT, "-O2", "-fsyntax-only", str(src)], capture_output=True, text=True, check=False)
    assert result.returncode != 0 and "-Wimplicit-float-conversion" in result.stderr and "-Wdouble-promotion" in result.stderr


def test_the_size_build_computes_what_the_speed_build_computes(tmp_path, libraries):
    """The float C has two configurations: under ``__OPTIMIZE_SIZE__`` (gcc and clang define it at
    -Os) it clears its Jacobians' structural zeros in a loop, and its rk4 calls f four times;
    otherwise it stores every zero and its rk4 hoists the terms of u and p and shares the angles'
    sin and cos among the stages. Built in that configuration (at -O0 with the macro defined: the same
    source as at -Os, and the same IEEE arithmetic, since ISO C mode contracts nothing; -Os compiles
    the long functions several times slower, and the Cortex-M4F build below compiles every float file
    at -Os under STRICT), every float function with such a branch, of every model, at 1000 points:
    the Jacobians give exactly the outputs of the -O2 library (the numeric tests' build, which
    tests/test_cross_implementations.py checks against the reference), since the loop writes the
    zeros the stores write; rk4, a different evaluation order, is checked against the reference
    (SymPy lambdify) with the float tolerance of the cross-implementation test."""
    cc = require_tool("gcc", "gcc")
    macros = subprocess.run([cc, "-Os", "-dM", "-E", "-"], input="", capture_output=True, text=True, check=True)
    assert "#define __OPTIMIZE_SIZE__ 1" in macros.stdout
    files = sources("float")
    branched = {  # model -> the functions whose body has the branch
        f.stem.removesuffix("_f32"): set(re.findall(r"^void \w+?_f32_(\w+)\([^{]*\{[^}]*?^#if defined\(__OPTIMIZE_SIZE__\)",
                                                    f.read_text(), re.MULTILINE))
        for f in files
    }  # fmt: skip
    assert all({"jacobians", "f_and_jacobians", "rk4"} <= names for names in branched.values()), branched
    small = build_c_library(files, tmp_path / "libsmall.so", "float", opt="-O0", defines=("-D__OPTIMIZE_SIZE__=1",))
    fast = libraries["float"]
    tol = PRECISIONS["float"][3]
    compared = 0
    for name in ALL_MODELS:
        model = catalog.build(name)
        x, u, p = (v.astype(np.float32).astype(float) for v in random_points(model, 1000, seed=11, nominal=nominal(model)))
        for fn in for_target("c_float", model=model):
            if fn.name not in branched[name]:
                continue
            args = inputs_of(model, fn.name, x, u, p)
            if fn.step:
                ref = reference(model)
                got = np.stack([small.evaluate(model, fn.name, *[a[..., i] if np.ndim(a) else a for a in args])[0]
                                for i in range(1000)], axis=-1)  # fmt: skip
                (value,) = ref.evaluate(fn.name, *args)
                err = relative_error(got, value, ref.coupled_step_magnitude(*args)).max()
                assert err <= tol, f"{name} {fn.name} at -Os: relative error {err:.3g} > {tol:g}"
            else:
                for i in range(1000):
                    point = [a[..., i] if np.ndim(a) else a for a in args]
                    for a, b in zip(small.evaluate(model, fn.name, *point), fast.evaluate(model, fn.name, *point), strict=True):
                        np.testing.assert_array_equal(a, b, err_msg=f"{name} {fn.name} at point {i}")
            compared += 1
    assert compared == sum(map(len, branched.values()))


@pytest.mark.parametrize("precision", PRECISIONS)
def test_the_steps_sin_cos_helper_is_within_two_ulp_of_the_exact_values(tmp_path, precision):
    """rk4's helper (``table6_plus[_f32]_rk4_sincos``, static inline, exported here by a test file
    that includes the generated C) gives sin and cos of a + d from sin a and cos a rounded to the
    precision: by the series within NEAR_ANGLE, by sin and cos of at = a + d beyond. Against
    mpmath at 100 bits, over 41 angles in [-pi, pi] and 101 increments in [-NEAR_ANGLE, NEAR_ANGLE]
    plus 8 beyond, every value is within 2 ulp of 1 of the exact one (a series short by one term is
    off by 6e-15 at 0.25 in double, 27 ulp); a NaN or infinite d gives NaN."""
    import ctypes
    import math

    import mpmath

    from derive.codegen import NEAR_ANGLE

    cc = require_tool("gcc", "gcc")
    suffix, dtype, real, _ = PRECISIONS[precision]
    probe = tmp_path / "probe.c"
    signature = f"void probe({precision} s, {precision} co, {precision} d, {precision} at, {precision} sc[2])"
    probe.write_text(f'#include "table6_plus{suffix}.c"\n{signature};\n'
                     f"{signature} {{ table6_plus{suffix}_rk4_sincos(s, co, d, at, sc); }}\n", encoding="utf-8")  # fmt: skip
    library = tmp_path / "libprobe.so"
    subprocess.run([cc, *STRICT, "-O2", "-fPIC", "-shared", f"-I{GENERATED}", str(probe), "-o", str(library), "-lm"],
                   check=True, capture_output=True, text=True)  # fmt: skip
    call = ctypes.CDLL(str(library)).probe
    call.argtypes = [real] * 4 + [ctypes.POINTER(real)]
    out = (real * 2)()
    mpmath.mp.prec = 100
    ulp = float(np.spacing(dtype(1.0)))
    increments = [*np.linspace(-NEAR_ANGLE, NEAR_ANGLE, 101), -3.0, -1.0, -0.3, -0.2501, 0.2501, 0.3, 1.0, 3.0]
    worst = 0.0
    for a in (float(dtype(v)) for v in np.linspace(-math.pi, math.pi, 41)):
        s, co = float(dtype(math.sin(a))), float(dtype(math.cos(a)))
        for d in (float(dtype(v)) for v in increments):
            at = float(dtype(a) + dtype(d))
            call(s, co, d, at, out)
            exact = (mpmath.mpf(a) + mpmath.mpf(d)) if abs(d) <= NEAR_ANGLE else mpmath.mpf(at)
            for got, value in zip(out, (mpmath.sin(exact), mpmath.cos(exact))):
                worst = max(worst, abs(got - float(value)) / ulp)
    assert worst <= 2.0, f"{worst:.2f} ulp"
    for d in (math.nan, math.inf, -math.inf):
        call(0.5, math.sqrt(0.75), d, d, out)
        assert math.isnan(out[0]) and math.isnan(out[1]), d


#: Custom models (``generate --options``) whose h reads no u: without wind, the mocap and rpm outputs
#: see states only, and so does the IMU once the rotor speeds are states (lag). rigid_x + imu (the
#: accelerometer reads the thrust of u) is the control case. Before (void)u these failed -Wextra.
CUSTOM = [("rigid_x", ("imu",)), ("quat_plus", ("mocap",)), ("table6_x", ("rpm",)), ("nearhover_x", ("lag", "imu"))]


@pytest.mark.parametrize(("base", "options"), CUSTOM, ids=["_".join((b, *o)) for b, o in CUSTOM])
def test_custom_models_compile_warning_free(tmp_path, base, options):
    """Every function marks the input arrays it does not read ((void)u), so a custom model's C is as
    warning-free under STRICT as the built-in ones, in double and float."""
    from derive import catalog, codegen

    cc = require_tool("gcc", "gcc")
    model = catalog.custom(base, options)
    for output in codegen.c_outputs(model, builtin_airframe()):
        (tmp_path / Path(output.path).name).write_text(output.text, encoding="utf-8")
    compile_objects(cc, [*STRICT, "-O2"], sorted(tmp_path.glob("*.c")), tmp_path)


def _undefined_symbols(nm: str, obj: Path) -> set[str]:
    """Names an object file needs from elsewhere (``nm -u``)."""
    out = subprocess.run([nm, "-u", str(obj)], capture_output=True, text=True, check=True).stdout
    return {line.split()[-1] for line in out.splitlines() if line.strip()}


def test_float_build_cross_compiles_for_cortex_m4f_without_double_or_heap(tmp_path):
    cc = require_tool("arm-none-eabi-gcc", "gcc-arm-none-eabi")
    nm = require_tool("arm-none-eabi-nm", "binutils-arm-none-eabi")
    for src, obj in zip(sources("float"), compile_objects(cc, [*CORTEX_M4F, *STRICT, "-Os"], sources("float"), tmp_path)):
        undefined = _undefined_symbols(nm, obj)
        forbidden = {s for s in undefined if s.startswith("__aeabi_d") or s in {"malloc", "free", "calloc", "realloc"}}
        assert not forbidden, f"{src.name} needs {sorted(forbidden)}"
        # Only single-precision libm and the compiler's memset (zero-filling Jacobians) are used.
        assert undefined <= {"sinf", "cosf", "sqrtf", "fabsf", "memset"}, f"{src.name}: {sorted(undefined)}"
        # No data or bss: nothing with state outside the functions' stacks.
        size = subprocess.run(["arm-none-eabi-size", str(obj)], capture_output=True, text=True, check=True).stdout
        text, data, bss = (int(v) for v in size.splitlines()[1].split()[:3])
        assert data == 0 and bss == 0 and text > 0


def _function_bodies(code: str) -> dict[str, str]:
    """Function name -> body text, in definition order, for the generated C's layout."""
    bodies: dict[str, str] = {}
    for match in re.finditer(r"^(?:static (?:inline )?)?void (\w+)\((.*?)^}", code, flags=re.DOTALL | re.MULTILINE):
        bodies[match.group(1)] = match.group(2)
    return bodies


def test_generated_c_has_no_heap_recursion_or_mutable_globals():
    for src in sources("double") + sources("float"):
        code = src.read_text()
        assert "malloc" not in code and "free(" not in code
        # "static" only on helper functions: no file-scope or function-scope variables with state.
        assert not re.search(r"\bstatic\b(?! (?:inline )?void \w+\()", code), src.name
        assert not re.search(r"^(?!static (?:inline )?void|void)[A-Za-z_].*;$", code, flags=re.MULTILINE), f"file-scope data in {src.name}"
        lines = [ln for ln in code.splitlines() if ln.startswith("#include")]
        assert lines == ["#include <math.h>", f'#include "{src.stem.removesuffix("_f32")}.h"'], src.name
        # No recursion, direct or mutual: a function only calls functions defined before it.
        bodies = _function_bodies(code)
        assert len(bodies) >= 6, src.name
        defined: list[str] = []
        for name, body in bodies.items():
            calls = set(re.findall(r"\b(\w+)\(", body)) & set(bodies)
            assert calls <= set(defined), f"{src.name}: {name} calls {sorted(calls - set(defined))}"
            defined.append(name)
    for name in ALL_MODELS:
        header = (GENERATED / f"{name}.h").read_text()
        assert "#include" not in header  # self-contained
        assert "static" not in header


def test_rk4_output_may_alias_its_input(libraries):
    lib, model = libraries["double"], build_model("quat_x")
    x, u, p = (v[:, 0] for v in random_points(model, 1, seed=7, nominal=OS4))
    expected = lib.evaluate(model, "rk4", x, u, p, 0.01)[0]
    inout = np.ascontiguousarray(x, dtype=np.float64)
    lib._call("quat_x_rk4", inout, np.ascontiguousarray(u), np.ascontiguousarray(p), 0.01, inout)
    np.testing.assert_array_equal(inout, expected)
    # the step with its Jacobians too (x_next may be x; A_d and B_d as without the aliasing)
    step, A_d, B_d = lib.evaluate(model, "rk4_and_jacobians", x, u, p, 0.01)
    inout = np.ascontiguousarray(x, dtype=np.float64)
    A, B = np.zeros(model.nx * model.nx), np.zeros(model.nx * model.nu)
    lib._call("quat_x_rk4_and_jacobians", inout, np.ascontiguousarray(u), np.ascontiguousarray(p), 0.01, inout, A, B)
    np.testing.assert_array_equal(inout, step)
    np.testing.assert_array_equal(A.reshape(A_d.shape), A_d)
    np.testing.assert_array_equal(B.reshape(B_d.shape), B_d)


def test_headers_link_from_cpp(tmp_path):
    """Firmware in C++ includes the headers directly: extern "C" keeps the C names."""
    cxx = require_tool("g++", "g++")
    cc = require_tool("gcc", "gcc")
    src = tmp_path / "use.cpp"
    includes = "".join(f'#include "{name}.h"\n' for name in ALL_MODELS)
    src.write_text(
        includes + "int main() {\n"
        "    double x[TABLE6_PLUS_NX] = {0}, u[TABLE6_PLUS_NU] = {200, 200, 200, 200};\n"
        "    double p[TABLE6_PLUS_NP] = TABLE6_PLUS_DEFAULT_PARAMS, xn[TABLE6_PLUS_NX];\n"
        "    table6_plus_rk4(x, u, p, 0.001, xn);\n"
        "    return xn[TABLE6_PLUS_X_Z_DOT] == xn[TABLE6_PLUS_X_Z_DOT] ? 0 : 1;\n}\n"
    )
    obj = tmp_path / "table6_plus.o"
    subprocess.run([cc, *STRICT, "-c", str(GENERATED / "table6_plus.c"), "-o", str(obj)], check=True)
    exe = tmp_path / "use"
    subprocess.run([cxx, "-std=c++11", "-Wall", "-Wextra", "-Werror", f"-I{GENERATED}", str(src), str(obj), "-o", str(exe), "-lm"], check=True)
    assert subprocess.run([str(exe)], check=False).returncode == 0
