"""The extended Kalman filter of a model with sensor outputs, declared in SymPy once.

The filter's state is the model's state ``x``; its covariance ``P`` lives in the error coordinates
``e`` (``NE`` of them, :attr:`Filter.error_names`): the state's own coordinates for an Euler-angle
model (``NE = NX``), and for a quaternion model the multiplicative attitude error ``rot_x, rot_y,
rot_z`` in place of ``qw..qz`` (``NE = NX - 1``): the true attitude is ``q = q_hat (x) [1, e_rot / 2]``
to first order, a rotation vector in the body frame (the coordinates of
:func:`derive.analysis.error_state`, which the LQR is designed in).

Prediction (:func:`propagation`): ``x+ = rk4(x, u, p, dt)`` (the plant's generated step, quaternion
renormalized), ``A_d`` from the plant's ``rk4_and_jacobians`` (the renormalization included), mapped
to the error coordinates, ``A_e = T(x+) A_d E(x)``, and ``P+ = A_e P A_e^T + Q``. The covariance
propagation is written out on the structural non-zeros of ``A_e`` (known when the code is generated,
:func:`step_pattern`): ``M = A_e P`` only where a row of ``A_e`` meets ``P``, then the upper triangle of
``M A_e^T + Q``, mirrored; products of a structural 1 drop the factor. ``P`` and ``Q`` are read from
their upper triangles (symmetric by contract).

Updates (:func:`measurement`), one per sensor group the model measures (:data:`GROUPS`): the
residual ``nu = y - h(x, u, p)`` (angles wrapped to [-pi, pi]; a measured quaternion's residual is the
rotation vector ``2 sign(w) vec(q_hat^-1 (x) y_q)``, three entries) and its Jacobian ``H = -d nu / d e``
(``dh/dx E(x)``; for a measured quaternion ``sign(w) (w I - [v]x)`` with ``(w, v) = q_hat^-1 (x) y_q``,
the identity when the two agree), both printed with CSE. The
generated update processes the group's entries one at a time with one linearization at the prior
(``R`` diagonal: independent noise per entry, as the sensor models draw it), which equals the batched
update; each entry's covariance update is the Joseph form ``(I - k h) P (I - k h)^T + r k k^T``,
written out for a scalar measurement. The group's normalized innovation squared (NIS) is the sum of
the entries' ``nu_i^2 / s_i`` (the batched ``nu^T S^-1 nu``); above the group's gate (the chi-square
quantile :data:`GATE_PROBABILITY` of its degrees of freedom) the update is rejected: x and P come
back unchanged, with the NIS.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import scipy.stats
import sympy as sp

from derive.analysis.observability import SENSOR_GROUPS
from derive.chain import chain
from derive.controllers.lqr import ROTATION_VECTOR
from derive.model import Model

__all__ = ["GATE_PROBABILITY", "GROUPS", "Filter", "Group", "ekf", "measurement", "propagation", "step_pattern"]

#: The sensor groups an EKF update exists for, in the order the files list them.
GROUPS = tuple(SENSOR_GROUPS)
#: The probability of the chi-square quantile each group's gate is set at (1 in 1000 consistent
#: updates rejected).
GATE_PROBABILITY = 0.999
#: Outputs that are angles: their residual is wrapped to [-pi, pi].
_ANGLES = ("phi", "theta", "psi")
_QUATERNION = ("qw", "qx", "qy", "qz")


@dataclass(frozen=True)
class Group:
    """One sensor group's update.

    Attributes
    ----------
    name : the group (:data:`GROUPS`).
    outputs : the model outputs it measures, in output order: the entries of ``y``.
    residuals : the entries of the residual ``nu`` (and of the diagonal ``R``): the outputs, with a
        measured quaternion's four as the three of its rotation vector (``mocap_rot_x..z``).
    gate : the chi-square quantile of ``len(residuals)`` degrees of freedom at :data:`GATE_PROBABILITY`.
    """

    name: str
    outputs: tuple[str, ...]
    residuals: tuple[str, ...]
    gate: float


@dataclass(frozen=True)
class Filter:
    """A model's EKF: its error coordinates and sensor groups.

    Attributes
    ----------
    model : the plant.
    error_names : the NE error coordinates.
    quaternion : the indices of ``qw..qz`` in ``x`` (empty for an Euler-angle model).
    rotation : the indices of ``rot_x..rot_z`` in the error (empty without a quaternion).
    groups : the groups the model measures, in :data:`GROUPS` order.
    biases : the model's sensor-bias parameters the filter estimates as states instead (random walks
        appended to x and to the error, ``gyro_bias_x`` ... ``accel_bias_z``), or () for none.
    """

    model: Model
    error_names: tuple[str, ...]
    quaternion: tuple[int, ...]
    rotation: tuple[int, ...]
    groups: tuple[Group, ...]
    biases: tuple[str, ...] = ()

    @property
    def ne(self) -> int:
        return len(self.error_names)

    @property
    def nx(self) -> int:
        """The filter's state: the plant's, then the estimated biases."""
        return self.model.nx + len(self.biases)

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.model.state_names + self.biases

    @property
    def prefix(self) -> str:
        return f"{self.model.name}_ekf_bias" if self.biases else f"{self.model.name}_ekf"

    def group(self, name: str) -> Group:
        for g in self.groups:
            if g.name == name:
                return g
        raise KeyError(f"{self.model.name} has no sensor group {name!r}; it has {[g.name for g in self.groups]}")

    def error_index(self, state: int) -> int:
        """The error coordinate of a filter state (:attr:`state_names`) that is not in the quaternion."""
        return self.error_names.index(self.state_names[state])

    def bias_symbols(self) -> tuple[sp.Symbol, ...]:
        """The symbols of the estimated biases as filter states (``x_gyro_bias_x`` when printed)."""
        return tuple(sp.Symbol(f"{name}_state", real=True) for name in self.biases)


def _residual_names(model: Model, outputs: tuple[str, ...]) -> tuple[str, ...]:
    out: list[str] = []
    for name in outputs:
        base, _, component = name.rpartition("_")
        if model.unit_quaternion and component in _QUATERNION:
            out += [f"{base}_{r}" for r in ROTATION_VECTOR] if component == "qw" else []
            continue
        out.append(name)
    return tuple(out)


#: The sensor-bias parameters an EKF with ``biases`` estimates as states (derive.options.imu's).
BIAS_PARAMETERS = tuple(f"{kind}_bias_{axis}" for kind in ("gyro", "accel") for axis in "xyz")


@cache
def ekf(model: Model, biases: bool = False) -> Filter:
    """The EKF of ``model``: a model with outputs of at least one sensor group; with ``biases``, the
    gyroscope's and accelerometer's biases (:data:`BIAS_PARAMETERS`) are filter states.

    Raises
    ------
    ValueError
        For a model without sensor outputs, with a quaternion whose attitude is measured in part, or
        without the bias parameters asked for.
    """
    names = model.state_names
    quaternion = tuple(model.unit_quaternion)
    if quaternion and tuple(names[i] for i in quaternion) != _QUATERNION:
        raise ValueError(f"{model.name}: the EKF expects the quaternion's states named {_QUATERNION}")
    errors: list[str] = []
    for i, name in enumerate(names):
        if quaternion and i in quaternion:
            if i == quaternion[0]:
                errors += ROTATION_VECTOR
            continue
        errors.append(name)
    groups = []
    for group, prefixes in SENSOR_GROUPS.items():
        outputs = tuple(n for n in model.output_names if n.startswith(prefixes))
        if not outputs:
            continue
        measured = [n for n in outputs if n.rsplit("_", 1)[-1] in _QUATERNION]
        if quaternion and measured and len(measured) != 4:
            raise ValueError(f"{model.name}: group {group} measures part of the quaternion ({measured})")
        residuals = _residual_names(model, outputs)
        groups.append(Group(group, outputs, residuals, float(scipy.stats.chi2.ppf(GATE_PROBABILITY, len(residuals)))))
    if not groups:
        raise ValueError(
            f"{model.name} has no sensor outputs for an EKF (the options imu, mocap, rpm add them); "
            f"its outputs are {', '.join(model.output_names) or 'none'}"
        )
    rotation = tuple(errors.index(r) for r in ROTATION_VECTOR) if quaternion else ()
    estimated: tuple[str, ...] = ()
    if biases:
        missing = [n for n in BIAS_PARAMETERS if n not in model.param_names]
        if missing:
            raise ValueError(f"{model.name} has no sensor biases to estimate (no parameters {', '.join(missing)}: the option imu adds them)")
        estimated = BIAS_PARAMETERS
    return Filter(model, tuple(errors) + estimated, quaternion, rotation, tuple(groups), estimated)


def _left(q) -> sp.Matrix:
    """L(q) with ``q (x) a = L(q) a`` (Hamilton product, scalar first)."""
    w, x, y, z = q
    return sp.Matrix([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


def _tangent(flt: Filter, x) -> sp.Matrix:
    """E(x), NX x NE: ``dx = E de`` (the quaternion's block ``L(q)[:, 1:] / 2``)."""
    E = sp.zeros(flt.nx, flt.ne)
    for i in range(flt.nx):
        if i not in flt.quaternion:
            E[i, flt.error_index(i)] = 1
    if flt.quaternion:
        block = _left([x[i] for i in flt.quaternion])[:, 1:] / 2
        for a, i in enumerate(flt.quaternion):
            for b, k in enumerate(flt.rotation):
                E[i, k] = block[a, b]
    return E


def _cotangent(flt: Filter, x) -> sp.Matrix:
    """T(x), NE x NX: ``de = T dx`` (the quaternion's block ``2 L(q^-1)[1:, :]``); ``T E = I`` at a unit q."""
    T = sp.zeros(flt.ne, flt.nx)
    for i in range(flt.nx):
        if i not in flt.quaternion:
            T[flt.error_index(i), i] = 1
    if flt.quaternion:
        w, qx, qy, qz = (x[i] for i in flt.quaternion)
        block = 2 * _left([w, -qx, -qy, -qz])[1:, :]
        for a, k in enumerate(flt.rotation):
            for b, i in enumerate(flt.quaternion):
                T[k, i] = block[a, b]
    return T


@cache
def step_pattern(model: Model) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """A_d's structure, as row-major flat indices: (entries that vary, entries that are exactly 1).
    Every other entry is 0 at every point. From the chain rule through the stages
    (:func:`derive.chain.chain`); the quaternion's rows mix through the renormalization's derivative,
    so each of them has the union of their patterns, all varying."""
    nx = model.nx
    steps = chain(model)
    reached = {index for writes in steps.writes for array, index, *_ in writes if array == "A_d"}
    ones = {index for array, index, value in steps.rest if array == "A_d" and value == 1}
    quat = set(model.unit_quaternion)
    if quat:
        columns = {i % nx for i in reached | ones if i // nx in quat}
        mixed = {r * nx + c for r in quat for c in columns}
        reached |= mixed
        ones -= mixed
    return tuple(sorted(reached)), tuple(sorted(ones))


def _symbols(prefix: str, rows: int, cols: int) -> list[list[sp.Symbol]]:
    return [[sp.Symbol(f"{prefix}_{i}_{j}", real=True) for j in range(cols)] for i in range(rows)]


@dataclass(frozen=True)
class Propagation:
    """The covariance propagation's math, in the symbols of its inputs.

    ``x``, ``x_next`` : the state before and after the step (symbols, NX each).
    ``A_d`` : NX x NX symbols (the varying entries; structural 0 and 1 are numbers in ``A_e``).
    ``P``, ``Q`` : NE x NE symbols, ``P[i][j] is P[j][i]`` (the upper triangle's).
    ``A_e`` : NE x NE, the error-coordinate Jacobian in those symbols.
    ``mapped`` : (symbol, expression) of the entries of ``A_e`` that are no lone symbol or number
        (a quaternion's rows and columns); ``entries`` is A_e with them in their place, which
        ``products`` and ``upper`` read.
    ``products`` : (symbol, expression) of ``M = A_e P``'s entries that are not 0.
    ``upper`` : (i, j, expression) of ``P+`` for j >= i, in the ``products``' symbols.
    """

    x: tuple[sp.Symbol, ...]
    x_next: tuple[sp.Symbol, ...]
    A_d: tuple[tuple[sp.Symbol, ...], ...]
    P: tuple[tuple[sp.Symbol, ...], ...]
    Q: tuple[tuple[sp.Symbol, ...], ...]
    A_e: sp.ImmutableMatrix
    mapped: tuple[tuple[sp.Symbol, sp.Expr], ...]
    entries: sp.ImmutableMatrix
    products: tuple[tuple[sp.Symbol, sp.Expr], ...]
    upper: tuple[tuple[int, int, sp.Expr], ...]


def _symmetric(prefix: str, n: int) -> list[list[sp.Symbol]]:
    full = _symbols(prefix, n, n)
    return [[full[min(i, j)][max(i, j)] for j in range(n)] for i in range(n)]


@cache
def propagation(model: Model, biases: bool = False) -> Propagation:
    """``P+ = A_e P A_e^T + Q`` on the structural non-zeros of ``A_e`` (see the module docstring); the
    estimated biases are random walks (their rows of the step's Jacobian the identity)."""
    flt = ekf(model, biases)
    nx, ne = model.nx, flt.ne
    x = tuple(sp.Symbol(f"x_{n}", real=True) for n in flt.state_names)
    x_next = tuple(sp.Symbol(f"x_next_{n}", real=True) for n in flt.state_names)
    a = _symbols("A_d", nx, nx)
    varying, ones = step_pattern(model)
    A_d = sp.eye(flt.nx)
    for index in range(nx * nx):
        A_d[index // nx, index % nx] = 0
    for index in varying:
        A_d[index // nx, index % nx] = a[index // nx][index % nx]
    for index in ones:
        A_d[index // nx, index % nx] = 1
    A_e = sp.ImmutableMatrix(_cotangent(flt, x_next) * A_d * _tangent(flt, x)).applyfunc(sp.expand)
    P, Q = _symmetric("P", ne), _symmetric("Q", ne)
    mapped, entries = [], sp.zeros(ne, ne)
    for i in range(ne):
        for j in range(ne):
            e = A_e[i, j]
            if e.is_Symbol or e.is_Number:
                entries[i, j] = e
            else:
                entries[i, j] = sp.Symbol(f"e_{i}_{j}", real=True)
                mapped.append((entries[i, j], e))
    nonzero = {(i, k) for i in range(ne) for k in range(ne) if A_e[i, k] != 0}
    # M[i, k] is read by the upper triangle's (i, j >= i) only where row j of A_e has column k
    needed = {(i, k) for i in range(ne) for j in range(i, ne) for k in range(ne) if (j, k) in nonzero}
    products, M = [], {}
    for i in range(ne):
        for j in range(ne):
            terms = [entries[i, k] * P[k][j] for k in range(ne) if (i, k) in nonzero]
            if terms and (i, j) in needed:
                symbol = sp.Symbol(f"m_{i}_{j}", real=True)
                products.append((symbol, sp.Add(*terms)))
                M[i, j] = symbol
    upper = []
    for i in range(ne):
        for j in range(i, ne):
            terms = [M[i, k] * entries[j, k] for k in range(ne) if (i, k) in M and (j, k) in nonzero]
            upper.append((i, j, sp.Add(*terms) + Q[i][j]))
    return Propagation(x, x_next, tuple(map(tuple, a)), tuple(map(tuple, P)), tuple(map(tuple, Q)), A_e,
                       tuple(mapped), sp.ImmutableMatrix(entries), tuple(products), tuple(upper))  # fmt: skip


@dataclass(frozen=True)
class Measurement:
    """One group's residual and its Jacobian in the error coordinates.

    ``nu`` : the residual entries (expressions of x, u, p and y).
    ``H`` : len(nu) x NE.
    ``y`` : the symbols of the measurement, one per output of the group.
    ``pattern`` : per residual entry, the error coordinates where H's row is not identically 0.
    """

    group: Group
    nu: tuple[sp.Expr, ...]
    H: sp.ImmutableMatrix
    y: tuple[sp.Symbol, ...]
    pattern: tuple[tuple[int, ...], ...]


def _wrapped(e: sp.Expr) -> sp.Expr:
    return sp.atan2(sp.sin(e), sp.cos(e))


@cache
def measurement(model: Model, group: str, biases: bool = False) -> Measurement:
    """The residual and Jacobian of ``group`` (see the module docstring); with ``biases`` the sensors'
    bias parameters are replaced by the filter's bias states."""
    flt = ekf(model, biases)
    g = flt.group(group)
    states = flt.bias_symbols()
    x = [q.symbol for q in model.states] + list(states)
    y = tuple(sp.Symbol(f"y_{n}", real=True) for n in g.outputs)
    rows = [model.output_names.index(n) for n in g.outputs]
    estimated = {model.params[model.param_names.index(n)].symbol: s for n, s in zip(flt.biases, states, strict=True)}
    h = [model.outputs_eq[r].xreplace(estimated) for r in rows]
    C = sp.Matrix(h).jacobian(x)
    H_all = C * _tangent(flt, x)
    nu, H = [], []
    quat = {n for n in g.outputs if n.rsplit("_", 1)[-1] in _QUATERNION} if flt.quaternion else set()
    for k, name in enumerate(g.outputs):
        if name in quat:
            if name.endswith("_qw"):
                measured = sp.Matrix([y[g.outputs.index(f"{name[:-3]}_{c}")] for c in _QUATERNION])
                q_hat = [x[i] for i in flt.quaternion]
                relative = _left([q_hat[0], -q_hat[1], -q_hat[2], -q_hat[3]]) * measured
                # the residual's sign follows the relative rotation's scalar part at the estimate
                sign = sp.Piecewise((-2, relative[0] < 0), (2, True))
                # H = -d nu / d e at e = 0, q = q_hat (x) [1, e / 2]: sign (w I - [v]x) with (w, v) = relative
                e = sp.symbols("e_x e_y e_z", real=True)
                q = _left(q_hat) * sp.Matrix([1, e[0] / 2, e[1] / 2, e[2] / 2])
                moved = _left([q[0], -q[1], -q[2], -q[3]]) * measured
                for c in range(3):
                    nu.append(sign * relative[1 + c])
                    row = [0] * flt.ne
                    for k, j in enumerate(flt.rotation):
                        row[j] = sp.expand(-sign * sp.diff(moved[1 + c], e[k]).subs(dict.fromkeys(e, 0)))
                    H.append(row)
            continue
        difference = y[k] - h[k]
        nu.append(_wrapped(difference) if name.rsplit("_", 1)[-1] in _ANGLES else difference)
        H.append(list(H_all.row(k)))
    H = sp.ImmutableMatrix(H)
    pattern = tuple(tuple(j for j in range(flt.ne) if H[i, j] != 0) for i in range(H.rows))
    empty = [g.residuals[i] for i, cols in enumerate(pattern) if not cols]
    if empty:
        raise ValueError(f"{model.name}: the residuals {empty} of group {group} see no error coordinate")
    return Measurement(g, tuple(nu), H, y, pattern)
