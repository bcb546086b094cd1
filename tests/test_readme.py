"""The blocks of README.md and docs/*.md for the test files that build blocks of their own kinds.

The page tests are in tests/test_docs.py (its docstring lists every kind of block). This module
keeps the names tests/test_wheel.py, tests/test_consumers.py and tests/test_fmu.py import from it:
:data:`BLOCKS` (every page's blocks, each with its ``page``), :func:`console_steps` and
:func:`readme_blocks`. It defines no test, so the page tests run once, from tests/test_docs.py.
"""

from __future__ import annotations

from test_docs import BLOCKS, Block, console_steps, readme_blocks

__all__ = ["BLOCKS", "Block", "console_steps", "readme_blocks"]
