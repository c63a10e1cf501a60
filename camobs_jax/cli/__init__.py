"""Command line: thin wrappers that parse, call one library function, write outputs.

Each subcommand lives in its own module exposing ``register(subparsers)``; the parsed
namespace carries the handler as ``func``. Bad input (:class:`CamobsInputError`,
raised by the library before any compute where it can be) prints one line and exits
with 2; everything else is a bug and keeps its traceback."""

from __future__ import annotations

import argparse
import importlib
import sys

from .._errors import CamobsInputError
from .._version import __version__

# One module per subcommand, in help order.
_COMMANDS = ("_simulate", "_figures", "_estimate", "_zoom", "_export", "_track", "_sweep", "_tune", "_plot")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="camobs-jax", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"camobs-jax {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in _COMMANDS:
        importlib.import_module(f"camobs_jax.cli.{name}").register(sub)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    # The compilation cache is already on: ``import camobs_jax`` (the parent package) enables it.
    try:
        return int(args.func(args) or 0)
    except CamobsInputError as err:
        print(f"camobs-jax {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
