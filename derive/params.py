"""The parameter vector ``p``, declared once: name, SI unit, dimension, whether zero is allowed, range.

Every model takes ``p = [m, l, Ixx, Iyy, Izz, Jr, b, d, Ax, Ay, Az, g]`` (:data:`PARAMS`, in this
order). Each entry is a :class:`Parameter`: the :class:`~derive.model.Quantity` the models use, plus
what the airframe loader (:mod:`derive.airframes`) checks: the physical dimension of its unit, whether
zero is physical, and the plausible range with its reason. The range is wide on purpose (from a
1 g toy to a 10 t heavy-lift machine); it exists to catch a wrong unit or a slipped exponent
(``m = 1e300``), which otherwise gives overflowing trims or a NaN residual far downstream.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from derive.model import Quantity

__all__ = [
    "HOVER_SPEED_RANGE",
    "INERTIA_PRODUCTS",
    "NARROWED_BY_SECTION",
    "OPTION_SECTIONS",
    "PARAMS",
    "Parameter",
    "option_parameters",
    "parameter",
    "thrust_scales",
]


@dataclass(frozen=True, kw_only=True)
class Parameter(Quantity):
    """One entry of ``p``: a :class:`~derive.model.Quantity` with what a parameter file must satisfy.

    Attributes
    ----------
    dimension : the physical dimension of ``unit``; the loader accepts any unit of this dimension.
    may_be_zero : zero is physical (no gyroscopic effect, no air resistance); otherwise it must be > 0.
    low, high : the plausible range in the SI ``unit`` (``low`` is 0 when zero is allowed).
    reason : why the range is what it is, in a few words (shown in error messages and the README).
    """

    dimension: str
    may_be_zero: bool = False
    low: float
    high: float
    reason: str

    def __post_init__(self) -> None:
        super().__post_init__()
        signed = self.low < 0
        if not self.low < self.high or (not signed and (self.low == 0) != self.may_be_zero) or (
            signed and not self.may_be_zero
        ):
            raise ValueError(f"parameter {self.name}: inconsistent range [{self.low}, {self.high}]")

    @property
    def signed(self) -> bool:
        """True for a value that may be negative (a sensor bias)."""
        return self.low < 0


def _inertia(name: str, axis: str) -> Parameter:
    return Parameter(
        name, "kg m^2", f"moment of inertia about body {axis}", f"I_{{{axis}{axis}}}",
        dimension="moment of inertia", low=1e-12, high=1e6,
        reason="m l^2 over the mass and arm ranges spans 1e-9 to 1e6 kg m^2; compact bodies reach lower",
    )  # fmt: skip


def _air_resistance(name: str, axis: str) -> Parameter:
    return Parameter(
        name, "kg/s", f"air resistance along world {axis}", f"A_{axis.lower()}",
        dimension="air resistance", may_be_zero=True, low=0.0, high=1e4,
        reason="0 is none (the seed paper uses 0.1 kg/s); 1e4 kg/s would stop 10 t within a second",
    )  # fmt: skip


PARAMS: tuple[Parameter, ...] = (
    Parameter(
        "m", "kg", "mass", "m", dimension="mass", low=1e-3, high=1e4,
        reason="from 1 g (a Crazyflie weighs 27 g) to 10 t (ten times the heaviest passenger multicopters)",
    ),
    Parameter(
        "l", "m", "rotor axis to centre of gravity distance", "l", dimension="length", low=1e-3, high=10.0,
        reason="from 1 mm to 10 m, beyond the arms of passenger multicopters",
    ),
    _inertia("Ixx", "x"),
    _inertia("Iyy", "y"),
    _inertia("Izz", "z"),
    Parameter(
        "Jr", "kg m^2", "rotor (propeller and motor) inertia about its axis", "J_r",
        dimension="moment of inertia", may_be_zero=True, low=0.0, high=1e2,
        reason="0 ignores the rotors' gyroscopic effect; 100 kg m^2 is far above any propeller (OS4: 6e-5)",
    ),
    Parameter(
        "b", "N s^2", "thrust coefficient, T = b Omega^2", "b", dimension="thrust coefficient",
        low=1e-12, high=10.0,
        reason="small propellers are about 3e-8 N s^2, OS4's 3.1e-5, metre-sized ones about 0.1",
    ),
    Parameter(
        "d", "N m s^2", "drag torque coefficient, Q = d Omega^2", "d", dimension="torque coefficient",
        low=1e-15, high=1.0,
        reason="d is a few hundredths of b times 1 m (OS4: 0.024 m), so b's range shifted down, with margin",
    ),
    _air_resistance("Ax", "X"),
    _air_resistance("Ay", "Y"),
    _air_resistance("Az", "Z"),
    Parameter(
        "g", "m/s^2", "gravitational acceleration", "g", dimension="acceleration", low=0.1, high=100.0,
        reason="the Moon 1.62, Mars 3.71, the Earth 9.81 and Jupiter 24.8 m/s^2 lie inside",
    ),
)  # fmt: skip

#: The off-diagonal entries of the inertia tensor of the models derived for a rotor geometry
#: (:func:`derive.physics.inertia_tensor`), as SDF and URDF write them: the tensor's entries, so
#: ``Ixy = -integral(x y dm)`` (the negative of the product of inertia). Optional in an airframe's
#: ``[parameters]``: 0 where not given (principal axes along the body axes).
INERTIA_PRODUCTS: tuple[Parameter, ...] = tuple(
    Parameter(
        f"I{axes}", "kg m^2", f"inertia tensor entry {axes} (-integral of {axes[0]} {axes[1]} dm)", f"I_{{{axes}}}",
        dimension="moment of inertia", may_be_zero=True, low=-1e6, high=1e6,
        reason="as large as the moments themselves at most; the tensor must be positive definite",
    )
    for axes in ("xy", "xz", "yz")
)  # fmt: skip


def thrust_scales(n: int) -> tuple[Parameter, ...]:
    """Ct1..Ctn, each rotor's scale of the thrust coefficient b in a model derived for a rotor geometry:
    rotor i thrusts ``b Ct_i Omega_i^2`` (a motor 5 % weaker: Ct_i = 0.95). Their values come from the
    geometry's ``Ct`` (1 where it gives none)."""
    return tuple(
        Parameter(
            f"Ct{i}", "1", f"rotor {i}'s scale of the thrust coefficient b (its thrust is b Ct{i} Omega{i}^2)",
            f"C_{{T{i}}}", dimension="ratio", low=1e-3, high=10.0,
            reason="1 is the airframe's b; a rotor 1000 times weaker or 10 times stronger than b is a wrong b",
        )
        for i in range(1, n + 1)
    )  # fmt: skip


#: Plausible hover rotor speed sqrt(m g / (4 b)) in rad/s, with its reason: a derived check that
#: catches parameters each plausible on their own but not together (a heavy body on tiny propellers).
HOVER_SPEED_RANGE = (
    1.0,
    1e5,
    "from about 10 rpm to about 1 million rpm, ten times the fastest small motors",  # a b in the wrong unit
)


def parameter(name: str) -> Parameter:
    """The declaration of parameter ``name``; raises KeyError for an unknown name."""
    for p in PARAMS:
        if p.name == name:
            return p
    raise KeyError(name)


def _bias(name: str, unit: str, what: str, limit: float, reason: str) -> Parameter:
    return Parameter(
        name, unit, f"constant {what} bias, body {name[-1]}", rf"b_{{{name[-1]}}}^{{{name.split('_')[0]}}}",
        dimension=f"{'angular rate' if unit == 'rad/s' else 'acceleration'}", may_be_zero=True,
        low=-limit, high=limit, reason=reason,
    )  # fmt: skip


#: The parameters of the model options (:mod:`derive.options`), by the airframe-file section that
#: holds them. A model has them only when it has the option; a parameter file needs a section only
#: for the models it is used with.
OPTION_SECTIONS: dict[str, tuple[Parameter, ...]] = {
    "dc_motor": (
        Parameter(
            "R_m", "ohm", "motor winding resistance", "R_m", dimension="resistance", low=1e-4, high=100.0,
            reason="brushless outrunners are tens of milliohms, coreless toy motors a few ohms",
        ),
        Parameter(
            "L_m", "H", "motor winding inductance", "L_m", dimension="inductance", low=1e-8, high=1.0,
            reason="microhenries for small motors; used only by the model with the electrical lag",
        ),
        Parameter(
            "Ke", "V s/rad", "back-EMF constant", "K_e", dimension="back-EMF constant", low=1e-5, high=10.0,
            reason="1/Kv: a 20000 rpm/V motor has 4.8e-4 V s/rad, a 50 rpm/V one 0.19",
        ),
        Parameter(
            "Kt", "N m/A", "torque constant", "K_t", dimension="torque constant", low=1e-5, high=10.0,
            reason="equal to Ke in SI units for an ideal motor",
        ),
        Parameter(
            "b_m", "N m s", "motor viscous friction", "b_m", dimension="rotational damping", may_be_zero=True,
            low=0.0, high=1.0, reason="0 is frictionless; the seed's companion tutorial uses 2.4e-6 N m s",
        ),
    ),
    "battery": (
        Parameter(
            "n_cells", "1", "battery cells in series", "n_{cells}", dimension="count", low=1.0, high=24.0,
            reason="1S to 24S packs",
        ),
        Parameter(
            "Q_batt", "C", "battery capacity", "Q", dimension="charge", low=36.0, high=3.6e6,
            reason="10 mAh to 1000 Ah (given in Ah or mAh, stored in coulombs)",
        ),
        Parameter(
            "R_int", "ohm", "battery internal resistance", "R_{int}", dimension="resistance", may_be_zero=True,
            low=0.0, high=10.0, reason="0 is an ideal source; small LiPo packs are 0.01 to 0.2 ohm",
        ),
        Parameter(
            "V_cutoff", "V", "cut-off voltage of the pack (the flight ends below it, after t_cutoff)", "V_{cutoff}",
            dimension="voltage", low=0.5, high=100.0, reason="about 3 to 3.5 V per cell",
        ),
        Parameter(
            "t_cutoff", "s", "time V_batt must stay below V_cutoff before the cut-off", "t_{cutoff}",
            dimension="time", may_be_zero=True, low=0.0, high=600.0,
            reason="0 cuts off at the first sample below (ArduPilot's 0 disables the check instead); its "
            "BATT_LOW_TIMER is 10 s by default within 0 to 120 s; 600 s outlasts many packs' whole flight",
        ),
    ),
    "motor": (
        Parameter(
            "tau_m", "s", "motor time constant (first-order lag)", r"\tau_m", dimension="time",
            low=1e-4, high=10.0,
            reason="RotorPy's vehicles use 5 to 72 ms and PX4's Iris 12.5 to 25 ms; 10 s would be no motor",
        ),
        Parameter(
            "Omega_min", "rad/s", "smallest rotor speed a command can ask for", r"\Omega_{min}",
            dimension="angular speed", may_be_zero=True, low=0.0, high=1e5,
            reason="0 lets the rotors stop; the hover-speed range bounds it above",
        ),
        Parameter(
            "Omega_max", "rad/s", "largest rotor speed a command can ask for", r"\Omega_{max}",
            dimension="angular speed", low=1.0, high=1e5, reason="the hover-speed range, 1 to 1e5 rad/s",
        ),
    ),
    "sensors": (
        *(
            _bias(f"gyro_bias_{a}", "rad/s", "gyroscope", 10.0, "MEMS gyroscopes stay within a few deg/s; 10 rad/s is broken")
            for a in "xyz"
        ),
        *(
            _bias(f"accel_bias_{a}", "m/s^2", "accelerometer", 50.0, "MEMS accelerometers stay within 1 m/s^2; 5 g is broken")
            for a in "xyz"
        ),
    ),
    "aero": (
        *(
            Parameter(
                name, "kg/rad", f"rotor drag coefficient {what}, F = -Omega k v_air at each hub", name,
                dimension="rotor drag coefficient", may_be_zero=True, low=0.0, high=1e3,
                reason="0 is none; RotorPy's Hummingbird has 1.2e-4 and 2.3e-4 kg/rad; 1e3 is beyond 5 m rotors",
            )
            for name, what in (("k_d", "in the rotor plane (H-force)"), ("k_z", "along the rotor axis (induced drag)"))
        ),
        *(
            Parameter(
                f"c_d{a}", "kg/m", f"parasitic drag coefficient along body {a}, F = -|v_air| c v_air", f"c_{{D{a}}}",
                dimension="quadratic drag coefficient", may_be_zero=True, low=0.0, high=1e3,
                reason="0 is none; RotorPy's Hummingbird has 5e-3 to 1e-2 kg/m; 1e3 kg/m is a 1600 m^2 flat plate",
            )
            for a in "xyz"
        ),
        Parameter(
            "R_p", "m", "rotor (propeller) radius", "R_p", dimension="length", low=1e-3, high=10.0,
            reason="from 1 mm to 10 m, the rotor radius of a large helicopter",
        ),
        Parameter(
            "ground_effect_max_gain", "1", "largest thrust gain in ground effect: the factor is at most 1 + it",
            r"\kappa_{GE}", dimension="ratio", low=1e-3, high=10.0,
            reason="0 would put the cap infinitely high; 10 is reached at 0.26 R_p, where the formula means nothing",
        ),
    ),
}


#: Parameters of ``p`` whose plausible range is narrower in an airframe with the section named, because
#: the section's model divides by them. The loader checks these in place of the general declaration.
NARROWED_BY_SECTION: dict[str, tuple[Parameter, ...]] = {
    "dc_motor": (
        replace(
            parameter("Jr"), may_be_zero=False, low=1e-10,
            reason="the DC motor's rotor follows Jr Omega' = Kt i - d Omega^2 - b_m Omega, so it needs Jr > 0; "
            "a 1 g toy's rotor is about 1e-8 kg m^2",
        ),
    ),
}  # fmt: skip


def option_parameters(*names: str) -> tuple[Parameter, ...]:
    """The declarations of option parameters, by name."""
    table = {p.name: p for section in OPTION_SECTIONS.values() for p in section}
    missing = [n for n in names if n not in table]
    if missing:
        raise KeyError(f"no option parameter(s) {missing}; declared are {sorted(table)}")
    return tuple(table[n] for n in names)
