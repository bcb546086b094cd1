"""What the compiled closed loop's C (``templates/c/sim_control.c.j2``) is rendered from, per model.

The flight struct ``sim_fly`` takes (:data:`FLIGHT`), the numbers the C knows the controllers and
the outcomes by, the signal vector ``s = [x, y]`` the controllers read, each generated controller's
inputs as C expressions of it and of the reference, and the arrays' layouts. :mod:`derive.sim.plant`
renders the loop into a model's library from :func:`template_context`; :mod:`derive.sim.c_loop` packs
the arrays by the same layouts. It reads the controllers' declarations (:mod:`derive.controllers`)
and nothing of the simulation's engines.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from derive.controllers import systems
from derive.controllers.cascade import command_names, is_throttle
from derive.controllers.system import DiscreteSystem, input_source
from derive.model import Model
from derive.sim import references

__all__ = [
    "CONTROLLERS", "FLIGHT", "REFERENCE_AXES", "STATUS", "controller", "inputs", "layouts", "offsets", "pack",
    "template_context",
]  # fmt: skip

#: The controllers the C loop flies, by the number it knows them by.
CONTROLLERS = {"open_loop": 0, "pid": 1, "lqr": 2}
#: The reference axes the controllers read, in the order of the reference arrays.
REFERENCE_AXES = references.AXES
#: Outcome of a block: flown through, or every vehicle ended (its state stopped being finite, or its
#: battery cut off): the last with a divergence in the block, or without.
STATUS = {"flying": 0, "diverged": 1, "stopped": 2}
#: The argument of ``sim_fly``: (C type, name, meaning); the template declares the struct from it.
FLIGHT = (
    ("int", "n", "vehicles (the stride of every per-vehicle array)"),
    ("int", "first", "the first vehicle this call flies"),
    ("int", "count", "the vehicles this call flies, first .. first + count - 1 (calls on disjoint ranges may run at once)"),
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
    ("const double *", "failure", "(n, NROTORS) when each rotor fails (s; inf: never); NULL: no rotor fails"),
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
    ("int", "status", "out: FLY_FLYING, FLY_DIVERGED, FLY_STOPPED (every vehicle of the range ended)"),
    ("int", "vehicle", "out: the first vehicle whose state stopped being finite in this block (-1: none)"),
    ("int", "diverged_step", "out: the check (control step + 1) at which it did"),
    ("int", "cutoff_step", "out: the last step of the block at which batteries cut off (-1: none)"),
    ("int", "cutoff_vehicle", "out: the first vehicle that cut off at it"),
    ("double", "cutoff_voltage", "out: its V_batt then"),
    ("int", "cutoff_empty", "out: 1 when its soc reached 0, 0 when its V_batt stayed low for t_cutoff"),
)
# -- the model's side: which signal is which, and the array layouts ----------------------------------


def _signal_sources(model: Model) -> dict[str, int]:
    """Signal name -> index into the C's signal vector ``[x, y]``, with the precedence of the signals
    of :func:`derive.sim.engines.simulate`: the states, then the outputs (a reading replaces a state of
    the same name)."""
    sources = {name: i for i, name in enumerate(model.state_names)}
    sources |= {name: model.nx + j for j, name in enumerate(model.output_names)}
    return sources


def inputs(model: Model, name: str) -> list[str] | None:
    """The generated controller ``name``'s inputs w as C expressions of the loop's signal vector
    ``s``, the reference ``ref`` and its flags ``has`` (None when the model has no such controller:
    the Python loop says why)."""
    try:
        system = controller(model, name)
    except ValueError:
        return None
    sources = _signal_sources(model)
    out = []
    for entry in system.names("w"):
        kind, key = input_source(entry)
        if kind == "flag":
            out.append(f"(has[REF_{key.upper()}] ? 1.0 : 0.0)")
        elif kind == "reference":
            out.append(f"ref[REF_{key.upper()}]")
        else:
            out.append(f"s[{sources[key]}]")
    return out


def _sizes(model: Model, name: str) -> tuple[int, int]:
    """(NK, NZ) of the generated controller ``name`` (1 for what it does not have: no zero-length arrays)."""
    try:
        system = controller(model, name)
    except ValueError:
        return 1, 1
    return len(system.params), max(len(system.states), 1)


def layouts(model: Model) -> dict[str, list[tuple[str, int]]]:
    """Each controller's arrays per vehicle: (name, size) in order."""
    ncmd = len(command_names(model))
    (pid_k, pid_z), (lqr_k, _) = _sizes(model, "pid"), _sizes(model, "lqr")
    return {
        "open_loop": [("commands", ncmd)],
        "pid": [("k", pid_k)],
        "pid_state": [("z", pid_z)],
        "lqr": [("k", lqr_k)],
    }


#: The C's macro prefix of each layout (OL_COMMANDS, CP_K, CPS_Z, LQ_K).
_PREFIXES = {"open_loop": "OL", "pid": "CP", "pid_state": "CPS", "lqr": "LQ"}


def offsets(layout: list[tuple[str, int]]) -> tuple[dict[str, int], int]:
    """Each entry's offset in a row of ``layout``, and the row's size."""
    where, at = {}, 0
    for name, size in layout:
        where[name] = at
        at += size
    return where, at


def template_context(model: Model) -> dict:
    """What ``templates/c/sim_control.c.j2`` needs beyond the driver's context, as plain data: the
    model's commands and wind inputs, which signal each generated controller reads (:func:`inputs`),
    the arrays' layouts and the C's names for the numbers above."""
    arrays = layouts(model)
    return {
        "ncmd": len(command_names(model)),
        "nrotors": model.nrotors,
        "nref": len(REFERENCE_AXES),
        "reference_axes": {axis: k for k, axis in enumerate(REFERENCE_AXES)},
        "command_inputs": [model.input_index(name) for name in command_names(model)],
        "wind_inputs": [
            model.input_index(w) for w in ("wind_X", "wind_Y", "wind_Z") if w in model.input_names
        ],
        "throttle": is_throttle(command_names(model)),
        "pid": inputs(model, "pid"),
        "lqr": inputs(model, "lqr"),
        "layouts": [
            {
                "prefix": _PREFIXES[kind],
                "size": offsets(layout)[1],
                "fields": [[name.upper(), at] for name, at in offsets(layout)[0].items()],
            }
            for kind, layout in arrays.items()
        ],
        "v_batt_output": model.output_names.index("V_batt") if "V_batt" in model.output_names else None,
        "soc_state": model.index("soc") if "soc" in model.state_names else None,
        "controllers": CONTROLLERS,
        "status": STATUS,
        "flight": [{"ctype": ctype, "name": name, "doc": doc} for ctype, name, doc in FLIGHT],
    }


def pack(layout: list[tuple[str, int]], n: int, values: Mapping[str, object]) -> np.ndarray:
    """Rows (n, size) of ``layout`` from ``values``: a scalar or a (width,) row for every vehicle, an
    (n,) column of entries of width 1, or (n, ...) arrays of ``width`` numbers per vehicle."""
    where, size = offsets(layout)
    out = np.zeros((n, size))
    for name, width in layout:
        value = np.asarray(values[name], dtype=float)
        if value.ndim == 1 and width == 1:
            value = value[:, None]
        elif value.ndim > 1:
            value = value.reshape(value.shape[0], width)
        out[:, where[name] : where[name] + width] = value
    return out


def controller(model: Model, name: str) -> DiscreteSystem:
    """The generated controller ``name`` of ``model``; ValueError when the model has none by that name."""
    found = [system for system in systems(model) if system.name == name]
    if not found:
        raise ValueError(f"{model.name} has no generated controller {name!r}")
    return found[0]
