"""The fast observer integrator: classic RK4 as a ``lax.scan`` over frames.

It integrates exactly what the diffrax driver of ``_diffrax_driver.py`` integrates with its
defaults (``RK4``, ``diffrax.StepTo`` onto ``substeps`` equal steps per frame
interval, the ``FramePath`` interpolation, saves at frame times), for any
``AbstractEstimator``, but without diffrax's general machinery: the scan walks the
frame intervals, so the interval of every RK stage is known statically (no
``searchsorted``) and the path's samples per interval are scan inputs (no
gathers). Stage times are formed as diffrax forms them
(``t0 + c·dt``, and ``t1`` itself for ``c = 1``), so the path is evaluated at the
same times and in the same interval, dropout masks included: the last stage of an
interval lies on the next frame and there sees the next interval's mask
``mask[k+1] & mask[k+2]``, as ``FramePath.evaluate`` does.

An estimator with a discrete update (``has_update``) is updated after the last RK4
step of every interval, at t_{k+1} with frame k+1's pixels and mask, before the
state is saved and carried into the next interval (continuous-discrete filtering;
the diffrax driver does the same).

Everything is vmappable; batch by ``jax.vmap`` (or ``eqx.filter_vmap``) of
:func:`scan_states` or of ``solve_observer(..., method="scan")``."""

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int, PyTree

from ._errors import CamobsInputError
from ._estimators import AbstractEstimator
from ._estimators._base import INTERPOLATIONS
from ._recording import Recording


def check_interpolation(interpolation: str) -> None:
    if interpolation not in INTERPOLATIONS:
        raise CamobsInputError(f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}")


def quadratic_weights(
    s: Float[Array, ""], h: Float[Array, ""], g: Float[Array, ""], first: Bool[Array, ""]
) -> tuple[Float[Array, ""], Float[Array, ""], Float[Array, ""]]:
    """Lagrange weights (w_{k-1}, w_k, w_{k+1}) of the causal parabola on the interval
    [t_k, t_{k+1}] through the samples at t_{k-1}, t_k, t_{k+1}, at s = (t - t_k)/h,
    with h = t_{k+1} - t_k and g = t_k - t_{k-1}. On the first interval (``first``: no
    earlier sample) the linear weights (0, 1 - s, s), so no sample after t_{k+1} is
    ever used. The weights give the samples exactly at s = 0 and s = 1.

    Why: 30 Hz samples of ω = a sin(bt) joined linearly have the mean rate
    ω·(1 - b²h²/12) over each interval (the chord lies inside the arc), so the
    integrated rotation is too small by that factor and an estimate of fx (the
    first-order image motion is fx·ωy) too large by fx·b²h²/12: 0.17 px for
    b = 1.6 rad/s, the size of fx's 10 s CRLB.
    The parabola's integral over an interval, h(-x_{k-1} + 8x_k + 5x_{k+1})/12 at even
    spacing, errs by O(h⁴ ω''') only, and that error alternates in sign."""
    g = jnp.where(first, h, g)  # no division by zero in the unused branch
    wm = s * (s - 1) * h * h / (g * (g + h))
    wa = -(s * h + g) * (s - 1) / g
    wb = (s * h + g) * s / (h + g)
    return jnp.where(first, 0.0, wm), jnp.where(first, 1 - s, wa), jnp.where(first, s, wb)


def _tangents(ts, x):
    """Catmull-Rom tangents of FramePath._hermite for every interval k (scaled by h)."""
    n = ts.shape[0]
    k = jnp.arange(n - 1)
    km, kp = jnp.maximum(k - 1, 0), jnp.minimum(k + 2, n - 1)
    h = (ts[k + 1] - ts[k]).reshape((-1,) + (1,) * (x.ndim - 1))
    m0 = (x[k + 1] - x[km]) / (ts[k + 1] - ts[km]).reshape(h.shape) * h
    m1 = (x[kp] - x[k]) / (ts[kp] - ts[k]).reshape(h.shape) * h
    return m0, m1


def _frame_inputs(meas: Recording, interpolation: str):
    """Per-interval scan inputs: end times, samples (and tangents, or the sample
    before), the masks of the interior stages (interval k) and of the stage on the
    next frame, and frame k+1's own mask (for the discrete update)."""
    ts, px, om, mask = meas.ts, meas.pixels, meas.omega, meas.mask
    m_in = mask[:-1] & mask[1:]
    # The stage at t_{k+1} falls in interval k+1 (clipped to the last interval).
    m_end = jnp.concatenate([mask[1:-1] & mask[2:], m_in[-1:]])
    xs = dict(ta=ts[:-1], tb=ts[1:], pa=px[:-1], pb=px[1:], oa=om[:-1], ob=om[1:], m_in=m_in, m_end=m_end,
              mb=mask[1:])
    if interpolation == "cubic":
        xs["pm0"], xs["pm1"] = _tangents(ts, px)
        xs["om0"], xs["om1"] = _tangents(ts, om)
    elif interpolation == "quadratic":
        # the sample before each interval (a dummy copy of sample 0 for interval 0)
        xs["tp"] = jnp.concatenate([ts[:1], ts[:-2]])
        xs["pp"] = jnp.concatenate([px[:1], px[:-2]])
        xs["op"] = jnp.concatenate([om[:1], om[:-2]])
        xs["first"] = jnp.arange(ts.shape[0] - 1) == 0
    return xs


def _hermite(xa, xb, m0, m1, s):
    s2, s3 = s * s, s * s * s
    return (2 * s3 - 3 * s2 + 1) * xa + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * xb + (s3 - s2) * m1


def _axpy(y, a, k):
    return jax.tree_util.tree_map(lambda u, v: u + a * v, y, k)


def _rk4_step(estimator, y, t0, t1, xs, interpolation, last):
    """One classic RK4 step from t0 to t1 inside interval [ta, tb]; ``last`` (a traced
    bool) marks the step that ends on tb: its final stage is on the next frame, where
    every interpolation gives the sample pb exactly, and there it sees the next
    interval's mask (as FramePath.evaluate does)."""
    ta, tb = xs["ta"], xs["tb"]

    def sample(t):
        s = (t - ta) / (tb - ta)
        if interpolation == "linear":
            p = (1 - s) * xs["pa"] + s * xs["pb"]
            w = (1 - s) * xs["oa"] + s * xs["ob"]
        elif interpolation == "quadratic":
            wm, wa, wb = quadratic_weights(s, tb - ta, ta - xs["tp"], xs["first"])
            p = wm * xs["pp"] + wa * xs["pa"] + wb * xs["pb"]
            w = wm * xs["op"] + wa * xs["oa"] + wb * xs["ob"]
        else:
            p = _hermite(xs["pa"], xs["pb"], xs["pm0"], xs["pm1"], s)
            w = _hermite(xs["oa"], xs["ob"], xs["om0"], xs["om1"], s)
        return p, w, xs["m_in"]

    def f(t, y, p, w, m, dt):
        return jax.tree_util.tree_map(lambda v: v * dt, estimator.vector_field(t, y, p, w, m))

    dt = t1 - t0
    th = t0 + 0.5 * dt
    p0, w0, m0 = sample(t0)
    ph, wh, mh = sample(th)
    p1, w1, m1 = sample(t1)
    p1 = jnp.where(last, xs["pb"], p1)
    w1 = jnp.where(last, xs["ob"], w1)
    m1 = jnp.where(last, xs["m_end"], m1)
    k1 = f(t0, y, p0, w0, m0, dt)
    k2 = f(th, _axpy(y, 0.5, k1), ph, wh, mh, dt)
    k3 = f(th, _axpy(y, 0.5, k2), ph, wh, mh, dt)
    k4 = f(t1, _axpy(y, 1.0, k3), p1, w1, m1, dt)
    return jax.tree_util.tree_map(
        lambda u, a, b, c, d: u + (a * (1 / 6) + b * (1 / 3) + c * (1 / 3) + d * (1 / 6)), y, k1, k2, k3, k4
    )


def scan_states(
    estimator: AbstractEstimator,
    meas: Recording,
    y0: PyTree,
    *,
    substeps: int = 10,
    interpolation: str = "linear",
    save: Callable[[PyTree], PyTree] | None = None,
    n_frames: Int[ArrayLike, ""] | None = None,
) -> PyTree:
    """The estimator's state at every frame time (leading axis T), integrated by RK4
    with ``substeps`` equal steps per frame interval from ``y0`` at ``meas.ts[0]``
    and, for an estimator with ``has_update``, updated at every frame t_1..t_{T-1}
    (the state saved at t_k is the updated one; ``y0`` is saved as given).

    ``save`` maps each state to what is kept per frame (default: the whole state).
    It is applied inside the scan, so a large state (a covariance) need not be
    stored for every frame. The step times are those of ``_solve.step_grid``
    (``ta + (tb - ta)·j/substeps``). This is one pass: a two-pass estimator's second
    pass (``relinearise_time`` > 0) is run by ``solve_observer``, not here.

    ``n_frames`` (traced int): only the frames before it are computed; the state is
    then held (``lax.cond``: skipped work, where its predicate is not batched under
    vmap; differentiable)."""
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    check_interpolation(interpolation)
    frac = jnp.arange(substeps) / substeps  # as _solve.step_grid

    def frame(y, xs):
        ta, tb = xs["ta"], xs["tb"]

        def substep(j, y):
            t0 = ta + (tb - ta) * frac[j]
            last = j == substeps - 1
            # the last step ends exactly on tb (ta + (tb - ta)·1 may round off it)
            t1 = jnp.where(last, tb, ta + (tb - ta) * frac[jnp.minimum(j + 1, substeps - 1)])
            return _rk4_step(estimator, y, t0, t1, xs, interpolation, last)

        def advance(y):
            # One traced RK4 step in a loop (unrolling the substeps into the body compiles
            # slower and ran no faster on CPU).
            y = jax.lax.fori_loop(0, substeps, substep, y)
            if estimator.has_update:
                y = estimator.update(tb, y, xs["pb"], xs["mb"])
            return y

        y = advance(y) if n_frames is None else jax.lax.cond(xs["k"] < n_frames, advance, lambda y: y, y)
        return y, (y if save is None else save(y))

    xs = _frame_inputs(meas, interpolation)
    xs["k"] = jnp.arange(1, meas.ts.shape[0])   # the frame each interval ends on
    _, ys = jax.lax.scan(frame, y0, xs)
    first = y0 if save is None else save(y0)
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), first, ys)


def scan_paper_states(
    estimator: AbstractEstimator, meas: Recording, intrinsics0: Float[ArrayLike, "4"], *,
    substeps: int = 10, interpolation: str = "linear",
) -> Float[Array, "T D"]:
    """:func:`scan_states` from ``estimator.init``, as the paper's state X̂ (D = 2N + 4) per frame."""
    y0 = estimator.init(meas.pixels[0], meas.mask[0], jnp.asarray(intrinsics0, float))
    return scan_states(estimator, meas, y0, substeps=substeps, interpolation=interpolation,
                       save=estimator.paper_state)
