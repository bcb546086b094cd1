"""The closed loop of :func:`derive.sim.run.simulate` in C, for the built-in controllers.

:func:`simulate` spends nearly all of a step in Python and numpy (the controller, the sensors),
not in the compiled plant. For the controllers of :mod:`derive.sim.control` (:class:`CascadedPID`,
:class:`LQR`, :class:`OpenLoop` with constant commands) the whole loop runs here in C instead
(``templates/c/sim_control.c.j2``, compiled into the plant's library), in blocks of control steps;
``simulate(..., engine="auto")`` picks it when it applies (:func:`takes`). Per block, Python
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

The C then does what the loop of :func:`simulate` does, in its order: readings from the outputs at
the end of the previous interval, the controller, the command limits, motors off past a battery
cut-off, the record, the plant steps with the wind, the finite check, the cut-off check (each
vehicle's timer of its time below ``V_cutoff``, and its state of charge: the rule
:mod:`derive.sim.run` states). The controllers are the generated ones (:mod:`derive.controllers`):
the C loop links their C, the Python loop calls their numpy module, both printed from one kernel,
so the two compute the same operations in the same order (compiled without contraction,
:data:`derive.sim.plant.CFLAGS`). The results equal the Python loop's bit for bit where numpy
itself computes as the C library does; they can differ in the last bits where it does not: numpy
computes ``sin``, ``cos``, ``arctan2`` and ``arcsin`` with its own SIMD code on some CPUs (the
heading, the Euler angles of the quaternion, the position loop); with that code disabled
(``NPY_DISABLE_CPU_FEATURES``) numpy uses the C library and the results are identical again.

Gains, limits, hover commands and the other parameters come from the controller after its
``reset`` (Python decides them once, as for the Python loop); which signal a controller's input
is (a state, a sensor's reading, a reference) is fixed per model in the template's context
(:func:`template_context`), with the layouts of the arrays handed over.
"""

from __future__ import annotations

import ctypes
import time
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from derive.model import Model
from derive.sim import control, references
from derive.sim import sensors as sensors_module
from derive.sim import wind as wind_module
from derive.sim.control import LQR, CascadedPID, OpenLoop
from derive.sim.plant import Plant, _library, command_names
from derive.sim.record import Recorder
from derive.sim.result import Result, diverged_reason
from derive.sim.run import PROGRESS_AFTER, cutoff_reason, start_flight, start_recording

__all__ = [
    "BLOCK_NUMBERS",
    "BLOCK_STEPS",
    "CONTROLLERS",
    "ENGINES",
    "FLIGHT",
    "REFERENCE_AXES",
    "STATUS",
    "fly",
    "takes",
    "template_context",
    "unsupported",
]

#: ``simulate(engine=...)``: ``"auto"`` (the C loop when it applies), ``"python"``, ``"c"``.
ENGINES = ("auto", "python", "c")
#: The controllers the C loop flies, by the number it knows them by.
CONTROLLERS = {"open_loop": 0, "pid": 1, "lqr": 2}
#: The reference axes the controllers read, in the order of the reference arrays.
REFERENCE_AXES = references.AXES
#: Outcome of a block: flown through, a state stopped being finite, every battery cut off.
STATUS = {"flying": 0, "diverged": 1, "stopped": 2}
#: Most control steps per block (the progress bar moves between blocks) and most numbers in one
#: block's array of sensor noise (n vehicles x outputs x steps: 16 MiB of float64).
BLOCK_STEPS = 1000
BLOCK_NUMBERS = 2**21

#: The argument of ``sim_fly``: (C type, name, meaning); the template declares the struct from it.
FLIGHT = (
    ("int", "n", "vehicles"),
    ("int", "k0", "control steps flown before this block"),
    ("int", "steps", "control steps in this block"),
    ("int", "substeps", "plant steps per control step"),
    ("int", "record_every", "control steps per record"),
    ("int", "record0", "the record (numbered from the flight's start) in the first row of x_rec"),
    ("unsigned", "flags", "the plant's events (sim_advance)"),
    ("double", "dt", "plant step (s)"),
    ("double", "rate", "controller rate (Hz)"),
    ("double *", "x", "(n, NX) states, advanced in place"),
    ("double *", "u", "(n, NU) inputs of the step (wind columns: the wind at its start, recorded)"),
    ("const double *", "p", "(n, NP) parameters"),
    ("double *", "y_true", "(n, NY) outputs h at the end of the last interval"),
    ("double *", "y", "(n, NY) readings: held between a sensor's samples"),
    ("const unsigned char *", "covered", "(NY,) channels a sensor reads; NULL: ideal sensors"),
    ("const unsigned char *", "refresh", "(steps, NY) channel j takes a sample at step k"),
    ("const double *", "bias", "(steps, n, NY) the sample's bias"),
    ("const double *", "noise", "(steps, n, NY) the sample's white noise"),
    ("const double *", "wind", "(steps * substeps, n, 3) wind (m/s, NED) per plant step; NULL: still air"),
    ("const double *", "low", "(n, NCMD) command limits"),
    ("const double *", "high", "(n, NCMD)"),
    ("int", "controller", "FLY_OPEN_LOOP, FLY_PID or FLY_LQR"),
    ("const double *", "own", "(n, OL_SIZE | CP_SIZE | LQ_SIZE) each vehicle's commands or controller parameters k"),
    ("double *", "state", "(n, CPS_SIZE) the cascaded PID's memory z, updated in place"),
    ("const double *", "reference", "(steps, n, NREF) setpoints of the axes not tabled; NULL: none"),
    ("const unsigned char *", "referenced", "(steps, NREF) the reference has axis a at step k"),
    ("const unsigned char *", "tabled", "(NREF,) axis a is a segment table, evaluated in C"),
    ("const int *", "rows", "(NREF + 1,) axis a's table: rows rows[a] to rows[a + 1] - 1 of row_*"),
    ("const double *", "initial", "(NREF,) a table's value before its first row"),
    ("const double *", "row_t", "the tables' rows, axis after axis: the breakpoint times (s)"),
    ("const double *", "row_v", "the values at the breakpoints"),
    ("const double *", "row_s", "the slopes from the breakpoints on (per s)"),
    ("const double *", "v_cutoff", "(n,) battery cut-off voltages; NULL: no battery"),
    ("const double *", "t_cutoff", "(n,) time V_batt must stay below v_cutoff before the cut-off (s)"),
    ("int *", "below", "(n,) the check (control step + 1) since which V_batt < v_cutoff; -1: not below"),
    ("unsigned char *", "stopped", "(n,) motors off past the cut-off"),
    ("double *", "ended", "(n,) time of each vehicle's cut-off"),
    ("double *", "x_rec", "(records of the block, n, NX) recorded states"),
    ("double *", "u_rec", "(records of the block, n, NU) recorded inputs"),
    ("double *", "y_rec", "(records of the block, n, NY) recorded readings"),
    ("int", "status", "out: FLY_FLYING, FLY_DIVERGED, FLY_STOPPED"),
    ("int", "vehicle", "out: the first vehicle whose state stopped being finite"),
    ("int", "cutoff_step", "out: the last step of the block at which batteries cut off (-1: none)"),
    ("int", "cutoff_vehicle", "out: the first vehicle that cut off at it"),
    ("double", "cutoff_voltage", "out: its V_batt then"),
    ("int", "cutoff_empty", "out: 1 when its soc reached 0, 0 when its V_batt stayed low for t_cutoff"),
)
_CTYPES = {"int": ctypes.c_int, "unsigned": ctypes.c_uint, "double": ctypes.c_double}


class _Flight(ctypes.Structure):
    _fields_ = [(name, ctypes.c_void_p if "*" in ctype else _CTYPES[ctype]) for ctype, name, _ in FLIGHT]


# -- the model's side: which signal is which, and the array layouts ----------------------------------


def _signal_sources(model: Model) -> dict[str, int]:
    """Signal name -> index into the C's signal vector ``[x, y]``, with the precedence of the signals
    of :func:`derive.sim.run.simulate`: the states, then the outputs (a reading replaces a state of
    the same name)."""
    sources = {name: i for i, name in enumerate(model.state_names)}
    sources |= {name: model.nx + j for j, name in enumerate(model.output_names)}
    return sources


def _inputs(model: Model, name: str) -> list[str] | None:
    """The generated controller ``name``'s inputs w as C expressions of the loop's signal vector
    ``s``, the reference ``ref`` and its flags ``has`` (None when the model has no such controller:
    the Python loop says why)."""
    try:
        system = control.generated_controller(model, name)
    except ValueError:
        return None
    sources = _signal_sources(model)
    out = []
    for entry in system.names("w"):
        if entry.startswith("has_"):
            out.append(f"(has[REF_{entry[4:].upper()}] ? 1.0 : 0.0)")
        elif entry.endswith("_ref"):
            out.append(f"ref[REF_{entry[:-4].upper()}]")
        else:
            out.append(f"s[{sources[entry]}]")
    return out


def _sizes(model: Model, name: str) -> tuple[int, int]:
    """(NK, NZ) of the generated controller ``name`` (1 for what it does not have: no zero-length arrays)."""
    try:
        system = control.generated_controller(model, name)
    except ValueError:
        return 1, 1
    return len(system.params), max(len(system.states), 1)


def _layouts(model: Model) -> dict[str, list[tuple[str, int]]]:
    """Each controller's arrays per vehicle: (name, size) in order."""
    ncmd = len(command_names(model))
    (pid_k, pid_z), (lqr_k, _) = _sizes(model, CascadedPID.NAME), _sizes(model, LQR.NAME)
    return {
        "open_loop": [("commands", ncmd)],
        "pid": [("k", pid_k)],
        "pid_state": [("z", pid_z)],
        "lqr": [("k", lqr_k)],
    }


#: The C's macro prefix of each layout (OL_COMMANDS, CP_K, CPS_Z, LQ_K).
_PREFIXES = {"open_loop": "OL", "pid": "CP", "pid_state": "CPS", "lqr": "LQ"}


def _offsets(layout: list[tuple[str, int]]) -> tuple[dict[str, int], int]:
    offsets, at = {}, 0
    for name, size in layout:
        offsets[name] = at
        at += size
    return offsets, at


def template_context(model: Model) -> dict:
    """What ``templates/c/sim_control.c.j2`` needs beyond the driver's context, as plain data: the
    model's commands and wind inputs, which signal each generated controller reads (:func:`_inputs`),
    the arrays' layouts and the C's names for the numbers above."""
    layouts = _layouts(model)
    return {
        "ncmd": len(command_names(model)),
        "nrotors": model.nrotors,
        "nref": len(REFERENCE_AXES),
        "reference_axes": {axis: k for k, axis in enumerate(REFERENCE_AXES)},
        "command_inputs": [model.input_index(name) for name in command_names(model)],
        "wind_inputs": [
            model.input_index(w) for w in ("wind_X", "wind_Y", "wind_Z") if w in model.input_names
        ],
        "throttle": control._is_throttle(command_names(model)),
        "pid": _inputs(model, CascadedPID.NAME),
        "lqr": _inputs(model, LQR.NAME),
        "layouts": [
            {
                "prefix": _PREFIXES[kind],
                "size": _offsets(layout)[1],
                "fields": [[name.upper(), at] for name, at in _offsets(layout)[0].items()],
            }
            for kind, layout in layouts.items()
        ],
        "v_batt_output": model.output_names.index("V_batt") if "V_batt" in model.output_names else None,
        "soc_state": model.index("soc") if "soc" in model.state_names else None,
        "controllers": CONTROLLERS,
        "status": STATUS,
        "flight": [{"ctype": ctype, "name": name, "doc": doc} for ctype, name, doc in FLIGHT],
    }


def _pack(layout: list[tuple[str, int]], n: int, values: Mapping[str, object]) -> np.ndarray:
    """Rows (n, size) of ``layout`` from ``values``: a scalar or a (width,) row for every vehicle, an
    (n,) column of entries of width 1, or (n, ...) arrays of ``width`` numbers per vehicle."""
    offsets, size = _offsets(layout)
    out = np.zeros((n, size))
    for name, width in layout:
        value = np.asarray(values[name], dtype=float)
        if value.ndim == 1 and width == 1:
            value = value[:, None]
        elif value.ndim > 1:
            value = value.reshape(value.shape[0], width)
        out[:, offsets[name] : offsets[name] + width] = value
    return out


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
            "derive.sim.control's CascadedPID, LQR and OpenLoop (constant commands)"
        )
    if kind is OpenLoop and callable(controller.commands):
        return "the OpenLoop's commands are a schedule (a callable), which only Python can evaluate"
    if kind in (CascadedPID, LQR) and _inputs(plant.model, kind.NAME) is None:
        return f"{plant.model.name} lacks a signal CascadedPID reads"
    if wind is not None and not (_fixed_wind(wind) and len(plant.wind_index) == 3):
        return "the wind is not a built-in profile (or the model has no wind inputs)"
    if sensors is not None and type(sensors) is not sensors_module.SensorBank:
        return "the sensors are not a derive.sim.sensors.SensorBank"
    if sensors is not None and (sensors.n, sensors.output_names) != (plant.n, plant.model.output_names):
        return f"the sensor bank is not for {plant.n} vehicles of {plant.model.name}"
    return None


def takes(engine: str, plant: Plant, controller: object, wind: object = None, sensors: object = None) -> bool:
    """Whether ``simulate(engine=engine)`` runs on the C loop.

    Raises
    ------
    ValueError
        For an unknown engine, or ``engine="c"`` with a flight the C loop cannot fly (the message
        says why).
    """
    if engine not in ENGINES:
        raise ValueError(f"engine: {engine!r} is not one of {', '.join(map(repr, ENGINES))}")
    if engine == "python":
        return False
    why = unsupported(plant, controller, wind, sensors)
    if why is not None and engine == "c":
        raise ValueError(f"engine='c': {why}; use engine='python' (or 'auto', which falls back to it)")
    return why is None


# -- the controllers' arrays ---------------------------------------------------------------------------


def _controller_arrays(
    controller: object, plant: Plant
) -> tuple[int, np.ndarray, np.ndarray]:
    """(kind, own, state) of a controller after its reset: the arrays of :func:`_layouts`."""
    layouts, n, none = _layouts(plant.model), plant.n, np.zeros(1)
    if type(controller) is OpenLoop:
        commands = np.broadcast_to(
            np.asarray(controller.commands, dtype=float), (n, len(plant.command_names))
        )
        return CONTROLLERS["open_loop"], _pack(layouts["open_loop"], n, {"commands": commands}), none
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


def _reading(y: np.ndarray, y_true: np.ndarray, covered: np.ndarray, plan: tuple) -> np.ndarray:
    """The readings of one planned sample: ``SensorBank.sample``'s arithmetic on the held values ``y``."""
    refresh, bias, noise = (a[0] for a in plan)
    out = y.copy()
    out[:, refresh] = (y_true[:, refresh] + bias[:, refresh]) + noise[:, refresh]
    out[:, ~covered] = y_true[:, ~covered]
    return out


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
    """:func:`derive.sim.run.simulate` on the C loop: the same arguments, the same :class:`Result`.

    Raises
    ------
    ValueError
        When the C loop cannot fly this flight (:func:`unsupported` says why), and for the
        arguments :func:`simulate` rejects.
    """
    why = unsupported(plant, controller, wind, sensors)
    if why is not None:
        raise ValueError(f"derive.sim.fast.fly: {why}")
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
    tables = _reference_tables(reference)
    arrays = {"x": x, "u": u, "p": plant.params, "y_true": y_true, "y": y, "low": low, "high": high,
              "own": own, "state": state, "stopped": stopped, "ended": ended,
              "below": below, "x_rec": x_rec, "u_rec": u_rec, "y_rec": y_rec, **tables}  # fmt: skip
    flight = _Flight(
        n=n, substeps=substeps, record_every=record_every, flags=plant.flags, dt=dt, rate=rate,
        controller=kind, covered=_pointer(covered), v_cutoff=_pointer(v_cutoff),
        t_cutoff=_pointer(t_cutoff), **{name: a.ctypes.data for name, a in arrays.items()},
    )  # fmt: skip
    sim_fly = _library(model).sim_fly
    sim_fly.argtypes, sim_fly.restype = [ctypes.POINTER(_Flight)], ctypes.c_int

    reason = f"end of the flight at t = {samples / rate:g} s"
    bar, started, k0, planned, status = None, time.perf_counter(), 0, None, STATUS["flying"]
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
        done = sim_fly(ctypes.byref(flight))
        written = -(-(k0 + done) // record_every) - first
        if written:
            recorder.add(np.arange(first * record_every, (first + written) * record_every, record_every) / rate,
                         x_rec[:written], u_rec[:written], y_rec[:written])  # fmt: skip
        status = flight.status
        if flight.cutoff_step >= 0:  # a stopped vehicle's timer stays as it was at its cut-off
            first = flight.cutoff_vehicle
            reason = cutoff_reason(
                flight.cutoff_step + 1, int(below[first]), rate, flight.cutoff_voltage, float(v_cutoff[first]),
                bool(flight.cutoff_empty),
            )  # fmt: skip
        k0 += done
        if status == STATUS["diverged"]:
            reason = diverged_reason(flight.vehicle, k0 / rate)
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
        y[:] = _reading(y, y_true, covered, last)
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
