"""Sweep throughput (``make bench``): a sweep on the Dask LocalCluster beside the batch engine in one thread.

The sweep: the companion tutorial's closed loop (the shipped ``tutorial_closed_loop``: ``table6_x``
under the tutorial's PID, the plant and the controller at 1 kHz) cut to 10 s, with the spread of the
shipped ``tutorial_mass_spread`` (mass and inertias +-10 %, ``b`` 0-10 % low), ``RUNS`` runs in chunks
of ``CHUNK``, written to build/bench/sweep/ and flown by :func:`derive.sweep.runner.run_sweep` on its
LocalCluster (as it makes its own: one worker process per usable core, one thread each) into a fresh
folder: the wall time from the cluster's start to the table (every worker's first import included),
the steady throughput between the arrival of the part that completes the first wave (one chunk per
worker) and the last part, and the workers' CPU seconds per chunk.

Beside it, in this process with one thread (``QUADCOPTER_SIM_THREADS=1``, as every worker flies): one
chunk's batch flown alone (:meth:`~derive.sweep.spec.Batch.fly`, the vehicle steps per second of the
batch engine) and the whole task (:func:`~derive.sweep.runner.fly_chunk`: samples, flight, metrics,
trajectories). And ``workers`` processes without Dask, started together, each flying chunks of its
own in one thread (:func:`concurrent`): what the cores give when they all fly at once (on a machine
whose cores share caches, memory bandwidth or a host, less than ``workers`` x one alone). The Dask
overhead per chunk is the time a worker spends per chunk in the steady window (workers x window /
chunks) less a chunk's time in those concurrent processes, and in CPU time (which other work on a
shared machine does not inflate): a worker's CPU seconds per chunk less the task's in this process.

Sizes from the environment: ``QUADCOPTER_BENCH_SWEEP_RUNS`` (default 10000) and
``QUADCOPTER_BENCH_SWEEP_CHUNK`` (default 250). ``python -m bench.sweepbench`` prints the results as JSON.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FOLDER = ROOT / "build" / "bench" / "sweep"
RUNS = int(os.environ.get("QUADCOPTER_BENCH_SWEEP_RUNS", "10000"))
CHUNK = int(os.environ.get("QUADCOPTER_BENCH_SWEEP_CHUNK", "250"))
DURATION = 10.0
RATE = 1000.0


def _files(runs: int) -> Path:
    """build/bench/sweep/: the 10 s scenario and the sweep of ``runs`` runs; returns the sweep file."""
    from derive.sim.scenario import scenario_path
    from derive.sweep.spec import sweep_path

    FOLDER.mkdir(parents=True, exist_ok=True)
    scenario = scenario_path("tutorial_closed_loop").read_text(encoding="utf-8")
    if "duration = 150.0\n" not in scenario:
        raise RuntimeError("bench: tutorial_closed_loop no longer says duration = 150.0; update bench/sweepbench.py")
    (FOLDER / "tutorial_10s.toml").write_text(scenario.replace("duration = 150.0\n", f"duration = {DURATION}\n"))
    sweep = sweep_path("tutorial_mass_spread").read_text(encoding="utf-8")
    sweep = sweep.replace('scenario = "tutorial_closed_loop"', 'scenario = "tutorial_10s.toml"')
    sweep = sweep.replace("runs = 1000\n", f"runs = {runs}\n")
    path = FOLDER / "tutorial_spread_10s.toml"
    path.write_text(sweep, encoding="utf-8")
    return path


@contextlib.contextmanager
def _one_thread():
    from derive.sim import c_loop

    before = os.environ.get(c_loop.THREADS_VARIABLE)
    os.environ[c_loop.THREADS_VARIABLE] = "1"
    try:
        yield
    finally:
        if before is None:
            del os.environ[c_loop.THREADS_VARIABLE]
        else:
            os.environ[c_loop.THREADS_VARIABLE] = before


def single_process(path: Path, chunk: int, repeats: int = 3) -> dict:
    """One chunk in this process, one thread: the batch's flight alone, and the whole task."""
    from derive.sweep import runner

    source = runner.sweep_source(path)
    digest = source.hash()
    with _one_thread():
        runner.fly_chunk(source, digest, 0, 8)  # parsed and the library loaded, not timed
        sweep, _ = runner._loaded(source, digest)
        batch = sweep.scenario_for(sweep.samples(0, chunk))
        flights, tasks, cpu = [], [], []
        for _ in range(repeats):
            started = time.perf_counter()
            batch.fly()
            flights.append(time.perf_counter() - started)
            started, cpu_started = time.perf_counter(), _cpu_seconds()
            runner.fly_chunk(source, digest, 0, chunk)
            tasks.append(time.perf_counter() - started)
            cpu.append(_cpu_seconds() - cpu_started)
    steps = chunk * DURATION * RATE
    return {"chunk": chunk, "flight_seconds": flights, "task_seconds": tasks, "task_cpu": cpu,
            "steps_per_s": steps / statistics.median(flights), "task_median": statistics.median(tasks),
            "task_cpu_median": statistics.median(cpu)}  # fmt: skip


def concurrent(path: Path, chunk: int, workers: int, repeats: int = 3) -> dict:
    """``workers`` processes (``python -m bench.sweepbench alone``) loaded, then started at one instant,
    each flying ``repeats`` whole tasks of ``chunk`` runs in one thread: the seconds per task of each."""
    import subprocess
    import sys

    start = time.time() + 15.0  # every process loaded and waiting by then
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    processes = [subprocess.Popen([sys.executable, "-m", "bench.sweepbench", "alone", str(path), str(chunk), str(repeats),
                                   repr(start)], cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)
                 for _ in range(workers)]
    tasks = [json.loads(p.communicate(timeout=600)[0]) for p in processes]
    per_task = statistics.median(s for seconds in tasks for s in seconds)
    return {"task_seconds": tasks, "task_median": per_task, "steps_per_s": workers * chunk * DURATION * RATE / per_task}


def _alone(path: str, chunk: int, repeats: int, start: float) -> list[float]:
    """One of :func:`concurrent`'s processes: the seconds of each task, timed from ``start`` (epoch s)."""
    from derive.sweep import runner

    source = runner.sweep_source(path)
    digest = source.hash()
    with _one_thread():
        runner.fly_chunk(source, digest, 0, 8)
        time.sleep(max(0.0, start - time.time()))
        seconds = []
        for _ in range(repeats):
            started = time.perf_counter()
            runner.fly_chunk(source, digest, 0, chunk)
            seconds.append(time.perf_counter() - started)
    return seconds


def _cpu_seconds() -> float:
    """The CPU time (user + system, s) of this process (a worker's, through ``client.run``)."""
    times = os.times()
    return times.user + times.system


def on_cluster(path: Path, runs: int, chunk: int, workers: int) -> dict:
    """The sweep on a LocalCluster as run_sweep makes its own (``derive.sweep.runner.dask_client``) into a
    fresh folder: wall time from the cluster's start, part arrival times, and the workers' CPU seconds
    over the sweep (each worker warmed by a small chunk first: its imports are not counted)."""
    from derive.sweep import runner

    out = FOLDER / "out"
    shutil.rmtree(out, ignore_errors=True)
    source = runner.sweep_source(path)
    arrivals: list[float] = []
    started = time.perf_counter()
    with runner.dask_client(None, workers) as client:
        client.run(runner.fly_chunk, source, source.hash(), 0, 8)  # every worker's imports, not in its CPU count
        cpu = client.run(_cpu_seconds)
        sweep_started = time.perf_counter()
        table = runner.run_sweep(path, out, chunk=chunk, scheduler=client.scheduler.address, progress=False,
                                 on_part=lambda _: arrivals.append(time.perf_counter() - sweep_started))  # fmt: skip
        cpu = sum(after - cpu[worker] for worker, after in client.run(_cpu_seconds).items())
    wall = time.perf_counter() - started
    if len(table) != runs or not table["finished"].all():
        raise RuntimeError(f"bench: the sweep's table has {len(table)} runs, {int(table['finished'].sum())} finished")
    parts = len(arrivals)
    window = arrivals[-1] - arrivals[workers - 1] if parts > workers else float("nan")
    steady_runs = runs - chunk * workers
    return {"wall": wall, "sweep_wall": arrivals[-1], "arrivals": arrivals, "parts": parts, "window": window,
            "steady_steps_per_s": steady_runs * DURATION * RATE / window,
            "overall_steps_per_s": runs * DURATION * RATE / wall,
            "worker_seconds_per_chunk": workers * window / (parts - workers), "worker_cpu_per_chunk": cpu / parts,
            "load": os.getloadavg()}  # fmt: skip


def benchmark(runs: int = RUNS, chunk: int = CHUNK) -> dict:
    """Everything above, for results.json."""
    from derive.sweep.runner import usable_cores

    workers = usable_cores()
    path = _files(runs)
    alone = single_process(path, chunk)
    print(f"bench: sweep, one chunk of {chunk} alone: {alone['steps_per_s']:,.0f} vehicle steps/s", flush=True)
    together = concurrent(path, chunk, workers)
    print(f"bench: sweep, {workers} processes at once without Dask: {together['steps_per_s']:,.0f} vehicle steps/s",
          flush=True)  # fmt: skip
    swept = on_cluster(path, runs, chunk, workers)
    ideal = workers * alone["steps_per_s"]
    out = {
        "runs": runs, "chunk": chunk, "workers": workers, "duration": DURATION, "rate": RATE, "single": alone,
        "concurrent": together, "cluster": swept, "ratio": swept["steady_steps_per_s"] / ideal,
        "ratio_concurrent": swept["steady_steps_per_s"] / together["steps_per_s"],
        "overhead_per_chunk": swept["worker_seconds_per_chunk"] - together["task_median"],
        "cpu_overhead_per_chunk": swept["worker_cpu_per_chunk"] - alone["task_cpu_median"],
    }  # fmt: skip
    print(f"bench: sweep, {runs} runs on {workers} workers: {swept['wall']:.1f} s, steady "
          f"{swept['steady_steps_per_s']:,.0f} vehicle steps/s = {out['ratio']:.2f} x {workers} x one thread, "
          f"{out['ratio_concurrent']:.2f} x {workers} processes at once; "
          f"Dask overhead {1e3 * out['overhead_per_chunk']:.0f} ms per chunk (wall), "
          f"{1e3 * out['cpu_overhead_per_chunk']:.0f} ms (a worker's CPU); load {swept['load']}", flush=True)  # fmt: skip
    return out


if __name__ == "__main__":
    import sys

    if sys.argv[1:2] == ["alone"]:
        print(json.dumps(_alone(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5]))))
    else:
        print(json.dumps(benchmark(), indent=1))
