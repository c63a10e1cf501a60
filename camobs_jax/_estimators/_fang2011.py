"""The paper's observer (eqs 16-18), its error system (eqs 20-21), and (beyond the
paper) :class:`GatedFang2011Observer`, the observer with a per-track gate on its
output error, checked at frame times by the drivers' discrete update."""


import dataclasses
from typing import ClassVar, no_type_check

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from .. import _gains
from .._camera import theta_from_intrinsics
from .._errors import CamobsInputError
from .._options import Options, Variants, fail, keys_of, option, param, table, variants
from .._regressor import output_from_pixels, regressor
from ._base import (
    AbstractEstimator,
    EstimatorOptions,
    Intrinsics,
    count_gate_failures,
    declared_ok,
    drop_after_field,
    require_spd,
)


def _row_mask(mask: Bool[ArrayLike, " N"]) -> Float[Array, " 2*N-2"]:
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
    return jnp.where(mask[:, None], pixels, anchor[None, :] + rel)


class Fang2011Observer(AbstractEstimator):
    """Eqs 16-18 with a general gain:

    ŷ' = W(p, ω) θ̂ + K e,   θ̂' = Λ W(p, ω)ᵀ e,   e = y - ŷ,

    with K = diag(``k_output``) (k_1..k_{2N-2}) and Λ = ``gain``, any symmetric
    positive definite 6×6 matrix (Lemma 1; the paper's Λ = diag(k_{2N-1}..k_{2N+4})).
    α of eq 18 is the Wθ̂ term (with x̂_{2N+3}, fixing the printed typo); β of eq 17
    is the K e and Λ Wᵀ e terms.
    """

    k_output: Float[Array, " M"] = param(shape=("2N-2",), lo=0, lo_open=True, unit="1/s",
                                         doc="output gains, K = diag(k_output)",
                                         key=dict(default=None, doc="K = diag(k_output), 2N-2 values (instead of k)"))
    gain: Float[Array, "6 6"] = param(shape=(6, 6), key=False, doc="parameter gain Λ, symmetric positive definite")

    @classmethod
    def diagonal(cls, k_output, k_param) -> "Fang2011Observer":
        """The paper's form: K = diag(k_output), Λ = diag(k_param)."""
        k_param = jnp.asarray(k_param, float)
        if k_param.shape[-1:] != (6,):
            raise CamobsInputError(f"k_param needs 6 values, got shape {k_param.shape}")
        return cls(jnp.asarray(k_output, float), jnp.vectorize(jnp.diag, signature="(n)->(n,n)")(k_param))

    def requirements(self):
        return require_spd(self.gain, "Fang2011Observer gain Λ")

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
    w_pair = (w_pts[1:] - w_pts[jnp.argmax(mask)][None]).reshape(2 * n - 2, 6)
    dy = w @ theta_hat + k_output * e
    dtheta = gain @ (w_pair.T @ e)
    return jnp.concatenate([dy, dtheta])


class GatedState(eqx.Module):
    """The paper observer's state ``x`` = X̂ (eq 13) plus, per track, ``ok`` (1.0: it
    passed its last gate test and is used by the correction), ``fails`` (consecutive
    failed tests) and ``dropped`` (1.0 once dropped for good); floats so that they
    integrate like the rest, with rate 0."""

    x: Float[Array, " D"]
    ok: Float[Array, " N"]
    fails: Float[Array, " N"]
    dropped: Float[Array, " N"]


def track_output_error(y_hat: Float[Array, " R"], pixels: Float[Array, "N 2"], tested: Bool[Array, " N"]
                       ) -> Float[Array, " N"]:
    """|e_i| per track, px, robust to the reference track: e_i = (p_i - p_1) - ŷ_i of
    eq 13 (ŷ_1 ≡ 0) less its median over the tested tracks. With point 1 as the
    reference every e_i carries point 1's own error, so an outlying point 1 would fail
    every track; the median of p_i - ŷ_i (each track's estimate of p_1) replaces p_1,
    and a consistent set of tracks shows |e| ≈ 0 whichever of them is point 1. NaN
    where not tested, and for every track when none is tested."""
    n = pixels.shape[0]
    rel = jnp.concatenate([jnp.zeros((1, 2), y_hat.dtype), y_hat.reshape(n - 1, 2)])
    p1 = jnp.where(tested[:, None], pixels - rel, jnp.nan)     # each track's p̂_1
    e = p1 - jnp.nanmedian(p1, axis=0)[None, :]
    return jnp.sqrt(jnp.sum(e * e, axis=-1))


class GatedFang2011Observer(AbstractEstimator):
    """The paper observer (eqs 16-18) with a per-track gate on its output error.

    At every frame t_k (k >= 1, the drivers' discrete update) each observed track
    that is not dropped is tested: |e_i| of :func:`track_output_error` <= ``gate_px``
    (px). A track that fails is left out of the correction (its rows of K e and of
    Λ Wᵀ e, as a missing track is: its ŷ_i is predicted by W θ̂) until the next
    frame; one that fails ``drop_after`` tested frames in a row is dropped for good
    (0: never drop). An excluded track is no longer pulled onto its pixels by K e,
    so a track on an independently moving object keeps failing and is dropped. The
    continuous part is the plain observer's on the tracks that pass.

    The threshold must exceed the output error of consistent tracks, including the
    transient from the initial guess (e_y ≈ W e_θ / k on the slow manifold)."""

    observer: Fang2011Observer
    gate_px: Float[Array, ""] = param(lo=0, lo_open=True, unit="px", key=dict(default=None),
                                      doc="per-track gate on the output error ‖e_i‖ (referenced to the median "
                                          "track): a track above it is left out of the correction (unset: no gate)")
    drop_after: int = drop_after_field("with gate_px: drop a track for good after this many failed frames in a row "
                                       "(0: never)")

    has_update: ClassVar[bool] = True

    def __check_init__(self):
        declared_ok(self)   # concrete values are checked here, traced ones in the drivers

    @property
    def k_output(self) -> Float[Array, " M"]:
        return self.observer.k_output

    @property
    def gain(self) -> Float[Array, "6 6"]:
        return self.observer.gain

    def check(self, n_points: int) -> None:
        self.observer.check(n_points)
        super().check(n_points)

    def requirements(self):
        return self.observer.valid()

    def init(self, pixels0, mask0, intrinsics0) -> GatedState:
        n = pixels0.shape[0]
        x = self.observer.init(pixels0, mask0, intrinsics0)
        return GatedState(x, jnp.ones(n, x.dtype), jnp.zeros(n, x.dtype), jnp.zeros(n, x.dtype))

    def vector_field(self, t, state: GatedState, pixels, omega, mask) -> GatedState:
        """Eqs 16-18 on the tracks that passed their last test (the others as missing)."""
        dx = self.observer.vector_field(t, state.x, pixels, omega, mask & (state.ok > 0.5))
        zeros = jnp.zeros_like(state.ok)
        return GatedState(dx, zeros, zeros, zeros)

    def update(self, t, state: GatedState, pixels, mask) -> GatedState:
        """The gate test at frame t; the estimate itself does not jump."""
        n = pixels.shape[0]
        dropped = state.dropped > 0.5
        tested = mask & ~dropped
        err = track_output_error(state.x[: 2 * n - 2], pixels, tested)
        passed = err <= self.gate_px                      # NaN (untested) fails
        fails, dropped = count_gate_failures(tested, passed, state.fails, dropped, self.drop_after)
        ok = jnp.where(tested, passed, True) & ~dropped
        dt = state.ok.dtype
        return GatedState(state.x, ok.astype(dt), fails, dropped.astype(dt))

    def dropped_tracks(self, state: GatedState) -> Bool[Array, " N"]:
        return state.dropped > 0.5

    def paper_state(self, state: GatedState) -> Float[Array, " D"]:
        return state.x


def error_dynamics(
    error: Float[ArrayLike, " S"],
    pixels: Float[ArrayLike, "N 2"],
    omega: Float[ArrayLike, " W"],
    k_output: Float[ArrayLike, " M"],
    gain: Float[ArrayLike, "6 6"],
) -> Float[Array, " 2*N+4"]:
    """Eq 20-21: for e = X - X̂ with constant θ, ė_y = W e_θ - K e_y, ė_θ = -Λ Wᵀ e_y."""
    n = pixels.shape[0]
    e_y, e_theta = error[: 2 * n - 2], error[2 * n - 2 :]
    w = regressor(pixels, omega)
    return jnp.concatenate([w @ e_theta - k_output * e_y, -gain @ (w.T @ e_y)])


# --- options: the [observer] table of kind = "fang2011" ---

def _output_gain(default: float):
    """The key ``k`` of a gain design (each has its own default)."""
    return option(default, lo=0, lo_open=True, unit="1/s", doc="output gain, K = k·I")


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class _Gains(Options):
    """What every gain design shares: the output gain K = k·I, or diag(k_output)."""

    k: float = _output_gain(_gains.GRAMIAN_K_OUTPUT)
    _output = keys_of(Fang2011Observer)    # k_output

    @classmethod
    def check_table(cls, table, where):
        if "k" in table and "k_output" in table:
            fail(where, "k", "give k (K = k·I) or k_output (K = diag(k_output)), not both")

    def inactive(self):
        return {"k"} if self.k_output is not None else set()

    def output_gain(self, n_points: int) -> Float[Array, " 2*N-2"]:
        if self.k_output is not None:
            return jnp.asarray(self.k_output, float)
        return jnp.full(2 * n_points - 2, 1.0) * self.k

    def parameter_gain(self, rec, initial, k_output) -> Float[Array, "6 6"]:
        raise NotImplementedError


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class GramianGains(_Gains):
    """Λ = rate·k·Ĝ⁻¹ from the predicted regressor Gramian (``_gains.gramian_gain``):
    on the slow manifold e_y ≈ W e_θ / k the parameter error decays at ~``rate`` 1/s."""

    TAG = "gramian"
    rate: float = option(_gains.GRAMIAN_RATE, lo=0, lo_open=True, unit="1/s", doc="design decay rate of Λ")

    def parameter_gain(self, rec, initial, k_output):
        return _gains.gramian_gain(rec, initial, self.rate * jnp.mean(k_output))


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class ExampleGains(_Gains):
    """The paper's diagonal form with example values Λ = diag(2e-8, 1e-3, 1e-3, 2e-8,
    1e-3, 1e-3), K = 20·I. They are not the paper's (it gives none) and they are weak:
    fx moves from 500 to 485 px in 10 s (truth 710). ``"paper"``, their old name, is
    still accepted."""

    TAG = "example"
    k: float = _output_gain(_gains.EXAMPLE_K_OUTPUT)

    def parameter_gain(self, rec, initial, k_output):
        return jnp.diag(jnp.asarray(_gains.EXAMPLE_K_PARAM))


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class TunedDiagonalGains(_Gains):
    """The paper's diagonal form scaled by the data: Λ = c·diag(1/Ĝ_jj), K = k·I (the
    best diagonal gain found by ``experiments/tune_gains.py`` on the paper scene)."""

    TAG = "tuned-diagonal"
    k: float = _output_gain(_gains.TUNED_DIAGONAL_K)
    c: float = option(_gains.TUNED_DIAGONAL_C, lo=0, lo_open=True, doc="Λ = c·diag(1/Ĝ_jj)")

    def parameter_gain(self, rec, initial, k_output):
        g = _gains.regressor_gramian(_gains.predicted_pixels(rec, initial), rec.omega)
        return jnp.diag(self.c / jnp.diag(g))


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class ExplicitGains(_Gains):
    """Given gains: Λ = diag(k_param) (the paper's form, k_{2N-1}..k_{2N+4}) or any
    symmetric positive definite ``lambda_matrix`` (Lemma 1)."""

    TAG = "explicit"
    k_param: np.ndarray | None = option(None, shape=(6,), lo=0, lo_open=True, doc="Λ = diag(k_param)")
    lambda_matrix: np.ndarray | None = option(None, shape=(6, 6), traced=False, doc="any SPD 6x6 Λ")

    def check(self, where):
        if (self.k_param is None) == (self.lambda_matrix is None):
            fail(where, None, "gains = 'explicit' needs exactly one of k_param (diagonal Λ) or lambda_matrix")
        if self.lambda_matrix is not None:
            lam = np.asarray(self.lambda_matrix)
            if not np.allclose(lam, lam.T, rtol=1e-10, atol=0):
                fail(where, "lambda_matrix", "must be symmetric")
            if np.linalg.eigvalsh(lam).min() <= 0:
                fail(where, "lambda_matrix", "must be positive definite")

    def parameter_gain(self, rec, initial, k_output):
        if self.k_param is not None:
            return jnp.diag(jnp.asarray(self.k_param, float))
        return jnp.asarray(self.lambda_matrix, float)


def _implied_gains(table: dict):
    return "explicit" if {"k_param", "lambda_matrix"} & set(table) else None


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class Fang2011Options(EstimatorOptions):
    """``[observer] kind = "fang2011"``: the paper's observer (eqs 16-18) with a gain
    design chosen by ``gains`` (``gramian``, ``example``, ``tuned-diagonal`` or
    ``explicit``, implied by ``k_param``/``lambda_matrix``), times ``gain_scale``."""

    TAG = "fang2011"
    gains: _Gains = variants(Variants("gains", (GramianGains, ExampleGains, TunedDiagonalGains, ExplicitGains),
                                      default="gramian", implied=_implied_gains, flatten=True,
                                      aliases=(("paper", "example"),), renamed=(("recommended", "gramian"),)),
                             default=GramianGains())
    gain_scale: float = option(1.0, lo=0, lo_open=True, doc="multiplies Λ")
    _gate = keys_of(GatedFang2011Observer)    # gate_px, drop_after

    def inactive(self):
        return {"drop_after"} if self.gate_px is None else set()

    def _observer(self, rec) -> Fang2011Observer:
        k_out = self.gains.output_gain(rec.n_points)
        lam = self.gains.parameter_gain(rec, self.initial.array(), k_out)
        return Fang2011Observer(k_out, self.gain_scale * lam)

    def design(self, rec) -> Fang2011Observer | GatedFang2011Observer:
        """The observer; with ``gate_px``, wrapped in its gate (without it, exactly the
        plain observer: no discrete update, the drivers' plain ODE path)."""
        obs = self._observer(rec)
        if self.gate_px is None:
            return obs
        return GatedFang2011Observer(obs, **self.estimator_values())

    def tunable(self, rec):
        """log K (2N-2 values) and Λ = C Cᵀ through its Cholesky factor C, unconstrained:
        ``lambda_log_diag`` = log C_jj and ``lambda_lower`` = C_ij / C_ii (i > j, row by
        row), so every real value is an SPD Λ and each entry is scale free (Λ's entries
        span ~1e-8 to 1e-3). The values are those of :meth:`design` for ``rec``, so a
        data-dependent design (``gramian``, ``tuned-diagonal``) starts the tuner at
        what it gives for that recording."""
        est = self._observer(rec)
        c = jnp.linalg.cholesky(0.5 * (est.gain + est.gain.T))
        d = jnp.diag(c)
        rows, cols = np.tril_indices(6, -1)
        return {"log_k_output": jnp.log(est.k_output), "lambda_log_diag": jnp.log(d),
                "lambda_lower": c[rows, cols] / d[rows]}

    def with_tunable(self, params):
        """Explicit gains: ``k_output`` = exp(log_k_output), ``lambda_matrix`` = C Cᵀ."""
        lam = lambda_from_factor(params["lambda_log_diag"], params["lambda_lower"])
        gains = ExplicitGains(k_output=jnp.exp(params["log_k_output"]), lambda_matrix=lam)
        return dataclasses.replace(self, gains=gains, gain_scale=1.0)


def lambda_from_factor(log_diag: Float[ArrayLike, "6"], lower: Float[ArrayLike, "15"]) -> Float[Array, "6 6"]:
    """Λ = C Cᵀ with C lower triangular, C_jj = exp(log_diag_j), C_ij = C_ii·lower (i > j,
    in ``np.tril_indices(6, -1)`` order): SPD for every real input."""
    d = jnp.exp(jnp.asarray(log_diag, float))
    rows, cols = np.tril_indices(6, -1)
    c = jnp.diag(d).at[rows, cols].set(d[rows] * jnp.asarray(lower, float))
    lam = c @ c.T
    return 0.5 * (lam + lam.T)


def gramian_observer(rec, initial, *, rate=_gains.GRAMIAN_RATE,
                     k_output=_gains.GRAMIAN_K_OUTPUT) -> Fang2011Observer:
    """K = k·I, Λ = rate·k·Ĝ⁻¹ (:class:`GramianGains`) for recording ``rec``."""
    return Fang2011Options(initial=Intrinsics.of(initial), gains=GramianGains(k=k_output, rate=rate)).design(rec)
