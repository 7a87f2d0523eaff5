"""Reading BVH text: the HIERARCHY (joints, offsets, channels) and the MOTION block (frame values).

Every problem raises :class:`~hullcap.errors.MotionError` naming the file and the line.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import MotionError
from .motion import CANONICAL_CHANNELS, MAX_DEPTH, Motion

# Anything outside these characters cannot be part of a decimal number; rejecting it up front
# keeps float() from accepting "nan", "inf" or "1_000".
_NOT_NUMERIC = re.compile(r"[^0-9eE+\-.\s]")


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
                canon = CANONICAL_CHANNELS.get(ch.lower())
                if canon is None:
                    if ch.upper() in ("JOINT", "END", "}", "{", "OFFSET", "CHANNELS"):
                        raise MotionError(
                            f"{source}:{chn}: joint {name!r} declares {count} channels but lists {len(chans)}"
                        )
                    raise MotionError(f"{source}:{chn}: unknown channel name {ch!r} for joint {name!r}")
                if canon in chans:
                    raise MotionError(f"{source}:{chn}: joint {name!r} repeats channel {canon}")
                chans.append(canon)
            if tk.peek() is not None and CANONICAL_CHANNELS.get(tk.peek().lower()) is not None:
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
