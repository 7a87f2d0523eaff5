"""docs/architecture.md lists every module of the package, so that the map matches the tree."""

from __future__ import annotations

from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "hullcap"
DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"


def test_every_module_is_on_the_map():
    text = DOC.read_text(encoding="utf-8")
    missing = []
    for p in sorted(SRC.rglob("*.py")):
        rel = p.relative_to(SRC)
        if p.name in ("__init__.py", "__main__.py") or "data" in rel.parts:
            continue
        if len(rel.parts) == 1:
            found = f"`{p.name}`" in text
        else:
            # a package's file: the package's row names it (``pkg/`` then ``file.py``), or the row
            # names it with its folder (``track/run.py``)
            pkg = f"`{rel.parts[0]}/`"
            found = f"`{rel.as_posix()}`" in text or (pkg in text and f"`{p.name}`" in text) \
                or (pkg in text and f"{rel.parts[-2]}/" in text and len(rel.parts) > 2)
        if not found:
            missing.append(rel.as_posix())
    assert not missing, f"modules not in docs/architecture.md: {missing}"


def test_the_map_names_no_module_that_is_gone():
    import re

    text = DOC.read_text(encoding="utf-8")
    for name in re.findall(r"`([a-z_/]+\.py)`", text):
        hits = list(SRC.rglob(Path(name).name))
        assert hits, f"docs/architecture.md names {name}, which is not in src/hullcap"
