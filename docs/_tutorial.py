"""Run the Python blocks of a Markdown page in order, in one namespace (the tutorial's code is executed by
the docs build, which saves its figure, and by ``tests/test_docs.py``)."""

from __future__ import annotations

import re
from pathlib import Path

BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def python_blocks(page: Path) -> list[str]:
    """The ```python blocks of ``page``, in order."""
    return BLOCK.findall(Path(page).read_text())


def run_page(page: Path) -> dict:
    """Execute every Python block of ``page`` in one namespace; returns the namespace."""
    ns: dict = {"__name__": "__tutorial__"}
    for code in python_blocks(page):
        exec(compile(code, str(page), "exec"), ns)
    return ns


def tutorial_figure(docs: Path, out: Path) -> Path:
    """Run the tutorial and save the figure its last plotting block leaves in ``fig``."""
    from ltvmpc.plotting import save_figure

    ns = run_page(docs / "tutorial.md")
    return save_figure(ns["fig"], out / "tutorial_pendulum.png", 100)
