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

Conventions: signals are labelled by their generated names with units (SI; angles are drawn in
degrees). Positions are NED, so ``Z`` points down: the state panels draw ``Z`` as recorded, labelled
"down", and the trajectory draws altitude ``-Z``. The :class:`Result` carries no units, so they follow
from the generated names (:func:`unit_of`; a test checks them against the models' declared units).

Scales: no axis has an offset (rotor speeds read 2490, 2491, not ``+2.491e3``), and each panel spans
at least a floor for its unit (:data:`_MIN_SPANS`: 1 deg, 0.1 m, 10 rad/s of rotor speed, ...),
centred on its data, so that round-off (an attitude of 4e-15 deg) is drawn as a flat line rather
than stretched into a signal; wider data keep matplotlib's limits. Lines of a panel that coincide
(equal, or equal to within 1e-9 of the panel's span: round-off) do not hide each other: the first is
drawn solid, the others dashed on it in turn so that every colour shows, and labelled
``Omega3 (= Omega1)``.

The figures are built on :class:`matplotlib.figure.Figure` with the Agg canvas: no display and no
pyplot state. They are drawn with matplotlib's default style (a user's ``matplotlibrc`` does not
change them), a fixed size and dpi and no software stamp, so the same result gives byte-identical
files. Long records are decimated for drawing, keeping every bucket's minimum and maximum, so a
one-sample spike stays visible. Every figure is rendered before any file is written, and each file
is written atomically (:mod:`derive.files`, with the mode a plain ``open()`` gives): a failure
while drawing leaves no file behind. The style switch uses
matplotlib's global ``rcParams`` for the duration of the call, so do not draw from several threads.
"""

from __future__ import annotations

import io
import math
import re
import textwrap
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import matplotlib
import matplotlib.style
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from derive.files import write_atomic
from derive.sim.result import Result, euler_from_quaternion

__all__ = ["DPI", "KINDS", "SIZES", "figures", "kinds", "unit_of"]

#: The figures in the order :func:`figures` returns them (``battery`` only with ``V_batt``).
KINDS = ("states", "trajectory", "rotors", "battery")
#: Dots per inch of every file; with :data:`SIZES` this fixes their pixel size.
DPI = 100
#: Figure size (width, height) in inches per kind: 1100 x 1200 px, and so on.
SIZES: dict[str, tuple[float, float]] = {
    "states": (11.0, 12.0),
    "trajectory": (9.0, 8.0),
    "rotors": (11.0, 7.0),
    "battery": (11.0, 8.0),
}
#: Samples of a line are decimated above 4 x this many: (at most) its first, minimum, maximum and
#: first non-finite sample in each of this many buckets, a few times the ~900 px width of a panel.
BUCKETS = 1000
#: Fixed margins (fractions of the figure): the legends sit right of the panels, the footnote below.
#: A layout engine (constrained layout) would fit them too, at the price of a second draw per file.
_MARGINS: dict[str, dict[str, float]] = {
    "states": {"left": 0.075, "right": 0.8, "bottom": 0.065, "top": 0.945, "hspace": 0.32},
    "trajectory": {"left": 0.02, "right": 0.98, "bottom": 0.06, "top": 0.95},
    "rotors": {"left": 0.075, "right": 0.8, "bottom": 0.1, "top": 0.91, "hspace": 0.3},
    "battery": {"left": 0.075, "right": 0.8, "bottom": 0.09, "top": 0.92, "hspace": 0.32},
}
#: Style over matplotlib's defaults. No offset on any axis: ticks read 2490, 2491, not +2.491e3.
_RC = {
    "font.size": 9.0, "axes.grid": True, "grid.alpha": 0.35, "legend.fontsize": "small",
    "axes.formatter.useoffset": False,
}  # fmt: skip
#: Units by generated name (full match), in the naming conventions of derive.model / derive.options.
_UNITS: tuple[tuple[str, str], ...] = (
    (r"(mocap_)?[XYZ]", "m"),
    (r"(mocap_)?(phi|theta|psi)", "rad"),
    (r"[XYZ]_dot|wind_[XYZ]", "m/s"),
    (r"[pqr]|(phi|theta|psi)_dot|gyro_[xyz]|Omega\d+(_cmd|_meas)?", "rad/s"),
    (r"accel_[xyz]", "m/s^2"),
    (r"V_batt", "V"),
    (r"I_batt", "A"),
    (r"q[wxyz]|soc|throttle\d+", "1"),
)
#: The least y-span of a panel, by the unit its lines are drawn in (angles in degrees), with the rotor
#: speeds ``Omega<i>`` (and their commands) apart from the body rates: data that vary by less are
#: drawn over this span about their midpoint, so round-off (an attitude of 4e-15 deg) or a constant
#: shows as a flat line instead of being stretched to the panel's height. Each floor is orders of
#: magnitude above round-off and small beside what a flight moves: 1 deg, 10 cm, 0.1 m/s, 0.01 rad/s
#: of body rate (the tutorial's roll run turns at 0.0034 rad/s after 30 s), 10 rad/s of rotor speed
#: (0.4 to 4 % of the hover speeds of the shipped scenarios, some 225 to 2500 rad/s), 0.1 V, 0.1 A,
#: 0.01 of a ratio. Wider data keep matplotlib's limits. A panel of several units takes the largest
#: of their floors; an unknown unit ("") has none.
_MIN_SPANS: dict[str, float] = {
    "m": 0.1,
    "deg": 1.0,
    "m/s": 0.1,
    "rad/s": 0.01,
    "rad/s, rotor": 10.0,
    "m/s^2": 0.1,
    "V": 0.1,
    "A": 0.1,
    "1": 0.01,  # quaternion, state of charge, throttle
}
#: Lines of a panel whose samples differ by at most this fraction of the panel's y-span (round-off,
#: far below a pixel) coincide: each later one is labelled "= <first>" and drawn dashed on the first.
_COINCIDE = 1e-9
#: Dash length (points) of coinciding lines: the n lines of a group take turns along the trace, each
#: one dash of this length in every n, so every colour shows.
_DASH = 6.0
#: Panels of the states figure: title, the state names it draws (those the model has).
_GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("position", ("X", "Y", "Z")),
    ("attitude", ("phi", "theta", "psi")),
    ("quaternion", ("qw", "qx", "qy", "qz")),
    ("velocity", ("X_dot", "Y_dot", "Z_dot")),
    ("angular rates", ("p", "q", "r", "phi_dot", "theta_dot", "psi_dot")),
)
_ANGLES = ("phi", "theta", "psi")
_QUATERNION = ("qw", "qx", "qy", "qz")
_ROTOR_STATE = re.compile(r"Omega\d+")
_ROTOR_COMMAND = re.compile(r"Omega\d+(_cmd)?|throttle\d+")
_ROTOR_SPEED = re.compile(r"Omega\d+(_cmd|_meas)?")
_DEG = 180.0 / math.pi
_T = TypeVar("_T")


def unit_of(name: str) -> str:
    """The SI unit of the signal ``name`` from the naming conventions ("" when the name is unknown).

    Parameters
    ----------
    name : a generated state, input or output name, e.g. ``"Z_dot"`` or ``"Omega3_cmd"``.

    Returns
    -------
    str
        ``"m"``, ``"rad"``, ``"m/s"``, ``"rad/s"``, ``"m/s^2"``, ``"V"``, ``"A"``, ``"1"`` (a ratio), or "".
    """
    for pattern, unit in _UNITS:
        if re.fullmatch(pattern, name):
            return unit
    return ""


@dataclass(frozen=True)
class _Line:
    """One signal of a panel. ``name`` is the signal's name: a reference of that name is drawn with it."""

    name: str
    unit: str  # as drawn: "deg" for angles, "1" for a ratio
    values: np.ndarray
    scale: float = 1.0
    held: bool = False  # an input, held from its sample time on: drawn as steps
    note: str = ""  # shown beside the unit: "down", "from q"

    def label(self, same_as: _Line | None = None) -> str:
        """The legend's label, ``"Z (m, down)"``; of a line that coincides with ``same_as``,
        ``"Omega2 (= Omega1)"`` (with the unit only when it differs from that line's)."""
        unit = self.unit if same_as is None or same_as.unit != self.unit else ""
        note = f"= {same_as.name}" if same_as is not None else ""
        shown = ", ".join(s for s in (unit if unit != "1" else "", self.note, note) if s)
        return f"{self.name} ({shown})" if shown else self.name


@dataclass(frozen=True)
class _Panel:
    """One axes of a figure over time: its lines, and optionally a labelled horizontal line."""

    title: str
    ylabel: str
    lines: tuple[_Line, ...]
    level: tuple[float, str] | None = None
    share_y_with_previous: bool = False
    #: References drawn here that are not a signal of the result (the yaw-rate setpoint ``psi_rate``).
    setpoints: tuple[str, ...] = ()

    @property
    def floor(self) -> float:
        """The least y-span of the panel: the largest of its lines' :data:`_MIN_SPANS` (0 if none)."""
        kinds = ("rad/s, rotor" if _ROTOR_SPEED.fullmatch(line.name) else line.unit for line in self.lines)
        return max((_MIN_SPANS.get(kind, 0.0) for kind in kinds), default=0.0)


def _signal_line(result: Result, name: str, vehicle: int, held: bool = False, note: str = "") -> _Line:
    unit = unit_of(name)
    if unit == "rad":
        return _Line(name, "deg", result.signal(name, vehicle), _DEG, held, note)
    return _Line(name, unit, result.signal(name, vehicle), 1.0, held, note)


# -- what each figure shows ---------------------------------------------------------------------


def _states(result: Result, vehicle: int) -> list[_Panel]:
    """Position, attitude (from the quaternion when there are no Euler states), quaternion,
    velocity, rates, and any other state but the rotor speeds and the state of charge."""
    names = result.state_names
    panels = []
    for group, members in _GROUPS:
        present = [n for n in members if n in names]
        if group == "attitude" and not present and all(n in names for n in _QUATERNION):
            q = np.column_stack([result.signal(n, vehicle) for n in _QUATERNION])
            angles = np.array(euler_from_quaternion(q))
            lines = tuple(_Line(n, "deg", a, _DEG, note="from q") for n, a in zip(_ANGLES, angles))
            panels.append(_Panel("attitude, ZYX Euler angles from the quaternion", "angle (deg)", lines))
        elif present:
            down = ("Z", "Z_dot")
            lines = tuple(_signal_line(result, n, vehicle, note="down" if n in down else "") for n in present)
            units = sorted({"deg" if unit_of(n) == "rad" else unit_of(n) for n in present} - {"1"})
            ylabel = f"{group} ({', '.join(units)})" if units else group
            ylabel += ", NED" if group in ("position", "velocity") else ""
            # The yaw-rate setpoint of derive.sim.references, beside the rates (r only when level).
            setpoints = ("psi_rate",) if group == "angular rates" else ()
            panels.append(_Panel(group, ylabel, lines, setpoints=setpoints))
    grouped = {n for _, members in _GROUPS for n in members}
    other = [n for n in names if n not in grouped and n != "soc" and not _ROTOR_STATE.fullmatch(n)]
    if other:
        panels.append(
            _Panel("other states", "value (SI)", tuple(_signal_line(result, n, vehicle) for n in other))
        )
    return panels


def _rotors(result: Result, vehicle: int) -> list[_Panel]:
    """The rotor-speed states (motor models) and the rotor commands (inputs, held between samples)."""
    states = tuple(_signal_line(result, n, vehicle) for n in result.state_names if _ROTOR_STATE.fullmatch(n))
    commands = tuple(
        _signal_line(result, n, vehicle, held=True) for n in result.input_names if _ROTOR_COMMAND.fullmatch(n)
    )
    panels = [_Panel("rotor speeds (states)", "rotor speed (rad/s)", states)] if states else []
    if commands:
        unit = unit_of(commands[0].name)
        title = "rotor speeds (inputs, held)" if not states and unit == "rad/s" else "commands (inputs, held)"
        ylabel = "throttle" if unit == "1" else f"rotor speed ({unit})"
        # Speeds and speed commands on one scale: the motor lag reads off directly.
        panels.append(_Panel(title, ylabel, commands, share_y_with_previous=bool(states) and unit == "rad/s"))
    return panels


def _battery(result: Result, vehicle: int, cutoff: float | None) -> list[_Panel]:
    """Voltage (with the cut-off), current and state of charge, those of them that are recorded."""
    present = set(result.names())
    rows = (
        ("V_batt", "terminal voltage", "voltage (V)"),
        ("I_batt", "current", "current (A)"),
        ("soc", "state of charge", "state of charge"),
    )
    return [
        _Panel(
            title, ylabel, (_signal_line(result, name, vehicle),),
            level=(cutoff, f"V_cutoff = {cutoff:g} V") if name == "V_batt" and cutoff is not None else None,
        )
        for name, title, ylabel in rows
        if name in present
    ]  # fmt: skip


def _cutoff(result: Result, vehicle: int, param_names: Sequence[str] | None) -> float | None:
    """The value of the parameter ``V_cutoff`` of ``vehicle``, when it is among ``param_names``."""
    if param_names is None:
        return None
    if len(param_names) != result.params.shape[1]:
        raise ValueError(
            f"{result.model}: {len(param_names)} parameter names for {result.params.shape[1]} parameters"
        )
    names = list(param_names)
    return float(result.params[vehicle, names.index("V_cutoff")]) if "V_cutoff" in names else None


# -- drawing ------------------------------------------------------------------------------------


def _keep(values: np.ndarray, buckets: int = BUCKETS) -> np.ndarray:
    """Indices of the samples to draw of (K,) or (K, m) ``values``.

    All of them up to ``4 * buckets`` samples; beyond, the first and last sample and, in each of
    ``buckets`` equal runs of samples and for each column, the first, minimum and maximum sample and
    the first non-finite one (so a gap stays a gap). The minimum and maximum keep every spike.
    """
    values = np.asarray(values, dtype=float).reshape(len(values), -1)
    k = values.shape[0]
    if k <= 4 * buckets:
        return np.arange(k)
    width = -(-k // buckets)
    pad = width * buckets - k
    finite = np.isfinite(values)

    def runs(a: np.ndarray, fill: float | bool) -> np.ndarray:
        return np.pad(a, ((0, pad), (0, 0)), constant_values=fill).reshape(buckets, width, -1)

    low = runs(np.where(finite, values, np.inf), np.inf).argmin(axis=1)
    high = runs(np.where(finite, values, -np.inf), -np.inf).argmax(axis=1)
    gap = runs(~finite, False).argmax(axis=1)  # 0 (the run's first sample) when the run has no gap
    offsets = (np.arange(buckets) * width)[:, None]
    chosen = np.concatenate([[0, k - 1], *((offsets + i).ravel() for i in (low, high, gap))])
    return np.unique(np.minimum(chosen, k - 1))


def _shown(values: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """The kept samples, with infinities as gaps (NaN) like the NaNs."""
    kept = values[keep]
    return np.where(np.isfinite(kept), kept, np.nan)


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


def _leaders(panel: _Panel) -> list[int]:
    """For each line of ``panel``, the index of the first line it coincides with (its own if none).

    Lines coincide when both are drawn as steps or neither, their gaps (non-finite samples) are at
    the same samples and their drawn values differ by at most :data:`_COINCIDE` times the panel's
    y-span (the values' span, at least the panel's floor): identical traces, or identical but for
    round-off.
    """
    drawn = [line.values * line.scale for line in panel.lines]
    finite = np.concatenate([v[np.isfinite(v)] for v in drawn]) if drawn else np.empty(0)
    span = max(panel.floor, float(finite.max() - finite.min()) if finite.size else 0.0)

    def same(a: int, b: int) -> bool:
        gaps = ~np.isfinite(drawn[a])
        if panel.lines[a].held != panel.lines[b].held or not np.array_equal(gaps, ~np.isfinite(drawn[b])):
            return False
        return bool(np.all(np.abs(drawn[a][~gaps] - drawn[b][~gaps]) <= _COINCIDE * span))

    leaders: list[int] = []
    for j in range(len(drawn)):
        leaders.append(next((i for i in range(j) if leaders[i] == i and same(i, j)), j))
    return leaders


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


def _png(fig: Figure) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI, metadata={"Software": None})
    return buffer.getvalue()


def kinds(names: Sequence[str]) -> tuple[str, ...]:
    """The figures :func:`figures` draws of a result with the signals ``names`` (:data:`KINDS`,
    ``battery`` only with ``V_batt``)."""
    return tuple(kind for kind in KINDS if kind != "battery" or "V_batt" in names)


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
