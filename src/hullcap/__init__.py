"""hullcap: markerless human motion capture and surface estimation from multi-view silhouettes.

Conventions (stated once, used everywhere; see docs/cameras.md):
metres, right-handed world with z up, OpenCV pinhole cameras (``x_cam = R @ X + t``),
pixel centres at integer coordinates, masks are ``bool`` arrays of shape ``(height, width)``.
"""

__version__ = "0.1.0"

from .errors import HullcapError  # noqa: F401
