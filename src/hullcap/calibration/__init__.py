"""Calibration readers and writers, and world-frame conversion.

Every reader returns ``list[Camera]`` in hullcap's convention (see :mod:`hullcap.cameras` and
``docs/cameras.md``): metres, right-handed world with z up, ``x_cam = R @ X + t``. Readers that
meet a file in another frame or unit convert it with :func:`transform_world` (a similarity: rotation,
uniform scale, translation), never with a reflection.

Formats (``docs/cameras.md`` has an example of each):

- hullcap ``cameras.json`` (:func:`read_cameras_json` / :func:`write_cameras_json`), exact round trip;
- INRIA-style 3×4 projection matrices, ``<camera>12 numbers</camera>`` (:func:`read_projection_xml`,
  :func:`read_projection_folder`), decomposed by :func:`decompose_projection`; the same as numbers in
  text, KITTI-style ``P0: …`` lines or one file per camera (:func:`read_projection_text`);
- OpenCV FileStorage XML/YAML with ``CameraMatrix``, ``DistortionCoeffs``, ``Rotation``,
  ``Translation`` (:func:`read_opencv_storage`; the Utrecht studio layout: :func:`read_utrecht_folder`);
- EasyMocap ``intri.yml`` + ``extri.yml`` (:func:`read_easymocap` / :func:`write_easymocap`);
- Pose2Sim / anipose ``Calib.toml`` (:func:`read_calib_toml` / :func:`write_calib_toml`);
- Qualisys QTM ``.qca.txt`` XML export (:func:`read_qualisys`);
- Caliscope ``camera_array.toml`` / ``config.toml`` (:func:`read_caliscope`).

:func:`load_cameras` picks the reader from the path. Every input problem raises
:class:`~hullcap.errors.CalibrationError` naming the file (and the camera where there is one).
Image sizes are ``(width, height)`` in pixels throughout.

One module per format family: :mod:`.hullcap_json`, :mod:`.pmatrix`, :mod:`.ptext`, :mod:`.opencv`,
:mod:`.easymocap`, :mod:`.toml`, :mod:`.qualisys`, :mod:`.caliscope`; world frames in :mod:`.world`, an imported rig's unit, world and image sizes in :mod:`.sanity`, the shared checks in :mod:`.checks`,
format detection and :func:`load_cameras` in :mod:`.detect`.
"""

from .world import Z_DOWN_TO_Z_UP, Y_UP_TO_Z_UP, decompose_projection, similarity_transform, transform_world
from .pmatrix import read_projection_xml, read_projection_folder
from .ptext import read_projection_text
from .opencv import read_opencv_storage, read_utrecht_folder
from .easymocap import read_easymocap, read_easymocap_names, write_easymocap
from .toml import read_calib_toml, write_calib_toml
from .qualisys import read_qualisys
from .caliscope import read_caliscope
from .hullcap_json import FORMAT_NAME, FORMAT_VERSION, read_cameras_json, write_cameras_json
from .detect import detect_format, load_cameras
from .sanity import UNITS, UP_AXES, check_rig_scale, match_media_size, turn_up, world_up_warning
from .checks import MAX_CALIBRATION_BYTES, MAX_NODE_ITEMS

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "Z_DOWN_TO_Z_UP",
    "Y_UP_TO_Z_UP",
    "decompose_projection",
    "similarity_transform",
    "transform_world",
    "read_projection_xml",
    "read_projection_folder",
    "read_projection_text",
    "read_opencv_storage",
    "read_utrecht_folder",
    "read_easymocap",
    "read_easymocap_names",
    "write_easymocap",
    "read_calib_toml",
    "write_calib_toml",
    "read_qualisys",
    "read_caliscope",
    "read_cameras_json",
    "write_cameras_json",
    "detect_format",
    "load_cameras",
    "MAX_CALIBRATION_BYTES",
    "MAX_NODE_ITEMS",
    "UNITS",
    "UP_AXES",
    "check_rig_scale",
    "match_media_size",
    "turn_up",
    "world_up_warning",
]
