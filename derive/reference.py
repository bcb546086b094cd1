"""The reference every implementation is checked against: SymPy ``lambdify`` of the ``Model``.

One :class:`Reference` per model evaluates every declared function (:mod:`derive.functions`) with
numpy straight from the SymPy expressions (no generated code, no CasADi), together with each
entry's *term magnitude*; :func:`random_points` and :func:`special_points` are the seeded sample
points; :func:`relative_error` and :func:`assert_close` are the one tolerance rule. The test
suite and the benchmarks use these, and so can anyone checking an implementation of their own.

The tolerance rule. Rounding-error analysis bounds the error of evaluating an expression by a
small multiple of epsilon times its term magnitude: every sum and product taken over absolute
values (:func:`magnitude`). That is how big the terms are that a result cancels from, so a result
that is zero by cancellation (hover) is judged on the scale of its terms, not on its own.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import sympy as sp

from derive.functions import FUNCTIONS, Function, by_name
from derive.model import QUATERNION_MIN_NORM2, Model
from derive.params import INERTIA_PRODUCTS

__all__ = [
    "DT",
    "Reference",
    "assert_close",
    "inputs_of",
    "magnitude",
    "random_points",
    "random_steps",
    "rate_indices",
    "reference",
    "relative_error",
    "special_points",
]

#: The step of every RK4 comparison (s).
DT = 0.01


def magnitude(expr: sp.Expr) -> sp.Expr:
    """The expression's term magnitude: every sum and product taken over absolute values."""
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


def _symbols(model: Model, array: str) -> list[sp.Symbol]:
    """The SymPy symbols an input array stands for."""
    table = {"x": model.x, "u": model.u, "p": model.p, "U": [q.symbol for q in model.generalized]}
    return list(table[array])


def _vectorized(args: list[list[sp.Symbol]], exprs: list[sp.Expr]):
    """lambdify a list of expressions; results broadcast to the batch shape (constants too)."""
    fn = sp.lambdify(args, list(exprs), "numpy")

    def call(*values):
        with np.errstate(divide="ignore", invalid="ignore"):
            out = fn(*values)
        shape = np.broadcast_shapes(*[np.shape(v[0]) for v in values])
        return np.stack([np.broadcast_to(np.asarray(o, dtype=float), shape) for o in out])

    return call


class Reference:
    """Vectorized reference functions of one model: inputs are state-major arrays (n, N) or (n,).

    :meth:`evaluate` returns, for a declared function, each output as an array of the declared
    shape with the batch axis last (``A``: NX x NX x N); :meth:`expected` pairs each with its term
    magnitude.
    """

    def __init__(self, model: Model, functions: tuple[Function, ...] = FUNCTIONS):
        self.model = model
        self.functions = {fn.name: fn for fn in functions}

    @cache  # noqa: B019  (one Reference per model lives for the whole process)
    def _compiled(self, name: str, magnitudes: bool):
        fn = self.functions[name]
        parts = [self._matrix(fn.inputs, m, magnitudes) for m in fn.matrices(self.model)]

        def call(*values):
            return np.concatenate([part(*values) for part in parts])

        return call

    @cache  # noqa: B019
    def _matrix(self, inputs: tuple[str, ...], matrix: sp.ImmutableMatrix, magnitudes: bool):
        """One output matrix, compiled once however many functions output it (f_and_jacobians
        outputs f's and jacobians' own: the same expressions, so the same compiled reference)."""
        exprs = [magnitude(e) for e in matrix] if magnitudes else list(matrix)
        return _vectorized([_symbols(self.model, a) for a in inputs], exprs)

    def _split(self, fn: Function, flat: np.ndarray) -> list[np.ndarray]:
        out, start = [], 0
        for array in fn.output_arrays():
            n = array.size(self.model)
            out.append(flat[start : start + n].reshape(array.sizes(self.model) + flat.shape[1:]))
            start += n
        return out

    def evaluate(self, name: str, *args: np.ndarray) -> list[np.ndarray]:
        """The outputs of function ``name`` at the inputs ``args`` (in its declared order)."""
        fn = self.functions[name]
        if fn.step:
            return [self._rk4(*args)[0]]
        if fn.step_jacobians:
            return [value for value, _ in self._step_jacobians(fn, *args)]
        return self._split(fn, self._compiled(name, False)(*args))

    def magnitudes(self, name: str, *args: np.ndarray) -> list[np.ndarray]:
        """The term magnitude of every output entry of function ``name``."""
        fn = self.functions[name]
        if fn.step:
            return [self._rk4(*args)[1]]
        if fn.step_jacobians:
            return [size for _, size in self._step_jacobians(fn, *args)]
        return self._split(fn, self._compiled(name, True)(*args))

    def expected(self, name: str, *args: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """(value, term magnitude) of every output of function ``name``."""
        if self.functions[name].step_jacobians:
            return self._step_jacobians(self.functions[name], *args)
        return list(zip(self.evaluate(name, *args), self.magnitudes(name, *args)))

    def coupled_step_magnitude(self, x, u, p, dt) -> np.ndarray:
        """A coarser RK4 magnitude: |x_i| plus dt times the largest term magnitude of any entry of f.

        Rounding in one entry of f reaches every entry of the step through the stages (a float
        velocity error moves the positions), so a low-precision step is judged on this scale.
        """
        f_mag = self.magnitudes("f", x, u, p)[0]
        return np.abs(x) + dt * f_mag.max(axis=0)

    def _rk4(self, x, u, p, dt) -> tuple[np.ndarray, np.ndarray]:
        """The classical RK4 step around the reference f, renormalizing a quaternion as every
        backend does, and its magnitude ``|x| + dt/6 (|k1| + 2|k2| + 2|k3| + |k4|)`` in terms."""
        f = lambda s: self.evaluate("f", s, u, p)[0]
        size = lambda s: self.magnitudes("f", s, u, p)[0]
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        out = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        stages = [x, x + dt / 2 * k1, x + dt / 2 * k2, x + dt * k3]
        scale = np.abs(x) + dt / 6 * sum(w * size(s) for w, s in zip((1, 2, 2, 1), stages))
        rows = list(self.model.unit_quaternion)
        if rows:
            norm = np.linalg.norm(out[rows], axis=0)
            with np.errstate(invalid="ignore", divide="ignore"):
                keep = np.sum(out[rows] ** 2, axis=0) > QUATERNION_MIN_NORM2
                out[rows] = np.where(keep, out[rows] / np.where(keep, norm, 1.0), out[rows])
                scale[rows] = np.where(keep, scale[rows] / np.where(keep, norm, 1.0), scale[rows])
        return out, scale


    def _step_jacobians(self, fn: Function, x, u, p, dt) -> list[tuple[np.ndarray, np.ndarray]]:
        """(value, magnitude) of each output of a step-Jacobian function: the chain rule through the
        four RK4 stages on the reference's own f and Jacobians (SymPy's), then the quaternion's
        projection by the derivative of q/|q|. The magnitude of each entry runs the same recurrence
        over term magnitudes (how big the products are that the entry sums), with a floor below;
        x_next is judged as the step itself is (:meth:`coupled_step_magnitude`)."""
        single = np.ndim(x) == 1
        x, u, p = (np.asarray(v, dtype=float).reshape(np.shape(v)[0], -1) for v in (x, u, p))
        nx, count = self.model.nx, x.shape[1]
        eye = np.zeros((nx, nx + self.model.nu, count))
        eye[np.arange(nx), np.arange(nx)] = 1.0

        def stage(state):
            k = self.evaluate("f", state, u, p)[0]
            (a, b), (a_size, b_size) = self.evaluate("jacobians", state, u, p), self.magnitudes("jacobians", state, u, p)
            return k, np.concatenate([a, b], axis=1), np.concatenate([a_size, b_size], axis=1)

        k, dk, dk_size = stage(x)
        k_sum, dk_sum, size_sum = k.copy(), dk.copy(), dk_size.copy()
        for h, weight in ((dt / 2, 2.0), (dt / 2, 2.0), (dt, 1.0)):
            m, m_size = eye + h * dk, eye + np.abs(h) * dk_size
            k, jac, jac_size = stage(x + h * k)
            dk = np.einsum("imn,mjn->ijn", jac[:, :nx], m)
            dk[:, nx:] += jac[:, nx:]
            dk_size = np.einsum("imn,mjn->ijn", jac_size[:, :nx], m_size)
            dk_size[:, nx:] += jac_size[:, nx:]
            k_sum, dk_sum, size_sum = k_sum + weight * k, dk_sum + weight * dk, size_sum + weight * dk_size
        total = eye + dt / 6 * dk_sum
        total_size = eye + np.abs(dt) / 6 * size_sum
        x_next = x + dt / 6 * k_sum
        rows = list(self.model.unit_quaternion)
        if rows:  # where rk4 renormalizes: x_next's q/|q| and the rows through its derivative
            norm = np.linalg.norm(x_next[rows], axis=0)
            keep = np.sum(x_next[rows] ** 2, axis=0) > QUATERNION_MIN_NORM2
            with np.errstate(invalid="ignore", divide="ignore"):
                divisor = np.where(keep, norm, 1.0)
                qn = np.where(keep, x_next[rows] / divisor, x_next[rows])
                dot = np.einsum("kn,kjn->jn", qn, total[rows])
                total[rows] = np.where(keep, (total[rows] - qn[:, None, :] * dot[None]) / divisor, total[rows])
                size_dot = np.einsum("kn,kjn->jn", np.abs(qn), total_size[rows])
                total_size[rows] = np.where(
                    keep, (total_size[rows] + np.abs(qn)[:, None, :] * size_dot[None]) / divisor, total_size[rows]
                )
                x_next[rows] = qn
        # An entry whose terms all vanish at the point (dX/dphi at hover) still carries the rounding of
        # the other entries it is chained with, in an implementation that orders the products
        # differently (CasADi's 1e-22 there): each entry's magnitude is at least 1e-6 of the point's largest.
        total_size = np.maximum(total_size, 1e-6 * total_size.max(axis=(0, 1)))
        out = {
            "x_next": (x_next, self.coupled_step_magnitude(x, u, p, dt)),
            "A_d": (total[:, :nx], total_size[:, :nx]),
            "B_d": (total[:, nx:], total_size[:, nx:]),
        }
        results = [out[a] for a in fn.outputs]
        if single:
            results = [(v[..., 0], size[..., 0]) for v, size in results]
        return results


@cache
def reference(model: Model) -> Reference:
    """The reference of ``model`` for the declared functions, built once per process."""
    return Reference(model)


def inputs_of(model: Model, name: str, x: np.ndarray, u: np.ndarray, p: np.ndarray, dt: float = DT) -> list:
    """The inputs of function ``name`` at a point (or batch) x, u, p, in its declared order.

    ``U`` (the allocation's input) is the reference mixer's output at u, so that the allocation is
    checked on thrusts and torques the rotors can produce.
    """
    fn = by_name(name)
    values = {"x": x, "u": u, "p": p, "dt": dt}
    if "U" in fn.inputs:
        values["U"] = reference(model).evaluate("mixer", u, p)[0]
    return [values[a] for a in fn.inputs]


def random_points(
    model: Model, n: int, seed: int, *, nominal: np.ndarray, rotor_speeds: tuple[float, float] = (0.0, 800.0),
    param_scale: tuple[float, float] = (0.5, 2.0),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeded states, inputs and parameter sets, state-major: x (NX, n), u (NU, n), p (NP, n).

    Positions N(0, 10 m), velocities N(0, 5 m/s), rates N(0, 3 rad/s); Euler angles over the full
    circle with pitch kept within +-1.5 rad, or a uniformly random unit quaternion; rotor speeds
    (inputs, or states of a motor model) and rotor-speed commands uniform in ``rotor_speeds`` (rad/s);
    wind N(0, 5 m/s); parameters ``nominal`` times a factor uniform in ``param_scale``, each drawn
    independently, signed ones (sensor biases) ``nominal`` plus N(0, 0.1), and products of inertia
    uniform within 0.2 of the smallest drawn principal moment (a positive definite tensor). A state or input
    this sampler does not know is an error, so a new option must say how to sample it.
    """
    rng = np.random.default_rng(seed)
    x = np.full((model.nx, n), np.nan)
    x[model.indices("X", "Y", "Z")] = rng.normal(0, 10, (3, n))
    if model.unit_quaternion:
        q = rng.normal(size=(4, n))
        x[list(model.unit_quaternion)] = q / np.linalg.norm(q, axis=0)
    else:
        x[model.index("phi")] = rng.uniform(-np.pi, np.pi, n)
        x[model.index("theta")] = rng.uniform(-1.5, 1.5, n)
        x[model.index("psi")] = rng.uniform(-np.pi, np.pi, n)
    x[model.indices("X_dot", "Y_dot", "Z_dot")] = rng.normal(0, 5, (3, n))
    x[rate_indices(model)] = rng.normal(0, 3, (3, n))
    u = rng.uniform(*rotor_speeds, (model.nu, n))
    p = np.asarray(nominal, dtype=float)[:, None] * rng.uniform(*param_scale, (model.npar, n))
    # Beyond the base layout (the draws above keep the base models' points as they were):
    rotor_states = _rotor_states(model)
    if rotor_states:
        x[rotor_states] = rng.uniform(*rotor_speeds, (len(rotor_states), n))
    wind = _wind_inputs(model)
    if wind:
        u[wind] = rng.normal(0, 5, (len(wind), n))
    throttles = [i for i, q in enumerate(model.input_names) if q.startswith("throttle")]
    if throttles:  # duty cycles, a little beyond [0, 1] so that the clipping is exercised
        u[throttles] = rng.uniform(-0.2, 1.2, (len(throttles), n))
    coils = [i for i, q in enumerate(model.states) if q.unit == "A"]
    if coils:
        x[coils] = rng.normal(0, 10, (len(coils), n))
    if model.has_states("soc"):
        x[model.index("soc")] = rng.uniform(0.0, 1.0, n)
    products = [i for i, q in enumerate(model.params) if q.name in _PRODUCTS]
    signed = [i for i, q in enumerate(model.params) if getattr(q, "signed", False) and i not in products]
    if signed:
        p[signed] = np.asarray(nominal, dtype=float)[signed, None] + rng.normal(0, 0.1, (len(signed), n))
    if products:  # within 0.2 of the smallest moment: diagonally dominant, so a physical (definite) tensor
        smallest = p[[model.param_names.index(k) for k in ("Ixx", "Iyy", "Izz")]].min(axis=0)
        p[products] = smallest * rng.uniform(-0.2, 0.2, (len(products), n))
    unknown = [model.state_names[i] for i in range(model.nx) if np.isnan(x[i]).any()]
    if unknown:
        raise ValueError(f"{model.name}: random_points does not know how to sample the state(s) {unknown}")
    return x, u, p


_PRODUCTS = frozenset(q.name for q in INERTIA_PRODUCTS)


def _rotor_states(model: Model) -> list[int]:
    """The rotor speeds that are states (a motor model), by position."""
    names = {str(s) for s in model.rotor_speeds}
    return [i for i, n in enumerate(model.state_names) if n in names]


def _wind_inputs(model: Model) -> list[int]:
    return [i for i, n in enumerate(model.input_names) if n.startswith("wind_")]


def random_steps(n: int, seed: int, low: float = 1e-4, high: float = 0.05) -> np.ndarray:
    """Seeded RK4 step lengths (s), uniform in [low, high], as a (1, n) row."""
    return np.random.default_rng(seed).uniform(low, high, (1, n))


def rate_indices(model: Model) -> list[int]:
    """The angular-rate states: body rates p, q, r, or the Euler-angle rates standing in for them."""
    return model.indices(*model.rate_names)


def special_points(
    model: Model, nominal: np.ndarray, hover_speed: float
) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """Hover, stopped rotors, large angles and rates (and theta = 90 degrees where the model is
    singular there), at the ``nominal`` parameters: (label, x, u, p) each."""
    p = np.asarray(nominal, dtype=float)
    rotors, wind = _rotor_states(model), _wind_inputs(model)
    throttles = [i for i, q in enumerate(model.input_names) if q.startswith("throttle")]
    hover_u = np.full(model.nu, hover_speed)
    hover_u[wind] = 0.0
    hover_u[throttles] = 0.6  # about hover for the DC models' airframe (the exact duty depends on soc)
    level = np.zeros(model.nx)
    if model.unit_quaternion:
        level[model.index("qw")] = 1.0
    if model.has_states("soc"):
        level[model.index("soc")] = 1.0
    stopped = level.copy()
    level[rotors] = hover_speed  # a motor model hovers with its rotors at the hover speed
    points = [("hover", level, hover_u, p), ("rotors stopped", stopped, np.zeros(model.nu), p)]
    big = level.copy()
    big[rotors] = 700.0
    if model.unit_quaternion:
        big[list(model.unit_quaternion)] = [0.0, 1.0, 0.0, 0.0]  # upside down
    else:
        big[model.indices("phi", "theta", "psi")] = [3.1, 1.55 if model.euler_singular else 1.2, -3.1]
    big[rate_indices(model)] = [20.0, -15.0, 8.0]
    big_u = np.full(model.nu, 700.0)
    big_u[wind] = [12.0, -8.0, 3.0][: len(wind)]
    big_u[throttles] = 1.0
    points.append(("large angles and rates", big, big_u, p))
    if model.euler_singular:
        singular = level.copy()
        singular[model.index("theta")] = np.pi / 2
        singular[rate_indices(model)] = [0.3, 0.2, 0.1]
        points.append(("theta = 90 degrees", singular, hover_u, p))
    return points


def relative_error(actual: np.ndarray, expected: np.ndarray, magnitude: np.ndarray) -> np.ndarray:
    """Entrywise |actual - expected| / max(|expected|, magnitude).

    Entries that are exactly equal (structural zeros included) give 0; an exact zero expected where
    actual is not gives inf unless the magnitude says terms were there.
    """
    scale = np.maximum(np.abs(expected), magnitude)
    diff = np.abs(np.asarray(actual, dtype=float) - expected)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(diff == 0, 0.0, diff / scale)


def assert_close(actual, expected, magnitude=0.0, tol: float = 1e-12, floor: float = 0.0, label: str = "") -> None:
    """Fail unless ``|actual - expected| <= tol max(floor, |expected|, magnitude)`` everywhere.

    ``floor`` is an absolute scale for results near zero (1 where the values are O(1) physics).
    """
    actual, expected, magnitude = np.broadcast_arrays(*(np.asarray(v, float) for v in (actual, expected, magnitude)))
    bound = tol * np.maximum(floor, np.maximum(np.abs(expected), magnitude))
    bad = ~(np.abs(actual - expected) <= bound)
    if bad.any():
        with np.errstate(divide="ignore", invalid="ignore"):
            worst = np.max((np.abs(actual - expected) / bound)[bad])
        raise AssertionError(f"{label}: {int(bad.sum())} entries differ; worst by {worst:.3g} x the bound {tol:g}")
