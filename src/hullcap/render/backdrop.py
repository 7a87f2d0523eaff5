"""What the synthetic colour frames are made of: empty-room plates and the body's albedo.

A plate source is an image, a video (its per-pixel median over a spread of frames: the empty room
without its sensor noise) or a folder of either; a folder's files named ``*background*`` or
``*plate*`` (at any depth) are used when there are any, else all its images and videos, sorted,
and camera ``i`` gets plate ``i mod n``. Each plate is scaled to cover the camera's image and
centre-cropped to it. The albedo is one colour per body segment (skin, shirt, trousers, shoes),
drawn from small palettes by a seed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import HullcapError

IMAGE_EXT = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
VIDEO_EXT = (".avi", ".mp4", ".mov", ".mkv", ".webm")

#: Linear-RGB palettes (0..1) the albedo is drawn from, and which segments wear what.
SKIN = ((0.78, 0.55, 0.42), (0.62, 0.40, 0.28), (0.42, 0.26, 0.17), (0.86, 0.67, 0.55))
SHIRT = ((0.55, 0.08, 0.08), (0.10, 0.20, 0.50), (0.85, 0.85, 0.80), (0.12, 0.12, 0.14), (0.20, 0.45, 0.22))
TROUSERS = ((0.08, 0.10, 0.22), (0.30, 0.25, 0.18), (0.06, 0.06, 0.07), (0.45, 0.45, 0.47))
SHOES = ((0.05, 0.05, 0.05), (0.80, 0.80, 0.80), (0.35, 0.20, 0.10))
_WEARS = {"head": "skin", "left_hand": "skin", "right_hand": "skin", "left_forearm": "skin",
          "right_forearm": "skin", "left_upper_arm": "shirt", "right_upper_arm": "shirt",
          "upper_torso": "shirt", "lower_torso": "trousers", "left_thigh": "trousers",
          "right_thigh": "trousers", "left_shank": "trousers", "right_shank": "trousers",
          "left_foot": "shoes", "right_foot": "shoes"}


def segment_albedo(segment_names: list[str], seed: int) -> np.ndarray:
    """(S, 3) linear RGB per segment: one skin, shirt, trousers and shoe colour drawn by ``seed``."""
    rng = np.random.default_rng([int(seed), 23])
    pick = {k: np.array(p[int(rng.integers(len(p)))]) for k, p in
            (("skin", SKIN), ("shirt", SHIRT), ("trousers", TROUSERS), ("shoes", SHOES))}
    return np.array([pick[_WEARS.get(s, "shirt")] for s in segment_names], dtype=np.float64)


def face_albedo(faces: np.ndarray, vertex_labels: np.ndarray, segment_names: list[str], seed: int) -> np.ndarray:
    """(F, 3) albedo of each face: its first vertex's segment colour (:func:`segment_albedo`)."""
    return segment_albedo(segment_names, seed)[np.asarray(vertex_labels)[np.asarray(faces)[:, 0]]]


def plate_files(source: str | Path) -> list[Path]:
    """The plate files of ``source`` (an image, a video or a folder; see the module doc)."""
    p = Path(source)
    if p.is_file():
        if p.suffix.lower() not in IMAGE_EXT + VIDEO_EXT:
            raise HullcapError(f"--background {p}: not an image or video ({', '.join(IMAGE_EXT + VIDEO_EXT)})")
        return [p]
    if not p.is_dir():
        raise HullcapError(f"--background {p}: no such file or folder")
    media = sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in IMAGE_EXT + VIDEO_EXT)
    named = [f for f in media if "background" in f.stem.lower() or "plate" in f.stem.lower()]
    if not (named or media):
        raise HullcapError(f"--background {p}: the folder holds no image or video")
    return named or media


def read_plate(path: Path, n: int = 15) -> np.ndarray:
    """(H, W, 3) uint8 RGB: an image, or the median of ``n`` frames spread over a video."""
    import cv2

    if path.suffix.lower() in IMAGE_EXT:
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise HullcapError(f"--background {path}: cannot be read as an image")
        return img[:, :, ::-1].copy()
    cap = cv2.VideoCapture(str(path))
    try:
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        frames = []
        for i in np.unique(np.linspace(0, max(count - 1, 0), n).astype(int)):
            cap.set(cv2.CAP_PROP_POS_FRAMES, int(i))
            ok, img = cap.read()
            if ok:
                frames.append(img[:, :, ::-1])
    finally:
        cap.release()
    if not frames:
        raise HullcapError(f"--background {path}: no frame could be decoded (unsupported codec or corrupt file?)")
    return np.median(np.stack(frames), axis=0).round().astype(np.uint8)


def fit_plate(plate: np.ndarray, width: int, height: int) -> np.ndarray:
    """The plate scaled to cover ``width`` x ``height`` (aspect kept) and centre-cropped to it."""
    import cv2

    h, w = plate.shape[:2]
    s = max(width / w, height / h)
    sw, sh = max(width, int(np.ceil(w * s))), max(height, int(np.ceil(h * s)))
    big = cv2.resize(plate, (sw, sh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    x0, y0 = (sw - width) // 2, (sh - height) // 2
    return np.ascontiguousarray(big[y0:y0 + height, x0:x0 + width])


def default_backdrop(width: int, height: int) -> np.ndarray:
    """A plain studio backdrop (a vertical grey gradient) for colour frames without a plate."""
    g = np.linspace(200, 120, height)[:, None, None] * np.ones((1, width, 3))
    return g.round().astype(np.uint8)


def camera_plates(source: str | Path | None, cameras) -> list[np.ndarray]:
    """One (H, W, 3) uint8 RGB background per camera, of that camera's size."""
    if source is None:
        return [default_backdrop(c.width, c.height) for c in cameras]
    files = plate_files(source)
    plates = [read_plate(f) for f in files[:len(cameras)]]
    return [fit_plate(plates[i % len(plates)], c.width, c.height) for i, c in enumerate(cameras)]
