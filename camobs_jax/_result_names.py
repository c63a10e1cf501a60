"""The names of :class:`~camobs_jax._results.RESULTS`'s items, in its order (what
``result_index`` stores), importable without diffrax: the command line's fast paths
speak names (``tests/test_results.py`` checks the list against the enumeration)."""

NAMES = (
    "successful", "max_steps_reached", "singular", "breakdown", "stagnation", "conlim", "nonfinite_input",
    "nonlinear_max_steps_reached", "nonlinear_divergence", "nonfinite", "dt_min_reached", "event_occurred",
    "max_steps_rejected", "internal_error",
    "non_finite", "implausible", "not_converged", "invalid_input", "no_scene", "diverged",
    "model_mismatch", "not_identified", "outliers_unsettled", "off_truth",
)
