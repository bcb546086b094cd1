"""The result of a simulated flight: named signals over time, and the CSV file that holds them."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from derive.files import write_atomic
from derive.sim.record import csv_columns, csv_header, csv_rows

__all__ = ["DIVERGED", "Result", "diverged_reason", "euler_from_quaternion", "write_csv"]

_EULER = ("phi", "theta", "psi")
#: What :attr:`Result.reason` says when a state stopped being finite.
DIVERGED = "the state stopped being finite"


def euler_from_quaternion(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZYX Euler angles (phi, theta, psi) of scalar-first quaternions (..., 4), body to world.

    ``R = Rz(psi) Ry(theta) Rx(phi)`` (Diebel 2006, eq. 290); the quaternions are normalized first
    (a zero one gives NaN); phi and psi in [-pi, pi], theta in [-pi/2, pi/2] (``asin`` of an argument
    clipped to [-1, 1]).
    """
    q = np.asarray(q, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    phi = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    psi = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


@dataclass(frozen=True, eq=False)
class Result:
    """Recorded samples of ``n`` vehicles flown together.

    Attributes
    ----------
    model : the model's name.
    t : (K,) sample times (s).
    x : (K, n, nx) states at ``t``.
    u : (K, n, nu) inputs applied from ``t`` on (held until the next control sample), wind included.
    y : (K, n, ny) outputs at ``t`` as the sensors delivered them (noise, bias, sample and hold).
    state_names, input_names, output_names : the model's generated names.
    params : (n, npar) the parameters flown.
    reason : why the flight ended (the scenario's end, a battery cut-off or an empty battery, a
        diverged state).
    ended : (n,) time (s) at which each vehicle's flight ended (the last sample time when it flew
        to the end).
    estimates : what the EKF of a scenario's ``[estimator]`` recorded (:class:`derive.sim.estimator.Estimates`),
        or None without one.
    """

    model: str
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    params: np.ndarray
    reason: str
    ended: np.ndarray
    estimates: object = None

    @property
    def diverged(self) -> bool:
        """The flight ended because a state stopped being finite (:func:`diverged_reason`)."""
        return DIVERGED in self.reason

    @property
    def n(self) -> int:
        return int(self.x.shape[1])

    def names(self) -> tuple[str, ...]:
        """Every signal in CSV order: states, inputs, outputs (an output named like a state or an
        input is left out: it is the same signal)."""
        return csv_columns(self.state_names, self.input_names, self.output_names)[0]

    def signal(self, name: str, vehicle: int = 0) -> np.ndarray:
        """The samples (K,) of the state, input or output ``name`` of one vehicle (and, for quaternion
        models, the ZYX Euler angles ``phi``, ``theta``, ``psi`` of the attitude)."""
        return self._samples(name, vehicle)

    def signals(self, name: str) -> np.ndarray:
        """The samples (K, n) of ``name`` (as :meth:`signal` names it) of every vehicle."""
        return self._samples(name, slice(None))

    def _samples(self, name: str, vehicles: int | slice) -> np.ndarray:
        for names, data in ((self.state_names, self.x), (self.input_names, self.u), (self.output_names, self.y)):
            if name in names:
                return data[:, vehicles, names.index(name)]
        if name in _EULER and "qw" in self.state_names:  # quaternion models: the ZYX angles of the attitude
            q = self.x[:, vehicles][..., [self.state_names.index(c) for c in ("qw", "qx", "qy", "qz")]]
            return euler_from_quaternion(q)[_EULER.index(name)]
        raise KeyError(f"{self.model}: no signal {name!r}; signals are {', '.join(self.names())}")

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signal(name)

    def final(self, name: str) -> np.ndarray:
        """The last sample of ``name`` for every vehicle, (n,)."""
        return np.array([self.signal(name, i)[-1] for i in range(self.n)])


def diverged_reason(vehicle: int, t: float) -> str:
    """The end of a flight at a state that stopped being finite, in words (both loops say it alike)."""
    return f"vehicle {vehicle}: {DIVERGED} at t = {t:g} s"


def write_csv(result: Result, path: Path, vehicle: int = 0) -> Path:
    """``path``: first column ``t``, then every state, input and output by its generated name.

    Numbers are written with ``repr`` precision (round-trip exact); the file is written atomically,
    with the mode a plain ``open()`` gives (:mod:`derive.files`).
    """
    names = result.names()
    columns = np.column_stack([result.signal(name, vehicle) for name in names]) if names else np.empty((len(result.t), 0))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic(path, csv_header(names) + csv_rows(result.t, columns))
