"""The README's and the docs' Python examples run as written; the README links only to pages that exist."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
BLOCKS = [
    (page, i, block)
    for page in PAGES
    for i, block in enumerate(re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S))
]


@pytest.mark.parametrize(("page", "index", "block"), BLOCKS, ids=[f"{p.name}-{i}" for p, i, _ in BLOCKS])
def test_example_runs(page: Path, index: int, block: str) -> None:
    exec(compile(block, f"{page.name} block {index}", "exec"), {})


def test_readme_shows_the_two_commands_and_links_pages_that_exist() -> None:
    text = README.read_text()
    assert "make demo" in text and "make test" in text
    links = re.findall(r"\]\(([^)#]+\.(?:md|cff)|LICENSE)\)", text)
    assert links and all((ROOT / link).exists() for link in links), links
    assert len(text.encode()) <= 12_500  # the README stays short: detail lives in docs/
