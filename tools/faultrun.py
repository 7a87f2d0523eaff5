"""Run a ``hullcap`` command with its file writes audited, optionally killing it at a chosen write.

    python tools/faultrun.py --watch OUT [--log LOG] [--kill-at-rename N | --kill-before PATH] -- run TAKE --out OUT ...

Everything after ``--`` is what ``hullcap`` (``python -m hullcap``) would get. A Python audit
hook (``sys.addaudithook``) sees every file the process opens for writing and every
``os.rename`` / ``os.replace``, whether Python code or a C extension's Python-level I/O does it
(numpy's savez, zipfile, pathlib, pygltflib); paths under ``--watch`` are logged to ``--log``,
one tab-separated line each, written unbuffered so a killed process's log is complete:

    open    PATH            a file opened with write intent (mode w/a/x/+ or O_WRONLY/O_RDWR/O_CREAT)
    rename  SRC  DST        just before the rename happens
    remove  PATH

``--kill-at-rename N`` sends the process SIGKILL just before its N-th rename under ``--watch``,
``--kill-before PATH`` just before its first rename onto ``PATH``: the moment an atomic writer
has a complete temporary file and the target still holds the previous version. (C++ writers
that bypass Python I/O, such as cv2.imwrite, are not seen; ``hullcap run`` has none, and
tests/test_faults.py also checks that every output was the target of a logged rename.)

Used by tests/test_faults.py; useful by hand to find a non-atomic write.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys

_WRITE_FLAGS = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND


def _under(path, root: str) -> str | None:
    if isinstance(path, int):
        return None
    try:
        p = os.path.abspath(os.fsdecode(path))
    except (TypeError, ValueError):
        return None
    return p if p == root or p.startswith(root + os.sep) else None


def install(watch: str, log_fd: int | None, kill_at_rename: int | None = None,
            kill_before: str | None = None) -> None:
    """Install the audit hook (see the module docstring); log lines go to ``log_fd``."""
    root = os.path.abspath(watch)
    kill_dst = None if kill_before is None else os.path.abspath(kill_before)
    renames = 0

    def emit(*fields: str) -> None:
        if log_fd is not None:
            os.write(log_fd, ("\t".join(fields) + "\n").encode("utf-8", "surrogateescape"))

    def hook(event: str, args: tuple) -> None:
        nonlocal renames
        if event == "open":
            path, mode, flags = args
            if isinstance(mode, str):
                writing = any(c in mode for c in "wax+")
            else:
                writing = isinstance(flags, int) and bool(flags & _WRITE_FLAGS)
            p = _under(path, root) if writing else None
            if p is not None:
                emit("open", p)
        elif event == "os.rename":
            src, dst = _under(args[0], root), _under(args[1], root)
            if src is not None or dst is not None:
                renames += 1
                emit("rename", src or os.fsdecode(args[0]), dst or os.fsdecode(args[1]))
                if renames == kill_at_rename or (dst is not None and dst == kill_dst):
                    emit("killed", str(renames))
                    os.kill(os.getpid(), signal.SIGKILL)
        elif event == "os.remove":
            p = _under(args[0], root)
            if p is not None:
                emit("remove", p)

    sys.addaudithook(hook)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--" not in argv:
        print("usage: faultrun.py --watch DIR [--log FILE] [--kill-at-rename N | --kill-before PATH] -- HULLCAP-ARGS",
              file=sys.stderr)
        return 2
    k = argv.index("--")
    p = argparse.ArgumentParser(prog="faultrun.py")
    p.add_argument("--watch", required=True, help="folder whose writes are logged (the run's --out)")
    p.add_argument("--log", help="log file (appended to)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--kill-at-rename", type=int, help="SIGKILL just before the N-th rename under --watch")
    g.add_argument("--kill-before", metavar="PATH", help="SIGKILL just before the first rename onto PATH")
    a = p.parse_args(argv[:k])
    log_fd = None
    if a.log:
        log_fd = os.open(a.log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    install(a.watch, log_fd, a.kill_at_rename, a.kill_before)
    from hullcap.cli import main as hullcap_main

    return hullcap_main(argv[k + 1:])


if __name__ == "__main__":
    sys.exit(main())
