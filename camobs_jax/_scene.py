"""Static feature points and Assumption 1 (N ≥ 4, three non-collinear: eq 12)."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._errors import CamobsInputError

# Twice the largest triangle area over the squared spread of the points below this
# counts as collinear: scale-free, and far above round-off.
COLLINEAR_TOL = 1e-6


def collinearity_margin(pixels) -> Float[Array, ""]:
    """max over triples of |eq 12's two sides' difference| / spread², in [0, ~1]."""
    pixels = jnp.asarray(pixels)
    n = pixels.shape[0]
    triples = np.array(list(itertools.combinations(range(n), 3)))
    r, s, t = pixels[triples[:, 0]], pixels[triples[:, 1]], pixels[triples[:, 2]]
    lhs = (r[:, 0] - s[:, 0]) * (s[:, 1] - t[:, 1])
    rhs = (r[:, 1] - s[:, 1]) * (s[:, 0] - t[:, 0])
    spread = jnp.max(jnp.sum((pixels - jnp.mean(pixels, 0, keepdims=True)) ** 2, -1))
    return jnp.max(jnp.abs(lhs - rhs)) / jnp.maximum(spread, 1e-300)


# Above this many points the all-triples margin (O(N³) memory) is replaced by one
# within a small constant factor of it, from the widest pair's line (O(N)).
_EXACT_MAX_N = 40


def _line_margin(pixels: np.ndarray) -> float:
    """Largest triangle on the widest pair (s, r) over the spread²: zero iff all
    points are collinear, and within a constant factor of ``collinearity_margin``."""
    c = pixels - pixels.mean(0)
    s = int(np.argmax(np.sum(c**2, -1)))
    r = int(np.argmax(np.sum((pixels - pixels[s]) ** 2, -1)))
    d, q = pixels[r] - pixels[s], pixels - pixels[s]
    area = np.abs(d[0] * q[:, 1] - d[1] * q[:, 0])
    return float(area.max() / max(np.max(np.sum(c**2, -1)), 1e-300))


def assumption_1_margin(pixels) -> float:
    """Host-side collinearity margin of concrete pixels (N, 2): exact for few points,
    the O(N) bound above ``_EXACT_MAX_N``; below ``COLLINEAR_TOL`` means collinear."""
    pixels = np.asarray(pixels, float)
    return _exact_margin(pixels) if pixels.shape[0] <= _EXACT_MAX_N else _line_margin(pixels)


def _exact_margin(pixels: np.ndarray) -> float:
    """:func:`collinearity_margin` in NumPy (host checks should not compile kernels)."""
    triples = np.array(list(itertools.combinations(range(pixels.shape[0]), 3))).reshape(-1, 3)
    r, s, t = pixels[triples[:, 0]], pixels[triples[:, 1]], pixels[triples[:, 2]]
    diff = (r[:, 0] - s[:, 0]) * (s[:, 1] - t[:, 1]) - (r[:, 1] - s[:, 1]) * (s[:, 0] - t[:, 0])
    spread = np.max(np.sum((pixels - pixels.mean(0)) ** 2, -1))
    return float(np.max(np.abs(diff), initial=0.0) / max(spread, 1e-300))


def check_assumption_1(pixels, *, what: str = "points") -> None:
    """Raise :class:`CamobsInputError` unless N ≥ 4 and eq 12 holds for some triple.

    Runs on concrete (host) values; it is the gate every public entry point uses."""
    pixels = np.asarray(pixels)
    if pixels.ndim != 2 or pixels.shape[1] != 2:
        raise CamobsInputError(f"{what}: expected pixel array of shape (N, 2), got {pixels.shape}")
    n = pixels.shape[0]
    if n < 4:
        raise CamobsInputError(
            f"Assumption 1 violated: need N >= 4 feature points, got N = {n} {what}"
        )
    if not np.all(np.isfinite(pixels)):
        raise CamobsInputError(f"{what}: non-finite pixel coordinates")
    margin = assumption_1_margin(pixels)
    if margin < COLLINEAR_TOL:
        raise CamobsInputError(
            f"Assumption 1 violated: all {n} {what} are collinear (eq 12 fails for every "
            f"triple; margin {margin:.2e} < {COLLINEAR_TOL:.0e})"
        )


def random_bearings(
    key, n_points: int, k: Float[ArrayLike, "4"], image_size, *, region: float | Float[ArrayLike, ""] = 0.4,
    depth_range=(2.0, 5.0),
) -> Float[Array, "N 3"]:
    """Points whose t = 0 pixels are uniform in the central ``region`` fraction of
    the image (per axis), at uniform random depth, in the camera frame."""
    kp, kz = jax.random.split(key)
    w, h = image_size
    half = 0.5 * region * jnp.array([w, h], float)
    centre = jnp.array([w, h], float) / 2
    pix = centre[None, :] + jax.random.uniform(kp, (n_points, 2), minval=-1.0, maxval=1.0) * half[None, :]
    z = jax.random.uniform(kz, (n_points,), minval=depth_range[0], maxval=depth_range[1])
    x = (pix[:, 0] - k[2]) / k[0] * z
    y = (pix[:, 1] - k[3]) / k[1] * z
    return jnp.stack([x, y, z], axis=-1)
