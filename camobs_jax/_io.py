"""Recorded tracks: the file format of ``camobs-jax estimate`` and its validation.

Two forms carry the same content; ω is in rad/s in the camera frame, sampled at the
frame times, and a missing track position is NaN (an empty cell in CSV):

- NPZ: ``t`` (T,), ``omega`` (T, 2) or (T, 3), ``pixels`` (T, N, 2), ``image_size``
  [width, height] (optional when the caller passes it).
- CSV: a header row ``t, omega_x, omega_y[, omega_z], u1, v1, ..., uN, vN``, then one
  row per frame; the image size is given by the caller (command line).

Without ``omega_z`` the camera is taken to be pan-tilt (eq 10: ωz = 0).

In memory, :class:`Tracks` holds the missing positions as 0 with ``mask`` false (NaN
would poison gradients through ``jnp.where``)."""

from __future__ import annotations

import csv
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ._errors import CamobsInputError
from ._measurements import Measurements, check_excitation
from ._scene import check_assumption_1

# Below this many frames no estimator here has anything to average over.
MIN_FRAMES = 10
# A track seen in fewer frames than this constrains nothing (its bearing takes it all).
MIN_TRACK_FRAMES = 2


class Tracks(eqx.Module):
    """Validated tracks: frame times ``ts`` (T,), body rates ``omega`` (T, 3) in rad/s
    (ωz = 0 when the file had none), ``pixels`` (T, N, 2) with 0 where missing,
    ``mask`` (T, N) true where observed, ``track_ids`` (N,) the 0-based column of each
    kept track in the file, ``image_size`` (width, height) and ``has_omega_z``."""

    ts: Float[Array, " T"]
    omega: Float[Array, "T 3"]
    pixels: Float[Array, "T N 2"]
    mask: Bool[Array, "T N"]
    track_ids: Int[Array, " N"]
    image_size: tuple[int, int] = eqx.field(static=True)
    has_omega_z: bool = eqx.field(static=True, default=False)

    @property
    def n_frames(self) -> int:
        return self.ts.shape[-1]

    @property
    def n_tracks(self) -> int:
        return self.pixels.shape[-2]

    def pixels_nan(self) -> Float[Array, "T N 2"]:
        """Pixels with NaN where missing (the on-disk convention)."""
        return jnp.where(self.mask[..., None], self.pixels, jnp.nan)


def _is_traced(*xs) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in xs)


def _image_size(image_size) -> tuple[int, int]:
    size = np.asarray(image_size, dtype=float).reshape(-1)
    if size.shape != (2,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
        raise CamobsInputError(
            f"image_size must be two positive numbers [width, height], got {np.asarray(image_size).tolist()}"
        )
    if np.any(size != np.round(size)):
        raise CamobsInputError(f"image_size must be whole pixels, got {size.tolist()}")
    return int(size[0]), int(size[1])


def tracks_from_arrays(
    t, omega, pixels, image_size, *, mask=None, validate: bool = True
) -> Tracks:
    """Build :class:`Tracks` from arrays in the file convention (NaN = missing).

    ``omega`` is (T, 2) or (T, 3); ``mask`` (T, N), if given, marks further positions
    as missing. With ``validate`` (the default, host values only) every check of
    :func:`validate_tracks` runs and tracks seen in fewer than 2 frames are dropped;
    with traced inputs (inside ``jax.vmap``/``jit``) nothing is checked or dropped."""
    size = _image_size(image_size) if not _is_traced(image_size) else tuple(image_size)
    traced = _is_traced(t, omega, pixels, mask)
    xp = jnp if traced else np
    t, omega, pixels = (xp.asarray(a, float) for a in (t, omega, pixels))
    if validate and not traced:
        _check_shapes(t, omega, pixels)
        if mask is not None:
            mask = np.asarray(mask, bool)
            if mask.shape != pixels.shape[:2]:
                raise CamobsInputError(f"mask must have shape {pixels.shape[:2]} (T, N), got {mask.shape}")
    has_z = omega.shape[-1] == 3
    if not has_z:
        omega = xp.concatenate([omega, xp.zeros_like(omega[..., :1])], axis=-1)
    observed = xp.all(xp.isfinite(pixels), axis=-1) if mask is None else (
        xp.asarray(mask, bool) & xp.all(xp.isfinite(pixels), axis=-1))
    if validate and not traced:
        keep = validate_tracks(t, omega, pixels, observed, size)
        pixels, observed = pixels[:, keep], observed[:, keep]
        ids = np.nonzero(keep)[0]
    else:
        ids = xp.arange(pixels.shape[-2])
    pixels = xp.where(observed[..., None], pixels, 0.0)
    return Tracks(jnp.asarray(t, float), jnp.asarray(omega, float), jnp.asarray(pixels, float),
                  jnp.asarray(observed), jnp.asarray(ids), size, bool(has_z))


def _check_shapes(t, omega, pixels) -> None:
    if t.ndim != 1:
        raise CamobsInputError(f"wrong shape: t must be 1-D (T,), got shape {t.shape}")
    n_t = t.shape[0]
    if omega.ndim != 2 or omega.shape[0] != n_t or omega.shape[1] not in (2, 3):
        raise CamobsInputError(
            f"wrong shape: omega must have shape (T={n_t}, 2) or (T={n_t}, 3), got {omega.shape}"
        )
    if pixels.ndim != 3 or pixels.shape[0] != n_t or pixels.shape[2] != 2:
        raise CamobsInputError(f"wrong shape: pixels must have shape (T={n_t}, N, 2), got {pixels.shape}")


def validate_tracks(t, omega, pixels, observed, image_size) -> np.ndarray:
    """Host-side checks, each failing with its own message; returns the boolean
    selection of usable tracks (seen in at least ``MIN_TRACK_FRAMES`` frames)."""
    t, omega, pixels, observed = (np.asarray(a) for a in (t, omega, pixels, observed))
    _check_shapes(t, omega, pixels)
    if not np.all(np.isfinite(t)):
        k = int(np.nonzero(~np.isfinite(t))[0][0])
        raise CamobsInputError(f"t is not finite at frame {k}")
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.nonzero(dt <= 0)[0][0]) + 1
        raise CamobsInputError(
            f"t is not strictly increasing: t[{k}] = {t[k]:g} s follows t[{k - 1}] = {t[k - 1]:g} s"
        )
    if t.shape[0] < MIN_FRAMES:
        raise CamobsInputError(f"too few frames: {t.shape[0]}, need at least {MIN_FRAMES}")
    bad_w = ~np.all(np.isfinite(omega), axis=1)
    if np.any(bad_w):
        k = int(np.nonzero(bad_w)[0][0])
        raise CamobsInputError(
            f"omega is not finite at frame {k} (t = {t[k]:g} s); the gyro must cover every frame"
        )
    check_excitation(t, omega)
    if np.any(np.isinf(pixels)):
        k, n = (int(v) for v in np.argwhere(np.isinf(pixels))[0][:2])
        raise CamobsInputError(f"pixels contain inf (frame {k}, track {n + 1}); use NaN for missing")
    counts = observed.sum(axis=0)
    usable = counts >= MIN_TRACK_FRAMES
    if usable.sum() < 4:
        raise CamobsInputError(
            f"fewer than 4 usable tracks: {int(usable.sum())} of {pixels.shape[1]} tracks are seen in "
            f"at least {MIN_TRACK_FRAMES} frames (Assumption 1 needs N >= 4)"
        )
    together = (observed & usable[None]).sum(axis=1)
    best = int(np.argmax(together))
    if together[best] < 4:
        raise CamobsInputError(
            f"fewer than 4 usable tracks in any one frame (at most {int(together[best])}, at frame {best}); "
            "Assumption 1 needs 4 points seen together"
        )
    sel = observed[best] & usable
    check_assumption_1(pixels[best][sel], what=f"tracks seen in frame {best}")
    return usable


def load_tracks(path, image_size=None) -> Tracks:
    """Read and validate a tracks file (``.npz`` or ``.csv``, see the module docstring).

    ``image_size`` = (width, height) is required for CSV; for NPZ it overrides the
    file's ``image_size`` when given."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if not os.path.exists(path):
        raise FileNotFoundError(f"tracks file not found: {path}")
    if ext == ".npz":
        t, omega, pixels, size = _read_npz(path)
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
    return tracks_from_arrays(t, omega, pixels, image_size)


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
    try:
        t, omega, pixels = (np.asarray(arrays[k], float) for k in ("t", "omega", "pixels"))
    except (TypeError, ValueError) as err:
        raise CamobsInputError(f"{path}: t, omega and pixels must be numeric arrays ({err})") from err
    return t, omega, pixels, size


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


def save_tracks(path, tracks: Tracks) -> None:
    """Write ``tracks`` as NPZ or CSV (by extension), NaN/empty where missing."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    t = np.asarray(tracks.ts)
    omega = np.asarray(tracks.omega if tracks.has_omega_z else tracks.omega[:, :2])
    pixels = np.asarray(tracks.pixels_nan())
    if ext == ".npz":
        with open(path, "wb") as fh:   # a handle: np.savez would append ".npz" to "x.NPZ"
            np.savez(fh, t=t, omega=omega, pixels=pixels, image_size=np.array(tracks.image_size))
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


def tracks_to_measurements(tracks: Tracks) -> Measurements:
    """The observers' view: (ωx, ωy) only (they assume pan-tilt, eq 10), 0-filled
    pixels with the mask."""
    return Measurements(tracks.ts, tracks.pixels, tracks.omega[..., :2], tracks.mask, tracks.image_size)


def tracks_from_measurements(meas: Measurements, omega_z=None) -> Tracks:
    """Simulated measurements as tracks (no validation, vmap/jit friendly).

    ``omega_z`` (T,) adds a measured roll rate; without it ωz = 0 is assumed."""
    pixels = jnp.where(meas.mask[..., None], meas.pixels, 0.0)
    if omega_z is None:
        omega = jnp.concatenate([meas.omega, jnp.zeros_like(meas.omega[..., :1])], axis=-1)
    else:
        omega = jnp.concatenate([meas.omega, jnp.asarray(omega_z)[..., None]], axis=-1)
    ids = jnp.broadcast_to(jnp.arange(pixels.shape[-2]), pixels.shape[:-3] + pixels.shape[-2:-1])
    return Tracks(meas.ts, omega, pixels, meas.mask, ids, meas.image_size, omega_z is not None)
