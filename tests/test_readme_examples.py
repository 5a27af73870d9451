"""The Python examples of the README and of docs/*.md run exactly as written.

Each page's ```python blocks run in order in one fresh namespace (a later block may use an
earlier one's names), so a page's examples must define every name they use.
"""

from __future__ import annotations

import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def _blocks(page: pathlib.Path) -> list[str]:
    return BLOCK.findall(page.read_text())


@pytest.mark.parametrize("page", [p for p in PAGES if _blocks(p)], ids=lambda p: str(p.relative_to(ROOT)))
def test_examples_run_as_written(page, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # an example that writes files writes them here
    namespace: dict = {"__name__": "__example__"}
    for i, code in enumerate(_blocks(page)):
        exec(compile(code, f"{page.name} example {i + 1}", "exec"), namespace)


def test_the_readme_has_a_python_example_and_its_two_commands():
    text = (ROOT / "README.md").read_text()
    assert len(_blocks(ROOT / "README.md")) >= 2
    head = "\n".join(text.splitlines()[:12])
    assert "vs-bench" in head and "pytest" in head
