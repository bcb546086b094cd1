"""A whole sweep flown chunk by chunk as Dask tasks, its results kept in a folder as they arrive.

:func:`run_sweep` cuts the runs that no part of the folder holds yet into chunks of ``chunk``
consecutive runs, and submits one task per chunk (:func:`fly_chunk`: the chunk's samples, its batch
flown through the compiled engine, its metrics and downsampled trajectories) to a ``dask.distributed``
cluster: by default a :class:`~distributed.LocalCluster` of ``workers`` processes (one per usable
core) with one thread each, or the running cluster at ``scheduler`` (``tcp://HOST:PORT``: one started
by ``dask scheduler`` and ``dask worker``, dask-jobqueue or Dask on Kubernetes). The client (this
process) writes each chunk's part as its result arrives (:mod:`derive.sweep.store`), so the workers
need no access to the results folder, and one writer means no two parts are ever written at once.

What a task carries is the sweep's source (:class:`SweepSource`: the sweep file's text, where its
base scenario is looked for, the runs) and the content hash; a worker parses the sweep once
(kept for its later chunks) and refuses to fly when what it reads hashes otherwise (a worker that
sees another version of a base scenario file). Each chunk flies its runs' own samples and noise
(:meth:`derive.sweep.spec.Sweep.samples`, :meth:`~derive.sweep.spec.Batch.fly`), so the table is the
same, bit for bit, whatever the workers and the chunk size.

Failures. A worker that dies (killed, out of memory, its machine lost) loses only the chunks it was
flying: Dask gives them to another worker, and a chunk's part is written once, when its result first
arrives, so each run is in the table once. A chunk whose workers keep dying is given up after
:data:`ALLOWED_FAILURES` deaths (``distributed.scheduler.allowed-failures``, set for the
LocalCluster; on a cluster of one's own it is the scheduler's setting, 3 by default). An error in a
chunk (a drawn value outside its parameter's range: :class:`~derive.sweep.spec.SweepError`, naming
the run) stops the sweep: the parts written so far stay, and the same sweep resumes from them.
Runs that crash, diverge or cut off are results, not failures of the sweep: the progress bar counts
them as failed runs (not :func:`derive.sweep.report.success`).
"""

from __future__ import annotations

import contextlib
import functools
import importlib.metadata
import logging
import math
import os
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from derive.sim import c_loop
from derive.sim.scenario import SCENARIOS
from derive.sweep import metrics, store
from derive.sweep.spec import SWEEPS, Sweep, SweepError, base_path, parse_sweep, sweep_path
from derive.wording import did_you_mean

__all__ = [
    "ALLOWED_FAILURES", "DEFAULT_CHUNK", "SweepSource", "dask_client", "fly_chunk", "load_results", "run_sweep", "sweep_source",
    "usable_cores",
]  # fmt: skip

#: Runs per task by default (fewer when that leaves a worker without a chunk): a chunk of the
#: tutorial's closed loop (150 s at 1 kHz) flies in about 5 s, long beside the per-task overhead
#: (docs/sweeps.md, the measured figures).
DEFAULT_CHUNK = 100
#: How many worker deaths a chunk may be part of before the LocalCluster's scheduler gives it up.
ALLOWED_FAILURES = 5
load_results = store.load_results


def usable_cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


@dataclass(frozen=True)
class SweepSource:
    """What a worker needs to rebuild a sweep: the file's text and name, the folder its base scenario
    file is looked for in (absolute), and the number of runs (the file's, or an override).

    Attributes
    ----------
    name : the sweep's name (the file's stem), the results folder's name.
    origin : how errors name the file.
    text : the sweep file's text.
    folder : the sweep file's folder, where a base scenario given as a file is read.
    runs : the runs of the sweep.
    """

    name: str
    origin: str
    text: str
    folder: str
    runs: int

    def document(self) -> dict:
        """The sweep file's document with :attr:`runs` in it."""
        return {**tomllib.loads(self.text), "runs": self.runs}

    def scenario_text(self) -> str:
        """The text of the base scenario's file (shipped or beside the sweep)."""
        value = self.document().get("scenario")
        path = base_path(value, Path(self.folder)) if isinstance(value, str) else None
        return path.read_text(encoding="utf-8") if path is not None and path.is_file() else ""

    def hash(self) -> str:
        """:func:`derive.sweep.store.content_hash` of the sweep."""
        return store.content_hash(self.text, self.scenario_text(), self.runs, self.document().get("seed", 0))

    def sweep(self) -> Sweep:
        """The validated sweep (:func:`derive.sweep.spec.parse_sweep`)."""
        return parse_sweep(self.document(), self.origin, self.name, Path(self.folder))


def sweep_source(name_or_path: str | Path, runs: int | None = None) -> SweepSource:
    """The source of a shipped sweep (by name, :data:`~derive.sweep.spec.SWEEPS`) or a sweep file, with
    ``runs`` in place of the file's count when given.

    Raises
    ------
    SweepError
        For a sweep that is neither, a file that is not TOML, or ``runs`` not a positive integer.
    """
    if runs is not None and (isinstance(runs, bool) or not isinstance(runs, int) or runs < 1):
        raise SweepError(f"runs: the number of runs must be a positive integer, got {runs!r}")
    path = sweep_path(name_or_path)
    shipped = str(name_or_path) in SWEEPS
    if not path.is_file():
        hint = did_you_mean(str(name_or_path), SWEEPS)
        raise SweepError(
            f"{name_or_path}: no such sweep file, and no shipped sweep of that name{hint} "
            f"(the shipped ones are {', '.join(SWEEPS)})"
        )
    text = path.read_text(encoding="utf-8")
    origin = path.name if shipped else str(path)
    try:
        count = tomllib.loads(text).get("runs")
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{origin}: not valid TOML: {exc}") from None
    chosen = runs if runs is not None else count
    return SweepSource(path.stem, origin, text, str(path.resolve().parent), chosen)


@functools.lru_cache(maxsize=4)
def _loaded(source: SweepSource, expected: str) -> tuple[Sweep, np.ndarray | None]:
    """The sweep of ``source`` in this process (a worker parses it once), and the whole sample table
    when a chunk cannot be drawn alone (latin, sobol, grid: made once, then sliced).

    Raises
    ------
    SweepError
        When what this process reads hashes otherwise than ``expected`` (the client's).
    """
    seen = source.hash()
    if seen != expected:
        raise SweepError(
            f"{source.origin}: this worker reads another sweep or base scenario (hash {seen[:12]}, the client's "
            f"{expected[:12]}): give the workers the same files at the same paths ({source.folder}), or a shipped "
            f"scenario ({', '.join(SCENARIOS)})"
        )
    sweep = source.sweep()
    return sweep, None if sweep.sampling == "random" else sweep.samples()


def fly_chunk(source: SweepSource, expected: str, start: int, stop: int) -> dict[str, np.ndarray]:
    """Fly runs ``start .. stop - 1`` of a sweep as one batch: the columns of their part
    (:mod:`derive.sweep.store`): ``run``, each varied key, each metric, ``trajectory.<axis>``.

    The task of :func:`run_sweep`, a pure function of its arguments (it runs on any worker, again if
    a worker died).
    """
    sweep, whole = _loaded(source, expected)
    rows = sweep.samples(start, stop) if whole is None else whole[start:stop]
    batch = sweep.scenario_for(rows)
    result = batch.fly()
    columns: dict[str, np.ndarray] = {"run": np.asarray(rows["run"], dtype=np.int64)}
    columns |= {key: np.asarray(rows[key], dtype=np.float64) for key in sweep.keys}
    columns |= batch.metrics(result)
    reference = sweep.scenario.reference()
    paths = metrics.trajectories(result, sweep.scenario.duration, reference)
    columns |= {f"{store.TRAJECTORY}{axis}": values for axis, values in paths.items()}
    return columns


def _manifest(source: SweepSource, sweep: Sweep, digest: str) -> dict:
    """The manifest of the sweep's folder (:mod:`derive.sweep.store`): its hash and hashed inputs,
    what its columns are, the trajectories' times, and (not hashed) the versions that made it."""
    names = metrics.metric_names(sweep.scenario.reference())
    versions = {}
    for package in ("quadcopter-derive", "numpy", "dask", "distributed", "pyarrow"):
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:  # pragma: no cover - a source tree without install
            versions[package] = "unknown"
    return {
        "sweep": source.name, "origin": source.origin, "description": sweep.description, "hash": digest,
        "format": store.FORMAT, "sweep_text": source.text, "scenario_text": source.scenario_text(),
        "runs": source.runs, "seed": sweep.seed, "sampling": sweep.sampling, "scenario": sweep.scenario.name,
        "duration": sweep.scenario.duration, "samples": list(sweep.keys), "metrics": names,
        "trajectory_times": metrics.trajectory_times(sweep.scenario.duration).tolist(), "versions": versions,
    }  # fmt: skip


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int) -> Iterator[object]:
    """A Dask client: of a new LocalCluster of ``workers`` processes, one thread each (each flight in
    one thread: ``QUADCOPTER_SIM_THREADS=1``), or of the running scheduler at ``scheduler``."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        with Client(scheduler, timeout="30s") as client:
            yield client
        return
    with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES}):
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
            scheduler_kwargs={"dashboard_address": ":0"},  # no dashboard; its health routes on a free port
            silence_logs=logging.ERROR, env={c_loop.THREADS_VARIABLE: "1"},
        )  # fmt: skip
    with cluster, Client(cluster) as client:
        yield client


def run_sweep(
    sweep: str | Path,
    out: str | Path,
    workers: int | None = None,
    chunk: int | None = None,
    scheduler: str | None = None,
    runs: int | None = None,
    progress: bool = True,
    *,
    on_part: Callable[[Path], None] | None = None,
) -> pd.DataFrame:
    """Fly a sweep on Dask into ``out/<sweep name>/`` and return its table (:func:`load_results`).

    Parameters
    ----------
    sweep : a shipped sweep's name (:data:`~derive.sweep.spec.SWEEPS`) or a sweep file.
    out : the folder the sweep's results folder goes into (made with its parents).
    workers : the LocalCluster's worker processes (default: one per usable core); not with ``scheduler``.
    chunk : runs per task (default :data:`DEFAULT_CHUNK`, fewer when that leaves a worker idle).
    scheduler : the address of a running Dask scheduler (``tcp://HOST:PORT``); None: a LocalCluster.
    runs : the number of runs instead of the file's (another sample set: a Latin hypercube of another size
        is another hypercube; another folder hash).
    progress : a progress bar on stderr (runs done, failed runs, runs per second).
    on_part : called with each part's path once it is written (an exception raised there stops the sweep,
        as an interrupt would: the parts written stay).

    Returns
    -------
    The table of every run, sorted by run (the columns of :mod:`derive.sweep.store`, trajectories left out).

    Raises
    ------
    SweepError
        A bad sweep, ``workers`` or ``chunk``, or a chunk's error (naming the run).
    derive.sweep.store.SweepFolderError
        When ``out/<sweep>`` holds another sweep's results.
    """
    for name, value in (("workers", workers), ("chunk", chunk)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise SweepError(f"{name} must be a positive integer, got {value!r}")
    if workers is not None and scheduler is not None:
        raise SweepError("workers sets the size of a LocalCluster; a running cluster (scheduler) has its own workers")
    source = sweep_source(sweep, runs)
    digest = source.hash()
    spec = source.sweep()  # validated here, before any cluster starts
    folder = Path(out) / source.name
    done = store.open_folder(folder, _manifest(source, spec, digest))
    missing = np.setdiff1d(np.arange(source.runs), done)
    if len(missing):
        workers = usable_cores() if workers is None and scheduler is None else workers
        size = chunk or max(1, min(DEFAULT_CHUNK, math.ceil(len(missing) / (workers or 1))))
        _fly(source, digest, folder, store.chunks(missing, size), scheduler, workers, progress, on_part, len(done))
    table = store.load_results(folder)
    if len(table) != source.runs:  # pragma: no cover - a part removed while the sweep ran
        raise store.SweepFolderError(f"{folder}: {len(table)} runs in its parts, the sweep has {source.runs}")
    return table


def _fly(source, digest, folder, chunks, scheduler, workers, progress, on_part, done) -> None:
    """Submit one task per chunk and write each part as its result arrives."""
    from distributed import as_completed
    from tqdm import tqdm

    failed = _failures(store.load_results(folder)) if done else 0
    bar = tqdm(total=source.runs, initial=done, unit="run", desc=source.name, disable=not progress, smoothing=0.1)
    with bar, dask_client(scheduler, workers) as client:
        pending = {
            client.submit(fly_chunk, source, digest, a, b, key=f"sweep-{source.name}-{digest[:12]}-{a}-{b}", pure=False)
            for a, b in chunks
        }  # fmt: skip
        try:
            for future in as_completed(list(pending)):
                columns = future.result()  # a chunk's error is raised here, in this process
                pending.discard(future)  # its result is no longer held on the cluster once written
                path = store.write_part(folder, store.part_table(columns), source.runs)
                failed += _failures(columns)
                bar.update(len(columns["run"]))
                bar.set_postfix(failed=failed, refresh=False)
                if on_part is not None:
                    on_part(path)
        finally:
            if pending:  # stopped early: the chunks not written are not flown
                client.cancel(list(pending))


def _failures(columns) -> int:
    """How many runs of a part's columns (or a table) did not succeed (:func:`derive.sweep.report.success`)."""
    from derive.sweep.report import success

    return int(np.count_nonzero(~success(columns)))
