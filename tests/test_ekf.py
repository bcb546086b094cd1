"""The generated EKF (derive.estimator; generated/c/<model>_ekf*, generated/python/<model>_ekf.py).

References, each independent of the code under test:
* filterpy's ``ExtendedKalmanFilter`` (batched update, Joseph form), driven with the plant's own
  generated ``rk4``, ``rk4_jacobians``, ``h`` and ``output_jacobians``, for an Euler-angle model;
* dense numpy ``A_e P A_e^T + Q``, with the error-coordinate maps of derive.analysis.error_state (the
  LQR's numpy maps, not the EKF's SymPy ones), judged by derive.reference's tolerance rule;
* for the quaternion model's updates, filterpy again, on the error state with H by central differences
  of the plant's h at ``x (+) e`` (a numpy ``(+)``);
* the chi-square consistency tests of Bar-Shalom, Li and Kirubarajan, *Estimation with Applications to
  Tracking and Navigation* (Wiley, 2001), section 5.4.2: over N independent flights the average NEES
  (NIS) times N is chi-square with N * NE (N * m) degrees of freedom.
"""

from __future__ import annotations

import ctypes
import importlib
import sys

import numpy as np
import pytest
import scipy.linalg
import scipy.stats
from conftest import GENERATED_C, GENERATED_PY, build_c_library, nominal

from derive import catalog
from derive.analysis.linear import error_state
from derive.analysis.trim import hover_point
from derive.estimator import ekf as ekf_math
from derive.reference import assert_close

EULER, QUAT = "rigid_x_real", "quat_x_real"
DT = 0.01


def _python(name: str, biases: bool = False):
    """The plant's and the EKF's generated modules (the EKF imports the plant by its name)."""
    if str(GENERATED_PY) not in sys.path:
        sys.path.insert(0, str(GENERATED_PY))
    return importlib.import_module(name), importlib.import_module(f"{name}_ekf{'_bias' * biases}")


class CFilter:
    """One model's generated double C EKF, through ctypes."""

    def __init__(self, lib, name: str, suffix: str = "", dtype=np.float64, biases: bool = False):
        self.lib, self.name, self.suffix, self.dtype = lib, name, suffix, dtype
        self.ctype = ctypes.c_float if dtype == np.float32 else ctypes.c_double
        flt = ekf_math.ekf(catalog.build(name), biases)
        self.prefix, self.nx, self.ne = flt.prefix, flt.nx, flt.ne

    def _array(self, v):
        return np.ascontiguousarray(v, dtype=self.dtype)

    def _call(self, function, *args):
        fn = getattr(self.lib, f"{self.prefix}{self.suffix}_{function}")  # rigid_x_real_ekf_f32_predict
        fn.restype = None
        fn(*[a.ctypes.data_as(ctypes.POINTER(self.ctype)) if isinstance(a, np.ndarray) else self.ctype(a) for a in args])

    def predict(self, x, P, u, p, dt, Q):
        x_out, P_out = np.empty(self.nx, self.dtype), np.empty(self.ne**2, self.dtype)
        self._call("predict", *map(self._array, (x, P, u, p)), dt, self._array(Q), x_out, P_out)
        return x_out, P_out

    def propagate(self, x, x_next, A_d, P, Q, dense=False):
        P_out = np.empty(self.ne**2, self.dtype)
        self._call("propagate_dense" if dense else "propagate", *map(self._array, (x, x_next, A_d, P, Q)), P_out)
        return P_out

    def update(self, group, x, P, u, y, p, R):
        x_out, P_out, nis = np.empty(self.nx, self.dtype), np.empty(self.ne**2, self.dtype), np.empty(1, self.dtype)
        self._call(f"update_{group}", *map(self._array, (x, P, u, y, p, R)), x_out, P_out, nis)
        return x_out, P_out, float(nis[0])


def _gates_off(name: str) -> tuple[str, ...]:
    out = ()
    for biases in (False, True):
        flt = ekf_math.ekf(catalog.build(name), biases)
        prefix = flt.prefix.upper()
        out += tuple(f"-D{prefix}{s}_GATE_{g.name.upper()}={v}" for g in flt.groups for s, v in (("", "HUGE_VAL"), ("_F32", "HUGE_VALF")))
    return out


def _sources(suffix: str = "") -> list:
    return [GENERATED_C / f"{n}{part}{suffix}.c" for n in (EULER, QUAT) for part in ("", "_ekf", "_ekf_bias")]


@pytest.fixture(scope="module")
def c_filters(tmp_path_factory):
    """name -> (gated, ungated) double C filters, and the float ones (gated) under (name, "float")."""
    out = {}
    folder = tmp_path_factory.mktemp("ekf")
    for sub in ("gated", "open", "float"):
        (folder / sub).mkdir()
    gated = build_c_library(_sources(), folder / "gated" / "libekf.so", "double")
    ungated = build_c_library(_sources(), folder / "open" / "libekf.so", "double",
                              defines=_gates_off(EULER) + _gates_off(QUAT))  # fmt: skip
    single = build_c_library(_sources("_f32"), folder / "float" / "libekf.so", "float")
    for name in (EULER, QUAT):
        out[name] = (CFilter(gated.lib, name), CFilter(ungated.lib, name))
        out[name, "float"] = CFilter(single.lib, name, "_f32", np.float32)
        out[name, "bias"] = (CFilter(gated.lib, name, biases=True), CFilter(ungated.lib, name, biases=True))
    return out


def _hover(name):
    model = catalog.build(name)
    p = nominal(model)
    x0, u0 = hover_point(model, p)
    return model, p, x0, u0


def _close(x, P, x_expected, P_expected, label, tol=1e-9):
    """x entrywise to ``tol`` relative (floor 1e-6), P entrywise to ``tol`` of max(|P_ij|, sqrt(P_ii P_jj))."""
    assert_close(np.asarray(x), x_expected, tol=tol, floor=1e-6, label=f"{label}: x")
    d = np.sqrt(np.abs(np.diag(P_expected)))
    assert_close(np.reshape(P, P_expected.shape), P_expected, np.outer(d, d), tol=tol, label=f"{label}: P")


def _random_covariance(rng, scales):
    n = len(scales)
    a = rng.normal(size=(n, n))
    corr = a @ a.T / n + np.eye(n)
    d = 1 / np.sqrt(np.diag(corr))
    return (corr * np.outer(d, d)) * np.outer(scales, scales)


def _noise_scales(model):
    """A standard deviation per error coordinate: m, rad, m/s, rad/s, rad/s of rotor speed."""
    scale = {"X": 0.1, "Y": 0.1, "Z": 0.1, "X_dot": 0.2, "Y_dot": 0.2, "Z_dot": 0.2, "p": 0.1, "q": 0.1, "r": 0.1}
    names = ekf_math.ekf(model).error_names
    return np.array([scale.get(n, 5.0 if n.startswith("Omega") else 0.05) for n in names])


#: The variance of each output's noise: gyroscope (rad/s)^2, accelerometer (m/s^2)^2, motion capture
#: m^2 and rad^2, rotor speed (rad/s)^2.
def _variance(name: str) -> float:
    if name.startswith("gyro"):
        return 1e-4
    if name.startswith("accel"):
        return 1e-2
    if name.startswith("Omega"):
        return 4.0
    return 1e-4


@pytest.mark.parametrize("biases", [False, True], ids=["ekf", "ekf_bias"])
def test_the_euler_models_ekf_equals_filterpys_step_for_step(c_filters, biases):
    """rigid_x_real without gating: 100 steps of prediction and every group's update at its own rate,
    the generated Python and C against filterpy's ExtendedKalmanFilter with F = the plant's
    rk4_jacobians, H = its output_jacobians' rows, Hx = its h's rows and the angle residuals wrapped.
    With ``biases`` (``rigid_x_real_ekf_bias``) the state carries the six sensor biases, random walks
    (F's identity block) that enter h as its bias parameters do (H's identity on their outputs)."""
    from filterpy.kalman import ExtendedKalmanFilter

    model, p, x0, u0 = _hover(EULER)
    plant, pyekf = _python(EULER, biases)
    c = c_filters[EULER, "bias"][1] if biases else c_filters[EULER][1]
    flt = ekf_math.ekf(model, biases)
    columns = [model.param_names.index(b) for b in flt.biases]
    rng = np.random.default_rng(7)
    ne, nx = pyekf.NE, model.nx
    assert ne == flt.nx == nx + len(columns)
    scales = np.concatenate([_noise_scales(model), [0.01] * 3 + [0.1] * 3][: 2 if biases else 1])
    Q = np.diag((scales * 0.05) ** 2)
    P0 = _random_covariance(rng, scales)
    x0 = np.concatenate([x0, p[columns]])
    reference = ExtendedKalmanFilter(ne, 6)
    reference.x, reference.P, reference.Q = x0.reshape(-1, 1).copy(), P0.copy(), Q
    u = u0 + np.concatenate([rng.normal(0, 5.0, 4), [0.5, -0.3, 0.1]])  # rotor speeds off hover, some wind

    def params(s):
        """p with the biases of the filter state s in place of the parameters'."""
        out = np.array(p, dtype=float)
        out[columns] = np.ravel(s)[nx:]
        return list(out)

    def step(s):
        return np.concatenate([plant.rk4(list(np.ravel(s)[:nx]), list(u), list(p), DT), np.ravel(s)[nx:]])

    def predict_x(_u=0):
        reference.x = step(reference.x).reshape(-1, 1)

    def jacobian(s, rows):
        C = np.array(plant.output_jacobians(list(np.ravel(s)[:nx]), list(u), params(s))[0])[rows]
        bias = np.array([[1.0 if model.output_names[r] == b.replace("_bias", "") else 0.0 for b in flt.biases] for r in rows])
        return np.hstack([C, bias.reshape(len(rows), len(columns))])

    reference.predict_x = predict_x
    truth = x0 + rng.multivariate_normal(np.zeros(ne), P0)
    ours = {"python": (list(x0), list(P0.ravel())), "c": (x0.copy(), P0.ravel().copy())}
    rates = {"imu": 1, "position": 5, "mocap": 10, "rpm": 2}
    updates = 0
    for _step in range(100):
        truth = step(truth) + rng.multivariate_normal(np.zeros(ne), Q)
        A_d = np.array(plant.rk4_jacobians(list(reference.x.ravel()[:nx]), list(u), list(p), DT)[0])
        reference.F = scipy.linalg.block_diag(A_d, np.eye(len(columns)))
        reference.predict()
        x, P = ours["python"]
        ours["python"] = pyekf.ekf_predict(x, P, list(u), list(p), DT, list(Q.ravel()))
        ours["c"] = c.predict(*ours["c"], u, p, DT, Q.ravel())
        for group, every in rates.items():
            if _step % every:
                continue
            outputs = pyekf.EKF_GROUPS[group]
            rows = [model.output_names.index(n) for n in outputs]
            R = np.array([_variance(n) for n in outputs])
            y = np.array(plant.h(list(truth[:nx]), list(u), params(truth)))[rows] + rng.normal(0, np.sqrt(R))
            angles = [i for i, n in enumerate(outputs) if n.endswith(("phi", "theta", "psi"))]

            def residual(z, hx, angles=angles):
                d = z - hx
                d[angles] = np.arctan2(np.sin(d[angles]), np.cos(d[angles]))
                return d

            reference.update(
                y.reshape(-1, 1), lambda s, rows=rows: jacobian(s, rows),
                lambda s, rows=rows: np.array(plant.h(list(s.ravel()[:nx]), list(u), params(s)))[rows].reshape(-1, 1),
                R=np.diag(R), residual=residual,
            )  # fmt: skip
            x, P = ours["python"]
            *ours["python"], _ = getattr(pyekf, f"ekf_update_{group}")(x, P, list(u), list(y), list(p), list(R), gate=np.inf)
            *ours["c"], _ = c.update(group, *ours["c"], u, y, p, R)
            updates += 1
        for target, (x, P) in ours.items():
            _close(x, P, reference.x.ravel(), reference.P, f"{target}, step {_step}")
    assert updates == 100 + 20 + 10 + 50
    # the filter is doing its work: the truth lies within a few sigma of the estimate at the end
    error = truth - reference.x.ravel()
    assert error @ np.linalg.solve(reference.P, error) < scipy.stats.chi2.ppf(0.9999, ne)


def _random_state(model, rng, x0):
    """x0 moved by a random error: positions, velocities, rates, rotor speeds and a rotation of up to ~0.3 rad."""
    flt = ekf_math.ekf(model)
    e = rng.normal(0, 1, flt.ne) * _noise_scales(model) * 3
    return _plus(flt, x0, e)


def _plus(flt, x, e, exact=True):
    """x (+) e in numpy: additive entries, and q (x) exp(e_rot) with the exact exponential, or (not
    ``exact``) the documented retraction of the generated update, q (x) [1, e_rot / 2] normalized."""
    out = np.array(x, dtype=float)
    for i in range(len(out)):
        if i not in flt.quaternion:
            out[i] = x[i] + e[flt.error_index(i)]
    if flt.quaternion:
        theta = np.asarray(e)[list(flt.rotation)]
        angle = np.linalg.norm(theta)
        dq = np.concatenate([[np.cos(angle / 2)], np.sinc(angle / 2 / np.pi) * theta / 2]) if exact else \
            np.concatenate([[1.0], theta / 2]) / np.sqrt(1 + angle**2 / 4)
        out[list(flt.quaternion)] = _product(np.asarray(x)[list(flt.quaternion)], dq)
    return out


def _product(a, b):
    w1, v1, w2, v2 = a[0], a[1:], b[0], b[1:]
    return np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])


def _rotation(q_from, q_to):
    """The rotation vector of q_from^-1 (x) q_to (body frame), the exact logarithm."""
    r = _product(np.asarray(q_from) * np.array([1, -1, -1, -1]), np.asarray(q_to))
    r = r if r[0] >= 0 else -r
    half = np.arctan2(np.linalg.norm(r[1:]), r[0])
    return 2 * half * r[1:] / np.sin(half) if half > 0 else 2 * r[1:]


def _minus(flt, x, x_hat):
    """The error e with x = x_hat (+) e: differences, and the rotation vector of q_hat^-1 (x) q."""
    e = np.zeros(flt.ne)
    for i in range(len(x)):
        if i not in flt.quaternion:
            e[flt.error_index(i)] = x[i] - x_hat[i]
    if flt.quaternion:
        q = list(flt.quaternion)
        e[list(flt.rotation)] = _rotation(np.asarray(x_hat)[q], np.asarray(x)[q])
    return e


@pytest.mark.parametrize("name", [EULER, QUAT])
def test_the_structured_covariance_propagation_equals_dense_numpy(c_filters, name):
    """P+ = A_e P A_e^T + Q at random points, A_e = T(x+) A_d E(x) with the LQR's numpy maps
    (derive.analysis.error_state) and A_d the plant's rk4_jacobians: the structured and the dense
    propagation, Python and C (double to 1e-12, float to 1e-5 of the terms' magnitude: |A_e||P||A_e|^T + |Q|,
    in C with |A_e| taken as |T||A_d||E|, the magnitude of the error maps' products C computes A_e by)."""
    model, p, x0, u0 = _hover(name)
    plant, pyekf = _python(name)
    flt = ekf_math.ekf(model)
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(5):
        x = _random_state(model, rng, x0)
        u = u0 + np.concatenate([rng.normal(0, 20.0, 4), rng.normal(0, 1.0, 3)])
        x_next, A_d, _ = (np.array(v) for v in plant.rk4_and_jacobians(list(x), list(u), list(p), DT))
        E, T = error_state(model, x).E, error_state(model, x_next).T
        A_e = T @ A_d @ E
        P, Q = _random_covariance(rng, _noise_scales(model)), np.diag(rng.uniform(1e-8, 1e-4, flt.ne))
        expected = A_e @ P @ A_e.T + Q
        magnitude = np.abs(A_e) @ np.abs(P) @ np.abs(A_e).T + np.abs(Q)
        args = [list(x), list(x_next), [list(r) for r in A_d], list(P.ravel()), list(Q.ravel())]
        for label, got in (("python", pyekf.ekf_propagate(*args)), ("python dense", pyekf.ekf_propagate_dense(*args))):
            assert_close(np.reshape(got, expected.shape), expected, magnitude, tol=1e-12, label=label)
        for precision, tol in (("double", 1e-12), ("float", 1e-5)):
            c = c_filters[name][0] if precision == "double" else c_filters[name, "float"]
            dtype = c.dtype
            rounded = [np.asarray(v, dtype) for v in (x, x_next, A_d.ravel(), P.ravel(), Q.ravel())]
            # the reference at the inputs as the float C sees them
            xr, xnr, Adr, Pr, Qr = (v.astype(float) for v in rounded)
            Er, Tr = error_state(model, xr).E, error_state(model, xnr).T
            Ar = Tr @ Adr.reshape(A_d.shape) @ Er
            Pr, Qr = Pr.reshape(P.shape), Qr.reshape(Q.shape)
            want = Ar @ Pr @ Ar.T + Qr
            terms = np.abs(Tr) @ np.abs(Adr.reshape(A_d.shape)) @ np.abs(Er)  # the error maps' products too
            scale = terms @ np.abs(Pr) @ terms.T + np.abs(Qr)
            for dense in (False, True):
                got = c.propagate(*rounded, dense=dense).reshape(P.shape)
                assert_close(got, want, scale, tol=tol, label=f"C {precision}{' dense' if dense else ''}")
                assert np.array_equal(got, got.T)
        checked += 1
    assert checked == 5


def test_the_quaternion_models_updates_equal_filterpy_on_the_error_state(c_filters):
    """quat_x_real: each group's update from a random prior against filterpy's batched Joseph update of
    the error e (prior 0), with H by central differences of the plant's h at x (+) e (the exact
    exponential) and the documented residual of a measured quaternion, 2 sign(w) vec(q^-1 (x) y_q);
    x+ = x (+) e+ with the documented retraction q (x) [1, e_rot / 2] normalized. The
    differences' truncation error bounds the agreement (1e-6)."""
    from filterpy.kalman import ExtendedKalmanFilter

    model, p, x0, u0 = _hover(QUAT)
    plant, pyekf = _python(QUAT)
    flt = ekf_math.ekf(model)
    c = c_filters[QUAT][1]
    rng = np.random.default_rng(11)
    for group in flt.groups:
        x = _random_state(model, rng, x0)
        u = u0 + np.concatenate([rng.normal(0, 20.0, 4), rng.normal(0, 1.0, 3)])
        P = _random_covariance(rng, _noise_scales(model) * 0.3)
        rows = [model.output_names.index(n) for n in group.outputs]
        R = np.array([_variance(n) for n in group.residuals])
        truth = _plus(flt, x, rng.multivariate_normal(np.zeros(flt.ne), P))
        y = np.array(plant.h(list(truth), list(u), list(p)))[rows]
        quat = [i for i, n in enumerate(group.outputs) if n.rsplit("_", 1)[-1] in ("qw", "qx", "qy", "qz")]
        plain = [i for i in range(len(rows)) if i not in quat]
        y[plain] += rng.normal(0, np.sqrt(R[: len(plain)]))

        def measure(e, x=x, u=u, rows=rows, quat=quat, plain=plain, y=y):
            """The residual-space prediction at x (+) e: h's plain rows, and the predicted attitude's
            rotation vector relative to the measurement (so that z - hx is the residual)."""
            h = np.array(plant.h(list(_plus(flt, x, e)), list(u), list(p)))[rows]
            if not quat:
                return h
            r = _product(h[quat] * np.array([1, -1, -1, -1]), y[quat])  # the documented residual:
            return np.concatenate([h[plain], -2 * np.sign(r[0]) * r[1:]])  # 2 sign(w) vec(q^-1 (x) y_q)

        def jacobian(e):
            step = 1e-6
            cols = [(measure(e + step * np.eye(flt.ne)[j]) - measure(e - step * np.eye(flt.ne)[j])) / (2 * step) for j in range(flt.ne)]
            return np.array(cols).T

        reference = ExtendedKalmanFilter(flt.ne, len(R))
        reference.x, reference.P = np.zeros((flt.ne, 1)), P.copy()
        z = np.concatenate([y[plain], np.zeros(3)]) if quat else y
        reference.update(z.reshape(-1, 1), lambda s: jacobian(s.ravel()), lambda s: measure(s.ravel()).reshape(-1, 1), R=np.diag(R))
        x_ref = _plus(flt, x, reference.x.ravel(), exact=False)
        py = pyekf.__dict__[f"ekf_update_{group.name}"](list(x), list(P.ravel()), list(u), list(y), list(p), list(R), gate=np.inf)
        cc = c.update(group.name, x, P.ravel(), u, y, p, R)
        for label, (xo, Po, nis) in (("python", py), ("c", cc)):
            _close(xo, Po, x_ref, reference.P, f"{group.name} {label}", tol=1e-6)
            innovation = reference.y.ravel()
            assert nis == pytest.approx(innovation @ np.linalg.solve(reference.S, innovation), rel=1e-6)


#: The consistency flights: 100 seeded flights of 3 s at 100 Hz near hover, the IMU fused every step and
#: the motion capture every 10th.
FLIGHTS, STEPS, MOCAP_EVERY = 100, 300, 10


def _flights(c, name, measurement_scale=1.0):
    """Fly FLIGHTS truths and their filters (the generated double C, gates on); returns the NEES of
    every flight after every step's updates (FLIGHTS, STEPS) and the IMU's NIS (FLIGHTS, STEPS).

    Each truth starts at a draw from the filter's initial covariance about hover, steps with the
    plant's rk4 and the process noise Q in the error coordinates (the exact exponential for the
    attitude) and measures with the sensor noise R: y = h(x) + v, a quaternion as q (x) exp(v_rot).
    The filters are told R times ``measurement_scale``."""
    model, p, x0, u0 = _hover(name)
    plant, _ = _python(name)
    flt = ekf_math.ekf(model)
    ne = flt.ne
    scales = _noise_scales(model)
    Q = np.diag((scales * 0.02) ** 2)
    P0 = np.diag((scales * 0.5) ** 2)
    groups = {g.name: g for g in flt.groups}
    imu, mocap = groups["imu"], groups["mocap"]
    R = {g.name: np.array([_variance(n) for n in g.residuals]) for g in (imu, mocap)}
    rows = {g.name: [model.output_names.index(n) for n in g.outputs] for g in (imu, mocap)}
    nees, nis = np.zeros((FLIGHTS, STEPS)), np.zeros((FLIGHTS, STEPS))
    u = np.array(u0)
    for flight in range(FLIGHTS):
        rng = np.random.default_rng(1000 + flight)
        x_hat, P = np.array(x0), P0.ravel().copy()
        truth = _plus(flt, x0, rng.multivariate_normal(np.zeros(ne), P0))
        for step in range(STEPS):
            truth = _plus(flt, np.array(plant.rk4(list(truth), list(u), list(p), DT)), rng.multivariate_normal(np.zeros(ne), Q))
            x_hat, P = c.predict(x_hat, P, u, p, DT, Q.ravel())
            h = np.array(plant.h(list(truth), list(u), list(p)))
            for group in (imu, mocap) if step % MOCAP_EVERY == 0 else (imu,):
                noise = rng.normal(0, np.sqrt(R[group.name]))
                y = h[rows[group.name]].copy()
                quat = [i for i, n in enumerate(group.outputs) if n.rsplit("_", 1)[-1] in ("qw", "qx", "qy", "qz")]
                plain = [i for i in range(len(y)) if i not in quat]
                y[plain] += noise[: len(plain)]
                if quat:
                    y[quat] = _plus(flt, np.concatenate([np.zeros(3), y[quat], np.zeros(model.nx - 7)]),
                                    np.concatenate([np.zeros(3), noise[len(plain):], np.zeros(ne - 6)]))[3:7]  # fmt: skip
                x_hat, P, value = c.update(group.name, x_hat, P, u, y, p, R[group.name] * measurement_scale)
                if group is imu:
                    nis[flight, step] = value
            e = _minus(flt, truth, x_hat)
            nees[flight, step] = e @ np.linalg.solve(P.reshape(ne, ne), e)
    return nees, nis, ne, len(imu.residuals)


def _inside(values, dof):
    """The share of checkpoints whose average over the flights lies in the two-sided 95 % band of
    chi-square(FLIGHTS dof) / FLIGHTS."""
    low, high = scipy.stats.chi2.ppf([0.025, 0.975], FLIGHTS * dof) / FLIGHTS
    mean = values.mean(axis=0)
    return float(np.mean((mean >= low) & (mean <= high)))


@pytest.fixture(scope="module")
def consistency(c_filters):
    """The quaternion model's flights, with the true noise and with R scaled by 0.01."""
    c = c_filters[QUAT][0]
    assert QUAT == "quat_x_real" and c.ne == 16
    return {scale: _flights(c, QUAT, scale) for scale in (1.0, 0.01)}


def test_the_filter_is_consistent_over_100_flights(consistency):
    """Bar-Shalom's test: at each of the 300 checkpoints the average NEES over 100 independent flights
    lies in the 95 % band of chi-square(100 NE) / 100 at 90 % of the checkpoints or more; the IMU's
    average NIS likewise with its 6 degrees of freedom."""
    nees, nis, ne, m = consistency[1.0]
    assert _inside(nees, ne) >= 0.9, f"NEES: {_inside(nees, ne):.2f} of checkpoints, mean {nees.mean():.2f} for {ne}"
    assert _inside(nis, m) >= 0.9, f"NIS: {_inside(nis, m):.2f} of checkpoints, mean {nis.mean():.2f} for {m}"


def test_a_filter_told_a_hundredth_of_the_measurement_noise_fails_the_test(consistency):
    nees, nis, ne, m = consistency[0.01]
    assert _inside(nees, ne) < 0.9 and _inside(nis, m) < 0.9
    assert nis.mean() > 10 * m


EKF_SOURCES = sorted(GENERATED_C.glob("*_ekf*.c"))


@pytest.mark.parametrize("compiler", ["gcc", "clang"])
def test_every_generated_ekf_compiles_warning_free_under_strict_flags(tmp_path, compiler):
    from conftest import STRICT, compile_objects, require_tool

    cc = require_tool(compiler, compiler)
    assert len(EKF_SOURCES) == 16  # four models with sensor outputs, each with and without bias states, double and float
    compile_objects(cc, [*STRICT, "-O2", f"-I{GENERATED_C}"], EKF_SOURCES, tmp_path)


def test_the_float_ekf_cross_compiles_for_cortex_m4f_without_double_heap_or_state(tmp_path):
    """The float EKF on the Cortex-M4F: no software double, no heap, no data or bss; it needs only
    single-precision libm and its plant's functions."""
    import subprocess

    from conftest import STRICT, compile_objects, require_tool

    cc = require_tool("arm-none-eabi-gcc", "gcc-arm-none-eabi")
    nm = require_tool("arm-none-eabi-nm", "binutils-arm-none-eabi")
    flags = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", *STRICT, "-O2", f"-I{GENERATED_C}"]
    sources = [s for s in EKF_SOURCES if s.stem.endswith("_f32")]
    for src, obj in zip(sources, compile_objects(cc, flags, sources, tmp_path), strict=True):
        out = subprocess.run([nm, "-u", str(obj)], capture_output=True, text=True, check=True).stdout
        undefined = {line.split()[-1] for line in out.splitlines() if line.strip()}
        plant = src.stem.removesuffix("_f32").removesuffix("_bias").removesuffix("_ekf")
        assert undefined <= {"sinf", "cosf", "sqrtf", "atan2f", "fabsf", "memset", f"{plant}_f32_rk4_and_jacobians"}, (
            f"{src.name}: {sorted(undefined)}"
        )
        size = subprocess.run(["arm-none-eabi-size", str(obj)], capture_output=True, text=True, check=True).stdout
        text, data, bss = (int(v) for v in size.splitlines()[1].split()[:3])
        assert data == 0 and bss == 0 and text > 0
        code = src.read_text(encoding="utf-8")
        assert "malloc" not in code and "static double" not in code and "static float" not in code


@pytest.mark.parametrize("name", [EULER, QUAT])
def test_an_outlier_is_gated_out_and_the_nis_says_by_how_much(c_filters, name):
    """A motion-capture fix 1 m off (NIS about 1e6 against a gate of chi2(0.999, 6) = 22.46): the
    update is rejected, x and P come back bit for bit, and the NIS is the batched nu^T S^-1 nu; a fix
    at the estimate passes. Python and C (gates on) alike; the gate is the chi-square quantile."""
    model, p, x0, u0 = _hover(name)
    plant, pyekf = _python(name)
    flt = ekf_math.ekf(model)
    group = flt.group("mocap")
    assert group.gate == pytest.approx(scipy.stats.chi2.ppf(0.999, 6), rel=1e-12) == pyekf.GATE["mocap"]
    c = c_filters[name][0]
    P = np.diag(_noise_scales(model) ** 2)
    R = np.full(6, 1e-4)
    rows = [model.output_names.index(n) for n in group.outputs]
    y = np.array(plant.h(list(x0), list(u0), list(p)))[rows]
    for offset, accepted in ((0.0, True), (1.0, False)):
        fix = y.copy()
        fix[0] += offset
        # nu^T S^-1 nu with S = H P H^T + R: the position rows of H pick X, Y, Z; offset only in X
        expected = offset**2 / (P[0, 0] + R[0])
        for label, (xo, Po, nis) in (
            ("python", pyekf.ekf_update_mocap(list(x0), list(P.ravel()), list(u0), list(fix), list(p), list(R))),
            ("c", c.update("mocap", x0, P.ravel(), u0, fix, p, R)),
        ):
            assert nis == pytest.approx(expected, rel=1e-9, abs=1e-12), label
            assert (nis <= group.gate) == accepted
            if accepted:
                assert np.array(Po)[0] < P[0, 0]  # the fix was fused
            else:
                assert np.array_equal(np.asarray(xo), x0) and np.array_equal(np.asarray(Po), P.ravel()), label
