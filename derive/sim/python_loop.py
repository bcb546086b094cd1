"""The closed loop in Python: plant, sensors, wind and a controller, each at its own rate.

Time runs on the plant's fixed step ``dt``. The controller runs every ``1 / controller.rate``
seconds (a whole number of plant steps) and its command is held until its next sample (zero-order
hold). At each control instant ``t_k``:

1. the outputs ``y(t_k)`` (the generated ``h``, at the state and the inputs held up to ``t_k``)
   go through the sensors (noise, bias, each sensor's own rate, sample and hold);
2. the controller reads them, with the states by name, and returns the commands;
3. the commands are clipped to the plant's limits (rotor-speed saturation, duty cycles in [0, 1]),
   the motors are off past a battery cut-off, a failed rotor's input and states are 0 from its
   failure time on (:func:`derive.sim.events.apply_failures`), the wind profile fills the wind
   inputs at every plant step, and the compiled plant advances to ``t_{k+1}`` in one call, with the
   ground and the angle wrapping applied after every step.

Each vehicle ends alone: at a battery cut-off (the rule of :mod:`derive.sim.flight`, which this
loop and the C loop share) or when its state stops being finite (its record is not finite from
there on); the others fly on. The flight ends at the scenario's duration or when every vehicle has
ended; :attr:`Result.reason` says why (a divergence first, else the last cut-off), and
:attr:`Result.ended` when each vehicle ended.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from derive.model import Model
from derive.sim.events import apply_failures, rotor_stops
from derive.sim.flight import PROGRESS_AFTER, check_battery, cutoff_reason, start_flight, start_recording
from derive.sim.plant import Plant
from derive.sim.record import Recorder
from derive.sim.result import Result, diverged_reason, euler_from_quaternion

__all__ = ["fly"]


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


def fly(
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
    recorder: Recorder | None = None,
    estimator=None,
) -> Result:
    """The Python loop (the module docstring) of :func:`derive.sim.engines.simulate`'s arguments;
    with an ``estimator`` (:class:`derive.sim.estimator.Estimator`) the controller reads its estimate."""
    start = start_flight(plant, x0, controller, duration, record_rate, wind, sensors, seed)
    recorder = start_recording(recorder, plant, start)
    model, n, dt = plant.model, plant.n, plant.dt
    x, u, y_true = start.x, start.u, start.y_true
    substeps, record_every, samples, commands, cutoff = (
        start.substeps, start.record_every, start.samples, plant.command_index, start.cutoff
    )
    y = np.zeros_like(y_true)
    if estimator is not None:
        estimator.start(x, plant.params)
    signals = _Signals(model, x if estimator is None else estimator.x, y)
    wind_steps = np.zeros((substeps, n, model.nu)) if wind is not None else None

    ended = np.full(n, np.nan)
    stopped = np.zeros(n, dtype=bool)
    below = np.full(n, -1, dtype=np.intc)  # the check since which V_batt < V_cutoff (-1: not below)
    low, high = plant.command_low, plant.command_high
    failures = plant.failures
    stops = rotor_stops(model) if failures is not None else ()
    held = np.empty((n, len(commands)))
    advance = plant.bind(x, wind_steps if wind is not None else u, y_true, substeps)
    reason = f"end of the flight at t = {samples / controller.rate:g} s"
    bar, started, t_now, diverged = None, time.perf_counter(), 0.0, False
    for k in range(samples):
        t = k / controller.rate
        y[:] = sensors.sample(t, y_true) if sensors is not None else y_true
        if estimator is not None:  # the period just flown with the commands held, then the readings due
            if k:
                estimator.predict(u)
            estimator.update(k, y, u)
        signals.refresh()
        command = controller.update(t, signals, reference(t) if reference else {})
        np.minimum(command, high, out=held)
        np.maximum(held, low, out=held)
        u[:, commands] = held
        if cutoff is not None and stopped.any():  # past its battery's cut-off a vehicle's motors are off
            u[np.ix_(stopped, commands)] = 0.0
        if failures is not None:  # a failed rotor stops: the fault is between the controller and the plant
            apply_failures(stops, failures, t, x, u)
        if wind is not None:
            for s in range(substeps):
                wind_steps[s] = u
                wind_steps[s][:, plant.wind_index] = wind.update(t + s * dt, x[:, :3])
            u[:, plant.wind_index] = wind_steps[0][:, plant.wind_index]  # recorded: the wind at t
        if k % record_every == 0:
            recorder.add(np.array([t]), x[None], u[None], y[None])
            if estimator is not None:
                estimator.record(t, x)
        t_now = (k + 1) / controller.rate
        if advance():  # a vehicle whose state stopped being finite ends there; the others fly on
            bad = ~np.all(np.isfinite(x), axis=1) & np.isnan(ended)
            if bad.any() and not diverged:
                reason = diverged_reason(int(np.flatnonzero(bad)[0]), t_now)
            diverged = diverged or bool(bad.any())
            ended[bad] = t_now
        if cutoff is not None:
            cut, empty = check_battery(cutoff, k + 1, controller.rate, x, y_true, stopped, below)
            if cut.any():
                ended[cut] = t_now
                stopped |= cut
                first = int(np.flatnonzero(cut)[0])
                if not diverged:  # a divergence is what the flight's reason tells first
                    reason = cutoff_reason(
                        k + 1, int(below[first]), controller.rate, float(y_true[first, cutoff.v_batt]),
                        float(cutoff.v_cutoff[first]), bool(empty[first]),
                    )  # fmt: skip
        if not np.isnan(ended).any():  # every vehicle ended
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
    if estimator is not None:
        estimator.predict(u)
        estimator.record(t_now, x)
    if bar is not None:
        bar.close()
    ended[np.isnan(ended)] = t_now
    return Result(
        model.name, *recorder.arrays(),
        model.state_names, model.input_names, model.output_names, plant.params.copy(), reason, ended,
        estimator.estimates() if estimator is not None else None,
    )  # fmt: skip


