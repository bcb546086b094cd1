"""Shared fixtures and helpers for the test suite."""

from __future__ import annotations

import os
import shutil

import pytest
import sympy as sp

REQUIRE_TOOLS = os.environ.get("QUADCOPTER_REQUIRE_TOOLS") == "1"


def S(name: str) -> sp.Symbol:
    """The real symbol the models use for ``name``."""
    return sp.Symbol(name, real=True)


def require_tool(program: str, package: str) -> str:
    """Path of ``program``; skip naming the Debian package when missing (fail in CI)."""
    path = shutil.which(program)
    if path is None:
        message = f"{program} not found: install the Debian package {package}"
        if REQUIRE_TOOLS:
            pytest.fail(message + " (QUADCOPTER_REQUIRE_TOOLS=1: CI must not skip)")
        pytest.skip(message)
    return path


def pytest_addoption(parser):
    parser.addoption(
        "--update-golden",
        action="store_true",
        default=False,
        help="write freshly generated files over the committed ones instead of failing on a difference",
    )
