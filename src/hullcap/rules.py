"""Value rules: the accepted type and range of a parameter, declared once and applied both to the
options tree (:mod:`hullcap.config`) and to command-line numbers (argparse ``type=`` helpers).

A :class:`Rule` turns a value into the value the code is given (:meth:`Rule.coerce`) or raises
:class:`Invalid`; :meth:`Rule.expected` says in words what it accepts, so that every message
states the accepted type and range. Rules never import the heavy modules: the CLI builds its
parsers from them.
"""

from __future__ import annotations

import argparse
import json
import math
import numbers
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Invalid", "Rule", "show", "key_name", "between", "choice", "numbers_list", "JOINTS", "SEED", "VOXEL_SIZE",
           "TOLERANCE_PX", "positive_int", "nonneg_int", "positive_float", "nonneg_float", "seed", "voxel_size",
           "tolerance_px", "port", "SUBJECT_HEIGHT", "subject_height"]


class Invalid(ValueError):
    """A value a rule rejects; ``hint`` (may be empty) is appended to the rule's expectation."""

    def __init__(self, hint: str = ""):
        super().__init__(hint)
        self.hint = hint


def _is_bool(v) -> bool:
    return isinstance(v, (bool, np.bool_))


def _num(x) -> str:
    """A bound as written in a message: 2**k for large powers of two, else its shortest form."""
    if x == math.tau:
        return "2*pi"
    if isinstance(x, int) and x >= 2**20 and x & (x - 1) == 0:
        return f"2**{x.bit_length() - 1}"
    return f"{x:g}" if isinstance(x, float) else str(x)


_BARE = re.compile(r"[A-Za-z0-9_-]{1,60}")


def key_name(k) -> str:
    """A section or key name as TOML writes it: bare, or quoted (escapes keep the message one line)."""
    k = str(k)
    return k if _BARE.fullmatch(k) else show(k, 40)


def show(v, budget: int = 60) -> str:
    """``v`` as TOML writes it (strings quoted, true/false, nan/inf, [lists], {tables}), cut to about
    ``budget`` characters: messages quote the value found."""
    if isinstance(v, str):
        s = json.dumps(v[:budget], ensure_ascii=False) + ("…" if len(v) > budget else "")
    elif _is_bool(v):
        s = "true" if v else "false"
    elif isinstance(v, numbers.Integral):
        s = str(int(v)) if int(v).bit_length() <= 128 else f"<a {int(v).bit_length()}-bit integer>"
    elif isinstance(v, numbers.Real):
        f = float(v)
        s = ("nan" if math.isnan(f) else ("inf" if f > 0 else "-inf")) if not math.isfinite(f) else repr(f)
    elif isinstance(v, np.ndarray) and v.ndim == 0:
        s = show(v.item(), budget)
    elif isinstance(v, (list, tuple, np.ndarray)):
        items = list(v[:8])
        s = "[" + ", ".join(show(x, budget // 2) for x in items) + (", …" if len(v) > 8 else "") + "]"
    elif isinstance(v, dict):
        items = list(v.items())[:6]
        s = "{" + ", ".join(f"{key_name(k)} = {show(x, budget // 2)}" for k, x in items) + (", …" if len(v) > 6 else "") + "}"
    elif v is None:
        s = "none"
    elif hasattr(v, "isoformat"):
        s = v.isoformat()
    else:
        s = type(v).__name__
    return s if len(s) <= budget + 2 else s[:budget] + "…"


@dataclass(frozen=True)
class Rule:
    """One parameter's accepted values.

    kind: "int" (an integer; a float without fraction is taken as that integer; never a bool or
    string), "float" (a real number, ints accepted and passed as given; never NaN), "bool" (a
    real boolean), "choice" (one of ``choices``), "floats" (a list of ``length`` floats, each in
    the range), "joints" ("auto", "truth", "groundtruth" or an existing file). lo/hi: bounds
    (None: none), lo_open/hi_open: strict; off: one more accepted value outside the range (a
    switch-off value); inf: +inf accepted (it disables); optional: None accepted (library
    callers; TOML has no null); unit: the unit named in the message; hint: extra words for a
    rejected value (e.g. a unit mix-up).
    """

    kind: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple = ()
    off: float | None = None
    inf: bool = False
    length: int | None = None
    optional: bool = False
    unit: str = ""
    hint: Callable | None = None

    # ------------------------------------------------------------------ words
    def _range(self, name: str) -> str:
        lo = None if self.lo is None else f"{_num(self.lo)} {'<' if self.lo_open else '<='} "
        hi = None if self.hi is None else f" {'<' if self.hi_open else '<='} {_num(self.hi)}"
        if lo and hi:
            return f" {lo}{name}{hi}"
        if lo:
            return f" {'>' if self.lo_open else '>='} {_num(self.lo)}"
        if hi:
            return f" {'<' if self.hi_open else '<='} {_num(self.hi)}"
        return ""

    def expected(self, name: str = "value") -> str:
        """What the rule accepts, in words: "an integer 0 <= seed < 2**32"."""
        unit = f" ({self.unit})" if self.unit else ""
        if self.kind == "bool":
            return "true or false (a boolean, not a string or number)"
        if self.kind == "choice":
            return "one of " + ", ".join(json.dumps(c) for c in self.choices)
        if self.kind == "joints":
            return '"auto", "truth" or the path of an existing joints JSON file'
        finite = "finite " if self.inf is False and (self.lo is None or self.hi is None) else ""
        if self.kind == "int":
            text = f"an integer{self._range(name)}"
        elif self.kind == "float":
            text = f"a {finite}number{self._range(name)}"
        else:
            n = f"{self.length} " if self.length else ""
            return f"a list of {n}{finite}numbers, each{self._range('x')}{unit}"
        if self.off is not None:
            text = f"{_num(self.off)} (off) or {text}"
        if self.inf:
            text += " (inf: off)"
        return text + unit

    # ------------------------------------------------------------------ checks
    def _in_range(self, x) -> bool:
        if self.off is not None and x == self.off:
            return True
        if isinstance(x, float) and math.isnan(x):
            return False
        if isinstance(x, float) and math.isinf(x) and not (self.inf and x > 0):
            return False
        if self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo):
            return False
        if self.hi is not None and not (self.inf and x == math.inf) and (x >= self.hi if self.hi_open else x > self.hi):
            return False
        return True

    def _number(self, v):
        """``v`` as the number the code gets, or Invalid when it is no number of this kind."""
        if _is_bool(v) or not isinstance(v, numbers.Real):
            raise Invalid()
        if self.kind == "int":
            if isinstance(v, numbers.Integral):
                return int(v)
            f = float(v)
            if not (math.isfinite(f) and f.is_integer()):
                raise Invalid()
            return int(f)
        if isinstance(v, (int, float)):
            return v  # passed on as given: an int stays an int, as before validation
        return int(v) if isinstance(v, numbers.Integral) else float(v)

    def coerce(self, v):
        """The value the code is given for ``v`` (numpy scalars become Python numbers, an integral
        float an int for an int rule), or :class:`Invalid`."""
        try:
            return self._coerce(v)
        except Invalid as exc:
            if self.hint is not None and not exc.hint:
                raise Invalid(self.hint(v) or "") from None
            raise

    def _coerce(self, v):
        if v is None and self.optional:
            return None
        if self.kind == "bool":
            if not _is_bool(v):
                raise Invalid()
            return bool(v)
        if self.kind == "choice":
            if not (isinstance(v, str) and v in self.choices):
                raise Invalid()
            return v
        if self.kind == "joints":
            return _joints(v)
        if self.kind == "floats":
            if not isinstance(v, (list, tuple, np.ndarray)) or (isinstance(v, np.ndarray) and v.ndim != 1) or (
                    self.length is not None and len(v) != self.length):
                raise Invalid()
            out = [float(self._number(x)) for x in v]
            if not all(self._in_range(x) for x in out):
                raise Invalid()
            return out
        x = self._number(v)
        if not self._in_range(x):
            raise Invalid()
        return x

    # ------------------------------------------------------------------ argparse
    def argtype(self, name: str = "value") -> Callable[[str], object]:
        """An argparse ``type=``: the text parsed as this rule's kind and checked; the error
        (``argument --OPT: expected ..., got 'TEXT'``) names the accepted range."""

        def parse(text: str):
            try:
                return self.coerce(_parse_number(text, self.kind))
            except (ValueError, OverflowError) as exc:
                hint = exc.hint if isinstance(exc, Invalid) else (self.hint(text) if self.hint else "")
                raise argparse.ArgumentTypeError(
                    f"expected {self.expected(name)}, got {text!r}{' ' + hint if hint else ''}") from None

        parse.__name__ = name
        return parse


def _parse_number(text: str, kind: str):
    """A command-line number: an integer's text, or a float's (an integral one passes an int rule,
    as in the config)."""
    if kind == "int":
        try:
            return int(text)
        except ValueError:
            pass
    return float(text)


def _joints(v):
    if not isinstance(v, (str, Path)):
        raise Invalid()
    if str(v) in ("auto", "truth", "groundtruth"):
        return str(v)
    try:
        ok = Path(v).is_file()
    except (OSError, ValueError):  # a name the file system cannot hold (NUL byte, too long)
        ok = False
    if not ok:
        raise Invalid(f"({v} is not a file)")
    return str(v)


def between(lo=None, hi=None, *, lo_open: bool = False, hi_open: bool = False, **kw) -> dict:
    """A range for :data:`hullcap.config.RANGES` (kind comes from the parameter's type)."""
    return dict(lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, **kw)


def choice(*values: str) -> dict:
    return dict(kind="choice", choices=tuple(values))


def numbers_list(length: int, lo=None, hi=None) -> dict:
    return dict(kind="floats", length=length, lo=lo, hi=hi)


_UNIT = re.compile(r"^\s*([-+0-9.eE]+)\s*(mm|cm|m)\s*$")


def _voxel_hint(v) -> str:
    """Words for a voxel size given in centimetres or millimetres, or as text with its unit."""
    if isinstance(v, str):
        m = _UNIT.match(v)
        if not m:
            return ""
        try:
            x = float(m.group(1)) * {"mm": 1e-3, "cm": 1e-2, "m": 1.0}[m.group(2)]
        except ValueError:
            return ""
        return f"(write the number of metres without a unit: {x:g} for {v.strip()})"
    if _is_bool(v) or not isinstance(v, numbers.Real):
        return ""
    x = float(v)
    if not (math.isfinite(x) and x > VOXEL_SIZE.hi):
        return ""
    cands = [f"{x * f:g} for {x:g} {u}" for u, f in (("cm", 1e-2), ("mm", 1e-3))
             if VOXEL_SIZE.lo <= x * f <= VOXEL_SIZE.hi]
    return f"(did you mean {' or '.join(cands)}?)" if cands else ""


#: the run's seed: every random step is seeded from it (numpy's seeds; 32 bits as numpy's legacy ones)
SEED = Rule("int", lo=0, hi=2**32, hi_open=True)
#: voxel edge in metres: a body's parts are a few centimetres to two metres across, so voxels
#: above the upper bound carve nothing and below the lower one exhaust memory
VOXEL_SIZE = Rule("float", lo=0.001, hi=0.2, unit="metres", hint=_voxel_hint)
#: the carving's silhouette tolerance (pixels); beyond a few pixels the hull loses its shape
TOLERANCE_PX = Rule("float", lo=0.0, hi=100.0, unit="pixels")
def _height_hint(v) -> str:
    """Words for a height given in centimetres or millimetres."""
    if _is_bool(v) or not isinstance(v, numbers.Real) or not math.isfinite(float(v)):
        return ""
    x = float(v)
    for unit, f in (("cm", 1e-2), ("mm", 1e-3)):
        if SUBJECT_HEIGHT.lo <= x * f <= SUBJECT_HEIGHT.hi:
            return f"(did you mean {x * f:g} for {x:g} {unit}?)"
    return ""


#: the subject's standing height (metres; 0: read from the hull): a person's, children included
SUBJECT_HEIGHT = Rule("float", lo=0.8, hi=2.5, off=0.0, unit="metres", hint=_height_hint)
#: init_joints: the template frame's joints
JOINTS = Rule("joints")

POSITIVE_INT = Rule("int", lo=1)
NONNEG_INT = Rule("int", lo=0)
POSITIVE_FLOAT = Rule("float", lo=0.0, lo_open=True)
NONNEG_FLOAT = Rule("float", lo=0.0)

# argparse type= helpers (the option's name comes from argparse: "argument --fps: expected ...")
positive_int = POSITIVE_INT.argtype()
nonneg_int = NONNEG_INT.argtype()
positive_float = POSITIVE_FLOAT.argtype()
nonneg_float = NONNEG_FLOAT.argtype()
seed = SEED.argtype("seed")
voxel_size = VOXEL_SIZE.argtype("voxel_size")
tolerance_px = TOLERANCE_PX.argtype("tolerance_px")
subject_height = SUBJECT_HEIGHT.argtype("subject_height")
port = Rule("int", lo=1, hi=65535).argtype("port")

#: the help of ``--volume`` (carve, track, run)
VOLUME_HELP = ("the capture volume, a box in world metres: min corner X0,Y0,Z0 then max corner X1,Y1,Z1 "
               "(default: where the cameras' cones meet); write --volume=-1,... when it starts with a minus")


def volume(text: str) -> tuple:
    """argparse ``type=`` of ``--volume``: ``X0,Y0,Z0,X1,Y1,Z1`` metres, checked by
    :func:`hullcap.carve.options.check_volume`."""
    from .carve.options import check_volume
    from .errors import HullcapError

    try:
        return check_volume([float(x) for x in text.replace(" ", "").split(",")])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected six numbers X0,Y0,Z0,X1,Y1,Z1 (metres), got {text!r}") from None
    except HullcapError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
