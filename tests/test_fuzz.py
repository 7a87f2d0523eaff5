"""Fuzzing the readers: mutated calibration files, BVH clips and take metadata.

The property, for every reader: it returns, or it raises :class:`hullcap.errors.HullcapError`
(a subclass included). Any other exception, and any crash of the process, is a bug in the
reader. The mutations start from valid files: byte flips, truncation, deleted spans, number
tokens replaced by nasty values (NaN, infinities, huge, negative, empty, text), inserted
structure characters and keywords, and, for the JSON files, fields replaced by random JSON
values. Derandomized (the same examples every run) and without a database, so CI is deterministic.

Found and fixed this way: OpenCV 5.1's ``FileNode.mat()`` corrupting the heap on a matrix node
without ``cols`` (the process aborted later with a double free), ``getNode`` on a file whose top
level is a list, undecodable camera names, an infinite image width, and type confusion in
take.json (``"missing": {"cam": 3}``).
"""

from __future__ import annotations

import json
import re
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hullcap.bvh import read_bvh
from hullcap.calibration import (read_calib_toml, read_cameras_json, read_easymocap, read_opencv_storage,
                                 read_projection_xml, write_calib_toml, write_cameras_json, write_easymocap)
from hullcap.demo import demo_clip_path
from hullcap.errors import HullcapError
from hullcap.synth import make_rig
from hullcap.take import mask_path, open_take, write_mask, write_take_meta

FUZZ = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

NASTY = ["nan", "NaN", ".nan", "-.inf", "inf", "-inf", "Infinity", "1e309", "-1e309", "1e-320", "0", "-0", "-1",
         "1e18", "123456789012345678901234567890", "0x10", "1_000", "", " ", "[]", "{}", "null", "true", '"x"',
         "'", "é", "\x00", "\ufeff"]
STRUCTURE = ["{", "}", "[", "]", ",", ":", "=", "\n", "<", ">", "</camera>", "<data>", "!!opencv-matrix",
             "rows: 3", "cols:", "dt: d", "%YAML:1.0", "[metadata]", "ROOT", "JOINT", "End Site", "CHANNELS",
             "CHANNELS 3", "OFFSET", "MOTION", "Frames:", "Frame Time:", "Xrotation", "Zposition"]
_NUMBER = re.compile(rb"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def _number_text(x) -> str:
    return repr(x) if isinstance(x, float) else str(x)


_numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(2**70), 2**70)).map(_number_text)
_tokens = st.one_of(st.sampled_from(NASTY), _numbers)
_ops = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 2**20), st.integers(0, 255)),
    st.tuples(st.just("cut"), st.floats(0.0, 1.0)),
    st.tuples(st.just("delete"), st.integers(0, 2**20), st.integers(1, 64)),
    st.tuples(st.just("number"), st.integers(0, 2**20), _tokens),
    st.tuples(st.just("insert"), st.integers(0, 2**20), st.one_of(st.sampled_from(STRUCTURE), _tokens)),
    st.tuples(st.just("line"), st.integers(0, 2**20), st.sampled_from(["delete", "duplicate", "swap"])),
)
mutations = st.lists(_ops, min_size=1, max_size=5)


def mutate(data: bytes, ops) -> bytes:
    """Apply mutation ``ops`` (from :data:`mutations`) to ``data``; positions wrap around its length."""
    b = bytearray(data)
    for op in ops:
        kind = op[0]
        if kind == "flip" and b:
            b[op[1] % len(b)] = op[2]
        elif kind == "cut":
            del b[int(op[1] * len(b)):]
        elif kind == "delete" and b:
            i = op[1] % len(b)
            del b[i:i + op[2]]
        elif kind == "number":
            spans = [m.span() for m in _NUMBER.finditer(bytes(b))]
            if spans:
                s, e = spans[op[1] % len(spans)]
                b[s:e] = op[2].encode("utf-8")
        elif kind == "insert":
            i = op[1] % (len(b) + 1)
            b[i:i] = op[2].encode("utf-8")
        elif kind == "line":
            lines = bytes(b).split(b"\n")
            i = op[1] % len(lines)
            if op[2] == "delete":
                del lines[i]
            elif op[2] == "duplicate":
                lines.insert(i, lines[i])
            elif i + 1 < len(lines):
                lines[i], lines[i + 1] = lines[i + 1], lines[i]
            b = bytearray(b"\n".join(lines))
    return bytes(b)


def outcome(fn, *args, **kw):
    """Call the reader; return its result or None when it raised HullcapError. Anything else escapes."""
    try:
        return fn(*args, **kw)
    except HullcapError as exc:
        assert str(exc), "an error without a message"
        return None


def _check_cameras(cams) -> None:
    if cams is not None:
        assert cams and all(np.all(np.isfinite(c.P)) and c.width > 0 and c.height > 0 for c in cams)


# -------------------------------------------------------------------------------------- calibration
_CAMS = make_rig("corners4")[:2]  # distorted cameras: every field of every format is non-trivial


def _seed_files(d: Path) -> dict[str, bytes]:
    write_cameras_json(d / "cameras.json", _CAMS, world_note="fuzz")
    write_calib_toml(d / "Calib.toml", _CAMS)
    write_easymocap(d, _CAMS)
    c = _CAMS[0]
    for ext in ("xml", "yml"):
        fs = cv2.FileStorage(str(d / f"cv.{ext}"), cv2.FILE_STORAGE_WRITE)
        fs.write("CameraMatrix", c.K)
        fs.write("DistortionCoeffs", c.dist.reshape(1, 5))
        fs.write("Rotation", c.R)
        fs.write("Translation", 1000 * c.t.reshape(3, 1))
        fs.write("ImageSize", np.array([[c.width], [c.height]], float))
        fs.release()
    (d / "P.xml").write_text('<?xml version="1.0" ?>\n<camera>\n' + " ".join(repr(float(v)) for v in c.P.ravel())
                             + "\n</camera>\n")
    names = ["cameras.json", "Calib.toml", "intri.yml", "extri.yml", "cv.xml", "cv.yml", "P.xml"]
    return {n: (d / n).read_bytes() for n in names}


READERS = {  # target -> (file to mutate, reader of the folder holding it)
    "cameras.json": ("cameras.json", lambda d: read_cameras_json(d / "cameras.json")),
    "calib.toml": ("Calib.toml", lambda d: read_calib_toml(d / "Calib.toml")),
    "easymocap-intri": ("intri.yml", lambda d: read_easymocap(d)),
    "easymocap-extri": ("extri.yml", lambda d: read_easymocap(d)),
    "opencv-xml": ("cv.xml", lambda d: read_opencv_storage(d / "cv.xml")),
    "opencv-yaml": ("cv.yml", lambda d: read_opencv_storage(d / "cv.yml")),
    "projection-xml": ("P.xml", lambda d: read_projection_xml(d / "P.xml", 644, 486)),
}


@pytest.mark.parametrize("target", list(READERS))
def test_calibration_readers_fail_only_with_hullcap_errors(target):
    name, reader = READERS[target]
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        seeds = _seed_files(d)
        _check_cameras(reader(d))  # the unmutated file reads

        @FUZZ
        @given(ops=mutations)
        def check(ops):
            (d / name).write_bytes(mutate(seeds[name], ops))
            _check_cameras(outcome(reader, d))

        check()


_NASTY_JSON = [float("nan"), float("inf"), float("-inf"), 1e308, -1e308, 2**64, -1, 0, 0.5, "", "3", [], {}]
# half the time a nasty scalar, else any JSON value (nested lists and objects included)
_json_values = st.one_of(st.sampled_from(_NASTY_JSON), st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70),
              st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8)),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner, max_size=3),
    max_leaves=12,
))


def test_cameras_json_fields_of_any_type():
    """Every field of cameras.json replaced by an arbitrary JSON value (NaN and infinities included)."""
    fields = ["name", "width", "height", "K", "dist", "R", "t"]
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "cameras.json"
        write_cameras_json(p, _CAMS)
        doc = json.loads(p.read_text())

        @FUZZ
        @given(cam=st.integers(0, 1), key=st.sampled_from(fields + ["format", "version", "cameras"]),
               value=_json_values)
        def check(cam, key, value):
            d = json.loads(json.dumps(doc))
            if key in fields:
                d["cameras"][cam][key] = value
            else:
                d[key] = value
            p.write_text(json.dumps(d))
            _check_cameras(outcome(read_cameras_json, p))

        check()


# --------------------------------------------------------------------------------------------- BVH
def _small_clip() -> bytes:
    """The demo clip cut to 3 frames (the hierarchy is what the parser spends its branches on)."""
    lines = demo_clip_path().read_text().splitlines()
    m = lines.index("MOTION")
    return ("\n".join(lines[:m + 1] + ["Frames: 3"] + lines[m + 2:m + 6]) + "\n").encode()


def test_bvh_reader_fails_only_with_hullcap_errors():
    seed = _small_clip()
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "clip.bvh"
        p.write_bytes(seed)
        assert read_bvh(p).n_frames == 3

        @FUZZ
        @given(ops=mutations)
        def check(ops):
            p.write_bytes(mutate(seed, ops))
            motion = outcome(read_bvh, p)
            if motion is not None:
                assert np.all(np.isfinite(motion.values)) and np.all(np.isfinite(motion.offsets))
                assert motion.values.shape == (motion.n_frames, motion.n_channels)

        check()


# ------------------------------------------------------------------------------------------- takes
def _tiny_take(root: Path) -> None:
    """A 2-camera, 3-frame take of 64x48 masks with a declared missing frame."""
    cams = [c.copy(width=64, height=48) for c in make_rig("ring4")[:2]]
    write_cameras_json(root / "cameras.json", cams)
    m = np.zeros((48, 64), bool)
    m[10:30, 20:40] = True
    for c in cams:
        for f in range(3):
            if (c.name, f) != ("cam01", 2):
                write_mask(mask_path(root, c.name, f), m)
    write_take_meta(root, fps=30.0, frames=[0, 1, 2], cameras=cams, missing={"cam01": [2]},
                    source={"kind": "synthetic"}, groundtruth=False)


def _open_and_read(root: Path):
    tk = open_take(root)
    for f in tk.frames:  # reading every mask follows whatever 'missing' and 'frames' now say
        assert len(tk.masks(f)) == len(tk.cameras)
    return tk


def test_take_opening_fails_only_with_hullcap_errors():
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        _tiny_take(root)
        seed = (root / "take.json").read_bytes()
        assert _open_and_read(root).missing == {"cam01": {2}}

        @FUZZ
        @given(ops=mutations)
        def check(ops):
            (root / "take.json").write_bytes(mutate(seed, ops))
            outcome(_open_and_read, root)

        check()


def test_take_json_fields_of_any_type():
    keys = ["format", "version", "fps", "frames", "cameras", "missing", "source", "groundtruth"]
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        _tiny_take(root)
        doc = json.loads((root / "take.json").read_text())

        @FUZZ
        @given(key=st.sampled_from(keys + ["missing/cam01", "frames/1", "cameras/0"]), value=_json_values)
        def check(key, value):
            d = json.loads(json.dumps(doc))
            if "/" in key:
                k, sub = key.split("/")
                if isinstance(d[k], list):
                    d[k][int(sub)] = value
                else:
                    d[k][sub] = value
            else:
                d[key] = value
            (root / "take.json").write_text(json.dumps(d))
            outcome(_open_and_read, root)

        check()


def test_mask_files_fail_only_with_hullcap_errors():
    """Mutated mask PNGs: open_take and reading the frame either work or name the file."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        _tiny_take(root)
        p = mask_path(root, "cam00", 1)
        seed = p.read_bytes()

        @settings(FUZZ, max_examples=60)
        @given(ops=st.lists(_ops.filter(lambda o: o[0] in ("flip", "cut", "delete")), min_size=1, max_size=3))
        def check(ops):
            p.write_bytes(mutate(seed, ops))
            tk = outcome(_open_and_read, root)
            if tk is not None:
                assert tk.mask(1, "cam00").shape == (48, 64)

        check()
