"""Generated files: reproducible whatever the hash seed, checked for staleness, written atomically."""

from __future__ import annotations

import difflib
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from derive import render

ROOT = Path(__file__).resolve().parent.parent


def run_derive(*args: str, seed: str = "0", cwd: Path = ROOT) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONHASHSEED": seed}
    return subprocess.run([sys.executable, "-m", "derive", *args], check=False, cwd=cwd, env=env, capture_output=True, text=True)


def snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _comment_everywhere(package: Path) -> int:
    """Add comment lines to every module of a copied ``derive/``: at its end and inside its first
    function body. Returns the number of files edited."""
    edited = 0
    for module in sorted(package.rglob("*.py")):
        lines = module.read_text(encoding="utf-8").splitlines(keepends=True)
        for i, line in enumerate(lines):
            if line.startswith("def ") and line.rstrip().endswith(":"):
                lines.insert(i + 1, "    # a comment-only edit, inside a function\n")
                break
        lines.append("# a comment-only edit at the end of the module\n")
        module.write_text("".join(lines), encoding="utf-8")
        edited += 1
    return edited


#: The script of the commented copy's run: it prints which derive it imported, then generates.
_COPY_SCRIPT = (
    "import derive, sys; print(derive.__file__); "
    "from derive.__main__ import main; sys.exit(main(['generate', '--root', sys.argv[1]]))"
)


@pytest.fixture(scope="module")
def derivation(tmp_path_factory) -> Path:
    """One fresh derivation of every model (``derive generate --root``, as ``make derive`` runs it),
    with PYTHONHASHSEED=4242, by a copy of derive/ with comment lines added to every module.

    The committed files were written by ``make derive`` under another hash seed, and CI's
    ``make check-generated`` compares them with a derivation under a random one; so the test that
    this one reproduces them byte for byte fails if the hash seed, or a comment in derive/, changes a
    byte. A failure names the file; ``derive generate`` by hand then tells which it was.
    """
    root = tmp_path_factory.mktemp("seed4242")
    copy = tmp_path_factory.mktemp("checkout")
    shutil.copytree(ROOT / "derive", copy / "derive", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(ROOT / "templates", copy / "templates")
    assert _comment_everywhere(copy / "derive") >= 15
    env = {**os.environ, "PYTHONHASHSEED": "4242", "PYTHONPATH": str(copy)}
    run = subprocess.run([sys.executable, "-c", _COPY_SCRIPT, str(root)], cwd=copy, env=env,
                         capture_output=True, text=True, check=False)  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert run.stdout.splitlines()[0] == str(copy / "derive" / "__init__.py")  # the edited copy ran
    return root


def _copy(derivation: Path, root: Path) -> Path:
    """A checkout-like copy of a fresh derivation at ``root``."""
    for path, data in snapshot(derivation).items():
        (root / path).parent.mkdir(parents=True, exist_ok=True)
        (root / path).write_bytes(data)
    return root


def _reported(stderr: str) -> set[str]:
    """The files a failed check names: differing, missing or stale."""
    return set(
        re.findall(r"^--- (\S+) \(on disk\)$", stderr, re.MULTILINE)
        + re.findall(r"^(?:missing|stale \(not produced by the derivation\)): (\S+)$", stderr, re.MULTILINE)
    )


def test_committed_files_match_a_fresh_derivation(derivation, request):
    """The golden-file check, which is also the hash-seed and comment check (see ``derivation``):
    every model, the default airframe, byte for byte what generated/ and docs/ hold.

    The update switch: ``pytest --update-golden`` (or ``make derive``) writes the fresh files.
    """
    fresh = snapshot(derivation)
    committed = {**{f"generated/{p}": d for p, d in snapshot(ROOT / "generated").items()},
                 "docs/equations.md": (ROOT / "docs" / "equations.md").read_bytes()}  # fmt: skip
    if request.config.getoption("--update-golden"):
        render.write_outputs([render.Output(p, d.decode("utf-8")) for p, d in fresh.items()], ROOT)
    stale = sorted(p for p in fresh.keys() | committed.keys() if fresh.get(p) != committed.get(p))
    assert not stale, (
        f"stale, missing or extra committed files {stale}; run `make derive` or pytest --update-golden\n"
        + first_difference(stale[0], ROOT, derivation)
        if stale
        else ""
    )


def first_difference(path: str, committed_root: Path, fresh_root: Path) -> str:
    """A unified diff of one generated file: committed against fresh (a missing one reads as empty)."""
    committed, fresh = committed_root / path, fresh_root / path
    old = committed.read_text(encoding="utf-8").splitlines(keepends=True) if committed.is_file() else []
    new = fresh.read_text(encoding="utf-8").splitlines(keepends=True) if fresh.is_file() else []
    diff = difflib.unified_diff(old, new, fromfile=f"{path} (committed)", tofile=f"{path} (fresh)", n=2)
    return "".join(list(diff)[:80])


def test_a_stale_golden_file_is_shown_as_a_unified_diff(tmp_path):
    (tmp_path / "a" / "generated").mkdir(parents=True)
    (tmp_path / "b" / "generated").mkdir(parents=True)
    (tmp_path / "a" / "generated" / "m.c").write_text("x = 1;\ny = 2;\n")
    (tmp_path / "b" / "generated" / "m.c").write_text("x = 1;\ny = 3;\n")
    text = first_difference("generated/m.c", tmp_path / "a", tmp_path / "b")
    assert "--- generated/m.c (committed)" in text and "+++ generated/m.c (fresh)" in text
    assert "-y = 2;" in text and "+y = 3;" in text


def test_check_generated_names_exactly_a_hand_edit_and_a_stray_file(derivation, tmp_path):
    """The Makefile target itself (make check-generated, which runs `derive check`), pointed at a copy
    of a fresh derivation with two files edited by hand and a stray file in generated/: it fails,
    shows an edit, and names those three files and no other (so the others pass: one derivation,
    both sides)."""
    root = _copy(derivation, tmp_path / "copy")
    target = root / "generated" / "c" / "table6_plus.c"
    target.write_text(target.read_text().replace("xdot[0] =", "xdot[0] = 0*", 1))
    doc = root / "docs" / "equations.md"
    doc.write_text(doc.read_text().replace("Conventions", "Conventionz", 1))
    (root / "generated" / "handmade.c").write_text("int x;\n")
    make = ["make", "-s", "-C", str(ROOT), "check-generated", f"ROOT={root}"]
    result = subprocess.run(make, capture_output=True, text=True, check=False)
    assert result.returncode != 0 and "Conventionz" in result.stderr, result.stderr
    expected = {"generated/c/table6_plus.c", "docs/equations.md", "generated/handmade.c"}
    assert _reported(result.stderr) == expected, result.stderr


def test_failed_write_leaves_files_as_they_were(tmp_path):
    (tmp_path / "docs").mkdir()
    keep = tmp_path / "docs" / "equations.md"
    keep.write_text("old\n")
    (tmp_path / "generated").mkdir()
    # A file where a folder must go: the second output cannot be written.
    (tmp_path / "generated" / "c").write_text("in the way\n")
    outputs = [render.Output("docs/equations.md", "new\n"), render.Output("generated/c/model.h", "x\n")]
    with pytest.raises(OSError):
        render.write_outputs(outputs, tmp_path)
    assert keep.read_text() == "old\n"
    leftovers = [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]
    assert leftovers == []


def test_bad_airframe_fails_cleanly_and_writes_nothing(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[parameters]\nm = { value = -1, unit = "kg", source = "t" }\n')
    out = tmp_path / "out"
    out.mkdir()
    result = run_derive("generate", "--root", str(out), "--airframe", str(bad))
    assert result.returncode == 2
    assert f"{bad}: parameters.l: missing" in result.stderr
    assert "Traceback" not in result.stderr
    assert list(out.rglob("*")) == []


def test_every_output_starts_with_the_preamble(derivation):
    """Every file a fresh derivation wrote."""
    root = derivation
    written = snapshot(root)
    assert len(written) > 12 * 5
    for path, data in written.items():
        text = data.decode("utf-8")
        assert "DO NOT EDIT" in text[:400] and "template:" in text[:400] and "inputs: sha256" in text[:400], path
        assert str(ROOT) not in text and str(root) not in text, f"{path} contains an absolute path"


#: Renders three models in forked processes and in this one; prints how many times the forked path
#: ran, and whether paths and texts agree.
_JOBS_SCRIPT = """
from derive import manifest
from derive.catalog import build
calls = []
in_processes = manifest._in_processes
manifest._in_processes = lambda *args: calls.append(1) or in_processes(*args)
models = [build("table6_plus"), build("quat_x"), build("nearhover_x")]
forked = manifest.outputs_for(models, jobs=2)
serial = manifest.outputs_for(models, jobs=1)
print(len(calls))
print([o.path for o in forked] == [o.path for o in serial], [o.text for o in forked] == [o.text for o in serial])
c_outputs = manifest.codegen.c_outputs
def failing(model, frame):  # the two smaller models fail: the first of them in models' order is raised
    if model.name != "quat_x":
        raise ValueError(f"{model.name} failed")
    return c_outputs(model, frame)
manifest.codegen.c_outputs = failing
try:
    manifest.outputs_for(models, jobs=2)
except ValueError as error:
    print(str(error).replace(" ", "_"))
"""


def test_rendering_in_processes_gives_what_one_process_gives():
    """derive generate and check render the models in one forked process per core (derive.manifest):
    the same files, byte for byte and in the same order (quat_x, the largest, is rendered first), and
    a model that fails raises as in one process (the first failing model in the order given).
    Run in a fresh interpreter, where nothing but the main thread runs (a pytest worker has more
    threads, and would render in one process)."""
    run = subprocess.run([sys.executable, "-c", _JOBS_SCRIPT], cwd=ROOT, capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["1", "True", "True", "table6_plus_failed"], run.stdout
