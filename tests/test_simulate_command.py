"""`simulate` as a new user meets it: every bad input refused at load with one line naming the file
and the key (exit 2, no traceback, nothing written), the run-time ends (a diverged flight exits 3,
Ctrl-C 130, a figure that cannot be written names itself and what was written), the CSV streamed
with its metadata beside it, and files with the mode a plain ``open()`` gives under the umask."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from derive import catalog
from derive.cli import main
from derive.sim import plots
from derive.sim.record import DIGEST_BUCKETS, Recorder
from derive.sim.result import write_csv
from derive.sim.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]


def _err(text: str) -> str:
    """stderr without the note of a first build of a simulation library (whether one is built depends
    on what ran before: tested on its own below)."""
    return "".join(line for line in text.splitlines(keepends=True) if not line.startswith("derive.sim: building"))

OPEN_LOOP = """
model = "rigid_x"
duration = 1.0
[controller]
type = "open_loop"
commands = [200, 200, 200, 200]
"""
PID = """
model = "rigid_x"
duration = 1.0
[controller]
type = "pid"
"""

#: (id, scenario text, the key the message names, what it must say): each of these flew or ended in
#: a traceback before, or was refused only after the flight.
REFUSED = [
    ("unknown option", PID.replace('"rigid_x"', '"quat_x"\noptions = ["lag", "turbo"]'), "options",
     'unknown option "turbo"; the options are lag, dc'),
    ("misspelt option", PID.replace('"rigid_x"', '"quat_x"\noptions = ["wnd"]'), "options",
     'unknown option "wnd" (did you mean "wind"?)'),
    ("wind without wind inputs", PID + '[wind]\ntype = "constant"\nvelocity = [1, 0, 0]\n', "[wind]",
     'rigid_x has no wind inputs; add the option wind to a base model (options = ["wind"])'),
    ("yaw rate under the yaw-angle PID", PID + "[reference]\npsi_rate = 0.1\n", "reference.psi_rate",
     "not read by the controller: this PID controller reads X, Y, Z, phi, theta, psi"),
    ("attitude beside a position", PID + "[reference]\nX = 1.0\nphi = 0.1\n", "reference.phi",
     "the position loop sets the attitude while X or Y is given"),
    ("a reference to an open loop", OPEN_LOOP + "[reference]\nZ = -1.0\n", "reference.Z",
     "an open-loop controller reads no reference"),
    ("an attitude reference to the LQR", PID.replace('"pid"', '"lqr"') + "[reference]\ntheta = 0.1\n",
     "reference.theta", "the LQR controller reads X, Y, Z, psi"),
    ("hover rotors without rotor states", OPEN_LOOP + '[initial]\nrotors = "hover"\n', "initial.rotors",
     "rigid_x has no rotor states (its rotor speeds are inputs)"),
    ("a CSV larger than the disk", OPEN_LOOP.replace("duration = 1.0", "duration = 1e9"), "duration",
     "the flight's CSV would take up to"),
    ("misspelt top-level key", OPEN_LOOP.replace("duration", "duraton"), "duraton",
     'unknown key (did you mean "duration"?)'),
    ("misspelt model", OPEN_LOOP.replace('"rigid_x"', '"rigid_xx"'), "model",
     'unknown model "rigid_xx" (did you mean "rigid_x"?)'),
    ("misspelt airframe", 'airframe = "os5"\n' + OPEN_LOOP, "airframe",
     'unknown built-in airframe "os5" (did you mean "os4"?)'),
    ("misspelt state", OPEN_LOOP + "[initial]\nZ_dott = 1.0\n", "initial.Z_dott",
     'rigid_x has no such state (did you mean "Z_dot"?)'),
    ("misspelt controller type", OPEN_LOOP.replace('"open_loop"', '"open_lop"'), "controller.type",
     'unknown controller "open_lop" (did you mean "open_loop"?)'),
    ("misspelt PID loop", PID + "[controller.gains]\naltitud = { kp = 1.0 }\n", "controller.gains.altitud",
     'unknown key (did you mean "altitude"?)'),
    ("a value as it was typed", OPEN_LOOP + '[limits]\nground = "yes"\n', "limits.ground",
     'must be true or false, got "yes"'),
]


def _refused(tmp_path: Path, capsys, text: str) -> tuple[str, Path, Path]:
    path = tmp_path / "mine.toml"
    path.write_text(text, encoding="utf-8")
    out = tmp_path / "flights"
    status = main(["simulate", str(path), "--out", str(out)])
    captured = capsys.readouterr()
    assert status == 2, captured
    return _err(captured.err), path, out


@pytest.mark.parametrize("text, key, says", [r[1:] for r in REFUSED], ids=[r[0] for r in REFUSED])
def test_a_bad_scenario_is_refused_at_load_in_one_line(tmp_path, capsys, text, key, says):
    err, path, out = _refused(tmp_path, capsys, text)
    assert err.startswith(f"error: {path}: {key}"), err
    assert says in err, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert not out.exists()  # nothing flown, nothing written


def test_the_messages_carry_no_doubled_table_prefix(tmp_path, capsys):
    err, path, _ = _refused(tmp_path, capsys, OPEN_LOOP.replace('"open_loop"', '"mpc"'))
    assert err == f'error: {path}: controller.type: unknown controller "mpc"; choose one of pid, lqr, open_loop\n'


def test_a_misspelt_shipped_scenario_gets_a_guess(tmp_path, capsys):
    assert main(["simulate", "tutorial_rol", "--out", str(tmp_path / "f")]) == 2
    err = _err(capsys.readouterr().err)
    assert 'no shipped scenario of that name (did you mean "tutorial_roll"?)' in err
    assert not (tmp_path / "f").exists()


def test_catalog_custom_refuses_an_unknown_option():
    with pytest.raises(ValueError, match=r'unknown option "turbo"; the options are lag, dc'):
        catalog.custom("quat_x", ("lag", "turbo"))
    with pytest.raises(ValueError, match=r'unknown option "wnd" \(did you mean "wind"\?\)'):
        catalog.custom("quat_x", ("wnd",))


def test_an_out_that_is_a_file_is_refused_before_the_flight(tmp_path, capsys, monkeypatch):
    """Worded as generate words it, and before loading: the scenario is never loaded, let alone flown."""
    from derive.sim import scenario

    def no_loading(*args):
        raise AssertionError("the scenario was loaded before --out was checked")

    monkeypatch.setattr(scenario, "load_scenario", no_loading)
    blocker = tmp_path / "iamafile"
    blocker.write_text("x", encoding="utf-8")
    assert main(["simulate", "battery_endurance", "--out", str(blocker)]) == 2
    assert _err(capsys.readouterr().err) == f"error: --out {blocker}: exists and is not a folder\n"
    under = blocker / "sub"
    assert main(["simulate", "tutorial_roll", "--out", str(under)]) == 2
    assert _err(capsys.readouterr().err) == f"error: --out {under}: {blocker} exists and is not a folder\n"


def test_an_output_file_that_is_a_folder_is_refused_before_the_flight(tmp_path, capsys):
    (tmp_path / "mine_states.png").mkdir()
    path = tmp_path / "mine.toml"
    path.write_text(OPEN_LOOP, encoding="utf-8")
    assert main(["simulate", str(path), "--out", str(tmp_path)]) == 2
    err = _err(capsys.readouterr().err)
    assert err == f"error: --out {tmp_path}: {tmp_path / 'mine_states.png'} exists and is a folder, not a file\n"
    assert not (tmp_path / "mine.csv").exists()


def test_a_scenario_with_a_utf8_byte_order_mark_loads(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + OPEN_LOOP.encode())
    assert load_scenario(path).model.name == "rigid_x"


# -- run-time ends ----------------------------------------------------------------------------------

#: Rates of 1e100 rad/s in the air: the gyroscopic terms overflow within a few steps.
DIVERGING = OPEN_LOOP + "[initial]\nZ = -10.0\np = 1e100\nr = 1e100\n"


def test_a_diverged_flight_exits_3_and_keeps_its_csv(tmp_path, capsys):
    path = tmp_path / "wild.toml"
    path.write_text(DIVERGING, encoding="utf-8")
    assert main(["simulate", str(path), "--out", str(tmp_path), "--no-figures"]) == 3
    captured = capsys.readouterr()
    assert "the state stopped being finite at t = " in captured.out
    assert _err(captured.err).startswith("error: the flight diverged (vehicle 0: the state stopped being finite at t = ")
    assert captured.err.endswith("; the CSV holds the flight up to there\n")
    with open(tmp_path / "wild.csv", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    values = np.array(rows[1:], dtype=float)
    assert np.isfinite(values[0]).all() and not np.isfinite(values[-1]).all()
    t_end = float(captured.out.split("at t = ")[1].split(" s")[0])
    assert values[-1, 0] == pytest.approx(t_end)
    assert json.loads((tmp_path / "wild.json").read_text())["reason"].startswith("vehicle 0: the state stopped")


def test_ctrl_c_exits_130_in_one_line_leaving_nothing(tmp_path):
    """SIGINT in the middle of a long flight: the streamed CSV's temporary file goes with it."""
    path = tmp_path / "long.toml"
    path.write_text(OPEN_LOOP.replace("duration = 1.0", "duration = 20000.0"), encoding="utf-8")
    out = tmp_path / "flights"
    process = subprocess.Popen(
        [sys.executable, "-m", "derive", "simulate", str(path), "--out", str(out), "--no-figures"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while not list(out.glob(".long.csv.*.tmp")) and time.monotonic() < deadline and process.poll() is None:
        time.sleep(0.05)
    assert list(out.glob(".long.csv.*.tmp")), "the flight did not start streaming its CSV"
    time.sleep(0.3)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    err = _err(err)
    assert process.returncode == 130
    assert err == "interrupted: nothing was written\n"
    assert list(out.iterdir()) == []


def test_a_figure_that_cannot_be_written_is_named_with_what_was_written(tmp_path, capsys, monkeypatch):
    """The target turns into a folder while the figures are drawn (after the checks before the flight)."""
    path = tmp_path / "mine.toml"
    path.write_text(OPEN_LOOP, encoding="utf-8")
    drawn = []
    png = plots._png

    def draw_then_block(fig):
        drawn.append(fig)
        if len(drawn) == 2:
            (tmp_path / "mine_trajectory.png").mkdir()
        return png(fig)

    monkeypatch.setattr(plots, "_png", draw_then_block)
    assert main(["simulate", str(path), "--out", str(tmp_path)]) == 2
    err = _err(capsys.readouterr().err)
    csv_path, meta, states = (tmp_path / f"mine{s}" for s in (".csv", ".json", "_states.png"))
    assert err == (
        f"error: {tmp_path / 'mine_trajectory.png'}: Is a directory; "
        f"written before it: {csv_path}, {meta}, {states}\n"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["mine.toml", "mine.csv", "mine.json", "mine_states.png", "mine_trajectory.png"]
    )  # and no temporary file


# -- the CSV and its metadata ---------------------------------------------------------------------------


def test_the_streamed_csv_equals_the_whole_flight_written_at_once(tmp_path, capsys):
    """tutorial_thrust: 30 s at 100 Hz, 3002 rows; streamed during the flight, it is the file
    write_csv makes from a flight kept whole in memory, byte for byte."""
    assert main(["simulate", "tutorial_thrust", "--out", str(tmp_path), "--no-figures"]) == 0
    whole = write_csv(load_scenario("tutorial_thrust").run(), tmp_path / "whole.csv")
    assert (tmp_path / "tutorial_thrust.csv").read_bytes() == whole.read_bytes()


def test_the_metadata_names_scenario_model_units_and_versions(tmp_path, capsys):
    assert main(["simulate", "tutorial_thrust", "--out", str(tmp_path), "--no-figures"]) == 0
    meta = json.loads((tmp_path / "tutorial_thrust.json").read_text(encoding="utf-8"))
    with open(tmp_path / "tutorial_thrust.csv", encoding="utf-8") as fh:
        header = next(csv.reader(fh))
    assert [c["name"] for c in meta["columns"]] == header
    units = {c["name"]: c["unit"] for c in meta["columns"]}
    # the units table6_x declares (derive/physics.py): positions m, angles rad, rates rad/s
    assert (units["t"], units["Z"], units["phi"], units["Z_dot"], units["Omega1"]) == ("s", "m", "rad", "m/s", "rad/s")
    assert (meta["scenario"], meta["model"], meta["airframe"]) == ("tutorial_thrust", "table6_x", "ferry_tutorial")
    assert set(meta["versions"]) >= {"quadcopter-derive", "numpy", "sympy", "casadi", "python"}
    assert meta["failures"] == []


def test_the_metadata_names_the_rotor_failures(tmp_path):
    """quad_rotor_failure's [[failures]] (rotor 1 at 1 s) in the JSON beside its CSV."""
    assert main(["simulate", "quad_rotor_failure", "--out", str(tmp_path), "--no-figures"]) == 0
    meta = json.loads((tmp_path / "quad_rotor_failure.json").read_text(encoding="utf-8"))
    assert meta["failures"] == [{"rotor": 1, "time_s": 1.0}]


def test_a_long_record_keeps_a_bounded_digest_with_every_extreme():
    """keep="figures": 500,000 samples of a spike train in 1000-sample chunks; the recorder keeps
    the first and last sample, every bucket's extremes (the spikes), and no more than its bound."""
    n_samples, chunk = 500_000, 1000
    recorder = Recorder("figures")
    recorder.start(("a", "b"), ("c",), (), 1, n_samples)
    rng = np.random.default_rng(1)
    spikes = {123_456: 50.0, 400_001: -70.0}
    for start in range(0, n_samples, chunk):
        t = np.arange(start, start + chunk) * 1e-3
        x = rng.uniform(-1, 1, (chunk, 1, 2))
        for k, v in spikes.items():
            if start <= k < start + chunk:
                x[k - start, 0, 0] = v
        recorder.add(t, x, np.zeros((chunk, 1, 1)), np.zeros((chunk, 1, 0)))
    t, x, _, _ = recorder.arrays()
    assert len(t) <= DIGEST_BUCKETS * (3 * 3 + 1) + 1 and len(t) < n_samples / 50
    assert t[0] == 0.0 and t[-1] == pytest.approx((n_samples - 1) * 1e-3)
    assert np.all(np.diff(t) > 0)
    assert x[:, 0, 0].max() == 50.0 and x[:, 0, 0].min() == -70.0
    assert recorder.count == n_samples


# -- modes ----------------------------------------------------------------------------------------


@pytest.fixture(params=[0o022, 0o077], ids=["umask022", "umask077"])
def umask(request):
    old = os.umask(request.param)
    yield request.param
    os.umask(old)


def test_every_written_file_has_the_mode_open_gives(tmp_path, capsys, umask):
    """simulate's CSV, metadata and PNGs and generate --out's files: 0644 under umask 022, 0600 under 077."""
    expected = 0o666 & ~umask
    assert main(["simulate", "tutorial_thrust", "--out", str(tmp_path / "f")]) == 0
    assert main(["generate", "--model", "table6_plus", "--out", str(tmp_path / "g")]) == 0
    written = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert {p.suffix for p in written} >= {".csv", ".json", ".png", ".c", ".h", ".py"}
    assert {p: oct(p.stat().st_mode & 0o777) for p in written} == {p: oct(expected) for p in written}


# -- first run, warnings ------------------------------------------------------------------------------


def test_the_first_build_of_a_simulation_library_is_said_on_stderr(tmp_path, monkeypatch, capsys):
    from derive.sim import library

    monkeypatch.setattr(library, "build_dir", lambda: tmp_path / "cache")
    library.forget()
    try:
        library.library(catalog.build("table6_plus"))
        first = capsys.readouterr().err
        library.forget()
        library.library(catalog.build("table6_plus"))  # from the disk cache: silent
        again = capsys.readouterr().err
    finally:
        library.forget()
    assert first == f"derive.sim: building the simulation library of table6_plus (once; it is kept in {tmp_path / 'cache'})\n"
    assert again == ""


def test_a_warning_is_one_line_without_source(tmp_path, capsys):
    path = tmp_path / "mine.toml"
    path.write_text(OPEN_LOOP.replace("duration = 1.0", "duration = 0.05"), encoding="utf-8")
    assert main(["simulate", str(path), "--out", str(tmp_path), "--backend", "casadi", "--no-figures"]) == 0
    err = _err(capsys.readouterr().err)
    assert err.startswith("warning: ") and err.count("\n") == 1 and "warnings.warn" not in err, err
