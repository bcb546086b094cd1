"""Every run of a flight reduced to numbers: how it ended, its step responses, its tilt, its battery.

:func:`evaluate` reads a :class:`~derive.sim.result.Result` of ``n`` vehicles (one run each) and
returns ``{name: (n,) array}``: the flight's metrics (:data:`FLIGHT_METRICS`) and, for every axis
of :data:`AXES` the reference sets, the step metrics (:data:`STEP_METRICS`) named ``<axis>.<metric>``
(``Z.rise_time``). A metric that does not apply is NaN (flags are False): a step that is not there,
a battery the model does not have. All of it is computed on every vehicle at once.

What each vehicle's numbers read: its records up to its own end (``Result.ended``) while its state
is finite. A vehicle flown in a batch goes on being recorded after its battery cut off, falling with
its motors off, while alone its flight would have ended there; reading no record past its end keeps
its metrics those of the run, whatever the batch. (Its last record is then the last one on the
record grid before its end, not the sample at the end that a flight of its own records.)

Steps. A reference signal that is a table of segments (every built-in one, :mod:`derive.sim.references`)
has steps (:func:`steps_of`): step 0 is the start, from each vehicle's initial value to the setpoint
at ``t = 0``; steps 1, 2, ... are the jumps of the setpoint between flat segments. A step's window runs
from its time to the next breakpoint of the signal (or the vehicle's end). Within it, with ``x0``
the response at the step's time, ``r`` the setpoint after it and ``s = (x - x0) / (r - x0)``:

* rise time: from ``s`` reaching 0.1 to ``s`` reaching 0.9, each crossing interpolated linearly
  between the records around it;
* settling time: from the step's time until ``|x - r|`` stays within 2 % of ``|r - x0|`` to the
  window's end (the crossing interpolated; NaN when the last record is outside the band);
* overshoot: the largest ``s - 1``, at least 0 (a fraction of the step: 0.163 is 16.3 %);
* steady-state error: ``r - x`` at the window's last record;

and over the whole flight, whatever the signal, the RMS tracking error ``sqrt(mean((x - r)^2))``
(angle errors wrapped into [-pi, pi)). By default an axis reports its first jump, or its start when
the setpoint never jumps; ``steps`` picks another.

Touchdowns. The ground event (:mod:`derive.sim.events`) sets the vertical speed to zero at the plant
step that reaches ``Z = 0``, so no record holds the speed the vehicle hit the ground with. It is
estimated from the last record before the ground, at height ``h = -Z`` with vertical speed ``w``
(``Z_dot``, down positive), with the acceleration ``a`` between the last two airborne records held
to the ground (gravity ``g`` when only one record precedes the touchdown): ``v = sqrt(w^2 + 2 a h)``.
Exact in free fall (motors off, no drag: the drop from 2 m gives ``sqrt(2 g h)``), and close for a
controlled descent; a touchdown and lift-off between two records is not seen.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from derive.params import PARAMS
from derive.sim.references import Constant, Setpoints, segments_of
from derive.sim.result import Result

__all__ = [
    "AXES", "CRASH_SPEED", "FLIGHT_METRICS", "RISE", "SETTLING_BAND", "STEP_METRICS", "TRAJECTORY_POINTS", "Metric", "Step",
    "evaluate", "metric_names", "step_response", "steps_of", "trajectories", "trajectory_times",
]  # fmt: skip

#: The referenced quantities that get step metrics: position (m, NED) and ZYX Euler angles (rad).
AXES = ("X", "Y", "Z", "phi", "theta", "psi")
_ANGLES = ("phi", "theta", "psi")
#: A touchdown faster than this (m/s) is a crash. A chosen threshold, not a sourced one: about the
#: speed of a drop from 5 cm, which small landing gear takes without damage; pass your own.
CRASH_SPEED = 1.0
#: The rise time's levels (fractions of the step) and the settling band (a fraction of the step).
RISE = (0.1, 0.9)
SETTLING_BAND = 0.02
#: The points of a downsampled trajectory (:func:`trajectories`): 101 equally spaced times, 0 to the end.
TRAJECTORY_POINTS = 101
_G = [p.name for p in PARAMS].index("g")  # every model's parameter vector starts with PARAMS


@dataclass(frozen=True)
class Metric:
    """One metric: its name, its unit (``axis``: the referenced axis's, m or rad) and what it says."""

    name: str
    unit: str
    description: str


FLIGHT_METRICS = (
    Metric("finished", "flag", "flew to the scenario's end (no cut-off, a finite state throughout)"),
    Metric("diverged", "flag", "its state stopped being finite"),
    Metric("cutoff", "flag", "its battery cut off (V_batt below V_cutoff for t_cutoff, or the charge spent)"),
    Metric("crashed", "flag", "touched the ground faster than crash_speed"),
    Metric("impact_speed", "m/s", "the fastest touchdown's vertical speed (estimated, see the module docstring)"),
    Metric("max_tilt", "rad", "the largest angle between the body's z axis and the vertical"),
    Metric("energy", "J", "the energy drawn from the battery, the integral of V_batt I_batt (trapezoidal)"),
    Metric("min_voltage", "V", "the lowest battery terminal voltage V_batt"),
)
STEP_METRICS = (
    Metric("rise_time", "s", "from 10 % to 90 % of the step"),
    Metric("settling_time", "s", "from the step until the response stays within 2 % of the step of the setpoint"),
    Metric("overshoot", "1", "the largest excursion beyond the setpoint, as a fraction of the step"),
    Metric("steady_state_error", "axis", "setpoint minus response at the end of the step's window"),
    Metric("rms_error", "axis", "the RMS of response minus setpoint over the whole flight"),
)


@dataclass(frozen=True)
class Step:
    """A step of a setpoint: at ``time`` (s) to ``value``, its window ending at ``end`` (s, inf for
    the flight's end); ``start`` for step 0, which begins at each vehicle's initial value."""

    time: float
    value: float
    end: float
    start: bool = False


def steps_of(signal: Callable[[float], object]) -> list[Step | None]:
    """The steps of a reference signal: ``[start, jump 1, jump 2, ...]`` (the module docstring).

    The start is None where the setpoint is not flat at ``t = 0`` (a ramp); a signal that is not a
    table of segments (a callable of one's own) has no steps at all (``[]``).
    """
    table = segments_of(signal)
    if table is None:
        return []
    times, values, slopes = table.times, table.values, table.slopes
    row = bisect.bisect_right(times, 0.0) - 1
    later = [t for t in times if t > 0.0]
    end = later[0] if later else math.inf
    steps: list[Step | None] = [Step(0.0, table.at(0.0), end, start=True) if row < 0 or slopes[row] == 0 else None]
    for j, t in enumerate(times):
        if t <= 0.0:
            continue
        before = table.initial if j == 0 else values[j - 1] + slopes[j - 1] * (t - times[j - 1])
        flat = (j == 0 or slopes[j - 1] == 0) and slopes[j] == 0
        if flat and before != values[j]:
            steps.append(Step(t, values[j], times[j + 1] if j + 1 < len(times) else math.inf))
    return steps


def _wrapped(a: np.ndarray) -> np.ndarray:
    return np.remainder(a + math.pi, 2 * math.pi) - math.pi


def _first(mask: np.ndarray) -> np.ndarray:
    return np.argmax(mask, axis=0)


def _last(mask: np.ndarray) -> np.ndarray:
    return mask.shape[0] - 1 - np.argmax(mask[::-1], axis=0)


def _crossing(t: np.ndarray, s: np.ndarray, window: np.ndarray, level: float) -> np.ndarray:
    """(n,) the time at which ``s`` first reaches ``level`` in ``window`` (interpolated linearly
    between the records around it; NaN where it does not)."""
    hit = window & (s >= level)
    k = _first(hit)
    cols = np.arange(s.shape[1])
    before = np.maximum(k - 1, 0)
    s0, s1 = s[before, cols], s[k, cols]
    with np.errstate(invalid="ignore", divide="ignore"):
        fraction = np.where(k > 0, (level - s0) / (s1 - s0), 0.0)
    return np.where(hit.any(axis=0), t[before] + fraction * (t[k] - t[before]), np.nan)


def step_response(t: np.ndarray, error: np.ndarray, window: np.ndarray, time: float) -> dict[str, np.ndarray]:
    """The step metrics of one step (the module docstring) for every vehicle.

    Parameters
    ----------
    t : (K,) record times (s), increasing.
    error : (K, n) response minus the setpoint after the step (angles wrapped).
    window : (K, n) the records of each vehicle's window, contiguous (from the step's time).
    time : the step's time (s): the settling time counts from it.

    Returns
    -------
    ``rise_time``, ``settling_time``, ``overshoot``, ``steady_state_error``: (n,) each, NaN for a
    vehicle with no record in the window or no step (the response starts at the setpoint).
    """
    n = error.shape[1]
    cols = np.arange(n)
    first, last = _first(window), _last(window)
    size = -error[first, cols]  # r - x0
    ok = window.any(axis=0) & (size != 0) & np.isfinite(size)
    size = np.where(ok, size, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = 1.0 + error / size
        rise = _crossing(t, s, window, RISE[1]) - _crossing(t, s, window, RISE[0])
        band = SETTLING_BAND * np.abs(size)
        outside = window & (np.abs(error) > band)
        k = _last(outside)
        after = np.minimum(k + 1, len(t) - 1)
        a0, a1 = np.abs(error[k, cols]), np.abs(error[after, cols])
        crossed = t[k] + (a0 - band) / (a0 - a1) * (t[after] - t[k])
        settling = np.where(outside.any(axis=0) & (k < last), crossed - time, np.nan)
        beyond = np.where(window, error * np.sign(size), -np.inf).max(axis=0)
        overshoot = np.maximum(beyond / np.abs(size), 0.0)
    return {
        "rise_time": np.where(ok, rise, np.nan),
        "settling_time": np.where(ok, settling, np.nan),
        "overshoot": np.where(ok, overshoot, np.nan),
        "steady_state_error": np.where(ok, -error[last, cols], np.nan),
    }


def metric_names(reference: Mapping[str, object] | None) -> list[str]:
    """The names :func:`evaluate` returns for a reference, in order (the same for every batch)."""
    axes = [a for a in AXES if reference is not None and a in _signals(reference)]
    return [m.name for m in FLIGHT_METRICS] + [f"{a}.{m.name}" for a in axes for m in STEP_METRICS]


def _signals(reference: object) -> Mapping[str, Callable]:
    """The reference's signals by axis: a Setpoints' ``signals``, or a mapping of signals and numbers
    (constants, as :class:`~derive.sim.references.Setpoints` takes them)."""
    if isinstance(reference, Setpoints):
        return reference.signals
    return {axis: s if callable(s) else Constant(s) for axis, s in reference.items()}


def evaluate(
    result: Result,
    duration: float,
    reference: Mapping[str, object] | None = None,
    *,
    plant=None,
    crash_speed: float = CRASH_SPEED,
    steps: int | Mapping[str, int] | None = None,
) -> dict[str, np.ndarray]:
    """The metrics of every vehicle of ``result`` (the module docstring says what each one reads).

    Parameters
    ----------
    result : the flight of ``n`` vehicles.
    duration : the scenario's duration (s): a vehicle that ended before it did not finish.
    reference : the flight's :class:`~derive.sim.references.Setpoints` (or a mapping axis -> signal or
        number), or None: no step metrics.
    plant : the flight's plant, for the battery's exact ``V_batt`` and ``I_batt`` (its generated ``h``
        at every record's state and inputs); None: the recorded outputs, which are the sensors'
        readings where a sensor measures them.
    crash_speed : the touchdown speed (m/s) above which a touchdown is a crash.
    steps : which step each axis reports (0: the start, k: the k-th jump; one for all axes or per
        axis); None: the first jump, or the start when the setpoint never jumps.

    Returns
    -------
    ``{name: (n,) array}`` in the order of :func:`metric_names`: bool flags, float metrics.
    """
    t, n = result.t, result.n
    finite, alive = _alive(result)
    diverged = ~finite.all(axis=0)
    battery = "V_batt" in result.output_names
    finished = (result.ended >= duration - 1e-9 * max(1.0, duration)) & ~diverged
    out: dict[str, np.ndarray] = {
        "finished": finished, "diverged": diverged, "cutoff": battery & ~finished & ~diverged,
    }  # fmt: skip
    impact = _impact_speed(result, alive)
    out["crashed"] = np.nan_to_num(impact, nan=0.0) > crash_speed
    out["impact_speed"] = impact
    out["max_tilt"] = _max_tilt(result, alive)
    out["energy"], out["min_voltage"] = _battery(result, alive, plant) if battery else (np.full(n, np.nan),) * 2
    signals = {} if reference is None else _signals(reference)
    for axis in (a for a in AXES if a in signals):
        signal = signals[axis]
        response = result.signals(axis)
        setpoint = np.array([np.broadcast_to(np.asarray(signal(float(tk)), dtype=float), (n,)) for tk in t])
        error = response - setpoint
        error = _wrapped(error) if axis in _ANGLES else error
        table = steps_of(signal)
        jumps = len(table) > 1
        chosen = steps.get(axis) if isinstance(steps, Mapping) else steps
        chosen = (1 if jumps else 0) if chosen is None else chosen
        step = table[chosen] if 0 <= chosen < len(table) else None
        if step is None:
            numbers = {m.name: np.full(n, np.nan) for m in STEP_METRICS[:-1]}
        else:
            window = alive & ((t >= step.time - 1e-9) & (t < step.end - 1e-9))[:, None]
            after = response - step.value
            numbers = step_response(t, _wrapped(after) if axis in _ANGLES else after, window, step.time)
        with np.errstate(invalid="ignore"):
            numbers["rms_error"] = np.sqrt(np.where(alive, error**2, 0.0).sum(axis=0) / alive.sum(axis=0))
        out |= {f"{axis}.{name}": value for name, value in numbers.items()}
    return out


def _alive(result: Result) -> tuple[np.ndarray, np.ndarray]:
    """(K, n) each: the records whose state is finite, and the records each run reads (finite and
    not past the vehicle's end)."""
    finite = np.all(np.isfinite(result.x), axis=2)
    return finite, finite & (result.t[:, None] <= result.ended[None, :] + 1e-9)


def trajectory_times(duration: float, points: int = TRAJECTORY_POINTS) -> np.ndarray:
    """(points,) the times (s) a downsampled trajectory holds: equally spaced from 0 to ``duration``."""
    return np.linspace(0.0, duration, points)


def trajectories(
    result: Result, duration: float, reference: Mapping[str, object] | None, points: int = TRAJECTORY_POINTS
) -> dict[str, np.ndarray]:
    """Every run's trajectory of each axis the reference sets, downsampled: ``{axis: (n, points)}``
    float32 (m or rad), at :func:`trajectory_times`, each value the last record at or before the time
    (no interpolation), NaN where the run no longer reads records (past its end, a state not finite).

    Cheap beside the flight (a gather of ``points`` records): what the percentile bands of a sweep's
    trajectories are drawn from (:mod:`derive.sweep.report`).
    """
    axes = [a for a in AXES if reference is not None and a in _signals(reference)]
    t, (_, alive) = result.t, _alive(result)
    k = np.clip(np.searchsorted(t, trajectory_times(duration, points) + 1e-9, side="right") - 1, 0, len(t) - 1)
    return {a: np.where(alive[k], result.signals(a)[k], np.nan).T.astype(np.float32) for a in axes}


def _impact_speed(result: Result, alive: np.ndarray) -> np.ndarray:
    """(n,) the fastest touchdown's estimated vertical speed (m/s), NaN without a touchdown."""
    t, n = result.t, result.n
    if "Z" not in result.state_names or "Z_dot" not in result.state_names or len(t) < 2:
        return np.full(n, np.nan)
    z, w = result.signals("Z"), result.signals("Z_dot")
    both = alive[:-1] & alive[1:]
    down = both & (z[:-1] < 0.0) & (z[1:] >= 0.0)  # index k: the last airborne record before the ground
    g = np.broadcast_to(result.params[:, _G], (len(t) - 1, n))
    dt = np.diff(t)[:, None]
    a = np.empty_like(g)
    a[0] = g[0]
    airborne = both[:-1] & (z[:-2] < 0.0)  # the record before the last airborne one is airborne too
    a[1:] = np.where(airborne, (w[1:-1] - w[:-2]) / np.where(dt[:-1] > 0, dt[:-1], 1.0), g[1:])
    with np.errstate(invalid="ignore"):
        v = np.sqrt(np.maximum(w[:-1] ** 2 + 2.0 * a * -z[:-1], 0.0))
    fastest = np.where(down, v, -np.inf).max(axis=0)
    return np.where(down.any(axis=0), fastest, np.nan)


def _max_tilt(result: Result, alive: np.ndarray) -> np.ndarray:
    """(n,) the largest tilt (rad): ``acos`` of the body z axis's vertical component, ``cos(phi) cos(theta)``
    for Euler angles, ``1 - 2 (qx^2 + qy^2)`` for a unit quaternion."""
    names = result.state_names
    if "qw" in names:
        q = result.x[:, :, [names.index(c) for c in ("qw", "qx", "qy", "qz")]]
        with np.errstate(invalid="ignore", divide="ignore"):
            up = 1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2) / np.sum(q**2, axis=-1)
    elif "phi" in names and "theta" in names:
        up = np.cos(result.signals("phi")) * np.cos(result.signals("theta"))
    else:
        return np.full(result.n, np.nan)
    tilt = np.arccos(np.clip(up, -1.0, 1.0))
    return np.where(alive.any(axis=0), np.where(alive, tilt, -np.inf).max(axis=0), np.nan)


def _battery(result: Result, alive: np.ndarray, plant) -> tuple[np.ndarray, np.ndarray]:
    """(energy (J), lowest V_batt (V)), each (n,), from the recorded outputs or the plant's exact ones."""
    names = result.output_names
    if plant is None:
        y = result.y
    else:
        y = np.stack([plant.h(xk, uk) for xk, uk in zip(result.x, result.u)]) if len(result.t) else result.y
    voltage, current = y[:, :, names.index("V_batt")], y[:, :, names.index("I_batt")]
    power = voltage * current
    both = alive[:-1] & alive[1:]
    energy = np.where(both, 0.5 * (power[:-1] + power[1:]) * np.diff(result.t)[:, None], 0.0).sum(axis=0)
    lowest = np.where(alive, voltage, np.inf).min(axis=0)
    seen = alive.any(axis=0)
    return np.where(seen, energy, np.nan), np.where(seen, lowest, np.nan)
