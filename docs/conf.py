"""Sphinx configuration of the shieldgym documentation (Gymnasium's stack: furo, myst-parser, napoleon)."""

from __future__ import annotations

import sys
from pathlib import Path

import safe_envs

sys.path.insert(0, str(Path(__file__).parent))
import reference_pages  # noqa: E402
from env_pages import write_pages  # noqa: E402

write_pages(Path(__file__).parent / "envs")  # one page per env, from its docstring (not committed)
reference_pages.write_pages(Path(__file__).parent / "reference")  # config keys and CLI, from the code (not committed)

project = "shieldgym"
author = "the shieldgym developers"
release = safe_envs.__version__
extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.mathjax"]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
html_theme = "furo"
exclude_patterns = ["_build", "examples", "sweeps"]  # (sweeps: result files, linked and inlined)
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath", "amsmath"]  # ($...$ and $$...$$ rendered by MathJax)
autodoc_member_order = "bysource"
autodoc_typehints = "description"
napoleon_numpy_docstring = True
suppress_warnings = ["myst.xref_missing"]
napoleon_use_ivar = True  # (dataclass fields: documented once, in the class docstring)
