"""Observer throughput: the JAX scan integrator against NumPy and SciPy baselines.

Workload: the paper scenario (10 s at 30 fps, 4 explicit points), experiment-1 noise
(σ² = 0.1 px², 5 Hz filter) with a fresh noise draw per trajectory, the recommended
gain computed per trajectory, the eq 28 guess; RK4 with 10 substeps per frame and
linear interpolation of pixels and ω between frames (``solve_observer``'s defaults).

Measured, all in float64 and in one process on the same data:

- JAX: ``jax.vmap`` of ``solve_observer(..., method="scan")`` (``--also-diffrax``
  adds the diffrax driver), jitted; compile time and steady-state run time (min of
  ``--repeats``);
- NumPy: the same RK4 (same step and stage times, same interpolation, same
  dropout-aware vector field of eqs 16-18) vectorised by hand over the batch
  (structure of arrays, one ndarray op per term for the whole batch);
- SciPy: ``solve_ivp`` per trajectory, RK45 with rtol = 1e-10, atol = 1e-9 on the
  output states and 1e-16 on θ, restarted on every frame interval (the input path is
  only piecewise smooth; adaptive steps across its kinks would waste steps). It
  solves the same ODE, so it differs from the RK4 results only by RK4's truncation
  error; only ``--scipy-trajectories`` trajectories are timed.

Agreement is the max over trajectories, frames and state components of
|a - b| / max_t |b| (per trajectory and component).

    .venv/bin/python benchmarks/bench_observer.py             # batch 1, 64, 1024
    .venv/bin/python benchmarks/bench_observer.py --large     # adds batch 16384
"""

import argparse
import json
import os
import pathlib
import platform
import resource
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import camobs_jax as cj
from camobs_jax import paper

PAPER_POINTS = paper.POINTS
GUESS = np.array(paper.GUESS)  # eq 28
SUBSTEPS = 10


# --- workload ------------------------------------------------------------------

def make_batch(batch: int, n_points: int = 4, seed: int = 0):
    """Measurements (leading batch axis, shared ts), observers and the guess."""
    if n_points == 4:
        scenario = cj.paper_scenario(PAPER_POINTS)
    else:
        scenario = cj.paper_scenario(key=jax.random.PRNGKey(seed + n_points), n_points=n_points)
    truth = cj.simulate_truth(scenario)
    keys = jax.random.split(jax.random.PRNGKey(seed), batch)
    guess = jnp.asarray(GUESS)

    @jax.jit
    def build(keys):
        def one(k):
            m = cj.measure(truth, k, pixel_noise=cj.PaperGlobalNoise(), filter=cj.LowPassFilter(5.0))
            return m, cj.gramian_observer(m, guess)
        return jax.vmap(one)(keys)

    meas, obs = build(keys)
    meas = eqx.tree_at(lambda m: m.ts, meas, truth.ts)   # one shared time axis
    return meas, obs, guess


def meas_axes(meas):
    """vmap axes of a batch of recordings with a shared time axis."""
    axes = jax.tree_util.tree_map(lambda _: 0, meas)
    return eqx.tree_at(lambda m: m.ts, axes, None, is_leaf=lambda x: x is None)


def jax_solver(meas, method="scan", substeps=SUBSTEPS):
    def one(o, m, g):
        return cj.solve_observer(o, m, g, method=method, substeps=substeps).state
    return jax.jit(jax.vmap(one, in_axes=(0, meas_axes(meas), None)))


# --- NumPy baseline: the same RK4, vectorised by hand over the batch -------------

class NumpyObserver:
    """Eqs 16-18 with dropouts, as ``Fang2011Observer.vector_field``, structure of
    arrays over the batch: pixels (n, 2, B), state (2n+4, B), mask (n, B)."""

    def __init__(self, k_output, gain):
        self.k = np.ascontiguousarray(np.asarray(k_output).T)       # (2n-2, B)
        self.gain = np.ascontiguousarray(np.transpose(np.asarray(gain), (1, 2, 0)))  # (6, 6, B)

    def __call__(self, state, p, w, m):
        n = p.shape[0]
        y_hat, th = state[: 2 * n - 2], state[2 * n - 2 :]
        rel = np.concatenate([np.zeros((1, 2) + y_hat.shape[1:]), y_hat.reshape(n - 1, 2, -1)])
        seen = m.any(axis=0)                                          # (B,)
        r = np.argmax(m, axis=0)                                      # first observed track
        cols = np.arange(m.shape[1])
        anchor = p[r, :, cols].T - rel[r, :, cols].T                  # (2, B)
        full = np.where(m[:, None], p, anchor + rel)                  # (n, 2, B)
        rows = (m[1:] & seen)                                         # (n-1, B)
        d = full[1:] - full[0]                                        # (n-1, 2, B): Δx, Δy
        e = np.where(rows[:, None], d, y_hat.reshape(n - 1, 2, -1)) - y_hat.reshape(n - 1, 2, -1)
        dx, dy = d[:, 0], d[:, 1]
        sx, sy = full[1:, 0] + full[0, 0], full[1:, 1] + full[0, 1]
        prod = full[1:, 0] * full[1:, 1] - full[0, 0] * full[0, 1]
        s = seen.astype(float)
        wx, wy = w[0] * s, w[1] * s
        # W rows (eq 15) for points 2..n: x row and y row, 6 columns each (zeros skipped)
        ax = [-dx * sx * wy, 2 * dx * wy, None, prod * wx, -dy * wx, -dx * wx]
        ay = [-prod * wy, dy * wy, dx * wy, sy * dy * wx, None, -2 * dy * wx]
        ex, ey = e[:, 0], e[:, 1]
        out = np.empty_like(state)
        wth_x = ax[0] * th[0] + ax[1] * th[1] + ax[3] * th[3] + ax[4] * th[4] + ax[5] * th[5]
        wth_y = ay[0] * th[0] + ay[1] * th[1] + ay[2] * th[2] + ay[3] * th[3] + ay[5] * th[5]
        out[0 : 2 * n - 2 : 2] = wth_x + self.k[0::2] * ex
        out[1 : 2 * n - 2 : 2] = wth_y + self.k[1::2] * ey
        # Wpairᵀ e = Σ_i (W_i - W_r)ᵀ e_i = Σ_i W_iᵀ e_i - W_rᵀ (Σ_i e_i), with W_1 = 0
        ex_sum, ey_sum = ex.sum(0), ey.sum(0)
        g = np.empty((6,) + state.shape[1:])
        ri = np.maximum(r - 1, 0)
        pt1 = r == 0
        for j in range(6):
            acc = 0.0
            if ax[j] is not None:
                acc = acc + (ax[j] * ex).sum(0) - np.where(pt1, 0.0, ax[j][ri, cols]) * ex_sum
            if ay[j] is not None:
                acc = acc + (ay[j] * ey).sum(0) - np.where(pt1, 0.0, ay[j][ri, cols]) * ey_sum
            g[j] = acc
        out[2 * n - 2 :] = np.einsum("abk,bk->ak", self.gain, g)
        return out


def numpy_rk4(meas, obs, guess, substeps=SUBSTEPS):
    """RK4 over the batch with the step and stage times of the diffrax driver."""
    ts = np.asarray(meas.ts)
    px = np.ascontiguousarray(np.transpose(np.asarray(meas.pixels), (1, 2, 3, 0)))  # (T, n, 2, B)
    om = np.ascontiguousarray(np.transpose(np.asarray(meas.omega)[..., :2], (1, 2, 0)))      # (T, 2, B)
    mk = np.ascontiguousarray(np.transpose(np.asarray(meas.mask), (1, 2, 0)))       # (T, n, B)
    f = NumpyObserver(obs.k_output, obs.gain)
    n_frames, n = px.shape[0], px.shape[1]
    theta0 = np.asarray(cj.theta_from_intrinsics(jnp.asarray(guess)))
    y = np.concatenate([(px[0, 1:] - px[0, 0]).reshape(2 * n - 2, -1),
                        np.broadcast_to(theta0[:, None], (6, px.shape[-1]))])
    out = np.empty((n_frames,) + y.shape)
    out[0] = y
    fracs = np.arange(substeps) / substeps
    for k in range(n_frames - 1):
        ta, tb = ts[k], ts[k + 1]
        m_in = mk[k] & mk[k + 1]
        m_end = mk[k + 1] & mk[k + 2] if k + 2 < n_frames else m_in

        def path(t):
            s = (t - ta) / (tb - ta)
            return (1 - s) * px[k] + s * px[k + 1], (1 - s) * om[k] + s * om[k + 1]

        for j in range(substeps):
            t0 = ta + (tb - ta) * fracs[j]
            t1 = tb if j == substeps - 1 else ta + (tb - ta) * fracs[j + 1]
            dt = t1 - t0
            th = t0 + 0.5 * dt
            p0, w0 = path(t0)
            ph, wh = path(th)
            p1, w1, m1 = (px[k + 1], om[k + 1], m_end) if j == substeps - 1 else (*path(t1), m_in)
            k1 = dt * f(y, p0, w0, m_in)
            k2 = dt * f(y + 0.5 * k1, ph, wh, m_in)
            k3 = dt * f(y + 0.5 * k2, ph, wh, m_in)
            k4 = dt * f(y + k3, p1, w1, m1)
            y = y + (k1 / 6 + k2 / 3 + k3 / 3 + k4 / 6)
        out[k + 1] = y
    return np.transpose(out, (2, 0, 1))  # (B, T, 2n+4)


# --- SciPy baseline: solve_ivp per trajectory ----------------------------------

def scipy_solve(meas, obs, guess, b, rtol=1e-10):
    from scipy.integrate import solve_ivp

    ts = np.asarray(meas.ts)
    px = np.asarray(meas.pixels[b])
    om = np.asarray(meas.omega[b])[:, :2]
    mk = np.asarray(meas.mask[b])
    f = NumpyObserver(np.asarray(obs.k_output[b])[None], np.asarray(obs.gain[b])[None])
    n = px.shape[1]
    theta0 = np.asarray(cj.theta_from_intrinsics(jnp.asarray(guess)))
    y = np.concatenate([(px[0, 1:] - px[0, 0]).reshape(-1), theta0])
    atol = np.concatenate([np.full(2 * n - 2, 1e-9), np.full(6, 1e-16)])
    out = [y]
    for k in range(len(ts) - 1):
        ta, tb = ts[k], ts[k + 1]
        pa, pb, wa, wb = px[k], px[k + 1], om[k], om[k + 1]
        m_in = (mk[k] & mk[k + 1])[:, None]

        def rhs(t, x):
            s = (t - ta) / (tb - ta)
            p = ((1 - s) * pa + s * pb)[..., None]
            w = ((1 - s) * wa + s * wb)[..., None]
            return f(x[:, None], p, w, m_in)[:, 0]

        sol = solve_ivp(rhs, (ta, tb), y, method="RK45", rtol=rtol, atol=atol)
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed on interval {k}: {sol.message}")
        y = sol.y[:, -1]
        out.append(y)
    return np.array(out)


# --- measurement helpers ----------------------------------------------------------

def rel_diff(a, b):
    """max |a - b| / max_t |b|, per trajectory and component, maximised."""
    a, b = np.asarray(a), np.asarray(b)
    scale = np.max(np.abs(b), axis=-2, keepdims=True)
    return float(np.max(np.abs(a - b) / np.maximum(scale, 1e-300)))


def time_best(fn, repeats):
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def block(x):
    return jax.block_until_ready(x)


def peak_rss_mib():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux


def device_memory():
    try:
        stats = jax.devices()[0].memory_stats()
    except Exception:  # noqa: BLE001  (backends without memory stats)
        stats = None
    if not stats:
        return None
    return {k: int(v) for k, v in stats.items() if k in ("peak_bytes_in_use", "bytes_in_use", "bytes_limit")}


def device_info():
    d = jax.devices()[0]
    return {
        "platform": d.platform, "device_kind": d.device_kind, "device_count": jax.device_count(),
        "jax": jax.__version__, "numpy": np.__version__, "python": platform.python_version(),
        "machine": platform.machine(), "processor": platform.processor(), "cpu_count": os.cpu_count(),
        "x64": bool(jax.config.jax_enable_x64),
    }


# --- benchmark ------------------------------------------------------------------

def shard_batch(meas, obs):
    """Spread the batch over the local devices (the CPU cores, as host devices; or
    the GPUs) along one mesh axis, as sweeps do; a batch that does not divide stays
    on the fewest devices it divides over (batch 1: one device)."""
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    devs = jax.local_devices()
    b = obs.k_output.shape[0]
    d = max(k for k in range(1, len(devs) + 1) if b % k == 0)
    sh = NamedSharding(Mesh(np.array(devs[:d]), ("batch",)), P("batch"))
    put = lambda x: jax.device_put(x, sh)
    meas = eqx.tree_at(lambda m: (m.pixels, m.omega, m.mask), meas, (put(meas.pixels), put(meas.omega), put(meas.mask)))
    return meas, jax.tree_util.tree_map(put, obs), d


def bench_jax(meas, obs, guess, method, repeats, substeps=SUBSTEPS):
    meas, obs, _ = shard_batch(meas, obs)
    fn = jax_solver(meas, method, substeps)
    t = time.perf_counter()
    compiled = fn.lower(obs, meas, guess).compile()
    compile_s = time.perf_counter() - t
    block(compiled(obs, meas, guess))  # warm
    run_s, out = time_best(lambda: block(compiled(obs, meas, guess)), repeats)
    return compile_s, run_s, np.asarray(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 64, 1024], help="batch sizes (N = 4)")
    ap.add_argument("--large", action="store_true", help="also batch 16384")
    ap.add_argument("--points", type=int, nargs="+", default=[4, 16, 64], help="N for the N-scaling rows")
    ap.add_argument("--points-batch", type=int, default=256, help="batch size of the N-scaling rows")
    ap.add_argument("--numpy-max-batch", type=int, default=1024,
                    help="run the NumPy baseline up to this batch (its time is linear in batch above ~1k)")
    ap.add_argument("--scipy-trajectories", type=int, default=3, help="trajectories timed with solve_ivp")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per JAX/NumPy measurement (best kept)")
    ap.add_argument("--also-diffrax", action="store_true", help="also time the diffrax driver (batch <= 1024)")
    ap.add_argument("--out", type=pathlib.Path, default=None, help="JSON results (default results_<platform>.json)")
    ap.add_argument("--host-devices", type=int, default=os.cpu_count(),
                    help="CPU host devices the batch is sharded over (default: one per core; 1 = unsharded)")
    args = ap.parse_args(argv)
    # Must precede the first JAX computation (backend start-up); a GPU stays the default device.
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + f" --xla_force_host_platform_device_count={args.host_devices}")
    batches = sorted(set(args.batch + ([16384] if args.large else [])))
    info = device_info()
    out_path = args.out or pathlib.Path(__file__).with_name(f"results_{info['platform']}.json")
    print(f"device: {info['platform']} {info['device_kind']} x{info['device_count']} (batch sharded over them), "
          f"{info['cpu_count']} CPUs, jax {info['jax']}, float64={info['x64']}")
    results = {"device": info, "workload": {"scenario": "paper (10 s, 30 fps, 301 frames)", "noise": "paper exp. 1",
               "gain": "gramian", "substeps": SUBSTEPS, "interpolation": "linear"},
               "scipy": {}, "batch": [], "points": []}

    # SciPy: a few trajectories, per-trajectory throughput.
    meas, obs, guess = make_batch(max(args.scipy_trajectories, 1))
    _, _, ref = bench_jax(meas, obs, guess, "scan", 1)
    t = time.perf_counter()
    sp = np.stack([scipy_solve(meas, obs, guess, b) for b in range(args.scipy_trajectories)])
    scipy_s = (time.perf_counter() - t) / args.scipy_trajectories
    scipy_tps = 1 / scipy_s
    d_scipy = rel_diff(ref[: args.scipy_trajectories], sp)
    # RK4's truncation error at 10 substeps is ~1e-7 in θ; at 40 substeps (÷256) the
    # same JAX integrator must meet the adaptive solution to 1e-8.
    _, _, ref40 = bench_jax(meas, obs, guess, "scan", 1, substeps=4 * SUBSTEPS)
    d_scipy40 = rel_diff(ref40[: args.scipy_trajectories], sp)
    results["scipy"] = {"method": "solve_ivp RK45 rtol=1e-10 atol=(1e-9 px, 1e-16 theta), restarted per frame",
                        "trajectories": args.scipy_trajectories, "s_per_trajectory": scipy_s,
                        "trajectories_per_s": scipy_tps, "max_rel_diff_vs_jax_rk4_10_substeps": d_scipy,
                        "max_rel_diff_vs_jax_rk4_40_substeps": d_scipy40}
    print(f"SciPy solve_ivp RK45: {scipy_s:.2f} s/trajectory ({scipy_tps:.3f} traj/s), "
          f"max rel diff vs JAX RK4: {d_scipy:.1e} at 10 substeps (RK4 truncation error), "
          f"{d_scipy40:.1e} at 40 substeps ({'ok' if d_scipy40 < 1e-8 else 'FAIL'} at 1e-8)")

    hdr = (f"{'batch':>6} {'compile s':>9} {'JAX s':>9} {'JAX traj/s':>11} {'NumPy s':>9} {'NumPy traj/s':>12}"
           f" {'JAX/NumPy':>9} {'JAX/SciPy':>9} {'rel diff NumPy':>14} {'peak RSS MiB':>12}")
    print(hdr)
    for b in batches:
        meas, obs, guess = make_batch(b)
        compile_s, run_s, out = bench_jax(meas, obs, guess, "scan", args.repeats)
        row = {"batch": b, "n_points": 4, "compile_s": compile_s, "jax_s": run_s, "jax_traj_per_s": b / run_s,
               "jax_over_scipy": (b / run_s) / scipy_tps}
        if b <= args.numpy_max_batch:
            np_s, np_out = time_best(lambda: numpy_rk4(meas, obs, guess), 1 if b >= 1024 else args.repeats)
            row.update(numpy_s=np_s, numpy_traj_per_s=b / np_s, jax_over_numpy=np_s / run_s,
                       max_rel_diff_numpy=rel_diff(out, np_out))
        if args.also_diffrax and b <= 1024:
            dc, dr, dout = bench_jax(meas, obs, guess, "diffrax", args.repeats)
            row.update(diffrax_compile_s=dc, diffrax_s=dr, diffrax_traj_per_s=b / dr,
                       max_rel_diff_diffrax=rel_diff(out, dout))
        row["peak_rss_mib"] = peak_rss_mib()
        row["device_memory"] = device_memory()
        results["batch"].append(row)
        print(f"{b:>6} {compile_s:>9.2f} {run_s:>9.3f} {b / run_s:>11.0f} "
              f"{row.get('numpy_s', np.nan):>9.3f} {row.get('numpy_traj_per_s', np.nan):>12.0f} "
              f"{row.get('jax_over_numpy', np.nan):>9.1f} {row['jax_over_scipy']:>9.0f} "
              f"{row.get('max_rel_diff_numpy', np.nan):>14.1e} {row['peak_rss_mib']:>12.0f}"
              + (f"   diffrax {row['diffrax_traj_per_s']:.0f} traj/s (rel diff {row['max_rel_diff_diffrax']:.1e})"
                 if "diffrax_s" in row else ""))
        sys.stdout.flush()

    print(f"\nN scaling at batch {args.points_batch}:")
    print(f"{'N':>4} {'compile s':>9} {'JAX s':>9} {'JAX traj/s':>11} {'NumPy traj/s':>12} {'JAX/NumPy':>9}"
          f" {'rel diff NumPy':>14}")
    for n in args.points:
        meas, obs, guess = make_batch(args.points_batch, n_points=n)
        compile_s, run_s, out = bench_jax(meas, obs, guess, "scan", args.repeats)
        np_s, np_out = time_best(lambda: numpy_rk4(meas, obs, guess), 1)
        row = {"n_points": n, "batch": args.points_batch, "compile_s": compile_s, "jax_s": run_s,
               "jax_traj_per_s": args.points_batch / run_s, "numpy_s": np_s,
               "numpy_traj_per_s": args.points_batch / np_s, "jax_over_numpy": np_s / run_s,
               "max_rel_diff_numpy": rel_diff(out, np_out), "peak_rss_mib": peak_rss_mib()}
        results["points"].append(row)
        print(f"{n:>4} {compile_s:>9.2f} {run_s:>9.3f} {row['jax_traj_per_s']:>11.0f} {row['numpy_traj_per_s']:>12.0f}"
              f" {row['jax_over_numpy']:>9.1f} {row['max_rel_diff_numpy']:>14.1e}")
        sys.stdout.flush()

    worst = max([r.get("max_rel_diff_numpy", 0.0) for r in results["batch"] + results["points"]])
    results["max_rel_diff_numpy"] = worst
    ok = worst < 1e-8 and d_scipy40 < 1e-8
    print(f"\nmax rel diff JAX vs NumPy RK4: {worst:.1e} ({'ok' if worst < 1e-8 else 'FAIL'} at 1e-8)")
    out_path.write_text(json.dumps(results, indent=2))
    print(f"wrote {out_path}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
