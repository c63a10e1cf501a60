"""The one Levenberg-Marquardt of the batch fits (both models), and how a run ends:
its codes and the result they give."""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, PyTree

from .._results import RESULTS

# How a Levenberg-Marquardt run ended (an int code, carried through scans/vmaps):
LM_CONVERGED, LM_MAX_STEPS, LM_DIVERGED = 0, 1, 2
# The IRLS rounds did not settle: the outlier test at the final fit rejects other
# tracks than the set that fit used (RESULTS.outliers_unsettled).
LM_UNSETTLED = 3
# λ's schedule (in units of diag H): divided on a taken step (down to the floor),
# multiplied on a refused one; past LAM_MAX the run has failed.
LAM_DOWN, LAM_UP, LAM_MIN, LAM_MAX = 5.0, 8.0, 1e-12, 1e14


class LMState(eqx.Module):
    """A run's state: the variables ``z`` (a pytree), the normal equations ``system``
    linearised at z (kept for the covariance), ½ the weighted SSR ``cost`` at z, λ."""

    z: PyTree
    system: PyTree
    cost: Array
    lam: Array
    steps: Array
    converged: Array
    failed: Array

    @property
    def code(self) -> Array:
        return _lm_code(self.converged, self.failed)


def levenberg_marquardt(linearize: Callable, solve: Callable, z0: PyTree, *, max_steps: int, rtol, floor,
                        lam0: float, xtol: tuple | None = None) -> LMState:
    """Damped Gauss-Newton from ``z0``: ``linearize(z) -> (cost, system)`` the cost
    and the normal equations at z, ``solve(system, λ) -> (dz, predicted)`` the step of
    (H + λ·diag H) dz = g and its predicted decrease gᵀdz. One model evaluation per
    step, at the trial point z + dz: its system is kept when the step is taken (a
    finite cost not above the current one; λ / 5, floor 1e-12), else λ × 8.

    Converged when the predicted decrease times (1 + λ) is below ``rtol``·cost +
    ``floor`` (the cost of a round-off misfit), or, with ``xtol = (atol, xrtol)``, a
    taken step's components times (1 + λ) are all below atol + xrtol·|z|: a large λ
    shrinks the step and its predicted decrease without any convergence, so neither
    passes for a minimum. Failed when λ passes 1e14 or a step is not finite (a run
    that never converged is not reported as one). Under vmap the loop runs until
    every member stops; finished members keep their state."""

    def taken(ok, new, old):
        return jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new, old)

    def step(st: LMState) -> LMState:
        dz, predicted = solve(st.system, st.lam)
        zn = jax.tree_util.tree_map(jnp.add, st.z, dz)
        cn, sn = linearize(zn)
        ok = jnp.isfinite(cn) & (cn <= st.cost)
        converged = (1.0 + st.lam) * predicted <= rtol * st.cost + floor
        if xtol is not None:
            atol, xrtol = xtol
            small = [jnp.all((1.0 + st.lam) * jnp.abs(d) <= atol + xrtol * jnp.abs(z))
                     for d, z in zip(jax.tree_util.tree_leaves(dz), jax.tree_util.tree_leaves(st.z))]
            converged = converged | (ok & jnp.all(jnp.stack(small)))
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(d)) for d in jax.tree_util.tree_leaves(dz)]))
        failed = ~converged & ((st.lam > LAM_MAX) | ~finite)
        lam = jnp.where(ok, jnp.maximum(st.lam / LAM_DOWN, LAM_MIN), st.lam * LAM_UP)
        return LMState(taken(ok, zn, st.z), taken(ok, sn, st.system), jnp.where(ok, cn, st.cost), lam,
                       st.steps + 1, converged, failed)

    c0, s0 = linearize(z0)
    false = jnp.asarray(False)
    dtype = jax.tree_util.tree_leaves(z0)[0].dtype
    st = LMState(z0, s0, c0, jnp.asarray(lam0, dtype), jnp.asarray(0), false, false)
    return jax.lax.while_loop(lambda s: ~(s.converged | s.failed) & (s.steps < max_steps), step, st)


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
