"""Build the C harness of one model, check every implementation against SymPy, and time them.

One shared library per model (``build/bench/<model>/harness.so``) holds bench/harness/harness.c,
bench/harness/trajectory.c and one translation unit per implementation and precision; Python loads
it with ctypes, checks the numbers, then hands bench_run() the function pointers to time.
"""

from __future__ import annotations

import ctypes
import statistics
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import sympy as sp

from bench.sources import KINDS, Impl
from derive.model import Model

__all__ = ["CFLAGS", "CXXFLAGS", "Harness", "MismatchError", "build", "reference", "sample_inputs"]

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
GENERATED_C = ROOT / "generated" / "c"
#: Flags of every translation unit of the harness (no -march: what a portable build gets).
CFLAGS = ["-O2", "-std=c99", "-fPIC"]
CXXFLAGS = ["-O2", "-std=c++17", "-fPIC", "-I/usr/include/eigen3"]
SIGNATURE = {
    (k, prec): i + (4 if prec == "float" else 0) for i, k in enumerate(KINDS) for prec in ("double", "float")
}
TABLE_ROWS = 1024
DT = 1e-3


class MismatchError(RuntimeError):
    """An implementation computes different numbers from the SymPy reference."""


def _run(cmd: list[str]) -> None:
    result = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"command failed: {' '.join(cmd)}\n{result.stderr}")


def build(model: Model, impls: list[Impl], out: Path, cc: str = "gcc", cxx: str = "g++") -> Path:
    """Write the implementations' sources into ``out``, compile each on its own, link harness.so."""
    out.mkdir(parents=True, exist_ok=True)
    objects = []
    units = [(HERE / "harness" / "harness.c", "c", [])]
    header = f"{model.name}.h"
    units.append(
        (
            HERE / "harness" / "trajectory.c",
            "c",
            [
                f"-I{GENERATED_C}",
                f'-DMODEL_HEADER="{header}"',
                f"-DMODEL_RK4={model.name}_rk4",
                f"-DMODEL_NX={model.name.upper()}_NX",
                f"-DMODEL_NU={model.name.upper()}_NU",
            ],
        )
    )
    units += [
        (GENERATED_C / f"{model.name}.c", "c", [f"-I{GENERATED_C}"]),
        (GENERATED_C / f"{model.name}_f32.c", "c", [f"-I{GENERATED_C}"]),
    ]
    for impl in impls:
        for name, text, lang in impl.sources:
            path = out / name
            path.write_text(text, encoding="utf-8")
            units.append((path, lang, []))
    for source, lang, extra in units:
        obj = out / (source.stem + (".cpp.o" if lang == "c++" else ".o"))
        flags = CXXFLAGS if lang == "c++" else CFLAGS
        _run([cxx if lang == "c++" else cc, *flags, *extra, "-c", str(source), "-o", str(obj)])
        objects.append(str(obj))
    library = out / "harness.so"
    _run([cxx, "-shared", "-o", str(library), *objects, "-lm"])
    return library


# -- inputs and the reference ------------------------------------------------------------------------


def aligned(shape: tuple[int, ...], dtype=np.float64, alignment: int = 64) -> np.ndarray:
    """A zeroed C-contiguous array whose data starts on an ``alignment``-byte boundary."""
    itemsize = np.dtype(dtype).itemsize
    n = int(np.prod(shape))
    raw = np.zeros(n + alignment // itemsize, dtype=dtype)
    offset = (-raw.ctypes.data % alignment) // itemsize
    return raw[offset : offset + n].reshape(shape)


def sample_inputs(
    model: Model, params: np.ndarray, hover: float, n: int, seed: int
) -> tuple[np.ndarray, ...]:
    """``n`` random rows of x, u, p: angles up to 1 rad, rates 2 rad/s, speeds 5 m/s, rotor speeds
    hover +-25 %, parameters +-20 % around ``params``; quaternions random and of unit norm."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, size=(n, model.nx))
    x[:, 0:3] *= 10.0
    velocity = [i for i, q in enumerate(model.states) if q.unit == "m/s"]
    x[:, velocity] *= 5.0
    rates = [i for i, q in enumerate(model.states) if q.unit == "rad/s"]
    x[:, rates] *= 2.0
    if model.unit_quaternion:
        q = list(model.unit_quaternion)
        quat = rng.normal(size=(n, len(q)))
        x[:, q] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    u = hover * rng.uniform(0.75, 1.25, size=(n, model.nu))
    p = params * rng.uniform(0.8, 1.2, size=(n, model.np))
    return x, u, p


class Reference:
    """SymPy ``lambdify`` (numpy) of f, A, B, and an RK4 step around it, as our rk4 composes f."""

    def __init__(self, model: Model):
        self.model = model
        args = [list(model.x), list(model.u), list(model.p)]
        self._f = sp.lambdify(args, list(model.rhs), "numpy")
        jac = list(model.rhs.jacobian(model.x)) + list(model.rhs.jacobian(model.u))
        self._jac = sp.lambdify(args, jac, "numpy")

    def f(self, x, u, p) -> np.ndarray:
        return np.array(self._f(x, u, p), dtype=float)

    def jacobians(self, x, u, p) -> tuple[np.ndarray, np.ndarray]:
        m = self.model
        flat = np.array(self._jac(x, u, p), dtype=float)
        return flat[: m.nx * m.nx], flat[m.nx * m.nx :]

    def outputs(self, kind: str, x, u, p) -> list[np.ndarray]:
        """The output arrays of one generated function (``rk4`` with the harness's step DT)."""
        if kind == "f":
            return [self.f(x, u, p)]
        if kind == "jacobians":
            return list(self.jacobians(x, u, p))
        if kind == "f_and_jacobians":
            return [self.f(x, u, p), *self.jacobians(x, u, p)]
        return [self.rk4(x, u, p, DT)]

    def rk4(self, x, u, p, dt) -> np.ndarray:
        k1 = self.f(x, u, p)
        k2 = self.f(x + 0.5 * dt * k1, u, p)
        k3 = self.f(x + 0.5 * dt * k2, u, p)
        k4 = self.f(x + dt * k3, u, p)
        nxt = x + dt / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
        if self.model.unit_quaternion:
            q = list(self.model.unit_quaternion)
            nxt[q] /= np.linalg.norm(nxt[q])
        return nxt


def reference(model: Model) -> Reference:
    return Reference(model)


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
    """One (implementation, kind) to time."""

    impl: Impl
    kind: str

    @property
    def key(self) -> tuple[str, str, str]:
        return (self.impl.key, self.impl.precision, self.kind)


class Harness:
    """harness.so of one model: the input table, checks against the reference, interleaved timing."""

    def __init__(self, library: Path, model: Model, x: np.ndarray, u: np.ndarray, p: np.ndarray):
        self.lib = ctypes.CDLL(str(library))
        self.model = model
        self.arrays = {}
        for name, a in (("x", x), ("u", u), ("p", p)):
            d = aligned(a.shape)
            d[:] = a
            f = aligned(a.shape, np.float32)
            f[:] = a
            self.arrays[name], self.arrays[name + "f"] = d, f
        a = self.arrays
        self.table = _Table(
            a["x"].ctypes.data,
            a["u"].ctypes.data,
            a["p"].ctypes.data,
            a["xf"].ctypes.data,
            a["uf"].ctypes.data,
            a["pf"].ctypes.data,
            model.nx,
            model.nu,
            model.np,
            x.shape[0],
            DT,
        )
        self.lib.bench_run.restype = ctypes.c_int
        self.lib.bench_once.restype = ctypes.c_double

    def address(self, symbol: str) -> int:
        return ctypes.cast(getattr(self.lib, symbol), ctypes.c_void_p).value

    def call(self, impl: Impl, kind: str, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> list[np.ndarray]:
        """Call one implementation on one input row; returns its output arrays (as float64)."""
        m, dtype = self.model, (np.float64 if impl.precision == "double" else np.float32)
        real = ctypes.c_double if impl.precision == "double" else ctypes.c_float
        ins = []
        for v in (x, u, p):
            a = aligned(v.shape, dtype)
            a[:] = v
            ins.append(a)
        sizes = {
            "f": [m.nx],
            "jacobians": [m.nx * m.nx, m.nx * m.nu],
            "f_and_jacobians": [m.nx, m.nx * m.nx, m.nx * m.nu],
            "rk4": [m.nx],
        }[kind]
        outs = [aligned((n,), dtype) for n in sizes]
        fn = getattr(self.lib, impl.symbols[kind])
        fn.restype = None
        args = [a.ctypes.data_as(ctypes.c_void_p) for a in ins]
        if kind == "rk4":
            args.append(real(DT))
        fn(*args, *[o.ctypes.data_as(ctypes.c_void_p) for o in outs])
        return [o.astype(np.float64) for o in outs]

    def check(self, impl: Impl, kind: str, ref: Reference, rows: range) -> float:
        """Largest scaled error of ``impl`` over ``rows``; raises MismatchError beyond the tolerance.

        Entry by entry, |impl - ref| <= rtol * (|ref| + max |ref| of that output array): the
        array's scale stands in for the size of the terms an entry cancels from.
        """
        rtol = 1e-9 if impl.precision == "double" else 2e-4
        a, worst = self.arrays, 0.0
        for r in rows:
            x, u, p = a["x"][r], a["u"][r], a["p"][r]
            if impl.precision == "float":  # the float implementations see the rounded inputs
                x, u, p = (a[n + "f"][r].astype(np.float64) for n in ("x", "u", "p"))
            expect = ref.outputs(kind, x, u, p)
            got = self.call(impl, kind, x, u, p)
            for name, e, g in zip(("first", "second", "third"), expect, got):
                scale = np.abs(e) + np.max(np.abs(e))
                err = float(np.max(np.abs(g - e) / np.where(scale > 0, scale, 1.0)))
                worst = max(worst, err)
                if not err <= rtol:
                    k = int(np.argmax(np.abs(g - e)))
                    raise MismatchError(
                        f"{self.model.name}: {impl.label} ({impl.precision}) {kind} disagrees with SymPy at "
                        f"input row {r}, {name} output, entry {k}: {g[k]!r} vs {e[k]!r} "
                        f"(scaled error {err:.3g} > {rtol:g}); not timing anything"
                    )
        return worst

    def calls_for(self, case: Case, target_ms: float) -> int:
        """Calls per timed batch so that one batch takes about ``target_ms``."""
        entry = _Entry(
            self.address(case.impl.symbols[case.kind]), SIGNATURE[case.kind, case.impl.precision], 2000
        )
        self.lib.bench_once(ctypes.byref(self.table), ctypes.byref(entry))  # warm up
        ns = self.lib.bench_once(ctypes.byref(self.table), ctypes.byref(entry))
        return max(1000, int(target_ms * 1e6 / max(ns, 1.0)))

    def time(self, cases: list[Case], repeats: int, target_ms: float, seed: int) -> dict:
        """Median, first and third quartile of ns per call of every case, over interleaved repeats."""
        entries = (_Entry * len(cases))()
        for i, c in enumerate(cases):
            entries[i] = _Entry(
                self.address(c.impl.symbols[c.kind]),
                SIGNATURE[c.kind, c.impl.precision],
                self.calls_for(c, target_ms),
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
