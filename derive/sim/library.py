"""The simulation library of a model: its generated C, the driver and the C loop, compiled once.

What is simulated is what goes into firmware: the C that ``make derive`` writes for the model
(:func:`derive.codegen.c_outputs`, byte for byte the files of ``generated/c/`` for the built-in
models) and its generated controllers (:mod:`derive.controllers`), plus the driver
(``templates/c/sim.c.j2``: many vehicles and steps per call, the events of
:mod:`derive.sim.events` after every step) and the closed loop in C (``templates/c/sim_control.c.j2``,
:mod:`derive.sim.c_loop`).

The library is built on first use with the system C compiler into ``build/sim/`` of the checkout
(or the user's cache folder for an installed package), in a folder named by a hash of its sources,
compiler and flags, and reused afterwards. The same folder keeps the numpy modules of the model's
generated controllers (``<model>_<name>_numpy.py``, as :func:`derive.controllers.codegen.python_outputs`
writes them), which the Python loop runs: a process that finds them derives no controller.
"""

from __future__ import annotations

import ctypes
import dataclasses
import fcntl
import hashlib
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
import types
from functools import cache
from pathlib import Path

import sympy as sp

from derive import casadi_backend, codegen, controllers, render
from derive.airframes import builtin_airframe
from derive.catalog import default_airframe
from derive.controllers import codegen as controller_codegen
from derive.estimator import codegen as ekf_codegen
from derive.model import Model
from derive.sim import events, loop_layout
from derive.sim.errors import SimulationError

__all__ = ["CFLAGS", "GeneratedController", "build_dir", "forget", "generated_controller", "library"]

#: Flags of the driver build. ``-ffp-contract=off``: no fused multiply-adds, so the compiled step
#: rounds like the generated Python and the CasADi functions (they agree to the last bits).
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-ffp-contract=off")


def build_dir() -> Path:
    """``build/sim`` of the checkout, else ``$XDG_CACHE_HOME/quadcopter-derive/sim`` (installed package)."""
    checkout = Path(__file__).resolve().parents[2]
    if (checkout / "pyproject.toml").is_file():
        return checkout / "build" / "sim"
    cache_home = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache_home / "quadcopter-derive" / "sim"


def _driver_sources(model: Model) -> dict[str, str]:
    """The model's generated header and double-precision C, its controllers' C and numpy modules, the
    driver and the C loop, as file name -> text."""
    outputs = codegen.c_outputs(model, builtin_airframe(default_airframe(model)))
    files = {Path(o.path).name: o.text for o in outputs if not o.path.endswith("_f32.c")}
    context = {
        "model": model.name,
        "MODEL": model.name.upper(),
        "header": f"{model.name}.h",
        "ny": model.ny,
        "has_h": model.ny > 0,
        "has_allocate": model.rotor_commands is not None,
        **events.event_layout(model),
        "wrap": events.wrap_c("a"),
    }
    driver = render.render(f"{model.name}_sim.c", "c/sim.c.j2", model.name, context)
    files[f"{model.name}_sim.c"] = driver.text
    for system in controllers.systems(model):  # the generated controllers, which both loops call
        files |= {Path(o.path).name: o.text for o in controller_codegen.c_outputs(system, f"{model.name}.h")
                  if not o.path.endswith("_f32.c")}  # fmt: skip
        files |= {Path(o.path).name: o.text for o in controller_codegen.python_outputs(system)
                  if o.path.endswith("_numpy.py")}  # fmt: skip
    for biases in ekf_codegen.variants(model):  # the generated EKFs, which a scenario's [estimator] flies
        files |= {Path(o.path).name: o.text for o in ekf_codegen.c_outputs(model, biases) if not o.path.endswith("_f32.c")}
    loop_context = {**context, **loop_layout.template_context(model)}  # the closed loop in C (derive.sim.c_loop)
    loop = render.render(f"{model.name}_sim_control.c", "c/sim_control.c.j2", model.name, loop_context)
    files[f"{model.name}_sim_control.c"] = loop.text
    return files


def _compile(compiler: str, folder: Path, sources: list[str], shared: Path) -> None:
    partial = shared.with_name(f"{shared.name}.{os.getpid()}.tmp")
    command = [compiler, *CFLAGS, *sources, "-o", str(partial), "-lm"]
    result = subprocess.run(command, cwd=folder, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        partial.unlink(missing_ok=True)
        raise SimulationError(f"{compiler} failed building the simulation library in {folder}:\n{result.stderr}")
    os.replace(partial, shared)


def _fingerprint(model: Model, compiler: str) -> str:
    """What determines the library, cheaply: the model's fields, the code generator's sources (every
    module of ``derive``, ``derive/sim`` and ``derive/controllers``, the C and Python templates), SymPy's
    version, the compiler and :data:`CFLAGS`. The closed loop's template context and the generated
    controllers follow from these, so a lookup derives neither.

    Rendering the C takes seconds for the larger models, so the cache is looked up by this key and
    the C is printed only when no library with the key exists.
    """
    package = Path(__file__).resolve().parents[1]
    sources = sorted(package.glob("*.py")) + sorted((package / "sim").glob("*.py")) + sorted((package / "controllers").glob("*.py"))
    sources += sorted((package / "estimator").glob("*.py"))
    sources += sorted((render.TEMPLATES / "c").glob("*.j2")) + sorted((render.TEMPLATES / "python").glob("*.j2"))
    parts = [model.name, *(repr(getattr(model, f.name)) for f in dataclasses.fields(model))]
    parts += [p.read_text(encoding="utf-8") for p in sources] + [sp.__version__, compiler, *CFLAGS]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def _compiler() -> str:
    compiler = casadi_backend.find_compiler()
    if compiler is None:
        raise SimulationError(
            "no C compiler found ($CC, cc, gcc, clang): install one (Debian/Ubuntu: apt-get install gcc; "
            "macOS: xcode-select --install), or pass backend='casadi' for the slower CasADi path"
        )
    return compiler


@cache
def _folder(model: Model) -> Path:
    """The folder of ``model``'s library and controllers' numpy modules, built first if missing
    (once, cached on disk by :func:`_fingerprint`)."""
    compiler = _compiler()
    folder = build_dir() / f"{model.name}_{_fingerprint(model, compiler)}"
    shared = folder / f"{model.name}_sim.so"
    if not shared.exists():
        folder.parent.mkdir(parents=True, exist_ok=True)
        with open(folder.with_suffix(".lock"), "w", encoding="utf-8") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # a process building the same library at once: wait for it
            if not shared.exists():
                _build(model, compiler, folder, shared)
    return folder


@cache
def library(model: Model) -> ctypes.CDLL:
    """The simulation library of ``model``, loaded (built first if missing)."""
    return _load(_folder(model) / f"{model.name}_sim.so", model)


def forget() -> None:
    """Forget the libraries and controllers loaded by this process (the next use looks on disk again)."""
    for cached in (_folder, library, generated_controller):
        cached.cache_clear()


@dataclasses.dataclass(frozen=True, eq=False)
class GeneratedController:
    """What the simulator reads of a generated controller: its numpy module and the names and
    defaults it declares (``MEMORY_NAMES``, ``INPUT_NAMES``, ``PARAM_NAMES``, ``INITIAL``, ``DEFAULTS``).

    Attributes
    ----------
    prefix : ``<model>_<name>``, the generated files' stem.
    module : the executed ``<prefix>_numpy.py``; ``module.step(z, w, k, p)`` is the update.
    """

    prefix: str
    module: types.ModuleType

    def names(self, kind: str) -> tuple[str, ...]:
        """The names of the memory ``z``, the inputs ``w`` or the parameters ``k``."""
        return {"z": self.module.MEMORY_NAMES, "w": self.module.INPUT_NAMES, "k": self.module.PARAM_NAMES}[kind]

    def index(self, kind: str, name: str) -> int:
        return self.names(kind).index(name)

    @property
    def initial(self) -> tuple[float, ...]:
        return self.module.INITIAL

    @property
    def defaults(self) -> tuple[float, ...]:
        return self.module.DEFAULTS


@cache
def generated_controller(model: Model, name: str) -> GeneratedController:
    """The generated controller ``name`` (``"pid"``, ``"lqr"``) of ``model``: its numpy module from the
    library's folder (no derivation once the library exists); without a C compiler, derived and
    rendered in memory. ValueError when the model has none by that name."""
    prefix = f"{model.name}_{name}"
    if casadi_backend.find_compiler() is None:
        system = loop_layout.controller(model, name)
        return GeneratedController(prefix, controller_codegen.numpy_module(system))
    path = _folder(model) / f"{prefix}_numpy.py"
    if not path.exists():
        raise ValueError(f"{model.name} has no generated controller {name!r}")
    spec = importlib.util.spec_from_file_location(f"{prefix}_numpy", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return GeneratedController(prefix, module)


def _build(model: Model, compiler: str, folder: Path, shared: Path) -> None:
    """Render the library's sources and compile them into ``shared`` (in ``folder``)."""
    # Said on stderr: a large model's first build is slow, and happens once per model and code version.
    print(f"derive.sim: building the simulation library of {model.name} (once; it is kept in {folder.parent})",
          file=sys.stderr, flush=True)  # fmt: skip
    # Sources and library are made in a folder of this process's own, then moved into place: a
    # reader never loads a half-written library.
    work = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}."))
    try:
        for name, text in _driver_sources(model).items():
            (work / name).write_text(text, encoding="utf-8")
        sources = [f"{model.name}.c", f"{model.name}_sim.c", f"{model.name}_sim_control.c"]
        sources += [f"{system.prefix}.c" for system in controllers.systems(model)]
        sources += [f"{model.name}_ekf{'_bias' * b}.c" for b in ekf_codegen.variants(model)]
        _compile(compiler, work, sources, work / shared.name)
        folder.mkdir(exist_ok=True)
        for built in sorted(work.iterdir(), key=lambda f: f.suffix == ".so"):  # the library last
            os.replace(built, folder / built.name)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _load(shared: Path, model: Model) -> ctypes.CDLL:
    """The compiled library, its functions' argument types declared."""
    lib = ctypes.CDLL(str(shared))
    c_int, c_ptr, c_diff, c_uint = ctypes.c_int, ctypes.c_void_p, ctypes.c_ssize_t, ctypes.c_uint
    lib.sim_advance.argtypes = [c_int, c_int, ctypes.c_double, c_ptr, c_ptr, c_diff, c_ptr, c_diff, c_uint, c_ptr]
    lib.sim_advance.restype = ctypes.c_int
    lib.sim_apply_events.argtypes = [c_int, c_ptr, c_uint]
    lib.sim_f.argtypes = [c_int, c_ptr, c_ptr, c_diff, c_ptr, c_diff, c_ptr]
    if model.ny:
        lib.sim_h.argtypes = [c_int, c_ptr, c_ptr, c_diff, c_ptr, c_diff, c_ptr]
    if model.rotor_commands is not None:
        lib.sim_allocate.argtypes = [c_int, c_ptr, c_ptr, c_diff, c_ptr]
    return lib


