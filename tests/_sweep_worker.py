"""Subprocess entry for tests/test_sweep.py: the ``sweep`` / ``plot`` subcommands
without going through cli.py, optionally sleeping after each chunk (``--delay S``)
so a test can SIGKILL the process mid-run."""

import argparse
import functools
import sys
import time

import camobs_jax  # noqa: F401  (float64)
from camobs_jax import _cmd_plot, _cmd_sweep, _sweep

if __name__ == "__main__":
    argv = sys.argv[1:]
    delay = 0.0
    if argv[:1] == ["--delay"]:
        delay, argv = float(argv[1]), argv[2:]
    if delay > 0:
        _sweep.run_sweep = functools.partial(_sweep.run_sweep, on_chunk=lambda c: time.sleep(delay))
    parser = argparse.ArgumentParser(prog="sweep-worker")
    sub = parser.add_subparsers(dest="command", required=True)
    _cmd_sweep.register(sub)
    _cmd_plot.register(sub)
    args = parser.parse_args(argv)
    sys.exit(int(args.func(args) or 0))
