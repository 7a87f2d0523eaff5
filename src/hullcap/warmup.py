"""The first run's compile: fill numba's on-disk cache in a second process while the run goes on.

numba compiles a kernel the first time it is called, on one core, and the pipeline calls them one
after another, so a first run on a fresh machine spends minutes compiling serially while the
second core idles. ``hullcap/data/kernels.txt`` lists the kernels the demo compiles, each with the
one signature it is called with, in first-use order. When some are not yet in the cache,
:func:`start` launches ``python -m hullcap.warmup``, which compiles them from the last used to the
first (``Dispatcher.compile``; numba saves each to the cache, written atomically); the run itself
meets them from the other end, so each kernel it reaches already compiled is a cache load instead.
A warm cache starts nothing, nor does a machine without a free core (load average at least the
cores less one). ``HULLCAP_WARMUP=0`` turns it off, ``=1`` on whatever the load.

Manifest lines: ``module qualname arg ...``; an argument is a numpy scalar type name (``int64``,
``float64``, ``bool``) or an array ``dtype:ndim:layout`` with ``:ro`` when read-only
(``float64:2:C:ro``). ``benchmarks/bench_compile.py --manifest`` writes it from a cold run;
``tests/test_warmup.py`` checks that the demo's kernels are called with exactly these signatures.
"""

from __future__ import annotations

import importlib
import os
import pickle
import subprocess
import sys
from importlib import resources

MANIFEST = "kernels.txt"


def format_type(t) -> str:
    """One numba argument type as a manifest token (ValueError for any other kind of type)."""
    from numba.core import types

    if isinstance(t, types.Array) and not isinstance(t, types.Literal):
        tok = f"{t.dtype}:{t.ndim}:{t.layout}"
        return tok + (":ro" if not t.mutable else "") if t.aligned else _bad(t)
    if isinstance(t, (types.Integer, types.Float, types.Boolean)) and not isinstance(t, types.Literal):
        return str(t)
    return _bad(t)


def _bad(t):
    raise ValueError(f"hullcap.warmup: argument type {t} has no manifest token")


def parse_type(tok: str):
    """A manifest token back to the numba type :func:`format_type` wrote it from."""
    import numpy as np
    from numba.core import types
    from numba.np.numpy_support import from_dtype

    parts = tok.split(":")
    dtype = from_dtype(np.dtype(parts[0]))
    if len(parts) == 1:
        return dtype
    if len(parts) not in (3, 4) or (len(parts) == 4 and parts[3] != "ro"):
        raise ValueError(f"hullcap.warmup: bad manifest token {tok!r}")
    return types.Array(dtype, int(parts[1]), parts[2], readonly=len(parts) == 4)


def read_manifest(text: str | None = None) -> list[tuple[str, str, tuple]]:
    """The manifest's entries ``(module, qualname, argument types)``, in first-use order."""
    if text is None:
        text = resources.files("hullcap.data").joinpath(MANIFEST).read_text()
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            module, qualname, *args = line.split()
            out.append((module, qualname, tuple(parse_type(a) for a in args)))
    return out


def dispatcher(module: str, qualname: str):
    """The numba dispatcher ``module.qualname`` (imports the module)."""
    obj = importlib.import_module(module)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def is_cached(disp, sig: tuple) -> bool:
    """Whether numba's on-disk cache holds ``disp`` compiled for ``sig`` (fresh for its source).
    Reads the cache's index only; True where the cache cannot be read (nothing to warm)."""
    try:
        cache = disp._cache
        key = cache._index_key(sig, disp.targetctx.codegen())
        return key in cache._cache_file._load_index()
    except (AttributeError, TypeError, ValueError, OSError, EOFError, pickle.UnpicklingError):
        # a numba without these internals, or an unreadable index: never warm rather than fail
        return True


def missing(entries=None) -> list[tuple[str, str, tuple]]:
    """The manifest entries not yet in the cache."""
    entries = read_manifest() if entries is None else entries
    return [e for e in entries if not is_cached(dispatcher(e[0], e[1]), e[2])]


def compile_entries(entries) -> None:
    """Compile each entry for its signature (numba saves it to the cache), skipping those cached
    meanwhile (by the run, which compiles what it reaches first itself)."""
    for module, qualname, sig in entries:
        disp = dispatcher(module, qualname)
        if not is_cached(disp, sig):
            disp.compile(sig)


_RUNNING: list = []


def start() -> subprocess.Popen | None:
    """Launch the background compile when the cache lacks some of the manifest's kernels (and
    none is running from this process already); returns the process, or None."""
    mode = os.environ.get("HULLCAP_WARMUP", "auto")
    if mode == "0" or any(p.poll() is None for p in _RUNNING):
        return None
    if mode != "1" and not _idle_core():
        return None
    try:
        todo = missing()
    except (ImportError, AttributeError, ValueError, OSError):
        return None
    if not todo:
        return None
    proc = subprocess.Popen([sys.executable, "-m", "hullcap.warmup"], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _RUNNING.append(proc)
    return proc


def _idle_core() -> bool:
    """Whether a core is free for the background compile: the 1-minute load average below this
    process's cores less one (on a saturated machine a second process only adds work)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return cores > 1 and os.getloadavg()[0] < cores - 1


def stop(proc: subprocess.Popen | None) -> None:
    """End a background compile that :func:`start` launched (what it saved stays cached)."""
    if proc is not None and proc.poll() is None:
        proc.terminate()
        proc.wait()


def main() -> int:
    """The background process: compile the missing kernels, last used first."""
    compile_entries(list(reversed(missing())))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
