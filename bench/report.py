"""docs/benchmarks.md from the results of bench/run.py: every value formatted here, the tables arranged
by templates/bench/benchmarks.md.j2.

:func:`markdown` turns the results into plain rows of formatted cells and renders them with the
project's one Jinja environment (:func:`derive.render.environment`). The template lays out the
tables around hand-written text, which computes nothing; what bounds each missed target is a
hand-written section (templates/bench/bounds.md). The diagnosis behind it (floors, instruction
counts) is bench/diagnose.py's, printed by ``python -m bench.run --diagnose``, not on the page.
The columns are the benchmarked functions recorded in the results (:data:`bench.sources.BENCHED`
at the time of the run).
"""

from __future__ import annotations

import statistics
import textwrap
import time
from pathlib import PurePath

from derive.render import environment

__all__ = ["NOISE", "TARGETS", "markdown", "targets", "timing"]

TEMPLATE = "bench/benchmarks.md.j2"
ORDER = ("ours", "sympy", "casadi", "casadi_cse", "symforce", "symforce_cm", "floor", "stores", "empty")
OTHERS = ("sympy", "casadi", "casadi_cse", "symforce", "symforce_cm")  # "best other" (not the floor)
SHORT = {
    "sympy": "SymPy", "casadi": "CasADi", "casadi_cse": "CasADi cse", "symforce": "SymForce",
    "symforce_cm": "SymForce column-major",
}  # fmt: skip
#: Who is compiled how, in the flags table: the implementations of the C tables by key.
BUILT = {
    "ours": "ours", "sympy": "SymPy's printer", "casadi": "CasADi (both configurations)",
    "symforce": "SymForce (both layouts, its symbolic step)", "floor": "the floors",
}  # fmt: skip
#: SymForce at its best: the faster of its row-major (transposed) and column-major (Eigen's own) outputs.
SYMFORCE = ("symforce", "symforce_cm")
PRECISIONS = ("double", "float")
#: Relative distance to a target's limit that one run cannot resolve on a shared 2-core machine.
NOISE = 0.05
#: Each target's short name in the targets table and its limit (the page defines each in full).
TARGETS = {
    "floor": ("`f` / sin/cos floor", "<= 1.05"),
    "jacobians": ("`jacobians` / SymForce", "<= 0.9"),
    "jacobians_sparse": ("`jacobians_sparse` / SymForce (reported)", "<= 0.9"),
    "f_and_jacobians": ("`f_and_jacobians` / (`f` + `jacobians`)", "<= 0.8"),
    "rk4": ("`rk4` / SymForce's symbolic step", "<= 0.85"),
    "float_jacobians": ("float `jacobians` / SymPy's printer", "<= 1.0"),
    "python": ("Python `f` / SymForce's Python", "<= 0.5"),
    "python_rk4": ("Python `rk4` / (4 x its `f`)", "<= 1.0"),
    "numpy": ("numpy batch `f`, ns per state", "< 100"),
    "derive": ("`make derive`, all models", "< 10 s"),
    "mcu": ("Cortex-M4F float `f` + `jacobians` + `rk4`", "< 2 KiB"),
}
#: A table cell longer than this (the op counts of a step) becomes a numbered note under its table.
LONG_CELL = 40
#: Width of the notes under the tables.
WIDTH = 100


def _ns(v: float) -> str:
    return f"{v:.1f}" if v < 1000 else f"{v:,.0f}"


def _us(seconds: float) -> str:
    return f"{seconds * 1e6:.2f} us"


def timing(c: dict, key: str, precision: str, function: str) -> float | None:
    """The median ns per call of one implementation, precision and function, None if not timed."""
    entry = c["timings"].get(f"{key}/{precision}/{function}")
    return entry["median"] if entry else None


def best_other(
    c: dict, precision: str, function: str, keys: tuple[str, ...] = OTHERS
) -> tuple[float, str] | None:
    """(median ns, key) of the fastest of ``keys`` at one function, None if none was timed."""
    values = [(timing(c, k, precision, function), k) for k in keys]
    values = [(v, k) for v, k in values if v is not None]
    return min(values) if values else None


def _cells(c: dict, key: str, precision: str, functions: list[str]) -> list[str]:
    """One table row's cells: ns per call of ``key``'s functions, each with its ratio to ours (ours in bold)."""
    cells = []
    for fn in functions:
        v, ours = timing(c, key, precision, fn), timing(c, "ours", precision, fn)
        cells.append("" if v is None else f"**{_ns(v)}**" if key == "ours" else f"{_ns(v)} ({v / ours:.2f})")
    return cells


def _c_table(c: dict, precision: str, functions: list[str]) -> dict:
    """Rows of label and cells (ns, ratio to ours), and the "ours / best other" row."""
    rows = []
    for key in ORDER:
        label = c["labels"].get(f"{key}/{precision}")
        if label is not None:
            rows.append({"label": label, "cells": _cells(c, key, precision, functions)})
    best = [(timing(c, "ours", precision, fn), best_other(c, precision, fn)) for fn in functions]
    ratio = [f"**{ours / b[0]:.2f}** (vs {SHORT[b[1]]})" if b else "" for ours, b in best]
    return {"rows": rows, "ratio": ratio}


def _spread(results: dict) -> float:
    """Largest interquartile range relative to its median over every C timing, at every level."""
    return max(
        (t["q3"] - t["q1"]) / t["median"]
        for level in results["levels"].values()
        for c in level.values()
        for t in c["timings"].values()
    )


def _target(kind: str, where: str, measured: float, limit: float, shown: str, reported: bool = False, **at: str) -> dict:
    """One row of the targets table. ``reported``: measured against the limit for information, not a
    target. ``at`` (model ``name``, ``precision``, ``level``) says where in the results it was measured,
    for bench/diagnose.py."""
    met, ratio = measured <= limit, measured / limit
    noisy = " (within noise)" if abs(ratio - 1) < NOISE else ""
    share = lambda v: f"{v:.0%}" if v >= 0.005 else f"{v:.1%}" if v >= 0.0005 else "<0.1%"  # not "0%"
    margin = (f"{share(1 - ratio)} below" if met else f"{share(ratio - 1)} above") + noisy
    result = "met" if met else "over (reported)" if reported else "**missed**"
    title, bound = TARGETS[kind]
    return {
        "kind": kind, "title": title, "limit": bound, "where": where, "shown": shown, "met": met, "reported": reported,
        "result": result, "margin": margin, "measured": measured, "bound": limit, **at,
    }  # fmt: skip


def _c_targets(name: str, timed: dict, precision: str, level: str) -> list[dict]:
    """The C targets of one model, precision and optimization level (``timed``: the model's timings at
    ``level``); the floor one at -O2 only (the floor's own code changes with the level as much as
    ours), and only where there is a floor."""
    m = lambda fn, key="ours": timing(timed, key, precision, fn)
    where, out = f"{name}, {precision}, {level}", []
    at = {"name": name, "precision": precision, "level": level}
    floor_f = m("f", "floor")
    if floor_f is not None and level == "-O2":
        r = m("f") / floor_f
        out.append(_target("floor", where, r, 1.05, f"{_ns(m('f'))} / {_ns(floor_f)} ns = {r:.3f}", **at))
    sf, _ = best_other(timed, precision, "jacobians", SYMFORCE)
    r = m("jacobians") / sf
    out.append(_target("jacobians", where, r, 0.9, f"{_ns(m('jacobians'))} / {_ns(sf)} ns = {r:.2f}", **at))
    sparse, sf_sparse = m("jacobians_sparse"), m("jacobians_sparse", "symforce")
    if sparse is not None and sf_sparse is not None:
        r = sparse / sf_sparse
        shown = f"{_ns(sparse)} / {_ns(sf_sparse)} ns = {r:.2f}"
        out.append(_target("jacobians_sparse", where, r, 0.9, shown, reported=True, **at))
    f, jac, fj = m("f"), m("jacobians"), m("f_and_jacobians")
    r = fj / (f + jac)
    shown = f"{_ns(fj)} / ({_ns(f)} + {_ns(jac)}) ns = {r:.2f}"
    out.append(_target("f_and_jacobians", where, r, 0.8, shown, **at))
    sf, rk4 = m("rk4", "symforce"), m("rk4")
    out.append(_target("rk4", where, rk4 / sf, 0.85, f"{_ns(rk4)} / {_ns(sf)} ns = {rk4 / sf:.2f}", **at))
    if precision == "float":
        plain = m("jacobians", "sympy")
        r = m("jacobians") / plain
        shown = f"{_ns(m('jacobians'))} / {_ns(plain)} ns = {r:.2f}"
        out.append(_target("float_jacobians", where, r, 1.0, shown, **at))
    return out


def targets(results: dict) -> list[dict]:
    """Every row of the targets table, in the page's order."""
    rows = [
        t
        for level, timed in results["levels"].items()
        for name in results["c"]
        for precision in PRECISIONS
        for t in _c_targets(name, timed[name], precision, level)
    ]
    for name, py in results["python"].items():
        sf = py["symforce_process"]["results"]
        ours, theirs = sf["ours/f"]["median"], sf["symforce/f"]["median"]
        shown = f"{_us(ours)} / {_us(theirs)} = {ours / theirs:.2f}"
        rows.append(_target("python", name, ours / theirs, 0.5, shown, name=name))
        step, f = py["per_call"]["ours/rk4"]["median"], py["per_call"]["ours/f"]["median"]
        shown = f"{_us(step)} / (4 x {_us(f)}) = {step / (4 * f):.2f}"
        rows.append(_target("python_rk4", name, step / (4 * f), 1.0, shown, name=name))
        v = py["batch"]["results"]["ours_numpy/f"]["median"] / py["batch"]["n"] * 1e9
        rows.append(_target("numpy", f"{name}, N = {py['batch']['n']:,}", v, 100.0, f"{v:.1f}", name=name))
    g = results["generation"]["median"]
    rows.append(_target("derive", f"{results['machine']['cores']} cores", g, 10.0, f"{g:.1f} s"))
    first_level = next(iter(results["mcu_levels"]))  # -Os: the 2 KiB budget is for a size build
    for level, sizes in results["mcu_levels"].items():
        for name, m in sizes.items():
            size, per = m["ours"]["f_jac_rk4"], m["ours"]["per_function"]
            shown = f"{size} bytes (" + " + ".join(str(per[k]) for k in results["mcu_target"]) + ")"
            reported = name != next(iter(sizes)) or level != first_level
            rows.append(_target("mcu", f"{name}, {level}", size, 2048.0, shown, reported, name=name, level=level))
    return rows


def _python(name: str, py: dict, functions: list[str]) -> dict:
    """The Python tables of one model: per call (and beside SymForce's Python, in its process), batches."""
    labels = {
        "ours": "ours: generated Python (`math`, lists)", "lambdify": "SymPy `lambdify` (`math`, lists)",
        "casadi": "CasADi Function (compiled), numpy in, DM out",
        "ours_sf": "ours, in the .venv-bench process beside SymForce",
        "symforce": "SymForce Python backend (numpy arrays in and out)",
        "ours_numpy": f"ours: `generated/python/{name}_numpy.py`",
        "casadi_batch": "CasADi mapped Function (`evaluate_batch`, numpy in and out)",
        "lambdify_numpy": "SymPy `lambdify` (numpy): `derive.reference`, RK4 around its f",
    }  # fmt: skip
    pc, sf = py["per_call"], py["symforce_process"]["results"]
    per_call = []
    for key in ("ours", "lambdify", "casadi"):
        cells = []
        for fn in functions:
            v, ours = pc.get(f"{key}/{fn}"), pc.get(f"ours/{fn}")
            ratio = (
                "" if key == "ours" or v is None or ours is None else f" ({v['median'] / ours['median']:.2f})"
            )
            cells.append(
                "" if v is None else f"**{_us(v['median'])}**" if key == "ours" else _us(v["median"]) + ratio
            )
        per_call.append({"label": labels[key], "cells": cells})
    sf_functions = [fn for fn in functions if f"symforce/{fn}" in sf]
    symforce = [
        {
            "label": labels["ours_sf" if key == "ours" else key],
            "cells": [
                _us(sf[f"{key}/{fn}"]["median"])
                + ("" if key == "ours" else f" ({sf[f'symforce/{fn}']['median'] / sf[f'ours/{fn}']['median']:.2f})")
                for fn in sf_functions
            ],
        }
        for key in ("ours", "symforce")
    ]
    b, n = py["batch"]["results"], py["batch"]["n"]
    batch = [
        {
            "label": labels[key],
            "cells": [
                f"{b[f'{key}/{fn}']['median'] / n * 1e9:.1f}" if f"{key}/{fn}" in b else ""
                for fn in functions
            ],
        }
        for key in ("ours_numpy", "casadi_batch", "lambdify_numpy")
    ]
    return {
        "name": name,
        "per_call": per_call,
        "symforce": symforce,
        "sf_functions": sf_functions,
        "batch": batch,
        "n": f"{n:,}",
    }


def _trajectory(name: str, tr: dict) -> dict:
    r, steps = tr["results"], tr["steps"]
    rows = {
        k: {
            "ms": f"{v['median'] * 1e3:.2f}",
            "us": f"{v['median'] / steps * 1e6:.3f}",
            "ratio": f"{v['median'] / r['c']['median']:.1f}",
        }
        for k, v in r.items()
    }
    return {"name": name, "steps": f"{steps:,}", "rows": rows}


def _mcu(name: str, m: dict, functions: list[str]) -> dict:
    o, c = m["ours"], m["casadi"]
    return {
        "name": name,
        "per_function": [
            (fn, o["per_function"][fn], c["per_function"].get(fn, "")) for fn in functions if fn in o["per_function"]
        ],
        "target": (o["f_jac_rk4"], c["f_jac_rk4"]),
        "linked": (o["linked"]["text"], c["linked"]["text"]),
        "undefined": (", ".join(o["undefined"]), ", ".join(c["undefined"])),
        "aeabi_d": tuple(f"{len(x['aeabi_d'])} / {len(x['linked']['aeabi_d'])}" for x in (o, c)),
        "soft_double": tuple(f"{len(x['soft_double'])} / {len(x['linked']['soft_double'])}" for x in (o, c)),
    }


def _stack(entry: dict, functions: list[str]) -> str:
    """Stack bytes of one function: its depth, with its own frame and the callees where it calls
    another of the model's ``functions`` (at -Os the float rk4 calls f)."""
    ours = [c for c in entry["calls"] if c in functions]
    shown = f"{entry['stack']} ({entry['frame']} + {', '.join(ours)})" if ours else str(entry["stack"])
    return shown + ("" if entry["qualifier"] == "static" else f" ({entry['qualifier']})")


def _ops_cell(text: str, notes: list[str]) -> str:
    """An op count as a table cell; a long one (a step's) goes into ``notes`` and the cell refers to it."""
    if len(text) <= LONG_CELL:
        return text
    if text not in notes:
        notes.append(text)
    return f"see note {notes.index(text) + 1}"


def _notes(notes: list[str]) -> list[str]:
    """The numbered notes under a table, wrapped."""
    return [textwrap.fill(f"{i}. {n}", WIDTH, subsequent_indent="   ") for i, n in enumerate(notes, 1)]


def _both(ops: dict, fn: str) -> str:
    """One op count of our two precisions: the same text once, or "double: ...; float: ..."."""
    double, single = ops["double"][fn], ops["float"][fn]
    return double if double == single else f"double: {double}; float: {single}"


def _real_world(name: str, r: dict, levels: list[str]) -> dict:
    """One table of a real-world model: a row per function it has, ours only."""
    rows, notes = [], []
    for fn in r["functions"]:
        ops = _both(r["ops"], fn)
        times = [r["timings"].get(f"{precision}/{fn}") for precision in PRECISIONS]
        rows.append({
            "function": fn,
            "ops": _ops_cell(ops, notes),
            "ns": [_ns(t["median"]) if t else "not timed" for t in times],
            "bytes": [str(r["mcu"][level][fn]["bytes"]) for level in levels],
            "stack": [_stack(r["mcu"][level][fn], r["functions"]) for level in levels],
        })  # fmt: skip
    total = [str(sum(v["bytes"] for v in r["mcu"][level].values())) for level in levels]
    summary = [
        name, str(r["dims"]["NX"]), str(r["dims"]["NU"]), str(r["dims"]["NP"]), str(r["dims"]["NY"]),
        ", ".join(r["options"]), r["airframe"], str(r["trig_calls"]),
    ]  # fmt: skip
    return {"name": name, "summary": summary, "rows": rows, "notes": _notes(notes), "total": total}


def _real_world_context(results: dict) -> dict:
    real = results.get("real_world", {})
    if not real:
        return {"real_world": []}
    levels = list(next(iter(real.values()))["mcu"])
    timings = [t for r in real.values() for t in r["timings"].values()]
    worst = {
        p: max(e for r in real.values() for k, e in r["errors"].items() if k.startswith(p)) for p in PRECISIONS
    }
    library = sorted(
        {
            c
            for r in real.values()
            for sizes in r["mcu"].values()
            for v in sizes.values()
            for c in v["calls"]
            if c not in r["functions"]
        }
    )
    run = [
        ("interleaved repeats per timing (the base section's in the run table)", str(results["args"]["real_repeats"])),
        ("largest interquartile range of a timing, of its median", f"{max((t['q3'] - t['q1']) / t['median'] for t in timings):.0%}"),
        ("largest relative error against the reference, double / float", f"{worst['double']:.1e} / {worst['float']:.1e}"),
        ("seconds of the run spent here (mostly building harnesses, reference and op counts)", f"{results['real_world_seconds']:.0f}"),
        ("library routines called, not counted in the stack", ", ".join(library)),
    ]  # fmt: skip
    return {
        "real_world": [_real_world(name, r, levels) for name, r in real.items()],
        "real_levels": levels,
        "real_run": run,
    }


def _flight_context(results: dict) -> dict:
    """The firmware loop's instructions per call (:func:`bench.mcu.flight_instructions`), where the run
    counted them."""
    flight = results.get("mcu_flight")
    if not flight:
        return {"flight": []}
    rows = []
    for name, r in flight.items():
        for function, f in r["functions"].items():
            rows.append((f"{name}, `{r['level']}`", f"`{function}` ({f['what']})", str(f["calls"]), f"**{f['mean']:.0f}**",
                         str(f["min"]), str(f["max"]), str(f["bytes"])))  # fmt: skip
        if r.get("estimator"):
            f = r["functions"]
            step = f[f"{name.split()[0]}_ekf_f32_predict"]["mean"] + f[f"{name.split()[0]}_ekf_f32_update_imu"]["mean"]
            rows.append((f"{name}, `{r['level']}`", "one EKF step: prediction + IMU update (target: at most 33,600)", "",
                         f"**{step:.0f}**", "", "", f"{r['ekf_bytes']} (every EKF function)"))  # fmt: skip
        rows.append((f"{name}, `{r['level']}`", "the loop itself (references, log, checks)", "", str(r["loop"]), "", "", ""))
        rows.append((f"{name}, `{r['level']}`", "the whole flight (.text of the image)", "", str(r["total"]), "", "", str(r["text"])))
    return {"flight": rows, "flight_qemu": next(iter(flight.values()))["qemu"]}


def _ekf_context(results: dict) -> dict:
    """The EKF's covariance prediction (bench/ekfbench.py): ns per call of each implementation."""
    ekf = results.get("ekf")
    if not ekf:
        return {"ekf": []}
    rows = []
    for name, m in ekf["models"].items():
        for impl, t in m["timings"].items():
            ops = {"ours": m["ours_ops"], "SymForce": m["symforce_ops"]}.get(impl, "")
            bold = "**" if impl == "ours" else ""
            rows.append((f"{name} (NE = {m['ne']})", impl, f"{bold}{t['double']:.0f}{bold}", f"{bold}{t['float']:.0f}{bold}",
                         str(ops), f"{m['errors'][f'{impl}, double']:.1e}, {m['errors'][f'{impl}, float']:.1e}"))  # fmt: skip
        rows.append((f"{name} (NE = {m['ne']})", "ours / SymForce", f"**{m['ratio']['double']:.2f}**",
                     f"**{m['ratio']['float']:.2f}**", "", ""))  # fmt: skip
    return {"ekf": rows, "ekf_numbers": {"symforce": ekf["symforce"], "level": ekf["level"]}}


def _simulation_context(results: dict) -> dict:
    sim = results.get("simulation")
    if not sim:
        return {"simulation": []}
    single, batch = sim["single"], sim["batch"]
    rows = [
        (f"one vehicle, 10 s at 1 kHz (median of {len(single['seconds'])}: "
         + ", ".join(f"{s:.3f}" for s in single["seconds"]) + " s)",
         f"{single['median']:.3f} s", f"{1e6 * single['median'] / 10_000:.1f} us"),
        (f"{batch['n']} vehicles, 10 s at 1 kHz in one batch (1e7 vehicle steps)", f"{batch['median']:.2f} s",
         f"{batch['steps_per_s']:,.0f} vehicle steps/s"),
        ("the compiled batch `f` alone, 1e5 states per call", "", f"{sim['f']['ns_per_state']:.1f} ns per state"),
    ]  # fmt: skip
    if "scenario" in sim:
        sc = sim["scenario"]
        rows.insert(2, (
            f"the `{sc['scenario']}` scenario, {sc['duration']:g} s at {sc['rate'] / 1000:g} kHz, step and pulse "
            f"references (median of {len(sc['seconds'])}: " + ", ".join(f"{s:.3f}" for s in sc["seconds"]) + " s)",
            f"{sc['median']:.3f} s", f"{sc['us_per_step']:.2f} us",
        ))  # fmt: skip
    if "f_quat" in sim:
        rows.append(("the same for `quat_x_real` (no trigonometry)", "", f"{sim['f_quat']['ns_per_state']:.1f} ns per state"))
    rotorpy = sim["rotorpy"]
    if "error" in rotorpy:
        rows.append(("RotorPy", f"not run: {rotorpy['error']}", ""))
    else:
        what = f"RotorPy {rotorpy['version']} (`spencerfolk/rotorpy`: `Multirotor`, Crazyflie parameters, `SE3Control`, hover)"
        rows.append((f"{what}, 10 s at 100 Hz", f"{rotorpy['hz100']['median']:.2f} s", ""))
        rows.append(("RotorPy, 10 s at 1 kHz", f"{rotorpy['hz1000']['median']:.2f} s", ""))
    return {"simulation": rows, "streaming": _streaming(sim.get("streaming"))}


def _sweep_context(results: dict) -> dict:
    """The sweep section (bench/sweepbench.py): throughputs side by side, the Dask overhead per chunk."""
    sweep = results.get("sweep")
    if not sweep:
        return {"sweep": []}
    single, together, cluster, w = sweep["single"], sweep["concurrent"], sweep["cluster"], sweep["workers"]
    steps = sweep["runs"] * sweep["duration"] * sweep["rate"]
    rows = [
        ((f"one chunk of {single['chunk']} runs flown alone, one thread (`Batch.fly`, median of "
         f"{len(single['flight_seconds'])})"), f"{statistics.median(single['flight_seconds']):.2f} s",
         f"{single['steps_per_s']:,.0f}"),
        (f"{w} x that (the target's reference)", "", f"{w * single['steps_per_s']:,.0f}"),
        ((f"{w} processes at once without Dask, each a whole task (`fly_chunk`: samples, flight, metrics, "
         "trajectories) per chunk"), f"{together['task_median']:.2f} s per chunk", f"{together['steps_per_s']:,.0f}"),
        ((f"the sweep, {sweep['runs']:,} runs ({steps:.0e} vehicle steps) on the LocalCluster of {w} workers, "
         "steady (from the first wave's last part to the last part)"), f"{cluster['window']:.1f} s",
         f"**{cluster['steady_steps_per_s']:,.0f}**"),
        ("the same, wall time from the call (the cluster's start and the workers' imports included)",
         f"{cluster['wall']:.1f} s", f"{cluster['overall_steps_per_s']:,.0f}"),
    ]  # fmt: skip
    return {"sweep": rows, "sweep_numbers": {
        "ratio": f"{sweep['ratio']:.2f}", "ratio_concurrent": f"{sweep['ratio_concurrent']:.2f}", "workers": w,
        "overhead_ms": f"{1e3 * sweep['overhead_per_chunk']:.0f}", "chunk": sweep["chunk"], "parts": cluster["parts"],
        "cpu_overhead_ms": f"{1e3 * sweep['cpu_overhead_per_chunk']:.0f}",
        "cpu_per_chunk": f"{cluster['worker_cpu_per_chunk']:.2f}", "cpu_alone": f"{single['task_cpu_median']:.2f}",
        "load": ", ".join(f"{v:.2f}" for v in cluster["load"]),
    }}  # fmt: skip


def _streaming(stream: dict | None) -> list[tuple[str, str, str]]:
    if not stream:
        return []
    whole, streamed = stream["whole"], stream["streamed"]
    ratio = streamed["median"] / whole["median"]
    return [
        (f"kept whole in memory, then written (`write_csv`), {stream['rows']:,} rows", f"{whole['median']:.2f} s",
         f"{whole['peak_mb']:.0f} MB"),
        ("streamed as the flight goes (`simulate`: `Recorder(\"figures\", file)`)",
         f"{streamed['median']:.2f} s ({ratio:.3f} x)", f"{streamed['peak_mb']:.0f} MB"),
    ]  # fmt: skip


def _step_context(results: dict) -> dict:
    """The step-and-Jacobians section (bench/stepjac.py): per level, model and precision, ns per call
    of each implementation and function with its ratio to ours, and the operation counts."""
    if "step_levels" not in results:
        return {"step": []}
    functions = ["rk4", "rk4_jacobians", "rk4_and_jacobians"]
    labels = {
        "ours": "ours (generated C)", "symforce": "SymForce, symbolic step", "symforce_cm": "SymForce, symbolic step, column-major",
        "casadi": "CasADi codegen", "casadi_cse": "CasADi codegen, cse",
    }  # fmt: skip
    tables, ops, notes = [], [], []
    for level, models in results["step_levels"].items():
        for name, r in models.items():
            for precision in PRECISIONS:
                rows = [{"label": label, "cells": _cells(r, key, precision, functions)} for key, label in labels.items()]
                tables.append({"name": name, "precision": precision, "level": level, "rows": rows})
            if level == "-O2":
                ours = results["c"][name]["ops"]["ours"].get("double", {}) if name in results["c"] else {}
                ops.append({
                    "name": name, "ours": [_ops_cell(ours.get(fn, ""), notes) for fn in functions],
                    "symforce": [str(r["ops"]["symforce"].get(fn, "")) for fn in functions],
                    "symforce_cm": [str(r["ops"]["symforce_cm"].get(fn, "")) for fn in functions],
                })  # fmt: skip
    return {"step": tables, "step_functions": functions, "step_ops": ops, "step_notes": _notes(notes)}


def _short_path(flag: str) -> str:
    """``-I/long/path/to/eigen3`` as ``-I.../include/eigen3``: the page names the Eigen it is."""
    if not flag.startswith("-I"):
        return flag
    parts = PurePath(flag[2:]).parts
    return "-I" + ("..." + "/".join(("",) + parts[-2:]) if len(parts) > 3 else flag[2:])


def _flags(results: dict) -> list[tuple[str, str, str]]:
    """The flags table: which implementations, compiler and flags, per kind of build."""
    flags = results.get("flags")
    if not flags:
        return []
    languages = {}
    for c in results["c"].values():
        for key, langs in c.get("languages", {}).items():
            for lang in langs:
                languages.setdefault(lang, {}).setdefault(key, None)
    rows = []
    for lang, unit in flags["units"].items():
        who = [label for k, label in BUILT.items() if k in languages.get(lang, {})] + ["the harness"] * (lang == "c")
        who = ", ".join(who)
        command = " ".join([unit["compiler"], "<level>", *unit["flags"], *map(_short_path, unit["includes"])])
        rows.append((f"timed {'C++' if lang == 'c++' else 'C'} units", who, f"`{command}`"))
    rows.append(("`<level>` of the timed units", "a table per level", "; ".join(f"`{' '.join(v)}`" for v in flags["levels"].values())))
    mcu = flags["mcu"]
    command = " ".join([mcu["compiler"], "<level>", *mcu["flags"]])
    rows.append((f"Cortex-M4F sizes, {' and '.join(mcu['levels'])}", "ours (adds `-std=c99`), CasADi", f"`{command}`"))
    rows.append(("Python section", "CasADi Functions, compiled by `derive.casadi_backend` ($CC, else cc, gcc or clang)",
                 f"`cc {' '.join(flags['casadi_python'])}`"))  # fmt: skip
    return rows


def _run(results: dict) -> list[tuple[str, str]]:
    """The "this run" table: when, where, how loaded, with which repeats."""
    args, m = results["args"], results["machine"]
    loaded = max(results["busy_start"], results["busy_end"]) > 0.1 or results["load_start"][0] > 1.0
    command = f".venv/bin/python -m bench.run --models {' '.join(results['models'])} --repeats {args['repeats']}"
    if results.get("real_world"):
        command += f" --real-models {' '.join(results['real_world'])} --real-repeats {args['real_repeats']}"
    return [
        ("measured", time.strftime("%Y-%m-%d")),
        ("wall time of the run (after set-up)", f"{results['seconds']:.0f} s"),
        ("machine", f"{m['cpu']}, {m['cores']} cores ({m['os']})"),
        ("load average (1, 5, 15 min), start / end", " / ".join(", ".join(f"{v:.2f}" for v in results[k]) for k in ("load_start", "load_end"))),
        ("cores kept busy by other processes, 1 s before / after", f"{results['busy_start']:.0%} / {results['busy_end']:.0%}"
         + (": other work shared the cores, absolute times are noisy" if loaded else ": otherwise idle")),
        ("C timings", f"median of {args['repeats']} interleaved repeats, batches of about {args['batch_ms']} ms"),
        ("largest interquartile range of a C timing, of its median", f"{_spread(results):.0%}"),
        ("Python per call", f"median of {args['py_repeats']} interleaved repeats of 1000 calls"),
        ("Python batches / trajectories", f"median of {args['batch_repeats']} / {args['traj_repeats']} interleaved repeats"),
        ("the command (once both venvs exist)", f"`{command}`"),
    ]  # fmt: skip


def _tools(m: dict) -> list[tuple[str, str]]:
    return [
        ("gcc, g++ (every timed translation unit)", f"{m['gcc']}; {m['g++']}"),
        ("clang (installed, not used for the timings)", m["clang"]),
        ("arm-none-eabi-gcc", m["arm-none-eabi-gcc"]),
        ("Python", f"{m['python']} (CPython)"),
        ("SymPy / CasADi / numpy", f"{m['sympy']} / {m['casadi']} / {m['numpy']}"),
        ("SymForce, and the Eigen it is compiled with", f"{m['symforce']} (PyPI, in `.venv-bench`); Eigen {m['eigen']}"),
    ]  # fmt: skip


def _generation(g: dict) -> tuple[str, str, str, str]:
    """The generation row: runs, median, each run's seconds, files written."""
    return str(len(g["seconds"])), f"**{g['median']:.1f} s**", ", ".join(f"{s:.1f}" for s in g["seconds"]) + " s", str(g["files"])


def markdown(results: dict) -> str:
    """The text of docs/benchmarks.md."""
    functions = list(results["functions"])
    ops_notes: list[str] = []
    context = {
        "run": _run(results),
        "tools": _tools(results["machine"]),
        "flags": _flags(results),
        "noise": f"{NOISE:.0%}",
        "levels": ", ".join(results["levels"]),
        "targets": targets(results),
        "functions": functions,
        "signatures": [
            (fn, ", ".join(s["inputs"]), ", ".join(s["outputs"])) for fn, s in results["functions"].items()
        ],
        "c_tables": [
            {"name": name, "precision": precision, "level": level, **_c_table(c, precision, functions)}
            for level, models in results["levels"].items()
            for name, c in models.items()
            for precision in PRECISIONS
        ],
        "ops": [
            {
                "name": name,
                "function": fn,
                "ours": _ops_cell(_both(c["ops"]["ours"], fn), ops_notes),
                "sympy": str(c["ops"]["sympy"].get(fn, "4 x f + stages")),
                "symforce": str(c["ops"]["symforce"].get(fn, "")),
                "symforce_cm": str(c["ops"]["symforce_cm"].get(fn, "")),
            }
            for name, c in results["c"].items()
            for fn in functions
        ],
        "ops_notes": _notes(ops_notes),
        "python": [_python(name, py, functions) for name, py in results["python"].items()],
        "sf_python": next(iter(results["python"].values()))["symforce_process"]["python"],
        "trajectories": [_trajectory(name, tr) for name, tr in results["trajectory"].items()],
        "generation": [_generation(results["generation"])],
        "mcu": [
            {**_mcu(name, m, functions), "level": level}
            for level, sizes in results["mcu_levels"].items()
            for name, m in sizes.items()
        ],
        "mcu_target": "`" + "` + `".join(results["mcu_target"]) + "`",
        **_real_world_context(results),
        **_flight_context(results),
        **_ekf_context(results),
        **_simulation_context(results),
        **_sweep_context(results),
        **_step_context(results),
    }
    return environment().get_template(TEMPLATE).render(**context).rstrip() + "\n"
