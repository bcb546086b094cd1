"""What one run of the benchmark says about each missed target: ``python -m bench.run --diagnose``.

The page (docs/benchmarks.md) holds the tables and a short hand-written section on what bounds each
missed target; this is the evidence behind that section, computed from build/bench/results.json and
printed to stdout (and written to build/bench/diagnosis.md by every run): for each missed target the
numbers that bound it (the sin/cos floor and the store floor under it, what ours and the fastest other
spend beyond them, operation counts, what the one-pass CSE shares), then the floors of every C table
and what gcc made of the Jacobians (``objdump -d`` instruction counts, :func:`bench.cbench.code_profile`).
"""

from __future__ import annotations

import textwrap

from bench.report import PRECISIONS, SHORT, SYMFORCE, best_other, targets, timing

__all__ = ["text"]

WIDTH = 100


def _ns(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}"


def _where(results: dict, t: dict) -> tuple[dict, dict, str, str]:
    """The model's -O2 results (op counts, floors), its timings at the target's level, precision, level."""
    return results["c"][t["name"]], results["levels"][t["level"]][t["name"]], t["precision"], t["level"]


def _stores(ours: float, other: float, stores: float | None, limit: float, other_name: str, trig: bool) -> str:
    """What ours and the other spend beyond the store floor, and what the limit leaves ours there."""
    if stores is None:
        return ""
    what = "The sin/cos calls and one store per entry alone take" if trig else "One store per entry alone takes"
    text = f" {what} {_ns(stores)} ns; beyond that ours spends {_ns(ours - stores)} ns and {other_name} {_ns(other - stores)} ns"
    if limit * other > stores:
        return text + f", and meeting the target would leave ours {_ns(limit * other - stores)} ns there."
    return text + "; that floor alone is above what the target allows."


def _floor(results: dict, t: dict) -> str:
    c, timed, p, _ = _where(results, t)
    f, floor = timing(timed, "ours", p, "f"), timing(timed, "floor", p, "f")
    ops = c["ops"]["ours"][p]["f"]
    other = int(ops) - c["floor_calls"] if ops.isdigit() else "the other"
    best, key = best_other(timed, p, "f")
    text = (
        f"the floor is only f's {c['floor_calls']} sin/cos calls (paired into sincos by gcc, as in ours); "
        f"ours spends {_ns(f - floor)} ns on everything else in f: the loads, the {other} other operations "
        "after CSE and the stores."
    )
    if best / floor <= 1.05:
        return text + f" {SHORT[key]}'s f is at {best / floor:.2f} of the floor."
    return text + f" No other implementation comes within 5% either: the fastest, {SHORT[key]}, is at {best / floor:.2f}."


def _jacobians(results: dict, t: dict) -> str:
    c, timed, p, level = _where(results, t)
    m = lambda fn, key="ours": timing(timed, key, p, fn)
    sf, sf_key = best_other(timed, p, "jacobians", SYMFORCE)
    ours, floor = m("jacobians"), m("jacobians", "floor")
    text = (
        f"ops after CSE: ours {c['ops']['ours'][p]['jacobians']}, {SHORT[sf_key]} {c['ops'][sf_key]['jacobians']}; "
        f"SymPy's plain printer of the same expressions takes {_ns(m('jacobians', 'sympy'))} ns. Ours stores every "
        "entry once, zeros included, in index order; SymForce zero-fills with Eigen's `setZero()` (unrolled "
        "vector stores), then stores the non-zeros."
    )
    if floor:
        text += (
            f" Both pay the same sin/cos ({_ns(floor)} ns, the floor); beyond it ours spends {_ns(ours - floor)} ns "
            f"and {SHORT[sf_key]} {_ns(sf - floor)} ns."
        )
    sparse = m("jacobians_sparse")
    if sparse is not None and "nnz" in c:
        text += (
            f" Of the {c['entries']} entries of A and B {c['nnz']} are structural non-zeros: ours without the zeros "
            f"(`jacobians_sparse`, the same expressions) takes {_ns(sparse)} ns against {_ns(ours)} ns with them."
        )
    text += _stores(ours, sf, m("jacobians", "stores"), 0.9, SHORT[sf_key], floor is not None)
    if level != "-O2":
        o2, here = c.get("code", {}).get(f"ours/{p}/jacobians"), timed.get("code", {}).get(f"ours/{p}/jacobians")
        text += (
            f" At -O2 ours took {_ns(timing(c, 'ours', p, 'jacobians'))} ns and {SHORT[sf_key]} "
            f"{_ns(timing(c, sf_key, p, 'jacobians'))} ns"
        )
        if o2 and here:
            text += f"; gcc made {o2['instructions']} instructions of ours at -O2 and {here['instructions']} at {level}"
            if o2["instructions"] == here["instructions"]:
                text += ": as many at both levels, so the ratio moved with SymForce's time, not ours"
        text += "."
    return text


def _f_and_jacobians(results: dict, t: dict) -> str:
    c, timed, p, _ = _where(results, t)
    m = lambda fn, key="ours": timing(timed, key, p, fn)
    f, jac, fj, floor = m("f"), m("jacobians"), m("f_and_jacobians"), m("f", "floor")
    counts = [c["ops"]["ours"][p][fn] for fn in ("f", "jacobians", "f_and_jacobians")]
    text = f"the one pass costs {_ns(fj - jac)} ns more than `jacobians` alone (f alone: {_ns(f)} ns)"
    if all(n.isdigit() for n in counts):
        a, b, both = map(int, counts)
        text += (
            f"; in operations after CSE it is {both} against f's {a} + `jacobians`' {b}, {both / (a + b):.2f}: the "
            f"CSE of the one pass finds only {a + b - both} operations to share"
        )
    if floor:
        return text + (
            f"; what the pass can share is f's sin/cos ({_ns(floor)} ns) and a few products, so sharing the sin/cos "
            f"alone would give about {(f + jac - floor) / (f + jac):.2f}: the rest is in how the pass itself is written."
        )
    return text + f"; with no trigonometry there is little to share, and even an f for free would give {jac / (f + jac):.2f}."


def _rk4(results: dict, t: dict) -> str:
    c, timed, p, _ = _where(results, t)
    rk4, sf, floor = (timing(timed, key, p, "rk4") for key in ("ours", "symforce", "floor"))
    hoist = c["targets"][p]["hoist_step"]
    text = f"ours (operations after CSE: {c['ops']['ours'][p]['rk4']}) "
    if hoist:
        text += "computes the terms of u and p once per step"
        if floor:
            text += " and the angles' sin and cos once, at x (the other stage points by angle addition)"
        text += ", and runs four stages of what depends on x"
    else:
        text += "calls its f four times"
    text += (
        f"; SymForce's symbolic step ({c['ops']['symforce']['rk4']} ops after its CSE across the stages) computes "
        "the terms of u and p once and shares whatever else the stages have in common."
    )
    if floor:
        text += f" SymForce's step calls sin/cos at every stage: those four rounds alone take {_ns(floor)} ns = {floor / sf:.2f} of its RK4."
    casadi = best_other(timed, p, "rk4", ("casadi", "casadi_cse"))
    if casadi and casadi[0] < rk4:
        text += f" CasADi's RK4 ({_ns(casadi[0])} ns) is one expanded graph with CSE across the stages."
    return text


def _float_jacobians(results: dict, t: dict) -> str:
    c, timed, p, _ = _where(results, t)
    ours, plain = timing(timed, "ours", p, "jacobians"), timing(timed, "sympy", p, "jacobians")
    text = (
        f"both store every entry once, in index order, and ours has fewer operations after CSE "
        f"({c['ops']['ours'][p]['jacobians']} against {c['ops']['sympy'].get('jacobians', '?')})."
    )
    a, b = (timed.get("code", {}).get(f"{key}/{p}/jacobians") for key in ("ours", "sympy"))
    if a and b:
        text += (
            f" Compiled (`objdump -d`), ours is {a['instructions']} instructions, {a['scalar']} of them scalar and "
            f"{a['packed']} packed floating-point arithmetic, SymPy's printer's {b['instructions']}, {b['scalar']} and "
            f"{b['packed']} (packed: gcc's SLP vectorizer made one instruction of neighbouring statements that do the "
            "same operation); which of these differences costs the time is not separated here."
        )
    return text + _stores(ours, plain, timing(timed, "stores", p, "jacobians"), 1.0, "SymPy's printer", timing(timed, "floor", p, "jacobians") is not None)


STATIC = {
    "python": "the generated Python is plain float arithmetic on lists; what is left is CPython's cost per bytecode.",
    "python_rk4": (
        "the step computes the terms of u and p once and writes its four stages out on scalar locals, as the "
        "double C hoists them; beyond four stages of f's arithmetic it loads each stage's state and builds one list."
    ),
    "numpy": (
        "numpy makes one pass over the N states per operation, each writing a new temporary of N values; the time "
        "per state is the sum of those passes. Going below means fusing them (one compiled loop over the states)."
    ),
    "derive": "the time is SymPy's: deriving, differentiating and CSE of every model.",
    "mcu": "the measured column lists the own code of each of the three functions.",
}
NOTES = {
    "floor": _floor, "jacobians": _jacobians, "f_and_jacobians": _f_and_jacobians, "rk4": _rk4,
    "float_jacobians": _float_jacobians,
}  # fmt: skip


def _item(head: str, body: str) -> str:
    return textwrap.fill(f"- **{head}**: {body}", WIDTH, subsequent_indent="  ", break_on_hyphens=False)


def _floors(results: dict) -> list[str]:
    """A table of every C table's floors: f and jacobians of ours, the fastest other, the floors."""
    out = [
        "| model, precision, level | f: ours / floor | jacobians: ours / SymForce / sin/cos floor / store floor |",
        "|---|---|---|",
    ]
    for level, models in results["levels"].items():
        for name, timed in models.items():
            for p in PRECISIONS:
                m = lambda fn, key="ours", p=p, timed=timed: timing(timed, key, p, fn)
                sf = best_other(timed, p, "jacobians", SYMFORCE)
                out.append(
                    f"| {name}, {p}, {level} | {_ns(m('f'))} / {_ns(m('f', 'floor'))} | "
                    f"{_ns(m('jacobians'))} / {_ns(sf[0] if sf else None)} / {_ns(m('jacobians', 'floor'))} / "
                    f"{_ns(m('jacobians', 'stores'))} |"
                )
    return out


def _code(results: dict) -> list[str]:
    """What gcc made of the jacobians of ours and SymPy's printer, at every level (``objdump -d``)."""
    out = [
        "| model, precision, level | ours: instructions, scalar, packed | SymPy's printer: instructions, scalar, packed |",
        "|---|---|---|",
    ]
    for level, models in results["levels"].items():
        for name, timed in models.items():
            for p in PRECISIONS:
                cells = []
                for key in ("ours", "sympy"):
                    k = timed.get("code", {}).get(f"{key}/{p}/jacobians")
                    cells.append(f"{k['instructions']}, {k['scalar']}, {k['packed']}" if k else "-")
                out.append(f"| {name}, {p}, {level} | {cells[0]} | {cells[1]} |")
    return out


def text(results: dict) -> str:
    """The diagnosis of one run's results, as Markdown."""
    missed = [t for t in targets(results) if not t["met"] and not t["reported"]]
    lines = [
        "# What bounds each missed target",
        "",
        textwrap.fill(
            f"From the results.json of one run ({results['seconds']:.0f} s); ns are medians of that run, "
            "the same numbers as docs/benchmarks.md.",
            WIDTH,
        ),
        "",
    ]
    for t in missed:
        note = NOTES[t["kind"]](results, t) if t["kind"] in NOTES else STATIC.get(t["kind"], "")
        lines.append(_item(f"{t['title']} {t['limit']}, {t['where']} ({t['shown']}, {t['margin']})", note))
    if not missed:
        lines.append("Every target was met.")
    lines += ["", "## Floors (ns per call)", "", *_floors(results)]
    lines += ["", "## What gcc made of `jacobians` (`objdump -d` of the harness)", "", *_code(results)]
    lines += [
        "",
        textwrap.fill(
            "packed: floating-point add, subtract, multiply, divide, square root or FMA on several entries in one "
            "instruction (gcc's SLP vectorizer); negation, abs, min and max are not counted.",
            WIDTH,
        ),
    ]
    return "\n".join(lines) + "\n"
