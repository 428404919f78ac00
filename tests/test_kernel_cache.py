"""Numba's kernel cache never runs stale code: it is keyed by every kernel source
(kinetic/_kernels/_cache.py), so an edit of a helper in kmc.py reaches the composition
kernel, which inlines it, as well as the tree kernel, which lives in kmc.py."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numba
import pytest

import kinetic
from kinetic._kernels import _cache, bond_scaling, kmc, kmc_composition, master_rodas, product_law

PROBE = Path(__file__).with_name("kernel_cache_probe.py")

# Appended to a copy's kmc.py: the helper both algorithms share now returns twice the rate
# (the later definition is the one both kernels compile against).
EDIT = """

_original_hop_rate = _hop_rate


@njit(cache=True, nogil=True, inline="always")
def _hop_rate(a, p, m):
    return 2.0 * _original_hop_rate(a, p, m)
"""


def _dispatchers():
    for module in (kmc, kmc_composition, bond_scaling, master_rodas, product_law):
        for value in vars(module).values():
            if hasattr(value, "_cache") and hasattr(value, "py_func"):
                yield value


@pytest.mark.skipif(numba.config.DISABLE_JIT, reason="no compiled kernels without the JIT")
def test_every_kernel_cache_is_stamped_with_all_kernel_sources():
    """The hook is live on this Numba: a Numba release that drops the locator list would make
    the caches stale-prone again, and this test says so."""
    dispatchers = list(_dispatchers())
    assert len(dispatchers) > 10
    for dispatcher in dispatchers:
        locator = dispatcher._cache._impl.locator
        assert type(locator).__name__ == "KernelSourcesLocator", dispatcher
        assert locator.get_source_stamp() == ("kinetic-kernel-sources", _cache.SOURCE_DIGEST)


def test_the_source_digest_covers_every_kernel_file(tmp_path):
    for source in Path(kmc.__file__).parent.glob("*.py"):
        shutil.copy(source, tmp_path / source.name)
    before = _cache.source_digest(tmp_path)
    assert before == _cache.SOURCE_DIGEST
    for name in ("kmc.py", "kmc_composition.py", "master_rodas.py"):
        path = tmp_path / name
        original = path.read_text()
        path.write_text(original + "\n# an edit\n")
        assert _cache.source_digest(tmp_path) != before, name
        path.write_text(original)
    assert _cache.source_digest(tmp_path) == before


def _copy_package(root: Path, *, hook: bool) -> Path:
    package = Path(kinetic.__file__).parent
    shutil.copytree(package, root / "kinetic", ignore=shutil.ignore_patterns("__pycache__"))
    if not hook:  # the control: Numba's own cache, keyed by each function's own file
        init = root / "kinetic" / "_kernels" / "__init__.py"
        init.write_text(init.read_text().replace("\ninstall()\n", "\n"))
    return root / "kinetic" / "_kernels" / "kmc.py"


def _start(root: Path, cache: Path) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "PYTHON"))}
    env.update(PYTHONPATH=str(root), NUMBA_CACHE_DIR=str(cache))
    return subprocess.Popen(
        [sys.executable, str(PROBE)], cwd=root, env=env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _result(proc: subprocess.Popen, root: Path, cache: Path) -> dict:
    stdout, stderr = proc.communicate(timeout=900)
    assert proc.returncode == 0, stderr
    result = json.loads(stdout.strip().splitlines()[-1])
    assert result["package"].startswith(str(root)), result  # the copy, not the checkout
    assert result["cache"].startswith(str(cache)), result
    return result


def _probe(root: Path, cache: Path) -> dict:
    return _result(_start(root, cache), root, cache)


@pytest.mark.slow  # six cold or partly cold compilations of the KMC kernels: minutes
def test_an_edit_of_a_shared_helper_reaches_both_algorithms(tmp_path):
    """Two copies of the package, with the hook and without it (the control), each run once,
    then their kmc.py helper ``_hop_rate`` is changed and each runs again on its warm cache
    (the hooked copy first in two processes at once, then once more from what they wrote);
    the edited hooked copy compiled into an empty cache says what the edit gives.
    With the hook both algorithms give what the fresh compilation gives; without it the
    composition kernel still runs the old helper (its file did not change) -- the fault this
    guards against, shown on the same machine so the test can see it."""
    runs = {}
    for label, hook in (("hooked", True), ("control", False)):
        root, cache = tmp_path / label, tmp_path / f"cache-{label}"
        kmc_file = _copy_package(root, hook=hook)
        before = _probe(root, cache)
        kmc_file.write_text(kmc_file.read_text() + EDIT)
        if hook:  # two processes at once on the stale cache (pytest-xdist workers)
            pair = [_start(root, cache), _start(root, cache)]
            runs["pair"] = [_result(proc, root, cache) for proc in pair]
        runs[label] = before, _probe(root, cache)  # hooked: loads what the pair wrote
    fresh = _probe(tmp_path / "hooked", tmp_path / "cache-fresh")

    before, after = runs["hooked"]
    for algorithm in ("tree", "composition"):
        assert fresh[algorithm] != before[algorithm], algorithm  # the edit changes the chain
        assert after[algorithm] == fresh[algorithm], algorithm  # and the warm cache sees it
        for result in runs["pair"]:
            assert result[algorithm] == fresh[algorithm], algorithm

    before, after = runs["control"]
    assert before["tree"] == runs["hooked"][0]["tree"]
    assert after["tree"] == fresh["tree"]  # tree lives in kmc.py: Numba sees its edit
    assert after["composition"] == before["composition"] != fresh["composition"]  # stale
