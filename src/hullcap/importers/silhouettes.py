"""Where an imported capture's silhouettes come from, frame by frame and camera by camera in
lockstep: existing mask files (``--masks``), background subtraction against empty-room plates
(``--background``), or the learned person segmenter (:mod:`hullcap.segment`, optional).

Each source is a :class:`FrameSource`: iterating it yields ``(frame, masks, images)`` with one bool
(H, W) mask and one BGR image (or None when images are not wanted) per camera, so one frame of
every camera is in memory at a time.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from ..cameras import Camera
from ..errors import HullcapError, TakeError
from ..maskio import read_mask_file
from .media import Media, plate_frames

#: Grey level above which a pixel of a mask *video* is the subject (video codecs blur 0/255 edges).
VIDEO_MASK_THRESHOLD = 127
#: The optional extra that ships the learned segmenter.
SEGMENTER_HINT = "pass --masks PATTERN (existing silhouettes) or --background PLATES (an empty-room video or image per camera)"


def _media_frames(cam: Camera, media: Media | None, frames: list[int], offset: int, want: bool) -> Iterator:
    """``(frame, BGR image)`` of ``cam``'s media for take frames ``frames`` (media frame = frame - offset);
    ``(frame, None)`` when images are not wanted or there are no media. Each image's size is checked."""
    if media is None or not want:
        for f in frames:
            yield f, None
        return
    for mf, img in media.read([f - offset for f in frames]):
        if (img.shape[1], img.shape[0]) != (cam.width, cam.height):
            raise TakeError(f"{media.path}: frame {mf} is {img.shape[1]}x{img.shape[0]} but camera {cam.name!r} is "
                            f"{cam.width}x{cam.height}")
        yield mf + offset, img


class FrameSource:
    """What every source shares: the cameras, their media and the frames; subclasses iterate
    (module doc). ``kind`` names the mask source for ``take.json`` (``masks`` or ``video``)."""

    kind = "masks"

    def __init__(self, cameras: Sequence[Camera], media: dict[str, Media | None], frames: list[int], *,
                 offset: int = 0, images: bool = True):
        self.cameras = list(cameras)
        self.media = media
        self.frames = frames
        self.offset = offset
        self.images = images

    def _readers(self, need_images: bool) -> list[Iterator]:
        return [_media_frames(c, self.media.get(c.name), self.frames, self.offset, need_images) for c in self.cameras]

    def info(self) -> dict:
        return {"from": self.kind}


class PatternMasks(FrameSource):
    """Silhouettes from the files of a ``--masks`` pattern (:func:`hullcap.maskio.read_mask_file`:
    any 8/16-bit grey, RGB-grey or alpha encoding, the subject above half the scale), or, for a
    pattern without ``{frame}``, a mask video per camera (grey above :data:`VIDEO_MASK_THRESHOLD`)."""

    kind = "masks"

    def __init__(self, cameras, media, frames, files: dict[str, dict[int, Path]], pattern: str, *,
                 video: bool = False, **kw):
        super().__init__(cameras, media, frames, **kw)
        self.files = files
        self.pattern = pattern
        self.video = video
        self._videos: dict[str, Iterator] = {}

    def _video_mask(self, cam: Camera, path) -> np.ndarray:
        from .media import video_media

        if cam.name not in self._videos:
            self._videos[cam.name] = video_media(path, cam.name).read(self.frames)
        _, img = next(self._videos[cam.name])
        return img.max(axis=2) > VIDEO_MASK_THRESHOLD

    def __iter__(self) -> Iterator[tuple[int, list[np.ndarray], list]]:
        readers = self._readers(self.images)
        for f in self.frames:
            imgs = [next(r)[1] for r in readers]
            yield f, self.masks_of(f), imgs

    def masks_of(self, frame: int) -> list[np.ndarray]:
        """Every camera's mask of ``frame``, each checked to be of its camera's size."""
        out = []
        for cam in self.cameras:
            have = self.files[cam.name]
            if self.video:
                m, where = self._video_mask(cam, have[0]), f"{have[0]} frame {frame}"
            elif frame not in have:
                raise TakeError(f"--masks {self.pattern!r}: frame {frame} is missing for camera {cam.name!r} (its masks "
                                f"are frames {min(have)}..{max(have)}; pick frames with --frames)")
            else:
                m, where = read_mask_file(have[frame], what="mask"), str(have[frame])
            if m.shape != (cam.height, cam.width):
                raise TakeError(f"{where}: camera {cam.name!r} frame {frame}: mask is {m.shape[1]}x{m.shape[0]} but the "
                                f"camera is {cam.width}x{cam.height}")
            out.append(m)
        return out

    def info(self):
        return {"from": "masks", "pattern": self.pattern,
                "threshold": f"grey > {VIDEO_MASK_THRESHOLD}" if self.video else "above half the scale (maskio)"}


class PlateMasks(FrameSource):
    """Silhouettes by background subtraction (:func:`hullcap.bgsub.subtract`) against one
    empty-room plate per camera: the median of up to ``n_plate`` frames of its plate media, with a
    threshold measured on the others (:func:`hullcap.bgsub.background_model`) unless ``threshold``."""

    kind = "video"

    def __init__(self, cameras, media, frames, plates: dict[str, Media], *, n_plate: int = 31,
                 threshold: float | None = None, params=None, **kw):
        from dataclasses import replace

        from ..bgsub import BgSubParams, background_model

        super().__init__(cameras, media, frames, **kw)
        self.params = params or BgSubParams()
        self.models = {}
        for cam in self.cameras:
            pm = plates[cam.name]
            if pm.size != (cam.width, cam.height):
                raise TakeError(f"{pm.path}: background plate is {pm.size[0]}x{pm.size[1]} but camera {cam.name!r} is "
                                f"{cam.width}x{cam.height}")
            model = background_model(plate_frames(pm, n_plate + 10), n_plate, params=self.params)
            self.models[cam.name] = model if threshold is None else replace(model, threshold=float(threshold))
        self.plates = plates

    def __iter__(self):
        from ..bgsub import subtract

        readers = self._readers(True)
        for f in self.frames:
            imgs = [next(r)[1] for r in readers]
            if any(i is None for i in imgs):
                raise TakeError(f"frame {f}: background subtraction needs the cameras' videos or images")
            masks = [subtract(img, self.models[c.name], params=self.params) for c, img in zip(self.cameras, imgs)]
            yield f, masks, imgs if self.images else [None] * len(imgs)

    def info(self):
        return {"from": "background", "plates": {c: str(m.path) for c, m in self.plates.items()},
                "bgsub_params": self.params.as_dict(), "cameras": {c: m.info() for c, m in self.models.items()}}


def load_segmenter(where: str):
    """``hullcap.segment.person_masks`` when the optional segmenter is installed and usable; else a
    :class:`HullcapError` saying what to pass instead (and the segmenter's own message)."""
    try:
        from ..segment import person_masks, segmenter_available
    except ImportError as exc:
        raise HullcapError(f"{where}: no silhouettes to import: {SEGMENTER_HINT}; the learned person segmenter "
                           f"(hullcap.segment) is not part of this install ({exc})") from None
    ok, msg = segmenter_available()
    if not ok:
        raise HullcapError(f"{where}: no silhouettes to import: {SEGMENTER_HINT}; the learned person segmenter is "
                           f"unavailable: {msg}")
    return person_masks


class SegmenterMasks(FrameSource):
    """Silhouettes from the learned person segmenter, ``person_masks(frames)`` per camera: it is
    given that camera's frames as (H, W, 3) uint8 RGB and yields one bool (H, W) mask per frame."""

    kind = "video"

    def __init__(self, cameras, media, frames, person_masks, **kw):
        super().__init__(cameras, media, frames, **kw)
        self.person_masks = person_masks

    def __iter__(self):
        import cv2

        readers = self._readers(True)
        # the frames handed to the segmenter and not yet answered (it may read ahead)
        fed: list[deque] = [deque() for _ in self.cameras]

        def rgb(i: int, reader: Iterator):
            for _, img in reader:
                fed[i].append(img)
                yield cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

        streams = [iter(self.person_masks(rgb(i, r))) for i, r in enumerate(readers)]
        for f in self.frames:
            masks, imgs = [], []
            for i, (cam, s) in enumerate(zip(self.cameras, streams)):
                m = next(s, None)
                if m is None:
                    raise HullcapError(f"camera {cam.name!r} frame {f}: the segmenter gave no mask")
                m = np.asarray(m).astype(bool)
                if m.shape != (cam.height, cam.width):
                    raise HullcapError(f"camera {cam.name!r} frame {f}: the segmenter's mask is {m.shape[1]}x{m.shape[0]}, "
                                       f"not the camera's {cam.width}x{cam.height}")
                masks.append(m)
                imgs.append(fed[i].popleft() if fed[i] else None)
            yield f, masks, imgs if self.images else [None] * len(imgs)

    def info(self):
        return {"from": "segmenter", "module": "hullcap.segment"}


__all__ = ["FrameSource", "PatternMasks", "PlateMasks", "SegmenterMasks", "load_segmenter"]
