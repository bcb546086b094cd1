"""A sweep's results as figures and a short text: how often it succeeded, how its metrics spread,
what the spread is sensitive to, and the band its trajectories fly in.

:func:`report` writes into a sweep's results folder (:mod:`derive.sweep.store`):

* ``success.png``: the success rate with its Wilson 95 % interval, and the runs by outcome;
* ``histograms.png``: a histogram of each metric that has a finite value (flags left out: they are
  the outcomes);
* ``sensitivity_<key>.png``, one per swept key: each metric against the key's values, with the
  Spearman rank correlation in each panel's title;
* ``trajectories.png``: the 5 %, 50 % and 95 % percentiles over the runs of each referenced axis at
  every time of the downsampled trajectories (:func:`derive.sweep.metrics.trajectories`), the band
  between 5 % and 95 % shaded;
* ``summary.txt``: the same in words (:func:`summary`).

A run succeeds (:func:`success`) when it flew to the scenario's end (``finished``: no cut-off, no
divergence) without a crash (``crashed``: a touchdown faster than the crash speed). The success rate
``k / n`` gets the Wilson score interval (:func:`wilson`), which, unlike ``p +- z sqrt(p (1 - p) / n)``,
stays within [0, 1] and does not shrink to nothing at ``k = 0`` or ``k = n``.

The figures are drawn as :mod:`derive.sim.plots` draws a flight's (matplotlib's default style, the
Agg canvas, a fixed size and dpi, no software stamp: the same table gives byte-identical files),
every one rendered before any file is written, each written atomically.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import matplotlib
import matplotlib.style
import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy import stats

from derive.files import write_atomic
from derive.sim.plots import _RC, DPI, _png
from derive.sweep import store
from derive.sweep.metrics import FLIGHT_METRICS, STEP_METRICS

__all__ = ["PERCENTILES", "Z95", "report", "success", "summary", "wilson"]

#: The standard normal's 97.5 % quantile: a two-sided 95 % interval (scipy.special.ndtri(0.975)).
Z95 = 1.959963984540054
#: The percentile bands of the trajectories.
PERCENTILES = (5.0, 50.0, 95.0)
_FLAGS = ("finished", "diverged", "cutoff", "crashed")
_UNITS = {m.name: m.unit for m in (*FLIGHT_METRICS, *STEP_METRICS)}


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a proportion, ``k`` successes in ``n`` trials::

        p = k / n,  center = (p + z^2 / (2 n)) / (1 + z^2 / n)
        half = z / (1 + z^2 / n) sqrt(p (1 - p) / n + z^2 / (4 n^2))

    (E. B. Wilson, "Probable inference, the law of succession, and statistical inference", J. Am.
    Stat. Assoc. 22 (1927) 209-212), clipped to [0, 1] against rounding; ``(nan, nan)`` for ``n = 0``.
    """
    if n == 0:
        return math.nan, math.nan
    p, z2 = k / n, z * z
    denominator = 1.0 + z2 / n
    center = (p + z2 / (2 * n)) / denominator
    half = z / denominator * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return max(0.0, center - half), min(1.0, center + half)


def success(table: Mapping[str, np.ndarray] | pd.DataFrame) -> np.ndarray:
    """(n,) bool: the runs that flew to the end without a crash (``finished & ~crashed``)."""
    return np.asarray(table["finished"], dtype=bool) & ~np.asarray(table["crashed"], dtype=bool)


def _metrics(table: pd.DataFrame, manifest: Mapping) -> list[str]:
    """The metrics with at least one finite value, flags left out, in the manifest's order."""
    return [m for m in manifest["metrics"] if m not in _FLAGS and np.isfinite(table[m].to_numpy(float)).any()]


def _unit(metric: str) -> str:
    unit = _UNITS.get(metric.rpartition(".")[2], "")
    if unit == "axis":
        return "rad" if metric.split(".")[0] in ("phi", "theta", "psi") else "m"
    return unit


def _label(metric: str) -> str:
    unit = _unit(metric)
    return f"{metric} ({unit})" if unit and unit != "1" else metric


def _sensitivity(table: pd.DataFrame, metric: str, key: str) -> float:
    """Spearman's rank correlation of a metric with a swept key over the runs where it is finite."""
    y, x = table[metric].to_numpy(float), table[key].to_numpy(float)
    keep = np.isfinite(y) & np.isfinite(x)
    if keep.sum() < 3 or np.ptp(y[keep]) == 0 or np.ptp(x[keep]) == 0:
        return math.nan
    return float(stats.spearmanr(x[keep], y[keep]).statistic)


def summary(table: pd.DataFrame, manifest: Mapping) -> str:
    """A short text: the sweep, the success rate with its Wilson interval, the runs by outcome, and
    per metric its median, 5 % and 95 % percentiles and the swept key it follows most (the largest
    Spearman rank correlation in magnitude)."""
    n = len(table)
    ok = int(success(table).sum())
    low, high = wilson(ok, n)
    lines = [
        f"sweep {manifest['sweep']}: {manifest['description'] or manifest['scenario']}",
        (f"{n} of {manifest['runs']} runs of {manifest['scenario']} ({manifest['duration']:g} s each), "
        f"{manifest['sampling']} sampling, seed {manifest['seed']}, hash {manifest['hash'][:12]}"),
        f"success (finished, no crash): {ok} of {n} = {ok / n:.1%}, Wilson 95 % interval {low:.1%} .. {high:.1%}"
        if n else "success: no runs",
        "outcomes: " + ", ".join(f"{flag} {int(np.asarray(table[flag], bool).sum())}" for flag in _FLAGS),
        "",
        f"{'metric':<28} {'5 %':>11} {'median':>11} {'95 %':>11}  most sensitive to (Spearman rho)",
    ]
    keys = list(manifest["samples"])
    for metric in _metrics(table, manifest):
        values = table[metric].to_numpy(float)
        p5, p50, p95 = np.nanpercentile(values, PERCENTILES)
        rho = {key: _sensitivity(table, metric, key) for key in keys}
        finite = {k: r for k, r in rho.items() if np.isfinite(r)}
        follows = max(finite, key=lambda k: abs(finite[k])) if finite else None
        most = f"{follows} ({finite[follows]:+.2f})" if follows else "-"
        lines.append(f"{_label(metric):<28} {p5:>11.4g} {p50:>11.4g} {p95:>11.4g}  {most}")
    return "\n".join(lines) + "\n"


def _figure(size: tuple[float, float], title: str) -> Figure:
    fig = Figure(figsize=size, dpi=DPI)
    FigureCanvasAgg(fig)
    fig.suptitle(title)
    return fig


def _grid(count: int, columns: int = 4) -> tuple[int, int]:
    return max(1, math.ceil(count / columns)), min(columns, max(count, 1))


def _success_figure(table: pd.DataFrame, manifest: Mapping) -> Figure:
    n, ok = len(table), int(success(table).sum())
    low, high = wilson(ok, n)
    fig = _figure((10.0, 4.5), f"{manifest['sweep']}: success rate ({n} runs)")
    left, right = fig.subplots(1, 2, width_ratios=(1, 2))
    rate = ok / n if n else math.nan
    left.bar([0], [rate], width=0.5, color="tab:green")
    left.errorbar([0], [rate], yerr=[[rate - low], [high - rate]], color="k", capsize=8, lw=1.5)
    left.set_xlim(-1, 1)
    left.set_ylim(0, 1.05)
    left.set_xticks([0], ["success"])
    left.set_ylabel("fraction of the runs")
    left.set_title(f"{rate:.1%} (Wilson 95 %: {low:.1%} .. {high:.1%})", fontsize="medium")
    counts = [int(np.asarray(table[flag], bool).sum()) for flag in _FLAGS]
    right.bar(range(len(_FLAGS)), counts, color=["tab:green", "tab:red", "tab:orange", "tab:purple"])
    right.set_xticks(range(len(_FLAGS)), _FLAGS)
    right.set_ylabel("runs")
    right.set_title("runs by outcome", fontsize="medium")
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.12, top=0.85, wspace=0.3)
    return fig


def _histograms(table: pd.DataFrame, manifest: Mapping) -> Figure:
    names = _metrics(table, manifest)
    rows, columns = _grid(len(names))
    fig = _figure((3.2 * columns, 2.6 * rows + 0.6), f"{manifest['sweep']}: metrics over {len(table)} runs")
    axes = np.atleast_1d(fig.subplots(rows, columns, squeeze=False).ravel())
    for ax, metric in zip(axes, names):
        values = table[metric].to_numpy(float)
        finite = values[np.isfinite(values)]
        ax.hist(finite, bins=min(40, max(5, int(math.sqrt(len(finite))))), color="tab:blue")
        ax.set_xlabel(_label(metric), fontsize="small")
        ax.set_title(f"{len(finite)} finite of {len(values)}", fontsize="small")
    for ax in axes[len(names) :]:
        ax.set_visible(False)
    fig.subplots_adjust(left=0.06, right=0.98, bottom=0.08, top=1 - 0.6 / (2.6 * rows + 0.6), hspace=0.6, wspace=0.3)
    return fig


def _sensitivity_figure(table: pd.DataFrame, manifest: Mapping, key: str) -> Figure:
    names = _metrics(table, manifest)
    rows, columns = _grid(len(names))
    fig = _figure((3.2 * columns, 2.6 * rows + 0.6), f"{manifest['sweep']}: each metric against {key}")
    axes = np.atleast_1d(fig.subplots(rows, columns, squeeze=False).ravel())
    x = table[key].to_numpy(float)
    ok = success(table)
    for ax, metric in zip(axes, names):
        y = table[metric].to_numpy(float)
        ax.plot(x[ok], y[ok], ".", ms=2.5, color="tab:blue", label="success")
        if (~ok).any():
            ax.plot(x[~ok], y[~ok], "x", ms=3.5, color="tab:red", label="not")
        ax.set_ylabel(_label(metric), fontsize="small")
        ax.set_xlabel(key, fontsize="small")
        rho = _sensitivity(table, metric, key)
        ax.set_title(f"Spearman rho {rho:+.2f}" if np.isfinite(rho) else "Spearman rho: too few values", fontsize="small")
    for ax in axes[len(names) :]:
        ax.set_visible(False)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.08, top=1 - 0.6 / (2.6 * rows + 0.6), hspace=0.6, wspace=0.45)
    return fig


def _trajectory_figure(times: np.ndarray, paths: Mapping[str, np.ndarray], manifest: Mapping) -> Figure:
    axes_names = list(paths)
    fig = _figure((10.0, 2.4 * len(axes_names) + 0.8), f"{manifest['sweep']}: trajectories, 5-50-95 % over the runs")
    axes = np.atleast_1d(fig.subplots(len(axes_names), 1, squeeze=False, sharex=True).ravel())
    for ax, axis in zip(axes, axes_names):
        values = paths[axis].astype(float)
        counted = np.isfinite(values).any(axis=0)
        bands = np.full((len(PERCENTILES), len(times)), np.nan)
        if counted.any():
            bands[:, counted] = np.nanpercentile(values[:, counted], PERCENTILES, axis=0)
        ax.fill_between(times, bands[0], bands[2], color="tab:blue", alpha=0.3, lw=0, label="5 % .. 95 %")
        ax.plot(times, bands[1], color="tab:blue", lw=1.2, label="median")
        ax.set_ylabel(f"{axis} ({'rad' if axis in ('phi', 'theta', 'psi') else 'm'})")
        ax.legend(loc="upper right")
    axes[-1].set_xlabel("t (s)")
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.6 / fig.get_figheight(), top=1 - 0.5 / fig.get_figheight())
    return fig


def report(folder: str | Path, table: pd.DataFrame | None = None) -> list[Path]:
    """Write the figures and ``summary.txt`` of a sweep's folder (the module docstring); returns the
    files in the order written. ``table``: the folder's :func:`~derive.sweep.store.load_results`,
    read when not given."""
    import json

    folder = Path(folder)
    manifest = json.loads((folder / store.MANIFEST).read_text(encoding="utf-8"))
    table = store.load_results(folder) if table is None else table
    times, paths = store.load_trajectories(folder)
    with matplotlib.style.context("default"), matplotlib.rc_context(_RC):
        drawn = {"success.png": _success_figure(table, manifest), "histograms.png": _histograms(table, manifest)}
        for key in manifest["samples"]:
            drawn[f"sensitivity_{key}.png"] = _sensitivity_figure(table, manifest, key)
        if paths:
            drawn["trajectories.png"] = _trajectory_figure(times, paths, manifest)
        encoded = {name: _png(fig) for name, fig in drawn.items()}
    written = [write_atomic(folder / name, data) for name, data in encoded.items()]
    written.append(write_atomic(folder / "summary.txt", summary(table, manifest)))
    return written
