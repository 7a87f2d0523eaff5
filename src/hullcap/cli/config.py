"""``hullcap config``: the default configuration, or a config file checked (:func:`hullcap.config.config_text`)."""

from __future__ import annotations

import argparse


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hullcap config``."""
    p.add_argument("--default", action="store_true", help="print every parameter with its default (TOML)")
    p.add_argument("file", nargs="?", help="a config file to check: every wrong section, key or value is reported "
                                           "(exit 2); a valid one is printed merged with the defaults")


def main(args: argparse.Namespace) -> int:
    """Print the defaults or the checked file merged with them, as TOML."""
    from ..config import config_text
    from ..errors import HullcapError

    if not args.default and not args.file:
        raise HullcapError("hullcap config: give --default or a config file to check")
    print(config_text(None if args.default else args.file), end="")
    return 0
