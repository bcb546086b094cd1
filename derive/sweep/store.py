"""A sweep's folder: its manifest and its results, one Parquet part per finished chunk of runs.

Layout of ``DIR/<sweep>/`` (``<sweep>`` the sweep file's stem)::

    manifest.json                   what the folder holds: the sweep's content hash and its inputs
    part-<first>-<last>.parquet     runs first .. last (inclusive, zero-padded to one width), one row each
    summary.txt, *.png              the report (derive.sweep.report), rewritten at every run's end

A part's columns, in order: ``run`` (int64, the run's global index), each varied key as the sweep
file names it (``overrides.m``: float64, SI), each metric of :func:`derive.sweep.metrics.metric_names`
(bool flags, float64), and ``trajectory.<axis>`` (fixed-size lists of
:data:`~derive.sweep.metrics.TRAJECTORY_POINTS` float32, the downsampled trajectory of each
referenced axis, at the manifest's ``trajectory_times``). Parts are written by the one process that
runs the sweep (the Dask client), each to a temporary file beside its target (``.part-....tmp``) and
renamed into place (:func:`derive.files.atomic_file`), so a part is whole or absent: a sweep stopped
at any point leaves only whole parts, and the folder never depends on the workers' file systems.

The content hash (:func:`content_hash`) is the SHA-256 of the sweep file's text, the base
scenario's text (a shipped one's or the file's), the number of runs (``--runs`` included), the seed and
the part format: everything that decides which runs there are, what they sample and how they fly. A
sweep run into a folder with the same hash resumes (only the runs in no part are flown); another hash
is refused (:class:`SweepFolderError`), naming what differs, the folder and what to do. The code's
version is written down in the manifest, not hashed: results of a resumed folder come from whichever
version flew each part.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from derive import files

__all__ = [
    "FORMAT", "MANIFEST", "PART", "TRAJECTORY", "SweepFolderError", "chunks", "content_hash", "done_runs",
    "load_results", "load_trajectories", "open_folder", "part_name", "part_table", "parts", "write_part",
]  # fmt: skip

#: The part format: a change of the columns or their meaning changes it, and so every hash.
FORMAT = 1
MANIFEST = "manifest.json"
#: A part's file name: ``part-<first>-<last>.parquet``.
PART = re.compile(r"part-(\d+)-(\d+)\.parquet")
#: The prefix of a downsampled trajectory's column.
TRAJECTORY = "trajectory."
#: What a manifest's hash is made of, and how a difference is told.
_HASHED = {"sweep_text": "the sweep file", "scenario_text": "the base scenario's file", "runs": "the runs",
           "seed": "the seed", "format": "the part format"}  # fmt: skip


class SweepFolderError(ValueError):
    """A results folder that cannot take this sweep: another sweep's, or parts that do not add up."""


def content_hash(sweep_text: str, scenario_text: str, runs: int, seed: int) -> str:
    """The hex SHA-256 of what defines a sweep's runs and flights (the module docstring)."""
    canonical = json.dumps(
        {"format": FORMAT, "sweep_text": sweep_text, "scenario_text": scenario_text, "runs": runs, "seed": seed},
        sort_keys=True, ensure_ascii=False,
    )  # fmt: skip
    return hashlib.sha256(canonical.encode()).hexdigest()


def part_name(first: int, last: int, runs: int) -> str:
    """``part-<first>-<last>.parquet``, both zero-padded to the digits of ``runs - 1`` (parts list in order)."""
    width = len(str(max(runs - 1, 0)))
    return f"part-{first:0{width}d}-{last:0{width}d}.parquet"


def parts(folder: Path) -> list[tuple[int, int, Path]]:
    """The parts of ``folder`` as ``(first, last, path)``, by first run (temporary files are not parts)."""
    found = []
    for path in Path(folder).glob("part-*.parquet"):
        match = PART.fullmatch(path.name)
        if match:
            found.append((int(match[1]), int(match[2]), path))
    return sorted(found)


def open_folder(folder: Path, manifest: Mapping) -> np.ndarray:
    """Make ``folder`` ready for the sweep of ``manifest`` (a dict with at least ``hash`` and the hashed
    inputs): write the manifest into a new or empty folder, or check the one there; returns the runs
    already in its parts (sorted).

    Raises
    ------
    SweepFolderError
        When the folder holds another sweep's manifest (naming what differs), parts without a manifest,
        or parts whose runs overlap or lie outside the sweep.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise SweepFolderError(f"{folder}: exists and is not a folder")
    path = folder / MANIFEST
    found = parts(folder) if folder.is_dir() else []
    if path.is_file():
        try:
            there = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise SweepFolderError(f"{path}: not a sweep manifest ({exc}); delete {folder} to start afresh") from None
        if there.get("hash") != manifest["hash"]:
            differs = [what for key, what in _HASHED.items() if there.get(key) != manifest.get(key)] or ["its hash"]
            raise SweepFolderError(
                f"{folder}: holds the results of another sweep ({there.get('sweep', '?')}, hash "
                f"{str(there.get('hash'))[:12]}; this one is {manifest.get('sweep', '?')}, hash {manifest['hash'][:12]}: "
                f"{', '.join(differs)} differ); results of two sweeps do not mix: give another --out, or delete "
                f"{folder} to run this sweep afresh"
            )
    elif found:
        raise SweepFolderError(
            f"{folder}: has parts but no {MANIFEST}, so which sweep they belong to is unknown; delete {folder} "
            "or give another --out"
        )
    else:
        folder.mkdir(parents=True, exist_ok=True)
        files.write_atomic(path, json.dumps(dict(manifest), indent=1, sort_keys=True) + "\n")
    return done_runs(folder, manifest["runs"])


def done_runs(folder: Path, runs: int) -> np.ndarray:
    """The runs in the parts of ``folder`` (sorted), each checked to be in ``[0, runs)`` and in one part only.

    Raises
    ------
    SweepFolderError
        Naming the parts that overlap, or a part whose rows are not the runs its name says.
    """
    seen: list[np.ndarray] = []
    previous = None
    for first, last, path in parts(folder):
        if previous is not None and first <= previous[1]:
            raise SweepFolderError(
                f"{folder}: parts {previous[2].name} and {path.name} overlap: a run would be in the table twice; "
                "delete one of them (its runs are flown again on the next run of the sweep)"
            )
        if last >= runs:
            raise SweepFolderError(f"{path}: runs up to {last}, but the sweep has {runs}; delete the part")
        run = pq.read_table(path, columns=["run"]).column("run").to_numpy()
        if not np.array_equal(run, np.arange(first, last + 1)):
            raise SweepFolderError(f"{path}: its rows are not the runs {first} to {last} its name says; delete it")
        seen.append(run)
        previous = (first, last, path)
    return np.concatenate(seen) if seen else np.zeros(0, dtype=np.int64)


def chunks(missing: Iterable[int], size: int) -> list[tuple[int, int]]:
    """The chunks ``[start, stop)`` of the runs ``missing`` (sorted, distinct): each contiguous stretch
    of them cut into pieces of ``size`` runs (the last piece of a stretch may be shorter)."""
    out: list[tuple[int, int]] = []
    runs = np.asarray(list(missing), dtype=np.int64)
    if not len(runs):
        return out
    breaks = np.flatnonzero(np.diff(runs) != 1) + 1
    for stretch in np.split(runs, breaks):
        start, stop = int(stretch[0]), int(stretch[-1]) + 1
        out += [(a, min(a + size, stop)) for a in range(start, stop, size)]
    return out


def part_table(columns: Mapping[str, np.ndarray]) -> pa.Table:
    """A part's table from its columns (``run``, samples, metrics: (n,) arrays; trajectories: (n, points))."""
    arrays = {}
    for name, values in columns.items():
        values = np.asarray(values)
        if values.ndim == 2:
            arrays[name] = pa.FixedSizeListArray.from_arrays(pa.array(values.ravel()), values.shape[1])
        else:
            arrays[name] = pa.array(values)
    return pa.table(arrays)


def write_part(folder: Path, table: pa.Table, runs: int) -> Path:
    """Write a part of ``table`` (its ``run`` column contiguous) atomically; returns its path."""
    run = table.column("run").to_numpy()
    path = Path(folder) / part_name(int(run[0]), int(run[-1]), runs)
    with files.atomic_file(path, binary=True) as fh:
        pq.write_table(table, fh)
    return path


def load_results(folder: str | Path, trajectories: bool = False) -> pd.DataFrame:
    """The table of a sweep's folder: one row per run in its parts, sorted by ``run`` (a RangeIndex),
    the columns of the module docstring; the ``trajectory.<axis>`` columns only with ``trajectories``.

    Raises
    ------
    SweepFolderError
        For a folder without a manifest, or parts that overlap (a run twice).
    """
    folder = Path(folder)
    path = folder / MANIFEST
    if not path.is_file():
        raise SweepFolderError(f"{folder}: no {MANIFEST}: not a sweep's results folder")
    manifest = json.loads(path.read_text(encoding="utf-8"))
    done_runs(folder, manifest["runs"])  # the parts add up: no run twice
    tables = []
    for _, _, part in parts(folder):
        names = pq.read_schema(part).names
        tables.append(pq.read_table(part, columns=[c for c in names if trajectories or not c.startswith(TRAJECTORY)]))
    if not tables:
        return pd.DataFrame({"run": pd.Series([], dtype="int64")})
    return pa.concat_tables(tables).to_pandas().sort_values("run", ignore_index=True)


def load_trajectories(folder: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(times (points,) s, ``{axis: (runs, points)}``) of the downsampled trajectories in a folder's
    parts, rows in the order of the runs."""
    folder = Path(folder)
    manifest = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    tables = [pq.read_table(part, columns=[c for c in pq.read_schema(part).names if c.startswith(TRAJECTORY)])
              for _, _, part in parts(folder)]  # fmt: skip
    times = np.asarray(manifest["trajectory_times"])
    if not tables:
        return times, {}
    table = pa.concat_tables(tables)
    out = {}
    for name in table.column_names:
        flat = table.column(name).combine_chunks().flatten().to_numpy(zero_copy_only=False)
        out[name.removeprefix(TRAJECTORY)] = flat.reshape(table.num_rows, len(times))
    return times, out
