"""Aerodynamics beyond the seed paper's linear air resistance: one option per assumption.

Each function takes a ``Model`` and returns ``model.extend(...)`` with its parameters (the ``[aero]``
section of an airframe file) and the force or moment it adds to the existing rows, superposed on the
ones already there (:func:`derive.options.wind` is the pattern).

* :func:`rotor_drag` -- the H-force and induced drag at each rotor hub, proportional to the rotor
  speed times the hub's airspeed (RotorPy).
* :func:`quadratic_drag` -- parasitic drag of the frame, quadratic in the airspeed (RotorPy).
* :func:`ground_effect` -- thrust gain near the ground, Cheeseman & Bennett (1955).

Conventions, as in every model: NED world frame (Z down, the ground at Z = 0), FRD body frame, ``R``
(``Model.rotation``) maps body vectors to the world. The airspeed is the velocity relative to the
air, ``v - v_wind`` when the model has the wind inputs ``wind_X..Z`` (:func:`derive.options.wind`),
else ``v``; a drag force points against it. A force ``F`` in the body frame enters the translational
rows as ``R F / m``, its moment ``M`` the rate rows as ``M_i / I_ii``. In the models whose rate states
are Euler-angle rates (``table6``, ``nearhover``) those rates stand in for the body rates here too,
as in their Euler equation.

Sources: S. Folk, J. Paulos, V. Kumar, "RotorPy: A Python-based multirotor simulator with
aerodynamics for education and research", arXiv:2306.04485, 2023, and its repository
spencerfolk/rotorpy, ``rotorpy/vehicles/multirotor.py`` (``Multirotor.compute_body_wrench``, with
``rotor_drag_matrix`` and ``drag_matrix``); I. C. Cheeseman and W. E. Bennett, "The effect of the
ground on a helicopter rotor in forward flight", Aeronautical Research Council R&M 3021, 1955.
"""

from __future__ import annotations

import sympy as sp

from derive import physics
from derive.model import Model, short_number, symbol
from derive.params import option_parameters

__all__ = ["AIRSPEED_EPSILON", "ground_effect", "ground_effect_gain", "quadratic_drag", "rotor_drag"]

#: The airspeed below which :func:`quadratic_drag` stops being quadratic (m/s): it uses
#: ``sqrt(v.v + eps^2)`` for ``|v|``. The exact ``|v| v`` has the Jacobian 0 at v = 0, but its symbolic
#: derivative ``v v^T / |v|`` is 0/0 there; with eps every derivative is finite everywhere, and the
#: force differs from the exact one by at most ``eps c |v|`` (1e-6 of it at 1 m/s). 1e-6 m/s keeps
#: ``eps^2`` = 1e-12 a normal number in single precision (down to 1.2e-38).
AIRSPEED_EPSILON = sp.Rational(1, 10**6)

_VELOCITY = ("X_dot", "Y_dot", "Z_dot")
_WIND = ("wind_X", "wind_Y", "wind_Z")


def _airspeed(model: Model) -> sp.Matrix:
    """The world-frame airspeed: ``v - v_wind`` with the wind inputs, else ``v`` (still air)."""
    v = model.state_column(*_VELOCITY)
    if set(_WIND) <= set(model.input_names):
        v -= sp.Matrix([model.u[model.input_index(n)] for n in _WIND])
    return v


def _before_accelerometer(model: Model, option: str) -> None:
    """An accelerometer measures every non-gravitational force; one derived before this option would not."""
    if any(n.startswith("accel_") for n in model.output_names):
        raise ValueError(
            f"{model.name}: apply {option} before the imu option, so that the accelerometer measures its force"
        )


def _rotor_positions(model: Model) -> list[sp.Matrix]:
    """Hub positions in the body frame (:attr:`derive.model.Model.rotor_positions`: the layout's, or the geometry's)."""
    return [model.rotor_positions[:, i] for i in range(model.rotor_positions.shape[1])]


def _body_wrench_rows(model: Model, force: sp.Matrix, moment: sp.Matrix | None = None) -> dict[str, sp.Expr]:
    """A body-frame force (at the centre of gravity) and moment as additions to the rows they act on."""
    accel = model.rotation * force / symbol("m")
    rows = {name: accel[i] for i, name in enumerate(_VELOCITY)}
    if moment is not None:
        rates = physics.angular_acceleration(model.inertia, moment)
        rows |= {name: rates[i] for i, name in enumerate(model.rate_names)}
    return rows


def rotor_drag(model: Model) -> Model:
    """Rotor drag: the H-force and induced drag at each hub, ``F_i = -Omega_i K (v_b + w x r_i)``.

    RotorPy's rotor drag (``rotorpy/vehicles/multirotor.py``, ``H = -rotor_speeds * (rotor_drag_matrix
    @ local_airspeeds)``), in the body frame: ``K = diag(k_d, k_d, k_z)`` with ``k_d`` the in-plane
    H-force and ``k_z`` the induced drag along the rotor axis; ``v_b = R^T v_air`` the body airspeed,
    ``w`` the body rates and ``r_i`` the hub position, so ``v_b + w x r_i`` is the hub's airspeed.
    ``Omega_i >= 0`` is the rotor's speed (``Model.rotor_speeds``: inputs, or states of a motor model).
    The force acts at the hub: the translational rows gain ``R sum F_i / m``, the rate rows the
    moment ``sum r_i x F_i`` over the inertia. Each ``F_i`` opposes its hub's airspeed.
    """
    _before_accelerometer(model, "rotor_drag")
    k_d, k_z = symbol("k_d"), symbol("k_z")
    drag = sp.diag(k_d, k_d, k_z)
    airspeed = model.rotation.T * _airspeed(model)
    rates = model.state_column(*model.rate_names)
    force, moment = sp.zeros(3, 1), sp.zeros(3, 1)
    for hub, speed in zip(_rotor_positions(model), model.rotor_speeds, strict=True):
        f_i = -speed * drag * (airspeed + rates.cross(hub))
        force += f_i
        moment += hub.cross(f_i)
    return model.extend(
        f"{model.name}_rotordrag",
        params=option_parameters("k_d", "k_z"),
        add_rhs=_body_wrench_rows(model, force, moment),
        assumptions=(
            (
                "rotor drag (RotorPy): F_i = -Omega_i diag(k_d, k_d, k_z) (R^T v_air + w x r_i) at each hub, "
                "with its moment r_i x F_i"
            ),
        ),
    )


def quadratic_drag(model: Model) -> Model:
    """Parasitic drag of the frame, quadratic in the airspeed: ``F = -|v_air| C v_b`` at the centre of gravity.

    RotorPy's parasitic drag (``rotorpy/vehicles/multirotor.py``, ``D = -norm(body_airspeed_vector) *
    drag_matrix @ body_airspeed_vector``) in the body frame: ``C = diag(c_dx, c_dy, c_dz)``, ``v_b =
    R^T v_air``; the force opposes the airspeed on each body axis. ``|v_air|`` is written
    ``sqrt(v_air . v_air + eps^2)`` with eps = :data:`AIRSPEED_EPSILON`, so that the Jacobian stays
    finite at zero airspeed. No moment: the drag is taken to act at the centre of gravity.
    """
    _before_accelerometer(model, "quadratic_drag")
    airspeed = _airspeed(model)
    speed = sp.sqrt(airspeed.dot(airspeed) + AIRSPEED_EPSILON**2)
    drag = sp.diag(*(symbol(f"c_d{a}") for a in "xyz"))
    force = -speed * drag * (model.rotation.T * airspeed)
    return model.extend(
        f"{model.name}_qdrag",
        params=option_parameters("c_dx", "c_dy", "c_dz"),
        add_rhs=_body_wrench_rows(model, force),
        assumptions=(
            (
                "quadratic parasitic drag (RotorPy): F = -|v_air| diag(c_dx, c_dy, c_dz) R^T v_air in the body "
                f"frame, |v_air| = sqrt(v_air.v_air + eps^2), eps = {short_number(AIRSPEED_EPSILON)} m/s"
            ),
        ),
    )


def ground_effect_gain(height: sp.Expr, radius: sp.Expr, cap: sp.Expr) -> sp.Expr:
    """The relative thrust gain ``T_IGE / T_OGE - 1`` at ``height`` above the ground, at most ``cap``.

    Cheeseman & Bennett (1955), from a rotor's image in the ground: ``T_IGE / T_OGE = 1 / (1 - (R / (4 z))^2)``,
    so the gain is ``R^2 / (16 z^2 - R^2)`` (written so: no cancellation far away, where it tends to 0).
    It diverges at ``z = R / 4``; the height is clamped from below at ``z_cap = (R / 4) sqrt(1 + 1 / cap)``,
    where the gain is ``cap``, so it is held there at and below the ground too (continuous at z_cap).
    No branch ever evaluates the formula below z_cap: its denominator is at least ``R^2 / cap > 0``,
    also in backends that evaluate both branches (numpy.where, CasADi's if_else).
    """
    z_cap = radius / 4 * sp.sqrt(1 + 1 / cap)
    clamped = sp.Piecewise((z_cap, height < z_cap), (height, True))
    return radius**2 / (16 * clamped**2 - radius**2)


def ground_effect(model: Model) -> Model:
    """Thrust gain near the ground (Cheeseman & Bennett 1955): the thrust ``U1`` times
    ``1 / (1 - (R_p / (4 z))^2)`` at the height ``z = -Z`` (NED: Z = 0 the ground, Z < 0 above it).

    The factor is capped at ``1 + ground_effect_max_gain`` (:func:`ground_effect_gain`), since it diverges
    at ``z = R_p / 4``; far away it tends to 1. Only the translational thrust term ``R (-U1 e3) / m``
    is scaled, not the torques (every rotor is taken to be at the centre of gravity's height: no
    partial ground effect when tilted). gym-pybullet-drones (utiasDSL/gym-pybullet-drones,
    ``gym_pybullet_drones/envs/BaseAviary.py``, ``_groundEffect``) uses instead the analytical model that
    G. Shi et al., "Neural Lander: Stable drone landing control using learned dynamics", ICRA 2019,
    compare against: an added thrust ``k_f Omega_i^2 C_GE (R_p / (4 z_i))^2`` per rotor, at its own
    height clipped from below, applied only while |roll| and |pitch| are below 90 degrees. The
    Cheeseman-Bennett factor is the classic form and the one used here.
    """
    _before_accelerometer(model, "ground_effect")
    radius, cap = symbol("R_p"), symbol("ground_effect_max_gain")
    height = -model.x[model.index("Z")]
    thrust = model.generalized[0].symbol
    gain = ground_effect_gain(height, radius, cap)
    force = sp.Matrix([0, 0, -gain * thrust])
    return model.extend(
        f"{model.name}_ground",
        params=option_parameters("R_p", "ground_effect_max_gain"),
        add_rhs=_body_wrench_rows(model, force),
        assumptions=(
            (
                "ground effect (Cheeseman & Bennett 1955) on the thrust U1 in the translational rows only: "
                "factor 1 / (1 - (R_p / (4 z))^2) at the height z = -Z, capped at 1 + ground_effect_max_gain"
            ),
        ),
    )
