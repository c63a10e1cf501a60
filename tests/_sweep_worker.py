"""Subprocess entry for tests/test_sweep.py: ``camobs-jax sweep``, optionally sleeping
after each chunk (``--delay S``) so a test can SIGKILL the process mid-run."""

import functools
import sys
import time

from camobs_jax import sweeps
from camobs_jax.cli import main

if __name__ == "__main__":
    argv = sys.argv[1:]
    delay = 0.0
    if argv[:1] == ["--delay"]:
        delay, argv = float(argv[1]), argv[2:]
    if delay > 0:
        sweeps.run_sweep = functools.partial(sweeps.run_sweep, on_chunk=lambda c: time.sleep(delay))
    sys.exit(main(argv))
