"""The simulated plant: ``n`` vehicles of one model, stepped by its compiled generated C.

What is simulated is what goes into firmware: the model's generated ``rk4``, ``f``, ``h`` and
``allocate``, compiled with a driver into the simulation library of :mod:`derive.sim.library`, which
calls them for many vehicles and many steps per call and applies the events of
:mod:`derive.sim.events` (the ground, Euler-angle wrapping) after every step; its rotor failures are
applied by the loops, at every control step. Without a C compiler,
:class:`Plant` says what to install; the ``casadi`` backend (CasADi's virtual machine, with the same
events in numpy) is there for that case and warns that it is slower.
"""

from __future__ import annotations

import ctypes
import math
import warnings
from collections.abc import Callable, Sequence
from functools import cache

import numpy as np
import sympy as sp

from derive import casadi_backend
from derive.controllers.cascade import command_names, is_throttle
from derive.model import Model
from derive.sim.errors import SimulationError
from derive.sim.events import apply_events, failure_times, flags_for
from derive.sim.library import library

__all__ = ["BACKENDS", "Plant", "SimulationError", "parameter_matrix"]

#: ``c``: the compiled generated C (the default); ``casadi``: the same model in CasADi's virtual
#: machine, for machines without a C compiler (slower, with a warning).
BACKENDS = ("c", "casadi")

_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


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
    ground, wrap : the events (:mod:`derive.sim.events`); ``wrap`` names the Euler angles to wrap.
    rotor_limits : (low, high) rotor-speed limits (rad/s) for models whose inputs are the rotor
        speeds themselves; models with motors take theirs from the parameters (Omega_min, Omega_max)
        or the duty range [0, 1].
    failures : when each rotor fails (s; ``inf``: never), (nrotors,) for every vehicle or
        (n, nrotors) one row per vehicle; None: no failure. From its time on a rotor is stopped
        (:mod:`derive.sim.events`: its input and states held at 0 by the loops, at every control step).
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
        rotor_limits: tuple[float, float] | None = None,
        failures: Sequence[float] | np.ndarray | None = None,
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
        self.flags = flags_for(model, ground, wrap)
        self.backend = backend
        self.command_names = command_names(model)
        self.command_index = np.array([model.input_index(c) for c in self.command_names], dtype=int)
        self.wind_index = np.array([model.input_index(w) for w in ("wind_X", "wind_Y", "wind_Z")
                                    if w in model.input_names], dtype=int)  # fmt: skip
        self.command_low, self.command_high = self._limits(rotor_limits)
        #: (n, nrotors) each rotor's failure time (s, inf: never), or None: no rotor fails.
        self.failures = None if failures is None else failure_times(model, self.params, failures, self.n)
        if backend == "c":
            self._lib = library(model)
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
        if is_throttle(self.command_names):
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
        is no longer finite. The arrays are checked once here; the loop of :func:`derive.sim.python_loop.fly`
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
