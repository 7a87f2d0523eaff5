"""Options that a ``--config`` file can also set: a value the command line gives wins over the file's.

Such an option keeps its default (what ``--help`` states, and what the command uses without a
file) and records, when given, its name in ``args.given``; :func:`given` collects those values,
so that a file's value stands where the command line is silent.
"""

from __future__ import annotations

import argparse

__all__ = ["Given", "GivenFlag", "CONFIG_HELP", "given"]

CONFIG_HELP = ("TOML config (hullcap config --default prints one): its values are the defaults of the options "
               "below, which override them")


def _record(namespace, dest: str) -> None:
    namespace.given = getattr(namespace, "given", frozenset()) | {dest}


class Given(argparse.Action):
    """``store``, and the option's name recorded in ``args.given``."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        _record(namespace, self.dest)


class GivenFlag(argparse.Action):
    """``store_true``, and the option's name recorded in ``args.given``."""

    def __init__(self, option_strings, dest, default=False, help=None):
        super().__init__(option_strings, dest, nargs=0, const=True, default=default, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, True)
        _record(namespace, self.dest)


def given(args: argparse.Namespace, **keys) -> dict:
    """{keyword: value} of the options the command line gave: ``keys`` maps each keyword to its
    option's dest, or to ``(dest, value)`` for a flag that sets a fixed value."""
    out = {}
    for key, dest in keys.items():
        dest, value = dest if isinstance(dest, tuple) else (dest, None)
        if dest in getattr(args, "given", frozenset()):
            out[key] = getattr(args, dest) if value is None else value
    return out
