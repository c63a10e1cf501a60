"""The result of :func:`calibrate_batch`."""

from __future__ import annotations

import equinox as eqx
from jaxtyping import Array, Bool, Float, Int

from .._results import RESULTS


class BatchResult(eqx.Module):
    """Result of :func:`calibrate_batch`, each field documented below. Parameters the
    data do not inform (the bearings of a rejected or never observed track) have NaN
    rows and columns in ``full_covariance``, on every solver path. With a time
    offset, ``full_covariance`` is over [intrinsics, bearings, bias, δ]; with gyro
    noise it is the marginal over these, the gyro readings eliminated."""

    intrinsics: Float[Array, "4"]
    """[fx, fy, u0, v0] (px)."""
    covariance: Float[Array, "4 4"]
    """The intrinsics' block of ``full_covariance``: σ̂² (JᵀJ)⁻¹ (Gauss-Newton
    information at the solution, σ̂² = SSR / (2·observed - P)), or the sandwich of a
    robust loss."""
    std: Float[Array, "4"]
    """The root diagonal of ``covariance``."""
    bearings: Float[Array, "N 2"]
    """Each track's normalised coordinates at its first observed frame."""
    gyro_bias: Float[Array, "3"]
    """In the gyro's own axes (zeros when not estimated)."""
    full_covariance: Float[Array, "P P"]
    """Over all parameters."""
    residuals: Float[Array, "T N 2"]
    """Observed - predicted (px; 0 where missing)."""
    residual_rms: Float[Array, ""]
    """The rms of ``residuals`` over the inliers' observations (px)."""
    noise_std: Float[Array, ""]
    """The pixel σ used: σ̂, or the given ``pixel_std`` (px)."""
    num_steps: Int[Array, ""]
    """Levenberg-Marquardt steps, over all the fit's runs."""
    result: RESULTS
    """:class:`~camobs_jax._results.RESULTS`: the solver's code, ``non_finite`` when
    an intrinsic or its std is not finite."""
    initial_intrinsics: Float[Array, "4"]
    """The start used."""
    gyro_bias_std: Float[Array, "3"] | None = None
    """0 where not estimated."""
    time_offset: Float[Array, ""] | None = None
    time_offset_std: Float[Array, ""] | None = None
    """δ (s), frames exposed at t + δ on the gyro clock, and its std (0 when not
    estimated)."""
    gyro_std: Float[Array, ""] | None = None
    """The gyro noise σ_g used (rad/s per sample, given or estimated; 0 when the gyro
    is taken as exact)."""
    gyro_rates: Float[Array, "G 3"] | None = None
    """The body rates at the gyro samples (estimated when the gyro noise is modelled,
    else the readings minus the bias)."""
    weights: Float[Array, "T N"] | None = None
    """The final robust (IRLS) weight of each observation (1 where observed under the
    linear loss, 0 where missing or the track is rejected)."""
    rejected_tracks: Bool[Array, " N"] | None = None
    """The tracks the outlier test rejected (masked out of the final fit; none under
    the linear loss)."""
    track_residual: Float[Array, " N"] | None = None
    """Each track's median normalised residual |e|/σ̂, the statistic of that test."""
    imu_rotation: Float[Array, "3 3"] | None = None
    """R_ci, with ω_camera = R_ci ω_imu (the ``imu_rotation`` given, refined when
    ``estimate_imu_rotation``)."""
    imu_rotation_std: Float[Array, "3"] | None = None
    """The std (rad) of its refinement about each camera axis (NaN when not
    estimated)."""
    distortion: Float[Array, " D"] | None = None
    distortion_std: Float[Array, " D"] | None = None
    """The lens's coefficients and their std."""
    readout: Float[Array, ""] | None = None
    readout_std: Float[Array, ""] | None = None
    """The rolling shutter's readout time ρ (s; 0 for a global shutter) and its std
    (0 when not estimated)."""
    distortion_model: str = eqx.field(static=True, default="none")
    """The lens: ``none``, ``kb4`` or ``radtan`` (:mod:`camobs_jax._camera`)."""

    @property
    def successful(self) -> Bool[Array, "*batch"]:
        return self.result == RESULTS.successful
