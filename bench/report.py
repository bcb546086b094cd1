"""docs/benchmarks.md from the results of bench/run.py: numbers here, prose in templates/bench/benchmarks.md.j2.

:func:`markdown` turns the results into plain rows and numbers (every value already formatted) and
renders them with the project's one Jinja environment (:func:`derive.render.environment`); the
template holds every sentence. The columns are the benchmarked functions recorded in the results
(:data:`bench.sources.BENCHED` at the time of the run).
"""

from __future__ import annotations

import time

from derive.render import environment

__all__ = ["markdown"]

TEMPLATE = "bench/benchmarks.md.j2"
ORDER = ("ours", "sympy", "casadi", "casadi_cse", "symforce", "symforce_cm", "floor", "stores", "empty")
OTHERS = ("sympy", "casadi", "casadi_cse", "symforce", "symforce_cm")  # "best other" (not the floor)
SHORT = {
    "sympy": "SymPy", "casadi": "CasADi", "casadi_cse": "CasADi cse", "symforce": "SymForce",
    "symforce_cm": "SymForce column-major",
}  # fmt: skip
#: SymForce at its best: the faster of its row-major (transposed) and column-major (Eigen's own) outputs.
SYMFORCE = ("symforce", "symforce_cm")
PRECISIONS = ("double", "float")
#: Relative distance to a target's limit that one run cannot resolve on a shared 2-core machine.
NOISE = 0.05


def _ns(v: float) -> str:
    return f"{v:.1f}" if v < 1000 else f"{v:,.0f}"


def _us(seconds: float) -> str:
    return f"{seconds * 1e6:.2f} us"


def _timing(c: dict, key: str, precision: str, function: str) -> float | None:
    entry = c["timings"].get(f"{key}/{precision}/{function}")
    return entry["median"] if entry else None


def _best_other(c: dict, precision: str, function: str, keys: tuple[str, ...] = OTHERS) -> tuple[float, str] | None:
    values = [(_timing(c, k, precision, function), k) for k in keys]
    values = [(v, k) for v, k in values if v is not None]
    return min(values) if values else None


def _cells(c: dict, key: str, precision: str, functions: list[str]) -> list[str]:
    """One table row's cells: ns per call of ``key``'s functions, each with its ratio to ours (ours in bold)."""
    cells = []
    for fn in functions:
        v, ours = _timing(c, key, precision, fn), _timing(c, "ours", precision, fn)
        cells.append("" if v is None else f"**{_ns(v)}**" if key == "ours" else f"{_ns(v)} ({v / ours:.2f})")
    return cells


def _c_table(c: dict, precision: str, functions: list[str]) -> dict:
    """Rows of label and cells (ns, ratio to ours), and the "ours / best other" row."""
    rows = []
    for key in ORDER:
        label = c["labels"].get(f"{key}/{precision}")
        if label is not None:
            rows.append({"label": label, "cells": _cells(c, key, precision, functions)})
    best = [(_timing(c, "ours", precision, fn), _best_other(c, precision, fn)) for fn in functions]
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


def _target(
    kind: str, where: str, measured: float, limit: float, shown: str, reported: bool = False, **why: object
) -> dict:
    """One row of the targets table; ``why`` holds the numbers of the template's note on a miss;
    ``reported``: measured against the limit for information, not a target (no note on a miss)."""
    met, ratio = measured <= limit, measured / limit
    margin = f"{1 - ratio:.0%} below the limit" if met else f"{ratio - 1:.0%} above the limit"
    return {"kind": kind, "where": where, "shown": shown, "met": met, "margin": margin, "noisy": abs(ratio - 1) < NOISE, "reported": reported, "why": why}  # fmt: skip


def _sparse_note(dense: float, sparse: float | None, c: dict) -> dict:
    """The numbers of the jacobians note on the structural zeros: how many entries are non-zeros and
    what ours takes without the zeros (none in a run from before ``jacobians_sparse``)."""
    if sparse is None or "nnz" not in c:
        return {}
    return {"sparse": _ns(sparse), "dense": _ns(dense), "nnz": c["nnz"], "entries": c["entries"]}


def _stores_note(ours: float, other: float, stores: float | None, limit: float, trig: bool) -> dict:
    """What ours and the other spend beyond the store floor (the sin/cos calls, if the model has
    any, and one store per entry), and what ours could spend there to meet ``limit`` x the other
    (none in an older run)."""
    if stores is None:
        return {}
    return {
        "stores": _ns(stores), "ours_beyond_stores": _ns(ours - stores), "other_beyond_stores": _ns(other - stores),
        "needed_beyond_stores": _ns(limit * other - stores) if limit * other > stores else "",
        "stores_what": ("The sin/cos calls and one store per entry of A and B alone take" if trig
                        else "One store per entry of A and B alone takes"),
    }  # fmt: skip


def _level_note(c: dict, timed: dict, precision: str, sf_key: str, level: str) -> dict:
    """Above -O2, the jacobians note compares with -O2: ours' and SymForce's ns there, and how many
    instructions gcc made of ours at each level (none at -O2, or from a run without the profiles)."""
    ours, here = (r.get("code", {}).get(f"ours/{precision}/jacobians") for r in (c, timed))
    if level == "-O2" or not ours or not here:
        return {}
    return {
        "o2_ours": _ns(_timing(c, "ours", precision, "jacobians")), "o2_sf": _ns(_timing(c, sf_key, precision, "jacobians")),
        "o2_instructions": ours["instructions"], "instructions": here["instructions"], "level": level,
    }  # fmt: skip


def _c_targets(name: str, c: dict, timed: dict, precision: str, level: str) -> list[dict]:
    """The C targets of one model, precision and optimization level (``c``: the model's -O2 results,
    for the op counts; ``timed``: its timings at ``level``); the floor one at -O2 only (the floor's own
    code changes with the level as much as ours), and only where there is a floor."""
    m = lambda fn, key="ours": _timing(timed, key, precision, fn)
    where, ops, out, decided = f"{name}, {precision}, {level}", c["ops"], [], c["targets"][precision]
    # The float Jacobians clear their zeros in a loop only when compiled for size (-Os).
    decided = {**decided, "zero_fill_loop": decided["zero_fill_loop"] and level.startswith("-Os")}
    floor_f, floor_j, floor_rk4 = (m(fn, "floor") for fn in ("f", "jacobians", "rk4"))
    if floor_f is not None and level == "-O2":
        r, (best, key) = m("f") / floor_f, _best_other(timed, precision, "f")
        f_ops = ops["ours"][precision]["f"]
        out.append(_target(
            "floor", where, r, 1.05, f"{_ns(m('f'))} / {_ns(floor_f)} ns = {r:.3f}", calls=c["floor_calls"],
            rest=_ns(m("f") - floor_f), other_ops=int(f_ops) - c["floor_calls"] if f_ops.isdigit() else "other",
            best=SHORT[key], best_ratio=f"{best / floor_f:.2f}", best_close=best / floor_f <= 1.05,
        ))  # fmt: skip
    sf, sf_key = _best_other(timed, precision, "jacobians", SYMFORCE)
    r = m("jacobians") / sf
    out.append(_target(
        "jacobians", where, r, 0.9, f"{_ns(m('jacobians'))} / {_ns(sf)} ns = {r:.2f}",
        ours_ops=ops["ours"][precision]["jacobians"], sf_ops=ops[sf_key]["jacobians"], sf_layout=SHORT[sf_key],
        sympy=_ns(m("jacobians", "sympy")), floor=_ns(floor_j) if floor_j else "", zero_fill=decided["zero_fill_loop"],
        ours_beyond=_ns(m("jacobians") - (floor_j or 0)), sf_beyond=_ns(sf - (floor_j or 0)),
        **_sparse_note(m("jacobians"), m("jacobians_sparse"), c),
        **_level_note(c, timed, precision, sf_key, level),
        **_stores_note(m("jacobians"), sf, m("jacobians", "stores"), 0.9, floor_j is not None),
    ))  # fmt: skip
    sparse, sf_sparse = m("jacobians_sparse"), m("jacobians_sparse", "symforce")
    if sparse is not None and sf_sparse is not None:
        out.append(_target(
            "jacobians_sparse", where, sparse / sf_sparse, 0.9, f"{_ns(sparse)} / {_ns(sf_sparse)} ns = {sparse / sf_sparse:.2f}",
            reported=True,
        ))  # fmt: skip
    f, jac, fj = m("f"), m("jacobians"), m("f_and_jacobians")
    r = fj / (f + jac)
    counts = [ops["ours"][precision][fn] for fn in ("f", "jacobians", "f_and_jacobians")]
    op_ratio = f"{int(counts[2]) / (int(counts[0]) + int(counts[1])):.2f}" if all(n.isdigit() for n in counts) else ""
    out.append(_target(
        "f_and_jacobians", where, r, 0.8, f"{_ns(fj)} / ({_ns(f)} + {_ns(jac)}) ns = {r:.2f}", extra=_ns(fj - jac),
        f=_ns(f), floor=_ns(floor_f) if floor_f else "",
        shared=f"{(f + jac - (floor_f or 0)) / (f + jac):.2f}", free_f=f"{jac / (f + jac):.2f}",
        ops=counts, op_ratio=op_ratio,
    ))  # fmt: skip
    sf, rk4 = m("rk4", "symforce"), m("rk4")
    casadi = _best_other(timed, precision, "rk4", ("casadi", "casadi_cse"))
    out.append(_target(
        "rk4", where, rk4 / sf, 0.85, f"{_ns(rk4)} / {_ns(sf)} ns = {rk4 / sf:.2f}", ops=ops["ours"][precision]["rk4"],
        sf_ops=ops["symforce"]["rk4"], hoist_step=decided["hoist_step"],
        floor=_ns(floor_rk4) if floor_rk4 else "", share=f"{(floor_rk4 or 0) / sf:.2f}",
        casadi=_ns(casadi[0]) if casadi and casadi[0] < rk4 else "",
    ))  # fmt: skip
    if precision == "float":
        plain = m("jacobians", "sympy")
        r = m("jacobians") / plain
        out.append(_target(
            "float_jacobians", where, r, 1.0, f"{_ns(m('jacobians'))} / {_ns(plain)} ns = {r:.2f}",
            zero_fill=decided["zero_fill_loop"], ours_ops=ops["ours"][precision]["jacobians"],
            sympy_ops=ops["sympy"].get("jacobians", ""),
            **{key: timed.get("code", {}).get(f"{key}/{precision}/jacobians") for key in ("ours", "sympy")},
            **_stores_note(m("jacobians"), plain, m("jacobians", "stores"), 1.0, floor_j is not None),
        ))  # fmt: skip
    return out


def _targets(results: dict) -> list[dict]:
    rows = [
        t
        for level, timed in results["levels"].items()
        for name, c in results["c"].items()
        for precision in PRECISIONS
        for t in _c_targets(name, c, timed[name], precision, level)
    ]
    for name, py in results["python"].items():
        sf = py["symforce_process"]["results"]
        ours, theirs = sf["ours/f"]["median"], sf["symforce/f"]["median"]
        rows.append(
            _target("python", name, ours / theirs, 0.5, f"{_us(ours)} / {_us(theirs)} = {ours / theirs:.2f}")
        )
        step, f = py["per_call"]["ours/rk4"]["median"], py["per_call"]["ours/f"]["median"]
        rows.append(_target(
            "python_rk4", name, step / (4 * f), 1.0, f"{_us(step)} / (4 x {_us(f)}) = {step / (4 * f):.2f}",
        ))  # fmt: skip
        v = py["batch"]["results"]["ours_numpy/f"]["median"] / py["batch"]["n"] * 1e9
        rows.append(_target("numpy", name, v, 100.0, f"{v:.1f} ns/state", n=f"{py['batch']['n']:,}"))
    g = results["generation"]["median"]
    rows.append(_target("derive", f"{results['machine']['cores']} cores", g, 10.0, f"{g:.1f} s"))
    first_level = next(iter(results["mcu_levels"]))  # -Os: the 2 KiB budget is for a size build
    for level, sizes in results["mcu_levels"].items():
        for name, m in sizes.items():
            size, per = m["ours"]["f_jac_rk4"], m["ours"]["per_function"]
            shown = f"{size} bytes (" + " + ".join(str(per[k]) for k in results["mcu_target"]) + ")"
            rows.append(_target(
                "mcu", f"{name}, {level}", size, 2048.0, shown, functions=results["mcu_target"],
                reported=name != next(iter(sizes)) or level != first_level,
            ))  # fmt: skip
    return rows


def _python(results: dict, name: str, py: dict, functions: list[str]) -> dict:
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
        per_call.append({"key": key, "cells": cells})
    sf_functions = [fn for fn in functions if f"symforce/{fn}" in sf]
    symforce = [
        {
            "key": key,
            "cells": [
                _us(sf[f"{key}/{fn}"]["median"])
                + (
                    ""
                    if key == "ours"
                    else f" ({sf[f'symforce/{fn}']['median'] / sf[f'ours/{fn}']['median']:.2f} of ours there)"
                )
                for fn in sf_functions
            ],
        }
        for key in ("ours", "symforce")
    ]
    b, n = py["batch"]["results"], py["batch"]["n"]
    batch = [
        {
            "key": key,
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
        "sf_python": py["symforce_process"]["python"],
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


def _real_world(name: str, r: dict, levels: list[str]) -> dict:
    """One table of a real-world model: a row per function it has, ours only."""
    rows = []
    for fn in r["functions"]:
        double, single = r["ops"]["double"][fn], r["ops"]["float"][fn]
        times = [r["timings"].get(f"{precision}/{fn}") for precision in PRECISIONS]
        rows.append({
            "function": fn,
            "ops": double if double == single else f"double: {double}; float: {single}",
            "ns": [_ns(t["median"]) if t else "not timed" for t in times],
            "bytes": [str(r["mcu"][level][fn]["bytes"]) for level in levels],
            "stack": [_stack(r["mcu"][level][fn], r["functions"]) for level in levels],
        })  # fmt: skip
    total = [str(sum(v["bytes"] for v in r["mcu"][level].values())) for level in levels]
    return {
        "name": name,
        "dims": r["dims"],
        "options": r["options"],
        "airframe": r["airframe"],
        "trig_calls": r["trig_calls"],
        "rows": rows,
        "total": total,
        "untimed": [fn for fn in r["functions"] if fn not in r["timed"]],
    }


def _real_world_context(results: dict) -> dict:
    real = results.get("real_world", {})
    if not real:
        return {"real_world": []}
    levels = list(next(iter(real.values()))["mcu"])
    timings = [t for r in real.values() for t in r["timings"].values()]
    worst = {
        p: max(e for r in real.values() for k, e in r["errors"].items() if k.startswith(p))
        for p in PRECISIONS
    }
    return {
        "real_world": [_real_world(name, r, levels) for name, r in real.items()],
        "real_levels": levels,
        "real_seconds": f"{results['real_world_seconds']:.0f}",
        "real_spread": f"{max((t['q3'] - t['q1']) / t['median'] for t in timings):.0%}",
        "real_errors": {p: f"{e:.1e}" for p, e in worst.items()},
        "real_library": sorted(
            {
                c
                for r in real.values()
                for sizes in r["mcu"].values()
                for v in sizes.values()
                for c in v["calls"]
                if c not in r["functions"]
            }
        ),
    }


def _simulation_context(results: dict) -> dict:
    sim = results.get("simulation")
    if not sim:
        return {"simulation": None}
    rotorpy = sim["rotorpy"]
    return {
        "simulation": {
            "single": f"{sim['single']['median']:.3f}",
            "single_runs": ", ".join(f"{s:.3f}" for s in sim["single"]["seconds"]),
            "single_us": f"{1e6 * sim['single']['median'] / 10_000:.1f}",
            "batch": f"{sim['batch']['median']:.2f}",
            "batch_rate": f"{sim['batch']['steps_per_s']:,.0f}",
            "batch_n": sim["batch"]["n"],
            "f_ns": f"{sim['f']['ns_per_state']:.1f}",
            "f_quat_ns": f"{sim['f_quat']['ns_per_state']:.1f}" if "f_quat" in sim else None,
            "rotorpy": None if "error" in rotorpy else {
                "version": rotorpy["version"],
                "hz100": f"{rotorpy['hz100']['median']:.2f}",
                "hz1000": f"{rotorpy['hz1000']['median']:.2f}",
            },
            "rotorpy_error": rotorpy.get("error"),
            "streaming": _streaming(sim.get("streaming")),
        }
    }


def _streaming(stream: dict | None) -> dict | None:
    if not stream:
        return None
    whole, streamed = stream["whole"], stream["streamed"]
    return {
        "rows": f"{stream['rows']:,}",
        "whole": f"{whole['median']:.2f}", "whole_mb": f"{whole['peak_mb']:.0f}",
        "streamed": f"{streamed['median']:.2f}", "streamed_mb": f"{streamed['peak_mb']:.0f}",
        "ratio": f"{streamed['median'] / whole['median']:.3f}",
    }  # fmt: skip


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
    tables = []
    for level, models in results["step_levels"].items():
        for name, r in models.items():
            ours_ops = results["c"][name]["ops"]["ours"] if name in results["c"] else {}
            for precision in PRECISIONS:
                rows = [{"label": label, "cells": _cells(r, key, precision, functions)} for key, label in labels.items()]
                tables.append({"name": name, "precision": precision, "level": level, "rows": rows, "ops": None})
            if level == "-O2":
                tables[-1]["ops"] = {
                    "ours": {fn: ours_ops.get("double", {}).get(fn, "") for fn in functions},
                    "symforce": r["ops"]["symforce"],
                    "symforce_cm": r["ops"]["symforce_cm"],
                }
    return {"step": tables, "step_functions": functions}


def markdown(results: dict) -> str:
    """The text of docs/benchmarks.md."""
    functions = list(results["functions"])
    loaded = max(results["busy_start"], results["busy_end"]) > 0.1 or results["load_start"][0] > 1.0
    context = {
        "date": time.strftime("%Y-%m-%d"),
        "seconds": f"{results['seconds']:.0f}",
        "machine": results["machine"],
        "args": results["args"],
        "models": results["models"],
        "load_start": ", ".join(f"{v:.2f}" for v in results["load_start"]),
        "load_end": ", ".join(f"{v:.2f}" for v in results["load_end"]),
        "busy": f"{results['busy_start']:.0%} / {results['busy_end']:.0%}",
        "loaded": loaded,
        "noise": f"{NOISE:.0%}",
        "targets": _targets(results),
        "functions": functions,
        "signatures": results["functions"],
        "spread": f"{_spread(results):.0%}",
        "levels": list(results["levels"]),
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
                "ours": c["ops"]["ours"],
                "sympy": c["ops"]["sympy"].get(fn, ""),
                "symforce": c["ops"]["symforce"].get(fn, ""),
                "symforce_cm": c["ops"]["symforce_cm"].get(fn, ""),
            }
            for name, c in results["c"].items()
            for fn in functions
        ],
        "python": [_python(results, name, py, functions) for name, py in results["python"].items()],
        "trajectories": [_trajectory(name, tr) for name, tr in results["trajectory"].items()],
        "generation": results["generation"],
        "mcu": [
            {**_mcu(name, m, functions), "level": level}
            for level, sizes in results["mcu_levels"].items()
            for name, m in sizes.items()
        ],
        "mcu_target": results["mcu_target"],
        **_real_world_context(results),
        **_simulation_context(results),
        **_step_context(results),
    }
    return environment().get_template(TEMPLATE).render(**context).rstrip() + "\n"
