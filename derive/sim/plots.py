"""Figures of a simulated flight: states, 3-D trajectory, rotor speeds and battery, as PNG files.

:func:`figures` draws one vehicle of a :class:`~derive.sim.result.Result` into

* ``<stem>_states.png``: one panel per group of states (position, attitude in degrees, the
  quaternion and the ZYX Euler angles computed from it for quaternion models, velocity, angular
  rates, and any other state except the rotor speeds and the state of charge);
* ``<stem>_trajectory.png``: the path in 3-D, east / north / altitude ``-Z``, start and end marked;
* ``<stem>_rotors.png``: the rotor speeds the model integrates (motor models) and the commanded
  inputs (rotor speeds, speed commands or throttles), drawn as held from one sample to the next;
* ``<stem>_battery.png``, only when ``V_batt`` is recorded: voltage (with the cut-off voltage as a
  horizontal line when the parameter names are given), current and state of charge.

What each panel shows, in which unit, and which samples of a long record are drawn is prepared by
:mod:`derive.sim.plot_data` (its docstring states the conventions: NED with ``Z`` down, units from
the generated names, the least span of a panel, coinciding lines, decimation); this module draws it
and writes the files.

Drawing: no axis has an offset (rotor speeds read 2490, 2491, not ``+2.491e3``); a panel whose data
span less than its floor is drawn over the floor about their midpoint. Lines of a panel that
coincide do not hide each other: the first is drawn solid, the others dashed on it in turn so that
every colour shows.

The figures are built on :class:`matplotlib.figure.Figure` with the Agg canvas: no display and no
pyplot state. They are drawn with matplotlib's default style (a user's ``matplotlibrc`` does not
change them), a fixed size and dpi and no software stamp, so the same result gives byte-identical
files. Every figure is rendered before any file is written, and each file is written atomically
(:mod:`derive.files`, with the mode a plain ``open()`` gives): a failure while drawing leaves no
file behind. The style switch uses matplotlib's global ``rcParams`` for the duration of the call,
so do not draw from several threads.
"""

from __future__ import annotations

import io
import textwrap
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TypeVar

import matplotlib
import matplotlib.style
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from derive.files import write_atomic
from derive.sim.plot_data import (
    BUCKETS,
    _battery,
    _cutoff,
    _keep,
    _leaders,
    _Panel,
    _rotors,
    _shown,
    _states,
    unit_of,
)
from derive.sim.result import Result

__all__ = ["DPI", "KINDS", "SIZES", "figures", "kinds", "unit_of"]

#: The figures in the order :func:`figures` returns them (``battery`` only with ``V_batt``, ``estimate``
#: only with an ``[estimator]``).
KINDS = ("states", "trajectory", "rotors", "battery", "estimate")
#: Dots per inch of every file; with :data:`SIZES` this fixes their pixel size.
DPI = 100
#: Figure size (width, height) in inches per kind: 1100 x 1200 px, and so on.
SIZES: dict[str, tuple[float, float]] = {
    "states": (11.0, 12.0),
    "trajectory": (9.0, 8.0),
    "rotors": (11.0, 7.0),
    "battery": (11.0, 8.0),
    "estimate": (11.0, 12.0),
}
#: Fixed margins (fractions of the figure): the legends sit right of the panels, the footnote below.
#: A layout engine (constrained layout) would fit them too, at the price of a second draw per file.
_MARGINS: dict[str, dict[str, float]] = {
    "states": {"left": 0.075, "right": 0.8, "bottom": 0.065, "top": 0.945, "hspace": 0.32},
    "trajectory": {"left": 0.02, "right": 0.98, "bottom": 0.06, "top": 0.95},
    "rotors": {"left": 0.075, "right": 0.8, "bottom": 0.1, "top": 0.91, "hspace": 0.3},
    "battery": {"left": 0.075, "right": 0.8, "bottom": 0.09, "top": 0.92, "hspace": 0.32},
    "estimate": {"left": 0.075, "right": 0.8, "bottom": 0.065, "top": 0.945, "hspace": 0.32},
}
#: Style over matplotlib's defaults. No offset on any axis: ticks read 2490, 2491, not +2.491e3.
_RC = {
    "font.size": 9.0, "axes.grid": True, "grid.alpha": 0.35, "legend.fontsize": "small",
    "axes.formatter.useoffset": False,
}  # fmt: skip
#: Dash length (points) of coinciding lines: the n lines of a group take turns along the trace, each
#: one dash of this length in every n, so every colour shows.
_DASH = 6.0
_T = TypeVar("_T")


# -- drawing ------------------------------------------------------------------------------------


def _figure(kind: str, result: Result, stem: str, vehicle: int) -> Figure:
    """An empty figure of ``kind`` with the title (scenario, model, vehicle) and the footnote (reason)."""
    fig = Figure(figsize=SIZES[kind], dpi=DPI)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(**_MARGINS[kind])
    who = f", vehicle {vehicle} of {result.n}" if result.n > 1 else ""
    fig.suptitle(f"{stem}: {kind} ({result.model}{who})")
    ended = float(result.ended[vehicle])
    note = f"t = {result.t[0]:g} .. {result.t[-1]:g} s; ended at {ended:g} s: {result.reason}"
    fig.text(0.005, 0.005, textwrap.fill(note, 180), ha="left", va="bottom", fontsize="small")
    return fig


def _floor_limits(axes: Sequence, floors: Sequence[float]) -> None:
    """Widen each group of axes that share y to its largest floor, about its data's midpoint, when
    matplotlib's limits (data and margins) span less; at the floor the two agree."""
    done: set[int] = set()
    for i, ax in enumerate(axes):
        if i in done:
            continue
        group = [k for k, other in enumerate(axes) if k == i or ax.get_shared_y_axes().joined(ax, other)]
        done.update(group)
        floor = max(floors[k] for k in group)
        low = min(axes[k].dataLim.y0 for k in group)
        high = max(axes[k].dataLim.y1 for k in group)
        bottom, top = ax.get_ylim()
        if np.isfinite(low) and np.isfinite(high) and low <= high and top - bottom < floor:
            middle = (low + high) / 2
            ax.set_ylim(middle - floor / 2, middle + floor / 2)


def _draw_panels(
    fig: Figure, t: np.ndarray, panels: Sequence[_Panel], references: Mapping[str, np.ndarray]
) -> None:
    """One axes per panel over a shared time axis; each reference dashed in the colour of its signal.

    Coinciding lines (:func:`_leaders`) take turns along their trace: the first is drawn solid and
    each of the n - 1 others dashed on it, one dash of :data:`_DASH` points in every n, so that each
    colour shows; they are labelled "= <first>" and drawn through the same samples. Each panel spans
    at least its floor (:func:`_floor_limits`).
    """
    panels = panels or [_Panel("", "", ())]
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    for i, (ax, panel) in enumerate(zip(axes, panels)):
        if panel.share_y_with_previous:
            ax.sharey(axes[i - 1])
        leaders = _leaders(panel)
        dashed = set()  # the coinciding lines after the first: the legend shows them plainly dashed
        for j, line in enumerate(panel.lines):
            style = {"color": f"C{j % 10}", "linewidth": 1.0}
            group = [k for k, leader in enumerate(leaders) if leader == leaders[j]]
            keep = _keep(np.column_stack([panel.lines[k].values for k in group]))
            turn, first = group.index(j), panel.lines[leaders[j]]
            # The dash pattern starts (n - turn) dashes in: this line's dash is the turn-th of n.
            dashes = {"linestyle": ((len(group) - turn) * _DASH, (_DASH, (len(group) - 1) * _DASH))}
            (drawn,) = ax.plot(
                t[keep],
                _shown(line.values * line.scale, keep),
                drawstyle="steps-post" if line.held else "default",
                label=line.label(first if turn else None),
                **style,
                **(dashes if turn else {}),
            )
            if turn:
                dashed.add(drawn)
            if line.name in references:
                keep = _keep(references[line.name])
                reference = _shown(references[line.name] * line.scale, keep)
                ax.plot(t[keep], reference, linestyle="--", label=f"{line.name} reference", **style)
        for name in (n for n in panel.setpoints if n in references):
            keep = _keep(references[name])
            ax.plot(t[keep], _shown(references[name], keep), color="0.35", linestyle="--", linewidth=1.0,
                    label=f"{name} reference")  # fmt: skip
        if panel.level is not None:
            ax.axhline(panel.level[0], color="C3", linestyle=":", linewidth=1.2, label=panel.level[1])
        if panel.lines:
            legend = ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5))
            for artist, handle in zip(ax.get_legend_handles_labels()[0], legend.legend_handles):
                if artist in dashed:  # its own dashes could fall outside the handle's short line
                    handle.set_linestyle((0.0, (_DASH / 2, _DASH / 4)))
        else:
            ax.text(0.5, 0.5, "no signals recorded", transform=ax.transAxes, ha="center", va="center")
        ax.set_title(panel.title, loc="left", fontsize="medium")
        ax.set_ylabel(panel.ylabel)
    _floor_limits(axes, [panel.floor for panel in panels])
    axes[-1].set_xlabel("t (s)")


def _draw_trajectory(fig: Figure, result: Result, vehicle: int, references: Mapping[str, np.ndarray]) -> None:
    """East, north, altitude: north, east, altitude would be a left-handed frame (a mirrored view)."""
    xyz = np.column_stack([result.signal(n, vehicle) for n in ("X", "Y", "Z")])
    finite = np.isfinite(xyz).all(axis=1)
    if not finite.any():
        raise ValueError(f"{result.model}: vehicle {vehicle} has no finite position X, Y, Z to draw")
    ax = fig.add_subplot(projection="3d")
    paths = [("flown", xyz, {"color": "C0", "linewidth": 1.2})]
    if all(n in references for n in ("X", "Y", "Z")):
        reference = np.column_stack([references[n] for n in ("X", "Y", "Z")])
        # Its last point marked too: a constant reference (a hover) is a point, not a line.
        style = {"color": "C1", "linewidth": 1.0, "linestyle": "--", "marker": "+", "markevery": [-1]}
        paths.append(("reference", reference, style))
    for label, path, style in paths:
        shown = _shown(path, _keep(path, BUCKETS // 2))
        ax.plot(shown[:, 1], shown[:, 0], -shown[:, 2], label=label, **style)
    for (north, east, down), label, marker in ((xyz[finite][0], "start", "o"), (xyz[finite][-1], "end", "X")):
        color = "C2" if label == "start" else "C3"
        ax.scatter([east], [north], [-down], color=color, marker=marker, s=45, label=label, depthshade=False)
    # One scale on the three axes: a cube around the paths, at least 1 m wide.
    points = np.concatenate([path[np.isfinite(path).all(axis=1)] for _, path, _ in paths])
    points = np.column_stack([points[:, 1], points[:, 0], -points[:, 2]])
    low, high = points.min(axis=0), points.max(axis=0)
    half = 0.55 * max(float((high - low).max()), 1.0)
    for setter, centre in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), (low + high) / 2):
        setter(centre - half, centre + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.set_xlabel("east Y (m)")
    ax.set_ylabel("north X (m)")
    ax.set_zlabel("altitude -Z (m)")
    ax.legend(loc="upper left")


#: The estimate figure's error panels: a title, the unit and the error coordinates of each.
_ERROR_PANELS = (
    ("position error", "m", ("X", "Y", "Z")),
    ("attitude error", "rad", ("phi", "theta", "psi", "rot_x", "rot_y", "rot_z")),
    ("velocity error", "m/s", ("X_dot", "Y_dot", "Z_dot")),
    ("rate error", "rad/s", ("p", "q", "r", "phi_dot", "theta_dot", "psi_dot")),
)


def _draw_estimate(fig: Figure, result: Result, vehicle: int) -> None:
    """The EKF of an ``[estimator]``: position, true and estimated; each error group, the true state's
    error about the estimate with the filter's 3-sigma band; the NEES with the 95 % band of chi-square."""
    import scipy.stats

    est = result.estimates
    t = est.t
    axes = fig.subplots(len(_ERROR_PANELS) + 2, 1, sharex=True)
    ax = axes[0]
    for k, name in enumerate(("X", "Y", "Z")):
        ax.plot(result.t, result.signal(name, vehicle), color=f"C{k}", linewidth=1.2, label=f"{name} true")
        ax.plot(t, est.x[:, vehicle, est.state_names.index(name)], color=f"C{k}", linewidth=1.0, linestyle="--",
                label=f"{name} estimate")  # fmt: skip
    ax.set_title("position, true and estimated", loc="left")
    ax.set_ylabel("m")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    for ax, (title, unit, names) in zip(axes[1:-1], _ERROR_PANELS):
        for k, name in enumerate(n for n in names if n in est.names):
            i = est.names.index(name)
            sigma3 = 3 * est.std[:, vehicle, i]
            ax.fill_between(t, -sigma3, sigma3, color=f"C{k}", alpha=0.15, linewidth=0)
            ax.plot(t, est.error[:, vehicle, i], color=f"C{k}", linewidth=1.0, label=f"{name} (band: 3 sigma)")
        ax.set_title(f"{title}: true minus estimated", loc="left")
        ax.set_ylabel(unit)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax = axes[-1]
    dof = len(est.names)
    low, high = scipy.stats.chi2.ppf([0.025, 0.975], dof)
    ax.axhspan(low, high, color="C2", alpha=0.15, linewidth=0, label=f"95 % of chi-square({dof})")
    ax.plot(t, est.nees[:, vehicle], color="C0", linewidth=1.0, label="NEES")
    ax.set_yscale("log")
    ax.set_title("normalized estimation error squared", loc="left")
    ax.set_xlabel("t (s)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))


def _png(fig: Figure) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI, metadata={"Software": None})
    return buffer.getvalue()


def kinds(names: Sequence[str], estimated: bool = False) -> tuple[str, ...]:
    """The figures :func:`figures` draws of a result with the signals ``names`` (:data:`KINDS`,
    ``battery`` only with ``V_batt``, ``estimate`` only when ``estimated``: the flight had an estimator)."""
    return tuple(kind for kind in KINDS if (kind != "battery" or "V_batt" in names) and (kind != "estimate" or estimated))


def _rendered(
    result: Result,
    stem: str,
    vehicle: int,
    references: Mapping[str, np.ndarray] | None,
    param_names: Sequence[str] | None,
    render: Callable[[Figure], _T],
) -> dict[str, _T]:
    """The checks and drawing of :func:`figures`: each figure drawn and passed to ``render`` (which
    encodes it: :func:`_png`) under the figures' style, by kind. Nothing is written."""
    if not 0 <= vehicle < result.n:
        raise ValueError(f"{result.model}: vehicle {vehicle} out of range: the result has {result.n}")
    t = np.asarray(result.t, dtype=float)
    refs = {name: np.asarray(v, dtype=float) for name, v in (references or {}).items()}
    for name, samples in refs.items():
        if samples.shape != t.shape:
            raise ValueError(
                f"reference {name!r}: shape {samples.shape}, expected {t.shape}: samples at result.t"
            )
    plans = {"states": _states(result, vehicle), "trajectory": [], "rotors": _rotors(result, vehicle)}
    if "battery" in kinds(result.names()):
        plans["battery"] = _battery(result, vehicle, _cutoff(result, vehicle, param_names))
    if result.estimates is not None:
        plans["estimate"] = []
    drawn = {line.name for panels in plans.values() for panel in panels for line in panel.lines}
    drawn |= {name for panels in plans.values() for panel in panels for name in panel.setpoints}
    unknown = sorted(set(refs) - drawn)
    if unknown:
        raise ValueError(
            f"{result.model}: no panel draws {', '.join(unknown)}; references apply to {', '.join(sorted(drawn))}"
        )
    rendered: dict[str, _T] = {}
    with matplotlib.style.context("default"), matplotlib.rc_context(_RC):
        for kind, panels in plans.items():
            fig = _figure(kind, result, stem, vehicle)
            if kind == "trajectory":
                _draw_trajectory(fig, result, vehicle, refs)
            elif kind == "estimate":
                _draw_estimate(fig, result, vehicle)
            else:
                _draw_panels(fig, t, panels, refs)
            rendered[kind] = render(fig)
    return rendered


def figures(
    result: Result,
    out_dir: Path,
    stem: str,
    vehicle: int = 0,
    references: Mapping[str, np.ndarray] | None = None,
    param_names: Sequence[str] | None = None,
    written: list[Path] | None = None,
) -> list[Path]:
    """Draw one vehicle of ``result`` into ``<out_dir>/<stem>_<kind>.png`` (kinds: :data:`KINDS`).

    Parameters
    ----------
    result : the simulated flight.
    out_dir : folder of the files (created when missing).
    stem : the scenario's name: the files' prefix and the figures' titles.
    vehicle : which of the ``result.n`` vehicles to draw.
    references : signal name -> (K,) samples at ``result.t`` in the signal's SI unit, drawn dashed on
        the panel of that signal in its colour (e.g. ``{"Z": -altitude}``, or ``"phi"`` on the angles
        a quaternion model's panel computes); with all of ``X``, ``Y``, ``Z`` also the reference path
        in the trajectory. The yaw-rate setpoint ``psi_rate`` of :mod:`derive.sim.references`, not a
        signal, is drawn in grey on the angular rates. A name that no panel draws is an error.
    param_names : the model's parameter names (``Model.param_names``), in the order of the columns
        of ``result.params``. The :class:`Result` holds only the values; with the names, the battery
        figure marks the cut-off voltage ``V_cutoff``. Without them (the default) it is not marked:
        an explicit argument rather than rebuilding the model from its name, which would take
        seconds and fail for a model that is not in :mod:`derive.catalog`.
    written : a list that receives each file as soon as it is written (so that a caller can say
        which were written when a later one fails), or None.

    Returns
    -------
    list[Path]
        The files written: states, trajectory, rotors, and battery when ``V_batt`` is recorded.

    Raises
    ------
    ValueError
        A vehicle out of range, a reference of the wrong length or of a signal no panel draws,
        parameter names that do not match ``result.params``, or no finite position to draw. Nothing
        is written then: every figure is rendered before the first file is written.
    """
    rendered: dict[str, bytes] = _rendered(result, stem, vehicle, references, param_names, _png)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for kind, data in rendered.items():
        paths.append(write_atomic(out_dir / f"{stem}_{kind}.png", data))  # the umask's mode, as open() gives
        if written is not None:
            written.append(paths[-1])
    return paths
