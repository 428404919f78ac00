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
