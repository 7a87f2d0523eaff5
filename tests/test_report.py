"""The HTML report: self-contained, every section present or explained, pictures that show what they say.

The run folder is built from a synthetic take's ground truth (the tracker's and the surface
stage's outputs have the same layout): poses fitted to the true joints, the template = the true
mesh of frame 0 with the true labels and the carved hull of frame 0, surfaces = the template
skinned by those poses.
"""

from __future__ import annotations

import base64
import json
import re
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest

from hullcap.report import (
    CONTOUR_RGB,
    EXTRA_RGB,
    MISSED_RGB,
    overlay_picture,
    write_report,
)

SECTION_IDS = ["summary", "tracking", "silhouettes", "joint-error", "overlays", "surfaces", "template", "files"]


def make_run_folder(take_dir: Path, run_dir: Path, *, surfaces: bool = True, template: bool = True) -> dict:
    """A run folder from a synthetic take's ground truth (see the module docstring)."""
    from pykdtree.kdtree import KDTree

    from hullcap.body import load_body
    from hullcap.carve import carve_frame
    from hullcap.io_utils import save_npz, write_json
    from hullcap.metrics import evaluate_run
    from hullcap.skeleton import Skeleton
    from hullcap.skinning import lbs
    from hullcap.take import open_take
    from hullcap.template import Template

    take = open_take(take_dir)
    with np.load(take_dir / "groundtruth" / "joints.npz") as z:
        names, P = [str(n) for n in z["names"]], z["positions"]
    with np.load(take_dir / "groundtruth" / "meshes.npz") as z:
        gtv, faces, labels = z["vertices"].astype(np.float64), z["faces"].astype(np.int64), z["labels"].astype(np.int64)
    sk = Skeleton.from_points(P[0])
    chi = np.zeros(42)
    chis = []
    for k in range(len(P)):
        chi = sk.fit_points(P[k], chi0=chi, robust=False)
        chis.append(chi)
    chis = np.array(chis)
    T, pts = sk.fk(chis)
    frames = np.array(take.frames[: len(P)])
    W = load_body().segment_weights()
    posed = lbs(gtv[0], W, T)
    # per-segment distance: mean distance of a segment's true vertices to the posed template's
    d = np.linalg.norm(posed - gtv, axis=2)
    seg = np.stack([d[:, labels == s].mean(1) for s in range(15)], axis=1)
    run_dir.mkdir(parents=True, exist_ok=True)
    save_npz(run_dir / "joints.npz", names=np.array(names), positions=pts)
    save_npz(run_dir / "poses.npz", chi=chis, dof_names=np.array(sk.dof_names), frames=frames)
    save_npz(run_dir / "tracking.npz", segment_distance=seg, D=seg.sum(1), frames=frames)
    if surfaces:
        save_npz(run_dir / "surfaces" / "surfaces.npz", vertices=posed, faces=faces.astype(np.int32), frames=frames)
    if template:
        hull = carve_frame(take, int(frames[0]))
        vl = labels[KDTree(gtv[0]).query(hull.centers, k=1)[1].astype(np.int64)]
        rng = np.random.default_rng(0)
        sample = np.sort(rng.choice(hull.n_voxels, size=hull.n_voxels // 50, replace=False))
        Template(vertices=gtv[0], faces=faces, vertex_labels=labels, points=P[0], voxel_ijk=hull.ijk,
                 voxel_labels=vl, sample=sample, voxel_size=hull.grid.voxel_size, grid_origin=hull.grid.origin,
                 frame=int(frames[0])).save(run_dir / "template")
    write_json(run_dir / "run.json", {"take": str(take_dir), "seed": 0, "fps": take.fps,
                                      "parameters": {"particles": 200, "layers": 10, "voxel_size": 0.01},
                                      "versions": {"hullcap": "0.1.0", "numpy": np.__version__},
                                      "seconds": {"template": 1.0, "track": 2.0}})
    evaluate_run(run_dir)
    return {"frames": frames, "posed": posed, "faces": faces, "take": take}


@pytest.fixture(scope="module")
def run_folder(shared_data, tmp_path_factory):
    from hullcap.synth import synthesize

    root = tmp_path_factory.mktemp("report")
    take_dir = root / "take"
    synthesize(shared_data / "motion/cmu/07_01.bvh", take_dir, frames=(1, 41), fps=30, rig="ring8")
    run_dir = root / "run"
    info = make_run_folder(take_dir, run_dir)
    return run_dir, take_dir, info


class _Parsed(HTMLParser):
    def __init__(self):
        super().__init__()
        self.ids, self.imgs, self.hrefs, self.notes, self._in_note = [], [], [], [], False
        self.links = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.append(a["id"])
        if tag == "img":
            self.imgs.append(a)
        for k in ("href", "src"):
            if k in a:
                self.links.append(a[k])
        if tag == "p" and a.get("class") == "note":
            self._in_note = True
            self.notes.append("")

    def handle_endtag(self, tag):
        if tag == "p":
            self._in_note = False

    def handle_data(self, data):
        if self._in_note:
            self.notes[-1] += data


def _parse(path: Path) -> tuple[str, _Parsed]:
    text = path.read_text(encoding="utf-8")
    p = _Parsed()
    p.feed(text)
    p.close()
    return text, p


def _no_external(text: str) -> bool:
    """No http(s) reference outside the base64 payloads (which may spell 'http' by chance)."""
    stripped = re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "", text)
    return "http" not in stripped.lower() and "//" not in re.sub(r"<style>.*?</style>", "", stripped, flags=re.DOTALL)


def _decode(uri: str) -> np.ndarray:
    assert uri.startswith("data:image/png;base64,")
    img = cv2.imdecode(np.frombuffer(base64.b64decode(uri.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    return img[..., ::-1]


def test_full_report_is_self_contained(run_folder):
    run_dir, _, _ = run_folder
    path = write_report(run_dir)
    assert path == run_dir / "report.html"
    text, p = _parse(path)
    for sid in SECTION_IDS:
        assert sid in p.ids
    # every section has its content: no omission notes when everything is there
    assert not [n for n in p.notes if "Omitted" in n], p.notes
    assert _no_external(text)
    assert all(u.startswith(("data:image/png;base64,", "#")) for u in p.links), p.links
    # tracking, silhouettes, joint error, 3 overlay frames, surfaces, template
    assert len(p.imgs) >= 8
    imgs = {i["alt"]: _decode(i["src"]) for i in p.imgs}
    plot = imgs["per-segment distance over frames"]
    assert plot.shape[0] > 300 and plot.shape[1] > 800 and plot.std() > 10
    # the summary shows the run record and the measured MPJPE
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert f"{metrics['mpjpe_mm']:.4g}" in text
    # the segment rotations against the true meshes, beside the joint errors
    rot = imgs["segment rotation and twist error per segment"]
    assert rot.shape[1] > 800 and rot.std() > 10
    assert f"{metrics['segment_rotation_error_deg']:.1f} deg" in text
    assert "particles" in text
    # the overlays carry the outline colour
    ov = [v for k, v in imgs.items() if k.startswith("overlay frame")]
    assert len(ov) == 3
    for im in ov:
        assert np.count_nonzero(np.all(im == CONTOUR_RGB, axis=2)) > 2000


def test_overlay_outline_lies_on_the_mask_boundary(run_folder):
    from hullcap.render import render_silhouette

    _, take_dir, info = run_folder
    take = info["take"]
    with np.load(take_dir / "groundtruth" / "meshes.npz") as z:
        v, f = z["vertices"][3].astype(np.float64), z["faces"]
    cam = take.cameras[2]
    mask = take.mask(int(info["frames"][3]), 2)
    est = render_silhouette(v, f, cam)  # the true mesh: its outline is the mask boundary
    assert np.array_equal(est, mask)
    img = overlay_picture(None, mask, est)
    red = np.all(img == CONTOUR_RGB, axis=2)
    er = cv2.erode(mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3)), borderValue=0)
    boundary = mask & ~er.astype(bool)
    assert boundary.sum() > 500
    assert red[boundary].mean() > 0.99  # the whole boundary is drawn
    assert boundary[red].mean() > 0.99  # and nothing else

    # a shifted estimate: outline on the shifted boundary, misses and extras tinted
    shifted = np.roll(est, 6, axis=1)
    img = overlay_picture(None, mask, shifted)
    red = np.all(img == CONTOUR_RGB, axis=2)
    assert red[np.roll(boundary, 6, axis=1)].mean() > 0.99
    missed = mask & ~shifted
    extra = shifted & ~mask
    inner = lambda m: cv2.erode(m.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    blue_ok = np.abs(img[inner(missed)].astype(int) - (np.array(MISSED_RGB) + 185) // 2).max() <= 1
    yellow_ok = np.abs(img[inner(extra)].astype(int) - (np.array(EXTRA_RGB) + 45) // 2).max() <= 1
    assert blue_ok and yellow_ok

    # cropped and scaled down: the outline stays on the (scaled) boundary
    ys, xs = np.nonzero(mask)
    crop = (xs.min() - 20, ys.min() - 20, xs.max() + 21, ys.max() + 21)
    tile = overlay_picture(None, mask, est, crop=crop, height=200)
    assert tile.shape[0] == 200
    red = np.all(tile == CONTOUR_RGB, axis=2)
    small = cv2.resize(mask[crop[1]:crop[3], crop[0]:crop[2]].astype(np.float32), (tile.shape[1], 200),
                       interpolation=cv2.INTER_AREA)
    edge = (small > 0.02) & (small < 0.98)
    near_edge = cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert red.sum() > 200 and near_edge[red].mean() > 0.97


def test_report_without_take_surfaces_or_template(run_folder, tmp_path):
    from hullcap.io_utils import save_npz, write_json

    run_dir, _, _ = run_folder
    bare = tmp_path / "bare"
    bare.mkdir()
    with np.load(run_dir / "joints.npz") as z:
        save_npz(bare / "joints.npz", names=z["names"], positions=z["positions"])
    write_json(bare / "run.json", {"seed": 3})
    out = write_report(bare, out=tmp_path / "elsewhere")
    assert out == tmp_path / "elsewhere" / "report.html"
    text, p = _parse(out)
    for sid in SECTION_IDS:
        assert sid in p.ids
    notes = " ".join(p.notes)
    for what in ("tracking.npz", "no take", "template/template.npz", "metrics.json"):
        assert what in notes, notes
    assert sum("Omitted" in n for n in p.notes) >= 6
    assert _no_external(text)


def test_report_with_poses_but_no_surfaces(run_folder, tmp_path):
    """Before the surface stage exists: the overlays outline the template posed by the poses."""
    import shutil

    run_dir, take_dir, _ = run_folder
    run2 = tmp_path / "run2"
    shutil.copytree(run_dir, run2, ignore=shutil.ignore_patterns("surfaces", "report.html"))
    out = write_report(run2, take=take_dir, overlay_frames=2, mismatch_frames=4, tile_height=150,
                       picture_height=200)
    text, p = _parse(out)
    assert "posed by the tracked poses" in text
    ov = [i for i in p.imgs if i["alt"].startswith("overlay frame")]
    assert len(ov) == 2 and np.all(_decode(ov[0]["src"]) == CONTOUR_RGB, axis=2).sum() > 1000
    assert re.search(r"Silhouette mismatch \(measured here on 4 of 10 frames", text)


def test_report_marks_lost_frames(run_folder, tmp_path):
    """Frames the tracker reported lost are listed in the summary, named in the tracking caption
    and drawn as red bands on the per-frame plots."""
    import shutil

    from hullcap.io_utils import save_npz

    run_dir, take_dir, _ = run_folder
    run2 = tmp_path / "lost"
    shutil.copytree(run_dir, run2, ignore=shutil.ignore_patterns("report.html"))
    with np.load(run2 / "tracking.npz") as z:
        t = {k: z[k] for k in z.files}
    n = len(t["D"])
    t["confidence"], t["lost"] = np.full(n, 0.9), np.zeros(n, bool)  # as the tracker writes them
    save_npz(run2 / "tracking.npz", **t)
    clean = write_report(run2, take=take_dir, overlay_frames=1, mismatch_frames=2, tile_height=120,
                         picture_height=150)
    text0, p0 = _parse(clean)
    assert "frames with tracking lost" in text0 and "no frame lost" in text0
    t["confidence"] = t["confidence"].copy()
    t["confidence"][[3, 4, 7]] = 0.2
    t["lost"] = t["confidence"] < 0.6
    save_npz(run2 / "tracking.npz", **t)
    text, p = _parse(write_report(run2, take=take_dir, overlay_frames=1, mismatch_frames=2, tile_height=120,
                                  picture_height=150))
    f = [int(x) for x in t["frames"]]
    assert f"3: {f[3]}–{f[4]}, {f[7]}" in text and "tracking lost (red bands) in 3 frames" in text
    # the bands: the per-segment plot gains reddish pixels
    def reddish(img):
        r, g, b = (img[..., i].astype(int) for i in range(3))
        return int(((r - g > 25) & (r - b > 25) & (g > 150)).sum())
    key = "per-segment distance over frames"
    a = next(_decode(i["src"]) for i in p0.imgs if i["alt"] == key)
    b = next(_decode(i["src"]) for i in p.imgs if i["alt"] == key)
    assert reddish(b) > reddish(a) + 2000
