"""A capture's media: per-camera videos or image folders, existing silhouettes named by a pattern,
and empty-room plates; frames decoded as (H, W, 3) uint8 BGR (OpenCV's order).

Frame numbers: a video's frames count from 0; an image folder's and a mask pattern's come from
the digits of the file names (``000001.png`` and ``1.png`` are both frame 1; in a folder, the
last run of digits that differs between its files: ``000012_cam1.png`` is frame 12).
"""

from __future__ import annotations

import glob
import re
import string
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..calibration.checks import IMAGE_EXT, VIDEO_EXT
from ..errors import TakeError
from .matching import natural_key

#: Sub-folders of a capture searched for media after the capture folder itself (Pose2Sim and
#: EasyMocap keep them there).
MEDIA_FOLDERS = ("videos", "video", "images")
#: Folder (and video) names that never hold a camera's frames.
_NOT_MEDIA = {"calibration", "calib", "masks", "mask", "silhouettes", "background", "backgrounds", "plate", "plates",
              "pose", "output"}


def frame_numbers(paths: list[Path]) -> dict[Path, int]:
    """Each file's frame number: the last run of digits in its stem that differs between the files
    (``000012_cam1.png`` -> 12 when every file says ``cam1``); files without digits are left out."""
    runs = {p: [int(d) for d in re.findall(r"\d+", p.stem)] for p in paths}
    runs = {p: r for p, r in runs.items() if r}
    counts = {len(r) for r in runs.values()}
    if len(runs) > 1 and len(counts) == 1:
        n = counts.pop()
        for k in range(n - 1, -1, -1):
            if len({r[k] for r in runs.values()}) == len(runs):
                return {p: r[k] for p, r in runs.items()}
    return {p: r[-1] for p, r in runs.items()}


@dataclass
class Media:
    """One camera's frames: a video (``kind="video"``) or a folder of numbered images (``"images"``).

    ``files`` maps frame numbers to image files (images only); ``size`` is (width, height) in
    pixels; ``fps`` the video's rate (None for images or a video without one); ``count`` the
    number of frames.
    """

    name: str
    path: Path
    kind: str
    size: tuple[int, int]
    fps: float | None = None
    count: int = 0
    files: dict[int, Path] = field(default_factory=dict)

    @property
    def frames(self) -> list[int]:
        return sorted(self.files) if self.kind == "images" else list(range(self.count))

    def read(self, frames: list[int]) -> Iterator[tuple[int, np.ndarray]]:
        """``(frame, BGR image)`` for each of ``frames`` (increasing); TakeError past the end."""
        if self.kind == "images":
            for f in frames:
                if f not in self.files:
                    raise TakeError(f"{self.path}: frame {f} is missing for this camera (its images are frames "
                                    f"{min(self.files)}..{max(self.files)})")
                yield f, read_image(self.files[f])
            return
        from ..bgsub import read_video_frames

        want = set(frames)
        last = None
        for k, img in enumerate(read_video_frames(self.path, start=frames[0], stop=frames[-1] + 1)):
            last = frames[0] + k
            if last in want:
                yield last, img
        if last is None or last < frames[-1]:
            missing = frames[0] if last is None else next(f for f in frames if f > last)
            raise TakeError(f"{self.path}: the video ends before frame {missing}")


def read_image(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 BGR of a colour or grey image file; TakeError naming it if unreadable."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise TakeError(f"{path}: cannot be read as an image (corrupt or unsupported?)")
    return img


def video_media(path: Path, name: str | None = None) -> Media:
    """A video's :class:`Media` from its header (size, rate, frame count)."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise TakeError(f"{path}: cannot open the video (unsupported codec or corrupt file?)")
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    if w <= 0 or h <= 0 or n <= 0:
        raise TakeError(f"{path}: the video has no frames or no image size")
    return Media(name or path.stem, path, "video", (w, h), fps if np.isfinite(fps) and fps > 0 else None, n)


def image_folder_media(folder: Path) -> Media | None:
    """A folder of numbered images as :class:`Media` (size from its first image); None if it holds none."""
    files: dict[int, Path] = {}
    images = [p for p in sorted(folder.iterdir()) if p.is_file() and p.suffix.lower() in IMAGE_EXT]
    for p, f in frame_numbers(images).items():
        if f in files:
            raise TakeError(f"{p}: frame {f} is also {files[f].name} in the same camera folder")
        files[f] = p
    if not files:
        return None
    img = read_image(files[min(files)])
    return Media(folder.name, folder, "images", (img.shape[1], img.shape[0]), None, len(files), files)


def scan_media(src: Path) -> list[Media]:
    """The capture's per-camera media: videos in ``src`` (else in one of :data:`MEDIA_FOLDERS`), or
    per-camera folders there holding numbered images or one video (named after the folder); the
    first place holding any wins. [] when there are none."""
    for where in (src, *(src / d for d in MEDIA_FOLDERS)):
        if not where.is_dir():
            continue
        entries = sorted(where.iterdir(), key=lambda p: natural_key(p.name))
        videos = [video_media(p) for p in entries if p.is_file() and p.suffix.lower() in VIDEO_EXT
                  and p.stem.lower() not in _NOT_MEDIA]
        if videos:
            return videos
        folders = [_folder_media(p) for p in entries if p.is_dir() and p.name.lower() not in _NOT_MEDIA
                   and p.name not in MEDIA_FOLDERS]
        folders = [m for m in folders if m is not None]
        if folders:
            return folders
    return []


def _folder_media(folder: Path) -> Media | None:
    """A camera's folder: its numbered images, else its one video (``cam01/video.mp4``), else None
    (a folder of several videos is not one camera's)."""
    m = image_folder_media(folder)
    if m is not None:
        return m
    videos = [p for p in sorted(folder.iterdir()) if p.is_file() and p.suffix.lower() in VIDEO_EXT
              and p.stem.lower() not in _NOT_MEDIA]
    return video_media(videos[0], folder.name) if len(videos) == 1 else None  # several: not one camera's


def plate_media(path: Path) -> list[Media]:
    """Empty-room plates: a video or image per camera in the folder ``path`` (or one file)."""
    if path.is_file():
        return [video_media(path) if path.suffix.lower() in VIDEO_EXT else _still(path)]
    if not path.is_dir():
        raise TakeError(f"{path}: background plate folder or file does not exist")
    out = []
    for p in sorted(path.iterdir(), key=lambda q: natural_key(q.name)):
        if p.is_file() and p.suffix.lower() in VIDEO_EXT:
            out.append(video_media(p))
        elif p.is_file() and p.suffix.lower() in IMAGE_EXT:
            out.append(_still(p))
        elif p.is_dir() and (m := image_folder_media(p)) is not None:
            out.append(m)
    if not out:
        raise TakeError(f"{path}: no background plate (a video or image per camera) in this folder")
    return out


def _still(path: Path) -> Media:
    img = read_image(path)
    return Media(path.stem, path, "images", (img.shape[1], img.shape[0]), None, 1, {0: path})


def plate_frames(m: Media, n: int) -> list[np.ndarray]:
    """Up to ``n`` frames spread evenly over a plate's media (a still: its one image)."""
    frames = m.frames
    idx = np.unique(np.round(np.linspace(0, len(frames) - 1, min(n, len(frames)))).astype(int))
    return [img for _, img in m.read([frames[i] for i in idx])]


# ---------------------------------------------------------------------------- mask patterns

@dataclass(frozen=True)
class MaskPattern:
    """A ``--masks`` pattern parsed: ``{camera}`` and ``{frame}`` (``{frame:06d}`` and other
    integer formats accepted; on reading any number of digits matches, padded or not)."""

    text: str
    glob: str
    regex: re.Pattern
    has_camera: bool
    has_frame: bool


def parse_mask_pattern(pattern: str) -> MaskPattern:
    """Parse a ``--masks`` pattern; TakeError for unknown fields or a pattern with neither field."""
    parts, globs = [], []
    fields = set()
    try:
        pieces = list(string.Formatter().parse(pattern))
    except ValueError as exc:
        raise TakeError(f"--masks {pattern!r}: not a pattern ({exc}); write e.g. 'masks/{{camera}}/{{frame:06d}}.png'") from None
    for literal, name, spec, conv in pieces:
        parts.append(re.escape(literal))
        globs.append(glob.escape(literal))
        if name is None:
            continue
        if name not in ("camera", "frame") or conv or (name == "camera" and spec) or (
                name == "frame" and spec and not re.fullmatch(r"0?\d*d?", spec)):
            raise TakeError(f"--masks {pattern!r}: unknown field {{{name}{':' + spec if spec else ''}}}; the fields are "
                            "{camera} and {frame} (or {frame:06d})")
        if name in fields:
            raise TakeError(f"--masks {pattern!r}: {{{name}}} appears twice")
        fields.add(name)
        parts.append(r"(?P<camera>[^/\\]+?)" if name == "camera" else r"(?P<frame>\d+)")
        globs.append("*")
    if not fields:
        raise TakeError(f"--masks {pattern!r}: no {{camera}} or {{frame}} field (e.g. 'masks/{{camera}}/{{frame:06d}}.png')")
    return MaskPattern(pattern, "".join(globs), re.compile("".join(parts)), "camera" in fields, "frame" in fields)


def find_masks(pat: MaskPattern) -> dict[str, dict[int, Path]]:
    """``{camera name as in the paths: {frame: file}}`` of every file the pattern matches
    (one camera named ``""`` without ``{camera}``; frame 0 without ``{frame}``: a video of masks)."""
    out: dict[str, dict[int, Path]] = {}
    for s in sorted(glob.glob(pat.glob)):
        m = pat.regex.fullmatch(s)
        if m is None or not Path(s).is_file():
            continue
        cam = m["camera"] if pat.has_camera else ""
        f = int(m["frame"]) if pat.has_frame else 0
        have = out.setdefault(cam, {})
        if f in have:
            raise TakeError(f"{s}: frame {f} of camera {cam!r} is also {have[f]} (--masks {pat.text!r})")
        have[f] = Path(s)
    if not out:
        raise TakeError(f"--masks {pat.text!r}: no file matches (looked for {pat.glob}; relative patterns are "
                        "relative to the current directory)")
    return out
