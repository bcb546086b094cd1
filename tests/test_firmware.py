"""The generated float C in bare-metal firmware: a 1 kHz closed loop on a Cortex-M4F in QEMU.

examples/firmware/flight.c flies every model (base and real-world, derive.catalog.ALL_MODELS) with
rotor-speed inputs (FLOWN: all but the DC-motor models, which take duty cycles) through
an altitude, a yaw and a roll step, in float on the QEMU machine mps2-an386 and in double on the host.
The two logs must agree within a bound on float round-off growth:

    |x_float(t_N) - x_double(t_N)| <= N u max|x| + 1 log unit

with u = 2**-24 (float unit round-off), N = 4000 steps and max|x| the largest magnitude of the
quantity's kind over the run (positions in m, angles in rad; they share errors through the rotation).
Each step rounds every state once as the RK4 increment is added (<= u |x|); the increment's own
evaluation errors, a few hundred roundings of dt f, reach the same order when summed over the run.
For the quantities the controller holds (the angles and the altitude Z) the stable closed loop keeps
these from growing faster than linearly, so the worst case adds N of them. X and Y have no position
feedback: a tilt error d_theta accelerates them by g d_theta, so over the run T they may also drift by
g d_theta T^2 / 2, with d_theta the angles' bound. The log holds micro-units rounded to integers:
1 unit between the builds. The measured deviation is far below these bounds (the largest: position
steps smaller than half a float ulp of |Z| = 1.5 m are lost on the target, about 9 um in all).

The real-world models (rotor-speed states with a motor lag, wind inputs, sensor outputs) are also checked
against closed forms of their physics: hover speed, the lag's per-step factor and the drift in the wind.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import REQUIRE_TOOLS, require_tool

from derive import catalog, controllers, functions
from derive.airframes import builtin_airframe
from derive.catalog import ALL_MODELS, REAL_WORLD

#: The models flight.c flies: its controller commands rotor speeds through the inverse mixer, so the
#: DC-motor models (duty-cycle inputs, no allocation) need a throttle controller of their own first.
FLOWN = tuple(m for m in ALL_MODELS if catalog.build(m).rotor_commands is not None)

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "firmware"
CORTEX_M4F = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]

STEPS = 4000  # flight.c: FLIGHT_STEPS, 4 s at 1 kHz
LOG_ROWS = STEPS // 50 + 1  # one row every 50 ms, both ends included
UNIT_ROUNDOFF = 2.0**-24  # float
LOG_UNIT = 1e-6  # the log's micro-units
POSITIONS, ANGLES = slice(1, 4), slice(4, 7)  # log columns: t, X, Y, Z, phi, theta, psi
# flight.c, for the real-world models: the altitude step at ALT_STEP_AT (ALT_START -> ALT_END) with the
# altitude gain KP_ALT, the roll step at ROLL_ON_AT, and "# rotors" lines for ROTOR_LOG_STEPS steps.
ALT_STEP_AT, ROLL_ON_AT, ROTOR_LOG_STEPS = 500, 2000, 10
ALT_START, ALT_END, KP_ALT = 1.0, 1.5, 16.0
DT = 1e-3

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
    """Per model: (QEMU log, exit status, host log, host exit status, ELF), computed on first use."""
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
def test_qemu_float_trajectory_matches_host_double(flights, model):
    qemu, host, _ = flights(model)
    assert qemu.returncode == 0 and host.returncode == 0, qemu.stdout + qemu.stderr + host.stdout
    target, target_status = parse_log(qemu.stdout)
    reference, reference_status = parse_log(host.stdout)
    assert target_status == reference_status == 0
    assert target.shape == reference.shape == (LOG_ROWS, 7)
    np.testing.assert_array_equal(target[:, 0], reference[:, 0])

    def bound(cols):
        return STEPS * UNIT_ROUNDOFF * np.abs(reference[:, cols]).max() + LOG_UNIT

    angle_bound = bound(ANGLES)
    duration, gravity = STEPS * 1e-3, 9.81
    bounds = {
        "angle (rad)": (ANGLES, angle_bound),
        "altitude Z (m)": ([3], bound(POSITIONS)),
        "horizontal X, Y (m)": ([1, 2], bound(POSITIONS) + gravity * angle_bound * duration**2 / 2),
    }
    for kind, (cols, tolerance) in bounds.items():
        deviation = np.abs(target[:, cols] - reference[:, cols]).max()
        print(f"{model} {kind}: max |float - double| {deviation:.1e}, bound {tolerance:.1e}")
        assert deviation <= tolerance, f"{model} {kind}: {deviation:.3e} > {tolerance:.3e}"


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
    assert {f"{model}_f32_rk4", f"{model}_f32_allocate", "Reset_Handler"} <= symbols  # the right image
    if model in REAL_WORLD:
        assert f"{model}_f32_h" in symbols  # the rate loop reads the gyroscope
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
    """The real-world plant in the firmware log against closed forms from the airframe's parameters.

    Hover: the rotors start at, and hold, sqrt(m g / (4 b)), the speed at which they carry the weight.
    The altitude step: the PD law commands the acceleration KP_ALT (ALT_END - ALT_START) upwards, so
    from hover (Z' = 0, level) the command is sqrt(m (g + KP_ALT dh) / (4 b)).
    Motor lag: tau_m Omega' = Omega_cmd - Omega is linear with the command held over a step, so
    Omega(k+1) - cmd(k) = (Omega(k) - cmd(k)) exp(-dt / tau_m); RK4's factor 1 - h + h^2/2 - h^3/6 +
    h^4/24 (h = dt / tau_m = 0.08) differs from exp(-h) by h^5/120 = 3e-8.
    Wind: level with thrust along -Z the horizontal motion is m X'' = -A_x (X' - w), from rest
    X(t) = w (t - T (1 - exp(-t / T))) with T = m / A_x, until the roll step tilts the thrust.
    Altitude: the PD loop leaves no steady error (the drag only acts on the speed): ALT_END at the end.
    """
    qemu, _, _ = flights(model)
    assert qemu.returncode == 0, qemu.stdout + qemu.stderr
    log, status = parse_log(qemu.stdout)
    rotors = parse_rotors(qemu.stdout)
    wind = parse_wind(qemu.stdout)
    frame = builtin_airframe()  # the airframe of the generated DEFAULT_PARAMS
    m, g, b, ax, tau = frame["m"], frame["g"], frame["b"], frame["Ax"], frame["tau_m"]
    assert status == 0 and wind[0] > 0 and wind[1] == wind[2] == 0  # a wind along X only, for the drift
    assert rotors.shape == (ROTOR_LOG_STEPS, 9)
    np.testing.assert_array_equal(rotors[:, 0], ALT_STEP_AT + np.arange(ROTOR_LOG_STEPS))
    speeds, commands = rotors[:, 1:5], rotors[:, 5:9]
    assert ((frame["Omega_min"] < commands) & (commands < frame["Omega_max"])).all()  # not clipped

    # rtol 1e-6: a few float roundings (2**-24 each) in the allocation and the square root, and the log's
    # 1e-6 rad/s at 225 rad/s.
    hover = np.sqrt(m * g / (4 * b))
    np.testing.assert_allclose(speeds[0], hover, rtol=1e-6)
    step_command = np.sqrt(m * (g + KP_ALT * (ALT_END - ALT_START)) / (4 * b))
    np.testing.assert_allclose(commands[0], step_command, rtol=1e-6)
    factor = (speeds[1:] - commands[:-1]) / (speeds[:-1] - commands[:-1])
    print(
        f"{model}: lag factor {factor.min():.7f} .. {factor.max():.7f}, exp(-dt/tau) {np.exp(-DT / tau):.7f}"
    )
    # atol 1e-5: a rotor speed near 300 rad/s is a float to 1.5e-5 rad/s, and |Omega - cmd| stays above
    # 35 rad/s over these steps (1e-6 relative); no lag would give 0, an Euler step 1 - h (3e-3 off).
    np.testing.assert_allclose(factor, np.exp(-DT / tau), atol=1e-5)

    t = log[:, 0]
    level = t <= ROLL_ON_AT * DT  # logged before the roll step's first control
    drift_time = m / ax
    drift = wind[0] * (t[level] - drift_time * (1 - np.exp(-t[level] / drift_time)))
    deviation = np.abs(log[level, 1] - drift).max()
    print(f"{model}: X in the wind, max |log - closed form| {deviation:.1e} m (X(2 s) = {drift[-1]:.6f} m)")
    assert deviation < 10 * LOG_UNIT and np.abs(log[level, 2]).max() <= LOG_UNIT  # no wind along Y
    altitude_error = abs(-log[-1, 3] - ALT_END)
    print(f"{model}: final altitude error {altitude_error:.1e} m")
    assert altitude_error < 1e-4  # 1/100 of the firmware's own ALT_TOLERANCE
