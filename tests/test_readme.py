"""The README's Python snippets run as written (each one on its own)."""

from __future__ import annotations

import pathlib
import re

import pytest

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)


def test_the_readme_has_python_snippets():
    assert len(BLOCKS) >= 4


@pytest.mark.parametrize("i", range(len(BLOCKS)))
def test_readme_snippet_runs_on_its_own(i, capsys):
    exec(compile(BLOCKS[i], f"README.md python block {i}", "exec"), {})
