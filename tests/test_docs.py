"""README.md and docs/*.md work when followed literally: every code block is run, and its output compared where shown.

The pages are README.md and every docs/*.md but the generated ones (:data:`GENERATED_PAGES`:
docs/equations.md is written by ``make derive``, docs/benchmarks.md by ``make bench``). How each
block is checked (a ``<!-- readme-test: KIND -->`` line right before a fence names its kind):

* ``python`` blocks run with this interpreter (the ``.venv`` one under ``make test``) from the
  repository root; a plain fenced block right after one is its expected output, compared exactly.
* ``console`` blocks: every ``$ command`` runs in bash from the repository root, and the lines after
  it, up to the next ``$``, are its expected output (stdout then stderr), compared exactly. The
  one-time notice of a simulation library being compiled into its cache is not part of it.
* ``c-program NAME`` is a complete C program and ``scenario NAME`` a complete scenario file; the
  ``c-build`` (or ``scenario-run``) console block after it runs as printed, from a folder laid out
  like the repository root (``generated`` and ``.venv`` linked to the real ones) with the file saved
  under its name, so that its output is compared too. ``c-unit`` is a translation unit: compiled
  warning-free.
* ``dry-run`` sh blocks are make commands: ``make -n`` checks each target exists and its recipe expands
  (running them for real is the job of ``make test`` itself and of tests/test_firmware.py).
* ``toml-excerpt`` parses as TOML and every parameter it shows is accepted by the loader.
* ``sweep`` is a complete sweep file (docs/sweeps.md): it loads (:func:`derive.sweep.spec.parse_sweep`).
* ``layout`` is the repository's layout, compared with the tree both ways.
* ``cmake-consumer`` and ``make-consumer`` are built by tests/test_consumers.py, ``wheel`` is run by
  tests/test_wheel.py, ``fmu-rebuild`` by tests/test_fmu.py.
* ``not-run TOOL: REASON`` is code for a tool this machine cannot have (MATLAB, OpenModelica): it is
  not run, the marker says why, and the paragraph around it must say that it is not tested.

A block of any other kind, or a plain block that is not a python block's output, fails the test, so
nothing on a page escapes it. tests/test_readme.py re-exports :data:`BLOCKS` and
:func:`console_steps` for the test files that build blocks of their own kinds.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from collections import Counter
from dataclasses import dataclass, fields
from pathlib import Path

import pytest
from conftest import require_tool

from derive.airframes import AirframeError, parse_airframe

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"
#: Pages another program writes: not hand-written, so not run here (each says so in its first lines).
GENERATED_PAGES = ("equations.md", "benchmarks.md")
#: Every hand-written page, README first.
PAGES = (README, *sorted(p for p in DOCS.glob("*.md") if p.name not in GENERATED_PAGES))
ELSEWHERE = {"cmake-consumer", "make-consumer", "wheel", "fmu-rebuild"}  # checked by another test file
FILES = {"c-program": "c-build", "scenario": "scenario-run"}  # a file, and the block that runs it
README_LINES = 300


def page_name(path: Path) -> str:
    """``README.md``, ``docs/simulation.md``: the page as the repository names it."""
    return str(path.relative_to(ROOT))


@dataclass(frozen=True)
class Block:
    """One fenced code block of a page: its language, marker, text and 1-based first line."""

    language: str
    kind: str
    argument: str
    text: str
    line: int
    output: str | None = None  # the plain block right after a python block
    page: str = "README.md"


def page_blocks(text: str, page: str = "README.md") -> list[Block]:
    """Every fenced block of a page's text; a plain block right after a python block becomes its ``output``."""
    lines = text.split("\n")
    raw: list[tuple[str, str, str, int, int]] = []  # language, marker, text, first line, end line
    i = 0
    while i < len(lines):
        if lines[i].startswith("```"):
            language = lines[i][3:].strip()
            marker = re.fullmatch(r"<!-- readme-test: (.+?) -->", lines[i - 1]) if i else None
            end = next(j for j in range(i + 1, len(lines)) if lines[j] == "```")
            raw.append((language, marker[1] if marker else "", "\n".join(lines[i + 1 : end]) + "\n", i + 1, end))
            i = end + 1
        else:
            i += 1
    blocks: list[Block] = []
    skip = set()
    for n, (language, marker, body, first, end) in enumerate(raw):
        if n in skip:
            continue
        kind, _, argument = marker.partition(" ")
        output = None
        if language == "python" and n + 1 < len(raw):
            nxt = raw[n + 1]
            if nxt[0] == "" and not nxt[1] and all(not ln.strip() for ln in lines[end + 1 : nxt[3] - 1]):
                output, skip = nxt[2], skip | {n + 1}
        blocks.append(Block(language, kind or language, argument, body, first, output, page))
    return blocks


def readme_blocks(text: str | None = None) -> list[Block]:
    """The blocks of ``text`` (as README's), or without it every page's blocks (:data:`BLOCKS`)."""
    if text is None:
        return [b for page in PAGES for b in page_blocks(page.read_text(encoding="utf-8"), page_name(page))]
    return page_blocks(text)


BLOCKS = readme_blocks()


def _ids(blocks: list[Block]) -> list[str]:
    return [f"{b.page}-{b.kind}-line{b.line}" for b in blocks]


def _of_kind(*kinds: str) -> list[Block]:
    return [b for b in BLOCKS if b.kind in kinds]


def _where(block: Block) -> str:
    return f"{block.page} line {block.line}"


def _env() -> dict[str, str]:
    """This environment without the variables of a make that may be running the suite."""
    return {k: v for k, v in os.environ.items() if k not in {"MAKEFLAGS", "MFLAGS", "MAKELEVEL"}}


def console_steps(text: str) -> list[tuple[str, str]]:
    """``(command, expected output)`` for every ``$ `` line of a console block."""
    steps: list[tuple[str, list[str]]] = []
    for line in text.rstrip("\n").split("\n"):
        if line.startswith("$ "):
            steps.append((line[2:], []))
        else:
            assert steps, f"console block starts with output, not a command: {line!r}"
            steps[-1][1].append(line)
    return [(command, "\n".join(out).rstrip("\n")) for command, out in steps]  # blank lines between commands


#: What a command prints once per compiled model and never again (derive.sim.plant's cache notice):
#: whether it shows depends on what ran before, so the pages leave it out and the comparison too.
_CACHE_NOTICE = re.compile(r"derive\.sim: building the simulation library of \S+ \(once; it is kept in .*\)\n?")


def run_console(text: str, cwd: Path) -> None:
    for command, expected in console_steps(text):
        result = subprocess.run(
            ["bash", "-c", command], cwd=cwd, env=_env(), capture_output=True, text=True, timeout=900, check=False
        )
        printed = (result.stdout + _CACHE_NOTICE.sub("", result.stderr)).rstrip("\n")
        assert "Traceback" not in printed, f"$ {command}\n{printed}"
        if expected:
            assert printed == expected, f"$ {command}\n--- the page shows:\n{expected}\n--- it prints:\n{printed}"
        else:
            assert result.returncode == 0, f"$ {command} failed ({result.returncode}):\n{printed}"


# -- what the pages hold ------------------------------------------------------------------------


def test_every_block_has_a_known_kind():
    known = {"python", "console", "c-unit", "dry-run", "toml-excerpt", "sweep", "layout", "not-run"}
    known |= ELSEWHERE | set(FILES) | set(FILES.values())
    unknown = [f"{_where(b)}: {b.language or 'plain'} block of kind {b.kind!r}" for b in BLOCKS if b.kind not in known]
    assert not unknown, "blocks no test checks: " + "; ".join(unknown)
    plain = [_where(b) for b in BLOCKS if b.kind == "" or (b.language == "" and b.kind not in ELSEWHERE | {"layout"})]
    assert not plain, f"plain blocks that are neither the output of a python block nor marked: {plain}"
    # The fragments that the other test files build are where they expect them, once each.
    counts = Counter(b.kind for b in BLOCKS)
    for kind in (*ELSEWHERE, "c-program", "c-build", "layout"):
        assert counts[kind] == 1, f"{counts[kind]} blocks of kind {kind!r}, expected one"


def test_code_that_is_not_run_says_why_and_that_it_is_untested():
    blocks = _of_kind("not-run")
    assert blocks, "no not-run block: is the kind still needed?"
    for block in blocks:
        marker = re.fullmatch(r"(\S+): (.+)", block.argument)
        assert marker and len(marker[2].split()) >= 3, (
            f"{_where(block)}: a not-run marker names its tool and the reason, "
            f"<!-- readme-test: not-run TOOL: REASON -->, not {block.argument!r}"
        )
        text = (ROOT / block.page).read_text(encoding="utf-8").split("\n")
        around = " ".join(" ".join(text[max(0, block.line - 12) : block.line + 16]).split())
        assert marker[1] in around and "not tested" in around, f"{_where(block)}: no 'not tested' beside it"


def test_a_not_run_block_without_a_reason_fails():
    """The rule above on a page of two blocks: the marker without a reason is what it rejects."""
    page = "<!-- readme-test: not-run MATLAB -->\n```matlab\nx = 1\n```\n"
    (block,) = page_blocks(page)
    assert block.kind == "not-run" and not re.fullmatch(r"(\S+): (.+)", block.argument)


def test_pages_never_use_a_bare_python_or_module_command():
    """Commands run as printed: the command line is .venv/bin/quadcopter-derive (or .venv/bin/python)."""
    for block in _of_kind("console", "c-build", "scenario-run", "wheel", "dry-run"):
        for line in block.text.splitlines():
            command = line[2:] if line.startswith("$ ") else line if block.kind == "dry-run" else ""
            assert not re.match(r"(python|pip|pytest|quadcopter-derive)\b", command), f"{_where(block)}: {line}"


def test_no_command_runs_twice():
    """Every console command and python block appears once over all pages, so none is run twice:
    a page that needs one another page runs links to it."""
    runs = [(c, b) for b in _of_kind("console", "c-build", "scenario-run") for c, _ in console_steps(b.text)]
    runs += [(b.text, b) for b in _of_kind("python")]
    counts = Counter(text for text, _ in runs)
    twice = {text: [_where(b) for t, b in runs if t == text] for text, n in counts.items() if n > 1}
    assert not twice, f"run more than once: {twice}"


def test_generated_pages_say_what_writes_them():
    for name in GENERATED_PAGES:
        head = "\n".join((DOCS / name).read_text(encoding="utf-8").splitlines()[:5])
        assert re.search(r"Generated by make derive|Produced by `make bench`", head), name


def test_readme_is_short_and_links_every_page():
    text = README.read_text(encoding="utf-8")
    lines = text.count("\n") + (not text.endswith("\n"))
    assert lines <= README_LINES, f"README.md has {lines} lines, at most {README_LINES}: move a section to docs/"
    linked = set(re.findall(r"\]\((docs/[\w.-]+\.md)(?:#[\w-]*)?\)", text))
    pages = {page_name(p) for p in PAGES[1:]}
    assert pages, "no docs/ pages"
    assert not pages - linked, f"pages README.md does not link to: {sorted(pages - linked)}"
    for command in ("make derive", "make test"):  # CI and the project's rules name them
        assert f"{command} " in text, command
    assert "## Quick start" in text


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    anchors: set[str] = set()
    for heading in re.findall(r"^#+ (.+)$", path.read_text(encoding="utf-8"), re.MULTILINE):
        slug, n = _slug(heading), 0
        while (slug if n == 0 else f"{slug}-{n}") in anchors:
            n += 1
        anchors.add(slug if n == 0 else f"{slug}-{n}")
    return anchors


def test_every_relative_link_resolves():
    """Links between the pages (and to files of the repository) point at something that exists."""
    for page in PAGES:
        text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.DOTALL)
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"[a-z]+:", target):
                continue
            path, _, anchor = target.partition("#")
            resolved = (page.parent / path).resolve() if path else page
            assert resolved.exists(), f"{page_name(page)}: link to {target}: no such file"
            if anchor and resolved.suffix == ".md":
                assert anchor in _anchors(resolved), f"{page_name(page)}: link to {target}: no such heading"


# -- running the blocks -------------------------------------------------------------------------


@pytest.mark.parametrize("block", _of_kind("python"), ids=_ids(_of_kind("python")))
def test_python_block_runs_and_prints_what_the_page_shows(block, tmp_path):
    script = tmp_path / "example.py"
    script.write_text(block.text, encoding="utf-8")
    result = subprocess.run(
        [sys.executable, str(script)], cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=900, check=False
    )
    assert result.returncode == 0, result.stdout + result.stderr
    if block.output is not None:
        assert result.stdout == block.output, f"the page shows:\n{block.output}\nit prints:\n{result.stdout}"


@pytest.mark.parametrize("block", _of_kind("console"), ids=_ids(_of_kind("console")))
def test_console_block_prints_what_the_page_shows(block):
    before = _generated_snapshot()
    run_console(block.text, ROOT)
    assert _generated_snapshot() == before, f"a command of {block.page} changed the committed generated/"


def _generated_snapshot() -> dict[str, bytes]:
    base = ROOT / "generated"
    return {str(p.relative_to(base)): p.read_bytes() for p in sorted(base.rglob("*")) if p.is_file()}


def _file_runs() -> list[tuple[list[Block], Block]]:
    """(the file blocks, the block that runs them): each run block with the file blocks of its page
    since the previous run block."""
    pairs, files = [], []
    for block in BLOCKS:
        if block.kind in FILES:
            files.append(block)
        elif block.kind in FILES.values():
            assert files and all(FILES[f.kind] == block.kind and f.page == block.page for f in files), _where(block)
            pairs.append((files, block))
            files = []
    assert not files, f"file blocks that nothing runs: {[_where(f) for f in files]}"
    return pairs


@pytest.mark.parametrize("files, run", _file_runs(), ids=[_ids([run])[0] for _, run in _file_runs()])
def test_file_block_runs_as_the_page_says(files, run, tmp_path):
    """The file saved under its name in a folder laid out like the repository root, then the commands."""
    if run.kind == "c-build":
        require_tool("cc", "gcc")
    for block in files:
        assert block.argument, f"{_where(block)}: {block.kind} names no file"
        (tmp_path / block.argument).write_text(block.text, encoding="utf-8")
    for name in ("generated", ".venv"):
        if (ROOT / name).exists():
            (tmp_path / name).symlink_to(ROOT / name)
    (tmp_path / "build").mkdir()
    run_console(run.text, tmp_path)


def test_c_unit_compiles_warning_free(tmp_path):
    cc = require_tool("gcc", "gcc")
    for block in _of_kind("c-unit"):
        source = tmp_path / f"unit_{block.line}.c"
        source.write_text(block.text, encoding="utf-8")
        flags = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-Wdouble-promotion", "-Wshadow"]
        cmd = [cc, *flags, f"-I{ROOT / 'generated' / 'c'}", "-c", str(source), "-o", str(tmp_path / "unit.o")]
        result = subprocess.run(cmd, capture_output=True, text=True, check=False)
        assert result.returncode == 0, f"{_where(block)}:\n{result.stderr}"


@pytest.mark.parametrize("block", _of_kind("dry-run"), ids=_ids(_of_kind("dry-run")))
def test_make_commands_exist(block):
    require_tool("make", "make")
    commands = [line.split("#")[0].strip() for line in block.text.splitlines() if line.strip()]
    assert commands and all(c.startswith("make ") for c in commands), commands
    for command in commands:
        dry = ["make", "-n", *command.split()[1:]]
        result = subprocess.run(dry, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=120, check=False)
        assert result.returncode == 0, f"{command}: {result.stderr}"


def test_toml_excerpt_is_a_valid_start_of_a_parameter_file():
    blocks = _of_kind("toml-excerpt")
    assert blocks
    for block in blocks:
        data = tomllib.loads(block.text)
        with pytest.raises(AirframeError) as info:
            parse_airframe(data, block.page)
        # What it shows is accepted; what it leaves out ("...") is the first thing missing.
        assert f"{block.page}: parameters.l: missing" in str(info.value)


def test_sweep_blocks_load():
    from derive.sweep.spec import parse_sweep

    blocks = _of_kind("sweep")
    assert blocks
    for block in blocks:
        sweep = parse_sweep(tomllib.loads(block.text), _where(block), "example", ROOT)
        assert sweep.samples(0, 3).shape == (3,)


def test_the_example_scenario_uses_every_table_and_top_level_key():
    """docs/simulation.md's example, but for [estimator]: its filter models no wind, which the example
    flies in (docs/estimation.md says why); docs/estimation.md flies the shipped estimator scenarios."""
    from derive.sim.scenario_tables import TOP_LEVEL as _TOP_LEVEL

    (block,) = _of_kind("scenario")
    assert set(tomllib.loads(block.text)) == set(_TOP_LEVEL) - {"estimator"}
    assert "[estimator]" in (DOCS / "estimation.md").read_text(encoding="utf-8")


def test_no_page_block_parses_wrongly():
    """The block parser itself, on a small text: a python block and its output, a marked block."""
    text = "x\n```python\nprint(1)\n```\n\n```\n1\n```\n<!-- readme-test: c-unit -->\n```c\nint x;\n```\n"
    blocks = page_blocks(text, "docs/x.md")
    assert [(b.kind, b.text, b.output, b.page) for b in blocks] == [
        ("python", "print(1)\n", "1\n", "docs/x.md"),
        ("c-unit", "int x;\n", None, "docs/x.md"),
    ]
    assert shutil.which("bash"), "the console blocks run in bash"


# -- tables that mirror declarations in the code --------------------------------------------------


def _table_rows(text: str) -> list[list[str]]:
    """The cells of every table row (header and rule excluded); ``\\|`` is a literal bar."""
    rows = []
    for line in text.splitlines():
        if line.startswith("|") and not re.fullmatch(r"\|(?:-+\|)+", line):
            rows.append([cell.strip().replace("\\|", "|") for cell in re.split(r"(?<!\\)\|", line)[1:-1]])
    return rows


def _code(cell: str) -> list[str]:
    return re.findall(r"`([^`]+)`", cell)


def test_plausible_range_table_is_the_declared_one():
    """The airframes page's table of ranges against derive.params (the table is documentation; params.py decides)."""
    from derive.params import HOVER_SPEED_RANGE, PARAMS

    text = (DOCS / "airframes.md").read_text(encoding="utf-8")
    rows = {}
    for line in text.splitlines():
        if match := re.fullmatch(r"\| `(\w+)` \| ([\w ]+) \| (\S+) \| (\S+) (.+?) \| (yes|no) \| (.+) \|", line):
            rows[match[1]] = match.groups()[1:]
    for p in PARAMS:
        dimension, low, high, unit, zero, reason = rows[p.name]
        assert (dimension, float(low), float(high), unit) == (p.dimension, p.low, p.high, p.unit), p.name
        assert (zero == "yes") == p.may_be_zero and reason == p.reason, p.name
    low, high, reason = HOVER_SPEED_RANGE
    assert f"| {low:g} | {high:g} rad/s | no | {reason} |" in text


def _section(path: Path, heading: str) -> str:
    text = path.read_text(encoding="utf-8")
    start = text.index(f"\n{heading}\n")
    end = text.find("\n## ", start + 1)
    return text[start : end if end >= 0 else len(text)]


def test_options_page_lists_every_option_and_what_it_adds():
    """docs/options.md's table against each option applied to rigid_x (derive.options.OPTIONS)."""
    from derive import build_model
    from derive.catalog import custom
    from derive.options import OPTIONS

    base = build_model("rigid_x")
    text = (DOCS / "options.md").read_text(encoding="utf-8")
    rows = {_code(r[0])[0]: r for r in _table_rows(_section(DOCS / "options.md", "## What each option adds"))[1:]}
    assert list(rows) == list(OPTIONS), "one row per option, in the order they are applied"
    for option in OPTIONS:
        model = custom("rigid_x", (option,))
        added = [
            [n for n in model.state_names if n not in base.state_names],
            [n for n in model.input_names if n not in base.input_names],
            [n for n in model.param_names if n not in base.param_names],
            [n for n in model.output_names if n not in base.output_names],
        ]
        # the cells name what it adds to rigid_x; "instead of Omega1..4" and the quaternion models'
        # mocap_qw .. mocap_qz are remarks beside them
        listed = [[n for n in _code(cell) if n != "Omega1..4" and not n.startswith("mocap_q")] for cell in rows[option][1:]]
        assert listed == added, f"{option}: the page shows {listed}, the option adds {added}"
        assert f"**`{option}`**" in text, f"{option}: no paragraph of its own"


def test_options_page_lists_every_option_parameter():
    from derive.params import OPTION_SECTIONS

    rows = _table_rows(_section(DOCS / "options.md", "## Option parameters"))[1:]
    documented = [(_code(r[0])[0], _code(r[1])[0], r[2], r[3]) for r in rows]
    declared = [(p.name, f"[{section}]", p.unit, p.description) for section, ps in OPTION_SECTIONS.items() for p in ps]
    assert documented == declared


def test_sweeps_page_lists_every_key_and_metric():
    """docs/sweeps.md's tables against derive.sweep.spec's keys and derive.sweep.metrics' metrics."""
    from derive.controllers.gains import numeric_parameters
    from derive.sweep import metrics, spec

    tables = {t.split("\n", 1)[0]: _table_rows(t)[1:] for t in _section(DOCS / "sweeps.md", "## A sweep file").split("\n### ")}
    assert [_code(r[0])[0] for r in tables["Top level"]] == list(spec.TOP_LEVEL)
    keys = [k for r in tables["A varied key"] for k in _code(r[0])]
    assert keys == ["distribution", *(k for ks in spec.DISTRIBUTIONS.values() for k in ks), *spec.RELATIVE, "points"]
    listed = [k for r in tables["What varies"] for k in _code(r[0])]
    gust = [k for k in listed if k.startswith("wind.")]
    listed = [k for k in listed if not k.startswith("wind.")]
    prefixes = [k.split(".<", 1)[0] for k in (*listed[:3], gust[0])]
    assert prefixes == list(spec.VARIED_TABLES), "one row per varied table, in order"
    assert [k.removeprefix("wind.<i>.") for k in gust] == list(spec.GUST_FIELDS)
    settings = [name for name, (loop, _) in numeric_parameters().items() if loop is None]
    assert listed[3:] == [f"controller.gains.{name}" for name in settings]
    rows = [r for r in _table_rows(_section(DOCS / "sweeps.md", "## Metrics")) if r[0] != "metric"]
    declared = [(m.name, m.unit, m.description) for m in (*metrics.FLIGHT_METRICS, *metrics.STEP_METRICS)]
    assert [(_code(r[0])[0], r[1], r[2]) for r in rows] == declared


def _reference_tables() -> dict[str, list[list[str]]]:
    """The tables of docs/simulation.md's scenario reference, by heading (``[wind] / type = "gust"``)."""
    tables: dict[str, list[list[str]]] = {}
    h3 = h4 = ""
    section = _section(DOCS / "simulation.md", "## Scenario reference")
    text = re.sub(r"^```.*?^```$", "", section, flags=re.DOTALL | re.MULTILINE)  # the presets' code block
    for line in text.splitlines():
        if line.startswith("### "):
            h3, h4 = line[4:].replace("`", ""), ""
        elif line.startswith("#### "):
            h4 = line[5:].replace("`", "")
        elif line.startswith("|") and not re.fullmatch(r"\|(?:-+\|)+", line):
            tables.setdefault(f"{h3} / {h4}" if h4 else h3, []).append(_table_rows(line)[0])
    return tables


def test_scenario_reference_has_every_key_the_loader_accepts():
    """Every key of every table the scenario loader accepts, from the declarations it checks keys against."""
    from derive.controllers import gains
    from derive.sim import controller_config, estimator, references, sensors, wind
    from derive.sim.scenario_tables import FAILURE as _FAILURE
    from derive.sim.scenario_tables import LIMITS as _LIMITS
    from derive.sim.scenario_tables import RATES as _RATES
    from derive.sim.scenario_tables import TOP_LEVEL as _TOP_LEVEL

    loops, signals = gains.PIDGains.loop_names(), references.SIGNAL_TYPES
    expected = {
        "Top level": _TOP_LEVEL,
        "[overrides]": ("<parameter>",),
        "[rates]": _RATES,
        "[initial]": ("<state>", "rotors", "phi", "theta", "psi"),  # _initial: states by name, rotors, Euler angles
        "[limits]": _LIMITS,
        **{f'[controller] / type = "{kind}"': keys for kind, keys in controller_config._CONFIG_KEYS.items()},
        "[controller.gains] / loops": loops,
        "[controller.gains] / a loop": tuple(f.name for f in fields(gains.Loop)),
        "[controller.gains] / settings": tuple(f.name for f in fields(gains.PIDGains) if f.name not in loops),
        "[reference] / axes": references.AXES,
        **{f'[reference] / type = "{kind}"': ("type", *req, *opt) for kind, (_, req, opt) in signals.items()},
        **{f'[wind] / type = "{kind}"': ("type", *req, *opt) for kind, (_, req, opt) in wind._TYPES.items()},
        "[sensors.<kind>] / kinds": tuple(sensors.KINDS),
        "[sensors.<kind>] / settings": sensors._KEYS,
        "[[failures]]": _FAILURE,
        "[estimator]": estimator._KEYS,
    }
    tables = _reference_tables()
    missing, unknown = set(expected) - set(tables), set(tables) - set(expected)
    assert not missing and not unknown, f"reference tables: missing {missing}, unknown {unknown}"
    for name, rows in tables.items():
        header, *entries = rows
        assert header == ["key", "type", "unit", "default", "meaning"], f"{name}: columns {header}"
        keys = [_code(row[0])[0] for row in entries]
        accepted = list(expected[name])
        assert keys == accepted, f"{name}: the reference lists {keys}, the loader accepts {accepted}"
        empty = [key for key, row in zip(keys, entries) if len(row) != 5 or not all(row)]
        assert not empty, f"{name}: rows without a type, unit, default or meaning: {empty}"


def test_layout_lists_the_tree():
    """README's layout against the repository, both ways: the top-level folders, every module and folder
    of derive/, derive/analysis/, derive/identify/, derive/sim/, derive/controllers/ and derive/sweep/, every
    folder of templates/; each entry with a description."""
    (block,) = _of_kind("layout")
    listed: dict[str, str] = {}
    parents: list[str] = []
    for line in block.text.splitlines():
        indent = len(line) - len(line.lstrip(" "))
        if not line.strip() or indent >= 8:  # a description's continuation
            continue
        entry, _, description = line.strip().partition(" ")
        assert description.strip(), f"layout: {entry} has no description"
        depth = indent // 2
        parents[depth:] = [entry]
        listed["".join(parents)] = description.strip()

    def children(folder: str, modules: bool) -> set[str]:
        return {
            f"{folder}{p.name}/" if p.is_dir() else f"{folder}{p.name}"
            for p in (ROOT / folder).iterdir()
            if (p.is_dir() and p.name != "__pycache__") or (modules and p.suffix == ".py")
        }

    ignored = {"build", "node_modules", "__pycache__"}
    actual = {
        f"{p.name}/" for p in ROOT.iterdir()
        if p.is_dir() and not p.name.startswith(".") and p.name not in ignored and not p.name.endswith(".egg-info")
    }  # fmt: skip
    actual |= children("derive/", True) | children("derive/sim/", True) | children("derive/controllers/", True)
    actual |= children("derive/analysis/", True) | children("derive/identify/", True) | children("derive/sweep/", True)
    actual |= children("templates/", False)
    missing, stale = sorted(actual - set(listed)), sorted(set(listed) - actual)
    assert not missing and not stale, f"layout: missing {missing}, not in the tree {stale}"
