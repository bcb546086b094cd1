"""Scenario files: a flight described in TOML, validated on loading, run by :func:`run`.

A scenario names everything a flight needs::

    description = "..."
    model = "rigid_x_real"          # a built-in model, or a base model with
    options = ["lag", "imu"]        #   options (derive.options), named <base>_<options>
    airframe = "os4"                # a built-in airframe, or a TOML file beside the scenario
    duration = 10.0                 # s
    seed = 1                        # wind and sensor noise

    [overrides]                     # parameters replaced, each { value, unit, source }
    l = { value = 0.1, unit = "m", source = "..." }

    [rates]                         # Hz
    plant = 1000                    # the RK4 step, 1 / plant
    control = 500                   # the controller (a whole number of plant steps)
    record = 100                    # samples kept in the result and the CSV

    [initial]                       # the state by name (others 0; qw 1; soc 1); quaternion
    Z = -1.0                        #   models take phi, theta, psi too, and rotors = "hover"
                                    #   starts rotor states at the hover speed

    [limits]
    ground = true                   # the ground at Z = 0
    wrap = ["phi", "theta", "psi"]  # Euler angles wrapped into [-pi, pi)
    rotor_speed = [0, 320]          # rad/s, for models whose inputs are the rotor speeds
                                    #   (default: the airframe's [motor] section, if any)

    [controller]                    # derive.sim.controller_config.from_config
    [reference]                     # derive.sim.references.from_config
    [wind]                          # derive.sim.wind.from_config (or [[wind]] for several)
    [sensors.gyro]                  # derive.sim.sensors.from_config
    [estimator]                     # derive.sim.estimator.from_config: the controller flies on the EKF

    [[failures]]                    # rotor 3 (Omega3) stops from t = 2 s on (derive.sim.events)
    rotor = 3
    time = 2.0

The shipped scenarios are package data (``derive/sim/scenarios/*.toml``), loaded by name. Errors
name the file, the key and the problem (:class:`ScenarioError`).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from derive import catalog
from derive.airframes import Airframe
from derive.estimator import ekf as ekf_math
from derive.model import Model
from derive.sim import controller_config, estimator, library, references, sensors, wind
from derive.sim import scenario_tables as tables
from derive.sim.engines import simulate
from derive.sim.errors import ScenarioError
from derive.sim.plant import Plant
from derive.sim.record import Recorder, csv_columns
from derive.sim.result import Result, write_csv
from derive.sim.scenario_tables import TOP_LEVEL
from derive.wording import did_you_mean, shown

__all__ = [
    "SCENARIOS", "Scenario", "ScenarioError", "load_scenario", "parse_scenario", "read_toml", "run", "scenario_path",
    "write_csv",
]  # fmt: skip

def _scenario_folder():
    return resources.files("derive.sim") / "scenarios"


def scenario_names() -> tuple[str, ...]:
    """The shipped scenarios' names."""
    return tuple(sorted(p.name[:-5] for p in _scenario_folder().iterdir() if p.name.endswith(".toml")))


SCENARIOS = scenario_names()


def scenario_path(name_or_path: str | Path) -> Path:
    """A shipped scenario by name, or a file."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return path
    if str(name_or_path) in SCENARIOS:
        return Path(str(_scenario_folder() / f"{name_or_path}.toml"))
    raise ScenarioError(
        f"{name_or_path}: no such file, and no shipped scenario of that name"
        f"{did_you_mean(str(name_or_path), SCENARIOS)} (the shipped ones are {', '.join(SCENARIOS)})"
    )


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario; :meth:`run` flies it (fresh controller, wind and sensors each time)."""

    name: str
    origin: str
    description: str
    model: Model
    airframe: Airframe
    params: np.ndarray
    x0: np.ndarray
    duration: float
    dt: float
    control_rate: float
    record_rate: float
    ground: bool
    wrap: tuple[str, ...]
    rotor_limits: tuple[float, float] | None
    seed: int
    tables: Mapping[str, object] = field(default_factory=dict)
    #: (nrotors,) each rotor's failure time (s, inf: never), or None: no rotor fails.
    failures: np.ndarray | None = None

    def plant(self, backend: str = "c") -> Plant:
        return Plant(self.model, self.params, self.dt, ground=self.ground, wrap=self.wrap,
                     rotor_limits=self.rotor_limits, failures=self.failures, backend=backend)  # fmt: skip

    def controller(self):
        cfg = dict(self.tables.get("controller", {}))
        cfg.setdefault("rate", self.control_rate)
        return _checked(self.origin, "controller", lambda: controller_config.from_config(cfg))

    def reference(self):
        cfg = self.tables.get("reference")
        return None if cfg is None else _checked(self.origin, "reference", lambda: references.from_config(cfg))

    def wind(self):
        cfg = self.tables.get("wind")
        return None if cfg is None else _checked(self.origin, "wind", lambda: wind.from_config(cfg))

    def sensors(self, n: int = 1, runs=None):
        """The sensor bank of ``n`` vehicles flown together (vehicle ``i`` draws from child ``runs[i]``
        of the seed, by default ``i``: :mod:`derive.sim.sensor_bank`), or None without ``[sensors]``."""
        cfg = self.tables.get("sensors")
        if cfg is None:
            return None
        names = self.model.output_names
        specs = _checked(self.origin, "sensors", lambda: sensors.from_config(cfg, names))
        return sensors.SensorBank(specs, names, n, self.seed, runs=runs)

    def estimator(self, n: int = 1, sensors=None, backend: str = "c"):
        """The EKF of ``n`` vehicles (``[estimator]``) reading ``sensors``, or None without the table."""
        cfg = self.tables.get("estimator")
        if cfg is None:
            return None
        config = _checked(self.origin, "estimator", lambda: estimator.from_config(cfg, self.model, self.control_rate))
        lib = library.library(self.model)
        return _checked(self.origin, "estimator",
                        lambda: estimator.Estimator(self.model, config, lib, n, self.control_rate, sensors))  # fmt: skip

    def reference_samples(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """The setpoints at the times ``t``, keyed by the signal they are for (psi_rate: the yaw-rate state)."""
        ref = self.reference()
        if ref is None or len(t) == 0:
            return {}
        rows = [ref(float(ti)) for ti in t]
        rename = {"psi_rate": self.model.rate_names[2]}
        return {rename.get(k, k): np.array([float(np.mean(r[k])) for r in rows]) for k in rows[0]}

    def run(self, *, backend: str = "c", progress: bool | None = None, recorder: Recorder | None = None) -> Result:
        """Fly the scenario once; ``recorder`` says where the samples go (default: all kept in the
        :class:`Result`; see :class:`derive.sim.record.Recorder` for a CSV streamed as it flies)."""
        bank = self.sensors()
        return simulate(
            self.plant(backend), self.x0, self.controller(), self.duration,
            reference=self.reference(), wind=self.wind(), sensors=bank,
            record_rate=self.record_rate, progress=progress, label=self.name, seed=self.seed,
            recorder=recorder, estimator=self.estimator(sensors=bank),
        )  # fmt: skip

    @property
    def records(self) -> int:
        """Samples a flight to the end records: every ``1 / record_rate`` s from 0 and the final state."""
        return math.floor(self.duration * self.record_rate + 1e-9) + 1 + 1

    def csv_size(self) -> tuple[int, int]:
        """(rows, at most how many bytes) of the flight's CSV: a number takes at most 24 characters in
        ``repr`` (``-1.2345678901234567e-308``) and one separator."""
        names = csv_columns(self.model.state_names, self.model.input_names, self.model.output_names)[0]
        return self.records + 1, (self.records + 1) * 25 * (len(names) + 1)

    def units(self) -> dict[str, str]:
        """The unit of every CSV column, as the model declares it (``t`` in s)."""
        declared = {q.name: q.unit for q in (*self.model.outputs, *self.model.inputs, *self.model.states)}
        names = csv_columns(self.model.state_names, self.model.input_names, self.model.output_names)[0]
        return {"t": "s", **{name: declared[name] for name in names}}


def run(name_or_path: str | Path, **kwargs) -> Result:
    """Load and fly a scenario (a shipped name or a file)."""
    return load_scenario(name_or_path).run(**kwargs)


def _checked(origin: str, key: str, make):
    """Call ``make``, turning a ValueError of the parsers into a ScenarioError naming file and table."""
    try:
        return make()
    except ScenarioError:
        raise
    except (ValueError, KeyError, TypeError) as exc:
        message = str(exc.args[0] if exc.args else exc)
        # "controller.rate: ..." names its key already; "[controller] unknown ..." needs the table
        named = message.startswith((f"{key}.", f"{key}:", f"{key} "))
        raise ScenarioError(f"{origin}: {message}" if named else f"{origin}: [{key}] {message}") from None


def parse_scenario(data: Mapping, origin: str, name: str, folder: Path = Path(".")) -> Scenario:
    """Validate a parsed scenario document (``origin`` names it in errors)."""
    unknown = sorted(set(data) - set(TOP_LEVEL))
    if unknown:
        raise ScenarioError(
            f"{origin}: {unknown[0]}: unknown key{did_you_mean(unknown[0], TOP_LEVEL)}; "
            f"a scenario takes {', '.join(TOP_LEVEL)}"
        )
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError(f"{origin}: description must be a string")
    if "duration" not in data:
        raise ScenarioError(f"{origin}: missing key 'duration' (seconds of flight)")
    duration = tables.number(origin, "duration", data["duration"])
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"{origin}: seed must be a non-negative integer, got {shown(seed)}")
    model = tables.model(origin, data, folder)
    frame = tables.airframe(origin, data, model, folder)
    params = tables.params(origin, data, model, frame)
    plant_rate, control_rate, record_rate = tables.rates(origin, data)
    ground, wrap, limits = tables.limits(origin, data, model, frame)
    parts = {k: data[k] for k in ("controller", "reference", "wind", "sensors", "estimator") if k in data}
    if "wind" in parts and not any(name.startswith("wind_") for name in model.input_names):
        windy = [name for name, (_, chosen) in catalog.REAL_WORLD.items() if "wind" in chosen]
        raise ScenarioError(
            f"{origin}: [wind]: {model.name} has no wind inputs; add the option wind to a base model "
            f"(options = [\"wind\"]) or fly a model that has it ({', '.join(windy)})"
        )
    if "sensors" in parts and not model.ny:
        raise ScenarioError(
            f"{origin}: [sensors]: {model.name} has no outputs to measure; use a real-world model "
            "(for example rigid_x_real) or the options imu, mocap, rpm"
        )
    scenario = Scenario(
        name, origin, description, model, frame, params, tables.initial(origin, data, model, params), duration,
        1.0 / plant_rate, control_rate, record_rate, ground, wrap, limits, seed, parts,
        tables.failures(origin, data, model, params),
    )  # fmt: skip
    periods = duration * control_rate
    if periods < 1 - 1e-9 or abs(periods - round(periods)) > 1e-6:
        raise ScenarioError(
            f"{origin}: duration: {duration:g} s is not a whole number of control periods (1 / {control_rate:g} Hz)"
        )
    # Build every part once now, so that a bad table fails on loading, not in the middle of a flight.
    controller = scenario.controller()
    if not math.isclose(controller.rate, control_rate):
        raise ScenarioError(
            f"{origin}: controller.rate: {controller.rate:g} Hz differs from rates.control {control_rate:g} Hz "
            "(give one of them)"
        )
    reference = scenario.reference()
    unread = getattr(controller, "unread", None)
    ignored = unread(tuple(parts["reference"])) if reference is not None and unread is not None else {}
    if ignored:
        axis, why = next(iter(ignored.items()))
        raise ScenarioError(f"{origin}: reference.{axis}: not read by the controller: {why}")
    scenario.wind()
    if "estimator" in parts:
        _checked(origin, "estimator", lambda: estimator.from_config(parts["estimator"], model, control_rate))
        if "sensors" not in parts:
            raise ScenarioError(f"{origin}: [estimator] takes its noise from [sensors]; the scenario has none")
        bank, flt = scenario.sensors(), ekf_math.ekf(model)
        _checked(origin, "estimator", lambda: [estimator.variances(flt, g, bank) for g in parts["estimator"]["groups"]])
    else:
        scenario.sensors()
    plant = _checked(origin, "limits", scenario.plant)
    _checked(origin, "controller", lambda: controller.reset(plant))
    return scenario


def read_toml(path: Path, origin: str) -> dict:
    """The document of the TOML file ``path`` (``origin`` names it in errors).

    Raises
    ------
    ScenarioError
        When there is no such file, it cannot be read, or it is not TOML.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{origin}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{origin}: cannot read it: {exc}") from None
    text = text.removeprefix("\ufeff")  # a byte-order mark, as Windows editors write: not part of the TOML
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{origin}: invalid TOML: {exc}") from None


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario: a shipped one by name (:data:`SCENARIOS`) or a TOML file."""
    path = scenario_path(name_or_path)
    origin = path.name if str(name_or_path) in SCENARIOS else str(path)
    data = read_toml(path, origin)
    if not data:
        raise ScenarioError(f"{origin}: empty scenario: it needs at least model and duration")
    return parse_scenario(data, origin, path.stem, path.parent)
