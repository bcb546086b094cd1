"""A generated controller's internal signals over a recorded flight, by replaying its declaration.

A flight records the plant's states, inputs and outputs (:class:`~derive.sim.result.Result`), not
what the controller computes on its way to the commands: a loop's error, its output (the roll
torque of the tutorial's angle PID), a setpoint. Both loops fly the one declaration of the
controller (:class:`~derive.controllers.system.DiscreteSystem`: the C loop its generated C, the
Python loop its generated numpy), so those signals are functions of what was recorded: at control
sample ``k`` the controller read the states ``x_k`` by name (and the ZYX Euler angles of a
quaternion), the outputs ``y_k`` as the sensors delivered them and the reference at ``t_k``
(:func:`derive.sim.control.controller_inputs`), and held its memory ``z_k``. :func:`controller_signals`
steps the generated numpy module over those inputs from the memory at reset (giving every ``z_k``),
and evaluates the declaration's named intermediates (``error_roll``, ``roll``, ``phi_setpoint``:
:attr:`DiscreteSystem.intermediates`) at ``(z_k, w_k, k, p)``, vectorized over blocks of samples and
the vehicles. No loop changes: what is read is what the flight computed, to the rounding of numpy
against C (``tests/test_tune.py`` compares the replayed commands with the recorded ones).

The flight must be recorded at the controller's rate (``record_rate = controller.rate``): every
control sample is needed. A vehicle's samples after its end (a divergence, a cut-off) are not
finite, and neither are its replayed signals from there.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import sympy as sp

from derive.controllers.system import DiscreteSystem, input_source
from derive.model import Model
from derive.sim import loop_layout
from derive.sim.result import Result

__all__ = ["BLOCK", "controller_signals"]

#: Control samples evaluated together (the memory of a block is kept: BLOCK x nz x vehicles floats).
BLOCK = 1000


@functools.cache
def _system(model: Model, name: str) -> DiscreteSystem:
    return loop_layout.controller(model, name)


class _Replay:
    """The declaration of ``system`` with the numbers that are one value for the whole flight put in
    (``constants``: the modes, the gains no vehicle overrides, the reference's flags), so that what
    a mode or an unset axis turns off drops out (a Piecewise whose condition is decided); then the
    memory entries and intermediates the ``wanted`` intermediates need, transitively."""

    def __init__(self, system: DiscreteSystem, constants: Mapping[str, float], wanted: Sequence[str]) -> None:
        defined = {str(s) for s, _ in system.intermediates}
        unknown = [n for n in wanted if n not in defined]
        if unknown:
            raise KeyError(f"{system.prefix}: no intermediate {unknown[0]!r}; it has {', '.join(sorted(defined))}")
        put = {_symbol(system, n): sp.Float(v) for n, v in constants.items()}
        self.order = [str(s) for s, _ in system.intermediates]
        self.defs = {str(s): e.xreplace(put) for s, e in system.intermediates}
        memory = system.names("z")
        self.updates = {name: e.xreplace(put) for name, e in zip(memory, system.update)}
        self.memory = memory
        self.wanted = tuple(wanted)
        self.state, self.stepped = self._closure([self.updates[m] for m in self._memory_of(wanted)])
        self.state = sorted(set(self.state) | set(self._memory_of(wanted)), key=memory.index)
        _, self.evaluated = self._closure([sp.Symbol(n) for n in wanted])
        bound: set[str] = set(self.state)  # what reads the memory, directly or through an intermediate
        for name in self.stepped:
            if {str(u) for u in self.defs[name].free_symbols} & bound:
                bound.add(name)
        #: the intermediates the updates need: those that do not read the memory (evaluated a block at
        #: a time), and those that do (sample by sample)
        self.free = [n for n in self.stepped if n not in bound]
        self.bound = [n for n in self.stepped if n in bound]
        self._fns: dict[str, tuple[list[str], Callable]] = {}

    def _memory_of(self, names: Sequence[str]) -> list[str]:
        state, _ = self._closure([sp.Symbol(n) for n in names])
        return state

    def _closure(self, exprs) -> tuple[list[str], list[str]]:
        """(memory entries, intermediates in evaluation order) that ``exprs`` read, transitively (a
        memory entry read brings its update's needs with it)."""
        memory, intermediates, todo = set(), set(), list(exprs)
        while todo:
            for s in todo.pop().free_symbols:
                name = str(s)
                if name in self.defs and name not in intermediates:
                    intermediates.add(name)
                    todo.append(self.defs[name])
                elif name in self.updates and name not in memory:
                    memory.add(name)
                    todo.append(self.updates[name])
        return sorted(memory, key=self.memory.index), [n for n in self.order if n in intermediates]

    def _fn(self, name: str, expr: sp.Expr) -> tuple[list[str], Callable]:
        if name not in self._fns:
            used = sorted(expr.free_symbols, key=str)
            self._fns[name] = ([str(u) for u in used], sp.lambdify(used, expr, modules="numpy"))
        return self._fns[name]

    def evaluate(self, names: Sequence[str], values: dict[str, np.ndarray], shape) -> None:
        """Each intermediate of ``names`` into ``values`` (which holds what they read), at full ``shape``."""
        for name in names:
            used, fn = self._fn(name, self.defs[name])
            values[name] = _full(fn(*(values[u] for u in used)), shape)

    def step(self, values: dict[str, np.ndarray], shape) -> dict[str, np.ndarray]:
        """The next value of :attr:`state` from ``values`` (the memory, the inputs, the parameters and
        the :attr:`free` intermediates)."""
        self.evaluate(self.bound, values, shape)
        out = {}
        for name in self.state:
            used, fn = self._fn(f"{name}'", self.updates[name])
            out[name] = _full(fn(*(values[u] for u in used)), shape)
        return out


def _full(value, shape) -> np.ndarray:
    """``value`` at ``shape`` (a decided Piecewise or a constant is a number: Min and Max need arrays)."""
    return value if np.shape(value) == shape else np.broadcast_to(value, shape)


def _symbol(system: DiscreteSystem, name: str) -> sp.Symbol:
    """The symbol of one of ``system``'s arrays' entries (``kp_roll``, ``has_X``)."""
    for a in ("z", "w", "k", "p"):
        if name in system.names(a):
            return system.symbols(a)[system.names(a).index(name)]
    raise KeyError(f"{system.prefix}: no entry {name!r}")


@functools.cache
def _replay(model: Model, name: str, constants: tuple[tuple[str, float], ...], wanted: tuple[str, ...]) -> _Replay:
    return _Replay(_system(model, name), dict(constants), wanted)


def _block_inputs(system, result: Result, first: int, last: int, reference, only: str | None = None) -> dict[str, np.ndarray]:
    """The inputs w by name, each (B, n), that the controller read at records ``first .. last - 1``: the states, the
    Euler angles (quaternion models) and the outputs by name, each reference axis ``<axis>_ref`` (0
    where not given) and its flag ``has_<axis>`` (:func:`derive.sim.control.controller_inputs`, for
    a block of samples at once)."""
    times = result.t[first:last]
    setpoints = [reference(float(t)) if reference else {} for t in times]
    shape = (last - first, result.n)
    rows = {}
    for name in system.names("w"):
        kind, key = input_source(name)
        if only is not None and kind != only:
            continue
        if kind == "flag":
            rows[name] = np.broadcast_to(np.array([key in r for r in setpoints], dtype=float)[:, None], shape)
        elif kind == "reference":
            rows[name] = np.array([np.broadcast_to(np.asarray(r.get(key, 0.0), dtype=float), shape[1:])
                                   for r in setpoints])  # fmt: skip
        else:
            rows[name] = result.signals(key)[first:last]
    return rows


def controller_signals(
    result: Result, plant, controller, reference: Callable[[float], Mapping] | None, names: Sequence[str],
    *, block: int = BLOCK,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:  # fmt: skip
    """The intermediates ``names`` of ``controller`` (a :class:`~derive.sim.cascaded_pid.CascadedPID` or
    :class:`~derive.sim.lqr.LQR`, as flown) at every control sample of ``result``.

    Parameters
    ----------
    result : the flight, recorded at the controller's rate.
    plant : the plant it flew (its vehicles and parameters).
    controller : the controller it flew; :meth:`reset` is called here, as the flight did.
    reference : the reference it flew (``t -> {axis: setpoint}``), or None.
    names : intermediates of the controller's declaration (``error_roll``, ``roll``, ...).
    block : control samples evaluated at once.

    Returns
    -------
    ``(t, signals)``: the control samples' times (K,) and each name's values (K, n).

    Raises
    ------
    ValueError
        When ``result`` was not recorded at the controller's rate.
    KeyError
        For a name the declaration does not define.
    """
    rate = float(controller.rate)
    t = result.t[:-1]  # the last record is the final state, after the last control sample
    expected = np.arange(len(t)) / rate
    if len(t) == 0 or not np.allclose(t, expected, rtol=0.0, atol=1e-9):
        raise ValueError(
            f"{result.model}: the flight must be recorded at the controller's rate ({rate:g} Hz) to replay it"
        )
    controller.reset(plant)
    system, n = _system(plant.model, controller.NAME), plant.n
    k_rows, p_rows = controller.k.T, plant.params.T
    flags = _block_inputs(system, result, 0, len(t), reference, only="flag")
    constants = {name: float(row[0]) for name, row in zip(system.names("k"), k_rows) if np.all(row == row[0])}
    constants |= {name: float(v.flat[0]) for name, v in flags.items() if np.all(v == v.flat[0])}
    replay = _replay(plant.model, controller.NAME, tuple(sorted(constants.items())), tuple(names))
    fixed = dict(zip(system.names("k"), k_rows)) | dict(zip(system.names("p"), p_rows))
    memory = {name: np.full(n, value) for name, value in zip(system.names("z"), controller.z[0]) if name in replay.state}
    out = {name: np.empty((len(t), n)) for name in names}
    for first in range(0, len(t), block):
        last = min(first + block, len(t))
        shape = (last - first, n)
        values = _block_inputs(system, result, first, last, reference)
        values |= {name: np.broadcast_to(row, shape) for name, row in fixed.items()}
        with np.errstate(all="ignore"):  # a vehicle past its end has samples that are not finite
            replay.evaluate(replay.free, values, shape)
            free = {name: values[name] for name in replay.free} | {name: values[name] for name in system.names("w")}
            held = {name: np.empty(shape) for name in replay.state}
            for j in range(last - first):
                for name in replay.state:
                    held[name][j] = memory[name]
                memory = replay.step(memory | {name: rows[j] for name, rows in free.items()} | fixed, (n,))
            values |= held
            replay.evaluate([m for m in replay.evaluated if m not in replay.free], values, shape)
        for name in names:
            out[name][first:last] = values[name]
    return t, out
