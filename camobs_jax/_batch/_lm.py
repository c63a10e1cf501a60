"""How a Levenberg-Marquardt run ends: its codes and the result they give."""

from __future__ import annotations

import jax.numpy as jnp

from .._results import RESULTS

# How a Levenberg-Marquardt run ended (an int code, carried through scans/vmaps):
LM_CONVERGED, LM_MAX_STEPS, LM_DIVERGED = 0, 1, 2
# The IRLS rounds did not settle: the outlier test at the final fit rejects other
# tracks than the set that fit used (RESULTS.outliers_unsettled).
LM_UNSETTLED = 3


def _lm_code(converged, failed):
    """``LM_CONVERGED`` if ``converged``, ``LM_DIVERGED`` if ``failed`` (λ overflowed
    or the step is not finite), else ``LM_MAX_STEPS`` (still running at the cap)."""
    return jnp.where(converged, LM_CONVERGED, jnp.where(failed, LM_DIVERGED, LM_MAX_STEPS)).astype(jnp.int32)


def _lm_result(code) -> RESULTS:
    """The solver part of the result: successful only for a converged run;
    ``nonlinear_divergence`` when λ overflowed or a step was not finite,
    ``nonlinear_max_steps_reached`` when it ran out of steps, ``outliers_unsettled``
    when the IRLS rounds did not settle (``LM_UNSETTLED``)."""
    return RESULTS.where(code == LM_CONVERGED, RESULTS.successful,
                         RESULTS.where(code == LM_DIVERGED, RESULTS.nonlinear_divergence,
                                       RESULTS.where(code == LM_UNSETTLED, RESULTS.outliers_unsettled,
                                                     RESULTS.nonlinear_max_steps_reached)))
