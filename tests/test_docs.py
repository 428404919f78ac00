"""Docs that resolve: no LaTeX label of the paper reaches a user, every citation of the
package's physics notes names a section that exists, no docstring cites a file an installed
wheel lacks, and every study has its docs page, which names every CSV file the study writes and
every column of it."""

from __future__ import annotations

import ast
import fnmatch
import re
import subprocess
from pathlib import Path

import pandas as pd
import pytest

from kinetic import experiments
from kinetic.cli import main

REPO = Path(__file__).resolve().parents[1]
# Checkout folders a wheel holds (as kinetic, kinetic.experiments, kinetic.analysis)
PACKAGE_DIRS = ("kinetic", "experiments", "analysis")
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


# A docs page cites `docs/physics.md "Section"`, a docstring `physics notes "Section"` (the
# site links the words to the page); a section name may wrap onto the next line.
SECTION_CITATION = re.compile(r'(?:physics\.md|physics notes) "([^"]+)"')


def test_every_physics_notes_citation_names_an_existing_section():
    notes = (REPO / "docs" / "physics.md").read_text()
    sections = {line.lstrip("#").strip() for line in notes.splitlines() if line.startswith("#")}
    cited = set()
    for path in _shipped_text_files():
        found = SECTION_CITATION.findall(path.read_text())
        cited |= {" ".join(name.split()) for name in found}
    assert cited, "no section citations found: the pattern is wrong"
    assert cited <= sections, sorted(cited - sections)


# Files of the checkout that an installed wheel does not hold: a docstring citing one sends
# the reader of help() or of the site to a file they cannot open.
CHECKOUT_PATH = re.compile(r"\b(?:docs|tests|benchmarks)/|\bREADME\b|\b[\w/]+\.md\b")


def _docstrings(path: Path):
    """(line, text) of every docstring in a module, and of every ``X.__doc__ = "..."``."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            text = ast.get_docstring(node, clean=False)
            if text is not None:
                yield (node.body[0].lineno, text)
        elif isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant):
            if any(isinstance(t, ast.Attribute) and t.attr == "__doc__" for t in node.targets):
                yield (node.lineno, str(node.value.value))


def test_no_docstring_cites_a_file_an_installed_wheel_lacks():
    sources = [p for p in _shipped_text_files() if p.suffix == ".py"]
    package = [p for p in sources if p.relative_to(REPO).parts[0] in PACKAGE_DIRS]
    assert len(package) > 30, "too few package modules found"
    hits = []
    for path in package:
        for line, text in _docstrings(path):
            for match in CHECKOUT_PATH.finditer(text):
                hits.append(f"{path.relative_to(REPO)}:{line}: docstring cites {match[0]!r}")
    assert not hits, "\n".join(hits)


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


def _budgets(table: dict, prefix: str = "") -> dict[str, float]:
    """Every ``budget`` key of a study config, by its dotted table path."""
    found = {}
    for key, value in table.items():
        if isinstance(value, dict):
            found.update(_budgets(value, f"{prefix}{key}."))
        elif key == "budget":
            found[prefix + key] = float(value)
    return found


@pytest.mark.parametrize("study", experiments.STUDIES)
def test_every_study_page_gives_its_measured_wall_time_and_its_real_budgets(study):
    """A user planning a run reads its cost on the study page: a ``**Wall time**`` paragraph
    with the full and the ``--smoke`` run's measured time, and every wall-clock budget the
    config sets (full and smoke) stated with the value the config really has."""
    import tomllib

    text = (REPO / "docs" / "studies" / f"{study}.md").read_text()
    paragraph = re.search(r"\*\*Wall time\.?\*\*(.*?)(?:\n\n|\Z)", text, re.S)
    assert paragraph, f"{study}.md has no **Wall time** paragraph"
    said = " ".join(paragraph[1].split())
    assert re.search(r"full\b.*?[\d.]+ (?:s|min)", said), said
    assert re.search(r"`--smoke` [\d.]+ (?:s|min)", said), said
    config = tomllib.loads(experiments.config_path(study).read_text())
    flat = " ".join(text.split())
    for key, value in _budgets(config).items():
        assert f"{value:g} s" in flat, f"{study}.md does not state {key} = {value:g} s"
