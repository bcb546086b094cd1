"""Build the C harness of one model, check every implementation against the reference, and time them.

One shared library per model (``build/bench/<model>/harness.so``) holds the harness written from
templates/bench/harness.c.j2 (one signature per timed function and precision, from the
declarations: :data:`bench.sources.BENCHED` for the base models, every function of the state a
real-world model has for those, see bench/realworld.py), bench/harness/trajectory.c and one translation unit per implementation and
precision; Python loads it with ctypes, checks the numbers against :mod:`derive.reference`, then
hands bench_run() the function pointers to time.
"""

from __future__ import annotations

import ctypes
import os
import re
import statistics
import subprocess
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from bench.sources import BENCHED, CTYPE, Impl, c_signature
from derive.airframes import Airframe
from derive.functions import Function, by_name
from derive.model import Model
from derive.reference import DT, inputs_of, random_points, reference, relative_error
from derive.render import environment

__all__ = [
    "CHECK_ROWS",
    "FLAGS",
    "LEVELS",
    "STEP",
    "TABLE_ROWS",
    "TOLERANCE",
    "Case",
    "Flags",
    "Harness",
    "MismatchError",
    "build",
    "code_profile",
    "compile_command",
    "level_folder",
    "sample",
    "signatures",
]

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
GENERATED_C = ROOT / "generated" / "c"
#: The optimization levels every C figure is measured at: the flags each translation unit of a
#: harness gets (ours, every other implementation and the harness itself alike). -O2 is what a
#: portable build gets and holds the detailed tables; -O3 adds gcc's aggressive inlining and
#: vectorization; -O3 -march=native lets gcc use this CPU's FMA and AVX (contracting a*b + c into
#: one rounding, which the reference checks tolerate).
LEVELS = {"-O2": ["-O2"], "-O3": ["-O3"], "-O3 -march=native": ["-O3", "-march=native"]}


def level_folder(level: str) -> str:
    """The build folder of an optimization level: ``-O3 -march=native`` -> ``O3_march_native``."""
    return re.sub(r"[^A-Za-z0-9]+", "_", level).strip("_")


#: Eigen for SymForce's C++: Debian's libeigen3-dev if installed, else the copy CasADi's wheel ships.
EIGEN_DIR = next(
    d
    for d in (Path("/usr/include/eigen3"), Path(ca.__file__).parent / "include" / "eigen3")
    if (d / "Eigen").is_dir()
)


@dataclass(frozen=True)
class Flags:
    """How the translation units of one language are compiled, after their level's flags (:data:`LEVELS`)."""

    compiler: str
    flags: tuple[str, ...]
    includes: tuple[str, ...] = ()


#: The one declaration of how every translation unit of a harness is compiled (ours, every other
#: implementation, the harness itself), per language, after the level's flags; docs/benchmarks.md
#: prints it. Each tool is built as its users build it, a Release build: CMake's Release defines
#: NDEBUG, and so does every SymForce user's build. Without it Eigen compiles its ``eigen_assert``
#: checks into SymForce's C++; at these fixed sizes gcc folds them all away, but the code it makes of
#: Eigen's assignments differs, and so does SymForce's time, for some functions in either direction.
#: The C units (our generated C, SymPy's printer, CasADi's code generation, the floors, the harness)
#: contain no ``assert``: NDEBUG changes nothing there, and is set all the same, one rule for all.
FLAGS = {
    "c": Flags("gcc", ("-std=c99", "-fPIC", "-DNDEBUG")),
    "c++": Flags("g++", ("-std=c++17", "-fPIC", "-DNDEBUG"), (f"-I{EIGEN_DIR}",)),
}


def compile_command(source: Path, obj: Path, lang: str, level: str, extra: Sequence[str] = ()) -> list[str]:
    """The command that compiles one translation unit of a harness (``lang``: a key of :data:`FLAGS`)."""
    f = FLAGS[lang]
    return [f.compiler, *LEVELS[level], *f.flags, *f.includes, *extra, "-c", str(source), "-o", str(obj)]


PRECISIONS = ("double", "float")
#: Largest relative error (:func:`derive.reference.relative_error`) an implementation may show.
TOLERANCE = {"double": 1e-9, "float": 2e-4}
#: The step every rk4 is timed with (s): a 1 kHz loop. The checks use the reference's ``DT``.
STEP = 1e-3
#: Rows of the harness's input table, and the rows every implementation is checked at.
TABLE_ROWS = 1024
CHECK_ROWS = range(0, TABLE_ROWS, 64)


def signatures(functions: tuple[Function, ...] = BENCHED) -> list[tuple[str, str]]:
    """(function name, precision) of every harness signature, in the order of the harness's switch."""
    return [(fn.name, precision) for precision in PRECISIONS for fn in functions]


class MismatchError(RuntimeError):
    """An implementation computes different numbers from the SymPy reference."""


def _run(cmd: list[str]) -> None:
    result = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"command failed: {' '.join(cmd)}\n{result.stderr}")


def harness_source(model: Model, functions: tuple[Function, ...] = BENCHED) -> str:
    """The harness C of ``model``: a typedef, an output buffer per array and a timed loop per signature
    (one per function of ``functions`` and precision)."""
    rows, buffers = [], {}
    for i, (name, precision) in enumerate(signatures(functions)):
        fn, f32 = by_name(name), precision == "float"
        for a in fn.output_arrays():
            buffers[a.name + "32" * f32] = {
                "name": a.name + "32" * f32,
                "ctype": CTYPE[precision],
                "size": a.size(model),
            }
        args = (
            ["x", "u", "p"]
            + ["dtf" if f32 else "t->dt"] * ("dt" in fn.inputs)
            + [a + "32" * f32 for a in fn.outputs]
        )
        rows.append(
            {
                "typedef": c_signature(fn, f"(*sig{i}_fn)", precision),
                "what": f"{fn.name}, {precision}",
                "type": f"sig{i}_fn",
                "ctype": CTYPE[precision],
                "table": "t->xf, t->uf, t->pf" if f32 else "t->x, t->u, t->p",
                "args": ", ".join(args),
                "sink": args[-1],  # one entry of the last output is summed per call
                "sink_size": fn.output_arrays()[-1].size(model),
            }
        )
    context = {"model": model.name, "signatures": rows, "buffers": list(buffers.values())}
    return environment().get_template("bench/harness.c.j2").render(**context)


def build(
    model: Model,
    impls: list[Impl],
    out: Path,
    functions: tuple[Function, ...] = BENCHED,
    level: str = "-O2",
) -> Path:
    """Write the harness (signatures of ``functions``) and the implementations' sources into ``out``,
    compile each at the optimization ``level`` (a key of :data:`LEVELS`) with :data:`FLAGS`, link harness.so."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "harness.c").write_text(harness_source(model, functions), encoding="utf-8")
    n, N, inc = model.name, model.name.upper(), f"-I{GENERATED_C}"
    traj = [
        inc,
        f'-DMODEL_HEADER="{n}.h"',
        f"-DMODEL_RK4={n}_rk4",
        f"-DMODEL_NX={N}_NX",
        f"-DMODEL_NU={N}_NU",
    ]
    units = [(out / "harness.c", "c", []), (HERE / "harness" / "trajectory.c", "c", traj)]
    units += [(GENERATED_C / f"{n}.c", "c", [inc]), (GENERATED_C / f"{n}_f32.c", "c", [inc])]
    for impl in impls:
        for name, text, lang in impl.sources:
            (out / name).write_text(text, encoding="utf-8")
            units.append((out / name, lang, []))
    objects, commands = [], []
    for source, lang, extra in units:
        obj = out / (source.stem + (".cpp.o" if lang == "c++" else ".o"))
        commands.append(compile_command(source, obj, lang, level, extra))
        objects.append(str(obj))
    with ThreadPoolExecutor(max_workers=os.cpu_count()) as pool:
        list(pool.map(_run, commands))
    library = out / "harness.so"
    _run([FLAGS["c++"].compiler, "-shared", "-o", str(library), *objects, "-lm"])
    return library


# -- inputs ------------------------------------------------------------------------------------------


#: Floating-point add, subtract, multiply, divide, square root and FMA instructions of x86-64 (SSE and
#: AVX): scalar (``ss``, ``sd``) and packed, several entries in one instruction (``ps``, ``pd``).
#: Negation and abs (``xorps``, ``andps`` with a sign mask), min and max are not counted.
_ARITHMETIC = re.compile(r"v?(?:addsub|add|sub|mul|div|sqrt|h(?:add|sub)|f[n]?m(?:addsub|subadd|add|sub)\d*)(s|p)[sd]")


def code_profile(library: Path, symbol: str) -> dict[str, int]:
    """What the compiler made of one function of the built harness (``objdump -d`` of the symbol):
    its instructions, and how many of them are scalar and how many packed arithmetic of
    :data:`_ARITHMETIC` (gcc's SLP vectorizer packs neighbouring statements that do the same operation)."""
    out = subprocess.run(
        ["objdump", "-d", "--no-show-raw-insn", f"--disassemble={symbol}", str(library)],
        capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    mnemonics = [m[1] for m in re.finditer(r"^\s+[0-9a-f]+:\s+(\S+)", out, re.MULTILINE)]
    if not mnemonics:
        raise RuntimeError(f"bench: no function {symbol} in {library}")
    kinds = [k[1] for k in map(_ARITHMETIC.fullmatch, mnemonics) if k]
    return {"instructions": len(mnemonics), "scalar": kinds.count("s"), "packed": kinds.count("p")}


def aligned(shape: tuple[int, ...], dtype: type = np.float64, alignment: int = 64) -> np.ndarray:
    """A zeroed C-contiguous array whose data starts on an ``alignment``-byte boundary."""
    itemsize = np.dtype(dtype).itemsize
    n = int(np.prod(shape))
    raw = np.zeros(n + alignment // itemsize, dtype=dtype)
    offset = (-raw.ctypes.data % alignment) // itemsize
    return raw[offset : offset + n].reshape(shape)


def sample(model: Model, airframe: Airframe, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` seeded points near hover as point-major rows x (n, NX), u (n, NU), p (n, NP).

    :func:`derive.reference.random_points` with rotor speeds hover +-25 % and parameters +-20 %
    around ``airframe``'s (the values of the model's parameters, option parameters included).
    """
    hover = airframe.hover_speed()
    points = random_points(
        model,
        n,
        seed,
        nominal=np.array(airframe.values_for(model.params)),
        rotor_speeds=(0.75 * hover, 1.25 * hover),
        param_scale=(0.8, 1.2),
    )
    return tuple(np.ascontiguousarray(a.T) for a in points)


# -- the loaded harness ------------------------------------------------------------------------------


class _Table(ctypes.Structure):
    _fields_ = [
        ("x", ctypes.c_void_p),
        ("u", ctypes.c_void_p),
        ("p", ctypes.c_void_p),
        ("xf", ctypes.c_void_p),
        ("uf", ctypes.c_void_p),
        ("pf", ctypes.c_void_p),
        ("nx", ctypes.c_int),
        ("nu", ctypes.c_int),
        ("np", ctypes.c_int),
        ("n", ctypes.c_int),
        ("dt", ctypes.c_double),
    ]


class _Entry(ctypes.Structure):
    _fields_ = [("fn", ctypes.c_void_p), ("sig", ctypes.c_int), ("calls", ctypes.c_long)]


@dataclass
class Case:
    """One (implementation, function) to time."""

    impl: Impl
    function: str

    @property
    def key(self) -> tuple[str, str, str]:
        return (self.impl.key, self.impl.precision, self.function)


class Harness:
    """harness.so of one model: the input table, checks against the reference, interleaved timing.

    ``functions`` are those the harness was built for (:func:`build`), in the same order.
    """

    def __init__(
        self,
        library: Path,
        model: Model,
        x: np.ndarray,
        u: np.ndarray,
        p: np.ndarray,
        functions: tuple[Function, ...] = BENCHED,
    ):
        self.lib = ctypes.CDLL(str(library))
        self.model = model
        self.signatures = signatures(functions)
        self.arrays = {}
        for name, a in (("x", x), ("u", u), ("p", p)):
            self.arrays[name], self.arrays[name + "f"] = aligned(a.shape), aligned(a.shape, np.float32)
            self.arrays[name][:], self.arrays[name + "f"][:] = a, a
        a = self.arrays
        pointers = [a[k].ctypes.data for k in ("x", "u", "p", "xf", "uf", "pf")]
        self.table = _Table(*pointers, model.nx, model.nu, model.npar, x.shape[0], STEP)
        self.lib.bench_run.restype = ctypes.c_int
        self.lib.bench_once.restype = ctypes.c_double

    def signature(self, case: Case) -> int:
        """The index of ``case``'s signature in the harness's switch."""
        return self.signatures.index((case.function, case.impl.precision))

    def address(self, symbol: str) -> int:
        return ctypes.cast(getattr(self.lib, symbol), ctypes.c_void_p).value

    def call(
        self, impl: Impl, fn: Function, x: np.ndarray, u: np.ndarray, p: np.ndarray, dt: float
    ) -> list[np.ndarray]:
        """Call one implementation on one input row; returns its outputs (float64, declared shapes)."""
        dtype = np.float64 if impl.precision == "double" else np.float32
        real = ctypes.c_double if impl.precision == "double" else ctypes.c_float
        values = {"x": x, "u": u, "p": p}
        args = []
        for a in fn.input_arrays():
            if a.shape == ():
                args.append(real(dt))
            else:
                args.append(aligned(values[a.name].shape, dtype))
                args[-1][:] = values[a.name]
        outs = [aligned(a.sizes(self.model), dtype) for a in fn.output_arrays()]
        c_fn = getattr(self.lib, impl.symbols[fn.name])
        c_fn.restype = None
        c_fn(*[v.ctypes.data_as(ctypes.c_void_p) if isinstance(v, np.ndarray) else v for v in args + outs])
        if impl.column_major:  # the buffer of a matrix holds it column by column: read it as its transpose
            outs = [o.reshape(o.shape[::-1]).T if o.ndim == 2 else o for o in outs]
        return [o.astype(np.float64) for o in outs]

    def check(self, impl: Impl, fn: Function, rows: range) -> float:
        """Largest relative error of ``impl``'s ``fn`` over ``rows``; MismatchError beyond :data:`TOLERANCE`.

        The rule is :func:`derive.reference.relative_error`: the error over the larger of the
        reference value and its term magnitude. The float implementations get the inputs rounded
        to float, and so does the reference.
        """
        suffix = "f" if impl.precision == "float" else ""
        x, u, p = (self.arrays[n + suffix][list(rows)].astype(np.float64).T for n in ("x", "u", "p"))
        expected = reference(self.model).expected(fn.name, *inputs_of(self.model, fn.name, x, u, p, DT))
        got = [self.call(impl, fn, x[:, i], u[:, i], p[:, i], DT) for i in range(len(rows))]
        worst = 0.0
        for k, (array, (value, magnitude)) in enumerate(zip(fn.outputs, expected)):
            err = relative_error(np.stack([g[k] for g in got], axis=-1), value, magnitude)
            worst = max(worst, float(err.max()))
            if not err.max() <= TOLERANCE[impl.precision]:
                entry = np.unravel_index(int(np.argmax(err)), err.shape)
                raise MismatchError(
                    f"{self.model.name}: {impl.label} ({impl.precision}) {fn.name} disagrees with the reference "
                    f"at input row {rows[entry[-1]]}, output {array}{[int(i) for i in entry[:-1]]}: relative error "
                    f"{err.max():.3g} > {TOLERANCE[impl.precision]:g}; not timing anything"
                )
        return worst

    def calls_for(self, case: Case, target_ms: float) -> int:
        """Calls per timed batch so that one batch takes about ``target_ms``."""
        entry = _Entry(self.address(case.impl.symbols[case.function]), self.signature(case), 2000)
        self.lib.bench_once(ctypes.byref(self.table), ctypes.byref(entry))  # warm up
        ns = self.lib.bench_once(ctypes.byref(self.table), ctypes.byref(entry))
        return max(1000, int(target_ms * 1e6 / max(ns, 1.0)))

    def time(self, cases: list[Case], repeats: int, target_ms: float, seed: int) -> dict:
        """Median, first and third quartile of ns per call of every case, over interleaved repeats."""
        entries = (_Entry * len(cases))()
        for i, c in enumerate(cases):
            entries[i] = _Entry(
                self.address(c.impl.symbols[c.function]), self.signature(c), self.calls_for(c, target_ms)
            )
        ns = (ctypes.c_double * (repeats * len(cases)))()
        rc = self.lib.bench_run(
            ctypes.byref(self.table), entries, len(cases), repeats, ctypes.c_uint64(seed), ns
        )
        if rc != 0:
            raise RuntimeError("bench_run rejected its entries")
        values = np.array(ns[:]).reshape(repeats, len(cases))
        out = {}
        for i, c in enumerate(cases):
            col = values[:, i]
            q1, q3 = np.percentile(col, [25, 75])
            out[c.key] = {
                "median": statistics.median(col),
                "q1": float(q1),
                "q3": float(q3),
                "calls": entries[i].calls,
                "label": c.impl.label,
            }
        return out

    def trajectory(self, x0: np.ndarray, U: np.ndarray, p: np.ndarray, dt: float) -> np.ndarray:
        """``len(U)`` steps of our generated rk4 in one C call; row k is the state after step k + 1."""
        steps = U.shape[0]
        traj = np.empty((steps, self.model.nx))
        fn = self.lib.bench_trajectory
        fn.restype = None
        fn(
            x0.ctypes.data_as(ctypes.c_void_p),
            np.ascontiguousarray(U).ctypes.data_as(ctypes.c_void_p),
            p.ctypes.data_as(ctypes.c_void_p),
            ctypes.c_double(dt),
            ctypes.c_int(steps),
            traj.ctypes.data_as(ctypes.c_void_p),
        )
        return traj
