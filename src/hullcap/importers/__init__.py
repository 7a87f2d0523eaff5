"""Import real capture layouts into hullcap takes (``hullcap import SRC --out TAKE``).

hullcap reads one take format everywhere (``docs/take-format.md``); real recordings are converted
into it once. Two layouts are recognised (:func:`detect_layout`):

``dancer`` — silhouettes and projection matrices (the INRIA 4D repository / GrImage layout)::

    SRC/calibration/<cam>.xml                 3x4 P matrix in <camera>, metres, z up
    SRC/silh_<cam>_<seq>_<frame>.pbm          silhouettes, white = subject (.pgm/.png accepted)
    SRC/actual_images/<cam>_<seq>_<frame>.png colour images (optional; give the image size)

  Frame numbers come from the file names; images are copied to ``images/``.

``video`` — per-camera videos and OpenCV calibrations (the Utrecht studio layout)::

    SRC/camN/config.xml       OpenCV FileStorage, millimetres, checkerboard world with -z up
    SRC/camN/video.avi        the take
    SRC/camN/background.avi   the empty scene

  Frames are decoded with OpenCV, numbered from 0 in the video; masks come from background
  subtraction (:mod:`hullcap.bgsub`) with a threshold measured per camera on its background video;
  the calibration is converted to metres with z up; ``fps`` is the video's.

``media`` — any calibrated multi-camera recording (:mod:`.capture`)::

    SRC/cam01.mp4 ... or SRC/cam01/000001.png ... (also under SRC/videos/, SRC/images/)
    SRC/Calib.toml, intri.yml + extri.yml, *.qca.txt, camera_array.toml, ... (or --calibration)

  Cameras matched to media by name (:mod:`.matching`); silhouettes from ``--masks PATTERN``,
  ``--background`` plates or the optional learned segmenter (:mod:`.silhouettes`).

The importers then drop the mask components that no view-consistent volume supports
(:func:`prune_unsupported`: specks, a lamp stand, a checkerboard that is in the take but not in
the background), unless told not to, and record what they did in ``take.json`` (``source``).
``take.json`` is written last, so an interrupted import never looks like a complete take.

Modules: :mod:`.dancer`, :mod:`.video` and :mod:`.capture` (one per layout; :mod:`.media`,
:mod:`.matching`, :mod:`.silhouettes` for the last), :mod:`.common` (frame selection,
support check), :mod:`.layouts` (detection, :func:`import_take`, and :func:`import_capture`: ``hullcap import``).
"""

from .layouts import LAYOUTS, ImportedTake, detect_layout, import_capture, import_take
from .dancer import import_dancer
from .video import import_video
from .common import prune_unsupported
from .capture import find_calibration, import_media
from .matching import match_cameras, name_key

__all__ = [
    "LAYOUTS",
    "detect_layout",
    "import_take",
    "import_dancer",
    "import_video",
    "prune_unsupported",
    "import_capture",
    "ImportedTake",
    "import_media",
    "find_calibration",
    "match_cameras",
    "name_key",
]
