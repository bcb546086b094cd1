"""PID tuning: the gains of some loops of the cascaded PID that minimize a quadratic cost, candidates
flown in batches on the sweeps' Dask cluster.

The cost is the companion tutorial's (N. Ferry's UAV tutorial, public repository
``ravvenlabs/uav-tutorial``, ``Optimal_PID/OptPID.m``, which tunes the altitude PID of its Simulink
model with ``fminsearch``): the integral over the flight of ``Q e^2 + R u^2``, ``Q = 1``, ``R = 10``,
``e`` the loop's error (setpoint minus measurement: ``phi_setpoint - phi`` for ``roll``) and ``u``
the loop's output as its PID block gives it (for the tutorial's angle PID on roll, the roll torque
command in N m; in the cascade mode, the rate setpoint in rad/s), not the rotor speeds. Several
loops add up their costs. A flight records neither signal: both are read by replaying the
generated controller's declaration over the flight (:func:`derive.sim.replay.controller_signals`:
the intermediates ``error_<loop>`` and ``<loop>``), which is why the candidates fly recorded at
the control rate. The rule (:func:`quadratic_cost`) is the sum over the control samples of
``(Q e_k^2 + R u_k^2) / rate``: the exact integral of the signals as the controller holds them
(zero-order hold); the tutorial's ``trapz(...) * 0.01`` is the trapezoidal rule at its 100 Hz
record. A flight that does not reach its end (a divergence) costs infinity.

Over one flight, the cost is that flight's; with a sweep (:mod:`derive.sweep.spec`, whose base must
be the tuned scenario), each candidate flies every run of the sweep (each run its own parameters,
initial state and noise: the same runs for every candidate) and the cost is the mean over the runs,
or a percentile of them (``percentile``: ``numpy.percentile``'s linear rule; 100 is the worst run).

The search is :func:`scipy.optimize.differential_evolution` on the logarithms of the gains: a gain
``g`` tuned from ``g0`` lies in ``[g0 / span, g0 span]`` and stays positive. Differential evolution
because its population is what one batch of vehicles flies: every generation's candidates are
evaluated together (``vectorized=True``, ``updating="deferred"``), split over the cluster's workers
as one task each, each task one batch through the compiled engine; and because the cost is not
smooth in the gains (rotor saturation, the integrators' clamps), where a global, derivative-free
method does not stall on a kink. Nelder-Mead (the tutorial's ``fminsearch``) evaluates one or two
points per step: it would fly one vehicle at a time. The start gains are put in the first population
(``x0``), so the result is never worse than them; the seed makes the search repeatable. Keys that
are 0 in the start gains (a P loop's ``ki``) stay 0: tuning changes a loop's numbers, not its form.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from derive.controllers.gains import PIDGains, parameter_name, with_parameter
from derive.files import write_atomic
from derive.sim.cascaded_pid import CascadedPID
from derive.sim.errors import ScenarioError
from derive.sim.replay import controller_signals
from derive.sim.scenario import SCENARIOS, Scenario, load_scenario, scenario_path
from derive.sweep.runner import SweepSource, _loaded, dask_client, sweep_source, usable_cores
from derive.sweep.spec import Batch, SweepError
from derive.wording import did_you_mean

__all__ = [
    "COST_Q", "COST_R", "TUNED_KEYS", "TuneError", "TuneResult", "TuneSpec", "candidate_costs", "fragment",
    "quadratic_cost", "tune",
]  # fmt: skip

#: The tutorial's weights (``Optimal_PID/OptPID.m``): on the error squared, on the output squared.
COST_Q = 1.0
COST_R = 10.0
#: The keys of a loop that are tuned (its limits and filter stay).
TUNED_KEYS = ("kp", "ki", "kd")
#: What a candidate whose flight did not finish costs in the search (its reported cost is inf): a
#: finite number, so that the population's spread, which the search's convergence test reads, stays finite.
_FAILED = 1e100


class TuneError(ValueError):
    """A tuning that cannot be carried out; the message names the option or key and the problem."""


def quadratic_cost(e: np.ndarray, u: np.ndarray, rate: float, q: float = COST_Q, r: float = COST_R) -> np.ndarray:
    """``sum_k (q e_k^2 + r u_k^2) / rate`` over the first axis (the control samples ``t_k = k / rate``):
    the integral of ``q e^2 + r u^2`` for signals held from each sample to the next. A constant
    ``e0``, ``u0`` for ``T`` seconds (``T rate`` samples) gives ``(q e0^2 + r u0^2) T``."""
    e, u = np.asarray(e, dtype=float), np.asarray(u, dtype=float)
    return np.sum(q * e * e + r * u * u, axis=0) / rate


@dataclass(frozen=True)
class TuneSpec:
    """What a worker needs to fly candidates (the task's argument; plain values, pickled).

    Attributes
    ----------
    scenario : the tuned scenario: a shipped name or a file's absolute path.
    duration : the flight time (s) of every candidate (the scenario's by default).
    loops : the tuned loops (``roll``, ...).
    names : the tuned parameters of the generated controller, in the order of a candidate's columns
        (``kp_roll``, ``ki_roll``, ...).
    sweep, digest : the sweep whose runs every candidate flies, and its content hash; None for one flight.
    """

    scenario: str
    duration: float
    loops: tuple[str, ...]
    names: tuple[str, ...]
    sweep: SweepSource | None = None
    digest: str | None = None


@functools.lru_cache(maxsize=4)
def _scenario(name: str, duration: float) -> Scenario:
    """The tuned scenario flown for ``duration`` and recorded at its control rate (the replay reads every sample)."""
    base = load_scenario(name)
    return replace(base, duration=duration, record_rate=base.control_rate)


def _runs(spec: TuneSpec) -> Batch:
    """The runs every candidate flies: the sweep's (all of them), or the scenario's one flight."""
    scenario = _scenario(spec.scenario, spec.duration)
    if spec.sweep is None:
        return Batch(scenario, np.zeros(1, dtype=np.int64), scenario.params[None, :], scenario.x0[None, :])
    sweep, whole = _loaded(spec.sweep, spec.digest)
    rows = sweep.samples() if whole is None else whole
    return replace(sweep.scenario_for(rows), scenario=scenario)


def _flights(spec: TuneSpec, candidates: np.ndarray, runs: Batch):
    """The flight of the candidates (S, P) on ``runs``: one batch of S x R vehicles, candidate-major,
    each candidate's runs with the runs' own noise; and each tuned loop's error and output (K, S R)."""
    s, r = len(candidates), runs.n
    gains = {name: np.tile(values, s) for name, values in runs.gains.items()}
    gains |= {name: np.repeat(candidates[:, j], r) for j, name in enumerate(spec.names)}
    batch = Batch(
        runs.scenario, np.tile(runs.runs, s), np.tile(runs.params, (s, 1)), np.tile(runs.x0, (s, 1)), gains,
        {name: np.tile(values, s) for name, values in runs.winds.items()},
    )  # fmt: skip
    result = batch.fly()
    wanted = [name for loop in spec.loops for name in (f"error_{loop}", loop)]
    _, signals = controller_signals(result, batch.plant(), batch.controller(), runs.scenario.reference(), wanted)
    return result, signals


def candidate_costs(spec: TuneSpec, candidates: np.ndarray) -> np.ndarray:
    """The cost (S, R) of each of the candidates (S, P) (the values of ``spec.names``) on each of the
    runs (R): one batch of S x R vehicles (the task of :func:`tune`)."""
    candidates = np.atleast_2d(np.asarray(candidates, dtype=float))
    runs = _runs(spec)
    s, r = len(candidates), runs.n
    result, signals = _flights(spec, candidates, runs)
    rate = runs.scenario.control_rate
    cost = sum(quadratic_cost(signals[f"error_{loop}"], signals[loop], rate) for loop in spec.loops)
    finished = result.ended >= spec.duration - 0.5 / rate
    return np.where(finished & np.isfinite(cost), cost, np.inf).reshape(s, r)


@dataclass(frozen=True)
class TuneResult:
    """A finished tuning.

    Attributes
    ----------
    scenario, loops : what was tuned (the scenario's name).
    path : the scenario as the workers load it (a shipped name, or the file's absolute path).
    start, tuned : the tuned parameters' values before and after (``kp_roll`` -> value).
    gains : the tuned scenario's gains with the tuned values in them.
    before, after : the cost of the start and of the tuned gains.
    generations, evaluations : the search's generations and the candidates it flew.
    runs, duration : the flights per candidate and their length (s).
    seconds : wall time of the search, the cluster's start included.
    """

    scenario: str
    path: str
    loops: tuple[str, ...]
    start: dict[str, float]
    tuned: dict[str, float]
    gains: PIDGains
    before: float
    after: float
    generations: int
    evaluations: int
    runs: int
    duration: float
    seconds: float


def _unused(gains: PIDGains, scenario: Scenario) -> dict[str, str]:
    """The loops the scenario's controller does not run, each with why (:mod:`derive.controllers.cascade`)."""
    axes = set(scenario.tables.get("reference", {}))
    why = {}
    if gains.attitude_mode == "angle":
        why |= {loop: 'attitude_mode = "angle": one PID on the angle' for loop in ("roll_rate", "pitch_rate")}
    if gains.yaw_mode == "rate":
        why["yaw"] = 'yaw_mode = "rate": the yaw-rate loop follows psi_rate'
    if not axes & {"X", "Y"}:
        why["position"] = "the reference sets neither X nor Y"
    return why


def _checked(scenario: str, loops: Sequence[str], sweep: str | Path | None, percentile: float | None,
             duration: float | None) -> tuple[Scenario, CascadedPID, SweepSource | None]:  # fmt: skip
    """The scenario, its controller and the sweep's source, each checked (TuneError naming the problem)."""
    if percentile is not None and not (isinstance(percentile, (int, float)) and 0 < percentile <= 100):
        raise TuneError(f"percentile: must lie in (0, 100], got {percentile!r}")
    try:
        base = load_scenario(scenario)
    except ScenarioError as exc:
        raise TuneError(str(exc)) from None
    controller = base.controller()
    if not isinstance(controller, CascadedPID):
        raise TuneError(f"{base.origin}: the controller is not the cascaded PID (type = \"pid\"); only its loops are tuned")
    names = PIDGains.loop_names()
    if not loops:
        raise TuneError(f"loops: name at least one loop ({', '.join(names)})")
    for loop in loops:
        if loop not in names:
            raise TuneError(f"loops: no loop {loop!r}{did_you_mean(loop, names)}; the loops are {', '.join(names)}")
    if len(set(loops)) != len(loops):
        raise TuneError(f"loops: a loop is named twice ({', '.join(loops)})")
    unused = _unused(controller.gains, base)
    for loop in loops:
        if loop in unused:
            raise TuneError(f"loops: {loop}: {base.name} does not fly it ({unused[loop]})")
    if duration is not None and not (isinstance(duration, (int, float)) and 0 < duration):
        raise TuneError(f"duration: must be a positive number of seconds, got {duration!r}")
    source = None
    if sweep is not None:
        try:
            source = sweep_source(sweep)
            if source.scenario_text() != scenario_path(scenario).read_text(encoding="utf-8"):
                raise TuneError(
                    f"{source.origin}: its base scenario is {source.document().get('scenario')}, not {scenario}: a "
                    "tuning flies the runs of a sweep of the scenario it tunes"
                )
            spec = source.sweep()
        except SweepError as exc:
            raise TuneError(str(exc)) from None
        tuned = {parameter_name(loop, key) for loop in loops for key in TUNED_KEYS}
        clash = [v.key for v in spec.varied if v.name in tuned]
        if clash:
            raise TuneError(f"{source.origin}: vary.\"{clash[0]}\": the sweep varies a gain the tuning sets")
    return base, controller, source


def tune(
    scenario: str | Path,
    loops: Sequence[str],
    *,
    sweep: str | Path | None = None,
    percentile: float | None = None,
    duration: float | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    generations: int = 12,
    population: int = 8,
    span: float = 10.0,
    seed: int = 0,
) -> TuneResult:
    """Tune the ``kp``, ``ki``, ``kd`` of ``loops`` (those not 0 in the scenario's gains) of a scenario
    flown by the cascaded PID (the module docstring states the cost and the search).

    Parameters
    ----------
    scenario : a shipped scenario's name or a scenario file.
    loops : the loops (:meth:`PIDGains.loop_names`: ``roll``, ``pitch``, ...).
    sweep : a sweep (shipped name or file) whose base is ``scenario``: every candidate flies its runs.
    percentile : with ``sweep``, the percentile of the runs' costs in (0, 100] instead of their mean.
    duration : the flight time (s) instead of the scenario's (a shorter one tunes faster).
    workers, scheduler : the Dask cluster, as :func:`derive.sweep.runner.run_sweep` takes them.
    generations : the search's generations after the first population (``maxiter``).
    population : candidates per generation per tuned number (``popsize``).
    span : each gain within a factor ``span`` of its start value.
    seed : the search's seed.

    Raises
    ------
    TuneError
        An unknown scenario or loop, a controller that is not the PID, a loop with nothing to tune, a
        sweep of another scenario or one that varies a tuned gain, a percentile outside (0, 100].
    """
    from scipy.optimize import differential_evolution

    scenario, loops = str(scenario), tuple(loops)
    base, controller, source = _checked(scenario, loops, sweep, percentile, duration)
    values = {parameter_name(loop, key): float(getattr(getattr(controller.gains, loop), key))
              for loop in loops for key in TUNED_KEYS}  # fmt: skip
    start = {name: value for name, value in values.items() if value > 0}
    if not start:
        raise TuneError(f"loops: {', '.join(loops)} have no gain above 0 to tune (kp, ki and kd are all 0)")
    path = scenario if scenario in SCENARIOS else str(Path(scenario).resolve())
    spec = TuneSpec(path, float(duration or base.duration), loops, tuple(start),
                    source, None if source is None else source.hash())  # fmt: skip
    x0 = np.log(np.array(list(start.values())))
    bounds = [(x - math.log(span), x + math.log(span)) for x in x0]
    began = time.perf_counter()
    flown = 0

    def aggregate(costs: np.ndarray) -> np.ndarray:
        if percentile is None:
            return costs.mean(axis=1)
        return np.percentile(costs, percentile, axis=1)

    with dask_client(scheduler, workers or usable_cores()) as client:
        chunks = max(1, len(client.scheduler_info()["workers"]))  # one task per worker and generation

        def costs_of(candidates: np.ndarray) -> np.ndarray:
            nonlocal flown
            parts = [p for p in np.array_split(candidates, min(chunks, len(candidates))) if len(p)]
            futures = [client.submit(candidate_costs, spec, part, pure=False) for part in parts]
            flown += len(candidates)
            return aggregate(np.concatenate(client.gather(futures)))

        def objective(x: np.ndarray) -> np.ndarray:  # x: (P, S), the population's log gains
            cost = costs_of(np.exp(np.asarray(x).T))
            return np.where(np.isfinite(cost), cost, _FAILED)

        found = differential_evolution(
            objective, bounds, maxiter=generations, popsize=population, seed=seed, x0=x0, polish=False,
            vectorized=True, updating="deferred", tol=0.0,
        )  # fmt: skip
        best = np.exp(found.x)
        before, after = costs_of(np.vstack([np.exp(x0), best]))
    tuned = dict(zip(start, best.tolist()))
    gains = controller.gains
    for name, value in tuned.items():
        gains = with_parameter(gains, name, value)
    return TuneResult(base.name, path, loops, start, tuned, gains, float(before), float(after), int(found.nit), flown,
                      1 if source is None else source.runs, spec.duration, time.perf_counter() - began)  # fmt: skip


def fragment(result: TuneResult) -> str:
    """The tuned gains as a scenario fragment: a ``[controller.gains]`` table with each tuned loop's
    ``kp``, ``ki``, ``kd`` (full precision), to merge into the scenario's ``[controller]``."""
    header = (
        f"# quadcopter-derive tune {result.scenario} --loops {','.join(result.loops)}: the cost "
        f"(Q e^2 + R u^2, Q = {COST_Q:g}, R = {COST_R:g}) over {result.runs} run(s) of {result.duration:g} s, "
        f"{result.before:.6g} before, {result.after:.6g} after"
    )
    lines = [header, "[controller.gains]"]
    for loop in result.loops:
        keys = ", ".join(f"{key} = {getattr(getattr(result.gains, loop), key)!r}" for key in TUNED_KEYS)
        lines.append(f"{loop} = {{ {keys} }}")
    return "\n".join(lines) + "\n"


def write_fragment(result: TuneResult, out: Path) -> Path:
    """``out/<scenario>_tuned.toml``: :func:`fragment`, written atomically."""
    return write_atomic(Path(out) / f"{result.scenario}_tuned.toml", fragment(result))


# -- the figures -----------------------------------------------------------------------------------------

#: The angle each attitude loop holds (its error is the setpoint minus it); other loops show their error.
MEASURED = {"roll": "phi", "pitch": "theta", "yaw": "psi"}


def figures(result: TuneResult, out: Path) -> list[Path]:
    """``out/<scenario>_tune_<loop>.png`` per tuned loop: the loop's angle (or error) with its setpoint and
    its output against time, with the start gains and the tuned ones (the scenario's one flight of the
    tuning's duration). Drawn as :mod:`derive.sim.plots` draws (Agg, fixed size, no software stamp)."""
    import matplotlib.style
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from derive.sim.plots import _RC, DPI, _png

    spec = TuneSpec(result.path, result.duration, result.loops, tuple(result.start))
    runs = _runs(spec)
    flight, signals = _flights(spec, np.array([list(result.start.values()), list(result.tuned.values())]), runs)
    t = flight.t[:-1]
    written = []
    for loop in result.loops:
        with matplotlib.style.context("default"), matplotlib.rc_context(_RC):
            fig = Figure(figsize=(10.0, 6.5), dpi=DPI)
            FigureCanvasAgg(fig)
            fig.suptitle(f"{result.scenario}: the {loop} loop before and after tuning "
                         f"(cost {result.before:.4g} -> {result.after:.4g})")  # fmt: skip
            top, bottom = fig.subplots(2, 1, sharex=True)
            error = signals[f"error_{loop}"]
            for v, (label, style) in enumerate((("before", "tab:gray"), ("after", "tab:blue"))):
                if loop in MEASURED:
                    measured = flight.signals(MEASURED[loop])[:-1, v]
                    if v == 0:
                        top.plot(t, measured + error[:, v], color="k", lw=0.8, ls="--", label="setpoint")
                    top.plot(t, measured, color=style, label=f"{MEASURED[loop]}, {label}")
                else:
                    top.plot(t, error[:, v], color=style, label=f"error, {label}")
                bottom.plot(t, signals[loop][:, v], color=style, label=label)
            top.set_ylabel(f"{MEASURED.get(loop, 'error')}")
            bottom.set_ylabel(f"{loop} output")
            bottom.set_xlabel("t (s)")
            top.legend(loc="upper right")
            bottom.legend(loc="upper right")
            path = Path(out) / f"{result.scenario}_tune_{loop}.png"
            written.append(write_atomic(path, _png(fig)))
    return written


# -- the tuned loop's linearization -------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LoopLinearization:
    """The discrete closed loop at hover, one control period per step, and the tuned loop's part of it.

    Attributes
    ----------
    names : the closed loop's state: the plant's states, then the controller's memory.
    J : (N, N) its Jacobian: ``[[Ad + Bd C_w W, Bd C_z], [U_w W, U_z]]`` (below).
    loop : the entries of the loop's part: its memory and every entry that acts on it, transitively.
    eigenvalues : of ``J`` on those entries. Nothing else acts on them (``J[loop, rest]`` is below the
        threshold), so ``J`` is block triangular and these are eigenvalues of the whole closed loop.
    """

    names: tuple[str, ...]
    J: np.ndarray
    loop: tuple[str, ...]
    eigenvalues: np.ndarray

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.eigenvalues)))


#: Jacobian entries below this are taken as no coupling (central differences leave about 1e-10).
COUPLING = 1e-8


def loop_linearization(scenario: Scenario, gains: PIDGains, loop: str, height: float = 1.0) -> LoopLinearization:
    """The closed loop of ``scenario``'s plant and its cascaded PID at ``gains``, linearized at hover
    ``height`` m up with the reference holding it there (the scenario's axes, at the hover's values).

    The plant: the zero-order-hold pair ``Ad``, ``Bd`` of its linearization over one control period
    (:func:`derive.analysis.linearize`, ``dt = 1 / rate``). The controller: ``z' = U_z z + U_w w``,
    ``command = C_z z + C_w w`` by central differences of its generated step at the hover memory (the
    integrators holding what hover needs, checked to be a fixed point), and ``w = W x`` (the states it
    reads; the outputs through the linearization's ``C``). The loop's part: from its memory entries
    (``I_<loop>``, ...), every entry with a coupling above :data:`COUPLING` into it, transitively.
    """
    from derive.analysis import hover_point, linearize

    model, rate = scenario.model, scenario.control_rate
    controller = CascadedPID(gains, rate)
    plant = scenario.plant()
    controller.reset(plant)
    system, p = controller.system, scenario.params
    x, u = hover_point(model, p)
    x[model.index("Z")] = -height
    lin = linearize(model, x, u, p, dt=1.0 / rate)
    commands = plant.command_index
    hover = dict(zip(model.state_names, x))
    axes = set(scenario.tables.get("reference", {}))
    w = np.zeros(len(system.names("w")))
    W = np.zeros((len(w), model.nx))
    outputs = [q.name for q in model.outputs]
    for i, name in enumerate(system.names("w")):
        if name.startswith("has_"):
            w[i] = float(name[4:] in axes)
        elif name.endswith("_ref"):
            w[i] = hover.get(name[:-4], 0.0)
        elif name in hover:
            w[i], W[i, model.index(name)] = hover[name], 1.0
        else:
            w[i], W[i] = float(plant.h(x[None], u[None])[0, outputs.index(name)]), lin.C[outputs.index(name)]
    z = np.array(controller.z[0])
    memory = system.names("z")
    for i, name in enumerate(memory):
        if name.startswith("started_"):
            z[i] = 1.0
    weight = float(p[model.param_names.index("m")] * p[model.param_names.index("g")])
    z[memory.index("I_altitude")] = weight * (1.0 - float(gains.feed_forward))
    k = controller.k[0]

    def step(zs: np.ndarray, ws: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = len(zs)
        z_next, command = system.module.step(zs.T, ws.T, np.tile(k, (n, 1)).T, np.tile(p, (n, 1)).T)
        return np.column_stack(z_next), np.column_stack(command)

    z_next, command = step(z[None], w[None])
    if not (np.allclose(z_next[0], z, atol=1e-9) and np.allclose(command[0], u[commands], rtol=1e-9)):
        raise TuneError(f"{scenario.name}: the hover of {model.name} is not a fixed point of its PID at these gains")
    nz, nw = len(z), len(w)
    h_z, h_w = 1e-6 * np.maximum(1.0, np.abs(z)), 1e-6 * np.maximum(1.0, np.abs(w))
    zs = np.vstack([z + np.diag(h_z), z - np.diag(h_z), np.tile(z, (2 * nw, 1))])
    ws = np.vstack([np.tile(w, (2 * nz, 1)), w + np.diag(h_w), w - np.diag(h_w)])
    z_out, c_out = step(zs, ws)
    U_z = ((z_out[:nz] - z_out[nz : 2 * nz]) / (2 * h_z[:, None])).T
    C_z = ((c_out[:nz] - c_out[nz : 2 * nz]) / (2 * h_z[:, None])).T
    U_w = ((z_out[2 * nz : 2 * nz + nw] - z_out[2 * nz + nw :]) / (2 * h_w[:, None])).T
    C_w = ((c_out[2 * nz : 2 * nz + nw] - c_out[2 * nz + nw :]) / (2 * h_w[:, None])).T
    Bd = lin.Bd[:, commands]
    J = np.block([[lin.Ad + Bd @ C_w @ W, Bd @ C_z], [U_w @ W, U_z]])
    names = (*model.state_names, *memory)
    part = {names.index(f"{kind}_{loop}") for kind in ("I", "D", "started", "last") if f"{kind}_{loop}" in names}
    todo = list(part)
    while todo:  # every entry that acts on the part
        row = todo.pop()
        for j in np.flatnonzero(np.abs(J[row]) > COUPLING):
            if j not in part:
                part.add(int(j))
                todo.append(int(j))
    index = sorted(part)
    return LoopLinearization(names, J, tuple(names[i] for i in index), np.linalg.eigvals(J[np.ix_(index, index)]))
