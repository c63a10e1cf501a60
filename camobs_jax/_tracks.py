"""Recorded tracks on disk: the file format of ``camobs-jax estimate`` (read and write).

Two forms carry the same content; ω is in rad/s in the camera frame, sampled at the
frame times, and a missing track position is NaN (an empty cell in CSV):

- NPZ: ``t`` (T,), ``omega`` (T, 2) or (T, 3), ``pixels`` (T, N, 2), ``image_size``
  [width, height] (optional when the caller passes it); optionally the raw gyro
  stream ``gyro_t`` (G,) s and ``gyro`` (G, 3) rad/s at its own rate, on the
  camera's clock (written by ``camobs-jax track``; older files without it load).
- CSV: a header row ``t, omega_x, omega_y[, omega_z], u1, v1, ..., uN, vN``, then one
  row per frame; the image size is given by the caller (command line).

Without ``omega_z`` the camera is taken to be pan-tilt (eq 10: ωz = 0).

In memory a file becomes a validated :class:`~camobs_jax._recording.Recording`."""

from __future__ import annotations

import csv
import os

import numpy as np

from ._errors import CamobsInputError
from ._recording import Recording, recording_from_arrays


def load_tracks(path, image_size=None) -> Recording:
    """Read and validate a tracks file (``.npz`` or ``.csv``, see the module docstring).

    ``image_size`` = (width, height) is required for CSV; for NPZ it overrides the
    file's ``image_size`` when given."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if not os.path.exists(path):
        raise CamobsInputError(f"tracks file not found: {path}")
    gyro = {}
    if ext == ".npz":
        t, omega, pixels, size, gyro = _read_npz(path)
        if image_size is None:
            if size is None:
                raise CamobsInputError(f"{path}: no 'image_size' array; give the image size (--image-size W H)")
            image_size = size
    elif ext == ".csv":
        t, omega, pixels = _read_csv(path)
        if image_size is None:
            raise CamobsInputError(f"{path}: CSV tracks need the image size (--image-size W H)")
    else:
        raise CamobsInputError(f"{path}: unknown tracks file type {ext!r} (expected .npz or .csv)")
    try:
        return recording_from_arrays(t, omega, pixels, image_size, **gyro)
    except CamobsInputError as err:
        raise CamobsInputError(f"{path}: {err}") from err


def _read_npz(path):
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as err:  # zipfile / pickle errors: name the file, not the library
        raise CamobsInputError(f"{path}: not a readable NPZ file ({err})") from err
    with data:
        missing = [k for k in ("t", "omega", "pixels") if k not in data.files]
        if missing:
            raise CamobsInputError(f"{path}: missing array(s) {missing}; an NPZ tracks file needs t, omega, pixels")
        arrays = {k: data[k] for k in ("t", "omega", "pixels")}
        size = data["image_size"] if "image_size" in data.files else None
        if ("gyro_t" in data.files) != ("gyro" in data.files):
            raise CamobsInputError(f"{path}: a raw gyro stream needs both 'gyro_t' and 'gyro'")
        gyro = {k: np.asarray(data[k], float) for k in ("gyro_t", "gyro") if k in data.files}
    try:
        t, omega, pixels = (np.asarray(arrays[k], float) for k in ("t", "omega", "pixels"))
    except (TypeError, ValueError) as err:
        raise CamobsInputError(f"{path}: t, omega and pixels must be numeric arrays ({err})") from err
    return t, omega, pixels, size, gyro


def _read_csv(path):
    with open(path, newline="") as fh:
        rows = [r for r in csv.reader(fh) if any(c.strip() for c in r)]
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
                values[r - 2, c] = float(cell)
            except ValueError as err:
                raise CamobsInputError(f"{path}: CSV row {r}, column {header[c]}: not a number: {cell!r}") from err
    t = values[:, 0]
    omega = values[:, 1 : 1 + n_omega]
    pixels = values[:, 1 + n_omega :].reshape(len(rows) - 1, -1, 2)
    return t, omega, pixels


def save_tracks(path, tracks: Recording) -> None:
    """Write ``tracks`` as NPZ or CSV (by extension), NaN/empty where missing. The raw
    gyro stream, if any, goes into the NPZ only (a CSV has one row per frame)."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    t = np.asarray(tracks.ts)
    omega = np.asarray(tracks.omega if tracks.has_omega_z else tracks.omega[:, :2])
    pixels = np.asarray(tracks.pixels_nan())
    if ext == ".npz":
        with open(path, "wb") as fh:   # a handle: np.savez would append ".npz" to "x.NPZ"
            extra = {} if tracks.gyro_t is None else {"gyro_t": np.asarray(tracks.gyro_t),
                                                      "gyro": np.asarray(tracks.gyro)}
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
