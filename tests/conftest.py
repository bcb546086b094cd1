"""Shared fixtures and helpers for the test suite."""

from __future__ import annotations

import importlib
import os
import shutil

import pytest
import sympy as sp

REQUIRE_TOOLS = os.environ.get("QUADCOPTER_REQUIRE_TOOLS") == "1"


def S(name: str) -> sp.Symbol:
    """The real symbol the models use for ``name``."""
    return sp.Symbol(name, real=True)


def require_tool(program: str, package: str) -> str:
    """Path of ``program``; skip naming the Debian package when missing (fail in CI)."""
    path = shutil.which(program)
    if path is None:
        message = f"{program} not found: install the Debian package {package}"
        if REQUIRE_TOOLS:
            pytest.fail(message + " (QUADCOPTER_REQUIRE_TOOLS=1: CI must not skip)")
        pytest.skip(message)
    return path


def _is_worker(config) -> bool:
    """True in a pytest-xdist worker (make test runs one per core)."""
    return hasattr(config, "workerinput")


def pytest_configure(config):
    # pytest-xdist registers this marker; without it (-p no:xdist) the marks below stay valid.
    config.addinivalue_line("markers", "xdist_group(name): the tests of one group run in one xdist worker")
    config.addinivalue_line("markers", "slow: left out of make test-fast (external tools, long builds; see SLOW)")
    if not _is_worker(config):
        import background

        background.open_session()


#: The background checks' collectors (tests/background.py): a group of their own, after every other
#: test in a run without xdist. Under xdist (which queues the groups with the most tests first) they
#: come after every file with more tests than they have, so the checks have most of the suite's time.
_COLLECTORS = ("test_misra.py", "test_eva.py::test_eva_proves")
#: Test files that share the session fixture ``libraries`` (every model's C compiled): one xdist
#: group, so that it is built once.
_LIBRARY_USERS = ("test_codegen_c.py", "test_cross_implementations.py", "test_eva.py")


#: What ``make test-fast`` (``-m "not slow"``) leaves out, for the edit-test loop: the external tools
#: (MISRA, EVA, QEMU firmware, FMPy, MicroPython, the installed wheel) and the builds of every model's C
#: in other configurations (sanitizers, clang, the size configuration, Cortex-M4F) and of the custom
#: all-aero-options model, the DC-motor model's cross-implementation cases (its reference takes the
#: longest to build; every other model's run), the full derivation, and the sweeps flown on Dask
#: clusters; files and node ids by prefix. ``make test`` (CI) runs everything.
SLOW = (
    "test_misra.py", "test_eva.py", "test_firmware.py", "test_fmu.py", "test_wheel.py", "test_consumers.py",
    "test_codegen_sanitize.py", "test_codegen_python.py::test_micropython",
    "test_codegen_c.py::test_every_file_compiles_warning_free[double-clang", "test_codegen_c.py::test_every_file_compiles_warning_free[float-clang",
    "test_codegen_c.py::test_the_size_build", "test_codegen_c.py::test_float_build_cross_compiles",
    "test_generation.py::test_check_generated_names_exactly", "test_generation.py::test_committed_files_match",
    "test_generation.py::test_every_output_starts", "test_aero.py::test_generated_c_of_the_aero_options",
    "test_cross_implementations.py::test_every_implementation_matches_the_reference[quat_x_dc-",
    "test_cross_implementations.py::test_generated_c_equals_casadi_directly[quat_x_dc]",
    # the sweeps on Dask clusters (a LocalCluster, and dask scheduler / dask worker processes): seconds each
    "test_sweep_runner.py::test_the_table_is_the_same", "test_sweep_runner.py::test_an_interrupted_sweep",
    "test_sweep_runner.py::test_a_worker_killed", "test_sweep_runner.py::test_a_cluster_of_dask",
    "test_tune.py::test_tuning_",  # a tuning on a LocalCluster: a minute or two
    # the EKF's 200 consistency flights (a minute), its clang and Cortex-M builds
    "test_ekf.py::test_the_filter_is_consistent", "test_ekf.py::test_a_filter_told",
    "test_ekf.py::test_every_generated_ekf_compiles_warning_free_under_strict_flags[clang", "test_ekf.py::test_the_float_ekf_cross",
)  # fmt: skip


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Groups for ``pytest -n auto --dist loadgroup`` (make test; one group per file, the users of
    ``libraries`` together, so that module and session fixtures run once; other --dist modes ignore
    them), and the background checks' collectors last."""
    collects = {item.nodeid: item.nodeid.removeprefix("tests/").startswith(_COLLECTORS) for item in items}
    items.sort(key=lambda item: collects[item.nodeid])  # stable: the collectors last, in their order
    for item in items:
        if item.nodeid.removeprefix("tests/").startswith(SLOW):
            item.add_marker(pytest.mark.slow)
        name = item.path.name
        group = "background" if collects[item.nodeid] else "libraries" if name in _LIBRARY_USERS else name
        item.add_marker(pytest.mark.xdist_group(group))


def pytest_collection_finish(session):
    """Start the slow external checks of the collected tests in the background (tests/background.py);
    under xdist the first worker to finish collecting starts them, once for the session."""
    names = {item.path.name for item in session.items}
    for module in ("test_misra", "test_eva"):
        if f"{module}.py" in names:
            importlib.import_module(module).start_in_background()


def pytest_sessionfinish(session, exitstatus):
    if not _is_worker(session.config):
        import background

        background.close_session()


def pytest_addoption(parser):
    parser.addoption(
        "--update-golden",
        action="store_true",
        default=False,
        help="write freshly generated files over the committed ones instead of failing on a difference",
    )


# -- the implementations under test, each as evaluate(model, function, *inputs) -> outputs ---------
#
# Every evaluator takes one point's inputs (1-D arrays, and a float dt) in the function's declared
# order (derive.functions) and returns its outputs as numpy arrays of the declared shapes.

import ctypes
import importlib.util
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from derive.airframes import builtin_airframe
from derive.catalog import ALL_MODELS, default_airframe
from derive.functions import by_name

ROOT = Path(__file__).resolve().parent.parent
GENERATED_C = ROOT / "generated" / "c"
GENERATED_PY = ROOT / "generated" / "python"
STRICT = [
    "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-Wconversion", "-Wdouble-promotion",
    "-Wshadow", "-Wstrict-prototypes",
]  # fmt: skip
#: C precisions: file suffix, numpy dtype, ctypes type, tolerance against the reference. 1e-12 in
#: double (a few hundred roundings of ~1e-16 each, with margin); 1e-5 in float (float epsilon 6e-8,
#: the same few hundred roundings, and RK4 stages that compound them), measured against the
#: reference evaluated at the float-rounded inputs.
PRECISIONS = {"double": ("", np.float64, ctypes.c_double, 1e-12), "float": ("_f32", np.float32, ctypes.c_float, 1e-5)}
#: The default airframe's parameters and hover rotor speed: the nominal point of every sample.
OS4 = np.array(builtin_airframe().values)
HOVER = builtin_airframe().hover_speed()


def nominal(model) -> np.ndarray:
    """The values of ``model``'s parameter vector (option parameters included) in its own default
    airframe (derive.catalog.default_airframe: OS4, the tutorial's for the DC-motor models)."""
    return np.array(builtin_airframe(default_airframe(model)).values_for(model.params))


def c_sources(precision: str, directory: Path = GENERATED_C, names=ALL_MODELS) -> list[Path]:
    suffix = PRECISIONS[precision][0]
    return [directory / f"{name}{suffix}.c" for name in names]


class CLibrary:
    """Generated C of one precision, compiled into a shared library and loaded with ctypes."""

    def __init__(self, path: Path, precision: str, functions=None, sources=(), flags=()):
        self.lib = ctypes.CDLL(str(path))
        self.sources, self.flags = list(sources), list(flags)  # what it was compiled from, and how
        self.suffix, self.dtype, self.ctype, _ = PRECISIONS[precision]
        self.functions = functions

    def _call(self, name: str, *arrays):
        fn = getattr(self.lib, name)
        args = []
        for a in arrays:
            if isinstance(a, np.ndarray):
                args.append(a.ctypes.data_as(ctypes.POINTER(self.ctype)))
            else:
                args.append(self.ctype(a))
        fn.restype = None
        fn(*args)

    def evaluate(self, model, function: str, *inputs):
        """Call ``<model><suffix>_<function>`` on one point; returns the output arrays."""
        fn = self.functions[function] if self.functions else by_name(function)
        ins = [np.ascontiguousarray(v, dtype=self.dtype) if np.ndim(v) else float(v) for v in inputs]
        outs = [np.full(a.sizes(model), np.nan, dtype=self.dtype) for a in fn.output_arrays()]
        self._call(f"{model.name}{self.suffix}_{function}", *ins, *outs)
        return outs


def compile_objects(cc: str, flags: list[str], sources: list[Path], folder: Path) -> list[Path]:
    """Every source compiled to ``folder/<stem>.o`` with ``flags``, one translation unit per core;
    each must compile without a diagnostic."""

    def one(src: Path) -> Path:
        obj = folder / f"{src.stem}.o"
        result = subprocess.run([cc, *flags, "-c", str(src), "-o", str(obj)], capture_output=True, text=True, check=False)
        assert result.returncode == 0 and result.stderr == "", f"{src.name}:\n{result.stderr}"
        return obj

    with ThreadPoolExecutor(max_workers=os.cpu_count()) as pool:
        return list(pool.map(one, sources))


def build_c_library(
    sources: list[Path], out: Path, precision: str, include: Path = GENERATED_C, functions=None, opt: str = "-O2",
    defines: tuple[str, ...] = (),
):
    cc = require_tool("gcc", "gcc")
    flags = [*STRICT, opt, "-fPIC", f"-I{include}", *defines]
    objects = compile_objects(cc, flags, sources, out.parent)
    cmd = [cc, "-shared", *map(str, objects), "-o", str(out), "-lm"]
    result = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert result.returncode == 0 and result.stderr == "", result.stderr
    return CLibrary(out, precision, functions, sources, flags)


@pytest.fixture(scope="session")
def libraries(tmp_path_factory):
    """Every committed model's C, double and float, as one shared library each."""
    build = tmp_path_factory.mktemp("clib")
    return {
        precision: build_c_library(c_sources(precision), build / f"libmodels_{precision}.so", precision)
        for precision in PRECISIONS
    }


def load_module(path: Path, name: str | None = None):
    """Import a generated Python file under a unique module name."""
    spec = importlib.util.spec_from_file_location(name or f"generated_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def load(name: str):
    return load_module(GENERATED_PY / f"{name}.py")


def load_numpy(name: str):
    return load_module(GENERATED_PY / f"{name}_numpy.py")


def scalar_evaluator(module, functions=None):
    """The generated scalar Python module as an evaluator (lists in, lists of rows out)."""

    def evaluate(model, function, *inputs):
        fn = functions[function] if functions else by_name(function)
        args = [list(map(float, a)) if np.ndim(a) else float(a) for a in inputs]
        out = getattr(module, function)(*args)
        return [np.asarray(o, dtype=float) for o in (out if len(fn.outputs) > 1 else (out,))]

    return evaluate
