"""The shipped scenarios of the geometry airframes fly: the Iris (quad_wide), the hexacopter X and the
coaxial octocopter hover and follow their steps under the generated PID and LQR.

Each bound is a property of the step response a user would check (it settles into the 2 % band of
the step and stays there; the other axes hold), not a copy of the numbers flown.
"""

from __future__ import annotations

import numpy as np
import pytest

from derive.sim.scenario import load_scenario

pytestmark = pytest.mark.xdist_group("sim-geometry")


def heading(result) -> np.ndarray:
    """The ZYX yaw of the recorded quaternion (closed form)."""
    qw, qx, qy, qz = (result.signal(n).ravel() for n in ("qw", "qx", "qy", "qz"))
    return np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy**2 + qz**2))


def settling_time(t, signal, start, end, target, step) -> float:
    """The time after ``start`` from which ``signal`` stays within 2 % of ``step`` of ``target`` until
    ``end``; inf when it is outside at the end."""
    window = (t >= start) & (t < end)
    outside = np.abs(signal[window] - target) > 0.02 * abs(step)
    if outside[-1]:
        return np.inf
    last = np.nonzero(outside)[0]
    return float(t[window][last[-1] + 1] - start) if len(last) else 0.0


@pytest.fixture(scope="module")
def flights():
    return {name: load_scenario(name).run() for name in ("iris_steps", "hexa_steps", "octa_yaw_step")}


def test_iris_on_quad_wide_hovers_and_follows_its_steps(flights):
    r = flights["iris_steps"]
    t = r.t
    assert r.ended is False or np.all(np.isfinite(r.x))
    before = t < 1.0
    assert np.abs(r.signal("X").ravel()[before]).max() < 1e-9 and np.abs(r.signal("Z").ravel()[before] + 2).max() < 1e-9
    assert settling_time(t, r.signal("X").ravel(), 1.0, 6.0, 1.0, 1.0) < 4.5
    assert settling_time(t, r.signal("Z").ravel(), 6.0, 10.01, -3.0, -1.0) < 3.0
    assert np.abs(r.signal("Y").ravel()).max() < 1e-6 and np.abs(heading(r)).max() < 1e-6


def test_hexacopter_hovers_and_follows_its_steps_under_the_lqr(flights):
    r = flights["hexa_steps"]
    t = r.t
    assert settling_time(t, r.signal("Y").ravel(), 1.0, 4.0, 1.0, 1.0) < 2.5
    assert settling_time(t, heading(r), 4.0, 8.01, 0.5, 0.5) < 2.0
    assert np.abs(r.signal("Z").ravel() + 2.0).max() < 0.05 and np.abs(r.signal("X").ravel()).max() < 0.01


def test_coaxial_octocopter_hovers_and_flies_a_yaw_step(flights):
    """The yaw moment of a coaxial pair is the difference of its rotors' reaction torques: the heading
    reaches 1 rad and holds, the height and position do not move."""
    r = flights["octa_yaw_step"]
    t = r.t
    assert settling_time(t, heading(r), 1.0, 6.01, 1.0, 1.0) < 4.5
    assert np.abs(r.signal("Z").ravel() + 2.0).max() < 1e-3
    assert max(np.abs(r.signal(n).ravel()).max() for n in ("X", "Y")) < 1e-3
    # The upper and lower rotor of each arm turn at different speeds while it turns: in PX4's order,
    # rotors 1-4 are the upper front-right, front-left, rear-left, rear-right ones, and the lower ones
    # of the same arms are rotors 6, 5, 8, 7.
    turning = (t > 1.0) & (t < 2.0)
    upper, lower = r.u[turning, 0][:, [0, 1, 2, 3]], r.u[turning, 0][:, [5, 4, 7, 6]]
    assert np.abs(upper - lower).max(axis=0).min() > 10.0  # rad/s, on every arm
