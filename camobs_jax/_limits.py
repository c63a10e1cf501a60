"""Sizes checked before allocating: one memory budget, the memory models that say what
an input would need, and an NPZ reader that looks at every array's header before it
decompresses anything.

**The budget.** :func:`memory_budget` is ``CAMOBS_JAX_MEMORY_LIMIT`` (bytes, or a number
with a suffix ``K``, ``M``, ``G``, ``T``: powers of 1024, e.g. ``8G``, ``512M``,
``1.5G``), else :data:`DEFAULT_MEMORY_BUDGET` = 4 GiB. It bounds the memory an input
makes the toolkit allocate, beyond the ~0.7 GB that Python, JAX and XLA take by
themselves; an input whose model exceeds it is refused with a
:class:`~camobs_jax._errors.CamobsInputError` that states the bytes it would need, the
budget, and how to raise it (:func:`check_budget`). The models are rough and err on the
large side (see each one for the measurements it was calibrated on).

**The models.**

- :func:`estimate_batch_bytes`: the batch fit of ``camobs-jax estimate`` on T frames and
  N tracks. It forms dense P×P matrices (P = 4 + 2N unknowns: the Gauss-Newton matrix,
  its scaled copy, Cholesky factor, covariance, sandwich pieces) and per-observation
  arrays of T×N×2 values (residuals, robust weights, Jacobian blocks of every stage).
  With the gyro-stream model (a time offset or gyro noise) it also forms the dense
  Jacobian of every pixel on the 4 + 2N geometric unknowns and 3(T-1)-square matrices.
- :func:`simulate_bytes`: one configured run (``camobs-jax simulate``, each sweep
  trajectory): truth, measurements, saved estimator states and outputs, T frames × N
  points.

**NPZ files.** :func:`npz_headers` reads each member's shape and dtype from the ``.npy``
header inside the zip (nothing is decompressed beyond the header), and
:func:`read_npz` refuses object arrays (pickles) and members whose declared size
exceeds the budget before it decompresses them, so a small file that inflates to
gigabytes is refused with the memory it would need."""

from __future__ import annotations

import math
import os
import re
import zipfile

import numpy as np

from ._errors import CamobsInputError

MEMORY_LIMIT_ENV = "CAMOBS_JAX_MEMORY_LIMIT"
# Default budget: what an ordinary laptop can give one command besides the runtime itself.
DEFAULT_MEMORY_BUDGET = 4 * 2**30

_SUFFIX = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def parse_bytes(text: str, what: str = MEMORY_LIMIT_ENV) -> int:
    """``"4294967296"``, ``"8G"``, ``"512M"``, ``"1.5GiB"``, ``"2 GB"`` -> bytes (the
    suffixes are powers of 1024 whether or not they end in ``B``/``iB``)."""
    m = re.fullmatch(r"\s*([0-9]+(?:\.[0-9]*)?(?:[eE][0-9]+)?)\s*([KMGT]?)(?:i?B)?\s*", str(text), re.IGNORECASE)
    if m is None:
        raise CamobsInputError(f"{what}={text!r}: not a size; give bytes or a number with K, M, G or T (e.g. 8G)")
    value = float(m.group(1)) * _SUFFIX[m.group(2).upper()]
    if not (math.isfinite(value) and value >= 1):
        raise CamobsInputError(f"{what}={text!r}: the memory budget must be at least 1 byte")
    return int(value)


def memory_budget() -> int:
    """Bytes an input may make the toolkit allocate (module docstring)."""
    text = os.environ.get(MEMORY_LIMIT_ENV, "").strip()
    return DEFAULT_MEMORY_BUDGET if not text else parse_bytes(text)


def format_bytes(n: int | float) -> str:
    """``1.9 GiB``, ``512 MiB``, ``3.2 TiB`` (binary units, as the budget)."""
    n = float(n)
    for unit, scale in (("EiB", 2**60), ("PiB", 2**50), ("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20),
                        ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{int(n)} B"


def check_budget(what: str, nbytes: int | float, hint: str = "") -> None:
    """Raise a :class:`CamobsInputError` if ``nbytes`` exceeds :func:`memory_budget`:
    "``what`` would need about X, above the memory budget of Y; ``hint``, or raise the
    budget with CAMOBS_JAX_MEMORY_LIMIT=..."."""
    budget = memory_budget()
    if not nbytes > budget:
        return
    raise CamobsInputError(
        f"{what} would need about {format_bytes(nbytes)} of memory, above the memory budget of "
        f"{format_bytes(budget)}; {hint + ', or ' if hint else ''}raise the budget with "
        f"{MEMORY_LIMIT_ENV}=<bytes, or e.g. {_suggest(nbytes)}> if the machine has the memory")


def _suggest(nbytes: int | float) -> str:
    for suffix, scale in (("T", 2**40), ("G", 2**30)):
        if nbytes >= scale:
            return f"{math.ceil(nbytes / scale * 1.25)}{suffix}"
    return f"{math.ceil(nbytes / 2**20 * 1.25)}M"


# --- memory models (bytes; calibrated by peak RSS with /usr/bin/time -v, 2-core CPU host) ---

# Batch fit, float64: dense P×P matrices alive at once, and bytes per (frame, track).
# Measured (peak RSS above the ~0.75 GB of a 10-track run): T = 301 frames with N = 1000,
# 2000, 3000 tracks: +0.27, +0.75, +1.59 GB (about 6, 6 and 5.5 P×P float64 matrices);
# T = 3001, N = 400: +0.46 GB (380 B per frame and track). N = 10,000 segfaulted in
# OpenBLAS at 15.6 GB (issue 16). The model below gives 0.30, 0.99, 2.05, 0.49 and 20 GB.
BATCH_DENSE_MATRICES = 6
BATCH_BYTES_PER_OBSERVATION = 384
# Gyro-stream model (time offset or gyro noise): per-track local Jacobians (T, N, 2, L),
# L <= 13, their temporaries through the rotation chain, and the robust start's
# candidates (in batches of 8). Measured since the normal equations became per-track
# (the dense (T, N, 2, P) Jacobian took 6.97 GB here): T = 301, N = 400 with the Huber
# loss, a bias and a time offset peaked at +1.22 GB.
GYRO_BYTES_PER_OBSERVATION = 12_000   # per (frame, track)
GYRO_SQUARE_MATRICES = 8          # 3(T-1)-square float64 matrices (Woodbury core, its factor)


def estimate_batch_bytes(n_frames: int, n_tracks: int, n_gyro: int = 0, *, gyro_model: bool = False) -> int:
    """Peak bytes the batch fit of ``camobs-jax estimate`` needs on ``n_frames`` frames
    and ``n_tracks`` tracks (P = 4 + 2N unknowns, plus bias and time offset), beyond
    the runtime's own. ``gyro_model``: the fit uses the gyro-stream model (a time
    offset or gyro noise; :mod:`camobs_jax._gyro`), with ``n_gyro`` raw gyro samples
    (0: the gyro at the frame times)."""
    t, n = int(n_frames), int(n_tracks)
    p = 4 + 2 * n + 4
    total = BATCH_DENSE_MATRICES * 8 * p * p + BATCH_BYTES_PER_OBSERVATION * t * n
    if gyro_model:
        total += GYRO_BYTES_PER_OBSERVATION * t * n + GYRO_SQUARE_MATRICES * 8 * (3 * t) ** 2
        total += 8 * 32 * max(int(n_gyro), t)           # stream, its windows and weights
    return int(total)


def check_tracks_budget(n_frames: int, n_tracks: int, what: str = "these tracks") -> None:
    """Refuse a recording whose batch fit (:func:`estimate_batch_bytes`, the plain
    model) would exceed the budget, naming its size."""
    need = estimate_batch_bytes(n_frames, n_tracks)
    check_budget(f"{what} ({n_tracks} tracks x {n_frames} frames; the batch fit forms "
                 f"{BATCH_DENSE_MATRICES} dense {4 + 2 * n_tracks}x{4 + 2 * n_tracks} matrices)", need,
                 "keep fewer tracks (when tracking: max_output_tracks=200, `camobs-jax track --max-output-tracks 200`) "
                 "or fewer frames")


# Simulated run, float64. Measured (peak RSS above a 10 s run's ~0.61-0.64 GB, random
# scene): 90,001 frames with N = 4 points: +0.10 GB (EKF), +0.16 GB (paper observer);
# N = 40: +0.78 GB (EKF), +0.95 GB (paper observer). The model below gives 0.21 and
# 1.25 GB. `duration = 1e7` s at
# 30 fps tried one 19.2 GB allocation (issue 16); the model gives 644 GiB.
SIMULATE_BYTES_PER_POINT_FRAME = 320
SIMULATE_BYTES_PER_FRAME = 1024
# The pixel EKF's covariance is (2N + 7)-square; a few copies live in each RK4 step.
SIMULATE_SQUARE_MATRICES = 8


def simulate_bytes(n_frames: int, n_points: int) -> int:
    """Peak bytes of one configured run of ``n_frames`` frames and ``n_points`` points
    (``camobs-jax simulate``; a sweep holds one per trajectory of a chunk)."""
    t, n = int(n_frames), int(n_points)
    return int(t * (SIMULATE_BYTES_PER_POINT_FRAME * n + SIMULATE_BYTES_PER_FRAME)
               + SIMULATE_SQUARE_MATRICES * 8 * (2 * n + 8) ** 2)


# --- NPZ members, by their headers ---

def npz_headers(path) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Each member of an NPZ file: name (without ``.npy``) -> (shape, dtype), read from
    the ``.npy`` headers; only the headers are decompressed. Raises
    :class:`CamobsInputError` naming the file for a file that is not an NPZ archive."""
    path = os.fspath(path)
    out = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with zf.open(info) as fh:
                    out[info.filename[:-4]] = _npy_header(fh)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, ValueError, EOFError) as err:
        raise CamobsInputError(f"{path}: not a readable NPZ file ({err})") from err
    return out


def _npy_header(fh):
    version = np.lib.format.read_magic(fh)
    if version == (1, 0):
        shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
    elif version == (2, 0):
        shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
    else:   # (3, 0): utf-8 field names; same header otherwise
        shape, _, dtype = np.lib.format._read_array_header(fh, version)
    return tuple(int(s) for s in shape), dtype


def npz_member_bytes(shape, dtype) -> int:
    return int(math.prod(shape)) * int(dtype.itemsize)


def check_npz_members(path, headers: dict, names=None, what: str = "") -> None:
    """Refuse object (pickled) members and, together, members bigger than the budget.
    ``names``: the members that will be read (default all)."""
    names = list(headers) if names is None else [k for k in names if k in headers]
    for k in names:
        shape, dtype = headers[k]
        if dtype.hasobject:
            raise CamobsInputError(f"{path}: array {k!r} holds Python objects (a pickle, dtype {dtype}), which "
                                   "is never loaded; save plain numeric arrays (np.savez of float arrays)")
    total = sum(npz_member_bytes(*headers[k]) for k in names)
    big = max(names, key=lambda k: npz_member_bytes(*headers[k]), default=None)
    detail = "" if big is None else f"; the largest, {big!r} {headers[big][0]} {headers[big][1]}, alone " \
                                    f"{format_bytes(npz_member_bytes(*headers[big]))}"
    check_budget(f"{path}: reading {what or 'its arrays'} (decompressed{detail})", total,
                 "check the file's array shapes")


def read_npz(path, names=None, *, headers: dict | None = None) -> dict[str, np.ndarray]:
    """The members ``names`` (default all) of an NPZ file, after
    :func:`check_npz_members` on their headers; missing names are left out."""
    path = os.fspath(path)
    headers = npz_headers(path) if headers is None else headers
    names = list(headers) if names is None else [k for k in names if k in headers]
    check_npz_members(path, headers, names)
    out = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for k in names:
                with zf.open(k + ".npy") as fh:
                    out[k] = np.lib.format.read_array(fh, allow_pickle=False)
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as err:
        raise CamobsInputError(f"{path}: not a readable NPZ file ({err})") from err
    return out
