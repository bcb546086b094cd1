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

:func:`flight_instructions` counts what the firmware example's closed loop (examples/firmware:
the generated plant under the generated cascaded PID) executes in QEMU, per call of the controller's
step, the plant's step and the sensor model. ``python -m bench.mcu [MODEL ...]`` (``make
firmware-insns``) prints it.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

import casadi as ca

from bench.sources import BENCHED, casadi_code, casadi_functions
from derive.functions import Function, by_name
from derive.model import Model

__all__ = ["FLIGHT_MODELS", "LEVELS", "MCU_FLAGS", "SECTIONS", "TARGET", "flight_instructions", "own_sizes", "sizes"]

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


# -- instructions per step of the firmware's closed loop (QEMU) ----------------------------------------

#: The models whose firmware loop is counted: an Euler-angle base model, and the quaternion model with
#: motor lag, wind and sensors (its controller reads the gyroscope of the generated ``h``).
FLIGHT_MODELS = ("table6_plus", "quat_x_real")
#: QEMU as ``make firmware-run`` starts it (examples/firmware/Makefile, QEMU_FLAGS), then one guest
#: instruction per translation block (``-singlestep``) and a trace line before every block QEMU
#: executes, unchained so that none is skipped (``-d exec,nochain``): one line per executed
#: instruction, naming the ELF symbol its address lies in. QEMU counts instructions; it models no
#: cycles (no pipeline, no flash wait states; DWT CYCCNT does not run).
QEMU = ["qemu-system-arm", "-M", "mps2-an386", "-nographic", "-monitor", "none",
        "-semihosting-config", "enable=on,target=native"]  # fmt: skip
TRACE = ["-singlestep", "-d", "exec,nochain"]
FIRMWARE = ROOT / "examples" / "firmware"


def _defined(objects: list[Path]) -> set[str]:
    """The functions the objects define (clone suffixes dropped)."""
    out = _run(["arm-none-eabi-nm", "--defined-only", *map(str, objects)])
    return {p[2].split(".")[0] for p in (line.split() for line in out.splitlines()) if len(p) == 3 and p[1] in "tT"}


def _owner(symbol: str, functions: dict[str, str]) -> str | None:
    """The counted function ``symbol`` is, or is a static helper of (``<model>_f32_rk4_sincos``)."""
    return next((f for f in functions if symbol == f or symbol.startswith(f + "_")), None)


def _count(elf: Path, functions: dict[str, str], loop: set[str], timeout: float) -> tuple[str, int, dict, int, int]:
    """Run ``elf`` under :data:`QEMU` with :data:`TRACE` and charge every executed instruction (see
    :func:`flight_instructions`): (the console output, the exit status, per counted function the
    instruction count of each call, the loop's own instructions, all instructions). The trace goes
    through a pipe and is counted as it comes: a whole flight is some ten million lines."""
    read, write = os.pipe()
    command = [*QEMU, *TRACE, "-D", f"/dev/fd/{write}", "-kernel", str(elf)]
    calls: dict[str, list[int]] = {f: [] for f in functions}
    owners: dict[str, str | None] = {}
    current, count, rest, total = None, 0, 0, 0
    with subprocess.Popen(command, pass_fds=(write,), stdout=subprocess.PIPE, text=True) as qemu:
        os.close(write)
        with os.fdopen(read, encoding="ascii", errors="replace") as trace:
            for line in trace:  # "Trace 0: 0x... [flags/pc/flags/flags] symbol"
                symbol = line.rpartition("] ")[2].rstrip("\n").split(".")[0]  # a clone: its function
                total += 1
                if symbol not in owners:
                    owners[symbol] = _owner(symbol, functions)
                mine = owners[symbol]
                if mine is not None and current is None:
                    current, count = mine, 0
                elif current is not None and symbol in loop:
                    calls[current].append(count)
                    current = None
                if current is None:
                    rest += 1
                else:
                    count += 1
        console, _ = qemu.communicate(timeout=timeout)
    return console, qemu.returncode, calls, rest, total


#: The model whose firmware flight on the generated EKF is counted (``make -C examples/firmware ekf-elf``).
EKF_FLIGHT_MODELS = ("quat_x_real",)


def flight_instructions(name: str, build: Path, level: str = "-O2", timeout: float = 600.0, estimator: bool = False) -> dict:
    """Instructions the Cortex-M4F executes per call of the generated float functions in the firmware
    example's closed loop (examples/firmware/flight.c: the 1 kHz plant under the controller at 500 Hz,
    the whole 4 s scenario), counted by QEMU (:data:`TRACE`), with the code bytes of each function and
    of the image.

    The example is built by its Makefile at ``level`` into ``build``. Each instruction is charged to the
    generated function whose call it is in: from the first instruction of ``<model>_pid_f32_step``,
    ``<model>_f32_rk4`` (with its static helpers) or ``<model>_f32_h`` to the next instruction of the
    example's own code (flight.c, startup.c, semihosting.c), so the library routines they call
    (newlib's ``sinf``, ``fminf``, ...) count with them. What remains is the loop's own work (the
    references, copying the measurements, the log, the checks). The flight must meet its targets
    (exit status 0).

    With ``estimator`` the flight is the one on the generated EKF (flight.c ``-DFLIGHT_EKF``: the
    filter's prediction and IMU update every 1 kHz plant step, a motion-capture update at 50 Hz), and
    ``<model>_ekf_f32_predict``, ``_update_imu`` and ``_update_mocap`` are counted too (the plant's
    step and Jacobians they call count with them); ``ekf_bytes`` is the code of every EKF function.
    """
    env = {k: v for k, v in os.environ.items() if k not in {"MAKEFLAGS", "MFLAGS", "MAKELEVEL"}}
    build = Path(build).resolve()  # make runs in the example's folder (-C): a relative BUILD would land there
    target, image = ("ekf-elf", "flight_ekf") if estimator else ("elf", "flight")
    make = ["make", "--no-print-directory", "-C", str(FIRMWARE), target, f"MODEL={name}", f"BUILD={build}", f"OPT={level}"]
    result = subprocess.run(make, capture_output=True, text=True, env=env, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"command failed: {' '.join(make)}\n{result.stdout}{result.stderr}")
    elf = build / name / f"{image}.elf"
    functions = {f"{name}_pid_f32_step": "controller step", f"{name}_f32_rk4": "plant step", f"{name}_f32_h": "sensors"}
    if estimator:
        functions |= {f"{name}_ekf_f32_predict": "EKF prediction", f"{name}_ekf_f32_update_imu": "EKF IMU update",
                      f"{name}_ekf_f32_update_mocap": "EKF motion-capture update"}  # fmt: skip
    loop = _defined([build / name / f"{image}.o", build / "obj" / "startup.o", build / "obj" / "semihosting.o"])
    console, status, calls, rest, total = _count(elf, functions, loop, timeout)
    if status != 0:
        raise RuntimeError(f"{elf}: the flight exited with status {status}\n{console}")
    code: dict[str, int] = {}
    ekf_bytes = 0
    for line in _run(["arm-none-eabi-nm", "-S", "-t", "d", str(elf)]).splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[2] in "tT":
            owner = _owner(parts[3].split(".")[0], functions)
            if owner is not None:
                code[owner] = code.get(owner, 0) + int(parts[1])
            ekf_bytes += int(parts[1]) if parts[3].startswith(f"{name}_ekf_f32_") else 0
    per = {
        function: {
            "what": what, "calls": len(calls[function]), "mean": sum(calls[function]) / len(calls[function]),
            "min": min(calls[function]), "max": max(calls[function]), "bytes": code[function],
        }
        for function, what in functions.items()
        if calls[function]
    }  # fmt: skip
    version = _run([QEMU[0], "--version"]).splitlines()[0]
    return {"level": level, "functions": per, "loop": rest, "total": total, "text": _text_size(elf), "qemu": version,
            "estimator": estimator, "ekf_bytes": ekf_bytes}  # fmt: skip


def _flight_table(results: dict[str, dict]) -> str:
    """The counts of :func:`flight_instructions` per model, as a plain-text table."""
    rows = [("model, level, function", "calls", "instructions per call: mean", "min", "max", "code (bytes)")]
    for name, r in results.items():
        where = f"{name}{' on its EKF' if r.get('estimator') else ''}, {r['level']}, "
        for function, f in r["functions"].items():
            rows.append((where + function, f["calls"], f"{f['mean']:.1f}", f["min"], f["max"], f["bytes"]))
        rows.append((where + "the loop itself", "", r["loop"], "", "", ""))
        rows.append((where + "the whole flight (.text)", "", r["total"], "", "", r["text"]))
        if r.get("estimator"):
            f = r["functions"]
            step = f[f"{name}_ekf_f32_predict"]["mean"] + f[f"{name}_ekf_f32_update_imu"]["mean"]
            rows.append((where + "one EKF step: prediction + IMU update", "", f"{step:.1f}", "", "", r["ekf_bytes"]))
    widths = [max(len(str(row[i])) for row in rows) for i in range(len(rows[0]))]
    return "\n".join(
        " ".join(f"{cell!s:<{w}}" if i == 0 else f"{cell!s:>{w}}" for i, (cell, w) in enumerate(zip(row, widths)))
        for row in rows
    )


def main(argv: list[str] | None = None) -> int:
    """``python -m bench.mcu [MODEL ...] [--level -O2] [--build DIR]``: :func:`flight_instructions`."""
    summary = flight_instructions.__doc__.split("\n\n")[0]
    parser = argparse.ArgumentParser(prog="python -m bench.mcu", description=" ".join(summary.split()))
    parser.add_argument("models", nargs="*", default=list(FLIGHT_MODELS), help="default: %(default)s")
    parser.add_argument("--level", default="-O2", help="optimization level of the firmware build")
    parser.add_argument("--build", type=Path, default=ROOT / "build" / "bench" / "firmware", help="build folder")
    parser.add_argument("--estimator", action="store_true", help="the flight on the generated EKF (flight.c -DFLIGHT_EKF)")
    args = parser.parse_args(argv)
    folder = args.build / args.level.lstrip("-")
    results = {name: flight_instructions(name, folder, args.level, estimator=args.estimator) for name in args.models}
    print(_flight_table(results))
    print(
        f"{next(iter(results.values()))['qemu']}: instructions executed, not cycles (QEMU models none); code: "
        "nm -S of flight.elf, the function and its static helpers, without the library routines it calls"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
