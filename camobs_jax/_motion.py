"""Angular-velocity profiles (eq 27, multisine, user samples) and intrinsics
schedules (constant, the ramp of eq 29). Each is a value: call it at t."""

import abc

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from . import _paper
from ._errors import CamobsInputError


class AbstractAngularVelocity(eqx.Module):
    """ω(t) in rad/s in the camera frame, shape (3,)."""

    @abc.abstractmethod
    def __call__(self, t: Float[ArrayLike, ""]) -> Float[Array, "3"]: ...


class PaperAngularVelocity(AbstractAngularVelocity):
    """Eq 27: ωx = 0.07 sin 0.8t, ωy = 0.12 sin 1.6t, ωz = 0; ``scale`` multiplies both."""

    scale: Float[Array, ""] | float = 1.0

    def __call__(self, t):
        t = jnp.asarray(t)
        (ax, ay), (fx, fy) = _paper.OMEGA_AMPLITUDE, _paper.OMEGA_FREQUENCY
        return self.scale * jnp.stack([ax * jnp.sin(fx * t), ay * jnp.sin(fy * t), jnp.zeros_like(t)])


class MultisineAngularVelocity(AbstractAngularVelocity):
    """ω_a(t) = Σ_j amplitude[a, j] sin(2π frequency[a, j] t + phase[a, j])."""

    amplitude: Float[Array, "3 J"]
    frequency: Float[Array, "3 J"]
    phase: Float[Array, "3 J"]

    def __call__(self, t):
        arg = 2 * jnp.pi * self.frequency * t + self.phase
        return jnp.sum(self.amplitude * jnp.sin(arg), axis=-1)


class SampledAngularVelocity(AbstractAngularVelocity):
    """User-supplied samples, linearly interpolated and held constant outside."""

    ts: Float[Array, " S"]
    omega: Float[Array, "S 3"]

    def __init__(self, ts, omega):
        ts = jnp.asarray(ts, float)
        omega = jnp.asarray(omega, float)
        if omega.ndim != 2 or omega.shape[1] not in (2, 3):
            raise CamobsInputError(f"omega samples must have shape (S, 2) or (S, 3), got {omega.shape}")
        if omega.shape[1] == 2:
            omega = jnp.concatenate([omega, jnp.zeros_like(omega[:, :1])], axis=1)
        if ts.shape != omega.shape[:1]:
            raise CamobsInputError(f"ts has shape {ts.shape} but omega has {omega.shape[0]} samples")
        self.ts, self.omega = ts, omega

    def __call__(self, t):
        return jnp.stack([jnp.interp(t, self.ts, self.omega[:, a]) for a in range(3)])


class AbstractIntrinsicsSchedule(eqx.Module):
    """True intrinsics ``[fx, fy, u0, v0]`` as a function of time."""

    @abc.abstractmethod
    def __call__(self, t: Float[ArrayLike, ""]) -> Float[Array, "4"]: ...


class ConstantIntrinsics(AbstractIntrinsicsSchedule):
    value: Float[Array, "4"]

    def __call__(self, t):
        return self.value + 0.0 * t


class RampIntrinsics(AbstractIntrinsicsSchedule):
    """Eq 29: each intrinsic grows at ``rate`` px/s between ``start`` and ``stop``."""

    value: Float[Array, "4"]
    rate: Float[Array, "4"]
    start: Float[Array, ""] | float = _paper.RAMP_START
    stop: Float[Array, ""] | float = _paper.RAMP_STOP

    def __call__(self, t):
        elapsed = jnp.clip(t - self.start, 0.0, self.stop - self.start)
        return self.value + self.rate * elapsed


class ZoomIntrinsics(AbstractIntrinsicsSchedule):
    """A zoom: fx steps from ``value[0]`` to ``fx[k]`` over the ``k``-th transition,
    ``times[k]`` to ``times[k] + transition`` (s), along the quintic smootherstep
    6s⁵ - 15s⁴ + 10s³ (C² in t, so the pixels' accelerations stay continuous), and
    constant between transitions; fy keeps its ratio to fx (a zoom scales both focal
    lengths of eq 5 alike), u0 and v0 stay fixed. The paper's exp 3 changes all four
    intrinsics along one ramp instead (:class:`RampIntrinsics`)."""

    value: Float[Array, "4"]
    times: Float[Array, " S"]
    fx: Float[Array, " S"]
    transition: Float[Array, ""] | float = 0.3

    def __init__(self, value, times, fx, transition=0.3):
        self.value = jnp.asarray(value, float)
        self.times = jnp.atleast_1d(jnp.asarray(times, float))
        self.fx = jnp.atleast_1d(jnp.asarray(fx, float))
        if self.times.shape != self.fx.shape or self.times.ndim != 1:
            raise CamobsInputError(f"zoom times and fx must be two lists of one length, got shapes "
                                   f"{self.times.shape} and {self.fx.shape}")
        self.transition = transition

    def __call__(self, t):
        s = jnp.clip((t - self.times) / self.transition, 0.0, 1.0)
        s = s**3 * (10.0 - 15.0 * s + 6.0 * s**2)
        before = jnp.concatenate([self.value[:1], self.fx[:-1]])
        fx = self.value[0] + jnp.sum((self.fx - before) * s)
        scale = fx / self.value[0]
        return jnp.stack([fx, self.value[1] * scale, self.value[2] + 0.0 * t, self.value[3] + 0.0 * t])
