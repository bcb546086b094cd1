"""The closed loop: plant, sensors, wind and a controller, each at its own rate.

Time runs on the plant's fixed step ``dt``. The controller runs every ``1 / controller.rate``
seconds (a whole number of plant steps) and its command is held until its next sample (zero-order
hold). At each control instant ``t_k``:

1. the outputs ``y(t_k)`` (the generated ``h``, at the state and the inputs held up to ``t_k``)
   go through the sensors (noise, bias, each sensor's own rate, sample and hold);
2. the controller reads them, with the states by name, and returns the commands;
3. the commands are clipped to the plant's limits (rotor-speed saturation, duty cycles in [0, 1]),
   the wind profile fills the wind inputs at every plant step, and the compiled plant advances to
   ``t_{k+1}`` in one call, with the ground and the angle wrapping applied after every step.

The flight ends at the scenario's duration, at a battery cut-off (below), or when a state stops
being finite; :attr:`Result.reason` says which.

The battery cut-off, for models with the output ``V_batt`` (the DC-motor models), per vehicle and
with its own parameters: after every control period the true terminal voltage ``V_batt`` at
``t_j = j / rate`` (check ``j``, the end of control step ``j - 1``) is compared with ``V_cutoff``. A
check below it starts a timer (at ``t_s``, the first check of the run of checks below) unless it is
running; a check at or above it stops and resets it. The vehicle cuts off at the first check ``j``
below with ``(j - s) / rate >= t_cutoff`` (so ``t_cutoff = 0`` cuts off at the first check below), or
at the first check at which its state of charge ``soc`` is ``<= 0``, whatever the timer says. From
the next control step on its motors are off (commands 0); a single vehicle's flight ends at its
cut-off, several vehicles' flight when all have cut off. As ArduPilot's battery failsafe
(``BATT_LOW_VOLT`` held for ``BATT_LOW_TIMER`` seconds), a short sag under a load step does not end
a flight, a battery that stays low does.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from derive.model import Model
from derive.sim.plant import Plant
from derive.sim.record import Recorder
from derive.sim.result import Result, diverged_reason, euler_from_quaternion

__all__ = [
    "Battery", "FlightStart", "cutoff_reason", "euler_from_quaternion", "simulate", "start_flight", "start_recording",
]  # fmt: skip

#: A run whose first second of wall time predicts more than this many seconds shows a progress bar.
PROGRESS_AFTER = 2.0


class _Signals(dict):
    """What the controller reads: views of the state and the measured outputs, refreshed in place."""

    def __init__(self, model: Model, x: np.ndarray, y: np.ndarray) -> None:
        super().__init__()
        for i, name in enumerate(model.state_names):
            self[name] = x[:, i]
        for i, name in enumerate(model.output_names):
            self[name] = y[:, i]
        self._quaternion = [model.index(n) for n in ("qw", "qx", "qy", "qz")] if "qw" in model.state_names else None
        self._x = x
        if self._quaternion:
            self._angles = np.zeros((3, x.shape[0]))
            self["phi"], self["theta"], self["psi"] = self._angles

    def refresh(self) -> None:
        if self._quaternion:
            self._angles[:] = euler_from_quaternion(self._x[:, self._quaternion])


def _whole_steps(period: float, dt: float, what: str) -> int:
    steps = round(period / dt)
    if steps < 1 or abs(steps * dt - period) > 1e-9 * max(period, 1.0):
        raise ValueError(f"{what}: its period {period:g} s is not a whole number of plant steps of {dt:g} s")
    return steps


@dataclass(frozen=True, eq=False)
class Battery:
    """What the battery cut-off of both loops reads (the module's docstring states the rule).

    Attributes
    ----------
    v_batt : index of the output ``V_batt``.
    v_cutoff : (n,) each vehicle's ``V_cutoff`` (V).
    t_cutoff : (n,) each vehicle's ``t_cutoff`` (s).
    soc : index of the state ``soc``, or None for a model without it.
    """

    v_batt: int
    v_cutoff: np.ndarray
    t_cutoff: np.ndarray
    soc: int | None


@dataclass(frozen=True, eq=False)
class FlightStart:
    """What both loops (this one and :mod:`derive.sim.fast`) start from: the initial state after the
    events, the inputs held before the first command, the outputs there, and the step counts."""

    x: np.ndarray
    u: np.ndarray
    y_true: np.ndarray
    substeps: int
    record_every: int
    samples: int
    cutoff: Battery | None


def start_flight(plant: Plant, x0, controller, duration: float, record_rate: float | None, wind, sensors,
                 seed: int) -> FlightStart:  # fmt: skip
    """Check the flight's arguments, reset the wind, the sensors and the controller, and set up."""
    model, n = plant.model, plant.n
    x = np.broadcast_to(np.asarray(x0, dtype=np.float64), (n, model.nx)).copy()
    if not np.all(np.isfinite(x)):
        raise ValueError("x0: the initial state must be finite")
    plant.apply_events(x)
    substeps = _whole_steps(1.0 / controller.rate, plant.dt, "controller")
    record_every = 1 if record_rate is None else _whole_steps(1.0 / record_rate, 1.0 / controller.rate, "record_rate")
    samples = math.floor(duration * controller.rate + 1e-9)
    if samples < 1:
        raise ValueError(f"duration: {duration!r} s is shorter than one control period")
    u = np.zeros((n, model.nu))
    rotors = [model.index(f"Omega{i + 1}") for i in range(model.nrotors) if f"Omega{i + 1}" in model.state_names]
    if len(rotors) == len(plant.command_index) and not plant.command_names[0].startswith("throttle"):
        u[:, plant.command_index] = x[:, rotors]  # what the motors were doing before the first command
    y_true = np.ascontiguousarray(plant.h(x, u))
    if wind is not None:
        wind.reset(n, seed)
    if sensors is not None:
        sensors.reset()
    controller.reset(plant)
    return FlightStart(x, u, y_true, substeps, record_every, samples, _cutoff(plant))


def simulate(
    plant: Plant,
    x0: Sequence[float] | np.ndarray,
    controller,
    duration: float,
    *,
    reference: Callable[[float], Mapping[str, float | np.ndarray]] | None = None,
    wind=None,
    sensors=None,
    record_rate: float | None = None,
    progress: bool | None = None,
    label: str = "",
    seed: int = 0,
    engine: str = "auto",
    recorder: Recorder | None = None,
) -> Result:
    """Fly ``plant.n`` vehicles from ``x0`` for ``duration`` seconds under ``controller``.

    Parameters
    ----------
    plant : the compiled plant (model, parameters, step, limits, events).
    x0 : (nx,) or (n, nx) initial state.
    controller : an object with ``rate`` (Hz), ``reset(plant)`` and ``update(t, signals, reference)``
        returning the commands (n, len(plant.command_names)); see :mod:`derive.sim.control`.
    duration : seconds of flight.
    reference : ``t -> {axis: setpoint}`` (a :class:`derive.sim.references.Setpoints`), or None.
    wind : a wind profile (``reset(n, seed)``, ``update(t, position) -> (n, 3)``), or None: still air.
    sensors : a :class:`derive.sim.sensors.SensorBank` over the model's outputs, or None: ideal.
    record_rate : samples per second kept in the result (default: the controller's rate); a whole
        divisor of the controller's rate.
    progress : show a progress bar (None: only when the run looks longer than two seconds).
    label : the progress bar's text.
    seed : the wind's random streams (the sensors carry their own seed).
    engine : ``"python"`` (this loop), ``"c"`` (the same loop compiled, :mod:`derive.sim.fast`: the
        built-in controllers, wind profiles and sensors; an error otherwise) or ``"auto"`` (the C
        loop when it applies).
    recorder : where the samples go as the flight goes (:class:`derive.sim.record.Recorder`: kept
        whole, a bounded digest, a CSV file streamed); None: a new one that keeps them all.
    """
    if engine != "python":
        from derive.sim import fast  # here: it imports this module

        if fast.takes(engine, plant, controller, wind, sensors):
            return fast.fly(plant, x0, controller, duration, reference=reference, wind=wind, sensors=sensors,
                            record_rate=record_rate, progress=progress, label=label, seed=seed,
                            recorder=recorder)  # fmt: skip
    start = start_flight(plant, x0, controller, duration, record_rate, wind, sensors, seed)
    recorder = start_recording(recorder, plant, start)
    model, n, dt = plant.model, plant.n, plant.dt
    x, u, y_true = start.x, start.u, start.y_true
    substeps, record_every, samples, commands, cutoff = (
        start.substeps, start.record_every, start.samples, plant.command_index, start.cutoff
    )
    y = np.zeros_like(y_true)
    signals = _Signals(model, x, y)
    wind_steps = np.zeros((substeps, n, model.nu)) if wind is not None else None

    ended = np.full(n, np.nan)
    stopped = np.zeros(n, dtype=bool)
    below = np.full(n, -1, dtype=np.intc)  # the check since which V_batt < V_cutoff (-1: not below)
    low, high = plant.command_low, plant.command_high
    held = np.empty((n, len(commands)))
    advance = plant.bind(x, wind_steps if wind is not None else u, y_true, substeps)
    reason = f"end of the flight at t = {samples / controller.rate:g} s"
    bar, started, t_now = None, time.perf_counter(), 0.0
    for k in range(samples):
        t = k / controller.rate
        y[:] = sensors.sample(t, y_true) if sensors is not None else y_true
        signals.refresh()
        command = controller.update(t, signals, reference(t) if reference else {})
        np.minimum(command, high, out=held)
        np.maximum(held, low, out=held)
        u[:, commands] = held
        if cutoff is not None and stopped.any():  # past its battery's cut-off a vehicle's motors are off
            u[np.ix_(stopped, commands)] = 0.0
        if wind is not None:
            for s in range(substeps):
                wind_steps[s] = u
                wind_steps[s][:, plant.wind_index] = wind.update(t + s * dt, x[:, :3])
            u[:, plant.wind_index] = wind_steps[0][:, plant.wind_index]  # recorded: the wind at t
        if k % record_every == 0:
            recorder.add(np.array([t]), x[None], u[None], y[None])
        diverged = advance()
        t_now = (k + 1) / controller.rate
        if diverged:
            bad = int(np.flatnonzero(~np.all(np.isfinite(x), axis=1))[0])
            reason = diverged_reason(bad, t_now)
            ended[np.isnan(ended)] = t_now
            break
        if cutoff is not None:
            cut, empty = _check_battery(cutoff, k + 1, controller.rate, x, y_true, stopped, below)
            if cut.any():
                ended[cut] = t_now
                stopped |= cut
                first = int(np.flatnonzero(cut)[0])
                reason = cutoff_reason(
                    k + 1, int(below[first]), controller.rate, float(y_true[first, cutoff.v_batt]),
                    float(cutoff.v_cutoff[first]), bool(empty[first]),
                )  # fmt: skip
                if stopped.all():
                    break
        if bar is not None:
            bar.update(1)
        elif progress is not False and k == min(samples - 1, 200):
            projected = (time.perf_counter() - started) * samples / (k + 1)
            if progress or projected > PROGRESS_AFTER:
                from tqdm import tqdm

                bar = tqdm(total=samples, initial=k + 1, desc=label or model.name, unit="step", leave=False)
    # the state the flight ended in (at the scenario's end, or just past the event that ended it)
    y[:] = sensors.sample(t_now, y_true) if sensors is not None else y_true
    recorder.add(np.array([t_now]), x[None], u[None], y[None])
    if bar is not None:
        bar.close()
    ended[np.isnan(ended)] = t_now
    return Result(
        model.name, *recorder.arrays(),
        model.state_names, model.input_names, model.output_names, plant.params.copy(), reason, ended,
    )  # fmt: skip


def start_recording(recorder: Recorder | None, plant: Plant, start: FlightStart) -> Recorder:
    """``recorder`` (a new one keeping every sample when None), started for this flight's samples:
    one every ``record_every`` control steps and the final state."""
    recorder = Recorder() if recorder is None else recorder
    model = plant.model
    records = (start.samples - 1) // start.record_every + 2
    recorder.start(model.state_names, model.input_names, model.output_names, plant.n, records)
    return recorder


def _check_battery(battery: Battery, check: int, rate: float, x: np.ndarray, y_true: np.ndarray,
                   stopped: np.ndarray, below: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The cut-off check ``check`` (at ``t = check / rate``) of the vehicles still flying: their timers
    ``below`` updated in place, and (n,) masks of the vehicles that cut off now and of those among
    them whose ``soc`` reached 0. The C loop (``templates/c/sim_control.c.j2``) does the same."""
    flying = ~stopped
    low = y_true[:, battery.v_batt] < battery.v_cutoff
    below[flying & ~low] = -1
    below[flying & low & (below < 0)] = check
    due = flying & low & ((check - below) / rate >= battery.t_cutoff)
    empty = flying & (x[:, battery.soc] <= 0.0) if battery.soc is not None else np.zeros_like(stopped)
    return due | empty, empty


def cutoff_reason(check: int, since: int, rate: float, voltage: float, cutoff: float, empty: bool) -> str:
    """The end of a flight at a battery cut-off, in words (both loops say it with this function).

    Parameters
    ----------
    check : the check at which the vehicle cut off (at ``t = check / rate``).
    since : the check since which its ``V_batt`` had been below ``V_cutoff`` (-1: it was not).
    rate : the controller's rate (Hz).
    voltage : its ``V_batt`` at the cut-off (V).
    cutoff : its ``V_cutoff`` (V).
    empty : its state of charge reached 0 (the timer aside).
    """
    t = check / rate
    if empty:
        return f"battery empty: soc reached 0 at t = {t:g} s (V_batt {voltage:.4f} V)"
    return (
        f"battery cut-off: V_batt below V_cutoff {cutoff:.4f} V since t = {since / rate:g} s, "
        f"for {(check - since) / rate:g} s ({voltage:.4f} V at t = {t:g} s)"
    )


def _cutoff(plant: Plant) -> Battery | None:
    """What the cut-off check reads, for models with a battery (the output ``V_batt``)."""
    model = plant.model
    if "V_batt" not in model.output_names:
        return None
    soc = model.index("soc") if "soc" in model.state_names else None
    return Battery(model.output_names.index("V_batt"), plant.param("V_cutoff"), plant.param("t_cutoff"), soc)
