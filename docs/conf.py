"""Sphinx configuration of the jaxlag reference site.

Build (warnings are errors; the same command runs in tests/test_docs.py)::

    python -m pip install -e ".[docs]"
    python -m sphinx -W --keep-going -b html docs docs/_build/html

The API pages come from the docstrings (autodoc + napoleon: the code's ``Args:``/``Returns:``/``Raises:``
sections and the modules' underlined ``Contract``/``Example`` sections). The notebooks are rendered from
their stored outputs by myst-nb with execution off (``docs/notebooks`` is a link to ``notebooks/``), so
the build needs neither a kernel nor pandoc (about 20 s of CPU time, most of it reading the notebooks).
"""

import os
import sys

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, ROOT)  # the packages of this checkout, installed or not

project = "jaxlag"
author = "the jaxlag authors"
copyright = "the jaxlag authors"  # noqa: A001  (Sphinx's name)
release = version = "0.1.0"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "myst_nb",
]

# ------------------------------------------------------------------ sources
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
root_doc = "index"
exclude_patterns = ["_build", "notebooks/README.md", "notebooks/.ipynb_checkpoints"]  # docs/notebooks.md lists them

# ------------------------------------------------------------------ notebooks (myst-nb)
nb_execution_mode = "off"  # render the stored outputs; tests/test_notebooks.py executes them
nb_output_stderr = "show"
myst_enable_extensions = ["dollarmath", "amsmath"]
myst_heading_anchors = 3

# ------------------------------------------------------------------ API (autodoc + napoleon)
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_default_options = {"members": True}
napoleon_google_docstring = True
napoleon_numpy_docstring = True
napoleon_use_ivar = True  # "Attributes:" sections as field lists (no duplicate attribute entries)
# "Members:" (the status enums) reads like "Args:"; the modules' other headings are handled below
napoleon_custom_sections = [("Members", "params_style")]
add_module_names = False

# ------------------------------------------------------------------ HTML
html_theme = "alabaster"
html_title = "jaxlag"
html_theme_options = {
    "description": "Equations of motion from JAX Lagrangians, and identification of physical parameters",
    "fixed_sidebar": True,
    "page_width": "1100px",
    "sidebar_width": "240px",
}
html_static_path = []


# ------------------------------------------------------------------ docstring headings
# The modules' docstrings use underlined headings of their own ("Contract", "Algorithm", "Why", ...) beside
# napoleon's sections. napoleon converts the sections it knows; any other underlined heading would reach
# docutils as a section title inside an API entry, which is an error there. After napoleon has run, each
# remaining heading becomes a rubric (a heading that is not a section), whatever its name.
def _headings_to_rubrics(app, what, name, obj, options, lines):
    out, i = [], 0
    while i < len(lines):
        line = lines[i]
        nxt = lines[i + 1] if i + 1 < len(lines) else ""
        title = line.strip()
        under = nxt.strip()
        if (
            title
            and len(under) >= 3
            and set(under) == {"-"}
            and len(under) >= len(title)
            and (not out or not out[-1].strip())
        ):
            indent = line[: len(line) - len(line.lstrip())]
            out += [f"{indent}.. rubric:: {title}", ""]
            i += 2
            continue
        out.append(line)
        i += 1
    lines[:] = out


def setup(app):
    app.connect("autodoc-process-docstring", _headings_to_rubrics, priority=600)
