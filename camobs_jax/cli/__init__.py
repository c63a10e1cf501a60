"""Command line: thin wrappers that parse, call one library function, write outputs.

Each subcommand lives in its own module exposing ``register(subparsers)``; the parsed
namespace carries the handler as ``func``. Bad input (:class:`CamobsInputError`,
raised by the library before any compute where it can be) prints one line and exits
with 2, and so does a file the system refuses (an ``OSError`` naming its file: a
read-only folder, a full disk). Output cut short by its reader (``camobs-jax ... |
head``) ends quietly, as CPython's documentation of SIGPIPE recommends, with 2.
Everything else is a bug and keeps its traceback."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from .._errors import CamobsInputError, did_you_mean
from .._version import __version__

# One module per subcommand, in help order.
_COMMANDS = ("_simulate", "_figures", "_estimate", "_zoom", "_export", "_track", "_sweep", "_tune", "_plot")


class _Parser(argparse.ArgumentParser):
    """argparse with "did you mean" for a misspelt choice (a subcommand, ``--method``, ...)."""

    def _check_value(self, action, value):
        if action.choices is not None and value not in action.choices:
            choices = ", ".join(map(repr, action.choices))
            raise argparse.ArgumentError(action, f"invalid choice: {value!r}{did_you_mean(value, action.choices)} "
                                                 f"(choose from {choices})")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="camobs-jax", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"camobs-jax {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in _COMMANDS:
        importlib.import_module(f"camobs_jax.cli.{name}").register(sub)
    for p in sub.choices.values():   # the handler words library errors as this command's flags
        p.set_defaults(_parser=p)
    return parser


def main(argv=None) -> int:
    try:
        return _run(argv)
    except BrokenPipeError:
        # CPython's recipe: point stdout at devnull so the exit-time flush stays quiet.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 2


def _run(argv) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit:          # --help, --version, a usage error: flush here, where a closed pipe is caught
        sys.stdout.flush()
        raise
    # The compilation cache is already on: ``import camobs_jax`` (the parent package) enables it.
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()      # a closed pipe shows here, not at interpreter exit
        return code
    except CamobsInputError as err:
        from ._io import flag_words

        message = flag_words(str(err), args._parser, getattr(args, "library_flags", None))
        print(f"camobs-jax {args.command}: error: {message}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        raise
    except OSError as err:      # the system refused a file the command names: not a bug
        if err.filename is None:
            raise
        where = err.filename if err.filename2 is None else f"{err.filename} -> {err.filename2}"
        print(f"camobs-jax {args.command}: error: {where}: {err.strerror or err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
