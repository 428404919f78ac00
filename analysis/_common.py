"""Shared figure helpers: saving, colours, ticks, power-law guides, legends, axis words."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap

from kinetic._atomic import atomic_write_bytes

# Axis words shared by the figures (docs/physics.md "Notation and conventions").
TIME = "time t (move attempts per grain)"
DENSITY = "(occupied fraction of a plane)"
GRAVITY = r"gravity ratio $x = p_{up}/p_{down}$"

# Okabe-Ito's colour-blind-safe qualitative palette, without its yellow (unreadable on white).
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000")
MARKERS = ("o", "s", "^", "D", "v", "P", "X")


def save(fig, stem: Path) -> list[Path]:
    """Save ``fig`` as ``stem.png`` and ``stem.pdf`` (atomically) and close it."""
    paths = []
    fig.tight_layout()
    for ext in ("png", "pdf"):
        buffer = io.BytesIO()
        fig.savefig(buffer, format=ext, dpi=150)
        paths.append(atomic_write_bytes(Path(f"{stem}.{ext}"), buffer.getvalue()))
    plt.close(fig)
    return paths


def palette(n: int) -> list[str]:
    """``n`` distinct qualitative colours (the palette repeats beyond seven)."""
    return [PALETTE[i % len(PALETTE)] for i in range(n)]


def truncated_cmap(name: str = "plasma", high: float = 0.8) -> ListedColormap:
    """The colour map ``name`` cut at ``high`` (0..1), dropping its pale end."""
    if not 0.0 < high <= 1.0:
        raise ValueError(f"high must be in (0, 1], got {high}")
    return ListedColormap(plt.get_cmap(name)(np.linspace(0.0, high, 256)), name=f"{name}_cut")


def ordered_colours(n: int, name: str = "plasma", high: float = 0.8) -> np.ndarray:
    """``n`` colours in order along ``name`` cut before its pale end (for ordered values)."""
    return truncated_cmap(name, high)(np.linspace(0.0, 1.0, max(n, 2)))[:n]


def value_ticks(ax, values: Sequence[float]) -> None:
    """Major x ticks at ``values`` (labelled ``%g``), no minor ticks: for few log-spaced values."""
    values = np.unique(np.asarray(values, dtype=float))
    ax.set_xticks(values, [f"{v:g}" for v in values])
    ax.minorticks_off()


def power_law_guides(ax, x, y0: float, powers: Sequence[float], variable: str) -> None:
    """Black reference lines ``y0 (x/x[0])**p`` for each ``p`` (dashed, dotted, ...)."""
    x = np.asarray(x, dtype=float)
    for p, style in zip(powers, ("--", ":", "-."), strict=False):
        ax.plot(x, y0 * (x / x[0]) ** p, "k", ls=style, lw=0.8,
                label=rf"$\propto {variable}^{{{p:g}}}$")  # fmt: skip


def legend(ax, handles=None, labels=None, **kwargs):
    """``ax.legend`` with every label once (the first handle of a repeated label is kept)."""
    if handles is None:
        handles, labels = ax.get_legend_handles_labels()
    seen: dict[str, object] = {}
    for handle, label in zip(handles, labels, strict=True):
        if label and not label.startswith("_") and label not in seen:
            seen[label] = handle
    kwargs.setdefault("fontsize", 7)
    return ax.legend(list(seen.values()), list(seen), **kwargs)
