"""Report section ``scene``: what the carving removed around the subject: the static scenery
found across the take (``scene.npz``, :class:`hullcap.carve.scene.StaticScene`) drawn over the
cameras' images, every component of the static set, and the share of each camera's silhouette
the cleaned hulls leave unexplained (another person or object seen by few views).
"""

from __future__ import annotations

import numpy as np

from ..html import esc, html_img, html_note, html_table
from ..pictures import png_bytes, tile_grid

#: The tint of the removed voxels, RGB.
REMOVED_RGB = (230, 40, 200)
#: Static components kept that are smaller than this (cubic metres) are counted, not listed.
SHOWN_VOLUME = 0.001


def _settings(run) -> str:
    """The run's capture volume, floor and one-subject settings, as a sentence."""
    from ...carve import SCENE_DEFAULTS, CarveOptions

    given = ((run.run or {}).get("params") or {}).get("carve") or {}
    o = CarveOptions(**SCENE_DEFAULTS, **{k: tuple(v) if isinstance(v, list) else v for k, v in given.items()})
    vol = "where the cameras' cones meet" if o.volume is None else f"the box {list(o.volume)} m"
    floor = f"voxels more than {o.floor_margin * 100:g} cm below z = 0 dropped" if o.floor else "no floor"
    subj = (f"one subject (components farther than {o.subject_gap * 100:g} cm from the largest dropped)"
            if o.single_subject else "every component kept")
    static = "static scenery removal on" if o.static else "static scenery removal off"
    return f"Capture volume: {vol}; {floor}; {subj}; {static}."


def _picture(scene, take, height: int) -> np.ndarray | None:
    """Every camera's image (or mask) of the first sampled frame with the removed voxels tinted."""
    import cv2

    if take is None or not scene.frames or scene.frames[0] not in take.frames:
        return None
    f = scene.frames[0]
    masks = take.masks(f)
    pts = scene.centers
    tiles = []
    for c, cam in enumerate(take.cameras):
        im = take.image(f, c)
        if im is not None:
            img = np.ascontiguousarray(im[..., ::-1])
        else:
            m = masks[c] if masks[c] is not None else np.zeros((cam.height, cam.width), bool)
            img = np.repeat(np.where(m, 200, 60).astype(np.uint8)[..., None], 3, axis=2)
        uv = np.round(cam.project(pts)).astype(np.int64)
        ok = (cam.to_camera(pts)[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) \
            & (uv[:, 1] < cam.height)
        hit = np.zeros((cam.height, cam.width), bool)
        hit[uv[ok, 1], uv[ok, 0]] = True
        hit = cv2.dilate(hit.view(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        img[hit] = (0.35 * img[hit] + 0.65 * np.array(REMOVED_RGB)).astype(np.uint8)
        scale = height / img.shape[0]
        tiles.append(cv2.resize(img, (max(1, round(img.shape[1] * scale)), height)))
    return tile_grid(tiles, cols=min(4, len(tiles)))


def scene_section(run, take, height_px: int) -> str:
    """The section's HTML (``run``: :class:`~hullcap.report.rundata.RunData`; ``take`` or None)."""
    from ...carve import StaticScene
    from ...errors import HullcapError
    from ...runfolder import RunFolder

    parts = [f"<p>{esc(_settings(run))}</p>"]
    path = RunFolder(run.root).scene_path
    if not path.is_file():
        parts.append(html_note("No static scenery was removed: nothing stayed occupied across the take apart "
                               "from the moving subject (or [carve] static is off)."))
        return "\n".join(parts)
    try:
        scene = StaticScene.load_npz(path)
    except HullcapError as exc:
        parts.append(html_note(f"Unreadable {path.name}: {exc}"))
        return "\n".join(parts)
    vs3 = scene.voxel_size ** 3
    pic = _picture(scene, take, height_px) if scene.n_voxels else None
    cap = (f"Static scenery removed from every frame's hull: {scene.n_voxels} voxels "
           f"({scene.n_voxels * vs3:.3f} m³), tinted, over frame {scene.frames[0] if scene.frames else '?'}; "
           f"found from {len(scene.frames)} sampled frames.")
    if not scene.n_voxels:
        parts.append(html_note(f"No static scenery was removed: what stayed occupied in {len(scene.frames)} "
                               "sampled frames was never apart from the moving subject (a person who keeps "
                               "still, or sits on the object), so it is kept as subject."))
    else:
        parts.append(html_img(png_bytes(pic), "removed static scenery", cap) if pic is not None else
                     html_note(cap + " (no take to draw on)"))
    shown = [c for c in scene.components if c["removed"] or c["voxels"] * vs3 >= SHOWN_VOLUME]
    rows = [(str(i + 1), str(c["voxels"]), f"{c['voxels'] * vs3:.4f}", f"{c['apart']} / {len(scene.frames)}",
             "removed" if c["removed"] else "kept (not apart from the moving subject often enough)",
             " – ".join(str(b) for b in c["bounds"])) for i, c in enumerate(shown)]
    parts.append(html_table(rows, header=("component", "voxels", "m³", "frames apart", "", "bounds (m)")))
    if len(shown) < len(scene.components):
        parts.append(f"<p>{len(scene.components) - len(shown)} smaller static components (under "
                     f"{SHOWN_VOLUME * 1000:g} litre each) were kept.</p>")
    if scene.unexplained:
        parts.append(html_table([(k, f"{100 * v:.1f} %") for k, v in scene.unexplained.items()],
                                header=("camera", "silhouette the cleaned hull leaves unexplained")))
    return "\n".join(parts)
