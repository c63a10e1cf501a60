"""The pixel EKF (``camobs_jax._estimators._ekf.PixelEKF`` run by ``solve_observer(...,
method="scan")``) in plain NumPy, vectorised by hand over a batch of runs: the NumPy
baseline of ``benchmarks/bench_ekf.py``, tested against the JAX filter in
``tests/test_numpy_ekf.py``.

Structure of arrays, the batch last: mean (M, B), covariance (M, M, B), per-track
arrays (N, ..., B), so that every term is one ndarray operation for the whole batch
(as ``NumpyObserver`` in ``benchmarks/bench_observer.py``). Everything the filter
does is here, written from its docstring: the prediction of eq 9 with v = 0 (hand
Jacobians), Ṗ = FP + PFᵀ + G Q_ω Gᵀ + the bias walk's noise (the intrinsics' walk once
per frame interval, before the update), classic RK4 with the scan
driver's stage times and interpolation (linear or the causal quadratic), the χ²
gate with consecutive-failure drops, the update one track at a time (rank 2),
late tracks joining, a gyro bias in the state, and the relinearised second pass
(the first pass up to the relinearisation frame only).
A walk term that is zero for every run is skipped (what a NumPy programmer writes).
The runs share one time axis."""

from __future__ import annotations

import numpy as np


def _batch_last(value, shape, batch):
    """An option given unbatched (``shape``) or per run (B, *shape), as (*shape, B)."""
    a = np.asarray(value, float)
    if a.shape == tuple(shape):
        return np.broadcast_to(a[..., None], tuple(shape) + (batch,)).copy()
    if a.shape == (batch,) + tuple(shape):
        return np.moveaxis(a, 0, -1).copy()
    raise ValueError(f"option of shape {a.shape}: expected {tuple(shape)} or {(batch,) + tuple(shape)}")


def point_rates(px, py, k, w):
    """ṗ and its Jacobians for every track and run: px, py (N, B); k (4, B); w (3, B).
    Returns rate (N, 2, B), ∂ṗ/∂p (N, 2, 2, B), ∂ṗ/∂k (N, 2, 4, B), ∂ṗ/∂ω (N, 2, 3, B)."""
    fx, fy, u0, v0 = k
    wx, wy, wz = w
    dx, dy = px - u0, py - v0
    x, y = dx / fx, dy / fy
    rate = np.stack([fx * (x * y * wx - (1 + x * x) * wy + y * wz),
                     fy * ((1 + y * y) * wx - x * y * wy - x * wz)], axis=1)
    jp = np.stack([np.stack([dy * wx / fy - 2 * dx * wy / fx, dx * wx / fy + fx * wz / fy], axis=1),
                   np.stack([-dy * wy / fx - fy * wz / fx, 2 * dy * wx / fy - dx * wy / fx], axis=1)], axis=1)
    fx2, fy2 = fx * fx, fy * fy
    d_fx = np.stack([-(1 - dx * dx / fx2) * wy + dy * wz / fy, dx * dy * wy / fx2 + fy * dx * wz / fx2], axis=1)
    d_fy = np.stack([-dx * dy * wx / fy2 - fx * dy * wz / fy2, (1 - dy * dy / fy2) * wx - dx * wz / fx], axis=1)
    jk = np.stack([d_fx, d_fy, -jp[:, :, 0], -jp[:, :, 1]], axis=2)
    jw = np.stack([np.stack([dx * dy / fy, -(fx + dx * dx / fx), fx * dy / fy], axis=1),
                   np.stack([fy + dy * dy / fy, -dx * dy / fx, -fy * dx / fx], axis=1)], axis=1)
    return rate, jp, jk, jw


class NumpyEKF:
    """``PixelEKF``'s options, each unbatched or per run (leading axis B)."""

    def __init__(self, batch, n_tracks, *, pixel_std, gyro_std=0.0, start_offset=0.0, sample_period=1 / 30,
                 intrinsics_prior_std=(200.0, 200.0, 50.0, 50.0), intrinsics_walk=(0.0,) * 4,
                 bias_prior_std=(0.01,) * 3, bias_walk=(0.0,) * 3, estimate_bias=False, gate_probability=0.999,
                 drop_after=5, measures_omega_z=None, relinearise_at=0.0):
        b, n = batch, n_tracks
        self.batch, self.n = b, n
        self.bias = bool(estimate_bias)
        self.m = 2 * n + (7 if self.bias else 4)
        std = np.asarray(pixel_std, float)
        if std.ndim >= 2:   # one σ per track and axis
            self.r = _batch_last(std, (n, 2), b) ** 2                         # σ_p² (N, 2, B)
        else:
            self.r = np.broadcast_to(_batch_last(std, (), b) ** 2, (n, 2, b)).copy()
        self.h = _batch_last(sample_period, (), b)                          # the frame interval of the walk
        self.gyro_var = _batch_last(gyro_std, (), b) ** 2 * self.h           # Q_ω per axis
        self.offset2 = _batch_last(start_offset, (), b) ** 2
        self.k_prior = _batch_last(intrinsics_prior_std, (4,), b) ** 2
        self.k_walk = _batch_last(intrinsics_walk, (4,), b) ** 2
        self.b_prior = _batch_last(bias_prior_std, (3,), b) ** 2
        self.b_walk = _batch_last(bias_walk, (3,), b) ** 2
        p = _batch_last(gate_probability, (), b)
        with np.errstate(divide="ignore"):
            self.threshold = np.where(p > 0, -2.0 * np.log1p(-np.where(p > 0, p, 0.5)), np.inf)
        self.drop_after = int(drop_after)
        self.measures_omega_z = measures_omega_z
        self.relinearise_at = float(relinearise_at)
        self.any_gyro = bool(np.any(self.gyro_var > 0))
        self.any_k_walk = bool(np.any(self.k_walk > 0))
        self.any_b_walk = self.bias and bool(np.any(self.b_walk > 0))

    # -- prediction ----------------------------------------------------------------

    def vector_field(self, t, mean, cov, active, w, k_ref, t_ref, axes):
        """d(mean)/dt (M, B) and d(cov)/dt (M, M, B); ``w`` (3, B) the measured rate."""
        n, m = self.n, self.m
        pix = mean[: 2 * n].reshape(n, 2, -1)
        k = mean[2 * n : 2 * n + 4]
        if self.bias:
            w = w - mean[2 * n + 4 : 2 * n + 7]
        k_lin = k_ref if t < t_ref else k
        rate, jp, jk, jw = point_rates(pix[:, 0], pix[:, 1], k_lin, w)
        if t < t_ref:   # the first-order expansion about k_r
            dk = k - k_lin
            rate = rate + sum(jk[:, :, c] * dk[c] for c in range(4))
        act = active[:, None]                                               # (N, 1, B)
        rate = rate * act
        jp, jk, jw = jp * act[:, :, None], jk * act[:, :, None], jw * act[:, :, None]
        jc = np.concatenate([jk, -jw], axis=2) if self.bias else jk        # ∂f/∂(k[, b]) (N, 2, C, B)
        pp = cov[: 2 * n].reshape(n, 2, m, -1)
        fp_top = jp[:, :, 0, None] * pp[:, None, 0] + jp[:, :, 1, None] * pp[:, None, 1]      # (N, 2, M, B)
        for c in range(jc.shape[2]):
            fp_top += jc[:, :, c, None] * cov[2 * n + c][None, None]
        dcov = np.zeros_like(cov)
        dcov[: 2 * n] = fp_top.reshape(2 * n, m, -1)
        dcov += dcov.transpose(1, 0, 2)
        if self.any_gyro:   # G Q_ω Gᵀ (ωz only when the gyro measures it)
            g = jw.reshape(2 * n, 3, -1)
            gqg = sum(g[:, None, a] * g[None, :, a] for a in range(3 if axes == 3 else 2))
            dcov[: 2 * n, : 2 * n] += self.gyro_var * gqg
        if self.any_b_walk:
            idx = np.arange(2 * n + 4, 2 * n + 7)
            dcov[idx, idx] += self.b_walk
        dmean = np.zeros_like(mean)
        dmean[: 2 * n] = rate.reshape(2 * n, -1)
        return dmean, dcov

    # -- update --------------------------------------------------------------------

    def update(self, mean, cov, active, fails, dropped, pixels, mask):
        """Gate, the update one track at a time (rank 2), late tracks join. ``pixels``
        (N, 2, B), ``mask`` (N, B) bool. Returns the new (mean, cov, active, fails, dropped)."""
        n, m = self.n, self.m
        if self.any_k_walk:   # h B diag(q_k) Bᵀ once per frame interval, B = [∂p_i/∂k; I_4; 0] at the prediction
            k = mean[2 * n : 2 * n + 4]
            xn = (mean[0 : 2 * n : 2] - k[2]) / k[0]
            yn = (mean[1 : 2 * n : 2] - k[3]) / k[1]
            bm = np.zeros((m, 4) + xn.shape[1:])
            bm[0 : 2 * n : 2, 0], bm[0 : 2 * n : 2, 2] = xn * active, active
            bm[1 : 2 * n : 2, 1], bm[1 : 2 * n : 2, 3] = yn * active, active
            bm[2 * n : 2 * n + 4] = np.eye(4)[..., None]
            cov = cov.copy()
            for c in range(4):
                cov += (self.k_walk[c] * self.h) * (bm[:, None, c] * bm[None, :, c])
        pix_hat = mean[: 2 * n].reshape(n, 2, -1)
        z = np.where(mask[:, None], pixels, pix_hat).reshape(2 * n, -1)
        nu = np.where(mask[:, None], pixels, 0.0) - np.where(mask[:, None], pix_hat, 0.0)
        i0, i1 = 2 * np.arange(n), 2 * np.arange(n) + 1
        s00, s11, s01 = cov[i0, i0] + self.r[:, 0], cov[i1, i1] + self.r[:, 1], cov[i0, i1]
        d2 = (s11 * nu[:, 0] ** 2 - 2 * s01 * nu[:, 0] * nu[:, 1] + s00 * nu[:, 1] ** 2) / (s00 * s11 - s01 * s01)
        tested = mask & active & ~dropped
        passed = d2 <= self.threshold
        fails = np.where(tested, np.where(passed, 0.0, fails + 1.0), fails)
        if self.drop_after > 0:
            dropped = dropped | (fails >= self.drop_after)
        use = (tested & passed).astype(float)                              # (N, B)
        r_rows = self.r.reshape(2 * n, -1)
        mean = mean.copy()
        for i in range(n):   # one track at a time: P -= C S⁻¹ Cᵀ, C = P[:, ab], S = P[ab, ab] + R
            a, b = 2 * i, 2 * i + 1
            ca, cb = cov[:, a], cov[:, b]                                   # (M, B)
            saa, sbb, sab = ca[a] + r_rows[a], cb[b] + r_rows[b], 0.5 * (ca[b] + cb[a])
            g = use[i] / (saa * sbb - sab * sab)
            ka, kb = (ca * sbb - cb * sab) * g, (cb * saa - ca * sab) * g
            mean += ka * (z[a] - mean[a]) + kb * (z[b] - mean[b])
            cov = cov - ka[:, None] * ca[None] - kb[:, None] * cb[None]
        cov = 0.5 * (cov + cov.transpose(1, 0, 2))
        new = np.repeat(mask & ~active, 2, axis=0)                          # (2N, B)
        if new.any():
            mean[: 2 * n] = np.where(new, z, mean[: 2 * n])
            cov[: 2 * n] = np.where(new[:, None], 0.0, cov[: 2 * n])
            cov[:, : 2 * n] = np.where(new[None], 0.0, cov[:, : 2 * n])
            rows = np.arange(2 * n)
            cov[rows, rows] += np.where(new, r_rows, 0.0)
        return mean, cov, active | mask, fails, dropped

    # -- one pass and the two-pass run ----------------------------------------------

    def _init(self, pixels0, mask0, k0):
        n, b = self.n, self.batch
        pix = np.where(mask0[:, None], pixels0, k0[None, 2:4])
        var = [(self.r + self.offset2).reshape(2 * n, b), self.k_prior]
        parts = [pix.reshape(2 * n, b), k0]
        if self.bias:
            parts.append(np.zeros((3, b)))
            var.append(self.b_prior)
        var = np.concatenate(var)
        cov = np.zeros((self.m, self.m, b))
        idx = np.arange(self.m)
        cov[idx, idx] = var
        return np.concatenate(parts), cov

    def _pass(self, ts, px, om, mk, pixels0, k0, substeps, interpolation, k_ref, t_ref, save_cov, n_run=None):
        """One pass over the frames before ``n_run`` (None: all; the rest of ``out`` is left unset)."""
        n_frames, axes = ts.shape[0], self.axes
        mean, cov = self._init(pixels0, mk[0], k0)
        active, fails, dropped = mk[0].copy(), np.zeros(mk[0].shape), np.zeros(mk[0].shape, bool)
        out = dict(mean=np.empty((n_frames,) + mean.shape), dropped=np.empty((n_frames,) + dropped.shape, bool),
                   var=np.empty((n_frames, 4, self.batch)))
        if save_cov:
            out["cov"] = np.empty((n_frames,) + cov.shape)

        def keep(i):
            out["mean"][i], out["dropped"][i] = mean, dropped
            out["var"][i] = np.diagonal(cov[2 * self.n : 2 * self.n + 4, 2 * self.n : 2 * self.n + 4]).T
            if save_cov:
                out["cov"][i] = cov

        keep(0)
        fracs = np.arange(substeps) / substeps
        for k in range((n_frames if n_run is None else n_run) - 1):
            ta, tb = ts[k], ts[k + 1]
            h = tb - ta

            if interpolation == "linear" or k == 0:
                def rate_at(t, k=k, ta=ta, h=h):
                    s = (t - ta) / h
                    return (1 - s) * om[k] + s * om[k + 1]
            else:   # _scan_driver.quadratic_weights: the causal parabola through t_{k-1}, t_k, t_{k+1}
                g = ta - ts[k - 1]

                def rate_at(t, k=k, ta=ta, h=h, g=g):
                    s = (t - ta) / h
                    wm = s * (s - 1) * h * h / (g * (g + h))
                    wa = -(s * h + g) * (s - 1) / g
                    wb = (s * h + g) * s / (h + g)
                    return wm * om[k - 1] + wa * om[k] + wb * om[k + 1]

            for j in range(substeps):
                t0 = ta + h * fracs[j]
                last = j == substeps - 1
                t1 = tb if last else ta + h * fracs[j + 1]
                dt = t1 - t0
                th = t0 + 0.5 * dt
                w0, wh = rate_at(t0), rate_at(th)
                w1 = om[k + 1] if last else rate_at(t1)

                def f(t, mu, p, w):
                    dm, dp = self.vector_field(t, mu, p, active, w, k_ref, t_ref, axes)
                    return dt * dm, dt * dp

                m1, p1 = f(t0, mean, cov, w0)
                m2, p2 = f(th, mean + 0.5 * m1, cov + 0.5 * p1, wh)
                m3, p3 = f(th, mean + 0.5 * m2, cov + 0.5 * p2, wh)
                m4, p4 = f(t1, mean + m3, cov + p3, w1)
                mean = mean + (m1 * (1 / 6) + m2 * (1 / 3) + m3 * (1 / 3) + m4 * (1 / 6))
                cov = cov + (p1 * (1 / 6) + p2 * (1 / 3) + p3 * (1 / 3) + p4 * (1 / 6))
            mean, cov, active, fails, dropped = self.update(mean, cov, active, fails, dropped, px[k + 1], mk[k + 1])
            keep(k + 1)
        return out

    def run(self, ts, pixels, omega, mask, initial_intrinsics, *, initial_pixels=None, substeps=1,
            interpolation="quadratic", save_cov=False):
        """Every run of the batch: ``ts`` (T,) shared, ``pixels`` (B, T, N, 2), ``omega``
        (B, T, 2|3), ``mask`` (B, T, N), ``initial_intrinsics`` (4,) or (B, 4),
        ``initial_pixels`` (B, N, 2) or None (the first frame's). Returns, batch first:
        ``mean`` (B, T, M), ``std`` (B, T, 4) of the intrinsics, ``dropped`` (B, T, N),
        and with ``save_cov`` the covariance (B, T, M, M); frames before the
        relinearisation frame from the first pass, the rest from the second."""
        if interpolation not in ("linear", "quadratic"):
            raise ValueError(f"interpolation {interpolation!r}: the baseline has linear and quadratic")
        ts = np.asarray(ts, float)
        px = np.ascontiguousarray(np.transpose(np.asarray(pixels, float), (1, 2, 3, 0)))   # (T, N, 2, B)
        om = np.asarray(omega, float)
        self.axes = om.shape[-1] if self.measures_omega_z is None else (3 if self.measures_omega_z else 2)
        if om.shape[-1] == 2:
            om = np.concatenate([om, np.zeros(om.shape[:-1] + (1,))], axis=-1)
        om = np.ascontiguousarray(np.transpose(om, (1, 2, 0)))                               # (T, 3, B)
        mk = np.ascontiguousarray(np.transpose(np.asarray(mask, bool), (1, 2, 0)))          # (T, N, B)
        k0 = _batch_last(initial_intrinsics, (4,), self.batch)
        p0 = px[0] if initial_pixels is None else _batch_last(initial_pixels, (self.n, 2), self.batch)
        args = (ts, px, om, mk, p0, k0, substeps, interpolation)
        i = int(np.argmin(np.abs(ts - (ts[0] + self.relinearise_at)))) if self.relinearise_at > 0 else None
        # two passes: the first over the frames up to i only (as solve_observer runs it)
        out = self._pass(*args, None, -np.inf, save_cov, None if i is None else i + 1)
        if i is not None:
            k_ref = out["mean"][i, 2 * self.n : 2 * self.n + 4]
            second = self._pass(*args, k_ref, ts[i], save_cov)
            out = {key: np.concatenate([a[:i], second[key][i:]]) for key, a in out.items()}
        res = dict(mean=np.moveaxis(out["mean"], -1, 0), std=np.sqrt(np.moveaxis(out["var"], -1, 0)),
                   dropped=np.moveaxis(out["dropped"], -1, 0))
        if save_cov:
            res["cov"] = np.moveaxis(out["cov"], -1, 0)
        return res
