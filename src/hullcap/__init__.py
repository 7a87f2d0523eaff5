"""hullcap: markerless human motion capture and surface estimation from multi-view silhouettes.

Conventions (stated once, used everywhere; see docs/cameras.md):
metres, right-handed world with z up, OpenCV pinhole cameras (``x_cam = R @ X + t``),
pixel centres at integer coordinates, masks are ``bool`` arrays of shape ``(height, width)``.
"""

import os as _os

# hullcap's BLAS calls are small (3x3 to a few thousand x 43); on a busy few-core machine
# OpenBLAS's thread pool makes them many times slower (benchmarks/RESULTS.md), and the hot loops are numba's.
# Effective only when hullcap is imported before numpy; set the variable yourself to override.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"

from .errors import HullcapError  # noqa: F401
