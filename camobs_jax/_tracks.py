"""Recorded tracks on disk: the file format of ``camobs-jax estimate`` (read and write).

Two forms carry the same content; ω is in rad/s in the camera frame, sampled at the
frame times, and a missing track position is NaN (an empty cell in CSV):

- NPZ: ``t`` (T,), ``omega`` (T, 2) or (T, 3), ``pixels`` (T, N, 2), ``image_size``
  [width, height] (optional when the caller passes it); optionally the raw gyro
  stream ``gyro_t`` (G,) s and ``gyro`` (G, 3) rad/s at its own rate, on the
  camera's clock (written by ``camobs-jax track``; older files without it load).
- CSV: a header row ``t, omega_x, omega_y[, omega_z], u1, v1, ..., uN, vN``, then one
  row per frame; the image size is given by the caller (command line). A cell is a
  plain decimal number (``-1.5e-3``, ``.5``, ``5.``; surrounding spaces are ignored), or
  empty / ``nan`` for missing; Python-only spellings (``1_000``, ``0_00745``) and
  ``inf`` are errors naming the row, column and cell (:func:`csv_number`).

Sizes are checked before anything is allocated: an NPZ's arrays by their ``.npy``
headers (object arrays are refused, and nothing is decompressed first), a CSV by its
header and line count, both against the memory the batch fit would need
(``_limits.check_tracks_budget``).

Without ``omega_z`` the camera is taken to be pan-tilt (eq 10: ωz = 0).

In memory a file becomes a validated :class:`~camobs_jax._recording.Recording`."""

from __future__ import annotations

import csv
import json
import math
import os
import re

import numpy as np

from ._errors import CamobsInputError
from ._limits import check_npz_members, check_tracks_budget, npz_headers, read_npz
from ._recording import Recording, recording_from_arrays

# A CSV number: decimal digits with an optional point and exponent, nothing else.
_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")


def csv_number(cell: str) -> float:
    """A CSV cell (already stripped) as a finite float, or ``ValueError`` with the
    reason. Only plain decimal spellings are numbers: Python's ``float`` also reads
    ``1_000`` and ``0_00745`` (digit separators), ``inf``, ``infinity`` and non-ASCII
    digits, which no CSV writer produces and which hide a corrupted cell. ``nan`` is
    not finite here: callers that allow missing cells test for it first."""
    if _NUMBER.fullmatch(cell):
        v = float(cell)
        if not math.isfinite(v):
            raise ValueError(f"not finite ({cell}: out of the float range)")
        return v
    if cell.lower().lstrip("+-") in ("inf", "infinity", "nan"):
        raise ValueError(f"not finite ({cell})")
    try:
        python = float(cell)
    except ValueError:
        raise ValueError(f"not a number: {cell!r}") from None
    if "_" in cell:
        raise ValueError(f"not a plain number: {cell!r} ('_' digit separators are Python syntax, not CSV; "
                         f"Python's float would read {python:g}); write the number without them")
    raise ValueError(f"not a plain decimal number: {cell!r} (Python's float would read {python:g})")


def load_tracks(path, image_size=None) -> Recording:
    """Read and validate a tracks file (``.npz`` or ``.csv``, see the module docstring).

    ``image_size`` = (width, height) is required for CSV; for NPZ it overrides the
    file's ``image_size`` when given."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if not os.path.exists(path):
        raise CamobsInputError(f"tracks file not found: {path}")
    if os.path.isdir(path):
        raise CamobsInputError(f"{path} is a folder, not a tracks file (.npz or .csv)")
    gyro = {}
    if ext == ".npz":
        t, omega, pixels, size, gyro = _read_npz(path)
        if image_size is None:
            if size is None:
                raise CamobsInputError(f"{path}: no 'image_size' array; give the image size (image_size= W, H)")
            image_size = size
    elif ext == ".csv":
        try:
            t, omega, pixels = _read_csv(path)
        except UnicodeDecodeError as e:
            raise CamobsInputError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start}); a CSV tracks file "
                                   "is plain text") from None
        if image_size is None:
            raise CamobsInputError(f"{path}: CSV tracks need the image size (image_size= W, H)")
    else:
        raise CamobsInputError(f"{path}: unknown tracks file type {ext!r} (expected .npz or .csv)")
    try:
        return recording_from_arrays(t, omega, pixels, image_size, **gyro)
    except CamobsInputError as err:
        raise CamobsInputError(f"{path}: {err}") from err


def tracks_metadata(path) -> dict:
    """The ``meta`` of an NPZ tracks file (:func:`save_tracks`), {} when it has none
    (older files, CSV)."""
    path = os.fspath(path)
    if os.path.splitext(path)[1].lower() != ".npz":
        return {}
    headers = npz_headers(path)
    if "meta" not in headers:
        return {}
    check_npz_members(path, headers, ["meta"], what="its metadata")
    try:
        value = json.loads(str(read_npz(path, ["meta"], headers=headers)["meta"]))
    except ValueError as err:
        raise CamobsInputError(f"{path}: its 'meta' is not JSON ({err})") from None
    return value if isinstance(value, dict) else {}


def _read_npz(path):
    """The arrays of an NPZ tracks file. Every member's shape and dtype is read from
    its header first: object (pickled) arrays are refused, and so are files whose
    tracks would not fit the memory budget, before anything is decompressed."""
    headers = npz_headers(path)
    missing = [k for k in ("t", "omega", "pixels") if k not in headers]
    if missing:
        raise CamobsInputError(f"{path}: missing array(s) {missing}; an NPZ tracks file needs t, omega, pixels")
    if ("gyro_t" in headers) != ("gyro" in headers):
        raise CamobsInputError(f"{path}: a raw gyro stream needs both 'gyro_t' and 'gyro'")
    names = [k for k in ("t", "omega", "pixels", "image_size", "gyro_t", "gyro") if k in headers]
    check_npz_members(path, headers, names, what="its tracks")   # pickles first: they are never read
    shape = headers["pixels"][0]
    if len(shape) == 3:
        check_tracks_budget(shape[0], shape[1], what=f"{path}: its tracks")
    data = read_npz(path, names, headers=headers)
    arrays = {k: data[k] for k in ("t", "omega", "pixels")}
    size = data.get("image_size")
    gyro = {k: np.asarray(data[k], float) for k in ("gyro_t", "gyro") if k in data}
    try:
        t, omega, pixels = (np.asarray(arrays[k], float) for k in ("t", "omega", "pixels"))
    except (TypeError, ValueError) as err:
        raise CamobsInputError(f"{path}: t, omega and pixels must be numeric arrays ({err})") from err
    return t, omega, pixels, size, gyro


def _count_lines(path) -> int:
    n, last = 0, b"\n"
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            n += chunk.count(b"\n")
            last = chunk[-1:]
    return n + (last != b"\n")


def _read_csv(path):
    n_lines = _count_lines(path)
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        first = next((r for r in reader if any(c.strip() for c in r)), None)
        if first is not None:   # the size is known from the header and the line count: check it first
            n_cols = len(first)
            check_tracks_budget(max(n_lines - 1, 1), max((n_cols - 3) // 2, 1), what=f"{path}: its tracks")
            rows = [first] + [r for r in reader if any(c.strip() for c in r)]
        else:
            rows = []
    if not rows:
        raise CamobsInputError(f"{path}: empty CSV file")
    header = [c.strip() for c in rows[0]]
    n_omega = 3 if len(header) > 3 and header[3] == "omega_z" else 2
    n_px = len(header) - 1 - n_omega
    expect = ["t", "omega_x", "omega_y", "omega_z"][: 1 + n_omega]
    expect += [f"{c}{i}" for i in range(1, n_px // 2 + 1) for c in "uv"]
    if n_px <= 0 or n_px % 2 or header != expect:
        raise CamobsInputError(
            f"{path}: wrong shape: CSV header must be t, omega_x, omega_y[, omega_z], u1, v1, ..., uN, vN; "
            f"got {', '.join(header)}"
        )
    if len(rows) < 2:
        raise CamobsInputError(f"{path}: too few frames: the CSV has a header and no data rows")
    values = np.full((len(rows) - 1, len(header)), np.nan)
    for r, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise CamobsInputError(
                f"{path}: wrong shape: CSV row {r} has {len(row)} cells, the header has {len(header)}"
            )
        for c, cell in enumerate(row):
            cell = cell.strip()
            if cell == "" or cell.lower() == "nan":
                continue
            try:
                values[r - 2, c] = csv_number(cell)
            except ValueError as err:
                raise CamobsInputError(f"{path}: CSV row {r}, column {header[c]}: {err}") from None
    t = values[:, 0]
    omega = values[:, 1 : 1 + n_omega]
    pixels = values[:, 1 + n_omega :].reshape(len(rows) - 1, -1, 2)
    return t, omega, pixels


def save_tracks(path, tracks: Recording, meta: dict | None = None) -> None:
    """Write ``tracks`` as NPZ or CSV (by extension), NaN/empty where missing. The raw
    gyro stream, if any, and ``meta`` (JSON-ready: where the gyro came from, the
    camera; :func:`tracks_metadata` reads it) go into the NPZ only (a CSV has one row
    per frame)."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    t = np.asarray(tracks.ts)
    omega = np.asarray(tracks.omega if tracks.has_omega_z else tracks.omega[:, :2])
    pixels = np.asarray(tracks.pixels_nan())
    if ext == ".npz":
        with open(path, "wb") as fh:   # a handle: np.savez would append ".npz" to "x.NPZ"
            extra = {} if tracks.gyro_t is None else {"gyro_t": np.asarray(tracks.gyro_t),
                                                      "gyro": np.asarray(tracks.gyro)}
            if meta:
                extra["meta"] = np.array(json.dumps(meta))
            np.savez(fh, t=t, omega=omega, pixels=pixels, image_size=np.array(tracks.image_size), **extra)
    elif ext == ".csv":
        names = ["t", "omega_x", "omega_y"] + (["omega_z"] if tracks.has_omega_z else [])
        names += [f"{c}{i}" for i in range(1, pixels.shape[1] + 1) for c in "uv"]
        flat = np.concatenate([t[:, None], omega, pixels.reshape(t.shape[0], -1)], axis=1)
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(names)
            for row in flat:
                w.writerow(["" if not np.isfinite(v) else repr(float(v)) for v in row])
    else:
        raise CamobsInputError(f"{path}: unknown tracks file type {ext!r} (expected .npz or .csv)")
