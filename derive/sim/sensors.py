"""Sensor noise on the model's outputs: white noise, a drifting bias, each sensor at its own rate.

A :class:`Sensor` covers some of the model's outputs (its *channels*, named like the outputs:
``gyro_x``, ``accel_z``, ``mocap_X``, ``Omega1_meas``, ``V_batt``). A :class:`SensorBank` holds the
sensors of one flight for a batch of ``n`` vehicles and turns the exact outputs into readings::

    bank = SensorBank(sensors, model.output_names, n, seed)
    reading = bank.sample(t, y)          # y (n, ny) exact outputs -> (n, ny) readings

The noise model of one channel, per sample ``k`` of its sensor (``dt = 1 / rate``), is the one of
PX4's Gazebo IMU plugin (PX4-SITL_gazebo-classic, ``src/gazebo_imu_plugin.cpp``, ``addNoise``)::

    b[k] = phi b[k-1] + sigma_b w1[k]              the bias evolves first, then the reading uses it
    reading[k] = y(t_k) + b[k] + ND / sqrt(dt) w2[k]

with ``w1``, ``w2`` independent standard normal numbers. ``ND`` is the noise density (unit/sqrt(Hz)):
PX4 reads it as the density of continuous white noise and samples it as an integrating sensor
would, sigma = ND / sqrt(dt). RotorPy (``rotorpy/sensors/imu.py``) reads the same datasheet number
as a one-sided density band-limited to the Nyquist frequency, sigma = ND sqrt(rate / 2), which is
smaller by sqrt(2); this module follows PX4. The bias is a first-order Gauss-Markov process with
correlation time ``tau`` (``phi = exp(-dt / tau)``, ``sigma_b^2 = RW^2 tau / 2 (1 - exp(-2 dt / tau))``,
PX4's exact discretization [Maybeck 4-114]); without ``tau`` it is the pure random walk PX4's form
tends to as ``tau -> inf``: ``phi = 1``, ``sigma_b = RW sqrt(dt)``. ``RW`` is the bias random walk
(unit/s/sqrt(Hz)). Like PX4, the bias starts at its initial value (not drawn from the stationary
distribution) and the first reading already carries one bias step.

Timing: sensor samples fall at ``t = k / rate`` (integer ``k``; the first call samples at once). A
call at ``t`` refreshes every sensor whose next instant it has reached (to within 1e-9 s, so
``0.001 * k`` hits instant ``k`` of a 1 kHz sensor); between its samples a sensor holds its last
reading (zero-order hold). If a call skips instants (a loop slower than the sensor), the bias
advances over all of them in one exact step and one reading is taken. Channels no sensor covers
pass through unchanged. ``t`` must not decrease.

Randomness is never global. Each sensor draws from its own stream, derived from the bank's seed and
the sensor's name alone (and, inside it, one stream per vehicle), so adding a sensor or a vehicle
does not change another's numbers. Numbers are drawn ahead in blocks (:class:`GaussianStreams`);
the block size changes speed and memory, never the numbers. :func:`seed_sequence`,
:func:`child_seed` and :class:`GaussianStreams` are shared with :mod:`derive.sim.wind`.
"""

from __future__ import annotations

import math
import re
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from derive.sim.noise import GaussianStreams, child_seed, seed_sequence
from derive.wording import did_you_mean, shown

__all__ = [
    "DEG",
    "G0",
    "KINDS",
    "PRESETS",
    "TIME_TOLERANCE",
    "Sensor",
    "SensorBank",
    "from_config",
]

#: Standard acceleration of gravity (m/s^2), the value that defines the unit "g" (3rd CGPM, 1901).
G0 = 9.80665
#: One degree in radians.
DEG = math.pi / 180.0
#: A sample instant counts as reached when ``t`` is within this many seconds of it.
TIME_TOLERANCE = 1e-9
# -- the sensor -------------------------------------------------------------------------------------


# Every invalid setting raises ValueError, a wrong type included: the scenario loader reports
# ValueError with the file name (hence the noqa: TRY004 on the type checks).
def _finite(value: object, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{what} must be a number, got {shown(value)}")  # noqa: TRY004
    if not math.isfinite(value):
        raise ValueError(f"{what} must be finite, got {shown(value)}")
    return float(value)


def _per_channel(
    value: object, what: str, channels: tuple[str, ...], minimum: float | None
) -> tuple[float, ...]:
    """``value`` (one number, or one per channel) as a tuple of floats, one per channel."""
    values = list(value) if isinstance(value, list | tuple | np.ndarray) else [value] * len(channels)
    if len(values) != len(channels):
        raise ValueError(f"{what}: {len(channels)} channels {channels} but {len(values)} values")
    numbers = tuple(_finite(v, what) for v in values)
    if minimum is not None and any(v < minimum for v in numbers):
        raise ValueError(f"{what} must be >= {minimum:g}, got {values}")
    return numbers


@dataclass(frozen=True)
class Sensor:
    """One sensor: which outputs it reads, how often, and its noise (see the module docstring).

    The per-channel fields take one number for all channels or a sequence with one per channel;
    they are stored as tuples with one entry per channel.

    Attributes
    ----------
    name : what the sensor is called (unique in a bank; its random stream derives from it).
    channels : the output names it reads, for example ``("gyro_x", "gyro_y", "gyro_z")``.
    rate : samples per second (Hz).
    noise_density : white noise density ND (channel unit/sqrt(Hz)); sigma = ND / sqrt(1 / rate).
    bias_random_walk : bias random walk RW (channel unit/s/sqrt(Hz)); 0 for a constant bias.
    bias_tau : bias correlation time (s) for a Gauss-Markov bias; None for a pure random walk.
    initial_bias : the bias before the first sample (channel unit).
    source : where the numbers come from.
    """

    name: str
    channels: tuple[str, ...]
    rate: float
    noise_density: float | tuple[float, ...]
    bias_random_walk: float | tuple[float, ...] = 0.0
    bias_tau: float | None = None
    initial_bias: float | tuple[float, ...] = 0.0
    source: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Sensor name must be a non-empty string, got {shown(self.name)}")
        where = f"Sensor {shown(self.name)}"
        channels = (self.channels,) if isinstance(self.channels, str) else tuple(self.channels)
        if not channels or not all(isinstance(c, str) and c for c in channels):
            raise ValueError(
                f"{where}: channels must be a non-empty sequence of output names, got {shown(self.channels)}"
            )
        if len(set(channels)) != len(channels):
            raise ValueError(f"{where}: channels repeat a name: {channels}")
        rate = _finite(self.rate, f"{where}: rate")
        if rate <= 0:
            raise ValueError(f"{where}: rate must be > 0 Hz, got {shown(self.rate)}")
        tau = self.bias_tau
        if tau is not None:
            tau = _finite(tau, f"{where}: bias_tau")
            if tau <= 0:
                raise ValueError(
                    f"{where}: bias_tau must be > 0 s (or None for a pure random walk), got {shown(tau)}"
                )
        if not isinstance(self.source, str):
            raise ValueError(f"{where}: source must be a string, got {shown(self.source)}")  # noqa: TRY004
        fields = {
            "channels": channels,
            "rate": rate,
            "bias_tau": tau,
            "noise_density": _per_channel(self.noise_density, f"{where}: noise_density", channels, 0.0),
            "bias_random_walk": _per_channel(
                self.bias_random_walk, f"{where}: bias_random_walk", channels, 0.0
            ),
            "initial_bias": _per_channel(self.initial_bias, f"{where}: initial_bias", channels, None),
        }
        for key, value in fields.items():
            object.__setattr__(self, key, value)

    @property
    def dt(self) -> float:
        """The sampling interval 1 / rate (s)."""
        return 1.0 / self.rate

    @property
    def white_sigma(self) -> np.ndarray:
        """Standard deviation of the white noise of one sample, ND / sqrt(dt), per channel."""
        return np.asarray(self.noise_density) / math.sqrt(self.dt)

    @property
    def drifts(self) -> bool:
        """True when the bias moves (some channel has a non-zero random walk)."""
        return any(self.bias_random_walk)

    def bias_step(self, steps: int = 1) -> tuple[float, np.ndarray]:
        """``(phi, sigma_b)`` of the bias over ``steps`` sample intervals: b <- phi b + sigma_b w.

        The Gauss-Markov form is PX4's exact discretization (gazebo_imu_plugin.cpp, ``addNoise``)
        over ``h = steps dt``; the random walk is its limit for tau -> inf.
        """
        h = steps * self.dt
        walk = np.asarray(self.bias_random_walk)
        if self.bias_tau is None:
            return 1.0, walk * math.sqrt(h)
        return math.exp(-h / self.bias_tau), walk * math.sqrt(
            -self.bias_tau / 2.0 * math.expm1(-2.0 * h / self.bias_tau)
        )


# -- the bank ---------------------------------------------------------------------------------------


class SensorBank:
    """The sensors of a flight, for a batch of ``n`` vehicles, turning outputs into readings.

    Parameters
    ----------
    sensors : the sensors; names unique, each channel claimed by at most one.
    output_names : the model's output names, in the column order of ``y``.
    n : number of vehicles (the leading axis of ``y``).
    seed : the root of every random stream (see the module docstring).
    block : most samples drawn ahead at once per sensor (speed and memory only, never the numbers).

    Raises
    ------
    ValueError
        On a channel that is not an output, a channel two sensors claim, or a repeated name.
    """

    def __init__(
        self,
        sensors: Sequence[Sensor],
        output_names: Sequence[str],
        n: int,
        seed: int | np.random.SeedSequence,
        *,
        block: int = 1024,
    ) -> None:
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"n (vehicles) must be an int >= 1, got {n!r}")
        self.sensors = tuple(sensors)
        self.output_names = tuple(output_names)
        self.n = int(n)
        self._root = seed_sequence(seed)
        self._block = block
        names = [s.name for s in self.sensors]
        repeated = sorted({name for name in names if names.count(name) > 1})
        if repeated:
            raise ValueError(f"sensor names repeat: {repeated}")
        keys = [zlib.crc32(name.encode()) for name in names]
        if len(set(keys)) != len(keys):
            raise ValueError(f"sensor names {names} collide in their random-stream keys; rename one")
        self._keys = keys
        column = {name: i for i, name in enumerate(self.output_names)}
        owner: dict[str, str] = {}
        self._columns: list[np.ndarray] = []
        for sensor in self.sensors:
            unknown = [c for c in sensor.channels if c not in column]
            if unknown:
                raise ValueError(f"sensor {sensor.name!r}: channels {unknown} are not outputs of the model")
            for channel in sensor.channels:
                if channel in owner:
                    raise ValueError(
                        f"channel {channel!r} is claimed by sensors {owner[channel]!r} and {sensor.name!r}"
                    )
                owner[channel] = sensor.name
            self._columns.append(np.array([column[c] for c in sensor.channels], dtype=np.intp))
        self._covered = np.array(sorted(column[c] for c in owner), dtype=np.intp)
        self._steps = [s.bias_step(1) for s in self.sensors]
        self._white = [s.white_sigma for s in self.sensors]
        self.reset()

    def reset(self) -> None:
        """Restart every sensor from the seed: same seed and same calls give the same readings."""
        self._t: float | None = None
        self._last_instant = [0] * len(self.sensors)
        self._bias = [np.tile(np.asarray(s.initial_bias), (self.n, 1)) for s in self.sensors]
        self._held = np.zeros((self.n, len(self.output_names)))
        self._streams = [
            GaussianStreams(
                child_seed(self._root, key), self.n, len(s.channels) * (2 if s.drifts else 1), self._block
            )
            for s, key in zip(self.sensors, self._keys, strict=True)
        ]

    @property
    def bias(self) -> dict[str, np.ndarray]:
        """Each sensor's current bias, ``(n, channels)`` (a copy), by sensor name."""
        return {s.name: b.copy() for s, b in zip(self.sensors, self._bias, strict=True)}

    @property
    def covered(self) -> np.ndarray:
        """Which outputs a sensor reads, ``(ny,)`` bool (the others pass through unchanged)."""
        mask = np.zeros(len(self.output_names), dtype=bool)
        mask[self._covered] = True
        return mask

    def plan(self, times: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What :meth:`sample` would do at each of ``times``, without the outputs: the same draws,
        bias steps and state afterwards, so that a later call continues where these left off.

        Returns ``(refresh, bias, noise)``: ``refresh`` (K, ny) bool, True where channel ``j`` takes a
        sample at ``times[k]``; there its reading is ``(y[:, j] + bias[k, :, j]) + noise[k, :, j]``
        (:meth:`sample`'s arithmetic, in its order; a single summed offset would round differently),
        and elsewhere a covered channel holds its last reading (:attr:`covered`; the others read
        ``y``). ``bias`` and ``noise`` are (K, n, ny), zero where nothing is sampled. The held
        readings themselves depend on ``y`` and are left to the caller, so a plan is not to be
        followed by :meth:`sample` calls without a :meth:`reset` in between.

        Raises
        ------
        ValueError
            If a time is not finite, or the times decrease (also against the previous call).
        """
        times = np.asarray(times, dtype=float)
        if times.ndim != 1 or not times.size:
            raise ValueError(f"times must be a non-empty 1-d sequence, got shape {times.shape}")
        if not np.all(np.isfinite(times)):
            raise ValueError(f"times must be finite, got {times[~np.isfinite(times)][0]}")
        if np.any(np.diff(times) < 0) or (self._t is not None and times[0] < self._t):
            raise ValueError(
                f"time went backwards in {times[0]!r} .. {times[-1]!r} (previous call at {self._t!r})"
            )
        count, ny = len(times), len(self.output_names)
        refresh = np.zeros((count, ny), dtype=bool)
        bias = np.zeros((count, self.n, ny))
        noise = np.zeros((count, self.n, ny))
        for i, sensor in enumerate(self.sensors):
            columns, width = self._columns[i], len(sensor.channels)
            instants = np.floor((times + TIME_TOLERANCE) * sensor.rate)  # sample's instants, elementwise
            previous = np.concatenate(([self._last_instant[i]], instants[:-1]))
            taken = instants > previous
            gaps = instants - previous
            if self._t is None:  # the first call samples at once, after one bias step
                taken[0], gaps[0] = True, 1
            rows = np.flatnonzero(taken)
            if not rows.size:
                continue
            z = self._streams[i].take(rows.size)
            steps = slice(None) if rows.size == count else rows  # (basic indexing is faster)
            refresh[np.ix_(rows, columns)] = True
            for channel, part in _runs(columns):
                noise[steps, :, channel] = self._white[i][part] * z[:, :, part]
                if sensor.drifts:
                    continue
                if np.any(self._bias[i][:, part]):
                    bias[steps, :, channel] = self._bias[i][None, :, part]
            if sensor.drifts:
                for r, row in enumerate(rows):
                    gap = int(gaps[row])
                    phi, sigma_b = self._steps[i] if gap == 1 else sensor.bias_step(gap)
                    self._bias[i] = phi * self._bias[i] + sigma_b * z[r, :, width:]
                    bias[row][:, columns] = self._bias[i]
            self._last_instant[i] = int(instants[rows[-1]])
        self._t = float(times[-1])
        return refresh, bias, noise

    def sample(self, t: float, y: np.ndarray) -> np.ndarray:
        """The readings at time ``t`` of the exact outputs ``y`` ``(n, ny)``, as a new ``(n, ny)`` array.

        Raises
        ------
        ValueError
            If ``y`` has the wrong shape, or ``t`` is not finite or earlier than the previous call.
        """
        y = np.asarray(y, dtype=float)
        if y.shape != (self.n, len(self.output_names)):
            raise ValueError(f"y must have shape {(self.n, len(self.output_names))}, got {y.shape}")
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t}")
        if self._t is not None and t < self._t:
            raise ValueError(f"time went backwards: t = {t!r} after t = {self._t!r}")
        first = self._t is None
        for i, sensor in enumerate(self.sensors):
            instant = math.floor((t + TIME_TOLERANCE) * sensor.rate)
            if first or instant > self._last_instant[i]:
                self._refresh(i, y, 1 if first else instant - self._last_instant[i])
                self._last_instant[i] = instant
        self._t = t
        reading = y.copy()
        reading[:, self._covered] = self._held[:, self._covered]
        return reading

    def _refresh(self, i: int, y: np.ndarray, steps: int) -> None:
        """Sensor ``i`` takes a reading after ``steps`` sample intervals of bias evolution."""
        sensor, columns = self.sensors[i], self._columns[i]
        width = len(sensor.channels)
        z = self._streams[i].next()
        if sensor.drifts:
            phi, sigma_b = self._steps[i] if steps == 1 else sensor.bias_step(steps)
            self._bias[i] = phi * self._bias[i] + sigma_b * z[:, width:]
        self._held[:, columns] = y[:, columns] + self._bias[i] + self._white[i] * z[:, :width]


def _runs(columns: np.ndarray) -> list[tuple[slice, slice]]:
    """``columns`` as runs of consecutive indices: (the run's columns, its positions in ``columns``)."""
    runs, start = [], 0
    for k in range(1, len(columns) + 1):
        if k == len(columns) or columns[k] != columns[k - 1] + 1:
            runs.append((slice(int(columns[start]), int(columns[k - 1]) + 1), slice(start, k)))
            start = k
    return runs


# -- presets and configuration ----------------------------------------------------------------------

_MICRO_G = 1e-6 * G0  # one micro-g (ug) in m/s^2
_MDPS = 1e-3 * DEG  # one millidegree per second in rad/s
# Assumed battery-monitor resolution: a 12-bit ADC on a 3.3 V reference behind a 1:11 voltage divider
# (an assumption typical of flight-controller power modules, not a datasheet value) resolves
# 3.3 * 11 / 4096 = 8.9 mV; we take one such step as the per-sample sigma.
_VOLTAGE_STEP = 3.3 * 11 / 4096

#: Noise values per preset and sensor kind, in SI units, each with its source. ``noise_density`` is
#: unit/sqrt(Hz); ``sigma`` is a per-sample standard deviation (``noise_density = sigma / sqrt(rate)``),
#: one number or one per channel name; ``bias_random_walk`` unit/s/sqrt(Hz); ``bias_tau`` s.
PRESETS: dict[str, dict] = {
    "mpu6000": {
        "source": "InvenSense MPU-6000/MPU-6050 Product Specification PS-MPU-6000A-00 rev 3.4, "
        "gyroscope rate noise spectral density and accelerometer power spectral density",
        "gyro": {"noise_density": 0.005 * DEG},  # 0.005 deg/s/sqrt(Hz)
        "accel": {"noise_density": 400 * _MICRO_G},  # 400 ug/sqrt(Hz)
    },
    "icm20602": {
        "source": "TDK InvenSense ICM-20602 datasheet DS-000176 rev 1.0, gyroscope rate noise spectral "
        "density and accelerometer noise spectral density",
        "gyro": {"noise_density": 4 * _MDPS},  # 4 mdps/sqrt(Hz)
        "accel": {"noise_density": 100 * _MICRO_G},  # 100 ug/sqrt(Hz)
    },
    "px4_iris": {
        "source": "PX4-SITL_gazebo-classic, models/iris/iris.sdf.jinja, rotors_gazebo_imu_plugin "
        "(gyroscope/accelerometer NoiseDensity, RandomWalk, BiasCorrelationTime)",
        "gyro": {"noise_density": 1.8665e-4, "bias_random_walk": 3.8785e-5, "bias_tau": 1000.0},
        "accel": {"noise_density": 1.86e-3, "bias_random_walk": 6e-3, "bias_tau": 300.0},
    },
    "assumed": {
        "source": "ASSUMED values, not from a datasheet: chosen to be plausible, replace them with "
        "your system's numbers",
        # Lab motion capture reports sub-millimetre jitter; 1 mm and 1 mrad per sample are a
        # deliberately pessimistic round number. A quaternion component moves by half the angle.
        "mocap": {
            "sigma": {"mocap_X": 1e-3, "mocap_Y": 1e-3, "mocap_Z": 1e-3}
            | {f"mocap_{a}": 1e-3 for a in ("phi", "theta", "psi")}
            | {f"mocap_q{a}": 0.5e-3 for a in "wxyz"},
        },
        # Rotor speed from ESC telemetry or an optical sensor: 2 rad/s (about 20 rpm) per sample.
        "rpm": {"sigma": 2.0},
        # Battery monitor: one ADC step of voltage (see _VOLTAGE_STEP) and 0.1 A of current.
        "battery": {"sigma": {"V_batt": _VOLTAGE_STEP, "I_batt": 0.1}},
    },
}

_OMEGA_MEAS = re.compile(r"Omega\d+_meas")

#: Sensor kinds of the configuration and which outputs each reads.
KINDS: dict[str, str] = {
    "gyro": "gyro_*",
    "accel": "accel_*",
    "mocap": "mocap_*",
    "rpm": "Omega<i>_meas",
    "battery": "V_batt, I_batt",
}


def _kind_channels(kind: str, output_names: Sequence[str]) -> tuple[str, ...]:
    match kind:
        case "gyro" | "accel" | "mocap":
            return tuple(name for name in output_names if name.startswith(f"{kind}_"))
        case "rpm":
            return tuple(name for name in output_names if _OMEGA_MEAS.fullmatch(name))
        case _:
            return tuple(name for name in output_names if name in ("V_batt", "I_batt"))


_KEYS = ("preset", "rate", "noise_density", "sigma", "bias_random_walk", "bias_tau", "initial_bias")


def _channel_values(value: object, what: str, channels: tuple[str, ...]) -> object:
    """A preset's value keyed by channel name -> one value per channel; anything else unchanged."""
    if not isinstance(value, Mapping):
        return value
    missing = [c for c in channels if c not in value]
    if missing:
        raise ValueError(f"{what}: no value for channels {missing}")
    return [value[c] for c in channels]


def _sensor_from_table(kind: str, table: object, output_names: Sequence[str]) -> Sensor:
    where = f"sensors.{kind}"
    if kind not in KINDS:
        raise ValueError(f"{where}: unknown sensor kind {shown(kind)}{did_you_mean(kind, KINDS)} (known: {', '.join(KINDS)})")
    if not isinstance(table, Mapping):
        raise ValueError(f"{where}: expected a table of settings, got {shown(table)}")  # noqa: TRY004
    unknown = sorted(set(table) - set(_KEYS))
    if unknown:
        raise ValueError(f"{where}: unknown key {shown(unknown[0])}{did_you_mean(unknown[0], _KEYS)} (known: {', '.join(_KEYS)})")
    channels = _kind_channels(kind, output_names)
    if not channels:
        raise ValueError(f"{where}: the model has no {KINDS[kind]} outputs for this sensor")
    settings: dict[str, object] = {}
    sources = []
    if "preset" in table:
        preset = table["preset"]
        if preset not in PRESETS:
            raise ValueError(f"{where}.preset: unknown preset {shown(preset)}{did_you_mean(preset, PRESETS)} (known: {', '.join(PRESETS)})")
        if kind not in PRESETS[preset]:
            have = [k for k in PRESETS[preset] if k != "source"]
            raise ValueError(
                f"{where}.preset: preset {shown(preset)} has no {shown(kind)} values (it has {', '.join(have)})"
            )
        settings |= PRESETS[preset][kind]
        sources.append(f"preset {shown(preset)}: {PRESETS[preset]['source']}")
    explicit = {key: table[key] for key in _KEYS[1:] if key in table}
    if explicit:
        sources.append(f"set in the configuration: {', '.join(explicit)}")
    if "noise_density" in explicit or "sigma" in explicit:
        settings.pop("noise_density", None)
        settings.pop("sigma", None)
    settings |= explicit
    if "rate" not in settings:
        raise ValueError(f"{where}: missing key 'rate' (samples per second)")
    rate = settings.pop("rate")
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not math.isfinite(rate) or rate <= 0:
        raise ValueError(f"{where}.rate: must be a positive number of samples per second, got {shown(rate)}")
    if "noise_density" in settings and "sigma" in settings:
        raise ValueError(f"{where}: give noise_density or sigma, not both")
    if "sigma" in settings:
        sigma = _channel_values(settings.pop("sigma"), f"{where}.sigma", channels)
        sigma = _per_channel(sigma, f"{where}.sigma", channels, 0.0)
        settings["noise_density"] = tuple(s / math.sqrt(rate) for s in sigma)
    if "noise_density" not in settings:
        raise ValueError(f"{where}: missing key 'noise_density' (or 'sigma', or a 'preset')")
    tau = settings.get("bias_tau")
    if isinstance(tau, float) and math.isinf(tau) and tau > 0:
        settings["bias_tau"] = None  # TOML has no null: bias_tau = inf is a pure random walk
    for key in ("noise_density", "bias_random_walk", "initial_bias"):
        if key in settings:
            settings[key] = _channel_values(settings[key], f"{where}.{key}", channels)
    try:
        return Sensor(kind, channels, float(rate), source="; ".join(sources), **settings)
    except ValueError as error:
        raise ValueError(f"{where}: {str(error).removeprefix(f'Sensor {shown(kind)}: ')}") from None


def from_config(cfg: Mapping, output_names: Sequence[str]) -> list[Sensor]:
    """The sensors of a ``[sensors]`` table, one per kind, reading the model's outputs.

    Each key is a sensor kind (:data:`KINDS`: ``gyro``, ``accel``, ``mocap``, ``rpm``, ``battery``),
    its table the settings: ``rate`` (Hz, required), a ``preset`` (:data:`PRESETS`) and/or explicit
    ``noise_density`` or per-sample ``sigma``, ``bias_random_walk``, ``bias_tau`` (``inf`` for a
    pure random walk), ``initial_bias``; explicit keys override the preset. For example (TOML)::

        [sensors.gyro]
        preset = "mpu6000"
        rate = 1000
        [sensors.mocap]
        preset = "assumed"
        rate = 100

    Raises
    ------
    ValueError
        Naming the key and the problem: unknown kind, key or preset, a kind the model has no
        outputs for, a missing or non-positive rate, a negative density, a wrong number of values.
    """
    if not isinstance(cfg, Mapping):
        raise ValueError(f"sensors: expected a table of sensor kinds, got {shown(cfg)}")  # noqa: TRY004
    return [_sensor_from_table(str(kind), table, output_names) for kind, table in cfg.items()]
