"""Command line: thin wrappers that parse, call one entry function, write outputs.

Each subcommand lives in its own ``_cmd_*.py`` module exposing
``register(subparsers)``; the parsed namespace carries the handler as ``func``."""

import argparse
import sys

from ._errors import CamobsInputError

# One module per subcommand, in help order.
_COMMANDS = ("_cmd_simulate", "_cmd_figures", "_cmd_estimate", "_cmd_sweep", "_cmd_plot")


def build_parser() -> argparse.ArgumentParser:
    import importlib

    parser = argparse.ArgumentParser(prog="camobs-jax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in _COMMANDS:
        importlib.import_module(f"camobs_jax.{name}").register(sub)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (CamobsInputError, ValueError, FileNotFoundError, KeyError) as err:
        msg = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"camobs-jax {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
