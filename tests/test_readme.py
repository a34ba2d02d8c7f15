"""The README's and the docs' Python examples run as written; the README links only to pages that exist."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
EXAMPLES = ROOT / "docs" / "examples"  # the example plant's module (docs/adding-a-plant.md)


def _blocks(page: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)


@pytest.mark.slow
@pytest.mark.parametrize("page", [p for p in PAGES if _blocks(p)], ids=lambda p: p.name)
def test_examples_run(page: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A page's Python blocks, in order, in one namespace (as a reader runs them), from the repository's
    root with docs/examples on the path."""
    from shields.registry import SHIELDS

    monkeypatch.chdir(ROOT)
    monkeypatch.syspath_prepend(str(EXAMPLES))
    registered = dict(SHIELDS)  # (a page may register its own shield: the registry is restored after)
    namespace: dict[str, object] = {}
    try:
        for i, block in enumerate(_blocks(page)):
            exec(compile(block, f"{page.name} block {i}", "exec"), namespace)
    finally:
        SHIELDS.clear()
        SHIELDS.update(registered)


def test_readme_shows_the_two_commands_and_links_pages_that_exist() -> None:
    text = README.read_text()
    assert "make demo" in text and "make test" in text
    links = re.findall(r"\]\(([^)#]+\.(?:md|cff)|LICENSE)\)", text)
    assert links and all((ROOT / link).exists() for link in links), links
    assert len(text.encode()) <= 12_500  # the README stays short: detail lives in docs/


def test_every_env_has_a_reference_page_from_its_docstring(tmp_path: Path) -> None:
    import sys

    import safe_envs

    sys.path.insert(0, str(ROOT / "docs"))
    try:
        from env_pages import write_pages
    finally:
        sys.path.remove(str(ROOT / "docs"))
    written = write_pages(tmp_path)
    index = (tmp_path / "index.md").read_text()
    for env_id in safe_envs.ENVS:
        name = env_id.split("/")[-1]
        text = (tmp_path / f"{name}.md").read_text()
        assert f"`{env_id}`" in text and name in index
        for section in ("## Action Space", "## Observation Space", "## Starting State", "## Episode End"):
            assert section in text, (name, section)
        assert ":class:`" not in text and ":mod:`" not in text  # (Sphinx roles in MyST's syntax)
    assert len(written) == len(safe_envs.ENVS) + 1
