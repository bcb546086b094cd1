"""What the sensors see at hover (derive.analysis.observability), against Table 1 of the seed paper.

The gyroscope and accelerometer alone leave position and yaw unobservable: nothing the IMU reads, and
no state's rate, depends on position, and at hover thrust and gravity are both vertical, so neither
turning about the vertical nor its rate shows (checked on the SymPy expressions). A position fix adds
the position, and motion capture (the paper's stereo vision: position and attitude) the yaw. The
rank is checked against python-control's observability matrix of the 10 ms zero-order hold, an
independent computation.
"""

from __future__ import annotations

import control
import numpy as np
import pytest
import sympy as sp
from conftest import S

from derive import catalog
from derive.airframes import builtin_airframe
from derive.analysis import error_state, hover_point, linearize, zero_order_hold
from derive.analysis.observability import SENSOR_GROUPS, observability

MODELS = ("quat_x_real", "rigid_x_real")


def params(model):
    return builtin_airframe(catalog.default_airframe(model)).values_for(model.params)


def obsv_rank(model, outputs) -> int:
    """The rank of python-control's observability matrix of the 10 ms ZOH, rows of C normalized."""
    p = params(model)
    x0, u0 = hover_point(model, p)
    lin, reduced = linearize(model, x0, u0, p), error_state(model, x0)
    A = reduced.T @ lin.A @ reduced.E
    C = lin.C[[model.output_names.index(n) for n in outputs]] @ reduced.E
    C = C[np.linalg.norm(C, axis=1) > 0]
    C = C / np.linalg.norm(C, axis=1)[:, None]
    Ad, _ = zero_order_hold(A, np.zeros((A.shape[0], 1)), 0.01)
    O = control.obsv(Ad, C)
    singular = np.linalg.svd(O, compute_uv=False)
    return int(np.linalg.matrix_rank(O, tol=1e-8 * singular[0]))


@pytest.mark.parametrize("name", MODELS)
def test_the_imu_alone_leaves_position_and_yaw_unobservable(name):
    model = catalog.build(name)
    found = observability(model, params(model), ["imu"])
    yaw = "rot_z" if model.unit_quaternion else "psi"
    assert found.unobservable == ("X", "Y", "Z", yaw)
    share = found.share()
    assert all(share[n] == pytest.approx(1.0, abs=1e-9) for n in found.unobservable)
    assert all(v < 1e-9 for n, v in share.items() if n not in found.unobservable)
    assert found.rank == len(found.names) - 4 == obsv_rank(model, found.outputs)
    # Why, on the SymPy expressions: no rate and no IMU reading depends on the position ...
    imu = [model.output_names.index(n) for n in found.outputs]
    position = model.state_column("X", "Y", "Z")
    assert model.rhs.jacobian(position) == sp.zeros(model.nx, 3)
    assert sp.Matrix([model.outputs_eq[i] for i in imu]).jacobian(position) == sp.zeros(len(imu), 3)


def test_at_hover_the_yaw_enters_neither_the_rates_nor_the_imu():
    """rigid_x_real level and at rest, its rotors at the hover speed: d/dpsi of every rate and IMU
    reading is 0 (thrust along -z_body is vertical whatever the heading; no velocity, no drag)."""
    model = catalog.build("rigid_x_real")
    p = params(model)
    x0, u0 = hover_point(model, p)
    point = dict(zip(model.x, x0)) | dict(zip(model.u, u0)) | dict(zip(model.p, p))
    psi = S("psi")
    rates = model.rhs.diff(psi).xreplace(point)
    readings = sp.Matrix([e for q, e in zip(model.outputs, model.outputs_eq) if q.name.startswith(("gyro_", "accel_"))])
    assert all(abs(float(v)) < 1e-12 for v in rates) and all(abs(float(v)) < 1e-12 for v in readings.diff(psi).xreplace(point))


@pytest.mark.parametrize("name", MODELS)
def test_a_position_fix_adds_the_position_and_motion_capture_the_yaw(name):
    """Table 1: attitude and position from stereo vision, rates from the gyroscope, accelerations from
    the accelerometer. With the IMU, a position fix leaves only the yaw unseen at hover; position and
    attitude together (motion capture) make every state observable, rotor speeds included."""
    model = catalog.build(name)
    p = params(model)
    yaw = "rot_z" if model.unit_quaternion else "psi"
    fix = observability(model, p, ["imu", "position"])
    assert fix.unobservable == (yaw,) and fix.rank == len(fix.names) - 1 == obsv_rank(model, fix.outputs)
    mocap = observability(model, p, ["imu", "mocap"])
    assert mocap.unobservable == () and mocap.rank == len(mocap.names) == obsv_rank(model, mocap.outputs)


def test_a_bad_sensor_group_is_named():
    model = catalog.build("quat_x_real")
    with pytest.raises(ValueError, match=r'unknown sensor group "imus" \(did you mean "imu"\?\)'):
        observability(model, params(model), ["imus"])
    plain = catalog.build("quat_x")
    with pytest.raises(ValueError, match="quat_x has no outputs of the sensor group 'imu'"):
        observability(plain, params(plain), ["imu"])
    assert set(SENSOR_GROUPS) == {"imu", "position", "mocap", "rpm"}
