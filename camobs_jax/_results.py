"""The toolkit's result codes: one enumeration for every entry point.

``RESULTS`` extends diffrax's (which extends optimistix's, which extends lineax's),
as diffrax extends optimistix's, so a solver's code promotes into it unchanged
(``RESULTS.promote(sol.result)``). It adds what an estimate can get wrong after its
solver succeeded. ``successful`` means one thing everywhere: the code is
``RESULTS.successful`` *and* every estimate is finite (:func:`judge`)."""

import diffrax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Int

from ._result_names import NAMES as NAMES


class RESULTS(diffrax.RESULTS):  # pyright: ignore
    non_finite = "an estimate is not finite (NaN or inf)"
    implausible = (
        "the estimate is implausible for the image: a focal length outside (0.05, 20) image widths or a principal "
        "point outside the image"
    )
    not_converged = (
        "the online estimate did not settle: it never moved from its start, or it still moves at the end"
    )
    invalid_input = "a check that can only run on traced values failed (e.g. a parameter gain that is not SPD)"
    no_scene = "no random scene satisfying Assumption 1 and staying in view was found"
    diverged = (
        "the estimate diverged: after the settle time an intrinsic was off by more than the divergence band "
        "(fx, fy outside [truth / (1 + d), truth·(1 + d)], u0, v0 more than d·|truth| off)"
    )
    model_mismatch = (
        "the estimate does not explain the tracks: its residual is far above the tracks' own noise, or a filter's "
        "innovations far above the noise it was told (the model is wrong for this data, or an online or linear "
        "estimate is far from what the data say)"
    )
    not_identified = (
        "the recording does not identify the calibration: an intrinsic's std exceeds the documented fraction of "
        "its value, or two gyro mountings explain the data equally and give different intrinsics"
    )
    outliers_unsettled = (
        "the robust fit's outlier rounds did not settle: the outlier test at the final fit rejects other tracks "
        "than the set the fit used (a track on the edge of the test); the estimate is that of the last set"
    )
    off_truth = "the estimate ended more than the tolerance away from the truth the simulation knows"


def as_result(result) -> "RESULTS":
    """Any lineax/optimistix/diffrax result as a :class:`RESULTS` item."""
    return result if isinstance(result, RESULTS) else RESULTS.promote(result)


def result_name(result) -> str:
    """The name of a concrete result (any lineax/optimistix/diffrax/camobs item)."""
    result = as_result(result)
    for name in NAMES:
        if bool(result == getattr(RESULTS, name)):
            return name
    raise ValueError(f"unknown result {result!r}")  # pragma: no cover - NAMES is checked complete


def result_index(result) -> Int[Array, "*batch"]:
    """The position of ``result`` in :data:`NAMES` (an int array, for storing; jit/vmap friendly)."""
    result = as_result(result)
    return sum(i * (result == getattr(RESULTS, n)).astype(jnp.int32) for i, n in enumerate(NAMES))


def result_from_name(name: str) -> RESULTS:
    if name not in NAMES:
        raise ValueError(f"unknown result name {name!r}")
    return getattr(RESULTS, name)


def judge(result, *estimates: ArrayLike) -> RESULTS:
    """``result`` promoted to :class:`RESULTS`, turned into ``non_finite`` when it
    was successful but an estimate is not finite. Works under jit/vmap."""
    result = as_result(result)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(jnp.asarray(e))) for e in estimates])) if estimates \
        else jnp.asarray(True)
    return RESULTS.where((result == RESULTS.successful) & ~finite, RESULTS.non_finite, result)


def is_successful(result) -> Bool[Array, ""]:
    result = as_result(result)
    return result == RESULTS.successful


def raise_if_failed(result, what: str) -> None:
    """``throw=True`` for a concrete result: raise :class:`EstimationError` with the
    result's name and message (for a batch, how many items failed)."""
    ok = np.asarray(is_successful(result))
    if ok.all():
        return
    if ok.ndim == 0:
        raise EstimationError(f"{what}: {result_name(result)}: {RESULTS[as_result(result)]}")
    raise EstimationError(f"{what}: {int((~ok).sum())} of {ok.size} items did not succeed")


class EstimationError(RuntimeError):
    """An estimate that ran but failed, raised by entry points called with ``throw=True``."""
