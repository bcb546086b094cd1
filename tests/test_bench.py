"""The benchmark's pieces that need no build: how each side is compiled, and what bench/ reads from or
writes around our generated C (bench/cbench.py, bench/sources.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench import cbench, sources
from derive.physics import build_model


@pytest.mark.parametrize("level", list(cbench.LEVELS))
def test_symforce_cpp_is_a_release_build(level):
    """SymForce's C++ is compiled as its users build it: NDEBUG defined (Eigen's assertions off), at
    every level, from the one declaration bench.cbench.FLAGS."""
    assert "-DNDEBUG" in cbench.FLAGS["c++"].flags
    command = cbench.compile_command(Path("symforce_table6_plus.cpp"), Path("symforce.cpp.o"), "c++", level)
    assert command[0] == cbench.FLAGS["c++"].compiler
    assert "-DNDEBUG" in command and all(flag in command for flag in cbench.LEVELS[level])


def test_every_timed_unit_gets_one_rule():
    """The C units get NDEBUG too (they have no assert: one rule for every translation unit)."""
    assert all("-DNDEBUG" in f.flags for f in cbench.FLAGS.values())


def test_symforce_sources_are_the_cpp_units():
    """What the harness builds as C++ is SymForce's wrapper (so it gets FLAGS["c++"])."""
    model = build_model("table6_plus")
    cpp = {"header": "table6_plus_f.h", "function": "sfbench::Table6PlusF"}
    entry = {"cpp": {"f": cpp}, "step": {"cpp": {"rk4": cpp}, "ops": {"rk4": 1}}, "ops": {"f": 1}}
    impl = sources.symforce_source(model, "double", entry)
    assert [lang for _, _, lang in impl.sources] == ["c++"]


def test_ours_ops_are_the_generated_comments():
    """Our op counts come from the committed generated C, every benchmarked function, both precisions."""
    ops = sources.ours_ops(build_model("table6_plus"))
    assert set(ops) == {"double", "float"}
    for precision in ops:
        assert {fn.name for fn in sources.BENCHED} <= set(ops[precision])
        assert ops[precision]["f"].isdigit()
    assert "mixer" in ops["double"] and "rk4_chain" not in ops["double"]  # public functions only


def test_sympy_rk4_is_the_classical_step():
    """SymPy's RK4 around its f: four stage calls, and the quaternion renormalized where there is one."""
    for name, quaternion in (("table6_plus", False), ("quat_x", True)):
        text = sources.rk4_statements(build_model(name), "float", "g")
        assert text.count("g(") == 4
        assert ("sqrtf(qn2)" in text) == quaternion
