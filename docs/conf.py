"""Sphinx configuration of the alliance_marl documentation.

Build (from the repository root)::

    .venv/bin/python -m sphinx -b html docs docs/_build/html

The pages are Markdown (MyST); the API reference imports the real package, so build
with the ``docs`` extra installed next to the package (``pip install -e '.[docs]'``).
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.abspath(".."))

import alliance_marl  # noqa: E402

project = "alliance_marl"
author = "alliance_marl contributors"
copyright = "the alliance_marl contributors (MIT licence)"
version = release = alliance_marl.__version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]

# ---- MyST: dollar math, amsmath environments, GitHub-style heading anchors (so the
# README's links to docs/model.md#... work on the repository host and here alike)
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
myst_dmath_double_inline = True

# ---- autodoc: import the real package (its heavy extras are imported lazily)
autodoc_default_options = {"members": True, "member-order": "bysource",
                           "show-inheritance": False}
autodoc_typehints = "description"
autodoc_typehints_format = "short"
autodoc_preserve_defaults = True
autodoc_inherit_docstrings = False
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False

# ---- HTML
html_theme = "furo"
html_title = f"alliance_marl {release}"
html_static_path: list[str] = []
html_show_sourcelink = False
