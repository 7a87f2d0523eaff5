"""The ``hullcap`` command: a thin layer over the library.

Each sub-command is one module of this package, ``hullcap.cli.<command>``, with two functions:
``configure(parser)`` adds its arguments and ``main(args) -> int`` runs it by calling one
importable library function (and prints its summary). :data:`COMMANDS` names them; a command's
module is imported only when that command runs, so ``hullcap --help`` stays fast. Options that a
``--config`` file can also set are :mod:`.overrides`'.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings
from pathlib import Path

from ..errors import HullcapError, HullcapWarning

#: command name -> (its module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("hullcap.cli.demo", "render the embedded default take and run the pipeline on it"),
    "synth": ("hullcap.cli.synth", "render a synthetic take (masks + ground truth) from a BVH clip"),
    "import": ("hullcap.cli.import_", "import a real capture (per-camera videos or images with a calibration, INRIA-style P matrices + silhouettes, or videos + background) as a take"),
    "carve": ("hullcap.cli.carve", "visual hulls of a take's frames"),
    "template": ("hullcap.cli.template", "build the segmented template from a take's first frame"),
    "track": ("hullcap.cli.track", "track the skeleton through a take"),
    "eval": ("hullcap.cli.eval", "compare a run against ground truth"),
    "run": ("hullcap.cli.run", "carve, template, track, surface and metrics end to end"),
    "batch": ("hullcap.cli.batch", "process many takes on a dask cluster (local by default)"),
    "view": ("hullcap.cli.view", "browse a run in a local 3D web viewer (viser)"),
    "config": ("hullcap.cli.config", "print the default run configuration (TOML) or check a config file"),
    "report": ("hullcap.cli.report", "write the self-contained HTML report of a run"),
    "export": ("hullcap.cli.export", "export a run: animation.glb, joints.csv, metrics.csv"),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``hullcap`` parser: every command named, the arguments of ``only`` (None: none) added."""
    parser = argparse.ArgumentParser(prog="hullcap", description=__doc__.splitlines()[0])
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"hullcap {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if only == name:
            importlib.import_module(module).configure(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``hullcap`` on ``argv`` (default ``sys.argv[1:]``); returns the exit status: 0, 1 (a
    batch with failed takes), 2 (an error, one ``hullcap CMD: error: ...`` line) or 130 (Ctrl-C)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    name = next((a for a in argv if not a.startswith("-")), None)
    if name is not None and name not in COMMANDS:
        name = None
    parser = build_parser(only=name)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    module = importlib.import_module(COMMANDS[args.command][0])
    try:
        with warnings.catch_warnings():
            shown = warnings.showwarning

            def show(message, category, filename, lineno, file=None, line=None):
                if issubclass(category, HullcapWarning):
                    print(f"hullcap {args.command}: warning: {message}", file=sys.stderr)
                else:
                    shown(message, category, filename, lineno, file, line)

            warnings.showwarning = show
            return int(module.main(args) or 0)
    except HullcapError as exc:
        print(f"hullcap {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        from ..folders import is_write_error, write_error

        if not is_write_error(exc):
            raise
        # a full disk or a read-only folder met mid-run: atomic writes kept every finished file
        where = Path(exc.filename) if exc.filename else Path(".")
        folder = where if where.is_dir() else where.parent
        print(f"hullcap {args.command}: error: {write_error(folder, exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"hullcap {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
