"""Sphinx configuration of the kinetic documentation site.

Build it (warnings and unresolved cross-references are errors, as in CI) from the repository
root::

    pip install -e '.[docs]' && sphinx-build -n -W -b html docs docs/_build/html

Why Sphinx: the docstrings are NumPy style (numpydoc renders their sections) and written in
reStructuredText with Sphinx roles (``:func:``, ``:class:``, ``:mod:``), which Sphinx resolves
into links as they stand; autosummary gives every public name its own page; the Markdown pages
(README, physics notes, study pages) are read by myst-parser unchanged.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import kinetic

project = "kinetic"
author = "the kinetic maintainers"
copyright = "2026, the kinetic maintainers"
release = version = kinetic.__version__

nitpicky = True  # every cross-reference must resolve (with -W: or the build fails)
# other projects' classes: no intersphinx here (the build runs offline), so not linked
nitpick_ignore = [
    ("py:class", "xarray.Dataset"),
    ("py:class", "xr.Dataset"),
    ("py:class", "enum.IntEnum"),
    ("py:class", "collections.abc.Mapping"),
]
extensions = [
    "myst_parser",
    "numpydoc",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build"]
templates_path = ["_templates"]

# Markdown: heading anchors for links such as ``physics.md#compaction``
myst_heading_anchors = 3
myst_enable_extensions = ["colon_fence"]

# API: one page per public name, generated from the autosummary lists of api.md / workflow.md
autosummary_generate = True
# the stubs are regenerated on every build, so a name dropped from a list leaves no stale page
shutil.rmtree(Path(__file__).parent / "generated", ignore_errors=True)
autosummary_imported_members = True
autodoc_typehints = "none"  # the numpydoc sections give the types
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_validation_checks: set[str] = set()

html_theme = "furo"
html_title = f"kinetic {release}"
html_static_path: list[str] = []

# Docstrings are read with help() as much as on this site, so they cite pages in words:
# the physics notes (and a section name in double quotes), the Performance page.  Here those
# words become links.
_PAGES = {"physics notes": "/physics", "Performance page": "/performance"}
_CITATION = re.compile(r"(?<![`<])\b(" + "|".join(_PAGES) + r")\b(?![`>])")
_FENCE = re.compile(r"^(\s*)```(\w*)\s*$")


def _link_pages(line: str) -> str:
    return _CITATION.sub(lambda m: f":doc:`{m[1]} <{_PAGES[m[1]]}>`", line)


def _process_docstring(app, what, name, obj, options, lines):
    """Link the pages docstrings cite; turn a Markdown code fence into a code block."""
    out, fence = [], None
    for line in lines:
        match = _FENCE.match(line)
        if match and fence is None:
            fence = match[1]
            out += [f"{fence}.. code-block:: {match[2] or 'text'}", ""]
        elif match and match[1] == fence:
            fence = None
            out.append("")
        elif fence is not None:
            out.append(f"{fence}   {line[len(fence) :]}" if line.strip() else "")
        else:
            out.append(_link_pages(line))
    lines[:] = out


def _resolve_elsewhere(app, env, node, contnode):
    """A Python reference not found from the page's module (``:func:`auto_method``` in
    :func:`kinetic.solve_master`, rendered under ``kinetic``) is looked up as a suffix of every
    documented name, as a leading ``.`` would; one naming a private module or object (a
    kernel, ``kinetic._identity``) is not on the site and stays plain text; an attribute given
    in a numpydoc "Attributes" section links to its class."""
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"]
    if any(p.startswith("_") and not p.startswith("__") for p in target.split(".")):
        return contnode
    domain = env.get_domain("py")
    if not node.get("refspecific"):
        node["refspecific"] = True
        found = domain.resolve_xref(
            env, node["refdoc"], app.builder, node["reftype"], target, node, contnode
        )
        if found is not None:
            return found
    # an attribute given in a numpydoc "Attributes" section is described on its class's page
    owner = target.rpartition(".")[0] or node.get("py:class")
    if node["reftype"] == "attr" and owner:
        return domain.resolve_xref(env, node["refdoc"], app.builder, "class", owner, node, contnode)
    return None


def setup(app):
    app.connect("autodoc-process-docstring", _process_docstring)
    app.connect("missing-reference", _resolve_elsewhere)
