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
from derive.manifest import all_outputs

ROOT = Path(__file__).resolve().parent.parent


def run_derive(*args: str, seed: str = "0", cwd: Path = ROOT) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONHASHSEED": seed}
    return subprocess.run([sys.executable, "-m", "derive", *args], check=False, cwd=cwd, env=env, capture_output=True, text=True)


def snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def two_derivations(tmp_path_factory):
    """`derive generate` run twice into empty folders with different PYTHONHASHSEED values, at the
    same time (one core each: a derivation takes half a minute)."""
    a, b = tmp_path_factory.mktemp("seed1"), tmp_path_factory.mktemp("seed2")
    runs = [
        subprocess.Popen(
            [sys.executable, "-m", "derive", "generate", "--root", str(root)], cwd=ROOT,
            env={**os.environ, "PYTHONHASHSEED": seed}, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        for root, seed in ((a, "1"), (b, "4242"))
    ]  # fmt: skip
    for run in runs:
        _, stderr = run.communicate()
        assert run.returncode == 0, stderr
    return a, b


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


def test_derive_is_byte_identical_across_hash_seeds(two_derivations):
    a, b = two_derivations
    first, second = snapshot(a), snapshot(b)
    assert first and first.keys() == second.keys()
    for path in first:
        assert first[path] == second[path], f"{path} differs between hash seeds"


def test_committed_files_match_a_fresh_derivation(two_derivations, request):
    """The golden-file check: regenerate into a temporary folder, compare with the repository.

    The update switch: ``pytest --update-golden`` (or ``make derive``) writes the fresh files.
    """
    fresh = snapshot(two_derivations[0])
    if request.config.getoption("--update-golden"):
        render.write_outputs([render.Output(p, d.decode("utf-8")) for p, d in fresh.items()], ROOT)
    stale = []
    for path, data in fresh.items():
        committed = ROOT / path
        if not committed.is_file() or committed.read_bytes() != data:
            stale.append(path)
    assert not stale, (
        f"stale or missing committed files {stale}; run `make derive` or pytest --update-golden\n"
        + first_difference(stale[0], ROOT, two_derivations[0])
        if stale
        else ""
    )


def first_difference(path: str, committed_root: Path, fresh_root: Path) -> str:
    """A unified diff of one generated file: committed against fresh (a missing file reads as empty)."""
    committed, fresh = committed_root / path, fresh_root / path
    old = committed.read_text(encoding="utf-8").splitlines(keepends=True) if committed.is_file() else []
    new = fresh.read_text(encoding="utf-8").splitlines(keepends=True)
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


def test_a_comment_only_edit_of_derive_leaves_generated_unchanged(tmp_path):
    """Preamble hashes cover a file's template, context and printer versions, not derive's source."""
    copy = tmp_path / "checkout"
    shutil.copytree(ROOT / "derive", copy / "derive", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(ROOT / "templates", copy / "templates")
    assert _comment_everywhere(copy / "derive") >= 15
    out = tmp_path / "out"
    out.mkdir()
    env = {**os.environ, "PYTHONPATH": str(copy), "PYTHONHASHSEED": "0"}
    script = (
        "import derive, sys; print(derive.__file__); "
        "from derive.__main__ import main; sys.exit(main(['generate', '--root', sys.argv[1]]))"
    )
    result = subprocess.run(
        [sys.executable, "-c", script, str(out)],
        cwd=copy, env=env, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[0] == str(copy / "derive" / "__init__.py")  # the edited copy ran
    fresh = snapshot(out)
    assert fresh.keys() >= {f"generated/{p}" for p in snapshot(ROOT / "generated")} | {"docs/equations.md"}
    changed = [p for p, data in fresh.items() if (ROOT / p).read_bytes() != data]
    assert not changed, f"a comment-only edit changed {changed}\n" + first_difference(changed[0], ROOT, out)


def test_make_check_generated_fails_after_a_hand_edit(two_derivations, tmp_path):
    """The Makefile target itself, pointed at a copy of a fresh derivation with one file edited by
    hand: it fails and names that file and no other (so the others pass: one derivation, both sides)."""
    root = _copy(two_derivations[0], tmp_path / "copy")
    target = root / "generated" / "c" / "table6_plus.c"
    target.write_text(target.read_text().replace("xdot[0] =", "xdot[0] = 0*", 1))
    make = ["make", "-s", "-C", str(ROOT), "check-generated", f"ROOT={root}"]
    result = subprocess.run(make, capture_output=True, text=True, check=False)
    assert result.returncode != 0 and _reported(result.stderr) == {"generated/c/table6_plus.c"}, result.stderr


def test_check_reports_exactly_a_hand_edit_and_a_stray_file(two_derivations, tmp_path):
    """`derive check` on a copy with a hand edit and a stray file in generated/ fails, shows the edit,
    and names those two files and no other."""
    root = _copy(two_derivations[0], tmp_path / "copy")
    target = root / "docs" / "equations.md"
    target.write_text(target.read_text().replace("Conventions", "Conventionz", 1))
    (root / "generated" / "handmade.c").write_text("int x;\n")
    result = run_derive("check", "--root", str(root))
    assert result.returncode == 1 and "Conventionz" in result.stderr
    assert _reported(result.stderr) == {"docs/equations.md", "generated/handmade.c"}, result.stderr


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


def test_every_output_starts_with_the_preamble():
    for out in all_outputs():
        head = out.text[:400]
        assert "DO NOT EDIT" in head and "template:" in head and "inputs: sha256" in head, out.path
        assert str(ROOT) not in out.text, f"{out.path} contains an absolute path"
