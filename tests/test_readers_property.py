"""Property tests of the readers: whatever the file, the only exception is a HullcapError.

Complements ``tests/test_fuzz.py`` (byte mutations of valid calibration files, BVH clips, take.json
and masks, and take.json / cameras.json fields of any type) with the inputs it does not make:
nesting far deeper than any parser's recursion (JSON, TOML, OpenCV YAML/XML, BVH hierarchies),
whole documents replaced by random JSON trees, calibration files larger than any calibration,
every reader reached through :func:`hullcap.calibration.load_cameras`, the ``.npz`` readers
(hulls, templates, run and ground-truth joints) fed mutated, empty, pickled and ill-typed archives,
and the mask decoder fed arbitrary pixel arrays.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from conftest import SHARED_DATA
from test_fuzz import FUZZ, _json_values, _ops, _seed_files, _small_clip, _tiny_take, mutate, mutations, outcome

from hullcap.bvh import MAX_DEPTH, format_bvh, parse_bvh, read_bvh
from hullcap.calibration import MAX_CALIBRATION_BYTES, load_cameras, read_calib_toml, read_opencv_storage
from hullcap.carve import Hull
from hullcap.errors import CalibrationError, HullcapError, MotionError, TakeError
from hullcap.io_utils import load_npz, read_json
from hullcap.maskio import decode_mask
from hullcap.runfolder import load_points
from hullcap.take import Take, open_take
from hullcap.template import Template
from hullcap.volume import VoxelGrid

QUICK = settings(FUZZ, max_examples=60)

# ------------------------------------------------------------------------------------- nesting
_OPEN = {"list": ("[", "]"), "object": ('{"a": ', "}"), "mixed": ('[{"k": ', "}]")}
deep_json = st.builds(lambda kind, n: _OPEN[kind][0] * n + "1" + _OPEN[kind][1] * n,
                      st.sampled_from(list(_OPEN)), st.integers(1, 30000))


def _nested(n: int) -> object:
    """A Python value nested ``n`` lists deep (built without recursion)."""
    v: object = 1
    for _ in range(n):
        v = [v]
    return v


def test_read_json_deep_nesting_and_any_bytes(tmp_path):
    p = tmp_path / "doc.json"

    @QUICK
    @given(text=deep_json | st.text(max_size=200) | st.binary(max_size=200).map(lambda b: b.decode("latin-1")))
    def check(text):
        p.write_text(text, encoding="utf-8", errors="surrogatepass")
        doc = outcome(read_json, p, "document")
        assert doc is None or isinstance(doc, dict)

    check()
    p.write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(HullcapError, match="nested too deep"):
        read_json(p, "take.json")
    p.write_bytes(b"\xff\xfe{}")
    with pytest.raises(HullcapError, match=f"{p}: malformed JSON .not UTF-8"):
        read_json(p, "take.json")
    p.write_text("[1, 2]")
    with pytest.raises(TakeError, match="top level is a JSON array, expected a JSON object"):
        read_json(p, "take.json", error=TakeError)


def test_take_json_deeply_nested_or_any_tree(tmp_path):
    """take.json as a deep structure, or a field of it nested deep, or any JSON tree at all."""
    _tiny_take(tmp_path)
    doc = json.loads((tmp_path / "take.json").read_text())
    keys = ["frames", "fps", "cameras", "missing", "format", "version", "source"]

    @QUICK
    @given(where=st.sampled_from(keys + ["whole"]), depth=st.integers(1, 6000), tree=_json_values,
           deep=st.booleans())
    def check(where, depth, tree, deep):
        value = _nested(depth) if deep else tree
        d = value if where == "whole" else {**doc, where: value}
        try:
            text = json.dumps(d)
        except RecursionError:  # too deep for the writer: write it by hand
            text = json.dumps({**doc, where: "@"}).replace('"@"', "[" * depth + "1" + "]" * depth)
        (tmp_path / "take.json").write_text(text)
        tk = outcome(open_take, tmp_path)
        if tk is not None:
            assert isinstance(tk, Take) and tk.frames

    check()


# --------------------------------------------------------------------------------- calibration
_DEEP = {  # format's file name -> text nested n levels deep in the field a reader parses
    "cameras.json": lambda n: '{"format": "hullcap-cameras", "version": 1, "cameras": ' + "[" * n + "]" * n + "}",
    "Calib.toml": lambda n: "[cam_1]\nname = \"a\"\nmatrix = " + "[" * n + "1" + "]" * n + "\n",
    "cv.yml": lambda n: "%YAML:1.0\n---\nCameraMatrix: " + "[" * n + "1" + "]" * n + "\n",
    "cv.xml": lambda n: ('<?xml version="1.0"?>\n<opencv_storage>\n<CameraMatrix>' + "<_>" * n + "1" + "</_>" * n
                         + "</CameraMatrix>\n</opencv_storage>\n"),
    "intri.yml": lambda n: "%YAML:1.0\n---\nnames: " + "[" * n + '"a"' + "]" * n + "\n",
    "P.xml": lambda n: "<camera>" + "<a>" * n + "1 " * 12 + "</a>" * n + "</camera>\n",
    "cam.toml": lambda n: "a = " + "{b = " * n + "1" + "}" * n + "\n",
    "Calib.qca.txt": lambda n: "<calibration><cameras>" + "<camera>" * n + "</camera>" * n + "</cameras></calibration>\n",
}


@pytest.mark.parametrize("name", list(_DEEP))
def test_calibration_deep_nesting(name, tmp_path):
    """Every calibration format, through load_cameras, nested up to far past Python's recursion."""
    _seed_files(tmp_path)

    @settings(FUZZ, max_examples=25)
    @given(n=st.one_of(st.integers(1, 200), st.integers(900, 3000), st.just(100000)))
    def check(n):
        p = tmp_path / name
        p.write_text(_DEEP[name](n))
        kw = {"width": 64, "height": 48} if name == "P.xml" else {}
        assert outcome(load_cameras, p, **kw) is None  # none of these is a calibration

    check()


QCA_SAMPLE = SHARED_DATA / "calibration-samples/pose2sim_session_2024/Calib.qca.txt"


def _seed_qca(tmp_path: Path) -> bytes:
    """A Qualisys export beside the other seeds (the shared sample; skipped where it is absent)."""
    if not QCA_SAMPLE.is_file():
        pytest.skip("calibration samples not present")
    raw = QCA_SAMPLE.read_bytes()
    (tmp_path / "Calib.qca.txt").write_bytes(raw)
    return raw


@pytest.mark.parametrize("name", ["cameras.json", "Calib.toml", "cv.yml", "cv.xml", "P.xml", "Calib.qca.txt"])
def test_calibration_file_too_large(name, tmp_path):
    """A file over the size limit is refused before parsing (a sparse file: no disk is spent)."""
    _seed_files(tmp_path)
    if name == "Calib.qca.txt":
        _seed_qca(tmp_path)
    p = tmp_path / name
    with open(p, "r+b") as fh:
        fh.truncate(MAX_CALIBRATION_BYTES + 1)
    with pytest.raises(CalibrationError, match="too large for a calibration file"):
        load_cameras(p, **({"width": 64, "height": 48} if name == "P.xml" else {}))


def test_every_format_through_load_cameras_mutated(tmp_path):
    """The mutation fuzzer of test_fuzz, through format detection and load_cameras (a mutation
    may make a file look like another format)."""
    seeds = _seed_files(tmp_path)
    seeds["Calib.qca.txt"] = _seed_qca(tmp_path)
    seeds["camera_array.toml"] = (SHARED_DATA / "calibration-samples/caliscope"
                                  / "tests_sessions_4_cam_recording_camera_array.toml").read_bytes()
    seeds["P.txt"] = b"# KITTI-style\nP0: 500 0 320 0 0 500 240 0 0 0 1 0\nP1: 500 0 320 -500 0 500 240 0 0 0 1 0.5\n"
    names = ["cameras.json", "Calib.toml", "cv.xml", "cv.yml", "P.xml", "Calib.qca.txt", "camera_array.toml", "P.txt"]

    @QUICK
    @given(name=st.sampled_from(names), ops=mutations)
    def check(name, ops):
        p = tmp_path / "one" / name
        p.parent.mkdir(exist_ok=True)
        p.write_bytes(mutate(seeds[name], ops))
        kw = {"image_size": (644, 486)} if name in ("P.xml", "P.txt") else {}
        cams = outcome(load_cameras, p, **kw)
        if cams is not None:
            assert all(np.all(np.isfinite(c.P)) for c in cams)

    check()


def test_opencv_and_toml_values_of_any_type(tmp_path):
    """Every node of an OpenCV file and every key of a Calib.toml given a random value."""
    _seed_files(tmp_path)
    import tomli_w

    toml_doc = {"cam_1": {"name": "a", "size": [64.0, 48.0], "matrix": [[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]],
                          "distortions": [0.0] * 4, "rotation": [0.0, 0.0, 0.0], "translation": [0.0, 0.0, 3.0],
                          "fisheye": False}}
    toml_values = st.recursive(st.one_of(st.booleans(), st.integers(-(2**63), 2**63 - 1),
                                         st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=5)),
                               lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(min_size=1, max_size=3),
                                                                                           inner, max_size=3),
                               max_leaves=10)
    yml = (tmp_path / "cv.yml").read_text()

    @QUICK
    @given(key=st.sampled_from(list(toml_doc["cam_1"])), value=toml_values,
           node=st.sampled_from(["CameraMatrix", "DistortionCoeffs", "Rotation", "Translation", "ImageSize"]),
           yaml_value=st.sampled_from(["[]", "[1, 2]", "\"text\"", "{a: 1}", "1e400", ".nan", "[[1]]",
                                       "!!opencv-matrix {rows: 3, cols: 3, dt: d, data: [1]}", "~"]))
    def check(key, value, node, yaml_value):
        doc = {"cam_1": {**toml_doc["cam_1"], key: value}}
        (tmp_path / "Calib.toml").write_text(tomli_w.dumps(doc))
        outcome(read_calib_toml, tmp_path / "Calib.toml")
        lines = [ln if not ln.startswith(node + ":") else f"{node}: {yaml_value}" for ln in yml.splitlines()]
        # an opencv-matrix node spans several lines: keep only its first, now replaced
        text = "\n".join(lines)
        (tmp_path / "cv2.yml").write_text(text + "\n")
        outcome(read_opencv_storage, tmp_path / "cv2.yml")

    check()


# ----------------------------------------------------------------------------------------- BVH
def _chain(depth: int, fanout: int = 1) -> str:
    """A BVH hierarchy ``depth`` levels deep (a chain; ``fanout`` children at the root), 1 frame."""
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 3 Xrotation Yrotation Zrotation"]
    for i in range(1, depth):
        lines += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 3 Xrotation Yrotation Zrotation"]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * depth
    for k in range(1, fanout):
        lines.insert(-1, f"JOINT f{k}\n{{\nOFFSET 1 0 0\nEnd Site\n{{\nOFFSET 1 0 0\n}}\n}}")
    return "\n".join(lines) + f"\nMOTION\nFrames: 1\nFrame Time: 0.04\n{' '.join(['0'] * 3 * depth)}\n"


def test_bvh_5000_levels_is_refused_naming_the_limit(tmp_path):
    p = tmp_path / "deep.bvh"
    p.write_text(_chain(5000))
    with pytest.raises(MotionError, match=rf"{p}:\d+: joint 'j{MAX_DEPTH}' is nested {MAX_DEPTH + 1} levels deep; "
                                          rf"a hierarchy may have at most {MAX_DEPTH}"):
        read_bvh(p)
    m = parse_bvh(_chain(MAX_DEPTH))  # the limit itself reads, and writes back
    assert m.n_joints == MAX_DEPTH and parse_bvh(format_bvh(m)).equals(m)


def test_bvh_random_hierarchies(tmp_path):
    """Hierarchies of any depth and fan-out, mutated or not: a Motion that round-trips, or a MotionError."""
    p = tmp_path / "clip.bvh"

    @QUICK
    @given(depth=st.integers(1, 400) | st.integers(3000, 8000), fanout=st.integers(1, 4),
           ops=st.lists(_ops, max_size=2))
    def check(depth, fanout, ops):
        p.write_bytes(mutate(_chain(depth, fanout).encode(), ops))
        m = outcome(read_bvh, p)
        if m is not None:
            assert m.n_joints <= MAX_DEPTH + fanout + 1
            back = outcome(parse_bvh, format_bvh(m))
            assert back is None or back.n_joints == m.n_joints

    check()
    p.write_bytes(_small_clip())
    assert read_bvh(p).n_frames == 3


# ----------------------------------------------------------------------------------------- npz
def _npz_bytes(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def _seed_npz(d: Path) -> dict[str, tuple[bytes, object]]:
    """name -> (a valid file's bytes, the reader of that path)."""
    hull = Hull(VoxelGrid(np.zeros(3), 0.02, (4, 5, 6)), np.argwhere(np.ones((2, 2, 2), bool)), {"frame": 3})
    hull.save_npz(d / "hull.npz")
    tpl = Template(vertices=np.zeros((3, 3)), faces=np.array([[0, 1, 2]]), vertex_labels=np.zeros(3),
                   points=np.zeros((20, 3)), voxel_ijk=np.zeros((2, 3)), voxel_labels=np.zeros(2),
                   sample=np.array([0, 1]), voxel_size=0.02, grid_origin=np.zeros(3))
    tpl.save(d / "tpl")
    (d / "joints.npz").write_bytes(_npz_bytes(names=np.array(["a", "b"]), positions=np.zeros((3, 2, 3))))
    (d / "any.npz").write_bytes((d / "joints.npz").read_bytes())
    take = d / "take"
    _tiny_take(take)
    (take / "groundtruth").mkdir()
    (take / "groundtruth" / "joints.npz").write_bytes((d / "joints.npz").read_bytes())
    tk = open_take(take)
    return {
        "hull.npz": ((d / "hull.npz").read_bytes(), Hull.load_npz),
        "tpl/template.npz": ((d / "tpl" / "template.npz").read_bytes(), lambda p: Template.load(p.parent)),
        "joints.npz": ((d / "joints.npz").read_bytes(), load_points),
        "take/groundtruth/joints.npz": ((d / "joints.npz").read_bytes(), lambda p: tk.groundtruth_joints()),
        "any.npz": ((d / "joints.npz").read_bytes(), lambda p: load_npz(p, "file", ["names"], numeric=["positions"])),
    }


def _mutate_npz(raw: bytes, edit: str, data) -> bytes:
    """Break an archive one way: empty, cut, bytes changed, a member replaced by another array."""
    if edit == "empty":
        return b""
    if edit in ("bytes", "cut"):
        return mutate(raw, data)
    with zipfile.ZipFile(io.BytesIO(raw)) as z:
        members = {n: np.load(io.BytesIO(z.read(n)), allow_pickle=False) for n in z.namelist()}
    names = sorted(members)
    key, value = data
    name = names[key % len(names)]
    if edit == "drop":
        members.pop(name)
    else:
        members[name] = value
    return _npz_bytes(**{n[:-4]: v for n, v in members.items()})


_arrays = st.one_of(
    st.sampled_from([np.array([{}], dtype=object), np.array("text"), np.array([]), np.zeros((0, 3)),
                     np.array([np.nan, np.inf]), np.zeros((2, 2, 2, 2)), np.array(True), np.array(2**62),
                     np.array(["x", "y"]), np.array([b"\xff"]), np.zeros(5, np.complex64), np.array(-1)]),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=6).map(np.array),
)
_npz_edits = st.one_of(
    st.tuples(st.just("empty"), st.none()),
    st.tuples(st.just("cut"), st.lists(st.tuples(st.just("cut"), st.floats(0.0, 1.0)), min_size=1, max_size=1)),
    st.tuples(st.just("bytes"), st.lists(_ops.filter(lambda o: o[0] in ("flip", "delete", "insert")),
                                         min_size=1, max_size=4)),
    st.tuples(st.just("drop"), st.tuples(st.integers(0, 20), st.none())),
    st.tuples(st.just("replace"), st.tuples(st.integers(0, 20), _arrays)),
)


def test_npz_readers_fail_only_with_hullcap_errors(tmp_path):
    seeds = _seed_npz(tmp_path)
    for name, (raw, reader) in seeds.items():
        assert reader(tmp_path / name) is not None  # the valid file reads

    @settings(FUZZ, max_examples=200)
    @given(name=st.sampled_from(list(seeds)), edit=_npz_edits)
    def check(name, edit):
        raw, reader = seeds[name]
        p = tmp_path / name
        p.write_bytes(_mutate_npz(raw, *edit))
        try:
            outcome(reader, p)
        finally:
            p.write_bytes(raw)

    check()


def test_npz_loader_messages(tmp_path):
    p = tmp_path / "joints.npz"
    p.write_bytes(b"")
    with pytest.raises(HullcapError, match=f"{p}: empty file .0 bytes., not a joints file"):
        load_points(p)
    np.savez(p, names=np.array([{}], dtype=object), positions=np.zeros((1, 1, 3)))
    with pytest.raises(HullcapError, match="array 'names' of the joints file cannot be read"):
        load_points(p)
    np.savez(p, positions=np.zeros((1, 1, 3)))
    with pytest.raises(HullcapError, match="no array 'names' .it holds positions"):
        load_points(p)
    np.save(tmp_path / "a.npy", np.zeros(3))
    with pytest.raises(HullcapError, match="a single .npy array"):
        load_npz(tmp_path / "a.npy", "joints file")
    with pytest.raises(HullcapError, match="joints file is missing"):
        load_points(tmp_path / "nowhere.npz")


# ---------------------------------------------------------------------------------------- masks
_pixels = st.builds(
    lambda dtype, ch, h, w, levels, seed: _image(dtype, ch, h, w, levels, seed),
    st.sampled_from([np.uint8, np.uint16, np.int32, np.float32, np.float64, np.bool_, np.int8]),
    st.sampled_from([0, 1, 2, 3, 4, 5]), st.integers(1, 40), st.integers(1, 40),
    st.lists(st.integers(0, 65535), min_size=1, max_size=5), st.integers(0, 2**16))


def _image(dtype, ch, h, w, levels, seed):
    rng = np.random.default_rng(seed)
    shape = (h, w) if ch == 0 else (h, w, ch)
    vals = np.array(levels) % (int(np.iinfo(dtype).max) + 1 if np.issubdtype(dtype, np.integer) else 2)
    return rng.choice(vals, size=shape).astype(dtype)


@QUICK
@given(img=_pixels)
def test_mask_decoder_takes_any_pixels(img):
    m = outcome(decode_mask, img, "m.png")
    if m is not None:
        assert m.dtype == np.bool_ and m.shape == img.shape[:2]


def test_mask_files_of_any_encoding_through_the_take(tmp_path):
    """A take's mask replaced by any image OpenCV can write: the frame reads, or a TakeError names it."""
    _tiny_take(tmp_path)
    p = tmp_path / "masks" / "cam00" / "000001.png"

    @QUICK
    @given(dtype=st.sampled_from([np.uint8, np.uint16]), ch=st.sampled_from([0, 1, 3, 4]),
           levels=st.lists(st.integers(0, 65535), min_size=1, max_size=4), seed=st.integers(0, 99))
    def check(dtype, ch, levels, seed):
        assert cv2.imwrite(str(p), _image(dtype, ch, 48, 64, levels, seed))
        tk = open_take(tmp_path)
        m = outcome(tk.mask, 1, "cam00")
        if m is not None:
            assert m.shape == (48, 64)

    check()
