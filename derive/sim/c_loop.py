"""The closed loop in C: the loop of :mod:`derive.sim.python_loop`, compiled, for the built-in controllers.

The Python loop spends nearly all of a step in Python and numpy (the controller, the sensors),
not in the compiled plant. For the built-in controllers (:class:`~derive.sim.cascaded_pid.CascadedPID`,
:class:`~derive.sim.lqr.LQR`, :class:`~derive.sim.control.OpenLoop` with constant commands) the
whole loop runs here in C instead (``templates/c/sim_control.c.j2``, compiled into the model's
simulation library, :mod:`derive.sim.library`), in blocks of control steps;
``simulate(..., engine="auto")`` picks it when it applies (:func:`derive.sim.engines.takes`). Per block, Python
prepares what does not depend on the trajectory, with the same calls and random numbers as the
Python loop:

* the sensors' samples (:meth:`derive.sim.sensors.SensorBank.plan`: which channel refreshes at
  which step, its bias and its white noise); the reading is ``(y + bias) + noise``, as ``sample``
  rounds it;
* the wind at every plant step (:meth:`derive.sim.wind.WindProfile.update_many`); the built-in
  profiles ignore the position, so they can be evaluated ahead;
* the reference at every control step, for the signals only Python can evaluate (a callable of
  one's own, or a reference that is not a :class:`~derive.sim.references.Setpoints`). The built-in
  signals of a Setpoints are handed over once, as their segment tables
  (:func:`derive.sim.references.segments_of`), and the C evaluates them at ``t = step / rate`` with
  the formula of :meth:`~derive.sim.references.Segments.at`, as the Python loop's call does.

The C then does what the Python loop does, in its order: readings from the outputs at
the end of the previous interval, the controller, the command limits, motors off past a battery
cut-off, the rotor failures (the driver's ``sim_fail``, from :func:`derive.sim.events.event_layout`),
the record, the plant steps with the wind, the finite check, the cut-off check (each vehicle's timer
of its time below ``V_cutoff``, and its state of charge: the rule :mod:`derive.sim.flight` states). The controllers are the generated ones (:mod:`derive.controllers`):
the C loop links their C, the Python loop calls their numpy module, both printed from one kernel,
so the two compute the same operations in the same order (compiled without contraction,
:data:`derive.sim.library.CFLAGS`). The results equal the Python loop's bit for bit where numpy
itself computes as the C library does; they can differ in the last bits where it does not: numpy
computes ``sin``, ``cos``, ``arctan2`` and ``arcsin`` with its own SIMD code on some CPUs (the
heading, the Euler angles of the quaternion, the position loop); with that code disabled
(``NPY_DISABLE_CPU_FEATURES``) numpy uses the C library and the results are identical again.

Gains, limits, hover commands and the other parameters come from the controller after its
``reset`` (Python decides them once, as for the Python loop); which signal a controller's input
is (a state, a sensor's reading, a reference) is fixed per model in the template's context
(:func:`derive.sim.loop_layout.template_context`), with the layouts of the arrays handed over.
"""

from __future__ import annotations

import concurrent.futures
import ctypes
import itertools
import os
import time
from collections.abc import Callable, Mapping, Sequence
from functools import cache

import numpy as np

from derive.sim import references, sensor_bank
from derive.sim import sensors as sensors_module
from derive.sim import wind as wind_module
from derive.sim.cascaded_pid import CascadedPID
from derive.sim.control import OpenLoop
from derive.sim.flight import PROGRESS_AFTER, cutoff_reason, start_flight, start_recording
from derive.sim.library import library
from derive.sim.loop_layout import CONTROLLERS, FLIGHT, REFERENCE_AXES, STATUS, inputs, layouts, pack
from derive.sim.lqr import LQR
from derive.sim.plant import Plant
from derive.sim.record import Recorder
from derive.sim.result import Result, diverged_reason

__all__ = [
    "BLOCK_NUMBERS",
    "BLOCK_STEPS",
    "CONTROLLERS",
    "FLIGHT",
    "MIN_VEHICLES_PER_THREAD",
    "REFERENCE_AXES",
    "STATUS",
    "THREADS_VARIABLE",
    "fly",
    "unsupported",
]

#: Most control steps per block (the progress bar moves between blocks) and most numbers in one
#: block's array of sensor noise (n vehicles x outputs x steps: 16 MiB of float64).
BLOCK_STEPS = 1000
BLOCK_NUMBERS = 2**21
#: The fewest vehicles per thread of a block (a smaller batch flies in one call).
MIN_VEHICLES_PER_THREAD = 64
#: The environment variable that caps the threads of one flight (unset: one per usable core).
THREADS_VARIABLE = "QUADCOPTER_SIM_THREADS"

_CTYPES = {"int": ctypes.c_int, "unsigned": ctypes.c_uint, "double": ctypes.c_double}


class _Flight(ctypes.Structure):
    _fields_ = [(name, ctypes.c_void_p if "*" in ctype else _CTYPES[ctype]) for ctype, name, _ in FLIGHT]


# -- when the C loop applies ----------------------------------------------------------------------


def _fixed_wind(profile: object) -> bool:
    """True for the built-in profiles, which ignore the position (so they can be evaluated ahead)."""
    if type(profile) is wind_module.Sum:
        return all(_fixed_wind(p) for p in profile.profiles)
    return type(profile) in (wind_module.ConstantWind, wind_module.Gust, wind_module.Dryden)


def unsupported(plant: Plant, controller: object, wind: object = None, sensors: object = None) -> str | None:
    """Why the C loop cannot fly this flight, or None when it can."""
    kind = type(controller)
    if plant.backend != "c":
        return f"the plant's backend is {plant.backend!r}; the C loop needs the compiled plant (backend 'c')"
    if kind not in (CascadedPID, LQR, OpenLoop):
        return (
            f"the controller is a {kind.__module__}.{kind.__qualname__}; the C loop flies only "
            "the built-in CascadedPID, LQR and OpenLoop (constant commands)"
        )
    if kind is OpenLoop and callable(controller.commands):
        return "the OpenLoop's commands are a schedule (a callable), which only Python can evaluate"
    if kind in (CascadedPID, LQR) and inputs(plant.model, kind.NAME) is None:
        return f"{plant.model.name} lacks a signal CascadedPID reads"
    if wind is not None and not (_fixed_wind(wind) and len(plant.wind_index) == 3):
        return "the wind is not a built-in profile (or the model has no wind inputs)"
    if sensors is not None and type(sensors) is not sensors_module.SensorBank:
        return "the sensors are not a derive.sim.sensors.SensorBank"
    if sensors is not None and (sensors.n, sensors.output_names) != (plant.n, plant.model.output_names):
        return f"the sensor bank is not for {plant.n} vehicles of {plant.model.name}"
    return None


# -- the controllers' arrays ---------------------------------------------------------------------------


def _controller_arrays(
    controller: object, plant: Plant
) -> tuple[int, np.ndarray, np.ndarray]:
    """(kind, own, state) of a controller after its reset: the arrays of :func:`derive.sim.loop_layout.layouts`."""
    arrays, n, none = layouts(plant.model), plant.n, np.zeros(1)
    if type(controller) is OpenLoop:
        commands = np.broadcast_to(
            np.asarray(controller.commands, dtype=float), (n, len(plant.command_names))
        )
        return CONTROLLERS["open_loop"], pack(arrays["open_loop"], n, {"commands": commands}), none
    if type(controller) is CascadedPID:
        return CONTROLLERS["pid"], np.ascontiguousarray(controller.k), np.ascontiguousarray(controller.z)
    return CONTROLLERS["lqr"], np.ascontiguousarray(controller.k), none


def _write_back(controller: object, state: np.ndarray) -> None:
    """Leave the generated PID's memory as the Python loop leaves it (after the last update)."""
    if type(controller) is CascadedPID:
        controller.z = state.copy()


# -- one block's inputs ---------------------------------------------------------------------------------


def _reference_tables(reference: Callable | None) -> dict[str, np.ndarray]:
    """The segment tables of a Setpoints' built-in signals, as ``sim_fly`` reads them: which axes
    are tabled, each axis's rows, its initial value and the rows concatenated axis after axis."""
    tables: dict[int, references.Segments] = {}
    if type(reference) is references.Setpoints:
        for axis, signal in reference.signals.items():
            table = references.segments_of(signal)
            if table is not None:
                tables[REFERENCE_AXES.index(axis)] = table
    nref = len(REFERENCE_AXES)
    counts = [len(tables[a].times) if a in tables else 0 for a in range(nref)]
    out = {
        "tabled": np.array([a in tables for a in range(nref)], dtype=bool),
        "rows": np.concatenate([[0], np.cumsum(counts)]).astype(np.intc),
        "initial": np.array([tables[a].initial if a in tables else 0.0 for a in range(nref)]),
    }
    for name, field in (("row_t", "times"), ("row_v", "values"), ("row_s", "slopes")):
        out[name] = np.array([v for a in sorted(tables) for v in getattr(tables[a], field)], dtype=float)
    return out


def _reference_block(
    reference: Callable | None, times: np.ndarray, n: int, tabled: np.ndarray
) -> tuple[np.ndarray | None, np.ndarray]:
    """Setpoints (K, n, axes) of the axes not ``tabled`` (None when there are none) and which axes
    are set (K, axes), as ``reference(t)`` gives them."""
    present = np.zeros((len(times), len(REFERENCE_AXES)), dtype=bool)
    if not reference:  # the Python loop's test: no reference, or an empty one
        return None, present
    if type(reference) is references.Setpoints:  # one signal per axis: a table needs no calls
        axes = {REFERENCE_AXES.index(axis): signal for axis, signal in reference.signals.items()}
        present[:, list(axes)] = True
        called = {a: signal for a, signal in axes.items() if not tabled[a]}
        if not called:
            return None, present
        values = np.zeros((len(times), n, len(REFERENCE_AXES)))
        for a, signal in called.items():
            values[:, :, a] = [
                np.broadcast_to(np.asarray(signal(t), dtype=float), (n,)) for t in times.tolist()
            ]
        return values, present
    values = np.zeros((len(times), n, len(REFERENCE_AXES)))
    for k, t in enumerate(times.tolist()):
        for axis, value in reference(t).items():
            if axis in REFERENCE_AXES:
                a = REFERENCE_AXES.index(axis)
                present[k, a] = True
                values[k, :, a] = np.broadcast_to(np.asarray(value, dtype=float), (n,))
    return values, present


def _workers(n: int) -> int:
    """Threads a block of ``n`` vehicles is flown in: one per core this process may use (at most
    :data:`THREADS_VARIABLE` when it is set: a sweep's Dask workers, one per core, fly in one thread
    each), each with at least :data:`MIN_VEHICLES_PER_THREAD` vehicles (fewer are not worth a thread's start)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    limit = os.environ.get(THREADS_VARIABLE, "").strip()
    if limit:
        if not limit.isdigit() or int(limit) < 1:
            raise ValueError(f"{THREADS_VARIABLE}={limit!r}: give a whole number of threads >= 1")
        cores = min(cores, int(limit))
    return max(1, min(cores, n // MIN_VEHICLES_PER_THREAD))


def _in_parallel(sim_fly, n: int, mutable: tuple[np.ndarray, ...]) -> Callable:
    """A block flown by :func:`_workers` threads, each on its own range of vehicles (the C releases
    the GIL). The vehicles do not interact, so each one's arithmetic is the single call's and the
    result is the same whatever the number of threads. A range whose vehicles all ended returns
    early and the others do not: then the block is flown again as one call from the state before
    it (saved), so that the flight ends where the single call ends it."""
    parts = _workers(n)
    bounds = [n * k // parts for k in range(parts + 1)]
    pool = _pool(parts)

    def fly_block(flight: _Flight) -> int:
        saved = [a.copy() for a in mutable]
        calls = []
        for first, last in itertools.pairwise(bounds):
            part = _Flight.from_buffer_copy(flight)
            part.first, part.count = first, last - first
            calls.append(part)
        done = list(pool.map(lambda part: sim_fly(ctypes.byref(part)), calls))
        if any(d < flight.steps for d in done):  # some range ended early: fly the block as one call
            for a, before in zip(mutable, saved):
                a[...] = before
            return sim_fly(ctypes.byref(flight))
        _merge(flight, calls)
        return flight.steps

    return fly_block


@cache
def _pool(threads: int) -> concurrent.futures.ThreadPoolExecutor:
    """The threads blocks are flown in (made on first use, idle between flights)."""
    return concurrent.futures.ThreadPoolExecutor(threads, thread_name_prefix="derive-c-loop")


def _merge(flight: _Flight, parts: list[_Flight]) -> None:
    """The outputs of one call over all vehicles from those of its ranges (each flew the whole block):
    the first divergence (earliest check, then lowest vehicle) and the last cut-off (latest step,
    then its lowest vehicle)."""
    flight.status = STATUS["flying"]
    diverged = [p for p in parts if p.vehicle >= 0]
    first = min(diverged, key=lambda p: (p.diverged_step, p.vehicle), default=None)
    flight.vehicle, flight.diverged_step = (first.vehicle, first.diverged_step) if first else (-1, -1)
    cut = [p for p in parts if p.cutoff_step >= 0]
    last = min(cut, key=lambda p: (-p.cutoff_step, p.cutoff_vehicle), default=None)
    flight.cutoff_step, flight.cutoff_vehicle = (last.cutoff_step, last.cutoff_vehicle) if last else (-1, -1)
    flight.cutoff_voltage, flight.cutoff_empty = (last.cutoff_voltage, last.cutoff_empty) if last else (0.0, 0)


def _pointer(a: np.ndarray | None) -> int | None:
    return None if a is None else a.ctypes.data


# -- the flight -------------------------------------------------------------------------------------------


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
) -> Result:
    """:func:`derive.sim.engines.simulate` on the C loop: the same arguments, the same :class:`Result`.

    Raises
    ------
    ValueError
        When the C loop cannot fly this flight (:func:`unsupported` says why), and for the
        arguments :func:`derive.sim.engines.simulate` rejects.
    """
    why = unsupported(plant, controller, wind, sensors)
    if why is not None:
        raise ValueError(f"derive.sim.c_loop.fly: {why}")
    start = start_flight(plant, x0, controller, duration, record_rate, wind, sensors, seed)
    recorder = start_recording(recorder, plant, start)
    model, n, dt, rate = plant.model, plant.n, plant.dt, controller.rate
    x, u, y_true, cutoff = start.x, start.u, start.y_true, start.cutoff
    substeps, record_every, samples = start.substeps, start.record_every, start.samples
    y = np.zeros_like(y_true)
    kind, own, state = _controller_arrays(controller, plant)

    block = max(1, min(BLOCK_STEPS, BLOCK_NUMBERS // (n * max(model.ny, 1))))
    records = -(-block // record_every) + 1  # the most records one block writes
    x_rec, u_rec, y_rec = (
        np.empty((records, n, model.nx)),
        np.empty((records, n, model.nu)),
        np.empty((records, n, model.ny)),
    )
    ended = np.full(n, np.nan)
    stopped = np.zeros(n, dtype=bool)
    low, high = (np.ascontiguousarray(a, dtype=np.float64) for a in (plant.command_low, plant.command_high))
    below = np.full(n, -1, dtype=np.intc)  # as the Python loop's timers
    v_cutoff, t_cutoff = (
        (None, None) if cutoff is None
        else (np.ascontiguousarray(a, dtype=np.float64) for a in (cutoff.v_cutoff, cutoff.t_cutoff))
    )  # fmt: skip
    covered = None if sensors is None else sensors.covered
    failures = None if plant.failures is None else np.ascontiguousarray(plant.failures, dtype=np.float64)
    tables = _reference_tables(reference)
    arrays = {"x": x, "u": u, "p": plant.params, "y_true": y_true, "y": y, "low": low, "high": high,
              "own": own, "state": state, "stopped": stopped, "ended": ended,
              "below": below, "x_rec": x_rec, "u_rec": u_rec, "y_rec": y_rec, **tables}  # fmt: skip
    flight = _Flight(
        n=n, first=0, count=n, substeps=substeps, record_every=record_every, flags=plant.flags, dt=dt, rate=rate,
        controller=kind, covered=_pointer(covered), failure=_pointer(failures), v_cutoff=_pointer(v_cutoff),
        t_cutoff=_pointer(t_cutoff), **{name: a.ctypes.data for name, a in arrays.items()},
    )  # fmt: skip
    sim_fly = library(model).sim_fly
    sim_fly.argtypes, sim_fly.restype = [ctypes.POINTER(_Flight)], ctypes.c_int
    mutable = (x, u, y_true, y, state, stopped, ended, below)  # what a block changes, besides its records
    fly_block = _in_parallel(sim_fly, n, mutable) if _workers(n) > 1 else lambda f: sim_fly(ctypes.byref(f))

    reason = f"end of the flight at t = {samples / rate:g} s"
    bar, started, k0, planned, status = None, time.perf_counter(), 0, None, STATUS["flying"]
    diverged = False
    if progress:  # asked for: from the start (the automatic one waits for the first block's time)
        from tqdm import tqdm

        bar = tqdm(total=samples, desc=label or model.name, unit="step", leave=False)
    while k0 < samples and status == STATUS["flying"]:
        steps = min(block, samples - k0)
        times = np.arange(k0, k0 + steps) / rate
        if sensors is not None:
            planned = sensors.plan(times)  # contiguous, and held here while the C reads them
            flight.refresh, flight.bias, flight.noise = (a.ctypes.data for a in planned)
        if wind is not None:
            winds = np.ascontiguousarray(
                wind.update_many((times[:, None] + np.arange(substeps) * dt).ravel(), x[:, :3])
            )
            flight.wind = winds.ctypes.data
        values, present = _reference_block(reference, times, n, tables["tabled"])
        flight.reference, flight.referenced = _pointer(values), present.ctypes.data
        first = -(-k0 // record_every)  # the block's first record
        flight.k0, flight.steps, flight.record0 = k0, steps, first
        done = fly_block(flight)
        written = -(-(k0 + done) // record_every) - first
        if written:
            recorder.add(np.arange(first * record_every, (first + written) * record_every, record_every) / rate,
                         x_rec[:written], u_rec[:written], y_rec[:written])  # fmt: skip
        status = flight.status
        if flight.cutoff_step >= 0 and not diverged:  # a stopped vehicle's timer stays as it was at its cut-off
            first = flight.cutoff_vehicle
            reason = cutoff_reason(
                flight.cutoff_step + 1, int(below[first]), rate, flight.cutoff_voltage, float(v_cutoff[first]),
                bool(flight.cutoff_empty),
            )  # fmt: skip
        if flight.vehicle >= 0 and not diverged:  # the first divergence is the flight's reason
            reason, diverged = diverged_reason(flight.vehicle, flight.diverged_step / rate), True
        k0 += done
        if bar is not None:
            bar.update(done)
        elif progress is not False and status == STATUS["flying"] and k0 < samples:
            projected = (time.perf_counter() - started) * samples / k0
            if progress or projected > PROGRESS_AFTER:
                from tqdm import tqdm

                bar = tqdm(total=samples, initial=k0, desc=label or model.name, unit="step", leave=False)
    # the state the flight ended in (at the scenario's end, or just past the event that ended it)
    t_now = k0 / rate
    if sensors is not None:  # the sample at t_now: the block's next row, or a plan of its own
        last = tuple(a[done : done + 1] for a in planned) if done < steps else sensors.plan(np.array([t_now]))
        y[:] = sensor_bank.reading(y, y_true, covered, *(a[0] for a in last))
    else:
        y[:] = y_true
    if bar is not None:
        bar.close()
    recorder.add(np.array([t_now]), x[None], u[None], y[None])
    ended[np.isnan(ended)] = t_now
    _write_back(controller, state)
    return Result(
        model.name, *recorder.arrays(),
        model.state_names, model.input_names, model.output_names, plant.params.copy(), reason, ended,
    )  # fmt: skip
