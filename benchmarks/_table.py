"""One table printer for the benchmarks: aligned columns for reading, markdown for the page.

``benchmarks/make_performance.py`` runs benchmarks with ``--markdown`` and copies the tables
they print (lines starting with ``|``) and their notes (lines starting with ``# ``) into
``docs/performance.md``.
"""

from __future__ import annotations

from collections.abc import Sequence


def format_table(header: Sequence[str], rows: Sequence[Sequence[object]], markdown: bool) -> str:
    """The table as text: a markdown table, or right-aligned columns separated by two spaces.

    Cells are printed with ``str``: format numbers before passing them.
    """
    cells = [[str(c) for c in row] for row in rows]
    if any(len(row) != len(header) for row in cells):
        raise ValueError("rows: every row needs one cell per header column")
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
        lines += ["| " + " | ".join(row) + " |" for row in cells]
        return "\n".join(lines)
    widths = [max(len(h), *(len(row[i]) for row in cells)) for i, h in enumerate(header)]
    return "\n".join(
        "  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True))
        for row in [list(header), *cells]
    )


def print_table(header: Sequence[str], rows: Sequence[Sequence[object]], markdown: bool) -> None:
    """Print :func:`format_table` (flushed: a long benchmark shows its table at once)."""
    print(format_table(header, rows, markdown), flush=True)
