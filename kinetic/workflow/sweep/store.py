"""The sweep's block store: finished blocks saved until their point is done, and where each
point's provenance goes."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

from .grid import SweepPoint, SweepTask
from .results import BlockResult

__all__ = ["block_path", "load_block", "provenance_path", "read_provenance"]


def provenance_path(outdir: Path, point: SweepPoint) -> Path:
    return outdir / "points" / f"{point.slug}.blocks.json"


def read_provenance(outdir: Path, point: SweepPoint) -> dict:
    path = provenance_path(outdir, point)
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def block_path(block_dir: Path, task: SweepTask) -> Path:
    slug, block = task.key.rsplit("/", 1)
    return block_dir / slug / f"{block}.pkl"


def load_block(block_dir: Path, task: SweepTask) -> BlockResult | None:
    path = block_path(block_dir, task)
    if not path.is_file():
        return None
    try:
        result = pickle.loads(path.read_bytes())
    except (pickle.UnpicklingError, EOFError, AttributeError, ValueError):
        return None
    if not isinstance(result, BlockResult) or result.fingerprint != task.fingerprint():
        return None
    return result
