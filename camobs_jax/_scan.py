"""The fast observer integrator: classic RK4 as a ``lax.scan`` over frames.

It integrates exactly what the diffrax driver of ``_solve.py`` integrates with its
defaults (``RK4``, ``diffrax.StepTo`` onto ``substeps`` equal steps per frame
interval, the ``FramePath`` interpolation, saves at frame times), for any
``AbstractEstimator``, but without diffrax's general machinery: the scan walks the
frame intervals, so the interval of every RK stage is known statically (no
``searchsorted``) and the path's two samples per interval are scan inputs (no
gathers). Stage times are formed as diffrax forms them
(``t0 + c·dt``, and ``t1`` itself for ``c = 1``), so the path is evaluated at the
same times and in the same interval, dropout masks included: the last stage of an
interval lies on the next frame and there sees the next interval's mask
``mask[k+1] & mask[k+2]``, as ``FramePath.evaluate`` does.

Everything is vmappable; batch by ``jax.vmap`` (or ``eqx.filter_vmap``) of
:func:`scan_states` or of ``solve_observer(..., method="scan")``."""

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, PyTree

from ._estimators import AbstractEstimator
from ._recording import Recording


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
    """Per-interval scan inputs: end times, samples (and tangents), and the masks of
    the interior stages (interval k) and of the stage on the next frame."""
    ts, px, om, mask = meas.ts, meas.pixels, meas.omega, meas.mask
    m_in = mask[:-1] & mask[1:]
    # The stage at t_{k+1} falls in interval k+1 (clipped to the last interval).
    m_end = jnp.concatenate([mask[1:-1] & mask[2:], m_in[-1:]])
    xs = dict(ta=ts[:-1], tb=ts[1:], pa=px[:-1], pb=px[1:], oa=om[:-1], ob=om[1:], m_in=m_in, m_end=m_end)
    if interpolation == "cubic":
        xs["pm0"], xs["pm1"] = _tangents(ts, px)
        xs["om0"], xs["om1"] = _tangents(ts, om)
    return xs


def _hermite(xa, xb, m0, m1, s):
    s2, s3 = s * s, s * s * s
    return (2 * s3 - 3 * s2 + 1) * xa + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * xb + (s3 - s2) * m1


def _axpy(y, a, k):
    return jax.tree_util.tree_map(lambda u, v: u + a * v, y, k)


def _rk4_step(estimator, y, t0, t1, xs, interpolation, last):
    """One classic RK4 step from t0 to t1 inside interval [ta, tb]; ``last`` marks the
    step that ends on tb (its final stage evaluates the path on the next frame)."""
    ta, tb = xs["ta"], xs["tb"]

    def sample(t):
        s = (t - ta) / (tb - ta)
        if interpolation == "linear":
            p = (1 - s) * xs["pa"] + s * xs["pb"]
            w = (1 - s) * xs["oa"] + s * xs["ob"]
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
    if last:
        # On the frame itself: both interpolations give the sample exactly, and the
        # mask is the next interval's.
        p1, w1, m1 = xs["pb"], xs["ob"], xs["m_end"]
    else:
        p1, w1, m1 = sample(t1)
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
) -> PyTree:
    """The estimator's state at every frame time (leading axis T), integrated by RK4
    with ``substeps`` equal steps per frame interval from ``y0`` at ``meas.ts[0]``.

    The step times are those of ``_solve.step_grid`` (``ta + (tb - ta)·j/substeps``)."""
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    if interpolation not in ("linear", "cubic"):
        raise ValueError(f"interpolation must be 'linear' or 'cubic', got {interpolation!r}")
    frac = jnp.arange(substeps) / substeps  # as _solve.step_grid

    def frame(y, xs):
        ta, tb = xs["ta"], xs["tb"]

        def substep(j, y):
            t0 = ta + (tb - ta) * frac[j]
            t1 = ta + (tb - ta) * frac[j + 1]
            return _rk4_step(estimator, y, t0, t1, xs, interpolation, False)

        # All but the last substep in a loop (unrolling them into the body compiles
        # slower and ran no faster on CPU); the last one ends exactly on tb.
        y = jax.lax.fori_loop(0, substeps - 1, substep, y)
        y = _rk4_step(estimator, y, ta + (tb - ta) * frac[substeps - 1], tb, xs, interpolation, True)
        return y, y

    _, ys = jax.lax.scan(frame, y0, _frame_inputs(meas, interpolation))
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), y0, ys)


def scan_paper_states(
    estimator: AbstractEstimator, meas: Recording, theta0: Float[ArrayLike, "6"], *,
    substeps: int = 10, interpolation: str = "linear",
) -> Float[Array, "T 2*N+4"]:
    """:func:`scan_states` from ``estimator.init``, as the paper's state X̂ per frame."""
    y0 = estimator.init(meas.pixels[0], theta0)
    ys = scan_states(estimator, meas, y0, substeps=substeps, interpolation=interpolation)
    return jax.vmap(estimator.paper_state)(ys)
