"""Every built-in model by name: the ideal plants of :mod:`derive.physics`, the real-world ones and
the models of the built-in airframes' rotor geometries.

The real-world models are base models with options of :mod:`derive.options`, declared here once
(:data:`REAL_WORLD`). The geometry models (:data:`GEOMETRY_MODELS`, ``<variant>_<geometry>``) are the
rigid and quaternion variants derived for the geometry of a built-in airframe
(:data:`GEOMETRY_AIRFRAMES`: PX4's ``quad_wide`` on the Iris, ``hex_x``, the coaxial ``octa_cox``),
at that airframe's scale. ``make derive`` generates all of :data:`ALL_MODELS`: the quaternion ones of
the geometry models among them (:data:`GENERATED_GEOMETRY_MODELS`).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache

from derive import options, physics
from derive.airframes import DEFAULT_AIRFRAME, Airframe, builtin_airframe
from derive.geometry import Geometry
from derive.model import Model
from derive.params import OPTION_SECTIONS
from derive.wording import did_you_mean, shown

__all__ = [
    "ALL_MODELS", "BASE_MODELS", "DC_AIRFRAME", "GENERATED_GEOMETRY_MODELS", "GEOMETRY_AIRFRAMES", "GEOMETRY_MODELS",
    "KNOWN_MODELS", "REAL_WORLD", "build", "check_options", "custom", "default_airframe", "geometry_model", "model_for",
    "with_options",
]  # fmt: skip

#: The built-in airframes with a rotor geometry, by the geometry's name: their models are named
#: ``<variant>_<geometry>`` and take the airframe's values.
GEOMETRY_AIRFRAMES = {"quad_wide": "iris", "hex_x": "hexa_x", "octa_cox": "octa_coax"}
#: Model name -> (variant, geometry name), for every variant a geometry is derived for.
GEOMETRY_MODELS: dict[str, tuple[str, str]] = {
    f"{v}_{g}": (v, g) for g in GEOMETRY_AIRFRAMES for v in physics.GEOMETRY_VARIANTS
}
#: The geometry models ``make derive`` generates: the quaternion ones (valid at every attitude).
GENERATED_GEOMETRY_MODELS = tuple(name for name, (v, _) in GEOMETRY_MODELS.items() if v == "quat")
BASE_MODELS = physics.MODEL_NAMES + tuple(GEOMETRY_MODELS)
#: Real-world model -> (base model, options in the order of :data:`derive.options.OPTIONS`).
REAL_WORLD: dict[str, tuple[str, tuple[str, ...]]] = {
    **{f"{base}_real": (base, ("lag", "wind", "imu", "mocap", "rpm")) for base in ("table6_x", "rigid_x", "quat_x")},
    "quat_x_dc": ("quat_x", ("dc", "wind", "imu", "rpm")),
}
ALL_MODELS = physics.MODEL_NAMES + tuple(REAL_WORLD) + GENERATED_GEOMETRY_MODELS
#: Every model :func:`build` knows: :data:`ALL_MODELS`, then the geometry models not generated.
KNOWN_MODELS = ALL_MODELS + tuple(m for m in BASE_MODELS if m not in ALL_MODELS)
#: The airframe of the models with a DC-motor option (the only built-in one with motor and battery
#: data: the seed's companion tutorial's); every other model takes the default airframe.
DC_AIRFRAME = "ferry_tutorial"


def default_airframe(model: Model | str) -> str:
    """The built-in airframe whose values are the generated defaults of ``model`` (a Model, or the name
    of a built-in one): the tutorial's when the model has DC motors (parameters of the ``dc_motor``
    section), else the default. Read from the model's parameters, not its name, since names may
    hold any underscore (``quat_hex_x``)."""
    if isinstance(model, str):
        model = build(model)
    if model.layout in GEOMETRY_AIRFRAMES:
        return GEOMETRY_AIRFRAMES[model.layout]
    dc = {q.name for q in OPTION_SECTIONS["dc_motor"]}
    return DC_AIRFRAME if dc & set(model.param_names) else DEFAULT_AIRFRAME


@cache
def geometry_model(name: str) -> Model:
    """The geometry model ``name`` of :data:`GEOMETRY_MODELS`, derived for its airframe's geometry."""
    variant, geometry = GEOMETRY_MODELS[name]
    return physics.derive_model(variant, builtin_airframe(GEOMETRY_AIRFRAMES[geometry]).geometry)


def _base(name: str) -> Model:
    return geometry_model(name) if name in GEOMETRY_MODELS else physics.build_model(name)


@cache
def build(name: str) -> Model:
    """The built-in model ``name`` (one of :data:`ALL_MODELS`, or of :data:`BASE_MODELS`)."""
    if name in REAL_WORLD:
        base, chosen = REAL_WORLD[name]
        return options.real_world(physics.build_model(base), chosen, name)
    if name in BASE_MODELS:
        return _base(name)
    raise ValueError(
        f"unknown model {shown(name)}{did_you_mean(name, KNOWN_MODELS)}; choose from {', '.join(KNOWN_MODELS)}"
    )


def check_options(base: str, chosen: Sequence[str]) -> None:
    """Refuse what :func:`custom` cannot build: an option that is not one of
    :data:`derive.options.OPTIONS` (named, with the closest one and the known ones), a base that is
    not one of :data:`BASE_MODELS` (a real-world model says which options it has), or no option."""
    _refuse_unknown(chosen)
    if base not in BASE_MODELS:
        own = f" (a built-in model with its own options: {', '.join(REAL_WORLD[base][1])})" if base in REAL_WORLD else ""
        raise ValueError(
            f"options apply to the base models {', '.join(BASE_MODELS)}, not {shown(base)}"
            f"{did_you_mean(base, BASE_MODELS)}{own}"
        )
    _refuse_none(base, chosen)


def _refuse_unknown(chosen: Sequence[str]) -> None:
    unknown = [o for o in chosen if o not in options.OPTIONS]
    if unknown:
        raise ValueError(
            f"unknown option {shown(unknown[0])}{did_you_mean(unknown[0], options.OPTIONS)}; "
            f"the options are {', '.join(options.OPTIONS)}"
        )


def _refuse_none(base: str, chosen: Sequence[str]) -> None:
    if not chosen:
        raise ValueError(f"no options given for {base}: choose from {', '.join(options.OPTIONS)}")


def _with(model: Model, chosen: Sequence[str]) -> Model:
    """``model`` with the options ``chosen`` (checked), named ``<model>_<option>_...`` in the order of
    :data:`derive.options.OPTIONS`."""
    ordered = tuple(o for o in options.OPTIONS if o in chosen)
    return options.real_world(model, ordered, "_".join((model.name, *ordered)))


def with_options(model: Model, chosen: Sequence[str]) -> Model:
    """Any base model (a derived one too, such as a geometry's) with the options ``chosen``.

    Raises
    ------
    ValueError
        For an unknown option, or none.
    """
    _refuse_unknown(chosen)
    _refuse_none(model.name, chosen)
    return _with(model, chosen)


def custom(base: str, chosen: tuple[str, ...]) -> Model:
    """A base model with any of the options of :mod:`derive.options`, named ``<base>_<option>_...``.

    Raises
    ------
    ValueError
        What :func:`check_options` refuses.
    """
    check_options(base, chosen)
    return _with(_base(base), chosen)


@cache
def _derived(variant: str, geometry: Geometry, full_inertia: bool) -> Model:
    return physics.derive_model(variant, geometry, full_inertia=full_inertia)


def model_for(name: str, airframe: Airframe | None = None, chosen: tuple[str, ...] = ()) -> Model:
    """The model ``name`` (with the options ``chosen``) for ``airframe``.

    Where ``airframe`` declares a rotor geometry and ``name`` is ``<variant>_<its name>`` (a variant of
    :data:`derive.physics.GEOMETRY_VARIANTS`), the model is derived for that geometry, at the
    airframe's scale and with its rotors, with the full inertia tensor where the airframe declares
    products of inertia (:attr:`derive.airframes.Airframe.products_of_inertia`); a built-in geometry
    model flown on its own airframe is the catalog's. Any other ``name`` is :func:`build`'s (or,
    with options, :func:`custom`'s).

    Raises
    ------
    ValueError
        What :func:`build`, :func:`custom` or :func:`check_options` refuse.
    """
    geometry = None if airframe is None else airframe.geometry
    variant = next((v for v in physics.GEOMETRY_VARIANTS if geometry and name == f"{v}_{geometry.name}"), None)
    builtin = variant is not None and name in GEOMETRY_MODELS and not airframe.products_of_inertia and (
        builtin_airframe(GEOMETRY_AIRFRAMES[geometry.name]).geometry == geometry
    )
    if variant is None or builtin:
        return custom(name, chosen) if chosen else build(name)
    model = _derived(variant, geometry, airframe.products_of_inertia)
    return with_options(model, chosen) if chosen else model
