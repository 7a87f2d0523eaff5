"""Background subtraction: the colour/shadow model on synthetic scenes, the numba kernel against its
numpy reference, plates, noise-driven thresholds, alignment and mask cleanup."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from hullcap.bgsub import (
    BackgroundModel,
    BgSubParams,
    background_model,
    classify,
    classify_reference,
    clean_mask,
    distortions,
    estimate_noise,
    estimate_shift,
    floor_shadow_region,
    median_background,
    shift_image,
    subtract,
)
from hullcap.cameras import Camera
from hullcap.errors import HullcapError

H, W = 240, 320


def textured_plate(rng: np.random.Generator, h: int = H, w: int = W) -> np.ndarray:
    """A smooth colourful texture with some sharp edges (a room is not a flat colour)."""
    base = np.stack([ndimage.gaussian_filter(rng.normal(0, 1, (h, w)), 6) for _ in range(3)], axis=-1)
    base = 120 + 60 * base / np.abs(base).max()
    yy, xx = np.mgrid[:h, :w]
    base[..., 1] += 40 * (xx / w)  # a gradient
    tiles = (xx // 40 + yy // 40) % 2 == 0  # coloured tiles: edges a shadow keeps and a nudge breaks
    base[tiles, 0] += 40
    base[tiles, 2] -= 30
    return np.clip(base, 0, 255).astype(np.uint8)


def ellipse(h, w, cx, cy, ax, ay) -> np.ndarray:
    yy, xx = np.mgrid[:h, :w]
    return ((xx - cx) / ax) ** 2 + ((yy - cy) / ay) ** 2 <= 1.0


def noisy(img: np.ndarray, rng: np.random.Generator, sigma: float) -> np.ndarray:
    return np.clip(np.rint(img + rng.normal(0, sigma, img.shape)), 0, 255).astype(np.uint8)


def scene(rng, *, shadow_gain=0.55, shape_colour=(40, 60, 200), noise=2.0):
    """plate, image, shape mask, shadow mask: a coloured ellipse casting a darker copy of the floor."""
    plate = textured_plate(rng)
    shape = ellipse(H, W, 140, 110, 45, 70)
    shadow = ellipse(H, W, 205, 190, 70, 28) & ~shape
    img = plate.astype(np.float64)
    img[shadow] *= shadow_gain
    img[shape] = shape_colour + rng.normal(0, 8, (shape.sum(), 3))  # a textured garment
    return plate, noisy(img, rng, noise), shape, shadow


def iou(a, b):
    return np.count_nonzero(a & b) / np.count_nonzero(a | b)


# ---------------------------------------------------------------------------- the colour model

@pytest.mark.parametrize("gain", [0.45, 0.6, 0.8])
def test_shape_found_and_cast_shadow_rejected(gain):
    rng = np.random.default_rng(1)
    plate, img, shape, shadow = scene(rng, shadow_gain=gain)
    m = subtract(img, plate)
    assert iou(m, shape) > 0.95
    assert np.count_nonzero(m & shadow) / np.count_nonzero(shadow) < 0.05
    # a plain difference would have taken the shadow: the shadow test is what rejects it
    D = distortions(img, plate)[0]
    assert np.mean(D[shadow] > BgSubParams().default_threshold) > 0.9


def test_dark_garment_of_the_background_hue_is_foreground():
    """Darker than shadow_min_brightness is never a shadow, whatever the hue."""
    rng = np.random.default_rng(2)
    plate = textured_plate(rng)
    shape = ellipse(H, W, 160, 120, 50, 60)
    img = plate.astype(np.float64)
    img[shape] *= 0.25
    m = subtract(noisy(img, rng, 2.0), plate)
    assert iou(m, shape) > 0.95


def test_same_colour_as_background_but_brighter_beyond_highlight_is_foreground():
    rng = np.random.default_rng(3)
    plate = (textured_plate(rng) * 0.5).astype(np.uint8)
    shape = ellipse(H, W, 160, 120, 50, 60)
    img = plate.astype(np.float64)
    img[shape] *= 1.8
    m = subtract(noisy(img, rng, 2.0), plate)
    assert iou(m, shape) > 0.95


def test_shadow_region_limits_shadow_explanation():
    rng = np.random.default_rng(4)
    plate, img, _, shadow = scene(rng, shadow_gain=0.6)
    region = np.ones((H, W), bool)
    region[:, 200:] = False  # right part: a wall, no shadows there
    m = subtract(img, plate, shadow_region=region)
    right = shadow.copy()
    right[:, :200] = False
    left = shadow & ~right
    assert np.count_nonzero(m & left) / np.count_nonzero(left) < 0.05
    assert np.count_nonzero(m & right) / np.count_nonzero(right) > 0.9


def test_kernel_matches_numpy_reference():
    rng = np.random.default_rng(5)
    p = BgSubParams()
    for k in range(4):
        plate = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
        if k == 0:
            img = rng.integers(0, 256, plate.shape, dtype=np.uint8)
        else:  # shadows, highlights and noise around the thresholds
            gain = rng.uniform(0.2, 1.5, (60, 80, 1))
            img = np.clip(plate * gain + rng.normal(0, 6 * k, plate.shape), 0, 255).astype(np.uint8)
        plate[:3] = 0  # black background pixels (alpha undefined)
        region = rng.random((60, 80)) < 0.7 if k % 2 else None
        for tau in (0.0, 9.5, 15.0, 40.0):
            a = classify(img, plate, tau, p, region)
            b = classify_reference(img, plate, tau, p, region)
            assert np.array_equal(a, b), (k, tau)


def test_input_checks():
    plate = np.zeros((10, 12, 3), np.uint8)
    with pytest.raises(HullcapError, match="must both be"):
        subtract(np.zeros((10, 11, 3), np.uint8), plate)
    with pytest.raises(HullcapError, match="uint8"):
        subtract(np.zeros((10, 12, 3), np.float32), plate)
    with pytest.raises(HullcapError, match="shadow_min_brightness"):
        BgSubParams(shadow_min_brightness=1.2)
    with pytest.raises(HullcapError, match="noise_quantile"):
        BgSubParams(noise_quantile=1.0)


# ---------------------------------------------------------------------------- plates and noise

def test_median_plate_ignores_a_passing_object():
    rng = np.random.default_rng(6)
    plate = textured_plate(rng)
    frames = []
    for i in range(15):
        f = plate.copy()
        if i < 6:  # a person walks through the first 6 of 15 frames
            f[ellipse(H, W, 40 + 40 * i, 120, 30, 60)] = (20, 200, 20)
        frames.append(noisy(f, rng, 1.5))
    est = median_background(iter(frames), n=15)
    assert est.shape == plate.shape and est.dtype == np.uint8
    assert np.percentile(np.abs(est.astype(int) - plate), 99.9) <= 6


def test_threshold_follows_the_camera_noise():
    rng = np.random.default_rng(7)
    plate = textured_plate(rng)
    taus = {}
    for sigma in (1.0, 4.0):
        frames = [noisy(plate, rng, sigma) for _ in range(24)]
        m = background_model(frames, n=11, n_noise=8)
        q, s = estimate_noise(frames[:4], plate)
        assert s == pytest.approx(sigma, rel=0.15)
        # quantile of a 3-channel Gaussian norm: chi(3) at 0.999 is 4.03 sigma
        print(sigma, s, q, m.noise_q, m.threshold, m.false_positive_rate)
        assert m.noise_q == pytest.approx(4.03 * sigma, rel=0.15)
        assert m.false_positive_rate < 1e-3
        taus[sigma] = m.threshold
    assert taus[1.0] == pytest.approx(BgSubParams().min_difference)  # the floor
    assert 1.5 * 4.03 * 4.0 <= taus[4.0] <= 1.2 * 1.5 * 4.03 * 4.0
    # and the noisy camera still finds a subject
    shape = ellipse(H, W, 160, 120, 40, 60)
    img = plate.copy()
    img[shape] = (200, 40, 200)
    m4 = subtract(noisy(img, rng, 4.0), BackgroundModel(plate, taus[4.0]))
    assert iou(m4, shape) > 0.95


def test_estimate_shift_recovers_a_subpixel_nudge():
    rng = np.random.default_rng(8)
    plate = textured_plate(rng)
    img = shift_image(plate, 0.7, -1.3)
    dx, dy = estimate_shift(plate, img)
    assert abs(dx - 0.7) < 0.05 and abs(dy + 1.3) < 0.05
    model = BackgroundModel(plate, 12.0).aligned_to(img)
    assert model.shift == pytest.approx((dx, dy))
    # aligned, the nudged empty scene is background; unaligned, the tile edges light up
    assert np.count_nonzero(subtract(img, model)) == 0
    assert np.count_nonzero(classify(img, plate, 12.0, BgSubParams())) > 500


# ---------------------------------------------------------------------------- cleanup

def test_clean_mask_removes_specks_and_fills_small_holes_only():
    body = ellipse(H, W, 160, 120, 60, 90)
    m = body.copy()
    m[ellipse(H, W, 160, 100, 4, 4)] = False  # a small hole (~50 px): filled
    big_hole = ellipse(H, W, 160, 160, 15, 20)
    m[big_hole] = False  # ~940 px > 1 % of the body: kept
    specks = np.zeros_like(m)
    specks[10:12, 10:12] = specks[200:203, 30:33] = specks[50, 300] = True
    m |= specks
    m[5:200, 290] = True  # a 1-px line (a pole): opened away
    out = clean_mask(m)
    assert not out[specks].any() and not out[5:200, 290].any()
    assert out[ellipse(H, W, 160, 100, 4, 4)].all()
    assert not out[ellipse(H, W, 160, 160, 10, 14)].any()
    assert iou(out, body & ~big_hole) > 0.98


def test_clean_mask_drops_small_components_relative_to_the_largest():
    m = ellipse(H, W, 100, 120, 40, 80) | ellipse(H, W, 260, 60, 12, 12)  # 452 px vs ~10000 px
    out = clean_mask(m)
    assert out[120, 100] and not out[60, 260]
    keep_all = clean_mask(m, BgSubParams(min_component_fraction=0.0, min_component_pixels=0))
    assert keep_all[60, 260]


def test_floor_shadow_region_is_the_visible_floor_nearby():
    cam = Camera.look_at("c", eye=(0, -5, 1.7), target=(0, 0, 1.0), f=300, width=160, height=120)
    reg = floor_shadow_region(cam, 8.0)
    # the image bottom sees the floor a few metres away, the top sees walls/ceiling
    assert reg[-1].all() and not reg[0].any()
    # the boundary row sees the floor at 8 m
    rows = np.flatnonzero(reg[:, 80])
    o, d = cam.rays(np.array([[80.0, rows[0]]]))
    s = -o[0, 2] / d[0, 2]
    assert np.hypot(*(s * d[0, :2])) == pytest.approx(8.0, abs=0.3)
