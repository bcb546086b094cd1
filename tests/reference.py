"""Reference evaluations (SymPy ``lambdify``) and the seeded sample points every cross-check uses.

The reference is the SymPy expression of the ``Model`` evaluated by ``lambdify`` with numpy, and an
RK4 step written here around it; no generated code is involved.
"""

from __future__ import annotations

from functools import cache, cached_property

import numpy as np
import sympy as sp

from derive.airframes import builtin_airframe
from derive.model import Model
from derive.physics import build_model

U_SYMBOLS = sp.symbols("U1:5", real=True)


def magnitude(expr: sp.Expr) -> sp.Expr:
    """The expression's term magnitude: every sum and product taken over absolute values.

    Rounding error analysis bounds the error of evaluating ``expr`` by a small multiple of
    epsilon times this magnitude; it is how big the terms are that a result cancels from, so a
    result that is zero by cancellation (hover) is judged on the scale of its terms.
    """
    if expr.is_Atom:
        return sp.Abs(expr)
    if isinstance(expr, sp.Add):
        return sp.Add(*[magnitude(a) for a in expr.args])
    if isinstance(expr, sp.Mul):
        return sp.Mul(*[magnitude(a) for a in expr.args])
    if isinstance(expr, sp.Pow) and expr.exp.is_number:
        return magnitude(expr.base) ** expr.exp
    if isinstance(expr, sp.Piecewise):
        return sp.Piecewise(*[(magnitude(e), c) for e, c in expr.args])
    return sp.Abs(expr)  # sin, cos, ...: the magnitude of the value


def _vectorized(args, exprs):
    """lambdify a list of expressions; results broadcast to the batch shape (constants too)."""
    fn = sp.lambdify(args, list(exprs), "numpy")

    def call(*values):
        with np.errstate(divide="ignore", invalid="ignore"):
            out = fn(*values)
        shape = np.broadcast_shapes(*[np.shape(v[0]) for v in values])
        return np.stack([np.broadcast_to(np.asarray(o, dtype=float), shape) for o in out])

    return call


class Reference:
    """Vectorized reference functions of one model: inputs are state-major arrays (n, N)."""

    def __init__(self, model: Model):
        self.model = model

    @cached_property
    def _f(self):
        m = self.model
        return _vectorized([m.x, m.u, m.p], m.rhs)

    @cached_property
    def _f_magnitude(self):
        m = self.model
        return _vectorized([m.x, m.u, m.p], [magnitude(e) for e in m.rhs])

    def f(self, x, u, p):
        return self._f(x, u, p)

    def f_magnitude(self, x, u, p):
        return self._f_magnitude(x, u, p)

    @cached_property
    def _jac_magnitude(self):
        m = self.model
        entries = list(m.rhs.jacobian(m.x)) + list(m.rhs.jacobian(m.u))
        return _vectorized([m.x, m.u, m.p], [magnitude(e) for e in entries])

    def jacobians_magnitude(self, x, u, p):
        m = self.model
        out = self._jac_magnitude(x, u, p)
        return out[: m.nx * m.nx].reshape((m.nx, m.nx) + out.shape[1:]), out[m.nx * m.nx :].reshape(
            (m.nx, m.nu) + out.shape[1:]
        )

    @cached_property
    def _jac(self):
        m = self.model
        return _vectorized([m.x, m.u, m.p], list(m.rhs.jacobian(m.x)) + list(m.rhs.jacobian(m.u)))

    def jacobians(self, x, u, p):
        m = self.model
        out = self._jac(x, u, p)
        return out[: m.nx * m.nx].reshape((m.nx, m.nx) + out.shape[1:]), out[m.nx * m.nx :].reshape(
            (m.nx, m.nu) + out.shape[1:]
        )

    def rk4(self, x, u, p, dt):
        k1 = self.f(x, u, p)
        k2 = self.f(x + 0.5 * dt * k1, u, p)
        k3 = self.f(x + 0.5 * dt * k2, u, p)
        k4 = self.f(x + dt * k3, u, p)
        out = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        q = list(self.model.unit_quaternion)
        if q:
            out[q] = out[q] / np.linalg.norm(out[q], axis=0)
        return out

    @cached_property
    def _mixer(self):
        m = self.model
        return _vectorized([m.u, m.p], m.mixer)

    def mixer(self, u, p):
        return self._mixer(u, p)

    @cached_property
    def _mixer_magnitude(self):
        m = self.model
        return _vectorized([m.u, m.p], [magnitude(e) for e in m.mixer])

    def mixer_magnitude(self, u, p):
        return self._mixer_magnitude(u, p)

    @cached_property
    def _allocate_magnitude(self):
        m = self.model
        return _vectorized([sp.Matrix(U_SYMBOLS), m.p], [magnitude(e) for e in m.allocation * sp.Matrix(U_SYMBOLS)])

    def allocate_magnitude(self, U, p):
        return self._allocate_magnitude(U, p)

    def expected(self, x, u, p, dt):
        """Every function's reference value and term magnitude over a batch: {what: [(value, magnitude)]}.

        The RK4 magnitude of each entry is |x_i| plus dt times the largest term magnitude of f: every
        stage increment (velocities feeding positions included) is made of terms of that size.
        """
        f, fm = self.f(x, u, p), self.f_magnitude(x, u, p)
        jac, jacm = self.jacobians(x, u, p), self.jacobians_magnitude(x, u, p)
        U, Um = self.mixer(u, p), self.mixer_magnitude(u, p)
        out = {
            "f": [(f, fm)],
            "jacobians": list(zip(jac, jacm)),
            "f_and_jacobians": [(f, fm), *zip(jac, jacm)],
            "rk4": [(self.rk4(x, u, p, dt), np.abs(x) + dt * fm.max(axis=0))],
            "mixer": [(U, Um)],
            "allocate": [(self.allocate(U, p), self.allocate_magnitude(U, p))],
        }
        return out

    @cached_property
    def _allocate(self):
        m = self.model
        return _vectorized([sp.Matrix(U_SYMBOLS), m.p], m.allocation * sp.Matrix(U_SYMBOLS))

    def allocate(self, U, p):
        return self._allocate(U, p)


@cache
def reference(name: str) -> Reference:
    return Reference(build_model(name))


def random_points(model: Model, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeded states, rotor speeds and parameter sets, state-major: x (NX, n), u (NU, n), p (NP, n).

    Angles cover the full circle (pitch kept off +-90 degrees for the Euler models), rotor speeds
    0..800 rad/s, parameters 0.5..2 times the OS4 values, each drawn independently.
    """
    rng = np.random.default_rng(seed)
    x = np.empty((model.nx, n))
    x[0:3] = rng.normal(0, 10, (3, n))
    if model.unit_quaternion:
        q = rng.normal(size=(4, n))
        x[3:7] = q / np.linalg.norm(q, axis=0)
        x[7:10] = rng.normal(0, 5, (3, n))
        x[10:13] = rng.normal(0, 3, (3, n))
    else:
        x[3] = rng.uniform(-np.pi, np.pi, n)
        x[4] = rng.uniform(-1.5, 1.5, n)
        x[5] = rng.uniform(-np.pi, np.pi, n)
        x[6:9] = rng.normal(0, 5, (3, n))
        x[9:12] = rng.normal(0, 3, (3, n))
    u = rng.uniform(0, 800, (model.nu, n))
    p = np.array(builtin_airframe().values)[:, None] * rng.uniform(0.5, 2.0, (model.np, n))
    return x, u, p


def special_points(model: Model) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """Hover, large angles and zero rotor speed, with the OS4 parameters."""
    frame = builtin_airframe()
    p = np.array(frame.values)
    hover_u = np.full(model.nu, frame.hover_speed())
    level = np.zeros(model.nx)
    if model.unit_quaternion:
        level[3] = 1.0
    points = [("hover", level, hover_u, p), ("rotors stopped", level, np.zeros(model.nu), p)]
    big = level.copy()
    if model.unit_quaternion:
        big[3:7] = [0.0, 1.0, 0.0, 0.0]  # upside down
        big[10:13] = [20.0, -15.0, 8.0]
    else:
        big[3:6] = [3.1, 1.55 if model.euler_singular else 1.2, -3.1]
        big[9:12] = [20.0, -15.0, 8.0]
    points.append(("large angles and rates", big, np.full(model.nu, 700.0), p))
    if model.euler_singular:
        singular = level.copy()
        singular[4] = np.pi / 2
        singular[9:12] = [0.3, 0.2, 0.1]
        points.append(("theta = 90 degrees", singular, hover_u, p))
    return points


def relative_error(actual: np.ndarray, expected: np.ndarray, magnitude: np.ndarray) -> np.ndarray:
    """Entrywise |actual - expected| / magnitude (the term magnitude, at least |expected|).

    Entries that are exactly zero in both (structural zeros) give 0; an exact zero expected where
    actual is not gives inf unless the magnitude says terms were there.
    """
    scale = np.maximum(np.abs(expected), magnitude)
    diff = np.abs(actual - expected)
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.where(diff == 0, 0.0, diff / scale)
    return err


FUNCTIONS = ("f", "jacobians", "f_and_jacobians", "rk4", "mixer", "allocate")
DT = 0.01


def compare_with_reference(evaluate, name: str, tol: float, points, dtype) -> dict[str, float]:
    """Evaluate every function at every point with ``evaluate(model, what, *args, dt)`` and
    check it against the reference; returns the worst relative error per function."""
    model, ref = build_model(name), reference(name)
    labels = [label for label, *_ in points]
    # Inputs rounded to the implementation's precision first, so only the arithmetic is compared.
    x, u, p = (np.stack([np.asarray(pt[k], dtype=dtype).astype(float) for pt in points], axis=1) for k in (1, 2, 3))
    expected = ref.expected(x, u, p, DT)
    U = expected["mixer"][0][0].astype(dtype).astype(float)
    expected["allocate"] = [(ref.allocate(U, p), ref.allocate_magnitude(U, p))]
    worst = {}
    for what in FUNCTIONS:
        got = [[] for _ in expected[what]]
        for i in range(len(points)):
            args = (U[:, i], p[:, i]) if what == "allocate" else (u[:, i], p[:, i]) if what == "mixer" else (
                x[:, i], u[:, i], p[:, i])
            for k, out in enumerate(evaluate(model, what, *args, dt=DT if what == "rk4" else None)):
                got[k].append(np.asarray(out, dtype=float))
        for k, (value, mag) in enumerate(expected[what]):
            actual = np.stack(got[k], axis=-1)
            err = relative_error(actual, value, mag)
            per_point = err.reshape(-1, err.shape[-1]).max(axis=0)
            worst[what] = max(worst.get(what, 0.0), float(per_point.max()))
            bad = int(per_point.argmax())
            assert per_point[bad] <= tol, f"{name} {what} at {labels[bad]}: relative error {per_point[bad]:.3g} > {tol:g}"
    return worst
