"""Sweep files: a scenario flown many times, some of its numbers drawn per run, validated on loading.

A sweep names a base scenario and what varies from run to run::

    description = "..."
    scenario = "tutorial_closed_loop"   # a shipped scenario, or a scenario file beside the sweep
    runs = 1000
    seed = 7                            # the draws (the scenario's own seed drives its noise)
    sampling = "random"                 # random (default) | latin | sobol | grid

    [vary."overrides.m"]                # a parameter of the base's model, in its SI unit (kg)
    distribution = "uniform"            # normal | uniform | lognormal
    relative = 0.10                     # within +-10 % of the base value

    [vary."initial.Z"]                  # a state of the model (m), as [initial] sets it
    distribution = "normal"
    mean = -1.0
    sigma = 0.05

    [vary."controller.gains.altitude.kp"]   # a number of the PID's gains (a loop's key, or
    distribution = "lognormal"              #   max_tilt, min_cos_tilt)
    median = 5.8
    sigma_log = 0.2

What varies is what one batch of vehicles can fly with a value per vehicle (:func:`derive.sim.engines.simulate`
flies ``n`` vehicles at once): the plant's parameters (``Plant(model, params (n, npar), dt)``), the
initial state, the cascaded PID's gains (:class:`~derive.sim.cascaded_pid.CascadedPID` with
per-vehicle ``overrides``), and the numbers of a gust of the base scenario's wind
(``wind.<i>.start``, ``wind.<i>.duration``, ``wind.<i>.amplitude.north|east|down``, ``i`` the gust's
place in the ``[[wind]]`` list; ``wind.start`` when ``[wind]`` is one table: one
:class:`~derive.sim.wind_profiles.Gust` per vehicle). A batch flies one reference and one set of
sensors, so those, the rest of the wind, the rates and the duration are the base scenario's for every
run; each run's sensor noise and Dryden turbulence are its own all the same, their streams keyed by
the run's index (:meth:`Batch.fly`). The keys are checked against what the base scenario accepts,
from the declarations its loader checks with: its model's parameter and state names,
:class:`~derive.controllers.gains.PIDGains`' loops and :class:`~derive.controllers.gains.Loop`'s keys
(:func:`derive.controllers.gains.numeric_parameters`), its wind tables.

A distribution takes its own keys (normal: ``mean``, default the base value, and ``sigma``; uniform:
``low`` and ``high``; lognormal: ``median``, default the base value, and ``sigma_log``, the standard
deviation of the logarithm), or ``relative`` (and ``shift``), a spread in proportion to the base
value ``v``: the center is ``c = v (1 + shift)`` (``shift`` 0 by default), and normal has
``mean = c, sigma = relative |v|``; uniform ``[c - relative |v|, c + relative |v|]``; lognormal
``median = c, sigma_log = relative`` (a spread of about +-relative for small values: the coefficient
of variation is ``sqrt(exp(relative^2) - 1)``).

Sampling. Every method makes a point ``u`` in the open unit cube per run (one coordinate per varied
key), and each value is its distribution's quantile at its coordinate (the inverse CDF), so the same
``u`` gives the same run whatever the spreads:

* ``random``: run ``r``'s coordinate of key ``k`` is drawn from
  ``child_seed(child_seed(SeedSequence(seed), r), key_id(k))`` (:func:`derive.sim.noise.child_seed`;
  ``key_id`` a 64-bit hash of the key's text), so any set of runs drawn alone equals the same rows of
  the whole set, and adding or removing a varied key changes no other key's numbers;
* ``latin``: a Latin hypercube of ``runs`` points (:class:`scipy.stats.qmc.LatinHypercube`, seeded
  from the seed): in every coordinate each of the ``runs`` equal strata holds one point;
* ``sobol``: scrambled Sobol' points (:class:`scipy.stats.qmc.Sobol`, Owen scrambling seeded from
  the seed); ``runs`` must be a power of 2, whose balance the points have (each of the ``runs`` equal
  strata of a coordinate holds one point);
* ``grid``: ``points = K`` per key, every combination once (the first key varying slowest), at the
  centers of ``K`` equal-probability cells, ``u = (j + 1/2) / K`` (a uniform key's points are
  ``low + (j + 1/2) (high - low) / K``, not its ends); ``runs`` must equal the product of the points.

A Latin hypercube or Sobol' set is made for ``runs`` as a whole: another number of runs is another
sample set, not a longer or shorter one. A chunk of runs is a slice of it.

Errors name the file, the key and the problem (:class:`SweepError`).
"""

from __future__ import annotations

import difflib
import hashlib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.special import ndtri
from scipy.stats import qmc

from derive.airframes import AirframeError, parse_entry
from derive.controllers.gains import (
    Loop,
    PIDGains,
    numeric_parameters,
    parameter_name,
    parameters,
    with_parameter,
)
from derive.sim import dryden, wind_profiles
from derive.sim import scenario_tables as tables
from derive.sim import wind as wind_config
from derive.sim.cascaded_pid import CascadedPID
from derive.sim.engines import simulate
from derive.sim.errors import ScenarioError
from derive.sim.noise import child_seed
from derive.sim.plant import Plant
from derive.sim.record import Recorder
from derive.sim.result import Result
from derive.sim.scenario import SCENARIOS, Scenario, load_scenario, read_toml, scenario_path
from derive.sweep import metrics
from derive.wording import did_you_mean, shown

__all__ = [
    "DISTRIBUTIONS", "GUST_FIELDS", "RELATIVE", "SAMPLINGS", "SWEEPS", "TOP_LEVEL", "VARIED_TABLES", "Batch", "Sweep", "SweepError",
    "Varied", "base_path", "key_id", "load_sweep", "parse_sweep", "sweep_path",
]  # fmt: skip

#: The keys of a sweep file.
TOP_LEVEL = ("description", "scenario", "runs", "seed", "sampling", "vary")
SAMPLINGS = ("random", "latin", "sobol", "grid")
#: Each distribution's own keys: (location, spread); the location defaults to the base value where
#: it may (normal, lognormal).
DISTRIBUTIONS = {"normal": ("mean", "sigma"), "uniform": ("low", "high"), "lognormal": ("median", "sigma_log")}
#: The spread in proportion to the base value, instead of a distribution's own keys.
RELATIVE = ("relative", "shift")
#: What a varied key may start with: the scenario tables whose numbers a batch takes per vehicle.
VARIED_TABLES = ("overrides", "initial", "controller.gains", "wind")
#: What of a gust varies per run (``wind.<i>.<field>``, ``i`` its place in the ``[[wind]]`` list), and
#: the amplitude's components by name (NED).
GUST_FIELDS = ("start", "duration", "amplitude.north", "amplitude.east", "amplitude.down")
_COMPONENTS = ("north", "east", "down")
_EULER = ("phi", "theta", "psi")
#: The coordinates ``u`` stay this far inside (0, 1), so that no quantile is infinite.
_TINY = 2.0**-53


class SweepError(ValueError):
    """A sweep that cannot be sampled or flown; the message names the file, the key and the problem."""


def _sweep_folder():
    return resources.files("derive.sweep") / "sweeps"


#: The shipped sweeps' names (``derive/sweep/sweeps/*.toml``).
SWEEPS = tuple(sorted(p.name[:-5] for p in _sweep_folder().iterdir() if p.name.endswith(".toml")))


def sweep_path(name_or_path: str | Path) -> Path:
    """A shipped sweep by name, or a file."""
    if str(name_or_path) in SWEEPS:
        return Path(str(_sweep_folder() / f"{name_or_path}.toml"))
    return Path(name_or_path)


def key_id(key: str) -> int:
    """The spawn key of a varied key's random stream: the first 8 bytes of its BLAKE2b hash (64 bits:
    two keys of one sweep share a stream with a probability of about 1e-19)."""
    return int.from_bytes(hashlib.blake2b(key.encode(), digest_size=8).digest(), "little")


@dataclass(frozen=True)
class Varied:
    """One varied key, resolved against the base scenario.

    Attributes
    ----------
    key : as the file writes it (``overrides.m``).
    table : ``overrides``, ``initial`` or ``controller.gains``.
    name : the parameter, state or controller parameter it sets (``m``, ``Z``, ``kp_altitude``).
    base : its value in the base scenario (SI).
    distribution : ``normal``, ``uniform`` or ``lognormal``.
    location, spread : normal: mean and sigma; uniform: low and high; lognormal: median and sigma_log.
    points : grid sampling: how many values it takes (else None).
    """

    key: str
    table: str
    name: str
    base: float
    distribution: str
    location: float
    spread: float
    points: int | None = None

    def quantile(self, u: np.ndarray) -> np.ndarray:
        """The values at the probabilities ``u`` (the inverse of the distribution's CDF)."""
        if self.distribution == "normal":
            return self.location + self.spread * ndtri(u)
        if self.distribution == "uniform":
            return self.location + (self.spread - self.location) * u
        return self.location * np.exp(self.spread * ndtri(u))


@dataclass(frozen=True, eq=False)
class Batch:
    """Runs of a sweep flown together as one batch of vehicles: what :func:`derive.sim.engines.simulate`
    needs, vehicle ``j`` being run ``runs[j]``.

    Attributes
    ----------
    scenario : the base scenario (its reference, wind, sensors, rates and duration are every run's).
    runs : (n,) the runs' indices in the sweep.
    params : (n, npar) each run's plant parameters (``Plant(model, params, dt)``).
    x0 : (n, nx) each run's initial state.
    gains : each varied number of the PID's gains by its parameter name (``kp_altitude``): (n,) values,
        the ``overrides`` of :class:`~derive.sim.cascaded_pid.CascadedPID`; empty when none varies.
    winds : each varied number of a gust by its name (``0.start``, ``0.amplitude.east``; ``start``
        when ``[wind]`` is one table): (n,) values, flown as one gust per vehicle
        (:class:`~derive.sim.wind_profiles.Gust`); empty when none varies.
    """

    scenario: Scenario
    runs: np.ndarray
    params: np.ndarray
    x0: np.ndarray
    gains: Mapping[str, np.ndarray] = field(default_factory=dict)
    winds: Mapping[str, np.ndarray] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.runs)

    def plant(self, backend: str = "c") -> Plant:
        """The batch's plant: the base scenario's, with one parameter row per run, and its rotor
        failures (:attr:`derive.sim.scenario.Scenario.failures`) for every run."""
        s = self.scenario
        return Plant(s.model, self.params, s.dt, ground=s.ground, wrap=s.wrap, rotor_limits=s.rotor_limits,
                     backend=backend, failures=s.failures)  # fmt: skip

    def controller(self):
        """A fresh controller: the base scenario's, with the runs' gains where they vary."""
        base = self.scenario.controller()
        if not self.gains:
            return base
        return CascadedPID(base.gains, base.rate, current_limit=base.current_limit, overrides=self.gains)

    def fly(self, *, backend: str = "c", engine: str = "auto", recorder: Recorder | None = None,
            progress: bool | None = False) -> Result:  # fmt: skip
        """Fly the batch (one call of :func:`~derive.sim.engines.simulate`, the scenario's reference, wind
        and sensors, its record rate and seed). The sensors' and the Dryden turbulence's random streams
        are keyed by each run's global index (:class:`derive.sim.noise.GaussianStreams`), so a run
        flies the same noise in whichever chunk it is flown."""
        s = self.scenario
        wind = s.wind() if not self.winds else wind_config.from_config(self.wind_tables())
        for profile in _dryden_profiles(wind):
            profile.runs = tuple(int(r) for r in self.runs)
        return simulate(
            self.plant(backend), self.x0, self.controller(), s.duration, reference=s.reference(), wind=wind,
            sensors=s.sensors(self.n, runs=self.runs), record_rate=s.record_rate, progress=progress, label=s.name,
            seed=s.seed, engine=engine, recorder=recorder,
        )  # fmt: skip

    def wind_tables(self) -> dict | list[dict]:
        """The base scenario's ``wind`` table(s) with each varied gust number as the runs' (n,) values."""
        cfg = self.scenario.tables["wind"]
        tables = [dict(t) for t in cfg] if isinstance(cfg, list) else [dict(cfg)]
        for name, values in self.winds.items():
            index, key, component = _gust_field(name)
            table = tables[index or 0]
            if component is None:
                table[key] = values
            else:
                amplitude = np.array(np.broadcast_to(np.asarray(table[key], dtype=float), (self.n, 3)))
                amplitude[:, component] = values
                table[key] = amplitude
        return tables if isinstance(cfg, list) else tables[0]

    def metrics(self, result: Result, **options) -> dict[str, np.ndarray]:
        """:func:`derive.sweep.metrics.evaluate` of the batch's flight, against the scenario's duration
        and reference (``options``: its keyword arguments)."""
        return metrics.evaluate(result, self.scenario.duration, self.scenario.reference(), **options)


def _dryden_profiles(profile) -> list[dryden.Dryden]:
    """The Dryden turbulences in a wind profile (a :class:`~derive.sim.wind_profiles.Sum` searched through)."""
    found, profiles = [], [profile]
    while profiles:
        p = profiles.pop()
        if isinstance(p, wind_profiles.Sum):
            profiles.extend(p.profiles)
        elif isinstance(p, dryden.Dryden):
            found.append(p)
    return found


@dataclass(frozen=True, eq=False)
class Sweep:
    """A validated sweep: :meth:`samples` draws the runs' values, :meth:`scenario_for` turns rows of
    them into a :class:`Batch`.

    Attributes
    ----------
    name, origin, description : the sweep's name (the file's stem), how errors name it, its text.
    scenario : the base scenario.
    runs, seed, sampling : as the file gives them.
    varied : the varied keys, in the file's order.
    initial : the base scenario's ``[initial]`` table as written (each run's initial state is that
        table with the run's values, read by the scenario loader).
    """

    name: str
    origin: str
    description: str
    scenario: Scenario
    runs: int
    seed: int
    sampling: str
    varied: tuple[Varied, ...]
    initial: Mapping[str, object] = field(default_factory=dict)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(v.key for v in self.varied)

    def _unit(self, start: int, stop: int) -> np.ndarray:
        """The points ``u`` (stop - start, keys) of runs ``start .. stop - 1`` in the open unit cube."""
        root, d = np.random.SeedSequence(self.seed), len(self.varied)
        if self.sampling == "random":
            ids = [key_id(v.key) for v in self.varied]
            u = np.empty((stop - start, d))
            for row, run in enumerate(range(start, stop)):
                own = child_seed(root, run)  # the run's seed; one child of it per key
                u[row] = [np.random.default_rng(child_seed(own, k)).random() for k in ids]
        elif self.sampling == "grid":
            points = [v.points for v in self.varied]
            u = (np.column_stack(np.unravel_index(np.arange(start, stop), points)) + 0.5) / np.array(points)
        else:
            kind = qmc.LatinHypercube if self.sampling == "latin" else qmc.Sobol
            u = kind(d, rng=np.random.default_rng(root)).random(self.runs)[start:stop]
        return np.clip(u, _TINY, 1.0 - _TINY)

    def samples(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """The values of runs ``start .. stop - 1`` (default: all): a structured array with the field
        ``run`` (the run's index) and one float field per varied key (``overrides.m``), in SI units.

        A pure function of the file, ``runs`` and ``seed``: with ``random`` sampling each row is drawn
        alone, so a chunk equals the same rows of the whole table; the other methods slice the whole set.
        """
        stop = self.runs if stop is None else stop
        if isinstance(start, bool) or isinstance(stop, bool) or not 0 <= start <= stop <= self.runs:
            raise SweepError(f"{self.origin}: runs [{start}, {stop}) are not within the sweep's [0, {self.runs})")
        u = self._unit(int(start), int(stop))
        table = np.empty(stop - start, dtype=[("run", np.int64)] + [(v.key, np.float64) for v in self.varied])
        table["run"] = np.arange(start, stop)
        for j, v in enumerate(self.varied):
            table[v.key] = v.quantile(u[:, j])
        return table

    def scenario_for(self, rows: np.ndarray) -> Batch:
        """The :class:`Batch` of ``rows`` (rows of :meth:`samples`): each run's parameters, initial
        state and gains, every value checked as the scenario loader checks its own.

        Raises
        ------
        SweepError
            Naming the run and the key: a value outside its parameter's plausible range, a negative
            gain, an initial state the loader rejects.
        """
        missing = [k for k in ("run", *self.keys) if rows.dtype.names is None or k not in rows.dtype.names]
        if missing:
            raise SweepError(f"{self.origin}: rows: no column {missing[0]}; pass rows of Sweep.samples()")
        s, runs = self.scenario, np.asarray(rows["run"], dtype=np.int64)
        model = s.model
        params = np.tile(s.params, (len(rows), 1))
        for v in self.varied:
            if v.table == "overrides":
                spec = model.params[model.param_names.index(v.name)]
                for run, value in zip(runs.tolist(), rows[v.key].tolist()):
                    try:
                        parse_entry(f"{self.origin}: run {run}: {v.key}", spec,
                                    {"value": value, "unit": spec.unit, "source": self.origin})  # fmt: skip
                    except AirframeError as exc:
                        raise SweepError(exc.args[0]) from None
                params[:, model.param_names.index(v.name)] = rows[v.key]
        initial = [v for v in self.varied if v.table == "initial"]
        rotors_follow = "rotors" in self.initial and any(v.table == "overrides" for v in self.varied)
        if initial or rotors_follow:  # the loader's reading of [initial], with this run's values and parameters
            x0 = np.empty((len(rows), model.nx))
            for j, run in enumerate(runs.tolist()):
                table = {**self.initial, **{v.name: float(rows[v.key][j]) for v in initial}}
                try:
                    x0[j] = tables.initial(f"{self.origin}: run {run}", {"initial": table}, model, params[j])
                except ScenarioError as exc:
                    raise SweepError(exc.args[0]) from None
        else:
            x0 = np.tile(s.x0, (len(rows), 1))
        gains = {}
        for v in self.varied:
            if v.table == "controller.gains":
                base = s.controller().gains  # (a gain varies only under a CascadedPID: _target checks it)
                for run, value in zip(runs.tolist(), rows[v.key].tolist()):
                    try:
                        with_parameter(base, v.name, value)
                    except ValueError as exc:
                        raise SweepError(f"{self.origin}: run {run}: {v.key} = {value:g}: {exc}") from None
                gains[v.name] = np.array(rows[v.key], dtype=float)
        winds = {}
        for v in self.varied:
            if v.table == "wind":
                values = np.array(rows[v.key], dtype=float)
                if v.name.endswith("duration") and np.any(values <= 0):
                    run = int(runs[np.argmax(values <= 0)])
                    raise SweepError(f"{self.origin}: run {run}: {v.key} = {values.min():g}: a gust's duration must be > 0 s")
                winds[v.name] = values
        return Batch(s, runs, params, x0, gains, winds)


# -- the file -------------------------------------------------------------------------------------------


def _integer(origin: str, key: str, value: object, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        what = "a positive integer" if low == 1 else "a non-negative integer"
        raise SweepError(f"{origin}: {key} must be {what}, got {shown(value)}")
    return value


def _number(where: str, key: str, value: object, *, positive: bool = False) -> float:
    try:
        return tables.number(where, key, value, positive=positive)
    except ScenarioError as exc:
        raise SweepError(exc.args[0]) from None


def _by_meaning(word: str, params) -> str:
    """``' (did you mean "m", the mass?)'`` for a parameter named by what it is rather than by its
    symbol (``mass``, ``thrust_coefficient``: the description up to its first comma), or ``""``."""
    meanings = {p.description.split(",")[0].lower(): p.name for p in params}
    close = difflib.get_close_matches(word.replace("_", " ").lower(), list(meanings), n=1, cutoff=0.8)
    return f" (did you mean {shown(meanings[close[0]])}, the {close[0]}?)" if close else ""


def _target(where: str, key: str, scenario: Scenario, initial: Mapping) -> tuple[str, str, float]:
    """(table, name, base value) of a varied key, checked against what the base scenario accepts."""
    model = scenario.model
    table = next((t for t in VARIED_TABLES if key.startswith(f"{t}.")), None)
    rest = key[len(table) + 1 :] if table else ""
    if table == "overrides":
        names = model.param_names
        if rest not in names:
            hint = did_you_mean(rest, names) or _by_meaning(rest, model.params)
            raise SweepError(
                f"{where}: {model.name} has no parameter {rest}{hint} (its parameters are {', '.join(names)})"
            )
        return table, rest, float(scenario.params[names.index(rest)])
    if table == "initial":
        quaternion = "qw" in model.state_names
        names = (*model.state_names, *(_EULER if quaternion else ()))
        if rest == "rotors":
            raise SweepError(
                f"{where}: rotors is \"hover\" or not, not a number; vary the rotor states "
                f"({', '.join(n for n in model.state_names if n.startswith('Omega')) or 'the model has none'})"
            )
        if rest not in names:
            raise SweepError(
                f"{where}: {model.name} has no state {rest}{did_you_mean(rest, names)} (its states are {', '.join(names)})"
            )
        if quaternion and rest in _EULER:  # the attitude as the table gives it (0 when it does not)
            return table, rest, float(initial.get(rest, 0.0))  # (the loader has checked it)
        return table, rest, float(scenario.x0[model.index(rest)])
    if table == "controller.gains":
        controller = scenario.controller()
        if not isinstance(controller, CascadedPID):
            kind = scenario.tables.get("controller", {}).get("type")
            raise SweepError(f"{where}: the base scenario's controller is {shown(kind)}; only type = \"pid\" has gains")
        loops = PIDGains.loop_names()
        settings = [name for name, (loop, _) in numeric_parameters().items() if loop is None]
        loop, _, part = rest.partition(".")
        if part:
            keys = [f.name for f in fields(Loop)]
            if loop not in loops:
                raise SweepError(f"{where}: no loop {loop}{did_you_mean(loop, loops)}; the loops are {', '.join(loops)}")
            if part not in keys:
                raise SweepError(f"{where}: a loop has no key {part}{did_you_mean(part, keys)}; its keys are {', '.join(keys)}")
            name = parameter_name(loop, part)
        elif rest in loops:
            raise SweepError(f"{where}: {rest} is a loop; vary one of its keys, e.g. controller.gains.{rest}.kp")
        elif rest in [f.name for f in fields(PIDGains)] and rest not in settings:
            raise SweepError(f"{where}: {rest} is a mode or a switch, not a number; only numbers vary")
        elif rest not in settings:
            raise SweepError(
                f"{where}: unknown key {rest}{did_you_mean(rest, [*loops, *settings])}; vary a loop's key "
                f"(controller.gains.<loop>.kp, ...; the loops are {', '.join(loops)}) or {', '.join(settings)}"
            )
        else:
            name = rest
        return table, name, parameters(controller.gains)[name]
    if table == "wind":
        return table, *_wind_target(where, rest, scenario)
    raise SweepError(
        f"{where}: only overrides.<parameter>, initial.<state>, controller.gains.<loop>.<key> and a gust's "
        "wind.<i>.<field> vary per run (a batch flies one reference and set of sensors, at one rate and duration)"
    )


def _gust_field(name: str) -> tuple[int | None, str, int | None]:
    """(place in the [[wind]] list or None for one [wind] table, the Gust argument, the amplitude's
    component or None) of a varied gust number's name (``0.amplitude.east``: ``(0, "amplitude", 1)``)."""
    head, _, rest = name.partition(".")
    index, field_ = (int(head), rest) if head.isdigit() else (None, name)
    key, _, component = field_.partition(".")
    return index, key, _COMPONENTS.index(component) if component else None


def _wind_target(where: str, rest: str, scenario: Scenario) -> tuple[str, float]:
    """(name, base value) of a varied gust number ``wind.[<i>.]<field>``, checked against the base
    scenario's ``wind`` table or list of tables."""
    cfg = scenario.tables.get("wind")
    if cfg is None:
        raise SweepError(f"{where}: the base scenario has no [wind]; only a gust of its own wind varies")
    head, _, field_ = rest.partition(".")
    if isinstance(cfg, list):
        if not head.isdigit() or int(head) >= len(cfg):
            raise SweepError(
                f"{where}: the base scenario's wind is a list of {len(cfg)} profiles ([[wind]]): name one by its "
                f"place, wind.<i>.<field> with i from 0 to {len(cfg) - 1} (e.g. wind.0.start)"
            )
        index, table = int(head), cfg[int(head)]
        label = f"wind[{index}]"
    else:
        index, table, field_, label = None, cfg, rest, "wind"
    if table.get("type") != "gust":
        raise SweepError(f"{where}: {label} is of type {shown(table.get('type'))}; only a gust's numbers vary (type = \"gust\")")
    if field_ not in GUST_FIELDS:
        raise SweepError(
            f"{where}: a gust has no number {field_}{did_you_mean(field_, GUST_FIELDS)}; its numbers are {', '.join(GUST_FIELDS)}"
        )
    key, _, component = field_.partition(".")
    base = table[key] if not component else table[key][_COMPONENTS.index(component)]
    return (field_ if index is None else f"{index}.{field_}"), float(base)


def _varied(origin: str, key: str, entry: object, scenario: Scenario, initial: Mapping, sampling: str) -> Varied:
    where = f'{origin}: vary."{key}"'
    if not isinstance(entry, dict):
        raise SweepError(f'{where}: expected a table like {{ distribution = "normal", relative = 0.1 }}, got {shown(entry)}')
    table, name, base = _target(where, key, scenario, initial)
    distribution = entry.get("distribution")
    if distribution is None:
        raise SweepError(f"{where}: missing key distribution ({', '.join(DISTRIBUTIONS)})")
    if distribution not in DISTRIBUTIONS:
        raise SweepError(
            f"{where}.distribution: unknown distribution {shown(distribution)}{did_you_mean(distribution, DISTRIBUTIONS)}; "
            f"choose one of {', '.join(DISTRIBUTIONS)}"
        )
    own = DISTRIBUTIONS[distribution]
    allowed = ("distribution", *own, *RELATIVE, "points")
    unknown = [k for k in entry if k not in allowed]
    if unknown:
        raise SweepError(
            f"{where}: unknown key {unknown[0]}{did_you_mean(unknown[0], allowed)} for a {distribution} distribution; "
            f"its keys are {', '.join(allowed)}"
        )
    points = entry.get("points")
    if sampling == "grid":
        if points is None:
            raise SweepError(f"{where}: sampling = \"grid\" needs points (how many values this key takes)")
        points = _integer(where, "points", points, 1)
    elif points is not None:
        raise SweepError(f"{where}: points applies to sampling = \"grid\" only (this sweep samples {sampling})")
    values = {k: _number(where, k, entry[k]) for k in (*own, *RELATIVE) if k in entry}
    location, spread = own
    if "relative" in values or "shift" in values:
        given = [k for k in own if k in values]
        if given:
            raise SweepError(f"{where}: give {location} and {spread}, or relative (and shift), not both ({given[0]} and relative)")
        if "relative" not in values:
            raise SweepError(f"{where}: shift moves a relative spread; give relative too")
        relative = _number(where, "relative", values["relative"], positive=True)
        if base == 0:
            raise SweepError(
                f"{where}: relative: the base value of {name} is 0, so a spread in proportion to it is none; "
                f"give {location} and {spread}"
            )
        center, width = base * (1.0 + values.get("shift", 0.0)), relative * abs(base)
        if distribution == "normal":
            return Varied(key, table, name, base, distribution, center, width, points)
        if distribution == "uniform":
            return Varied(key, table, name, base, distribution, center - width, center + width, points)
        if center <= 0:
            raise SweepError(f"{where}: a lognormal's median must be positive; base (1 + shift) = {center:g}")
        return Varied(key, table, name, base, distribution, center, relative, points)
    if distribution == "uniform":
        missing = [k for k in own if k not in values]
        if missing:
            raise SweepError(f"{where}: a uniform distribution needs low and high (or relative); {missing[0]} is missing")
        if not values["low"] < values["high"]:
            raise SweepError(f"{where}: low {values['low']:g} must be below high {values['high']:g}")
        return Varied(key, table, name, base, distribution, values["low"], values["high"], points)
    if spread not in values:
        raise SweepError(f"{where}: a {distribution} distribution needs {spread} (or relative)")
    width = _number(where, spread, values[spread], positive=True)
    center = values.get(location, base)
    if distribution == "lognormal" and center <= 0:
        raise SweepError(f"{where}: a lognormal's median must be positive, got {center:g}")
    return Varied(key, table, name, base, distribution, center, width, points)


def base_path(value: str, folder: Path) -> Path:
    """The file of a sweep's base scenario ``value``: a shipped scenario's, or ``folder / value``."""
    return scenario_path(value) if value in SCENARIOS else folder / value


def _base_scenario(origin: str, value: object, folder: Path) -> tuple[Scenario, dict]:
    """The base scenario and its ``[initial]`` table as written."""
    if not isinstance(value, str):
        raise SweepError(f"{origin}: scenario must be a shipped scenario's name or a file, got {shown(value)}")
    path = base_path(value, folder)
    if not path.is_file():
        raise SweepError(
            f"{origin}: scenario: {value}: no such file, and no shipped scenario of that name"
            f"{did_you_mean(value, SCENARIOS)} (the shipped ones are {', '.join(SCENARIOS)})"
        )
    try:
        scenario = load_scenario(value if value in SCENARIOS else path)
    except ScenarioError as exc:
        raise SweepError(f"{origin}: scenario: {exc.args[0]}") from None
    return scenario, read_toml(path, scenario.origin).get("initial", {})


def parse_sweep(data: Mapping, origin: str, name: str = "sweep", folder: Path = Path(".")) -> Sweep:
    """Validate a parsed sweep document (``origin`` names it in errors; a scenario file it names is
    looked for in ``folder``). Run 0 is built at once, so that a sweep whose runs cannot be flown
    fails here rather than in its first batch."""
    unknown = [k for k in data if k not in TOP_LEVEL]
    if unknown:
        raise SweepError(
            f"{origin}: {unknown[0]}: unknown key{did_you_mean(unknown[0], TOP_LEVEL)}; a sweep takes {', '.join(TOP_LEVEL)}"
        )
    for key in ("scenario", "runs", "vary"):
        if key not in data:
            raise SweepError(f"{origin}: missing key {key!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise SweepError(f"{origin}: description must be a string, got {shown(description)}")
    runs = _integer(origin, "runs", data["runs"], 1)
    seed = _integer(origin, "seed", data.get("seed", 0), 0)
    sampling = data.get("sampling", "random")
    if sampling not in SAMPLINGS:
        raise SweepError(
            f"{origin}: sampling: unknown method {shown(sampling)}{did_you_mean(sampling, SAMPLINGS)}; "
            f"choose one of {', '.join(SAMPLINGS)}"
        )
    if sampling == "sobol" and runs & (runs - 1):
        raise SweepError(
            f"{origin}: runs: sampling = \"sobol\" needs a power of 2 (the balance of Sobol' points holds for "
            f"2^m of them); {runs} is not, {1 << math.ceil(math.log2(runs))} is next"
        )
    vary = data["vary"]
    if not isinstance(vary, dict) or not vary:
        raise SweepError(f'{origin}: vary must be a table of varied keys, like [vary."overrides.m"], got {shown(vary)}')
    scenario, initial = _base_scenario(origin, data["scenario"], folder)
    varied = tuple(_varied(origin, key, entry, scenario, initial, sampling) for key, entry in vary.items())
    if sampling == "grid":
        product = math.prod(v.points for v in varied)
        if product != runs:
            counts = " x ".join(str(v.points) for v in varied)
            raise SweepError(f"{origin}: runs = {runs}, but the grid has {counts} = {product} points; set runs = {product}")
    sweep = Sweep(name, origin, description, scenario, runs, seed, sampling, varied, initial)
    sweep.scenario_for(sweep.samples(0, 1))
    return sweep


def load_sweep(name_or_path: str | Path) -> Sweep:
    """Load and validate a sweep: a shipped one by name (:data:`SWEEPS`) or a TOML file."""
    path = sweep_path(name_or_path)
    origin = path.name if str(name_or_path) in SWEEPS else str(path)
    if not path.exists():
        raise SweepError(
            f"{origin}: no such file, and no shipped sweep of that name{did_you_mean(str(name_or_path), SWEEPS)} "
            f"(the shipped ones are {', '.join(SWEEPS)})"
        )
    try:
        data = read_toml(path, origin)
    except ScenarioError as exc:
        raise SweepError(exc.args[0]) from None
    return parse_sweep(data, origin, path.stem, path.parent)
