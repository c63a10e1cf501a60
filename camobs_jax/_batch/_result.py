"""The result of :func:`calibrate_batch`."""

from __future__ import annotations

import equinox as eqx
from jaxtyping import Array, Bool, Float, Int

from .._results import RESULTS


class BatchResult(eqx.Module):
    """Result of :func:`calibrate_batch`.

    ``intrinsics`` [fx, fy, u0, v0]; ``covariance`` (4, 4) its block of σ̂² (JᵀJ)⁻¹
    (Gauss-Newton information at the solution, σ̂² = SSR / (2·observed - P));
    ``std`` its root diagonal; ``bearings`` (N, 2); ``gyro_bias`` (3,) (zeros when
    not estimated); ``full_covariance`` (P, P) over all parameters; ``residuals``
    (T, N, 2) observed - predicted (0 where missing); ``residual_rms`` and
    ``noise_std`` (the pixel σ used: σ̂, or the given ``pixel_std``) in px;
    ``num_steps``; ``result`` (:class:`~camobs_jax._results.RESULTS`: the solver's code,
    ``non_finite`` when an intrinsic or its std is not finite); ``initial_intrinsics``
    the start used;
    ``gyro_bias_std`` (3,) (0 where not estimated); ``time_offset`` δ (s) and
    ``time_offset_std`` (0 when not estimated); ``gyro_std`` the gyro noise σ_g used
    (rad/s per sample, given or estimated; 0 when the gyro is taken as exact);
    ``gyro_rates`` (G, 3) the body rates at the gyro samples (estimated when the gyro
    noise is modelled, else the readings minus the bias); ``weights`` (T, N) the final
    robust (IRLS) weight of each observation (1 where observed under the linear loss,
    0 where missing or the track is rejected); ``rejected_tracks`` (N,) the tracks the
    outlier test rejected (masked out of the final fit; none under the linear loss);
    ``track_residual`` (N,) each track's median normalised residual |e|/σ̂, the
    statistic of that test; ``imu_rotation`` (3, 3) R_ci, with ω_camera = R_ci
    ω_imu (the ``imu_rotation`` given, refined when ``estimate_imu_rotation``), and
    ``imu_rotation_std`` (3,) the std (rad) of its refinement about each camera axis
    (NaN when not estimated). ``gyro_bias`` is in the gyro's own axes.
    ``distortion_model`` the lens (``none``, ``kb4``, ``radtan``: :mod:`camobs_jax._camera`),
    ``distortion`` (D,) its coefficients and ``distortion_std`` (D,); ``readout`` the
    rolling shutter's readout time ρ (s; 0 for a global shutter) and ``readout_std``
    (0 when not estimated).

    Parameters the data do not inform (the bearings of a rejected or never observed
    track) have NaN rows and columns in ``full_covariance``, on every solver path.

    With a time offset, ``full_covariance`` is over [intrinsics, bearings, bias, δ];
    with gyro noise it is the marginal over these, the gyro readings eliminated."""

    intrinsics: Float[Array, "4"]
    covariance: Float[Array, "4 4"]
    std: Float[Array, "4"]
    bearings: Float[Array, "N 2"]
    gyro_bias: Float[Array, "3"]
    full_covariance: Float[Array, "P P"]
    residuals: Float[Array, "T N 2"]
    residual_rms: Float[Array, ""]
    noise_std: Float[Array, ""]
    num_steps: Int[Array, ""]
    result: RESULTS
    initial_intrinsics: Float[Array, "4"]
    gyro_bias_std: Float[Array, "3"] | None = None
    time_offset: Float[Array, ""] | None = None
    time_offset_std: Float[Array, ""] | None = None
    gyro_std: Float[Array, ""] | None = None
    gyro_rates: Float[Array, "G 3"] | None = None
    weights: Float[Array, "T N"] | None = None
    rejected_tracks: Bool[Array, " N"] | None = None
    track_residual: Float[Array, " N"] | None = None
    imu_rotation: Float[Array, "3 3"] | None = None
    imu_rotation_std: Float[Array, "3"] | None = None
    distortion: Float[Array, " D"] | None = None
    distortion_std: Float[Array, " D"] | None = None
    readout: Float[Array, ""] | None = None
    readout_std: Float[Array, ""] | None = None
    distortion_model: str = eqx.field(static=True, default="none")

    @property
    def successful(self) -> Bool[Array, "*batch"]:
        return self.result == RESULTS.successful
