"""Atomic file writing: a reader sees either the previous complete file or the new complete one.

Every output of the package goes through :func:`atomic_path` (directly or through
:func:`write_text`, :func:`write_bytes`, :func:`write_json`, :func:`save_npz`): the content is
written to a temporary file beside the target and moved over it with one ``os.replace``, so a
process killed at any point (SIGKILL included) leaves the target either as it was or complete.

Temporary files are hidden and named ``.<target name>.<host>.<pid>.<random>.tmp<suffix>``
(:data:`TEMP_NAME`; the name cut to 120 characters, ``<host>`` the host name and pid namespace),
e.g. ``.joints.npz.myhost-4026531836.4242.k3j9x_2a.tmp.npz``. A writer that is killed
leaves its temporary file behind; no reader of the package takes it for an output (they open
exact names; the report's file list skips hidden files). The first atomic write of a process
into a folder removes the temporary files there that were left by dead processes of the same
host (a live writer's, or another host's on a shared disk, are never touched), so re-running an
interrupted command cleans up after the interruption.

Not covered: durability across a power cut (no ``fsync``): the guarantee is for processes
that die, not machines.
"""

from __future__ import annotations

import json
import os
import re
import socket
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np

from .errors import HullcapError

__all__ = ["TEMP_NAME", "atomic_path", "is_temp_file", "json_default", "load_npz", "pid_alive", "read_json", "save_npz",
           "sweep_stale_temps", "write_bytes", "write_json", "write_text"]

#: The temporary files :func:`atomic_path` makes (match a file *name*, not a path).
TEMP_NAME = re.compile(r"^\.(?P<target>.+)\.(?P<host>[A-Za-z0-9-]+)\.(?P<pid>\d+)\.[A-Za-z0-9_]+\.tmp(\.[^.]*)?$")



def _host_tag() -> str:
    """This host and pid namespace: pids are only comparable within one (containers sharing a
    host name and a folder have their own)."""
    host = re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname() or "host")[:40] or "host"
    try:
        ns = os.stat("/proc/self/ns/pid").st_ino
    except OSError:
        ns = 0
    return f"{host}-{ns}"


_HOST = _host_tag()
_swept: set[str] = set()
_swept_lock = threading.Lock()


def is_temp_file(path: str | os.PathLike) -> bool:
    """Whether ``path``'s name is one of :func:`atomic_path`'s temporary files."""
    return TEMP_NAME.match(Path(path).name) is not None


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` of this host may be running (True when it cannot tell).

    Parameters
    ----------
    pid : int
        A process id.

    Returns
    -------
    bool
        False only when no such process exists.
    """
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # someone else's process, or cannot tell: leave its file alone
    return True


def sweep_stale_temps(folder: str | os.PathLike) -> list[Path]:
    """Remove the temporary files in ``folder`` left by dead processes of this host; returns them.

    A file counts as stale only when its name says it was made on this host (and pid namespace)
    by a process id that no longer exists (a recycled pid keeps its file: the sweep errs on the side of keeping).
    """
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for e in entries:
        if not e.name.startswith("."):
            continue
        m = TEMP_NAME.match(e.name)
        if m is None or m["host"] != _HOST or pid_alive(int(m["pid"])):
            continue
        try:
            os.unlink(e.path)
            removed.append(Path(e.path))
        except OSError:
            pass  # gone already (another sweeper) or not ours to remove
    return removed


def _sweep_once(folder: Path) -> None:
    # once per folder and process: a listing per write would make writing N frame files O(N^2)
    key = os.path.abspath(folder)
    with _swept_lock:
        if key in _swept:
            return
        _swept.add(key)
    sweep_stale_temps(folder)


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` in one rename.

    The temporary name keeps ``path``'s suffix (or ``suffix``) so writers that pick a format from
    the extension (cv2.imwrite, np.savez) behave. On an exception the temporary file is removed
    and ``path`` is left as it was; a killed process leaves it behind (see the module docstring).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _sweep_once(path.parent)
    sfx = path.suffix if suffix is None else suffix
    name = path.name[:120]  # the temporary name must stay within the file system's 255 bytes
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.{_HOST}.{os.getpid()}.", suffix=f".tmp{sfx}", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp makes the file 0600; give it the permissions a plain open() would have
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def json_default(o):
    """``json.dumps(default=...)`` for numpy scalars and arrays (as Python numbers and lists)."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def write_text(path, text: str, *, encoding: str = "utf-8", newline: str | None = None) -> None:
    """Write ``text`` to ``path`` atomically (UTF-8 unless told; ``newline`` as for ``open``)."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding=encoding, newline=newline) as fh:
            fh.write(text)


def write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_json(path, obj, indent: int = 1) -> None:
    write_text(path, json.dumps(obj, indent=indent) + "\n")


def save_npz(path, **arrays) -> None:
    """``np.savez_compressed`` written atomically (``path`` should end in .npz)."""
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **arrays)


# ---------------------------------------------------------------------------- reading user files
#: The largest JSON file read whole: hullcap's JSON files are small (a take.json of a long take
#: lists its frames), so a bigger one is not one of them.
MAX_JSON_BYTES = 256 * 2**20


def read_json(path, what: str, *, error: type[HullcapError] = HullcapError, expect: type | None = dict):
    """The JSON document of a user's file ``path`` (``what`` names it in messages: "take.json").

    Every failure raises ``error`` naming the file: missing or unreadable, larger than
    :data:`MAX_JSON_BYTES`, not UTF-8, malformed, nested too deep for the parser, or (when
    ``expect`` is a type) a top level of another type. NaN and Infinity tokens are accepted, as
    Python writes them: callers check their values.
    """
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {what} is missing" if not path.exists() else f"{path}: {what} is not a file")
    try:
        size = path.stat().st_size
        if size > MAX_JSON_BYTES:
            raise error(f"{path}: {size} bytes is too large for a {what} (at most {MAX_JSON_BYTES})")
        raw = path.read_bytes()
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        doc = json.loads(raw.decode("utf-8-sig"))
    except UnicodeDecodeError as exc:
        raise error(f"{path}: malformed JSON (not UTF-8 text: {exc.reason} at byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise error(f"{path}: malformed JSON ({exc})") from None
    except RecursionError:
        raise error(f"{path}: malformed JSON (nested too deep to be a {what})") from None
    except (ValueError, MemoryError) as exc:  # e.g. an integer of too many digits
        raise error(f"{path}: malformed JSON ({type(exc).__name__}: {str(exc)[:160]})") from None
    if expect is not None and not isinstance(doc, expect):
        raise error(f"{path}: not a {what}: its top level is a JSON {_json_kind(doc)}, expected a JSON "
                    f"{_json_kind(expect())}")
    return doc


def _json_kind(v) -> str:
    return {dict: "object", list: "array", str: "string", bool: "boolean", type(None): "null"}.get(
        type(v), "number")


def load_npz(path, what: str, keys=(), *, optional=None, numeric=(), error: type[HullcapError] = HullcapError
             ) -> dict[str, np.ndarray]:
    """The arrays of a user's ``.npz`` file, read at once: ``keys`` (required) and those of
    ``optional`` that it holds (None: every other array); ``what`` names the file in messages
    ("joints file").

    Never unpickles (``allow_pickle=False``). Every failure raises ``error`` naming the file (and
    the array): missing, empty (0 bytes), truncated or not an npz archive, an array of pickled
    objects or that does not decompress, a key of ``keys`` absent, an array of ``numeric`` that
    does not hold numbers.
    """
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {what} is missing" if not path.exists() else f"{path}: {what} is not a file")
    try:
        if path.stat().st_size == 0:
            raise error(f"{path}: empty file (0 bytes), not a {what}: an interrupted write? write it again")
        z = np.load(path, allow_pickle=False)
    except HullcapError:
        raise
    except Exception as exc:  # zip, npy-header and I/O errors of a truncated or foreign file
        raise error(f"{path}: not a {what} (not a readable .npz archive: {type(exc).__name__}: "
                    f"{str(exc)[:160]})") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise error(f"{path}: not a {what} (a single .npy array, not an .npz archive)")
    with z:
        names = list(z.files)
        missing = [k for k in keys if k not in names]
        if missing:
            raise error(f"{path}: not a {what}: no array {missing[0]!r} (it holds {', '.join(names) or 'none'})")
        out = {}
        wanted = [*keys, *(k for k in (names if optional is None else optional) if k in names and k not in keys)]
        for k in wanted:
            try:
                out[k] = z[k]
            except Exception as exc:  # a bad member: CRC, inflate, header, pickled objects, size
                raise error(f"{path}: array {k!r} of the {what} cannot be read ({type(exc).__name__}: "
                            f"{str(exc)[:160]}; truncated or written with pickled objects?)") from None
    for k in numeric:
        if k in out and out[k].dtype.kind not in "biuf":
            raise error(f"{path}: array {k!r} of the {what} holds {out[k].dtype} values, not numbers")
    return out
