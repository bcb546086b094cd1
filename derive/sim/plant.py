"""The simulated plant: the generated C of a model, compiled once into a cached shared library.

What is simulated is what goes into firmware: the C that ``make derive`` writes for the model
(:func:`derive.codegen.c_outputs`, byte for byte the files of ``generated/c/`` for the built-in
models) plus a small driver (``templates/c/sim.c.j2``) that calls its ``rk4`` for many vehicles and
many steps per call and applies the simulation's events after every step:

* the ground at Z = 0 (NED): a step that ends at or below it puts the vehicle on the ground, at rest
  (Z = 0, velocity and angular rates zero, X, Y and the attitude held where the step began: an
  inelastic contact whose friction holds the vehicle); a step that ends above it is flight, so a
  vehicle resting on the ground lifts off once its thrust exceeds its weight. The contact is an
  event, not a force in the model: on the ground the outputs ``h`` (the accelerometer among them)
  are those of the free-flight equations at the held state, so an accelerometer at rest on the
  ground with its motors off reads 0 (free fall), not (0, 0, -g);
* Euler angles wrapped into [-pi, pi) (the companion tutorial wraps phi and theta);
* quaternions scaled back to unit length.

The library is built on first use with the system C compiler into ``build/sim/`` of the checkout
(or the user's cache folder for an installed package), named by a hash of its sources, compiler and
flags, and reused afterwards. Without a C compiler, :class:`Plant` says what to install; the
``casadi`` backend (CasADi's virtual machine, with the same events in numpy) is there for that case
and warns that it is slower.
"""

from __future__ import annotations

import ctypes
import dataclasses
import fcntl
import hashlib
import math
import os
import shutil
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Callable, Sequence
from functools import cache
from pathlib import Path

import numpy as np
import sympy as sp

from derive import casadi_backend, codegen, controllers, render
from derive.airframes import builtin_airframe
from derive.catalog import default_airframe
from derive.controllers import codegen as controller_codegen
from derive.controllers.cascade import command_names
from derive.model import Model
from derive.sim import loop_layout
from derive.sim.errors import SimulationError

__all__ = [
    "BACKENDS",
    "CFLAGS",
    "GROUND",
    "NORMALIZE",
    "Plant",
    "SimulationError",
    "apply_events",
    "build_dir",
    "command_names",
    "event_layout",
]

#: Event flags, as in the driver template.
GROUND, WRAP_PHI, WRAP_THETA, WRAP_PSI, NORMALIZE = 1, 2, 4, 8, 16
_WRAP_FLAGS = {"phi": WRAP_PHI, "theta": WRAP_THETA, "psi": WRAP_PSI}
#: Flags of the driver build. ``-ffp-contract=off``: no fused multiply-adds, so the compiled step
#: rounds like the generated Python and the CasADi functions (they agree to the last bits).
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-ffp-contract=off")
#: ``c``: the compiled generated C (the default); ``casadi``: the same model in CasADi's virtual
#: machine, for machines without a C compiler (slower, with a warning).
BACKENDS = ("c", "casadi")

_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


def build_dir() -> Path:
    """``build/sim`` of the checkout, else ``$XDG_CACHE_HOME/quadcopter-derive/sim`` (installed package)."""
    checkout = Path(__file__).resolve().parents[2]
    if (checkout / "pyproject.toml").is_file():
        return checkout / "build" / "sim"
    cache_home = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache_home / "quadcopter-derive" / "sim"


def event_layout(model: Model) -> dict:
    """State indices the events touch: Z, the velocities and rates zeroed on the ground, the position
    and attitude held there, the angles wrapped, the quaternion normalized."""
    names = model.state_names
    rest = [n for n in ("X_dot", "Y_dot", "Z_dot") if n in names] + list(model.rate_names)
    held = [n for n in ("X", "Y", "phi", "theta", "psi", "qw", "qx", "qy", "qz") if n in names]
    return {
        "z": model.index("Z"),
        "at_rest": [model.index(n) for n in rest],
        "held": [model.index(n) for n in held],
        "angles": [{"flag": n.upper(), "index": model.index(n)} for n in ("phi", "theta", "psi") if n in names],
        "quaternion": [model.index(n) for n in ("qw", "qx", "qy", "qz")] if "qw" in names else [],
    }


def flags_for(model: Model, ground: bool, wrap: Sequence[str], normalize: bool) -> int:
    """The event bit mask; ``wrap`` names Euler angles the model has (others are an error)."""
    unknown = [a for a in wrap if a not in _WRAP_FLAGS]
    if unknown:
        raise ValueError(f"wrap: unknown angle(s) {unknown}; choose from phi, theta, psi")
    flags = GROUND if ground else 0
    for angle in wrap:
        if angle in model.state_names:
            flags |= _WRAP_FLAGS[angle]
    if normalize and "qw" in model.state_names:
        flags |= NORMALIZE
    return flags


def apply_events(model: Model, x: np.ndarray, flags: int, before: np.ndarray | None = None) -> None:
    """The driver's events in numpy, in place on ``x`` (n, nx), ``before`` the state the step began
    from (None: ``x`` itself): for the CasADi backend and the tests."""
    layout = event_layout(model)
    before = x.copy() if before is None else before
    if flags & GROUND:
        down = x[:, layout["z"]] >= 0.0
        x[down, layout["z"]] = 0.0
        for i in layout["at_rest"]:
            x[down, i] = 0.0
        for i in layout["held"]:
            x[down, i] = before[down, i]
    for angle in layout["angles"]:
        if flags & _WRAP_FLAGS[angle["flag"].lower()]:
            a = x[:, angle["index"]]
            x[:, angle["index"]] = a - 2.0 * math.pi * np.floor((a + math.pi) / (2.0 * math.pi))
    if flags & NORMALIZE and layout["quaternion"]:
        q = layout["quaternion"]
        norm = np.sqrt(np.sum(x[:, q] ** 2, axis=1))
        ok = norm > 0
        x[np.ix_(ok, q)] /= norm[ok, None]


# -- the compiled library ---------------------------------------------------------------------


def _driver_sources(model: Model) -> dict[str, str]:
    """The model's generated header and double-precision C, and the driver, as file name -> text."""
    outputs = codegen.c_outputs(model, builtin_airframe(default_airframe(model.name)))
    files = {Path(o.path).name: o.text for o in outputs if not o.path.endswith("_f32.c")}
    context = {
        "model": model.name,
        "MODEL": model.name.upper(),
        "header": f"{model.name}.h",
        "ny": model.ny,
        "has_h": model.ny > 0,
        "has_allocate": model.rotor_commands is not None,
        **event_layout(model),
    }
    driver = render.render(f"{model.name}_sim.c", "c/sim.c.j2", model.name, context)
    files[f"{model.name}_sim.c"] = driver.text
    for system in controllers.systems(model):  # the generated controllers, which the closed loop calls
        files |= {Path(o.path).name: o.text for o in controller_codegen.c_outputs(system, f"{model.name}.h")
                  if not o.path.endswith("_f32.c")}  # fmt: skip
    loop_context = {**context, **_control(model)}  # the closed loop in C (derive.sim.fast)
    loop = render.render(f"{model.name}_sim_control.c", "c/sim_control.c.j2", model.name, loop_context)
    files[f"{model.name}_sim_control.c"] = loop.text
    return files


def _control(model: Model) -> dict:
    """The closed loop's template context (:func:`derive.sim.loop_layout.template_context`)."""
    return loop_layout.template_context(model)


def _compile(compiler: str, folder: Path, sources: list[str], library: Path) -> None:
    partial = library.with_name(f"{library.name}.{os.getpid()}.tmp")
    command = [compiler, *CFLAGS, *sources, "-o", str(partial), "-lm"]
    result = subprocess.run(command, cwd=folder, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        partial.unlink(missing_ok=True)
        raise SimulationError(f"{compiler} failed building the simulation library in {folder}:\n{result.stderr}")
    os.replace(partial, library)


def _fingerprint(model: Model, compiler: str) -> str:
    """What determines the library, cheaply: the model's fields, the code generator's sources (every
    module of ``derive``, ``derive/sim`` and ``derive/controllers``, and the C templates), SymPy's
    version, the compiler and :data:`CFLAGS`. The closed loop's template context and the generated
    controllers follow from these, so a lookup derives neither.

    Rendering the C takes seconds for the larger models, so the cache is looked up by this key and
    the C is printed only when no library with the key exists.
    """
    package = Path(__file__).resolve().parents[1]
    sources = sorted(package.glob("*.py")) + sorted((package / "sim").glob("*.py")) + sorted((package / "controllers").glob("*.py"))
    sources += sorted((render.TEMPLATES / "c").glob("*.j2"))
    parts = [model.name, *(repr(getattr(model, f.name)) for f in dataclasses.fields(model))]
    parts += [p.read_text(encoding="utf-8") for p in sources] + [sp.__version__, compiler, *CFLAGS]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


@cache
def _library(model: Model) -> ctypes.CDLL:
    """Build (once, cached on disk by :func:`_fingerprint`) and load the driver library of ``model``."""
    compiler = casadi_backend.find_compiler()
    if compiler is None:
        raise SimulationError(
            "no C compiler found ($CC, cc, gcc, clang): install one (Debian/Ubuntu: apt-get install gcc; "
            "macOS: xcode-select --install), or pass backend='casadi' for the slower CasADi path"
        )
    folder = build_dir() / f"{model.name}_{_fingerprint(model, compiler)}"
    library = folder / f"{model.name}_sim.so"
    if not library.exists():
        folder.parent.mkdir(parents=True, exist_ok=True)
        with open(folder.with_suffix(".lock"), "w", encoding="utf-8") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # a process building the same library at once: wait for it
            if not library.exists():
                _build(model, compiler, folder, library)
    return _load(library, model)


def _build(model: Model, compiler: str, folder: Path, library: Path) -> None:
    """Render the driver's sources and compile them into ``library`` (in ``folder``)."""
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
        _compile(compiler, work, sources, work / library.name)
        folder.mkdir(exist_ok=True)
        for built in sorted(work.iterdir(), key=lambda f: f.suffix == ".so"):  # the library last
            os.replace(built, folder / built.name)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _load(library: Path, model: Model) -> ctypes.CDLL:
    """The compiled driver library, its functions' argument types declared."""
    lib = ctypes.CDLL(str(library))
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


def _rows(a: np.ndarray, n: int, width: int, name: str) -> np.ndarray:
    """``a`` as a C-contiguous float64 (n, width) array (one row is repeated for every vehicle)."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1:
        a = a[None, :]
    if a.shape[-1] != width or a.shape[0] not in (1, n):
        raise SimulationError(f"{name}: expected shape ({n}, {width}) or ({width},), got {a.shape}")
    return np.ascontiguousarray(np.broadcast_to(a, (n, width)))


@cache
def _lambdified(model: Model, name: str):
    return sp.lambdify(list(model.p), sp.Matrix(getattr(model, name)), "numpy")


def parameter_matrix(model: Model, name: str, params: np.ndarray) -> np.ndarray:
    """The model's matrix ``name`` (``mixer_matrix``, ``allocation``: SymPy in the parameters) at every
    parameter row of ``params`` ((npar,) or (n, npar)): (n, rows, cols)."""
    fn = _lambdified(model, name)
    return np.array([np.asarray(fn(*row), dtype=float) for row in np.atleast_2d(params)])


class Plant:
    """``n`` vehicles of one model with their parameters, stepped by the compiled generated C.

    Parameters
    ----------
    model : any model (built-in or a custom combination of options).
    params : (npar,) or (n, npar) parameter values, ordered like ``model.params``.
    dt : the plant's RK4 step (s).
    n : number of vehicles (default: the rows of ``params``).
    ground, wrap, normalize : the events (see the module docstring); ``wrap`` names the Euler
        angles to wrap.
    rotor_limits : (low, high) rotor-speed limits (rad/s) for models whose inputs are the rotor
        speeds themselves; models with motors take theirs from the parameters (Omega_min, Omega_max)
        or the duty range [0, 1].
    backend : ``"c"`` (compiled generated C) or ``"casadi"`` (no compiler needed, slower; warns).
    """

    def __init__(
        self,
        model: Model,
        params: Sequence[float] | np.ndarray,
        dt: float,
        *,
        n: int | None = None,
        ground: bool = True,
        wrap: Sequence[str] = ("phi", "theta", "psi"),
        normalize: bool = True,
        rotor_limits: tuple[float, float] | None = None,
        backend: str = "c",
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend: {backend!r} is not one of {', '.join(BACKENDS)}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: the plant step must be a positive number of seconds, got {dt!r}")
        params = np.asarray(params, dtype=np.float64)
        n = n if n is not None else (params.shape[0] if params.ndim == 2 else 1)
        self.model = model
        self.n = int(n)
        self.dt = float(dt)
        self.params = _rows(params, self.n, model.npar, "params")
        self.flags = flags_for(model, ground, wrap, normalize)
        self.backend = backend
        self.command_names = command_names(model)
        self.command_index = np.array([model.input_index(c) for c in self.command_names], dtype=int)
        self.wind_index = np.array([model.input_index(w) for w in ("wind_X", "wind_Y", "wind_Z")
                                    if w in model.input_names], dtype=int)  # fmt: skip
        self.command_low, self.command_high = self._limits(rotor_limits)
        if backend == "c":
            self._lib = _library(model)
        else:
            warnings.warn(
                f"{model.name}: simulating with the CasADi virtual machine, not the compiled generated C; "
                "this is many times slower. Install a C compiler (gcc or clang) for the compiled path.",
                RuntimeWarning,
                stacklevel=2,
            )
            self._lib = None
        self._y = np.zeros((self.n, model.ny))

    # -- what controllers read --------------------------------------------------------------

    def param(self, name: str) -> np.ndarray:
        """Column ``name`` of the parameters, (n,)."""
        names = tuple(q.name for q in self.model.params)
        if name not in names:
            raise KeyError(f"{self.model.name} has no parameter {name!r}")
        return self.params[:, names.index(name)]

    def _limits(self, rotor_limits: tuple[float, float] | None) -> tuple[np.ndarray, np.ndarray]:
        shape = (self.n, len(self.command_names))
        names = tuple(q.name for q in self.model.params)
        if all(c.startswith("throttle") for c in self.command_names):
            return np.zeros(shape), np.ones(shape)
        if "Omega_max" in names:
            low, high = self.param("Omega_min"), self.param("Omega_max")
            return np.repeat(low[:, None], shape[1], 1), np.repeat(high[:, None], shape[1], 1)
        if rotor_limits is not None:
            low, high = (float(v) for v in rotor_limits)
            if not 0 <= low < high:
                raise ValueError(f"rotor_limits: need 0 <= low < high, got ({low}, {high})")
            return np.full(shape, low), np.full(shape, high)
        return np.full(shape, -np.inf), np.full(shape, np.inf)

    # -- evaluation -------------------------------------------------------------------------

    def advance(self, x: np.ndarray, u: np.ndarray, steps: int = 1, y: np.ndarray | None = None) -> None:
        """``steps`` RK4 steps in place on ``x`` (n, nx), events after each.

        ``u`` is (n, nu) (held for every step) or (steps, n, nu) (one row per step). With ``y``
        ((n, ny)), the outputs at the final state go there (the last step's inputs).
        """
        m = self.model
        if x.shape != (self.n, m.nx) or x.dtype != np.float64 or not x.flags.c_contiguous:
            raise SimulationError(f"x: expected a C-contiguous float64 array of shape ({self.n}, {m.nx})")
        u = np.ascontiguousarray(u, dtype=np.float64)
        if u.shape == (self.n, m.nu):
            u_step = 0
        elif u.ndim == 3 and u.shape[1:] == (self.n, m.nu) and (steps == 0 or u.shape[0] == steps):
            u_step = self.n * m.nu
        else:
            raise SimulationError(f"u: expected ({self.n}, {m.nu}) or ({steps}, {self.n}, {m.nu}), got {u.shape}")
        if self._lib is None:
            self._advance_casadi(x, u, steps, u_step, y)
            return
        y_ptr = None
        if y is not None and m.ny:
            if y.shape != (self.n, m.ny) or y.dtype != np.float64 or not y.flags.c_contiguous:
                raise SimulationError(f"y: expected a C-contiguous float64 array of shape ({self.n}, {m.ny})")
            y_ptr = y.ctypes.data
        self._lib.sim_advance(self.n, steps, self.dt, x.ctypes.data, u.ctypes.data, u_step,
                              self.params.ctypes.data, m.npar, self.flags, y_ptr)  # fmt: skip
        return

    def bind(self, x: np.ndarray, u: np.ndarray, y: np.ndarray, steps: int) -> Callable[[], int]:
        """A call that advances ``x`` in place by ``steps`` steps with the inputs in ``u`` (as in
        :meth:`advance`) and writes the outputs to ``y``, returning the number of vehicles whose state
        is no longer finite. The arrays are checked once here; the loop of :func:`derive.sim.run.simulate`
        pays only the C call."""
        if u.ndim == 3 and u.shape[0] != steps:
            raise SimulationError(f"u: {u.shape[0]} rows of inputs for {steps} steps")
        if self.model.ny and y is None:
            raise SimulationError(f"y: {self.model.name} has outputs; give an ({self.n}, {self.model.ny}) array")
        self.advance(x, u, 0, y)  # the shape checks
        if self._lib is None:
            def step() -> int:
                self.advance(x, u, steps, y)
                return int(np.sum(~np.all(np.isfinite(x), axis=1)))
            return step
        m = self.model
        u_step = 0 if u.ndim == 2 else self.n * m.nu
        if not (u.dtype == np.float64 and u.flags.c_contiguous):
            raise SimulationError("u: expected a C-contiguous float64 array")
        args = (self.n, steps, self.dt, x.ctypes.data, u.ctypes.data, u_step, self.params.ctypes.data, m.npar,
                self.flags, y.ctypes.data if m.ny else None)  # fmt: skip
        advance = self._lib.sim_advance
        return lambda: advance(*args)

    def _advance_casadi(self, x: np.ndarray, u: np.ndarray, steps: int, u_step: int, y: np.ndarray | None) -> None:
        for k in range(steps):
            uk = u if u_step == 0 else u[k]
            (nxt,) = casadi_backend.evaluate_batch(self.model, "rk4", x.T, uk.T, self.params.T, self.dt, compiled=False)
            before = x.copy()
            x[:] = nxt.T
            apply_events(self.model, x, self.flags, before)
        if y is not None and self.model.ny and steps > 0:
            y[:] = self.h(x, u if u_step == 0 else u[-1])

    def apply_events(self, x: np.ndarray) -> None:
        """The events alone, in place (an initial state below the ground, an unwrapped angle)."""
        if self._lib is None:
            apply_events(self.model, x, self.flags)
        else:
            self._lib.sim_apply_events(self.n, x.ctypes.data, self.flags)

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The generated ``f`` for every vehicle: (n, nx)."""
        x, u = _rows(x, self.n, self.model.nx, "x"), _rows(u, self.n, self.model.nu, "u")
        if self._lib is None:
            (xdot,) = casadi_backend.evaluate_batch(self.model, "f", x.T, u.T, self.params.T, compiled=False)
            return np.ascontiguousarray(xdot.T)
        out = np.empty((self.n, self.model.nx))
        self._lib.sim_f(self.n, x.ctypes.data, u.ctypes.data, self.model.nu, self.params.ctypes.data,
                        self.model.npar, out.ctypes.data)  # fmt: skip
        return out

    def h(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The generated outputs ``h`` (sensor readings without noise) for every vehicle: (n, ny)."""
        if not self.model.ny:
            return np.zeros((self.n, 0))
        x, u = _rows(x, self.n, self.model.nx, "x"), _rows(u, self.n, self.model.nu, "u")
        if self._lib is None:
            (y,) = casadi_backend.evaluate_batch(self.model, "h", x.T, u.T, self.params.T, compiled=False)
            return np.ascontiguousarray(y.T)
        out = np.empty((self.n, self.model.ny))
        self._lib.sim_h(self.n, x.ctypes.data, u.ctypes.data, self.model.nu, self.params.ctypes.data,
                        self.model.npar, out.ctypes.data)  # fmt: skip
        return out

    def allocate(self, U: np.ndarray) -> np.ndarray:
        """Squared rotor speeds (n, nrotors) that produce U = (U1..U4) (n, 4); negative: out of reach.

        The generated inverse mixer (``<model>_allocate``); duty-cycle models, which have none (their
        commands are not rotor speeds), use the inverse of the same mixer matrix.
        """
        U = _rows(U, self.n, 4, "U")
        if self._lib is not None and self.model.rotor_commands is not None:
            out = np.empty((self.n, self.model.nrotors))
            self._lib.sim_allocate(self.n, U.ctypes.data, self.params.ctypes.data, self.model.npar, out.ctypes.data)
            return out
        return np.stack([inverse @ U_i for inverse, U_i in zip(self.inverse_mixer(), U)])

    def inverse_mixer(self) -> np.ndarray:
        """(n, nrotors, 4): the minimum-norm inverse of each vehicle's mixer matrix (exact for four rotors)."""
        return np.stack([np.linalg.pinv(m) for m in parameter_matrix(self.model, "mixer_matrix", self.params)])
