"""Shared figure helpers."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt

from kinetic._atomic import atomic_write_bytes


def save(fig, stem: Path) -> list[Path]:
    """Save ``fig`` as ``stem.png`` and ``stem.pdf`` (atomically) and close it."""
    import io

    paths = []
    fig.tight_layout()
    for ext in ("png", "pdf"):
        buffer = io.BytesIO()
        fig.savefig(buffer, format=ext, dpi=150)
        paths.append(atomic_write_bytes(Path(f"{stem}.{ext}"), buffer.getvalue()))
    plt.close(fig)
    return paths
