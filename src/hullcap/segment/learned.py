"""The learned person prior: two MediaPipe networks run by LiteRT.

- ``selfie_segmentation.tflite``: a 256 x 256 RGB image in [0, 1] -> per-pixel person probability;
- ``pose_landmark_full.tflite`` (BlazePose GHUM full): a 256 x 256 crop centred on one person ->
  landmarks and a full-body segmentation (logits), sharper on limbs and feet.

Both are Apache-2.0 and shipped in the package (``hullcap/data/models/``, see the NOTICE there),
so nothing is downloaded; the runtime (``ai-edge-litert``) is the optional extra
``hullcap[video]``. Per frame: the selfie network on the whole frame finds the people (its
connected components), the selfie network again on a square crop around all of them gives a
finer map, BlazePose on a square crop around each person gives its body (callers may add crops
found otherwise, e.g. where the frame moves: :func:`refine`), and the prior is
``POSE_WEIGHT * max(BlazePose maps) + (1 - POSE_WEIGHT) * selfie``, thresholded at
``PRIOR_THRESHOLD`` (BlazePose is the better edge, the selfie map covers what its single-person
crop misses).
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from ..errors import HullcapError

MODEL_FILE = "selfie_segmentation.tflite"
POSE_FILE = "pose_landmark_full.tflite"
POSE_WEIGHT = 0.7
PRIOR_THRESHOLD = 0.3
INSTALL_HINT = "install the optional extra: pip install 'hullcap[video]' (it adds ai-edge-litert)"

#: The crop around the people found in the whole frame: this many times their box, square, and
#: at least this fraction of the frame's shorter side.
CROP_MARGIN = 1.3
CROP_MIN_FRACTION = 0.25
#: Components of the whole-frame mask smaller than this fraction of the largest are not people.
MIN_PERSON_FRACTION = 0.1


class SegmenterUnavailable(HullcapError):
    """The learned segmenter's runtime or model is missing."""


def model_path(name: str = MODEL_FILE) -> Path:
    """A shipped model file (it may be absent in a stripped install)."""
    from .. import data

    return Path(data.__file__).parent / "models" / name


def runtime_status() -> tuple[bool, str]:
    """(True, what runs) when the runtime imports and the model is there, else (False, how to fix)."""
    try:
        from ai_edge_litert.interpreter import Interpreter  # noqa: F401
    except ImportError as e:
        return False, f"the learned person segmenter needs the LiteRT runtime ({e}); {INSTALL_HINT}"
    for name in (MODEL_FILE, POSE_FILE):
        if not model_path(name).is_file():
            return False, f"the segmentation model {model_path(name)} is missing from the install; reinstall hullcap"
    return True, f"MediaPipe selfie segmentation and BlazePose ({MODEL_FILE}, {POSE_FILE}) on ai-edge-litert"


_local = threading.local()


def _interpreter(name: str = MODEL_FILE):
    """This thread's interpreter of a model (LiteRT interpreters are not shared across threads)."""
    cache = _local.__dict__.setdefault("interpreters", {})
    it = cache.get(name)
    if it is None:
        ok, msg = runtime_status()
        if not ok:
            raise SegmenterUnavailable(msg)
        from ai_edge_litert.interpreter import Interpreter

        it = Interpreter(model_path=str(model_path(name)), num_threads=2)
        it.allocate_tensors()
        cache[name] = it
    return it


def network_probability(rgb: np.ndarray) -> np.ndarray:
    """(256, 256) float32 person probability of an RGB uint8 image, resized (unpadded) to the input."""
    import cv2

    it = _interpreter()
    inp, out = it.get_input_details()[0], it.get_output_details()[0]
    h, w = int(inp["shape"][1]), int(inp["shape"][2])
    x = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) * (1.0 / 255.0)
    it.set_tensor(inp["index"], x[None])
    it.invoke()
    return it.get_tensor(out["index"])[0, :, :, 0]


def people_boxes(prob: np.ndarray, shape: tuple[int, int]) -> list[tuple[int, int, int, int]]:
    """Square crops (x0, y0, x1, y1) in image pixels, one per person of a network map ``prob`` (for
    an image of ``shape`` (H, W)): its components of at least ``MIN_PERSON_FRACTION`` of the
    largest, each box ``CROP_MARGIN`` times the component's and at least ``CROP_MIN_FRACTION``
    of the shorter side; the crops may reach past the image."""
    import cv2

    m = (prob > 0.5).astype(np.uint8)
    n, _lab, st, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return []
    areas = st[1:, cv2.CC_STAT_AREA]
    sy, sx = shape[0] / prob.shape[0], shape[1] / prob.shape[1]
    out = []
    for k in np.nonzero(areas >= MIN_PERSON_FRACTION * areas.max())[0] + 1:
        x0, y0 = st[k, cv2.CC_STAT_LEFT] * sx, st[k, cv2.CC_STAT_TOP] * sy
        out.append(square_box(x0, y0, x0 + st[k, cv2.CC_STAT_WIDTH] * sx, y0 + st[k, cv2.CC_STAT_HEIGHT] * sy, shape))
    return out


def square_box(x0: float, y0: float, x1: float, y1: float, shape: tuple[int, int]) -> tuple[int, int, int, int]:
    """The square crop around a person's box (pixels) in an image of ``shape`` (H, W):
    ``CROP_MARGIN`` times the box's longer side, at least ``CROP_MIN_FRACTION`` of the image's
    shorter side, on the box's centre (it may reach past the image)."""
    side = max(CROP_MARGIN * max(x1 - x0, y1 - y0), CROP_MIN_FRACTION * min(shape))
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    return (int(np.floor(cx - side / 2)), int(np.floor(cy - side / 2)),
            int(np.ceil(cx + side / 2)), int(np.ceil(cy + side / 2)))


def add_boxes(boxes: list, extra) -> list:
    """``boxes`` and each box of ``extra`` whose centre lies in none of them (a crop that already
    holds a moving region is not split into part-crops, on which BlazePose sees half a body)."""
    out = list(boxes)
    for b in extra:
        cx, cy = 0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])
        if not any(o[0] <= cx <= o[2] and o[1] <= cy <= o[3] for o in out):
            out.append(b)
    return out


def union_box(boxes, shape: tuple[int, int]) -> tuple[int, int, int, int]:
    """The bounding box of ``boxes`` clipped to an image of ``shape`` (H, W)."""
    b = np.array(boxes)
    H, W = shape
    return max(0, int(b[:, 0].min())), max(0, int(b[:, 1].min())), min(W, int(b[:, 2].max())), min(H, int(b[:, 3].max()))


def pose_probability(rgb: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    """(H, W) float32 BlazePose body probability of the person in the square ``box`` (pixels; the
    crop is padded with black where it leaves the image), zero outside the box."""
    import cv2

    it = _interpreter(POSE_FILE)
    inp = it.get_input_details()[0]
    seg = next(o for o in it.get_output_details() if len(o["shape"]) == 4 and o["shape"][1] == inp["shape"][1])
    n = int(inp["shape"][1])
    x0, y0, x1, y1 = box
    s = n / max(x1 - x0, y1 - y0)
    M = np.float32([[s, 0, -x0 * s], [0, s, -y0 * s]])
    crop = cv2.warpAffine(rgb, M, (n, n), flags=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT)
    it.set_tensor(inp["index"], (crop.astype(np.float32) * (1.0 / 255.0))[None])
    it.invoke()
    logits = np.clip(it.get_tensor(seg["index"])[0, :, :, 0], -30.0, 30.0)
    p = (1.0 / (1.0 + np.exp(-logits))).astype(np.float32)
    H, W = rgb.shape[:2]
    return cv2.warpAffine(p, M, (W, H), flags=cv2.WARP_INVERSE_MAP | cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def coarse_pass(rgb: np.ndarray) -> tuple[np.ndarray, list]:
    """The whole-frame selfie map (256, 256) of an RGB uint8 frame and the people's crops in it."""
    coarse = network_probability(np.ascontiguousarray(rgb))
    return coarse, people_boxes(coarse, rgb.shape[:2])


def refine(rgb: np.ndarray, coarse: np.ndarray, boxes: list) -> np.ndarray:
    """(H, W) float32 person probability: the blend of the module doc over the crops ``boxes``
    (the upsampled whole-frame map ``coarse`` alone when there are none)."""
    import cv2

    rgb = np.ascontiguousarray(rgb)
    H, W = rgb.shape[:2]
    selfie = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_LINEAR)
    if not boxes:
        return selfie
    x0, y0, x1, y1 = union_box(boxes, (H, W))
    fine = network_probability(rgb[y0:y1, x0:x1])
    selfie[y0:y1, x0:x1] = cv2.resize(fine, (x1 - x0, y1 - y0), interpolation=cv2.INTER_LINEAR)
    pose = np.max([pose_probability(rgb, b) for b in boxes], axis=0)
    return POSE_WEIGHT * pose + (1.0 - POSE_WEIGHT) * selfie


def person_probability(rgb: np.ndarray, previous: list | tuple = ()) -> tuple[np.ndarray, list]:
    """(H, W) float32 person probability of one RGB uint8 frame and the crops it used;
    ``previous``: the crops of the camera's previous frame, used when the whole-frame pass finds
    nobody (a person a few dozen network pixels tall can drop out of it for a frame)."""
    coarse, boxes = coarse_pass(rgb)
    boxes = boxes or list(previous)
    return refine(rgb, coarse, boxes), boxes
