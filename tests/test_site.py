"""The documentation site: every public name has a rendered entry, and the gallery shows the
README's examples as printed.

The fast tests read the pages' sources (``docs/api.md``, ``docs/workflow.md``,
``docs/gallery.md``); the slow one builds the site as CI does (warnings and unresolved
cross-references are errors) and looks for every public name's entry in the HTML."""

from __future__ import annotations

import importlib
import pkgutil
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import kinetic
import kinetic.workflow

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
README_EXAMPLE = re.compile(r"```python\n(.*?)```", re.S)


def _autosummary_entries(page: Path) -> list[str]:
    """The names listed under the ``autosummary`` directives of a page, and those of its
    ``py:data`` entries."""
    names = []
    for block in re.findall(r"```\{eval-rst\}\n(.*?)```", page.read_text(), re.S):
        module = "kinetic"
        for directive, body in re.findall(r"^\.\. ([\w:-]+)::(.*)$", block, re.M):
            if directive == "currentmodule":
                module = body.strip()
            if directive == "py:data":
                names.append(f"{module}.{body.strip()}")
        for listing in re.findall(r"^\.\. autosummary::\n((?:   .*\n|\n)+)", block, re.M):
            entries = [line.strip() for line in listing.splitlines()]
            names += [f"{module}.{e}" for e in entries if e and not e.startswith(":")]
    return names


def _workflow_modules() -> list[str]:
    """The public modules of ``kinetic.workflow`` that declare a public API (``__all__``)."""
    found = []
    for info in pkgutil.iter_modules(kinetic.workflow.__path__, "kinetic.workflow."):
        if not info.name.rpartition(".")[2].startswith("_"):
            if hasattr(importlib.import_module(info.name), "__all__"):
                found.append(info.name)
    assert len(found) >= 5, found
    return found


def test_the_api_page_lists_every_public_name_once():
    listed = _autosummary_entries(DOCS / "api.md")
    public = {f"kinetic.{name}" for name in kinetic.__all__}
    assert sorted(set(listed) - public) == [], "listed but not in kinetic.__all__"
    assert sorted(public - set(listed)) == [], "in kinetic.__all__ but not on docs/api.md"
    assert len(listed) == len(set(listed)), "a name is listed twice"


def test_the_workflow_page_lists_every_workflow_module():
    listed = set(_autosummary_entries(DOCS / "workflow.md"))
    missing = sorted(set(_workflow_modules()) - listed)
    assert not missing, f"not on docs/workflow.md: {missing}"


def test_the_gallery_shows_every_readme_example_as_printed():
    examples = README_EXAMPLE.findall((REPO / "README.md").read_text())
    shown = README_EXAMPLE.findall((DOCS / "gallery.md").read_text())
    assert len(examples) >= 3
    assert shown == examples, "rerun python docs/gallery/make_gallery.py"
    for i in range(len(examples)):
        assert (DOCS / "gallery" / f"example_{i}.png").is_file(), f"example_{i}.png"


@pytest.mark.slow  # builds the whole site: about a minute on two cores
def test_the_built_site_has_an_entry_for_every_public_name(tmp_path):
    source = tmp_path / "checkout"  # a copy: the build writes its stubs into docs/generated
    shutil.copytree(DOCS, source / "docs", ignore=shutil.ignore_patterns("_build", "generated"))
    shutil.copy(REPO / "README.md", source)  # the guide page includes it
    out = tmp_path / "html"
    build = subprocess.run(
        [sys.executable, "-m", "sphinx", "-n", "-W", "-E", "-q", "-b", "html",
         "-d", str(tmp_path / "doctrees"), str(source / "docs"), str(out)],
        capture_output=True, text=True, cwd=source,
    )  # fmt: skip
    assert build.returncode == 0, build.stderr[-5000:]
    anchors = set()
    for page in out.rglob("*.html"):
        anchors |= set(re.findall(r'<dt class="sig[^"]*" id="([^"]+)"', page.read_text()))
    expected = {f"kinetic.{name}" for name in kinetic.__all__}
    for module in _workflow_modules():
        expected |= {f"{module}.{name}" for name in importlib.import_module(module).__all__}
    missing = sorted(expected - anchors)
    assert not missing, f"no rendered entry for {missing}"
