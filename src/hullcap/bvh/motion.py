"""The :class:`Motion` container (a BVH file as it is) and the channel and unit constants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import MotionError

#: One CMU/ASF length unit in metres (the CMU MotionBuilder BVH files are in these units).
CMU_UNIT = 0.056444

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
CANONICAL_CHANNELS = {c.lower(): c for c in CHANNEL_NAMES}


#: The deepest joint hierarchy read or written (ROOT at depth 1): a body has a few dozen levels at
#: most, and the parser and writer recurse once per level.
MAX_DEPTH = 256


@dataclass(eq=False)
class Motion:
    """A BVH file's content.

    names: J joint names (unique); parents: (J,) int, -1 for a root, every parent index smaller
    than its child's (BVH order is depth-first); offsets: (J, 3) float64 joint offsets from the
    parent in file units; channels: per joint a tuple of channel names in file order (any subset
    of :data:`CHANNEL_NAMES`); end_sites: per joint ``None`` or a (3,) end-site offset;
    frame_time: seconds per frame; values: (F, C) float64 raw channel values, C = total number
    of channels, joints' channels concatenated in joint order; position_replaces: (J,) bool,
    the non-root joints whose position channels replace their OFFSET rather than add to it
    (None: decided from the first frame, :func:`position_replaces`).
    """

    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[tuple[str, ...]]
    end_sites: list[np.ndarray | None]
    frame_time: float
    values: np.ndarray
    source: str = field(default="<motion>", compare=False)
    position_replaces: np.ndarray | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        self.names = [str(n) for n in self.names]
        self.parents = np.asarray(self.parents, dtype=np.int64).reshape(-1)
        self.offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)
        self.channels = [tuple(_canonical_channel(c, self.source) for c in ch) for ch in self.channels]
        self.end_sites = [None if e is None else np.asarray(e, dtype=np.float64).reshape(3) for e in self.end_sites]
        self.frame_time = float(self.frame_time)
        self.values = np.asarray(self.values, dtype=np.float64)
        j = len(self.names)
        where = self.source
        if j == 0:
            raise MotionError(f"{where}: a motion needs at least one joint")
        if len(set(self.names)) != j:
            dup = sorted({n for n in self.names if self.names.count(n) > 1})
            raise MotionError(f"{where}: duplicate joint names {dup}")
        if self.parents.shape != (j,) or self.offsets.shape != (j, 3):
            raise MotionError(f"{where}: parents/offsets do not match the {j} joint names")
        if len(self.channels) != j or len(self.end_sites) != j:
            raise MotionError(f"{where}: channels/end_sites do not match the {j} joint names")
        depth = np.ones(j, np.int64)
        for i, p in enumerate(self.parents):
            if not (p == -1 or 0 <= p < i):
                raise MotionError(f"{where}: joint {self.names[i]!r} has parent index {p}; parents must come first")
            if p >= 0:
                depth[i] = depth[p] + 1
                if depth[i] > MAX_DEPTH:
                    raise MotionError(f"{where}: joint {self.names[i]!r} is {depth[i]} levels deep; a hierarchy "
                                      f"may have at most {MAX_DEPTH}")
        for i, ch in enumerate(self.channels):
            if len(set(ch)) != len(ch):
                raise MotionError(f"{where}: joint {self.names[i]!r} repeats a channel: {' '.join(ch)}")
        if self.values.ndim == 1 and self.n_channels == 0:
            self.values = self.values.reshape(-1, 0)
        if self.values.ndim != 2 or self.values.shape[1] != self.n_channels:
            raise MotionError(
                f"{where}: values have shape {self.values.shape}, expected (frames, {self.n_channels})"
            )
        if not (math.isfinite(self.frame_time) and self.frame_time > 0):
            raise MotionError(f"{where}: frame time must be a positive number, got {self.frame_time}")
        if not np.all(np.isfinite(self.offsets)):
            raise MotionError(f"{where}: offsets must be finite")
        if self.position_replaces is None:
            self.position_replaces = position_replaces(self)
        self.position_replaces = np.asarray(self.position_replaces, dtype=bool).reshape(-1)
        if self.position_replaces.shape != (j,):
            raise MotionError(f"{where}: position_replaces must have one flag per joint ({j})")

    # -- shape helpers -------------------------------------------------------------------------
    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def n_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def n_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def channel_starts(self) -> np.ndarray:
        """(J,) index of each joint's first column in ``values``."""
        counts = np.array([len(c) for c in self.channels], dtype=np.int64)
        return np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)

    def joint_index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise MotionError(f"{self.source}: no joint named {name!r}") from None

    def column(self, joint: str | int, channel: str) -> int:
        """Column of ``values`` holding ``channel`` of ``joint`` (name or index)."""
        j = self.joint_index(joint) if isinstance(joint, str) else int(joint)
        ch = _canonical_channel(channel, self.source)
        if ch not in self.channels[j]:
            raise MotionError(f"{self.source}: joint {self.names[j]!r} has no {ch} channel")
        return int(self.channel_starts[j] + self.channels[j].index(ch))

    def children(self, j: int) -> list[int]:
        return [int(c) for c in np.flatnonzero(self.parents == j)]

    def copy(self, *, values: np.ndarray | None = None, frame_time: float | None = None) -> "Motion":
        """A deep copy, optionally with new ``values`` / ``frame_time``."""
        return Motion(
            names=list(self.names),
            parents=self.parents.copy(),
            offsets=self.offsets.copy(),
            channels=list(self.channels),
            end_sites=[None if e is None else e.copy() for e in self.end_sites],
            frame_time=self.frame_time if frame_time is None else frame_time,
            values=(self.values if values is None else values).copy(),
            source=self.source,
            position_replaces=self.position_replaces.copy(),
        )

    def equals(self, other: "Motion") -> bool:
        """Exact equality of everything but ``source``."""
        if not isinstance(other, Motion):
            return False
        if self.names != other.names or self.channels != other.channels:
            return False
        if not (np.array_equal(self.parents, other.parents) and np.array_equal(self.offsets, other.offsets)):
            return False
        for a, b in zip(self.end_sites, other.end_sites):
            if (a is None) != (b is None) or (a is not None and not np.array_equal(a, b)):
                return False
        return self.frame_time == other.frame_time and np.array_equal(self.values, other.values)


#: A non-root joint's first-frame position channels within this fraction of its OFFSET's length
#: of the OFFSET replace it: exporters that give every joint position channels write the joint's
#: translation there (the OFFSET again), where an additive channel holds a small displacement.
REPLACE_TOLERANCE = 0.1


def position_replaces(motion: Motion) -> np.ndarray:
    """(J,) bool: the non-root joints whose position channels replace their OFFSET.

    The rule: a joint with a parent, a non-zero OFFSET and position channels whose values in the
    first frame lie within :data:`REPLACE_TOLERANCE` of the OFFSET (on the axes it has) uses the
    channel values as its local translation; every other joint adds them to the OFFSET (the BVH
    convention, and the root always). No frames: nothing replaces.
    """
    out = np.zeros(motion.n_joints, dtype=bool)
    if motion.values.shape[0] == 0:
        return out
    starts = [0] + list(np.cumsum([len(c) for c in motion.channels])[:-1])
    for j, ch in enumerate(motion.channels):
        axes = [(k, "XYZ".index(c[0])) for k, c in enumerate(ch) if c.endswith("position")]
        size = float(np.linalg.norm(motion.offsets[j]))
        if motion.parents[j] < 0 or not axes or not size > 0:
            continue
        v0 = motion.values[0, [starts[j] + k for k, _ in axes]]
        gap = float(np.linalg.norm(v0 - motion.offsets[j, [a for _, a in axes]]))
        out[j] = gap <= REPLACE_TOLERANCE * size
    return out


def _canonical_channel(name: str, where: str) -> str:
    c = CANONICAL_CHANNELS.get(str(name).lower())
    if c is None:
        raise MotionError(f"{where}: unknown channel name {name!r} (expected one of {', '.join(CHANNEL_NAMES)})")
    return c
