"""``hullcap view``: a run in a local 3D web viewer (:func:`hullcap.viewer.serve_until_interrupted`)."""

from __future__ import annotations

import argparse

from .. import rules


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hullcap view``."""
    p.add_argument("out", metavar="OUT", help="run folder (written by hullcap run / track)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1; 0.0.0.0 for all)")
    p.add_argument("--port", type=rules.port, default=8080, help="port (default 8080; the next free one if taken)")
    p.add_argument("--take", default=None, help="take folder (default: the one named in OUT/run.json)")


def main(args: argparse.Namespace) -> int:
    """Serve the run until Ctrl-C; print its address once it serves."""
    from ..viewer import serve_until_interrupted

    def ready(viewer) -> None:
        host = "localhost" if args.host in ("0.0.0.0", "127.0.0.1") else args.host
        print(f"hullcap view: {args.out} ({len(viewer.frames)} frames) at http://{host}:{viewer.server.get_port()}/ "
              "(Ctrl-C to stop)", flush=True)

    serve_until_interrupted(args.out, host=args.host, port=args.port, take=args.take, ready=ready)
    return 0
