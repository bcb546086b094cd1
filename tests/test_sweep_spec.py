"""Sweep files (derive.sweep.spec): the samples, their reproducibility and statistics, the batches
runs are flown in, the per-vehicle gains of the cascaded PID, and every bad sweep's message.

Statistical bounds: the moments of 20,000 draws are checked against the distribution's at 5 standard
errors (the standard error of a sample mean sigma / sqrt(N); of a sample variance
sqrt((mu4 - sigma^4) / N), mu4 the fourth central moment: 3 sigma^4 for a normal, (b - a)^4 / 80 for a
uniform), and a Kolmogorov-Smirnov test against scipy.stats at p > 1e-3. The seeds are fixed, so
nothing flakes; a correct sampler passes a 5-sigma bound with probability 1 - 6e-7.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from derive.controllers.gains import TUTORIAL_GAINS, Loop, with_parameter
from derive.sim.cascaded_pid import CascadedPID
from derive.sim.engines import simulate
from derive.sim.noise import child_seed
from derive.sim.scenario import load_scenario
from derive.sweep.spec import SWEEPS, SweepError, key_id, load_sweep, parse_sweep

N = 20_000

BASE = 'scenario = "tutorial_closed_loop"\n'


def sweep(text: str, folder=None, base: str = BASE):
    """The sweep of ``base`` + ``text``, named sweep.toml in its errors."""
    kwargs = {} if folder is None else {"folder": folder}
    return parse_sweep(tomllib.loads(base + text), "sweep.toml", "sweep", **kwargs)


SPREAD = """runs = 40
seed = 3
[vary."overrides.m"]
distribution = "uniform"
relative = 0.1
[vary."initial.Z"]
distribution = "normal"
mean = -1.0
sigma = 0.2
[vary."controller.gains.altitude.kp"]
distribution = "lognormal"
sigma_log = 0.3
"""


# -- reproducibility ------------------------------------------------------------------------------


def test_a_chunk_drawn_alone_equals_the_same_rows_of_the_whole_set():
    whole = sweep(SPREAD).samples()
    chunk = sweep(SPREAD).samples(10, 20)  # another Sweep object: nothing carried over
    assert chunk.dtype.names == ("run", "overrides.m", "initial.Z", "controller.gains.altitude.kp")
    assert np.array_equal(chunk, whole[10:20])
    assert np.array_equal(sweep(SPREAD).samples(17, 18), whole[17:18])
    assert list(whole["run"]) == list(range(40))


def test_the_same_file_and_seed_give_the_same_table_and_another_seed_another():
    first, again = sweep(SPREAD).samples(), sweep(SPREAD).samples()
    assert np.array_equal(first, again)
    other = sweep(SPREAD.replace("seed = 3", "seed = 4")).samples()
    for key in first.dtype.names[1:]:
        assert not np.any(first[key] == other[key]), key


def test_each_draw_is_the_documented_child_seed_of_its_run_and_key():
    """Run r's coordinate of key k: SeedSequence(seed) -> child r -> child key_id(k), one uniform
    number; the value its quantile (here a uniform's: low + (high - low) u)."""
    s = sweep('runs = 5\nseed = 11\n[vary."initial.X"]\ndistribution = "uniform"\nlow = 2.0\nhigh = 5.0\n')
    root = np.random.SeedSequence(11)
    u = [np.random.default_rng(child_seed(child_seed(root, r), key_id("initial.X"))).random() for r in range(5)]
    assert np.array_equal(s.samples()["initial.X"], 2.0 + 3.0 * np.array(u))


def test_adding_a_varied_key_changes_no_other_keys_draws():
    one = sweep('runs = 30\n[vary."initial.X"]\ndistribution = "normal"\nsigma = 1.0\n').samples()
    two = sweep('runs = 30\n[vary."initial.Y"]\ndistribution = "uniform"\nlow = 0\nhigh = 1\n'
                '[vary."initial.X"]\ndistribution = "normal"\nsigma = 1.0\n').samples()  # fmt: skip
    assert np.array_equal(one["initial.X"], two["initial.X"])


# -- distributions --------------------------------------------------------------------------------


def _moments_within_bounds(values: np.ndarray, mean: float, variance: float, mu4: float) -> None:
    n = len(values)
    assert abs(values.mean() - mean) < 5 * math.sqrt(variance / n)
    assert abs(values.var(ddof=1) - variance) < 5 * math.sqrt((mu4 - variance**2) / n)


@pytest.fixture(scope="module")
def many():
    """20,000 runs of a normal, a uniform and a lognormal key (states: no plausible range to respect)."""
    return sweep(f"""runs = {N}
seed = 5
[vary."initial.X"]
distribution = "normal"
mean = 2.0
sigma = 0.5
[vary."initial.Y"]
distribution = "uniform"
low = -1.0
high = 3.0
[vary."initial.psi"]
distribution = "lognormal"
median = 0.2
sigma_log = 0.4
""").samples()


def test_normal_draws_have_the_normal_moments(many):
    x = many["initial.X"]
    _moments_within_bounds(x, 2.0, 0.25, 3 * 0.25**2)
    assert stats.kstest(x, stats.norm(2.0, 0.5).cdf).pvalue > 1e-3


def test_uniform_draws_have_the_uniform_moments_and_stay_in_range(many):
    y = many["initial.Y"]
    _moments_within_bounds(y, 1.0, 4.0**2 / 12, 4.0**4 / 80)
    assert -1.0 <= y.min() and y.max() <= 3.0
    assert stats.kstest(y, stats.uniform(-1.0, 4.0).cdf).pvalue > 1e-3


def test_lognormal_draws_have_normal_logarithms_and_the_lognormal_mean(many):
    psi = many["initial.psi"]
    _moments_within_bounds(np.log(psi), math.log(0.2), 0.16, 3 * 0.16**2)
    # E[X] = median exp(s^2 / 2), Var[X] = (exp(s^2) - 1) exp(2 mu + s^2)
    mean, variance = 0.2 * math.exp(0.08), (math.exp(0.16) - 1) * 0.04 * math.exp(0.16)
    assert abs(psi.mean() - mean) < 5 * math.sqrt(variance / N)
    assert stats.kstest(psi, stats.lognorm(0.4, scale=0.2).cdf).pvalue > 1e-3


def test_relative_spreads_are_in_proportion_to_the_base_value():
    s = sweep("""runs = 2000
[vary."overrides.m"]
distribution = "uniform"
relative = 0.05
shift = -0.05
[vary."overrides.Ixx"]
distribution = "normal"
relative = 0.1
[vary."overrides.Izz"]
distribution = "lognormal"
relative = 0.2
""")
    m, ixx, izz = (s.scenario.params[s.scenario.model.param_names.index(k)] for k in ("m", "Ixx", "Izz"))
    spread = {v.name: (v.distribution, v.location, v.spread) for v in s.varied}
    assert spread["m"] == ("uniform", pytest.approx(0.90 * m), pytest.approx(1.00 * m))
    assert spread["Ixx"] == ("normal", ixx, pytest.approx(0.1 * ixx))
    assert spread["Izz"] == ("lognormal", izz, 0.2)
    rows = s.samples()
    assert 0.90 * m <= rows["overrides.m"].min() < 0.901 * m and 0.999 * m < rows["overrides.m"].max() <= m


# -- the other samplings --------------------------------------------------------------------------

UNIT_CUBE = """[vary."initial.X"]
distribution = "uniform"
low = 0.0
high = 1.0
[vary."initial.Y"]
distribution = "uniform"
low = 0.0
high = 1.0
[vary."initial.psi"]
distribution = "uniform"
low = 0.0
high = 1.0
"""


def _cube(rows) -> np.ndarray:
    return np.column_stack([rows[k] for k in ("initial.X", "initial.Y", "initial.psi")])


def test_a_latin_hypercube_hits_each_stratum_once_per_dimension():
    s = sweep('runs = 500\nseed = 9\nsampling = "latin"\n' + UNIT_CUBE)
    u = _cube(s.samples())
    for j in range(3):
        assert sorted(np.floor(u[:, j] * 500).astype(int)) == list(range(500)), j
    assert np.array_equal(s.samples(100, 200), s.samples()[100:200])  # a chunk slices the whole set
    fewer = sweep('runs = 250\nseed = 9\nsampling = "latin"\n' + UNIT_CUBE).samples()
    assert not np.allclose(_cube(fewer), u[:250])  # another size is another sample set


def test_sobol_points_are_balanced():
    """Scrambled Sobol' points of 2^8 runs: each coordinate puts one point in each of the 256 strata,
    and the first two coordinates form a (0, 8, 2)-net: one point in every box 2^-a x 2^-(8-a)."""
    u = _cube(sweep('runs = 256\nseed = 2\nsampling = "sobol"\n' + UNIT_CUBE).samples())
    for j in range(3):
        assert sorted(np.floor(u[:, j] * 256).astype(int)) == list(range(256)), j
    for a in range(9):
        boxes = np.floor(u[:, 0] * 2**a).astype(int) * 2 ** (8 - a) + np.floor(u[:, 1] * 2 ** (8 - a)).astype(int)
        assert sorted(boxes) == list(range(256)), a


def test_a_grid_is_every_combination_at_the_cells_centers():
    s = sweep("""runs = 12
sampling = "grid"
[vary."initial.X"]
distribution = "uniform"
low = 0.0
high = 3.0
points = 3
[vary."initial.Y"]
distribution = "normal"
mean = 1.0
sigma = 2.0
points = 4
""")
    rows = s.samples()
    normal = 1.0 + 2.0 * stats.norm.ppf([0.125, 0.375, 0.625, 0.875])
    expected = [(x, y) for x in (0.5, 1.5, 2.5) for y in normal]  # the first key varies slowest
    assert np.allclose(np.column_stack([rows["initial.X"], rows["initial.Y"]]), expected, rtol=1e-12)
    assert np.array_equal(s.samples(5, 9), rows[5:9])


# -- batches --------------------------------------------------------------------------------------


def test_a_batch_carries_each_runs_parameters_state_and_gains():
    s = sweep(SPREAD)
    rows = s.samples(4, 9)
    batch = s.scenario_for(rows)
    model = s.scenario.model
    assert list(batch.runs) == [4, 5, 6, 7, 8] and batch.params.shape == (5, model.npar)
    assert np.array_equal(batch.params[:, model.param_names.index("m")], rows["overrides.m"])
    others = [i for i, name in enumerate(model.param_names) if name != "m"]
    assert np.array_equal(batch.params[:, others], np.tile(s.scenario.params[others], (5, 1)))
    assert np.array_equal(batch.x0[:, model.index("Z")], rows["initial.Z"])
    assert np.array_equal(batch.gains["kp_altitude"], rows["controller.gains.altitude.kp"])
    base = TUTORIAL_GAINS.altitude.kp  # the lognormal's median defaults to the base value
    assert s.varied[2].location == base
    controller, plant = batch.controller(), batch.plant()
    controller.reset(plant)
    assert np.array_equal(controller.k[:, controller.system.index("k", "kp_altitude")], rows["controller.gains.altitude.kp"])
    assert np.all(controller.k[:, controller.system.index("k", "ki_altitude")] == TUTORIAL_GAINS.altitude.ki)


SMALL_SCENARIO = """model = "table6_x"
airframe = "os4"
duration = 3.0
[rates]
plant = 1000
control = 500
record = 50
[initial]
Z = -1.0
[controller]
type = "pid"
[reference]
Z = { type = "step", time = 1.0, initial = -1.0, value = -1.5 }
phi = { type = "pulses", plateaus = [[0.5, 1.5, 0.05]] }
"""
SMALL_SWEEP = """scenario = "small.toml"
runs = 6
seed = 8
[vary."overrides.m"]
distribution = "uniform"
relative = 0.1
[vary."overrides.b"]
distribution = "uniform"
relative = 0.05
shift = -0.05
[vary."initial.Z"]
distribution = "normal"
sigma = 0.05
[vary."controller.gains.altitude.kp"]
distribution = "uniform"
relative = 0.2
"""


def test_a_chunk_flown_alone_flies_as_in_the_whole_batch(small):
    """Runs 2..4 as one batch equal the same vehicles of runs 0..5 flown together, bit for bit, and
    so do their metrics (the vehicles do not interact; each varies m, b, Z0 and the altitude kp)."""
    s = sweep(SMALL_SWEEP, small, base="")
    whole_batch = s.scenario_for(s.samples())
    chunk_batch = s.scenario_for(s.samples(2, 5))
    whole, chunk = whole_batch.fly(), chunk_batch.fly()
    assert whole.reason == chunk.reason == "end of the flight at t = 3 s"
    assert np.array_equal(whole.x[:, 2:5], chunk.x) and np.array_equal(whole.u[:, 2:5], chunk.u)
    assert len({tuple(row) for row in whole.x[-1, :, :3]}) == 6  # the runs differ
    metrics_whole, metrics_chunk = whole_batch.metrics(whole), chunk_batch.metrics(chunk)
    for name, values in metrics_chunk.items():
        assert np.array_equal(metrics_whole[name][2:5], values, equal_nan=True), name
    assert metrics_chunk["finished"].all() and np.all(metrics_chunk["Z.rise_time"] > 0)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The folder holding small.toml, a 3 s flight of table6_x on OS4 under the default PID."""
    folder = tmp_path_factory.mktemp("small")
    (folder / "small.toml").write_text(SMALL_SCENARIO, encoding="utf-8")
    return folder


@pytest.mark.parametrize("engine", ["python", "c"])
def test_per_vehicle_gains_fly_as_each_vehicle_alone_with_its_gains(engine, small):
    """CascadedPID(overrides={kp_altitude: (3,)}) against three flights with PIDGains of those values."""
    scenario = load_scenario(small / "small.toml")
    gains, values = scenario.controller().gains, [9.0, 18.0, 27.0]
    plant = replace(scenario, params=np.tile(scenario.params, (3, 1))).plant()
    pid = CascadedPID(gains, scenario.control_rate, overrides={"kp_altitude": values})
    run = {"reference": scenario.reference(), "record_rate": scenario.record_rate, "engine": engine}
    together = simulate(plant, scenario.x0, pid, scenario.duration, **run)
    for i, kp in enumerate(values):
        own = CascadedPID(replace(gains, altitude=replace(gains.altitude, kp=kp)), scenario.control_rate)
        alone = simulate(scenario.plant(), scenario.x0, own, scenario.duration, **run)
        assert np.array_equal(together.x[:, i], alone.x[:, 0]), (engine, kp)
    assert len({together.x[-1, i, 2] for i in range(3)}) == 3  # the gains made a difference


def test_per_vehicle_gains_are_checked():
    with pytest.raises(ValueError, match=r"overrides: \"kp_altitud\" is not a number of the gains \(did you mean \"kp_altitude\"\?\)"):
        CascadedPID(TUTORIAL_GAINS, overrides={"kp_altitud": [1.0]})
    with pytest.raises(ValueError, match=r"overrides\['kd_roll'\]: Loop: kd must not be negative, got -0.1"):
        CascadedPID(TUTORIAL_GAINS, overrides={"kd_roll": [0.1, -0.1]})
    with pytest.raises(ValueError, match=r"overrides\['max_tilt'\]: PIDGains: max_tilt must lie in \(0, pi/2\)"):
        CascadedPID(TUTORIAL_GAINS, overrides={"max_tilt": 2.0})
    scenario = load_scenario("tutorial_closed_loop")
    pid = CascadedPID(TUTORIAL_GAINS, overrides={"kp_altitude": [1.0, 2.0]})
    with pytest.raises(ValueError, match=r"overrides\['kp_altitude'\]: 2 values for a plant of 1 vehicles"):
        pid.reset(scenario.plant())
    assert with_parameter(TUTORIAL_GAINS, "limit_roll", 0.5).roll == replace(TUTORIAL_GAINS.roll, limit=0.5)
    assert Loop().kp == 0.0


def test_a_chunk_of_a_noisy_scenario_flies_its_runs_own_noise():
    """Sensor noise and Dryden turbulence are keyed by each run's global index: runs 2..3 flown alone
    read the same noise, fly the same wind and end in the same states as in the batch of runs 0..3,
    bit for bit, and runs 0..1 (the same places in their batch) read other noise."""
    s = sweep('runs = 4\n[vary."overrides.m"]\ndistribution = "uniform"\nrelative = 0.05\n',
              base='scenario = "gust_rejection"\n')  # fmt: skip
    whole = s.scenario_for(s.samples(0, 4)).fly()
    chunk = s.scenario_for(s.samples(2, 4)).fly()
    assert np.array_equal(chunk.t, whole.t)
    for field in ("x", "u", "y"):
        assert np.array_equal(getattr(chunk, field), getattr(whole, field)[:, 2:]), field
    first = s.scenario_for(s.samples(0, 2)).fly()
    assert not np.array_equal(first.y[:, 0], chunk.y[:, 0])


GUSTY_SCENARIO = """model = "rigid_x_real"
airframe = "os4"
duration = 1.5
[rates]
plant = 1000
control = 500
record = 100
[initial]
Z = -5.0
rotors = "hover"
[controller]
type = "pid"
[reference]
X = 0.0
Y = 0.0
Z = -5.0
psi = 0.0
[[wind]]
type = "gust"
start = {start!r}
duration = {duration!r}
amplitude = {amplitude!r}
[[wind]]
type = "constant"
velocity = [0.5, 0.0, 0.0]
"""
GUSTY_SWEEP = """scenario = "gusty.toml"
runs = 3
seed = 4
[vary."wind.0.start"]
distribution = "uniform"
low = 0.1
high = 0.6
[vary."wind.0.duration"]
distribution = "uniform"
relative = 0.3
[vary."wind.0.amplitude.east"]
distribution = "normal"
relative = 0.25
"""


def test_each_run_flies_the_gust_of_its_own_numbers(tmp_path):
    """A sweep varying a gust's start, duration and east amplitude: vehicle j of the batch flies, bit
    for bit, the scenario whose [[wind]] gust has run j's numbers written in (loaded and flown alone:
    the scalar gust of the scenario loader, the other profile of the list as it was)."""
    (tmp_path / "gusty.toml").write_text(GUSTY_SCENARIO.format(start=0.2, duration=0.5, amplitude=[0.0, 4.0, 0.0]))
    s = sweep(GUSTY_SWEEP, tmp_path, base="")
    assert [(v.name, v.base) for v in s.varied] == [("0.start", 0.2), ("0.duration", 0.5), ("0.amplitude.east", 4.0)]
    rows = s.samples()
    batch = s.scenario_for(rows)
    together = batch.fly()
    for j in range(3):
        text = GUSTY_SCENARIO.format(start=float(rows["wind.0.start"][j]), duration=float(rows["wind.0.duration"][j]),
                                     amplitude=[0.0, float(rows["wind.0.amplitude.east"][j]), 0.0])  # fmt: skip
        (tmp_path / f"alone{j}.toml").write_text(text)
        alone = load_scenario(tmp_path / f"alone{j}.toml").run(progress=False)
        assert np.array_equal(together.x[:, j], alone.x[:, 0]), j
    assert len({together.x[-1, j, 1] for j in range(3)}) == 3  # the gusts pushed each its own way
    bad = GUSTY_SWEEP.replace('relative = 0.3', 'low = -1.0\nhigh = -0.5')
    with pytest.raises(SweepError, match=r"run 0: wind.0.duration = -0.\d+: a gust's duration must be > 0 s"):
        sweep(bad, tmp_path, base="")


@pytest.mark.parametrize("key, message", [
    ("wind.start", ("the base scenario's wind is a list of 2 profiles ([[wind]]): name one by its place, wind.<i>.<field> "
                   "with i from 0 to 1 (e.g. wind.0.start)")),
    ("wind.1.start", 'wind[1] is of type "constant"; only a gust\'s numbers vary (type = "gust")'),
    ("wind.0.amplitude", ('a gust has no number amplitude (did you mean "amplitude.east"?); its numbers are start, '
                         "duration, amplitude.north, amplitude.east, amplitude.down")),
])  # fmt: skip
def test_a_bad_gust_key_says_what_is_wrong(tmp_path, key, message):
    (tmp_path / "gusty.toml").write_text(GUSTY_SCENARIO.format(start=0.2, duration=0.5, amplitude=[0.0, 4.0, 0.0]))
    text = f'scenario = "gusty.toml"\nruns = 2\n[vary."{key}"]\ndistribution = "uniform"\nlow = 1.0\nhigh = 2.0\n'
    with pytest.raises(SweepError) as info:
        sweep(text, tmp_path, base="")
    assert str(info.value) == f'sweep.toml: vary."{key}": {message}'


def test_euler_angles_vary_the_attitude_of_a_quaternion_model():
    s = sweep('runs = 3\n[vary."initial.phi"]\ndistribution = "uniform"\nlow = 0.1\nhigh = 0.2\n',
              base='scenario = "lqr_hover"\n')  # fmt: skip
    assert s.varied[0].base == 0.3  # lqr_hover's initial phi
    rows = s.samples()
    x0 = s.scenario_for(rows).x0
    model = s.scenario.model
    q = x0[:, [model.index(c) for c in ("qw", "qx", "qy", "qz")]]
    half = rows["initial.phi"] / 2
    assert np.allclose(q, np.column_stack([np.cos(half), np.sin(half), 0 * half, 0 * half]), rtol=0, atol=1e-15)


def test_the_shipped_sweep_is_the_documented_spread():
    assert "tutorial_mass_spread" in SWEEPS
    s = load_sweep("tutorial_mass_spread")
    assert (s.runs, s.sampling, s.scenario.name) == (1000, "random", "tutorial_closed_loop")
    spread = {v.name: [v.distribution, v.location / v.base, v.spread / v.base] for v in s.varied}
    ten = ["uniform", pytest.approx(0.9, rel=1e-15), pytest.approx(1.1, rel=1e-15)]
    assert spread == {"m": ten, "Ixx": ten, "Iyy": ten, "Izz": ten,
                      "b": ["uniform", pytest.approx(0.9, rel=1e-15), pytest.approx(1.0, rel=1e-15)]}  # fmt: skip


def test_the_shipped_gust_sweep_is_the_documented_spread():
    """gust_robustness: gust_rejection's gust (start 2 s, 2 s long, 8 m/s east) with its start in 1-5 s,
    its length and east peak +-50 %, a north peak of sigma 2 m/s, on a 1000-run Latin hypercube whose
    gusts all end before the flight's 10 s."""
    s = load_sweep("gust_robustness")
    assert (s.runs, s.sampling, s.scenario.name, s.scenario.duration) == (1000, "latin", "gust_rejection", 10.0)
    assert {v.name: (v.distribution, v.base, v.location, v.spread) for v in s.varied} == {
        "0.start": ("uniform", 2.0, 1.0, 5.0), "0.duration": ("uniform", 2.0, 1.0, 3.0),
        "0.amplitude.east": ("uniform", 8.0, 4.0, 12.0), "0.amplitude.north": ("normal", 0.0, 0.0, 2.0),
    }  # fmt: skip
    rows = s.samples()
    assert np.all(rows["wind.0.start"] + rows["wind.0.duration"] < s.scenario.duration)
    quarters = np.floor((rows["wind.0.amplitude.east"] - 4.0) / 2.0)  # a Latin hypercube: each quarter 250 runs
    assert np.bincount(quarters.astype(int)).tolist() == [250, 250, 250, 250]


# -- bad sweeps -----------------------------------------------------------------------------------

UNIFORM = 'distribution = "uniform"\nrelative = 0.1\n'

BAD = [
    ("unknown top-level key", 'runs = 4\nrun = 5\n[vary."overrides.m"]\n' + UNIFORM,
     'sweep.toml: run: unknown key (did you mean "runs"?); a sweep takes description, scenario, runs, seed, sampling, vary'),
    ("no runs", '[vary."overrides.m"]\n' + UNIFORM, "sweep.toml: missing key 'runs'"),
    ("zero runs", 'runs = 0\n[vary."overrides.m"]\n' + UNIFORM, "sweep.toml: runs must be a positive integer, got 0"),
    ("negative seed", 'runs = 2\nseed = -1\n[vary."overrides.m"]\n' + UNIFORM,
     "sweep.toml: seed must be a non-negative integer, got -1"),
    ("unknown sampling", 'runs = 2\nsampling = "lattin"\n[vary."overrides.m"]\n' + UNIFORM,
     'sweep.toml: sampling: unknown method "lattin" (did you mean "latin"?); choose one of random, latin, sobol, grid'),
    ("sobol not a power of 2", 'runs = 1000\nsampling = "sobol"\n[vary."overrides.m"]\n' + UNIFORM,
     ("sweep.toml: runs: sampling = \"sobol\" needs a power of 2 (the balance of Sobol' points holds for 2^m of them); "
      "1000 is not, 1024 is next")),
    ("nothing varies", "runs = 2\nvary = {}\n", 'sweep.toml: vary must be a table of varied keys, like [vary."overrides.m"], got {}'),
    ("misspelt parameter", 'runs = 2\n[vary."overrides.mass"]\n' + UNIFORM,
     ('sweep.toml: vary."overrides.mass": table6_x has no parameter mass (did you mean "m", the mass?) '
      "(its parameters are m, l, Ixx, Iyy, Izz, Jr, b, d, Ax, Ay, Az, g)")),
    ("unknown state", 'runs = 2\n[vary."initial.Zdot"]\n' + UNIFORM,
     ('sweep.toml: vary."initial.Zdot": table6_x has no state Zdot (did you mean "Z_dot"?) (its states are X, Y, Z, '
      "phi, theta, psi, X_dot, Y_dot, Z_dot, phi_dot, theta_dot, psi_dot)")),
    ("rotors", 'runs = 2\n[vary."initial.rotors"]\n' + UNIFORM,
     'sweep.toml: vary."initial.rotors": rotors is "hover" or not, not a number; vary the rotor states (the model has none)'),
    ("a table a batch cannot vary", 'runs = 2\n[vary."reference.Z.value"]\n' + UNIFORM,
     ('sweep.toml: vary."reference.Z.value": only overrides.<parameter>, initial.<state>, controller.gains.<loop>.<key> '
      "and a gust's wind.<i>.<field> vary per run (a batch flies one reference and set of sensors, at one rate and "
      "duration)")),
    ("a wind the base has not", 'runs = 2\n[vary."wind.0.start"]\n' + UNIFORM,
     'sweep.toml: vary."wind.0.start": the base scenario has no [wind]; only a gust of its own wind varies'),
    ("misspelt loop", 'runs = 2\n[vary."controller.gains.altitud.kp"]\n' + UNIFORM,
     ('sweep.toml: vary."controller.gains.altitud.kp": no loop altitud (did you mean "altitude"?); the loops are '
      "altitude, roll, pitch, roll_rate, pitch_rate, yaw, yaw_rate, position")),
    ("misspelt loop key", 'runs = 2\n[vary."controller.gains.altitude.kpp"]\n' + UNIFORM,
     ('sweep.toml: vary."controller.gains.altitude.kpp": a loop has no key kpp (did you mean "kp"?); its keys are '
      "kp, ki, kd, integral_limit, limit, derivative_filter")),
    ("a whole loop", 'runs = 2\n[vary."controller.gains.roll"]\n' + UNIFORM,
     'sweep.toml: vary."controller.gains.roll": roll is a loop; vary one of its keys, e.g. controller.gains.roll.kp'),
    ("a mode", 'runs = 2\n[vary."controller.gains.yaw_mode"]\n' + UNIFORM,
     'sweep.toml: vary."controller.gains.yaw_mode": yaw_mode is a mode or a switch, not a number; only numbers vary'),
    ("no distribution", 'runs = 2\n[vary."overrides.m"]\nrelative = 0.1\n',
     'sweep.toml: vary."overrides.m": missing key distribution (normal, uniform, lognormal)'),
    ("unknown distribution", 'runs = 2\n[vary."overrides.m"]\ndistribution = "gauss"\nrelative = 0.1\n',
     'sweep.toml: vary."overrides.m".distribution: unknown distribution "gauss"; choose one of normal, uniform, lognormal'),
    ("another distribution's key", 'runs = 2\n[vary."overrides.m"]\ndistribution = "normal"\nlow = 0.1\n',
     ('sweep.toml: vary."overrides.m": unknown key low for a normal distribution; its keys are distribution, mean, '
      "sigma, relative, shift, points")),
    ("both spreads", 'runs = 2\n[vary."overrides.m"]\ndistribution = "normal"\nsigma = 0.01\nrelative = 0.1\n',
     'sweep.toml: vary."overrides.m": give mean and sigma, or relative (and shift), not both (sigma and relative)'),
    ("shift alone", 'runs = 2\n[vary."overrides.m"]\ndistribution = "normal"\nshift = 0.1\n',
     'sweep.toml: vary."overrides.m": shift moves a relative spread; give relative too'),
    ("relative to zero", 'runs = 2\n[vary."initial.X"]\n' + UNIFORM,
     ('sweep.toml: vary."initial.X": relative: the base value of X is 0, so a spread in proportion to it is none; '
      "give low and high")),
    ("a negative sigma", 'runs = 2\n[vary."overrides.m"]\ndistribution = "normal"\nsigma = -0.1\n',
     'sweep.toml: vary."overrides.m": sigma must be positive, got -0.1'),
    ("a uniform without high", 'runs = 2\n[vary."initial.X"]\ndistribution = "uniform"\nlow = 0.1\n',
     'sweep.toml: vary."initial.X": a uniform distribution needs low and high (or relative); high is missing'),
    ("low above high", 'runs = 2\n[vary."initial.X"]\ndistribution = "uniform"\nlow = 0.3\nhigh = 0.1\n',
     'sweep.toml: vary."initial.X": low 0.3 must be below high 0.1'),
    ("a lognormal about zero", 'runs = 2\n[vary."initial.X"]\ndistribution = "lognormal"\nsigma_log = 0.1\n',
     'sweep.toml: vary."initial.X": a lognormal\'s median must be positive, got 0'),
    ("a number that is text", 'runs = 2\n[vary."overrides.m"]\ndistribution = "normal"\nsigma = "0.1"\n',
     'sweep.toml: vary."overrides.m": sigma must be a finite number, got "0.1"'),
    ("points without a grid", 'runs = 2\n[vary."overrides.m"]\n' + UNIFORM + "points = 2\n",
     'sweep.toml: vary."overrides.m": points applies to sampling = "grid" only (this sweep samples random)'),
    ("a grid without points", 'runs = 2\nsampling = "grid"\n[vary."overrides.m"]\n' + UNIFORM,
     'sweep.toml: vary."overrides.m": sampling = "grid" needs points (how many values this key takes)'),
    ("a grid of another size", 'runs = 5\nsampling = "grid"\n[vary."overrides.m"]\n' + UNIFORM + "points = 2\n"
     '[vary."overrides.l"]\n' + UNIFORM + "points = 3\n",
     "sweep.toml: runs = 5, but the grid has 2 x 3 = 6 points; set runs = 6"),
    ("a run outside the plausible range", 'runs = 2\n[vary."overrides.m"]\ndistribution = "uniform"\nlow = -1\nhigh = -0.5\n',
     "sweep.toml: run 0: overrides.m: must be positive, got -0."),
    ("a misnamed parameter", 'runs = 2\n[vary."overrides.thrust_coefficient"]\n' + UNIFORM,
     ('sweep.toml: vary."overrides.thrust_coefficient": table6_x has no parameter thrust_coefficient (did you mean '
      '"b", the thrust coefficient?)')),
    ("a run with a negative gain", 'runs = 2\n[vary."controller.gains.roll.kd"]\ndistribution = "normal"\nmean = -1\nsigma = 0.1\n',
     "sweep.toml: run 0: controller.gains.roll.kd = -"),
]


@pytest.mark.parametrize("text, message", [(t, m) for _, t, m in BAD], ids=[name for name, _, _ in BAD])
def test_each_bad_sweep_says_what_is_wrong(text, message):
    with pytest.raises(SweepError) as info:
        sweep(text)
    assert str(info.value).startswith(message), str(info.value)


def test_a_bad_base_scenario_is_named(tmp_path):
    with pytest.raises(SweepError, match=r'^sweep.toml: scenario: tutorial_closed: no such file, and no shipped '
                                         r'scenario of that name \(did you mean "tutorial_closed_loop"\?\)'):  # fmt: skip
        sweep('runs = 2\n[vary."overrides.m"]\n' + UNIFORM, tmp_path, base='scenario = "tutorial_closed"\n')
    (tmp_path / "bad.toml").write_text('model = "table6_x"\n', encoding="utf-8")
    with pytest.raises(SweepError, match=r"^sweep.toml: scenario: .*bad.toml: missing key 'duration'"):
        sweep('runs = 2\n[vary."overrides.m"]\n' + UNIFORM, tmp_path, base='scenario = "bad.toml"\n')
    with pytest.raises(SweepError, match=r'^sweep.toml: vary."controller.gains.altitude.kp": the base scenario\'s '
                                         r'controller is "open_loop"; only type = "pid" has gains'):  # fmt: skip
        sweep('runs = 2\n[vary."controller.gains.altitude.kp"]\n' + UNIFORM, base='scenario = "tutorial_roll"\n')


def test_a_missing_sweep_file_is_named(tmp_path):
    with pytest.raises(SweepError, match=r"nothing.toml: no such file, and no shipped sweep of that name \(the shipped "
                                         r"ones are gust_robustness, tutorial_mass_spread\)"):  # fmt: skip
        load_sweep(tmp_path / "nothing.toml")
    with pytest.raises(SweepError, match=r'^tutorial_mass: no such file, and no shipped sweep of that name \(did you '
                                         r'mean "tutorial_mass_spread"\?\)'):  # fmt: skip
        load_sweep("tutorial_mass")
    (tmp_path / "broken.toml").write_text("runs = \n", encoding="utf-8")
    with pytest.raises(SweepError, match=r"broken.toml: invalid TOML"):
        load_sweep(tmp_path / "broken.toml")


def test_rows_outside_the_sweep_are_refused():
    s = sweep(SPREAD)
    with pytest.raises(SweepError, match=r"sweep.toml: runs \[30, 41\) are not within the sweep's \[0, 40\)"):
        s.samples(30, 41)
    with pytest.raises(SweepError, match=r"sweep.toml: rows: no column initial.Z; pass rows of Sweep.samples\(\)"):
        s.scenario_for(s.samples()[["run", "overrides.m"]])


def test_a_sweep_of_a_scenario_with_a_rotor_failure_flies_the_failure():
    """The base scenario's [[failures]] act on every run: quad_rotor_failure's rotor 1 stops at 1 s in
    each vehicle of the batch, as in the scenario flown alone (the runs differ only in their mass)."""
    s = sweep('runs = 2\nseed = 1\n[vary."overrides.m"]\ndistribution = "uniform"\nrelative = 0.05\n',
              base='scenario = "quad_rotor_failure"\n')  # fmt: skip
    batch = s.scenario_for(s.samples())
    result = batch.fly()
    t = result.t
    assert np.all(result.u[t >= 1.0, :, 0] == 0.0) and np.all(result.u[t < 1.0, :, 0] > 0.0)
    assert np.all(result.x[-1, :, batch.scenario.model.index("Z")] > -1.0)  # both fall, as alone
