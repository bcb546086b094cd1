"""The interface of a wind profile, and the deterministic ones: constant wind, the 1 - cosine gust, a sum.

Every profile answers one question, the wind velocity at time ``t`` at the vehicles' positions::

    profile.reset(n, seed)             # before a flight: n vehicles, the random streams
    w = profile.update(t, position)    # position (n, 3) m, NED -> wind velocity (n, 3) m/s, NED

World frame NED (X north, Y east, Z down), SI units, a leading vehicle axis of length ``n``.

Time: calls come at non-decreasing ``t``; a decreasing ``t`` raises ValueError. Random profiles
(:class:`~derive.sim.dryden.Dryden`) advance their filter by the time elapsed since the previous
call, rounded to whole nanoseconds, with the exact discretization for that step (a fixed step gives
one discretization, computed once); a call at the same ``t`` returns the same wind.

Randomness is never global: :meth:`WindProfile.reset` takes the seed, and the same seed with the
same calls gives the same numbers bit for bit. :class:`Sum` hands each of its profiles its own child
seed (by position), and :class:`~derive.sim.dryden.Dryden` gives each vehicle its own stream
(:class:`~derive.sim.noise.GaussianStreams`): a vehicle's driving noise does not depend on the
batch size, and no number depends on the block size the noise is drawn in.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Sequence

import numpy as np

from derive.sim.noise import child_seed, seed_sequence
from derive.wording import shown

__all__ = ["ConstantWind", "Gust", "Sum", "WindProfile"]


# Every invalid argument raises ValueError, a wrong type included: the scenario loader reports
# ValueError with the file name (hence the noqa: TRY004 on the type checks).
def _number(value: object, name: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} must be a number, got {shown(value)}")  # noqa: TRY004
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {shown(value)}")
    if positive and value <= 0:
        raise ValueError(f"{name} must be > 0, got {shown(value)}")
    return float(value)


def _vector3(value: object, name: str, *, positive: bool = False) -> np.ndarray:
    if isinstance(value, str) or not isinstance(value, Sequence | np.ndarray):
        raise ValueError(f"{name} must be a list of 3 numbers, got {shown(value)}")  # noqa: TRY004
    if len(value) != 3:
        raise ValueError(f"{name} must have 3 components, got {len(value)}: {shown(list(value))}")
    return np.array([_number(v, f"{name}[{i}]", positive=positive) for i, v in enumerate(value)])


class WindProfile(abc.ABC):
    """The interface of a wind profile: :meth:`reset` before a flight, :meth:`update` each step."""

    def __init__(self) -> None:
        self._n: int | None = None
        self._t: float | None = None

    def reset(self, n: int, seed: int | np.random.SeedSequence) -> None:
        """Start a flight of ``n`` vehicles; random profiles restart their streams from ``seed``.

        Deterministic profiles ignore the seed (it is still checked).
        """
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"n (vehicles) must be an int >= 1, got {n!r}")
        self._n, self._t = int(n), None
        self._restart(self._n, seed_sequence(seed))

    def update(self, t: float, position: np.ndarray) -> np.ndarray:
        """The wind velocity ``(n, 3)`` (m/s, NED) at time ``t`` (s) at ``position`` ``(n, 3)`` (m, NED).

        Raises
        ------
        ValueError
            If ``t`` is not finite or earlier than the previous call's, or ``position`` is not ``(n, 3)``.
        """
        t = _number(t, "t")
        position = np.asarray(position, dtype=float)
        if (
            position.ndim != 2
            or position.shape[1] != 3
            or (self._n is not None and position.shape[0] != self._n)
        ):
            expected = "(n, 3)" if self._n is None else f"({self._n}, 3)"
            raise ValueError(f"position must have shape {expected}, got {position.shape}")
        if self._t is not None and t < self._t:
            raise ValueError(f"time went backwards: t = {t!r} after t = {self._t!r}")
        wind = self._wind(t, position)
        self._t = t
        return wind

    def update_many(self, times: Sequence[float] | np.ndarray, position: np.ndarray) -> np.ndarray:
        """:meth:`update` at each of ``times`` in turn, all at ``position``: the winds ``(K, n, 3)``.

        The same numbers, and the same state afterwards, as the calls one by one; profiles without
        state compute them as arrays. The built-in profiles ignore the position, so a flight can
        evaluate them ahead (:mod:`derive.sim.c_loop`).

        Raises
        ------
        ValueError
            As :meth:`update`, for any of the times.
        """
        times = np.asarray(times, dtype=float)
        if times.ndim != 1 or not times.size:
            raise ValueError(f"times must be a non-empty 1-d sequence, got shape {times.shape}")
        if not np.all(np.isfinite(times)) or np.any(np.diff(times) < 0):
            raise ValueError(f"times must be finite and non-decreasing, got {times[0]!r} .. {times[-1]!r}")
        first = self.update(float(times[0]), position)  # checks the position and the order, sets _t
        out = np.empty((len(times), *first.shape))
        out[0] = first
        if len(times) > 1:
            out[1:] = self._wind_many(times[1:], np.asarray(position, dtype=float))
            self._t = float(times[-1])
        return out

    def _wind_many(self, times: np.ndarray, position: np.ndarray) -> np.ndarray:
        """:meth:`_wind` at each of ``times`` (valid, non-decreasing), in order."""
        return np.stack([self._wind(t, position) for t in times.tolist()])

    def _restart(self, n: int, seed: np.random.SeedSequence) -> None:
        """Set up the random state of a flight (deterministic profiles have none)."""

    @abc.abstractmethod
    def _wind(self, t: float, position: np.ndarray) -> np.ndarray:
        """The wind at a valid, non-decreasing ``t``."""


class ConstantWind(WindProfile):
    """The same wind everywhere, at all times.

    Parameters
    ----------
    velocity : wind velocity (m/s), NED components (north, east, down).
    """

    def __init__(self, velocity: Sequence[float]) -> None:
        super().__init__()
        self.velocity = _vector3(velocity, "velocity")

    def __repr__(self) -> str:
        return f"ConstantWind(velocity={self.velocity.tolist()})"

    def _wind(self, t: float, position: np.ndarray) -> np.ndarray:
        return np.tile(self.velocity, (position.shape[0], 1))

    def _wind_many(self, times: np.ndarray, position: np.ndarray) -> np.ndarray:
        return np.tile(self.velocity, (len(times), position.shape[0], 1))


class Gust(WindProfile):
    """A discrete "1 - cosine" gust, the same at every position::

        v(t) = amplitude / 2 (1 - cos(2 pi (t - start) / duration))   for start <= t <= start + duration
        v(t) = 0                                                       otherwise

    It rises from 0 to ``amplitude`` at ``start + duration / 2`` and falls back to 0, continuous with
    a continuous slope. MIL-F-8785C (5 Nov 1980), 3.7.3, defines the discrete gust over distance x
    as (V_m / 2)(1 - cos(pi x / d_m)) for 0 <= x <= d_m and V_m beyond: the rise alone, d_m the
    length over which it builds up. This pulse is that rise (with d_m = V duration / 2 at airspeed V,
    x = V (t - start)) followed by its mirror image, the full-bump form of 14 CFR 25.341(a)(2),
    U = (U_ds / 2)(1 - cos(pi s / H)) for 0 <= s <= 2H, written in time (2H = V duration).

    One gust per vehicle: ``start`` and ``duration`` may be ``n`` numbers and ``amplitude`` ``n``
    vectors (a sweep's runs, :mod:`derive.sweep.spec`), any of them one value for all; vehicle ``j``
    then flies the gust of its own values, bit for bit the gust of those values flown alone (the
    same arithmetic, ``math.cos`` included), whatever the batch.

    Parameters
    ----------
    start : time the gust begins (s): a number, or one per vehicle.
    duration : time it lasts (s), > 0: a number, or one per vehicle.
    amplitude : peak wind velocity (m/s), NED components: 3 numbers, or 3 per vehicle (``(n, 3)``).
    """

    def __init__(self, start: float | Sequence[float], duration: float | Sequence[float],
                 amplitude: Sequence[float] | Sequence[Sequence[float]]) -> None:  # fmt: skip
        super().__init__()
        self.start = _per_vehicle(start, "start", _number)
        self.duration = _per_vehicle(duration, "duration", lambda v, name: _number(v, name, positive=True))
        self.amplitude = _per_vehicle(amplitude, "amplitude", _vector3, depth=2)
        self.vehicles = _vehicles(self.start, self.duration, self.amplitude)

    def __repr__(self) -> str:
        shown_ = [v.tolist() if isinstance(v, np.ndarray) else v for v in (self.start, self.duration, self.amplitude)]
        return f"Gust(start={shown_[0]}, duration={shown_[1]}, amplitude={shown_[2]})"

    def _restart(self, n: int, seed: np.random.SeedSequence) -> None:
        if self.vehicles is not None and self.vehicles != n:
            raise ValueError(f"Gust: values for {self.vehicles} vehicles, reset for {n}")

    def _shape(self, t: float) -> float:
        phase = (t - self.start) / self.duration
        return 0.5 * (1.0 - math.cos(2.0 * math.pi * phase)) if 0.0 <= phase <= 1.0 else 0.0

    def _shapes(self, times: np.ndarray) -> np.ndarray:
        """(K, n) the shape of every vehicle's gust at each of ``times``: :meth:`_shape`'s arithmetic
        element by element (``math.cos`` where the gust blows, so no number depends on the array)."""
        phase = (times[:, None] - self.start) / self.duration
        active = (phase >= 0.0) & (phase <= 1.0)
        shapes = np.zeros(phase.shape)
        shapes[active] = [0.5 * (1.0 - math.cos(2.0 * math.pi * p)) for p in phase[active].tolist()]
        return shapes

    def _wind(self, t: float, position: np.ndarray) -> np.ndarray:
        if self.vehicles is not None:
            return self._wind_many(np.array([t]), position)[0]
        return np.tile(self._shape(t) * self.amplitude, (position.shape[0], 1))

    def _wind_many(self, times: np.ndarray, position: np.ndarray) -> np.ndarray:
        if self.vehicles is not None:
            n = position.shape[0]
            return self._shapes(times)[:, :, None] * np.broadcast_to(self.amplitude, (n, 3))
        shapes = np.array([self._shape(t) for t in times.tolist()])  # math.cos, as _wind
        return np.repeat((shapes[:, None] * self.amplitude)[:, None, :], position.shape[0], axis=1)


def _per_vehicle(value: object, name: str, one, depth: int = 1):
    """``one(value, name)`` for one value for all vehicles, else an array of ``one`` per vehicle
    (``depth``: how deeply one value nests, 1 for a number, 2 for a vector)."""
    nested = np.ndim(value) if not isinstance(value, str) else 0
    if nested < depth:
        return one(value, name)
    if nested > depth or not len(value):
        raise ValueError(f"{name}: one value, or one per vehicle; got shape {np.shape(value)}")
    return np.array([one(v, f"{name}[{j}]") for j, v in enumerate(value)])


def _vehicles(*values) -> int | None:
    """The number of vehicles the per-vehicle values are for (None: all are one value for all)."""
    sizes = {len(v) for v in values[:2] if isinstance(v, np.ndarray)}
    if isinstance(values[2], np.ndarray) and values[2].ndim == 2:
        sizes.add(len(values[2]))
    if len(sizes) > 1:
        raise ValueError(f"Gust: start, duration and amplitude are for different numbers of vehicles: {sorted(sizes)}")
    return sizes.pop() if sizes else None


class Sum(WindProfile):
    """The sum of profiles; :meth:`reset` gives profile ``i`` the child seed ``i`` of the seed."""

    def __init__(self, *profiles: WindProfile) -> None:
        super().__init__()
        if not profiles or not all(isinstance(p, WindProfile) for p in profiles):
            raise ValueError(f"Sum needs one or more wind profiles, got {profiles!r}")
        self.profiles = profiles

    def __repr__(self) -> str:
        return f"Sum({', '.join(map(repr, self.profiles))})"

    def _restart(self, n: int, seed: np.random.SeedSequence) -> None:
        for i, profile in enumerate(self.profiles):
            profile.reset(n, child_seed(seed, i))

    def _wind(self, t: float, position: np.ndarray) -> np.ndarray:
        return sum(profile.update(t, position) for profile in self.profiles)

    def _wind_many(self, times: np.ndarray, position: np.ndarray) -> np.ndarray:
        return sum(profile.update_many(times, position) for profile in self.profiles)
