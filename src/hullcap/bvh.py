"""BVH motion files: reading, writing, forward kinematics, frame selection and resampling.

A :class:`Motion` holds a BVH file as it is: the joint hierarchy (names, parents, offsets in the
file's units), each joint's channels in file order and the raw channel values ``(F, C)`` (degrees
for rotations, file units for positions). :func:`read_bvh` / :func:`write_bvh` round-trip it
exactly (floats are written with ``repr``, the shortest text that reads back to the same double).

BVH conventions used here (those of the format's usual readers: Blender, MotionBuilder):

- a joint's local transform is ``T(offset + position channels) @ R``, where ``R`` is the product
  of its rotation channels in file order, e.g. ``Zrotation Yrotation Xrotation`` gives
  ``R = Rz(a) @ Ry(b) @ Rx(c)`` (intrinsic rotations, angles in degrees);
- a joint's global transform is its parent's global transform times its local one.

:func:`fk` returns frames in hullcap's world: metres, right-handed, z up. A y-up BVH (the default,
and what CMU/MotionBuilder files are) rests facing +z with +x on the subject's *left*; the world
rests the body facing +y with +x on the subject's right, so the conversion is the proper rotation
``world = (-x, z, y)`` (180 degrees about the (0, 1, 1) axis), which maps the BVH rest facing onto
the rig's rest facing.
"""

from __future__ import annotations

import math
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import MotionError
from .io_utils import atomic_path

__all__ = [
    "CMU_UNIT",
    "CHANNEL_NAMES",
    "Motion",
    "FKResult",
    "read_bvh",
    "write_bvh",
    "parse_bvh",
    "format_bvh",
    "fk",
    "rest_fk",
    "rest_positions",
    "guess_scale",
    "up_rotation",
    "select_frames",
    "resample",
    "channel_rotations",
]

#: One CMU/ASF length unit in metres (the CMU MotionBuilder BVH files are in these units).
CMU_UNIT = 0.056444

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CANONICAL = {c.lower(): c for c in CHANNEL_NAMES}
_AXIS = {"X": 0, "Y": 1, "Z": 2}

# Anything outside these characters cannot be part of a decimal number; rejecting it up front
# keeps float() from accepting "nan", "inf" or "1_000".
_NOT_NUMERIC = re.compile(r"[^0-9eE+\-.\s]")
_NAME_OK = re.compile(r"^[^\s{}]+$")
#: The deepest joint hierarchy read or written (ROOT at depth 1): a body has a few dozen levels at
#: most, and the parser and writer recurse once per level.
MAX_DEPTH = 256

#: Candidate file units (metres per unit) for :func:`guess_scale`.
_UNIT_CANDIDATES = {
    "m": 1.0,
    "dm": 0.1,
    "cm": 0.01,
    "mm": 0.001,
    "inch": 0.0254,
    "cmu": CMU_UNIT,
}
_TYPICAL_HEIGHT_M = 1.7


@dataclass(eq=False)
class Motion:
    """A BVH file's content.

    names: J joint names (unique); parents: (J,) int, -1 for a root, every parent index smaller
    than its child's (BVH order is depth-first); offsets: (J, 3) float64 joint offsets from the
    parent in file units; channels: per joint a tuple of channel names in file order (any subset
    of :data:`CHANNEL_NAMES`); end_sites: per joint ``None`` or a (3,) end-site offset;
    frame_time: seconds per frame; values: (F, C) float64 raw channel values, C = total number
    of channels, joints' channels concatenated in joint order.
    """

    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[tuple[str, ...]]
    end_sites: list[np.ndarray | None]
    frame_time: float
    values: np.ndarray
    source: str = field(default="<motion>", compare=False)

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


def _canonical_channel(name: str, where: str) -> str:
    c = _CANONICAL.get(str(name).lower())
    if c is None:
        raise MotionError(f"{where}: unknown channel name {name!r} (expected one of {', '.join(CHANNEL_NAMES)})")
    return c


# ---------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------


def read_bvh(path: str | os.PathLike) -> Motion:
    """Read a BVH file. Raises :class:`MotionError` naming the file and line on malformed input."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise MotionError(f"{path}: cannot read BVH file ({e.strerror or e})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return parse_bvh(text, source=str(path))


def parse_bvh(text: str, source: str = "<bvh>") -> Motion:
    """Parse BVH text (see :func:`read_bvh`); ``source`` names the input in error messages."""
    lines = text.splitlines()
    motion_line = None
    for i, line in enumerate(lines):
        if line.strip().upper() == "MOTION":
            motion_line = i
            break
    if motion_line is None:
        raise MotionError(f"{source}: no MOTION section")
    hier = _parse_hierarchy(lines[:motion_line], source)
    bare = [n for n, ch in zip(hier["names"], hier["channels"]) if not ch]
    hint = f" (joints without CHANNELS: {', '.join(bare[:5])}{'…' if len(bare) > 5 else ''})" if bare else ""
    frames, frame_time, values = _parse_motion(lines, motion_line, hier["n_channels"], source, hint)
    try:
        return Motion(
            names=hier["names"],
            parents=hier["parents"],
            offsets=hier["offsets"],
            channels=hier["channels"],
            end_sites=hier["end_sites"],
            frame_time=frame_time,
            values=values,
            source=source,
        )
    except MotionError:
        raise
    except Exception as e:  # pragma: no cover - defensive: shape mistakes are MotionErrors above
        raise MotionError(f"{source}: {e}") from None


class _Tokens:
    """Whitespace tokens with their 1-based line numbers."""

    def __init__(self, lines: Sequence[str], source: str):
        self.items: list[tuple[str, int]] = []
        for n, line in enumerate(lines, start=1):
            # braces may touch other tokens ("JOINT Hips{"), so split them off
            for tok in line.replace("{", " { ").replace("}", " } ").split():
                self.items.append((tok, n))
        self.pos = 0
        self.source = source
        self.last_line = len(lines)

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def line(self) -> int:
        return self.items[self.pos][1] if self.pos < len(self.items) else self.last_line

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise MotionError(f"{self.source}:{self.last_line}: unexpected end of hierarchy, expected {what}")
        tok = self.items[self.pos]
        self.pos += 1
        return tok

    def expect(self, word: str) -> int:
        tok, n = self.next(repr(word))
        if tok.upper() != word.upper():
            raise MotionError(f"{self.source}:{n}: expected {word!r}, found {tok!r}")
        return n

    def number(self, what: str) -> float:
        tok, n = self.next(what)
        return _to_float(tok, f"{self.source}:{n}", what)

    def triple(self, what: str, line: int) -> list[float]:
        """Three numbers on ``line`` (the line of the OFFSET keyword)."""
        vals = []
        for _ in range(3):
            if self.pos >= len(self.items) or self.items[self.pos][1] != line:
                raise MotionError(f"{self.source}:{line}: {what} has {len(vals)} numbers, expected 3")
            vals.append(self.number(what))
        return vals


def _to_float(tok: str, where: str, what: str) -> float:
    if _NOT_NUMERIC.search(tok):
        raise MotionError(f"{where}: bad number {tok!r} for {what}")
    try:
        v = float(tok)
    except ValueError:
        raise MotionError(f"{where}: bad number {tok!r} for {what}") from None
    if not math.isfinite(v):
        raise MotionError(f"{where}: number {tok!r} for {what} is not finite")
    return v


def _parse_hierarchy(lines: Sequence[str], source: str) -> dict:
    tk = _Tokens(lines, source)
    if tk.peek() is None:
        raise MotionError(f"{source}:1: empty hierarchy")
    tk.expect("HIERARCHY")
    out = {"names": [], "parents": [], "offsets": [], "channels": [], "end_sites": [], "n_channels": 0,
           "known": set()}
    if tk.peek() is None or tk.peek().upper() != "ROOT":
        tok = tk.peek()
        raise MotionError(f"{source}:{tk.line()}: expected ROOT, found {tok!r}" if tok else f"{source}: no ROOT joint")
    while tk.peek() is not None:
        tok, n = tk.next("ROOT")
        if tok.upper() != "ROOT":
            raise MotionError(f"{source}:{n}: expected ROOT or MOTION, found {tok!r}")
        _parse_joint(tk, out, parent=-1)
    return out


def _parse_joint(tk: _Tokens, out: dict, parent: int, depth: int = 1) -> None:
    """Parse one joint (its name onwards) and, recursively, its children; ``depth``: ROOT = 1."""
    source = tk.source
    name, n = tk.next("a joint name")
    if depth > MAX_DEPTH:
        raise MotionError(f"{source}:{n}: joint {name!r} is nested {depth} levels deep; a hierarchy may have at "
                          f"most {MAX_DEPTH} (a body has a few dozen)")
    if name in ("{", "}"):
        raise MotionError(f"{source}:{n}: joint without a name")
    if name in out["known"]:
        raise MotionError(f"{source}:{n}: duplicate joint name {name!r}")
    j = len(out["names"])
    out["known"].add(name)
    out["names"].append(name)
    out["parents"].append(parent)
    out["offsets"].append(None)
    out["channels"].append(())
    out["end_sites"].append(None)
    tk.expect("{")
    seen_channels = False
    while True:
        tok, n = tk.next(f"'}}' closing joint {name!r}")
        key = tok.upper()
        if key == "}":
            break
        if key == "OFFSET":
            if out["offsets"][j] is not None:
                raise MotionError(f"{source}:{n}: joint {name!r} has two OFFSET lines")
            out["offsets"][j] = tk.triple(f"OFFSET of {name!r}", n)
        elif key == "CHANNELS":
            if seen_channels:
                raise MotionError(f"{source}:{n}: joint {name!r} has two CHANNELS lines")
            seen_channels = True
            cnt_tok, cn = tk.next("a channel count")
            if not cnt_tok.isdigit():
                raise MotionError(f"{source}:{cn}: bad channel count {cnt_tok!r} for joint {name!r}")
            count = int(cnt_tok)
            chans = []
            for _ in range(count):
                ch, chn = tk.next(f"{count} channel names for joint {name!r}")
                canon = _CANONICAL.get(ch.lower())
                if canon is None:
                    if ch.upper() in ("JOINT", "END", "}", "{", "OFFSET", "CHANNELS"):
                        raise MotionError(
                            f"{source}:{chn}: joint {name!r} declares {count} channels but lists {len(chans)}"
                        )
                    raise MotionError(f"{source}:{chn}: unknown channel name {ch!r} for joint {name!r}")
                if canon in chans:
                    raise MotionError(f"{source}:{chn}: joint {name!r} repeats channel {canon}")
                chans.append(canon)
            if tk.peek() is not None and _CANONICAL.get(tk.peek().lower()) is not None:
                raise MotionError(
                    f"{source}:{tk.line()}: joint {name!r} declares {count} channels but lists more"
                )
            out["channels"][j] = tuple(chans)
            out["n_channels"] += count
        elif key == "JOINT":
            if out["offsets"][j] is None:
                raise MotionError(f"{source}:{n}: joint {name!r} has no OFFSET before its children")
            _parse_joint(tk, out, parent=j, depth=depth + 1)
        elif key == "END":
            tk.expect("Site")
            if out["end_sites"][j] is not None:
                raise MotionError(f"{source}:{n}: joint {name!r} has two End Sites")
            tk.expect("{")
            on = tk.expect("OFFSET")
            out["end_sites"][j] = tk.triple(f"End Site OFFSET of {name!r}", on)
            tk.expect("}")
        else:
            raise MotionError(f"{source}:{n}: unexpected {tok!r} in joint {name!r}")
    if out["offsets"][j] is None:
        raise MotionError(f"{source}:{n}: joint {name!r} has no OFFSET")


def _parse_motion(lines: Sequence[str], motion_line: int, n_channels: int, source: str, hint: str = ""):
    """Parse the MOTION section starting at 0-based line ``motion_line``; ``hint`` ends channel-count
    messages (the joints without CHANNELS, a likely cause)."""
    i = motion_line + 1

    def next_nonblank(i):
        while i < len(lines) and not lines[i].strip():
            i += 1
        return i

    i = next_nonblank(i)
    m = re.match(r"^\s*Frames\s*:\s*(\S+)\s*$", lines[i]) if i < len(lines) else None
    if m is None:
        raise MotionError(f"{source}:{min(i, len(lines) - 1) + 1}: expected 'Frames: N'")
    if not m.group(1).isdigit():
        raise MotionError(f"{source}:{i + 1}: bad frame count {m.group(1)!r}")
    n_frames = int(m.group(1))
    i = next_nonblank(i + 1)
    m = re.match(r"^\s*Frame\s+Time\s*:\s*(\S+)\s*$", lines[i]) if i < len(lines) else None
    if m is None:
        raise MotionError(f"{source}:{min(i, len(lines) - 1) + 1}: expected 'Frame Time: seconds'")
    frame_time = _to_float(m.group(1), f"{source}:{i + 1}", "Frame Time")
    if frame_time <= 0:
        raise MotionError(f"{source}:{i + 1}: Frame Time must be positive, got {frame_time}")
    data_start = i + 1
    rows: list[str] = []
    row_lines: list[int] = []
    for k in range(data_start, len(lines)):
        line = lines[k]
        if line.strip():
            rows.append(line)
            row_lines.append(k + 1)
    if n_channels == 0:
        if rows:
            raise MotionError(f"{source}:{row_lines[0]}: the hierarchy has no channels but frame data follows{hint}")
        return n_frames, frame_time, np.zeros((n_frames, 0))
    if len(rows) < n_frames:
        last = row_lines[-1] if row_lines else data_start
        raise MotionError(
            f"{source}:{last}: truncated motion: 'Frames: {n_frames}' but only {len(rows)} frame lines"
        )
    if len(rows) > n_frames:
        raise MotionError(
            f"{source}:{row_lines[n_frames]}: {len(rows) - n_frames} frame lines beyond 'Frames: {n_frames}'"
        )
    tokens: list[str] = []
    for line, ln in zip(rows, row_lines):
        parts = line.split()
        if len(parts) != n_channels:
            raise MotionError(
                f"{source}:{ln}: frame has {len(parts)} values, the hierarchy declares {n_channels} channels{hint}"
            )
        if _NOT_NUMERIC.search(line):
            bad = next(p for p in parts if _NOT_NUMERIC.search(p))
            raise MotionError(f"{source}:{ln}: bad number {bad!r} in frame data")
        tokens.extend(parts)
    try:
        values = np.array(tokens, dtype=np.float64).reshape(n_frames, n_channels)
    except ValueError:
        # find the offending token for the message
        for line, ln in zip(rows, row_lines):
            for p in line.split():
                try:
                    float(p)
                except ValueError:
                    raise MotionError(f"{source}:{ln}: bad number {p!r} in frame data") from None
        raise MotionError(f"{source}: bad frame data") from None  # pragma: no cover
    if not np.all(np.isfinite(values)):
        r = int(np.flatnonzero(~np.all(np.isfinite(values), axis=1))[0])
        raise MotionError(f"{source}:{row_lines[r]}: frame data out of the float range")
    return n_frames, frame_time, values


# ---------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------


def _num(x: float) -> str:
    # repr of a Python float is the shortest string that parses back to the same double
    return repr(float(x))


def format_bvh(motion: Motion) -> str:
    """The BVH text of ``motion`` (tabs for indentation, floats at repr precision)."""
    for name in motion.names:
        if not _NAME_OK.match(name):
            raise MotionError(f"{motion.source}: joint name {name!r} cannot be written to BVH (whitespace or braces)")
    if not np.all(np.isfinite(motion.values)):
        raise MotionError(f"{motion.source}: motion values are not all finite; cannot write BVH")
    children: list[list[int]] = [[] for _ in motion.names]
    for j, p in enumerate(motion.parents):
        if p >= 0:
            children[p].append(j)
    out = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        ind = "\t" * depth
        kind = "ROOT" if motion.parents[j] < 0 else "JOINT"
        out.append(f"{ind}{kind} {motion.names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET " + " ".join(_num(v) for v in motion.offsets[j]))
        ch = motion.channels[j]
        if ch:
            out.append(f"{ind}\tCHANNELS {len(ch)} " + " ".join(ch))
        for c in children[j]:
            emit(c, depth + 1)
        e = motion.end_sites[j]
        if e is not None:
            out.append(f"{ind}\tEnd Site")
            out.append(f"{ind}\t{{")
            out.append(f"{ind}\t\tOFFSET " + " ".join(_num(v) for v in e))
            out.append(f"{ind}\t}}")
        out.append(f"{ind}}}")

    for r in np.flatnonzero(motion.parents < 0):
        emit(int(r), 0)
    out.append("MOTION")
    out.append(f"Frames: {motion.n_frames}")
    out.append(f"Frame Time: {_num(motion.frame_time)}")
    for row in motion.values.tolist():
        out.append(" ".join(map(repr, row)))
    return "\n".join(out) + "\n"


def write_bvh(path: str | os.PathLike, motion: Motion) -> None:
    """Write ``motion`` to ``path`` atomically (temporary file beside it, then ``os.replace``)."""
    text = format_bvh(motion)
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)


# ---------------------------------------------------------------------------------------------
# rotations
# ---------------------------------------------------------------------------------------------


def _axis_rotations(axis: int, deg: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations by ``deg`` degrees about coordinate axis ``axis``."""
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    i, k = (axis + 1) % 3, (axis + 2) % 3
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., k, k] = c
    R[..., i, k] = -s
    R[..., k, i] = s
    return R


def channel_rotations(motion: Motion, values: np.ndarray | None = None) -> np.ndarray:
    """(F, J, 3, 3) local joint rotations from the rotation channels (identity where none)."""
    vals = motion.values if values is None else np.asarray(values, dtype=np.float64)
    F = vals.shape[0]
    R = np.broadcast_to(np.eye(3), (F, motion.n_joints, 3, 3)).copy()
    starts = motion.channel_starts
    for j, ch in enumerate(motion.channels):
        Rj = None
        for k, name in enumerate(ch):
            if name.endswith("rotation"):
                Ra = _axis_rotations(_AXIS[name[0]], vals[:, starts[j] + k])
                Rj = Ra if Rj is None else Rj @ Ra
        if Rj is not None:
            R[:, j] = Rj
    return R


def _local_translations(motion: Motion, values: np.ndarray) -> np.ndarray:
    """(F, J, 3) local translations: offset plus position channels (file units)."""
    F = values.shape[0]
    t = np.broadcast_to(motion.offsets, (F, motion.n_joints, 3)).copy()
    starts = motion.channel_starts
    for j, ch in enumerate(motion.channels):
        for k, name in enumerate(ch):
            if name.endswith("position"):
                t[:, j, _AXIS[name[0]]] += values[:, starts[j] + k]
    return t


def up_rotation(up: str = "y") -> np.ndarray:
    """(3, 3) proper rotation from BVH axes to the world (z up, rest facing +y, x = subject's right).

    ``up="y"``: ``world = (-x, z, y)``; ``up="z"``: identity (the file is already z up).
    """
    if up == "y":
        return np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    if up == "z":
        return np.eye(3)
    raise MotionError(f"unknown up axis {up!r} (expected 'y' or 'z')")


# ---------------------------------------------------------------------------------------------
# forward kinematics
# ---------------------------------------------------------------------------------------------


class FKResult(NamedTuple):
    """Forward kinematics in the world (metres, z up).

    frames: (F, J, 4, 4) rigid joint frames; each maps a point given in the joint's local BVH
    axes, in metres, to world metres (so a child sits at ``frames[p] @ [scale * offset, 1]``);
    the translation column is the joint's world position.
    end_sites: (F, J, 3) world end-site positions, NaN for joints without one.
    scale: the units-to-metres factor used.
    """

    frames: np.ndarray
    end_sites: np.ndarray
    scale: float

    @property
    def positions(self) -> np.ndarray:
        """(F, J, 3) world joint positions."""
        return self.frames[..., :3, 3]


def rest_positions(motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """Joint (J, 3) and end-site (J, 3, NaN where none) positions at rest, file units and axes."""
    pos = np.zeros((motion.n_joints, 3))
    ends = np.full((motion.n_joints, 3), np.nan)
    for j, p in enumerate(motion.parents):
        pos[j] = motion.offsets[j] + (pos[p] if p >= 0 else 0.0)
        if motion.end_sites[j] is not None:
            ends[j] = pos[j] + motion.end_sites[j]
    return pos, ends


def guess_scale(motion: Motion, up: str = "y") -> float:
    """Guess the file's length unit (metres per unit) from the rest skeleton's height.

    The candidate units are m, dm, cm, mm, inch and the CMU unit; the one that makes the rest
    skeleton's extent along the up axis (joints and end sites) closest, in ratio, to 1.7 m wins.
    Heights between about 1.1 and 2.6 m come out right for every pair of candidates.
    """
    pos, ends = rest_positions(motion)
    pts = np.concatenate([pos, ends[np.all(np.isfinite(ends), axis=1)]])
    ax = 1 if up == "y" else 2
    h = float(pts[:, ax].max() - pts[:, ax].min())
    if not h > 0:
        raise MotionError(f"{motion.source}: the rest skeleton is flat along the up axis; give scale explicitly")
    best = min(_UNIT_CANDIDATES.values(), key=lambda u: abs(math.log(h * u / _TYPICAL_HEIGHT_M)))
    return float(best)


def fk(
    motion: Motion, *, scale: float | None = None, up: str = "y", values: np.ndarray | None = None
) -> FKResult:
    """Global joint frames for every frame, in world metres, z up (see :class:`FKResult`).

    scale: metres per file unit (``CMU_UNIT`` for CMU files); None guesses it (:func:`guess_scale`).
    up: the file's up axis, "y" (BVH default) or "z". values: (F, C) channel values to use
    instead of ``motion.values`` (e.g. zeros for the rest pose).
    Vectorized over frames: the loop runs over joints only.
    """
    C = up_rotation(up)
    s = guess_scale(motion, up) if scale is None else float(scale)
    if not (math.isfinite(s) and s > 0):
        raise MotionError(f"{motion.source}: scale must be a positive number, got {scale}")
    vals = motion.values if values is None else np.asarray(values, dtype=np.float64)
    if vals.ndim != 2 or vals.shape[1] != motion.n_channels:
        raise MotionError(f"{motion.source}: values of shape {vals.shape} do not match {motion.n_channels} channels")
    F, J = vals.shape[0], motion.n_joints
    Rl = channel_rotations(motion, vals)
    tl = _local_translations(motion, vals) * s
    Rg = np.empty((F, J, 3, 3))
    pg = np.empty((F, J, 3))
    for j, p in enumerate(motion.parents):
        if p < 0:
            Rg[:, j] = C @ Rl[:, j]
            pg[:, j] = tl[:, j] @ C.T
        else:
            Rg[:, j] = Rg[:, p] @ Rl[:, j]
            pg[:, j] = pg[:, p] + np.einsum("fab,fb->fa", Rg[:, p], tl[:, j])
    frames = np.zeros((F, J, 4, 4))
    frames[..., :3, :3] = Rg
    frames[..., :3, 3] = pg
    frames[..., 3, 3] = 1.0
    ends = np.full((F, J, 3), np.nan)
    for j, e in enumerate(motion.end_sites):
        if e is not None:
            ends[:, j] = pg[:, j] + Rg[:, j] @ (s * e)
    return FKResult(frames, ends, s)


def rest_fk(motion: Motion, *, scale: float | None = None, up: str = "y") -> FKResult:
    """FK of the rest pose (all channels zero): one frame, shapes (1, J, 4, 4) and (1, J, 3)."""
    return fk(motion, scale=scale, up=up, values=np.zeros((1, motion.n_channels)))


# ---------------------------------------------------------------------------------------------
# frame selection and resampling
# ---------------------------------------------------------------------------------------------


def select_frames(motion: Motion, start: int | None = None, stop: int | None = None, step: int = 1) -> Motion:
    """Frames ``start:stop:step`` (Python slice semantics, negative indices count from the end).

    The frame time becomes ``step * frame_time``. Raises MotionError when nothing is selected.
    """
    if step is None:
        step = 1
    if int(step) < 1:
        raise MotionError(f"{motion.source}: frame step must be >= 1, got {step}")
    idx = np.arange(motion.n_frames)[slice(start, stop, int(step))]
    if idx.size == 0:
        raise MotionError(
            f"{motion.source}: frames {start}:{stop} select nothing from {motion.n_frames} frames"
        )
    return motion.copy(values=motion.values[idx], frame_time=motion.frame_time * int(step))


def _euler_seq(ch: tuple[str, ...], start: int) -> tuple[str, list[int]] | None:
    """The scipy intrinsic sequence ('ZYX') and columns of a joint's 3 rotation channels, if any."""
    rot = [(k, name[0]) for k, name in enumerate(ch) if name.endswith("rotation")]
    if len(rot) != 3:
        return None
    seq = "".join(a for _, a in rot)
    return seq, [start + k for k, _ in rot]


def _quat_slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Slerp of (N, 4) unit quaternions (x, y, z, w) by (N,) fractions, shortest arc."""
    d = np.sum(q0 * q1, axis=1)
    q1 = np.where(d[:, None] < 0, -q1, q1)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    sin_t = np.sin(theta)
    small = sin_t < 1e-9
    safe = np.where(small, 1.0, sin_t)
    w0 = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    w1 = np.where(small, u, np.sin(u * theta) / safe)
    q = w0[:, None] * q0 + w1[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _nearest_euler(rot: Rotation, seq: str, ref: np.ndarray) -> np.ndarray:
    """Euler angles (N, 3) radians of ``rot`` in ``seq``, the equivalent set nearest ``ref``.

    Each rotation has two Euler triples (and 2*pi shifts); picking the one closest to the
    interpolated input angles keeps written channels continuous instead of jumping at +-180.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gimbal-lock warnings: the rotation is still exact
        e = rot.as_euler(seq, degrees=False)
    proper = seq[0] == seq[2]
    alt = e.copy()
    alt[:, 0] += np.pi
    alt[:, 1] = -e[:, 1] if proper else np.pi - e[:, 1]
    alt[:, 2] += np.pi
    best = None
    best_cost = None
    for cand in (e, alt):
        shifted = cand + 2 * np.pi * np.round((ref - cand) / (2 * np.pi))
        cost = np.sum((shifted - ref) ** 2, axis=1)
        if best is None:
            best, best_cost = shifted, cost
        else:
            take = cost < best_cost
            best = np.where(take[:, None], shifted, best)
            best_cost = np.minimum(cost, best_cost)
    return best


def resample(motion: Motion, fps: float) -> Motion:
    """The motion sampled at ``fps`` frames per second over the same time span.

    New frame k is at time k / fps (frame 0 at time 0, the last one not after the last input
    frame, give or take 1 % of an output frame, which then takes the last input frame). Joints with three rotation channels are interpolated by quaternion slerp and
    written back as Euler angles in their own channel order, choosing the equivalent angles
    nearest the input's (so curves stay continuous); other rotation channels (one or two per
    joint) and all position channels are interpolated linearly. Input frames that fall exactly
    on an output time are reproduced to rounding.
    """
    fps = float(fps)
    if not (math.isfinite(fps) and fps > 0):
        raise MotionError(f"{motion.source}: fps must be a positive number, got {fps}")
    F = motion.n_frames
    if F == 0:
        raise MotionError(f"{motion.source}: cannot resample a motion with no frames")
    if abs(fps * motion.frame_time - 1.0) < 1e-12:
        return motion.copy()
    duration = (F - 1) * motion.frame_time
    # a 1 % frame slack: files round the frame time (CMU: .0083333 for 1/120 s), which would
    # otherwise drop the last output frame of an exact multiple
    n_out = int(math.floor(duration * fps + 0.01)) + 1
    t = np.arange(n_out) / fps
    x = t / motion.frame_time  # position in input frames
    i0 = np.clip(np.floor(x + 1e-9).astype(np.int64), 0, F - 1)
    u = np.clip(x - i0, 0.0, 1.0)
    u[np.abs(u) < 1e-9] = 0.0
    i1 = np.minimum(i0 + 1, F - 1)
    V = motion.values
    out = V[i0] * (1.0 - u[:, None]) + V[i1] * u[:, None]  # linear for every channel first
    starts = motion.channel_starts
    for j, ch in enumerate(motion.channels):
        es = _euler_seq(ch, int(starts[j]))
        if es is None:
            continue
        seq, cols = es
        ang = np.deg2rad(V[:, cols])
        unwrapped = np.unwrap(ang, axis=0)
        ref = unwrapped[i0] * (1.0 - u[:, None]) + unwrapped[i1] * u[:, None]
        q = Rotation.from_euler(seq, ang, degrees=False).as_quat()
        qi = _quat_slerp(q[i0], q[i1], u)
        e = _nearest_euler(Rotation.from_quat(qi), seq, ref)
        out[:, cols] = np.rad2deg(e)
        # input frames that land on an output time keep their values (no Euler round trip)
        exact = u == 0.0
        out[np.ix_(exact, cols)] = V[np.ix_(i0[exact], cols)]
    return motion.copy(values=out, frame_time=1.0 / fps)
