"""The generated float C in bare-metal firmware: the generated plant under the generated cascaded PID,
a closed loop on a Cortex-M4F in QEMU.

examples/firmware/flight.c flies every model (base and real-world, derive.catalog.ALL_MODELS) with
rotor-speed commands (FLOWN: all but the DC-motor models, whose controller reads the battery voltage and
the measured rotor speeds) through an altitude, a yaw and a roll step: the plant's rk4 at 1 kHz, the
controller's step at 500 Hz with its default gains, in float on the QEMU machine mps2-an386 and in double
on the host. The simulator (derive.sim.engines.simulate with derive.sim.cascaded_pid.CascadedPID: the same
generated plant step and controller in double, the same rates, initial state, step references and wind,
ideal sensors) flies the same scenario, and both logs are held to it.

The host's double log is the simulation rounded to the log's micro-units: within half a log unit.

The firmware's float log is within a bound on float round-off (u = 2**-24, the float unit round-off;
dt = 1 ms; N = 4000 steps; T = 4 s). Each term below is doubled: a step rounds a state a few times (the
RK4 increment's addition and its own evaluation, the quaternion's renormalization), and the loop
overshoots a little.

* Each plant step rounds every state, by about u |x|: a disturbance of the rate of x of up to
  u max|x| / dt. The closed loop holds the controlled quantities against it. For an angle a (roll,
  pitch, yaw), the rate loop holds the body rate at kp_a times the angle error (the angle loop's P
  gain, 1/s), so a rate disturbance v leaves an angle error of v / kp_a: u A / (dt kp_a), with A the
  largest angle of the run (they share errors through the rotation). For the altitude, whose PD loop
  acts on the height and the climb-rate state, a disturbance v of dZ/dt leaves kd v / kp (before the
  slow integrator removes it), and one of the climb rate, u max|Z'| / dt, is a force m u max|Z'| / dt
  against kp: u (max|Z| kd + m max|Z'|) / (dt kp) in all. The controller's own roundings, c u of a
  command for a small count c, move an angle by c u (m g l / 4) / (kp_rate kp_a) and the height by
  c u m g / kp, each under a hundredth of the terms above per unit of c: the doubling covers them.
* X and Y have no position feedback (no X or Y reference): their roundings add up, N u max|X| from
  the position and N^2 dt u max|X'| / 2 from the velocity, and a tilt error d_theta (the roll and pitch
  bound) turns the thrust, about m g, sideways: g d_theta T^2 / 2 more. This worst case is far looser
  than the controlled quantities'.
* The maxima are the simulation's, over the run; the log holds micro-units rounded to integers: half a
  log unit more.

The real-world models (rotor-speed states with a motor lag, wind inputs, sensor outputs) are also checked
against closed forms of their physics and of the controller's declaration: hover speed, the altitude
step's command at the altitude loop's output limit, the lag's per-step factor, the drift in the wind.
"""

from __future__ import annotations

import functools
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import REQUIRE_TOOLS, require_tool

from derive import catalog, controllers, functions
from derive.airframes import builtin_airframe
from derive.catalog import ALL_MODELS, REAL_WORLD, default_airframe
from derive.sim.cascaded_pid import CascadedPID
from derive.sim.engines import simulate
from derive.sim.loop_layout import controller as generated_controller
from derive.sim.plant import Plant
from derive.sim.references import Pulses, Setpoints, Step
from derive.sim.wind import ConstantWind

#: The models flight.c flies: its controller commands rotor speeds; the DC-motor models' controller reads
#: the battery voltage and the measured rotor speeds, which flight.c does not feed.
FLOWN = tuple(m for m in ALL_MODELS if catalog.build(m).rotor_commands is not None)

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "firmware"
CORTEX_M4F = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]

# flight.c: the plant step, the controller's rate, the flight's length, the log's period and the
# scenario: step indices and values of the references (NED: Z_ref = -altitude).
DT, CONTROL_RATE, STEPS, LOG_EVERY = 1e-3, 500.0, 4000, 50
ALT_STEP_AT, YAW_STEP_AT, ROLL_ON_AT, ROLL_OFF_AT = 500, 1000, 2000, 3000
ALT_START, ALT_END, YAW_STEP, ROLL_STEP = 1.0, 1.5, 0.174532925, 0.174532925
ALT_TOLERANCE = 0.01  # m: the final altitude error the firmware accepts
WIND = (2.0, 0.0, 0.0)  # m/s, world X, Y, Z, constant: WIND_NORTH, WIND_EAST, WIND_DOWN of models with wind
ROTOR_LOG_STEPS = 10  # real-world models: "# rotors" lines from the altitude step on
LOG_ROWS = STEPS // LOG_EVERY + 1  # one row every 50 ms, both ends included
UNIT_ROUNDOFF = 2.0**-24  # float
LOG_UNIT = 1e-6  # the log's micro-units
COLUMNS = ("X", "Y", "Z", "phi", "theta", "psi")  # the log's, after t

HEAP = {"malloc", "free", "calloc", "realloc", "sbrk"}
HEAP |= {f"_{name}" for name in HEAP} | {f"_{name}_r" for name in HEAP}  # newlib's internal names
# Software double: the AEABI helpers (__aeabi_dadd, __aeabi_f2d, __aeabi_i2d, ...) and the libgcc names
# they alias (__adddf3, __extendsfdf2, __fixdfsi, ...).
SOFT_DOUBLE = re.compile(r"__aeabi_d\w*|__aeabi_\w+2d|__\w*df\w*")


def _require_toolchain(qemu: bool = True) -> None:
    """The cross toolchain and newlib; QEMU too unless ``qemu`` is False (a build alone needs none)."""
    tools = [
        ("make", "make"), ("gcc", "gcc"), ("arm-none-eabi-gcc", "gcc-arm-none-eabi"),
        ("arm-none-eabi-nm", "binutils-arm-none-eabi"),
    ]  # fmt: skip
    if qemu:
        tools.append(("qemu-system-arm", "qemu-system-arm"))
    for program, package in tools:
        require_tool(program, package)
    query = ["arm-none-eabi-gcc", *CORTEX_M4F, "-print-file-name=libc.a"]
    libc = subprocess.run(query, capture_output=True, text=True, check=True).stdout.strip()
    if not Path(libc).is_absolute():  # gcc echoes the bare name when it finds no such file
        message = "newlib for arm-none-eabi not found: install the Debian package libnewlib-arm-none-eabi"
        if REQUIRE_TOOLS:
            pytest.fail(message + " (QUADCOPTER_REQUIRE_TOOLS=1: CI must not skip)")
        pytest.skip(message)


def _make(*args: str, cwd: Path = ROOT, check: bool = True) -> subprocess.CompletedProcess:
    """Run make without the variables of a make that may be running this test suite."""
    env = {k: v for k, v in os.environ.items() if k not in {"MAKEFLAGS", "MFLAGS", "MAKELEVEL"}}
    result = subprocess.run(
        ["make", f"-j{os.cpu_count()}", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=120,
        check=False,
    )
    if check:
        assert result.returncode == 0, f"make {' '.join(args)}:\n{result.stdout}\n{result.stderr}"
    return result


def parse_log(stdout: str) -> tuple[np.ndarray, int | None]:
    """(rows of t (s), X, Y, Z (m), phi, theta, psi (rad); the status line's value) of a flight log."""
    rows, status = [], None
    for line in stdout.splitlines():
        if re.fullmatch(r"-?\d+( -?\d+){6}", line):
            rows.append([int(v) for v in line.split()])
        elif match := re.fullmatch(r"# status (\d+)", line):
            status = int(match[1])
    return np.array(rows, dtype=float) * np.array([1e-3] + [LOG_UNIT] * 6), status


def parse_rotors(stdout: str) -> np.ndarray:
    """Rows of step k, rotor states Omega1..4 at the step's start, commands Omega1..4_cmd held over it
    (rad/s): the "# rotors" lines of a real-world model's flight log."""
    rows = [
        line.split()[2:] for line in stdout.splitlines() if re.fullmatch(r"# rotors \d+( -?\d+){8}", line)
    ]
    return np.array(rows, dtype=float) * np.array([1.0] + [LOG_UNIT] * 8)


def parse_wind(stdout: str) -> np.ndarray:
    """The constant wind (m/s, world X, Y, Z) the log header states."""
    match = re.search(r"^# wind (\S+) (\S+) (\S+) m/s", stdout, re.MULTILINE)
    assert match, "no wind in the log header"
    return np.array([float(v) for v in match.groups()])


@pytest.fixture(scope="module")
def build_folder(tmp_path_factory) -> Path:
    """One build folder for the module; make keeps the shared objects and each model's image."""
    return tmp_path_factory.mktemp("firmware")


@pytest.fixture(scope="module")
def build(build_folder) -> Path:
    """The build folder, for tests that run the image (QEMU too)."""
    _require_toolchain()
    return build_folder


@pytest.fixture(scope="module")
def flights(build):
    """Per model: (the QEMU run, the host build's run, the ELF), computed on first use."""
    cache = {}

    def flight(model: str):
        if model not in cache:
            qemu = _make("firmware-run", f"MODEL={model}", f"FIRMWARE_BUILD={build}", check=False)
            _make("-C", str(EXAMPLE), "host", f"MODEL={model}", f"BUILD={build}")
            exe = build / model / "flight_host"
            host = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60, check=False)
            cache[model] = (qemu, host, build / model / "flight.elf")
        return cache[model]

    return flight


@functools.cache
def simulated(model: str, wind: tuple[float, float, float]):
    """flight.c's scenario in the simulator, in double: the generated plant's step at DT, the generated
    cascaded PID at CONTROL_RATE with its default gains (and the plant's command range, as flight.c sets
    it), from hover at ALT_START (the rotor states, where the model has them, at the square roots of the
    weight's allocation) under the step references of flight.c, in a constant ``wind`` where the model
    has wind inputs, with ideal sensors. The result, recorded at every controller sample."""
    built = catalog.build(model)
    p = np.array(builtin_airframe(default_airframe(model)).values_for(built.params))
    plant = Plant(built, p, DT)
    x0 = np.zeros(built.nx)
    x0[built.index("Z")] = -ALT_START
    if "qw" in built.state_names:
        x0[built.index("qw")] = 1.0
    if "Omega1" in built.state_names:
        weight = p[built.param_names.index("m")] * p[built.param_names.index("g")]
        hover = np.sqrt(plant.allocate(np.array([[weight, 0.0, 0.0, 0.0]]))[0])
        x0[built.indices(*(f"Omega{i + 1}" for i in range(built.nrotors)))] = hover
    reference = Setpoints({
        "Z": Step(ALT_STEP_AT * DT, -ALT_END, initial=-ALT_START),
        "phi": Pulses([(ROLL_ON_AT * DT, ROLL_OFF_AT * DT, ROLL_STEP)]),
        "theta": 0.0,
        "psi": Step(YAW_STEP_AT * DT, YAW_STEP),
    })  # fmt: skip
    air = ConstantWind(wind) if "wind_X" in built.input_names else None
    return simulate(plant, x0, CascadedPID(rate=CONTROL_RATE), STEPS * DT, reference=reference, wind=air)


def simulated_log(result) -> np.ndarray:
    """The simulation at the log's times, in the log's columns (t, X, Y, Z, phi, theta, psi)."""
    every = round(LOG_EVERY * DT * CONTROL_RATE)  # controller samples per log line
    return np.column_stack([result.t, *(result.signal(c) for c in COLUMNS)])[::every]


def float_bounds(model: str, result) -> dict[str, tuple[list[int], float]]:
    """Log kind -> (log columns, bound on |float - double|), the bound of the module docstring."""
    system = generated_controller(catalog.build(model), "pid")
    gains = dict(zip(system.names("k"), system.defaults))
    u, steps, duration = UNIT_ROUNDOFF, STEPS, STEPS * DT
    top = {name: np.abs(result.signal(name)).max() for name in ("X", "Y", "Z", "X_dot", "Y_dot", "Z_dot")}
    angles = max(np.abs(result.signal(a)).max() for a in ("phi", "theta", "psi"))
    frame = builtin_airframe(default_airframe(model))
    tilt = 2 * u * angles / (DT * min(gains["kp_roll"], gains["kp_pitch"]))
    yaw = 2 * u * angles / (DT * gains["kp_yaw"])
    altitude = 2 * u * (top["Z"] * gains["kd_altitude"] + frame["m"] * top["Z_dot"]) / (DT * gains["kp_altitude"])
    half = LOG_UNIT / 2
    bounds = {"roll, pitch (rad)": ([4, 5], tilt + half), "yaw (rad)": ([6], yaw + half), "Z (m)": ([3], altitude + half)}
    for column, axis in ((1, "X"), (2, "Y")):
        rounding = 2 * u * (steps * top[axis] + steps**2 * DT * top[f"{axis}_dot"] / 2)
        drift = rounding + frame["g"] * tilt * duration**2 / 2
        bounds[f"{axis} (m)"] = ([column], drift + half)
    return bounds


def test_firmware_builds_runs_in_qemu_and_exits_cleanly(build):
    _make("firmware", f"FIRMWARE_BUILD={build}")  # the default model, table6_plus
    elf = build / "table6_plus" / "flight.elf"
    assert elf.is_file() and (build / "table6_plus" / "flight.map").is_file()
    run = _make("firmware-run", f"FIRMWARE_BUILD={build}")
    assert "fault" not in run.stderr, run.stderr
    assert "# flight table6_plus float" in run.stdout
    log, status = parse_log(run.stdout)
    assert status == 0 and log.shape == (LOG_ROWS, 7)
    np.testing.assert_array_equal(log[:, 0], np.arange(LOG_ROWS) * 50 * 1e-3)
    # The flight happened: altitude 1 m -> 1.5 m (NED: Z = -altitude), yaw 10 deg, a sideways drift.
    assert log[0, 3] == pytest.approx(-1.0) and log[-1, 3] == pytest.approx(-1.5, abs=0.01)
    assert log[:, 4].max() == pytest.approx(np.radians(10), abs=0.01)
    assert log[-1, 6] == pytest.approx(np.radians(10), abs=1e-3)
    assert np.hypot(log[-1, 1], log[-1, 2]) > 1.0


def test_failing_flight_status_comes_back_through_qemu_and_make(tmp_path):
    _require_toolchain()
    # Stopped at 0.6 s the altitude step cannot be complete: flight.c's FLIGHT_ALTITUDE_OFF, 5.
    run = _make("firmware-run", "FLIGHT_CFLAGS=-DFLIGHT_STEPS=600", f"FIRMWARE_BUILD={tmp_path}", check=False)
    assert parse_log(run.stdout)[1] == 5
    assert run.returncode != 0 and re.search(r"\] Error 5$", run.stderr, re.MULTILINE), run.stderr


@pytest.mark.parametrize("model", FLOWN)
def test_host_double_flight_is_the_simulation(flights, model):
    """flight.c in double is the simulator's flight of the same scenario, rounded to the log's units."""
    _, host, _ = flights(model)
    assert host.returncode == 0, host.stdout + host.stderr
    log, status = parse_log(host.stdout)
    reference = simulated_log(simulated(model, WIND))
    assert status == 0 and log.shape == reference.shape == (LOG_ROWS, 7)
    np.testing.assert_allclose(log[:, 0], reference[:, 0], rtol=0, atol=1e-12)
    deviation = np.abs(log[:, 1:] - reference[:, 1:]).max()
    print(f"{model}: max |host - simulation| {deviation:.2e} (half a log unit: {LOG_UNIT / 2:.1e})")
    assert deviation <= LOG_UNIT / 2 + 1e-9  # 1e-9: the two double builds' roundings, far below


@pytest.mark.parametrize("model", FLOWN)
def test_qemu_float_flight_matches_the_simulation(flights, model):
    """The firmware's float flight against the simulator's double one, within the float bound of the
    module docstring."""
    qemu, _, _ = flights(model)
    assert qemu.returncode == 0, qemu.stdout + qemu.stderr
    log, status = parse_log(qemu.stdout)
    result = simulated(model, WIND)
    reference = simulated_log(result)
    assert status == 0 and log.shape == reference.shape == (LOG_ROWS, 7)
    np.testing.assert_allclose(log[:, 0], reference[:, 0], rtol=0, atol=1e-12)
    if "wind_X" in catalog.build(model).input_names:
        np.testing.assert_array_equal(parse_wind(qemu.stdout), WIND)  # the wind simulated
    for kind, (columns, bound) in float_bounds(model, result).items():
        deviation = np.abs(log[:, columns] - reference[:, columns]).max()
        print(f"{model} {kind}: max |float - double| {deviation:.1e}, bound {bound:.1e}")
        assert deviation <= bound, f"{model} {kind}: {deviation:.3e} > {bound:.3e}"


def _symbols(path: Path) -> set[str]:
    out = subprocess.run(["arm-none-eabi-nm", str(path)], capture_output=True, text=True, check=True).stdout
    return {line.split()[-1] for line in out.splitlines() if line.strip()}


def _forbidden(symbols: set[str]) -> list[str]:
    return sorted(s for s in symbols if s in HEAP or SOFT_DOUBLE.fullmatch(s))


@pytest.mark.parametrize("model", FLOWN)
def test_linked_firmware_has_no_heap_and_no_software_double(build_folder, model):
    """Needs only the cross compiler (no QEMU): the linked image of ``make firmware`` (the image the
    flights below run, when they ran first: make builds it once)."""
    _require_toolchain(qemu=False)
    build = build_folder
    _make("firmware", f"MODEL={model}", f"FIRMWARE_BUILD={build}")
    elf = build / model / "flight.elf"
    symbols = _symbols(elf)
    assert {f"{model}_f32_rk4", f"{model}_pid_f32_step", "Reset_Handler"} <= symbols  # the right image
    if model in REAL_WORLD:
        assert {f"{model}_f32_h", f"{model}_f32_allocate"} <= symbols  # the gyroscope; the hover start
    assert _forbidden(symbols) == []


def test_symbol_check_sees_heap_and_software_double(tmp_path):
    """Guards the test above against a check that could never fire."""
    _require_toolchain(qemu=False)
    src = tmp_path / "bad.c"
    src.write_text(
        "#include <stdlib.h>\n"
        "void *get(void) { return malloc(8); }\n"
        "void put(void *p) { free(p); }\n"
        "double thrice(float x) { return 3.0 * x; }\n"
    )
    obj = tmp_path / "bad.o"
    subprocess.run(["arm-none-eabi-gcc", *CORTEX_M4F, "-O2", "-c", str(src), "-o", str(obj)], check=True)
    assert {"malloc", "free", "__aeabi_f2d", "__aeabi_dmul"} <= set(_forbidden(_symbols(obj)))


def _stack_bound(name: str) -> int:
    """Bytes of stack a float function may use: under 1 KiB, but the step's Jacobians' chain rule under
    4 KiB. Its working set grows with the model (two stages' non-zeros of dk, one stage's J, three
    state vectors): measured with gcc 12 at -O2 from 744 bytes (table6_plus) to 2088 (quat_x_dc)."""
    return 4096 if name.endswith("_f32_rk4_chain") else 1024


def test_firmware_size_lists_code_and_stack_of_every_function(build):
    table = _make("firmware-size", f"FIRMWARE_BUILD={build}").stdout
    rows = {}
    for line in table.splitlines():
        if match := re.fullmatch(r"([\w.]+)\s+(\d+)\s+(\d+) (static|dynamic|bounded)\S*", line):
            rows[match[1]] = (int(match[2]), int(match[3]))
    # every declared function, and the two static functions of the step's Jacobians: the chain rule
    # (rk4_jacobians and rk4_and_jacobians call it) and its stage (f and J at a point)
    expected = [
        f"{model}_f32_{name}"
        for model in ALL_MODELS
        for fn in functions.for_target("c_float", model=catalog.build(model))
        for name in ((fn.name, "rk4_chain", f"{fn.name}_stage") if "x_next" in fn.outputs and fn.step_jacobians else (fn.name,))
    ]
    # and every generated controller's three functions (derive/controllers)
    expected += [
        f"{system.prefix}_f32_{name}"
        for model in ALL_MODELS
        for system in controllers.systems(catalog.build(model))
        for name in (("init",) if system.states else ()) + ("defaults", "step")
    ]
    # and rk4's static inline sin/cos helper where gcc keeps a copy of it (as ".constprop",
    # specialised for the arguments rk4 passes); rk4 writes its stages out
    kept = [n for n in rows if n not in expected]
    assert all(re.fullmatch(r"\w+_f32_rk4_sincos(\.\w+)?", n) for n in kept), kept
    for name in expected + kept:
        code, stack = rows[name]
        assert code > 0 and 0 <= stack < _stack_bound(name), (name, code, stack)


@pytest.mark.parametrize("model", tuple(m for m in REAL_WORLD if m in FLOWN))
def test_real_world_firmware_flight_follows_closed_forms(flights, model):
    """The real-world plant under the generated controller in the firmware log against closed forms from
    the airframe's parameters and the controller's default parameters.

    Hover: the rotors start at, and hold, sqrt(m g / (4 b)), the speed at which they carry the weight
    (level, at the altitude reference: every error is 0, and the controller asks for the feed-forward
    m g alone).
    The altitude step: the altitude loop's P term kp (ALT_END - ALT_START) is past its output limit, so
    from hover (level, Z' = 0, no integral) the controller asks for m g plus that limit while the height
    error stays large: every command logged is sqrt((m g + limit) / (4 b)).
    Motor lag: tau_m Omega' = Omega_cmd - Omega is linear with the command held over a step, so
    Omega(k+1) - cmd(k) = (Omega(k) - cmd(k)) exp(-dt / tau_m); RK4's factor 1 - h + h^2/2 - h^3/6 +
    h^4/24 (h = dt / tau_m = 0.08) differs from exp(-h) by h^5/120 = 3e-8.
    Wind: level with thrust along -Z the horizontal motion is m X'' = -A_x (X' - w), from rest
    X(t) = w (t - T (1 - exp(-t / T))) with T = m / A_x, until the roll step tilts the thrust (no X or
    Y reference: the position loop is off).
    Altitude: the altitude loop's integral removes the error the roll step left: within the firmware's
    ALT_TOLERANCE at the end, and shrinking over the last half second.
    """
    qemu, _, _ = flights(model)
    assert qemu.returncode == 0, qemu.stdout + qemu.stderr
    log, status = parse_log(qemu.stdout)
    rotors = parse_rotors(qemu.stdout)
    wind = parse_wind(qemu.stdout)
    frame = builtin_airframe()  # the airframe of the generated DEFAULT_PARAMS
    m, g, b, ax, tau = frame["m"], frame["g"], frame["b"], frame["Ax"], frame["tau_m"]
    system = generated_controller(catalog.build(model), "pid")
    k = dict(zip(system.names("k"), system.defaults))  # flight.c's: <model>_pid_f32_defaults
    assert status == 0 and wind[0] > 0 and wind[1] == wind[2] == 0  # a wind along X only, for the drift
    assert rotors.shape == (ROTOR_LOG_STEPS, 9)
    np.testing.assert_array_equal(rotors[:, 0], ALT_STEP_AT + np.arange(ROTOR_LOG_STEPS))
    speeds, commands = rotors[:, 1:5], rotors[:, 5:9]
    assert ((frame["Omega_min"] < commands) & (commands < frame["Omega_max"])).all()  # not clipped

    # rtol 1e-6: a few float roundings (2**-24 each) in the allocation and the square root, and the log's
    # 1e-6 rad/s at 225 rad/s.
    hover = np.sqrt(m * g / (4 * b))
    np.testing.assert_allclose(speeds[0], hover, rtol=1e-6)
    limit = k["limit_altitude"]
    assert k["kp_altitude"] * (ALT_END - ALT_START) > limit  # the step saturates the altitude loop
    step_command = np.sqrt((m * g + limit) / (4 * b))
    np.testing.assert_allclose(commands, step_command, rtol=1e-6)
    factor = (speeds[1:] - commands[:-1]) / (speeds[:-1] - commands[:-1])
    print(
        f"{model}: lag factor {factor.min():.7f} .. {factor.max():.7f}, exp(-dt/tau) {np.exp(-DT / tau):.7f}"
    )
    # atol 1e-5: a rotor speed near 300 rad/s is a float to 1.5e-5 rad/s, and |Omega - cmd| stays above
    # 35 rad/s over these steps (1e-6 relative); no lag would give 0, an Euler step 1 - h (3e-3 off).
    assert np.abs(speeds - commands).min() > 35.0
    np.testing.assert_allclose(factor, np.exp(-DT / tau), atol=1e-5)

    t = log[:, 0]
    level = t <= ROLL_ON_AT * DT  # logged before the roll step's first control
    drift_time = m / ax
    drift = wind[0] * (t[level] - drift_time * (1 - np.exp(-t[level] / drift_time)))
    deviation = np.abs(log[level, 1] - drift).max()
    print(f"{model}: X in the wind, max |log - closed form| {deviation:.1e} m (X(2 s) = {drift[-1]:.6f} m)")
    assert deviation < 10 * LOG_UNIT and np.abs(log[level, 2]).max() <= LOG_UNIT  # no wind along Y
    error = np.abs(-log[t >= t[-1] - 0.5, 3] - ALT_END)
    print(f"{model}: altitude error over the last 0.5 s {error[0]:.1e} .. {error[-1]:.1e} m")
    assert error[-1] < ALT_TOLERANCE and (np.diff(error) < 0).all()


def test_the_firmware_flies_on_the_generated_ekf(build):
    """flight.c -DFLIGHT_EKF on quat_x_real (make -C examples/firmware ekf-run): the controller flies
    on the generated float EKF, fed by the plant's h with seeded sensor noise, the IMU every 1 kHz step
    and the motion capture at 50 Hz. The flight meets the same targets as on the state (status 0), no
    update is gated out, the float flight follows the host's double one (same noise sequence) to
    1 mm and 1 mrad, and the image has no heap and no software double."""
    model = "quat_x_real"
    env = {k: v for k, v in os.environ.items() if k not in {"MAKEFLAGS", "MFLAGS", "MAKELEVEL"}}
    runs = {}
    for target, image in (("ekf-run", None), ("ekf-host", "flight_ekf_host")):
        made = subprocess.run(["make", f"-j{os.cpu_count()}", "-C", str(EXAMPLE), target, f"MODEL={model}", f"BUILD={build}"],
                              env=env, capture_output=True, text=True, timeout=900, check=False)  # fmt: skip
        assert made.returncode == 0, made.stdout[-2000:] + made.stderr[-2000:]
        runs[target] = made if image is None else subprocess.run(
            [str(build / model / image)], capture_output=True, text=True, timeout=120, check=False
        )
    logs = {}
    for target, run in runs.items():
        assert "# estimator quat_x_real_ekf" in run.stdout and "# rejected 0" in run.stdout, run.stdout[-500:]
        logs[target], status = parse_log(run.stdout)
        assert status == 0 and logs[target].shape == (LOG_ROWS, 7)
    deviation = np.abs(logs["ekf-run"][:, 1:] - logs["ekf-host"][:, 1:]).max(axis=0)
    assert deviation[:3].max() < 1e-3 and deviation[3:].max() < 1e-3, deviation
    # the altitude step was flown on the estimate: 1 m to 1.5 m (NED: Z = -altitude)
    assert logs["ekf-run"][0, 3] == pytest.approx(-1.0) and logs["ekf-run"][-1, 3] == pytest.approx(-1.5, abs=0.01)
    symbols = _symbols(build / model / "flight_ekf.elf")
    assert {f"{model}_ekf_f32_predict", f"{model}_ekf_f32_update_imu", f"{model}_ekf_f32_update_mocap"} <= symbols
    assert _forbidden(symbols) == []
