"""Sphinx configuration of sb3-dbrm's documentation (``make docs``: HTML in docs/_build/html, warnings are errors)."""

import importlib.metadata
import os
import sys

# The package from the source tree, whether or not it is installed
sys.path.insert(0, os.path.abspath(".."))

project = "sb3-dbrm"
author = "sb3-dbrm contributors"
copyright = "2026, sb3-dbrm contributors"
release = importlib.metadata.version("sb3-dbrm")
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build"]

# MyST: $...$ and $$...$$ math, ::: fences, heading anchors for the pages' #section links
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3

# The parameters come from the reST docstrings, in the order the constructor takes them (SB3's and sb3-contrib's sites)
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_mock_imports = ["ray"]
# A class documents what it adds: the docstrings of the methods it inherits (gymnasium's step, SB3's) stay theirs
autodoc_inherit_docstrings = False

html_theme = "sphinx_rtd_theme"
html_title = f"sb3-dbrm {release}"
html_static_path: list[str] = []
