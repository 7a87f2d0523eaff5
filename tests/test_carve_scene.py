"""The scene around the subject (hullcap.carve.scene): the capture volume, the floor, one subject
and static scenery, measured against the true voxels of a box added to a synthetic walk."""

import json

import numpy as np
import pytest

from hullcap.carve import (
    SCENE_DEFAULTS,
    CarveOptions,
    carve_frame,
    check_volume,
    static_scene,
)
from hullcap.carve.scene import lattice
from hullcap.errors import HullcapError, HullcapWarning
from hullcap.synth import synthesize
from hullcap.take import open_take

VS = 0.01
OPTS = CarveOptions(voxel_size=VS, tolerance_px=1.0, **SCENE_DEFAULTS)  # as the take-level callers carve


@pytest.fixture(scope="module")
def walk(tmp_path_factory, shared_data):
    out = tmp_path_factory.mktemp("scene") / "walk"
    # 1 s of the 07_01 walk at 15 frames/s: the walker crosses about 1.3 m
    synthesize(shared_data / "motion/cmu/07_01.bvh", out, frames=(1, 121), fps=15, rig="ring8", seed=0)
    return out


def _box_points(box: np.ndarray, step: float = 0.004) -> np.ndarray:
    """Points on the surface of an axis-aligned box (2, 3), ``step`` metres apart."""
    axes = [np.arange(box[0, a], box[1, a] + 1e-9, step) for a in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    on = np.any(np.isclose(g, box[0]) | np.isclose(g, box[1]), axis=1)
    return g[on]


_OUTLINES: dict = {}


def _paint_box(mask: np.ndarray, cam, box: np.ndarray) -> np.ndarray:
    """``mask`` with the box's silhouette in ``cam`` added (the convex hull of its surface points)."""
    import cv2

    key = (box.tobytes(), cam.name)
    if key not in _OUTLINES:
        _OUTLINES[key] = cv2.convexHull(np.round(cam.project(_box_points(box))).astype(np.int32))
    hull = _OUTLINES[key]
    out = mask.astype(np.uint8).copy()
    cv2.fillConvexPoly(out, hull, 1)
    return out.astype(bool)


def _edited(src, edit):
    """Take ``src`` opened anew, its masks of (camera index, camera, frame) ``edit(...)`` of the files'."""
    tk = open_take(src)
    read = tk.masks
    tk.masks = lambda f: [edit(i, cam, f, m) for i, (cam, m) in enumerate(zip(tk.cameras, read(f)))]
    return tk


def _chair_box(take, half: float = 0.2, height: float = 0.45, offset: float = 0.6) -> np.ndarray:
    """A box (chair-sized by default) on the floor ``offset`` metres beside the middle of the walker's path."""
    from hullcap.runfolder import load_points

    _, pts = load_points(take.root / "groundtruth/joints.npz")
    path = pts[:, 0, :2]
    mid, d = path.mean(0), path[-1] - path[0]
    side = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    c = mid + offset * side
    return np.array([[c[0] - half, c[1] - half, 0.0], [c[0] + half, c[1] + half, height]])


def _world(h) -> set:
    return set(map(tuple, h.ijk + lattice(h.grid)))


def _box_voxels(box: np.ndarray, vs: float = VS) -> set:
    lo = np.ceil(box[0] / vs - 0.5).astype(int)
    hi = np.floor(box[1] / vs - 0.5).astype(int)
    g = np.stack(np.meshgrid(*[np.arange(lo[a], hi[a] + 1) for a in range(3)], indexing="ij"), -1).reshape(-1, 3)
    return set(map(tuple, g))


def test_a_static_box_beside_a_walker_is_found_and_removed(walk, tmp_path):
    tk = open_take(walk)
    box = _chair_box(tk)
    boxed = _edited(walk, lambda i, cam, f, m: _paint_box(m, cam, box))
    scene = static_scene(boxed, boxed.frames, OPTS.replace(static_frames=8))
    found, true = set(map(tuple, scene.world)), _box_voxels(box)
    iou = len(found & true) / len(found | true)
    assert iou >= 0.8, f"IoU of the removed voxels with the box's {iou:.3f}"
    assert sum(c["removed"] for c in scene.components) == 1
    for f in boxed.frames[::4]:
        body = _world(carve_frame(tk, f, options=OPTS))
        clean = _world(carve_frame(boxed, f, options=OPTS, remove=scene))
        recall = len(body & clean) / len(body)
        assert recall >= 0.99, f"frame {f}: body voxel recall {recall:.4f}"
        assert len(clean & true) == 0, f"frame {f}: {len(clean & true)} box voxels left"
        # what the box's pixels hide of the body in some views stays (a fatter body), nothing apart from it
        extra = np.array(sorted(clean - body))
        if len(extra):
            from scipy.spatial import cKDTree

            gap = cKDTree(np.array(sorted(body))).query(extra)[0]
            assert gap.max() <= 12, f"frame {f}: a kept voxel {gap.max():.0f} voxels from the body"
    # and the removed region is saved by hullcap carve
    from hullcap.carve import StaticScene, carve_take

    carve_take(boxed, tmp_path / "hulls", frames="0:15:7", options=OPTS)
    again = StaticScene.load_npz(tmp_path / "hulls/scene.npz")
    assert len(set(map(tuple, again.world)) ^ found) < 0.05 * len(found)  # from 3 frames, the box again


def test_scenery_larger_than_the_subject_leaves_the_subject_kept(walk):
    """A wardrobe larger than the walker: its removal, then the component the silhouettes support
    outside its projection (not the largest: the ghosts its cones leave can outgrow the subject)."""
    tk = open_take(walk)
    O2 = OPTS.replace(voxel_size=0.02)  # 2 cm: the wardrobe's hull is large
    box = _chair_box(tk, half=0.3, height=1.2, offset=0.9)
    boxed = _edited(walk, lambda i, cam, f, m: _paint_box(m, cam, box))
    body = _world(carve_frame(tk, 0, options=O2))
    assert carve_frame(boxed, 0, options=O2.replace(single_subject=False)).n_voxels > 2 * len(body)
    scene = static_scene(boxed, [0, 7, 14], O2)
    found, true = set(map(tuple, scene.world)), _box_voxels(box, 0.02)
    assert len(found & true) / len(found | true) >= 0.8
    for f in (0, 14):
        got = _world(carve_frame(boxed, f, options=O2, remove=scene))
        body = _world(carve_frame(tk, f, options=O2))
        assert len(body & got) >= 0.99 * len(body), f"frame {f}: the subject lost"
        assert not got & true


def test_a_still_body_loses_nothing(walk, tmp_path):
    tk = open_take(walk)
    first = tk.masks(tk.frames[0])
    still = _edited(walk, lambda i, cam, f, m: first[i])
    assert static_scene(still, still.frames, OPTS.replace(static_frames=6)).n_voxels == 0
    # nor beside a box: nothing moves apart from it, so neither is taken for scenery
    box = _chair_box(tk)
    both = _edited(walk, lambda i, cam, f, m: _paint_box(first[i], cam, box))
    assert static_scene(both, both.frames, OPTS.replace(static_frames=6)).n_voxels == 0


def test_a_walker_who_stands_still_for_a_while_loses_nothing(walk, tmp_path):
    tk = open_take(walk)
    F = len(tk.frames)
    # frames 0..F/2 repeat the first one (standing), then the walk goes on
    first = tk.masks(tk.frames[0])
    held = _edited(walk, lambda i, cam, f, m: first[i] if f < tk.frames[F // 2] else m)
    assert static_scene(held, held.frames, OPTS).n_voxels == 0


def test_a_second_person_in_two_views_is_dropped_and_named(walk, tmp_path):
    tk = open_take(walk)
    f = tk.frames[3]
    lo, hi = carve_frame(tk, f, options=OPTS).bounds()
    # a person-sized box 1 m away, in the masks of 2 views only
    stranger = np.array([[lo[0] - 0.4, hi[1] + 1.0, 0.0], [lo[0], hi[1] + 1.4, 1.7]])

    def edit(i, cam, fr, m):
        return _paint_box(m, cam, stranger) if i in (1, 5) else m

    two = _edited(walk, edit)
    alone = _world(carve_frame(tk, f, options=OPTS))
    with pytest.warns(HullcapWarning, match=r"camera\(s\) 'cam01' \(\d+ %\), 'cam05' \(\d+ %\) unexplained"):
        hull = carve_frame(two, f, options=OPTS)
    got = _world(hull)
    assert len(got ^ alone) <= 0.005 * len(alone), f"{len(got - alone)} extra, {len(alone - got)} lost"
    assert set(hull.info["unexplained"]) == {c.name for c in tk.cameras}
    assert {k for k, v in hull.info["unexplained"].items() if v > 0.1} == {"cam01", "cam05"}


def test_a_second_person_every_camera_sees_is_dropped(walk, tmp_path):
    tk = open_take(walk)
    f = tk.frames[3]
    h0 = carve_frame(tk, f, options=OPTS)
    lo, hi = h0.bounds()
    # a smaller person (the subject is the largest component) 0.8 m away, seen by every camera
    far = np.array([[hi[0] + 0.8, lo[1], 0.0], [hi[0] + 0.95, lo[1] + 0.2, 1.0]])
    other = _edited(walk, lambda i, cam, fr, m: _paint_box(m, cam, far))
    hull = carve_frame(other, f, options=OPTS)
    assert hull.info["scene"]["other_subjects_dropped"]["components"] >= 1
    # where its pixels overlap the subject's in some views, the subject is a little fatter
    got, alone = _world(hull), _world(h0)
    assert alone <= got and len(got - alone) <= 0.01 * len(alone)
    assert np.all(hull.bounds()[1] <= h0.bounds()[1] + 0.02)
    both = carve_frame(other, f, options=OPTS.replace(single_subject=False))
    assert both.n_voxels > h0.n_voxels + 0.9 * len(_box_voxels(far))


def test_floor_and_volume(walk):
    tk = open_take(walk)
    f = tk.frames[0]
    h = carve_frame(tk, f, options=OPTS.replace(floor=False))
    assert _world(carve_frame(tk, f, options=OPTS)) == _world(h)  # the body stands on z = 0
    lo, hi = h.bounds()
    # a floor 0.3 m up (a floor margin cannot be negative: the volume does it) drops the lower legs
    cut = carve_frame(tk, f, options=OPTS.replace(volume=(*(lo - 0.1)[:2], 0.3, *(hi + 0.1))))
    z = cut.centers[:, 2]
    assert z.min() >= 0.3 and 0 < len(z) < h.n_voxels
    assert _world(cut) == set(map(tuple, (h.ijk + lattice(h.grid))[h.centers[:, 2] >= 0.3]))
    # a volume that holds the whole body changes nothing
    same = carve_frame(tk, f, options=OPTS.replace(volume=(*(lo - 0.2), *(hi + 0.2))))
    assert _world(same) == _world(h)


@pytest.mark.parametrize("bad, msg", [((0, 0, 0, 1, 1), "six"), ((0, 0, 0, 1, -1, 2), "y0 = 0 >= y1 = -1"),
                                      ((0, 0, 0, 1, 1, float("nan")), "finite"), ("a", "six")])
def test_bad_volumes(bad, msg):
    with pytest.raises(HullcapError, match=msg):
        check_volume(bad)


def test_volume_on_the_command_line(walk, tmp_path, capsys):
    from hullcap.cli import main

    for bad, msg in (("0,0,0,1,1", "six finite numbers"), ("1,0,0,0,1,2", "x0 = 1 >= x1 = 0"), ("a", "six numbers")):
        with pytest.raises(SystemExit) as exc:
            main(["carve", str(walk), "--out", str(tmp_path / "h"), "--frames", "0:1", "--volume", bad])
        assert exc.value.code == 2 and msg in capsys.readouterr().err
    assert main(["carve", str(walk), "--out", str(tmp_path / "far"), "--frames", "0:1", "--volume", "3,3,0,4,4,2"]) == 2
    assert "the capture volume [3.0, 3.0, 0.0, 4.0, 4.0, 2.0] m (--volume, [carve] volume) holds no part" in \
        capsys.readouterr().err
    assert main(["carve", str(walk), "--out", str(tmp_path / "cut"), "--frames", "0:1",
                 "--volume=-1,-1,0,1,1,1"]) == 0
    err = capsys.readouterr().err
    assert "edge of the carving volume at z = 1.00 m: the subject" in err and "z = 0.00" not in err  # not the floor
    cfg = tmp_path / "c.toml"
    cfg.write_text("[carve]\nvolume = [0, 0, 2, 1, 1, 1]\n")
    assert main(["carve", str(walk), "--out", str(tmp_path / "h"), "--config", str(cfg)]) == 2
    assert "z0 = 2 >= z1 = 1" in capsys.readouterr().err
    info = json.loads(json.dumps(check_volume([0, 0, 0, 1, 1, 1])))
    assert info == [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]


def test_a_tracked_run_removes_the_box_before_the_template_and_reports_it(walk, tmp_path):
    from dataclasses import replace

    from hullcap.report import write_report
    from hullcap.template import Template
    from hullcap.track.apf import APFConfig
    from hullcap.track.options import TrackOptions
    from hullcap.track.run import track_take

    tk = open_take(walk)
    box = _chair_box(tk)
    boxed = _edited(walk, lambda i, cam, f, m: _paint_box(m, cam, box))
    out = tmp_path / "run"
    track_take(boxed, out, frames=[0, 14], init_joints="truth", config=APFConfig(n_particles=12, n_layers=2),
               options=replace(TrackOptions(), backward=False), progress=False)
    tpl = Template.load(out / "template")
    inside = np.all((tpl.voxel_centers >= box[0]) & (tpl.voxel_centers <= box[1]), axis=1)
    assert not inside.any(), f"{inside.sum()} template voxels in the box"
    body = _world(carve_frame(tk, 0, options=OPTS))
    got = set(map(tuple, np.rint(tpl.voxel_centers / VS - 0.5).astype(np.int64)))
    assert len(body & got) >= 0.99 * len(body)
    assert (out / "scene.npz").is_file()
    assert json.loads((out / "run.json").read_text())["params"]["static_scene"]
    text = write_report(out, boxed).read_text()
    sec = text[text.index('<section id="scene"'):]
    assert "Static scenery removed from every frame" in sec[:sec.index("</section>")]
