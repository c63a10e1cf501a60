"""The paper's observer (eqs 16-18) and its error system (eqs 20-21)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .._errors import CamobsInputError
from .._regressor import output_from_pixels, regressor
from ._base import AbstractEstimator


def _row_mask(mask: Bool[Array, " N"]) -> Float[Array, " 2N-2"]:
    """Rows of y (and W) that are observed: point i and reference point 1."""
    both = mask[1:] & mask[0]
    return jnp.repeat(both, 2).astype(float)


class Fang2011Observer(AbstractEstimator):
    """Eqs 16-18 with a general gain:

    ŷ' = W(p, ω) θ̂ + K e,   θ̂' = Λ W(p, ω)ᵀ e,   e = y - ŷ,

    with K = diag(``k_output``) (k_1..k_{2N-2}) and Λ = ``gain``, any symmetric
    positive definite 6×6 matrix (Lemma 1; the paper's Λ = diag(k_{2N-1}..k_{2N+4})).
    α of eq 18 is the Wθ̂ term (with x̂_{2N+3}, fixing the printed typo); β of eq 17
    is the K e and Λ Wᵀ e terms.
    """

    k_output: Float[Array, " 2N-2"]
    gain: Float[Array, "6 6"]

    @classmethod
    def diagonal(cls, k_output, k_param) -> "Fang2011Observer":
        """The paper's form: K = diag(k_output), Λ = diag(k_param)."""
        k_param = jnp.asarray(k_param, float)
        if k_param.shape[-1:] != (6,):
            raise CamobsInputError(f"k_param needs 6 values, got shape {k_param.shape}")
        return cls(jnp.asarray(k_output, float), jnp.vectorize(jnp.diag, signature="(n)->(n,n)")(k_param))

    def check(self, n_points: int) -> None:
        if isinstance(self.k_output, jax.core.Tracer) or isinstance(self.gain, jax.core.Tracer):
            return
        k = np.asarray(self.k_output)
        lam = np.asarray(self.gain)
        if k.shape != (2 * n_points - 2,):
            raise CamobsInputError(
                f"k_output needs 2N-2 = {2 * n_points - 2} values for N = {n_points} points, "
                f"got {k.shape[0] if k.ndim == 1 else k.shape}"
            )
        if not np.all(np.isfinite(k)) or np.any(k <= 0):
            raise CamobsInputError(f"output gains K must be positive, got {k.tolist()}")
        if lam.shape != (6, 6):
            raise CamobsInputError(f"parameter gain Λ must be 6x6, got {lam.shape}")
        if not np.all(np.isfinite(lam)):
            raise CamobsInputError("parameter gain Λ has non-finite entries")
        if not np.allclose(lam, lam.T, rtol=1e-10, atol=1e-300):
            raise CamobsInputError("parameter gain Λ must be symmetric")
        eig = np.linalg.eigvalsh(lam)
        if eig.min() <= 0:
            raise CamobsInputError(
                f"parameter gain Λ must be positive definite (smallest eigenvalue {eig.min():.3e})"
            )

    def init(self, pixels0, theta0):
        return jnp.concatenate([output_from_pixels(pixels0), theta0])

    def vector_field(self, t, state, pixels, omega, mask):
        n = pixels.shape[0]
        y_hat, theta_hat = state[: 2 * n - 2], state[2 * n - 2 :]
        rows = _row_mask(mask)
        y = jnp.where(rows > 0, output_from_pixels(pixels), y_hat)
        w = regressor(jnp.where(mask[:, None], pixels, 0.0), omega) * rows[:, None]
        e = y - y_hat
        dy = w @ theta_hat + self.k_output * e
        dtheta = self.gain @ (w.T @ e)
        return jnp.concatenate([dy, dtheta])

    def paper_state(self, state):
        return state


def error_dynamics(
    error: Float[Array, " 2N+4"],
    pixels: Float[Array, "N 2"],
    omega: Float[Array, "2"],
    k_output: Float[Array, " 2N-2"],
    gain: Float[Array, "6 6"],
) -> Float[Array, " 2N+4"]:
    """Eq 20-21: for e = X - X̂ with constant θ, ė_y = W e_θ - K e_y, ė_θ = -Λ Wᵀ e_y."""
    n = pixels.shape[0]
    e_y, e_theta = error[: 2 * n - 2], error[2 * n - 2 :]
    w = regressor(pixels, omega)
    return jnp.concatenate([w @ e_theta - k_output * e_y, -gain @ (w.T @ e_y)])
