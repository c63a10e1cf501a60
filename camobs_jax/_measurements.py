"""What the estimators see: the truth sampled as a camera and gyro would, with the
noise models of section 4 (experiments 1 and 2, plain Gaussian), gyro noise and
bias, the paper's "linear filter", and optionally a raw gyro stream at its own rate
and clock (:class:`RawGyro`). The result is a
:class:`~camobs_jax._recording.Recording`, the same type recorded tracks load into."""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from . import _paper
from ._errors import CamobsInputError
from ._motion import AbstractAngularVelocity
from ._recording import Recording, is_traced
from ._simulate import Truth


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

    variance: Float[Array, ""] | float = _paper.EXP1_VARIANCE

    @staticmethod
    def pattern(n: int) -> Bool[Array, "N 2"]:
        """Which coordinates carry the noise: x of points 1, 3, …, y of points 2, 4, …."""
        odd = jnp.arange(n) % 2 == 0  # point 1, 3, ... (1-based)
        return jnp.stack([odd, ~odd], axis=-1)

    def sample(self, key, ts, shape):
        sel = self.pattern(shape[1]).astype(float)
        return jnp.sqrt(self.variance) * sel[None] * jax.random.normal(key, shape)


class StepNoise(AbstractPixelNoise):
    """Experiment 2: Gaussian of std ``std`` px on every coordinate of the one frame
    nearest to ``time`` s."""

    time: float = _paper.EXP2_TIME
    std: Float[Array, ""] | float = _paper.EXP2_STD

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

    cutoff_hz: Float[Array, ""] | float = _paper.EXP1_FILTER_HZ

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


class RawGyro(eqx.Module):
    """A raw gyro log beside the frames: the motion ``omega`` read at ``rate`` Hz on the
    gyro's own clock, from ``margin`` s before the first frame to ``margin`` s after
    the last (the stream ``calibrate_batch(..., gyro_t=, gyro=)`` fits).

    The frames are exposed at t_k + ``offset`` on the gyro clock (the convention of
    ``calibrate_batch``'s ``time_offset``): with the truth on the scene's clock, the
    sample at gyro time τ reads ω(τ - offset), plus the measurement's bias and white
    noise (``measure``'s ``gyro_bias``, ``gyro_std``). ``omega`` must be the motion
    the truth was simulated with (the truth holds only its frame-rate samples)."""

    omega: AbstractAngularVelocity
    rate: float = eqx.field(static=True, default=200.0)
    offset: Float[Array, ""] | float = 0.0
    margin: float = eqx.field(static=True, default=0.1)

    def times(self, ts) -> np.ndarray:
        """The sample times on the gyro clock (host arrays: the count sets a shape)."""
        if is_traced(ts):
            raise CamobsInputError("measure: a raw_gyro needs concrete frame times (its sample count is a "
                                   "shape); build it outside jit")
        if not (np.isfinite(self.rate) and self.rate > 0 and np.isfinite(self.margin) and self.margin >= 0):
            raise CamobsInputError(f"raw_gyro: rate must be > 0 Hz and margin >= 0 s, got rate = {self.rate}, "
                                   f"margin = {self.margin}")
        ts = np.asarray(ts, float)
        return np.arange(ts[0] - self.margin, ts[-1] + self.margin, 1 / self.rate)

    def sample(self, ts, key, gyro_std, bias, has_omega_z: bool) -> tuple[Array, Array]:
        """(gyro_t (G,), gyro (G, 3)): ω(τ - offset) + bias + noise; a pan-tilt gyro's
        ωz column is 0 and carries no noise."""
        gt = jnp.asarray(self.times(ts))
        axes = 3 if has_omega_z else 2
        g = jax.vmap(self.omega)(gt - self.offset)[:, :axes] + bias[None, :axes]
        g = g + gyro_std * jax.random.normal(key, (gt.shape[0], axes))
        return gt, jnp.pad(g, ((0, 0), (0, 3 - axes)))


def measure(
    truth: Truth,
    key=None,
    *,
    pixel_noise: AbstractPixelNoise = NoNoise(),
    gyro_std: float | Float[ArrayLike, ""] = 0.0,
    gyro_bias: Float[ArrayLike, " B"] | None = None,
    filter: LowPassFilter | None = None,
    has_omega_z: bool = False,
    raw_gyro: RawGyro | None = None,
) -> Recording:
    """Sample the truth as a camera and gyro would: noise, then the optional filter.

    The gyro reads ω + bias + white noise of std ``gyro_std`` (rad/s) per sample. A
    pan-tilt gyro (``has_omega_z`` false, the paper's eq 10) measures ωx, ωy only and
    its ωz column is 0; with ``has_omega_z`` it measures all three. With
    ``raw_gyro`` the recording also carries the raw log (``gyro_t``, ``gyro``) at
    the stream's rate and clock, with the same bias and noise std (its noise drawn
    from the gyro key; the frame-rate readings' then from a key folded from it)."""
    if key is None:
        key = jax.random.PRNGKey(0)
    kp, kg = jax.random.split(key)
    pixels = truth.pixels + pixel_noise.sample(kp, truth.ts, truth.pixels.shape)
    bias = jnp.zeros(3) if gyro_bias is None else jnp.asarray(gyro_bias, float)
    bias = jnp.concatenate([bias, jnp.zeros(1)]) if bias.shape == (2,) else bias
    stream = {}
    if raw_gyro is not None:
        stream = dict(zip(("gyro_t", "gyro"), raw_gyro.sample(truth.ts, kg, gyro_std, bias, has_omega_z)))
        kg = jax.random.fold_in(kg, 1)   # the frame-rate noise independent of the stream's
    omega = truth.omega + gyro_std * jax.random.normal(kg, truth.omega.shape)
    if gyro_bias is not None:
        omega = omega + bias[None, :]
    if not has_omega_z:
        omega = omega.at[:, 2].set(0.0)
    if filter is not None:
        pixels = filter(truth.ts, pixels)
        omega = filter(truth.ts, omega)
    return Recording(truth.ts, jnp.where(truth.mask[..., None], pixels, 0.0), omega, truth.mask,
                     image_size=truth.image_size, has_omega_z=has_omega_z, **stream)
