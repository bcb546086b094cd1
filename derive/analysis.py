"""Trim points, linearizations and the comparison of linearizations between model variants.

Operating points are steady, straight, level flight: position at the origin, world velocity
``V (cos h, sin h, 0)`` at ground speed ``V`` and heading ``h``, the nose along the direction of
travel (``psi = h``), zero angular rates. Hover is ``V = 0``. A trim solves for roll, pitch and the
rotor speeds that make every acceleration zero (CasADi's Newton rootfinder).

Comparing two variants maps their states by name. The Euler-rate states of ``table6`` and
``nearhover`` (phi_dot, theta_dot, psi_dot) correspond to the body rates of ``rigid`` and ``quat``
(p, q, r): the near-hover models use Euler rates *as* body rates. The comparison is made in the
body-rate layout whenever the two models name their rates differently; at hover (phi = theta = 0)
the Euler-rate map is the identity, so both names mean the same thing there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
import scipy.linalg

from derive import casadi_backend
from derive.model import Model

if TYPE_CHECKING:
    import control

__all__ = [
    "RATE_CORRESPONDENCE",
    "SINGULAR_COS_THETA",
    "Comparison",
    "Difference",
    "LayoutError",
    "Linearization",
    "OperatingPoint",
    "TrimError",
    "compare",
    "compare_linearizations",
    "hover",
    "linearize",
    "to_statespace",
    "trim",
    "zero_order_hold",
]

#: Euler-rate state -> the body-rate state it stands for in the near-hover models.
RATE_CORRESPONDENCE = {"phi_dot": "p", "theta_dot": "q", "psi_dot": "r"}
#: A trim with |cos(theta)| below this is refused: Euler angles are singular at theta = +-90 deg
#: (roll and yaw become one rotation) and the trim's unknowns (phi, theta) stop being unique there.
SINGULAR_COS_THETA = 1e-3

_POSITION = ("X", "Y", "Z")
_VELOCITY = ("X_dot", "Y_dot", "Z_dot")
_RATES = ("phi_dot", "theta_dot", "psi_dot", "p", "q", "r")
_QUATERNION = ("qw", "qx", "qy", "qz")


class TrimError(ValueError):
    """No steady flight exists (or none was found) for the requested operating point."""


class LayoutError(ValueError):
    """Two models whose states cannot be matched by name (e.g. quaternion against Euler angles)."""


@dataclass(frozen=True, eq=False)
class OperatingPoint:
    """A trim: state ``x`` and rotor speeds ``u`` with ``f(x, u, p) = (V cos h, V sin h, 0, 0, ...)``.

    ``speed`` is in m/s, ``heading`` in rad; ``phi``, ``theta``, ``psi`` are the trim attitude (rad).
    """

    model: str
    x: np.ndarray
    u: np.ndarray
    speed: float
    heading: float
    phi: float
    theta: float
    psi: float

    def describe(self) -> str:
        """``hover, heading 0 deg`` or ``forward flight 10 m/s, heading 30 deg``."""
        where = "hover" if self.speed == 0 else f"forward flight {self.speed:g} m/s"
        return f"{where}, heading {math.degrees(self.heading):g} deg"


@dataclass(frozen=True, eq=False)
class Linearization:
    """``x' ~ A dx + B du`` (and ``y ~ C dx + D du``) about ``(x0, u0)``; ``Ad``, ``Bd`` its ZOH pair.

    ``C``, ``D`` are None when the model has no outputs; ``Ad``, ``Bd``, ``dt`` are None when no
    sample time was asked for.
    """

    model: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    x0: np.ndarray
    u0: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray | None = None
    D: np.ndarray | None = None
    dt: float | None = None
    Ad: np.ndarray | None = None
    Bd: np.ndarray | None = None


# -- trim -------------------------------------------------------------------------------------


def _quaternion_zyx(phi: ca.SX, theta: ca.SX, psi: ca.SX) -> list[ca.SX]:
    """Scalar-first unit quaternion of the ZYX Euler angles (the standard half-angle closed form)."""
    cr, sr = ca.cos(phi / 2), ca.sin(phi / 2)
    cp, sp_ = ca.cos(theta / 2), ca.sin(theta / 2)
    cy, sy = ca.cos(psi / 2), ca.sin(psi / 2)
    return [
        cr * cp * cy + sr * sp_ * sy,
        sr * cp * cy - cr * sp_ * sy,
        cr * sp_ * cy + sr * cp * sy,
        cr * cp * sy - sr * sp_ * cy,
    ]


def _steady_state(model: Model, phi: ca.SX, theta: ca.SX, psi: ca.SX, velocity: list[ca.SX]) -> ca.SX:
    """The state vector of steady straight flight: origin, given attitude and velocity, zero rates."""
    values: dict[str, ca.SX | float] = {name: 0.0 for name in _POSITION + _RATES}
    values.update(zip(_VELOCITY, velocity))
    if set(_QUATERNION) <= set(model.state_names):
        values.update(zip(_QUATERNION, _quaternion_zyx(phi, theta, psi)))
    else:
        values.update(phi=phi, theta=theta, psi=psi)
    unknown = [name for name in model.state_names if name not in values]
    if unknown:
        raise ValueError(f"{model.name}: trim does not know how to set the state(s) {unknown}")
    return ca.vertcat(*(values[name] for name in model.state_names))


def _initial_guess(model: Model, p: np.ndarray, speed: float, heading: float) -> np.ndarray:
    """Roll, pitch and rotor speeds from the force balance of the consistent ZYX rotation.

    ``R e3 U1 = m g e3 - A v`` gives the thrust direction; seen from the yawed frame it fixes
    theta and phi. Exact for the consistent models, a nearby start for Table 6's -psi rows.
    """
    m, b, ax, ay, az, g = (p[model.param_names.index(n)] for n in ("m", "b", "Ax", "Ay", "Az", "g"))
    v = speed * np.array([math.cos(heading), math.sin(heading), 0.0])
    needed = np.array([0.0, 0.0, m * g]) - np.array([ax, ay, az]) * v
    c, s = math.cos(heading), math.sin(heading)
    d = np.array([c * needed[0] + s * needed[1], -s * needed[0] + c * needed[1], needed[2]])
    thrust = float(np.linalg.norm(d))
    if thrust == 0:
        return np.zeros(6)
    # R e3 = (cos(phi) sin(theta), -sin(phi), cos(phi) cos(theta)) in the yawed frame.
    theta = math.atan2(d[0], d[2])
    phi = math.asin(np.clip(-d[1] / thrust, -1, 1))
    return np.array([phi, theta, *[math.sqrt(thrust / (4 * b))] * 4])  # U1 = b (O1^2 + ... + O4^2)


def _solve_trim(model: Model, p: np.ndarray, speed: float, heading: float) -> tuple[np.ndarray, np.ndarray]:
    """Newton on the six accelerations (velocity and rate rows) in phi, theta and four rotor speeds."""
    if model.nu != 4:
        raise ValueError(f"{model.name}: trim solves for four rotor speeds; this model has {model.nu} inputs")
    fns = casadi_backend.functions(model, compiled=False)
    z = ca.SX.sym("z", 6)
    velocity = [speed * math.cos(heading), speed * math.sin(heading), 0.0]
    x = _steady_state(model, z[0], z[1], heading, velocity)
    rows = [i for i, name in enumerate(model.state_names) if name in _VELOCITY + _RATES]
    residual = fns["f"](x, z[2:], ca.DM(p))[rows]
    solver = ca.rootfinder(
        f"{model.name}_trim", "newton", {"x": z, "g": residual}, {"abstol": 1e-12, "max_iter": 50}
    )
    guess = _initial_guess(model, p, speed, heading)
    _check_guess(model, guess, speed, heading)
    try:
        solution = np.asarray(solver(guess, []).full()).ravel()
    except RuntimeError:
        raise TrimError(
            f"{model.name}: no trim found at {_where(speed, heading)}: Newton's method did not converge "
            "from the consistent-rotation guess"
        ) from None
    state = ca.Function("state", [z], [x])
    return np.asarray(state(solution).full()).ravel(), solution


def _check_guess(model: Model, guess: np.ndarray, speed: float, heading: float) -> None:
    """Refuse before solving when no thrust is needed (attitude undetermined) or pitch is near +-90 deg."""
    if not np.any(guess[2:]):
        raise TrimError(
            f"{model.name}: no trim at {_where(speed, heading)}: it needs zero thrust "
            "(no weight and no drag), which leaves the attitude undetermined"
        )
    _check_pitch(model.name, float(guess[1]), speed, heading)


def _check_pitch(name: str, theta: float, speed: float, heading: float) -> None:
    if abs(math.cos(theta)) < SINGULAR_COS_THETA:
        raise TrimError(
            f"{name}: no usable trim at {_where(speed, heading)}: it needs pitch theta = "
            f"{math.degrees(theta):.3f} deg, where Euler angles are singular"
        )


def _where(speed: float, heading: float) -> str:
    return f"{speed:g} m/s, heading {math.degrees(heading):g} deg"


def _total_thrust(model: Model, u: np.ndarray, p: np.ndarray) -> float:
    """U1 (N) of the model's own mixer at rotor speeds ``u``."""
    values = dict(zip(model.u, map(float, u))) | dict(zip(model.p, map(float, p)))
    return float(model.generalized_inputs[0].xreplace(values))


def _check_trim(model: Model, p: np.ndarray, op: OperatingPoint, max_rotor_speed: float | None) -> None:
    """Refuse trims that are not steady, sit at the Euler singularity, or exceed the speed limit."""
    where = _where(op.speed, op.heading)
    xdot = np.asarray(casadi_backend.functions(model, compiled=False)["f"](op.x, op.u, p).full()).ravel()
    expected = np.zeros(model.nx)
    expected[[model.index(n) for n in ("X", "Y")]] = op.x[[model.index(n) for n in ("X_dot", "Y_dot")]]
    # Newton stops at max |residual| < 1e-12 (m/s^2, rad/s^2); 1e-9 leaves room for rounding.
    if not np.all(np.abs(xdot - expected) <= 1e-9):
        raise TrimError(f"{model.name}: no steady flight at {where}: the residual is {xdot - expected}")
    _check_pitch(model.name, op.theta, op.speed, op.heading)
    if max_rotor_speed is not None and float(np.max(op.u)) > max_rotor_speed:
        limit_thrust = _total_thrust(model, np.full(model.nu, max_rotor_speed), p)
        needed = _total_thrust(model, op.u, p)
        raise TrimError(
            f"{model.name}: no trim at {where} under the rotor-speed limit {max_rotor_speed:g} rad/s: "
            f"steady flight needs {needed:.4g} N of thrust (rotor speeds up to {np.max(op.u):.1f} rad/s), "
            f"but four rotors at the limit give at most {limit_thrust:.4g} N"
        )


def trim(
    model: Model,
    p: Sequence[float],
    speed: float = 0.0,
    heading: float = 0.0,
    *,
    max_rotor_speed: float | None = None,
) -> OperatingPoint:
    """Steady straight level flight at ground ``speed`` (m/s) along ``heading`` (rad), nose first.

    Parameters
    ----------
    model : a four-rotor model of any variant.
    p : parameter values, ordered like ``model.p``.
    speed, heading : the ground velocity ``speed (cos heading, sin heading, 0)``; yaw psi = heading.
    max_rotor_speed : optional limit (rad/s). The trim is unique up to rotor-speed signs (zero rates
        leave only Omega^2 in the equations), so a trim above the limit means none exists below it.

    Raises
    ------
    TrimError
        When Newton's method fails, the trim needs a rotor speed above ``max_rotor_speed``, or the
        attitude is at the Euler singularity (|cos(theta)| < :data:`SINGULAR_COS_THETA`).
    """
    p = np.asarray(p, dtype=float)
    x, z = _solve_trim(model, p, float(speed), float(heading))
    # With zero rates the rotor speeds enter only squared: take the positive root of each.
    op = OperatingPoint(
        model.name, x, np.abs(z[2:]), float(speed), float(heading), z[0], z[1], float(heading)
    )
    _check_trim(model, p, op, max_rotor_speed)
    return op


def hover(
    model: Model, p: Sequence[float], heading: float = 0.0, *, max_rotor_speed: float | None = None
) -> OperatingPoint:
    """The hover trim (zero ground speed) at yaw ``heading``; see :func:`trim`."""
    return trim(model, p, 0.0, heading, max_rotor_speed=max_rotor_speed)


# -- linearization ----------------------------------------------------------------------------


def zero_order_hold(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretization with inputs held over ``dt``: ``expm([[A, B], [0, 0]] dt)``'s blocks."""
    nx, nu = B.shape
    block = np.zeros((nx + nu, nx + nu))
    block[:nx, :nx], block[:nx, nx:] = A, B
    phi = scipy.linalg.expm(block * dt)
    return phi[:nx, :nx], phi[:nx, nx:]


def linearize(
    model: Model, x0: Sequence[float], u0: Sequence[float], p: Sequence[float], dt: float | None = None
) -> Linearization:
    """Continuous ``A = df/dx``, ``B = df/du`` at ``(x0, u0)``, with ``C``, ``D`` and the ZOH pair on request.

    Parameters
    ----------
    model : any model.
    x0, u0, p : the point and the parameter values.
    dt : sample time (s) of the zero-order-hold pair ``Ad``, ``Bd``; None for none.
    """
    x0, u0, p = (np.asarray(v, dtype=float) for v in (x0, u0, p))
    fns = casadi_backend.functions(model, compiled=False)
    A, B = (np.asarray(m.full()) for m in fns["jacobians"](x0, u0, p))
    C = D = None
    if "output_jacobians" in fns.single:
        C, D = (np.asarray(m.full()) for m in fns["output_jacobians"](x0, u0, p))
    Ad, Bd = zero_order_hold(A, B, dt) if dt is not None else (None, None)
    names = (model.state_names, model.input_names, tuple(q.name for q in model.outputs))
    return Linearization(model.name, *names, x0, u0, A, B, C, D, dt, Ad, Bd)


def to_statespace(lin: Linearization, discrete: bool = False) -> control.StateSpace:
    """A python-control ``StateSpace`` with named signals (python-control, a runtime dependency, imported lazily: it is slow to import).

    Without model outputs the system outputs the full state (``C = I``, ``D = 0``). ``discrete``
    uses the zero-order-hold pair, which needs a linearization made with ``dt``.
    """
    import control

    if discrete and lin.dt is None:
        raise ValueError(f"{lin.model}: linearize with dt=... to get the discrete pair")
    A, B = (lin.Ad, lin.Bd) if discrete else (lin.A, lin.B)
    if lin.C is None:
        C, D, outputs = np.eye(len(lin.state_names)), np.zeros(B.shape), list(lin.state_names)
    else:
        C, D, outputs = lin.C, lin.D, list(lin.output_names)
    return control.ss(
        A, B, C, D, lin.dt if discrete else 0,
        states=list(lin.state_names), inputs=list(lin.input_names), outputs=outputs, name=lin.model,
    )  # fmt: skip


# -- comparison -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Difference:
    """One entry that differs: ``matrix[row'/column]`` in the common layout."""

    matrix: str
    row: str
    column: str
    first: float
    second: float

    @property
    def label(self) -> str:
        """``A[X_dot'/psi]``: the derivative of state ``row`` with respect to ``column``."""
        return f"{self.matrix}[{self.row}'/{self.column}]"


@dataclass(frozen=True, eq=False)
class Comparison:
    """Two models linearized at the same flight condition, each at its own trim."""

    first: OperatingPoint
    second: OperatingPoint
    renamed: tuple[tuple[str, str], ...]
    differences: tuple[Difference, ...]
    rtol: float
    atol: float


def _common_names(names: tuple[str, ...], rename: bool) -> tuple[str, ...]:
    return tuple(RATE_CORRESPONDENCE.get(n, n) for n in names) if rename else names


def compare_linearizations(
    first: Linearization, second: Linearization, rtol: float = 1e-8, atol: float = 1e-10
) -> tuple[tuple[tuple[str, str], ...], tuple[Difference, ...]]:
    """Entries of A and B that differ by more than ``atol + rtol * max(|a|, |b|)``.

    States are matched by name; when the two models name their rates differently, the Euler rates
    are renamed to the body rates they stand for (:data:`RATE_CORRESPONDENCE`).

    Returns
    -------
    renamed : the (Euler rate, body rate) pairs that were identified, empty when none.
    differences : in row-major order of the first model's layout, A before B.
    """
    rename = set(first.state_names) != set(second.state_names)
    states_a = _common_names(first.state_names, rename)
    states_b = _common_names(second.state_names, rename)
    if set(states_a) != set(states_b) or set(first.input_names) != set(second.input_names):
        raise LayoutError(
            f"{first.model} and {second.model} have no common layout: states {first.state_names} "
            f"vs {second.state_names}"
        )
    rows = [states_b.index(n) for n in states_a]
    cols = [second.input_names.index(n) for n in first.input_names]
    pairs = {
        "A": (first.A, second.A[np.ix_(rows, rows)], states_a),
        "B": (first.B, second.B[np.ix_(rows, cols)], first.input_names),
    }
    differences = []
    for matrix, (a, b, columns) in pairs.items():
        differs = np.abs(a - b) > atol + rtol * np.maximum(np.abs(a), np.abs(b))
        for i, j in zip(*np.nonzero(differs)):
            differences.append(Difference(matrix, states_a[i], columns[j], float(a[i, j]), float(b[i, j])))
    renamed = tuple(
        (e, b)
        for e, b in RATE_CORRESPONDENCE.items()
        if rename and e in first.state_names + second.state_names
    )
    return renamed, tuple(differences)


def compare(
    first: Model,
    second: Model,
    p: Sequence[float],
    speed: float = 0.0,
    heading: float = 0.0,
    *,
    rtol: float = 1e-8,
    atol: float = 1e-10,
) -> Comparison:
    """Trim both models at the same flight condition, linearize each at its trim, and compare.

    Each model is trimmed for itself: Table 6's -psi rows need a different attitude than the
    consistent models for the same ground velocity once the heading is non-zero.
    """
    points = [trim(model, p, speed, heading) for model in (first, second)]
    lins = [linearize(model, op.x, op.u, p) for model, op in zip((first, second), points)]
    renamed, differences = compare_linearizations(*lins, rtol=rtol, atol=atol)
    return Comparison(points[0], points[1], renamed, differences, rtol, atol)
