"""Output folders: where a command may write, one writer at a time, and a take replaced whole.

The rules every command follows before it writes (docs/outputs.md, "Output folders"):

- an output folder is not one of the command's inputs, not inside one and does not contain
  one: ``hullcap import CAP --out CAP`` would otherwise replace the capture's own files;
- it is not inside a hullcap take (a take's ``masks/`` and ``images/`` belong to the take, and
  a folder of hulls in ``masks/`` is read as a camera's masks), except for the command that
  writes the take itself;
- its nearest existing folder is writable and its disk not full, checked before any work;
- a run folder has one writer at a time (:class:`FolderLock`);
- a take is written into an empty hidden folder beside its destination and moved into place only
  when complete (:func:`staged_take`); a take it replaces is removed only then, and only the
  take's own entries: whatever else a user kept in that folder is carried into the new one.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import shutil
import socket
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterable, Iterator

from .errors import HullcapError, TakeError

__all__ = ["FolderLock", "LOCK_NAME", "PROBE_PREFIX", "TAKE_ENTRIES", "check_output_folder", "check_take_destination", "enclosing_take", "is_take",
           "staged_take", "write_error"]

#: The lock file of a folder being written (hidden: no reader takes it for an output).
LOCK_NAME = ".hullcap.lock"
#: The entries of a take folder that the take's writers own (docs/take-format.md).
TAKE_ENTRIES = ("take.json", "cameras.json", "masks", "images", "groundtruth")
#: The name prefix of the empty file that checks a folder can be written (removed at once).
PROBE_PREFIX = ".hullcap-write-probe."
#: Free space (bytes) below which an output folder counts as full before any work starts.
MIN_FREE_BYTES = 16 * 2**20

#: OSError numbers that mean "this folder cannot be written", not a bug.
_WRITE_ERRNOS = {errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOSPC, errno.EDQUOT, errno.EFBIG}


def is_take(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a folder whose ``take.json`` says it is a hullcap take."""
    from .take import TAKE_FORMAT

    p = Path(path) / "take.json"
    try:
        if p.stat().st_size > 2**24:
            return False
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(doc, dict) and doc.get("format") == TAKE_FORMAT


def enclosing_take(path: str | os.PathLike) -> Path | None:
    """The hullcap take that ``path`` is (or lies inside), nearest first, or None."""
    p = Path(os.path.abspath(path))
    for q in (p, *p.parents):
        if is_take(q):
            return q
    return None


def _inside(a: Path, b: Path) -> bool:
    """Whether ``a`` is ``b`` or lies inside it (both absolute, symlinks resolved)."""
    return a == b or b in a.parents


def _real(p: str | os.PathLike) -> Path:
    return Path(os.path.realpath(os.path.abspath(p)))


def write_error(path: str | os.PathLike, exc: OSError) -> HullcapError:
    """The user's error for an OSError met writing ``path``: names the folder and the cause."""
    reason = exc.strerror or type(exc).__name__
    hint = {errno.ENOSPC: "free some space or write elsewhere", errno.EDQUOT: "free some space or write elsewhere",
            errno.EROFS: "the file system is read-only: write elsewhere"}.get(exc.errno, "check its permissions "
                                                                                      "or write elsewhere")
    return HullcapError(f"{path}: cannot write there ({reason}); {hint} (what was already written is kept)")


def is_write_error(exc: BaseException) -> bool:
    """Whether ``exc`` is an OSError of a folder that cannot be written (permissions, full, read-only)."""
    return isinstance(exc, OSError) and exc.errno in _WRITE_ERRNOS


def _check_writable(out: Path) -> None:
    """HullcapError unless ``out`` (or the nearest folder above it that exists) can take new files."""
    base = out
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        raise HullcapError(f"{base}: is a file, so {out} cannot be created as a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=PROBE_PREFIX, dir=base)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise write_error(base, exc) from None
    try:
        free = shutil.disk_usage(base).free
    except OSError:
        return
    if free < MIN_FREE_BYTES:
        raise HullcapError(f"{base}: cannot write there (the disk is full: {free // 2**20} MiB free); "
                           "free some space or write elsewhere")


def check_output_folder(out: str | os.PathLike, *, inputs: Iterable[str | os.PathLike] = (),
                        replaces_take: bool = False) -> Path:
    """Check that ``out`` may receive a command's outputs (the rules of the module docstring).

    Parameters
    ----------
    out
        The output folder (need not exist).
    inputs
        The command's input files and folders (a take, a capture, a calibration file).
    replaces_take
        The command writes a take into ``out`` itself (``synth``, ``import``): ``out`` may be a
        take, but not inside another one.

    Returns
    -------
    Path
        ``out`` as given. Raises :class:`HullcapError` naming ``out`` and the rule it breaks.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise HullcapError(f"{out}: output path is a file, not a folder")
    ro = _real(out)
    for inp in inputs:
        if inp is None:
            continue
        ri = _real(inp)
        if _inside(ro, ri):
            what = "is" if ro == ri else "is inside"
            raise HullcapError(f"{out}: the output folder {what} the input {inp}; write the outputs to a folder "
                               "outside it (hullcap never writes into its inputs)")
        if _inside(ri, ro):
            raise HullcapError(f"{out}: the output folder contains the input {inp}; write the outputs to a folder "
                               "that does not hold the input")
    take = enclosing_take(ro.parent if replaces_take else ro)
    if take is not None:
        raise HullcapError(f"{out}: the output folder is inside the take {take} (a take's folders are its "
                           "cameras' masks and images); write the outputs outside the take")
    _check_writable(out)
    return out


# ------------------------------------------------------------------------------------------ locks
_held: dict[str, list] = {}  # real path -> [open file, depth]: a process may re-enter its own lock


class FolderLock:
    """One writer at a time in a folder: ``with FolderLock(out, "run"): ...``.

    The lock is ``out/.hullcap.lock``, held with ``flock`` (released by the kernel when the
    holder dies, so a killed run never leaves a folder locked) and holding the holder's command,
    pid, host and start time, which a second writer's error quotes. Re-entrant within a process.
    On a file system without ``flock`` the file's presence alone is the lock.
    """

    def __init__(self, folder: str | os.PathLike, command: str):
        self.folder = Path(folder)
        self.command = command
        self._key = None

    def __enter__(self) -> "FolderLock":
        self.folder.mkdir(parents=True, exist_ok=True)
        key = str(_real(self.folder))
        if key in _held:
            _held[key][1] += 1
            self._key = key
            return self
        path = self.folder / LOCK_NAME
        for _ in range(20):  # the holder may unlink the file between our open and our flock
            fh = open(path, "a+", encoding="utf-8")
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                fh.seek(0)
                holder = fh.read(500).strip() or "another process"
                fh.close()
                raise HullcapError(f"{self.folder}: is being written by another hullcap ({holder}); wait for it "
                                   f"to finish or use another --out") from None
            except OSError:
                pass  # no flock here (some network file systems): the file alone is the lock
            try:
                same = os.fstat(fh.fileno()).st_ino == os.stat(path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            fh.close()
        else:  # pragma: no cover - a folder whose lock changes hands twenty times in a row
            raise HullcapError(f"{self.folder}: could not take its lock {path}")
        fh.seek(0)
        fh.truncate()
        fh.write(f"hullcap {self.command}, pid {os.getpid()} on {socket.gethostname()}, "
                 f"since {time.strftime('%Y-%m-%d %H:%M:%S')}")
        fh.flush()
        _held[key] = [fh, 1]
        self._key = key
        return self

    def __exit__(self, *exc) -> None:
        entry = _held.get(self._key)
        if entry is None:
            return
        entry[1] -= 1
        if entry[1] > 0:
            return
        del _held[self._key]
        fh = entry[0]
        try:
            os.unlink(self.folder / LOCK_NAME)  # while still held: a waiter re-checks the inode
        except OSError:
            pass
        fh.close()


# ------------------------------------------------------------------------------------------ takes
def _host_name() -> str:
    """This host's name as it may stand in a folder name (letters, digits and dashes, 40 at most)."""
    return "".join(ch if ch.isalnum() or ch == "-" else "-" for ch in socket.gethostname())[:40] or "host"


def _sibling(out: Path, kind: str) -> Path:
    """A fresh hidden folder beside ``out``: ``.<name>.<kind>-<host>-<pid>-<random>``."""
    host = _host_name()
    p = Path(tempfile.mkdtemp(prefix=f".{out.name}.{kind}-{host}-{os.getpid()}-", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(p, 0o777 & ~umask)  # mkdtemp's 0700 would become the take's own mode
    return p


def _leftovers(out: Path, kind: str) -> list[Path]:
    """Hidden folders beside ``out`` of ``kind`` left by dead processes of this host."""
    from .io_utils import pid_alive

    host = _host_name()
    pre = f".{out.name}.{kind}-{host}-"
    found = []
    try:
        entries = list(os.scandir(out.parent))
    except OSError:
        return found
    for e in entries:
        if e.name.startswith(pre) and e.is_dir(follow_symlinks=False):
            pid = e.name[len(pre):].split("-", 1)[0]
            if pid.isdigit() and not pid_alive(int(pid)):
                found.append(Path(e.path))
    return found


def _tidy(out: Path) -> None:
    """Finish what an interrupted :func:`staged_take` left beside ``out``: a half-written take is
    removed; a previous take set aside is put back if ``out`` is gone, else its user files are
    carried over and it is removed."""
    for p in _leftovers(out, "partial"):
        shutil.rmtree(p, ignore_errors=True)
    for old in _leftovers(out, "previous"):
        if not out.exists():
            os.replace(old, out)
        else:
            _carry_user_files(old, out)
            shutil.rmtree(old, ignore_errors=True)


def _carry_user_files(old: Path, new: Path) -> None:
    """Move every entry of ``old`` that is not a take's own (:data:`TAKE_ENTRIES`) into ``new``."""
    for e in os.scandir(old):
        if e.name not in TAKE_ENTRIES and not (new / e.name).exists():
            os.replace(e.path, new / e.name)


def check_take_destination(out: str | os.PathLike, *, overwrite: bool = False,
                           inputs: Iterable[str | os.PathLike] = ()) -> Path:
    """Check, before any work, that a take may be written to ``out`` (see :func:`staged_take`)."""
    out = check_output_folder(Path(out), inputs=inputs, replaces_take=True)
    if out.is_dir() and any(out.iterdir()):
        if not is_take(out):
            raise TakeError(f"{out}: folder exists, is not empty and is not a hullcap take (no take.json of "
                               "format 'hullcap-take'); refusing to write a take there: choose another folder")
        if not overwrite:
            raise TakeError(f"{out}: a take is already there; pass --overwrite (overwrite=True) to replace it")
    return out


@contextmanager
def staged_take(out: str | os.PathLike, *, overwrite: bool = False,
                inputs: Iterable[str | os.PathLike] = ()) -> Iterator[Path]:
    """Yield an empty folder to write a take into; on success it becomes ``out``.

    Parameters
    ----------
    out
        The take's folder. If it exists and is not empty it must be a hullcap take
        (:func:`is_take`) and ``overwrite`` must be true.
    overwrite
        Replace a take already in ``out`` (``--overwrite``).
    inputs
        The files and folders the take is made from; ``out`` may not be, hold or lie in any of
        them.

    A failure (or a kill) inside the block leaves ``out`` as it was. The previous take's own
    entries are removed after the new take is in place; any other file in the folder is kept.
    """
    out = check_take_destination(out, overwrite=overwrite, inputs=inputs)
    out.parent.mkdir(parents=True, exist_ok=True)
    _tidy(out)
    stage = _sibling(out, "partial")
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    if out.exists():
        old = _sibling(out, "previous")
        os.rmdir(old)
        os.replace(out, old)
        os.replace(stage, out)
        _carry_user_files(old, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(stage, out)
