"""Every Python example of the README runs as printed, warning-free (warnings are errors)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def test_the_readme_has_examples():
    assert len(BLOCKS) >= 3


@pytest.mark.slow  # the examples run KMC ensembles: about 3 minutes on one core
@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_example_runs_warning_free(index):
    exec(compile(BLOCKS[index], f"README.md python block {index}", "exec"), {})


@pytest.mark.slow  # the first example's KMC ensemble
def test_the_first_example_finds_the_worst_z_the_readme_quotes():
    quoted = re.search(r"What `worst` to expect: ([0-9.]+) with this seed", README.read_text())
    assert quoted, "the README no longer says what worst z the first example gives"
    namespace: dict = {}
    exec(compile(BLOCKS[0], "README.md python block 0", "exec"), namespace)
    assert round(float(namespace["worst"]), 1) == float(quoted.group(1))
