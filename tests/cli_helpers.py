"""Helpers of the tests that run ``hullcap`` as a user does and check what it left behind."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

from hullcap.cli import main
from hullcap.demo import demo_clip_path
from hullcap.synth import synthesize

#: metres: carving at 2 cm keeps each carve well under a second; the checks do not depend on it
VOXEL = "0.02"


def small_take(root: Path, name: str, carve: str | None = "0:1") -> Path:
    """``root/<name>/``: a valid 3-frame ring8 take in ``take/`` and, unless ``carve`` is None,
    the frames ``carve`` of it carved in ``hulls/`` (what a user already has)."""
    root = Path(root) / name
    synthesize(demo_clip_path(), root / "take", frames=(0, 3), fps=30, rig="ring8", seed=0)
    if carve is not None:
        assert main(["carve", str(root / "take"), "--out", str(root / "hulls"), "--frames", carve,
                     "--voxel-size", VOXEL]) == 0
    return root


def copy_of(src: Path, dst: Path) -> Path:
    """A private copy of ``src`` at ``dst``, to break."""
    shutil.copytree(src, dst)
    return dst


def digest(path: Path) -> dict[str, str]:
    """sha256 of every file under ``path`` (or of the file itself), by relative name."""
    path = Path(path)
    if path.is_file():
        return {".": hashlib.sha256(path.read_bytes()).hexdigest()}
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob("*")) if p.is_file()}


def run_cli(capsys, *argv) -> tuple[int, str]:
    """``hullcap ARGV``: (exit status, stderr); an argparse error's SystemExit gives its status."""
    capsys.readouterr()
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:
        rc = exc.code
    return rc, capsys.readouterr().err


def assert_error(rc: int, err: str, command: str, *parts) -> str:
    """Exit 2, exactly one error line for ``command`` holding every one of ``parts``, no traceback."""
    assert rc == 2, (rc, err)
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith(f"hullcap {command}: error: ")]
    assert len(lines) == 1, err
    for part in parts:
        assert str(part) in lines[0], f"{part!r} not in {lines[0]!r}"
    return lines[0]
