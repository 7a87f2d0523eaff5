"""Report section ``files``: what the run folder holds.

Numbered files of one family (``surfaces/000012.ply``, ``surfaces/frames/000012.npz``,
``hulls/000012.npz``) are one row, ``surfaces/NNNNNN.ply: 60 files``, with their total size.
"""

from __future__ import annotations

import re
from pathlib import Path

from ..html import html_note, html_table

#: at most this many rows; the rest are counted in one last row
MAX_ROWS = 60


def file_family(relative: str) -> str:
    """The family of a file path: each run of digits in its name replaced by as many ``N``
    (``surfaces/000012.ply`` -> ``surfaces/NNNNNN.ply``); the path itself when its name has none."""
    folder, _, name = relative.rpartition("/")
    family = re.sub(r"\d+", lambda m: "N" * len(m.group()), name)
    return f"{folder}/{family}" if folder else family


def size_text(size: int) -> str:
    """A size in bytes as the report writes it: kB, or MB from 1 MiB on."""
    return f"{size / 1024:.1f} kB" if size < 1024 * 1024 else f"{size / 2**20:.1f} MB"


def files_section(root: Path, out: Path) -> str:
    """The table of the run folder's files (``out``, the report itself, and hidden files left
    out), one row per file or per family of two or more numbered files."""
    families: dict[str, list[tuple[str, int]]] = {}
    for p in sorted(root.rglob("*")):
        if p.is_file() and p != out and not p.name.startswith("."):
            rel = p.relative_to(root).as_posix()
            families.setdefault(file_family(rel), []).append((rel, p.stat().st_size))
    rows = []
    for family, members in families.items():
        if len(members) == 1:
            rel, size = members[0]
            rows.append((rel, f"{size / 1024:.1f} kB"))
        else:
            rows.append((f"{family}: {len(members)} files", size_text(sum(s for _, s in members))))
    if not rows:
        return html_note("The run folder is empty.")
    if len(rows) > MAX_ROWS:
        rows = rows[:MAX_ROWS] + [(f"… {len(rows) - MAX_ROWS} more", "")]
    return html_table(rows, header=("file", "size"))
