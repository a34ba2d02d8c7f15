"""The built documentation site (`make docs` builds it, then runs these with SHIELDGYM_REQUIRE_SITE=1, so that
CI fails on a missing site instead of skipping): the quickstart, the gallery, the headings, the references."""

from __future__ import annotations

import dataclasses
import os
import re
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest
from PIL import Image

import safe_envs

ROOT = Path(__file__).resolve().parents[1]
SITE = Path(os.environ.get("SHIELDGYM_SITE", ROOT / "docs" / "_build" / "html"))

pytestmark = pytest.mark.skipif(
    not (SITE / "index.html").exists() and not os.environ.get("SHIELDGYM_REQUIRE_SITE"),
    reason="no built site: `make docs` builds it and runs these tests",
)


class _Headings(HTMLParser):
    """The text of every h1-h6 of a page, in order (without the permalink sign)."""

    def __init__(self) -> None:
        super().__init__()
        self.headings: list[str] = []
        self._open: list[str] | None = None
        self._skip = 0

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if re.fullmatch(r"h[1-6]", tag):
            self._open = []
        elif self._open is not None and tag == "a" and ("class", "headerlink") in attrs:
            self._skip += 1

    def handle_endtag(self, tag: str) -> None:
        if tag == "a" and self._skip:
            self._skip -= 1
        elif re.fullmatch(r"h[1-6]", tag) and self._open is not None:
            self.headings.append(" ".join("".join(self._open).split()))
            self._open = None

    def handle_data(self, data: str) -> None:
        if self._open is not None and not self._skip:
            self._open.append(data)


def _pages() -> list[Path]:
    return [p for p in SITE.rglob("*.html") if not {"_static", "_sources", "_modules"} & set(p.parts)]


def test_the_site_opens_on_a_quickstart() -> None:
    index = (SITE / "index.html").read_text()
    quick = (SITE / "quickstart.html").read_text()
    assert 'href="quickstart.html"' in index
    for step in ("Install", "A shielded env", "A shielded training run", "A verify"):
        assert step in quick, step


def test_the_gallery_shows_an_animation_of_every_plant() -> None:
    gallery = (SITE / "gallery.html").read_text()
    sources = re.findall(r'<img[^>]*src="([^"]+)"', gallery)
    for env_id in safe_envs.ENVS:
        name = env_id.split("/")[-1]
        found = [s for s in sources if s.endswith(f"/{name}.gif")]
        assert found, name
        with Image.open(SITE / found[0]) as gif:
            assert gif.n_frames > 10, name  # (an animation, not a still)


def test_no_page_repeats_a_heading_in_a_row() -> None:
    pages = _pages()
    assert len(pages) > 15
    for page in pages:
        parser = _Headings()
        parser.feed(page.read_text())
        repeats = [a for a, b in zip(parser.headings, parser.headings[1:]) if a == b]
        assert not repeats, (page.relative_to(SITE), repeats)


def test_the_config_reference_lists_every_key_the_config_classes_accept() -> None:
    sys.path.insert(0, str(ROOT / "docs"))
    try:
        from reference_pages import CONFIGS, yaml_key
    finally:
        sys.path.remove(str(ROOT / "docs"))
    from shields.registry import SHIELDS
    from shields.wrapper import _arguments

    text = (SITE / "reference" / "config.html").read_text()
    cells = set(re.findall(r'<code class="docutils literal notranslate"><span class="pre">([^<]+)</span></code>', text))
    for cls, _, _ in CONFIGS:
        missing = [yaml_key(f.name) for f in dataclasses.fields(cls) if yaml_key(f.name) not in cells]
        assert not missing, (cls.__name__, missing)
    for name, cls in SHIELDS.items():
        missing = [a for a in _arguments(cls) if a not in cells]
        assert name in cells and not missing, (name, missing)


def test_the_cli_reference_has_every_command() -> None:
    from training.cli import build_parser

    text = (SITE / "reference" / "cli.html").read_text()
    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    for name in sub.choices:  # type: ignore[attr-defined]
        assert f"usage: shieldgym {name}" in text, name
