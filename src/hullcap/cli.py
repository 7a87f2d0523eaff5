"""The ``hullcap`` command: a thin layer over the library.

Each sub-command lives next to the library code it drives, as two functions in that module:
``configure_parser(parser)`` adds its arguments and ``cli_main(args) -> int`` runs it by calling
the module's importable API. Modules are imported lazily so ``hullcap --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings
from pathlib import Path

from .errors import HullcapError, HullcapWarning

# command name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("hullcap.demo", "render the embedded default take and run the pipeline on it"),
    "synth": ("hullcap.synth", "render a synthetic take (masks + ground truth) from a BVH clip"),
    "import": ("hullcap.importers", "import a real capture (INRIA-style P matrices + silhouettes, or videos + background) as a take"),
    "carve": ("hullcap.carve.cli", "visual hulls of a take's frames"),
    "template": ("hullcap.template", "build the segmented template from a take's first frame"),
    "track": ("hullcap.track.cli", "track the skeleton through a take"),
    "eval": ("hullcap.metrics", "compare a run against ground truth"),
    "run": ("hullcap.pipeline", "carve, template, track, surface and metrics end to end"),
    "batch": ("hullcap.batch", "process many takes on a dask cluster (local by default)"),
    "view": ("hullcap.viewer", "browse a run in a local 3D web viewer (viser)"),
    "config": ("hullcap.config", "print the default run configuration (TOML) or check a config file"),
    "report": ("hullcap.report.cli", "write the self-contained HTML report of a run"),
    "export": ("hullcap.export", "export a run: animation.glb, joints.csv, metrics.csv"),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hullcap", description=__doc__.splitlines()[0])
    from . import __version__

    parser.add_argument("--version", action="version", version=f"hullcap {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if only == name:
            importlib.import_module(module).configure_parser(p)
    return parser


def main(argv: list[str] | None = None) -> int:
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
            return int(module.cli_main(args) or 0)
    except HullcapError as exc:
        print(f"hullcap {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        from .folders import is_write_error, write_error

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
