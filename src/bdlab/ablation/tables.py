"""Markdown tables: the one helper that writes every table of ``stats.md``, and
the escaping of hand-written text for one line of markdown."""

from __future__ import annotations

import html
from collections.abc import Iterable, Sequence


def markdown_table(
    header: Sequence[str], rows: Iterable[Sequence[object]], left: int = 1
) -> list[str]:
    """The lines of a markdown table.

    Args:
        header: the column names.
        rows: the cells of each row, one per column (written with ``str``).
        left: how many leading columns are left-aligned (names); the others
            are right-aligned (numbers).

    Returns:
        The header line, the alignment line and one line per row.

    Raises:
        ValueError: a row does not have one cell per column.
    """
    align = ["---"] * left + ["---:"] * (len(header) - left)
    lines = [_line(header), _line(align)]
    for row in rows:
        if len(row) != len(header):
            raise ValueError(
                f"a row of {len(row)} cells in a table of {len(header)} columns"
            )
        lines.append(_line(row))
    return lines


def _line(cells: Sequence[object]) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def fmt_p(p: float) -> str:
    """A p-value in four decimals, or in scientific notation below 1e-4."""
    return f"{p:.4f}" if p >= 1e-4 else f"{p:.1e}"


MARKDOWN_SPECIAL = "\\`*_[]!|~"
"""Characters that :func:`markdown_text` backslash-escapes."""


def markdown_text(text: str) -> str:
    """``text`` for one line of markdown, shown as written: ``&``, ``<`` and
    ``>`` as HTML entities (no tag, no entity of the author's), each of
    :data:`MARKDOWN_SPECIAL` after a backslash (no emphasis, code span, link
    or table cell), line breaks as spaces.

    Args:
        text: hand-written text.

    Returns:
        The escaped text.
    """
    text = html.escape(" ".join(text.split()), quote=False)
    return "".join("\\" + c if c in MARKDOWN_SPECIAL else c for c in text)
