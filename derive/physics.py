"""Newton-Euler equations of the quadcopter, one ``Model`` per variant and rotor layout.

The seed paper's assumptions (section 1.3), and where each acts:

* rigid body, centre of gravity at the body origin -> :func:`newton_translation`, :func:`euler_rotation`
* symmetric airframe -> diagonal inertia in :func:`inertia`
* thrust and drag proportional to Omega^2 -> :mod:`derive.rotors`
* no external disturbances -> only gravity, rotor forces and the paper's air resistance act
* linear air resistance -A v in the world frame (paper, Table 3) -> :func:`air_resistance`
* gyroscopic effect of the rotors -> :func:`rotor_momentum` enters Euler's equation

Variants:

``table6``    Table 6 exactly as printed (see :func:`printed_heading_rotation`).
``nearhover`` consistent: one rotation matrix, Euler-angle rates standing in for body rates.
``rigid``     exact rigid body, Euler angles, world velocity, body rates p, q, r.
``quat``      exact rigid body with a unit quaternion (no trigonometry, no singularity).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import sympy as sp

from derive import frames, rotors
from derive.geometry import (
    Geometry,
    GeometryError,
    effectiveness,
    geometry_mixer,
    planar_geometry,
    with_thrust_scales,
)
from derive.model import Model, Quantity, short_number, symbol
from derive.params import INERTIA_PRODUCTS, PARAMS, thrust_scales

__all__ = [
    "MODEL_NAMES",
    "PARAMS",
    "VARIANTS",
    "VARIANT_RECORDS",
    "Variant",
    "build_model",
    "derive_model",
    "variant",
]

# The parameter vector, the same for every variant: p = [m, l, Ixx, Iyy, Izz, Jr, b, d, Ax, Ay, Az, g],
# declared once in derive.params (units, dimensions, plausible ranges).

_POSITION = (
    Quantity("X", "m", "position north (world x)", "X"),
    Quantity("Y", "m", "position east (world y)", "Y"),
    Quantity("Z", "m", "position down (world z)", "Z"),
)
_EULER = (
    Quantity("phi", "rad", "roll Euler angle", r"\phi"),
    Quantity("theta", "rad", "pitch Euler angle", r"\theta"),
    Quantity("psi", "rad", "yaw Euler angle", r"\psi"),
)
_VELOCITY = (
    Quantity("X_dot", "m/s", "velocity north (world frame)", r"\dot{X}"),
    Quantity("Y_dot", "m/s", "velocity east (world frame)", r"\dot{Y}"),
    Quantity("Z_dot", "m/s", "velocity down (world frame)", r"\dot{Z}"),
)
_EULER_RATES = (
    Quantity("phi_dot", "rad/s", "roll Euler angle rate", r"\dot{\phi}"),
    Quantity("theta_dot", "rad/s", "pitch Euler angle rate", r"\dot{\theta}"),
    Quantity("psi_dot", "rad/s", "yaw Euler angle rate", r"\dot{\psi}"),
)
_BODY_RATES = (
    Quantity("p", "rad/s", "roll rate, body x", "p"),
    Quantity("q", "rad/s", "pitch rate, body y", "q"),
    Quantity("r", "rad/s", "yaw rate, body z", "r"),
)
_QUATERNION = (
    Quantity("qw", "1", "attitude quaternion, scalar part", "q_w"),
    Quantity("qx", "1", "attitude quaternion, x", "q_x"),
    Quantity("qy", "1", "attitude quaternion, y", "q_y"),
    Quantity("qz", "1", "attitude quaternion, z", "q_z"),
)

_OMEGA_R = Quantity("Omega_r", "rad/s", "net rotor speed; rotor momentum is -Jr Omega_r along body z", r"\Omega_r")


def _column(quantities: tuple[Quantity, ...]) -> sp.Matrix:
    """The symbols of a layout fragment as a column vector."""
    return sp.Matrix([q.symbol for q in quantities])


def rotor_inputs(n: int) -> tuple[Quantity, ...]:
    """Rotor speeds Omega_1..Omega_n in rad/s, the plant's inputs."""
    return tuple(Quantity(f"Omega{i}", "rad/s", f"rotor {i} speed", rf"\Omega_{{{i}}}") for i in range(1, n + 1))


def inertia() -> sp.Matrix:
    """Symmetric airframe, principal axes along body axes: a diagonal inertia."""
    return sp.diag(symbol("Ixx"), symbol("Iyy"), symbol("Izz"))


def inertia_tensor() -> sp.Matrix:
    """A frame without symmetry: the full symmetric tensor, its off-diagonal entries the parameters
    :data:`derive.params.INERTIA_PRODUCTS` (the tensor's entries, as SDF and URDF write them)."""
    ixy, ixz, iyz = (q.symbol for q in INERTIA_PRODUCTS)
    return sp.Matrix([[symbol("Ixx"), ixy, ixz], [ixy, symbol("Iyy"), iyz], [ixz, iyz, symbol("Izz")]])


def angular_acceleration(inertia_matrix: sp.Matrix, torque: sp.Matrix) -> sp.Matrix:
    """``I^-1 torque``: row by row for a diagonal ``I``. For a full tensor ``I = D S`` with ``D`` its
    diagonal and ``S = D^-1 I`` (ones on the diagonal, the products over the moments off it), so
    ``I^-1 torque = adj(S) (D^-1 torque) / det(S)``: the diagonal frame's rows, mixed by ``S``'s
    adjugate over a determinant that is 1 when the products vanish, so the arithmetic stays on the
    scale of the diagonal case (no ``1 / det(I)``, the cube of a small moment)."""
    rows = sp.Matrix([torque[i] / inertia_matrix[i, i] for i in range(3)])
    if inertia_matrix.is_diagonal():
        return rows
    S = sp.Matrix(3, 3, lambda i, j: 1 if i == j else inertia_matrix[i, j] / inertia_matrix[i, i])
    return S.adjugate() * rows / S.det()


def air_resistance(velocity_world: sp.Matrix) -> sp.Matrix:
    """The paper's air resistance: a force -A v, linear in world-frame velocity, per world axis."""
    return -sp.diag(symbol("Ax"), symbol("Ay"), symbol("Az")) * velocity_world


def newton_translation(rotation: sp.Matrix, thrust: sp.Expr | sp.Matrix, velocity_world: sp.Matrix) -> sp.Matrix:
    """Newton in the world (NED) frame: m a = m g e3 + R F - A v, with the rotors' body force F the
    thrust ``-U1 e3`` (``thrust`` the scalar U1) or any body-frame vector (tilted rotors)."""
    m, g = symbol("m"), symbol("g")
    weight = sp.Matrix([0, 0, m * g])
    force = thrust if isinstance(thrust, sp.MatrixBase) else sp.Matrix([0, 0, -thrust])
    thrust_world = rotation * force
    return (weight + thrust_world + air_resistance(velocity_world)) / m


def rotor_momentum() -> sp.Matrix:
    """Angular momentum of the spinning rotors in the body frame, h = -Jr Omega_r e3."""
    return sp.Matrix([0, 0, -symbol("Jr") * _OMEGA_R.symbol])


def body_torque() -> sp.Matrix:
    """Rotor torques on the body from the generalized inputs: [l U2, l U3, U4]."""
    l, (_, u2, u3, u4) = symbol("l"), [q.symbol for q in rotors.GENERALIZED_INPUTS]
    return sp.Matrix([l * u2, l * u3, u4])


def euler_rotation(rates: sp.Matrix, I: sp.Matrix | None = None, momentum: sp.Matrix | None = None) -> sp.Matrix:
    """Euler's equation I w' + w x (I w) = tau - w x h_rotors, solved for w' (:func:`angular_acceleration`);
    the diagonal :func:`inertia` and the momentum :func:`rotor_momentum` unless given."""
    I = inertia() if I is None else I
    momentum = rotor_momentum() if momentum is None else momentum
    return angular_acceleration(I, body_torque() - rates.cross(I * rates) - rates.cross(momentum))


def euler_rates_stand_in_for_body_rates(euler_rates: sp.Matrix) -> sp.Matrix:
    """The paper's near-hover approximation (p, q, r) ~ (phi', theta', psi'), exact at phi = theta = 0."""
    return euler_rates


def printed_heading_rotation(phi: sp.Expr, theta: sp.Expr, psi: sp.Expr) -> sp.Matrix:
    """The rotation that reproduces Table 6's printed X and Y rows: ZYX with psi replaced by -psi.

    Only the translational rows use it; the rotational rows use the right-handed psi, so the
    printed model is inconsistent whenever psi != 0 (docs/equations.md, errata).
    """
    return frames.rotation_zyx(phi, theta, -psi)


_DIAGONAL_INERTIA = "rigid body with a diagonal inertia (symmetric airframe)"
#: Two ideal-plant assumptions that the real-world options (derive/options.py) replace.
NO_WIND = "linear air resistance -A v per world axis; no wind or other disturbances"
INSTANT_ROTORS = "instant rotor speed (no motor dynamics); gyroscopic torque -w x h_rotors"
LAYOUT_ROTORS = "thrust b Omega^2 along -z_body and reaction torque d Omega^2 opposing each rotor's spin"
_COMMON_ASSUMPTIONS = (
    "NED world frame, FRD body frame, centre of gravity at the body origin",
    _DIAGONAL_INERTIA,
    LAYOUT_ROTORS,
    NO_WIND,
    INSTANT_ROTORS,
)
#: The variants a :class:`~derive.geometry.Geometry` can be derived for: the exact rigid bodies (the
#: other two are the seed paper's quadcopter model, as printed and made consistent near hover).
GEOMETRY_VARIANTS = ("rigid", "quat")
_ZYX = "R = Rz(psi) Ry(theta) Rx(phi) maps body to world"


@dataclass(frozen=True)
class Variant:
    """One model variant: its state layout and everything documents and generated files say of it.

    ``use``, ``attitude_states`` and ``valid`` fill the "choosing a model" table of the docs;
    ``attitude`` goes into every generated file's conventions; ``assumptions`` adds to the common ones.
    """

    name: str
    summary: str
    states: tuple[Quantity, ...]
    attitude: str
    assumptions: tuple[str, ...]
    use: str
    attitude_states: str
    valid: str


_GUARD = short_number(frames.COS_THETA_GUARD)

#: The variants, in the order of :data:`MODEL_NAMES`.
VARIANT_RECORDS = (
    Variant(
        "table6",
        summary="Table 6 of the seed paper exactly as printed (inconsistent when psi != 0)",
        states=_POSITION + _EULER + _VELOCITY + _EULER_RATES,
        attitude=(
            "ZYX Euler angles as printed in Table 6: the X, Y force rows use R = Rz(-psi) Ry(theta) Rx(phi), "
            "the rotational rows the right-handed psi (consistent only at psi = 0; see docs/equations.md)"
        ),
        assumptions=(
            "Euler-angle rates stand in for body rates in Euler's equation",
            "translational rows as printed: ZYX rotation with psi replaced by -psi",
        ),
        use="validating against the paper and Simulink models built from it",
        attitude_states="Euler angles and their rates",
        valid=r"inconsistent when $\psi \ne 0$ (see errata)",
    ),
    Variant(
        "nearhover",
        summary="consistent near-hover model: one rotation matrix, Euler rates as body rates",
        states=_POSITION + _EULER + _VELOCITY + _EULER_RATES,
        attitude=f"ZYX Euler angles, {_ZYX}; Euler rates stand in for body rates",
        assumptions=(
            "Euler-angle rates stand in for body rates in Euler's equation",
            "one ZYX rotation R = Rz(psi) Ry(theta) Rx(phi) for thrust direction",
        ),
        use="the paper's model made consistent; small-angle controller design",
        attitude_states="Euler angles and their rates",
        valid=r"near hover ($\phi, \theta$ small)",
    ),
    Variant(
        "rigid",
        summary="exact rigid-body dynamics with ZYX Euler angles and body rates",
        states=_POSITION + _EULER + _VELOCITY + _BODY_RATES,
        attitude=f"ZYX Euler angles, {_ZYX}; body rates p, q, r",
        assumptions=(f"exact ZYX Euler-rate map, singular at theta = +-90 deg (cos(theta) guarded at {_GUARD})",),
        use="exact dynamics with Euler angles",
        attitude_states="Euler angles, body rates",
        valid=r"singular at $\theta = \pm 90°$",
    ),
    Variant(
        "quat",
        summary="exact rigid-body dynamics with a unit quaternion, free of trigonometry",
        states=_POSITION + _QUATERNION + _VELOCITY + _BODY_RATES,
        attitude="unit quaternion [qw, qx, qy, qz], scalar first, body to world; body rates p, q, r",
        assumptions=("unit quaternion attitude; the polynomial rotation matrix holds on |q| = 1",),
        use="aggressive flight, flips, inverted flight",
        attitude_states="unit quaternion, body rates",
        valid="everywhere",
    ),
)
VARIANTS = tuple(v.name for v in VARIANT_RECORDS)
MODEL_NAMES = tuple(f"{v}_{k}" for v in VARIANTS for k in rotors.LAYOUT_NAMES)


def variant(name: str) -> Variant:
    """The record of variant ``name``."""
    for v in VARIANT_RECORDS:
        if v.name == name:
            return v
    raise ValueError(f"unknown model variant {name!r}; choose from {VARIANTS}")


def _geometry_rotors(geometry: Geometry) -> str:
    """The rotor assumption of a model derived for ``geometry`` (in place of :data:`LAYOUT_ROTORS`)."""
    along = "every thrust along -z_body" if geometry.planar else "thrust along each rotor's axis a_i"
    return (
        f"rotor geometry {geometry.name} ({len(geometry.rotors)} rotors, {along}): thrust b Ct_i Omega_i^2 "
        "and reaction torque b Cm_i Omega_i^2 (d Omega_i^2 where the geometry gives no Cm) opposing each "
        "rotor's spin; rotor momentum Jr dir_i Omega_i a_i"
    )


#: The inertia assumption of the models derived for a geometry (in place of the diagonal one).
FULL_INERTIA = "rigid body with a full inertia tensor (entries Ixy, Ixz, Iyz as SDF and URDF write them)"


@dataclass(frozen=True)
class _Rotors:
    """What a model's rotors contribute: inputs, mixer, force, momentum, geometry, extra parameters."""

    inputs: tuple[Quantity, ...]
    mix: rotors.Mixer
    geometry: Geometry
    text: str
    assumption: str
    params: tuple = ()
    force: sp.Matrix | None = None  # the body force where it is not -U1 e3 (tilted rotors)
    momentum: sp.Matrix | None = None  # h where it is not -Jr Omega_r e3


def _layout_rotors(layout: str, rotor_layout: tuple[rotors.Rotor, ...] | None) -> _Rotors:
    """A planar layout of :mod:`derive.rotors`: the paper's "+" and "X", or a custom one."""
    if rotor_layout is None:
        lay = rotors.layout(layout)
        rotor_layout, text = lay.rotors(), lay.text
    else:
        text = f"{len(rotor_layout)} rotors (custom layout {layout!r})"
    inputs = rotor_inputs(len(rotor_layout))
    mix = rotors.derive_mixer(rotor_layout, [q.symbol for q in inputs], symbol("l"), symbol("b"), symbol("d"))
    return _Rotors(inputs, mix, planar_geometry(layout, text, rotor_layout), text, LAYOUT_ROTORS)


def _geometry_rotors_of(geometry: Geometry, variant_name: str) -> _Rotors:
    """A :class:`~derive.geometry.Geometry`: each rotor's thrust scaled by its parameter Ct_i."""
    if variant_name not in GEOMETRY_VARIANTS:
        raise GeometryError(
            f"geometry {geometry.name}: a geometry is derived for the variants {' and '.join(GEOMETRY_VARIANTS)}, "
            f"not {variant_name} (the seed paper's quadcopter model, its \"+\" and \"X\" layouts only)"
        )
    n = len(geometry.rotors)
    inputs = rotor_inputs(n)
    omegas = [q.symbol for q in inputs]
    scales = thrust_scales(n)
    plant = with_thrust_scales(geometry, [q.symbol for q in scales])
    mix = geometry_mixer(geometry, omegas, symbol("l"), symbol("b"), symbol("d"), plant=plant)
    force = momentum = None
    if not geometry.planar:
        squares = sp.Matrix([w**2 for w in omegas])
        lateral = (effectiveness(plant, symbol("b"), symbol("d"))[:2, :] * squares).applyfunc(sp.expand)
        force = sp.Matrix([lateral[0], lateral[1], -rotors.GENERALIZED_INPUTS[0].symbol])
        momentum = symbol("Jr") * sum(
            (r.spin * w * sp.Matrix(r.axis) for r, w in zip(geometry.rotors, omegas)), sp.zeros(3, 1)
        )
    text = f"{n} rotors, geometry {geometry.name}: {geometry.description}"
    return _Rotors(inputs, mix, plant, text, _geometry_rotors(geometry), scales, force, momentum)


def derive_model(
    variant_name: str,
    layout: str | Geometry,
    rotor_layout: tuple[rotors.Rotor, ...] | None = None,
    *,
    full_inertia: bool = False,
) -> Model:
    """Derive one model variant for a rotor layout.

    Parameters
    ----------
    variant_name : one of ``VARIANTS``.
    layout : layout name; ``"plus"`` and ``"x"`` are built in, any other name needs ``rotor_layout``.
        Or a :class:`~derive.geometry.Geometry` (any number of rotors, tilted axes too), for the variants
        :data:`GEOMETRY_VARIANTS`: the model is named ``<variant>_<geometry name>`` and has each rotor's
        thrust scale Ct_i among its parameters (:func:`derive.params.thrust_scales`); its allocation
        is the nominal geometry's (the file's Ct), as a flight controller's mixer is, so a Ct_i
        changed in ``p`` changes the plant only.
    rotor_layout : rotor geometry (N rotors at given angles and spins), overriding the named layout.
    full_inertia : with a geometry, the full inertia tensor (:func:`inertia_tensor`: Ixy, Ixz, Iyz
        among the parameters) in place of the diagonal one; for an airframe that declares products of
        inertia (:func:`derive.catalog.model_for` chooses it from the airframe). Euler's equation then
        divides by the tensor's determinant, which the printed C computes as such: the Frama-C EVA
        proof covers the diagonal models only (an interval analysis cannot keep it away from 0).

    Raises
    ------
    GeometryError
        For a geometry with a variant not in :data:`GEOMETRY_VARIANTS`, or beside ``rotor_layout``.
    """
    var = variant(variant_name)
    if isinstance(layout, Geometry):
        if rotor_layout is not None:
            raise GeometryError(f"geometry {layout.name}: give a geometry or a rotor_layout, not both")
        parts, layout = _geometry_rotors_of(layout, var.name), layout.name
    else:
        if full_inertia:
            raise GeometryError(f"{variant_name}_{layout}: the full inertia tensor is derived for a rotor geometry")
        parts = _layout_rotors(layout, rotor_layout)
    states, inputs, mix = var.states, parts.inputs, parts.mix
    omegas = [q.symbol for q in inputs]
    b, d = symbol("b"), symbol("d")

    velocity = _column(_VELOCITY)
    phi, theta, psi = _column(_EULER)
    thrust = rotors.GENERALIZED_INPUTS[0].symbol

    if var.name in ("table6", "nearhover"):
        euler_rates = _column(_EULER_RATES)
        if var.name == "table6":
            rotation = printed_heading_rotation(phi, theta, psi)
        else:
            rotation = frames.rotation_zyx(phi, theta, psi)
        rates = euler_rates_stand_in_for_body_rates(euler_rates)
        attitude_rate = euler_rates
    elif var.name == "rigid":
        rates = _column(_BODY_RATES)
        rotation = frames.rotation_zyx(phi, theta, psi)
        attitude_rate = frames.euler_rates_from_body_rates(phi, theta, rates)
    else:
        rates = _column(_BODY_RATES)
        quat = _column(_QUATERNION)
        rotation = frames.rotation_from_quat(quat)
        attitude_rate = frames.quat_rate(quat, rates)

    I = inertia_tensor() if full_inertia else inertia()
    accel = newton_translation(rotation, thrust if parts.force is None else parts.force, velocity)
    compact = sp.Matrix.vstack(velocity, attitude_rate, accel, euler_rotation(rates, I, parts.momentum))
    intermediates = tuple(zip(rotors.GENERALIZED_INPUTS, list(mix.U)))
    if parts.momentum is None:
        intermediates += ((_OMEGA_R, mix.omega_r),)
        momentum = rotor_momentum().xreplace({_OMEGA_R.symbol: mix.omega_r})
    else:
        momentum = parts.momentum
    names = [q.name for q in states]
    quaternion = tuple(names.index(q.name) for q in _QUATERNION) if set(_QUATERNION) <= set(states) else ()
    inertia_assumption = FULL_INERTIA if full_inertia else _DIAGONAL_INERTIA
    replaced = {LAYOUT_ROTORS: parts.assumption, _DIAGONAL_INERTIA: inertia_assumption}
    return Model(
        name=f"{var.name}_{layout}",
        variant=var.name,
        layout=layout,
        summary=var.summary,
        attitude=var.attitude,
        layout_text=parts.text,
        states=states,
        inputs=inputs,
        params=PARAMS + (INERTIA_PRODUCTS if full_inertia else ()) + parts.params,
        rhs_compact=sp.ImmutableMatrix(compact),
        intermediates=intermediates,
        generalized=rotors.GENERALIZED_INPUTS,
        mixer_matrix=sp.ImmutableMatrix(mix.matrix),
        allocation=sp.ImmutableMatrix(mix.allocation),
        rotor_speeds=sp.ImmutableMatrix(omegas),
        assumptions=tuple(replaced.get(a, a) for a in _COMMON_ASSUMPTIONS) + var.assumptions,
        unit_quaternion=quaternion,
        cos_theta_guard=frames.COS_THETA_GUARD if var.name == "rigid" else None,
        rotor_commands=sp.ImmutableMatrix(omegas),
        rotation=sp.ImmutableMatrix(rotation),
        inertia=sp.ImmutableMatrix(I),
        rotor_momentum=sp.ImmutableMatrix(momentum),
        rotor_positions=sp.ImmutableMatrix(sp.Matrix.hstack(*(sp.Matrix(r.position) for r in parts.geometry.rotors))),
        effectiveness=sp.ImmutableMatrix(effectiveness(parts.geometry, b, d)),
    )


@cache
def build_model(name: str) -> Model:
    """The built-in model ``<variant>_<layout>`` (one of ``MODEL_NAMES``)."""
    if name not in MODEL_NAMES:
        raise ValueError(f"unknown model {name!r}; choose from {', '.join(MODEL_NAMES)}")
    variant_name, layout = name.rsplit("_", 1)
    return derive_model(variant_name, layout)
