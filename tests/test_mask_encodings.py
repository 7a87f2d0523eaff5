"""Masks in every common encoding read as the same silhouette; wrong masks are named.

Each encoding is written over one camera's masks of a copy of a tiny synthetic take (ring8, 3
frames): the mask reads back equal to the original and ``hullcap carve`` gives the same hull.
Files that are no mask (a colour image, a photograph, colour and alpha that disagree), inverted
and full silhouettes give exit 2 naming the file or the camera and frame; a PNG padded after its
IEND chunk is accepted and a truncated one still refused.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from cli_helpers import VOXEL, assert_error, copy_of, digest, run_cli, small_take

from hullcap.carve import Hull
from hullcap.errors import TakeError
from hullcap.maskio import EXPECTED, check_silhouettes, decode_mask
from hullcap.take import _png_check, mask_path, open_take, read_mask

CAM = "cam03"


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """A valid 3-frame take and, in ``hulls/``, its frames 0 and 1 carved."""
    return small_take(tmp_path_factory.mktemp("mask-encodings"), "ring8", carve="0:2")


@pytest.fixture
def take(base, tmp_path) -> Path:
    return copy_of(base / "take", tmp_path / "take")


def _pil(mode: str, **save):
    """A writer through Pillow in ``mode`` ("LA", "P", "1")."""
    Image = pytest.importorskip("PIL.Image")

    def write(path: Path, m: np.ndarray) -> None:
        u8 = np.where(m, 255, 0).astype(np.uint8)
        img = Image.fromarray(u8)
        if mode == "LA":  # white everywhere, the silhouette in the alpha
            img = Image.fromarray(np.dstack([np.full_like(u8, 255), u8]), "LA")
        else:
            img = img.convert(mode)
        img.save(path, **save)
    return write


def _cv(fn):
    def write(path: Path, m: np.ndarray) -> None:
        assert cv2.imwrite(str(path), fn(m))
    return write


def _antialiased(m: np.ndarray) -> np.ndarray:
    """0/255 with grey levels along the edge: 200 just inside it, 60 just outside."""
    u8 = np.where(m, 255, 0).astype(np.uint8)
    inner = m & ~cv2.erode(m.view(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    outer = ~m & cv2.dilate(m.view(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    u8[inner], u8[outer] = 200, 60
    return u8


def _u8(m):
    return np.where(m, 255, 0).astype(np.uint8)


ENCODINGS = {
    "8-bit 0/255": _cv(_u8),
    "8-bit 0/1": _cv(lambda m: m.astype(np.uint8)),
    "16-bit 0/1": _cv(lambda m: m.astype(np.uint16)),
    "16-bit 0/255": _cv(lambda m: (m * 255).astype(np.uint16)),
    "16-bit 0/65535": _cv(lambda m: (m * 65535).astype(np.uint16)),
    "8-bit grey levels": _cv(_antialiased),
    "BGR grey": _cv(lambda m: np.dstack([_u8(m)] * 3)),
    "16-bit BGR grey": _cv(lambda m: np.dstack([(m * 65535).astype(np.uint16)] * 3)),
    "BGRA opaque": _cv(lambda m: np.dstack([_u8(m)] * 3 + [np.full(m.shape, 255, np.uint8)])),
    "BGRA alpha": _cv(lambda m: np.dstack([np.full(m.shape, 90, np.uint8)] * 3 + [_u8(m)])),
    "BGRA white on clear": _cv(lambda m: np.dstack([_u8(m)] * 4)),
    "grey+alpha": _pil("LA"),
    "palette": _pil("P"),
    "palette with transparency": _pil("P", transparency=0),
    "1-bit (Pillow)": _pil("1"),
}


@pytest.mark.parametrize("encoding", list(ENCODINGS))
def test_encoding_reads_as_the_original_and_carves_the_same_hull(capsys, base, take, tmp_path, encoding):
    originals = {f: read_mask(mask_path(take, CAM, f)) for f in (0, 1)}
    for f, m in originals.items():
        ENCODINGS[encoding](mask_path(take, CAM, f), m)
    tk = open_take(take)
    for f, m in originals.items():
        got = tk.mask(f, CAM)
        assert got.dtype == np.bool_ and np.array_equal(got, m), encoding
    rc, err = run_cli(capsys, "carve", take, "--out", tmp_path / "hulls", "--frames", "0:2", "--voxel-size", VOXEL)
    assert rc == 0, err
    for f in (0, 1):
        name = f"{f:06d}.npz"
        a, b = Hull.load_npz(base / "hulls" / name), Hull.load_npz(tmp_path / "hulls" / name)
        assert np.array_equal(a.ijk, b.ijk) and np.array_equal(a.grid.origin, b.grid.origin)


def test_common_case_is_bit_identical_to_a_plain_threshold(base):
    """The 1-bit mask the package writes, and an 8-bit one: exactly OpenCV's grey read > 127."""
    p = mask_path(base / "take", CAM, 1)
    assert np.array_equal(read_mask(p), cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) > 127)
    img = _antialiased(read_mask(p))
    assert np.array_equal(decode_mask(img), img > 127)


def _colour(m):
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, m.shape + (3,), dtype=np.uint8)


def _photo(m):
    y, x = np.mgrid[: m.shape[0], : m.shape[1]]
    return ((x + y) % 256).astype(np.uint8)


def _disagree(m):
    u8 = _u8(m)
    return np.dstack([u8, u8, u8, np.roll(u8, 200, axis=1)])


NOT_MASKS = {
    "colour": (_colour, ["a colour image", "uint8 with 3 channel(s)", "256 distinct value(s)"]),
    "photograph": (_photo, ["grey levels", "uint8 with 1 channel(s)", "256 distinct value(s)"]),
    "colour and alpha disagree": (_disagree, ["colour and alpha", "uint8 with 4 channel(s)",
                                              "2 distinct value(s): 0, 255"]),
    "16-bit photograph": (lambda m: _photo(m).astype(np.uint16) * 257, ["grey levels", "uint16 with 1 channel(s)"]),
}


@pytest.mark.parametrize("kind", list(NOT_MASKS))
def test_unreadable_encoding_names_the_file_and_what_was_found(capsys, base, take, tmp_path, kind):
    make, words = NOT_MASKS[kind]
    p = mask_path(take, CAM, 1)
    assert cv2.imwrite(str(p), make(read_mask(p)))
    out = tmp_path / "out"
    shutil.copytree(base / "hulls", out)
    (out / "000001.npz").unlink()
    before = digest(out)
    rc, err = run_cli(capsys, "carve", take, "--out", out, "--frames", "0:2", "--voxel-size", VOXEL)
    assert_error(rc, err, "carve", p, "not a mask", *words, EXPECTED)
    assert digest(out) == before


def _carve_fails(capsys, base, take, tmp_path, *parts):
    out = tmp_path / "out"
    shutil.copytree(base / "hulls", out)
    (out / "000001.npz").unlink()
    before = digest(out)
    rc, err = run_cli(capsys, "carve", take, "--out", out, "--frames", "0:2", "--voxel-size", VOXEL)
    line = assert_error(rc, err, "carve", *parts)
    assert digest(out) == before
    return line


def test_inverted_mask_in_one_camera(capsys, base, take, tmp_path):
    p = mask_path(take, CAM, 1)
    assert cv2.imwrite(str(p), np.where(read_mask(p), 0, 255).astype(np.uint8))
    _carve_fails(capsys, base, take, tmp_path, f"camera '{CAM}'", "frame 1", p, "inverted? 0 must be background",
                 "unlike camera(s) cam00")


def test_all_white_mask_in_one_camera(capsys, base, take, tmp_path):
    p = mask_path(take, "cam05", 1)
    assert cv2.imwrite(str(p), np.full((1000, 1000), 255, np.uint8))
    _carve_fails(capsys, base, take, tmp_path, "camera 'cam05'", "frame 1", "every pixel", "constrains nothing",
                 "declare frame 1 missing for 'cam05'")


def test_almost_full_mask_in_one_camera(capsys, base, take, tmp_path):
    p = mask_path(take, "cam05", 1)
    m = np.full((1000, 1000), 255, np.uint8)
    m[400:480, 400:480] = 0  # a dark patch of 0.64 % of the image
    assert cv2.imwrite(str(p), m)
    _carve_fails(capsys, base, take, tmp_path, "camera 'cam05'", "frame 1", "99.4%", "almost full")


def test_inverted_everywhere_is_named_too():
    m = np.zeros((100, 120), bool)
    m[30:70, 50:70] = True
    with pytest.raises(TakeError, match=r"camera 'a'.*as in every camera.*inverted\? 0 must be background"):
        check_silhouettes(["a", "b"], [~m, ~m], "T: frame 4", 4)
    check_silhouettes(["a", "b"], [m, m], "T: frame 4", 4)  # a silhouette passes
    legs = m.copy()
    legs[60:, :] = True  # the subject cut by the bottom edge covers under half the border
    check_silhouettes(["a", "b"], [legs, m], "T: frame 4", 4)


# ----------------------------------------------------------------------------------- PNG framing
def test_png_with_bytes_after_iend_is_accepted(capsys, base, take, tmp_path):
    p = mask_path(take, "cam02", 1)
    m = read_mask(p)
    p.write_bytes(p.read_bytes() + np.random.default_rng(1).integers(0, 256, 2048, dtype=np.uint8).tobytes())
    assert _png_check(p) == ((1000, 1000), True)
    assert np.array_equal(open_take(take).mask(1, "cam02"), m)
    rc, err = run_cli(capsys, "carve", take, "--out", tmp_path / "hulls", "--frames", "0:2", "--voxel-size", VOXEL)
    assert rc == 0, err


@pytest.mark.parametrize("cut", ["half", "before_iend", "in_a_chunk_header"])
def test_truncated_png_is_still_refused(capsys, base, take, tmp_path, cut):
    p = mask_path(take, "cam06", 1)
    raw = p.read_bytes()
    n = {"half": len(raw) // 2, "before_iend": len(raw) - 12, "in_a_chunk_header": len(raw) - 8}[cut]
    p.write_bytes(raw[:n] + (b"\0" * 3 if cut == "in_a_chunk_header" else b""))
    assert _png_check(p) == ((1000, 1000), False)
    _carve_fails(capsys, base, take, tmp_path, p, "truncated PNG", "camera 'cam06'", "frame 1")


def test_png_check_walks_chunks_not_the_tail(tmp_path):
    """An IEND in the last kilobyte is not enough: a chunk that runs past the end is a cut file."""
    p = tmp_path / "m.png"
    assert cv2.imwrite(str(p), np.zeros((40, 30), np.uint8))
    raw = p.read_bytes()
    assert _png_check(p) == ((30, 40), True)
    # IDAT's length grown past the end of the file, IEND still in the tail
    i = raw.index(b"IDAT") - 4
    bad = raw[:i] + (len(raw)).to_bytes(4, "big") + raw[i + 4:]
    p.write_bytes(bad)
    assert _png_check(p) == ((30, 40), False)
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)
    assert _png_check(p)[0] is None
