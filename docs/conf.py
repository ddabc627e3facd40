"""Sphinx configuration of the kneedae documentation: ``pip install '.[docs]'`` then
``sphinx-build -W -b html docs docs/_build/html`` (offline; warnings are errors)."""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "_ext"))
sys.path.insert(0, str(HERE.parent))

import kneedae  # noqa: E402

project = "kneedae"
author = "the kneedae developers"
copyright = "2026, the kneedae developers"
release = version = kneedae.__version__

extensions = ["myst_parser", "sphinx.ext.autodoc", "numpydoc", "sphinx.ext.mathjax", "kneedae_reference"]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "figures", "README.md"]
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_fence_as_directive = ["math"]  # GitHub renders ```math blocks as LaTeX; the site does the same
myst_heading_anchors = 4
suppress_warnings = ["myst.xref_missing", "myst.header"]
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_validation_checks: set = set()
autodoc_member_order = "bysource"
autodoc_typehints = "none"
html_theme = "furo"
html_title = f"kneedae {release}"
html_static_path: list = []
