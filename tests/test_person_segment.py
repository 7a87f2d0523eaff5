"""Colour frames of the synthetic studio and person masks without a plate (hullcap.segment)."""

from __future__ import annotations

import sys

import cv2
import numpy as np
import pytest

from hullcap.errors import HullcapError
from hullcap.segment import (
    SegmenterUnavailable,
    person_masks,
    plate_masks_of,
    segmenter_available,
)
from hullcap.segment.temporal import temporal_plate
from hullcap.synth import synthesize
from hullcap.take import open_take


def _iou(a, b):
    return np.count_nonzero(a & b) / max(1, np.count_nonzero(a | b))


@pytest.fixture(scope="module")
def colour_take(tmp_path_factory, shared_data):
    """A 2-s walk (20 frames at 10 fps) in ring4 over the Utrecht camera-1 plate, with colour frames."""
    out = tmp_path_factory.mktemp("colour") / "take"
    synthesize(shared_data / "motion" / "cmu" / "07_01.bvh", out, frames=(1, 241), fps=10.0, rig="ring4",
               images=True, background=shared_data / "real" / "utrecht-4cam" / "cam1" / "background.avi", seed=1)
    return open_take(out)


def _frames(take, cam):
    return [take.image(f, cam)[:, :, ::-1].copy() for f in take.frames]


def test_colour_frames_differ_from_the_plate_exactly_on_the_mask(colour_take):
    take = colour_take
    for cam in take.camera_names:
        plate = cv2.imread(str(take.groundtruth_dir / "plates" / f"{cam}.png"))
        assert plate.shape == (take.camera(cam).height, take.camera(cam).width, 3)
        for f in take.frames[::5]:
            img, mask = take.image(f, cam), take.mask(f, cam)
            changed = np.any(img != plate, axis=2)
            assert mask.sum() > 1000
            assert np.array_equal(changed, mask), (cam, f)


def test_colour_frames_leave_the_masks_as_they_were(colour_take, tmp_path, shared_data):
    out = tmp_path / "plain"
    synthesize(shared_data / "motion" / "cmu" / "07_01.bvh", out, frames=(1, 241), fps=10.0, rig="ring4", seed=1)
    plain = open_take(out)
    assert not (out / "images").exists()
    assert plain.frames == colour_take.frames
    for cam in plain.camera_names:
        for f in plain.frames[::4]:
            assert np.array_equal(plain.mask(f, cam), colour_take.mask(f, cam))


def test_background_without_images_is_refused(tmp_path, shared_data):
    with pytest.raises(HullcapError, match="--images"):
        synthesize(shared_data / "motion" / "cmu" / "07_01.bvh", tmp_path / "t", frames=(1, 9), rig="ring4",
                   background=shared_data / "real" / "utrecht-4cam" / "cam1" / "background.avi")


def test_masked_temporal_median_is_the_median_of_the_kept_samples():
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(9, 5, 6, 3), dtype=np.uint8)
    exclude = rng.random((9, 5, 6)) < 0.5
    exclude[:, 0, 0] = True  # no sample at all
    plate, reliable = temporal_plate(frames, exclude)
    for y in range(5):
        for x in range(6):
            keep = ~exclude[:, y, x]
            assert reliable[y, x] == (keep.sum() >= 3)
            if reliable[y, x]:
                want = np.round(np.median(frames[keep, y, x].astype(float), axis=0))
                assert np.array_equal(plate[y, x], want), (y, x)


def test_plate_method_segments_a_walk_without_the_extra(colour_take):
    """The plate estimated from the take itself, in the two views the walk crosses (cam01 and
    cam03 look along it, where the walker covers the same pixels most of the time)."""
    ious = []
    for cam in ("cam00", "cam02"):
        masks = list(plate_masks_of(iter(_frames(colour_take, cam))))
        ious += [_iou(m, colour_take.mask(f, cam)) for m, f in zip(masks, colour_take.frames)]
    assert np.mean(ious) >= 0.95 and np.min(ious) >= 0.8


def test_learned_segmenter_on_composited_frames(colour_take):
    ok, msg = segmenter_available()
    if not ok:
        pytest.skip(msg)
    ious = []
    for cam in colour_take.camera_names:
        masks = list(person_masks(_frames(colour_take, cam)))
        assert len(masks) == len(colour_take.frames)
        ious += [_iou(m, colour_take.mask(f, cam)) for m, f in zip(masks, colour_take.frames)]
    assert np.mean(ious) >= 0.92 and np.min(ious) >= 0.8


def test_missing_runtime_is_reported_with_the_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "ai_edge_litert", None)
    monkeypatch.setitem(sys.modules, "ai_edge_litert.interpreter", None)
    ok, msg = segmenter_available()
    assert not ok and "hullcap[video]" in msg
    with pytest.raises(SegmenterUnavailable, match=r"hullcap\[video\]"):
        next(person_masks([np.zeros((8, 8, 3), np.uint8)]))


def test_bad_frames_name_the_frame():
    good = np.zeros((20, 30, 3), np.uint8)
    with pytest.raises(HullcapError, match="frame 1 must be"):
        list(plate_masks_of([good, good[:, :, 0]]))
    with pytest.raises(HullcapError, match="frame 2 is 20x30"):
        list(plate_masks_of([good, good, np.zeros((30, 20, 3), np.uint8)]))
