"""Wind profiles (derive/sim/wind*.py, dryden.py) against closed forms and the Dryden spectra.

Independent references: the 1 - cosine gust formula (MIL-F-8785C 3.7.3 over distance; the full
bump of 14 CFR 25.341(a)(2)), MIL-F-8785C's low-altitude scale lengths and intensities worked by
hand below, and the Dryden PSDs of MIL-F-8785C 3.7.2.1 integrated and compared with a Welch
estimate of long seeded runs.
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np
import pytest
import scipy.integrate
import scipy.signal

from derive.sim.noise import child_seed, seed_sequence
from derive.sim.wind import ConstantWind, Dryden, Gust, Sum, from_config, low_altitude_turbulence


def _fly(profile, n: int, steps: int, dt: float, seed: int = 0) -> np.ndarray:
    """Wind ``(steps, n, 3)`` at t = k dt after reset(n, seed)."""
    profile.reset(n, seed)
    position = np.zeros((n, 3))
    return np.stack([profile.update(k * dt, position) for k in range(steps)])


# -- deterministic profiles ----------------------------------------------------------------------------


def test_constant_wind_is_the_same_everywhere():
    wind = ConstantWind([2.0, -1.0, 0.5])
    out = wind.update(3.0, np.arange(12.0).reshape(4, 3))
    assert np.array_equal(out, np.tile([2.0, -1.0, 0.5], (4, 1)))


@pytest.mark.parametrize(
    ("t", "fraction"),
    [
        (4.0, 0.0),  # before the gust
        (5.0, 0.0),  # start: 1 - cos 0 = 0, continuous with the calm before
        (5.5, 0.5),  # a quarter of the way: (1 - cos(pi / 2)) / 2 = 1/2
        (6.0, 1.0),  # start + duration / 2: the peak, (1 - cos pi) / 2 = 1
        (6.5, 0.5),  # three quarters
        (7.0, 0.0),  # end: 1 - cos(2 pi) = 0, continuous with the calm after
        (9.0, 0.0),  # after
    ],
)
def test_gust_follows_the_one_minus_cosine_closed_form(t, fraction):
    gust = Gust(start=5.0, duration=2.0, amplitude=[0.0, 4.0, -1.0])
    out = gust.update(t, np.zeros((2, 3)))
    assert out == pytest.approx(np.tile([0.0, 4.0 * fraction, -1.0 * fraction], (2, 1)), abs=1e-12)


def test_gust_is_continuous():
    """Just inside and outside either end the gust is within (pi eps / duration)^2 of zero."""
    gust, eps = Gust(start=1.0, duration=0.5, amplitude=[3.0, 0.0, 0.0]), 1e-6
    values = [gust.update(t, np.zeros((1, 3)))[0, 0] for t in (1.0 - eps, 1.0 + eps, 1.5 - eps, 1.5 + eps)]
    assert max(abs(v) for v in values) < 3.0 * (2 * math.pi * eps / 0.5) ** 2


def test_a_gust_per_vehicle_is_each_vehicles_own_gust():
    """Gust(start (n,), duration (n,), amplitude (n, 3)) gives vehicle j, bit for bit, the wind of
    Gust(start[j], duration[j], amplitude[j]) alone, one call or many; at start + duration / 2 each
    vehicle's wind is its amplitude exactly ((1 - cos pi) / 2 = 1)."""
    starts, durations = [1.0, 0.25, 2.0], [0.5, 1.5, 0.75]
    amplitudes = [[0.0, 8.0, 0.0], [1.5, -2.0, 0.25], [0.0, 8.0, 0.0]]
    times = np.linspace(0.0, 3.0, 3001)
    together = Gust(starts, durations, amplitudes)
    together.reset(3, 0)
    many = together.update_many(times, np.zeros((3, 3)))
    for j in range(3):
        alone = Gust(starts[j], durations[j], amplitudes[j])
        alone.reset(1, 0)
        assert np.array_equal(many[:, j], alone.update_many(times, np.zeros((1, 3)))[:, 0]), j
    again = Gust(starts, durations, amplitudes)
    again.reset(3, 0)
    assert np.array_equal(np.stack([again.update(t, np.zeros((3, 3))) for t in times]), many)
    peaks = [Gust(starts, durations, amplitudes).update(s + d / 2, np.zeros((3, 3)))[j]
             for j, (s, d) in enumerate(zip(starts, durations))]  # fmt: skip
    assert np.array_equal(np.array(peaks), np.array(amplitudes))
    mixed = Gust([1.0, 2.0], 0.5, [0.0, 1.0, 0.0])  # one value for all beside one per vehicle
    assert mixed.update(2.25, np.zeros((2, 3))).tolist() == [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]]


def test_a_gust_per_vehicle_is_checked():
    with pytest.raises(ValueError, match=r"Gust: start, duration and amplitude are for different numbers of vehicles: \[2, 3\]"):
        Gust([1.0, 2.0], [1.0, 1.0, 1.0], [0.0, 1.0, 0.0])
    with pytest.raises(ValueError, match=r"duration\[1\] must be > 0, got -1"):
        Gust([1.0, 2.0], [1.0, -1.0], [0.0, 1.0, 0.0])
    with pytest.raises(ValueError, match=r"Gust: values for 2 vehicles, reset for 3"):
        Gust([1.0, 2.0], 1.0, [0.0, 1.0, 0.0]).reset(3, 0)


# -- MIL-F-8785C low altitude ---------------------------------------------------------------------------


def test_low_altitude_scale_lengths_and_intensities_at_10_m():
    """h = 10 m = 10 / 0.3048 = 32.808 ft; 0.177 + 0.000823 h = 0.204001 (MIL-F-8785C 3.7.2.3).
    L_w = h = 10 m; L_u = L_v = 32.808 / 0.204001^1.2 = 32.808 / 0.148465 = 220.98 ft = 67.36 m.
    W20 = 7.7 m/s: sigma_w = 0.1 W20 = 0.77 m/s; sigma_u = sigma_v = 0.77 / 0.204001^0.4 = 0.77 / 0.52949
    = 1.4542 m/s."""
    sigma, lengths = low_altitude_turbulence(10.0, 7.7)
    assert lengths == pytest.approx([67.356, 67.356, 10.0], rel=2e-4)
    assert sigma == pytest.approx([1.4542, 1.4542, 0.77], rel=2e-4)
    dryden = Dryden(altitude=10.0, airspeed=5.0, w20=7.7)
    assert np.array_equal(dryden.sigma, sigma) and np.array_equal(dryden.lengths, lengths)


@pytest.mark.parametrize("component", [0, 1, 2])
def test_analytic_psd_integrates_to_sigma_squared(component):
    """The PSD convention: one-sided in omega, int_0^inf Phi(omega) d omega = sigma^2."""
    dryden = Dryden(altitude=10.0, airspeed=5.0, w20=7.7)
    area, _ = scipy.integrate.quad(
        lambda w: dryden.analytic_psd(np.array([w]))[component, 0], 0, np.inf, limit=200
    )
    assert area == pytest.approx(dryden.sigma[component] ** 2, rel=1e-6)


# -- Dryden statistics --------------------------------------------------------------------------------
#
# Altitude 10 m, V = 10 m/s: L_u = L_v = 67.4 m, L_w = 10 m, corner frequencies V / L of 0.148 and
# 1 rad/s. Each component is checked over [0.1, 10] V / L, so each run samples at 20 times the top
# of that band (dt = 2 pi / (200 V / L); the exact discretization samples the continuous process,
# whose tail above Nyquist aliases back by about 1 % at the band's top) and Welch segments of 2^14
# samples put the band's bottom at 8 frequency bins (detrending and the window's main lobe spoil
# only the first two). A run: 16 vehicles x 2^16 steps, 7 half-overlapping Hann segments each.

V, ALTITUDE, W20, N, STEPS, SEGMENT = 10.0, 10.0, 7.7, 16, 2**16, 2**14


@functools.cache
def _long_run(length: float) -> tuple[float, np.ndarray]:
    """``(dt, wind (STEPS, N, 3))`` of a run resolving the band of scale length ``length``."""
    dt = 2 * math.pi / (200 * V / length)
    return dt, _fly(Dryden(altitude=ALTITUDE, airspeed=V, w20=W20), N, STEPS, dt, seed=2024)


def _run_for(component: int) -> tuple[Dryden, float, np.ndarray]:
    dryden = Dryden(altitude=ALTITUDE, airspeed=V, w20=W20)
    dt, wind = _long_run(float(dryden.lengths[component]))
    return dryden, dt, wind[:, :, component]  # direction 0: (u, v, w) = (north, east, down)


@pytest.mark.parametrize("component", [0, 1, 2])
def test_dryden_standard_deviation_is_sigma(component):
    """The states start stationary and the discretization is exact, so every sample has variance
    sigma^2. For a process of correlation time T_c the sample std over a record of total length T
    has relative standard error sqrt(T_c / (2 T)) (with T_c = int rho^2 = L / V for u and 0.625 L / V
    for v and w). Here T = 16 x 2^16 dt with dt = 2 pi (L / V) / 200, so T = 32900 L / V: a standard
    error of at most 0.4 %, and 5 % is more than 12 standard errors."""
    dryden, _, wind = _run_for(component)
    assert np.std(wind) == pytest.approx(dryden.sigma[component], rel=0.05)
    assert abs(np.mean(wind)) < 0.05 * dryden.sigma[component]


@pytest.mark.parametrize("component", [0, 1, 2])
def test_dryden_spectrum_follows_the_analytic_psd(component):
    """Welch estimate (per vehicle, averaged over vehicles; one-sided per Hz, so / 2 pi per rad/s)
    against analytic_psd over [0.1, 10] V / L, split into four half-decade sub-bands. Welch's
    variance with 50 %-overlapping Hann segments is about 1.06 / K of the squared PSD for K
    segments (Welch 1967), K = 7 x 16 = 112: 212 degrees of freedom, 9.7 % per bin. The lowest
    sub-band averages 18 bins (about 12 independent ones, neighbouring Hann bins correlate), a
    2.8 % standard error; the others average more. 15 % is over 5 standard errors in every
    sub-band, and still catches a factor of 2 or a wrong corner frequency."""
    dryden, dt, wind = _run_for(component)
    frequency, power = scipy.signal.welch(wind, fs=1 / dt, window="hann", nperseg=SEGMENT, axis=0)
    estimate = power.mean(axis=1) / (2 * math.pi)
    omega = 2 * math.pi * frequency
    corner = V / dryden.lengths[component]
    sigma, length = dryden.sigma[component], dryden.lengths[component]
    x = length * omega / V  # MIL-F-8785C's PSDs, one-sided in omega (rad/s), written out here
    if component == 0:
        analytic = sigma**2 * (2 * length / (math.pi * V)) / (1 + x**2)
    else:
        analytic = sigma**2 * (length / (math.pi * V)) * (1 + 3 * x**2) / (1 + x**2) ** 2
    np.testing.assert_allclose(dryden.analytic_psd(omega)[component], analytic, rtol=1e-12)
    edges = corner * np.logspace(-1, 1, 5)
    for low, high in itertools.pairwise(edges):
        band = (omega >= low) & (omega < high)
        assert band.sum() >= 15
        ratio = np.mean(estimate[band] / analytic[band])
        assert ratio == pytest.approx(1.0, abs=0.15), (low / corner, high / corner)


# -- reproducibility, batches, time -----------------------------------------------------------------------


def _dryden(**changes) -> Dryden:
    return Dryden(**({"altitude": 10.0, "airspeed": 5.0, "w20": 7.7} | changes))


def test_dryden_is_reproducible_bit_for_bit_from_its_seed():
    first = _fly(_dryden(), 3, 400, 0.01, seed=1)
    assert np.array_equal(_fly(_dryden(), 3, 400, 0.01, seed=1), first)
    assert np.array_equal(_fly(_dryden(), 3, 400, 0.01, seed=np.random.SeedSequence(1)), first)
    assert not np.any(_fly(_dryden(), 3, 400, 0.01, seed=2) == first)
    # the block the driving noise is drawn in changes speed and memory, never the numbers
    assert np.array_equal(_fly(_dryden(block=1), 3, 400, 0.01, seed=1), first)
    assert np.array_equal(_fly(_dryden(block=37), 3, 400, 0.01, seed=1), first)


def test_dryden_vehicles_get_independent_streams():
    """Three vehicles: three different records, and vehicle 0 sees what it would see alone (the same
    driving noise; equal to rounding, since the matrix product may sum in another order for another n)."""
    batch = _fly(_dryden(), 3, 200, 0.01, seed=6)
    alone = _fly(_dryden(), 1, 200, 0.01, seed=6)
    assert batch[:, :1] == pytest.approx(alone, rel=1e-12, abs=1e-12)
    for i, j in ((0, 1), (0, 2), (1, 2)):
        assert not np.any(batch[:, i] == batch[:, j])


def test_direction_rotates_the_turbulence_axes_and_the_mean():
    """direction = 90 deg: u points east and v (its right) south, so (N, E, D) = (-v, u + mean, w)."""
    north = _fly(_dryden(), 2, 50, 0.01, seed=3)
    east = _fly(_dryden(direction=math.pi / 2, mean=3.0), 2, 50, 0.01, seed=3)
    u, v, w = north[..., 0], north[..., 1], north[..., 2]
    assert east[..., 0] == pytest.approx(-v, abs=1e-12)
    assert east[..., 1] == pytest.approx(u + 3.0, abs=1e-12)
    assert np.array_equal(east[..., 2], w)


def test_a_call_at_the_same_time_holds_and_a_decreasing_time_is_rejected():
    dryden, position = _dryden(), np.zeros((2, 3))
    dryden.reset(2, 0)
    first = dryden.update(1.0, position)
    assert np.array_equal(dryden.update(1.0, position), first)
    assert not np.any(dryden.update(1.01, position) == first)
    for profile in (dryden, ConstantWind([1, 0, 0]), Gust(0, 1, [0, 0, 1]), Sum(ConstantWind([1, 0, 0]))):
        profile.update(2.0, position)
        with pytest.raises(ValueError, match="time went backwards"):
            profile.update(1.999, position)


def test_dryden_needs_reset_and_the_right_batch():
    with pytest.raises(RuntimeError, match=r"call reset\(n, seed\)"):
        _dryden().update(0.0, np.zeros((1, 3)))
    dryden = _dryden()
    dryden.reset(2, 0)
    with pytest.raises(ValueError, match=r"position must have shape \(2, 3\)"):
        dryden.update(0.0, np.zeros((3, 3)))


def test_sum_adds_its_profiles_and_gives_each_its_own_seed():
    """Two identical Dryden profiles in a Sum get child seeds 0 and 1: different turbulence, whose
    sum is what each gives alone from that child seed, plus the constant wind."""
    total = _fly(Sum(_dryden(), _dryden(), ConstantWind([1.0, 2.0, 0.0])), 2, 100, 0.01, seed=5)
    root = seed_sequence(5)
    parts = [_fly(_dryden(), 2, 100, 0.01, seed=child_seed(root, i)) for i in range(2)]
    assert not np.any(parts[0] == parts[1])
    assert total == pytest.approx(parts[0] + parts[1] + np.array([1.0, 2.0, 0.0]), abs=1e-12)


# -- construction and configuration ----------------------------------------------------------------------


def test_from_config_builds_each_profile_and_sums_a_list():
    constant = from_config({"type": "constant", "velocity": [2, 0, 0]})
    gust = from_config({"type": "gust", "start": 5, "duration": 2, "amplitude": [0, 4, 0]})
    dryden = from_config({"type": "dryden", "altitude": 10, "airspeed": 5, "w20": 7.7, "direction": 0})
    both = from_config(
        [
            {"type": "constant", "velocity": [2, 0, 0]},
            {"type": "gust", "start": 5, "duration": 2, "amplitude": [0, 4, 0]},
        ]
    )
    assert isinstance(constant, ConstantWind) and constant.velocity.tolist() == [2, 0, 0]
    assert isinstance(gust, Gust) and gust.update(6.0, np.zeros((1, 3))).tolist() == [[0, 4, 0]]
    assert isinstance(dryden, Dryden) and dryden.sigma[2] == pytest.approx(0.77)
    assert isinstance(both, Sum) and both.update(6.0, np.zeros((1, 3))).tolist() == [[2, 4, 0]]


@pytest.mark.parametrize(
    ("cfg", "match"),
    [
        ({"type": "tornado"}, r'wind\.type: unknown type "tornado"'),
        ({"velocity": [1, 0, 0]}, r"wind: missing key 'type'"),
        (
            {"type": "gust", "start": 5, "amplitude": [0, 4, 0]},
            r'wind: missing key "duration" for type "gust"',
        ),
        (
            {"type": "constant", "velocity": [1, 0, 0], "speed": 3},
            r'wind: unknown key "speed" for type "constant"',
        ),
        ({"type": "constant", "velocity": [1, 0]}, r"wind: velocity must have 3 components, got 2"),
        ({"type": "constant", "velocity": [1, math.inf, 0]}, r"wind: velocity\[1\] must be finite"),
        ({"type": "gust", "start": 5, "duration": -2, "amplitude": [0, 4, 0]}, r"wind: duration must be > 0"),
        (
            {"type": "dryden", "altitude": 10, "airspeed": 0, "w20": 7.7},
            r"wind: airspeed must be > 0 m/s.*hover",
        ),
        ({"type": "dryden", "altitude": -10, "airspeed": 5, "w20": 7.7}, r"wind: altitude must be > 0"),
        ({"type": "dryden", "altitude": 10, "airspeed": 5}, r"wind: give exactly one of w20"),
        (
            {"type": "dryden", "altitude": 10, "airspeed": 5, "sigma": [1, 0, 1]},
            r"wind: sigma\[1\] must be > 0",
        ),
        ({"type": "dryden", "altitude": 500, "airspeed": 5, "w20": 7.7}, r"not below 1000 ft"),
        ([{"type": "constant", "velocity": [1, 0, 0]}, {"type": "gust"}], r'wind\[1\]: missing key "start"'),
    ],
)
def test_bad_configs_are_rejected_with_their_own_message(cfg, match):
    with pytest.raises(ValueError, match=match):
        from_config(cfg)


def test_sigma_and_lengths_can_be_given_directly():
    """Above 1000 ft the low-altitude formulas do not apply; sigma and lengths given directly do."""
    dryden = Dryden(altitude=500.0, airspeed=20.0, sigma=[1.0, 1.0, 0.5], lengths=[533.4, 533.4, 533.4])
    assert dryden.sigma.tolist() == [1.0, 1.0, 0.5] and dryden.lengths.tolist() == [533.4] * 3
