"""Docs that resolve: no LaTeX label of the paper reaches a user, every citation of the
package's physics notes names a section that exists, and every study has its docs page,
which names every CSV file the study writes and every column of it."""

from __future__ import annotations

import fnmatch
import re
import subprocess
from pathlib import Path

import pandas as pd
import pytest

from kinetic import experiments
from kinetic.cli import main

REPO = Path(__file__).resolve().parents[1]
# The paper's \label{...} names, as a text would cite them ("Eq. temp2", "Fig. segfig").
LABELS = (
    "n-plan|drho|functional2?|funcmono(?:gen)?|stationary|dymo(?:gen)?|entropy|solution|"
    "temp2?|continuum[12]|cahn|segfig"
)
LATEX_CITATION = re.compile(rf"\b(?:Eqs?|Fig)\.\s*\(?(?:{LABELS})\b")


def _shipped_text_files() -> list[Path]:
    listed = subprocess.run(
        ["git", "ls-files", "*.py", "*.md", "*.toml"], cwd=REPO, capture_output=True, text=True
    ).stdout.split()
    files = [REPO / name for name in listed if not name.startswith("tests/")]
    assert len(files) > 30, "git ls-files found too few files"
    return files


def test_no_latex_label_is_cited_anywhere_a_user_reads():
    hits = []
    for path in _shipped_text_files():
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if LATEX_CITATION.search(line):
                hits.append(f"{path.relative_to(REPO)}:{number}: {line.strip()}")
    assert not hits, "\n".join(hits)


def test_kinetic_list_cites_no_latex_label(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert not LATEX_CITATION.search(out), out


def test_every_physics_notes_citation_names_an_existing_section():
    notes = (REPO / "docs" / "physics.md").read_text()
    sections = {line.lstrip("#").strip() for line in notes.splitlines() if line.startswith("#")}
    cited = set()
    for path in _shipped_text_files():
        cited |= set(re.findall(r'physics\.md "([^"]+)"', path.read_text()))
    assert cited, "no section citations found: the pattern is wrong"
    assert cited <= sections, sorted(cited - sections)


@pytest.mark.parametrize("study", experiments.STUDIES)
def test_every_study_has_a_docs_page_naming_its_csv_files(study, smoke_run):
    page = REPO / "docs" / "studies" / f"{study}.md"
    assert page.is_file(), page
    text = page.read_text()
    for csv in sorted(p.relative_to(smoke_run(study)) for p in smoke_run(study).glob("*.csv")):
        assert str(csv) in text, f"{page.name} does not describe {csv}"


def _documented_names(text: str) -> set[str]:
    """Names a docs page gives in backticks or in the first cell of a table row, split at
    commas (``mean, sem, std``)."""
    chunks = re.findall(r"`([^`]+)`", text) + re.findall(r"^\| *([^|]+?) *\|", text, re.M)
    return {name.strip() for chunk in chunks for name in chunk.split(",")}


def _is_documented(column: str, names: set[str], text: str) -> bool:
    if column in names:
        return True
    for name in names:
        if "*" in name and fnmatch.fnmatchcase(column, name):  # `*_corrected`, `bond_scaling_*`
            return True
        suffix = name.removeprefix("<name>")  # `<name>_sem`, or "their `_sem`"
        if suffix.startswith("_") and column.endswith(suffix) and column[: -len(suffix)] in names:
            return True
    return "." in column and "swept keys" in text  # a sweep's grid keys, e.g. model.x


@pytest.mark.parametrize("study", experiments.STUDIES)
def test_every_csv_column_is_described_on_the_study_page(study, smoke_run):
    """Every column of every CSV a study writes (outside ``parts/``, the resumable tasks'
    own files) is named on its docs page, where its meaning and unit are given."""
    text = (REPO / "docs" / "studies" / f"{study}.md").read_text()
    names = _documented_names(text)
    missing = []
    for csv in sorted(smoke_run(study).rglob("*.csv")):
        relative = csv.relative_to(smoke_run(study))
        if relative.parts[0] == "parts":
            continue
        columns = pd.read_csv(csv, nrows=0).columns
        missing += [f"{relative}: {c}" for c in columns if not _is_documented(c, names, text)]
    assert not missing, "\n".join(missing)
