"""The package's error types.

Every error a user can cause with bad input is a :class:`HullcapError` (or a subclass), whose
message names the file, camera or frame and says what is wrong. The CLI prints the message and
exits with status 2; anything else escaping is a bug.
"""


class HullcapError(Exception):
    """Base class of the errors caused by input (files, parameters), not by bugs."""


class CalibrationError(HullcapError):
    """A calibration file is missing, malformed or describes an impossible camera."""


class TakeError(HullcapError):
    """A take on disk is incomplete or inconsistent (cameras, masks, frames)."""


class MotionError(HullcapError):
    """A motion file (BVH) is malformed or cannot be retargeted."""


class RunMismatchError(HullcapError):
    """A run folder holds a run made with other parameters (or another hullcap's), so it cannot be
    resumed: the message names the parameters that differ."""


class HullcapWarning(UserWarning):
    """Input that can be processed but probably gives a poor result (the message names the frame,
    camera or file); the CLI prints it as ``hullcap CMD: warning: ...`` and goes on."""
