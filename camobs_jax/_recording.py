"""One recording type for simulated measurements and recorded tracks, and its one validator.

A :class:`Recording` is what a camera and a gyro deliver: frame times, the pixels
of N tracked points (0 where a point is not observed, with ``mask`` false), and
the body rate ω = (ωx, ωy, ωz) in rad/s in the camera frame of eq 4 (x right,
y down, z forward) at the frame times. A pan-tilt recording (eq 10) has ωz = 0
and ``has_omega_z`` false. Optionally it carries the raw gyro stream at its own
rate (``gyro_t``, ``gyro``), for fits that estimate a time offset.

Missing positions are held as 0, not NaN, because NaN poisons gradients through
``jnp.where``; :meth:`Recording.pixels_nan` gives the on-disk convention."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from ._errors import CamobsInputError
from ._scene import check_assumption_1

# Below this many frames no estimator here has anything to average over.
MIN_FRAMES = 10
# A track seen in fewer frames than this constrains nothing (its bearing takes it all).
MIN_TRACK_FRAMES = 2
# Rotation range (rad) below which an axis counts as not excited: at f ~ 1000 px it
# moves the image by about 1 px, far too little to calibrate from.
MIN_ROTATION_RANGE = 1e-3
# Observed pixels may lie this far outside [0, W] x [0, H] (sub-pixel corners at the border).
IMAGE_MARGIN = 2.0
# Body rates above this |ω| (rad/s, ~2900 deg/s, 8 turns a second) are not a camera
# turning: a gyro logged in deg/s or mdeg/s, raw counts, or a corrupted cell.
MAX_OMEGA = 50.0


def omega_limit_problem(omega, what: str = "omega", where=None) -> str | None:
    """Why the rates ``omega`` (S, 2|3) rad/s are not physical, or None: the first
    sample with |ω| > :data:`MAX_OMEGA`. ``where(k)`` names sample k (default "sample k")."""
    w = np.asarray(omega, float)
    if w.size == 0:
        return None
    norm = np.sqrt(np.sum(np.where(np.isfinite(w), w, 0.0) ** 2, axis=-1))
    bad = np.nonzero(norm > MAX_OMEGA)[0]
    if not len(bad):
        return None
    k = int(bad[0])
    at = where(k) if where is not None else f"sample {k}"
    count = f"{len(bad)} samples" if len(bad) > 1 else "the only sample"
    return (f"{what}: |omega| = {norm[k]:.4g} rad/s at {at} ({count} above {MAX_OMEGA:g} rad/s, "
            f"~{np.degrees(MAX_OMEGA):.0f} deg/s: faster than a camera turns); omega must be in rad/s: a gyro "
            "logged in deg/s reads 57x too large (multiply by pi/180), mdeg/s or raw counts more; check the "
            "unit, the scale and the columns")


class Recording(eqx.Module):
    """Frame times ``ts`` (T,) s; ``pixels`` (T, N, 2) px, origin at the top-left
    corner, 0 where missing; ``omega`` (T, 3) rad/s; ``mask`` (T, N) true where
    observed; ``track_ids`` (N,) the 0-based column of each point in its source
    file (or 0..N-1); ``image_size`` (width, height) px; ``has_omega_z`` whether ωz
    was measured (else it is 0: pan-tilt, eq 10); optional raw gyro ``gyro_t`` (G,) s
    and ``gyro`` (G, 3) rad/s on the camera clock."""

    ts: Float[Array, " T"]
    pixels: Float[Array, "T N 2"]
    omega: Float[Array, "T 3"]
    mask: Bool[Array, "T N"]
    track_ids: Int[Array, " N"]
    image_size: tuple[int, int] = eqx.field(static=True)
    has_omega_z: bool = eqx.field(static=True, default=False)
    gyro_t: Float[Array, " G"] | None = None
    gyro: Float[Array, "G 3"] | None = None

    def __init__(self, ts, pixels, omega, mask=None, *, image_size, track_ids=None, has_omega_z=False,
                 gyro_t=None, gyro=None):
        self.ts = jnp.asarray(ts, float)
        self.pixels = jnp.asarray(pixels, float)
        omega = jnp.asarray(omega, float)
        if omega.shape[-1] == 2:   # pan-tilt data: ωz = 0 (eq 10)
            omega = jnp.concatenate([omega, jnp.zeros_like(omega[..., :1])], axis=-1)
        self.omega = omega
        self.mask = (jnp.ones(self.pixels.shape[:-1], bool) if mask is None else jnp.asarray(mask, bool))
        n = self.pixels.shape[-2]
        self.track_ids = jnp.broadcast_to(jnp.arange(n), self.pixels.shape[:-3] + (n,)) \
            if track_ids is None else jnp.asarray(track_ids)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.has_omega_z = bool(has_omega_z)
        self.gyro_t = None if gyro_t is None else jnp.asarray(gyro_t, float)
        self.gyro = None if gyro is None else jnp.asarray(gyro, float)

    @property
    def n_frames(self) -> int:
        return self.ts.shape[-1]

    @property
    def n_points(self) -> int:
        return self.pixels.shape[-2]

    def pixels_nan(self) -> Float[Array, "T N 2"]:
        """Pixels with NaN where missing (the on-disk convention)."""
        return jnp.where(self.mask[..., None], self.pixels, jnp.nan)

    def select(self, frames=slice(None), points=slice(None)) -> "Recording":
        """The recording restricted to some frames and points (host-side indices)."""
        return Recording(self.ts[frames], self.pixels[frames][:, points], self.omega[frames],
                         self.mask[frames][:, points], image_size=self.image_size,
                         track_ids=self.track_ids[points], has_omega_z=self.has_omega_z,
                         gyro_t=self.gyro_t, gyro=self.gyro)


def is_traced(*xs) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(xs))


def image_size_of(image_size) -> tuple[int, int]:
    size = np.asarray(image_size, dtype=float).reshape(-1)
    if size.shape != (2,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
        raise CamobsInputError(
            f"image_size must be two positive numbers [width, height], got {np.asarray(image_size).tolist()}"
        )
    if np.any(size != np.round(size)):
        raise CamobsInputError(f"image_size must be whole pixels, got {size.tolist()}")
    return int(size[0]), int(size[1])


def recording_from_arrays(
    t: ArrayLike, omega: ArrayLike, pixels: ArrayLike, image_size, *, mask: ArrayLike | None = None,
    gyro_t: ArrayLike | None = None, gyro: ArrayLike | None = None, validate: bool = True,
    min_frames: int = MIN_FRAMES,
) -> Recording:
    """A :class:`Recording` from arrays in the file convention (NaN = missing).

    ``omega`` is (T, 2) = (ωx, ωy) or (T, 3); ``mask`` (T, N), if given, marks further
    positions as missing. With ``validate`` (the default; host values only) every check
    of :func:`validate_recording` runs and tracks seen in fewer than 2 frames are
    dropped; traced inputs (inside ``jax.vmap``/``jit``) are neither checked nor dropped."""
    traced = is_traced(t, omega, pixels, mask)
    size = image_size_of(image_size) if not is_traced(image_size) else tuple(image_size)
    xp = jnp if traced else np
    t, omega, pixels = (xp.asarray(a, float) for a in (t, omega, pixels))
    if validate and not traced:
        _check_shapes(t, omega, pixels, mask)
    has_z = omega.shape[-1] == 3
    finite = xp.all(xp.isfinite(pixels), axis=-1)
    observed = finite if mask is None else (xp.asarray(mask, bool) & finite)
    ids = xp.arange(pixels.shape[-2])
    if validate and not traced:
        validate_arrays(t, omega, pixels, observed, size, min_frames=min_frames)
        if gyro_t is not None or gyro is not None:
            validate_gyro_stream(gyro_t, gyro, t)
        keep = usable_tracks(observed)
        pixels, observed, ids = pixels[:, keep], observed[:, keep], ids[keep]
    pixels = xp.where(observed[..., None], pixels, 0.0)
    return Recording(t, pixels, omega, observed, image_size=size, track_ids=ids, has_omega_z=has_z,
                     gyro_t=gyro_t, gyro=gyro)


def _check_shapes(t, omega, pixels, mask=None) -> None:
    if t.ndim != 1:
        raise CamobsInputError(f"wrong shape: t must be 1-D (T,), got shape {t.shape}")
    n_t = t.shape[0]
    if omega.ndim != 2 or omega.shape[0] != n_t or omega.shape[1] not in (2, 3):
        raise CamobsInputError(
            f"wrong shape: omega must have shape (T={n_t}, 2) or (T={n_t}, 3), got {omega.shape}"
        )
    if pixels.ndim != 3 or pixels.shape[0] != n_t or pixels.shape[2] != 2:
        raise CamobsInputError(f"wrong shape: pixels must have shape (T={n_t}, N, 2), got {pixels.shape}")
    if mask is not None and np.shape(mask) != pixels.shape[:2]:
        raise CamobsInputError(f"wrong shape: mask must have shape {pixels.shape[:2]} (T, N), got {np.shape(mask)}")


def check_excitation(ts, omega) -> None:
    """Raise unless the camera both pans and tilts. In eq 15 the pan rate ωy
    multiplies every column of θ1..θ3 (1/fx, u0/fx, v0/fx) and the tilt rate ωx every
    column of θ4..θ6, so a missing axis leaves fx or fy unobservable (persistent
    excitation, eq 23, fails). Measured by the range of the integrated angle."""
    ts, omega = np.asarray(ts, float), np.asarray(omega, float)
    angle = np.concatenate([np.zeros((1, 2)), np.cumsum(0.5 * (omega[1:, :2] + omega[:-1, :2])
                                                        * np.diff(ts)[:, None], axis=0)])
    span = angle.max(axis=0) - angle.min(axis=0)
    for i, (axis, what) in enumerate((("x (tilt)", "fy"), ("y (pan)", "fx"))):
        if not span[i] >= MIN_ROTATION_RANGE:
            raise CamobsInputError(
                f"no excitation: the camera rotates by only {span[i]:.2g} rad about {axis} over "
                f"{ts[-1] - ts[0]:g} s (need >= {MIN_ROTATION_RANGE:g} rad); {what} is unobservable "
                "without both pan and tilt motion (omega must be in rad/s)")


def usable_tracks(observed) -> np.ndarray:
    """Tracks seen in at least ``MIN_TRACK_FRAMES`` frames."""
    return np.asarray(observed).sum(axis=0) >= MIN_TRACK_FRAMES


def validate_arrays(t, omega, pixels, observed, image_size, *, min_frames: int = MIN_FRAMES) -> None:
    """Every host-side check of a recording, each failing with its own message:
    shapes, time, frame count, gyro (finite, |ω| <= :data:`MAX_OMEGA`), excitation, pixels (finite where observed, inside
    the image), and Assumption 1 (4 usable tracks seen together, not collinear, eq 12)."""
    t, omega, pixels, observed = (np.asarray(a) for a in (t, omega, pixels, observed))
    _check_shapes(t, omega, pixels, observed)
    if not np.all(np.isfinite(t)):
        k = int(np.nonzero(~np.isfinite(t))[0][0])
        raise CamobsInputError(f"t is not finite at frame {k}")
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.nonzero(dt <= 0)[0][0]) + 1
        raise CamobsInputError(
            f"t is not strictly increasing: t[{k}] = {t[k]:g} s follows t[{k - 1}] = {t[k - 1]:g} s"
        )
    if t.shape[0] < min_frames:
        raise CamobsInputError(f"too few frames: {t.shape[0]}, need at least {min_frames}")
    bad_w = ~np.all(np.isfinite(omega), axis=1)
    if np.any(bad_w):
        k = int(np.nonzero(bad_w)[0][0])
        raise CamobsInputError(
            f"omega is not finite at frame {k} (t = {t[k]:g} s); the gyro must cover every frame"
        )
    problem = omega_limit_problem(omega, where=lambda k: f"frame {k} (t = {t[k]:g} s)")
    if problem:
        raise CamobsInputError(problem)
    check_excitation(t, omega)
    if np.any(np.isinf(pixels)):
        k, n = (int(v) for v in np.argwhere(np.isinf(pixels))[0][:2])
        raise CamobsInputError(f"pixels contain inf (frame {k}, track {n + 1}); use NaN for missing")
    bad = observed & ~np.all(np.isfinite(pixels), axis=-1)
    if np.any(bad):
        k, n = (int(v) for v in np.argwhere(bad)[0])
        raise CamobsInputError(f"pixels contain NaN where marked observed (frame {k}, track {n + 1})")
    w, h = image_size
    px = np.where(observed[..., None], pixels, 0.0)
    outside = observed & ((px[..., 0] < -IMAGE_MARGIN) | (px[..., 0] > w + IMAGE_MARGIN)
                          | (px[..., 1] < -IMAGE_MARGIN) | (px[..., 1] > h + IMAGE_MARGIN))
    if np.any(outside):
        k, n = (int(v) for v in np.argwhere(outside)[0])
        raise CamobsInputError(
            f"track {n + 1} at frame {k} is at ({px[k, n, 0]:.1f}, {px[k, n, 1]:.1f}) px, outside the "
            f"{w}x{h} image ({int(outside.sum())} positions are); check the image size (image_size= W, H) "
            "and that pixels are (u, v) from the top-left corner")
    usable = usable_tracks(observed)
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
    check_assumption_1(pixels[best][observed[best] & usable], what=f"tracks seen in frame {best}")


def validate_gyro_stream(gyro_t, gyro, t) -> None:
    """The raw gyro stream: (G,) strictly increasing times and (G, 3) finite rates."""
    if gyro_t is None or gyro is None:
        raise CamobsInputError("a raw gyro stream needs both gyro_t (G,) and gyro (G, 3)")
    gt, g = np.asarray(gyro_t, float), np.asarray(gyro, float)
    if gt.ndim != 1 or g.shape != (gt.shape[0], 3):
        raise CamobsInputError(f"wrong shape: gyro_t must be (G,) and gyro (G, 3), got {gt.shape} and {g.shape}")
    if gt.shape[0] < 2 or not np.all(np.isfinite(gt)) or np.any(np.diff(gt) <= 0):
        raise CamobsInputError("gyro_t must be finite and strictly increasing (at least 2 samples)")
    if not np.all(np.isfinite(g)):
        raise CamobsInputError("gyro contains non-finite rates")
    problem = omega_limit_problem(g, "the raw gyro stream", where=lambda k: f"sample {k} (t = {gt[k]:g} s)")
    if problem:
        raise CamobsInputError(problem)


def validate_recording(rec: Recording, *, min_frames: int = MIN_FRAMES) -> None:
    """:func:`validate_arrays` on a concrete :class:`Recording` (a no-op when traced)."""
    if is_traced(rec.ts, rec.pixels, rec.omega, rec.mask):
        return
    validate_arrays(rec.ts, rec.omega, rec.pixels, rec.mask, rec.image_size, min_frames=min_frames)
    if rec.gyro_t is not None or rec.gyro is not None:
        validate_gyro_stream(rec.gyro_t, rec.gyro, rec.ts)


def split_tracks(rec: Recording, max_duration: float, min_frames: int = 3) -> Recording:
    """Each track cut into pieces of at most ``max_duration`` s, each piece a track
    of its own (its own bearing in the batch fit; ``track_ids`` keep the original's).

    The paper's model holds a point's bearing fixed (a camera that only turns). A
    camera that also moves slowly (a drone, a hand) changes the bearings of the
    points it tracks; over a long clip that drift is many pixels, and a fit that must
    explain it with one bearing per track rejects the tracks or bends the intrinsics.
    Cut into pieces, each bearing need only hold for ``max_duration``: the rotation
    within a piece still informs the fit, the drift between pieces no longer does.
    The price is two parameters per piece. Pieces are cut at fixed times from each
    track's first frame; pieces shorter than ``min_frames`` frames are dropped."""
    if not (np.isfinite(max_duration) and max_duration > 0):
        raise CamobsInputError(f"max_track_duration must be a finite number of seconds > 0, got {max_duration}")
    ts, mask = np.asarray(rec.ts, float), np.asarray(rec.mask)
    px, ids = np.asarray(rec.pixels), np.asarray(rec.track_ids)
    cols = []
    for j in range(mask.shape[1]):
        seen = np.nonzero(mask[:, j])[0]
        if not len(seen):
            continue
        piece = np.floor((ts[seen] - ts[seen[0]]) / max_duration).astype(int)
        for p in np.unique(piece):
            frames = seen[piece == p]
            if len(frames) >= min_frames:
                cols.append((j, frames))
    if not cols:
        raise CamobsInputError(f"no track has {min_frames} frames within {max_duration:g} s")
    new_px = np.zeros((len(ts), len(cols), 2))
    new_mask = np.zeros((len(ts), len(cols)), bool)
    for c, (j, frames) in enumerate(cols):
        new_px[frames, c] = px[frames, j]
        new_mask[frames, c] = True
    return Recording(rec.ts, jnp.asarray(new_px), rec.omega, jnp.asarray(new_mask), image_size=rec.image_size,
                     track_ids=jnp.asarray([ids[j] for j, _ in cols]), has_omega_z=rec.has_omega_z,
                     gyro_t=rec.gyro_t, gyro=rec.gyro)
