"""BVH files whose every joint carries position channels holding its OFFSET (exporters that write
each joint's translation in the channels): the channels replace the OFFSET, so the skeleton, the
unit guess, the rest pose and a synthesized body come out as from the same clip without them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hullcap.bvh import fk, guess_scale, read_bvh, rest_fk
from hullcap.cli import main
from hullcap.demo import demo_clip_path


def every_joint_positioned(src: Path, dst: Path) -> Path:
    """``dst``: the BVH ``src`` rewritten with ``Xposition Yposition Zposition`` first on the
    CHANNELS line of every joint that lacks them, each frame holding the joint's OFFSET there
    (the OFFSET's own text, so the values are the OFFSET exactly)."""
    lines = src.read_text().splitlines()
    out, inserts, pending, offset, ncols = [], [], None, None, 0
    motion_at = next(i for i, ln in enumerate(lines) if ln.strip() == "MOTION")
    for ln in lines[:motion_at]:
        words = ln.split()
        if words[:1] in (["ROOT"], ["JOINT"]):
            pending = words[0]
        elif words[:2] == ["End", "Site"]:
            pending = None
        elif words[:1] == ["OFFSET"] and pending:
            offset = words[1:4]
        elif words[:1] == ["CHANNELS"]:
            names = words[2:]
            if not {"Xposition", "Yposition", "Zposition"} <= set(names):
                inserts.append((ncols, offset))
                ln = ln[:ln.index("CHANNELS")] + "CHANNELS " + " ".join(
                    [str(len(names) + 3), "Xposition", "Yposition", "Zposition", *names])
            ncols += len(names)
            pending = None
        out.append(ln)
    out += lines[motion_at:motion_at + 3]
    for ln in lines[motion_at + 3:]:
        vals = ln.split()
        if not vals:
            continue
        for col, off in reversed(inserts):
            vals[col:col] = off
        out.append(" ".join(vals))
    dst.write_text("\n".join(out) + "\n")
    return dst


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    root = tmp_path_factory.mktemp("poschan")
    src = Path(demo_clip_path())
    return src, every_joint_positioned(src, root / "positioned.bvh")


def test_rewritten_file_has_position_channels_on_every_joint(clips):
    a, b = (read_bvh(p) for p in clips)
    assert all(ch[:3] == ("Xposition", "Yposition", "Zposition") for ch in b.channels)
    assert b.n_channels == a.n_channels + 3 * (a.n_joints - 1)
    moved = (b.parents >= 0) & (np.linalg.norm(b.offsets, axis=1) > 0)
    assert np.array_equal(b.position_replaces, moved) and moved.sum() > 10
    assert not a.position_replaces.any()


def test_same_skeleton_and_unit(clips):
    a, b = (read_bvh(p) for p in clips)
    assert guess_scale(a) == guess_scale(b)
    fa, fb = fk(a), fk(b)
    assert fa.scale == fb.scale
    assert np.abs(fa.positions - fb.positions).max() < 1e-6
    assert np.nanmax(np.abs(fa.end_sites - fb.end_sites)) < 1e-6
    ra, rb = rest_fk(a), rest_fk(b)
    assert np.abs(ra.positions - rb.positions).max() < 1e-6


def test_additive_position_channels_still_add(clips):
    """Position channels far from the OFFSET (a displacement) keep the BVH rule: OFFSET + value."""
    a = read_bvh(clips[1])
    j = int(np.flatnonzero(a.position_replaces)[0])
    col = a.column(j, "Xposition")
    v = a.values.copy()
    v[:, col] = 0.0
    m = a.copy(values=v)
    m.position_replaces = None
    m.__post_init__()
    assert not m.position_replaces[j]
    base = read_bvh(clips[0])
    d = fk(m, scale=1.0).positions - fk(base, scale=1.0).positions
    assert np.abs(d[:, j]).max() > 0.1  # the Y and Z channels now add to the OFFSET


def _height(take: Path) -> float:
    with np.load(take / "groundtruth" / "joints.npz") as z:
        p = z["positions"]
    return float(np.ptp(p[..., 2], axis=1).mean())


def test_synth_drives_the_body_at_its_true_height(clips, tmp_path):
    heights = []
    for clip, name in zip(clips, ("orig", "positioned")):
        out = tmp_path / name
        assert main(["synth", "--motion", str(clip), "--frames", "1:3", "--rig", "ring8", "--out", str(out)]) == 0
        heights.append(_height(out))
    assert abs(heights[1] / heights[0] - 1.0) <= 0.03, heights
