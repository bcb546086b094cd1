"""Cortex-M4F code size in float: our generated *_f32.c beside CasADi's casadi_real=float output.

Two measures per implementation, both with ``arm-none-eabi-gcc`` and :data:`MCU_FLAGS`, at each
optimization level of :data:`LEVELS` (-Os and -O2):

* own code per function: ``arm-none-eabi-nm -S`` of the object built with -ffunction-sections
  (CasADi: the exported evaluation function plus the static helpers it is made of; its metadata
  API, ``*_n_in``, ``*_sparsity_out``, ... is left out, as a linker would drop it);
* the linked image: f, jacobians and rk4 called from one entry point, linked with newlib-nano's
  libm and libgcc and ``--gc-sections``: what the three cost in flash, math library included.

``arm-none-eabi-nm -u`` of the objects lists the external routines each needs, ``arm-none-eabi-nm``
of the linked image the ones it ended up with; ``__aeabi_d*`` (and ``__aeabi_f2d``, float to double)
are libgcc's software double-precision routines (the Cortex-M4F FPU is single precision only).

:func:`own_sizes` (the real-world section) measures ours only, every function a model has, at a
given optimization level: the same own code per function, and its stack from gcc's
``-fstack-usage`` (the frame of the function itself) and ``-fcallgraph-info=su`` (which of the
file's functions it calls, so that rk4's depth includes the f it calls).
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import casadi as ca

from bench.sources import BENCHED, casadi_code, casadi_functions
from derive.functions import Function, by_name
from derive.model import Model

__all__ = ["LEVELS", "MCU_FLAGS", "SECTIONS", "TARGET", "own_sizes", "sizes"]

ROOT = Path(__file__).resolve().parent.parent
MCU_FLAGS = ["-Os", "-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
SECTIONS = ["-ffunction-sections", "-fdata-sections"]
#: The optimization levels the sizes are measured at (the first is :data:`MCU_FLAGS`' own): -Os, what
#: flash-bound firmware builds with, and -O2, the firmware example's default (examples/firmware).
LEVELS = ("-Os", "-O2")
#: The functions of the 2 KiB target (f + jacobians + rk4), the ones an EKF on a microcontroller calls.
TARGET = ("f", "jacobians", "rk4")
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


def _flags(level: str) -> list[str]:
    """:data:`MCU_FLAGS` at the optimization ``level``."""
    return [level, *MCU_FLAGS[1:]]


def _link(entry: str, sources: list[Path], out: Path, includes: list[str], level: str) -> dict:
    entry_c = out.with_suffix(".entry.c")
    entry_c.write_text(entry, encoding="utf-8")
    elf = out.with_suffix(".elf")
    _run(
        [
            CC,
            *_flags(level),
            *SECTIONS,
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


def _arrays(model: Model, functions: list[Function]) -> str:
    """``static float`` arrays of the entry point: every array the functions take or write, once."""
    arrays = {a.name: a for fn in functions for a in fn.input_arrays() + fn.output_arrays()}
    sizes = ", ".join(a.name + (f"[{a.size(model)}]" if a.shape else "") for a in arrays.values())
    return f"static float {sizes};"


def _measures(per: dict[str, int], undefined: set[str], linked: dict) -> dict:
    return {
        "per_function": per,
        "f_jac_rk4": sum(per[k] for k in TARGET),
        "linked": linked,
        "undefined": sorted(undefined),
        "aeabi_d": sorted(s for s in undefined if s.startswith("__aeabi_d")),
        "soft_double": sorted(s for s in undefined if soft_double(s)),
    }


def _code_of(table: dict[str, int], prefix: str, name: str) -> int:
    """Code bytes of our function ``name`` and of a copy gcc kept of the static helper only it calls
    (rk4's ``_sincos``, kept as ``.constprop.0`` or the like). The step Jacobians' chain rule and its
    stage, which two functions share, count as called routines, not as either's code."""
    own = re.compile(rf"{re.escape(prefix + name)}(_sincos)?(\.\w+)*")
    return sum(size for symbol, size in table.items() if own.fullmatch(symbol))


def _ours(model: Model, out: Path, level: str) -> dict:
    source = ROOT / "generated" / "c" / f"{model.name}_f32.c"
    inc = [f"-I{ROOT / 'generated' / 'c'}"]
    obj = out / f"ours_{model.name}_f32.o"
    _run([CC, *_flags(level), *SECTIONS, "-std=c99", *inc, "-c", str(source), "-o", str(obj)])
    table = {name: size for name, kind, size in _symbols(obj) if kind in "tT"}
    per = {fn.name: _code_of(table, f"{model.name}_f32_", fn.name) for fn in BENCHED}
    target = [by_name(k) for k in TARGET]
    calls = " ".join(f"{model.name}_f32_{fn.name}({', '.join(fn.inputs + fn.outputs)});" for fn in target)
    entry = f'#include "{model.name}.h"\n{_arrays(model, target)}\nvoid bench_entry(void);\nvoid bench_entry(void) {{ {calls} }}\n'
    linked = _link(entry, [source], out / f"ours_{model.name}", inc, level)
    return _measures(per, _undefined(obj), linked)


def _casadi(model: Model, out: Path, level: str) -> dict:
    per, undefined = {}, set()
    fns = casadi_functions(model, "ca32")
    for fn in (fn for fn in BENCHED if fn.name in fns):  # CasADi has no jacobians_sparse
        code, names = casadi_code(model, "float", (fn.name,), fns)
        source = out / f"ca32_{model.name}_{fn.name}.c"
        source.write_text(code, encoding="utf-8")
        obj = source.with_suffix(".o")
        _run([CC, *_flags(level), *SECTIONS, "-c", str(source), "-o", str(obj)])
        per[fn.name] = sum(
            size for name, t, size in _symbols(obj) if t == "t" or (t == "T" and name == names[fn.name])
        )
        if fn.name in TARGET:
            undefined |= _undefined(obj)
    code, names = casadi_code(model, "float", TARGET, fns)
    source = out / f"ca32_{model.name}_all.c"
    source.write_text(code, encoding="utf-8")
    target = [by_name(k) for k in TARGET]
    lines = ["typedef long long int casadi_int;"]
    lines += [
        f"int {names[k]}(const float **arg, float **res, casadi_int *iw, float *w, int mem);" for k in TARGET
    ]
    lines += [
        _arrays(model, target),
        f"static float w[{max(fns[k].sz_w() for k in TARGET)}];",
        "static casadi_int iw[8];",
    ]
    lines += ["void bench_entry(void);", "void bench_entry(void)", "{"]
    for i, fn in enumerate(target):
        ins = ", ".join(f"&{a.name}" if a.shape == () else a.name for a in fn.input_arrays())
        lines += [
            f"    const float *in{i}[8] = {{{ins}}};",
            f"    float *out{i}[8] = {{{', '.join(fn.outputs)}}};",
        ]
        lines.append(f"    {names[fn.name]}(in{i}, out{i}, iw, w, 0);")
    lines += ["}", ""]
    linked = _link("\n".join(lines), [source], out / f"ca32_{model.name}", [], level)
    return _measures(per, undefined, linked)


def _stack(su: Path) -> dict[str, tuple[int, str]]:
    """Function -> (frame bytes, gcc's qualifier: static, dynamic, bounded) from a ``.su`` file."""
    frames = {}
    for line in su.read_text(encoding="utf-8").splitlines():
        where, size, qualifier = line.split("\t")
        frames[where.rsplit(":", 1)[-1]] = (int(size), qualifier)
    return frames


def _calls(ci: Path) -> dict[str, set[str]]:
    """Caller -> callees of the call graph ``-fcallgraph-info`` writes (VCG: one ``edge:`` a line)."""
    edges: dict[str, set[str]] = {}
    for line in ci.read_text(encoding="utf-8").splitlines():
        m = re.match(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', line)
        if m:  # names as the .su file has them: no "file:" prefix, a clone without its number
            caller, callee = (re.sub(r"\.\d+$", "", n.rsplit(":", 1)[-1]) for n in m.groups())
            edges.setdefault(caller, set()).add(callee)
    return edges


def own_sizes(model: Model, functions: tuple[Function, ...], level: str, out: Path) -> dict:
    """Our ``<model>_f32.c`` at ``level`` (``-Os``, ``-O2``): per function of ``functions``, its code
    bytes, its own stack frame, and its stack depth through the file's functions it calls (the
    library routines it calls, ``sinf`` or ``memset``, are listed, their stack not counted)."""
    out.mkdir(parents=True, exist_ok=True)
    source = ROOT / "generated" / "c" / f"{model.name}_f32.c"
    obj = out / f"ours_{model.name}_f32{level}.o"
    flags = [*_flags(level), *SECTIONS, "-fstack-usage", "-fcallgraph-info=su"]
    _run([CC, *flags, "-std=c99", f"-I{source.parent}", "-c", str(source), "-o", str(obj)])
    code = {name: size for name, kind, size in _symbols(obj) if kind in "tT"}
    frames, calls = _stack(obj.with_suffix(".su")), _calls(obj.with_suffix(".ci"))

    def depth(name: str) -> int:
        inner = [depth(c) for c in calls.get(name, ()) if c in frames and c != name]
        return frames[name][0] + max(inner, default=0)

    result = {}
    for fn in functions:
        name = f"{model.name}_f32_{fn.name}"
        result[fn.name] = {
            "bytes": _code_of(code, f"{model.name}_f32_", fn.name),
            "frame": frames[name][0],
            "qualifier": frames[name][1],
            "stack": depth(name),
            "calls": sorted(c.removeprefix(f"{model.name}_f32_") for c in calls.get(name, ())),
        }
    return result


def sizes(model: Model, out: Path, level: str = LEVELS[0]) -> dict:
    """{"ours": ..., "casadi": ...} at the optimization ``level``: per-function bytes, the three
    together, linked .text, externals."""
    out.mkdir(parents=True, exist_ok=True)
    return {"ours": _ours(model, out, level), "casadi": _casadi(model, out, level), "casadi_version": ca.__version__}
