"""Equality constraints on the shared parameters of the gyro-stream fit: square
pixels (fy = fx) and parameters held at their start (the principal point, the lens
coefficients, the readout, the focal lengths), as OpenCV's ``CALIB_FIX_ASPECT_RATIO``,
``CALIB_FIX_PRINCIPAL_POINT``, ``CALIB_FIX_K1..K4`` and ``CALIB_FIX_FOCAL_LENGTH``.
Holding all of them fits the bearings alone: how well a calibration predicts other
tracks from their gyro.

They are a linear map: the shared parameters g = [fx, fy, u0, v0, rest...] move as
g = g₀ + T φ, T (G × F) built from the model's layout, φ the F free directions. The
normal equations are reduced, Tᵀ H T, Tᵀ g (the bearings are unchanged), and the
covariance is T (Tᵀ H T)⁻¹ Tᵀ: a held parameter has variance 0, and fy's row equals
fx's under square pixels. A constraint removes information about nothing, so a
pan-only recording (which carries no fy information, eq 11's v̇ has no fy term
under pure pan) identifies fx = fy, u0 and v0 under square pixels."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._errors import CamobsInputError, did_you_mean

# ``calibrate_batch(fix=...)``: what can be held at its start value.
FIXABLE = ("focal_length", "principal_point", "distortion", "readout")


def check_fix(fix, distortion: str, initial_distortion, initial_readout) -> tuple[str, ...]:
    """``fix`` as a sorted tuple of :data:`FIXABLE` names, with the start values a
    held parameter needs."""
    if isinstance(fix, str):
        fix = tuple(p for p in fix.split(",") if p)
    try:
        fix = tuple(sorted(set(fix)))
    except TypeError:
        raise CamobsInputError(f"fix must be names among {', '.join(FIXABLE)}, got {fix!r}") from None
    bad = [p for p in fix if p not in FIXABLE]
    if bad:
        raise CamobsInputError(f"fix: unknown parameter {bad[0]!r}{did_you_mean(bad[0], FIXABLE)}; "
                               f"choose among {', '.join(FIXABLE)}")
    if "distortion" in fix and (distortion == "none" or initial_distortion is None):
        raise CamobsInputError("fix=distortion holds the lens coefficients at initial_distortion=: give a "
                               "distortion model and its coefficients (distortion=, initial_distortion=)")
    if "readout" in fix and (float(initial_readout) == 0.0 or not np.isfinite(float(initial_readout))):
        raise CamobsInputError("fix=readout holds a rolling shutter's readout at initial_readout=: give it (s, "
                               "finite, not 0); a global shutter needs no readout at all")
    return fix


def basis(model, square_pixels: bool, fix: tuple[str, ...]) -> np.ndarray | None:
    """T (G × F) for the shared parameters of ``model`` (a
    :class:`~._gyro_model.GyroReprojectionModel`): [fx, fy, u0, v0] then its other
    parameters in their order (bias, rotation, offset, lens, readout). None when
    nothing is constrained."""
    if not square_pixels and not fix:
        return None
    first = 4 + 2 * model.n_points
    g = 4 + model.n_rest
    held = set()
    if "focal_length" in fix:
        held |= {0, 1}
    if "principal_point" in fix:
        held |= {2, 3}
    if "distortion" in fix:
        i = model.index("dist") - first + 4
        held |= set(range(i, i + model.n_dist))
    if "readout" in fix:
        held.add(model.index("readout") - first + 4)
    t = np.eye(g)
    if square_pixels:
        t[1, 0] = 1.0          # fy moves with fx ...
        held.add(1)            # ... and has no direction of its own
    keep = [j for j in range(g) if j not in held]
    return t[:, keep]


def full_basis(t: np.ndarray, n_points: int) -> np.ndarray:
    """T over the whole parameter vector [fx, fy, u0, v0, bearings (2N), rest...]
    (the bearings free)."""
    g, f = t.shape
    nb = 2 * n_points
    out = np.zeros((g + nb, f + nb))
    out[:4, :f] = t[:4]
    out[4 : 4 + nb, f:] = np.eye(nb)
    out[4 + nb :, :f] = t[4:]
    return out


def constrained_start(k, k_given, square_pixels: bool, fix: tuple[str, ...]):
    """A start that satisfies the constraints: the principal point of ``k_given``
    (the caller's start, or the image centre) when it is held, whatever a consensus
    start moved it to; under square pixels fy = fx = their mean. The other held
    parameters keep their start by construction."""
    if "principal_point" in fix:
        k = k.at[2:].set(k_given[2:])
    if square_pixels:
        f = 0.5 * (k[0] + k[1])
        k = k.at[0].set(f).at[1].set(f)
    return k


def expand_covariance(cov_r, tf):
    """T C Tᵀ from the reduced covariance C, NaN rows and columns (an uninformed
    bearing, :func:`~._covariance._blank_uninformed`) carried to the parameters they
    move, not spread by the product."""
    tf = jnp.asarray(tf, cov_r.dtype)
    nan = jnp.isnan(jnp.diag(cov_r))
    c = jnp.where(nan[:, None] | nan[None, :], 0.0, cov_r)
    out = tf @ c @ tf.T
    bad = (jnp.abs(tf) @ nan.astype(cov_r.dtype)) > 0
    return jnp.where(bad[:, None] | bad[None, :], jnp.nan, out)


def reduce(h, tf):
    """Tᵀ H T."""
    tf = jnp.asarray(tf, h.dtype)
    return tf.T @ h @ tf
