"""Sweeps flown on Dask (derive.sweep.runner, derive.sweep.store, derive.sweep.report, the sweep command).

The reference table of every test that flies is made without Dask, without chunks and without files:
the sweep's runs flown in this process as one batch (Sweep.samples, scenario_for, Batch.fly,
Batch.metrics), which tests/test_sweep_spec.py holds equal, bit for bit, to any chunk of them flown
alone. Every table the runner assembles (from Parquet parts written by chunks on worker processes) must
equal it exactly, NaN for NaN: for 1 and 2 workers, two chunk sizes, a resumed sweep, a sweep whose
worker was killed mid-chunk and a cluster of separate ``dask scheduler`` / ``dask worker`` processes.

The tests that start clusters are in tests/conftest.py's SLOW (a LocalCluster starts in seconds, and
each worker imports the simulation on its first chunk); make test and CI run them.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from derive import cli
from derive.sim import c_loop
from derive.sweep import metrics, report, runner, store
from derive.sweep.spec import SweepError

ROOT = Path(__file__).resolve().parent.parent

#: The tutorial's closed loop cut to 2 s (its altitude step at 1 s, a roll pulse): 12 runs fly in
#: a fraction of a second.
SHORT = """model = "table6_x"
airframe = "ferry_tutorial"
duration = 2.0
[overrides]
b = { value = 1.144e-8, unit = "N s^2", source = "ravvenlabs/uav-tutorial, as tutorial_closed_loop" }
m = { value = 0.028950050968399592, unit = "kg", source = "ravvenlabs/uav-tutorial, as tutorial_closed_loop" }
[rates]
plant = 1000
control = 1000
record = 50
[limits]
ground = true
wrap = ["phi", "theta"]
[controller]
type = "pid"
preset = "tutorial"
[reference]
Z = { type = "step", time = 1, initial = -1.0, value = -2.0 }
phi = { type = "pulses", plateaus = [[0.5, 1.5, 0.2]] }
"""
SPREAD = """description = "the short closed loop with its mass, thrust coefficient and altitude kp spread"
scenario = "short.toml"
runs = 12
seed = 5
[vary."overrides.m"]
distribution = "uniform"
relative = 0.1
[vary."overrides.b"]
distribution = "uniform"
relative = 0.05
shift = -0.05
[vary."controller.gains.altitude.kp"]
distribution = "lognormal"
sigma_log = 0.2
"""


def in_process(path: str | Path, runs: int | None = None) -> pd.DataFrame:
    """The sweep's table flown in this process as one batch: run, samples, metrics (no Dask, no files)."""
    sweep = runner.sweep_source(path, runs).sweep()
    rows = sweep.samples()
    batch = sweep.scenario_for(rows)
    columns = {"run": rows["run"]} | {k: rows[k] for k in sweep.keys} | batch.metrics(batch.fly())
    return pd.DataFrame(columns)


def assert_same_table(found: pd.DataFrame, expected: pd.DataFrame) -> None:
    """Every run once, in order, and every value equal (NaN for NaN, bit for bit)."""
    assert list(found.columns) == list(expected.columns)
    assert found["run"].tolist() == list(range(len(expected)))
    for name in expected.columns:
        assert np.array_equal(found[name].to_numpy(), expected[name].to_numpy(), equal_nan=found[name].dtype.kind == "f"), name


@pytest.fixture(scope="module")
def spread(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("sweep")
    (folder / "short.toml").write_text(SHORT, encoding="utf-8")
    (folder / "spread.toml").write_text(SPREAD, encoding="utf-8")
    return folder / "spread.toml"


@pytest.fixture(scope="module")
def expected(spread) -> pd.DataFrame:
    return in_process(spread)


@pytest.fixture(scope="module")
def cluster():
    """A LocalCluster of two worker processes (Nanny: a killed worker is restarted), one thread each."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None, silence_logs=50,
                      scheduler_kwargs={"dashboard_address": ":0"}, env={c_loop.THREADS_VARIABLE: "1"}) as local:  # fmt: skip
        yield local


def _names(folder: Path) -> list[str]:
    return [path.name for _, _, path in store.parts(folder)]


# -- the same table whatever the workers and chunks -----------------------------------------------


def test_the_table_is_the_same_for_one_and_two_workers_and_two_chunk_sizes(spread, expected, cluster, tmp_path):
    """run_sweep's own LocalCluster of 1 worker with chunks of 5, and a LocalCluster of 2 workers with
    chunks of 3: both tables equal the one batch flown in this process; the parts are the chunks."""
    one = runner.run_sweep(spread, tmp_path / "one", workers=1, chunk=5, progress=False)
    assert _names(tmp_path / "one" / "spread") == ["part-00-04.parquet", "part-05-09.parquet", "part-10-11.parquet"]
    two = runner.run_sweep(spread, tmp_path / "two", scheduler=cluster.scheduler_address, chunk=3, progress=False)
    assert len(_names(tmp_path / "two" / "spread")) == 4
    assert_same_table(one, expected)
    assert_same_table(two, expected)
    assert_same_table(runner.load_results(tmp_path / "two" / "spread"), expected)
    assert expected["finished"].all() and np.all(np.diff(np.sort(expected["Z.rise_time"])) > 0)  # 12 runs of their own


# -- resume, and no mixing ------------------------------------------------------------------------


class Stop(Exception):
    """Raised from on_part: the sweep stops as if interrupted."""


def test_an_interrupted_sweep_resumes_to_the_same_table_and_another_sweep_is_refused(spread, expected, cluster, tmp_path):
    """Stopped after its first part of six, the sweep leaves whole parts only; run again it flies the
    runs no part holds and ends with the uninterrupted table; a part deleted is flown again; another
    sweep (another seed, another --runs) into the folder is refused, naming the folder and what differs."""
    address, folder = cluster.scheduler_address, tmp_path / "out" / "spread"

    def stop(path: Path) -> None:
        raise Stop(path)

    with pytest.raises(Stop):
        runner.run_sweep(spread, tmp_path / "out", scheduler=address, chunk=2, progress=False, on_part=stop)
    first = _names(folder)
    assert 1 <= len(first) < 6 and not list(folder.glob(".part-*"))  # no half-written part
    assert_same_table(runner.run_sweep(spread, tmp_path / "out", scheduler=address, chunk=2, progress=False), expected)
    assert len(_names(folder)) == 6
    (folder / "part-04-05.parquet").unlink()
    again = runner.run_sweep(spread, tmp_path / "out", scheduler=address, chunk=4, progress=False)  # another chunk size
    assert_same_table(again, expected)
    assert "part-04-05.parquet" in _names(folder)

    other = tmp_path / "other" / "spread.toml"
    other.parent.mkdir()
    (other.parent / "short.toml").write_text(SHORT, encoding="utf-8")
    other.write_text(SPREAD.replace("seed = 5", "seed = 6"), encoding="utf-8")
    with pytest.raises(store.SweepFolderError, match=rf"^{folder}: holds the results of another sweep \(spread, hash [0-9a-f]{{12}}; "
                       r"this one is spread, hash [0-9a-f]{12}: the sweep file, the seed differ\); results of two sweeps "
                       rf"do not mix: give another --out, or delete {folder} to run this sweep afresh$"):  # fmt: skip
        runner.run_sweep(other, tmp_path / "out", scheduler=address, progress=False)
    with pytest.raises(store.SweepFolderError, match=r": the runs differ\)"):
        runner.run_sweep(spread, tmp_path / "out", runs=10, scheduler=address, progress=False)
    assert_same_table(runner.load_results(folder), expected)  # nothing mixed in


# -- a worker killed mid-chunk --------------------------------------------------------------------


def _executing(dask_worker) -> list[str]:
    return [str(ts.key) for ts in dask_worker.state.executing]


def test_a_worker_killed_mid_chunk_loses_no_run(cluster, tmp_path):
    """16 runs of the shipped tutorial_mass_spread (150 s each) in chunks of 8 on two workers: a
    worker process is killed with SIGKILL while it flies a chunk (seen executing just before), the
    scheduler gives that chunk to a worker again (its story: processing twice, one result), and the
    table has every run once, equal to the runs flown in this process."""
    from distributed import Client

    done: list[pd.DataFrame] = []
    errors: list[BaseException] = []

    def sweep() -> None:
        try:
            done.append(runner.run_sweep("tutorial_mass_spread", tmp_path, runs=16, chunk=8,
                                         scheduler=cluster.scheduler_address, progress=False))  # fmt: skip
        except BaseException as exc:  # noqa: BLE001 - handed to the test's thread
            errors.append(exc)

    with Client(cluster) as client:
        pids = client.run(os.getpid)
        thread = threading.Thread(target=sweep)
        thread.start()
        killed, deadline = None, time.monotonic() + 120
        while killed is None and time.monotonic() < deadline and thread.is_alive():
            busy = {address: keys for address, keys in client.run(_executing).items() if keys}
            if busy:
                address, keys = next(iter(busy.items()))
                os.kill(pids[address], signal.SIGKILL)
                killed = (address, keys)
            else:
                time.sleep(0.02)
        thread.join(timeout=300)
        assert killed is not None, "no worker was seen flying a chunk"
        story = [s for s in client.story(killed[1][0]) if s[0] == "scheduler"]
    assert sum(s[3] == "processing" for s in story) >= 2  # the chunk was given to a worker again
    assert [s[3] for s in story].count("memory") == 1  # and its result arrived once
    assert not thread.is_alive() and not errors, errors
    assert killed[1][0].startswith("sweep-tutorial_mass_spread-")
    assert_same_table(done[0], in_process("tutorial_mass_spread", runs=16))
    assert _names(tmp_path / "tutorial_mass_spread") == [f"part-{a:02d}-{a + 7:02d}.parquet" for a in (0, 8)]


# -- a cluster of its own processes on the loopback ----------------------------------------------


def _dask(*arguments: str) -> list[str]:
    executable = Path(sys.executable).parent / "dask"
    return [str(executable), *arguments] if executable.exists() else [sys.executable, "-m", "dask", *arguments]


def _stop(processes: list[subprocess.Popen]) -> None:
    """Stop the workers, then the scheduler (a worker whose scheduler has gone waits to reconnect):
    SIGTERM, then SIGKILL after 20 s."""
    for process in reversed(processes):
        if process.poll() is None:
            process.terminate()
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=20)


def test_a_cluster_of_dask_scheduler_and_two_dask_workers_gives_the_same_table(spread, expected, tmp_path, capsys):
    """``dask scheduler`` on 127.0.0.1 and two ``dask worker`` processes (``--no-nanny``: each worker is
    the process started here; bounded in time, always stopped): ``quadcopter-derive sweep --scheduler``
    on them writes the table the batch flown in this process gives, and prints its summary."""
    from distributed import Client

    file = tmp_path / "scheduler.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT), c_loop.THREADS_VARIABLE: "1"}
    logs = [open(tmp_path / f"{name}.log", "w") for name in ("scheduler", "worker0", "worker1")]  # noqa: SIM115
    processes = [subprocess.Popen(_dask("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--dashboard-address", ":0",
                                        "--scheduler-file", str(file)), env=env, stdout=logs[0], stderr=subprocess.STDOUT)]  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not file.exists() and time.monotonic() < deadline and processes[0].poll() is None:
            time.sleep(0.1)
        assert file.exists(), (tmp_path / "scheduler.log").read_text()
        address = json.loads(file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for i in range(2):
            processes.append(subprocess.Popen(_dask("worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                                    "--name", f"w{i}",
                                                    "--local-directory", str(tmp_path / f"w{i}")),
                                              env=env, stdout=logs[i + 1], stderr=subprocess.STDOUT))  # fmt: skip
        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
            assert len(client.scheduler_info()["workers"]) == 2
        status = cli.main(["sweep", str(spread), "--out", str(tmp_path / "out"), "--scheduler", address, "--chunk", "4",
                           "--no-figures"])  # fmt: skip
        assert status == 0
    finally:
        _stop(processes)
        for log in logs:
            log.close()
    folder = tmp_path / "out" / "spread"
    assert_same_table(runner.load_results(folder), expected)
    assert _names(folder) == ["part-00-03.parquet", "part-04-07.parquet", "part-08-11.parquet"]
    out = capsys.readouterr().out
    assert "success (finished, no crash): 12 of 12 = 100.0%, Wilson 95 % interval 75.8% .. 100.0%" in out
    assert f"3 part(s) in {folder}" in out and not list(folder.glob("*.png"))


# -- the folder, the hash, the chunks --------------------------------------------------------------


def test_the_content_hash_is_the_sha256_of_the_documented_inputs(spread):
    """SHA-256 of the canonical JSON of the part format, the sweep file's text, the base scenario's
    text, the runs and the seed; a shipped sweep by name and by path hash alike."""
    source = runner.sweep_source(spread)
    text = json.dumps({"format": store.FORMAT, "sweep_text": SPREAD, "scenario_text": SHORT, "runs": 12, "seed": 5},
                      sort_keys=True, ensure_ascii=False)  # fmt: skip
    assert source.hash() == hashlib.sha256(text.encode()).hexdigest()
    assert runner.sweep_source(spread, runs=11).hash() != source.hash()
    shipped = runner.sweep_source("tutorial_mass_spread")
    by_path = runner.sweep_source(ROOT / "derive" / "sweep" / "sweeps" / "tutorial_mass_spread.toml")
    assert shipped.hash() == by_path.hash() and shipped.runs == 1000
    scenario = (ROOT / "derive" / "sim" / "scenarios" / "tutorial_closed_loop.toml").read_text(encoding="utf-8")
    assert shipped.scenario_text() == scenario


def test_missing_runs_are_cut_into_chunks_of_consecutive_runs():
    assert store.chunks(range(12), 5) == [(0, 5), (5, 10), (10, 12)]
    assert store.chunks([0, 1, 2, 6, 7, 9], 2) == [(0, 2), (2, 3), (6, 8), (9, 10)]
    assert store.chunks([], 3) == []
    assert store.part_name(5, 9, 1000) == "part-005-009.parquet" and store.part_name(0, 0, 1) == "part-0-0.parquet"


def _folder(tmp_path: Path, runs: int = 4) -> Path:
    """A results folder made by hand: a manifest and parts of crafted columns (no flight)."""
    folder = tmp_path / "crafted"
    manifest = {"sweep": "crafted", "description": "crafted", "hash": "0" * 64, "runs": runs, "seed": 0,
                "sampling": "random", "scenario": "none", "duration": 1.0, "samples": ["overrides.m"],
                "metrics": ["finished", "diverged", "cutoff", "crashed", "max_tilt"],
                "trajectory_times": metrics.trajectory_times(1.0, 3).tolist()}  # fmt: skip
    store.open_folder(folder, manifest)
    return folder


def _columns(runs: np.ndarray) -> dict[str, np.ndarray]:
    n = len(runs)
    return {"run": runs, "overrides.m": 0.1 * (runs + 1), "finished": runs % 4 != 3, "diverged": np.zeros(n, bool),
            "cutoff": np.zeros(n, bool), "crashed": runs == 1, "max_tilt": 0.01 * runs,
            "trajectory.Z": np.outer(runs, [0.0, 0.5, 1.0]).astype(np.float32)}  # fmt: skip


def test_a_folder_refuses_parts_it_cannot_account_for(tmp_path):
    folder = _folder(tmp_path)
    store.write_part(folder, store.part_table(_columns(np.arange(0, 2))), 4)
    store.write_part(folder, store.part_table(_columns(np.arange(1, 3))), 4)
    with pytest.raises(store.SweepFolderError, match=r"parts part-0-1.parquet and part-1-2.parquet overlap: a run would be "
                       r"in the table twice"):  # fmt: skip
        store.load_results(folder)
    loose = tmp_path / "loose"
    loose.mkdir()
    (folder / "part-1-2.parquet").rename(loose / "part-1-2.parquet")
    with pytest.raises(store.SweepFolderError, match=rf"^{loose}: has parts but no manifest.json"):
        store.open_folder(loose, {"hash": "1" * 64, "runs": 4})
    with pytest.raises(store.SweepFolderError, match=rf"^{loose}: no manifest.json: not a sweep's results folder$"):
        store.load_results(loose)
    table = store.load_results(folder)
    assert table["run"].tolist() == [0, 1] and "trajectory.Z" not in table
    times, paths = store.load_trajectories(folder)
    assert times.tolist() == [0.0, 0.5, 1.0] and paths["Z"].tolist() == [[0.0, 0.0, 0.0], [0.0, 0.5, 1.0]]


# -- the report -----------------------------------------------------------------------------------


def test_the_wilson_interval_is_the_closed_form():
    """By hand from the formula (z = 1.959963985, z^2 = 3.841458821, n = 10: z^2 / n = 0.3841458821):
    8 of 10: denominator 1.3841458821; center (0.8 + 0.1920729411) / 1.3841458821 = 0.7167402;
    half (1.959963985 / 1.3841458821) sqrt(0.016 + 0.0096036471) = 1.4160097 x 0.1600114 = 0.2265777:
    [0.4901625, 0.9433179] (the interval usually quoted for 8/10, 0.490 .. 0.943).
    0 of 10: center 0.1920729411 / 1.3841458821 = 0.1387664 = half: [0, 0.2775328]."""
    low, high = report.wilson(8, 10)
    assert low == pytest.approx(0.4901625, abs=2e-7) and high == pytest.approx(0.9433179, abs=2e-7)
    low, high = report.wilson(0, 10)
    assert low == 0.0 and high == pytest.approx(0.2775328, abs=2e-7)
    assert report.wilson(10, 10) == pytest.approx((1 - 0.2775328, 1.0), abs=2e-7)  # the mirror image
    assert all(np.isnan(report.wilson(0, 0)))
    assert report.Z95 == pytest.approx(1.959963984540054, rel=0, abs=0)  # scipy.special.ndtri(0.975)


def test_the_report_of_a_folder_is_its_figures_and_summary_byte_for_byte_again(tmp_path):
    folder = _folder(tmp_path, runs=8)
    store.write_part(folder, store.part_table(_columns(np.arange(0, 5))), 8)
    store.write_part(folder, store.part_table(_columns(np.arange(5, 8))), 8)
    table = store.load_results(folder)
    assert report.success(table).tolist() == [True, False, True, False, True, True, True, False]  # 3, 7 unfinished; 1 crashed
    written = report.report(folder)
    assert [p.name for p in written] == ["success.png", "histograms.png", "sensitivity_overrides.m.png",
                                         "trajectories.png", "summary.txt"]  # fmt: skip
    first = {p.name: p.read_bytes() for p in written}
    assert all(data.startswith(b"\x89PNG") for name, data in first.items() if name.endswith(".png"))
    report.report(folder)
    assert {p.name: p.read_bytes() for p in written} == first
    text = (folder / "summary.txt").read_text()
    low, high = report.wilson(5, 8)
    assert f"success (finished, no crash): 5 of 8 = 62.5%, Wilson 95 % interval {low:.1%} .. {high:.1%}" in text
    assert "outcomes: finished 6, diverged 0, cutoff 0, crashed 1" in text
    assert "max_tilt (rad)" in text and "overrides.m (+1.00)" in text  # max_tilt = 0.1 (m - 0.1): rank order the same


# -- the command line's refusals ------------------------------------------------------------------


@pytest.mark.parametrize("arguments, message", [
    (["nosuch"], ("error: nosuch: no such sweep file, and no shipped sweep of that name (the shipped ones are "
                 "gust_robustness, tutorial_mass_spread)")),
    (["tutorial_mass_sprad"], ('error: tutorial_mass_sprad: no such sweep file, and no shipped sweep of that name '
                              '(did you mean "tutorial_mass_spread"?)')),
    (["tutorial_mass_spread", "--runs", "0"], "error: argument --runs: '0': must be a positive whole number"),
    (["tutorial_mass_spread", "--chunk", "0"], "error: argument --chunk: '0': must be a positive whole number"),
    (["tutorial_mass_spread", "--workers", "two"], "error: argument --workers: 'two' is not a whole number"),
    (["tutorial_mass_spread", "--scheduler", "localhost"],
     "error: --scheduler localhost: give the scheduler's address, e.g. tcp://10.0.0.5:8786"),
    (["tutorial_mass_spread", "--scheduler", "tcp://127.0.0.1:8786", "--workers", "2"],
     "error: --workers sets the size of the LocalCluster; a running cluster (--scheduler) has its own"),
])  # fmt: skip
def test_a_bad_sweep_command_says_what_is_wrong(arguments, message, tmp_path, capsys):
    assert _status(["sweep", *arguments, "--out", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # refused before any folder is made


def _status(arguments: list[str]) -> int:
    """The command's exit status, whether it returns it or argparse exits with it."""
    try:
        return cli.main(arguments)
    except SystemExit as exc:
        return exc.code


def test_the_command_refuses_a_folder_of_another_sweep(spread, tmp_path, capsys):
    folder = tmp_path / "spread"
    store.open_folder(folder, {"sweep": "spread", "hash": "f" * 64, "runs": 12, "seed": 5, "sweep_text": "other"})
    assert cli.main(["sweep", str(spread), "--out", str(tmp_path)]) == 2
    # The error line (a notice of a library being built, or a log line of Dask, may come before it).
    (err,) = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert err.startswith(f"error: {folder}: holds the results of another sweep (spread, hash ffffffffffff; this one is "
                          "spread, hash ")  # fmt: skip
    assert err.endswith(f"the sweep file, the base scenario's file, the part format differ); results of two sweeps do not "
                        f"mix: give another --out, or delete {folder} to run this sweep afresh")  # fmt: skip


def test_a_bad_runs_or_chunk_in_python_is_named(spread, tmp_path):
    with pytest.raises(SweepError, match=r"^runs: the number of runs must be a positive integer, got 0$"):
        runner.run_sweep(spread, tmp_path, runs=0)
    with pytest.raises(SweepError, match=r"^chunk must be a positive integer, got 0$"):
        runner.run_sweep(spread, tmp_path, chunk=0)
    with pytest.raises(SweepError, match=r"^workers must be a positive integer, got -1$"):
        runner.run_sweep(spread, tmp_path, workers=-1)
    assert not any(tmp_path.iterdir())
