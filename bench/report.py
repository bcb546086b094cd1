"""docs/benchmarks.md from the results of bench/run.py (tables, targets, method)."""

from __future__ import annotations

import time

__all__ = ["markdown"]

ORDER = ("ours", "sympy", "casadi", "symforce", "floor", "empty")
OTHERS = ("sympy", "casadi", "symforce")  # what "best other" is taken over (not the floor)
SHORT = {"sympy": "SymPy", "casadi": "CasADi", "symforce": "SymForce"}
KIND_TITLE = {
    "f": "`f`",
    "jacobians": "`jacobians` [A, B]",
    "f_and_jacobians": "`f_and_jacobians`",
    "rk4": "`rk4`",
}
KINDS = tuple(KIND_TITLE)
#: Relative distance to a target's limit that one run cannot resolve on a shared 2-core machine.
NOISE = 0.05


def _ns(v: float) -> str:
    return f"{v:.1f}" if v < 1000 else f"{v:,.0f}"


def _us(seconds: float) -> str:
    return f"{seconds * 1e6:.2f} us"


def _median(c: dict, key: str) -> float | None:
    entry = c["timings"].get(key)
    return entry["median"] if entry else None


def _best_other(c: dict, precision: str, kind: str) -> tuple[float, str] | None:
    values = [(_median(c, f"{k}/{precision}/{kind}"), k) for k in OTHERS]
    values = [(v, k) for v, k in values if v is not None]
    return min(values) if values else None


def _c_table(name: str, c: dict, precision: str) -> list[str]:
    lines = [
        "| implementation | " + " | ".join(KIND_TITLE[k] for k in KINDS) + " |",
        "|---|" + "---:|" * len(KINDS),
    ]
    for key in ORDER:
        label = c["labels"].get(f"{key}/{precision}")
        if label is None:
            continue
        cells = []
        for kind in KINDS:
            v, ours = _median(c, f"{key}/{precision}/{kind}"), _median(c, f"ours/{precision}/{kind}")
            if v is None:
                cells.append("")
            elif key == "ours":
                cells.append(f"**{_ns(v)}**")
            else:
                cells.append(f"{_ns(v)} ({v / ours:.2f})")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    ratio_cells = []
    for kind in KINDS:
        best = _best_other(c, precision, kind)
        ours = _median(c, f"ours/{precision}/{kind}")
        ratio_cells.append(f"**{ours / best[0]:.2f}** (vs {SHORT[best[1]]})" if best else "")
    lines.append("| **ours / best other** | " + " | ".join(ratio_cells) + " |")
    return lines


def _loaded(results: dict) -> bool:
    """Was other work running? (1 s samples with the bench idle, and the load before it started)"""
    return max(results["busy_start"], results["busy_end"]) > 0.1 or results["load_start"][0] > 1.0


def _spread(results: dict) -> float:
    """Largest interquartile range relative to its median over every C timing."""
    worst = 0.0
    for c in results["c"].values():
        for t in c["timings"].values():
            worst = max(worst, (t["q3"] - t["q1"]) / t["median"])
    return worst


def _other_ops(c: dict) -> str:
    ops = str(c["ops"]["ours"]["f"])
    return str(int(ops) - c["floor_calls"]) if ops.isdigit() else "other"


def _floor_others(c: dict, precision: str, floor: float) -> str:
    value, key = _best_other(c, precision, "f")
    if value / floor > 1.05:
        return f"No other implementation comes within 5% either: the fastest, {SHORT[key]}, is at {value / floor:.2f}."
    return f"{SHORT[key]}'s f is at {value / floor:.2f} of the floor."


def _target_rows(results: dict) -> tuple[list[str], list[str]]:
    """The "Targets" table and the notes on the missed ones."""
    rows, notes = [], []

    def add(target: str, where: str, measured: float, limit: float, shown: str, why: str = "") -> None:
        met = measured <= limit
        margin = (limit - measured) / limit
        by = f"{margin:.0%} below the limit" if met else f"{measured / limit - 1:.0%} above the limit"
        if abs(measured / limit - 1) < NOISE:
            by += " (within run-to-run noise)"
        rows.append(f"| {target} | {where} | {shown} | {'met' if met else '**missed**'} | {by} |")
        if not met and why:
            notes.append(f"- **{target}, {where}**: {why}")

    for name, c in results["c"].items():
        for precision in ("double", "float"):
            m = lambda k, key="ours", c=c, precision=precision: _median(c, f"{key}/{precision}/{k}")
            where = f"{name}, {precision}"
            if m("f", "floor") is not None:
                r = m("f") / m("f", "floor")
                add(
                    "`f` within 5% of the sin/cos floor",
                    where,
                    r,
                    1.05,
                    f"{_ns(m('f'))} / {_ns(m('f', 'floor'))} ns = {r:.3f}",
                    f"the floor is only f's {c['floor_calls']} sin/cos calls (paired into sincos by gcc, as in ours); "
                    f"ours spends {_ns(m('f') - m('f', 'floor'))} ns on everything else in f: the loads, the "
                    f"{_other_ops(c)} other operations after CSE and the stores. "
                    + _floor_others(c, precision, m("f", "floor")),
                )
            r = m("jacobians") / m("jacobians", "symforce")
            floor = m("jacobians", "floor")
            floor_note = (
                f" Both pay the same sin/cos ({_ns(floor)} ns, the floor); beyond it ours spends "
                f"{_ns(m('jacobians') - floor)} ns and SymForce {_ns(m('jacobians', 'symforce') - floor)} ns."
                if floor
                else ""
            )
            add(
                "`jacobians` <= 0.9 x SymForce's",
                where,
                r,
                0.9,
                f"{_ns(m('jacobians'))} / {_ns(m('jacobians', 'symforce'))} ns = {r:.2f}",
                f"ops after CSE: ours {c['ops']['ours']['jacobians']}, SymForce {c['ops']['symforce']['jacobians']}; "
                f"SymPy's plain printer of the same expressions takes {_ns(m('jacobians', 'sympy'))} ns. "
                "Ours zero-fills all of A and B with two loops (gcc -O2 makes them two `rep stosq`) and then "
                "stores the non-zeros; SymPy's printer stores every entry exactly once (zeros as constants), "
                "SymForce zero-fills with Eigen's `setZero()` (unrolled vector stores)." + floor_note,
            )
            f_, jac_, fj_ = m("f"), m("jacobians"), m("f_and_jacobians")
            r = fj_ / (f_ + jac_)
            floor = m("f", "floor")
            why = (
                f"the one pass costs {_ns(fj_ - jac_)} ns more than `jacobians` alone (f alone: {_ns(f_)} ns)"
            )
            if floor:
                why += (
                    f"; what the pass can share is f's sin/cos ({_ns(floor)} ns) and a few products, so sharing "
                    f"the sin/cos alone would give about {(f_ + jac_ - floor) / (f_ + jac_):.2f}: the rest is "
                    "in how the pass itself is written (see the `jacobians` note on its stores)."
                )
            else:
                why += (
                    f"; with no trigonometry there is little to share, and even an f for free would give "
                    f"{jac_ / (f_ + jac_):.2f}."
                )
            add(
                "`f_and_jacobians` <= 0.8 x (`f` + `jacobians`)",
                where,
                r,
                0.8,
                f"{_ns(fj_)} / ({_ns(f_)} + {_ns(jac_)}) ns = {r:.2f}",
                why,
            )
            r = m("rk4") / m("rk4", "symforce")
            floor = m("rk4", "floor")
            ours_rk4 = (
                "ours computes the terms of u and p once per step and runs four stages of what depends on x"
                if precision == "double"
                else "ours calls its f four times (kept small for microcontrollers)"
            )
            why = (
                f"both RK4s use the same stage loops (derive.printing.c_rk4_body); {ours_rk4}, SymForce's is "
                "composed around its f; each stage waits for the previous one, so what counts is a stage's latency "
                f"rather than the per-call throughput of the `f` column (ours / SymForce's f there: "
                f"{m('f') / m('f', 'symforce'):.2f})."
            )
            if floor:
                share, sf_rk4 = floor / m("rk4", "symforce"), m("rk4", "symforce")
                why += (
                    f" The four rounds of sin/cos alone take {_ns(floor)} ns = {share:.2f} of SymForce's RK4"
                )
                why += (
                    ", so no arithmetic saving can reach 0.85 while every stage calls sin/cos."
                    if share > 0.85
                    else f": 0.85 leaves {_ns(0.85 * sf_rk4 - floor)} ns for all the rest of the four stages, "
                    f"where ours spends {_ns(m('rk4') - floor)} ns."
                )
            if m("rk4", "casadi") < m("rk4"):
                why += (
                    f" CasADi's RK4 ({_ns(m('rk4', 'casadi'))} ns) is one expanded graph with CSE across the "
                    "stages: the terms of u and p only (u is held over the step) are computed once, not four times."
                )
            add(
                "`rk4` <= 0.85 x SymForce's (RK4 composed around its f)",
                where,
                r,
                0.85,
                f"{_ns(m('rk4'))} / {_ns(m('rk4', 'symforce'))} ns = {r:.2f}",
                why,
            )
    for name, py in results["python"].items():
        sf = py["symforce_process"]["results"]
        r = sf["ours/f"]["median"] / sf["symforce/f"]["median"]
        add(
            "generated Python `f` <= 0.5 x SymForce's Python backend",
            name,
            r,
            0.5,
            f"{_us(sf['ours/f']['median'])} / {_us(sf['symforce/f']['median'])} = {r:.2f}",
            "the generated Python is plain float arithmetic on lists; what is left is CPython's cost "
            "per bytecode.",
        )
        v = py["batch"]["ours_numpy/f"]["median"] / py["batch_n"] * 1e9
        add(
            f"numpy batch `f` < 100 ns per state (N = {py['batch_n']:,})",
            name,
            v,
            100.0,
            f"{v:.1f} ns/state",
            "numpy makes one pass over the N states per operation (about 80, 6 of them sin/cos), each "
            "writing a new 0.8 MB temporary; the time per state is the sum of those passes. Going below means "
            "fusing them (one compiled loop over the states, as the C `f` at tens of ns per state).",
        )
    g = results["generation"]["median"]
    add(
        "`make derive` (all models) < 10 s",
        f"{results['machine']['cores']} cores",
        g,
        10.0,
        f"{g:.1f} s",
        "the time is SymPy's: deriving, differentiating and CSE of every model.",
    )
    first = next(iter(results["mcu"]))
    ours = results["mcu"][first]["ours"]
    add(
        "Cortex-M4F float `f` + `jacobians` + `rk4` < 2 KiB",
        first,
        ours["f_jac_rk4"],
        2048.0,
        f"{ours['f_jac_rk4']} bytes",
    )
    head = [
        (
            'Timing targets are judged on medians of this run; a margin marked "within run-to-run noise" '
            f"(under {NOISE:.0%}) can come out the other way in another run on this shared machine."
        ),
        "",
        "| target | where | measured | result | margin |",
        "|---|---|---|---|---|",
    ]
    return head + rows, notes


def markdown(results: dict) -> str:
    mach = results["machine"]
    args = results["args"]
    out = [
        "# Benchmarks",
        "",
        "<!-- Produced by `make bench` (bench/run.py); edit bench/, not this file. -->",
        "This file is written by `make bench` (`.venv/bin/python -m bench.run`, see [bench/run.py](../bench/run.py));",
        "it is not a `generated/` file and is not checked by `make check-generated`. Run it again to refresh the numbers.",
        "",
        (
            f"Measured {time.strftime('%Y-%m-%d')} in one run of {results['seconds']:.0f} s on: "
            f"**{mach['cpu']}, {mach['cores']} cores** ({mach['os']})."
        ),
        (
            f"Load average (1, 5, 15 min) {', '.join(f'{v:.2f}' for v in results['load_start'])} at the start and "
            f"{', '.join(f'{v:.2f}' for v in results['load_end'])} at the end; other processes kept "
            f"{results['busy_start']:.0%} / {results['busy_end']:.0%} of the cores busy in a 1 s sample before / after"
            + (
                ": other work shared the cores during the run, so absolute times are noisy; "
                if _loaded(results)
                else ": the machine was otherwise idle; "
            )
            + "the ratios are between implementations timed interleaved in the same run."
        ),
        "",
        "| tool | version |",
        "|---|---|",
        f"| gcc (harness, every C/C++ translation unit) | {mach['gcc']}; {mach['g++']} |",
        f"| clang (installed, not used for the timings) | {mach['clang']} |",
        f"| arm-none-eabi-gcc | {mach['arm-none-eabi-gcc']} |",
        f"| Python | {mach['python']} (CPython) |",
        f"| SymPy / CasADi / numpy | {mach['sympy']} / {mach['casadi']} / {mach['numpy']} |",
        f"| SymForce | {mach['symforce']} (PyPI, in `.venv-bench`), Eigen {mach['eigen']} (Debian libeigen3-dev) |",
        "",
        (
            f"Reproduce: `make bench` (this run: {results['seconds']:.0f} s after set-up; "
            f"`.venv/bin/python -m bench.run --models {' '.join(results['models'])} --repeats {args['repeats']}` "
            "once both venvs exist). Raw numbers, quartiles included: `build/bench/results.json`."
        ),
        "",
        "SymForce 0.12.0 requires `sympy>=1.11`, so it resolves together with this project's `sympy==1.14.0`",
        "(`pip install -e '.[bench]'` works in one venv); `make bench` still installs it into its own",
        "`.venv-bench`, so the environment of `make derive` and `make test` never changes.",
        "",
        "## Targets",
        "",
    ]
    rows, notes = _target_rows(results)
    out += rows
    if notes:
        out += ["", "What limits the missed ones:", "", *notes]
    out += [
        "",
        "## Generated C, ns per call",
        "",
        (
            f"Median of {args['repeats']} interleaved repeats, each repeat timing every implementation once (in a fresh "
            f"random order) over a batch of about {args['batch_ms']:g} ms of calls; in parentheses the ratio to ours. "
            "The last row is ours divided by the fastest of SymPy / CasADi / SymForce (the floor and the "
            f"harness overhead are not candidates). Largest interquartile range of any entry: {_spread(results):.0%} "
            "of its median."
        ),
        "",
    ]
    for name, c in results["c"].items():
        for precision in ("double", "float"):
            out += [f"### {name}, {precision}", "", *_c_table(name, c, precision), ""]
    out += [
        "How these were measured:",
        "",
        (
            "- C timing harness [bench/harness/harness.c](../bench/harness/harness.c), every translation unit built "
            "with `gcc/g++ -O2` (no `-march`, so no FMA or AVX: what a portable build gets), `-std=c99` / `-std=c++17`."
        ),
        (
            "- Each implementation is its own translation unit, called through a function pointer with the same "
            "signature (`void impl_f(const double *x, const double *u, const double *p, double *xdot)`, "
            "`impl_jacobians(x, u, p, A, B)`, `impl_f_and_jacobians(x, u, p, xdot, A, B)`, `impl_rk4(x, u, p, dt, x_next)`). "
            "A and B are dense and row-major everywhere, every entry written."
        ),
        (
            f"- Inputs cycle through a table of {1024} random rows of x, u and p (angles up to 1 rad, rates up to "
            "2 rad/s, rotor speeds hover +-25 %, parameters +-20 %, unit quaternions), a new row every call; one "
            "output entry per call is summed into a volatile sink."
        ),
        (
            "- Before timing, every implementation and function is compared with SymPy `lambdify` of the model (and an "
            "RK4 around it) at 16 rows: |impl - ref| <= rtol (|ref| + max |ref| of that output), rtol 1e-9 in double, "
            "2e-4 in float; a disagreement aborts the run naming the implementation."
        ),
        "- **ours**: the committed `generated/c/<model>.c` and `<model>_f32.c`, compiled as they are.",
        (
            "- **SymPy cse + C99 printer**: `sympy.cse` with its defaults and `sympy.printing.c.C99CodePrinter` "
            "(float: `type_aliases={real: float32}`) of the same f and [A, B], every entry assigned, none of our "
            "printer's choices (powers stay `pow(x, 2)`, which gcc turns into x*x). Its RK4 is composed around its f."
        ),
        (
            "- **CasADi codegen**: `casadi.CodeGenerator` of the CasADi backend's functions "
            "(`derive.casadi_backend.build_functions`), A and B `densify`-ed and transposed so they come out dense "
            "row-major; float is the `casadi_real=float` option. CasADi's RK4 is the backend's `rk4` (its own graph)."
        ),
        (
            "- **SymForce C++**: `symforce.codegen.Codegen` with `CppConfig(use_maps_for_outputs=True)` of the same "
            "expressions (bench/symforce_gen.py converts `build_model(name).rhs` and its SymPy Jacobians into "
            "`sf.Symbol` expressions node by node), A^T and B^T as outputs so Eigen's column-major storage is A, B "
            "row-major; templated on Scalar, instantiated for double and float. The wrappers pass the harness's "
            "buffers as `Eigen::Matrix` references without copying (gcc -O2 keeps SymForce's template a separate function, so the wrapper adds one direct call; CasADi's wrappers likewise). **SymForce has no RK4**: the harness composes "
            "one around SymForce's f with the stage loops of our own rk4 (`derive.printing.c_rk4_body`); our double rk4 "
            "also hoists the terms of u and p out of the stages, our float rk4 calls f four times."
        ),
        (
            "- **floor**: only the model's distinct sin/cos calls, stored (gcc pairs sin and cos of one angle into "
            "one `sincos`); its `rk4` makes four rounds of them, each round's arguments depending on the previous "
            "round's results like RK4 stages. quat_x has no trigonometry, hence no floor."
        ),
        "- **harness overhead**: an f that only adds three inputs: the loop and the indirect call by themselves.",
        "",
        "## Operations after CSE",
        "",
        (
            'Ours: the "Operations after CSE" comment of each generated function; SymPy: `count_ops` after '
            '`sympy.cse` (the same measure as ours); SymForce: the "Total ops" comment of its output.'
        ),
        "",
        "| model | function | ours | SymPy cse | SymForce |",
        "|---|---|---:|---:|---:|",
    ]
    for name, c in results["c"].items():
        for kind in ("f", "jacobians", "f_and_jacobians"):
            ops = c["ops"]
            out.append(
                f"| {name} | `{kind}` | {ops['ours'][kind]} | {ops['sympy'][kind]} | {ops['symforce'][kind]} |"
            )
        out.append(f"| {name} | `rk4` | {c['ops']['ours']['rk4']} | 4 x f + stages | 4 x f + stages |")
    out += [
        "",
        *_python_sections(results),
        *_trajectory_section(results),
        *_generation_section(results),
        *_mcu_section(results),
    ]
    return "\n".join(out).rstrip() + "\n"


def _python_sections(results: dict) -> list[str]:
    out = []
    for name, py in results["python"].items():
        pc, sf = py["per_call"], py["symforce_process"]["results"]
        rows = [
            ("ours: generated Python (`math`, lists)", "ours"),
            ("SymPy `lambdify` (`math`, lists)", "lambdify"),
            ("CasADi Function (compiled), numpy in, DM out", "casadi"),
        ]
        out += [
            f"## Python on CPython, {name}, per call",
            "",
            (
                f"Median of {results['args']['py_repeats']} interleaved repeats of 1000 calls (2000 in the SymForce "
                "process), cycling through 64 inputs; in parentheses the ratio to ours."
            ),
            "",
            "| implementation | `f` | `jacobians` | `rk4` |",
            "|---|---:|---:|---:|",
        ]
        for label, key in rows:
            cells = []
            for kind in ("f", "jacobians", "rk4"):
                v = pc.get(f"{key}/{kind}")
                if v is None:
                    cells.append("")
                elif key == "ours":
                    cells.append(f"**{_us(v['median'])}**")
                else:
                    cells.append(f"{_us(v['median'])} ({v['median'] / pc[f'ours/{kind}']['median']:.2f})")
            out.append(f"| {label} | " + " | ".join(cells) + " |")
        for key, label in (
            ("ours", "ours, in the .venv-bench process beside SymForce"),
            ("symforce", "SymForce Python backend (numpy arrays in and out)"),
        ):
            cells = []
            for kind in ("f", "jacobians"):
                v = sf[f"{key}/{kind}"]["median"]
                ratio = "" if key == "ours" else f" ({v / sf[f'ours/{kind}']['median']:.2f} of ours there)"
                cells.append(f"{_us(v)}{ratio}")
            out.append(f"| {label} | " + " | ".join(cells) + " | |")
        out += [
            "",
            (
                "SymForce's Python needs SymForce's `sym` package, so it is timed in `.venv-bench` "
                f"(same CPython {py['symforce_process']['python']}), interleaved with our generated Python in that "
                "process; the SymForce ratios are taken there. Both were first checked against each other at all 64 inputs."
            ),
            "",
            f"### Batches, {name}, per state at N = {py['batch_n']:,}",
            "",
            (
                "One call on N states (x: NX x N, u: NU x N, p: one parameter vector); median of "
                f"{results['args']['batch_repeats']} interleaved repeats."
            ),
            "",
            "| implementation | `f` ns/state | `jacobians` ns/state |",
            "|---|---:|---:|",
        ]
        b, n = py["batch"], py["batch_n"]
        for key, label in (
            ("ours_numpy", f"ours: `generated/python/{name}_numpy.py`"),
            ("casadi_batch", "CasADi mapped Function (`evaluate_batch`, numpy in and out)"),
            ("lambdify_numpy", "SymPy `lambdify` (numpy)"),
        ):
            cells = [
                f"{b[f'{key}/{k}']['median'] / n * 1e9:.1f}" if f"{key}/{k}" in b else ""
                for k in ("f", "jacobians")
            ]
            out.append(f"| {label} | " + " | ".join(cells) + " |")
        out.append("")
    return out


def _trajectory_section(results: dict) -> list[str]:
    out = []
    for name, tr in results["trajectory"].items():
        r = tr["results"]
        best = r["c"]["median"]
        out += [
            f"## Whole trajectories, {name}: 10 s of flight at 1 kHz ({tr['steps']:,} RK4 steps), driven from Python",
            "",
            (
                f"Median of {results['args']['traj_repeats']} interleaved repeats; rotor speeds vary every step "
                "(hover +-2 %), every state is kept. The three trajectories agree to 1e-9 of the largest state."
            ),
            "",
            "| path | ms per trajectory | us per step | ratio to C |",
            "|---|---:|---:|---:|",
        ]
        for key, label in (
            ("c", "generated C: one ctypes call of a harness loop over `rk4` (bench/harness/trajectory.c)"),
            ("casadi", "CasADi: `rk4.mapaccum(10000)` of the compiled backend, one call"),
            ("python", "generated Python, step by step"),
        ):
            v = r[key]["median"]
            out.append(f"| {label} | {v * 1e3:.2f} | {v / tr['steps'] * 1e6:.3f} | {v / best:.1f} |")
        out += [
            "",
            (
                "The CasADi path is one call from Python, but CasADi's virtual machine runs the mapaccum loop and "
                "calls the compiled step through its generic interface once per step; generating C for the "
                "mapaccum function itself would move the loop into C as well."
            ),
            "",
        ]
    return out


def _generation_section(results: dict) -> list[str]:
    g = results["generation"]
    return [
        "## Generation",
        "",
        (
            f"`python -m derive generate --root <fresh temporary directory>` (what `make derive` runs) in a fresh "
            f"process, {len(g['seconds'])} times: median **{g['median']:.1f} s** "
            f"({', '.join(f'{s:.1f}' for s in g['seconds'])} s) for every model, {g['files']} files."
        ),
        "",
    ]


def _mcu_section(results: dict) -> list[str]:
    out = [
        "## Cortex-M4F code size, float",
        "",
        (
            "`arm-none-eabi-gcc -Os -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard -ffunction-sections`; "
            "bytes of code per function (`arm-none-eabi-nm -S`; for CasADi its evaluation function and static helpers, "
            'not its metadata API). "Linked" is the `.text` of an image calling `f`, `jacobians` and `rk4`, linked '
            "with newlib-nano's libm and libgcc and `--gc-sections`, so it includes the math routines each needs. "
            "Software double routines: `__aeabi_d*` (and `__aeabi_f2d`, float to double), which the Cortex-M4F FPU "
            "cannot do in hardware."
        ),
        "",
        "| model | function | ours (`*_f32.c`) | CasADi `casadi_real=float` |",
        "|---|---|---:|---:|",
    ]
    for name, m in results["mcu"].items():
        o, c = m["ours"], m["casadi"]
        for kind in ("f", "jacobians", "rk4", "f_and_jacobians"):
            out.append(f"| {name} | `{kind}` | {o['per_function'][kind]} | {c['per_function'][kind]} |")
        out.append(
            f"| {name} | **`f` + `jacobians` + `rk4`** | **{o['f_jac_rk4']}** | **{c['f_jac_rk4']}** |"
        )
        out.append(f"| {name} | linked image (.text) | {o['linked']['text']} | {c['linked']['text']} |")
        out.append(
            f"| {name} | external routines needed (`nm -u`) | {', '.join(o['undefined'])} | "
            f"{', '.join(c['undefined'])} |"
        )
        out.append(
            f"| {name} | `__aeabi_d*` needed / linked | {len(o['aeabi_d'])} / {len(o['linked']['aeabi_d'])} | "
            f"{len(c['aeabi_d'])} / {len(c['linked']['aeabi_d'])} |"
        )
        out.append(
            f"| {name} | all soft-double routines needed / linked | {len(o['soft_double'])} / "
            f"{len(o['linked']['soft_double'])} | {len(c['soft_double'])} / {len(c['linked']['soft_double'])} |"
        )
    out += [
        "",
        (
            "CasADi's float option changes only its `casadi_real` typedef: its code still calls the double `sin`, "
            "`cos` and `sqrt` and converts to and from double around them, so the image links newlib's double math "
            "and libgcc's software double arithmetic. Ours calls `sinf`/`cosf`/`sqrtf` only; for a model with "
            "trigonometry most of ours' linked size is newlib's `sinf`/`cosf` (argument reduction included)."
        ),
        "",
    ]
    return out
