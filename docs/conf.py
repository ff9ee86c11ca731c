"""Sphinx configuration of the pmpc_edu course site.

Do not run Sphinx on ``docs/`` directly: ``pmpc-edu docs --out DIR`` (``pmpc_edu/site.py``)
assembles the source tree (this folder, the executed lessons, the reproduced figures and the
generated API pages) and runs Sphinx on it with warnings as errors.

Why Sphinx + myst-nb (and not Jupyter Book): myst-nb is the notebook engine that Jupyter Book
itself wraps, so we get the same MyST Markdown, numbered ``{math}`` labels, executed notebooks and
the jupyter-cache, plus Sphinx's autodoc for the API reference, with one configuration file the
project controls, one build command, and no extra layer to pin.
"""

from __future__ import annotations

import os

import pmpc_edu

project = "pmpc_edu"
author = "pmpc_edu contributors"
copyright = "2026, pmpc_edu contributors"
release = pmpc_edu.__version__
version = release

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx-mathjax-offline",  # ships MathJax 3 and copies it into _static/ (the site is offline)
]

root_doc = "index"
exclude_patterns = ["_build", "**.ipynb_checkpoints", "jupyter_execute"]
source_suffix = {".md": "myst-nb", ".ipynb": "myst-nb"}

# ---------------------------------------------------------------- MyST and notebooks
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
math_numfig = True
numfig = True
math_eqref_format = "({number})"

# "cache": executed once, stored in jupyter-cache, re-executed only when a code cell changes.
nb_execution_mode = os.environ.get("PMPC_SITE_EXECUTION", "cache")
nb_execution_cache_path = os.environ.get("PMPC_SITE_CACHE", ".jupyter_cache")
# Per cell [s]; nbclient also waits this long for the kernel's first kernel_info reply, which a
# kernel-start race occasionally loses (it then goes on without it): 180 s bounds that stall,
# far above the longest fast-mode cell (about 15 s, or a minute on a loaded machine).
nb_execution_timeout = 180
nb_execution_in_temp = True  # a lesson finds nothing relative to the repository
nb_execution_raise_on_error = True  # a failing cell fails the build
nb_execution_show_tb = True
nb_merge_streams = True

# ---------------------------------------------------------------- API reference
autodoc_default_options = {
    "members": True,
    "undoc-members": False,
    "show-inheritance": True,
    "ignore-module-all": True,  # document what a module defines, not what it re-exports
    "member-order": "bysource",
}
autodoc_typehints = "none"  # the numpydoc "Parameters" sections carry the types
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_use_ivar = True

# ---------------------------------------------------------------- HTML
html_theme = "furo"
html_title = f"pmpc_edu {release}"
html_static_path = ["_static"]
html_css_files = ["animation-buttons.css"]
html_show_sourcelink = False
html_copy_source = False

# The shape types of the numpydoc "Parameters" sections, e.g. "(N, 6) array", become implicit
# Python cross-references; a letter such as N then matches several attributes. Those implicit
# type links are not citations, so their ambiguity is not an error. Equation and section
# references (:eq:, :ref:, {eq}, {ref}) are still checked with warnings as errors.
suppress_warnings = ["ref.python"]

# Widgets: a static, offline site has no kernel, so a slider cannot move. The lessons call
# every explorer's function directly as well, so its figure is an ordinary output; the widget
# view itself is not rendered, and no widget manager is loaded from a CDN.
nb_ipywidgets_js: dict = {}
nb_mime_priority_overrides = [
    ("html", "application/vnd.jupyter.widget-view+json", None),
    ("html", "application/vnd.jupyter.widget-state+json", None),
]
