"""The generated EKF in the loop: a scenario's ``[estimator]`` table, and the filter of a flight.

::

    [estimator]
    type = "ekf"
    groups = { imu = 500, mocap = 100 }     # sensor groups fused, each at its rate (Hz)
    initial = { X = 0.05, rot_z = 0.1 }     # 1-sigma of the initial error, per error coordinate
    process = { X_dot = 0.5 }               # process noise density, per error coordinate (unit/sqrt(s))
    biases = true                           # estimate the gyroscope's and accelerometer's biases too

The filter is the model's generated C EKF (``<model>_ekf.c``, compiled into the simulation
library): it predicts over every control period with the commands the plant was given (the wind
it does not know: zero), fuses each group at its rate with the sensors' readings, and the
controller reads the estimate in place of the state (the outputs stay the sensors'). The filter's
R is the sensors' own white noise (``[sensors]``: sigma^2 per channel; a measured quaternion's
rotation vector, twice a component's sigma); Q is ``diag(process^2 dt)`` per period. The estimate
starts at the true initial state with the covariance ``diag(initial^2)``. The defaults
(:data:`INITIAL`, :data:`PROCESS`) are by the coordinate's kind; a group's rate must be a whole
number of control periods. The sensors' biases are the model's parameters (the filter estimates
none), so a drifting bias shows in the NEES, unless ``biases = true``: the filter of
``<model>_ekf_bias.c`` then carries the gyroscope's and accelerometer's biases as random-walk states
(their initial estimate the parameters' values), and the NEES reads the sensors' true bias (the
parameter plus the sensor bank's own).

Recorded at the flight's record instants (:class:`Estimates`): the estimate, each error coordinate's
standard deviation, the NEES of the true state's error, and each group's latest NIS.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from derive.estimator.ekf import GROUPS, Filter, ekf
from derive.model import Model
from derive.sim.config import table_type
from derive.wording import did_you_mean, shown

__all__ = ["INITIAL", "PROCESS", "Estimates", "Estimator", "EstimatorConfig", "error", "from_config", "variances"]

_KEYS = ("type", "groups", "initial", "process", "biases")
#: Default 1-sigma of the initial error by coordinate kind (m, rad, m/s, rad/s, rad/s, soc).
INITIAL = {"position": 0.05, "attitude": 0.05, "velocity": 0.1, "rate": 0.05, "rotor": 5.0, "other": 0.01,
           "gyro_bias": 0.01, "accel_bias": 0.1}
#: Default process noise density by coordinate kind (unit/sqrt(s)): the unmodelled forces and torques.
PROCESS = {"position": 0.01, "attitude": 0.01, "velocity": 0.1, "rate": 0.2, "rotor": 5.0, "other": 0.001,
           "gyro_bias": 1e-4, "accel_bias": 1e-3}


def _kind(name: str) -> str:
    if name.startswith(("gyro_bias_", "accel_bias_")):
        return name.rsplit("_", 1)[0]
    if name in ("X", "Y", "Z"):
        return "position"
    if name in ("phi", "theta", "psi", "rot_x", "rot_y", "rot_z"):
        return "attitude"
    if name.endswith("_dot") and name[:-4] in ("X", "Y", "Z"):
        return "velocity"
    if name in ("p", "q", "r") or name.endswith("_dot"):
        return "rate"
    if name.startswith("Omega"):
        return "rotor"
    return "other"


@dataclass(frozen=True)
class EstimatorConfig:
    """A validated ``[estimator]`` table for one model: the groups' rates, and the initial and process
    standard deviations per error coordinate."""

    groups: dict[str, float]
    initial: np.ndarray
    process: np.ndarray
    biases: bool = False


def _sigmas(table: object, where: str, names: tuple[str, ...], defaults: Mapping[str, float]) -> np.ndarray:
    values = np.array([defaults[_kind(n)] for n in names])
    if table is None:
        return values
    if not isinstance(table, Mapping):
        raise ValueError(f"{where}: expected a table of error coordinates, got {shown(table)}")  # noqa: TRY004
    for key, value in table.items():
        if key not in names:
            raise ValueError(f"{where}.{key}: not an error coordinate{did_you_mean(key, names)}; they are {', '.join(names)}")
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
            raise ValueError(f"{where}.{key}: expected a positive number, got {shown(value)}")
        values[names.index(key)] = float(value)
    return values


def from_config(cfg: Mapping, model: Model, control_rate: float) -> EstimatorConfig:
    """The ``[estimator]`` table of a scenario flying ``model`` at ``control_rate`` (Hz), checked.

    Raises
    ------
    ValueError
        Naming the key and the problem: an unknown key or type, a model without an EKF, a group the
        model does not measure, a rate that is no whole number of control periods.
    """
    table_type(cfg, "estimator", {"ekf": None})
    unknown = [k for k in cfg if k not in _KEYS]
    if unknown:
        raise ValueError(f"estimator.{unknown[0]}: unknown key{did_you_mean(unknown[0], _KEYS)}; [estimator] takes {', '.join(_KEYS)}")
    biases = cfg.get("biases", False)
    if not isinstance(biases, bool):
        raise ValueError(f"estimator.biases: expected true or false, got {shown(biases)}")  # noqa: TRY004
    try:
        flt = ekf(model, biases)
    except ValueError as exc:
        where = "estimator.biases" if biases and "bias" in str(exc) else "estimator"
        raise ValueError(f"{where}: {exc}") from None
    groups = cfg.get("groups")
    if not isinstance(groups, Mapping) or not groups:
        raise ValueError(f"estimator.groups: expected a table of sensor groups and rates, like {{ imu = 500 }}, got {shown(groups)}")
    measured = [g.name for g in flt.groups]
    rates = {}
    for name, rate in groups.items():
        where = f"estimator.groups.{name}"
        if name not in measured:
            known = f"; {model.name} measures {', '.join(measured)}" if name in GROUPS else did_you_mean(name, measured)
            raise ValueError(f"{where}: not a sensor group of {model.name}{known}")
        if isinstance(rate, bool) or not isinstance(rate, int | float) or not math.isfinite(rate) or rate <= 0:
            raise ValueError(f"{where}: expected a rate in Hz > 0, got {shown(rate)}")
        periods = control_rate / rate
        if abs(periods - round(periods)) > 1e-9 or round(periods) < 1:
            raise ValueError(f"{where}: {rate:g} Hz is not the control rate {control_rate:g} Hz divided by a whole number")
        rates[name] = float(rate)
    return EstimatorConfig(rates, _sigmas(cfg.get("initial"), "estimator.initial", flt.error_names, INITIAL),
                           _sigmas(cfg.get("process"), "estimator.process", flt.error_names, PROCESS), biases)  # fmt: skip


def variances(flt: Filter, group: str, sensors) -> np.ndarray:
    """R of ``group`` from the white noise of the sensors (a :class:`derive.sim.sensors.SensorBank`; a
    measured quaternion's rotation vector: twice the sigma of its vector part's component)."""
    if sensors is None:
        raise ValueError(f"estimator.groups.{group}: the filter takes its R from [sensors], which this scenario has none of")
    sigma = {}
    for sensor in sensors.sensors:
        for channel, s in zip(sensor.channels, sensor.white_sigma, strict=True):
            sigma[channel] = float(s)
    out = []
    for name in flt.group(group).residuals:
        base, rot, axis = name.rpartition("_rot_")
        channel = f"{base}_q{axis}" if rot else name
        if channel not in sigma:
            raise ValueError(f"estimator.groups.{group}: no sensor in [sensors] reads {channel}")
        s = 2 * sigma[channel] if rot else sigma[channel]
        if s <= 0:
            raise ValueError(f"estimator.groups.{group}: {channel} has no noise; the filter needs R > 0")
        out.append(s * s)
    return np.array(out)


def _product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of (n, 4) quaternions, scalar first."""
    w1, v1, w2, v2 = a[:, :1], a[:, 1:], b[:, :1], b[:, 1:]
    return np.hstack([w1 * w2 - np.sum(v1 * v2, axis=1, keepdims=True), w1 * v2 + w2 * v1 + np.cross(v1, v2)])


def error(flt: Filter, x: np.ndarray, x_hat: np.ndarray) -> np.ndarray:
    """The error coordinates e of the truth ``x`` about the estimate ``x_hat`` (both (n, nx)):
    ``x = x_hat (+) e``, the attitude's as the rotation vector of ``q_hat^-1 (x) q`` (exact logarithm)."""
    n = x.shape[0]
    e = np.zeros((n, flt.ne))
    for i in range(x.shape[1]):
        if i not in flt.quaternion:
            e[:, flt.error_index(i)] = x[:, i] - x_hat[:, i]
    if flt.quaternion:
        q = list(flt.quaternion)
        r = _product(x_hat[:, q] * np.array([1.0, -1.0, -1.0, -1.0]), x[:, q])
        r *= np.where(r[:, :1] < 0, -1.0, 1.0)
        norm = np.linalg.norm(r[:, 1:], axis=1, keepdims=True)
        half = np.arctan2(norm, r[:, :1])
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(norm > 1e-12, 2 * half / norm, 2.0)
        e[:, list(flt.rotation)] = scale * r[:, 1:]
    return e


@dataclass(frozen=True, eq=False)
class Estimates:
    """What the filter recorded, at the flight's record instants ``t`` (K,).

    Attributes
    ----------
    names : the error coordinates; ``state_names`` the estimate's.
    x : (K, n, nx) the estimate.
    std : (K, n, ne) each error coordinate's standard deviation, sqrt(P_ii).
    error : (K, n, ne) the true state's error about the estimate (:func:`error`).
    nees : (K, n) the NEES of the true state's error, e^T P^-1 e.
    nis : group -> (K, n) its latest NIS (NaN before its first update).
    nis_mean : group -> (n,) the mean NIS over all its updates; ``updates`` their number; ``rejected``
        how many the gate refused, per vehicle.
    dof : group -> the degrees of freedom of its NIS (its residual's entries).
    """

    names: tuple[str, ...]
    state_names: tuple[str, ...]
    t: np.ndarray
    x: np.ndarray
    std: np.ndarray
    error: np.ndarray
    nees: np.ndarray
    nis: dict[str, np.ndarray]
    nis_mean: dict[str, np.ndarray]
    updates: dict[str, int]
    rejected: dict[str, np.ndarray]
    dof: dict[str, int]


class Estimator:
    """The EKF of ``n`` vehicles of ``model`` in a flight (the module docstring), through the
    simulation library's compiled C (``lib``)."""

    def __init__(self, model: Model, config: EstimatorConfig, lib: ctypes.CDLL, n: int, control_rate: float,
                 sensors) -> None:  # fmt: skip
        self.model, self.filter, self.config, self.lib, self.n = model, ekf(model, config.biases), config, lib, n
        self.sensors = sensors
        self.dt = 1.0 / control_rate
        self.every = {g: round(control_rate / rate) for g, rate in config.groups.items()}
        self.Q = np.diag(config.process**2 * self.dt).ravel()
        self.rows = {g: np.array([model.output_names.index(o) for o in self.filter.group(g).outputs]) for g in config.groups}
        self.R = {g: variances(self.filter, g, sensors) for g in config.groups}
        self.wind = [i for i, name in enumerate(model.input_names) if name.startswith("wind_")]
        self._ptr = ctypes.POINTER(ctypes.c_double)
        self._functions = {}  # looked up once: predict and the updates run every control period
        for name in ("predict", *(f"update_{g}" for g in config.groups)):
            self._functions[name] = getattr(lib, f"{self.filter.prefix}_{name}")
            self._functions[name].restype = None

    def _call(self, name: str, *args) -> None:
        self._functions[name](*[a.ctypes.data_as(self._ptr) if isinstance(a, np.ndarray) else ctypes.c_double(a) for a in args])

    def _inputs(self, u: np.ndarray) -> np.ndarray:
        """The inputs as the filter sees them: the wind it does not know zeroed."""
        out = np.array(u, dtype=float)
        out[:, self.wind] = 0.0
        return out

    def start(self, x0: np.ndarray, params: np.ndarray) -> None:
        """The estimate at the true initial state ``x0`` (n, nx), P = diag(initial^2); estimated biases
        start at the parameters' values."""
        self.p = np.ascontiguousarray(params, dtype=float)
        self.x = np.hstack([np.array(x0, dtype=float), self.p[:, self._bias_columns()]])
        self.P = np.tile(np.diag(self.config.initial**2).ravel(), (self.n, 1))
        self.nis_now = {g: np.full(self.n, np.nan) for g in self.config.groups}
        self._sum = {g: np.zeros(self.n) for g in self.config.groups}
        self._rejected = {g: np.zeros(self.n, dtype=int) for g in self.config.groups}
        self._count = dict.fromkeys(self.config.groups, 0)
        self._records: list[tuple] = []

    def predict(self, u: np.ndarray) -> None:
        """One control period with the inputs ``u`` (n, nu) held (wind zeroed)."""
        x_out, P_out = np.empty(self.filter.nx), np.empty(self.filter.ne**2)
        u = self._inputs(u)
        for i in range(self.n):
            self._call("predict", np.ascontiguousarray(self.x[i]), np.ascontiguousarray(self.P[i]), u[i],
                       np.ascontiguousarray(self.p[i]), self.dt, self.Q, x_out, P_out)  # fmt: skip
            self.x[i], self.P[i] = x_out, P_out

    def update(self, k: int, y: np.ndarray, u: np.ndarray) -> None:
        """At control instant ``k``: fuse every group due, from the readings ``y`` (n, ny)."""
        x_out, P_out, nis = np.empty(self.filter.nx), np.empty(self.filter.ne**2), np.empty(1)
        u = self._inputs(u)
        for group, every in self.every.items():
            if k % every:
                continue
            self._count[group] += 1
            for i in range(self.n):
                self._call(f"update_{group}", np.ascontiguousarray(self.x[i]), np.ascontiguousarray(self.P[i]), u[i],
                           np.ascontiguousarray(y[i, self.rows[group]]), np.ascontiguousarray(self.p[i]), self.R[group],
                           x_out, P_out, nis)  # fmt: skip
                self.x[i], self.P[i] = x_out, P_out
                self.nis_now[group][i] = nis[0]
                self._sum[group][i] += nis[0]
                self._rejected[group][i] += int(nis[0] > self.filter.group(group).gate)

    def _bias_columns(self) -> list[int]:
        return [self.model.param_names.index(b) for b in self.filter.biases]

    def true_biases(self) -> np.ndarray:
        """(n, biases) the sensors' true bias of each estimated one: the parameter plus the sensor
        bank's own (initial and drifting) bias of that channel."""
        out = self.p[:, self._bias_columns()].copy()
        drift = self.sensors.bias if self.sensors is not None else {}
        for k, name in enumerate(self.filter.biases):
            channel = name.replace("_bias", "")
            for sensor in self.sensors.sensors if self.sensors is not None else ():
                if channel in sensor.channels:
                    out[:, k] += drift[sensor.name][:, sensor.channels.index(channel)]
        return out

    def record(self, t: float, x_true: np.ndarray) -> None:
        ne = self.filter.ne
        P = self.P.reshape(self.n, ne, ne)
        truth = np.hstack([x_true, self.true_biases()]) if self.filter.biases else x_true
        e = error(self.filter, truth, self.x)
        with np.errstate(invalid="ignore"):
            try:
                nees = np.einsum("ni,ni->n", e, np.linalg.solve(P, e[..., None])[..., 0])
            except np.linalg.LinAlgError:
                nees = np.full(self.n, np.nan)
        std = np.sqrt(np.clip(np.diagonal(P, axis1=1, axis2=2), 0.0, None))
        self._records.append((t, self.x.copy(), std, e, nees, {g: v.copy() for g, v in self.nis_now.items()}))

    def estimates(self) -> Estimates:
        t = np.array([r[0] for r in self._records])
        groups = list(self.config.groups)
        return Estimates(
            self.filter.error_names, self.filter.state_names, t, np.array([r[1] for r in self._records]),
            np.array([r[2] for r in self._records]), np.array([r[3] for r in self._records]),
            np.array([r[4] for r in self._records]), {g: np.array([r[5][g] for r in self._records]) for g in groups},
            {g: self._sum[g] / max(self._count[g], 1) for g in groups}, dict(self._count),
            {g: self._rejected[g].copy() for g in groups}, {g: len(self.filter.group(g).residuals) for g in groups},
        )  # fmt: skip
