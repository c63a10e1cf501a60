"""The paper's observer (eqs 16-18) and its error system (eqs 20-21)."""

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .._camera import theta_from_intrinsics
from .._errors import CamobsInputError
from .._regressor import output_from_pixels, regressor
from ._base import AbstractEstimator


def _row_mask(mask: Bool[Array, " N"]) -> Float[Array, " 2*N-2"]:
    """Rows of y that carry an innovation: point i observed, and some point observed
    to anchor it (with point 1 lost, another observed track takes its place)."""
    anchored = mask[1:] & jnp.any(mask)
    return jnp.repeat(anchored, 2).astype(float)


def _completed_pixels(y_hat, pixels, mask):
    """Pixels with the missing ones predicted from the state, and the anchor p̂_1.

    ŷ estimates p_i - p_1 (eq 13), so any observed track r gives p̂_1 = p_r - ŷ_r
    (ŷ_1 ≡ 0; with point 1 observed this is p_1 exactly). A missing track i is then
    at p̂_1 + ŷ_i: its row keeps being predicted by W θ̂ instead of freezing, so the
    observer survives the loss of any track, point 1 included, and a track that
    comes back meets a small innovation."""
    n = pixels.shape[0]
    rel = jnp.concatenate([jnp.zeros((1, 2), y_hat.dtype), y_hat.reshape(n - 1, 2)])
    r = jnp.argmax(mask)  # the first observed track (0 when point 1 is seen)
    anchor = pixels[r] - rel[r]
    return jnp.where(mask[:, None], pixels, anchor + rel)


class Fang2011Observer(AbstractEstimator):
    """Eqs 16-18 with a general gain:

    ŷ' = W(p, ω) θ̂ + K e,   θ̂' = Λ W(p, ω)ᵀ e,   e = y - ŷ,

    with K = diag(``k_output``) (k_1..k_{2N-2}) and Λ = ``gain``, any symmetric
    positive definite 6×6 matrix (Lemma 1; the paper's Λ = diag(k_{2N-1}..k_{2N+4})).
    α of eq 18 is the Wθ̂ term (with x̂_{2N+3}, fixing the printed typo); β of eq 17
    is the K e and Λ Wᵀ e terms.
    """

    k_output: Float[Array, " R"]  # R = 2N - 2 rows of y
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

    def init(self, pixels0, mask0, intrinsics0):
        """ŷ from the first frame's pixels, θ̂ from the guess (eq 13)."""
        return jnp.concatenate([output_from_pixels(pixels0), theta_from_intrinsics(intrinsics0)])

    def vector_field(self, t, state, pixels, omega, mask):
        """Eqs 16-18. With every track observed this is the printed observer (r = 1,
        p̂_1 = p_1, W_pair = W); with tracks missing see ``_vector_field``."""
        return _vector_field(self.k_output, self.gain, state, pixels, omega[:2], mask)

    def paper_state(self, state):
        return state


def _vector_field(k_output, gain, state, pixels, omega, mask):
    """Eqs 16-18 with dropouts. r is the first observed track (r = 1 when
    point 1 is seen). Observed rows get the innovation of the pair (r, i),
    e_i = (p_i - p_r) - (ŷ_i - ŷ_r); missing rows are predicted by W θ̂ at the
    completed pixels (e = 0). The parameter update uses the pair regressors
    W_i - W_r, which are exactly W of eq 15 for the pair (r, i) whatever p̂_1 is
    (eq 11's constant terms cancel in any difference), so with point 1 lost θ̂
    still learns only from measured quantities."""
    n = pixels.shape[0]
    y_hat, theta_hat = state[: 2 * n - 2], state[2 * n - 2 :]
    rows = _row_mask(mask)
    full = _completed_pixels(y_hat, pixels, mask)
    y = jnp.where(rows > 0, output_from_pixels(full), y_hat)
    e = y - y_hat
    # With no track observed at all there is no anchor: hold everything (W = 0).
    seen = jnp.any(mask).astype(float)
    w = regressor(full, omega) * seen
    w_pts = jnp.concatenate([jnp.zeros((1, 2, 6), w.dtype), w.reshape(n - 1, 2, 6)])
    w_pair = (w_pts[1:] - w_pts[jnp.argmax(mask)]).reshape(2 * n - 2, 6)
    dy = w @ theta_hat + k_output * e
    dtheta = gain @ (w_pair.T @ e)
    return jnp.concatenate([dy, dtheta])


def error_dynamics(
    error: Float[Array, " 2*N+4"],
    pixels: Float[Array, "N 2"],
    omega: Float[Array, "2"],
    k_output: Float[Array, " 2*N-2"],
    gain: Float[Array, "6 6"],
) -> Float[Array, " 2*N+4"]:
    """Eq 20-21: for e = X - X̂ with constant θ, ė_y = W e_θ - K e_y, ė_θ = -Λ Wᵀ e_y."""
    n = pixels.shape[0]
    e_y, e_theta = error[: 2 * n - 2], error[2 * n - 2 :]
    w = regressor(pixels, omega)
    return jnp.concatenate([w @ e_theta - k_output * e_y, -gain @ (w.T @ e_y)])
