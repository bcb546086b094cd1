"""Cortex-M4F code size in float: our generated *_f32.c beside CasADi's casadi_real=float output.

Two measures per implementation, both with ``arm-none-eabi-gcc -Os`` and :data:`MCU_FLAGS`:

* own code per function: ``arm-none-eabi-nm -S`` of the object built with -ffunction-sections
  (CasADi: the exported evaluation function plus the static helpers it is made of; its metadata
  API, ``*_n_in``, ``*_sparsity_out``, ... is left out, as a linker would drop it);
* the linked image: f, jacobians and rk4 called from one entry point, linked with newlib-nano's
  libm and libgcc and ``--gc-sections``: what the three cost in flash, math library included.

``arm-none-eabi-nm -u`` of the objects lists the external routines each needs, ``arm-none-eabi-nm``
of the linked image the ones it ended up with; ``__aeabi_d*`` (and ``__aeabi_f2d``, float to double)
are libgcc's software double-precision routines (the Cortex-M4F FPU is single precision only).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import casadi as ca

from bench.sources import casadi_code
from derive.casadi_backend import build_functions
from derive.model import Model

__all__ = ["MCU_FLAGS", "sizes"]

ROOT = Path(__file__).resolve().parent.parent
MCU_FLAGS = ["-Os", "-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
_SECTIONS = ["-ffunction-sections", "-fdata-sections"]
_KINDS = ("f", "jacobians", "rk4")
CC = "arm-none-eabi-gcc"


def _run(cmd: list[str]) -> str:
    result = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"command failed: {' '.join(cmd)}\n{result.stderr}")
    return result.stdout


def _symbols(obj: Path) -> list[tuple[str, str, int]]:
    """(name, nm type, size) of every sized symbol."""
    rows = []
    for line in _run(["arm-none-eabi-nm", "-S", str(obj)]).splitlines():
        parts = line.split()
        if len(parts) == 4:
            rows.append((parts[3], parts[2], int(parts[1], 16)))
    return rows


def _undefined(obj: Path) -> set[str]:
    return {
        line.split()[-1] for line in _run(["arm-none-eabi-nm", "-u", str(obj)]).splitlines() if line.strip()
    }


def _text_size(elf: Path) -> int:
    for line in _run(["arm-none-eabi-size", "-A", str(elf)]).splitlines():
        parts = line.split()
        if parts and parts[0] == ".text":
            return int(parts[1])
    raise RuntimeError(f"no .text in {elf}")


_SOFT_DOUBLE_CONVERSIONS = {"__aeabi_f2d", "__aeabi_i2d", "__aeabi_ui2d", "__aeabi_l2d", "__aeabi_ul2d"}


def soft_double(name: str) -> bool:
    """A libgcc software double-precision routine (``__aeabi_d*`` and the conversions to double)."""
    return name.startswith("__aeabi_d") or name in _SOFT_DOUBLE_CONVERSIONS


def _link(entry: str, sources: list[Path], out: Path, includes: list[str]) -> dict:
    entry_c = out.with_suffix(".entry.c")
    entry_c.write_text(entry, encoding="utf-8")
    elf = out.with_suffix(".elf")
    _run(
        [
            CC,
            *MCU_FLAGS,
            *_SECTIONS,
            "-std=c99",
            *includes,
            "-nostartfiles",
            "--specs=nano.specs",
            "--specs=nosys.specs",
            "-Wl,--gc-sections",
            "-Wl,-e,bench_entry",
            str(entry_c),
            *map(str, sources),
            "-lm",
            "-o",
            str(elf),
        ]
    )
    linked = {name for name, _, _ in _symbols(elf)}
    return {
        "text": _text_size(elf),
        "aeabi_d": sorted(n for n in linked if n.startswith("__aeabi_d")),
        "soft_double": sorted(n for n in linked if soft_double(n)),
    }


def _ours(model: Model, out: Path) -> dict:
    source = ROOT / "generated" / "c" / f"{model.name}_f32.c"
    inc = [f"-I{ROOT / 'generated' / 'c'}"]
    obj = out / f"ours_{model.name}_f32.o"
    _run([CC, *MCU_FLAGS, *_SECTIONS, "-std=c99", *inc, "-c", str(source), "-o", str(obj)])
    table = {name: size for name, kind, size in _symbols(obj) if kind in "tT"}
    per = {k: table[f"{model.name}_f32_{k}"] for k in _KINDS + ("f_and_jacobians",)}
    n, N = model.name, model.name.upper()
    entry = "\n".join(
        [
            f'#include "{n}.h"',
            f"static float x[{N}_NX], u[{N}_NU], p[{N}_NP], xd[{N}_NX], A[{N}_NX * {N}_NX], B[{N}_NX * {N}_NU];",
            "void bench_entry(void);",
            "void bench_entry(void)",
            f"{{ {n}_f32_f(x, u, p, xd); {n}_f32_jacobians(x, u, p, A, B); {n}_f32_rk4(x, u, p, 0.001F, xd); }}",
            "",
        ]
    )
    undefined = _undefined(obj)
    return {
        "per_function": per,
        "f_jac_rk4": sum(per[k] for k in _KINDS),
        "linked": _link(entry, [source], out / f"ours_{model.name}", inc),
        "undefined": sorted(undefined),
        "aeabi_d": sorted(s for s in undefined if s.startswith("__aeabi_d")),
        "soft_double": sorted(s for s in undefined if soft_double(s)),
    }


def _casadi(model: Model, out: Path) -> dict:
    per, undefined = {}, set()
    for kind in _KINDS + ("f_and_jacobians",):
        code, names = casadi_code(model, "float", (kind,))
        source = out / f"ca32_{model.name}_{kind}.c"
        source.write_text(code, encoding="utf-8")
        obj = source.with_suffix(".o")
        _run([CC, *MCU_FLAGS, *_SECTIONS, "-c", str(source), "-o", str(obj)])
        per[kind] = sum(
            size for name, t, size in _symbols(obj) if t == "t" or (t == "T" and name == names[kind])
        )
        if kind in _KINDS:
            undefined |= _undefined(obj)
    code, names = casadi_code(model, "float", _KINDS)
    source = out / f"ca32_{model.name}_all.c"
    source.write_text(code, encoding="utf-8")
    fns = build_functions(model)
    work = max(fn.sz_w() for fn in (fns.f, fns.jacobians, fns.rk4)) + 16 * model.nx * model.nx
    lines = ["typedef long long int casadi_int;"]
    lines += [
        f"int {names[k]}(const float **arg, float **res, casadi_int *iw, float *w, int mem);" for k in _KINDS
    ]
    lines += [
        (
            f"static float x[{model.nx}], u[{model.nu}], p[{model.np}], dt, xd[{model.nx}], "
            f"A[{model.nx * model.nx}], B[{model.nx * model.nu}], w[{work}];"
        ),
        "static casadi_int iw[8];",
        "void bench_entry(void);",
        "void bench_entry(void)",
        "{",
        "    const float *in[8] = {x, u, p, &dt};",
        "    float *r1[8] = {xd}, *r2[8] = {A, B};",
        f"    {names['f']}(in, r1, iw, w, 0);",
        f"    {names['jacobians']}(in, r2, iw, w, 0);",
        f"    {names['rk4']}(in, r1, iw, w, 0);",
        "}",
        "",
    ]
    return {
        "per_function": per,
        "f_jac_rk4": sum(per[k] for k in _KINDS),
        "linked": _link("\n".join(lines), [source], out / f"ca32_{model.name}", []),
        "undefined": sorted(undefined),
        "aeabi_d": sorted(s for s in undefined if s.startswith("__aeabi_d")),
        "soft_double": sorted(s for s in undefined if soft_double(s)),
    }


def sizes(model: Model, out: Path) -> dict:
    """{"ours": ..., "casadi": ...}: per-function bytes, the three together, linked .text, externals."""
    out.mkdir(parents=True, exist_ok=True)
    return {"ours": _ours(model, out), "casadi": _casadi(model, out), "casadi_version": ca.__version__}
