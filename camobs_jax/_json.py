"""JSON out: the one sanitiser and the one writer of every JSON file the toolkit writes
(``RESULT.json``, a tune report, a sweep's plan, dataset labels and timings).

Strict JSON has no NaN or infinity: a non-finite float is written as ``null`` (a
reader gets ``None``, never a parse error or a silent ``NaN`` token). Files are
written whole (a temporary file in the same folder, then a rename), so a killed
process leaves the old file or the new one, never a torn one."""

from __future__ import annotations

import functools
import json
import math
import os
import pathlib
import tempfile

import numpy as np


def jsonable(obj):
    """``obj`` as plain JSON values: tables with string keys, lists for tuples and arrays
    (NumPy or JAX), Python numbers for NumPy scalars, ``None`` for NaN and ±inf."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.generic) or hasattr(obj, "__array__"):
        return jsonable(np.asarray(obj).tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


@functools.cache
def _file_mode() -> int:
    """The mode ``open(path, "w")`` would give (mkstemp's files are 0600)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def write_atomic(path, write) -> None:
    """Write ``path`` through ``write(binary file)`` into a temporary file beside it,
    then rename it into place. An error names ``path``, not the temporary file."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as err:
        raise OSError(err.errno, err.strerror, str(path)) from None
    try:
        os.fchmod(fd, _file_mode())
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path, obj, *, indent: int = 1, sort_keys: bool = True) -> None:
    """``obj`` (:func:`jsonable` first) as a JSON file, written whole."""
    text = json.dumps(jsonable(obj), indent=indent, sort_keys=sort_keys, allow_nan=False)
    write_atomic(path, lambda f: f.write(text.encode()))
