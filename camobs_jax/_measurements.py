"""What the observer sees: pixels sampled at the frame rate, the gyro, noise
models (section 4's experiments 1 and 2, plain Gaussian) and the linear filter."""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ._errors import CamobsInputError
from ._scene import check_assumption_1
from ._simulate import Truth


class Measurements(eqx.Module):
    """Sampled data: ``ts`` (T,), ``pixels`` (T, N, 2), ``omega`` (T, 2) = (ωx, ωy)
    in rad/s, ``mask`` (T, N) true where a track is observed."""

    ts: Float[Array, " T"]
    pixels: Float[Array, "T N 2"]
    omega: Float[Array, "T 2"]
    mask: Bool[Array, "T N"]
    image_size: tuple[int, int] = eqx.field(static=True, default=(780, 582))

    @property
    def n_points(self) -> int:
        return self.pixels.shape[-2]


# Rotation range (rad) below which an axis counts as not excited: at f ~ 1000 px it
# moves the image by about 1 px, far too little to calibrate from.
MIN_ROTATION_RANGE = 1e-3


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
                "without both pan and tilt motion")


def validate_measurements(meas: Measurements) -> None:
    """Host-side checks, each with its own message (shapes, finiteness, time, tracks)."""
    ts, px, om, mask = (np.asarray(a) for a in (meas.ts, meas.pixels, meas.omega, meas.mask))
    if ts.ndim != 1:
        raise CamobsInputError(f"t must be 1-D, got shape {ts.shape}")
    if px.ndim != 3 or px.shape[0] != ts.shape[0] or px.shape[2] != 2:
        raise CamobsInputError(f"pixels must have shape (T={ts.shape[0]}, N, 2), got {px.shape}")
    if om.shape != (ts.shape[0], 2):
        raise CamobsInputError(f"omega must have shape (T={ts.shape[0]}, 2), got {om.shape}")
    if mask.shape != px.shape[:2]:
        raise CamobsInputError(f"mask must have shape {px.shape[:2]}, got {mask.shape}")
    if ts.shape[0] < 3:
        raise CamobsInputError(f"too few frames: {ts.shape[0]} (need at least 3)")
    if not np.all(np.isfinite(ts)) or not np.all(np.diff(ts) > 0):
        raise CamobsInputError("t must be finite and strictly increasing")
    if not np.all(np.isfinite(om)):
        raise CamobsInputError("omega contains non-finite values")
    if not np.all(np.isfinite(px[mask])):
        k, n = (int(v) for v in np.argwhere(mask & ~np.all(np.isfinite(px), axis=-1))[0])
        raise CamobsInputError(f"pixels contain NaN/inf where marked observed (frame {k}, track {n + 1})")
    seen0 = mask[0]
    check_assumption_1(px[0][seen0], what=f"tracks seen in the first frame ({int(seen0.sum())} of {px.shape[1]})")
    check_excitation(ts, om)


class AbstractPixelNoise(eqx.Module):
    """Additive pixel noise: returns a (T, N, 2) array to add to the truth."""

    @abc.abstractmethod
    def sample(self, key, ts, shape) -> Float[Array, "T N 2"]: ...


class NoNoise(AbstractPixelNoise):
    def sample(self, key, ts, shape):
        return jnp.zeros(shape)


class GaussianNoise(AbstractPixelNoise):
    """White noise of standard deviation ``std`` px on every coordinate of every frame."""

    std: Float[Array, ""] | float

    def sample(self, key, ts, shape):
        return self.std * jax.random.normal(key, shape)


class PaperGlobalNoise(AbstractPixelNoise):
    """Experiment 1: zero-mean Gaussian of variance ``variance`` px² on x of points
    1, 3, 5, … and on y of points 2, 4, 6, … (the paper names points 1-4)."""

    variance: Float[Array, ""] | float = 0.1

    def sample(self, key, ts, shape):
        n = shape[1]
        odd = (jnp.arange(n) % 2 == 0)  # point 1, 3, ... (1-based)
        sel = jnp.stack([odd, ~odd], axis=-1).astype(float)
        return jnp.sqrt(self.variance) * sel * jax.random.normal(key, shape)


class StepNoise(AbstractPixelNoise):
    """Experiment 2: Gaussian of std ``std`` px on every coordinate of the one frame
    nearest to ``time`` s."""

    time: float = 6.0
    std: Float[Array, ""] | float = 3.0

    def sample(self, key, ts, shape):
        frame = jnp.argmin(jnp.abs(ts - self.time))
        hit = (jnp.arange(shape[0]) == frame).astype(float)[:, None, None]
        return self.std * hit * jax.random.normal(key, shape)


class LowPassFilter(eqx.Module):
    """The "linear filter" of experiment 1 (unspecified in the paper; our choice).

    A causal critically damped second-order low-pass (two cascaded first-order
    sections with pole exp(-2π f_c Δt)), started at the first sample so it has no
    start-up transient. It filters pixels *and* gyro alike so that both carry the
    same lag and the regression ẏ = Wθ stays consistent."""

    cutoff_hz: float = 5.0

    def __call__(self, ts, x):
        dt = jnp.diff(ts, prepend=ts[0])
        a = jnp.exp(-2 * jnp.pi * self.cutoff_hz * dt)

        def step(carry, inp):
            s1, s2 = carry
            ak, xk = inp
            s1 = ak * s1 + (1 - ak) * xk
            s2 = ak * s2 + (1 - ak) * s1
            return (s1, s2), s2

        _, out = jax.lax.scan(step, (x[0], x[0]), (a.reshape((-1,) + (1,) * (x.ndim - 1)), x))
        return out


def measure(
    truth: Truth,
    key=None,
    *,
    pixel_noise: AbstractPixelNoise = NoNoise(),
    gyro_std: float | Float[Array, ""] = 0.0,
    gyro_bias: Float[Array, "2"] | None = None,
    filter: LowPassFilter | None = None,
) -> Measurements:
    """Sample the truth as a camera and gyro would: noise, then the optional filter."""
    if key is None:
        key = jax.random.PRNGKey(0)
    kp, kg = jax.random.split(key)
    pixels = truth.pixels + pixel_noise.sample(kp, truth.ts, truth.pixels.shape)
    omega = truth.omega[:, :2] + gyro_std * jax.random.normal(kg, truth.omega[:, :2].shape)
    if gyro_bias is not None:
        omega = omega + gyro_bias
    if filter is not None:
        pixels = filter(truth.ts, pixels)
        omega = filter(truth.ts, omega)
    return Measurements(truth.ts, pixels, omega, truth.visible, truth.image_size)
